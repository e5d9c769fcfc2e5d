//! Valid study files mutated at random — a value made NaN, infinite, huge, negative or
//! zero, of the wrong type, removed, or an unknown key added — and run through the
//! CLI. Each mutant must be refused with exit code 2 and a message naming the file and
//! the field, or be valid and run: never a panic, a hang, another exit code, a summary
//! that does not parse, or a file written outside the report directory. A study that
//! extends another is mutated as the merged, self-contained study.

use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const STUDIES: [&str; 5] = [
    "studies/paper.toml",
    "studies/robustness.toml",
    "studies/switching_gain.toml",
    "studies/chattering.toml",
    "studies/gain_margin.toml",
];

#[derive(Clone, Debug)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every leaf (a value that is not a table) of the document, as a path of steps.
fn leaves(v: &toml::Value, at: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, child) in t {
                at.push(Step::Key(k.clone()));
                leaves(child, at, out);
                at.pop();
            }
        }
        toml::Value::Array(a) if a.iter().any(|x| x.is_table()) => {
            for (i, child) in a.iter().enumerate() {
                at.push(Step::Index(i));
                leaves(child, at, out);
                at.pop();
            }
        }
        _ => out.push(at.clone()),
    }
}

fn at_mut<'a>(v: &'a mut toml::Value, path: &[Step]) -> &'a mut toml::Value {
    path.iter().fold(v, |node, s| match s {
        Step::Key(k) => node.get_mut(k.as_str()).unwrap(),
        Step::Index(i) => node.get_mut(*i).unwrap(),
    })
}

/// The mutations, by number.
const MUTATIONS: usize = 16;

/// Applies mutation `m` at `path`; returns the key the message must name.
fn mutate(doc: &mut toml::Value, path: &[Step], m: usize) -> String {
    let key = path
        .iter()
        .rev()
        .find_map(|s| match s {
            Step::Key(k) => Some(k.clone()),
            Step::Index(_) => None,
        })
        .unwrap();
    let (parent, last) = path.split_at(path.len() - 1);
    let value = match m {
        0 => toml::Value::Float(f64::NAN),
        1 => toml::Value::Float(f64::INFINITY),
        2 => toml::Value::Float(f64::NEG_INFINITY),
        3 => toml::Value::Float(1e308),
        4 => toml::Value::Float(-1e308),
        5 => toml::Value::Float(0.0),
        6 => toml::Value::Float(-1.0),
        7 => toml::Value::Integer(i64::MAX),
        8 => toml::Value::Integer(-1),
        9 => toml::Value::String("x".into()),
        10 => toml::Value::Boolean(true),
        11 => toml::Value::Array(Vec::new()),
        12 => toml::Value::Float(1e-300),
        13 => toml::Value::Float(1e7),
        14 => {
            // remove the key (or the array element's whole table)
            let p = at_mut(doc, parent);
            match &last[0] {
                Step::Key(k) => {
                    p.as_table_mut().unwrap().remove(k);
                }
                Step::Index(i) => {
                    p.as_array_mut().unwrap().remove(*i);
                }
            }
            return key;
        }
        _ => {
            let p = at_mut(doc, parent);
            if let Some(t) = p.as_table_mut() {
                t.insert("zz_unknown_key".into(), toml::Value::Float(1.0));
                return "zz_unknown_key".into();
            }
            toml::Value::Float(f64::NAN)
        }
    };
    *at_mut(doc, path) = value;
    key
}

fn run_with_timeout(mut c: Command, limit: Duration) -> Output {
    let mut child = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let started = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!(
                "hung for {limit:?}; stderr: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn check_refusal(o: &Output, file: &str, key: &str, what: &str) {
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{what}: exit code; stderr: {e}");
    assert!(!e.contains("panicked"), "{what}: {e}");
    assert!(e.contains(file), "{what}: the message names the file: {e}");
    // the mutated key itself, or the field whose check the mutation broke (a blend
    // longer than a shortened move), or the pose a changed path cannot reach
    let names_a_field =
        e.contains(key) || e.contains("field `") || e.contains("trajectory cannot be followed");
    assert!(
        names_a_field,
        "{what}: the message names the field `{key}` or the one it breaks: {e}"
    );
}

proptest! {
    // 48 cases in the test suite (about 10 s); PROPTEST_CASES=2000 for a longer search
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(48),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn a_mutated_study_is_refused_cleanly_or_runs(study in 0..STUDIES.len(), leaf in any::<prop::sample::Index>(), m in 0..MUTATIONS) {
        // the whole study, its `extends` chain merged: every leaf can be mutated
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join(STUDIES[study]);
        let mut doc = toml::Value::Table(hexrobust::study::inherit::load(&file).unwrap().doc);
        let mut all = Vec::new();
        leaves(&doc, &mut Vec::new(), &mut all);
        let path = all[leaf.index(all.len())].clone();
        let key = mutate(&mut doc, &path, m);
        let what = format!("{} with {path:?} mutated by {m}", STUDIES[study]);
        let dir: PathBuf = std::env::temp_dir().join(format!("hexrobust-mutant-{}-{study}-{m}-{}", std::process::id(), leaf.index(1 << 20)));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("study.toml"), toml::to_string(&doc).unwrap()).unwrap();
        let cli = || {
            let mut c = Command::new(env!("CARGO_BIN_EXE_hexrobust"));
            c.current_dir(&dir);
            c
        };
        let mut c = cli();
        c.args(["validate", "study.toml"]);
        let o = run_with_timeout(c, Duration::from_secs(60));
        if o.status.code() != Some(0) {
            check_refusal(&o, "study.toml", &key, &what);
        } else {
            let mut c = cli();
            c.args(["run", "study.toml", "--duration-s", "0.02", "--backend", "cpu", "--out", "out"]);
            if doc.get("montecarlo").is_some() {
                c.args(["--instances", "2"]);
            }
            let o = run_with_timeout(c, Duration::from_secs(120));
            let e = String::from_utf8_lossy(&o.stderr).into_owned();
            prop_assert!(!e.contains("panicked"), "{}: {}", what, e);
            match o.status.code() {
                Some(0) => {
                    let summary = std::fs::read(dir.join("out/summary.json")).unwrap();
                    let v: serde_json::Value = serde_json::from_slice(&summary).unwrap();
                    prop_assert!(v.is_object(), "{}", what);
                    prop_assert_eq!(entries(&dir), vec!["out".to_string(), "study.toml".to_string()], "{}", what);
                }
                Some(2) => prop_assert!(e.contains("study.toml") || e.contains("--duration-s"), "{}: {}", what, e),
                // a gate that fails (a switching-gain bound no counted run tested on a
                // path this short): the report is written whole and says so
                Some(3) => {
                    let summary = std::fs::read(dir.join("out/summary.json")).unwrap();
                    let v: serde_json::Value = serde_json::from_slice(&summary).unwrap();
                    prop_assert_eq!(&v["verdict"]["gate"]["passed"], &serde_json::Value::Bool(false), "{}", what);
                    prop_assert!(e.contains("gate"), "{}: {}", what, e);
                    prop_assert_eq!(entries(&dir), vec!["out".to_string(), "study.toml".to_string()], "{}", what);
                }
                other => prop_assert!(false, "{}: exit {:?}: {}", what, other, e),
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
