//! Joint positions of the Stewart platform (paper eqs 3–6, with erratum 1 of docs/model.md).
//!
//! Base joints `b_i` lie on a circle of radius `r_B` in the base plane, platform joints
//! `p_i` on a circle of radius `r_P` in the platform plane:
//!
//! ```text
//! b_i = r_B [cos Λ_i, sin Λ_i, 0]ᵀ        p_i = r_P [cos λ_i, sin λ_i, 0]ᵀ
//! Λ_i = i·π/3 − θ_B/2,  λ_i = i·π/3 − θ_P/2      for i = 1, 3, 5
//! Λ_i = Λ_{i−1} + θ_B,  λ_i = λ_{i−1} + θ_P      for i = 2, 4, 6
//! ```
//!
//! The paper prints `π/3` without the factor `i` (erratum 1), which would stack three
//! joints on one angle. With the factor, the x–z plane is a mirror plane mapping legs
//! 1↔6, 2↔5 and 3↔4 — the pairing the paper reports.
//!
//! A platform that is not of this symmetric form is given by its twelve joints
//! directly ([`JointLayout::Explicit`]): six base joints in frame B and six platform
//! joints in frame P. Both forms reach the kinematics, the kernels and the shader the
//! same way, as the joint coordinates of [`Geometry::joints`].
//!
//! Lengths are in metres and angles in radians inside the library; the study file and
//! the CLI speak millimetres and degrees.

use crate::model::real::Real;

/// Where the twelve joints are (SI units: metres, radians).
// The explicit variant's 36 numbers inline: a study holds one layout, cloned into each
// run's spec, never a collection of them.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum JointLayout {
    /// The paper's symmetric layout: joints in pairs on two circles (eqs 3–6).
    Symmetric {
        /// Base joint circle radius r_B (m).
        r_base_m: f64,
        /// Platform joint circle radius r_P (m).
        r_platform_m: f64,
        /// Angle between the two joints of a base pair, θ_B (rad).
        theta_base_rad: f64,
        /// Angle between the two joints of a platform pair, θ_P (rad).
        theta_platform_rad: f64,
    },
    /// Any layout: the base joints `b_i` in frame B and the platform joints `p_i` in
    /// frame P (m), leg i joining `b_i` to `p_i`.
    Explicit {
        base_m: [[f64; 3]; 6],
        platform_m: [[f64; 3]; 6],
    },
}

/// Validated geometry in SI units (metres, radians).
#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    /// The joints.
    pub layout: JointLayout,
    /// Height of the platform frame's origin above the base frame's at home (m): the
    /// home pose is `[0, 0, home_height, 0, 0, 0]`.
    pub home_height_m: f64,
    /// Shortest leg length, actuator fully retracted (m).
    pub stroke_min_m: f64,
    /// Longest leg length, actuator fully extended (m).
    pub stroke_max_m: f64,
}

/// Joint positions in the precision the simulation runs at.
#[derive(Clone, Copy, Debug)]
pub struct Joints<T> {
    /// Base joints `b_i` in frame B (m).
    pub base: [[T; 3]; 6],
    /// Platform joints `p_i` in frame P (m).
    pub platform: [[T; 3]; 6],
    /// Stroke limits (m).
    pub stroke_min: T,
    pub stroke_max: T,
}

impl Geometry {
    /// Angle Λ_i (base, `base = true`) or λ_i of joint `i` (0-based leg index) of the
    /// symmetric layout with pair angles `theta_base_rad` and `theta_platform_rad`.
    pub fn joint_angle(theta_base_rad: f64, theta_platform_rad: f64, leg: usize, base: bool) -> f64 {
        let theta = if base { theta_base_rad } else { theta_platform_rad };
        let i = leg + 1; // the paper counts legs from 1
        let odd = if i % 2 == 1 { i } else { i - 1 };
        let first = odd as f64 * std::f64::consts::FRAC_PI_3 - theta / 2.0;
        if i % 2 == 1 {
            first
        } else {
            first + theta
        }
    }

    /// The home pose `[0, 0, home_height, 0, 0, 0]` (m, rad).
    pub fn home_pose(&self) -> [f64; 6] {
        [0.0, 0.0, self.home_height_m, 0.0, 0.0, 0.0]
    }

    /// The same platform with its joints given explicitly ([`JointLayout::Explicit`]),
    /// at the coordinates [`Geometry::joints`] gives in `f64`.
    pub fn explicit(&self) -> Geometry {
        let j = self.joints::<f64>();
        Geometry {
            layout: JointLayout::Explicit {
                base_m: j.base,
                platform_m: j.platform,
            },
            ..self.clone()
        }
    }

    /// Stroke length (m).
    pub fn stroke_m(&self) -> f64 {
        self.stroke_max_m - self.stroke_min_m
    }

    /// The smallest distance between two base joints and between two platform joints
    /// (m), from [`Geometry::joints`]: two coincident joints make the platform
    /// singular, so a study must keep both well above zero.
    pub fn min_joint_spacing_m(&self) -> (f64, f64) {
        let j = self.joints::<f64>();
        let closest = |pts: &[[f64; 3]; 6]| {
            let mut best = f64::INFINITY;
            for a in 0..6 {
                for b in a + 1..6 {
                    let d = ((pts[a][0] - pts[b][0]).powi(2)
                        + (pts[a][1] - pts[b][1]).powi(2)
                        + (pts[a][2] - pts[b][2]).powi(2))
                    .sqrt();
                    best = best.min(d);
                }
            }
            best
        };
        (closest(&j.base), closest(&j.platform))
    }

    /// Joint positions at precision `T`. The symmetric layout's are computed in `f64`
    /// and then rounded to `T`, the explicit layout's rounded to `T` as given, so an
    /// explicit layout holding the symmetric one's `f64` joints gives the same joints
    /// at every precision, bit for bit.
    pub fn joints<T: Real>(&self) -> Joints<T> {
        let mut base = [[T::zero(); 3]; 6];
        let mut platform = [[T::zero(); 3]; 6];
        match &self.layout {
            JointLayout::Symmetric {
                r_base_m,
                r_platform_m,
                theta_base_rad,
                theta_platform_rad,
            } => {
                for leg in 0..6 {
                    let a = Geometry::joint_angle(*theta_base_rad, *theta_platform_rad, leg, true);
                    let b = Geometry::joint_angle(*theta_base_rad, *theta_platform_rad, leg, false);
                    base[leg] = [T::c(r_base_m * a.cos()), T::c(r_base_m * a.sin()), T::zero()];
                    platform[leg] = [
                        T::c(r_platform_m * b.cos()),
                        T::c(r_platform_m * b.sin()),
                        T::zero(),
                    ];
                }
            }
            JointLayout::Explicit { base_m, platform_m } => {
                for leg in 0..6 {
                    base[leg] = base_m[leg].map(T::c);
                    platform[leg] = platform_m[leg].map(T::c);
                }
            }
        }
        Joints {
            base,
            platform,
            stroke_min: T::c(self.stroke_min_m),
            stroke_max: T::c(self.stroke_max_m),
        }
    }
}

#[cfg(test)]
pub(crate) fn paper_geometry() -> Geometry {
    Geometry {
        layout: JointLayout::Symmetric {
            r_base_m: 0.170,
            r_platform_m: 0.130,
            theta_base_rad: 96f64.to_radians(),
            theta_platform_rad: 23f64.to_radians(),
        },
        home_height_m: 0.480,
        stroke_min_m: 0.3948,
        stroke_max_m: 0.598,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_pairs_are_120_degrees_apart_and_mirror_in_xz() {
        let g = paper_geometry();
        let j = g.joints::<f64>();
        for leg in 0..6 {
            let mirror = 5 - leg;
            for (a, b) in [
                (j.base[leg], j.base[mirror]),
                (j.platform[leg], j.platform[mirror]),
            ] {
                assert!((a[0] - b[0]).abs() < 1e-15, "leg {leg}: x {} vs {}", a[0], b[0]);
                assert!((a[1] + b[1]).abs() < 1e-15, "leg {leg}: y {} vs {}", a[1], -b[1]);
            }
        }
        let deg =
            |leg, base| Geometry::joint_angle(96f64.to_radians(), 23f64.to_radians(), leg, base).to_degrees();
        assert!((deg(2, true) - deg(0, true) - 120.0).abs() < 1e-12);
        assert!((deg(1, true) - deg(0, true) - 96.0).abs() < 1e-12);
        assert!((deg(1, false) - deg(0, false) - 23.0).abs() < 1e-12);
    }

    #[test]
    fn joint_spacing_is_the_closest_pair_and_vanishes_for_coincident_joints() {
        let g = paper_geometry();
        let (b, p) = g.min_joint_spacing_m();
        // base pairs 96° apart, neighbours across pairs 24°: the chord of 24° is closest
        assert!((b - 2.0 * 0.170 * 12f64.to_radians().sin()).abs() < 1e-12, "{b}");
        assert!(
            (p - 2.0 * 0.130 * 11.5f64.to_radians().sin()).abs() < 1e-12,
            "{p}"
        );
        let flat = Geometry {
            layout: JointLayout::Symmetric {
                r_base_m: 0.170,
                r_platform_m: 0.130,
                theta_base_rad: 0.0,
                theta_platform_rad: 120f64.to_radians(),
            },
            ..g
        };
        let (b, p) = flat.min_joint_spacing_m();
        assert!(b < 1e-12 && p < 1e-12, "{b} {p}");
    }
}
