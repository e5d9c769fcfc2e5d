//! The adapter's FP32 peak, measured: a shader of independent fused multiply-add
//! chains (`shaders/peak.wgsl`), timed on the same device the simulation runs on, so
//! that the kernel's achieved flop/s can be given as a share of what this adapter
//! does at best.
//!
//! Each invocation runs [`PEAK_ITERATIONS`] passes of 32 FMAs (64 flops) on chains
//! that do not depend on each other, enough to hide the FMA latency on CPUs (lavapipe
//! runs eight invocations per AVX2 register, each chain a register) and on GPUs. The
//! grid grows until one dispatch takes at least [`PEAK_TARGET_S`]; the best of
//! [`PEAK_REPEATS`] such dispatches counts. The same loop written as `x * a + b` is
//! timed too (a software adapter may lower `fma` to something slower than the pair),
//! and the peak is the faster of the two. The iteration count stays far below
//! lavapipe's loop budget ([`super::LOOP_BUDGET`]) so no invocation is cut short.

use super::{Gpu, GpuError, WORKGROUP_SIZE};
use std::time::Instant;

/// FMA passes per invocation.
pub const PEAK_ITERATIONS: u32 = 4096;
/// Flops per pass of one invocation (32 FMAs of 2 flops).
pub const FLOPS_PER_PASS: f64 = 64.0;
/// Seconds one timed dispatch should take at least.
pub const PEAK_TARGET_S: f64 = 0.3;
/// Timed dispatches at the final size; the fastest counts.
pub const PEAK_REPEATS: usize = 3;

/// What [`measure_fp32_peak`] found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Peak {
    /// FP32 operations per second, an FMA counted as two: the faster of the two loops.
    pub flops_per_s: f64,
    /// The `fma` loop's rate.
    pub fma_flops_per_s: f64,
    /// The rate of the loop written as `x * a + b`.
    pub mul_add_flops_per_s: f64,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PeakParams {
    a: f32,
    b: f32,
    iterations: u32,
    row_width: u32,
}

/// Times the FMA shader on `gpu` (see the module docs), in its `fma` form and written
/// as a multiply and an add; the peak is the faster.
pub fn measure_fp32_peak(gpu: &Gpu) -> Result<Peak, GpuError> {
    let fma = measure_entry(gpu, "fma_peak")?;
    let mul_add = measure_entry(gpu, "mad_peak")?;
    Ok(Peak {
        flops_per_s: fma.max(mul_add),
        fma_flops_per_s: fma,
        mul_add_flops_per_s: mul_add,
    })
}

/// The flop/s of one entry point of `shaders/peak.wgsl`.
fn measure_entry(gpu: &Gpu, entry: &str) -> Result<f64, GpuError> {
    use wgpu::util::DeviceExt;
    let device = &gpu.device;
    let limits = device.limits();
    let module = {
        let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let m = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("fma peak"),
            source: wgpu::ShaderSource::Wgsl(super::shader::PEAK.1.into()),
        });
        if let Some(e) = pollster::block_on(val.pop()) {
            return Err(GpuError::Shader(e.to_string()));
        }
        m
    };
    let pipeline = gpu.scoped("building the FMA peak pipeline", || {
        device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("fma peak"),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        })
    })?;
    // the largest grid: the sink within the binding limit, 2^24 invocations at most
    let max_invocations = (limits.max_storage_buffer_binding_size / 4)
        .min(limits.max_buffer_size / 4)
        .min(1 << 24);
    let max_groups = limits.max_compute_workgroups_per_dimension as u64;
    let sink = gpu.scoped("allocating the FMA peak buffers", || {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fma peak sink"),
            size: max_invocations * 4,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        })
    })?;
    let dispatch = |invocations: u64| -> Result<f64, GpuError> {
        let groups = invocations.div_ceil(WORKGROUP_SIZE as u64);
        let gx = groups.min(max_groups) as u32;
        let gy = groups.div_ceil(gx as u64) as u32;
        let params = PeakParams {
            a: 0.999_999,
            b: 1e-7,
            iterations: PEAK_ITERATIONS,
            row_width: gx * WORKGROUP_SIZE,
        };
        let params_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("fma peak params"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let bind_group = gpu.scoped("binding the FMA peak buffers", || {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("fma peak"),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: params_buf.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: sink.as_entire_binding(),
                    },
                ],
            })
        })?;
        let started = Instant::now();
        gpu.scoped("dispatching the FMA peak", || {
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fma peak"),
            });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("fma peak"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(gx, gy, 1);
            }
            gpu.queue.submit([enc.finish()]);
        })?;
        gpu.wait()?;
        Ok(started.elapsed().as_secs_f64())
    };
    // whole rows only, so that no invocation writes past the sink
    let round = |n: u64| -> u64 {
        let row = max_groups * WORKGROUP_SIZE as u64;
        if n > row {
            (n / row) * row
        } else {
            n.div_ceil(WORKGROUP_SIZE as u64) * WORKGROUP_SIZE as u64
        }
    };
    // warm-up: the first dispatch compiles the pipeline
    let mut n = round(4096.min(max_invocations));
    dispatch(n)?;
    loop {
        let secs = dispatch(n)?;
        if secs >= PEAK_TARGET_S || n >= max_invocations {
            break;
        }
        let grow = (PEAK_TARGET_S / secs.max(1e-4) * 1.2).clamp(2.0, 64.0);
        n = round(((n as f64 * grow) as u64).min(max_invocations));
    }
    let mut best = f64::INFINITY;
    for _ in 0..PEAK_REPEATS {
        best = best.min(dispatch(n)?);
    }
    Ok(n as f64 * PEAK_ITERATIONS as f64 * FLOPS_PER_PASS / best)
}
