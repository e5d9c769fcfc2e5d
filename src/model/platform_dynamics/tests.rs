use super::*;
use crate::model::geometry::{paper_geometry, Geometry, JointLayout};
use crate::model::trajectory::{self, InspectionPath, PoseSpline, Trajectory};

const G0: f64 = 9.81;

fn actuator(m: f64, b: f64, k: f64) -> Actuator<f64> {
    Actuator {
        m,
        b,
        k,
        f_max: 150.0,
    }
}

fn paper_joints() -> Joints<f64> {
    paper_geometry().joints()
}

/// A platform of no symmetry, from explicit joint lists (m).
fn asymmetric_geometry() -> Geometry {
    Geometry {
        layout: JointLayout::Explicit {
            base_m: [
                [0.165, 0.030, 0.000],
                [-0.060, 0.170, 0.010],
                [-0.110, 0.120, -0.005],
                [-0.120, -0.110, 0.000],
                [-0.040, -0.160, 0.004],
                [0.150, -0.070, 0.000],
            ],
            platform_m: [
                [0.100, 0.085, 0.000],
                [0.020, 0.125, -0.004],
                [-0.130, 0.030, 0.000],
                [-0.110, -0.060, 0.006],
                [0.010, -0.135, 0.000],
                [0.115, -0.050, 0.002],
            ],
        },
        home_height_m: 0.47,
        stroke_min_m: 0.3948,
        stroke_max_m: 0.598,
    }
}

fn plant(joints: Joints<f64>, body: &BodyParams, act: Actuator<f64>, g: f64) -> CoupledPlatform {
    CoupledPlatform::new(joints, body, act, g).unwrap()
}

/// The actuator forces that hold `pose` at rest.
fn holding_drive(p: &CoupledPlatform, pose: &Pose<f64>) -> [f64; 6] {
    p.inverse_dynamics(pose, &[0.0; 6], &[0.0; 6]).unwrap().actuator_n
}

fn run(p: &CoupledPlatform, s0: State, drive: [f64; 6], h: f64, steps: usize) -> State {
    let mut s = s0;
    for k in 0..steps {
        s = p.rk4_step(&s, k as f64 * h, h, &|_| drive, None).unwrap();
    }
    s
}

fn pose_gap(a: &State, b: &State) -> f64 {
    (0..6).map(|k| (a.pose[k] - b.pose[k]).abs()).fold(0.0, f64::max)
}

/// The combined body of the paper's split (1 kg disc + 2 kg box) has the study's
/// 3 kg at 40 mm, and the parallel-axis sums are those of the parts.
#[test]
fn the_paper_body_weighs_what_the_study_does_and_sums_its_inertia() {
    let b = BodyParams::paper().rigid_body().unwrap();
    assert!((b.mass_kg - 3.0).abs() < 1e-15);
    assert!(b.com_m[0] == 0.0 && b.com_m[1] == 0.0 && (b.com_m[2] - 0.04).abs() < 1e-15);
    // Ixx: disc m r²/4 + 1 kg at 40 mm + box (0.1² + 0.15²)/12·2 + 2 kg at 20 mm
    let want_xx =
        0.15f64.powi(2) / 4.0 + 0.04f64.powi(2) + 2.0 * (0.01 + 0.0225) / 12.0 + 2.0 * 0.02f64.powi(2);
    let want_zz = 0.15f64.powi(2) / 2.0 + 2.0 * 0.02 / 12.0;
    assert!(
        (b.inertia_kg_m2[0][0] - want_xx).abs() < 1e-15,
        "{:?}",
        b.inertia_kg_m2
    );
    assert!((b.inertia_kg_m2[1][1] - want_xx).abs() < 1e-15);
    assert!((b.inertia_kg_m2[2][2] - want_zz).abs() < 1e-15);
    // a lone point mass has no inertia about itself; a plate and an off-axis point
    // give the product of inertia −μ x y, μ = m₁m₂/(m₁ + m₂) the reduced mass
    let lone = BodyParams::point_mass(2.0, [0.03, 0.02, 0.0])
        .rigid_body()
        .unwrap();
    assert!(
        lone.inertia_kg_m2.iter().flatten().all(|v| v.abs() < 1e-18),
        "{lone:?}"
    );
    let pair = BodyParams {
        plate_mass_kg: 1.0,
        plate_radius_m: 0.0,
        ..BodyParams::point_mass(2.0, [0.03, 0.02, 0.0])
    }
    .rigid_body()
    .unwrap();
    let mu = 2.0 / 3.0;
    assert!(
        (pair.inertia_kg_m2[0][1] - (-mu * 0.03 * 0.02)).abs() < 1e-18,
        "{pair:?}"
    );
    assert!((pair.inertia_kg_m2[2][2] - mu * (0.03f64.powi(2) + 0.02f64.powi(2))).abs() < 1e-18);
}

#[test]
fn bad_body_and_actuator_parameters_are_refused_by_name() {
    let cases: Vec<(BodyParams, &str)> = vec![
        (
            BodyParams {
                plate_mass_kg: -1.0,
                ..BodyParams::paper()
            },
            "plate_mass_kg",
        ),
        (
            BodyParams {
                plate_radius_m: f64::NAN,
                ..BodyParams::paper()
            },
            "plate_radius_m",
        ),
        (
            BodyParams::point_mass(0.0, [0.0; 3]),
            "plate_mass_kg + payload_mass_kg",
        ),
        (
            BodyParams {
                payload_com_m: [0.0, f64::INFINITY, 0.0],
                ..BodyParams::paper()
            },
            "payload_com_m",
        ),
        (
            BodyParams {
                payload_inertia_kg_m2: [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                ..BodyParams::paper()
            },
            "payload_inertia_kg_m2",
        ),
        (
            BodyParams {
                payload_inertia_kg_m2: [[1.0, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 1.0]],
                ..BodyParams::paper()
            },
            "payload_inertia_kg_m2",
        ),
        (
            BodyParams {
                payload_inertia_kg_m2: [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                ..BodyParams::paper()
            },
            "payload_inertia_kg_m2",
        ),
    ];
    for (body, field) in cases {
        match body.rigid_body() {
            Err(DynamicsError::Parameter { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    for (act, field) in [
        (actuator(-5.0, 0.0, 0.0), "actuator.mass_kg"),
        (actuator(5.0, f64::NAN, 0.0), "actuator.damping_n_s_per_m"),
        (actuator(5.0, 0.0, -1.0), "actuator.stiffness_n_per_m"),
    ] {
        let err = CoupledPlatform::new(paper_joints(), &BodyParams::paper(), act, G0).unwrap_err();
        assert!(err.to_string().contains(field), "{err}");
    }
}

/// `E` against the angular velocity `Ṙ Rᵀ` of [`kinematics::rotation_rates`], `Ė`
/// against its derivative `ω̇` (`[ω̇]× = R̈ Rᵀ + Ṙ Ṙᵀ`), and `E⁻¹` against `E`.
#[test]
fn the_euler_map_gives_the_angular_velocity_and_is_refused_near_the_singularity() {
    let angles = [0.4, -0.7, 0.3];
    let rate = [0.5, -0.2, 0.8];
    let acc = [-0.3, 0.6, 0.1];
    let [r, r1, r2] = kinematics::rotation_rates(angles, rate, acc);
    let (e, edot) = euler_map(angles[0], angles[1], rate);
    let w = mat_vec(&e, rate);
    let wd = add(mat_vec(&e, acc), mat_vec(&edot, rate));
    let s = mat_mul(&r1, &transpose(&r));
    let sd = {
        let a = mat_mul(&r2, &transpose(&r));
        let b = mat_mul(&r1, &transpose(&r1));
        std::array::from_fn::<[f64; 3], 3, _>(|i| std::array::from_fn(|j| a[i][j] + b[i][j]))
    };
    for (got, m) in [(w, s), (wd, sd)] {
        let want = [m[2][1], m[0][2], m[1][0]];
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-14, "{got:?} vs {want:?}");
        }
    }
    let pose = [0.0, 0.0, 0.48, angles[0], angles[1], angles[2]];
    let back = euler_rates(&pose, w).unwrap();
    for k in 0..3 {
        assert!((back[k] - rate[k]).abs() < 1e-14);
    }
    for beta in [89.5f64, -89.5, 90.0, -90.0] {
        let pose = [0.0, 0.0, 0.48, 0.1, beta.to_radians(), 0.0];
        match euler_rates(&pose, [0.0; 3]) {
            Err(DynamicsError::EulerSingularity { beta_deg, .. }) => {
                assert!((beta_deg - beta).abs() < 1e-9)
            }
            other => panic!("β = {beta}°: {other:?}"),
        }
    }
    assert!(euler_rates(&[0.0, 0.0, 0.48, 0.0, 88.9f64.to_radians(), 0.0], [0.1; 3]).is_ok());
    // the plant refuses it too, with an error, not a panic
    let p = plant(paper_joints(), &BodyParams::paper(), actuator(5.0, 0.0, 0.0), G0);
    let s = State::at_rest([0.0, 0.0, 0.48, 0.0, 90f64.to_radians(), 0.0]);
    let err = p.advance(&s, [0.0; 6], 1e-3, 2, None).unwrap_err();
    assert!(err.to_string().contains("Euler singularity"), "{err}");
    assert!(p.inverse_dynamics(&s.pose, &[0.0; 6], &[0.0; 6]).is_err());
}

/// The closed-form `J̇ ν` against the central difference of `J` along the motion,
/// `(J(a + ȧ h) − J(a − ȧ h)) ν / 2h`, on a moving, turning state (and `l̈ = J ν̇ + J̇ν`
/// against the lengths' second difference in the inverse-dynamics test).
#[test]
fn the_closed_form_jdot_matches_finite_differences_of_the_jacobian() {
    for joints in [paper_joints(), asymmetric_geometry().joints()] {
        let p = plant(joints, &BodyParams::paper(), actuator(5.0, 0.0, 0.0), G0);
        let s = State {
            pose: [0.01, -0.02, 0.49, 0.2, -0.15, 0.1],
            velocity_m_s: [0.05, -0.03, 0.04],
            omega_rad_s: [0.4, -0.3, 0.5],
        };
        let theta = euler_rates(&s.pose, s.omega_rad_s).unwrap();
        let rate = [
            s.velocity_m_s[0],
            s.velocity_m_s[1],
            s.velocity_m_s[2],
            theta[0],
            theta[1],
            theta[2],
        ];
        let nu = [
            s.velocity_m_s[0],
            s.velocity_m_s[1],
            s.velocity_m_s[2],
            s.omega_rad_s[0],
            s.omega_rad_s[1],
            s.omega_rad_s[2],
        ];
        let h = 1e-5;
        let shifted = |sign: f64| -> Pose<f64> { std::array::from_fn(|k| s.pose[k] + sign * h * rate[k]) };
        let (jp, jm) = (
            kinematics::jacobian(&joints, &shifted(1.0)),
            kinematics::jacobian(&joints, &shifted(-1.0)),
        );
        let got = p.jdot_nu(&s);
        for i in 0..6 {
            let want: f64 = (0..6).map(|k| (jp[i][k] - jm[i][k]) / (2.0 * h) * nu[k]).sum();
            assert!((got[i] - want).abs() < 1e-8, "leg {i}: {} vs {want}", got[i]);
        }
    }
}

/// At rest, at several poses (tilted ones included) of the paper's platform and of an
/// asymmetric one, the legs' forces balance the weight — checked with the leg vectors
/// directly, not through J: Σ F_i q̂_i = M g₀ ẑ and Σ (R p_i − R c) × F_i q̂_i = 0 — and
/// the forward plant started at rest with those forces held stays there: drift below
/// 1e-9 m and 1e-9 rad over 1 s (with no damping to hide a wrong force).
#[test]
fn statics_hold_the_gravity_wrench_and_the_platform_stays_at_rest() {
    let poses = [
        [0.0, 0.0, 0.48, 0.0, 0.0, 0.0],
        [0.02, -0.01, 0.5, 0.1, -0.12, 0.08],
        [-0.03, 0.025, 0.46, -0.2, 0.15, -0.1],
    ];
    for (name, joints) in [
        ("paper", paper_joints()),
        ("asymmetric", asymmetric_geometry().joints()),
    ] {
        for act in [actuator(5.0, 0.0, 0.0), actuator(5.0, 0.0, 300.0)] {
            let p = plant(joints, &BodyParams::paper(), act, G0);
            for pose in poses {
                let f = p.inverse_dynamics(&pose, &[0.0; 6], &[0.0; 6]).unwrap();
                let (q, rp) = kinematics::leg_vectors(&joints, &pose);
                let r = mat_vec(&kinematics::rotation(pose[3], pose[4], pose[5]), p.body.com_m);
                let mut force = [0.0; 3];
                let mut moment = [0.0; 3];
                for i in 0..6 {
                    let fi = scale(q[i], f.body_n[i] / norm(q[i]));
                    force = add(force, fi);
                    moment = add(moment, cross(kinematics::sub(rp[i], r), fi));
                }
                let w = p.body.mass_kg * G0;
                assert!(
                    force[0].abs() < 1e-10 && force[1].abs() < 1e-10 && (force[2] - w).abs() < 1e-10,
                    "{name} {pose:?}: Σf = {force:?}"
                );
                assert!(
                    moment.iter().all(|m| m.abs() < 1e-11),
                    "{name} {pose:?}: {moment:?}"
                );
                // the actuators also carry their springs
                let (l, _) = p.legs(&State::at_rest(pose));
                for i in 0..6 {
                    let want = f.body_n[i] + act.k * (l[i] - joints.stroke_min);
                    assert!((f.actuator_n[i] - want).abs() < 1e-12);
                }
                let s0 = State::at_rest(pose);
                let s1 = run(&p, s0, f.actuator_n, 5e-4, 2000);
                let drift = pose_gap(&s0, &s1);
                assert!(drift < 1e-9, "{name} {pose:?}: drifted {drift:e}");
                // one wrong newton on one leg is seen
                let mut wrong = f.actuator_n;
                wrong[2] += 1.0;
                let s2 = run(&p, s0, wrong, 5e-4, 2000);
                assert!(pose_gap(&s0, &s2) > 1e-4, "{name}: a 1 N error went unseen");
            }
        }
    }
}

/// With gravity off, no damping, a spring on each leg about its home length (so home
/// is the equilibrium, the legs unloaded) and zero drive, a small vertical motion of
/// the symmetric platform stays vertical with all six legs equal, and oscillates at
/// the closed-form ω = √(6 k u_z² / (M + 6 m u_z²)), u_z = q̂_z at home: the period
/// from interpolated zero crossings over 10 cycles within 1e-6 relative.
#[test]
fn a_vertical_oscillation_has_the_closed_form_frequency() {
    let mut joints = paper_joints();
    let home = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
    let (q, _) = kinematics::leg_vectors(&joints, &home);
    joints.stroke_min = norm(q[0]); // spring's rest length = home length
    joints.stroke_max = 0.6;
    let (k, m) = (2000.0, 5.0);
    let p = plant(joints, &BodyParams::paper(), actuator(m, 0.0, k), 0.0);
    let uz = q[0][2] / norm(q[0]);
    let big_m = p.body.mass_kg;
    let omega = (6.0 * k * uz * uz / (big_m + 6.0 * m * uz * uz)).sqrt();
    let period = 2.0 * std::f64::consts::PI / omega;
    let amp = 1e-5;
    let mut s = State {
        velocity_m_s: [0.0, 0.0, amp * omega],
        ..State::at_rest(home)
    };
    let h = period / 2000.0;
    let mut crossings = Vec::new();
    let mut t = 0.0;
    let mut z_prev: f64 = 0.0;
    while crossings.len() < 21 {
        let s1 = run(&p, s, [0.0; 6], h, 1);
        let z1 = s1.pose[2] - 0.48;
        if t > 0.0 && z_prev.signum() != z1.signum() {
            crossings.push(t + h * z_prev / (z_prev - z1));
        }
        let (l, _) = p.legs(&s1);
        assert!(l.iter().all(|li| (li - l[0]).abs() < 1e-14), "legs differ: {l:?}");
        assert!(
            s1.pose[0].abs() < 1e-15
                && s1.pose[1].abs() < 1e-15
                && s1.pose[3..].iter().all(|a| a.abs() < 1e-13),
            "left the vertical: {:?}",
            s1.pose
        );
        s = s1;
        z_prev = z1;
        t += h;
    }
    let measured = (crossings[20] - crossings[0]) / 10.0;
    let rel = (measured - period).abs() / period;
    println!("vertical oscillation: period {measured:.9} s, closed form {period:.9} s, rel {rel:.1e}");
    assert!(rel < 1e-6, "period {measured} vs {period}");
    // the actuators' mass is in it: without it the period would be this much shorter
    let bare = 2.0 * std::f64::consts::PI / (6.0 * k * uz * uz / big_m).sqrt();
    assert!((measured - bare).abs() / period > 0.1);
}

/// Pure vertical motion under gravity, springs and a constant drive equals the
/// one-degree-of-freedom closed form, all legs equal:
/// `(M + 6 m u_z²) z̈ = 6 u_z F_d − M g₀ − 6 m u_z (J̇ν)`, `F_d = F₀ − k x − b l̇`,
/// `(J̇ν) = ż² (1 − u_z²)/l`, integrated by its own RK4: z within 1e-12 m over 0.5 s.
#[test]
fn pure_vertical_motion_reduces_to_the_closed_form() {
    let joints = paper_joints();
    let (m, b, k) = (5.0, 40.0, 500.0);
    let p = plant(joints, &BodyParams::paper(), actuator(m, b, k), G0);
    let big_m = p.body.mass_kg;
    // every leg has the same horizontal reach ρ at the symmetric layout
    let home = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
    let (q, _) = kinematics::leg_vectors(&joints, &home);
    let rho = (q[0][0].powi(2) + q[0][1].powi(2)).sqrt();
    for i in 1..6 {
        assert!(((q[i][0].powi(2) + q[i][1].powi(2)).sqrt() - rho).abs() < 1e-15);
    }
    let f0 = 70.0; // more than holds it (about 56 N): the platform rises
    let zdd = |z: f64, zd: f64| {
        let l = (rho * rho + z * z).sqrt();
        let uz = z / l;
        let fd = f0 - k * (l - joints.stroke_min) - b * uz * zd;
        let jdn = zd * zd * (1.0 - uz * uz) / l;
        (6.0 * uz * fd - big_m * G0 - 6.0 * m * uz * jdn) / (big_m + 6.0 * m * uz * uz)
    };
    let h = 1e-3;
    let (mut z, mut zd) = (0.48, 0.0);
    let mut s = State::at_rest(home);
    for step in 0..500 {
        let (k1x, k1v) = (zd, zdd(z, zd));
        let (k2x, k2v) = (zd + 0.5 * h * k1v, zdd(z + 0.5 * h * k1x, zd + 0.5 * h * k1v));
        let (k3x, k3v) = (zd + 0.5 * h * k2v, zdd(z + 0.5 * h * k2x, zd + 0.5 * h * k2v));
        let (k4x, k4v) = (zd + h * k3v, zdd(z + h * k3x, zd + h * k3v));
        z += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        zd += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        s = p.advance(&s, [f0 / 150.0; 6], h, 1, None).unwrap().state;
        assert!((s.pose[2] - z).abs() < 1e-12, "step {step}: {} vs {z}", s.pose[2]);
        assert!((s.velocity_m_s[2] - zd).abs() < 1e-10);
    }
    assert!(z - 0.48 > 1e-3, "it moved: {} mm", (z - 0.48) * 1e3);
}

/// A state that rotates and translates, for the energy and convergence tests.
fn moving_state() -> State {
    State {
        pose: [0.01, -0.005, 0.485, 0.05, -0.08, 0.06],
        velocity_m_s: [0.02, -0.015, 0.01],
        omega_rad_s: [0.3, -0.2, 0.4],
    }
}

/// Without damping or friction the total energy is conserved to 1e-7 of the motion's
/// kinetic energy over 3 s at 1 ms periods of 8 substeps, both with zero drive (no
/// gravity, no springs: the body and the actuators' masses coast, turning) and with
/// springs, gravity and constant leg forces F₀ (potential −Σ F₀ l_i) that hold a
/// tilted pose; with damping it never increases from one step to the next.
#[test]
fn energy_is_conserved_without_damping_and_never_increases_with_it() {
    for joints in [paper_joints(), asymmetric_geometry().joints()] {
        for coasting in [true, false] {
            let (k, g) = if coasting { (0.0, 0.0) } else { (3000.0, G0) };
            let p = plant(joints, &BodyParams::paper(), actuator(5.0, 0.0, k), g);
            let mut s0 = moving_state();
            let drive = if coasting {
                s0.velocity_m_s = scale(s0.velocity_m_s, 0.1);
                s0.omega_rad_s = scale(s0.omega_rad_s, 0.1);
                [0.0; 6]
            } else {
                holding_drive(&p, &s0.pose)
            };
            let total = |s: &State| {
                let (l, _) = p.legs(s);
                p.energy(s).total_j() - (0..6).map(|i| drive[i] * l[i]).sum::<f64>()
            };
            let mut s = s0;
            let e0 = total(&s);
            let ke0 = p.energy(&s).kinetic_body_j + p.energy(&s).kinetic_actuators_j;
            let mut worst = 0.0f64;
            for _ in 0..3000 {
                s = p
                    .advance(&s, drive.map(|f| f / 150.0), 1e-3, 8, None)
                    .unwrap()
                    .state;
                worst = worst.max((total(&s) - e0).abs());
            }
            println!(
                "energy drift (coasting {coasting}): {:.2e} of the kinetic energy",
                worst / ke0
            );
            assert!(worst < 1e-7 * ke0, "drift {worst:e} J of {ke0:e} J");
            assert!(pose_gap(&s0, &s) > 1e-4, "it moved");
        }
        let p = plant(joints, &BodyParams::paper(), actuator(5.0, 30.0, 3000.0), G0);
        let drive = holding_drive(&p, &moving_state().pose);
        let total = |s: &State| {
            let (l, _) = p.legs(s);
            p.energy(s).total_j() - (0..6).map(|i| drive[i] * l[i]).sum::<f64>()
        };
        let mut s = moving_state();
        let start = total(&s);
        let mut e = start;
        for step in 0..3000 {
            s = p
                .advance(&s, drive.map(|f| f / 150.0), 1e-3, 4, None)
                .unwrap()
                .state;
            let e1 = total(&s);
            assert!(e1 <= e + 1e-12 * start.abs(), "step {step}: {e1} > {e}");
            e = e1;
        }
        assert!(
            start - e > 0.5 * (p.energy(&moving_state()).kinetic_body_j),
            "damping took little"
        );
    }
}

/// RK4 is fourth order on a rotating motion: the error at 0.4 s against a run at a
/// sixteenth of the step falls 14–18× each time the step is halved.
#[test]
fn rk4_converges_at_fourth_order_on_a_rotating_motion() {
    let p = plant(
        paper_joints(),
        &BodyParams::paper(),
        actuator(5.0, 20.0, 3000.0),
        G0,
    );
    let drive = holding_drive(&p, &moving_state().pose);
    let at = |h: f64| run(&p, moving_state(), drive, h, (0.4 / h).round() as usize);
    let reference = at(0.01 / 64.0);
    let err = |h: f64| {
        let s = at(h);
        let mut e = pose_gap(&s, &reference);
        for k in 0..3 {
            e = e.max((s.omega_rad_s[k] - reference.omega_rad_s[k]).abs() * 0.1);
        }
        e
    };
    let errors: Vec<f64> = [0.01, 0.005, 0.0025].iter().map(|&h| err(h)).collect();
    let ratios = [errors[0] / errors[1], errors[1] / errors[2]];
    println!("RK4 errors {errors:?}, ratios {ratios:.2?}");
    for r in ratios {
        assert!((14.0..18.0).contains(&r), "errors {errors:?}, ratios {ratios:?}");
    }
    assert!(errors[2] > 1e-13, "above the rounding floor");
}

/// Sinusoids in all six coordinates.
fn wobble(t: f64) -> (Pose<f64>, [f64; 6], [f64; 6]) {
    let amp = [0.01, -0.012, 0.008, 0.06, -0.05, 0.07];
    let freq = [0.9, 1.3, 1.1, 0.7, 1.7, 1.2];
    let mut pose = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
    let mut rate = [0.0; 6];
    let mut acc = [0.0; 6];
    for c in 0..6 {
        let w = 2.0 * std::f64::consts::PI * freq[c];
        let ph = 0.3 * c as f64;
        pose[c] += amp[c] * (w * t + ph).sin();
        rate[c] = amp[c] * w * (w * t + ph).cos();
        acc[c] = -amp[c] * w * w * (w * t + ph).sin();
    }
    (pose, rate, acc)
}

/// The inverse dynamics' actuator forces, applied by the forward plant (evaluated at
/// the RK4 stage times), reproduce the prescribed six-coordinate motion: pose within
/// 1e-9 m and 1e-9 rad over 1 s at 1 ms steps; and inverse dynamics' l̈ is the second
/// difference of the lengths.
#[test]
fn inverse_dynamics_forces_reproduce_the_prescribed_motion() {
    for joints in [paper_joints(), asymmetric_geometry().joints()] {
        let p = plant(joints, &BodyParams::paper(), actuator(5.0, 1020.0, 100.0), G0);
        let drive = |t: f64| {
            let (pose, rate, acc) = wobble(t);
            p.inverse_dynamics(&pose, &rate, &acc).unwrap().actuator_n
        };
        let (pose0, rate0, _) = wobble(0.0);
        let (e, _) = euler_map(pose0[3], pose0[4], [rate0[3], rate0[4], rate0[5]]);
        let mut s = State {
            pose: pose0,
            velocity_m_s: [rate0[0], rate0[1], rate0[2]],
            omega_rad_s: mat_vec(&e, [rate0[3], rate0[4], rate0[5]]),
        };
        let h = 1e-3;
        let mut worst = 0.0f64;
        for k in 0..1000 {
            s = p.rk4_step(&s, k as f64 * h, h, &drive, None).unwrap();
            let want = wobble((k + 1) as f64 * h).0;
            worst = worst.max((0..6).map(|c| (s.pose[c] - want[c]).abs()).fold(0.0, f64::max));
        }
        println!("inverse/forward: largest pose error {worst:.2e}");
        assert!(worst < 1e-9, "{worst:e}");
        // l̈ against the lengths' second difference
        let (t, dt) = (0.37, 1e-4);
        let len = |t: f64| kinematics::leg_lengths(&joints, &wobble(t).0);
        let (l0, l1, l2) = (len(t - dt), len(t), len(t + dt));
        let (pose, rate, acc) = wobble(t);
        let f = p.inverse_dynamics(&pose, &rate, &acc).unwrap();
        for i in 0..6 {
            let want = (l2[i] - 2.0 * l1[i] + l0[i]) / (dt * dt);
            assert!((f.accelerations_m_s2[i] - want).abs() < 1e-5, "leg {i}");
            assert!((f.rates_m_s[i] - (l2[i] - l0[i]) / (2.0 * dt)).abs() < 1e-7);
        }
    }
}

/// The decoupled model's load: `p_i = −f_i`, `Jᵀ f = M [a_c + g ẑ; R c × (a_c + g ẑ)]`
/// per kg from [`trajectory::setpoints`]. With the plate's mass and every rotational
/// inertia set to zero (a point mass at the centre of mass) the coupled inverse
/// dynamics' body forces are that load, to 1e-9 N, on the inspection path and on a
/// turning path. With the paper's body (same 3 kg and centre of mass, plus the disc's
/// and the camera's inertia) the difference is printed: it is zero where the platform
/// does not turn, and what the rotational inertia adds where it does.
#[test]
fn coupled_inverse_dynamics_against_the_decoupled_load() {
    let g = paper_geometry();
    let joints = g.joints::<f64>();
    let dt = 1e-3;
    let turning = {
        let times: Vec<f64> = (0..41).map(|k| k as f64 * 0.05).collect();
        let poses: Vec<Pose<f64>> = times.iter().map(|&t| wobble(t).0).collect();
        Trajectory::Poses(PoseSpline::new(times, &poses).unwrap())
    };
    let inspection: Trajectory = InspectionPath {
        start: [-0.05, 0.0, 0.48, 0.0, 0.0, 0.0],
        hold_start_s: 0.5,
        sweep_length_m: 0.1,
        sweep_speed_m_s: 0.02,
        sweep_blend_s: 0.5,
        z_step_m: 0.04,
        z_speed_m_s: 0.01,
        z_blend_s: 1.0,
        hold_between_s: 0.2,
        hold_end_s: 0.5,
    }
    .path()
    .into();
    let paper_body = BodyParams::paper();
    let combined = paper_body.rigid_body().unwrap();
    let (mass, com) = (combined.mass_kg, combined.com_m);
    let act = actuator(5.0, 1020.0, 0.0);
    let point = plant(joints, &BodyParams::point_mass(mass, com), act, G0);
    let full = plant(joints, &paper_body, act, G0);
    for (name, path, turns) in [("inspection", &inspection, false), ("turning", &turning, true)] {
        let sp = trajectory::setpoints(&g, path, dt, com, G0, 20).unwrap();
        let (mut worst_point, mut worst_full, mut peak_load) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..sp.len() {
            let (pose, rate, acc) = path.eval(k as f64 * dt);
            assert_eq!(pose, sp.pose[k]);
            let fp = point.inverse_dynamics(&pose, &rate, &acc).unwrap();
            let ff = full.inverse_dynamics(&pose, &rate, &acc).unwrap();
            for i in 0..6 {
                let decoupled = sp.load_per_kg[k][i] * mass; // p_i, pushing the leg longer
                worst_point = worst_point.max((-fp.body_n[i] - decoupled).abs());
                worst_full = worst_full.max((-ff.body_n[i] - decoupled).abs());
                peak_load = peak_load.max(decoupled.abs());
            }
        }
        println!(
            "{name} path: decoupled load up to {peak_load:.3} N per leg; point-mass body differs by {worst_point:.2e} N; \
             the paper's body (disc + camera inertia) by {worst_full:.4} N ({:.2} % of the peak load)",
            100.0 * worst_full / peak_load
        );
        // the same body against a decoupled load that counts the camera only (2 kg at
        // 60 mm), as a study would if its payload left the plate out
        let camera = trajectory::setpoints(&g, path, dt, paper_body.payload_com_m, G0, 20).unwrap();
        let mut worst_camera = 0.0f64;
        for k in 0..camera.len() {
            let (pose, rate, acc) = path.eval(k as f64 * dt);
            let ff = full.inverse_dynamics(&pose, &rate, &acc).unwrap();
            for i in 0..6 {
                let decoupled = camera.load_per_kg[k][i] * paper_body.payload_mass_kg;
                worst_camera = worst_camera.max((-ff.body_n[i] - decoupled).abs());
            }
        }
        println!(
            "{name} path: a decoupled load of the camera alone misses up to {worst_camera:.4} N per leg"
        );
        assert!(worst_camera > 1.0, "the plate's 1 kg weighs about 1.6 N per leg");
        assert!(worst_point < 1e-9, "{name}: {worst_point:e} N");
        if turns {
            assert!(
                worst_full > 1e-3,
                "{name}: the rotational inertia must show: {worst_full:e} N"
            );
        } else {
            assert!(
                worst_full < 1e-9,
                "{name}: no turning, no difference: {worst_full:e} N"
            );
        }
    }
}

/// The friction callback: a zero force changes nothing, bit for bit; it is given the
/// rod's load (at rest, `−F_i − k x_i`, the holding forces'); a force opposing the
/// motion takes energy out; and a leg driven out of the stroke is an error.
#[test]
fn the_friction_callback_sees_the_rod_load_and_a_leg_out_of_the_stroke_is_an_error() {
    let p = plant(
        paper_joints(),
        &BodyParams::paper(),
        actuator(5.0, 0.0, 300.0),
        G0,
    );
    let s = moving_state();
    let duties = [0.1, 0.2, 0.15, 0.1, 0.05, 0.12];
    let zero = |_: usize, _: f64, _: f64| 0.0;
    let a = p.advance(&s, duties, 1e-3, 2, None).unwrap();
    let b = p.advance(&s, duties, 1e-3, 2, Some(&zero)).unwrap();
    assert_eq!(a, b);
    let pose = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
    let hold = p.inverse_dynamics(&pose, &[0.0; 6], &[0.0; 6]).unwrap();
    let (l, _) = p.legs(&State::at_rest(pose));
    let seen = std::cell::RefCell::new(vec![f64::NAN; 6]);
    let record = |i: usize, _: f64, load: f64| {
        seen.borrow_mut()[i] = load;
        0.0
    };
    p.advance(
        &State::at_rest(pose),
        hold.actuator_n.map(|f| f / 150.0),
        1e-3,
        1,
        Some(&record),
    )
    .unwrap();
    for i in 0..6 {
        let want = -hold.body_n[i] - 300.0 * (l[i] - p.joints.stroke_min);
        assert!(
            (seen.borrow()[i] - want).abs() < 1e-6,
            "leg {i}: {} vs {want}",
            seen.borrow()[i]
        );
    }
    let viscous = |_: usize, v: f64, _: f64| -200.0 * v;
    let drive = holding_drive(&p, &s.pose).map(|f| f / 150.0);
    let (mut free, mut rubbed) = (s, s);
    for _ in 0..200 {
        free = p.advance(&free, drive, 1e-3, 2, None).unwrap().state;
        rubbed = p.advance(&rubbed, drive, 1e-3, 2, Some(&viscous)).unwrap().state;
    }
    let ke = |s: &State| p.energy(s).kinetic_body_j + p.energy(s).kinetic_actuators_j;
    assert!(ke(&rubbed) < 0.5 * ke(&free), "{} vs {}", ke(&rubbed), ke(&free));
    // full duty on every leg for long enough leaves the stroke
    let mut s = State::at_rest(pose);
    let mut err = None;
    for _ in 0..2000 {
        match p.advance(&s, [1.0; 6], 1e-3, 2, None) {
            Ok(a) => s = a.state,
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    match err {
        Some(DynamicsError::OutOfStroke(o)) => assert!(o.length_mm > 598.0, "{o}"),
        other => panic!("{other:?}"),
    }
}

/// An asymmetric body: off-axis centre of mass and a full inertia tensor.
fn lopsided_body() -> BodyParams {
    BodyParams {
        payload_com_m: [0.02, -0.015, 0.05],
        payload_inertia_kg_m2: [
            [0.006, 0.001, -0.0005],
            [0.001, 0.004, 0.0008],
            [-0.0005, 0.0008, 0.003],
        ],
        ..BodyParams::paper()
    }
}

/// A free body (massless actuators, no drive, springs or gravity) keeps its linear
/// momentum `M v_c` and its angular momentum about the base origin
/// `(d + r) × M v_c + I ω` to 1e-12 relative over 2 s while it tumbles: a check of
/// the mass matrix and of the gyroscopic terms, which do no work and so escape the
/// energy test.
#[test]
fn a_free_body_keeps_its_momentum() {
    let p = plant(paper_joints(), &lopsided_body(), actuator(0.0, 0.0, 0.0), 0.0);
    let momentum = |s: &State| {
        let rot = kinematics::rotation(s.pose[3], s.pose[4], s.pose[5]);
        let r = mat_vec(&rot, p.body.com_m);
        let w = s.omega_rad_s;
        let pc = scale(add(s.velocity_m_s, cross(w, r)), p.body.mass_kg);
        let iw = mat_vec(&rot, mat_vec(&p.body.inertia_kg_m2, mat_vec(&transpose(&rot), w)));
        let centre = add([s.pose[0], s.pose[1], s.pose[2]], r);
        (pc, add(cross(centre, pc), iw))
    };
    let mut s = State {
        pose: [0.0, 0.0, 0.48, 0.0, 0.0, 0.0],
        velocity_m_s: [0.002, -0.001, 0.001],
        omega_rad_s: [0.3, -0.5, 0.8],
    };
    let (p0, h0) = momentum(&s);
    let start = s;
    for _ in 0..2000 {
        s = p.rk4_step(&s, 0.0, 1e-3, &|_| [0.0; 6], None).unwrap();
        let (p1, h1) = momentum(&s);
        for k in 0..3 {
            assert!(
                (p1[k] - p0[k]).abs() < 1e-12 * norm(p0),
                "linear {p1:?} vs {p0:?}"
            );
            assert!(
                (h1[k] - h0[k]).abs() < 1e-10 * norm(h0),
                "angular {h1:?} vs {h0:?}"
            );
        }
    }
    // it tumbled: ω itself changed (the axis is not a principal one)
    assert!((0..3).any(|k| (s.omega_rad_s[k] - start.omega_rad_s[k]).abs() > 1e-2));
}

/// Inverse dynamics on the turning path against Newton and Euler by finite
/// differences: the legs' forces and gravity give `M` times the second difference of
/// the centre of mass's position, and their moment about it the first difference of
/// `I ω` (ω from `Ṙ Rᵀ` of [`kinematics::rotation_rates`]).
#[test]
fn inverse_dynamics_agrees_with_finite_differences_of_the_momenta() {
    let joints = asymmetric_geometry().joints();
    let p = plant(joints, &lopsided_body(), actuator(5.0, 0.0, 0.0), G0);
    let state_at = |t: f64| {
        let (pose, rate, acc) = wobble(t);
        let [r, r1, _] = kinematics::rotation_rates(
            [pose[3], pose[4], pose[5]],
            [rate[3], rate[4], rate[5]],
            [acc[3], acc[4], acc[5]],
        );
        let s = mat_mul(&r1, &transpose(&r));
        let w = [s[2][1], s[0][2], s[1][0]];
        let c = add([pose[0], pose[1], pose[2]], mat_vec(&r, p.body.com_m));
        let hw = mat_vec(&r, mat_vec(&p.body.inertia_kg_m2, mat_vec(&transpose(&r), w)));
        (c, hw)
    };
    for t in [0.13, 0.5, 0.81] {
        let dt = 1e-4;
        let (c0, h0) = state_at(t - dt);
        let (c1, _) = state_at(t);
        let (c2, h2) = state_at(t + dt);
        let (pose, rate, acc) = wobble(t);
        let f = p.inverse_dynamics(&pose, &rate, &acc).unwrap();
        let (q, rp) = kinematics::leg_vectors(&joints, &pose);
        let r = kinematics::sub(c1, [pose[0], pose[1], pose[2]]);
        let mut force = [0.0, 0.0, -p.body.mass_kg * G0];
        let mut moment = [0.0; 3];
        for i in 0..6 {
            let fi = scale(q[i], f.body_n[i] / norm(q[i]));
            force = add(force, fi);
            moment = add(moment, cross(kinematics::sub(rp[i], r), fi));
        }
        for k in 0..3 {
            let ma = p.body.mass_kg * (c2[k] - 2.0 * c1[k] + c0[k]) / (dt * dt);
            let dh = (h2[k] - h0[k]) / (2.0 * dt);
            assert!((force[k] - ma).abs() < 1e-5, "t = {t}: force {force:?}, M a {ma}");
            assert!(
                (moment[k] - dh).abs() < 1e-6,
                "t = {t}: moment {moment:?}, dH/dt {dh}"
            );
        }
    }
}

/// Non-finite inputs are errors that name what was not finite, never a NaN state or a
/// panic.
#[test]
fn non_finite_inputs_are_refused_by_name() {
    let p = plant(paper_joints(), &BodyParams::paper(), actuator(5.0, 0.0, 0.0), G0);
    let s = moving_state();
    let what = |r: Result<Advance, DynamicsError>| match r {
        Err(DynamicsError::NotFinite { what, .. }) => what,
        other => panic!("{other:?}"),
    };
    assert!(
        what(p.advance(&s, [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], 1e-3, 2, None)).starts_with("actuator force")
    );
    let mut bad = s;
    bad.omega_rad_s[1] = f64::INFINITY;
    assert_eq!(what(p.advance(&bad, [0.0; 6], 1e-3, 2, None)), "omega_rad_s");
    bad = s;
    bad.velocity_m_s[0] = f64::NAN;
    assert_eq!(what(p.advance(&bad, [0.0; 6], 1e-3, 2, None)), "velocity_m_s");
    bad = s;
    bad.pose[4] = f64::NAN;
    assert_eq!(what(p.advance(&bad, [0.0; 6], 1e-3, 2, None)), "pose");
    let nan_friction = |_: usize, _: f64, _: f64| f64::NAN;
    assert_eq!(
        what(p.advance(&s, [0.0; 6], 1e-3, 2, Some(&nan_friction))),
        "friction force"
    );
    let mut rate = [0.0; 6];
    rate[3] = f64::NAN;
    match p.inverse_dynamics(&s.pose, &rate, &[0.0; 6]) {
        Err(DynamicsError::NotFinite { what, .. }) => assert_eq!(what, "pose rate"),
        other => panic!("{other:?}"),
    }
    for period in [0.0, -1e-3, f64::NAN] {
        match p.advance(&s, [0.0; 6], period, 2, None) {
            Err(DynamicsError::Parameter { field, .. }) => assert_eq!(field, "period_s"),
            other => panic!("{period}: {other:?}"),
        }
    }
}

/// The leg-space mass matrix against two independent facts. (1) Its quadratic form is
/// twice the body's kinetic energy (`CoupledPlatform::energy`, computed from the
/// centre of mass's velocity and the inertia, not from `M_b`): for every unit leg rate
/// `e_i` (the other legs held), `(M_l)_ii = 2 T(ν = J⁻¹ e_i)`, and for a random rate
/// vector too; at a tilted pose of the lopsided body on the asymmetric platform.
/// (2) The closed form of a pure vertical motion: a point mass M at the centre of the
/// joint plane of the symmetric platform at a level pose on the axis; every leg has
/// the same vertical direction cosine u_z, and the forces that accelerate the mass
/// vertically are shared equally, F_i = M z̈ / (6 u_z), so `M_l 1 = M / (6 u_z²) 1`:
/// each leg's share of the vertical mode is M/(6 u_z²). Its diagonal entry (the leg
/// moving alone) is larger, since the body then also slides sideways.
#[test]
fn the_leg_space_mass_is_the_kinetic_energy_and_has_the_vertical_closed_form() {
    let geo = asymmetric_geometry();
    let joints = geo.joints();
    let body = lopsided_body();
    let p = plant(joints, &body, actuator(0.0, 0.0, 0.0), G0);
    let pose = [0.004, -0.006, 0.47, 0.05, -0.04, 0.03];
    let ml = leg_space_mass(&joints, &p.body, &pose).unwrap();
    let jac = kinematics::jacobian(&joints, &pose);
    let jinv = inverse6(&jac).unwrap();
    let energy_of = |rates: [f64; 6]| {
        let nu: [f64; 6] = std::array::from_fn(|i| dot6(&jinv[i], &rates));
        let s = State {
            pose,
            velocity_m_s: [nu[0], nu[1], nu[2]],
            omega_rad_s: [nu[3], nu[4], nu[5]],
        };
        p.energy(&s).kinetic_body_j
    };
    for i in 0..6 {
        let mut e = [0.0; 6];
        e[i] = 1.0;
        let t = 2.0 * energy_of(e);
        assert!((ml[i][i] - t).abs() < 1e-12 * t, "leg {i}: {} vs {t}", ml[i][i]);
    }
    let r = [0.3, -0.7, 0.2, 0.9, -0.1, 0.5];
    let quad: f64 = (0..6).map(|i| r[i] * dot6(&ml[i], &r)).sum();
    assert!((quad - 2.0 * energy_of(r)).abs() < 1e-12 * quad);
    // the leg-space form of the plant carries the same matrix
    let ls = p.leg_space(&State::at_rest(pose)).unwrap();
    for i in 0..6 {
        for j in 0..6 {
            assert!((ls.mass_kg[i][j] - ml[i][j]).abs() < 1e-12 * ml[i][i]);
        }
    }

    // (2) the vertical closed form
    let m = 3.0;
    let joints = paper_joints();
    let point = BodyParams::point_mass(m, [0.0; 3]).rigid_body().unwrap();
    let level = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
    let ml = leg_space_mass(&joints, &point, &level).unwrap();
    let jac = kinematics::jacobian(&joints, &level);
    let uz = jac[0][2];
    for row in &jac {
        assert!((row[2] - uz).abs() < 1e-14);
    }
    let share = m / (6.0 * uz * uz);
    for (i, row) in ml.iter().enumerate() {
        let sum: f64 = row.iter().sum();
        assert!((sum - share).abs() < 1e-12 * share, "leg {i}: {sum} vs {share}");
        assert!(row[i] > share, "leg {i}: diagonal {} vs share {share}", row[i]);
        assert!((row[i] - ml[0][0]).abs() < 1e-12 * share, "the legs are alike");
    }
    println!(
        "vertical share M/(6 u_z²) = {share:.6} kg (u_z = {uz:.6}); diagonal (M_l)_ii = {:.6} kg",
        ml[0][0]
    );
}
