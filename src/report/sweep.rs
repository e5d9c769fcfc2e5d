//! A gain sweep's files: each point's full Monte Carlo report in `point-NNN/`, and the
//! sweep's table in `sweep.json` ([`SweepSummary`]), `sweep.csv` (one row per grid
//! point and controller: the gains, the controller's mean accumulated error, its win
//! rates and every spec's failure probability) and the `report.html` table that links
//! each point's report.

use super::page::esc;
use super::{io_error, ReportError};
use crate::analysis::columns;
use crate::analysis::sweep::{self, PointRun, SweepSummary};
use crate::engine::BackendChoice;
use crate::model::trajectory::Setpoints;
use crate::study::Study;
use std::path::Path;

/// Runs the sweep of `study` ([`sweep::run`]) and writes its files into `dir` (a
/// prepared report directory's staging path): every point's report as it finishes,
/// then the table. `on_point` sees each point after its report is written.
#[allow(clippy::too_many_arguments)]
pub fn run_and_write(
    dir: &Path,
    study: &Study,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    backend: BackendChoice,
    adapter: Option<&str>,
    mut on_point: impl FnMut(&PointRun),
) -> Result<SweepSummary, ReportError> {
    let summary = sweep::run(study, sp, instances, seed, backend, adapter, |p: PointRun| {
        let sub = dir.join(sweep::point_dir(p.point));
        std::fs::create_dir_all(&sub).map_err(io_error(&sub))?;
        super::montecarlo::write_analysed(&sub, p.study, p.mc, sp, &p.outcome.rows, p.summary)?;
        on_point(&p);
        Ok::<(), ReportError>(())
    })?;
    write(dir, study, &summary)?;
    Ok(summary)
}

/// Writes the sweep's table into `dir`: `sweep.json`, `sweep.csv` and `report.html`.
pub fn write(dir: &Path, study: &Study, summary: &SweepSummary) -> Result<(), ReportError> {
    let json = dir.join("sweep.json");
    let text = super::provenance::stamped_json(summary, study)?;
    std::fs::write(&json, text).map_err(io_error(&json))?;
    write_sweep_csv(&dir.join("sweep.csv"), summary)?;
    let html = dir.join(super::REPORT_HTML);
    std::fs::write(&html, sweep_page(study, summary)).map_err(io_error(&html))
}

/// The `sweep.csv` column of a swept field: the field without `controllers.`, as a
/// column (`controllers.smc.phi_mm_s` → `smc_phi_mm_s`), with `_1` after a gain
/// that has no unit (`controllers.smc.eta` → `smc_eta_1`).
pub fn swept_column(field: &str) -> String {
    let c = columns::slug(field.strip_prefix("controllers.").unwrap_or(field));
    if columns::column_problem(&c).is_some() {
        format!("{c}_1")
    } else {
        c
    }
}

/// `sweep.csv`, long: one row per grid point and controller (the study's order):
/// `point`, the swept fields ([`swept_column`]), `controller`, the mean of its
/// `mean_abs_error_sum_mm`, `win_rate_vs_<a>_fraction` for each comparison in which it
/// is `b` (empty on the other rows) and `failure_probability_<spec>_fraction` per spec.
pub fn write_sweep_csv(path: &Path, summary: &SweepSummary) -> Result<(), ReportError> {
    let csv_err = |e: csv::Error| ReportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let fields = summary.fields();
    let specs = summary.spec_names();
    let Some(first) = summary.points.first() else {
        return Err(ReportError::Results {
            message: "the sweep has no points".into(),
        });
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    let mut header: Vec<String> = vec!["point".into()];
    header.extend(fields.iter().map(|f| swept_column(f)));
    header.push("controller".into());
    header.push("mean_abs_error_sum_mm".into());
    // one win-rate column per controller that is some comparison's `a`
    let mut against: Vec<&str> = Vec::new();
    for c in &first.comparisons {
        if !against.contains(&c.a.as_str()) {
            against.push(&c.a);
        }
    }
    header.extend(
        against
            .iter()
            .map(|a| format!("win_rate_vs_{}_fraction", columns::slug(a))),
    );
    header.extend(
        specs
            .iter()
            .map(|sp| format!("failure_probability_{}_fraction", columns::slug(sp))),
    );
    w.write_record(&header).map_err(csv_err)?;
    for r in &summary.points {
        for c in &r.controllers {
            let mut rec = vec![r.point.to_string()];
            rec.extend(fields.iter().map(|f| columns::opt(r.values.get(f).copied())));
            rec.push(c.name.clone());
            rec.push(columns::opt(c.mean_abs_error_sum_mm.as_ref().map(|s| s.mean)));
            rec.extend(against.iter().map(|a| {
                columns::opt(
                    r.comparisons
                        .iter()
                        .find(|k| k.b == c.name && k.a == *a)
                        .map(|k| k.b_win_rate.rate),
                )
            }));
            for k in 0..specs.len() {
                rec.push(columns::opt(c.failures.get(k).map(|f| f.probability)));
            }
            w.write_record(&rec).map_err(csv_err)?;
        }
    }
    w.flush().map_err(|e| ReportError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(())
}

/// The sweep's `report.html`: one row per point, linking its report.
pub fn sweep_page(study: &Study, summary: &SweepSummary) -> String {
    let ci = |s: Option<&crate::analysis::stats::Summary>| match s {
        Some(s) => format!("{:.3} [{:.3}, {:.3}]", s.mean, s.mean_ci95[0], s.mean_ci95[1]),
        None => "—".into(),
    };
    let label = |name: &str| {
        study
            .controller(name)
            .map_or_else(|| name.to_string(), |c| c.label())
    };
    let fields = summary.fields();
    let specs = summary.spec_names();
    let mut h = format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{0} — gain sweep</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}</style>\
         </head><body><h1>{0}: gain sweep</h1>{2}<p>{1}</p><p>Each point runs the same sampled platforms (same sampler and seed) \
         under every controller; its full report is linked. Mean accumulated absolute error in mm with its 95 % Student-t interval; \
         a win rate is the fraction of platforms where the second controller has the smaller error than the first; \
         failure probabilities are fractions of instances (Clopper–Pearson intervals in each point's report).</p><table><tr><th>point</th>",
        esc(&study.name),
        esc(&study.description),
        super::verdict::html(
            &summary.verdict,
            &label,
            &["Each spec is judged at every point; the gate passes only when every gated spec is met at every point. The point numbers link to each point's report in the table below.".to_string()]
        )
    );
    for f in &fields {
        h += &format!("<th>{}</th>", esc(f));
    }
    if let Some(first) = summary.points.first() {
        for c in &first.controllers {
            h += &format!("<th>{} error (mm)</th>", esc(&label(&c.name)));
        }
        for c in &first.comparisons {
            h += &format!(
                "<th>{} win rate over {}</th>",
                esc(&label(&c.b)),
                esc(&label(&c.a))
            );
        }
        for s in &specs {
            for c in &first.controllers {
                h += &format!("<th>P({}) {}</th>", esc(s), esc(&label(&c.name)));
            }
        }
    }
    h += "</tr>";
    for r in &summary.points {
        h += &format!("<tr><td><a href=\"{}\">{}</a></td>", esc(&r.report), r.point);
        for f in &fields {
            h += &format!(
                "<td>{}</td>",
                r.values.get(f).map_or_else(|| "—".into(), |v| v.to_string())
            );
        }
        for c in &r.controllers {
            h += &format!("<td>{}</td>", ci(c.mean_abs_error_sum_mm.as_ref()));
        }
        for c in &r.comparisons {
            h += &format!("<td>{:.3}</td>", c.b_win_rate.rate);
        }
        for k in 0..specs.len() {
            for c in &r.controllers {
                h += &format!(
                    "<td>{:.3}</td>",
                    c.failures.get(k).map_or(f64::NAN, |f| f.probability)
                );
            }
        }
        h += "</tr>";
    }
    h + "</table></body></html>"
}
