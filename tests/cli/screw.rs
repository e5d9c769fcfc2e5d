//! The lead screw through the real CLI: a pair of efficiencies that no screw has is
//! refused naming both, a screw beside an efficiency is refused, efficiencies cannot be
//! drawn, and a nominal value outside its documented physical range is a notice that
//! the run and its report carry.

use super::{hexrobust, refused_with, run_ok, stderr, temp_dir};
use std::path::{Path, PathBuf};

/// The paper study with its `[friction.screw]` table replaced by `screw_lines` (any
/// TOML for the end of `[friction]`), written to a fresh directory as `name.toml`.
fn paper_with(name: &str, screw_lines: &str) -> PathBuf {
    let text = std::fs::read_to_string("studies/paper.toml").unwrap();
    let start = text
        .find("\n[friction.screw]")
        .expect("the paper study gives its screw");
    let end = start + 1 + text[start + 1..].find("\n\n").unwrap();
    let mut changed = format!("{}\n{screw_lines}{}", &text[..start], &text[end..]);
    if !screw_lines.contains("[friction.screw]") {
        // the calibrated list names the screw's friction: name the efficiencies instead
        changed = changed.replacen(
            "\"friction.screw.friction_coefficient\",",
            "\"friction.forward_efficiency\", \"friction.backdrive_efficiency\",",
            1,
        );
    }
    let dir = temp_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, changed).unwrap();
    path
}

#[test]
fn an_efficiency_pair_no_screw_has_is_refused_naming_both_values() {
    let path = paper_with(
        "impossible-pair",
        "forward_efficiency = 0.59\nbackdrive_efficiency = -0.15\n",
    );
    let p = path.to_str().unwrap();
    for cmd in ["validate", "run"] {
        let o = hexrobust(&[cmd, p]);
        refused_with(
            &o,
            &[
                &format!("{p}: "),
                "field `friction.forward_efficiency`",
                "friction.forward_efficiency = 0.59 with friction.backdrive_efficiency = -0.15",
                "no sliding screw with a lead angle of 1.5–20° has both",
                "a screw with friction.backdrive_efficiency = -0.15 has friction.forward_efficiency between 0.389 and 0.465",
                "with friction.forward_efficiency = 0.59, friction.backdrive_efficiency is between 0.306 and 0.402",
                "[friction.screw]",
            ],
        );
    }
    // the consistent alternative the message names validates
    let ok = paper_with(
        "consistent-pair",
        "forward_efficiency = 0.46\nbackdrive_efficiency = -0.15\n",
    );
    run_ok(&["validate", ok.to_str().unwrap()]);
    // a frictionless screw stays the reference plant
    let ideal = paper_with(
        "ideal-pair",
        "forward_efficiency = 1.0\nbackdrive_efficiency = 1.0\n",
    );
    run_ok(&["validate", ideal.to_str().unwrap()]);
    for p in [path, ok, ideal] {
        let _ = std::fs::remove_dir_all(p.parent().unwrap());
    }
}

#[test]
fn a_screw_beside_an_efficiency_is_refused_naming_both() {
    let path = paper_with(
        "screw-and-efficiency",
        "forward_efficiency = 0.4\n\n[friction.screw]\nlead_mm = 2.0\nmean_diameter_mm = 7.0\nfriction_coefficient = 0.1\n",
    );
    let o = hexrobust(&["validate", path.to_str().unwrap()]);
    refused_with(
        &o,
        &[
            "field `friction.screw`",
            "beside friction.forward_efficiency = 0.4",
            "remove friction.forward_efficiency and friction.backdrive_efficiency",
        ],
    );
    // and a screw with both of an alternative pair, or neither
    let both = paper_with(
        "screw-two-diameters",
        "\n[friction.screw]\nlead_mm = 2.0\nmean_diameter_mm = 7.0\nlead_angle_deg = 5.0\nfriction_coefficient = 0.1\n",
    );
    refused_with(
        &hexrobust(&["validate", both.to_str().unwrap()]),
        &[
            "field `friction.screw.mean_diameter_mm`",
            "exactly one of mean_diameter_mm and lead_angle_deg",
        ],
    );
    // a screw that jams: λ + φ' ≥ 90°
    let jam = paper_with(
        "screw-jams",
        "\n[friction.screw]\nlead_mm = 2.0\nlead_angle_deg = 50.0\nfriction_coefficient = 1.5\n",
    );
    refused_with(
        &hexrobust(&["validate", jam.to_str().unwrap()]),
        &["field `friction.screw.friction_coefficient`", "not below 90°"],
    );
    for p in [path, both, jam] {
        let _ = std::fs::remove_dir_all(p.parent().unwrap());
    }
}

#[test]
fn drawing_an_efficiency_is_refused_with_the_screw_to_draw_instead() {
    let dir = temp_dir("drawn-efficiency");
    std::fs::create_dir_all(&dir).unwrap();
    let robust = std::path::absolute(Path::new("studies/robustness.toml")).unwrap();
    for key in ["forward_efficiency", "backdrive_efficiency"] {
        let path = dir.join(format!("{key}.toml"));
        std::fs::write(
            &path,
            format!(
                "extends = {:?}\n[uncertainty.friction]\n{key} = {{ range = [0.3, 0.4] }}\n",
                robust.display().to_string()
            ),
        )
        .unwrap();
        let o = hexrobust(&["validate", path.to_str().unwrap()]);
        refused_with(
            &o,
            &[
                &format!("field `uncertainty.friction.{key}`"),
                "cannot be drawn on their own",
                "draw its friction coefficient and lead angle instead",
            ],
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_nominal_value_outside_its_range_is_a_notice_and_the_run_goes_on() {
    // the paper study's calibrated reflected mass (5 kg) and Coulomb friction (1 N) lie
    // below the ranges of comparable actuators
    let o = run_ok(&["validate", "studies/paper.toml"]);
    let e = stderr(&o);
    for needle in [
        "range notice: actuator.mass_kg = 5 kg is outside its documented physical range 10–1500 kg (source: derived: the rotor inertia",
        "range notice: friction.coulomb_n = 1 N is outside its documented physical range 3–15 N (source: ",
    ] {
        assert!(e.contains(needle), "expected `{needle}` in: {e}");
    }
    // the derived efficiencies lie inside theirs
    assert!(!e.contains("friction.forward_efficiency (derived"), "{e}");
    let out = temp_dir("range-notice");
    let o = run_ok(&[
        "run",
        "studies/paper.toml",
        "--duration-s",
        "0.05",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stderr(&o).contains("range notice: actuator.mass_kg = 5 kg"),
        "{}",
        stderr(&o)
    );
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        html.contains("Values outside their documented physical ranges"),
        "no notices section"
    );
    assert!(html.contains("actuator.mass_kg = 5 kg is outside its documented physical range 10–1500 kg"));
    // and the screw it was given
    assert!(
        html.contains("([friction.screw]): lead 2 mm on a mean diameter of 7 mm"),
        "no screw in the report"
    );
    let _ = std::fs::remove_dir_all(&out);
}
