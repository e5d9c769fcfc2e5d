//! Study inheritance: a study file may start from another and give only what differs.
//!
//! ```toml
//! extends = "paper.toml"      # relative to this file's own directory
//! unset = ["paper"]           # optional: parent keys this study does not have
//!
//! [study]
//! name = "robustness"         # replaces the parent's name; the rest of [study] stays
//! ```
//!
//! The rules, in the order they are applied:
//!
//! 1. **The parent is loaded first**, from `extends` (a string: a path relative to the
//!    directory of the file that names it, or an absolute path). A parent may extend
//!    another; a chain holds at most [`MAX_CHAIN`] files, and a file may not appear in
//!    its own chain (`a.toml extends b.toml extends a.toml` is refused, naming the chain).
//! 2. **`unset`** (optional, only beside `extends`): dotted names (`"paper"`,
//!    `"uncertainty.sensor"`) of keys or tables of the parent that are removed before
//!    the merge. Each must be in the parent, so a typo cannot pass silently. A segment
//!    cannot contain a dot itself (to drop one `[sweep]` axis, unset `sweep` and give
//!    the axes kept).
//! 3. **The child is merged over the parent key by key**: a table in the child merges
//!    into the parent's table of the same name, recursively (an inline table such as
//!    `mass_kg = { percent = 15 }` is a table too: its keys merge into the parent's, so
//!    to replace a distribution of another kind, unset it first); any other value — a
//!    number, a string, a boolean, an array, an array of tables such as
//!    `[[montecarlo.spec]]` — replaces the parent's whole value.
//! 4. **`extends` and `unset` are removed**: the merged study has neither, so
//!    `Study::to_toml` (what a shard stores) is a self-contained study.
//! 5. Then, as for any study, `--set` overrides apply to the merged study (a key may be
//!    one the child inherited), and the merged study is parsed (unknown keys and wrong
//!    types rejected) and validated.
//!
//! Errors name the file where the problem is: a missing or unreadable parent names the
//! file that extends it, the `extends` value and the path it resolved to; a syntax error
//! in a parent names the parent. Parsing and validation errors of the merged study name
//! the study that was loaded (the child) and the field, as for any study; a validation
//! error whose value the child inherited says which file gave it. The study's `source`
//! stays the child's path.
//!
//! # The paper's claims
//!
//! `[paper]` (the paper's figures, which the report compares with) and
//! `study.calibrated` (the values fitted to those figures) are claims about one
//! experiment: the platform, path and controllers of the file that states `[paper]`.
//! They carry to a study that extends that file, or to a run with `--set`, only while
//! the experiment is unchanged: every value of [`EXPERIMENT_SECTIONS`] as that file
//! (with its own parents) gives it, the file's controllers included (adding a controller
//! or leaving one out is allowed: neither changes the controllers that stay). A study that changes any
//! of them — a heavier actuator, its own geometry or path, another gain — has no
//! `[paper]`: its report has no paper comparison and its terminal table says it has no
//! paper figures. It keeps `study.calibrated` only where it gives the list itself (or
//! by `--set`); the list it would inherit from the file of `[paper]` or above is
//! dropped with it. A study that means to compare its changed experiment with the
//! paper states `[paper]` in its own text. [`Resolved::carry_claims`] applies the rule,
//! and the CLI prints why it dropped the claims.

use super::StudyError;
use std::path::{Path, PathBuf};
use toml::{Table, Value};

/// The most files in one chain (the study itself and its ancestors).
pub const MAX_CHAIN: usize = 16;

/// A study document with its `extends` chain resolved.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// The merged study, without `extends` and `unset`.
    pub doc: Table,
    /// The chain, the study itself first: each file's path (as resolved) and its own
    /// table, without `extends` and `unset`.
    chain: Vec<(PathBuf, Table)>,
    /// The merged study as each file of the chain gives it (with its ancestors), in the
    /// chain's order: `merged[0]` is `doc`.
    merged: Vec<Table>,
}

impl Resolved {
    /// Whether the study extends another.
    pub fn extends(&self) -> bool {
        self.chain.len() > 1
    }

    /// The files of the chain, the study itself first.
    pub fn files(&self) -> impl Iterator<Item = &Path> {
        self.chain.iter().map(|(p, _)| p.as_path())
    }

    /// The ancestor whose own text gives `field` (a dotted path as validation names it,
    /// e.g. `actuator.mass_kg`, `montecarlo.spec[0].below`,
    /// `sweep."controllers.smc.eta".steps`); `None` if the study itself gives it.
    pub fn inherited_from(&self, field: &str) -> Option<&Path> {
        let segments = field_segments(field);
        let i = self.chain.iter().position(|(_, own)| gives(own, &segments))?;
        (i > 0).then(|| self.chain[i].0.as_path())
    }

    /// The file of the chain whose own text gives `field` (the study itself included),
    /// if any does.
    pub fn given_by(&self, field: &str) -> Option<&Path> {
        let segments = field_segments(field);
        self.chain
            .iter()
            .find(|(_, own)| gives(own, &segments))
            .map(|(p, _)| p.as_path())
    }

    /// Applies the rule of [the paper's claims](self#the-papers-claims) to `doc` (the
    /// merged study after `--set` of the keys `set`): drops `[paper]` and an inherited
    /// `study.calibrated` when the experiment is not the one the file that states
    /// `[paper]` gives. Returns why, when it drops them.
    pub fn carry_claims(&self, doc: &mut Table, set: &[&str]) -> Option<String> {
        let owner = self.chain.iter().position(|(_, own)| own.contains_key("paper"))?;
        let changed = experiment_changes(&self.merged[owner], doc);
        if changed.is_empty() {
            return None;
        }
        doc.remove("paper");
        let calibrated_set = set.iter().any(|k| *k == "study.calibrated" || *k == "study");
        let calibrated_at = self
            .chain
            .iter()
            .position(|(_, own)| gives(own, &["study".into(), "calibrated".into()]));
        let drops_calibrated = !calibrated_set && calibrated_at.is_some_and(|i| i >= owner);
        if drops_calibrated {
            if let Some(Value::Table(study)) = doc.get_mut("study") {
                study.remove("calibrated");
            }
        }
        let shown: Vec<&str> = changed.iter().take(3).map(String::as_str).collect();
        let more = if changed.len() > shown.len() {
            format!(" and {} more", changed.len() - shown.len())
        } else {
            String::new()
        };
        let what = if drops_calibrated {
            "[paper] and study.calibrated"
        } else {
            "[paper]"
        };
        let how = if owner == 0 {
            "--set changes".to_string()
        } else {
            format!("{} changes", self.chain[0].0.display())
        };
        Some(format!(
            "{} states {what} for its own platform, path and controllers; {how} {}{more}, so this run is not compared with the paper{}{}",
            self.chain[owner].0.display(),
            shown.join(", "),
            if drops_calibrated { " and marks no calibration" } else { "" },
            if owner == 0 {
                String::new()
            } else {
                format!(" (state [paper] in {} itself to compare anyway)", self.chain[0].0.display())
            },
        ))
    }
}

/// The sections that make up the experiment the paper's figures come from: the
/// platform, its actuators, the path, the controllers and the figures' definition.
/// `[study]`, `[montecarlo]`, `[uncertainty]`, `[sweep]` and the gain-study sections
/// say what is done with the experiment, not what it is.
pub const EXPERIMENT_SECTIONS: [&str; 10] = [
    "geometry",
    "actuator",
    "payload",
    "disturbance",
    "friction",
    "sensor",
    "simulation",
    "trajectory",
    "controllers",
    "focus",
];

/// The dotted keys of the experiment where `doc` differs from `reference`: any value
/// changed, added or removed, except that `doc` may add controllers or leave some out
/// (the controllers it keeps must be as the reference gives them).
fn experiment_changes(reference: &Table, doc: &Table) -> Vec<String> {
    fn diff(a: Option<&Value>, b: Option<&Value>, path: &str, out: &mut Vec<String>) {
        match (a, b) {
            (Some(Value::Table(x)), Some(Value::Table(y))) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    diff(x.get(k), y.get(k), &format!("{path}.{k}"), out);
                }
            }
            (x, y) if x == y => {}
            // `5` and `5.0` are the same value
            (Some(Value::Integer(i)), Some(Value::Float(f)))
            | (Some(Value::Float(f)), Some(Value::Integer(i)))
                if *i as f64 == *f => {}
            _ => out.push(path.to_string()),
        }
    }
    let mut out = Vec::new();
    for section in EXPERIMENT_SECTIONS {
        let (a, b) = (reference.get(section), doc.get(section));
        if section == "controllers" {
            if let (Some(Value::Table(x)), Some(Value::Table(y))) = (a, b) {
                for (name, c) in x {
                    if let Some(d) = y.get(name) {
                        diff(Some(c), Some(d), &format!("controllers.{name}"), &mut out);
                    }
                }
                continue;
            }
        }
        diff(a, b, section, &mut out);
    }
    out
}

/// Reads the study file at `path` and resolves its chain.
pub fn load(path: &Path) -> Result<Resolved, StudyError> {
    let text = read(path)?;
    resolve(&text, path)
}

/// Resolves the chain of study text `text`; `path` is the file it was read from (its
/// directory is where `extends` is looked up; a bare file name means the current
/// directory).
pub fn resolve(text: &str, path: &Path) -> Result<Resolved, StudyError> {
    let mut chain: Vec<(PathBuf, Table, Vec<String>)> = Vec::new();
    // canonical paths of the files read so far, for cycles
    let mut seen: Vec<PathBuf> = Vec::new();
    let mut current = path.to_path_buf();
    let mut table = parse_table(text, &current)?;
    loop {
        seen.push(std::fs::canonicalize(&current).unwrap_or_else(|_| current.clone()));
        let err = |message: String| StudyError::Extends {
            path: current.clone(),
            message,
        };
        let extends = table.remove("extends");
        let unset = match table.remove("unset") {
            None => Vec::new(),
            Some(_) if extends.is_none() => {
                return Err(err(
                    "`unset` removes keys of a parent study, but this study has no `extends`".into(),
                ))
            }
            Some(Value::Array(a)) => a
                .into_iter()
                .map(|v| match v {
                    Value::String(s) => Ok(s),
                    other => Err(err(format!(
                        "`unset` must be a list of dotted key names (strings), not a list holding {} `{other}`",
                        other.type_str()
                    ))),
                })
                .collect::<Result<_, _>>()?,
            Some(other) => {
                return Err(err(format!(
                    "`unset` must be a list of dotted key names such as [\"paper\"], not {} `{other}`",
                    other.type_str()
                )))
            }
        };
        let parent_name = match extends {
            None => {
                chain.push((current, table, unset));
                break;
            }
            Some(Value::String(s)) => s,
            Some(other) => {
                return Err(err(format!(
                    "`extends` must be a string: the parent study's path, relative to this file's directory (e.g. `extends = \"paper.toml\"`), not {} `{other}`",
                    other.type_str()
                )))
            }
        };
        let names = |last: &Path| {
            chain
                .iter()
                .map(|(p, _, _)| p.display().to_string())
                .chain([current.display().to_string(), last.display().to_string()])
                .collect::<Vec<_>>()
                .join(" extends ")
        };
        let parent = current.parent().unwrap_or(Path::new("")).join(&parent_name);
        if chain.len() + 1 >= MAX_CHAIN {
            return Err(err(format!(
                "`extends = \"{parent_name}\"`: the chain is longer than {MAX_CHAIN} files: {}",
                names(&parent)
            )));
        }
        let canonical = std::fs::canonicalize(&parent).map_err(|e| {
            err(format!(
                "`extends = \"{parent_name}\"`: cannot read the parent study {}: {e}",
                parent.display()
            ))
        })?;
        if seen.contains(&canonical) {
            return Err(err(format!(
                "`extends = \"{parent_name}\"` makes a cycle: {}",
                names(&parent)
            )));
        }
        let text = crate::study::input::read_input_text(
            &parent,
            crate::study::input::MAX_STUDY_BYTES,
            "a study file as the parent",
        )
        .map_err(|e| err(format!("`extends = \"{parent_name}\"`: the parent study {e}")))?;
        let parent_table = parse_table(&text, &parent)?;
        chain.push((current, table, unset));
        current = parent;
        table = parent_table;
    }
    // merge from the root down
    let mut doc = Table::new();
    let mut merged = Vec::new();
    for (file, own, unset) in chain.iter().rev() {
        for key in unset {
            if !remove_dotted(&mut doc, key) {
                return Err(StudyError::Extends {
                    path: file.clone(),
                    message: format!(
                        "`unset`: the parent study has no `{key}` to remove; check the spelling against it"
                    ),
                });
            }
        }
        merge(&mut doc, own.clone());
        merged.push(doc.clone());
    }
    merged.reverse();
    Ok(Resolved {
        doc,
        chain: chain.into_iter().map(|(p, t, _)| (p, t)).collect(),
        merged,
    })
}

/// Merges `over` into `base`: tables merge key by key, any other value replaces.
pub fn merge(base: &mut Table, over: Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(Value::Table(b)), Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

fn read(path: &Path) -> Result<String, StudyError> {
    Ok(crate::study::input::read_input_text(
        path,
        crate::study::input::MAX_STUDY_BYTES,
        "a study file",
    )?)
}

fn parse_table(text: &str, path: &Path) -> Result<Table, StudyError> {
    toml::from_str(text).map_err(|e: toml::de::Error| StudyError::Parse {
        path: path.into(),
        message: super::toml_message(&e, Some(text), None),
    })
}

/// Removes dotted `key` from `doc`; false if it is not there.
fn remove_dotted(doc: &mut Table, key: &str) -> bool {
    let parts: Vec<&str> = key.split('.').collect();
    let (last, parents) = parts.split_last().expect("split gives one part");
    let mut node = doc;
    for p in parents {
        match node.get_mut(*p) {
            Some(Value::Table(t)) => node = t,
            _ => return false,
        }
    }
    node.remove(*last).is_some()
}

/// The keys of a dotted field path, quotes removed, stopping at the first `[index]`
/// (an array is replaced whole, so the file that gives it gives every element).
fn field_segments(field: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut chars = field.chars();
    while let Some(c) = chars.next() {
        match c {
            '"' => cur.extend(chars.by_ref().take_while(|&c| c != '"')),
            '.' => out.push(std::mem::take(&mut cur)),
            '[' => break,
            c => cur.push(c),
        }
    }
    out.push(cur);
    out.retain(|s| !s.is_empty());
    out
}

/// Whether `own` gives the value at `segments`: the path is there, or reaches a value
/// that is not a table (which the file then gives whole).
fn gives(own: &Table, segments: &[String]) -> bool {
    let mut node = own;
    for s in segments {
        match node.get(s) {
            None => return false,
            Some(Value::Table(t)) => node = t,
            Some(_) => return true,
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Table {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn tables_merge_key_by_key_and_other_values_replace() {
        let mut base = table(
            "top = 1\n[a]\nx = 1\ny = [1, 2, 3]\nz = { p = 1, q = 2 }\n[a.deep]\nk = \"s\"\nl = true\n[[arr]]\nn = 1\n[[arr]]\nn = 2\n",
        );
        merge(
            &mut base,
            table(
                "top = \"two\"\n[a]\ny = [9]\nz = { q = 5 }\nnew = 3\n[a.deep]\nl = false\n[[arr]]\nm = 7\n",
            ),
        );
        let want = table(
            "top = \"two\"\n[a]\nx = 1\ny = [9]\nz = { p = 1, q = 5 }\nnew = 3\n[a.deep]\nk = \"s\"\nl = false\n[[arr]]\nm = 7\n",
        );
        assert_eq!(base, want);
        // a table over a value, and a value over a table, replace
        let mut base = table("a = 1\n[b]\nx = 1\n");
        merge(&mut base, table("b = 2\n[a]\ny = 1\n"));
        assert_eq!(base, table("b = 2\n[a]\ny = 1\n"));
    }

    #[test]
    fn field_paths_are_split_into_keys() {
        assert_eq!(field_segments("actuator.mass_kg"), ["actuator", "mass_kg"]);
        assert_eq!(field_segments("montecarlo.spec[0].below"), ["montecarlo", "spec"]);
        assert_eq!(
            field_segments("sweep.\"controllers.smc.eta\".steps"),
            ["sweep", "controllers.smc.eta", "steps"]
        );
        assert_eq!(
            field_segments("payload.com_offset_mm[1]"),
            ["payload", "com_offset_mm"]
        );
    }

    #[test]
    fn unset_removes_dotted_keys() {
        let mut t = table("[a]\nx = 1\n[a.b]\ny = 2\n[c]\nz = 3\n");
        assert!(remove_dotted(&mut t, "a.b.y"));
        assert!(remove_dotted(&mut t, "c"));
        assert!(!remove_dotted(&mut t, "a.q"));
        assert!(!remove_dotted(&mut t, "a.x.y"));
        assert_eq!(t, table("[a]\nx = 1\n[a.b]\n"));
    }

    // ------------------------------------------------ whole studies, through Study

    use crate::study::Study;

    const PAPER: &str = include_str!("../../studies/paper.toml");

    /// A fresh directory holding `files` (name, text).
    fn dir(name: &str, files: &[(&str, &str)]) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hexrobust-inherit-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for (f, text) in files {
            let p = d.join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        d
    }

    fn message<T: std::fmt::Debug>(r: Result<T, StudyError>) -> String {
        r.expect_err("should be refused").to_string()
    }

    fn value(s: &Study) -> Value {
        Value::try_from(&s.written).unwrap()
    }

    #[test]
    fn the_rewritten_studies_are_the_flat_studies_they_replace() {
        for name in ["robustness", "switching_gain", "chattering", "gain_margin"] {
            let merged = Study::load(Path::new(&format!("studies/{name}.toml"))).unwrap();
            let flat = Study::load(Path::new(&format!("tests/fixtures/flat/{name}.toml"))).unwrap();
            assert_eq!(value(&merged), value(&flat), "{name}");
            assert_eq!(merged.source, Path::new(&format!("studies/{name}.toml")));
            // and `parse` of the text finds the parent next to the path it is given
            let text = std::fs::read_to_string(format!("studies/{name}.toml")).unwrap();
            let parsed = Study::parse(&text, Path::new(&format!("studies/{name}.toml"))).unwrap();
            assert_eq!(value(&parsed), value(&flat), "{name}");
        }
        // the paper study stays self-contained: the binary embeds it
        assert!(!toml::from_str::<Table>(PAPER).unwrap().contains_key("extends"));
    }

    #[test]
    fn a_child_merges_tables_and_replaces_values_arrays_and_arrays_of_tables() {
        let base = include_str!("../../tests/fixtures/flat/robustness.toml");
        let d = dir(
            "merge",
            &[
                ("base.toml", base),
                (
                    "child.toml",
                    "extends = \"base.toml\"\n\
                     [study]\nname = \"child\"\n\
                     [actuator]\nmass_kg = 41.0\n\
                     [payload]\ncom_offset_mm = [0.0, 0.0, 50.0]\n\
                     [controllers.smc]\nswitching = \"sign\"\n\
                     [uncertainty.actuator]\nmass_kg = { percent = 5 }\n\
                     [[montecarlo.spec]]\nname = \"only\"\nmetric = \"mean_power_w\"\nabove = 20.0\n",
                ),
            ],
        );
        let parent = Study::load(&d.join("base.toml")).unwrap();
        let s = Study::load(&d.join("child.toml")).unwrap();
        assert_eq!(s.source, d.join("child.toml"));
        let (p, c) = (value(&parent), value(&s));
        // a table merges: the changed key, the others kept
        assert_eq!(c["actuator"]["mass_kg"].as_float(), Some(41.0));
        for k in [
            "damping_n_s_per_m",
            "force_max_n",
            "power_max_w",
            "stiffness_n_per_m",
        ] {
            assert_eq!(c["actuator"][k], p["actuator"][k], "{k}");
        }
        assert_eq!(c["controllers"]["pi"], p["controllers"]["pi"]);
        assert_eq!(c["controllers"]["smc"]["eta"], p["controllers"]["smc"]["eta"]);
        assert_eq!(c["controllers"]["smc"]["switching"].as_str(), Some("sign"));
        assert_eq!(c["study"]["description"], p["study"]["description"]);
        assert_eq!(c["study"]["name"].as_str(), Some("child"));
        // an inline table is a table: its keys merge
        let percent = &c["uncertainty"]["actuator"]["mass_kg"]["percent"];
        assert!(
            percent.as_float() == Some(5.0) || percent.as_integer() == Some(5),
            "{percent}"
        );
        assert_eq!(
            c["uncertainty"]["actuator"]["mass_kg"]["per_leg"].as_bool(),
            Some(true)
        );
        // an array is replaced whole
        assert!((s.com_offset_m[2] - 0.05).abs() < 1e-15 && s.com_offset_m[..2] == [0.0, 0.0]);
        // an array of tables is replaced whole: one spec, not five
        let specs = c["montecarlo"]["spec"].as_array().unwrap();
        assert_eq!(specs.len(), 1);
        assert_eq!(specs[0]["name"].as_str(), Some("only"));
        assert_eq!(s.montecarlo.unwrap().specs.len(), 1);
        // everything else is the parent's
        let mut c = c;
        let mut p = p;
        for t in [&mut c, &mut p] {
            let t = t.as_table_mut().unwrap();
            for k in [
                "study",
                "actuator",
                "payload",
                "controllers",
                "uncertainty",
                "montecarlo",
            ] {
                t.remove(k);
            }
        }
        assert_eq!(c, p);
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn a_two_level_chain_resolves_each_file_against_its_own_directory() {
        let d = dir(
            "chain",
            &[
                ("base/paper.toml", PAPER),
                (
                    "mid/mid.toml",
                    "extends = \"../base/paper.toml\"\n[controllers.smc]\neta = 0.4\nphi_mm_s = 10.0\n",
                ),
                (
                    "top/child.toml",
                    "extends = \"../mid/mid.toml\"\n[study]\nname = \"child\"\n[controllers.smc]\nphi_mm_s = 15.0\n",
                ),
            ],
        );
        let s = Study::load(&d.join("top/child.toml")).unwrap();
        let c = value(&s);
        assert_eq!(c["controllers"]["smc"]["eta"].as_float(), Some(0.4));
        assert_eq!(c["controllers"]["smc"]["phi_mm_s"].as_float(), Some(15.0));
        assert_eq!(c["controllers"]["smc"]["lambda_p_per_s"].as_float(), Some(400.0));
        assert_eq!(s.name, "child");
        assert_eq!(s.source, d.join("top/child.toml"));
        let r = load(&d.join("top/child.toml")).unwrap();
        assert_eq!(r.files().count(), 3);
        assert_eq!(r.inherited_from("controllers.smc.phi_mm_s"), None);
        assert_eq!(
            r.inherited_from("controllers.smc.eta"),
            Some(d.join("top/../mid/mid.toml").as_path())
        );
        assert_eq!(
            r.inherited_from("actuator.mass_kg"),
            Some(d.join("top/../mid/../base/paper.toml").as_path())
        );
        // the shard's copy of the study is the merged one, self-contained
        let text = s.to_toml();
        assert!(!text.contains("extends"), "{text}");
        let again = Study::parse(&text, Path::new("/nowhere/shard.json")).unwrap();
        assert_eq!(value(&again), c);
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn set_applies_after_the_merge() {
        let d = dir(
            "set",
            &[
                ("paper.toml", PAPER),
                (
                    "child.toml",
                    "extends = \"paper.toml\"\n[actuator]\nmass_kg = 41.0\n",
                ),
            ],
        );
        let f = d.join("child.toml");
        let s = Study::load_with(
            &f,
            &[
                "actuator.force_max_n=140.0".into(),
                "actuator.mass_kg=42.0".into(),
            ],
        )
        .unwrap();
        let c = value(&s);
        // an inherited key can be set, and a set wins over the child
        assert_eq!(c["actuator"]["force_max_n"].as_float(), Some(140.0));
        assert_eq!(c["actuator"]["mass_kg"].as_float(), Some(42.0));
        assert_eq!(c["actuator"]["damping_n_s_per_m"].as_float(), Some(1020.0));
        // a typo is still refused, naming the child
        let m = message(Study::load_with(&f, &["actuator.mas_kg=1".into()]));
        assert!(
            m.starts_with(&format!("{}: --set `actuator.mas_kg`", f.display())),
            "{m}"
        );
        // a bad value set on an inherited key is the set's, not the parent's
        let m = message(Study::load_with(&f, &["actuator.force_max_n=-1.0".into()]));
        assert!(
            m.contains("field `actuator.force_max_n`: -1 must be greater than 0 (fix:"),
            "{m}"
        );
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn validation_errors_name_the_child_and_the_file_a_value_came_from() {
        let bad_parent = PAPER.replacen("mass_kg = 5.0", "mass_kg = -5.0", 1);
        let d = dir(
            "invalid",
            &[
                ("paper.toml", bad_parent.as_str()),
                (
                    "child.toml",
                    "extends = \"paper.toml\"\n[actuator]\nforce_max_n = -1.0\n[study]\nmas = 1\n",
                ),
                (
                    "ok.toml",
                    "extends = \"paper.toml\"\n[actuator]\nforce_max_n = -1.0\n",
                ),
            ],
        );
        let f = d.join("ok.toml");
        let m = message(Study::load(&f));
        assert!(m.starts_with(&format!("{}: ", f.display())), "{m}");
        let parent = d.join("paper.toml");
        assert!(
            m.contains(&format!(
                "field `actuator.mass_kg`: -5 must be greater than 0, inherited from {} (fix: give a positive value)",
                parent.display()
            )),
            "{m}"
        );
        assert!(
            m.contains("field `actuator.force_max_n`: -1 must be greater than 0 (fix:"),
            "{m}"
        );
        // an unknown key in the merged study names the child and the chain
        let f = d.join("child.toml");
        let m = message(Study::load(&f));
        assert!(
            m.starts_with(&format!("{}: in the merged study (", f.display())),
            "{m}"
        );
        assert!(m.contains("unknown field `mas`"), "{m}");
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn chain_errors_name_the_file_where_the_problem_is() {
        let d = dir(
            "errors",
            &[
                ("missing.toml", "extends = \"nope/paper.toml\"\n"),
                ("a.toml", "extends = \"b.toml\"\n"),
                ("b.toml", "extends = \"a.toml\"\n"),
                ("self.toml", "extends = \"self.toml\"\n"),
                ("number.toml", "extends = 3\n"),
                ("table.toml", "[extends]\nfile = \"paper.toml\"\n"),
                ("broken.toml", "[study\nname = 1\n"),
                ("broken_child.toml", "extends = \"broken.toml\"\n"),
                ("paper.toml", PAPER),
                (
                    "unset_typo.toml",
                    "extends = \"paper.toml\"\nunset = [\"papers\"]\n",
                ),
                ("unset_alone.toml", "unset = [\"paper\"]\n"),
                ("unset_type.toml", "extends = \"paper.toml\"\nunset = \"paper\"\n"),
            ],
        );
        let p = |f: &str| d.join(f).display().to_string();
        // a missing parent: the child, the `extends` value and the resolved path
        let m = message(Study::load(&d.join("missing.toml")));
        assert!(
            m.starts_with(&format!(
                "{}: `extends = \"nope/paper.toml\"`: cannot read the parent study {}: ",
                p("missing.toml"),
                d.join("nope/paper.toml").display()
            )),
            "{m}"
        );
        // a cycle: the chain
        let m = message(Study::load(&d.join("a.toml")));
        assert!(
            m.starts_with(&format!(
                "{}: `extends = \"a.toml\"` makes a cycle: ",
                p("b.toml")
            )),
            "{m}"
        );
        assert!(
            m.ends_with(&format!(
                "{} extends {} extends {}",
                p("a.toml"),
                p("b.toml"),
                p("a.toml")
            )),
            "{m}"
        );
        let m = message(Study::load(&d.join("self.toml")));
        assert!(
            m.ends_with(&format!("{} extends {}", p("self.toml"), p("self.toml"))),
            "{m}"
        );
        // not a string
        for f in ["number.toml", "table.toml"] {
            let m = message(Study::load(&d.join(f)));
            assert!(
                m.starts_with(&format!("{}: `extends` must be a string", p(f))),
                "{m}"
            );
        }
        // a syntax error in the parent names the parent
        let m = message(Study::load(&d.join("broken_child.toml")));
        assert!(m.starts_with(&format!("{}: ", p("broken.toml"))), "{m}");
        // unset
        let m = message(Study::load(&d.join("unset_typo.toml")));
        assert!(
            m.starts_with(&format!(
                "{}: `unset`: the parent study has no `papers`",
                p("unset_typo.toml")
            )),
            "{m}"
        );
        let m = message(Study::load(&d.join("unset_alone.toml")));
        assert!(
            m.starts_with(&format!(
                "{}: `unset` removes keys of a parent",
                p("unset_alone.toml")
            )),
            "{m}"
        );
        let m = message(Study::load(&d.join("unset_type.toml")));
        assert!(
            m.starts_with(&format!("{}: `unset` must be a list", p("unset_type.toml"))),
            "{m}"
        );
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn a_chain_is_at_most_sixteen_files() {
        let mut files: Vec<(String, String)> = vec![("s0.toml".into(), PAPER.into())];
        for i in 1..=MAX_CHAIN {
            files.push((format!("s{i}.toml"), format!("extends = \"s{}.toml\"\n", i - 1)));
        }
        let refs: Vec<(&str, &str)> = files.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
        let d = dir("deep", &refs);
        // s15 -> … -> s0: 16 files
        assert!(Study::load(&d.join(format!("s{}.toml", MAX_CHAIN - 1))).is_ok());
        // s16 -> … -> s0: 17 files
        let top = d.join(format!("s{MAX_CHAIN}.toml"));
        let m = message(Study::load(&top));
        assert!(m.contains("the chain is longer than 16 files"), "{m}");
        assert!(m.contains(&format!("{} extends ", top.display())), "{m}");
        let _ = std::fs::remove_dir_all(d);
    }

    // ------------------------------------------------ the paper's claims

    fn claims(d: &Path, file: &str, set: &[&str]) -> Study {
        let sets: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        Study::load_with(&d.join(file), &sets).unwrap()
    }

    #[test]
    fn a_study_that_changes_the_experiment_loses_the_papers_claims() {
        let d = dir(
            "claims",
            &[
                ("paper.toml", PAPER),
                ("heavier.toml", "extends = \"paper.toml\"\n[study]\nname = \"heavier\"\n[actuator]\nmass_kg = 8.0\n"),
                ("same.toml", "extends = \"paper.toml\"\n[study]\nname = \"same\"\n[actuator]\nmass_kg = 5\n"),
                ("more.toml", "extends = \"paper.toml\"\n[controllers.pi2]\nlaw = \"pi\"\np_per_mm = 0.08\ni_per_mm_s = 0.02\n"),
                ("regained.toml", "extends = \"paper.toml\"\n[study]\ncalibrated = [\"actuator.mass_kg\"]\n[actuator]\nmass_kg = 8.0\n"),
                ("restated.toml", &format!("extends = \"paper.toml\"\n[actuator]\nmass_kg = 8.0\n{}", &PAPER[PAPER.find("[paper]").unwrap()..])),
                ("grandchild.toml", "extends = \"heavier.toml\"\n[study]\nname = \"grandchild\"\n"),
            ],
        );
        let paper = claims(&d, "paper.toml", &[]);
        assert!(paper.paper.is_some() && paper.calibrated.len() == 11 && paper.claims_note.is_none());
        // a heavier actuator: neither the paper's figures nor its calibration
        for (file, set) in [
            ("heavier.toml", &[][..]),
            ("grandchild.toml", &[]),
            ("paper.toml", &["actuator.mass_kg=8.0"]),
        ] {
            let s = claims(&d, file, set);
            assert!(s.paper.is_none() && s.calibrated.is_empty(), "{file}");
            let note = s.claims_note.as_deref().unwrap();
            assert!(
                note.contains("actuator.mass_kg")
                    && note.contains("paper.toml states [paper] and study.calibrated"),
                "{note}"
            );
            assert!(value(&s).get("paper").is_none());
            assert!(value(&s)["study"]["calibrated"].as_array().unwrap().is_empty());
        }
        // the same values (5 is 5.0), another name, an added controller: the claims stay
        for (file, set) in [
            ("same.toml", &[][..]),
            ("more.toml", &[]),
            ("paper.toml", &["study.name=\"renamed\""]),
        ] {
            let s = claims(&d, file, set);
            assert!(
                s.paper.is_some() && s.calibrated.len() == 11 && s.claims_note.is_none(),
                "{file}"
            );
        }
        // a list of its own is the study's claim, kept without [paper]
        let s = claims(&d, "regained.toml", &[]);
        assert!(s.paper.is_none() && s.calibrated == ["actuator.mass_kg"]);
        assert!(!s.claims_note.as_deref().unwrap().contains("study.calibrated"));
        // [paper] stated by the study itself is its own comparison
        let s = claims(&d, "restated.toml", &[]);
        assert!(s.paper.is_some() && s.claims_note.is_none());
        // a changed gain of the paper's controllers drops them too
        let s = claims(&d, "paper.toml", &["controllers.smc.eta=0.2"]);
        assert!(s.paper.is_none() && s.claims_note.unwrap().contains("controllers.smc.eta"));
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn the_shipped_studies_keep_their_claims() {
        // the paper's experiment with a third controller compares with the paper
        let s = Study::load(Path::new("studies/super_twisting.toml")).unwrap();
        assert!(s.paper.is_some() && s.calibrated.len() == 11);
        // the robustness studies unset [paper] and keep the unchanged experiment's list
        for f in ["robustness", "gate", "chattering", "gain_margin"] {
            let s = Study::load(Path::new(&format!("studies/{f}.toml"))).unwrap();
            assert!(
                s.paper.is_none() && !s.calibrated.is_empty() && s.claims_note.is_none(),
                "{f}"
            );
        }
        // a study of another actuator gives its own (empty) list
        let s = Study::load(Path::new("studies/switching_gain.toml")).unwrap();
        assert!(s.paper.is_none() && s.calibrated.is_empty());
    }

    #[test]
    fn an_inherited_csv_path_is_found_beside_the_file_that_names_it() {
        let csv = "t_s,x_mm,y_mm,z_mm,alpha_deg,beta_deg,gamma_deg\n0,0,0,480,0,0,0\n2,10,0,480,0,0,0\n";
        let start = PAPER.find("[trajectory]").unwrap();
        let end = PAPER.find("[controllers.pi]").unwrap();
        let own = format!(
            "{}[trajectory]\ncsv = \"path.csv\"\n{}",
            &PAPER[..start],
            &PAPER[end..]
        )
        .replacen("\"trajectory.sweep_speed_mm_s\",", "", 1)
        .replacen("\"trajectory.z_speed_mm_s\",", "", 1);
        let d = dir(
            "csv",
            &[
                ("base/own.toml", &own),
                ("base/path.csv", csv),
                (
                    "child/child.toml",
                    "extends = \"../base/own.toml\"\n[study]\nname = \"child\"\n",
                ),
            ],
        );
        let s = Study::load(&d.join("child/child.toml")).unwrap();
        assert_eq!(s.path.duration_s(), 2.0);
        // the merged study names the file absolutely, so a study re-read from it finds it
        let again = Study::parse(&s.to_toml(), &s.source).unwrap();
        assert_eq!(again.path.duration_s(), 2.0);
        let _ = std::fs::remove_dir_all(d);
    }
}
