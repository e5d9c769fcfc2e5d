//! Bounded minimisation in the unit box: Nelder–Mead with clamping, and deterministic
//! quasi-random starting points for its restarts.
//!
//! Every fitted quantity is mapped to `[0, 1]` by its caller, so the simplex lives in
//! the unit cube `[0, 1]^n`; a trial vertex outside it is clamped onto its faces
//! (projection), so the objective is never asked about a point outside the bounds and
//! a minimum on a face is reached (the projection of a reflection through the face
//! lands on it). The coefficients are the dimension-adaptive ones of Gao and Han
//! (2012, "Implementing the Nelder–Mead simplex algorithm with adaptive parameters"):
//! reflection 1, expansion `1 + 2/n`, contraction `3/4 − 1/(2n)`, shrink `1 − 1/n`,
//! which keep the method from stalling in ten and more dimensions where the classical
//! (1, 2, ½, ½) does.
//!
//! The method stops when the simplex's values agree within `f_tol` (absolute, plus
//! `f_tol` relative to the best) and its vertices lie within `x_tol` of the best in
//! every coordinate, or when `max_evaluations` evaluations are spent. Ties are broken
//! by the vertex index, so that a run is a pure function of its start and objective.

/// Settings of one Nelder–Mead run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NelderMead {
    /// Evaluations of the objective at most (the initial simplex included).
    pub max_evaluations: usize,
    /// Spread of the simplex's values below which it has converged.
    pub f_tol: f64,
    /// Distance (per coordinate, in the unit box) within which it has converged.
    pub x_tol: f64,
    /// Edge of the initial simplex in the unit box.
    pub initial_step: f64,
}

impl Default for NelderMead {
    fn default() -> NelderMead {
        NelderMead {
            max_evaluations: 200,
            f_tol: 1e-10,
            x_tol: 1e-7,
            initial_step: 0.1,
        }
    }
}

/// The outcome of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct Minimum {
    /// The best point found, in the unit box.
    pub x: Vec<f64>,
    pub f: f64,
    pub evaluations: usize,
    /// Whether the tolerances (not the evaluation budget) stopped it.
    pub converged: bool,
}

/// `x` clamped into the unit box.
fn clamp(x: &mut [f64]) {
    for v in x {
        *v = v.clamp(0.0, 1.0);
    }
}

/// Minimises `f` over the unit box `[0, 1]^n` from `start` (clamped into the box). A
/// non-finite value of `f` counts as `+∞` (worse than any finite one). With `n = 0`
/// the start is evaluated once.
pub fn minimise(f: &mut dyn FnMut(&[f64]) -> f64, start: &[f64], nm: NelderMead) -> Minimum {
    let n = start.len();
    let budget = nm.max_evaluations.max(1);
    let mut evaluations = 0usize;
    let mut eval = |x: &[f64], evaluations: &mut usize| {
        *evaluations += 1;
        let v = f(x);
        if v.is_finite() {
            v
        } else {
            f64::INFINITY
        }
    };
    let mut x0 = start.to_vec();
    clamp(&mut x0);
    if n == 0 {
        let f0 = eval(&x0, &mut evaluations);
        return Minimum {
            x: x0,
            f: f0,
            evaluations,
            converged: true,
        };
    }
    let nf = n as f64;
    let (alpha, gamma, rho, sigma) = (1.0, 1.0 + 2.0 / nf, 0.75 - 0.5 / nf, 1.0 - 1.0 / nf);
    // the initial simplex: the start and one step along each axis, towards the inside
    let mut simplex: Vec<Vec<f64>> = vec![x0.clone()];
    for i in 0..n {
        let mut v = x0.clone();
        let step = if v[i] + nm.initial_step <= 1.0 {
            nm.initial_step
        } else {
            -nm.initial_step
        };
        v[i] += step;
        clamp(&mut v);
        simplex.push(v);
    }
    let mut values = Vec::with_capacity(n + 1);
    for v in &simplex {
        if evaluations >= budget {
            values.push(f64::INFINITY);
            continue;
        }
        values.push(eval(v, &mut evaluations));
    }
    let mut converged = false;
    loop {
        // order: best first; equal values keep their index order
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]).then(a.cmp(&b)));
        simplex = order.iter().map(|&i| simplex[i].clone()).collect();
        values = order.iter().map(|&i| values[i]).collect();
        let (best, worst) = (values[0], values[n]);
        let spread_f = worst - best;
        let spread_x = simplex[1..]
            .iter()
            .flat_map(|v| v.iter().zip(&simplex[0]).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max);
        if best.is_finite() && spread_f <= nm.f_tol * (1.0 + best.abs()) && spread_x <= nm.x_tol {
            converged = true;
            break;
        }
        if evaluations >= budget {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| simplex[..n].iter().map(|v| v[j]).sum::<f64>() / nf)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            let mut p: Vec<f64> = (0..n)
                .map(|j| centroid[j] + t * (simplex[n][j] - centroid[j]))
                .collect();
            clamp(&mut p);
            p
        };
        let xr = along(-alpha);
        let fr = eval(&xr, &mut evaluations);
        if fr < values[0] {
            if evaluations >= budget {
                simplex[n] = xr;
                values[n] = fr;
                continue;
            }
            let xe = along(-alpha * gamma);
            let fe = eval(&xe, &mut evaluations);
            if fe < fr {
                simplex[n] = xe;
                values[n] = fe;
            } else {
                simplex[n] = xr;
                values[n] = fr;
            }
            continue;
        }
        if fr < values[n - 1] {
            simplex[n] = xr;
            values[n] = fr;
            continue;
        }
        if evaluations >= budget {
            break;
        }
        // contraction: outside when the reflection beat the worst, inside otherwise
        let (xc, fc, accept) = if fr < values[n] {
            let xc = along(-alpha * rho);
            let fc = eval(&xc, &mut evaluations);
            (xc, fc, fc <= fr)
        } else {
            let xc = along(rho);
            let fc = eval(&xc, &mut evaluations);
            (xc, fc, fc < values[n])
        };
        if accept {
            simplex[n] = xc;
            values[n] = fc;
            continue;
        }
        // shrink towards the best
        for i in 1..=n {
            if evaluations >= budget {
                break;
            }
            let v: Vec<f64> = (0..n)
                .map(|j| simplex[0][j] + sigma * (simplex[i][j] - simplex[0][j]))
                .collect();
            values[i] = eval(&v, &mut evaluations);
            simplex[i] = v;
        }
    }
    let best = (0..=n)
        .min_by(|&a, &b| values[a].total_cmp(&values[b]).then(a.cmp(&b)))
        .expect("a simplex has vertices");
    Minimum {
        x: simplex[best].clone(),
        f: values[best],
        evaluations,
        converged,
    }
}

/// The first primes: the bases of the Halton sequence's coordinates.
const PRIMES: [u32; 40] = [
    2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89, 97, 101, 103,
    107, 109, 113, 127, 131, 137, 139, 149, 151, 157, 163, 167, 173,
];

/// The most coordinates [`start`] gives.
pub const MAX_DIMENSIONS: usize = PRIMES.len();

/// The radical inverse of `k` in base `b`: the digits of `k` mirrored about the point.
fn radical_inverse(mut k: u64, b: u32) -> f64 {
    let (mut inv, mut f) = (0.0, 1.0 / b as f64);
    while k > 0 {
        inv += (k % b as u64) as f64 * f;
        k /= b as u64;
        f /= b as f64;
    }
    inv
}

/// The `k`-th starting point (from 0) of `n` coordinates for `seed`: the Halton point
/// `k + 1` with each coordinate shifted modulo 1 by a per-seed offset (a
/// Cranley–Patterson rotation). The points fill the box evenly, the same on every run
/// and thread count; another seed gives another set.
///
/// # Panics
/// If `n` exceeds [`MAX_DIMENSIONS`].
pub fn start(k: u64, n: usize, seed: u32) -> Vec<f64> {
    assert!(n <= MAX_DIMENSIONS, "at most {MAX_DIMENSIONS} coordinates");
    (0..n)
        .map(|j| {
            let shift = crate::model::rng::hash4(seed, j as u32, 0x0ca1_b8a7, 0) as f64 / 4_294_967_296.0;
            (radical_inverse(k + 1, PRIMES[j]) + shift).fract()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock's valley in the box `[−2, 2]²` mapped onto the unit square: the
    /// minimum 0 at (1, 1), i.e. (0.75, 0.75).
    #[test]
    fn finds_the_bottom_of_rosenbrocks_valley() {
        let mut f = |u: &[f64]| {
            let (x, y) = (4.0 * u[0] - 2.0, 4.0 * u[1] - 2.0);
            (1.0 - x).powi(2) + 100.0 * (y - x * x).powi(2)
        };
        let nm = NelderMead {
            max_evaluations: 2000,
            ..NelderMead::default()
        };
        let m = minimise(&mut f, &[0.2, 0.8], nm);
        assert!(m.converged, "{m:?}");
        assert!(m.f < 1e-8, "{m:?}");
        assert!(
            (m.x[0] - 0.75).abs() < 1e-4 && (m.x[1] - 0.75).abs() < 1e-4,
            "{m:?}"
        );
        assert!(m.evaluations <= 2000);
    }

    /// A quadratic whose unconstrained minimum (1.3, −0.2, 0.4) lies outside the box:
    /// the bounded minimum is its projection (1, 0, 0.4), on two faces.
    #[test]
    fn a_minimum_outside_the_box_is_found_on_its_faces() {
        let mut f =
            |u: &[f64]| (u[0] - 1.3).powi(2) + 2.0 * (u[1] + 0.2).powi(2) + 3.0 * (u[2] - 0.4).powi(2);
        let m = minimise(
            &mut f,
            &[0.5, 0.5, 0.5],
            NelderMead {
                max_evaluations: 3000,
                ..NelderMead::default()
            },
        );
        assert!(m.x.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!((m.x[0] - 1.0).abs() < 1e-5, "{m:?}");
        assert!(m.x[1].abs() < 1e-5, "{m:?}");
        assert!((m.x[2] - 0.4).abs() < 1e-4, "{m:?}");
        let exact = 0.3f64.powi(2) + 2.0 * 0.2f64.powi(2);
        assert!((m.f - exact).abs() < 1e-8, "{} against {exact}", m.f);
    }

    #[test]
    fn the_budget_stops_it_and_is_never_exceeded() {
        let mut calls = 0usize;
        let mut f = |u: &[f64]| {
            calls += 1;
            u.iter().map(|v| (v - 0.3).powi(2)).sum::<f64>()
        };
        let m = minimise(
            &mut f,
            &[0.9; 6],
            NelderMead {
                max_evaluations: 25,
                ..NelderMead::default()
            },
        );
        assert_eq!(m.evaluations, 25);
        assert_eq!(calls, 25);
        assert!(!m.converged);
        // still better than the start
        assert!(m.f < 6.0 * 0.36);
    }

    /// Where the objective is not finite (a refused point) the method treats it as
    /// worse than any finite value and goes on.
    #[test]
    fn non_finite_values_count_as_worst() {
        let mut f = |u: &[f64]| {
            if u[0] > 0.7 {
                f64::NAN
            } else {
                (u[0] - 0.6).powi(2) + (u[1] - 0.5).powi(2)
            }
        };
        let m = minimise(
            &mut f,
            &[0.1, 0.1],
            NelderMead {
                max_evaluations: 1000,
                ..NelderMead::default()
            },
        );
        assert!(
            (m.x[0] - 0.6).abs() < 1e-4 && (m.x[1] - 0.5).abs() < 1e-4,
            "{m:?}"
        );
    }

    #[test]
    fn the_same_start_and_objective_give_the_same_run() {
        let run = || {
            let mut f = |u: &[f64]| (u[0] - 0.2).abs() + (u[1] - 0.9).powi(2) + (u[2] * u[0]).sin();
            minimise(&mut f, &[0.5, 0.5, 0.5], NelderMead::default())
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn starts_are_in_the_box_deterministic_and_spread() {
        let a: Vec<Vec<f64>> = (0..64).map(|k| start(k, 12, 7)).collect();
        let b: Vec<Vec<f64>> = (0..64).map(|k| start(k, 12, 7)).collect();
        assert_eq!(a, b);
        assert_ne!(a, (0..64).map(|k| start(k, 12, 8)).collect::<Vec<_>>());
        assert!(a.iter().flatten().all(|v| (0.0..1.0).contains(v)));
        // every coordinate has a point in each quarter of its range
        for j in 0..12 {
            for q in 0..4 {
                let (lo, hi) = (q as f64 / 4.0, (q + 1) as f64 / 4.0);
                assert!(
                    a.iter().any(|p| (lo..hi).contains(&p[j])),
                    "coordinate {j} quarter {q}"
                );
            }
        }
    }

    #[test]
    fn radical_inverse_mirrors_the_digits() {
        assert_eq!(radical_inverse(1, 2), 0.5);
        assert_eq!(radical_inverse(6, 2), 0.375); // 110 → 0.011
        assert!((radical_inverse(5, 3) - 7.0 / 9.0).abs() < 1e-15); // 12 → 0.21
    }
}
