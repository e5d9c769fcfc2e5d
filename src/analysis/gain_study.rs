//! Gain studies: Monte Carlo over controller gains on one set of sampled
//! platforms, answering "is my switching gain big enough, and what does it cost?".
//!
//! Three kinds, one per study-file section:
//!
//! - `[switching_gain]`: η swept as a multiple of the a-priori bound η_min
//!   ([`crate::analysis::bound`]), with tanh(s/φ) and with sgn(s). Every SMC run starts off the
//!   sliding surface (`initial_velocity_error_mm_s`) and carries the band check of
//!   [`crate::kernel::metrics::BandCheck`]: whether and when the true sliding variable entered
//!   the band the bound promises ([`crate::analysis::bound::Analysis::band`]) and the largest
//!   |s| after that. A **violation** is an instance that left the band after entering
//!   it, or diverged.
//! - `[chattering]`: a grid over η and φ (tanh), and η alone (sign, where φ plays no
//!   part): chattering, tracking error and power, and the error–chattering Pareto front.
//! - `[gain_margin]`: two-dimensional sweeps of the surface gains (λ_P, λ_I) of the
//!   SMC and of (P, I) of the PI, as multiples of the study's gains: p95 error,
//!   failure probability (a named `[[montecarlo.spec]]`, or divergence) and the region
//!   that diverges or saturates; the gain margin is how far each gain (and both
//!   together) can be scaled before the failure probability passes the threshold.
//!
//! Every point runs the same instances (the `[montecarlo]` sampler and seed,
//! `instances` per point), so differences between points are paired, not sampling noise.

use crate::analysis::bound::{Analysis, BandKind};
use crate::analysis::montecarlo::{metric_values, McError, METRICS};
use crate::analysis::stats;
use crate::engine::{self, Backend, BackendChoice};
use crate::kernel::metrics::{BandCheck, RunMetrics};
use crate::kernel::{InstanceSpec, RunSpec};
use crate::model::controller::{Controller, Law, Switching};
use crate::model::trajectory::Setpoints;
pub use crate::study::gain_study::{GainStudy, RawChattering, RawGainMargin, RawSwitchingGain};
use crate::study::Study;
use serde_json::{json, Value};
use std::path::Path;

/// One point of a gain study: a controller with its gains, and the run it makes.
#[derive(Clone, Debug)]
pub struct Point {
    pub controller: Law,
    /// SMC only.
    pub switching: Option<Switching>,
    /// The point's coordinates by name, in report units (η, φ in mm/s, scales…).
    pub coords: Vec<(&'static str, f64)>,
    pub run: RunSpec,
    /// The band of the check (switching-gain studies): m/s and what it is.
    pub band: Option<(f64, BandKind)>,
    /// The study's own gains.
    pub paper: bool,
    /// Added to a chattering grid that lacks the study's gains (not a grid cell).
    pub off_grid: bool,
}

impl Point {
    pub fn coord(&self, name: &str) -> f64 {
        self.coords.iter().find(|c| c.0 == name).map_or(f64::NAN, |c| c.1)
    }
}

fn with_smc(mut run: RunSpec, f: impl FnOnce(&mut crate::model::controller::SmcParams<f64>)) -> RunSpec {
    if let Controller::Smc(p) = &mut run.controller {
        f(p);
    }
    run
}

/// Five time constants of the approach to the band after entry, in control steps:
/// the boundary layer's `m φ/(F η)` (tanh) and the velocity filter's lag.
fn settle_steps(study: &Study, a: &Analysis, eta: f64, phi: f64, sw: Switching) -> u32 {
    let act = study.actuator;
    let layer = match sw {
        Switching::Tanh => act.m * phi / (act.f_max * eta),
        Switching::Sign => 0.0,
    };
    let tau = layer.max(a.terms.filter_lag_s);
    (5.0 * tau / study.dt_s).ceil().min(1e6) as u32
}

/// The points of the study, in the order they run and are reported.
pub fn points(study: &Study, gs: &GainStudy, analysis: Option<&Analysis>) -> Vec<Point> {
    let smc = study.run_spec(study.pi_smc()[1]);
    let phi0 = match smc.controller {
        Controller::Smc(p) => p.phi,
        _ => unreachable!("run_spec(Smc) is an SMC"),
    };
    let mut out = Vec::new();
    match gs {
        GainStudy::SwitchingGain {
            ratios,
            switching,
            initial_velocity_error_m_s,
            ..
        } => {
            let a = analysis.expect("a switching-gain study has its bound");
            for &sw in switching {
                for &r in ratios {
                    let eta = r * a.continuous.eta_min;
                    let (band, kind) = a.band(eta, phi0, sw);
                    let mut run = with_smc(smc.clone(), |p| {
                        p.eta = eta;
                        p.switching = sw;
                    });
                    run.initial_velocity_error_m_s = *initial_velocity_error_m_s;
                    run.band_m_s = band;
                    run.settle_steps = settle_steps(study, a, eta, phi0, sw);
                    out.push(Point {
                        controller: Law::Smc,
                        switching: Some(sw),
                        coords: vec![("eta_over_eta_min", r), ("eta", eta)],
                        run,
                        band: Some((band, kind)),
                        paper: false,
                        off_grid: false,
                    });
                }
            }
        }
        GainStudy::Chattering {
            etas,
            phis_m_s,
            switching,
            initial_velocity_error_m_s,
        } => {
            for &sw in switching {
                for &eta in etas {
                    let phis: Vec<f64> = match sw {
                        Switching::Tanh => phis_m_s.clone(),
                        Switching::Sign => vec![phi0],
                    };
                    for phi in phis {
                        let mut run = with_smc(smc.clone(), |p| {
                            p.eta = eta;
                            p.phi = phi;
                            p.switching = sw;
                        });
                        run.initial_velocity_error_m_s = *initial_velocity_error_m_s;
                        let mut coords = vec![("eta", eta)];
                        if sw == Switching::Tanh {
                            coords.push(("phi_mm_s", phi * 1e3));
                        }
                        out.push(Point {
                            controller: Law::Smc,
                            switching: Some(sw),
                            coords,
                            run,
                            band: None,
                            paper: false,
                            off_grid: false,
                        });
                    }
                }
            }
            // the study's own gains, for the trade-off figure
            if let Controller::Smc(p0) = smc.controller {
                let on_grid = out.iter().any(|p| {
                    p.switching == Some(p0.switching)
                        && (p.coord("eta") - p0.eta).abs() <= 1e-9 * p0.eta
                        && (p0.switching == Switching::Sign
                            || (p.coord("phi_mm_s") - p0.phi * 1e3).abs() <= 1e-9 * p0.phi * 1e3)
                });
                for p in out.iter_mut() {
                    p.paper = on_grid
                        && p.switching == Some(p0.switching)
                        && (p.coord("eta") - p0.eta).abs() <= 1e-9 * p0.eta
                        && (p0.switching == Switching::Sign
                            || (p.coord("phi_mm_s") - p0.phi * 1e3).abs() <= 1e-9 * p0.phi * 1e3);
                }
                if !on_grid {
                    let mut run = smc.clone();
                    run.initial_velocity_error_m_s = *initial_velocity_error_m_s;
                    let mut coords = vec![("eta", p0.eta)];
                    if p0.switching == Switching::Tanh {
                        coords.push(("phi_mm_s", p0.phi * 1e3));
                    }
                    out.push(Point {
                        controller: Law::Smc,
                        switching: Some(p0.switching),
                        coords,
                        run,
                        band: None,
                        paper: true,
                        off_grid: true,
                    });
                }
            }
        }
        GainStudy::GainMargin { scales, .. } => {
            for kind in [Law::Smc, Law::Pi] {
                for &a in scales {
                    for &b in scales {
                        let mut run = study.run_spec(study.pi_smc()[kind as usize]);
                        let names = match &mut run.controller {
                            Controller::Smc(p) => {
                                p.lambda_p *= a;
                                p.lambda_i *= b;
                                ["lambda_p_scale", "lambda_i_scale"]
                            }
                            Controller::Pi(g) => {
                                g.p_per_m *= a;
                                g.i_per_m_s *= b;
                                ["p_scale", "i_scale"]
                            }
                            Controller::SuperTwisting(_) => unreachable!(),
                        };
                        out.push(Point {
                            controller: kind,
                            switching: match run.controller {
                                Controller::Smc(p) => Some(p.switching),
                                _ => None,
                            },
                            coords: vec![(names[0], a), (names[1], b)],
                            run,
                            band: None,
                            paper: a.ln().abs() < 1e-9 && b.ln().abs() < 1e-9,
                            off_grid: false,
                        });
                    }
                }
            }
        }
    }
    out
}

/// What one instance made of one point.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub index: u64,
    /// [`METRICS`], NaN throughout for a diverged run.
    pub metrics: Vec<f64>,
    pub diverged: bool,
    pub band: Option<BandCheck>,
    /// Control steps run.
    pub steps: usize,
}

impl Record {
    fn new(index: u64, m: &RunMetrics) -> Record {
        Record {
            index,
            metrics: metric_values(m),
            diverged: m.diverged,
            band: m.band,
            steps: m.control_steps,
        }
    }

    /// `max |s| settled / band`, for an instance that reached its band early enough
    /// for the settled window (`settle_steps` after entry) to hold a step.
    pub fn settled_ratio(&self, settle_steps: u32, dt_s: f64) -> Option<f64> {
        let b = self.band.filter(|_| self.reached())?;
        let entry = (b.reach_time_s? / dt_s).round() as usize;
        (entry + (settle_steps as usize) < self.steps).then(|| b.max_abs_s_settled_mm_s / b.band_mm_s)
    }
    pub fn metric(&self, name: &str) -> f64 {
        METRICS
            .iter()
            .position(|m| *m == name)
            .map_or(f64::NAN, |i| self.metrics[i])
    }
    /// Left the band after entering it, or diverged.
    pub fn violated(&self) -> bool {
        self.diverged || self.band.is_some_and(|b| b.violated)
    }
    /// Entered the band on every leg.
    pub fn reached(&self) -> bool {
        !self.diverged && self.band.is_some_and(|b| b.reached)
    }
}

/// A point and its instances.
#[derive(Clone, Debug)]
pub struct PointResult {
    pub point: Point,
    pub records: Vec<Record>,
}

/// A gain study's run.
#[derive(Debug)]
pub struct StudyRun {
    pub analysis: Option<Analysis>,
    pub points: Vec<PointResult>,
    pub instances_per_point: u64,
    pub backends: Vec<String>,
    pub notices: Vec<String>,
}

/// The bound a switching-gain study needs (none for the other kinds).
pub fn analysis(study: &Study, gs: &GainStudy, sp: &Setpoints) -> Result<Option<Analysis>, McError> {
    match gs {
        GainStudy::SwitchingGain { epsilon_n, .. } => {
            crate::analysis::bound::analyse(study, study.pi_smc()[1], sp, *epsilon_n)
                .map(Some)
                .map_err(|e| McError::Study(format!("{}: {e}", study.source.display())))
        }
        _ => Ok(None),
    }
}

/// Runs every point of the gain study over `n` instances each. `progress(done, total)`
/// counts instance runs.
pub fn run(
    study: &Study,
    gs: &GainStudy,
    sp: &Setpoints,
    n: u64,
    choice: BackendChoice,
    adapter: Option<&str>,
    mut progress: impl FnMut(u64, u64),
) -> Result<StudyRun, McError> {
    let mc = study
        .montecarlo
        .as_ref()
        .ok_or_else(|| McError::Study("a gain study needs [montecarlo]".into()))?;
    let analysis = analysis(study, gs, sp)?;
    let pts = points(study, gs, analysis.as_ref());
    let sampler = mc.sampler(n)?;
    let nominal = study.nominal_instance();
    let instances: Vec<InstanceSpec> = (0..n).map(|k| mc.instance(&sampler, &nominal, k).0).collect();
    let total = n * pts.len() as u64;
    let mut done = 0;
    let mut notices = Vec::new();
    let mut backends = Vec::new();
    let mut results = Vec::with_capacity(pts.len());
    // one device for every point, the adapters probed once
    let mut selector = engine::Selector::new(choice, adapter);
    for point in pts {
        let (backend, notice): (Box<dyn Backend>, _) = selector.backend(&point.run, sp)?;
        notices.extend(notice);
        let run = point.run.clone();
        let mut backend = engine::Fallible::cpu_under_auto(backend, choice, &run, sp);
        let mut records = Vec::with_capacity(n as usize);
        let batch = backend.batch_size().max(1);
        for (k, chunk) in instances.chunks(batch).enumerate() {
            let metrics = backend.run_batch(chunk, (k * batch) as u64)?;
            for (m, inst) in metrics.iter().zip(chunk) {
                records.push(Record::new(inst.index as u64, m));
            }
            done += chunk.len() as u64;
            progress(done, total);
        }
        backends.extend(backend.backends);
        notices.extend(backend.notices);
        results.push(PointResult { point, records });
    }
    notices.dedup();
    backends.dedup();
    Ok(StudyRun {
        analysis,
        points: results,
        instances_per_point: n,
        backends,
        notices,
    })
}

// ---------------------------------------------------------------------------------------
// Statistics
// ---------------------------------------------------------------------------------------

fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// A count with its fraction and 95 % Clopper–Pearson interval.
pub fn proportion(k: u64, n: u64) -> Value {
    json!({"count": k, "instances": n, "probability": num(if n > 0 { k as f64 / n as f64 } else { f64::NAN }),
           "ci95": stats::clopper_pearson(k, n, 0.95)})
}

/// The p-quantile of `metric` over the point's instances, a diverged instance counting
/// as +∞ (so that a point where more than 5 % diverge has no finite p95).
pub fn quantile_with_diverged(records: &[Record], metric: &str, p: f64) -> f64 {
    let mut v: Vec<f64> = records
        .iter()
        .map(|r| {
            let x = r.metric(metric);
            if r.diverged || !x.is_finite() {
                f64::INFINITY
            } else {
                x
            }
        })
        .collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    stats::quantile_sorted(&v, p)
}

fn mean_of(records: &[Record], metric: &str) -> f64 {
    let v: Vec<f64> = records
        .iter()
        .map(|r| r.metric(metric))
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The measures every gain study reports per point.
fn common(pr: &PointResult) -> serde_json::Map<String, Value> {
    let r = &pr.records;
    let n = r.len() as u64;
    let mut m = serde_json::Map::new();
    m.insert("controller".into(), json!(pr.point.controller.name()));
    if let Some(sw) = pr.point.switching {
        m.insert("switching".into(), json!(sw));
    }
    for (k, v) in &pr.point.coords {
        m.insert(k.to_string(), num(*v));
    }
    m.insert("paper_gains".into(), json!(pr.point.paper));
    m.insert("off_grid".into(), json!(pr.point.off_grid));
    m.insert("instances".into(), json!(n));
    m.insert(
        "diverged".into(),
        proportion(r.iter().filter(|x| x.diverged).count() as u64, n),
    );
    // (key, metric of METRICS): the p95s count a diverged instance as +∞, the means
    // are over the instances that did not diverge
    for (key, metric) in [
        ("p95_error_sum_mm", "mean_abs_error_sum_mm"),
        ("p95_peak_leg_error_mm", "peak_leg_error_mm"),
    ] {
        m.insert(key.into(), num(quantile_with_diverged(r, metric, 0.95)));
    }
    for (key, metric) in [
        ("mean_error_sum_mm", "mean_abs_error_sum_mm"),
        ("chattering", "chattering_mean_abs_duty_change_per_step"),
        (
            "duty_sign_reversals_per_s",
            "chattering_duty_sign_reversals_per_s",
        ),
        ("mean_power_w", "mean_power_w"),
        ("mean_saturated_fraction", "saturated_fraction"),
    ] {
        m.insert(key.into(), num(mean_of(r, metric)));
    }
    m
}

/// Whether an instance saturated on more than `fraction` of its steps (or diverged).
fn saturated(r: &Record, fraction: f64) -> bool {
    r.diverged || r.metric("saturated_fraction") > fraction
}

/// The switching-gain measures of a point.
fn switching_point(pr: &PointResult, eta_min: f64, eta_min_sampled: f64) -> Value {
    let mut m = common(pr);
    let r = &pr.records;
    let n = r.len() as u64;
    let (band, kind) = pr.point.band.expect("switching-gain points carry a band");
    let eta = pr.point.coord("eta");
    let reached = r.iter().filter(|x| x.reached()).count() as u64;
    let violations = r.iter().filter(|x| x.violated()).count() as u64;
    let unsat: Vec<&Record> = r.iter().filter(|x| !saturated(x, 0.0)).collect();
    let unsat_viol = unsat.iter().filter(|x| x.violated()).count() as u64;
    let mut times: Vec<f64> = r
        .iter()
        .filter_map(|x| x.band.and_then(|b| b.reach_time_s).filter(|_| !x.diverged))
        .collect();
    times.sort_by(f64::total_cmp);
    let mut ratios: Vec<f64> = r
        .iter()
        .filter_map(|x| x.settled_ratio(pr.point.run.settle_steps, pr.point.run.dt_s))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let q = |v: &[f64], p: f64| {
        if v.is_empty() {
            Value::Null
        } else {
            num(stats::quantile_sorted(v, p))
        }
    };
    m.insert("eta_over_eta_min_sampled".into(), num(eta / eta_min_sampled));
    m.insert("above_eta_min".into(), json!(eta > eta_min));
    m.insert("above_eta_min_sampled".into(), json!(eta > eta_min_sampled));
    m.insert("band_mm_s".into(), num(band * 1e3));
    m.insert("band_kind".into(), json!(kind));
    m.insert("reached".into(), json!(reached));
    m.insert(
        "reached_fraction".into(),
        num(if n > 0 {
            reached as f64 / n as f64
        } else {
            f64::NAN
        }),
    );
    m.insert(
        "reach_time_s".into(),
        json!({"median": q(&times, 0.5), "p95": q(&times, 0.95), "max": times.last().copied().map_or(Value::Null, num)}),
    );
    m.insert("violations".into(), json!(violations));
    m.insert(
        "violations_ci95".into(),
        json!(stats::clopper_pearson(violations, n, 0.95)),
    );
    m.insert(
        "violation_probability".into(),
        num(if n > 0 {
            violations as f64 / n as f64
        } else {
            f64::NAN
        }),
    );
    m.insert(
        "unsaturated".into(),
        json!({"instances": unsat.len(), "violations": unsat_viol}),
    );
    m.insert(
        "settled_max_s_over_band".into(),
        json!({"median": q(&ratios, 0.5), "p99": q(&ratios, 0.99), "max": ratios.last().copied().map_or(Value::Null, num)}),
    );
    Value::Object(m)
}

/// The failure measures of a gain-margin point.
fn margin_point(pr: &PointResult, spec: &crate::study::uncertainty::Spec, sat_fraction: f64) -> Value {
    let mut m = common(pr);
    let r = &pr.records;
    let n = r.len() as u64;
    let fails = r
        .iter()
        .filter(|x| x.diverged || spec.fails(x.metric(&spec.metric)))
        .count() as u64;
    let sat = r.iter().filter(|x| saturated(x, sat_fraction)).count() as u64;
    m.insert("failures".into(), proportion(fails, n));
    m.insert("diverged_or_saturated".into(), proportion(sat, n));
    Value::Object(m)
}

/// The contiguous range of scales around 1 on a line of the grid whose failure
/// probability stays at or under the threshold: `(lowest, highest)` passing scale, or
/// `None` when the study's own gains fail (or 1 is not on the line).
///
/// ```
/// use hexrobust::analysis::gain_study::margin_along;
/// // (scale, failure probability), sorted by scale
/// let line = [(0.1, 0.6), (0.3, 0.04), (1.0, 0.0), (3.0, 0.02), (10.0, 0.3)];
/// assert_eq!(margin_along(&line, 0.05), Some((0.3, 3.0)));
/// ```
pub fn margin_along(line: &[(f64, f64)], threshold: f64) -> Option<(f64, f64)> {
    // line: (scale, failure probability), sorted by scale
    let home = line
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 .0.ln().abs()).total_cmp(&b.1 .0.ln().abs()))?
        .0;
    if line[home].1 > threshold || (line[home].0.ln().abs() > 1e-9) {
        return None;
    }
    let mut lo = home;
    while lo > 0 && line[lo - 1].1 <= threshold {
        lo -= 1;
    }
    let mut hi = home;
    while hi + 1 < line.len() && line[hi + 1].1 <= threshold {
        hi += 1;
    }
    Some((line[lo].0, line[hi].0))
}

/// The study's `summary.json`.
pub fn summary(study: &Study, gs: &GainStudy, run: &StudyRun, seconds: f64) -> Value {
    let mc = study
        .montecarlo
        .as_ref()
        .expect("validated: a gain study has [montecarlo]");
    let mut s = json!({
        "study": study.name,
        "source": study.source,
        "kind": gs.name(),
        "settings": gs,
        "instances_per_point": run.instances_per_point,
        "instances": run.instances_per_point * run.points.len() as u64,
        "sampler": mc.sampler,
        "seed": mc.seed,
        "engine": run.backends.join(", then "),
        "seconds": seconds,
    });
    match gs {
        GainStudy::SwitchingGain { .. } => {
            let a = run.analysis.expect("a switching-gain run has its bound");
            let pts: Vec<Value> = run
                .points
                .iter()
                .map(|p| switching_point(p, a.continuous.eta_min, a.eta_min_sampled))
                .collect();
            // Every point runs the same platforms, so the runs of several points are not
            // independent: the interval is over distinct platforms (a platform counts as
            // violating if it violated at any of the points), the conservative reading.
            let tally = |f: &dyn Fn(&Value) -> bool| {
                let (mut n, mut k, mut unreached) = (0u64, 0u64, 0u64);
                let mut platforms = std::collections::BTreeMap::<u64, bool>::new();
                for (p, pr) in pts.iter().zip(&run.points).filter(|(p, _)| f(p)) {
                    n += p["instances"].as_u64().unwrap_or(0);
                    k += p["violations"].as_u64().unwrap_or(0);
                    for r in &pr.records {
                        *platforms.entry(r.index).or_default() |= r.violated();
                        unreached += u64::from(!r.violated() && !r.reached());
                    }
                }
                let np = platforms.len() as u64;
                let kp = platforms.values().filter(|v| **v).count() as u64;
                json!({"instances": n, "violations": k, "not_reached": unreached, "platforms": np,
                       "platforms_violating": kp, "ci95_platforms": stats::clopper_pearson(kp, np, 0.95)})
            };
            s["eta_min"] = json!(a.continuous.eta_min);
            s["eta_min_sampled"] = num(a.eta_min_sampled);
            s["eta_saturation"] = json!(a.eta_saturation);
            s["bound"] = json!(a);
            s["verdict"] = json!({
                "above_eta_min": tally(&|p| p["above_eta_min"] == json!(true)),
                "above_eta_min_sampled": tally(&|p| p["above_eta_min_sampled"] == json!(true)),
                "above_eta_min_sampled_unsaturated_path": tally(&|p| p["above_eta_min_sampled"] == json!(true)
                    && p["eta"].as_f64().unwrap_or(f64::NAN) <= a.eta_saturation),
                "below_eta_min": tally(&|p| p["above_eta_min"] == json!(false)),
            });
            s["points"] = Value::Array(pts);
        }
        GainStudy::Chattering { .. } => {
            let pts: Vec<Value> = run.points.iter().map(|p| Value::Object(common(p))).collect();
            let front = pareto(&pts);
            s["points"] = Value::Array(pts);
            s["pareto_front"] = json!(front);
            s["paper_gains"] = paper_gains(study);
        }
        GainStudy::GainMargin {
            spec,
            threshold,
            saturated_steps_fraction,
            spec_name,
            scales,
        } => {
            let sp = &mc.specs[*spec];
            let pts: Vec<Value> = run
                .points
                .iter()
                .map(|p| margin_point(p, sp, *saturated_steps_fraction))
                .collect();
            let lowest = scales.iter().copied().fold(f64::INFINITY, f64::min);
            let highest = scales.iter().copied().fold(0.0, f64::max);
            let mut margins = serde_json::Map::new();
            for (kind, [a, b]) in [
                (Law::Smc, ["lambda_p_scale", "lambda_i_scale"]),
                (Law::Pi, ["p_scale", "i_scale"]),
            ] {
                let of = |pick: &dyn Fn(f64, f64) -> Option<f64>| -> Vec<(f64, f64)> {
                    let mut v: Vec<(f64, f64)> = pts
                        .iter()
                        .filter(|p| p["controller"] == json!(kind.name()))
                        .filter_map(|p| {
                            let (x, y) = (p[a].as_f64()?, p[b].as_f64()?);
                            Some((pick(x, y)?, p["failures"]["probability"].as_f64()?))
                        })
                        .collect();
                    v.sort_by(|p, q| p.0.total_cmp(&q.0));
                    v
                };
                let one = |v: f64| (v.ln().abs() < 1e-9).then_some(());
                let axis_a = of(&|x, y| one(y).map(|_| x));
                let axis_b = of(&|x, y| one(x).map(|_| y));
                let both = of(&|x, y| ((x / y).ln().abs() < 1e-9).then_some(x));
                let entry = |line: &[(f64, f64)]| match margin_along(line, *threshold) {
                    Some((lo, hi)) => json!({"down_to": lo, "up_to": hi,
                        "at_grid_edge": [lo <= lowest * (1.0 + 1e-9), hi >= highest * (1.0 - 1e-9)]}),
                    None => {
                        json!({"down_to": null, "up_to": null, "note": if line.iter().any(|p| p.0.ln().abs() < 1e-9) {
                            "fails at the study's own gains"
                        } else {
                            "1 is not on the grid"
                        }})
                    }
                };
                margins.insert(
                    kind.name().into(),
                    json!({a: entry(&axis_a), b: entry(&axis_b), "both": entry(&both)}),
                );
            }
            s["failure_spec"] = json!(spec_name);
            s["failure_threshold"] = json!(threshold);
            s["gain_margins"] = Value::Object(margins);
            s["paper_gains"] = paper_gains(study);
            s["points"] = Value::Array(pts);
        }
    }
    s
}

/// The study's own controller gains, in study-file units.
fn paper_gains(study: &Study) -> Value {
    let c = &study.written.controllers;
    json!(c)
}

/// The indices of the points on the Pareto front of (mean error, chattering), both
/// minimised: no other point is at least as good on both and better on one. A point
/// where any instance diverged is kept off the front (its means are over the
/// instances that did not).
pub fn pareto(points: &[Value]) -> Vec<usize> {
    let xy: Vec<Option<(f64, f64)>> = points
        .iter()
        .map(|p| {
            if p["diverged"]["count"].as_u64().unwrap_or(0) > 0 {
                return None;
            }
            Some((p["mean_error_sum_mm"].as_f64()?, p["chattering"].as_f64()?))
        })
        .collect();
    (0..points.len())
        .filter(|&i| {
            let Some((x, y)) = xy[i] else { return false };
            !xy.iter()
                .enumerate()
                .any(|(j, o)| j != i && o.is_some_and(|(a, b)| a <= x && b <= y && (a < x || b < y)))
        })
        .collect()
}

// ---------------------------------------------------------------------------------------
// Files
// ---------------------------------------------------------------------------------------

/// `points.csv`: one row per point with the headline measures.
pub fn write_points_csv(path: &Path, summary: &Value) -> Result<(), McError> {
    let err = |e: &dyn std::fmt::Display| McError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let pts = summary["points"].as_array().cloned().unwrap_or_default();
    let mut keys: Vec<String> = Vec::new();
    for p in &pts {
        for (k, v) in p.as_object().into_iter().flatten() {
            let flat = matches!(
                v,
                Value::Number(_) | Value::String(_) | Value::Bool(_) | Value::Null
            );
            if flat && !keys.contains(k) {
                keys.push(k.clone());
            }
        }
    }
    for extra in ["failures", "diverged", "diverged_or_saturated"] {
        if pts.iter().any(|p| p.get(extra).is_some()) {
            keys.push(format!("{extra}_probability"));
        }
    }
    let mut w = csv::Writer::from_path(path).map_err(|e| err(&e))?;
    w.write_record(&keys).map_err(|e| err(&e))?;
    for p in &pts {
        let rec: Vec<String> = keys
            .iter()
            .map(|k| {
                let v = match k.strip_suffix("_probability") {
                    Some(base) if p.get(k).is_none() => p[base]["probability"].clone(),
                    _ => p[k].clone(),
                };
                match v {
                    Value::Null => String::new(),
                    Value::String(s) => s,
                    Value::Number(n) if n.is_u64() || n.is_i64() => n.to_string(),
                    Value::Number(n) => n.as_f64().map_or(n.to_string(), |f| format!("{f:?}")),
                    other => other.to_string(),
                }
            })
            .collect();
        w.write_record(&rec).map_err(|e| err(&e))?;
    }
    w.flush().map_err(|e| err(&e))
}

/// `instances.csv`: one row per point and instance (shortest round-trip numbers).
pub fn write_instances_csv(path: &Path, run: &StudyRun) -> Result<(), McError> {
    let err = |e: &dyn std::fmt::Display| McError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut w = csv::Writer::from_path(path).map_err(|e| err(&e))?;
    let coord_names: Vec<&str> = {
        let mut v: Vec<&str> = Vec::new();
        for p in &run.points {
            for (c, _) in &p.point.coords {
                if !v.contains(c) {
                    v.push(c);
                }
            }
        }
        v
    };
    let mut header = vec!["point".to_string(), "controller".into(), "switching".into()];
    header.extend(coord_names.iter().map(|c| c.to_string()));
    header.push("instance".into());
    header.extend(METRICS.iter().map(|m| m.to_string()));
    header.extend(
        [
            "diverged",
            "band_mm_s",
            "reached",
            "reach_time_s",
            "max_abs_s_after_mm_s",
            "max_abs_s_settled_mm_s",
            "violated",
        ]
        .map(String::from),
    );
    w.write_record(&header).map_err(|e| err(&e))?;
    let f = |v: f64| {
        if v.is_nan() {
            "NaN".to_string()
        } else {
            format!("{v:?}")
        }
    };
    for (k, p) in run.points.iter().enumerate() {
        for r in &p.records {
            let mut rec = vec![
                k.to_string(),
                p.point.controller.name().to_string(),
                p.point
                    .switching
                    .map_or(String::new(), |s| format!("{s:?}").to_lowercase()),
            ];
            rec.extend(coord_names.iter().map(|c| f(p.point.coord(c))));
            rec.push(r.index.to_string());
            rec.extend(r.metrics.iter().map(|v| f(*v)));
            rec.push(r.diverged.to_string());
            match r.band {
                Some(b) => {
                    rec.push(f(b.band_mm_s));
                    rec.push(b.reached.to_string());
                    rec.push(b.reach_time_s.map_or(String::new(), f));
                    rec.push(f(b.max_abs_s_after_mm_s));
                    rec.push(f(b.max_abs_s_settled_mm_s));
                    rec.push(r.violated().to_string());
                }
                None => rec.extend(std::iter::repeat_n(String::new(), 6)),
            }
            w.write_record(&rec).map_err(|e| err(&e))?;
        }
    }
    w.flush().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SG: &str = include_str!("../../studies/switching_gain.toml");

    fn study_with(old: &str, new: &str) -> Study {
        assert!(
            SG.contains(old),
            "fixture text `{old}` not in switching_gain.toml"
        );
        Study::parse(
            &SG.replacen(old, new, 1),
            Path::new("studies/switching_gain.toml"),
        )
        .unwrap()
    }

    /// A deliberately too-small η (a tenth of the bound) produces
    /// violations the study detects, and η above the sampled bound (8 η_min) none,
    /// on the same 24 instances over the first 2 s of the path (the reaching phase
    /// from 60 mm/s off the surface and the start of the sweep), on the CPU.
    #[test]
    fn a_too_small_eta_is_caught_and_a_large_enough_one_holds() {
        let study = study_with(
            "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 13, log = true }",
            "eta_over_eta_min = [0.1, 8.0]",
        );
        let gs = study.gain_study.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(2000);
        let run = run(&study, &gs, &sp, 24, BackendChoice::Cpu, None, |_, _| {}).unwrap();
        let s = summary(&study, &gs, &run, 0.0);
        let a = run.analysis.unwrap();
        assert!(
            8.0 * a.continuous.eta_min > a.eta_min_sampled,
            "the test needs 8 η_min above the sampled bound"
        );
        for p in s["points"].as_array().unwrap() {
            let (r, v, n) = (
                p["eta_over_eta_min"].as_f64().unwrap(),
                p["violations"].as_u64().unwrap(),
                p["instances"].as_u64().unwrap(),
            );
            assert_eq!(n, 24);
            if r < 1.0 {
                assert!(
                    v >= 12,
                    "{} at η/η_min = {r}: only {v} of {n} violations",
                    p["switching"]
                );
            } else {
                assert_eq!(v, 0, "{} at η/η_min = {r}: {v} violations", p["switching"]);
                assert_eq!(p["reached_fraction"].as_f64(), Some(1.0));
            }
        }
        assert_eq!(
            s["verdict"]["above_eta_min_sampled"]["violations"].as_u64(),
            Some(0)
        );
        assert!(s["verdict"]["below_eta_min"]["violations"].as_u64().unwrap() >= 24);
    }

    /// The check itself on the nominal platform started 60 mm/s off the surface: a
    /// band wider than that is entered at once and kept; a band too narrow to enter is
    /// neither reached nor a violation.
    #[test]
    fn the_band_check_flags_leaving_the_band_only() {
        let study = study_with("seed = 11", "seed = 11");
        let sp = study.setpoints().unwrap().truncated(1500);
        let mut run = study.run_spec(study.pi_smc()[1]);
        run.initial_velocity_error_m_s = 0.06;
        let inst = study.nominal_instance();
        let check = |band: f64| {
            let mut r = run.clone();
            r.band_m_s = band;
            let (m, _) = crate::kernel::simulate::<f64>(
                &crate::kernel::Scenario {
                    run: r,
                    instance: inst,
                },
                &sp,
                crate::kernel::Record::None,
            );
            m.band.unwrap()
        };
        let wide = check(0.07);
        assert!(
            wide.reached && !wide.violated && wide.reach_time_s == Some(0.0),
            "{wide:?}"
        );
        let never = check(1e-9);
        assert!(
            !never.reached && !never.violated && never.reach_time_s.is_none(),
            "{never:?}"
        );
        // the settled maximum never exceeds the maximum after entry
        assert!(wide.max_abs_s_settled_mm_s <= wide.max_abs_s_after_mm_s);
        assert!(wide.max_abs_s_after_mm_s <= 70.0);
    }

    #[test]
    fn margins_are_the_contiguous_passing_run_around_one() {
        let line = [(0.1, 0.5), (0.3, 0.0), (1.0, 0.02), (3.0, 0.04), (10.0, 0.2)];
        assert_eq!(margin_along(&line, 0.05), Some((0.3, 3.0)));
        assert_eq!(margin_along(&line, 0.01), None);
        let gap = [(0.1, 0.0), (0.3, 0.9), (1.0, 0.0), (3.0, 0.0)];
        assert_eq!(margin_along(&gap, 0.05), Some((1.0, 3.0)));
        assert_eq!(
            margin_along(&[(0.5, 0.0), (2.0, 0.0)], 0.05),
            None,
            "1 is not on the grid"
        );
    }

    #[test]
    fn the_pareto_front_keeps_only_undominated_points() {
        let p = |e: f64, c: f64| json!({"mean_error_sum_mm": e, "chattering": c});
        let pts = vec![
            p(1.0, 5.0),
            p(2.0, 2.0),
            p(3.0, 3.0),
            p(4.0, 1.0),
            p(2.0, 2.0),
            json!({}),
        ];
        // (3, 3) is dominated by (2, 2); the two equal points do not dominate each other
        assert_eq!(pareto(&pts), vec![0, 1, 3, 4]);
    }

    #[test]
    fn bad_gain_study_sections_name_the_field() {
        let bad = |old: &str, new: &str, field: &str| {
            let e = Study::parse(&SG.replacen(old, new, 1), Path::new("studies/x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{e}");
        };
        bad(
            "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 13, log = true }",
            "eta_over_eta_min = [0.0, 1.0]",
            "switching_gain.eta_over_eta_min",
        );
        bad("epsilon_n = 0.5", "epsilon_n = -1.0", "switching_gain.epsilon_n");
        bad("[switching_gain]", "[switching_gain]\nbogus = 1", "bogus");
        bad(
            "[montecarlo]\ninstances",
            "[montecarlox]\ninstances",
            "montecarlox",
        );
        let gm = include_str!("../../studies/gain_margin.toml");
        let e = Study::parse(
            &gm.replacen(
                "failure_spec = \"leg error over 5 mm\"",
                "failure_spec = \"nope\"",
                1,
            ),
            Path::new("studies/x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("gain_margin.failure_spec") && e.contains("leg error over 5 mm"),
            "{e}"
        );
        let e = Study::parse(
            &gm.replacen("failure_threshold = 0.1", "failure_threshold = 1.5", 1),
            Path::new("studies/x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("gain_margin.failure_threshold"), "{e}");
        for (old, new, field) in [
            ("epsilon_n = 0.5", "epsilon_n = nan", "switching_gain.epsilon_n"),
            ("epsilon_n = 0.5", "epsilon_n = inf", "switching_gain.epsilon_n"),
            ("epsilon_n = 0.5", "epsilon_n = 0.0", "switching_gain.epsilon_n"),
            (
                "initial_velocity_error_mm_s = 60.0",
                "initial_velocity_error_mm_s = nan",
                "switching_gain.initial_velocity_error_mm_s",
            ),
            (
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 13, log = true }",
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 100000000000, log = true }",
                "switching_gain.eta_over_eta_min.steps",
            ),
            (
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 13, log = true }",
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 6000, log = true }",
                "switching_gain",
            ),
        ] {
            bad(old, new, &format!("field `{field}`"));
        }
        for (old, new, field) in [
            (
                "failure_threshold = 0.1",
                "failure_threshold = nan",
                "gain_margin.failure_threshold",
            ),
            (
                "saturated_steps_fraction = 0.01",
                "saturated_steps_fraction = 1.0",
                "gain_margin.saturated_steps_fraction",
            ),
            (
                "scale = { from = 0.1, to = 10.0, steps = 7, log = true }",
                "scale = { from = 0.1, to = 10.0, steps = 100, log = true }",
                "gain_margin",
            ),
        ] {
            let e = Study::parse(&gm.replacen(old, new, 1), Path::new("studies/x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("field `{field}`")), "{e}");
        }
        let s = Study::parse(SG, Path::new("studies/x.toml")).unwrap();
        assert_eq!(s.epsilon_n(), Some(0.5));
        assert_eq!(s.grid_points(), 26);
        let s = Study::parse(
            &SG.replacen("epsilon_n = 0.5", "epsilon_n = 0.25", 1),
            Path::new("studies/x.toml"),
        )
        .unwrap();
        assert_eq!(s.epsilon_n(), Some(0.25));
    }
}
