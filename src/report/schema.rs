//! JSON Schemas (draft 2020-12) of the JSON files a run writes, generated from the
//! Rust types that are serialised into them (with their serde attributes), and a
//! validator for the part of JSON Schema those schemas use.
//!
//! The schemas are kept in `docs/schema/` ([`SCHEMA_DIR`]); a test regenerates them
//! and fails when they differ from the committed files
//! (`HEXROBUST_WRITE_SCHEMA=1 cargo test --test cli schema` rewrites them), and
//! validates the files of real runs against them.
//!
//! The paper report's `summary.json` is assembled as JSON by hand
//! ([`crate::report::summary_json`]), so its schema covers the provenance fields and
//! admits any other field; `docs/data-dictionary.md` describes the rest.

use super::provenance::Stamped;
use crate::analysis::montecarlo::McSummary;
use crate::analysis::population::PopulationSummary;
use crate::analysis::sobol::SensitivitySummary;
use crate::analysis::sweep::SweepSummary;
use schemars::JsonSchema;
use serde_json::{Map, Value};

/// Where the schemas are kept, relative to the repository root.
pub const SCHEMA_DIR: &str = "docs/schema";

/// One file kind's schema.
pub struct FileSchema {
    /// The schema's file name in [`SCHEMA_DIR`].
    pub file: &'static str,
    /// Which files it describes, in words.
    pub describes: &'static str,
    pub schema: Value,
}

fn schema_of<T: JsonSchema>(title: &str) -> Value {
    let generator = schemars::generate::SchemaSettings::draft2020_12().into_generator();
    let mut v = generator.into_root_schema_for::<T>().to_value();
    if let Some(m) = v.as_object_mut() {
        m.insert("title".into(), Value::String(title.into()));
    }
    v
}

/// Every file kind's schema, in a fixed order.
pub fn all() -> Vec<FileSchema> {
    vec![
        FileSchema {
            file: "summary.schema.json",
            describes: "summary.json of a Monte Carlo robustness study (`run` of a study with [montecarlo], `merge`, each point of a sweep)",
            schema: schema_of::<Stamped<McSummary>>("hexrobust summary.json: Monte Carlo robustness study"),
        },
        FileSchema {
            file: "summary-gain-study.schema.json",
            describes: "summary.json of a gain study (switching gain, chattering, gain margin)",
            schema: schema_of::<Stamped<super::gain_study::GainStudyJson<'static>>>(
                "hexrobust summary.json: gain study",
            ),
        },
        FileSchema {
            file: "summary-sensitivity.schema.json",
            describes: "summary.json of `hexrobust sensitivity`",
            schema: schema_of::<Stamped<SensitivitySummary>>("hexrobust summary.json: Sobol' sensitivity indices"),
        },
        FileSchema {
            file: "summary-population.schema.json",
            describes: "summary.json of `run STUDY --instances N` on a study without [montecarlo]",
            schema: schema_of::<Stamped<PopulationSummary>>("hexrobust summary.json: population of jittered platforms"),
        },
        FileSchema {
            file: "summary-paper.schema.json",
            describes: "summary.json of the paper report (`run` of a study without [montecarlo]): the provenance fields; the rest is in docs/data-dictionary.md",
            schema: schema_of::<Stamped<Map<String, Value>>>("hexrobust summary.json: the paper report"),
        },
        FileSchema {
            file: "summary-worst-case.schema.json",
            describes: "summary.json of `hexrobust worst`",
            schema: schema_of::<Stamped<super::worst_case::WorstSummary>>(
                "hexrobust summary.json: worst-case search",
            ),
        },
        FileSchema {
            file: "summary-rare.schema.json",
            describes: "summary.json of `hexrobust rare`",
            schema: schema_of::<Stamped<super::rare::RareSummary>>("hexrobust summary.json: rare failures"),
        },
        FileSchema {
            file: "sweep.schema.json",
            describes: "sweep.json of a study with [sweep]",
            schema: schema_of::<Stamped<SweepSummary>>("hexrobust sweep.json"),
        },
    ]
}

/// The schema as committed: pretty JSON ending in a newline.
pub fn to_text(schema: &Value) -> String {
    let mut t = serde_json::to_string_pretty(schema).expect("a schema serialises");
    t.push('\n');
    t
}

/// Every way `value` breaks `schema` (empty when it conforms), each as
/// `<JSON pointer>: <what>`. Checks `type`, `enum`, `const`, `properties`,
/// `required`, `additionalProperties`, `items`, `prefixItems`, `minItems`,
/// `maxItems`, `minimum`, `maximum`, `pattern` (only the anchored
/// character-class patterns the provenance uses), `$ref` to `#/$defs/…`, `allOf`,
/// `anyOf` and `oneOf`; annotations (`description`, `format`, `title`, `default`) are
/// ignored.
pub fn validate(schema: &Value, value: &Value) -> Vec<String> {
    let mut errors = Vec::new();
    check(schema, schema, value, "", &mut errors);
    errors
}

fn type_matches(t: &str, v: &Value) -> bool {
    match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64() || v.as_f64().is_some_and(|x| x.fract() == 0.0),
        _ => false,
    }
}

fn check(root: &Value, schema: &Value, v: &Value, at: &str, errors: &mut Vec<String>) {
    let s = match schema {
        Value::Bool(true) => return,
        Value::Bool(false) => {
            errors.push(format!("{at}: no value is allowed here"));
            return;
        }
        Value::Object(s) => s,
        _ => {
            errors.push(format!("{at}: the schema is neither an object nor a boolean"));
            return;
        }
    };
    if let Some(r) = s.get("$ref").and_then(Value::as_str) {
        match r
            .strip_prefix("#/$defs/")
            .and_then(|name| root.get("$defs").and_then(|d| d.get(name)))
        {
            Some(target) => check(root, target, v, at, errors),
            None => errors.push(format!("{at}: unresolved $ref {r}")),
        }
    }
    if let Some(t) = s.get("type") {
        let ok = match t {
            Value::String(t) => type_matches(t, v),
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).any(|t| type_matches(t, v)),
            _ => true,
        };
        if !ok {
            errors.push(format!("{at}: {} is not of type {t}", short(v)));
            return;
        }
    }
    if let Some(Value::Array(options)) = s.get("enum") {
        if !options.contains(v) {
            errors.push(format!(
                "{at}: {} is not one of {}",
                short(v),
                Value::Array(options.clone())
            ));
        }
    }
    if let Some(c) = s.get("const") {
        if c != v {
            errors.push(format!("{at}: {} is not {c}", short(v)));
        }
    }
    if let Some(x) = v.as_f64() {
        if let Some(min) = s.get("minimum").and_then(Value::as_f64) {
            if x < min {
                errors.push(format!("{at}: {x} is below the minimum {min}"));
            }
        }
        if let Some(max) = s.get("maximum").and_then(Value::as_f64) {
            if x > max {
                errors.push(format!("{at}: {x} is above the maximum {max}"));
            }
        }
    }
    if let (Some(p), Some(text)) = (s.get("pattern").and_then(Value::as_str), v.as_str()) {
        match simple_pattern_matches(p, text) {
            Some(true) => {}
            Some(false) => errors.push(format!("{at}: {text:?} does not match {p}")),
            None => errors.push(format!("{at}: the validator cannot read the pattern {p}")),
        }
    }
    if let Value::Object(obj) = v {
        let props = s.get("properties").and_then(Value::as_object);
        if let Some(Value::Array(req)) = s.get("required") {
            for k in req.iter().filter_map(Value::as_str) {
                if !obj.contains_key(k) {
                    errors.push(format!("{at}: the field `{k}` is missing"));
                }
            }
        }
        for (k, x) in obj {
            let path = format!("{at}/{}", k.replace('~', "~0").replace('/', "~1"));
            match props.and_then(|p| p.get(k)) {
                Some(sub) => check(root, sub, x, &path, errors),
                None => {
                    if let Some(extra) = s.get("additionalProperties") {
                        check(root, extra, x, &path, errors);
                    }
                }
            }
        }
    }
    if let Value::Array(items) = v {
        let prefix = s.get("prefixItems").and_then(Value::as_array);
        for (i, x) in items.iter().enumerate() {
            let path = format!("{at}/{i}");
            match prefix.and_then(|p| p.get(i)) {
                Some(sub) => check(root, sub, x, &path, errors),
                None => {
                    if let Some(sub) = s.get("items") {
                        check(root, sub, x, &path, errors);
                    }
                }
            }
        }
        if let Some(n) = s.get("minItems").and_then(Value::as_u64) {
            if (items.len() as u64) < n {
                errors.push(format!("{at}: {} items, fewer than {n}", items.len()));
            }
        }
        if let Some(n) = s.get("maxItems").and_then(Value::as_u64) {
            if items.len() as u64 > n {
                errors.push(format!("{at}: {} items, more than {n}", items.len()));
            }
        }
    }
    if let Some(Value::Array(all)) = s.get("allOf") {
        for sub in all {
            check(root, sub, v, at, errors);
        }
    }
    for (key, exactly_one) in [("anyOf", false), ("oneOf", true)] {
        if let Some(Value::Array(options)) = s.get(key) {
            // the option that comes closest says what is wrong
            let mut closest: Option<Vec<String>> = None;
            let passing = options
                .iter()
                .filter(|sub| {
                    let mut e = Vec::new();
                    check(root, sub, v, at, &mut e);
                    let ok = e.is_empty();
                    if !ok && closest.as_ref().is_none_or(|c| e.len() < c.len()) {
                        closest = Some(e);
                    }
                    ok
                })
                .count();
            if passing == 0 {
                let closest = closest.unwrap_or_default();
                errors.push(format!(
                    "{at}: {} matches none of {key}; the closest fails with: {}{}",
                    short(v),
                    closest.iter().take(5).cloned().collect::<Vec<_>>().join("; "),
                    if closest.len() > 5 {
                        format!(" (and {} more)", closest.len() - 5)
                    } else {
                        String::new()
                    }
                ));
            } else if exactly_one && passing > 1 {
                errors.push(format!("{at}: {} matches {passing} of oneOf", short(v)));
            }
        }
    }
}

fn short(v: &Value) -> String {
    let t = v.to_string();
    if t.chars().count() > 60 {
        format!("{}…", t.chars().take(60).collect::<String>())
    } else {
        t
    }
}

/// Matches the patterns of the form `^(ATOM)+$` the provenance uses, where each ATOM
/// is a literal character, an escaped `\.`, or a class `[...]` of ranges and
/// characters with an optional `{n}` or `+`; `None` for any other pattern.
fn simple_pattern_matches(pattern: &str, text: &str) -> Option<bool> {
    let body = pattern.strip_prefix('^')?.strip_suffix('$')?;
    // each atom: its character ranges, how many it needs, whether more may follow
    type Atom = (Vec<(char, char)>, usize, bool);
    let mut atoms: Vec<Atom> = Vec::new();
    let chars: Vec<char> = body.chars().collect();
    let mut i = 0;
    while i < chars.len() {
        let mut class = Vec::new();
        match chars[i] {
            '[' => {
                i += 1;
                while i < chars.len() && chars[i] != ']' {
                    if i + 2 < chars.len() && chars[i + 1] == '-' && chars[i + 2] != ']' {
                        class.push((chars[i], chars[i + 2]));
                        i += 3;
                    } else {
                        class.push((chars[i], chars[i]));
                        i += 1;
                    }
                }
                if i == chars.len() {
                    return None;
                }
                i += 1;
            }
            '\\' => {
                let c = *chars.get(i + 1)?;
                class.push((c, c));
                i += 2;
            }
            c if "()|*?.{}+".contains(c) => return None,
            c => {
                class.push((c, c));
                i += 1;
            }
        }
        let (mut n, mut more) = (1, false);
        match chars.get(i) {
            Some('+') => {
                more = true;
                i += 1;
            }
            Some('{') => {
                let end = chars[i..].iter().position(|&c| c == '}')? + i;
                n = chars[i + 1..end].iter().collect::<String>().parse().ok()?;
                i = end + 1;
            }
            _ => {}
        }
        atoms.push((class, n, more));
    }
    let t: Vec<char> = text.chars().collect();
    let mut pos = 0;
    for (class, n, more) in &atoms {
        let is = |c: char| class.iter().any(|&(a, b)| a <= c && c <= b);
        for _ in 0..*n {
            if pos >= t.len() || !is(t[pos]) {
                return Some(false);
            }
            pos += 1;
        }
        if *more {
            while pos < t.len() && is(t[pos]) {
                pos += 1;
            }
        }
    }
    Some(pos == t.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_validator_finds_what_is_wrong() {
        let schema = json!({
            "type": "object",
            "properties": {
                "n": {"type": "integer", "minimum": 0},
                "kind": {"enum": ["a", "b"]},
                "xs": {"type": "array", "items": {"$ref": "#/$defs/X"}, "maxItems": 2},
                "o": {"anyOf": [{"type": "null"}, {"type": "string", "pattern": "^[0-9a-f]{4}$"}]},
            },
            "required": ["n", "kind"],
            "additionalProperties": false,
            "$defs": {"X": {"type": "number"}}
        });
        assert!(validate(&schema, &json!({"n": 3, "kind": "a", "xs": [1.5], "o": "0a9f"})).is_empty());
        assert!(validate(&schema, &json!({"n": 3, "kind": "b", "o": null})).is_empty());
        for (bad, why) in [
            (json!({"kind": "a"}), "`n` is missing"),
            (json!({"n": -1, "kind": "a"}), "below the minimum"),
            (json!({"n": 1.5, "kind": "a"}), "not of type"),
            (json!({"n": 1, "kind": "c"}), "not one of"),
            (json!({"n": 1, "kind": "a", "xs": ["x"]}), "/xs/0"),
            (json!({"n": 1, "kind": "a", "xs": [1, 2, 3]}), "more than 2"),
            (json!({"n": 1, "kind": "a", "o": "0A9F"}), "matches none of anyOf"),
            (json!({"n": 1, "kind": "a", "extra": 1}), "/extra: no value"),
        ] {
            let e = validate(&schema, &bad);
            assert!(e.iter().any(|m| m.contains(why)), "{bad}: {e:?}");
        }
    }

    #[test]
    fn provenance_patterns_are_read() {
        let sha = r"^[0-9a-f]{64}$";
        assert_eq!(simple_pattern_matches(sha, &"ab".repeat(32)), Some(true));
        assert_eq!(simple_pattern_matches(sha, &"ab".repeat(31)), Some(false));
        let ts = r"^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}Z$";
        assert_eq!(simple_pattern_matches(ts, "2026-12-18T09:30:00Z"), Some(true));
        assert_eq!(simple_pattern_matches(ts, "2026-12-18 09:30:00Z"), Some(false));
        let v = r"^[0-9]+\.[0-9]+\.[0-9]+$";
        assert_eq!(simple_pattern_matches(v, "1.0.12"), Some(true));
        assert_eq!(simple_pattern_matches(v, "1.0"), Some(false));
        assert_eq!(simple_pattern_matches("^(a|b)$", "a"), None);
    }

    #[test]
    fn every_schema_generates_and_names_the_provenance() {
        for f in all() {
            let req = f.schema["required"].as_array().cloned().unwrap_or_default();
            for k in ["schema_version", "tool_version", "study_sha256", "created_utc"] {
                assert!(req.contains(&json!(k)), "{}: {k} not required", f.file);
            }
        }
    }
}
