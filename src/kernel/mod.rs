//! The 1 kHz loop that ties the sensor, a controller, the plant and the metrics
//! together: the CPU kernel, and the reference every other backend is checked against.
//!
//! Order within control step k (t_k = k T):
//! 1. every leg's sensor samples the true extension `x(t_k)` (quantised, noisy) and
//!    updates its velocity estimate;
//! 2. the controller computes the duty from the reading and the set-point at t_k;
//! 3. the metrics take the true error `x(t_k) − x_d(t_k)` and the duty;
//! 4. every `log_every` steps (the 50 Hz frames), forward kinematics of the true leg
//!    lengths gives the platform pose, compared with the desired pose;
//! 5. the plant advances to t_{k+1} with the duty held.
//!
//! **Layout.** The kernel steps a [`Block`] of `N` *lanes*, one lane per leg of
//! `N / 6` instances, as a structure of arrays: every per-leg phase is a loop over
//! the lanes with no data dependence between them, which the compiler vectorises.
//! Legs meet only in forward kinematics and the platform-level metrics, done per
//! instance at the frames. A single run (`N = 6`) is the same code.
//!
//! Forward kinematics at the frames takes a fixed number of Newton–Raphson iterations
//! from the previous frame's pose (the pose moves well under a millimetre in 20 ms, so
//! three iterations reach the rounding floor); a frame whose residual is still above
//! the precision's tolerance, or whose Jacobian is singular, counts as an FK failure
//! and out of focus. A fixed count keeps every backend doing the same work.
//!
//! An instance whose state becomes non-finite or runs away is flagged as diverged and
//! frozen; the other lanes go on.

pub mod flops;
pub mod metrics;

use crate::kernel::metrics::{Accumulator, RunMetrics};
use crate::model::controller::{ControlLaw, Controller, ControllerState, Observation};
use crate::model::friction::{self, EventLanes, Friction, FrictionLanes, FrictionParams};
use crate::model::geometry::{Geometry, Joints};
use crate::model::kinematics::{self, FkOptions, Pose};
use crate::model::linalg::solve6;
use crate::model::plant::{self, Actuator, Disturbance, Drive, DriveParams};
use crate::model::real::{Phase, Real};
use crate::model::rng;
use crate::model::sensor::{Sensor, SensorState};
use crate::model::trajectory::Setpoints;

/// One leg of one instance as the host describes it (SI units, f64).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegSpec {
    /// The true actuator.
    pub actuator: Actuator<f64>,
    /// Power at full duty (W).
    pub power_max_w: f64,
    pub disturbance_amplitude_n: f64,
    pub disturbance_omega_rad_s: f64,
    pub disturbance_phase_rad: f64,
    /// The actuator's dry friction and its screw's efficiencies
    /// ([`FrictionParams::none`]: the frictionless plant).
    pub friction: FrictionParams,
    /// The leg's extension at t = 0 minus its first set-point (m; 0: the run starts
    /// on the set-point). See [`RunSpec::initial_leg`].
    pub initial_offset_m: f64,
    /// The PWM deadband, the motor's electrical lag and the screw's backlash
    /// ([`DriveParams::none`]: none of them).
    pub drive: DriveParams,
}

/// One platform instance: what may differ from one instance to the next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InstanceSpec {
    pub legs: [LegSpec; 6],
    /// True payload mass (kg) and the controllers' value for it (kg).
    pub payload_kg: f64,
    pub payload_nominal_kg: f64,
    /// Sensor noise standard deviation (counts).
    pub noise_counts: f64,
    /// The instance's number: the random-number key.
    pub index: u32,
}

/// What every instance of a run shares.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSpec {
    pub geometry: Geometry,
    pub sensor_bits: u32,
    pub velocity_cutoff_hz: f64,
    /// Control period (s).
    pub dt_s: f64,
    /// The controller, with the nominal model it uses.
    pub controller: Controller<f64>,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Control steps per logged frame (20 for 50 Hz at 1 kHz).
    pub log_every: usize,
    /// Focus tolerance on the z error (m).
    pub focus_tol_m: f64,
    /// Random-number seed.
    pub seed: u32,
    /// Newton–Raphson iterations of forward kinematics per frame.
    pub fk_iterations: usize,
    /// Every leg starts this much faster or slower than its set-point (m/s), so that
    /// an SMC run begins off the sliding surface and has a reaching phase (0: at rest
    /// on it); `start_sign` says which, leg by leg.
    pub initial_velocity_error_m_s: f64,
    /// The side of the sliding surface each leg starts on ([`StartSign::of`]).
    pub start_sign: StartSign,
    /// The largest position offset from its first set-point a leg may start at (m, a
    /// magnitude; 0: none): leg `i` of instance `k` starts `e₀ = σ u E₀` off, `u`
    /// uniform in `[0, 1]` ([`RunSpec::start_offset_of`]), on top of the instance's
    /// own [`LegSpec::initial_offset_m`], and its velocity error is lowered by
    /// `start_lambda_p_per_s × e₀`, so that on the surface with that `λ_P` its `s(0)`
    /// is `σ × initial_velocity_error_m_s` whatever the offset.
    pub start_offset_m: f64,
    /// The `λ_P` (1/s) of the surface whose `s(0)` the start offsets leave unchanged
    /// (the studied SMC's; every controller of a study starts from the same state).
    pub start_lambda_p_per_s: f64,
    /// The band `|s| ≤ band` on the *true* sliding variable that the SMC's bound check
    /// watches (m/s; see [`crate::kernel::metrics::BandCheck`]). Infinite: no check.
    pub band_m_s: f64,
    /// Steps after entering the band before the settled maximum starts (the entry
    /// value itself is near the band, so the settled maximum shows the margin).
    pub settle_steps: u32,
}

impl RunSpec {
    /// The band as the kernels get it: an infinite band ("no check") becomes the
    /// finite [`FINITE_BOUND`], since WGSL may assume that no value is infinite.
    pub fn kernel_band_m_s(&self) -> f64 {
        if self.band_m_s.is_finite() {
            self.band_m_s
        } else {
            FINITE_BOUND
        }
    }
}

/// Marks a leg whose true sliding variable has not yet entered the band.
pub const NOT_REACHED: u32 = u32::MAX;

/// The counter-based stream of [`StartSign::Random`]'s draw for leg `i`: `START_STREAM
/// + i`, apart from the sensor noise's and the jitter's streams.
pub const START_STREAM: u32 = 2000;

/// The counter-based stream of the fraction `u` of [`RunSpec::start_offset_m`] that leg
/// `i` starts at: `START_OFFSET_STREAM + i`.
pub const START_OFFSET_STREAM: u32 = 2100;

/// Which side of the sliding surface each leg of a run starts on: the sign of its
/// initial velocity error, and so of `s(0)`.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StartSign {
    /// Every leg above its set-point's speed: `s(0) > 0`.
    #[default]
    Positive,
    /// Every leg below it: `s(0) < 0`.
    Negative,
    /// Leg `i` of instance `k` on side `(−1)^(k + i)`: three legs on each side in every
    /// instance, and every leg on both sides over two consecutive instances.
    Alternate,
    /// Each leg's side drawn from the counter-based generator keyed by the run's seed,
    /// the instance and the leg ([`START_STREAM`]): the same on every backend, shard and
    /// thread count.
    Random,
}

impl StartSign {
    /// The sign (±1) of leg `leg`'s initial velocity error in instance `index` of a
    /// run with `seed`.
    pub fn of(self, seed: u32, index: u32, leg: usize) -> f64 {
        match self {
            StartSign::Positive => 1.0,
            StartSign::Negative => -1.0,
            StartSign::Alternate => {
                if (index as usize + leg).is_multiple_of(2) {
                    1.0
                } else {
                    -1.0
                }
            }
            StartSign::Random => {
                if rng::hash4(seed, index, START_STREAM + leg as u32, 0) & 1 == 0 {
                    1.0
                } else {
                    -1.0
                }
            }
        }
    }

    /// The name a study file gives it.
    pub fn name(self) -> &'static str {
        match self {
            StartSign::Positive => "positive",
            StartSign::Negative => "negative",
            StartSign::Alternate => "alternate",
            StartSign::Random => "random",
        }
    }
}

impl InstanceSpec {
    /// This instance with every plant, load and disturbance parameter scaled by an
    /// independent factor uniform in `[1 − fraction, 1 + fraction]`, drawn from the
    /// counter-based generator keyed by `(seed, index)`: the same instance on every
    /// backend, shard and thread count. The controllers' values are left alone.
    pub fn jittered(&self, seed: u32, index: u32, fraction: f64) -> InstanceSpec {
        let mut draw = 0u32;
        let mut f = || {
            draw += 1;
            let u: f64 = rng::uniform(rng::hash4(seed, index, 1000 + draw, 0));
            1.0 + fraction * (2.0 * u - 1.0)
        };
        let mut out = *self;
        for leg in &mut out.legs {
            leg.actuator.m *= f();
            leg.actuator.b *= f();
            leg.actuator.k *= f();
            leg.actuator.f_max *= f();
            leg.power_max_w *= f();
            leg.disturbance_amplitude_n *= f();
            leg.disturbance_omega_rad_s *= f();
            leg.disturbance_phase_rad += 2.0 * std::f64::consts::PI * (f() - 1.0);
        }
        out.payload_kg *= f();
        out.noise_counts *= f();
        out.index = index;
        out
    }
}

/// A single instance with its run: what [`simulate`] takes.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub run: RunSpec,
    pub instance: InstanceSpec,
}

/// One recorded control step, in report units (mm, mm/s, W, degrees).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct TraceStep {
    pub t_s: f64,
    pub l_d_mm: [f64; 6],
    pub l_mm: [f64; 6],
    pub l_meas_mm: [f64; 6],
    pub v_est_mm_s: [f64; 6],
    /// The true extension rate (mm/s), which the controllers do not see.
    pub v_mm_s: [f64; 6],
    /// The payload's load on each leg at this sample (N; negative pushes it shorter).
    pub load_n: [f64; 6],
    /// The bounded disturbance `A sin(ω t + φ)` on each leg at this sample (N).
    pub disturbance_n: [f64; 6],
    /// The friction force on each leg at this sample, with this sample's duty (N,
    /// positive pushes it longer): sliding, `−sgn v [F₀(v) + c |F_L|]`; at rest, the
    /// static force that holds it, up to the breakaway capacity.
    pub friction_n: [f64; 6],
    pub e_mm: [f64; 6],
    pub duty: [f64; 6],
    pub power_w: [f64; 6],
    pub s_mm_s: [f64; 6],
    pub abs_error_sum_mm: f64,
    pub total_power_w: f64,
    /// Desired pose (mm, deg).
    pub pose_d: [f64; 6],
    /// Pose from forward kinematics of the true lengths (mm, deg), on frames only.
    pub pose: Option<[f64; 6]>,
}

/// A run's time series.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    pub steps: Vec<TraceStep>,
}

/// Which steps to record: none, frames only (50 Hz) or every control step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Record {
    None,
    Frames,
    Every,
}

/// A pose in SI (m, rad) in the trace's report units (mm, degrees).
pub fn pose_report(p: &[f64; 6]) -> [f64; 6] {
    [
        p[0] * 1e3,
        p[1] * 1e3,
        p[2] * 1e3,
        p[3].to_degrees(),
        p[4].to_degrees(),
        p[5].to_degrees(),
    ]
}

/// Extension rate above which a run counts as diverged (m/s): a hundred times any
/// actuator's plausible no-load speed.
pub const RUNAWAY_SPEED_M_S: f64 = 10.0;

/// Lanes of the lockstep event path ([`friction::substep_after_slide_lanes`]): one
/// AVX2 vector of `f32`. A block's event substeps are few (about four of 48 lanes under
/// the paper's chattering SMC), so a wider group would mostly compute padding.
pub const EVENT_LANES: usize = 8;

/// Magnitude above which a state value counts as non-finite.
pub const FINITE_BOUND: f64 = 1e30;

/// Floats per control step in the packed set-point table: for each leg
/// `x_d, v_d, a_d, load per kg` (24), then the desired pose (6) and 2 of padding, so
/// that a step is eight `vec4<f32>` in the shader.
pub const SETPOINT_STRIDE: usize = 32;

/// Floats per leg at the start of a packed set-point row (`x_d, v_d, a_d, load`).
pub const SETPOINT_LEG_FLOATS: usize = 4;

/// Where the desired pose starts in a packed set-point row.
pub const SETPOINT_POSE: usize = 24;

/// The set-points packed at precision `T` (see [`SETPOINT_STRIDE`]).
pub fn pack_setpoints<T: Real>(sp: &Setpoints) -> Vec<T> {
    let mut out = vec![T::zero(); sp.len() * SETPOINT_STRIDE];
    for k in 0..sp.len() {
        let row = &mut out[k * SETPOINT_STRIDE..(k + 1) * SETPOINT_STRIDE];
        for i in 0..6 {
            let leg = &mut row[SETPOINT_LEG_FLOATS * i..SETPOINT_LEG_FLOATS * (i + 1)];
            leg[0] = T::c(sp.x_d[k][i]);
            leg[1] = T::c(sp.v_d[k][i]);
            leg[2] = T::c(sp.a_d[k][i]);
            leg[3] = T::c(sp.load_per_kg[k][i]);
        }
        for c in 0..6 {
            row[SETPOINT_POSE + c] = T::c(sp.pose[k][c]);
        }
    }
    out
}

impl RunSpec {
    /// FK tolerance at precision `T`.
    pub fn fk_options<T: Real>(&self) -> FkOptions {
        let mut o = FkOptions::for_precision::<T>();
        if T::epsilon().f64() < 1e-10 {
            // a fixed iteration count from a warm start: allow 1 nm in f64
            o.tolerance_m = 1e-9;
        }
        o.max_iterations = self.fk_iterations;
        o
    }
}

impl RunSpec {
    /// Leg `i`'s initial velocity error (m/s): [`RunSpec::initial_velocity_error_m_s`]
    /// on the side [`RunSpec::start_sign`] gives it, less `λ_P e₀` for its start
    /// offset `e₀` ([`RunSpec::start_offset_m`]).
    pub fn initial_velocity_error_of(&self, inst: &InstanceSpec, i: usize) -> f64 {
        self.start_sign.of(self.seed, inst.index, i) * self.initial_velocity_error_m_s
            - self.start_lambda_p_per_s * self.start_offset_of(inst, i)
    }

    /// Leg `i`'s true sliding variable at t = 0 (m/s) under a surface law with
    /// proportional gain `lambda_p` (1/s): `s(0) = ė(0) + λ_P e(0)` (the integral
    /// starts at 0), with `ė(0)` the leg's initial velocity error and `e(0)` its offset
    /// from the first set-point ([`RunSpec::initial_leg`]).
    pub fn initial_s_m_s(&self, inst: &InstanceSpec, i: usize, lambda_p: f64) -> f64 {
        self.initial_velocity_error_of(inst, i) + lambda_p * self.initial_offset_of(inst, i)
    }

    /// Leg `i`'s start offset (m): `σ u E₀` with σ the side [`RunSpec::start_sign`]
    /// gives the leg, `E₀` = [`RunSpec::start_offset_m`] and `u` uniform in `[0, 1]`
    /// from the counter-based generator keyed by the seed, the instance and the leg
    /// ([`START_OFFSET_STREAM`]): the same on every backend, shard and thread count.
    /// On the side of `s(0)`: the offset takes the place of part of the velocity
    /// error (it may reverse it), and the surface's free response from it is the
    /// reaching phase's other half.
    pub fn start_offset_of(&self, inst: &InstanceSpec, i: usize) -> f64 {
        if self.start_offset_m == 0.0 {
            return 0.0;
        }
        let u: f64 = rng::uniform(rng::hash4(
            self.seed,
            inst.index,
            START_OFFSET_STREAM + i as u32,
            0,
        ));
        self.start_sign.of(self.seed, inst.index, i) * u * self.start_offset_m
    }

    /// Leg `i`'s offset from its first set-point at t = 0 (m): the instance's own
    /// ([`LegSpec::initial_offset_m`]) plus the run's start offset
    /// ([`RunSpec::start_offset_of`]).
    pub fn initial_offset_of(&self, inst: &InstanceSpec, i: usize) -> f64 {
        inst.legs[i].initial_offset_m + self.start_offset_of(inst, i)
    }

    /// Leg `i`'s initial state at precision `T`: `(x, v, x_prev, v_est)`. The leg
    /// stands [`RunSpec::initial_offset_of`] from its first set-point (0:
    /// on it) and moves at `v_d` plus its initial velocity error
    /// ([`RunSpec::initial_velocity_error_of`]); the sensor has been
    /// tracking it, so its filter holds that velocity and its previous reading is of
    /// the position one period earlier (an offset leg at rest reads the offset
    /// position twice: no velocity kick). (At rest on the set-point, as the paper's
    /// path starts, this is `x_d`, 0, the reading of `x_d`, 0.) Computed in f64 and
    /// rounded once, the same on every backend.
    ///
    /// These are the rod's: with backlash the screw side stands `(g/2) σ` behind it,
    /// σ the flank that the thread load at t = 0 presses the nut on ([`Drive::flank`];
    /// `+1` for no load). Returns `(x, v, x_prev, v_est, σ)`, `x` the screw side's.
    pub fn initial_leg<T: Real>(
        &self,
        sensor: &Sensor<T>,
        sp: &Setpoints,
        inst: &InstanceSpec,
        i: usize,
    ) -> (T, T, T, T, T) {
        let leg = &inst.legs[i];
        let x0 = sp.x_d[0][i] + self.initial_offset_of(inst, i);
        let v0 = sp.v_d[0][i] + self.initial_velocity_error_of(inst, i);
        let load = inst.payload_kg * sp.load_per_kg[0][i]
            + leg.disturbance_amplitude_n * leg.disturbance_phase_rad.sin()
            - leg.actuator.k * x0;
        let flank = Drive::<f64>::flank(load, 1.0);
        let x = T::c(x0 - leg.drive.backlash_m / 2.0 * flank);
        let x_prev = sensor.read(T::c(x0 - v0 * self.dt_s), T::zero());
        (x, T::c(v0), x_prev, T::c(v0), T::c(flank))
    }
}

/// `N` lanes (legs of `N / 6` instances) stepped together, as a structure of arrays:
/// lane `j` is leg `j % 6` of instance `j / 6`.
pub struct Block<T: Real, const N: usize> {
    // shared
    joints: Joints<T>,
    sensor: Sensor<T>,
    controller: Controller<T>,
    dt: T,
    substeps: u32,
    log_every: usize,
    focus_tol: T,
    fk_iterations: usize,
    fk_tol: T,
    runaway: T,
    band: T,
    settle_steps: u32,
    // lane parameters
    m: [T; N],
    b: [T; N],
    k: [T; N],
    f_max: [T; N],
    power_max: [T; N],
    amp: [T; N],
    omega: [T; N],
    phase: [T; N],
    rot_c: [T; N],
    rot_s: [T; N],
    // friction ([`Friction`]) by lane, and whether any lane has any
    fr: FrictionLanes<T, N>,
    /// Lanes without any friction (they step as the frictionless plant).
    friction_none: [bool; N],
    friction_any: bool,
    // the drive ([`Drive`]) by lane, and whether any lane has backlash
    deadband: [T; N],
    deadband_gain: [T; N],
    lag_decay: [T; N],
    lag_gain: [T; N],
    half_gap: [T; N],
    backlash_any: bool,
    payload: [T; N],
    payload_nominal: [T; N],
    noise: [T; N],
    /// Per lane, the step-independent part of the hash of its two noise streams.
    noise_key1: [u32; N],
    noise_key2: [u32; N],
    // lane state
    x: [T; N],
    v: [T; N],
    in_contact: [bool; N],
    /// The motor's current as a fraction of full duty (the electrical lag's state; the
    /// effective duty itself without a lag).
    current: [T; N],
    /// The flank the nut rests on, ±1 (backlash's state).
    flank: [T; N],
    // the sensors' filter memory ([`SensorState`]), one array per field
    x_prev: [T; N],
    v_est: [T; N],
    ctrl: [ControllerState<T>; N],
    prev_duty: [T; N],
    alive: [bool; N],
    // lane accumulators
    sum_abs_e: [T; N],
    sum_sq_e: [T; N],
    max_e: [T; N],
    min_e: [T; N],
    sum_power: [T; N],
    max_power: [T; N],
    sum_abs_dd: [T; N],
    reversals: [u32; N],
    saturated: [u32; N],
    contacts: [u32; N],
    /// First step at which |s_true| ≤ band ([`NOT_REACHED`] before), and the largest
    /// |s_true| from then on.
    reach_step: [u32; N],
    max_s_after: [T; N],
    max_s_settled: [T; N],
    // per instance: the accumulator fields that mix legs, and the FK guess
    acc: Vec<Accumulator<T>>,
    guess: Vec<Pose<T>>,
    // this step's lane values (the trace reads them)
    last: LaneSnapshot<T, N>,
    // this step's set-point load per kg (`row[4 * (j % 6) + 3]`) by lane
    load_per_kg: [T; N],
}

#[derive(Clone, Copy)]
struct LaneSnapshot<T, const N: usize> {
    meas: [T; N],
    v_est: [T; N],
    e: [T; N],
    duty: [T; N],
    unsaturated: [T; N],
    power: [T; N],
    s: [T; N],
    /// The sliding variable of the true state (SMC only).
    s_true: [T; N],
}

impl<T: Real, const N: usize> Block<T, N> {
    /// A block over `instances` (at most `N / 6`; missing lanes repeat the last
    /// instance and are not reported), at rest on the first set-point.
    pub fn new(run: &RunSpec, instances: &[InstanceSpec], sp: &Setpoints) -> Self {
        assert!(N.is_multiple_of(6) && !instances.is_empty() && instances.len() <= N / 6);
        let l = N / 6;
        let inst = |j: usize| &instances[(j / 6).min(instances.len() - 1)];
        let leg = |j: usize| &inst(j).legs[j % 6];
        let half_substep = run.dt_s / run.substeps as f64 / 2.0;
        let dist = |j: usize| {
            let lg = leg(j);
            Disturbance::<T>::new(
                lg.disturbance_amplitude_n,
                lg.disturbance_omega_rad_s,
                lg.disturbance_phase_rad,
                half_substep,
            )
        };
        let sensor = Sensor::new(
            run.sensor_bits,
            run.geometry.stroke_m(),
            run.velocity_cutoff_hz,
            run.dt_s,
        );
        let init: [(T, T, T, T, T); N] =
            std::array::from_fn(|j| run.initial_leg(&sensor, sp, inst(j), j % 6));
        let drv: [Drive<T>; N] = std::array::from_fn(|j| Drive::new(&leg(j).drive, 2.0 * half_substep));
        let x: [T; N] = std::array::from_fn(|j| init[j].0);
        let zero = [T::zero(); N];
        let lane = |f: &dyn Fn(usize) -> f64| -> [T; N] { std::array::from_fn(|j| T::c(f(j))) };
        let fric: [Friction<T>; N] = std::array::from_fn(|j| Friction::new(&leg(j).friction));
        Block {
            joints: run.geometry.joints(),
            sensor,
            controller: run.controller.cast(),
            dt: T::c(run.dt_s),
            substeps: run.substeps,
            log_every: run.log_every,
            focus_tol: T::c(run.focus_tol_m),
            fk_iterations: run.fk_iterations,
            fk_tol: T::c(run.fk_options::<T>().tolerance_m),
            runaway: T::c(RUNAWAY_SPEED_M_S),
            band: T::c(run.kernel_band_m_s()),
            settle_steps: run.settle_steps,
            m: lane(&|j| leg(j).actuator.m),
            b: lane(&|j| leg(j).actuator.b),
            k: lane(&|j| leg(j).actuator.k),
            f_max: lane(&|j| leg(j).actuator.f_max),
            power_max: lane(&|j| leg(j).power_max_w),
            amp: std::array::from_fn(|j| dist(j).amplitude_n),
            omega: std::array::from_fn(|j| dist(j).omega_rad_s),
            phase: std::array::from_fn(|j| dist(j).phase_rad),
            rot_c: std::array::from_fn(|j| dist(j).rot_c),
            rot_s: std::array::from_fn(|j| dist(j).rot_s),
            fr: FrictionLanes::from_fn(|j| fric[j]),
            friction_none: fric.map(|f| f.is_none()),
            friction_any: fric.iter().any(|f| !f.is_none()),
            deadband: drv.map(|d| d.deadband),
            deadband_gain: drv.map(|d| d.deadband_gain),
            lag_decay: drv.map(|d| d.lag_decay),
            lag_gain: drv.map(|d| d.lag_gain),
            half_gap: drv.map(|d| d.half_gap),
            backlash_any: drv.iter().any(|d| d.half_gap != T::zero()),
            payload: lane(&|j| inst(j).payload_kg),
            payload_nominal: lane(&|j| inst(j).payload_nominal_kg),
            noise: lane(&|j| inst(j).noise_counts),
            noise_key1: std::array::from_fn(|j| {
                rng::hash_prefix(run.seed, inst(j).index, 2 * (j % 6) as u32)
            }),
            noise_key2: std::array::from_fn(|j| {
                rng::hash_prefix(run.seed, inst(j).index, 2 * (j % 6) as u32 + 1)
            }),
            x,
            v: std::array::from_fn(|j| init[j].1),
            in_contact: [false; N],
            current: zero,
            flank: std::array::from_fn(|j| init[j].4),
            x_prev: std::array::from_fn(|j| init[j].2),
            v_est: std::array::from_fn(|j| init[j].3),
            ctrl: [ControllerState::default(); N],
            prev_duty: zero,
            alive: [true; N],
            sum_abs_e: zero,
            sum_sq_e: zero,
            max_e: [T::neg_infinity(); N],
            min_e: [T::infinity(); N],
            sum_power: zero,
            max_power: zero,
            sum_abs_dd: zero,
            reversals: [0; N],
            saturated: [0; N],
            contacts: [0; N],
            reach_step: [NOT_REACHED; N],
            max_s_after: zero,
            max_s_settled: zero,
            acc: vec![Accumulator::default(); l],
            guess: vec![sp.pose[0].map(T::c); l],
            last: LaneSnapshot {
                meas: zero,
                v_est: zero,
                e: zero,
                duty: zero,
                unsaturated: zero,
                power: zero,
                s: zero,
                s_true: zero,
            },
            load_per_kg: zero,
        }
    }

    /// Runs control steps `k0..k1` of the packed set-points `sp` (see [`pack_setpoints`]).
    #[inline(always)]
    pub fn run_steps(
        &mut self,
        sp: &[T],
        k0: usize,
        k1: usize,
        mut record: impl FnMut(usize, &Self, Option<Pose<T>>),
    ) {
        let n_steps = sp.len() / SETPOINT_STRIDE;
        for k in k0..k1 {
            let row = &sp[k * SETPOINT_STRIDE..(k + 1) * SETPOINT_STRIDE];
            // one copy of the lane loop per law, each with its law inlined
            T::profile_phase(Phase::Noise);
            let controller = self.controller;
            crate::model::controller::with_law!(&controller, p => self.control(k, row, p));
            T::profile_phase(Phase::Metrics);
            self.accumulate(k);
            T::profile_phase(Phase::Frames);
            let pose = if k % self.log_every == 0 {
                self.frame(row)
            } else {
                None
            };
            record(k, self, pose);
            if k + 1 < n_steps {
                T::profile_phase(Phase::Plant);
                self.advance(k);
            }
        }
    }

    /// Steps 1–2: sensor and controller, lane by lane.
    ///
    /// Split into loops that each vectorise: the set-points spread over the lanes,
    /// the noise draws, then sensor and controller. Every lane does the same
    /// operations in the same order as one pass per lane would.
    #[inline(always)]
    fn control(&mut self, k: usize, row: &[T], law: &impl ControlLaw<T>) {
        // this step's set-points of legs 0..6, repeated for every instance, so that the
        // lane loops read contiguous arrays instead of `row[4 * (j % 6) + ..]`
        // (built as one 6-leg group copied N / 6 times: cheaper than a `j % 6` per lane)
        let spread = |c: usize| -> [T; N] {
            let legs: [T; 6] = std::array::from_fn(|i| row[SETPOINT_LEG_FLOATS * i + c]);
            let mut out = [T::zero(); N];
            for group in out.chunks_exact_mut(6) {
                group.copy_from_slice(&legs);
            }
            out
        };
        let (x_d, v_d, a_d, load) = (spread(0), spread(1), spread(2), spread(3));
        // the load per kg again in `advance`
        self.load_per_kg = load;
        // the noise is drawn for every lane (lanes without noise discard theirs), so
        // that the loop has no branch
        let mut noise = [T::zero(); N];
        for j in 0..N {
            let z = rng::normal_keyed::<T>(self.noise_key1[j], self.noise_key2[j], k as u32);
            noise[j] = if self.noise[j] > T::zero() {
                self.noise[j] * z
            } else {
                T::zero()
            };
        }
        if self.backlash_any {
            // the flank the thread load at this sample presses the nut on, the load as
            // the plant's at the period's start (payload, disturbance, spring)
            let t = T::c(k as f64) * self.dt;
            for j in 0..N {
                let (sn, _) = (self.omega[j] * t + self.phase[j]).sin_cos_k();
                let fl = self.payload[j] * load[j] + self.amp[j] * sn - self.k[j] * self.x[j];
                self.flank[j] = Drive::flank(fl, self.flank[j]);
            }
        }
        T::profile_phase(Phase::SensorControl);
        // the true state's sliding variable, for the bound check (PI: unused)
        let (lp, li) = self.controller.surface_gains();
        let snap = &mut self.last;
        for j in 0..N {
            let mut st = SensorState {
                x_prev: self.x_prev[j],
                v_est: self.v_est[j],
            };
            // the rod's extension: what the sensor and every error read
            let xr = self.x[j] + self.half_gap[j] * self.flank[j];
            let (xm, vm) = self.sensor.sample(&mut st, xr, noise[j]);
            self.x_prev[j] = st.x_prev;
            self.v_est[j] = st.v_est;
            let obs = Observation {
                x: xm,
                v: vm,
                x_d: x_d[j],
                v_d: v_d[j],
                a_d: a_d[j],
                p_est: self.payload_nominal[j] * load[j],
            };
            let cmd = law.step(&mut self.ctrl[j], &obs, self.dt);
            snap.meas[j] = xm;
            snap.v_est[j] = vm;
            snap.e[j] = xr - x_d[j];
            snap.duty[j] = cmd.duty;
            snap.unsaturated[j] = cmd.unsaturated;
            snap.power[j] = cmd.duty.abs() * self.power_max[j];
            snap.s[j] = cmd.s;
            snap.s_true[j] = ((self.v[j] - v_d[j]) + lp * (xr - x_d[j])) + li * self.ctrl[j].integral;
        }
    }

    /// Step 3: the step metrics. Per-leg sums are lane arrays; the sums that mix legs
    /// (total power, s over the legs) go per instance, legs in order.
    #[inline(always)]
    fn accumulate(&mut self, k: usize) {
        let snap = &self.last;
        let first = k == 0;
        // Branch-free (a dead lane keeps its sums by a select), so that the lane loop
        // vectorises; a live lane's operations are those of the plain sums.
        let (k32, zero) = (k as u32, T::zero());
        for j in 0..N {
            let live = self.alive[j];
            let keep = |old: T, new: T| if live { new } else { old };
            let e = snap.e[j];
            self.sum_abs_e[j] = keep(self.sum_abs_e[j], self.sum_abs_e[j] + e.abs());
            self.sum_sq_e[j] = keep(self.sum_sq_e[j], self.sum_sq_e[j] + e * e);
            self.max_e[j] = keep(self.max_e[j], self.max_e[j].max(e));
            self.min_e[j] = keep(self.min_e[j], self.min_e[j].min(e));
            let p = snap.power[j];
            self.sum_power[j] = keep(self.sum_power[j], self.sum_power[j] + p);
            self.max_power[j] = keep(self.max_power[j], self.max_power[j].max(p));
            let d = snap.duty[j];
            let later = live & !first;
            self.sum_abs_dd[j] = if later {
                self.sum_abs_dd[j] + (d - self.prev_duty[j]).abs()
            } else {
                self.sum_abs_dd[j]
            };
            self.reversals[j] += (later & (d * self.prev_duty[j] < zero)) as u32;
            self.prev_duty[j] = keep(self.prev_duty[j], d);
            self.saturated[j] += (live & (snap.unsaturated[j].abs() > T::c(1.0))) as u32;
            let a = snap.s_true[j].abs();
            let reaches = live & (self.reach_step[j] == NOT_REACHED) & (a <= self.band);
            self.reach_step[j] = if reaches { k32 } else { self.reach_step[j] };
            let reached = live & (self.reach_step[j] != NOT_REACHED);
            self.max_s_after[j] = if reached {
                self.max_s_after[j].max(a)
            } else {
                self.max_s_after[j]
            };
            // wrapping: the sum is only read where the band was reached
            let settled = reached & (k32 >= self.reach_step[j].wrapping_add(self.settle_steps));
            self.max_s_settled[j] = if settled {
                self.max_s_settled[j].max(a)
            } else {
                self.max_s_settled[j]
            };
        }
        for (l, acc) in self.acc.iter_mut().enumerate() {
            if !self.alive[6 * l] {
                continue;
            }
            let mut total = T::zero();
            for i in 0..6 {
                let j = 6 * l + i;
                total = total + snap.power[j];
                let a = snap.s[j].abs();
                acc.sum_abs_s = acc.sum_abs_s + a;
                acc.sum_sq_s = acc.sum_sq_s + a * a;
                acc.max_abs_s = acc.max_abs_s.max(a);
            }
            acc.peak_total_power = acc.peak_total_power.max(total);
            acc.steps += 1;
        }
    }

    /// Step 4: forward kinematics of the true lengths at a frame. Returns instance 0's pose.
    fn frame(&mut self, row: &[T]) -> Option<Pose<T>> {
        let mut first = None;
        for l in 0..self.acc.len() {
            if !self.alive[6 * l] {
                continue;
            }
            let lengths: [T; 6] = std::array::from_fn(|i| self.joints.stroke_min + self.rod(6 * l + i));
            let acc = &mut self.acc[l];
            acc.frames += 1;
            match fk_fixed(
                &self.joints,
                &lengths,
                &self.guess[l],
                self.fk_iterations,
                self.fk_tol,
            ) {
                Some(pose) => {
                    for c in 0..6 {
                        let err = pose[c] - row[SETPOINT_POSE + c];
                        acc.max_pose[c] = acc.max_pose[c].max(err.abs());
                        acc.sum_sq_pose[c] = acc.sum_sq_pose[c] + err * err;
                    }
                    if (pose[2] - row[SETPOINT_POSE + 2]).abs() <= self.focus_tol {
                        acc.focused += 1;
                    }
                    self.guess[l] = pose;
                    if l == 0 {
                        first = Some(pose);
                    }
                }
                None => {
                    acc.fk_failures += 1;
                    self.guess[l] = std::array::from_fn(|c| row[SETPOINT_POSE + c]);
                }
            }
        }
        first
    }

    /// Step 5: the plant over one control period (the same arithmetic as
    /// [`plant::advance`], with the substep loop outside the lane loop so that the
    /// lanes vectorise), then the divergence check.
    #[inline(always)]
    fn advance(&mut self, k: usize) {
        let t0 = T::c(k as f64) * self.dt;
        let h = self.dt / T::c(self.substeps as f64);
        let mut load = [T::zero(); N];
        let mut de = [T::zero(); N];
        let mut sn = [T::zero(); N];
        let mut cs = [T::zero(); N];
        for j in 0..N {
            load[j] = self.payload[j] * self.load_per_kg[j];
            de[j] = self.drive(j).effective_duty(self.last.duty[j]);
            (sn[j], cs[j]) = (self.omega[j] * t0 + self.phase[j]).sin_cos_k();
        }
        let stroke = self.sensor.stroke;
        if self.friction_any {
            self.advance_with_friction(h, &load, &de, sn, cs, stroke);
            self.check_divergence();
            return;
        }
        // The state in locals for the substeps, and the contact test with `&` rather
        // than `&&` (no short circuit, so no branch): the lane loop vectorises.
        let (mut xs, mut vs, mut in_contact, mut contacts) = (self.x, self.v, self.in_contact, self.contacts);
        let mut cur = self.current;
        for _ in 0..self.substeps {
            for j in 0..N {
                let act = Actuator {
                    m: self.m[j],
                    b: self.b[j],
                    k: self.k[j],
                    f_max: self.f_max[j],
                };
                // the substep's motor force: the lag's average over it (the effective
                // duty itself without a lag)
                let (avg, end) = self.drive(j).lag_substep(de[j], cur[j]);
                cur[j] = end;
                let drive = self.f_max[j] * avg + load[j];
                let f0 = drive + self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                let fm = drive + self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                let f1 = drive + self.amp[j] * sn[j];
                let (x, v) = plant::rk4_step(&act, xs[j], vs[j], f0, fm, f1, h);
                let (x, v, touching) = plant::end_stops(x, v, stroke);
                xs[j] = x;
                vs[j] = v;
                contacts[j] += (touching & !in_contact[j] & self.alive[j]) as u32;
                in_contact[j] = touching;
            }
        }
        (self.x, self.v, self.in_contact, self.contacts) = (xs, vs, in_contact, contacts);
        self.current = cur;
        self.check_divergence();
    }

    /// Lane `j`'s drive.
    #[inline(always)]
    fn drive(&self, j: usize) -> Drive<T> {
        Drive {
            deadband: self.deadband[j],
            deadband_gain: self.deadband_gain[j],
            lag_decay: self.lag_decay[j],
            lag_gain: self.lag_gain[j],
            half_gap: self.half_gap[j],
        }
    }

    /// Lane `j`'s rod extension (m): the screw side's plus `(g/2) σ` of backlash.
    #[inline(always)]
    fn rod(&self, j: usize) -> T {
        self.x[j] + self.half_gap[j] * self.flank[j]
    }

    /// Lane `j`'s friction.
    #[inline(always)]
    fn friction(&self, j: usize) -> Friction<T> {
        self.fr.at(j)
    }

    /// Step 5 when some lane has friction: the arithmetic of
    /// [`plant::advance_with_friction`] lane by lane, with the substep loop outside the
    /// lane loop. Each substep first takes every lane through
    /// [`friction::substep_without_event`], whose loop has no branch and vectorises;
    /// the lanes with a stick–slip event in the substep are then redone from the fast
    /// path's RK4 step, gathered eight at a time into
    /// [`friction::substep_after_slide_lanes`] (the scalar event path with its branches
    /// as selects, vectorised across the group; a lane whose thread load reverses is
    /// handed back to [`friction::substep_after_slide`]), and any lane without friction
    /// steps as [`plant::advance`] does. The fast path gives [`friction::substep`]'s
    /// numbers to the bit where it reports no event and the lockstep path gives
    /// [`friction::substep_after_slide`]'s on every lane it handles (both tested), so
    /// every lane's result is the one [`plant::advance_with_friction`] gives, and
    /// mixing lanes changes no number. (Stepping all 48 lanes through the event path in
    /// lockstep was measured slower: an event substep seldom holds more than a few of
    /// them; gathered, one group of eight usually holds them all.)
    #[inline(always)]
    fn advance_with_friction(
        &mut self,
        h: T,
        load: &[T; N],
        de: &[T; N],
        mut sn: [T; N],
        mut cs: [T; N],
        stroke: T,
    ) {
        let (mut xs, mut vs, mut in_contact, mut contacts) = (self.x, self.v, self.in_contact, self.contacts);
        let mut cur = self.current;
        for _ in 0..self.substeps {
            // the substep's motor force: the lag's average over it (the effective duty
            // itself without a lag)
            let mut fm = [T::zero(); N];
            for j in 0..N {
                let (avg, end) = self.drive(j).lag_substep(de[j], cur[j]);
                cur[j] = end;
                fm[j] = self.f_max[j] * avg;
            }
            let mut d = [[T::zero(); N]; 3];
            let mut xn = [T::zero(); N];
            let mut vn = [T::zero(); N];
            let mut event = [false; N];
            // the fast path's RK4 step, which the event path of a sliding lane starts from
            let mut slid = [(T::zero(), T::zero()); N];
            for j in 0..N {
                let act = Actuator {
                    m: self.m[j],
                    b: self.b[j],
                    k: self.k[j],
                    f_max: self.f_max[j],
                };
                d[0][j] = self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                d[1][j] = self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                d[2][j] = self.amp[j] * sn[j];
                let (x, v, ev, x1, v1) = friction::substep_without_event(
                    &act,
                    &self.friction(j),
                    xs[j],
                    vs[j],
                    fm[j],
                    load[j] + d[0][j],
                    load[j] + d[1][j],
                    load[j] + d[2][j],
                    h,
                );
                xn[j] = x;
                vn[j] = v;
                slid[j] = (x1, v1);
                event[j] = ev | self.friction_none[j];
            }
            if T::PROFILED {
                T::profile_events(
                    (0..N).filter(|&j| event[j] & !self.friction_none[j]).count() as u32,
                    self.friction_none.iter().filter(|&&none| !none).count() as u32,
                );
            }
            if event.iter().any(|&e| e) {
                T::profile_phase(Phase::PlantEvents);
                // The event lanes with friction go through the lockstep path in groups of
                // EVENT_LANES (the counting type takes the scalar path, so that the count
                // is the model's work and not the padding's).
                let mut group = EventLanes::<T, EVENT_LANES>::zeroed();
                let mut slots = [0usize; EVENT_LANES];
                let mut queued = 0;
                for j in 0..N {
                    if !event[j] {
                        continue;
                    }
                    let act = Actuator {
                        m: self.m[j],
                        b: self.b[j],
                        k: self.k[j],
                        f_max: self.f_max[j],
                    };
                    let l = [load[j] + d[0][j], load[j] + d[1][j], load[j] + d[2][j]];
                    if self.friction_none[j] {
                        let dr = fm[j] + load[j];
                        (xn[j], vn[j]) =
                            plant::rk4_step(&act, xs[j], vs[j], dr + d[0][j], dr + d[1][j], dr + d[2][j], h);
                    } else if T::PROFILED {
                        (xn[j], vn[j]) = friction::substep_after_slide(
                            &act,
                            &self.friction(j),
                            xs[j],
                            vs[j],
                            fm[j],
                            l[0],
                            l[1],
                            l[2],
                            h,
                            slid[j],
                        );
                    } else {
                        group.set(queued, &act, &self.friction(j), xs[j], vs[j], fm[j], l, slid[j]);
                        slots[queued] = j;
                        queued += 1;
                        if queued == EVENT_LANES {
                            Self::events_in_lockstep(&mut group, &slots, queued, h, &mut xn, &mut vn);
                            queued = 0;
                        }
                    }
                }
                if queued > 0 {
                    Self::events_in_lockstep(&mut group, &slots, queued, h, &mut xn, &mut vn);
                }
                T::profile_phase(Phase::Plant);
            }
            for j in 0..N {
                let (x, v, hit) = plant::end_stops(xn[j], vn[j], stroke);
                let held = !self.friction_none[j] & plant::held_on_stop(in_contact[j], x, v, stroke);
                let touching = hit | held;
                contacts[j] += (touching & !in_contact[j] & self.alive[j]) as u32;
                in_contact[j] = touching;
                xs[j] = x;
                vs[j] = v;
            }
        }
        (self.x, self.v, self.in_contact, self.contacts) = (xs, vs, in_contact, contacts);
        self.current = cur;
    }

    /// The event substeps of the `queued` lanes `slots[..queued]` of `group`, by
    /// [`friction::substep_after_slide_lanes`] (the unused lanes padded with the first
    /// one): the scalar path's numbers on every lane.
    #[inline(always)]
    fn events_in_lockstep(
        group: &mut EventLanes<T, EVENT_LANES>,
        slots: &[usize; EVENT_LANES],
        queued: usize,
        h: T,
        xn: &mut [T; N],
        vn: &mut [T; N],
    ) {
        for j in queued..EVENT_LANES {
            group.copy_lane(0, j);
        }
        let (xo, vo, _) = friction::substep_after_slide_lanes(group, h);
        for (q, &j) in slots[..queued].iter().enumerate() {
            (xn[j], vn[j]) = (xo[q], vo[q]);
        }
    }

    /// Lane `j`'s friction force at this sample with this sample's duty (N, positive
    /// pushes the leg longer), for the trace.
    fn friction_force(&self, j: usize, disturbance: T) -> T {
        let fr = self.friction(j);
        let fl = self.payload[j] * self.load_per_kg[j] + disturbance - self.k[j] * self.x[j];
        let v = self.v[j];
        if v != T::zero() {
            let s = if v > T::zero() { T::c(1.0) } else { -T::c(1.0) };
            return -fr.sliding(s, v, fl);
        }
        // the motor's force at this sample: the lag's current, or without a lag the
        // effective duty's
        let dr = self.drive(j);
        let motor = if dr.lag_decay == T::zero() && dr.lag_gain == T::zero() {
            dr.effective_duty(self.last.duty[j])
        } else {
            self.current[j]
        };
        let fa = self.f_max[j] * motor + fl;
        let s = if fa > T::zero() { T::c(1.0) } else { -T::c(1.0) };
        let cap = fr.static_capacity(s, fl);
        -(s * (s * fa).min(cap))
    }

    /// Flags and freezes every instance whose state became non-finite or ran away.
    #[inline(always)]
    fn check_divergence(&mut self) {
        for l in 0..self.acc.len() {
            let ok = (0..6).all(|i| {
                let j = 6 * l + i;
                // `abs() < bound` rather than `is_finite`: the shader has no is_finite,
                // and NaN fails the comparison too.
                self.x[j].abs() < T::c(FINITE_BOUND) && self.v[j].abs() < self.runaway
            });
            if self.alive[6 * l] && !ok {
                self.acc[l].diverged = true;
                for i in 0..6 {
                    self.alive[6 * l + i] = false;
                }
            }
        }
    }

    /// The raw sums of the first `n` instances.
    pub fn accumulators(&self, n: usize) -> Vec<Accumulator<T>> {
        (0..n)
            .map(|l| {
                let lanes = |a: &[T; N]| -> [T; 6] { std::array::from_fn(|i| a[6 * l + i]) };
                let counts = |a: &[u32; N]| -> [u32; 6] { std::array::from_fn(|i| a[6 * l + i]) };
                Accumulator {
                    sum_abs_e: lanes(&self.sum_abs_e),
                    sum_sq_e: lanes(&self.sum_sq_e),
                    max_e: lanes(&self.max_e),
                    min_e: lanes(&self.min_e),
                    sum_power: lanes(&self.sum_power),
                    max_power: lanes(&self.max_power),
                    sum_abs_dd: lanes(&self.sum_abs_dd),
                    reversals: counts(&self.reversals),
                    saturated: counts(&self.saturated),
                    contacts: counts(&self.contacts),
                    reach_step: counts(&self.reach_step),
                    max_s_after: lanes(&self.max_s_after),
                    max_s_settled: lanes(&self.max_s_settled),
                    ..self.acc[l].clone()
                }
            })
            .collect()
    }
}

/// Forward kinematics with exactly `iterations` Newton–Raphson steps from `guess`;
/// `None` when the Jacobian is singular or the residual stays above `tol` (m).
pub fn fk_fixed<T: Real>(
    joints: &Joints<T>,
    lengths: &[T; 6],
    guess: &Pose<T>,
    iterations: usize,
    tol: T,
) -> Option<Pose<T>> {
    let mut a = *guess;
    for _ in 0..iterations {
        let (jac, l) = kinematics::pose_jacobian_and_lengths(joints, &a);
        let r: [T; 6] = std::array::from_fn(|i| lengths[i] - l[i]);
        let delta = solve6(jac, r).ok()?;
        for c in 0..6 {
            a[c] = a[c] + delta[c];
        }
    }
    let l = kinematics::leg_lengths(joints, &a);
    let worst = (0..6)
        .map(|i| (lengths[i] - l[i]).abs())
        .fold(T::zero(), |m, v| m.max(v));
    (worst <= tol).then_some(a)
}

/// Runs instances through the set-points in blocks of `N / 6`, returning each one's
/// metrics in order. This is the CPU backend's inner loop.
///
/// On x86-64 with AVX2 the same code is compiled a second time with AVX2 enabled and
/// chosen at run time: the lane loops then run eight lanes per instruction, with
/// 32-bit integer multiplies for the hash and blends for the selects. AVX2 adds no
/// fused multiply-add (that is the separate `fma` feature, not enabled, and Rust
/// never contracts `a * b + c` on its own), so every operation rounds as in the
/// baseline build and the results are the same bits.
pub fn run_instances<T: Real, const N: usize>(
    run: &RunSpec,
    instances: &[InstanceSpec],
    sp: &Setpoints,
    packed: &[T],
) -> Vec<RunMetrics> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { run_instances_avx2::<T, N>(run, instances, sp, packed) };
    }
    run_instances_generic::<T, N>(run, instances, sp, packed)
}

/// [`run_instances_generic`] compiled with AVX2 (see [`run_instances`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_instances_avx2<T: Real, const N: usize>(
    run: &RunSpec,
    instances: &[InstanceSpec],
    sp: &Setpoints,
    packed: &[T],
) -> Vec<RunMetrics> {
    run_instances_generic::<T, N>(run, instances, sp, packed)
}

/// The body of [`run_instances`]: `inline(always)`, as are the block's step methods,
/// so that it is compiled into each caller with that caller's target features.
#[inline(always)]
fn run_instances_generic<T: Real, const N: usize>(
    run: &RunSpec,
    instances: &[InstanceSpec],
    sp: &Setpoints,
    packed: &[T],
) -> Vec<RunMetrics> {
    let mut out = Vec::with_capacity(instances.len());
    for chunk in instances.chunks(N / 6) {
        let mut block = Block::<T, N>::new(run, chunk, sp);
        block.run_steps(packed, 0, sp.len(), |_, _, _| {});
        out.extend(block.accumulators(chunk.len()).iter().map(|a| a.finish(run)));
    }
    out
}

/// Runs one instance through the set-points, recording its time series as asked.
pub fn simulate<T: Real>(sc: &Scenario, sp: &Setpoints, record: Record) -> (RunMetrics, Trace) {
    let packed = pack_setpoints::<T>(sp);
    let mut block = Block::<T, 6>::new(&sc.run, std::slice::from_ref(&sc.instance), sp);
    let mut trace = Trace::default();
    let stroke_min = sc.run.geometry.stroke_min_m;
    block.run_steps(&packed, 0, sp.len(), |k, b, pose| {
        let frame = k % b.log_every == 0;
        if record == Record::Every || (record == Record::Frames && frame) {
            let mm = |v: T| v.f64() * 1e3;
            let s = &b.last;
            trace.steps.push(TraceStep {
                t_s: k as f64 * sc.run.dt_s,
                l_d_mm: std::array::from_fn(|i| (sp.x_d[k][i] + stroke_min) * 1e3),
                l_mm: std::array::from_fn(|i| (b.rod(i).f64() + stroke_min) * 1e3),
                l_meas_mm: std::array::from_fn(|i| (s.meas[i].f64() + stroke_min) * 1e3),
                v_est_mm_s: std::array::from_fn(|i| mm(s.v_est[i])),
                v_mm_s: std::array::from_fn(|i| mm(b.v[i])),
                load_n: std::array::from_fn(|i| (b.payload[i] * b.load_per_kg[i]).f64()),
                disturbance_n: std::array::from_fn(|i| {
                    let lg = &sc.instance.legs[i];
                    let t = k as f64 * sc.run.dt_s;
                    lg.disturbance_amplitude_n
                        * (lg.disturbance_omega_rad_s * t + lg.disturbance_phase_rad).sin()
                }),
                friction_n: std::array::from_fn(|i| {
                    let lg = &sc.instance.legs[i];
                    let t = k as f64 * sc.run.dt_s;
                    let d = lg.disturbance_amplitude_n
                        * (lg.disturbance_omega_rad_s * t + lg.disturbance_phase_rad).sin();
                    b.friction_force(i, T::c(d)).f64()
                }),
                e_mm: std::array::from_fn(|i| mm(s.e[i])),
                duty: std::array::from_fn(|i| s.duty[i].f64()),
                power_w: std::array::from_fn(|i| s.power[i].f64()),
                s_mm_s: std::array::from_fn(|i| mm(s.s[i])),
                abs_error_sum_mm: (0..6).map(|i| mm(s.e[i].abs())).sum(),
                total_power_w: (0..6).map(|i| s.power[i].f64()).sum(),
                pose_d: pose_report(&sp.pose[k]),
                pose: pose.map(|p| pose_report(&p.map(|v| v.f64()))),
            });
        }
    });
    (block.accumulators(1)[0].finish(&sc.run), trace)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::controller::Law;
    use crate::study::Study;
    use std::path::Path;

    fn paper() -> Study {
        Study::parse(
            include_str!("../../studies/paper.toml"),
            Path::new("studies/paper.toml"),
        )
        .unwrap()
    }

    fn headline(m: &RunMetrics) -> Vec<(&'static str, f64)> {
        let mut v = vec![
            ("mean_abs_error_sum_mm", m.mean_abs_error_sum_mm),
            ("peak_leg_error_mm", m.peak_leg_error_mm),
            ("mean_power_w", m.mean_power_w),
            ("focus_yield", m.focus_yield),
            (
                "mean_abs_duty_change_per_step",
                m.chattering.mean_abs_duty_change_per_step,
            ),
            ("max_pose_error.x_mm", m.max_pose_error.x_mm),
            ("max_pose_error.z_mm", m.max_pose_error.z_mm),
            ("rms_pose_error.z_mm", m.rms_pose_error.z_mm),
        ];
        for l in &m.legs {
            v.push(("leg rms_error_mm", l.rms_error_mm));
        }
        v
    }

    /// Convergence in the step size: refining the plant's internal step (RK4 substeps per
    /// 1 ms control period) sixteenfold from the study's value changes the metrics by
    /// little.
    ///
    /// On the frictionless plant the integration converges: every metric of every law
    /// changes by less than 1e-3 relative (measured: 2e-7 at most). With the study's dry
    /// friction a leg sticks and breaks away, and the instant a stick ends is resolved
    /// to one internal step, so each stick–slip event shifts by up to a substep and the
    /// error it leaves moves with it. Under the study's own laws that moves every metric
    /// by less than 5e-3 (measured: PI 1e-8, SMC 4.1e-3 on one leg's RMS error, 3.3e-3
    /// on the peak leg error, 1.1e-3 on the mean accumulated error). The test
    /// super-twisting run tracks to a third of a sensor count, where its legs pass
    /// through zero speed all the time and an event a substep later changes which
    /// count the next sample reads: its peaks and RMS errors move by up to 13 %
    /// (maximum x error 0.31 → 0.27 mm), the law's sensitivity to the event times, so
    /// with friction it is held to 5e-3 on the run averages only (measured: mean
    /// accumulated error 8.1e-4, mean power 2.6e-4, duty change per step 4.1e-3).
    #[test]
    fn refining_the_internal_step_changes_metrics_by_less_than_5e_3() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        let averages = [
            "mean_abs_error_sum_mm",
            "mean_power_w",
            "mean_abs_duty_change_per_step",
        ];
        for friction in [false, true] {
            for kind in Law::ALL {
                let mut coarse = test_specs::scenario(&st, kind);
                assert_ne!(coarse.instance.legs[0].friction, FrictionParams::none());
                if !friction {
                    for l in &mut coarse.instance.legs {
                        l.friction = FrictionParams::none();
                    }
                }
                let mut fine = coarse.clone();
                fine.run.substeps = 16 * coarse.run.substeps;
                let (a, _) = simulate::<f64>(&coarse, &sp, Record::None);
                let (b, _) = simulate::<f64>(&fine, &sp, Record::None);
                let tol = if friction { 5e-3 } else { 1e-3 };
                for ((name, x), (_, y)) in headline(&a).into_iter().zip(headline(&b)) {
                    if friction && kind == Law::SuperTwisting && !averages.contains(&name) {
                        continue;
                    }
                    let rel = (x - y).abs() / y.abs().max(1e-12);
                    assert!(
                        rel < tol,
                        "{} ({}): {name}: {x} ({} substeps) vs {y} ({}): relative {rel:.2e}",
                        kind.label(),
                        if friction { "friction" } else { "frictionless" },
                        coarse.run.substeps,
                        fine.run.substeps
                    );
                }
            }
        }
    }

    /// The f32 mirror against the f64 reference on the paper's study. The loop is
    /// chaotic at the level of single quantisation counts (a rounding difference flips
    /// a 12-bit count, which changes the next duty), so the paths are compared on the
    /// run's statistics, not step by step: 2 % on averages over the run.
    ///
    /// Under the super-twisting law that holds for the mean power only (measured
    /// 5.2e-4). Its integrator switches on sgn(s) at every sample and the test gains
    /// track to a third of a sensor count, so once a count flips the two runs' `w` take
    /// different walks and the error history differs: this is the law's own
    /// sensitivity to single counts, not the precision's, since refining the plant's
    /// step moves the same figures by the same order (see
    /// `refining_the_internal_step_changes_metrics_by_less_than_5e_3`; the SMC's stay
    /// within 3e-4 here). So the mean accumulated error is held to 20 % (measured: f32
    /// 0.062 mm, f64 0.064 mm, 3.4 %) and the RMS z error is not compared here (7 %);
    /// the population test in `engine::gpu::tests` compares both on means over 1000
    /// instances.
    #[test]
    fn f32_path_agrees_with_the_f64_reference_on_the_run_metrics() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        for kind in Law::ALL {
            let sc = test_specs::scenario(&st, kind);
            let (a, _) = simulate::<f32>(&sc, &sp, Record::None);
            let (b, _) = simulate::<f64>(&sc, &sp, Record::None);
            let twisting = kind == Law::SuperTwisting;
            for (name, x, y, tol) in [
                (
                    "mean_abs_error_sum_mm",
                    a.mean_abs_error_sum_mm,
                    b.mean_abs_error_sum_mm,
                    Some(if twisting { 0.2 } else { 0.02 }),
                ),
                ("mean_power_w", a.mean_power_w, b.mean_power_w, Some(0.02)),
                (
                    "rms_pose_error.z_mm",
                    a.rms_pose_error.z_mm,
                    b.rms_pose_error.z_mm,
                    (!twisting).then_some(0.02),
                ),
            ] {
                let rel = (x - y).abs() / y.abs();
                eprintln!("{}: {name}: f32 {x} vs f64 {y} ({rel:.2e})", kind.label());
                if let Some(tol) = tol {
                    assert!(
                        rel < tol,
                        "{}: {name}: f32 {x} vs f64 {y} ({rel:.2e})",
                        kind.label()
                    );
                }
            }
        }
    }

    /// The super-twisting run the tests use ([`test_specs`]) is a sensible closed loop on
    /// the paper's path: on the nominal platform it does not diverge, stays off the end
    /// stops and in focus, tracks at least nearly as well as the SMC and much better
    /// than the PI, and moves the duty less per step than the SMC; on 100 platforms
    /// jittered by ±20 % (the GPU tests' population) no leg strays far over the first
    /// 3 s.
    #[test]
    fn the_test_super_twisting_run_is_a_sane_closed_loop() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        let run = |law| simulate::<f64>(&test_specs::scenario(&st, law), &sp, Record::None).0;
        let (pi, smc, sta) = (run(Law::Pi), run(Law::Smc), run(Law::SuperTwisting));
        for (law, m) in [(Law::Pi, &pi), (Law::Smc, &smc), (Law::SuperTwisting, &sta)] {
            eprintln!(
                "{}: mean accumulated error {:.3} mm, peak leg error {:.3} mm, mean power {:.2} W, \
                 focus {:.3}, duty change {:.2e}/step",
                law.label(),
                m.mean_abs_error_sum_mm,
                m.peak_leg_error_mm,
                m.mean_power_w,
                m.focus_yield,
                m.chattering.mean_abs_duty_change_per_step,
            );
        }
        assert!(!sta.diverged && sta.control_steps == sp.len());
        assert_eq!(sta.end_stop_contacts, 0);
        // the paper study starts the platform 1.5 mm high: the first frames are out of
        // focus until the error decays (measured 0.994)
        assert!(sta.focus_yield > 0.99, "{}", sta.focus_yield);
        // measured: 0.064 mm against the SMC's 0.79 mm and the PI's 3.0 mm
        assert!(sta.mean_abs_error_sum_mm < 1.25 * smc.mean_abs_error_sum_mm);
        assert!(sta.mean_abs_error_sum_mm < 0.5 * pi.mean_abs_error_sum_mm);
        // measured: 0.11 mm against the SMC's 0.42 mm and the PI's 3.2 mm
        assert!(sta.peak_leg_error_mm < 0.5 * pi.peak_leg_error_mm);
        // the duty moves less per step than under the SMC (measured 4.2e-2 against 4.5e-2;
        // with k₁ = 1 it is 0.16, the √|s| term amplifying the noise of s)
        assert!(sta.chattering.mean_abs_duty_change_per_step < smc.chattering.mean_abs_duty_change_per_step);

        // jittered plants (measured: largest peak 0.17 mm). A smaller k₁ lets them stray
        // further: with k₁ = 0.02 and k₂ = 0.1 the largest peak is 1.6 mm.
        let short = sp.truncated(3000);
        let nominal = st.nominal_instance();
        let pop: Vec<InstanceSpec> = (0..100).map(|i| nominal.jittered(7, i, 0.2)).collect();
        let spec = test_specs::run_spec(&st, Law::SuperTwisting);
        let ms = run_instances::<f64, 48>(&spec, &pop, &short, &pack_setpoints::<f64>(&short));
        let worst = ms.iter().map(|m| m.peak_leg_error_mm).fold(0.0, f64::max);
        eprintln!("jittered: largest peak leg error {worst:.3} mm");
        assert!(ms.iter().all(|m| !m.diverged) && worst < 2.0, "{worst} mm");
    }

    /// Each leg starts its own offset from the first set-point, at rest, with the
    /// sensor having read that position (no velocity estimate at the first sample), and
    /// the integrators at zero: under the PI with P = 0 the first duty is the integral's
    /// first step alone. The SMC then reduces the error; with no offset the leg starts
    /// on its set-point exactly.
    #[test]
    fn an_initial_offset_starts_each_leg_off_its_set_point_at_rest() {
        let st = paper();
        let sp = st.setpoints().unwrap().truncated(200);
        let offsets = [0.5e-3, -0.3e-3, 0.0, 1.0e-3, -1.0e-3, 0.25e-3];
        for law in [Law::Pi, Law::Smc] {
            let mut sc = st.law_scenario(law);
            sc.instance.noise_counts = 0.0;
            for (l, o) in sc.instance.legs.iter_mut().zip(offsets) {
                l.initial_offset_m = o;
            }
            let (_, tr) = simulate::<f64>(&sc, &sp, Record::Every);
            let s0 = &tr.steps[0];
            for i in 0..6 {
                let e = s0.l_mm[i] - s0.l_d_mm[i];
                assert!((e - offsets[i] * 1e3).abs() < 1e-9, "leg {}: {e} mm", i + 1);
                assert!((s0.e_mm[i] - offsets[i] * 1e3).abs() < 1e-9);
                assert_eq!(s0.v_mm_s[i], 0.0);
                assert_eq!(s0.v_est_mm_s[i], 0.0, "no velocity kick");
            }
            if law == Law::Smc {
                let last = tr.steps.last().unwrap();
                let (first, end) = (s0.abs_error_sum_mm, last.abs_error_sum_mm);
                eprintln!("SMC: accumulated error {first:.3} mm at t = 0, {end:.3} mm at 0.2 s");
                // measured: 3.05 mm to 1.16 mm; the paper study's dry friction and its
                // small η make the SMC's correction of a held error slow
                assert!(first > 2.9 && end < 0.5 * first, "{first} -> {end}");
            }
        }
        // the PI with P = 0: the first duty is I · e_meas · T (a zero integral before it)
        let mut sc = st.law_scenario(Law::Pi);
        sc.instance.noise_counts = 0.0;
        let Controller::Pi(ref mut pi) = sc.run.controller else {
            unreachable!()
        };
        pi.p_per_m = 0.0;
        for (l, o) in sc.instance.legs.iter_mut().zip(offsets) {
            l.initial_offset_m = o;
        }
        let (_, tr) = simulate::<f64>(&sc, &sp.truncated(2), Record::Every);
        let Controller::Pi(pi) = sc.run.controller else {
            unreachable!()
        };
        for i in 0..6 {
            let s0 = &tr.steps[0];
            let e_meas = (s0.l_meas_mm[i] - s0.l_d_mm[i]) * 1e-3;
            let want = -pi.i_per_m_s * e_meas * sc.run.dt_s;
            assert!(
                (s0.duty[i] - want).abs() < 1e-12 * pi.i_per_m_s.abs().max(1.0),
                "leg {}: {} vs {want}",
                i + 1,
                s0.duty[i]
            );
        }
    }

    /// A start offset takes the place of part of the velocity start: every leg of a
    /// run with `start_offset_m = E₀` stands `σ u E₀` off its first set-point (u in
    /// [0, 1], σ its side) and its `s(0)` on the surface with `start_lambda_p_per_s` is
    /// still `σ s₀`; the simulated first step shows the same offset and velocity, the
    /// draw repeats and differs between legs, and with no offset nothing moves.
    #[test]
    fn a_start_offset_keeps_s0_and_lies_on_the_side_of_the_start() {
        let st = paper();
        let sp = st.setpoints().unwrap().truncated(3);
        let mut sc = st.law_scenario(Law::Smc);
        sc.instance.noise_counts = 0.0;
        for l in &mut sc.instance.legs {
            l.initial_offset_m = 0.0;
        }
        let lambda = 40.0;
        let (s0, e0) = (0.02, 0.4e-3);
        sc.run.initial_velocity_error_m_s = s0;
        sc.run.start_sign = StartSign::Alternate;
        let mut seen = Vec::new();
        for index in 0..40u32 {
            let mut inst = sc.instance;
            inst.index = index;
            let mut run = sc.run.clone();
            run.start_offset_m = 0.0;
            run.start_lambda_p_per_s = lambda;
            let plain: Vec<f64> = (0..6).map(|i| run.initial_velocity_error_of(&inst, i)).collect();
            run.start_offset_m = e0;
            for i in 0..6 {
                let sigma = run.start_sign.of(run.seed, index, i);
                let off = run.start_offset_of(&inst, i);
                assert!(
                    off * sigma >= 0.0 && off.abs() <= e0,
                    "instance {index} leg {i}: {off}"
                );
                assert_eq!(off, run.start_offset_of(&inst, i));
                let s = run.initial_s_m_s(&inst, i, lambda);
                assert!(
                    (s - sigma * s0).abs() < 1e-15,
                    "instance {index} leg {i}: s(0) = {s}"
                );
                assert_eq!(plain[i], sigma * s0);
                seen.push(off.abs() / e0);
            }
        }
        // the fractions cover [0, 1]
        seen.sort_by(f64::total_cmp);
        assert!(
            seen[0] < 0.05 && seen[seen.len() - 1] > 0.95,
            "{:?}",
            (seen[0], seen.last())
        );
        // the kernel starts there
        let mut run = sc.run.clone();
        run.start_offset_m = e0;
        run.start_lambda_p_per_s = lambda;
        let sc2 = Scenario { run, ..sc.clone() };
        let (_, tr) = simulate::<f64>(&sc2, &sp, Record::Every);
        let first = &tr.steps[0];
        for i in 0..6 {
            let off = sc2.run.start_offset_of(&sc2.instance, i);
            let v = sc2.run.initial_velocity_error_of(&sc2.instance, i);
            assert!(
                (first.l_mm[i] - first.l_d_mm[i] - off * 1e3).abs() < 1e-9,
                "leg {i}"
            );
            assert!(
                (first.v_mm_s[i] - (sp.v_d[0][i] + v) * 1e3).abs() < 1e-9,
                "leg {i}"
            );
        }
    }

    /// The paper's actuator without payload, disturbance, friction or offset, with
    /// `drive`, stepped open loop at a held `duty` for `periods` control periods of
    /// `substeps` RK4 substeps; `with_friction` puts a second instance with friction in
    /// the block, so that the first steps through the friction branch's path for legs
    /// without friction. Returns leg 1's extension from its start and its rate.
    fn open_loop(
        drive: DriveParams,
        substeps: u32,
        duty: f64,
        periods: usize,
        with_friction: bool,
    ) -> (f64, f64) {
        let st = paper();
        let sp = st.setpoints().unwrap().truncated(2);
        let mut run = st.law_run_spec(Law::Pi);
        run.substeps = substeps;
        let mut inst = st.nominal_instance();
        inst.payload_kg = 0.0;
        for l in &mut inst.legs {
            l.friction = FrictionParams::none();
            l.disturbance_amplitude_n = 0.0;
            l.initial_offset_m = 0.0;
            l.drive = drive;
        }
        let mut other = inst;
        other.legs[0].friction = st.friction;
        let mut b = Block::<f64, 12>::new(&run, &[inst, other][..1 + with_friction as usize], &sp);
        assert_eq!(b.friction_any, with_friction);
        let x0 = b.x[0];
        b.last.duty = [duty; 12];
        for k in 0..periods {
            b.advance(k);
        }
        (b.x[0] - x0, b.v[0])
    }

    /// The frictionless leg from rest under a constant effective duty `de` after the
    /// electrical lag τ (0: none) at time t: with a = b/m, c = 1/τ, u = F de/m,
    /// v = (u/a)(1 − e^{−at}) − u (e^{−ct} − e^{−at})/(a − c) and x its integral.
    fn lagged_step_response(a: &Actuator<f64>, de: f64, tau: f64, t: f64) -> (f64, f64) {
        let (ra, u) = (a.b / a.m, a.f_max * de / a.m);
        let ea = (-ra * t).exp();
        if tau == 0.0 {
            return ((u / ra) * (t - (1.0 - ea) / ra), (u / ra) * (1.0 - ea));
        }
        let c = 1.0 / tau;
        let ec = (-c * t).exp();
        let v = (u / ra) * (1.0 - ea) - u * (ec - ea) / (ra - c);
        let x = (u / ra) * (t - (1.0 - ea) / ra) - u / (ra - c) * ((1.0 - ec) / c - (1.0 - ea) / ra);
        (x, v)
    }

    /// The PWM deadband: the effective duty's closed form (0 inside the band,
    /// continuous at its edge, full duty still full, odd), and the plant driven by it:
    /// the open-loop step response is the frictionless closed form at the effective
    /// duty, on both plant branches, and not at the commanded one.
    #[test]
    fn the_pwm_deadband_drives_the_plant_with_the_effective_duty() {
        let p = DriveParams {
            pwm_deadband: 0.2,
            ..DriveParams::none()
        };
        let d = Drive::<f64>::new(&p, 5e-4);
        for (duty, want) in [
            (0.1, 0.0),
            (0.2, 0.0),
            (0.6, 0.5),
            (1.0, 1.0),
            (-1.0, -1.0),
            (-0.6, -0.5),
            (0.0, 0.0),
        ] {
            assert!(
                (d.effective_duty(duty) - want).abs() < 1e-15,
                "{duty}: {}",
                d.effective_duty(duty)
            );
        }
        assert!(d.effective_duty(0.2 + 1e-9) > 0.0 && d.effective_duty(0.2 + 1e-9) < 2e-9);
        let none = Drive::<f64>::new(&DriveParams::none(), 5e-4);
        for duty in [0.37, -0.81, 1.0, 1e-7] {
            assert_eq!(none.effective_duty(duty), duty, "no deadband: the duty itself");
        }
        let st = paper();
        let periods = 60;
        let t = periods as f64 * st.dt_s;
        let (x_want, v_want) = lagged_step_response(&st.actuator, 0.5, 0.0, t);
        let (x_cmd, _) = lagged_step_response(&st.actuator, 0.6, 0.0, t);
        for with_friction in [false, true] {
            let (x, v) = open_loop(p, 2, 0.6, periods, with_friction);
            eprintln!("deadband: x {x:.9e} m (closed form {x_want:.9e}), v {v:.9e} m/s ({v_want:.9e})");
            assert!((x - x_want).abs() < 1e-6 * x_want && (v - v_want).abs() < 1e-6 * v_want);
            assert!(
                (x - x_cmd).abs() > 0.1 * x_want,
                "the commanded duty would be far off"
            );
            let (x0, _) = open_loop(p, 2, 0.15, periods, with_friction);
            assert_eq!(x0, 0.0, "inside the band the motor gives no force");
        }
    }

    /// The motor's electrical lag: the open-loop step response of the frictionless leg
    /// with the lag (a second-order plant behind a first-order lag) against its closed
    /// form, on both plant branches; the error falls as the substeps are refined
    /// (the substep's average force is exact in impulse, the scheme second order in
    /// the substep), and τ → 0 tends to the instantaneous drive, which τ = 0 is.
    #[test]
    fn the_electrical_lag_follows_the_closed_form_step_response() {
        let st = paper();
        let tau = 2e-3;
        let p = DriveParams {
            electrical_time_constant_s: tau,
            ..DriveParams::none()
        };
        let periods = 20;
        let t = periods as f64 * st.dt_s;
        let (x_want, v_want) = lagged_step_response(&st.actuator, 0.8, tau, t);
        let (x_inst, _) = lagged_step_response(&st.actuator, 0.8, 0.0, t);
        let mut errors = Vec::new();
        for substeps in [1u32, 2, 4, 8, 16] {
            let (x, v) = open_loop(p, substeps, 0.8, periods, false);
            let (xf, vf) = open_loop(p, substeps, 0.8, periods, true);
            assert_eq!(
                (x, v),
                (xf, vf),
                "both branches step a leg without friction alike"
            );
            let err = (x - x_want).abs() / x_want;
            eprintln!("lag, {substeps} substeps: x {x:.9e} (closed form {x_want:.9e}), relative error {err:.2e}; v {v:.6e} ({v_want:.6e})");
            assert!(
                err < 5e-3 && (v - v_want).abs() < 5e-3 * v_want,
                "{substeps}: {err}"
            );
            errors.push(err);
        }
        for w in errors.windows(2) {
            assert!(w[1] < w[0] / 3.0, "converges: {errors:?}");
        }
        // the lag delays the response by about τ: τ/(t − m/b) ≈ 13 % of x after 20 ms
        assert!(
            (x_inst - x_want).abs() > 0.08 * x_want,
            "the lag matters over 20 ms"
        );
        // τ → 0: the instantaneous drive
        let (x0, v0) = open_loop(DriveParams::none(), 2, 0.8, periods, false);
        let small = DriveParams {
            electrical_time_constant_s: 1e-8,
            ..DriveParams::none()
        };
        let (xs, vs) = open_loop(small, 2, 0.8, periods, false);
        assert!(
            (xs - x0).abs() < 1e-5 * x0 && (vs - v0).abs() < 1e-5 * v0,
            "{xs} vs {x0}"
        );
        let zero = DriveParams {
            electrical_time_constant_s: 0.0,
            ..p
        };
        // and the friction branch's path for a leg without friction gives the same bits
        assert_eq!(open_loop(zero, 2, 0.8, periods, true), (x0, v0));
    }

    /// Backlash under a load that never reverses (the payload's weight on every leg, no
    /// disturbance): the nut stays on one flank, the rod is a constant g/2 from the
    /// screw side, and the sensor on the rod corrects it: the run's metrics are those
    /// without backlash. Under a disturbance larger than the weight's share the thread
    /// load reverses, the flank flips with its sign (the rod jumps g), and the errors
    /// grow.
    #[test]
    fn backlash_offsets_the_rod_by_half_the_gap_on_the_loaded_flank() {
        let st = paper();
        let sp = st.setpoints().unwrap().truncated(4000);
        let packed = pack_setpoints::<f64>(&sp);
        let g = 0.5e-3;
        for law in [Law::Pi, Law::Smc] {
            let run = st.law_run_spec(law);
            let mut base = st.nominal_instance();
            for l in &mut base.legs {
                l.disturbance_amplitude_n = 0.0;
            }
            assert!(
                sp.load_per_kg.iter().all(|r| r.iter().all(|&l| l < 0.0)),
                "the weight never reverses"
            );
            let mut gapped = base;
            for l in &mut gapped.legs {
                l.drive.backlash_m = g;
            }
            let plain = &run_instances::<f64, 12>(&run, &[base], &sp, &packed)[0];
            let mut flanks = Vec::new();
            let mut block = Block::<f64, 6>::new(&run, &[gapped], &sp);
            block.run_steps(&packed, 0, sp.len(), |_, b, _| {
                for j in 0..6 {
                    let d = b.rod(j) - b.x[j];
                    assert!(
                        (d + g / 2.0).abs() < 1e-15,
                        "pressed shorter: the rod g/2 inside ({d})"
                    );
                    flanks.push(b.flank[j]);
                }
            });
            let gapped_m = block.accumulators(1)[0].finish(&run);
            for (name, x, y) in [
                (
                    "mean accumulated error",
                    gapped_m.mean_abs_error_sum_mm,
                    plain.mean_abs_error_sum_mm,
                ),
                (
                    "peak leg error",
                    gapped_m.peak_leg_error_mm,
                    plain.peak_leg_error_mm,
                ),
                ("mean power", gapped_m.mean_power_w, plain.mean_power_w),
            ] {
                eprintln!(
                    "{} steady load: {name} {x} with backlash, {y} without",
                    law.label()
                );
                assert!((x - y).abs() <= 1e-6 * y.abs(), "{name}: {x} vs {y}");
            }
            // a disturbance of 20 N against a weight share of about 5 N reverses the load
            let mut shaken = base;
            for l in &mut shaken.legs {
                l.disturbance_amplitude_n = 20.0;
                l.disturbance_omega_rad_s = 2.0 * std::f64::consts::PI * 2.0;
            }
            let mut shaken_gapped = shaken;
            for l in &mut shaken_gapped.legs {
                l.drive.backlash_m = g;
            }
            let mut block = Block::<f64, 6>::new(&run, &[shaken_gapped], &sp);
            let mut flips = 0;
            let mut last = [0.0; 6];
            block.run_steps(&packed, 0, sp.len(), |k, b, _| {
                let t = k as f64 * run.dt_s;
                for j in 0..6 {
                    let lg = &shaken_gapped.legs[j];
                    let fl = b.payload[j] * sp.load_per_kg[k][j]
                        + lg.disturbance_amplitude_n
                            * (lg.disturbance_omega_rad_s * t + lg.disturbance_phase_rad).sin();
                    let want = if fl.abs() < 1e-9 { b.flank[j] } else { fl.signum() };
                    assert_eq!(
                        b.flank[j],
                        want,
                        "step {k}, leg {}: the flank follows the load's sign",
                        j + 1
                    );
                    assert!((b.rod(j) - b.x[j] - want * g / 2.0).abs() < 1e-15);
                    flips += (k > 0 && b.flank[j] != last[j]) as u32;
                    last[j] = b.flank[j];
                }
            });
            let with_gap = block.accumulators(1)[0].finish(&run);
            let without = &run_instances::<f64, 12>(&run, &[shaken], &sp, &packed)[0];
            eprintln!(
                "{} reversing load: {flips} flank flips; mean accumulated error {:.4} mm with backlash, {:.4} mm without",
                law.label(),
                with_gap.mean_abs_error_sum_mm,
                without.mean_abs_error_sum_mm
            );
            assert!(flips >= 6 * 8, "{flips}");
            assert!(with_gap.mean_abs_error_sum_mm > without.mean_abs_error_sum_mm);
        }
    }

    /// With the electrical lag and the deadband in the paper's plant (friction
    /// included), refining the substeps sixteenfold moves the run's metrics as little
    /// as for the plant without them (`refining_the_internal_step_changes_metrics_by_less_than_5e_3`).
    #[test]
    fn the_drive_elements_converge_in_the_substep_count() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        for law in [Law::Pi, Law::Smc] {
            let mut coarse = st.law_scenario(law);
            for l in &mut coarse.instance.legs {
                l.drive = DriveParams {
                    pwm_deadband: 0.03,
                    electrical_time_constant_s: 1e-3,
                    backlash_m: 0.1e-3,
                };
            }
            let mut fine = coarse.clone();
            fine.run.substeps = 16 * coarse.run.substeps;
            let (a, _) = simulate::<f64>(&coarse, &sp, Record::None);
            let (b, _) = simulate::<f64>(&fine, &sp, Record::None);
            for ((name, x), (_, y)) in headline(&a).into_iter().zip(headline(&b)) {
                let rel = (x - y).abs() / y.abs().max(1e-12);
                eprintln!("{}: {name}: {x} vs {y} ({rel:.2e})", law.label());
                assert!(rel < 5e-3, "{}: {name}: {x} vs {y}: {rel:.2e}", law.label());
            }
        }
    }

    #[test]
    fn a_diverging_instance_is_flagged_and_stops() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        let mut sc = st.law_scenario(Law::Smc);
        // a plant with negative damping runs away
        for l in &mut sc.instance.legs {
            l.actuator.b = -1e5;
        }
        let (m, _) = simulate::<f64>(&sc, &sp, Record::None);
        assert!(m.diverged);
        assert!(m.control_steps < sp.len());
    }
}

/// Run specs for the tests that go through every law. The study cannot build a
/// super-twisting controller yet, so its run is the study's SMC run with the
/// controller replaced: the same surface `(λ_P, λ_I)` and nominal model, and the gains
/// [`test_specs::K1`] and [`test_specs::K2`] (checked by
/// `the_test_super_twisting_run_is_a_sane_closed_loop`).
#[cfg(test)]
pub(crate) mod test_specs {
    use super::{RunSpec, Scenario};
    use crate::model::controller::{Controller, Law, SuperTwistingParams};
    use crate::study::Study;

    /// Gain of the `√|s| sgn(s)` term (duty per √(m/s)). Its slope is unbounded at
    /// s = 0, so it amplifies the quantisation noise of s, which λ_P = 400 /s makes
    /// large (one 12-bit count, 0.05 mm, is 20 mm/s of s): the duty change per step
    /// grows with k₁ (with k₂ = 1: 3.8e-2 at k₁ = 0.02, 4.2e-2 at 0.05, 6.0e-2 at
    /// 0.2, 0.16 at 1, where the power doubles to 20.5 W; the SMC's is 4.5e-2).
    /// 0.05 chatters less than the SMC and tracks the nominal platform to 0.064 mm
    /// and every ±20 % jittered plant to within 0.17 mm; below it the jittered
    /// plants track worse (0.69 mm at k₁ = 0.02, k₂ = 0.3).
    pub(crate) const K1: f64 = 0.05;
    /// Gain of the integrated `sgn(s)` (duty per second): `F k₂ / m` = 30 m/s³,
    /// 110 times the rate bound of the nominal disturbance (A 2πf / m = 0.27 m/s³).
    pub(crate) const K2: f64 = 1.0;

    /// The study's run under `law`.
    pub(crate) fn run_spec(study: &Study, law: Law) -> RunSpec {
        match law {
            Law::Pi | Law::Smc => study.law_run_spec(law),
            Law::SuperTwisting => {
                let mut run = study.law_run_spec(Law::Smc);
                let Controller::Smc(smc) = run.controller else {
                    panic!("the study's SMC run has no SMC controller");
                };
                run.controller = Controller::SuperTwisting(SuperTwistingParams {
                    lambda_p: smc.lambda_p,
                    lambda_i: smc.lambda_i,
                    k1: K1,
                    k2: K2,
                    model: smc.model,
                    coulomb: smc.coulomb,
                });
                run
            }
        }
    }

    /// The study's nominal instance under `law`.
    pub(crate) fn scenario(study: &Study, law: Law) -> Scenario {
        Scenario {
            run: run_spec(study, law),
            instance: study.nominal_instance(),
        }
    }
}
