//! The verdict and the gate through the real CLI (`studies/gate.toml`,
//! `studies/gate_pass.toml`), and `trace --instance` against a real run's
//! `instances.csv`.

use super::{hexrobust, read_json, stderr, stdout, temp_dir};
use std::collections::HashMap;
use std::path::Path;

/// `instances.csv` as rows of column → text, in file order.
fn csv_rows(path: &Path) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

const RUN: [&str; 6] = ["--instances", "24", "--duration-s", "1.5", "--backend", "cpu"];

/// A gated spec that fails makes `run` exit with 3 after the whole report is written,
/// naming the spec; the verdict in summary.json, on the page and on the terminal agrees
/// with the counts in instances.csv and the closed form of the zero-failure bound.
#[test]
fn a_failing_gate_exits_3_after_the_whole_report_and_a_passing_one_exits_0() {
    let out = temp_dir("gate");
    let mut args = vec!["run", "studies/gate.toml"];
    args.extend(RUN);
    args.extend(["--out", out.to_str().unwrap()]);
    let o = hexrobust(&args);
    assert_eq!(
        o.status.code(),
        Some(3),
        "stdout: {}\nstderr: {}",
        stdout(&o),
        stderr(&o)
    );
    let err = stderr(&o);
    // after any range notices of the study's values
    let err: String = err
        .lines()
        .filter(|l| !l.starts_with("range notice:"))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(err.starts_with("gate failed (the report is written):"), "{err}");
    assert!(
        err.contains("spec \"leg error over 0.2 mm\" under SMC: 24 failures of 24")
            && err.contains("allowed 5.00 % (exceeded)"),
        "{err}"
    );
    assert!(
        !err.contains("power over 40 W"),
        "the passing spec is not named: {err}"
    );
    for f in [
        "instances.csv",
        "summary.json",
        "report.html",
        "figures/bands.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing after a failed gate");
    }
    let text = stdout(&o);
    assert!(text.contains("Verdict\n"), "{text}");
    assert!(
        text.contains("exceeded (GATE FAILS)") && text.contains("met (gate passes)"),
        "{text}"
    );
    assert!(text.contains("gate: 1 of 2 gated rows fail"), "{text}");

    // summary.json against instances.csv
    let s = read_json(&out.join("summary.json"));
    let v = &s["verdict"];
    assert_eq!(v["gate"]["gated"], 2);
    assert_eq!(v["gate"]["failed"], 1);
    assert_eq!(v["gate"]["passed"], false);
    let rows = csv_rows(&out.join("instances.csv"));
    assert_eq!(rows.len(), 24);
    let specs = v["specs"].as_array().unwrap();
    for (spec, column, status) in [
        ("leg error over 0.2 mm", "fails_leg_error_over_0_2_mm", "exceeded"),
        ("power over 40 W", "fails_power_over_40_w", "met"),
    ] {
        let row = specs.iter().find(|r| r["spec"] == spec).unwrap();
        let k = rows.iter().filter(|r| r[column] == "true").count() as u64;
        assert_eq!(row["failures"], k, "{spec}");
        assert_eq!(row["instances"], 24, "{spec}");
        assert_eq!(row["controller"], "smc");
        assert_eq!(row["status"], status, "{spec}");
        assert_eq!(row["gate"], true);
        if k == 0 {
            // 1 − 0.025^(1/24) = 0.14247…, within the 20 % allowed
            let hi = row["ci95"][1].as_f64().unwrap();
            let want = 1.0 - 0.025f64.powf(1.0 / 24.0);
            assert!((hi - want).abs() < 1e-12, "{spec}: upper bound {hi} vs {want}");
            assert!(hi <= row["max_probability"].as_f64().unwrap());
        }
    }
    // the page opens with the verdict; the implementation notes are at its end
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let at = |needle: &str| {
        html.find(needle)
            .unwrap_or_else(|| panic!("{needle} not on the page"))
    };
    assert!(at("<section id=\"verdict\"") < at("<h2 id=\"uncertain\">"));
    assert!(at("FAILED") < at("<h2 id=\"uncertain\">"));
    assert!(at("<h2 id=\"implementation\">") > at("<h2 id=\"parameters\">"));
    assert!(at("id=\"run\"") > at("<h2 id=\"implementation\">"));
    for fig in ["spec1_worst_smc", "spec2_worst_smc", "bands"] {
        assert!(html.contains(&format!("<figure id=\"fig-{fig}\">")), "{fig}");
        assert!(out.join(format!("figures/{fig}.svg")).is_file(), "{fig}.svg");
    }
    let _ = std::fs::remove_dir_all(&out);

    let out = temp_dir("gate-pass");
    let mut args = vec!["run", "studies/gate_pass.toml"];
    args.extend(RUN);
    args.extend(["--out", out.to_str().unwrap()]);
    let o = hexrobust(&args);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("gate: 0 of 1 gated rows fail (passed)"),
        "{}",
        stdout(&o)
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["verdict"]["gate"]["passed"], true);
    let _ = std::fs::remove_dir_all(&out);
}

/// `trace --instance K` replays instance K as the batch ran it: its sampled values and
/// every metric it prints are the instances.csv row's, as text (both are shortest
/// round-trip renderings of the same f64, so equal text is equal bits), and the trace
/// has one row per control step of the run.
#[test]
fn trace_instance_replays_the_row_of_instances_csv_bit_for_bit() {
    let out = temp_dir("replay");
    let mut args = vec!["run", "studies/robustness.toml"];
    args.extend([
        "--instances",
        "12",
        "--duration-s",
        "1.5",
        "--backend",
        "cpu",
        "--out",
    ]);
    args.push(out.to_str().unwrap());
    let o = hexrobust(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = csv_rows(&out.join("instances.csv"));
    let csv = out.with_extension("csv");
    for (k, controller) in [(0, "pi"), (7, "smc"), (11, "pi")] {
        let o = hexrobust(&[
            "trace",
            "studies/robustness.toml",
            "--instance",
            &k.to_string(),
            "--instances",
            "12",
            "--duration-s",
            "1.5",
            "--controller",
            controller,
            "--out",
            csv.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = stdout(&o);
        let row = rows
            .iter()
            .find(|r| r["instance"] == k.to_string() && r["controller"] == controller)
            .unwrap();
        let mut compared = 0;
        for line in text.lines() {
            let Some(rest) = line
                .strip_prefix("metric ")
                .or_else(|| line.strip_prefix("sampled "))
            else {
                continue;
            };
            let (name, value) = rest.split_once(" = ").unwrap();
            assert_eq!(
                row[name], value,
                "instance {k} under {controller}: {name}: instances.csv {} vs replayed {value}",
                row[name]
            );
            compared += 1;
        }
        assert!(compared > 40, "{compared} values compared: {text}");
        assert!(
            text.contains(&format!("diverged = {}", row["diverged"] == "true")),
            "{text}"
        );
        let trace = std::fs::read_to_string(&csv).unwrap();
        assert_eq!(trace.lines().count(), 1 + 1501, "header and 1.5 s at 1 kHz");
    }
    // a point is refused where there is none, and an instance past the run's end
    let o = hexrobust(&[
        "trace",
        "studies/robustness.toml",
        "--instance",
        "12",
        "--instances",
        "12",
        "--controller",
        "pi",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--instance 12: the run has instances 0 to 11"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(&csv);
}
