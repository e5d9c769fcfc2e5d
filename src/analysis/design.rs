//! Points of the uncertainty box that an algorithm chooses (a worst-case search, a
//! rare-event estimator), run as engine batches under chosen controllers.
//!
//! A Monte Carlo study maps instance `i` to the sampler's point `u(i) ∈ (0,1)^s` and each
//! coordinate to a parameter by its distribution's inverse, `x_d = F_d⁻¹(u_d)`
//! ([`crate::study::sampling`]). An algorithm that picks its own points works on the same
//! cube, so a point means the same platform here as in the study, and its parameter values
//! are the study's columns. Each point runs with the noise draws of one instance index
//! (`noise_index`): the same index for every point is common random numbers, so two points
//! differ by their parameters alone and a search compares like with like.
//!
//! **The search box.** A bounded distribution's box is its support (`u ∈ [0, 1]`, so the
//! box's vertices are reachable). An unbounded one (an untruncated normal) has no
//! vertices; its box is taken between its 0.135 % and 99.865 % quantiles, `μ ± 3σ`
//! ([`search_box`]).

use crate::analysis::montecarlo::{metric_index, ControllerRow, McError};
use crate::engine::{self, BackendChoice};
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::{MonteCarlo, Spec};
use crate::study::Study;
use statrs::distribution::{ContinuousCDF, Normal};

type Result<T> = std::result::Result<T, McError>;

/// The coordinate range `[a_d, b_d] ⊂ [0, 1]` of each sampler dimension that a search may
/// visit: `[0, 1]` where the distribution is bounded, `[Φ(−3), Φ(3)]` where it is not.
pub fn search_box(mc: &MonteCarlo) -> Vec<[f64; 2]> {
    let three = Normal::standard().cdf(-3.0);
    let mut out = Vec::with_capacity(mc.dims());
    for p in &mc.params {
        let (lo, hi) = p.distribution.support();
        let a = if lo.is_finite() { 0.0 } else { three };
        let b = if hi.is_finite() { 1.0 } else { 1.0 - three };
        for _ in 0..p.legs.draws() {
            out.push([a, b]);
        }
    }
    out
}

/// One evaluated point: the parameter values in [`MonteCarlo::columns`] order and each
/// evaluated controller's metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    pub u: Vec<f64>,
    pub values: Vec<f64>,
    pub runs: Vec<ControllerRow>,
}

/// Runs points of the cube under some of a study's controllers, batch by batch.
pub struct Evaluator<'a> {
    study: &'a Study,
    mc: &'a MonteCarlo,
    /// The study's controller index of each backend.
    controllers: Vec<usize>,
    backends: Vec<engine::Fallible<'static>>,
    /// Evaluations so far (points × controllers).
    pub runs: u64,
    /// Where the batches ran, and any move to the CPU.
    pub notices: Vec<String>,
}

impl<'a> Evaluator<'a> {
    /// An evaluator of the study's controllers at positions `controllers` (all of them
    /// when empty) on `choice`'s backend.
    pub fn new(
        study: &'a Study,
        mc: &'a MonteCarlo,
        sp: &Setpoints,
        controllers: &[usize],
        choice: BackendChoice,
        adapter: Option<&str>,
    ) -> Result<Evaluator<'a>> {
        let controllers: Vec<usize> = if controllers.is_empty() {
            (0..study.controllers.len()).collect()
        } else {
            controllers.to_vec()
        };
        let mut selector = engine::Selector::new(choice, adapter);
        let mut backends = Vec::new();
        let mut notices = Vec::new();
        for &c in &controllers {
            let run = study.run_spec(&study.controllers[c]);
            let (b, notice) = selector.backend(&run, sp)?;
            notices.extend(notice);
            // owned: the evaluator's backends outlive this loop's run spec
            backends.push(engine::Fallible::cpu_under_auto(b, choice, run, sp.clone()));
        }
        notices.dedup();
        Ok(Evaluator {
            study,
            mc,
            controllers,
            backends,
            runs: 0,
            notices,
        })
    }

    /// The backends the batches ran on so far, each once, in the order first used.
    pub fn engines(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for b in &self.backends {
            for name in &b.backends {
                if !out.contains(name) {
                    out.push(name.clone());
                }
            }
        }
        out
    }

    /// The study's controller index of each evaluated controller, in [`Evaluated::runs`]
    /// order.
    pub fn controllers(&self) -> &[usize] {
        &self.controllers
    }

    /// Runs every point of `points` (coordinates in the cube) with the noise draws of
    /// instance `noise_index`, in the order given.
    pub fn evaluate(&mut self, points: &[Vec<f64>], noise_index: u32) -> Result<Vec<Evaluated>> {
        self.evaluate_each(points, &vec![noise_index; points.len()])
    }

    /// Runs every point of `points` with its own noise draw, `noise[j]` for point `j`.
    pub fn evaluate_each(&mut self, points: &[Vec<f64>], noise: &[u32]) -> Result<Vec<Evaluated>> {
        assert_eq!(points.len(), noise.len(), "one noise draw per point");
        let dims = self.mc.dims();
        if let Some(bad) = points.iter().find(|u| u.len() != dims) {
            return Err(McError::Study(format!(
                "a point of {} coordinates for a box of {dims} dimensions",
                bad.len()
            )));
        }
        let nominal = self.study.nominal_instance();
        let batch = self
            .backends
            .iter()
            .map(|b| b.batch_size())
            .min()
            .unwrap_or(1)
            .max(1);
        let mut out = Vec::with_capacity(points.len());
        for (chunk, draws) in points.chunks(batch).zip(noise.chunks(batch)) {
            let (instances, values): (Vec<_>, Vec<_>) = chunk
                .iter()
                .zip(draws)
                .map(|(u, &k)| self.mc.instance_at(u, &nominal, k))
                .unzip();
            let mut per_controller = Vec::with_capacity(self.backends.len());
            for b in &mut self.backends {
                per_controller.push(b.run_batch(&instances, self.runs)?);
            }
            self.runs += (chunk.len() * self.backends.len()) as u64;
            for (j, (u, v)) in chunk.iter().zip(values).enumerate() {
                out.push(Evaluated {
                    u: u.clone(),
                    values: v,
                    runs: per_controller.iter().map(|m| ControllerRow::of(&m[j])).collect(),
                });
            }
        }
        for b in &self.backends {
            for n in &b.notices {
                if !self.notices.contains(n) {
                    self.notices.push(n.clone());
                }
            }
        }
        Ok(out)
    }
}

/// How far a run is past a spec's threshold, in the metric's unit: `value − above` for an
/// upper limit, `below − value` for a lower one (the larger of the two when a spec has
/// both); positive means the spec fails. A diverged run, or a non-finite value, is `+∞`.
///
/// ```
/// use hexrobust::analysis::design::spec_margin;
/// use hexrobust::study::uncertainty::Spec;
/// let s = Spec {
///     name: "z".into(),
///     metric: "max_pose_error_z_mm".into(),
///     above: Some(1.0),
///     below: None,
///     max_probability: None,
///     gate: false,
/// };
/// assert_eq!(spec_margin(&s, 1.25, false), 0.25);
/// assert_eq!(spec_margin(&s, 0.5, false), -0.5);
/// assert_eq!(spec_margin(&s, 0.5, true), f64::INFINITY);
/// ```
pub fn spec_margin(spec: &Spec, value: f64, diverged: bool) -> f64 {
    if diverged || !value.is_finite() {
        return f64::INFINITY;
    }
    let up = spec.above.map_or(f64::NEG_INFINITY, |a| value - a);
    let down = spec.below.map_or(f64::NEG_INFINITY, |b| b - value);
    up.max(down)
}

/// The margin of controller row `run` to `spec`.
pub fn row_margin(spec: &Spec, run: &ControllerRow) -> Result<f64> {
    let m = metric_index(&spec.metric)
        .ok_or_else(|| McError::Study(format!("spec `{}`: `{}` is not a metric", spec.name, spec.metric)))?;
    Ok(spec_margin(spec, run.metrics[m], run.diverged))
}

/// A run's score against `spec` for a search or an estimator: `[margin, accumulated
/// leg error]`, compared by [`score_order`]. The error breaks ties where the margin is
/// flat (a focus yield of 1 over most of the box), so an algorithm can move across it.
pub fn score(spec: &Spec, run: &ControllerRow) -> Result<[f64; 2]> {
    let e = metric_index(crate::analysis::montecarlo::ERROR_METRIC).expect("the error metric");
    Ok([row_margin(spec, run)?, run.metrics[e]])
}

/// The order of two scores `[value, tie-break]`: by value, then by the tie-break; NaN
/// below everything.
pub fn score_order(a: [f64; 2], b: [f64; 2]) -> std::cmp::Ordering {
    let key = |x: f64| if x.is_nan() { f64::NEG_INFINITY } else { x };
    key(a[0])
        .total_cmp(&key(b[0]))
        .then(key(a[1]).total_cmp(&key(b[1])))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robustness() -> Study {
        Study::parse(
            include_str!("../../studies/robustness.toml"),
            std::path::Path::new("studies/robustness.toml"),
        )
        .unwrap()
    }

    /// A point the sampler chose, evaluated here with that instance's index, gives the
    /// metrics the Monte Carlo run gives that instance: the same platform, the same
    /// noise, the same engine.
    #[test]
    fn a_sampled_point_evaluates_as_its_instance() {
        let study = robustness();
        let mc = study.montecarlo.clone().unwrap();
        let sp = study.setpoints().unwrap().truncated(400);
        let sampler = mc.sampler(16).unwrap();
        let outcome = crate::analysis::montecarlo::simulate(
            &study,
            &mc,
            &sp,
            16,
            0..16,
            BackendChoice::Cpu,
            None,
            |_| {},
        )
        .unwrap();
        let mut ev = Evaluator::new(&study, &mc, &sp, &[], BackendChoice::Cpu, None).unwrap();
        for i in [0u64, 5, 15] {
            let got = ev.evaluate(&[sampler.point(i)], i as u32).unwrap();
            let row = &outcome.rows[i as usize];
            assert_eq!(got[0].values, row.values, "instance {i}: parameter values");
            assert_eq!(got[0].runs, row.runs, "instance {i}: metrics");
        }
        assert_eq!(ev.runs, 3 * study.controllers.len() as u64);
        // a wrong-sized point is refused
        assert!(ev.evaluate(&[vec![0.5]], 0).is_err());
    }

    /// The box is the support where it is bounded and μ ± 3σ where it is not.
    #[test]
    fn the_search_box_is_the_support_or_three_sigma() {
        let study = robustness();
        let mc = study.montecarlo.clone().unwrap();
        let b = search_box(&mc);
        assert_eq!(b.len(), mc.dims());
        let mut d = 0;
        for p in &mc.params {
            let (lo, hi) = p.distribution.support();
            for _ in 0..p.legs.draws() {
                let [a, z] = b[d];
                assert!(0.0 <= a && a < z && z <= 1.0, "{}: {a} {z}", p.name);
                assert_eq!(a == 0.0, lo.is_finite(), "{}", p.name);
                assert_eq!(z == 1.0, hi.is_finite(), "{}", p.name);
                if lo.is_finite() {
                    assert!(
                        (p.distribution.quantile(0.0) - lo).abs() <= 1e-9 * lo.abs().max(1.0),
                        "{}",
                        p.name
                    );
                }
                d += 1;
            }
        }
    }
}
