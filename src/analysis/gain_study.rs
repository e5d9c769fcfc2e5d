//! Gain studies: Monte Carlo over controller gains on one set of sampled
//! platforms, answering "is my switching gain big enough, and what does it cost?".
//!
//! Three kinds, one per study-file section, each over the study's named controllers:
//!
//! - `[switching_gain]`: one SMC's η swept as a multiple of the a-priori bound η_min
//!   ([`crate::analysis::bound`]), with tanh(s/φ) and with sgn(s). Every SMC run starts off the
//!   sliding surface (`initial_velocity_error_mm_s`) and carries the band check of
//!   [`crate::kernel::metrics::BandCheck`]: whether and when the true sliding variable entered
//!   the band the bound promises ([`crate::analysis::bound::Analysis::band`]) and the largest
//!   |s| after that. A **violation** is an instance that left the band after entering
//!   it, or diverged. The legs start on both sides of the surface
//!   ([`crate::kernel::StartSign`], `start_sign`), and a run **counts** only if every
//!   leg's true `|s(0)|` lies outside its band ([`Record::started_outside`]): the runs
//!   that started inside are shown apart, never folded into the counts. The study's
//!   [`BoundStatus`] comes first — `inadmissible`, `untested`, `held`, `violated` —
//!   and a gate on it fails unless it is `held`.
//! - `[chattering]`: a grid over one SMC's η and φ (tanh), and η alone (sign, where φ
//!   plays no part), and optionally over a super-twisting controller's k₁ × k₂:
//!   chattering, tracking error and power, and the error–chattering Pareto front.
//! - `[gain_margin]`: two-dimensional sweeps of the two loop gains
//!   ([`crate::study::controllers::margin_axes`]) of every controller of the study, as
//!   multiples of the study's gains: p95 error, failure probability (a named
//!   `[[montecarlo.spec]]`, or divergence) and the region that diverges or saturates;
//!   the **gain tolerance range** is how far each gain (and both together) can be
//!   scaled before the failure probability passes the threshold, each edge with a
//!   confidence interval ([`edge_intervals`]). It is a range of multiples on the gains
//!   over which a *performance* specification holds on the sampled platforms, not a
//!   classical gain margin (a loop-gain factor at which the linear loop loses
//!   stability, in dB: [`crate::analysis::margins`]). The section keeps its name
//!   `[gain_margin]`, so that existing study files run.
//!
//! In a switching-gain or chattering study every controller the study does not sweep
//! runs once at its own gains, a **reference point** beside the grid.
//!
//! Every point runs the same instances (the `[montecarlo]` sampler and seed,
//! `instances` per point), so differences between points are paired, not sampling noise.
//!
//! [`execute`] runs a study and returns its [`Summary`], the typed content of
//! `summary.json`; `crate::report::gain_study` writes the files.

use crate::analysis::bound::{Analysis, BandKind};
use crate::analysis::montecarlo::{metric_values, with_overrides, McError, METRICS};
use crate::analysis::stats;
use crate::engine::{self, Backend, BackendChoice};
use crate::kernel::metrics::{BandCheck, RunMetrics};
use crate::kernel::{InstanceSpec, RunSpec};
use crate::model::controller::{Controller, Law, Switching};
use crate::model::trajectory::Setpoints;
use crate::study::controllers::{margin_axes, NamedController};
pub use crate::study::gain_study::{
    GainStudy, RawChattering, RawGainMargin, RawSuperTwistingGrid, RawSwitchingGain, SuperTwistingGrid,
};
use crate::study::sampling::SamplerKind;
use crate::study::{RawControllers, Study};
use serde::Serialize;
use std::path::PathBuf;

/// A point's coordinates in report units: the gains its grid sets (η, φ in mm/s,
/// k₁, k₂), or the multiples of a controller's two margin axes. A reference point
/// carries its controller's own gains.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Coords {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta_over_eta_min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phi_mm_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k1_per_sqrt_m_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k2_per_s: Option<f64>,
    /// Gain margin: the multiples of the controller's [`margin_axes`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scales: Option<[f64; 2]>,
}

impl Coords {
    /// The coordinates as CSV columns (η and the scales are dimensionless: `_1`),
    /// `scales` as `scale_axis1_1` and `scale_axis2_1`.
    pub fn columns(&self) -> [(&'static str, Option<f64>); 7] {
        [
            ("eta_over_eta_min_1", self.eta_over_eta_min),
            ("eta_1", self.eta),
            ("phi_mm_s", self.phi_mm_s),
            ("k1_per_sqrt_m_s", self.k1_per_sqrt_m_s),
            ("k2_per_s", self.k2_per_s),
            ("scale_axis1_1", self.scales.map(|s| s[0])),
            ("scale_axis2_1", self.scales.map(|s| s[1])),
        ]
    }

    /// A controller's own gains.
    fn own(c: &Controller<f64>) -> Coords {
        match c {
            Controller::Pi(_) => Coords::default(),
            Controller::Smc(p) => Coords {
                eta: Some(p.eta),
                phi_mm_s: (p.switching == Switching::Tanh).then_some(p.phi * 1e3),
                ..Coords::default()
            },
            Controller::SuperTwisting(p) => Coords {
                k1_per_sqrt_m_s: Some(p.k1),
                k2_per_s: Some(p.k2),
                ..Coords::default()
            },
        }
    }
}

/// One point of a gain study: a controller with its gains, and the run it makes.
#[derive(Clone, Debug)]
pub struct Point {
    /// The controller's name in the study.
    pub controller: String,
    pub law: Law,
    /// First-order SMC only.
    pub switching: Option<Switching>,
    pub coords: Coords,
    pub run: RunSpec,
    /// The band of the check (switching-gain studies): m/s and what it is.
    pub band: Option<(f64, BandKind)>,
    /// The study's own gains.
    pub paper: bool,
    /// Added to a chattering grid that lacks the study's gains (not a grid cell).
    pub off_grid: bool,
    /// A controller the study does not sweep, at its own gains.
    pub reference: bool,
}

/// The controller a validated gain study names.
fn named<'a>(study: &'a Study, name: &str) -> &'a NamedController {
    study
        .controller(name)
        .expect("validated: a gain study names controllers of its study")
}

fn smc_of(run: &mut RunSpec) -> &mut crate::model::controller::SmcParams<f64> {
    match &mut run.controller {
        Controller::Smc(p) => p,
        _ => unreachable!("validated: the controller is an SMC"),
    }
}

/// Scales the two [`margin_axes`] of a controller by `s`.
fn scale_axes(c: &mut Controller<f64>, s: [f64; 2]) {
    match c {
        Controller::Pi(g) => {
            g.p_per_m *= s[0];
            g.i_per_m_s *= s[1];
        }
        Controller::Smc(p) => {
            p.lambda_p *= s[0];
            p.lambda_i *= s[1];
        }
        Controller::SuperTwisting(p) => {
            p.lambda_p *= s[0];
            p.lambda_i *= s[1];
        }
    }
}

/// Five time constants of the approach to the band after entry, in control steps:
/// the boundary layer's `m φ/(F η)` (tanh) and the velocity filter's lag.
fn settle_steps(study: &Study, a: &Analysis, eta: f64, phi: f64, sw: Switching) -> u32 {
    let act = study.actuator;
    let layer = match sw {
        Switching::Tanh => act.m * phi / (act.f_max * eta),
        Switching::Sign => 0.0,
    };
    let tau = layer.max(a.terms.filter_lag_s);
    (5.0 * tau / study.dt_s).ceil().min(1e6) as u32
}

/// Whether `x` is `target` to nine digits.
fn same(x: Option<f64>, target: f64) -> bool {
    x.is_some_and(|x| (x - target).abs() <= 1e-9 * target.abs())
}

/// The reference points: each named controller at its own gains.
fn references(study: &Study, names: &[String], v0: f64) -> Vec<Point> {
    names
        .iter()
        .map(|n| {
            let c = named(study, n);
            let mut run = study.run_spec(c);
            run.initial_velocity_error_m_s = v0;
            Point {
                controller: c.name.clone(),
                law: c.law,
                switching: match c.controller {
                    Controller::Smc(p) => Some(p.switching),
                    _ => None,
                },
                coords: Coords::own(&c.controller),
                run,
                band: None,
                paper: true,
                off_grid: false,
                reference: true,
            }
        })
        .collect()
}

/// The points of the study, in the order they run and are reported: the grid (or
/// grids), then the reference points.
pub fn points(study: &Study, gs: &GainStudy, analysis: Option<&Analysis>) -> Vec<Point> {
    let mut out = Vec::new();
    match gs {
        GainStudy::SwitchingGain {
            controller,
            ratios,
            switching,
            initial_velocity_error_m_s,
            start_sign,
            references: refs,
            ..
        } => {
            let a = analysis.expect("a switching-gain study has its bound");
            let smc = study.run_spec(named(study, controller));
            let phi0 = smc_of(&mut smc.clone()).phi;
            // every controller starts from the same state: offsets that leave the
            // studied SMC's s(0) where the study puts it
            let lambda_p = smc_of(&mut smc.clone()).lambda_p;
            for &sw in switching {
                for &r in ratios {
                    let eta = r * a.continuous.eta_min;
                    let (band, kind) = a.band(eta, phi0, sw);
                    let mut run = smc.clone();
                    let p = smc_of(&mut run);
                    p.eta = eta;
                    p.switching = sw;
                    // every run starts outside every point's band ([`analysis`])
                    run.initial_velocity_error_m_s =
                        a.reaching.initial_s_m_s.max(*initial_velocity_error_m_s);
                    run.start_sign = *start_sign;
                    run.start_offset_m = study.start_offset_m();
                    run.start_lambda_p_per_s = lambda_p;
                    run.band_m_s = band;
                    run.settle_steps = settle_steps(study, a, eta, phi0, sw);
                    out.push(Point {
                        controller: controller.clone(),
                        law: Law::Smc,
                        switching: Some(sw),
                        coords: Coords {
                            eta_over_eta_min: Some(r),
                            eta: Some(eta),
                            ..Coords::default()
                        },
                        run,
                        band: Some((band, kind)),
                        paper: false,
                        off_grid: false,
                        reference: false,
                    });
                }
            }
            let mut refs = references(
                study,
                refs,
                a.reaching.initial_s_m_s.max(*initial_velocity_error_m_s),
            );
            for p in &mut refs {
                p.run.start_sign = *start_sign;
                p.run.start_offset_m = study.start_offset_m();
                p.run.start_lambda_p_per_s = lambda_p;
            }
            out.extend(refs);
        }
        GainStudy::Chattering {
            controller,
            etas,
            phis_m_s,
            switching,
            initial_velocity_error_m_s,
            super_twisting,
            references: refs,
        } => {
            let v0 = *initial_velocity_error_m_s;
            let mut smc = study.run_spec(named(study, controller));
            let p0 = *smc_of(&mut smc);
            let grid_point = |run: RunSpec, law, switching, coords| Point {
                controller: String::new(),
                law,
                switching,
                coords,
                run,
                band: None,
                paper: false,
                off_grid: false,
                reference: false,
            };
            let mut grid = Vec::new();
            for &sw in switching {
                for &eta in etas {
                    let phis: Vec<f64> = match sw {
                        Switching::Tanh => phis_m_s.clone(),
                        Switching::Sign => vec![p0.phi],
                    };
                    for phi in phis {
                        let mut run = smc.clone();
                        let p = smc_of(&mut run);
                        p.eta = eta;
                        p.phi = phi;
                        p.switching = sw;
                        run.initial_velocity_error_m_s = v0;
                        let coords = Coords {
                            eta: Some(eta),
                            phi_mm_s: (sw == Switching::Tanh).then_some(phi * 1e3),
                            ..Coords::default()
                        };
                        grid.push(grid_point(run, Law::Smc, Some(sw), coords));
                    }
                }
            }
            // the study's own gains, for the trade-off figure
            let own = Coords::own(&smc.controller);
            let is_own = |p: &Point| {
                p.switching == Some(p0.switching)
                    && same(p.coords.eta, p0.eta)
                    && (p0.switching == Switching::Sign || same(p.coords.phi_mm_s, p0.phi * 1e3))
            };
            mark_own(&mut grid, &is_own, || {
                let mut run = smc.clone();
                run.initial_velocity_error_m_s = v0;
                grid_point(run, Law::Smc, Some(p0.switching), own)
            });
            for p in &mut grid {
                p.controller = controller.clone();
            }
            out.append(&mut grid);
            if let Some(g) = super_twisting {
                let c = named(study, &g.controller);
                let base = study.run_spec(c);
                let Controller::SuperTwisting(q0) = base.controller else {
                    unreachable!("validated: the controller is super-twisting")
                };
                for &k1 in &g.k1s {
                    for &k2 in &g.k2s {
                        let mut run = base.clone();
                        if let Controller::SuperTwisting(q) = &mut run.controller {
                            q.k1 = k1;
                            q.k2 = k2;
                        }
                        run.initial_velocity_error_m_s = v0;
                        let coords = Coords {
                            k1_per_sqrt_m_s: Some(k1),
                            k2_per_s: Some(k2),
                            ..Coords::default()
                        };
                        grid.push(grid_point(run, Law::SuperTwisting, None, coords));
                    }
                }
                let is_own =
                    |p: &Point| same(p.coords.k1_per_sqrt_m_s, q0.k1) && same(p.coords.k2_per_s, q0.k2);
                mark_own(&mut grid, &is_own, || {
                    let mut run = base.clone();
                    run.initial_velocity_error_m_s = v0;
                    grid_point(run, Law::SuperTwisting, None, Coords::own(&base.controller))
                });
                for p in &mut grid {
                    p.controller = g.controller.clone();
                }
                out.append(&mut grid);
            }
            out.extend(references(study, refs, v0));
        }
        GainStudy::GainMargin {
            controllers, scales, ..
        } => {
            for name in controllers {
                let c = named(study, name);
                for &a in scales {
                    for &b in scales {
                        let mut run = study.run_spec(c);
                        scale_axes(&mut run.controller, [a, b]);
                        out.push(Point {
                            controller: c.name.clone(),
                            law: c.law,
                            switching: match run.controller {
                                Controller::Smc(p) => Some(p.switching),
                                _ => None,
                            },
                            coords: Coords {
                                scales: Some([a, b]),
                                ..Coords::default()
                            },
                            run,
                            band: None,
                            paper: a.ln().abs() < 1e-9 && b.ln().abs() < 1e-9,
                            off_grid: false,
                            reference: false,
                        });
                    }
                }
            }
        }
    }
    out
}

/// Marks the grid's points at the study's own gains; when there is none, adds one
/// (`off_grid`) made by `extra`.
fn mark_own(grid: &mut Vec<Point>, is_own: &dyn Fn(&Point) -> bool, extra: impl FnOnce() -> Point) {
    let on_grid = grid.iter().any(is_own);
    for p in grid.iter_mut() {
        p.paper = on_grid && is_own(p);
    }
    if !on_grid {
        let mut p = extra();
        p.paper = true;
        p.off_grid = true;
        grid.push(p);
    }
}

/// What one instance made of one point.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub index: u64,
    /// [`METRICS`], NaN throughout for a diverged run.
    pub metrics: Vec<f64>,
    pub diverged: bool,
    pub band: Option<BandCheck>,
    /// Control steps run.
    pub steps: usize,
    /// The smallest `|s(0)|` of the run's legs (m/s; [`RunSpec::initial_s_m_s`]),
    /// for a point with a band check.
    pub initial_s_min_m_s: Option<f64>,
    /// Every leg's true sliding variable started outside the band it is checked
    /// against (`|s(0)|` above it), so that the run had a band to reach and its check
    /// can fail; `true` for a point without a band. Only such runs count towards the
    /// verdict.
    pub started_outside: bool,
}

impl Record {
    fn new(index: u64, m: &RunMetrics) -> Record {
        Record {
            index,
            metrics: metric_values(m),
            diverged: m.diverged,
            band: m.band,
            steps: m.control_steps,
            initial_s_min_m_s: None,
            started_outside: true,
        }
    }

    /// This record with the start of instance `inst` at `point`: its smallest
    /// `|s(0)|` over the legs and whether it lies outside the point's band.
    fn with_start(mut self, point: &Point, inst: &InstanceSpec) -> Record {
        let Some((band, _)) = point.band else {
            return self;
        };
        let lambda_p = match point.run.controller {
            Controller::Smc(p) => p.lambda_p,
            Controller::SuperTwisting(p) => p.lambda_p,
            Controller::Pi(_) => 0.0,
        };
        let s0 = (0..6)
            .map(|i| point.run.initial_s_m_s(inst, i, lambda_p).abs())
            .fold(f64::INFINITY, f64::min);
        self.initial_s_min_m_s = Some(s0);
        self.started_outside = s0 > band;
        self
    }

    /// `max |s| settled / band`, for an instance that reached its band early enough
    /// for the settled window (`settle_steps` after entry) to hold a step.
    pub fn settled_ratio(&self, settle_steps: u32, dt_s: f64) -> Option<f64> {
        let b = self.band.filter(|_| self.reached())?;
        let entry = (b.reach_time_s? / dt_s).round() as usize;
        (entry + (settle_steps as usize) < self.steps).then(|| b.max_abs_s_settled_mm_s / b.band_mm_s)
    }
    pub fn metric(&self, name: &str) -> f64 {
        METRICS
            .iter()
            .position(|m| *m == name)
            .map_or(f64::NAN, |i| self.metrics[i])
    }
    /// Left the band after entering it, or diverged.
    pub fn violated(&self) -> bool {
        self.diverged || self.band.is_some_and(|b| b.violated)
    }
    /// Entered the band on every leg.
    pub fn reached(&self) -> bool {
        !self.diverged && self.band.is_some_and(|b| b.reached)
    }
}

/// A point and its instances.
#[derive(Clone, Debug)]
pub struct PointResult {
    pub point: Point,
    pub records: Vec<Record>,
}

/// A gain study's run.
#[derive(Debug)]
pub struct StudyRun {
    pub analysis: Option<Analysis>,
    pub points: Vec<PointResult>,
    pub instances_per_point: u64,
    /// The sampled values' names (`MonteCarlo::columns`), as the summary names them.
    pub columns: Vec<String>,
    /// The same columns as a Monte Carlo `instances.csv` names them
    /// (`MonteCarlo::csv_columns`).
    pub csv_columns: Vec<String>,
    /// Instance i's sampled values in column order, as it ran at every point.
    pub values: Vec<Vec<f64>>,
    pub backends: Vec<String>,
    pub notices: Vec<String>,
}

/// How far above the largest band of a switching-gain study every run starts: `|s(0)|`
/// is at least this multiple of every point's band, so that every run has a reaching
/// phase and the check can fail at every η.
pub const START_OUTSIDE: f64 = 1.25;

/// The bound a switching-gain study needs (none for the other kinds).
///
/// The bound allows for the reaching phase from `|s(0)| = s₀`, and every point's band
/// depends on the bound, so `s₀` is found by iteration: from the study's
/// `initial_velocity_error_mm_s`, raised to [`START_OUTSIDE`] × the widest band of any
/// η up to the box's saturation limit ([`crate::analysis::bound::analyse_started`]),
/// not only the study's grid, so that the bound does not depend on the η tested. If
/// it keeps growing (the bands grow faster than the start), no run can start outside
/// its band, and the study says so.
pub fn analysis(study: &Study, gs: &GainStudy, sp: &Setpoints) -> Result<Option<Analysis>, McError> {
    let GainStudy::SwitchingGain {
        controller,
        epsilon_n,
        initial_velocity_error_m_s,
        noise_probability,
        switching,
        ..
    } = gs
    else {
        return Ok(None);
    };
    let c = named(study, controller);
    let err = |e: String| McError::Study(format!("{}: {e}", study.source.display()));
    let phi = match c.controller {
        Controller::Smc(p) => p.phi,
        _ => f64::NAN,
    };
    // the iteration's last analysis, completed with the noise level that voids it
    let full = |a: Analysis| crate::analysis::bound::with_void_noise(study, c, sp, a);
    let user = *initial_velocity_error_m_s;
    // the start clears the band of every η up to the box's largest saturation limit,
    // not only the grid's, so the bound is the same whatever η the study tests (above
    // saturation the reaching condition fails whatever the start; those points are
    // flagged when they start inside their band)
    let rule = crate::analysis::bound::start_rule(
        study,
        c,
        sp,
        *epsilon_n,
        *noise_probability,
        user,
        START_OUTSIDE,
        phi,
        switching,
    )
    .map_err(err)?;
    let (a, outcome) = crate::analysis::bound::analyse_started(
        study,
        c,
        sp,
        *epsilon_n,
        *noise_probability,
        &rule,
        None,
        user,
    )
    .map_err(err)?;
    let s0 = a.reaching.initial_s_m_s;
    let mut a = full(a);
    match outcome {
        crate::analysis::bound::StartOutcome::Found => {}
        crate::analysis::bound::StartOutcome::Inadmissible => {
            if s0 > user {
                a.admissible = a.admissible.map(|why| {
                    format!(
                        "{why}; starting every run outside its band needs |s(0)| ≥ {:.1} mm/s (the study gives {:.1} mm/s)",
                        s0 * 1e3,
                        user * 1e3
                    )
                });
            }
        }
        crate::analysis::bound::StartOutcome::NoStart => {
            a.admissible = Some(format!(
                "no start outside every band: raising |s(0)| to {:.1} mm/s widens the bands beyond it (through the reaching phase's allowance); narrow the boundary layer (controllers.{}.phi_mm_s), the η range or the uncertainty box",
                s0 * 1e3,
                c.name
            ));
        }
    }
    Ok(Some(a))
}

/// The bound of `controller` as the study checks it: a switching-gain study's
/// ([`analysis`]) for the SMC it studies, else one for runs that start on the surface
/// (`|s(0)| = 0`) with the default noise probability. `epsilon_n` overrides the
/// study's margin.
pub fn bound_of(
    study: &Study,
    controller: &NamedController,
    sp: &Setpoints,
    epsilon_n: Option<f64>,
) -> Result<Analysis, McError> {
    if let Some(gs @ GainStudy::SwitchingGain { controller: c, .. }) = &study.gain_study {
        if *c == controller.name {
            let mut gs = gs.clone();
            if let (GainStudy::SwitchingGain { epsilon_n: e, .. }, Some(over)) = (&mut gs, epsilon_n) {
                *e = over;
            }
            return Ok(analysis(study, &gs, sp)?.expect("a switching-gain study has its bound"));
        }
    }
    crate::analysis::bound::analyse(
        study,
        controller,
        sp,
        epsilon_n.unwrap_or(crate::analysis::bound::DEFAULT_EPSILON_N),
        0.0,
        crate::analysis::bound::DEFAULT_NOISE_PROBABILITY,
    )
    .map_err(|e| McError::Study(format!("{}: {e}", study.source.display())))
}

/// Runs every point of the gain study over `n` instances each. `progress(done, total)`
/// counts instance runs.
pub fn run(
    study: &Study,
    gs: &GainStudy,
    sp: &Setpoints,
    n: u64,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64, u64),
) -> Result<StudyRun, McError> {
    let analysis = analysis(study, gs, sp)?;
    let pts = points(study, gs, analysis.as_ref());
    run_points(study, analysis, pts, sp, n, choice, adapter, progress)
}

/// Runs `pts` (of [`points`], with the bound `analysis` they were built on) over `n`
/// instances each: the work of [`run`].
#[allow(clippy::too_many_arguments)]
pub fn run_points(
    study: &Study,
    analysis: Option<Analysis>,
    pts: Vec<Point>,
    sp: &Setpoints,
    n: u64,
    choice: BackendChoice,
    adapter: Option<&str>,
    mut progress: impl FnMut(u64, u64),
) -> Result<StudyRun, McError> {
    let mc = study
        .montecarlo
        .as_ref()
        .ok_or_else(|| McError::Study("a gain study needs [montecarlo]".into()))?;
    let sampler = mc.sampler(n)?;
    let nominal = study.nominal_instance();
    let (instances, values): (Vec<InstanceSpec>, Vec<Vec<f64>>) =
        (0..n).map(|k| mc.instance(&sampler, &nominal, k)).unzip();
    let total = n * pts.len() as u64;
    let mut done = 0;
    let mut notices = Vec::new();
    let mut backends = Vec::new();
    let mut results = Vec::with_capacity(pts.len());
    // one device for every point, the adapters probed once
    let mut selector = engine::Selector::new(choice, adapter);
    for point in pts {
        let (backend, notice): (Box<dyn Backend>, _) = selector.backend(&point.run, sp)?;
        notices.extend(notice);
        let run = point.run.clone();
        let mut backend = engine::Fallible::cpu_under_auto(backend, choice, &run, sp);
        let mut records = Vec::with_capacity(n as usize);
        let batch = backend.batch_size().max(1);
        for (k, chunk) in instances.chunks(batch).enumerate() {
            let metrics = backend.run_batch(chunk, (k * batch) as u64)?;
            for (m, inst) in metrics.iter().zip(chunk) {
                records.push(Record::new(inst.index as u64, m).with_start(&point, inst));
            }
            done += chunk.len() as u64;
            progress(done, total);
        }
        backends.extend(backend.backends);
        notices.extend(backend.notices);
        results.push(PointResult { point, records });
    }
    notices.dedup();
    backends.dedup();
    Ok(StudyRun {
        analysis,
        points: results,
        instances_per_point: n,
        columns: mc.columns(),
        csv_columns: mc.csv_columns(),
        values,
        backends,
        notices,
    })
}

/// A gain study run with `instances` and `seed` overriding its `[montecarlo]`, and
/// its summary.
#[derive(Debug)]
pub struct Executed {
    /// The study as run: its `[montecarlo]` with the overrides.
    pub study: Study,
    pub run: StudyRun,
    pub summary: Summary,
}

/// Runs the gain study `gs` of `study` (`instances` per point and `seed` overriding
/// its `[montecarlo]`) and summarises it. `progress(done, total)` counts instance runs.
#[allow(clippy::too_many_arguments)]
pub fn execute(
    study: &Study,
    gs: &GainStudy,
    sp: &Setpoints,
    instances: Option<u64>,
    seed: Option<u32>,
    choice: BackendChoice,
    adapter: Option<&str>,
    progress: impl FnMut(u64, u64),
) -> Result<Executed, McError> {
    let mc = with_overrides(study, instances, seed)?;
    // the runner samples from the study's [montecarlo]: give it the overridden one
    let study = study.with_montecarlo(mc.clone());
    let started = std::time::Instant::now();
    let run = run(&study, gs, sp, mc.instances, choice, adapter, progress)?;
    let summary = summary(&study, gs, &run, started.elapsed().as_secs_f64());
    Ok(Executed { study, run, summary })
}

// ---------------------------------------------------------------------------------------
// Statistics
// ---------------------------------------------------------------------------------------

/// A count with its fraction and 95 % Clopper–Pearson interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Proportion {
    pub count: u64,
    pub instances: u64,
    /// NaN (`null` in JSON) over no instances.
    pub probability: f64,
    pub ci95: Option<[f64; 2]>,
}

/// A count `k` of `n`, with its interval.
pub fn proportion(k: u64, n: u64) -> Proportion {
    Proportion {
        count: k,
        instances: n,
        probability: if n > 0 { k as f64 / n as f64 } else { f64::NAN },
        ci95: stats::clopper_pearson(k, n, 0.95),
    }
}

/// The p-quantile of `metric` over the point's instances, a diverged instance counting
/// as +∞ (so that a point where more than 5 % diverge has no finite p95).
pub fn quantile_with_diverged(records: &[Record], metric: &str, p: f64) -> f64 {
    let mut v: Vec<f64> = records
        .iter()
        .map(|r| {
            let x = r.metric(metric);
            if r.diverged || !x.is_finite() {
                f64::INFINITY
            } else {
                x
            }
        })
        .collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    stats::quantile_sorted(&v, p)
}

fn mean_of(records: &[Record], metric: &str) -> f64 {
    let v: Vec<f64> = records
        .iter()
        .map(|r| r.metric(metric))
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Which point a row of the summary is.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct PointId {
    /// The controller's name in the study.
    pub controller: String,
    pub law: Law,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub switching: Option<Switching>,
    /// At the study's own gains.
    pub paper_gains: bool,
    /// Added to a grid that lacks the study's gains.
    pub off_grid: bool,
}

/// The measures every gain study reports per point. Every value is NaN (`null` in
/// JSON) where nothing is left to measure. The p95s count a diverged instance as +∞,
/// the means are over the instances that did not diverge.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Measures {
    pub instances: u64,
    pub diverged: Proportion,
    /// p95 of the mean accumulated |error| of the six legs (mm).
    pub p95_error_sum_mm: f64,
    pub p95_peak_leg_error_mm: f64,
    pub mean_error_sum_mm: f64,
    /// Mean |Δ duty| per control step.
    pub chattering: f64,
    pub duty_sign_reversals_per_s: f64,
    pub mean_power_w: f64,
    pub mean_saturated_fraction: f64,
}

impl PointId {
    fn of(p: &Point) -> PointId {
        PointId {
            controller: p.controller.clone(),
            law: p.law,
            switching: p.switching,
            paper_gains: p.paper,
            off_grid: p.off_grid,
        }
    }

    /// What the reports call the point's law: `tanh`, `sign`, `super-twisting`, `PI`.
    pub fn law_label(&self) -> &'static str {
        match (self.law, self.switching) {
            (Law::Smc, Some(Switching::Sign)) => "sign",
            (Law::Smc, _) => "tanh",
            (Law::SuperTwisting, _) => "super-twisting",
            (Law::Pi, _) => "PI",
        }
    }
}

impl Measures {
    fn of(records: &[Record]) -> Measures {
        let n = records.len() as u64;
        Measures {
            instances: n,
            diverged: proportion(records.iter().filter(|x| x.diverged).count() as u64, n),
            p95_error_sum_mm: quantile_with_diverged(records, "mean_abs_error_sum_mm", 0.95),
            p95_peak_leg_error_mm: quantile_with_diverged(records, "peak_leg_error_mm", 0.95),
            mean_error_sum_mm: mean_of(records, "mean_abs_error_sum_mm"),
            chattering: mean_of(records, "chattering_mean_abs_duty_change_per_step"),
            duty_sign_reversals_per_s: mean_of(records, "chattering_duty_sign_reversals_per_s"),
            mean_power_w: mean_of(records, "mean_power_w"),
            mean_saturated_fraction: mean_of(records, "saturated_fraction"),
        }
    }

    /// (mean error, chattering) for the Pareto front; `None` for a point where an
    /// instance diverged (its means are over the instances that did not) or a measure
    /// is missing.
    pub fn front_xy(&self) -> Option<(f64, f64)> {
        (self.diverged.count == 0 && self.mean_error_sum_mm.is_finite() && self.chattering.is_finite())
            .then_some((self.mean_error_sum_mm, self.chattering))
    }
}

/// A controller at its own gains, beside a switching-gain or chattering grid.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ReferencePoint {
    #[serde(flatten)]
    pub id: PointId,
    #[serde(flatten)]
    pub coords: Coords,
    #[serde(flatten)]
    pub measures: Measures,
}

/// The median, p95 and largest time to enter the band (s), `None` when no instance
/// entered it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ReachTimes {
    pub median: Option<f64>,
    pub p95: Option<f64>,
    pub max: Option<f64>,
}

/// The median, p99 and largest settled max |s| / band, `None` when no instance
/// settled in its band.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SettledRatios {
    pub median: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
}

/// The instances of a point that never saturated, and their violations.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Unsaturated {
    pub instances: u64,
    pub violations: u64,
}

/// A point of a switching-gain study: the band check's statistics.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SwitchingPoint {
    #[serde(flatten)]
    pub id: PointId,
    #[serde(flatten)]
    pub coords: Coords,
    #[serde(flatten)]
    pub measures: Measures,
    pub eta_over_eta_min_sampled: f64,
    pub above_eta_min: bool,
    pub above_eta_min_sampled: bool,
    /// Above the saturation limit, where the reaching condition can fail whatever η.
    pub above_saturation: bool,
    /// Every run started outside the band (`|s(0)|` above it on every leg): the check
    /// can fail for each.
    pub starts_outside_band: bool,
    /// `|s(0)|` of the runs (mm/s), every leg's, on the sides `start_sign` gives.
    pub initial_s_mm_s: f64,
    pub band_mm_s: f64,
    pub band_kind: BandKind,
    /// The runs that started outside their band: the ones the counts below are over
    /// (reached, violations, the unsaturated runs and the distributions).
    pub counted: u64,
    /// The runs that started inside their band on some leg, and their violations:
    /// not counted, shown apart.
    pub started_inside_band: Apart,
    /// Counted instances whose sliding variable entered the band on every leg.
    pub reached: u64,
    pub reached_fraction: f64,
    pub reach_time_s: ReachTimes,
    pub violations: u64,
    pub violations_ci95: Option<[f64; 2]>,
    pub violation_probability: f64,
    pub unsaturated: Unsaturated,
    pub settled_max_s_over_band: SettledRatios,
    /// How far past the band the runs that left it went, `max |s| after entry / band`
    /// over the runs that entered it (1 or less for a run that kept to it).
    pub overshoot_after_entry: Overshoot,
}

/// Runs left out of a count because they started inside their band, and how many of
/// them left it: shown apart, never folded into the counted runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Apart {
    pub runs: u64,
    pub violations: u64,
}

/// The distribution of `max |s| after entry / band` over the runs that entered the band.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Overshoot {
    pub median: Option<f64>,
    pub p95: Option<f64>,
    pub p99: Option<f64>,
    pub max: Option<f64>,
}

impl SwitchingPoint {
    /// η of the point.
    pub fn eta(&self) -> f64 {
        self.coords.eta.unwrap_or(f64::NAN)
    }
    /// η / η_min of the point.
    pub fn ratio(&self) -> f64 {
        self.coords.eta_over_eta_min.unwrap_or(f64::NAN)
    }
}

/// Violations over a set of points, with the interval over distinct platforms. Only
/// runs that started outside their band count ([`Record::started_outside`]); the
/// others are in `started_inside_band`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Tally {
    /// Counted runs: those that started outside their band.
    pub instances: u64,
    pub violations: u64,
    /// Runs of these points that started inside their band (not counted), and their
    /// violations.
    pub started_inside_band: Apart,
    /// Runs that neither violated nor entered their band.
    pub not_reached: u64,
    pub platforms: u64,
    pub platforms_violating: u64,
    pub ci95_platforms: Option<[f64; 2]>,
}

/// What a switching-gain study says of its bound, first: whether any η is admissible,
/// and whether the counted runs above the bound kept to their bands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BoundStatus {
    /// No η is admissible for the box (the bound is at or above the saturation
    /// limit, or no start lies outside every band): nothing above the bound to test.
    Inadmissible,
    /// No counted run (one that started outside its band) at a point above the
    /// sampled bound and below saturation: the study shows nothing.
    Untested,
    /// Counted runs above the sampled bound and below saturation, none of which left
    /// its band.
    Held,
    /// A counted run above the sampled bound and below saturation left its band.
    Violated,
}

impl BoundStatus {
    /// Whether a gate on the study passes: only where the bound was tested and held.
    pub fn passes(self) -> bool {
        self == BoundStatus::Held
    }
}

/// The line that opens a box with no admissible η, `None` where one is admissible:
/// "no admissible η: the saturation limit X is below the bound Y", or where the limit
/// is above the bound, the reason there is none.
pub fn inadmissible_line(a: &Analysis) -> Option<String> {
    let why = a.admissible.as_deref()?;
    let why = why.strip_prefix("no admissible η for this box: ").unwrap_or(why);
    Some(if a.eta_saturation <= a.eta_min_sampled {
        format!(
            "no admissible η: the saturation limit {:.4} is below the bound {:.4} ({why})",
            a.eta_saturation, a.eta_min_sampled
        )
    } else {
        format!("no admissible η: {why}")
    })
}

/// The status of a study with bound `a` and the tally `t` of its points above the
/// sampled bound and below saturation, and the line that says it.
pub fn bound_status(a: &Analysis, t: &Tally) -> (BoundStatus, String) {
    if let Some(line) = inadmissible_line(a) {
        return (BoundStatus::Inadmissible, line);
    }
    let apart = |t: &Tally| {
        if t.started_inside_band.runs > 0 {
            format!(
                "; {} more runs started inside their band and are not counted ({} violations among them)",
                t.started_inside_band.runs, t.started_inside_band.violations
            )
        } else {
            String::new()
        }
    };
    if t.instances == 0 {
        return (
            BoundStatus::Untested,
            format!(
                "untested: no run above the sampled bound η_min = {:.4} and below saturation (η_sat = {:.4}) started outside its band, so none counts{}",
                a.eta_min_sampled,
                a.eta_saturation,
                apart(t)
            ),
        );
    }
    let status = if t.violations == 0 {
        BoundStatus::Held
    } else {
        BoundStatus::Violated
    };
    (
        status,
        format!(
            "{}: runs above the sampled bound η_min = {:.4} (and below saturation) that started outside their band: {}, violations {}{}{}",
            if status == BoundStatus::Held { "held" } else { "VIOLATED" },
            a.eta_min_sampled,
            t.instances,
            t.violations,
            if t.not_reached > 0 {
                format!(" ({} runs never entered their band)", t.not_reached)
            } else {
                String::new()
            },
            apart(t)
        ),
    )
}

/// Whether the bound held: the tallies above and below it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Verdict {
    pub above_eta_min: Tally,
    pub above_eta_min_sampled: Tally,
    pub above_eta_min_sampled_unsaturated_path: Tally,
    pub below_eta_min: Tally,
}

/// How close the bound is to what the runs needed, for one switching function.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Tightness {
    pub switching: Switching,
    /// The smallest grid η from which on no point (up to saturation) had a violation;
    /// `None` when even the largest had one.
    pub smallest_clean_eta: Option<f64>,
    /// `η_min (sampled) / smallest_clean_eta`: how conservative the bound is (above 1)
    /// or, below 1, how far under it the runs already held.
    pub bound_over_smallest_clean: Option<f64>,
    /// The largest grid η at which a run violated, if any.
    pub largest_violating_eta: Option<f64>,
    /// The empirical threshold (the smallest η at which no run violates) lies in
    /// `(largest violating η, smallest clean η]` of the grid (`0` below when no point
    /// violated); `None` when even the largest η had a violation.
    pub threshold_interval: Option<[f64; 2]>,
    /// Tightness: threshold / bound (`smallest_clean_eta / η_min sampled`; at most 1
    /// where the bound held), and its interval from `threshold_interval`.
    pub tightness: Option<f64>,
    pub tightness_interval: Option<[f64; 2]>,
    /// The runs at the smallest clean η (none violated) and the one-sided 95 %
    /// (Clopper–Pearson) upper bound they give on the violation probability there,
    /// `1 − 0.05^(1/n)`.
    pub runs_at_smallest_clean: u64,
    pub violation_probability_upper95_at_smallest_clean: Option<f64>,
    /// The settled bound: the same derivation with no reaching-phase errors (what a
    /// run inside its band needs once its reaching errors have decayed). The part of
    /// the sampled bound above it is what the reaching-phase allowance costs.
    pub eta_min_settled: f64,
    /// `smallest_clean_eta / eta_min_settled`: the tightness the bound would have
    /// without the reaching-phase allowance.
    pub tightness_against_settled: Option<f64>,
}

/// A switching-gain study's results.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct SwitchingGainResults {
    /// What the study says of its bound, first ([`bound_status`]).
    pub status: BoundStatus,
    /// The same in words: the line that opens the page and the terminal's output.
    pub status_line: String,
    pub eta_min: f64,
    pub eta_min_sampled: f64,
    pub eta_saturation: f64,
    pub bound: Analysis,
    pub verdict: Verdict,
    /// Per switching function: the smallest η with no violation against the bound.
    pub tightness: Vec<Tightness>,
    pub points: Vec<SwitchingPoint>,
    pub references: Vec<ReferencePoint>,
}

/// [`Tightness`] of each switching function over the points below saturation with
/// counted runs (a point whose runs all started inside their band shows nothing).
fn tightness(points: &[SwitchingPoint], eta_min_sampled: f64, eta_min_settled: f64) -> Vec<Tightness> {
    let mut out = Vec::new();
    for sw in [Switching::Tanh, Switching::Sign] {
        let mut pts: Vec<&SwitchingPoint> = points
            .iter()
            .filter(|p| p.id.switching == Some(sw) && !p.above_saturation && p.counted > 0)
            .collect();
        if pts.is_empty() {
            continue;
        }
        pts.sort_by(|a, b| a.eta().total_cmp(&b.eta()));
        let last_bad = pts.iter().rposition(|p| p.violations > 0);
        let clean = match last_bad {
            None => Some(pts[0].eta()),
            Some(i) => pts.get(i + 1).map(|p| p.eta()),
        };
        let largest_bad = last_bad.map(|i| pts[i].eta());
        let runs = match last_bad {
            None => pts.first().copied(),
            Some(i) => pts.get(i + 1).copied(),
        }
        .map_or(0, |p| p.measures.instances);
        let threshold_interval = clean.map(|c| [largest_bad.unwrap_or(0.0), c]);
        out.push(Tightness {
            switching: sw,
            smallest_clean_eta: clean,
            bound_over_smallest_clean: clean.map(|c| eta_min_sampled / c),
            largest_violating_eta: largest_bad,
            threshold_interval,
            tightness: clean.map(|c| c / eta_min_sampled),
            tightness_interval: threshold_interval.map(|[a, b]| [a / eta_min_sampled, b / eta_min_sampled]),
            runs_at_smallest_clean: runs,
            violation_probability_upper95_at_smallest_clean: (runs > 0)
                .then(|| 1.0 - 0.05f64.powf(1.0 / runs as f64)),
            eta_min_settled,
            tightness_against_settled: clean.map(|c| c / eta_min_settled),
        });
    }
    out
}

/// A point of a chattering study.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ChatteringPoint {
    #[serde(flatten)]
    pub id: PointId,
    #[serde(flatten)]
    pub coords: Coords,
    #[serde(flatten)]
    pub measures: Measures,
    /// On the error–chattering Pareto front of every point of the study.
    pub pareto: bool,
    /// On the front of its own controller's points alone (the SMC's: tanh and sign
    /// together).
    pub pareto_within_controller: bool,
}

/// A chattering study's results.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ChatteringResults {
    pub points: Vec<ChatteringPoint>,
    /// The indices of [`ChatteringResults::points`] on the front of every point.
    pub pareto_front: Vec<usize>,
    pub references: Vec<ReferencePoint>,
    /// The study's controller gains, as written.
    pub paper_gains: RawControllers,
}

/// A point of a gain-margin study.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct MarginPoint {
    #[serde(flatten)]
    pub id: PointId,
    /// The gains scaled ([`margin_axes`]); `scales` are their multiples.
    pub axes: [&'static str; 2],
    #[serde(flatten)]
    pub coords: Coords,
    #[serde(flatten)]
    pub measures: Measures,
    pub failures: Proportion,
    pub diverged_or_saturated: Proportion,
}

impl MarginPoint {
    /// The multiples of the two axes.
    pub fn scales(&self) -> [f64; 2] {
        self.coords.scales.unwrap_or([f64::NAN; 2])
    }
}

/// How far a line of the grid scales before the failure probability passes the
/// threshold: the gain tolerance range along that line.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ToleranceRange {
    pub down_to: Option<f64>,
    pub up_to: Option<f64>,
    /// Whether each end is the grid's (the range may extend beyond it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub at_grid_edge: Option<[bool; 2]>,
    /// Where the lower edge lies, from the points' intervals ([`edge_intervals`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub down_to_interval: Option<EdgeInterval>,
    /// Where the upper edge lies.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub up_to_interval: Option<EdgeInterval>,
    /// Why there is no range.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<&'static str>,
}

/// Where one edge of a tolerance range lies: with the joint confidence of
/// [`EDGE_CONFIDENCE`], the true edge is between `inner` and `outer` (see
/// [`edge_intervals`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct EdgeInterval {
    /// The edge is at least this far out from 1: every point from 1 out to it passes
    /// with confidence (the upper end of its interval is below the threshold). `None`
    /// when the study's own gains are not confirmed to pass: the range may be empty.
    pub inner: Option<f64>,
    /// The edge is at most this far out: the last point before the first one that
    /// fails with confidence (the lower end of its interval above the threshold).
    pub outer: f64,
    /// Whether `outer` is the grid's last point on that side (the edge may lie beyond).
    pub outer_at_grid_edge: bool,
}

/// The joint confidence of the two edge intervals of one line of the grid.
pub const EDGE_CONFIDENCE: f64 = 0.95;

/// One controller's gain tolerance ranges.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct ControllerTolerance {
    /// The controller's name (the key in `summary.json`).
    #[serde(skip)]
    pub controller: String,
    pub law: Law,
    /// The gains scaled.
    pub axes: [&'static str; 2],
    /// Each axis scaled with the other at the study's value.
    pub along: [ToleranceRange; 2],
    /// Both scaled together.
    pub both: ToleranceRange,
}

fn by_controller<S: serde::Serializer>(v: &[ControllerTolerance], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = s.serialize_map(Some(v.len()))?;
    for c in v {
        m.serialize_entry(&c.controller, c)?;
    }
    m.end()
}

/// A gain-margin study's results: its gain tolerance ranges.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct GainMarginResults {
    pub failure_spec: String,
    pub failure_threshold: f64,
    /// In study order; `summary.json` keys them by controller name.
    #[serde(serialize_with = "by_controller")]
    #[schemars(with = "std::collections::BTreeMap<String, ControllerTolerance>")]
    pub gain_tolerance_ranges: Vec<ControllerTolerance>,
    /// The joint confidence of each line's two edge intervals ([`EDGE_CONFIDENCE`]).
    pub edge_confidence: f64,
    /// The study's controller gains, as written.
    pub paper_gains: RawControllers,
    pub points: Vec<MarginPoint>,
}

/// The results of one kind of gain study.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(untagged)]
pub enum Results {
    SwitchingGain(Box<SwitchingGainResults>),
    Chattering(ChatteringResults),
    GainMargin(GainMarginResults),
}

/// A gain study's `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Summary {
    pub study: String,
    pub source: PathBuf,
    /// [`GainStudy::name`].
    pub kind: &'static str,
    pub settings: GainStudy,
    pub instances_per_point: u64,
    /// Every instance run, reference points included.
    pub instances: u64,
    pub sampler: SamplerKind,
    pub seed: u32,
    pub engine: String,
    pub seconds: f64,
    #[serde(flatten)]
    pub results: Results,
}

/// Whether an instance saturated on more than `fraction` of its steps (or diverged).
fn saturated(r: &Record, fraction: f64) -> bool {
    r.diverged || r.metric("saturated_fraction") > fraction
}

fn quantile(v: &[f64], p: f64) -> Option<f64> {
    (!v.is_empty()).then(|| stats::quantile_sorted(v, p))
}

/// The switching-gain measures of a point.
fn switching_point(
    pr: &PointResult,
    eta_min: f64,
    eta_min_sampled: f64,
    eta_saturation: f64,
) -> SwitchingPoint {
    let all = &pr.records;
    let (counted, inside): (Vec<Record>, Vec<Record>) = all.iter().cloned().partition(|x| x.started_outside);
    let r = &counted;
    let n = r.len() as u64;
    let (band, kind) = pr.point.band.expect("switching-gain points carry a band");
    let eta = pr.point.coords.eta.unwrap_or(f64::NAN);
    let reached = r.iter().filter(|x| x.reached()).count() as u64;
    let violations = r.iter().filter(|x| x.violated()).count() as u64;
    let unsat: Vec<&Record> = r.iter().filter(|x| !saturated(x, 0.0)).collect();
    let unsat_viol = unsat.iter().filter(|x| x.violated()).count() as u64;
    let mut times: Vec<f64> = r
        .iter()
        .filter_map(|x| x.band.and_then(|b| b.reach_time_s).filter(|_| !x.diverged))
        .collect();
    times.sort_by(f64::total_cmp);
    let mut ratios: Vec<f64> = r
        .iter()
        .filter_map(|x| x.settled_ratio(pr.point.run.settle_steps, pr.point.run.dt_s))
        .collect();
    ratios.sort_by(f64::total_cmp);
    let mut over: Vec<f64> = r
        .iter()
        .filter(|x| !x.diverged)
        .filter_map(|x| x.band.filter(|b| b.reached || b.violated))
        .map(|b| b.max_abs_s_after_mm_s / b.band_mm_s)
        .collect();
    over.sort_by(f64::total_cmp);
    let fraction = |k: u64| if n > 0 { k as f64 / n as f64 } else { f64::NAN };
    SwitchingPoint {
        id: PointId::of(&pr.point),
        coords: pr.point.coords,
        measures: Measures::of(all),
        eta_over_eta_min_sampled: eta / eta_min_sampled,
        above_eta_min: eta > eta_min,
        above_eta_min_sampled: eta > eta_min_sampled,
        above_saturation: eta > eta_saturation,
        starts_outside_band: inside.is_empty(),
        initial_s_mm_s: pr.point.run.initial_velocity_error_m_s * 1e3,
        band_mm_s: band * 1e3,
        band_kind: kind,
        counted: n,
        started_inside_band: Apart {
            runs: inside.len() as u64,
            violations: inside.iter().filter(|x| x.violated()).count() as u64,
        },
        reached,
        reached_fraction: fraction(reached),
        reach_time_s: ReachTimes {
            median: quantile(&times, 0.5),
            p95: quantile(&times, 0.95),
            max: times.last().copied(),
        },
        violations,
        violations_ci95: stats::clopper_pearson(violations, n, 0.95),
        violation_probability: fraction(violations),
        unsaturated: Unsaturated {
            instances: unsat.len() as u64,
            violations: unsat_viol,
        },
        settled_max_s_over_band: SettledRatios {
            median: quantile(&ratios, 0.5),
            p99: quantile(&ratios, 0.99),
            max: ratios.last().copied(),
        },
        overshoot_after_entry: Overshoot {
            median: quantile(&over, 0.5),
            p95: quantile(&over, 0.95),
            p99: quantile(&over, 0.99),
            max: over.last().copied(),
        },
    }
}

/// The failure measures of a gain-margin point.
fn margin_point(pr: &PointResult, spec: &crate::study::uncertainty::Spec, sat_fraction: f64) -> MarginPoint {
    let r = &pr.records;
    let n = r.len() as u64;
    let fails = r
        .iter()
        .filter(|x| x.diverged || spec.fails(x.metric(&spec.metric)))
        .count() as u64;
    let sat = r.iter().filter(|x| saturated(x, sat_fraction)).count() as u64;
    MarginPoint {
        id: PointId::of(&pr.point),
        axes: margin_axes(pr.point.law),
        coords: pr.point.coords,
        measures: Measures::of(r),
        failures: proportion(fails, n),
        diverged_or_saturated: proportion(sat, n),
    }
}

fn reference_point(pr: &PointResult) -> ReferencePoint {
    ReferencePoint {
        id: PointId::of(&pr.point),
        coords: pr.point.coords,
        measures: Measures::of(&pr.records),
    }
}

/// The contiguous range of scales around 1 on a line of the grid whose failure
/// probability stays at or under the threshold: `(lowest, highest)` passing scale, or
/// `None` when the study's own gains fail (or 1 is not on the line).
///
/// ```
/// use hexrobust::analysis::gain_study::tolerance_along;
/// // (scale, failure probability), sorted by scale
/// let line = [(0.1, 0.6), (0.3, 0.04), (1.0, 0.0), (3.0, 0.02), (10.0, 0.3)];
/// assert_eq!(tolerance_along(&line, 0.05), Some((0.3, 3.0)));
/// ```
pub fn tolerance_along(line: &[(f64, f64)], threshold: f64) -> Option<(f64, f64)> {
    // line: (scale, failure probability), sorted by scale
    let home = home_of(line.iter().map(|p| p.0))?;
    if line[home].1 > threshold {
        return None;
    }
    let mut lo = home;
    while lo > 0 && line[lo - 1].1 <= threshold {
        lo -= 1;
    }
    let mut hi = home;
    while hi + 1 < line.len() && line[hi + 1].1 <= threshold {
        hi += 1;
    }
    Some((line[lo].0, line[hi].0))
}

/// The index of scale 1 on a line, if 1 is on it.
fn home_of(scales: impl Iterator<Item = f64>) -> Option<usize> {
    let (i, s) = scales
        .enumerate()
        .min_by(|a, b| a.1.ln().abs().total_cmp(&b.1.ln().abs()))?;
    (s.ln().abs() <= 1e-9).then_some(i)
}

/// The intervals of the two edges of a line's tolerance range, `(lower edge, upper
/// edge)`, from the failure counts `(scale, failures, instances)` of its points
/// (sorted by scale); `None` when 1 is not on the line or the study's own gains fail
/// with confidence.
///
/// Each point gets the Clopper–Pearson interval `[L_i, U_i]` of its failure probability
/// at level `1 − (1 − confidence)/m`, `m` the points on the line. A point *passes with
/// confidence* when `U_i < τ` and *fails with confidence* when `L_i > τ`; in between
/// its interval straddles the threshold and the data cannot tell. Walking out from
/// scale 1, an edge's `inner` end is the last point of the run that passes with
/// confidence, and its `outer` end the last point before the first that fails with
/// confidence. If every point's interval holds its true probability `p_i` — jointly
/// with probability at least `confidence`, by Bonferroni's inequality, whatever the
/// dependence between points (they run the same platforms) — then a point with
/// `U_i < τ` truly passes (`p_i ≤ U_i < τ`) and one with `L_i > τ` truly fails, so the
/// true edge (the last grid scale reached from 1 through points with `p_i ≤ τ`) lies
/// between `inner` and `outer`. The estimate of [`tolerance_along`] lies there too,
/// since `L_i ≤ p̂_i ≤ U_i`.
///
/// ```
/// use hexrobust::analysis::gain_study::edge_intervals;
/// // 100 instances per point, threshold 0.1: 0.3 is undecided (9/100), 0.1 fails
/// let line = [(0.1, 60, 100), (0.3, 9, 100), (1.0, 0, 100), (3.0, 1, 100), (10.0, 2, 100)];
/// let (down, up) = edge_intervals(&line, 0.1, 0.95).unwrap();
/// assert_eq!((down.inner, down.outer), (Some(1.0), 0.3));
/// assert_eq!((up.inner, up.outer, up.outer_at_grid_edge), (Some(10.0), 10.0, true));
/// ```
pub fn edge_intervals(
    line: &[(f64, u64, u64)],
    threshold: f64,
    confidence: f64,
) -> Option<(EdgeInterval, EdgeInterval)> {
    let home = home_of(line.iter().map(|p| p.0))?;
    let level = 1.0 - (1.0 - confidence) / line.len() as f64;
    let ci: Vec<[f64; 2]> = line
        .iter()
        .map(|&(_, k, n)| stats::clopper_pearson(k, n, level).unwrap_or([0.0, 1.0]))
        .collect();
    if ci[home][0] > threshold {
        return None;
    }
    let walk = |step: &dyn Fn(usize) -> Option<usize>| {
        let run = |ok: &dyn Fn(usize) -> bool| -> Option<usize> {
            if !ok(home) {
                return None;
            }
            let mut i = home;
            while let Some(j) = step(i).filter(|&j| ok(j)) {
                i = j;
            }
            Some(i)
        };
        let inner = run(&|i| ci[i][1] < threshold);
        let outer = run(&|i| ci[i][0] <= threshold).expect("the study's own gains are not confirmed failing");
        EdgeInterval {
            inner: inner.map(|i| line[i].0),
            outer: line[outer].0,
            outer_at_grid_edge: step(outer).is_none(),
        }
    };
    let n = line.len();
    Some((
        walk(&|i| i.checked_sub(1)),
        walk(&|i| (i + 1 < n).then_some(i + 1)),
    ))
}

/// The study's summary: what `summary.json` holds.
pub fn summary(study: &Study, gs: &GainStudy, run: &StudyRun, seconds: f64) -> Summary {
    let mc = study
        .montecarlo
        .as_ref()
        .expect("validated: a gain study has [montecarlo]");
    let (grid, refs): (Vec<&PointResult>, Vec<&PointResult>) =
        run.points.iter().partition(|p| !p.point.reference);
    let references: Vec<ReferencePoint> = refs.iter().map(|p| reference_point(p)).collect();
    let results = match gs {
        GainStudy::SwitchingGain { .. } => {
            let a = run.analysis.clone().expect("a switching-gain run has its bound");
            let pts: Vec<SwitchingPoint> = grid
                .iter()
                .map(|p| switching_point(p, a.continuous.eta_min, a.eta_min_sampled, a.eta_saturation))
                .collect();
            // Every point runs the same platforms, so the runs of several points are not
            // independent: the interval is over distinct platforms (a platform counts as
            // violating if it violated at any of the points), the conservative reading.
            let tally = |f: &dyn Fn(&SwitchingPoint) -> bool| {
                let (mut n, mut k, mut unreached) = (0u64, 0u64, 0u64);
                let mut apart = Apart::default();
                let mut platforms = std::collections::BTreeMap::<u64, bool>::new();
                for (p, pr) in pts.iter().zip(&grid).filter(|(p, _)| f(p)) {
                    n += p.counted;
                    k += p.violations;
                    apart.runs += p.started_inside_band.runs;
                    apart.violations += p.started_inside_band.violations;
                    for r in pr.records.iter().filter(|r| r.started_outside) {
                        *platforms.entry(r.index).or_default() |= r.violated();
                        unreached += u64::from(!r.violated() && !r.reached());
                    }
                }
                let np = platforms.len() as u64;
                let kp = platforms.values().filter(|v| **v).count() as u64;
                Tally {
                    instances: n,
                    violations: k,
                    started_inside_band: apart,
                    not_reached: unreached,
                    platforms: np,
                    platforms_violating: kp,
                    ci95_platforms: stats::clopper_pearson(kp, np, 0.95),
                }
            };
            let verdict = Verdict {
                above_eta_min: tally(&|p| p.above_eta_min),
                above_eta_min_sampled: tally(&|p| p.above_eta_min_sampled),
                above_eta_min_sampled_unsaturated_path: tally(&|p| {
                    p.above_eta_min_sampled && p.eta() <= a.eta_saturation
                }),
                below_eta_min: tally(&|p| !p.above_eta_min),
            };
            let (status, status_line) = bound_status(&a, &verdict.above_eta_min_sampled_unsaturated_path);
            Results::SwitchingGain(Box::new(SwitchingGainResults {
                status,
                status_line,
                eta_min: a.continuous.eta_min,
                eta_min_sampled: a.eta_min_sampled,
                eta_saturation: a.eta_saturation,
                tightness: tightness(&pts, a.eta_min_sampled, a.settled.eta_min),
                bound: a,
                verdict,
                points: pts,
                references,
            }))
        }
        GainStudy::Chattering { .. } => {
            let measures: Vec<Measures> = grid.iter().map(|p| Measures::of(&p.records)).collect();
            let xy: Vec<Option<(f64, f64)>> = measures.iter().map(Measures::front_xy).collect();
            let front = pareto(&xy);
            // the front of each controller's points alone
            let mut within = vec![false; grid.len()];
            let mut names: Vec<&str> = grid.iter().map(|p| p.point.controller.as_str()).collect();
            names.dedup();
            for name in names {
                let of: Vec<usize> = (0..grid.len())
                    .filter(|&i| grid[i].point.controller == name)
                    .collect();
                let sub: Vec<Option<(f64, f64)>> = of.iter().map(|&i| xy[i]).collect();
                for k in pareto(&sub) {
                    within[of[k]] = true;
                }
            }
            let points = grid
                .iter()
                .zip(measures)
                .enumerate()
                .map(|(i, (p, measures))| ChatteringPoint {
                    id: PointId::of(&p.point),
                    coords: p.point.coords,
                    measures,
                    pareto: front.contains(&i),
                    pareto_within_controller: within[i],
                })
                .collect();
            Results::Chattering(ChatteringResults {
                points,
                pareto_front: front,
                references,
                paper_gains: study.written.controllers.clone(),
            })
        }
        GainStudy::GainMargin {
            spec,
            threshold,
            saturated_steps_fraction,
            spec_name,
            scales,
            controllers,
        } => {
            let sp = &mc.specs[*spec];
            let pts: Vec<MarginPoint> = grid
                .iter()
                .map(|p| margin_point(p, sp, *saturated_steps_fraction))
                .collect();
            let lowest = scales.iter().copied().fold(f64::INFINITY, f64::min);
            let highest = scales.iter().copied().fold(0.0, f64::max);
            let ranges = controllers
                .iter()
                .map(|name| {
                    // (scale, failures, instances) along a line, sorted by scale
                    let of = |pick: &dyn Fn(f64, f64) -> Option<f64>| -> Vec<(f64, u64, u64)> {
                        let mut v: Vec<(f64, u64, u64)> = pts
                            .iter()
                            .filter(|p| p.id.controller == *name)
                            .filter_map(|p| {
                                let [x, y] = p.scales();
                                Some((pick(x, y)?, p.failures.count, p.failures.instances))
                            })
                            .collect();
                        v.sort_by(|p, q| p.0.total_cmp(&q.0));
                        v
                    };
                    let one = |v: f64| (v.ln().abs() < 1e-9).then_some(());
                    let entry = |line: &[(f64, u64, u64)]| {
                        let probabilities: Vec<(f64, f64)> = line
                            .iter()
                            .map(|&(s, k, n)| (s, if n > 0 { k as f64 / n as f64 } else { f64::NAN }))
                            .collect();
                        match tolerance_along(&probabilities, *threshold) {
                            Some((lo, hi)) => {
                                let edges = edge_intervals(line, *threshold, EDGE_CONFIDENCE);
                                ToleranceRange {
                                    down_to: Some(lo),
                                    up_to: Some(hi),
                                    at_grid_edge: Some([
                                        lo <= lowest * (1.0 + 1e-9),
                                        hi >= highest * (1.0 - 1e-9),
                                    ]),
                                    down_to_interval: edges.map(|e| e.0),
                                    up_to_interval: edges.map(|e| e.1),
                                    note: None,
                                }
                            }
                            None => ToleranceRange {
                                down_to: None,
                                up_to: None,
                                at_grid_edge: None,
                                down_to_interval: None,
                                up_to_interval: None,
                                note: Some(if line.iter().any(|p| p.0.ln().abs() < 1e-9) {
                                    "fails at the study's own gains"
                                } else {
                                    "1 is not on the grid"
                                }),
                            },
                        }
                    };
                    let law = named(study, name).law;
                    ControllerTolerance {
                        controller: name.clone(),
                        law,
                        axes: margin_axes(law),
                        along: [
                            entry(&of(&|x, y| one(y).map(|_| x))),
                            entry(&of(&|x, y| one(x).map(|_| y))),
                        ],
                        both: entry(&of(&|x, y| ((x / y).ln().abs() < 1e-9).then_some(x))),
                    }
                })
                .collect();
            Results::GainMargin(GainMarginResults {
                failure_spec: spec_name.clone(),
                failure_threshold: *threshold,
                gain_tolerance_ranges: ranges,
                edge_confidence: EDGE_CONFIDENCE,
                paper_gains: study.written.controllers.clone(),
                points: pts,
            })
        }
    };
    Summary {
        study: study.name.clone(),
        source: study.source.clone(),
        kind: gs.name(),
        settings: gs.clone(),
        instances_per_point: run.instances_per_point,
        instances: run.instances_per_point * run.points.len() as u64,
        sampler: mc.sampler,
        seed: mc.seed,
        engine: run.backends.join(", then "),
        seconds,
        results,
    }
}

/// The indices of the points on the Pareto front of (mean error, chattering), both
/// minimised: no other point is at least as good on both and better on one. A point
/// without a position (`None`: one where an instance diverged, see
/// [`Measures::front_xy`]) is kept off the front and dominates none.
pub fn pareto(xy: &[Option<(f64, f64)>]) -> Vec<usize> {
    (0..xy.len())
        .filter(|&i| {
            let Some((x, y)) = xy[i] else { return false };
            !xy.iter()
                .enumerate()
                .any(|(j, o)| j != i && o.is_some_and(|(a, b)| a <= x && b <= y && (a < x || b < y)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::StartSign;
    use std::path::Path;

    const SG: &str = include_str!("../../studies/switching_gain.toml");

    fn study_with(old: &str, new: &str) -> Study {
        assert!(
            SG.contains(old),
            "fixture text `{old}` not in switching_gain.toml"
        );
        Study::parse(
            &SG.replacen(old, new, 1),
            Path::new("studies/switching_gain.toml"),
        )
        .unwrap()
    }

    /// A deliberately too-small η (a tenth of the bound) produces violations the study
    /// detects, and η above the sampled bound (1.5 η_min, below saturation) none, on
    /// the same 24 instances over the first 2 s of the path (the reaching phase from
    /// outside every band and the start of the sweep), on the CPU; every run starts
    /// outside its band.
    #[test]
    fn a_too_small_eta_is_caught_and_a_large_enough_one_holds() {
        let study = study_with(
            "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
            "eta_over_eta_min = [0.1, 1.5]",
        );
        let gs = study.gain_study.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(2000);
        let run = run(&study, &gs, &sp, 24, BackendChoice::Cpu, None, |_, _| {}).unwrap();
        let s = summary(&study, &gs, &run, 0.0);
        let a = run.analysis.unwrap();
        assert!(
            1.5 * a.continuous.eta_min > a.eta_min_sampled && 1.5 * a.continuous.eta_min < a.eta_saturation,
            "the test needs 1.5 η_min above the sampled bound and below saturation"
        );
        let Results::SwitchingGain(sg) = &s.results else {
            panic!("a switching-gain summary")
        };
        assert_eq!(sg.points.len(), 4);
        for p in &sg.points {
            let (r, v, n) = (p.ratio(), p.violations, p.measures.instances);
            let sw = p.id.switching;
            assert_eq!(n, 24);
            assert!(
                p.starts_outside_band,
                "{sw:?} at {r}: |s(0)| {} mm/s, band {} mm/s",
                p.initial_s_mm_s, p.band_mm_s
            );
            if r < 1.0 {
                assert!(v >= 12, "{sw:?} at η/η_min = {r}: only {v} of {n} violations");
            } else {
                assert_eq!(v, 0, "{sw:?} at η/η_min = {r}: {v} violations");
                assert_eq!(p.reached_fraction, 1.0);
            }
        }
        assert_eq!(sg.verdict.above_eta_min_sampled.violations, 0);
        assert!(sg.verdict.below_eta_min.violations >= 24);
        // the study's other controller runs at its own gains beside the grid, and
        // counts in no tally
        let names: Vec<&str> = sg.references.iter().map(|r| r.id.controller.as_str()).collect();
        assert_eq!(names, ["pi"]);
        assert_eq!(sg.references[0].measures.instances, 24);
        assert_eq!(s.instances, 24 * 5);
        let tallied = sg.verdict.above_eta_min.instances + sg.verdict.below_eta_min.instances;
        assert_eq!(tallied, 24 * 4);
    }

    /// Runs that start inside their band do not count: the same points as the study's,
    /// started on the surface (|s(0)| = 0), give no counted run, a status of
    /// `untested` and every run shown apart with its violations, never "violations 0"
    /// as a pass; started off it, the same points count every run.
    #[test]
    fn runs_that_start_inside_their_band_are_not_counted() {
        let study = study_with(
            "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
            "eta_over_eta_min = [0.25, 1.5]",
        );
        let gs = study.gain_study.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(600);
        let a = analysis(&study, &gs, &sp).unwrap();
        let counted = |on_surface: bool| {
            let mut pts = points(&study, &gs, a.as_ref());
            if on_surface {
                for p in pts.iter_mut().filter(|p| p.band.is_some()) {
                    p.run.initial_velocity_error_m_s = 0.0;
                }
            }
            let run = run_points(
                &study,
                a.clone(),
                pts,
                &sp,
                6,
                BackendChoice::Cpu,
                None,
                |_, _| {},
            )
            .unwrap();
            for p in run.points.iter().filter(|p| p.point.band.is_some()) {
                for r in &p.records {
                    let s0 = r.initial_s_min_m_s.unwrap();
                    assert_eq!(r.started_outside, s0 > p.point.band.unwrap().0, "{s0}");
                }
            }
            let Results::SwitchingGain(sg) = summary(&study, &gs, &run, 0.0).results else {
                panic!("a switching-gain summary")
            };
            sg
        };
        let inside = counted(true);
        assert_eq!(inside.status, BoundStatus::Untested, "{}", inside.status_line);
        assert!(
            inside.status_line.starts_with("untested:"),
            "{}",
            inside.status_line
        );
        let t = inside.verdict.above_eta_min_sampled_unsaturated_path;
        assert_eq!((t.instances, t.violations, t.platforms), (0, 0, 0));
        assert_eq!(
            t.started_inside_band.runs, 12,
            "tanh and sign at 1.5 η_min, 6 each"
        );
        for p in &inside.points {
            assert_eq!(p.counted, 0);
            assert_eq!(p.violations, 0);
            assert!(!p.starts_outside_band);
            assert_eq!(p.started_inside_band.runs, 6);
            assert_eq!(p.measures.instances, 6, "the performance measures keep every run");
        }
        // the small η's runs that left the band are shown apart, not hidden
        let apart: u64 = inside
            .points
            .iter()
            .map(|p| p.started_inside_band.violations)
            .sum();
        assert_eq!(apart, inside.verdict.below_eta_min.started_inside_band.violations);
        assert!(
            inside.tightness.is_empty(),
            "no point with counted runs: no tightness"
        );
        let outside = counted(false);
        assert_eq!(outside.status, BoundStatus::Held, "{}", outside.status_line);
        let t = outside.verdict.above_eta_min_sampled_unsaturated_path;
        assert_eq!((t.instances, t.started_inside_band.runs), (12, 0));
        assert!(outside
            .points
            .iter()
            .all(|p| p.counted == 6 && p.starts_outside_band));
    }

    /// The start's sides: `alternate` puts leg i of instance k on side (−1)^(k+i),
    /// three legs on each side; `random` is the seed's, the same on every call, with
    /// both sides among the legs of a few instances; the initial state carries the
    /// signed error, and the true s(0) is it.
    #[test]
    fn the_start_signs_are_the_documented_sides() {
        let study = study_with("seed = 11", "seed = 11");
        let sp = study.setpoints().unwrap().truncated(10);
        let mut run = study.run_spec(study.controller("smc").unwrap());
        run.initial_velocity_error_m_s = 0.03;
        let sensor = crate::model::sensor::Sensor::<f64>::new(
            run.sensor_bits,
            run.geometry.stroke_m(),
            run.velocity_cutoff_hz,
            run.dt_s,
        );
        let mut random = Vec::new();
        for k in 0..8u32 {
            let mut inst = study.nominal_instance();
            inst.index = k;
            for sign in [
                StartSign::Positive,
                StartSign::Negative,
                StartSign::Alternate,
                StartSign::Random,
            ] {
                run.start_sign = sign;
                let signs: Vec<f64> = (0..6).map(|i| sign.of(run.seed, k, i)).collect();
                match sign {
                    StartSign::Positive => assert!(signs.iter().all(|s| *s == 1.0)),
                    StartSign::Negative => assert!(signs.iter().all(|s| *s == -1.0)),
                    StartSign::Alternate => {
                        for (i, s) in signs.iter().enumerate() {
                            assert_eq!(
                                *s,
                                if (k as usize + i).is_multiple_of(2) {
                                    1.0
                                } else {
                                    -1.0
                                }
                            );
                        }
                    }
                    StartSign::Random => {
                        let again: Vec<f64> = (0..6).map(|i| sign.of(run.seed, k, i)).collect();
                        assert_eq!(signs, again, "deterministic");
                        random.extend(signs.iter().copied());
                    }
                }
                for (i, s) in signs.iter().enumerate() {
                    let (_, v, ..) = run.initial_leg::<f64>(&sensor, &sp, &inst, i);
                    assert!(
                        (v - sp.v_d[0][i] - s * 0.03).abs() < 1e-15,
                        "{sign:?} leg {i}: {v}"
                    );
                    let lp = 40.0;
                    assert_eq!(run.initial_s_m_s(&inst, i, lp), s * 0.03);
                }
            }
        }
        let up = random.iter().filter(|s| **s > 0.0).count();
        assert!(up > 10 && up < 38, "{up} of 48 legs positive");
        // a different seed draws different sides
        let other: Vec<f64> = (0..48)
            .map(|j| StartSign::Random.of(run.seed + 1, j / 6, (j % 6) as usize))
            .collect();
        assert_ne!(other, random);
    }

    /// A negative start is no longer refused: the study's own points started on the
    /// negative side hold above the bound, and a too-small η is caught there too.
    #[test]
    fn starts_below_the_surface_are_checked_too() {
        let study = study_with(
            "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
            "eta_over_eta_min = [0.1, 1.5]\nstart_sign = \"negative\"",
        );
        let gs = study.gain_study.clone().unwrap();
        let GainStudy::SwitchingGain { start_sign, .. } = &gs else {
            panic!("a switching-gain study")
        };
        assert_eq!(*start_sign, StartSign::Negative);
        let sp = study.setpoints().unwrap().truncated(2000);
        let run = run(&study, &gs, &sp, 12, BackendChoice::Cpu, None, |_, _| {}).unwrap();
        let Results::SwitchingGain(sg) = summary(&study, &gs, &run, 0.0).results else {
            panic!("a switching-gain summary")
        };
        for p in &sg.points {
            assert_eq!(p.counted, 12, "every run starts outside its band");
            if p.ratio() < 1.0 {
                assert!(
                    p.violations > 0,
                    "{:?} at {}: none caught",
                    p.id.switching,
                    p.ratio()
                );
            } else {
                assert_eq!(p.violations, 0, "{:?}", p.id.switching);
                assert_eq!(p.reached, 12);
            }
        }
        assert_eq!(sg.status, BoundStatus::Held, "{}", sg.status_line);
    }

    /// The check itself on the nominal platform started 60 mm/s off the surface: a
    /// band wider than that is entered at once and kept; a band too narrow to enter is
    /// neither reached nor a violation.
    #[test]
    fn the_band_check_flags_leaving_the_band_only() {
        let study = study_with("seed = 11", "seed = 11");
        let sp = study.setpoints().unwrap().truncated(1500);
        let mut run = study.run_spec(study.controller("smc").unwrap());
        run.initial_velocity_error_m_s = 0.06;
        let inst = study.nominal_instance();
        let check = |band: f64| {
            let mut r = run.clone();
            r.band_m_s = band;
            let (m, _) = crate::kernel::simulate::<f64>(
                &crate::kernel::Scenario {
                    run: r,
                    instance: inst,
                },
                &sp,
                crate::kernel::Record::None,
            );
            m.band.unwrap()
        };
        let wide = check(0.07);
        assert!(
            wide.reached && !wide.violated && wide.reach_time_s == Some(0.0),
            "{wide:?}"
        );
        let never = check(1e-9);
        assert!(
            !never.reached && !never.violated && never.reach_time_s.is_none(),
            "{never:?}"
        );
        // the settled maximum never exceeds the maximum after entry
        assert!(wide.max_abs_s_settled_mm_s <= wide.max_abs_s_after_mm_s);
        assert!(wide.max_abs_s_after_mm_s <= 70.0);
    }

    #[test]
    fn tolerance_ranges_are_the_contiguous_passing_run_around_one() {
        let line = [(0.1, 0.5), (0.3, 0.0), (1.0, 0.02), (3.0, 0.04), (10.0, 0.2)];
        assert_eq!(tolerance_along(&line, 0.05), Some((0.3, 3.0)));
        assert_eq!(tolerance_along(&line, 0.01), None);
        let gap = [(0.1, 0.0), (0.3, 0.9), (1.0, 0.0), (3.0, 0.0)];
        assert_eq!(tolerance_along(&gap, 0.05), Some((1.0, 3.0)));
        assert_eq!(
            tolerance_along(&[(0.5, 0.0), (2.0, 0.0)], 0.05),
            None,
            "1 is not on the grid"
        );
    }

    /// The edges' intervals on lines of random counts: each contains the estimate of
    /// `tolerance_along` (`L ≤ p̂ ≤ U` for Clopper–Pearson), the inner end is the last
    /// confident pass walking out from 1 and the outer the last point before a
    /// confident failure, at the Bonferroni level over the line's points (checked
    /// against `clopper_pearson` directly).
    #[test]
    fn edge_intervals_bracket_the_estimate_and_follow_the_points_intervals() {
        let mut x = 0.77_f64;
        let mut next = || {
            x = (x * 7.31 + 0.17).fract();
            x
        };
        let scales = [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0];
        for _ in 0..400 {
            let n = 20 + (next() * 300.0) as u64;
            let tau = 0.02 + 0.3 * next();
            // failure probability rising away from 1 at a random rate on each side
            let (a, b) = (next() * 2.0, next() * 2.0);
            let line: Vec<(f64, u64, u64)> = scales
                .iter()
                .map(|&s: &f64| {
                    let p = ((if s < 1.0 { a } else { b }) * s.ln().abs() * next()).min(1.0);
                    (s, (p * n as f64).round() as u64, n)
                })
                .collect();
            let prob: Vec<(f64, f64)> = line.iter().map(|&(s, k, n)| (s, k as f64 / n as f64)).collect();
            let Some((lo, hi)) = tolerance_along(&prob, tau) else {
                continue;
            };
            let (down, up) = edge_intervals(&line, tau, 0.95).expect("an estimate has its intervals");
            let level = 1.0 - 0.05 / scales.len() as f64;
            let ci: Vec<[f64; 2]> = line
                .iter()
                .map(|&(_, k, n)| stats::clopper_pearson(k, n, level).unwrap())
                .collect();
            let home = 3;
            // upward
            let mut inner = None;
            for i in home..scales.len() {
                if ci[i][1] < tau {
                    inner = Some(scales[i]);
                } else {
                    break;
                }
            }
            let mut outer = home;
            while outer + 1 < scales.len() && ci[outer + 1][0] <= tau {
                outer += 1;
            }
            assert_eq!(up.inner, inner, "{line:?} τ = {tau}");
            assert_eq!(up.outer, scales[outer], "{line:?} τ = {tau}");
            assert_eq!(up.outer_at_grid_edge, outer + 1 == scales.len());
            assert!(
                up.inner.is_none_or(|i| i <= hi) && hi <= up.outer,
                "{up:?} vs {hi}"
            );
            assert!(
                down.inner.is_none_or(|i| i >= lo) && lo >= down.outer,
                "{down:?} vs {lo}"
            );
            assert_eq!(
                down.inner.is_none(),
                up.inner.is_none(),
                "both hinge on the point at 1"
            );
        }
        // a study whose own gains fail with confidence has neither range nor intervals
        let failing = [(0.5, 0, 100), (1.0, 80, 100), (2.0, 0, 100)];
        assert_eq!(edge_intervals(&failing, 0.1, 0.95), None);
    }

    #[test]
    fn the_pareto_front_keeps_only_undominated_points() {
        let pts = [
            Some((1.0, 5.0)),
            Some((2.0, 2.0)),
            Some((3.0, 3.0)),
            Some((4.0, 1.0)),
            Some((2.0, 2.0)),
            None,
        ];
        // (3, 3) is dominated by (2, 2); the two equal points do not dominate each other
        assert_eq!(pareto(&pts), vec![0, 1, 3, 4]);
        // a point off the front (diverged) dominates none
        assert_eq!(pareto(&[Some((2.0, 2.0)), None]), vec![0]);
    }

    #[test]
    fn bad_gain_study_sections_name_the_field() {
        let bad = |old: &str, new: &str, field: &str| {
            let e = Study::parse(&SG.replacen(old, new, 1), Path::new("studies/x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{e}");
        };
        bad(
            "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
            "eta_over_eta_min = [0.0, 1.0]",
            "switching_gain.eta_over_eta_min",
        );
        bad("epsilon_n = 2.0", "epsilon_n = -1.0", "switching_gain.epsilon_n");
        bad("[switching_gain]", "[switching_gain]\nbogus = 1", "bogus");
        bad(
            "[montecarlo]\ninstances",
            "[montecarlox]\ninstances",
            "montecarlox",
        );
        let gm = include_str!("../../studies/gain_margin.toml");
        let e = Study::parse(
            &gm.replacen(
                "failure_spec = \"leg error over 5 mm\"",
                "failure_spec = \"nope\"",
                1,
            ),
            Path::new("studies/x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("gain_margin.failure_spec") && e.contains("leg error over 5 mm"),
            "{e}"
        );
        let e = Study::parse(
            &gm.replacen("failure_threshold = 0.1", "failure_threshold = 1.5", 1),
            Path::new("studies/x.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("gain_margin.failure_threshold"), "{e}");
        for (old, new, field) in [
            ("epsilon_n = 2.0", "epsilon_n = nan", "switching_gain.epsilon_n"),
            ("epsilon_n = 2.0", "epsilon_n = inf", "switching_gain.epsilon_n"),
            ("epsilon_n = 2.0", "epsilon_n = 0.0", "switching_gain.epsilon_n"),
            (
                "initial_velocity_error_mm_s = 20.0",
                "initial_velocity_error_mm_s = nan",
                "switching_gain.initial_velocity_error_mm_s",
            ),
            (
                "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 100000000000, log = true }",
                "switching_gain.eta_over_eta_min.steps",
            ),
            (
                "eta_over_eta_min = [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]",
                "eta_over_eta_min = { from = 0.1, to = 10.0, steps = 6000, log = true }",
                "switching_gain",
            ),
        ] {
            bad(old, new, &format!("field `{field}`"));
        }
        for (old, new, field) in [
            (
                "failure_threshold = 0.1",
                "failure_threshold = nan",
                "gain_margin.failure_threshold",
            ),
            (
                "saturated_steps_fraction = 0.01",
                "saturated_steps_fraction = 1.0",
                "gain_margin.saturated_steps_fraction",
            ),
            (
                "scale = { from = 0.1, to = 10.0, steps = 7, log = true }",
                "scale = { from = 0.1, to = 10.0, steps = 100, log = true }",
                "gain_margin",
            ),
        ] {
            let e = Study::parse(&gm.replacen(old, new, 1), Path::new("studies/x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("field `{field}`")), "{e}");
        }
        let s = Study::parse(SG, Path::new("studies/x.toml")).unwrap();
        assert_eq!(s.epsilon_n(), Some(2.0));
        // 7 ratios × 2 switching functions, and the PI at its own gains
        assert_eq!(s.grid_points(), 15);
        let s = Study::parse(
            &SG.replacen("epsilon_n = 2.0", "epsilon_n = 0.25", 1),
            Path::new("studies/x.toml"),
        )
        .unwrap();
        assert_eq!(s.epsilon_n(), Some(0.25));
    }

    const CH: &str = include_str!("../../studies/chattering.toml");

    fn refused(text: &str) -> String {
        Study::parse(text, Path::new("studies/chattering.toml"))
            .unwrap_err()
            .to_string()
    }

    /// `controller` keys name a controller of the study, of the law the section
    /// studies; without one, the study's only controller of that law.
    #[test]
    fn the_gain_studies_name_their_controllers() {
        let e = refused(&SG.replacen(
            "[switching_gain]\n",
            "[switching_gain]\ncontroller = \"nope\"\n",
            1,
        ));
        assert!(
            e.contains("field `switching_gain.controller`: `nope` is not a controller of this study")
                && e.contains("pi (pi), smc (smc)"),
            "{e}"
        );
        let e = refused(&SG.replacen("[switching_gain]\n", "[switching_gain]\ncontroller = \"pi\"\n", 1));
        assert!(
            e.contains("field `switching_gain.controller`: `pi` is a pi controller, not smc"),
            "{e}"
        );
        // two SMCs: the section must say which
        let two = "\n[controllers.fast]\nlaw = \"smc\"\nlambda_p_per_s = 0.8\nlambda_i_per_s2 = 0.02\neta = 0.3\nphi_mm_s = 20.0\nswitching = \"tanh\"\n";
        let e = refused(&format!("{CH}{two}"));
        assert!(
            e.contains("field `chattering.controller`: is not given, and the study has 2 smc controllers"),
            "{e}"
        );
        let s = Study::parse(
            &format!("{CH}{two}").replacen("[chattering]\n", "[chattering]\ncontroller = \"fast\"\n", 1),
            Path::new("studies/chattering.toml"),
        )
        .unwrap();
        match s.gain_study.unwrap() {
            GainStudy::Chattering {
                controller,
                references,
                super_twisting,
                ..
            } => {
                assert_eq!(controller, "fast");
                assert_eq!(super_twisting.unwrap().controller, "stw");
                assert_eq!(references, ["pi", "smc"], "the others, in study order");
            }
            other => panic!("{other:?}"),
        }
        // the super-twisting grid: a controller of that law, positive gains, known keys
        for (old, new, want) in [
            (
                "controller = \"stw\"\n",
                "controller = \"smc\"\n",
                "field `chattering.super_twisting.controller`: `smc` is a smc controller, not super_twisting",
            ),
            (
                "controller = \"stw\"\n",
                "controller = \"twister\"\n",
                "field `chattering.super_twisting.controller`: `twister` is not a controller of this study",
            ),
            (
                "k1_per_sqrt_m_s = [",
                "k1_per_sqrt_m_s = [0.0, ",
                "field `chattering.super_twisting.k1_per_sqrt_m_s`",
            ),
            (
                "k2_per_s = [",
                "k2_per_s = [-1.0, ",
                "field `chattering.super_twisting.k2_per_s`",
            ),
            ("controller = \"stw\"\n", "controller = \"stw\"\nk3 = 1.0\n", "k3"),
        ] {
            assert!(CH.contains(old), "fixture text `{old}` not in chattering.toml");
            let e = refused(&CH.replacen(old, new, 1));
            assert!(e.contains(want), "{want}: {e}");
        }
        // a grid over super-twisting gains in a study without a super-twisting
        // controller (the file's last table)
        let without = &CH[..CH.find("[controllers.stw]").unwrap()];
        let e = refused(without);
        assert!(
            e.contains(
                "field `chattering.super_twisting.controller`: `stw` is not a controller of this study"
            ) && e.contains("pi (pi), smc (smc)"),
            "{e}"
        );
        let e = refused(&without.replacen("controller = \"stw\"\n", "", 1));
        assert!(
            e.contains(
                "field `chattering.super_twisting.controller`: is not given, and the study has no super_twisting controller"
            ),
            "{e}"
        );
    }

    /// The gain-margin grid covers every controller, the super-twisting one
    /// included, with the two gains of each law.
    #[test]
    fn the_gain_margin_scales_every_controller() {
        let gm = include_str!("../../studies/gain_margin.toml");
        let study = Study::parse(gm, Path::new("studies/gain_margin.toml")).unwrap();
        let gs = study.gain_study.clone().unwrap();
        let GainStudy::GainMargin {
            controllers, scales, ..
        } = &gs
        else {
            panic!("{gs:?}")
        };
        assert_eq!(controllers, &["pi", "smc", "stw"]);
        let pts = points(&study, &gs, None);
        assert_eq!(pts.len(), 3 * scales.len() * scales.len());
        let at = |name: &str, s: [f64; 2]| {
            pts.iter()
                .find(|p| p.controller == name && p.coords.scales == Some(s))
                .unwrap()
        };
        let (one, two) = (1.0, scales.iter().copied().find(|s| *s > 2.0).unwrap());
        match (
            at("stw", [one, one]).run.controller,
            at("stw", [two, one]).run.controller,
        ) {
            (Controller::SuperTwisting(a), Controller::SuperTwisting(b)) => {
                assert_eq!(b.lambda_p, a.lambda_p * two);
                assert_eq!(b.lambda_i, a.lambda_i);
                assert_eq!((b.k1, b.k2), (a.k1, a.k2), "k₁, k₂ are not margin axes");
            }
            other => panic!("{other:?}"),
        }
        match at("pi", [one, two]).run.controller {
            Controller::Pi(g) => {
                let base = match study.controller("pi").unwrap().controller {
                    Controller::Pi(g) => g,
                    _ => unreachable!(),
                };
                assert_eq!(g.i_per_m_s, base.i_per_m_s * two);
                assert_eq!(g.p_per_m, base.p_per_m);
            }
            other => panic!("{other:?}"),
        }
        assert!(at("stw", [one, one]).paper && !at("stw", [two, one]).paper);
        assert_eq!(study.grid_points(), 3 * 49);
    }
}
