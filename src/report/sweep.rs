//! A gain sweep's files: each point's full Monte Carlo report in `point-NNN/`, and the
//! sweep's table in `sweep.json` ([`SweepSummary`]), `sweep.csv` (one row per grid
//! point and controller: the gains, the controller's mean accumulated error, its win
//! rates and every spec's failure probability), figures of each of these against
//! every swept field (`figures/sweep_*`) and `report.html`: the table linking each
//! point's report, and the figures.

use super::chart::{figure_html, hline, line, log_range, render, sig, Axis, Chart, Mark, McFigure};
use super::figures::{controller_color, extent, padded, GREY};
use super::html::{document, esc};
use super::{io_error, ReportError, Staging, FIGURES_DIR};
use crate::analysis::columns;
use crate::analysis::sweep::{self, PointRun, SweepPoint, SweepSummary};
use crate::engine::BackendChoice;
use crate::model::trajectory::Setpoints;
use crate::study::Study;
use plotters::style::RGBColor;
use std::fmt::Write as _;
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

/// Writes the sweep's table into `dir`: `sweep.json`, `sweep.csv`, the figures
/// (`figures/sweep_*.png` and `.svg`) and `report.html`.
pub fn write(dir: &Path, study: &Study, summary: &SweepSummary) -> Result<(), ReportError> {
    let json = dir.join("sweep.json");
    let text = super::provenance::stamped_json(summary, study)?;
    std::fs::write(&json, text).map_err(io_error(&json))?;
    write_sweep_csv(&dir.join("sweep.csv"), summary)?;
    let figs = figures(study, summary);
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let fig_dir = dir.join(FIGURES_DIR);
    if !figs.is_empty() {
        std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    }
    let mut pngs = Vec::with_capacity(figs.len());
    for f in &figs {
        pngs.push(render(f, &mut staging)?);
    }
    let html = dir.join(super::REPORT_HTML);
    std::fs::write(&html, sweep_page(study, summary, &figs, &pngs)).map_err(io_error(&html))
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

/// The unit of a sweepable gain, from its key.
fn gain_unit(field: &str) -> &'static str {
    match field.rsplit('.').next().unwrap_or(field) {
        "eta" => "fraction of full duty",
        "phi_mm_s" => "mm/s",
        "p_per_mm" => "duty per mm",
        "i_per_mm_s" => "duty per mm·s",
        "lambda_p_per_s" => "1/s",
        "lambda_i_per_s2" => "1/s²",
        "k1_per_sqrt_m_s" => "duty per √(m/s)",
        "k2_per_s" => "duty per s",
        "integrator_deadband_mm" => "mm",
        "integral_leak_per_s" => "1/s",
        "output_deadband" => "fraction of full duty",
        other => super::chart::unit(other),
    }
}

/// `field (unit)`: a swept field as an axis names it.
fn field_label(field: &str) -> String {
    match gain_unit(field) {
        "" => field.to_string(),
        u => format!("{field} ({u})"),
    }
}

/// A file-name part of a swept field: `controllers.smc.eta` → `smc_eta`.
fn field_slug(field: &str) -> String {
    field
        .strip_prefix("controllers.")
        .unwrap_or(field)
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// The sweep's points grouped for a plot against `field`: one group per combination of
/// the other swept fields' values (one group for a one-axis sweep), each sorted by
/// `field`'s value; with the group's title ("" for one axis).
fn groups<'a>(summary: &'a SweepSummary, field: &str) -> Vec<(String, Vec<&'a SweepPoint>)> {
    let others: Vec<String> = summary.fields().into_iter().filter(|f| f != field).collect();
    let mut out: Vec<(Vec<f64>, String, Vec<&SweepPoint>)> = Vec::new();
    for p in &summary.points {
        let key: Vec<f64> = others
            .iter()
            .map(|f| p.values.get(f).copied().unwrap_or(f64::NAN))
            .collect();
        match out
            .iter_mut()
            .find(|g| g.0.iter().zip(&key).all(|(a, b)| a.to_bits() == b.to_bits()))
        {
            Some(g) => g.2.push(p),
            None => {
                let title = others
                    .iter()
                    .zip(&key)
                    .map(|(f, v)| format!("{} = {}", f.strip_prefix("controllers.").unwrap_or(f), sig(*v)))
                    .collect::<Vec<_>>()
                    .join(", ");
                out.push((key, title, vec![p]));
            }
        }
    }
    for g in &mut out {
        g.2.sort_by(|a, b| {
            let v = |p: &SweepPoint| p.values.get(field).copied().unwrap_or(f64::NAN);
            v(a).total_cmp(&v(b))
        });
    }
    out.into_iter().map(|g| (g.1, g.2)).collect()
}

/// The x-axis of a swept field: logarithmic where its values are positive and span more
/// than a decade, linear otherwise.
fn field_axis(summary: &SweepSummary, field: &str) -> Axis {
    let values = summary.points.iter().filter_map(|p| p.values.get(field).copied());
    let r = extent(values);
    let label = field_label(field);
    match r {
        Some((lo, hi)) if lo > 0.0 && hi / lo > 10.0 => Axis::log(label, log_range(r)),
        _ => Axis::linear(label, padded(r)),
    }
}

/// A line with its 95 % band: `(x, y, [lo, hi])` points.
fn with_band(label: String, color: RGBColor, pts: &[(f64, f64, Option<[f64; 2]>)]) -> Vec<Mark> {
    let finite: Vec<(f64, f64)> = pts
        .iter()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .map(|p| (p.0, p.1))
        .collect();
    let band: Vec<(f64, f64, f64)> = pts
        .iter()
        .filter_map(|p| p.2.map(|[lo, hi]| (p.0, lo, hi)))
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    vec![
        Mark::Band {
            label: String::new(),
            color,
            points: band,
        },
        Mark::Dots {
            label: String::new(),
            color,
            points: finite.clone(),
            radius: 4,
        },
        line(label, color, finite),
    ]
}

/// One figure per swept field and measure: each controller's mean accumulated error
/// (with its 95 % Student-t interval), each spec's failure probability per controller
/// and each comparison's win rate (with their Clopper–Pearson intervals), against the
/// field's value; a grid sweep gets one panel per combination of the other fields.
pub(crate) fn figures(study: &Study, summary: &SweepSummary) -> Vec<McFigure> {
    let Some(first) = summary.points.first() else {
        return Vec::new();
    };
    let label = |name: &str| {
        study
            .controller(name)
            .map_or_else(|| name.to_string(), |c| c.label())
    };
    let color =
        |name: &str| controller_color(study.controllers.iter().position(|c| c.name == name).unwrap_or(0));
    let specs = summary.spec_names();
    let mut out = Vec::new();
    for field in summary.fields() {
        let gs = groups(summary, &field);
        let x = field_axis(summary, &field);
        let cols = gs.len().clamp(1, 3);
        let rows = gs.len().div_ceil(cols).max(1) as u32;
        let height = if cols == 1 { 480 } else { 120 + 330 * rows };
        let v = |p: &SweepPoint| p.values.get(&field).copied().unwrap_or(f64::NAN);
        let slug = field_slug(&field);
        // the mean accumulated error
        let charts: Vec<Chart> = gs
            .iter()
            .map(|(title, pts)| {
                let mut marks = Vec::new();
                let mut ys = Vec::new();
                for (c, pc) in first.controllers.iter().enumerate() {
                    let series: Vec<(f64, f64, Option<[f64; 2]>)> = pts
                        .iter()
                        .map(|p| {
                            let s = p
                                .controllers
                                .get(c)
                                .and_then(|x| x.mean_abs_error_sum_mm.as_ref());
                            (v(p), s.map_or(f64::NAN, |s| s.mean), s.map(|s| s.mean_ci95))
                        })
                        .collect();
                    ys.extend(
                        series
                            .iter()
                            .flat_map(|p| [p.1].into_iter().chain(p.2.into_iter().flatten())),
                    );
                    marks.extend(with_band(label(&pc.name), color(&pc.name), &series));
                }
                let r = extent(ys.into_iter());
                Chart {
                    title: title.clone(),
                    x: x.clone(),
                    y: Axis::linear(
                        "mean accumulated |error| (mm)",
                        padded(r.map(|(lo, hi)| (lo.min(0.0), hi))),
                    ),
                    marks,
                }
            })
            .collect();
        out.push(McFigure {
            name: format!("sweep_error_{slug}"),
            title: format!("Mean accumulated error against {field}"),
            caption: format!(
                "Each controller's mean over the instances of the time-averaged sum of the six legs' |error| (mm), with \
                 its 95 % Student-t interval shaded, against {}{}. Every point runs the same sampled platforms.",
                field_label(&field),
                if gs.len() > 1 { ", one panel per value of the other swept fields" } else { "" }
            ),
            charts,
            cols,
            height,
        });
        // failure probabilities, one figure per spec
        for (k, spec) in specs.iter().enumerate() {
            let charts: Vec<Chart> = gs
                .iter()
                .map(|(title, pts)| {
                    let mut marks = Vec::new();
                    for (c, pc) in first.controllers.iter().enumerate() {
                        let series: Vec<(f64, f64, Option<[f64; 2]>)> = pts
                            .iter()
                            .map(|p| {
                                let f = p.controllers.get(c).and_then(|x| x.failures.get(k));
                                (
                                    v(p),
                                    f.map_or(f64::NAN, |f| f.probability),
                                    f.and_then(|f| f.ci95),
                                )
                            })
                            .collect();
                        marks.extend(with_band(label(&pc.name), color(&pc.name), &series));
                    }
                    Chart {
                        title: title.clone(),
                        x: x.clone(),
                        y: Axis::linear(format!("P({spec}) (fraction of instances)"), (0.0, 1.05)),
                        marks,
                    }
                })
                .collect();
            out.push(McFigure {
                name: format!("sweep_p_{}_{slug}", field_slug(spec)),
                title: format!("Failure probability of “{spec}” against {field}"),
                caption: format!(
                    "Each controller's fraction of instances failing the spec “{spec}” (a diverged run fails), with its \
                     exact (Clopper–Pearson) 95 % interval shaded, against {}.",
                    field_label(&field)
                ),
                charts,
                cols,
                height,
            });
        }
        // win rates
        if !first.comparisons.is_empty() {
            let charts: Vec<Chart> = gs
                .iter()
                .map(|(title, pts)| {
                    let mut marks = Vec::new();
                    for (j, cmp) in first.comparisons.iter().enumerate() {
                        let series: Vec<(f64, f64, Option<[f64; 2]>)> = pts
                            .iter()
                            .map(|p| {
                                let w = p.comparisons.get(j).map(|c| &c.b_win_rate);
                                (v(p), w.map_or(f64::NAN, |w| w.rate), w.and_then(|w| w.ci95))
                            })
                            .collect();
                        marks.extend(with_band(
                            format!("{} over {}", label(&cmp.b), label(&cmp.a)),
                            controller_color(j + 2),
                            &series,
                        ));
                    }
                    marks.push(hline("even (0.5)", GREY, 0.5, (x.lo, x.hi)));
                    Chart {
                        title: title.clone(),
                        x: x.clone(),
                        y: Axis::linear("win rate (fraction of instances)", (0.0, 1.05)),
                        marks,
                    }
                })
                .collect();
            out.push(McFigure {
                name: format!("sweep_win_rate_{slug}"),
                title: format!("Win rates against {field}"),
                caption: format!(
                    "The fraction of platforms on which the second controller of each comparison has the smaller mean \
                     accumulated error than the first, with its Clopper–Pearson 95 % interval shaded, against {}; \
                     dashed: 0.5, no controller better.",
                    field_label(&field)
                ),
                charts,
                cols,
                height,
            });
        }
    }
    out
}

/// The sweep's `report.html`: the verdict, the table (one row per point, linking its
/// report) and the figures.
pub(crate) fn sweep_page(
    study: &Study,
    summary: &SweepSummary,
    figs: &[McFigure],
    pngs: &[Vec<u8>],
) -> String {
    let ci = |s: Option<&crate::analysis::stats::Summary>| match s {
        Some(s) => format!(
            "<td class=\"num\">{:.3}<span class=\"ci\">[{:.3}, {:.3}]</span></td>",
            s.mean, s.mean_ci95[0], s.mean_ci95[1]
        ),
        None => "<td class=\"num\">—</td>".into(),
    };
    let label = |name: &str| {
        study
            .controller(name)
            .map_or_else(|| name.to_string(), |c| c.label())
    };
    let fields = summary.fields();
    let specs = summary.spec_names();
    let mut h = format!(
        "<h1>{0}: gain sweep</h1>{2}<p class=\"meta\">{1}</p>\
         <p class=\"meta\">Study file: <code>{3}</code>. {4} points over {5}. Data: <a href=\"sweep.csv\">sweep.csv</a> \
         (one row per point), <a href=\"sweep.json\">sweep.json</a> (every number on this page).</p>",
        esc(&study.name),
        esc(&study.description),
        super::verdict::html(
            &summary.verdict,
            &label,
            &["Each spec is judged at every point; the gate passes only when every gated spec is met at every point. The point numbers link to each point's report in the table below.".to_string()]
        ),
        esc(&summary.source.display().to_string()),
        summary.points.len(),
        esc(&fields.iter().map(|f| field_label(f)).collect::<Vec<_>>().join(" × ")),
    );
    h += "<h2 id=\"points\">Points</h2><p class=\"note\">Each point runs the same sampled platforms (same sampler and seed) \
         under every controller; its full report is linked. Mean accumulated absolute error in mm with its 95 % Student-t interval; \
         a win rate is the fraction of platforms where the second controller has the smaller error than the first; \
         failure probabilities are fractions of instances (Clopper–Pearson intervals in each point's report and in the figures).</p>\
         <table class=\"sweep\"><tr><th>point</th>";
    for f in &fields {
        h += &format!("<th>{}</th>", esc(&field_label(f)));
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
    h += "</tr>\n";
    for r in &summary.points {
        h += &format!("<tr><td><a href=\"{}\">{}</a></td>", esc(&r.report), r.point);
        for f in &fields {
            h += &format!(
                "<td class=\"num\">{}</td>",
                r.values.get(f).map_or_else(|| "—".into(), |v| v.to_string())
            );
        }
        for c in &r.controllers {
            h += &ci(c.mean_abs_error_sum_mm.as_ref());
        }
        for c in &r.comparisons {
            h += &format!("<td class=\"num\">{:.3}</td>", c.b_win_rate.rate);
        }
        for k in 0..specs.len() {
            for c in &r.controllers {
                h += &format!(
                    "<td class=\"num\">{:.3}</td>",
                    c.failures.get(k).map_or(f64::NAN, |f| f.probability)
                );
            }
        }
        h += "</tr>\n";
    }
    h += "</table>\n";
    if !figs.is_empty() {
        h += "<h2 id=\"figures\">Figures</h2>\n";
        for (i, (f, png)) in figs.iter().zip(pngs).enumerate() {
            h += &figure_html(f, &format!("S{}", i + 1), png);
        }
    }
    let _ = write!(
        h,
        "<h2 id=\"implementation\">Implementation notes</h2><p class=\"meta\">{} points in {} s; each point's report \
         (<code>point-NNN/report.html</code>) says how it was run.</p>",
        summary.points.len(),
        sig(summary.seconds)
    );
    document(&format!("{} — gain sweep", study.name), &h)
}
