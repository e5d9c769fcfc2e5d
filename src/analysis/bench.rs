//! Throughput of each backend in actuator-steps per second — one leg through one 1 kHz
//! control period, everything included (sensor, controller, plant substeps, metrics,
//! forward kinematics at the frames) — what that is in flop/s against the backend's
//! FP32 peak measured on the same cores or adapter, where the step's work goes, and
//! whether each throughput target is met or the measured reason it is not.
//!
//! The rate of a backend is `n · steps · 6 / seconds` over batches of `n` instances
//! grown until one measurement takes the asked seconds. The flop count is the `f32`
//! kernel's, counted ([`crate::kernel::flops`]), so `rate × flop/step` is the arithmetic
//! a backend must do whatever it does besides; its share of a measured peak says how
//! close to the machine the kernel runs. The targets, and how a miss is explained:
//!
//! - **CPU**: [`CPU_TARGET_SMC`] actuator-steps/s for the SMC on every core. It needs
//!   `target × flop/step` flop/s; where that exceeds the measured FMA peak, no kernel
//!   doing this work meets it.
//! - **Software Vulkan** (an adapter of device type `Cpu`): half the CPU backend's rate
//!   on the same cores. That needs `0.5 × cpu rate × flop/step` from the adapter, a
//!   share of the adapter's own measured peak; a share above one is out of reach.
//! - **A hardware GPU**: [`GPU_TARGET_SHARE`] of the adapter's measured FP32 peak.

use crate::engine::gpu::{peak, Gpu, GpuError};
use crate::engine::{Backend, CpuBackend, EngineError, GpuBackend, Population, GPU_BATCH};
use crate::kernel::flops;
use crate::study::{Study, StudyError};
use std::sync::Arc;
use std::time::Instant;

/// The CPU target: SMC actuator-steps per second on every core.
pub const CPU_TARGET_SMC: f64 = 3e8;
/// The software-Vulkan target: this fraction of the CPU backend's rate.
pub const SOFTWARE_VULKAN_TARGET_FRACTION: f64 = 0.5;
/// The hardware-GPU target: this share of the adapter's measured FP32 peak.
pub const GPU_TARGET_SHARE: f64 = 0.3;

/// Which backends to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backends {
    /// The CPU backend on one thread and on every core, and the GPU if there is one.
    All,
    /// The CPU backend only.
    Cpu,
    /// The GPU only, on a workload sized to finish in well under three minutes on any
    /// adapter (lavapipe included); an error without an adapter.
    Gpu,
}

/// Why a bench could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Study(#[from] StudyError),
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Engine(#[from] EngineError),
}

/// One backend timed on one controller.
#[derive(Debug, serde::Serialize)]
pub struct Row {
    pub backend: String,
    /// `cpu`, or the adapter's wgpu device type (`Cpu` for a software rasteriser,
    /// `DiscreteGpu`, `IntegratedGpu`, …).
    pub kind: String,
    /// Threads of the CPU backend (0 for a GPU).
    pub threads: usize,
    pub controller: String,
    pub instances: usize,
    pub control_steps: usize,
    pub seconds: f64,
    pub actuator_steps_per_s: f64,
    /// The f32 kernel's floating-point operations per actuator-step, counted.
    pub flops_per_actuator_step: f64,
    /// `actuator_steps_per_s × flops_per_actuator_step`.
    pub achieved_flops_per_s: f64,
    /// The backend's FP32 peak, measured by an FMA loop on the same threads or adapter.
    pub peak_flops_per_s: f64,
    /// `achieved_flops_per_s / peak_flops_per_s`.
    pub share_of_peak: f64,
}

/// Where one controller's actuator-step spends its operations.
#[derive(Debug, serde::Serialize)]
pub struct StepProfile {
    pub controller: String,
    pub flops_per_actuator_step: f64,
    /// By part of the control step ([`crate::model::real::Phase`]).
    pub by_phase: Vec<flops::PhaseFlops>,
    /// Of the plant substeps of legs with friction, the fraction with a stick–slip
    /// event located inside them (the CPU backend redoes those lane by lane).
    pub event_substep_fraction: f64,
}

/// Whether a throughput target is met, with the numbers that say why.
#[derive(Debug, serde::Serialize)]
pub struct TargetCheck {
    pub target: String,
    pub controller: String,
    /// The rate the target asks for (actuator-steps/s).
    pub required_actuator_steps_per_s: f64,
    pub measured_actuator_steps_per_s: f64,
    pub met: bool,
    /// The share of the backend's measured peak that the required rate needs at the
    /// counted flop/step (above 1: out of reach for this amount of work).
    pub required_share_of_peak: f64,
    /// The share the kernel reaches now.
    pub measured_share_of_peak: f64,
    /// The measured reason, in words.
    pub reason: String,
}

#[derive(Debug, serde::Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    pub profiles: Vec<StepProfile>,
    pub targets: Vec<TargetCheck>,
    /// The adapter's FP32 peak, by the `fma` loop and by the multiply-add loop.
    pub gpu_peak: Option<peak::Peak>,
    /// The 1-, 5- and 15-minute load averages when the bench started (Linux), since
    /// other work on the same cores slows every row.
    pub load_average: Option<[f64; 3]>,
    /// What the caller should be told (no GPU to time, a target not measured).
    pub notices: Vec<String>,
}

fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = s
        .split_whitespace()
        .take(3)
        .filter_map(|x| x.parse().ok())
        .collect();
    (v.len() == 3).then(|| [v[0], v[1], v[2]])
}

/// Times `backend` on batches of instances, multiplying the work until one measurement
/// takes at least `seconds` (or reaches `max_instances`). The instances are made batch
/// by batch, outside the timed part, so host memory stays that of one batch whatever
/// the count. Returns the instances and the seconds the batches took.
fn time(
    backend: &mut dyn Backend,
    pop: &Population,
    seconds: f64,
    start: usize,
    max_instances: usize,
) -> Result<(usize, f64), EngineError> {
    let mut n = start.max(1);
    loop {
        let batch = backend.batch_size().max(1);
        let mut secs = 0.0;
        let mut i = 0usize;
        while i < n {
            let chunk: Vec<_> = (i..(i + batch).min(n)).map(|k| pop.instance(k as u64)).collect();
            let t = Instant::now();
            backend.run_batch(&chunk)?;
            secs += t.elapsed().as_secs_f64();
            i += chunk.len();
        }
        if secs >= seconds || n >= max_instances {
            return Ok((n, secs));
        }
        let grow = (seconds / secs.max(1e-3) * 1.2).clamp(2.0, 16.0);
        n = ((n as f64 * grow) as usize).min(max_instances);
    }
}

/// Times the backends `which` on `study`'s model over the first second of its path,
/// about `seconds` of work each, on the adapter named `adapter` (or the default one).
pub fn run(
    study: &Study,
    seconds: f64,
    which: Backends,
    adapter: Option<&str>,
) -> Result<Report, BenchError> {
    let load_average = load_average();
    let mut notices = Vec::new();
    let steps = 1000; // the first second of the paper's path: hold, then the sweep's start
    let sp = study.setpoints()?.truncated(steps);
    let pop = Population {
        nominal: study.nominal_instance(),
        spread: 0.1,
        seed: study.seed,
    };
    let gpu = match which {
        Backends::Cpu => None,
        Backends::Gpu => Some(Arc::new(Gpu::acquire(adapter)?)),
        Backends::All => match Gpu::acquire(adapter) {
            Ok(g) => Some(Arc::new(g)),
            Err(e) => {
                notices.push(format!("no GPU to time: {e}"));
                None
            }
        },
    };
    let gpu_peak = match &gpu {
        Some(g) => Some(peak::measure_fp32_peak(g)?),
        None => None,
    };
    let mut cpu_peaks: Vec<(usize, f64)> = Vec::new();
    let mut rows = Vec::new();
    let mut profiles = Vec::new();
    for c in &study.controllers {
        let run = study.run_spec(c);
        let kind = c.name.as_str();
        // the flops of this controller's actuator-step, on a few of the bench's instances
        let counted: Vec<_> = (0..4).map(|i| pop.instance(i)).collect();
        let count = flops::count_flops(&run, &counted, &sp);
        let fl = count.flops_per_actuator_step;
        profiles.push(StepProfile {
            controller: kind.into(),
            flops_per_actuator_step: fl,
            by_phase: count.by_phase,
            event_substep_fraction: count.event_substep_fraction,
        });
        let mut record = |backend: &mut dyn Backend,
                          device: &str,
                          threads: usize,
                          start: usize,
                          peak: f64|
         -> Result<(), EngineError> {
            let (n, secs) = time(backend, &pop, seconds, start, 1 << 24)?;
            let rate = n as f64 * sp.len() as f64 * 6.0 / secs;
            rows.push(Row {
                backend: backend.describe(),
                kind: device.into(),
                threads,
                controller: kind.into(),
                instances: n,
                control_steps: sp.len(),
                seconds: secs,
                actuator_steps_per_s: rate,
                flops_per_actuator_step: fl,
                achieved_flops_per_s: rate * fl,
                peak_flops_per_s: peak,
                share_of_peak: rate * fl / peak,
            });
            Ok(())
        };
        if which != Backends::Gpu {
            for (threads, start) in [(1usize, 64usize), (0, 128)] {
                let mut b = CpuBackend::new(&run, &sp, threads);
                let peak = match cpu_peaks.iter().find(|p| p.0 == threads) {
                    Some(p) => p.1,
                    None => {
                        let p = b.fp32_peak_flops_per_s();
                        cpu_peaks.push((threads, p));
                        p
                    }
                };
                let used = b.threads();
                record(&mut b, "cpu", used, start, peak)?;
            }
        }
        if let (Some(g), Some(peak)) = (&gpu, gpu_peak.as_ref().map(|p| p.flops_per_s)) {
            let mut b = GpuBackend::new(g.clone(), &run, &sp, GPU_BATCH)?;
            // warm-up: the first batch compiles the pipeline state and learns the chunk size
            b.run_batch(&(0..64).map(|i| pop.instance(i)).collect::<Vec<_>>())?;
            // the GPU profile starts small, so that a software adapter's first
            // measurement (256 instances, 1.5e6 actuator-steps: about a second on
            // lavapipe) stays short; a faster adapter grows the batch from there
            let start = if which == Backends::Gpu { 256 } else { 4096 };
            record(&mut b, &g.info.device_type, 0, start, peak)?;
        }
    }
    let targets = check_targets(&rows, &mut notices);
    Ok(Report {
        rows,
        profiles,
        targets,
        gpu_peak,
        load_average,
        notices,
    })
}

/// The throughput targets against the rows (see the module documentation). A target
/// whose backend was not timed is left out with a notice.
pub fn check_targets(rows: &[Row], notices: &mut Vec<String>) -> Vec<TargetCheck> {
    let mut out = Vec::new();
    // the CPU backend on every core: the most threads timed
    let cpu_threads = rows.iter().filter(|r| r.kind == "cpu").map(|r| r.threads).max();
    let cpu_row = |ctrl: &str| {
        rows.iter()
            .find(|r| r.kind == "cpu" && Some(r.threads) == cpu_threads && r.controller == ctrl)
    };
    let needs = |rate: f64, r: &Row| rate * r.flops_per_actuator_step / r.peak_flops_per_s;
    let sci = |x: f64| format!("{x:.2e}");
    match cpu_row("smc") {
        Some(r) => {
            let required = CPU_TARGET_SMC;
            let share = needs(required, r);
            let met = r.actuator_steps_per_s >= required;
            let reason = if met {
                "met".to_string()
            } else if share > 1.0 {
                format!(
                    "out of reach for this kernel's work: {} actuator-steps/s at {:.0} flop each is {} flop/s, {:.2}x the {} threads' measured FP32 peak ({} flop/s); the kernel reaches {:.1} % of that peak",
                    sci(required),
                    r.flops_per_actuator_step,
                    sci(required * r.flops_per_actuator_step),
                    share,
                    r.threads,
                    sci(r.peak_flops_per_s),
                    100.0 * r.share_of_peak
                )
            } else {
                format!(
                    "needs {:.1} % of the {} threads' measured FP32 peak at {:.0} flop/step; the kernel reaches {:.1} %",
                    100.0 * share,
                    r.threads,
                    r.flops_per_actuator_step,
                    100.0 * r.share_of_peak
                )
            };
            out.push(TargetCheck {
                target: format!(
                    "cpu: {} SMC actuator-steps/s on {} threads",
                    sci(required),
                    r.threads
                ),
                controller: r.controller.clone(),
                required_actuator_steps_per_s: required,
                measured_actuator_steps_per_s: r.actuator_steps_per_s,
                met,
                required_share_of_peak: share,
                measured_share_of_peak: r.share_of_peak,
                reason,
            });
        }
        None => notices.push("the CPU target was not measured: no SMC controller timed on the CPU".into()),
    }
    for g in rows.iter().filter(|r| r.kind != "cpu") {
        if g.kind == "Cpu" {
            let Some(c) = cpu_row(&g.controller) else {
                notices.push(format!(
                    "the software-Vulkan target for {} was not measured: the CPU backend was not timed (`--profile all`)",
                    g.controller
                ));
                continue;
            };
            let required = SOFTWARE_VULKAN_TARGET_FRACTION * c.actuator_steps_per_s;
            let share = needs(required, g);
            let met = g.actuator_steps_per_s >= required;
            let peak_ratio = g.peak_flops_per_s / c.peak_flops_per_s;
            let reason = if met {
                "met".to_string()
            } else {
                format!(
                    "the adapter's own measured FP32 peak ({} flop/s) is {:.1} % of the CPU's on the same cores ({} flop/s); half the CPU's rate needs {:.1} % of the adapter's peak{}, and the kernel reaches {:.1} %",
                    sci(g.peak_flops_per_s),
                    100.0 * peak_ratio,
                    sci(c.peak_flops_per_s),
                    100.0 * share,
                    if share > 1.0 { " (out of reach)" } else { "" },
                    100.0 * g.share_of_peak
                )
            };
            out.push(TargetCheck {
                target: format!(
                    "software Vulkan: half the CPU's {} actuator-steps/s",
                    sci(c.actuator_steps_per_s)
                ),
                controller: g.controller.clone(),
                required_actuator_steps_per_s: required,
                measured_actuator_steps_per_s: g.actuator_steps_per_s,
                met,
                required_share_of_peak: share,
                measured_share_of_peak: g.share_of_peak,
                reason,
            });
        } else {
            let required = GPU_TARGET_SHARE * g.peak_flops_per_s / g.flops_per_actuator_step;
            let met = g.share_of_peak >= GPU_TARGET_SHARE;
            out.push(TargetCheck {
                target: format!(
                    "GPU: {:.0} % of the adapter's measured FP32 peak",
                    100.0 * GPU_TARGET_SHARE
                ),
                controller: g.controller.clone(),
                required_actuator_steps_per_s: required,
                measured_actuator_steps_per_s: g.actuator_steps_per_s,
                met,
                required_share_of_peak: GPU_TARGET_SHARE,
                measured_share_of_peak: g.share_of_peak,
                reason: if met {
                    "met".into()
                } else {
                    format!("the kernel reaches {:.1} % of the peak", 100.0 * g.share_of_peak)
                },
            });
        }
    }
    if !rows.iter().any(|r| r.kind != "cpu" && r.kind != "Cpu") {
        notices.push("the hardware-GPU target was not measured: no hardware GPU adapter was timed".into());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(kind: &str, threads: usize, controller: &str, rate: f64, flops: f64, peak: f64) -> Row {
        Row {
            backend: format!("{kind} backend"),
            kind: kind.into(),
            threads,
            controller: controller.into(),
            instances: 1,
            control_steps: 1,
            seconds: 1.0,
            actuator_steps_per_s: rate,
            flops_per_actuator_step: flops,
            achieved_flops_per_s: rate * flops,
            peak_flops_per_s: peak,
            share_of_peak: rate * flops / peak,
        }
    }

    /// Each target is judged against the row it names, with the share of peak its rate
    /// needs: the CPU's on the most threads timed, software Vulkan against half the
    /// CPU's rate for the same controller, a hardware GPU against its own peak.
    #[test]
    fn targets_are_met_exactly_when_the_rate_reaches_them_and_say_why_not() {
        let rows = vec![
            row("cpu", 1, "smc", 1e8, 1000.0, 1e11),
            row("cpu", 2, "smc", 2e8, 1000.0, 2e11),
            row("Cpu", 0, "smc", 1.5e8, 1000.0, 1e12),
            row("DiscreteGpu", 0, "smc", 1e9, 1000.0, 4e12),
        ];
        let mut notices = Vec::new();
        let t = check_targets(&rows, &mut notices);
        assert_eq!(t.len(), 3, "{t:?}");
        // 3e8 at 1000 flop is 3e11 flop/s, 1.5x the 2 threads' peak: out of reach
        assert!(!t[0].met && t[0].target.contains("2 threads"));
        assert!((t[0].required_share_of_peak - 1.5).abs() < 1e-12);
        assert!(t[0].reason.contains("out of reach"), "{}", t[0].reason);
        // half of the 2-thread CPU rate is 1e8: met at 1.5e8
        assert!(t[1].met && (t[1].required_actuator_steps_per_s - 1e8).abs() < 1.0);
        // 1e9 x 1000 / 4e12 = 25 % of peak, short of 30 %
        assert!(!t[2].met && (t[2].measured_share_of_peak - 0.25).abs() < 1e-12);
        assert!(notices.is_empty(), "{notices:?}");
        // a faster CPU meets its target; with no GPU row, the GPU targets are noticed
        let fast = vec![row("cpu", 2, "smc", 4e8, 100.0, 2e11)];
        let t = check_targets(&fast, &mut notices);
        assert!(t[0].met && t[0].reason == "met");
        assert!(notices.iter().any(|n| n.contains("hardware-GPU")), "{notices:?}");
    }
}
