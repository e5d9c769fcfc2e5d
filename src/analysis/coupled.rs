//! The coupled rigid-body platform in closed loop: a CPU-only `f64` reference of what
//! the decoupled kernels leave out.
//!
//! The kernels ([`crate::kernel`]) load each leg with the payload's force at the
//! *set-point* pose and acceleration, so that the actuators never feel the payload's
//! inertia at the pose they actually reach. Here the six legs drive one rigid body
//! ([`crate::model::platform_dynamics`]): the sensor, the controllers and the metrics
//! are the kernel's own ([`Sensor::sample`], [`Controller::step`], the same
//! [`Accumulator`]), stepped in the kernel's order at the control rate, and only the
//! plant differs.
//!
//! **The plant in leg space.** With `l̇ = J ν` and the body's Newton–Euler equations,
//! the forces the legs exert on the body are `F = M_l l̈ + c_l`
//! ([`crate::model::platform_dynamics::LegSpace`]: `M_l = J⁻ᵀ M_b J⁻¹`,
//! `c_l = J⁻ᵀ (h_b − W_g) − M_l J̇ν`). Each leg's motor side is the kernel's,
//! `m_i l̈_i = F_max,i d_i − b_i l̇_i + F_L,i + φ_i`, with the thread load
//! `F_L,i = −F_i − k_i x_i + w_i` (the body's push, the spring, the disturbance
//! `w_i = A_i sin(ω_i t + φ_i)`) and the friction `φ_i` of
//! [`crate::model::friction::Friction`] (the same `sliding` and `static_capacity`
//! functions the kernels call). Together:
//!
//! ```text
//! (diag(m) + M_l) l̈ = F_max d − b l̇ − k x + w − c_l + φ(l̇, F_L)
//! F_L = −(M_l l̈ + c_l) − k x + w
//! ```
//!
//! **Friction depends on `F_L`, which depends on `l̈`.** On each branch of the
//! thread loads' signs the sliding friction is linear in `F_L`:
//! `φ_i = −σ_i F₀(l̇_i) − κ_i F_L,i`, `κ_i = σ_i c(σ_i F_L,i) sgn F_L,i`
//! (`c = 1/η_f − 1` or `1 − η_b`), and `F_L = g − M_l l̈` with
//! `g = −c_l − k x + w`. So one branch is one linear solve,
//! `(diag(m) + M_l − diag(κ) M_l) l̈ = r − σ F₀ − κ g`; the branch is guessed from the
//! last solve and flipped for every leg whose `F_L` came out of the other sign, until
//! it is consistent (Newton's method on a piecewise-linear function: a pass or two;
//! the two branches agree at `F_L = 0`, so the friction is continuous there). A
//! fixed-point iteration on `φ` would contract only by the spectral radius of
//! `diag(c) M_l (diag(m) + M_l)⁻¹`, near 1 on this platform (a leg moving alone drags
//! 7.9 kg of a 3 kg payload, see the margins), so it is not used. Failing after
//! [`FRICTION_ITERATIONS`] passes is [`CoupledError::FrictionNotConverged`].
//!
//! **Legs at rest.** A leg whose friction holds it is *stuck*: its row of the system
//! is replaced by `l̈_i = 0` and its friction is what that takes, `φ_i = ((diag(m) +
//! M_l) l̈)_i − r_i`, so that `F_a,i = F_max d_i + F_L,i = −φ_i` with the coupled
//! `F_L`. At the start of every substep each stuck leg is tested against its static
//! capacity `F_s + c(σ F_L)|F_L|` (σ = sgn F_a), as the kernels test it; one that
//! breaks away slides in the direction σ from rest, and the test is repeated with
//! the others until no more break away. A sliding leg whose velocity changes sign
//! within a substep is set at rest at its end (its rate set to 0, the body's velocity
//! `ν = J⁻¹ l̇` with that leg's rate zeroed). The friction's direction is held over a
//! substep, so the scheme is RK4 on the smooth parts and first order at the stick
//! events: a fine fixed step, checked by a convergence test in the step size
//! (`tests::the_closed_loop_converges_in_the_step_size`).
//!
//! **What is the same as in the kernel.** The initial leg state
//! ([`RunSpec::initial_leg`]; the body starts at the pose those lengths give, moving
//! at `ν = J⁻¹ v₀`), the sensor's noise draws (the same counter-based keys), the
//! controllers and their `p_est` (the decoupled set-point load: what the SMC's model
//! knows), the duty held over each control period, the disturbance, the metrics. The
//! frames' pose is the body's true pose (no forward kinematics is needed). There are
//! no end-stops: a leg leaving the stroke is an error
//! ([`CoupledError::Dynamics`]).

use crate::analysis::calibration;
use crate::kernel::metrics::{Accumulator, RunMetrics};
use crate::kernel::{self, InstanceSpec, Record, RunSpec, Scenario, Trace, TraceStep, NOT_REACHED};
use crate::model::controller::{ControllerState, Law, Observation};
use crate::model::friction::Friction;
use crate::model::geometry::Joints;
use crate::model::linalg::solve6;
use crate::model::plant::{Actuator, DriveParams};
use crate::model::platform_dynamics::{BodyParams, CoupledPlatform, DynamicsError, LegSpace, State};
use crate::model::rng;
use crate::model::sensor::{Sensor, SensorState};
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::MonteCarlo;
use crate::study::Study;
use serde::Serialize;

/// Passes of the friction–load solve (each a linear solve on one branch of the thread
/// loads' signs) before it counts as failed.
pub const FRICTION_ITERATIONS: usize = 64;
/// A thread load this close to 0 on the other side of its branch counts as on it (N):
/// the friction then differs from the exact branch's by at most `c` times it.
pub const BRANCH_TOLERANCE_N: f64 = 1e-9;
/// RK4 substeps per control period of the reference (the kernels' paper study uses 2):
/// [`tests::the_closed_loop_converges_in_the_step_size`] measures what it buys.
pub const REFERENCE_SUBSTEPS: u32 = 8;
/// Halvings of a substep in which a sliding leg stops (see `CoupledLoop::substep`).
pub const STOP_REFINEMENTS: u32 = 5;

/// Why a coupled run stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoupledError {
    #[error("the coupled platform at t = {t_s:.4} s: {cause}")]
    Dynamics { t_s: f64, cause: DynamicsError },
    #[error(
        "the coupled platform at t = {t_s:.4} s: no consistent sign of the thread loads in {iterations} passes of the friction–load solve: the screw's load coefficient times the payload's share of the leg's mass is near or above 1"
    )]
    FrictionNotConverged { t_s: f64, iterations: usize },
    #[error("the coupled platform: {0}")]
    Setup(String),
}

/// How a leg's friction enters one solve.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    /// No friction on this leg.
    Free,
    /// Sliding in the direction ±1 (from rest, at a breakaway).
    Slide(f64),
    /// Held at rest by its friction.
    Stuck,
}

/// One solve of the leg-space system.
#[derive(Clone, Copy, Debug)]
struct Solved {
    /// `l̈` (m/s²).
    acc: [f64; 6],
    /// `F_L` (N).
    load: [f64; 6],
    /// `φ` (N).
    friction: [f64; 6],
    /// `F` (N): the forces the legs exert on the body.
    body: [f64; 6],
}

/// The coupled platform with one instance's legs.
pub struct CoupledLoop {
    platform: CoupledPlatform,
    joints: Joints<f64>,
    legs: [Actuator<f64>; 6],
    friction: [Friction<f64>; 6],
    amplitude: [f64; 6],
    omega: [f64; 6],
    phase: [f64; 6],
    /// The signs of the thread loads of the last solve, the next one's first guess.
    warm: std::cell::Cell<[f64; 6]>,
}

impl CoupledLoop {
    /// The plant of `instance` of run `run` carrying `body`.
    pub fn new(
        run: &RunSpec,
        instance: &InstanceSpec,
        body: &BodyParams,
        gravity_m_s2: f64,
    ) -> Result<Self, CoupledError> {
        let joints = run.geometry.joints();
        // the platform's own actuator is not used: each leg has its own here
        let none = Actuator {
            m: 0.0,
            b: 0.0,
            k: 0.0,
            f_max: 0.0,
        };
        let platform = CoupledPlatform::new(joints, body, none, gravity_m_s2)
            .map_err(|cause| CoupledError::Dynamics { t_s: 0.0, cause })?;
        Ok(CoupledLoop {
            platform,
            joints,
            legs: instance.legs.map(|l| l.actuator),
            friction: instance.legs.map(|l| Friction::new(&l.friction)),
            amplitude: instance.legs.map(|l| l.disturbance_amplitude_n),
            omega: instance.legs.map(|l| l.disturbance_omega_rad_s),
            phase: instance.legs.map(|l| l.disturbance_phase_rad),
            warm: std::cell::Cell::new([-1.0; 6]),
        })
    }

    fn disturbance(&self, t_s: f64) -> [f64; 6] {
        std::array::from_fn(|i| self.amplitude[i] * (self.omega[i] * t_s + self.phase[i]).sin())
    }

    /// The leg-space system at `s` for the drive forces `u` (`F_max d`), with each
    /// leg's friction mode, solved with the friction consistent with the load.
    fn solve(
        &self,
        t_s: f64,
        ls: &LegSpace,
        u: &[f64; 6],
        modes: &[Mode; 6],
    ) -> Result<Solved, CoupledError> {
        let w = self.disturbance(t_s);
        let lmin = self.joints.stroke_min;
        let x: [f64; 6] = std::array::from_fn(|i| ls.lengths_m[i] - lmin);
        let v = ls.rates_m_s;
        let mut a = ls.mass_kg;
        for (i, row) in a.iter_mut().enumerate() {
            row[i] += self.legs[i].m;
        }
        let r: [f64; 6] = std::array::from_fn(|i| {
            u[i] - self.legs[i].b * v[i] - self.legs[i].k * x[i] + w[i] - ls.bias_n[i]
        });
        let mut m = a;
        for i in 0..6 {
            if modes[i] == Mode::Stuck {
                m[i] = [0.0; 6];
                m[i][i] = 1.0;
            }
        }
        // The sliding legs' friction is linear in F_L on each branch of the sign of
        // F_L: φ_i = −σ_i F₀(v_i) − κ_i F_L,i, κ_i = σ_i c(σ_i, F_L) sgn F_L, and
        // F_L = g − M_l l̈, g = −c_l − k x + w. So each branch is one linear solve;
        // the branch (the sign of each F_L) is guessed from the last solve and
        // corrected until it is consistent (a few passes at most: Newton's method on a
        // piecewise-linear function).
        let g: [f64; 6] = std::array::from_fn(|i| -ls.bias_n[i] - self.legs[i].k * x[i] + w[i]);
        let mut sign_load = self.warm.get();
        for pass in 0..FRICTION_ITERATIONS {
            let mut mat = m;
            let mut rhs = [0.0; 6];
            for i in 0..6 {
                match modes[i] {
                    Mode::Stuck => {}
                    Mode::Free => rhs[i] = r[i],
                    Mode::Slide(sgn) => {
                        let kappa = sgn * self.friction[i].load_coefficient(sgn, sign_load[i]) * sign_load[i];
                        for j in 0..6 {
                            mat[i][j] -= kappa * ls.mass_kg[i][j];
                        }
                        rhs[i] = r[i] - sgn * self.friction[i].stribeck(v[i]) - kappa * g[i];
                    }
                }
            }
            let acc = solve6(mat, rhs).map_err(|_| CoupledError::Dynamics {
                t_s,
                cause: DynamicsError::SingularMass,
            })?;
            let body: [f64; 6] = std::array::from_fn(|i| {
                (0..6).map(|j| ls.mass_kg[i][j] * acc[j]).sum::<f64>() + ls.bias_n[i]
            });
            let load: [f64; 6] = std::array::from_fn(|i| -body[i] - self.legs[i].k * x[i] + w[i]);
            // a branch is consistent when F_L has its sign, to BRANCH_TOLERANCE_N (the
            // branches agree at F_L = 0, so a load that small on the other side moves
            // the friction by at most c times it)
            let mut wrong: Vec<usize> = (0..6)
                .filter(|&i| {
                    matches!(modes[i], Mode::Slide(_)) && load[i] * sign_load[i] < -BRANCH_TOLERANCE_N
                })
                .collect();
            if pass >= 8 && wrong.len() > 1 {
                // flipping them all at once may cycle: then one at a time, the worst first
                wrong.sort_by(|&i, &j| load[j].abs().total_cmp(&load[i].abs()));
                wrong.truncate(1);
            }
            if wrong.is_empty() {
                let friction: [f64; 6] = std::array::from_fn(|i| match modes[i] {
                    Mode::Free => 0.0,
                    Mode::Slide(sgn) => -self.friction[i].sliding(sgn, v[i], load[i]),
                    Mode::Stuck => (0..6).map(|j| a[i][j] * acc[j]).sum::<f64>() - r[i],
                });
                self.warm
                    .set(std::array::from_fn(|i| if load[i] < 0.0 { -1.0 } else { 1.0 }));
                return Ok(Solved {
                    acc,
                    load,
                    friction,
                    body,
                });
            }
            for i in wrong {
                sign_load[i] = -sign_load[i];
            }
        }
        Err(CoupledError::FrictionNotConverged {
            t_s,
            iterations: FRICTION_ITERATIONS,
        })
    }

    fn leg_space(&self, t_s: f64, s: &State) -> Result<LegSpace, CoupledError> {
        self.platform
            .leg_space(s)
            .map_err(|cause| CoupledError::Dynamics { t_s, cause })
    }

    /// The state's rate under `modes`.
    fn rate(
        &self,
        t_s: f64,
        y: &[f64; 12],
        u: &[f64; 6],
        modes: &[Mode; 6],
    ) -> Result<[f64; 12], CoupledError> {
        if let Some(&value) = y.iter().find(|v| !v.is_finite()) {
            return Err(CoupledError::Dynamics {
                t_s,
                cause: DynamicsError::NotFinite { what: "state", value },
            });
        }
        let s = State::from_array(y);
        let ls = self.leg_space(t_s, &s)?;
        let sol = self.solve(t_s, &ls, u, modes)?;
        self.platform
            .rate_for_leg_accelerations(&s, &ls, &sol.acc)
            .map_err(|cause| CoupledError::Dynamics { t_s, cause })
    }

    /// The modes at the start of a substep: stuck legs tested against their static
    /// capacity on the coupled load, repeatedly until none more breaks away.
    fn modes_at(
        &self,
        t_s: f64,
        ls: &LegSpace,
        u: &[f64; 6],
        stuck: &[bool; 6],
    ) -> Result<[Mode; 6], CoupledError> {
        let mut modes: [Mode; 6] = std::array::from_fn(|i| {
            if self.friction[i].is_none() {
                Mode::Free
            } else if stuck[i] {
                Mode::Stuck
            } else {
                Mode::Slide(if ls.rates_m_s[i] >= 0.0 { 1.0 } else { -1.0 })
            }
        });
        for _ in 0..6 {
            if !modes.contains(&Mode::Stuck) {
                break;
            }
            let sol = self.solve(t_s, ls, u, &modes)?;
            let mut broke = false;
            for i in 0..6 {
                if modes[i] != Mode::Stuck {
                    continue;
                }
                let fa = u[i] + sol.load[i];
                let sgn = if fa > 0.0 { 1.0 } else { -1.0 };
                if self.friction[i].breakaway_margin(sgn, fa, sol.load[i]) > 0.0 {
                    modes[i] = Mode::Slide(sgn);
                    broke = true;
                }
            }
            if !broke {
                break;
            }
        }
        Ok(modes)
    }

    /// One substep of `h_s` from `s` at `t_s` with the drive `u` held: RK4 with the
    /// friction modes held, then the legs that stopped set at rest. A substep in which
    /// a sliding leg stops is done again as two halves, down to
    /// 2^−[`STOP_REFINEMENTS`] of the substep, so that the stop is located to that
    /// fraction of it.
    fn substep(
        &self,
        t_s: f64,
        h_s: f64,
        s: &State,
        u: &[f64; 6],
        stuck: &mut [bool; 6],
    ) -> Result<State, CoupledError> {
        self.substep_refined(t_s, h_s, s, u, stuck, STOP_REFINEMENTS)
    }

    fn substep_refined(
        &self,
        t_s: f64,
        h_s: f64,
        s: &State,
        u: &[f64; 6],
        stuck: &mut [bool; 6],
        depth: u32,
    ) -> Result<State, CoupledError> {
        let before = *stuck;
        let out = self.substep_once(t_s, h_s, s, u, stuck)?;
        let stopped = (0..6).any(|i| stuck[i] && !before[i]);
        if !stopped || depth == 0 {
            return Ok(out);
        }
        *stuck = before;
        let half = 0.5 * h_s;
        let mid = self.substep_refined(t_s, half, s, u, stuck, depth - 1)?;
        self.substep_refined(t_s + half, half, &mid, u, stuck, depth - 1)
    }

    fn substep_once(
        &self,
        t_s: f64,
        h_s: f64,
        s: &State,
        u: &[f64; 6],
        stuck: &mut [bool; 6],
    ) -> Result<State, CoupledError> {
        let ls = self.leg_space(t_s, s)?;
        let modes = self.modes_at(t_s, &ls, u, stuck)?;
        let y0 = s.to_array();
        let at = |k: &[f64; 12], c: f64| -> [f64; 12] { std::array::from_fn(|i| y0[i] + c * k[i]) };
        let k1 = self.rate(t_s, &y0, u, &modes)?;
        let k2 = self.rate(t_s + 0.5 * h_s, &at(&k1, 0.5 * h_s), u, &modes)?;
        let k3 = self.rate(t_s + 0.5 * h_s, &at(&k2, 0.5 * h_s), u, &modes)?;
        let k4 = self.rate(t_s + h_s, &at(&k3, h_s), u, &modes)?;
        let y1: [f64; 12] =
            std::array::from_fn(|i| y0[i] + h_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        let s1 = State::from_array(&y1);
        let ls1 = self.leg_space(t_s + h_s, &s1)?;
        let mut rates = ls1.rates_m_s;
        let mut project = false;
        for i in 0..6 {
            match modes[i] {
                Mode::Slide(sgn) if sgn * rates[i] <= 0.0 => {
                    stuck[i] = true;
                    rates[i] = 0.0;
                    project = true;
                }
                Mode::Slide(_) | Mode::Free => stuck[i] = false,
                Mode::Stuck => {
                    rates[i] = 0.0;
                    project = true;
                }
            }
        }
        Ok(if project {
            self.platform.with_leg_rates(&s1, &ls1, &rates)
        } else {
            s1
        })
    }
}

/// A coupled run: the kernel's metrics and trace types.
#[derive(Clone, Debug)]
pub struct CoupledRun {
    pub metrics: RunMetrics,
    pub trace: Trace,
}

/// The payload the study describes as the coupled plant's body: a point mass of the
/// instance's payload at the study's centre of mass (the study gives no inertia tensor;
/// the decoupled load assumes the same body, so the two differ only by the tracking
/// error's share).
pub fn study_body(instance: &InstanceSpec, com_offset_m: [f64; 3]) -> BodyParams {
    BodyParams::point_mass(instance.payload_kg, com_offset_m)
}

/// Runs `scenario` through `sp` on the coupled platform carrying `body`, with
/// `substeps` RK4 substeps per control period, recording the trace as asked. The
/// metrics are the kernel's [`RunMetrics`] and the trace the kernel's [`Trace`] (its
/// `load_n` the payload's push on each leg, `−F_i`; `friction_n` the friction the
/// solve found), so that everything that reads a kernel run reads this one.
pub fn simulate(
    scenario: &Scenario,
    sp: &Setpoints,
    body: &BodyParams,
    gravity_m_s2: f64,
    substeps: u32,
    record: Record,
) -> Result<CoupledRun, CoupledError> {
    let run = &scenario.run;
    let inst = &scenario.instance;
    if sp.is_empty() {
        return Err(CoupledError::Setup("the path has no set-points".into()));
    }
    let plant = CoupledLoop::new(run, inst, body, gravity_m_s2)?;
    let joints = plant.joints;
    let lmin = joints.stroke_min;
    let sensor = Sensor::<f64>::new(
        run.sensor_bits,
        run.geometry.stroke_m(),
        run.velocity_cutoff_hz,
        run.dt_s,
    );
    // The reference models the plant the paper's study has: the drive's optional
    // elements (PWM deadband, electrical lag, backlash) are the kernel's alone.
    if inst.legs.iter().any(|l| l.drive != DriveParams::none()) {
        return Err(CoupledError::Setup(
            "the coupled reference has no PWM deadband, electrical lag or backlash; run it on a study without them".into(),
        ));
    }
    let init: [(f64, f64, f64, f64); 6] = std::array::from_fn(|i| {
        let (x, v, x_prev, v_est, _flank) = run.initial_leg::<f64>(&sensor, sp, inst, i);
        (x, v, x_prev, v_est)
    });
    let lengths: [f64; 6] = std::array::from_fn(|i| lmin + init[i].0);
    let pose = kernel::fk_fixed(&joints, &lengths, &sp.pose[0], 30, 1e-12).ok_or_else(|| {
        CoupledError::Setup("forward kinematics of the initial leg lengths did not converge".into())
    })?;
    let rest = State::at_rest(pose);
    let ls0 = plant.leg_space(0.0, &rest)?;
    let v0: [f64; 6] = std::array::from_fn(|i| init[i].1);
    let mut state = plant.platform.with_leg_rates(&rest, &ls0, &v0);
    let mut stuck: [bool; 6] = std::array::from_fn(|i| !plant.friction[i].is_none() && v0[i] == 0.0);
    let mut sensors: [SensorState<f64>; 6] = std::array::from_fn(|i| SensorState {
        x_prev: init[i].2,
        v_est: init[i].3,
    });
    let mut ctrl = [ControllerState::<f64>::default(); 6];
    let keys: [(u32, u32); 6] = std::array::from_fn(|i| {
        (
            rng::hash_prefix(run.seed, inst.index, 2 * i as u32),
            rng::hash_prefix(run.seed, inst.index, 2 * i as u32 + 1),
        )
    });
    let (lp, li) = run.controller.surface_gains();
    let mut acc = Accumulator::<f64>::default();
    let mut prev_duty = [0.0; 6];
    let mut trace = Trace::default();
    let dt = run.dt_s;
    let h = dt / substeps.max(1) as f64;
    for k in 0..sp.len() {
        let t = k as f64 * dt;
        let ls = plant.leg_space(t, &state)?;
        let x: [f64; 6] = std::array::from_fn(|i| ls.lengths_m[i] - lmin);
        let v = ls.rates_m_s;
        // 1–2: sensor and controller
        let mut duty = [0.0; 6];
        let mut unsat = [0.0; 6];
        let mut s_var = [0.0; 6];
        let mut meas = [0.0; 6];
        let mut vest = [0.0; 6];
        for i in 0..6 {
            let z: f64 = rng::normal_keyed(keys[i].0, keys[i].1, k as u32);
            let noise = if inst.noise_counts > 0.0 {
                inst.noise_counts * z
            } else {
                0.0
            };
            let (xm, vm) = sensor.sample(&mut sensors[i], x[i], noise);
            let obs = Observation {
                x: xm,
                v: vm,
                x_d: sp.x_d[k][i],
                v_d: sp.v_d[k][i],
                a_d: sp.a_d[k][i],
                p_est: inst.payload_nominal_kg * sp.load_per_kg[k][i],
            };
            let cmd = run.controller.step(&mut ctrl[i], &obs, dt);
            duty[i] = cmd.duty;
            unsat[i] = cmd.unsaturated;
            s_var[i] = cmd.s;
            meas[i] = xm;
            vest[i] = vm;
        }
        // 3: the metrics, as the kernel accumulates them
        let mut total = 0.0;
        for i in 0..6 {
            let e = x[i] - sp.x_d[k][i];
            acc.sum_abs_e[i] += e.abs();
            acc.sum_sq_e[i] += e * e;
            acc.max_e[i] = acc.max_e[i].max(e);
            acc.min_e[i] = acc.min_e[i].min(e);
            let p = duty[i].abs() * inst.legs[i].power_max_w;
            acc.sum_power[i] += p;
            acc.max_power[i] = acc.max_power[i].max(p);
            if k > 0 {
                acc.sum_abs_dd[i] += (duty[i] - prev_duty[i]).abs();
                acc.reversals[i] += u32::from(duty[i] * prev_duty[i] < 0.0);
            }
            prev_duty[i] = duty[i];
            acc.saturated[i] += u32::from(unsat[i].abs() > 1.0);
            let s_true = ((v[i] - sp.v_d[k][i]) + lp * e) + li * ctrl[i].integral;
            let a = s_true.abs();
            if acc.reach_step[i] == NOT_REACHED && a <= run.kernel_band_m_s() {
                acc.reach_step[i] = k as u32;
            }
            if acc.reach_step[i] != NOT_REACHED {
                acc.max_s_after[i] = acc.max_s_after[i].max(a);
                if k as u32 >= acc.reach_step[i].wrapping_add(run.settle_steps) {
                    acc.max_s_settled[i] = acc.max_s_settled[i].max(a);
                }
            }
            total += p;
            let sa = s_var[i].abs();
            acc.sum_abs_s += sa;
            acc.sum_sq_s += sa * sa;
            acc.max_abs_s = acc.max_abs_s.max(sa);
        }
        acc.peak_total_power = acc.peak_total_power.max(total);
        acc.steps += 1;
        // 4: the frames, from the body's true pose
        let frame = k % run.log_every == 0;
        if frame {
            acc.frames += 1;
            for c in 0..6 {
                let err = state.pose[c] - sp.pose[k][c];
                acc.max_pose[c] = acc.max_pose[c].max(err.abs());
                acc.sum_sq_pose[c] += err * err;
            }
            if (state.pose[2] - sp.pose[k][2]).abs() <= run.focus_tol_m {
                acc.focused += 1;
            }
        }
        let u: [f64; 6] = std::array::from_fn(|i| inst.legs[i].actuator.f_max * duty[i]);
        if record == Record::Every || (record == Record::Frames && frame) {
            let modes = plant.modes_at(t, &ls, &u, &stuck)?;
            let sol = plant.solve(t, &ls, &u, &modes)?;
            let w = plant.disturbance(t);
            let mm = |m: f64| m * 1e3;
            trace.steps.push(TraceStep {
                t_s: t,
                l_d_mm: std::array::from_fn(|i| (sp.x_d[k][i] + lmin) * 1e3),
                l_mm: std::array::from_fn(|i| ls.lengths_m[i] * 1e3),
                l_meas_mm: std::array::from_fn(|i| (meas[i] + lmin) * 1e3),
                v_est_mm_s: vest.map(mm),
                v_mm_s: v.map(mm),
                load_n: sol.body.map(|f| -f),
                disturbance_n: w,
                friction_n: sol.friction,
                e_mm: std::array::from_fn(|i| mm(x[i] - sp.x_d[k][i])),
                duty,
                power_w: std::array::from_fn(|i| duty[i].abs() * inst.legs[i].power_max_w),
                s_mm_s: s_var.map(mm),
                abs_error_sum_mm: (0..6).map(|i| mm((x[i] - sp.x_d[k][i]).abs())).sum(),
                total_power_w: total,
                pose_d: kernel::pose_report(&sp.pose[k]),
                pose: frame.then(|| kernel::pose_report(&state.pose)),
            });
        }
        // 5: the plant over the period, the duty held
        if k + 1 < sp.len() {
            for j in 0..substeps.max(1) {
                state = plant.substep(t + j as f64 * h, h, &state, &u, &mut stuck)?;
            }
            kernel_stroke_check(&joints, &state, t + dt)?;
        }
    }
    Ok(CoupledRun {
        metrics: acc.finish(run),
        trace,
    })
}

fn kernel_stroke_check(joints: &Joints<f64>, s: &State, t_s: f64) -> Result<(), CoupledError> {
    crate::model::kinematics::inverse(joints, &s.pose)
        .map(|_| ())
        .map_err(|e| CoupledError::Dynamics {
            t_s,
            cause: DynamicsError::OutOfStroke(e),
        })
}

// ---------------------------------------------------------------------------------------
// How far the decoupled model is from the coupled one
// ---------------------------------------------------------------------------------------

/// One of the paper's figures on both plants.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FigureGap {
    /// What it is, with its unit in the name (`mean_abs_error_sum_mm`, …).
    pub figure: String,
    pub decoupled: f64,
    pub coupled: f64,
}

/// One controller's run on both plants.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct LawGap {
    /// The controller's name in the study.
    pub controller: String,
    pub law: Law,
    /// The figures the paper's targets judge ([`calibration::facts`] and the run's
    /// mean accumulated error and power).
    pub figures: Vec<FigureGap>,
    /// The largest difference of any leg's error `x − x_d` between the plants at the
    /// same control step (mm).
    pub max_leg_error_gap_mm: f64,
    /// The largest difference of any leg's thread load (payload, disturbance, spring)
    /// between the plants at the same control step (N).
    pub max_thread_load_gap_n: f64,
    /// The largest thread load of the decoupled run (N), for scale.
    pub max_thread_load_n: f64,
    /// At each logged frame: `[t (s), largest |Δe| over the legs (mm), largest |ΔF_L|
    /// over the legs (N)]`.
    pub series: Vec<[f64; 3]>,
}

/// A target of the paper judged on both plants.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct TargetGap {
    pub target: String,
    pub paper: String,
    pub decoupled: String,
    pub decoupled_met: bool,
    pub coupled: String,
    pub coupled_met: bool,
}

/// The decoupled kernel (`f64`, CPU) against the coupled reference on the study's
/// path and nominal platform, each controller, and the paper's targets judged on both.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct CouplingGap {
    /// The body the coupled plant carried (kg; its centre of mass in frame P, mm).
    pub payload_kg: f64,
    pub com_offset_mm: [f64; 3],
    /// RK4 substeps per control period of the coupled run.
    pub substeps: u32,
    pub laws: Vec<LawGap>,
    /// Empty without a `[paper]` section or without a PI and an SMC controller.
    pub targets: Vec<TargetGap>,
    /// Targets met on each plant.
    pub decoupled_met: usize,
    pub coupled_met: usize,
}

/// The gap over sampled platforms: each platform's largest per-leg error and load gap,
/// and its mean accumulated error on both plants.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PlatformGap {
    pub instance: u64,
    pub controller: String,
    pub max_leg_error_gap_mm: f64,
    pub max_thread_load_gap_n: f64,
    pub decoupled_mean_abs_error_sum_mm: f64,
    pub coupled_mean_abs_error_sum_mm: f64,
}

/// Sampled platforms of a Monte Carlo study whose gap [`platforms_gap`] measures.
pub const GAP_PLATFORMS: usize = 8;

fn figures_of(m: &RunMetrics, f: &calibration::Facts) -> Vec<(&'static str, f64)> {
    vec![
        ("mean_abs_error_sum_mm", m.mean_abs_error_sum_mm),
        ("mean_power_w", m.mean_power_w),
        ("first_hold_mm", f.first_hold_mm),
        ("holds_mm", f.holds_mm),
        ("upper_error_mm", f.upper_mm),
        ("lower_error_mm", f.lower_mm),
        ("peak_moving_error_mm", f.peak_moving_mm),
    ]
}

fn series_gap(
    dec: &Trace,
    cou: &Trace,
    k: f64,
    lmin_mm: f64,
    log_every: usize,
) -> (f64, f64, f64, Vec<[f64; 3]>) {
    let (mut de, mut dl, mut lmax) = (0.0f64, 0.0f64, 0.0f64);
    let mut series = Vec::new();
    for (j, (a, b)) in dec.steps.iter().zip(&cou.steps).enumerate() {
        let (mut se, mut sl) = (0.0f64, 0.0f64);
        for i in 0..6 {
            // the thread load F_L = p + w − k x
            let la = a.load_n[i] + a.disturbance_n[i] - k * (a.l_mm[i] - lmin_mm) * 1e-3;
            let lb = b.load_n[i] + b.disturbance_n[i] - k * (b.l_mm[i] - lmin_mm) * 1e-3;
            se = se.max((a.e_mm[i] - b.e_mm[i]).abs());
            sl = sl.max((la - lb).abs());
            lmax = lmax.max(la.abs());
        }
        de = de.max(se);
        dl = dl.max(sl);
        if j % log_every.max(1) == 0 {
            series.push([a.t_s, se, sl]);
        }
    }
    (de, dl, lmax, series)
}

/// Both plants' runs of one scenario: the decoupled kernel in `f64` and the coupled
/// reference carrying the point-mass payload of the instance.
pub fn both(
    study: &Study,
    scenario: &Scenario,
    sp: &Setpoints,
    substeps: u32,
) -> Result<((RunMetrics, Trace), CoupledRun), CoupledError> {
    let dec = kernel::simulate::<f64>(scenario, sp, Record::Every);
    let body = study_body(&scenario.instance, study.com_offset_m);
    let cou = simulate(scenario, sp, &body, study.gravity_m_s2, substeps, Record::Every)?;
    Ok((dec, cou))
}

/// The paper's runs on the coupled plant: the study's PI and SMC controllers
/// ([`Study::paper_controller`]) on its nominal platform over its whole path, at
/// [`REFERENCE_SUBSTEPS`], with the kernel's metric and trace types, so that
/// [`calibration::facts`] and [`calibration::targets`] apply unchanged.
pub fn paper_runs_coupled(study: &Study) -> Result<CoupledPaperRuns, CoupledError> {
    let sp = study
        .setpoints()
        .map_err(|e| CoupledError::Setup(e.to_string()))?;
    let one = |law: Law| -> Result<CoupledRun, CoupledError> {
        let c = study
            .paper_controller(law)
            .ok_or_else(|| CoupledError::Setup(format!("the study has no {} controller", law.name())))?;
        let sc = study.scenario(c);
        let body = study_body(&sc.instance, study.com_offset_m);
        simulate(
            &sc,
            &sp,
            &body,
            study.gravity_m_s2,
            REFERENCE_SUBSTEPS,
            Record::Every,
        )
    };
    Ok(CoupledPaperRuns {
        pi: one(Law::Pi)?,
        smc: one(Law::Smc)?,
    })
}

/// The PI's and the SMC's runs on the coupled plant ([`paper_runs_coupled`]).
#[derive(Clone, Debug)]
pub struct CoupledPaperRuns {
    pub pi: CoupledRun,
    pub smc: CoupledRun,
}

/// The gap on the study's nominal platform and path, every controller, at
/// `substeps` RK4 substeps per period of the coupled plant.
pub fn coupling_gap(study: &Study, sp: &Setpoints, substeps: u32) -> Result<CouplingGap, CoupledError> {
    let mut laws = Vec::new();
    let mut runs = Vec::new();
    for c in &study.controllers {
        let sc = study.scenario(c);
        let ((dm, dt), cou) = both(study, &sc, sp, substeps)?;
        let (fd, fc) = (calibration::facts(&dt), calibration::facts(&cou.trace));
        let figures = figures_of(&dm, &fd)
            .into_iter()
            .zip(figures_of(&cou.metrics, &fc))
            .map(|((name, d), (_, c))| FigureGap {
                figure: name.into(),
                decoupled: d,
                coupled: c,
            })
            .collect();
        let (de, dl, lmax, series) = series_gap(
            &dt,
            &cou.trace,
            sc.instance.legs[0].actuator.k,
            study.geometry.stroke_min_m * 1e3,
            study.log_every,
        );
        laws.push(LawGap {
            controller: c.name.clone(),
            law: c.law,
            figures,
            max_leg_error_gap_mm: de,
            max_thread_load_gap_n: dl,
            max_thread_load_n: lmax,
            series,
        });
        runs.push((c.name.clone(), (dm, fd), (cou.metrics, fc)));
    }
    let find = |law: Law| {
        let name = &study.paper_controller(law)?.name;
        runs.iter().find(|r| &r.0 == name)
    };
    let mut targets = Vec::new();
    if let (Some(paper), Some(pi), Some(smc)) = (&study.paper, find(Law::Pi), find(Law::Smc)) {
        // one sensor count (mm), as the calibration judges "practically the same"
        let count = study.geometry.stroke_m() * 1e3 / ((1u64 << study.sensor_bits) - 1) as f64;
        let td = calibration::targets(paper, (&pi.1 .0, &pi.1 .1), (&smc.1 .0, &smc.1 .1), count);
        let tc = calibration::targets(paper, (&pi.2 .0, &pi.2 .1), (&smc.2 .0, &smc.2 .1), count);
        for (d, c) in td.into_iter().zip(tc) {
            targets.push(TargetGap {
                target: d.target,
                paper: d.paper,
                decoupled: d.model,
                decoupled_met: d.met,
                coupled: c.model,
                coupled_met: c.met,
            });
        }
    }
    Ok(CouplingGap {
        payload_kg: study.payload_kg,
        com_offset_mm: study.com_offset_m.map(|v| v * 1e3),
        substeps,
        laws,
        decoupled_met: targets.iter().filter(|t| t.decoupled_met).count(),
        coupled_met: targets.iter().filter(|t| t.coupled_met).count(),
        targets,
    })
}

/// The gap on the first [`GAP_PLATFORMS`] sampled platforms of the Monte Carlo study
/// `mc` (its own sampler, so the same platforms on every run), every controller, at
/// the study's substeps (the kernels' step: the gap then holds no step-size error of
/// the reference beyond the kernels' own). Platforms in parallel, gathered in order.
pub fn platforms_gap(
    study: &Study,
    sp: &Setpoints,
    mc: &MonteCarlo,
) -> Result<Vec<PlatformGap>, CoupledError> {
    use rayon::prelude::*;
    let n = GAP_PLATFORMS.min(mc.instances as usize) as u64;
    // the study's own sampler over all its instances, so these are its first platforms
    let sampler = mc
        .sampler(mc.instances.max(1))
        .map_err(|e| CoupledError::Setup(e.to_string()))?;
    let nominal = study.nominal_instance();
    let jobs: Vec<(u64, usize)> = (0..n)
        .flat_map(|i| (0..study.controllers.len()).map(move |c| (i, c)))
        .collect();
    let out: Vec<Result<PlatformGap, CoupledError>> = jobs
        .par_iter()
        .map(|&(i, c)| {
            let (inst, _) = mc.instance(&sampler, &nominal, i);
            let ctrl = &study.controllers[c];
            let sc = Scenario {
                run: study.run_spec(ctrl),
                instance: inst,
            };
            let ((dm, dt), cou) = both(study, &sc, sp, study.substeps)?;
            let (de, dl, _, _) = series_gap(
                &dt,
                &cou.trace,
                inst.legs[0].actuator.k,
                study.geometry.stroke_min_m * 1e3,
                study.log_every,
            );
            Ok(PlatformGap {
                instance: i,
                controller: ctrl.name.clone(),
                max_leg_error_gap_mm: de,
                max_thread_load_gap_n: dl,
                decoupled_mean_abs_error_sum_mm: dm.mean_abs_error_sum_mm,
                coupled_mean_abs_error_sum_mm: cou.metrics.mean_abs_error_sum_mm,
            })
        })
        .collect();
    out.into_iter().collect()
}

#[cfg(test)]
mod tests;
