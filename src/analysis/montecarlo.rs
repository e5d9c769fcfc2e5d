//! Monte Carlo robustness studies: sampled platforms, each under both controllers
//! (paired), their per-instance metrics, and the statistics a design review needs.
//!
//! Instance i's plant is drawn from the study's `[uncertainty]` at the sampler's point
//! i (a pure function of the seed and i), and runs under PI and under SMC, so every
//! comparison is paired. The rows are kept (sampled values and metrics, 8 bytes each:
//! about `(columns + 2·metrics) · 8` bytes per instance) because quantiles, rank
//! correlations and the merge of shards need them; they are written to
//! `instances.csv` with shortest round-trip formatting, so statistics computed from
//! the file are the statistics of the run, bit for bit.

use crate::analysis::stats;
use crate::engine::{self, BackendChoice};
use crate::kernel::metrics::RunMetrics;
use crate::model::controller::Law;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::MonteCarlo;
use crate::study::Study;
use serde_json::{json, Value};
use std::path::Path;

/// Why a Monte Carlo run or its files failed.
#[derive(Debug, thiserror::Error)]
pub enum McError {
    #[error(transparent)]
    Sampling(#[from] crate::study::sampling::SamplingError),
    #[error(transparent)]
    Gpu(#[from] crate::engine::gpu::GpuError),
    #[error(transparent)]
    Engine(#[from] engine::EngineError),
    /// A study that cannot be run as asked (the message names the file and field).
    #[error("{0}")]
    Study(String),
    #[error("{}: {message}", path.display())]
    File {
        path: std::path::PathBuf,
        message: String,
    },
}

type Result<T> = std::result::Result<T, McError>;

fn file_err(path: &Path, message: impl std::fmt::Display) -> McError {
    McError::File {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

pub use crate::kernel::metrics::METRICS;

/// Metrics that get convergence curves and rank correlations in the report.
pub const HEADLINE: &[&str] = &[
    "mean_abs_error_sum_mm",
    "peak_leg_error_mm",
    "mean_power_w",
    "focus_yield",
    "max_pose_error_z_mm",
];

/// The metrics of one run in [`METRICS`] order; NaN throughout for a diverged run,
/// whose partial sums would mislead.
pub fn metric_values(m: &RunMetrics) -> Vec<f64> {
    crate::kernel::metrics::Metric::ALL
        .iter()
        .map(|k| k.read(m))
        .collect()
}

/// One sampled platform and what both controllers made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub index: u64,
    /// Sampled values, in [`MonteCarlo::columns`] order.
    pub values: Vec<f64>,
    /// [`METRICS`] under PI and under SMC.
    pub metrics: [Vec<f64>; 2],
    pub diverged: [bool; 2],
}

/// How a Monte Carlo run went.
#[derive(Debug)]
pub struct Outcome {
    pub rows: Vec<Row>,
    pub backends: Vec<String>,
    pub notices: Vec<String>,
    /// The instance count at which the target half-width was reached, if it was.
    pub stopped_early_at: Option<u64>,
}

/// How a run went: where it ran, how long it took, whether it stopped early; a merged
/// run also lists the shards it came from. `summary.json` carries it as `run`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunInfo {
    /// The backends, in the order they ran (", then " between them).
    pub engine: String,
    pub seconds: f64,
    pub stopped_early_at: Option<u64>,
    pub control_steps: usize,
    pub duration_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_from: Option<Vec<String>>,
}

impl RunInfo {
    /// The record of `outcome`, which took `seconds` over `setpoints`.
    pub fn of(outcome: &Outcome, seconds: f64, setpoints: &Setpoints, dt_s: f64) -> RunInfo {
        RunInfo {
            engine: outcome.backends.join(", then "),
            seconds,
            stopped_early_at: outcome.stopped_early_at,
            control_steps: setpoints.len(),
            duration_s: (setpoints.len() - 1) as f64 * dt_s,
            merged_from: None,
        }
    }
}

/// The study's Monte Carlo settings with an instance count and a seed given in place
/// of its own (the CLI's `--instances` and `--seed`).
pub fn with_overrides(study: &Study, instances: Option<u64>, seed: Option<u32>) -> Result<MonteCarlo> {
    let mut mc = study.montecarlo.clone().ok_or_else(|| {
        McError::Study(format!(
            "{}: the study has no [montecarlo] table",
            study.source.display()
        ))
    })?;
    if let Some(n) = instances {
        mc.instances = n;
    }
    if let Some(s) = seed {
        mc.seed = s;
    }
    Ok(mc)
}

/// The worst instance of each controller (by [`analyse`]'s `worst_instance`), run
/// again on the CPU in `f64` for its time series at the 50 Hz frames.
pub fn worst_traces(
    study: &Study,
    mc: &MonteCarlo,
    setpoints: &Setpoints,
    summary: &Value,
) -> Result<Vec<(Law, u64, crate::kernel::Trace)>> {
    let sampler = mc.sampler(mc.instances)?;
    let mut worst = Vec::new();
    for kind in Law::PI_SMC {
        if let Some(i) = summary["worst_instance"][kind.name()]["instance"].as_u64() {
            let (instance, _) = mc.instance(&sampler, &study.nominal_instance(), i);
            let scenario = crate::kernel::Scenario {
                run: study.run_spec(study.pi_smc()[kind as usize]),
                instance,
            };
            let trace = crate::kernel::simulate::<f64>(&scenario, setpoints, crate::kernel::Record::Frames).1;
            worst.push((kind, i, trace));
        }
    }
    Ok(worst)
}

/// Runs instances `range` of an `n`-instance study under both controllers.
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    n: u64,
    range: std::ops::Range<u64>,
    choice: BackendChoice,
    adapter: Option<&str>,
    mut progress: impl FnMut(u64),
) -> Result<Outcome> {
    let sampler = mc.sampler(n)?;
    let nominal = study.nominal_instance();
    let runs = study.pi_smc().map(|c| study.run_spec(c));
    let mut backends: Vec<engine::Fallible> = Vec::new();
    let mut notices = Vec::new();
    let mut selector = engine::Selector::new(choice, adapter);
    for run in &runs {
        let (b, notice) = selector.backend(run, sp)?;
        notices.extend(notice);
        backends.push(engine::Fallible::cpu_under_auto(b, choice, run, sp));
    }
    notices.dedup();
    let target = mc.target.as_ref();
    let target_idx = target.map(|t| {
        (
            METRICS.iter().position(|m| *m == t.metric).unwrap(),
            usize::from(t.controller == "smc"),
        )
    });
    let mut batch = backends.iter().map(|b| b.batch_size()).min().unwrap() as u64;
    if target.is_some() {
        batch = batch.min(mc.check_every);
    }
    let mut rows = Vec::with_capacity((range.end - range.start) as usize);
    let mut welford = stats::Welford::default();
    let mut next_check = range.start + mc.check_every;
    let mut stopped_early_at = None;
    let mut i = range.start;
    while i < range.end {
        let end = (i + batch).min(range.end);
        let (instances, values): (Vec<_>, Vec<_>) =
            (i..end).map(|k| mc.instance(&sampler, &nominal, k)).unzip();
        let mut metrics: [Vec<RunMetrics>; 2] = [Vec::new(), Vec::new()];
        for c in 0..2 {
            metrics[c] = backends[c].run_batch(&instances, i - range.start)?;
        }
        for (j, v) in values.into_iter().enumerate() {
            let row = Row {
                index: i + j as u64,
                values: v,
                metrics: [metric_values(&metrics[0][j]), metric_values(&metrics[1][j])],
                diverged: [metrics[0][j].diverged, metrics[1][j].diverged],
            };
            if let Some((m, c)) = target_idx {
                let x = row.metrics[c][m];
                if x.is_finite() {
                    welford.add(x);
                }
            }
            rows.push(row);
        }
        i = end;
        progress(i - range.start);
        if let (Some(t), true) = (target, i >= next_check) {
            next_check = i + mc.check_every;
            if let Some(hw) = welford.ci_half_width() {
                let goal = t
                    .ci_half_width
                    .unwrap_or_else(|| t.relative_ci_half_width.unwrap_or(0.0) * welford.mean.abs());
                if hw <= goal {
                    stopped_early_at = Some(i);
                    break;
                }
            }
        }
    }
    let mut names: Vec<String> = Vec::new();
    for b in &backends {
        for n in &b.backends {
            if names.last() != Some(n) {
                names.push(n.clone());
            }
        }
        notices.extend(b.notices.iter().cloned());
    }
    names.dedup();
    Ok(Outcome {
        rows,
        backends: names,
        notices,
        stopped_early_at,
    })
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// The columns of `instances.csv`.
pub fn csv_header(mc: &MonteCarlo) -> Vec<String> {
    let mut h = vec!["instance".to_string(), "controller".to_string()];
    h.extend(mc.columns());
    h.extend(METRICS.iter().map(|m| m.to_string()));
    h.extend(mc.specs.iter().map(|s| format!("fails_{}", slug(&s.name))));
    h.push("diverged".into());
    h
}

/// Writes `instances.csv`: one row per instance and controller, loadable by pandas
/// or polars as is (NaN for the metrics of a diverged run).
pub fn write_csv(path: &Path, mc: &MonteCarlo, rows: &[Row]) -> Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(|e| file_err(path, format!("cannot create: {e}")))?;
    w.write_record(csv_header(mc)).map_err(|e| file_err(path, e))?;
    for r in rows {
        for (c, kind) in Law::PI_SMC.iter().enumerate() {
            let mut rec = vec![r.index.to_string(), kind.name().to_string()];
            rec.extend(r.values.iter().map(|v| format!("{v:?}")));
            rec.extend(r.metrics[c].iter().map(|v| {
                if v.is_nan() {
                    "NaN".to_string()
                } else {
                    format!("{v:?}")
                }
            }));
            for s in &mc.specs {
                let k = METRICS.iter().position(|m| *m == s.metric).unwrap();
                rec.push(u8::from(r.diverged[c] || s.fails(r.metrics[c][k])).to_string());
            }
            rec.push(u8::from(r.diverged[c]).to_string());
            w.write_record(&rec).map_err(|e| file_err(path, e))?;
        }
    }
    w.flush().map_err(|e| file_err(path, e))?;
    Ok(())
}

/// Reads `instances.csv` back into rows (for `merge`).
pub fn read_csv(path: &Path, mc: &MonteCarlo) -> Result<Vec<Row>> {
    let mut r = csv::Reader::from_path(path).map_err(|e| file_err(path, format!("cannot read: {e}")))?;
    let header: Vec<String> = r
        .headers()
        .map_err(|e| file_err(path, e))?
        .iter()
        .map(String::from)
        .collect();
    if header != csv_header(mc) {
        return Err(file_err(
            path,
            "its columns are not this study's (was it written by another study or version?)",
        ));
    }
    let nv = mc.columns().len();
    let mut rows: Vec<Row> = Vec::new();
    for (line, rec) in r.records().enumerate() {
        let row = line + 2;
        let rec = rec.map_err(|e| file_err(path, format!("row {row}: {e}")))?;
        let num = |s: &str| -> Result<f64> {
            s.parse::<f64>()
                .map_err(|_| file_err(path, format!("row {row}: `{s}` is not a number")))
        };
        let index: u64 = rec[0]
            .parse()
            .map_err(|_| file_err(path, format!("row {row}: bad instance number")))?;
        let c = match &rec[1] {
            "pi" => 0,
            "smc" => 1,
            other => return Err(file_err(path, format!("row {row}: unknown controller `{other}`"))),
        };
        let values: Vec<f64> = (0..nv).map(|k| num(&rec[2 + k])).collect::<Result<_>>()?;
        let metrics: Vec<f64> = (0..METRICS.len())
            .map(|k| num(&rec[2 + nv + k]))
            .collect::<Result<_>>()?;
        let diverged = &rec[rec.len() - 1] == "1";
        if c == 0 {
            if let Some(prev) = rows.last().filter(|r| r.metrics[1].is_empty()) {
                return Err(file_err(
                    path,
                    format!("row {row}: instance {} has a pi row but no smc row", prev.index),
                ));
            }
            rows.push(Row {
                index,
                values,
                metrics: [metrics, Vec::new()],
                diverged: [diverged, false],
            });
        } else {
            let last = rows
                .last_mut()
                .filter(|r| r.index == index && r.metrics[1].is_empty());
            let Some(last) = last else {
                return Err(file_err(
                    path,
                    format!("row {row}: the smc row does not follow its pi row"),
                ));
            };
            last.metrics[1] = metrics;
            last.diverged[1] = diverged;
        }
    }
    if let Some(last) = rows.last().filter(|r| r.metrics[1].is_empty()) {
        return Err(file_err(
            path,
            format!(
                "instance {} has a pi row but no smc row: the file is cut short",
                last.index
            ),
        ));
    }
    Ok(rows)
}

fn column(rows: &[Row], c: usize, m: usize) -> Vec<f64> {
    rows.iter().map(|r| r.metrics[c][m]).collect()
}

/// Every statistic of the study, as `summary.json` holds it.
pub fn analyse(study: &Study, mc: &MonteCarlo, rows: &[Row]) -> Value {
    let n = rows.len() as u64;
    let mut controllers = serde_json::Map::new();
    for (c, kind) in Law::PI_SMC.iter().enumerate() {
        let mut metrics = serde_json::Map::new();
        for (m, name) in METRICS.iter().enumerate() {
            metrics.insert(name.to_string(), json!(stats::summarize(&column(rows, c, m))));
        }
        let diverged = rows.iter().filter(|r| r.diverged[c]).count() as u64;
        let failures: Vec<Value> = mc
            .specs
            .iter()
            .map(|s| {
                let m = METRICS.iter().position(|x| *x == s.metric).unwrap();
                let k = rows
                    .iter()
                    .filter(|r| r.diverged[c] || s.fails(r.metrics[c][m]))
                    .count() as u64;
                json!({"spec": s.name, "metric": s.metric, "above": s.above, "below": s.below,
                       "failures": k, "instances": n, "probability": k as f64 / n.max(1) as f64,
                       "ci95": stats::clopper_pearson(k, n, 0.95)})
            })
            .collect();
        let mut corr = serde_json::Map::new();
        for name in HEADLINE {
            let m = METRICS.iter().position(|x| x == name).unwrap();
            let ys = column(rows, c, m);
            let mut per = serde_json::Map::new();
            for (d, col) in mc.columns().iter().enumerate() {
                let (xs, yv): (Vec<f64>, Vec<f64>) = rows
                    .iter()
                    .zip(&ys)
                    .filter(|(_, y)| y.is_finite())
                    .map(|(r, y)| (r.values[d], *y))
                    .unzip();
                per.insert(col.clone(), json!(stats::spearman(&xs, &yv)));
            }
            corr.insert(name.to_string(), Value::Object(per));
        }
        let mut conv = serde_json::Map::new();
        for name in HEADLINE {
            let m = METRICS.iter().position(|x| x == name).unwrap();
            let ys: Vec<f64> = column(rows, c, m).into_iter().filter(|v| v.is_finite()).collect();
            conv.insert(
                name.to_string(),
                json!(stats::convergence(&ys, &stats::checkpoints(ys.len()))),
            );
        }
        controllers.insert(
            kind.name().into(),
            json!({
                "metrics": metrics,
                "failures": failures,
                "diverged": {"count": diverged, "instances": n, "probability": diverged as f64 / n.max(1) as f64,
                             "ci95": stats::clopper_pearson(diverged, n, 0.95)},
                "rank_correlation": corr,
                "convergence": conv,
            }),
        );
    }
    let mut paired = serde_json::Map::new();
    for (m, name) in METRICS.iter().enumerate() {
        let d: Vec<f64> = rows.iter().map(|r| r.metrics[1][m] - r.metrics[0][m]).collect();
        paired.insert(name.to_string(), json!(stats::summarize(&d)));
    }
    let e = METRICS
        .iter()
        .position(|x| *x == "mean_abs_error_sum_mm")
        .unwrap();
    let both: Vec<&Row> = rows
        .iter()
        .filter(|r| r.metrics[0][e].is_finite() && r.metrics[1][e].is_finite())
        .collect();
    let wins = both.iter().filter(|r| r.metrics[1][e] < r.metrics[0][e]).count() as u64;
    let worst = Law::PI_SMC.iter().enumerate().map(|(c, kind)| {
        let w = rows
            .iter()
            .filter(|r| r.metrics[c][e].is_finite())
            .max_by(|a, b| a.metrics[c][e].total_cmp(&b.metrics[c][e]));
        (
            kind.name().to_string(),
            json!(w.map(|r| json!({"instance": r.index, "mean_abs_error_sum_mm": r.metrics[c][e]}))),
        )
    });
    json!({
        "study": study.name,
        "source": study.source,
        "instances": n,
        "sampler": mc.sampler,
        "seed": mc.seed,
        "parameters": mc.params,
        "columns": mc.columns(),
        "controllers": controllers,
        "paired_difference_smc_minus_pi": paired,
        "smc_win_rate": {"metric": "mean_abs_error_sum_mm", "wins": wins, "instances": both.len(),
                         "rate": wins as f64 / (both.len().max(1)) as f64,
                         "ci95": stats::clopper_pearson(wins, both.len() as u64, 0.95)},
        "worst_instance": serde_json::Map::from_iter(worst),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::sampling::Distribution;
    use std::path::Path;

    fn robustness() -> (Study, MonteCarlo) {
        let s = Study::parse(
            include_str!("../../studies/robustness.toml"),
            Path::new("studies/robustness.toml"),
        )
        .unwrap();
        let mc = s.montecarlo.clone().unwrap();
        (s, mc)
    }

    /// Diverging instances are flagged, count as failures and in their own column,
    /// and the run goes on to the end.
    #[test]
    fn diverging_instances_are_flagged_counted_and_do_not_end_the_run() {
        let (study, mut mc) = robustness();
        // bypass validation on purpose: a damping that can be negative runs away
        let p = mc
            .params
            .iter_mut()
            .find(|p| p.name == "actuator.damping_n_s_per_m")
            .unwrap();
        p.distribution = Distribution::Uniform {
            lo: -2.0e5,
            hi: 2.0e5,
        };
        p.per_leg = false; // one value for all legs: about half the platforms run away
        mc.instances = 16;
        let sp = study.setpoints().unwrap().truncated(300);
        let out = simulate(&study, &mc, &sp, 16, 0..16, BackendChoice::Cpu, None, |_| {}).unwrap();
        assert_eq!(out.rows.len(), 16, "every instance reported");
        let diverged = out.rows.iter().filter(|r| r.diverged[0]).count();
        assert!(diverged > 0 && diverged < 16, "{diverged} of 16 diverged");
        for r in out.rows.iter().filter(|r| r.diverged[0]) {
            assert!(r.metrics[0].iter().all(|v| v.is_nan()));
        }
        let s = analyse(&study, &mc, &out.rows);
        assert_eq!(
            s["controllers"]["pi"]["diverged"]["count"].as_u64().unwrap(),
            diverged as u64
        );
        let fails = s["controllers"]["pi"]["failures"][0]["failures"]
            .as_u64()
            .unwrap();
        assert!(fails >= diverged as u64, "diverged runs fail every spec");
        let dir = std::env::temp_dir().join(format!("hexrobust-mc-div-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("instances.csv");
        write_csv(&csv, &mc, &out.rows).unwrap();
        let back = read_csv(&csv, &mc).unwrap();
        // NaN != NaN, so compare through the bits
        for (a, b) in back.iter().zip(&out.rows) {
            assert_eq!(a.index, b.index);
            assert_eq!(a.diverged, b.diverged);
            for c in 0..2 {
                let bits = |v: &Vec<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a.metrics[c]).len(), bits(&b.metrics[c]).len());
                for (x, y) in a.metrics[c].iter().zip(&b.metrics[c]) {
                    assert!(x == y || (x.is_nan() && y.is_nan()));
                }
            }
            assert_eq!(a.values, b.values, "sampled values round-trip exactly");
        }
        // cut at a row boundary, with the last instance's smc row or a middle one gone:
        // an error naming the instance, never a half row
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let without = |skip: usize| {
            let kept: Vec<&str> = lines
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != skip)
                .map(|(_, l)| *l)
                .collect();
            std::fs::write(&csv, kept.join("\n") + "\n").unwrap();
            read_csv(&csv, &mc).unwrap_err().to_string()
        };
        let e = without(lines.len() - 1);
        assert!(e.contains("instance 15 has a pi row but no smc row"), "{e}");
        let e = without(4); // instance 1's smc row
        assert!(e.contains("instance 1 has a pi row but no smc row"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    /// With a target half-width the run stops at the first check that reaches it.
    #[test]
    fn a_reached_target_stops_the_run_early() {
        let (study, mut mc) = robustness();
        mc.instances = 400;
        mc.check_every = 16;
        mc.target = Some(crate::study::uncertainty::Target {
            metric: "mean_power_w".into(),
            controller: "pi".into(),
            ci_half_width: None,
            relative_ci_half_width: Some(0.05),
        });
        let sp = study.setpoints().unwrap().truncated(200);
        let out = simulate(&study, &mc, &sp, 400, 0..400, BackendChoice::Cpu, None, |_| {}).unwrap();
        let n = out
            .stopped_early_at
            .expect("a 5 % interval on the mean power is reached long before 400");
        assert_eq!(n % 16, 0);
        assert_eq!(out.rows.len() as u64, n);
        let xs: Vec<f64> = out.rows.iter().map(|r| r.metrics[0][4]).collect();
        let w: stats::Welford = xs.iter().copied().collect();
        let mean = w.mean;
        assert!(w.ci_half_width().unwrap() <= 0.05 * mean);
        // and not one check earlier
        let prev: stats::Welford = xs[..xs.len() - 16].iter().copied().collect();
        assert!(n == 16 || prev.ci_half_width().unwrap() > 0.05 * prev.mean);
    }

    /// Instances and their metrics do not depend on the shard split or the backend batch.
    #[test]
    fn a_split_run_gives_the_same_rows() {
        let (study, mut mc) = robustness();
        mc.instances = 30;
        let sp = study.setpoints().unwrap().truncated(200);
        let whole = simulate(&study, &mc, &sp, 30, 0..30, BackendChoice::Cpu, None, |_| {})
            .unwrap()
            .rows;
        let mut parts = Vec::new();
        for r in [0..7, 7..19, 19..30] {
            parts.extend(
                simulate(&study, &mc, &sp, 30, r, BackendChoice::Cpu, None, |_| {})
                    .unwrap()
                    .rows,
            );
        }
        assert_eq!(whole, parts);
    }
}
