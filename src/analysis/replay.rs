//! Any instance of a batch, run again alone: the same sampled platform, the same
//! noise stream, the same arithmetic.
//!
//! Instance `i` of a Monte Carlo run is a pure function of the study, the sampler's
//! point `u_i = S(seed, i, N)` in the unit hypercube (for the Latin hypercube also of
//! the instance count `N`, whose strata are keyed permutations), and the counter-based
//! hash that draws its sensor noise from `(seed, i, leg, step)`
//! ([`crate::study::uncertainty::MonteCarlo::instance`], [`crate::model::rng`]). Its run
//! is the study's controller (at a sweep's or gain study's point, that point's gains
//! and run settings) over the study's set-points. [`locate`] rebuilds that
//! [`Scenario`] from the same inputs — the study, `--instances N`, `--seed`, the
//! point — and [`replay`] runs it through the `f32` kernel that the CPU backend runs
//! in its blocks of lanes ([`crate::kernel::run_instances`]); the lanes of a block do
//! not interact and no fused multiply-add is used, so the replay's metrics are the
//! batch's, bit for bit, for a batch run on the CPU backend (and on a GPU whose shader
//! gives the CPU's bits, as lavapipe does; see docs/guide.md, *Same answers*).
//!
//! ```
//! use hexrobust::analysis::replay::{locate, replay, Which};
//! use hexrobust::kernel::Record;
//! let study = hexrobust::study::Study::load(std::path::Path::new("studies/robustness.toml")).unwrap();
//! let sp = study.setpoints().unwrap().truncated(50);
//! let which = Which { instance: 3, point: None, controller: Some("smc"), instances: Some(8), seed: None };
//! let r = locate(&study, &sp, &which).unwrap();
//! assert_eq!(r.scenario.instance.index, 3);
//! let (metrics, trace) = replay(&r, &sp, Record::Every);
//! assert_eq!(trace.steps.len(), 50);
//! assert!(metrics.mean_abs_error_sum_mm.is_finite());
//! ```

use crate::analysis::gain_study;
use crate::analysis::montecarlo::{with_overrides, McError};
use crate::kernel::{self, metrics::RunMetrics, Record, Scenario, Trace};
use crate::model::trajectory::Setpoints;
use crate::study::Study;

/// Which instance to replay, as the command line names it.
#[derive(Clone, Copy, Debug)]
pub struct Which<'a> {
    /// The instance's index in the run (`instance` in `instances.csv`).
    pub instance: u64,
    /// The sweep's or gain study's point (`point` in a gain study's `instances.csv`,
    /// `point-NNN` of a sweep); `None` for a plain Monte Carlo study.
    pub point: Option<usize>,
    /// The controller, by name; a gain study's point names its own.
    pub controller: Option<&'a str>,
    /// The run's `--instances` and `--seed`, when it overrode the study's.
    pub instances: Option<u64>,
    pub seed: Option<u32>,
}

/// An instance located in its run: what [`replay`] runs.
#[derive(Clone, Debug)]
pub struct Located {
    pub scenario: Scenario,
    /// The controller's name in the study.
    pub controller: String,
    pub instance: u64,
    pub point: Option<usize>,
    /// The instance's sampled values, in `instances.csv`'s column order.
    pub values: Vec<f64>,
    /// The sampled columns' names, as `instances.csv` names them
    /// ([`crate::study::uncertainty::MonteCarlo::csv_columns`]).
    pub columns: Vec<String>,
    /// The run's instance count `N` (the sampler is built for it).
    pub instances: u64,
}

fn refuse(study: &Study, message: String) -> McError {
    McError::Study(format!("{}: {message}", study.source.display()))
}

/// The instance `which` names in a run of `study` over `sp`: its platform, drawn as
/// the batch drew it, and its run (the controller, at the point's gains).
pub fn locate(study: &Study, sp: &Setpoints, which: &Which) -> Result<Located, McError> {
    if study.montecarlo.is_none() {
        return Err(refuse(
            study,
            "--instance: the study has no [montecarlo] table, so it has no instances; leave --instance out to trace the nominal platform".into(),
        ));
    }
    let is_grid = study.gain_study.is_some() || !study.sweep.is_empty();
    if which.point.is_some() && !is_grid {
        return Err(refuse(
            study,
            "--point: the study has no [sweep] or gain-study section, so it has no points; leave --point out"
                .into(),
        ));
    }
    if is_grid && which.point.is_none() {
        let what = if study.gain_study.is_some() {
            "gain study"
        } else {
            "sweep"
        };
        return Err(refuse(
            study,
            format!("--instance: a {what} runs every instance at every point; name one with --point P (the `point` column of its instances.csv, or the NNN of point-NNN/)"),
        ));
    }
    let mc = with_overrides(study, which.instances, which.seed)?;
    let study = study.with_montecarlo(mc.clone());
    if which.instance >= mc.instances {
        return Err(refuse(
            &study,
            format!(
                "--instance {}: the run has instances 0 to {} (give --instances N if the run was made with it)",
                which.instance,
                mc.instances - 1
            ),
        ));
    }
    let (point_study, run, controller) = if let Some(gs) = &study.gain_study {
        let p = which.point.unwrap_or(0);
        let analysis = gain_study::analysis(&study, gs, sp)?;
        let mut points = gain_study::points(&study, gs, analysis.as_ref());
        if p >= points.len() {
            return Err(refuse(
                &study,
                format!("--point {p}: the gain study has points 0 to {}", points.len() - 1),
            ));
        }
        let point = points.swap_remove(p);
        if let Some(c) = which.controller.filter(|c| *c != point.controller) {
            return Err(refuse(
                &study,
                format!(
                    "--controller {c}: point {p} runs the controller `{}`; leave --controller out or name that one",
                    point.controller
                ),
            ));
        }
        (study.clone(), point.run, point.controller)
    } else {
        let point_study = match which.point {
            Some(p) => {
                let grid = crate::study::uncertainty::grid(&study.sweep);
                let values = grid.get(p).ok_or_else(|| {
                    refuse(
                        &study,
                        format!("--point {p}: the sweep has points 0 to {}", grid.len() - 1),
                    )
                })?;
                let s = study
                    .sweep_point(values)
                    .map_err(|e| McError::Study(e.to_string()))?;
                let mc = with_overrides(&s, which.instances, which.seed)?;
                s.with_montecarlo(mc)
            }
            None => study.clone(),
        };
        let named = match (which.controller, point_study.controllers.as_slice()) {
            (None, [one]) => one,
            (name, _) => point_study
                .pick(name, None)
                .map_err(|e| refuse(&point_study, format!("--controller: {e}")))?,
        };
        (
            point_study.clone(),
            point_study.run_spec(named),
            named.name.clone(),
        )
    };
    let mc = point_study
        .montecarlo
        .as_ref()
        .expect("checked above: the study has [montecarlo]");
    let sampler = mc.sampler(mc.instances)?;
    let (instance, values) = mc.instance(&sampler, &point_study.nominal_instance(), which.instance);
    Ok(Located {
        scenario: Scenario { run, instance },
        controller,
        instance: which.instance,
        point: which.point,
        values,
        columns: mc.csv_columns(),
        instances: mc.instances,
    })
}

/// Runs a located instance through `sp` on the CPU in `f32`, the CPU backend's
/// arithmetic, recording its time series as asked.
pub fn replay(located: &Located, sp: &Setpoints, record: Record) -> (RunMetrics, Trace) {
    kernel::simulate::<f32>(&located.scenario, sp, record)
}

/// The scenario of instance `index` of a Monte Carlo run (no sweep, no gain study)
/// under the study's controller `c` (its place in `study.controllers`), with the run's
/// settings `mc` and the sampler built for them.
pub fn scenario_of(
    study: &Study,
    mc: &crate::study::uncertainty::MonteCarlo,
    sampler: &crate::study::sampling::Sampler,
    c: usize,
    index: u64,
) -> Scenario {
    let (instance, _) = mc.instance(sampler, &study.nominal_instance(), index);
    Scenario {
        run: study.run_spec(&study.controllers[c]),
        instance,
    }
}

/// What the reports draw of a replayed instance: the duty and the sliding variable of
/// each leg at every control step, and the platform's z error at the 50 Hz frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    /// Control step times (s).
    pub t_s: Vec<f64>,
    /// Each leg's duty (fraction of full duty), per control step.
    pub duty: Vec<[f64; 6]>,
    /// Each leg's sliding variable s (mm/s), per control step; zero under PI.
    pub s_mm_s: Vec<[f64; 6]>,
    /// `(t, z − z_d)` (s, mm) at the frames where forward kinematics converged.
    pub z_error_mm: Vec<(f64, f64)>,
}

impl Series {
    /// The series of a trace recorded at every control step.
    pub fn of(trace: &Trace) -> Series {
        let mut out = Series::default();
        for st in &trace.steps {
            out.t_s.push(st.t_s);
            out.duty.push(st.duty);
            out.s_mm_s.push(st.s_mm_s);
            if let Some(p) = st.pose {
                out.z_error_mm.push((st.t_s, p[2] - st.pose_d[2]));
            }
        }
        out
    }
}

/// The worst instance of one failure spec under one controller, replayed.
#[derive(Clone, Debug, PartialEq)]
pub struct SpecWorst {
    /// The spec's place in the study's list, and the controller's.
    pub spec: usize,
    pub controller: usize,
    pub instance: u64,
    /// The spec's metric on that instance.
    pub value: f64,
    pub series: Series,
}

/// For each failure spec and controller, the instance of `rows` furthest on the
/// failing side of the spec (the largest metric for `above`, the smallest for
/// `below`, over the runs that finished), replayed at every control step as the batch
/// ran it. Each distinct (controller, instance) is replayed once.
pub fn spec_worst(
    study: &Study,
    mc: &crate::study::uncertainty::MonteCarlo,
    rows: &[crate::analysis::montecarlo::Row],
    sp: &Setpoints,
) -> Result<Vec<SpecWorst>, McError> {
    use rayon::prelude::*;
    let sampler = mc.sampler(mc.instances)?;
    let mut picks = Vec::new();
    for (i, spec) in mc.specs.iter().enumerate() {
        let Some(m) = crate::analysis::montecarlo::metric_index(&spec.metric) else {
            continue;
        };
        let sign = if spec.below.is_some() { -1.0 } else { 1.0 };
        for c in 0..study.controllers.len() {
            let worst = rows
                .iter()
                .filter(|r| r.metric(c, m).is_finite())
                .max_by(|a, b| (sign * a.metric(c, m)).total_cmp(&(sign * b.metric(c, m))));
            if let Some(r) = worst {
                picks.push((i, c, r.index, r.metric(c, m)));
            }
        }
    }
    let mut jobs: Vec<(usize, u64)> = picks.iter().map(|p| (p.1, p.2)).collect();
    jobs.sort_unstable();
    jobs.dedup();
    let series: Vec<Series> = jobs
        .par_iter()
        .map(|&(c, index)| {
            let sc = scenario_of(study, mc, &sampler, c, index);
            Series::of(&kernel::simulate::<f32>(&sc, sp, Record::Every).1)
        })
        .collect();
    Ok(picks
        .into_iter()
        .map(|(spec, controller, instance, value)| {
            let j = jobs
                .binary_search(&(controller, instance))
                .expect("replayed above");
            SpecWorst {
                spec,
                controller,
                instance,
                value,
                series: series[j].clone(),
            }
        })
        .collect())
}

/// How many instances the ensemble bands replay per controller, at most: the first of
/// the run's rows.
pub const BAND_INSTANCES: usize = 64;

/// The p5, p50 and p95 over an ensemble of replayed instances, frame by frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Bands {
    /// The controller's place in the study's list.
    pub controller: usize,
    /// The instances replayed (their runs finished), in row order.
    pub instances: Vec<u64>,
    /// Instances of the subsample left out because their run diverged.
    pub diverged: usize,
    /// Frame times (s).
    pub t_s: Vec<f64>,
    /// `[p5, p50, p95]` of the largest leg error `max_i |l_i − l_d,i|` (mm) per frame.
    pub leg_error_mm: Vec<[f64; 3]>,
    /// `[p5, p50, p95]` of the z error `z − z_d` (mm) per frame, over the instances
    /// whose forward kinematics converged at it (NaN where none did).
    pub z_error_mm: Vec<[f64; 3]>,
    /// Frame values missing because forward kinematics did not converge there.
    pub fk_missing: usize,
}

fn p5_50_95(v: &mut [f64]) -> [f64; 3] {
    if v.is_empty() {
        return [f64::NAN; 3];
    }
    v.sort_unstable_by(f64::total_cmp);
    let q = |p| crate::analysis::stats::quantile_sorted(v, p);
    [q(0.05), q(0.5), q(0.95)]
}

/// The bands of each controller over the first `k` rows whose run under it finished
/// (of the first `k` rows), replayed at the 50 Hz frames as the batch ran them.
pub fn ensemble_bands(
    study: &Study,
    mc: &crate::study::uncertainty::MonteCarlo,
    rows: &[crate::analysis::montecarlo::Row],
    sp: &Setpoints,
    k: usize,
) -> Result<Vec<Bands>, McError> {
    use rayon::prelude::*;
    let sampler = mc.sampler(mc.instances)?;
    let subsample = &rows[..k.min(rows.len())];
    let mut out = Vec::new();
    for c in 0..study.controllers.len() {
        let kept: Vec<u64> = subsample
            .iter()
            .filter(|r| !r.runs[c].diverged)
            .map(|r| r.index)
            .collect();
        let traces: Vec<Trace> = kept
            .par_iter()
            .map(|&i| kernel::simulate::<f32>(&scenario_of(study, mc, &sampler, c, i), sp, Record::Frames).1)
            .collect();
        let frames = traces.first().map_or(0, |t| t.steps.len());
        let mut bands = Bands {
            controller: c,
            diverged: subsample.len() - kept.len(),
            instances: kept,
            t_s: Vec::with_capacity(frames),
            leg_error_mm: Vec::with_capacity(frames),
            z_error_mm: Vec::with_capacity(frames),
            fk_missing: 0,
        };
        for f in 0..frames {
            bands.t_s.push(traces[0].steps[f].t_s);
            let mut leg: Vec<f64> = traces
                .iter()
                .map(|t| t.steps[f].e_mm.iter().fold(0.0f64, |m, e| m.max(e.abs())))
                .collect();
            let mut z: Vec<f64> = traces
                .iter()
                .filter_map(|t| t.steps[f].pose.map(|p| p[2] - t.steps[f].pose_d[2]))
                .collect();
            bands.fk_missing += traces.len() - z.len();
            bands.leg_error_mm.push(p5_50_95(&mut leg));
            bands.z_error_mm.push(p5_50_95(&mut z));
        }
        out.push(bands);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::montecarlo::{self, metric_values};
    use crate::engine::BackendChoice;
    use std::path::Path;

    fn study(path: &str) -> Study {
        Study::load(Path::new(path)).unwrap()
    }

    /// Every replayed instance gives the batch's metrics, bit for bit, under every
    /// controller: the batch runs 48-lane blocks (AVX2 where the CPU has it), the
    /// replay one instance alone.
    #[test]
    fn a_replayed_instance_gives_the_batch_metrics_bit_for_bit() {
        let s = study("studies/robustness.toml");
        let mut mc = s.montecarlo.clone().unwrap();
        mc.instances = 11;
        let s = s.with_montecarlo(mc.clone());
        let sp = s.setpoints().unwrap().truncated(600);
        let out = montecarlo::simulate(&s, &mc, &sp, 11, 0..11, BackendChoice::Cpu, None, |_| {}).unwrap();
        for row in &out.rows {
            for (c, named) in s.controllers.iter().enumerate() {
                let which = Which {
                    instance: row.index,
                    point: None,
                    controller: Some(&named.name),
                    instances: None,
                    seed: None,
                };
                let r = locate(&s, &sp, &which).unwrap();
                assert_eq!(r.values, row.values, "instance {}: sampled values", row.index);
                let (m, _) = replay(&r, &sp, Record::None);
                let got = metric_values(&m);
                for (k, (a, b)) in got.iter().zip(&row.runs[c].metrics).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits(),
                        "instance {} under {}: metric {} replayed {a:?}, batch {b:?}",
                        row.index,
                        named.name,
                        montecarlo::METRICS[k]
                    );
                }
            }
        }
    }

    /// A gain study's point is replayed with the point's run (its η, band and start),
    /// and the instance as every point drew it.
    #[test]
    fn a_gain_study_point_is_replayed_with_its_own_run() {
        let s = study("studies/switching_gain.toml");
        let sp = s.setpoints().unwrap().truncated(300);
        let gs = s.gain_study.clone().unwrap();
        let ex =
            gain_study::execute(&s, &gs, &sp, Some(3), None, BackendChoice::Cpu, None, |_, _| {}).unwrap();
        for p in [0, ex.run.points.len() - 1] {
            let pr = &ex.run.points[p];
            for rec in &pr.records {
                let which = Which {
                    instance: rec.index,
                    point: Some(p),
                    controller: None,
                    instances: Some(3),
                    seed: None,
                };
                let r = locate(&s, &sp, &which).unwrap();
                assert_eq!(r.controller, pr.point.controller);
                assert_eq!(r.scenario.run, pr.point.run, "point {p}");
                let (m, _) = replay(&r, &sp, Record::None);
                let got = metric_values(&m);
                for (k, (a, b)) in got.iter().zip(&rec.metrics).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits(),
                        "point {p} instance {}: metric {} replayed {a:?}, batch {b:?}",
                        rec.index,
                        montecarlo::METRICS[k]
                    );
                }
                assert_eq!(m.band, rec.band, "point {p} instance {}", rec.index);
            }
        }
    }

    /// A sweep's point is replayed with the point's gains: the swept controller's
    /// metrics at each point are the batch's, bit for bit.
    #[test]
    fn a_sweep_point_is_replayed_with_its_gains() {
        let s = study("tests/fixtures/super_twisting_sweep.toml");
        let sp = s.setpoints().unwrap().truncated(400);
        let mut seen = 0;
        crate::analysis::sweep::run(&s, &sp, Some(3), None, BackendChoice::Cpu, None, |p| {
            for row in &p.outcome.rows {
                let which = Which {
                    instance: row.index,
                    point: Some(p.point),
                    controller: Some("stw"),
                    instances: Some(3),
                    seed: None,
                };
                let r = locate(&s, &sp, &which).unwrap();
                let c = p.study.controllers.iter().position(|c| c.name == "stw").unwrap();
                assert_eq!(
                    r.scenario.run,
                    p.study.run_spec(&p.study.controllers[c]),
                    "point {}",
                    p.point
                );
                let got = metric_values(&replay(&r, &sp, Record::None).0);
                for (k, (a, b)) in got.iter().zip(&row.runs[c].metrics).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits(),
                        "point {} instance {}: metric {} replayed {a:?}, batch {b:?}",
                        p.point,
                        row.index,
                        montecarlo::METRICS[k]
                    );
                }
                seen += 1;
            }
            Ok::<(), McError>(())
        })
        .unwrap();
        assert_eq!(seen, 2 * 3, "two points of three instances");
    }

    /// Out-of-range and missing names are refused with the fix.
    #[test]
    fn bad_instances_and_points_are_refused_by_name() {
        let s = study("studies/robustness.toml");
        let sp = s.setpoints().unwrap().truncated(10);
        let w = |instance, point, controller| Which {
            instance,
            point,
            controller,
            instances: Some(5),
            seed: None,
        };
        let e = locate(&s, &sp, &w(5, None, Some("smc"))).unwrap_err().to_string();
        assert!(e.contains("--instance 5: the run has instances 0 to 4"), "{e}");
        let e = locate(&s, &sp, &w(1, Some(0), Some("smc")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--point: the study has no [sweep]"), "{e}");
        let e = locate(&s, &sp, &w(1, None, None)).unwrap_err().to_string();
        assert!(
            e.contains("--controller: name a controller") && e.contains("pi (pi), smc (smc)"),
            "{e}"
        );
        let e = locate(&s, &sp, &w(1, None, Some("nope")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("--controller"), "{e}");
        let g = study("studies/switching_gain.toml");
        let e = locate(&g, &sp, &w(1, None, None)).unwrap_err().to_string();
        assert!(e.contains("name one with --point P"), "{e}");
        let p = study("studies/paper.toml");
        let e = locate(&p, &sp, &w(1, None, Some("smc"))).unwrap_err().to_string();
        assert!(e.contains("has no [montecarlo]"), "{e}");
    }
}
