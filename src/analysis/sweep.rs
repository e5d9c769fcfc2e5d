//! A study with `[sweep]`: the Monte Carlo study at every point of the grid of
//! controller gains, on the same sampled platforms (the same sampler and seed), and
//! the sweep's table: per point, each controller's mean accumulated error and failure
//! probabilities and each comparison's win rate.
//!
//! [`run`] computes the points one after the other and hands each to the caller
//! (which writes its report, say) before the next starts, so that only one point's
//! rows are held at a time; it returns the table ([`SweepSummary`], `sweep.json`).

use crate::analysis::montecarlo::{self, Failure, McError, McSummary, Outcome, WinRate, ERROR_METRIC};
use crate::analysis::stats::Summary;
use crate::engine::BackendChoice;
use crate::model::controller::Law;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::{MonteCarlo, SweepAxis};
use crate::study::Study;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// One controller at one sweep point.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PointController {
    pub name: String,
    pub law: Law,
    /// The distribution of [`ERROR_METRIC`] over the runs that finished.
    pub mean_abs_error_sum_mm: Option<Summary>,
    /// One per failure specification, in the study's order.
    pub failures: Vec<Failure>,
}

/// One comparison at one sweep point: how often `b` has the smaller error than `a`.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PointComparison {
    pub a: String,
    pub b: String,
    pub b_win_rate: WinRate,
}

/// One row of the sweep's table.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SweepPoint {
    /// Its place in the grid, from 0.
    pub point: usize,
    /// Its report, relative to the sweep's directory (`point-NNN/report.html`).
    pub report: String,
    /// Swept field → its value at this point.
    pub values: BTreeMap<String, f64>,
    /// One per controller, in the study's order.
    pub controllers: Vec<PointController>,
    pub comparisons: Vec<PointComparison>,
}

impl SweepPoint {
    /// The row of point `point` at `values` (in the axes' order) from its summary.
    pub fn of(point: usize, axes: &[SweepAxis], values: &[f64], summary: &McSummary) -> SweepPoint {
        SweepPoint {
            point,
            report: format!("{}/report.html", point_dir(point)),
            values: axes
                .iter()
                .zip(values)
                .map(|(a, v)| (a.field.clone(), *v))
                .collect(),
            controllers: summary
                .controllers
                .iter()
                .map(|c| PointController {
                    name: c.name.clone(),
                    law: c.law,
                    mean_abs_error_sum_mm: c.metric(ERROR_METRIC).cloned(),
                    failures: c.failures.clone(),
                })
                .collect(),
            comparisons: summary
                .comparisons
                .iter()
                .map(|c| PointComparison {
                    a: c.a.clone(),
                    b: c.b.clone(),
                    b_win_rate: c.b_win_rate.clone(),
                })
                .collect(),
        }
    }
}

/// `sweep.json`: the whole sweep.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SweepSummary {
    pub study: String,
    pub source: PathBuf,
    pub axes: Vec<SweepAxis>,
    pub points: Vec<SweepPoint>,
    pub seconds: f64,
    /// Every point's specs against their limits, win rates and the gate over all
    /// points ([`crate::analysis::verdict::of_sweep`]).
    pub verdict: crate::analysis::verdict::Verdict,
}

impl SweepSummary {
    /// The swept fields, in the axes' order.
    pub fn fields(&self) -> Vec<String> {
        self.axes.iter().map(|a| a.field.clone()).collect()
    }
    /// The failure specifications' names, from the first point.
    pub fn spec_names(&self) -> Vec<String> {
        self.points
            .first()
            .and_then(|p| p.controllers.first())
            .map_or(Vec::new(), |c| {
                c.failures.iter().map(|f| f.spec.clone()).collect()
            })
    }
}

/// The directory of point `k`'s report inside the sweep's: `point-NNN`.
pub fn point_dir(k: usize) -> String {
    format!("point-{k:03}")
}

/// One point of a sweep, as [`run`] hands it over.
pub struct PointRun<'a> {
    /// Its place in the grid and how many points there are.
    pub point: usize,
    pub points: usize,
    /// The point's study (the sweep's with the point's gains) and its settings.
    pub study: &'a Study,
    pub mc: &'a MonteCarlo,
    pub outcome: &'a Outcome,
    /// Its statistics, with `run` recorded.
    pub summary: &'a McSummary,
    /// Its row of the table.
    pub row: &'a SweepPoint,
}

/// Runs the Monte Carlo study at every point of `study`'s sweep with `instances` and
/// `seed` in place of the study's own, calling `each` on every point as it finishes
/// (an error from it ends the sweep). Returns the table.
#[allow(clippy::too_many_arguments)]
pub fn run<E: From<McError>>(
    study: &Study,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    backend: BackendChoice,
    adapter: Option<&str>,
    mut each: impl FnMut(PointRun) -> Result<(), E>,
) -> Result<SweepSummary, E> {
    let started = Instant::now();
    let grid = crate::study::uncertainty::grid(&study.sweep);
    let mut points = Vec::with_capacity(grid.len());
    for (k, values) in grid.iter().enumerate() {
        let point = study
            .sweep_point(values)
            .map_err(|e| McError::Study(e.to_string()))?;
        let mc = montecarlo::with_overrides(&point, instances, seed)?;
        let outcome = montecarlo::simulate(
            &point,
            &mc,
            sp,
            mc.instances,
            0..mc.instances,
            backend,
            adapter,
            |_| {},
        )?;
        let mut summary = montecarlo::analyse(&point, &mc, &outcome.rows);
        summary.run = Some(outcome.run.clone());
        let row = SweepPoint::of(k, &study.sweep, values, &summary);
        each(PointRun {
            point: k,
            points: grid.len(),
            study: &point,
            mc: &mc,
            outcome: &outcome,
            summary: &summary,
            row: &row,
        })?;
        points.push(row);
    }
    let specs = study.montecarlo.as_ref().map_or(&[][..], |m| &m.specs[..]);
    Ok(SweepSummary {
        study: study.name.clone(),
        source: study.source.clone(),
        axes: study.sweep.clone(),
        verdict: crate::analysis::verdict::of_sweep(specs, &points),
        points,
        seconds: started.elapsed().as_secs_f64(),
    })
}
