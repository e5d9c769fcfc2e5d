//! The data contract of every CSV file hexrobust writes, in one place, so that pandas,
//! polars and the tool's own readers see the same conventions in every file
//! (`docs/data-dictionary.md` lists every column):
//!
//! - **Names**: snake_case, ASCII, ending in a unit suffix ([`UNIT_SUFFIXES`]: `_mm`,
//!   `_n`, `_kg`, `_w`, `_s`, `_hz`, …, `_1` or `_fraction` for dimensionless ratios,
//!   `_count` for counts); per-leg values as `_leg1` … `_leg6` before the unit (mirror
//!   pairs as `_pair1` … `_pair3`). Labels (`controller`, `law`, …), row keys
//!   (`instance`, `point`) and booleans carry no unit. A file that holds several
//!   controllers is long: one row per controller, its name in a `controller` column.
//! - **Booleans**: `true` / `false`.
//! - **Missing values** — a diverged run's metrics, a quantity that does not apply to
//!   the row (the sliding variable of a PI controller) — are empty fields, never `0`
//!   and never `NaN`; polars and pandas read them as nulls.
//! - **Counts** are integers (`3`, not `3.0`).
//! - **Numbers** are in their shortest round-trip form: an `f64` as the shortest text
//!   that parses back to the same `f64`, an `f32` (a kernel value of the f32 kernels)
//!   as the shortest text that parses back to the same `f32` ([`real32`]), not the
//!   17 digits of its widened `f64`.
//!
//! [`column_problem`] is the name rule as a check: the contract tests run it over the
//! header of every file a real run writes.

/// The unit suffixes a quantity's column may end with, longest first where one is
/// the end of another (`_mm_s` before `_s`). `_1` marks a dimensionless quantity that
/// is not a fraction of a whole (a gain ratio, a duty in −1…1), `_fraction` one in
/// 0…1 of a whole, `_count` a count of events, `_counts` ADC counts (the sensor's
/// least significant bit), `_per_step` a rate per control step.
pub const UNIT_SUFFIXES: &[&str] = &[
    "_mm_s",
    "_n_s_per_m",
    "_n_per_m",
    "_per_sqrt_m_s",
    "_per_mm_s",
    "_per_mm",
    "_per_s2",
    "_per_s",
    "_per_step",
    "_mm",
    "_deg",
    "_kg",
    "_w",
    "_n",
    "_hz",
    "_s",
    "_fraction",
    "_count",
    "_counts",
    "_1",
];

/// Columns that hold a label, a row key or a boolean, and so no unit.
pub const UNITLESS_COLUMNS: &[&str] = &[
    "instance",
    "point",
    "controller",
    "law",
    "switching",
    "role",
    "matrix",
    "band_kind",
    "diverged",
    "reached",
    "violated",
    "paper_gains",
    "off_grid",
    "above_eta_min",
    "above_eta_min_sampled",
    "above_saturation",
    "starts_outside_band",
    "started_outside_band",
    "pareto",
    "pareto_within_controller",
    "axis1_gain",
    "axis2_gain",
];

/// The prefix of a failure spec's boolean column (`fails_<spec>`).
pub const FAILS_PREFIX: &str = "fails_";

/// Why `name` breaks the column convention, if it does: not snake_case, or a
/// quantity without a unit suffix.
pub fn column_problem(name: &str) -> Option<String> {
    let snake = !name.is_empty()
        && name.starts_with(|c: char| c.is_ascii_lowercase())
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        && !name.contains("__")
        && !name.ends_with('_');
    if !snake {
        return Some(format!("`{name}` is not snake_case ([a-z][a-z0-9_]*)"));
    }
    if UNITLESS_COLUMNS.contains(&name) || name.starts_with(FAILS_PREFIX) {
        return None;
    }
    if UNIT_SUFFIXES.iter().any(|u| name.ends_with(u)) {
        return None;
    }
    Some(format!(
        "`{name}` has no unit suffix (one of {})",
        UNIT_SUFFIXES.join(", ")
    ))
}

/// A name as a column fragment (defined beside the study's spec-name checks, which
/// refuse two names with one fragment).
pub use crate::study::uncertainty::slug;

/// A per-leg (or per-pair) column: `stem`, the `part` (`leg3`, `pair1`, or empty for
/// a value shared by the legs), then the unit suffix (`_mm`, …).
pub fn with_part(stem: &str, part: &str, unit_suffix: &str) -> String {
    if part.is_empty() {
        format!("{stem}{unit_suffix}")
    } else {
        format!("{stem}_{part}{unit_suffix}")
    }
}

/// An `f64` cell: the shortest text that parses back to the same value; empty for a
/// missing (non-finite) one.
pub fn real(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        String::new()
    }
}

/// An `f32` cell: the shortest text that parses back to the same `f32`; empty for a
/// missing (non-finite) one.
pub fn real32(v: f32) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        String::new()
    }
}

/// An optional `f64` cell (empty for `None`).
pub fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), real)
}

/// A boolean cell.
pub fn flag(b: bool) -> String {
    String::from(if b { "true" } else { "false" })
}

/// A count cell.
pub fn count(n: u64) -> String {
    n.to_string()
}

/// A count held in an `f64` (a metric): the integer; empty when missing. A value
/// that is not a whole number is written as a number, so nothing is lost.
pub fn count_f64(v: f64) -> String {
    if !v.is_finite() {
        String::new()
    } else if v.fract() == 0.0 && v.abs() < 9.007_199_254_740_992e15 {
        format!("{}", v as i64)
    } else {
        real(v)
    }
}

/// Reads a number cell: empty is missing (NaN), anything else must parse.
pub fn parse_real(s: &str) -> Option<f64> {
    if s.is_empty() {
        Some(f64::NAN)
    } else {
        s.parse::<f64>().ok()
    }
}

/// Reads a boolean cell (`true` / `false`).
pub fn parse_flag(s: &str) -> Option<bool> {
    match s {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_rule() {
        for ok in [
            "actuator_mass_leg1_kg",
            "mean_abs_error_sum_mm",
            "focus_yield_fraction",
            "end_stop_contacts_count",
            "fails_out_of_focus",
            "duty_leg3_1",
            "v_leg6_mm_s",
            "controller",
        ] {
            assert_eq!(column_problem(ok), None, "{ok}");
        }
        for bad in [
            "actuator.mass_kg[1]",
            "duty1",
            "pi_p_out of focus",
            "focus_yield",
            "chattering",
            "scale_x",
            "Mass_kg",
            "a__b_mm",
            "",
        ] {
            assert!(column_problem(bad).is_some(), "{bad}");
        }
    }

    #[test]
    fn slugs_are_snake_case() {
        assert_eq!(slug("out of focus"), "out_of_focus");
        assert_eq!(slug("  Peak -- error (mm) "), "peak_error_mm");
        assert_eq!(slug("9 lives"), "x9_lives");
        assert_eq!(slug("ü"), "x");
    }

    #[test]
    fn cells_round_trip_and_missing_is_empty() {
        for v in [0.1f64, 1.0, -3.25e-9, 123456.789, f64::MIN_POSITIVE] {
            assert_eq!(real(v).parse::<f64>().unwrap(), v);
        }
        for v in [0.1f32, 1.0 / 3.0, 9.81, -1.0e-30, f32::MAX] {
            let t = real32(v);
            assert_eq!(t.parse::<f32>().unwrap(), v);
            // shorter than the widened f64's text whenever the f32 is not exact
            assert!(t.len() <= format!("{:?}", v as f64).len(), "{t}");
        }
        assert_eq!(real32(0.1), "0.1");
        assert_eq!(format!("{:?}", 0.1f32 as f64), "0.10000000149011612");
        assert_eq!(real(f64::NAN), "");
        assert_eq!(real(f64::INFINITY), "");
        assert_eq!(real32(f32::NAN), "");
        assert_eq!(opt(None), "");
        assert_eq!(count_f64(3.0), "3");
        assert_eq!(count_f64(f64::NAN), "");
        assert_eq!(count_f64(2.5), "2.5");
        assert_eq!(flag(true), "true");
        assert_eq!(parse_flag("false"), Some(false));
        assert_eq!(parse_flag("0"), None);
        assert!(parse_real("").unwrap().is_nan());
        assert_eq!(parse_real("x"), None);
    }
}
