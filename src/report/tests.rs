//! Tests of the report: the files it writes, summary.json's content, the page, the
//! comparison table, and that a failed report leaves nothing behind.

use super::figures::{decimate, MAX_POINTS, NAMES};
use super::page::base64;
use super::*;
use crate::sim::{self, Record};
use serde_json::Value;
use std::sync::OnceLock;

const PAPER: &str = include_str!("../../studies/paper.toml");

fn study() -> Study {
    Study::parse(PAPER, Path::new("test.toml")).expect("studies/paper.toml parses")
}

/// Both controllers simulated once (50 Hz frames), shared by the tests.
fn results() -> &'static [ControllerResult] {
    static RESULTS: OnceLock<Vec<ControllerResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        let study = study();
        let sp = study.setpoints().expect("the paper path is feasible");
        ControllerKind::ALL
            .iter()
            .map(|&kind| {
                let (metrics, trace) = sim::simulate::<f64>(&study.scenario(kind), &sp, Record::Frames);
                ControllerResult { kind, metrics, trace }
            })
            .collect()
    })
}

/// A fresh, unique directory path under the system temp dir (not created).
fn scratch(tag: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("hexrobust-report-test-{}-{tag}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Names in `dir` starting with `prefix`.
fn entries_starting(dir: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// `a` and `b` equal, numbers to a relative 1e-12.
fn assert_close(a: &Value, b: &Value, at: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= 1e-12 * x.abs().max(y.abs()), "{at}: {x} != {y}");
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>(), "{at}");
            for (k, xv) in x {
                assert_close(xv, &y[k], &format!("{at}.{k}"));
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            for (i, (xv, yv)) in x.iter().zip(y).enumerate() {
                assert_close(xv, yv, &format!("{at}[{i}]"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

#[test]
fn writes_every_file_with_the_expected_content() {
    let study = study();
    let results = results();
    let base = scratch("full");
    let out = base.join("nested").join("report");
    let files = write_paper_report(&study, results, &out).expect("report written");

    let mut expected: Vec<PathBuf> = Vec::new();
    for n in NAMES {
        expected.push(out.join("figures").join(format!("{n}.png")));
        expected.push(out.join("figures").join(format!("{n}.svg")));
    }
    expected.push(out.join("summary.json"));
    expected.push(out.join("report.html"));
    assert_eq!(files, expected);
    for f in &files {
        let len = std::fs::metadata(f)
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
            .len();
        assert!(len > 0, "{} is empty", f.display());
    }
    for n in NAMES {
        let png = std::fs::read(out.join("figures").join(format!("{n}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{n}.png is not a PNG");
        let svg = std::fs::read_to_string(out.join("figures").join(format!("{n}.svg"))).unwrap();
        assert!(svg.contains("<svg"), "{n}.svg is not an SVG");
        assert!(svg.contains("time t (s)"), "{n}.svg lacks its x-axis label");
    }

    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let file: Value = serde_json::from_str(&text).expect("summary.json parses");
    // serde_json's parser may be off by an ulp; the file matches to 1e-12.
    let v = summary_json(&study, results);
    assert_close(&file, &v, "summary.json");
    assert_eq!(v["study"], "paper");
    assert_eq!(v["source"], "test.toml");
    assert_eq!(v["description"], study.description.as_str());
    for k in [
        "r_base_mm",
        "r_platform_mm",
        "theta_base_deg",
        "theta_platform_deg",
        "home_height_mm",
        "stroke_min_mm",
        "stroke_max_mm",
    ] {
        assert!(v["geometry"][k].is_number(), "geometry.{k}");
    }
    assert_eq!(num(&v["geometry"]["r_base_mm"]), 170.0);
    assert_eq!(num(&v["parameters"]["controllers"]["pi"]["p_per_mm"]), 0.04);
    assert_eq!(v["parameters"]["controllers"]["smc"]["switching"], "tanh");
    assert!(v["definitions"]["chattering"]
        .as_str()
        .unwrap()
        .contains("sign reversals"));
    for r in results {
        let m = &v["controllers"][r.kind.name()];
        assert_eq!(num(&m["mean_abs_error_sum_mm"]), r.metrics.mean_abs_error_sum_mm);
        assert_eq!(num(&m["peak_leg_error_mm"]), r.metrics.peak_leg_error_mm);
        assert_eq!(num(&m["mean_power_w"]), r.metrics.mean_power_w);
        assert_eq!(num(&m["focus_yield"]), r.metrics.focus_yield);
        assert_eq!(
            num(&m["chattering"]["duty_sign_reversals_per_s"]),
            r.metrics.chattering.duty_sign_reversals_per_s
        );
        assert_eq!(num(&m["max_pose_error"]["z_mm"]), r.metrics.max_pose_error.z_mm);
        assert_eq!(
            num(&m["max_pose_error"]["gamma_deg"]),
            r.metrics.max_pose_error.gamma_deg
        );
        let back: RunMetrics = serde_json::from_value(m.clone()).expect("metrics round-trip");
        assert_eq!(back, r.metrics);
    }
    assert_eq!(num(&v["paper"]["pi_mean_abs_error_sum_mm"]), 3.45);
    let rows = v["comparison"].as_array().unwrap();
    let row = |metric: &str, controller: &str| {
        rows.iter()
            .find(|r| r["metric"] == metric && r["controller"] == controller)
            .unwrap_or_else(|| panic!("row {metric}/{controller}"))
    };
    let pi = &results[0].metrics;
    let r = row("mean_abs_error_sum_mm", "pi");
    assert_eq!(r["unit"], "mm");
    assert_eq!(num(&r["paper"]), 3.45);
    assert_eq!(num(&r["simulation"]), pi.mean_abs_error_sum_mm);
    assert!((num(&r["relative_difference"]) - (pi.mean_abs_error_sum_mm - 3.45) / 3.45).abs() < 1e-12);
    assert_eq!(num(&row("mean_power_w", "smc")["paper"]), 9.62);
    assert!(row("focus_yield", "pi")["paper"].is_null());
    assert!(row("focus_yield", "pi")["relative_difference"].is_null());
    assert!((num(&row("error_ratio_pi_over_smc", "pi/smc")["paper"]) - 3.45 / 0.78).abs() < 1e-12);

    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<table class=\"comparison\">"));
    assert!(html.contains("average accumulated absolute error (mm)"));
    assert_eq!(
        html.matches("<img src=\"data:image/png;base64,").count(),
        NAMES.len()
    );
    for n in [
        "Fig. 7a", "Fig. 7b", "Fig. 8a", "Fig. 8b", "Fig. 8c", "Fig. 8d", "Fig. 9", "Fig. 10",
    ] {
        assert!(html.contains(&format!("<b>{n}.</b>")), "caption {n}");
    }
    assert!(
        html.contains("p_per_mm") && html.contains("z_tolerance_mm"),
        "parameters table"
    );
    assert!(html.contains("sign reversals"), "definitions");
    assert!(
        !html.contains("src=\"figures/"),
        "figures are embedded, not linked as images"
    );

    // No staging directory is left next to the report.
    assert!(entries_starting(out.parent().unwrap(), "report.").is_empty());
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn rewriting_replaces_the_report_and_keeps_foreign_files() {
    let study = study();
    let results = results();
    let out = scratch("rewrite");
    write_paper_report(&study, results, &out).unwrap();
    // A second write over a report-only directory swaps it whole.
    std::fs::write(out.join("summary.json"), "stale").unwrap();
    write_paper_report(&study, results, &out).unwrap();
    assert_ne!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "stale"
    );
    // A directory with other files keeps them.
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    std::fs::write(out.join("summary.json"), "stale").unwrap();
    write_paper_report(&study, results, &out).unwrap();
    assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
    assert_ne!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "stale"
    );
    assert!(out.join("figures").join("fig10_power.png").is_file());
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        entries_starting(out.parent().unwrap(), &format!("{name}.")).is_empty(),
        "no tmp/old directories left"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn uncreatable_out_dir_is_an_error_and_leaves_nothing() {
    let study = study();
    let base = scratch("blocked");
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("a-file");
    std::fs::write(&file, "not a directory").unwrap();
    let out = file.join("report");
    let err = write_paper_report(&study, results(), &out).unwrap_err();
    assert!(matches!(err, ReportError::Io { .. }), "{err}");
    assert!(!out.exists());
    let left: Vec<_> = std::fs::read_dir(&base)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("a-file")]);
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn failure_mid_way_leaves_the_old_report_untouched() {
    let study = study();
    let results = results();
    let out = scratch("midway");
    write_paper_report(&study, results, &out).unwrap();
    std::fs::write(out.join("summary.json"), "the old report").unwrap();
    for after in [0, 5, NAMES.len() * 2 + 1] {
        FAIL_AFTER_FILES.set(Some(after));
        let err = write_paper_report(&study, results, &out);
        FAIL_AFTER_FILES.set(None);
        let err = err.unwrap_err();
        assert!(err.to_string().contains("injected"), "{err}");
        assert_eq!(
            std::fs::read_to_string(out.join("summary.json")).unwrap(),
            "the old report"
        );
        let name = out.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            entries_starting(out.parent().unwrap(), &format!("{name}.")).is_empty(),
            "staging removed after failing at {after}"
        );
    }
    // A first report that fails leaves no directory at all.
    let fresh = scratch("midway-fresh");
    FAIL_AFTER_FILES.set(Some(3));
    assert!(write_paper_report(&study, results, &fresh).is_err());
    FAIL_AFTER_FILES.set(None);
    assert!(!fresh.exists());
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn bad_results_are_refused_before_writing() {
    let study = study();
    let out = scratch("refused");
    assert!(matches!(
        write_paper_report(&study, &[], &out),
        Err(ReportError::Results { .. })
    ));
    let twice = vec![results()[0].clone(), results()[0].clone()];
    assert!(matches!(
        write_paper_report(&study, &twice, &out),
        Err(ReportError::Results { .. })
    ));
    let mut empty = results()[1].clone();
    empty.trace.steps.clear();
    assert!(matches!(
        write_paper_report(&study, &[empty], &out),
        Err(ReportError::Results { .. })
    ));
    assert!(!out.exists());
}

#[test]
fn comparison_table_has_paper_and_simulation_columns() {
    let study = study();
    let results = results();
    let t = comparison_table(&study, results);
    println!("{t}");
    let header = t.lines().nth(1).unwrap();
    for c in ["metric", "PI paper", "PI sim", "SMC paper", "SMC sim"] {
        assert!(header.contains(c), "{header}");
    }
    let line = |start: &str| {
        t.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("row {start}\n{t}"))
    };
    let err = line("average accumulated absolute error (mm)");
    assert!(err.contains("3.45") && err.contains("0.78"));
    assert!(err.contains(&format!("{:.2}", results[0].metrics.mean_abs_error_sum_mm)));
    assert!(line("average total power (W)").contains("9.41"));
    assert!(line("focus yield").contains('—'));
    assert!(line("error ratio PI / SMC").contains("4.42"));
    // Columns line up: every table line has its separators at the same places.
    let bars = |l: &str| {
        let cs: Vec<char> = l.chars().collect();
        (1..cs.len().saturating_sub(1))
            .filter(|&i| {
                matches!(cs[i], '|' | '+') && matches!(cs[i - 1], ' ' | '-') && matches!(cs[i + 1], ' ' | '-')
            })
            .collect::<Vec<_>>()
    };
    let table: Vec<&str> = t.lines().skip(1).take(7).collect();
    for l in &table {
        assert_eq!(bars(l), bars(table[0]), "{l}");
    }

    let mut bare = study.clone();
    bare.paper = None;
    bare.raw.paper = None;
    let t = comparison_table(&bare, results);
    assert!(!t.contains("paper |") && !t.contains("PI paper"), "{t}");
    assert!(t.contains("SMC sim"));
    let v = summary_json(&bare, results);
    assert!(v.get("paper").is_none() && v.get("comparison").is_none());
    assert!(v["controllers"]["smc"]["sliding"].is_object());
}

#[test]
fn only_one_controller_still_reports() {
    let study = study();
    let out = scratch("single");
    let files = write_paper_report(&study, &results()[1..], &out).unwrap();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(names.contains(&"fig8b_leg_errors_smc.png".to_string()));
    assert!(!names.contains(&"fig8a_leg_errors_pi.png".to_string()));
    let t = comparison_table(&study, &results()[1..]);
    assert!(
        t.lines().any(|l| l.starts_with("error ratio") && l.contains('—')),
        "{t}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn every_step_traces_are_decimated() {
    let pts: Vec<(f64, f64)> = (0..30_000)
        .map(|k| {
            (
                k as f64 * 1e-3,
                if k == 12_345 { 9.0 } else { (k as f64 * 0.01).sin() },
            )
        })
        .collect();
    let d = decimate(pts, 2000);
    assert!(d.len() <= 2000, "{}", d.len());
    assert!(d.iter().any(|p| p.1 == 9.0), "the spike survives");
    assert!(d.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
    assert_eq!(
        decimate(vec![(0.0, 1.0), (1.0, f64::NAN)], 2000),
        vec![(0.0, 1.0)]
    );
}

#[test]
fn base64_matches_rfc_4648() {
    for (i, o) in [
        ("", ""),
        ("f", "Zg=="),
        ("fo", "Zm8="),
        ("foo", "Zm9v"),
        ("foob", "Zm9vYg=="),
        ("fooba", "Zm9vYmE="),
        ("foobar", "Zm9vYmFy"),
    ] {
        assert_eq!(base64(i.as_bytes()), o);
    }
    assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
}

/// Writes a sample report to look at: `HEXROBUST_REPORT_DIR=/some/dir cargo test --lib
/// report::tests::sample_report -- --ignored --nocapture` (default: a temp directory);
/// with `HEXROBUST_REPORT_EVERY=1` the traces hold every control step.
#[test]
#[ignore]
fn sample_report() {
    let out = std::env::var_os("HEXROBUST_REPORT_DIR").map_or_else(
        || std::env::temp_dir().join("hexrobust-sample-report"),
        PathBuf::from,
    );
    let study = study();
    let every: Vec<ControllerResult>;
    let results = if std::env::var_os("HEXROBUST_REPORT_EVERY").is_some() {
        let sp = study.setpoints().unwrap();
        every = ControllerKind::ALL
            .iter()
            .map(|&kind| {
                let (metrics, trace) = sim::simulate::<f64>(&study.scenario(kind), &sp, Record::Every);
                ControllerResult { kind, metrics, trace }
            })
            .collect();
        &every[..]
    } else {
        results()
    };
    let files = write_paper_report(&study, results, &out).unwrap();
    println!("{}", comparison_table(&study, results));
    for f in files {
        println!("{}", f.display());
    }
}

#[test]
fn every_step_traces_give_the_same_figures() {
    let study = study();
    let sp = study.setpoints().unwrap();
    let results: Vec<ControllerResult> = ControllerKind::ALL
        .iter()
        .map(|&kind| {
            let (metrics, trace) = sim::simulate::<f64>(&study.scenario(kind), &sp, Record::Every);
            ControllerResult { kind, metrics, trace }
        })
        .collect();
    assert!(
        results[0].trace.steps.len() > 5 * MAX_POINTS
            && results[0].trace.steps.iter().any(|s| s.pose.is_none())
    );
    let out = scratch("every");
    let files = write_paper_report(&study, &results, &out).unwrap();
    assert_eq!(files.len(), 2 * NAMES.len() + 2);
    for n in NAMES {
        let svg = std::fs::read_to_string(out.join("figures").join(format!("{n}.svg"))).unwrap();
        // Six legs of at most MAX_POINTS points each, plus axes and text.
        assert!(
            svg.len() < 6 * MAX_POINTS * 24 + 100_000,
            "{n}.svg has {} bytes: not decimated?",
            svg.len()
        );
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("min/max envelope"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[cfg(unix)]
#[test]
fn a_symlinked_out_dir_is_written_through() {
    let study = study();
    let base = scratch("link");
    let target = base.join("target");
    std::fs::create_dir_all(&target).unwrap();
    let link = base.join("link");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    write_paper_report(&study, results(), &link).unwrap();
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert!(
        target.join("report.html").is_file()
            && target
                .join("figures")
                .join("fig9_accumulated_error.svg")
                .is_file()
    );
    std::fs::remove_dir_all(&base).unwrap();
}
