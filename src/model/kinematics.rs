//! Inverse and forward kinematics (paper eqs 7–14, with docs/model.md errata 2 and 3).
//!
//! A pose `a = [x, y, z, α, β, γ]` places frame P in frame B: position `d = [x y z]ᵀ`
//! and orientation `R = R_z(α) R_y(β) R_x(γ)`:
//!
//! ```text
//!     ⎡ cαcβ   cαsβsγ − sαcγ   cαsβcγ + sαsγ ⎤
//! R = ⎢ sαcβ   sαsβsγ + cαcγ   sαsβcγ − cαsγ ⎥      (eq 8, erratum 2: −sβ, not +sβ)
//!     ⎣ −sβ    cβsγ            cβcγ          ⎦
//! ```
//!
//! Inverse kinematics: `q_i = R p_i + d − b_i`, `l_i = |q_i|` (eqs 7, 9).
//!
//! The Jacobian of eq 13 maps the platform twist `(ḋ, ω)` to leg rates,
//! `l̇_i = q̂_iᵀ ḋ + (R p_i × q̂_i)ᵀ ω`. Forward kinematics solves `l(a) = l*` by
//! Newton–Raphson (erratum 3): each step solves `J_a Δa = l* − l(a)`, where
//! `J_a = J · diag(I, E)` and `E` maps Euler-angle rates to the angular velocity,
//! `ω = E [α̇ β̇ γ̇]ᵀ`, `E = [ẑ, R_z(α) ŷ, R_z(α) R_y(β) x̂]`. It stops when every
//! length residual is within the tolerance, and fails with a typed [`FkError`] when
//! it does not converge, when the Jacobian is singular, or when a requested length is
//! outside the stroke.

use crate::model::geometry::Joints;
use crate::model::linalg::{solve6, LinalgError};
use crate::model::real::Real;

/// Pose `[x, y, z, α, β, γ]`: metres and radians.
pub type Pose<T> = [T; 6];

pub(crate) type V3<T> = [T; 3];

#[inline(always)]
pub(crate) fn sub<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
pub(crate) fn add<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
pub(crate) fn dot<T: Real>(a: V3<T>, b: V3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
pub(crate) fn cross<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline(always)]
pub(crate) fn scale<T: Real>(a: V3<T>, s: T) -> V3<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
pub(crate) fn norm<T: Real>(a: V3<T>) -> T {
    dot(a, a).sqrt()
}

/// Rotation matrix `R_z(α) R_y(β) R_x(γ)` (eq 8 with erratum 2), row-major.
///
/// ```
/// let r = hexrobust::model::kinematics::rotation(0.3f64, -0.2, 0.1);
/// // orthonormal: R Rᵀ = I
/// for i in 0..3 { for j in 0..3 {
///     let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
///     assert!((dot - if i == j { 1.0 } else { 0.0 }).abs() < 1e-15);
/// }}
/// ```
pub fn rotation<T: Real>(alpha: T, beta: T, gamma: T) -> [[T; 3]; 3] {
    let (sa, ca) = alpha.sin_cos_k();
    let (sb, cb) = beta.sin_cos_k();
    let (sg, cg) = gamma.sin_cos_k();
    [
        [ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg],
        [sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg],
        [-sb, cb * sg, cb * cg],
    ]
}

#[inline(always)]
pub(crate) fn mat_vec<T: Real>(m: &[[T; 3]; 3], v: V3<T>) -> V3<T> {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// Leg vectors `q_i` (eq 7) and the rotated platform joints `R p_i`.
pub fn leg_vectors<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> ([V3<T>; 6], [V3<T>; 6]) {
    let r = rotation(pose[3], pose[4], pose[5]);
    let d = [pose[0], pose[1], pose[2]];
    let mut q = [[T::zero(); 3]; 6];
    let mut rp = [[T::zero(); 3]; 6];
    for i in 0..6 {
        rp[i] = mat_vec(&r, joints.platform[i]);
        q[i] = sub(add(rp[i], d), joints.base[i]);
    }
    (q, rp)
}

/// Inverse kinematics: leg lengths `l_i = |R p_i + d − b_i|` (m), stroke not checked.
pub fn leg_lengths<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> [T; 6] {
    let (q, _) = leg_vectors(joints, pose);
    q.map(norm)
}

/// A pose that no leg lengths within the stroke can reach.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("leg {leg} would be {length_mm:.3} mm, outside the stroke [{min_mm:.3}, {max_mm:.3}] mm")]
pub struct OutOfStroke {
    /// 1-based leg number.
    pub leg: usize,
    pub length_mm: f64,
    pub min_mm: f64,
    pub max_mm: f64,
}

/// Inverse kinematics with the stroke checked.
pub fn inverse<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> Result<[T; 6], OutOfStroke> {
    let l = leg_lengths(joints, pose);
    check_stroke(joints, &l)?;
    Ok(l)
}

fn check_stroke<T: Real>(joints: &Joints<T>, l: &[T; 6]) -> Result<(), OutOfStroke> {
    for (i, &li) in l.iter().enumerate() {
        if !(li >= joints.stroke_min && li <= joints.stroke_max) {
            return Err(OutOfStroke {
                leg: i + 1,
                length_mm: li.f64() * 1e3,
                min_mm: joints.stroke_min.f64() * 1e3,
                max_mm: joints.stroke_max.f64() * 1e3,
            });
        }
    }
    Ok(())
}

/// The Jacobian of eq 13: row i is `[q̂_iᵀ, (R p_i × q̂_i)ᵀ]`, mapping `(ḋ, ω)` to `l̇`.
pub fn jacobian<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> [[T; 6]; 6] {
    let (q, rp) = leg_vectors(joints, pose);
    twist_rows(&q, &rp)
}

/// The rows of eq 13 from the leg vectors and the rotated platform joints.
fn twist_rows<T: Real>(q: &[V3<T>; 6], rp: &[V3<T>; 6]) -> [[T; 6]; 6] {
    let mut j = [[T::zero(); 6]; 6];
    for i in 0..6 {
        let u = scale(q[i], T::one() / norm(q[i]));
        let w = cross(rp[i], u);
        j[i] = [u[0], u[1], u[2], w[0], w[1], w[2]];
    }
    j
}

/// Jacobian of the lengths with respect to the pose coordinates `[x y z α β γ]`:
/// the twist Jacobian times `diag(I, E)`, `E` the Euler-rate-to-ω map.
pub fn pose_jacobian<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> [[T; 6]; 6] {
    pose_jacobian_and_lengths(joints, pose).0
}

/// [`pose_jacobian`] and the leg lengths at the same pose, from one evaluation of the
/// leg vectors: what every Newton–Raphson iteration needs.
pub fn pose_jacobian_and_lengths<T: Real>(joints: &Joints<T>, pose: &Pose<T>) -> ([[T; 6]; 6], [T; 6]) {
    let (q, rp) = leg_vectors(joints, pose);
    let j = twist_rows(&q, &rp);
    let (sa, ca) = pose[3].sin_cos_k();
    let (sb, cb) = pose[4].sin_cos_k();
    // columns of E: ω from α̇, β̇, γ̇
    let e = [
        [T::zero(), T::zero(), T::one()],
        [-sa, ca, T::zero()],
        [ca * cb, sa * cb, -sb],
    ];
    let mut ja = j;
    for i in 0..6 {
        let w = [j[i][3], j[i][4], j[i][5]];
        for (k, ek) in e.iter().enumerate() {
            ja[i][3 + k] = dot(w, *ek);
        }
    }
    (ja, q.map(norm))
}

/// The 1-norm condition number `‖J‖₁ ‖J⁻¹‖₁` of the Jacobian of eq 13 at `pose`, its
/// rotational columns divided by `length_m` (the platform's size) so that every entry
/// is dimensionless and the number does not depend on the unit of length. Infinite
/// where the Jacobian is singular: the legs then cannot hold the platform in some
/// direction, and forward kinematics has no unique answer near the pose.
pub fn jacobian_condition(joints: &Joints<f64>, pose: &Pose<f64>, length_m: f64) -> f64 {
    let mut j = jacobian(joints, pose);
    for row in j.iter_mut() {
        for x in row[3..].iter_mut() {
            *x /= length_m;
        }
    }
    let norm1 = |cols: &dyn Fn(usize, usize) -> f64| {
        (0..6)
            .map(|c| (0..6).map(|r| cols(r, c).abs()).sum::<f64>())
            .fold(0.0f64, f64::max)
    };
    let mut inv = [[0.0; 6]; 6];
    for k in 0..6 {
        let mut e = [0.0; 6];
        e[k] = 1.0;
        match solve6(j, e) {
            Ok(col) if col.iter().all(|x| x.is_finite()) => {
                for r in 0..6 {
                    inv[r][k] = col[r];
                }
            }
            _ => return f64::INFINITY,
        }
    }
    norm1(&|r, c| j[r][c]) * norm1(&|r, c| inv[r][c])
}

/// The rotation `R(α, β, γ)` of eq 8 and its first and second time derivatives along a
/// path whose Euler angles have rates `rate` and accelerations `acc` (rad/s, rad/s²),
/// by the product rule on `R_z(α) R_y(β) R_x(γ)`:
///
/// ```text
/// Ṙ = Σ_k ∂_k R θ̇_k,      R̈ = Σ_k ∂_k R θ̈_k + Σ_k Σ_m ∂_k ∂_m R θ̇_k θ̇_m
/// ```
///
/// where `∂_k` differentiates the k-th elementary rotation (so `∂_k ∂_m R` has two
/// factors differentiated once, or one twice when k = m).
pub fn rotation_rates(angles: [f64; 3], rate: [f64; 3], acc: [f64; 3]) -> [[[f64; 3]; 3]; 3] {
    // each elementary rotation and its first and second derivatives in its angle
    let elementary = |axis: usize, t: f64| -> [[[f64; 3]; 3]; 3] {
        let (s, c) = t.sin_cos();
        match axis {
            0 => [
                [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
                [[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]],
                [[-c, s, 0.0], [-s, -c, 0.0], [0.0, 0.0, 0.0]],
            ],
            1 => [
                [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
                [[-s, 0.0, c], [0.0, 0.0, 0.0], [-c, 0.0, -s]],
                [[-c, 0.0, -s], [0.0, 0.0, 0.0], [s, 0.0, -c]],
            ],
            _ => [
                [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
                [[0.0, 0.0, 0.0], [0.0, -s, -c], [0.0, c, -s]],
                [[0.0, 0.0, 0.0], [0.0, -c, s], [0.0, -s, -c]],
            ],
        }
    };
    let f = [
        elementary(0, angles[0]),
        elementary(1, angles[1]),
        elementary(2, angles[2]),
    ];
    let mul = |a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]| -> [[f64; 3]; 3] {
        std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
    };
    // the product with factor k differentiated `d[k]` times
    let product = |d: [usize; 3]| mul(&mul(&f[0][d[0]], &f[1][d[1]]), &f[2][d[2]]);
    let mut r1 = [[0.0; 3]; 3];
    let mut r2 = [[0.0; 3]; 3];
    let axpy = |out: &mut [[f64; 3]; 3], m: [[f64; 3]; 3], w: f64| {
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] += w * m[i][j];
            }
        }
    };
    for k in 0..3 {
        let mut d = [0; 3];
        d[k] = 1;
        let dk = product(d);
        axpy(&mut r1, dk, rate[k]);
        axpy(&mut r2, dk, acc[k]);
        for m in 0..3 {
            let mut d = [0; 3];
            d[k] += 1;
            d[m] += 1;
            axpy(&mut r2, product(d), rate[k] * rate[m]);
        }
    }
    [product([0, 0, 0]), r1, r2]
}

/// Why forward kinematics gave no pose.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FkError {
    #[error("forward kinematics did not converge in {iterations} iterations (largest length residual {residual_mm:.3e} mm)")]
    NoConvergence { iterations: usize, residual_mm: f64 },
    #[error("forward kinematics met a singular Jacobian at iteration {iteration}")]
    Singular { iteration: usize },
    #[error(transparent)]
    OutOfStroke(#[from] OutOfStroke),
}

/// Newton–Raphson settings for [`forward`].
#[derive(Clone, Copy, Debug)]
pub struct FkOptions {
    /// Stop when every |l_i(a) − l*_i| is at most this (m).
    pub tolerance_m: f64,
    /// Give up after this many iterations.
    pub max_iterations: usize,
}

impl FkOptions {
    /// A tolerance a little above the rounding floor of precision `T` at leg lengths
    /// of about half a metre: 1e-13 m in f64, 2e-6 m in f32.
    pub fn for_precision<T: Real>() -> Self {
        let f32_like = T::epsilon().f64() > 1e-10;
        FkOptions {
            tolerance_m: if f32_like { 2e-6 } else { 1e-13 },
            max_iterations: 50,
        }
    }
}

/// Forward kinematics: the pose whose leg lengths are `lengths` (m), by Newton–Raphson
/// from `guess`. Returns the pose and the number of iterations used.
pub fn forward<T: Real>(
    joints: &Joints<T>,
    lengths: &[T; 6],
    guess: &Pose<T>,
    opts: FkOptions,
) -> Result<(Pose<T>, usize), FkError> {
    check_stroke(joints, lengths)?;
    let tol = T::c(opts.tolerance_m);
    let mut a = *guess;
    for it in 0..=opts.max_iterations {
        let (ja, l) = pose_jacobian_and_lengths(joints, &a);
        let mut r = [T::zero(); 6];
        let mut worst = T::zero();
        for i in 0..6 {
            r[i] = lengths[i] - l[i];
            worst = worst.max(r[i].abs());
        }
        if worst <= tol {
            return Ok((a, it));
        }
        if it == opts.max_iterations {
            return Err(FkError::NoConvergence {
                iterations: it,
                residual_mm: worst.f64() * 1e3,
            });
        }
        let delta = match solve6(ja, r) {
            Ok(d) => d,
            Err(LinalgError::Singular) => return Err(FkError::Singular { iteration: it }),
        };
        for k in 0..6 {
            a[k] = a[k] + delta[k];
        }
    }
    unreachable!("the loop returns at it == max_iterations")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::geometry::paper_geometry;
    use proptest::prelude::*;

    fn home() -> Pose<f64> {
        [0.0, 0.0, paper_geometry().home_height_m, 0.0, 0.0, 0.0]
    }

    /// Leg lengths against an independent computation: nalgebra's rotation from Euler
    /// angles (its `from_euler_angles(roll, pitch, yaw)` is R_z(yaw) R_y(pitch) R_x(roll),
    /// so roll = γ, pitch = β, yaw = α) and its vector arithmetic for |R p + d − b|.
    #[test]
    fn leg_lengths_agree_with_nalgebra() {
        let joints = paper_geometry().joints::<f64>();
        for &(x, y, dz, a, b, g) in &[
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            (0.02, -0.01, 0.03, 0.1, -0.05, 0.08),
            (-0.05, 0.04, -0.02, -0.3, 0.2, -0.15),
        ] {
            let pose = [x, y, paper_geometry().home_height_m + dz, a, b, g];
            let r = nalgebra::Rotation3::from_euler_angles(g, b, a);
            let d = nalgebra::Vector3::new(x, y, pose[2]);
            let l = leg_lengths(&joints, &pose);
            for i in 0..6 {
                let p = nalgebra::Vector3::from(joints.platform[i]);
                let bj = nalgebra::Vector3::from(joints.base[i]);
                let want = (r * p + d - bj).norm();
                assert!(
                    (l[i] - want).abs() < 1e-14,
                    "leg {i}: {} vs nalgebra {want}",
                    l[i]
                );
            }
        }
    }

    #[test]
    fn rotation_is_orthonormal_with_unit_determinant() {
        for &(a, b, g) in &[(0.3, -0.2, 0.1), (1.0, 0.5, -0.7), (-0.4, 0.52, 0.52)] {
            let r = rotation::<f64>(a, b, g);
            for i in 0..3 {
                for j in 0..3 {
                    let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!((d - want).abs() < 1e-15, "RRᵀ[{i}][{j}] = {d}");
                }
            }
            let det = dot(r[0], cross(r[1], r[2]));
            assert!((det - 1.0).abs() < 1e-14, "det = {det}");
        }
    }

    #[test]
    fn rotation_is_the_product_of_the_elementary_rotations() {
        let (a, b, g) = (0.4f64, -0.3, 0.2);
        let rz = rotation(a, 0.0, 0.0);
        let ry = rotation(0.0, b, 0.0);
        let rx = rotation(0.0, 0.0, g);
        let r = rotation(a, b, g);
        for i in 0..3 {
            for j in 0..3 {
                let mut p = 0.0;
                for k in 0..3 {
                    for l in 0..3 {
                        p += rz[i][k] * ry[k][l] * rx[l][j];
                    }
                }
                assert!((p - r[i][j]).abs() < 1e-15);
            }
        }
        // erratum 2: R[2][0] is −sin β
        assert!((r[2][0] + b.sin() * 1.0).abs() < 1e-15);
    }

    #[test]
    fn pure_xz_motion_gives_mirror_pair_lengths() {
        let j = paper_geometry().joints::<f64>();
        for &(x, z, beta) in &[(0.03, 0.47, 0.0), (-0.05, 0.50, 0.0), (0.02, 0.46, 0.1)] {
            // β rotates about y, which keeps the x–z plane a mirror plane.
            let l = leg_lengths(&j, &[x, 0.0, z, 0.0, beta, 0.0]);
            for (a, b) in [(0, 5), (1, 4), (2, 3)] {
                assert!(
                    (l[a] - l[b]).abs() < 1e-14,
                    "l{} = {} vs l{} = {}",
                    a + 1,
                    l[a],
                    b + 1,
                    l[b]
                );
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences_of_ik() {
        let j = paper_geometry().joints::<f64>();
        let pose = [0.012, -0.02, 0.49, 0.1, -0.05, 0.08];
        let ja = pose_jacobian(&j, &pose);
        let h = 1e-6;
        for k in 0..6 {
            let mut p1 = pose;
            let mut p0 = pose;
            p1[k] += h;
            p0[k] -= h;
            let l1 = leg_lengths(&j, &p1);
            let l0 = leg_lengths(&j, &p0);
            for i in 0..6 {
                let fd = (l1[i] - l0[i]) / (2.0 * h);
                assert!(
                    (fd - ja[i][k]).abs() < 1e-8,
                    "∂l{}/∂a{k}: {} vs fd {}",
                    i + 1,
                    ja[i][k],
                    fd
                );
            }
        }
        // The twist Jacobian (eq 13) equals the pose Jacobian when orientation is zero.
        let jt = jacobian(&j, &home());
        let jp = pose_jacobian(&j, &home());
        for i in 0..6 {
            for k in 0..3 {
                assert!((jt[i][k] - jp[i][k]).abs() < 1e-15);
            }
            // at α=β=0, E = [ẑ, ŷ, x̂]: the α column is the ω_z column
            assert!((jt[i][5] - jp[i][3]).abs() < 1e-15);
        }
    }

    /// Forward kinematics inverts inverse kinematics on a platform without symmetry:
    /// joints off any circle, at different heights, from poses that tilt and turn.
    #[test]
    fn fk_inverts_ik_on_an_asymmetric_platform() {
        let mm = |p: [f64; 3]| p.map(|x| x * 1e-3);
        let joints = Joints {
            base: [
                [175.0, 20.0, 0.0],
                [-60.0, 150.0, 5.0],
                [-95.0, 135.0, 0.0],
                [-110.0, -120.0, -4.0],
                [-70.0, -160.0, 0.0],
                [150.0, -70.0, 2.0],
            ]
            .map(mm),
            platform: [
                [120.0, 70.0, 0.0],
                [105.0, 85.0, -3.0],
                [-115.0, 45.0, 0.0],
                [-20.0, -125.0, 6.0],
                [10.0, -130.0, 0.0],
                [125.0, -30.0, 0.0],
            ]
            .map(mm),
            stroke_min: 0.3948,
            stroke_max: 0.598,
        };
        let home = [0.0, 0.0, 0.48, 0.0, 0.0, 0.0];
        let opts = FkOptions::for_precision::<f64>();
        for pose in [
            home,
            [0.03, -0.02, 0.5, 0.1, -0.05, 0.08],
            [-0.04, 0.05, 0.46, -0.2, 0.1, -0.1],
            [0.0, 0.0, 0.52, 0.0, 0.15, 0.0],
        ] {
            let l = inverse(&joints, &pose).unwrap();
            let (got, _) = forward(&joints, &l, &home, opts).unwrap();
            for k in 0..6 {
                assert!((got[k] - pose[k]).abs() < 1e-10, "{pose:?}: {got:?}");
            }
        }
    }

    #[test]
    fn rotation_rates_are_the_derivatives_of_the_rotation() {
        // a path through the angles: θ(t) = θ0 + θ̇ t + θ̈ t²/2
        let (a0, w, e) = ([0.3, -0.2, 0.4], [0.7, -1.1, 0.5], [2.0, 0.9, -1.3]);
        let at = |t: f64| -> [f64; 3] { std::array::from_fn(|k| a0[k] + w[k] * t + 0.5 * e[k] * t * t) };
        let [r, r1, r2] = rotation_rates(a0, w, e);
        let rot = |a: [f64; 3]| rotation(a[0], a[1], a[2]);
        let h = 1e-4;
        let (p, m) = (rot(at(h)), rot(at(-h)));
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - rot(a0)[i][j]).abs() < 1e-15);
                let d1 = (p[i][j] - m[i][j]) / (2.0 * h);
                let d2 = (p[i][j] - 2.0 * r[i][j] + m[i][j]) / (h * h);
                assert!((d1 - r1[i][j]).abs() < 1e-7, "Ṙ[{i}][{j}] {} vs {d1}", r1[i][j]);
                assert!((d2 - r2[i][j]).abs() < 1e-5, "R̈[{i}][{j}] {} vs {d2}", r2[i][j]);
            }
        }
        // at rest the rates vanish
        let [_, z1, z2] = rotation_rates(a0, [0.0; 3], [0.0; 3]);
        assert!(z1.iter().chain(&z2).flatten().all(|x| *x == 0.0));
    }

    #[test]
    fn the_jacobian_condition_is_finite_at_home_and_infinite_for_parallel_legs() {
        let g = paper_geometry();
        let j = g.joints::<f64>();
        let k = jacobian_condition(&j, &home(), 0.130);
        eprintln!("the paper's platform at home: condition number {k:.2}");
        assert!(k.is_finite() && k > 1.0 && k < 100.0, "{k}");
        // the same in millimetres: the scaling makes the number unit-free
        let mm = Joints {
            base: j.base.map(|b| b.map(|x| x * 1e3)),
            platform: j.platform.map(|p| p.map(|x| x * 1e3)),
            stroke_min: j.stroke_min * 1e3,
            stroke_max: j.stroke_max * 1e3,
        };
        let h = home();
        let k_mm = jacobian_condition(&mm, &[h[0], h[1], h[2] * 1e3, 0.0, 0.0, 0.0], 130.0);
        assert!((k_mm - k).abs() < 1e-9 * k, "{k_mm} vs {k}");
        // every leg vertical: nothing resists a sideways push
        let vertical = Joints {
            platform: j.base,
            ..j
        };
        assert!(jacobian_condition(&vertical, &home(), 0.17) > 1e12);
    }

    #[test]
    fn fk_rejects_lengths_outside_the_stroke() {
        let j = paper_geometry().joints::<f64>();
        let mut l = leg_lengths(&j, &home());
        l[3] = 0.70;
        let err = forward(&j, &l, &home(), FkOptions::for_precision::<f64>()).unwrap_err();
        assert!(
            matches!(err, FkError::OutOfStroke(OutOfStroke { leg: 4, .. })),
            "{err}"
        );
    }

    #[test]
    fn fk_reports_no_convergence_when_capped() {
        let j = paper_geometry().joints::<f64>();
        let target = [0.05, 0.03, 0.52, 0.2, 0.1, -0.1];
        let l = leg_lengths(&j, &target);
        let opts = FkOptions {
            tolerance_m: 1e-13,
            max_iterations: 1,
        };
        let err = forward(&j, &l, &home(), opts).unwrap_err();
        assert!(
            matches!(err, FkError::NoConvergence { iterations: 1, .. }),
            "{err}"
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]
        /// FK(IK(pose)) = pose to 1e-9 mm over the workspace, from the home guess.
        #[test]
        fn fk_inverts_ik_over_the_workspace(
            x in -0.06f64..0.06, y in -0.06f64..0.06, z in 0.43f64..0.54,
            a in -0.25f64..0.25, b in -0.25f64..0.25, g in -0.25f64..0.25,
        ) {
            let j = paper_geometry().joints::<f64>();
            let pose = [x, y, z, a, b, g];
            let l = leg_lengths(&j, &pose);
            prop_assume!(l.iter().all(|&li| li > j.stroke_min && li < j.stroke_max));
            let (got, _) = forward(&j, &l, &home(), FkOptions::for_precision::<f64>()).unwrap();
            for k in 0..3 {
                prop_assert!((got[k] - pose[k]).abs() * 1e3 < 1e-9, "coord {k}: {} vs {}", got[k], pose[k]);
            }
            for k in 3..6 {
                // 1e-9 mm at the platform radius of 130 mm
                prop_assert!((got[k] - pose[k]).abs() * 130.0 < 1e-9, "angle {k}: {} vs {}", got[k], pose[k]);
            }
        }
    }
}
