//! Length sensing: a potentiometer read as 12-bit counts, and a velocity estimate.
//!
//! At each control sample the extension `x` (m) is read as
//! `n = clamp(round(x / stroke · (2^bits − 1) + σ ξ), 0, 2^bits − 1)` with `ξ` standard
//! normal (σ in counts, 0 for an ideal sensor; a property of each instance, so the caller
//! passes the draw `σ ξ`), rounded half to even, and reported as
//! `x̂ = n · stroke / (2^bits − 1)`.
//!
//! The velocity estimate is the backward difference of `x̂` passed through a first-order
//! low-pass filter of cutoff `f_c`, discretised exactly for a held input:
//! `v̂_k = v̂_{k−1} + α ((x̂_k − x̂_{k−1}) / T − v̂_{k−1})`, `α = 1 − exp(−2π f_c T)`.
//! A raw difference of 12-bit counts at 1 kHz jumps by 50 mm/s per count; the filter
//! trades that noise for a lag of about `1 / (2π f_c)`.
//!
//! Controllers see `x̂` and `v̂` only.

use crate::model::real::Real;

/// Sensor settings in the simulation's precision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensor<T> {
    /// Largest count, `2^bits − 1`.
    pub max_count: T,
    /// Stroke (m).
    pub stroke: T,
    /// Filter coefficient α.
    pub alpha: T,
    /// Sample period T (s).
    pub dt: T,
}

/// Filter memory of one leg's sensor.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorState<T> {
    pub x_prev: T,
    pub v_est: T,
}

impl<T: Real> Sensor<T> {
    /// Builds the sensor from its physical description.
    pub fn new(bits: u32, stroke_m: f64, cutoff_hz: f64, dt_s: f64) -> Self {
        Sensor {
            max_count: T::c(((1u64 << bits) - 1) as f64),
            stroke: T::c(stroke_m),
            alpha: T::c(1.0 - (-2.0 * std::f64::consts::PI * cutoff_hz * dt_s).exp()),
            dt: T::c(dt_s),
        }
    }

    /// Quantised reading of the extension `x` (m) with the noise draw `noise` (counts).
    #[inline(always)]
    pub fn read(&self, x: T, noise: T) -> T {
        let counts = (x / self.stroke * self.max_count + noise)
            .round_k()
            .max(T::zero())
            .min(self.max_count);
        counts * self.stroke / self.max_count
    }

    /// Starts the filter at rest at reading `x_meas`.
    pub fn start(&self, x_meas: T) -> SensorState<T> {
        SensorState {
            x_prev: x_meas,
            v_est: T::zero(),
        }
    }

    /// Takes one sample: returns `(x̂, v̂)`.
    #[inline(always)]
    pub fn sample(&self, st: &mut SensorState<T>, x: T, noise: T) -> (T, T) {
        let xm = self.read(x, noise);
        let raw = (xm - st.x_prev) / self.dt;
        st.v_est = st.v_est + self.alpha * (raw - st.v_est);
        st.x_prev = xm;
        (xm, st.v_est)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantises_to_the_nearest_count_and_clamps() {
        let s = Sensor::<f64>::new(12, 0.2032, 30.0, 1e-3);
        let lsb = 0.2032 / 4095.0;
        let counts = |x: f64| x / lsb;
        assert!((counts(s.read(10.4 * lsb, 0.0)) - 10.0).abs() < 1e-9);
        assert!((counts(s.read(10.6 * lsb, 0.0)) - 11.0).abs() < 1e-9);
        assert_eq!(s.read(-0.01, 0.0), 0.0);
        assert!((s.read(0.3, 0.0) - 0.2032).abs() < 1e-15);
        // a noise draw of 1.2 counts moves the reading by whole counts
        assert!((counts(s.read(10.0 * lsb, 1.2)) - 11.0).abs() < 1e-9);
        // ties go to even, as in WGSL. At x = 0 the count's argument is the noise
        // draw itself, so 10.5, 11.5 and −0.5 are exact ties: half to even gives
        // 10, 12 and −0 (clamped to 0), so the readings are exactly 10 and 12 counts
        let count = |n: f64| n * 0.2032 / 4095.0;
        assert_eq!(s.read(0.0, 10.5), count(10.0));
        assert_eq!(s.read(0.0, 11.5), count(12.0));
        assert_eq!(s.read(0.0, -0.5), 0.0);
        // and in f32, the kernels' precision
        let s32 = Sensor::<f32>::new(12, 0.2032, 30.0, 1e-3);
        assert_eq!(s32.read(0.0, 10.5), 10.0 * s32.stroke / s32.max_count);
        assert_eq!(s32.read(0.0, 11.5), 12.0 * s32.stroke / s32.max_count);
    }

    #[test]
    fn velocity_estimate_converges_to_a_ramp_speed() {
        let s = Sensor::<f64>::new(12, 0.2032, 30.0, 1e-3);
        let mut st = s.start(0.05);
        let v = 0.01;
        let mut sum = 0.0;
        for k in 1..=1000 {
            let est = s.sample(&mut st, 0.05 + v * k as f64 * 1e-3, 0.0).1;
            if k > 500 {
                sum += est;
            }
        }
        // Quantisation makes the estimate ripple (one count every ~5 ms at 10 mm/s),
        // but its mean over the last half second is the ramp speed: the last half
        // second covers 100.8 counts, so the mean is within ~1 % of v.
        let mean = sum / 500.0;
        assert!((mean - v).abs() < 0.02 * v, "mean estimate {mean} vs {v}");
    }
}
