//! The `hexrobust` command line: a thin layer over the library.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use hexrobust::engine::BackendChoice;
use hexrobust::model::controller::Law;

/// A line on standard output. A closed pipe (`hexrobust … | head -1`) stops the
/// printing, not the work: the report is still written and the exit code is 0. Any
/// other failed write (a full disk, `> /dev/full`) also stops the printing, and the
/// command then ends with "cannot write to standard output" and exit code 1 (see
/// [`stdout_failure`]).
macro_rules! say {
    ($($arg:tt)*) => {{
        crate::say_line(format_args!($($arg)*));
    }};
}

/// A line on standard error, with the same tolerance of a closed pipe as [`say!`].
macro_rules! warn {
    ($($arg:tt)*) => {{
        crate::warn_line(&format!($($arg)*));
    }};
}

mod bench;
mod calibrate_cli;
mod mc_cli;
mod progress;
mod search_cli;
mod sensitivity_cli;
use hexrobust::kernel::{self, Record};
use hexrobust::model::kinematics::{self, FkOptions};
use hexrobust::report::writer::OutputFile;
use hexrobust::report::{self, ExistingFiles, ReportDir};
use hexrobust::study::{NamedController, Study};
use std::path::{Path, PathBuf};

/// The nominal study, built in so that `ik` and `fk` work from any directory.
const PAPER_STUDY: &str = include_str!("../../../studies/paper.toml");

#[derive(Parser)]
#[command(
    name = "hexrobust",
    version,
    about = "Robustness studies of PI and sliding-mode leg control for a Stewart platform"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// The memory a command may hold, e.g. `2GiB`, `512MiB`, `1.5GB` [default: the
    /// memory the machine has available]. Every count (instances, population,
    /// samples, resamples) is checked against it before any work, and one that does
    /// not fit is refused with the largest that does.
    #[arg(long, global = true, value_name = "SIZE", value_parser = parse_memory)]
    memory: Option<u64>,
}

/// `--memory SIZE`.
fn parse_memory(text: &str) -> Result<u64, String> {
    hexrobust::study::budget::parse_size(text)
}

#[derive(Subcommand)]
enum Command {
    /// Run a study under PI and SMC and write its report.
    Run {
        /// Study file (TOML).
        study: PathBuf,
        /// Report directory [default: reports/<study name>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the report into an --out that holds files hexrobust did not write,
        /// keeping them (without it such a directory is refused).
        #[arg(long)]
        keep_other_files: bool,
        /// Override a study value before validation, e.g. `--set controllers.smc.eta=0.5`
        /// (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Where to compute: `auto` takes a hardware GPU when one exists and otherwise
        /// the CPU, with a one-line notice (a software adapter such as lavapipe only
        /// with `gpu`); `gpu` the GPU only; `cpu` the CPU only.
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
        /// Use the first adapter whose name contains this (see `hexrobust devices`).
        #[arg(long)]
        adapter: Option<String>,
        /// Simulate this many instances and report their statistics instead of the
        /// paper report (instance i differs by its sensor-noise draws and, with
        /// --spread, by its plant parameters).
        #[arg(long, allow_negative_numbers = true, value_parser = parse_count)]
        instances: Option<u64>,
        /// With --instances: scale every plant parameter of each instance by a factor
        /// uniform in [1 - SPREAD, 1 + SPREAD] (e.g. 0.2).
        #[arg(long, allow_negative_numbers = true)]
        spread: Option<f64>,
        /// Cut the trajectory to its first SECONDS (for scale tests and benchmarks).
        #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
        duration_s: Option<f64>,
        /// With a [montecarlo] study: override its seed.
        #[arg(long, allow_negative_numbers = true, value_parser = parse_seed)]
        seed: Option<u32>,
        /// With a [montecarlo] study: run shard K of N (K from 0) and write partial
        /// results for `hexrobust merge`.
        #[arg(long, value_name = "K/N", allow_hyphen_values = true)]
        shard: Option<String>,
    },
    /// Combine the partial results of `run --shard K/N` into the report an unsharded
    /// run writes.
    Merge {
        /// The shard directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Report directory [default: reports/<study name>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write into an --out that holds files hexrobust did not write (the shards'
        /// parent, say), keeping them.
        #[arg(long)]
        keep_other_files: bool,
    },
    /// The a-priori bound on the SMC's switching gain η over the study's uncertainty
    /// box: continuous time, and with the sensor's and the sampling's terms.
    Bound {
        study: PathBuf,
        /// Override a study value before validation (repeatable), as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Margin ε of the reaching condition (N) [default: the study's
        /// `switching_gain.epsilon_n`, else 0.5].
        #[arg(long, allow_negative_numbers = true)]
        epsilon_n: Option<f64>,
        /// The SMC controller whose switching gain is bounded [default: the study's
        /// only controller of law smc].
        #[arg(long)]
        controller: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Search the uncertainty box for the platform that fails a spec by the most
    /// (differential evolution; one engine batch per generation), per controller, and
    /// write its report.
    Worst {
        study: PathBuf,
        #[command(flatten)]
        args: search_cli::WorstArgs,
    },
    /// Estimate a failure probability too small for plain sampling, by subset
    /// simulation, and write its report.
    Rare {
        study: PathBuf,
        #[command(flatten)]
        args: search_cli::RareArgs,
    },
    /// Variance-based global sensitivity: Sobol' indices (first order and total, with
    /// bootstrap intervals) of every headline metric and failure indicator of a
    /// [montecarlo] study, by the Saltelli design; or of the outputs in a design file.
    Sensitivity {
        /// Study file with [montecarlo] and [uncertainty] tables (or give --design).
        #[arg(required_unless_present = "design", conflicts_with = "design")]
        study: Option<PathBuf>,
        /// Estimate the indices of a design and its outputs given as CSV (the layout:
        /// docs/guide.md, "Sensitivity"), e.g. from SALib, instead of running a study.
        #[arg(long, value_name = "FILE.csv")]
        design: Option<PathBuf>,
        /// N, the base rows of the design (a power of two): N (k + 2) parameter points
        /// for k factors.
        #[arg(long, default_value_t = hexrobust::analysis::sobol::DEFAULT_BASE_SAMPLES, value_parser = sensitivity_cli::parse_base_samples)]
        base_samples: u64,
        /// One factor per sampled column (each leg's value its own factor) instead of
        /// one per parameter with its six legs grouped.
        #[arg(long)]
        per_leg: bool,
        /// The seed of the scrambled design and the bootstrap [default: the study's
        /// montecarlo seed; 0 for a design file].
        #[arg(long, value_parser = parse_seed)]
        seed: Option<u32>,
        /// Bootstrap resamples of the base rows for the 95 % intervals (10 to 1,000,000,
        /// and what the memory budget holds, see --memory).
        #[arg(long, default_value_t = hexrobust::analysis::sobol::DEFAULT_RESAMPLES)]
        bootstrap: usize,
        /// Report directory [default: reports/<study name>-sensitivity].
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        keep_other_files: bool,
        /// Override a study value before validation (repeatable), as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        #[arg(long, value_enum, default_value = "auto")]
        backend: BackendChoice,
        #[arg(long)]
        adapter: Option<String>,
        /// Cut the trajectory to its first SECONDS.
        #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
        duration_s: Option<f64>,
        /// Print summary.json on standard output instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Fit the study's free parameters to the paper's ten targets within their
    /// physical ranges, once per model structure (Nelder–Mead with restarts), and
    /// write the report: each structure's best point, the targets met together and
    /// their sensitivities.
    Calibrate {
        study: PathBuf,
        /// The model structures to fit, separated by commas [default: the study's
        /// `calibration.structures`, else all: base, initial, pwm, electrical,
        /// backlash, pi_form, coupled, all].
        #[arg(long, value_name = "NAMES")]
        structures: Option<String>,
        /// Objective evaluations per structure and restart [default: the study's
        /// `calibration.evaluations`, else 120].
        #[arg(long, value_name = "N", allow_negative_numbers = true, value_parser = parse_whole)]
        evaluations: Option<u64>,
        /// Restarts per structure: base's first from the study's values, every other
        /// structure's first from base's best point, each later one round the best
        /// point so far [default: `calibration.restarts`, else 3].
        #[arg(long, value_name = "R", allow_negative_numbers = true, value_parser = parse_whole)]
        restarts: Option<u64>,
        /// The seed of the restarts' quasi-random offsets [default: `calibration.seed`, else the
        /// study's simulation seed].
        #[arg(long, allow_negative_numbers = true, value_parser = parse_seed)]
        seed: Option<u32>,
        /// Report directory [default: reports/<study name>-calibrate].
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        keep_other_files: bool,
        /// Write the study with the best structure's best point applied to this new
        /// file (an existing path is refused).
        #[arg(long, value_name = "FILE")]
        write_study: Option<PathBuf>,
        /// Override a study value before validation (repeatable), as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Classical stability margins of each controller's linearised leg loop on the
    /// nominal actuator: gain, phase, delay and disk margins, or that the loop is
    /// unstable.
    Margins {
        study: PathBuf,
        /// Override a study value before validation (repeatable), as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// List the GPU adapters wgpu can see.
    Devices {
        #[arg(long)]
        json: bool,
    },
    /// Throughput of each backend in actuator-steps per second.
    Bench {
        /// Study whose model and path are timed [default: the built-in studies/paper.toml].
        #[arg(long)]
        study: Option<PathBuf>,
        /// Seconds of work per measurement (each backend is timed on a workload that
        /// takes at least this long).
        #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
        seconds: f64,
        /// Skip the GPU (the same as `--profile cpu`).
        #[arg(long)]
        cpu_only: bool,
        /// Which backends to time: `all`, `cpu`, or `gpu` (the GPU alone, its kernel's
        /// flop/s against the adapter's FP32 peak measured by an FMA-loop shader).
        #[arg(long, value_enum, default_value_t = bench::Profile::All)]
        profile: bench::Profile,
        #[arg(long)]
        adapter: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Write a commented study template to start a platform of your own from (every
    /// section and key with its unit; the optional ones commented out). Never
    /// overwrites a file.
    Init {
        /// The study file to write.
        #[arg(default_value = "study.toml")]
        path: PathBuf,
    },
    /// Check a study file and its trajectory without running it.
    Validate {
        study: PathBuf,
        /// Override a study value before validation (repeatable), as for `run`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Write one run's full 1 kHz time series as CSV: the nominal platform, or with
    /// --instance any instance of a Monte Carlo study replayed as its batch ran it.
    Trace {
        study: PathBuf,
        /// The study's controller to run, by name (`pi`, `smc`, …); with --point in a
        /// gain study, the point's own (may be left out).
        #[arg(long)]
        controller: Option<String>,
        /// Output CSV file (replaced if it holds an earlier trace; any other file is
        /// refused).
        #[arg(long)]
        out: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Replay instance K of the study's Monte Carlo run (the `instance` column of
        /// its instances.csv): the same sampled platform and noise stream, on the CPU
        /// in f32 as the CPU backend runs it; prints its metrics.
        #[arg(long, value_name = "K", allow_negative_numbers = true, value_parser = parse_index)]
        instance: Option<u64>,
        /// With --instance: the point of a sweep (point-NNN) or gain study (the `point`
        /// column of its instances.csv).
        #[arg(long, value_name = "P", allow_negative_numbers = true, value_parser = parse_index)]
        point: Option<u64>,
        /// With --instance: the run's --instances, if it gave one (the samplers are
        /// built for the instance count).
        #[arg(long, allow_negative_numbers = true, value_parser = parse_count)]
        instances: Option<u64>,
        /// With --instance: the run's --seed, if it gave one.
        #[arg(long, allow_negative_numbers = true, value_parser = parse_seed)]
        seed: Option<u32>,
        /// The run's --duration-s, if it gave one: the path cut to its first SECONDS.
        #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
        duration_s: Option<f64>,
    },
    /// Inverse kinematics: leg lengths (mm) for a pose.
    Ik {
        /// x,y,z in mm and alpha,beta,gamma in degrees (R = Rz(alpha) Ry(beta) Rx(gamma)).
        #[arg(long, value_name = "x,y,z,alpha,beta,gamma", allow_hyphen_values = true)]
        pose: String,
        /// Take the geometry from this study [default: the built-in studies/paper.toml].
        #[arg(long)]
        study: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Forward kinematics: the pose for six leg lengths (mm), by Newton–Raphson.
    Fk {
        #[arg(long, value_name = "l1,l2,l3,l4,l5,l6", allow_hyphen_values = true)]
        lengths: String,
        #[arg(long)]
        study: Option<PathBuf>,
        /// Initial guess x,y,z (mm), alpha,beta,gamma (deg) [default: home pose].
        #[arg(long, allow_hyphen_values = true)]
        guess: Option<String>,
        #[arg(long)]
        json: bool,
    },
}

/// Exit codes: 0 success; 1 a failure while working (a file system or GPU error, a
/// run that could not finish); 2 the input was refused before any work (a flag, a study
/// file, an `--out` that cannot be used), as for clap's own usage errors; 3 the run
/// and its whole report finished, but a spec with `gate = true` was not shown within
/// its `max_probability` (the upper end of its 95 % Clopper–Pearson interval is above it).
const EXIT_FAILURE: i32 = 1;
const EXIT_BAD_INPUT: i32 = 2;
const EXIT_GATE: i32 = 3;

/// A gated failure spec that the run did not show within its allowed probability.
/// The report is written; exits with [`EXIT_GATE`].
#[derive(Debug)]
struct GateFailed(String);

impl std::fmt::Display for GateFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GateFailed {}

/// What the user gave cannot be used: the message names the flag, file or field and
/// the fix. Exits with [`EXIT_BAD_INPUT`].
#[derive(Debug)]
struct InputError(String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

pub(crate) fn usage(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(InputError(message.into()))
}

/// A destination refused before the work started is bad input, like a bad flag.
pub(crate) fn refusal(e: hexrobust::report::WriteError) -> anyhow::Error {
    usage(e.to_string())
}

/// The first failed write to standard output: `Some(None)` for a closed pipe, which
/// stays quiet, `Some(Some(e))` for any other error, which the exit reports.
static STDOUT_FAILED: std::sync::Mutex<Option<Option<std::io::Error>>> = std::sync::Mutex::new(None);

/// Records a failed write to standard output (the first one only).
fn stdout_failed(e: std::io::Error) {
    let mut failed = STDOUT_FAILED.lock().unwrap_or_else(|p| p.into_inner());
    if failed.is_none() {
        *failed = Some((e.kind() != std::io::ErrorKind::BrokenPipe).then_some(e));
    }
}

/// Writes one line to standard output, unless an earlier write failed.
pub(crate) fn say_line(args: std::fmt::Arguments<'_>) {
    use std::io::Write as _;
    if STDOUT_FAILED.lock().unwrap_or_else(|p| p.into_inner()).is_some() {
        return;
    }
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.write_all(b"\n")) {
        stdout_failed(e);
    }
}

/// Flushes standard output and returns the message for the first failed write other
/// than a closed pipe ("cannot write to standard output: No space left on device").
fn stdout_failure() -> Option<String> {
    use std::io::Write as _;
    if let Err(e) = std::io::stdout().flush() {
        stdout_failed(e);
    }
    let failed = STDOUT_FAILED.lock().unwrap_or_else(|p| p.into_inner());
    let e = failed.as_ref()?.as_ref()?;
    Some(format!("cannot write to standard output: {}", io_text(e)))
}

/// An I/O error's text without the trailing "(os error N)".
fn io_text(e: &std::io::Error) -> String {
    let t = e.to_string();
    match t.rfind(" (os error ") {
        Some(i) if t.ends_with(')') => t[..i].to_string(),
        _ => t,
    }
}

pub(crate) fn warn_line(line: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// The error and its causes, each once: a cause whose text the message already holds
/// (an I/O error quoted by the error that wraps it) is not repeated.
fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text += ": ";
            text += &c;
        }
    }
    text
}

fn exit_code(e: &anyhow::Error) -> i32 {
    if e.is::<GateFailed>() {
        return EXIT_GATE;
    }
    let bad_input = e.chain().any(|c| {
        c.is::<InputError>()
            || c.is::<hexrobust::study::StudyError>()
            || c.is::<hexrobust::study::budget::BudgetError>()
            || c.is::<hexrobust::study::input::InputError>()
            || matches!(
                c.downcast_ref::<hexrobust::analysis::montecarlo::McError>(),
                Some(hexrobust::analysis::montecarlo::McError::Study(_))
            )
    });
    if bad_input {
        EXIT_BAD_INPUT
    } else {
        EXIT_FAILURE
    }
}

fn main() {
    // First, before any thread exists: SIGINT/SIGTERM remove what the run has staged.
    if let Err(e) = report::writer::cleanup_on_signals() {
        warn!("notice: Ctrl-C will leave the staging directory for the next run to remove: {e}");
    }
    let runtime_dir = quiet_vulkan_loader();
    if let Some(d) = &runtime_dir {
        report::writer::remove_on_signal(d);
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // help and version go to standard output, usage errors to standard error
            if let Err(w) = e.print() {
                if !e.use_stderr() {
                    stdout_failed(w);
                }
            }
            let code = match stdout_failure() {
                Some(m) => {
                    warn!("error: {m}");
                    EXIT_FAILURE
                }
                None => e.exit_code(),
            };
            if let Some(d) = runtime_dir {
                let _ = std::fs::remove_dir(d);
            }
            std::process::exit(code);
        }
    };
    let code = match run(cli) {
        Ok(()) => 0,
        Err(e) if e.is::<GateFailed>() => {
            warn!("gate failed (the report is written):\n{e}");
            exit_code(&e)
        }
        Err(e) => {
            warn!("error: {}", error_text(&e));
            exit_code(&e)
        }
    };
    // a lost table or JSON is a failure, though the work (a report) is done
    let code = match stdout_failure() {
        Some(m) => {
            warn!("error: {m}");
            if code == 0 || code == EXIT_GATE {
                EXIT_FAILURE
            } else {
                code
            }
        }
        None => code,
    };
    if let Some(d) = runtime_dir {
        let _ = std::fs::remove_dir(d);
    }
    std::process::exit(code);
}

/// When `XDG_RUNTIME_DIR` is not set to an existing directory, the window-system code
/// under the Vulkan driver prints "XDG_RUNTIME_DIR is invalid or not set" on adapter
/// probes, although hexrobust opens no window. Give it a private directory of its own
/// so the noise does not bury the run's real notices. Runs first, before any other thread exists; returns the
/// directory it made, removed again at exit.
fn quiet_vulkan_loader() -> Option<PathBuf> {
    let usable = std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .is_some_and(|d| d.is_absolute() && d.is_dir());
    if usable {
        return None;
    }
    let dir = std::env::temp_dir().join(format!("hexrobust-runtime-{}", std::process::id()));
    #[cfg(unix)]
    let made = {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new().mode(0o700).create(&dir).is_ok()
    };
    #[cfg(not(unix))]
    let made = std::fs::create_dir(&dir).is_ok();
    if !made {
        return None;
    }
    // At the top of main, before any thread is started.
    std::env::set_var("XDG_RUNTIME_DIR", &dir);
    Some(dir)
}

/// `--instances`: a whole number of at least 1, within the 32-bit instance index.
fn parse_count(text: &str) -> Result<u64, String> {
    let fix = "give a whole number of instances from 1 to 4294967295";
    match text.trim().parse::<i128>() {
        Ok(n) if n >= 1 && n <= hexrobust::study::uncertainty::MAX_INSTANCES as i128 => Ok(n as u64),
        Ok(_) => Err(format!("out of range; {fix}")),
        Err(_) => Err(format!("not a whole number; {fix}")),
    }
}

/// `--evaluations`, `--restarts`: a whole number (the range is checked with the fix).
fn parse_whole(text: &str) -> Result<u64, String> {
    match text.trim().parse::<i128>() {
        Ok(n) if n < 1 => Err("give a whole number of at least 1".to_string()),
        Ok(n) => Ok(n.min(u64::MAX as i128) as u64),
        Err(_) => Err("not a whole number; give a whole number of at least 1".to_string()),
    }
}

/// `--instance`, `--point`: a whole number from 0.
fn parse_index(text: &str) -> Result<u64, String> {
    text.trim()
        .parse::<u64>()
        .map_err(|_| "give a whole number from 0 (the instance or point as its files number it)".to_string())
}

/// `--seed`: a 32-bit unsigned integer.
fn parse_seed(text: &str) -> Result<u32, String> {
    text.trim()
        .parse::<u32>()
        .map_err(|_| "give a whole number from 0 to 4294967295".to_string())
}

/// The study's controller a command names, or a refusal naming the ones it has.
fn pick_controller<'a>(
    s: &'a Study,
    file: &Path,
    name: Option<&str>,
    law: Option<Law>,
) -> Result<&'a NamedController> {
    s.pick(name, law)
        .map_err(|e| usage(format!("{}: --controller: {e}", file.display())))
}

/// The study's set-points, cut to their first `duration_s` seconds when given.
pub(crate) fn setpoints_for(
    study: &Study,
    duration_s: Option<f64>,
) -> Result<hexrobust::model::trajectory::Setpoints> {
    let sp = study.setpoints()?;
    let Some(d) = duration_s else {
        return Ok(sp);
    };
    let path_s = (sp.len() - 1) as f64 * study.dt_s;
    if !(d.is_finite() && d >= study.dt_s) {
        return Err(usage(format!(
            "--duration-s {d}: give a number of seconds of at least one control step ({} s)",
            study.dt_s
        )));
    }
    if d > path_s + 0.5 * study.dt_s {
        return Err(usage(format!(
            "--duration-s {d}: longer than the study's path ({path_s:.3} s); give at most that, or leave the flag out"
        )));
    }
    Ok(sp.truncated((d / study.dt_s).round() as usize + 1))
}

fn load_study(path: Option<&Path>) -> Result<Study> {
    Ok(match path {
        Some(p) => Study::load(p)?,
        None => Study::parse(PAPER_STUDY, Path::new("studies/paper.toml (built in)"))?,
    })
}

pub(crate) fn existing_files(keep: bool) -> ExistingFiles {
    if keep {
        ExistingFiles::Keep
    } else {
        ExistingFiles::Refuse
    }
}

fn parse_six(text: &str, what: &str) -> Result<[f64; 6]> {
    let vals: Vec<f64> = text
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .map_err(|_| usage(format!("{what}: `{}` is not a number", s.trim())))
        })
        .collect::<Result<_>>()?;
    if vals.len() != 6 {
        return Err(usage(format!(
            "{what}: expected 6 comma-separated numbers, got {}",
            vals.len()
        )));
    }
    if let Some(v) = vals.iter().find(|v| !v.is_finite()) {
        return Err(usage(format!("{what}: {v} is not a finite number")));
    }
    Ok([vals[0], vals[1], vals[2], vals[3], vals[4], vals[5]])
}

fn pose_si(p: [f64; 6]) -> [f64; 6] {
    [
        p[0] * 1e-3,
        p[1] * 1e-3,
        p[2] * 1e-3,
        p[3].to_radians(),
        p[4].to_radians(),
        p[5].to_radians(),
    ]
}

/// Prints the verdict's table and, when a gated spec failed, returns the error that
/// exits with [`EXIT_GATE`] (the report is already written).
pub(crate) fn verdict_and_gate(study: &Study, v: &hexrobust::analysis::verdict::Verdict) -> Result<()> {
    let label = |name: &str| {
        study
            .controller(name)
            .map_or_else(|| name.to_string(), |c| c.label())
    };
    say!("{}", v.table(&label).trim_end());
    if v.gate.passed {
        return Ok(());
    }
    Err(anyhow::Error::new(GateFailed(v.gate_message(&label))))
}

fn run(cli: Cli) -> Result<()> {
    hexrobust::study::budget::set_limit(cli.memory);
    match cli.command {
        Command::Run {
            study,
            out,
            keep_other_files,
            overrides,
            backend,
            adapter,
            instances,
            spread,
            duration_s,
            seed,
            shard,
        } => {
            let existing = existing_files(keep_other_files);
            let study = Study::load_with(&study, &overrides)?;
            if let Some(n) = &study.claims_note {
                warn!("notice: {n}");
            }
            for n in &study.notices {
                warn!("range notice: {n}");
            }
            if let Some(f) = spread {
                if !(f.is_finite() && (0.0..1.0).contains(&f)) {
                    return Err(usage(format!(
                        "--spread {f}: give a fraction in [0, 1), e.g. 0.2 for ±20 %"
                    )));
                }
                if study.montecarlo.is_some() {
                    return Err(usage(format!(
                        "--spread: {} is a Monte Carlo study, whose [uncertainty] tables give the spread; --spread applies to `--instances` runs of a study without [montecarlo]",
                        study.source.display()
                    )));
                }
                if instances.is_none() {
                    return Err(usage(
                        "--spread applies with --instances N; add it or leave --spread out",
                    ));
                }
            }
            let sp = setpoints_for(&study, duration_s)?;
            if study.montecarlo.is_some() {
                return mc_cli::run(
                    &study,
                    &sp,
                    instances,
                    seed,
                    shard.as_deref(),
                    backend,
                    adapter.as_deref(),
                    out,
                    existing,
                );
            }
            if seed.is_some() || shard.is_some() {
                return Err(usage(format!(
                    "--seed and --shard apply to studies with a [montecarlo] table; {} has none",
                    study.source.display()
                )));
            }
            if let Some(n) = instances {
                study
                    .check_workload(n)
                    .map_err(|e| usage(format!("--instances {n}: {e}")))?;
                let out =
                    out.unwrap_or_else(|| PathBuf::from("reports").join(format!("{}-instances", study.name)));
                let dir = mc_cli::prepare_out(&out, existing)?;
                return cli_many(
                    &study,
                    &sp,
                    n,
                    spread.unwrap_or(0.0),
                    backend,
                    adapter.as_deref(),
                    dir,
                );
            }
            let out = out.unwrap_or_else(|| PathBuf::from("reports").join(&study.name));
            let dir = mc_cli::prepare_out(&out, existing)?;
            let runs = hexrobust::analysis::paper::run(&study, &sp, backend, adapter.as_deref())?;
            for n in &runs.notices {
                warn!("{n}");
            }
            let (results, engine) = (runs.results, runs.engine);
            let files = report::write_paper_report_coupled(
                &dir,
                &study,
                &results,
                &engine,
                runs.calibration.as_ref(),
                runs.coupling.as_ref(),
            )?;
            let out = dir.out().to_path_buf();
            dir.commit()?;
            say!("{}", report::comparison_table(&study, &results));
            if let Some(c) = &runs.calibration {
                say!("{}", report::targets_table(c));
            }
            let verdict = hexrobust::analysis::verdict::of_paper(runs.calibration.as_ref());
            say!(
                "backend: {engine}. Report written to {} ({} files): {}",
                out.display(),
                files.len(),
                out.join("report.html").display()
            );
            verdict_and_gate(&study, &verdict)?;
        }
        Command::Merge {
            dirs,
            out,
            keep_other_files,
        } => mc_cli::merge(&dirs, out, existing_files(keep_other_files))?,
        Command::Worst { study, args } => search_cli::worst(&study, &args)?,
        Command::Rare { study, args } => search_cli::rare(&study, &args)?,
        Command::Bound {
            study,
            overrides,
            epsilon_n,
            controller,
            json,
        } => {
            let s = Study::load_with(&study, &overrides)?;
            let named = pick_controller(&s, &study, controller.as_deref(), Some(Law::Smc))?;
            if let Some(e) = epsilon_n {
                if !(e.is_finite() && e > 0.0) {
                    return Err(usage(format!(
                        "--epsilon-n {e}: give the reaching margin as a positive force in N, e.g. 0.5"
                    )));
                }
                if e >= s.actuator.f_max {
                    return Err(usage(format!(
                        "--epsilon-n {e}: not below the actuator's full force ({} N, actuator.force_max_n in {}), so no switching gain (a fraction of full duty) can give that margin; give a margin well below it, e.g. 0.5",
                        s.actuator.f_max,
                        study.display()
                    )));
                }
            }
            let a = hexrobust::analysis::gain_study::bound_of(&s, named, &s.setpoints()?, epsilon_n)?;
            let boxes = hexrobust::analysis::bound::study_boxes(&s)
                .map_err(|e| anyhow::anyhow!("{}: {e}", study.display()))?;
            let eta = match named.controller {
                hexrobust::model::controller::Controller::Smc(p) => p.eta,
                _ => unreachable!("the bound refuses any other law"),
            };
            let b = &a.continuous;
            let inadmissible = hexrobust::analysis::gain_study::inadmissible_line(&a);
            if json {
                say!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({
                        "status": if inadmissible.is_some() { "inadmissible" } else { "admissible" },
                        "status_line": inadmissible,
                        "bound": b, "analysis": a, "eta": eta,
                        "controller": named.name, "epsilon_n": a.epsilon_n, "boxes": boxes}))?
                );
            } else {
                if let Some(line) = &inadmissible {
                    say!("{line}");
                }
                say!(
                    "continuous time: eta_min = {:.4} (|p~|max = {:.3} N with friction {:.3} N{} and the reaching phase from |s(0)| = {:.2} mm/s; reached at t = {:.3} s on leg {}, {})",
                    b.eta_min,
                    b.p_tilde_max_n,
                    a.friction_n,
                    if a.coulomb_model_n > 0.0 {
                        format!(
                            " left by the law's Coulomb term of {} N ({:.3} N with the estimate's error; {:.3} N without the term)",
                            a.coulomb_model_n, a.friction_sampled_n, a.friction_uncompensated_n
                        )
                    } else {
                        String::new()
                    },
                    a.reaching.initial_s_m_s * 1e3,
                    b.step as f64 * s.dt_s,
                    b.leg + 1,
                    b.vertex
                );
                let t = a.terms;
                say!(
                    "sampled: eta_min = {:.4}, the study's eta = {} is {:.2} x it; the velocity estimate's error {:.2} mm/s (quantisation {:.2}, filter lag {:.2}, noise {:.2} counts at k = {:.2} sd) and the position's {:.3} mm in the law's cancellation; the bound holds with probability at least {} per run",
                    a.eta_min_sampled,
                    eta,
                    eta / a.eta_min_sampled,
                    t.velocity_error_m_s * 1e3,
                    t.velocity_quantisation_m_s * 1e3,
                    t.velocity_lag_m_s * 1e3,
                    t.noise_counts,
                    t.noise_k,
                    t.position_error_m * 1e3,
                    1.0 - t.noise_probability
                );
                say!(
                    "saturation: the law saturates above eta = {:.3} (largest equivalent duty {:.3})",
                    a.eta_saturation,
                    a.max_equivalent_duty
                );
                if let Some(why) = &a.admissible {
                    say!("{why}");
                }
                if let Some(c) = &a.certified {
                    say!(
                        "certified: eta_min <= {:.4} by interval branch and bound over the box, the state errors and every step ({} cells{}); best point found {:.4} (leg {}, t = {:.3} s); the vertex enumeration gives {:.4}",
                        c.upper,
                        c.cells,
                        if c.converged { "" } else { ", stopped before it converged" },
                        c.lower,
                        c.leg + 1,
                        c.step as f64 * s.dt_s,
                        c.sampled
                    );
                }
                say!("the sampled bound term by term at its worst point (N, and its share of eta_min):");
                for t in &a.sampled.terms {
                    say!("  {:<62} {:>9.3} N  {:>7.4}", t.term, t.force_n, t.eta);
                }
                if let Some(v) = a.void_noise_counts {
                    say!(
                        "the bound is void beyond {v:.3} counts of sensor noise{}",
                        if a.start.is_some() {
                            " (the start raised above every band again at each noise level)"
                        } else {
                            " (at this start)"
                        }
                    );
                }
            }
        }
        Command::Sensitivity {
            study,
            design,
            base_samples,
            per_leg,
            seed,
            bootstrap,
            out,
            keep_other_files,
            overrides,
            backend,
            adapter,
            duration_s,
            json,
        } => sensitivity_cli::run(sensitivity_cli::Args {
            study,
            design,
            base_samples,
            per_leg,
            seed,
            bootstrap,
            out,
            existing: existing_files(keep_other_files),
            overrides,
            backend,
            adapter,
            duration_s,
            json,
        })?,
        Command::Calibrate {
            study,
            structures,
            evaluations,
            restarts,
            seed,
            out,
            keep_other_files,
            write_study,
            overrides,
        } => calibrate_cli::run(calibrate_cli::Args {
            study,
            structures,
            evaluations,
            restarts,
            seed,
            out,
            existing: existing_files(keep_other_files),
            write_study,
            overrides,
        })?,
        Command::Margins {
            study,
            overrides,
            json,
        } => {
            let s = Study::load_with(&study, &overrides)?;
            let m = hexrobust::analysis::margins::nominal(&s);
            if json {
                say!("{}", serde_json::to_string_pretty(&m)?);
            } else {
                say!("{}", report::margins::nominal_table(&s, &m));
            }
        }
        Command::Devices { json } => {
            let list = hexrobust::engine::gpu::adapters();
            if json {
                say!("{}", serde_json::to_string_pretty(&list)?);
            } else if list.is_empty() {
                say!("no GPU adapters found (runs will use the CPU); on Debian, `apt-get install mesa-vulkan-drivers libvulkan1` gives a software one");
            } else {
                say!("{:<40} {:<8} {:<14} driver", "adapter", "backend", "type");
                for a in &list {
                    say!(
                        "{:<40} {:<8} {:<14} {}",
                        a.name,
                        a.backend,
                        a.device_type,
                        a.driver
                    );
                }
            }
        }
        Command::Bench {
            study,
            seconds,
            cpu_only,
            profile,
            adapter,
            json,
        } => {
            if !(seconds.is_finite() && seconds > 0.0 && seconds <= 600.0) {
                return Err(usage(format!(
                    "--seconds {seconds}: give the seconds of work per measurement, more than 0 and at most 600"
                )));
            }
            let s = load_study(study.as_deref())?;
            let profile = match (cpu_only, profile) {
                (false, p) => p,
                (true, bench::Profile::Gpu) => {
                    return Err(usage("--cpu-only with --profile gpu: give one of them"));
                }
                (true, _) => bench::Profile::Cpu,
            };
            let report = hexrobust::analysis::bench::run(&s, seconds, profile.into(), adapter.as_deref())?;
            for n in &report.notices {
                warn!("notice: {n}");
            }
            if json {
                say!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                say!("{}", bench::table(&report));
            }
        }
        Command::Init { path } => {
            let name = hexrobust::study::template::init(&path).map_err(|e| match e {
                hexrobust::study::template::InitError::Exists(_)
                | hexrobust::study::template::InitError::NoDirectory(_) => usage(e.to_string()),
                e => anyhow::Error::new(e),
            })?;
            say!(
                "{}: study template written (study \"{name}\"); edit its [geometry], [actuator] and [trajectory], then `hexrobust validate {}` and `hexrobust run {}`",
                path.display(),
                path.display(),
                path.display()
            );
        }
        Command::Validate { study, overrides } => {
            let s = Study::load_with(&study, &overrides)?;
            if let Some(n) = &s.claims_note {
                warn!("notice: {n}");
            }
            // the range notices once the study and its path are known to be valid, so
            // that a refusal's first line is its error
            let sp = s.setpoints()?;
            for n in &s.notices {
                warn!("range notice: {n}");
            }
            say!(
                "{}: valid; trajectory of {:.2} s ({} control steps) stays inside the stroke",
                study.display(),
                (sp.len() - 1) as f64 * s.dt_s,
                sp.len()
            );
        }
        Command::Trace {
            study,
            controller,
            out,
            overrides,
            instance,
            point,
            instances,
            seed,
            duration_s,
        } => {
            let s = Study::load_with(&study, &overrides)?;
            let sp = setpoints_for(&s, duration_s)?;
            let Some(k) = instance else {
                if point.is_some() || instances.is_some() || seed.is_some() {
                    return Err(usage(
                        "--point, --instances and --seed name an instance of a Monte Carlo run: give --instance K with them",
                    ));
                }
                let Some(controller) = controller else {
                    return Err(usage(format!(
                        "{}: --controller: name the controller to trace",
                        study.display()
                    )));
                };
                let file = OutputFile::prepare(&out, report::trace::SIGNATURE.as_bytes()).map_err(refusal)?;
                let named = pick_controller(&s, &study, Some(&controller), None)?;
                let (_, trace) = kernel::simulate::<f64>(&s.scenario(named), &sp, Record::Every);
                let surface = named.law.has_surface();
                report::trace::write_csv(&trace.steps, report::trace::Precision::F64, surface, file.path())
                    .with_context(|| format!("cannot write {}", out.display()))?;
                file.commit()?;
                say!("wrote {} rows to {}", trace.steps.len(), out.display());
                return Ok(());
            };
            use hexrobust::analysis::replay;
            let which = replay::Which {
                instance: k,
                point: point.map(|p| p as usize),
                controller: controller.as_deref(),
                instances,
                seed,
            };
            let located = replay::locate(&s, &sp, &which)?;
            let file = OutputFile::prepare(&out, report::trace::SIGNATURE.as_bytes()).map_err(refusal)?;
            let (metrics, trace) = replay::replay(&located, &sp, Record::Every);
            let surface = metrics.controller.has_surface();
            report::trace::write_csv(&trace.steps, report::trace::Precision::F32, surface, file.path())
                .with_context(|| format!("cannot write {}", out.display()))?;
            file.commit()?;
            say!(
                "instance {} of {}{} under {} (of {} instances), replayed on the CPU in f32 as the batch ran it: wrote {} rows to {}",
                k,
                s.name,
                located.point.map_or(String::new(), |p| format!(", point {p}")),
                located.controller,
                located.instances,
                trace.steps.len(),
                out.display()
            );
            use hexrobust::analysis::{columns, montecarlo};
            for (c, v) in located.columns.iter().zip(&located.values) {
                say!("sampled {c} = {}", columns::real(*v));
            }
            let values = montecarlo::metric_values(&metrics);
            let cells = montecarlo::metric_cells(metrics.controller, &values);
            for (m, v) in montecarlo::METRICS.iter().zip(&cells) {
                say!("metric {m} = {v}");
            }
            say!("diverged = {}", metrics.diverged);
        }
        Command::Ik { pose, study, json } => {
            let s = load_study(study.as_deref())?;
            let p = parse_six(&pose, "--pose")?;
            let joints = s.geometry.joints::<f64>();
            let l = kinematics::leg_lengths(&joints, &pose_si(p));
            let stroke = kinematics::inverse(&joints, &pose_si(p)).err();
            let l_mm = l.map(|v| v * 1e3);
            if json {
                let v = serde_json::json!({
                    "pose": {"x_mm": p[0], "y_mm": p[1], "z_mm": p[2], "alpha_deg": p[3], "beta_deg": p[4], "gamma_deg": p[5]},
                    "lengths_mm": l_mm,
                    "within_stroke": stroke.is_none(),
                    "stroke_mm": [s.geometry.stroke_min_m * 1e3, s.geometry.stroke_max_m * 1e3],
                });
                say!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                say!("pose: x {:.3} mm, y {:.3} mm, z {:.3} mm, alpha {:.3} deg, beta {:.3} deg, gamma {:.3} deg", p[0], p[1], p[2], p[3], p[4], p[5]);
                say!("{:<5} {:>12}", "leg", "length (mm)");
                for (i, v) in l_mm.iter().enumerate() {
                    say!("l{:<4} {:>12.4}", i + 1, v);
                }
            }
            if let Some(e) = stroke {
                return Err(usage(format!("the pose is unreachable: {e}")));
            }
        }
        Command::Fk {
            lengths,
            study,
            guess,
            json,
        } => {
            let s = load_study(study.as_deref())?;
            let l = parse_six(&lengths, "--lengths")?.map(|v| v * 1e-3);
            let joints = s.geometry.joints::<f64>();
            let g = match guess {
                Some(g) => pose_si(parse_six(&g, "--guess")?),
                None => [0.0, 0.0, s.geometry.home_height_m, 0.0, 0.0, 0.0],
            };
            let (pose, iterations) = kinematics::forward(&joints, &l, &g, FkOptions::for_precision::<f64>())
                .map_err(|e| usage(format!("--lengths: {e}")))?;
            let p = [
                pose[0] * 1e3,
                pose[1] * 1e3,
                pose[2] * 1e3,
                pose[3].to_degrees(),
                pose[4].to_degrees(),
                pose[5].to_degrees(),
            ];
            let residual = kinematics::leg_lengths(&joints, &pose)
                .iter()
                .zip(&l)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                * 1e3;
            if json {
                let v = serde_json::json!({
                    "pose": {"x_mm": p[0], "y_mm": p[1], "z_mm": p[2], "alpha_deg": p[3], "beta_deg": p[4], "gamma_deg": p[5]},
                    "iterations": iterations,
                    "max_length_residual_mm": residual,
                });
                say!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                say!("{:<6} {:>12}", "coord", "value");
                for (name, unit, v) in [
                    ("x", "mm", p[0]),
                    ("y", "mm", p[1]),
                    ("z", "mm", p[2]),
                    ("alpha", "deg", p[3]),
                    ("beta", "deg", p[4]),
                    ("gamma", "deg", p[5]),
                ] {
                    say!("{name:<6} {v:>12.6} {unit}");
                }
                say!("converged in {iterations} Newton–Raphson iterations; largest length residual {residual:.2e} mm");
            }
        }
    }
    Ok(())
}

/// `run --instances N`: both controllers over N instances, statistics in bounded memory.
fn cli_many(
    study: &Study,
    sp: &hexrobust::model::trajectory::Setpoints,
    n: u64,
    spread: f64,
    choice: BackendChoice,
    adapter: Option<&str>,
    dir: ReportDir,
) -> Result<()> {
    // decided once, so that the CPU notice prints once and first
    let choice = mc_cli::decide_backend(choice, adapter);
    say!(
        "{} instances over {:.3} s of the path ({} control steps), spread ±{:.0} %",
        n,
        (sp.len() - 1) as f64 * study.dt_s,
        sp.len(),
        spread * 100.0
    );
    let bar = std::cell::RefCell::new(progress::Bar::new(false));
    let (summary, _) = hexrobust::analysis::population::run(
        study,
        sp,
        n,
        spread,
        choice,
        adapter,
        |kind, r| {
            bar.borrow().suspend(|| {
                for notice in &r.notices {
                    warn!("{notice}");
                }
                let a = &r.aggregate;
                say!(
                    "{:<4} on {}: {:.2} s, {:.3e} actuator-steps/s; diverged {}, FK failures {}",
                    kind.label(),
                    r.backends.join(" then "),
                    r.seconds,
                    r.actuator_steps_per_s,
                    a.diverged,
                    a.fk_failures
                );
                say!("     {:<44} {:>12} {:>12} {:>12}", "metric", "mean", "min", "max");
                for (name, s) in [
                    (
                        "average accumulated absolute error (mm)",
                        &a.mean_abs_error_sum_mm,
                    ),
                    ("peak leg error (mm)", &a.peak_leg_error_mm),
                    ("average total power (W)", &a.mean_power_w),
                    ("focus yield (fraction)", &a.focus_yield),
                    ("max |z error| (mm)", &a.max_pose_error_z_mm),
                    (
                        "chattering: mean |Δd| per step",
                        &a.chattering_mean_abs_duty_change_per_step,
                    ),
                ] {
                    say!(
                        "     {:<44} {:>12.5} {:>12.5} {:>12.5}",
                        name,
                        s.mean,
                        s.min,
                        s.max
                    );
                }
            })
        },
        |p| bar.borrow_mut().show(&p),
    )?;
    drop(bar);
    if let Some(m) = summary.peak_resident_mib {
        say!("peak resident memory: {m:.1} MiB");
    }
    let path = dir.out().join("summary.json");
    let staged = dir.path().join("summary.json");
    std::fs::write(
        &staged,
        hexrobust::report::provenance::stamped_json(&summary, study)?,
    )
    .with_context(|| format!("cannot write {}", staged.display()))?;
    dir.commit()?;
    say!("summary written to {}", path.display());
    Ok(())
}
