//! `hexrobust trace`: one run's full 1 kHz time series as CSV, one row per control
//! step — set-points, true and measured lengths, the velocity estimate and the true
//! velocity, the payload's load and the disturbance force, the error, the duty, the
//! power and the sliding variable of each leg, then the desired and the actual pose
//! (empty where forward kinematics did not converge).

use crate::analysis::columns;
use crate::kernel::TraceStep;
use std::path::Path;

/// The first bytes of every trace: an existing file is replaced only if it starts so.
pub const SIGNATURE: &str = "t_s,l_d_leg1_mm,";

/// The precision the traced run computed in, which its cells are written in: an f32
/// run's values as the shortest text of the `f32` (what the kernel held, not the 17
/// digits of its widened `f64`), an f64 run's as the shortest text of the `f64`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    F32,
    F64,
}

impl Precision {
    /// One cell: shortest round-trip at this precision, empty when not finite.
    pub fn cell(self, v: f64) -> String {
        match self {
            Precision::F32 => columns::real32(v as f32),
            Precision::F64 => columns::real(v),
        }
    }
}

/// The trace's columns: `t_s`, then per quantity its six legs
/// (`l_d_leg1_mm` … `l_d_leg6_mm`), the sums, the desired and the actual pose.
pub fn header() -> Vec<String> {
    let mut header = vec!["t_s".to_string()];
    for (name, unit) in [
        ("l_d", "_mm"),
        ("l", "_mm"),
        ("l_meas", "_mm"),
        ("v_est", "_mm_s"),
        ("v", "_mm_s"),
        ("load", "_n"),
        ("disturbance", "_n"),
        ("friction", "_n"),
        ("e", "_mm"),
        ("duty", "_1"),
        ("power", "_w"),
        ("s", "_mm_s"),
    ] {
        for i in 1..=6 {
            header.push(columns::with_part(name, &format!("leg{i}"), unit));
        }
    }
    header.extend(["abs_error_sum_mm", "total_power_w"].map(String::from));
    for prefix in ["pose_d", "pose"] {
        for c in ["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"] {
            header.push(format!("{prefix}_{c}"));
        }
    }
    header
}

/// Writes the trace as CSV to `path` (the staged file of an [`OutputFile`]): the
/// kernel's state at the run's `precision`, the set-points, the disturbance and the
/// desired pose (f64 in every run) as f64; the sliding variable empty for a law without one
/// (`has_surface` false) and the pose empty on the steps without a frame or where
/// forward kinematics did not converge. The time is `k · dt` in f64 whatever the
/// precision.
///
/// [`OutputFile`]: crate::report::writer::OutputFile
pub fn write_csv(
    steps: &[TraceStep],
    precision: Precision,
    has_surface: bool,
    path: &Path,
) -> Result<(), csv::Error> {
    let mut w = csv::Writer::from_path(path)?;
    let header = header();
    debug_assert!(header.join(",").starts_with(SIGNATURE));
    w.write_record(&header)?;
    let cell = |v: f64| precision.cell(v);
    for st in steps {
        let mut row = vec![columns::real(st.t_s)];
        // the set-points and the disturbance are f64 in every run
        row.extend(st.l_d_mm.iter().map(|&v| columns::real(v)));
        for arr in [&st.l_mm, &st.l_meas_mm, &st.v_est_mm_s, &st.v_mm_s, &st.load_n] {
            row.extend(arr.iter().map(|&v| cell(v)));
        }
        row.extend(st.disturbance_n.iter().map(|&v| columns::real(v)));
        for arr in [&st.friction_n, &st.e_mm, &st.duty, &st.power_w] {
            row.extend(arr.iter().map(|&v| cell(v)));
        }
        if has_surface {
            row.extend(st.s_mm_s.iter().map(|&v| cell(v)));
        } else {
            row.extend(std::iter::repeat_n(String::new(), 6));
        }
        row.push(cell(st.abs_error_sum_mm));
        row.push(cell(st.total_power_w));
        row.extend(st.pose_d.iter().map(|&v| columns::real(v)));
        match st.pose {
            Some(p) => row.extend(p.iter().map(|&v| cell(v))),
            None => row.extend(std::iter::repeat_n(String::new(), 6)),
        }
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}
