//! GPU tests on whatever adapter wgpu finds (Mesa's lavapipe in CI). Without an
//! adapter each one says so on stderr, `SKIPPED <test>: no GPU adapter (...)`, and
//! returns; under `HEXROBUST_REQUIRE_GPU=1` a missing adapter fails it instead. Every
//! GPU test gets its device through [`test_gpu`].

use super::*;
use crate::kernel::metrics::RunMetrics;
use crate::kernel::test_specs;
use crate::model::controller::Law;
use crate::model::friction::FrictionParams;
use crate::study::Study;
use std::path::Path;

/// A device for the GPU test `test`, or `None` after printing that it skips (a panic
/// instead under `HEXROBUST_REQUIRE_GPU=1`). The line goes to stderr past the test
/// harness's capture, so a plain `cargo test` shows it.
pub(crate) fn test_gpu(test: &str) -> Option<Gpu> {
    match Gpu::acquire(None) {
        Ok(g) => Some(g),
        Err(e) => {
            if std::env::var("HEXROBUST_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("{test}: HEXROBUST_REQUIRE_GPU=1 but {e}");
            }
            // straight to the process's stderr, not through `eprintln!`, which the test
            // harness captures (and shows only for failing tests)
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "{}", skip_line(test, &e.to_string()));
            None
        }
    }
}

/// A device for a test of the bit-identical tier, or `None` after printing that it
/// skips: without an adapter (as [`test_gpu`]), or on an adapter whose rounding of
/// the basic operations differs from the CPU's (see [`super::probes::tier1_rounding`];
/// the second tier, `second_parity_tier_holds_for_backends_that_round_differently`,
/// judges such an adapter, and `HEXROBUST_REQUIRE_GPU=1` does not turn this skip into
/// a failure).
pub(crate) fn tier1_gpu(test: &str) -> Option<Gpu> {
    let probe = test_gpu(test)?;
    if let Some(why) = super::probes::tier1_rounding(probe) {
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "SKIPPED {test} (bit-identical tier): {why}");
        return None;
    }
    test_gpu(test)
}

/// The line a GPU test prints when it skips.
fn skip_line(test: &str, why: &str) -> String {
    format!("SKIPPED {test}: no GPU adapter (set HEXROBUST_REQUIRE_GPU=1 to make this a failure): {why}")
}

pub(crate) fn paper() -> Study {
    Study::parse(
        include_str!("../../../studies/paper.toml"),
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
    if let Some(b) = m.band {
        v.push(("band.reached", b.reached as u8 as f64));
        v.push(("band.reach_time_s", b.reach_time_s.unwrap_or(-1.0)));
        v.push(("band.max_abs_s_after_mm_s", b.max_abs_s_after_mm_s));
        v.push(("band.violated", b.violated as u8 as f64));
        v.push(("band.max_abs_s_settled_mm_s", b.max_abs_s_settled_mm_s));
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

/// The GPU against the CPU's f32 kernel, instance by instance, on 1000 instances of
/// the paper's platform with every plant parameter jittered by ±20 %, over the first
/// 3 s of the path (hold, then the sweep's acceleration), under every law.
///
/// Tolerance: **1e-6 relative on every metric.** The shader mirrors the CPU kernel
/// operation for operation, uses the same portable elementary functions
/// (src/mathf.rs), the same counter-based noise, and reads the same f32 inputs, so
/// on an IEEE-conforming device (lavapipe, measured: 0 difference) the results are
/// bit-identical. The 1e-6 leaves room for the last bit of the f32 → f64 metric
/// arithmetic only. This is the first, bit-identical tier: on an adapter that fuses
/// multiply-adds or reassociates sums ([`tier1_gpu`] probes for it) it is skipped, and
/// the second tier ([`tier2`]) judges the adapter.
#[test]
fn gpu_matches_the_cpu_f32_path_instance_by_instance() {
    let Some(gpu) = tier1_gpu("gpu_matches_the_cpu_f32_path_instance_by_instance") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..1000).map(|i| nominal.jittered(7, i, 0.2)).collect();
    // every law as in the study (super-twisting: see `test_specs`), then the SMC with
    // the sign function and the super-twisting, each started off the surface with a
    // band check (reach steps and max |s_true| after entering the band)
    let checked = |law| {
        let mut run = test_specs::run_spec(&study, law);
        run.initial_velocity_error_m_s = 0.05;
        run.band_m_s = 0.01;
        run.settle_steps = 50;
        if let crate::model::controller::Controller::Smc(p) = &mut run.controller {
            p.switching = crate::model::controller::Switching::Sign;
        }
        (run, true)
    };
    let mut runs: Vec<(RunSpec, bool)> = Law::ALL
        .iter()
        .map(|&law| (test_specs::run_spec(&study, law), false))
        .collect();
    runs.extend([checked(Law::Smc), checked(Law::SuperTwisting)]);
    for (run, banded) in &runs {
        let kind = run.controller.law();
        let packed = crate::kernel::pack_setpoints::<f32>(&sp);
        let cpu = crate::kernel::run_instances::<f32, 48>(run, &instances, &sp, &packed);
        if *banded {
            // the check is exercised: some instances reach, some leave the band
            let reached = cpu.iter().filter(|m| m.band.is_some_and(|b| b.reached)).count();
            let violated = cpu.iter().filter(|m| m.band.is_some_and(|b| b.violated)).count();
            eprintln!(
                "{} band check: {reached} of {} reached, {violated} violated",
                kind.label(),
                cpu.len()
            );
            assert!(reached > 0, "no instance reached the band");
        }
        let mut engine = GpuEngine::new(gpu.clone(), run, &sp, 1000).unwrap();
        let acc = engine.run_batch(&instances, run).unwrap();
        let mut worst = (0.0f64, String::new());
        for (i, (a, c)) in acc.iter().zip(&cpu).enumerate() {
            let g = a.finish(run);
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

/// Initial offsets and the drive's elements (PWM deadband, electrical lag, backlash) on
/// the GPU against the CPU's f32 kernel, instance by instance: 400 instances of the
/// paper's platform jittered by ±20 %, each with its own leg offsets (within ±1 mm),
/// deadband (0–0.1), electrical time constant (0–3 ms) and backlash (0–0.5 mm), every
/// fourth with none of the elements and every other one with a disturbance of 10–30 N,
/// larger than a leg's share of the weight, so that the thread load reverses and the
/// nut changes flank; over the first 2 s (the hold, then the sweep's start), under
/// every law.
///
/// Tolerance: **1e-6 relative on every metric**, the first tier's, for its reason
/// (`gpu_matches_the_cpu_f32_path_instance_by_instance`): the shader mirrors each
/// element operation for operation and reads the coefficients the host computed once
/// in f64 ([`crate::model::plant::Drive::new`]), and the initial states come from
/// [`RunSpec::initial_leg`] for both, so on an IEEE-conforming device the results are
/// the same bits; an adapter that fuses or reassociates is skipped here as there.
#[test]
fn gpu_matches_the_cpu_f32_path_with_initial_offsets_and_the_drive_elements() {
    let Some(gpu) = tier1_gpu("gpu_matches_the_cpu_f32_path_with_initial_offsets_and_the_drive_elements")
    else {
        return;
    };
    use crate::model::rng;
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(2000);
    let nominal = study.nominal_instance();
    let u = |i: u32, d: u32| -> f64 { rng::uniform(rng::hash4(11, i, 3000 + d, 0)) };
    let instances: Vec<InstanceSpec> = (0..400u32)
        .map(|i| {
            let mut inst = nominal.jittered(7, i, 0.2);
            for (n, l) in inst.legs.iter_mut().enumerate() {
                let d = 10 * n as u32;
                l.initial_offset_m = (2.0 * u(i, d) - 1.0) * 1e-3;
                if i % 4 != 0 {
                    l.drive.pwm_deadband = 0.1 * u(i, d + 1);
                    l.drive.electrical_time_constant_s = 3e-3 * u(i, d + 2);
                    l.drive.backlash_m = 0.5e-3 * u(i, d + 3);
                }
                if i % 2 == 1 {
                    l.disturbance_amplitude_n = 10.0 + 20.0 * u(i, d + 4);
                    l.disturbance_omega_rad_s = 2.0 * std::f64::consts::PI * (1.0 + 3.0 * u(i, d + 5));
                }
            }
            inst
        })
        .collect();
    for &law in Law::ALL.iter() {
        let run = test_specs::run_spec(&study, law);
        let packed = crate::kernel::pack_setpoints::<f32>(&sp);
        let cpu = crate::kernel::run_instances::<f32, 48>(&run, &instances, &sp, &packed);
        let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, 400).unwrap();
        let acc = engine.run_batch(&instances, &run).unwrap();
        let mut worst = (0.0f64, String::new());
        for (i, (a, c)) in acc.iter().zip(&cpu).enumerate() {
            let g = a.finish(&run);
            for ((name, x), (_, y)) in fields(&g).into_iter().zip(fields(c)) {
                let d = (x - y).abs() / y.abs().max(1e-6);
                if d > worst.0 {
                    worst = (d, format!("instance {i} {name}: gpu {x} cpu {y}"));
                }
            }
        }
        eprintln!(
            "{} with the drive elements: worst relative difference {:.3e} ({})",
            law.label(),
            worst.0,
            worst.1
        );
        assert!(worst.0 <= 1e-6, "{}: {}", law.label(), worst.1);
    }
}

fn validate(name: &str, source: &str) -> naga::Module {
    let module = naga::front::wgsl::parse_str(source)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::default(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{name}: {e:?}"));
    module
}

/// The assembled modules (the simulation, and with the probes) parse and validate
/// (no device needed), and every `.wgsl` file in `shaders/` is part of them: the files
/// alone need the prelude and each other, so they are checked as the module.
#[test]
fn the_assembled_shader_validates_with_naga() {
    let module = validate("the simulation module", &shader::shader_source());
    assert!(module.entry_points.iter().any(|e| e.name == "simulate"));
    let probes = validate("the probe module", &shader::probe_source());
    assert!(probes.entry_points.len() > 10);
    let peak = validate("the FMA peak module", shader::PEAK.1);
    assert!(peak.entry_points.iter().any(|e| e.name == "fma_peak"));
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) == Some("wgsl") {
            on_disk.push(path.file_name().unwrap().to_str().unwrap().to_string());
        }
    }
    on_disk.sort();
    let mut used: Vec<String> = shader::FILES
        .iter()
        .chain([&shader::PROBES, &shader::PEAK])
        .map(|(n, _)| n.to_string())
        .collect();
    used.sort();
    assert_eq!(
        on_disk, used,
        "every file in shaders/ is assembled, and only those"
    );
    // the binary embeds the files as they are on disk
    for (name, text) in shader::FILES.iter().chain([&shader::PROBES, &shader::PEAK]) {
        assert_eq!(*text, std::fs::read_to_string(dir.join(name)).unwrap(), "{name}");
    }
}

/// Every prelude constant reaches the shader as the Rust value, bit for bit: naga's
/// evaluation of each `const` against the Rust constant.
#[test]
fn the_prelude_carries_the_rust_constants_bit_for_bit() {
    let module = validate("the prelude", &shader::prelude());
    let consts = shader::constants();
    assert_eq!(module.constants.len(), consts.len());
    for (name, want) in consts {
        let (_, c) = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("{name} is not in the prelude"));
        let got = match module.global_expressions[c.init] {
            naga::Expression::Literal(naga::Literal::U32(x)) => shader::Value::U32(x),
            naga::Expression::Literal(naga::Literal::F32(x)) => shader::Value::F32(x),
            ref e => panic!("{name}: not folded to a literal: {e:?}"),
        };
        match (got, want) {
            (shader::Value::F32(g), shader::Value::F32(w)) => {
                assert_eq!(g.to_bits(), w.to_bits(), "{name}: WGSL {g:e} vs Rust {w:e}")
            }
            _ => assert_eq!(got, want, "{name}"),
        }
    }
    // and no number the prelude names is still written out by hand in the shader
    // files (the values that are easiest to copy: the sentinels and codes' homes)
    for (file, text) in shader::FILES {
        for literal in [
            "1e30",
            "0xffffffff",
            "0x7feb352d",
            "0x9e3779b9",
            "3.14159",
            "0.16666667",
            "1.1920929e-7",
        ] {
            assert!(!text.contains(literal), "shaders/{file} writes {literal} by hand");
        }
    }
}

#[test]
fn a_skipped_gpu_test_says_so() {
    let line = skip_line("some_test", "no adapters at all");
    assert!(line.starts_with("SKIPPED some_test: no GPU adapter"), "{line}");
    assert!(line.contains("HEXROBUST_REQUIRE_GPU=1"), "{line}");
}

#[test]
fn a_shader_that_does_not_compile_is_a_clear_error() {
    let Some(gpu) = test_gpu("a_shader_that_does_not_compile_is_a_clear_error") else {
        return;
    };
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(50);
    let run = study.law_run_spec(Law::Pi);
    let broken = shader::shader_source().replace("fn simulate(", "fn simulate(oops");
    let err = GpuEngine::with_shader(Arc::new(gpu), &run, &sp, 16, &broken)
        .err()
        .expect("must fail");
    let msg = err.to_string();
    assert!(matches!(err, GpuError::Shader(_)), "{msg}");
    assert!(
        msg.starts_with("the simulation shader failed to compile or validate"),
        "{msg}"
    );
}

#[test]
fn a_lost_device_is_reported_not_a_panic() {
    let Some(gpu) = test_gpu("a_lost_device_is_reported_not_a_panic") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(50);
    let run = study.law_run_spec(Law::Smc);
    let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, 16).unwrap();
    gpu.device.destroy();
    let err = engine
        .run_batch(&[study.nominal_instance()], &run)
        .expect_err("a destroyed device cannot run");
    let msg = err.to_string();
    assert!(
        matches!(err, GpuError::DeviceLost(_) | GpuError::Wgpu(_)),
        "{msg}"
    );
}

#[test]
fn batches_respect_the_adapter_limits() {
    let limits = wgpu::Limits {
        max_storage_buffer_binding_size: 128 << 20,
        max_buffer_size: 2 << 30,
        ..Default::default()
    };
    let n = batch_capacity(&limits, 1 << 40);
    let biggest = std::mem::size_of::<layout::GpuAccum>()
        .max(std::mem::size_of::<layout::GpuInstance>())
        .max(std::mem::size_of::<layout::GpuState>());
    assert!(n * biggest <= 128 << 20 && (n + 1) * biggest > 128 << 20);
    // and the memory budget
    let per = std::mem::size_of::<layout::GpuAccum>()
        + std::mem::size_of::<layout::GpuInstance>()
        + std::mem::size_of::<layout::GpuState>();
    assert_eq!(batch_capacity(&limits, 100 * per as u64), 100);
}

/// A batch larger than 65,535 workgroups of 64 needs the second grid dimension.
#[test]
fn a_batch_past_one_grid_row_runs_every_instance() {
    let Some(gpu) = test_gpu("a_batch_past_one_grid_row_runs_every_instance") else {
        return;
    };
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3);
    let run = study.law_run_spec(Law::Pi);
    let mut engine = GpuEngine::new(Arc::new(gpu), &run, &sp, 1 << 20).unwrap();
    engine.max_groups = 16; // force a 2-D grid: 16 groups per row
    let n = 16 * WORKGROUP_SIZE as usize * 3 + 5;
    let pop: Vec<InstanceSpec> = (0..n as u32)
        .map(|i| study.nominal_instance().jittered(3, i, 0.1))
        .collect();
    let acc = engine.run_batch(&pop, &run).unwrap();
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let cpu = crate::kernel::run_instances::<f32, 48>(&run, &pop, &sp, &packed);
    for (i, (a, c)) in acc.iter().zip(&cpu).enumerate() {
        assert_eq!(a.steps, 3, "instance {i} did not run");
        assert_eq!(
            a.finish(&run).mean_abs_error_sum_mm,
            c.mean_abs_error_sum_mm,
            "instance {i}"
        );
    }
}

/// Both f32 paths against the f64 reference on the same 1000 instances. The loop is
/// chaotic at the level of one quantisation count: a rounding difference flips a
/// 12-bit count (0.05 mm), which changes the next duty, so f32 and f64 runs part ways
/// within a few hundred steps and agree only statistically. Per instance, metrics that
/// average over the run stay close: **5 % relative** on the mean accumulated error,
/// the mean power and the RMS pose errors (measured worst on lavapipe and this CPU:
/// 1.2e-4 under PI, 2.6e-2 under SMC, on the RMS z error of 0.05 mm); the means over
/// the 1000 instances agree to **0.1 %** (measured worst: 3e-5).
///
/// Under the super-twisting law only the mean power agrees per instance (5 %;
/// measured worst 2.1e-2): its integrator switches on sgn(s) every sample, so after a
/// flipped count the two runs' `w` walk apart and the error histories differ like two
/// noise realisations (measured worst per instance: 63 % on the mean accumulated
/// error, a factor 5 on the RMS z error, 0.12 mm against 0.02 mm; an f64 run perturbed
/// by 1 µm/s moves as far, see
/// `kernel::tests::f32_path_agrees_with_the_f64_reference_on_the_run_metrics`).
/// There the population is the test: the means agree to **0.1 %** on the error and
/// the power (measured 4.9e-4, 1.4e-4) and to **3 %** on the RMS pose errors
/// (measured 1.4e-2 on z, 4.0e-3 on x).
#[test]
fn f32_paths_agree_with_the_f64_reference() {
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..1000).map(|i| nominal.jittered(7, i, 0.2)).collect();
    for kind in Law::ALL {
        let run = test_specs::run_spec(&study, kind);
        let f32s = crate::kernel::run_instances::<f32, 48>(
            &run,
            &instances,
            &sp,
            &crate::kernel::pack_setpoints::<f32>(&sp),
        );
        let f64s = crate::kernel::run_instances::<f64, 48>(
            &run,
            &instances,
            &sp,
            &crate::kernel::pack_setpoints::<f64>(&sp),
        );
        type Get = fn(&RunMetrics) -> f64;
        let twisting = kind == Law::SuperTwisting;
        // (name, value, per-instance tolerance if compared, tolerance on the means)
        let checks: [(&str, Get, Option<f64>, f64); 4] = [
            (
                "mean_abs_error_sum_mm",
                |m| m.mean_abs_error_sum_mm,
                (!twisting).then_some(0.05),
                0.001,
            ),
            ("mean_power_w", |m| m.mean_power_w, Some(0.05), 0.001),
            (
                "rms_pose_error.z_mm",
                |m| m.rms_pose_error.z_mm,
                (!twisting).then_some(0.05),
                if twisting { 0.03 } else { 0.001 },
            ),
            (
                "rms_pose_error.x_mm",
                |m| m.rms_pose_error.x_mm,
                (!twisting).then_some(0.05),
                if twisting { 0.03 } else { 0.001 },
            ),
        ];
        for (name, get, per_instance, means) in checks {
            let mut worst = (0.0f64, 0usize);
            let (mut s32, mut s64) = (0.0, 0.0);
            for (i, (a, b)) in f32s.iter().zip(&f64s).enumerate() {
                let (x, y) = (get(a), get(b));
                s32 += x;
                s64 += y;
                let d = (x - y).abs() / y.abs().max(1e-9);
                if d > worst.0 {
                    worst = (d, i);
                }
            }
            let i = worst.1;
            eprintln!(
                "{} {name}: worst per-instance {:.2e} (instance {i}: f32 {} f64 {}), means {:.2e}",
                kind.label(),
                worst.0,
                get(&f32s[i]),
                get(&f64s[i]),
                (s32 - s64).abs() / s64
            );
            if let Some(tol) = per_instance {
                assert!(
                    worst.0 < tol,
                    "{} {name}: instance {i}: f32 {} vs f64 {}",
                    kind.label(),
                    get(&f32s[i]),
                    get(&f64s[i])
                );
            }
            assert!(
                (s32 - s64).abs() < means * s64.abs(),
                "{} {name}: means {} vs {}",
                kind.label(),
                s32 / 1000.0,
                s64 / 1000.0
            );
        }
    }
}

/// The whole paper path (17,940 steps, many dispatches) for one instance, without
/// friction and with the typical self-locking actuator's: every step runs and the
/// result is the CPU's.
#[test]
fn a_full_length_run_matches_the_cpu() {
    let Some(gpu) = tier1_gpu("a_full_length_run_matches_the_cpu") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap();
    let nominal = study.nominal_instance();
    let [(_, locking), _] = parity_frictions();
    for instances in [vec![nominal], vec![with_friction(&nominal, locking, |_| true)]] {
        for kind in Law::ALL {
            let run = test_specs::run_spec(&study, kind);
            let packed = crate::kernel::pack_setpoints::<f32>(&sp);
            let c = crate::kernel::run_instances::<f32, 6>(&run, &instances, &sp, &packed).remove(0);
            let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, 1).unwrap();
            let g = engine.run_batch(&instances, &run).unwrap()[0].finish(&run);
            assert_eq!(g.control_steps, sp.len());
            assert_eq!(g, c, "{kind:?}");
        }
    }
}

/// A gain study through the engine on the GPU gives the CPU's numbers: the
/// switching-gain study's per-point statistics (violations, reach, error, chattering,
/// power) over 8 instances and the first 0.6 s (the reaching phase), compared exactly
/// (the kernels are bit-identical on an IEEE-conforming device; see the parity test's
/// tolerance note for devices that fuse multiply-adds).
#[test]
fn a_gain_study_on_the_gpu_matches_the_cpu() {
    if tier1_gpu("a_gain_study_on_the_gpu_matches_the_cpu").is_none() {
        return;
    }
    let study = Study::parse(
        include_str!("../../../studies/switching_gain.toml"),
        Path::new("studies/switching_gain.toml"),
    )
    .unwrap();
    let gs = study.gain_study.clone().unwrap();
    let sp = study.setpoints().unwrap().truncated(600);
    let run =
        |choice| crate::analysis::gain_study::run(&study, &gs, &sp, 8, choice, None, |_, _| {}).unwrap();
    let (g, c) = (
        run(crate::engine::BackendChoice::Gpu),
        run(crate::engine::BackendChoice::Cpu),
    );
    assert!(
        g.backends.iter().all(|b| !b.starts_with("cpu")),
        "{:?}",
        g.backends
    );
    let (gs_, cs_) = (
        crate::analysis::gain_study::summary(&study, &gs, &g, 0.0),
        crate::analysis::gain_study::summary(&study, &gs, &c, 0.0),
    );
    use crate::analysis::gain_study::Results;
    let (Results::SwitchingGain(g), Results::SwitchingGain(c)) = (&gs_.results, &cs_.results) else {
        panic!("switching-gain summaries")
    };
    assert_eq!(g.points.len(), c.points.len());
    for (i, (a, b)) in g.points.iter().zip(&c.points).enumerate() {
        assert_eq!(a, b, "point {i}: gpu {a:?} vs cpu {b:?}");
    }
    assert_eq!(g.references, c.references, "the reference points");
}

/// `inst` with the friction `fr` in the legs that `legs` selects.
fn with_friction(inst: &InstanceSpec, fr: FrictionParams, legs: impl Fn(usize) -> bool) -> InstanceSpec {
    let mut out = *inst;
    for (i, leg) in out.legs.iter_mut().enumerate() {
        if legs(i) {
            leg.friction = fr;
        }
    }
    out
}

/// The frictions of the parity tests: the typical self-locking acme actuator, and a
/// back-drivable screw (η_f 0.8, η_b 0.6) with the same dry friction.
fn parity_frictions() -> [(&'static str, FrictionParams); 2] {
    let acme = FrictionParams::typical_acme_12v();
    [
        ("self-locking", acme),
        (
            "back-drivable",
            FrictionParams {
                forward_efficiency: 0.8,
                backdrive_efficiency: 0.6,
                ..acme
            },
        ),
    ]
}

/// The runs of the friction parity tests: every law as in the study, then the SMC with
/// the sign function and the super-twisting started off the surface with a band check,
/// then both surface laws cancelling a nominal Coulomb force.
fn parity_runs(study: &Study) -> Vec<RunSpec> {
    let mut runs: Vec<RunSpec> = Law::ALL
        .iter()
        .map(|&law| test_specs::run_spec(study, law))
        .collect();
    for law in [Law::Smc, Law::SuperTwisting] {
        let mut run = test_specs::run_spec(study, law);
        run.initial_velocity_error_m_s = 0.05;
        run.band_m_s = 0.01;
        run.settle_steps = 50;
        if let crate::model::controller::Controller::Smc(p) = &mut run.controller {
            p.switching = crate::model::controller::Switching::Sign;
        }
        runs.push(run);
    }
    // both surface laws with a nominal Coulomb term (the typical screw's F_c)
    for law in [Law::Smc, Law::SuperTwisting] {
        let mut run = test_specs::run_spec(study, law);
        let coulomb = crate::model::controller::smc::CoulombModel {
            force: FrictionParams::typical_acme_12v().coulomb_n,
            width: 1e-3,
        };
        match &mut run.controller {
            crate::model::controller::Controller::Smc(p) => p.coulomb = coulomb,
            crate::model::controller::Controller::SuperTwisting(p) => p.coulomb = coulomb,
            crate::model::controller::Controller::Pi(_) => unreachable!(),
        }
        runs.push(run);
    }
    runs
}

/// The GPU's metrics against the CPU f32 kernel's, instance by instance: every field
/// bit for bit (the first differences are listed), then the whole metrics equal.
fn assert_bit_identical(what: &str, gpu: &[RunMetrics], cpu: &[RunMetrics]) {
    assert_eq!(gpu.len(), cpu.len());
    let mut bad = Vec::new();
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        for ((name, x), (_, y)) in fields(g).into_iter().zip(fields(c)) {
            if x.to_bits() != y.to_bits() {
                bad.push(format!("instance {i} {name}: gpu {x:e} cpu {y:e}"));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "{what}: {} fields differ; the first:\n{}",
        bad.len(),
        bad.iter().take(10).cloned().collect::<Vec<_>>().join("\n")
    );
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        assert_eq!(g, c, "{what}: instance {i}");
    }
}

/// The GPU against the CPU's f32 kernel with actuator friction in every leg: the
/// typical self-locking acme actuator and a back-drivable screw, on 32 instances of
/// the paper's platform jittered by ±20 %, over the first 3 s of the path, under every
/// law (and the SMC with the sign function and the super-twisting started off the
/// surface). The shader's friction substep mirrors `friction::substep` operation for
/// operation (the probes compare it bit for bit), so every metric must be identical to
/// the bit. The friction changes the runs (the tracking error differs from the
/// frictionless run's), so the comparison is of the friction model.
#[test]
fn gpu_matches_the_cpu_f32_path_with_friction() {
    let Some(gpu) = tier1_gpu("gpu_matches_the_cpu_f32_path_with_friction") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let nominal = study.nominal_instance();
    let bare: Vec<InstanceSpec> = (0..32).map(|i| nominal.jittered(7, i, 0.2)).collect();
    for run in &parity_runs(&study) {
        let label = run.controller.law().label();
        let frictionless = crate::kernel::run_instances::<f32, 48>(run, &bare, &sp, &packed);
        for (name, fr) in parity_frictions() {
            let instances: Vec<InstanceSpec> = bare.iter().map(|i| with_friction(i, fr, |_| true)).collect();
            let cpu = crate::kernel::run_instances::<f32, 48>(run, &instances, &sp, &packed);
            let mut engine = GpuEngine::new(gpu.clone(), run, &sp, instances.len()).unwrap();
            let g: Vec<RunMetrics> = engine
                .run_batch(&instances, run)
                .unwrap()
                .iter()
                .map(|a| a.finish(run))
                .collect();
            let mean =
                |m: &[RunMetrics]| m.iter().map(|m| m.mean_abs_error_sum_mm).sum::<f64>() / m.len() as f64;
            let contacts: usize = cpu.iter().map(|m| m.end_stop_contacts as usize).sum();
            eprintln!(
                "{label}, {name}: mean accumulated error {:.4} mm (frictionless {:.4} mm), {contacts} end-stop contacts",
                mean(&cpu),
                mean(&frictionless)
            );
            assert_ne!(
                mean(&cpu),
                mean(&frictionless),
                "{label}, {name}: friction changed nothing"
            );
            assert_bit_identical(&format!("{label}, {name}"), &g, &cpu);
        }
    }
}

/// One batch mixing instances without friction, with friction in every leg (both
/// screws), with friction in some legs only, and overloaded (40 times the payload, more
/// than full duty holds) on back-drivable screws, which sag into the retracted
/// end-stops, under every law: the GPU's metrics are the CPU f32 kernel's to the bit,
/// and the frictionless instances' are those of a batch without any friction (a leg
/// without friction takes the frictionless plant's arithmetic on both backends,
/// whatever its neighbours have).
#[test]
fn a_batch_mixing_friction_and_none_matches_the_cpu() {
    let Some(gpu) = tier1_gpu("a_batch_mixing_friction_and_none_matches_the_cpu") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(1500);
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let nominal = study.nominal_instance();
    let [(_, locking), (_, drivable)] = parity_frictions();
    let instances: Vec<InstanceSpec> = (0..48)
        .map(|i| {
            let inst = nominal.jittered(11, i, 0.2);
            match i % 6 {
                0 | 3 => inst,
                1 => with_friction(&inst, locking, |_| true),
                2 => with_friction(&inst, drivable, |_| true),
                4 => with_friction(&inst, locking, |leg| leg % 2 == 0),
                _ => InstanceSpec {
                    payload_kg: 40.0 * inst.payload_kg,
                    ..with_friction(&inst, drivable, |_| true)
                },
            }
        })
        .collect();
    let plain: Vec<InstanceSpec> = instances
        .iter()
        .filter(|i| i.legs.iter().all(|l| l.friction == FrictionParams::none()))
        .copied()
        .collect();
    for run in &parity_runs(&study) {
        let label = run.controller.law().label();
        let cpu = crate::kernel::run_instances::<f32, 48>(run, &instances, &sp, &packed);
        let mut engine = GpuEngine::new(gpu.clone(), run, &sp, instances.len()).unwrap();
        let g: Vec<RunMetrics> = engine
            .run_batch(&instances, run)
            .unwrap()
            .iter()
            .map(|a| a.finish(run))
            .collect();
        let contacts: u32 = cpu.iter().skip(5).step_by(6).map(|m| m.end_stop_contacts).sum();
        eprintln!("{label}: {contacts} end-stop contacts of the overloaded instances");
        assert!(contacts > 0, "{label}: the overloaded legs never reached a stop");
        assert_bit_identical(&format!("{label}, mixed batch"), &g, &cpu);
        // the frictionless instances, alone: the vectorised CPU path and the GPU again
        let alone = crate::kernel::run_instances::<f32, 48>(run, &plain, &sp, &packed);
        let mut engine = GpuEngine::new(gpu.clone(), run, &sp, plain.len()).unwrap();
        let g_alone: Vec<RunMetrics> = engine
            .run_batch(&plain, run)
            .unwrap()
            .iter()
            .map(|a| a.finish(run))
            .collect();
        assert_bit_identical(&format!("{label}, frictionless alone"), &g_alone, &alone);
        let mixed: Vec<RunMetrics> = instances
            .iter()
            .zip(&g)
            .filter(|(i, _)| i.legs.iter().all(|l| l.friction == FrictionParams::none()))
            .map(|(_, m)| m.clone())
            .collect();
        assert_bit_identical(
            &format!("{label}, frictionless in the mixed batch"),
            &mixed,
            &alone,
        );
    }
}

/// The dispatch lengths that [`max_steps_per_dispatch`] allows. Without friction the
/// paper's runs keep [`MAX_STEPS_PER_DISPATCH`]. The bound is at least as cautious as
/// lavapipe itself: the frictionless kernel was measured to stop after 979 steps in
/// one dispatch, and [`loop_passes`] allows fewer. With friction, dispatches shorten
/// as the substeps (each with its three event locations) grow.
#[test]
fn dispatches_stay_within_the_loop_budget() {
    let study = paper();
    for law in Law::ALL {
        let run = test_specs::run_spec(&study, law);
        assert_eq!(max_steps_per_dispatch(&run, false), MAX_STEPS_PER_DISPATCH);
        let (step, frame, leave) = loop_passes(&run, false);
        let allowed = (LOOP_BUDGET - leave) as f64 / (step as f64 + frame as f64 / run.log_every as f64);
        assert!(allowed < 979.0, "{allowed} steps of {step} passes");
    }
    let mut run = test_specs::run_spec(&study, Law::Smc);
    let mut last = usize::MAX;
    for substeps in [1, 2, 4, 8, 16, 32, 64] {
        run.substeps = substeps;
        let n = max_steps_per_dispatch(&run, true);
        eprintln!("{substeps} substeps with friction: {n} steps per dispatch");
        assert!(
            n >= 1 && n < last && n < MAX_STEPS_PER_DISPATCH,
            "{substeps}: {n}"
        );
        last = n;
    }
}

/// Batches in dispatches as long as [`max_steps_per_dispatch`] allows, where the
/// friction substep's event locations are busiest (the SMC with the sign function
/// chatters, so that legs stop and break away all the time), at 2, 8 and 32 substeps:
/// every instance runs every step, and the metrics are the CPU f32 kernel's to the bit.
/// And the same without friction at 32 substeps. (Without the bound, lavapipe's loop
/// budget ends a dispatch of 256 steps early from 8 substeps on.)
#[test]
fn dispatches_at_the_loop_budget_run_every_step() {
    let Some(gpu) = tier1_gpu("dispatches_at_the_loop_budget_run_every_step") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(1024);
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let nominal = study.nominal_instance();
    let [(_, locking), (_, drivable)] = parity_frictions();
    let plain: Vec<InstanceSpec> = (0..64).map(|i| nominal.jittered(5, i, 0.2)).collect();
    let with: Vec<InstanceSpec> = plain
        .iter()
        .enumerate()
        .map(|(i, inst)| with_friction(inst, if i % 2 == 0 { locking } else { drivable }, |_| true))
        .collect();
    let sign = parity_runs(&study).remove(3);
    assert!(matches!(
        sign.controller,
        crate::model::controller::Controller::Smc(p) if p.switching == crate::model::controller::Switching::Sign
    ));
    for (instances, friction, substeps) in [
        (&with, true, 2),
        (&with, true, 8),
        (&with, true, 32),
        (&plain, false, 32),
    ] {
        let mut run = sign.clone();
        run.substeps = substeps;
        let cpu = crate::kernel::run_instances::<f32, 48>(&run, instances, &sp, &packed);
        let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, instances.len()).unwrap();
        engine.kernel(friction).unwrap().chunk = Some(MAX_STEPS_PER_DISPATCH);
        let g: Vec<RunMetrics> = engine
            .run_batch(instances, &run)
            .unwrap_or_else(|e| panic!("{substeps} substeps, friction {friction}: {e}"))
            .iter()
            .map(|a| a.finish(&run))
            .collect();
        eprintln!(
            "{substeps} substeps, friction {friction}: {} steps per dispatch",
            max_steps_per_dispatch(&run, friction)
        );
        assert_bit_identical(&format!("{substeps} substeps, friction {friction}"), &g, &cpu);
    }
}

/// The GPU against the CPU's f32 kernel on a platform of one's own: the asymmetric
/// hexapod of `studies/own_path.toml`, its twelve joints given explicitly (no mirror
/// plane), on its CSV path over the first 5 s (a hold, the rise, and the circle that
/// tilts and turns the platform from 3 s), 32 instances jittered by ±20 %, under every
/// law. The joints reach the shader as coordinates, whichever form the study gives
/// them in (`layout.rs` packs [`crate::model::geometry::Geometry::joints`]), and the
/// set-points of a turning path are computed on the CPU before either kernel runs, so
/// the tolerance is that of the other parity tests on this adapter: bit for bit.
#[test]
fn gpu_matches_the_cpu_f32_path_on_an_asymmetric_platform_and_a_turning_path() {
    let Some(gpu) = test_gpu("gpu_matches_the_cpu_f32_path_on_an_asymmetric_platform_and_a_turning_path")
    else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = Study::load(Path::new("studies/own_path.toml")).unwrap();
    assert!(matches!(
        study.geometry.layout,
        crate::model::geometry::JointLayout::Explicit { .. }
    ));
    let sp = study.setpoints().unwrap().truncated(5000);
    assert!(sp.pose.iter().any(|p| p[3].abs() > 1e-3), "the path turns");
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..32).map(|i| nominal.jittered(7, i, 0.2)).collect();
    for law in Law::ALL {
        let run = test_specs::run_spec(&study, law);
        let cpu = crate::kernel::run_instances::<f32, 48>(&run, &instances, &sp, &packed);
        assert!(
            cpu.iter().all(|m| !m.diverged && m.fk_failures == 0),
            "{}",
            law.label()
        );
        let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, instances.len()).unwrap();
        let g: Vec<RunMetrics> = engine
            .run_batch(&instances, &run)
            .unwrap()
            .iter()
            .map(|a| a.finish(&run))
            .collect();
        assert_bit_identical(&format!("{}, own platform", law.label()), &g, &cpu);
    }
}

/// Per-instance tolerance of the f32 kernel against the f64 reference on the metrics
/// that average over the run (mean accumulated error, mean power, RMS pose errors):
/// the bound `f32_paths_agree_with_the_f64_reference` holds the CPU f32 kernel to
/// (measured worst 2.6e-2, under the SMC).
const F32_VS_F64_PER_INSTANCE: f64 = 0.05;

/// Family false-alarm rate of the second tier's statistical tests, split evenly
/// (Bonferroni) over every test of one comparison.
const TIER2_FAMILY_ALPHA: f64 = 1e-3;

/// The second parity tier: two backends that both compute the model in f32 agree on
/// any adapter, whatever rounding it does (fused multiply-adds, reassociated sums).
///
/// **Per instance**, on the metrics that average over the run (mean power for every
/// law; mean accumulated error and RMS x and z pose errors except under the
/// super-twisting law, whose integrator turns a flipped count into a different walk):
/// within **2 × [`F32_VS_F64_PER_INSTANCE`] = 10 % relative**. Derivation: the f64
/// reference carries no rounding at the f32 level, so the f32 kernel's distance from it
/// is the f32 rounding propagated over the run (through the count flips it causes),
/// bounded by `F32_VS_F64_PER_INSTANCE`. An adapter that rounds differently does each
/// operation with an error of the same order (at most half an ulp, or less when
/// fused), so its distance from the reference has the same bound, and by the triangle
/// inequality two f32 backends are within twice it of each other.
///
/// **Statistically**, on the population: for each of those metrics and the peak leg
/// error, the focus yield, the duty change per step and the RMS z error, a two-sample
/// Kolmogorov–Smirnov test (asymptotic critical value `√(−ln(α/2)/2) · √(2/n)`) and a
/// Welch test of the means (normal quantile, n = 1000), each at α = the family rate
/// over the number of tests, so that the whole comparison falsely fails with
/// probability at most [`TIER2_FAMILY_ALPHA`] when the two backends draw from the same
/// distribution. The instances are the same platforms on both sides, so the samples
/// are positively correlated and both tests are conservative.
fn tier2(label: &str, twisting: bool, a: &[RunMetrics], b: &[RunMetrics]) -> Result<(), String> {
    use statrs::distribution::{ContinuousCDF, Normal};
    type Get = fn(&RunMetrics) -> f64;
    let per_instance: Vec<(&str, Get)> = if twisting {
        vec![("mean_power_w", |m| m.mean_power_w)]
    } else {
        vec![
            ("mean_power_w", |m| m.mean_power_w),
            ("mean_abs_error_sum_mm", |m| m.mean_abs_error_sum_mm),
            ("rms_pose_error.z_mm", |m| m.rms_pose_error.z_mm),
            ("rms_pose_error.x_mm", |m| m.rms_pose_error.x_mm),
        ]
    };
    let tol = 2.0 * F32_VS_F64_PER_INSTANCE;
    let mut failures = Vec::new();
    for (name, get) in &per_instance {
        let (mut worst, mut at) = (0.0f64, 0);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            let d = (get(x) - get(y)).abs() / get(y).abs().max(1e-9);
            if d > worst {
                (worst, at) = (d, i);
            }
        }
        eprintln!("{label} {name}: worst per-instance {worst:.2e} (instance {at}), tolerance {tol}");
        if worst > tol {
            failures.push(format!(
                "{name}: instance {at}: {} vs {} ({worst:.2e} > {tol})",
                get(&a[at]),
                get(&b[at])
            ));
        }
    }
    let statistical: Vec<(&str, Get)> = vec![
        ("mean_power_w", |m| m.mean_power_w),
        ("mean_abs_error_sum_mm", |m| m.mean_abs_error_sum_mm),
        ("peak_leg_error_mm", |m| m.peak_leg_error_mm),
        ("focus_yield", |m| m.focus_yield),
        ("mean_abs_duty_change_per_step", |m| {
            m.chattering.mean_abs_duty_change_per_step
        }),
        ("rms_pose_error.z_mm", |m| m.rms_pose_error.z_mm),
    ];
    let tests = 2 * statistical.len();
    let alpha = TIER2_FAMILY_ALPHA / tests as f64;
    let (n, m) = (a.len() as f64, b.len() as f64);
    let ks_crit = (-(alpha / 2.0).ln() / 2.0).sqrt() * ((n + m) / (n * m)).sqrt();
    let z_crit = Normal::new(0.0, 1.0).unwrap().inverse_cdf(1.0 - alpha / 2.0);
    for (name, get) in &statistical {
        let mut xs: Vec<f64> = a.iter().map(get).collect();
        let mut ys: Vec<f64> = b.iter().map(get).collect();
        let d = ks_statistic(&mut xs, &mut ys);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let var =
            |v: &[f64], mu: f64| v.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / (v.len() as f64 - 1.0);
        let (mx, my) = (mean(&xs), mean(&ys));
        let se = (var(&xs, mx) / n + var(&ys, my) / m).sqrt();
        // equal samples (a bit-identical adapter) give se = 0 and no difference
        let z = if se > 0.0 { (mx - my) / se } else { 0.0 };
        eprintln!(
            "{label} {name}: KS D = {d:.4} (critical {ks_crit:.4}), means {mx:.6} vs {my:.6}, |z| = {:.2} (critical {z_crit:.2})",
            z.abs()
        );
        if d > ks_crit {
            failures.push(format!("{name}: KS D = {d:.4} > {ks_crit:.4}"));
        }
        if z.abs() > z_crit || (se == 0.0 && mx != my) {
            failures.push(format!(
                "{name}: means {mx} vs {my}, |z| = {:.2} > {z_crit:.2}",
                z.abs()
            ));
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(format!("{label}: {}", failures.join("; ")))
    }
}

/// The two-sample Kolmogorov–Smirnov statistic `sup |F_a − F_b|` (sorts both).
fn ks_statistic(a: &mut [f64], b: &mut [f64]) -> f64 {
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (mut i, mut j, mut d) = (0usize, 0usize, 0.0f64);
    let (n, m) = (a.len() as f64, b.len() as f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / n - j as f64 / m).abs());
    }
    d
}

#[test]
fn the_ks_statistic_and_the_tier2_tests_can_fail() {
    let mut a: Vec<f64> = (0..1000).map(|i| i as f64).collect();
    let mut b = a.clone();
    assert_eq!(ks_statistic(&mut a, &mut b), 0.0);
    let mut c: Vec<f64> = (0..1000).map(|i| i as f64 + 500.0).collect();
    assert!((ks_statistic(&mut a, &mut c) - 0.5).abs() < 1e-12);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(300);
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..1000).map(|i| nominal.jittered(7, i, 0.2)).collect();
    let run = test_specs::run_spec(&study, Law::Pi);
    let cpu = crate::kernel::run_instances::<f32, 48>(
        &run,
        &instances,
        &sp,
        &crate::kernel::pack_setpoints::<f32>(&sp),
    );
    assert!(tier2("same", false, &cpu, &cpu).is_ok());
    // a population whose mean power is shifted by half its standard deviation over
    // the platforms fails both statistical tests
    let powers: Vec<f64> = cpu.iter().map(|m| m.mean_power_w).collect();
    let mu = powers.iter().sum::<f64>() / powers.len() as f64;
    let sd = (powers.iter().map(|p| (p - mu) * (p - mu)).sum::<f64>() / (powers.len() as f64 - 1.0)).sqrt();
    assert!(sd > 0.0);
    let mut shifted = cpu.clone();
    for m in &mut shifted {
        m.mean_power_w += 0.5 * sd;
    }
    let err = tier2("shifted", false, &shifted, &cpu).unwrap_err();
    assert!(err.contains("mean_power_w: means"), "{err}");
    assert!(err.contains("mean_power_w: KS"), "{err}");
    // and one instance off by 20 % fails the per-instance bound (the instance with the
    // most power: over the hold some draw none, and the errors are zero)
    let i = (0..cpu.len())
        .max_by(|&a, &b| cpu[a].mean_power_w.total_cmp(&cpu[b].mean_power_w))
        .unwrap();
    let mut one = cpu.clone();
    one[i].mean_power_w *= 1.2;
    let err = tier2("one off", false, &one, &cpu).unwrap_err();
    assert!(err.contains(&format!("mean_power_w: instance {i}:")), "{err}");
}

/// The second tier (see [`tier2`]) on 1000 instances of the paper's platform jittered
/// by ±20 %, with its friction, over the first 3 s, under every law: the CPU's f64
/// reference against the CPU's f32 kernel (two backends that round differently, as an
/// adapter that fuses or reassociates does), and the GPU against the CPU's f32 kernel.
/// On an adapter that is bit-identical the GPU's side passes trivially; the f64 side
/// shows the tier passes where the rounding differs throughout.
#[test]
fn second_parity_tier_holds_for_backends_that_round_differently() {
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    // from the set-point: with the paper study's initial offset every instance's peak
    // leg error is that offset (1.489 mm, the same on every platform), and a
    // distribution test on a constant compares its last bits only
    let mut nominal = study.nominal_instance();
    for l in &mut nominal.legs {
        l.initial_offset_m = 0.0;
    }
    let instances: Vec<InstanceSpec> = (0..1000).map(|i| nominal.jittered(7, i, 0.2)).collect();
    let gpu = test_gpu("second_parity_tier_holds_for_backends_that_round_differently").map(Arc::new);
    let mut failures = Vec::new();
    for kind in Law::ALL {
        let run = test_specs::run_spec(&study, kind);
        let twisting = kind == Law::SuperTwisting;
        let cpu = crate::kernel::run_instances::<f32, 48>(
            &run,
            &instances,
            &sp,
            &crate::kernel::pack_setpoints::<f32>(&sp),
        );
        let f64s = crate::kernel::run_instances::<f64, 48>(
            &run,
            &instances,
            &sp,
            &crate::kernel::pack_setpoints::<f64>(&sp),
        );
        if let Err(e) = tier2(&format!("{} f64 vs f32", kind.label()), twisting, &f64s, &cpu) {
            failures.push(e);
        }
        if let Some(g) = &gpu {
            let mut engine = GpuEngine::new(g.clone(), &run, &sp, 1000).unwrap();
            let acc = engine.run_batch(&instances, &run).unwrap();
            let gm: Vec<RunMetrics> = acc.iter().map(|a| a.finish(&run)).collect();
            if let Err(e) = tier2(&format!("{} gpu vs cpu f32", kind.label()), twisting, &gm, &cpu) {
                failures.push(e);
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The paper's PI run by itself (the default form) and under each firmware form the
/// study may give it, and all of them at once (a deadband of 0.1 mm, two sensor
/// counts; an output deadband of 1 % of full duty; a leak with the time constant 2 s;
/// conditional integration and none).
fn pi_form_runs(study: &Study) -> Vec<(&'static str, RunSpec)> {
    use crate::model::controller::pi::AntiWindup;
    use crate::model::controller::{Controller, PiGains};
    let base = test_specs::run_spec(study, Law::Pi);
    let form = |label, f: &dyn Fn(&mut PiGains<f64>)| {
        let mut run = base.clone();
        if let Controller::Pi(g) = &mut run.controller {
            f(g);
        }
        (label, run)
    };
    vec![
        form("default", &|_| {}),
        form("conditional", &|g| g.anti_windup = AntiWindup::Conditional),
        form("no anti-windup", &|g| g.anti_windup = AntiWindup::Off),
        form("integrator deadband", &|g| g.deadband_m = 0.1e-3),
        form("leak", &|g| g.leak_per_s = 0.5),
        form("output deadband", &|g| g.output_deadband = 0.01),
        form("all", &|g| {
            g.anti_windup = AntiWindup::Conditional;
            g.deadband_m = 0.1e-3;
            g.leak_per_s = 0.5;
            g.output_deadband = 0.01;
        }),
    ]
}

/// The instances of the PI form tests: the paper's platform (with its friction)
/// jittered by ±20 %; of every three, one as it is, one on back-drivable screws under
/// a payload of 11 to 56 times the paper's (holding it takes most of full duty, so the
/// moves saturate the command and then reverse: where the anti-windup forms part), and
/// one under 40 times the payload on back-drivable screws, more than full duty holds,
/// so that its legs sag with the command saturated.
fn pi_form_instances(study: &Study, n: u32) -> Vec<InstanceSpec> {
    let nominal = study.nominal_instance();
    let [_, (_, drivable)] = parity_frictions();
    (0..n)
        .map(|i| {
            let inst = nominal.jittered(13, i, 0.2);
            let loaded = |factor: f64| InstanceSpec {
                payload_kg: inst.payload_kg * factor,
                ..with_friction(&inst, drivable, |_| true)
            };
            match i % 3 {
                0 => inst,
                1 => loaded(10.0 + i as f64),
                _ => loaded(40.0),
            }
        })
        .collect()
}

/// The GPU against the CPU's f32 kernel under each firmware form of the PI
/// ([`pi_form_runs`]) on 48 instances ([`pi_form_instances`]: the paper's platform
/// jittered, two of every three overloaded), over the first 9 s: the first moves and
/// the reversals after them, where the integral a form has wound up shows (without
/// anti-windup the excess over the clamp acts only once the error reverses).
///
/// Tolerance: **bit for bit**, the first tier's. The forms add to the law only
/// compares, products and sums written in the CPU's order, and the leak's factors
/// `ρ, c` reach the shader through the run struct as `pi::leak_factors` computes them
/// in f32 on the host — the very function and arithmetic of the CPU's step — so no
/// elementary function is evaluated by the shader for them. On an adapter that fuses
/// or reassociates, [`tier1_gpu`] skips this test and
/// `the_pi_forms_stay_within_the_second_tier_budget` covers the forms for the second
/// tier. Each form must change the run against the default form (the test exercises
/// what it compares).
#[test]
fn gpu_matches_the_cpu_f32_path_under_each_pi_form() {
    let Some(gpu) = tier1_gpu("gpu_matches_the_cpu_f32_path_under_each_pi_form") else {
        return;
    };
    let gpu = Arc::new(gpu);
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(9000);
    let packed = crate::kernel::pack_setpoints::<f32>(&sp);
    let instances = pi_form_instances(&study, 48);
    let runs = pi_form_runs(&study);
    let plain = crate::kernel::run_instances::<f32, 48>(&runs[0].1, &instances, &sp, &packed);
    let saturated: f64 = plain
        .iter()
        .flat_map(|m| m.legs.iter().map(|l| l.saturated_fraction))
        .sum::<f64>()
        / (6 * plain.len()) as f64;
    eprintln!("PI: saturated {:.1} % of the samples", 100.0 * saturated);
    assert!(saturated > 0.0);
    for (label, run) in runs {
        let cpu = crate::kernel::run_instances::<f32, 48>(&run, &instances, &sp, &packed);
        let mut engine = GpuEngine::new(gpu.clone(), &run, &sp, instances.len()).unwrap();
        let g: Vec<RunMetrics> = engine
            .run_batch(&instances, &run)
            .unwrap()
            .iter()
            .map(|a| a.finish(&run))
            .collect();
        let changed = cpu.iter().zip(&plain).filter(|(a, b)| a != b).count();
        eprintln!(
            "PI, {label}: {changed} of {} instances differ from the default form",
            cpu.len()
        );
        assert!(
            (changed > 0) == (label != "default"),
            "PI, {label}: {changed} instances changed"
        );
        assert_bit_identical(&format!("PI, {label}"), &g, &cpu);
    }
}

/// The second tier's premise for the PI's firmware forms: the CPU's f32 kernel stays
/// within [`F32_VS_F64_PER_INSTANCE`] of the f64 reference, per instance, on the
/// metrics the tier compares per instance (mean power, mean accumulated error, RMS z
/// and x pose errors), on 64 instances made as for
/// `gpu_matches_the_cpu_f32_path_under_each_pi_form`.
/// With it, [`tier2`]'s triangle argument bounds any f32 adapter against the CPU by
/// twice that; the deadbands' switches are where a rounding could part the paths,
/// and the bound holds across them. No GPU needed.
#[test]
fn the_pi_forms_stay_within_the_second_tier_budget() {
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(3000);
    let instances = pi_form_instances(&study, 64);
    let p32 = crate::kernel::pack_setpoints::<f32>(&sp);
    let p64 = crate::kernel::pack_setpoints::<f64>(&sp);
    type Get = fn(&RunMetrics) -> f64;
    let metrics: [(&str, Get); 4] = [
        ("mean_power_w", |m| m.mean_power_w),
        ("mean_abs_error_sum_mm", |m| m.mean_abs_error_sum_mm),
        ("rms_pose_error.z_mm", |m| m.rms_pose_error.z_mm),
        ("rms_pose_error.x_mm", |m| m.rms_pose_error.x_mm),
    ];
    let mut failures = Vec::new();
    for (label, run) in pi_form_runs(&study) {
        let a = crate::kernel::run_instances::<f32, 48>(&run, &instances, &sp, &p32);
        let b = crate::kernel::run_instances::<f64, 48>(&run, &instances, &sp, &p64);
        for (name, get) in &metrics {
            let (mut worst, mut at) = (0.0f64, 0);
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                let d = (get(x) - get(y)).abs() / get(y).abs().max(1e-9);
                if d > worst {
                    (worst, at) = (d, i);
                }
            }
            eprintln!("PI, {label} {name}: worst f32 vs f64 {worst:.2e} (instance {at})");
            if worst > F32_VS_F64_PER_INSTANCE {
                failures.push(format!("PI, {label} {name}: instance {at}: {worst:.2e}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
