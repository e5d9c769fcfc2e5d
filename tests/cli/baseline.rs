//! The recorded numbers of the paper, robustness and gain studies (small runs), kept
//! in `tests/baseline/`: a change to the code's structure must leave every value in
//! `summary.json` as it was. Only what a run's timing and machine change (seconds,
//! the engine's thread count) is left out of the comparison.
//!
//! `HEXROBUST_WRITE_BASELINE=1 cargo test --test cli baseline` records them anew, for a
//! change that is meant to alter the numbers (say so in its commit).
//!
//! The gain studies have since grown: they name their controllers, run the study's
//! other controllers as reference points, and the chattering and gain-margin studies
//! run a super-twisting controller. [`split`] takes a summary apart into the part
//! the recorded file holds — in its layout, every value as it comes out — and what was
//! added; the first is compared with `tests/baseline/<name>.json`, the second with
//! `tests/baseline/<name>_added.json` (recorded the same way). The verdict's keys
//! (`verdict` in every summary; a switching-gain study's tallies under it were there
//! before) are compared with `tests/baseline/<name>_verdict.json`.

use super::{hexrobust, read_json, stderr, temp_dir};
use std::path::Path;

/// Each recorded run: its name and its arguments after `run`.
const RUNS: [(&str, &[&str]); 5] = [
    ("paper", &["studies/paper.toml"]),
    (
        "robustness",
        &[
            "studies/robustness.toml",
            "--instances",
            "32",
            "--duration-s",
            "1",
        ],
    ),
    (
        "switching_gain",
        &[
            "studies/switching_gain.toml",
            "--instances",
            "4",
            "--duration-s",
            "1",
        ],
    ),
    (
        "chattering",
        &["studies/chattering.toml", "--instances", "4", "--duration-s", "1"],
    ),
    (
        "gain_margin",
        &[
            "studies/gain_margin.toml",
            "--instances",
            "4",
            "--duration-s",
            "1",
        ],
    ),
];

/// Keys whose values depend on the machine or the clock, not on the model, and the
/// provenance every summary opens with (the contract test checks it).
const VOLATILE: [&str; 9] = [
    "run",
    "seconds",
    "engine",
    "backends",
    "figures_time_series_engine",
    "schema_version",
    "tool_version",
    "study_sha256",
    "created_utc",
];

fn strip(mut v: serde_json::Value) -> serde_json::Value {
    if let Some(m) = v.as_object_mut() {
        for k in VOLATILE {
            m.remove(k);
        }
    }
    v
}

/// A Monte Carlo `summary.json` in the layout the robustness baseline was recorded in,
/// when the study had exactly the controllers `pi` and `smc`. Only keys move; no value
/// is touched:
///
/// - `controllers[i]` (a list in study order, each with its `name`) becomes
///   `controllers.<name>`, without the entry's `name` and `law`;
/// - each entry's `worst_instance` becomes `worst_instance.<name>`;
/// - the comparison with `a = "pi"`, `b = "smc"` gives `paired_difference_smc_minus_pi`
///   (its `paired_difference_b_minus_a`) and `smc_win_rate` (its `b_win_rate`), and
///   `comparisons` must hold that one comparison only.
fn as_recorded_pi_smc(mut v: serde_json::Value) -> serde_json::Value {
    use serde_json::{Map, Value};
    let m = v.as_object_mut().expect("summary.json is an object");
    let list = m.remove("controllers").expect("controllers");
    let mut controllers = Map::new();
    let mut worst = Map::new();
    for mut c in list.as_array().expect("controllers is a list").clone() {
        let c = c.as_object_mut().unwrap();
        let name = c.remove("name").unwrap().as_str().unwrap().to_string();
        assert_eq!(
            c.remove("law").unwrap(),
            Value::String(name.clone()),
            "{name}'s law"
        );
        worst.insert(name.clone(), c.remove("worst_instance").unwrap());
        controllers.insert(name, Value::Object(c.clone()));
    }
    assert_eq!(
        controllers.keys().collect::<Vec<_>>(),
        ["pi", "smc"],
        "the recorded study's controllers"
    );
    let comparisons = m.remove("comparisons").expect("comparisons");
    let [cmp] = comparisons.as_array().unwrap().as_slice() else {
        panic!("one comparison expected: {comparisons}");
    };
    assert_eq!((&cmp["a"], &cmp["b"]), (&Value::from("pi"), &Value::from("smc")));
    m.insert(
        "paired_difference_smc_minus_pi".into(),
        cmp["paired_difference_b_minus_a"].clone(),
    );
    m.insert("smc_win_rate".into(), cmp["b_win_rate"].clone());
    m.insert("controllers".into(), Value::Object(controllers));
    m.insert("worst_instance".into(), Value::Object(worst));
    v
}

#[test]
fn the_recorded_summaries_are_unchanged() {
    let base = temp_dir("baseline");
    let write = std::env::var("HEXROBUST_WRITE_BASELINE").as_deref() == Ok("1");
    for (name, args) in RUNS {
        let out = base.join(name);
        let mut a = vec!["run"];
        a.extend_from_slice(args);
        a.extend(["--backend", "cpu", "--out", out.to_str().unwrap()]);
        let o = hexrobust(&a);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let mut summary = strip(read_json(&out.join("summary.json")));
        if name == "robustness" {
            summary = as_recorded_pi_smc(summary);
        }
        let (summary, verdict) = take_verdict(summary);
        let (got, added) = split(name, summary);
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/baseline");
        let mut files = vec![(dir.join(format!("{name}.json")), got)];
        files.extend(added.map(|a| (dir.join(format!("{name}_added.json")), a)));
        files.push((dir.join(format!("{name}_verdict.json")), verdict));
        for (recorded, got) in files {
            if write {
                std::fs::write(&recorded, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
                continue;
            }
            let mut want = read_json(&recorded);
            let mut got = got;
            if name == "gain_margin" && !recorded.ends_with(format!("{name}_added.json")) {
                // recorded with the SMC's points first, now in the study's order
                // (PI, SMC): the same points, each controller's in its order
                by_controller(&mut want);
                by_controller(&mut got);
            }
            assert!(
                got == want,
                "{name}: summary.json differs from {} (first difference at {})",
                recorded.display(),
                first_difference(&want, &got, String::new()).unwrap_or_default()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&base);
}

/// The keys the summaries' `verdict` has gained (the failure specs against their
/// limits, the win rates, the switching-gain and calibration answers, the gate),
/// taken out to be compared with `tests/baseline/<name>_verdict.json`; what the
/// recorded summary had under `verdict` (a switching-gain study's tallies) stays.
fn take_verdict(mut v: serde_json::Value) -> (serde_json::Value, serde_json::Value) {
    use serde_json::{Map, Value};
    let obj = v.as_object_mut().expect("summary.json is an object");
    let mut taken = Map::new();
    if let Some(Value::Object(mut verdict)) = obj.remove("verdict") {
        for k in ["specs", "win_rates", "switching_gain", "calibration", "gate"] {
            if let Some(x) = verdict.remove(k) {
                taken.insert(k.into(), x);
            }
        }
        if !verdict.is_empty() {
            obj.insert("verdict".into(), Value::Object(verdict));
        }
    }
    (v, Value::Object(taken))
}

/// A gain study's summary as `tests/baseline/<name>.json` recorded it, and what has
/// been added since (`None` for the other studies, which are compared whole):
///
/// - points of a super-twisting controller and the reference points (`references`)
///   go to the added part, and `instances` counts the runs of the recorded points only;
/// - the keys points have gained (`law`; in a chattering study `pareto` and
///   `pareto_within_controller`) are dropped, and a chattering study's recorded
///   `pareto_front` — the front over the SMC's points, the only ones it had — is the
///   recorded points' `pareto_within_controller` flags;
/// - a gain-margin point's `scales` (of its `axes`) become `lambda_p_scale` and
///   `lambda_i_scale` (SMC) or `p_scale` and `i_scale` (PI), and each controller's
///   `gain_tolerance_ranges` `{along: [a, b], both}` become the recorded
///   `gain_margins` `{<axis a>_scale, <axis b>_scale, both}`, their edges' intervals
///   (and the study's `edge_confidence`) going to the added part;
/// - the paper and robustness studies' `classical_margins` go to the added part;
/// - the settings' new keys (`controller`, `references`, `super_twisting`,
///   `controllers`) and the super-twisting controller's `paper_gains` go to the added
///   part.
fn split(name: &str, mut v: serde_json::Value) -> (serde_json::Value, Option<serde_json::Value>) {
    use serde_json::{json, Map, Value};
    if matches!(name, "paper" | "robustness") {
        let margins = v.as_object_mut().unwrap().remove("classical_margins");
        return (v, margins.map(|m| json!({ "classical_margins": m })));
    }
    if !matches!(name, "switching_gain" | "chattering" | "gain_margin") {
        return (v, None);
    }
    let mut added = Map::new();
    let obj = v.as_object_mut().unwrap();
    let stw = |p: &Value| p["law"] == "super_twisting";
    // the settings
    let settings = obj["settings"].as_object_mut().unwrap();
    let mut new_settings = Map::new();
    for k in ["controller", "references", "super_twisting", "controllers"] {
        if let Some(x) = settings.remove(k) {
            new_settings.insert(k.into(), x);
        }
    }
    added.insert("settings".into(), Value::Object(new_settings));
    // the points
    let points = obj.remove("points").unwrap();
    let (mut old, new): (Vec<Value>, Vec<Value>) =
        points.as_array().unwrap().iter().cloned().partition(|p| !stw(p));
    let references = obj.remove("references").unwrap_or(json!([]));
    let extra_runs = (new.len() + references.as_array().unwrap().len()) as u64;
    let per_point = obj["instances_per_point"].as_u64().unwrap();
    let instances = obj["instances"].as_u64().unwrap();
    obj.insert("instances".into(), json!(instances - per_point * extra_runs));
    if name == "chattering" {
        let front: Vec<usize> = (0..old.len())
            .filter(|&i| old[i]["pareto_within_controller"] == true)
            .collect();
        added.insert("pareto_front".into(), obj["pareto_front"].take());
        obj.insert("pareto_front".into(), json!(front));
    }
    for p in &mut old {
        let m = p.as_object_mut().unwrap();
        for k in ["law", "pareto", "pareto_within_controller"] {
            m.remove(k);
        }
        if let (Some(axes), Some(scales)) = (m.remove("axes"), m.remove("scales")) {
            for i in 0..2 {
                m.insert(legacy_axis(&axes[i]), scales[i].clone());
            }
        }
    }
    obj.insert("points".into(), Value::Array(old));
    added.insert("points".into(), Value::Array(new));
    added.insert("references".into(), references);
    // the study's controllers' gains
    if let Some(Value::Object(gains)) = obj.get_mut("paper_gains") {
        let names: Vec<String> = gains
            .iter()
            .filter(|(_, g)| stw(g))
            .map(|(k, _)| k.clone())
            .collect();
        let moved: Map<String, Value> = names
            .iter()
            .map(|k| (k.clone(), gains.remove(k).unwrap()))
            .collect();
        added.insert("paper_gains".into(), Value::Object(moved));
    }
    // the gain tolerance ranges, recorded as `gain_margins` without their edges'
    // intervals
    if let Some(Value::Object(mut ranges)) = obj.remove("gain_tolerance_ranges") {
        let names: Vec<String> = ranges
            .iter()
            .filter(|(_, m)| stw(m))
            .map(|(k, _)| k.clone())
            .collect();
        let moved: Map<String, Value> = names
            .iter()
            .map(|k| (k.clone(), ranges.remove(k).unwrap()))
            .collect();
        added.insert("gain_tolerance_ranges".into(), Value::Object(moved));
        let mut intervals = Map::new();
        for (c, m) in ranges.iter_mut() {
            let mut of = Map::new();
            for (key, path) in [("along_1", Some(0)), ("along_2", Some(1)), ("both", None)] {
                let range = match path {
                    Some(i) => &mut m["along"][i],
                    None => &mut m["both"],
                };
                let r = range.as_object_mut().unwrap();
                let e: Map<String, Value> = ["down_to_interval", "up_to_interval"]
                    .iter()
                    .filter_map(|k| r.remove(*k).map(|x| (k.to_string(), x)))
                    .collect();
                of.insert(key.into(), Value::Object(e));
            }
            intervals.insert(c.clone(), Value::Object(of));
            let axes = m["axes"].clone();
            *m = json!({
                legacy_axis(&axes[0]): m["along"][0].clone(),
                legacy_axis(&axes[1]): m["along"][1].clone(),
                "both": m["both"].clone(),
            });
        }
        added.insert("edge_intervals".into(), Value::Object(intervals));
        obj.insert("gain_margins".into(), Value::Object(ranges));
    }
    if let Some(c) = obj.remove("edge_confidence") {
        added.insert("edge_confidence".into(), c);
    }
    (v, Some(Value::Object(added)))
}

/// What a recorded gain-margin point called the scale of gain `axis`.
fn legacy_axis(axis: &serde_json::Value) -> String {
    match axis.as_str().unwrap() {
        "lambda_p_per_s" => "lambda_p_scale",
        "lambda_i_per_s2" => "lambda_i_scale",
        "p_per_mm" => "p_scale",
        "i_per_mm_s" => "i_scale",
        other => panic!("no recorded name for the axis {other}"),
    }
    .into()
}

/// Orders a summary's points by controller, each controller's in its order.
fn by_controller(v: &mut serde_json::Value) {
    if let Some(points) = v["points"].as_array_mut() {
        points.sort_by(|a, b| a["controller"].as_str().cmp(&b["controller"].as_str()));
    }
}

/// The path of the first value that differs, with both values.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: String) -> Option<String> {
    use serde_json::Value::{Array, Object};
    match (a, b) {
        (Object(x), Object(y)) => {
            x.keys()
                .chain(y.keys().filter(|k| !x.contains_key(*k)))
                .find_map(|k| match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => first_difference(u, v, format!("{at}.{k}")),
                    (u, v) => Some(format!("{at}.{k}: {u:?} vs {v:?}")),
                })
        }
        (Array(x), Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (u, v))| first_difference(u, v, format!("{at}[{i}]"))),
        _ if a == b => None,
        _ => Some(format!("{at}: recorded {a} vs now {b}")),
    }
}
