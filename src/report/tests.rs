//! Tests of the report: the files it writes, summary.json's content, the page, the
//! comparison table, and that a failed report leaves nothing behind.

use super::figures::{self, decimate, MAX_POINTS, NAMES};
use super::html::base64;
use super::*;
use crate::kernel::metrics::RunMetrics;
use crate::kernel::{self, Record};
use serde_json::Value;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

const PAPER: &str = include_str!("../../studies/paper.toml");

fn study() -> Study {
    Study::parse(PAPER, Path::new("test.toml")).expect("studies/paper.toml parses")
}

/// Both controllers simulated once (50 Hz frames), shared by the tests.
/// Every controller of `study` on its nominal platform, as `analysis::paper::run`
/// gives them on the CPU.
fn paper_results(
    study: &Study,
    sp: &crate::model::trajectory::Setpoints,
    record: Record,
) -> Vec<ControllerResult> {
    study
        .controllers
        .iter()
        .enumerate()
        .map(|(index, c)| {
            let (metrics, trace) = kernel::simulate::<f64>(&study.scenario(c), sp, record);
            ControllerResult {
                controller: c.clone(),
                index,
                metrics,
                trace,
            }
        })
        .collect()
}

fn results() -> &'static [ControllerResult] {
    static RESULTS: OnceLock<Vec<ControllerResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        let study = study();
        let sp = study.setpoints().expect("the paper path is feasible");
        paper_results(&study, &sp, Record::Frames)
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
    let margins = super::margins::figure_names(&study);
    assert_eq!(
        margins.len(),
        2 * study.controllers.len(),
        "a Bode and a Nyquist diagram each"
    );
    for n in NAMES.iter().map(|n| n.to_string()).chain(margins.clone()) {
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
    let mut file: Value = serde_json::from_str(&text).expect("summary.json parses");
    // the provenance the file opens with, then the summary itself
    let p = file.as_object_mut().unwrap();
    for k in ["schema_version", "tool_version", "study_sha256", "created_utc"] {
        assert!(p.remove(k).is_some_and(|v| v.is_string()), "summary.json: {k}");
    }
    // serde_json's parser may be off by an ulp; the file matches to 1e-12.
    let v = summary_json(&study, results);
    assert_close(&file, &v, "summary.json");
    assert_eq!(v["study"], "paper");
    assert_eq!(v["source"], "test.toml");
    let cm = v["classical_margins"].as_array().expect("classical_margins");
    assert_eq!(cm.len(), study.controllers.len());
    for (m, c) in cm.iter().zip(&study.controllers) {
        assert_eq!(m["controller"], c.name.as_str());
        assert_eq!(m["stable"], true, "{m}");
        assert!(num(&m["margins"]["gain_margin_db"]) > 0.0, "{m}");
        assert!(num(&m["margins"]["disk_margin"]) > 0.0, "{m}");
    }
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
        let m = &v["controllers"][r.controller.name.as_str()];
        assert_eq!(num(&m["mean_abs_error_sum_mm"]), r.metrics.mean_abs_error_sum_mm);
        assert_eq!(num(&m["peak_leg_error_mm"]), r.metrics.peak_leg_error_mm);
        assert_eq!(num(&m["mean_power_w"]), r.metrics.mean_power_w);
        assert_eq!(num(&m["focus_yield_fraction"]), r.metrics.focus_yield);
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
    assert!(row("focus_yield_fraction", "pi")["paper"].is_null());
    assert!(row("focus_yield_fraction", "pi")["relative_difference"].is_null());
    assert!((num(&row("error_ratio_pi_over_smc", "pi/smc")["paper"]) - 3.45 / 0.78).abs() < 1e-12);

    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<table class=\"comparison\">"));
    assert!(html.contains("average accumulated absolute error (mm)"));
    assert_eq!(
        html.matches("<img src=\"data:image/png;base64,").count(),
        NAMES.len() + margins.len()
    );
    for n in &margins {
        assert!(
            html.contains(&format!("<figure id=\"fig-{n}\">")),
            "{n} not on the page"
        );
    }
    assert!(html.contains("<h2 id=\"margins\">Classical margins of the leg loop</h2>"));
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
    assert!(entries_starting(out.parent().unwrap(), ".report.").is_empty());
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
    // A directory with other files is refused, and kept whole …
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    std::fs::write(out.join("summary.json"), "stale").unwrap();
    let err = write_paper_report(&study, results, &out).unwrap_err();
    assert!(err.to_string().contains("notes.txt"), "{err}");
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "stale"
    );
    // … unless asked to keep them: then only the report's own files are replaced.
    write_paper_report_with(&study, results, &out, CPU_ENGINE, ExistingFiles::Keep).unwrap();
    assert_eq!(std::fs::read_to_string(out.join("notes.txt")).unwrap(), "mine");
    assert_ne!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        "stale"
    );
    assert!(out.join("figures").join("fig10_power.png").is_file());
    let name = out.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        entries_starting(out.parent().unwrap(), &format!(".{name}.")).is_empty(),
        "no staging, old or lock entries left"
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
    assert!(
        matches!(err, ReportError::Write(WriteError::Unusable { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("a-file"), "{err}");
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
            entries_starting(out.parent().unwrap(), &format!(".{name}.")).is_empty(),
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
        every = paper_results(&study, &sp, Record::Every);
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
    let results: Vec<ControllerResult> = paper_results(&study, &sp, Record::Every);
    assert!(
        results[0].trace.steps.len() > 5 * MAX_POINTS
            && results[0].trace.steps.iter().any(|s| s.pose.is_none())
    );
    let out = scratch("every");
    let files = write_paper_report(&study, &results, &out).unwrap();
    assert_eq!(
        files.len(),
        2 * (NAMES.len() + super::margins::figure_names(&study).len()) + 2
    );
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
    // Fig. 10 draws the 50 Hz frames only, whatever the trace holds.
    let figs = figures::build(&study, &results);
    let power = figs.iter().find(|f| f.name == "fig10_power").unwrap();
    let solid: Vec<_> = power.panels[0].series.iter().filter(|s| !s.dashed).collect();
    assert_eq!(solid.len(), 2);
    for (s, r) in solid.iter().zip(&results) {
        assert_eq!(s.points.len(), r.metrics.frames, "{}", s.label);
        assert!(s.points.iter().all(|p| {
            let k = (p.0 / study.dt_s).round() as usize;
            k.is_multiple_of(study.log_every)
        }));
    }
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

#[test]
fn fig10_leaves_headroom_above_the_largest_power() {
    let study = study();
    let figs = figures::build(&study, results());
    let power = figs.iter().find(|f| f.name == "fig10_power").unwrap();
    let panel = &power.panels[0];
    let max = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = panel.y_range.expect("fig10 has a fixed y-range");
    assert!(lo <= 0.0 && lo > -0.05 * hi, "{lo}");
    assert!((hi - 1.1 * max).abs() < 1e-9 * max, "top {hi} for max {max}");
    assert!(power.caption.contains("50 Hz frames only"), "{}", power.caption);
    assert!(power.caption.contains("10 % above the largest value drawn"));
}

/// The row of the parameters table for `section`/`key`.
fn parameter_row<'a>(html: &'a str, section: &str, key: &str) -> &'a str {
    let cell = format!("<td>[{section}]</td><td class=\"key\">{key}");
    let at = html
        .find(&cell)
        .unwrap_or_else(|| panic!("no parameter row {section}.{key}"));
    let start = html[..at].rfind("<tr").unwrap();
    let end = at + html[at..].find("</tr>").unwrap();
    &html[start..end]
}

#[test]
fn calibrated_parameters_are_marked() {
    let study = study();
    let results = results();
    let calibrated = &study.calibrated;
    assert_eq!(
        calibrated.len(),
        11,
        "studies/paper.toml lists eleven calibrations"
    );

    let v = summary_json(&study, results);
    let listed: Vec<&str> = v["calibrated"]
        .as_array()
        .expect("summary.json has \"calibrated\"")
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert_eq!(listed, calibrated.iter().map(String::as_str).collect::<Vec<_>>());

    let t = comparison_table(&study, results);
    assert_eq!(
        t.lines().last().unwrap(),
        "Calibrated to the paper's figures: 11 parameters (see report.html); the simulated figures are a calibration, not a prediction."
    );

    let out = scratch("calibrated");
    write_paper_report(&study, results, &out).unwrap();
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let params = &html[html.find("Parameters</h2>").unwrap()..];
    assert!(
        params
            .contains("Rows marked <span class=\"badge\">CALIBRATION</span> (highlighted) are calibrations"),
        "legend"
    );
    assert_eq!(
        params.matches("<tr class=\"calibrated\">").count(),
        calibrated.len()
    );
    for field in calibrated {
        let (section, key) = field.split_once('.').unwrap();
        let row = parameter_row(params, section, key);
        assert!(
            row.starts_with("<tr class=\"calibrated\">") && row.contains(">CALIBRATION</span>"),
            "{field}: {row}"
        );
    }
    for (section, key) in [
        ("actuator", "force_max_n"),
        ("controllers", "pi.p_per_mm"),
        ("sensor", "noise_counts"),
    ] {
        let row = parameter_row(params, section, key);
        assert!(
            !row.contains("calibrated") && !row.contains("CALIBRATION"),
            "{row}"
        );
    }
    std::fs::remove_dir_all(&out).unwrap();

    // A study that marks nothing gets no badges and no closing line.
    let mut plain = study.clone();
    plain.calibrated.clear();
    let t = comparison_table(&plain, results);
    assert!(!t.contains("Calibrated"), "{t}");
    assert_eq!(summary_json(&plain, results)["calibrated"], serde_json::json!([]));
    let html = super::page::render(&plain, results, CPU_ENGINE, &[], &[], None, "");
    assert!(!html.contains("class=\"calibrated\"") && !html.contains(">CALIBRATION<"));
    assert!(html.contains("marks no parameter as calibrated"));
}

#[test]
fn the_backend_is_named_in_the_page_and_the_summary() {
    let study = study();
    let results = results();
    let out = scratch("engine");
    write_paper_report_with(
        &study,
        results,
        &out,
        "gpu (f32, test adapter)",
        ExistingFiles::Refuse,
    )
    .unwrap();
    let v: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(v["engine"], "gpu (f32, test adapter)");
    assert_eq!(v["figures_time_series_engine"], "cpu (f32)");
    assert!(v["engine_note"].as_str().unwrap().contains("replayed on the CPU"));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let line = html
        .lines()
        .find(|l| l.contains("id=\"backend\""))
        .expect("a backend line");
    assert!(
        line.contains("gpu (f32, test adapter) backend") && line.contains("replayed on the CPU"),
        "{line}"
    );
    write_paper_report(&study, results, &out).unwrap();
    let v: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(v["engine"], "cpu (f64)");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("Metrics computed by the cpu (f64) backend"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_model_section_sits_between_comparison_and_parameters_and_reads_the_study() {
    let study = study();
    let results = results();
    let html = super::page::render(&study, results, CPU_ENGINE, &[], &[], None, "");
    let at = |s: &str| html.find(s).unwrap_or_else(|| panic!("no {s}"));
    let model = at("Model and calibration</h2>");
    assert!(at("<table class=\"comparison\">") < model && model < at("Parameters</h2>"));
    let section = &html[model..model + html[model..].find("</section>").unwrap()];
    for s in [
        "m ẍ + b ẋ + k x = F_max d_c + p(t)",
        "m = 5 kg <span class=\"badge\">CALIBRATION</span>, b = 1020 N·s/m <span class=\"badge\">CALIBRATION</span>",
        "A = 0.43 N <span class=\"badge\">CALIBRATION</span>",
        "fourth-order Runge–Kutta in 2 equal substeps",
        "12-bit counts",
        "σ = 0.5 counts",
        "f_c = 30 Hz",
        "P = 0.04 /mm, I = 0.02 /(mm·s)",
        "Anti-windup",
        "σ(s) = tanh(s / φ),    φ = 250 mm/s",
        "η = 0.13 <span class=\"badge\">CALIBRATION</span>",
        "P_max = 23.5 W <span class=\"badge\">CALIBRATION</span>",
        "3 Newton–Raphson iterations",
        "one every 20 control steps",
        "sign reversals per second per leg",
        "by construction",
        "paper 9.62 / 9.41 = 1.02",
        "PI&#39;s peak leg error (paper about 2.00 mm",
    ] {
        assert!(section.contains(s), "model section lacks {s:?}");
    }

    // The values come from the study, not from the text.
    let other = Study::load_with(
        std::path::Path::new("studies/paper.toml"),
        &[
            "actuator.damping_n_s_per_m=1234.5".into(),
            "controllers.smc.eta=0.123".into(),
            "controllers.smc.switching=\"sign\"".into(),
            "sensor.resolution_bits=10".into(),
            "study.calibrated=[]".into(),
        ],
    )
    .unwrap();
    let html = super::page::render(&other, results, CPU_ENGINE, &[], &[], None, "");
    for s in [
        "b = 1234.5 N·s/m,",
        "η = 0.123 is",
        "σ(s) = sgn(s)",
        "10-bit counts",
        "· 1023 +",
    ] {
        assert!(html.contains(s), "{s:?}");
    }
    assert!(!html.contains("tanh(s / φ)"));
}

/// Axis ranges stay finite and within the limit plotters can place ticks on, whatever
/// the values (a focus band of ±1e308 mm once hung the figure).
#[test]
fn axis_ranges_stay_drawable() {
    use super::figures::{padded, AXIS_LIMIT};
    for r in [
        Some((-1e308, 1e308)),
        Some((1e300, 1e300)),
        Some((-f64::MAX, 1.0)),
        Some((2e12, 3e12)),
        Some((0.0, 0.0)),
        None,
    ] {
        let (lo, hi) = padded(r);
        assert!(lo.is_finite() && hi.is_finite() && lo < hi, "{r:?}: {lo}..{hi}");
        assert!(
            lo >= -AXIS_LIMIT - 1.0 && hi <= AXIS_LIMIT + 1.0,
            "{r:?}: {lo}..{hi}"
        );
    }
    // ordinary ranges are the plain 5 % padding
    assert_eq!(padded(Some((0.0, 10.0))), (-0.5, 10.5));
}

/// A study without `[paper]` — here the paper's experiment with a heavier actuator,
/// which loses the paper's claims ([`crate::study::inherit`]) — writes no paper
/// comparison and no word of a calibration to the paper: not in the terminal table,
/// not on the page, not in summary.json.
#[test]
fn a_study_without_paper_claims_no_comparison_and_no_calibration_to_the_paper() {
    let dir = scratch("no-paper");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("paper.toml"), PAPER).unwrap();
    std::fs::write(
        dir.join("mine.toml"),
        "extends = \"paper.toml\"\n[study]\nname = \"mine\"\n[actuator]\nmass_kg = 8.0\n",
    )
    .unwrap();
    let mine = Study::load(&dir.join("mine.toml")).unwrap();
    assert!(mine.paper.is_none() && mine.calibrated.is_empty());
    // the runs are the paper study's: only the study's claims matter here
    let results = results();
    let table = comparison_table(&mine, results).to_lowercase();
    let html = super::page::render(&mine, results, CPU_ENGINE, &[], &[], None, "").to_lowercase();
    let json = summary_json(&mine, results).to_string().to_lowercase();
    for text in [&table, &html, &json] {
        for banned in [
            "paper vs simulation",
            "calibrated to the paper",
            "paper's headline",
            ">calibration</span>",
        ] {
            assert!(
                !text.contains(banned),
                "{banned:?} in {}",
                &text[..text.len().min(400)]
            );
        }
    }
    assert!(table.contains("no [paper] figures to compare with"), "{table}");
    // a list of its own, without [paper], is marked without naming the paper
    let mut own = mine.clone();
    own.calibrated = vec!["actuator.mass_kg".into()];
    let table = comparison_table(&own, results);
    assert!(
        table.contains("Calibrated: 1 parameter") && !table.contains("paper's figures"),
        "{table}"
    );
    let html = super::page::render(&own, results, CPU_ENGINE, &[], &[], None, "");
    assert!(html.contains("fitted rather than measured") && !html.contains("paper&#39;s headline"));
    let _ = std::fs::remove_dir_all(dir);
}

/// A page's headings get ids (unique on the page, the existing ones kept), the table
/// of contents after the `<h1>` links each in order, and every table sits in exactly
/// one scroll container.
#[test]
fn a_document_has_a_table_of_contents_and_wrapped_tables() {
    let body = "<h1>T</h1>\n<section id=\"verdict\"><h2>Verdict</h2></section>\
                <h2 id=\"kept\">Kept &amp; sound</h2><table><tr><td>1</td></tr></table>\
                <h2>Same</h2><h2>Same</h2><div class=\"scroll\"><table class=\"x\"></table></div>";
    let html = super::html::document("a <title>", body);
    assert!(html.starts_with("<!DOCTYPE html>"), "{html}");
    assert!(html.contains("<title>a &lt;title&gt;</title>"));
    assert_eq!(html.matches("<style>").count(), 1);
    let ids = super::html::ids(&html);
    let mut unique = ids.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(ids.len(), unique.len(), "{ids:?}");
    for (id, text) in [
        ("verdict-2", "Verdict"),
        ("kept", "Kept &amp; sound"),
        ("same", "Same"),
        ("same-2", "Same"),
    ] {
        assert!(
            html.contains(&format!("<h2 id=\"{id}\">{text}</h2>")),
            "{id}: {html}"
        );
        assert!(
            html.contains(&format!("<li><a href=\"#{id}\">{text}</a></li>")),
            "{id}: {html}"
        );
    }
    let toc = html.find("<nav class=\"toc\"").unwrap();
    assert!(html.find("</h1>").unwrap() < toc && toc < html.find("<section").unwrap());
    assert_eq!(html.matches("<div class=\"scroll\"><table").count(), 2, "{html}");
    assert_eq!(html.matches("</table></div>").count(), 2, "{html}");
}

/// Heat maps colour on a log scale exactly when their values are positive and span
/// more than a decade; a fixed range (a probability's) stays linear.
#[test]
fn heat_maps_use_a_log_colour_scale_over_more_than_a_decade() {
    use super::chart::{colour_scale, colour_ticks, scale_position};
    let (lo, hi, log) = colour_scale([0.85, 3.0, 152.0, f64::NAN].into_iter(), None);
    assert_eq!((lo, hi, log), (0.85, 152.0, true));
    // the geometric middle is the middle of the bar
    let mid = (0.85f64 * 152.0).sqrt();
    assert!((scale_position(mid, lo, hi, log) - 0.5).abs() < 1e-12);
    assert!(
        !colour_scale([1.0, 10.0].into_iter(), None).2,
        "exactly a decade stays linear"
    );
    assert!(
        !colour_scale([0.0, 100.0].into_iter(), None).2,
        "a zero stays linear"
    );
    assert_eq!(
        colour_scale([0.01, 0.5].into_iter(), Some((0.0, 1.0))),
        (0.0, 1.0, false)
    );
    assert_eq!(
        colour_ticks(0.85, 152.0, true),
        vec![1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0]
    );
    assert_eq!(colour_ticks(0.0, 1.0, false), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
    let t = colour_ticks(1e-4, 10.0, true);
    assert!(t.len() <= 8 && t.contains(&1.0) && t.contains(&10.0), "{t:?}");
}
