//! The scalar type the numerics are written over.
//!
//! Everything that runs inside the simulation loop is generic over [`Real`], which
//! `f32` and `f64` implement. The `f32` instantiation mirrors what the GPU shaders
//! compute; the `f64` one is the reference the `f32` paths are compared with.

use num_traits::{Float, FloatConst, FromPrimitive};
use std::fmt::{Debug, Display};

/// A floating-point scalar: `f32` (GPU mirror) or `f64` (reference).
pub trait Real:
    Float + FloatConst + FromPrimitive + Debug + Display + Default + Send + Sync + 'static
{
    /// Converts an `f64` constant or parameter into this precision.
    fn c(x: f64) -> Self;
    /// Widens to `f64` for reporting.
    fn f64(self) -> f64;
    /// The kernels' elementary functions: library ones in `f64`, the portable ones of
    /// [`crate::model::mathf`] in `f32` (mirrored in the shader).
    fn sin_cos_k(self) -> (Self, Self);
    fn exp_k(self) -> Self;
    fn tanh_k(self) -> Self;
    fn ln_k(self) -> Self;
    /// Round half to even, as WGSL's `round`.
    fn round_k(self) -> Self;
    /// The square root; IEEE 754 requires it correctly rounded, so the `f32` one is
    /// the shader's `sqrt` wherever that is correctly rounded too (checked on lavapipe
    /// by a probe test).
    fn sqrt_k(self) -> Self;
    /// Whether this type tallies its work by part ([`Real::profile_phase`]): the
    /// kernel skips the bookkeeping for the profile unless it does.
    const PROFILED: bool = false;
    /// Marks the start of a part of the control step, for a number type that tallies
    /// its work by part (the kernel's operation counter); a no-op for `f32` and `f64`.
    #[inline(always)]
    fn profile_phase(_phase: Phase) {}
    /// Notes that `events` of `lanes` lanes with friction took a plant substep with a
    /// stick–slip event (located, not the one-step fast path); a no-op as above.
    #[inline(always)]
    fn profile_events(_events: u32, _lanes: u32) {}
}

/// The parts of a control step that [`Real::profile_phase`] separates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The sensor noise draws.
    Noise,
    /// The sensor's reading and velocity filter, and the control law.
    SensorControl,
    /// The per-step metrics.
    Metrics,
    /// Forward kinematics and the pose metrics at the frames.
    Frames,
    /// The plant's substeps without a stick–slip event (every lane's fast path), the
    /// disturbance phasors and the divergence check.
    Plant,
    /// The substeps redone with a stick–slip event located inside them.
    PlantEvents,
}

impl Phase {
    /// Every phase, in the order of a control step.
    pub const ALL: [Phase; 6] = [
        Phase::Noise,
        Phase::SensorControl,
        Phase::Metrics,
        Phase::Frames,
        Phase::Plant,
        Phase::PlantEvents,
    ];

    /// A short name (snake_case, for tables and JSON).
    pub fn name(self) -> &'static str {
        match self {
            Phase::Noise => "noise",
            Phase::SensorControl => "sensor_control",
            Phase::Metrics => "metrics",
            Phase::Frames => "frames",
            Phase::Plant => "plant",
            Phase::PlantEvents => "plant_events",
        }
    }
}

impl Real for f32 {
    #[inline(always)]
    fn c(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn sin_cos_k(self) -> (Self, Self) {
        crate::model::mathf::sin_cos(self)
    }
    #[inline(always)]
    fn exp_k(self) -> Self {
        crate::model::mathf::exp(self)
    }
    #[inline(always)]
    fn tanh_k(self) -> Self {
        crate::model::mathf::tanh(self)
    }
    #[inline(always)]
    fn ln_k(self) -> Self {
        crate::model::mathf::ln(self)
    }
    #[inline(always)]
    fn round_k(self) -> Self {
        crate::model::mathf::round_even(self)
    }
    #[inline(always)]
    fn sqrt_k(self) -> Self {
        self.sqrt()
    }
}

impl Real for f64 {
    #[inline(always)]
    fn c(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sin_cos_k(self) -> (Self, Self) {
        self.sin_cos()
    }
    #[inline(always)]
    fn exp_k(self) -> Self {
        self.exp()
    }
    #[inline(always)]
    fn tanh_k(self) -> Self {
        self.tanh()
    }
    #[inline(always)]
    fn ln_k(self) -> Self {
        self.ln()
    }
    #[inline(always)]
    fn round_k(self) -> Self {
        self.round_ties_even()
    }
    #[inline(always)]
    fn sqrt_k(self) -> Self {
        self.sqrt()
    }
}
