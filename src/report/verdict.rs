//! The verdict box that opens every report page: each failure spec's probability with
//! its 95 % Clopper–Pearson interval against the allowed probability, per controller
//! (and point), the paired win rates, a switching-gain study's bound, the paper's
//! calibration targets and the gate ([`crate::analysis::verdict`]).

use super::page::esc;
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

const TH: &str = "border:1px solid #bbb;padding:3px 8px;background:#eee;text-align:left";
const TD: &str = "border:1px solid #bbb;padding:3px 8px;text-align:left";
const TDN: &str = "border:1px solid #bbb;padding:3px 8px;text-align:right;font-variant-numeric:tabular-nums";

/// The verdict box as HTML; `label` turns a controller's name into its label, `notes`
/// are sentences added under the tables (already plain text, escaped here).
pub fn html(v: &Verdict, label: &dyn Fn(&str) -> String, notes: &[String]) -> String {
    let mut h = String::from(
        "<section id=\"verdict\" style=\"border:2px solid #444;border-radius:6px;padding:0.4em 1.2em 0.8em;margin:1em 0 1.5em;background:#fafafa\">\n<h2 style=\"margin-top:0.4em\">Verdict</h2>\n",
    );
    if v.has_gate() {
        let (word, color) = if v.gate.passed {
            ("passed", "#1a7f37")
        } else {
            ("FAILED", "#cf222e")
        };
        let _ = writeln!(
            h,
            "<p id=\"gate\"><b>Gate: <span style=\"color:{color}\">{word}</span></b> — {} of {} gated rows (spec × controller{}) fail: a gated spec fails where the upper end of its 95 % interval exceeds its allowed probability; <code>hexrobust run</code> then exits with status 3.</p>",
            v.gate.failed,
            v.gate.gated,
            if v.specs.iter().any(|s| s.point.is_some()) { " × point" } else { "" }
        );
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
        let answer = if !s.bound_admissible {
            "the bound admits no η for this box".to_string()
        } else if s.eta_above_eta_min_sampled {
            "above the bound".to_string()
        } else {
            "<span style=\"color:#cf222e\">not above the bound</span>".to_string()
        };
        let violations = if s.violations_above_bound == 0 {
            format!("<span style=\"color:#1a7f37\">None</span> of the {} runs at grid points above the sampled bound left its band", s.runs_above_bound)
        } else {
            format!(
                "<span style=\"color:#cf222e\">{} of the {} runs</span> at grid points above the sampled bound left their band",
                s.violations_above_bound, s.runs_above_bound
            )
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
        h.push_str(
            "<div class=\"scroll\"><table class=\"verdict\" style=\"border-collapse:collapse\">\n<tr>",
        );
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
            let _ = write!(h, "<th style=\"{TH}\">{c}</th>");
        }
        h.push_str("</tr>\n");
        for s in &v.specs {
            let _ = write!(h, "<tr><td style=\"{TD}\">{}</td>", esc(&s.spec));
            if with_point {
                let _ = write!(
                    h,
                    "<td style=\"{TDN}\">{}</td>",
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
                "<td style=\"{TD}\">{}</td><td style=\"{TDN}\">{}/{}</td><td style=\"{TDN}\">{} {}</td><td style=\"{TDN}\">{}</td><td style=\"{TD};color:{}\">{}{gate}</td></tr>",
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
        h.push_str(
            "<div class=\"scroll\"><table class=\"verdict-wins\" style=\"border-collapse:collapse\">\n<tr>",
        );
        let mut head = vec!["paired comparison"];
        if with_point {
            head.push("point");
        }
        head.extend(["wins k/n", "win rate [95 % CI]"]);
        for c in head {
            let _ = write!(h, "<th style=\"{TH}\">{c}</th>");
        }
        h.push_str("</tr>\n");
        for w in &v.win_rates {
            let _ = write!(
                h,
                "<tr><td style=\"{TD}\">{} has the smaller <code>{}</code> than {}</td>",
                esc(&label(&w.b)),
                esc(&w.metric),
                esc(&label(&w.a))
            );
            if with_point {
                let _ = write!(
                    h,
                    "<td style=\"{TDN}\">{}</td>",
                    w.point.map_or(String::new(), |p| p.to_string())
                );
            }
            let _ = writeln!(
                h,
                "<td style=\"{TDN}\">{}/{}</td><td style=\"{TDN}\">{} {}</td></tr>",
                w.wins,
                w.instances,
                pct(w.rate),
                interval(w.ci95)
            );
        }
        h.push_str("</table></div>\n<p class=\"note\">On the same sampled platforms (paired), over the instances where both runs finished; the interval is Clopper–Pearson's.</p>\n");
    }
    if v.specs.is_empty() && v.win_rates.is_empty() && v.calibration.is_none() && v.switching_gain.is_none() {
        h.push_str("<p class=\"note\">This study has no failure specs, no paired comparison and no calibration targets to judge.</p>\n");
    }
    for n in notes {
        let _ = writeln!(h, "<p class=\"note\">{}</p>", esc(n));
    }
    h.push_str("</section>\n");
    h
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
}
