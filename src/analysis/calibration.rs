//! How the paper study meets the paper: its headline figures and the qualitative facts
//! of its Section 4, side by side, and how sensitive each calibrated figure is.
//!
//! The paper states, besides its averages (PI 3.45 mm and SMC 0.78 mm of mean
//! accumulated error, 9.41 W and 9.62 W of power):
//!
//! - in the first 0.5 s, a constant set-point, and whenever no motion is asked for,
//!   the two controllers' accumulated errors are "practically the same";
//! - the PI's error reaches about +2 mm one way and −1.5 mm the other, because the
//!   platform's weight helps the legs shorten and impedes their extension. A leg that
//!   lags while it extends is short of its set-point, so the paper's error is read as
//!   set-point minus length, `l_d − l` (the opposite of this tool's `e = l − l_d`):
//!   its *upper* error is the largest shortfall, its *lower* the largest excess;
//! - the SMC keeps every leg within 0.5 mm while the set-points move.
//!
//! [`facts`] measures these on a run's time series; [`targets`] puts each beside the
//! paper with the tolerance it is judged by; [`sensitivities`] reruns the nominal
//! platform with each calibrated parameter, and each plant parameter the controllers
//! assume, moved by ±5 %, so that a reader sees how much a figure depends on a value
//! that was fitted rather than measured.

use crate::kernel::metrics::RunMetrics;
use crate::kernel::{self, Record, Trace};
use crate::model::controller::Law;
use crate::study::{PaperFigures, Study, StudyError};
use serde::Serialize;

/// A set-point counts as moving between two steps when some leg's set-point changes by
/// more than this (mm): far below one sensor count, far above rounding.
const MOVING_MM: f64 = 1e-9;

/// Relative tolerance within which a headline figure counts as reproduced.
pub const FIGURE_TOLERANCE: f64 = 0.10;

/// Relative tolerance of "practically the same" and "near +2 / −1.5 mm".
pub const QUALITATIVE_TOLERANCE: f64 = 0.25;

/// The paper's lower PI error (mm): "−1.5 mm the other" way.
pub const PAPER_PI_LOWER_MM: f64 = -1.5;

/// The relative step of the sensitivities.
pub const SENSITIVITY_STEP: f64 = 0.05;

/// What one run shows of the paper's qualitative facts (mm).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Facts {
    /// Mean accumulated error `Σ_i |e_i|` over the first hold (before the path moves).
    pub first_hold_mm: f64,
    /// Mean accumulated error over every step at which no set-point moves.
    pub holds_mm: f64,
    /// Mean accumulated error over the steps at which some set-point moves.
    pub moving_mm: f64,
    /// The largest `l_d − l` of any leg: the paper's upper error.
    pub upper_mm: f64,
    /// The smallest `l_d − l` of any leg: the paper's lower error.
    pub lower_mm: f64,
    /// The largest `|l − l_d|` while some set-point moves.
    pub peak_moving_mm: f64,
}

/// The facts of one run's time series (every control step recorded).
pub fn facts(trace: &Trace) -> Facts {
    let steps = &trace.steps;
    let moves =
        |a: usize, b: usize| (0..6).any(|i| (steps[a].l_d_mm[i] - steps[b].l_d_mm[i]).abs() > MOVING_MM);
    let mut first_moving = steps.len();
    let (mut hold_sum, mut hold_n, mut move_sum, mut move_n) = (0.0, 0usize, 0.0, 0usize);
    let (mut upper, mut lower, mut peak) = (f64::NEG_INFINITY, f64::INFINITY, 0.0f64);
    for k in 0..steps.len() {
        let moving = (k > 0 && moves(k, k - 1)) || (k + 1 < steps.len() && moves(k + 1, k));
        let st = &steps[k];
        if moving {
            first_moving = first_moving.min(k);
            move_sum += st.abs_error_sum_mm;
            move_n += 1;
        } else {
            hold_sum += st.abs_error_sum_mm;
            hold_n += 1;
        }
        for i in 0..6 {
            let shortfall = st.l_d_mm[i] - st.l_mm[i];
            upper = upper.max(shortfall);
            lower = lower.min(shortfall);
            if moving {
                peak = peak.max(shortfall.abs());
            }
        }
    }
    let first: Vec<f64> = steps[..first_moving].iter().map(|s| s.abs_error_sum_mm).collect();
    let mean = |s: f64, n: usize| if n > 0 { s / n as f64 } else { 0.0 };
    Facts {
        first_hold_mm: mean(first.iter().sum(), first.len()),
        holds_mm: mean(hold_sum, hold_n),
        moving_mm: mean(move_sum, move_n),
        upper_mm: upper,
        lower_mm: lower,
        peak_moving_mm: peak,
    }
}

/// One target of the paper beside what the model gives.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TargetCheck {
    /// What the paper says, in words.
    pub target: String,
    /// The paper's value.
    pub paper: String,
    /// The model's value.
    pub model: String,
    pub met: bool,
    /// The tolerance it is judged by.
    pub judged_by: String,
}

fn within(model: f64, paper: f64, tol: f64) -> bool {
    (model - paper).abs() <= tol * paper.abs()
}

/// "Practically the same": within [`QUALITATIVE_TOLERANCE`] of the larger, or closer
/// than `floor_mm` (one sensor count: below it the two cannot be told apart).
fn practically_same(a: f64, b: f64, floor_mm: f64) -> bool {
    (a - b).abs() <= QUALITATIVE_TOLERANCE * a.max(b) || (a - b).abs() < floor_mm
}

/// The paper's figures and facts beside the PI run's and the SMC run's. `count_mm` is
/// one sensor count: "practically the same" has the floor of one count per leg in the
/// six-leg sum, below which the sensor cannot tell the two apart.
pub fn targets(
    paper: &PaperFigures,
    pi: (&RunMetrics, &Facts),
    smc: (&RunMetrics, &Facts),
    count_mm: f64,
) -> Vec<TargetCheck> {
    let pct = |t: f64| format!("within {:.0} %", 100.0 * t);
    let fig = |target: &str, p: f64, m: f64, unit: &str| TargetCheck {
        target: target.into(),
        paper: format!("{p} {unit}"),
        model: format!("{m:.3} {unit}"),
        met: within(m, p, FIGURE_TOLERANCE),
        judged_by: pct(FIGURE_TOLERANCE),
    };
    let same = |target: &str, a: f64, b: f64| TargetCheck {
        target: target.into(),
        paper: "practically the same".into(),
        model: format!("PI {a:.3} mm, SMC {b:.3} mm"),
        met: practically_same(a, b, 6.0 * count_mm),
        judged_by: format!(
            "{} of the larger, or closer than one sensor count per leg ({:.3} mm in the sum)",
            pct(QUALITATIVE_TOLERANCE),
            6.0 * count_mm
        ),
    };
    let (pm, pf) = pi;
    let (sm, sf) = smc;
    vec![
        fig(
            "PI mean accumulated error",
            paper.pi_mean_abs_error_sum_mm,
            pm.mean_abs_error_sum_mm,
            "mm",
        ),
        fig(
            "SMC mean accumulated error",
            paper.smc_mean_abs_error_sum_mm,
            sm.mean_abs_error_sum_mm,
            "mm",
        ),
        fig("PI mean power", paper.pi_mean_power_w, pm.mean_power_w, "W"),
        fig("SMC mean power", paper.smc_mean_power_w, sm.mean_power_w, "W"),
        same(
            "Accumulated error over the first hold (constant set-point)",
            pf.first_hold_mm,
            sf.first_hold_mm,
        ),
        same(
            "Accumulated error over every hold (no motion asked for)",
            pf.holds_mm,
            sf.holds_mm,
        ),
        TargetCheck {
            target: "PI upper error (shortfall, set-point minus length) larger than its lower".into(),
            paper: "+2 mm against −1.5 mm".into(),
            model: format!("{:+.3} mm against {:+.3} mm", pf.upper_mm, pf.lower_mm),
            met: pf.upper_mm > -pf.lower_mm,
            judged_by: "upper > |lower|".into(),
        },
        TargetCheck {
            target: "PI upper error near +2 mm".into(),
            paper: format!("+{} mm", paper.pi_peak_leg_error_mm),
            model: format!("{:+.3} mm", pf.upper_mm),
            met: within(pf.upper_mm, paper.pi_peak_leg_error_mm, QUALITATIVE_TOLERANCE),
            judged_by: pct(QUALITATIVE_TOLERANCE),
        },
        TargetCheck {
            target: "PI lower error near −1.5 mm".into(),
            paper: "−1.5 mm".into(),
            model: format!("{:+.3} mm", pf.lower_mm),
            met: within(pf.lower_mm, PAPER_PI_LOWER_MM, QUALITATIVE_TOLERANCE),
            judged_by: pct(QUALITATIVE_TOLERANCE),
        },
        TargetCheck {
            target: "SMC within 0.5 mm on every leg while the set-points move".into(),
            paper: format!("< {} mm", paper.smc_peak_leg_error_mm),
            model: format!("{:.3} mm", sf.peak_moving_mm),
            met: sf.peak_moving_mm < paper.smc_peak_leg_error_mm,
            judged_by: "below".into(),
        },
    ]
}

/// The figures a sensitivity row reports, in this order.
pub const SENSITIVITY_FIGURES: [&str; 6] = [
    "PI mean error (mm)",
    "SMC mean error (mm)",
    "PI mean power (W)",
    "SMC mean power (W)",
    "PI upper error (mm)",
    "SMC peak error moving (mm)",
];

/// The sensitivity figures of one PI run and one SMC run.
fn figures_of(pi: (&RunMetrics, &Facts), smc: (&RunMetrics, &Facts)) -> [f64; 6] {
    [
        pi.0.mean_abs_error_sum_mm,
        smc.0.mean_abs_error_sum_mm,
        pi.0.mean_power_w,
        smc.0.mean_power_w,
        pi.1.upper_mm,
        smc.1.peak_moving_mm,
    ]
}

/// One parameter moved by ±[`SENSITIVITY_STEP`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sensitivity {
    /// Dotted field name (a calibrated field), or the plant parameter.
    pub parameter: String,
    /// `calibrated` (the study's value moved, for plant and controllers alike) or
    /// `plant only` (the true plant moved, the controllers' model left nominal).
    pub kind: String,
    /// [`SENSITIVITY_FIGURES`] at −5 % and at +5 %.
    pub minus: [f64; 6],
    pub plus: [f64; 6],
}

/// The nominal figures and their sensitivities.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sensitivities {
    pub step: f64,
    pub figures: Vec<String>,
    pub nominal: [f64; 6],
    pub rows: Vec<Sensitivity>,
}

/// The PI and SMC runs of `study` on the CPU in `f64`, with the true plant changed by
/// `plant` first.
fn pair(study: &Study, plant: &dyn Fn(&mut crate::kernel::InstanceSpec)) -> Result<[f64; 6], StudyError> {
    let sp = study.setpoints()?;
    let mut out = Vec::new();
    for law in [Law::Pi, Law::Smc] {
        let Some(c) = study.paper_controller(law) else {
            return Err(StudyError::Parse {
                path: study.source.clone(),
                message: format!("the sensitivities need a {} controller", law.name()),
            });
        };
        let mut sc = study.scenario(c);
        plant(&mut sc.instance);
        let (m, tr) = kernel::simulate::<f64>(&sc, &sp, Record::Every);
        out.push((m, facts(&tr)));
    }
    Ok(figures_of((&out[0].0, &out[0].1), (&out[1].0, &out[1].1)))
}

/// The study with the number at the dotted `field` multiplied by `factor`.
fn scaled(study: &Study, field: &str, factor: f64) -> Result<Study, StudyError> {
    edited(study, field, &|x| x * factor)
}

/// The number at the dotted `field` of the study as written, if there is one.
fn number_at(study: &Study, field: &str) -> Option<f64> {
    let mut table: toml::Table = toml::from_str(&study.to_toml()).ok()?;
    slot(&mut table, field).and_then(|v| as_number(v))
}

/// The value at the dotted `field` of a study's table.
fn slot<'a>(table: &'a mut toml::Table, field: &str) -> Option<&'a mut toml::Value> {
    let mut parts = field.split('.');
    let mut v = table.get_mut(parts.next()?)?;
    for part in parts {
        v = v.get_mut(part)?;
    }
    Some(v)
}

/// A TOML number as `f64`.
fn as_number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// The study with the number `x` at the dotted `field` replaced by `f(x)`.
fn edited(study: &Study, field: &str, f: &dyn Fn(f64) -> f64) -> Result<Study, StudyError> {
    let mut table: toml::Table = toml::from_str(&study.to_toml()).expect("a study's TOML parses");
    let bad = |message: String| StudyError::Parse {
        path: study.source.clone(),
        message,
    };
    let v = slot(&mut table, field).ok_or_else(|| {
        bad(format!(
            "study.calibrated names `{field}`, which the study does not have"
        ))
    })?;
    let x = as_number(v)
        .ok_or_else(|| bad(format!("study.calibrated names `{field}`, which is not a number")))?;
    *v = toml::Value::Float(f(x));
    Study::parse(&toml::to_string(&table).expect("TOML"), &study.source)
}

/// The nominal figures, then each calibrated field of `study` and each plant parameter
/// the controllers assume (m, b, k, F_max and the payload) at ±5 %. A parameter whose
/// nominal value is 0 is left out (±5 % of it is no change).
pub fn sensitivities(study: &Study) -> Result<Sensitivities, StudyError> {
    use rayon::prelude::*;
    type Edit = fn(&mut crate::kernel::InstanceSpec, f64);
    let plant: [(&str, f64, Edit); 5] = [
        ("actuator mass m", study.actuator.m, |i, f| {
            i.legs.iter_mut().for_each(|l| l.actuator.m *= f)
        }),
        ("actuator damping b", study.actuator.b, |i, f| {
            i.legs.iter_mut().for_each(|l| l.actuator.b *= f)
        }),
        ("actuator stiffness k", study.actuator.k, |i, f| {
            i.legs.iter_mut().for_each(|l| l.actuator.k *= f)
        }),
        ("actuator force F_max", study.actuator.f_max, |i, f| {
            i.legs.iter_mut().for_each(|l| l.actuator.f_max *= f)
        }),
        ("payload mass", study.payload_kg, |i, f| i.payload_kg *= f),
    ];
    // every rerun is independent: one task per parameter and side, in a fixed order
    enum Job<'a> {
        Calibrated(&'a str),
        Plant(&'a str, Edit),
    }
    let mut jobs: Vec<Job> = study.calibrated.iter().map(|f| Job::Calibrated(f)).collect();
    jobs.extend(
        plant
            .iter()
            .filter(|(_, value, _)| *value != 0.0)
            .map(|(name, _, edit)| Job::Plant(name, *edit)),
    );
    let sides = [1.0 - SENSITIVITY_STEP, 1.0 + SENSITIVITY_STEP];
    let tasks: Vec<(usize, f64)> = (0..jobs.len()).flat_map(|j| sides.map(|f| (j, f))).collect();
    let mut results: Vec<Result<[f64; 6], StudyError>> = tasks
        .par_iter()
        .map(|&(j, f)| match &jobs[j] {
            Job::Calibrated(field) => scaled(study, field, f).and_then(|s| pair(&s, &|_| {})),
            Job::Plant(_, edit) => pair(study, &|i| edit(i, f)),
        })
        .collect();
    let nominal = pair(study, &|_| {})?;
    let mut rows = Vec::new();
    let mut it = results.drain(..);
    for job in &jobs {
        let (minus, plus) = (it.next().expect("two per job")?, it.next().expect("two per job")?);
        let (parameter, kind) = match job {
            Job::Calibrated(f) => (f.to_string(), "calibrated"),
            Job::Plant(n, _) => (n.to_string(), "plant only"),
        };
        rows.push(Sensitivity {
            parameter,
            kind: kind.into(),
            minus,
            plus,
        });
    }
    Ok(Sensitivities {
        step: SENSITIVITY_STEP,
        figures: SENSITIVITY_FIGURES.map(String::from).to_vec(),
        nominal,
        rows,
    })
}

/// One count of the study's position sensor (mm).
fn count_mm(study: &Study) -> f64 {
    study.geometry.stroke_m() * 1e3 / ((1u64 << study.sensor_bits) - 1) as f64
}

/// The gains of the paper's Table 1 as printed, without units.
pub const TABLE1_PI_P: f64 = 0.04;
pub const TABLE1_PI_I: f64 = 0.02;
pub const TABLE1_SMC_LAMBDA_P: f64 = 0.4;
pub const TABLE1_SMC_LAMBDA_I: f64 = 0.02;

/// One reading of the units of Table 1's gains, run with every other value of the
/// study as it is.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Reading {
    /// How the printed numbers are read.
    pub reading: String,
    /// The gains it gives, in the study's units.
    pub pi_p_per_mm: f64,
    pub pi_i_per_mm_s: f64,
    pub smc_lambda_p_per_s: f64,
    pub smc_lambda_i_per_s2: f64,
    /// The study's own gains are this reading.
    pub the_studys: bool,
    /// How many of the targets it meets, of how many.
    pub met: usize,
    pub of: usize,
    /// [`SENSITIVITY_FIGURES`] under this reading.
    pub figures: [f64; 6],
    /// The targets it misses.
    pub missed: Vec<String>,
}

/// Each reading of the printed gains' units (per second or per control period `T`;
/// per millimetre or per metre), run on the study: which of them reproduce the
/// paper's facts with the rest of the calibration.
pub fn readings(study: &Study) -> Result<Vec<Reading>, StudyError> {
    let t = study.dt_s;
    let (pi_p, pi_i, l_p, l_i) = (TABLE1_PI_P, TABLE1_PI_I, TABLE1_SMC_LAMBDA_P, TABLE1_SMC_LAMBDA_I);
    let options: [(&str, f64, f64, f64, f64); 5] = [
        ("PI per mm and per mm·s; λ per s and per s²", pi_p, pi_i, l_p, l_i),
        (
            "PI per mm and per mm·s; λ_P per period, λ_I per period²",
            pi_p,
            pi_i,
            l_p / t,
            l_i / (t * t),
        ),
        (
            "PI per mm and per mm·s; λ_P per period, λ_I per s·period",
            pi_p,
            pi_i,
            l_p / t,
            l_i / t,
        ),
        (
            "PI per mm and per mm·period; λ_P per period, λ_I per s·period",
            pi_p,
            pi_i / t,
            l_p / t,
            l_i / t,
        ),
        (
            "PI per m and per m·s; λ_P per period, λ_I per s·period",
            pi_p * 1e-3,
            pi_i * 1e-3,
            l_p / t,
            l_i / t,
        ),
    ];
    let Some(paper) = &study.paper else {
        return Ok(Vec::new());
    };
    let count_mm = count_mm(study);
    use rayon::prelude::*;
    options
        .par_iter()
        .map(|&(reading, p, i, lp, li)| {
            let mut s = study.clone();
            for (field, v) in [
                ("controllers.pi.p_per_mm", p),
                ("controllers.pi.i_per_mm_s", i),
                ("controllers.smc.lambda_p_per_s", lp),
                ("controllers.smc.lambda_i_per_s2", li),
            ] {
                s = edited(&s, field, &|_| v)?;
            }
            let sp = s.setpoints()?;
            let mut runs = Vec::new();
            for law in [Law::Pi, Law::Smc] {
                let c = s.paper_controller(law).expect("checked by the study's own run");
                let (m, tr) = kernel::simulate::<f64>(&s.scenario(c), &sp, Record::Every);
                runs.push((m, facts(&tr)));
            }
            let checks = targets(
                paper,
                (&runs[0].0, &runs[0].1),
                (&runs[1].0, &runs[1].1),
                count_mm,
            );
            let close =
                |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() <= 1e-9 * b.abs().max(1e-12));
            Ok(Reading {
                reading: reading.into(),
                pi_p_per_mm: p,
                pi_i_per_mm_s: i,
                smc_lambda_p_per_s: lp,
                smc_lambda_i_per_s2: li,
                the_studys: close(number_at(study, "controllers.pi.p_per_mm"), p)
                    && close(number_at(study, "controllers.pi.i_per_mm_s"), i)
                    && close(number_at(study, "controllers.smc.lambda_p_per_s"), lp)
                    && close(number_at(study, "controllers.smc.lambda_i_per_s2"), li),
                met: checks.iter().filter(|c| c.met).count(),
                of: checks.len(),
                figures: figures_of((&runs[0].0, &runs[0].1), (&runs[1].0, &runs[1].1)),
                missed: checks
                    .iter()
                    .filter(|c| !c.met)
                    .map(|c| c.target.clone())
                    .collect(),
            })
        })
        .collect()
}

/// The whole comparison with the paper: the targets, the sensitivities and the
/// readings of the gains' units.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    pub targets: Vec<TargetCheck>,
    pub sensitivities: Sensitivities,
    pub readings: Vec<Reading>,
}

/// The comparison for a study with a `[paper]` section and a PI and an SMC controller
/// (`None` otherwise), from the study's own runs `pi`, `smc` and fresh CPU runs for
/// the sensitivities and readings.
pub fn check(
    study: &Study,
    pi: (&RunMetrics, &Trace),
    smc: (&RunMetrics, &Trace),
) -> Result<Option<Calibration>, StudyError> {
    let Some(paper) = &study.paper else {
        return Ok(None);
    };
    let count_mm = count_mm(study);
    let (fp, fs) = (facts(pi.1), facts(smc.1));
    Ok(Some(Calibration {
        targets: targets(paper, (pi.0, &fp), (smc.0, &fs), count_mm),
        sensitivities: sensitivities(study)?,
        readings: readings(study)?,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::TraceStep;

    fn step(l_d: f64, l: f64) -> TraceStep {
        TraceStep {
            l_d_mm: [l_d; 6],
            l_mm: [l; 6],
            abs_error_sum_mm: 6.0 * (l - l_d).abs(),
            ..TraceStep::default()
        }
    }

    /// A hand-made trace: a hold, a rise with the leg 2 mm short, a fall with it 1 mm
    /// long, a final hold 0.5 mm short.
    #[test]
    fn facts_of_a_hand_made_trace() {
        let mut steps = vec![step(500.0, 500.0); 3];
        steps.extend((1..=3).map(|k| step(500.0 + k as f64, 498.0 + k as f64)));
        steps.extend((1..=3).map(|k| step(503.0 - k as f64, 504.0 - k as f64)));
        steps.extend(vec![step(500.0, 499.5); 4]);
        let f = facts(&Trace { steps });
        // the first hold: steps 0, 1 (step 2 precedes a move and counts as moving)
        assert_eq!(f.first_hold_mm, 0.0);
        assert_eq!(f.upper_mm, 2.0);
        assert_eq!(f.lower_mm, -1.0);
        assert_eq!(f.peak_moving_mm, 2.0);
        // the holds: steps 0, 1 (0 mm) and the four of the final hold (3 mm); the step
        // where the fall ends still moves
        assert!((f.holds_mm - 12.0 / 6.0).abs() < 1e-12, "{}", f.holds_mm);
    }

    #[test]
    fn practically_the_same_has_a_floor_of_one_count() {
        assert!(practically_same(1.0, 0.8, 0.05));
        assert!(!practically_same(1.0, 0.7, 0.05));
        assert!(practically_same(0.04, 0.0, 0.05));
        assert!(!practically_same(0.06, 0.0, 0.05));
    }
}
