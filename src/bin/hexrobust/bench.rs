//! `hexrobust bench`: throughput of each backend in actuator-steps per second — one
//! leg through one 1 kHz control period, everything included (sensor, controller,
//! plant substeps, metrics, forward kinematics at the frames).

use anyhow::Result;
use hexrobust::engine::gpu::Gpu;
use hexrobust::engine::{Backend, CpuBackend, GpuBackend, Population};
use hexrobust::study::Study;
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, serde::Serialize)]
pub struct Row {
    pub backend: String,
    pub controller: String,
    pub instances: usize,
    pub control_steps: usize,
    pub seconds: f64,
    pub actuator_steps_per_s: f64,
}

/// Times `backend` on batches of instances over `steps` control steps, doubling the
/// work until one measurement takes at least `seconds`.
fn time(
    backend: &mut dyn Backend,
    pop: &Population,
    steps: usize,
    seconds: f64,
    start: usize,
) -> Result<(usize, f64)> {
    let mut n = start.max(1);
    loop {
        let batch: Vec<_> = (0..n as u64).map(|i| pop.instance(i)).collect();
        let t = Instant::now();
        for chunk in batch.chunks(backend.batch_size()) {
            backend.run_batch(chunk)?;
        }
        let secs = t.elapsed().as_secs_f64();
        if secs >= seconds || n >= 1 << 24 {
            return Ok((n, secs));
        }
        let grow = (seconds / secs.max(1e-3) * 1.2).clamp(2.0, 16.0);
        let _ = steps;
        n = (n as f64 * grow) as usize;
    }
}

pub fn run(study: &Study, seconds: f64, cpu_only: bool, adapter: Option<&str>) -> Result<Vec<Row>> {
    let steps = 1000; // the first second of the paper's path: hold, then the sweep's start
    let sp = study.setpoints()?.truncated(steps);
    let pop = Population {
        nominal: study.nominal_instance(),
        spread: 0.1,
        seed: study.seed,
    };
    let mut rows = Vec::new();
    let mut record = |backend: &mut dyn Backend, name: &str, start: usize| -> Result<()> {
        let (n, secs) = time(backend, &pop, steps, seconds, start)?;
        rows.push(Row {
            backend: backend.describe(),
            controller: name.into(),
            instances: n,
            control_steps: sp.len(),
            seconds: secs,
            actuator_steps_per_s: n as f64 * sp.len() as f64 * 6.0 / secs,
        });
        Ok(())
    };
    let gpu = if cpu_only {
        None
    } else {
        match Gpu::acquire(adapter) {
            Ok(g) => Some(Arc::new(g)),
            Err(e) => {
                warn!("notice: no GPU to time: {e}");
                None
            }
        }
    };
    for c in &study.controllers {
        let run = study.run_spec(c);
        let kind = c.name.as_str();
        record(&mut CpuBackend::new(&run, &sp, 1), kind, 64)?;
        record(&mut CpuBackend::new(&run, &sp, 0), kind, 128)?;
        if let Some(g) = &gpu {
            let mut b = GpuBackend::new(g.clone(), &run, &sp, hexrobust::engine::GPU_BATCH)?;
            // warm-up: the first batch compiles the pipeline state and learns the chunk size
            b.run_batch(&(0..64).map(|i| pop.instance(i)).collect::<Vec<_>>())?;
            record(&mut b, kind, 4096)?;
        }
    }
    Ok(rows)
}

pub fn table(rows: &[Row]) -> String {
    let mut s = format!(
        "{:<58} {:<4} {:>10} {:>8} {:>16}\n",
        "backend", "ctrl", "instances", "seconds", "actuator-steps/s"
    );
    for r in rows {
        s += &format!(
            "{:<58} {:<4} {:>10} {:>8.2} {:>16.3e}\n",
            r.backend, r.controller, r.instances, r.seconds, r.actuator_steps_per_s
        );
    }
    s
}
