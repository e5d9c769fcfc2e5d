//! The switching-gain study and its boxes (`studies/switching_gain_boxes/`), each
//! run small through the real CLI: every run below saturation starts outside its band,
//! no run above the sampled bound leaves its band, and a box with a bound close to
//! what it needs (high friction) shows violations below it. The full-path runs are in
//! docs/measurements.md, section switching-gain.

use super::{hexrobust, read_json, stderr, temp_dir};

const BOXES: [&str; 7] = [
    "studies/switching_gain.toml",
    "studies/switching_gain_boxes/more_noise.toml",
    "studies/switching_gain_boxes/narrow_layer.toml",
    "studies/switching_gain_boxes/fast_disturbance.toml",
    "studies/switching_gain_boxes/light_actuator.toml",
    "studies/switching_gain_boxes/high_friction.toml",
    "studies/switching_gain_boxes/coulomb_model.toml",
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
        assert!(o.status.success(), "{study}: {}", stderr(&o));
        let s = read_json(&out.join("summary.json"));
        assert!(
            s["bound"]["admissible"].is_null(),
            "{study}: {}",
            s["bound"]["admissible"]
        );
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
            }
            let v = p["violations"].as_u64().unwrap();
            if p["above_eta_min_sampled"].as_bool().unwrap() {
                assert_eq!(v, 0, "{at}: {v} violations above the sampled bound");
            } else if study.ends_with("high_friction.toml") {
                below_violations += v;
            }
        }
        assert_eq!(s["verdict"]["above_eta_min_sampled"]["violations"], 0, "{study}");
    }
    assert!(
        below_violations > 0,
        "the high-friction box never left its band below the bound"
    );
    let _ = std::fs::remove_dir_all(&base);
}
