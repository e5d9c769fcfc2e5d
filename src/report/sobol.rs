//! The sensitivity report ([`crate::analysis::sobol`]): `summary.json` (the
//! [`SensitivitySummary`]), `design.csv` (the design and every output, in the layout
//! [`crate::analysis::sobol::read_design`] reads), a tornado chart per output
//! (`figures/tornado_<controller>_<output>.png|svg`: the factors sorted by their total
//! index, `S_Ti` and `S_i` with their 95 % bootstrap intervals) and `report.html`
//! with the tables, every number read from the summary. [`run_and_write`] runs a
//! design and writes its report whole.

use super::chart::{figure_html, render, sig, Axis, Chart, Interval, Mark, McFigure, Scale};
use super::figures::ensure_font;
use super::html::esc;
use super::{io_error, ReportDir, ReportError, Staging, FIGURES_DIR, REPORT_HTML, SUMMARY_JSON};
use crate::analysis::sobol::{
    self, Bootstrap, Design, Estimate, OutputIndices, SensitivitySummary, NOISE_FACTOR,
};
use crate::engine::BackendChoice;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::MonteCarlo;
use crate::study::Study;
use plotters::style::RGBColor;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The design file of the report.
pub const DESIGN_CSV: &str = "design.csv";

/// The total index's colour (dark blue) and the first-order index's (orange).
const TOTAL_COLOR: RGBColor = RGBColor(31, 80, 160);
const FIRST_COLOR: RGBColor = RGBColor(230, 120, 20);

/// A file-name-safe form of `s`.
fn slug(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('_') {
            out.push('_');
        }
    }
    out.trim_matches('_').to_string()
}

/// The figure's file name of one output.
pub fn figure_name(o: &OutputIndices) -> String {
    format!("tornado_{}_{}", slug(&o.controller), slug(&o.output))
}

fn with_ci(e: &Estimate) -> String {
    match e.ci95 {
        Some([lo, hi]) => format!("{} [{}, {}]", sig(e.value), sig(lo), sig(hi)),
        None => sig(e.value),
    }
}

/// The output's label: `SMC: mean_abs_error_sum_mm (mm)`.
fn output_label(study: &Study, o: &OutputIndices) -> String {
    let who = study
        .controllers
        .iter()
        .find(|c| c.name == o.controller)
        .map_or_else(|| o.controller.clone(), |c| c.label());
    if o.unit.is_empty() || o.unit == "fraction" {
        format!("{who}: {}", o.output)
    } else {
        format!("{who}: {} ({})", o.output, o.unit)
    }
}

/// The factors of `o` in order of decreasing total index.
fn sorted(o: &OutputIndices) -> Vec<&sobol::FactorIndices> {
    let mut f: Vec<&sobol::FactorIndices> = o.factors.iter().collect();
    f.sort_by(|a, b| b.total.value.total_cmp(&a.total.value));
    f
}

/// The tornado chart of one output that has indices.
fn tornado(study: &Study, o: &OutputIndices) -> McFigure {
    let fs = sorted(o);
    let n = fs.len();
    let names: Vec<String> = fs.iter().map(|f| f.factor.clone()).collect();
    let items = |pick: &dyn Fn(&sobol::FactorIndices) -> Estimate, dy: f64| -> Vec<Interval> {
        fs.iter()
            .enumerate()
            .map(|(i, f)| {
                let e = pick(f);
                let [lo, hi] = e.ci95.unwrap_or([e.value, e.value]);
                Interval {
                    y: (n - 1 - i) as f64 + dy,
                    lo,
                    hi,
                    value: e.value,
                    note: format!("{:.3}", e.value),
                }
            })
            .collect()
    };
    let total = items(&|f| f.total, 0.17);
    let first = items(&|f| f.first_order, -0.17);
    let lo = total.iter().chain(&first).map(|it| it.lo).fold(0.0, f64::min);
    let hi = total.iter().chain(&first).map(|it| it.hi).fold(0.0, f64::max);
    let (x_lo, x_hi) = (lo.min(0.0) - 0.03, (hi * 1.25).clamp(0.1, 1.3));
    let inter = o.interaction_share.as_ref().map_or_else(String::new, with_ci);
    let label = output_label(study, o);
    McFigure {
        name: figure_name(o),
        title: format!("Sensitivity of {label}"),
        caption: format!(
            "Sobol' indices of {label} for each factor, sorted by the total index: S_Ti (blue, upper) is the share of the output's variance the factor accounts for with all its interactions, S_i (orange, lower) the share it explains alone; dots are the estimates (labelled), bars their 95 % percentile-bootstrap intervals over {} resamples of the {} base rows. The interaction share 1 − Σ S_i is {inter}.{}",
            o.resamples_used,
            o.rows_used,
            if o.rows_dropped > 0 {
                format!(" {} base rows with a diverged run were left out.", o.rows_dropped)
            } else {
                String::new()
            }
        ),
        charts: vec![Chart {
            title: String::new(),
            x: Axis::linear("Sobol' index (fraction of the output's variance)", (x_lo, x_hi)),
            y: Axis {
                label: "factor".into(),
                lo: -0.6,
                hi: n as f64 - 0.4,
                scale: Scale::Categories(names),
            },
            marks: vec![
                Mark::Intervals {
                    label: "total index S_Ti, 95 % CI".into(),
                    color: TOTAL_COLOR,
                    items: total,
                },
                Mark::Intervals {
                    label: "first-order index S_i, 95 % CI".into(),
                    color: FIRST_COLOR,
                    items: first,
                },
            ],
        }],
        cols: 1,
        height: (200 + 62 * n as u32).clamp(380, 1600),
    }
}

/// Every figure: one per output with indices.
fn figures(study: &Study, s: &SensitivitySummary) -> Vec<McFigure> {
    s.outputs
        .iter()
        .filter(|o| o.no_indices.is_none())
        .map(|o| tornado(study, o))
        .collect()
}

fn rho_cell(f: &sobol::FactorIndices) -> String {
    match (f.spearman_rho, &f.spearman_column) {
        (Some(r), Some(c)) if c != &f.factor => format!("{r:+.2} ({})", esc(c)),
        (Some(r), _) => format!("{r:+.2}"),
        _ => "—".into(),
    }
}

fn output_table(o: &OutputIndices) -> String {
    let mut h = String::from(
        "<table><tr><th>factor</th><th>S_i [95 % CI]</th><th>S_Ti [95 % CI]</th><th>Spearman ρ (column of largest |ρ|)</th></tr>\n",
    );
    for f in sorted(o) {
        let _ = writeln!(
            h,
            "<tr><td class=\"key\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&f.factor),
            with_ci(&f.first_order),
            with_ci(&f.total),
            rho_cell(f)
        );
    }
    if let Some(i) = &o.interaction_share {
        let _ = writeln!(
            h,
            "<tr><td>interaction share 1 − Σ S_i</td><td class=\"num\" colspan=\"3\">{}</td></tr>",
            with_ci(i)
        );
    }
    h.push_str("</table>\n");
    h
}

/// The overview: one line per output, its mean and variance, its largest total
/// index and the interaction share.
fn overview(study: &Study, s: &SensitivitySummary) -> String {
    let mut h = String::from(
        "<table><tr><th>output</th><th>mean</th><th>variance</th><th>largest S_Ti</th><th>its S_i</th><th>interaction share</th><th>base rows used</th></tr>\n",
    );
    for o in &s.outputs {
        let label = esc(&output_label(study, o));
        match (&o.no_indices, sorted(o).first()) {
            (None, Some(top)) => {
                let _ = writeln!(
                    h,
                    "<tr><td>{label}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}: {}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{} of {}</td></tr>",
                    o.mean.map_or_else(|| "—".into(), sig),
                    o.variance.map_or_else(|| "—".into(), sig),
                    esc(&top.factor),
                    with_ci(&top.total),
                    with_ci(&top.first_order),
                    o.interaction_share.as_ref().map_or_else(|| "—".into(), with_ci),
                    o.rows_used,
                    o.rows_used + o.rows_dropped
                );
            }
            (why, _) => {
                let _ = writeln!(
                    h,
                    "<tr><td>{label}</td><td colspan=\"6\">no indices: {}</td></tr>",
                    esc(why.as_deref().unwrap_or("no factors"))
                );
            }
        }
    }
    h.push_str("</table>\n");
    h
}

fn page(study: &Study, s: &SensitivitySummary, figs: &[McFigure], pngs: &[Vec<u8>]) -> String {
    let run = s.run.as_ref();
    let mut h = format!(
        "<h1>{name}: variance-based sensitivity</h1><p>{desc}</p>\
         <p class=\"meta\">Saltelli design of N = {n} base rows over {k} factors ({grouping}): {ev} parameter points, each run under every controller, \
         on {engine} in {secs}. Owen-scrambled Sobol' points, seed {seed}; {boot} bootstrap resamples (seed {bseed}). Source: <code>{src}</code>.</p>",
        name = esc(&study.name),
        desc = esc(&study.description),
        n = s.base_samples,
        k = s.factors.len(),
        grouping = if s.per_leg {
            "one per sampled column, --per-leg"
        } else {
            "each per-leg parameter's six legs grouped"
        },
        ev = s.evaluations,
        engine = esc(run.map_or("—", |r| r.engine.as_str())),
        secs = run.map_or_else(|| "—".into(), |r| format!("{:.1} s", r.seconds)),
        seed = s.seed,
        boot = s.bootstrap.resamples,
        bseed = s.bootstrap.seed,
        src = esc(&study.source.display().to_string()),
    );
    h.push_str(
        "<p>The first-order index S_i is the share of an output's variance that factor i explains alone, Var(E[Y | X_i]) / Var Y; the total index S_Ti the share it accounts for with all its interactions, E[Var(Y | X_~i)] / Var Y (Saltelli et al. 2010 and Jansen estimators). \
         Unlike a rank correlation they see effects that are not monotonic: a factor whose increase first lowers and then raises the output has ρ near 0 and a large S_Ti. \
         The interaction share 1 − Σ S_i is the part of the variance no factor explains alone. \
         A failure indicator is 1 when the run fails the spec (a diverged run fails), so its indices split the variance p (1 − p) of the failure.</p>",
    );
    if s.factors.iter().any(|f| f.name == NOISE_FACTOR) {
        let _ = write!(
            h,
            "<p><code>{NOISE_FACTOR}</code> is the draw of the sensor noise itself (its key), not its level: its indices are the part of the variance that is the luck of the noise sequence.</p>"
        );
    }
    h.push_str("<h2>Factors</h2><table><tr><th>factor</th><th>sampled columns</th></tr>\n");
    for f in &s.factors {
        let cols = if f.columns.is_empty() {
            "the noise key".to_string()
        } else {
            f.columns.join(", ")
        };
        let _ = writeln!(
            h,
            "<tr><td class=\"key\">{}</td><td class=\"key\">{}</td></tr>",
            esc(&f.name),
            esc(&cols)
        );
    }
    h.push_str("</table>\n<h2>Overview</h2>\n");
    h.push_str(&overview(study, s));
    let mut fig = 0;
    for o in &s.outputs {
        if o.no_indices.is_some() {
            continue;
        }
        let _ = writeln!(h, "<h2>{}</h2>", esc(&output_label(study, o)));
        if let Some(f) = figs.get(fig) {
            h.push_str(&figure_html(f, &(fig + 1).to_string(), &pngs[fig]));
        }
        fig += 1;
        h.push_str(&output_table(o));
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">Every number is in <code>{SUMMARY_JSON}</code>; the design and every output in <code>{DESIGN_CSV}</code> (the layout <code>hexrobust sensitivity --design FILE</code> reads).</p>"
    );
    super::html::document(&format!("{} — sensitivity", study.name), &h)
}

/// Writes the report of an evaluated design into `dir`: `summary.json`,
/// `design.csv`, the figures and `report.html`.
pub fn write(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    design: &Design,
    rows: &[crate::analysis::montecarlo::Row],
    summary: &SensitivitySummary,
) -> Result<(), ReportError> {
    ensure_font()?;
    let mut staging = Staging {
        dir: dir.to_path_buf(),
        files: Vec::new(),
    };
    let json = super::provenance::stamped_json(summary, study)?;
    staging.write(Path::new(SUMMARY_JSON), json.as_bytes())?;
    sobol::write_design(&staging.path(Path::new(DESIGN_CSV)), study, mc, design, rows).map_err(|e| {
        ReportError::Results {
            message: e.to_string(),
        }
    })?;
    staging.written(Path::new(DESIGN_CSV))?;
    let fig_dir = dir.join(FIGURES_DIR);
    std::fs::create_dir_all(&fig_dir).map_err(io_error(&fig_dir))?;
    let figs = figures(study, summary);
    let mut pngs = Vec::with_capacity(figs.len());
    for f in &figs {
        pngs.push(render(f, &mut staging)?);
    }
    staging.write(
        Path::new(REPORT_HTML),
        page(study, summary, &figs, &pngs).as_bytes(),
    )
}

/// What [`run_and_write`] did.
#[derive(Debug)]
pub struct Outcome {
    pub summary: SensitivitySummary,
    pub notices: Vec<String>,
    /// Where the report was installed.
    pub out: PathBuf,
}

/// Runs `design` on the study ([`sobol::simulate`]), estimates every output's indices
/// ([`sobol::analyse`]) and writes the report into `dir`, installed whole or not at
/// all. `progress(done)` counts design rows.
#[allow(clippy::too_many_arguments)]
pub fn run_and_write(
    study: &Study,
    mc: &MonteCarlo,
    sp: &Setpoints,
    design: &Design,
    boot: Bootstrap,
    choice: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
    progress: impl FnMut(u64),
) -> Result<Outcome, ReportError> {
    let run = sobol::simulate(study, mc, sp, design, choice, adapter, progress).map_err(sobol_error)?;
    let mut summary = sobol::analyse(study, mc, design, &run.rows, boot).map_err(sobol_error)?;
    summary.run = Some(run.run.clone());
    write(dir.path(), study, mc, design, &run.rows, &summary)?;
    let out = dir.out().to_path_buf();
    dir.commit()?;
    Ok(Outcome {
        summary,
        notices: run.notices,
        out,
    })
}

fn sobol_error(e: sobol::SobolError) -> ReportError {
    match e {
        sobol::SobolError::Run(e) => ReportError::Run(e),
        e => ReportError::Results {
            message: e.to_string(),
        },
    }
}

/// The terminal's lines: per output with indices, the factors by decreasing total
/// index with their first-order index.
pub fn table(study: &Study, s: &SensitivitySummary) -> String {
    let mut t = String::new();
    for o in &s.outputs {
        let _ = writeln!(t, "{}", output_label(study, o));
        match &o.no_indices {
            Some(why) => {
                let _ = writeln!(t, "  no indices: {why}");
            }
            None => {
                let _ = writeln!(
                    t,
                    "  {:<36} {:>26} {:>26} {:>8}",
                    "factor", "S_i [95 % CI]", "S_Ti [95 % CI]", "rho"
                );
                for f in sorted(o) {
                    let _ = writeln!(
                        t,
                        "  {:<36} {:>26} {:>26} {:>8}",
                        f.factor,
                        with_ci(&f.first_order),
                        with_ci(&f.total),
                        f.spearman_rho.map_or_else(|| "-".into(), |r| format!("{r:+.2}"))
                    );
                }
                if let Some(i) = &o.interaction_share {
                    let _ = writeln!(t, "  interaction share 1 - sum S_i: {}", with_ci(i));
                }
            }
        }
    }
    t
}

/// The terminal's lines for a design file's indices.
pub fn design_table(s: &sobol::DesignSummary) -> String {
    let mut t = String::new();
    for o in &s.outputs {
        let _ = writeln!(t, "{}", o.output);
        match &o.no_indices {
            Some(why) => {
                let _ = writeln!(t, "  no indices: {why}");
            }
            None => {
                let _ = writeln!(
                    t,
                    "  {:<36} {:>26} {:>26}",
                    "factor", "S_i [95 % CI]", "S_Ti [95 % CI]"
                );
                for f in &o.factors {
                    let _ = writeln!(
                        t,
                        "  {:<36} {:>26} {:>26}",
                        f.factor,
                        with_ci(&f.first_order),
                        with_ci(&f.total)
                    );
                }
                if let Some(i) = &o.interaction_share {
                    let _ = writeln!(t, "  interaction share 1 - sum S_i: {}", with_ci(i));
                }
            }
        }
    }
    t
}
