//! The gain-study sections of a study file — `[switching_gain]`, `[chattering]` and
//! `[gain_margin]` — as written (`Raw*`) and validated ([`GainStudy`]). The runner and
//! its statistics are in `crate::analysis::gain_study`.
//!
//! Each names the controllers it studies by their `[controllers.<name>]`:
//!
//! - `[switching_gain]` and `[chattering]` study one first-order SMC, `controller`
//!   (default: the study's only controller of law `smc`);
//! - `[chattering.super_twisting]` adds a grid over a super-twisting controller's
//!   `k1_per_sqrt_m_s` × `k2_per_s` (its `controller`, default: the study's only
//!   super-twisting controller);
//! - every other controller of a switching-gain or chattering study runs too, at its
//!   own gains, as a reference point;
//! - `[gain_margin]` scales the two loop gains ([`margin_axes`]) of every controller
//!   of the study.

pub use crate::kernel::StartSign;
use crate::model::controller::{Law, Switching};
use crate::study::controllers::NamedController;
use crate::study::uncertainty::{axis_values, RawSweepAxis};
use crate::study::FieldProblem;
use serde::{Deserialize, Serialize};

/// The margin ε (N) of the reaching condition F η > |p̃| + ε when a study gives none.
pub const DEFAULT_EPSILON_N: f64 = 0.5;

/// The side of the sliding surface a switching-gain study's legs start on when the
/// study does not say: both sides, three legs on each in every instance.
pub const DEFAULT_START_SIGN: StartSign = StartSign::Alternate;

/// The probability per run with which the sensor's noise may exceed the switching-gain
/// bound's allowance for it (`switching_gain.noise_probability`) when the study does
/// not say.
pub const DEFAULT_NOISE_PROBABILITY: f64 = 0.01;

fn both() -> Vec<Switching> {
    vec![Switching::Tanh, Switching::Sign]
}
fn half_newton() -> f64 {
    DEFAULT_EPSILON_N
}
fn one_percent() -> f64 {
    0.01
}

/// The largest `switching_gain.initial_offset_stroke_fraction`: a start is a small
/// error a previous move left, not a second path (a tenth of the stroke).
pub const MAX_START_OFFSET_STROKE_FRACTION: f64 = 0.1;

/// `[switching_gain]` as written.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawSwitchingGain {
    /// The SMC studied (a `[controllers.<name>]` of law `smc`); default: the only one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// η as multiples of the continuous-time η_min.
    pub eta_over_eta_min: RawSweepAxis,
    #[serde(default = "both")]
    pub switching: Vec<Switching>,
    /// Margin ε of the reaching condition (N).
    #[serde(default = "half_newton")]
    pub epsilon_n: f64,
    /// Every leg starts at least this much faster or slower than its set-point (mm/s,
    /// a magnitude): the reaching phase. The study raises it, for every run, above
    /// every point's band, so that each run starts outside its band.
    pub initial_velocity_error_mm_s: f64,
    /// Which side of the sliding surface each leg starts on: `"alternate"` (default:
    /// leg i of instance k on side (−1)^(k+i)), `"random"` (drawn per leg from the
    /// seed), `"positive"` or `"negative"` (every leg on that side).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_sign: Option<StartSign>,
    /// The largest position offset from its first set-point a leg starts at, as a
    /// fraction of the leg's stroke (default 0: every leg starts on its set-point).
    /// Leg i of instance k starts σ u E₀ off (E₀ this fraction of the stroke, σ its
    /// `start_sign` side, u uniform in [0, 1] from the seed), so its |s(0)| is the
    /// velocity start plus λ_P u E₀; the bound's reaching allowance covers the whole set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_offset_stroke_fraction: Option<f64>,
    /// The probability per run with which the sensor's noise may exceed the bound's
    /// allowance for it (default 0.01).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_probability: Option<f64>,
}

/// `[chattering]` as written.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawChattering {
    /// The SMC studied (a `[controllers.<name>]` of law `smc`); default: the only one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    pub eta: RawSweepAxis,
    pub phi_mm_s: RawSweepAxis,
    #[serde(default = "both")]
    pub switching: Vec<Switching>,
    #[serde(default)]
    pub initial_velocity_error_mm_s: f64,
    /// A grid over a super-twisting controller's two gains, beside the SMC's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub super_twisting: Option<RawSuperTwistingGrid>,
}

/// `[chattering.super_twisting]` as written.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawSuperTwistingGrid {
    /// The super-twisting controller (law `super_twisting`); default: the only one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<String>,
    /// Gain of |s|^½ sgn(s), duty per √(m/s).
    pub k1_per_sqrt_m_s: RawSweepAxis,
    /// Gain of the integrated sgn(s), duty per second.
    pub k2_per_s: RawSweepAxis,
}

/// `[gain_margin]` as written.
#[derive(Clone, Debug, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawGainMargin {
    /// Multiples of the study's gains, on both axes of every controller.
    pub scale: RawSweepAxis,
    /// The `[[montecarlo.spec]]` whose failure (or a divergence) counts.
    pub failure_spec: String,
    /// The failure probability the margins are measured against.
    pub failure_threshold: f64,
    /// An instance saturates when its most saturated leg is saturated on more than
    /// this fraction of the control steps.
    #[serde(default = "one_percent")]
    pub saturated_steps_fraction: f64,
}

/// A validated `[chattering.super_twisting]`: the controller and its gain grid.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SuperTwistingGrid {
    /// The super-twisting controller's name.
    pub controller: String,
    pub k1s: Vec<f64>,
    pub k2s: Vec<f64>,
}

/// A validated gain study. Controllers are named as in [`crate::study::Study::controllers`].
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GainStudy {
    SwitchingGain {
        /// The SMC whose η is swept.
        controller: String,
        ratios: Vec<f64>,
        switching: Vec<Switching>,
        epsilon_n: f64,
        initial_velocity_error_m_s: f64,
        /// The side of the surface each leg starts on.
        start_sign: StartSign,
        /// The largest start offset as a fraction of the stroke (0: none;
        /// [`crate::study::Study::start_offset_m`]).
        initial_offset_stroke_fraction: f64,
        /// The probability per run of noise beyond the bound's allowance.
        noise_probability: f64,
        /// The study's other controllers, run at their own gains.
        references: Vec<String>,
    },
    Chattering {
        /// The SMC whose η and φ are swept.
        controller: String,
        etas: Vec<f64>,
        phis_m_s: Vec<f64>,
        switching: Vec<Switching>,
        initial_velocity_error_m_s: f64,
        #[serde(skip_serializing_if = "Option::is_none")]
        super_twisting: Option<SuperTwistingGrid>,
        /// The study's other controllers, run at their own gains.
        references: Vec<String>,
    },
    GainMargin {
        /// Every controller of the study, in study order; each has its
        /// [`crate::study::controllers::margin_axes`] scaled.
        controllers: Vec<String>,
        scales: Vec<f64>,
        /// Index into the `[montecarlo]` specs.
        spec: usize,
        spec_name: String,
        threshold: f64,
        saturated_steps_fraction: f64,
    },
}

fn problem(problems: &mut Vec<FieldProblem>, field: &str, reason: String, fix: &str) {
    problems.push(FieldProblem {
        field: field.into(),
        reason,
        fix: fix.into(),
    });
}

fn positive_axis(field: &str, axis: &RawSweepAxis, problems: &mut Vec<FieldProblem>) -> Option<Vec<f64>> {
    let v = axis_values(field, axis, problems)?;
    if v.iter().any(|x| *x <= 0.0) {
        problem(
            problems,
            field,
            format!("{v:?} has a value ≤ 0"),
            "give positive values (the axes are logarithmic)",
        );
        return None;
    }
    Some(v)
}

fn switching_list(field: &str, s: &[Switching], problems: &mut Vec<FieldProblem>) -> Vec<Switching> {
    if s.is_empty() {
        problem(problems, field, "is empty".into(), "e.g. [\"tanh\", \"sign\"]");
    }
    let out = s.to_vec();
    if out.iter().enumerate().any(|(i, x)| out[..i].contains(x)) {
        problem(
            problems,
            field,
            format!("{out:?} names a switching function twice"),
            "list each once, e.g. [\"tanh\", \"sign\"]",
        );
    }
    out
}

/// The controller a gain study names in `field` (`name`), which must be of `law`;
/// without a name, the study's only controller of `law`. `written` are the names of
/// every `[controllers.<name>]` as written: one that failed its own validation is
/// reported there, not again here.
fn resolve(
    field: &str,
    name: Option<&str>,
    law: Law,
    controllers: &[NamedController],
    written: &[&str],
    problems: &mut Vec<FieldProblem>,
) -> Option<String> {
    let listing = || {
        if controllers.is_empty() {
            "none".to_string()
        } else {
            controllers
                .iter()
                .map(|c| format!("{} ({})", c.name, c.law.name()))
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    match name {
        Some(n) => match controllers.iter().find(|c| c.name == n) {
            Some(c) if c.law == law => Some(n.to_string()),
            Some(c) => {
                problem(
                    problems,
                    field,
                    format!("`{n}` is a {} controller, not {}", c.law.name(), law.name()),
                    &format!(
                        "name a controller of law {}; the study's controllers: {}",
                        law.name(),
                        listing()
                    ),
                );
                None
            }
            None if written.contains(&n) => None,
            None => {
                problem(
                    problems,
                    field,
                    format!("`{n}` is not a controller of this study"),
                    &format!("name one of the study's controllers: {}", listing()),
                );
                None
            }
        },
        None => {
            let of: Vec<&NamedController> = controllers.iter().filter(|c| c.law == law).collect();
            match of.as_slice() {
                [one] => Some(one.name.clone()),
                _ if written.len() > controllers.len() => None,
                [] => {
                    problem(
                        problems,
                        field,
                        format!("is not given, and the study has no {} controller", law.name()),
                        &format!(
                            "add a [controllers.<name>] with law = \"{}\" (the study's controllers: {})",
                            law.name(),
                            listing()
                        ),
                    );
                    None
                }
                many => {
                    problem(
                        problems,
                        field,
                        format!(
                            "is not given, and the study has {} {} controllers",
                            many.len(),
                            law.name()
                        ),
                        &format!(
                            "say which, e.g. controller = \"{}\" (the study's controllers: {})",
                            many[0].name,
                            listing()
                        ),
                    );
                    None
                }
            }
        }
    }
}

/// The study's controllers other than `studied`, in study order: a gain study's
/// reference points.
fn others(controllers: &[NamedController], studied: &[&str]) -> Vec<String> {
    controllers
        .iter()
        .filter(|c| !studied.contains(&c.name.as_str()))
        .map(|c| c.name.clone())
        .collect()
}

/// Validates the gain-study sections of a study; `specs` are the `[[montecarlo.spec]]`
/// names (`None`: no `[montecarlo]`), `controllers` the study's validated controllers
/// and `written` the names of every `[controllers.<name>]` as written.
pub fn validate(
    sg: Option<&RawSwitchingGain>,
    ch: Option<&RawChattering>,
    gm: Option<&RawGainMargin>,
    specs: Option<&[String]>,
    controllers: &[NamedController],
    written: &[&str],
    problems: &mut Vec<FieldProblem>,
) -> Option<GainStudy> {
    let given = [sg.is_some(), ch.is_some(), gm.is_some()]
        .iter()
        .filter(|b| **b)
        .count();
    if given == 0 {
        return None;
    }
    if given > 1 {
        problem(
            problems,
            "switching_gain / chattering / gain_margin",
            "a study has at most one gain study".into(),
            "split them into separate study files",
        );
        return None;
    }
    let Some(specs) = specs else {
        problem(
            problems,
            "montecarlo",
            "a gain study needs a [montecarlo] table".into(),
            "add [montecarlo] with instances (per point), sampler and seed",
        );
        return None;
    };
    let v0 = |field: &str, v: f64, problems: &mut Vec<FieldProblem>| {
        if !v.is_finite() || v.abs() > 1000.0 {
            problem(
                problems,
                field,
                format!("{v} mm/s"),
                "give a finite speed within ±1000 mm/s (the actuators' no-load speed is ~100 mm/s)",
            );
        }
        v * 1e-3
    };
    if let Some(r) = sg {
        let controller = resolve(
            "switching_gain.controller",
            r.controller.as_deref(),
            Law::Smc,
            controllers,
            written,
            problems,
        );
        let ratios = positive_axis("switching_gain.eta_over_eta_min", &r.eta_over_eta_min, problems);
        let switching = switching_list("switching_gain.switching", &r.switching, problems);
        if !(r.epsilon_n.is_finite() && r.epsilon_n > 0.0) {
            problem(
                problems,
                "switching_gain.epsilon_n",
                format!("{} N", r.epsilon_n),
                "give a positive margin in N, e.g. 0.5",
            );
        }
        let v = v0(
            "switching_gain.initial_velocity_error_mm_s",
            r.initial_velocity_error_mm_s,
            problems,
        );
        if r.initial_velocity_error_mm_s < 0.0 {
            problem(
                problems,
                "switching_gain.initial_velocity_error_mm_s",
                format!("{} mm/s is negative", r.initial_velocity_error_mm_s),
                "give the start's magnitude |s(0)| in mm/s, e.g. 20; the side each leg starts on is switching_gain.start_sign (\"negative\", \"positive\", \"alternate\" or \"random\")",
            );
        }
        let offset_fraction = r.initial_offset_stroke_fraction.unwrap_or(0.0);
        if !(offset_fraction.is_finite()
            && (0.0..=MAX_START_OFFSET_STROKE_FRACTION).contains(&offset_fraction))
        {
            problem(
                problems,
                "switching_gain.initial_offset_stroke_fraction",
                format!("{offset_fraction}"),
                &format!("give the largest start offset as a fraction of the stroke, from 0 (every leg on its set-point) to {MAX_START_OFFSET_STROKE_FRACTION}, e.g. 0.005 for 1 mm of a 203 mm stroke"),
            );
        }
        let noise_probability = r.noise_probability.unwrap_or(DEFAULT_NOISE_PROBABILITY);
        if !(noise_probability > 0.0 && noise_probability < 1.0) {
            problem(
                problems,
                "switching_gain.noise_probability",
                format!("{noise_probability}"),
                "give the probability per run, between 0 and 1 exclusive, e.g. 0.01",
            );
        }
        let controller = controller?;
        return Some(GainStudy::SwitchingGain {
            references: others(controllers, &[&controller]),
            controller,
            ratios: ratios?,
            switching,
            epsilon_n: r.epsilon_n,
            initial_velocity_error_m_s: v,
            start_sign: r.start_sign.unwrap_or(DEFAULT_START_SIGN),
            initial_offset_stroke_fraction: offset_fraction,
            noise_probability,
        });
    }
    if let Some(r) = ch {
        let controller = resolve(
            "chattering.controller",
            r.controller.as_deref(),
            Law::Smc,
            controllers,
            written,
            problems,
        );
        let etas = positive_axis("chattering.eta", &r.eta, problems);
        let phis = positive_axis("chattering.phi_mm_s", &r.phi_mm_s, problems);
        let switching = switching_list("chattering.switching", &r.switching, problems);
        let v = v0(
            "chattering.initial_velocity_error_mm_s",
            r.initial_velocity_error_mm_s,
            problems,
        );
        let stw = match &r.super_twisting {
            None => Ok(None),
            Some(g) => {
                let c = resolve(
                    "chattering.super_twisting.controller",
                    g.controller.as_deref(),
                    Law::SuperTwisting,
                    controllers,
                    written,
                    problems,
                );
                let k1s = positive_axis(
                    "chattering.super_twisting.k1_per_sqrt_m_s",
                    &g.k1_per_sqrt_m_s,
                    problems,
                );
                let k2s = positive_axis("chattering.super_twisting.k2_per_s", &g.k2_per_s, problems);
                match (c, k1s, k2s) {
                    (Some(controller), Some(k1s), Some(k2s)) => {
                        Ok(Some(SuperTwistingGrid { controller, k1s, k2s }))
                    }
                    _ => Err(()),
                }
            }
        };
        let (controller, super_twisting) = (controller?, stw.ok()?);
        let mut studied = vec![controller.as_str()];
        studied.extend(super_twisting.as_ref().map(|g| g.controller.as_str()));
        return Some(GainStudy::Chattering {
            references: others(controllers, &studied),
            controller,
            etas: etas?,
            phis_m_s: phis?.iter().map(|p| p * 1e-3).collect(),
            switching,
            initial_velocity_error_m_s: v,
            super_twisting,
        });
    }
    let r = gm?;
    let scales = positive_axis("gain_margin.scale", &r.scale, problems);
    let spec = specs.iter().position(|s| *s == r.failure_spec);
    if spec.is_none() {
        problem(
            problems,
            "gain_margin.failure_spec",
            format!("`{}` is not a [[montecarlo.spec]] of this study", r.failure_spec),
            &format!("use one of: {}", specs.join(", ")),
        );
    }
    if !(r.failure_threshold > 0.0 && r.failure_threshold < 1.0) {
        problem(
            problems,
            "gain_margin.failure_threshold",
            format!("{}", r.failure_threshold),
            "give a probability between 0 and 1, e.g. 0.05",
        );
    }
    if !(r.saturated_steps_fraction >= 0.0 && r.saturated_steps_fraction < 1.0) {
        problem(
            problems,
            "gain_margin.saturated_steps_fraction",
            format!("{}", r.saturated_steps_fraction),
            "give a fraction in [0, 1), e.g. 0.01",
        );
    }
    Some(GainStudy::GainMargin {
        controllers: controllers.iter().map(|c| c.name.clone()).collect(),
        scales: scales?,
        spec: spec?,
        spec_name: r.failure_spec.clone(),
        threshold: r.failure_threshold,
        saturated_steps_fraction: r.saturated_steps_fraction,
    })
}

impl GainStudy {
    /// How many points the study runs (an upper bound for the chattering grids, which
    /// add the study's own gains when they are off the grid), reference points
    /// included: what validation checks against
    /// [`crate::study::uncertainty::MAX_SWEEP_POINTS`].
    pub fn grid_points(&self) -> u64 {
        let n = |v: usize| v as u64;
        match self {
            GainStudy::SwitchingGain {
                ratios,
                switching,
                references,
                ..
            } => n(ratios.len())
                .saturating_mul(n(switching.len()))
                .saturating_add(n(references.len())),
            GainStudy::Chattering {
                etas,
                phis_m_s,
                switching,
                super_twisting,
                references,
                ..
            } => n(etas.len())
                .saturating_mul(n(phis_m_s.len()))
                .saturating_add(1)
                .saturating_mul(n(switching.len()))
                .saturating_add(super_twisting.as_ref().map_or(0, |g| {
                    n(g.k1s.len()).saturating_mul(n(g.k2s.len())).saturating_add(1)
                }))
                .saturating_add(n(references.len())),
            GainStudy::GainMargin {
                scales, controllers, ..
            } => n(scales.len())
                .saturating_mul(n(scales.len()))
                .saturating_mul(n(controllers.len())),
        }
    }

    /// The study's kind, as in file and directory names.
    pub fn name(&self) -> &'static str {
        match self {
            GainStudy::SwitchingGain { .. } => "switching_gain",
            GainStudy::Chattering { .. } => "chattering",
            GainStudy::GainMargin { .. } => "gain_margin",
        }
    }
}
