//! `run STUDY --instances N` on a study without `[montecarlo]`: N copies of the
//! study's nominal platform under each of its controllers, differing by their sensor-noise
//! draws and, with a spread, by every plant parameter scaled by a factor uniform in
//! [1 − spread, 1 + spread]. Statistics are folded batch by batch, so memory stays flat
//! in N; this is the mode the scale and throughput figures are measured in.

use crate::analysis::montecarlo::McError;
use crate::analysis::Progress;
use crate::engine::{self, Aggregate, Backend, BackendChoice, CpuBackend, Population, Selector};
use crate::model::trajectory::Setpoints;
use crate::study::{NamedController, Study};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// One controller's share of the run.
#[derive(Clone, Debug, Serialize, schemars::JsonSchema)]
pub struct ControllerRun {
    pub aggregate: Aggregate,
    /// The backend of each stretch of batches, e.g. a GPU then the CPU after a fault.
    pub backends: Vec<String>,
    pub notices: Vec<String>,
    pub seconds: f64,
    pub actuator_steps_per_s: f64,
}

/// `summary.json` of the run.
#[derive(Clone, Debug, Serialize, schemars::JsonSchema)]
pub struct PopulationSummary {
    pub study: String,
    pub source: PathBuf,
    pub instances: u64,
    pub spread: f64,
    pub control_steps: usize,
    /// By controller name (the study's names, e.g. `pi`, `smc`).
    pub controllers: BTreeMap<String, ControllerRun>,
    /// The process's peak resident memory, where the OS reports it.
    pub peak_resident_mib: Option<f64>,
}

/// Runs `n` instances under each controller on the backend `choice` gives (one GPU
/// device for all; under `Auto` a GPU fault moves the remaining batches to the CPU).
/// `on_controller` sees each controller's result as it finishes; notices (no GPU, a
/// fall-back) are in [`ControllerRun::notices`] and in the returned list. `progress`
/// counts each controller's instances as its batches finish (`"PI: instances"`).
#[allow(clippy::too_many_arguments)]
pub fn run(
    study: &Study,
    setpoints: &Setpoints,
    n: u64,
    spread: f64,
    choice: BackendChoice,
    adapter: Option<&str>,
    mut on_controller: impl FnMut(&NamedController, &ControllerRun),
    mut progress: impl FnMut(Progress),
) -> Result<(PopulationSummary, Vec<String>), McError> {
    let population = Population {
        nominal: study.nominal_instance(),
        spread,
        seed: study.seed,
    };
    let mut selector = Selector::new(choice, adapter);
    let mut notices = Vec::new();
    let mut controllers = BTreeMap::new();
    for controller in &study.controllers {
        let run = study.run_spec(controller);
        let (backend, notice) = selector.backend(&run, setpoints)?;
        notices.extend(notice);
        let fallback = || Box::new(CpuBackend::new(&run, setpoints, 0)) as Box<dyn Backend>;
        let fb: Option<&dyn Fn() -> Box<dyn Backend>> = (choice == BackendChoice::Auto).then_some(&fallback);
        let started = Instant::now();
        let label = controller.label();
        let r = engine::run_many(backend, fb, &population, n, |done| {
            progress(Progress::new(format!("{label}: instances"), done, n))
        })?;
        let seconds = started.elapsed().as_secs_f64();
        notices.extend(r.notices.iter().cloned());
        let result = ControllerRun {
            actuator_steps_per_s: n as f64 * setpoints.len() as f64 * 6.0 / seconds,
            aggregate: r.aggregate,
            backends: r.backends,
            notices: r.notices,
            seconds,
        };
        on_controller(controller, &result);
        controllers.insert(controller.name.clone(), result);
    }
    Ok((
        PopulationSummary {
            study: study.name.clone(),
            source: study.source.clone(),
            instances: n,
            spread,
            control_steps: setpoints.len(),
            controllers,
            peak_resident_mib: peak_resident_mib(),
        },
        notices,
    ))
}

/// The process's peak resident set (VmHWM) in MiB, where the OS reports it (Linux).
pub fn peak_resident_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}
