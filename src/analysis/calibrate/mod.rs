//! `hexrobust calibrate`: the paper study's free parameters fitted to the paper's ten
//! targets, within their physical ranges, once per model structure.
//!
//! - **The objective** of a parameter vector edits the study, runs the PI and the SMC
//!   on the CPU in f64 and sums ten weighted terms: each numeric target (PI and SMC
//!   mean accumulated error and mean power, the PI's upper error near +2 mm and lower
//!   near −1.5 mm) its squared relative miss `((model − paper) / paper)²`; each
//!   qualitative fact ("practically the same" over the first hold and over every hold,
//!   the PI's upper error above its lower's size, the SMC within 0.5 mm while moving)
//!   the squared normalised amount by which its inequality fails (0 where it holds).
//!   The count of targets met is [`calibration::targets`]' own.
//! - **The constraints**: each parameter lies in its documented physical range (the
//!   bounds of the box); the screw's efficiencies derive from its lead angle and
//!   friction, and F_s = ratio × F_c with the ratio ≥ 1, so the consistency of both
//!   holds by construction. A point the study's validator refuses, or whose path
//!   leaves the stroke, or whose run diverges, is infeasible: [`INFEASIBLE`], a large
//!   finite value.
//! - **The optimiser**: [`optimise::minimise`] (Nelder–Mead) in the unit box, each
//!   parameter mapped linearly, or logarithmically where its range spans more than a
//!   decade. Each restart is a fresh Nelder–Mead run: restart 0 from the study's own
//!   values (clamped into the box), each later one from the best point so far moved
//!   by a seeded quasi-random offset of [`optimise::start`] ([`RESTART_SPREAD`] wide),
//!   so the restarts search round the best point and none loses it.
//! - **Nesting**: `base` is fitted first; every other structure's restart 0 starts
//!   from base's best point, its own parameters at the study's values or else as
//!   near to absent as their ranges allow. A structure that adds an element is so
//!   tested against the best the present model does, not against the study as
//!   written. The variants of a stage run in parallel and are collected in order, so
//!   the result is the same on every run and thread count.
//! - **The structures** ([`structures::STRUCTURES`]): a structure the study does not
//!   accept (a key this build does not know, a plant not built in) is skipped with
//!   the reason.

pub mod structures;

use crate::model::ranges::{range_of, PhysicalRange};

use super::calibration::{self, Facts, TargetCheck, QUALITATIVE_TOLERANCE};
use super::optimise::{self, NelderMead};
use crate::kernel::metrics::RunMetrics;
use crate::kernel::{self, Record};
use crate::model::controller::Law;
use crate::study::{PaperFigures, RawStudy, Study, StudyError};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use structures::{Edit, Element, ParamDef, Plant, StructureDef, STRUCTURES};

/// The objective of a point that cannot be run.
pub const INFEASIBLE: f64 = 1e6;

/// The weight of a derived value's squared, normalised distance outside its documented
/// range ([`derived_violation`]) in the objective: ten times a target's, so that no
/// target is bought with a screw that cannot exist.
pub const DERIVED_RANGE_WEIGHT: f64 = 10.0;

/// The sum, over the values a study derives from the fitted ones (the screw's forward
/// and back-drive efficiencies), of the squared distance outside the documented range
/// in units of the range's width: 0 where every one lies inside.
pub fn derived_violation(study: &Study) -> f64 {
    if study.screw.is_none() {
        return 0.0;
    }
    [
        ("friction.forward_efficiency", study.friction.forward_efficiency),
        (
            "friction.backdrive_efficiency",
            study.friction.backdrive_efficiency,
        ),
    ]
    .iter()
    .filter_map(|(field, v)| {
        let r = range_of(field)?;
        let width = (r.hi - r.lo).max(f64::MIN_POSITIVE);
        let out = (r.lo - v).max(v - r.hi).max(0.0) / width;
        Some(out * out)
    })
    .sum()
}

/// The move of each parameter for the sensitivities: this fraction of its range.
pub const SENSITIVITY_FRACTION: f64 = 0.05;

/// Defaults of `--evaluations` (per structure and restart) and `--restarts`.
pub const DEFAULT_EVALUATIONS: u64 = 120;
pub const DEFAULT_RESTARTS: u64 = 3;
/// The most `--evaluations` and `--restarts` take.
pub const MAX_EVALUATIONS: u64 = 1_000_000;
pub const MAX_RESTARTS: u64 = 10_000;

/// The width (in the unit box, per coordinate) of the offsets round the best point
/// from which restarts after the first start.
pub const RESTART_SPREAD: f64 = 0.2;

/// A value counts as sitting on a bound within this fraction of the range.
const ON_BOUND: f64 = 1e-3;

/// The ten targets, in the order of [`calibration::targets`]: id, short label, the
/// unit of its figure.
pub const TARGETS: [(&str, &str, &str); 10] = [
    ("pi_mean_error_mm", "PI mean error", "mm"),
    ("smc_mean_error_mm", "SMC mean error", "mm"),
    ("pi_mean_power_w", "PI mean power", "W"),
    ("smc_mean_power_w", "SMC mean power", "W"),
    ("first_hold_same", "first hold PI − SMC", "mm"),
    ("holds_same", "holds PI − SMC", "mm"),
    ("pi_upper_exceeds_lower", "PI upper − |lower|", "mm"),
    ("pi_upper_near_2_mm", "PI upper error", "mm"),
    ("pi_lower_near_minus_1_5_mm", "PI lower error", "mm"),
    ("smc_within_0_5_mm_moving", "SMC peak moving", "mm"),
];

/// What cannot be calibrated as asked.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Study(#[from] StudyError),
    /// A flag or a `[calibration]` key that cannot be used.
    #[error("{what}: {message}")]
    Settings { what: String, message: String },
    #[error(transparent)]
    Budget(#[from] crate::study::budget::BudgetError),
}

fn settings(what: impl Into<String>, message: impl Into<String>) -> CalibrateError {
    CalibrateError::Settings {
        what: what.into(),
        message: message.into(),
    }
}

/// What the command asks for; `None` takes the study's `[calibration]` value, else the
/// default.
#[derive(Clone, Debug, Default)]
pub struct Request {
    pub structures: Option<Vec<String>>,
    pub evaluations: Option<u64>,
    pub restarts: Option<u64>,
    pub seed: Option<u32>,
}

// ---------------------------------------------------------------------------------
// Editing the study's table
// ---------------------------------------------------------------------------------

/// `name` split into its dotted path and an optional `[i]` index.
fn split_index(name: &str) -> (&str, Option<usize>) {
    match name.strip_suffix(']').and_then(|s| s.rsplit_once('[')) {
        Some((key, i)) => match i.parse() {
            Ok(i) => (key, Some(i)),
            Err(_) => (name, None),
        },
        None => (name, None),
    }
}

/// The number at `name` (`a.b.c` or `a.b.c[i]`) of a study's table.
pub fn number_at(table: &toml::Table, name: &str) -> Option<f64> {
    let (key, index) = split_index(name);
    let mut parts = key.split('.');
    let mut v = table.get(parts.next()?)?;
    for p in parts {
        v = v.get(p)?;
    }
    if let Some(i) = index {
        v = v.as_array()?.get(i)?;
    }
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// Sets `name` (`a.b.c` or `a.b.c[i]`) to `value`, creating missing tables, and a
/// missing array as `array_len` zeros.
pub fn set_at(
    table: &mut toml::Table,
    name: &str,
    value: toml::Value,
    array_len: usize,
) -> Result<(), String> {
    let (key, index) = split_index(name);
    let parts: Vec<&str> = key.split('.').collect();
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        let next = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = next
            .as_table_mut()
            .ok_or_else(|| format!("`{key}`: `{p}` is a value, not a table"))?;
    }
    let last = parts[parts.len() - 1].to_string();
    match index {
        None => {
            t.insert(last, value);
        }
        Some(i) => {
            let arr = t
                .entry(last)
                .or_insert_with(|| toml::Value::Array(vec![toml::Value::Float(0.0); array_len.max(i + 1)]));
            let a = arr
                .as_array_mut()
                .ok_or_else(|| format!("`{key}` is not an array"))?;
            let len = a.len();
            let slot = a
                .get_mut(i)
                .ok_or_else(|| format!("`{key}` has {len} elements, no element {i}"))?;
            *slot = value;
        }
    }
    Ok(())
}

/// Removes the key `name` (absent: nothing to do).
fn remove_at(table: &mut toml::Table, name: &str) {
    let parts: Vec<&str> = name.split('.').collect();
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        match t.get_mut(*p).and_then(|v| v.as_table_mut()) {
            Some(next) => t = next,
            None => return,
        }
    }
    t.remove(parts[parts.len() - 1]);
}

/// The back-drive efficiency of a sliding screw of lead angle `lambda_deg` whose
/// forward efficiency is `eta_f`: its friction angle φ from
/// `η_f = tan λ / tan(λ + φ)`, then `η_b = tan(λ − φ) / tan λ`.
pub fn backdrive_of(eta_f: f64, lambda_deg: f64) -> f64 {
    let l = lambda_deg.to_radians();
    let phi = (l.tan() / eta_f).atan() - l;
    (l - phi).tan() / l.tan()
}

/// The study's table turned into a validated study, or why not. `Err(Ok(why))`: the
/// table does not deserialise (a key this build does not know); `Err(Err(e))`: the
/// validator refuses it.
fn study_of(table: &toml::Table, source: &std::path::Path) -> Result<Study, Result<String, StudyError>> {
    let raw: RawStudy = toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e: toml::de::Error| Ok(e.message().lines().next().unwrap_or("").trim().to_string()))?;
    Study::validate(raw, source).map_err(Err)
}

// ---------------------------------------------------------------------------------
// Structures resolved against a study
// ---------------------------------------------------------------------------------

/// A fitted parameter with its bounds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Bounded {
    pub name: String,
    pub unit: String,
    pub lo: f64,
    pub hi: f64,
    /// Where the range comes from.
    pub source: String,
    /// Mapped to the unit box logarithmically (the range spans more than a decade).
    pub log: bool,
    #[serde(skip)]
    pub def: ParamDef,
}

impl Bounded {
    fn to_value(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        if self.log {
            self.lo * (self.hi / self.lo).powf(u)
        } else {
            self.lo + u * (self.hi - self.lo)
        }
    }
    fn to_unit(&self, v: f64) -> f64 {
        let u = if self.log {
            (v.max(self.lo).ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        };
        if u.is_finite() {
            u.clamp(0.0, 1.0)
        } else {
            0.5
        }
    }
}

/// One structure as the study accepts it, with one value of each switch.
#[derive(Clone, Debug)]
pub struct Variant {
    pub structure: &'static str,
    /// The structure's name, with its switches' values when it has any.
    pub label: String,
    pub plant: Plant,
    pub switches: Vec<(String, String)>,
    pub params: Vec<Bounded>,
    /// The study's table with the switches, defaults and removals applied.
    base: toml::Table,
    /// The study's own value of each parameter in the unit box (clamped into it).
    start: Vec<f64>,
    /// F_s / F_c held at the study's ratio when the ratio is not fitted.
    held_ratio: Option<f64>,
}

/// A structure that is not fitted, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Skipped {
    pub structure: String,
    pub why: String,
}

/// The settings of the study's `[calibration]` that shape the structures.
struct Shape<'a> {
    only: Option<&'a [String]>,
    bounds: &'a std::collections::BTreeMap<String, [f64; 2]>,
}

/// The bounds of `p`: the study's `[calibration.bounds]` (inside the physical range),
/// else the documented physical range, else the row's own.
fn bounded(p: &ParamDef, shape: &Shape, source: &std::path::Path) -> Result<Bounded, CalibrateError> {
    let physical: Option<&PhysicalRange> = range_of(p.name).or_else(|| range_of(split_index(p.name).0));
    let (mut lo, mut hi, unit, mut why) = match physical {
        Some(r) => (r.lo, r.hi, r.unit.to_string(), r.source.to_string()),
        None => (
            p.fallback.0,
            p.fallback.1,
            p.fallback.2.to_string(),
            p.fallback.3.to_string(),
        ),
    };
    if let Some(&[a, b]) = shape.bounds.get(p.name) {
        if !(a.is_finite() && b.is_finite() && lo <= a && a < b && b <= hi) {
            return Err(settings(
                format!("{}: calibration.bounds.\"{}\"", source.display(), p.name),
                format!(
                    "[{a}, {b}] is not a range inside the parameter's range [{lo}, {hi}] {unit} ({why}); give lo < hi within it"
                ),
            ));
        }
        (lo, hi) = (a, b);
        why = format!("[calibration.bounds], inside {why}");
    }
    Ok(Bounded {
        name: p.name.to_string(),
        unit,
        lo,
        hi,
        source: why,
        log: lo > 0.0 && hi / lo > 10.0,
        def: *p,
    })
}

/// Applies `e` to a structure being built; `Err` says why the study does not accept
/// it. `choices` collects the switches.
fn apply_element(
    e: &Element,
    table: &mut toml::Table,
    params: &mut Vec<ParamDef>,
    choices: &mut Vec<(&'static str, &'static [&'static str])>,
    source: &std::path::Path,
) -> Result<(), String> {
    // the key is accepted when the study with it (at the study's value, else a
    // middle one) deserialises and validates
    let accepts = |t: &toml::Table, key: &str| -> Result<(), String> {
        match study_of(t, source) {
            Ok(_) => Ok(()),
            Err(Ok(why)) => {
                let why = why.split(", expected").next().unwrap_or(&why).to_string();
                Err(format!("this build's studies have no `{key}` ({why})"))
            }
            Err(Err(e)) => Err(format!("the study with `{key}` does not validate: {e}")),
        }
    };
    match e {
        Element::Fit(p) => {
            let mut t = table.clone();
            // probe with the study's value, else the middle of the row's range
            let v = number_at(&t, p.name).unwrap_or(0.5 * (p.fallback.0 + p.fallback.1));
            match p.edit {
                Edit::Field => set_at(&mut t, p.name, toml::Value::Float(v), p.array_len)?,
                Edit::BreakawayRatio => {
                    if number_at(&t, "friction.coulomb_n").is_none() {
                        return Err("the study has no [friction]".into());
                    }
                }
                Edit::ForwardEfficiency => {
                    if number_at(&t, "friction.forward_efficiency").is_none() {
                        return Err("the study gives no friction.forward_efficiency".into());
                    }
                }
            }
            accepts(&t, p.name)?;
            *table = t;
            params.push(*p);
        }
        Element::OneOf(alternatives) => {
            let mut whys = Vec::new();
            for alt in alternatives.iter() {
                let (mut t, mut ps, mut cs) = (table.clone(), params.clone(), choices.clone());
                let r = alt
                    .iter()
                    .try_for_each(|e| apply_element(e, &mut t, &mut ps, &mut cs, source))
                    .and_then(|()| match study_of(&t, source) {
                        Ok(_) => Ok(()),
                        Err(Ok(why)) => Err(why),
                        Err(Err(e)) => Err(e.to_string()),
                    });
                match r {
                    Ok(()) => {
                        (*table, *params, *choices) = (t, ps, cs);
                        return Ok(());
                    }
                    Err(why) => whys.push(why),
                }
            }
            return Err(whys.join("; "));
        }
        Element::Choice(key, values) => {
            let mut t = table.clone();
            let v: toml::Value = toml::from_str::<toml::Table>(&format!("v = {}", values[0]))
                .map_err(|e| e.to_string())?["v"]
                .clone();
            set_at(&mut t, key, v, 0)?;
            accepts(&t, key)?;
            choices.push((key, values));
        }
        Element::Default(key, literal) => {
            if number_at(table, key).is_none() && !has_key(table, key) {
                let v: toml::Value = toml::from_str::<toml::Table>(&format!("v = {literal}"))
                    .map_err(|e| e.to_string())?["v"]
                    .clone();
                set_at(table, key, v, 0)?;
            }
        }
        Element::Remove(key) => remove_at(table, key),
    }
    Ok(())
}

fn has_key(table: &toml::Table, key: &str) -> bool {
    let mut parts = key.split('.');
    let Some(first) = parts.next() else {
        return false;
    };
    let mut v = match table.get(first) {
        Some(v) => v,
        None => return false,
    };
    for p in parts {
        match v.get(p) {
            Some(n) => v = n,
            None => return false,
        }
    }
    true
}

/// The variants of one structure, or why the study does not accept it.
fn resolve(
    s: &StructureDef,
    study: &Study,
    shape: &Shape,
    table: &toml::Table,
) -> Result<Result<Vec<Variant>, String>, CalibrateError> {
    if s.plant == Plant::Coupled {
        if let Err(why) = plant_available(s.plant) {
            return Ok(Err(why.to_string()));
        }
    }
    let mut elements: Vec<Element> = structures::BASE.to_vec();
    let mut left_out = Vec::new();
    if s.union {
        for other in STRUCTURES.iter().filter(|o| !o.union && !o.adds.is_empty()) {
            match resolve(other, study, shape, table)? {
                Ok(_) => elements.extend_from_slice(other.adds),
                Err(_) => left_out.push(other.name),
            }
        }
        if elements.len() == structures::BASE.len() {
            return Ok(Err("no candidate element is available in this build".into()));
        }
    } else {
        elements.extend_from_slice(s.adds);
    }
    let mut t = table.clone();
    let (mut defs, mut choices) = (Vec::new(), Vec::new());
    for e in &elements {
        if let Err(why) = apply_element(e, &mut t, &mut defs, &mut choices, &study.source) {
            return Ok(Err(why));
        }
    }
    // a breakaway ratio left out of the fit is held at the study's, so that F_s
    // follows a fitted F_c
    let mut held_ratio = None;
    if let Some(only) = shape.only {
        if defs
            .iter()
            .any(|p| p.edit == Edit::BreakawayRatio && !only.iter().any(|n| n == p.name))
        {
            held_ratio = match (
                number_at(&t, "friction.breakaway_n"),
                number_at(&t, "friction.coulomb_n"),
            ) {
                (Some(b), Some(c)) if c > 0.0 => Some((b / c).max(1.0)),
                _ => None,
            };
        }
        defs.retain(|p| only.iter().any(|n| n == p.name));
    }
    let params: Vec<Bounded> = defs
        .iter()
        .map(|p| bounded(p, shape, &study.source))
        .collect::<Result<_, _>>()?;
    if params.len() > optimise::MAX_DIMENSIONS {
        return Err(settings(
            format!("structure {}", s.name),
            format!(
                "{} parameters; at most {}",
                params.len(),
                optimise::MAX_DIMENSIONS
            ),
        ));
    }
    // one variant per combination of the switches' values
    let mut combos: Vec<Vec<(&str, &str)>> = vec![Vec::new()];
    for (key, values) in &choices {
        combos = combos
            .into_iter()
            .flat_map(|c| {
                values.iter().map(move |v| {
                    let mut c = c.clone();
                    c.push((*key, *v));
                    c
                })
            })
            .collect();
    }
    let mut out = Vec::new();
    for combo in combos {
        let mut base = t.clone();
        for (key, literal) in &combo {
            let v = toml::from_str::<toml::Table>(&format!("v = {literal}")).expect("a literal")["v"].clone();
            set_at(&mut base, key, v, 0).map_err(|m| settings(format!("structure {}", s.name), m))?;
        }
        let start = params.iter().map(|p| p.to_unit(start_value(&base, p))).collect();
        let mut label = s.name.to_string();
        if !combo.is_empty() {
            let sw: Vec<String> = combo.iter().map(|(k, v)| format!("{k} = {v}")).collect();
            label = format!("{label} ({})", sw.join(", "));
        }
        if !left_out.is_empty() {
            label = format!("{label} [without {}]", left_out.join(", "));
        }
        out.push(Variant {
            structure: s.name,
            label,
            plant: s.plant,
            switches: combo
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            params: params.clone(),
            base,
            start,
            held_ratio,
        });
    }
    Ok(Ok(out))
}

/// The study's own value of a parameter (its range's middle when the study has none).
fn start_value(t: &toml::Table, p: &Bounded) -> f64 {
    let mid = 0.5 * (p.lo + p.hi);
    match p.def.edit {
        Edit::Field => number_at(t, &p.name).unwrap_or(mid),
        Edit::BreakawayRatio => match (
            number_at(t, "friction.breakaway_n"),
            number_at(t, "friction.coulomb_n"),
        ) {
            (Some(s), Some(c)) if c > 0.0 => s / c,
            _ => mid,
        },
        Edit::ForwardEfficiency => number_at(t, "friction.forward_efficiency").unwrap_or(mid),
    }
}

/// The variant's table with `values` (one per parameter, in its unit) applied.
fn edited(v: &Variant, values: &[f64]) -> Result<toml::Table, String> {
    let mut t = v.base.clone();
    for (p, &x) in v.params.iter().zip(values) {
        if p.def.edit == Edit::Field {
            set_at(&mut t, &p.name, toml::Value::Float(x), p.def.array_len)?;
        }
    }
    if let Some(r) = v.held_ratio {
        let c = number_at(&t, "friction.coulomb_n").ok_or("the study has no friction.coulomb_n")?;
        set_at(&mut t, "friction.breakaway_n", toml::Value::Float(r * c), 0)?;
    }
    for (p, &x) in v.params.iter().zip(values) {
        match p.def.edit {
            Edit::Field => {}
            Edit::BreakawayRatio => {
                let c = number_at(&t, "friction.coulomb_n").ok_or("the study has no friction.coulomb_n")?;
                set_at(&mut t, "friction.breakaway_n", toml::Value::Float(x * c), 0)?;
            }
            Edit::ForwardEfficiency => {
                set_at(&mut t, "friction.forward_efficiency", toml::Value::Float(x), 0)?;
                let b = backdrive_of(x, structures::FIXED_LEAD_ANGLE_DEG);
                set_at(&mut t, "friction.backdrive_efficiency", toml::Value::Float(b), 0)?;
            }
        }
    }
    Ok(t)
}

// ---------------------------------------------------------------------------------
// The plants
// ---------------------------------------------------------------------------------

/// Whether `plant` is in this build.
fn plant_available(plant: Plant) -> Result<(), &'static str> {
    match plant {
        Plant::Decoupled => Ok(()),
        Plant::Coupled => Ok(()),
    }
}

/// The PI and the SMC run of `study` on `plant`: their metrics and facts.
fn paper_runs(study: &Study, plant: Plant) -> Result<[(RunMetrics, Facts); 2], String> {
    plant_available(plant)?;
    if plant == Plant::Coupled {
        let runs = crate::analysis::coupled::paper_runs_coupled(study).map_err(|e| e.to_string())?;
        let one = |r: crate::analysis::coupled::CoupledRun| {
            let f = calibration::facts(&r.trace);
            (r.metrics, f)
        };
        return Ok([one(runs.pi), one(runs.smc)]);
    }
    let sp = study.setpoints().map_err(|e| e.to_string())?;
    let pick = |law: Law| {
        study
            .paper_controller(law)
            .ok_or_else(|| format!("the study has no {} controller", law.name()))
    };
    let (pi, smc) = (pick(Law::Pi)?, pick(Law::Smc)?);
    let run = |c| {
        let (m, tr) = kernel::simulate::<f64>(&study.scenario(c), &sp, Record::Every);
        let f = calibration::facts(&tr);
        (m, f)
    };
    let (a, b) = rayon::join(|| run(pi), || run(smc));
    Ok([a, b])
}

// ---------------------------------------------------------------------------------
// The objective
// ---------------------------------------------------------------------------------

/// The ten targets' figures (units in [`TARGETS`]), their objective terms (before
/// weights) and whether each is met.
#[derive(Clone, Debug, PartialEq)]
pub struct Scored {
    pub figures: [f64; 10],
    pub terms: [f64; 10],
    pub met: [bool; 10],
    pub checks: Vec<TargetCheck>,
}

/// The figures and terms of a PI and an SMC run against the paper.
pub fn score(
    paper: &PaperFigures,
    pi: (&RunMetrics, &Facts),
    smc: (&RunMetrics, &Facts),
    count_mm: f64,
) -> Scored {
    let (pm, pf) = pi;
    let (sm, sf) = smc;
    let floor = 6.0 * count_mm;
    let rel = |m: f64, p: f64| ((m - p) / p).powi(2);
    // "practically the same": the excess of the difference over its allowance,
    // relative to the larger value (or the floor)
    let same = |a: f64, b: f64| {
        let allowance = (QUALITATIVE_TOLERANCE * a.max(b)).max(floor);
        ((a - b).abs() - allowance).max(0.0) / a.max(b).max(floor)
    };
    let upper = paper.pi_peak_leg_error_mm;
    let figures = [
        pm.mean_abs_error_sum_mm,
        sm.mean_abs_error_sum_mm,
        pm.mean_power_w,
        sm.mean_power_w,
        pf.first_hold_mm - sf.first_hold_mm,
        pf.holds_mm - sf.holds_mm,
        pf.upper_mm - pf.lower_mm.abs(),
        pf.upper_mm,
        pf.lower_mm,
        sf.peak_moving_mm,
    ];
    let terms = [
        rel(pm.mean_abs_error_sum_mm, paper.pi_mean_abs_error_sum_mm),
        rel(sm.mean_abs_error_sum_mm, paper.smc_mean_abs_error_sum_mm),
        rel(pm.mean_power_w, paper.pi_mean_power_w),
        rel(sm.mean_power_w, paper.smc_mean_power_w),
        same(pf.first_hold_mm, sf.first_hold_mm).powi(2),
        same(pf.holds_mm, sf.holds_mm).powi(2),
        ((pf.lower_mm.abs() - pf.upper_mm).max(0.0) / upper).powi(2),
        rel(pf.upper_mm, upper),
        rel(pf.lower_mm, calibration::PAPER_PI_LOWER_MM),
        ((sf.peak_moving_mm - paper.smc_peak_leg_error_mm).max(0.0) / paper.smc_peak_leg_error_mm).powi(2),
    ];
    let checks = calibration::targets(paper, pi, smc, count_mm);
    let met = std::array::from_fn(|i| checks[i].met);
    Scored {
        figures,
        terms,
        met,
        checks,
    }
}

/// One evaluation of a point.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub objective: f64,
    /// `None`: infeasible, with the reason.
    pub scored: Result<Scored, String>,
}

/// Everything an evaluation needs besides the point.
struct Problem<'a> {
    study: &'a Study,
    paper: PaperFigures,
    count_mm: f64,
    weights: [f64; 10],
    evaluations: AtomicU64,
}

impl Problem<'_> {
    fn evaluate(&self, v: &Variant, values: &[f64]) -> Evaluation {
        self.evaluations.fetch_add(1, Ordering::Relaxed);
        let infeasible = |why: String| Evaluation {
            objective: INFEASIBLE,
            scored: Err(why),
        };
        let table = match edited(v, values) {
            Ok(t) => t,
            Err(why) => return infeasible(why),
        };
        let study = match study_of(&table, &self.study.source) {
            Ok(s) => s,
            Err(Ok(why)) => return infeasible(why),
            Err(Err(e)) => return infeasible(e.to_string()),
        };
        let mut e = self.evaluate_study(&study, v.plant);
        // the values the fit does not set directly but derives (the screw's two
        // efficiencies) must lie in their documented ranges too: their normalised
        // distance outside, squared and weighted, is added as a measured inequality,
        // so that the fit is steered back into the ranges rather than walled off
        if e.scored.is_ok() {
            e.objective += DERIVED_RANGE_WEIGHT * derived_violation(&study);
        }
        e
    }

    fn evaluate_study(&self, study: &Study, plant: Plant) -> Evaluation {
        let runs = match paper_runs(study, plant) {
            Ok(r) => r,
            Err(why) => {
                return Evaluation {
                    objective: INFEASIBLE,
                    scored: Err(why),
                }
            }
        };
        if runs.iter().any(|(m, _)| m.diverged) {
            return Evaluation {
                objective: INFEASIBLE,
                scored: Err("a run diverged".into()),
            };
        }
        let s = score(
            &self.paper,
            (&runs[0].0, &runs[0].1),
            (&runs[1].0, &runs[1].1),
            self.count_mm,
        );
        let objective: f64 = s.terms.iter().zip(&self.weights).map(|(t, w)| t * w).sum();
        if !objective.is_finite() {
            return Evaluation {
                objective: INFEASIBLE,
                scored: Err("a target's figure is not finite".into()),
            };
        }
        Evaluation {
            objective,
            scored: Ok(s),
        }
    }
}

// ---------------------------------------------------------------------------------
// The result
// ---------------------------------------------------------------------------------

/// A fitted parameter at the best point.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FittedValue {
    pub parameter: String,
    pub unit: String,
    pub value: f64,
    /// The study's own value (the start of restart 0), when it has one.
    pub study_value: Option<f64>,
    pub lo: f64,
    pub hi: f64,
    pub source: String,
    pub log_scaled: bool,
    /// `lower` or `upper` when the value sits on a bound: the fit wants to leave the
    /// range.
    pub at_bound: Option<String>,
}

/// One target at a point.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TargetAt {
    pub id: String,
    pub target: String,
    pub paper: String,
    pub model: String,
    pub met: bool,
    pub judged_by: String,
    /// The figure the sensitivities move ([`TARGETS`]' unit).
    pub figure: f64,
    pub figure_unit: String,
    /// The objective's term, weighted.
    pub weighted_term: f64,
}

/// How one restart went.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RestartRun {
    /// Where the restart started: the study's values or base's best point (restart 0),
    /// or round the best point so far.
    pub start: String,
    pub start_objective: f64,
    pub objective: f64,
    pub evaluations_count: usize,
    pub converged: bool,
}

/// The fit of one structure (one value of each switch).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StructureFit {
    pub structure: String,
    pub label: String,
    pub what: String,
    pub plant: Plant,
    pub switches: Vec<(String, String)>,
    pub objective: f64,
    pub feasible: bool,
    pub met_count: usize,
    pub of_count: usize,
    pub missed: Vec<String>,
    pub parameters: Vec<FittedValue>,
    pub targets: Vec<TargetAt>,
    pub restarts: Vec<RestartRun>,
    pub evaluations_count: usize,
}

/// Which targets the evaluated points meet together.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Compatibility {
    /// Feasible points evaluated, over every restart of every structure.
    pub points_count: usize,
    pub infeasible_points_count: usize,
    /// Per target (in [`TARGETS`] order), the points that meet it.
    pub met_alone_count: Vec<usize>,
    /// `[a][b]`: the points that meet both target a and target b.
    pub met_together_count: Vec<Vec<usize>>,
    /// Pairs each met somewhere but never by one point: they trade against each other.
    pub trade_offs: Vec<[String; 2]>,
    /// The largest set of targets one point meets, and that point (the lowest
    /// objective among those that meet as many).
    pub largest_set: Vec<String>,
    pub largest_set_structure: Option<String>,
    pub largest_set_point: Vec<(String, f64)>,
}

/// Each target's figure moved by each parameter at a structure's best point.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SensitivityMatrix {
    pub structure: String,
    /// The move: this fraction of each parameter's range, each way.
    pub fraction_of_range: f64,
    pub parameters: Vec<String>,
    /// The move of each parameter in its unit (smaller where a bound cuts it).
    pub minus_step: Vec<f64>,
    pub plus_step: Vec<f64>,
    pub targets: Vec<String>,
    pub target_units: Vec<String>,
    /// The figures at the best point.
    pub at_best: Vec<f64>,
    /// `[parameter][target]`: the figure's change for the move down and up (`None`:
    /// the moved point is infeasible).
    pub minus_change: Vec<Vec<Option<f64>>>,
    pub plus_change: Vec<Vec<Option<f64>>>,
}

/// The whole calibration, as `calibration.json` holds it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CalibrationResult {
    pub study: String,
    pub seed: u32,
    pub evaluations_per_restart: u64,
    pub restarts: u64,
    pub weights: Vec<(String, f64)>,
    /// The study as written: its objective and targets met.
    pub as_written_objective: f64,
    pub as_written_met_count: usize,
    pub structures: Vec<StructureFit>,
    pub skipped: Vec<Skipped>,
    /// The structure (label) with the lowest objective.
    pub best: Option<String>,
    pub compatibility: Compatibility,
    pub sensitivity: Option<SensitivityMatrix>,
    pub evaluations_count: u64,
}

/// One recorded evaluation: which variant, the point, its objective and met mask.
struct Point {
    variant: usize,
    values: Vec<f64>,
    objective: f64,
    feasible: bool,
    mask: u16,
}

fn mask_of(met: &[bool; 10]) -> u16 {
    met.iter()
        .enumerate()
        .filter(|(_, m)| **m)
        .fold(0, |a, (i, _)| a | 1 << i)
}

/// The settings in force: the request, else the study's `[calibration]`, else the
/// defaults; checked.
pub struct Plan {
    pub structures: Vec<String>,
    pub evaluations: u64,
    pub restarts: u64,
    pub seed: u32,
    pub weights: [f64; 10],
}

/// The paper's figures of a study that has them and a PI and an SMC controller.
fn paper_of(study: &Study) -> Result<PaperFigures, CalibrateError> {
    let Some(paper) = study.paper.clone() else {
        return Err(settings(
            study.source.display().to_string(),
            "the study has no [paper] table, so there is nothing to calibrate to; add the paper's figures (see studies/paper.toml)",
        ));
    };
    for law in [Law::Pi, Law::Smc] {
        if study.paper_controller(law).is_none() {
            return Err(settings(
                study.source.display().to_string(),
                format!(
                    "the study has no {} controller; the targets compare a PI and an SMC run",
                    law.name()
                ),
            ));
        }
    }
    Ok(paper)
}

/// The plan for `study` under `req`, its counts checked against the memory budget.
pub fn plan(study: &Study, req: &Request) -> Result<Plan, CalibrateError> {
    paper_of(study)?;
    let cal = study.calibration_settings().cloned().unwrap_or_default();
    let file = study.source.display().to_string();
    let (names, from) = match (&req.structures, &cal.structures) {
        (Some(s), _) => (s.clone(), "--structures".to_string()),
        (None, Some(s)) => (s.clone(), format!("{file}: calibration.structures")),
        (None, None) => (
            STRUCTURES.iter().map(|s| s.name.to_string()).collect(),
            String::new(),
        ),
    };
    let known: Vec<&str> = STRUCTURES.iter().map(|s| s.name).collect();
    if names.is_empty() {
        return Err(settings(
            from,
            format!("name at least one structure: {}", known.join(", ")),
        ));
    }
    for (i, n) in names.iter().enumerate() {
        if structures::structure(n).is_none() {
            return Err(settings(
                from,
                format!(
                    "`{n}` is not a model structure; give some of {}",
                    known.join(", ")
                ),
            ));
        }
        if names[..i].contains(n) {
            return Err(settings(
                from,
                format!("`{n}` is named twice; name each structure once"),
            ));
        }
    }
    let count = |flag: &str, key: &str, r: Option<u64>, c: Option<u64>, default: u64, max: u64| {
        let (v, what) = match (r, c) {
            (Some(v), _) => (v, format!("{flag} {v}")),
            (None, Some(v)) => (v, format!("{file}: calibration.{key} = {v}")),
            (None, None) => (default, String::new()),
        };
        if !(1..=max).contains(&v) {
            return Err(settings(
                what,
                format!(
                    "give a whole number from 1 to {} (default {default})",
                    crate::study::budget::thousands(max)
                ),
            ));
        }
        Ok(v)
    };
    let evaluations = count(
        "--evaluations",
        "evaluations",
        req.evaluations,
        cal.evaluations,
        DEFAULT_EVALUATIONS,
        MAX_EVALUATIONS,
    )?;
    let restarts = count(
        "--restarts",
        "restarts",
        req.restarts,
        cal.restarts,
        DEFAULT_RESTARTS,
        MAX_RESTARTS,
    )?;
    let mut weights = [1.0; 10];
    for (id, w) in &cal.weights {
        let Some(i) = TARGETS.iter().position(|t| t.0 == id) else {
            return Err(settings(
                format!("{file}: calibration.weights.{id}"),
                format!(
                    "not a target; the targets are {}",
                    TARGETS.iter().map(|t| t.0).collect::<Vec<_>>().join(", ")
                ),
            ));
        };
        if !(w.is_finite() && *w >= 0.0) {
            return Err(settings(
                format!("{file}: calibration.weights.{id}"),
                format!("{w} is not a weight; give 0 or a positive number (1 by default)"),
            ));
        }
        weights[i] = *w;
    }
    let params = structures::all_parameters();
    for (field, names) in [
        ("parameters", cal.parameters.clone().unwrap_or_default()),
        ("bounds", cal.bounds.keys().cloned().collect()),
    ] {
        for n in names {
            if !params.iter().any(|p| p.name == n) {
                return Err(settings(
                    format!("{file}: calibration.{field}: `{n}`"),
                    format!(
                        "not a parameter any structure fits; the parameters are {}",
                        params.iter().map(|p| p.name).collect::<Vec<_>>().join(", ")
                    ),
                ));
            }
        }
    }
    // memory: every evaluation's record, and the traces of the runs in flight
    let per_eval = 8 * (params.len() as u64 + 4) + 64;
    let trace_bytes = (std::mem::size_of::<crate::kernel::TraceStep>() as u64)
        .saturating_mul(study.control_steps().saturating_add(1));
    let in_flight = 2 * rayon::current_num_threads() as u64 * trace_bytes;
    let variants = names.len() as u64 * 3;
    let total = evaluations.saturating_mul(restarts).saturating_mul(variants);
    crate::study::budget::check(
        crate::study::budget::Need::new(
            format!("--evaluations {evaluations} with --restarts {restarts}"),
            total,
            "evaluation",
            per_eval,
        )
        .per_flag_unit(restarts.saturating_mul(variants), false)
        .plus_fixed(in_flight),
    )?;
    Ok(Plan {
        structures: names,
        evaluations,
        restarts,
        seed: req.seed.or(cal.seed).unwrap_or(study.seed),
        weights,
    })
}

/// One line of progress: `done` evaluations of about `total`.
pub type ProgressFn<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// Fits every structure of `plan` to the paper's targets.
pub fn calibrate(
    study: &Study,
    plan: &Plan,
    progress: ProgressFn,
) -> Result<CalibrationResult, CalibrateError> {
    use rayon::prelude::*;
    let paper = paper_of(study)?;
    let cal = study.calibration_settings().cloned().unwrap_or_default();
    let shape = Shape {
        only: cal.parameters.as_deref(),
        bounds: &cal.bounds,
    };
    let table = study.written_table();
    let mut variants = Vec::new();
    let mut skipped = Vec::new();
    let mut whats = Vec::new();
    for name in &plan.structures {
        let s = structures::structure(name).expect("checked by the plan");
        match resolve(s, study, &shape, &table)? {
            Ok(vs) => {
                for v in vs {
                    whats.push(s.what);
                    variants.push(v);
                }
            }
            Err(why) => skipped.push(Skipped {
                structure: s.name.into(),
                why: format!("not available in this build: {why}"),
            }),
        }
    }
    let problem = Problem {
        study,
        paper,
        count_mm: study.geometry.stroke_m() * 1e3 / ((1u64 << study.sensor_bits) - 1) as f64,
        weights: plan.weights,
        evaluations: AtomicU64::new(0),
    };
    let mut as_written = problem.evaluate_study(study, Plant::Decoupled);
    if as_written.scored.is_ok() {
        as_written.objective += DERIVED_RANGE_WEIGHT * derived_violation(study);
    }
    let total = variants.len() as u64 * plan.restarts * plan.evaluations;
    // base first; every other structure then starts from base's best point
    let (first, then): (Vec<usize>, Vec<usize>) =
        (0..variants.len()).partition(|&i| variants[i].structure == "base");
    let mut runs: Vec<Option<VariantRuns>> = (0..variants.len()).map(|_| None).collect();
    for (i, r) in first
        .par_iter()
        .map(|&vi| {
            (
                vi,
                fit_variant(&problem, &variants[vi], vi, None, plan, total, progress),
            )
        })
        .collect::<Vec<_>>()
    {
        runs[i] = Some(r);
    }
    let base_best: Option<(Vec<(&Bounded, f64)>, String)> = first.first().map(|&bi| {
        let r = runs[bi].as_ref().expect("fitted above");
        let v = &variants[bi];
        (
            v.params.iter().zip(r.best.iter().copied()).collect(),
            v.label.clone(),
        )
    });
    for (i, r) in then
        .par_iter()
        .map(|&vi| {
            let nested = base_best.as_ref().map(|(values, label)| {
                (
                    nested_start(&variants[vi], values, &table),
                    format!("the best point of {label}"),
                )
            });
            (
                vi,
                fit_variant(&problem, &variants[vi], vi, nested, plan, total, progress),
            )
        })
        .collect::<Vec<_>>()
    {
        runs[i] = Some(r);
    }
    let runs: Vec<(RestartRun, Vec<f64>, Vec<Point>)> = runs
        .into_iter()
        .flat_map(|r| {
            let r = r.expect("every variant is fitted");
            r.restarts
        })
        .collect();
    // the best of each variant's restarts (the first on ties)
    let mut fits = Vec::new();
    let mut best_points: Vec<Vec<f64>> = Vec::new();
    let mut records: Vec<Point> = Vec::new();
    let mut runs = runs.into_iter();
    for (vi, v) in variants.iter().enumerate() {
        let mine: Vec<(RestartRun, Vec<f64>, Vec<Point>)> =
            runs.by_ref().take(plan.restarts as usize).collect();
        let (bi, _) = mine
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .0.objective.total_cmp(&b.1 .0.objective).then(a.0.cmp(&b.0)))
            .expect("at least one restart");
        let u = mine[bi].1.clone();
        let values: Vec<f64> = v.params.iter().zip(&u).map(|(p, &x)| p.to_value(x)).collect();
        let e = problem.evaluate(v, &values);
        fits.push(fit_of(v, whats[vi], &values, &e, &plan.weights, &mine));
        best_points.push(values);
        for (_, _, r) in mine {
            records.extend(r);
        }
    }
    let best = fits
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.objective.total_cmp(&b.1.objective).then(a.0.cmp(&b.0)))
        .map(|(i, _)| i);
    let compatibility = compatibility(&records, &variants);
    // sensitivities at the best point of base (else of the first structure fitted)
    let at = variants
        .iter()
        .position(|v| v.structure == "base")
        .or(if variants.is_empty() { None } else { Some(0) });
    let sensitivity = at.map(|i| sensitivity(&problem, &variants[i], &best_points[i]));
    Ok(CalibrationResult {
        study: study.name.clone(),
        seed: plan.seed,
        evaluations_per_restart: plan.evaluations,
        restarts: plan.restarts,
        weights: TARGETS
            .iter()
            .zip(plan.weights)
            .map(|(t, w)| (t.0.to_string(), w))
            .collect(),
        as_written_objective: as_written.objective,
        as_written_met_count: as_written
            .scored
            .as_ref()
            .map_or(0, |s| s.met.iter().filter(|m| **m).count()),
        structures: fits,
        skipped,
        best: best.map(|i| variants[i].label.clone()),
        compatibility,
        sensitivity,
        evaluations_count: problem.evaluations.load(Ordering::Relaxed),
    })
}

/// The restarts of one variant: (its run, its best point in the unit box, every point
/// evaluated), and the best point over all of them.
struct VariantRuns {
    restarts: Vec<(RestartRun, Vec<f64>, Vec<Point>)>,
    best: Vec<f64>,
}

/// The start of a structure nested on base: base's best value of every parameter the
/// two share; each parameter base does not fit starts at the study's value when the
/// study gives one, else at the in-range value nearest zero (the element absent, or as
/// near to absent as its range allows), so that the first point evaluated is base's
/// best wherever the structure can express it.
fn nested_start(v: &Variant, base: &[(&Bounded, f64)], study: &toml::Table) -> Vec<f64> {
    v.params
        .iter()
        .zip(&v.start)
        .map(|(p, &own)| match base.iter().find(|(q, _)| q.name == p.name) {
            // the same coordinate where the box is the same, so that the point is
            // base's to the last bit
            Some((q, u)) if q.lo == p.lo && q.hi == p.hi && q.log == p.log => *u,
            Some((q, u)) => p.to_unit(q.to_value(*u)),
            // the study as written, not the variant's table (which holds a value for
            // every fitted key so that it validates)
            None if has_start(study, p) => own,
            None => p.to_unit(0.0f64.clamp(p.lo, p.hi)),
        })
        .collect()
}

/// Nelder–Mead restarted `plan.restarts` times on one variant. Restart 0 starts from
/// `nested` (a start and what it is) or else the study's values; restart `r ≥ 1` from
/// the best point so far moved by the seeded quasi-random offset
/// `RESTART_SPREAD × (q − ½)` per coordinate (clamped into the box), with a fresh
/// simplex: a restart escapes the collapse of the previous simplex and searches
/// round the best point, never starting worse than a point already tried.
fn fit_variant(
    problem: &Problem,
    v: &Variant,
    vi: usize,
    nested: Option<(Vec<f64>, String)>,
    plan: &Plan,
    total: u64,
    progress: ProgressFn,
) -> VariantRuns {
    let n = v.params.len();
    let (first, first_what) = nested.unwrap_or_else(|| (v.start.clone(), "the study's values".into()));
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut restarts = Vec::new();
    for r in 0..plan.restarts {
        let start = match (&best, r) {
            (Some((_, b)), r) if r > 0 => {
                let q = optimise::start(r - 1, n, plan.seed);
                b.iter()
                    .zip(q)
                    .map(|(x, q)| (x + RESTART_SPREAD * (q - 0.5)).clamp(0.0, 1.0))
                    .collect()
            }
            _ => first.clone(),
        };
        let mut records = Vec::new();
        let mut f = |u: &[f64]| {
            let values: Vec<f64> = v.params.iter().zip(u).map(|(p, &x)| p.to_value(x)).collect();
            let e = problem.evaluate(v, &values);
            let mask = e.scored.as_ref().map_or(0, |s| mask_of(&s.met));
            records.push(Point {
                variant: vi,
                values,
                objective: e.objective,
                feasible: e.scored.is_ok(),
                mask,
            });
            progress(problem.evaluations.load(Ordering::Relaxed), total);
            e.objective
        };
        let m = optimise::minimise(
            &mut f,
            &start,
            NelderMead {
                max_evaluations: plan.evaluations as usize,
                ..NelderMead::default()
            },
        );
        let start_objective = records.first().map_or(f64::NAN, |p| p.objective);
        if best.as_ref().is_none_or(|(f, _)| m.f < *f) {
            best = Some((m.f, m.x.clone()));
        }
        restarts.push((
            RestartRun {
                start: if r == 0 {
                    first_what.clone()
                } else {
                    format!("round the best point so far (offset {})", r - 1)
                },
                start_objective,
                objective: m.f,
                evaluations_count: m.evaluations,
                converged: m.converged,
            },
            m.x,
            records,
        ));
    }
    VariantRuns {
        restarts,
        best: best.map_or_else(|| first.clone(), |b| b.1),
    }
}

fn fit_of(
    v: &Variant,
    what: &str,
    values: &[f64],
    e: &Evaluation,
    weights: &[f64; 10],
    runs: &[(RestartRun, Vec<f64>, Vec<Point>)],
) -> StructureFit {
    let parameters = v
        .params
        .iter()
        .zip(values)
        .map(|(p, &x)| {
            let tol = ON_BOUND * (p.hi - p.lo);
            FittedValue {
                parameter: p.name.clone(),
                unit: p.unit.clone(),
                value: x,
                study_value: has_start(&v.base, p).then(|| start_value(&v.base, p)),
                lo: p.lo,
                hi: p.hi,
                source: p.source.clone(),
                log_scaled: p.log,
                at_bound: if x <= p.lo + tol {
                    Some("lower".into())
                } else if x >= p.hi - tol {
                    Some("upper".into())
                } else {
                    None
                },
            }
        })
        .collect();
    let targets: Vec<TargetAt> = match &e.scored {
        Ok(s) => s
            .checks
            .iter()
            .enumerate()
            .map(|(i, c)| TargetAt {
                id: TARGETS[i].0.into(),
                target: c.target.clone(),
                paper: c.paper.clone(),
                model: c.model.clone(),
                met: c.met,
                judged_by: c.judged_by.clone(),
                figure: s.figures[i],
                figure_unit: TARGETS[i].2.into(),
                weighted_term: s.terms[i] * weights[i],
            })
            .collect(),
        Err(_) => Vec::new(),
    };
    let met_count = targets.iter().filter(|t| t.met).count();
    StructureFit {
        structure: v.structure.into(),
        label: v.label.clone(),
        what: what.into(),
        plant: v.plant,
        switches: v.switches.clone(),
        objective: e.objective,
        feasible: e.scored.is_ok(),
        met_count,
        of_count: TARGETS.len(),
        missed: match &e.scored {
            Ok(_) => targets
                .iter()
                .filter(|t| !t.met)
                .map(|t| t.target.clone())
                .collect(),
            Err(why) => vec![format!("every target: the best point is infeasible ({why})")],
        },
        parameters,
        targets,
        restarts: runs.iter().map(|r| r.0.clone()).collect(),
        evaluations_count: runs.iter().map(|r| r.0.evaluations_count).sum(),
    }
}

/// Whether the study itself gives parameter `p` (rather than the range's middle).
fn has_start(t: &toml::Table, p: &Bounded) -> bool {
    match p.def.edit {
        Edit::Field => number_at(t, &p.name).is_some(),
        Edit::BreakawayRatio => number_at(t, "friction.breakaway_n").is_some(),
        Edit::ForwardEfficiency => number_at(t, "friction.forward_efficiency").is_some(),
    }
}

fn compatibility(records: &[Point], variants: &[Variant]) -> Compatibility {
    let feasible: Vec<&Point> = records.iter().filter(|r| r.feasible).collect();
    let n = TARGETS.len();
    let bit = |m: u16, i: usize| m & (1 << i) != 0;
    let alone: Vec<usize> = (0..n)
        .map(|i| feasible.iter().filter(|r| bit(r.mask, i)).count())
        .collect();
    let together: Vec<Vec<usize>> = (0..n)
        .map(|a| {
            (0..n)
                .map(|b| {
                    feasible
                        .iter()
                        .filter(|r| bit(r.mask, a) && bit(r.mask, b))
                        .count()
                })
                .collect()
        })
        .collect();
    let mut trade_offs = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            if alone[a] > 0 && alone[b] > 0 && together[a][b] == 0 {
                trade_offs.push([TARGETS[a].0.to_string(), TARGETS[b].0.to_string()]);
            }
        }
    }
    let top = feasible.iter().min_by(|a, b| {
        b.mask
            .count_ones()
            .cmp(&a.mask.count_ones())
            .then(a.objective.total_cmp(&b.objective))
    });
    Compatibility {
        points_count: feasible.len(),
        infeasible_points_count: records.len() - feasible.len(),
        met_alone_count: alone,
        met_together_count: together,
        trade_offs,
        largest_set: top.map_or(Vec::new(), |r| {
            (0..n)
                .filter(|&i| bit(r.mask, i))
                .map(|i| TARGETS[i].0.to_string())
                .collect()
        }),
        largest_set_structure: top.map(|r| variants[r.variant].label.clone()),
        largest_set_point: top.map_or(Vec::new(), |r| {
            variants[r.variant]
                .params
                .iter()
                .zip(&r.values)
                .map(|(p, v)| (p.name.clone(), *v))
                .collect()
        }),
    }
}

fn sensitivity(problem: &Problem, v: &Variant, best: &[f64]) -> SensitivityMatrix {
    use rayon::prelude::*;
    let at = problem.evaluate(v, best);
    let base = at.scored.as_ref().map(|s| s.figures).ok();
    let moves: Vec<(usize, f64)> = (0..v.params.len()).flat_map(|i| [(i, -1.0), (i, 1.0)]).collect();
    let results: Vec<(f64, Option<[f64; 10]>)> = moves
        .par_iter()
        .map(|&(i, side)| {
            let p = &v.params[i];
            let mut x = best.to_vec();
            x[i] = (best[i] + side * SENSITIVITY_FRACTION * (p.hi - p.lo)).clamp(p.lo, p.hi);
            let step = x[i] - best[i];
            (step, problem.evaluate(v, &x).scored.ok().map(|s| s.figures))
        })
        .collect();
    let change = |r: &(f64, Option<[f64; 10]>)| -> Vec<Option<f64>> {
        (0..TARGETS.len())
            .map(|k| match (r.1, base) {
                (Some(f), Some(b)) => Some(f[k] - b[k]),
                _ => None,
            })
            .collect()
    };
    SensitivityMatrix {
        structure: v.label.clone(),
        fraction_of_range: SENSITIVITY_FRACTION,
        parameters: v.params.iter().map(|p| p.name.clone()).collect(),
        minus_step: results.iter().step_by(2).map(|r| r.0).collect(),
        plus_step: results.iter().skip(1).step_by(2).map(|r| r.0).collect(),
        targets: TARGETS.iter().map(|t| t.0.to_string()).collect(),
        target_units: TARGETS.iter().map(|t| t.2.to_string()).collect(),
        at_best: base.map_or(vec![f64::NAN; TARGETS.len()], |b| b.to_vec()),
        minus_change: results.iter().step_by(2).map(change).collect(),
        plus_change: results.iter().skip(1).step_by(2).map(change).collect(),
    }
}

/// The study with the best point of `fit` applied, as TOML text: every edited value
/// marked in a comment as a calibration result with its range.
pub fn study_with(
    study: &Study,
    result: &CalibrationResult,
    fit: &StructureFit,
) -> Result<String, CalibrateError> {
    let cal = study.calibration_settings().cloned().unwrap_or_default();
    let shape = Shape {
        only: cal.parameters.as_deref(),
        bounds: &cal.bounds,
    };
    let s = structures::structure(&fit.structure).expect("a fitted structure is in the table");
    let variants = resolve(s, study, &shape, &study.written_table())?
        .map_err(|why| settings(format!("structure {}", s.name), why))?;
    let v = variants
        .iter()
        .find(|v| v.label == fit.label)
        .expect("the fit's variant resolves again");
    let values: Vec<f64> = fit.parameters.iter().map(|p| p.value).collect();
    let table = edited(v, &values).map_err(|m| settings(format!("structure {}", s.name), m))?;
    let text = toml::to_string(&table).expect("a study table serialises");
    // the comment of each edited key: (section header, key, comment)
    let mut notes: Vec<(String, String, String)> = Vec::new();
    let mut note = |name: &str, what: String| {
        let (key, index) = split_index(name);
        let (section, k) = key.rsplit_once('.').unwrap_or(("", key));
        let what = match index {
            Some(i) => format!("element {i}: {what}"),
            None => what,
        };
        match notes.iter_mut().find(|n| n.0 == section && n.1 == k) {
            Some(n) => n.2 = format!("{}; {what}", n.2),
            None => notes.push((section.to_string(), k.to_string(), what)),
        }
    };
    for p in &fit.parameters {
        let range = format!(
            "CALIBRATION result (hexrobust calibrate, structure {}): range [{}, {}] {} ({})",
            fit.label, p.lo, p.hi, p.unit, p.source
        );
        match p.parameter.as_str() {
            "friction.breakaway_ratio" => note(
                "friction.breakaway_n",
                format!("{range}; F_s = {:.4} × friction.coulomb_n", p.value),
            ),
            "friction.forward_efficiency" => {
                note("friction.forward_efficiency", range.clone());
                note(
                    "friction.backdrive_efficiency",
                    format!(
                        "derived from friction.forward_efficiency for a sliding screw of {} deg lead angle",
                        structures::FIXED_LEAD_ANGLE_DEG
                    ),
                );
            }
            name => note(name, range),
        }
    }
    if let Some(r) = v.held_ratio {
        note(
            "friction.breakaway_n",
            format!("derived: F_s = {r:.4} × friction.coulomb_n, the study's own ratio"),
        );
    }
    for (k, val) in &fit.switches {
        let (section, key) = k.rsplit_once('.').unwrap_or(("", k));
        notes.push((
            section.into(),
            key.into(),
            format!("CALIBRATION switch (structure {}): {val}", fit.label),
        ));
    }
    let mut out = format!(
        "# Study {} with the best point of the calibration's structure {} applied\n\
         # (objective {:.6}, {} of {} targets met; seed {}, {} evaluations per restart, {} restarts).\n\
         # Written by hexrobust calibrate from the resolved study: the original file's comments are not kept.\n",
        study.name,
        fit.label,
        fit.objective,
        fit.met_count,
        fit.of_count,
        result.seed,
        result.evaluations_per_restart,
        result.restarts
    );
    let mut section = String::new();
    for line in text.lines() {
        let trimmed = line.trim();
        if trimmed.starts_with('[') && trimmed.ends_with(']') {
            section = trimmed.trim_matches(|c| c == '[' || c == ']').to_string();
        }
        out.push_str(line);
        if let Some((k, _)) = line.split_once(" = ") {
            if let Some(n) = notes.iter().find(|n| n.0 == section && n.1 == k.trim()) {
                out.push_str(&format!("  # {}", n.2));
            }
        }
        out.push('\n');
    }
    Ok(out)
}

/// The best fit of a result.
pub fn best_fit(result: &CalibrationResult) -> Option<&StructureFit> {
    let label = result.best.as_ref()?;
    result.structures.iter().find(|f| &f.label == label)
}

/// Where `--write-study` may write: a path that does not exist yet.
pub fn check_new_file(path: &std::path::Path) -> Result<PathBuf, CalibrateError> {
    if path.symlink_metadata().is_ok() {
        return Err(settings(
            format!("--write-study {}", path.display()),
            "the file exists; give a new file name (it is never overwritten)",
        ));
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    };
    if !parent.is_dir() {
        return Err(settings(
            format!("--write-study {}", path.display()),
            format!(
                "the directory {} does not exist; create it or give another path",
                parent.display()
            ),
        ));
    }
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests;
