//! A coupled rigid-body reference plant of the platform, in `f64` on the CPU: the
//! top plate and payload as one rigid body driven by six actuator forces along the
//! legs. It is not what the Monte Carlo kernels or the shader simulate (they keep one
//! independent second-order system per leg, [`crate::model::plant`], loaded by
//! [`crate::model::trajectory`]'s set-point load); it exists to measure how far that
//! decoupled model is from the coupled one.
//!
//! # The mathematics
//!
//! **Body.** Mass `M`, centre of mass `c` and inertia `I_c` about `c`, both in frame P
//! ([`BodyParams`]: a thin disc plate at the frame's origin plus a payload with its own
//! mass, centre and inertia). The pose `a = [x y z α β γ]` places frame P as in
//! [`crate::model::kinematics`] (`R = R_z(α) R_y(β) R_x(γ)`); the state is the pose,
//! the velocity `v = ḋ` of the frame's origin (the *reference point*) and the angular
//! velocity `ω`, both in frame B. With `r = R c` and `I = R I_c Rᵀ`, Newton–Euler for
//! the body, written about the reference point (`[r]×` the cross-product matrix):
//!
//! ```text
//! M_b ν̇ + h_b = Jᵀ F + W_g,                     ν = [v; ω]
//! M_b = ⎡ M 𝟙       −M [r]×        ⎤   h_b = ⎡ M ω × (ω × r)                       ⎤
//!       ⎣ M [r]×    I − M [r]×[r]× ⎦         ⎣ ω × I ω + M r × (ω × (ω × r))       ⎦
//! W_g = [M g; M r × g],   g = [0, 0, −g₀]
//! ```
//!
//! which is `M (v̇ + ω̇ × r + ω × (ω × r)) = Σ f_i + M g` and, about the centre of mass,
//! `I ω̇ + ω × I ω = Σ (R p_i − r) × f_i`, with `f_i = F_i q̂_i` the force leg i exerts
//! on the body. `Jᵀ F = Σ F_i [q̂_i; R p_i × q̂_i]` is their wrench about the reference
//! point, `J` the Jacobian of eq 13 ([`kinematics::jacobian`], which maps `ν` to `l̇`).
//!
//! **Legs.** Each actuator's moving mass `m` (rotor and gears reflected to the rod)
//! moves along its leg coordinate `l_i` only (its lateral motion and the legs' own
//! swing are left out): `m l̈_i = F_max d_i − b l̇_i − k x_i + φ_i − F_i`, `x_i = l_i −
//! l_min`, `φ_i` an optional friction force. With `l̇ = J ν` and `l̈ = J ν̇ + J̇ ν`,
//! eliminating `F` gives the plant as one system:
//!
//! ```text
//! (M_b + m JᵀJ) ν̇ = Jᵀ (F_d − m J̇ν) + W_g − h_b,     F_d,i = F_max d_i − b l̇_i − k x_i + φ_i
//! (J̇ν)_i = q̂_i · (ω × (ω × R p_i)) + (|q̇_i|² − l̇_i²) / l_i,     q̇_i = v + ω × R p_i
//! ```
//!
//! (`l̈_i = q̂_i · q̈_i + (|q̇_i|² − l̇_i²)/l_i`, and `q̂_i · (ω̇ × R p_i)` is the Jacobian's
//! angular part.) The energy `½ νᵀ M_b ν + ½ m |J ν|² + M g₀ (z + (R c)_z) + ½ k Σ x_i²`
//! (its body part computed as `½ M |v + ω × r|² + ½ ωᵀ I ω`, independently of `M_b`)
//! changes at the rate `Σ l̇_i (F_max d_i + φ_i) − b |l̇|²`: conserved with no drive,
//! friction or damping, dissipated by `b`.
//!
//! **Friction** is an optional per-leg callback `φ_i = friction(i, l̇_i, F_L,i)`, `F_L`
//! the rod's axial load as [`crate::model::friction`] defines it (`−F_i − k x_i`,
//! positive when it pushes the leg longer), taken from the frictionless solution at
//! the same state; without it the plant is frictionless.
//!
//! **Euler rates.** `ω = E [α̇ β̇ γ̇]ᵀ` with `E = [ẑ, R_z(α) ŷ, R_z(α) R_y(β) x̂]`
//! (as in [`kinematics::pose_jacobian`]), inverted in closed form:
//! `γ̇ = (cα ω_x + sα ω_y)/cβ`, `β̇ = −sα ω_x + cα ω_y`, `α̇ = ω_z + sβ γ̇`. At `β = ±90°`
//! `E` is singular; a pose within [`EULER_MARGIN_RAD`] of it is refused with
//! [`DynamicsError::EulerSingularity`].
//!
//! **Integrator.** Classical RK4 in `f64` on `(a, v, ω)` with a fixed step.
//! [`CoupledPlatform::advance`] holds the duties over one control period in equal
//! substeps and returns the leg lengths and rates, as the decoupled plant does; there
//! are no end-stops: a leg leaving the stroke is an error.
//!
//! **Inverse dynamics** ([`CoupledPlatform::inverse_dynamics`]): from a pose, its
//! rates and accelerations, `ν`, `ν̇ = [d̈; E θ̈ + Ė θ̇]`, the body's forces from
//! `Jᵀ F = M_b ν̇ + h_b − W_g` ([`solve6`]), and the actuator forces that produce them,
//! `F_max d_i = F_i + m l̈_i + b l̇_i + k x_i`.
//!
//! **Against the decoupled load.** For a point-mass body (no plate, no rotational
//! inertia) `F_i` is exactly the decoupled load `−p_i` of
//! [`crate::model::trajectory::setpoints`] on the same path, at any speed, and the
//! actuator masses enter both models as `m l̈_i`; a body with rotational inertia adds
//! `I ω̇ + ω × I ω`, which the decoupled load leaves out (zero on a path that does not
//! turn). The tests print both differences.

use crate::model::geometry::Joints;
use crate::model::kinematics::{self, add, cross, dot, mat_vec, norm, scale, OutOfStroke, Pose, V3};
use crate::model::linalg::solve6;
use crate::model::plant::Actuator;

/// How close to the Euler singularity `β = ±90°` a pose may come: 1° (rad).
pub const EULER_MARGIN_RAD: f64 = std::f64::consts::PI / 180.0;

/// A per-leg friction force `φ(leg, l̇, F_L)` (N, along the leg, positive lengthening),
/// `leg` 0-based, `l̇` in m/s and `F_L` the rod's axial load in N.
pub type LegFriction<'a> = &'a dyn Fn(usize, f64, f64) -> f64;

/// Why the coupled plant gave no answer.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    #[error("body parameter `{field}` = {value}: {fix}")]
    Parameter {
        field: &'static str,
        value: f64,
        fix: &'static str,
    },
    #[error(
        "pose with β = {beta_deg:.3}° is within {margin_deg}° of the Euler singularity β = ±90°: the Euler-angle rates are undefined there; keep |β| below {limit_deg}°"
    )]
    EulerSingularity {
        beta_deg: f64,
        margin_deg: f64,
        limit_deg: f64,
    },
    #[error("the mass matrix Mb + m JᵀJ is singular: give the body a mass and an inertia, or the actuators a mass")]
    SingularMass,
    #[error(
        "the Jacobian is singular at pose (x, y, z) = ({x_mm:.2}, {y_mm:.2}, {z_mm:.2}) mm: the legs cannot hold the platform there"
    )]
    SingularJacobian { x_mm: f64, y_mm: f64, z_mm: f64 },
    #[error("{what} is not a finite number ({value}): the motion diverged or an input was NaN or infinite")]
    NotFinite { what: &'static str, value: f64 },
    #[error("the coupled plant has no end-stops: {0}")]
    OutOfStroke(#[from] OutOfStroke),
}

/// The moving body: a thin disc plate centred at the origin of frame P (the joint
/// plane) plus a payload, in SI units (frame P).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyParams {
    /// Mass of the top plate (kg).
    pub plate_mass_kg: f64,
    /// Radius of the plate, a thin disc in the x–y plane of frame P (m).
    pub plate_radius_m: f64,
    /// Mass of the payload (camera and mount) (kg).
    pub payload_mass_kg: f64,
    /// The payload's centre of mass in frame P (m).
    pub payload_com_m: [f64; 3],
    /// The payload's inertia tensor about its own centre of mass, frame P (kg·m²).
    pub payload_inertia_kg_m2: [[f64; 3]; 3],
}

impl BodyParams {
    /// The paper's platform as `studies/paper.toml` weighs it (3 kg, centre of mass
    /// 40 mm above the joint plane), split into a 1 kg plate (an aluminium disc of
    /// 150 mm radius and 5 mm: π 0.15² 0.005 2700 ≈ 0.95 kg, just outside the 130 mm
    /// joint circle) and a 2 kg camera and mount, a uniform 100 × 100 × 150 mm box
    /// whose centre is 60 mm above the joint plane. These are assumptions, not
    /// measurements: the paper gives none of them.
    pub fn paper() -> Self {
        let (m, w, d, h) = (2.0, 0.10, 0.10, 0.15);
        BodyParams {
            plate_mass_kg: 1.0,
            plate_radius_m: 0.15,
            payload_mass_kg: m,
            payload_com_m: [0.0, 0.0, 0.06],
            payload_inertia_kg_m2: [
                [m * (d * d + h * h) / 12.0, 0.0, 0.0],
                [0.0, m * (w * w + h * h) / 12.0, 0.0],
                [0.0, 0.0, m * (w * w + d * d) / 12.0],
            ],
        }
    }

    /// A point mass at `com_m` and nothing else: the body the decoupled load assumes.
    pub fn point_mass(mass_kg: f64, com_m: [f64; 3]) -> Self {
        BodyParams {
            plate_mass_kg: 0.0,
            plate_radius_m: 0.0,
            payload_mass_kg: mass_kg,
            payload_com_m: com_m,
            payload_inertia_kg_m2: [[0.0; 3]; 3],
        }
    }

    /// The combined rigid body, after checking every field: masses and radius finite
    /// and not negative, a positive total mass, and the payload's inertia symmetric
    /// and positive semi-definite.
    pub fn rigid_body(&self) -> Result<RigidBody, DynamicsError> {
        let bad = |field, value, fix| Err(DynamicsError::Parameter { field, value, fix });
        for (field, value) in [
            ("plate_mass_kg", self.plate_mass_kg),
            ("plate_radius_m", self.plate_radius_m),
            ("payload_mass_kg", self.payload_mass_kg),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(field, value, "give a finite value of 0 or more");
            }
        }
        if let Some(&v) = self.payload_com_m.iter().find(|v| !v.is_finite()) {
            return bad("payload_com_m", v, "give three finite coordinates");
        }
        let mass = self.plate_mass_kg + self.payload_mass_kg;
        if mass <= 0.0 {
            return bad(
                "plate_mass_kg + payload_mass_kg",
                mass,
                "the body needs a positive mass",
            );
        }
        let ip = self.payload_inertia_kg_m2;
        let scale_i = ip.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        for i in 0..3 {
            for j in 0..3 {
                if !ip[i][j].is_finite() {
                    return bad("payload_inertia_kg_m2", ip[i][j], "give nine finite entries");
                }
                if (ip[i][j] - ip[j][i]).abs() > 1e-12 * scale_i {
                    return bad(
                        "payload_inertia_kg_m2",
                        ip[i][j] - ip[j][i],
                        "an inertia tensor is symmetric: entry (i, j) must equal (j, i)",
                    );
                }
            }
        }
        // positive semi-definite: every principal minor at least 0 (to rounding)
        let tol = 1e-12 * scale_i.max(f64::MIN_POSITIVE);
        let minor2 = |a: usize, b: usize| ip[a][a] * ip[b][b] - ip[a][b] * ip[b][a];
        let det = dot(ip[0], cross(ip[1], ip[2]));
        let minors = [
            ip[0][0],
            ip[1][1],
            ip[2][2],
            minor2(0, 1) / scale_i.max(f64::MIN_POSITIVE),
            minor2(0, 2) / scale_i.max(f64::MIN_POSITIVE),
            minor2(1, 2) / scale_i.max(f64::MIN_POSITIVE),
            det / (scale_i * scale_i).max(f64::MIN_POSITIVE),
        ];
        if let Some(&m) = minors.iter().find(|&&m| m < -tol) {
            return bad(
                "payload_inertia_kg_m2",
                m,
                "an inertia tensor is positive semi-definite: a principal minor is negative",
            );
        }
        // centre of mass (the plate's is the origin) and the parallel-axis sums
        let c = scale(self.payload_com_m, self.payload_mass_kg / mass);
        let disc = self.plate_mass_kg * self.plate_radius_m * self.plate_radius_m;
        let mut inertia = [[0.0; 3]; 3];
        let plate = [disc / 4.0, disc / 4.0, disc / 2.0];
        let point =
            |m: f64, r: V3<f64>, i: usize, j: usize| m * (if i == j { dot(r, r) } else { 0.0 } - r[i] * r[j]);
        let to_payload = kinematics::sub(self.payload_com_m, c);
        let to_plate = scale(c, -1.0);
        for i in 0..3 {
            for j in 0..3 {
                inertia[i][j] = ip[i][j]
                    + if i == j { plate[i] } else { 0.0 }
                    + point(self.payload_mass_kg, to_payload, i, j)
                    + point(self.plate_mass_kg, to_plate, i, j);
            }
        }
        Ok(RigidBody {
            mass_kg: mass,
            com_m: c,
            inertia_kg_m2: inertia,
        })
    }
}

/// A rigid body in frame P: mass, centre of mass and inertia about the centre of mass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBody {
    pub mass_kg: f64,
    pub com_m: [f64; 3],
    pub inertia_kg_m2: [[f64; 3]; 3],
}

/// The state of the coupled plant: the pose, the reference point's velocity and the
/// angular velocity, both in frame B.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    /// `[x y z α β γ]` (m, rad).
    pub pose: Pose<f64>,
    /// `ḋ` (m/s).
    pub velocity_m_s: [f64; 3],
    /// `ω` (rad/s).
    pub omega_rad_s: [f64; 3],
}

impl State {
    /// At rest at `pose`.
    pub fn at_rest(pose: Pose<f64>) -> Self {
        State {
            pose,
            velocity_m_s: [0.0; 3],
            omega_rad_s: [0.0; 3],
        }
    }

    fn to_vec(self) -> [f64; 12] {
        let mut y = [0.0; 12];
        y[..6].copy_from_slice(&self.pose);
        y[6..9].copy_from_slice(&self.velocity_m_s);
        y[9..].copy_from_slice(&self.omega_rad_s);
        y
    }

    fn from_vec(y: &[f64; 12]) -> Self {
        State {
            pose: std::array::from_fn(|k| y[k]),
            velocity_m_s: [y[6], y[7], y[8]],
            omega_rad_s: [y[9], y[10], y[11]],
        }
    }
}

/// Leg lengths and rates after one control period, and the state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Advance {
    pub state: State,
    /// `l_i` (m).
    pub lengths_m: [f64; 6],
    /// `l̇_i` (m/s).
    pub rates_m_s: [f64; 6],
}

/// The leg forces of [`CoupledPlatform::inverse_dynamics`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegForces {
    /// `F_i`: the force leg i exerts on the body along `q̂_i` (N, positive pushing).
    pub body_n: [f64; 6],
    /// `F_max d_i`: the actuator force that produces it, `F_i + m l̈_i + b l̇_i + k x_i` (N).
    pub actuator_n: [f64; 6],
    /// `l_i`, `l̇_i`, `l̈_i` (m, m/s, m/s²).
    pub lengths_m: [f64; 6],
    pub rates_m_s: [f64; 6],
    pub accelerations_m_s2: [f64; 6],
}

/// The energy of the coupled plant (J).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Energy {
    pub kinetic_body_j: f64,
    pub kinetic_actuators_j: f64,
    pub gravity_j: f64,
    pub springs_j: f64,
}

impl Energy {
    pub fn total_j(&self) -> f64 {
        self.kinetic_body_j + self.kinetic_actuators_j + self.gravity_j + self.springs_j
    }
}

/// The coupled plant: joints, body, the six (identical) actuators and gravity.
#[derive(Clone, Copy, Debug)]
pub struct CoupledPlatform {
    pub joints: Joints<f64>,
    pub body: RigidBody,
    /// Each leg's moving mass `m`, viscous term `b`, spring `k` (about `l_min`) and `F_max`.
    pub actuator: Actuator<f64>,
    /// `g₀` (m/s²), along −z of frame B.
    pub gravity_m_s2: f64,
}

/// What the equations need at one state.
struct Terms {
    /// `q̂_i` and the Jacobian's rows.
    jac: [[f64; 6]; 6],
    lengths: [f64; 6],
    rates: [f64; 6],
    /// `(J̇ ν)_i`.
    jdot_nu: [f64; 6],
    /// `M_b`, `h_b` and `W_g`.
    mass: [[f64; 6]; 6],
    bias: [f64; 6],
    gravity: [f64; 6],
}

fn skew(r: V3<f64>) -> [[f64; 3]; 3] {
    [[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose<const N: usize>(a: &[[f64; N]; N]) -> [[f64; N]; N] {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn jt_times(jac: &[[f64; 6]; 6], f: &[f64; 6]) -> [f64; 6] {
    std::array::from_fn(|c| (0..6).map(|r| jac[r][c] * f[r]).sum())
}

/// The Euler-rate map `E` (ω = E θ̇) at angles `(α, β)` and its rate `Ė` along `θ̇`.
pub fn euler_map(alpha: f64, beta: f64, rates: [f64; 3]) -> ([[f64; 3]; 3], [[f64; 3]; 3]) {
    let (sa, ca) = alpha.sin_cos();
    let (sb, cb) = beta.sin_cos();
    let (ad, bd) = (rates[0], rates[1]);
    // columns ẑ, (−sα, cα, 0), (cα cβ, sα cβ, −sβ), written as rows then transposed
    let cols = [[0.0, 0.0, 1.0], [-sa, ca, 0.0], [ca * cb, sa * cb, -sb]];
    let dcols = [
        [0.0, 0.0, 0.0],
        [-ca * ad, -sa * ad, 0.0],
        [
            -sa * cb * ad - ca * sb * bd,
            ca * cb * ad - sa * sb * bd,
            -cb * bd,
        ],
    ];
    (transpose(&cols), transpose(&dcols))
}

/// The Euler-angle rates `θ̇ = E⁻¹ ω` at `pose`, refused within [`EULER_MARGIN_RAD`]
/// of `β = ±90°`.
pub fn euler_rates(pose: &Pose<f64>, omega: V3<f64>) -> Result<[f64; 3], DynamicsError> {
    let (sa, ca) = pose[3].sin_cos();
    let (sb, cb) = pose[4].sin_cos();
    if cb.is_nan() || cb.abs() < EULER_MARGIN_RAD.sin() {
        return Err(DynamicsError::EulerSingularity {
            beta_deg: pose[4].to_degrees(),
            margin_deg: EULER_MARGIN_RAD.to_degrees(),
            limit_deg: 90.0 - EULER_MARGIN_RAD.to_degrees(),
        });
    }
    let gd = (ca * omega[0] + sa * omega[1]) / cb;
    Ok([omega[2] + sb * gd, -sa * omega[0] + ca * omega[1], gd])
}

impl CoupledPlatform {
    /// A plant from its parts, the body checked ([`BodyParams::rigid_body`]) and the
    /// actuator's `m`, `b`, `k` finite and not negative.
    pub fn new(
        joints: Joints<f64>,
        body: &BodyParams,
        actuator: Actuator<f64>,
        gravity_m_s2: f64,
    ) -> Result<Self, DynamicsError> {
        let body = body.rigid_body()?;
        for (field, value) in [
            ("actuator.mass_kg", actuator.m),
            ("actuator.damping_n_s_per_m", actuator.b),
            ("actuator.stiffness_n_per_m", actuator.k),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(DynamicsError::Parameter {
                    field,
                    value,
                    fix: "give a finite value of 0 or more",
                });
            }
        }
        for (field, value) in [
            ("actuator.force_max_n", actuator.f_max),
            ("gravity_m_s2", gravity_m_s2),
        ] {
            if !value.is_finite() {
                return Err(DynamicsError::Parameter {
                    field,
                    value,
                    fix: "give a finite value",
                });
            }
        }
        Ok(CoupledPlatform {
            joints,
            body,
            actuator,
            gravity_m_s2,
        })
    }

    fn terms(&self, s: &State) -> Terms {
        let (q, rp) = kinematics::leg_vectors(&self.joints, &s.pose);
        let jac = kinematics::jacobian(&self.joints, &s.pose);
        let (v, w) = (s.velocity_m_s, s.omega_rad_s);
        let mut lengths = [0.0; 6];
        let mut rates = [0.0; 6];
        let mut jdot_nu = [0.0; 6];
        for i in 0..6 {
            let l = norm(q[i]);
            let u = scale(q[i], 1.0 / l);
            let qd = add(v, cross(w, rp[i]));
            let ld = dot(u, qd);
            lengths[i] = l;
            rates[i] = ld;
            jdot_nu[i] = dot(u, cross(w, cross(w, rp[i]))) + (dot(qd, qd) - ld * ld) / l;
        }
        let rot = kinematics::rotation(s.pose[3], s.pose[4], s.pose[5]);
        let m = self.body.mass_kg;
        let r = mat_vec(&rot, self.body.com_m);
        let inertia = mat_mul(&mat_mul(&rot, &self.body.inertia_kg_m2), &transpose(&rot));
        let mass = body_mass_matrix(&self.body, &s.pose);
        let wwr = cross(w, cross(w, r));
        let lin = scale(wwr, m);
        let ang = add(cross(w, mat_vec(&inertia, w)), scale(cross(r, wwr), m));
        let g = [0.0, 0.0, -self.gravity_m_s2];
        let mg = scale(g, m);
        let mrg = cross(r, mg);
        Terms {
            jac,
            lengths,
            rates,
            jdot_nu,
            mass,
            bias: [lin[0], lin[1], lin[2], ang[0], ang[1], ang[2]],
            gravity: [mg[0], mg[1], mg[2], mrg[0], mrg[1], mrg[2]],
        }
    }

    /// `(M_b + m JᵀJ) ν̇ = Jᵀ(F_d − m J̇ν) + W_g − h_b` for the leg forces `f_d`.
    fn solve_accel(&self, t: &Terms, f_d: &[f64; 6]) -> Result<[f64; 6], DynamicsError> {
        let ma = self.actuator.m;
        let mut a = t.mass;
        for i in 0..6 {
            for j in 0..6 {
                a[i][j] += ma * (0..6).map(|r| t.jac[r][i] * t.jac[r][j]).sum::<f64>();
            }
        }
        let net: [f64; 6] = std::array::from_fn(|i| f_d[i] - ma * t.jdot_nu[i]);
        let jtf = jt_times(&t.jac, &net);
        let rhs: [f64; 6] = std::array::from_fn(|k| jtf[k] + t.gravity[k] - t.bias[k]);
        solve6(a, rhs).map_err(|_| DynamicsError::SingularMass)
    }

    /// The state's rate for actuator forces `drive` (`F_max d_i`, N).
    fn derivative(
        &self,
        y: &[f64; 12],
        drive: &[f64; 6],
        friction: Option<LegFriction>,
    ) -> Result<[f64; 12], DynamicsError> {
        let s = State::from_vec(y);
        let names = ["pose", "velocity_m_s", "omega_rad_s"];
        if let Some(k) = y.iter().position(|v| !v.is_finite()) {
            return Err(DynamicsError::NotFinite {
                what: names[(k / 3).saturating_sub(1).min(2)],
                value: y[k],
            });
        }
        if let Some(&v) = drive.iter().find(|v| !v.is_finite()) {
            return Err(DynamicsError::NotFinite {
                what: "actuator force (F_max × duty)",
                value: v,
            });
        }
        let theta = euler_rates(&s.pose, s.omega_rad_s)?;
        let t = self.terms(&s);
        let a = &self.actuator;
        let lmin = self.joints.stroke_min;
        let mut f_d: [f64; 6] =
            std::array::from_fn(|i| drive[i] - a.b * t.rates[i] - a.k * (t.lengths[i] - lmin));
        let mut acc = self.solve_accel(&t, &f_d)?;
        if let Some(fr) = friction {
            // the rod's load from the frictionless solution: F_i = F_d,i − m l̈_i
            let mut any = false;
            for i in 0..6 {
                let ldd = dot6(&t.jac[i], &acc) + t.jdot_nu[i];
                let body = f_d[i] - a.m * ldd;
                let load = -body - a.k * (t.lengths[i] - lmin);
                let phi = fr(i, t.rates[i], load);
                if !phi.is_finite() {
                    return Err(DynamicsError::NotFinite {
                        what: "friction force",
                        value: phi,
                    });
                }
                any |= phi != 0.0;
                f_d[i] += phi;
            }
            if any {
                acc = self.solve_accel(&t, &f_d)?;
            }
        }
        let v = s.velocity_m_s;
        Ok([
            v[0], v[1], v[2], theta[0], theta[1], theta[2], acc[0], acc[1], acc[2], acc[3], acc[4], acc[5],
        ])
    }

    /// One classical RK4 step of length `h_s` from `state` at time `t_s`, the actuator
    /// forces `drive(t)` (`F_max d_i`, N) evaluated at the stage times.
    pub fn rk4_step(
        &self,
        state: &State,
        t_s: f64,
        h_s: f64,
        drive: &dyn Fn(f64) -> [f64; 6],
        friction: Option<LegFriction>,
    ) -> Result<State, DynamicsError> {
        let y0 = state.to_vec();
        let at =
            |y: &[f64; 12], k: &[f64; 12], c: f64| -> [f64; 12] { std::array::from_fn(|i| y[i] + c * k[i]) };
        let mid = drive(t_s + 0.5 * h_s);
        let k1 = self.derivative(&y0, &drive(t_s), friction)?;
        let k2 = self.derivative(&at(&y0, &k1, 0.5 * h_s), &mid, friction)?;
        let k3 = self.derivative(&at(&y0, &k2, 0.5 * h_s), &mid, friction)?;
        let k4 = self.derivative(&at(&y0, &k3, h_s), &drive(t_s + h_s), friction)?;
        let y1: [f64; 12] =
            std::array::from_fn(|i| y0[i] + h_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        Ok(State::from_vec(&y1))
    }

    /// One control period of `period_s` with the duties held, in `substeps` equal RK4
    /// steps: the state, leg lengths and rates at its end. A leg outside the stroke at
    /// the end is an error (the coupled plant has no end-stops), and so is a period that
    /// is not positive; `substeps` of 0 counts as 1.
    pub fn advance(
        &self,
        state: &State,
        duties: [f64; 6],
        period_s: f64,
        substeps: usize,
        friction: Option<LegFriction>,
    ) -> Result<Advance, DynamicsError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(DynamicsError::Parameter {
                field: "period_s",
                value: period_s,
                fix: "give a positive, finite control period",
            });
        }
        let drive = duties.map(|d| self.actuator.f_max * d);
        let h = period_s / substeps.max(1) as f64;
        let mut s = *state;
        for k in 0..substeps.max(1) {
            s = self.rk4_step(&s, k as f64 * h, h, &|_| drive, friction)?;
        }
        let (lengths_m, rates_m_s) = self.legs(&s);
        kinematics::inverse(&self.joints, &s.pose)?;
        Ok(Advance {
            state: s,
            lengths_m,
            rates_m_s,
        })
    }

    /// Leg lengths and rates at a state (m, m/s).
    pub fn legs(&self, s: &State) -> ([f64; 6], [f64; 6]) {
        let t = self.terms(s);
        (t.lengths, t.rates)
    }

    /// The kinetic energy of body and actuators, and the potentials of gravity and of
    /// the springs (each about full retraction).
    pub fn energy(&self, s: &State) -> Energy {
        // from the centre of mass's velocity and the inertia about it (not from M_b,
        // so that the energy tests check the mass matrix)
        let (lengths, rates) = self.legs(s);
        let rot = kinematics::rotation(s.pose[3], s.pose[4], s.pose[5]);
        let r = mat_vec(&rot, self.body.com_m);
        let w = s.omega_rad_s;
        let vc = add(s.velocity_m_s, cross(w, r));
        let iw = mat_vec(
            &rot,
            mat_vec(&self.body.inertia_kg_m2, mat_vec(&transpose(&rot), w)),
        );
        let zc = s.pose[2] + r[2];
        let lmin = self.joints.stroke_min;
        Energy {
            kinetic_body_j: 0.5 * self.body.mass_kg * dot(vc, vc) + 0.5 * dot(w, iw),
            kinetic_actuators_j: 0.5 * self.actuator.m * rates.iter().map(|r| r * r).sum::<f64>(),
            gravity_j: self.body.mass_kg * self.gravity_m_s2 * zc,
            springs_j: 0.5 * self.actuator.k * lengths.iter().map(|l| (l - lmin).powi(2)).sum::<f64>(),
        }
    }

    /// The leg forces that move the platform along a pose trajectory: the pose, its
    /// rates and its second derivatives at one time (`[x y z α β γ]`, per s, per s²).
    pub fn inverse_dynamics(
        &self,
        pose: &Pose<f64>,
        rate: &[f64; 6],
        accel: &[f64; 6],
    ) -> Result<LegForces, DynamicsError> {
        let theta_d = [rate[3], rate[4], rate[5]];
        let theta_dd = [accel[3], accel[4], accel[5]];
        for (what, v) in [("pose", pose), ("pose rate", rate), ("pose acceleration", accel)] {
            if let Some(&value) = v.iter().find(|x| !x.is_finite()) {
                return Err(DynamicsError::NotFinite { what, value });
            }
        }
        // refuses the singular pose the same way the forward plant does
        euler_rates(pose, [0.0; 3])?;
        let (e, edot) = euler_map(pose[3], pose[4], theta_d);
        let omega = mat_vec(&e, theta_d);
        let omega_dot = add(mat_vec(&e, theta_dd), mat_vec(&edot, theta_d));
        let s = State {
            pose: *pose,
            velocity_m_s: [rate[0], rate[1], rate[2]],
            omega_rad_s: omega,
        };
        let t = self.terms(&s);
        let nu_dot = [
            accel[0],
            accel[1],
            accel[2],
            omega_dot[0],
            omega_dot[1],
            omega_dot[2],
        ];
        let w: [f64; 6] = std::array::from_fn(|i| dot6(&t.mass[i], &nu_dot) + t.bias[i] - t.gravity[i]);
        let body_n = solve6(transpose(&t.jac), w).map_err(|_| DynamicsError::SingularJacobian {
            x_mm: pose[0] * 1e3,
            y_mm: pose[1] * 1e3,
            z_mm: pose[2] * 1e3,
        })?;
        let a = &self.actuator;
        let accelerations_m_s2: [f64; 6] = std::array::from_fn(|i| dot6(&t.jac[i], &nu_dot) + t.jdot_nu[i]);
        let actuator_n = std::array::from_fn(|i| {
            body_n[i]
                + a.m * accelerations_m_s2[i]
                + a.b * t.rates[i]
                + a.k * (t.lengths[i] - self.joints.stroke_min)
        });
        Ok(LegForces {
            body_n,
            actuator_n,
            lengths_m: t.lengths,
            rates_m_s: t.rates,
            accelerations_m_s2,
        })
    }

    /// `J̇ ν` in closed form, for the tests against finite differences of `J`.
    #[cfg(test)]
    fn jdot_nu(&self, s: &State) -> [f64; 6] {
        self.terms(s).jdot_nu
    }
}

/// `M_b` of the module documentation at `pose`: the body's mass matrix about the
/// reference point, in frame B (kg, kg·m, kg·m²).
pub fn body_mass_matrix(body: &RigidBody, pose: &Pose<f64>) -> [[f64; 6]; 6] {
    let rot = kinematics::rotation(pose[3], pose[4], pose[5]);
    let m = body.mass_kg;
    let r = mat_vec(&rot, body.com_m);
    let inertia = mat_mul(&mat_mul(&rot, &body.inertia_kg_m2), &transpose(&rot));
    let sr = skew(r);
    let srsr = mat_mul(&sr, &sr);
    let mut mass = [[0.0; 6]; 6];
    for i in 0..3 {
        mass[i][i] = m;
        for j in 0..3 {
            mass[i][3 + j] = -m * sr[i][j];
            mass[3 + i][j] = m * sr[i][j];
            mass[3 + i][3 + j] = inertia[i][j] - m * srsr[i][j];
        }
    }
    mass
}

/// `A⁻¹` of a 6×6 matrix, column by column ([`solve6`]); `None` when it is singular.
pub fn inverse6(a: &[[f64; 6]; 6]) -> Option<[[f64; 6]; 6]> {
    let mut inv = [[0.0; 6]; 6];
    for c in 0..6 {
        let mut e = [0.0; 6];
        e[c] = 1.0;
        let col = solve6(*a, e).ok()?;
        for r in 0..6 {
            inv[r][c] = col[r];
        }
    }
    Some(inv)
}

fn mat_mul6(a: &[[f64; 6]; 6], b: &[[f64; 6]; 6]) -> [[f64; 6]; 6] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..6).map(|k| a[i][k] * b[k][j]).sum()))
}

/// The body's mass seen in leg space at `pose`, `M_l = J⁻ᵀ M_b J⁻¹` (kg): with the
/// leg rates `l̇ = J ν`, the body's kinetic energy is `½ l̇ᵀ M_l l̇`, and the forces the
/// legs must add to accelerate the body from rest are `M_l l̈`. Its diagonal entry
/// `(M_l)_ii` is the mass leg i moves when every other leg is held at its length;
/// `1 / (M_l⁻¹)_ii` the mass it moves when the others push with no force (and does not
/// exist for a point mass, whose `M_l` has rank 3). Symmetrised to rounding.
pub fn leg_space_mass(
    joints: &Joints<f64>,
    body: &RigidBody,
    pose: &Pose<f64>,
) -> Result<[[f64; 6]; 6], DynamicsError> {
    let jac = kinematics::jacobian(joints, pose);
    let jinv = inverse6(&jac).ok_or(DynamicsError::SingularJacobian {
        x_mm: pose[0] * 1e3,
        y_mm: pose[1] * 1e3,
        z_mm: pose[2] * 1e3,
    })?;
    let mb = body_mass_matrix(body, pose);
    let ml = mat_mul6(&transpose(&jinv), &mat_mul6(&mb, &jinv));
    Ok(std::array::from_fn(|i| {
        std::array::from_fn(|j| 0.5 * (ml[i][j] + ml[j][i]))
    }))
}

/// The coupled plant's equations written in leg coordinates at one state:
/// `F = M_l l̈ + c_l`, `F` the forces the legs exert on the body along `q̂_i`, with
/// `c_l = J⁻ᵀ (h_b − W_g) − M_l J̇ν` (velocity and gravity terms). With the actuators
/// (`m l̈_i = F_max d_i − b l̇_i − k x_i + w_i + φ_i − F_i`) this is
/// `(m 𝟙 + M_l) l̈ = F_max d − b l̇ − k x + w + φ − c_l`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegSpace {
    /// The Jacobian `J` (rows `[q̂_iᵀ, (R p_i × q̂_i)ᵀ]`) and its inverse.
    pub jacobian: [[f64; 6]; 6],
    pub jacobian_inverse: [[f64; 6]; 6],
    /// `l_i` (m) and `l̇_i` (m/s).
    pub lengths_m: [f64; 6],
    pub rates_m_s: [f64; 6],
    /// `(J̇ ν)_i` (m/s²).
    pub jdot_nu_m_s2: [f64; 6],
    /// `M_l` (kg).
    pub mass_kg: [[f64; 6]; 6],
    /// `c_l` (N).
    pub bias_n: [f64; 6],
}

impl CoupledPlatform {
    /// The leg-space form of the equations at `s` ([`LegSpace`]).
    pub fn leg_space(&self, s: &State) -> Result<LegSpace, DynamicsError> {
        let t = self.terms(s);
        let jinv = inverse6(&t.jac).ok_or(DynamicsError::SingularJacobian {
            x_mm: s.pose[0] * 1e3,
            y_mm: s.pose[1] * 1e3,
            z_mm: s.pose[2] * 1e3,
        })?;
        let jinv_t = transpose(&jinv);
        let ml = mat_mul6(&jinv_t, &mat_mul6(&t.mass, &jinv));
        let ml: [[f64; 6]; 6] = std::array::from_fn(|i| std::array::from_fn(|j| 0.5 * (ml[i][j] + ml[j][i])));
        let hw: [f64; 6] = std::array::from_fn(|k| t.bias[k] - t.gravity[k]);
        let bias_n = std::array::from_fn(|i| dot6(&jinv_t[i], &hw) - dot6(&ml[i], &t.jdot_nu));
        Ok(LegSpace {
            jacobian: t.jac,
            jacobian_inverse: jinv,
            lengths_m: t.lengths,
            rates_m_s: t.rates,
            jdot_nu_m_s2: t.jdot_nu,
            mass_kg: ml,
            bias_n,
        })
    }

    /// The state's rate `[ḋ, θ̇, ν̇]` for leg accelerations `l̈` at `s`, through
    /// `ν̇ = J⁻¹ (l̈ − J̇ν)` (`ls` the leg-space terms at `s`).
    pub fn rate_for_leg_accelerations(
        &self,
        s: &State,
        ls: &LegSpace,
        leg_acc_m_s2: &[f64; 6],
    ) -> Result<[f64; 12], DynamicsError> {
        let theta = euler_rates(&s.pose, s.omega_rad_s)?;
        let rel: [f64; 6] = std::array::from_fn(|i| leg_acc_m_s2[i] - ls.jdot_nu_m_s2[i]);
        let acc: [f64; 6] = std::array::from_fn(|i| dot6(&ls.jacobian_inverse[i], &rel));
        let v = s.velocity_m_s;
        Ok([
            v[0], v[1], v[2], theta[0], theta[1], theta[2], acc[0], acc[1], acc[2], acc[3], acc[4], acc[5],
        ])
    }

    /// The state whose leg rates are `rates_m_s` at the pose of `s`: `ν = J⁻¹ l̇`.
    pub fn with_leg_rates(&self, s: &State, ls: &LegSpace, rates_m_s: &[f64; 6]) -> State {
        let nu: [f64; 6] = std::array::from_fn(|i| dot6(&ls.jacobian_inverse[i], rates_m_s));
        State {
            pose: s.pose,
            velocity_m_s: [nu[0], nu[1], nu[2]],
            omega_rad_s: [nu[3], nu[4], nu[5]],
        }
    }
}

impl State {
    /// `[pose, ḋ, ω]` as one array (the integrator's vector).
    pub fn to_array(self) -> [f64; 12] {
        self.to_vec()
    }

    /// The inverse of [`State::to_array`].
    pub fn from_array(y: &[f64; 12]) -> Self {
        State::from_vec(y)
    }
}

fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (0..6).map(|k| a[k] * b[k]).sum()
}

#[cfg(test)]
mod tests;
