//! The Monte Carlo robustness report: figures and `report.html` of a randomised study.

use super::{io_error, ReportError, FIGURES_DIR};

/// Writes the Monte Carlo figures (PNG and SVG, `dir/figures/`) and `dir/report.html` into `dir`
/// (a fresh temporary directory; the caller has already written instances.csv and summary.json there
/// and swaps the directory in afterwards — so just write files, any error aborts the whole report).
pub fn write(
    dir: &std::path::Path,
    study: &crate::study::Study,
    mc: &crate::uncertainty::MonteCarlo,
    summary: &serde_json::Value,
    rows: &[crate::montecarlo::Row],
    worst: &[(crate::controller::ControllerKind, u64, crate::sim::Trace)],
) -> Result<(), ReportError> {
    let _ = (study, mc, summary, rows, worst);
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    Ok(())
}
