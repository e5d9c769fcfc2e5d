//! `hexrobust worst` and `hexrobust rare`: the worst platform of a study's box, and a
//! failure probability too small to sample plainly.

use crate::progress::Bar;
use crate::{existing_files, setpoints_for, usage};
use anyhow::Result;
use hexrobust::analysis::{rare, worst_case};
use hexrobust::engine::BackendChoice;
use hexrobust::model::trajectory::Setpoints;
use hexrobust::report;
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
    /// Report directory [default: reports/<study name>-worst for `worst`,
    /// reports/<study name>-rare for `rare`].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the report into an --out that holds files hexrobust did not write,
    /// keeping them.
    #[arg(long)]
    keep_other_files: bool,
    /// Print summary.json on standard output instead of the table.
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
    /// Members of the population (one engine batch per generation); at most what the
    /// memory budget holds (about 1.7 kB per member for 38 sampled columns, see
    /// --memory).
    #[arg(long, default_value_t = worst_case::Settings::default().population)]
    population: usize,
    /// Generations after the first population (at most 100,000).
    #[arg(long, default_value_t = worst_case::Settings::default().generations)]
    generations: usize,
    #[arg(long, default_value_t = worst_case::Settings::default().seed)]
    seed: u32,
    /// Other noise draws the found and the sampled worst are run under (at most 10,000).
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
    /// Samples per level N; at most what the memory budget holds (about 3 kB per
    /// sample for 38 sampled columns, see --memory).
    #[arg(long, default_value_t = rare::Settings::default().per_level)]
    per_level: usize,
    /// The conditional probability per level p0.
    #[arg(long, default_value_t = rare::Settings::default().p0)]
    p0: f64,
    /// Levels at most (at most 50).
    #[arg(long, default_value_t = rare::Settings::default().max_levels)]
    max_levels: usize,
    #[arg(long, default_value_t = rare::Settings::default().seed)]
    seed: u32,
    /// Also run plain sampling of this many instances, for comparison (tallied as it
    /// runs, so memory does not grow with N; at most 4,294,967,295).
    #[arg(long, value_name = "N")]
    plain: Option<u64>,
    #[command(flatten)]
    common: Common,
}

/// What both searches start from: the study with its box, the spec, the controllers
/// and the path's set-points, each checked against the arguments.
struct Search {
    study: Study,
    mc: MonteCarlo,
    spec: Spec,
    controllers: Vec<usize>,
    setpoints: Setpoints,
}

impl Search {
    fn new(file: &Path, common: &Common, spec: Option<&str>, controllers: &[String]) -> Result<Search> {
        let (study, mc) = load(file, common)?;
        let spec = pick_spec(file, &mc, spec)?;
        let controllers = pick_controllers(file, &study, controllers)?;
        let setpoints = setpoints_for(&study, common.duration_s)?;
        Ok(Search {
            study,
            mc,
            spec,
            controllers,
            setpoints,
        })
    }

    /// `--out`, or `reports/<study name>-<kind>`.
    fn out(&self, common: &Common, kind: &str) -> PathBuf {
        common
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("reports").join(format!("{}-{kind}", self.study.name)))
    }
}

/// Prints a written search report: its `summary.json` as written (provenance
/// included) under `--json`, else the table and a line with the runs, the engine, the
/// time and where the page is.
fn print_done(
    json: bool,
    out: &Path,
    table: impl FnOnce() -> String,
    runs: u64,
    engine: &str,
    seconds: f64,
) -> Result<()> {
    if json {
        say!(
            "{}",
            std::fs::read_to_string(out.join("summary.json"))?.trim_end()
        );
        return Ok(());
    }
    say!("{}", table().trim_end());
    say!(
        "{runs} runs on {engine} in {seconds:.1} s; report written to {}",
        out.join("report.html").display()
    );
    Ok(())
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

pub fn worst(file: &Path, a: &WorstArgs) -> Result<()> {
    let search = Search::new(file, &a.common, a.spec.as_deref(), &a.controllers)?;
    let settings = worst_case::Settings {
        population: a.population,
        generations: a.generations,
        seed: a.seed,
        noise_replicates: a.noise_replicates,
        ..worst_case::Settings::default()
    };
    settings.check().map_err(usage)?;
    settings.check_memory(&search.mc)?;
    search.study.check_workload(settings.runs()).map_err(|e| {
        usage(format!(
            "--population {} with --generations {}: {e}",
            a.population, a.generations
        ))
    })?;
    let out = search.out(&a.common, "worst");
    if let Some(d) = &a.against {
        let same = |p: &Path| p.canonicalize().ok();
        if same(d).is_some() && same(d) == same(&out) {
            return Err(usage(format!(
                "--out {}: is the run given to --against; give the search's report a directory of its own",
                out.display()
            )));
        }
    }
    // the run compared with is read before the report directory is taken, so that a
    // refused --against leaves nothing behind
    let sample = match &a.against {
        Some(d) => Some((
            report::worst_case::read_against(d, &search.study, &search.mc, &search.spec, &search.setpoints)
                .map_err(|e| usage(e.to_string()))?,
            d.as_path(),
        )),
        None => None,
    };
    let dir = crate::mc_cli::prepare_out(&out, existing_files(a.common.keep_other_files))?;
    let backend = crate::mc_cli::decide_backend(a.common.backend, a.common.adapter.as_deref());
    let mut bar = Bar::new(a.common.json);
    let done = report::worst_case::run_and_write(
        &search.study,
        &search.mc,
        &search.setpoints,
        &search.spec,
        &search.controllers,
        &settings,
        sample.as_ref().map(|((r, n), d)| (r.as_slice(), *n, *d)),
        backend,
        a.common.adapter.as_deref(),
        dir,
        |p| bar.show(&p),
    )?;
    drop(bar);
    let sm = &done.summary;
    print_done(
        a.common.json,
        &done.out,
        || report::worst_case::table(&search.study, sm),
        sm.results.iter().map(|r| r.found.runs).sum::<u64>(),
        &sm.run.engine,
        sm.run.seconds,
    )
}

pub fn rare(file: &Path, a: &RareArgs) -> Result<()> {
    let search = Search::new(file, &a.common, a.spec.as_deref(), &a.controllers)?;
    let settings = rare::Settings {
        per_level: a.per_level,
        p0: a.p0,
        max_levels: a.max_levels,
        seed: a.seed,
        ..rare::Settings::default()
    };
    settings.check().map_err(usage)?;
    settings.check_memory(&search.mc)?;
    search.study.check_workload(settings.runs()).map_err(|e| {
        usage(format!(
            "--per-level {} with --max-levels {}: {e}",
            a.per_level, a.max_levels
        ))
    })?;
    if a.plain == Some(0) {
        return Err(usage("--plain 0: give the number of plain instances, at least 1"));
    }
    // plain sampling is tallied batch by batch (no row is kept), so only its run time
    // bounds it
    if let Some(n) = a.plain {
        if n > hexrobust::study::uncertainty::MAX_INSTANCES {
            return Err(usage(format!(
                "--plain {n}: more than the 4,294,967,295 instances a run may key (a 32-bit index); give at most that"
            )));
        }
        search
            .study
            .check_workload(n)
            .map_err(|e| usage(format!("--plain {n}: {e}")))?;
    }
    let out = search.out(&a.common, "rare");
    let dir = crate::mc_cli::prepare_out(&out, existing_files(a.common.keep_other_files))?;
    let backend = crate::mc_cli::decide_backend(a.common.backend, a.common.adapter.as_deref());
    let mut bar = Bar::new(a.common.json);
    let done = report::rare::run_and_write(
        &search.study,
        &search.mc,
        &search.setpoints,
        &search.spec,
        &search.controllers,
        &settings,
        a.plain,
        backend,
        a.common.adapter.as_deref(),
        dir,
        |p| bar.show(&p),
    )?;
    drop(bar);
    for n in &done.notices {
        warn!("{n}");
    }
    let sm = &done.summary;
    let plain_runs = sm.plain_instances.unwrap_or(0) * search.study.controllers.len() as u64;
    print_done(
        a.common.json,
        &done.out,
        || report::rare::table(&search.study, sm),
        sm.results.iter().map(|r| r.subset.runs as u64).sum::<u64>() + plain_runs,
        &sm.run.engine,
        sm.run.seconds,
    )
}
