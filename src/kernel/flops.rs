//! The floating-point operations the `f32` kernel does per actuator-step, counted by
//! running it on [`Counted`], an `f32` that counts its arithmetic.
//!
//! [`Counted`] holds an `f32` and does every operation as `f32` does, so a counted run
//! takes the same branches and gives the same numbers as the `f32` kernel (a test
//! compares the metrics bit for bit); each `+ − × ÷` and square root adds one to a
//! per-thread counter, a fused multiply-add two. Comparisons, `abs`, `min`, `max`,
//! negation, selects and integer work (the hash of the noise) are not counted. The
//! kernels' elementary functions ([`crate::model::mathf`]) are written in basic
//! arithmetic, so each adds the operations its code does, as tallied line by line in
//! [`SIN_COS_FLOPS`] and the constants beside it.
//!
//! This is the work one actuator-step asks for, whatever backend runs it: a GPU or a
//! SIMD unit may compute lanes it then discards (both sides of a branch), which this
//! count leaves out.

use crate::kernel::metrics::RunMetrics;
use crate::kernel::{pack_setpoints, Block, InstanceSpec, RunSpec};
use crate::model::real::{Phase, Real};
use crate::model::trajectory::Setpoints;
use num_traits::{Float, FloatConst, FromPrimitive, Num, NumCast, One, ToPrimitive, Zero};
use std::cell::Cell;
use std::fmt;
use std::num::FpCategory;
use std::ops::{Add, Div, Mul, Neg, Rem, Sub};

thread_local! {
    static FLOPS: Cell<u64> = const { Cell::new(0) };
    static LIBRARY_CALLS: Cell<u64> = const { Cell::new(0) };
    /// The operations by [`Phase`] (indexed as [`Phase::ALL`]), and the phase now running.
    static PHASE_FLOPS: Cell<[u64; 6]> = const { Cell::new([0; 6]) };
    static PHASE: Cell<usize> = const { Cell::new(0) };
    /// Lane-substeps with friction, and those of them with a stick–slip event.
    static EVENTS: Cell<(u64, u64)> = const { Cell::new((0, 0)) };
}

#[inline(always)]
fn count(n: u64) {
    FLOPS.with(|c| c.set(c.get() + n));
    let p = PHASE.with(|p| p.get());
    PHASE_FLOPS.with(|c| {
        let mut v = c.get();
        v[p] += n;
        c.set(v);
    });
}

#[inline(always)]
fn library_call() {
    LIBRARY_CALLS.with(|c| c.set(c.get() + 1));
}

/// `mathf::round_even`: `(x + M) − M`.
pub const ROUND_FLOPS: u64 = 2;
/// `mathf::sin_cos`: the scaling `x · 2/π` (1), the rounding (2), the two-part
/// reduction (4), `z = r²` (1), the sine `r + r z (S1 + z (S2 + z S3))` (7) and the
/// cosine `1 − z/2 + z² (C1 + z (C2 + z C3))` (9).
pub const SIN_COS_FLOPS: u64 = 1 + ROUND_FLOPS + 4 + 1 + 7 + 9;
/// `mathf::exp`: `x · log₂e` (1), the rounding (2), the reduction (4), `z` (1), the
/// degree-5 Horner polynomial (10), `p z + (r + 1)` (3), the scaling by `2^k` (1).
pub const EXP_FLOPS: u64 = 1 + ROUND_FLOPS + 4 + 1 + 10 + 3 + 1;
/// `mathf::ln`: the mantissa's reduction (at most 2), `z` (1), the degree-8 Horner
/// polynomial (16), `m (z p)` (2), the two exponent terms and `−z/2` (7).
pub const LN_FLOPS: u64 = 2 + 1 + 16 + 2 + 7;
/// `mathf::tanh`: `−2 |x|` (1), the exponential, `(1 − e) / (1 + e)` (3).
pub const TANH_FLOPS: u64 = 1 + EXP_FLOPS + 3;

/// An `f32` that counts its floating-point operations (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, PartialOrd)]
pub struct Counted(pub f32);

macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for Counted {
            type Output = Counted;
            #[inline(always)]
            fn $f(self, o: Counted) -> Counted {
                count(1);
                Counted(self.0 $op o.0)
            }
        }
    };
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);
binop!(Rem, rem, %);

impl Neg for Counted {
    type Output = Counted;
    #[inline(always)]
    fn neg(self) -> Counted {
        Counted(-self.0)
    }
}

impl fmt::Display for Counted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl Zero for Counted {
    fn zero() -> Self {
        Counted(0.0)
    }
    fn is_zero(&self) -> bool {
        self.0 == 0.0
    }
}

impl One for Counted {
    fn one() -> Self {
        Counted(1.0)
    }
}

impl Num for Counted {
    type FromStrRadixErr = <f32 as Num>::FromStrRadixErr;
    fn from_str_radix(s: &str, radix: u32) -> Result<Self, Self::FromStrRadixErr> {
        f32::from_str_radix(s, radix).map(Counted)
    }
}

impl ToPrimitive for Counted {
    fn to_i64(&self) -> Option<i64> {
        self.0.to_i64()
    }
    fn to_u64(&self) -> Option<u64> {
        self.0.to_u64()
    }
    fn to_f64(&self) -> Option<f64> {
        Some(self.0 as f64)
    }
    fn to_f32(&self) -> Option<f32> {
        Some(self.0)
    }
}

impl NumCast for Counted {
    fn from<N: ToPrimitive>(n: N) -> Option<Self> {
        n.to_f32().map(Counted)
    }
}

impl FromPrimitive for Counted {
    fn from_i64(n: i64) -> Option<Self> {
        Some(Counted(n as f32))
    }
    fn from_u64(n: u64) -> Option<Self> {
        Some(Counted(n as f32))
    }
    fn from_f64(n: f64) -> Option<Self> {
        Some(Counted(n as f32))
    }
}

macro_rules! consts {
    ($($name:ident),*) => {
        $(fn $name() -> Self { Counted(<f32 as FloatConst>::$name()) })*
    };
}

#[allow(non_snake_case)]
impl FloatConst for Counted {
    consts!(
        E,
        FRAC_1_PI,
        FRAC_1_SQRT_2,
        FRAC_2_PI,
        FRAC_2_SQRT_PI,
        FRAC_PI_2,
        FRAC_PI_3,
        FRAC_PI_4,
        FRAC_PI_6,
        FRAC_PI_8,
        LN_10,
        LN_2,
        LOG10_E,
        LOG2_E,
        PI,
        SQRT_2
    );
}

/// Forwards to `f32`: `$n` operations counted, or a library call (`lib`) that the
/// kernels should not make (their elementary functions are the `*_k` ones).
macro_rules! unary {
    ($($f:ident: $n:tt),* $(,)?) => {
        $(#[inline(always)] fn $f(self) -> Self { unary!(@count $n); Counted(self.0.$f()) })*
    };
    (@count lib) => { library_call() };
    (@count $n:literal) => { count($n) };
}

macro_rules! constant {
    ($($f:ident),*) => {
        $(fn $f() -> Self { Counted(f32::$f()) })*
    };
}

macro_rules! predicate {
    ($($f:ident),*) => {
        $(#[inline(always)] fn $f(self) -> bool { self.0.$f() })*
    };
}

impl Float for Counted {
    constant!(
        nan,
        infinity,
        neg_infinity,
        neg_zero,
        min_value,
        min_positive_value,
        max_value
    );
    predicate!(
        is_nan,
        is_infinite,
        is_finite,
        is_normal,
        is_sign_positive,
        is_sign_negative
    );
    unary!(
        floor: 0, ceil: 0, round: 0, trunc: 0, fract: 1, abs: 0, signum: 0, recip: 1, sqrt: 1,
        exp: lib, exp2: lib, ln: lib, log2: lib, log10: lib, cbrt: lib, sin: lib, cos: lib,
        tan: lib, asin: lib, acos: lib, atan: lib, exp_m1: lib, ln_1p: lib, sinh: lib,
        cosh: lib, tanh: lib, asinh: lib, acosh: lib, atanh: lib,
    );
    fn classify(self) -> FpCategory {
        self.0.classify()
    }
    fn mul_add(self, a: Self, b: Self) -> Self {
        count(2);
        Counted(self.0.mul_add(a.0, b.0))
    }
    fn powi(self, n: i32) -> Self {
        library_call();
        Counted(self.0.powi(n))
    }
    fn powf(self, n: Self) -> Self {
        library_call();
        Counted(self.0.powf(n.0))
    }
    fn log(self, base: Self) -> Self {
        library_call();
        Counted(self.0.log(base.0))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Counted(self.0.max(o.0))
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        Counted(self.0.min(o.0))
    }
    fn abs_sub(self, o: Self) -> Self {
        count(1);
        Counted((self.0 - o.0).max(0.0))
    }
    fn hypot(self, o: Self) -> Self {
        library_call();
        Counted(self.0.hypot(o.0))
    }
    fn atan2(self, o: Self) -> Self {
        library_call();
        Counted(self.0.atan2(o.0))
    }
    fn sin_cos(self) -> (Self, Self) {
        library_call();
        let (s, c) = self.0.sin_cos();
        (Counted(s), Counted(c))
    }
    fn integer_decode(self) -> (u64, i16, i8) {
        self.0.integer_decode()
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        Counted(self.0.copysign(sign.0))
    }
}

impl Real for Counted {
    const PROFILED: bool = true;
    fn profile_phase(phase: Phase) {
        let i = Phase::ALL
            .iter()
            .position(|&p| p == phase)
            .expect("every phase is listed");
        PHASE.with(|p| p.set(i));
    }
    fn profile_events(events: u32, lanes: u32) {
        EVENTS.with(|c| {
            let (l, e) = c.get();
            c.set((l + lanes as u64, e + events as u64));
        });
    }
    #[inline(always)]
    fn c(x: f64) -> Self {
        Counted(x as f32)
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self.0 as f64
    }
    fn sin_cos_k(self) -> (Self, Self) {
        count(SIN_COS_FLOPS);
        let (s, c) = self.0.sin_cos_k();
        (Counted(s), Counted(c))
    }
    fn exp_k(self) -> Self {
        count(EXP_FLOPS);
        Counted(self.0.exp_k())
    }
    fn tanh_k(self) -> Self {
        count(TANH_FLOPS);
        Counted(self.0.tanh_k())
    }
    fn ln_k(self) -> Self {
        count(LN_FLOPS);
        Counted(self.0.ln_k())
    }
    fn round_k(self) -> Self {
        count(ROUND_FLOPS);
        Counted(self.0.round_k())
    }
    fn sqrt_k(self) -> Self {
        count(1);
        Counted(self.0.sqrt_k())
    }
}

/// What [`count_flops`] measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FlopCount {
    /// Floating-point operations per actuator-step (one leg, one control period),
    /// everything included: sensor, controller, plant substeps with their stick–slip
    /// events, metrics, and forward kinematics at the frames shared by the six legs.
    pub flops_per_actuator_step: f64,
    /// Actuator-steps counted (instances × 6 legs × control steps).
    pub actuator_steps: u64,
    /// The operations per actuator-step by part of the control step, in the order of
    /// [`Phase::ALL`] (they add up to `flops_per_actuator_step`).
    pub by_phase: Vec<PhaseFlops>,
    /// Of the plant substeps of legs with friction, the fraction that had a stick–slip
    /// event (a stop, a breakaway or a reversal of the thread load) located inside
    /// them; 0 when no leg has friction.
    pub event_substep_fraction: f64,
    /// Library elementary-function calls the counted run made (the kernels use the
    /// portable `*_k` functions, so this should be 0).
    pub library_calls: u64,
    /// The counted run's metrics, instance by instance (the `f32` kernel's to the bit).
    #[serde(skip)]
    pub metrics: Vec<RunMetrics>,
}

/// One part of the control step in a [`FlopCount`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct PhaseFlops {
    /// [`Phase::name`].
    pub phase: &'static str,
    pub flops_per_actuator_step: f64,
}

/// Counts the floating-point operations of the `f32` kernel running `instances`
/// through `sp`, on this thread, in blocks of one instance.
pub fn count_flops(run: &RunSpec, instances: &[InstanceSpec], sp: &Setpoints) -> FlopCount {
    let packed = pack_setpoints::<Counted>(sp);
    FLOPS.with(|c| c.set(0));
    LIBRARY_CALLS.with(|c| c.set(0));
    PHASE_FLOPS.with(|c| c.set([0; 6]));
    PHASE.with(|p| p.set(0));
    EVENTS.with(|c| c.set((0, 0)));
    let mut metrics = Vec::with_capacity(instances.len());
    for inst in instances {
        let mut block = Block::<Counted, 6>::new(run, std::slice::from_ref(inst), sp);
        block.run_steps(&packed, 0, sp.len(), |_, _, _| {});
        metrics.push(block.accumulators(1)[0].finish(run));
    }
    let flops = FLOPS.with(|c| c.get());
    let actuator_steps = (instances.len() * 6 * sp.len()) as u64;
    let per_step = |n: u64| n as f64 / actuator_steps.max(1) as f64;
    let phases = PHASE_FLOPS.with(|c| c.get());
    let (lanes, events) = EVENTS.with(|c| c.get());
    FlopCount {
        flops_per_actuator_step: per_step(flops),
        by_phase: Phase::ALL
            .iter()
            .zip(phases)
            .map(|(p, n)| PhaseFlops {
                phase: p.name(),
                flops_per_actuator_step: per_step(n),
            })
            .collect(),
        event_substep_fraction: if lanes == 0 {
            0.0
        } else {
            events as f64 / lanes as f64
        },
        actuator_steps,
        library_calls: LIBRARY_CALLS.with(|c| c.get()),
        metrics,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::controller::Law;

    /// The counted run is the `f32` kernel: same branches, same numbers (every metric
    /// to the bit), no library elementary function; and the count is in the range a
    /// tally of the step's parts gives (two RK4 substeps with friction, the sensor's
    /// Box–Muller normal, the controller, the metrics: a few hundred operations).
    #[test]
    fn the_counted_kernel_is_the_f32_kernel_and_counts_a_few_hundred_flops() {
        let st = crate::study::Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap();
        let sp = st.setpoints().unwrap().truncated(400);
        let nominal = st.nominal_instance();
        let pop: Vec<InstanceSpec> = (0..3).map(|i| nominal.jittered(7, i, 0.1)).collect();
        for law in [Law::Pi, Law::Smc] {
            let run = st.law_run_spec(law);
            let counted = count_flops(&run, &pop, &sp);
            let f32s = crate::kernel::run_instances::<f32, 6>(&run, &pop, &sp, &pack_setpoints::<f32>(&sp));
            assert_eq!(format!("{:?}", counted.metrics), format!("{f32s:?}"));
            assert_eq!(counted.library_calls, 0);
            eprintln!(
                "{}: {:.1} flops per actuator-step",
                law.label(),
                counted.flops_per_actuator_step
            );
            assert!(
                (150.0..2000.0).contains(&counted.flops_per_actuator_step),
                "{}",
                counted.flops_per_actuator_step
            );
            // the parts add up to the whole, every part is there, and the step's work
            // is where the code does it: the plant and the control law do some, and
            // forward kinematics at one step in twenty stays a minor share
            let parts: f64 = counted.by_phase.iter().map(|p| p.flops_per_actuator_step).sum();
            assert!(
                (parts - counted.flops_per_actuator_step).abs() < 1e-9 * parts,
                "{parts}"
            );
            let names: Vec<_> = counted.by_phase.iter().map(|p| p.phase).collect();
            assert_eq!(names, Phase::ALL.map(Phase::name));
            let of = |name: &str| {
                counted
                    .by_phase
                    .iter()
                    .find(|p| p.phase == name)
                    .unwrap()
                    .flops_per_actuator_step
            };
            eprintln!(
                "  {:?}, events in {:.4} of substeps",
                counted.by_phase, counted.event_substep_fraction
            );
            assert!(of("plant") > 0.0 && of("sensor_control") > 0.0 && of("noise") > 0.0);
            assert!(of("frames") > 0.0 && of("frames") < 0.5 * counted.flops_per_actuator_step);
            assert!((0.0..=1.0).contains(&counted.event_substep_fraction));
            // events are redone after the fast path: no event, no event work
            assert_eq!(counted.event_substep_fraction == 0.0, of("plant_events") == 0.0);
        }
    }

    #[test]
    fn operations_count_one_each() {
        FLOPS.with(|c| c.set(0));
        let (a, b) = (Counted(1.5), Counted(2.0));
        let c = (a + b) * (a - b) / b;
        assert_eq!(c.0, (3.5f32 * -0.5) / 2.0);
        let _ = c.abs().max(a).min(b);
        assert_eq!(FLOPS.with(|c| c.get()), 4);
    }
}
