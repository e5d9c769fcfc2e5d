//! Uncertain plant parameters and the Monte Carlo settings of a study.
//!
//! A study's `[uncertainty]` tables say which plant, sensor or disturbance parameters
//! are uncertain and how; its `[montecarlo]` table how many instances to draw, with
//! which sampler, and which specifications count as failures:
//!
//! ```toml
//! [montecarlo]
//! instances = 2000
//! sampler = "latin_hypercube"     # or "random", "sobol"
//! seed = 7
//! [[montecarlo.spec]]
//! name = "out of focus"
//! metric = "focus_yield_fraction"
//! below = 0.99
//!
//! [uncertainty.actuator]
//! mass_kg = { percent = 10, per_leg = true }           # nominal ± 10 %, uniform
//! damping_n_s_per_m = { range = [1300, 1700] }         # uniform, one value for all six legs
//! [uncertainty.payload]
//! mass_kg = { normal = [3.0, 0.3], truncate = [2.0, 4.5] }
//! [uncertainty.disturbance]
//! amplitude_n = { log_uniform = [0.5, 3.0], per_leg = true }
//! phase_deg = { range = [0, 360], per_pair = true }    # one phase per mirror pair
//! [uncertainty.friction]
//! coulomb_n = { range = [4, 8], per_leg = true }
//! breakaway_n = { range = [8, 12], per_leg = true }    # never below the Coulomb range
//! [uncertainty.friction.screw]                         # the study's [friction.screw], drawn
//! friction_coefficient = { range = [0.08, 0.15], per_leg = true }
//! lead_angle_deg = { range = [4.5, 6.0] }
//! ```
//!
//! The parameters, with their units and the values that are physical:
//!
//! | parameter | unit | values | per leg |
//! | --- | --- | --- | --- |
//! | `actuator.mass_kg` | kg | > 0 | yes |
//! | `actuator.damping_n_s_per_m` | N·s/m | > 0 | yes |
//! | `actuator.stiffness_n_per_m` | N/m | ≥ 0 | yes |
//! | `actuator.force_max_n` | N | > 0 | yes |
//! | `actuator.power_max_w` | W | > 0 | yes |
//! | `payload.mass_kg` | kg | ≥ 0 | no |
//! | `disturbance.amplitude_n` | N | ≥ 0 | yes |
//! | `disturbance.frequency_hz` | Hz | ≥ 0 | yes |
//! | `disturbance.phase_deg` | degrees | any | yes, or per mirror pair |
//! | `friction.coulomb_n` | N | ≥ 0 | yes |
//! | `friction.breakaway_n` | N | ≥ 0, and ≥ every Coulomb draw | yes |
//! | `friction.stribeck_velocity_mm_s` | mm/s | > 0 | yes |
//! | `friction.screw.lead_mm` | mm | > 0 | yes |
//! | `friction.screw.mean_diameter_mm` | mm | > 0 | yes |
//! | `friction.screw.lead_angle_deg` | degrees | in (0°, 90°), not with the lead or the diameter | yes |
//! | `friction.screw.friction_coefficient` | 1 | ≥ 0 | yes |
//! | `friction.screw.friction_angle_deg` | degrees | in [0°, 90°), not with the coefficient | yes |
//! | `sensor.noise_counts` | counts | ≥ 0 | no |
//! | `initial.leg_offset_mm` | mm | any, keeping every leg within the stroke | always |
//! | `actuator.pwm_deadband` | fraction of full duty | in [0, 1) | yes |
//! | `actuator.electrical_time_constant_ms` | ms | ≥ 0 | yes |
//! | `actuator.backlash_mm` | mm | ≥ 0 | yes |
//!
//! Each uncertain parameter takes one dimension of the sampler's unit hypercube, six
//! with `per_leg = true`, or three with `per_pair = true`; instance i's values are the
//! distributions' quantiles at the sampler's point i, a pure function of (seed, i) —
//! and of N for the Latin hypercube — so every shard and backend draws the same
//! platforms. Values are drawn, and written to `instances.csv`, in the units above;
//! the Stribeck velocity enters the legs in m/s and the phase in radians. The
//! controllers always keep the nominal values of the study's `[actuator]` and
//! `[payload]`, and model no friction.
//!
//! `percent` is a band around the study's nominal value (`nominal = …` overrides it);
//! it is refused where that value is 0 (a band of 0 % of nothing) and for the phase,
//! which has no scale. The friction parameters' nominal values are the study's
//! `[friction]` (without one: no friction, an ideal screw — 0 N, 0 N, 1000 mm/s, 1, 1).
//! Every drawn instance must keep breakaway ≥ Coulomb friction, so the study is
//! refused at validation unless the supports of the two distributions (or the nominal
//! value of one that is not uncertain) keep them apart for any draw; a normal on one of
//! them needs `truncate`.
//!
//! The screw is drawn as a screw: `[uncertainty.friction.screw]` draws the keys of the
//! study's `[friction.screw]` (which it needs), each leg's screw starts from the
//! study's, and its forward and back-drive efficiencies are derived from the drawn
//! screw ([`crate::model::friction::ScrewThread`]), so every drawn platform has a
//! screw that can exist. A drawn lead angle keeps the lead and sets the diameter;
//! every corner of the box must be a screw that raises its load (λ + φ' < 90°). The
//! efficiencies themselves cannot be drawn: most pairs of a forward and a back-drive
//! efficiency belong to no screw.
//!
//! `initial.leg_offset_mm` is each leg's deviation from its offset in the study's
//! `[initial]` (0 without one): the draw is added to it, one independent draw per
//! leg whether or not `per_leg` is written; `percent` is refused (its nominal is 0).
//!
//! Without `per_leg` or `per_pair` one disturbance phase is shared by all six legs;
//! with `per_leg = true` each leg draws its own (columns `disturbance.phase_deg[1]` … `[6]`); with
//! `per_pair = true` the mirror pairs — legs 1 and 6, 2 and 5, 3 and 4 — draw one
//! phase each, three dimensions of the sampler, so the platform keeps the x–z mirror
//! symmetry of the nominal phases (0°, 120°, 240° by pair); their columns are
//! `disturbance.phase_deg[pair1]` (legs 1 and 6), `[pair2]` (2 and 5) and `[pair3]`
//! (3 and 4).

use crate::kernel::InstanceSpec;
use crate::model::controller::Law;
use crate::model::friction::{FrictionParams, ScrewThread};
use crate::study::sampling::{Distribution, Sampler, SamplerKind};
use crate::study::FieldProblem;
use crate::study::RawControllers;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One uncertain parameter as written in the study file.
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawUncertain {
    /// Centre of `percent` (default: the study's nominal value).
    pub nominal: Option<f64>,
    /// Uniform in nominal · (1 ± percent/100).
    pub percent: Option<f64>,
    /// Uniform in [lo, hi].
    pub range: Option<[f64; 2]>,
    /// Normal [mean, sd].
    pub normal: Option<[f64; 2]>,
    /// Truncation [lo, hi] of the normal.
    pub truncate: Option<[f64; 2]>,
    /// log-uniform in [lo, hi].
    pub log_uniform: Option<[f64; 2]>,
    /// One independent value per leg (default: one value shared by all six).
    #[serde(default)]
    pub per_leg: bool,
    /// One value per mirror pair (legs 1 and 6, 2 and 5, 3 and 4); the disturbance
    /// phase only, and not with `per_leg`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub per_pair: bool,
}

/// `section → parameter → distribution`.
pub type RawUncertainty = BTreeMap<String, BTreeMap<String, RawUncertain>>;

/// A failure criterion on one metric.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    pub name: String,
    /// A metric of `instances.csv` (see [`crate::analysis::montecarlo::METRICS`]).
    pub metric: String,
    /// Fails when the metric is above this.
    pub above: Option<f64>,
    /// Fails when the metric is below this.
    pub below: Option<f64>,
    /// The largest failure probability the spec allows: the verdict says whether the
    /// run shows the probability at or below it (the upper end of its 95 %
    /// Clopper–Pearson interval at most this). A fraction in (0, 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_probability: Option<f64>,
    /// A gated spec that the run does not show within `max_probability` makes
    /// `hexrobust run` exit with its gate status, after the whole report is written.
    /// Needs `max_probability`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub gate: bool,
}

impl Spec {
    /// Whether `value` fails the spec; a non-finite value fails.
    pub fn fails(&self, value: f64) -> bool {
        !value.is_finite() || self.above.is_some_and(|a| value > a) || self.below.is_some_and(|b| value < b)
    }
}

/// Early stopping: stop once the 95 % interval of a metric's mean is narrow enough.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub metric: String,
    /// The name of one of the study's controllers.
    pub controller: String,
    /// Absolute half-width, in the metric's unit.
    pub ci_half_width: Option<f64>,
    /// Half-width relative to the mean.
    pub relative_ci_half_width: Option<f64>,
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawMonteCarlo {
    pub instances: u64,
    pub sampler: SamplerKind,
    pub seed: u32,
    #[serde(default)]
    pub spec: Vec<Spec>,
    pub target: Option<Target>,
    /// Instances between checks of the target (default 256).
    pub check_every: Option<u64>,
}

/// The values of an uncertain parameter that are physical.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    /// `> 0` (a mass, a damping, a speed, a screw's lead).
    Positive,
    /// `≥ 0` (a stiffness, a friction force, an amplitude, a friction coefficient).
    NonNegative,
    /// `[0, 1)`: a fraction that cannot be whole (the PWM stage's deadband).
    Fraction,
    /// `(0°, 90°)`: an acute angle (a screw's lead angle).
    AcuteAngle,
    /// `[0°, 90°)`: an angle short of a right angle (a friction angle).
    QuarterTurn,
    /// Any real value (a phase).
    Any,
}

impl Domain {
    /// Whether every value of `[lo, hi]` is physical.
    pub fn holds(self, lo: f64, hi: f64) -> bool {
        match self {
            Domain::Positive => lo > 0.0,
            Domain::NonNegative => lo >= 0.0,
            Domain::Fraction => lo >= 0.0 && hi < 1.0,
            Domain::AcuteAngle => lo > 0.0 && hi < 90.0,
            Domain::QuarterTurn => lo >= 0.0 && hi < 90.0,
            Domain::Any => true,
        }
    }

    /// The physical values in words, e.g. `> 0`.
    pub fn words(self) -> &'static str {
        match self {
            Domain::Positive => "> 0",
            Domain::NonNegative => "≥ 0",
            Domain::Fraction => "in [0, 1)",
            Domain::AcuteAngle => "in (0°, 90°)",
            Domain::QuarterTurn => "in [0°, 90°)",
            Domain::Any => "any real",
        }
    }

    /// Why the support `[lo, hi]` is not physical, if it is not.
    fn problem(self, lo: f64, hi: f64) -> Option<String> {
        if self.holds(lo, hi) {
            return None;
        }
        Some(match self {
            Domain::Positive => format!("can draw ≤ 0 values (lowest {lo}), which is not physical"),
            Domain::NonNegative => format!("can draw negative values (lowest {lo}), which is not physical"),
            Domain::AcuteAngle | Domain::QuarterTurn => format!(
                "can draw angles outside {} (lowest {lo}°, highest {hi}°), which no screw has",
                self.words()
            ),
            Domain::Fraction => format!(
                "can draw values outside [0, 1) (lowest {lo}, highest {hi}), which is not a deadband the motor can still drive through"
            ),
            Domain::Any => unreachable!("every value is physical"),
        })
    }

    /// The fix for [`Domain::problem`]: a truncation for an untruncated normal, else
    /// a narrower distribution.
    fn fix(self, untruncated_normal: bool) -> String {
        if !untruncated_normal {
            return format!(
                "narrow the distribution (its range or truncation) so that every value is {}",
                self.words()
            );
        }
        match self {
            Domain::Positive => "add `truncate = [lo, hi]` with lo > 0".into(),
            Domain::NonNegative => "add `truncate = [lo, hi]` with lo ≥ 0".into(),
            Domain::Fraction => "add `truncate = [lo, hi]` with 0 ≤ lo < hi < 1".into(),
            Domain::AcuteAngle => "add `truncate = [lo, hi]` with 0 < lo < hi < 90".into(),
            Domain::QuarterTurn => "add `truncate = [lo, hi]` with 0 ≤ lo < hi < 90".into(),
            Domain::Any => unreachable!("every value is physical"),
        }
    }
}

/// How a parameter's draws are spread over the six legs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Legs {
    /// One value for all six legs (and the platform).
    Shared,
    /// An independent value for each leg: six dimensions of the sampler.
    PerLeg,
    /// One value per mirror pair — legs 1 and 6, 2 and 5, 3 and 4 — three dimensions
    /// of the sampler, so that the platform keeps its x–z mirror symmetry.
    PerPair,
}

impl Legs {
    /// The values drawn per instance (the sampler dimensions taken).
    pub fn draws(self) -> usize {
        match self {
            Legs::Shared => 1,
            Legs::PerLeg => 6,
            Legs::PerPair => 3,
        }
    }

    /// The 0-based legs that draw `j` goes to: `[None, None]` for all six legs and the
    /// platform, else one or two legs.
    pub fn targets(self, j: usize) -> [Option<usize>; 2] {
        match self {
            Legs::Shared => [None, None],
            Legs::PerLeg => [Some(j), None],
            // pair j holds legs j and 5 − j (legs 1 and 6, 2 and 5, 3 and 4)
            Legs::PerPair => [Some(j), Some(5 - j)],
        }
    }

    /// The column suffix of draw `j`: `[leg]` (1–6) or `[pairP]` (P = 1–3), none
    /// for a shared value.
    pub fn suffix(self, j: usize) -> String {
        match self {
            Legs::Shared => String::new(),
            Legs::PerLeg => format!("[{}]", j + 1),
            Legs::PerPair => format!("[pair{}]", j + 1),
        }
    }

    /// The CSV column part of draw `j`: `leg1` … `leg6`, `pair1` … `pair3`, or empty
    /// for a shared value.
    pub fn column_part(self, j: usize) -> String {
        match self {
            Legs::Shared => String::new(),
            Legs::PerLeg => format!("leg{}", j + 1),
            Legs::PerPair => format!("pair{}", j + 1),
        }
    }

    /// Which legs draw `j` is, in words: `leg 3`, `legs 1 and 6`, `all six legs`.
    pub fn label(self, j: usize) -> String {
        match self {
            Legs::Shared => "all six legs".into(),
            Legs::PerLeg => format!("leg {}", j + 1),
            Legs::PerPair => format!("legs {} and {}", j + 1, 6 - j),
        }
    }
}

/// Written as the study file's flags: `per_leg`, and `per_pair` only when it is set
/// (so that a summary of a study without paired draws reads as it always has).
impl Serialize for Legs {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("per_leg", &(*self == Legs::PerLeg))?;
        if *self == Legs::PerPair {
            m.serialize_entry("per_pair", &true)?;
        }
        m.end()
    }
}

/// The schema of what [`Legs`]'s `Serialize` writes: `per_leg`, and `per_pair: true`
/// only for paired draws.
impl schemars::JsonSchema for Legs {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Legs".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "object",
            "properties": {
                "per_leg": {"type": "boolean", "description": "One independent draw per leg."},
                "per_pair": {"const": true, "description": "One draw per mirror pair (legs 1 and 6, 2 and 5, 3 and 4); present only when set."}
            },
            "required": ["per_leg"]
        })
    }
}

/// The parameters a study may make uncertain, one variant each: where it lives in the
/// study file, how its draws may spread over the legs, what values are physical,
/// whether a percentage of it makes sense, its nominal value, how a drawn value enters
/// an instance. Matches on it have no catch-all arm, so a new parameter is refused by
/// the compiler until every one of those says how to handle it (the bound's box in
/// [`crate::analysis::bound`] too).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum UncertainParam {
    ActuatorMass,
    ActuatorDamping,
    ActuatorStiffness,
    ActuatorForceMax,
    ActuatorPowerMax,
    PayloadMass,
    DisturbanceAmplitude,
    DisturbanceFrequency,
    DisturbancePhase,
    FrictionCoulomb,
    FrictionBreakaway,
    FrictionStribeck,
    ScrewLead,
    ScrewMeanDiameter,
    ScrewLeadAngle,
    ScrewFrictionCoefficient,
    ScrewFrictionAngle,
    SensorNoise,
    InitialLegOffset,
    ActuatorPwmDeadband,
    ActuatorElectricalTimeConstant,
    ActuatorBacklash,
}

impl UncertainParam {
    pub const ALL: [UncertainParam; 22] = [
        UncertainParam::ActuatorMass,
        UncertainParam::ActuatorDamping,
        UncertainParam::ActuatorStiffness,
        UncertainParam::ActuatorForceMax,
        UncertainParam::ActuatorPowerMax,
        UncertainParam::PayloadMass,
        UncertainParam::DisturbanceAmplitude,
        UncertainParam::DisturbanceFrequency,
        UncertainParam::DisturbancePhase,
        UncertainParam::FrictionCoulomb,
        UncertainParam::FrictionBreakaway,
        UncertainParam::FrictionStribeck,
        UncertainParam::ScrewLead,
        UncertainParam::ScrewMeanDiameter,
        UncertainParam::ScrewLeadAngle,
        UncertainParam::ScrewFrictionCoefficient,
        UncertainParam::ScrewFrictionAngle,
        UncertainParam::SensorNoise,
        UncertainParam::InitialLegOffset,
        UncertainParam::ActuatorPwmDeadband,
        UncertainParam::ActuatorElectricalTimeConstant,
        UncertainParam::ActuatorBacklash,
    ];

    /// Its `[uncertainty.<section>]` and key, as in the study file.
    pub fn section_key(self) -> (&'static str, &'static str) {
        use UncertainParam::*;
        match self {
            ActuatorMass => ("actuator", "mass_kg"),
            ActuatorDamping => ("actuator", "damping_n_s_per_m"),
            ActuatorStiffness => ("actuator", "stiffness_n_per_m"),
            ActuatorForceMax => ("actuator", "force_max_n"),
            ActuatorPowerMax => ("actuator", "power_max_w"),
            PayloadMass => ("payload", "mass_kg"),
            DisturbanceAmplitude => ("disturbance", "amplitude_n"),
            DisturbanceFrequency => ("disturbance", "frequency_hz"),
            DisturbancePhase => ("disturbance", "phase_deg"),
            FrictionCoulomb => ("friction", "coulomb_n"),
            FrictionBreakaway => ("friction", "breakaway_n"),
            FrictionStribeck => ("friction", "stribeck_velocity_mm_s"),
            ScrewLead => ("friction", "screw.lead_mm"),
            ScrewMeanDiameter => ("friction", "screw.mean_diameter_mm"),
            ScrewLeadAngle => ("friction", "screw.lead_angle_deg"),
            ScrewFrictionCoefficient => ("friction", "screw.friction_coefficient"),
            ScrewFrictionAngle => ("friction", "screw.friction_angle_deg"),
            SensorNoise => ("sensor", "noise_counts"),
            InitialLegOffset => ("initial", "leg_offset_mm"),
            ActuatorPwmDeadband => ("actuator", "pwm_deadband"),
            ActuatorElectricalTimeConstant => ("actuator", "electrical_time_constant_ms"),
            ActuatorBacklash => ("actuator", "backlash_mm"),
        }
    }

    /// Its CSV column, split where a per-leg part goes: the stem
    /// (`actuator_mass`) and the unit suffix (`_kg`); the columns are
    /// `actuator_mass_kg`, or `actuator_mass_leg1_kg` … with `per_leg`.
    pub fn column_stem_unit(self) -> (&'static str, &'static str) {
        use UncertainParam::*;
        match self {
            ActuatorMass => ("actuator_mass", "_kg"),
            ActuatorDamping => ("actuator_damping", "_n_s_per_m"),
            ActuatorStiffness => ("actuator_stiffness", "_n_per_m"),
            ActuatorForceMax => ("actuator_force_max", "_n"),
            ActuatorPowerMax => ("actuator_power_max", "_w"),
            PayloadMass => ("payload_mass", "_kg"),
            DisturbanceAmplitude => ("disturbance_amplitude", "_n"),
            DisturbanceFrequency => ("disturbance_frequency", "_hz"),
            DisturbancePhase => ("disturbance_phase", "_deg"),
            FrictionCoulomb => ("friction_coulomb", "_n"),
            FrictionBreakaway => ("friction_breakaway", "_n"),
            FrictionStribeck => ("friction_stribeck_velocity", "_mm_s"),
            ScrewLead => ("friction_screw_lead", "_mm"),
            ScrewMeanDiameter => ("friction_screw_mean_diameter", "_mm"),
            ScrewLeadAngle => ("friction_screw_lead_angle", "_deg"),
            ScrewFrictionCoefficient => ("friction_screw_friction_coefficient", "_1"),
            ScrewFrictionAngle => ("friction_screw_friction_angle", "_deg"),
            SensorNoise => ("sensor_noise", "_counts"),
            InitialLegOffset => ("initial_leg_offset", "_mm"),
            ActuatorPwmDeadband => ("actuator_pwm_deadband", "_fraction"),
            ActuatorElectricalTimeConstant => ("actuator_electrical_time_constant", "_ms"),
            ActuatorBacklash => ("actuator_backlash", "_mm"),
        }
    }

    /// The dotted name, e.g. `actuator.mass_kg`.
    pub fn name(self) -> String {
        let (s, k) = self.section_key();
        format!("{s}.{k}")
    }

    /// The parameter of `[uncertainty.<section>] <key>`, if there is one.
    pub fn find(section: &str, key: &str) -> Option<UncertainParam> {
        Self::ALL.into_iter().find(|p| p.section_key() == (section, key))
    }

    /// Whether each leg may draw its own value (the payload and the sensor's noise are
    /// one per platform).
    pub fn per_leg_allowed(self) -> bool {
        use UncertainParam::*;
        match self {
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => true,
            DisturbanceAmplitude | DisturbanceFrequency | DisturbancePhase => true,
            FrictionCoulomb
            | FrictionBreakaway
            | FrictionStribeck
            | ScrewLead
            | ScrewMeanDiameter
            | ScrewLeadAngle
            | ScrewFrictionCoefficient
            | ScrewFrictionAngle => true,
            InitialLegOffset => true,
            ActuatorPwmDeadband | ActuatorElectricalTimeConstant | ActuatorBacklash => true,
            PayloadMass | SensorNoise => false,
        }
    }

    /// Whether each leg always draws its own value, `per_leg` or not: a leg's initial
    /// offset is the error a previous move left on that leg, independent of the others.
    pub fn always_per_leg(self) -> bool {
        matches!(self, UncertainParam::InitialLegOffset)
    }

    /// Whether the mirror pairs may draw one value each: the disturbance phase only,
    /// whose nominal values are themselves one per pair.
    pub fn per_pair_allowed(self) -> bool {
        use UncertainParam::*;
        match self {
            DisturbancePhase => true,
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => false,
            DisturbanceAmplitude | DisturbanceFrequency => false,
            FrictionCoulomb
            | FrictionBreakaway
            | FrictionStribeck
            | ScrewLead
            | ScrewMeanDiameter
            | ScrewLeadAngle
            | ScrewFrictionCoefficient
            | ScrewFrictionAngle => false,
            PayloadMass | SensorNoise | InitialLegOffset => false,
            ActuatorPwmDeadband | ActuatorElectricalTimeConstant | ActuatorBacklash => false,
        }
    }

    /// The values that are physical (the coupled friction bounds, breakaway ≥ Coulomb
    /// and back-drive ≤ forward, are checked across parameters at validation).
    pub fn domain(self) -> Domain {
        use UncertainParam::*;
        match self {
            ActuatorMass | ActuatorDamping | ActuatorForceMax | ActuatorPowerMax => Domain::Positive,
            ActuatorStiffness | PayloadMass | DisturbanceAmplitude | DisturbanceFrequency | SensorNoise => {
                Domain::NonNegative
            }
            FrictionCoulomb | FrictionBreakaway => Domain::NonNegative,
            ActuatorElectricalTimeConstant | ActuatorBacklash => Domain::NonNegative,
            ActuatorPwmDeadband => Domain::Fraction,
            FrictionStribeck | ScrewLead | ScrewMeanDiameter => Domain::Positive,
            ScrewFrictionCoefficient => Domain::NonNegative,
            ScrewLeadAngle => Domain::AcuteAngle,
            ScrewFrictionAngle => Domain::QuarterTurn,
            // an offset either way; the stroke bounds it, checked at validation
            DisturbancePhase | InitialLegOffset => Domain::Any,
        }
    }

    /// Whether `percent` (a band relative to the nominal value) makes sense: not for
    /// the phase, an angle with no natural scale.
    pub fn percent_allowed(self) -> bool {
        use UncertainParam::*;
        match self {
            // a deviation about the nominal offset, whose own nominal is 0
            DisturbancePhase | InitialLegOffset => false,
            ActuatorPwmDeadband | ActuatorElectricalTimeConstant | ActuatorBacklash => true,
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => true,
            PayloadMass | DisturbanceAmplitude | DisturbanceFrequency | SensorNoise => true,
            FrictionCoulomb
            | FrictionBreakaway
            | FrictionStribeck
            | ScrewLead
            | ScrewMeanDiameter
            | ScrewLeadAngle
            | ScrewFrictionCoefficient
            | ScrewFrictionAngle => true,
        }
    }

    /// The study's nominal value of the parameter, in the study file's unit. The
    /// friction parameters' come from `[friction]`, or are those of
    /// [`FrictionParams::none`] when the study has none; the phase's is 0°, that of
    /// legs 1 and 6 (the other pairs are at 120° and 240°, see
    /// [`crate::study::Study::nominal_instance`]).
    pub fn nominal(self, raw: &crate::study::RawStudy) -> f64 {
        use UncertainParam::*;
        let none = FrictionParams::none();
        let f = raw.friction.as_ref();
        match self {
            ActuatorMass => raw.actuator.mass_kg,
            ActuatorDamping => raw.actuator.damping_n_s_per_m,
            ActuatorStiffness => raw.actuator.stiffness_n_per_m,
            ActuatorForceMax => raw.actuator.force_max_n,
            ActuatorPowerMax => raw.actuator.power_max_w,
            PayloadMass => raw.payload.mass_kg,
            DisturbanceAmplitude => raw.disturbance.amplitude_n,
            DisturbanceFrequency => raw.disturbance.frequency_hz,
            DisturbancePhase => 0.0,
            FrictionCoulomb => f.map_or(none.coulomb_n, |f| f.coulomb_n),
            FrictionBreakaway => f.map_or(none.breakaway_n, |f| f.breakaway_n),
            FrictionStribeck => f.map_or(none.stribeck_velocity_m_s * 1e3, |f| f.stribeck_velocity_mm_s),
            ScrewLead
            | ScrewMeanDiameter
            | ScrewLeadAngle
            | ScrewFrictionCoefficient
            | ScrewFrictionAngle => {
                // the study's [friction.screw] as a data sheet gives it, each key in its
                // unit (NaN without one: refused at validation)
                match f.and_then(|f| f.screw.as_ref()).and_then(|s| s.thread()) {
                    Some(t) => self.of_thread(&t),
                    None => f64::NAN,
                }
            }
            SensorNoise => raw.sensor.noise_counts,
            // drawn as a deviation about each leg's `[initial]` offset
            InitialLegOffset => 0.0,
            ActuatorPwmDeadband => raw.actuator.pwm_deadband.unwrap_or(0.0),
            ActuatorElectricalTimeConstant => raw.actuator.electrical_time_constant_ms.unwrap_or(0.0),
            ActuatorBacklash => raw.actuator.backlash_mm.unwrap_or(0.0),
        }
    }

    /// A value in the study file's unit in the unit of the instance's field: mm/s to
    /// m/s for the Stribeck velocity, degrees to radians for the phase, the others
    /// unchanged (the frequency stays in Hz; [`UncertainParam::apply`] turns it into
    /// rad/s).
    pub fn to_si(self, v: f64) -> f64 {
        use UncertainParam::*;
        match self {
            FrictionStribeck
            | ScrewLead
            | ScrewMeanDiameter
            | InitialLegOffset
            | ActuatorElectricalTimeConstant
            | ActuatorBacklash => v * 1e-3,
            ActuatorPwmDeadband => v,
            DisturbancePhase | ScrewLeadAngle | ScrewFrictionAngle => v.to_radians(),
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => v,
            PayloadMass | DisturbanceAmplitude | DisturbanceFrequency | SensorNoise => v,
            FrictionCoulomb | FrictionBreakaway | ScrewFrictionCoefficient => v,
        }
    }

    /// Puts the drawn value `v` (in the study file's unit) into `instance`: into leg
    /// `leg` only, or into every leg (and the platform) when `leg` is `None`.
    pub fn apply(self, instance: &mut InstanceSpec, leg: Option<usize>, v: f64) {
        use UncertainParam::*;
        let legs = match leg {
            Some(l) => l..l + 1,
            None => 0..6,
        };
        let si = self.to_si(v);
        for l in legs {
            let lg = &mut instance.legs[l];
            match self {
                ActuatorMass => lg.actuator.m = si,
                ActuatorDamping => lg.actuator.b = si,
                ActuatorStiffness => lg.actuator.k = si,
                ActuatorForceMax => lg.actuator.f_max = si,
                ActuatorPowerMax => lg.power_max_w = si,
                DisturbanceAmplitude => lg.disturbance_amplitude_n = si,
                DisturbanceFrequency => lg.disturbance_omega_rad_s = 2.0 * std::f64::consts::PI * si,
                DisturbancePhase => lg.disturbance_phase_rad = si,
                FrictionCoulomb => lg.friction.coulomb_n = si,
                FrictionBreakaway => lg.friction.breakaway_n = si,
                FrictionStribeck => lg.friction.stribeck_velocity_m_s = si,
                // added to the study's own offset of the leg (`[initial]`), which the
                // nominal instance carries
                InitialLegOffset => lg.initial_offset_m += si,
                ActuatorPwmDeadband => lg.drive.pwm_deadband = si,
                ActuatorElectricalTimeConstant => lg.drive.electrical_time_constant_s = si,
                ActuatorBacklash => lg.drive.backlash_m = si,
                // a drawn screw enters the leg through the efficiencies derived from it
                // ([`UncertainParam::apply_screw`], [`MonteCarlo::instance_of_values`])
                ScrewLead
                | ScrewMeanDiameter
                | ScrewLeadAngle
                | ScrewFrictionCoefficient
                | ScrewFrictionAngle => {}
                PayloadMass | SensorNoise => {}
            }
        }
        match self {
            PayloadMass => instance.payload_kg = si,
            SensorNoise => instance.noise_counts = si,
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => {}
            DisturbanceAmplitude | DisturbanceFrequency | DisturbancePhase => {}
            FrictionCoulomb
            | FrictionBreakaway
            | FrictionStribeck
            | ScrewLead
            | ScrewMeanDiameter
            | ScrewLeadAngle
            | ScrewFrictionCoefficient
            | ScrewFrictionAngle => {}
            InitialLegOffset => {}
            ActuatorPwmDeadband | ActuatorElectricalTimeConstant | ActuatorBacklash => {}
        }
    }
}

impl UncertainParam {
    /// Whether it is one of `[friction.screw]`'s keys.
    pub fn is_screw(self) -> bool {
        use UncertainParam::*;
        matches!(
            self,
            ScrewLead | ScrewMeanDiameter | ScrewLeadAngle | ScrewFrictionCoefficient | ScrewFrictionAngle
        )
    }

    /// The value of this `[friction.screw]` key for the thread `t`, in the study file's
    /// unit (NaN for a parameter that is not a screw's).
    pub fn of_thread(self, t: &ScrewThread) -> f64 {
        use UncertainParam::*;
        match self {
            ScrewLead => t.lead_m * 1e3,
            ScrewMeanDiameter => t.mean_diameter_m * 1e3,
            ScrewLeadAngle => t.lead_angle_rad().to_degrees(),
            ScrewFrictionCoefficient => t.flank_friction_coefficient,
            ScrewFrictionAngle => t.flank_friction_coefficient.atan().to_degrees(),
            _ => f64::NAN,
        }
    }

    /// Puts the drawn value `v` (in the study file's unit) into the thread `t`: a lead
    /// or a diameter as it is (the lead angle follows), a lead angle by the diameter
    /// that gives it at the thread's lead, a friction angle as its tangent.
    pub fn apply_screw(self, t: &mut ScrewThread, v: f64) {
        use UncertainParam::*;
        let si = self.to_si(v);
        match self {
            ScrewLead => t.lead_m = si,
            ScrewMeanDiameter => t.mean_diameter_m = si,
            ScrewLeadAngle => t.mean_diameter_m = t.lead_m / (std::f64::consts::PI * si.tan()),
            ScrewFrictionCoefficient => t.flank_friction_coefficient = si,
            ScrewFrictionAngle => t.flank_friction_coefficient = si.tan(),
            _ => {}
        }
    }
}

/// One validated uncertain parameter.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Uncertain {
    /// Which parameter.
    #[serde(skip)]
    pub param: UncertainParam,
    /// Dotted name, e.g. `actuator.mass_kg`.
    pub name: String,
    pub distribution: Distribution,
    /// How the draws spread over the legs (written as `per_leg`, and `per_pair` when
    /// set).
    #[serde(flatten)]
    pub legs: Legs,
    /// The study's nominal value.
    pub nominal: f64,
    /// What the file said, for the report.
    pub raw: RawUncertain,
}

impl Uncertain {
    /// Names of the sampled columns, one per draw: `name`, `name[leg]` for legs 1–6
    /// with `per_leg`, `name[pairP]` for the mirror pairs P = 1–3 (legs P and 7 − P)
    /// with `per_pair`.
    pub fn columns(&self) -> Vec<String> {
        (0..self.legs.draws())
            .map(|j| format!("{}{}", self.name, self.legs.suffix(j)))
            .collect()
    }

    /// The CSV columns of its draws, in the order of [`Uncertain::columns`]:
    /// `actuator_mass_kg`, or `actuator_mass_leg1_kg` … `actuator_mass_leg6_kg` with
    /// `per_leg`, `disturbance_phase_pair1_deg` … with `per_pair`.
    pub fn csv_columns(&self) -> Vec<String> {
        let (stem, unit) = self.param.column_stem_unit();
        (0..self.legs.draws())
            .map(|j| {
                let part = self.legs.column_part(j);
                if part.is_empty() {
                    format!("{stem}{unit}")
                } else {
                    format!("{stem}_{part}{unit}")
                }
            })
            .collect()
    }
}

/// The most instances a study may draw: the random-number key of an instance is its
/// 32-bit index.
pub const MAX_INSTANCES: u64 = u32::MAX as u64;

/// A name as a column fragment: ASCII letters and digits lower-cased, every run of
/// anything else one `_` (`out of focus` → `out_of_focus`), no `_` at either end.
pub fn slug(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.is_empty() && !out.ends_with('_') {
            out.push('_');
        }
    }
    while out.ends_with('_') {
        out.pop();
    }
    if out.is_empty() || out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, 'x');
    }
    out
}

/// The most `[[montecarlo.spec]]` tables a study may have: 100. Each spec adds a
/// column to `instances.csv`, a row to every table and its own figures to the report:
/// measured on `studies/robustness.toml` at 20 instances, about 1.7 MB of report and
/// 5 MB of peak memory per spec (56 specs: a 105 MB report, 360 MB resident), so 100
/// specs keep the report under about 200 MB; real studies have a handful.
pub const MAX_SPECS: usize = 100;

/// The longest `[[montecarlo.spec]]` name, in bytes.
pub const MAX_SPEC_NAME_BYTES: usize = 100;

/// Why `name` cannot name a failure spec (it becomes a CSV column and a JSON key), if
/// it cannot.
pub fn spec_name_problem(name: &str) -> Option<String> {
    if name.trim().is_empty() {
        return Some("the name is empty".into());
    }
    if name.len() > MAX_SPEC_NAME_BYTES {
        return Some(format!(
            "the name is {} bytes long, over {MAX_SPEC_NAME_BYTES}",
            name.len()
        ));
    }
    if name.trim() != name {
        return Some(format!("`{name}` starts or ends with white space"));
    }
    if let Some(c) = name
        .chars()
        .find(|c| c.is_control() || matches!(c, ',' | '"' | '\\'))
    {
        return Some(format!(
            "{:?} contains {c:?}, which breaks a CSV header or a JSON key",
            name
        ));
    }
    None
}

/// The validated Monte Carlo part of a study.
#[derive(Clone, Debug)]
pub struct MonteCarlo {
    pub instances: u64,
    pub sampler: SamplerKind,
    pub seed: u32,
    pub specs: Vec<Spec>,
    pub target: Option<Target>,
    pub check_every: u64,
    pub params: Vec<Uncertain>,
    /// The study's `[friction.screw]`, from which every drawn screw starts.
    pub screw: Option<ScrewThread>,
}

/// Validates `[montecarlo]` and `[uncertainty]`; `nominal(param)` gives the study's
/// value. Each parameter's support must lie in its [`Domain`], and the friction
/// parameters' supports must keep breakaway ≥ Coulomb and back-drive ≤ forward for
/// every draw. Problems are pushed to `problems`.
pub fn validate(
    mc: Option<&RawMonteCarlo>,
    unc: &RawUncertainty,
    nominal: impl Fn(UncertainParam) -> f64,
    metric_names: &[&str],
    controller_names: &[&str],
    screw: Option<&ScrewThread>,
    problems: &mut Vec<FieldProblem>,
) -> Option<MonteCarlo> {
    let mut fail = |field: String, reason: String, fix: &str| {
        problems.push(FieldProblem {
            field,
            reason,
            fix: fix.into(),
        });
    };
    let mut params = Vec::new();
    for (section, keys) in unc {
        for (key, raw) in keys {
            let field = format!("uncertainty.{section}.{key}");
            if section == "friction" && (key == "forward_efficiency" || key == "backdrive_efficiency") {
                fail(
                    field,
                    "the screw's efficiencies cannot be drawn on their own: most pairs of a forward and a back-drive efficiency belong to no screw".into(),
                    "give the screw in [friction.screw] and draw its friction coefficient and lead angle instead, e.g. [uncertainty.friction.screw] friction_coefficient = { range = [0.08, 0.15], per_leg = true } and lead_angle_deg = { range = [4, 6] }: every drawn screw's efficiencies are derived from it",
                );
                continue;
            }
            let Some(p) = UncertainParam::find(section, key) else {
                let list: Vec<String> = UncertainParam::ALL.iter().map(|p| p.name()).collect();
                fail(
                    field,
                    "is not a parameter that can be uncertain".into(),
                    &format!("use one of: {}", list.join(", ")),
                );
                continue;
            };
            if raw.per_leg && !p.per_leg_allowed() {
                fail(
                    field.clone(),
                    "is one value per platform, not per leg".into(),
                    "remove `per_leg = true`",
                );
            }
            if raw.per_pair && !p.per_pair_allowed() {
                fail(
                    field.clone(),
                    "cannot be drawn per mirror pair (only `disturbance.phase_deg` can)".into(),
                    if p.per_leg_allowed() {
                        "remove `per_pair = true`, or use `per_leg = true` for one value per leg"
                    } else {
                        "remove `per_pair = true`"
                    },
                );
            }
            if raw.per_leg && raw.per_pair {
                fail(
                    field.clone(),
                    "has both `per_leg = true` and `per_pair = true`".into(),
                    "keep one: `per_leg = true` for six independent values, `per_pair = true` for one value per mirror pair (legs 1 and 6, 2 and 5, 3 and 4)",
                );
                continue;
            }
            let legs = if raw.per_leg || p.always_per_leg() {
                Legs::PerLeg
            } else if raw.per_pair {
                Legs::PerPair
            } else {
                Legs::Shared
            };
            if raw.percent.is_some() && !p.percent_allowed() {
                fail(
                    format!("{field}.percent"),
                    format!(
                        "`{}` has no natural zero, so a percentage of it means nothing",
                        p.name()
                    ),
                    "give the values with `range = [lo, hi]`, e.g. `range = [0, 360]` for phases in degrees",
                );
                continue;
            }
            if p.is_screw() && screw.is_none() {
                fail(
                    field,
                    "draws a screw's parameter, but the study gives no [friction.screw] to draw it around".into(),
                    "give the screw in [friction.screw] (lead_mm, mean_diameter_mm or lead_angle_deg, friction_coefficient) in place of the two efficiencies",
                );
                continue;
            }
            let nom = raw.nominal.unwrap_or_else(|| nominal(p));
            if !nom.is_finite() {
                fail(
                    format!("{field}.nominal"),
                    format!("{nom} is not a finite number"),
                    "give a finite nominal value, or leave `nominal` out to use the study's",
                );
                continue;
            }
            let given = [
                raw.percent.is_some(),
                raw.range.is_some(),
                raw.normal.is_some(),
                raw.log_uniform.is_some(),
            ];
            if given.iter().filter(|g| **g).count() != 1 {
                fail(
                    field,
                    "needs exactly one of `percent`, `range`, `normal`, `log_uniform`".into(),
                    "e.g. `{ percent = 10 }` or `{ range = [lo, hi] }`",
                );
                continue;
            }
            if raw.truncate.is_some() && raw.normal.is_none() {
                fail(
                    field.clone(),
                    "`truncate` applies to `normal` only".into(),
                    "remove `truncate` or use `normal`",
                );
            }
            let bad_interval = |iv: [f64; 2]| !(iv[0].is_finite() && iv[1].is_finite() && iv[0] < iv[1]);
            let dist = if let Some(pc) = raw.percent {
                if !(pc.is_finite() && pc > 0.0 && pc <= 100.0) {
                    let why = if pc.is_finite() && pc <= 0.0 {
                        if pc < 0.0 {
                            format!("{pc} must not be negative")
                        } else {
                            "0 % is no uncertainty".to_string()
                        }
                    } else {
                        format!("{pc} is not a percentage in (0, 100]")
                    };
                    fail(
                        format!("{field}.percent"),
                        why,
                        "give a percentage in (0, 100], e.g. `percent = 10`; remove the entry for a certain parameter",
                    );
                    continue;
                }
                if nom == 0.0 {
                    fail(
                        format!("{field}.percent"),
                        format!("the nominal value is 0, and ± {pc} % of 0 is no uncertainty"),
                        "give the values with `range = [lo, hi]`, or a nonzero centre with `nominal = …`",
                    );
                    continue;
                }
                // a negative nominal (a self-locking screw's back-drive efficiency)
                // has its band's ends the other way round
                let (a, b) = (nom * (1.0 - pc / 100.0), nom * (1.0 + pc / 100.0));
                Distribution::Uniform {
                    lo: a.min(b),
                    hi: a.max(b),
                }
            } else if let Some(r) = raw.range {
                if bad_interval(r) {
                    fail(
                        format!("{field}.range"),
                        format!("lower bound {} is not below upper bound {}", r[0], r[1]),
                        "give [lo, hi] with lo < hi",
                    );
                    continue;
                }
                Distribution::Uniform { lo: r[0], hi: r[1] }
            } else if let Some([mean, sd]) = raw.normal {
                if !(mean.is_finite() && sd.is_finite() && sd > 0.0) {
                    fail(
                        format!("{field}.normal"),
                        format!("[{mean}, {sd}] is not [mean, sd > 0]"),
                        "give [mean, standard deviation] with sd > 0",
                    );
                    continue;
                }
                if let Some(t) = raw.truncate {
                    if bad_interval(t) {
                        fail(
                            format!("{field}.truncate"),
                            format!("lower bound {} is not below upper bound {}", t[0], t[1]),
                            "give [lo, hi] with lo < hi",
                        );
                        continue;
                    }
                }
                Distribution::Normal {
                    mean,
                    sd,
                    truncate: raw.truncate,
                }
            } else {
                let r = raw.log_uniform.expect("one of the four");
                if bad_interval(r) || r[0] <= 0.0 {
                    fail(
                        format!("{field}.log_uniform"),
                        format!("[{}, {}] is not 0 < lo < hi", r[0], r[1]),
                        "give positive bounds with lo < hi",
                    );
                    continue;
                }
                Distribution::LogUniform { lo: r[0], hi: r[1] }
            };
            if let Some(mass) = dist.truncation_mass() {
                if mass.is_nan() || mass < crate::study::sampling::MIN_TRUNCATION_MASS {
                    fail(
                        format!("{field}.truncate"),
                        format!(
                            "the window holds probability {mass:.3e} of the normal, below {:e}: every instance would draw the same value",
                            crate::study::sampling::MIN_TRUNCATION_MASS
                        ),
                        "move `truncate` to within a few standard deviations of the mean, or use `range = [lo, hi]`",
                    );
                    continue;
                }
            }
            if let Err(e) = dist.validate() {
                fail(
                    field,
                    e.to_string(),
                    "give finite parameters with lo < hi (and sd > 0 for a normal)",
                );
                continue;
            }
            let (lo, hi) = dist.support();
            if lo.is_nan() || hi.is_nan() {
                fail(
                    field,
                    format!("the distribution's support [{lo}, {hi}] is not a number"),
                    "give finite parameters",
                );
                continue;
            }
            if let Some(why) = p.domain().problem(lo, hi) {
                let untruncated = raw.normal.is_some() && raw.truncate.is_none();
                fail(field, why, &p.domain().fix(untruncated));
                continue;
            }
            params.push(Uncertain {
                param: p,
                name: p.name(),
                distribution: dist,
                legs,
                nominal: nom,
                raw: raw.clone(),
            });
        }
    }
    for pr in friction_coupling(&params, unc, &nominal) {
        fail(pr.field, pr.reason, &pr.fix);
    }
    if let Some(t) = screw {
        for pr in screw_box_problems(&params, t) {
            fail(pr.field, pr.reason, &pr.fix);
        }
    }
    let mc = mc?;
    if mc.instances == 0 {
        fail(
            "montecarlo.instances".into(),
            "0 instances".into(),
            "give at least 1 (the CLI's --instances overrides it)",
        );
    }
    if mc.instances > MAX_INSTANCES {
        fail(
            "montecarlo.instances".into(),
            format!("{} instances", mc.instances),
            "give at most 4,294,967,295 (instances are keyed by a 32-bit index); split larger runs by seed",
        );
    }
    if mc.check_every == Some(0) {
        fail(
            "montecarlo.check_every".into(),
            "0 instances between checks of the target".into(),
            "give at least 1, or leave it out for the default 256",
        );
    }
    if mc.spec.len() > MAX_SPECS {
        fail(
            "montecarlo.spec".into(),
            format!("{} failure specs, more than the {MAX_SPECS} a study may have (each adds a column, tables and figures to the report, about 1.7 MB of it)", mc.spec.len()),
            "keep the specs that decide the study; split the others into studies of their own",
        );
    }
    for (n, s) in mc.spec.iter().enumerate().take(MAX_SPECS + 1) {
        let field = format!("montecarlo.spec[{n}]");
        if let Some(why) = spec_name_problem(&s.name) {
            fail(
                format!("{field}.name"),
                why,
                "give a short plain name such as \"leg error over 5 mm\" (no commas, quotes, backslashes or line breaks)",
            );
        } else if mc.spec[..n].iter().any(|o| o.name == s.name) {
            fail(
                format!("{field}.name"),
                format!("`{}` names an earlier [[montecarlo.spec]] too", s.name),
                "give each spec its own name (the names are CSV columns and JSON keys)",
            );
        } else if let Some(o) = mc.spec[..n].iter().find(|o| slug(&o.name) == slug(&s.name)) {
            fail(
                format!("{field}.name"),
                format!(
                    "`{}` and the earlier spec `{}` make the same column `fails_{}`",
                    s.name,
                    o.name,
                    slug(&s.name)
                ),
                "make the names differ in a letter or digit, not only in case, spaces or punctuation",
            );
        }
        for (side, v) in [("above", s.above), ("below", s.below)] {
            if let Some(v) = v {
                if !v.is_finite() {
                    fail(
                        format!("{field}.{side}"),
                        format!("{v} is not a finite threshold"),
                        "give a finite threshold in the metric's unit",
                    );
                } else if FRACTION_METRICS.contains(&s.metric.as_str()) && !(0.0..=1.0).contains(&v) {
                    fail(
                        format!("{field}.{side}"),
                        format!("{v} is outside [0, 1], the range of `{}`", s.metric),
                        "give a fraction between 0 and 1, e.g. `below = 0.99`",
                    );
                }
            }
        }
        if let Some(m) = crate::kernel::metrics::Metric::renamed(&s.metric) {
            fail(
                format!("{field}.metric"),
                format!(
                    "`{}` is now called `{}` (every metric name ends in its unit)",
                    s.metric,
                    m.name()
                ),
                &format!("write `metric = \"{}\"`", m.name()),
            );
        } else if !metric_names.contains(&s.metric.as_str()) {
            fail(
                format!("{field}.metric"),
                format!("`{}` is not a metric", s.metric),
                &format!("use one of: {}", metric_names.join(", ")),
            );
        }
        if let Some(p) = s.max_probability {
            if !(p.is_finite() && p > 0.0 && p < 1.0) {
                fail(
                    format!("{field}.max_probability"),
                    format!("{p} is not a probability strictly between 0 and 1 (no run can show a probability of 0, and every run shows one of at most 1)"),
                    "give the largest failure probability the spec allows as a fraction, e.g. `max_probability = 0.01`",
                );
            }
        } else if s.gate {
            fail(
                format!("{field}.gate"),
                "a gated spec needs the failure probability it allows".into(),
                "add `max_probability = 0.01` (a fraction in (0, 1)) to the spec, or remove `gate = true`",
            );
        }
        if s.above.is_none() == s.below.is_none() {
            fail(
                field,
                "needs exactly one of `above` and `below`".into(),
                "e.g. `above = 0.5`",
            );
        }
    }
    if let Some(t) = &mc.target {
        if let Some(m) = crate::kernel::metrics::Metric::renamed(&t.metric) {
            fail(
                "montecarlo.target.metric".into(),
                format!(
                    "`{}` is now called `{}` (every metric name ends in its unit)",
                    t.metric,
                    m.name()
                ),
                &format!("write `metric = \"{}\"`", m.name()),
            );
        } else if !metric_names.contains(&t.metric.as_str()) {
            fail(
                "montecarlo.target.metric".into(),
                format!("`{}` is not a metric", t.metric),
                &format!("use one of: {}", metric_names.join(", ")),
            );
        }
        if !controller_names.contains(&t.controller.as_str()) {
            fail(
                "montecarlo.target.controller".into(),
                format!("`{}` is not a controller of the study", t.controller),
                &format!("give one of: {}", controller_names.join(", ")),
            );
        }
        let ok = |v: Option<f64>| v.is_none_or(|v| v.is_finite() && v > 0.0);
        if t.ci_half_width.is_none() == t.relative_ci_half_width.is_none()
            || !ok(t.ci_half_width)
            || !ok(t.relative_ci_half_width)
        {
            fail(
                "montecarlo.target".into(),
                "needs exactly one positive `ci_half_width` or `relative_ci_half_width`".into(),
                "e.g. `relative_ci_half_width = 0.01`",
            );
        }
    }
    let out = MonteCarlo {
        instances: mc.instances,
        sampler: mc.sampler,
        seed: mc.seed,
        specs: mc.spec.clone(),
        target: mc.target.clone(),
        check_every: mc.check_every.unwrap_or(256).max(1),
        params,
        screw: screw.copied(),
    };
    if (1..=MAX_INSTANCES).contains(&mc.instances) {
        if let Err(e) = out.sampler(mc.instances) {
            fail(
                "montecarlo.sampler".into(),
                e.to_string(),
                "use \"latin_hypercube\" or \"random\", or fewer uncertain parameters",
            );
        }
    }
    Some(out)
}

/// One side of a coupled friction bound: an uncertain parameter's support, or the
/// study's nominal value when it is not uncertain.
struct Side {
    param: UncertainParam,
    lo: f64,
    hi: f64,
    uncertain: bool,
}

impl Side {
    fn of(p: UncertainParam, params: &[Uncertain], nominal: &impl Fn(UncertainParam) -> f64) -> Side {
        match params.iter().find(|u| u.param == p) {
            Some(u) => {
                let (lo, hi) = u.distribution.support();
                Side {
                    param: p,
                    lo,
                    hi,
                    uncertain: true,
                }
            }
            None => {
                let v = nominal(p);
                Side {
                    param: p,
                    lo: v,
                    hi: v,
                    uncertain: false,
                }
            }
        }
    }

    fn key(&self) -> &'static str {
        self.param.section_key().1
    }

    fn unbounded(&self) -> bool {
        self.lo.is_infinite() || self.hi.is_infinite()
    }

    /// What the side draws, e.g. `the breakaway_n range [5, 8] N`, `the nominal
    /// friction.coulomb_n 6 N`, `backdrive_efficiency's untruncated normal`.
    fn words(&self, unit: &str) -> String {
        if !self.uncertain {
            format!("the nominal friction.{} {}{unit}", self.key(), self.lo)
        } else if self.unbounded() {
            format!("{}'s untruncated normal", self.key())
        } else {
            format!("the {} range [{}, {}]{unit}", self.key(), self.lo, self.hi)
        }
    }
}

/// The friction bounds every drawn instance must keep — breakaway ≥ Coulomb friction
/// and back-drive ≤ forward efficiency — checked on the supports: the lowest draw of
/// the upper side must not be below the highest draw of the lower side. A parameter
/// that is not uncertain counts with its nominal value; one whose distribution was
/// refused (it is in `unc` but not in `params`) is left to that refusal. The problem
/// names the uncertain side, the breakaway or the back-drive efficiency when both are.
fn friction_coupling(
    params: &[Uncertain],
    unc: &RawUncertainty,
    nominal: &impl Fn(UncertainParam) -> f64,
) -> Vec<FieldProblem> {
    use UncertainParam::*;
    let refused = |p: UncertainParam| {
        let (s, k) = p.section_key();
        unc.get(s).is_some_and(|t| t.contains_key(k)) && !params.iter().any(|u| u.param == p)
    };
    let mut out = Vec::new();
    for (lower, upper, unit) in [(FrictionCoulomb, FrictionBreakaway, " N")] {
        if refused(lower) || refused(upper) {
            continue;
        }
        let lo = Side::of(lower, params, nominal);
        let up = Side::of(upper, params, nominal);
        if !(lo.uncertain || up.uncertain) || up.lo >= lo.hi {
            continue;
        }
        let (lk, uk) = (lo.key(), up.key());
        let name_upper = up.uncertain && (!lo.uncertain || upper == FrictionBreakaway);
        let (named, other) = if name_upper { (&up, &lo) } else { (&lo, &up) };
        // an uncertain other side is named by its field; a nominal one names itself
        let other_field = if other.uncertain {
            format!(" (uncertainty.{})", other.param.name())
        } else {
            String::new()
        };
        let (direction, end) = if name_upper {
            ("below", "top")
        } else {
            ("above", "bottom")
        };
        let other_words = if other.uncertain {
            format!("the {end} of {}", other.words(unit))
        } else {
            other.words(unit)
        };
        let (first, second) = if name_upper { (uk, lk) } else { (lk, uk) };
        let relation = if name_upper { "<" } else { ">" };
        let reason = format!(
            "{} reaches {direction} {other_words}{other_field}: some instances would draw {first} {relation} {second}",
            named.words(unit),
        );
        // the bound the named side must keep to, and what the other side could do
        let fix = if named.unbounded() {
            if name_upper {
                format!(
                    "add `truncate = [lo, hi]` to {uk}'s normal with lo ≥ {}{unit}",
                    lo.hi
                )
            } else {
                format!(
                    "add `truncate = [lo, hi]` to {lk}'s normal with hi ≤ {}{unit}",
                    up.lo
                )
            }
        } else {
            // move the upper side up to the lower side's top, or the lower side down to
            // the upper side's bottom; a range of Coulomb friction cannot be lowered to
            // end at 0
            let raise_ok = |_strict: bool| true;
            let lower_ok = |range: bool| lower != FrictionCoulomb || !range || up.lo > 0.0;
            let raise = if up.uncertain {
                raise_ok(true).then(|| format!("raise {uk}'s range to start at {}{unit} or more", lo.hi))
            } else {
                raise_ok(false).then(|| {
                    format!(
                        "raise friction.{uk} to {}{unit} or more, or draw {uk} too, from {}{unit} up",
                        lo.hi, lo.hi
                    )
                })
            };
            let lower_it = if lo.uncertain {
                lower_ok(true).then(|| format!("lower {lk}'s range to end at {}{unit} or less", up.lo))
            } else {
                lower_ok(false).then(|| format!("lower friction.{lk} to {}{unit} or less", up.lo))
            };
            let options = if name_upper {
                [raise, lower_it]
            } else {
                [lower_it, raise]
            };
            options.into_iter().flatten().collect::<Vec<_>>().join(", or ")
        };
        out.push(FieldProblem {
            field: format!("uncertainty.{}", named.param.name()),
            reason,
            fix,
        });
    }
    out
}

/// The screws at the corners of the box the study's screw parameters span (each drawn
/// parameter at either end of its support, the others at the study's screw).
fn screw_corners(params: &[Uncertain], t: &ScrewThread) -> Vec<ScrewThread> {
    let drawn: Vec<&Uncertain> = params.iter().filter(|p| p.param.is_screw()).collect();
    let mut out = Vec::with_capacity(1 << drawn.len());
    for mask in 0..(1u32 << drawn.len()) {
        let mut c = *t;
        for (i, p) in drawn.iter().enumerate() {
            let (lo, hi) = p.distribution.support();
            p.param
                .apply_screw(&mut c, if mask & (1 << i) != 0 { hi } else { lo });
        }
        out.push(c);
    }
    out
}

/// The screws a study's `[uncertainty.friction.screw]` may draw must each exist: one
/// parameter of each alternative pair (the lead angle fixes the diameter at a drawn
/// lead, so it is drawn with neither; a friction angle is the coefficient's), and every
/// corner of the box a screw that can raise its load (λ + φ' < 90°, which grows with
/// the lead, the friction and the lead angle and falls with the diameter, so the
/// corners bound it).
fn screw_box_problems(params: &[Uncertain], t: &ScrewThread) -> Vec<FieldProblem> {
    use UncertainParam::*;
    let has = |p: UncertainParam| params.iter().any(|u| u.param == p);
    let mut out = Vec::new();
    if has(ScrewLeadAngle) && (has(ScrewLead) || has(ScrewMeanDiameter)) {
        out.push(FieldProblem {
            field: "uncertainty.friction.screw.lead_angle_deg".into(),
            reason: "is drawn beside the lead or the mean diameter, which together fix it".into(),
            fix: "draw either the lead angle, or the lead and the mean diameter".into(),
        });
    }
    if has(ScrewFrictionCoefficient) && has(ScrewFrictionAngle) {
        out.push(FieldProblem {
            field: "uncertainty.friction.screw.friction_angle_deg".into(),
            reason: "is drawn beside friction_coefficient, of which it is the arctangent".into(),
            fix: "draw one of friction_coefficient and friction_angle_deg".into(),
        });
    }
    if !out.is_empty() || !params.iter().any(|u| u.param.is_screw()) {
        return out;
    }
    for u in params.iter().filter(|u| u.param.is_screw()) {
        let (lo, hi) = u.distribution.support();
        if !(lo.is_finite() && hi.is_finite()) {
            out.push(FieldProblem {
                field: format!("uncertainty.{}", u.name),
                reason: "an untruncated normal draws screws of any size, some of which cannot exist".into(),
                fix: "add `truncate = [lo, hi]`, or use `range = [lo, hi]`".into(),
            });
        }
    }
    if !out.is_empty() {
        return out;
    }
    if let Some(bad) = screw_corners(params, t)
        .into_iter()
        .find(|c| c.validate().is_err())
    {
        let e = bad.validate().unwrap_err();
        let drawn: Vec<String> = params
            .iter()
            .filter(|u| u.param.is_screw())
            .map(|u| format!("uncertainty.{}", u.name))
            .collect();
        out.push(FieldProblem {
            field: drawn[0].clone(),
            reason: format!(
                "the screws drawn by {} include one that cannot exist (lead {} mm, mean diameter {} mm, μ {}): {e}",
                drawn.join(" and "),
                bad.lead_m * 1e3,
                bad.mean_diameter_m * 1e3,
                bad.flank_friction_coefficient
            ),
            fix: "narrow the ranges to a lead screw's: lead angles of a few degrees and friction coefficients about 0.1".into(),
        });
    }
    out
}

/// Metrics that are fractions in [0, 1]: a spec's threshold on them must be one too.
pub const FRACTION_METRICS: &[&str] = &["focus_yield_fraction", "saturated_fraction"];

impl MonteCarlo {
    /// Dimensions of the sampler's hypercube.
    pub fn dims(&self) -> usize {
        self.params.iter().map(|p| p.legs.draws()).sum()
    }

    /// Column names of the sampled values, in sampler-dimension order.
    pub fn columns(&self) -> Vec<String> {
        self.params.iter().flat_map(|p| p.columns()).collect()
    }

    /// The CSV columns of the sampled values, in the same order
    /// ([`Uncertain::csv_columns`]).
    pub fn csv_columns(&self) -> Vec<String> {
        self.params.iter().flat_map(|p| p.csv_columns()).collect()
    }

    /// The sampler for `n` instances in all.
    pub fn sampler(&self, n: u64) -> Result<Sampler, crate::study::sampling::SamplingError> {
        Sampler::new(self.sampler, self.seed, self.dims().max(1), n)
    }

    /// Instance `i`: the nominal instance with the sampled values put in, and the
    /// sampled values in column order.
    pub fn instance(&self, sampler: &Sampler, nominal: &InstanceSpec, i: u64) -> (InstanceSpec, Vec<f64>) {
        self.instance_at(&sampler.point(i), nominal, i as u32)
    }

    /// The instance at the point `u` of the unit hypercube (one coordinate per
    /// [`MonteCarlo::dims`], each in (0, 1)), with `index` keying its noise draws: what
    /// [`MonteCarlo::instance`] makes of the sampler's point, for any point a search or
    /// an estimator chooses.
    pub fn instance_at(&self, u: &[f64], nominal: &InstanceSpec, index: u32) -> (InstanceSpec, Vec<f64>) {
        let mut values = Vec::with_capacity(self.dims());
        let mut d = 0;
        for p in &self.params {
            for _ in 0..p.legs.draws() {
                values.push(p.distribution.quantile(u[d]));
                d += 1;
            }
        }
        (self.instance_of_values(nominal, index as u64, &values), values)
    }

    /// Instance `i` from its sampled values in column order (a row of `instances.csv`):
    /// the nominal instance with each value put in, as [`MonteCarlo::instance`] puts
    /// in the values it draws.
    ///
    /// # Panics
    /// If `values` does not hold one value per column.
    pub fn instance_of_values(&self, nominal: &InstanceSpec, i: u64, values: &[f64]) -> InstanceSpec {
        assert_eq!(values.len(), self.dims(), "one value per sampled column");
        let mut inst = InstanceSpec {
            index: i as u32,
            ..*nominal
        };
        let mut d = 0;
        let mut screws = self.screw.map(|t| [t; 6]);
        for p in &self.params {
            for j in 0..p.legs.draws() {
                let v = values[d];
                d += 1;
                let legs = match p.legs.targets(j) {
                    [None, None] => {
                        p.param.apply(&mut inst, None, v);
                        [0, 1, 2, 3, 4, 5].map(Some)
                    }
                    legs => {
                        for l in legs.into_iter().flatten() {
                            p.param.apply(&mut inst, Some(l), v);
                        }
                        [legs[0], legs[1], None, None, None, None]
                    }
                };
                if let (true, Some(ts)) = (p.param.is_screw(), screws.as_mut()) {
                    for l in legs.into_iter().flatten() {
                        p.param.apply_screw(&mut ts[l], v);
                    }
                }
            }
        }
        // every leg's efficiencies are those of its drawn screw
        if let Some(ts) = screws.filter(|_| self.params.iter().any(|p| p.param.is_screw())) {
            for (leg, t) in inst.legs.iter_mut().zip(ts) {
                leg.friction.forward_efficiency = t.forward_efficiency();
                leg.friction.backdrive_efficiency = t.backdrive_efficiency();
            }
        }
        inst
    }

    /// The smallest and largest forward and back-drive efficiencies of the screws the
    /// study's `[uncertainty.friction.screw]` can draw, `([η_f lo, hi], [η_b lo, hi])`;
    /// `None` when it draws no screw parameter. An enclosure: the lead angles and the
    /// effective friction angles over the box's corners (each is monotone in every
    /// screw parameter), then [`crate::model::friction::efficiency_bounds`] over that
    /// rectangle.
    pub fn efficiency_box(&self) -> Option<([f64; 2], [f64; 2])> {
        let t = self.screw?;
        if !self.params.iter().any(|p| p.param.is_screw()) {
            return None;
        }
        let corners = screw_corners(&self.params, &t);
        let lam = corners.iter().map(ScrewThread::lead_angle_rad);
        let phi = corners.iter().map(ScrewThread::effective_friction_angle_rad);
        let span = |it: &mut dyn Iterator<Item = f64>| {
            it.fold([f64::INFINITY, f64::NEG_INFINITY], |[a, b], x| {
                [a.min(x), b.max(x)]
            })
        };
        Some(crate::model::friction::efficiency_bounds(
            span(&mut lam.into_iter()),
            span(&mut phi.into_iter()),
        ))
    }
}

/// One axis of a gain sweep as written: a list of values, or `{ from, to, steps }`
/// (linear, or logarithmic with `log = true`).
#[derive(Clone, Debug, Serialize, PartialEq, schemars::JsonSchema)]
#[serde(untagged)]
pub enum RawSweepAxis {
    List(Vec<f64>),
    Range {
        from: f64,
        to: f64,
        steps: usize,
        #[serde(default)]
        log: bool,
    },
}

/// Read by hand rather than as an untagged enum, whose only error is "did not match
/// any variant": a wrong key or value is named with what the axis expects.
impl<'de> Deserialize<'de> for RawSweepAxis {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Axis;
        const FORM: &str = "a list of numbers, or { from = .., to = .., steps = N, log = true|false }";
        impl<'de> serde::de::Visitor<'de> for Axis {
            type Value = RawSweepAxis;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(FORM)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut v = Vec::new();
                while let Some(x) = seq
                    .next_element::<f64>()
                    .map_err(|e| serde::de::Error::custom(format!("a sweep list holds numbers only: {e}")))?
                {
                    v.push(x);
                }
                Ok(RawSweepAxis::List(v))
            }
            fn visit_map<M: serde::de::MapAccess<'de>>(self, mut map: M) -> Result<Self::Value, M::Error> {
                use serde::de::Error;
                let (mut from, mut to, mut steps, mut log) = (None, None, None, false);
                while let Some(key) = map.next_key::<String>()? {
                    // toml names the key and the line of a value of the wrong type
                    match key.as_str() {
                        "from" => from = Some(map.next_value::<f64>()?),
                        "to" => to = Some(map.next_value::<f64>()?),
                        "steps" => steps = Some(map.next_value::<usize>()?),
                        "log" => log = map.next_value::<bool>()?,
                        other => {
                            return Err(M::Error::custom(format!(
                                "unknown key `{other}` in a sweep range; expected {FORM}"
                            )))
                        }
                    }
                }
                let need =
                    |name: &str| M::Error::custom(format!("a sweep range needs `{name}`; expected {FORM}"));
                Ok(RawSweepAxis::Range {
                    from: from.ok_or_else(|| need("from"))?,
                    to: to.ok_or_else(|| need("to"))?,
                    steps: steps.ok_or_else(|| need("steps"))?,
                    log,
                })
            }
        }
        d.deserialize_any(Axis)
    }
}

/// `[sweep]`: controller gain → values. Several axes make a grid.
pub type RawSweep = BTreeMap<String, RawSweepAxis>;

/// The controller gains a sweep may vary: `controllers.<name>.<gain>` for every
/// numeric gain of each controller's law (see [`crate::study::controllers::gains`]).
pub fn sweepable(controllers: &RawControllers) -> Vec<String> {
    let mut out = Vec::new();
    for (name, c) in &controllers.0 {
        let law = c.law.or_else(|| Law::ALL.into_iter().find(|l| l.name() == name));
        for g in law.map(crate::study::controllers::gains).unwrap_or_default() {
            out.push(format!("controllers.{name}.{}", g.key));
        }
    }
    out
}

/// The most points a sweep's grid (or a gain study's grid) and any one of its axes
/// may have; an axis's `steps` is checked against it before its values are made.
pub const MAX_SWEEP_POINTS: usize = 10_000;

/// Whether a sweepable gain must be > 0 (`true`) or ≥ 0 (`false`), as the study's
/// own checks of `[controllers]` require.
fn sweep_strictly_positive(field: &str) -> bool {
    let key = field.rsplit('.').next().unwrap_or(field);
    crate::study::controllers::gain_sign(key) == Some(crate::study::controllers::Sign::Positive)
}

/// A validated sweep axis.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SweepAxis {
    pub field: String,
    pub values: Vec<f64>,
}

/// Validates `[sweep]`: each value must be a physical value of its gain (each point's
/// study is validated again when it runs).
pub fn validate_sweep(
    raw: &RawSweep,
    controllers: &RawControllers,
    problems: &mut Vec<FieldProblem>,
) -> Vec<SweepAxis> {
    let mut out = Vec::new();
    let sweepable = sweepable(controllers);
    for (field, axis) in raw {
        let name = format!("sweep.\"{field}\"");
        if !sweepable.contains(field) {
            problems.push(FieldProblem {
                field: name,
                reason: "is not a controller gain of this study that can be swept".into(),
                fix: format!("use one of: {}", sweepable.join(", ")),
            });
            continue;
        }
        let Some(values) = axis_values(&name, axis, problems) else {
            continue;
        };
        let strict = sweep_strictly_positive(field);
        if let Some(v) = values
            .iter()
            .find(|v| if strict { **v <= 0.0 } else { **v < 0.0 })
        {
            problems.push(FieldProblem {
                field: name,
                reason: format!(
                    "{v} is {} for `{field}`",
                    if strict { "not above 0" } else { "negative" }
                ),
                fix: if strict {
                    "give values greater than 0".into()
                } else {
                    "give values ≥ 0".into()
                },
            });
            continue;
        }
        out.push(SweepAxis {
            field: field.clone(),
            values,
        });
    }
    let points = out
        .iter()
        .fold(1u128, |p, a| p.saturating_mul(a.values.len() as u128));
    if points > MAX_SWEEP_POINTS as u128 {
        problems.push(FieldProblem {
            field: "sweep".into(),
            reason: format!("{points} grid points, over {MAX_SWEEP_POINTS}"),
            fix: "sweep at most 10,000 points; split the grid over several studies".into(),
        });
    }
    out
}

/// The values of one axis (`name` is its field, for the message), or `None` with the
/// problem recorded.
pub fn axis_values(name: &str, axis: &RawSweepAxis, problems: &mut Vec<FieldProblem>) -> Option<Vec<f64>> {
    let values: Vec<f64> = match axis {
        RawSweepAxis::List(v) if v.len() > MAX_SWEEP_POINTS => {
            problems.push(FieldProblem {
                field: name.into(),
                reason: format!("{} values, over {MAX_SWEEP_POINTS}", v.len()),
                fix: "give at most 10,000 values; split the axis over several studies".into(),
            });
            return None;
        }
        RawSweepAxis::List(v) => v.clone(),
        RawSweepAxis::Range { from, to, steps, log } => {
            if *steps < 2 || !(from.is_finite() && to.is_finite()) || (*log && (*from <= 0.0 || *to <= 0.0)) {
                problems.push(FieldProblem {
                    field: name.into(),
                    reason: format!("{{ from = {from}, to = {to}, steps = {steps} }} is not a range"),
                    fix: "give finite ends, steps ≥ 2, and positive ends with log = true".into(),
                });
                return None;
            }
            if *steps > MAX_SWEEP_POINTS {
                problems.push(FieldProblem {
                    field: format!("{name}.steps"),
                    reason: format!("{steps} steps, over {MAX_SWEEP_POINTS}"),
                    fix: "give at most 10,000 steps; split the range over several studies".into(),
                });
                return None;
            }
            (0..*steps)
                .map(|k| {
                    let f = k as f64 / (*steps - 1) as f64;
                    if *log {
                        // to 12 significant digits, so that a decade's ends and its
                        // middle land on 1, 10, … exactly rather than 1.0000000000000004
                        let v = (from.ln() + f * (to.ln() - from.ln())).exp();
                        format!("{v:.11e}").parse().unwrap_or(v)
                    } else {
                        from + f * (to - from)
                    }
                })
                .collect()
        }
    };
    if values.is_empty() || values.iter().any(|v| !v.is_finite()) {
        problems.push(FieldProblem {
            field: name.into(),
            reason: "needs finite values".into(),
            fix: "e.g. [0.1, 0.2, 0.4]".into(),
        });
        return None;
    }
    Some(values)
}

/// The grid of a sweep: every combination, the first axis varying slowest.
pub fn grid(axes: &[SweepAxis]) -> Vec<Vec<f64>> {
    let mut points = vec![Vec::new()];
    for a in axes {
        points = points
            .into_iter()
            .flat_map(|p| a.values.iter().map(move |v| [p.clone(), vec![*v]].concat()))
            .collect();
    }
    points
}

#[cfg(test)]
mod tests {
    use crate::study::Study;
    use std::path::Path;

    const ROBUST: &str = include_str!("../../studies/robustness.toml");

    fn with(old: &str, new: &str) -> Result<Study, String> {
        assert!(
            ROBUST.contains(old),
            "fixture text `{old}` not in robustness.toml"
        );
        Study::parse(&ROBUST.replacen(old, new, 1), Path::new("studies/bad.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn sweeps_make_a_grid_and_reject_bad_axes() {
        let axes = vec![
            super::SweepAxis {
                field: "a".into(),
                values: vec![1.0, 2.0],
            },
            super::SweepAxis {
                field: "b".into(),
                values: vec![10.0, 20.0, 30.0],
            },
        ];
        let g = super::grid(&axes);
        assert_eq!(g.len(), 6);
        assert_eq!(g[0], vec![1.0, 10.0]);
        assert_eq!(g[5], vec![2.0, 30.0]);
        let s = with("[montecarlo]", "[sweep]\n\"controllers.smc.eta\" = { from = 0.1, to = 1.0, steps = 3, log = true }\n\n[montecarlo]").unwrap();
        let v = &s.sweep[0].values;
        assert!(v[0] == 0.1 && (v[1] - 0.1f64.sqrt()).abs() < 1e-12 && v[2] == 1.0);
        let m = with(
            "[montecarlo]",
            "[sweep]\n\"controllers.smc.etta\" = [0.1]\n\n[montecarlo]",
        )
        .unwrap_err();
        assert!(
            m.contains("is not a controller gain of this study that can be swept"),
            "{m}"
        );
        let m = with(
            "[montecarlo]",
            "[sweep]\n\"controllers.smc.eta\" = { from = 0.1, to = 1.0, steps = 1 }\n\n[montecarlo]",
        )
        .unwrap_err();
        assert!(m.contains("is not a range"), "{m}");
        // a non-physical value is caught at validation, before any point runs
        let m = with(
            "[montecarlo]",
            "[sweep]\n\"controllers.smc.phi_mm_s\" = [10.0, -1.0]\n\n[montecarlo]",
        )
        .unwrap_err();
        assert!(m.contains("field `sweep.\"controllers.smc.phi_mm_s\"`"), "{m}");
        // and a point is validated again when it is made
        let s = with(
            "[montecarlo]",
            "[sweep]\n\"controllers.smc.phi_mm_s\" = [10.0, 20.0]\n\n[montecarlo]",
        )
        .unwrap();
        assert!(s.sweep_point(&[10.0]).is_ok());
        let m = s.sweep_point(&[-1.0]).unwrap_err().to_string();
        assert!(m.contains("controllers.smc.phi_mm_s"), "{m}");
    }

    #[test]
    fn the_robustness_study_validates_into_its_dimensions() {
        let s = Study::parse(ROBUST, Path::new("studies/robustness.toml")).unwrap();
        let mc = s.montecarlo.unwrap();
        // 4 actuator parameters and 2 disturbance parameters per leg, payload and noise shared
        assert_eq!(mc.dims(), 6 * 6 + 2);
        assert_eq!(mc.columns()[0], "actuator.damping_n_s_per_m[1]");
        assert_eq!(mc.specs.len(), 4);
    }

    #[test]
    fn bad_uncertainty_is_rejected_with_the_field_named() {
        let m = with("range = [0.2, 2.0]", "range = [2.0, 0.2]").unwrap_err();
        assert!(m.contains("field `uncertainty.disturbance.frequency_hz.range`: lower bound 2 is not below upper bound 0.2"), "{m}");
        let m = with(
            "mass_kg = { percent = 15, per_leg = true }",
            "mass_kg = { percent = -15, per_leg = true }",
        )
        .unwrap_err();
        assert!(
            m.contains("field `uncertainty.actuator.mass_kg.percent`: -15 must not be negative"),
            "{m}"
        );
        let m = with("instances = 3000", "instances = 0").unwrap_err();
        assert!(m.contains("field `montecarlo.instances`: 0 instances"), "{m}");
        let m = with("instances = 3000", "instances = 5000000000").unwrap_err();
        assert!(
            m.contains("field `montecarlo.instances`: 5000000000 instances"),
            "{m}"
        );
        // a normal that can go negative on a mass
        let m = with(
            "normal = [3.0, 0.3], truncate = [2.0, 4.5]",
            "normal = [3.0, 0.3]",
        )
        .unwrap_err();
        assert!(
            m.contains("field `uncertainty.payload.mass_kg`: can draw negative values")
                && m.contains("add `truncate"),
            "{m}"
        );
        // a percent band that reaches zero on a strictly positive parameter
        let m = with(
            "force_max_n = { percent = 10, per_leg = true }",
            "force_max_n = { percent = 100 }",
        )
        .unwrap_err();
        assert!(
            m.contains("field `uncertainty.actuator.force_max_n`: can draw ≤ 0 values"),
            "{m}"
        );
        let m = with(
            "[uncertainty.sensor]\nnoise_counts",
            "[uncertainty.sensor]\nnoise_count",
        )
        .unwrap_err();
        assert!(
            m.contains("field `uncertainty.sensor.noise_count`: is not a parameter that can be uncertain"),
            "{m}"
        );
        let m = with(
            "normal = [3.0, 0.3], truncate = [2.0, 4.5] }",
            "normal = [3.0, 0.3], truncate = [2.0, 4.5], per_leg = true }",
        )
        .unwrap_err();
        assert!(m.contains("is one value per platform, not per leg"), "{m}");
        let m = with("{ range = [0.2, 1.0] }", "{ range = [0.2, 1.0], percent = 5 }").unwrap_err();
        assert!(m.contains("needs exactly one of"), "{m}");
        let m = with("metric = \"focus_yield_fraction\"", "metric = \"focus\"").unwrap_err();
        assert!(
            m.contains("field `montecarlo.spec[0].metric`: `focus` is not a metric"),
            "{m}"
        );
        // a metric's name from before every name carried its unit: the new name
        let m = with("metric = \"focus_yield_fraction\"", "metric = \"focus_yield\"").unwrap_err();
        assert!(
            m.contains("`focus_yield` is now called `focus_yield_fraction`")
                && m.contains("write `metric = \"focus_yield_fraction\"`"),
            "{m}"
        );
        let m = with("below = 0.99", "below = 0.99\nabove = 0.5").unwrap_err();
        assert!(m.contains("needs exactly one of `above` and `below`"), "{m}");
        let m = with("sampler = \"latin_hypercube\"", "sampler = \"halton\"").unwrap_err();
        assert!(m.contains("halton"), "{m}");
        let m = with("log_uniform = [0.5, 4.0]", "log_uniform = [0.0, 4.0]").unwrap_err();
        assert!(
            m.contains("uncertainty.disturbance.amplitude_n.log_uniform"),
            "{m}"
        );
    }

    fn names_field(r: Result<Study, String>, field: &str) -> String {
        let m = r.expect_err("the study should be rejected");
        assert!(m.contains(&format!("field `{field}`")), "{field}: {m}");
        assert!(m.contains("(fix: "), "{m}");
        m
    }

    /// A gated spec needs its allowed probability, and that is a probability strictly
    /// between 0 and 1; both keys are optional otherwise.
    #[test]
    fn a_gate_needs_an_allowed_probability_in_the_open_unit_interval() {
        let m = names_field(
            with("below = 0.99", "below = 0.99\ngate = true"),
            "montecarlo.spec[0].gate",
        );
        assert!(m.contains("add `max_probability = 0.01`"), "{m}");
        for bad in ["0.0", "1.0", "-0.1", "1.5", "nan"] {
            names_field(
                with("below = 0.99", &format!("below = 0.99\nmax_probability = {bad}")),
                "montecarlo.spec[0].max_probability",
            );
        }
        let s = with(
            "below = 0.99",
            "below = 0.99\nmax_probability = 0.01\ngate = true",
        )
        .unwrap();
        let spec = &s.montecarlo.as_ref().unwrap().specs[0];
        assert_eq!((spec.max_probability, spec.gate), (Some(0.01), true));
        let s = with("below = 0.99", "below = 0.99\nmax_probability = 0.2").unwrap();
        assert!(
            !s.montecarlo.as_ref().unwrap().specs[0].gate,
            "ungated by default"
        );
        let m = with("below = 0.99", "below = 0.99\ngate = 1").unwrap_err();
        assert!(m.contains("gate"), "{m}");
    }

    #[test]
    fn non_finite_uncertainty_and_spec_values_are_named() {
        for (old, new, field) in [
            ("below = 0.99", "below = nan", "montecarlo.spec[0].below"),
            ("above = 0.5", "above = inf", "montecarlo.spec[1].above"),
            (
                "mass_kg = { percent = 15, per_leg = true }",
                "mass_kg = { percent = 15, per_leg = true, nominal = nan }",
                "uncertainty.actuator.mass_kg.nominal",
            ),
            (
                "mass_kg = { percent = 15, per_leg = true }",
                "mass_kg = { percent = 15, per_leg = true, nominal = inf }",
                "uncertainty.actuator.mass_kg.nominal",
            ),
            (
                "normal = [3.0, 0.3], truncate = [2.0, 4.5]",
                "normal = [3.0, 0.3], truncate = [2.0, inf]",
                "uncertainty.payload.mass_kg.truncate[1]",
            ),
            (
                "range = [0.2, 2.0]",
                "range = [nan, 2.0]",
                "uncertainty.disturbance.frequency_hz.range[0]",
            ),
            (
                "percent = 20",
                "percent = nan",
                "uncertainty.actuator.damping_n_s_per_m.percent",
            ),
        ] {
            names_field(with(old, new), field);
        }
    }

    #[test]
    fn percents_lie_in_zero_to_a_hundred() {
        for pc in ["0", "0.0", "150", "-5"] {
            names_field(
                with("percent = 20", &format!("percent = {pc}")),
                "uncertainty.actuator.damping_n_s_per_m.percent",
            );
        }
        // 100 % on a parameter that may be 0 is physical
        let text = ROBUST.replacen(
            "[uncertainty.payload]",
            "stiffness_n_per_m = { percent = 100, nominal = 50.0 }\n\n[uncertainty.payload]",
            1,
        );
        assert!(Study::parse(&text, Path::new("studies/ok.toml")).is_ok());
    }

    #[test]
    fn a_truncation_window_without_probability_is_rejected() {
        // 3.0 ± 0.3 truncated 50 to 100 standard deviations out: no probability
        let m = names_field(
            with("truncate = [2.0, 4.5]", "truncate = [18.0, 33.0]"),
            "uncertainty.payload.mass_kg.truncate",
        );
        assert!(m.contains("every instance would draw the same value"), "{m}");
        // a window in the tail that still holds probability is fine: 4σ to 5σ (3e-5)
        assert!(with("truncate = [2.0, 4.5]", "truncate = [4.2, 4.5]").is_ok());
    }

    #[test]
    fn spec_names_are_unique_and_plain() {
        let m = names_field(
            with(
                "name = \"leg error over 2.5 mm\"",
                "name = \"leg error over 0.5 mm\"",
            ),
            "montecarlo.spec[2].name",
        );
        assert!(m.contains("names an earlier"), "{m}");
        // names that differ only in case, spacing or punctuation would share a column
        for clash in [
            "\"Leg error over 0.5 mm\"",
            "\"leg error (over) 0.5 mm?\"",
            "\"leg-error over 0.5 mm\"",
        ] {
            let m = names_field(
                with("name = \"leg error over 2.5 mm\"", &format!("name = {clash}")),
                "montecarlo.spec[2].name",
            );
            assert!(m.contains("same column `fails_leg_error_over_0_5_mm`"), "{m}");
        }
        for bad in [
            "\"\"",
            "\"  \"",
            "\"a,b\"",
            "'say \"x\"'",
            "\"two\\nlines\"",
            "\"back\\\\slash\"",
            "\" padded\"",
        ] {
            names_field(
                with("name = \"out of focus\"", &format!("name = {bad}")),
                "montecarlo.spec[0].name",
            );
        }
        let long = format!("name = \"{}\"", "x".repeat(super::MAX_SPEC_NAME_BYTES + 1));
        names_field(with("name = \"out of focus\"", &long), "montecarlo.spec[0].name");
        names_field(
            with("seed = 7", "seed = 7\ncheck_every = 0"),
            "montecarlo.check_every",
        );
        names_field(with("below = 0.99", "below = 99.0"), "montecarlo.spec[0].below");
        assert!(with("below = 0.99", "below = 1.0").is_ok());
    }

    #[test]
    fn sweep_axes_are_capped_before_their_values_are_made_and_range_checked() {
        let sweep = |axis: &str| with("[montecarlo]", &format!("[sweep]\n{axis}\n\n[montecarlo]"));
        // 10^11 steps: rejected without allocating the axis
        let m = names_field(
            sweep("\"controllers.smc.eta\" = { from = 0.1, to = 1.0, steps = 100000000000 }"),
            "sweep.\"controllers.smc.eta\".steps",
        );
        assert!(m.contains("over 10000"), "{m}");
        // grids multiply: 200 × 200 points
        let m = names_field(
            sweep("\"controllers.smc.eta\" = { from = 0.1, to = 1.0, steps = 200 }\n\"controllers.smc.phi_mm_s\" = { from = 1.0, to = 10.0, steps = 200 }"),
            "sweep",
        );
        assert!(m.contains("40000 grid points"), "{m}");
        names_field(
            sweep("\"controllers.smc.phi_mm_s\" = [10.0, 0.0]"),
            "sweep.\"controllers.smc.phi_mm_s\"",
        );
        names_field(
            sweep("\"controllers.pi.p_per_mm\" = { from = -1.0, to = 1.0, steps = 3 }"),
            "sweep.\"controllers.pi.p_per_mm\"",
        );
        names_field(
            sweep("\"controllers.smc.eta\" = [0.1, nan]"),
            "sweep.\"controllers.smc.eta\"[1]",
        );
        // a gain of 0 is physical where the study allows it
        assert!(sweep("\"controllers.pi.p_per_mm\" = [0.0, 0.04]").is_ok());
    }

    #[test]
    fn instances_times_control_steps_are_capped() {
        // 4 × 10^9 instances of a 2000 s path
        let text = ROBUST.replacen("instances = 3000", "instances = 4000000000", 1)
            + "\n[trajectory]\nhold_end_s = 2000.0\n";
        let m = names_field(
            Study::parse(&text, Path::new("studies/bad.toml")).map_err(|e| e.to_string()),
            "montecarlo.instances",
        );
        assert!(m.contains("instance-steps"), "{m}");
        // a sweep's points count: 10,000 points × 10^6 instances × 18,001 steps
        let text = ROBUST
            .replacen("instances = 3000", "instances = 1000000", 1)
            .replacen(
                "[montecarlo]",
                "[sweep]\n\"controllers.smc.eta\" = { from = 0.1, to = 1.0, steps = 10000 }\n\n[montecarlo]",
                1,
            );
        let m = names_field(
            Study::parse(&text, Path::new("studies/bad.toml")).map_err(|e| e.to_string()),
            "montecarlo.instances",
        );
        assert!(m.contains("10000 grid point(s)"), "{m}");
    }

    #[test]
    fn instances_are_pure_functions_of_seed_and_index_and_keep_the_nominal_controllers() {
        let s = Study::parse(ROBUST, Path::new("studies/robustness.toml")).unwrap();
        let mc = s.montecarlo.clone().unwrap();
        let sampler = mc.sampler(100).unwrap();
        let nominal = s.nominal_instance();
        let (a, va) = mc.instance(&sampler, &nominal, 37);
        let (b, vb) = mc.instance(&sampler, &nominal, 37);
        assert_eq!(a, b);
        assert_eq!(va, vb);
        assert_ne!(mc.instance(&sampler, &nominal, 38).1, va);
        // per-leg values differ between legs, the shared payload is one value
        assert_ne!(a.legs[0].actuator.m, a.legs[1].actuator.m);
        let payload_col = mc.columns().iter().position(|c| c == "payload.mass_kg").unwrap();
        assert_eq!(a.payload_kg, va[payload_col]);
        assert!((2.0..=4.5).contains(&a.payload_kg));
        // the controllers still see the nominal model
        assert_eq!(a.payload_nominal_kg, 3.0);
        // every sampled value of 100 instances lies in its distribution's support
        for i in 0..100 {
            let (_, v) = mc.instance(&sampler, &nominal, i);
            let mut d = 0;
            for p in &mc.params {
                let (lo, hi) = p.distribution.support();
                for _ in 0..p.columns().len() {
                    assert!(
                        v[d] >= lo && v[d] <= hi,
                        "instance {i} {}: {} outside [{lo}, {hi}]",
                        p.name,
                        v[d]
                    );
                    d += 1;
                }
            }
        }
    }

    /// The robustness study with `[friction]` (F_c 6 N, F_s 9 N, v_s 2 mm/s and a 2 mm
    /// lead on a 7 mm mean diameter with μ = 0.15 on a square thread: η_f 0.372,
    /// η_b −0.641, over the paper study's; when `friction` is false,
    /// the friction it inherits from the paper study is unset, and with it the list of
    /// calibrated fields, which names friction fields: no friction and an ideal screw)
    /// and the `[uncertainty.friction]` entries `entries`.
    fn with_friction(friction: bool, entries: &str) -> Result<Study, String> {
        let mut text = ROBUST.to_string();
        if friction {
            text.push_str(
                "\n[friction]\ncoulomb_n = 6.0\nbreakaway_n = 9.0\nstribeck_velocity_mm_s = 2.0\n\
                 [friction.screw]\nlead_mm = 2.0\nmean_diameter_mm = 7.0\nfriction_coefficient = 0.15\nthread_half_angle_deg = 0.0\n",
            );
        } else {
            let unset = "unset = [\"paper\"]";
            assert!(text.contains(unset), "robustness.toml no longer has `{unset}`");
            text = text.replacen(
                unset,
                "unset = [\"paper\", \"friction\", \"study.calibrated\"]",
                1,
            );
        }
        text.push_str(&format!("\n[uncertainty.friction]\n{entries}\n"));
        Study::parse(&text, Path::new("studies/bad.toml")).map_err(|e| e.to_string())
    }

    /// The robustness study with `phase` as `disturbance.phase_deg`'s distribution.
    fn with_phase(phase: &str) -> Result<Study, String> {
        with(
            "frequency_hz = { range = [0.2, 2.0], per_leg = true }",
            &format!("frequency_hz = {{ range = [0.2, 2.0], per_leg = true }}\nphase_deg = {phase}"),
        )
    }

    /// The first index of `name`'s columns among the sampled values.
    fn first_column(mc: &super::MonteCarlo, name: &str) -> usize {
        mc.columns()
            .iter()
            .position(|c| c == name || c.starts_with(&format!("{name}[")))
            .unwrap_or_else(|| panic!("no column of {name}"))
    }

    #[test]
    fn friction_parameters_are_drawn_in_their_supports_into_the_legs_in_si_units() {
        let s = with_friction(
            true,
            "coulomb_n = { range = [4.0, 6.0], per_leg = true }\n\
             breakaway_n = { range = [7.0, 10.0], per_leg = true }\n\
             stribeck_velocity_mm_s = { log_uniform = [1.0, 4.0], per_leg = true }\n\
             [uncertainty.friction.screw]\n\
             friction_coefficient = { percent = 20, per_leg = true }\n\
             lead_angle_deg = { range = [4.0, 6.0], per_leg = true }",
        )
        .unwrap();
        let mc = s.montecarlo.clone().unwrap();
        assert_eq!(mc.dims(), 6 * 6 + 2 + 5 * 6);
        let lam0 = (2.0 / (std::f64::consts::PI * 7.0)).atan().to_degrees();
        for (name, nominal) in [
            ("friction.coulomb_n", 6.0),
            ("friction.breakaway_n", 9.0),
            ("friction.stribeck_velocity_mm_s", 2.0),
            ("friction.screw.friction_coefficient", 0.15),
            ("friction.screw.lead_angle_deg", lam0),
        ] {
            let p = mc.params.iter().find(|p| p.name == name).unwrap();
            assert!(
                (p.nominal - nominal).abs() < 1e-12,
                "{name}: the nominal is the study's [friction]: {} against {nominal}",
                p.nominal
            );
            assert_eq!(mc.columns()[first_column(&mc, name)], format!("{name}[1]"));
        }
        let sampler = mc.sampler(64).unwrap();
        let nominal = s.nominal_instance();
        let mut coulomb_legs_differ = false;
        for i in 0..64 {
            let (inst, v) = mc.instance(&sampler, &nominal, i);
            let c = |name: &str| first_column(&mc, name);
            for (l, leg) in inst.legs.iter().enumerate() {
                let f = leg.friction;
                assert_eq!(f.coulomb_n, v[c("friction.coulomb_n") + l]);
                assert_eq!(f.breakaway_n, v[c("friction.breakaway_n") + l]);
                assert_eq!(
                    f.stribeck_velocity_m_s,
                    v[c("friction.stribeck_velocity_mm_s") + l] * 1e-3,
                    "mm/s in the file, m/s in the leg"
                );
                // the efficiencies are the drawn screw's, in closed form on a square
                // thread: tan λ / tan(λ + φ) and tan(λ − φ) / tan λ
                let mu = v[c("friction.screw.friction_coefficient") + l];
                let lam = v[c("friction.screw.lead_angle_deg") + l].to_radians();
                assert!(
                    (0.12..=0.18).contains(&mu) && (4f64.to_radians()..=6f64.to_radians()).contains(&lam)
                );
                let phi = mu.atan();
                assert!(
                    (f.forward_efficiency - lam.tan() / (lam + phi).tan()).abs() < 1e-12,
                    "{f:?}"
                );
                assert!(
                    (f.backdrive_efficiency - (lam - phi).tan() / lam.tan()).abs() < 1e-12,
                    "{f:?}"
                );
                assert!((4.0..=6.0).contains(&f.coulomb_n), "{f:?}");
                assert!((7.0..=10.0).contains(&f.breakaway_n), "{f:?}");
                assert!((1e-3..=4e-3).contains(&f.stribeck_velocity_m_s), "{f:?}");
                assert!(f.backdrive_efficiency < 0.0 && f.self_locking(), "{f:?}");
                // every drawn pair is one a screw has
                assert!(f.validate().is_ok(), "instance {i} leg {l}: {f:?}");
            }
            coulomb_legs_differ |= inst.legs[0].friction.coulomb_n != inst.legs[1].friction.coulomb_n;
            // the parameters not drawn keep the nominal platform's values
            assert_eq!(
                inst.legs[0].disturbance_phase_rad,
                nominal.legs[0].disturbance_phase_rad
            );
        }
        assert!(coulomb_legs_differ);
        // one value for all six legs without per_leg
        let s = with_friction(true, "coulomb_n = { range = [4.0, 6.0] }").unwrap();
        let mc = s.montecarlo.clone().unwrap();
        let (inst, v) = mc.instance(&mc.sampler(8).unwrap(), &s.nominal_instance(), 3);
        let c = v[first_column(&mc, "friction.coulomb_n")];
        assert!(inst.legs.iter().all(|l| l.friction.coulomb_n == c));
        assert!(inst.legs.iter().all(|l| l.friction.breakaway_n == 9.0));
        // an undrawn screw keeps the study's efficiencies
        assert!(inst
            .legs
            .iter()
            .all(|l| l.friction.forward_efficiency == s.friction.forward_efficiency));
    }

    #[test]
    fn friction_values_outside_their_domains_are_refused_by_field() {
        let m = names_field(
            with_friction(true, "stribeck_velocity_mm_s = { range = [0.0, 3.0] }"),
            "uncertainty.friction.stribeck_velocity_mm_s",
        );
        assert!(m.contains("can draw ≤ 0 values"), "{m}");
        let m = names_field(
            with_friction(true, "coulomb_n = { range = [-1.0, 5.0] }"),
            "uncertainty.friction.coulomb_n",
        );
        assert!(m.contains("can draw negative values"), "{m}");
        let m = names_field(
            with_friction(
                true,
                "[uncertainty.friction.screw]\nlead_angle_deg = { range = [0.0, 5.0] }",
            ),
            "uncertainty.friction.screw.lead_angle_deg",
        );
        assert!(m.contains("outside in (0°, 90°)"), "{m}");
        let m = names_field(
            with_friction(
                true,
                "[uncertainty.friction.screw]\nfriction_coefficient = { range = [-0.1, 0.2] }",
            ),
            "uncertainty.friction.screw.friction_coefficient",
        );
        assert!(m.contains("can draw negative values"), "{m}");
        // a box with a corner that jams (λ + φ' ≥ 90°)
        let m = names_field(
            with_friction(
                true,
                "[uncertainty.friction.screw]\nfriction_coefficient = { range = [0.1, 20.0] }\nlead_angle_deg = { range = [4.0, 60.0] }",
            ),
            "uncertainty.friction.screw.friction_coefficient",
        );
        assert!(m.contains("cannot exist") && m.contains("not below 90°"), "{m}");
        // two parameters that fix the same angle
        names_field(
            with_friction(
                true,
                "[uncertainty.friction.screw]\nlead_angle_deg = { range = [4.0, 6.0] }\nlead_mm = { range = [1.5, 2.5] }",
            ),
            "uncertainty.friction.screw.lead_angle_deg",
        );
        // efficiencies on their own are refused with the fix
        for key in ["forward_efficiency", "backdrive_efficiency"] {
            let m = names_field(
                with_friction(true, &format!("{key} = {{ range = [0.3, 0.4] }}")),
                &format!("uncertainty.friction.{key}"),
            );
            assert!(
                m.contains("draw its friction coefficient and lead angle instead")
                    && m.contains("[friction.screw]"),
                "{m}"
            );
        }
        // a screw parameter needs a screw to draw around
        let m = names_field(
            with_friction(
                false,
                "[uncertainty.friction.screw]\nfriction_coefficient = { range = [0.1, 0.2] }",
            ),
            "uncertainty.friction.screw.friction_coefficient",
        );
        assert!(m.contains("gives no [friction.screw]"), "{m}");
    }

    #[test]
    fn every_draw_keeps_breakaway_above_coulomb() {
        // both uncertain: the breakaway range must start above the Coulomb range's top
        let m = names_field(
            with_friction(
                true,
                "coulomb_n = { range = [4.0, 6.0] }\nbreakaway_n = { range = [5.0, 8.0] }",
            ),
            "uncertainty.friction.breakaway_n",
        );
        assert!(
            m.contains(
                "the breakaway_n range [5, 8] N reaches below the top of the coulomb_n range [4, 6] N"
            ) && m.contains("raise breakaway_n's range to start at 6 N or more")
                && m.contains("lower coulomb_n's range to end at 5 N or less"),
            "{m}"
        );
        // touching ends are fine: F_s = F_c is physical
        assert!(with_friction(
            true,
            "coulomb_n = { range = [4.0, 6.0] }\nbreakaway_n = { range = [6.0, 8.0] }"
        )
        .is_ok());
        // one uncertain against the other's nominal value
        let m = names_field(
            with_friction(true, "breakaway_n = { range = [5.0, 8.0] }"),
            "uncertainty.friction.breakaway_n",
        );
        assert!(m.contains("the nominal friction.coulomb_n 6 N"), "{m}");
        let m = names_field(
            with_friction(true, "coulomb_n = { range = [5.0, 10.0] }"),
            "uncertainty.friction.coulomb_n",
        );
        assert!(
            m.contains("reaches above the nominal friction.breakaway_n 9 N")
                && m.contains("raise friction.breakaway_n to 10 N or more"),
            "{m}"
        );
        // without [friction] the breakaway friction is 0: a Coulomb range needs one too
        let m = names_field(
            with_friction(false, "coulomb_n = { range = [1.0, 3.0] }"),
            "uncertainty.friction.coulomb_n",
        );
        assert!(m.contains("draw breakaway_n too, from 3 N up"), "{m}");
        assert!(with_friction(
            false,
            "coulomb_n = { range = [1.0, 3.0] }\nbreakaway_n = { range = [3.0, 5.0] }"
        )
        .is_ok());
    }

    #[test]
    fn an_unbounded_normal_on_a_coupled_friction_parameter_needs_a_truncation() {
        for key in ["coulomb_n", "breakaway_n"] {
            let m = names_field(
                with_friction(true, &format!("{key} = {{ normal = [7.5, 0.5] }}")),
                &format!("uncertainty.friction.{key}"),
            );
            assert!(m.contains("add `truncate"), "{m}");
        }
    }

    #[test]
    fn a_percent_of_a_zero_nominal_is_refused() {
        // the robustness study without its inherited [friction]: its Coulomb friction is 0
        let m = names_field(
            with_friction(false, "coulomb_n = { percent = 10 }"),
            "uncertainty.friction.coulomb_n.percent",
        );
        assert!(
            m.contains("the nominal value is 0") && m.contains("range = [lo, hi]"),
            "{m}"
        );
        // and its stiffness
        let m = names_field(
            with(
                "[uncertainty.payload]",
                "stiffness_n_per_m = { percent = 50 }\n\n[uncertainty.payload]",
            ),
            "uncertainty.actuator.stiffness_n_per_m.percent",
        );
        assert!(m.contains("nominal value is 0"), "{m}");
        // a nominal of its own gives the band a centre
        assert!(with_friction(
            false,
            "coulomb_n = { percent = 10, nominal = 2.0 }\nbreakaway_n = { range = [3.0, 4.0] }"
        )
        .is_ok());
    }

    #[test]
    fn paired_phases_are_shared_by_each_mirror_pair_and_take_three_dimensions() {
        let s = with_phase("{ range = [0.0, 360.0], per_pair = true }").unwrap();
        let mc = s.montecarlo.clone().unwrap();
        assert_eq!(mc.dims(), 6 * 6 + 2 + 3);
        let d = first_column(&mc, "disturbance.phase_deg");
        assert_eq!(
            mc.columns()[d..d + 3],
            [
                "disturbance.phase_deg[pair1]",
                "disturbance.phase_deg[pair2]",
                "disturbance.phase_deg[pair3]"
            ]
        );
        let sampler = mc.sampler(50).unwrap();
        let nominal = s.nominal_instance();
        for i in 0..50 {
            let (inst, v) = mc.instance(&sampler, &nominal, i);
            let phase = |l: usize| inst.legs[l].disturbance_phase_rad;
            for (pair, (a, b)) in [(0, 5), (1, 4), (2, 3)].into_iter().enumerate() {
                assert_eq!(phase(a), phase(b), "instance {i}: legs {} and {}", a + 1, b + 1);
                assert!((0.0..=360.0).contains(&v[d + pair]));
                assert_eq!(phase(a), v[d + pair].to_radians(), "degrees in, radians out");
            }
            assert!(phase(0) != phase(1) && phase(1) != phase(2) && phase(0) != phase(2));
        }
        // per leg: six phases; shared: one for all six legs
        let s = with_phase("{ range = [-90.0, 90.0], per_leg = true }").unwrap();
        let mc = s.montecarlo.clone().unwrap();
        assert_eq!(mc.dims(), 6 * 6 + 2 + 6);
        let d = first_column(&mc, "disturbance.phase_deg");
        assert_eq!(mc.columns()[d + 5], "disturbance.phase_deg[6]");
        let (inst, v) = mc.instance(&mc.sampler(4).unwrap(), &s.nominal_instance(), 1);
        for l in 0..6 {
            assert_eq!(inst.legs[l].disturbance_phase_rad, v[d + l].to_radians());
        }
        assert_ne!(
            inst.legs[0].disturbance_phase_rad,
            inst.legs[5].disturbance_phase_rad
        );
        // any real phase, even from an untruncated normal
        let s = with_phase("{ normal = [0.0, 400.0] }").unwrap();
        let mc = s.montecarlo.clone().unwrap();
        assert_eq!(mc.dims(), 6 * 6 + 2 + 1);
        let (inst, _) = mc.instance(&mc.sampler(4).unwrap(), &s.nominal_instance(), 2);
        assert!(inst
            .legs
            .iter()
            .all(|l| l.disturbance_phase_rad == inst.legs[0].disturbance_phase_rad));
    }

    #[test]
    fn pairs_legs_and_percents_are_refused_where_they_make_no_sense() {
        let m = names_field(
            with_phase("{ range = [0.0, 360.0], per_pair = true, per_leg = true }"),
            "uncertainty.disturbance.phase_deg",
        );
        assert!(m.contains("both `per_leg = true` and `per_pair = true`"), "{m}");
        let m = names_field(
            with_phase("{ percent = 10 }"),
            "uncertainty.disturbance.phase_deg.percent",
        );
        assert!(m.contains("range = [0, 360]"), "{m}");
        let m = names_field(
            with(
                "amplitude_n = { log_uniform = [0.5, 4.0], per_leg = true }",
                "amplitude_n = { log_uniform = [0.5, 4.0], per_pair = true }",
            ),
            "uncertainty.disturbance.amplitude_n",
        );
        assert!(m.contains("cannot be drawn per mirror pair"), "{m}");
        names_field(
            with_friction(true, "coulomb_n = { range = [4.0, 6.0], per_pair = true }"),
            "uncertainty.friction.coulomb_n",
        );
    }

    #[test]
    fn a_study_without_paired_draws_writes_its_parameters_as_before() {
        let s = Study::parse(ROBUST, Path::new("studies/robustness.toml")).unwrap();
        let v = serde_json::to_value(&s.montecarlo.unwrap().params[0]).unwrap();
        assert_eq!(v["per_leg"], true);
        assert!(
            v.get("per_pair").is_none() && v["raw"].get("per_pair").is_none(),
            "{v}"
        );
        let s = with_phase("{ range = [0.0, 360.0], per_pair = true }").unwrap();
        let mc = s.montecarlo.unwrap();
        let p = mc
            .params
            .iter()
            .find(|p| p.name == "disturbance.phase_deg")
            .unwrap();
        let v = serde_json::to_value(p).unwrap();
        assert_eq!(
            (&v["per_leg"], &v["per_pair"], &v["raw"]["per_pair"]),
            (&false.into(), &true.into(), &true.into())
        );
    }
}
