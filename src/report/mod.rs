//! The paper report: the PI and SMC runs of a study written out as figures (PNG and
//! SVG), a machine-readable `summary.json` and a self-contained `report.html`.
//!
//! Layout of a report directory:
//!
//! ```text
//! out_dir/report.html            the page (CSS inline, figures embedded as data URIs)
//! out_dir/summary.json           metrics, parameters, paper figures and the comparison
//! out_dir/figures/<name>.png     every figure as a 1000-pixel-wide bitmap …
//! out_dir/figures/<name>.svg     … and as a vector drawing
//! ```
//!
//! Reports are written whole or not at all: everything goes into a temporary sibling
//! directory first, which replaces the report only once every file is written. On an
//! error the temporary directory is removed and the previous report is left as it was.
//!
//! - `summary` — `summary.json`, the comparison rows and the terminal table;
//! - `figures` — the figures of the paper's Section 4 (Figs 7–10) and their drawing;
//! - `model` — the page's "Model and calibration" section;
//! - `page` — the HTML page.

mod figures;
pub mod gain_study;
mod model;
pub mod montecarlo;
mod page;
mod summary;
#[cfg(test)]
mod tests;

pub use summary::{comparison_table, summary_json, summary_json_with};

use crate::controller::ControllerKind;
use crate::metrics::RunMetrics;
use crate::sim::Trace;
use crate::study::Study;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// One controller's run of the study: what it measured and its time series.
#[derive(Clone, Debug)]
pub struct ControllerResult {
    pub kind: ControllerKind,
    pub metrics: RunMetrics,
    pub trace: Trace,
}

/// A report that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("figure {figure}: {message}")]
    Plot { figure: String, message: String },
    #[error("cannot report these results: {message}")]
    Results { message: String },
}

/// File names inside a report directory.
pub const REPORT_HTML: &str = "report.html";
pub const SUMMARY_JSON: &str = "summary.json";
pub const FIGURES_DIR: &str = "figures";

/// The backend [`write_paper_report`] names: the CPU reference kernel in `f64`
/// ([`crate::sim::simulate`]), which also computes every figure's time series.
pub const CPU_ENGINE: &str = "cpu (f64)";

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The results in report order (PI, then SMC), at most one per controller.
pub(crate) fn ordered(results: &[ControllerResult]) -> Vec<&ControllerResult> {
    ControllerKind::ALL
        .iter()
        .filter_map(|k| find(results, *k))
        .collect()
}

/// The first result of controller `kind`.
pub(crate) fn find(results: &[ControllerResult], kind: ControllerKind) -> Option<&ControllerResult> {
    results.iter().find(|r| r.kind == kind)
}

fn check_results(results: &[ControllerResult]) -> Result<(), ReportError> {
    if results.is_empty() {
        return Err(ReportError::Results {
            message: "there are no runs to report".into(),
        });
    }
    for (i, r) in results.iter().enumerate() {
        if results[..i].iter().any(|q| q.kind == r.kind) {
            return Err(ReportError::Results {
                message: format!("the {} controller is given twice", r.kind.label()),
            });
        }
        if r.metrics.controller != r.kind {
            return Err(ReportError::Results {
                message: format!(
                    "the {} result carries metrics of the {} controller",
                    r.kind.label(),
                    r.metrics.controller.label()
                ),
            });
        }
        if r.trace.steps.is_empty() {
            return Err(ReportError::Results {
                message: format!(
                    "the {} run has no trace: simulate it with Record::Frames or Record::Every",
                    r.kind.label()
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

/// A sibling of `dir` named `<name>.<tag>-<pid>-<n>`, unique within this process.
fn sibling(dir: &Path, tag: &str) -> PathBuf {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    dir.with_file_name(format!("{name}.{tag}-{}-{n}", std::process::id()))
}

/// Writes the whole report into `out_dir` (created if missing) and returns the paths
/// of the files written, figures first.
///
/// Reports are written whole or not at all: everything is written into a temporary
/// sibling directory (`<out_dir>.tmp-<pid>-<n>`), which then replaces the report. If
/// `out_dir` holds only a previous report, the directories are swapped by renaming;
/// if it holds other files too (or is a symbolic link), those are kept and only the
/// report's files are replaced, each by a rename. On an error before that last step
/// the temporary directory is removed and the previous report is left untouched.
///
/// The metrics are taken to come from the CPU backend ([`CPU_ENGINE`]); see
/// [`write_paper_report_with`].
pub fn write_paper_report(
    study: &Study,
    results: &[ControllerResult],
    out_dir: &Path,
) -> Result<Vec<PathBuf>, ReportError> {
    write_paper_report_with(study, results, out_dir, CPU_ENGINE)
}

/// [`write_paper_report`] for metrics computed by the backend `engine` (e.g.
/// `"gpu (f32)"`): the page and summary.json (`"engine"`) name it, and say that the
/// figures' time series (`results[i].trace`) were replayed on the CPU.
pub fn write_paper_report_with(
    study: &Study,
    results: &[ControllerResult],
    out_dir: &Path,
    engine: &str,
) -> Result<Vec<PathBuf>, ReportError> {
    check_results(results)?;
    // `.`, `..` and `/` have no file name to put a sibling next to.
    let out_dir = if out_dir.file_name().is_none() {
        out_dir.canonicalize().map_err(io_error(out_dir))?
    } else {
        out_dir.to_path_buf()
    };
    if let Some(parent) = out_dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io_error(parent))?;
    }
    let tmp = sibling(&out_dir, "tmp");
    std::fs::create_dir(&tmp).map_err(io_error(&tmp))?;
    let mut staging = Staging {
        dir: tmp.clone(),
        files: Vec::new(),
    };
    let outcome = write_all(study, results, engine, &mut staging).and_then(|()| install(&staging, &out_dir));
    // After a successful install the directory is gone or empty; on an error it is
    // the partial report.
    let _ = std::fs::remove_dir_all(&tmp);
    outcome?;
    Ok(staging.files.iter().map(|rel| out_dir.join(rel)).collect())
}

fn write_all(
    study: &Study,
    results: &[ControllerResult],
    engine: &str,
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
    let summary = summary_json_with(study, results, engine);
    let mut text = serde_json::to_string_pretty(&summary).map_err(|e| ReportError::Results {
        message: format!("summary.json cannot be serialised: {e}"),
    })?;
    text.push('\n');
    staging.write(Path::new(SUMMARY_JSON), text.as_bytes())?;
    let html = page::render(study, results, engine, &figs, &pngs);
    staging.write(Path::new(REPORT_HTML), html.as_bytes())
}

/// Whether `dir` holds nothing but files a report writes.
fn only_report_files(dir: &Path) -> Result<bool, ReportError> {
    for entry in std::fs::read_dir(dir).map_err(io_error(dir))? {
        let entry = entry.map_err(io_error(dir))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        let is_dir = entry.file_type().map_err(io_error(&entry.path()))?.is_dir();
        let owned = match (name.as_ref(), is_dir) {
            (REPORT_HTML | SUMMARY_JSON, false) => true,
            (FIGURES_DIR, true) => {
                let mut all = true;
                for f in std::fs::read_dir(entry.path()).map_err(io_error(&entry.path()))? {
                    let f = f.map_err(io_error(&entry.path()))?;
                    let fname = f.file_name();
                    let fname = fname.to_string_lossy();
                    let known = figures::NAMES
                        .iter()
                        .any(|n| fname == format!("{n}.png") || fname == format!("{n}.svg"));
                    all &= known && f.file_type().map(|t| t.is_file()).unwrap_or(false);
                }
                all
            }
            _ => false,
        };
        if !owned {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Moves the staged report into `out_dir`.
fn install(staging: &Staging, out_dir: &Path) -> Result<(), ReportError> {
    let meta = match std::fs::symlink_metadata(out_dir) {
        Ok(m) => Some(m),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            return Err(ReportError::Io {
                path: out_dir.into(),
                source: e,
            })
        }
    };
    // A symbolic link to a directory is written through (per file), not replaced.
    let link = meta.as_ref().is_some_and(|m| m.file_type().is_symlink());
    match meta {
        None => std::fs::rename(&staging.dir, out_dir).map_err(io_error(out_dir)),
        Some(m) if !(m.is_dir() || link && out_dir.is_dir()) => Err(ReportError::Io {
            path: out_dir.into(),
            source: std::io::Error::new(std::io::ErrorKind::AlreadyExists, "exists and is not a directory"),
        }),
        Some(_) if !link && only_report_files(out_dir)? => {
            // Swap: old report aside, new one in, old one removed.
            let old = sibling(out_dir, "old");
            std::fs::rename(out_dir, &old).map_err(io_error(out_dir))?;
            if let Err(source) = std::fs::rename(&staging.dir, out_dir) {
                let _ = std::fs::rename(&old, out_dir);
                return Err(ReportError::Io {
                    path: out_dir.into(),
                    source,
                });
            }
            let _ = std::fs::remove_dir_all(&old);
            Ok(())
        }
        Some(_) => {
            // The directory holds other files: keep them, replace the report's own.
            let figs = out_dir.join(FIGURES_DIR);
            if !figs.is_dir() {
                std::fs::create_dir(&figs).map_err(io_error(&figs))?;
            }
            for rel in &staging.files {
                let to = out_dir.join(rel);
                std::fs::rename(staging.path(rel), &to).map_err(io_error(&to))?;
            }
            Ok(())
        }
    }
}
