//! What a study computes from its runs: the paper's experiment ([`paper`]), many copies of
//! the nominal platform ([`population`]), statistics with their intervals ([`stats`]),
//! the a-priori switching-gain bound ([`bound`]), Monte Carlo robustness studies
//! ([`montecarlo`]), split into [`shards`] and merged again, over a grid of gains
//! ([`sweep`]), gain studies ([`gain_study`]), and the classical stability margins of
//! each controller's linearised leg loop ([`margins`]).

pub mod bound;
pub mod calibration;
pub mod gain_study;
pub mod margins;
pub mod montecarlo;
pub mod paper;
pub mod population;
pub mod shards;
pub mod stats;
pub mod sweep;
