//! `hexrobust calibrate` through the real CLI on a short path and a tiny budget: the
//! report's files, the JSON's layout, two runs byte for byte the same (one of them on
//! one thread), every best point inside its bounds, `--write-study`, and refusals.

use super::{hexrobust, hexrobust_env, read_json, refused, refused_with, stdout, temp_dir};

const STUDY: &str = "tests/fixtures/calibrate_short.toml";

fn calibrate(out: &std::path::Path, extra: &[&str], env: &[(&str, &str)]) -> std::process::Output {
    let mut args = vec![
        "calibrate",
        STUDY,
        "--structures",
        "base,pwm,coupled",
        "--evaluations",
        "20",
        "--restarts",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    hexrobust_env(&args, env)
}

#[test]
fn calibrate_writes_its_report_repeats_and_keeps_every_point_in_bounds() {
    let (a, b) = (temp_dir("calibrate-a"), temp_dir("calibrate-b"));
    let written = temp_dir("calibrate-study").with_extension("toml");
    let _ = std::fs::remove_file(&written);
    let o = calibrate(&a, &["--write-study", written.to_str().unwrap()], &[]);
    assert!(o.status.success(), "{}", super::stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("study as written"), "{text}");
    assert!(text.contains("base "), "{text}");
    assert!(text.contains("coupled "), "{text}");
    for f in [
        "calibration.json",
        "report.html",
        "structures.csv",
        "parameters.csv",
        "targets.csv",
        "pairs.csv",
        "sensitivity.csv",
        "figures/targets_met.png",
        "figures/targets_met.svg",
        "figures/sensitivity.png",
        "figures/sensitivity.svg",
    ] {
        assert!(a.join(f).is_file(), "{f} is missing");
    }
    let j = read_json(&a.join("calibration.json"));
    assert_eq!(j["evaluations_per_restart"], 20);
    assert_eq!(j["restarts"], 1);
    let fits = j["structures"].as_array().unwrap();
    assert!(!fits.is_empty());
    for f in fits {
        assert_eq!(f["targets"].as_array().unwrap().len(), 10);
        let met = f["targets"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| t["met"] == true)
            .count();
        assert_eq!(f["met_count"].as_u64().unwrap() as usize, met);
        for p in f["parameters"].as_array().unwrap() {
            let (v, lo, hi) = (
                p["value"].as_f64().unwrap(),
                p["lo"].as_f64().unwrap(),
                p["hi"].as_f64().unwrap(),
            );
            assert!(lo <= v && v <= hi, "{p}");
            assert!(p["unit"].as_str().is_some_and(|u| !u.is_empty()), "{p}");
        }
    }
    let skipped: Vec<&str> = j["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["structure"].as_str().unwrap())
        .collect();
    // every structure it was asked for is in this build
    assert!(skipped.is_empty(), "{skipped:?}");
    let m = &j["compatibility"]["met_together_count"];
    assert_eq!(m.as_array().unwrap().len(), 10);
    assert_eq!(
        j["sensitivity"]["parameters"].as_array().unwrap().len(),
        fits[0]["parameters"].as_array().unwrap().len()
    );
    // the written study validates and carries the marked values
    let s = std::fs::read_to_string(&written).unwrap();
    assert!(s.contains("# CALIBRATION result"), "{s}");
    let v = hexrobust(&["validate", written.to_str().unwrap()]);
    assert!(v.status.success(), "{}", super::stderr(&v));
    // never overwritten
    let again = calibrate(&b, &["--write-study", written.to_str().unwrap()], &[]);
    refused_with(&again, &["--write-study", "exists"]);
    // the same bytes on another run, on one thread
    let o = calibrate(&b, &[], &[("RAYON_NUM_THREADS", "1")]);
    assert!(o.status.success(), "{}", super::stderr(&o));
    assert_eq!(
        std::fs::read(a.join("calibration.json")).unwrap(),
        std::fs::read(b.join("calibration.json")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
    let _ = std::fs::remove_file(&written);
}

#[test]
fn calibrate_refuses_bad_flags_with_the_fix() {
    let out = temp_dir("calibrate-bad");
    let o = hexrobust(&[
        "calibrate",
        STUDY,
        "--structures",
        "base,nope",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused_with(&o, &["--structures", "`nope` is not a model structure", "base"]);
    let o = hexrobust(&[
        "calibrate",
        STUDY,
        "--evaluations",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused_with(&o, &["--evaluations", "at least 1"]);
    let o = hexrobust(&[
        "calibrate",
        STUDY,
        "--restarts",
        "100000",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused_with(&o, &["--restarts 100000", "from 1 to"]);
    let o = hexrobust(&[
        "calibrate",
        STUDY,
        "--evaluations",
        "1000000",
        "--restarts",
        "10000",
        "--memory",
        "300MiB",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, "--evaluations 1000000");
    let o = hexrobust(&[
        "calibrate",
        "studies/robustness.toml",
        "--structures",
        "base",
        "--out",
        out.to_str().unwrap(),
    ]);
    refused(&o, "[paper]");
    assert!(!out.exists(), "nothing is written for refused input");
}
