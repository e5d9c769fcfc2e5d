//! Study files: TOML parsed into a raw form, then validated into a typed [`Study`].
//!
//! Parsing rejects unknown keys and wrong types (with the line and column); validation
//! rejects non-physical values (a mass ≤ 0, a platform radius ≥ the base radius, …).
//! Every error names the file, the field, the reason and, where there is one, the fix.
//! Units are in the key names: `_mm`, `_deg`, `_kg`, `_n`, `_s`, `_hz`, `_w`, …

pub mod budget;
pub mod calibration;
pub mod controllers;
pub mod gain_study;
pub mod inherit;
pub mod input;
pub mod sampling;
pub mod template;
pub mod uncertainty;

use crate::kernel::{InstanceSpec, LegSpec, RunSpec, Scenario};
use crate::model::controller::Law;
use crate::model::friction::{FrictionError, FrictionParams, ScrewError, ScrewThread};
use crate::model::geometry::{Geometry, JointLayout};
use crate::model::kinematics::{self, Pose};
use crate::model::plant::{Actuator, DriveError, DriveParams};
use crate::model::trajectory::{self, InspectionPath, PathError, PoseSpline, Setpoints, Trajectory};
pub use controllers::{NamedController, RawController, RawControllers};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A study file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("{path}: cannot read the study file: {cause}")]
    Io { path: PathBuf, cause: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {}", .problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("\n  "))]
    Invalid {
        path: PathBuf,
        problems: Vec<FieldProblem>,
    },
    #[error("{path}: the trajectory cannot be followed: {cause}")]
    Trajectory { path: PathBuf, cause: PathError },
    /// An `extends` chain that cannot be resolved (see [`inherit`]).
    #[error("{path}: {message}")]
    Extends { path: PathBuf, message: String },
    /// A study file that is not a regular file of bounded size ([`input::read_input`]).
    #[error(transparent)]
    Input(input::InputError),
}

/// One field that failed validation.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FieldProblem {
    /// Dotted path, e.g. `actuator.mass_kg`.
    pub field: String,
    pub reason: String,
    pub fix: String,
}

impl std::fmt::Display for FieldProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "field `{}`: {} (fix: {})", self.field, self.reason, self.fix)
    }
}

// ---------------------------------------------------------------- raw form

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawStudy {
    pub study: RawMeta,
    pub geometry: RawGeometry,
    pub actuator: RawActuator,
    pub payload: RawPayload,
    pub disturbance: RawDisturbance,
    /// The actuators' dry friction and screw efficiencies (absent: none, the plant is
    /// only viscous).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction: Option<RawFriction>,
    /// Where the legs stand at t = 0 relative to the path's first set-points (absent:
    /// exactly on them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial: Option<RawInitial>,
    pub sensor: RawSensor,
    pub simulation: RawSimulation,
    pub trajectory: RawTrajectory,
    pub controllers: RawControllers,
    pub focus: RawFocus,
    #[serde(default)]
    pub paper: Option<PaperFigures>,
    /// Monte Carlo settings (instances, sampler, failure specs), for robustness studies.
    #[serde(default)]
    pub montecarlo: Option<crate::study::uncertainty::RawMonteCarlo>,
    /// Uncertain parameters: `[uncertainty.<section>] <key> = { … }`.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub uncertainty: crate::study::uncertainty::RawUncertainty,
    /// Controller gains to sweep: `[sweep] "controllers.smc.eta" = [0.1, 0.2]`.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub sweep: crate::study::uncertainty::RawSweep,
    /// Gain studies (at most one): η against its bound, the chattering grid, gain
    /// tolerance ranges (`[gain_margin]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub switching_gain: Option<crate::study::gain_study::RawSwitchingGain>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chattering: Option<crate::study::gain_study::RawChattering>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_margin: Option<crate::study::gain_study::RawGainMargin>,
    /// What `hexrobust calibrate` fits (absent: every structure, equal weights).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<crate::study::calibration::RawCalibration>,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawMeta {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Dotted names of the fields whose values are calibrations (fitted to the paper's
    /// figures) rather than sourced or chosen; the report marks them.
    #[serde(default)]
    pub calibrated: Vec<String>,
}

/// `[geometry]`: the joints in one of two forms — the paper's symmetric layout
/// (`r_base_mm`, `r_platform_mm`, `theta_base_deg`, `theta_platform_deg`) or six base
/// and six platform joints (`base_joints_mm`, `platform_joints_mm`) — and the home
/// height and stroke.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawGeometry {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_base_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_platform_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_base_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_platform_deg: Option<f64>,
    /// Base joints `[x, y, z]` in frame B (mm), legs 1 to 6.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_joints_mm: Option<Vec<Vec<f64>>>,
    /// Platform joints `[x, y, z]` in frame P (mm), legs 1 to 6.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub platform_joints_mm: Option<Vec<Vec<f64>>>,
    pub home_height_mm: f64,
    pub stroke_min_mm: f64,
    pub stroke_max_mm: f64,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawActuator {
    pub mass_kg: f64,
    pub damping_n_s_per_m: f64,
    pub stiffness_n_per_m: f64,
    pub force_max_n: f64,
    pub power_max_w: f64,
    /// The PWM stage's deadband δ, a fraction of full duty in [0, 1) (absent: 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pwm_deadband: Option<f64>,
    /// The motor's electrical time constant L/R (ms; absent: 0, an instantaneous drive).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub electrical_time_constant_ms: Option<f64>,
    /// The lost motion between screw and nut (mm; absent: 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backlash_mm: Option<f64>,
}

impl RawActuator {
    /// The drive elements in SI units (absent keys: none).
    pub fn drive(&self) -> DriveParams {
        DriveParams {
            pwm_deadband: self.pwm_deadband.unwrap_or(0.0),
            electrical_time_constant_s: self.electrical_time_constant_ms.unwrap_or(0.0) * 1e-3,
            backlash_m: self.backlash_mm.unwrap_or(0.0) * 1e-3,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawPayload {
    pub mass_kg: f64,
    pub com_offset_mm: [f64; 3],
    pub gravity_m_s2: f64,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawDisturbance {
    pub amplitude_n: f64,
    pub frequency_hz: f64,
}

/// `[friction]`: every leg's dry friction and its lead screw
/// ([`crate::model::friction`]): the screw as a data sheet gives it in
/// `[friction.screw]` (the efficiencies derived), or its two efficiencies directly (a
/// pair that some sliding screw has).
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawFriction {
    /// Coulomb (sliding) friction F_c (N).
    pub coulomb_n: f64,
    /// Static (breakaway) friction F_s ≥ F_c (N).
    pub breakaway_n: f64,
    /// Stribeck velocity v_s (mm/s).
    pub stribeck_velocity_mm_s: f64,
    /// The screw's forward efficiency η_f in (0, 1] (not with `[friction.screw]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub forward_efficiency: Option<f64>,
    /// The screw's back-drive efficiency η_b ≤ η_f (≤ 0: self-locking; not with
    /// `[friction.screw]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backdrive_efficiency: Option<f64>,
    /// The lead screw's thread, from which both efficiencies are derived.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub screw: Option<RawScrew>,
}

/// `[friction.screw]`: a sliding lead screw as its data sheet gives it
/// ([`ScrewThread`]): the lead, one of the mean diameter and the lead angle, one of
/// the flank friction coefficient and the friction angle, and the flank half-angle.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawScrew {
    /// Advance per turn L (mm).
    pub lead_mm: f64,
    /// Mean (pitch) diameter d_m (mm); or `lead_angle_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_diameter_mm: Option<f64>,
    /// Lead angle λ, tan λ = L / (π d_m) (degrees); or `mean_diameter_mm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lead_angle_deg: Option<f64>,
    /// Flank friction coefficient μ; or `friction_angle_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction_coefficient: Option<f64>,
    /// Flank friction angle atan μ (degrees); or `friction_coefficient`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub friction_angle_deg: Option<f64>,
    /// Flank half-angle α (degrees): 14.5 acme (the default), 15 metric trapezoidal,
    /// 0 square.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thread_half_angle_deg: Option<f64>,
}

/// The flank half-angle of an acme thread, `[friction.screw]`'s default (degrees).
pub const ACME_HALF_ANGLE_DEG: f64 = 14.5;

impl RawScrew {
    /// The thread, in SI units, if one of each alternative pair is given (values are
    /// checked by [`ScrewThread::validate`]).
    pub fn thread(&self) -> Option<ScrewThread> {
        let mu = match (self.friction_coefficient, self.friction_angle_deg) {
            (Some(mu), None) => mu,
            (None, Some(phi)) => phi.to_radians().tan(),
            _ => return None,
        };
        let alpha = self
            .thread_half_angle_deg
            .unwrap_or(ACME_HALF_ANGLE_DEG)
            .to_radians();
        let lead_m = self.lead_mm * 1e-3;
        match (self.mean_diameter_mm, self.lead_angle_deg) {
            (Some(d), None) => Some(ScrewThread {
                lead_m,
                mean_diameter_m: d * 1e-3,
                flank_friction_coefficient: mu,
                thread_half_angle_rad: alpha,
            }),
            (None, Some(lam)) => Some(ScrewThread::from_lead_angle(lead_m, lam.to_radians(), mu, alpha)),
            _ => None,
        }
    }
}

impl RawFriction {
    /// In SI units: the efficiencies derived from `[friction.screw]` when it is given
    /// (and can be built), else as written (a missing one counts as the ideal 1).
    pub fn params(&self) -> FrictionParams {
        let v_s = self.stribeck_velocity_mm_s * 1e-3;
        match self.screw.as_ref().and_then(RawScrew::thread) {
            Some(t) => t.friction_params(self.coulomb_n, self.breakaway_n, v_s),
            None => FrictionParams {
                coulomb_n: self.coulomb_n,
                breakaway_n: self.breakaway_n,
                stribeck_velocity_m_s: v_s,
                forward_efficiency: self.forward_efficiency.unwrap_or(1.0),
                backdrive_efficiency: self.backdrive_efficiency.unwrap_or(1.0),
            },
        }
    }
}

/// `[initial]`: the platform's state at t = 0 relative to the path's first set-point.
/// Both forms may be given; their leg offsets add. The legs start at rest relative to
/// the path (at its first set-point's velocity), the sensor's filter as if it had
/// been reading the offset position, the controllers' integrators at zero.
#[derive(Clone, Debug, Default, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawInitial {
    /// Each leg's extension at t = 0 minus its first set-point (mm), legs 1 to 6.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leg_offsets_mm: Option<[f64; 6]>,
    /// The platform's initial position minus the path's first position `[x, y, z]`
    /// (mm), turned into leg offsets by inverse kinematics at t = 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_offset_mm: Option<[f64; 3]>,
    /// The platform's initial orientation minus the path's first orientation
    /// `[α, β, γ]` (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_offset_deg: Option<[f64; 3]>,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawSensor {
    pub resolution_bits: u32,
    pub noise_counts: f64,
    pub velocity_cutoff_hz: f64,
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawSimulation {
    pub control_rate_hz: f64,
    pub log_rate_hz: f64,
    pub substeps: u32,
    pub seed: u32,
}

/// `[trajectory]`: the inspection path's keys, or `csv`, a file of poses over time.
#[derive(Clone, Debug, Default, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawTrajectory {
    /// A CSV of poses (columns [`trajectory::POSE_CSV_COLUMNS`]), relative to the
    /// directory of the study file that gives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub csv: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_x_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_y_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_z_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_deg: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hold_start_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_length_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_speed_mm_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_blend_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_step_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_speed_mm_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_blend_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hold_between_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hold_end_s: Option<f64>,
}

/// The keys of the inspection path, as `[trajectory]` names them.
pub const INSPECTION_KEYS: [&str; 13] = [
    "start_x_mm",
    "start_y_mm",
    "start_z_mm",
    "orientation_deg",
    "hold_start_s",
    "sweep_length_mm",
    "sweep_speed_mm_s",
    "sweep_blend_s",
    "z_step_mm",
    "z_speed_mm_s",
    "z_blend_s",
    "hold_between_s",
    "hold_end_s",
];

/// The inspection path's keys, every one given.
struct InspectionFields {
    start_x_mm: f64,
    start_y_mm: f64,
    start_z_mm: f64,
    orientation_deg: [f64; 3],
    hold_start_s: f64,
    sweep_length_mm: f64,
    sweep_speed_mm_s: f64,
    sweep_blend_s: f64,
    z_step_mm: f64,
    z_speed_mm_s: f64,
    z_blend_s: f64,
    hold_between_s: f64,
    hold_end_s: f64,
}

impl RawTrajectory {
    /// Which of [`INSPECTION_KEYS`] are given, in that order.
    fn inspection_given(&self) -> [bool; 13] {
        [
            self.start_x_mm.is_some(),
            self.start_y_mm.is_some(),
            self.start_z_mm.is_some(),
            self.orientation_deg.is_some(),
            self.hold_start_s.is_some(),
            self.sweep_length_mm.is_some(),
            self.sweep_speed_mm_s.is_some(),
            self.sweep_blend_s.is_some(),
            self.z_step_mm.is_some(),
            self.z_speed_mm_s.is_some(),
            self.z_blend_s.is_some(),
            self.hold_between_s.is_some(),
            self.hold_end_s.is_some(),
        ]
    }

    fn inspection(&self) -> Option<InspectionFields> {
        Some(InspectionFields {
            start_x_mm: self.start_x_mm?,
            start_y_mm: self.start_y_mm?,
            start_z_mm: self.start_z_mm?,
            orientation_deg: self.orientation_deg?,
            hold_start_s: self.hold_start_s?,
            sweep_length_mm: self.sweep_length_mm?,
            sweep_speed_mm_s: self.sweep_speed_mm_s?,
            sweep_blend_s: self.sweep_blend_s?,
            z_step_mm: self.z_step_mm?,
            z_speed_mm_s: self.z_speed_mm_s?,
            z_blend_s: self.z_blend_s?,
            hold_between_s: self.hold_between_s?,
            hold_end_s: self.hold_end_s?,
        })
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawFocus {
    pub z_tolerance_mm: f64,
}

/// The paper's headline figures, for the comparison table.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PaperFigures {
    pub pi_mean_abs_error_sum_mm: f64,
    pub smc_mean_abs_error_sum_mm: f64,
    pub pi_peak_leg_error_mm: f64,
    pub smc_peak_leg_error_mm: f64,
    pub pi_mean_power_w: f64,
    pub smc_mean_power_w: f64,
}

// ---------------------------------------------------------------- typed form

/// A validated study, in SI units inside.
#[derive(Clone, Debug)]
pub struct Study {
    pub source: PathBuf,
    pub name: String,
    pub description: String,
    /// The study as written (after `extends` and `--set`), kept to record the input
    /// (a shard stores it, `summary.json` echoes it) and to derive a sweep point's
    /// study; every value a run or a report uses is read from the typed fields below.
    pub(crate) written: RawStudy,
    /// Dotted names of the fields that are calibrations (`study.calibrated`).
    pub calibrated: Vec<String>,
    /// The study's controllers, in the order the study gives them.
    pub controllers: Vec<NamedController>,
    pub geometry: Geometry,
    /// The nominal actuator: the controllers' model and, in this study, the plant.
    pub actuator: Actuator<f64>,
    pub power_max_w: f64,
    pub payload_kg: f64,
    pub com_offset_m: [f64; 3],
    pub gravity_m_s2: f64,
    pub disturbance_amplitude_n: f64,
    pub disturbance_frequency_hz: f64,
    /// Every leg's dry friction and screw efficiencies ([`FrictionParams::none`] when
    /// the study has no `[friction]`).
    pub friction: FrictionParams,
    /// Each leg's extension at t = 0 minus its first set-point (m), from `[initial]`
    /// (zeros without one): the leg offsets and the pose offset's, added.
    pub initial_offsets_m: [f64; 6],
    /// Every leg's PWM deadband, electrical lag and backlash ([`DriveParams::none`]
    /// when `[actuator]` gives none).
    pub drive: DriveParams,
    /// Each leg's first set-point, as an extension from full retraction (m): where the
    /// initial offsets are measured from, for the stroke check of sampled offsets.
    pub initial_setpoints_m: [f64; 6],
    /// The lead screw's thread when the study gives `[friction.screw]` (its lead,
    /// `lead_m`, is what the rotor's inertia is reflected through); the plant uses only
    /// the efficiencies derived from it, in `friction`.
    pub screw: Option<ScrewThread>,
    /// One line for each nominal value outside its documented physical range
    /// ([`crate::model::ranges`]): printed by `validate` and `run`, listed in the
    /// report. Not errors.
    pub notices: Vec<String>,
    pub sensor_bits: u32,
    pub sensor_noise_counts: f64,
    pub velocity_cutoff_hz: f64,
    pub dt_s: f64,
    pub log_every: usize,
    pub substeps: u32,
    pub seed: u32,
    /// The path the platform follows.
    pub path: StudyPath,
    pub focus_tol_m: f64,
    /// The same tolerance as written (mm), for labels.
    pub focus_tol_mm: f64,
    /// The leg stroke as written (mm): shortest and longest leg.
    pub stroke_mm: [f64; 2],
    pub paper: Option<PaperFigures>,
    /// The validated `[montecarlo]` and `[uncertainty]`, when the study has them.
    pub montecarlo: Option<crate::study::uncertainty::MonteCarlo>,
    /// The validated `[sweep]` axes (empty: no sweep).
    pub sweep: Vec<crate::study::uncertainty::SweepAxis>,
    /// The validated gain study, if the study is one.
    pub gain_study: Option<crate::study::gain_study::GainStudy>,
    /// Why the study's `[paper]` and `study.calibrated` were not carried from the file
    /// that states them (see [`inherit`]'s "The paper's claims"), when they were not.
    pub claims_note: Option<String>,
}

/// A study's path: the paper's inspection path from its parameters, or poses read from
/// a CSV.
#[derive(Clone, Debug)]
pub enum StudyPath {
    Inspection(InspectionPath),
    Csv {
        /// The file, as the study resolved it (for messages and the report).
        file: PathBuf,
        spline: PoseSpline,
        /// SHA-256 (lower-case hex) of the file's text as read, so that a report's
        /// provenance changes when the poses do although the study names the same file.
        sha256: String,
    },
}

impl StudyPath {
    /// The path as the set-points are computed from it.
    pub fn trajectory(&self) -> Trajectory {
        match self {
            StudyPath::Inspection(p) => p.path().into(),
            StudyPath::Csv { spline, .. } => Trajectory::Poses(spline.clone()),
        }
    }

    /// Its duration (s).
    pub fn duration_s(&self) -> f64 {
        match self {
            StudyPath::Inspection(p) => p.path().duration_s,
            StudyPath::Csv { spline, .. } => spline.duration_s(),
        }
    }
}

struct Check {
    problems: Vec<FieldProblem>,
}

impl Check {
    fn fail(&mut self, field: &str, reason: String, fix: &str) {
        self.problems.push(FieldProblem {
            field: field.into(),
            reason,
            fix: fix.into(),
        });
    }
    fn finite(&mut self, field: &str, v: f64) -> bool {
        if v.is_finite() {
            true
        } else {
            self.fail(
                field,
                format!("{v} is not a finite number"),
                "give a finite number",
            );
            false
        }
    }
    fn positive(&mut self, field: &str, v: f64) {
        if self.finite(field, v) && v <= 0.0 {
            self.fail(
                field,
                format!("{v} must be greater than 0"),
                "give a positive value",
            );
        }
    }
    fn non_negative(&mut self, field: &str, v: f64) {
        if self.finite(field, v) && v < 0.0 {
            self.fail(
                field,
                format!("{v} must not be negative"),
                "give 0 or a positive value",
            );
        }
    }
    fn range(&mut self, field: &str, v: f64, lo: f64, hi: f64, fix: &str) {
        if self.finite(field, v) && !(lo..=hi).contains(&v) {
            self.fail(field, format!("{v} is outside [{lo}, {hi}]"), fix);
        }
    }
}

impl Study {
    /// Reads, parses and validates a study file (resolving its `extends` chain, see
    /// [`inherit`]).
    pub fn load(path: &Path) -> Result<Study, StudyError> {
        Study::load_with(path, &[])
    }

    /// Reads a study file and applies `--set section.key=value` overrides to the merged
    /// study (after its `extends` chain is resolved) before validation. A value is read
    /// as a TOML literal (`0.5`, `"sign"`, `[0, 0, 40]`); the key must already be in
    /// the study (its own file or a parent), so a typo cannot add a field silently.
    pub fn load_with(path: &Path, overrides: &[String]) -> Result<Study, StudyError> {
        let text = input::read_input_text(path, input::MAX_STUDY_BYTES, "a study file")?;
        Study::parse_with(&text, path, overrides)
    }

    /// Parses and validates study text; `path` names it in errors, and its directory is
    /// where an `extends` parent is looked up (a bare file name: the current directory).
    pub fn parse(text: &str, path: &Path) -> Result<Study, StudyError> {
        Study::parse_with(text, path, &[])
    }

    fn parse_with(text: &str, path: &Path, overrides: &[String]) -> Result<Study, StudyError> {
        let resolved = inherit::resolve(text, path)?;
        let mut claims_note = None;
        let parse_err = |message: String| StudyError::Parse {
            path: path.into(),
            message,
        };
        let nested = {
            let mut probe = resolved.doc.clone();
            flatten_uncertainty(&mut probe)
        };
        let raw: RawStudy = if !resolved.extends() && overrides.is_empty() && !nested {
            // from the text itself, so that errors give the line and column
            toml::from_str(text).map_err(|e| parse_err(toml_message(&e, Some(text), None)))?
        } else {
            let mut doc = toml::Value::Table(resolved.doc.clone());
            apply_overrides(&mut doc, overrides, path)?;
            let set: Vec<&str> = overrides
                .iter()
                .map(|o| o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim())
                .collect();
            if let toml::Value::Table(t) = &mut doc {
                claims_note = resolved.carry_claims(t, &set);
                relocate_inherited_csv(&resolved, t, path, &set);
                flatten_uncertainty(t);
            }
            let mut context = String::new();
            if resolved.extends() {
                let chain: Vec<String> = resolved.files().map(|p| p.display().to_string()).collect();
                context = format!("in the merged study ({}): ", chain.join(" extends "));
            }
            if !overrides.is_empty() {
                context.push_str("after --set: ");
            }
            doc.clone().try_into().map_err(|e: toml::de::Error| {
                parse_err(format!("{context}{}", toml_message(&e, None, Some(&doc))))
            })?
        };
        let study = Study::validate(raw, path).map_err(|e| match e {
            StudyError::Invalid { path, mut problems } if resolved.extends() => {
                for p in &mut problems {
                    let set = overrides.iter().any(|o| {
                        let key = o.split_once('=').map_or(o.as_str(), |(k, _)| k).trim();
                        p.field == key || p.field.starts_with(&format!("{key}."))
                    });
                    if let Some(parent) = resolved.inherited_from(&p.field).filter(|_| !set) {
                        p.reason = format!("{}, inherited from {}", p.reason, parent.display());
                    }
                }
                StudyError::Invalid { path, problems }
            }
            other => other,
        })?;
        Ok(Study { claims_note, ..study })
    }

    /// Validates the raw form; every problem found is reported, not just the first.
    pub fn validate(raw: RawStudy, path: &Path) -> Result<Study, StudyError> {
        let mut c = Check { problems: Vec::new() };
        // Every float of the file, by its dotted path: TOML allows `nan` and `inf`.
        let tree = toml::Value::try_from(&raw).ok();
        let non_finite: Vec<FieldProblem> = tree
            .as_ref()
            .map(non_finite_fields)
            .unwrap_or_default()
            .into_iter()
            .map(|(field, v)| {
                if v.is_finite() {
                    FieldProblem {
                        field,
                        reason: format!(
                            "{} is beyond ±{MAX_MAGNITUDE:e}, larger than any quantity of a study",
                            short(v)
                        ),
                        fix: "give a value in the field's unit (see the key's suffix), of a physical size"
                            .into(),
                    }
                } else {
                    FieldProblem {
                        field,
                        reason: format!("{v} is not a finite number"),
                        fix: "give a finite number (TOML's `nan` and `inf` are not values of a study)".into(),
                    }
                }
            })
            .collect();
        if let Some(why) = study_name_problem(&raw.study.name) {
            c.fail(
                "study.name",
                why,
                "a plain name such as `robustness` (it names the report directory under reports/)",
            );
        }
        let g = &raw.geometry;
        let mm = 1e-3;
        let layout = validate_layout(g, &mut c);
        // a layout that could not be built (a joint not a finite number, a list of the
        // wrong length) is not checked further: its stand-in joints would give bogus
        // distances
        let layout_built = layout.is_some();
        c.positive("geometry.home_height_mm", g.home_height_mm);
        c.positive("geometry.stroke_min_mm", g.stroke_min_mm);
        c.positive("geometry.stroke_max_mm", g.stroke_max_mm);
        if g.stroke_max_mm <= g.stroke_min_mm {
            c.fail(
                "geometry.stroke_max_mm",
                format!(
                    "{} mm is not above stroke_min_mm = {} mm",
                    g.stroke_max_mm, g.stroke_min_mm
                ),
                "give the fully extended leg length, larger than the fully retracted one",
            );
        }
        let geometry = Geometry {
            layout: layout.unwrap_or(JointLayout::Explicit {
                base_m: [[0.0; 3]; 6],
                platform_m: [[0.0; 3]; 6],
            }),
            home_height_m: g.home_height_mm * mm,
            stroke_min_m: g.stroke_min_mm * mm,
            stroke_max_m: g.stroke_max_mm * mm,
        };
        if layout_built && c.problems.iter().all(|p| !p.field.starts_with("geometry")) {
            check_joints_and_home(&geometry, g, &mut c);
        }
        let a = &raw.actuator;
        c.positive("actuator.mass_kg", a.mass_kg);
        c.positive("actuator.damping_n_s_per_m", a.damping_n_s_per_m);
        c.non_negative("actuator.stiffness_n_per_m", a.stiffness_n_per_m);
        c.positive("actuator.force_max_n", a.force_max_n);
        c.positive("actuator.power_max_w", a.power_max_w);
        let drive = a.drive();
        if let Err(e) = drive.validate() {
            let (field, fix) = match e {
                DriveError::Deadband(_) => (
                    "actuator.pwm_deadband",
                    "give the fraction of full duty the PWM stage loses, in [0, 1) (e.g. 0.05; 0 for none)",
                ),
                DriveError::TimeConstant(_) => (
                    "actuator.electrical_time_constant_ms",
                    "give the motor's L/R in ms, 0 or more (e.g. 1 ms; 0 for an instantaneous drive)",
                ),
                DriveError::Backlash(_) => (
                    "actuator.backlash_mm",
                    "give the lost motion between screw and nut in mm, 0 or more (e.g. 0.1)",
                ),
            };
            c.fail(field, e.to_string(), fix);
        }
        let p = &raw.payload;
        c.non_negative("payload.mass_kg", p.mass_kg);
        for (i, v) in p.com_offset_mm.iter().enumerate() {
            c.finite(&format!("payload.com_offset_mm[{i}]"), *v);
        }
        c.non_negative("payload.gravity_m_s2", p.gravity_m_s2);
        let (friction, screw) = validate_friction(raw.friction.as_ref(), &mut c);
        c.non_negative("disturbance.amplitude_n", raw.disturbance.amplitude_n);
        c.non_negative("disturbance.frequency_hz", raw.disturbance.frequency_hz);
        let s = &raw.sensor;
        if !(2..=24).contains(&s.resolution_bits) {
            c.fail(
                "sensor.resolution_bits",
                format!("{} is outside [2, 24]", s.resolution_bits),
                "the paper's sensor is read as 12-bit counts: give 12",
            );
        }
        c.non_negative("sensor.noise_counts", s.noise_counts);
        let sim = &raw.simulation;
        c.positive("simulation.control_rate_hz", sim.control_rate_hz);
        c.positive("simulation.log_rate_hz", sim.log_rate_hz);
        c.positive("sensor.velocity_cutoff_hz", s.velocity_cutoff_hz);
        if s.velocity_cutoff_hz.is_finite()
            && sim.control_rate_hz.is_finite()
            && s.velocity_cutoff_hz >= sim.control_rate_hz / 2.0
        {
            c.fail(
                "sensor.velocity_cutoff_hz",
                format!(
                    "{} Hz is not below the Nyquist rate {} Hz",
                    s.velocity_cutoff_hz,
                    sim.control_rate_hz / 2.0
                ),
                "give a cutoff well below half the control rate",
            );
        }
        let ratio = sim.control_rate_hz / sim.log_rate_hz;
        if sim.log_rate_hz > 0.0 && ((ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0) {
            c.fail(
                "simulation.log_rate_hz",
                format!(
                    "{} Hz does not divide the control rate {} Hz",
                    sim.log_rate_hz, sim.control_rate_hz
                ),
                "give a log rate that divides the control rate (50 Hz at 1 kHz)",
            );
        }
        if !(1..=4096).contains(&sim.substeps) {
            c.fail(
                "simulation.substeps",
                format!("{} is outside [1, 4096]", sim.substeps),
                "give the number of RK4 steps per control period, e.g. 8",
            );
        }
        let t = &raw.trajectory;
        let given = t.inspection_given();
        let inspection = t.inspection();
        match (&t.csv, given.iter().filter(|g| **g).count()) {
            (Some(_), 0) => {}
            (Some(_), _) => c.fail(
                "trajectory.csv",
                format!(
                    "a CSV path beside the inspection path's keys ({})",
                    INSPECTION_KEYS
                        .iter()
                        .zip(given)
                        .filter(|(_, g)| *g)
                        .map(|(k, _)| *k)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                "give either `csv` or the inspection path's keys; a study that extends one with the other form starts with `unset = [\"trajectory\"]`",
            ),
            (None, _) if inspection.is_none() => {
                let missing: Vec<&str> = INSPECTION_KEYS
                    .iter()
                    .zip(given)
                    .filter(|(_, g)| !*g)
                    .map(|(k, _)| *k)
                    .collect();
                c.fail(
                    &format!("trajectory.{}", missing[0]),
                    format!("missing: the inspection path needs {}", missing.join(", ")),
                    "give every key of the inspection path (see `hexrobust init`), or `csv = \"poses.csv\"` for a path of your own",
                );
            }
            (None, _) => {}
        }
        if let Some(t) = &inspection {
            validate_inspection(t, &mut c);
        }
        let csv_path = t.csv.as_ref().filter(|_| inspection.is_none()).and_then(|f| {
            let file = csv_file(path, f);
            // the text, and the poses and spline parsed from it, held at once
            let size = std::fs::metadata(&file).map_or(0, |m| m.len());
            let fits = budget::check(budget::Need::new(
                file.display().to_string(),
                size,
                "byte of the file",
                input::TRAJECTORY_BYTES_PER_BYTE,
            ))
            .map_err(|e| (e.to_string(), "give a shorter path of poses, or pass --memory SIZE".to_string()));
            let read = fits.and_then(|()| {
                input::read_input_text(&file, input::MAX_TRAJECTORY_CSV_BYTES, "the trajectory CSV (a file of poses)")
                    .map_err(|e| {
                        (
                            e.to_string(),
                            "give the path of the CSV of poses, relative to the directory of the study file that names it".to_string(),
                        )
                    })
            });
            match read.and_then(|text| {
                let sha256 = sha256_hex(text.as_bytes());
                trajectory::read_pose_csv(&text)
                    .map(|spline| (spline, sha256))
                    .map_err(|e| (format!("{}: {e}", file.display()), e.fix()))
            }) {
                Ok((spline, sha256)) => Some(StudyPath::Csv { file, spline, sha256 }),
                Err((reason, fix)) => {
                    c.fail("trajectory.csv", reason, &fix);
                    None
                }
            }
        });
        let nominal_model = Actuator {
            m: a.mass_kg,
            b: a.damping_n_s_per_m,
            k: a.stiffness_n_per_m,
            f_max: a.force_max_n,
        };
        let controllers = controllers::validate(&raw.controllers, nominal_model, &mut c.problems);
        c.positive("focus.z_tolerance_mm", raw.focus.z_tolerance_mm);
        let stroke_mm = g.stroke_max_mm - g.stroke_min_mm;
        if raw.focus.z_tolerance_mm.is_finite()
            && stroke_mm.is_finite()
            && raw.focus.z_tolerance_mm > stroke_mm
        {
            c.fail(
                "focus.z_tolerance_mm",
                format!(
                    "{} mm is more than the legs' whole stroke of {stroke_mm} mm: no pose error could exceed it",
                    short(raw.focus.z_tolerance_mm)
                ),
                "give the camera's depth of focus, e.g. 1 mm",
            );
        }
        if let Some(pf) = &raw.paper {
            for (f, v) in [
                ("paper.pi_mean_abs_error_sum_mm", pf.pi_mean_abs_error_sum_mm),
                ("paper.smc_mean_abs_error_sum_mm", pf.smc_mean_abs_error_sum_mm),
                ("paper.pi_peak_leg_error_mm", pf.pi_peak_leg_error_mm),
                ("paper.smc_peak_leg_error_mm", pf.smc_peak_leg_error_mm),
                ("paper.pi_mean_power_w", pf.pi_mean_power_w),
                ("paper.smc_mean_power_w", pf.smc_mean_power_w),
            ] {
                c.non_negative(f, v);
            }
        }

        // the study as written names the CSV by its absolute path, so that a study
        // re-read from it (a shard, a sweep point) finds the same file from anywhere
        let csv_absolute = match &csv_path {
            Some(StudyPath::Csv { file, .. }) => Some(
                std::path::absolute(file)
                    .unwrap_or_else(|_| file.clone())
                    .display()
                    .to_string(),
            ),
            _ => None,
        };
        let study_path = match (&inspection, csv_path) {
            (Some(t), _) => Some(StudyPath::Inspection(inspection_path(t))),
            (None, p) => p,
        };
        let setpoints_known =
            study_path.is_some() && c.problems.iter().all(|p| !p.field.starts_with("geometry"));
        let (initial_offsets_m, initial_setpoints_m) = match &study_path {
            Some(p) if c.problems.iter().all(|p| !p.field.starts_with("geometry")) => {
                validate_initial(raw.initial.as_ref(), &geometry, &p.trajectory().start(), &mut c)
            }
            _ => ([0.0; 6], [0.0; 6]),
        };
        // The step count, before anything is allocated for the path.
        let timing_ok = c
            .problems
            .iter()
            .all(|p| !p.field.starts_with("trajectory.") && p.field != "simulation.control_rate_hz");
        let control_steps = match (&study_path, &inspection) {
            (Some(p), _) if timing_ok => {
                let parts = match &inspection {
                    Some(t) => inspection_parts(t),
                    None => vec![(
                        "trajectory.csv",
                        p.duration_s(),
                        "sample a shorter path in the CSV (its last t_s)",
                    )],
                };
                control_step_count(p.duration_s(), sim.control_rate_hz, &parts, &mut c)
            }
            _ => None,
        };

        if let Some(tree) = &tree {
            for (n, name) in raw.study.calibrated.iter().enumerate() {
                let found = name
                    .split('.')
                    .try_fold(tree, |node, part| node.get(part))
                    .is_some();
                if !found {
                    c.fail(
                        &format!("study.calibrated[{n}]"),
                        format!("`{name}` is not a field of the study"),
                        "list dotted field names such as \"actuator.damping_n_s_per_m\"",
                    );
                }
            }
        }
        if !raw.uncertainty.is_empty() && raw.montecarlo.is_none() {
            c.fail(
                "uncertainty",
                "uncertain parameters without a [montecarlo] table".into(),
                "add [montecarlo] with instances, sampler and seed",
            );
        }
        let nominal = |p: crate::study::uncertainty::UncertainParam| p.nominal(&raw);
        let montecarlo = crate::study::uncertainty::validate(
            raw.montecarlo.as_ref(),
            &raw.uncertainty,
            nominal,
            &crate::kernel::metrics::METRICS,
            &raw.controllers
                .0
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>(),
            screw.as_ref(),
            &mut c.problems,
        );
        if let Some(mc) = &montecarlo {
            check_initial_draws(mc, &initial_offsets_m, &initial_setpoints_m, &geometry, &mut c);
        }
        let sweep = crate::study::uncertainty::validate_sweep(&raw.sweep, &raw.controllers, &mut c.problems);
        if !sweep.is_empty() && raw.montecarlo.is_none() {
            c.fail(
                "sweep",
                "a gain sweep without a [montecarlo] table".into(),
                "add [montecarlo]: each point runs the Monte Carlo study",
            );
        }
        let spec_names: Option<Vec<String>> = raw.montecarlo.as_ref().map(|_| {
            montecarlo
                .as_ref()
                .map_or(Vec::new(), |m| m.specs.iter().map(|s| s.name.clone()).collect())
        });
        let gain_study = crate::study::gain_study::validate(
            raw.switching_gain.as_ref(),
            raw.chattering.as_ref(),
            raw.gain_margin.as_ref(),
            spec_names.as_deref(),
            &controllers,
            &raw.controllers
                .0
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>(),
            &mut c.problems,
        );
        if let Some(crate::study::gain_study::GainStudy::SwitchingGain { .. }) = &gain_study {
            // the bound's reaching allowance is for the study's own start set (a velocity
            // error and offsets up to initial_offset_stroke_fraction of the stroke);
            // offsets from elsewhere are not in it
            if let Some(i) = initial_offsets_m.iter().position(|o| *o != 0.0) {
                c.fail(
                    "initial",
                    format!(
                        "starts leg {} {:.3} mm off its set-point in a switching-gain study, whose bound allows for a reaching phase from its own start set only (a velocity error and offsets up to switching_gain.initial_offset_stroke_fraction of the stroke)",
                        i + 1,
                        initial_offsets_m[i] * 1e3
                    ),
                    "leave [initial] out (`unset = [\"initial\"]` in a study that extends one) and set the start with switching_gain.initial_velocity_error_mm_s, switching_gain.start_sign and switching_gain.initial_offset_stroke_fraction",
                );
            }
            if let Some(p) = montecarlo.as_ref().and_then(|mc| {
                mc.params
                    .iter()
                    .find(|p| p.param == crate::study::uncertainty::UncertainParam::InitialLegOffset)
            }) {
                c.fail(
                    &format!("uncertainty.{}", p.name),
                    "draws position offsets at t = 0 in a switching-gain study, whose bound allows for a reaching phase from its own start set only (a velocity error and offsets up to switching_gain.initial_offset_stroke_fraction of the stroke)".into(),
                    "leave [uncertainty.initial] out; the study sets each run's start (switching_gain.initial_velocity_error_mm_s, switching_gain.start_sign, switching_gain.initial_offset_stroke_fraction)",
                );
            }
            if let Some(crate::study::gain_study::GainStudy::SwitchingGain {
                initial_offset_stroke_fraction: f,
                ..
            }) = &gain_study
            {
                // every start offset keeps the leg inside its stroke and is a small
                // error, as an `[initial]` offset is
                let stroke = geometry.stroke_max_m - geometry.stroke_min_m;
                let e0 = f * stroke;
                let field = "switching_gain.initial_offset_stroke_fraction";
                if e0 * 1e3 > MAX_INITIAL_OFFSET_MM {
                    c.fail(
                        field,
                        format!(
                            "{f} of the {:.1} mm stroke is {:.1} mm, more than {MAX_INITIAL_OFFSET_MM} mm",
                            stroke * 1e3,
                            e0 * 1e3
                        ),
                        &format!("give at most {:.4}", MAX_INITIAL_OFFSET_MM * 1e-3 / stroke),
                    );
                } else if let Some(i) = initial_setpoints_m
                    .iter()
                    .position(|x| *x - e0 < 0.0 || *x + e0 > stroke)
                    .filter(|_| setpoints_known)
                {
                    let x = initial_setpoints_m[i];
                    c.fail(
                        field,
                        format!(
                            "{f} of the stroke is {:.2} mm, and leg {}'s first set-point is {:.2} mm from full retraction in a {:.1} mm stroke: a start that far off it leaves the stroke",
                            e0 * 1e3,
                            i + 1,
                            x * 1e3,
                            stroke * 1e3
                        ),
                        &format!(
                            "give at most {:.4}, the fraction whose offset keeps every leg inside its stroke",
                            initial_setpoints_m.iter().map(|x| x.min(stroke - x)).fold(f64::INFINITY, f64::min).max(0.0) / stroke
                        ),
                    );
                }
            }
        }
        if let Some(gs) = &gain_study {
            let points = gs.grid_points();
            if points > crate::study::uncertainty::MAX_SWEEP_POINTS as u64 {
                c.fail(
                    gs.name(),
                    format!(
                        "{points} grid points, over {}",
                        crate::study::uncertainty::MAX_SWEEP_POINTS
                    ),
                    "give at most 10,000 points; split the grid over several studies",
                );
            }
        }
        if let (Some(steps), Some(mc)) = (control_steps, &montecarlo) {
            let points = match &gain_study {
                Some(gs) => gs.grid_points(),
                None => sweep
                    .iter()
                    .fold(1u64, |p, a| p.saturating_mul(a.values.len() as u64)),
            };
            if let Some(p) = workload_problem(mc.instances, points, steps) {
                c.problems.push(p);
            }
        }
        if gain_study.is_some() && !sweep.is_empty() {
            c.fail(
                "sweep",
                "a gain study sweeps its own gains".into(),
                "remove [sweep] from a study with [switching_gain], [chattering] or [gain_margin]",
            );
        }
        if !non_finite.is_empty() {
            // a non-finite value is reported once, by its own path, not again by the
            // range check of the field (or of the entry) that holds it
            let covered = |f: &str| {
                f.contains('.')
                    && non_finite.iter().any(|n| {
                        n.field == f
                            || n.field
                                .strip_prefix(f)
                                .is_some_and(|r| r.starts_with('[') || r.starts_with('.'))
                    })
            };
            c.problems.retain(|p| !covered(&p.field));
            c.problems.splice(0..0, non_finite);
        }
        if !c.problems.is_empty() {
            return Err(StudyError::Invalid {
                path: path.into(),
                problems: c.problems,
            });
        }
        let notices = tree
            .as_ref()
            .map(|t| range_notices(t, &friction, screw.as_ref(), raw.friction.is_some()))
            .unwrap_or_default();
        Ok(Study {
            source: path.into(),
            name: raw.study.name.clone(),
            description: raw.study.description.clone(),
            geometry,
            actuator: nominal_model,
            calibrated: raw.study.calibrated.clone(),
            controllers,
            focus_tol_mm: raw.focus.z_tolerance_mm,
            stroke_mm: [g.stroke_min_mm, g.stroke_max_mm],
            power_max_w: a.power_max_w,
            payload_kg: p.mass_kg,
            com_offset_m: p.com_offset_mm.map(|v| v * mm),
            gravity_m_s2: p.gravity_m_s2,
            disturbance_amplitude_n: raw.disturbance.amplitude_n,
            disturbance_frequency_hz: raw.disturbance.frequency_hz,
            friction,
            initial_offsets_m,
            initial_setpoints_m,
            drive,
            screw,
            notices,
            sensor_bits: s.resolution_bits,
            sensor_noise_counts: s.noise_counts,
            velocity_cutoff_hz: s.velocity_cutoff_hz,
            dt_s: 1.0 / sim.control_rate_hz,
            log_every: ratio.round() as usize,
            substeps: sim.substeps,
            seed: sim.seed,
            path: study_path.expect("a valid study has a path"),
            focus_tol_m: raw.focus.z_tolerance_mm * mm,
            paper: raw.paper.clone(),
            montecarlo,
            sweep,
            gain_study,
            claims_note: None,
            written: with_csv(raw, csv_absolute),
        })
    }

    /// The lead screw's lead (mm per turn), when the study gives `[friction.screw]`.
    pub fn screw_lead_mm(&self) -> Option<f64> {
        self.screw.map(|t| t.lead_m * 1e3)
    }

    /// The control steps of one run (set-points along the path, the first included);
    /// at most [`MAX_CONTROL_STEPS`] for a validated study.
    pub fn control_steps(&self) -> u64 {
        (self.path.duration_s() / self.dt_s).round() as u64 + 1
    }

    /// The grid points each instance runs at: of the gain study or the `[sweep]`, 1
    /// for a plain Monte Carlo study.
    pub fn grid_points(&self) -> u64 {
        match &self.gain_study {
            Some(gs) => gs.grid_points(),
            None => self
                .sweep
                .iter()
                .fold(1u64, |p, a| p.saturating_mul(a.values.len() as u64)),
        }
    }

    /// Checks `instances` (per grid point, e.g. from `--instances`) against
    /// [`MAX_INSTANCE_STEPS`] and [`crate::study::uncertainty::MAX_INSTANCES`]: the same check
    /// validation makes of `montecarlo.instances`.
    pub fn check_workload(&self, instances: u64) -> Result<(), StudyError> {
        let mut problems = Vec::new();
        if instances == 0 || instances > crate::study::uncertainty::MAX_INSTANCES {
            problems.push(FieldProblem {
                field: "montecarlo.instances".into(),
                reason: format!("{instances} instances"),
                fix: "give between 1 and 4,294,967,295 (instances are keyed by a 32-bit index); split larger runs by seed".into(),
            });
        }
        problems.extend(workload_problem(
            instances,
            self.grid_points(),
            self.control_steps(),
        ));
        if problems.is_empty() {
            Ok(())
        } else {
            Err(StudyError::Invalid {
                path: self.source.clone(),
                problems,
            })
        }
    }

    /// The margin ε of the reaching condition (N) the study gives in
    /// `[switching_gain] epsilon_n` (validated finite and > 0), if it has one: the
    /// default of `bound`'s `--epsilon-n`.
    pub fn epsilon_n(&self) -> Option<f64> {
        match &self.gain_study {
            Some(crate::study::gain_study::GainStudy::SwitchingGain { epsilon_n, .. }) => Some(*epsilon_n),
            _ => None,
        }
    }

    /// The study at one point of its sweep (`values` in [`Study::sweep`] order), with
    /// the sweep removed, validated again so that a non-physical point is an error.
    pub fn sweep_point(&self, values: &[f64]) -> Result<Study, StudyError> {
        let mut doc = toml::Value::try_from(&self.written).map_err(|e| StudyError::Parse {
            path: self.source.clone(),
            message: e.to_string(),
        })?;
        for (axis, v) in self.sweep.iter().zip(values) {
            let mut node = &mut doc;
            let parts: Vec<&str> = axis.field.split('.').collect();
            for part in &parts[..parts.len() - 1] {
                node = node
                    .get_mut(*part)
                    .expect("a sweepable field exists in every study");
            }
            node.as_table_mut()
                .expect("a table")
                .insert(parts[parts.len() - 1].to_string(), toml::Value::Float(*v));
        }
        doc.as_table_mut().expect("a table").remove("sweep");
        let raw: RawStudy = doc
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| StudyError::Parse {
                path: self.source.clone(),
                message: toml_message(&e, None, Some(&doc)),
            })?;
        Study::validate(raw, &self.source)
    }

    /// Leg set-points and loads along the study's path, checked against the stroke and
    /// forward kinematics.
    pub fn setpoints(&self) -> Result<Setpoints, StudyError> {
        trajectory::setpoints(
            &self.geometry,
            &self.path.trajectory(),
            self.dt_s,
            self.com_offset_m,
            self.gravity_m_s2,
            self.log_every,
        )
        .map_err(|cause| StudyError::Trajectory {
            path: self.source.clone(),
            cause,
        })
    }

    /// The controller named `name`, if the study has one.
    pub fn controller(&self, name: &str) -> Option<&NamedController> {
        self.controllers.iter().find(|c| c.name == name)
    }

    /// The study's one controller of `law`: `Err` says why there is not exactly one
    /// (none, or several — then a study must say which).
    pub fn only_of_law(&self, law: Law) -> Result<&NamedController, String> {
        let of: Vec<&NamedController> = self.controllers.iter().filter(|c| c.law == law).collect();
        match of.as_slice() {
            [one] => Ok(one),
            [] => Err(format!("the study has no {} controller", law.name())),
            many => Err(format!(
                "the study has {} {} controllers ({})",
                many.len(),
                law.name(),
                many.iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        }
    }

    /// The controller a command names (`--controller NAME`), which must be of `law`
    /// when one is required; without a name, the study's only controller of `law`.
    /// `Err` names the study's controllers.
    pub fn pick(&self, name: Option<&str>, law: Option<Law>) -> Result<&NamedController, String> {
        let names = || {
            self.controllers
                .iter()
                .map(|c| format!("{} ({})", c.name, c.law.name()))
                .collect::<Vec<_>>()
                .join(", ")
        };
        match (name, law) {
            (Some(n), _) => {
                let c = self
                    .controller(n)
                    .ok_or_else(|| format!("the study has no controller `{n}`; it has {}", names()))?;
                match law {
                    Some(l) if c.law != l => Err(format!(
                        "controller `{n}` is {}, not {}; the study's controllers: {}",
                        c.law.name(),
                        l.name(),
                        names()
                    )),
                    _ => Ok(c),
                }
            }
            (None, Some(l)) => self
                .only_of_law(l)
                .map_err(|e| format!("{e}; name one with --controller (the study has {})", names())),
            (None, None) => Err(format!("name a controller with --controller: {}", names())),
        }
    }

    /// The controller reports compare a figure of the paper's `law` with: the one
    /// named as the law (`pi`, `smc`), else the study's only controller of that law.
    pub fn paper_controller(&self, law: Law) -> Option<&NamedController> {
        self.controller(law.name())
            .filter(|c| c.law == law)
            .or_else(|| self.only_of_law(law).ok())
    }

    /// The same study with its `[montecarlo]` replaced (e.g. by `--instances` and
    /// `--seed` overrides).
    pub fn with_montecarlo(&self, mc: crate::study::uncertainty::MonteCarlo) -> Study {
        Study {
            montecarlo: Some(mc),
            ..self.clone()
        }
    }

    /// The study's input as TOML (after `extends` and `--set`): a self-contained study.
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.written).expect("a study serialises to TOML")
    }

    /// The study's `[calibration]` table as written (what `hexrobust calibrate` fits).
    pub fn calibration_settings(&self) -> Option<&crate::study::calibration::RawCalibration> {
        self.written.calibration.as_ref()
    }

    /// The study's input as a TOML table (after `extends` and `--set`), for edits.
    pub fn written_table(&self) -> toml::Table {
        match toml::Value::try_from(&self.written) {
            Ok(toml::Value::Table(t)) => t,
            _ => unreachable!("a study serialises to a TOML table"),
        }
    }

    /// The study's input as JSON, for `summary.json`'s record of its parameters.
    pub fn written_json(&self) -> serde_json::Value {
        serde_json::to_value(&self.written).unwrap_or(serde_json::Value::Null)
    }

    /// The largest position offset a switching-gain study's runs start at (m): its
    /// `initial_offset_stroke_fraction` of the legs' stroke (0 for every other study).
    pub fn start_offset_m(&self) -> f64 {
        match &self.gain_study {
            Some(crate::study::gain_study::GainStudy::SwitchingGain {
                initial_offset_stroke_fraction: f,
                ..
            }) => f * (self.geometry.stroke_max_m - self.geometry.stroke_min_m),
            _ => 0.0,
        }
    }

    /// What every instance of this study shares under `controller`.
    pub fn run_spec(&self, controller: &NamedController) -> RunSpec {
        RunSpec {
            geometry: self.geometry.clone(),
            sensor_bits: self.sensor_bits,
            velocity_cutoff_hz: self.velocity_cutoff_hz,
            dt_s: self.dt_s,
            controller: controller.controller,
            substeps: self.substeps,
            log_every: self.log_every,
            focus_tol_m: self.focus_tol_m,
            seed: self.seed,
            fk_iterations: FK_ITERATIONS,
            initial_velocity_error_m_s: 0.0,
            start_sign: crate::kernel::StartSign::Positive,
            start_offset_m: 0.0,
            start_lambda_p_per_s: 0.0,
            band_m_s: f64::INFINITY,
            settle_steps: 0,
        }
    }

    /// The nominal platform: the plant equals the controllers' model. The disturbance
    /// on the mirror pair p (legs 1–6, 2–5, 3–4 are p = 0, 1, 2) has phase `2π p / 3`:
    /// the pairs are out of step with one another, and the platform keeps the x–z
    /// mirror symmetry of the paper's path.
    pub fn nominal_instance(&self) -> InstanceSpec {
        let omega = 2.0 * std::f64::consts::PI * self.disturbance_frequency_hz;
        InstanceSpec {
            legs: std::array::from_fn(|i| LegSpec {
                actuator: self.actuator,
                power_max_w: self.power_max_w,
                disturbance_amplitude_n: self.disturbance_amplitude_n,
                disturbance_omega_rad_s: omega,
                disturbance_phase_rad: 2.0 * std::f64::consts::PI * i.min(5 - i) as f64 / 3.0,
                friction: self.friction,
                initial_offset_m: self.initial_offsets_m[i],
                drive: self.drive,
            }),
            payload_kg: self.payload_kg,
            payload_nominal_kg: self.payload_kg,
            noise_counts: self.sensor_noise_counts,
            index: 0,
        }
    }

    /// The run of the study's controller of `law` ([`Study::paper_controller`]).
    ///
    /// # Panics
    /// If the study has no such controller: for tests and examples on studies known
    /// to have one.
    pub fn law_run_spec(&self, law: Law) -> RunSpec {
        let c = self
            .paper_controller(law)
            .unwrap_or_else(|| panic!("the study has no {} controller", law.name()));
        self.run_spec(c)
    }

    /// The nominal platform under the study's controller of `law` (panics as
    /// [`Study::law_run_spec`]).
    pub fn law_scenario(&self, law: Law) -> Scenario {
        Scenario {
            run: self.law_run_spec(law),
            instance: self.nominal_instance(),
        }
    }

    /// The nominal platform under `controller`.
    pub fn scenario(&self, controller: &NamedController) -> Scenario {
        Scenario {
            run: self.run_spec(controller),
            instance: self.nominal_instance(),
        }
    }
}

pub use crate::model::trajectory::MAX_CONTROL_STEPS;

/// SHA-256 of `bytes`, lower-case hex (a CSV path's text here; the report's
/// provenance hashes the resolved study with it).
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Bytes one control step of the path takes in memory: the set-points (`x_d`, `v_d`,
/// `a_d`, `load_per_kg` and the pose, 5 × 6 `f64`) and their packed copy for the
/// kernels ([`crate::kernel::SETPOINT_STRIDE`] `f64`).
pub const PATH_BYTES_PER_STEP: u64 = (5 * 6 + crate::kernel::SETPOINT_STRIDE as u64) * 8;

/// The most memory a path's set-points may take: [`MAX_CONTROL_STEPS`] ×
/// [`PATH_BYTES_PER_STEP`], about 2 GB. Validation checks the step count, so the path
/// is never built beyond this.
pub const MAX_PATH_BYTES: u64 = MAX_CONTROL_STEPS * PATH_BYTES_PER_STEP;

/// The most instance-steps a study may ask for: instances (per point) × grid points
/// (of a `[sweep]` or gain study; 1 otherwise) × control steps per run. 10^14 keeps
/// [`crate::study::uncertainty::MAX_INSTANCES`] instances of the paper's 18,001-step path
/// possible (7.7 × 10^13) while refusing work that would run for years; the CLI
/// checks `--instances` against it with [`Study::check_workload`].
pub const MAX_INSTANCE_STEPS: u64 = 100_000_000_000_000;

/// The longest study name, in bytes (it names the report directory).
pub const MAX_NAME_BYTES: usize = 100;

/// The least distance between two base joints or two platform joints (mm).
pub const MIN_JOINT_SPACING_MM: f64 = 1.0;

/// The largest condition number the legs' Jacobian may have at the home pose (1-norm,
/// rotational columns scaled by the platform's size,
/// [`crate::model::kinematics::jacobian_condition`]). The paper's platform has 22;
/// forward kinematics in the f32 kernels (unit roundoff 6e-8) loses up to the
/// condition number times that in relative accuracy, so 10⁴ keeps its poses to about
/// 6e-4 relative, and a layout beyond it is singular or so close to it that its
/// figures would measure the solver.
pub const MAX_HOME_CONDITION: f64 = 1e4;

/// Why `name` cannot be a study name (it is used as a directory name under
/// `reports/`), if it cannot.
pub fn study_name_problem(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("the name is empty".into());
    }
    if name.len() > MAX_NAME_BYTES {
        return Some(format!(
            "the name is {} bytes long, over {MAX_NAME_BYTES}",
            name.len()
        ));
    }
    if name.trim() != name {
        return Some(format!("{name:?} starts or ends with white space"));
    }
    if name.starts_with('.') {
        return Some(format!("{name:?} starts with `.` (a hidden or parent directory)"));
    }
    if let Some(c) = name
        .chars()
        .find(|c| c.is_control() || matches!(c, '/' | '\\' | ':' | '*' | '?' | '"' | '<' | '>' | '|'))
    {
        return Some(format!(
            "{name:?} contains {c:?}, which a directory name cannot hold"
        ));
    }
    None
}

/// The control steps of a run along `path` at `rate_hz` (the set-points
/// [`trajectory::setpoints`] makes: one per control period and the first), checked
/// against [`MAX_CONTROL_STEPS`] and against a run shorter than one control period;
/// `None` with the problem recorded.
/// `v` for a message: plainly, or in scientific notation when it is very large or
/// very small.
fn short(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-3..1e6).contains(&v.abs()) {
        format!("{v:.3e}")
    } else {
        format!("{v}")
    }
}

fn control_step_count(
    duration: f64,
    rate_hz: f64,
    parts: &[(&str, f64, &str)],
    c: &mut Check,
) -> Option<u64> {
    let dt = 1.0 / rate_hz;
    let periods = (duration / dt).round();
    if periods.is_finite() && periods + 1.0 <= MAX_CONTROL_STEPS as f64 {
        if periods < 1.0 {
            c.fail(
                "simulation.control_rate_hz",
                format!(
                    "the path of {} s is shorter than one control period of {} s: the run would have no control step and every metric would be 0",
                    short(duration),
                    short(dt)
                ),
                "give the control rate of the loop (1000 Hz in the paper) or a longer path",
            );
            return None;
        }
        return Some(periods as u64 + 1);
    }
    // Name the field to change: the control rate if the path would fit at 1 kHz, else
    // the longest part of the path.
    let at_1khz = (duration * 1000.0).round() + 1.0;
    let (field, fix) = if rate_hz > 1000.0 && at_1khz <= MAX_CONTROL_STEPS as f64 {
        ("simulation.control_rate_hz", "lower `simulation.control_rate_hz`")
    } else {
        let (f, _, fix) = parts
            .iter()
            .copied()
            .fold(parts[0], |best, p| if p.1 > best.1 { p } else { best });
        (f, fix)
    };
    c.fail(
        field,
        format!(
            "the run would have {} control steps ({} s of path at {} Hz), over the cap of {MAX_CONTROL_STEPS} (about {:.1} GB of set-points)",
            if (periods + 1.0).is_finite() {
                format!("{:.3e}", periods + 1.0)
            } else {
                "more than 1e308".to_string()
            },
            short(duration),
            short(rate_hz),
            MAX_PATH_BYTES as f64 / 1e9
        ),
        &format!("{fix} so that the path's duration × the control rate ≤ {MAX_CONTROL_STEPS}"),
    );
    None
}

/// The parts of the inspection path, each with its share of the duration (s) and the
/// fix that shortens it, for [`control_step_count`].
fn inspection_parts(t: &InspectionFields) -> Vec<(&'static str, f64, &'static str)> {
    vec![
        (
            "trajectory.hold_start_s",
            t.hold_start_s,
            "shorten `trajectory.hold_start_s`",
        ),
        (
            "trajectory.sweep_length_mm",
            2.0 * t.sweep_length_mm / t.sweep_speed_mm_s,
            "shorten `trajectory.sweep_length_mm` or raise `trajectory.sweep_speed_mm_s`",
        ),
        (
            "trajectory.sweep_blend_s",
            2.0 * t.sweep_blend_s,
            "shorten `trajectory.sweep_blend_s`",
        ),
        (
            "trajectory.z_step_mm",
            t.z_step_mm.abs() / t.z_speed_mm_s,
            "shorten `trajectory.z_step_mm` or raise `trajectory.z_speed_mm_s`",
        ),
        (
            "trajectory.z_blend_s",
            t.z_blend_s,
            "shorten `trajectory.z_blend_s`",
        ),
        (
            "trajectory.hold_between_s",
            2.0 * t.hold_between_s,
            "shorten `trajectory.hold_between_s`",
        ),
        (
            "trajectory.hold_end_s",
            t.hold_end_s,
            "shorten `trajectory.hold_end_s`",
        ),
    ]
}

/// The inspection path's keys checked: finite positions, angles within ±90°, holds
/// and lengths not negative, speeds and blends positive, blends that fit their moves.
/// Flattens the uncertainty tables of a nested study table, `[uncertainty.friction.screw]
/// friction_coefficient = { … }`, into the key `"screw.friction_coefficient"` of
/// `[uncertainty.friction]`, the parameter's name in its section; returns whether there
/// was one. An entry's own value is a table of scalars and arrays, so a table inside a
/// section's table is a nested table, never an entry.
fn flatten_uncertainty(doc: &mut toml::Table) -> bool {
    let Some(toml::Value::Table(unc)) = doc.get_mut("uncertainty") else {
        return false;
    };
    let mut any = false;
    for (_, section) in unc.iter_mut() {
        let toml::Value::Table(keys) = section else {
            continue;
        };
        let nested: Vec<String> = keys
            .iter()
            .filter(|(_, v)| {
                v.as_table()
                    .is_some_and(|t| t.values().any(toml::Value::is_table))
            })
            .map(|(k, _)| k.clone())
            .collect();
        for k in nested {
            if let Some(toml::Value::Table(inner)) = keys.remove(&k) {
                for (ik, iv) in inner {
                    keys.insert(format!("{k}.{ik}"), iv);
                }
                any = true;
            }
        }
    }
    any
}

/// Validates `[friction]`: the load-independent friction, and the screw — given in
/// `[friction.screw]` (its efficiencies derived) or as two efficiencies that some
/// sliding screw with a lead angle in its documented range has. Returns the friction
/// the plant uses and the screw's thread when it is given.
fn validate_friction(raw: Option<&RawFriction>, c: &mut Check) -> (FrictionParams, Option<ScrewThread>) {
    let Some(f) = raw else {
        return (FrictionParams::none(), None);
    };
    let mut thread = None;
    let mut screw_ok = true;
    match (&f.screw, f.forward_efficiency, f.backdrive_efficiency) {
        (Some(_), fw, bk) if fw.is_some() || bk.is_some() => {
            let given: Vec<String> = [("forward_efficiency", fw), ("backdrive_efficiency", bk)]
                .iter()
                .filter_map(|(k, v)| v.map(|v| format!("friction.{k} = {}", short(v))))
                .collect();
            c.fail(
                "friction.screw",
                format!(
                    "[friction.screw] beside {}: the screw fixes both efficiencies, so they cannot also be given",
                    given.join(" and ")
                ),
                "keep [friction.screw] and remove friction.forward_efficiency and friction.backdrive_efficiency (they are derived from it), or remove [friction.screw]",
            );
            screw_ok = false;
        }
        (Some(s), _, _) => {
            let pick = |a: Option<f64>, b: Option<f64>, names: [&str; 2], fix: &str, c: &mut Check| {
                if a.is_some() == b.is_some() {
                    let why = if a.is_some() {
                        "both are given"
                    } else {
                        "neither is given"
                    };
                    c.fail(
                        &format!("friction.screw.{}", names[0]),
                        format!(
                            "[friction.screw] needs exactly one of {} and {}: {why}",
                            names[0], names[1]
                        ),
                        fix,
                    );
                    false
                } else {
                    true
                }
            };
            let geometry = pick(
                s.mean_diameter_mm,
                s.lead_angle_deg,
                ["mean_diameter_mm", "lead_angle_deg"],
                "give the screw's mean (pitch) diameter, e.g. mean_diameter_mm = 7 for a Tr8x2 screw, or its lead angle lead_angle_deg",
                c,
            );
            let friction = pick(
                s.friction_coefficient,
                s.friction_angle_deg,
                ["friction_coefficient", "friction_angle_deg"],
                "give the flank friction coefficient, e.g. friction_coefficient = 0.12 for lubricated steel on bronze, or the friction angle friction_angle_deg",
                c,
            );
            if let Some(lam) = s.lead_angle_deg {
                if lam.is_finite() && !(lam > 0.0 && lam < 90.0) {
                    c.fail(
                        "friction.screw.lead_angle_deg",
                        format!("{} ° is not an angle in (0°, 90°)", short(lam)),
                        "give the thread's lead angle, a few degrees for a lead screw (tan λ = lead / (π d_m))",
                    );
                    screw_ok = false;
                }
            }
            if let Some(phi) = s.friction_angle_deg {
                if phi.is_finite() && !(0.0..90.0).contains(&phi) {
                    c.fail(
                        "friction.screw.friction_angle_deg",
                        format!("{} ° is not an angle in [0°, 90°)", short(phi)),
                        "give atan of the flank friction coefficient, about 6° for lubricated steel on bronze",
                    );
                    screw_ok = false;
                }
            }
            if geometry && friction && screw_ok {
                let t = s.thread().expect("one of each pair");
                match t.validate() {
                    Ok(()) => thread = Some(t),
                    Err(e) => {
                        let (field, fix) = match e {
                            ScrewError::Lead(_) => ("friction.screw.lead_mm", "give the screw's advance per turn in mm, e.g. 2"),
                            ScrewError::Diameter(_) => ("friction.screw.mean_diameter_mm", "give the mean (pitch) diameter in mm, e.g. 7 for a Tr8x2 screw"),
                            ScrewError::Friction(_) => ("friction.screw.friction_coefficient", "give the flank friction coefficient, 0 or more (about 0.1 for lubricated steel on bronze)"),
                            ScrewError::HalfAngle(_) => ("friction.screw.thread_half_angle_deg", "give the flank half-angle: 14.5 acme, 15 metric trapezoidal, 0 square"),
                            ScrewError::Jammed { .. } => ("friction.screw.friction_coefficient", "give a lead screw's friction (about 0.1) and lead angle (a few degrees): their angles must sum to less than 90°"),
                        };
                        c.fail(field, e.to_string(), fix);
                    }
                }
            }
            screw_ok = thread.is_some();
        }
        (None, fw, bk) => {
            for (k, v) in [("forward_efficiency", fw), ("backdrive_efficiency", bk)] {
                if v.is_none() {
                    c.fail(
                        &format!("friction.{k}"),
                        "missing: [friction] needs the screw, as [friction.screw] or as both efficiencies".into(),
                        "give [friction.screw] (lead_mm, mean_diameter_mm or lead_angle_deg, friction_coefficient), or both forward_efficiency and backdrive_efficiency",
                    );
                    screw_ok = false;
                }
            }
        }
    }
    let friction = f.params();
    let checked = if thread.is_some() || !screw_ok {
        // a screw's efficiencies are consistent by construction
        friction.validate_forces()
    } else {
        friction.validate()
    };
    if let Err(e) = checked {
        let (field, fix) = match &e {
            FrictionError::Coulomb(_) => ("friction.coulomb_n", "give the sliding friction in newtons, 0 or more".to_string()),
            FrictionError::Breakaway { .. } => ("friction.breakaway_n", "give the breakaway force, at least the Coulomb friction".into()),
            FrictionError::Stribeck(_) => ("friction.stribeck_velocity_mm_s", "give the speed below which friction rises to breakaway, e.g. 2 mm/s".into()),
            FrictionError::Forward(_) => ("friction.forward_efficiency", "give the screw's forward efficiency as a fraction, e.g. 0.35 for an acme screw".into()),
            FrictionError::Backdrive { .. } => ("friction.backdrive_efficiency", "give a back-drive efficiency no larger than the forward one (0 or below for a self-locking screw)".into()),
            FrictionError::Inconsistent(p) => (
                "friction.forward_efficiency",
                format!(
                    "give friction.forward_efficiency between {} and {} for this back-drive efficiency, or friction.backdrive_efficiency between {} and {} for this forward efficiency, or give the screw in [friction.screw] (lead_mm, mean_diameter_mm or lead_angle_deg, friction_coefficient) and let both be derived",
                    short3(p.forward_for_backdrive[0]),
                    short3(p.forward_for_backdrive[1]),
                    short3(p.backdrive_for_forward[0]),
                    short3(p.backdrive_for_forward[1]),
                ),
            ),
        };
        let reason = match &e {
            FrictionError::Inconsistent(p) => {
                p.words("friction.forward_efficiency", "friction.backdrive_efficiency")
            }
            e => e.to_string(),
        };
        c.fail(field, reason, &fix);
    }
    (friction, thread)
}

/// `x` to three decimals.
fn short3(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}

/// The notices for a study's nominal values outside their documented physical ranges
/// ([`crate::model::ranges::RANGES`]): each value the study gives, and the screw's
/// derived lead angle and efficiencies, against the range of its key.
fn range_notices(
    tree: &toml::Value,
    friction: &FrictionParams,
    screw: Option<&ScrewThread>,
    has_friction: bool,
) -> Vec<String> {
    use crate::model::ranges::{RANGES, RATIO_RANGES};
    let given = |field: &str| -> Option<f64> {
        let v = field.split('.').try_fold(tree, |node, part| node.get(part))?;
        v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
    };
    let derived = |field: &str| -> Option<f64> {
        if !has_friction {
            return None;
        }
        let t = screw?;
        match field {
            "friction.forward_efficiency" => Some(friction.forward_efficiency),
            "friction.backdrive_efficiency" => Some(friction.backdrive_efficiency),
            "friction.screw.lead_angle_deg" => Some(t.lead_angle_rad().to_degrees()),
            _ => None,
        }
    };
    let mut out = Vec::new();
    for r in RANGES {
        let (v, how) = match (given(r.field), derived(r.field)) {
            (Some(v), _) => (v, ""),
            (None, Some(v)) => (v, " (derived from [friction.screw])"),
            (None, None) => continue,
        };
        if !r.contains(v) {
            let unit = if r.unit == "1" {
                String::new()
            } else {
                format!(" {}", r.unit)
            };
            out.push(format!(
                "{}{how} = {}{unit} is outside its documented physical range {} (source: {})",
                r.field,
                shown4(v),
                r.words(),
                r.source
            ));
        }
    }
    for r in RATIO_RANGES {
        if let (Some(n), Some(d)) = (given(r.numerator), given(r.denominator)) {
            if d > 0.0 && !(r.lo..=r.hi).contains(&(n / d)) {
                out.push(format!(
                    "{} / {} = {} is outside its documented physical range {}–{} (source: {})",
                    r.numerator,
                    r.denominator,
                    shown4(n / d),
                    r.lo,
                    r.hi,
                    r.source
                ));
            }
        }
    }
    out
}

/// `x` to four significant digits, for notices.
fn shown4(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let digits = (3 - x.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{x:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn validate_inspection(t: &InspectionFields, c: &mut Check) {
    for (f, v) in [
        ("trajectory.start_x_mm", t.start_x_mm),
        ("trajectory.start_y_mm", t.start_y_mm),
        ("trajectory.start_z_mm", t.start_z_mm),
        ("trajectory.z_step_mm", t.z_step_mm),
    ] {
        c.finite(f, v);
    }
    for (i, v) in t.orientation_deg.iter().enumerate() {
        c.range(
            &format!("trajectory.orientation_deg[{i}]"),
            *v,
            -90.0,
            90.0,
            "give angles in degrees within ±90",
        );
    }
    for (f, v) in [
        ("trajectory.hold_start_s", t.hold_start_s),
        ("trajectory.hold_between_s", t.hold_between_s),
        ("trajectory.hold_end_s", t.hold_end_s),
        ("trajectory.sweep_length_mm", t.sweep_length_mm),
    ] {
        c.non_negative(f, v);
    }
    for (f, v) in [
        ("trajectory.sweep_speed_mm_s", t.sweep_speed_mm_s),
        ("trajectory.sweep_blend_s", t.sweep_blend_s),
        ("trajectory.z_speed_mm_s", t.z_speed_mm_s),
        ("trajectory.z_blend_s", t.z_blend_s),
    ] {
        c.positive(f, v);
    }
    for (f, d, v, b) in [
        (
            "trajectory.sweep_blend_s",
            t.sweep_length_mm,
            t.sweep_speed_mm_s,
            t.sweep_blend_s,
        ),
        (
            "trajectory.z_blend_s",
            t.z_step_mm.abs(),
            t.z_speed_mm_s,
            t.z_blend_s,
        ),
    ] {
        if d > 0.0 && v > 0.0 && b > 0.0 && v * b > d {
            c.fail(
                f,
                format!(
                    "the two blends of {b} s at {v} mm/s cover {} mm, more than the move's {d} mm",
                    v * b
                ),
                "shorten the blend or lower the speed so that speed × blend ≤ distance",
            );
        }
    }
}

/// The inspection path in SI units.
fn inspection_path(t: &InspectionFields) -> InspectionPath {
    let mm = 1e-3;
    let o = t.orientation_deg;
    InspectionPath {
        start: [
            t.start_x_mm * mm,
            t.start_y_mm * mm,
            t.start_z_mm * mm,
            o[0].to_radians(),
            o[1].to_radians(),
            o[2].to_radians(),
        ],
        hold_start_s: t.hold_start_s,
        sweep_length_m: t.sweep_length_mm * mm,
        sweep_speed_m_s: t.sweep_speed_mm_s * mm,
        sweep_blend_s: t.sweep_blend_s,
        z_step_m: t.z_step_mm * mm,
        z_speed_m_s: t.z_speed_mm_s * mm,
        z_blend_s: t.z_blend_s,
        hold_between_s: t.hold_between_s,
        hold_end_s: t.hold_end_s,
    }
}

/// `raw` with its `trajectory.csv` replaced by `csv`, when given.
fn with_csv(mut raw: RawStudy, csv: Option<String>) -> RawStudy {
    if csv.is_some() {
        raw.trajectory.csv = csv;
    }
    raw
}

/// The CSV a study names: `csv` itself if absolute, else relative to the directory of
/// `study` (a bare file name: the current directory).
pub fn csv_file(study: &Path, csv: &str) -> PathBuf {
    let p = Path::new(csv);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        study.parent().unwrap_or(Path::new("")).join(p)
    }
}

/// A `trajectory.csv` inherited from a parent in another directory names a file
/// relative to the parent: it is rewritten to the file's absolute path, so that the
/// merged study (and any study re-read from it) finds the same file. A `--set`
/// value is relative to the study itself and stays.
fn relocate_inherited_csv(resolved: &inherit::Resolved, doc: &mut toml::Table, study: &Path, set: &[&str]) {
    if set.contains(&"trajectory.csv") {
        return;
    }
    let Some(parent) = resolved.inherited_from("trajectory.csv") else {
        return;
    };
    if parent.parent() == study.parent() {
        return;
    }
    if let Some(toml::Value::Table(t)) = doc.get_mut("trajectory") {
        if let Some(toml::Value::String(csv)) = t.get("csv") {
            let file = csv_file(parent, csv);
            let file = std::path::absolute(&file).unwrap_or(file);
            t.insert("csv".into(), toml::Value::String(file.display().to_string()));
        }
    }
}

/// The symmetric-form keys of `[geometry]`, and the explicit form's.
const SYMMETRIC_KEYS: [&str; 4] = [
    "r_base_mm",
    "r_platform_mm",
    "theta_base_deg",
    "theta_platform_deg",
];
const EXPLICIT_KEYS: [&str; 2] = ["base_joints_mm", "platform_joints_mm"];

/// The joint layout of `[geometry]`, checked: exactly one of the two forms, whole, with
/// values in range; `None` with the problems recorded.
fn validate_layout(g: &RawGeometry, c: &mut Check) -> Option<JointLayout> {
    let sym = [
        g.r_base_mm,
        g.r_platform_mm,
        g.theta_base_deg,
        g.theta_platform_deg,
    ];
    let explicit = [&g.base_joints_mm, &g.platform_joints_mm];
    let n_sym = sym.iter().filter(|v| v.is_some()).count();
    let n_exp = explicit.iter().filter(|v| v.is_some()).count();
    let either = "give the joints in one form: the symmetric r_base_mm, r_platform_mm, theta_base_deg and theta_platform_deg, or six [x, y, z] joints each in base_joints_mm and platform_joints_mm";
    if n_sym > 0 && n_exp > 0 {
        let named: Vec<&str> = SYMMETRIC_KEYS
            .iter()
            .zip(&sym)
            .filter(|(_, v)| v.is_some())
            .map(|(k, _)| *k)
            .chain(
                EXPLICIT_KEYS
                    .iter()
                    .zip(&explicit)
                    .filter(|(_, v)| v.is_some())
                    .map(|(k, _)| *k),
            )
            .collect();
        c.fail(
            "geometry",
            format!("both forms of the joints are given ({})", named.join(", ")),
            &format!("{either}; a study that extends one form with the other starts with `unset = [\"geometry\"]` and gives the whole [geometry]"),
        );
        return None;
    }
    if n_exp > 0 {
        if n_exp < 2 {
            let missing = if g.base_joints_mm.is_none() {
                EXPLICIT_KEYS[0]
            } else {
                EXPLICIT_KEYS[1]
            };
            c.fail(
                &format!("geometry.{missing}"),
                "missing: the explicit form needs both base_joints_mm and platform_joints_mm".into(),
                either,
            );
            return None;
        }
        let mut joints = [[[0.0; 3]; 6]; 2];
        let mut ok = true;
        for (k, (key, given)) in EXPLICIT_KEYS.iter().zip(explicit).enumerate() {
            let rows = given.as_ref().expect("both given");
            let field = format!("geometry.{key}");
            if rows.len() != 6 {
                c.fail(
                    &field,
                    format!("{} joints; a hexapod has 6", rows.len()),
                    "give six [x, y, z] joints (mm), leg 1 first",
                );
                ok = false;
                continue;
            }
            for (i, r) in rows.iter().enumerate() {
                if r.len() != 3 {
                    c.fail(
                        &format!("{field}[{i}]"),
                        format!("{} coordinates; a joint has 3", r.len()),
                        "give each joint as [x, y, z] in mm",
                    );
                    ok = false;
                } else if r.iter().all(|x| x.is_finite()) {
                    joints[k][i] = [r[0] * 1e-3, r[1] * 1e-3, r[2] * 1e-3];
                } else {
                    ok = false; // named by the non-finite check
                }
            }
        }
        return ok.then_some(JointLayout::Explicit {
            base_m: joints[0],
            platform_m: joints[1],
        });
    }
    if n_sym < 4 {
        let missing: Vec<&str> = SYMMETRIC_KEYS
            .iter()
            .zip(&sym)
            .filter(|(_, v)| v.is_none())
            .map(|(k, _)| *k)
            .collect();
        c.fail(
            &format!("geometry.{}", missing[0]),
            if n_sym == 0 {
                "the joints are not given".into()
            } else {
                format!("missing: the symmetric form needs {}", missing.join(", "))
            },
            either,
        );
        return None;
    }
    let [rb, rp, tb, tp] = sym.map(|v| v.expect("all four given"));
    c.positive("geometry.r_base_mm", rb);
    c.positive("geometry.r_platform_mm", rp);
    if rp >= rb {
        c.fail(
            "geometry.r_platform_mm",
            format!("{rp} mm is not smaller than r_base_mm = {rb} mm"),
            "a Stewart platform's moving plate is smaller than its base: make r_platform_mm < r_base_mm",
        );
    }
    for (f, v) in [
        ("geometry.theta_base_deg", tb),
        ("geometry.theta_platform_deg", tp),
    ] {
        if c.finite(f, v) && !(v > 0.0 && v < 120.0) {
            c.fail(
                f,
                format!("{v} is outside (0, 120)"),
                "the angle between the joints of a pair lies in (0, 120) degrees",
            );
        }
    }
    Some(JointLayout::Symmetric {
        r_base_m: rb * 1e-3,
        r_platform_m: rp * 1e-3,
        theta_base_rad: tb.to_radians(),
        theta_platform_rad: tp.to_radians(),
    })
}

/// Whether the six points lie within `tol` of one line (the line through the two
/// farthest apart): the largest distance of a point from that line, if so.
fn collinear(pts: &[[f64; 3]; 6], tol: f64) -> Option<f64> {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (mut a, mut b, mut far) = (0, 1, -1.0);
    for i in 0..6 {
        for k in i + 1..6 {
            let d = norm(sub(pts[k], pts[i]));
            if d > far {
                (a, b, far) = (i, k, d);
            }
        }
    }
    if far <= 0.0 || far.is_nan() {
        return None; // coincident joints: the spacing check names them
    }
    let u = sub(pts[b], pts[a]).map(|x| x / far);
    let off = pts
        .iter()
        .map(|p| {
            let v = sub(*p, pts[a]);
            let t = v[0] * u[0] + v[1] * u[1] + v[2] * u[2];
            norm([v[0] - t * u[0], v[1] - t * u[1], v[2] - t * u[2]])
        })
        .fold(0.0f64, f64::max);
    (off <= tol).then_some(off)
}

/// The closest two of six points: their indices and distance.
fn closest_pair(pts: &[[f64; 3]; 6]) -> (usize, usize, f64) {
    let mut best = (0, 1, f64::INFINITY);
    for a in 0..6 {
        for b in a + 1..6 {
            let d = (0..3)
                .map(|k| (pts[a][k] - pts[b][k]).powi(2))
                .sum::<f64>()
                .sqrt();
            if d < best.2 || d.is_nan() {
                best = (a, b, d);
            }
        }
    }
    best
}

/// The geometry's joints and home pose checked: no two base or platform joints closer
/// than [`MIN_JOINT_SPACING_MM`], every leg within the stroke at home, and a Jacobian
/// at home whose condition number is at most [`MAX_HOME_CONDITION`].
/// Refuses an `[uncertainty.initial] leg_offset_mm` whose draws could put a leg
/// outside the stroke at t = 0 (the draw is added to the leg's `[initial]` offset).
fn check_initial_draws(
    mc: &crate::study::uncertainty::MonteCarlo,
    offsets_m: &[f64; 6],
    setpoints_m: &[f64; 6],
    geometry: &Geometry,
    c: &mut Check,
) {
    use crate::study::uncertainty::UncertainParam;
    let mm = 1e-3;
    let stroke = geometry.stroke_m();
    for p in mc
        .params
        .iter()
        .filter(|p| p.param == UncertainParam::InitialLegOffset)
    {
        let (lo, hi) = p.distribution.support();
        let worst = (0..6).find(|&i| {
            let x = setpoints_m[i] + offsets_m[i];
            !(x + lo * mm >= 0.0 && x + hi * mm <= stroke)
        });
        if let Some(i) = worst {
            c.fail(
                &format!("uncertainty.{}", p.name),
                format!(
                    "can draw offsets [{}, {}] mm that put leg {} outside the stroke at t = 0 (it starts {:.3} mm from full retraction, of a {:.3} mm stroke)",
                    short(lo),
                    short(hi),
                    i + 1,
                    (setpoints_m[i] + offsets_m[i]) / mm,
                    stroke / mm
                ),
                "narrow the range (or add `truncate` to a normal) so that every leg stays within the stroke",
            );
        }
    }
}

/// The most an `[initial]` offset may be, per leg or of the platform's position (mm):
/// an initial condition is a small error left by a previous move, not a second path.
pub const MAX_INITIAL_OFFSET_MM: f64 = 50.0;

/// The most an `[initial]` orientation offset may be (degrees).
pub const MAX_INITIAL_OFFSET_DEG: f64 = 10.0;

/// Validates `[initial]` against the path's first pose `start` (m, rad): returns each
/// leg's offset at t = 0 (m; the leg offsets plus those of the pose offset, by
/// inverse kinematics in f64) and each leg's first set-point (m, an extension from
/// full retraction). An initial pose or leg outside the stroke is refused naming the
/// field that put it there.
fn validate_initial(
    raw: Option<&RawInitial>,
    geometry: &Geometry,
    start: &Pose<f64>,
    c: &mut Check,
) -> ([f64; 6], [f64; 6]) {
    let mm = 1e-3;
    let joints = geometry.joints::<f64>();
    let first = kinematics::leg_lengths(&joints, start);
    let setpoints = first.map(|l| l - geometry.stroke_min_m);
    let Some(raw) = raw else {
        return ([0.0; 6], setpoints);
    };
    let mut offsets = [0.0; 6];
    let mut ok = true;
    if let Some(legs) = raw.leg_offsets_mm {
        for (i, v) in legs.iter().enumerate() {
            let field = format!("initial.leg_offsets_mm[{i}]");
            if !c.finite(&field, *v) {
                ok = false;
            } else if v.abs() > MAX_INITIAL_OFFSET_MM {
                c.fail(
                    &field,
                    format!("{} mm is more than {MAX_INITIAL_OFFSET_MM} mm from the first set-point", short(*v)),
                    "give the small error a previous move left on the leg, in mm (e.g. -0.5 for a leg 0.5 mm short)",
                );
                ok = false;
            } else {
                offsets[i] += v * mm;
            }
        }
    }
    let pos = raw.pose_offset_mm.unwrap_or([0.0; 3]);
    let ang = raw.pose_offset_deg.unwrap_or([0.0; 3]);
    let mut pose_ok = true;
    for (field, vals, max, unit) in [
        ("initial.pose_offset_mm", pos, MAX_INITIAL_OFFSET_MM, "mm"),
        ("initial.pose_offset_deg", ang, MAX_INITIAL_OFFSET_DEG, "degrees"),
    ] {
        for (n, v) in vals.iter().enumerate() {
            let f = format!("{field}[{n}]");
            if !c.finite(&f, *v) {
                pose_ok = false;
            } else if v.abs() > max {
                c.fail(
                    &f,
                    format!("{} {unit} is more than {max} {unit} from the path's first pose", short(*v)),
                    "give the small pose error a previous move left, e.g. pose_offset_mm = [0, 0, -0.5] for a platform 0.5 mm low",
                );
                pose_ok = false;
            }
        }
    }
    if pose_ok && (raw.pose_offset_mm.is_some() || raw.pose_offset_deg.is_some()) {
        let pose: Pose<f64> = [
            start[0] + pos[0] * mm,
            start[1] + pos[1] * mm,
            start[2] + pos[2] * mm,
            start[3] + ang[0].to_radians(),
            start[4] + ang[1].to_radians(),
            start[5] + ang[2].to_radians(),
        ];
        let field = if raw.pose_offset_mm.is_some() {
            "initial.pose_offset_mm"
        } else {
            "initial.pose_offset_deg"
        };
        match kinematics::inverse(&joints, &pose) {
            Ok(l) => {
                for i in 0..6 {
                    offsets[i] += l[i] - first[i];
                }
            }
            Err(e) => {
                c.fail(
                    field,
                    format!("the initial pose is out of reach: {e}"),
                    "give a smaller pose offset, one that keeps every leg within the stroke",
                );
                pose_ok = false;
            }
        }
    }
    if ok && pose_ok {
        let stroke = geometry.stroke_m();
        for i in 0..6 {
            let x = setpoints[i] + offsets[i];
            if !(0.0..=stroke).contains(&x) {
                let field = if raw.leg_offsets_mm.is_some() {
                    format!("initial.leg_offsets_mm[{i}]")
                } else {
                    "initial.pose_offset_mm".to_string()
                };
                c.fail(
                    &field,
                    format!(
                        "leg {} would start at {:.3} mm, outside the stroke [{}, {}] mm",
                        i + 1,
                        (geometry.stroke_min_m + x) / mm,
                        short(geometry.stroke_min_m / mm),
                        short(geometry.stroke_max_m / mm)
                    ),
                    "give offsets that keep every leg within the stroke at t = 0",
                );
            }
        }
    }
    (offsets, setpoints)
}

fn check_joints_and_home(geometry: &Geometry, g: &RawGeometry, c: &mut Check) {
    let mm = 1e-3;
    let j = geometry.joints::<f64>();
    let symmetric = matches!(geometry.layout, JointLayout::Symmetric { .. });
    for (what, pts, explicit_field, symmetric_field) in [
        (
            "base",
            &j.base,
            "geometry.base_joints_mm",
            "geometry.theta_base_deg",
        ),
        (
            "platform",
            &j.platform,
            "geometry.platform_joints_mm",
            "geometry.theta_platform_deg",
        ),
    ] {
        let (a, b, d) = closest_pair(pts);
        if d.is_nan() || d / mm < MIN_JOINT_SPACING_MM {
            if symmetric {
                c.fail(
                    symmetric_field,
                    format!("two {what} joints are {:.3} mm apart, closer than {MIN_JOINT_SPACING_MM} mm", d / mm),
                    "keep the pair angle away from 0 and 120 degrees (and the radius large enough) so that no two joints coincide",
                );
            } else {
                c.fail(
                    explicit_field,
                    format!(
                        "{what} joints {} and {} are {:.3} mm apart, closer than {MIN_JOINT_SPACING_MM} mm",
                        a + 1,
                        b + 1,
                        d / mm
                    ),
                    "give six distinct joints, each leg its own",
                );
            }
        }
    }
    if !c.problems.is_empty() && c.problems.iter().any(|p| p.field.starts_with("geometry")) {
        return;
    }
    // six joints on one line cannot hold the platform: named on the list that holds them
    for (what, pts, explicit_field, symmetric_field) in [
        (
            "base",
            &j.base,
            "geometry.base_joints_mm",
            "geometry.theta_base_deg",
        ),
        (
            "platform",
            &j.platform,
            "geometry.platform_joints_mm",
            "geometry.theta_platform_deg",
        ),
    ] {
        if let Some(off) = collinear(pts, MIN_JOINT_SPACING_MM * mm) {
            c.fail(
                if symmetric { symmetric_field } else { explicit_field },
                format!(
                    "the six {what} joints lie on one line (each within {:.3} mm of it): the legs cannot hold the platform",
                    off / mm
                ),
                &format!("spread the {what} joints round a circle (or any layout not on one line)"),
            );
            return;
        }
    }
    let home = geometry.home_pose();
    let l = crate::model::kinematics::leg_lengths(&j, &home);
    if let Some((leg, len)) = l
        .iter()
        .enumerate()
        .find(|(_, &li)| !(li >= geometry.stroke_min_m && li <= geometry.stroke_max_m))
    {
        c.fail(
            "geometry.home_height_mm",
            format!(
                "at the home pose (0, 0, {} mm, level) leg {} is {:.3} mm long, outside the stroke [{}, {}] mm",
                short(g.home_height_mm),
                leg + 1,
                len / mm,
                short(g.stroke_min_mm),
                short(g.stroke_max_mm)
            ),
            "give the height of the platform frame above the base frame at which every leg is within the stroke (near mid-stroke), or joints and a stroke that fit each other",
        );
        return;
    }
    // the platform's size, to make the condition number unit-free
    let size = j
        .platform
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0.0f64, f64::max)
        .max(MIN_JOINT_SPACING_MM * mm);
    let k = crate::model::kinematics::jacobian_condition(&j, &home, size);
    if k.is_nan() || k > MAX_HOME_CONDITION {
        c.fail(
            if symmetric { "geometry.theta_platform_deg" } else { "geometry.platform_joints_mm" },
            format!(
                "the legs' Jacobian at the home pose is singular (condition number {}, over {MAX_HOME_CONDITION:.0e}): the legs cannot hold the platform in some direction{}",
                if k.is_finite() { format!("{k:.3e}") } else { "infinite".into() },
                if symmetric {
                    " (the pair angles theta_base_deg and theta_platform_deg together set it)"
                } else {
                    " (the legs join these joints to those of geometry.base_joints_mm: either list may be the one to change)"
                }
            ),
            "spread the joints so that no leg is parallel to another and the legs do not all meet one line: connect each base joint to a platform joint further round the circle, as in a Stewart platform's triangle-of-pairs layout",
        );
    }
}

/// The problem with running `instances` instances at each of `points` grid points over
/// `steps` control steps, if the work is over [`MAX_INSTANCE_STEPS`].
fn workload_problem(instances: u64, points: u64, steps: u64) -> Option<FieldProblem> {
    let total = instances as u128 * points as u128 * steps as u128;
    if total <= MAX_INSTANCE_STEPS as u128 {
        return None;
    }
    let most = MAX_INSTANCE_STEPS as u128 / (points.max(1) as u128 * steps.max(1) as u128);
    Some(FieldProblem {
        field: "montecarlo.instances".into(),
        reason: format!(
            "{instances} instances × {points} grid point(s) × {steps} control steps = {:.3e} instance-steps, over the cap of {:.0e}",
            total as f64, MAX_INSTANCE_STEPS as f64
        ),
        fix: format!(
            "give at most {most} instances (in the study or with --instances), a shorter path or a smaller grid"
        ),
    })
}

/// A TOML key as written in a dotted path: bare if it can be, quoted otherwise.
fn key_in_path(k: &str) -> String {
    if !k.is_empty()
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        k.to_string()
    } else {
        format!("{k:?}")
    }
}

/// The largest magnitude any number of a study may have, in its field's unit. No
/// length, mass, force, rate, gain or count of a study comes near it, and beyond it
/// sums overflow and figures cannot be drawn.
pub const MAX_MAGNITUDE: f64 = 1e12;

/// The dotted paths (`montecarlo.spec[0].below`) of every float in `v` that is not
/// finite or is beyond ±[`MAX_MAGNITUDE`].
pub fn non_finite_fields(v: &toml::Value) -> Vec<(String, f64)> {
    fn walk(v: &toml::Value, path: &str, out: &mut Vec<(String, f64)>) {
        match v {
            toml::Value::Float(f) if !(f.is_finite() && f.abs() <= MAX_MAGNITUDE) => {
                out.push((path.to_string(), *f))
            }
            toml::Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, &format!("{path}[{i}]"), out);
                }
            }
            toml::Value::Table(t) => {
                for (k, x) in t {
                    let p = if path.is_empty() {
                        key_in_path(k)
                    } else {
                        format!("{path}.{}", key_in_path(k))
                    };
                    walk(x, &p, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(v, "", &mut out);
    out
}

/// A TOML error of a study as one message whose first line carries the cause (and,
/// where the text is at hand, the line and column), then the fix; the offending line
/// of `text` follows, indented. An unknown key or value keeps serde's list of the
/// allowed ones; a missing key lists every key the document lacks (by the study's
/// schema), not only the first that serde met. `doc` is the document deserialised,
/// where `text` is not.
pub(crate) fn toml_message(e: &toml::de::Error, text: Option<&str>, doc: Option<&toml::Value>) -> String {
    // serde's and the parser's words, on one line
    let cause = e
        .message()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ");
    // Rust's type names in the user's words
    let mut cause = cause;
    for (rust, words) in [
        ("u8", "a whole number"),
        ("u16", "a whole number"),
        ("u32", "a whole number"),
        ("u64", "a whole number"),
        ("usize", "a whole number"),
        ("i32", "a whole number"),
        ("i64", "a whole number"),
        ("f32", "a number"),
        ("f64", "a number"),
    ] {
        if let Some(head) = cause.strip_suffix(&format!("expected {rust}")) {
            cause = format!("{head}expected {words}");
        }
    }
    // the key a document's error is in (`in `a.b``, the last line of its text)
    let key = e
        .to_string()
        .lines()
        .rev()
        .find_map(|l| {
            l.trim()
                .strip_prefix("in `")
                .and_then(|k| k.strip_suffix('`'))
                .map(str::to_string)
        })
        .filter(|k| !k.is_empty());
    let parsed;
    let doc = match (doc, text) {
        (Some(d), _) => Some(d),
        (None, Some(t)) => {
            parsed = toml::from_str::<toml::Table>(t).ok().map(toml::Value::Table);
            parsed.as_ref()
        }
        (None, None) => None,
    };
    if let (Some(field), Some(doc)) = (cause.strip_prefix("missing field `"), doc) {
        let field = field.split('`').next().unwrap_or("");
        let missing = missing_fields(doc);
        if missing.iter().any(|m| m.rsplit('.').next() == Some(field)) {
            let list: Vec<String> = missing.iter().map(|m| format!("`{m}`")).collect();
            let what = if list.len() == 1 { "field" } else { "fields" };
            return format!(
                "missing {what} {} (fix: add {}; `hexrobust init FILE` writes a study with every key, commented)",
                list.join(", "),
                if list.len() == 1 { "it" } else { "each of them" }
            );
        }
    }
    let fix = if cause.starts_with("unknown field") {
        " (fix: correct the key to one of those, or remove it)"
    } else if cause.starts_with("unknown variant") {
        " (fix: give one of those values)"
    } else if cause.starts_with("invalid type") {
        " (fix: give a value of the expected type)"
    } else if cause.starts_with("duplicate key") {
        " (fix: give the key once)"
    } else if text.is_some() && doc.is_none() {
        " (fix: correct the TOML syntax there)"
    } else {
        ""
    };
    let place = text.zip(e.span()).map(|(t, span)| {
        let start = span.start.min(t.len());
        let before = &t[..start];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = t[line_start..start].chars().count() + 1;
        let source = t[line_start..].lines().next().unwrap_or("");
        (line, column, source)
    });
    match place {
        Some((line, column, source)) => format!(
            "line {line}, column {column}: {cause}{fix}\n  {line:>4} | {source}\n  {:>4} | {}^",
            "",
            " ".repeat(column - 1)
        ),
        None => match key {
            Some(k) => format!("field `{k}`: {cause}{fix}"),
            None => format!("{cause}{fix}"),
        },
    }
}

/// A schema node with its `$ref`s followed and an `Option<T>`'s object branch taken.
fn schema_deref<'a>(s: &'a serde_json::Value, defs: Option<&'a serde_json::Value>) -> &'a serde_json::Value {
    let mut s = s;
    for _ in 0..8 {
        let Some(r) = s.get("$ref").and_then(|r| r.as_str()) else {
            break;
        };
        let name = r.rsplit('/').next().unwrap_or("");
        match defs.and_then(|d| d.get(name)) {
            Some(t) => s = t,
            None => break,
        }
    }
    // `Option<T>` and one-variant wrappers: the one branch that is an object
    for key in ["anyOf", "oneOf", "allOf"] {
        if let Some(branches) = s.get(key).and_then(|b| b.as_array()) {
            let objects: Vec<&serde_json::Value> = branches
                .iter()
                .map(|b| schema_deref(b, defs))
                .filter(|b| b.get("properties").is_some())
                .collect();
            if objects.len() == 1 {
                return objects[0];
            }
        }
    }
    s
}

/// The keys the study's schema allows in the table at `path` (its `properties`), and
/// whether it also allows keys of its own (a map, such as `controllers`, or a table
/// whose validator checks its keys, such as a controller's gains); `None` when `path`
/// is not a table of the schema.
fn schema_keys_at(path: &[&str]) -> Option<(Vec<String>, bool)> {
    let schema = schemars::SchemaGenerator::default().into_root_schema_for::<RawStudy>();
    let root = schema.as_value();
    let defs = root.get("$defs").or_else(|| root.get("definitions"));
    let mut node = schema_deref(root, defs);
    for part in path {
        let next = node
            .get("properties")
            .and_then(|p| p.get(*part))
            .or_else(|| node.get("additionalProperties").filter(|a| a.is_object()))?;
        node = schema_deref(next, defs);
    }
    let keys: Vec<String> = node
        .get("properties")
        .and_then(|p| p.as_object())
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    // a map (`controllers`) or a table whose keys its own validator checks (a
    // controller's gains, which depend on its law)
    let open = node
        .get("additionalProperties")
        .is_some_and(|a| a.is_object() || a.as_bool() == Some(true));
    (!keys.is_empty() || open).then_some((keys, open))
}

/// The dotted paths of every field the study's schema requires that `doc` lacks,
/// in the schema's order, inside the tables `doc` has.
fn missing_fields(doc: &toml::Value) -> Vec<String> {
    let schema = schemars::SchemaGenerator::default().into_root_schema_for::<RawStudy>();
    let root = schema.as_value();
    let defs = root.get("$defs").or_else(|| root.get("definitions"));
    fn walk(
        schema: &serde_json::Value,
        defs: Option<&serde_json::Value>,
        doc: &toml::Table,
        path: &str,
        out: &mut Vec<String>,
    ) {
        let schema = schema_deref(schema, defs);
        let join = |k: &str| {
            if path.is_empty() {
                k.to_string()
            } else {
                format!("{path}.{k}")
            }
        };
        if let Some(required) = schema.get("required").and_then(|r| r.as_array()) {
            for k in required.iter().filter_map(|k| k.as_str()) {
                if !doc.contains_key(k) {
                    out.push(join(k));
                }
            }
        }
        let properties = schema.get("properties").and_then(|p| p.as_object());
        for (k, v) in doc {
            let toml::Value::Table(t) = v else { continue };
            let sub = properties
                .and_then(|p| p.get(k))
                .or_else(|| schema.get("additionalProperties").filter(|a| a.is_object()));
            if let Some(sub) = sub {
                walk(sub, defs, t, &join(k), out);
            }
        }
    }
    let mut out = Vec::new();
    if let toml::Value::Table(t) = doc {
        walk(root, defs, t, "", &mut out);
    }
    out
}

/// Applies `--set section.key=value` overrides to a study document.
fn apply_overrides(doc: &mut toml::Value, overrides: &[String], path: &Path) -> Result<(), StudyError> {
    let parse_err = |message: String| StudyError::Parse {
        path: path.into(),
        message,
    };
    for o in overrides {
        let (key, value) = o.split_once('=').ok_or_else(|| {
            parse_err(format!(
                "--set `{}`: expected section.key=value (fix: give the key, `=` and one TOML value, e.g. --set actuator.mass_kg=5.0)",
                o.escape_debug()
            ))
        })?;
        let parts = override_key(key).map_err(|why| {
            parse_err(format!(
                "--set `{}`: {why} (fix: write the key as its dotted path, bare, e.g. --set controllers.smc.eta=0.5)",
                key.escape_debug()
            ))
        })?;
        let key = parts.join(".");
        let literal = override_value(value).map_err(|why| {
            parse_err(format!(
                "--set `{key}={}`: {why} (fix: give exactly one TOML value: a number, true or false, a quoted string \"…\" or an array […], with nothing after it)",
                value.trim().escape_debug()
            ))
        })?;
        let mut node = &mut *doc;
        for (depth, part) in parts.iter().enumerate() {
            let table = node.as_table_mut().ok_or_else(|| {
                parse_err(format!(
                    "--set `{key}`: `{}` is a value, not a table (fix: set `{}` itself)",
                    parts[..depth].join("."),
                    parts[..depth].join(".")
                ))
            })?;
            if !table.contains_key(*part) {
                // a key the study leaves out but its schema allows is added (an optional
                // setting, a table the file omits); anything else is a slip of spelling
                let allowed = schema_keys_at(&parts[..depth]);
                let known = allowed
                    .as_ref()
                    .is_some_and(|(keys, open)| *open || keys.iter().any(|k| k == part));
                if !known {
                    let here = if depth == 0 {
                        "the study's sections".to_string()
                    } else {
                        format!("`{}`", parts[..depth].join("."))
                    };
                    let mut keys: Vec<String> = table.keys().cloned().collect();
                    if let Some((schema_keys, _)) = &allowed {
                        for k in schema_keys {
                            if !keys.contains(k) {
                                keys.push(k.clone());
                            }
                        }
                    }
                    return Err(parse_err(format!(
                        "--set `{key}`: the study has no field `{}`; check the spelling against the study file (the keys {here} may have: {})",
                        parts[..=depth].join("."),
                        keys.join(", ")
                    )));
                }
                let fresh = if depth + 1 == parts.len() {
                    literal.clone()
                } else {
                    toml::Value::Table(toml::Table::new())
                };
                table.insert(part.to_string(), fresh);
                if depth + 1 == parts.len() {
                    break;
                }
            }
            let old = &table[*part];
            if depth + 1 == parts.len() {
                // A table may be replaced by an inline table or by a list: several
                // fields take either form (a gain axis as `{ from, to, steps }` or as
                // its values). A plain value in its place is a slip.
                if let (toml::Value::Table(t), false) = (old, literal.is_table() || literal.is_array()) {
                    let keys: Vec<&str> = t.keys().map(String::as_str).collect();
                    return Err(parse_err(format!(
                        "--set `{key}`: is a table, not a value (fix: set one of its keys: {})",
                        keys.iter()
                            .map(|k| format!("{key}.{k}"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
                table.insert(part.to_string(), literal.clone());
                break;
            }
            node = table.get_mut(*part).expect("checked above");
        }
    }
    Ok(())
}

/// The segments of a `--set` key: bare TOML keys (letters, digits, `_` and `-`)
/// joined by dots, each segment non-empty.
fn override_key(key: &str) -> Result<Vec<&str>, String> {
    let key = key.trim();
    if key.is_empty() {
        return Err("the key before `=` is empty".into());
    }
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let n = i + 1;
        if part.is_empty() {
            return Err(format!(
                "segment {n} of the key is empty (two dots, or a dot at an end)"
            ));
        }
        if let Some(c) = part
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
        {
            let what = match c {
                '"' | '\'' => "a quote: quoted keys are not read here".to_string(),
                c if c.is_whitespace() => "white space".to_string(),
                c => format!("`{}`", c.escape_debug()),
            };
            return Err(format!(
                "segment {n} of the key, `{}`, holds {what}; a key is letters, digits, `_` and `-`",
                part.escape_debug()
            ));
        }
    }
    Ok(parts)
}

/// A `--set` value: exactly one TOML value (`0.5`, `true`, `"sign"`, `[0, 0, 40]`,
/// `{ a = 1 }`), or, for convenience, a bare word that starts with a letter and holds
/// no TOML syntax (`sign`), read as a string. Anything after the value (a newline, a
/// table, a comment) is refused, so that no text is dropped silently.
fn override_value(value: &str) -> Result<toml::Value, String> {
    use serde::Deserialize as _;
    let text = value.trim();
    if text.is_empty() {
        return Err("no value after `=`".into());
    }
    match toml::Value::deserialize(toml::de::ValueDeserializer::new(text)) {
        Ok(v) => Ok(v),
        Err(e) => {
            let bare = text.starts_with(|c: char| c.is_alphabetic())
                && !text.chars().any(|c| {
                    c.is_control() || matches!(c, '"' | '\'' | '#' | '=' | '[' | ']' | '{' | '}' | ',')
                });
            if bare {
                return Ok(toml::Value::String(text.to_string()));
            }
            let cause = e.message().trim().to_string();
            let extra = if text.contains('\n') || text.contains('\r') {
                "; it spans more than one line"
            } else if text.contains('#') {
                "; a `#` starts a comment, which a value cannot hold"
            } else {
                ""
            };
            Err(format!("is not one TOML value ({cause}){extra}"))
        }
    }
}

/// Newton–Raphson iterations of forward kinematics per 50 Hz frame (warm-started from
/// the previous frame; see [`crate::kernel`]).
pub const FK_ITERATIONS: usize = 3;

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: &str = include_str!("../../studies/paper.toml");

    fn with(old: &str, new: &str) -> Result<Study, StudyError> {
        assert!(PAPER.contains(old), "fixture text `{old}` not in paper.toml");
        Study::parse(&PAPER.replacen(old, new, 1), Path::new("bad.toml"))
    }

    fn message(r: Result<Study, StudyError>) -> String {
        r.expect_err("the study should be rejected").to_string()
    }

    /// The paper study's screw: the efficiencies derived from its thread (acme, normal
    /// flank angle), the calibrated back-drive efficiency kept; the same screw by its
    /// lead angle and its friction angle gives the same efficiencies.
    #[test]
    fn the_paper_studys_screw_derives_its_efficiencies() {
        let s = Study::parse(PAPER, Path::new("studies/paper.toml")).unwrap();
        let t = s.screw.expect("the paper study gives [friction.screw]");
        assert_eq!(s.screw_lead_mm(), Some(2.0));
        assert!(
            (s.friction.backdrive_efficiency + 0.15).abs() < 1e-3,
            "{:?}",
            s.friction
        );
        assert!(
            (s.friction.forward_efficiency - 0.4604).abs() < 1e-4,
            "{:?}",
            s.friction
        );
        assert_eq!(s.friction.forward_efficiency, t.forward_efficiency());
        assert!(s.friction.self_locking());
        let lam = t.lead_angle_rad().to_degrees();
        let phi = 0.1014f64.atan().to_degrees();
        let text = PAPER
            .replacen("mean_diameter_mm = 7.0", &format!("lead_angle_deg = {lam:?}"), 1)
            .replacen(
                "friction_coefficient = 0.1014",
                &format!("friction_angle_deg = {phi:?}"),
                1,
            )
            .replacen(
                "\"friction.screw.friction_coefficient\"",
                "\"friction.screw.friction_angle_deg\"",
                1,
            );
        let by_angles = Study::parse(&text, Path::new("angles.toml")).unwrap();
        assert!((by_angles.friction.forward_efficiency - s.friction.forward_efficiency).abs() < 1e-12);
        assert!((by_angles.friction.backdrive_efficiency - s.friction.backdrive_efficiency).abs() < 1e-12);
        // the notices: the calibrated values outside their ranges, the derived ones not
        assert!(
            s.notices
                .iter()
                .any(|n| n.starts_with("actuator.mass_kg = 5 kg is outside")),
            "{:?}",
            s.notices
        );
        assert!(
            s.notices
                .iter()
                .any(|n| n.starts_with("friction.coulomb_n = 1 N")),
            "{:?}",
            s.notices
        );
        assert!(
            !s.notices.iter().any(|n| n.contains("efficiency")),
            "{:?}",
            s.notices
        );
        // a steep screw: its derived lead angle and efficiencies leave their ranges
        let steep = with("mean_diameter_mm = 7.0", "mean_diameter_mm = 1.0").unwrap();
        for field in [
            "friction.screw.lead_angle_deg",
            "friction.forward_efficiency",
            "friction.backdrive_efficiency",
        ] {
            assert!(
                steep
                    .notices
                    .iter()
                    .any(|n| n.starts_with(&format!("{field} (derived from [friction.screw]) = "))),
                "{field}: {:?}",
                steep.notices
            );
        }
        // negative or jammed screws are errors
        let m = message(with("lead_mm = 2.0", "lead_mm = -2.0"));
        assert!(m.contains("friction.screw.lead_mm"), "{m}");
        let m = message(with("friction_coefficient = 0.1014", "friction_angle_deg = 95.0"));
        assert!(
            m.contains("friction.screw.friction_angle_deg") && m.contains("[0°, 90°)"),
            "{m}"
        );
    }

    #[test]
    fn the_paper_study_is_valid_and_its_path_stays_in_the_stroke() {
        let s = Study::parse(PAPER, Path::new("studies/paper.toml")).unwrap();
        let sp = s.setpoints().unwrap();
        assert_eq!(sp.len(), (s.path.duration_s() / s.dt_s).round() as usize + 1);
        assert_eq!(s.log_every, 20);
    }

    #[test]
    fn a_set_value_is_exactly_one_toml_value() {
        let set =
            |o: &str| Study::parse_with(PAPER, Path::new("p.toml"), &[o.to_string()]).map(|s| s.actuator);
        assert!(set("actuator.mass_kg=6.0").is_ok());
        for (o, want) in [
            ("actuator.mass_kg=5\n[x]\ny = 1", "spans more than one line"),
            ("actuator.mass_kg=5 # 6", "a `#` starts a comment"),
            ("actuator.mass_kg=5 6", "is not one TOML value"),
            ("actuator.mass_kg=", "no value after `=`"),
            ("actuator.mass_kg=[1, 2", "is not one TOML value"),
            ("actuator..mass_kg=5", "segment 2 of the key is empty"),
            (".actuator.mass_kg=5", "segment 1 of the key is empty"),
            ("actuator.mass_kg.=5", "segment 3 of the key is empty"),
            ("\"actuator\".mass_kg=5", "a quote"),
            ("actuator.mass kg=5", "white space"),
            ("=5", "the key before `=` is empty"),
            ("actuator.mass_kg", "expected section.key=value"),
            ("actuator=5", "is a table, not a value"),
            (
                "actuator.mass_kg.x=5",
                "`actuator.mass_kg` is a value, not a table",
            ),
            ("actuator.mas_kg=5", "the keys `actuator` may have: mass_kg,"),
            ("nosuch.key=5", "the study has no field `nosuch`"),
        ] {
            let m = set(o).expect_err(o).to_string();
            assert!(m.starts_with("p.toml: --set `"), "{o}: {m}");
            assert!(m.contains(want), "{o}: {want}: {m}");
        }
        // a key the file leaves out but the schema allows is added, and so is a
        // table it omits; a new table in a map (a controller) is added too, and then
        // checked as the file would be
        let s = Study::parse_with(
            PAPER,
            Path::new("p.toml"),
            &["controllers.smc.coulomb_model_n=0.5".to_string()],
        )
        .unwrap();
        let crate::model::controller::Controller::Smc(smc) =
            s.controllers.iter().find(|c| c.name == "smc").unwrap().controller
        else {
            unreachable!()
        };
        assert_eq!(smc.coulomb.force, 0.5);
        let m = set("controllers.fresh.eta=0.5")
            .expect_err("a controller without a law")
            .to_string();
        assert!(m.contains("controllers.fresh"), "{m}");
        // a controller's keys are its law's, checked by the controller's validation
        let m = set("controllers.smc.etta=0.5")
            .expect_err("not a gain")
            .to_string();
        assert!(
            m.contains("field `controllers.smc.etta`: is not a key of the smc law"),
            "{m}"
        );
        // a section added whole must then be complete
        let m = set("switching_gain.initial_offset_stroke_fraction=0.01")
            .expect_err("an incomplete section")
            .to_string();
        assert!(m.contains("switching_gain.eta_over_eta_min"), "{m}");
        // a bare word is a string, as before
        let s = Study::parse_with(
            PAPER,
            Path::new("p.toml"),
            &["study.description=plain".to_string()],
        )
        .unwrap();
        assert_eq!(s.description, "plain");
    }

    #[test]
    fn a_toml_error_says_its_cause_on_the_first_line_and_lists_what_is_missing() {
        let first = |r: Result<Study, StudyError>| message(r).lines().next().unwrap().to_string();
        let m = first(with("mass_kg = 5.0", "mas_kg = 5.0"));
        assert!(
            m.starts_with("bad.toml: line ")
                && m.contains("unknown field `mas_kg`, expected one of `mass_kg`")
                && m.contains("(fix: "),
            "{m}"
        );
        let m = first(with("substeps = 2", "substeps = \"two\""));
        assert!(
            m.contains("invalid type: string \"two\", expected a whole number (fix: "),
            "{m}"
        );
        let m = first(Study::parse(
            "[study]\nname = \"x\"\n[geometry]\nr_base_mm = 1.0\n",
            Path::new("bad.toml"),
        ));
        for f in [
            "`actuator`",
            "`focus`",
            "`geometry.home_height_mm`",
            "`geometry.stroke_max_mm`",
        ] {
            assert!(m.contains(f), "{f}: {m}");
        }
        assert!(
            m.starts_with("bad.toml: missing fields ") && m.contains("hexrobust init"),
            "{m}"
        );
        let m = first(Study::parse("[study\n", Path::new("bad.toml")));
        assert!(
            m.contains("line 1, column 7: invalid table header") && m.contains("fix:"),
            "{m}"
        );
    }

    #[test]
    fn unknown_key_is_named_with_its_place() {
        let m = message(with("mass_kg = 5.0", "mass_kg = 5.0\nmas_kg = 3.0"));
        assert!(m.starts_with("bad.toml: "), "{m}");
        assert!(m.contains("unknown field `mas_kg`"), "{m}");
        assert!(m.contains("line"), "{m}");
    }

    #[test]
    fn wrong_type_is_named() {
        let m = message(with("substeps = 2", "substeps = \"eight\""));
        assert!(m.contains("substeps") || m.contains("invalid type"), "{m}");
    }

    #[test]
    fn non_physical_values_are_rejected_with_field_reason_and_fix() {
        let m = message(with("mass_kg = 5.0", "mass_kg = -1.0"));
        assert!(
            m.contains("field `actuator.mass_kg`: -1 must be greater than 0 (fix: give a positive value)"),
            "{m}"
        );
        let m = message(with("r_platform_mm = 130.0", "r_platform_mm = 180.0"));
        assert!(
            m.contains("field `geometry.r_platform_mm`") && m.contains("r_platform_mm < r_base_mm"),
            "{m}"
        );
        let m = message(with("stroke_max_mm = 598.0", "stroke_max_mm = 300.0"));
        assert!(m.contains("field `geometry.stroke_max_mm`"), "{m}");
        let m = message(with("log_rate_hz = 50.0", "log_rate_hz = 300.0"));
        assert!(m.contains("field `simulation.log_rate_hz`"), "{m}");
        let m = message(with("phi_mm_s = 250.0", "phi_mm_s = 0.0"));
        assert!(m.contains("field `controllers.smc.phi_mm_s`"), "{m}");
        let m = message(with("sweep_blend_s = 0.5", "sweep_blend_s = 5.0"));
        assert!(
            m.contains("field `trajectory.sweep_blend_s`") && m.contains("speed × blend ≤ distance"),
            "{m}"
        );
    }

    /// The paper study's `[initial]` line, replaced by `table` (the lines of a new one).
    fn with_initial(table: &str) -> Result<Study, StudyError> {
        let start = PAPER.find("[initial]").expect("the paper study has [initial]");
        let end = start + PAPER[start..].find("\n\n").expect("a blank line ends it");
        let text = format!("{}[initial]\n{table}{}", &PAPER[..start], &PAPER[end..]);
        Study::parse(&text, Path::new("initial.toml"))
    }

    /// A vertical pose offset dz moves every leg of the level platform by the closed
    /// form √(l² − q_z² + (q_z + dz)²) − l (q the leg vector at the first pose), the
    /// leg offsets add to it, and without `[initial]` every offset is 0.
    #[test]
    fn the_initial_pose_offset_is_the_legs_closed_form_and_leg_offsets_add() {
        let dz = -1.5e-3;
        let st = with_initial(
            "pose_offset_mm = [0.0, 0.0, -1.5]\nleg_offsets_mm = [0.1, 0.0, 0.0, 0.0, 0.0, -0.2]\n",
        )
        .unwrap();
        let joints = st.geometry.joints::<f64>();
        let start = st.path.trajectory().start();
        let (q, _) = kinematics::leg_vectors(&joints, &start);
        let extra = [0.1e-3, 0.0, 0.0, 0.0, 0.0, -0.2e-3];
        for i in 0..6 {
            let l = (q[i][0] * q[i][0] + q[i][1] * q[i][1] + q[i][2] * q[i][2]).sqrt();
            let lz = (l * l - q[i][2] * q[i][2] + (q[i][2] + dz).powi(2)).sqrt();
            let want = lz - l + extra[i];
            let got = st.initial_offsets_m[i];
            assert!((got - want).abs() < 1e-12, "leg {}: {got} vs {want}", i + 1);
            assert!((st.nominal_instance().legs[i].initial_offset_m - got).abs() == 0.0);
        }
        // a platform 1.5 mm low shortens every leg by nearly as much
        assert!(st.initial_offsets_m[1..5]
            .iter()
            .all(|&o| o < -1.2e-3 && o > -1.5e-3));
        let start = PAPER.find("[initial]").unwrap();
        let end = start + PAPER[start..].find("\n\n").unwrap();
        let none = Study::parse(
            &format!("{}{}", &PAPER[..start], &PAPER[end..]),
            Path::new("p.toml"),
        )
        .unwrap();
        assert_eq!(none.initial_offsets_m, [0.0; 6]);
    }

    /// Offsets too large, not finite or drawn beyond the stroke are refused naming the
    /// field and the fix.
    #[test]
    fn bad_initial_offsets_are_refused_naming_the_field() {
        names_field(
            with_initial("leg_offsets_mm = [0.0, 60.0, 0.0, 0.0, 0.0, 0.0]\n"),
            "initial.leg_offsets_mm[1]",
        );
        names_field(
            with_initial("leg_offsets_mm = [0.0, nan, 0.0, 0.0, 0.0, 0.0]\n"),
            "initial.leg_offsets_mm[1]",
        );
        names_field(
            with_initial("pose_offset_deg = [0.0, 0.0, 30.0]\n"),
            "initial.pose_offset_deg[2]",
        );
        names_field(
            with_initial("pose_offset_mm = [0.0, 0.0, 80.0]\n"),
            "initial.pose_offset_mm[2]",
        );
        let mc = "\n[montecarlo]\ninstances = 4\nsampler = \"random\"\nseed = 1\n[uncertainty.initial]\n";
        let text = format!("{PAPER}{mc}leg_offset_mm = {{ range = [-200.0, 0.0] }}\n");
        let m = names_field(
            Study::parse(&text, Path::new("u.toml")),
            "uncertainty.initial.leg_offset_mm",
        );
        assert!(m.contains("outside the stroke"), "{m}");
        let text = format!("{PAPER}{mc}leg_offset_mm = {{ percent = 10 }}\n");
        names_field(
            Study::parse(&text, Path::new("u.toml")),
            "uncertainty.initial.leg_offset_mm.percent",
        );
        // a range inside the stroke is one independent draw per leg, added to the offset
        let text = format!("{PAPER}{mc}leg_offset_mm = {{ range = [-0.5, 0.5] }}\n");
        let st = Study::parse(&text, Path::new("u.toml")).unwrap();
        let mc = st.montecarlo.as_ref().unwrap();
        assert_eq!(mc.dims(), 6);
        let values = [0.1, -0.2, 0.3, -0.4, 0.5, 0.0];
        let inst = mc.instance_of_values(&st.nominal_instance(), 3, &values);
        for i in 0..6 {
            let want = st.initial_offsets_m[i] + values[i] * 1e-3;
            assert!((inst.legs[i].initial_offset_m - want).abs() < 1e-15);
        }
    }

    /// A switching-gain study's start offsets: a fraction of the stroke from 0 to the
    /// cap, the offset it gives in metres, and anything else refused naming the field.
    #[test]
    fn start_offsets_are_a_fraction_of_the_stroke_and_bad_ones_are_refused() {
        let base = concat!(env!("CARGO_MANIFEST_DIR"), "/studies/switching_gain.toml");
        let with = |f: &str| {
            Study::parse(
                &format!("extends = \"{base}\"\n[switching_gain]\ninitial_offset_stroke_fraction = {f}\n"),
                Path::new("/tmp/offset_start.toml"),
            )
        };
        let st = with("0.004").unwrap();
        assert!((st.start_offset_m() - 0.004 * (0.598 - 0.3948)).abs() < 1e-15);
        let plain = Study::load(Path::new(base)).unwrap();
        assert_eq!(plain.start_offset_m(), 0.0);
        for bad in ["0.2", "-0.001", "nan"] {
            let m = names_field(with(bad), "switching_gain.initial_offset_stroke_fraction");
            assert!(bad == "nan" || m.contains("0.1"), "{bad}: {m}");
        }
    }

    /// The drive's elements may be uncertain: each draw goes into the leg's drive in SI
    /// units, and a deadband range reaching 1 is refused.
    #[test]
    fn the_drive_elements_are_sampled_into_the_legs() {
        let mc = "\n[montecarlo]\ninstances = 4\nsampler = \"random\"\nseed = 1\n[uncertainty.actuator]\n";
        let text = format!(
            "{PAPER}{mc}pwm_deadband = {{ range = [0.0, 0.1] }}\nelectrical_time_constant_ms = {{ range = [0.5, 2.0], per_leg = true }}\nbacklash_mm = {{ range = [0.0, 0.3] }}\n"
        );
        let st = Study::parse(&text, Path::new("u.toml")).unwrap();
        let m = st.montecarlo.as_ref().unwrap();
        let names: Vec<String> = m.params.iter().flat_map(|p| p.csv_columns()).collect();
        assert!(
            names.contains(&"actuator_pwm_deadband_fraction".to_string()),
            "{names:?}"
        );
        assert!(
            names.contains(&"actuator_electrical_time_constant_leg6_ms".to_string()),
            "{names:?}"
        );
        let values: Vec<f64> = m
            .params
            .iter()
            .flat_map(|p| {
                (0..p.legs.draws()).map(move |j| match p.param.section_key().1 {
                    "pwm_deadband" => 0.05,
                    "backlash_mm" => 0.2,
                    _ => 1.0 + j as f64 * 0.1,
                })
            })
            .collect();
        let inst = m.instance_of_values(&st.nominal_instance(), 0, &values);
        for (i, l) in inst.legs.iter().enumerate() {
            assert_eq!(l.drive.pwm_deadband, 0.05);
            assert!((l.drive.backlash_m - 0.2e-3).abs() < 1e-18);
            assert!((l.drive.electrical_time_constant_s - (1.0 + i as f64 * 0.1) * 1e-3).abs() < 1e-15);
        }
        let text = format!("{PAPER}{mc}pwm_deadband = {{ range = [0.5, 1.0] }}\n");
        names_field(
            Study::parse(&text, Path::new("u.toml")),
            "uncertainty.actuator.pwm_deadband",
        );
    }

    #[test]
    fn every_problem_is_reported_at_once() {
        let text = PAPER.replacen("mass_kg = 5.0", "mass_kg = 0.0", 1).replacen(
            "force_max_n = 150.0",
            "force_max_n = -3.0",
            1,
        );
        let m = message(Study::parse(&text, Path::new("bad.toml")));
        assert!(
            m.contains("actuator.mass_kg") && m.contains("actuator.force_max_n"),
            "{m}"
        );
    }

    /// The problems of a rejected study, as (field, message).
    fn problems(r: Result<Study, StudyError>) -> Vec<FieldProblem> {
        match r {
            Err(StudyError::Invalid { problems, .. }) => problems,
            other => panic!("expected an invalid study, got {other:?}"),
        }
    }

    fn names_field(r: Result<Study, StudyError>, field: &str) -> String {
        let m = message(r);
        assert!(m.contains(&format!("field `{field}`")), "{field}: {m}");
        assert!(m.contains("(fix: "), "{m}");
        m
    }

    #[test]
    fn non_finite_numbers_anywhere_are_named_by_their_dotted_path() {
        for (old, new, field) in [
            ("mass_kg = 5.0", "mass_kg = nan", "actuator.mass_kg"),
            (
                "stroke_max_mm = 598.0",
                "stroke_max_mm = inf",
                "geometry.stroke_max_mm",
            ),
            (
                "stroke_max_mm = 598.0",
                "stroke_max_mm = -inf",
                "geometry.stroke_max_mm",
            ),
            (
                "com_offset_mm = [0.0, 0.0, 40.0]",
                "com_offset_mm = [0.0, nan, 40.0]",
                "payload.com_offset_mm[1]",
            ),
            ("hold_end_s = 0.5", "hold_end_s = +inf", "trajectory.hold_end_s"),
            (
                "control_rate_hz = 1000.0",
                "control_rate_hz = inf",
                "simulation.control_rate_hz",
            ),
            ("eta = 0.13", "eta = nan", "controllers.smc.eta"),
            (
                "smc_mean_power_w = 9.62",
                "smc_mean_power_w = nan",
                "paper.smc_mean_power_w",
            ),
            ("r_base_mm = 170.0", "r_base_mm = nan", "geometry.r_base_mm"),
        ] {
            let ps = problems(with(old, new));
            assert!(ps.iter().any(|p| p.field == field), "{field}: {ps:?}");
            // reported once, by its path, not again by the field's range check
            assert_eq!(
                ps.iter().filter(|p| p.field == field).count(),
                1,
                "{field}: {ps:?}"
            );
            assert!(ps.iter().all(|p| !p.fix.is_empty()), "{ps:?}");
        }
        let m = message(with("mass_kg = 5.0", "mass_kg = nan"));
        assert!(
            m.contains("field `actuator.mass_kg`: NaN is not a finite number"),
            "{m}"
        );
    }

    #[test]
    fn non_finite_numbers_given_with_set_are_rejected_too() {
        let dir = std::env::temp_dir().join(format!("hexrobust-study-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("paper.toml");
        std::fs::write(&f, PAPER).unwrap();
        for (set, field) in [
            ("actuator.mass_kg=nan", "actuator.mass_kg"),
            ("controllers.smc.phi_mm_s=inf", "controllers.smc.phi_mm_s"),
            ("study.name=\"\"", "study.name"),
            ("study.name=\"../up\"", "study.name"),
        ] {
            let r = Study::load_with(&f, &[set.to_string()]);
            names_field(r, field);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_study_name_must_be_a_plain_directory_name() {
        for bad in [
            "\"\"",
            "\"/etc\"",
            "\"a/b\"",
            "'a\\b'",
            "\"..\"",
            "\"../reports\"",
            "\".hidden\"",
            "\"tab\\there\"",
            "\"new\\nline\"",
            "\" padded\"",
            "\"C:drive\"",
        ] {
            let m = names_field(with("name = \"paper\"", &format!("name = {bad}")), "study.name");
            assert!(m.contains("a plain name such as `robustness`"), "{m}");
        }
        let long = format!("name = \"{}\"", "x".repeat(MAX_NAME_BYTES + 1));
        names_field(with("name = \"paper\"", &long), "study.name");
        let ok = format!("name = \"{}\"", "x".repeat(MAX_NAME_BYTES));
        assert!(with("name = \"paper\"", &ok).is_ok());
        assert!(with("name = \"paper\"", "name = \"paper-v2_run 3\"").is_ok());
    }

    #[test]
    fn step_counts_are_capped_before_the_path_is_built() {
        for (old, new, field) in [
            (
                "control_rate_hz = 1000.0",
                "control_rate_hz = 1e308",
                "simulation.control_rate_hz",
            ),
            (
                "control_rate_hz = 1000.0",
                "control_rate_hz = 1e7",
                "simulation.control_rate_hz",
            ),
            ("hold_end_s = 0.5", "hold_end_s = 1e308", "trajectory.hold_end_s"),
            ("hold_end_s = 0.5", "hold_end_s = 1e7", "trajectory.hold_end_s"),
            (
                "hold_start_s = 0.5",
                "hold_start_s = 1e5",
                "trajectory.hold_start_s",
            ),
            (
                "sweep_length_mm = 100.0",
                "sweep_length_mm = 1e308",
                "trajectory.sweep_length_mm",
            ),
            ("z_step_mm = 40.0", "z_step_mm = 1e12", "trajectory.z_step_mm"),
        ] {
            let m = names_field(with(old, new), field);
            let v: f64 = new.split('=').nth(1).unwrap().trim().parse().unwrap();
            if v > MAX_MAGNITUDE {
                // refused for its size before any step is counted
                assert!(m.contains("beyond ±1e12"), "{m}");
            } else {
                assert!(m.contains("control steps") && m.contains("4000000"), "{m}");
            }
        }
        // just at the cap: 3999 s of hold at 1 kHz (the path is 18 s) is valid
        let s = with("hold_end_s = 0.5", "hold_end_s = 3900.5").unwrap();
        assert!(s.control_steps() <= MAX_CONTROL_STEPS, "{}", s.control_steps());
        names_field(
            with("hold_end_s = 0.5", "hold_end_s = 4000.5"),
            "trajectory.hold_end_s",
        );
    }

    #[test]
    fn a_run_shorter_than_one_control_step_is_rejected() {
        // 18 s of path at 0.01 Hz: no control step
        let text = PAPER
            .replacen("control_rate_hz = 1000.0", "control_rate_hz = 0.01", 1)
            .replacen("log_rate_hz = 50.0", "log_rate_hz = 0.01", 1)
            .replacen("velocity_cutoff_hz = 30.0", "velocity_cutoff_hz = 0.001", 1);
        let m = names_field(
            Study::parse(&text, Path::new("bad.toml")),
            "simulation.control_rate_hz",
        );
        assert!(m.contains("shorter than one control period"), "{m}");
    }

    #[test]
    fn the_control_step_count_is_the_setpoint_count() {
        let s = Study::parse(PAPER, Path::new("paper.toml")).unwrap();
        assert_eq!(s.control_steps(), s.setpoints().unwrap().len() as u64);
        assert_eq!(s.grid_points(), 1);
        assert!(s.check_workload(1000).is_ok());
        // the paper's path (23.85 s, 23,853 steps) takes at most MAX_INSTANCE_STEPS / steps
        // instances, fewer than the 32-bit index allows: the cap is exact at its edge
        let most = MAX_INSTANCE_STEPS / s.control_steps();
        assert!(most < crate::study::uncertainty::MAX_INSTANCES, "{most}");
        assert!(s.check_workload(most).is_ok());
        let m = s.check_workload(most + 1).unwrap_err().to_string();
        assert!(
            m.contains("instance-steps") && m.contains(&format!("give at most {most} instances")),
            "{m}"
        );
        // a path short enough (a faster sweep and z step: 18 s) takes every 32-bit index
        let short = Study::parse(
            &PAPER
                .replacen("sweep_speed_mm_s = 20.3", "sweep_speed_mm_s = 30.0", 1)
                .replacen("z_speed_mm_s = 4.0", "z_speed_mm_s = 5.5", 1),
            Path::new("paper.toml"),
        )
        .unwrap();
        assert!(short.control_steps() * crate::study::uncertainty::MAX_INSTANCES <= MAX_INSTANCE_STEPS);
        assert!(short
            .check_workload(crate::study::uncertainty::MAX_INSTANCES)
            .is_ok());
        let m = s.check_workload(0).unwrap_err().to_string();
        assert!(m.contains("montecarlo.instances"), "{m}");
        let m = s
            .check_workload(crate::study::uncertainty::MAX_INSTANCES + 1)
            .unwrap_err()
            .to_string();
        assert!(m.contains("montecarlo.instances"), "{m}");
        // a 2000 s path: 2 × 10^6 steps × 4.3 × 10^9 instances is over the cap
        let long = with("hold_end_s = 0.5", "hold_end_s = 2000.0").unwrap();
        let m = long
            .check_workload(crate::study::uncertainty::MAX_INSTANCES)
            .unwrap_err()
            .to_string();
        assert!(m.contains("instance-steps") && m.contains("give at most"), "{m}");
        assert!(long.check_workload(1000).is_ok());
        assert_eq!(long.epsilon_n(), None);
    }

    #[test]
    fn pair_angles_are_exclusive_and_joints_may_not_coincide() {
        for (old, new, field) in [
            (
                "theta_base_deg = 96.0",
                "theta_base_deg = 0.0",
                "geometry.theta_base_deg",
            ),
            (
                "theta_base_deg = 96.0",
                "theta_base_deg = 120.0",
                "geometry.theta_base_deg",
            ),
            (
                "theta_platform_deg = 23.0",
                "theta_platform_deg = 120.0",
                "geometry.theta_platform_deg",
            ),
            (
                "theta_platform_deg = 23.0",
                "theta_platform_deg = 0.0",
                "geometry.theta_platform_deg",
            ),
            (
                "theta_platform_deg = 23.0",
                "theta_platform_deg = -5.0",
                "geometry.theta_platform_deg",
            ),
        ] {
            let m = names_field(with(old, new), field);
            assert!(m.contains("(0, 120)"), "{m}");
        }
        // inside the open interval but so close to its end that two joints are < 1 mm apart
        let m = names_field(
            with("theta_platform_deg = 23.0", "theta_platform_deg = 0.2"),
            "geometry.theta_platform_deg",
        );
        assert!(
            m.contains("platform joints are") && m.contains("closer than 1 mm"),
            "{m}"
        );
        let m = names_field(
            with("theta_base_deg = 96.0", "theta_base_deg = 119.8"),
            "geometry.theta_base_deg",
        );
        assert!(m.contains("base joints are"), "{m}");
    }

    #[test]
    fn the_invalid_fixtures_name_their_field_and_the_studies_stay_valid() {
        for (file, field) in [
            ("nan_threshold", "montecarlo.spec[0].below"),
            ("infinite_stroke", "geometry.stroke_max_mm"),
            ("huge_control_rate", "simulation.control_rate_hz"),
            ("long_hold", "trajectory.hold_end_s"),
            ("huge_sweep_axis", "sweep.\"controllers.smc.eta\".steps"),
            ("duplicate_spec_name", "montecarlo.spec[2].name"),
            ("study_name_path", "study.name"),
            ("coincident_joints", "geometry.theta_base_deg"),
            ("empty_truncation_window", "uncertainty.payload.mass_kg.truncate"),
            ("negative_mass", "actuator.mass_kg"),
            ("breakaway_below_coulomb", "uncertainty.friction.breakaway_n"),
        ] {
            let path = PathBuf::from(format!("studies/invalid/{file}.toml"));
            let m = message(Study::load(&path));
            assert!(m.starts_with(&format!("{}: ", path.display())), "{m}");
            assert!(
                m.contains(&format!("field `{field}`")) && m.contains("(fix: "),
                "{file}: {m}"
            );
        }
        for file in [
            "paper",
            "robustness",
            "switching_gain",
            "chattering",
            "gain_margin",
        ] {
            let s = Study::load(Path::new(&format!("studies/{file}.toml"))).unwrap();
            assert!(s.control_steps() <= MAX_CONTROL_STEPS);
            assert!(s
                .check_workload(s.montecarlo.as_ref().map_or(1, |m| m.instances))
                .is_ok());
        }
    }

    #[test]
    fn a_path_that_leaves_the_stroke_names_the_time_and_the_pose() {
        let s = with("z_step_mm = 40.0", "z_step_mm = 140.0").unwrap();
        let m = s.setpoints().unwrap_err().to_string();
        assert!(
            m.starts_with("bad.toml: the trajectory cannot be followed: at t = "),
            "{m}"
        );
        assert!(
            m.contains("pose (x, y, z) = (") && m.contains("outside the stroke"),
            "{m}"
        );
    }

    /// `[geometry]` of the paper's study replaced by `geometry` (the rest of the file kept).
    fn with_geometry(geometry: &str) -> String {
        let start = PAPER.find("[geometry]").unwrap();
        let end = PAPER.find("[actuator]").unwrap();
        format!("{}{geometry}\n{}", &PAPER[..start], &PAPER[end..])
    }

    fn joints_toml(pts: &[[f64; 3]; 6]) -> String {
        let rows: Vec<String> = pts
            .iter()
            .map(|p| format!("[{}, {}, {}]", p[0] * 1e3, p[1] * 1e3, p[2] * 1e3))
            .collect();
        format!("[{}]", rows.join(", "))
    }

    /// The explicit layout holding the symmetric layout's own joints is the same
    /// platform to the bit: the joints at both precisions, inverse and forward
    /// kinematics, the set-points and loads, and a run of every controller.
    #[test]
    fn the_explicit_form_of_the_symmetric_joints_gives_bit_identical_results() {
        use crate::model::kinematics;
        let s = Study::parse(PAPER, Path::new("paper.toml")).unwrap();
        let mut e = s.clone();
        e.geometry = s.geometry.explicit();
        assert!(matches!(e.geometry.layout, JointLayout::Explicit { .. }));
        let (a, b) = (s.geometry.joints::<f32>(), e.geometry.joints::<f32>());
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        let (a, b) = (s.geometry.joints::<f64>(), e.geometry.joints::<f64>());
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        let pose = [0.01, -0.02, 0.5, 0.05, -0.03, 0.02];
        let la = kinematics::inverse(&a, &pose).unwrap();
        assert_eq!(la, kinematics::inverse(&b, &pose).unwrap());
        let guess = s.geometry.home_pose();
        let opts = kinematics::FkOptions::for_precision::<f64>();
        assert_eq!(
            kinematics::forward(&a, &la, &guess, opts).unwrap(),
            kinematics::forward(&b, &la, &guess, opts).unwrap()
        );
        let (spa, spb) = (s.setpoints().unwrap(), e.setpoints().unwrap());
        assert_eq!(spa.x_d, spb.x_d);
        assert_eq!(spa.v_d, spb.v_d);
        assert_eq!(spa.a_d, spb.a_d);
        assert_eq!(spa.load_per_kg, spb.load_per_kg);
        let (spa, spb) = (spa.truncated(2000), spb.truncated(2000));
        for c in &s.controllers {
            let r = crate::kernel::Record::None;
            let (ma, _) = crate::kernel::simulate::<f64>(&s.scenario(c), &spa, r);
            let (mb, _) = crate::kernel::simulate::<f64>(&e.scenario(c), &spb, r);
            assert_eq!(ma, mb, "{} (f64)", c.name);
            let (ma, _) = crate::kernel::simulate::<f32>(&s.scenario(c), &spa, r);
            let (mb, _) = crate::kernel::simulate::<f32>(&e.scenario(c), &spb, r);
            assert_eq!(ma, mb, "{} (f32)", c.name);
        }
        // written in a study file (mm, printed to the shortest exact decimal and read
        // back, which can round the last bit of the m → mm → m conversion), the same
        // joints are within 1e-15 m and the set-points within 1e-12 m
        let g = with_geometry(&format!(
            "[geometry]\nbase_joints_mm = {}\nplatform_joints_mm = {}\nhome_height_mm = 480.0\nstroke_min_mm = 394.8\nstroke_max_mm = 598.0\n",
            joints_toml(&a.base),
            joints_toml(&a.platform)
        ));
        let f = Study::parse(&g, Path::new("explicit.toml")).unwrap();
        let c = f.geometry.joints::<f64>();
        for leg in 0..6 {
            for k in 0..3 {
                assert!((c.base[leg][k] - a.base[leg][k]).abs() < 1e-15);
                assert!((c.platform[leg][k] - a.platform[leg][k]).abs() < 1e-15);
            }
        }
        let spf = f.setpoints().unwrap();
        let spa = s.setpoints().unwrap();
        for (x, y) in spf.x_d.iter().zip(&spa.x_d) {
            for i in 0..6 {
                assert!((x[i] - y[i]).abs() < 1e-12);
            }
        }
    }

    /// An asymmetric hexapod: joints off the circles, at different heights, no mirror
    /// plane.
    pub(crate) const ASYMMETRIC_GEOMETRY: &str = "[geometry]
base_joints_mm = [[175.0, 20.0, 0.0], [-60.0, 150.0, 5.0], [-95.0, 135.0, 0.0], [-110.0, -120.0, -4.0], [-70.0, -160.0, 0.0], [150.0, -70.0, 2.0]]
platform_joints_mm = [[120.0, 70.0, 0.0], [105.0, 85.0, -3.0], [-115.0, 45.0, 0.0], [-20.0, -125.0, 6.0], [10.0, -130.0, 0.0], [125.0, -30.0, 0.0]]
home_height_mm = 480.0
stroke_min_mm = 394.8
stroke_max_mm = 598.0
";

    #[test]
    fn an_asymmetric_platform_is_valid_and_runs() {
        let s = Study::parse(&with_geometry(ASYMMETRIC_GEOMETRY), Path::new("asym.toml")).unwrap();
        let sp = s.setpoints().unwrap();
        // no mirror symmetry: mirror legs differ
        assert!((sp.x_d[0][0] - sp.x_d[0][5]).abs() > 1e-3);
        let (m, _) = crate::kernel::simulate::<f64>(
            &s.scenario(&s.controllers[1]),
            &sp.truncated(3000),
            crate::kernel::Record::None,
        );
        assert!(!m.diverged && m.fk_failures == 0, "{m:?}");
    }

    #[test]
    fn a_bad_joint_is_named_on_its_own_list_and_index() {
        let bad = |old: &str, new: &str| {
            assert!(ASYMMETRIC_GEOMETRY.contains(old), "{old}");
            let text = with_geometry(&ASYMMETRIC_GEOMETRY.replacen(old, new, 1));
            problems(Study::parse(&text, Path::new("bad.toml")))
        };
        // a joint that is not a number: named by its index, nothing said of the spacing
        let p = bad("[-60.0, 150.0, 5.0]", "[-60.0, nan, 5.0]");
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].field, "geometry.base_joints_mm[1][1]", "{p:?}");
        assert!(p[0].reason.contains("NaN is not a finite number"), "{p:?}");
        let p = bad("[105.0, 85.0, -3.0]", "[105.0, 85.0, inf]");
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].field, "geometry.platform_joints_mm[1][2]", "{p:?}");
        // six base joints on one line: named on the base list
        let line = "base_joints_mm = [[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [60.0, 0.0, 0.0], [90.0, 0.0, 0.0], [120.0, 0.0, 0.0], [150.0, 0.0, 0.0]]";
        let old = ASYMMETRIC_GEOMETRY
            .lines()
            .find(|l| l.starts_with("base_joints_mm"))
            .unwrap();
        let p = bad(old, line);
        assert_eq!(p[0].field, "geometry.base_joints_mm", "{p:?}");
        assert!(p[0].reason.contains("six base joints lie on one line"), "{p:?}");
        let line = line
            .replace("base_joints_mm", "platform_joints_mm")
            .replace("0.0]", "10.0]");
        let old = ASYMMETRIC_GEOMETRY
            .lines()
            .find(|l| l.starts_with("platform_joints_mm"))
            .unwrap();
        let p = bad(old, &line);
        assert_eq!(p[0].field, "geometry.platform_joints_mm", "{p:?}");
        assert!(
            p[0].reason.contains("six platform joints lie on one line"),
            "{p:?}"
        );
    }

    #[test]
    fn a_geometry_in_both_forms_or_neither_or_half_of_one_is_refused() {
        let explicit = "base_joints_mm = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [2.0, 2.0, 0.0]]\n";
        let m = names_field(
            with("[geometry]\n", &format!("[geometry]\n{explicit}")),
            "geometry",
        );
        assert!(
            m.contains("both forms") && m.contains("r_base_mm") && m.contains("base_joints_mm"),
            "{m}"
        );
        assert!(m.contains("unset = [\"geometry\"]"), "{m}");
        let m = names_field(
            Study::parse(
                &with_geometry(
                    "[geometry]\nhome_height_mm = 480.0\nstroke_min_mm = 394.8\nstroke_max_mm = 598.0\n",
                ),
                Path::new("bad.toml"),
            ),
            "geometry.r_base_mm",
        );
        assert!(
            m.contains("the joints are not given") && m.contains("base_joints_mm"),
            "{m}"
        );
        let m = names_field(
            with("theta_base_deg = 96.0", "# theta_base_deg = 96.0"),
            "geometry.theta_base_deg",
        );
        assert!(
            m.contains("missing: the symmetric form needs theta_base_deg"),
            "{m}"
        );
        let half = ASYMMETRIC_GEOMETRY
            .lines()
            .filter(|l| !l.starts_with("platform_"))
            .collect::<Vec<_>>()
            .join("\n");
        names_field(
            Study::parse(&with_geometry(&half), Path::new("bad.toml")),
            "geometry.platform_joints_mm",
        );
    }

    #[test]
    fn explicit_joints_must_be_six_distinct_points_reaching_a_nonsingular_home() {
        let bad = |from: &str, to: &str, field: &str| {
            assert!(ASYMMETRIC_GEOMETRY.contains(from), "{from}");
            names_field(
                Study::parse(
                    &with_geometry(&ASYMMETRIC_GEOMETRY.replacen(from, to, 1)),
                    Path::new("bad.toml"),
                ),
                field,
            )
        };
        let m = bad("[175.0, 20.0, 0.0], ", "", "geometry.base_joints_mm");
        assert!(m.contains("5 joints; a hexapod has 6"), "{m}");
        let m = bad(
            "[175.0, 20.0, 0.0]",
            "[175.0, 20.0]",
            "geometry.base_joints_mm[0]",
        );
        assert!(m.contains("2 coordinates; a joint has 3"), "{m}");
        let m = bad(
            "[175.0, 20.0, 0.0]",
            "[-60.0, 150.5, 5.0]",
            "geometry.base_joints_mm",
        );
        assert!(
            m.contains("base joints 1 and 2 are 0.500 mm apart, closer than 1 mm"),
            "{m}"
        );
        let m = bad(
            "home_height_mm = 480.0",
            "home_height_mm = 700.0",
            "geometry.home_height_mm",
        );
        assert!(
            m.contains("at the home pose (0, 0, 700 mm, level) leg") && m.contains("outside the stroke"),
            "{m}"
        );
        // every leg vertical (platform joints over the base joints): nothing resists a
        // sideways push, the Jacobian is singular
        let base = "[[175.0, 20.0, 0.0], [-60.0, 150.0, 5.0], [-95.0, 135.0, 0.0], [-110.0, -120.0, -4.0], [-70.0, -160.0, 0.0], [150.0, -70.0, 2.0]]";
        let vertical = ASYMMETRIC_GEOMETRY
            .lines()
            .map(|l| {
                if l.starts_with("platform_") {
                    format!("platform_joints_mm = {base}")
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let m = names_field(
            Study::parse(&with_geometry(&vertical), Path::new("bad.toml")),
            "geometry.platform_joints_mm",
        );
        assert!(m.contains("Jacobian at the home pose is singular"), "{m}");
        let m = names_field(
            Study::parse(
                &with_geometry(&ASYMMETRIC_GEOMETRY.replacen("[120.0, 70.0, 0.0]", "[120.0, 70.0, nan]", 1)),
                Path::new("bad.toml"),
            ),
            "geometry.platform_joints_mm[0][2]",
        );
        assert!(m.contains("NaN is not a finite number"), "{m}");
    }

    /// A scratch directory holding `files`.
    fn scratch_with(tag: &str, files: &[(&str, &str)]) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hexrobust-study-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for (name, text) in files {
            std::fs::write(d.join(name), text).unwrap();
        }
        d
    }

    /// The paper's study with its `[trajectory]` replaced by `trajectory`, and without
    /// its calibrated list (which names the inspection path's speeds).
    fn with_trajectory(trajectory: &str) -> String {
        let start = PAPER.find("[trajectory]").unwrap();
        let end = PAPER.find("[controllers.pi]").unwrap();
        let text = format!("{}{trajectory}\n{}", &PAPER[..start], &PAPER[end..]);
        let from = text.find("calibrated = [").unwrap();
        let to = from + text[from..].find("]\n").unwrap() + 2;
        format!("{}calibrated = []\n{}", &text[..from], &text[to..])
    }

    /// The paper's path sampled every `every_s` seconds as a pose CSV.
    fn sampled_csv(s: &Study, every_s: f64) -> String {
        let path = s.path.trajectory();
        let d = path.duration_s();
        let n = (d / every_s).round() as usize;
        let mut csv = String::from("t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n");
        for k in 0..=n {
            let t = if k == n { d } else { k as f64 * d / n as f64 };
            let (p, _, _) = path.eval(t);
            csv.push_str(&format!(
                "{t},{},{},{},{},{},{}\n",
                p[0] * 1e3,
                p[1] * 1e3,
                p[2] * 1e3,
                p[3].to_degrees(),
                p[4].to_degrees(),
                p[5].to_degrees()
            ));
        }
        csv
    }

    /// The paper's path sampled every 10 ms and read back as a CSV path reproduces the
    /// built-in path. Tolerances: the spline's error in value, rate and second
    /// derivative is of order h⁴, h³ and h² times the path's fourth derivative, except
    /// where the raised-cosine blends start and stop: there the path's jerk jumps
    /// (by π² V / 2 T_b² = 400 mm/s³ for the sweeps), which a spline, continuous in its
    /// second derivative, spreads over about one sample spacing, leaving an error in
    /// the leg acceleration of up to h × that jump (4 mm/s²) for a few samples.
    /// Measured: 1.2e-6 mm, 3.5e-4 mm/s, 0.19 mm/s² and 1.1e-3 N/kg at worst, and the
    /// runs' headline figures within 0.02 %. The bounds are 5 to 10 times those: leg
    /// set-points within 1e-5 mm and 2e-3 mm/s, accelerations within 1 mm/s² (their
    /// peak is 64 mm/s²), loads within 0.01 N/kg, and the figures within 0.2 % — the
    /// acceleration errors are too brief to move loops whose bandwidth is a few hertz.
    #[test]
    fn a_csv_sampling_the_inspection_path_reproduces_it() {
        let s = Study::parse(PAPER, Path::new("paper.toml")).unwrap();
        let d = scratch_with("sampled", &[("sampled.csv", &sampled_csv(&s, 0.01))]);
        let f = d.join("sampled.toml");
        std::fs::write(&f, with_trajectory("[trajectory]\ncsv = \"sampled.csv\"\n")).unwrap();
        let c = Study::load(&f).unwrap();
        assert!(matches!(c.path, StudyPath::Csv { .. }));
        assert_eq!(c.control_steps(), s.control_steps());
        let (a, b) = (s.setpoints().unwrap(), c.setpoints().unwrap());
        let mut worst = [0.0f64; 4];
        for k in 0..a.len() {
            for i in 0..6 {
                worst[0] = worst[0].max((a.x_d[k][i] - b.x_d[k][i]).abs() * 1e3);
                worst[1] = worst[1].max((a.v_d[k][i] - b.v_d[k][i]).abs() * 1e3);
                worst[2] = worst[2].max((a.a_d[k][i] - b.a_d[k][i]).abs() * 1e3);
                worst[3] = worst[3].max((a.load_per_kg[k][i] - b.load_per_kg[k][i]).abs());
            }
        }
        eprintln!("CSV vs built-in path: |Δx_d| {:.2e} mm, |Δv_d| {:.2e} mm/s, |Δa_d| {:.2e} mm/s², |Δload| {:.2e} N/kg", worst[0], worst[1], worst[2], worst[3]);
        assert!(
            worst[0] < 1e-5 && worst[1] < 2e-3 && worst[2] < 1.0 && worst[3] < 0.01,
            "{worst:?}"
        );
        for ctl in &s.controllers {
            let r = crate::kernel::Record::None;
            let (ma, _) = crate::kernel::simulate::<f64>(&s.scenario(ctl), &a, r);
            let (mb, _) = crate::kernel::simulate::<f64>(&c.scenario(ctl), &b, r);
            // means to 0.2 %; the peak error to 0.5 %, since under a switching
            // controller it is the top of the chatter, which the spline's feed-forward
            // acceleration (up to 0.2 mm/s² off) moves by a few tenths of a percent
            for (name, x, y, tol) in [
                (
                    "mean_abs_error_sum_mm",
                    ma.mean_abs_error_sum_mm,
                    mb.mean_abs_error_sum_mm,
                    0.002,
                ),
                (
                    "peak_leg_error_mm",
                    ma.peak_leg_error_mm,
                    mb.peak_leg_error_mm,
                    0.005,
                ),
                ("mean_power_w", ma.mean_power_w, mb.mean_power_w, 0.002),
            ] {
                eprintln!("{} {name}: built-in {x:.5}, CSV {y:.5}", ctl.name);
                assert!((x - y).abs() <= tol * x.abs(), "{} {name}: {x} vs {y}", ctl.name);
            }
        }
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn bad_csv_paths_are_refused_naming_the_file_the_line_and_the_fix() {
        let h = "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n";
        let d = scratch_with(
            "badcsv",
            &[
                (
                    "unsorted.csv",
                    &format!("{h}0,0,0,480,0,0,0\n2,0,0,480,0,0,0\n1,0,0,480,0,0,0\n"),
                ),
                (
                    "missing.csv",
                    "t_s,x_mm,y_mm,z_mm,alpha_deg,gamma_deg\n0,0,0,480,0,0\n",
                ),
                ("nan.csv", &format!("{h}0,0,0,480,0,0,0\n1,0,0,nan,0,0,0\n")),
                (
                    "high.csv",
                    &format!("{h}0,0,0,480,0,0,0\n2,0,0,480,0,0,0\n3,0,0,700,0,0,0\n5,0,0,480,0,0,0\n"),
                ),
            ],
        );
        let load = |csv: &str, extra: &str| {
            let f = d.join(format!("{csv}.toml"));
            std::fs::write(
                &f,
                with_trajectory(&format!("[trajectory]\ncsv = \"{csv}\"\n{extra}")),
            )
            .unwrap();
            Study::load(&f)
        };
        for (csv, want) in [
            (
                "unsorted.csv",
                "line 4: t_s = 1 is not after the sample before it",
            ),
            ("missing.csv", "no column `beta_deg`"),
            ("nan.csv", "line 3: z_mm = NaN is not a finite number"),
            ("absent.csv", "cannot read"),
        ] {
            let m = names_field(load(csv, ""), "trajectory.csv");
            assert!(m.contains(csv) && m.contains(want), "{m}");
        }
        // a pose out of reach: the set-points name the time, the samples around it and
        // the leg, as the inspection path's do
        let s = load("high.csv", "").unwrap();
        let m = s.setpoints().unwrap_err().to_string();
        assert!(
            m.contains("the trajectory cannot be followed: at t = ")
                && m.contains("between the samples on lines 3 and 4, t = 2 and 3 s")
                && m.contains("outside the stroke")
                && m.contains("leg "),
            "{m}"
        );
        // both forms, or half the inspection path
        let m = names_field(load("nan.csv", "hold_end_s = 0.5\n"), "trajectory.csv");
        assert!(
            m.contains("beside the inspection path's keys (hold_end_s)")
                && m.contains("unset = [\"trajectory\"]"),
            "{m}"
        );
        let m = names_field(
            with("hold_end_s = 0.5", "# hold_end_s = 0.5"),
            "trajectory.hold_end_s",
        );
        assert!(m.contains("missing: the inspection path needs hold_end_s"), "{m}");
        let _ = std::fs::remove_dir_all(d);
    }

    /// The example of a platform and path of one's own runs: its path stays in the
    /// stroke, the orientation moves, and it claims no paper figures.
    #[test]
    fn the_own_path_example_is_valid() {
        let s = Study::load(Path::new("studies/own_path.toml")).unwrap();
        assert!(matches!(s.geometry.layout, JointLayout::Explicit { .. }));
        assert!(matches!(s.path, StudyPath::Csv { .. }));
        assert!(s.paper.is_none() && s.calibrated.is_empty());
        let sp = s.setpoints().unwrap();
        assert!(sp.pose.iter().any(|p| p[3].abs() > 1e-3 || p[4].abs() > 1e-3));
    }
}
