//! The paper report's comparison with the paper beyond its averages: each of the
//! paper's figures and qualitative facts beside the model's, met or not; how much each
//! calibrated figure moves when a calibrated value, or a plant value the controllers
//! assume, moves by ±5 %; and which readings of the units of the paper's gains
//! reproduce its facts.

use super::html::esc;
use crate::analysis::calibration::Calibration;
use std::fmt::Write as _;

fn num(v: f64) -> String {
    format!("<td class=\"num\">{v:.3}</td>")
}

/// The section, opening with how many targets are met.
/// The targets section of the paper report. `notices` are the study's values outside
/// their documented physical ranges: where there are any, the page says that the
/// targets are met or missed with those values, not with a physically consistent model.
pub(crate) fn html(c: &Calibration, notices: &[String]) -> String {
    let mut h = String::new();
    let met = c.targets.iter().filter(|t| t.met).count();
    let _ = writeln!(
        h,
        "<h2 id=\"targets\">The paper's targets</h2>\n<p class=\"meta\">{met} of {} targets met. \
         The headline figures are judged within 10 %, the qualitative facts as stated; the paper's error \
         is read as set-point minus length (a leg lagging while it extends is short of its set-point).</p>",
        c.targets.len()
    );
    h.push_str(
        "<table>\n<tr><th>target</th><th>paper</th><th>model</th><th>judged by</th><th>met</th></tr>\n",
    );
    for t in &c.targets {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(&t.target),
            esc(&t.paper),
            esc(&t.model),
            esc(&t.judged_by),
            if t.met { "yes" } else { "<b>no</b>" }
        );
    }
    h.push_str("</table>\n");
    let missed: Vec<&crate::analysis::calibration::TargetCheck> =
        c.targets.iter().filter(|t| !t.met).collect();
    if !notices.is_empty() {
        let _ = writeln!(
            h,
            "<p><b>Not a physically consistent model.</b> {} of this study's values lie outside their documented \
             physical ranges (listed under the model below), so the targets above are met or missed with a platform \
             that comparable actuators do not have. <code>hexrobust calibrate</code> fits the values within their \
             ranges, per model structure; docs/model.md (\"What a physically consistent model reaches\") says which \
             of the paper's facts such a model reproduces and which stay unexplained.</p>",
            notices.len()
        );
    }
    if missed.is_empty() {
        h.push_str("<p>The model reproduces every one of the paper's targets.</p>\n");
    } else {
        h.push_str(if notices.is_empty() {
            "<p><b>What this model does not reproduce, and what that means for the verdicts built on it.</b> \
             Every value is inside its documented physical range (<code>hexrobust calibrate</code> fits them \
             per model structure and shows which targets trade against each other); a target missed here is a fact \
             of the paper that this physical model does not give with these values:</p>\n<ul>\n"
        } else {
            "<p><b>What this model does not reproduce, and what that means for the verdicts built on it.</b> \
             A target missed here is a fact of the paper that this model does not give with these values:</p>\n<ul>\n"
        });
        for t in missed {
            let _ = writeln!(h, "<li>{}: {}.</li>", esc(&t.target), esc(implication(&t.target)));
        }
        h.push_str("</ul>\n");
    }

    let s = &c.sensitivities;
    let _ = writeln!(
        h,
        "<h3 id=\"sensitivities\">Sensitivity of the calibrated figures</h3>\n<p class=\"note\">Each row moves one value by \
         −{p:.0} % and +{p:.0} % and reruns the nominal platform (CPU, f64). <i>calibrated</i>: the study's value moves \
         for the plant and the controllers alike; <i>plant only</i>: the true plant moves and the controllers keep \
         their nominal model, which is how far the figure rests on a perfect model.</p>",
        p = 100.0 * s.step
    );
    h.push_str("<div class=\"scroll\"><table>\n<tr><th>value</th><th>moved</th>");
    for f in &s.figures {
        let _ = write!(
            h,
            "<th>{} −{:.0} %</th><th>+{:.0} %</th>",
            esc(f),
            100.0 * s.step,
            100.0 * s.step
        );
    }
    h.push_str("</tr>\n<tr><td>nominal</td><td></td>");
    for v in s.nominal {
        let _ = write!(h, "{}<td></td>", num(v));
    }
    h.push_str("</tr>\n");
    for r in &s.rows {
        let _ = write!(
            h,
            "<tr><td class=\"key\">{}</td><td>{}</td>",
            esc(&r.parameter),
            esc(&r.kind)
        );
        for (a, b) in r.minus.iter().zip(&r.plus) {
            h.push_str(&num(*a));
            h.push_str(&num(*b));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table></div>\n");

    if !c.readings.is_empty() {
        h.push_str(
            "<h3 id=\"readings\">Readings of the units of the paper's gains</h3>\n<p class=\"note\">Table 1 prints the \
             gains without units. Each row reads them one way (T is the 1 ms control period) and reruns the study with \
             every other value as calibrated.</p>\n<div class=\"scroll\"><table>\n<tr><th>reading</th>\
             <th>PI p (1/mm)</th><th>PI i (1/(mm·s))</th><th>SMC λ_P (1/s)</th><th>SMC λ_I (1/s²)</th>\
             <th>targets met</th><th>PI mean error (mm)</th><th>SMC mean error (mm)</th><th>missed</th></tr>\n",
        );
        for r in &c.readings {
            let _ = writeln!(
                h,
                "<tr><td>{}{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{} of {}</td>{}{}<td>{}</td></tr>",
                esc(&r.reading),
                if r.the_studys { " (the study's)" } else { "" },
                r.pi_p_per_mm,
                r.pi_i_per_mm_s,
                r.smc_lambda_p_per_s,
                r.smc_lambda_i_per_s2,
                r.met,
                r.of,
                num(r.figures[0]),
                num(r.figures[1]),
                esc(&r.missed.join("; "))
            );
        }
        h.push_str("</table></div>\n");
    }
    h
}

/// What a missed target means for the figures and verdicts a report gives: which of
/// them rest on the part of the model the target checks.
fn implication(target: &str) -> &'static str {
    let t = target.to_ascii_lowercase();
    if t.contains("pi mean accumulated") {
        "the PI's error level is the model's, not the paper's, so PI error thresholds, the PI/SMC error ratio and the PI's focus yield are on the model's scale"
    } else if t.contains("smc mean accumulated") {
        "the SMC's error level is the model's, not the paper's, so SMC error thresholds and its focus yield are on the model's scale"
    } else if t.contains("mean power") {
        "power thresholds and their failure probabilities are on the model's power scale, which scales with the full-duty power"
    } else if t.contains("first hold") {
        "how both controllers' integral action removes an error from rest depends on the initial condition chosen; verdicts on the start of a run rest on that choice"
    } else if t.contains("every hold") {
        "how a held leg settles (dry friction, the self-locking screw, the PI's integrator) differs from the paper's platform; the PI's errors in the holds, and the focus yield, which the holds dominate, are the model's"
    } else if t.contains("larger than its lower") {
        "the weight's asymmetry between extending and retracting is not the paper's, so which way a PI peak error falls is the model's"
    } else if t.contains("upper error") || t.contains("lower error") {
        "the PI's peak leg error is the model's, so PI peak-error specs and their failure probabilities are on the model's scale"
    } else if t.contains("smc within") {
        "the SMC's peak leg error while moving is above the paper's bound, so an SMC peak-error spec at 0.5 mm fails on the nominal model itself"
    } else {
        "the figures that rest on it are the model's"
    }
}

/// The targets as plain text for the terminal: one line each.
pub fn targets_table(c: &Calibration) -> String {
    let met = c.targets.iter().filter(|t| t.met).count();
    let mut out = format!("The paper's targets: {met} of {} met\n", c.targets.len());
    for t in &c.targets {
        let _ = writeln!(
            out,
            "  [{}] {}: paper {}, model {}",
            if t.met { "met" } else { "MISSED" },
            t.target,
            t.paper,
            t.model
        );
        if !t.met {
            let _ = writeln!(out, "      so: {}", implication(&t.target));
        }
    }
    out.pop();
    out
}
