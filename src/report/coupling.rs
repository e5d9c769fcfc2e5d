//! The reports' "Decoupled model against the coupled platform" section: how far the
//! kernels' six independent legs are from the coupled rigid-body reference
//! ([`crate::analysis::coupled`]) on the study's path, as a figure (the largest per-leg
//! error and thread-load difference over time, one line per controller) and tables
//! (the paper's figures and targets on both plants; over sampled platforms, the
//! per-platform gaps). It draws what the analysis computed; it simulates nothing.
//!
//! Figure, by file name: `coupling_gap`.

use super::chart::{figure_html, line, sig, Axis, Chart, McFigure};
use super::figures::{controller_color, padded};
use super::html::table_html;
use crate::analysis::coupled::{CouplingGap, PlatformGap};
use crate::study::Study;
use std::fmt::Write as _;

/// The figure's file name.
pub const FIGURE: &str = "coupling_gap";

fn label(study: &Study, name: &str) -> String {
    study
        .controller(name)
        .map_or_else(|| name.to_string(), |c| c.label())
}

fn colour(study: &Study, name: &str) -> plotters::style::RGBColor {
    controller_color(study.controllers.iter().position(|c| c.name == name).unwrap_or(0))
}

/// The gap over time: the largest per-leg error difference (mm) and thread-load
/// difference (N) between the plants at each logged frame.
pub(crate) fn figure(study: &Study, gap: &CouplingGap) -> McFigure {
    let t_hi = gap
        .laws
        .iter()
        .flat_map(|l| l.series.last().map(|p| p[0]))
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let chart = |title: &str, axis: &str, col: usize| {
        let hi = gap
            .laws
            .iter()
            .flat_map(|l| l.series.iter().map(move |p| p[col]))
            .fold(0.0f64, f64::max);
        Chart {
            title: title.into(),
            x: Axis::linear("time (s)", (0.0, t_hi)),
            y: Axis::linear(axis, padded(Some((0.0, hi.max(1e-9))))),
            marks: gap
                .laws
                .iter()
                .map(|l| {
                    line(
                        label(study, &l.controller),
                        colour(study, &l.controller),
                        l.series.iter().map(|p| (p[0], p[col])).collect(),
                    )
                })
                .collect(),
        }
    };
    McFigure {
        name: FIGURE.into(),
        title: "Decoupled legs against the coupled platform".into(),
        caption: format!(
            "The same controllers, sensor and path on two plants: the kernels' six independent legs loaded at the \
             set-point pose, and the coupled rigid-body reference (the top plate and a {} kg point-mass payload at \
             ({}, {}, {}) mm driven by the six legs, {} RK4 substeps per control period, f64). Top: the largest \
             difference of any leg's error between the two at each logged frame (mm). Bottom: the largest difference \
             of any leg's thread load (N).",
            sig(gap.payload_kg),
            sig(gap.com_offset_mm[0]),
            sig(gap.com_offset_mm[1]),
            sig(gap.com_offset_mm[2]),
            gap.substeps
        ),
        charts: vec![
            chart("Leg error difference", "largest |Δe| over the legs (mm)", 1),
            chart("Thread load difference", "largest |ΔF_L| over the legs (N)", 2),
        ],
        cols: 1,
        height: 700,
    }
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

/// The section: what was compared, the figures and targets on both plants, the figure.
pub(crate) fn html(study: &Study, gap: &CouplingGap, fig: &McFigure, png: &[u8], fig_label: &str) -> String {
    let mut h = String::from("<h2 id=\"coupling\">Decoupled legs against the coupled platform</h2>\n");
    h.push_str(
        "<p class=\"note\">The kernels load each leg with the payload's force at the set-point pose and acceleration. \
         The coupled reference drives one rigid body with the six legs (Newton–Euler, the same friction law, sensor, \
         controllers and metrics), so each leg feels the payload's inertia at the pose it actually reaches. The \
         differences below are the decoupled model's error on this path.</p>\n",
    );
    let mut rows = Vec::new();
    for l in &gap.laws {
        for f in &l.figures {
            rows.push(vec![
                label(study, &l.controller),
                f.figure.clone(),
                format!("{:.4}", f.decoupled),
                format!("{:.4}", f.coupled),
                format!("{:+.4}", f.coupled - f.decoupled),
            ]);
        }
        rows.push(vec![
            label(study, &l.controller),
            "largest per-leg error difference (mm)".into(),
            String::new(),
            String::new(),
            format!("{:.4}", l.max_leg_error_gap_mm),
        ]);
        rows.push(vec![
            label(study, &l.controller),
            "largest per-leg thread-load difference (N)".into(),
            format!("(largest load {:.3})", l.max_thread_load_n),
            String::new(),
            format!("{:.4}", l.max_thread_load_gap_n),
        ]);
    }
    h.push_str(&table_html(
        &[
            "controller",
            "figure (unit in the name)",
            "decoupled",
            "coupled",
            "coupled − decoupled",
        ],
        &rows,
    ));
    if !gap.targets.is_empty() {
        let _ = writeln!(
            h,
            "<p>The paper's targets on both plants: {} of {} met by the decoupled model, {} of {} by the coupled one.</p>",
            gap.decoupled_met,
            gap.targets.len(),
            gap.coupled_met,
            gap.targets.len()
        );
        let rows: Vec<Vec<String>> = gap
            .targets
            .iter()
            .map(|t| {
                vec![
                    t.target.clone(),
                    t.paper.clone(),
                    t.decoupled.clone(),
                    yes(t.decoupled_met).into(),
                    t.coupled.clone(),
                    yes(t.coupled_met).into(),
                ]
            })
            .collect();
        h.push_str(&table_html(
            &["target", "paper", "decoupled", "met", "coupled", "met"],
            &rows,
        ));
    }
    h.push_str(&figure_html(fig, fig_label, png));
    h
}

/// The gap over sampled platforms as a table (no figure).
pub(crate) fn platforms_html(study: &Study, gaps: &[PlatformGap]) -> String {
    if gaps.is_empty() {
        return String::new();
    }
    let mut h = String::from("<h3>Decoupled legs against the coupled platform, sampled platforms</h3>\n");
    h.push_str(
        "<p class=\"note\">The first sampled platforms of this study, each on both plants over the whole path at the \
         study's substeps: the largest difference of any leg's error and thread load between the two, and the mean \
         accumulated error on each.</p>\n",
    );
    let rows: Vec<Vec<String>> = gaps
        .iter()
        .map(|g| {
            vec![
                format!("#{}", g.instance),
                label(study, &g.controller),
                format!("{:.4}", g.max_leg_error_gap_mm),
                format!("{:.4}", g.max_thread_load_gap_n),
                format!("{:.4}", g.decoupled_mean_abs_error_sum_mm),
                format!("{:.4}", g.coupled_mean_abs_error_sum_mm),
            ]
        })
        .collect();
    h.push_str(&table_html(
        &[
            "platform",
            "controller",
            "largest |Δe| (mm)",
            "largest |ΔF_L| (N)",
            "mean accumulated error, decoupled (mm)",
            "mean accumulated error, coupled (mm)",
        ],
        &rows,
    ));
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The figure draws each controller's gap over time with units on both axes, and
    /// the section's tables carry each figure on both plants and the ten targets.
    #[test]
    fn the_gap_is_drawn_with_units_and_tabulated() {
        let study = Study::parse(
            include_str!("../../studies/paper.toml"),
            std::path::Path::new("studies/paper.toml"),
        )
        .unwrap();
        let sp = study.setpoints().unwrap().truncated(300);
        let gap = crate::analysis::coupled::coupling_gap(&study, &sp, 2).unwrap();
        let fig = figure(&study, &gap);
        assert_eq!(fig.name, FIGURE);
        assert_eq!(fig.charts.len(), 2);
        for (c, unit) in fig.charts.iter().zip(["(mm)", "(N)"]) {
            assert_eq!(c.x.label, "time (s)");
            assert!(c.y.label.ends_with(unit), "{}", c.y.label);
            assert_eq!(c.marks.len(), study.controllers.len());
        }
        let h = html(&study, &gap, &fig, &[], "C1");
        assert!(
            h.contains("mean_abs_error_sum_mm") && h.contains("largest per-leg thread-load difference (N)")
        );
        assert_eq!(gap.targets.len(), 10);
        assert!(h.contains(&format!("{} of 10 met by the decoupled model", gap.decoupled_met)));
        let rows = h.matches("<tr>").count();
        // header + 9 rows per controller; header + 10 targets
        assert_eq!(rows, 1 + 9 * study.controllers.len() + 1 + 10, "{h}");
    }
}
