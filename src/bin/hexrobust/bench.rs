//! `hexrobust bench`: throughput of each backend in actuator-steps per second — one
//! leg through one 1 kHz control period, everything included (sensor, controller,
//! plant substeps, metrics, forward kinematics at the frames) — and what that is in
//! flop/s against the backend's FP32 peak, measured on the same cores or adapter.

use anyhow::Result;
use hexrobust::engine::gpu::{peak, Gpu};
use hexrobust::engine::{Backend, CpuBackend, GpuBackend, Population};
use hexrobust::kernel::flops;
use hexrobust::study::Study;
use std::sync::Arc;
use std::time::Instant;

/// Which backends `bench` times.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Profile {
    /// The CPU backend on one thread and on every core, and the GPU if there is one.
    All,
    /// The CPU backend only.
    Cpu,
    /// The GPU only, on a workload sized to finish in well under three minutes on any
    /// adapter (lavapipe included); an error without an adapter.
    Gpu,
}

#[derive(Debug, serde::Serialize)]
pub struct Row {
    pub backend: String,
    pub controller: String,
    pub instances: usize,
    pub control_steps: usize,
    pub seconds: f64,
    pub actuator_steps_per_s: f64,
    /// The f32 kernel's floating-point operations per actuator-step, counted
    /// (`hexrobust::kernel::flops`).
    pub flops_per_actuator_step: f64,
    /// `actuator_steps_per_s × flops_per_actuator_step`.
    pub achieved_flops_per_s: f64,
    /// The backend's FP32 peak, measured by an FMA loop on the same threads or adapter.
    pub peak_flops_per_s: f64,
    /// `achieved_flops_per_s / peak_flops_per_s`.
    pub share_of_peak: f64,
}

#[derive(Debug, serde::Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    /// The adapter's FP32 peak, by the `fma` loop and by the multiply-add loop.
    pub gpu_peak: Option<peak::Peak>,
    /// The 1-, 5- and 15-minute load averages when the bench started (Linux), since
    /// other work on the same cores slows every row.
    pub load_average: Option<[f64; 3]>,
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
) -> Result<(usize, f64)> {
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

pub fn run(study: &Study, seconds: f64, profile: Profile, adapter: Option<&str>) -> Result<Report> {
    let load_average = load_average();
    let steps = 1000; // the first second of the paper's path: hold, then the sweep's start
    let sp = study.setpoints()?.truncated(steps);
    let pop = Population {
        nominal: study.nominal_instance(),
        spread: 0.1,
        seed: study.seed,
    };
    let gpu = match profile {
        Profile::Cpu => None,
        Profile::Gpu => Some(Arc::new(Gpu::acquire(adapter)?)),
        Profile::All => match Gpu::acquire(adapter) {
            Ok(g) => Some(Arc::new(g)),
            Err(e) => {
                warn!("notice: no GPU to time: {e}");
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
    for c in &study.controllers {
        let run = study.run_spec(c);
        let kind = c.name.as_str();
        // the flops of this controller's actuator-step, on a few of the bench's instances
        let counted: Vec<_> = (0..4).map(|i| pop.instance(i)).collect();
        let fl = flops::count_flops(&run, &counted, &sp).flops_per_actuator_step;
        let mut record = |backend: &mut dyn Backend, start: usize, max: usize, peak: f64| -> Result<()> {
            let (n, secs) = time(backend, &pop, seconds, start, max)?;
            let rate = n as f64 * sp.len() as f64 * 6.0 / secs;
            rows.push(Row {
                backend: backend.describe(),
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
        if profile != Profile::Gpu {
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
                record(&mut b, start, 1 << 24, peak)?;
            }
        }
        if let (Some(g), Some(peak)) = (&gpu, gpu_peak.as_ref().map(|p| p.flops_per_s)) {
            let mut b = GpuBackend::new(g.clone(), &run, &sp, hexrobust::engine::GPU_BATCH)?;
            // warm-up: the first batch compiles the pipeline state and learns the chunk size
            b.run_batch(&(0..64).map(|i| pop.instance(i)).collect::<Vec<_>>())?;
            // the GPU profile starts small, so that a software adapter's first
            // measurement (256 instances, 1.5e6 actuator-steps: about a second on
            // lavapipe) stays short; a faster adapter grows the batch from there
            let start = if profile == Profile::Gpu { 256 } else { 4096 };
            record(&mut b, start, 1 << 24, peak)?;
        }
    }
    Ok(Report {
        rows,
        gpu_peak,
        load_average,
    })
}

pub fn table(report: &Report) -> String {
    let mut s = format!(
        "{:<58} {:<4} {:>10} {:>8} {:>16} {:>10} {:>12} {:>12} {:>8}\n",
        "backend",
        "ctrl",
        "instances",
        "seconds",
        "actuator-steps/s",
        "flop/step",
        "flop/s",
        "peak flop/s",
        "of peak"
    );
    for r in &report.rows {
        s += &format!(
            "{:<58} {:<4} {:>10} {:>8.2} {:>16.3e} {:>10.0} {:>12.3e} {:>12.3e} {:>7.2}%\n",
            r.backend,
            r.controller,
            r.instances,
            r.seconds,
            r.actuator_steps_per_s,
            r.flops_per_actuator_step,
            r.achieved_flops_per_s,
            r.peak_flops_per_s,
            100.0 * r.share_of_peak
        );
    }
    if let Some(p) = &report.gpu_peak {
        s += &format!(
            "adapter FP32 peak: fma loop {:.3e} flop/s, multiply-add loop {:.3e} flop/s\n",
            p.fma_flops_per_s, p.mul_add_flops_per_s
        );
    }
    if let Some([a, b, c]) = report.load_average {
        s += &format!("load average at the start: {a:.2} {b:.2} {c:.2}\n");
    }
    s
}
