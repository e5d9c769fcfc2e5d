//! The `hexrobust` command line: a thin layer over the library.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use hexrobust::controller::ControllerKind;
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
        } => {
            let study = Study::load_with(&study, &overrides)?;
            let sp = study.setpoints()?;
            let mut results = Vec::new();
            for kind in ControllerKind::ALL {
                let (metrics, trace) = sim::simulate::<f64>(&study.scenario(kind), &sp, Record::Every);
                if metrics.diverged {
                    eprintln!(
                        "warning: the {} run diverged at t = {:.3} s; its metrics cover the steps before",
                        kind.label(),
                        metrics.duration_s
                    );
                }
                results.push(ControllerResult { kind, metrics, trace });
            }
            let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
            let files = report::write_paper_report(&study, &results, &out)?;
            println!("{}", report::comparison_table(&study, &results));
            println!(
                "backend: cpu (f64). Report written to {} ({} files): {}",
                out.display(),
                files.len(),
                out.join("report.html").display()
            );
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
