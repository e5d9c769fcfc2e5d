//! Many instances through one study: the backends (CPU and GPU behind one trait),
//! batching, the streaming aggregate, and the fall-back from GPU to CPU.
//!
//! Instances are made batch by batch from `(study, seed, index)` and their metrics are
//! folded into an [`Aggregate`] as each batch finishes, so host memory is bounded by
//! one batch (its instances, raw sums and metrics: about 2 KiB per instance, times
//! [`Backend::batch_size`]) whatever the number of instances. Batches are processed
//! and folded in instance order, so the aggregate does not depend on the batch size,
//! the thread count or where a fall-back happened.

pub mod cpu_peak;
pub mod gpu;

use crate::engine::gpu::{Gpu, GpuEngine, GpuError};
use crate::kernel::metrics::RunMetrics;
use crate::kernel::{self, InstanceSpec, RunSpec};
use crate::model::trajectory::Setpoints;
use rayon::prelude::*;
use std::borrow::Borrow;
use std::sync::Arc;

/// Lanes per CPU block: 8 instances × 6 legs, stepped together.
pub const CPU_LANES: usize = 48;

/// Which backend a run asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// The GPU when an adapter exists, else the CPU with a one-line notice.
    Auto,
    Gpu,
    Cpu,
}

/// A failure of a backend.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Something that runs batches of instances of one run.
pub trait Backend {
    /// What the report and the bench call it.
    fn describe(&self) -> String;
    /// Instances per batch.
    fn batch_size(&self) -> usize;
    /// The metrics of each instance, in order.
    fn run_batch(&mut self, instances: &[InstanceSpec]) -> Result<Vec<RunMetrics>, EngineError>;
}

/// The CPU backend: blocks of [`CPU_LANES`] lanes in f32, on a rayon pool.
pub struct CpuBackend {
    run: RunSpec,
    sp: Setpoints,
    packed: Vec<f32>,
    pool: rayon::ThreadPool,
    /// Instances per batch (a multiple of the block size).
    pub batch: usize,
}

impl CpuBackend {
    /// `threads = 0` uses every core.
    pub fn new(run: &RunSpec, sp: &Setpoints, threads: usize) -> CpuBackend {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool");
        CpuBackend {
            run: run.clone(),
            sp: sp.clone(),
            packed: kernel::pack_setpoints::<f32>(sp),
            batch: (CPU_LANES / 6) * 64 * pool.current_num_threads(),
            pool,
        }
    }

    /// The threads this backend runs on.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// The FP32 peak of this backend's threads, measured ([`cpu_peak`]).
    pub fn fp32_peak_flops_per_s(&self) -> f64 {
        cpu_peak::measure_fp32_peak(&self.pool)
    }
}

impl Backend for CpuBackend {
    fn describe(&self) -> String {
        format!(
            "cpu (f32, {} threads, {} lanes per block)",
            self.pool.current_num_threads(),
            CPU_LANES
        )
    }
    fn batch_size(&self) -> usize {
        self.batch
    }
    fn run_batch(&mut self, instances: &[InstanceSpec]) -> Result<Vec<RunMetrics>, EngineError> {
        let (run, sp, packed) = (&self.run, &self.sp, &self.packed);
        Ok(self.pool.install(|| {
            instances
                .par_chunks(CPU_LANES / 6)
                .flat_map_iter(|chunk| kernel::run_instances::<f32, CPU_LANES>(run, chunk, sp, packed))
                .collect()
        }))
    }
}

/// The GPU backend.
pub struct GpuBackend {
    engine: GpuEngine,
    run: RunSpec,
    name: String,
}

impl GpuBackend {
    pub fn new(
        gpu: Arc<Gpu>,
        run: &RunSpec,
        sp: &Setpoints,
        capacity: usize,
    ) -> Result<GpuBackend, GpuError> {
        let name = format!(
            "gpu: {} ({}, {})",
            gpu.info.name, gpu.info.backend, gpu.info.device_type
        );
        Ok(GpuBackend {
            engine: GpuEngine::new(gpu, run, sp, capacity)?,
            run: run.clone(),
            name,
        })
    }
}

impl Backend for GpuBackend {
    fn describe(&self) -> String {
        self.name.clone()
    }
    fn batch_size(&self) -> usize {
        self.engine.capacity()
    }
    fn run_batch(&mut self, instances: &[InstanceSpec]) -> Result<Vec<RunMetrics>, EngineError> {
        let acc = self.engine.run_batch(instances, &self.run)?;
        Ok(acc.iter().map(|a| a.finish(&self.run)).collect())
    }
}

/// Instances per GPU batch unless the adapter's limits ask for fewer.
pub const GPU_BATCH: usize = 1 << 16;

/// Picks a backend. Under `Auto` a GPU that cannot be had becomes the CPU, and the
/// reason is returned as a notice for the user.
pub fn select(
    choice: BackendChoice,
    adapter: Option<&str>,
    run: &RunSpec,
    sp: &Setpoints,
) -> Result<(Box<dyn Backend>, Option<String>), GpuError> {
    Selector::new(choice, adapter).backend(run, sp)
}

/// Picks the backends of several runs of one study (the two controllers, the points
/// of a gain study) with one device: the GPU is acquired once and shared, and under
/// `Auto` the adapters are probed once (the CPU notice is returned the first time).
pub struct Selector<'a> {
    choice: BackendChoice,
    adapter: Option<&'a str>,
    gpu: Option<Arc<Gpu>>,
    /// `Auto` found no usable GPU.
    cpu_only: bool,
}

impl<'a> Selector<'a> {
    pub fn new(choice: BackendChoice, adapter: Option<&'a str>) -> Self {
        Selector {
            choice,
            adapter,
            gpu: None,
            cpu_only: false,
        }
    }

    /// The backend for `run`, with a notice when `Auto` chose the CPU.
    pub fn backend(
        &mut self,
        run: &RunSpec,
        sp: &Setpoints,
    ) -> Result<(Box<dyn Backend>, Option<String>), GpuError> {
        let cpu = || Box::new(CpuBackend::new(run, sp, 0)) as Box<dyn Backend>;
        match self.choice {
            BackendChoice::Cpu => Ok((cpu(), None)),
            BackendChoice::Gpu => {
                let gpu = match &self.gpu {
                    Some(g) => g.clone(),
                    None => self.gpu.insert(shared_gpu(self.adapter)?).clone(),
                };
                Ok((Box::new(GpuBackend::new(gpu, run, sp, GPU_BATCH)?), None))
            }
            BackendChoice::Auto if self.cpu_only => Ok((cpu(), None)),
            BackendChoice::Auto => {
                let gpu = match &self.gpu {
                    Some(g) => g.clone(),
                    None => match auto_gpu(self.adapter) {
                        Ok(g) => self.gpu.insert(g).clone(),
                        Err(notice) => {
                            self.cpu_only = true;
                            return Ok((cpu(), Some(notice)));
                        }
                    },
                };
                match GpuBackend::new(gpu, run, sp, GPU_BATCH) {
                    Ok(b) => Ok((Box::new(b), None)),
                    Err(e) => Ok((cpu(), Some(format!("notice: running on the CPU: {e}")))),
                }
            }
        }
    }
}

/// The GPU that `--backend auto` uses, or the one-line notice saying why it runs on
/// the CPU instead. A software adapter (device type `Cpu`, such as Mesa's lavapipe)
/// is not taken under `auto`: it runs the same kernel several times slower than the
/// CPU backend on the same cores. `--backend gpu` takes it.
pub fn auto_gpu(adapter: Option<&str>) -> Result<Arc<Gpu>, String> {
    match shared_gpu(adapter) {
        Err(e) => Err(format!("notice: running on the CPU: {e}")),
        Ok(g) if g.info.device_type == "Cpu" && adapter.is_none() => Err(format!(
            "notice: running on the CPU: the only adapter, {}, is a software one (use --backend gpu to run on it)",
            g.info.name
        )),
        Ok(g) => Ok(g),
    }
}

/// `--backend auto` decided before a run, so that the notice saying why it runs on
/// the CPU can come first rather than after minutes of work: `Cpu` and the notice
/// when no usable GPU exists, else the choice unchanged (`Auto` still falls back on
/// a GPU fault mid-run). The GPU it found stays open for the run ([`shared_gpu`]).
pub fn decide_backend(choice: BackendChoice, adapter: Option<&str>) -> (BackendChoice, Option<String>) {
    if choice != BackendChoice::Auto {
        return (choice, None);
    }
    match auto_gpu(adapter) {
        Err(notice) => (BackendChoice::Cpu, Some(notice)),
        Ok(_) => (BackendChoice::Auto, None),
    }
}

/// The GPUs this process has acquired, one per adapter request (`None`: the
/// high-performance adapter), and how many acquisitions were made.
type GpuCache = std::sync::Mutex<Vec<(Option<String>, Arc<Gpu>)>>;
static SHARED_GPUS: std::sync::OnceLock<GpuCache> = std::sync::OnceLock::new();
static GPU_ACQUISITIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// The process's GPU for `adapter`, acquired on first use and shared after: deciding
/// `--backend auto` up front, then running every controller's batches, opens the
/// adapter once (a device is expensive to create and holds GPU memory). A failure is
/// not remembered, so a later call tries again. Tests that need a device of their own
/// call [`Gpu::acquire`].
pub fn shared_gpu(adapter: Option<&str>) -> Result<Arc<Gpu>, GpuError> {
    let mut cache = SHARED_GPUS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some((_, g)) = cache.iter().find(|(k, _)| k.as_deref() == adapter) {
        return Ok(g.clone());
    }
    // held while acquiring, so that two threads asking at once open it once
    let g = Arc::new(Gpu::acquire(adapter)?);
    GPU_ACQUISITIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    cache.push((adapter.map(str::to_string), g.clone()));
    Ok(g)
}

/// How many devices [`shared_gpu`] has opened in this process.
pub fn gpu_acquisitions() -> usize {
    GPU_ACQUISITIONS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Running statistics of one metric: count, mean (by a compensated sum in f64),
/// minimum and maximum.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Running {
    pub count: u64,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    #[serde(skip)]
    sum: f64,
    #[serde(skip)]
    compensation: f64,
}

impl Running {
    pub fn add(&mut self, x: f64) {
        if self.count == 0 {
            self.min = x;
            self.max = x;
        }
        self.count += 1;
        // Kahan–Babuška: the mean of 10^7 values stays exact to ~1e-16 relative.
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.compensation += (self.sum - t) + x;
        } else {
            self.compensation += (x - t) + self.sum;
        }
        self.sum = t;
        self.mean = (self.sum + self.compensation) / self.count as f64;
        self.min = self.min.min(x);
        self.max = self.max.max(x);
    }
}

/// The headline metrics of every instance folded together, in bounded memory.
#[derive(Clone, Debug, Default, serde::Serialize, schemars::JsonSchema)]
pub struct Aggregate {
    pub instances: u64,
    pub diverged: u64,
    pub fk_failures: u64,
    pub end_stop_contacts: u64,
    pub mean_abs_error_sum_mm: Running,
    pub peak_leg_error_mm: Running,
    pub mean_power_w: Running,
    pub focus_yield: Running,
    pub max_pose_error_z_mm: Running,
    pub chattering_mean_abs_duty_change_per_step: Running,
    pub chattering_duty_sign_reversals_per_s: Running,
}

impl Aggregate {
    pub fn add(&mut self, m: &RunMetrics) {
        self.instances += 1;
        self.diverged += m.diverged as u64;
        self.fk_failures += m.fk_failures as u64;
        self.end_stop_contacts += m.end_stop_contacts as u64;
        self.mean_abs_error_sum_mm.add(m.mean_abs_error_sum_mm);
        self.peak_leg_error_mm.add(m.peak_leg_error_mm);
        self.mean_power_w.add(m.mean_power_w);
        self.focus_yield.add(m.focus_yield);
        self.max_pose_error_z_mm.add(m.max_pose_error.z_mm);
        self.chattering_mean_abs_duty_change_per_step
            .add(m.chattering.mean_abs_duty_change_per_step);
        self.chattering_duty_sign_reversals_per_s
            .add(m.chattering.duty_sign_reversals_per_s);
    }
}

/// Which instances a many-instance run simulates.
#[derive(Clone, Debug)]
pub struct Population {
    pub nominal: InstanceSpec,
    /// Each plant parameter scaled by a factor uniform in ±`spread` (0: the nominal
    /// plant; instances then differ by their sensor noise only).
    pub spread: f64,
    pub seed: u32,
}

impl Population {
    /// Instance `i`: a pure function of (nominal, seed, spread, i).
    pub fn instance(&self, i: u64) -> InstanceSpec {
        let index = i as u32;
        if self.spread > 0.0 {
            self.nominal.jittered(self.seed, index, self.spread)
        } else {
            InstanceSpec {
                index,
                ..self.nominal
            }
        }
    }
}

/// The outcome of a many-instance run.
#[derive(Debug)]
pub struct ManyResult {
    pub aggregate: Aggregate,
    /// The backend of each stretch of batches, e.g. a GPU then the CPU after a fault.
    pub backends: Vec<String>,
    pub notices: Vec<String>,
}

/// A backend with the one fall-back policy every batch loop uses: when a batch fails
/// and a fall-back is given (`--backend auto`), the failed batch and every later one
/// run on the fall-back (the CPU), once, and the batches already finished are kept;
/// without one, the error is returned. It records which backends ran and why it moved.
pub struct Fallible<'a> {
    current: Box<dyn Backend>,
    fallback: Option<Box<dyn Fn() -> Box<dyn Backend> + 'a>>,
    /// The backend of each stretch of batches, in order.
    pub backends: Vec<String>,
    /// One line per move to the fall-back.
    pub notices: Vec<String>,
}

impl<'a> Fallible<'a> {
    pub fn new(backend: Box<dyn Backend>, fallback: Option<Box<dyn Fn() -> Box<dyn Backend> + 'a>>) -> Self {
        Fallible {
            backends: vec![backend.describe()],
            current: backend,
            fallback,
            notices: Vec::new(),
        }
    }

    /// `backend` with the CPU as its fall-back when `choice` is `Auto`: the fall-back
    /// runs `run` over `sp`, borrowed (`&RunSpec`, `&Setpoints`) or owned where the
    /// backend must outlive them.
    pub fn cpu_under_auto<R, S>(backend: Box<dyn Backend>, choice: BackendChoice, run: R, sp: S) -> Self
    where
        R: Borrow<RunSpec> + 'a,
        S: Borrow<Setpoints> + 'a,
    {
        let fallback = (choice == BackendChoice::Auto).then(|| {
            Box::new(move || Box::new(CpuBackend::new(run.borrow(), sp.borrow(), 0)) as Box<dyn Backend>)
                as Box<dyn Fn() -> _>
        });
        Fallible::new(backend, fallback)
    }

    pub fn batch_size(&self) -> usize {
        self.current.batch_size()
    }

    /// Runs one batch; `done` (the instances finished before it) goes into the notice.
    pub fn run_batch(
        &mut self,
        instances: &[InstanceSpec],
        done: u64,
    ) -> Result<Vec<RunMetrics>, EngineError> {
        match self.current.run_batch(instances) {
            Ok(m) => Ok(m),
            Err(e) => match self.fallback.take() {
                Some(make) => {
                    self.notices.push(format!(
                        "notice: {} failed after {done} instances ({e}); continuing on the CPU, keeping the finished batches",
                        self.current.describe()
                    ));
                    self.current = make();
                    self.backends.push(self.current.describe());
                    self.current.run_batch(instances)
                }
                None => Err(e),
            },
        }
    }
}

/// Runs `n` instances of `population` through `backend` in batches, folding each into
/// the aggregate. If the backend fails and `fallback` is given, the failed batch and
/// the rest go to `fallback` (the finished batches are kept); otherwise the error is
/// returned. `progress(done)` is called after each batch.
pub fn run_many(
    backend: Box<dyn Backend>,
    fallback: Option<&dyn Fn() -> Box<dyn Backend>>,
    population: &Population,
    n: u64,
    mut progress: impl FnMut(u64),
) -> Result<ManyResult, EngineError> {
    let mut backend = Fallible::new(
        backend,
        fallback.map(|f| Box::new(f) as Box<dyn Fn() -> Box<dyn Backend>>),
    );
    let mut aggregate = Aggregate::default();
    let mut done = 0u64;
    while done < n {
        let size = (backend.batch_size() as u64).min(n - done);
        let batch: Vec<InstanceSpec> = (done..done + size).map(|i| population.instance(i)).collect();
        for m in &backend.run_batch(&batch, done)? {
            aggregate.add(m);
        }
        done += size;
        progress(done);
    }
    Ok(ManyResult {
        aggregate,
        backends: backend.backends,
        notices: backend.notices,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::controller::Law;
    use crate::study::Study;
    use std::path::Path;

    fn setup() -> (RunSpec, Setpoints, Population) {
        let study = Study::parse(include_str!("../../studies/paper.toml"), Path::new("paper.toml")).unwrap();
        let sp = study.setpoints().unwrap().truncated(400);
        let pop = Population {
            nominal: study.nominal_instance(),
            spread: 0.2,
            seed: 11,
        };
        (study.law_run_spec(Law::Smc), sp, pop)
    }

    fn same(a: &Aggregate, b: &Aggregate) {
        assert_eq!(a.instances, b.instances);
        assert_eq!(a.diverged, b.diverged);
        for (x, y) in [
            (&a.mean_abs_error_sum_mm, &b.mean_abs_error_sum_mm),
            (&a.peak_leg_error_mm, &b.peak_leg_error_mm),
            (&a.mean_power_w, &b.mean_power_w),
            (&a.focus_yield, &b.focus_yield),
        ] {
            assert_eq!((x.mean, x.min, x.max), (y.mean, y.min, y.max));
        }
    }

    /// The aggregate does not depend on how the instances are batched or on the
    /// number of threads.
    #[test]
    fn aggregate_is_independent_of_batch_size_and_threads() {
        let (run, sp, pop) = setup();
        let go = |threads, batch| {
            let mut b = CpuBackend::new(&run, &sp, threads);
            b.batch = batch;
            run_many(Box::new(b), None, &pop, 203, |_| {}).unwrap().aggregate
        };
        let reference = go(1, 8);
        same(&reference, &go(2, 64));
        same(&reference, &go(2, 1000));
        // and equals the single-instance path instance by instance
        let mut agg = Aggregate::default();
        for i in 0..203 {
            let sc = kernel::Scenario {
                run: run.clone(),
                instance: pop.instance(i),
            };
            agg.add(&kernel::simulate::<f32>(&sc, &sp, kernel::Record::None).0);
        }
        same(&reference, &agg);
    }

    /// A backend that fails on its third batch, as a GPU that is lost would.
    struct Flaky {
        inner: CpuBackend,
        calls: usize,
    }

    impl Backend for Flaky {
        fn describe(&self) -> String {
            "flaky".into()
        }
        fn batch_size(&self) -> usize {
            16
        }
        fn run_batch(&mut self, instances: &[InstanceSpec]) -> Result<Vec<RunMetrics>, EngineError> {
            self.calls += 1;
            if self.calls == 3 {
                return Err(EngineError::Gpu(GpuError::DeviceLost(
                    "pulled out on purpose".into(),
                )));
            }
            self.inner.run_batch(instances)
        }
    }

    #[test]
    fn a_failing_backend_falls_back_to_the_cpu_and_keeps_finished_batches() {
        let (run, sp, pop) = setup();
        let flaky = Flaky {
            inner: CpuBackend::new(&run, &sp, 1),
            calls: 0,
        };
        let make = || Box::new(CpuBackend::new(&run, &sp, 1)) as Box<dyn Backend>;
        let r = run_many(Box::new(flaky), Some(&make), &pop, 100, |_| {}).unwrap();
        assert_eq!(r.backends.len(), 2);
        assert!(
            r.notices[0].contains("failed after 32 instances")
                && r.notices[0].contains("pulled out on purpose"),
            "{:?}",
            r.notices
        );
        let all_cpu = run_many(Box::new(CpuBackend::new(&run, &sp, 1)), None, &pop, 100, |_| {}).unwrap();
        same(&r.aggregate, &all_cpu.aggregate);
        // without a fall-back the error is returned
        let flaky = Flaky {
            inner: CpuBackend::new(&run, &sp, 1),
            calls: 0,
        };
        assert!(run_many(Box::new(flaky), None, &pop, 100, |_| {}).is_err());
    }

    #[test]
    fn running_statistics_are_exact_on_a_known_case() {
        let mut r = Running::default();
        for x in [3.0, -1.0, 4.0, 1.0e-9, 5.0] {
            r.add(x);
        }
        assert_eq!(r.count, 5);
        assert!((r.mean - (11.0 + 1e-9) / 5.0).abs() < 1e-15);
        assert_eq!((r.min, r.max), (-1.0, 5.0));
    }

    /// Deciding `--backend auto` and then selecting a backend for every controller
    /// opens the adapter once: the same device is handed out every time.
    #[test]
    fn the_gpu_is_acquired_once_per_process() {
        let Some(_) = crate::engine::gpu::tests::test_gpu("the_gpu_is_acquired_once_per_process") else {
            return;
        };
        let (run, sp, _) = setup();
        let first = shared_gpu(None).unwrap();
        let opened = gpu_acquisitions();
        // what `auto` decides up front (lavapipe is a software adapter: the CPU is
        // chosen, but the adapter was opened to find that out)
        let _ = auto_gpu(None);
        let mut selector = Selector::new(BackendChoice::Gpu, None);
        for _ in 0..3 {
            let (b, _) = selector.backend(&run, &sp).unwrap();
            assert!(b.describe().contains(&first.info.name), "{}", b.describe());
        }
        let mut other = Selector::new(BackendChoice::Gpu, None);
        other.backend(&run, &sp).unwrap();
        assert!(Arc::ptr_eq(&first, &shared_gpu(None).unwrap()));
        assert_eq!(gpu_acquisitions(), opened, "no further device was opened");
    }
}
