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
use crate::model::plant::{self, Actuator, Disturbance};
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
    /// Every leg starts this much faster than its set-point (m/s), so that an SMC run
    /// begins off the sliding surface and has a reaching phase (0: at rest on it).
    pub initial_velocity_error_m_s: f64,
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

fn pose_report(p: &[f64; 6]) -> [f64; 6] {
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
    /// Leg `i`'s initial state at precision `T`: `(x, v, x_prev, v_est)`. The leg is
    /// on its first set-point and moves at `v_d + initial_velocity_error`; the sensor
    /// has been tracking it, so its filter holds that velocity and its previous
    /// reading is of the position one period earlier. (At rest, as the paper's path
    /// starts, this is `x_d`, 0, the reading of `x_d`, 0.) Computed in f64 and rounded
    /// once, the same on every backend.
    pub fn initial_leg<T: Real>(&self, sensor: &Sensor<T>, sp: &Setpoints, i: usize) -> (T, T, T, T) {
        let x0 = sp.x_d[0][i];
        let v0 = sp.v_d[0][i] + self.initial_velocity_error_m_s;
        let x = T::c(x0);
        let x_prev = sensor.read(T::c(x0 - v0 * self.dt_s), T::zero());
        (x, T::c(v0), x_prev, T::c(v0))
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
        let init: [(T, T, T, T); 6] = std::array::from_fn(|i| run.initial_leg(&sensor, sp, i));
        let x: [T; N] = std::array::from_fn(|j| init[j % 6].0);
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
            v: std::array::from_fn(|j| init[j % 6].1),
            in_contact: [false; N],
            x_prev: std::array::from_fn(|j| init[j % 6].2),
            v_est: std::array::from_fn(|j| init[j % 6].3),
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
        T::profile_phase(Phase::SensorControl);
        // the true state's sliding variable, for the bound check (PI: unused)
        let (lp, li) = self.controller.surface_gains();
        let snap = &mut self.last;
        for j in 0..N {
            let mut st = SensorState {
                x_prev: self.x_prev[j],
                v_est: self.v_est[j],
            };
            let (xm, vm) = self.sensor.sample(&mut st, self.x[j], noise[j]);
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
            snap.e[j] = self.x[j] - x_d[j];
            snap.duty[j] = cmd.duty;
            snap.unsaturated[j] = cmd.unsaturated;
            snap.power[j] = cmd.duty.abs() * self.power_max[j];
            snap.s[j] = cmd.s;
            snap.s_true[j] = ((self.v[j] - v_d[j]) + lp * (self.x[j] - x_d[j])) + li * self.ctrl[j].integral;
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
            let lengths: [T; 6] = std::array::from_fn(|i| self.joints.stroke_min + self.x[6 * l + i]);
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
        let mut drive = [T::zero(); N];
        let mut sn = [T::zero(); N];
        let mut cs = [T::zero(); N];
        for j in 0..N {
            let load = self.payload[j] * self.load_per_kg[j];
            drive[j] = self.f_max[j] * self.last.duty[j] + load;
            (sn[j], cs[j]) = (self.omega[j] * t0 + self.phase[j]).sin_cos_k();
        }
        let stroke = self.sensor.stroke;
        if self.friction_any {
            self.advance_with_friction(h, &drive, sn, cs, stroke);
            self.check_divergence();
            return;
        }
        // The state in locals for the substeps, and the contact test with `&` rather
        // than `&&` (no short circuit, so no branch): the lane loop vectorises.
        let (mut xs, mut vs, mut in_contact, mut contacts) = (self.x, self.v, self.in_contact, self.contacts);
        for _ in 0..self.substeps {
            for j in 0..N {
                let act = Actuator {
                    m: self.m[j],
                    b: self.b[j],
                    k: self.k[j],
                    f_max: self.f_max[j],
                };
                let f0 = drive[j] + self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                let fm = drive[j] + self.amp[j] * sn[j];
                (sn[j], cs[j]) = plant::rotate(sn[j], cs[j], self.rot_c[j], self.rot_s[j]);
                let f1 = drive[j] + self.amp[j] * sn[j];
                let (x, v) = plant::rk4_step(&act, xs[j], vs[j], f0, fm, f1, h);
                let (x, v, touching) = plant::end_stops(x, v, stroke);
                xs[j] = x;
                vs[j] = v;
                contacts[j] += (touching & !in_contact[j] & self.alive[j]) as u32;
                in_contact[j] = touching;
            }
        }
        (self.x, self.v, self.in_contact, self.contacts) = (xs, vs, in_contact, contacts);
        self.check_divergence();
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
    fn advance_with_friction(&mut self, h: T, drive: &[T; N], mut sn: [T; N], mut cs: [T; N], stroke: T) {
        let mut fm = [T::zero(); N];
        let mut load = [T::zero(); N];
        for j in 0..N {
            load[j] = self.payload[j] * self.load_per_kg[j];
            fm[j] = self.f_max[j] * self.last.duty[j];
        }
        let (mut xs, mut vs, mut in_contact, mut contacts) = (self.x, self.v, self.in_contact, self.contacts);
        for _ in 0..self.substeps {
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
                        let dr = drive[j];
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
        let fa = self.f_max[j] * self.last.duty[j] + fl;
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
                l_mm: std::array::from_fn(|i| (b.x[i].f64() + stroke_min) * 1e3),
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
        assert_eq!(sta.focus_yield, 1.0);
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
