//! Actuator friction and the lead screw's back-drive behaviour, and how a leg sticks
//! and slips at the plant's fixed step.
//!
//! # The model
//!
//! Every force is reflected to the rod through the screw's ideal lead `L`: a torque `τ`
//! on the screw counts as the force `2π τ / L` on the rod. The screw's thread joins
//! two sides of the leg:
//!
//! - the **motor side**: the reflected inertia `m` (rotor and gears; `m` is tens of
//!   kilograms reflected, the rod's own mass a fraction of one), the drive `F_max d`,
//!   the back-EMF and viscous term `b v`, and the load-independent friction of brushes,
//!   gearbox, bearings and seals, a Stribeck curve
//!   `F₀(v) = F_c + (F_s − F_c) exp(−(v/v_s)²)`;
//! - the **rod side**: the axial load `F_L = p − k x` (payload and disturbance through
//!   the Jacobian, and the spring), positive when it pushes the leg longer. With the
//!   rod massless the thread carries exactly `F_L`.
//!
//! The thread's friction grows with the force it carries, by an amount that depends on
//! the way power flows through it:
//!
//! - **motor driving** (the load opposes the motion, `F_L v < 0`): to move the load
//!   `|F_L|` the screw's input must supply `|F_L| / η_f` (`η_f` the forward efficiency),
//!   a loss `c_d |F_L|` with `c_d = 1/η_f − 1`;
//! - **load driving** (the load pushes along the motion, `F_L v > 0`): of the load's
//!   `|F_L|` only `η_b |F_L|` reaches the motor side (`η_b` the back-drive efficiency),
//!   a loss `c_b |F_L|` with `c_b = 1 − η_b`. When `η_b ≤ 0` the loss is at least the
//!   load itself, so the load cannot move the leg on its own: the screw is
//!   **self-locking**.
//!
//! Adding both losses to the motor side, while the leg slides (`v ≠ 0`, `σ = sgn v`):
//!
//! ```text
//! m v̇ = F_max d − b v + F_L − σ [F₀(v) + c(σ F_L) |F_L|],
//! c(y) = c_b = 1 − η_b   if y > 0 (load driving),
//!        c_d = 1/η_f − 1  otherwise (motor driving).
//! ```
//!
//! With `F_c = F_s = 0` and `η_f = η_b = 1` this is the plant of
//! [`crate::model::plant`]: `m v̇ = F_max d + p − b v − k x`. The friction term is
//! continuous in `F_L` (both branches vanish at `F_L = 0`) and smooth in `v` on each
//! side of zero; the Stribeck part uses the same static and sliding values for every
//! load (the thread's own static-to-sliding drop is lumped into `F_s − F_c`).
//!
//! # The efficiencies of a sliding screw
//!
//! For a thread of lead angle `λ` (`tan λ = L / (π d_m)`, `d_m` the mean diameter) and
//! friction coefficient `μ = tan φ` (for an acme or trapezoidal thread, the flank
//! friction coefficient divided by the cosine of the flank half-angle, 14.5° or 15°), the
//! force balance on the nut gives the torque that moves an axial load `W`: raising it
//! (the screw drives) `τ = W (d_m/2) tan(λ + φ)`, lowering it (the load drives, the torque
//! holds back) `τ = W (d_m/2) tan(λ − φ)`. The ideal lead turns `τ` into the force
//! `τ / ((d_m/2) tan λ)`, so
//!
//! ```text
//! η_f = tan λ / tan(λ + φ),      η_b = tan(λ − φ) / tan λ,
//! ```
//!
//! and the screw is self-locking, `η_b ≤ 0`, exactly when `μ ≥ tan λ`. For small angles
//! `c_d ≈ c_b ≈ μ / tan λ`: the load-dependent loss per newton of load is about the
//! thread friction over the lead angle, in both directions. [`LeadScrew`] computes the
//! efficiencies, including from a catalogue's forward efficiency; [`ScrewThread`] from
//! a data sheet's thread (lead, mean diameter, flank friction coefficient and flank
//! half-angle, the flank angle taken normal to the thread, `tan α_n = tan α cos λ`,
//! which makes `μ` act as `μ / cos α_n`).
//!
//! Two efficiencies fix both angles, so not every pair is a screw's: with `φ` eliminated,
//! `η_f = tan λ / tan(2λ − atan(η_b tan λ))`, which falls from `1/(2 − η_b)` as `λ`
//! grows — a self-locking screw has `η_f < 1/2`. [`screw_angles`] solves a pair for
//! `(λ, φ)` within a range of lead angles, and [`FrictionParams::validate`] refuses a
//! pair that no screw with a lead angle in the documented range
//! ([`crate::model::ranges`]) has.
//!
//! # Sticking
//!
//! At rest (`v = 0`) the force that would move the leg is `F_a = F_max d + F_L`. The leg
//! stays put while `F_a` is within the static capacity in its direction `σ = sgn F_a`:
//!
//! ```text
//! |F_a| ≤ F_s + c(σ F_L) |F_L|,
//! ```
//!
//! which is the sliding friction at `v → 0` in the direction `σ`, so a leg that breaks
//! away starts with zero net force (no jump in the acceleration). The cases of power
//! flow, for a load of magnitude `W` (steady speeds for `|v| ≫ v_s`, where `F₀ = F_c`):
//!
//! - zero duty, `F_a = F_L`: the leg sticks while `η_b W ≤ F_s`; with `η_b ≤ 0` for
//!   every load: **a self-locking leg does not sag**. A back-drivable one (`η_b W > F_s`)
//!   sags at `|v| = (η_b W − F_c) / b`;
//! - the motor raising the leg against the load: breakaway at `F_max d > F_s + W/η_f`,
//!   steady `v = (F_max d − F_c − W/η_f) / b`;
//! - the motor lowering the leg with the load: breakaway at `|F_max d| > F_s − η_b W`,
//!   steady `|v| = (|F_max d| − F_c + η_b W) / b`. For a self-locking screw the load now
//!   *costs* the motor `|η_b| W`.
//!
//! # Stick–slip at a fixed step
//!
//! The stick state is `v == 0` exactly; there is no other state
//! ([`LegState`](crate::model::plant::LegState) is unchanged). Each RK4 substep of length `h` is
//! split at the events inside it, in two phases with bounded work:
//!
//! 1. **Sliding** (`v ≠ 0`, direction `σ`): one RK4 step with the friction's sign held at
//!    `σ` (the force law is smooth in `v` through zero on one branch, so the step keeps
//!    its order past a stop, and the stop can be found on it).
//!    - If the thread load `F_L` has changed sign over the step, `c(σ F_L) |F_L|` has a
//!      corner there; its time is located and, if the leg still slides at it, the step
//!      is redone in two parts (otherwise the stop below comes first). Without this the
//!      order drops to about 2 wherever the load reverses during a slide.
//!    - If the velocity keeps its sign, that is the substep. If not, the leg stopped
//!      inside it: the stopping time `t*` is the root of `σ v(t)` on the cubic Hermite
//!      interpolant of the slide (its end velocities and accelerations, accurate to the
//!      RK4 step's own order), and the leg is set at rest at `x(t*)`, one RK4 step from
//!      the start of the slide.
//! 2. **At rest** from `t₀` (the substep's start, or `t*`): the static test above at
//!    `t₀`. If it holds there and at the substep's end, the leg stays put (`x`
//!    unchanged, `v = 0`). If it holds at `t₀` but not at the end, the breakaway time is
//!    located on the margin `σ F_a − F_static`. From the breakaway (at once or located)
//!    the leg slides, in the direction of the net force, for the rest of the substep, by
//!    one RK4 step. Should that step's velocity end reversed (the force fell back within
//!    it), the leg ends the substep at rest.
//!
//! A breakaway or a reversal of the load is located by [`LOCATE_ITERATIONS`] Illinois
//! (modified regula falsi) iterations on a bracket of opposite signs, returning the
//! bracket's end on the far side of the event. The breakaway's margin and the thread load are evaluated where they are (the
//! load's quadratic, a slide step to each trial time). The stop is found otherwise: on
//! the cubic interpolant of the slide's velocity, by [`STOP_NEWTON_ITERATIONS`]
//! bracketed Newton steps ([`cubic_root`]), so that the substeps with a stop, the
//! common event of a chattering controller (about one substep in ten under the paper's
//! SMC), cost about three RK4 steps' worth of work rather than thirteen. Within a substep the load is known at the RK4 stage times (`l0`, `lm`, `l1` at
//! the start, middle and end); at other times it is the quadratic through them, exact for
//! the held leg load and `O(h³)` for the disturbance. A substep with no event is one RK4
//! step on the stage values, as in the frictionless plant.
//!
//! The same scheme has three forms that give the same bits: [`substep`], the plain
//! one (and the shader's); [`substep_without_event`], the substeps without an event
//! written without branches, which the CPU kernel runs on every lane; and
//! [`substep_after_slide_lanes`], the event path on a group of lanes in lockstep, its
//! branches as selects, which the CPU kernel runs on the lanes the fast path hands on.
//!
//! Why event location and not a Karnopp band: a Karnopp model sticks the leg while `|v|`
//! is inside a band `Δv` that must be wider than one step's velocity change (`|v̇| h`),
//! so it ties the model to the step, lets the leg creep inside the band and makes the
//! scheme first order at every transition; a naive `sgn v` chatters about zero. Locating
//! the events keeps the velocity exactly zero while stuck (a self-locking leg's
//! extension is frozen bit for bit), keeps RK4's fourth order through the transitions
//! (observed in the tests), needs no extra state for the kernels, and is deterministic:
//! fixed iteration counts, no recursion, two phases. Its cost falls only on substeps with
//! an event.
//!
//! Not resolved inside a substep: a second reversal of the thread load, a reversal
//! during the slide that follows a breakaway, and a force that rises above breakaway and
//! falls back within the substep (the breakaway test looks at the substep's end). Each
//! is two events in one substep (well under 1 ms) or a force varying at kilohertz rates;
//! when it happens the error is that of one RK4 step across a corner, or a slip shorter
//! than one substep that is missed.

use crate::model::actuator::Actuator;
use crate::model::real::Real;

/// Illinois iterations that locate a breakaway or a reversal of the thread load inside
/// a substep (a stop is found on its interpolant instead: [`STOP_NEWTON_ITERATIONS`]). The iteration converges superlinearly (order ≈ 1.44)
/// from the bracket of the whole substep; 12 iterations bring the event times of the
/// tests to rounding in `f64` (their convergence runs reach the rounding floor with the
/// order intact).
pub const LOCATE_ITERATIONS: u32 = 12;

/// Newton steps that find a stop on its cubic interpolant ([`cubic_root`]): from the
/// regula falsi start, four reach the rounding floor of `f32` and `f64` alike on slides
/// whose deceleration varies by up to half over the step (tested; three fall short in
/// `f64`). A cubic far from a line converges more slowly, but always inside the bracket.
pub const STOP_NEWTON_ITERATIONS: u32 = 4;

/// The Stribeck exponent `−(v/v_s)²` is floored here, inside the domain of
/// [`crate::model::mathf::exp`] (`e^−80 ≈ 2e-35`, zero next to `F_s − F_c`).
pub const STRIBECK_EXP_FLOOR: f64 = -80.0;

/// Friction parameters as a datasheet or a bench test gives them, in SI units.
///
/// The load-independent part (`coulomb_n`, `breakaway_n`, `stribeck_velocity_m_s`) is
/// what the actuator needs to move with no load: its no-load current times `F_max` over
/// the stall current, and the force that first moves it (a push test, or the current at
/// which it starts). The load-dependent part is the screw's two efficiencies: the
/// forward one is printed in lead-screw catalogues (acme 20–40 %, ball 80–90 %), and the
/// back-drive one follows from the same screw (see [`LeadScrew`]) or from the
/// datasheet's "self-locking" (any `η_b ≤ 0`) and a test of the motor force needed to
/// lower a known load (`F_s − η_b W`). Efficiencies rather than a lead angle and a
/// friction coefficient because they are what is printed and what can be measured on
/// the assembled actuator, and they stay meaningful when the gearbox adds its own
/// losses; [`LeadScrew`] converts from the thread's geometry where that is what is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionParams {
    /// Coulomb (sliding) friction F_c (N).
    pub coulomb_n: f64,
    /// Static (breakaway) friction F_s ≥ F_c (N).
    pub breakaway_n: f64,
    /// Stribeck velocity v_s > 0 (m/s).
    pub stribeck_velocity_m_s: f64,
    /// Forward efficiency η_f of the screw, in (0, 1].
    pub forward_efficiency: f64,
    /// Back-drive efficiency η_b ≤ η_f; η_b ≤ 0 is a self-locking screw.
    pub backdrive_efficiency: f64,
}

/// Why a [`FrictionParams`] is not physical.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FrictionError {
    #[error("Coulomb friction must be finite and ≥ 0 N, got {0}")]
    Coulomb(f64),
    #[error("breakaway friction must be finite and ≥ the Coulomb friction {coulomb} N, got {breakaway}")]
    Breakaway { breakaway: f64, coulomb: f64 },
    #[error("Stribeck velocity must be finite and > 0 m/s, got {0}")]
    Stribeck(f64),
    #[error("forward efficiency must be in (0, 1], got {0}")]
    Forward(f64),
    #[error("back-drive efficiency must be finite and ≤ the forward efficiency {forward}, got {backdrive}")]
    Backdrive { backdrive: f64, forward: f64 },
    /// No sliding screw with a lead angle in the documented range has both efficiencies.
    #[error("{}", .0.words("η_f", "η_b"))]
    Inconsistent(InconsistentPair),
}

impl FrictionParams {
    /// No friction and an ideal screw: the frictionless plant.
    pub const fn none() -> Self {
        FrictionParams {
            coulomb_n: 0.0,
            breakaway_n: 0.0,
            // any positive value: it multiplies F_s − F_c = 0
            stribeck_velocity_m_s: 1.0,
            forward_efficiency: 1.0,
            backdrive_efficiency: 1.0,
        }
    }

    /// Typical values for a small 12 V acme-screw linear actuator of about 150 N at full
    /// duty, as assumptions (ranges in `docs/model.md`): F_c = 6 N and F_s = 9 N (4 % and
    /// 6 % of the full-duty force), v_s = 2 mm/s, and the efficiencies of
    /// [`LeadScrew::typical_acme`] (2 mm lead on a 7 mm mean diameter, μ = 0.15):
    /// η_f ≈ 0.37, η_b ≈ −0.64, self-locking.
    pub fn typical_acme_12v() -> Self {
        let screw = LeadScrew::typical_acme();
        FrictionParams {
            coulomb_n: 6.0,
            breakaway_n: 9.0,
            stribeck_velocity_m_s: 2e-3,
            forward_efficiency: screw.forward_efficiency(),
            backdrive_efficiency: screw.backdrive_efficiency(),
        }
    }

    /// Checks that the parameters describe a physical actuator: the checks of
    /// [`FrictionParams::validate_forces`], and efficiencies that some sliding screw
    /// with a lead angle in its documented range
    /// ([`crate::model::ranges::lead_angle_range_rad`]) has ([`screw_angles`]; the
    /// ideal screw, 1 and 1, is accepted).
    pub fn validate(&self) -> Result<(), FrictionError> {
        self.validate_forces()?;
        screw_angles(
            self.forward_efficiency,
            self.backdrive_efficiency,
            crate::model::ranges::lead_angle_range_rad(),
        )
        .map_err(FrictionError::Inconsistent)?;
        Ok(())
    }

    /// Checks each parameter on its own: forces ≥ 0, F_s ≥ F_c, v_s > 0, η_f in (0, 1]
    /// and η_b ≤ η_f — what efficiencies derived from a [`ScrewThread`] need (they are
    /// consistent by construction).
    pub fn validate_forces(&self) -> Result<(), FrictionError> {
        let fin = |x: f64| x.is_finite();
        if !(fin(self.coulomb_n) && self.coulomb_n >= 0.0) {
            return Err(FrictionError::Coulomb(self.coulomb_n));
        }
        if !(fin(self.breakaway_n) && self.breakaway_n >= self.coulomb_n) {
            return Err(FrictionError::Breakaway {
                breakaway: self.breakaway_n,
                coulomb: self.coulomb_n,
            });
        }
        if !(fin(self.stribeck_velocity_m_s) && self.stribeck_velocity_m_s > 0.0) {
            return Err(FrictionError::Stribeck(self.stribeck_velocity_m_s));
        }
        if !(self.forward_efficiency > 0.0 && self.forward_efficiency <= 1.0) {
            return Err(FrictionError::Forward(self.forward_efficiency));
        }
        if !(fin(self.backdrive_efficiency) && self.backdrive_efficiency <= self.forward_efficiency) {
            return Err(FrictionError::Backdrive {
                backdrive: self.backdrive_efficiency,
                forward: self.forward_efficiency,
            });
        }
        Ok(())
    }

    /// The load alone cannot move the leg: η_b ≤ 0.
    pub fn self_locking(&self) -> bool {
        self.backdrive_efficiency <= 0.0
    }

    /// Load-dependent loss per newton of load while the motor drives, `1/η_f − 1`.
    pub fn drive_coefficient(&self) -> f64 {
        1.0 / self.forward_efficiency - 1.0
    }

    /// Load-dependent loss per newton of load while the load drives, `1 − η_b`.
    pub fn backdrive_coefficient(&self) -> f64 {
        1.0 - self.backdrive_efficiency
    }

    /// The load-independent friction at speed `v`, `F_c + (F_s − F_c) exp(−(v/v_s)²)`.
    pub fn stribeck(&self, v: f64) -> f64 {
        let u = v / self.stribeck_velocity_m_s;
        self.coulomb_n + (self.breakaway_n - self.coulomb_n) * (-(u * u)).exp()
    }

    /// The largest friction force the plant can produce while the leg's velocity stays in
    /// `[v_lo, v_hi]` (m/s) and the axial load on the screw within `±load_max_n`:
    ///
    /// ```text
    /// F₀(v*) + max(c_d, c_b) load_max,     v* = the v in [v_lo, v_hi] nearest zero.
    /// ```
    ///
    /// Sliding friction is `F₀(|v|) + c |F_L|` with `F₀` largest at the smallest speed and
    /// both branches `c` reachable at either sign of `v`; at rest (when the range holds
    /// zero) the static friction balances the applied force up to `F_s + c |F_L|`, the
    /// same bound. This is the friction's share of the bound on `|p̃|` that the
    /// controllers' nominal model leaves out.
    pub fn max_force(&self, v_lo: f64, v_hi: f64, load_max_n: f64) -> f64 {
        assert!(v_lo <= v_hi, "empty velocity range [{v_lo}, {v_hi}]");
        let v_star = if v_lo <= 0.0 && v_hi >= 0.0 {
            0.0
        } else {
            v_lo.abs().min(v_hi.abs())
        };
        let c = self.drive_coefficient().max(self.backdrive_coefficient());
        self.stribeck(v_star) + c * load_max_n.abs()
    }
}

/// A sliding lead screw (acme or trapezoidal), as a catalogue describes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LeadScrew {
    /// Advance per turn L (m).
    pub lead_m: f64,
    /// Mean (pitch) diameter d_m (m).
    pub mean_diameter_m: f64,
    /// Effective thread friction coefficient μ = tan φ (for an acme thread the flank
    /// coefficient divided by cos 14.5°).
    pub friction_coefficient: f64,
}

impl LeadScrew {
    /// A small actuator's screw (an assumption): 2 mm lead on a 7 mm mean diameter
    /// (λ ≈ 5.2°), μ = 0.15 (lubricated steel on bronze or acetal, thread angle
    /// included).
    pub const fn typical_acme() -> Self {
        LeadScrew {
            lead_m: 2e-3,
            mean_diameter_m: 7e-3,
            friction_coefficient: 0.15,
        }
    }

    /// The screw with this lead and diameter whose forward efficiency is `eta_f`, the
    /// figure catalogues print: `tan(λ + φ) = tan λ / η_f`.
    pub fn from_forward_efficiency(lead_m: f64, mean_diameter_m: f64, eta_f: f64) -> Self {
        let lam = (lead_m / (std::f64::consts::PI * mean_diameter_m)).atan();
        let phi = (lam.tan() / eta_f).atan() - lam;
        LeadScrew {
            lead_m,
            mean_diameter_m,
            friction_coefficient: phi.tan(),
        }
    }

    /// tan λ = L / (π d_m).
    pub fn tan_lead_angle(&self) -> f64 {
        self.lead_m / (std::f64::consts::PI * self.mean_diameter_m)
    }

    /// η_f = tan λ / tan(λ + φ).
    pub fn forward_efficiency(&self) -> f64 {
        let t = self.tan_lead_angle();
        let mu = self.friction_coefficient;
        // tan(λ + φ) = (tan λ + μ) / (1 − μ tan λ)
        t * (1.0 - mu * t) / (t + mu)
    }

    /// η_b = tan(λ − φ) / tan λ.
    pub fn backdrive_efficiency(&self) -> f64 {
        let t = self.tan_lead_angle();
        let mu = self.friction_coefficient;
        // tan(λ − φ) = (tan λ − μ) / (1 + μ tan λ)
        (t - mu) / ((1.0 + mu * t) * t)
    }

    /// The load cannot turn the screw: μ ≥ tan λ.
    pub fn self_locking(&self) -> bool {
        self.friction_coefficient >= self.tan_lead_angle()
    }
}

impl LeadScrew {
    /// The screw of a thread as a data sheet gives it ([`ScrewThread`]): its effective
    /// friction coefficient `μ / cos α_n`.
    pub fn from_thread(thread: &ScrewThread) -> Self {
        LeadScrew {
            lead_m: thread.lead_m,
            mean_diameter_m: thread.mean_diameter_m,
            friction_coefficient: thread.effective_friction_coefficient(),
        }
    }

    /// The lead angle λ (rad).
    pub fn lead_angle_rad(&self) -> f64 {
        self.tan_lead_angle().atan()
    }

    /// The friction angle φ = atan μ (rad).
    pub fn friction_angle_rad(&self) -> f64 {
        self.friction_coefficient.atan()
    }
}

/// A lead screw's thread as a data sheet gives it: the lead, the mean (pitch)
/// diameter, the flank friction coefficient and the flank half-angle.
///
/// The force balance on the nut with the flank inclined (Shigley's power-screw
/// relations) uses the flank angle measured in the plane normal to the thread,
/// `tan α_n = tan α cos λ`; the normal force on the flank is `1/cos α_n` times that of a
/// square thread, so the thread behaves as a square one of friction coefficient
/// `μ' = μ / cos α_n` (the effective friction angle `φ' = atan μ'`):
///
/// ```text
/// raising (the screw drives)  η_f = tan λ (cos α_n − μ tan λ) / (cos α_n tan λ + μ) = tan λ / tan(λ + φ'),
/// lowering (the load drives)  η_b = (cos α_n tan λ − μ) / (tan λ (cos α_n + μ tan λ)) = tan(λ − φ') / tan λ,
/// ```
///
/// self-locking (`η_b ≤ 0`) exactly when `φ' ≥ λ`, and no torque raises the load once
/// `λ + φ' ≥ 90°` (refused by [`ScrewThread::validate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScrewThread {
    /// Advance per turn L (m).
    pub lead_m: f64,
    /// Mean (pitch) diameter d_m (m).
    pub mean_diameter_m: f64,
    /// Flank friction coefficient μ (lubricated steel on bronze about 0.1).
    pub flank_friction_coefficient: f64,
    /// Flank half-angle α (rad): 14.5° acme, 15° metric trapezoidal, 0 square.
    pub thread_half_angle_rad: f64,
}

/// Why a [`ScrewThread`] cannot exist.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ScrewError {
    #[error("the lead must be finite and > 0, got {0} m")]
    Lead(f64),
    #[error("the mean diameter must be finite and > 0, got {0} m")]
    Diameter(f64),
    #[error("the flank friction coefficient must be finite and ≥ 0, got {0}")]
    Friction(f64),
    #[error("the flank half-angle must be in [0°, 45°), got {0}°")]
    HalfAngle(f64),
    #[error("the lead angle {lead_deg:.3}° plus the effective friction angle {friction_deg:.3}° is not below 90°: no torque on the screw could raise a load")]
    Jammed { lead_deg: f64, friction_deg: f64 },
}

impl ScrewThread {
    /// The thread of lead `lead_m` whose lead angle is `lead_angle_rad`: mean diameter
    /// `L / (π tan λ)`.
    pub fn from_lead_angle(lead_m: f64, lead_angle_rad: f64, flank_mu: f64, half_angle_rad: f64) -> Self {
        ScrewThread {
            lead_m,
            mean_diameter_m: lead_m / (std::f64::consts::PI * lead_angle_rad.tan()),
            flank_friction_coefficient: flank_mu,
            thread_half_angle_rad: half_angle_rad,
        }
    }

    /// tan λ = L / (π d_m).
    pub fn tan_lead_angle(&self) -> f64 {
        self.lead_m / (std::f64::consts::PI * self.mean_diameter_m)
    }

    /// The lead angle λ (rad).
    pub fn lead_angle_rad(&self) -> f64 {
        self.tan_lead_angle().atan()
    }

    /// cos α_n, the flank angle in the plane normal to the thread: `tan α_n = tan α cos λ`.
    pub fn cos_normal_flank_angle(&self) -> f64 {
        let lam = self.lead_angle_rad();
        let tn = self.thread_half_angle_rad.tan() * lam.cos();
        1.0 / (1.0 + tn * tn).sqrt()
    }

    /// The effective (square-thread) friction coefficient μ' = μ / cos α_n.
    pub fn effective_friction_coefficient(&self) -> f64 {
        self.flank_friction_coefficient / self.cos_normal_flank_angle()
    }

    /// The effective friction angle φ' = atan(μ / cos α_n) (rad).
    pub fn effective_friction_angle_rad(&self) -> f64 {
        self.effective_friction_coefficient().atan()
    }

    /// η_f = tan λ (cos α_n − μ tan λ) / (cos α_n tan λ + μ).
    pub fn forward_efficiency(&self) -> f64 {
        let (t, c, mu) = (
            self.tan_lead_angle(),
            self.cos_normal_flank_angle(),
            self.flank_friction_coefficient,
        );
        t * (c - mu * t) / (c * t + mu)
    }

    /// η_b = (cos α_n tan λ − μ) / (tan λ (cos α_n + μ tan λ)).
    pub fn backdrive_efficiency(&self) -> f64 {
        let (t, c, mu) = (
            self.tan_lead_angle(),
            self.cos_normal_flank_angle(),
            self.flank_friction_coefficient,
        );
        (c * t - mu) / (t * (c + mu * t))
    }

    /// The load cannot turn the screw: φ' ≥ λ, i.e. μ ≥ cos α_n tan λ.
    pub fn self_locking(&self) -> bool {
        self.flank_friction_coefficient >= self.cos_normal_flank_angle() * self.tan_lead_angle()
    }

    /// Checks that the thread can exist: positive lead and diameter, μ ≥ 0, a flank
    /// half-angle in [0°, 45°), and λ + φ' < 90°.
    pub fn validate(&self) -> Result<(), ScrewError> {
        let fin = |x: f64| x.is_finite();
        if !(fin(self.lead_m) && self.lead_m > 0.0) {
            return Err(ScrewError::Lead(self.lead_m));
        }
        if !(fin(self.mean_diameter_m) && self.mean_diameter_m > 0.0) {
            return Err(ScrewError::Diameter(self.mean_diameter_m));
        }
        if !(fin(self.flank_friction_coefficient) && self.flank_friction_coefficient >= 0.0) {
            return Err(ScrewError::Friction(self.flank_friction_coefficient));
        }
        let a = self.thread_half_angle_rad;
        if !(fin(a) && (0.0..std::f64::consts::FRAC_PI_4).contains(&a)) {
            return Err(ScrewError::HalfAngle(a.to_degrees()));
        }
        let (lam, phi) = (self.lead_angle_rad(), self.effective_friction_angle_rad());
        if lam + phi >= std::f64::consts::FRAC_PI_2 {
            return Err(ScrewError::Jammed {
                lead_deg: lam.to_degrees(),
                friction_deg: phi.to_degrees(),
            });
        }
        Ok(())
    }

    /// The friction parameters with this screw's efficiencies and the given
    /// load-independent friction.
    pub fn friction_params(
        &self,
        coulomb_n: f64,
        breakaway_n: f64,
        stribeck_velocity_m_s: f64,
    ) -> FrictionParams {
        FrictionParams {
            coulomb_n,
            breakaway_n,
            stribeck_velocity_m_s,
            forward_efficiency: self.forward_efficiency(),
            backdrive_efficiency: self.backdrive_efficiency(),
        }
    }
}

/// The forward efficiency of the sliding screw of lead angle `lead_angle_rad` whose
/// back-drive efficiency is `eta_b`: its friction angle is `φ = λ − atan(η_b tan λ)`, and
/// `η_f = tan λ / tan(λ + φ)`. `None` where `λ + φ ≥ 90°` (no such screw raises a load).
pub fn forward_efficiency_at(lead_angle_rad: f64, eta_b: f64) -> Option<f64> {
    let lam = lead_angle_rad;
    let sum = 2.0 * lam - (eta_b * lam.tan()).atan();
    (sum < std::f64::consts::FRAC_PI_2).then(|| lam.tan() / sum.tan())
}

/// The back-drive efficiency of the sliding screw of lead angle `lead_angle_rad` whose
/// forward efficiency is `eta_f` in (0, 1]: its friction angle is
/// `φ = atan(tan λ / η_f) − λ`, and `η_b = tan(λ − φ) / tan λ`.
pub fn backdrive_efficiency_at(lead_angle_rad: f64, eta_f: f64) -> f64 {
    let lam = lead_angle_rad;
    let phi = (lam.tan() / eta_f).atan() - lam;
    (lam - phi).tan() / lam.tan()
}

/// The smallest and largest efficiencies of the sliding screws with a lead angle in
/// `lead_angle_rad` and an (effective) friction angle in `friction_angle_rad`:
/// `([η_f lo, hi], [η_b lo, hi])`. Both efficiencies fall as φ grows; along λ each has
/// one maximum, η_f at λ = 45° − φ/2 and η_b at λ = 45° + φ/2, so the minima lie at
/// the rectangle's corners of largest φ and the maxima at its smallest φ, at the lead
/// angle nearest the maximum.
pub fn efficiency_bounds(lead_angle_rad: [f64; 2], friction_angle_rad: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let [l0, l1] = lead_angle_rad;
    let [p0, p1] = friction_angle_rad;
    let ef = |l: f64, p: f64| l.tan() / (l + p).tan();
    let eb = |l: f64, p: f64| (l - p).tan() / l.tan();
    let q = std::f64::consts::FRAC_PI_4;
    let f_best = (q - p0 / 2.0).clamp(l0, l1);
    let b_best = (q + p0 / 2.0).clamp(l0, l1);
    (
        [ef(l0, p1).min(ef(l1, p1)), ef(f_best, p0)],
        [eb(l0, p1).min(eb(l1, p1)), eb(b_best, p0)],
    )
}

/// A pair of efficiencies that no sliding screw with a lead angle in the range has,
/// with the nearest consistent alternatives.
#[derive(Clone, Debug, PartialEq)]
pub struct InconsistentPair {
    pub forward: f64,
    pub backdrive: f64,
    /// The lead-angle range searched (rad).
    pub lead_angle_rad: [f64; 2],
    /// The forward efficiencies of the screws with the given back-drive efficiency and a
    /// lead angle in the range, lowest first (0 where a screw of the range would jam).
    pub forward_for_backdrive: [f64; 2],
    /// The back-drive efficiencies of the screws with the given forward efficiency and a
    /// lead angle in the range, lowest first.
    pub backdrive_for_forward: [f64; 2],
}

impl InconsistentPair {
    /// What is wrong and what would be consistent, naming the efficiencies `forward`
    /// and `backdrive` (symbols or study keys).
    pub fn words(&self, forward: &str, backdrive: &str) -> String {
        let [lo, hi] = self.lead_angle_rad.map(|a| round3(a.to_degrees()));
        let [f_lo, f_hi] = self.forward_for_backdrive;
        let [b_lo, b_hi] = self.backdrive_for_forward;
        format!(
            "{forward} = {} with {backdrive} = {}: no sliding screw with a lead angle of {lo}–{hi}° has both \
             (for small lead angles {forward} ≈ 1/(2 − {backdrive}), and a self-locking screw, {backdrive} ≤ 0, has {forward} < 0.5); \
             a screw with {backdrive} = {} has {forward} between {} and {}; with {forward} = {}, {backdrive} is between {} and {}",
            self.forward,
            self.backdrive,
            self.backdrive,
            round3(f_lo),
            round3(f_hi),
            self.forward,
            round3(b_lo),
            round3(b_hi),
        )
    }
}

/// `x` to three decimals, for messages.
fn round3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

/// The lead angle λ and the (effective) friction angle φ of the sliding screw whose
/// forward and back-drive efficiencies are `eta_f` and `eta_b`, with λ in
/// `lead_angle_rad`; the ideal screw (1, 1) is frictionless at any lead angle and gives
/// `(NaN, 0)`.
///
/// The two relations `η_f = tan λ / tan(λ + φ)` and `η_b = tan(λ − φ) / tan λ` fix both
/// angles: eliminating φ, `η_f(λ) = tan λ / tan(2λ − atan(η_b tan λ))`, which falls
/// from `1/(2 − η_b)` at λ → 0 as λ grows ([`forward_efficiency_at`]); λ is found by
/// bisection on the range, to rounding.
pub fn screw_angles(
    eta_f: f64,
    eta_b: f64,
    lead_angle_rad: [f64; 2],
) -> Result<(f64, f64), InconsistentPair> {
    if eta_f == 1.0 && eta_b == 1.0 {
        return Ok((f64::NAN, 0.0));
    }
    let [lo, hi] = lead_angle_rad;
    let ef = |lam: f64| forward_efficiency_at(lam, eta_b).unwrap_or(0.0);
    let refuse = || {
        let eb = |lam: f64| backdrive_efficiency_at(lam, eta_f);
        let (f_lo, f_hi) = (ef(hi), ef(lo));
        let (b_lo, b_hi) = (eb(lo), eb(hi));
        InconsistentPair {
            forward: eta_f,
            backdrive: eta_b,
            lead_angle_rad,
            forward_for_backdrive: [f_lo.min(f_hi), f_lo.max(f_hi)],
            backdrive_for_forward: [b_lo.min(b_hi), b_lo.max(b_hi)],
        }
    };
    let ok = eta_f.is_finite() && eta_b.is_finite() && eta_f > 0.0 && eta_f <= 1.0 && eta_b <= eta_f;
    // η_f(λ) falls with λ: the pair is consistent when η_f lies between its values at
    // the range's ends (to rounding: a screw at an end of the range gives its pair back)
    let slack = |x: f64| x + 1e-12 * x.abs();
    if !(ok && ef(hi) <= slack(eta_f) && eta_f <= slack(ef(lo))) {
        return Err(refuse());
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        if ef(m) > eta_f {
            a = m;
        } else {
            b = m;
        }
    }
    let lam = 0.5 * (a + b);
    let phi = lam - (eta_b * lam.tan()).atan();
    Ok((lam, phi))
}

/// The friction in the simulation's precision, as the kernels use it.
///
/// The coefficients are computed once in `f64` from [`FrictionParams`] and rounded,
/// so every backend uses the same numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Friction<T> {
    /// Coulomb friction F_c (N).
    pub f_c: T,
    /// Stribeck excess F_s − F_c (N).
    pub f_sc: T,
    /// 1 / v_s (s/m).
    pub inv_vs: T,
    /// Loss per newton of load while the motor drives, 1/η_f − 1.
    pub c_drive: T,
    /// Loss per newton of load while the load drives, 1 − η_b.
    pub c_back: T,
}

impl<T: Real> Friction<T> {
    /// From validated parameters.
    pub fn new(p: &FrictionParams) -> Self {
        Friction {
            f_c: T::c(p.coulomb_n),
            f_sc: T::c(p.breakaway_n - p.coulomb_n),
            inv_vs: T::c(1.0 / p.stribeck_velocity_m_s),
            c_drive: T::c(p.drive_coefficient()),
            c_back: T::c(p.backdrive_coefficient()),
        }
    }

    /// No friction: [`crate::model::plant::advance_with_friction`] is then the
    /// frictionless [`crate::model::plant::advance`].
    pub fn none() -> Self {
        Friction::new(&FrictionParams::none())
    }

    /// All friction coefficients zero.
    #[inline(always)]
    pub fn is_none(&self) -> bool {
        let z = T::zero();
        (self.f_c == z) & (self.f_sc == z) & (self.c_drive == z) & (self.c_back == z)
    }

    /// The load-independent friction at speed `v`, `F_c + (F_s − F_c) exp(−(v/v_s)²)`.
    #[inline(always)]
    pub fn stribeck(&self, v: T) -> T {
        let u = v * self.inv_vs;
        self.f_c + self.f_sc * (-(u * u)).max(T::c(STRIBECK_EXP_FLOOR)).exp_k()
    }

    /// Loss per newton of the thread load `fl` for motion in the direction `s` (±1):
    /// `1 − η_b` when the load pushes along the motion, `1/η_f − 1` otherwise.
    #[inline(always)]
    pub fn load_coefficient(&self, s: T, fl: T) -> T {
        if s * fl > T::zero() {
            self.c_back
        } else {
            self.c_drive
        }
    }

    /// The friction force (N, signed, opposing motion in the direction `s`) on a leg
    /// sliding at `v` in the direction `s` (±1) under the thread load `fl`.
    #[inline(always)]
    pub fn sliding(&self, s: T, v: T, fl: T) -> T {
        s * (self.stribeck(v) + self.load_coefficient(s, fl) * fl.abs())
    }

    /// The static capacity (N) against motion in the direction `s` (±1) under the thread
    /// load `fl`: `F_s + c |F_L|`, the sliding friction at `v → 0` (`x · 1 = x`, so the
    /// two agree to the bit).
    #[inline(always)]
    pub fn static_capacity(&self, s: T, fl: T) -> T {
        self.f_c + self.f_sc + self.load_coefficient(s, fl) * fl.abs()
    }

    /// How far the force `fa` that would move a resting leg in the direction `s` exceeds
    /// the static capacity: the leg breaks away when this is positive.
    #[inline(always)]
    pub fn breakaway_margin(&self, s: T, fa: T, fl: T) -> T {
        s * fa - self.static_capacity(s, fl)
    }
}

/// Lanes' [`Friction`] side by side (structure of arrays), as the kernels keep it so
/// that a loop over lanes reads each parameter as a vector.
#[derive(Clone, Copy, Debug)]
pub struct FrictionLanes<T, const W: usize> {
    pub f_c: [T; W],
    pub f_sc: [T; W],
    pub inv_vs: [T; W],
    pub c_drive: [T; W],
    pub c_back: [T; W],
}

impl<T: Real, const W: usize> FrictionLanes<T, W> {
    /// Lane `j` holds `each(j)`.
    pub fn from_fn(each: impl Fn(usize) -> Friction<T>) -> Self {
        let all: [Friction<T>; W] = std::array::from_fn(each);
        FrictionLanes {
            f_c: all.map(|f| f.f_c),
            f_sc: all.map(|f| f.f_sc),
            inv_vs: all.map(|f| f.inv_vs),
            c_drive: all.map(|f| f.c_drive),
            c_back: all.map(|f| f.c_back),
        }
    }

    /// Lane `j`'s friction.
    #[inline(always)]
    pub fn at(&self, j: usize) -> Friction<T> {
        Friction {
            f_c: self.f_c[j],
            f_sc: self.f_sc[j],
            inv_vs: self.inv_vs[j],
            c_drive: self.c_drive[j],
            c_back: self.c_back[j],
        }
    }

    /// Sets lane `j`'s friction.
    #[inline(always)]
    pub fn set(&mut self, j: usize, fr: &Friction<T>) {
        self.f_c[j] = fr.f_c;
        self.f_sc[j] = fr.f_sc;
        self.inv_vs[j] = fr.inv_vs;
        self.c_drive[j] = fr.c_drive;
        self.c_back[j] = fr.c_back;
    }
}

/// The load at the fraction `u` of a substep, on the quadratic through the stage values
/// `l0`, `lm`, `l1`: `l0 + u (c1 + u c2)` with `c1 = 4 lm − 3 l0 − l1`,
/// `c2 = 2 (l0 + l1) − 4 lm` (the caller computes `c1`, `c2` once per substep, from the
/// differences `d1 = lm − l0`, `d2 = l1 − lm` as `c1 = 3 d1 − d2`, `c2 = 2 (d2 − d1)`:
/// every sum then has two operands, so a shader compiler that reorders longer sums
/// (Mesa's does, by its own ranking of the operands) computes the same numbers).
#[inline(always)]
pub fn interp<T: Real>(l0: T, c1: T, c2: T, u: T) -> T {
    l0 + u * (c1 + u * c2)
}

/// The coefficients `(c1, c2)` of [`interp`]'s quadratic through the stage values `l0`,
/// `lm`, `l1` at a substep's start, middle and end.
#[inline(always)]
pub fn quadratic<T: Real>(l0: T, lm: T, l1: T) -> (T, T) {
    let d1 = lm - l0;
    let d2 = l1 - lm;
    (T::c(3.0) * d1 - d2, T::c(2.0) * (d2 - d1))
}

/// The acceleration of a leg sliding in the direction `s` under the motor force `fm`
/// and the rod-side load `l` (before the spring).
#[inline(always)]
pub(crate) fn slide_accel<T: Real>(a: &Actuator<T>, fr: &Friction<T>, s: T, x: T, v: T, fm: T, l: T) -> T {
    let fl = l - a.k * x;
    (fm + fl - a.b * v - fr.sliding(s, v, fl)) / a.m
}

/// One classical RK4 step of length `h` of a leg sliding in the direction `s` (the
/// friction's sign held), with the load `la`, `lmid`, `lb` at its start, middle and end.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn slide_step<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    s: T,
    x: T,
    v: T,
    fm: T,
    la: T,
    lmid: T,
    lb: T,
    h: T,
) -> (T, T) {
    let half = T::c(0.5);
    let sixth = T::c(1.0 / 6.0);
    let two = T::c(2.0);
    let k1x = v;
    let k1v = slide_accel(a, fr, s, x, v, fm, la);
    let k2x = v + half * h * k1v;
    let k2v = slide_accel(a, fr, s, x + half * h * k1x, k2x, fm, lmid);
    let k3x = v + half * h * k2v;
    let k3v = slide_accel(a, fr, s, x + half * h * k2x, k3x, fm, lmid);
    let k4x = v + h * k3v;
    let k4v = slide_accel(a, fr, s, x + h * k3x, k4x, fm, lb);
    (
        x + h * sixth * (k1x + two * k2x + two * k3x + k4x),
        v + h * sixth * (k1v + two * k2v + two * k3v + k4v),
    )
}

/// A sliding step from `(xa, va)` at the time `ta` into the substep (the fraction
/// `ua = ta/h`) to the time `t`, with the load on the substep's quadratic.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn slide_from<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    s: T,
    xa: T,
    va: T,
    fm: T,
    l0: T,
    c1: T,
    c2: T,
    ta: T,
    t: T,
    h: T,
) -> (T, T) {
    let (la, lmid, lb, dt) = loads_from(l0, c1, c2, ta, t, h);
    slide_step(a, fr, s, xa, va, fm, la, lmid, lb, dt)
}

/// The loads at the start, middle and end of the slide from `ta` to `t` on the
/// substep's quadratic, and its length: what [`slide_from`] steps on.
#[inline(always)]
pub(crate) fn loads_from<T: Real>(l0: T, c1: T, c2: T, ta: T, t: T, h: T) -> (T, T, T, T) {
    let ua = ta / h;
    let u = t / h;
    (
        interp(l0, c1, c2, ua),
        interp(l0, c1, c2, T::c(0.5) * (ua + u)),
        interp(l0, c1, c2, u),
        t - ta,
    )
}

/// Locates the stop of a leg sliding in the direction `s` from `(xa, va)` at `ta`
/// whose velocity has changed sign by the end `h` of the substep (`v1` there), and
/// returns its extension and the time there.
///
/// The stopping time is the root of the cubic Hermite interpolant of the velocity
/// through the slide's end values and slopes (`va`, `v1` and the sliding accelerations
/// at both ends, the friction's sign held), found by [`cubic_root`] on the
/// interpolant's fraction of `[ta, h]`; the extension is one RK4 step from `ta` to that time. The
/// interpolant is accurate to `O((h − ta)⁴)`, the order of the RK4 step itself, and exact
/// where the deceleration is constant (a Coulomb block), so the stop costs two
/// accelerations and one RK4 step where iterating on RK4 steps would cost one per
/// iteration.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn locate_stop<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    s: T,
    ta: T,
    xa: T,
    va: T,
    x1: T,
    v1: T,
    fm: T,
    l0: T,
    c1: T,
    c2: T,
    h: T,
) -> (T, T) {
    let tau = h - ta;
    let acc_a = slide_accel(a, fr, s, xa, va, fm, interp(l0, c1, c2, ta / h));
    let acc_1 = slide_accel(a, fr, s, x1, v1, fm, l1_of(l0, c1, c2));
    let (p1, p2, p3) = hermite_cubic(va, v1, acc_a, acc_1, tau);
    let th = cubic_root(s * va, s * v1, s * p1, s * p2, s * p3);
    let t = ta + th * tau;
    let (xt, _) = slide_from(a, fr, s, xa, va, fm, l0, c1, c2, ta, t, h);
    (xt, t)
}

/// The root in `[0, 1]` of the cubic `f(θ) = f0 + θ (q1 + θ (q2 + θ q3))` with
/// `f(0) = f0 > 0 ≥ f(1) = f1`: regula falsi for a start, then
/// [`STOP_NEWTON_ITERATIONS`] Newton steps kept inside the bracket (a step that would
/// leave it, or a slope that is not negative, bisects instead). Every step is a select,
/// not a branch. On the Hermite interpolant of a decelerating slide the start is within
/// a few percent of the root and Newton converges quadratically from there.
#[inline(always)]
pub fn cubic_root<T: Real>(f0: T, f1: T, q1: T, q2: T, q3: T) -> T {
    let mut b = cubic_start(f0, f1);
    for _ in 0..STOP_NEWTON_ITERATIONS {
        b = cubic_newton_step(b, f0, q1, q2, q3);
    }
    b.0
}

/// [`cubic_root`]'s start: `(θ, lo, hi)`, the regula falsi point in the bracket `[0, 1]`.
#[inline(always)]
pub(crate) fn cubic_start<T: Real>(f0: T, f1: T) -> (T, T, T) {
    (f0 / (f0 - f1), T::zero(), T::one())
}

/// One of [`cubic_root`]'s bracketed Newton steps on `(θ, lo, hi)`.
#[inline(always)]
pub(crate) fn cubic_newton_step<T: Real>((th, lo, hi): (T, T, T), f0: T, q1: T, q2: T, q3: T) -> (T, T, T) {
    let zero = T::zero();
    let f = f0 + th * (q1 + th * (q2 + th * q3));
    let d = q1 + th * (T::c(2.0) * q2 + T::c(3.0) * th * q3);
    let above = f > zero;
    let lo = if above { th } else { lo };
    let hi = if above { hi } else { th };
    let newton = th - f / d;
    // inclusive: a converged step that no longer moves stays put
    let inside = (d < zero) & (newton >= lo) & (newton <= hi);
    let next = if inside { newton } else { T::c(0.5) * (lo + hi) };
    (if f == zero { th } else { next }, lo, hi)
}

/// The load at the substep's end on the quadratic, `l0 + (c1 + c2)`: `l1` itself up to
/// rounding, written as [`interp`] at `u = 1` so that the end is treated like any other
/// time of the substep.
#[inline(always)]
fn l1_of<T: Real>(l0: T, c1: T, c2: T) -> T {
    interp(l0, c1, c2, T::one())
}

/// The cubic Hermite interpolant on `θ ∈ [0, 1]` of a velocity over a slide of length
/// `tau`, through the end values `v0`, `v1` and the accelerations `a0`, `a1` there (the
/// slopes per unit `θ` are `tau a0`, `tau a1`), as `v0 + θ (p1 + θ (p2 + θ p3))`:
/// returns `(p1, p2, p3)`. `tau` multiplies each coefficient once (never `tau a0 + tau
/// a1`, which a shader compiler may factor into `tau (a0 + a1)`, rounding differently).
#[inline(always)]
pub fn hermite_cubic<T: Real>(v0: T, v1: T, a0: T, a1: T, tau: T) -> (T, T, T) {
    let dv = v1 - v0;
    let p2 = T::c(3.0) * dv - tau * (T::c(2.0) * a0 + a1);
    let p3 = tau * (a0 + a1) - T::c(2.0) * dv;
    (tau * a0, p2, p3)
}

/// Locates the reversal of the thread load `F_L = l(t) − k x(t)` of a leg sliding in the
/// direction `s` from `(x0, v0)` at the substep's start, where `F_L` is `fl0` and at the
/// end `fl1` on the other side of zero: Illinois on `±F_L(t)`, `x(t)` a sliding step
/// of length `t`. Returns the state and the time at the end of the final bracket, where
/// the load has reversed.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn locate_load_reversal<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    s: T,
    x0: T,
    v0: T,
    x1: T,
    v1: T,
    fl0: T,
    fl1: T,
    fm: T,
    l0: T,
    c1: T,
    c2: T,
    h: T,
) -> (T, T, T) {
    let half = T::c(0.5);
    let zero = T::zero();
    // oriented so that the start is ≥ 0 and the end ≤ 0 (not both zero)
    let o = if fl0 > zero { T::one() } else { -T::one() };
    let (mut lo, mut flo) = (zero, o * fl0);
    let (mut hi, mut fhi, mut xhi, mut vhi) = (h, o * fl1, x1, v1);
    let mut side = 0i32;
    for _ in 0..LOCATE_ITERATIONS {
        let t = (lo * fhi - hi * flo) / (fhi - flo);
        let (xt, vt) = slide_from(a, fr, s, x0, v0, fm, l0, c1, c2, zero, t, h);
        let ft = o * (interp(l0, c1, c2, t / h) - a.k * xt);
        if ft > zero {
            lo = t;
            flo = ft;
            if side == 1 {
                fhi = fhi * half;
            }
            side = 1;
        } else {
            hi = t;
            fhi = ft;
            xhi = xt;
            vhi = vt;
            if side == -1 {
                flo = flo * half;
            }
            side = -1;
        }
    }
    (xhi, vhi, hi)
}

/// Locates the breakaway of a leg resting at `x` between `t0` (margin `m0 ≤ 0`) and the
/// substep's end `h` (margin `m1 > 0`) in the direction `s`: Illinois on the margin.
/// Returns the end of the final bracket, where the leg has broken away.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn locate_breakaway<T: Real>(
    fr: &Friction<T>,
    s: T,
    fm: T,
    kx: T,
    l0: T,
    c1: T,
    c2: T,
    t0: T,
    m0: T,
    h: T,
    m1: T,
) -> T {
    let mut b = Bracket::new(t0, m0, h, m1);
    for _ in 0..LOCATE_ITERATIONS {
        b = breakaway_step(fr, s, fm, kx, l0, c1, c2, h, b);
    }
    b.hi
}

/// The state of [`locate_breakaway`]'s Illinois iteration: the bracket `[lo, hi]` with
/// the (possibly halved) margins at its ends, `flo ≤ 0 < fhi`, and the side the last
/// trial fell on (`1`: the breakaway side, `−1`: the holding side, `0`: none yet).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bracket<T> {
    lo: T,
    flo: T,
    hi: T,
    fhi: T,
    side: i32,
}

impl<T: Real> Bracket<T> {
    #[inline(always)]
    fn new(lo: T, flo: T, hi: T, fhi: T) -> Self {
        Bracket {
            lo,
            flo,
            hi,
            fhi,
            side: 0,
        }
    }
}

/// One Illinois iteration of [`locate_breakaway`]: the margin at the regula falsi
/// point replaces the end of its sign, and the other end's margin is halved when the
/// same end was replaced twice running. Written with selects so that a loop over
/// lanes vectorises.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn breakaway_step<T: Real>(
    fr: &Friction<T>,
    s: T,
    fm: T,
    kx: T,
    l0: T,
    c1: T,
    c2: T,
    h: T,
    b: Bracket<T>,
) -> Bracket<T> {
    let half = T::c(0.5);
    let t = (b.lo * b.fhi - b.hi * b.flo) / (b.fhi - b.flo);
    let fl = interp(l0, c1, c2, t / h) - kx;
    let ft = fr.breakaway_margin(s, fm + fl, fl);
    let breaks = ft > T::zero();
    Bracket {
        lo: if breaks { b.lo } else { t },
        flo: if !breaks {
            ft
        } else if b.side == 1 {
            b.flo * half
        } else {
            b.flo
        },
        hi: if breaks { t } else { b.hi },
        fhi: if breaks {
            ft
        } else if b.side == -1 {
            b.fhi * half
        } else {
            b.fhi
        },
        side: if breaks { 1 } else { -1 },
    }
}

/// `+1` unless `y < 0`.
#[inline(always)]
fn dir<T: Real>(y: T) -> T {
    if y < T::zero() {
        -T::one()
    } else {
        T::one()
    }
}

/// One plant substep of length `h` with friction: the motor force `fm = F_max d` held,
/// the rod-side load (leg load plus disturbance, before the spring) `l0`, `lm`, `l1` at
/// the substep's start, middle and end. Stops, breakaways and reversals of the thread
/// load inside the substep are located (see the module documentation). Returns the new
/// `(x, v)`; `v == 0` is the stick state. The end-stops are the caller's, as in the
/// frictionless plant.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn substep<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    x: T,
    v: T,
    fm: T,
    l0: T,
    lm: T,
    l1: T,
    h: T,
) -> (T, T) {
    let first = if v != T::zero() {
        slide_step(a, fr, dir(v), x, v, fm, l0, lm, l1, h)
    } else {
        (x, v)
    };
    substep_after_slide(a, fr, x, v, fm, l0, lm, l1, h, first)
}

/// [`substep`] given its first sliding step: `first` is
/// `slide_step(a, fr, sgn v, x, v, fm, l0, lm, l1, h)` where `v ≠ 0` (unused where the
/// leg rests), as [`substep_without_event`] has already computed it for the lanes that
/// it then hands over with an event.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn substep_after_slide<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    x: T,
    v: T,
    fm: T,
    l0: T,
    lm: T,
    l1: T,
    h: T,
    first: (T, T),
) -> (T, T) {
    let zero = T::zero();
    let (c1, c2) = quadratic(l0, lm, l1);
    let (mut x, mut t0) = (x, zero);
    // Phase 1: sliding.
    if v != zero {
        let s = dir(v);
        let (mut xa, mut va, mut ta) = (x, v, zero);
        let (mut x1, mut v1) = first;
        // the thread load changing sign puts a corner in c |F_L|: split the step there,
        // unless the leg stops first (then the stop is located before the corner)
        let fl0 = l0 - a.k * x;
        let fl1 = l1 - a.k * x1;
        let loaded = (fr.c_drive > zero) | (fr.c_back > zero);
        if loaded & ((fl0 > zero) != (fl1 > zero)) {
            let (xr, vr, tr) = locate_load_reversal(a, fr, s, x, v, x1, v1, fl0, fl1, fm, l0, c1, c2, h);
            if s * vr > zero {
                (xa, va, ta) = (xr, vr, tr);
                (x1, v1) = slide_from(a, fr, s, xr, vr, fm, l0, c1, c2, tr, h, h);
            }
        }
        if s * v1 > zero {
            return (x1, v1);
        }
        (x, t0) = locate_stop(a, fr, s, ta, xa, va, x1, v1, fm, l0, c1, c2, h);
    }
    // Phase 2: at rest from t0.
    let kx = a.k * x;
    let fl0 = interp(l0, c1, c2, t0 / h) - kx;
    let fa0 = fm + fl0;
    let s0 = dir(fa0);
    let m0 = fr.breakaway_margin(s0, fa0, fl0);
    let (tb, s) = if m0 > zero {
        (t0, s0)
    } else {
        let fl1 = l1 - kx;
        let fa1 = fm + fl1;
        let s1 = dir(fa1);
        let m1 = fr.breakaway_margin(s1, fa1, fl1);
        if m1 <= zero {
            return (x, zero);
        }
        // the margin at t0 in the direction s1 is ≤ 0: it is m0 when s1 = s0, and
        // −|F_a| − capacity otherwise
        let m0s = fr.breakaway_margin(s1, fa0, fl0);
        (locate_breakaway(fr, s1, fm, kx, l0, c1, c2, t0, m0s, h, m1), s1)
    };
    // Slide from rest over [tb, h] (the shader reads this zero velocity from its run
    // buffer, so that its compiler cannot fold the RK4 step on a constant: see
    // shaders/friction.wgsl).
    let (x1, v1) = if tb == zero {
        slide_step(a, fr, s, x, zero, fm, l0, lm, l1, h)
    } else {
        slide_from(a, fr, s, x, zero, fm, l0, c1, c2, tb, h, h)
    };
    if s * v1 > zero {
        (x1, v1)
    } else {
        (x1, zero)
    }
}

/// Up to `W` legs' event substeps side by side (structure of arrays), the input of
/// [`substep_after_slide_lanes`]: each lane's actuator and friction, its state
/// `(x, v)`, motor force `fm`, stage loads `l0`, `lm`, `l1` and the fast path's slide
/// `(x1, v1)`. A lane that is not in use should hold a copy of one that is, so that
/// every lane computes on ordinary numbers.
#[derive(Clone, Copy, Debug)]
pub struct EventLanes<T, const W: usize> {
    pub m: [T; W],
    pub b: [T; W],
    pub k: [T; W],
    pub fr: FrictionLanes<T, W>,
    pub x: [T; W],
    pub v: [T; W],
    pub fm: [T; W],
    pub l0: [T; W],
    pub lm: [T; W],
    pub l1: [T; W],
    pub x1: [T; W],
    pub v1: [T; W],
}

impl<T: Real, const W: usize> EventLanes<T, W> {
    /// Every lane zero.
    pub fn zeroed() -> Self {
        let z = [T::zero(); W];
        EventLanes {
            m: z,
            b: z,
            k: z,
            fr: FrictionLanes::from_fn(|_| Friction::none()),
            x: z,
            v: z,
            fm: z,
            l0: z,
            lm: z,
            l1: z,
            x1: z,
            v1: z,
        }
    }

    /// Puts a leg's event substep in lane `j`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn set(
        &mut self,
        j: usize,
        a: &Actuator<T>,
        fr: &Friction<T>,
        x: T,
        v: T,
        fm: T,
        l: [T; 3],
        slid: (T, T),
    ) {
        self.m[j] = a.m;
        self.b[j] = a.b;
        self.k[j] = a.k;
        self.fr.set(j, fr);
        self.x[j] = x;
        self.v[j] = v;
        self.fm[j] = fm;
        [self.l0[j], self.lm[j], self.l1[j]] = l;
        (self.x1[j], self.v1[j]) = slid;
    }

    /// Copies lane `from` into lane `to`.
    #[inline(always)]
    pub fn copy_lane(&mut self, from: usize, to: usize) {
        for f in [
            &mut self.m,
            &mut self.b,
            &mut self.k,
            &mut self.fr.f_c,
            &mut self.fr.f_sc,
            &mut self.fr.inv_vs,
            &mut self.fr.c_drive,
            &mut self.fr.c_back,
            &mut self.x,
            &mut self.v,
            &mut self.fm,
            &mut self.l0,
            &mut self.lm,
            &mut self.l1,
            &mut self.x1,
            &mut self.v1,
        ] {
            f[to] = f[from];
        }
    }

    #[inline(always)]
    fn actuator(&self, j: usize) -> Actuator<T> {
        // the friction substeps read the motor force as `fm`, never `f_max`
        Actuator {
            m: self.m[j],
            b: self.b[j],
            k: self.k[j],
            f_max: T::zero(),
        }
    }

    #[inline(always)]
    fn friction(&self, j: usize) -> Friction<T> {
        self.fr.at(j)
    }
}

/// [`substep_after_slide`] on `W` lanes in lockstep, for the event lanes of a block:
/// every branch of the scalar code becomes a select, and each iterative part (the
/// stop's Newton steps, the breakaway's Illinois iterations) is a loop over the lanes
/// inside the loop over iterations, so that each lane loop has no branch and
/// vectorises. Returns `(x, v, handled)`: `(x, v)` is [`substep_after_slide`]'s result
/// to the bit on every lane (the same operations on the same values); `handled` is
/// false on the lanes whose thread load reverses over the slide, which take
/// [`substep_after_slide`] itself after the group (locating the reversal takes an RK4
/// step per iteration, and it is rare). The breakaway's iterations run only when a lane
/// needs them.
#[inline(always)]
pub fn substep_after_slide_lanes<T: Real, const W: usize>(
    e: &EventLanes<T, W>,
    h: T,
) -> ([T; W], [T; W], [bool; W]) {
    let zero = T::zero();
    let z = [zero; W];
    let (mut c1, mut c2, mut s) = (z, z, z);
    // every slide here runs from the substep's start: locate_stop's `h − ta`, `ta = 0`
    let tau = h - zero;
    let (mut f0, mut q1, mut q2, mut q3) = (z, z, z, z);
    let mut root = [(zero, zero, zero); W];
    let mut moving = [false; W];
    let mut handled = [false; W];
    // Phase 1, sliding: the stop's cubic (locate_stop from the substep's start).
    for j in 0..W {
        let (a, fr) = (e.actuator(j), e.friction(j));
        let (x, v, x1, v1, l0) = (e.x[j], e.v[j], e.x1[j], e.v1[j], e.l0[j]);
        (c1[j], c2[j]) = quadratic(l0, e.lm[j], e.l1[j]);
        moving[j] = v != zero;
        s[j] = dir(v);
        let fl0 = l0 - a.k * x;
        let fl1 = e.l1[j] - a.k * x1;
        let loaded = (fr.c_drive > zero) | (fr.c_back > zero);
        handled[j] = !(moving[j] & loaded & ((fl0 > zero) != (fl1 > zero)));
        let acc_a = slide_accel(&a, &fr, s[j], x, v, e.fm[j], interp(l0, c1[j], c2[j], zero / h));
        let acc_1 = slide_accel(&a, &fr, s[j], x1, v1, e.fm[j], l1_of(l0, c1[j], c2[j]));
        let (p1, p2, p3) = hermite_cubic(v, v1, acc_a, acc_1, tau);
        (f0[j], q1[j], q2[j], q3[j]) = (s[j] * v, s[j] * p1, s[j] * p2, s[j] * p3);
        root[j] = cubic_start(f0[j], s[j] * v1);
    }
    for _ in 0..STOP_NEWTON_ITERATIONS {
        for j in 0..W {
            root[j] = cubic_newton_step(root[j], f0[j], q1[j], q2[j], q3[j]);
        }
    }
    // Phase 2, at rest from t0: the static tests at t0 and at the end.
    let (mut xr, mut t0, mut kx) = (z, z, z);
    let (mut s0, mut s1, mut m0, mut m1) = (z, z, z, z);
    let mut bracket = [Bracket::new(zero, zero, zero, zero); W];
    let (mut at_once, mut holds, mut locate) = ([false; W], [false; W], [false; W]);
    for j in 0..W {
        let (a, fr) = (e.actuator(j), e.friction(j));
        let t = zero + root[j].0 * tau;
        let (xt, _) = slide_from(
            &a, &fr, s[j], e.x[j], e.v[j], e.fm[j], e.l0[j], c1[j], c2[j], zero, t, h,
        );
        (xr[j], t0[j]) = if moving[j] { (xt, t) } else { (e.x[j], zero) };
        kx[j] = a.k * xr[j];
        let fl0 = interp(e.l0[j], c1[j], c2[j], t0[j] / h) - kx[j];
        let fa0 = e.fm[j] + fl0;
        s0[j] = dir(fa0);
        m0[j] = fr.breakaway_margin(s0[j], fa0, fl0);
        let fl1 = e.l1[j] - kx[j];
        let fa1 = e.fm[j] + fl1;
        s1[j] = dir(fa1);
        m1[j] = fr.breakaway_margin(s1[j], fa1, fl1);
        let m0s = fr.breakaway_margin(s1[j], fa0, fl0);
        bracket[j] = Bracket::new(t0[j], m0s, h, m1[j]);
        // the scalar path's tests as written there (NaN takes the same side)
        at_once[j] = m0[j] > zero;
        holds[j] = m1[j] <= zero;
        locate[j] = !at_once[j] & !holds[j];
    }
    if locate.iter().any(|&l| l) {
        for _ in 0..LOCATE_ITERATIONS {
            for j in 0..W {
                let fr = e.friction(j);
                bracket[j] = breakaway_step(&fr, s1[j], e.fm[j], kx[j], e.l0[j], c1[j], c2[j], h, bracket[j]);
            }
        }
    }
    // The slide from the breakaway (at t0, or located) to the end.
    let (mut xo, mut vo) = (z, z);
    for j in 0..W {
        let (a, fr) = (e.actuator(j), e.friction(j));
        let (l0, lm, l1) = (e.l0[j], e.lm[j], e.l1[j]);
        let (tb, sd) = if at_once[j] {
            (t0[j], s0[j])
        } else {
            (bracket[j].hi, s1[j])
        };
        let hold = !at_once[j] & holds[j];
        // slide_step on the stage loads from the start, slide_from (the loads on the
        // quadratic) from a later time
        let from_start = tb == zero;
        let later = loads_from(l0, c1[j], c2[j], tb, h, h);
        let (la, lmid, lb, step) = if from_start { (l0, lm, l1, h) } else { later };
        let (xb, vb) = slide_step(&a, &fr, sd, xr[j], zero, e.fm[j], la, lmid, lb, step);
        let slides_on = moving[j] & (s[j] * e.v1[j] > zero);
        xo[j] = if slides_on {
            e.x1[j]
        } else if hold {
            xr[j]
        } else {
            xb
        };
        vo[j] = if slides_on {
            e.v1[j]
        } else if hold {
            zero
        } else if sd * vb > zero {
            vb
        } else {
            zero
        };
    }
    for j in (0..W).filter(|&j| !handled[j]) {
        (xo[j], vo[j]) = substep_after_slide(
            &e.actuator(j),
            &e.friction(j),
            e.x[j],
            e.v[j],
            e.fm[j],
            e.l0[j],
            e.lm[j],
            e.l1[j],
            h,
            (e.x1[j], e.v1[j]),
        );
    }
    (xo, vo, handled)
}

/// [`substep`] for the substeps without an event, written without branches so that a
/// loop over lanes vectorises: returns `(x, v, event, ..)`, and where `event` is false
/// `(x, v)` is [`substep`]'s result to the bit (the same operations on the same values;
/// the branches become selects). `event` is true where [`substep`] would locate
/// something: a sliding leg whose velocity changes sign or whose thread load reverses
/// over the step, or a resting leg that breaks away after the substep's start. Those
/// lanes then take [`substep`] itself, or [`substep_after_slide`] with the returned
/// slide (the fourth and fifth values: the one RK4 step taken here, which is
/// [`substep`]'s first where the leg slides).
///
/// The cases without an event: a sliding leg that keeps its direction (one RK4 step),
/// a resting leg that holds at the start and the end (it stays put), and a resting leg
/// that breaks away at the start (one RK4 step from rest, at rest again if its
/// velocity ends reversed).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn substep_without_event<T: Real>(
    a: &Actuator<T>,
    fr: &Friction<T>,
    x: T,
    v: T,
    fm: T,
    l0: T,
    lm: T,
    l1: T,
    h: T,
) -> (T, T, bool, T, T) {
    let zero = T::zero();
    let (c1, c2) = quadratic(l0, lm, l1);
    let moving = v != zero;
    // at rest from the substep's start: the static test there and at the end
    let kx = a.k * x;
    let fl0r = interp(l0, c1, c2, zero / h) - kx;
    let fa0 = fm + fl0r;
    let s0 = dir(fa0);
    let m0 = fr.breakaway_margin(s0, fa0, fl0r);
    let fl1r = l1 - kx;
    let fa1 = fm + fl1r;
    let s1 = dir(fa1);
    let m1 = fr.breakaway_margin(s1, fa1, fl1r);
    // one RK4 step: sliding on, or from rest after a breakaway at the start
    let s = if moving { dir(v) } else { s0 };
    let va = if moving { v } else { zero };
    let (x1, v1) = slide_step(a, fr, s, x, va, fm, l0, lm, l1, h);
    let keeps = s * v1 > zero;
    // sliding: the thread load's sign over the step
    let fl0 = l0 - a.k * x;
    let fl1 = l1 - a.k * x1;
    let loaded = (fr.c_drive > zero) | (fr.c_back > zero);
    let reversal = loaded & ((fl0 > zero) != (fl1 > zero));
    let breaks = m0 > zero;
    let event = if moving {
        reversal | !keeps
    } else {
        !breaks & (m1 > zero)
    };
    let held = !moving & !breaks;
    let xo = if held { x } else { x1 };
    let vo = if held | !keeps { zero } else { v1 };
    (xo, vo, event, x1, v1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::plant::{advance, advance_with_friction, Disturbance, LegState};
    use crate::model::rng::{hash4, uniform};

    const DT: f64 = 1e-3;

    /// A leg, its friction and its inputs; the duty is a function of the period index.
    #[derive(Clone, Copy)]
    struct Scenario {
        act: Actuator<f64>,
        fr: FrictionParams,
        x0: f64,
        v0: f64,
        load: f64,
        amp: f64,
        omega: f64,
        phase: f64,
        stroke: f64,
        periods: usize,
        duty: fn(usize) -> f64,
    }

    fn act_t<T: Real>(a: &Actuator<f64>) -> Actuator<T> {
        Actuator {
            m: T::c(a.m),
            b: T::c(a.b),
            k: T::c(a.k),
            f_max: T::c(a.f_max),
        }
    }

    /// `(x, v, contacts)` at the end of every period.
    fn simulate<T: Real>(sc: &Scenario, n_sub: u32) -> Vec<(f64, f64, u32)> {
        let a = act_t::<T>(&sc.act);
        let fr = Friction::<T>::new(&sc.fr);
        let d = Disturbance::<T>::new(sc.amp, sc.omega, sc.phase, DT / n_sub as f64 / 2.0);
        let mut st = LegState {
            x: T::c(sc.x0),
            v: T::c(sc.v0),
            in_contact: false,
        };
        let mut contacts = 0;
        (0..sc.periods)
            .map(|k| {
                contacts += advance_with_friction(
                    &a,
                    &fr,
                    &mut st,
                    T::c((sc.duty)(k)),
                    T::c(sc.load),
                    &d,
                    T::c(k as f64 * DT),
                    T::c(DT),
                    n_sub,
                    T::c(sc.stroke),
                );
                (st.x.f64(), st.v.f64(), contacts)
            })
            .collect()
    }

    /// Pure Coulomb friction (F_s = F_c), an ideal screw.
    fn coulomb(f_c: f64) -> FrictionParams {
        FrictionParams {
            coulomb_n: f_c,
            breakaway_n: f_c,
            ..FrictionParams::none()
        }
    }

    fn block(m: f64, b: f64) -> Actuator<f64> {
        Actuator {
            m,
            b,
            k: 0.0,
            f_max: 100.0,
        }
    }

    /// The study's actuator: 40 kg reflected, 1500 N·s/m, no spring, 150 N.
    fn leg() -> Actuator<f64> {
        Actuator {
            m: 40.0,
            b: 1500.0,
            k: 0.0,
            f_max: 150.0,
        }
    }

    fn base(act: Actuator<f64>, fr: FrictionParams) -> Scenario {
        Scenario {
            act,
            fr,
            x0: 0.1,
            v0: 0.0,
            load: 0.0,
            amp: 0.0,
            omega: 0.0,
            phase: 0.0,
            stroke: 0.2,
            periods: 1000,
            duty: |_| 0.0,
        }
    }

    #[test]
    fn none_is_bit_identical_to_the_frictionless_plant() {
        fn check<T: Real>(case: u32) {
            let r = |stream: u32| uniform::<f64>(hash4(17, case, stream, 0));
            let a = Actuator {
                m: T::c(1.0 + 59.0 * r(0)),
                b: T::c(3000.0 * r(1)),
                k: T::c(if case.is_multiple_of(3) { 0.0 } else { 500.0 * r(2) }),
                f_max: T::c(50.0 + 250.0 * r(3)),
            };
            let n_sub = 1 + (hash4(17, case, 4, 0) % 8);
            let d = Disturbance::<T>::new(30.0 * r(5), 100.0 * r(6), 6.0 * r(7), DT / n_sub as f64 / 2.0);
            let stroke = T::c(0.2);
            let x0 = match case % 5 {
                0 => 0.0,
                1 => 0.2,
                _ => -0.01 + 0.22 * r(8),
            };
            let v0 = if case.is_multiple_of(7) {
                0.0
            } else {
                0.4 * r(9) - 0.2
            };
            let mut old = LegState {
                x: T::c(x0),
                v: T::c(v0),
                in_contact: case.is_multiple_of(2),
            };
            let mut new = old;
            let load = T::c(100.0 * r(10) - 50.0);
            let t_start = 10.0 * r(11);
            for k in 0..20u32 {
                let duty = T::c(if k % 4 == 3 {
                    0.0
                } else {
                    2.4 * uniform::<f64>(hash4(17, case, 12, k)) - 1.2
                });
                let t0 = T::c(t_start + k as f64 * DT);
                let c_old = advance(&a, &mut old, duty, load, &d, t0, T::c(DT), n_sub, stroke);
                let c_new = advance_with_friction(
                    &a,
                    &Friction::none(),
                    &mut new,
                    duty,
                    load,
                    &d,
                    t0,
                    T::c(DT),
                    n_sub,
                    stroke,
                );
                assert_eq!(c_old, c_new, "case {case} period {k}");
                // f32 → f64 is exact and injective, so equal f64 bits are equal bits
                assert_eq!(
                    old.x.f64().to_bits(),
                    new.x.f64().to_bits(),
                    "case {case} period {k}"
                );
                assert_eq!(
                    old.v.f64().to_bits(),
                    new.v.f64().to_bits(),
                    "case {case} period {k}"
                );
                assert_eq!(old.in_contact, new.in_contact, "case {case} period {k}");
            }
        }
        assert!(Friction::<f32>::none().is_none() && Friction::<f64>::none().is_none());
        assert!(!Friction::<f64>::new(&FrictionParams::typical_acme_12v()).is_none());
        for case in 0..3000 {
            check::<f32>(case);
            check::<f64>(case);
        }
    }

    /// A mass under Coulomb friction alone (b = 0): constant deceleration
    /// `a = (F − F_c)/m` while it slides forward, so it stops at `t_s = m v₀/(F_c − F)`
    /// after `d = v₀ t_s / 2`, and stays stopped since `|F| < F_s`. RK4 integrates
    /// constant accelerations exactly and the stop is located on a linear `v(t)`, so the
    /// closed form holds to rounding.
    /// The branch-free fast path gives `substep`'s numbers to the bit wherever it
    /// reports no event, and reports an event wherever `substep` takes a branch it does
    /// not have, over random legs, states, duties and loads (f32 and f64): sliding on,
    /// stopping, load reversals, holding, breaking away at the start and later. Every
    /// case occurs many times in the draw.
    #[test]
    fn the_fast_path_is_substep_to_the_bit_where_it_reports_no_event_and_hands_over_its_slide() {
        fn check<T: Real>() -> [u32; 4] {
            // counts: slides on, holds, breaks away at the start, events
            let mut seen = [0u32; 4];
            for case in 0..200_000u32 {
                let (a, fr, x, v, fm, l0, lm, l1) = random_substep::<T>(29, case);
                let h = T::c(5e-4);
                let (xf, vf, event, x1, v1) = substep_without_event(&a, &fr, x, v, fm, l0, lm, l1, h);
                let (xs, vs) = substep(&a, &fr, x, v, fm, l0, lm, l1, h);
                let bits = |p: (T, T)| (p.0.to_f64().unwrap().to_bits(), p.1.to_f64().unwrap().to_bits());
                if event {
                    // the event path from the fast path's slide is substep itself
                    let after = substep_after_slide(&a, &fr, x, v, fm, l0, lm, l1, h, (x1, v1));
                    assert_eq!(
                        bits(after),
                        bits((xs, vs)),
                        "case {case}: {after:?} vs ({xs:?}, {vs:?})"
                    );
                    seen[3] += 1;
                    continue;
                }
                assert_eq!(
                    (xf.to_f64().unwrap().to_bits(), vf.to_f64().unwrap().to_bits()),
                    (xs.to_f64().unwrap().to_bits(), vs.to_f64().unwrap().to_bits()),
                    "case {case}: fast ({xf:?}, {vf:?}) vs substep ({xs:?}, {vs:?})"
                );
                if v != T::zero() {
                    seen[0] += 1;
                } else if xs == x && vs == T::zero() {
                    seen[1] += 1;
                } else {
                    seen[2] += 1;
                }
            }
            seen
        }
        for seen in [check::<f32>(), check::<f64>()] {
            eprintln!(
                "slides on {}, holds {}, breaks away at once {}, events {}",
                seen[0], seen[1], seen[2], seen[3]
            );
            assert!(seen.iter().all(|&n| n > 1000), "{seen:?}");
        }
    }

    /// The lockstep event path is the scalar one to the bit on every lane it handles,
    /// whatever shares its lanes: random event substeps (stops, stops with a breakaway
    /// at once or later, breakaways from rest, and the load reversals it hands back) in
    /// groups of 8, the last group padded with copies of its first lane.
    #[test]
    fn the_lockstep_event_path_is_the_scalar_one_to_the_bit() {
        fn check<T: Real>() -> [u32; 3] {
            const W: usize = 8;
            let h = T::c(5e-4);
            let bits = |p: (T, T)| (p.0.to_f64().unwrap().to_bits(), p.1.to_f64().unwrap().to_bits());
            // counts: lanes handled from a slide, handled from rest, handed back
            let mut seen = [0u32; 3];
            let mut lanes = EventLanes::<T, W>::zeroed();
            let mut expect = Vec::new();
            let flush =
                |lanes: &mut EventLanes<T, W>, expect: &mut Vec<((T, T), bool)>, seen: &mut [u32; 3]| {
                    for j in expect.len()..W {
                        lanes.copy_lane(0, j);
                    }
                    let (xo, vo, handled) = substep_after_slide_lanes(lanes, h);
                    for (j, &(want, moving)) in expect.iter().enumerate() {
                        if handled[j] {
                            assert_eq!(
                                bits((xo[j], vo[j])),
                                bits(want),
                                "lane {j}: {:?} vs {want:?}",
                                (xo[j], vo[j])
                            );
                            seen[usize::from(!moving)] += 1;
                        } else {
                            assert!(moving, "only a slide's load reversal is handed back");
                            seen[2] += 1;
                        }
                    }
                    expect.clear();
                };
            for case in 0..200_000u32 {
                let (a, fr, x, v, fm, l0, lm, l1) = random_substep::<T>(31, case);
                let (_, _, event, x1, v1) = substep_without_event(&a, &fr, x, v, fm, l0, lm, l1, h);
                if !event {
                    continue;
                }
                let want = substep_after_slide(&a, &fr, x, v, fm, l0, lm, l1, h, (x1, v1));
                lanes.set(expect.len(), &a, &fr, x, v, fm, [l0, lm, l1], (x1, v1));
                expect.push((want, v != T::zero()));
                if expect.len() == W {
                    flush(&mut lanes, &mut expect, &mut seen);
                }
            }
            // a last, partial group
            if expect.is_empty() {
                lanes.set(
                    0,
                    &Actuator {
                        m: T::c(1.0),
                        b: T::zero(),
                        k: T::zero(),
                        f_max: T::zero(),
                    },
                    &Friction::none(),
                    T::zero(),
                    T::zero(),
                    T::zero(),
                    [T::zero(); 3],
                    (T::zero(), T::zero()),
                );
            }
            flush(&mut lanes, &mut expect, &mut seen);
            seen
        }
        for seen in [check::<f32>(), check::<f64>()] {
            eprintln!(
                "handled from a slide {}, from rest {}, handed back {}",
                seen[0], seen[1], seen[2]
            );
            assert!(seen.iter().all(|&n| n > 100), "{seen:?}");
        }
    }

    /// A random leg, friction, state and substep inputs (see
    /// `the_fast_path_is_substep_to_the_bit_where_it_reports_no_event_and_hands_over_its_slide`).
    #[allow(clippy::type_complexity)]
    fn random_substep<T: Real>(seed: u32, case: u32) -> (Actuator<T>, Friction<T>, T, T, T, T, T, T) {
        let r = |stream: u32| uniform::<f64>(hash4(seed, case, stream, 0));
        let a = Actuator {
            m: T::c(5.0 + 55.0 * r(0)),
            b: T::c(3000.0 * r(1)),
            k: T::c(if case.is_multiple_of(3) { 0.0 } else { 500.0 * r(2) }),
            f_max: T::c(150.0),
        };
        let p = FrictionParams {
            coulomb_n: 8.0 * r(3),
            breakaway_n: 8.0 * r(3) + 4.0 * r(4),
            stribeck_velocity_m_s: 1e-3 + 4e-3 * r(5),
            forward_efficiency: 0.2 + 0.8 * r(6),
            backdrive_efficiency: if case.is_multiple_of(4) {
                1.0
            } else {
                -0.9 + 1.1 * r(7)
            },
        };
        let x = T::c(0.2 * r(8));
        // a third at rest, the others sliding at speeds from µm/s to 0.1 m/s
        let v = match case % 3 {
            0 => T::zero(),
            _ => T::c((r(9) - 0.5) * 0.2 * 10f64.powf(-3.0 * r(10))),
        };
        let fm = T::c(150.0 * (2.0 * r(11) - 1.0) * r(12));
        let load = 40.0 * (r(13) - 0.5);
        let amp = 20.0 * r(14);
        (
            a,
            Friction::<T>::new(&p),
            x,
            v,
            fm,
            T::c(load + amp * (r(15) - 0.5)),
            T::c(load + amp * (r(16) - 0.5)),
            T::c(load + amp * (r(17) - 0.5)),
        )
    }

    /// The stop's root finder on the Hermite cubics of random decelerating slides (a
    /// positive start, a non-positive end, negative slopes throughout, so the root is
    /// single; the velocity change about the mean deceleration times the length, as an
    /// RK4 step gives it): the cubic there is zero to the rounding of its evaluation (16 ε times
    /// the sum of its coefficients' magnitudes), so the root is as close to bisection's
    /// as that rounding over the slope allows; and the root of a line (a constant
    /// deceleration) is exact to rounding.
    #[test]
    fn the_stop_root_is_the_cubic_root_to_rounding() {
        fn check<T: Real>(tol: f64) -> f64 {
            let mut worst = 0.0f64;
            for case in 0..20_000u32 {
                let r = |stream: u32| uniform::<f64>(hash4(41, case, stream, 0));
                // a slide of length tau decelerating at about `big_a` (m/s²), the end
                // accelerations up to 50 % apart (Stribeck friction rises near rest),
                // the chord within 10 % of their mean, the stop anywhere inside
                let big_a = 1.0 + 300.0 * r(2);
                let tau_s = 1e-5 + 1e-3 * r(4);
                let (a0s, a1s) = (-big_a * (1.0 + 0.5 * r(5)), -big_a * (1.0 + 0.5 * r(6)));
                let chord = 0.5 * (a0s + a1s) * (1.0 + 0.2 * (r(7) - 0.5));
                let root = 0.01 + 0.98 * r(0);
                let v0s = -chord * tau_s * root;
                let (v0, v1) = (T::c(v0s), T::c(v0s + chord * tau_s));
                let (a0, a1) = (T::c(a0s), T::c(a1s));
                let tau = T::c(tau_s);
                let (p1, p2, p3) = hermite_cubic(v0, v1, a0, a1, tau);
                let f = |th: f64| {
                    let (v0, p1, p2, p3) = (v0.f64(), p1.f64(), p2.f64(), p3.f64());
                    v0 + th * (p1 + th * (p2 + th * p3))
                };
                // monotone cubics only: the derivative negative at a fine grid
                let deriv = |th: f64| p1.f64() + th * (2.0 * p2.f64() + 3.0 * th * p3.f64());
                if (0..=64).any(|i| deriv(i as f64 / 64.0) >= 0.0) {
                    continue;
                }
                let (mut lo, mut hi) = (0.0f64, 1.0f64);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if f(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                let th = cubic_root(v0, v1, p1, p2, p3).f64();
                let scale = v0.f64().abs() + p1.f64().abs() + p2.f64().abs() + p3.f64().abs();
                let floor = 16.0 * T::epsilon().f64() * scale;
                let (residual, slope) = (f(th).abs(), deriv(lo).abs());
                assert!(
                    residual <= floor && (th - lo).abs() <= floor / slope + 4.0 * T::epsilon().f64(),
                    "case {case}: {th} vs bisection {lo}: residual {residual:e} over the floor {floor:e}"
                );
                worst = worst.max(residual / floor);
            }
            // a line: constant deceleration, the root in closed form
            let (v0, a) = (T::c(0.3), T::c(-2.0));
            let tau = T::c(0.25);
            let v1 = v0 + a * tau;
            let (p1, p2, p3) = hermite_cubic(v0, v1, a, a, tau);
            let th = cubic_root(v0, v1, p1, p2, p3).f64();
            assert!((th - 0.6).abs() <= tol, "{th}");
            worst
        }
        let (w32, w64) = (check::<f32>(1e-6), check::<f64>(1e-12));
        eprintln!("worst residual over its floor: f32 {w32:.3}, f64 {w64:.3}");
    }

    #[test]
    fn coulomb_block_stops_in_closed_form_and_stays_stopped() {
        let (m, f_c, v0, x0) = (10.0, 20.0, 0.1037, 0.3);
        for f in [8.0, 0.0, -8.0] {
            let sc = Scenario {
                x0,
                v0,
                stroke: 1.0,
                duty: if f == 8.0 {
                    |_| 0.08
                } else if f == 0.0 {
                    |_| 0.0
                } else {
                    |_| -0.08
                },
                ..base(block(m, 0.0), coulomb(f_c))
            };
            let a = (f - f_c) / m;
            let t_s = -v0 / a;
            let d = v0 * t_s / 2.0;
            for n_sub in [1, 4] {
                for (k, &(x, v, _)) in simulate::<f64>(&sc, n_sub).iter().enumerate() {
                    let t = (k + 1) as f64 * DT;
                    if t < t_s {
                        assert!((v - (v0 + a * t)).abs() < 1e-14, "F {f} t {t}: v {v}");
                        assert!((x - (x0 + v0 * t + a * t * t / 2.0)).abs() < 1e-14);
                    } else {
                        assert_eq!(v, 0.0, "F {f} t {t}: stuck");
                        assert!((x - (x0 + d)).abs() < 1e-14, "F {f}: x {x} vs {}", x0 + d);
                    }
                }
            }
        }
    }

    /// Coulomb friction and a force beyond it. Along the motion the block never stops:
    /// `x = x₀ + v₀ t + (F − F_c) t²/(2m)`. Against it with `|F| > F_s` it stops at
    /// `t_s = m v₀/(|F| + F_c)`, `x_s = x₀ + v₀ t_s/2`, breaks away backwards at once and
    /// slides with `a₂ = (F + F_c)/m`: `x = x_s + a₂ (t − t_s)²/2`, which puts the located
    /// stop time to the test (an error δ in `t_s` moves `x` by `a₂ (t − t_s) δ`).
    #[test]
    fn coulomb_block_above_friction_slides_and_reverses_in_closed_form() {
        let (m, f_c, v0, x0) = (10.0, 20.0, 0.1037, 0.3);
        let fwd = Scenario {
            x0,
            v0,
            stroke: 1.0,
            duty: |_| 0.3,
            periods: 500,
            ..base(block(m, 0.0), coulomb(f_c))
        };
        let a = (30.0 - f_c) / m;
        for (k, &(x, v, _)) in simulate::<f64>(&fwd, 3).iter().enumerate() {
            let t = (k + 1) as f64 * DT;
            assert!((v - (v0 + a * t)).abs() < 1e-13 && (x - (x0 + v0 * t + a * t * t / 2.0)).abs() < 1e-13);
        }
        let back = Scenario {
            duty: |_| -0.3,
            ..fwd
        };
        let a1 = (-30.0 - f_c) / m;
        let t_s = -v0 / a1;
        let x_s = x0 + v0 * t_s / 2.0;
        let a2 = (-30.0 + f_c) / m;
        for n_sub in [1, 3, 8] {
            for (k, &(x, v, _)) in simulate::<f64>(&back, n_sub).iter().enumerate() {
                let t = (k + 1) as f64 * DT;
                let (xe, ve) = if t < t_s {
                    (x0 + v0 * t + a1 * t * t / 2.0, v0 + a1 * t)
                } else {
                    (x_s + a2 * (t - t_s).powi(2) / 2.0, a2 * (t - t_s))
                };
                assert!((x - xe).abs() < 1e-13, "n_sub {n_sub} t {t}: x {x} vs {xe}");
                assert!((v - ve).abs() < 1e-13, "n_sub {n_sub} t {t}: v {v} vs {ve}");
            }
        }
    }

    /// Coulomb and viscous friction: while sliding, `v = v∞ + (v₀ − v∞) e^{−t/τ}` with
    /// `τ = m/b`, `v∞ = (F − F_c)/b < 0`; the block stops at
    /// `t_s = τ ln((v₀ − v∞)/(−v∞))` having moved
    /// `v∞ t_s + (v₀ − v∞) τ (1 − e^{−t_s/τ})`. RK4's error at `h/τ ≈ 1/100` is about
    /// `(h/τ)⁵/120` per step, far below the tolerance.
    #[test]
    fn viscous_coulomb_block_stops_in_closed_form() {
        let (m, b, f_c, f, v0, x0) = (40.0, 1500.0, 10.0, 4.0, 0.02, 0.05);
        let sc = Scenario {
            x0,
            v0,
            duty: |_| 0.04,
            periods: 300,
            ..base(block(m, b), coulomb(f_c))
        };
        let tau = m / b;
        let v_inf = (f - f_c) / b;
        let t_s = tau * ((v0 - v_inf) / -v_inf).ln();
        let x_s = x0 + v_inf * t_s + (v0 - v_inf) * tau * (1.0 - (-t_s / tau).exp());
        for (k, &(x, v, _)) in simulate::<f64>(&sc, 4).iter().enumerate() {
            let t = (k + 1) as f64 * DT;
            if t < t_s {
                let e = (-t / tau).exp();
                assert!((v - (v_inf + (v0 - v_inf) * e)).abs() < 1e-12, "t {t}");
                assert!((x - (x0 + v_inf * t + (v0 - v_inf) * tau * (1.0 - e))).abs() < 1e-12);
            } else {
                assert_eq!(v, 0.0, "t {t}");
                assert!((x - x_s).abs() < 1e-12, "x {x} vs {x_s}");
            }
        }
    }

    /// The study's leg with F_c = 6 N, F_s = 9 N, v_s = 2 mm/s and an ideal screw, from
    /// rest under a constant force `F`. Just below F_s it never moves; just above it breaks
    /// away and, since the friction lies between F_c and F_s, its velocity lies between
    /// the constant-friction responses `(F − F_s)/b (1 − e^{−t/τ})` and
    /// `(F − F_c)/b (1 − e^{−t/τ})` (a comparison argument); both signs.
    #[test]
    fn resting_leg_sticks_below_breakaway_and_breaks_away_above() {
        let fr = FrictionParams {
            coulomb_n: 6.0,
            breakaway_n: 9.0,
            stribeck_velocity_m_s: 2e-3,
            ..FrictionParams::none()
        };
        let tau = 40.0 / 1500.0;
        for sign in [1.0, -1.0] {
            for (rel, moves) in [(1.0 - 1e-6, false), (1.0 + 1e-3, true), (1.5, true)] {
                let f = sign * 9.0 * rel;
                let mut sc = base(leg(), fr);
                sc.periods = 2000;
                // the force acts on the rod; with an ideal screw that is the same as a
                // duty F/F_max
                sc.load = f;
                for (k, &(x, v, _)) in simulate::<f64>(&sc, 4).iter().enumerate() {
                    let t = (k + 1) as f64 * DT;
                    if !moves {
                        assert_eq!((x, v), (0.1, 0.0), "F {f} t {t}");
                    } else {
                        let g = 1.0 - (-t / tau).exp();
                        let lo = (f.abs() - 9.0) / 1500.0 * g;
                        let hi = (f.abs() - 6.0) / 1500.0 * g;
                        let s = v * sign;
                        assert!(
                            s > 0.0 && s >= lo * (1.0 - 1e-9) && s <= hi * (1.0 + 1e-9),
                            "F {f} t {t}: {s} not in [{lo}, {hi}]"
                        );
                    }
                }
            }
        }
    }

    /// A screw with the typical actuator's load-independent friction and the given
    /// efficiencies; `v_s` small so that, at the millimetre-per-second speeds below,
    /// `exp(−(v/v_s)²)` is below `e^{−100}` and the sliding friction is `F_c`.
    fn screw(eta_f: f64, eta_b: f64, v_s: f64) -> FrictionParams {
        FrictionParams {
            coulomb_n: 6.0,
            breakaway_n: 9.0,
            stribeck_velocity_m_s: v_s,
            forward_efficiency: eta_f,
            backdrive_efficiency: eta_b,
        }
    }

    /// The four ways power can flow through the screw, for a load of magnitude W = 20 N
    /// on the study's leg (b = 1500 N·s/m, τ = m/b = 27 ms, so after 1.5 s the transient
    /// is `e^{−56}` of itself): the steady speed of the module's equations and, for the
    /// same leg from rest, the breakaway threshold (1e-6 below: stuck bit for bit;
    /// 1e-3 above: it moves).
    #[test]
    fn the_load_costs_motor_force_in_every_direction_of_power_flow() {
        let lock = FrictionParams::typical_acme_12v();
        let (eta_f, eta_b) = (lock.forward_efficiency, lock.backdrive_efficiency);
        assert!(eta_b < 0.0 && lock.self_locking());
        let fr = FrictionParams {
            stribeck_velocity_m_s: 2e-5,
            ..lock
        };
        let (w, f_c, f_s, b) = (20.0, 6.0, 9.0, 1500.0);
        // (load on the rod, motor force at breakaway, steady speed per newton of motor
        // force beyond it at F_c): raising against the load (motor drives, the loss is
        // W/η_f − W), lowering with it (load drives: η_b W reaches the motor side,
        // negative for this screw), and the mirror images (load pulling the leg longer)
        let cases = [
            (-w, f_s + w / eta_f, f_c + w / eta_f),
            (-w, -(f_s - eta_b * w), -(f_c - eta_b * w)),
            (w, -(f_s + w / eta_f), -(f_c + w / eta_f)),
            (w, f_s - eta_b * w, f_c - eta_b * w),
        ];
        for (load, f_break, f_slide) in cases {
            // steady speed at a motor force 30 N beyond breakaway, in its direction
            let f_m = f_break + 30.0 * f_break.signum();
            let v_ss = (f_m - f_slide) / b;
            let sc = Scenario {
                load,
                periods: 1500,
                ..base(leg(), fr)
            };
            let run = |f: f64| {
                // the duty closure cannot capture, so the force goes in through f_max
                let act = Actuator { f_max: f, ..leg() };
                simulate::<f64>(
                    &Scenario {
                        act,
                        duty: |_| 1.0,
                        ..sc
                    },
                    4,
                )
            };
            let end = *run(f_m).last().unwrap();
            assert!(
                v_ss.abs() > 5e-3 && (end.1 - v_ss).abs() < 1e-12 * v_ss.abs().max(1.0),
                "load {load} F_m {f_m}: v {} vs {v_ss}",
                end.1
            );
            let stuck = run(f_break * (1.0 - 1e-6));
            assert!(
                stuck.iter().all(|&(x, v, _)| x == 0.1 && v == 0.0),
                "load {load}: moved below {f_break}"
            );
            let moved = run(f_break * (1.0 + 1e-3)).last().unwrap().1;
            assert!(moved * f_break > 0.0, "load {load}: no breakaway above {f_break}");
        }
        // the load costs the motor force in both directions: with W the raising
        // threshold grows by W/η_f − W beyond W itself, the lowering one by −η_b W
        assert!(cases[0].1 - f_s > w && -cases[1].1 > f_s);
    }

    /// A self-locking leg (the typical acme screw, η_b ≈ −0.64) carrying its payload
    /// (20 N pushing it shorter, plus a 5 N disturbance) at zero duty does not sag over
    /// five seconds: its extension is bit for bit the start, in both precisions, even
    /// with no load-independent friction at all (the screw alone holds it). Moving when
    /// the duty drops, it stops: sliding with the load, the net force is
    /// `−(b |v| + F₀ − η_b |F_L|) sgn v`, at least the viscous part, so it travels less
    /// than `|v₀| τ`, and then stays put.
    #[test]
    fn self_locking_leg_holds_its_payload_at_zero_duty() {
        let typical = FrictionParams::typical_acme_12v();
        let screw_only = FrictionParams {
            coulomb_n: 0.0,
            breakaway_n: 0.0,
            ..typical
        };
        for fr in [typical, screw_only] {
            let sc = Scenario {
                load: -20.0,
                amp: 5.0,
                omega: 2.0 * std::f64::consts::TAU,
                phase: 0.4,
                periods: 5000,
                ..base(leg(), fr)
            };
            for n_sub in [1, 4] {
                assert!(simulate::<f64>(&sc, n_sub)
                    .iter()
                    .all(|&(x, v, _)| x == 0.1 && v == 0.0));
                assert!(simulate::<f32>(&sc, n_sub)
                    .iter()
                    .all(|&(x, v, _)| x == 0.1f32 as f64 && v == 0.0));
            }
            let v0 = -0.01;
            let moving = Scenario { v0, ..sc };
            let tau = 40.0 / 1500.0;
            let run = simulate::<f64>(&moving, 4);
            let k_stop = run.iter().position(|&(_, v, _)| v == 0.0).expect("stops");
            let (x_stop, _, _) = run[k_stop];
            assert!(
                x_stop < 0.1 && 0.1 - x_stop < v0.abs() * tau,
                "travel {}",
                0.1 - x_stop
            );
            assert!(run[k_stop..].iter().all(|&(x, v, _)| x == x_stop && v == 0.0));
        }
    }

    /// A back-drivable leg (η_f = 0.9, η_b = 0.6, a ball-screw-like drive) under the same
    /// 20 N payload at zero duty: η_b W = 12 N exceeds F_s = 9 N, so it sags, at the
    /// steady speed `(η_b W − F_c)/b = 4 mm/s` once the transient (τ = 27 ms) has died; it
    /// sags by exactly that speed times two seconds between t = 1 s and 3 s. A payload of
    /// 14 N (η_b W = 8.4 N < F_s) it holds.
    #[test]
    fn back_drivable_leg_sags_at_the_predicted_rate() {
        let fr = screw(0.9, 0.6, 2e-5);
        let sc = Scenario {
            load: -20.0,
            periods: 3000,
            ..base(leg(), fr)
        };
        let v_ss = -(0.6 * 20.0 - 6.0) / 1500.0;
        let run = simulate::<f64>(&sc, 4);
        let (x1, v1, _) = run[999];
        let (x3, v3, _) = run[2999];
        assert!(
            (v1 - v_ss).abs() < 1e-14 && (v3 - v_ss).abs() < 1e-14,
            "v {v3} vs {v_ss}"
        );
        assert!(
            ((x3 - x1) - 2.0 * v_ss).abs() < 1e-12,
            "sag {} vs {}",
            x3 - x1,
            2.0 * v_ss
        );
        // f32: near the steady state a substep changes v by h (b/m) (v_ss − v), and the
        // rounded sum v + Δv stops moving once that is below half an ulp of v, anywhere
        // within ulp(v) m / (2 h b) of v_ss (53 ulps here); twice that is the tolerance
        let run32 = simulate::<f32>(&sc, 4);
        let x32 = v_ss as f32;
        let ulp = (f32::from_bits(x32.to_bits() + 1) - x32).abs() as f64;
        let tol = ulp * 40.0 / (DT / 4.0 * 1500.0);
        assert!(
            (run32[2999].1 - v_ss).abs() < tol,
            "f32 v {} vs {v_ss}",
            run32[2999].1
        );
        let light = Scenario { load: -14.0, ..sc };
        assert!(simulate::<f64>(&light, 4)
            .iter()
            .all(|&(x, v, _)| x == 0.1 && v == 0.0));
    }

    /// A light leg (m = 4 kg, τ = m/b ≈ 2.7 ms) so that the integration errors at a few
    /// substeps stand well above rounding.
    fn light_leg() -> Actuator<f64> {
        Actuator { m: 4.0, ..leg() }
    }

    /// Stick–slip driven by the disturbance through a back-drivable screw: the leg
    /// breaks away and stops inside substeps, both ways, about ten times a second, the
    /// thread load (−5 N ± 40 N) reverses while it slides, with a spring and the duty
    /// switching every 150 ms.
    fn stick_slip_disturbed() -> Scenario {
        Scenario {
            act: Actuator {
                k: 200.0,
                ..light_leg()
            },
            fr: screw(0.6, 0.35, 2e-3),
            load: -5.0,
            amp: 40.0,
            omega: 5.0 * std::f64::consts::TAU,
            phase: 0.3,
            duty: |k| if (k / 150) % 2 == 0 { 0.1 } else { -0.1 },
            ..base(leg(), FrictionParams::none())
        }
    }

    /// Stick–slip driven by the motor through the typical self-locking screw: a slow
    /// sinusoidal duty that stalls the leg near each reversal (breakaways at the control
    /// samples, stops inside substeps).
    fn stick_slip_driven() -> Scenario {
        Scenario {
            act: light_leg(),
            fr: FrictionParams::typical_acme_12v(),
            load: -5.0,
            amp: 2.0,
            omega: 0.5 * std::f64::consts::TAU,
            duty: |k| 0.2 * (k as f64 * 3.0 * std::f64::consts::TAU * DT).sin(),
            ..base(leg(), FrictionParams::none())
        }
    }

    /// The largest difference in the extension at the period ends.
    fn max_dx(a: &[(f64, f64, u32)], b: &[(f64, f64, u32)]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p.0 - q.0).abs())
            .fold(0.0, f64::max)
    }

    fn stuck_periods(run: &[(f64, f64, u32)]) -> usize {
        run.iter().filter(|p| p.1 == 0.0).count()
    }

    /// Halving the substep through stick–slip transitions: the error (largest over the
    /// period ends) against a 1024-substep reference falls at every halving. Between
    /// events the scheme is RK4 and the stops, breakaways and load reversals are located,
    /// so the order stays about 4 through them: observed (printed) 2.8, 7.0, 5.7, 3.2
    /// from 1 to 16 substeps for the disturbance-driven case (pre-asymptotic at first) and
    /// 4.2, 4.1, 4.1 for the motor-driven one, whose error at 16 substeps is at rounding.
    /// The test asks for more than a factor 4 (order 2) at each halving and a mean order
    /// above 3.5 over at least three halvings, counting those whose finer error is above
    /// ten times the rounding floor (the 512-substep run's distance from the reference).
    #[test]
    fn stick_slip_converges_as_the_substep_halves() {
        for (name, sc) in [
            ("disturbed", stick_slip_disturbed()),
            ("driven", stick_slip_driven()),
        ] {
            let reference = simulate::<f64>(&sc, 1024);
            let stuck = stuck_periods(&reference);
            assert!(
                stuck > 100 && stuck < 900,
                "{name}: {stuck} stuck periods, not stick–slip"
            );
            let floor = max_dx(&simulate::<f64>(&sc, 512), &reference);
            let errs: Vec<f64> = [1, 2, 4, 8, 16]
                .iter()
                .map(|&n| max_dx(&simulate::<f64>(&sc, n), &reference))
                .take_while(|&e| e > 10.0 * floor)
                .collect();
            let orders: Vec<f64> = errs.windows(2).map(|e| (e[0] / e[1]).log2()).collect();
            let shown: Vec<String> = errs.iter().map(|e| format!("{e:.3e}")).collect();
            println!("{name}: errors {shown:?} m (floor {floor:.1e}), observed orders {orders:.2?}");
            assert!(
                orders.len() >= 3,
                "{name}: too few halvings above the floor: {shown:?}"
            );
            assert!(orders.iter().all(|&p| p > 2.0), "{name}: errors {shown:?}");
            let mean = orders.iter().sum::<f64>() / orders.len() as f64;
            assert!(mean > 3.5, "{name}: mean order {mean}");
        }
    }

    /// The f32 mirror against the f64 reference through stick–slip, four substeps, one
    /// second. Stuck, both hold `x` exactly; sliding, each substep rounds the f32 `x` to
    /// half an ulp (ulp 7.5e-9 m for 0.0625 m ≤ x < 0.125 m), and the located event times
    /// to f32 precision, which at a stop (v = 0) moves `x` only to second order. The
    /// worst case is the rounding adding up in one direction, `4000 · ulp/2 ≈ 1.5e-5 m`;
    /// the observed difference (printed, about 1e-7 m) is the random walk's `√4000`
    /// scale. The periods where the leg is stuck must be the same in both.
    #[test]
    fn f32_mirror_agrees_with_f64_through_stick_slip() {
        for (name, sc) in [
            ("disturbed", stick_slip_disturbed()),
            ("driven", stick_slip_driven()),
        ] {
            let r64 = simulate::<f64>(&sc, 4);
            let r32 = simulate::<f32>(&sc, 4);
            let x_max = r32.iter().map(|p| p.0.abs()).fold(0.0, f64::max) as f32;
            let ulp = (f32::from_bits(x_max.to_bits() + 1) - x_max) as f64;
            let tol = 4000.0 * ulp / 2.0;
            let dx = max_dx(&r64, &r32);
            println!("{name}: max |x32 − x64| = {dx:.2e} m (bound {tol:.1e}, x ≤ {x_max})");
            assert!(dx < tol, "{name}: {dx}");
            let differ = r64
                .iter()
                .zip(&r32)
                .filter(|(p, q)| (p.1 == 0.0) != (q.1 == 0.0))
                .count();
            assert_eq!(differ, 0, "{name}: stuck in different periods");
        }
    }

    /// Friction and the end-stops. Driven into the retracted stop the leg is clamped and
    /// counts one contact; pressed on by less than its breakaway force it stays there,
    /// still in contact, and pressing harder again counts nothing new; pulled away by
    /// more than its breakaway force it leaves, and coming back counts a second contact.
    #[test]
    fn friction_and_end_stops_count_contacts_once() {
        let fr = FrictionParams::typical_acme_12v();
        let a = Friction::<f64>::new(&fr);
        let act = leg();
        let d = Disturbance::none();
        let mut st = LegState {
            x: 0.002,
            v: -0.05,
            in_contact: false,
        };
        let mut contacts = 0;
        let mut step = |st: &mut LegState<f64>, duty: f64, periods: usize| {
            for k in 0..periods {
                contacts += advance_with_friction(&act, &a, st, duty, -5.0, &d, k as f64 * DT, DT, 4, 0.2);
            }
            contacts
        };
        assert_eq!(step(&mut st, -1.0, 200), 1);
        assert_eq!((st.x, st.v, st.in_contact), (0.0, 0.0, true));
        // duty −0.02: 3 N plus the 5 N payload press the leg on the stop, far below the
        // capacity; it stays stuck in contact
        assert_eq!(step(&mut st, -0.02, 200), 1);
        assert_eq!((st.x, st.v, st.in_contact), (0.0, 0.0, true));
        assert_eq!(step(&mut st, -1.0, 200), 1);
        assert_eq!((st.x, st.v, st.in_contact), (0.0, 0.0, true));
        // +0.05 duty: 7.5 N against the payload, below F_s + W/η_f ≈ 22.5 N: stuck
        assert_eq!(step(&mut st, 0.05, 200), 1);
        assert_eq!((st.x, st.v), (0.0, 0.0));
        assert!(st.in_contact);
        // full duty raises it off the stop
        assert_eq!(step(&mut st, 1.0, 100), 1);
        assert!(st.x > 0.0 && st.v > 0.0 && !st.in_contact);
        assert_eq!(step(&mut st, -1.0, 400), 2);
        assert_eq!((st.x, st.v, st.in_contact), (0.0, 0.0, true));
        // and the extended stop
        let mut st = LegState {
            x: 0.198,
            v: 0.05,
            in_contact: false,
        };
        contacts = 0;
        let mut step = |st: &mut LegState<f64>, duty: f64, periods: usize| {
            for k in 0..periods {
                contacts += advance_with_friction(&act, &a, st, duty, -5.0, &d, k as f64 * DT, DT, 4, 0.2);
            }
            contacts
        };
        assert_eq!(step(&mut st, 1.0, 200), 1);
        assert_eq!(step(&mut st, 0.0, 500), 1);
        assert_eq!((st.x, st.v, st.in_contact), (0.2, 0.0, true));
    }

    /// The bound's friction: dense samples of the sliding friction `|F₀(v) + c |F_L||` and
    /// of the static capacity over the velocity range and `|F_L| ≤ L` never exceed
    /// [`FrictionParams::max_force`], and its value is attained (the grid holds `v*`
    /// and `±L`).
    #[test]
    fn max_force_bounds_the_friction_over_a_velocity_range() {
        let fr64 = FrictionParams::typical_acme_12v();
        let fr = Friction::<f64>::new(&fr64);
        let load_max = 25.0;
        for (v_lo, v_hi) in [(-0.1, 0.1), (0.005, 0.05), (-0.05, -0.01), (0.0, 0.02)] {
            let bound = fr64.max_force(v_lo, v_hi, load_max);
            let mut worst: f64 = 0.0;
            for i in 0..=400 {
                let v = v_lo + (v_hi - v_lo) * i as f64 / 400.0;
                for j in 0..=50 {
                    let fl = -load_max + 2.0 * load_max * j as f64 / 50.0;
                    for s in [-1.0, 1.0] {
                        let f = if v == 0.0 {
                            fr.static_capacity(s, fl)
                        } else {
                            fr.sliding(v.signum(), v, fl).abs()
                        };
                        worst = worst.max(f);
                    }
                }
            }
            assert!(
                worst <= bound * (1.0 + 1e-12),
                "[{v_lo}, {v_hi}]: {worst} > {bound}"
            );
            assert!(
                worst >= bound * (1.0 - 1e-12),
                "[{v_lo}, {v_hi}]: {worst} < {bound}"
            );
        }
        // by hand: a range through zero gives F_s + max(c) L; the typical screw's largest
        // coefficient is the driving one, 1/η_f − 1 ≈ 1.69 (against 1 − η_b ≈ 1.64)
        let c = 1.0 / fr64.forward_efficiency - 1.0;
        assert!(c > fr64.backdrive_coefficient());
        assert!((fr64.max_force(-0.1, 0.1, load_max) - (9.0 + c * load_max)).abs() < 1e-12);
        // away from zero the Stribeck excess has decayed: at 5 mm/s, e^{−6.25}
        let at5 = 6.0 + 3.0 * (-(2.5f64 * 2.5)).exp() + c * load_max;
        assert!((fr64.max_force(0.005, 0.05, load_max) - at5).abs() < 1e-12);
        assert_eq!(FrictionParams::none().max_force(-1.0, 1.0, 100.0), 0.0);
    }

    /// The sliding-screw efficiencies against the textbook forms with angles:
    /// `η_f = tan λ / tan(λ + φ)`, `η_b = tan(λ − φ) / tan λ`; self-locking exactly when
    /// `μ ≥ tan λ`; the catalogue route (lead, diameter, η_f) back to μ; and the small-angle
    /// reading `c_d ≈ c_b ≈ μ / tan λ`.
    #[test]
    fn lead_screw_efficiencies_follow_the_thread_geometry() {
        let s = LeadScrew::typical_acme();
        let lam = s.tan_lead_angle().atan();
        let phi = s.friction_coefficient.atan();
        assert!((s.forward_efficiency() - lam.tan() / (lam + phi).tan()).abs() < 1e-14);
        assert!((s.backdrive_efficiency() - (lam - phi).tan() / lam.tan()).abs() < 1e-14);
        // the typical actuator: forward 37 %, self-locking with η_b ≈ −0.64
        assert!(
            (s.forward_efficiency() - 0.3723).abs() < 1e-4,
            "{}",
            s.forward_efficiency()
        );
        assert!(
            (s.backdrive_efficiency() + 0.6406).abs() < 1e-4,
            "{}",
            s.backdrive_efficiency()
        );
        assert!(s.self_locking());
        for mu in [0.0, 0.02, 0.05, 0.09, 0.0909, 0.1, 0.2] {
            let t = LeadScrew {
                friction_coefficient: mu,
                ..s
            };
            assert_eq!(t.self_locking(), t.backdrive_efficiency() <= 0.0, "μ {mu}");
            assert_eq!(t.self_locking(), mu >= s.tan_lead_angle(), "μ {mu}");
            let back =
                LeadScrew::from_forward_efficiency(t.lead_m, t.mean_diameter_m, t.forward_efficiency());
            assert!((back.friction_coefficient - mu).abs() < 1e-12, "μ {mu}: {back:?}");
        }
        // a ball-screw-like μ = 0.005 on a 5 mm lead, 16 mm diameter: about 95 %, back-drivable
        let ball = LeadScrew {
            lead_m: 5e-3,
            mean_diameter_m: 16e-3,
            friction_coefficient: 0.005,
        };
        assert!(ball.forward_efficiency() > 0.9 && ball.backdrive_efficiency() > 0.9 && !ball.self_locking());
        // small angles: 1/η_f − 1 and 1 − η_b both approach μ / tan λ
        let fine = LeadScrew {
            lead_m: 1e-4,
            mean_diameter_m: 10e-3,
            friction_coefficient: 0.004,
        };
        let p = FrictionParams {
            forward_efficiency: fine.forward_efficiency(),
            backdrive_efficiency: fine.backdrive_efficiency(),
            ..FrictionParams::none()
        };
        let ratio = fine.friction_coefficient / fine.tan_lead_angle();
        assert!((p.drive_coefficient() / ratio - 1.0).abs() < 1e-2);
        assert!((p.backdrive_coefficient() / ratio - 1.0).abs() < 1e-2);
    }

    /// A data sheet's thread against Shigley's torques with the normal flank angle,
    /// an independent form: raising `T_R = (W d_m/2)(L + π μ d_m sec α_n)/(π d_m − μ L
    /// sec α_n)`, lowering `T_L = (W d_m/2)(π μ d_m sec α_n − L)/(π d_m + μ L sec α_n)`,
    /// and `η_f = W L / (2π T_R)`, `η_b = −2π T_L / (W L)`; a square thread (α = 0) is
    /// [`LeadScrew`]'s `tan λ / tan(λ + φ)`; self-locking exactly where φ' reaches λ.
    #[test]
    fn screw_thread_efficiencies_follow_the_power_screw_torques() {
        let pi = std::f64::consts::PI;
        for (lead_mm, d_mm, mu, alpha_deg) in [
            (2.0, 7.0, 0.1014, 14.5),
            (2.0, 7.0, 0.15, 0.0),
            (1.0, 9.0, 0.2, 15.0),
            (8.0, 7.0, 0.08, 14.5),
            (4.0, 6.0, 0.0, 30.0),
        ] {
            let t = ScrewThread {
                lead_m: lead_mm * 1e-3,
                mean_diameter_m: d_mm * 1e-3,
                flank_friction_coefficient: mu,
                thread_half_angle_rad: f64::to_radians(alpha_deg),
            };
            assert_eq!(t.validate(), Ok(()));
            let (l, d) = (t.lead_m, t.mean_diameter_m);
            let lam = (l / (pi * d)).atan();
            let alpha_n = (f64::to_radians(alpha_deg).tan() * lam.cos()).atan();
            let sec = 1.0 / alpha_n.cos();
            let w = 100.0;
            let t_r = w * d / 2.0 * (l + pi * mu * d * sec) / (pi * d - mu * l * sec);
            let t_l = w * d / 2.0 * (pi * mu * d * sec - l) / (pi * d + mu * l * sec);
            let (ef, eb) = (w * l / (2.0 * pi * t_r), -2.0 * pi * t_l / (w * l));
            assert!(
                (t.forward_efficiency() - ef).abs() < 1e-13,
                "{t:?}: {} vs {ef}",
                t.forward_efficiency()
            );
            assert!(
                (t.backdrive_efficiency() - eb).abs() < 1e-13,
                "{t:?}: {} vs {eb}",
                t.backdrive_efficiency()
            );
            // the effective square thread
            let sq = LeadScrew::from_thread(&t);
            assert!((sq.forward_efficiency() - ef).abs() < 1e-13);
            assert!((sq.backdrive_efficiency() - eb).abs() < 1e-13);
            let phi = t.effective_friction_angle_rad();
            assert!((ef - lam.tan() / (lam + phi).tan()).abs() < 1e-13);
            assert!((eb - (lam - phi).tan() / lam.tan()).abs() < 1e-13);
            assert_eq!(t.self_locking(), eb <= 0.0, "{t:?}");
            if alpha_deg == 0.0 {
                let plain = LeadScrew {
                    lead_m: l,
                    mean_diameter_m: d,
                    friction_coefficient: mu,
                };
                assert!((plain.forward_efficiency() - ef).abs() < 1e-15);
                assert!((plain.backdrive_efficiency() - eb).abs() < 1e-15);
            }
        }
        // self-locking exactly when the effective friction angle reaches the lead angle
        let base = ScrewThread {
            lead_m: 2e-3,
            mean_diameter_m: 7e-3,
            flank_friction_coefficient: 0.0,
            thread_half_angle_rad: f64::to_radians(14.5),
        };
        let at = base.cos_normal_flank_angle() * base.tan_lead_angle();
        for (mu, locks) in [(at * (1.0 - 1e-9), false), (at, true), (at * (1.0 + 1e-9), true)] {
            let t = ScrewThread {
                flank_friction_coefficient: mu,
                ..base
            };
            assert_eq!(t.self_locking(), locks, "μ {mu}");
            assert!(
                t.backdrive_efficiency().abs() < 1e-8,
                "η_b {} at φ' = λ",
                t.backdrive_efficiency()
            );
            assert!((t.effective_friction_angle_rad() - t.lead_angle_rad()).abs() < 1e-8);
            // and η_f = tan λ / tan 2λ < 1/2 there
            let lam = t.lead_angle_rad();
            assert!((t.forward_efficiency() - lam.tan() / (2.0 * lam).tan()).abs() < 1e-8);
        }
        // the lead-angle form gives the same thread
        let by_angle =
            ScrewThread::from_lead_angle(2e-3, base.lead_angle_rad(), 0.1, base.thread_half_angle_rad);
        assert!((by_angle.mean_diameter_m - 7e-3).abs() < 1e-15);
        // a thread that jams, and one of impossible dimensions, are refused
        let jam = ScrewThread {
            mean_diameter_m: 1e-3,
            flank_friction_coefficient: 3.0,
            ..base
        };
        assert!(
            matches!(jam.validate(), Err(ScrewError::Jammed { .. })),
            "{:?}",
            jam.validate()
        );
        assert!(matches!(
            ScrewThread {
                lead_m: -1e-3,
                ..base
            }
            .validate(),
            Err(ScrewError::Lead(_))
        ));
        assert!(matches!(
            ScrewThread {
                flank_friction_coefficient: -0.1,
                ..base
            }
            .validate(),
            Err(ScrewError::Friction(_))
        ));
    }

    /// The pair (η_f, η_b) of any sliding screw gives back its lead and friction angles;
    /// the small-angle limit is η_f = 1/(2 − η_b); the paper study's former pair (0.59,
    /// −0.15) has no screw, and the alternatives named are computed ones.
    #[test]
    fn screw_angles_round_trip_and_refuse_the_impossible_pair() {
        let range = crate::model::ranges::lead_angle_range_rad();
        for lam_deg in [1.5, 2.0, 5.2, 10.0, 15.0, 19.9] {
            for phi_deg in [0.5, 3.0, 5.97, 10.0, 20.0, 40.0] {
                let (lam, phi) = (f64::to_radians(lam_deg), f64::to_radians(phi_deg));
                if lam + phi >= std::f64::consts::FRAC_PI_2 {
                    continue;
                }
                let (ef, eb) = (lam.tan() / (lam + phi).tan(), (lam - phi).tan() / lam.tan());
                let (l2, p2) =
                    screw_angles(ef, eb, range).unwrap_or_else(|e| panic!("{lam_deg}° {phi_deg}°: {e:?}"));
                assert!(
                    (l2 - lam).abs() < 1e-9 && (p2 - phi).abs() < 1e-9,
                    "{lam_deg}° {phi_deg}°: {l2} {p2}"
                );
                assert!((forward_efficiency_at(lam, eb).unwrap() - ef).abs() < 1e-12);
                assert!((backdrive_efficiency_at(lam, ef) - eb).abs() < 1e-12);
            }
        }
        // small angles: η_f → 1/(2 − η_b)
        for eb in [-0.9, -0.15, 0.0, 0.3, 0.9] {
            let ef = forward_efficiency_at(1e-4, eb).unwrap();
            assert!((ef - 1.0 / (2.0 - eb)).abs() < 1e-7, "{eb}: {ef}");
        }
        assert_eq!(screw_angles(1.0, 1.0, range).map(|(_, p)| p), Ok(0.0));
        let e = screw_angles(0.59, -0.15, range).unwrap_err();
        let [f_lo, f_hi] = e.forward_for_backdrive;
        let [b_lo, b_hi] = e.backdrive_for_forward;
        // η_b = −0.15 at 1.5° and 20°; η_f = 0.59 likewise
        assert!((f_hi - forward_efficiency_at(range[0], -0.15).unwrap()).abs() < 1e-15);
        assert!((f_lo - forward_efficiency_at(range[1], -0.15).unwrap()).abs() < 1e-15);
        assert!(
            f_hi < 1.0 / 2.15 && f_hi > 0.464 && (0.38..0.40).contains(&f_lo),
            "{f_lo} {f_hi}"
        );
        assert!(
            (0.30..0.31).contains(&b_lo) && (0.40..0.41).contains(&b_hi),
            "{b_lo} {b_hi}"
        );
        let words = e.words("η_f", "η_b");
        assert!(
            words.contains("η_f = 0.59 with η_b = -0.15") && words.contains("between 0.389 and 0.465"),
            "{words}"
        );
        // FrictionParams refuses it, and accepts the ideal screw and the typical one
        let p = FrictionParams {
            forward_efficiency: 0.59,
            backdrive_efficiency: -0.15,
            ..FrictionParams::typical_acme_12v()
        };
        assert!(matches!(p.validate(), Err(FrictionError::Inconsistent(_))));
        assert_eq!(p.validate_forces(), Ok(()));
        assert_eq!(FrictionParams::none().validate(), Ok(()));
        assert_eq!(FrictionParams::typical_acme_12v().validate(), Ok(()));
        // a self-locking screw has η_f < 1/2 at every lead angle
        for lam_deg in [0.5, 5.0, 20.0, 40.0] {
            let ef = forward_efficiency_at(f64::to_radians(lam_deg), 0.0).unwrap();
            assert!(ef < 0.5, "{lam_deg}°: {ef}");
        }
    }

    proptest::proptest! {
        /// Every screw with a lead angle in the documented range gives a pair that
        /// validates; a pair moved off the curve of its back-drive efficiency by more
        /// than the range allows is refused.
        #[test]
        fn consistent_screws_validate_and_pairs_off_the_curve_are_refused(
            lam_deg in 1.51f64..19.99,
            mu in 0.001f64..0.35,
            alpha_deg in 0.0f64..30.0,
            shift in 0.002f64..0.3,
        ) {
            let t = ScrewThread::from_lead_angle(2e-3, lam_deg.to_radians(), mu, alpha_deg.to_radians());
            proptest::prop_assume!(t.validate().is_ok());
            let p = t.friction_params(6.0, 9.0, 2e-3);
            proptest::prop_assert!(p.validate().is_ok(), "{:?}: {:?}", t, p.validate());
            let range = crate::model::ranges::lead_angle_range_rad();
            let eb = p.backdrive_efficiency;
            let top = forward_efficiency_at(range[0], eb).unwrap();
            let above = FrictionParams { forward_efficiency: (top + shift).min(1.0), ..p };
            proptest::prop_assume!(above.forward_efficiency > top);
            proptest::prop_assert!(matches!(above.validate(), Err(FrictionError::Inconsistent(_))));
            let bottom = forward_efficiency_at(range[1], eb).unwrap_or(0.0);
            let below = FrictionParams { forward_efficiency: bottom - shift, ..p };
            if below.forward_efficiency > 0.0 && below.backdrive_efficiency <= below.forward_efficiency {
                proptest::prop_assert!(matches!(below.validate(), Err(FrictionError::Inconsistent(_))));
            }
        }
    }

    /// The efficiency bounds over a rectangle of lead and friction angles hold every
    /// value on a fine grid of it, and are reached (the extremes are on the grid's
    /// points or between two of them).
    #[test]
    fn efficiency_bounds_enclose_the_rectangle_and_are_tight() {
        for (l, p) in [
            ([2.0, 8.0], [4.0, 9.0]),
            ([30.0, 60.0], [1.0, 5.0]),
            ([5.2, 5.2], [5.0, 6.0]),
            ([1.5, 20.0], [0.0, 14.0]),
        ] {
            let (l, p) = (l.map(f64::to_radians), p.map(f64::to_radians));
            let (fb, bb) = efficiency_bounds(l, p);
            let (mut f_lo, mut f_hi, mut b_lo, mut b_hi) = (1e9, -1e9, 1e9, -1e9);
            let n = 400;
            for i in 0..=n {
                for j in 0..=n {
                    let lam = l[0] + (l[1] - l[0]) * i as f64 / n as f64;
                    let phi = p[0] + (p[1] - p[0]) * j as f64 / n as f64;
                    let ef = lam.tan() / (lam + phi).tan();
                    let eb = (lam - phi).tan() / lam.tan();
                    f_lo = f64::min(f_lo, ef);
                    f_hi = f64::max(f_hi, ef);
                    b_lo = f64::min(b_lo, eb);
                    b_hi = f64::max(b_hi, eb);
                }
            }
            let tol = 1e-12;
            assert!(fb[0] <= f_lo + tol && f_hi <= fb[1] + tol && bb[0] <= b_lo + tol && b_hi <= bb[1] + tol);
            assert!(
                (fb[0] - f_lo).abs() < 1e-4 && (fb[1] - f_hi).abs() < 1e-4,
                "{fb:?} {f_lo} {f_hi}"
            );
            assert!(
                (bb[0] - b_lo).abs() < 1e-4 && (bb[1] - b_hi).abs() < 1e-4,
                "{bb:?} {b_lo} {b_hi}"
            );
        }
    }

    #[test]
    fn unphysical_parameters_are_rejected() {
        let ok = FrictionParams::typical_acme_12v();
        assert_eq!(ok.validate(), Ok(()));
        assert_eq!(FrictionParams::none().validate(), Ok(()));
        let bad = [
            FrictionParams {
                coulomb_n: -1.0,
                ..ok
            },
            FrictionParams {
                breakaway_n: 5.0,
                ..ok
            },
            FrictionParams {
                stribeck_velocity_m_s: 0.0,
                ..ok
            },
            FrictionParams {
                forward_efficiency: 0.0,
                ..ok
            },
            FrictionParams {
                forward_efficiency: 1.1,
                ..ok
            },
            FrictionParams {
                backdrive_efficiency: 0.5,
                ..ok
            },
            FrictionParams {
                backdrive_efficiency: f64::NEG_INFINITY,
                ..ok
            },
            FrictionParams {
                coulomb_n: f64::NAN,
                ..ok
            },
        ];
        for p in bad {
            assert!(p.validate().is_err(), "{p:?}");
        }
    }
}
