//! `hexrobust run` on a study with `[montecarlo]`, and `hexrobust merge`.

use anyhow::Result;
use hexrobust::analysis::montecarlo::{self, Row, RunInfo};
use hexrobust::analysis::shards::{self, ShardMeta};
use hexrobust::engine::BackendChoice;
use hexrobust::model::trajectory::Setpoints;
use hexrobust::report::{self, ExistingFiles, ReportDir};
use hexrobust::study::uncertainty::MonteCarlo;
use hexrobust::study::Study;
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `--backend auto` decided once, before the run, so that the notice saying why it
/// runs on the CPU comes first rather than after minutes of work: the CPU when no
/// usable GPU exists, else `auto` unchanged (which still falls back on a GPU fault).
pub fn decide_backend(choice: BackendChoice, adapter: Option<&str>) -> BackendChoice {
    if choice != BackendChoice::Auto {
        return choice;
    }
    match hexrobust::engine::auto_gpu(adapter) {
        Err(notice) => {
            warn!("{notice}");
            BackendChoice::Cpu
        }
        Ok(_) => BackendChoice::Auto,
    }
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

struct Options {
    n: u64,
    shard: Option<(u64, u64)>,
    backend: BackendChoice,
    adapter: Option<String>,
}

fn progress_bar(total: u64) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let pb = indicatif::ProgressBar::new(total);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} instances  {rate}  ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            // whole instances per second (indicatif's {per_sec} prints four decimals)
            .with_key(
                "rate",
                |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.0} instances/s", s.per_sec());
                },
            ),
    );
    Some(pb)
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
    let mc = montecarlo::with_overrides(study, instances, seed)?;
    if let Some(n) = instances {
        study
            .check_workload(n)
            .map_err(|e| crate::usage(format!("--instances {n}: {e}")))?;
    }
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
    let opts = Options {
        n: mc.instances,
        shard,
        backend,
        adapter: adapter.map(String::from),
    };
    let range = match opts.shard {
        Some((k, of)) => shards::shard_range(opts.n, k, of),
        None => 0..opts.n,
    };
    if opts.shard.is_some() && mc.target.is_some() {
        warn!("notice: the target half-width is checked per shard, not over the merged run");
    }
    let pb = progress_bar(range.end - range.start);
    let started = Instant::now();
    let outcome = montecarlo::simulate(
        study,
        &mc,
        sp,
        opts.n,
        range.clone(),
        opts.backend,
        opts.adapter.as_deref(),
        |done| {
            if let Some(pb) = &pb {
                pb.set_position(done);
            }
        },
    )?;
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    for n in &outcome.notices {
        warn!("{n}");
    }
    let secs = started.elapsed().as_secs_f64();
    let run_info = RunInfo::of(&outcome, secs, sp, study.dt_s);
    let out = dir.out().to_path_buf();
    if let Some(k_of) = opts.shard {
        let meta =
            ShardMeta::new(study, &mc, sp, k_of, run_info.clone()).map_err(|e| anyhow::anyhow!("{e}"))?;
        write_whole(dir, |d| {
            Ok(report::shard::write_shard(d, &mc, &outcome.rows, meta)?)
        })?;
        say!(
            "{}: shard {}/{}: instances {}..{} in {secs:.1} s on {}; partial results in {} (combine with `hexrobust merge`)",
            study.name,
            k_of.0,
            k_of.1,
            range.start,
            range.end,
            run_info.engine,
            out.display()
        );
        return Ok(());
    }
    finish(study, &mc, sp, &outcome.rows, &run_info, dir)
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
    let mut summary = Value::Null;
    let out = dir.out().to_path_buf();
    write_whole(dir, |dir| {
        summary = report::montecarlo::write_run(dir, study, mc, sp, rows, run_info)?;
        Ok(())
    })?;
    say!("{}", report::montecarlo::one_line(study, &summary, &out));
    Ok(())
}

/// A study with `[sweep]`: the Monte Carlo study at every grid point, on the same
/// sampled platforms (same seed), each point's full report in `point-NNN/`, and the
/// sweep's table in `sweep.csv`, `sweep.json` and `report.html`.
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
    let points = hexrobust::study::uncertainty::grid(&study.sweep);
    let fields: Vec<String> = study.sweep.iter().map(|a| a.field.clone()).collect();
    let out = dir.out().to_path_buf();
    let started = Instant::now();
    let mut table: Vec<Value> = Vec::new();
    write_whole(dir, |dir| {
        for (k, values) in points.iter().enumerate() {
            let point = study.sweep_point(values)?;
            let mc = montecarlo::with_overrides(&point, instances, seed)?;
            let t = Instant::now();
            let outcome = montecarlo::simulate(
                &point,
                &mc,
                sp,
                mc.instances,
                0..mc.instances,
                backend,
                adapter,
                |_| {},
            )?;
            if k == 0 {
                for n in &outcome.notices {
                    warn!("{n}");
                }
            }
            let run_info = RunInfo::of(&outcome, t.elapsed().as_secs_f64(), sp, study.dt_s);
            let name = format!("point-{k:03}");
            let sub = dir.join(&name);
            std::fs::create_dir_all(&sub)?;
            let s = report::montecarlo::write_run(&sub, &point, &mc, sp, &outcome.rows, &run_info)?;
            let e = |c: &str| s["controllers"][c]["metrics"]["mean_abs_error_sum_mm"].clone();
            let fails = |c: &str| s["controllers"][c]["failures"].clone();
            let row = json!({"point": k, "report": format!("{name}/report.html"),
                "values": fields.iter().zip(values).map(|(f, v)| (f.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
                "pi_mean_abs_error_sum_mm": e("pi"), "smc_mean_abs_error_sum_mm": e("smc"),
                "pi_failures": fails("pi"), "smc_failures": fails("smc"), "smc_win_rate": s["smc_win_rate"].clone()});
            say!(
                "point {k}/{}: {}: mean accumulated error PI {:.3} mm, SMC {:.3} mm",
                points.len(),
                fields
                    .iter()
                    .zip(values)
                    .map(|(f, v)| format!("{f} = {v}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                e("pi")["mean"].as_f64().unwrap_or(f64::NAN),
                e("smc")["mean"].as_f64().unwrap_or(f64::NAN)
            );
            table.push(row);
        }
        let sweep = json!({"study": study.name, "source": study.source, "axes": study.sweep, "points": table,
                           "seconds": started.elapsed().as_secs_f64()});
        std::fs::write(dir.join("sweep.json"), serde_json::to_string_pretty(&sweep)?)?;
        report::sweep::write_sweep_csv(&dir.join("sweep.csv"), &fields, &table)?;
        std::fs::write(
            dir.join("report.html"),
            report::sweep::sweep_page(study, &fields, &table),
        )?;
        Ok(())
    })?;
    say!(
        "{}: {} sweep points in {:.1} s; table in {}, one report per point beside it",
        study.name,
        points.len(),
        started.elapsed().as_secs_f64(),
        out.join("report.html").display()
    );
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
    let mut pb: Option<Option<indicatif::ProgressBar>> = None;
    let done = report::gain_study::run_study(
        study,
        gs,
        sp,
        instances,
        seed,
        backend,
        adapter,
        dir,
        |done, total| {
            if let Some(pb) = pb.get_or_insert_with(|| progress_bar(total)) {
                pb.set_position(done);
            }
        },
    )
    .map_err(|e| match e {
        // a study that cannot be run as asked keeps its exit status
        report::ReportError::Run(e) => anyhow::Error::new(e),
        e => anyhow::Error::new(e),
    })?;
    if let Some(Some(pb)) = pb {
        pb.finish_and_clear();
    }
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
    Ok(())
}

/// `hexrobust merge DIR...`: shards back into the report an unsharded run writes,
/// every shard checked first ([`shards::read_shards`]).
pub fn merge(dirs: &[PathBuf], out: Option<PathBuf>, existing: ExistingFiles) -> Result<()> {
    let set = shards::read_shards(dirs).map_err(|e| match e {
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
    let dir = prepare_out(&out, existing)?;
    finish(&set.study, &set.mc, &set.setpoints, &set.rows, &set.run, dir)
}
