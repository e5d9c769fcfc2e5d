//! `hexrobust run` on a study with `[montecarlo]`, and `hexrobust merge`.

use crate::progress::Bar;
use anyhow::Result;
use hexrobust::analysis::montecarlo::{self, Row, RunInfo};
use hexrobust::analysis::shards;
use hexrobust::engine::BackendChoice;
use hexrobust::model::trajectory::Setpoints;
use hexrobust::report::{self, ExistingFiles, ReportDir};
use hexrobust::study::uncertainty::MonteCarlo;
use hexrobust::study::Study;
use std::path::{Path, PathBuf};

/// `--backend auto` decided once, before the run ([`hexrobust::engine::decide_backend`]),
/// its notice printed first.
pub fn decide_backend(choice: BackendChoice, adapter: Option<&str>) -> BackendChoice {
    let (choice, notice) = hexrobust::engine::decide_backend(choice, adapter);
    if let Some(n) = notice {
        warn!("{n}");
    }
    choice
}

/// Takes `out` for this run's report before any work starts (see
/// [`report::writer`]): a destination that cannot be written, is busy or holds other
/// files is refused now, not after the simulation.
pub fn prepare_out(out: &Path, existing: ExistingFiles) -> Result<ReportDir> {
    let dir = ReportDir::prepare(out, existing).map_err(crate::refusal)?;
    for n in dir.notices() {
        crate::warn_line(n);
    }
    Ok(dir)
}

/// Fills the staged report and installs it: whole or nothing.
fn write_whole(dir: ReportDir, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    fill(dir.path())?;
    dir.commit()?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub fn run(
    study: &Study,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    shard: Option<&str>,
    backend: BackendChoice,
    adapter: Option<&str>,
    out: Option<PathBuf>,
    existing: ExistingFiles,
) -> Result<()> {
    if instances == Some(0) {
        return Err(crate::usage("--instances: give at least one instance"));
    }
    if instances.is_some_and(|n| n > hexrobust::study::uncertainty::MAX_INSTANCES) {
        return Err(crate::usage("--instances: at most 4,294,967,295 (instances are keyed by a 32-bit index); split larger runs by seed"));
    }
    if study.gain_study.is_some() && shard.is_some() {
        return Err(crate::usage(
            "--shard: a gain study runs whole; split its grid over several study files instead",
        ));
    }
    if !study.sweep.is_empty() && shard.is_some() {
        return Err(crate::usage(
            "--shard: a study with [sweep] is sharded by running its points as separate studies",
        ));
    }
    let shard = shard
        .map(shards::parse_shard)
        .transpose()
        .map_err(|e| crate::usage(e.to_string()))?;
    let plan = montecarlo::plan(study, instances, seed, shard)?;
    let default_out = match shard {
        Some((k, of)) => PathBuf::from("reports").join(format!("{}-shard-{k}-of-{of}", study.name)),
        None => PathBuf::from("reports").join(&study.name),
    };
    let dir = prepare_out(&out.unwrap_or(default_out), existing)?;
    let backend = decide_backend(backend, adapter);
    if let Some(gs) = &study.gain_study {
        return run_gain_study(study, gs, sp, instances, seed, backend, adapter, dir);
    }
    if !study.sweep.is_empty() {
        return run_sweep(study, sp, instances, seed, backend, adapter, dir);
    }
    let (mc, range) = (&plan.mc, plan.range.clone());
    if plan.shard.is_some() && mc.target.is_some() {
        warn!("notice: the target half-width is checked per shard, not over the merged run");
    }
    let total = range.end - range.start;
    let mut bar = Bar::new(false);
    let outcome = montecarlo::simulate(
        study,
        mc,
        sp,
        mc.instances,
        range.clone(),
        backend,
        adapter,
        |done| bar.set("instances", done, total),
    )?;
    drop(bar);
    for n in &outcome.notices {
        warn!("{n}");
    }
    let out = dir.out().to_path_buf();
    if let Some(k_of) = plan.shard {
        write_whole(dir, |d| {
            report::shard::write_shard(d, study, mc, sp, k_of, &outcome)?;
            Ok(())
        })?;
        say!(
            "{}: shard {}/{}: instances {}..{} in {:.1} s on {}; partial results in {} (combine with `hexrobust merge`)",
            study.name,
            k_of.0,
            k_of.1,
            range.start,
            range.end,
            outcome.run.seconds,
            outcome.run.engine,
            out.display()
        );
        return Ok(());
    }
    finish(study, mc, sp, &outcome.rows, &outcome.run, dir)
}

/// The full report from all the rows: `instances.csv`, `summary.json`, the figures
/// and `report.html`; then the one-line summary.
fn finish(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    rows: &[Row],
    run_info: &RunInfo,
    dir: ReportDir,
) -> Result<()> {
    let out = dir.out().to_path_buf();
    // the coupled reference on the first sampled platforms; one it cannot follow
    // leaves the table out, with a notice, rather than the report
    let gap = match hexrobust::analysis::coupled::platforms_gap(study, sp, mc) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("notice: the coupled reference's gap is left out of the report: {e}");
            Vec::new()
        }
    };
    let mut summary = None;
    write_whole(dir, |dir| {
        summary = Some(report::montecarlo::write_run(
            dir, study, mc, sp, rows, run_info, gap,
        )?);
        Ok(())
    })?;
    if let Some(s) = summary {
        say!("{}", report::montecarlo::one_line(study, &s, &out));
        crate::verdict_and_gate(study, &s.verdict)?;
    }
    Ok(())
}

/// A study with `[sweep]`: the Monte Carlo study at every grid point, on the same
/// sampled platforms (same seed), each point's full report in `point-NNN/`, and the
/// sweep's table in `sweep.csv`, `sweep.json` and `report.html`
/// ([`report::sweep::run_and_write`]).
#[allow(clippy::too_many_arguments)]
fn run_sweep(
    study: &Study,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    backend: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
) -> Result<()> {
    let out = dir.out().to_path_buf();
    let mut summary = None;
    let mut bar = Bar::new(false);
    write_whole(dir, |dir| {
        let s = report::sweep::run_and_write(dir, study, sp, instances, seed, backend, adapter, |p| {
            bar.set("sweep points", p.point as u64 + 1, p.points as u64);
            if p.point == 0 {
                for n in &p.outcome.notices {
                    warn!("{n}");
                }
            }
            let values: Vec<String> = study
                .sweep
                .iter()
                .map(|a| {
                    let v = p.row.values.get(&a.field).copied().unwrap_or(f64::NAN);
                    format!("{} = {v}", a.field)
                })
                .collect();
            let errors: Vec<String> = p
                .row
                .controllers
                .iter()
                .zip(&p.study.controllers)
                .map(|(c, named)| {
                    format!(
                        "{} {:.3} mm",
                        named.label(),
                        c.mean_abs_error_sum_mm.as_ref().map_or(f64::NAN, |s| s.mean)
                    )
                })
                .collect();
            bar.suspend(|| {
                say!(
                    "point {}/{}: {}: mean accumulated error {}",
                    p.point,
                    p.points,
                    values.join(", "),
                    errors.join(", ")
                )
            });
        })?;
        summary = Some(s);
        Ok(())
    })?;
    drop(bar);
    if let Some(s) = summary {
        say!(
            "{}: {} sweep points in {:.1} s; table in {}, one report per point beside it",
            study.name,
            s.points.len(),
            s.seconds,
            out.join("report.html").display()
        );
        crate::verdict_and_gate(study, &s.verdict)?;
    }
    Ok(())
}

/// A gain study (`[switching_gain]`, `[chattering]` or `[gain_margin]`): every point
/// over the same instances; `summary.json`, `points.csv`, `instances.csv`, the figures
/// and `report.html`, written whole or not at all (by the library's
/// [`report::gain_study::run_study`]); here, the progress bar and what is printed.
#[allow(clippy::too_many_arguments)]
fn run_gain_study(
    study: &Study,
    gs: &hexrobust::analysis::gain_study::GainStudy,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    backend: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
) -> Result<()> {
    let mut bar = Bar::new(false);
    let done = report::gain_study::run_study(
        study,
        gs,
        sp,
        instances,
        seed,
        backend,
        adapter,
        dir,
        |done, total| bar.set("instance runs", done, total),
    )
    .map_err(|e| match e {
        // a study that cannot be run as asked keeps its exit status
        report::ReportError::Run(e) => anyhow::Error::new(e),
        e => anyhow::Error::new(e),
    })?;
    drop(bar);
    for n in &done.notices {
        warn!("{n}");
    }
    let s = &done.summary;
    say!(
        "{}: {} points x {} instances in {:.1} s on {}",
        s.study,
        done.points,
        s.instances_per_point,
        s.seconds,
        s.engine
    );
    for line in &done.headline {
        say!("{line}");
    }
    say!("report: {}", done.out.join("report.html").display());
    crate::verdict_and_gate(study, &done.verdict)
}

/// `hexrobust merge DIR...`: shards back into the report an unsharded run writes,
/// every shard checked first ([`shards::read_shards`]).
pub fn merge(dirs: &[PathBuf], out: Option<PathBuf>, existing: ExistingFiles) -> Result<()> {
    let mut bar = Bar::new(false);
    let set = shards::read_shards_with(dirs, |p| bar.show(&p)).map_err(|e| match e {
        shards::ShardError::Run(e) => anyhow::Error::new(e),
        e => crate::usage(e.to_string()),
    })?;
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&set.study.name));
    if let Some(shard) = shards::is_one_of(&out, dirs) {
        return Err(crate::usage(format!(
            "--out {}: is the shard {} being merged; give a directory of its own for the merged report",
            out.display(),
            shard.display()
        )));
    }
    drop(bar);
    let dir = prepare_out(&out, existing)?;
    finish(&set.study, &set.mc, &set.setpoints, &set.rows, &set.run, dir)
}
