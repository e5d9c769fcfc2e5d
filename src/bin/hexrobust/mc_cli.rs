//! `hexrobust run` on a study with `[montecarlo]`, and `hexrobust merge`.

use anyhow::{Context, Result};
use hexrobust::analysis::montecarlo::{self, Row};
use hexrobust::engine::BackendChoice;
use hexrobust::kernel::{self, Record};
use hexrobust::model::controller::ControllerKind;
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

/// `K/N`: shard K (0-based) of N.
pub fn parse_shard(s: &str) -> Result<(u64, u64)> {
    let bad = |why: &str| {
        crate::usage(format!(
            "--shard {s}: {why}; give K/N with N at least 1 and K from 0 to N-1, e.g. 0/4"
        ))
    };
    let (k, n) = s.split_once('/').ok_or_else(|| bad("expected K/N"))?;
    let k: u64 = k.trim().parse().map_err(|_| bad("K is not a whole number"))?;
    let n: u64 = n.trim().parse().map_err(|_| bad("N is not a whole number"))?;
    if n == 0 || k >= n {
        return Err(bad("K must be below N"));
    }
    Ok((k, n))
}

/// The instances of shard k of `shards` over `n`.
pub fn shard_range(n: u64, k: u64, shards: u64) -> std::ops::Range<u64> {
    (n * k / shards)..(n * (k + 1) / shards)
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
    let shard = shard.map(parse_shard).transpose()?;
    let mc = with_overrides(study, instances, seed)?;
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
        Some((k, of)) => shard_range(opts.n, k, of),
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
    let engine = outcome.backends.join(", then ");
    let out = dir.out().to_path_buf();
    let run_info = json!({"engine": engine, "seconds": secs, "stopped_early_at": outcome.stopped_early_at,
                          "control_steps": sp.len(), "duration_s": (sp.len() - 1) as f64 * study.dt_s});
    if let Some((k, of)) = opts.shard {
        let meta = json!({"shard": k, "shards": of, "first": range.start, "end": range.end, "instances": opts.n,
                          "seed": mc.seed, "control_steps": sp.len(), "study": toml::to_string(&study.raw)?,
                          "source": study.source, "run": run_info});
        write_whole(dir, |dir| write_shard(dir, &mc, &outcome.rows, meta))?;
        say!(
            "{}: shard {k}/{of}: instances {}..{} in {secs:.1} s on {engine}; partial results in {} (combine with `hexrobust merge`)",
            study.name,
            range.start,
            range.end,
            out.display()
        );
        return Ok(());
    }
    finish(study, &mc, sp, &outcome.rows, run_info, dir)
}

/// The full report from all the rows: `instances.csv`, `summary.json`, the figures
/// and `report.html`; then the one-line summary.
fn finish(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    rows: &[Row],
    run_info: Value,
    dir: ReportDir,
) -> Result<()> {
    let mut summary = Value::Null;
    let out = dir.out().to_path_buf();
    write_whole(dir, |dir| {
        summary = report_into(dir, study, mc, sp, rows, run_info)?;
        Ok(())
    })?;
    say!("{}", one_line(study, &summary, &out));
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
            let sc = kernel::Scenario {
                run: study.run_spec(kind),
                instance: inst,
            };
            worst.push((kind, i, kernel::simulate::<f64>(&sc, sp, Record::Frames).1));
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
                    warn!("{n}");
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
        write_sweep_csv(&dir.join("sweep.csv"), &fields, &table)?;
        std::fs::write(dir.join("report.html"), sweep_page(study, &fields, &table))?;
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
/// and `report.html`, written whole or not at all.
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
    use hexrobust::analysis::gain_study;
    let mc = with_overrides(study, instances, seed)?;
    // the runner samples from the study's [montecarlo]: give it the overridden one
    let study = &Study {
        montecarlo: Some(mc.clone()),
        ..study.clone()
    };
    let out = dir.out().to_path_buf();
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
        warn!("{n}");
    }
    let seconds = started.elapsed().as_secs_f64();
    let summary = gain_study::summary(study, gs, &run, seconds);
    write_whole(dir, |dir| {
        std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;
        gain_study::write_points_csv(&dir.join("points.csv"), &summary)?;
        gain_study::write_instances_csv(&dir.join("instances.csv"), &run)?;
        report::gain_study::write(dir, study, gs, &summary, &run)?;
        Ok(())
    })?;
    say!(
        "{}: {} points x {} instances in {:.1} s on {}",
        study.name,
        run.points.len(),
        mc.instances,
        seconds,
        run.backends.join(", then ")
    );
    for line in report::gain_study::headline(gs, &summary) {
        say!("{line}");
    }
    say!("report: {}", out.join("report.html").display());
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

/// FNV-1a, 64 bits, in hex: the content hash a shard records of its rows and of its
/// run. It detects edits, truncation and mixed-up files; it is not a signature against
/// deliberate forgery.
fn fnv1a64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The fields of `shard.json` that identify the run and the shard, hashed together.
const SHARD_IDENTITY: [&str; 8] = [
    "shard",
    "shards",
    "first",
    "end",
    "instances",
    "seed",
    "control_steps",
    "study",
];

fn identity_hash(meta: &Value) -> String {
    let fields: Vec<&Value> = SHARD_IDENTITY.iter().map(|k| &meta[*k]).collect();
    fnv1a64(serde_json::to_string(&fields).unwrap_or_default().as_bytes())
}

/// A shard's partial results: `instances.csv` and `shard.json` with the hashes that
/// `merge` checks.
fn write_shard(dir: &Path, mc: &MonteCarlo, rows: &[Row], mut meta: Value) -> Result<()> {
    let csv = dir.join("instances.csv");
    montecarlo::write_csv(&csv, mc, rows)?;
    let bytes = std::fs::read(&csv).with_context(|| format!("cannot read back {}", csv.display()))?;
    meta["rows_fnv1a64"] = json!(fnv1a64(&bytes));
    meta["identity_fnv1a64"] = json!(identity_hash(&meta));
    let path = dir.join("shard.json");
    std::fs::write(&path, serde_json::to_string_pretty(&meta)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// One shard as read back: its directory, its `shard.json` and the numbers in it.
struct Shard {
    dir: PathBuf,
    meta: Value,
    k: u64,
    range: std::ops::Range<u64>,
}

fn read_shard(d: &Path) -> Result<Shard> {
    let p = d.join("shard.json");
    let text = std::fs::read_to_string(&p).map_err(|e| {
        crate::usage(format!(
            "{}: not a shard ({}: {e}); give the directories that `run --shard K/N` wrote",
            d.display(),
            p.display()
        ))
    })?;
    let meta: Value = serde_json::from_str(&text).map_err(|e| {
        crate::usage(format!(
            "{}: not valid JSON ({e}); the shard is damaged: run it again",
            p.display()
        ))
    })?;
    let num = |key: &str| {
        meta[key].as_u64().ok_or_else(|| {
            crate::usage(format!(
                "{}: `{key}` is missing or not a whole number; the shard is damaged: run it again",
                p.display()
            ))
        })
    };
    let (k, of, first, end, n) = (
        num("shard")?,
        num("shards")?,
        num("first")?,
        num("end")?,
        num("instances")?,
    );
    if meta["identity_fnv1a64"].as_str() != Some(identity_hash(&meta).as_str()) {
        return Err(crate::usage(format!(
            "{}: edited after the shard was written (its content hash does not match its study, seed or range); run shard {k}/{of} again",
            p.display()
        )));
    }
    if of == 0 || k >= of || shard_range(n, k, of) != (first..end) {
        return Err(crate::usage(format!(
            "{}: shard {k}/{of} should hold instances {:?} of {n}, not {first}..{end}; run it again",
            p.display(),
            if of > k { shard_range(n, k, of) } else { 0..0 }
        )));
    }
    Ok(Shard {
        dir: d.to_path_buf(),
        meta,
        k,
        range: first..end,
    })
}

/// `hexrobust merge DIR...`: shards back into the report an unsharded run writes.
/// Every shard is checked (its hashes, its range, its rows' instance numbers and their
/// sampled parameters against the seed) before anything is written.
pub fn merge(dirs: &[PathBuf], out: Option<PathBuf>, existing: ExistingFiles) -> Result<()> {
    if dirs.is_empty() {
        return Err(crate::usage("merge: give the shard directories"));
    }
    let shards: Vec<Shard> = dirs.iter().map(|d| read_shard(d)).collect::<Result<_>>()?;
    let first = &shards[0];
    for s in &shards[1..] {
        for key in ["study", "instances", "seed", "control_steps", "shards"] {
            if s.meta[key] != first.meta[key] {
                return Err(crate::usage(format!(
                    "{}: its `{key}` differs from {}'s: shards of different runs cannot be merged",
                    s.dir.display(),
                    first.dir.display()
                )));
            }
        }
    }
    let of = first.meta["shards"].as_u64().unwrap_or(0);
    let n = first.meta["instances"].as_u64().unwrap_or(0);
    for (i, s) in shards.iter().enumerate() {
        if let Some(t) = shards[..i].iter().find(|t| t.k == s.k) {
            return Err(crate::usage(format!(
                "merge: shard {}/{of} is given twice ({} and {}); give each shard once",
                s.k,
                t.dir.display(),
                s.dir.display()
            )));
        }
    }
    let missing: Vec<String> = (0..of)
        .filter(|k| !shards.iter().any(|s| s.k == *k))
        .map(|k| {
            let r = shard_range(n, k, of);
            format!("{k}/{of} (instances {}..{})", r.start, r.end)
        })
        .collect();
    if !missing.is_empty() {
        return Err(crate::usage(format!(
            "merge: shard{} {} missing; run {} with `hexrobust run STUDY --shard K/{of}` and merge again",
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", "),
            if missing.len() > 1 { "them" } else { "it" }
        )));
    }
    let shard_json = first.dir.join("shard.json");
    let text = first.meta["study"].as_str().context("shard.json: no study")?;
    let mut study = Study::parse(text, &shard_json)
        .map_err(|e| crate::usage(format!("the study carried in {}: {e}", shard_json.display())))?;
    // the report names the study file the shards were run from, as an unsharded run does
    if let Some(src) = first.meta["source"].as_str() {
        study.source = PathBuf::from(src);
    }
    let mut mc = study
        .montecarlo
        .clone()
        .context("the shards' study has no [montecarlo]")?;
    mc.instances = n;
    mc.seed = u32::try_from(first.meta["seed"].as_u64().unwrap_or(u64::MAX)).map_err(|_| {
        crate::usage(format!(
            "{}: the seed is not a 32-bit number",
            shard_json.display()
        ))
    })?;
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
    if let Ok(o) = out.canonicalize() {
        if let Some(s) = shards.iter().find(|s| s.dir.canonicalize().is_ok_and(|d| d == o)) {
            return Err(crate::usage(format!(
                "--out {}: is the shard {} being merged; give a directory of its own for the merged report",
                out.display(),
                s.dir.display()
            )));
        }
    }
    let report_dir = prepare_out(&out, existing)?;
    let sampler = mc.sampler(mc.instances)?;
    let nominal = study.nominal_instance();
    let mut rows = Vec::new();
    let mut secs = 0.0;
    let mut engines = Vec::new();
    let mut ordered: Vec<&Shard> = shards.iter().collect();
    ordered.sort_by_key(|s| s.k);
    for s in ordered {
        let csv = s.dir.join("instances.csv");
        let bytes = std::fs::read(&csv).with_context(|| format!("cannot read {}", csv.display()))?;
        if s.meta["rows_fnv1a64"].as_str() != Some(fnv1a64(&bytes).as_str()) {
            return Err(crate::usage(format!(
                "{}: edited or cut after shard {}/{of} was written (its content hash differs from the one in shard.json); run the shard again",
                csv.display(),
                s.k
            )));
        }
        let shard_rows = montecarlo::read_csv(&csv, &mc)?;
        for (j, r) in shard_rows.iter().enumerate() {
            let expected = s.range.start + j as u64;
            if r.index != expected {
                return Err(crate::usage(format!(
                    "{}: instance {expected} is missing (row {} holds instance {}); run shard {}/{of} again",
                    csv.display(),
                    2 + 2 * j,
                    r.index,
                    s.k
                )));
            }
            let (_, values) = mc.instance(&sampler, &nominal, r.index);
            if values != r.values {
                return Err(crate::usage(format!(
                    "{}: instance {}'s sampled parameters are not those seed {} draws: the seed or the rows were edited; run shard {}/{of} again",
                    csv.display(),
                    r.index,
                    mc.seed,
                    s.k
                )));
            }
        }
        if !s.meta["run"]["stopped_early_at"].is_null() {
            return Err(crate::usage(format!(
                "{}: shard {}/{of} stopped early at its target half-width and does not hold all its instances; shards to be merged must run without `target`",
                s.dir.display(),
                s.k
            )));
        }
        if shard_rows.len() as u64 != s.range.end - s.range.start {
            return Err(crate::usage(format!(
                "{}: holds {} of its {} instances (the last, {}, is missing); run shard {}/{of} again",
                csv.display(),
                shard_rows.len(),
                s.range.end - s.range.start,
                s.range.start + shard_rows.len() as u64,
                s.k
            )));
        }
        rows.extend(shard_rows);
        secs += s.meta["run"]["seconds"].as_f64().unwrap_or(0.0);
        engines.push(s.meta["run"]["engine"].as_str().unwrap_or("?").to_string());
    }
    let steps = first.meta["control_steps"].as_u64().unwrap_or(0) as usize;
    let sp = study.setpoints()?.truncated(steps);
    engines.dedup();
    let run_info = json!({"engine": engines.join(", "), "seconds": secs, "stopped_early_at": null,
                          "control_steps": sp.len(), "duration_s": (sp.len() - 1) as f64 * study.dt_s,
                          "merged_from": dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>()});
    finish(&study, &mc, &sp, &rows, run_info, report_dir)
}
