//! `worst` and `rare` through the real CLI, small: the search starts from a run's worst
//! instance and ends no better than it, under every controller; subset simulation
//! reports its levels; bad flags are refused naming what to change.

use super::{hexrobust, stderr, stdout, temp_dir};

#[test]
fn the_worst_case_search_starts_from_the_sample_and_never_ends_below_it() {
    let out = temp_dir("worst-sample");
    let o = hexrobust(&[
        "run",
        "studies/robustness.toml",
        "--instances",
        "24",
        "--duration-s",
        "0.6",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = hexrobust(&[
        "worst",
        "studies/robustness.toml",
        "--spec",
        "leg error over 0.5 mm",
        "--against",
        out.to_str().unwrap(),
        "--duration-s",
        "0.6",
        "--population",
        "6",
        "--generations",
        "2",
        "--noise-replicates",
        "2",
        "--backend",
        "cpu",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let found = v.as_array().unwrap();
    assert_eq!(found.len(), 2, "one search per controller");
    for w in found {
        let sampled = &w["sampled_worst"];
        assert_eq!(sampled["of"], 24);
        let (m, s) = (w["margin"].as_f64().unwrap(), sampled["margin"].as_f64().unwrap());
        assert!(m >= s, "{}: found {m} below the sample's {s}", w["controller"]);
        assert_eq!(w["every_controller"].as_array().unwrap().len(), 2);
        assert_eq!(
            w["trace"].as_array().unwrap().len(),
            3,
            "the first population and two generations"
        );
        assert_eq!(w["replicates"]["draws"], 2);
        assert!(!w["platform"]["parameters"].as_array().unwrap().is_empty());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn rare_reports_its_levels_and_bad_flags_are_refused() {
    let o = hexrobust(&[
        "rare",
        "studies/rare_failure.toml",
        "--duration-s",
        "0.5",
        "--per-level",
        "20",
        "--max-levels",
        "2",
        "--backend",
        "cpu",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let e = &v[0]["subset"];
    assert_eq!(v[0]["controller"], "pi");
    let levels = e["levels"].as_array().unwrap().len();
    assert!((1..=2).contains(&levels), "{e}");
    let p = e["probability"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&p), "{p}");

    for (args, want) in [
        (
            vec!["rare", "studies/rare_failure.toml", "--spec", "nope"],
            "--spec nope",
        ),
        (
            vec!["rare", "studies/rare_failure.toml", "--per-level", "25"],
            "whole number of chains",
        ),
        (
            vec!["worst", "studies/robustness.toml", "--population", "3"],
            "at least 4 members",
        ),
        (
            vec!["worst", "studies/robustness.toml", "--controller", "lqr"],
            "--controller lqr",
        ),
        (vec!["worst", "studies/paper.toml"], "no [montecarlo] table"),
    ] {
        let o = hexrobust(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    }
}
