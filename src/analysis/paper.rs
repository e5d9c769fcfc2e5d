//! The paper's experiment: the study's nominal platform under each controller once,
//! with the full time series the figures need.
//!
//! On the CPU the metrics and the time series come from the `f64` reference kernel.
//! On a GPU the metrics come from the shader (`f32`) and the time series are replayed
//! on the CPU by the `f32` kernel the shader mirrors, so both are the same model.

use crate::analysis::calibration::{self, Calibration};
use crate::analysis::coupled::{self, CouplingGap};
use crate::analysis::montecarlo::McError;
use crate::engine::{self, Backend, BackendChoice, GpuBackend};
use crate::kernel::metrics::RunMetrics;
use crate::kernel::{self as kern, Record, Trace};
use crate::model::trajectory::Setpoints;
use crate::study::{NamedController, Study};

/// The engine a CPU run names: the reference kernel in `f64`
/// ([`crate::kernel::simulate`]), which also computes every figure's time series.
pub const CPU_ENGINE: &str = "cpu (f64)";

/// One controller's run of the study: what it measured and its time series.
#[derive(Clone, Debug)]
pub struct ControllerResult {
    /// The study's controller that ran: its name, law and gains.
    pub controller: NamedController,
    /// Its place in the study's list of controllers.
    pub index: usize,
    pub metrics: RunMetrics,
    pub trace: Trace,
}

/// The runs of every controller, where they ran, and what the run had to say (no GPU
/// found, a run that diverged).
pub struct PaperRuns {
    pub results: Vec<ControllerResult>,
    pub engine: String,
    pub notices: Vec<String>,
    /// The comparison with the paper's figures and facts, when the study has a
    /// `[paper]` section and a PI and an SMC controller.
    pub calibration: Option<Calibration>,
    /// How far the decoupled kernel is from the coupled rigid-body reference on this
    /// path and nominal platform (`None` when the coupled run stopped: a notice says
    /// why).
    pub coupling: Option<CouplingGap>,
}

/// Runs every controller over `setpoints` on the backend `choice` asks for.
pub fn run(
    study: &Study,
    setpoints: &Setpoints,
    choice: BackendChoice,
    adapter: Option<&str>,
) -> Result<PaperRuns, McError> {
    let mut notices = Vec::new();
    let gpu = match choice {
        BackendChoice::Cpu => None,
        BackendChoice::Gpu => Some(engine::shared_gpu(adapter)?),
        BackendChoice::Auto => match engine::auto_gpu(adapter) {
            Ok(g) => Some(g),
            Err(notice) => {
                notices.push(notice);
                None
            }
        },
    };
    let mut results = Vec::new();
    let mut engine = CPU_ENGINE.to_string();
    for (index, controller) in study.controllers.iter().enumerate() {
        let scenario = study.scenario(controller);
        let (metrics, trace) = match &gpu {
            None => kern::simulate::<f64>(&scenario, setpoints, Record::Every),
            Some(g) => {
                let mut b = GpuBackend::new(g.clone(), &scenario.run, setpoints, 1)?;
                engine = format!("{} (f32); figures replayed on the CPU in f32", b.describe());
                let metrics = b.run_batch(std::slice::from_ref(&scenario.instance))?.remove(0);
                (
                    metrics,
                    kern::simulate::<f32>(&scenario, setpoints, Record::Every).1,
                )
            }
        };
        if metrics.diverged {
            notices.push(format!(
                "warning: the {} run diverged at t = {:.3} s; its metrics cover the steps before",
                controller.label(),
                metrics.duration_s
            ));
        }
        results.push(ControllerResult {
            controller: controller.clone(),
            index,
            metrics,
            trace,
        });
    }
    let of = |law| {
        let c = study.paper_controller(law)?;
        results.iter().find(|r| r.controller.name == c.name)
    };
    let calibration = match (
        of(crate::model::controller::Law::Pi),
        of(crate::model::controller::Law::Smc),
    ) {
        (Some(pi), Some(smc)) => {
            calibration::check(study, (&pi.metrics, &pi.trace), (&smc.metrics, &smc.trace))
                .map_err(|e| McError::Study(e.to_string()))?
        }
        _ => None,
    };
    let coupling = match coupled::coupling_gap(study, setpoints, coupled::REFERENCE_SUBSTEPS) {
        Ok(g) => Some(g),
        Err(e) => {
            notices.push(format!(
                "warning: no comparison with the coupled rigid-body reference: {e}"
            ));
            None
        }
    };
    Ok(PaperRuns {
        results,
        engine,
        notices,
        calibration,
        coupling,
    })
}
