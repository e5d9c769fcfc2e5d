//! Counter-based random numbers keyed by (seed, instance, leg, step).
//!
//! There is no generator state: each draw is a hash of its key, so any instance of
//! any run can be replayed alone, in any order, on any backend. Only 32-bit integer
//! operations are used (WGSL has no 64-bit integers), and `shaders/rng.wgsl` carries the
//! same functions line for line, with the constants below from the generated prelude. The mixer is Chris Wellons' `lowbias32`, applied once per
//! key word (a sponge over the four words).

use crate::model::real::Real;

/// lowbias32's two multipliers.
pub const MIX_MUL1: u32 = 0x7feb_352d;
pub const MIX_MUL2: u32 = 0x846c_a68b;
/// XORed into the seed before the first round (the golden-ratio constant).
pub const SEED_KEY: u32 = 0x9e37_79b9;
/// 2⁻²⁴: the uniform draw is `(2n + 1)` times this.
pub const UNIFORM_SCALE: f64 = 1.0 / 16_777_216.0;

/// lowbias32: a 32-bit integer hash with low avalanche bias.
#[inline(always)]
pub fn mix32(mut h: u32) -> u32 {
    h ^= h >> 16;
    h = h.wrapping_mul(MIX_MUL1);
    h ^= h >> 15;
    h = h.wrapping_mul(MIX_MUL2);
    h ^= h >> 16;
    h
}

/// Hash of the key `(seed, instance, stream, step)`; `stream` separates the uses
/// (leg, and which draw of that leg and step).
#[inline(always)]
pub fn hash4(seed: u32, instance: u32, stream: u32, step: u32) -> u32 {
    hash_step(hash_prefix(seed, instance, stream), step)
}

/// The first three rounds of [`hash4`], which do not depend on the step: a kernel
/// keeps one per lane and stream and does only the last round per step.
#[inline(always)]
pub fn hash_prefix(seed: u32, instance: u32, stream: u32) -> u32 {
    let mut h = mix32(seed ^ SEED_KEY);
    h = mix32(h ^ instance);
    mix32(h ^ stream)
}

/// The last round of [`hash4`]: `hash4(s, i, t, k) == hash_step(hash_prefix(s, i, t), k)`.
#[inline(always)]
pub fn hash_step(prefix: u32, step: u32) -> u32 {
    mix32(prefix ^ step)
}

/// Uniform in the open interval (0, 1): `(2n + 1) / 2^24` with `n` the top 23 bits,
/// exactly representable in f32, so every backend gets the same number.
#[inline(always)]
pub fn uniform<T: Real>(h: u32) -> T {
    T::c((2 * (h >> 9) + 1) as f64 * UNIFORM_SCALE)
}

/// Standard normal by Box–Muller from two draws of the key, streams `2·stream` and
/// `2·stream + 1`.
#[inline(always)]
pub fn normal<T: Real>(seed: u32, instance: u32, stream: u32, step: u32) -> T {
    normal_keyed(
        hash_prefix(seed, instance, 2 * stream),
        hash_prefix(seed, instance, 2 * stream + 1),
        step,
    )
}

/// [`normal`] from the [`hash_prefix`]es of its two streams.
#[inline(always)]
pub fn normal_keyed<T: Real>(prefix1: u32, prefix2: u32, step: u32) -> T {
    let u1: T = uniform(hash_step(prefix1, step));
    let u2: T = uniform(hash_step(prefix2, step));
    (T::c(-2.0) * u1.ln_k()).sqrt() * (T::c(2.0) * T::PI() * u2).sin_cos_k().1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_and_normal_have_the_right_moments() {
        let n = 200_000u32;
        let (mut su, mut suu, mut sn, mut snn, mut s4) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let u: f64 = uniform(hash4(7, i, 3, 11));
            assert!(u > 0.0 && u < 1.0);
            su += u;
            suu += u * u;
            let z: f64 = normal(7, 11, 1, i);
            sn += z;
            snn += z * z;
            s4 += z * z * z * z;
        }
        let nf = n as f64;
        // standard errors: uniform mean 0.29/√n ≈ 6.5e-4; normal mean 1/√n ≈ 2.2e-3
        assert!((su / nf - 0.5).abs() < 4e-3);
        assert!((suu / nf - 1.0 / 3.0).abs() < 4e-3);
        assert!((sn / nf).abs() < 1.2e-2);
        assert!((snn / nf - 1.0).abs() < 1.5e-2);
        assert!((s4 / nf - 3.0).abs() < 0.1);
    }

    #[test]
    fn different_keys_give_different_streams() {
        assert_ne!(hash4(1, 0, 0, 0), hash4(2, 0, 0, 0));
        assert_ne!(hash4(1, 0, 0, 0), hash4(1, 1, 0, 0));
        assert_ne!(hash4(1, 0, 0, 0), hash4(1, 0, 1, 0));
        assert_ne!(hash4(1, 0, 0, 0), hash4(1, 0, 0, 1));
    }

    /// Pinned values, computed apart from this code (a Python transcription of
    /// lowbias32 and the four-word sponge, with explicit 32-bit masks). The WGSL copy
    /// is compared with these functions bit for bit over thousands of keys by
    /// `engine::gpu::probes::probe_mix32_and_hash4_match_rust`.
    #[test]
    fn the_hash_has_its_pinned_values() {
        assert_eq!(mix32(0), 0);
        assert_eq!(mix32(1), 0x6889_90c0);
        assert_eq!(mix32(0x1234_5678), 0xf5e7_1c96);
        assert_eq!(hash4(0, 0, 0, 0), 0x41f3_9e5e);
        assert_eq!(hash4(1, 2, 3, 4), 0x8f0b_a4b8);
    }
}
