//! The `hexrobust` command line: a thin layer over the library.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use hexrobust::controller::ControllerKind;
use hexrobust::engine::{self, Backend, BackendChoice, CpuBackend, GpuBackend, Population};
use hexrobust::gpu::Gpu;
use std::sync::Arc;
use std::time::Instant;

mod bench;
mod mc_cli;
use hexrobust::kinematics::{self, FkOptions};
use hexrobust::report::{self, ControllerResult};
use hexrobust::sim::{self, Record, TraceStep};
use hexrobust::study::Study;
use std::path::{Path, PathBuf};

/// The nominal study, built in so that `ik` and `fk` work from any directory.
const PAPER_STUDY: &str = include_str!("../studies/paper.toml");

#[derive(Parser)]
#[command(
    name = "hexrobust",
    version,
    about = "Robustness studies of PI and sliding-mode leg control for a Stewart platform"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a study under PI and SMC and write its report.
    Run {
        /// Study file (TOML).
        study: PathBuf,
        /// Report directory [default: reports/<study name>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a study value before validation, e.g. `--set controllers.smc.eta=0.5`
        /// (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Where to compute: `auto` takes a hardware GPU when one exists and otherwise
        /// the CPU, with a one-line notice (a software adapter such as lavapipe only
        /// with `gpu`); `gpu` the GPU only; `cpu` the CPU only.
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
        /// Use the first adapter whose name contains this (see `hexrobust devices`).
        #[arg(long)]
        adapter: Option<String>,
        /// Simulate this many instances and report their statistics instead of the
        /// paper report (instance i differs by its sensor-noise draws and, with
        /// --spread, by its plant parameters).
        #[arg(long)]
        instances: Option<u64>,
        /// With --instances: scale every plant parameter of each instance by a factor
        /// uniform in [1 - SPREAD, 1 + SPREAD] (e.g. 0.2).
        #[arg(long, default_value_t = 0.0)]
        spread: f64,
        /// Cut the trajectory to its first SECONDS (for scale tests and benchmarks).
        #[arg(long, value_name = "SECONDS")]
        duration_s: Option<f64>,
        /// With a [montecarlo] study: override its seed.
        #[arg(long)]
        seed: Option<u32>,
        /// With a [montecarlo] study: run shard K of N (K from 0) and write partial
        /// results for `hexrobust merge`.
        #[arg(long, value_name = "K/N")]
        shard: Option<String>,
    },
    /// Combine the partial results of `run --shard K/N` into the report an unsharded
    /// run writes.
    Merge {
        /// The shard directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Report directory [default: reports/<study name>].
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The a-priori bound on the SMC's switching gain η over the study's uncertainty
    /// box: continuous time, and with the sensor's and the sampling's terms.
    Bound {
        study: PathBuf,
        /// Margin ε of the reaching condition (N).
        #[arg(long, default_value_t = 0.5)]
        epsilon_n: f64,
        #[arg(long)]
        json: bool,
    },
    /// List the GPU adapters wgpu can see.
    Devices {
        #[arg(long)]
        json: bool,
    },
    /// Throughput of each backend in actuator-steps per second.
    Bench {
        /// Study whose model and path are timed [default: the built-in studies/paper.toml].
        #[arg(long)]
        study: Option<PathBuf>,
        /// Seconds of work per measurement (each backend is timed on a workload that
        /// takes at least this long).
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Skip the GPU.
        #[arg(long)]
        cpu_only: bool,
        #[arg(long)]
        adapter: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Check a study file and its trajectory without running it.
    Validate { study: PathBuf },
    /// Write one run's full 1 kHz time series as CSV.
    Trace {
        study: PathBuf,
        #[arg(long, value_enum)]
        controller: ControllerKind,
        /// Output CSV file.
        #[arg(long)]
        out: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Inverse kinematics: leg lengths (mm) for a pose.
    Ik {
        /// x,y,z in mm and alpha,beta,gamma in degrees (R = Rz(alpha) Ry(beta) Rx(gamma)).
        #[arg(long, value_name = "x,y,z,alpha,beta,gamma", allow_hyphen_values = true)]
        pose: String,
        /// Take the geometry from this study [default: the built-in studies/paper.toml].
        #[arg(long)]
        study: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Forward kinematics: the pose for six leg lengths (mm), by Newton–Raphson.
    Fk {
        #[arg(long, value_name = "l1,l2,l3,l4,l5,l6")]
        lengths: String,
        #[arg(long)]
        study: Option<PathBuf>,
        /// Initial guess x,y,z (mm), alpha,beta,gamma (deg) [default: home pose].
        #[arg(long, allow_hyphen_values = true)]
        guess: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn load_study(path: Option<&Path>) -> Result<Study> {
    Ok(match path {
        Some(p) => Study::load(p)?,
        None => Study::parse(PAPER_STUDY, Path::new("studies/paper.toml (built in)"))?,
    })
}

fn parse_six(text: &str, what: &str) -> Result<[f64; 6]> {
    let vals: Vec<f64> = text
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: `{}` is not a number", s.trim()))
        })
        .collect::<Result<_>>()?;
    if vals.len() != 6 {
        bail!("{what}: expected 6 comma-separated numbers, got {}", vals.len());
    }
    if let Some(v) = vals.iter().find(|v| !v.is_finite()) {
        bail!("{what}: {v} is not a finite number");
    }
    Ok([vals[0], vals[1], vals[2], vals[3], vals[4], vals[5]])
}

fn pose_si(p: [f64; 6]) -> [f64; 6] {
    [
        p[0] * 1e-3,
        p[1] * 1e-3,
        p[2] * 1e-3,
        p[3].to_radians(),
        p[4].to_radians(),
        p[5].to_radians(),
    ]
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run {
            study,
            out,
            overrides,
            backend,
            adapter,
            instances,
            spread,
            duration_s,
            seed,
            shard,
        } => {
            let study = Study::load_with(&study, &overrides)?;
            let mut sp = study.setpoints()?;
            if let Some(d) = duration_s {
                if d.is_nan() || d <= 0.0 {
                    bail!("--duration-s: give a positive number of seconds");
                }
                sp = sp.truncated((d / study.dt_s).round() as usize + 1);
            }
            if study.montecarlo.is_some() {
                return mc_cli::run(
                    &study,
                    &sp,
                    instances,
                    seed,
                    shard.as_deref(),
                    backend,
                    adapter.as_deref(),
                    out,
                );
            }
            if seed.is_some() || shard.is_some() {
                bail!(
                    "--seed and --shard apply to studies with a [montecarlo] table; {} has none",
                    study.source.display()
                );
            }
            if let Some(n) = instances {
                return cli_many(&study, &sp, n, spread, backend, adapter.as_deref(), out);
            }
            let (results, engine) = single_runs(&study, &sp, backend, adapter.as_deref())?;
            let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
            let files = report::write_paper_report_with(&study, &results, &out, &engine)?;
            println!("{}", report::comparison_table(&study, &results));
            println!(
                "backend: {engine}. Report written to {} ({} files): {}",
                out.display(),
                files.len(),
                out.join("report.html").display()
            );
        }
        Command::Merge { dirs, out } => mc_cli::merge(&dirs, out)?,
        Command::Bound {
            study,
            epsilon_n,
            json,
        } => {
            let s = Study::load(&study)?;
            let a = hexrobust::bound::analyse(&s, &s.setpoints()?, epsilon_n)
                .map_err(|e| anyhow::anyhow!("{}: {e}", study.display()))?;
            let boxes =
                hexrobust::bound::study_boxes(&s).map_err(|e| anyhow::anyhow!("{}: {e}", study.display()))?;
            let c = &s.raw.controllers.smc;
            let b = a.continuous;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({"bound": b, "analysis": a, "eta": c.eta,
                        "epsilon_n": epsilon_n, "boxes": boxes})
                    )?
                );
            } else {
                println!(
                    "eta_min = {:.4} (continuous time; |p~|max = {:.3} N, reached at t = {:.3} s on leg {}); the study's eta = {} is {:.2} x eta_min",
                    b.eta_min,
                    b.p_tilde_max_n,
                    b.step as f64 * s.dt_s,
                    b.leg + 1,
                    c.eta,
                    c.eta / b.eta_min
                );
                let t = a.terms;
                println!(
                    "sampled: eta_min = {:.4} ({:.4} before the filter's lag on the switching) with the velocity estimate's error {:.2} mm/s (quantisation {:.2}, filter lag {:.2}) and the position's {:.3} mm in the law's cancellation; sensor noise (v-hat sd {:.2} mm/s) is measured by Monte Carlo, not bounded",
                    a.eta_min_sampled,
                    a.sampled.eta_min,
                    t.velocity_error_m_s * 1e3,
                    t.velocity_quantisation_m_s * 1e3,
                    t.velocity_lag_m_s * 1e3,
                    t.position_error_m * 1e3,
                    t.velocity_noise_sd_m_s * 1e3
                );
                println!(
                    "saturation: the law saturates on the path above eta = {:.3} (largest equivalent duty {:.3})",
                    a.eta_saturation, a.max_equivalent_duty
                );
            }
        }
        Command::Devices { json } => {
            let list = hexrobust::gpu::adapters();
            if json {
                println!("{}", serde_json::to_string_pretty(&list)?);
            } else if list.is_empty() {
                println!("no GPU adapters found (runs will use the CPU); on Debian, `apt-get install mesa-vulkan-drivers libvulkan1` gives a software one");
            } else {
                println!("{:<40} {:<8} {:<14} driver", "adapter", "backend", "type");
                for a in &list {
                    println!(
                        "{:<40} {:<8} {:<14} {}",
                        a.name, a.backend, a.device_type, a.driver
                    );
                }
            }
        }
        Command::Bench {
            study,
            seconds,
            cpu_only,
            adapter,
            json,
        } => {
            let s = load_study(study.as_deref())?;
            let rows = bench::run(&s, seconds, cpu_only, adapter.as_deref())?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                println!("{}", bench::table(&rows));
            }
        }
        Command::Validate { study } => {
            let s = Study::load(&study)?;
            let sp = s.setpoints()?;
            println!(
                "{}: valid; trajectory of {:.2} s ({} control steps) stays inside the stroke",
                study.display(),
                (sp.len() - 1) as f64 * s.dt_s,
                sp.len()
            );
        }
        Command::Trace {
            study,
            controller,
            out,
            overrides,
        } => {
            let s = Study::load_with(&study, &overrides)?;
            let sp = s.setpoints()?;
            let (_, trace) = sim::simulate::<f64>(&s.scenario(controller), &sp, Record::Every);
            write_trace_csv(&trace.steps, &out)?;
            println!("wrote {} rows to {}", trace.steps.len(), out.display());
        }
        Command::Ik { pose, study, json } => {
            let s = load_study(study.as_deref())?;
            let p = parse_six(&pose, "--pose")?;
            let joints = s.geometry.joints::<f64>();
            let l = kinematics::leg_lengths(&joints, &pose_si(p));
            let stroke = kinematics::inverse(&joints, &pose_si(p)).err();
            let l_mm = l.map(|v| v * 1e3);
            if json {
                let v = serde_json::json!({
                    "pose": {"x_mm": p[0], "y_mm": p[1], "z_mm": p[2], "alpha_deg": p[3], "beta_deg": p[4], "gamma_deg": p[5]},
                    "lengths_mm": l_mm,
                    "within_stroke": stroke.is_none(),
                    "stroke_mm": [s.geometry.stroke_min_m * 1e3, s.geometry.stroke_max_m * 1e3],
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!("pose: x {:.3} mm, y {:.3} mm, z {:.3} mm, alpha {:.3} deg, beta {:.3} deg, gamma {:.3} deg", p[0], p[1], p[2], p[3], p[4], p[5]);
                println!("{:<5} {:>12}", "leg", "length (mm)");
                for (i, v) in l_mm.iter().enumerate() {
                    println!("l{:<4} {:>12.4}", i + 1, v);
                }
            }
            if let Some(e) = stroke {
                bail!("the pose is unreachable: {e}");
            }
        }
        Command::Fk {
            lengths,
            study,
            guess,
            json,
        } => {
            let s = load_study(study.as_deref())?;
            let l = parse_six(&lengths, "--lengths")?.map(|v| v * 1e-3);
            let joints = s.geometry.joints::<f64>();
            let g = match guess {
                Some(g) => pose_si(parse_six(&g, "--guess")?),
                None => [0.0, 0.0, s.geometry.home_height_m, 0.0, 0.0, 0.0],
            };
            let (pose, iterations) = kinematics::forward(&joints, &l, &g, FkOptions::for_precision::<f64>())?;
            let p = [
                pose[0] * 1e3,
                pose[1] * 1e3,
                pose[2] * 1e3,
                pose[3].to_degrees(),
                pose[4].to_degrees(),
                pose[5].to_degrees(),
            ];
            let residual = kinematics::leg_lengths(&joints, &pose)
                .iter()
                .zip(&l)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                * 1e3;
            if json {
                let v = serde_json::json!({
                    "pose": {"x_mm": p[0], "y_mm": p[1], "z_mm": p[2], "alpha_deg": p[3], "beta_deg": p[4], "gamma_deg": p[5]},
                    "iterations": iterations,
                    "max_length_residual_mm": residual,
                });
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!("{:<6} {:>12}", "coord", "value");
                for (name, unit, v) in [
                    ("x", "mm", p[0]),
                    ("y", "mm", p[1]),
                    ("z", "mm", p[2]),
                    ("alpha", "deg", p[3]),
                    ("beta", "deg", p[4]),
                    ("gamma", "deg", p[5]),
                ] {
                    println!("{name:<6} {v:>12.6} {unit}");
                }
                println!("converged in {iterations} Newton–Raphson iterations; largest length residual {residual:.2e} mm");
            }
        }
    }
    Ok(())
}

/// The paper report's two runs: metrics on the chosen backend; time series replayed on
/// the CPU (in f32 when the metrics came from the GPU, so they are the same model).
fn single_runs(
    study: &Study,
    sp: &hexrobust::trajectory::Setpoints,
    backend: BackendChoice,
    adapter: Option<&str>,
) -> Result<(Vec<ControllerResult>, String)> {
    let gpu = match backend {
        BackendChoice::Cpu => None,
        BackendChoice::Gpu => Some(Arc::new(Gpu::acquire(adapter)?)),
        BackendChoice::Auto => match engine::auto_gpu(adapter) {
            Ok(g) => Some(g),
            Err(notice) => {
                eprintln!("{notice}");
                None
            }
        },
    };
    let mut results = Vec::new();
    let mut engine = report::CPU_ENGINE.to_string();
    for kind in ControllerKind::ALL {
        let sc = study.scenario(kind);
        let (metrics, trace) = match &gpu {
            None => sim::simulate::<f64>(&sc, sp, Record::Every),
            Some(g) => {
                let mut b = GpuBackend::new(g.clone(), &sc.run, sp, 1)?;
                engine = format!("{} (f32); figures replayed on the CPU in f32", b.describe());
                let metrics = b.run_batch(std::slice::from_ref(&sc.instance))?.remove(0);
                (metrics, sim::simulate::<f32>(&sc, sp, Record::Every).1)
            }
        };
        if metrics.diverged {
            eprintln!(
                "warning: the {} run diverged at t = {:.3} s; its metrics cover the steps before",
                kind.label(),
                metrics.duration_s
            );
        }
        results.push(ControllerResult { kind, metrics, trace });
    }
    Ok((results, engine))
}

/// `run --instances N`: both controllers over N instances, statistics in bounded memory.
fn cli_many(
    study: &Study,
    sp: &hexrobust::trajectory::Setpoints,
    n: u64,
    spread: f64,
    choice: BackendChoice,
    adapter: Option<&str>,
    out: Option<PathBuf>,
) -> Result<()> {
    if n == 0 {
        bail!("--instances: give at least one instance");
    }
    if !(0.0..1.0).contains(&spread) {
        bail!("--spread: give a fraction in [0, 1), e.g. 0.2 for ±20 %");
    }
    let population = Population {
        nominal: study.nominal_instance(),
        spread,
        seed: study.seed,
    };
    let mut per_controller = serde_json::Map::new();
    println!(
        "{} instances over {:.3} s of the path ({} control steps), spread ±{:.0} %",
        n,
        (sp.len() - 1) as f64 * study.dt_s,
        sp.len(),
        spread * 100.0
    );
    for kind in ControllerKind::ALL {
        let run = study.run_spec(kind);
        let (backend, notice) = engine::select(choice, adapter, &run, sp)?;
        if let Some(n) = notice {
            eprintln!("{n}");
        }
        let fallback = || Box::new(CpuBackend::new(&run, sp, 0)) as Box<dyn Backend>;
        let fb: Option<&dyn Fn() -> Box<dyn Backend>> = if choice == BackendChoice::Auto {
            Some(&fallback)
        } else {
            None
        };
        let started = Instant::now();
        let r = engine::run_many(backend, fb, &population, n, |_| {})?;
        let secs = started.elapsed().as_secs_f64();
        for notice in &r.notices {
            eprintln!("{notice}");
        }
        let a = &r.aggregate;
        let rate = n as f64 * sp.len() as f64 * 6.0 / secs;
        println!(
            "{:<4} on {}: {:.2} s, {:.3e} actuator-steps/s; diverged {}, FK failures {}",
            kind.label(),
            r.backends.join(" then "),
            secs,
            rate,
            a.diverged,
            a.fk_failures
        );
        println!("     {:<44} {:>12} {:>12} {:>12}", "metric", "mean", "min", "max");
        for (name, s) in [
            (
                "average accumulated absolute error (mm)",
                &a.mean_abs_error_sum_mm,
            ),
            ("peak leg error (mm)", &a.peak_leg_error_mm),
            ("average total power (W)", &a.mean_power_w),
            ("focus yield (fraction)", &a.focus_yield),
            ("max |z error| (mm)", &a.max_pose_error_z_mm),
            (
                "chattering: mean |Δd| per step",
                &a.chattering_mean_abs_duty_change_per_step,
            ),
        ] {
            println!(
                "     {:<44} {:>12.5} {:>12.5} {:>12.5}",
                name, s.mean, s.min, s.max
            );
        }
        per_controller.insert(
            kind.name().into(),
            serde_json::json!({"aggregate": a, "backends": r.backends, "notices": r.notices, "seconds": secs, "actuator_steps_per_s": rate}),
        );
    }
    let out = out.unwrap_or_else(|| PathBuf::from("reports").join(format!("{}-instances", study.name)));
    let peak_rss_mib = peak_resident_mib();
    if let Some(m) = peak_rss_mib {
        println!("peak resident memory: {m:.1} MiB");
    }
    let summary = serde_json::json!({
        "study": study.name, "source": study.source, "instances": n, "spread": spread,
        "control_steps": sp.len(), "controllers": per_controller, "peak_resident_mib": peak_rss_mib,
    });
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join("summary.json");
    let tmp = out.join(format!(".summary.json.tmp-{}", std::process::id()));
    std::fs::write(&tmp, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("cannot write {}", path.display()))?;
    println!("summary written to {}", path.display());
    Ok(())
}

/// The process's peak resident set (VmHWM) in MiB, where the OS reports it (Linux).
fn peak_resident_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Writes the trace to a temporary file beside `out` and renames it: whole or nothing.
fn write_trace_csv(steps: &[TraceStep], out: &Path) -> Result<()> {
    let tmp = out.with_extension(format!("csv.tmp-{}", std::process::id()));
    let result = (|| -> Result<()> {
        let mut w =
            csv::Writer::from_path(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        let mut header = vec!["t_s".to_string()];
        for (name, unit) in [
            ("l_d", "mm"),
            ("l", "mm"),
            ("l_meas", "mm"),
            ("v_est", "mm_s"),
            ("e", "mm"),
            ("duty", ""),
            ("power", "w"),
            ("s", "mm_s"),
        ] {
            for i in 1..=6 {
                header.push(if unit.is_empty() {
                    format!("{name}{i}")
                } else {
                    format!("{name}{i}_{unit}")
                });
            }
        }
        header.extend(["abs_error_sum_mm", "total_power_w"].map(String::from));
        for prefix in ["pose_d", "pose"] {
            for c in ["x_mm", "y_mm", "z_mm", "alpha_deg", "beta_deg", "gamma_deg"] {
                header.push(format!("{prefix}_{c}"));
            }
        }
        w.write_record(&header)?;
        for st in steps {
            let mut row = vec![format!("{:.4}", st.t_s)];
            for arr in [
                &st.l_d_mm,
                &st.l_mm,
                &st.l_meas_mm,
                &st.v_est_mm_s,
                &st.e_mm,
                &st.duty,
                &st.power_w,
                &st.s_mm_s,
            ] {
                row.extend(arr.iter().map(|v| format!("{v:.6}")));
            }
            row.push(format!("{:.6}", st.abs_error_sum_mm));
            row.push(format!("{:.6}", st.total_power_w));
            row.extend(st.pose_d.iter().map(|v| format!("{v:.6}")));
            match st.pose {
                Some(p) => row.extend(p.iter().map(|v| format!("{v:.6}"))),
                None => row.extend(std::iter::repeat_n(String::new(), 6)),
            }
            w.write_record(&row)?;
        }
        w.flush()?;
        Ok(())
    })();
    match result {
        Ok(()) => std::fs::rename(&tmp, out).with_context(|| format!("cannot write {}", out.display())),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}
