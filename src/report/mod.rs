//! The paper report: the PI and SMC runs of a study written out as figures (PNG and
//! SVG), a machine-readable `summary.json` and a self-contained `report.html`.
//!
//! Layout of a report directory:
//!
//! ```text
//! out_dir/report.html            the page (CSS inline, figures embedded as data URIs)
//! out_dir/summary.json           metrics, parameters, paper figures and the comparison
//! out_dir/figures/<name>.png     every figure as a bitmap at twice its layout size (2000 px wide) …
//! out_dir/figures/<name>.svg     … and as a vector drawing
//! ```
//!
//! Reports are written whole or not at all, and never over files hexrobust did not
//! write: every report and output file goes through [`writer`], which stages it beside
//! its destination and installs it in one step once every file is written. On an error
//! the staging directory is removed and the previous report is left as it was.
//!
//! - `summary` — `summary.json`, the comparison rows and the terminal table;
//! - `figures` — the figures of the paper's Section 4 (Figs 7–10) and their drawing;
//! - `model` — the page's "Model and calibration" section;
//! - `margins` — the "Classical margins" section (Bode and Nyquist figures, tables);
//! - `page` — the HTML page;
//! - `sobol` — the sensitivity analysis's report (Sobol' indices, tornado charts);
//! - `worst_case` — the worst-case search's report (the found platforms, convergence);
//! - `rare` — the rare-event estimator's report (subset simulation's levels);
//! - `writer` — staging, locking and atomic installation of every output.

pub mod calibrate;
pub mod calibration;
pub(crate) mod chart;
pub mod coupling;
mod figures;
pub mod gain_study;
pub(crate) mod html;
pub mod margins;
mod model;
pub mod montecarlo;
mod page;
pub mod provenance;
pub mod rare;
mod raster;
pub mod schema;
pub mod shard;
pub mod sobol;
mod summary;
pub mod sweep;
#[cfg(test)]
mod tests;
pub mod trace;
pub mod verdict;
pub mod worst_case;
pub mod writer;

pub use calibration::targets_table;
pub use summary::{comparison_table, summary_json, summary_json_calibrated, summary_json_with};

use crate::model::controller::Law;
use crate::study::Study;
use std::path::{Path, PathBuf};
pub use writer::{ExistingFiles, ReportDir, WriteError};

pub use crate::analysis::paper::{ControllerResult, CPU_ENGINE};

/// A report that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("figure {figure}: {message}")]
    Plot { figure: String, message: String },
    #[error("cannot report these results: {message}")]
    Results { message: String },
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error(transparent)]
    Run(#[from] crate::analysis::montecarlo::McError),
}

/// File names inside a report directory.
pub const REPORT_HTML: &str = "report.html";
pub const SUMMARY_JSON: &str = "summary.json";
pub const FIGURES_DIR: &str = "figures";

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The results in report order: the study's order of its controllers.
pub(crate) fn ordered(results: &[ControllerResult]) -> Vec<&ControllerResult> {
    results.iter().collect()
}

/// The result the paper's figure for `law` is compared with: the controller named as
/// the law, else the only controller of that law.
pub(crate) fn find(results: &[ControllerResult], law: Law) -> Option<&ControllerResult> {
    let named = results
        .iter()
        .find(|r| r.controller.law == law && r.controller.name == law.name());
    let of_law: Vec<&ControllerResult> = results.iter().filter(|r| r.controller.law == law).collect();
    named.or(match of_law.as_slice() {
        [one] => Some(*one),
        _ => None,
    })
}

fn check_results(results: &[ControllerResult]) -> Result<(), ReportError> {
    if results.is_empty() {
        return Err(ReportError::Results {
            message: "there are no runs to report".into(),
        });
    }
    for (i, r) in results.iter().enumerate() {
        if results[..i]
            .iter()
            .any(|q| q.controller.name == r.controller.name)
        {
            return Err(ReportError::Results {
                message: format!("the {} controller is given twice", r.controller.label()),
            });
        }
        if r.metrics.controller != r.controller.law {
            return Err(ReportError::Results {
                message: format!(
                    "the {} result carries metrics of the {} controller",
                    r.controller.label(),
                    r.metrics.controller.label()
                ),
            });
        }
        if r.trace.steps.is_empty() {
            return Err(ReportError::Results {
                message: format!(
                    "the {} run has no trace: simulate it with Record::Frames or Record::Every",
                    r.controller.label()
                ),
            });
        }
    }
    Ok(())
}

/// The temporary directory a report is staged in, and the files written there so far.
pub(crate) struct Staging {
    dir: PathBuf,
    /// Paths relative to `dir`, in the order they were written.
    files: Vec<PathBuf>,
}

impl Staging {
    pub(crate) fn path(&self, rel: &Path) -> PathBuf {
        self.dir.join(rel)
    }

    /// Writes one file of the report.
    pub(crate) fn write(&mut self, rel: &Path, bytes: &[u8]) -> Result<(), ReportError> {
        let path = self.path(rel);
        std::fs::write(&path, bytes).map_err(io_error(&path))?;
        self.written(rel)
    }

    /// Records a file that was written at `self.path(rel)`.
    pub(crate) fn written(&mut self, rel: &Path) -> Result<(), ReportError> {
        let path = self.path(rel);
        let len = std::fs::metadata(&path).map_err(io_error(&path))?.len();
        if len == 0 {
            return Err(ReportError::Io {
                path,
                source: std::io::Error::other("the file was written empty"),
            });
        }
        injected_failure(self.files.len(), &path)?;
        self.files.push(rel.to_path_buf());
        Ok(())
    }
}

#[cfg(test)]
thread_local! {
    /// Tests set this to make the report fail after that many files were written.
    pub(crate) static FAIL_AFTER_FILES: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

#[cfg(test)]
fn injected_failure(written: usize, path: &Path) -> Result<(), ReportError> {
    if FAIL_AFTER_FILES.get() == Some(written) {
        return Err(ReportError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other("failure injected by a test"),
        });
    }
    Ok(())
}

#[cfg(not(test))]
#[inline(always)]
fn injected_failure(_written: usize, _path: &Path) -> Result<(), ReportError> {
    Ok(())
}

/// Writes the whole report into `out_dir` and returns the paths of the files written,
/// figures first.
///
/// Reports are written whole or not at all, through [`writer::ReportDir`]: staged
/// beside `out_dir`, then installed in one step; a directory holding files hexrobust
/// did not write is refused (see [`write_paper_report_with`] to keep them).
///
/// The metrics are taken to come from the CPU backend ([`CPU_ENGINE`]).
pub fn write_paper_report(
    study: &Study,
    results: &[ControllerResult],
    out_dir: &Path,
) -> Result<Vec<PathBuf>, ReportError> {
    write_paper_report_with(study, results, out_dir, CPU_ENGINE, ExistingFiles::Refuse)
}

/// [`write_paper_report`] for metrics computed by the backend `engine` (e.g.
/// `"gpu (f32)"`): the page and summary.json (`"engine"`) name it, and say that the
/// figures' time series (`results[i].trace`) were replayed on the CPU.
pub fn write_paper_report_with(
    study: &Study,
    results: &[ControllerResult],
    out_dir: &Path,
    engine: &str,
    existing: ExistingFiles,
) -> Result<Vec<PathBuf>, ReportError> {
    check_results(results)?;
    let dir = ReportDir::prepare(out_dir, existing)?;
    let files = write_paper_report_into(&dir, study, results, engine)?;
    let out = dir.out().to_path_buf();
    dir.commit()?;
    Ok(files.iter().map(|rel| out.join(rel)).collect())
}

/// Fills a prepared report directory with the paper report; returns the files written
/// (relative), figures first. [`ReportDir::commit`] installs them.
pub fn write_paper_report_into(
    dir: &ReportDir,
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
) -> Result<Vec<PathBuf>, ReportError> {
    write_paper_report_calibrated(dir, study, results, engine, None)
}

/// [`write_paper_report_calibrated`] with the decoupled model's distance from the
/// coupled rigid-body reference ([`crate::analysis::coupled::coupling_gap`]): a figure
/// and tables after the margins.
pub fn write_paper_report_coupled(
    dir: &ReportDir,
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    calibration: Option<&crate::analysis::calibration::Calibration>,
    coupling: Option<&crate::analysis::coupled::CouplingGap>,
) -> Result<Vec<PathBuf>, ReportError> {
    check_results(results)?;
    let mut staging = Staging {
        dir: dir.path().to_path_buf(),
        files: Vec::new(),
    };
    write_all(study, results, engine, calibration, coupling, &mut staging)?;
    Ok(staging.files)
}

/// [`write_paper_report_into`] with the comparison with the paper's figures and facts
/// ([`crate::analysis::calibration::check`]).
pub fn write_paper_report_calibrated(
    dir: &ReportDir,
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    calibration: Option<&crate::analysis::calibration::Calibration>,
) -> Result<Vec<PathBuf>, ReportError> {
    check_results(results)?;
    let mut staging = Staging {
        dir: dir.path().to_path_buf(),
        files: Vec::new(),
    };
    write_all(study, results, engine, calibration, None, &mut staging)?;
    Ok(staging.files)
}

fn write_all(
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
    calibration: Option<&crate::analysis::calibration::Calibration>,
    coupling: Option<&crate::analysis::coupled::CouplingGap>,
    staging: &mut Staging,
) -> Result<(), ReportError> {
    let fig_dir = staging.path(Path::new(FIGURES_DIR));
    std::fs::create_dir(&fig_dir).map_err(io_error(&fig_dir))?;
    let figs = figures::build(study, results);
    let mut pngs = Vec::with_capacity(figs.len());
    for fig in &figs {
        let png = figures::render(fig, staging)?;
        let bytes = std::fs::read(staging.path(&png)).map_err(io_error(&staging.path(&png)))?;
        pngs.push(bytes);
    }
    let margins = crate::analysis::margins::nominal(study);
    let margin_figs = margins::figures(study, &margins);
    let mut margin_pngs = Vec::with_capacity(margin_figs.len());
    for fig in &margin_figs {
        margin_pngs.push(chart::render(fig, staging)?);
    }
    let mut margins_html = margins::html(study, &margins, &[], &margin_figs, &margin_pngs, ("M", 1));
    if let Some(gap) = coupling {
        let fig = coupling::figure(study, gap);
        let png = chart::render(&fig, staging)?;
        margins_html.push_str(&coupling::html(study, gap, &fig, &png, "C1"));
    }
    let summary = summary::summary_json_coupled(study, results, engine, calibration, coupling);
    let text = provenance::stamped_json(&summary, study)?;
    staging.write(Path::new(SUMMARY_JSON), text.as_bytes())?;
    let html = page::render(study, results, engine, &figs, &pngs, calibration, &margins_html);
    staging.write(Path::new(REPORT_HTML), html.as_bytes())
}

/// Writes a report of one figure into `dir`, whole or not at all: `summary.json` (the
/// summary stamped with its provenance), the figure as PNG and SVG under `figures/`,
/// and `report.html` from `page(figure, png)`.
pub(crate) fn write_single_figure_report<T: serde::Serialize>(
    dir: &std::path::Path,
    study: &Study,
    summary: &T,
    fig: chart::McFigure,
    page: impl FnOnce(&chart::McFigure, &[u8]) -> String,
) -> Result<(), ReportError> {
    figures::ensure_font()?;
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let mut json = provenance::stamped_json(summary, study)?;
    if !json.ends_with('\n') {
        json.push('\n');
    }
    staging.write(std::path::Path::new(SUMMARY_JSON), json.as_bytes())?;
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let png = chart::render(&fig, &mut staging)?;
    staging.write(std::path::Path::new(REPORT_HTML), page(&fig, &png).as_bytes())
}

/// A controller's label by its name (the name itself when the study has none such).
pub(crate) fn controller_label(study: &Study, name: &str) -> String {
    study
        .controller(name)
        .map_or_else(|| name.to_string(), |c| c.label())
}

/// A controller's colour by its name: its place in the study's list.
pub(crate) fn controller_colour(study: &Study, name: &str) -> plotters::style::RGBColor {
    figures::controller_color(study.controllers.iter().position(|c| c.name == name).unwrap_or(0))
}
