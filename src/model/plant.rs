//! The electromechanical actuator of one leg (paper eqs 15–16).
//!
//! ```text
//! m ẍ + b ẋ + k x = F_max d_c + p(t),      d_c ∈ [−1, 1]
//! ```
//!
//! `x` is the actuator's extension from full retraction (m), so the leg length is
//! `l = l_min + x`; the spring `k` acts about full retraction. `m`, `b`, `k` are the
//! moving mass, viscous friction and stiffness reflected to the rod; `F_max` is the
//! force at full duty. For a DC-motor actuator `b` is dominated by back-EMF, so
//! `F_max / b` is the no-load speed and `m / b` the mechanical time constant.
//!
//! The perturbation `p(t)` is the payload's load through the Jacobian (weight and
//! inertia, see [`crate::model::trajectory`]) plus a bounded external disturbance
//! `A sin(ω t + φ_leg)`, `|·| ≤ A`.
//!
//! **Integration.** Between two 1 kHz control samples the duty is held (zero-order
//! hold) and the leg load is held at its sample value; the disturbance is evaluated
//! at each stage time. The state is advanced by classical fourth-order Runge–Kutta in
//! `n_sub` equal substeps per control period. After each substep the end-stops are
//! applied: the extension is clamped to `[0, stroke]` and a velocity pointing further
//! into the stop is zeroed; an arrival at a stop counts one contact.
//!
//! **Friction.** [`advance_with_friction`] adds dry friction and the lead screw's
//! load-dependent losses and self-locking ([`crate::model::friction`]): the same
//! substeps, each split at the stops, breakaways and load reversals inside it. With
//! [`Friction::none`] it is [`advance`], bit for bit.

pub use crate::model::actuator::Actuator;
use crate::model::friction::{self, Friction};
use crate::model::real::Real;

/// The drive between the controller's duty and the motor's force, and the lost
/// motion between screw and nut: three optional plant elements, each absent (0) by
/// default, when it changes no number.
///
/// - **PWM deadband** δ ∈ [0, 1): the H-bridge's dead time and the motor's minimum
///   voltage eat the first δ of every PWM period, so the effective duty is
///   `d_e = sgn(d) max(|d| − δ, 0) / (1 − δ)` (continuous; full duty is still full
///   force). Power figures stay computed from the commanded duty `d`.
/// - **Electrical time constant** τ = L/R ≥ 0 (s): the motor force follows the
///   effective duty through `τ i' = d_e − i`, force `F_max i`. With `d_e` held over a
///   control period, `i(t) = d_e + (i₀ − d_e) e^{−t/τ}`; each RK4 substep of length
///   h takes the exact average of `i` over it, `d_e + (i₀ − d_e) (τ/h)(1 − e^{−h/τ})`,
///   as its motor force, and `i` is carried to the substep's end exactly,
///   `d_e + (i₀ − d_e) e^{−h/τ}`. τ = 0 is the instantaneous drive, bit for bit.
/// - **Backlash** g ≥ 0 (m): with a massless rod the thread load `F_L` keeps the nut
///   on one flank, so the rod's extension is the screw side's plus
///   `(g/2) sgn(F_L)`; the flank flips only when `F_L` changes sign, and `F_L = 0`
///   keeps the last one. The screw side's dynamics are unchanged (the rod carries no
///   mass across the gap); the sensor and every error read the rod.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveParams {
    /// δ, a fraction of full duty in [0, 1).
    pub pwm_deadband: f64,
    /// τ = L/R (s), 0 for an instantaneous drive.
    pub electrical_time_constant_s: f64,
    /// g, the lost motion between screw and nut (m).
    pub backlash_m: f64,
}

/// Why a [`DriveParams`] is not physical.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum DriveError {
    #[error("PWM deadband {0} is outside [0, 1)")]
    Deadband(f64),
    #[error("electrical time constant {0} s is negative or not finite")]
    TimeConstant(f64),
    #[error("backlash {0} m is negative or not finite")]
    Backlash(f64),
}

impl DriveParams {
    /// No deadband, an instantaneous drive, no backlash: the paper's plant.
    pub const fn none() -> Self {
        DriveParams {
            pwm_deadband: 0.0,
            electrical_time_constant_s: 0.0,
            backlash_m: 0.0,
        }
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), DriveError> {
        if !(self.pwm_deadband >= 0.0 && self.pwm_deadband < 1.0) {
            return Err(DriveError::Deadband(self.pwm_deadband));
        }
        if !(self.electrical_time_constant_s >= 0.0 && self.electrical_time_constant_s.is_finite()) {
            return Err(DriveError::TimeConstant(self.electrical_time_constant_s));
        }
        if !(self.backlash_m >= 0.0 && self.backlash_m.is_finite()) {
            return Err(DriveError::Backlash(self.backlash_m));
        }
        Ok(())
    }
}

impl Default for DriveParams {
    fn default() -> Self {
        DriveParams::none()
    }
}

/// [`DriveParams`] as the kernels use them at precision `T`, for substeps of `h` s;
/// every coefficient computed once in f64 and rounded once, the same on every
/// backend.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Drive<T> {
    /// δ.
    pub deadband: T,
    /// 1 / (1 − δ).
    pub deadband_gain: T,
    /// e^{−h/τ} (0 for τ = 0).
    pub lag_decay: T,
    /// (τ/h)(1 − e^{−h/τ}), the substep average's weight of `i₀ − d_e` (0 for τ = 0).
    pub lag_gain: T,
    /// g / 2 (m).
    pub half_gap: T,
}

impl<T: Real> Drive<T> {
    /// The coefficients of `p` for RK4 substeps of `h_s` seconds.
    pub fn new(p: &DriveParams, h_s: f64) -> Self {
        let tau = p.electrical_time_constant_s;
        let (decay, gain) = if tau > 0.0 {
            let r = h_s / tau;
            // (1 − e^{−r}) / r without cancellation for small r
            ((-r).exp(), -(-r).exp_m1() / r)
        } else {
            (0.0, 0.0)
        };
        Drive {
            deadband: T::c(p.pwm_deadband),
            deadband_gain: T::c(1.0 / (1.0 - p.pwm_deadband)),
            lag_decay: T::c(decay),
            lag_gain: T::c(gain),
            half_gap: T::c(p.backlash_m / 2.0),
        }
    }

    /// The effective duty `sgn(d) max(|d| − δ, 0) / (1 − δ)`; `d` itself for δ = 0.
    #[inline(always)]
    pub fn effective_duty(&self, d: T) -> T {
        let m = (d.abs() - self.deadband).max(T::zero()) * self.deadband_gain;
        if d < T::zero() {
            -m
        } else {
            m
        }
    }

    /// One substep of the electrical lag from the current `i` (duty units) under the
    /// effective duty `de`: the substep's average of `i`, whose `F_max` multiple is its
    /// motor force, and `i` at its end. For τ = 0 both are `de`.
    #[inline(always)]
    pub fn lag_substep(&self, de: T, i: T) -> (T, T) {
        let gap = i - de;
        (de + gap * self.lag_gain, de + gap * self.lag_decay)
    }

    /// The flank the nut rests on after a thread load `fl` (N): `+1` for a load that
    /// pushes the leg longer, `−1` for one that pushes it shorter, `flank` (the last
    /// one) for none.
    #[inline(always)]
    pub fn flank(fl: T, flank: T) -> T {
        if fl > T::zero() {
            T::c(1.0)
        } else if fl < T::zero() {
            -T::c(1.0)
        } else {
            flank
        }
    }
}

/// Bounded external disturbance `A sin(ω t + φ)`.
///
/// Within a control period it is evaluated at the RK4 stage times `t0 + j h/2` by
/// rotating `(sin, cos)` from `t0` by the half-substep angle `ω h / 2`, whose cosine
/// and sine (`rot_c`, `rot_s`) the host computes once in f64: one `sin_cos` per leg and
/// period instead of one per stage, and the same numbers on every backend.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance<T> {
    pub amplitude_n: T,
    pub omega_rad_s: T,
    pub phase_rad: T,
    pub rot_c: T,
    pub rot_s: T,
}

impl<T: Real> Disturbance<T> {
    /// A disturbance for a plant integrated with half-substeps of `half_substep_s`.
    pub fn new(amplitude_n: f64, omega_rad_s: f64, phase_rad: f64, half_substep_s: f64) -> Self {
        let (s, c) = (omega_rad_s * half_substep_s).sin_cos();
        Disturbance {
            amplitude_n: T::c(amplitude_n),
            omega_rad_s: T::c(omega_rad_s),
            phase_rad: T::c(phase_rad),
            rot_c: T::c(c),
            rot_s: T::c(s),
        }
    }

    /// None at all.
    pub fn none() -> Self {
        Disturbance::new(0.0, 0.0, 0.0, 0.0)
    }
}

/// State of one leg.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LegState<T> {
    /// Extension from full retraction (m).
    pub x: T,
    /// Extension rate (m/s).
    pub v: T,
    /// Resting on an end-stop.
    pub in_contact: bool,
}

#[inline(always)]
fn accel<T: Real>(a: &Actuator<T>, x: T, v: T, force: T) -> T {
    (force - a.b * v - a.k * x) / a.m
}

/// One classical RK4 step of length `h` with the force `f0` at its start, `fm` at its
/// middle and `f1` at its end. Shared by [`advance`] and the CPU kernel's lane loop
/// (and mirrored in the shader), so every path does the same arithmetic.
#[inline(always)]
pub fn rk4_step<T: Real>(a: &Actuator<T>, x: T, v: T, f0: T, fm: T, f1: T, h: T) -> (T, T) {
    let half = T::c(0.5);
    let sixth = T::c(1.0 / 6.0);
    let two = T::c(2.0);
    let k1x = v;
    let k1v = accel(a, x, v, f0);
    let k2x = v + half * h * k1v;
    let k2v = accel(a, x + half * h * k1x, k2x, fm);
    let k3x = v + half * h * k2v;
    let k3v = accel(a, x + half * h * k2x, k3x, fm);
    let k4x = v + h * k3v;
    let k4v = accel(a, x + h * k3x, k4x, f1);
    (
        x + h * sixth * (k1x + two * k2x + two * k3x + k4x),
        v + h * sixth * (k1v + two * k2v + two * k3v + k4v),
    )
}

/// The end-stops: the extension clamped to `[0, stroke]`, a velocity into a stop
/// zeroed. Returns the new state and whether the leg rests on a stop.
#[inline(always)]
pub fn end_stops<T: Real>(x: T, v: T, stroke: T) -> (T, T, bool) {
    let below = x < T::zero();
    let above = x > stroke;
    let x = if below {
        T::zero()
    } else if above {
        stroke
    } else {
        x
    };
    let v = if below {
        v.max(T::zero())
    } else if above {
        v.min(T::zero())
    } else {
        v
    };
    (x, v, below | above)
}

/// The disturbance phasor `(sin, cos)` turned by one half-substep.
#[inline(always)]
pub fn rotate<T: Real>(sn: T, cs: T, rot_c: T, rot_s: T) -> (T, T) {
    (sn * rot_c + cs * rot_s, cs * rot_c - sn * rot_s)
}

/// The disturbance at one substep's three RK4 stage times (its start, middle and
/// end) from the phasor `(sn, cs)` at its start, and the phasor at its end.
#[inline(always)]
fn stage_disturbance<T: Real>(dist: &Disturbance<T>, sn: T, cs: T) -> ([T; 3], T, T) {
    let d0 = dist.amplitude_n * sn;
    let (sn, cs) = rotate(sn, cs, dist.rot_c, dist.rot_s);
    let dm = dist.amplitude_n * sn;
    let (sn, cs) = rotate(sn, cs, dist.rot_c, dist.rot_s);
    ([d0, dm, dist.amplitude_n * sn], sn, cs)
}

/// Advances one leg over one control period `dt` from time `t0` with the duty held.
/// Returns the number of new end-stop contacts.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn advance<T: Real>(
    act: &Actuator<T>,
    st: &mut LegState<T>,
    duty: T,
    load_n: T,
    dist: &Disturbance<T>,
    t0: T,
    dt: T,
    n_sub: u32,
    stroke: T,
) -> u32 {
    let h = dt / T::c(n_sub as f64);
    let drive = act.f_max * duty + load_n;
    let mut contacts = 0;
    let (mut x, mut v) = (st.x, st.v);
    let (mut sn, mut cs) = (dist.omega_rad_s * t0 + dist.phase_rad).sin_cos_k();
    for _ in 0..n_sub {
        let [d0, dm, d1];
        ([d0, dm, d1], sn, cs) = stage_disturbance(dist, sn, cs);
        (x, v) = rk4_step(act, x, v, drive + d0, drive + dm, drive + d1, h);
        let touching;
        (x, v, touching) = end_stops(x, v, stroke);
        if touching && !st.in_contact {
            contacts += 1;
        }
        st.in_contact = touching;
    }
    st.x = x;
    st.v = v;
    contacts
}

/// Whether a leg that the end-stops did not clamp this substep still rests on a stop:
/// it was in contact, and it is stuck (`v == 0`) exactly at a stop. With friction a
/// leg pressed into a stop by less than its breakaway force stays there without
/// crossing it, and must not count a new contact when it is later pushed harder.
#[inline(always)]
pub fn held_on_stop<T: Real>(in_contact: bool, x: T, v: T, stroke: T) -> bool {
    in_contact & (v == T::zero()) & ((x == T::zero()) | (x == stroke))
}

/// [`advance`] with actuator friction and the lead screw's losses
/// ([`crate::model::friction`]): the motor force `F_max d` on the motor side, the leg
/// load and the disturbance on the rod side, each substep by
/// [`friction::substep`](crate::model::friction::substep), then the end-stops. A leg
/// stuck on a stop keeps its contact ([`held_on_stop`]). With [`Friction::none`] this
/// is [`advance`] itself, bit for bit.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn advance_with_friction<T: Real>(
    act: &Actuator<T>,
    fr: &Friction<T>,
    st: &mut LegState<T>,
    duty: T,
    load_n: T,
    dist: &Disturbance<T>,
    t0: T,
    dt: T,
    n_sub: u32,
    stroke: T,
) -> u32 {
    if fr.is_none() {
        return advance(act, st, duty, load_n, dist, t0, dt, n_sub, stroke);
    }
    let h = dt / T::c(n_sub as f64);
    let fm = act.f_max * duty;
    let mut contacts = 0;
    let (mut x, mut v) = (st.x, st.v);
    let (mut sn, mut cs) = (dist.omega_rad_s * t0 + dist.phase_rad).sin_cos_k();
    for _ in 0..n_sub {
        let [d0, dm, d1];
        ([d0, dm, d1], sn, cs) = stage_disturbance(dist, sn, cs);
        (x, v) = friction::substep(act, fr, x, v, fm, load_n + d0, load_n + dm, load_n + d1, h);
        let hit;
        (x, v, hit) = end_stops(x, v, stroke);
        let touching = hit | held_on_stop(st.in_contact, x, v, stroke);
        if touching && !st.in_contact {
            contacts += 1;
        }
        st.in_contact = touching;
    }
    st.x = x;
    st.v = v;
    contacts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act() -> Actuator<f64> {
        Actuator {
            m: 30.0,
            b: 3000.0,
            k: 200.0,
            f_max: 150.0,
        }
    }

    /// Constant force from rest: the closed-form step response of the damped oscillator.
    #[test]
    fn step_response_matches_the_closed_form() {
        let a = act();
        let mut st = LegState {
            x: 0.05,
            v: 0.0,
            in_contact: false,
        };
        let duty = 0.4;
        let load = -10.0;
        let dt = 1e-3;
        for k in 0..500 {
            advance(
                &a,
                &mut st,
                duty,
                load,
                &Disturbance::none(),
                k as f64 * dt,
                dt,
                4,
                0.2,
            );
        }
        // x(t) = x_eq + c1 e^{r1 t} + c2 e^{r2 t}
        let x_eq = (a.f_max * duty + load) / a.k;
        let disc = (a.b * a.b - 4.0 * a.m * a.k).sqrt();
        let r1 = (-a.b + disc) / (2.0 * a.m);
        let r2 = (-a.b - disc) / (2.0 * a.m);
        let x0 = 0.05 - x_eq;
        let c1 = -r2 * x0 / (r1 - r2);
        let c2 = r1 * x0 / (r1 - r2);
        let t = 0.5;
        let x = x_eq + c1 * (r1 * t).exp() + c2 * (r2 * t).exp();
        let v = c1 * r1 * (r1 * t).exp() + c2 * r2 * (r2 * t).exp();
        assert!((st.x - x).abs() < 1e-12, "x {} vs {}", st.x, x);
        assert!((st.v - v).abs() < 1e-11, "v {} vs {}", st.v, v);
    }

    #[test]
    fn end_stop_clamps_zeroes_velocity_and_counts_one_contact() {
        let a = act();
        let mut st = LegState {
            x: 0.001,
            v: -0.05,
            in_contact: false,
        };
        let mut contacts = 0;
        for k in 0..100 {
            contacts += advance(
                &a,
                &mut st,
                -1.0,
                0.0,
                &Disturbance::none(),
                k as f64 * 1e-3,
                1e-3,
                4,
                0.2,
            );
        }
        assert_eq!(st.x, 0.0);
        assert_eq!(st.v, 0.0);
        assert_eq!(contacts, 1);
        // and the far stop
        let mut st = LegState {
            x: 0.199,
            v: 0.05,
            in_contact: false,
        };
        let mut contacts = 0;
        for k in 0..100 {
            contacts += advance(
                &a,
                &mut st,
                1.0,
                0.0,
                &Disturbance::none(),
                k as f64 * 1e-3,
                1e-3,
                4,
                0.2,
            );
        }
        assert_eq!((st.x, st.v, contacts), (0.2, 0.0, 1));
    }

    #[test]
    fn rk4_converges_at_fourth_order_under_a_disturbance() {
        let a = Actuator {
            m: 5.0,
            b: 3000.0,
            k: 200.0,
            f_max: 150.0,
        };
        let run = |n_sub: u32| {
            let d = Disturbance::new(20.0, 40.0, 0.3, 1e-3 / n_sub as f64 / 2.0);
            let mut st = LegState {
                x: 0.1,
                v: 0.0,
                in_contact: false,
            };
            for k in 0..200 {
                advance(&a, &mut st, 0.1, -5.0, &d, k as f64 * 1e-3, 1e-3, n_sub, 0.2);
            }
            st.x
        };
        let (x1, x2, x4) = (run(1), run(2), run(4));
        let ratio = (x1 - x2) / (x2 - x4);
        assert!(
            ratio > 12.0 && ratio < 20.0,
            "convergence ratio {ratio} (16 for 4th order)"
        );
    }
}
