//! What one run measures, accumulated step by step in the run's precision.
//!
//! Per control step k and leg i, with the true error `e_ki = x_ki − x_d,ki`:
//! - **accumulated absolute error** `E_k = Σ_i |e_ki|`; its time average is the paper's
//!   "average accumulated absolute EMA error" (3.45 mm PI, 0.78 mm SMC);
//! - **power** `P_ki = |d_ki| · P_max,i` (the paper estimates power from the duty and
//!   each actuator's maximum consumption); the average of `Σ_i P_ki` is the average
//!   total power (9.41 W PI, 9.62 W SMC);
//! - **chattering**: the mean of `|d_ki − d_k−1,i|` per control step, and the number of
//!   sign reversals of the duty per second and per leg (a reversal is a change of sign
//!   between two consecutive nonzero duties);
//! - at the 50 Hz frames, the **pose error** from forward kinematics of the true leg
//!   lengths against the desired pose, and the **focus yield**: the fraction of frames
//!   with |z error| within the focus tolerance (1 mm);
//! - for SMC, the sliding variable s the controller computes (from the sensor), and
//!   the **band check** on the sliding variable of the *true* state,
//!   `s_true = (ẋ − ẋ_d) + λ_P (x − x_d) + λ_I ∫ê`: per leg, the first step at which
//!   `|s_true| ≤ band` (the band entered) and the largest `|s_true|` from then on, so
//!   that a run says whether the band the theory promises was reached and kept
//!   (the band comes from [`crate::analysis::bound`]).

use crate::kernel::{RunSpec, NOT_REACHED};
use crate::model::controller::Law;
use crate::model::real::Real;
use serde::{Deserialize, Serialize};

/// What one run measures, one variant per figure: its name (as in `instances.csv`,
/// the failure specs and `summary.json`), its unit, and how it is read from
/// [`RunMetrics`]. [`METRICS`] is derived from it, so the two cannot drift apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Metric {
    MeanAbsErrorSum,
    PeakLegError,
    MaxLegError,
    MinLegError,
    MeanPower,
    PeakTotalPower,
    MaxActuatorPower,
    FocusYield,
    MaxPoseErrorX,
    MaxPoseErrorY,
    MaxPoseErrorZ,
    MaxPoseErrorAlpha,
    MaxPoseErrorBeta,
    MaxPoseErrorGamma,
    RmsPoseErrorZ,
    ChatteringMeanAbsDutyChange,
    ChatteringSignReversals,
    SaturatedFraction,
    SlidingRms,
    SlidingMaxAbs,
    EndStopContacts,
    FkFailures,
}

impl Metric {
    pub const COUNT: usize = 22;
    pub const ALL: [Metric; Metric::COUNT] = {
        use Metric::*;
        [
            MeanAbsErrorSum,
            PeakLegError,
            MaxLegError,
            MinLegError,
            MeanPower,
            PeakTotalPower,
            MaxActuatorPower,
            FocusYield,
            MaxPoseErrorX,
            MaxPoseErrorY,
            MaxPoseErrorZ,
            MaxPoseErrorAlpha,
            MaxPoseErrorBeta,
            MaxPoseErrorGamma,
            RmsPoseErrorZ,
            ChatteringMeanAbsDutyChange,
            ChatteringSignReversals,
            SaturatedFraction,
            SlidingRms,
            SlidingMaxAbs,
            EndStopContacts,
            FkFailures,
        ]
    };

    /// The name in `instances.csv`, the specs and `summary.json` (unit last).
    pub const fn name(self) -> &'static str {
        use Metric::*;
        match self {
            MeanAbsErrorSum => "mean_abs_error_sum_mm",
            PeakLegError => "peak_leg_error_mm",
            MaxLegError => "max_leg_error_mm",
            MinLegError => "min_leg_error_mm",
            MeanPower => "mean_power_w",
            PeakTotalPower => "peak_total_power_w",
            MaxActuatorPower => "max_actuator_power_w",
            FocusYield => "focus_yield_fraction",
            MaxPoseErrorX => "max_pose_error_x_mm",
            MaxPoseErrorY => "max_pose_error_y_mm",
            MaxPoseErrorZ => "max_pose_error_z_mm",
            MaxPoseErrorAlpha => "max_pose_error_alpha_deg",
            MaxPoseErrorBeta => "max_pose_error_beta_deg",
            MaxPoseErrorGamma => "max_pose_error_gamma_deg",
            RmsPoseErrorZ => "rms_pose_error_z_mm",
            ChatteringMeanAbsDutyChange => "chattering_mean_abs_duty_change_per_step",
            ChatteringSignReversals => "chattering_duty_sign_reversals_per_s",
            SaturatedFraction => "saturated_fraction",
            SlidingRms => "sliding_rms_s_mm_s",
            SlidingMaxAbs => "sliding_max_abs_s_mm_s",
            EndStopContacts => "end_stop_contacts_count",
            FkFailures => "fk_failures_count",
        }
    }

    /// The unit, spelled for axis labels and the data dictionary.
    pub const fn unit(self) -> &'static str {
        use Metric::*;
        match self {
            MeanAbsErrorSum | PeakLegError | MaxLegError | MinLegError => "mm",
            MaxPoseErrorX | MaxPoseErrorY | MaxPoseErrorZ | RmsPoseErrorZ => "mm",
            MaxPoseErrorAlpha | MaxPoseErrorBeta | MaxPoseErrorGamma => "deg",
            MeanPower | PeakTotalPower | MaxActuatorPower => "W",
            FocusYield => "fraction of frames",
            SaturatedFraction => "fraction of steps",
            ChatteringMeanAbsDutyChange => "duty per control step",
            ChatteringSignReversals => "reversals per s per leg",
            SlidingRms | SlidingMaxAbs => "mm/s",
            EndStopContacts => "contacts",
            FkFailures => "frames",
        }
    }

    /// The metric by its name.
    pub fn find(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The metric an earlier name (before every name carried its unit) now goes by,
    /// for the error that tells a study file's author what to write instead.
    pub fn renamed(old: &str) -> Option<Metric> {
        use Metric::*;
        match old {
            "focus_yield" => Some(FocusYield),
            "end_stop_contacts" => Some(EndStopContacts),
            "fk_failures" => Some(FkFailures),
            _ => None,
        }
    }

    /// Whether it counts events (written as an integer).
    pub const fn is_count(self) -> bool {
        matches!(self, Metric::EndStopContacts | Metric::FkFailures)
    }

    /// Whether a run of `law` measures it: the sliding variable needs a sliding
    /// surface. Where it does not apply, [`Metric::read`] gives 0 (a placeholder, so
    /// that every run's row has the same figures), the CSV files leave the field
    /// empty and the statistics leave it out (the Monte Carlo analysis's `has_metric`:
    /// no distribution, no paired difference, no failure count).
    pub const fn applies_to(self, law: Law) -> bool {
        match self {
            Metric::SlidingRms | Metric::SlidingMaxAbs => law.has_surface(),
            _ => true,
        }
    }

    /// Its value in `m` (NaN for a diverged run: its figures cover only the steps
    /// before it ran away). The sliding variable is 0 for a controller without one.
    pub fn read(self, m: &RunMetrics) -> f64 {
        use Metric::*;
        if m.diverged {
            return f64::NAN;
        }
        let s = m.sliding;
        match self {
            MeanAbsErrorSum => m.mean_abs_error_sum_mm,
            PeakLegError => m.peak_leg_error_mm,
            MaxLegError => m.max_leg_error_mm,
            MinLegError => m.min_leg_error_mm,
            MeanPower => m.mean_power_w,
            PeakTotalPower => m.peak_total_power_w,
            MaxActuatorPower => m.legs.iter().map(|l| l.max_power_w).fold(0.0, f64::max),
            FocusYield => m.focus_yield,
            MaxPoseErrorX => m.max_pose_error.x_mm,
            MaxPoseErrorY => m.max_pose_error.y_mm,
            MaxPoseErrorZ => m.max_pose_error.z_mm,
            MaxPoseErrorAlpha => m.max_pose_error.alpha_deg,
            MaxPoseErrorBeta => m.max_pose_error.beta_deg,
            MaxPoseErrorGamma => m.max_pose_error.gamma_deg,
            RmsPoseErrorZ => m.rms_pose_error.z_mm,
            ChatteringMeanAbsDutyChange => m.chattering.mean_abs_duty_change_per_step,
            ChatteringSignReversals => m.chattering.duty_sign_reversals_per_s,
            SaturatedFraction => m.legs.iter().map(|l| l.saturated_fraction).fold(0.0, f64::max),
            SlidingRms => s.map_or(0.0, |s| s.rms_s_mm_s),
            SlidingMaxAbs => s.map_or(0.0, |s| s.max_abs_s_mm_s),
            EndStopContacts => m.end_stop_contacts as f64,
            FkFailures => m.fk_failures as f64,
        }
    }
}

/// Per-instance metrics, by the names used in `instances.csv` and the specs, in
/// [`Metric::ALL`] order.
pub const METRICS: [&str; Metric::COUNT] = {
    let mut names = [""; Metric::COUNT];
    let mut i = 0;
    while i < Metric::COUNT {
        names[i] = Metric::ALL[i].name();
        i += 1;
    }
    names
};

/// Six pose coordinates in report units.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PoseError {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub alpha_deg: f64,
    pub beta_deg: f64,
    pub gamma_deg: f64,
}

impl PoseError {
    pub fn from_array(a: [f64; 6]) -> Self {
        PoseError {
            x_mm: a[0],
            y_mm: a[1],
            z_mm: a[2],
            alpha_deg: a[3],
            beta_deg: a[4],
            gamma_deg: a[5],
        }
    }
    pub fn to_array(self) -> [f64; 6] {
        [
            self.x_mm,
            self.y_mm,
            self.z_mm,
            self.alpha_deg,
            self.beta_deg,
            self.gamma_deg,
        ]
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LegMetrics {
    /// 1-based leg number.
    pub leg: usize,
    pub max_abs_error_mm: f64,
    pub rms_error_mm: f64,
    pub max_error_mm: f64,
    pub min_error_mm: f64,
    pub mean_power_w: f64,
    pub max_power_w: f64,
    #[serde(rename = "end_stop_contacts_count")]
    pub end_stop_contacts: u32,
    /// Fraction of control steps whose command exceeded full duty.
    pub saturated_fraction: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Chattering {
    /// Mean |Δd_c| per control step, averaged over the legs.
    pub mean_abs_duty_change_per_step: f64,
    /// Duty sign reversals per second, averaged over the legs.
    pub duty_sign_reversals_per_s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Sliding {
    pub mean_abs_s_mm_s: f64,
    pub rms_s_mm_s: f64,
    pub max_abs_s_mm_s: f64,
}

/// The band check of an SMC run (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct BandCheck {
    /// The band on |s_true| (mm/s).
    pub band_mm_s: f64,
    /// Every leg's |s_true| entered the band.
    pub reached: bool,
    /// When the last leg entered it (s); none if one never did.
    pub reach_time_s: Option<f64>,
    /// The largest |s_true| after each leg entered the band, over the legs that did
    /// (mm/s; 0 if none did).
    pub max_abs_s_after_mm_s: f64,
    /// The largest |s_true| from the settling time after entry on, over the legs
    /// (mm/s): what the band's margin is once the entry transient is over.
    pub max_abs_s_settled_mm_s: f64,
    /// Some leg left the band after entering it.
    pub violated: bool,
}

/// The metrics of one run (one platform under one controller).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RunMetrics {
    pub controller: Law,
    pub duration_s: f64,
    #[serde(rename = "control_steps_count")]
    pub control_steps: usize,
    pub mean_abs_error_sum_mm: f64,
    /// Largest |e| over all legs and steps.
    pub peak_leg_error_mm: f64,
    /// Most positive and most negative leg error.
    pub max_leg_error_mm: f64,
    pub min_leg_error_mm: f64,
    pub mean_power_w: f64,
    pub peak_total_power_w: f64,
    /// Fraction of the frames in focus (as [`Metric::FocusYield`] names it).
    #[serde(rename = "focus_yield_fraction")]
    pub focus_yield: f64,
    #[serde(rename = "frames_count")]
    pub frames: usize,
    pub max_pose_error: PoseError,
    pub rms_pose_error: PoseError,
    pub chattering: Chattering,
    pub sliding: Option<Sliding>,
    /// SMC runs with a finite band only.
    pub band: Option<BandCheck>,
    pub legs: Vec<LegMetrics>,
    #[serde(rename = "end_stop_contacts_count")]
    pub end_stop_contacts: u32,
    #[serde(rename = "fk_failures_count")]
    pub fk_failures: u32,
    /// The state became non-finite or ran away; the run stopped at that step.
    pub diverged: bool,
}

/// The raw sums of one instance's run, from which [`Accumulator::finish`] derives
/// the metrics. Every backend fills the same fields: the CPU kernel directly, the GPU
/// through its `#[repr(C)]` mirror.
#[derive(Clone, Debug, PartialEq)]
pub struct Accumulator<T> {
    pub steps: usize,
    pub sum_abs_e: [T; 6],
    pub sum_sq_e: [T; 6],
    pub max_e: [T; 6],
    pub min_e: [T; 6],
    pub sum_power: [T; 6],
    pub max_power: [T; 6],
    pub peak_total_power: T,
    pub sum_abs_dd: [T; 6],
    pub reversals: [u32; 6],
    pub saturated: [u32; 6],
    /// Sums over the six legs.
    pub sum_abs_s: T,
    pub sum_sq_s: T,
    pub max_abs_s: T,
    pub frames: usize,
    pub focused: usize,
    pub max_pose: [T; 6],
    pub sum_sq_pose: [T; 6],
    pub contacts: [u32; 6],
    /// Per leg: the first step with |s_true| ≤ band, or [`NOT_REACHED`].
    pub reach_step: [u32; 6],
    /// Per leg: the largest |s_true| from that step on.
    pub max_s_after: [T; 6],
    /// Per leg: the largest |s_true| from `settle_steps` after that step on.
    pub max_s_settled: [T; 6],
    pub fk_failures: u32,
    pub diverged: bool,
}

impl<T: Real> Default for Accumulator<T> {
    fn default() -> Self {
        let z = [T::zero(); 6];
        Accumulator {
            steps: 0,
            sum_abs_e: z,
            sum_sq_e: z,
            max_e: [T::neg_infinity(); 6],
            min_e: [T::infinity(); 6],
            sum_power: z,
            max_power: z,
            peak_total_power: T::zero(),
            sum_abs_dd: z,
            reversals: [0; 6],
            saturated: [0; 6],
            sum_abs_s: T::zero(),
            sum_sq_s: T::zero(),
            max_abs_s: T::zero(),
            frames: 0,
            focused: 0,
            max_pose: z,
            sum_sq_pose: z,
            contacts: [0; 6],
            reach_step: [NOT_REACHED; 6],
            max_s_after: z,
            max_s_settled: z,
            fk_failures: 0,
            diverged: false,
        }
    }
}

impl<T: Real> Accumulator<T> {
    /// The metrics of this run of `run`.
    pub fn finish(&self, run: &RunSpec) -> RunMetrics {
        let controller = run.controller.law();
        let dt_s = run.dt_s;
        let n = self.steps.max(1) as f64;
        let mm = |v: T| v.f64() * 1e3;
        let mut legs = Vec::with_capacity(6);
        let mut sum_abs = 0.0;
        let mut mean_power = 0.0;
        let (mut dd, mut rev) = (0.0, 0.0);
        for i in 0..6 {
            sum_abs += self.sum_abs_e[i].f64();
            mean_power += self.sum_power[i].f64() / n;
            dd += self.sum_abs_dd[i].f64() / (n - 1.0).max(1.0) / 6.0;
            rev += self.reversals[i] as f64 / (n * dt_s) / 6.0;
            legs.push(LegMetrics {
                leg: i + 1,
                max_abs_error_mm: mm(self.max_e[i].abs().max(self.min_e[i].abs())),
                rms_error_mm: (self.sum_sq_e[i].f64() / n).sqrt() * 1e3,
                max_error_mm: mm(self.max_e[i]),
                min_error_mm: mm(self.min_e[i]),
                mean_power_w: self.sum_power[i].f64() / n,
                max_power_w: self.max_power[i].f64(),
                end_stop_contacts: self.contacts[i],
                saturated_fraction: self.saturated[i] as f64 / n,
            });
        }
        let frames = self.frames.max(1) as f64;
        let good = (self.frames - self.fk_failures as usize).max(1) as f64;
        let pose_units = |v: [f64; 6]| {
            PoseError::from_array([
                v[0] * 1e3,
                v[1] * 1e3,
                v[2] * 1e3,
                v[3].to_degrees(),
                v[4].to_degrees(),
                v[5].to_degrees(),
            ])
        };
        let sliding = controller.has_surface().then(|| Sliding {
            mean_abs_s_mm_s: self.sum_abs_s.f64() / (6.0 * n) * 1e3,
            rms_s_mm_s: (self.sum_sq_s.f64() / (6.0 * n)).sqrt() * 1e3,
            max_abs_s_mm_s: self.max_abs_s.f64() * 1e3,
        });
        let band = (controller.has_surface() && run.band_m_s.is_finite()).then(|| {
            let reached = self.reach_step.iter().all(|&k| k != NOT_REACHED);
            let last = self.reach_step.iter().copied().max().unwrap_or(NOT_REACHED);
            let after = (0..6)
                .filter(|&i| self.reach_step[i] != NOT_REACHED)
                .map(|i| self.max_s_after[i].f64())
                .fold(0.0, f64::max);
            // compared at the run's precision, as the kernel compared on entry
            let band_t = T::c(run.band_m_s);
            let violated = (0..6).any(|i| self.reach_step[i] != NOT_REACHED && self.max_s_after[i] > band_t);
            BandCheck {
                band_mm_s: run.band_m_s * 1e3,
                reached,
                reach_time_s: reached.then_some(last as f64 * dt_s),
                max_abs_s_after_mm_s: after * 1e3,
                max_abs_s_settled_mm_s: (0..6)
                    .filter(|&i| self.reach_step[i] != NOT_REACHED)
                    .map(|i| self.max_s_settled[i].f64())
                    .fold(0.0, f64::max)
                    * 1e3,
                violated,
            }
        });
        RunMetrics {
            controller,
            duration_s: self.steps as f64 * dt_s,
            control_steps: self.steps,
            mean_abs_error_sum_mm: sum_abs / n * 1e3,
            peak_leg_error_mm: legs.iter().map(|l| l.max_abs_error_mm).fold(0.0, f64::max),
            max_leg_error_mm: legs
                .iter()
                .map(|l| l.max_error_mm)
                .fold(f64::NEG_INFINITY, f64::max),
            min_leg_error_mm: legs.iter().map(|l| l.min_error_mm).fold(f64::INFINITY, f64::min),
            mean_power_w: mean_power,
            peak_total_power_w: self.peak_total_power.f64(),
            focus_yield: self.focused as f64 / frames,
            frames: self.frames,
            max_pose_error: pose_units(self.max_pose.map(|v| v.f64())),
            rms_pose_error: pose_units(self.sum_sq_pose.map(|v| (v.f64() / good).sqrt())),
            chattering: Chattering {
                mean_abs_duty_change_per_step: dd,
                duty_sign_reversals_per_s: rev,
            },
            sliding,
            band,
            legs,
            end_stop_contacts: self.contacts.iter().sum(),
            fk_failures: self.fk_failures,
            diverged: self.diverged,
        }
    }
}

#[cfg(test)]
mod registry_tests {
    use super::*;

    /// Names are unique, carry a unit suffix or are a dimensionless count or fraction,
    /// and each one finds its metric again.
    #[test]
    fn every_metric_has_one_name_and_a_unit() {
        for (i, m) in Metric::ALL.iter().enumerate() {
            assert_eq!(METRICS[i], m.name());
            assert_eq!(Metric::find(m.name()), Some(*m));
            assert!(!m.unit().is_empty(), "{}", m.name());
            assert_eq!(Metric::ALL.iter().filter(|o| o.name() == m.name()).count(), 1);
        }
        assert_eq!(Metric::find("no_such_metric"), None);
    }
}
