//! `hexrobust worst` and `hexrobust rare`: the worst platform of a study's box, and a
//! failure probability too small to sample plainly.

use crate::{setpoints_for, usage};
use anyhow::Result;
use hexrobust::analysis::montecarlo::{self, Row};
use hexrobust::analysis::{rare, worst_case};
use hexrobust::engine::BackendChoice;
use hexrobust::study::uncertainty::{MonteCarlo, Spec};
use hexrobust::study::Study;
use std::path::{Path, PathBuf};

/// What `worst` and `rare` share.
#[derive(clap::Args, Debug)]
pub struct Common {
    /// Override a study value before validation (repeatable), as for `run`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Cut the trajectory to its first SECONDS.
    #[arg(long, value_name = "SECONDS")]
    duration_s: Option<f64>,
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// Use the first adapter whose name contains this.
    #[arg(long)]
    adapter: Option<String>,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args, Debug)]
pub struct WorstArgs {
    /// The failure spec to search against [default: the study's first].
    #[arg(long)]
    spec: Option<String>,
    /// A controller to search under (repeatable) [default: every controller].
    #[arg(long = "controller")]
    controllers: Vec<String>,
    /// Members of the population (one engine batch per generation).
    #[arg(long, default_value_t = worst_case::Settings::default().population)]
    population: usize,
    /// Generations after the first population.
    #[arg(long, default_value_t = worst_case::Settings::default().generations)]
    generations: usize,
    #[arg(long, default_value_t = worst_case::Settings::default().seed)]
    seed: u32,
    /// Other noise draws the found and the sampled worst are run under.
    #[arg(long, default_value_t = worst_case::Settings::default().noise_replicates)]
    noise_replicates: u32,
    /// A report directory of this study (its `instances.csv`): the search starts from
    /// its worst instance and is compared with it.
    #[arg(long, value_name = "DIR")]
    against: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args, Debug)]
pub struct RareArgs {
    /// The failure spec [default: the study's first].
    #[arg(long)]
    spec: Option<String>,
    /// The controller [default: every controller, one estimate each].
    #[arg(long = "controller")]
    controllers: Vec<String>,
    /// Samples per level N.
    #[arg(long, default_value_t = rare::Settings::default().per_level)]
    per_level: usize,
    /// The conditional probability per level p0.
    #[arg(long, default_value_t = rare::Settings::default().p0)]
    p0: f64,
    #[arg(long, default_value_t = rare::Settings::default().max_levels)]
    max_levels: usize,
    #[arg(long, default_value_t = rare::Settings::default().seed)]
    seed: u32,
    /// Also run plain sampling of this many instances, for comparison.
    #[arg(long, value_name = "N")]
    plain: Option<u64>,
    #[command(flatten)]
    common: Common,
}

fn load(study: &Path, common: &Common) -> Result<(Study, MonteCarlo)> {
    let s = Study::load_with(study, &common.overrides)?;
    let mc = s.montecarlo.clone().ok_or_else(|| {
        usage(format!(
            "{}: the study has no [montecarlo] table, so no uncertainty box; add [montecarlo] and [uncertainty.*] sections",
            study.display()
        ))
    })?;
    Ok((s, mc))
}

fn pick_spec(file: &Path, mc: &MonteCarlo, name: Option<&str>) -> Result<Spec> {
    let names = || {
        mc.specs
            .iter()
            .map(|s| s.name.clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match name {
        None => mc.specs.first().cloned().ok_or_else(|| {
            usage(format!(
                "{}: the study has no [[montecarlo.spec]]; add one (name, metric, above or below)",
                file.display()
            ))
        }),
        Some(n) => mc.specs.iter().find(|s| s.name == n).cloned().ok_or_else(|| {
            usage(format!(
                "{}: --spec {n}: the study has no spec of that name; it has {}",
                file.display(),
                names()
            ))
        }),
    }
}

fn pick_controllers(file: &Path, s: &Study, names: &[String]) -> Result<Vec<usize>> {
    if names.is_empty() {
        return Ok((0..s.controllers.len()).collect());
    }
    names
        .iter()
        .map(|n| {
            s.controllers.iter().position(|c| &c.name == n).ok_or_else(|| {
                usage(format!(
                    "{}: --controller {n}: the study has no controller of that name; it has {}",
                    file.display(),
                    s.controllers
                        .iter()
                        .map(|c| c.name.clone())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
        })
        .collect()
}

/// The rows of a report directory's `instances.csv`, with the instance count whose
/// sampler placed them (checked on the first row: its values must be the sampler's).
fn sample_of(dir: &Path, s: &Study, mc: &MonteCarlo) -> Result<(Vec<Row>, u64)> {
    let csv = dir.join("instances.csv");
    let rows = montecarlo::read_csv(&csv, s, mc)?;
    let n = rows.iter().map(|r| r.index + 1).max().unwrap_or(0);
    let Some(first) = rows.first() else {
        return Err(usage(format!("{}: no instance rows", csv.display())));
    };
    let sampler = mc.sampler(n)?;
    let (_, values) = mc.instance_at(
        &sampler.point(first.index),
        &s.nominal_instance(),
        first.index as u32,
    );
    if values != first.values {
        return Err(usage(format!(
            "{}: instance {}'s parameters are not what this study's sampler gives for {n} instances (was the run made with another seed, study or instance count?)",
            csv.display(),
            first.index
        )));
    }
    Ok((rows, n))
}

pub fn worst(file: &Path, a: &WorstArgs) -> Result<()> {
    let (s, mc) = load(file, &a.common)?;
    let spec = pick_spec(file, &mc, a.spec.as_deref())?;
    let controllers = pick_controllers(file, &s, &a.controllers)?;
    let sp = setpoints_for(&s, a.common.duration_s)?;
    let settings = worst_case::Settings {
        population: a.population,
        generations: a.generations,
        seed: a.seed,
        noise_replicates: a.noise_replicates,
        ..worst_case::Settings::default()
    };
    settings.check().map_err(|e| usage(format!("--{e}")))?;
    let sample = match &a.against {
        Some(dir) => Some(sample_of(dir, &s, &mc)?),
        None => None,
    };
    let mut found = Vec::new();
    for &c in &controllers {
        let w = worst_case::search(
            &s,
            &mc,
            &sp,
            &spec,
            c,
            &settings,
            sample.as_ref().map(|(r, n)| (r.as_slice(), *n)),
            a.common.backend,
            a.common.adapter.as_deref(),
        )?;
        found.push(w);
    }
    if a.common.json {
        say!("{}", serde_json::to_string_pretty(&found)?);
        return Ok(());
    }
    let unit = hexrobust::report::montecarlo::unit(&spec.metric);
    for w in &found {
        say!(
            "{} under {}: worst found {} = {:.4} {unit} (margin {:+.4} {unit}: {}) after {} runs, noise draw {}",
            spec.name,
            w.controller,
            w.metric,
            w.metric_value,
            w.margin,
            if w.margin > 0.0 { "fails" } else { "passes" },
            w.runs,
            w.noise_index
        );
        if let Some(sw) = &w.sampled_worst {
            say!(
                "  the sample's worst (instance {} of {}): {:.4} {unit} (margin {:+.4}); the search is {:+.4} {unit} beyond it",
                sw.instance,
                sw.of,
                sw.metric_value,
                sw.margin,
                w.margin - sw.margin
            );
        }
        if let Some(r) = &w.replicates {
            let sampled = match (r.sampled_mean_margin, r.sampled_max_margin) {
                (Some(m), Some(x)) => format!("; the sample's worst: mean {m:+.4}, largest {x:+.4}"),
                _ => String::new(),
            };
            say!(
                "  under {} other noise draws: margin mean {:+.4}, smallest {:+.4}{sampled}",
                r.draws,
                r.found_mean_margin,
                r.found_min_margin
            );
        }
        let params: Vec<String> = w
            .platform
            .parameters
            .iter()
            .map(|(k, v)| format!("{k} = {v:.6}"))
            .collect();
        say!("  platform: {}", params.join(", "));
        let every: Vec<String> = w
            .every_controller
            .iter()
            .map(|u| {
                format!(
                    "{} {:.4} {unit}{}",
                    u.controller,
                    u.metric,
                    if u.fails { " (fails)" } else { "" }
                )
            })
            .collect();
        say!("  on that platform: {}", every.join(", "));
        let trace: Vec<String> = w.trace.iter().map(|g| format!("{:+.4}", g.best)).collect();
        say!("  best margin by generation: {}", trace.join(" "));
    }
    Ok(())
}

pub fn rare(file: &Path, a: &RareArgs) -> Result<()> {
    let (s, mc) = load(file, &a.common)?;
    let spec = pick_spec(file, &mc, a.spec.as_deref())?;
    let controllers = pick_controllers(file, &s, &a.controllers)?;
    let sp = setpoints_for(&s, a.common.duration_s)?;
    let settings = rare::Settings {
        per_level: a.per_level,
        p0: a.p0,
        max_levels: a.max_levels,
        seed: a.seed,
        ..rare::Settings::default()
    };
    settings.check().map_err(|e| usage(format!("--{e}")))?;
    let plain = match a.plain {
        Some(0) => return Err(usage("--plain 0: give the number of plain instances, at least 1")),
        Some(n) => Some((
            n,
            montecarlo::simulate(
                &s,
                &mc,
                &sp,
                n,
                0..n,
                a.common.backend,
                a.common.adapter.as_deref(),
                |_| {},
            )?,
        )),
        None => None,
    };
    #[derive(serde::Serialize)]
    struct Out {
        controller: String,
        spec: String,
        subset: rare::Estimate,
        plain: Option<Plain>,
    }
    #[derive(serde::Serialize)]
    struct Plain {
        instances: u64,
        failures: u64,
        probability: f64,
        ci95: Option<[f64; 2]>,
        resolution: Option<String>,
    }
    let m = montecarlo::metric_index(&spec.metric).expect("a validated spec names a metric");
    let mut out = Vec::new();
    for &c in &controllers {
        let e = rare::estimate(
            &s,
            &mc,
            &sp,
            &spec,
            c,
            &settings,
            a.common.backend,
            a.common.adapter.as_deref(),
        )?;
        let p = plain.as_ref().map(|(n, o)| {
            let k = o
                .rows
                .iter()
                .filter(|r| r.runs[c].diverged || spec.fails(r.metric(c, m)))
                .count() as u64;
            Plain {
                instances: *n,
                failures: k,
                probability: k as f64 / *n as f64,
                ci95: hexrobust::analysis::stats::clopper_pearson(k, *n, 0.95),
                resolution: rare::resolution(k, *n),
            }
        });
        out.push(Out {
            controller: s.controllers[c].name.clone(),
            spec: spec.name.clone(),
            subset: e,
            plain: p,
        });
    }
    if a.common.json {
        say!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for o in &out {
        let e = &o.subset;
        say!(
            "{} under {}: P(fail) = {:.3e} by subset simulation (coefficient of variation {:.2}; {} levels of {} runs, {} runs){}",
            o.spec,
            o.controller,
            e.probability,
            e.cov,
            e.levels.len(),
            e.settings.per_level,
            e.runs,
            if e.reached {
                String::new()
            } else {
                format!(
                    "; the last threshold {:.4} did not reach the spec's: an upper bound",
                    e.levels.last().map_or(f64::NAN, |l| l.threshold)
                )
            }
        );
        let lv: Vec<String> = e
            .levels
            .iter()
            .map(|l| format!("{:.4} ({:.3}, γ {:.2})", l.threshold, l.probability, l.gamma))
            .collect();
        say!(
            "  thresholds on the margin (conditional probability, chain correlation): {}",
            lv.join(", ")
        );
        if let Some(p) = &o.plain {
            let ci = p
                .ci95
                .map_or(String::new(), |[lo, hi]| format!(" [{lo:.2e}, {hi:.2e}]"));
            say!(
                "  plain sampling: {}/{} = {:.3e}{ci}{}",
                p.failures,
                p.instances,
                p.probability,
                p.resolution.as_ref().map_or(String::new(), |r| format!("; {r}"))
            );
        }
    }
    Ok(())
}
