//! `hexrobust run` on a study with `[montecarlo]`, and `hexrobust merge`.

use anyhow::{bail, Context, Result};
use hexrobust::controller::ControllerKind;
use hexrobust::engine::BackendChoice;
use hexrobust::montecarlo::{self, Row};
use hexrobust::report;
use hexrobust::sim::{self, Record};
use hexrobust::study::Study;
use hexrobust::trajectory::Setpoints;
use hexrobust::uncertainty::MonteCarlo;
use serde_json::{json, Value};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `--backend auto` decided once, before the run, so that the notice saying why it
/// runs on the CPU comes first rather than after minutes of work: the CPU when no
/// usable GPU exists, else `auto` unchanged (which still falls back on a GPU fault).
fn decide_backend(choice: BackendChoice, adapter: Option<&str>) -> BackendChoice {
    if choice != BackendChoice::Auto {
        return choice;
    }
    match hexrobust::engine::auto_gpu(adapter) {
        Err(notice) => {
            eprintln!("{notice}");
            BackendChoice::Cpu
        }
        Ok(_) => BackendChoice::Auto,
    }
}

/// `K/N`: shard K (0-based) of N.
pub fn parse_shard(s: &str) -> Result<(u64, u64)> {
    let (k, n) = s
        .split_once('/')
        .context("--shard: expected K/N, e.g. 0/4 (K counts from 0)")?;
    let (k, n): (u64, u64) = (
        k.trim().parse().context("--shard: K is not a whole number")?,
        n.trim().parse().context("--shard: N is not a whole number")?,
    );
    if n == 0 || k >= n {
        bail!("--shard {s}: K must be in 0..N-1 and N at least 1");
    }
    Ok((k, n))
}

/// The instances of shard k of `shards` over `n`.
pub fn shard_range(n: u64, k: u64, shards: u64) -> std::ops::Range<u64> {
    (n * k / shards)..(n * (k + 1) / shards)
}

/// Writes into a fresh temporary sibling of `out`, then swaps it in: whole or nothing.
fn write_whole(out: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let name = out
        .file_name()
        .context("--out needs a directory name")?
        .to_string_lossy()
        .to_string();
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    if let Err(e) = fill(&tmp) {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if out.exists() {
        std::fs::remove_dir_all(out).with_context(|| format!("cannot replace {}", out.display()))?;
    }
    std::fs::rename(&tmp, out).with_context(|| format!("cannot move the report into {}", out.display()))
}

/// The study's Monte Carlo settings with `--instances` and `--seed` applied.
fn with_overrides(study: &Study, instances: Option<u64>, seed: Option<u32>) -> Result<MonteCarlo> {
    let mut mc = study
        .montecarlo
        .clone()
        .context("the study has no [montecarlo] table")?;
    if let Some(n) = instances {
        mc.instances = n;
    }
    if let Some(s) = seed {
        mc.seed = s;
    }
    Ok(mc)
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
) -> Result<()> {
    if instances == Some(0) {
        bail!("--instances: give at least one instance");
    }
    if instances.is_some_and(|n| n > hexrobust::uncertainty::MAX_INSTANCES) {
        bail!("--instances: at most 4,294,967,295 (instances are keyed by a 32-bit index); split larger runs by seed");
    }
    let backend = decide_backend(backend, adapter);
    if let Some(gs) = &study.gain_study {
        if shard.is_some() {
            bail!("--shard: a gain study runs whole; split its grid over several study files instead");
        }
        return run_gain_study(study, gs, sp, instances, seed, backend, adapter, out);
    }
    if !study.sweep.is_empty() {
        if shard.is_some() {
            bail!("--shard: a study with [sweep] is sharded by running its points as separate studies");
        }
        return run_sweep(study, sp, instances, seed, backend, adapter, out);
    }
    let mc = with_overrides(study, instances, seed)?;
    let opts = Options {
        n: mc.instances,
        shard: shard.map(parse_shard).transpose()?,
        backend,
        adapter: adapter.map(String::from),
    };
    let range = match opts.shard {
        Some((k, of)) => shard_range(opts.n, k, of),
        None => 0..opts.n,
    };
    if opts.shard.is_some() && mc.target.is_some() {
        eprintln!("notice: the target half-width is checked per shard, not over the merged run");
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
        eprintln!("{n}");
    }
    let secs = started.elapsed().as_secs_f64();
    let engine = outcome.backends.join(", then ");
    let default_out = match opts.shard {
        Some((k, of)) => PathBuf::from("reports").join(format!("{}-shard-{k}-of-{of}", study.name)),
        None => PathBuf::from("reports").join(&study.name),
    };
    let out = out.unwrap_or(default_out);
    let run_info = json!({"engine": engine, "seconds": secs, "stopped_early_at": outcome.stopped_early_at,
                          "control_steps": sp.len(), "duration_s": (sp.len() - 1) as f64 * study.dt_s});
    if let Some((k, of)) = opts.shard {
        let meta = json!({"shard": k, "shards": of, "first": range.start, "end": range.end, "instances": opts.n,
                          "seed": mc.seed, "control_steps": sp.len(), "study": toml::to_string(&study.raw)?,
                          "source": study.source, "run": run_info});
        write_whole(&out, |dir| {
            montecarlo::write_csv(&dir.join("instances.csv"), &mc, &outcome.rows)?;
            std::fs::write(dir.join("shard.json"), serde_json::to_string_pretty(&meta)?)?;
            Ok(())
        })?;
        println!(
            "{}: shard {k}/{of}: instances {}..{} in {secs:.1} s on {engine}; partial results in {} (combine with `hexrobust merge`)",
            study.name,
            range.start,
            range.end,
            out.display()
        );
        return Ok(());
    }
    finish(study, &mc, sp, &outcome.rows, run_info, &out)
}

/// The full report from all the rows: `instances.csv`, `summary.json`, the figures
/// and `report.html`; then the one-line summary.
fn finish(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    rows: &[Row],
    run_info: Value,
    out: &Path,
) -> Result<()> {
    let mut summary = Value::Null;
    write_whole(out, |dir| {
        summary = report_into(dir, study, mc, sp, rows, run_info)?;
        Ok(())
    })?;
    println!("{}", one_line(study, &summary, out));
    Ok(())
}

/// Writes one run's report files into `dir` and returns its summary.
fn report_into(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    rows: &[Row],
    run_info: Value,
) -> Result<Value> {
    let mut summary = montecarlo::analyse(study, mc, rows);
    summary["run"] = run_info;
    // the worst instance of each controller, re-simulated for its time series
    let mut worst = Vec::new();
    for kind in ControllerKind::ALL {
        if let Some(i) = summary["worst_instance"][kind.name()]["instance"].as_u64() {
            let sampler = mc.sampler(mc.instances)?;
            let (inst, _) = mc.instance(&sampler, &study.nominal_instance(), i);
            let sc = sim::Scenario {
                run: study.run_spec(kind),
                instance: inst,
            };
            worst.push((kind, i, sim::simulate::<f64>(&sc, sp, Record::Frames).1));
        }
    }
    montecarlo::write_csv(&dir.join("instances.csv"), mc, rows)?;
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
    report::montecarlo::write(dir, study, mc, &summary, rows, &worst)?;
    Ok(summary)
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
    out: Option<PathBuf>,
) -> Result<()> {
    let points = hexrobust::uncertainty::grid(&study.sweep);
    let fields: Vec<String> = study.sweep.iter().map(|a| a.field.clone()).collect();
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
    let started = Instant::now();
    let mut table: Vec<Value> = Vec::new();
    write_whole(&out, |dir| {
        for (k, values) in points.iter().enumerate() {
            let point = study.sweep_point(values)?;
            let mc = with_overrides(&point, instances, seed)?;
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
                    eprintln!("{n}");
                }
            }
            let run_info = json!({"engine": outcome.backends.join(", then "), "seconds": t.elapsed().as_secs_f64(),
                                  "stopped_early_at": outcome.stopped_early_at, "control_steps": sp.len(),
                                  "duration_s": (sp.len() - 1) as f64 * study.dt_s});
            let name = format!("point-{k:03}");
            let sub = dir.join(&name);
            std::fs::create_dir_all(&sub)?;
            let s = report_into(&sub, &point, &mc, sp, &outcome.rows, run_info)?;
            let e = |c: &str| s["controllers"][c]["metrics"]["mean_abs_error_sum_mm"].clone();
            let fails = |c: &str| s["controllers"][c]["failures"].clone();
            let row = json!({"point": k, "report": format!("{name}/report.html"),
                "values": fields.iter().zip(values).map(|(f, v)| (f.clone(), json!(v))).collect::<serde_json::Map<_, _>>(),
                "pi_mean_abs_error_sum_mm": e("pi"), "smc_mean_abs_error_sum_mm": e("smc"),
                "pi_failures": fails("pi"), "smc_failures": fails("smc"), "smc_win_rate": s["smc_win_rate"].clone()});
            println!(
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
        write_sweep_csv(&dir.join("sweep.csv"), &fields, &table)?;
        std::fs::write(dir.join("report.html"), sweep_page(study, &fields, &table))?;
        Ok(())
    })?;
    println!(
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
/// and `report.html`, written whole or not at all.
#[allow(clippy::too_many_arguments)]
fn run_gain_study(
    study: &Study,
    gs: &hexrobust::gain_study::GainStudy,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    backend: BackendChoice,
    adapter: Option<&str>,
    out: Option<PathBuf>,
) -> Result<()> {
    use hexrobust::gain_study;
    let mc = with_overrides(study, instances, seed)?;
    // the runner samples from the study's [montecarlo]: give it the overridden one
    let study = &Study {
        montecarlo: Some(mc.clone()),
        ..study.clone()
    };
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
    let n_points = gain_study::points(study, gs, gain_study::analysis(study, gs, sp)?.as_ref()).len() as u64;
    let pb = progress_bar(n_points * mc.instances);
    let started = Instant::now();
    let run = gain_study::run(study, gs, sp, mc.instances, backend, adapter, |done, _| {
        if let Some(pb) = &pb {
            pb.set_position(done);
        }
    })?;
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    for n in &run.notices {
        eprintln!("{n}");
    }
    let seconds = started.elapsed().as_secs_f64();
    let summary = gain_study::summary(study, gs, &run, seconds);
    write_whole(&out, |dir| {
        std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
        gain_study::write_points_csv(&dir.join("points.csv"), &summary)?;
        gain_study::write_instances_csv(&dir.join("instances.csv"), &run)?;
        report::gain_study::write(dir, study, gs, &summary, &run)?;
        Ok(())
    })?;
    println!(
        "{}: {} points x {} instances in {:.1} s on {}",
        study.name,
        run.points.len(),
        mc.instances,
        seconds,
        run.backends.join(", then ")
    );
    for line in report::gain_study::headline(gs, &summary) {
        println!("{line}");
    }
    println!("report: {}", out.join("report.html").display());
    Ok(())
}

/// The failure specs' names, from the first sweep point.
fn spec_names(table: &[Value]) -> Vec<String> {
    table
        .first()
        .and_then(|r| r["pi_failures"].as_array())
        .map_or(Vec::new(), |a| {
            a.iter()
                .map(|f| f["spec"].as_str().unwrap_or("?").to_string())
                .collect()
        })
}

fn write_sweep_csv(path: &Path, fields: &[String], table: &[Value]) -> Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    let mut header: Vec<String> = vec!["point".into()];
    header.extend(fields.iter().cloned());
    header.extend(
        [
            "pi_mean_abs_error_sum_mm",
            "smc_mean_abs_error_sum_mm",
            "smc_win_rate",
        ]
        .map(String::from),
    );
    let specs = spec_names(table);
    for sp in &specs {
        header.push(format!("pi_p_{sp}"));
        header.push(format!("smc_p_{sp}"));
    }
    w.write_record(&header)?;
    for r in table {
        let mut rec = vec![r["point"].to_string()];
        rec.extend(
            fields
                .iter()
                .map(|f| format!("{:?}", r["values"][f].as_f64().unwrap_or(f64::NAN))),
        );
        for k in ["pi_mean_abs_error_sum_mm", "smc_mean_abs_error_sum_mm"] {
            rec.push(format!("{:?}", r[k]["mean"].as_f64().unwrap_or(f64::NAN)));
        }
        rec.push(format!(
            "{:?}",
            r["smc_win_rate"]["rate"].as_f64().unwrap_or(f64::NAN)
        ));
        for k in 0..specs.len() {
            rec.push(format!(
                "{:?}",
                r["pi_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            ));
            rec.push(format!(
                "{:?}",
                r["smc_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            ));
        }
        w.write_record(&rec)?;
    }
    w.flush()?;
    Ok(())
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

fn sweep_page(study: &Study, fields: &[String], table: &[Value]) -> String {
    let ci = |v: &Value| {
        format!(
            "{:.3} [{:.3}, {:.3}]",
            v["mean"].as_f64().unwrap_or(f64::NAN),
            v["mean_ci95"][0].as_f64().unwrap_or(f64::NAN),
            v["mean_ci95"][1].as_f64().unwrap_or(f64::NAN)
        )
    };
    let mut h = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{0} — gain sweep</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}</style>\
         </head><body><h1>{0}: gain sweep</h1><p>{1}</p><p>Each point runs the same sampled platforms (same sampler and seed) \
         under both controllers; its full report is linked. Mean accumulated absolute error in mm with its 95 % Student-t interval; \
         failure probabilities are fractions of instances (Clopper–Pearson intervals in each point's report).</p><table><tr><th>point</th>",
        html_escape(&study.name),
        html_escape(&study.description)
    );
    for f in fields {
        h += &format!("<th>{}</th>", html_escape(f));
    }
    h += "<th>PI error (mm)</th><th>SMC error (mm)</th><th>SMC win rate</th>";
    let specs = spec_names(table);
    for s in &specs {
        h += &format!("<th>P({0}) PI</th><th>P({0}) SMC</th>", html_escape(s));
    }
    h += "</tr>";
    for r in table {
        h += &format!(
            "<tr><td><a href=\"{}\">{}</a></td>",
            r["report"].as_str().unwrap_or(""),
            r["point"]
        );
        for f in fields {
            h += &format!("<td>{}</td>", r["values"][f]);
        }
        h += &format!(
            "<td>{}</td><td>{}</td><td>{:.3}</td>",
            ci(&r["pi_mean_abs_error_sum_mm"]),
            ci(&r["smc_mean_abs_error_sum_mm"]),
            r["smc_win_rate"]["rate"].as_f64().unwrap_or(f64::NAN)
        );
        for k in 0..specs.len() {
            h += &format!(
                "<td>{:.3}</td><td>{:.3}</td>",
                r["pi_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN),
                r["smc_failures"][k]["probability"].as_f64().unwrap_or(f64::NAN)
            );
        }
        h += "</tr>";
    }
    h + "</table></body></html>"
}

fn one_line(study: &Study, s: &Value, out: &Path) -> String {
    let w = &s["smc_win_rate"];
    let ci = |v: &Value| {
        format!(
            "[{:.3}, {:.3}]",
            v[0].as_f64().unwrap_or(f64::NAN),
            v[1].as_f64().unwrap_or(f64::NAN)
        )
    };
    let mut line = format!(
        "{}: {} instances × PI and SMC in {:.1} s on {}; SMC has the smaller error in {:.1} % {} of them",
        study.name,
        s["instances"],
        s["run"]["seconds"].as_f64().unwrap_or(0.0),
        s["run"]["engine"].as_str().unwrap_or("?"),
        100.0 * w["rate"].as_f64().unwrap_or(f64::NAN),
        ci(&w["ci95"]),
    );
    if let Some(f) = s["controllers"]["pi"]["failures"]
        .as_array()
        .and_then(|a| a.first())
    {
        let g = &s["controllers"]["smc"]["failures"][0];
        line += &format!(
            "; P({}): PI {:.3} {}, SMC {:.3} {}",
            f["spec"].as_str().unwrap_or("?"),
            f["probability"].as_f64().unwrap_or(f64::NAN),
            ci(&f["ci95"]),
            g["probability"].as_f64().unwrap_or(f64::NAN),
            ci(&g["ci95"]),
        );
    }
    line + &format!("; report in {}", out.join("report.html").display())
}

/// `hexrobust merge DIR...`: shards back into the report an unsharded run writes.
pub fn merge(dirs: &[PathBuf], out: Option<PathBuf>) -> Result<()> {
    if dirs.is_empty() {
        bail!("merge: give the shard directories");
    }
    let mut metas = Vec::new();
    for d in dirs {
        let p = d.join("shard.json");
        let text = std::fs::read_to_string(&p)
            .with_context(|| format!("{}: not a shard (no shard.json)", d.display()))?;
        let v: Value = serde_json::from_str(&text).with_context(|| format!("{}: unreadable", p.display()))?;
        metas.push((d.clone(), v));
    }
    let first = &metas[0].1;
    for (d, m) in &metas[1..] {
        for key in ["study", "instances", "seed", "control_steps", "shards"] {
            if m[key] != first[key] {
                bail!(
                    "{}: its `{key}` differs from {}'s: shards of different runs cannot be merged",
                    d.display(),
                    metas[0].0.display()
                );
            }
        }
    }
    let text = first["study"].as_str().context("shard.json: no study")?;
    let source = PathBuf::from(first["source"].as_str().unwrap_or("merged"));
    let study = Study::parse(text, &source)?;
    let mut mc = study
        .montecarlo
        .clone()
        .context("the shards' study has no [montecarlo]")?;
    mc.instances = first["instances"]
        .as_u64()
        .context("shard.json: no instance count")?;
    mc.seed = first["seed"].as_u64().context("shard.json: no seed")? as u32;
    let mut rows = Vec::new();
    let mut secs = 0.0;
    let mut engines = Vec::new();
    for (d, m) in &metas {
        rows.extend(montecarlo::read_csv(&d.join("instances.csv"), &mc)?);
        secs += m["run"]["seconds"].as_f64().unwrap_or(0.0);
        engines.push(m["run"]["engine"].as_str().unwrap_or("?").to_string());
    }
    rows.sort_by_key(|r| r.index);
    for (k, r) in rows.iter().enumerate() {
        if r.index != k as u64 {
            bail!(
                "merge: instance {k} is {} (shards missing or given twice?)",
                if r.index > k as u64 {
                    "missing"
                } else {
                    "given twice"
                }
            );
        }
    }
    if rows.len() as u64 != mc.instances {
        bail!(
            "merge: {} of {} instances present: a shard is missing",
            rows.len(),
            mc.instances
        );
    }
    let steps = first["control_steps"].as_u64().unwrap_or(0) as usize;
    let sp = study.setpoints()?.truncated(steps);
    engines.dedup();
    let run_info = json!({"engine": engines.join(", "), "seconds": secs, "stopped_early_at": null,
                          "control_steps": sp.len(), "duration_s": (sp.len() - 1) as f64 * study.dt_s,
                          "merged_from": dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>()});
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
    finish(&study, &mc, &sp, &rows, run_info, &out)
}
