//! A 6×6 linear solve by Gaussian elimination with partial pivoting.
//!
//! Written by hand rather than through nalgebra so that the same few lines can be
//! mirrored in WGSL (`shaders/linalg.wgsl`) for forward kinematics on the GPU, and so that it is generic over
//! [`Real`] in both precisions.

use crate::model::real::Real;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinalgError {
    /// A pivot was below the relative threshold: the matrix is (numerically) singular.
    Singular,
}

/// A pivot at most this many machine epsilons times `max|A|` counts as singular.
pub const PIVOT_EPSILONS: f64 = 1e3;

/// Solves `A x = b`. A pivot smaller than `1e3·ε·max|A|` counts as singular.
pub fn solve6<T: Real>(mut a: [[T; 6]; 6], mut b: [T; 6]) -> Result<[T; 6], LinalgError> {
    // max|A| by columns, then over the columns: six independent chains instead of one
    // of 36. The largest of a set of magnitudes (all ≥ +0; `max` skips NaN) is the same
    // number in any order, so this is exactly the row-by-row fold.
    let mut colmax = [T::zero(); 6];
    for row in &a {
        for (m, &v) in colmax.iter_mut().zip(row) {
            *m = m.max(v.abs());
        }
    }
    let amax = colmax.iter().fold(T::zero(), |m, &v| m.max(v));
    let tiny = amax * T::epsilon() * T::c(PIVOT_EPSILONS);
    for col in 0..6 {
        let mut piv = col;
        for r in col + 1..6 {
            if a[r][col].abs() > a[piv][col].abs() {
                piv = r;
            }
        }
        let pivot = a[piv][col].abs();
        if pivot.is_nan() || pivot <= tiny {
            return Err(LinalgError::Singular);
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for r in col + 1..6 {
            let f = a[r][col] / a[col][col];
            for c in col..6 {
                a[r][c] = a[r][c] - f * a[col][c];
            }
            b[r] = b[r] - f * b[col];
        }
    }
    let mut x = [T::zero(); 6];
    for r in (0..6).rev() {
        let mut s = b[r];
        for c in r + 1..6 {
            s = s - a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_known_system_and_flags_a_singular_one() {
        let mut a = [[0.0f64; 6]; 6];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = 1.0 / (1.0 + i as f64 + j as f64) + if i == j { 1.0 } else { 0.0 };
            }
        }
        let x_true = [1.0, -2.0, 3.0, 0.5, -0.25, 4.0];
        let mut b = [0.0; 6];
        for i in 0..6 {
            b[i] = (0..6).map(|j| a[i][j] * x_true[j]).sum();
        }
        let x = solve6(a, b).unwrap();
        for i in 0..6 {
            assert!(
                (x[i] - x_true[i]).abs() < 1e-12,
                "x[{i}] = {} vs {}",
                x[i],
                x_true[i]
            );
        }
        a[5] = a[4];
        assert_eq!(solve6(a, b), Err(LinalgError::Singular));
    }

    /// Against an independent implementation: nalgebra's LU with partial pivoting, on
    /// well-conditioned random systems and on the platform's own Jacobians' scale of
    /// entries (0.01–1 with a few near-zero ones). The two agree to 1e-10 relative of
    /// the solution's size (both are backward stable; the systems' condition numbers
    /// stay below 1e4, so the forward errors stay far below that).
    #[test]
    fn agrees_with_nalgebra_on_random_systems() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for case in 0..500 {
            let mut a = [[0.0f64; 6]; 6];
            for (i, row) in a.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = next()
                        * if case % 3 == 0 && (i + j) % 5 == 0 {
                            1e-6
                        } else {
                            1.0
                        };
                    if i == j {
                        *v += 3.0;
                    }
                }
            }
            let b: [f64; 6] = std::array::from_fn(|_| next());
            let x = solve6(a, b).unwrap();
            let m = nalgebra::Matrix6::from_fn(|i, j| a[i][j]);
            let y = m
                .lu()
                .solve(&nalgebra::Vector6::from_column_slice(&b))
                .expect("nonsingular");
            let scale = y.amax().max(1.0);
            for i in 0..6 {
                assert!(
                    (x[i] - y[i]).abs() <= 1e-10 * scale,
                    "case {case}, x[{i}]: solve6 {} vs nalgebra {}",
                    x[i],
                    y[i]
                );
            }
        }
    }
}
