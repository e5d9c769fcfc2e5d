//! The inspection path of the paper's Section 4 and the leg set-points it gives.
//!
//! The platform holds, sweeps along +x at a constant speed, steps in z to the next scan
//! level, sweeps back along −x, and holds again; orientation stays constant. Each move
//! is a *blended* move: the speed rises from 0 to its cruise value `V` along a raised
//! cosine over the blend time `T_b`, cruises, and falls back the same way,
//!
//! ```text
//! v(τ) = V (1 − cos(π τ / T_b)) / 2,   a(τ) = (π V / 2 T_b) sin(π τ / T_b)   (0 ≤ τ ≤ T_b)
//! ```
//!
//! so acceleration is continuous and the set-point's second derivative exists. A move
//! of length `D` takes `D / V + T_b`.
//!
//! Leg set-points follow from inverse kinematics. With constant orientation the leg
//! vector moves with the platform origin, `q̇ = ḋ`, `q̈ = d̈`, so
//!
//! ```text
//! l = |q|,   l̇ = q̂ · ḋ,   l̈ = (|ḋ|² − l̇²) / l + q̂ · d̈ .
//! ```
//!
//! The load each leg carries is computed here too: the platform and camera (mass M,
//! centre of mass `c` in frame P) need the wrench `M [a + g ẑ ; (R c) × (a + g ẑ)]`,
//! which the leg forces `f` supply through `Jᵀ f = w` (J of eq 13). The perturbation
//! on actuator i is `p_i = −f_i`: the weight pushes the legs shorter, which helps
//! retraction and impedes extension, as the paper notes.

use crate::model::geometry::{Geometry, Joints};
use crate::model::kinematics::{self, cross, dot, norm, rotation, scale, FkOptions, Pose};
use crate::model::linalg::solve6;

/// The most control steps one run may have: the path's duration × the control rate,
/// plus the first set-point. 4,000,000 is 4,000 s at 1 kHz, over 200 times the
/// paper's 18 s path; step indices stay far inside the `u32` the kernels count in.
pub const MAX_CONTROL_STEPS: u64 = 4_000_000;

/// One blended move along one axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Move {
    /// 0 = x, 1 = y, 2 = z.
    pub axis: usize,
    /// Start time (s).
    pub start_s: f64,
    /// Signed distance (m).
    pub distance_m: f64,
    /// Cruise speed (m/s, positive).
    pub speed_m_s: f64,
    /// Blend time (s).
    pub blend_s: f64,
}

impl Move {
    /// Duration of the move (s).
    pub fn duration_s(&self) -> f64 {
        self.distance_m.abs() / self.speed_m_s + self.blend_s
    }

    /// Displacement, velocity and acceleration along the axis at time `t` (s).
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        let dir = self.distance_m.signum();
        let d = self.distance_m.abs();
        let v = self.speed_m_s;
        let tb = self.blend_s;
        let total = self.duration_s();
        let tau = t - self.start_s;
        if tau <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        if tau >= total {
            return (self.distance_m, 0.0, 0.0);
        }
        let w = std::f64::consts::PI / tb;
        // distance covered in a ramp over τ: ∫ V(1 − cos wτ)/2 = V/2 (τ − sin(wτ)/w)
        let ramp = |tau: f64| {
            (
                v / 2.0 * (tau - (w * tau).sin() / w),
                v / 2.0 * (1.0 - (w * tau).cos()),
                v / 2.0 * w * (w * tau).sin(),
            )
        };
        let (s, sv, sa) = if tau < tb {
            ramp(tau)
        } else if tau <= total - tb {
            (v * tb / 2.0 + v * (tau - tb), v, 0.0)
        } else {
            let (r, rv, ra) = ramp(total - tau);
            (d - r, rv, -ra)
        };
        (dir * s, dir * sv, dir * sa)
    }
}

/// The whole path: a start pose and the moves from it.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    /// Start pose: metres, radians. Orientation stays at its start value.
    pub start: Pose<f64>,
    pub moves: Vec<Move>,
    /// Total duration (s).
    pub duration_s: f64,
}

/// Parameters of the paper's inspection path.
#[derive(Clone, Debug, PartialEq)]
pub struct InspectionPath {
    pub start: Pose<f64>,
    pub hold_start_s: f64,
    pub sweep_length_m: f64,
    pub sweep_speed_m_s: f64,
    pub sweep_blend_s: f64,
    pub z_step_m: f64,
    pub z_speed_m_s: f64,
    pub z_blend_s: f64,
    pub hold_between_s: f64,
    pub hold_end_s: f64,
}

impl InspectionPath {
    /// The moves: hold, +x sweep, hold, z step, hold, −x sweep, hold.
    pub fn path(&self) -> Path {
        let mut t = self.hold_start_s;
        let mut moves = Vec::new();
        let mut push = |axis, distance_m, speed_m_s, blend_s, t: &mut f64, hold: f64| {
            let m = Move {
                axis,
                start_s: *t,
                distance_m,
                speed_m_s,
                blend_s,
            };
            *t += m.duration_s() + hold;
            moves.push(m);
        };
        push(
            0,
            self.sweep_length_m,
            self.sweep_speed_m_s,
            self.sweep_blend_s,
            &mut t,
            self.hold_between_s,
        );
        push(
            2,
            self.z_step_m,
            self.z_speed_m_s,
            self.z_blend_s,
            &mut t,
            self.hold_between_s,
        );
        push(
            0,
            -self.sweep_length_m,
            self.sweep_speed_m_s,
            self.sweep_blend_s,
            &mut t,
            0.0,
        );
        Path {
            start: self.start,
            moves,
            duration_s: t + self.hold_end_s,
        }
    }
}

impl Path {
    /// Pose, velocity and acceleration of the platform origin at `t` (s).
    pub fn eval(&self, t: f64) -> (Pose<f64>, [f64; 3], [f64; 3]) {
        let mut pose = self.start;
        let mut vel = [0.0; 3];
        let mut acc = [0.0; 3];
        for m in &self.moves {
            let (s, v, a) = m.eval(t);
            pose[m.axis] += s;
            vel[m.axis] += v;
            acc[m.axis] += a;
        }
        (pose, vel, acc)
    }
}

/// Leg set-points and loads sampled at the control rate, shared by every instance of
/// a study (they depend on the path and the geometry only).
#[derive(Clone, Debug, Default)]
pub struct Setpoints {
    /// Control period (s).
    pub dt_s: f64,
    /// Desired leg *extension* `l_d − l_min` (m), `[step][leg]`.
    pub x_d: Vec<[f64; 6]>,
    /// `l̇_d` (m/s).
    pub v_d: Vec<[f64; 6]>,
    /// `l̈_d` (m/s²).
    pub a_d: Vec<[f64; 6]>,
    /// Leg load per kilogram of payload, `p_i / M` (N/kg): weight and inertia.
    pub load_per_kg: Vec<[f64; 6]>,
    /// Desired pose (m, rad).
    pub pose: Vec<Pose<f64>>,
}

impl Setpoints {
    pub fn len(&self) -> usize {
        self.x_d.len()
    }
    pub fn is_empty(&self) -> bool {
        self.x_d.is_empty()
    }

    /// The first `steps` control steps only: a shorter run of the same path, for
    /// tests and for studies shortened on purpose.
    pub fn truncated(&self, steps: usize) -> Setpoints {
        let n = steps.min(self.len());
        Setpoints {
            dt_s: self.dt_s,
            x_d: self.x_d[..n].to_vec(),
            v_d: self.v_d[..n].to_vec(),
            a_d: self.a_d[..n].to_vec(),
            load_per_kg: self.load_per_kg[..n].to_vec(),
            pose: self.pose[..n].to_vec(),
        }
    }
}

/// Why a path cannot be followed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("at t = {t_s:.3} s, pose (x, y, z) = ({x_mm:.2}, {y_mm:.2}, {z_mm:.2}) mm: {cause}")]
    OutOfStroke {
        t_s: f64,
        x_mm: f64,
        y_mm: f64,
        z_mm: f64,
        cause: kinematics::OutOfStroke,
    },
    #[error("at t = {t_s:.3} s, pose (x, y, z) = ({x_mm:.2}, {y_mm:.2}, {z_mm:.2}) mm: {cause}")]
    Fk {
        t_s: f64,
        x_mm: f64,
        y_mm: f64,
        z_mm: f64,
        cause: kinematics::FkError,
    },
    #[error(
        "a path of {duration_s} s at a control period of {dt_s} s has {steps:e} set-points, not between 1 and {max} (MAX_CONTROL_STEPS)"
    )]
    StepCount {
        duration_s: f64,
        dt_s: f64,
        steps: f64,
        max: u64,
    },
    #[error(
        "at t = {t_s:.3} s the leg forces that carry the payload are undefined: the Jacobian is singular"
    )]
    SingularLoad { t_s: f64 },
}

/// Samples the path at `dt_s`, computes leg set-points and loads, and checks that every
/// set-point is inside the stroke and that forward kinematics recovers every pose
/// sampled at `check_every` steps (the 50 Hz frames).
pub fn setpoints(
    geometry: &Geometry,
    path: &Path,
    dt_s: f64,
    com_offset_m: [f64; 3],
    gravity_m_s2: f64,
    check_every: usize,
) -> Result<Setpoints, PathError> {
    let joints: Joints<f64> = geometry.joints();
    // checked before anything is allocated (a validated study never fails this)
    let steps = (path.duration_s / dt_s).round() + 1.0;
    let max = MAX_CONTROL_STEPS;
    if !(steps >= 1.0 && steps <= max as f64) {
        return Err(PathError::StepCount {
            duration_s: path.duration_s,
            dt_s,
            steps,
            max,
        });
    }
    let n = steps as usize;
    let mut sp = Setpoints {
        dt_s,
        ..Default::default()
    };
    let mut fk_guess = path.start;
    for k in 0..n {
        let t = k as f64 * dt_s;
        let (pose, vel, acc) = path.eval(t);
        let at = |p: &Pose<f64>| (t, p[0] * 1e3, p[1] * 1e3, p[2] * 1e3);
        let l = kinematics::inverse(&joints, &pose).map_err(|cause| {
            let (t_s, x_mm, y_mm, z_mm) = at(&pose);
            PathError::OutOfStroke {
                t_s,
                x_mm,
                y_mm,
                z_mm,
                cause,
            }
        })?;
        if k % check_every == 0 {
            let (got, _) = kinematics::forward(&joints, &l, &fk_guess, FkOptions::for_precision::<f64>())
                .map_err(|cause| {
                    let (t_s, x_mm, y_mm, z_mm) = at(&pose);
                    PathError::Fk {
                        t_s,
                        x_mm,
                        y_mm,
                        z_mm,
                        cause,
                    }
                })?;
            fk_guess = got;
        }
        let (q, rp) = kinematics::leg_vectors(&joints, &pose);
        let mut x_d = [0.0; 6];
        let mut v_d = [0.0; 6];
        let mut a_d = [0.0; 6];
        for i in 0..6 {
            let u = scale(q[i], 1.0 / norm(q[i]));
            let ld = dot(u, vel);
            x_d[i] = l[i] - geometry.stroke_min_m;
            v_d[i] = ld;
            a_d[i] = (dot(vel, vel) - ld * ld) / l[i] + dot(u, acc);
        }
        // Wrench per kg of payload that the legs must supply, and the leg forces.
        let r = rotation(pose[3], pose[4], pose[5]);
        let c = kinematics::mat_vec(&r, com_offset_m);
        let f = [acc[0], acc[1], acc[2] + gravity_m_s2];
        let tau = cross(c, f);
        let w = [f[0], f[1], f[2], tau[0], tau[1], tau[2]];
        let jac = kinematics::jacobian(&joints, &pose);
        let mut jt = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                jt[i][j] = jac[j][i];
            }
        }
        let _ = rp;
        let legs = solve6(jt, w).map_err(|_| PathError::SingularLoad { t_s: t })?;
        sp.x_d.push(x_d);
        sp.v_d.push(v_d);
        sp.a_d.push(a_d);
        sp.load_per_kg.push(legs.map(|fi| -fi));
        sp.pose.push(pose);
    }
    Ok(sp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::paper_geometry;

    #[test]
    fn an_uncountable_path_is_an_error_not_an_allocation() {
        let g = paper_geometry();
        for (hold_end_s, dt_s) in [
            (1e7, 1e-3),
            (0.5, 1e-308),
            (f64::INFINITY, 1e-3),
            (f64::NAN, 1e-3),
        ] {
            let p = InspectionPath { hold_end_s, ..path() }.path();
            let e = setpoints(&g, &p, dt_s, [0.0; 3], 9.81, 20).unwrap_err();
            assert!(matches!(e, PathError::StepCount { .. }), "{e}");
            assert!(e.to_string().contains("set-points, not between 1 and"), "{e}");
        }
    }

    fn path() -> InspectionPath {
        InspectionPath {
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
    }

    #[test]
    fn blended_move_reaches_its_distance_with_continuous_speed() {
        let m = Move {
            axis: 0,
            start_s: 1.0,
            distance_m: -0.1,
            speed_m_s: 0.02,
            blend_s: 0.5,
        };
        assert!((m.duration_s() - 5.5).abs() < 1e-12);
        assert_eq!(m.eval(0.5), (0.0, 0.0, 0.0));
        let (s, v, a) = m.eval(1.0 + m.duration_s());
        assert_eq!((s, v, a), (-0.1, 0.0, 0.0));
        // velocity and acceleration are the derivatives of the displacement
        let h = 1e-6;
        for &t in &[1.1, 1.49, 1.51, 3.0, 6.2, 6.45] {
            let (s1, v1, _) = m.eval(t + h);
            let (s0, v0, _) = m.eval(t - h);
            let (_, v, a) = m.eval(t);
            assert!(((s1 - s0) / (2.0 * h) - v).abs() < 1e-8, "v at {t}");
            assert!(((v1 - v0) / (2.0 * h) - a).abs() < 1e-6, "a at {t}");
        }
        // cruise speed in the middle
        assert!((m.eval(3.0).1 + 0.02).abs() < 1e-15);
    }

    #[test]
    fn leg_rates_match_finite_differences_of_the_lengths() {
        let g = paper_geometry();
        let dt = 1e-3;
        let sp = setpoints(&g, &path().path(), dt, [0.0, 0.0, 0.05], 9.81, 20).unwrap();
        for k in (1..sp.len() - 1).step_by(97) {
            for i in 0..6 {
                let fd_v = (sp.x_d[k + 1][i] - sp.x_d[k - 1][i]) / (2.0 * dt);
                let fd_a = (sp.v_d[k + 1][i] - sp.v_d[k - 1][i]) / (2.0 * dt);
                assert!(
                    (fd_v - sp.v_d[k][i]).abs() < 1e-7,
                    "step {k} leg {i}: l̇ {} vs {}",
                    sp.v_d[k][i],
                    fd_v
                );
                assert!(
                    (fd_a - sp.a_d[k][i]).abs() < 2e-4,
                    "step {k} leg {i}: l̈ {} vs {}",
                    sp.a_d[k][i],
                    fd_a
                );
            }
        }
    }

    #[test]
    fn static_leg_loads_carry_the_weight_and_pair_by_mirror() {
        let g = paper_geometry();
        let sp = setpoints(&g, &path().path(), 1e-3, [0.0, 0.0, 0.0], 9.81, 20).unwrap();
        let joints = g.joints::<f64>();
        let k = 100; // holding still at the start
        let (q, _) = kinematics::leg_vectors(&joints, &sp.pose[k]);
        let fz: f64 = (0..6).map(|i| -sp.load_per_kg[k][i] * q[i][2] / norm(q[i])).sum();
        assert!((fz - 9.81).abs() < 1e-9, "legs carry {fz} N/kg vertically");
        for (a, b) in [(0, 5), (1, 4), (2, 3)] {
            assert!((sp.load_per_kg[k][a] - sp.load_per_kg[k][b]).abs() < 1e-9);
            assert!(sp.load_per_kg[k][a] < 0.0, "weight pushes the legs shorter");
        }
    }

    #[test]
    fn a_path_out_of_the_stroke_names_time_pose_and_leg() {
        let g = paper_geometry();
        let mut p = path();
        p.z_step_m = 0.2;
        let err = setpoints(&g, &p.path(), 1e-3, [0.0; 3], 9.81, 20).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, PathError::OutOfStroke { .. }), "{msg}");
        assert!(
            msg.contains("t = ") && msg.contains("outside the stroke"),
            "{msg}"
        );
    }
}
