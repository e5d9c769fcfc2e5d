//! `worst` and `rare` through the real CLI, small: the search starts from a run's worst
//! instance and ends no better than it, under every controller; subset simulation
//! reports its levels; both write their report directory whole (every file the page
//! links to exists, `summary.json` has the typed result), print no progress when
//! standard error is not a terminal, and leave no partial report when they fail; bad
//! flags are refused naming what to change.

use super::{hexrobust, read_json, stderr, stdout, temp_dir};
use std::path::Path;

/// Every `href="…"` and `src="…"` of a page that is not a data URI, an anchor or a
/// web address.
fn local_links(html: &str) -> Vec<String> {
    let mut out = Vec::new();
    for key in ["href=\"", "src=\""] {
        let mut rest = html;
        while let Some(i) = rest.find(key) {
            rest = &rest[i + key.len()..];
            let end = rest.find('"').expect("a closed attribute");
            let link = &rest[..end];
            if !(link.starts_with("data:") || link.starts_with('#') || link.contains("://")) {
                out.push(link.to_string());
            }
            rest = &rest[end..];
        }
    }
    out
}

/// The report directory holds the page, the summary and each figure as PNG and SVG,
/// and every file the page links to.
fn check_report(out: &Path, figures: &[&str]) -> serde_json::Value {
    let html = std::fs::read_to_string(out.join("report.html")).expect("report.html");
    assert!(
        html.contains("id=\"verdict\""),
        "the page opens with the verdict box"
    );
    assert!(
        html.find("id=\"verdict\"") < html.find("id=\"implementation\""),
        "the verdict first, the implementation notes last"
    );
    let links = local_links(&html);
    for f in figures {
        for ext in ["png", "svg"] {
            let rel = format!("figures/{f}.{ext}");
            assert!(out.join(&rel).is_file(), "{rel}");
        }
        assert!(
            links.contains(&format!("figures/{f}.svg")),
            "the page links {f}.svg: {links:?}"
        );
    }
    for l in &links {
        assert!(out.join(l).is_file(), "report.html links {l}, which is not there");
    }
    read_json(&out.join("summary.json"))
}

/// Nothing on standard error looks like a progress bar: CLI tests run without a
/// terminal.
fn no_progress(o: &std::process::Output) {
    let e = stderr(o);
    assert!(
        !e.contains("elapsed") && !e.contains('\r') && !e.contains("generation") && !e.contains("level "),
        "progress printed without a terminal: {e}"
    );
}

#[test]
fn the_worst_case_search_starts_from_the_sample_and_writes_its_report() {
    let run = temp_dir("worst-sample");
    let out = temp_dir("worst-report");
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
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    no_progress(&o);
    let args = [
        "worst",
        "studies/robustness.toml",
        "--spec",
        "leg error over 0.5 mm",
        "--against",
        run.to_str().unwrap(),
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
        "--out",
        out.to_str().unwrap(),
    ];
    let mut json = args.to_vec();
    json.push("--json");
    let o = hexrobust(&json);
    assert!(o.status.success(), "{}", stderr(&o));
    no_progress(&o);
    let printed: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let s = check_report(&out, &["convergence"]);
    super::contract::check_summary(
        "summary.json (worst case)",
        "summary-worst-case.schema.json",
        &out.join("summary.json"),
    );
    assert_eq!(printed, s, "--json prints summary.json");
    assert_eq!(s["spec"]["name"], "leg error over 0.5 mm");
    assert_eq!(s["spec"]["unit"], "mm");
    assert_eq!(s["against"]["instances"], 24);
    let columns = s["box"].as_array().unwrap();
    assert!(!columns.is_empty());
    for b in columns {
        assert!(b["lo"].as_f64().unwrap() < b["hi"].as_f64().unwrap(), "{b}");
    }
    let found = s["results"].as_array().unwrap();
    assert_eq!(found.len(), 2, "one search per controller");
    let rows = s["verdict"]["worst_case"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "one verdict row per search");
    for (w, row) in found.iter().zip(rows) {
        let sampled = &w["sampled_worst"];
        assert_eq!(sampled["of"], 24);
        let (m, sm) = (w["margin"].as_f64().unwrap(), sampled["margin"].as_f64().unwrap());
        assert!(m >= sm, "{}: found {m} below the sample's {sm}", w["controller"]);
        assert_eq!(row["controller"], w["controller"]);
        assert_eq!(row["margin"], w["margin"]);
        assert_eq!(row["fails_in_box"], m > 0.0);
        assert!((row["beyond_sample"].as_f64().unwrap() - (m - sm)).abs() < 1e-12);
        assert_eq!(w["every_controller"].as_array().unwrap().len(), 2);
        let trace = w["trace"].as_array().unwrap();
        assert_eq!(trace.len(), 3, "the first population and two generations");
        for g in trace {
            let q = |k: &str| g[k].as_f64().unwrap_or(f64::INFINITY);
            assert!(
                q("lower_quartile") <= q("median") && q("median") <= q("upper_quartile"),
                "{g}"
            );
            assert!(q("upper_quartile") <= q("best"), "{g}");
        }
        assert_eq!(w["replicates"]["draws"], 2);
        assert_eq!(
            w["platform"]["parameters"].as_array().unwrap().len(),
            columns.len()
        );
        assert_eq!(w["sampled_worst_values"].as_array().unwrap().len(), columns.len());
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for section in [
        "The worst platforms found",
        "Convergence",
        "under every controller",
        "Noise replicates",
    ] {
        assert!(html.contains(section), "{section}");
    }
    // the text table says where the report is
    let o = hexrobust(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("report written to"), "{}", stdout(&o));

    // a failing run (the run to start from has no instances.csv) leaves the report as it was
    let before = std::fs::read(out.join("summary.json")).unwrap();
    let empty = temp_dir("worst-empty-run");
    std::fs::create_dir_all(&empty).unwrap();
    let mut bad = args.to_vec();
    bad[5] = empty.to_str().unwrap();
    let o = hexrobust(&bad);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("instances.csv"), "{}", stderr(&o));
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), before);
    let parent = out.parent().unwrap();
    let name = out.file_name().unwrap().to_str().unwrap();
    for e in std::fs::read_dir(parent).unwrap() {
        let e = e.unwrap().file_name().into_string().unwrap();
        assert!(
            !e.starts_with(&format!(".{name}.hexrobust-stage")),
            "a staging directory was left: {e}"
        );
    }
    // the search's report may not replace the run it starts from
    let mut same = args.to_vec();
    *same.last_mut().unwrap() = run.to_str().unwrap();
    let o = hexrobust(&same);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--against"), "{}", stderr(&o));
    assert!(run.join("instances.csv").is_file());
    for d in [run, out, empty] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn rare_writes_its_levels_report_and_bad_flags_are_refused() {
    let out = temp_dir("rare-report");
    let o = hexrobust(&[
        "rare",
        "studies/rare_failure.toml",
        "--duration-s",
        "0.5",
        "--per-level",
        "20",
        "--max-levels",
        "2",
        "--plain",
        "30",
        "--backend",
        "cpu",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    no_progress(&o);
    let printed: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let s = check_report(&out, &["levels"]);
    super::contract::check_summary(
        "summary.json (rare failures)",
        "summary-rare.schema.json",
        &out.join("summary.json"),
    );
    assert_eq!(printed, s, "--json prints summary.json");
    let r = &s["results"][0];
    assert_eq!(r["controller"], "pi");
    let e = &r["subset"];
    let levels = e["levels"].as_array().unwrap().len();
    assert!((1..=2).contains(&levels), "{e}");
    let p = e["probability"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&p), "{p}");
    assert_eq!(r["plain"]["instances"], 30);
    let v = &s["verdict"]["rare"][0];
    assert_eq!(v["probability"], e["probability"]);
    assert_eq!(v["levels"], levels);
    assert!(v["status"].is_string(), "{v}");
    assert_eq!(s["plain_instances"], 30);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for section in ["Levels", "Plain Monte Carlo", "Implementation notes"] {
        assert!(html.contains(section), "{section}");
    }

    // into a directory of someone else's files: refused, the files kept, no report
    let theirs = temp_dir("rare-theirs");
    std::fs::create_dir_all(&theirs).unwrap();
    std::fs::write(theirs.join("notes.txt"), "mine").unwrap();
    let o = hexrobust(&[
        "rare",
        "studies/rare_failure.toml",
        "--per-level",
        "20",
        "--out",
        theirs.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(theirs.join("notes.txt")).unwrap(), "mine");
    assert!(!theirs.join("report.html").exists() && !theirs.join("summary.json").exists());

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
    for d in [out, theirs] {
        let _ = std::fs::remove_dir_all(d);
    }
}
