//! `hexrobust bench`: the arguments into [`hexrobust::analysis::bench::run`], and its
//! report as tables.

use hexrobust::analysis::bench::{Backends, Report};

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

impl From<Profile> for Backends {
    fn from(p: Profile) -> Backends {
        match p {
            Profile::All => Backends::All,
            Profile::Cpu => Backends::Cpu,
            Profile::Gpu => Backends::Gpu,
        }
    }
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
    s += "\nwhere an actuator-step's flops go (counted on the f32 kernel):\n";
    for p in &report.profiles {
        let parts: Vec<String> = p
            .by_phase
            .iter()
            .map(|f| format!("{} {:.0}", f.phase, f.flops_per_actuator_step))
            .collect();
        s += &format!(
            "  {:<4} {:>5.0} flop/step = {}; stick-slip events in {:.1} % of the substeps with friction\n",
            p.controller,
            p.flops_per_actuator_step,
            parts.join(" + "),
            100.0 * p.event_substep_fraction
        );
    }
    if !report.targets.is_empty() {
        s += "\ntargets:\n";
        for t in &report.targets {
            s += &format!(
                "  {:<4} {}: {} (measured {:.2e} of {:.2e} actuator-steps/s){}\n",
                t.controller,
                t.target,
                if t.met { "MET" } else { "not met" },
                t.measured_actuator_steps_per_s,
                t.required_actuator_steps_per_s,
                if t.met {
                    String::new()
                } else {
                    format!(": {}", t.reason)
                }
            );
        }
    }
    if let Some([a, b, c]) = report.load_average {
        s += &format!("load average at the start: {a:.2} {b:.2} {c:.2}\n");
    }
    s
}
