//! `hexrobust trace`: one run's full 1 kHz time series as CSV, one row per control
//! step — set-points, true and measured lengths, the velocity estimate and the true
//! velocity, the payload's load and the disturbance force, the error, the duty, the
//! power and the sliding variable of each leg, then the desired and the actual pose
//! (empty where forward kinematics did not converge).

use crate::kernel::TraceStep;
use std::path::Path;

/// The first bytes of every trace: an existing file is replaced only if it starts so.
pub const SIGNATURE: &str = "t_s,l_d1_mm,";

/// Writes the trace as CSV to `path` (the staged file of an [`OutputFile`]).
pub fn write_csv(steps: &[TraceStep], path: &Path) -> Result<(), csv::Error> {
    let mut w = csv::Writer::from_path(path)?;
    let mut header = vec!["t_s".to_string()];
    for (name, unit) in [
        ("l_d", "mm"),
        ("l", "mm"),
        ("l_meas", "mm"),
        ("v_est", "mm_s"),
        ("v", "mm_s"),
        ("load", "n"),
        ("disturbance", "n"),
        ("friction", "n"),
        ("e", "mm"),
        ("duty", ""),
        ("power", "w"),
        ("s", "mm_s"),
    ] {
        for i in 1..=6 {
            header.push(if unit.is_empty() {
                format!("{name}{i}")
            } else {
                format!("{name}{i}_{unit}")
            });
        }
    }
    header.extend(["abs_error_sum_mm", "total_power_w"].map(String::from));
    for prefix in ["pose_d", "pose"] {
        for c in ["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"] {
            header.push(format!("{prefix}_{c}"));
        }
    }
    debug_assert!(header.join(",").starts_with(SIGNATURE));
    w.write_record(&header)?;
    for st in steps {
        let mut row = vec![format!("{:.4}", st.t_s)];
        for arr in [
            &st.l_d_mm,
            &st.l_mm,
            &st.l_meas_mm,
            &st.v_est_mm_s,
            &st.v_mm_s,
            &st.load_n,
            &st.disturbance_n,
            &st.friction_n,
            &st.e_mm,
            &st.duty,
            &st.power_w,
            &st.s_mm_s,
        ] {
            row.extend(arr.iter().map(|v| format!("{v:.6}")));
        }
        row.push(format!("{:.6}", st.abs_error_sum_mm));
        row.push(format!("{:.6}", st.total_power_w));
        row.extend(st.pose_d.iter().map(|v| format!("{v:.6}")));
        match st.pose {
            Some(p) => row.extend(p.iter().map(|v| format!("{v:.6}"))),
            None => row.extend(std::iter::repeat_n(String::new(), 6)),
        }
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}
