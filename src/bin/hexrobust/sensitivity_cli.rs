//! `hexrobust sensitivity`: Sobol' indices of a study, or of a design file.

use anyhow::Result;
use hexrobust::analysis::sobol::{self, Bootstrap, Design};
use hexrobust::engine::BackendChoice;
use hexrobust::report::{self, ExistingFiles};
use hexrobust::study::Study;
use std::path::{Path, PathBuf};

/// What the command was given.
pub struct Args {
    pub study: Option<PathBuf>,
    pub design: Option<PathBuf>,
    pub base_samples: u64,
    pub per_leg: bool,
    pub seed: Option<u32>,
    pub bootstrap: usize,
    pub out: Option<PathBuf>,
    pub existing: ExistingFiles,
    pub overrides: Vec<String>,
    pub backend: BackendChoice,
    pub adapter: Option<String>,
    pub duration_s: Option<f64>,
    pub json: bool,
}

/// `--base-samples`: a power of two from 4 to 2^30.
pub fn parse_base_samples(text: &str) -> Result<u64, String> {
    let fix = "give a power of two from 4 to 1073741824, e.g. 256";
    match text.trim().parse::<u64>() {
        Ok(n) if (4..=1 << 30).contains(&n) && n.is_power_of_two() => Ok(n),
        Ok(_) => Err(format!("not a power of two in range; {fix}")),
        Err(_) => Err(format!("not a whole number; {fix}")),
    }
}

pub fn run(a: Args) -> Result<()> {
    if a.bootstrap < 10 {
        return Err(crate::usage(format!(
            "--bootstrap {}: give at least 10 resamples (1000 by default, at most 1,000,000)",
            a.bootstrap
        )));
    }
    if let Some(path) = &a.design {
        return run_design(path, &a);
    }
    let path = a.study.as_deref().expect("clap requires STUDY or --design");
    let study = Study::load_with(path, &a.overrides)?;
    let Some(mc) = study.montecarlo.clone() else {
        return Err(crate::usage(format!(
            "{}: the study has no [montecarlo] table; sensitivity needs its [uncertainty] tables (see studies/robustness.toml)",
            path.display()
        )));
    };
    let seed = a.seed.unwrap_or(mc.seed);
    let design =
        Design::new(&study, &mc, a.base_samples, a.per_leg, seed).map_err(|e| crate::usage(e.to_string()))?;
    design
        .check_memory(
            &study,
            &mc,
            Bootstrap {
                resamples: a.bootstrap,
                seed,
            },
        )
        .map_err(|e| crate::usage(e.to_string()))?;
    let mut sp = study.setpoints()?;
    if let Some(d) = a.duration_s {
        let path_s = (sp.len() - 1) as f64 * study.dt_s;
        if !(d.is_finite() && d >= study.dt_s && d <= path_s + 0.5 * study.dt_s) {
            return Err(crate::usage(format!(
                "--duration-s {d}: give a number of seconds from one control step ({} s) to the path's {path_s:.3} s",
                study.dt_s
            )));
        }
        sp = sp.truncated((d / study.dt_s).round() as usize + 1);
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("reports").join(format!("{}-sensitivity", study.name)));
    let dir = crate::mc_cli::prepare_out(&out, a.existing)?;
    let backend = crate::mc_cli::decide_backend(a.backend, a.adapter.as_deref());
    if !a.json {
        say!(
            "{}: {} factors, N = {} base rows: {} parameter points under {} controllers",
            study.name,
            design.k(),
            design.n,
            design.evaluations(),
            study.controllers.len()
        );
    }
    let boot = Bootstrap {
        resamples: a.bootstrap,
        seed,
    };
    let total = design.evaluations();
    let mut bar = crate::progress::Bar::new(a.json);
    let done = report::sobol::run_and_write(
        &study,
        &mc,
        &sp,
        &design,
        boot,
        backend,
        a.adapter.as_deref(),
        dir,
        |done| bar.set("parameter points", done, total),
    )?;
    drop(bar);
    for n in &done.notices {
        warn!("{n}");
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&done.summary)?);
    } else {
        say!("{}", report::sobol::table(&study, &done.summary));
        let run = done.summary.run.as_ref();
        say!(
            "{} runs on {} in {:.1} s; report written to {}",
            done.summary.evaluations * study.controllers.len() as u64,
            run.map_or("-", |r| r.engine.as_str()),
            run.map_or(0.0, |r| r.seconds),
            done.out.join("report.html").display()
        );
    }
    Ok(())
}

fn run_design(path: &Path, a: &Args) -> Result<()> {
    if a.per_leg || a.out.is_some() || !a.overrides.is_empty() || a.duration_s.is_some() {
        return Err(crate::usage(
            "--design FILE estimates the indices of the file's outputs: --per-leg, --out, --set and --duration-s apply to a study, not to a design file",
        ));
    }
    if a.bootstrap > sobol::MAX_RESAMPLES {
        sobol::check_bootstrap(a.bootstrap, 0, 0, 0).map_err(crate::usage)?;
    }
    let d = sobol::read_design(path).map_err(|e| crate::usage(e.to_string()))?;
    let held = d.x.iter().map(|r| 40 + 8 * r.len() as u64).sum::<u64>()
        + d.y.iter().map(|y| 40 + 8 * y.len() as u64).sum::<u64>();
    sobol::check_bootstrap(a.bootstrap, d.factors.len(), d.n as u64, held).map_err(crate::usage)?;
    let s = sobol::analyse_design(
        &d,
        Bootstrap {
            resamples: a.bootstrap,
            seed: a.seed.unwrap_or(0),
        },
    );
    if a.json {
        say!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        say!(
            "{}: N = {} base rows, {} factors, {} outputs",
            path.display(),
            s.base_samples,
            s.factors.len(),
            s.outputs.len()
        );
        say!("{}", report::sobol::design_table(&s));
    }
    Ok(())
}
