//! The page's "Model and calibration" section: what the simulation computes, in prose,
//! with the study's values filled in at run time, and which of those values are
//! calibrations fitted to the paper's figures.
//!
//! Every statement paraphrases a module's documentation (`plant`, `sensor`,
//! `controller::pi`, `controller::smc`, `trajectory`, `sim`, `metrics`) or the
//! docs/guide.md's "The model" and "How the parameters were chosen"; every number is read
//! from the study or from the results.

use super::html::{esc, value_text, CALIBRATION_BADGE};
use super::summary::fmt_num;
use super::{find, ControllerResult};
use crate::model::controller::Text;
use crate::model::controller::{shown, Law};
use crate::study::{NamedController, Study, StudyPath, FK_ITERATIONS};
use serde_json::Value;
use std::fmt::Write as _;

/// A study value as written in the file (`1500`, `0.5`).
fn v(x: f64) -> String {
    shown(x)
}

/// A value converted from SI back to the file's unit (`0.04` from 40 /m), shown to
/// 12 significant digits so that the conversion's last-bit rounding does not show.
fn si(x: f64) -> String {
    shown(x)
}

/// One controller's law in prose, with its gains read from the validated study (the
/// text is the law's own, [`crate::model::controller::Controller::describe`]).
fn controller_html(c: &NamedController, cal: &dyn Fn(&str) -> String, h: &mut String) {
    let _ = writeln!(h, "<h4>{}</h4>", esc(&c.label()));
    let mark = |key: &str| cal(&format!("controllers.{}.{key}", c.name));
    for t in c.controller.describe(&mark) {
        match t {
            Text::Para(p) => para(h, &p),
            Text::Eq(e) => eq(h, &e),
        }
    }
}

/// Stands for [`CALIBRATION_BADGE`] in text that is escaped before it is written.
const CAL_MARK: char = '\u{E000}';

/// A paragraph of text, escaped; [`CAL_MARK`] becomes the calibration badge.
fn para(h: &mut String, text: &str) {
    let _ = writeln!(
        h,
        "<p>{}</p>",
        esc(text).replace(CAL_MARK, &format!(" {CALIBRATION_BADGE}"))
    );
}

/// A displayed equation, escaped.
fn eq(h: &mut String, text: &str) {
    let _ = writeln!(h, "<p class=\"eq\"><code>{}</code></p>", esc(text));
}

/// What a calibrated field sets, after docs/guide.md's table of calibrations; `None` for
/// a field it does not discuss.
fn what_it_sets(field: &str) -> Option<&'static str> {
    Some(match field {
        "actuator.damping_n_s_per_m" => "the no-load speed F_max / b, hence the PI's lag and so its error",
        "actuator.mass_kg" => "the mechanical time constant m / b",
        "friction.coulomb_n" | "friction.breakaway_n" => "the dead band every controller must cross, and the holds",
        "friction.forward_efficiency" | "friction.backdrive_efficiency" | "friction.screw.friction_coefficient" => {
            "how much the payload impedes extension against retraction: the PI's upper against lower error"
        }
        "actuator.power_max_w" => "the scale of every power figure (power = |duty| · P_max)",
        "disturbance.amplitude_n" => {
            "the SMC's residual error: the SMC cancels the modelled load, and what is left is the unmodelled force"
        }
        "trajectory.sweep_speed_mm_s" | "trajectory.z_speed_mm_s" => {
            "how hard the path drives the legs, hence the PI's error"
        }
        "controllers.smc.eta" | "controllers.smc.phi_mm_s" => "the SMC's stiffness and chattering",
        _ => return None,
    })
}

/// The value of the dotted `field` of the study, as the parameters table shows it.
fn field_value(raw: &Value, field: &str) -> String {
    field
        .split('.')
        .try_fold(raw, |node, part| node.get(part))
        .map_or_else(|| "—".into(), value_text)
}

fn calibration_html(study: &Study, results: &[ControllerResult], h: &mut String) {
    let calibrated = &study.calibrated;
    h.push_str("<h3>Calibration</h3>\n");
    if calibrated.is_empty() {
        para(
            h,
            "The study marks no parameter as calibrated (its study.calibrated list is empty).",
        );
        return;
    }
    if study.paper.is_some() {
        let _ = writeln!(
            h,
            "<p>{} of the study's values are calibrations {CALIBRATION_BADGE}: the paper is silent on them, and they were fitted (a grid search over these values with the rest fixed) so that the nominal runs land near the paper's headline figures. They are neither measurements nor predictions, and are highlighted in the parameters table below.</p>",
            calibrated.len()
        );
    } else {
        let _ = writeln!(
            h,
            "<p>{} of the study's values are calibrations {CALIBRATION_BADGE} (its study.calibrated list): fitted rather than measured or sourced. They are highlighted in the parameters table below.</p>",
            calibrated.len()
        );
    }
    let raw = study.written_json();
    h.push_str("<table class=\"calibrated\">\n<tr><th>calibrated field</th><th>value</th><th>what it sets</th></tr>\n");
    for field in calibrated {
        let _ = writeln!(
            h,
            "<tr class=\"calibrated\"><td class=\"key\">{}</td><td class=\"num\">{}</td><td>{}</td></tr>",
            esc(field),
            esc(&field_value(&raw, field)),
            esc(what_it_sets(field).unwrap_or("—"))
        );
    }
    h.push_str("</table>\n");

    let Some(p) = &study.paper else {
        para(
            h,
            "This study has no [paper] section, so there are no paper figures to compare with here.",
        );
        return;
    };
    let m = |k: Law| find(results, k).map(|r| &r.metrics);
    let (pi, smc) = (m(Law::Pi), m(Law::Smc));
    let sim = |x: Option<f64>, d: usize, unit: &str| {
        x.map_or_else(|| "not run".into(), |x| format!("{} {unit}", fmt_num(x, d)))
    };
    para(
        h,
        &format!(
            "The calibration targets were the average accumulated absolute error of the PI ({} mm in the paper, {} here) and of the SMC ({} mm, {} here), hence also their ratio, and the scale of the power figures (P_max, fitted to the PI's {} W; simulated {}). Agreement on these rows is therefore by construction: it shows that the fit succeeded, not that the model predicts them.",
            fmt_num(p.pi_mean_abs_error_sum_mm, 2),
            sim(pi.map(|m| m.mean_abs_error_sum_mm), 2, "mm"),
            fmt_num(p.smc_mean_abs_error_sum_mm, 2),
            sim(smc.map(|m| m.mean_abs_error_sum_mm), 2, "mm"),
            fmt_num(p.pi_mean_power_w, 2),
            sim(pi.map(|m| m.mean_power_w), 2, "W"),
        ),
    );
    let ratio = pi.zip(smc).map(|(a, b)| b.mean_power_w / a.mean_power_w);
    para(
        h,
        &format!(
            "Not targeted directly, and so the comparison's real (if modest) tests of the model: the SMC/PI ratio of average power (paper {} / {} = {}, simulated {}), which sets the SMC's average power once P_max is fixed; and the PI's peak leg error (paper about {} mm, simulated {}). The other rows — the SMC's peak leg error (paper {} mm, simulated {}), the focus yield, the pose errors and the chattering — were not calibration targets either.",
            fmt_num(p.smc_mean_power_w, 2),
            fmt_num(p.pi_mean_power_w, 2),
            fmt_num(p.smc_mean_power_w / p.pi_mean_power_w, 2),
            ratio.map_or_else(|| "not available".into(), |r| fmt_num(r, 2)),
            fmt_num(p.pi_peak_leg_error_mm, 2),
            sim(pi.map(|m| m.peak_leg_error_mm), 2, "mm"),
            fmt_num(p.smc_peak_leg_error_mm, 2),
            sim(smc.map(|m| m.peak_leg_error_mm), 2, "mm"),
        ),
    );
}

/// The "Model and calibration" section.
pub(crate) fn model_html(study: &Study, results: &[ControllerResult]) -> String {
    // every value from the validated study, converted back to the file's units
    let g = &study.geometry;
    let a = &study.actuator;
    let control_rate_hz = 1.0 / study.dt_s;
    let log_rate_hz = control_rate_hz / study.log_every.max(1) as f64;
    let mut h = String::from("<section class=\"model\" id=\"model\">\n<h2>Model and calibration</h2>\n");
    let marked = if study.calibrated.is_empty() {
        String::new()
    } else {
        format!(" Values marked {CALIBRATION_BADGE} are calibrations (see below).")
    };
    let _ = writeln!(
        h,
        "<p class=\"note\">What the simulation computes, with this study's values.{marked}</p>"
    );
    let cal = |field: &str| {
        if super::html::is_calibrated(study, field) {
            CAL_MARK.to_string()
        } else {
            String::new()
        }
    };

    h.push_str("<h3>Actuators</h3>\n");
    para(
        &mut h,
        "Each of the six legs is an electromechanical actuator (paper eqs 15–16):",
    );
    eq(&mut h, "m ẍ + b ẋ + k x = F_max d_c + p(t),    d_c ∈ [−1, 1]");
    let stroke_mm = (g.stroke_max_m - g.stroke_min_m) * 1e3;
    para(
        &mut h,
        &format!(
            "x is the actuator's extension from full retraction, so the leg length is l = l_min + x (l_min = {} mm, stroke {} mm); d_c is the duty. The moving mass, viscous friction (dominated by back-EMF) and stiffness reflected to the rod are m = {} kg{}, b = {} N·s/m{}, k = {} N/m; the force at full duty is F_max = {} N. So the no-load speed F_max / b is {} mm/s and the mechanical time constant m / b is {} ms. End stops clamp the extension to [0, stroke], zero a velocity pointing further into the stop, and count a contact on arrival.",
            si(g.stroke_min_m * 1e3),
            fmt_num(stroke_mm, 1),
            v(a.m),
            cal("actuator.mass_kg"),
            v(a.b),
            cal("actuator.damping_n_s_per_m"),
            v(a.k),
            v(a.f_max),
            fmt_num(a.f_max / a.b * 1e3, 1),
            fmt_num(a.m / a.b * 1e3, 1),
        ),
    );

    let f = &study.friction;
    if *f != crate::model::friction::FrictionParams::none() {
        h.push_str("<h3>Friction</h3>\n");
        para(
            &mut h,
            &format!(
                "Dry friction and the lead screw (docs/model.md, Friction): Coulomb F_c = {} N{}, breakaway F_s = {} N{}, Stribeck velocity {} mm/s; the screw's forward efficiency η_f = {}{} and back-drive efficiency η_b = {}{}{}. The friction acts as m v̇ = F_max d − b v + F_L − sgn(v) [F₀(v) + c |F_L|], c = 1 − η_b when the load drives, 1/η_f − 1 when the motor does; a leg at rest stays put while the applied force is within F_s + c |F_L|. The controllers' model has no friction.",
                v(f.coulomb_n),
                cal("friction.coulomb_n"),
                v(f.breakaway_n),
                cal("friction.breakaway_n"),
                v(f.stribeck_velocity_m_s * 1e3),
                v(f.forward_efficiency),
                cal("friction.forward_efficiency"),
                v(f.backdrive_efficiency),
                cal("friction.backdrive_efficiency"),
                if f.self_locking() {
                    ": self-locking, so a held leg does not sag under the payload"
                } else {
                    ""
                },
            ),
        );
        if let Some(t) = &study.screw {
            para(
                &mut h,
                &format!(
                    "Both efficiencies are derived from the screw as its data sheet gives it ([friction.screw]): lead {} mm on a mean diameter of {} mm (lead angle λ = {:.3}°), flank friction coefficient μ = {}{} and flank half-angle α = {}°; with the flank angle normal to the thread, tan α_n = tan α cos λ, the thread acts as a square one of friction angle φ' = atan(μ / cos α_n) = {:.3}°, and η_f = tan λ / tan(λ + φ'), η_b = tan(λ − φ') / tan λ.",
                    v(t.lead_m * 1e3),
                    v(t.mean_diameter_m * 1e3),
                    t.lead_angle_rad().to_degrees(),
                    v(t.flank_friction_coefficient),
                    cal("friction.screw.friction_coefficient"),
                    v(t.thread_half_angle_rad.to_degrees()),
                    t.effective_friction_angle_rad().to_degrees(),
                ),
            );
        }
    }
    if !study.notices.is_empty() {
        h.push_str("<h3>Values outside their documented physical ranges</h3>\n");
        para(
            &mut h,
            "Each value below lies outside the range documented for comparable 150 N, 12 V lead-screw actuators and small hexapods (docs/model.md, Physical ranges). These are notices, not errors: the study may describe another actuator, or a calibration may have moved the value.",
        );
        h.push_str("<ul class=\"notices\">\n");
        for n in &study.notices {
            let _ = writeln!(h, "<li>{}</li>", esc(n));
        }
        h.push_str("</ul>\n");
    }

    h.push_str("<h3>Perturbation</h3>\n");
    let com = study.com_offset_m.map(|c| si(c * 1e3)).join(", ");
    para(
        &mut h,
        &format!(
            "The perturbation p is the payload's load on the leg plus a bounded disturbance. The payload (M = {} kg, centre of mass c = ({com}) mm in the platform frame, g = {} m/s²) needs the wrench w = M [a + g ẑ; (R c) × (a + g ẑ)], which the leg forces f supply through Jᵀ f = w (J of eq 13), evaluated at the set-point pose; the load on actuator i is p_i = −f_i, so the weight pushes every leg shorter. To it is added A sin(2π f t + φ) with A = {} N{} and f = {} Hz, |·| ≤ A; the mirror pairs of legs (1–6, 2–5, 3–4) have phases 0, 2π/3 and 4π/3, so the platform keeps the x–z mirror symmetry of the path.",
            v(study.payload_kg),
            v(study.gravity_m_s2),
            v(study.disturbance_amplitude_n),
            cal("disturbance.amplitude_n"),
            v(study.disturbance_frequency_hz),
        ),
    );
    para(
        &mut h,
        "The SMC's estimate p_est is the same load computed with the nominal payload mass. On this nominal platform the true and nominal payloads are equal, and the plant's actuator is the controllers' nominal model, so p − p_est is the disturbance alone: the controller does not know it.",
    );

    h.push_str("<h3>Integration</h3>\n");
    para(
        &mut h,
        &format!(
            "The controllers run at {} Hz (T = {} ms). Between two control samples the duty is held (zero-order hold), and so is the leg load at its sample value; the disturbance is evaluated at each stage time. The plant is advanced by classical fourth-order Runge–Kutta in {} equal substep{} per control period, end stops applied after each substep.",
            si(control_rate_hz),
            si(study.dt_s * 1e3),
            study.substeps,
            if study.substeps == 1 { "" } else { "s" },
        ),
    );

    h.push_str("<h3>Sensing</h3>\n");
    let max_count = (1u64 << study.sensor_bits) - 1;
    let t_s = study.dt_s;
    let alpha = 1.0 - (-2.0 * std::f64::consts::PI * study.velocity_cutoff_hz * t_s).exp();
    para(
        &mut h,
        &format!(
            "At each control sample each leg's extension is read as {}-bit counts over the stroke (one count is {} mm), with σ = {} counts of Gaussian noise (ξ standard normal, from the seeded generator, seed {}), rounded half to even and clamped:",
            study.sensor_bits,
            fmt_num(stroke_mm / max_count as f64, 4),
            v(study.sensor_noise_counts),
            study.seed,
        ),
    );
    eq(
        &mut h,
        &format!("n = clamp(round(x / stroke · {max_count} + σ ξ), 0, {max_count}),    x̂ = n · stroke / {max_count}"),
    );
    para(
        &mut h,
        &format!(
            "The velocity estimate is the backward difference of the readings through a first-order low-pass filter of cutoff f_c = {} Hz, discretised exactly for a held input (α = {}):",
            v(study.velocity_cutoff_hz),
            fmt_num(alpha, 4),
        ),
    );
    eq(
        &mut h,
        "v̂_k = v̂_{k−1} + α ((x̂_k − x̂_{k−1}) / T − v̂_{k−1}),    α = 1 − exp(−2π f_c T)",
    );
    para(&mut h, "The controllers see only x̂ and v̂.");

    h.push_str("<h3>Controllers</h3>\n");
    for c in &study.controllers {
        controller_html(c, &cal, &mut h);
    }

    h.push_str("<h3>Path</h3>\n");
    match &study.path {
        StudyPath::Inspection(t) => para(
            &mut h,
            &format!(
                "The platform holds for {} s, sweeps {} mm along +x at {} mm/s{}, holds {} s, steps {} mm in z at {} mm/s{}, holds {} s, sweeps back along −x and holds {} s, with its orientation constant: {} s in all. Each move's speed rises from 0 and falls back along raised-cosine blends ({} s for the sweeps, {} s for the z step), so the set-points' accelerations exist. Leg set-points l_d, l̇_d, l̈_d follow by inverse kinematics.",
                v(t.hold_start_s),
                si(t.sweep_length_m * 1e3),
                si(t.sweep_speed_m_s * 1e3),
                cal("trajectory.sweep_speed_mm_s"),
                v(t.hold_between_s),
                si(t.z_step_m * 1e3),
                si(t.z_speed_m_s * 1e3),
                cal("trajectory.z_speed_mm_s"),
                v(t.hold_between_s),
                v(t.hold_end_s),
                fmt_num(study.path.duration_s(), 2),
                v(t.sweep_blend_s),
                v(t.z_blend_s),
            ),
        ),
        StudyPath::Csv { file, spline, .. } => para(
            &mut h,
            &format!(
                "The platform follows the {} poses of {} over {} s. Each of the six pose coordinates is interpolated between the samples by a cubic spline with zero rate at the first and the last sample, so the pose, its rate and its second derivative are continuous and the set-points' accelerations exist. Leg set-points l_d, l̇_d, l̈_d follow by inverse kinematics, with the rotation's rates where the orientation changes; every control step's set-point is checked against the stroke.",
                spline.times().len(),
                file.display(),
                fmt_num(study.path.duration_s(), 2),
            ),
        ),
    }

    h.push_str("<h3>What is measured</h3>\n");
    para(
        &mut h,
        &format!(
            "At every control step: the true leg errors e = l − l_d, whose sum of absolute values over the six legs, time-averaged, is the paper's average accumulated absolute error; and the power, each actuator's |d_c| · P_max with P_max = {} W{}, summed over the six (the paper's method) and time-averaged.",
            v(study.power_max_w),
            cal("actuator.power_max_w"),
        ),
    );
    para(
        &mut h,
        &format!(
            "At the {} Hz frames (one every {} control steps, the paper's logging rate): the platform pose from forward kinematics of the true leg lengths — {FK_ITERATIONS} Newton–Raphson iterations warm-started from the previous frame — minus the desired pose; a frame that does not converge counts as an FK failure and out of focus. The focus yield is the fraction of frames with |z error| ≤ {} mm.",
            si(log_rate_hz),
            study.log_every,
            v(study.focus_tol_mm),
        ),
    );
    para(
        &mut h,
        "Chattering index: the mean |Δd_c| between consecutive control steps, averaged over the legs; and the duty's sign reversals per second per leg (a reversal is a change of sign between two consecutive nonzero duties). For the SMC the sliding variable s is summarised too.",
    );

    calibration_html(study, results, &mut h);
    h.push_str("</section>\n");
    h
}
