use super::*;
use crate::model::controller::Law;
use crate::model::kinematics;
use crate::model::platform_dynamics::leg_space_mass;
use crate::study::Study;

/// The paper study started on its first set-point (its `[initial]` offset removed), so
/// that the first hold is a state of rest these closed forms hold in.
fn paper() -> Study {
    let mut t: toml::Table = toml::from_str(include_str!("../../../studies/paper.toml")).unwrap();
    t.remove("initial");
    Study::parse(
        &toml::to_string(&t).unwrap(),
        std::path::Path::new("studies/paper.toml"),
    )
    .unwrap()
}

fn body(study: &Study) -> BodyParams {
    study_body(&study.nominal_instance(), study.com_offset_m)
}

/// The paper's path cut to its first `seconds`.
fn short(study: &Study, seconds: f64) -> Setpoints {
    let sp = study.setpoints().unwrap();
    sp.truncated((seconds / study.dt_s).round() as usize + 1)
}

fn run(study: &Study, law: Law, sp: &Setpoints, substeps: u32) -> CoupledRun {
    simulate(
        &study.law_scenario(law),
        sp,
        &body(study),
        study.gravity_m_s2,
        substeps,
        Record::Every,
    )
    .unwrap()
}

/// In the first hold every leg is at rest on its set-point, held by its self-locking
/// screw: the legs carry exactly the gravity wrench mapped through the Jacobian,
/// `F = J⁻ᵀ (−W_g)`, computed here from the leg vectors at the pose (1e-9 N), and
/// that is the decoupled kernel's load there too.
#[test]
fn at_rest_the_legs_carry_the_gravity_wrench() {
    let study = paper();
    let sp = short(&study, 0.2);
    let c = run(&study, Law::Pi, &sp, 2);
    let (_, dec) = crate::kernel::simulate::<f64>(&study.law_scenario(Law::Pi), &sp, Record::Every);
    let joints = study.geometry.joints();
    let m = study.payload_kg;
    let g = study.gravity_m_s2;
    for (k, st) in c.trace.steps.iter().enumerate().step_by(50) {
        let pose = sp.pose[k];
        let (q, rp) = kinematics::leg_vectors(&joints, &pose);
        let rot = kinematics::rotation(pose[3], pose[4], pose[5]);
        let r: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| rot[i][j] * study.com_offset_m[j]).sum());
        // Σ F_i q̂_i = −M g ẑ... the legs hold the weight: Σ f_i = M g₀ ẑ, Σ (R p_i) × f_i = r × M g₀ ẑ
        let wrench = [0.0, 0.0, m * g, r[1] * m * g, -r[0] * m * g, 0.0];
        let mut jt = [[0.0; 6]; 6];
        for i in 0..6 {
            let l = kinematics::norm(q[i]);
            let u = kinematics::scale(q[i], 1.0 / l);
            let mom = kinematics::cross(rp[i], u);
            for c in 0..3 {
                jt[c][i] = u[c];
                jt[3 + c][i] = mom[c];
            }
        }
        let f = solve6(jt, wrench).unwrap();
        for i in 0..6 {
            assert!((st.v_mm_s[i]).abs() < 1e-9, "step {k} leg {i} moves");
            assert!(
                (-st.load_n[i] - f[i]).abs() < 1e-9,
                "step {k} leg {i}: {} vs {}",
                -st.load_n[i],
                f[i]
            );
            assert!((st.load_n[i] - dec.steps[k].load_n[i]).abs() < 1e-9);
        }
    }
}

/// A small vertical oscillation of a point mass M at the centre of the joint plane on
/// the symmetric platform, level on its axis, legs with springs k and held by a
/// constant drive at z₀ (no gravity, no damping, no friction): every leg has the
/// same vertical direction cosine u_z, the motion stays vertical, and its frequency
/// is the closed form ω² = 6 k u_z² / (M + 6 m u_z²) (each leg's share of the mass
/// M/(6 u_z²), see the leg-space mass's tests). Over one period x(t) follows
/// δ cos(ω t) to 1e-4 of δ (δ = 1 µm; RK4 at 0.125 ms).
#[test]
fn a_vertical_oscillation_of_a_centred_mass_has_its_closed_form() {
    let mut study = paper();
    study.friction = crate::model::friction::FrictionParams::none();
    study.disturbance_amplitude_n = 0.0;
    let (m, k_spring, mass) = (5.0, 2.0e4, 3.0);
    study.actuator = Actuator {
        m,
        b: 0.0,
        k: k_spring,
        f_max: 150.0,
    };
    let sc = study.law_scenario(Law::Pi);
    let point = BodyParams::point_mass(mass, [0.0; 3]);
    let lp = CoupledLoop::new(&sc.run, &sc.instance, &point, 0.0).unwrap();
    let z0 = 0.48;
    let level = [0.0, 0.0, z0, 0.0, 0.0, 0.0];
    let joints = study.geometry.joints();
    let l0 = kinematics::leg_lengths(&joints, &level);
    let u: [f64; 6] = std::array::from_fn(|i| k_spring * (l0[i] - joints.stroke_min));
    let jac = kinematics::jacobian(&joints, &level);
    let uz = jac[0][2];
    let omega = (6.0 * k_spring * uz * uz / (mass + 6.0 * m * uz * uz)).sqrt();
    let delta = 1e-6;
    let mut s = State::at_rest([0.0, 0.0, z0 + delta, 0.0, 0.0, 0.0]);
    let h = 1.25e-4;
    let n = (2.0 * std::f64::consts::PI / omega / h).round() as usize;
    let mut stuck = [false; 6];
    let mut worst = 0.0f64;
    for j in 0..n {
        s = lp.substep(j as f64 * h, h, &s, &u, &mut stuck).unwrap();
        let t = (j + 1) as f64 * h;
        let want = delta * (omega * t).cos();
        worst = worst.max((s.pose[2] - z0 - want).abs());
        assert!(s.pose[0].abs() < 1e-15 && s.pose[1].abs() < 1e-15 && s.pose[3].abs() < 1e-12);
    }
    println!(
        "ω = {omega:.4} rad/s, u_z = {uz:.5}: largest departure {:.3e} of δ",
        worst / delta
    );
    assert!(worst < 1e-4 * delta, "{worst:e}");
}

/// Without friction and damping, under constant drive forces u_i and gravity, the
/// energy of body and actuators (kinetic, gravity, springs) less the drives' work
/// Σ u_i (l_i − l_i(0)) (exact for a held force) stays constant to RK4's error: over
/// 2 s of a rotating, translating motion it changes by less than 1e-8 of the kinetic
/// energy at 0.25 ms and 1 ms steps (measured 1.2e-9 and 5.1e-9: the rounding floor of
/// a 15 J potential over 8000 steps, 1e-11 J, is of that size), and a coarse 8 ms step
/// shows RK4's own error above that floor.
#[test]
fn the_energy_balances_the_drives_work_without_friction() {
    let mut study = paper();
    study.friction = crate::model::friction::FrictionParams::none();
    study.disturbance_amplitude_n = 0.0;
    study.actuator.b = 0.0;
    study.actuator.k = 300.0;
    let sc = study.law_scenario(Law::Pi);
    let b = BodyParams::paper();
    let lp = CoupledLoop::new(&sc.run, &sc.instance, &b, study.gravity_m_s2).unwrap();
    let rigid = b.rigid_body().unwrap();
    let energy = |s: &State| {
        let ls = lp.platform.leg_space(s).unwrap();
        let ml = leg_space_mass(&lp.joints, &rigid, &s.pose).unwrap();
        let l = ls.rates_m_s;
        let kin: f64 = (0..6)
            .map(|i| 0.5 * l[i] * ((0..6).map(|j| ml[i][j] * l[j]).sum::<f64>() + study.actuator.m * l[i]))
            .sum();
        let e = lp.platform.energy(s);
        let springs: f64 = ls
            .lengths_m
            .iter()
            .map(|x| 0.5 * study.actuator.k * (x - lp.joints.stroke_min).powi(2))
            .sum();
        (kin, e.gravity_j + springs, ls.lengths_m)
    };
    let s0 = State {
        pose: [0.005, -0.004, 0.48, 0.03, -0.02, 0.04],
        velocity_m_s: [0.02, -0.01, 0.015],
        omega_rad_s: [0.2, -0.3, 0.1],
    };
    let (k0, p0, l0) = energy(&s0);
    let hold = lp
        .platform
        .inverse_dynamics(&s0.pose, &[0.0; 6], &[0.0; 6])
        .unwrap()
        .body_n;
    let u: [f64; 6] = std::array::from_fn(|i| hold[i] + study.actuator.k * (l0[i] - lp.joints.stroke_min));
    let drift = |h: f64| {
        let mut s = s0;
        let mut stuck = [false; 6];
        let mut worst = 0.0f64;
        for j in 0..(2.0 / h).round() as usize {
            s = lp.substep(j as f64 * h, h, &s, &u, &mut stuck).unwrap();
            let (k, p, l) = energy(&s);
            let work: f64 = (0..6).map(|i| u[i] * (l[i] - l0[i])).sum();
            worst = worst.max((k + p - work - k0 - p0).abs());
        }
        worst / k0
    };
    let (fine, mid, coarse) = (drift(2.5e-4), drift(1e-3), drift(8e-3));
    println!(
        "energy drift over 2 s: {fine:.3e} at 0.25 ms, {mid:.3e} at 1 ms, {coarse:.3e} at 8 ms (of the kinetic energy {k0:.4e} J)"
    );
    assert!(fine < 1e-8 && mid < 1e-8, "{fine:e} {mid:e}");
    assert!(coarse > mid, "{coarse:e}");
}

/// The closed loop on the paper's path (its first 1.5 s: the hold and the start of
/// the first sweep, with stick–slip under both laws) converges as its step is refined.
/// The stick events are located to 1/32 of a substep (first order there), so the
/// convergence is not regular; the printed differences to 32 substeps per control
/// period are the reference's accuracy at 8 (its step): measured under PI 8.5e-7 mm
/// of a leg's length (8.5e-6 at 2 substeps), under the chattering SMC 0.016 mm (0.023
/// at 2) and 2.6e-3 mm of its 0.667 mm mean accumulated error; asserted below 25 µm,
/// no worse than at 2, and 4e-3 mm of the mean.
#[test]
fn the_closed_loop_converges_in_the_step_size() {
    let study = paper();
    let sp = short(&study, 1.5);
    for law in [Law::Pi, Law::Smc] {
        let runs: Vec<CoupledRun> = [2, 8, 32].iter().map(|&n| run(&study, law, &sp, n)).collect();
        let gap = |a: &CoupledRun, b: &CoupledRun| {
            a.trace
                .steps
                .iter()
                .zip(&b.trace.steps)
                .flat_map(|(x, y)| (0..6).map(move |i| (x.l_mm[i] - y.l_mm[i]).abs()))
                .fold(0.0, f64::max)
        };
        let (g2, g8) = (gap(&runs[0], &runs[2]), gap(&runs[1], &runs[2]));
        let mean = |r: &CoupledRun| r.metrics.mean_abs_error_sum_mm;
        println!(
            "{law:?}: largest leg-length difference to 32 substeps: {g2:.3e} mm at 2, {g8:.3e} mm at 8; mean accumulated error {:.6} / {:.6} / {:.6} mm",
            mean(&runs[0]),
            mean(&runs[1]),
            mean(&runs[2])
        );
        assert!(g8 < 2.5e-2 && g8 <= g2, "{law:?}: {g2:e}, {g8:e} mm");
        assert!((mean(&runs[1]) - mean(&runs[2])).abs() < 4e-3, "{law:?}");
    }
}

/// A point mass with no rotational inertia is the body the decoupled load assumes;
/// the kernel's load is the coupled one at the set-point pose and acceleration
/// (exactly, to 3e-14 N: `platform_dynamics`' tests), so in closed loop the two differ
/// by what the actual motion changes. Without friction and noise, on the first 3 s of
/// the paper's path under PI, the errors differ by well under the errors (measured
/// 0.08 of 1.43 mm), and the loads' run means agree to 0.5 N (measured 0.26 N: the
/// inertial part would average to the change of momentum, but the trace samples it at
/// the start of each period, right after the duty steps); the instantaneous loads
/// differ by up to 4 N
/// (measured 4.05 N): each duty step jerks the legs, and the body's inertia answers
/// at once, which the set-point load cannot show. With the study's friction the
/// stick–slip adds to it.
#[test]
fn the_coupled_load_is_the_decoupled_one_for_a_point_mass_up_to_the_tracking_error() {
    let study = paper();
    for smooth in [true, false] {
        let mut s2 = study.clone();
        s2.com_offset_m = [0.0; 3];
        if smooth {
            s2.friction = crate::model::friction::FrictionParams::none();
            s2.sensor_noise_counts = 0.0;
        }
        let sp2 = short(&s2, 3.0);
        let sc = s2.law_scenario(Law::Pi);
        let body = BodyParams::point_mass(study.payload_kg, [0.0; 3]);
        let c = simulate(&sc, &sp2, &body, study.gravity_m_s2, 8, Record::Every).unwrap();
        let (_, d) = crate::kernel::simulate::<f64>(&sc, &sp2, Record::Every);
        let (mut dl, mut de, mut emax) = (0.0f64, 0.0f64, 0.0f64);
        let mut mean_gap = [0.0f64; 6];
        for (a, b) in c.trace.steps.iter().zip(&d.steps) {
            for i in 0..6 {
                dl = dl.max((a.load_n[i] - b.load_n[i]).abs());
                de = de.max((a.e_mm[i] - b.e_mm[i]).abs());
                emax = emax.max(b.e_mm[i].abs());
                mean_gap[i] += (a.load_n[i] - b.load_n[i]) / d.steps.len() as f64;
            }
        }
        let mg = mean_gap.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        println!(
            "{}: load gap {dl:.4} N (run means {mg:.4} N), error gap {de:.4} mm (errors up to {emax:.3} mm)",
            if smooth {
                "no friction, no noise"
            } else {
                "the study's friction and noise"
            }
        );
        if smooth {
            assert!(dl < 5.0 && mg < 0.5, "{dl} {mg}");
            assert!(de < 0.1 * emax, "{de} vs {emax}");
        } else {
            assert!(dl > 0.2, "{dl}");
        }
    }
}

/// The decoupled model's distance from the coupled reference on the paper's whole
/// path under PI and SMC, printed figure by figure. It fails if the gap grows: the
/// largest per-leg error difference and thread-load difference must stay within
/// their values measured when this test was written (below) plus 10 % (a margin for
/// a change of the plant or the controllers that moves the gap a little without
/// making the decoupled model worse; a larger growth is a finding to look at).
#[test]
fn the_gap_on_the_paper_path_does_not_grow() {
    // the paper study as it is, its initial offset included
    let study = Study::parse(
        include_str!("../../../studies/paper.toml"),
        std::path::Path::new("studies/paper.toml"),
    )
    .unwrap();
    let sp = study.setpoints().unwrap();
    let gap = coupling_gap(&study, &sp, REFERENCE_SUBSTEPS).unwrap();
    // measured: PI, SMC (mm; N)
    let measured = [
        ("pi", PI_ERROR_GAP_MM, PI_LOAD_GAP_N),
        ("smc", SMC_ERROR_GAP_MM, SMC_LOAD_GAP_N),
    ];
    for l in &gap.laws {
        for f in &l.figures {
            println!(
                "{} {}: decoupled {:.5}, coupled {:.5}",
                l.controller, f.figure, f.decoupled, f.coupled
            );
        }
        println!(
            "{}: largest per-leg error gap {:.5} mm, thread-load gap {:.5} N (largest load {:.3} N)",
            l.controller, l.max_leg_error_gap_mm, l.max_thread_load_gap_n, l.max_thread_load_n
        );
        let (_, e, n) = measured.iter().find(|m| m.0 == l.controller).unwrap();
        assert!(
            l.max_leg_error_gap_mm <= 1.1 * e,
            "{}: {} mm",
            l.controller,
            l.max_leg_error_gap_mm
        );
        assert!(
            l.max_thread_load_gap_n <= 1.1 * n,
            "{}: {} N",
            l.controller,
            l.max_thread_load_gap_n
        );
        assert!(l.max_leg_error_gap_mm > 0.0 && l.max_thread_load_gap_n > 0.0);
    }
    for t in &gap.targets {
        println!(
            "{}: paper {}; decoupled {} ({}); coupled {} ({})",
            t.target, t.paper, t.decoupled, t.decoupled_met, t.coupled, t.coupled_met
        );
    }
    assert_eq!(gap.targets.len(), 10);
}

/// The gaps on the paper's path as measured on the paper study with its screw and its
/// initial offset (8 substeps): PI 0.3198 mm and 6.19 N, SMC 0.2578 mm and 307.3 N
/// (the SMC's chattering duty jerks
/// the legs every period, and the body answers each jerk with its inertia through
/// M_l; the decoupled load cannot).
const PI_ERROR_GAP_MM: f64 = 0.3198;
const PI_LOAD_GAP_N: f64 = 6.19;
const SMC_ERROR_GAP_MM: f64 = 0.2578;
const SMC_LOAD_GAP_N: f64 = 307.3;
