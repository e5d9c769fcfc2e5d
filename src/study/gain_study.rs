//! The gain-study sections of a study file — `[switching_gain]`, `[chattering]` and
//! `[gain_margin]` — as written (`Raw*`) and validated ([`GainStudy`]). The runner and
//! its statistics are in `crate::analysis::gain_study`.

use crate::model::controller::Switching;
use crate::study::uncertainty::{axis_values, RawSweepAxis};
use crate::study::FieldProblem;
use serde::{Deserialize, Serialize};

/// The margin ε (N) of the reaching condition F η > |p̃| + ε when a study gives none.
pub const DEFAULT_EPSILON_N: f64 = 0.5;

fn both() -> Vec<Switching> {
    vec![Switching::Tanh, Switching::Sign]
}
fn half_newton() -> f64 {
    DEFAULT_EPSILON_N
}
fn one_percent() -> f64 {
    0.01
}

/// `[switching_gain]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSwitchingGain {
    /// η as multiples of the continuous-time η_min.
    pub eta_over_eta_min: RawSweepAxis,
    #[serde(default = "both")]
    pub switching: Vec<Switching>,
    /// Margin ε of the reaching condition (N).
    #[serde(default = "half_newton")]
    pub epsilon_n: f64,
    /// Every leg starts this much faster than its set-point (mm/s): the reaching phase.
    pub initial_velocity_error_mm_s: f64,
}

/// `[chattering]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawChattering {
    pub eta: RawSweepAxis,
    pub phi_mm_s: RawSweepAxis,
    #[serde(default = "both")]
    pub switching: Vec<Switching>,
    #[serde(default)]
    pub initial_velocity_error_mm_s: f64,
}

/// `[gain_margin]` as written.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawGainMargin {
    /// Multiples of the study's gains, on both axes of both controllers.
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

/// A validated gain study.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GainStudy {
    SwitchingGain {
        ratios: Vec<f64>,
        switching: Vec<Switching>,
        epsilon_n: f64,
        initial_velocity_error_m_s: f64,
    },
    Chattering {
        etas: Vec<f64>,
        phis_m_s: Vec<f64>,
        switching: Vec<Switching>,
        initial_velocity_error_m_s: f64,
    },
    GainMargin {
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

/// Validates the gain-study sections of a study; `specs` are the `[[montecarlo.spec]]`
/// names (`None`: no `[montecarlo]`).
pub fn validate(
    sg: Option<&RawSwitchingGain>,
    ch: Option<&RawChattering>,
    gm: Option<&RawGainMargin>,
    specs: Option<&[String]>,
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
        return Some(GainStudy::SwitchingGain {
            ratios: ratios?,
            switching,
            epsilon_n: r.epsilon_n,
            initial_velocity_error_m_s: v,
        });
    }
    if let Some(r) = ch {
        let etas = positive_axis("chattering.eta", &r.eta, problems);
        let phis = positive_axis("chattering.phi_mm_s", &r.phi_mm_s, problems);
        let switching = switching_list("chattering.switching", &r.switching, problems);
        let v = v0(
            "chattering.initial_velocity_error_mm_s",
            r.initial_velocity_error_mm_s,
            problems,
        );
        return Some(GainStudy::Chattering {
            etas: etas?,
            phis_m_s: phis?.iter().map(|p| p * 1e-3).collect(),
            switching,
            initial_velocity_error_m_s: v,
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
        scales: scales?,
        spec: spec?,
        spec_name: r.failure_spec.clone(),
        threshold: r.failure_threshold,
        saturated_steps_fraction: r.saturated_steps_fraction,
    })
}

impl GainStudy {
    /// How many grid points the study runs (an upper bound for the chattering grid,
    /// which adds the study's own gains per switching function): what validation
    /// checks against [`crate::study::uncertainty::MAX_SWEEP_POINTS`].
    pub fn grid_points(&self) -> u64 {
        let n = |v: usize| v as u64;
        match self {
            GainStudy::SwitchingGain {
                ratios, switching, ..
            } => n(ratios.len()).saturating_mul(n(switching.len())),
            GainStudy::Chattering {
                etas,
                phis_m_s,
                switching,
                ..
            } => n(etas.len())
                .saturating_mul(n(phis_m_s.len()))
                .saturating_add(1)
                .saturating_mul(n(switching.len())),
            GainStudy::GainMargin { scales, .. } => {
                n(scales.len()).saturating_mul(n(scales.len())).saturating_mul(2)
            }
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
