//! Elementary functions written out in basic arithmetic, so that the CPU's `f32` path
//! and the WGSL shader compute them with the same operations in the same order.
//!
//! Library `sin`, `exp`, `ln` and `tanh` differ between platforms and shader compilers
//! in their last bits; in a feedback loop with a 12-bit quantiser, one flipped bit
//! eventually flips a count and the runs part ways. With these functions the `f32`
//! kernels differ only where the hardware rounds a basic operation differently (for
//! example by fusing a multiply-add). The `f64` reference keeps the library functions.
//!
//! The polynomials are Cephes' single-precision ones (S. Moshier), with Cody–Waite
//! range reduction; each is accurate to a few ulp of `f32` (see the tests).
//! `shaders/mathf.wgsl` carries the same functions line for line; the constants below
//! reach it through the generated WGSL prelude (`src/engine/gpu/shader.rs`), and the
//! probe tests of `src/engine/gpu/probes.rs` compare both sides bit for bit.

// The coefficients are Cephes' published values, kept digit for digit.
#![allow(clippy::excessive_precision)]

/// 2/π, and π/2 split in two parts for Cody–Waite reduction.
pub const TWO_OVER_PI: f32 = std::f32::consts::FRAC_2_PI;
pub const PIO2_HI: f32 = 1.570_312_5;
pub const PIO2_LO: f32 = 4.838_267_9e-4;
/// The sine polynomial `r + r z (S1 + z (S2 + z S3))`, z = r².
pub const SIN_S1: f32 = -1.666_665_5e-1;
pub const SIN_S2: f32 = 8.332_161e-3;
pub const SIN_S3: f32 = -1.951_529_6e-4;
/// The cosine polynomial `1 − z/2 + z² (C1 + z (C2 + z C3))`.
pub const COS_C1: f32 = 4.166_664_6e-2;
pub const COS_C2: f32 = -1.388_731_6e-3;
pub const COS_C3: f32 = 2.443_315_7e-5;
/// log2(e), and ln 2 split in two parts (the low part negative).
pub const LOG2_E: f32 = std::f32::consts::LOG2_E;
pub const LN2_HI: f32 = 0.693_359_4;
pub const LN2_LO: f32 = -2.121_944_4e-4;
/// The exp polynomial, highest degree first.
pub const EXP_P0: f32 = 1.987_569_1e-4;
pub const EXP_P1: f32 = 1.398_2e-3;
pub const EXP_P2: f32 = 8.333_452e-3;
pub const EXP_P3: f32 = 4.166_579_6e-2;
pub const EXP_P4: f32 = 1.666_666_5e-1;
pub const EXP_P5: f32 = 5.000_000_1e-1;
/// The ln polynomial, highest degree first, as magnitudes: the terms alternate
/// `+P0 m − P1 + … + P8` (kept as subtractions, the operations the code does).
pub const LN_P0: f32 = 7.037_683_6e-2;
pub const LN_P1: f32 = 1.151_461e-1;
pub const LN_P2: f32 = 1.167_699_9e-1;
pub const LN_P3: f32 = 1.242_014_1e-1;
pub const LN_P4: f32 = 1.424_932_3e-1;
pub const LN_P5: f32 = 1.666_805_8e-1;
pub const LN_P6: f32 = 2.000_071_4e-1;
pub const LN_P7: f32 = 2.499_999_4e-1;
pub const LN_P8: f32 = 3.333_333_1e-1;
/// The mantissa threshold of `ln`'s reduction, 1/√2.
pub const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;
/// |x| beyond which `tanh` is ±1.
pub const TANH_SATURATION: f32 = 9.0;

/// Round half to even for |x| ≤ 2²², by adding and subtracting 1.5·2²³ (the sum's
/// ulp is 1, so the addition rounds, in the default rounding mode, half to even).
/// Unlike `f32::round_ties_even`, which without SSE4.1 is a library call per value,
/// this vectorises. Every value the kernels round is far inside the domain: sensor
/// counts (≤ 2²⁴ only for 24-bit sensors), angle quadrants and exponent parts. WGSL's
/// `round` is also half to even, so the shader gets the same integers.
#[inline(always)]
pub fn round_even(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23
    if x.abs() < 4_194_304.0 {
        // `copysign` keeps the sign of a zero result (−0.3 rounds to −0, as in
        // `round_ties_even`; the sum alone would give +0)
        ((x + MAGIC) - MAGIC).copysign(x)
    } else {
        x.round_ties_even()
    }
}

/// `(sin x, cos x)` for |x| up to about 10⁴.
#[inline(always)]
pub fn sin_cos(x: f32) -> (f32, f32) {
    let k = round_even(x * TWO_OVER_PI);
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let z = r * r;
    let s = r + r * z * (SIN_S1 + z * (SIN_S2 + z * SIN_S3));
    let c = 1.0 - 0.5 * z + z * z * (COS_C1 + z * (COS_C2 + z * COS_C3));
    // quadrant q = k mod 4 (two's complement keeps negatives right), as selects:
    // q = 0: (s, c), 1: (c, −s), 2: (−s, −c), 3: (−c, s)
    let q = (k as i32) & 3;
    let (ss, cc) = if q & 1 == 1 { (c, s) } else { (s, c) };
    let sin = if q & 2 != 0 { -ss } else { ss };
    let cos = if (q + 1) & 2 != 0 { -cc } else { cc };
    (sin, cos)
}

/// `e^x` for x in [−87, 88].
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let k = round_even(x * LOG2_E);
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let z = r * r;
    let p = ((((EXP_P0 * r + EXP_P1) * r + EXP_P2) * r + EXP_P3) * r + EXP_P4) * r + EXP_P5;
    // `p z + (r + 1)`, not `(p z + r) + 1`: shader compilers (Mesa's NIR among them)
    // move constants to the end of a sum, so this is the order the GPU computes.
    let y = p * z + (r + 1.0);
    y * f32::from_bits(((k as i32 + 127) as u32) << 23)
}

/// Natural logarithm for x > 0 (normal numbers).
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    // frexp: x = m · 2^e with m in [0.5, 1)
    let mut e = ((bits >> 23) & 0xff) as i32 - 126;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
    if m < FRAC_1_SQRT_2 {
        e -= 1;
        m = m + m - 1.0;
    } else {
        m -= 1.0;
    }
    let z = m * m;
    let p = (((((((LN_P0 * m - LN_P1) * m + LN_P2) * m - LN_P3) * m + LN_P4) * m - LN_P5) * m + LN_P6) * m
        - LN_P7)
        * m
        + LN_P8;
    let ef = e as f32;
    let mut y = m * (z * p);
    y += ef * LN2_LO;
    y += -0.5 * z;
    (m + y) + ef * LN2_HI
}

/// Hyperbolic tangent, `sign(x) (1 − e^{−2|x|}) / (1 + e^{−2|x|})`; exactly ±1 beyond
/// |x| = 9, where tanh is 1 to within f32 rounding. Absolute error below 2e-7.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs().min(TANH_SATURATION);
    let e = exp(-2.0 * a);
    let t = (1.0 - e) / (1.0 + e);
    if x < 0.0 {
        -t
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f32> {
        (0..=n).map(move |i| (lo + (hi - lo) * i as f64 / n as f64) as f32)
    }

    #[test]
    fn round_even_is_round_ties_even_in_its_domain() {
        for i in -200_000..200_000 {
            let x = i as f32 * 0.25 + 0.125 * (i % 3) as f32;
            assert_eq!(round_even(x).to_bits(), x.round_ties_even().to_bits(), "{x}");
        }
        for x in [
            0.5f32,
            1.5,
            2.5,
            -0.5,
            -2.5,
            4095.5,
            4_194_303.5,
            -4_194_303.5,
            1e7,
            -3e9,
        ] {
            assert_eq!(round_even(x), x.round_ties_even(), "{x}");
        }
    }

    #[test]
    fn sin_cos_are_accurate_over_the_disturbance_range() {
        let mut worst = 0.0f64;
        for x in sweep(-500.0, 500.0, 400_001) {
            let (s, c) = sin_cos(x);
            let xd = x as f64;
            worst = worst
                .max((s as f64 - xd.sin()).abs())
                .max((c as f64 - xd.cos()).abs());
        }
        // the argument itself is exact (it is an f32); errors come from the reduction
        // (≈ |k|·ulp(π/2 lo part)) and the polynomial
        assert!(worst < 3e-7, "worst absolute error {worst:e}");
    }

    #[test]
    fn exp_and_tanh_are_accurate() {
        for x in sweep(-20.0, 20.0, 200_001) {
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            assert!((got - want).abs() <= 3e-7 * want, "exp({x}) = {got} vs {want}");
            let t = tanh(x) as f64;
            assert!((t - (x as f64).tanh()).abs() < 2e-7, "tanh({x}) = {t}");
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(50.0), 1.0);
        assert_eq!(tanh(-50.0), -1.0);
    }

    #[test]
    fn ln_is_accurate_on_the_unit_interval_and_beyond() {
        for i in 1..=1_000_000u32 {
            let x = i as f32 / 1_000_000.0;
            let got = ln(x) as f64;
            let want = (x as f64).ln();
            assert!(
                (got - want).abs() <= 2e-7 * want.abs().max(1.0),
                "ln({x}) = {got} vs {want}"
            );
        }
        assert!((ln(12345.678) as f64 - 12345.678f64.ln()).abs() < 1e-6);
    }
}
