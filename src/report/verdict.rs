//! The verdict box that opens every report page: each failure spec's probability with
//! its 95 % Clopper–Pearson interval against the allowed probability, per controller
//! (and point), the paired win rates, a switching-gain study's bound, the paper's
//! calibration targets and the gate ([`crate::analysis::verdict`]).

use super::chart::{sig, unit};
use super::html::esc;
use crate::analysis::verdict::{Status, Verdict};
use std::fmt::Write as _;

fn pct(p: f64) -> String {
    if p.is_finite() {
        format!("{:.2} %", 100.0 * p)
    } else {
        "—".into()
    }
}

fn interval(ci: Option<[f64; 2]>) -> String {
    match ci {
        Some([a, b]) => format!("[{}, {}]", pct(a), pct(b)),
        None => "—".into(),
    }
}

fn status_color(s: Status) -> &'static str {
    match s {
        Status::Met => "#1a7f37",
        Status::NotShown => "#9a6700",
        Status::Exceeded => "#cf222e",
        Status::NoLimit => "#57606a",
    }
}

/// The verdict box as HTML; `label` turns a controller's name into its label, `notes`
/// are sentences added under the tables (already plain text, escaped here).
pub fn html(v: &Verdict, label: &dyn Fn(&str) -> String, notes: &[String]) -> String {
    let mut h =
        String::from("<section id=\"verdict\" class=\"verdict\">\n<h2 id=\"verdict-heading\">Verdict</h2>\n");
    if v.has_gate() {
        let (word, color) = if v.gate.passed {
            ("passed", "#1a7f37")
        } else {
            ("FAILED", "#cf222e")
        };
        let _ = writeln!(
            h,
            "<p id=\"gate\"><b>Gate: <span style=\"color:{color}\">{word}</span></b> — {} of {} gated rows (spec × controller{}{}) fail: a gated spec fails where the upper end of its 95 % interval exceeds its allowed probability{}; <code>hexrobust run</code> then exits with status 3.</p>",
            v.gate.failed,
            v.gate.gated,
            if v.specs.iter().any(|s| s.point.is_some()) { " × point" } else { "" },
            if v.switching_gain.is_some() { ", and the switching-gain bound" } else { "" },
            if v.switching_gain.is_some() {
                ", the bound where it admits no η, was not tested by a run that started outside its band, or a counted run above it left its band"
            } else {
                ""
            }
        );
        for r in &v.gate.reasons {
            let _ = writeln!(h, "<p class=\"gate-reason\"><b>{}</b></p>", esc(r));
        }
    }
    if let Some(c) = &v.calibration {
        let _ = writeln!(
            h,
            "<p id=\"verdict-calibration\"><b>The paper's calibration targets: {} of {} met.</b>{}</p>",
            c.met,
            c.targets,
            if c.unmet.is_empty() {
                String::new()
            } else {
                format!(" Not met: {}.", esc(&c.unmet.join("; ")))
            }
        );
    }
    if let Some(s) = &v.switching_gain {
        let color = if s.status.passes() { "#1a7f37" } else { "#cf222e" };
        let _ = writeln!(
            h,
            "<p id=\"verdict-bound-status\"><b style=\"color:{color}\">{}</b></p>",
            esc(&s.status_line)
        );
        let answer = if !s.bound_admissible {
            "the bound admits no η for this box".to_string()
        } else if s.eta_above_eta_min_sampled {
            "above the bound".to_string()
        } else {
            "<span style=\"color:#cf222e\">not above the bound</span>".to_string()
        };
        let violations = if s.runs_above_bound == 0 {
            "<span style=\"color:#cf222e\">No run</span> at a grid point above the sampled bound and below saturation started outside its band: none counts, and the check shows nothing".to_string()
        } else if s.violations_above_bound == 0 {
            format!("<span style=\"color:#1a7f37\">None</span> of the {} counted runs (started outside their band) at grid points above the sampled bound and below saturation left its band", s.runs_above_bound)
        } else {
            format!(
                "<span style=\"color:#cf222e\">{} of the {} counted runs</span> (started outside their band) at grid points above the sampled bound and below saturation left their band",
                s.violations_above_bound, s.runs_above_bound
            )
        };
        let apart = &s.started_inside_band_above_bound;
        let violations = if apart.runs > 0 {
            format!(
                "{violations}. Not counted: {} runs there started inside their band ({} of them left it)",
                apart.runs, apart.violations
            )
        } else {
            violations
        };
        let _ = writeln!(
            h,
            "<p id=\"verdict-switching-gain\"><b>Switching gain of {}:</b> the study's η = {:.4} is {:.2} × η_min (sampled) = {:.4}: {answer}. {violations}.</p>",
            esc(&label(&s.controller)),
            s.eta,
            s.eta_over_eta_min_sampled,
            s.eta_min_sampled,
        );
    }
    if !v.specs.is_empty() {
        let with_point = v.specs.iter().any(|s| s.point.is_some());
        h.push_str("<div class=\"scroll\"><table class=\"verdict\">\n<tr>");
        let mut head = vec!["failure spec"];
        if with_point {
            head.push("point");
        }
        head.extend([
            "controller",
            "failures k/n",
            "P(fail) [95 % CI]",
            "allowed",
            "status",
        ]);
        for c in head {
            let _ = write!(h, "<th>{c}</th>");
        }
        h.push_str("</tr>\n");
        for s in &v.specs {
            let _ = write!(h, "<tr><td>{}</td>", esc(&s.spec));
            if with_point {
                let _ = write!(
                    h,
                    "<td class=\"num\">{}</td>",
                    s.point.map_or(String::new(), |p| p.to_string())
                );
            }
            let gate = if s.fails_gate() {
                " — <b>gate fails</b>"
            } else if s.gate {
                " — gate passes"
            } else {
                ""
            };
            let _ = writeln!(
                h,
                "<td>{}</td><td class=\"num\">{}/{}</td><td class=\"num\">{} {}</td><td class=\"num\">{}</td><td style=\"color:{}\">{}{gate}</td></tr>",
                esc(&label(&s.controller)),
                s.failures,
                s.instances,
                pct(s.probability),
                interval(s.ci95),
                s.max_probability.map_or("—".into(), pct),
                status_color(s.status),
                s.status.words(),
            );
        }
        h.push_str("</table></div>\n");
        h.push_str("<p class=\"note\">k of n instances fail (a diverged run fails every spec); the interval is the exact (Clopper–Pearson) 95 % interval. <b>met</b>: its upper end is at most the allowed probability (<code>max_probability</code>); <b>not shown</b>: the estimate is within it but the upper end is not (more instances narrow the interval); <b>exceeded</b>: the estimate is above it; <b>no limit</b>: the spec gives none.</p>\n");
    }
    if !v.win_rates.is_empty() {
        let with_point = v.win_rates.iter().any(|s| s.point.is_some());
        h.push_str("<div class=\"scroll\"><table class=\"verdict-wins\">\n<tr>");
        let mut head = vec!["paired comparison"];
        if with_point {
            head.push("point");
        }
        head.extend(["wins k/n", "win rate [95 % CI]"]);
        for c in head {
            let _ = write!(h, "<th>{c}</th>");
        }
        h.push_str("</tr>\n");
        for w in &v.win_rates {
            let _ = write!(
                h,
                "<tr><td>{} has the smaller <code>{}</code> than {}</td>",
                esc(&label(&w.b)),
                esc(&w.metric),
                esc(&label(&w.a))
            );
            if with_point {
                let _ = write!(
                    h,
                    "<td class=\"num\">{}</td>",
                    w.point.map_or(String::new(), |p| p.to_string())
                );
            }
            let _ = writeln!(
                h,
                "<td class=\"num\">{}/{}</td><td class=\"num\">{} {}</td></tr>",
                w.wins,
                w.instances,
                pct(w.rate),
                interval(w.ci95)
            );
        }
        h.push_str("</table></div>\n<p class=\"note\">On the same sampled platforms (paired), over the instances where both runs finished; the interval is Clopper–Pearson's.</p>\n");
    }
    if !v.worst_case.is_empty() {
        h.push_str(&worst_case_html(v, label));
    }
    if !v.rare.is_empty() {
        h.push_str(&rare_html(v, label));
    }
    if v.specs.is_empty()
        && v.win_rates.is_empty()
        && v.calibration.is_none()
        && v.switching_gain.is_none()
        && v.worst_case.is_empty()
        && v.rare.is_empty()
    {
        h.push_str("<p class=\"note\">This study has no failure specs, no paired comparison and no calibration targets to judge.</p>\n");
    }
    for n in notes {
        let _ = writeln!(h, "<p class=\"note\">{}</p>", esc(n));
    }
    h.push_str("</section>\n");
    h
}

/// A margin or metric with its unit: `+0.2950 mm`, `diverged` for `+∞`.
fn quantity(v: f64, unit: &str, signed: bool) -> String {
    if v == f64::INFINITY {
        return "diverged (+∞)".into();
    }
    let n = if signed && v.is_finite() {
        let t = sig(v);
        if v >= 0.0 {
            format!("+{t}")
        } else {
            t.replacen('-', "−", 1)
        }
    } else {
        sig(v)
    };
    if unit.is_empty() || unit == "count" || unit.starts_with("fraction") {
        n
    } else {
        format!("{n} {unit}")
    }
}

/// A worst-case search's rows: the found platform against the sample's worst.
fn worst_case_html(v: &Verdict, label: &dyn Fn(&str) -> String) -> String {
    let sampled = v.worst_case.iter().any(|w| w.sampled_worst.is_some());
    let replicated = v.worst_case.iter().any(|w| w.replicate_min_margin.is_some());
    let mut h = String::from("<div class=\"scroll\"><table class=\"verdict-worst\">\n<tr>");
    let mut head = vec!["failure spec", "controller", "found worst: metric", "margin"];
    if sampled {
        head.extend(["sample's worst: metric", "margin", "search beyond the sample"]);
    }
    if replicated {
        head.push("smallest margin, other noise draws");
    }
    head.push("a platform in the box fails?");
    for c in head {
        let _ = write!(h, "<th>{c}</th>");
    }
    h.push_str("</tr>\n");
    for w in &v.worst_case {
        let u = unit(&w.metric);
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
            esc(&w.spec),
            esc(&label(&w.controller)),
            esc(&quantity(w.metric_value, u, false)),
            esc(&quantity(w.margin, u, true)),
        );
        if sampled {
            match &w.sampled_worst {
                Some(s) => {
                    let _ = write!(
                        h,
                        "<td class=\"num\">{} (instance {} of {})</td><td class=\"num\">{}</td><td class=\"num\">{}</td>",
                        esc(&quantity(s.metric_value, u, false)),
                        s.instance,
                        s.of,
                        esc(&quantity(s.margin, u, true)),
                        esc(&w.beyond_sample.map_or("—".into(), |b| quantity(b, u, true))),
                    );
                }
                None => h.push_str("<td colspan=\"3\">—</td>"),
            }
        }
        if replicated {
            let _ = write!(
                h,
                "<td class=\"num\">{}</td>",
                esc(&w
                    .replicate_min_margin
                    .map_or("—".into(), |m| quantity(m, u, true)))
            );
        }
        let (word, color) = match (w.fails_in_box, w.fails_under_every_draw) {
            (true, Some(false)) => (
                "yes, under the search's noise draw (not under every other)",
                "#cf222e",
            ),
            (true, _) => ("yes", "#cf222e"),
            (false, _) => ("none found", "#1a7f37"),
        };
        let _ = writeln!(h, "<td style=\"color:{color}\">{word}</td></tr>");
    }
    h.push_str("</table></div>\n<p class=\"note\">The margin is how far the metric is past the spec's threshold (positive: the spec fails; a diverged run is +∞), on the platform the search found, under one noise draw (the sample's worst instance's when searching from a run). <b>none found</b> says the search found no failing platform, not that none exists.</p>\n");
    h
}

/// A subset simulation's rows: each estimate against the allowed probability.
fn rare_html(v: &Verdict, label: &dyn Fn(&str) -> String) -> String {
    let plain = v.rare.iter().any(|r| r.plain.is_some());
    let mut h = String::from("<div class=\"scroll\"><table class=\"verdict-rare\">\n<tr>");
    let mut head = vec![
        "failure spec",
        "controller",
        "P(fail), subset simulation",
        "coefficient of variation δ",
        "rough 95 % interval",
        "levels, runs",
        "allowed",
        "status",
    ];
    if plain {
        head.push("plain sampling k/n, P [95 % CI]");
    }
    for c in head {
        let _ = write!(h, "<th>{c}</th>");
    }
    h.push_str("</tr>\n");
    for r in &v.rare {
        let estimate = if r.reached {
            sci(r.probability)
        } else {
            format!("≤ {} (upper bound)", sci(r.probability))
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{:.2}</td><td class=\"num\">{}</td><td class=\"num\">{}, {}</td><td class=\"num\">{}</td><td style=\"color:{}\">{}</td>",
            esc(&r.spec),
            esc(&label(&r.controller)),
            estimate,
            r.cov,
            r.interval95.map_or("—".into(), |[a, b]| format!("[{}, {}]", sci(a), sci(b))),
            r.levels,
            r.runs,
            r.max_probability.map_or("—".into(), sci),
            status_color(r.status),
            r.status.words(),
        );
        if plain {
            match &r.plain {
                Some(p) => {
                    let _ = write!(
                        h,
                        "<td class=\"num\">{}/{}, {}{}</td>",
                        p.failures,
                        p.instances,
                        sci(p.probability),
                        p.ci95
                            .map_or(String::new(), |[a, b]| format!(" [{}, {}]", sci(a), sci(b)))
                    );
                }
                None => h.push_str("<td>—</td>"),
            }
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n<p class=\"note\">Subset simulation estimates P(fail) as a product of conditional fractions, one per level; δ is Au and Beck's coefficient of variation (it neglects the correlation between levels, so it may read a little low), and the interval takes the estimate as lognormal with that δ: a rough interval, not an exact one. <b>met</b>: its upper end is at most the allowed probability; <b>not shown</b>: it is not, or the estimate is only an upper bound (the levels did not reach the spec's threshold); <b>exceeded</b>: the estimate is above it.</p>\n");
    h
}

/// A probability in scientific notation, three significant digits: `1.59e-3`.
fn sci(p: f64) -> String {
    if !p.is_finite() {
        return "—".into();
    }
    if p == 0.0 {
        return "0".into();
    }
    format!("{p:.2e}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::verdict::spec_row;
    use crate::study::uncertainty::Spec;

    #[test]
    fn the_box_shows_each_row_its_status_and_the_gate() {
        let spec = Spec {
            name: "out of <focus>".into(),
            metric: "focus_yield_fraction".into(),
            above: None,
            below: Some(0.99),
            max_probability: Some(0.05),
            gate: true,
        };
        let mut v = crate::analysis::verdict::of_montecarlo(&[], &[], &[]);
        v.specs = vec![
            spec_row(&spec, "pi", None, 30, 30),
            spec_row(&spec, "smc", None, 0, 300),
        ];
        v.gate = crate::analysis::verdict::Gate {
            gated: 2,
            failed: 1,
            passed: false,
            reasons: Vec::new(),
        };
        let h = html(&v, &|n| n.to_uppercase(), &["a note".into()]);
        assert!(h.contains("out of &lt;focus&gt;"), "escaped: {h}");
        assert!(
            h.contains("Gate: <span style=\"color:#cf222e\">FAILED</span>"),
            "{h}"
        );
        assert!(h.contains(">PI<") && h.contains(">SMC<"), "{h}");
        assert!(h.contains("30/30") && h.contains("0/300"), "{h}");
        // 0 of 300: upper end 1 − 0.025^(1/300) = 1.22 %
        assert!(h.contains("0.00 % [0.00 %, 1.22 %]"), "{h}");
        assert!(
            h.contains("exceeded — <b>gate fails</b>") && h.contains("met — gate passes"),
            "{h}"
        );
        assert!(h.contains("<p class=\"note\">a note</p>"));
    }

    /// A worst-case search's rows say whether a platform in the box fails, and a subset
    /// simulation's rows mark an upper bound as one.
    #[test]
    fn the_box_shows_worst_case_and_rare_rows() {
        use crate::analysis::rare::{Estimate, Settings};
        use crate::analysis::verdict::{of_rare, rare_row, WorstCaseRow};
        let mut v = crate::analysis::verdict::of_rare(Vec::new());
        let row = |controller: &str, margin: f64| WorstCaseRow {
            spec: "leg error".into(),
            controller: controller.into(),
            metric: "peak_leg_error_mm".into(),
            metric_value: 0.5 + margin,
            margin,
            fails_in_box: margin > 0.0,
            sampled_worst: None,
            beyond_sample: None,
            replicate_min_margin: None,
            fails_under_every_draw: None,
        };
        v.worst_case = vec![row("pi", 0.25), row("smc", -0.125)];
        let h = html(&v, &|n| n.to_uppercase(), &[]);
        assert!(h.contains("0.7500 mm") && h.contains("+0.2500 mm"), "{h}");
        assert!(h.contains("−0.1250 mm") && h.contains("none found"), "{h}");
        assert!(!h.contains("nothing") && !h.contains("no failure specs"), "{h}");
        let spec = Spec {
            name: "rare".into(),
            metric: "mean_abs_error_sum_mm".into(),
            above: Some(3.0),
            below: None,
            max_probability: Some(1e-3),
            gate: false,
        };
        let e = Estimate {
            probability: 2e-6,
            cov: 0.5,
            levels: Vec::new(),
            runs: 2750,
            reached: false,
            settings: Settings::default(),
            engine: None,
        };
        let h = html(
            &of_rare(vec![rare_row(&spec, "smc", &e, None)]),
            &|n| n.to_uppercase(),
            &[],
        );
        assert!(h.contains("≤ 2.00e-6 (upper bound)"), "{h}");
        assert!(h.contains("[0, ") && h.contains(">met<"), "{h}");
    }
}
