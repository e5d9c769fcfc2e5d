//! `hexrobust calibrate`: the constrained fit of a study's free parameters to the
//! paper's targets, per model structure ([`hexrobust::analysis::calibrate`]).

use anyhow::{Context, Result};
use hexrobust::analysis::calibrate::{self, CalibrateError, Request};
use hexrobust::report::{self, ExistingFiles, ReportDir};
use hexrobust::study::Study;
use std::path::PathBuf;

/// What the command was given.
pub struct Args {
    pub study: PathBuf,
    pub structures: Option<String>,
    pub evaluations: Option<u64>,
    pub restarts: Option<u64>,
    pub seed: Option<u32>,
    pub out: Option<PathBuf>,
    pub existing: ExistingFiles,
    pub write_study: Option<PathBuf>,
    pub overrides: Vec<String>,
}

/// A refused setting is bad input (exit 2); anything else a failure.
fn error(e: CalibrateError) -> anyhow::Error {
    match e {
        CalibrateError::Settings { .. } => crate::usage(e.to_string()),
        CalibrateError::Study(e) => anyhow::Error::new(e),
        CalibrateError::Budget(e) => anyhow::Error::new(e),
    }
}

/// `--structures a,b,c`.
fn structure_list(text: &str) -> Result<Vec<String>> {
    let names: Vec<String> = text.split(',').map(|s| s.trim().to_string()).collect();
    if names.iter().any(String::is_empty) {
        let known: Vec<&str> = calibrate::structures::STRUCTURES.iter().map(|s| s.name).collect();
        return Err(crate::usage(format!(
            "--structures `{text}`: give structure names separated by commas, e.g. --structures base,initial (the structures: {})",
            known.join(", ")
        )));
    }
    Ok(names)
}

pub fn run(a: Args) -> Result<()> {
    let study = Study::load_with(&a.study, &a.overrides)?;
    let req = Request {
        structures: a.structures.as_deref().map(structure_list).transpose()?,
        evaluations: a.evaluations,
        restarts: a.restarts,
        seed: a.seed,
    };
    let write_study = a
        .write_study
        .as_deref()
        .map(calibrate::check_new_file)
        .transpose()
        .map_err(error)?;
    let plan = calibrate::plan(&study, &req).map_err(error)?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("reports").join(format!("{}-calibrate", study.name)));
    let dir =
        ReportDir::prepare_planned(&out, a.existing, &report::calibrate::plan()).map_err(crate::refusal)?;
    for n in dir.notices() {
        warn!("{n}");
    }
    say!(
        "{}: fitting {} with {} evaluations per restart and {} restarts (seed {})",
        study.name,
        plan.structures.join(", "),
        plan.evaluations,
        plan.restarts,
        plan.seed
    );
    let bar = std::sync::Mutex::new(crate::progress::Bar::new(false));
    let result = calibrate::calibrate(&study, &plan, &|done, total| {
        if let Ok(mut b) = bar.lock() {
            b.set("evaluations", done, total);
        }
    })
    .map_err(error)?;
    drop(bar);
    report::calibrate::write(dir.path(), &study, &result)?;
    let installed = dir.out().to_path_buf();
    dir.commit()?;
    say!("{}", report::calibrate::table(&result));
    if let Some(path) = write_study {
        let Some(best) = calibrate::best_fit(&result) else {
            return Err(crate::usage(format!(
                "--write-study {}: no structure was fitted, so there is no best point to write",
                path.display()
            )));
        };
        let text = calibrate::study_with(&study, &result, best).map_err(error)?;
        // never overwrite: the file is created new
        use std::io::Write as _;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        f.write_all(text.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        say!(
            "study with the best point of {} written to {}",
            best.label,
            path.display()
        );
    }
    say!(
        "{} evaluations; report written to {}",
        result.evaluations_count,
        installed.join("report.html").display()
    );
    Ok(())
}
