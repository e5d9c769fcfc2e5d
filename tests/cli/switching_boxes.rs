//! The switching-gain study and its boxes (`studies/switching_gain_boxes/`), each
//! run small through the real CLI: every run below saturation starts outside its band,
//! no run above the sampled bound leaves its band, and a box with a bound close to
//! what it needs (high friction) shows violations below it. The full-path runs are in
//! docs/measurements.md, section switching-gain.

use super::{hexrobust, read_json, stderr, temp_dir};

const BOXES: [&str; 13] = [
    "studies/switching_gain.toml",
    "studies/switching_gain_boxes/more_noise.toml",
    "studies/switching_gain_boxes/narrow_layer.toml",
    "studies/switching_gain_boxes/fast_disturbance.toml",
    "studies/switching_gain_boxes/light_actuator.toml",
    "studies/switching_gain_boxes/high_friction.toml",
    "studies/switching_gain_boxes/coulomb_model.toml",
    "studies/switching_gain_boxes/offset_payload.toml",
    "studies/switching_gain_boxes/heavy_payload.toml",
    "studies/switching_gain_boxes/self_locking_edge.toml",
    "studies/switching_gain_boxes/slow_filter.toml",
    "studies/switching_gain_boxes/strong_disturbance.toml",
    "studies/switching_gain_boxes/offset_start.toml",
];

/// The boxes with no admissible η on the full path (`hexrobust bound`: the sampled
/// bound at or above the saturation limit): more sensor noise (0.35 counts, past the
/// noise limit of about 0.33 counts), the Coulomb model, the heavy payload, the slow
/// velocity filter and the strong disturbance. On these short runs (the full path's
/// worst point lies later) each may hold, be inadmissible or have no tested η between
/// the bound and saturation; whichever, it must say so, and the gate must follow it.
/// Every other box holds.
const NOT_HELD: [&str; 5] = [
    "studies/switching_gain_boxes/more_noise.toml",
    "studies/switching_gain_boxes/coulomb_model.toml",
    "studies/switching_gain_boxes/heavy_payload.toml",
    "studies/switching_gain_boxes/slow_filter.toml",
    "studies/switching_gain_boxes/strong_disturbance.toml",
];

#[test]
fn every_box_starts_outside_its_bands_and_holds_above_the_bound() {
    let base = temp_dir("switching_boxes");
    let mut below_violations = 0u64;
    for study in BOXES {
        let out = base.join(study.replace('/', "_"));
        let o = hexrobust(&[
            "run",
            study,
            "--instances",
            "4",
            "--duration-s",
            "1.5",
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        let s = read_json(&out.join("summary.json"));
        let status = s["status"].as_str().unwrap_or_default().to_string();
        // never violated; held passes the gate (exit 0), anything else fails it (exit 3,
        // the report written) and says why
        assert_ne!(status, "violated", "{study}: {}", s["status_line"]);
        let held = status == "held";
        assert_eq!(
            s["verdict"]["gate"]["passed"], held,
            "{study}: {}",
            s["status_line"]
        );
        assert_eq!(
            o.status.code(),
            Some(if held { 0 } else { 3 }),
            "{study}: {}",
            stderr(&o)
        );
        if !NOT_HELD.contains(&study) {
            assert!(held, "{study}: {}", s["status_line"]);
            assert!(
                s["bound"]["admissible"].is_null(),
                "{study}: {}",
                s["bound"]["admissible"]
            );
        }
        for p in s["points"].as_array().unwrap() {
            let at = format!(
                "{study} at η/η_min = {}, {}",
                p["eta_over_eta_min"], p["switching"]
            );
            if !p["above_saturation"].as_bool().unwrap() {
                assert!(
                    p["starts_outside_band"].as_bool().unwrap(),
                    "{at}: |s(0)| {} mm/s inside the band {} mm/s",
                    p["initial_s_mm_s"],
                    p["band_mm_s"]
                );
                assert_eq!(p["counted"], 4, "{at}");
            }
            let v = p["violations"].as_u64().unwrap();
            if p["above_eta_min_sampled"].as_bool().unwrap() {
                assert_eq!(v, 0, "{at}: {v} violations above the sampled bound");
            } else if study.ends_with("high_friction.toml") {
                below_violations += v;
            }
        }
        assert_eq!(s["verdict"]["above_eta_min_sampled"]["violations"], 0, "{study}");
        // tightness is the threshold over the bound, inside its grid interval, and
        // against the settled bound (no reaching errors, so below the sampled one)
        let sampled = s["eta_min_sampled"].as_f64().unwrap();
        for t in s["tightness"].as_array().unwrap() {
            let Some(clean) = t["smallest_clean_eta"].as_f64() else {
                continue;
            };
            let k = t["tightness"].as_f64().unwrap();
            let settled = t["eta_min_settled"].as_f64().unwrap();
            let ks = t["tightness_against_settled"].as_f64().unwrap();
            let [lo, hi] = [0, 1].map(|j| t["tightness_interval"][j].as_f64().unwrap());
            assert!((k - clean / sampled).abs() < 1e-12 * k, "{study}: {t}");
            assert!(lo <= k && k <= hi && (hi - k).abs() < 1e-12, "{study}: {t}");
            assert!(settled > 0.0 && settled < sampled, "{study}: {t}");
            assert!((ks - clean / settled).abs() < 1e-12 * ks, "{study}: {t}");
        }
    }
    assert!(
        below_violations > 0,
        "the high-friction box never left its band below the bound"
    );
    let _ = std::fs::remove_dir_all(&base);
}

/// The study's platform with 0–3 counts of sensor noise: the noise allowance puts the
/// bound above the saturation limit.
const NOISY: &str = "uncertainty.sensor.noise_counts={ range = [0.0, 3.0] }";
/// The study's platform with 6–9 N disturbances on every leg (up to 6 N the bound is
/// still admissible: `strong_disturbance.toml`).
const STRONG: &str = "uncertainty.disturbance.amplitude_n={ range = [6.0, 9.0], per_leg = true }";

/// A box with no admissible η says so first — on `bound`, on the terminal after a run,
/// in `summary.json` and on the page — with its own status, the runs that start inside
/// their bands (all of them with the noise) are shown apart, nothing is counted above
/// the bound, and the gate fails with the reason printed.
#[test]
fn an_inadmissible_box_says_so_first_and_fails_its_gate() {
    let base = temp_dir("switching_inadmissible");
    for set in [NOISY, STRONG] {
        let o = hexrobust(&["bound", "studies/switching_gain.toml", "--set", set]);
        assert!(o.status.success(), "{set}: {}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        let first = text.lines().next().unwrap_or_default();
        assert!(
            first.starts_with("no admissible η: the saturation limit ")
                && first.contains(" is below the bound "),
            "{set}: {text}"
        );
        let o = hexrobust(&["bound", "studies/switching_gain.toml", "--set", set, "--json"]);
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(j["status"], "inadmissible", "{set}");
        let out = base.join(if set == NOISY { "noisy" } else { "strong" });
        let o = hexrobust(&[
            "run",
            "studies/switching_gain.toml",
            "--set",
            set,
            "--instances",
            "2",
            "--duration-s",
            "0.3",
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(3), "{set}: the gate fails; {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("gate failed") && e.contains("no admissible η"),
            "{set}: {e}"
        );
        let said = String::from_utf8_lossy(&o.stdout).to_string();
        let at = said.find("no admissible η").unwrap_or(usize::MAX);
        let tallies = said.find("above eta_min:").unwrap_or(0);
        assert!(at < tallies, "{set}: the status before the tallies: {said}");
        let s = read_json(&out.join("summary.json"));
        assert_eq!(s["status"], "inadmissible", "{set}");
        let line = s["status_line"].as_str().unwrap();
        assert!(
            line.starts_with("no admissible η: the saturation limit"),
            "{line}"
        );
        assert_eq!(s["verdict"]["gate"]["passed"], false);
        assert_eq!(s["verdict"]["switching_gain"]["status"], "inadmissible");
        assert_eq!(s["verdict"]["switching_gain"]["runs_above_bound"], 0);
        let mut counted = 0;
        let mut inside = 0;
        for p in s["points"].as_array().unwrap() {
            counted += p["counted"].as_u64().unwrap();
            inside += p["started_inside_band"]["runs"].as_u64().unwrap();
        }
        let points = s["points"].as_array().unwrap().len() as u64;
        assert_eq!(
            counted + inside,
            2 * points,
            "{set}: every run counted or shown apart"
        );
        if set == NOISY {
            // the start stays at the study's 20 mm/s, inside bands the noise widens
            assert_eq!(counted, 0, "{set}: no run starts outside its band");
            assert_eq!(inside, 2 * points, "{set}");
        }
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        let first = html.find("no admissible η").expect("the page says it");
        assert!(
            first < html.find("Did the bound hold?").unwrap(),
            "{set}: said first"
        );
        assert!(html.contains("Gate: <span style=\"color:#cf222e\">FAILED</span>"));
    }
    let _ = std::fs::remove_dir_all(&base);
}
