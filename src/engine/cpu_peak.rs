//! The CPU's FP32 peak, measured: independent fused multiply-add chains on every
//! thread of a pool, so that the CPU backend's achieved flop/s can be given as a share
//! of what the same cores do at best.
//!
//! Each thread runs [`CHAINS`] chains `x ← x·a + b` (fused where the CPU has FMA: on
//! x86-64 the loop is compiled with AVX2 and FMA and chosen at run time; elsewhere a
//! multiply and an add, counted as two flops all the same). 96 chains are twelve
//! 8-lane registers (the other four hold the operands), enough to cover the FMA
//! latency on two pipes. The work grows until
//! one measurement takes at least [`PEAK_TARGET_S`]; the best of three counts.

use std::time::Instant;

/// Independent chains per thread.
pub const CHAINS: usize = 96;
/// Seconds one measurement should take at least.
pub const PEAK_TARGET_S: f64 = 0.3;

#[inline(always)]
fn chains_generic(iterations: u64, a: f32, b: f32, fused: bool) -> f32 {
    let mut x = [0f32; CHAINS];
    for (i, v) in x.iter_mut().enumerate() {
        *v = i as f32 * 1e-3;
    }
    for _ in 0..iterations {
        for v in x.iter_mut() {
            *v = if fused { v.mul_add(a, b) } else { *v * a + b };
        }
    }
    x.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chains_fma(iterations: u64, a: f32, b: f32) -> f32 {
    chains_generic(iterations, a, b, true)
}

/// Runs the chains on this thread; returns their sum (so that they are not dead code).
fn chains(iterations: u64, a: f32, b: f32) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        return unsafe { chains_fma(iterations, a, b) };
    }
    chains_generic(iterations, a, b, false)
}

/// The FP32 flop/s of `pool`'s threads together, an FMA counted as two.
pub fn measure_fp32_peak(pool: &rayon::ThreadPool) -> f64 {
    let threads = pool.current_num_threads() as u64;
    let run = |iterations: u64| -> f64 {
        let started = Instant::now();
        let sums: Vec<f32> = pool.install(|| {
            use rayon::prelude::*;
            (0..threads)
                .into_par_iter()
                .map(|t| chains(iterations, std::hint::black_box(0.999_999), 1e-7 * (t + 1) as f32))
                .collect()
        });
        std::hint::black_box(sums);
        started.elapsed().as_secs_f64()
    };
    let mut iterations = 1u64 << 14;
    loop {
        let secs = run(iterations);
        if secs >= PEAK_TARGET_S {
            break;
        }
        iterations = (iterations as f64 * (PEAK_TARGET_S / secs.max(1e-4) * 1.2).clamp(2.0, 64.0)) as u64;
    }
    let best = (0..3).map(|_| run(iterations)).fold(f64::INFINITY, f64::min);
    (threads * iterations * CHAINS as u64 * 2) as f64 / best
}
