//! GPU tests on whatever adapter wgpu finds (Mesa's lavapipe in CI). Without an
//! adapter they skip with a note, unless `HEXROBUST_REQUIRE_GPU=1`, under which a
//! missing adapter fails them.

use super::*;
use crate::controller::ControllerKind;
use crate::metrics::RunMetrics;
use crate::study::Study;
use std::path::Path;

pub(crate) fn test_gpu() -> Option<Gpu> {
    match Gpu::acquire(None) {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var("HEXROBUST_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("HEXROBUST_REQUIRE_GPU=1 but {e}");
            }
            eprintln!("skipping a GPU test: {e}");
            None
        }
    }
}

fn paper() -> Study {
    Study::parse(
        include_str!("../../studies/paper.toml"),
        Path::new("studies/paper.toml"),
    )
    .unwrap()
}

/// The per-instance metrics the parity tests compare, by name.
fn fields(m: &RunMetrics) -> Vec<(String, f64)> {
    let mut v = vec![
        ("mean_abs_error_sum_mm", m.mean_abs_error_sum_mm),
        ("peak_leg_error_mm", m.peak_leg_error_mm),
        ("max_leg_error_mm", m.max_leg_error_mm),
        ("min_leg_error_mm", m.min_leg_error_mm),
        ("mean_power_w", m.mean_power_w),
        ("peak_total_power_w", m.peak_total_power_w),
        ("focus_yield", m.focus_yield),
        (
            "chattering.mean_abs_duty_change_per_step",
            m.chattering.mean_abs_duty_change_per_step,
        ),
        (
            "chattering.duty_sign_reversals_per_s",
            m.chattering.duty_sign_reversals_per_s,
        ),
        ("end_stop_contacts", m.end_stop_contacts as f64),
        ("fk_failures", m.fk_failures as f64),
        ("diverged", m.diverged as u8 as f64),
        ("control_steps", m.control_steps as f64),
    ];
    if let Some(s) = m.sliding {
        v.push(("sliding.mean_abs_s_mm_s", s.mean_abs_s_mm_s));
        v.push(("sliding.rms_s_mm_s", s.rms_s_mm_s));
        v.push(("sliding.max_abs_s_mm_s", s.max_abs_s_mm_s));
    }
    let mut v: Vec<(String, f64)> = v.into_iter().map(|(n, x)| (n.to_string(), x)).collect();
    for (name, p) in [
        ("max_pose_error", m.max_pose_error),
        ("rms_pose_error", m.rms_pose_error),
    ] {
        for (c, x) in ["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"]
            .iter()
            .zip(p.to_array())
        {
            v.push((format!("{name}.{c}"), x));
        }
    }
    for l in &m.legs {
        v.push((format!("leg{}.max_abs_error_mm", l.leg), l.max_abs_error_mm));
        v.push((format!("leg{}.rms_error_mm", l.leg), l.rms_error_mm));
        v.push((format!("leg{}.mean_power_w", l.leg), l.mean_power_w));
        v.push((format!("leg{}.max_power_w", l.leg), l.max_power_w));
        v.push((format!("leg{}.saturated_fraction", l.leg), l.saturated_fraction));
        v.push((
            format!("leg{}.end_stop_contacts", l.leg),
            l.end_stop_contacts as f64,
        ));
    }
    v
}

#[test]
fn gpu_matches_the_cpu_f32_path_instance_by_instance() {
    let Some(gpu) = test_gpu() else { return };
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..1000).map(|i| nominal.jittered(7, i, 0.2)).collect();
    for kind in ControllerKind::ALL {
        let run = study.run_spec(kind);
        let packed = crate::sim::pack_setpoints::<f32>(&sp);
        let cpu = crate::sim::run_instances::<f32, 48>(&run, &instances, &sp, &packed);
        let mut engine = GpuEngine::new(&gpu, &run, &sp, 1000).unwrap();
        let acc = engine.run_batch(&instances, &run).unwrap();
        let mut worst = (0.0f64, String::new());
        for (i, (a, c)) in acc.iter().zip(&cpu).enumerate() {
            let g = a.finish(kind, run.dt_s);
            for ((name, x), (_, y)) in fields(&g).into_iter().zip(fields(c)) {
                let d = (x - y).abs() / y.abs().max(1e-6);
                if d > worst.0 {
                    worst = (d, format!("instance {i} {name}: gpu {x} cpu {y}"));
                }
            }
        }
        eprintln!(
            "{}: worst relative difference {:.3e} ({})",
            kind.label(),
            worst.0,
            worst.1
        );
        assert!(worst.0 <= 1e-6, "{}: {}", kind.label(), worst.1);
    }
}
