//! `[calibration]`: what `hexrobust calibrate` fits and how it weighs the paper's
//! targets (see [`crate::analysis::calibrate`]). Every key is optional; a study
//! without the table fits every model structure, weighs the ten targets equally and
//! bounds each parameter by its documented physical range.
//!
//! ```toml
//! [calibration]
//! structures = ["base", "initial"]        # which model structures to fit
//! parameters = ["friction.coulomb_n"]     # fit only these (the others stay as written)
//! evaluations = 150                       # objective evaluations per restart
//! restarts = 3
//! seed = 1
//! [calibration.weights]                   # by target id; 1 when not given
//! pi_mean_error_mm = 2.0
//! [calibration.bounds]                    # narrower bounds, inside the physical range
//! "friction.coulomb_n" = [3.0, 8.0]
//! ```

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Clone, Debug, Default, PartialEq, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RawCalibration {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structures: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluations: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub restarts: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u32>,
    /// Weight of each target's term, by the target's id.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub weights: BTreeMap<String, f64>,
    /// `[lo, hi]` of a fitted parameter, in its unit.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub bounds: BTreeMap<String, [f64; 2]>,
}
