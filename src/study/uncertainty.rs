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
//! metric = "focus_yield"
//! below = 0.99
//!
//! [uncertainty.actuator]
//! mass_kg = { percent = 10, per_leg = true }           # nominal ± 10 %, uniform
//! damping_n_s_per_m = { range = [1300, 1700] }         # uniform, one value for all six legs
//! [uncertainty.payload]
//! mass_kg = { normal = [3.0, 0.3], truncate = [2.0, 4.5] }
//! [uncertainty.disturbance]
//! amplitude_n = { log_uniform = [0.5, 3.0], per_leg = true }
//! ```
//!
//! Each uncertain parameter takes one dimension of the sampler's unit hypercube, or
//! six with `per_leg = true`; instance i's values are the distributions' quantiles at
//! the sampler's point i, a pure function of (seed, i) — and of N for the Latin
//! hypercube — so every shard and backend draws the same platforms. The controllers
//! always keep the nominal values of the study's `[actuator]` and `[payload]`.

use crate::kernel::InstanceSpec;
use crate::model::controller::Law;
use crate::study::sampling::{Distribution, Sampler, SamplerKind};
use crate::study::FieldProblem;
use crate::study::RawControllers;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One uncertain parameter as written in the study file.
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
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
}

/// `section → parameter → distribution`.
pub type RawUncertainty = BTreeMap<String, BTreeMap<String, RawUncertain>>;

/// A failure criterion on one metric.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    pub name: String,
    /// A metric of `instances.csv` (see [`crate::analysis::montecarlo::METRICS`]).
    pub metric: String,
    /// Fails when the metric is above this.
    pub above: Option<f64>,
    /// Fails when the metric is below this.
    pub below: Option<f64>,
}

impl Spec {
    /// Whether `value` fails the spec; a non-finite value fails.
    pub fn fails(&self, value: f64) -> bool {
        !value.is_finite() || self.above.is_some_and(|a| value > a) || self.below.is_some_and(|b| value < b)
    }
}

/// Early stopping: stop once the 95 % interval of a metric's mean is narrow enough.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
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

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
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

/// The parameters a study may make uncertain, one variant each: where it lives in the
/// study file, whether it may differ per leg, what values are physical, its nominal
/// value, how a drawn value enters an instance. Matches on it have no catch-all arm,
/// so a new parameter is refused by the compiler until every one of those says how to
/// handle it (the bound's box in [`crate::analysis::bound`] too).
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
    SensorNoise,
}

impl UncertainParam {
    pub const ALL: [UncertainParam; 9] = [
        UncertainParam::ActuatorMass,
        UncertainParam::ActuatorDamping,
        UncertainParam::ActuatorStiffness,
        UncertainParam::ActuatorForceMax,
        UncertainParam::ActuatorPowerMax,
        UncertainParam::PayloadMass,
        UncertainParam::DisturbanceAmplitude,
        UncertainParam::DisturbanceFrequency,
        UncertainParam::SensorNoise,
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
            SensorNoise => ("sensor", "noise_counts"),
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
            DisturbanceAmplitude | DisturbanceFrequency => true,
            PayloadMass | SensorNoise => false,
        }
    }

    /// Values must be > 0 (`true`) or may be 0 (`false`; never negative).
    pub fn strictly_positive(self) -> bool {
        use UncertainParam::*;
        match self {
            ActuatorMass | ActuatorDamping | ActuatorForceMax | ActuatorPowerMax => true,
            ActuatorStiffness | PayloadMass | DisturbanceAmplitude | DisturbanceFrequency | SensorNoise => {
                false
            }
        }
    }

    /// The study's nominal value of the parameter.
    pub fn nominal(self, raw: &crate::study::RawStudy) -> f64 {
        use UncertainParam::*;
        match self {
            ActuatorMass => raw.actuator.mass_kg,
            ActuatorDamping => raw.actuator.damping_n_s_per_m,
            ActuatorStiffness => raw.actuator.stiffness_n_per_m,
            ActuatorForceMax => raw.actuator.force_max_n,
            ActuatorPowerMax => raw.actuator.power_max_w,
            PayloadMass => raw.payload.mass_kg,
            DisturbanceAmplitude => raw.disturbance.amplitude_n,
            DisturbanceFrequency => raw.disturbance.frequency_hz,
            SensorNoise => raw.sensor.noise_counts,
        }
    }

    /// Puts the drawn value `v` into `instance`: into leg `leg` only, or into every leg
    /// (and the platform) when `leg` is `None`.
    pub fn apply(self, instance: &mut InstanceSpec, leg: Option<usize>, v: f64) {
        use UncertainParam::*;
        let legs = match leg {
            Some(l) => l..l + 1,
            None => 0..6,
        };
        for l in legs {
            let lg = &mut instance.legs[l];
            match self {
                ActuatorMass => lg.actuator.m = v,
                ActuatorDamping => lg.actuator.b = v,
                ActuatorStiffness => lg.actuator.k = v,
                ActuatorForceMax => lg.actuator.f_max = v,
                ActuatorPowerMax => lg.power_max_w = v,
                DisturbanceAmplitude => lg.disturbance_amplitude_n = v,
                DisturbanceFrequency => lg.disturbance_omega_rad_s = 2.0 * std::f64::consts::PI * v,
                PayloadMass | SensorNoise => {}
            }
        }
        match self {
            PayloadMass => instance.payload_kg = v,
            SensorNoise => instance.noise_counts = v,
            ActuatorMass | ActuatorDamping | ActuatorStiffness | ActuatorForceMax | ActuatorPowerMax => {}
            DisturbanceAmplitude | DisturbanceFrequency => {}
        }
    }
}

/// One validated uncertain parameter.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Uncertain {
    /// Which parameter.
    #[serde(skip)]
    pub param: UncertainParam,
    /// Dotted name, e.g. `actuator.mass_kg`.
    pub name: String,
    pub distribution: Distribution,
    pub per_leg: bool,
    /// The study's nominal value.
    pub nominal: f64,
    /// What the file said, for the report.
    pub raw: RawUncertain,
}

impl Uncertain {
    /// Names of the sampled columns: `name` or `name[leg]` for legs 1–6.
    pub fn columns(&self) -> Vec<String> {
        if self.per_leg {
            (1..=6).map(|l| format!("{}[{l}]", self.name)).collect()
        } else {
            vec![self.name.clone()]
        }
    }
}

/// The most instances a study may draw: the random-number key of an instance is its
/// 32-bit index.
pub const MAX_INSTANCES: u64 = u32::MAX as u64;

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
}

/// Validates `[montecarlo]` and `[uncertainty]`; `nominal(section, key)` gives the
/// study's value. Problems are pushed to `problems`.
pub fn validate(
    mc: Option<&RawMonteCarlo>,
    unc: &RawUncertainty,
    nominal: impl Fn(UncertainParam) -> f64,
    metric_names: &[&str],
    controller_names: &[&str],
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
                Distribution::Uniform {
                    lo: nom * (1.0 - pc / 100.0),
                    hi: nom * (1.0 + pc / 100.0),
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
            let unphysical = if p.strictly_positive() {
                lo <= 0.0
            } else {
                lo < 0.0
            };
            if unphysical {
                let what = if p.strictly_positive() {
                    "≤ 0"
                } else {
                    "negative"
                };
                let fix = if raw.normal.is_some() {
                    format!(
                        "add `truncate = [lo, hi]` with lo {} 0",
                        if p.strictly_positive() { ">" } else { "≥" }
                    )
                } else {
                    "narrow the distribution so that every value is physical".to_string()
                };
                fail(
                    field,
                    format!("can draw {what} values (lowest {lo}), which is not physical"),
                    &fix,
                );
                continue;
            }
            params.push(Uncertain {
                param: p,
                name: p.name(),
                distribution: dist,
                per_leg: raw.per_leg,
                nominal: nom,
                raw: raw.clone(),
            });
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
    for (n, s) in mc.spec.iter().enumerate() {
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
        if !metric_names.contains(&s.metric.as_str()) {
            fail(
                format!("{field}.metric"),
                format!("`{}` is not a metric", s.metric),
                &format!("use one of: {}", metric_names.join(", ")),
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
        if !metric_names.contains(&t.metric.as_str()) {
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

/// Metrics that are fractions in [0, 1]: a spec's threshold on them must be one too.
pub const FRACTION_METRICS: &[&str] = &["focus_yield", "saturated_fraction"];

impl MonteCarlo {
    /// Dimensions of the sampler's hypercube.
    pub fn dims(&self) -> usize {
        self.params.iter().map(|p| if p.per_leg { 6 } else { 1 }).sum()
    }

    /// Column names of the sampled values, in sampler-dimension order.
    pub fn columns(&self) -> Vec<String> {
        self.params.iter().flat_map(|p| p.columns()).collect()
    }

    /// The sampler for `n` instances in all.
    pub fn sampler(&self, n: u64) -> Result<Sampler, crate::study::sampling::SamplingError> {
        Sampler::new(self.sampler, self.seed, self.dims().max(1), n)
    }

    /// Instance `i`: the nominal instance with the sampled values put in, and the
    /// sampled values in column order.
    pub fn instance(&self, sampler: &Sampler, nominal: &InstanceSpec, i: u64) -> (InstanceSpec, Vec<f64>) {
        let u = sampler.point(i);
        let mut inst = InstanceSpec {
            index: i as u32,
            ..*nominal
        };
        let mut values = Vec::with_capacity(self.dims());
        let mut d = 0;
        for p in &self.params {
            let legs = if p.per_leg { 6 } else { 1 };
            for l in 0..legs {
                let v = p.distribution.quantile(u[d]);
                d += 1;
                values.push(v);
                p.param.apply(&mut inst, p.per_leg.then_some(l), v);
            }
        }
        (inst, values)
    }
}

/// One axis of a gain sweep as written: a list of values, or `{ from, to, steps }`
/// (linear, or logarithmic with `log = true`).
#[derive(Clone, Debug, Serialize, PartialEq)]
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
#[derive(Clone, Debug, PartialEq, Serialize)]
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
        let m = with("instances = 15000", "instances = 0").unwrap_err();
        assert!(m.contains("field `montecarlo.instances`: 0 instances"), "{m}");
        let m = with("instances = 15000", "instances = 5000000000").unwrap_err();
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
        let m = with("metric = \"focus_yield\"", "metric = \"focus\"").unwrap_err();
        assert!(
            m.contains("field `montecarlo.spec[0].metric`: `focus` is not a metric"),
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
        let text = ROBUST.replacen("instances = 15000", "instances = 4000000000", 1)
            + "\n[trajectory]\nhold_end_s = 2000.0\n";
        let m = names_field(
            Study::parse(&text, Path::new("studies/bad.toml")).map_err(|e| e.to_string()),
            "montecarlo.instances",
        );
        assert!(m.contains("instance-steps"), "{m}");
        // a sweep's points count: 10,000 points × 10^6 instances × 18,001 steps
        let text = ROBUST
            .replacen("instances = 15000", "instances = 1000000", 1)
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
}
