//! `[controllers.<name>]`: the study's named controllers, as written and validated.
//!
//! A study runs every controller it names, in the order the file (or its `extends`
//! chain) gives them. Each names its control law and that law's gains:
//!
//! ```toml
//! [controllers.pi]                # law = "pi" is implied by the name
//! p_per_mm = 0.04
//! i_per_mm_s = 0.02
//!
//! [controllers.stw]
//! law = "super_twisting"
//! lambda_p_per_s = 0.4
//! lambda_i_per_s2 = 0.02
//! k1_per_sqrt_m_s = 0.3
//! k2_per_s = 1.0
//! ```
//!
//! `law` may be left out when the controller's name is a law's name (`pi`, `smc`,
//! `super_twisting`). A gain that does not belong to the law is refused by name, so a
//! key meant for another law cannot be ignored silently. Every law that models the
//! plant (SMC, super-twisting) uses the study's nominal `[actuator]`.
//!
//! The keys of each law, and how they build it, are the law's own
//! ([`Law::keys`], [`Law::build`] in `crate::model::controller`): this file knows no
//! law by name, so a new law needs nothing here.

use crate::model::controller::{Controller, Key, KeyKind, Law, Values};
use crate::model::plant::Actuator;
use crate::study::FieldProblem;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One `[controllers.<name>]` table as written: its law and the rest of its keys,
/// which [`validate`] checks against the law's ([`Law::keys`]).
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq, schemars::JsonSchema)]
pub struct RawController {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub law: Option<Law>,
    /// The law's gains, by key: numbers, and strings such as `switching`.
    #[serde(flatten)]
    #[schemars(with = "BTreeMap<String, serde_json::Value>")]
    pub values: BTreeMap<String, toml::Value>,
}

/// How a numeric gain must be bounded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sign {
    /// ≥ 0
    NonNegative,
    /// > 0
    Positive,
}

/// A numeric gain of a law: its key, its bound, what it means.
#[derive(Clone, Copy, Debug)]
pub struct Gain {
    pub key: &'static str,
    pub sign: Sign,
    pub meaning: &'static str,
}

/// The numeric gains of `law` (its [`KeyKind::Gain`] and [`KeyKind::Fraction`] keys),
/// in the order reports list them.
pub fn gains(law: Law) -> Vec<Gain> {
    law.keys()
        .iter()
        .filter_map(|k| match k.kind {
            KeyKind::Gain { positive } => Some(Gain {
                key: k.name,
                sign: if positive {
                    Sign::Positive
                } else {
                    Sign::NonNegative
                },
                meaning: k.meaning,
            }),
            // its upper bound is checked when each point's study is validated
            KeyKind::Fraction => Some(Gain {
                key: k.name,
                sign: Sign::NonNegative,
                meaning: k.meaning,
            }),
            KeyKind::Choice { .. } => None,
        })
        .collect()
}

/// The bound on numeric gain `key` of any law.
pub fn gain_sign(key: &str) -> Option<Sign> {
    Law::ALL
        .into_iter()
        .flat_map(gains)
        .find(|g| g.key == key)
        .map(|g| g.sign)
}

/// The two gains a gain-margin study scales for `law` (the loop's two axes).
pub fn margin_axes(law: Law) -> [&'static str; 2] {
    law.margin_axes()
}

impl RawController {
    /// The value of numeric gain `key`, if written as a number.
    pub fn gain(&self, key: &str) -> Option<f64> {
        match self.values.get(key)? {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }
}

/// A table's values, checked against its law's keys; a key left out takes its default.
struct Checked<'a>(&'a RawController, &'static [Key]);

impl Values for Checked<'_> {
    fn number(&self, key: &str) -> f64 {
        self.0
            .gain(key)
            .or_else(|| self.1.iter().find(|k| k.name == key).and_then(|k| k.default))
            .expect("checked by validate")
    }
    fn choice(&self, key: &str) -> &str {
        self.0
            .values
            .get(key)
            .and_then(|v| v.as_str())
            .unwrap_or_else(|| {
                self.1
                    .iter()
                    .find_map(|k| match k.kind {
                        KeyKind::Choice { default, .. } if k.name == key => default,
                        _ => None,
                    })
                    .expect("checked by validate")
            })
    }
}

/// `[controllers]` as written: name → table, in the order the study gives them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RawControllers(pub Vec<(String, RawController)>);

impl RawControllers {
    pub fn get(&self, name: &str) -> Option<&RawController> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }
}

impl Serialize for RawControllers {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

/// The schema of what [`RawControllers`]'s `Serialize` writes: controller name → its
/// table.
impl schemars::JsonSchema for RawControllers {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "RawControllers".into()
    }
    fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let table = generator.subschema_for::<RawController>();
        schemars::json_schema!({
            "type": "object",
            "additionalProperties": table
        })
    }
}

impl<'de> Deserialize<'de> for RawControllers {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = RawControllers;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("tables [controllers.<name>], one per controller")
            }
            fn visit_map<M: serde::de::MapAccess<'de>>(self, mut map: M) -> Result<Self::Value, M::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = map.next_entry::<String, RawController>()? {
                    out.push((k, v));
                }
                Ok(RawControllers(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// A validated controller: its name in the study, its law and its parameters in SI.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedController {
    pub name: String,
    pub law: Law,
    pub controller: Controller<f64>,
}

impl NamedController {
    /// What reports call it: the name, and the law when the name is not the law's.
    pub fn label(&self) -> String {
        if self.name == self.law.name() {
            self.law.label().to_string()
        } else {
            format!("{} ({})", self.name, self.law.label())
        }
    }
}

/// Whether `name` can name a controller: it is a CSV column value and part of file
/// names (`fig_worst_<name>`), so letters, digits, `_` and `-` only, at most 40.
fn name_problem(name: &str) -> Option<String> {
    if name.is_empty() {
        return Some("is empty".into());
    }
    if name.len() > 40 {
        return Some(format!("is {} bytes long, over 40", name.len()));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Some(format!(
            "`{name}` has a character other than a–z, 0–9, `_` or `-`"
        ));
    }
    None
}

fn law_of_name(name: &str) -> Option<Law> {
    Law::ALL.into_iter().find(|l| l.name() == name)
}

/// Validates `[controllers]` into named controllers over the nominal `model`; every
/// problem is recorded in `problems`.
pub fn validate(
    raw: &RawControllers,
    model: Actuator<f64>,
    problems: &mut Vec<FieldProblem>,
) -> Vec<NamedController> {
    let mut push =
        |field: String, reason: String, fix: String| problems.push(FieldProblem { field, reason, fix });
    if raw.0.is_empty() {
        push(
            "controllers".into(),
            "names no controller".into(),
            "add at least one [controllers.<name>] table with a `law`".into(),
        );
    }
    let laws = Law::ALL.map(|l| format!("\"{}\"", l.name())).join(", ");
    let mut out = Vec::new();
    for (name, c) in &raw.0 {
        let field = |k: &str| format!("controllers.{name}.{k}");
        if let Some(why) = name_problem(name) {
            push(
                format!("controllers.{name}"),
                format!("the controller name {why}"),
                "name controllers with letters, digits, `_` or `-` (it names CSV rows and files)".into(),
            );
            continue;
        }
        let Some(law) = c.law.or_else(|| law_of_name(name)) else {
            push(
                field("law"),
                "is missing, and the name is not a law's".into(),
                format!("give law = one of {laws}"),
            );
            continue;
        };
        let keys: &'static [Key] = law.keys();
        let wants: Vec<&str> = keys.iter().map(|k| k.name).collect();
        let mut ok = true;
        for k in c.values.keys() {
            if !wants.contains(&k.as_str()) {
                ok = false;
                push(
                    field(k),
                    format!("is not a key of the {} law", law.name()),
                    format!("a {} controller takes {}", law.name(), wants.join(", ")),
                );
            }
        }
        for key in keys {
            let Some(value) = c.values.get(key.name) else {
                if key.default.is_some() || matches!(key.kind, KeyKind::Choice { default: Some(_), .. }) {
                    continue;
                }
                ok = false;
                push(
                    field(key.name),
                    "is missing".into(),
                    format!("give the {}", key.meaning),
                );
                continue;
            };
            match key.kind {
                KeyKind::Gain { positive } => match c.gain(key.name) {
                    None => {
                        ok = false;
                        push(
                            field(key.name),
                            format!("{value} is not a number"),
                            format!("give the {} as a number", key.meaning),
                        );
                    }
                    // reported once, by the study-wide check of every number
                    Some(v) if !v.is_finite() => ok = false,
                    Some(v) if positive && v <= 0.0 => {
                        ok = false;
                        push(
                            field(key.name),
                            format!("{v} must be greater than 0"),
                            "give a positive value".into(),
                        );
                    }
                    Some(v) if v < 0.0 => {
                        ok = false;
                        push(
                            field(key.name),
                            format!("{v} must not be negative"),
                            "give 0 or a positive value".into(),
                        );
                    }
                    Some(_) => {}
                },
                KeyKind::Fraction => match c.gain(key.name) {
                    None => {
                        ok = false;
                        push(
                            field(key.name),
                            format!("{value} is not a number"),
                            format!("give the {} as a number", key.meaning),
                        );
                    }
                    Some(v) if !v.is_finite() => ok = false,
                    Some(v) if !(0.0..1.0).contains(&v) => {
                        ok = false;
                        push(
                            field(key.name),
                            format!("{v} is not a fraction of full duty in [0, 1)"),
                            "give 0 (none) or a fraction below 1 (0.02 for 2 % of full duty)".into(),
                        );
                    }
                    Some(_) => {}
                },
                KeyKind::Choice { words, .. } => {
                    if !value.as_str().is_some_and(|w| words.contains(&w)) {
                        ok = false;
                        let list = words
                            .iter()
                            .map(|w| format!("\"{w}\""))
                            .collect::<Vec<_>>()
                            .join(" or ");
                        push(
                            field(key.name),
                            format!("{value} is not one of {list}"),
                            format!("give the {}", key.meaning),
                        );
                    }
                }
            }
        }
        if ok {
            out.push(NamedController {
                name: name.clone(),
                law,
                controller: law.build(&Checked(c, keys), model),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Actuator<f64> {
        Actuator {
            m: 40.0,
            b: 1500.0,
            k: 0.0,
            f_max: 150.0,
        }
    }

    fn parse(text: &str) -> RawControllers {
        #[derive(Deserialize)]
        struct Doc {
            controllers: RawControllers,
        }
        toml::from_str::<Doc>(text).unwrap().controllers
    }

    #[test]
    fn order_law_inference_and_si_units() {
        let raw = parse(
            "[controllers.smc]\nlambda_p_per_s = 0.4\nlambda_i_per_s2 = 0.02\neta = 0.3\nphi_mm_s = 20.0\nswitching = \"tanh\"\n\
             [controllers.pi]\np_per_mm = 0.04\ni_per_mm_s = 0.02\n\
             [controllers.stw]\nlaw = \"super_twisting\"\nlambda_p_per_s = 0.4\nlambda_i_per_s2 = 0.02\nk1_per_sqrt_m_s = 0.3\nk2_per_s = 1.0\n",
        );
        let mut problems = Vec::new();
        let c = validate(&raw, model(), &mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        let names: Vec<&str> = c.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["smc", "pi", "stw"], "the file's order");
        assert_eq!(c[2].law, Law::SuperTwisting);
        match c[0].controller {
            Controller::Smc(p) => assert!((p.phi - 0.02).abs() < 1e-15),
            _ => panic!("smc"),
        }
        match c[1].controller {
            Controller::Pi(g) => assert!((g.p_per_m - 40.0).abs() < 1e-12),
            _ => panic!("pi"),
        }
        assert_eq!(c[2].label(), "stw (super-twisting SMC)");
        assert_eq!(c[1].label(), "PI");
    }

    #[test]
    fn wrong_missing_and_foreign_gains_are_named() {
        let raw = parse(
            "[controllers.fast]\np_per_mm = 0.04\ni_per_mm_s = 0.02\n\
             [controllers.pi]\np_per_mm = 0.04\neta = 0.3\n\
             [controllers.stw]\nlaw = \"super_twisting\"\nlambda_p_per_s = 0.4\nlambda_i_per_s2 = 0.02\nk1_per_sqrt_m_s = -1.0\nk2_per_s = 1.0\n\
             [\"controllers\".\"a b\"]\nlaw = \"pi\"\n",
        );
        let mut problems = Vec::new();
        let c = validate(&raw, model(), &mut problems);
        assert!(c.is_empty());
        let fields: Vec<&str> = problems.iter().map(|p| p.field.as_str()).collect();
        for want in [
            "controllers.fast.law",
            "controllers.pi.eta",
            "controllers.pi.i_per_mm_s",
            "controllers.stw.k1_per_sqrt_m_s",
            "controllers.a b",
        ] {
            assert!(fields.contains(&want), "{want} not in {fields:?}");
        }
        let mut none = Vec::new();
        validate(&RawControllers::default(), model(), &mut none);
        assert_eq!(none[0].field, "controllers");
    }

    /// The Coulomb term's keys are optional on both surface laws: left out, the law has
    /// none (the paper's); given, they reach the law in SI; a negative force and a zero
    /// width are refused by name; the PI refuses them as foreign keys.
    #[test]
    fn the_coulomb_term_is_optional_and_checked() {
        use crate::model::controller::smc::{CoulombModel, DEFAULT_COULOMB_WIDTH_MM_S};
        let surface = "lambda_p_per_s = 400.0\nlambda_i_per_s2 = 20.0\n";
        let smc = format!("{surface}eta = 0.3\nphi_mm_s = 20.0\nswitching = \"tanh\"\n");
        let stw = format!("law = \"super_twisting\"\n{surface}k1_per_sqrt_m_s = 0.3\nk2_per_s = 1.0\n");
        let raw = parse(&format!(
            "[controllers.smc]\n{smc}[controllers.comp]\nlaw = \"smc\"\n{smc}coulomb_model_n = 1.5\ncoulomb_width_mm_s = 2.0\n\
             [controllers.stw]\n{stw}coulomb_model_n = 1.5\n"
        ));
        let mut problems = Vec::new();
        let c = validate(&raw, model(), &mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        let Controller::Smc(plain) = c[0].controller else {
            panic!("smc")
        };
        assert_eq!(plain.coulomb, CoulombModel::none());
        assert_eq!(plain.coulomb.width, DEFAULT_COULOMB_WIDTH_MM_S * 1e-3);
        let Controller::Smc(comp) = c[1].controller else {
            panic!("smc")
        };
        assert_eq!(
            comp.coulomb,
            CoulombModel {
                force: 1.5,
                width: 2e-3
            }
        );
        let Controller::SuperTwisting(st) = c[2].controller else {
            panic!("stw")
        };
        assert_eq!(st.coulomb.force, 1.5);
        assert_eq!(st.coulomb.width, DEFAULT_COULOMB_WIDTH_MM_S * 1e-3);

        let raw = parse(&format!(
            "[controllers.smc]\n{smc}coulomb_model_n = -1.0\n[controllers.stw]\n{stw}coulomb_width_mm_s = 0.0\n\
             [controllers.pi]\np_per_mm = 0.04\ni_per_mm_s = 0.02\ncoulomb_model_n = 1.0\n"
        ));
        let mut problems = Vec::new();
        assert!(validate(&raw, model(), &mut problems).is_empty());
        let said = |field: &str, what: &str| {
            problems
                .iter()
                .any(|p| p.field == field && p.reason.contains(what))
        };
        assert!(
            said("controllers.smc.coulomb_model_n", "must not be negative"),
            "{problems:?}"
        );
        assert!(
            said("controllers.stw.coulomb_width_mm_s", "greater than 0"),
            "{problems:?}"
        );
        assert!(
            said("controllers.pi.coulomb_model_n", "not a key of the pi law"),
            "{problems:?}"
        );
    }

    /// The PI's firmware keys are optional: left out, the law is the clamped one with
    /// no deadband or leak; given, they reach the law in SI. A negative deadband or
    /// leak, an output deadband outside [0, 1) and an unknown anti-windup word are
    /// refused by name, the last listing the words it takes.
    #[test]
    fn the_pi_firmware_keys_are_optional_and_checked() {
        use crate::model::controller::pi::AntiWindup;
        use crate::model::controller::PiGains;
        let raw = parse(
            "[controllers.pi]\np_per_mm = 0.04\ni_per_mm_s = 0.02\n\
             [controllers.fw]\nlaw = \"pi\"\np_per_mm = 0.04\ni_per_mm_s = 0.02\nanti_windup = \"conditional\"\n\
             integrator_deadband_mm = 0.25\nintegral_leak_per_s = 0.5\noutput_deadband = 0.02\n\
             [controllers.open]\nlaw = \"pi\"\np_per_mm = 0.04\ni_per_mm_s = 0.02\nanti_windup = \"none\"\n",
        );
        let mut problems = Vec::new();
        let c = validate(&raw, model(), &mut problems);
        assert!(problems.is_empty(), "{problems:?}");
        let gains: Vec<PiGains<f64>> = c
            .iter()
            .map(|c| match c.controller {
                Controller::Pi(g) => g,
                _ => panic!("pi"),
            })
            .collect();
        assert_eq!(gains[0], PiGains::from_mm(0.04, 0.02));
        assert_eq!(gains[1].anti_windup, AntiWindup::Conditional);
        assert!((gains[1].deadband_m - 0.25e-3).abs() < 1e-18);
        assert_eq!((gains[1].leak_per_s, gains[1].output_deadband), (0.5, 0.02));
        assert_eq!(gains[2].anti_windup, AntiWindup::Off);

        let raw = parse(
            "[controllers.pi]\np_per_mm = 0.04\ni_per_mm_s = 0.02\nanti_windup = \"back_calculation\"\n\
             integrator_deadband_mm = -0.1\nintegral_leak_per_s = -1.0\noutput_deadband = 1.0\n\
             [controllers.b]\nlaw = \"pi\"\np_per_mm = 0.04\ni_per_mm_s = 0.02\noutput_deadband = -0.01\nanti_windup = 1\n",
        );
        let mut problems = Vec::new();
        assert!(validate(&raw, model(), &mut problems).is_empty());
        let said = |field: &str, what: &str, fix: &str| {
            problems
                .iter()
                .any(|p| p.field == field && p.reason.contains(what) && p.fix.contains(fix))
        };
        for (field, what, fix) in [
            (
                "controllers.pi.anti_windup",
                "\"back_calculation\" is not one of \"clamp\" or \"conditional\" or \"none\"",
                "give the anti-windup",
            ),
            (
                "controllers.pi.integrator_deadband_mm",
                "-0.1 must not be negative",
                "give 0",
            ),
            (
                "controllers.pi.integral_leak_per_s",
                "-1 must not be negative",
                "give 0",
            ),
            (
                "controllers.pi.output_deadband",
                "1 is not a fraction of full duty in [0, 1)",
                "a fraction below 1",
            ),
            (
                "controllers.b.output_deadband",
                "-0.01 is not a fraction of full duty in [0, 1)",
                "give 0 (none)",
            ),
            (
                "controllers.b.anti_windup",
                "1 is not one of",
                "give the anti-windup",
            ),
        ] {
            assert!(said(field, what, fix), "{field}: {what}: {problems:?}");
        }
        // the SMC's switching stays required
        let raw = parse(
            "[controllers.smc]\nlambda_p_per_s = 0.4\nlambda_i_per_s2 = 0.02\neta = 0.3\nphi_mm_s = 20.0\n",
        );
        let mut problems = Vec::new();
        assert!(validate(&raw, model(), &mut problems).is_empty());
        assert_eq!(problems[0].field, "controllers.smc.switching");
    }

    #[test]
    fn round_trips_through_toml_in_order() {
        let raw = parse("[controllers.b]\nlaw = \"pi\"\np_per_mm = 1.0\ni_per_mm_s = 2.0\n[controllers.a]\nlaw = \"pi\"\np_per_mm = 1.0\ni_per_mm_s = 2.0\n");
        #[derive(Serialize, schemars::JsonSchema)]
        struct Doc<'a> {
            controllers: &'a RawControllers,
        }
        let text = toml::to_string(&Doc { controllers: &raw }).unwrap();
        assert_eq!(parse(&text), raw);
        assert_eq!(raw.0[0].0, "b");
    }
}
