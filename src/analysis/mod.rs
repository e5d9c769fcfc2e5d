//! What a study computes from its runs, and the conventions of the CSV files it
//! writes ([`columns`]): the paper's experiment ([`paper`]), many copies of
//! the nominal platform ([`population`]), statistics with their intervals ([`stats`]),
//! the a-priori switching-gain bound ([`bound`]), Monte Carlo robustness studies
//! ([`montecarlo`]), split into [`shards`] and merged again, over a grid of gains
//! ([`sweep`]), gain studies ([`gain_study`]), variance-based sensitivity indices
//! ([`sobol`]); points an algorithm chooses ([`design`]), the worst platform of a box
//! ([`worst_case`]), and failure probabilities too small to sample plainly ([`rare`]);
//! the verdict a report opens with and a CI gate reads ([`verdict`]), any instance of
//! a run replayed alone ([`replay`]), and the classical stability margins of each
//! controller's linearised leg loop ([`margins`]); and the backends' throughput
//! against the machine's measured peak ([`bench`]).

pub mod bench;
pub mod bound;
pub mod calibrate;
pub mod calibration;
pub mod columns;
pub mod coupled;
pub mod design;
pub mod gain_study;
pub mod margins;
pub mod montecarlo;
pub mod optimise;
pub mod paper;
pub mod population;
pub mod rare;
pub mod replay;
pub mod shards;
pub mod sobol;
pub mod stats;
pub mod sweep;
pub mod verdict;
pub mod worst_case;

/// How far a long computation has got, for a caller's progress display: `done` of
/// `total` of what `stage` names (`"generation"` of a worst-case search, `"level 2"`
/// of a subset simulation, `"instance"`, `"shard"`, …). The library only calls a
/// callback with it; what is shown, and whether, is the caller's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Progress {
    pub stage: String,
    pub done: u64,
    pub total: u64,
}

impl Progress {
    pub fn new(stage: impl Into<String>, done: u64, total: u64) -> Progress {
        Progress {
            stage: stage.into(),
            done,
            total,
        }
    }
}
