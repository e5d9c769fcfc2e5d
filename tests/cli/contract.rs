//! The data contract of the files a run writes (`src/analysis/columns.rs`,
//! `docs/data-dictionary.md`, `docs/schema/`), checked on the files of real runs of
//! every kind: each CSV read back for its header style, the absence of `NaN`, counts
//! that are integers, booleans that are `true`/`false` and numbers in their shortest
//! round-trip form (an f32 run's as f32); every column and every top-level JSON field
//! in the dictionary; every JSON file valid against its committed schema, and the
//! committed schemas the ones the types generate.

use super::{hexrobust, stderr, temp_dir};
use hexrobust::analysis::columns::{column_problem, UNITLESS_COLUMNS};
use hexrobust::report::schema;
use std::path::{Path, PathBuf};

fn run_ok(args: &[&str]) {
    let o = hexrobust(args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
}

/// How a CSV's number cells are written.
#[derive(Clone, Copy, PartialEq)]
enum Numbers {
    /// Every number the shortest round-trip text of an f64.
    F64,
    /// The kernel's values as f32, the set-points, the disturbance, the desired pose
    /// and the time as f64 (a trace of an f32 run).
    TraceF32,
}

/// The columns of a trace that are f64 in every run.
fn trace_f64_column(c: &str) -> bool {
    c == "t_s" || c.starts_with("l_d_") || c.starts_with("disturbance_") || c.starts_with("pose_d_")
}

fn is_boolean_column(c: &str) -> bool {
    c.starts_with("fails_")
        || (UNITLESS_COLUMNS.contains(&c)
            && !matches!(
                c,
                "instance"
                    | "point"
                    | "controller"
                    | "law"
                    | "switching"
                    | "role"
                    | "matrix"
                    | "band_kind"
                    | "axis1_gain"
                    | "axis2_gain"
            ))
}

/// Reads `path` and checks every rule of the contract; returns its header.
fn check_csv(path: &Path, numbers: Numbers, names_follow_the_rule: bool) -> Vec<String> {
    let what = path.display();
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{what}: {e}"));
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    if names_follow_the_rule {
        for c in &header {
            assert_eq!(column_problem(c), None, "{what}: column {c}");
        }
    }
    let mut rows = 0;
    let mut seen_bool = vec![false; header.len()];
    for rec in r.records() {
        let rec = rec.unwrap_or_else(|e| panic!("{what}: {e}"));
        rows += 1;
        assert_eq!(rec.len(), header.len(), "{what}: row {rows}");
        for (k, cell) in rec.iter().enumerate() {
            let c = header[k].as_str();
            let at = format!("{what}: row {rows}, column {c}: `{cell}`");
            let lower = cell.to_ascii_lowercase();
            assert!(
                !matches!(
                    lower.as_str(),
                    "nan" | "inf" | "-inf" | "+inf" | "infinity" | "-infinity"
                ),
                "{at}: a missing value is an empty field"
            );
            if cell.is_empty() {
                continue;
            }
            if c.ends_with("_count") || matches!(c, "instance" | "point" | "sensor.noise_realisation") {
                assert!(cell.parse::<u64>().is_ok(), "{at}: not an integer");
                continue;
            }
            if names_follow_the_rule && is_boolean_column(c) {
                assert!(cell == "true" || cell == "false", "{at}: not true/false");
                seen_bool[k] = true;
                continue;
            }
            let Ok(x) = cell.parse::<f64>() else {
                continue; // a label
            };
            if numbers == Numbers::TraceF32 && !trace_f64_column(c) {
                let f = cell.parse::<f32>().unwrap();
                assert_eq!(format!("{f:?}"), cell, "{at}: not the shortest text of an f32");
            } else {
                assert_eq!(format!("{x:?}"), cell, "{at}: not the shortest round-trip text");
            }
        }
    }
    assert!(rows > 0, "{what}: no rows");
    for (k, c) in header.iter().enumerate() {
        if names_follow_the_rule && is_boolean_column(c) && !seen_bool[k] {
            // a boolean column of a kind that may be empty throughout (no band check)
            assert!(
                matches!(c.as_str(), "reached" | "violated"),
                "{what}: boolean column {c} never set"
            );
        }
    }
    header
}

/// The dictionary's entries by section: the section's heading and the names (with
/// `<placeholder>` parts) in the first cell of its table rows.
fn dictionary() -> Vec<(String, Vec<String>)> {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/data-dictionary.md"))
        .expect("docs/data-dictionary.md");
    let mut out: Vec<(String, Vec<String>)> = Vec::new();
    for line in text.lines() {
        if let Some(h) = line.strip_prefix("## ") {
            out.push((h.trim().to_string(), Vec::new()));
        } else if let (Some(rest), Some(last)) = (line.strip_prefix("| `"), out.last_mut()) {
            let first = rest.split('|').next().unwrap_or("");
            for name in first.split('`').step_by(2) {
                let name = name.trim().trim_matches(|c| c == ',' || c == ' ');
                if !name.is_empty() {
                    last.1.push(name.to_string());
                }
            }
        }
    }
    out
}

/// Whether `name` is `pattern`, where each `<…>` of the pattern stands for one or more
/// characters.
fn matches_pattern(pattern: &str, name: &str) -> bool {
    let mut parts: Vec<&str> = Vec::new();
    let mut rest = pattern;
    while let Some(i) = rest.find('<') {
        parts.push(&rest[..i]);
        let j = rest[i..].find('>').map_or(rest.len(), |j| i + j + 1);
        rest = &rest[j..];
        parts.push("\0");
    }
    parts.push(rest);
    fn go(parts: &[&str], s: &str) -> bool {
        match parts.split_first() {
            None => s.is_empty(),
            Some((&"\0", tail)) => (1..=s.len()).any(|k| s.is_char_boundary(k) && go(tail, &s[k..])),
            Some((lit, tail)) => s.strip_prefix(lit).is_some_and(|r| go(tail, r)),
        }
    }
    go(&parts, name)
}

fn assert_in_dictionary(
    dict: &[(String, Vec<String>)],
    section: &str,
    extra: &[&str],
    names: &[String],
    file: &Path,
) {
    let entries: Vec<&String> = dict
        .iter()
        .filter(|(h, _)| h == section || extra.contains(&h.as_str()))
        .flat_map(|(_, e)| e)
        .collect();
    assert!(
        !entries.is_empty(),
        "docs/data-dictionary.md has no section `## {section}`"
    );
    for n in names {
        assert!(
            entries.iter().any(|p| matches_pattern(p, n)),
            "{}: `{n}` is not in docs/data-dictionary.md under `## {section}`",
            file.display()
        );
    }
}

const PROVENANCE: &str = "Provenance (every summary.json and sweep.json)";

fn check_json(dict: &[(String, Vec<String>)], section: &str, schema_file: &str, path: &Path) {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let keys: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    assert_in_dictionary(dict, section, &[PROVENANCE], &keys, path);
    assert_eq!(v["schema_version"], hexrobust::report::provenance::SCHEMA_VERSION);
    assert_eq!(v["tool_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(
        v["created_utc"], "2025-12-18T09:30:00Z",
        "SOURCE_DATE_EPOCH fixes the time"
    );
    let committed = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(schema::SCHEMA_DIR)
        .join(schema_file);
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&committed).unwrap()).unwrap();
    let errors = schema::validate(&s, &v);
    assert!(
        errors.is_empty(),
        "{} against {schema_file}: {} problems, the first:\n{}",
        path.display(),
        errors.len(),
        errors.iter().take(10).cloned().collect::<Vec<_>>().join("\n")
    );
}

/// A `summary.json` written by another test: its top-level fields in the dictionary's
/// `section`, its provenance, and valid against `schema_file`.
pub(super) fn check_summary(section: &str, schema_file: &str, path: &Path) {
    check_json(&dictionary(), section, schema_file, path);
}

/// Every kind of run, small, and every file it writes checked against the contract.
#[test]
fn every_file_a_run_writes_keeps_the_data_contract() {
    let dir = temp_dir("contract");
    let d = |name: &str| -> PathBuf { dir.join(name) };
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    let mc = ["--instances", "6", "--duration-s", "0.5", "--backend", "cpu"];
    let with = |base: &[&str], extra: &[&str]| -> Vec<String> {
        base.iter()
            .chain(mc.iter())
            .chain(extra)
            .map(|x| x.to_string())
            .collect()
    };
    let go = |v: Vec<String>| run_ok(&v.iter().map(String::as_str).collect::<Vec<_>>());
    go(with(
        &["run", "studies/robustness.toml"],
        &["--out", &s(&d("mc"))],
    ));
    go(with(
        &["run", "studies/robustness.toml"],
        &["--shard", "1/2", "--out", &s(&d("shard"))],
    ));
    let small = ["--instances", "2", "--duration-s", "0.3", "--backend", "cpu"];
    for study in ["switching_gain", "chattering", "gain_margin"] {
        let mut v = vec!["run".to_string(), format!("studies/{study}.toml")];
        v.extend(small.iter().map(|x| x.to_string()));
        v.extend(["--out".to_string(), s(&d(study))]);
        go(v);
    }
    let mut v: Vec<String> = ["run", "tests/fixtures/super_twisting_sweep.toml"]
        .map(String::from)
        .to_vec();
    v.extend(small.iter().map(|x| x.to_string()));
    v.extend(["--out".to_string(), s(&d("sweep"))]);
    go(v);
    run_ok(&[
        "sensitivity",
        "studies/robustness.toml",
        "--base-samples",
        "4",
        "--duration-s",
        "0.3",
        "--bootstrap",
        "20",
        "--backend",
        "cpu",
        "--out",
        &s(&d("sens")),
    ]);
    run_ok(&[
        "run",
        "studies/paper.toml",
        "--duration-s",
        "0.5",
        "--out",
        &s(&d("paper")),
    ]);
    run_ok(&[
        "run",
        "studies/paper.toml",
        "--instances",
        "4",
        "--duration-s",
        "0.3",
        "--backend",
        "cpu",
        "--out",
        &s(&d("population")),
    ]);
    run_ok(&[
        "trace",
        "studies/paper.toml",
        "--controller",
        "pi",
        "--duration-s",
        "0.3",
        "--out",
        &s(&d("trace-pi.csv")),
    ]);
    run_ok(&[
        "trace",
        "studies/robustness.toml",
        "--instance",
        "2",
        "--instances",
        "6",
        "--controller",
        "smc",
        "--duration-s",
        "0.5",
        "--out",
        &s(&d("trace-replay.csv")),
    ]);

    let dict = dictionary();
    let mc_csv = "instances.csv (Monte Carlo study, shard, merge)";
    let metrics = "Metrics (columns of both `instances.csv` files)";
    for (file, section, numbers) in [
        (d("mc/instances.csv"), mc_csv, Numbers::F64),
        (d("shard/instances.csv"), mc_csv, Numbers::F64),
        (d("sweep/point-000/instances.csv"), mc_csv, Numbers::F64),
        (
            d("switching_gain/points.csv"),
            "points.csv (gain study)",
            Numbers::F64,
        ),
        (
            d("chattering/points.csv"),
            "points.csv (gain study)",
            Numbers::F64,
        ),
        (
            d("gain_margin/points.csv"),
            "points.csv (gain study)",
            Numbers::F64,
        ),
        (
            d("switching_gain/instances.csv"),
            "instances.csv (gain study)",
            Numbers::F64,
        ),
        (
            d("chattering/instances.csv"),
            "instances.csv (gain study)",
            Numbers::F64,
        ),
        (
            d("gain_margin/instances.csv"),
            "instances.csv (gain study)",
            Numbers::F64,
        ),
        (d("sweep/sweep.csv"), "sweep.csv", Numbers::F64),
        (d("trace-pi.csv"), "trace CSV (hexrobust trace)", Numbers::F64),
        (
            d("trace-replay.csv"),
            "trace CSV (hexrobust trace)",
            Numbers::TraceF32,
        ),
    ] {
        let header = check_csv(&file, numbers, true);
        // both instances.csv have the metrics, the gain study's the Monte Carlo one's
        // sampled columns too
        assert_in_dictionary(&dict, section, &[mc_csv, metrics], &header, &file);
    }
    // design.csv keeps the layout `--design` reads (and SALib writes): its inputs are
    // named as in the study and its outputs `y:<controller>:<output>`; the cells follow
    // the contract
    let header = check_csv(&d("sens/design.csv"), Numbers::F64, false);
    assert_in_dictionary(
        &dict,
        "design.csv (sensitivity)",
        &[],
        &header,
        &d("sens/design.csv"),
    );

    // an f32 run's trace is not written with the 17 digits of widened f32 values
    let text = std::fs::read_to_string(d("trace-replay.csv")).unwrap();
    let longest = text
        .lines()
        .skip(1)
        .flat_map(|l| l.split(',').skip(7).take(6 * 4).map(str::len).collect::<Vec<_>>())
        .max()
        .unwrap();
    assert!(longest <= 15, "an f32 cell of {longest} characters");
    // a PI trace has no sliding variable: empty, not 0
    let text = std::fs::read_to_string(d("trace-pi.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let s1 = header.iter().position(|h| *h == "s_leg1_mm_s").unwrap();
    assert!(lines.all(|l| l.split(',').nth(s1) == Some("")));
    // neither has a PI row of instances.csv
    let mut r = csv::Reader::from_path(d("mc/instances.csv")).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    let (ctrl, sl) = (
        header.iter().position(|h| h == "controller").unwrap(),
        header.iter().position(|h| h == "sliding_rms_s_mm_s").unwrap(),
    );
    for rec in r.records() {
        let rec = rec.unwrap();
        assert_eq!(rec[sl].is_empty(), &rec[ctrl] == "pi", "{rec:?}");
    }

    for (file, section, schema_file) in [
        (
            d("mc/summary.json"),
            "summary.json (Monte Carlo study)",
            "summary.schema.json",
        ),
        (
            d("sweep/point-001/summary.json"),
            "summary.json (Monte Carlo study)",
            "summary.schema.json",
        ),
        (
            d("switching_gain/summary.json"),
            "summary.json (gain study)",
            "summary-gain-study.schema.json",
        ),
        (
            d("chattering/summary.json"),
            "summary.json (gain study)",
            "summary-gain-study.schema.json",
        ),
        (
            d("gain_margin/summary.json"),
            "summary.json (gain study)",
            "summary-gain-study.schema.json",
        ),
        (
            d("sens/summary.json"),
            "summary.json (sensitivity)",
            "summary-sensitivity.schema.json",
        ),
        (
            d("paper/summary.json"),
            "summary.json (paper report)",
            "summary-paper.schema.json",
        ),
        (
            d("population/summary.json"),
            "summary.json (population)",
            "summary-population.schema.json",
        ),
        (d("sweep/sweep.json"), "sweep.json", "sweep.schema.json"),
    ] {
        check_json(&dict, section, schema_file, &file);
    }
    // a merge of shards has the unsharded run's study hash
    let whole = super::read_json(&d("mc/summary.json"));
    let sweep_point = super::read_json(&d("sweep/point-000/summary.json"));
    assert_eq!(whole["study_sha256"].as_str().unwrap().len(), 64);
    assert_ne!(whole["study_sha256"], sweep_point["study_sha256"]);
    let _ = std::fs::remove_dir_all(dir);
}

/// The committed schemas are the ones the Rust types generate;
/// `HEXROBUST_WRITE_SCHEMA=1` rewrites them.
#[test]
fn committed_schemas_are_the_generated_ones() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(schema::SCHEMA_DIR);
    let write = std::env::var("HEXROBUST_WRITE_SCHEMA").as_deref() == Ok("1");
    for f in schema::all() {
        let text = schema::to_text(&f.schema);
        let path = dir.join(f.file);
        if write {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, &text).unwrap();
            continue;
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == text,
            "{} differs from the schema the types generate ({}); if the change is meant, rerun with HEXROBUST_WRITE_SCHEMA=1, bump provenance::SCHEMA_VERSION by its rule and commit",
            path.display(),
            f.describes
        );
    }
}

#[test]
fn dictionary_patterns_match_as_documented() {
    assert!(matches_pattern("fails_<spec>", "fails_out_of_focus"));
    assert!(matches_pattern("<stem>_leg<n>_<unit>", "actuator_mass_leg1_kg"));
    assert!(!matches_pattern("fails_<spec>", "fails_"));
    assert!(!matches_pattern("diverged", "diverged_count"));
}
