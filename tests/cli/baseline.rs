//! The recorded numbers of the paper, robustness and gain studies (small runs), kept
//! in `tests/baseline/`: a change to the code's structure must leave every value in
//! `summary.json` as it was. Only what a run's timing and machine change (seconds,
//! the engine's thread count) is left out of the comparison.
//!
//! `HEXROBUST_WRITE_BASELINE=1 cargo test --test cli baseline` records them anew, for a
//! change that is meant to alter the numbers (say so in its commit).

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

/// Keys whose values depend on the machine or the clock, not on the model.
const VOLATILE: [&str; 5] = [
    "run",
    "seconds",
    "engine",
    "backends",
    "figures_time_series_engine",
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
        let mut got = strip(read_json(&out.join("summary.json")));
        if name == "robustness" {
            got = as_recorded_pi_smc(got);
        }
        let recorded = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/baseline/{name}.json"));
        if write {
            std::fs::write(&recorded, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
            continue;
        }
        let want = read_json(&recorded);
        assert!(
            got == want,
            "{name}: summary.json differs from {} (first difference at {})",
            recorded.display(),
            first_difference(&want, &got, String::new()).unwrap_or_default()
        );
    }
    let _ = std::fs::remove_dir_all(&base);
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
