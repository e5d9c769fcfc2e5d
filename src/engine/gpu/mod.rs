//! The GPU backend: the WGSL of `shaders/`, assembled with a prelude of the Rust
//! constants by [`shader::shader_source`], run through wgpu (Vulkan, Metal, DX12).
//!
//! Device acquisition ([`Gpu::acquire`]) is kept apart from the work
//! ([`GpuEngine`]), so that tests pass in a device of their own and "no adapter" is a
//! plain error the caller can turn into the CPU path. An engine builds its pipelines and
//! its buffers once, for a batch capacity that respects the adapter's limits, and then
//! runs any number of batches through them. A batch's trajectory is split into
//! dispatches of about [`TARGET_DISPATCH_S`] each (measured on the first dispatch), so
//! that no dispatch comes near an OS watchdog; the state lives on the GPU between them.
//!
//! Errors that wgpu reports asynchronously (out of memory, validation, a shader that
//! does not compile, a lost device) are caught with error scopes and the device-lost
//! callback and returned as [`GpuError`], never as a panic.

pub mod layout;
pub mod peak;
pub mod shader;

use crate::kernel::metrics::Accumulator;
use crate::kernel::{pack_setpoints, InstanceSpec, RunSpec};
use crate::model::friction::{self, Friction};
use crate::model::trajectory::Setpoints;
use layout::{GpuAccum, GpuInstance, GpuLegState, GpuRun, GpuState};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Invocations per workgroup (`WORKGROUP_SIZE` in the shader's prelude).
pub const WORKGROUP_SIZE: u32 = 64;

/// The wall-clock length the host aims for per dispatch (s).
pub const TARGET_DISPATCH_S: f64 = 0.25;

/// The most control steps one dispatch runs. Measured on Mesa's lavapipe: an
/// invocation stops after 979 iterations of the step loop in one dispatch, silently,
/// so dispatches stay well below that (and within [`max_steps_per_dispatch`]), and
/// every batch is checked afterwards for instances that did not run every step.
pub const MAX_STEPS_PER_DISPATCH: usize = 256;

/// The loop passes lavapipe allows one shader invocation in one dispatch. Its compiler
/// (Mesa's gallivm, 22.3 here) keeps one counter per invocation, set to 65,535
/// (`LP_MAX_TGSI_LOOP_ITERATIONS`) when the invocation starts and decremented at the
/// end of every pass through any loop (`lp_exec_endloop`); once it reaches zero every
/// loop ends at its next pass, silently. This is what ends the frictionless kernel's
/// invocations after 979 steps (about 67 loop passes a step; see
/// [`MAX_STEPS_PER_DISPATCH`]). With friction each substep locates its events by loops,
/// so the budget lasts fewer steps: dispatches of 256 steps ended after 155 steps at 8
/// substeps and after 196 at 32, with the SMC's sign function keeping the event
/// locations busy. Code that no lane runs still counts: lavapipe runs both sides of a
/// branch under a lane mask, so a loop in a branch that no lane takes makes one pass.
pub const LOOP_BUDGET: u64 = 65_535;

/// Upper bounds on the loop passes one invocation of the simulation shader makes in a
/// control step, `(every step, the extra at a frame, the pass that leaves the step
/// loop)`. Every loop counts at its largest trip count, none unrolled (the leg loops
/// that [`shader::shader_source`] writes out six times still count as loops here, a
/// few passes more than the unrolled code makes): a loop of `n`
/// trips makes `n + 1` passes (the last one leaves it, with its body masked off, so
/// each loop inside makes one more pass), and a loop in code that no lane runs makes
/// one pass, as does each loop inside it. `friction`: whether any leg of the batch has
/// friction (the friction substep's loops then run). The counts follow the loops of
/// `shaders/kernel.wgsl`, `kinematics.wgsl`, `linalg.wgsl` and `friction.wgsl` one by
/// one.
pub fn loop_passes(run: &RunSpec, friction: bool) -> (u64, u64, u64) {
    // passes of a loop of `trips` trips whose body makes `inner` passes a trip through
    // `nested` loops
    let pass = |trips: u64, inner: u64, nested: u64| trips * (1 + inner) + 1 + nested;
    let legs = layout::LEGS as u64;
    let coords = layout::POSE_COORDS as u64;
    // linalg.wgsl, solve6 (8 loops): the largest entry (rows, columns); per column the
    // pivot search over the rows below and the elimination of each (its columns); the
    // back substitution
    let columns: u64 = (0..6u64)
        .map(|col| 1 + pass(5 - col, 0, 0) + pass(5 - col, pass(6 - col, 0, 0), 1))
        .sum();
    let back: u64 = (0..6u64).map(|rr| 1 + pass(rr, 0, 0)).sum();
    let solve6 = pass(legs, pass(coords, 0, 0), 1) + (columns + 1 + 3) + (back + 1 + 1);
    // kinematics.wgsl: lengths_and_jacobian (1 loop); fk_fixed (7 loops): per
    // iteration the lengths, the residual, the solve and the update, then the lengths
    // and the residual check
    let lengths = pass(legs, 0, 0);
    let iteration = lengths + pass(legs, 0, 0) + solve6 + pass(coords, 0, 0);
    let fk_fixed = pass(run.fk_iterations as u64, iteration, 11) + lengths + pass(legs, 0, 0);
    // kernel.wgsl at a frame: the lengths, fk_fixed, the pose error or the new guess
    // (3 loops); off a frame these 17 loops make one pass each
    let frame = pass(legs, 0, 0) + fk_fixed + 2 * pass(coords, 0, 0);
    let frame_masked = 3 + 14;
    // the plant, per leg: the frictionless substeps, then advance_with_friction's, each
    // substep with its three event locations (4 loops: the stop's is its Newton steps)
    let n = run.substeps as u64;
    let locate = pass(friction::LOCATE_ITERATIONS as u64, 0, 0);
    let stop = pass(friction::STOP_NEWTON_ITERATIONS as u64, 0, 0);
    let plain = pass(n, 0, 0);
    let with_friction = if friction {
        pass(n, 2 * locate + stop, 3)
    } else {
        4
    };
    let plant = pass(legs, plain + with_friction, 5);
    // the step loop's pass, the sensor and control loop over the legs, the frame, the
    // plant; leaving the step loop: one pass of it and of the 24 loops inside
    let step = 1 + pass(legs, 0, 0) + frame_masked + plant;
    (step, frame - frame_masked, 1 + 24)
}

/// The most control steps a dispatch of `run` may take so that no invocation comes near
/// [`LOOP_BUDGET`], by [`loop_passes`] (at most [`MAX_STEPS_PER_DISPATCH`]).
pub fn max_steps_per_dispatch(run: &RunSpec, friction: bool) -> usize {
    let (step, frame, leave) = loop_passes(run, friction);
    let log_every = run.log_every.max(1) as u64;
    // a dispatch of s steps from any step holds at most (s − 1) / log_every + 1 frames
    let passes = |s: u64| leave + s * step + ((s - 1) / log_every + 1) * frame;
    (1..=MAX_STEPS_PER_DISPATCH as u64)
        .rev()
        .find(|&s| passes(s) < LOOP_BUDGET)
        .unwrap_or(1) as usize
}

/// Why the GPU could not do the work.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter found ({0}); install a Vulkan driver (on Debian: mesa-vulkan-drivers libvulkan1) or use --backend cpu")]
    NoAdapter(String),
    #[error("no adapter matches --adapter \"{wanted}\"; available: {available}")]
    NoMatchingAdapter { wanted: String, available: String },
    #[error("the adapter \"{adapter}\" refused a device: {message}")]
    RequestDevice { adapter: String, message: String },
    #[error("the GPU device was lost: {0}")]
    DeviceLost(String),
    #[error("the GPU ran out of memory: {0}; try fewer instances per batch")]
    OutOfMemory(String),
    #[error("the simulation shader failed to compile or validate: {0}")]
    Shader(String),
    #[error("wgpu reported an error: {0}")]
    Wgpu(String),
}

/// One adapter as `hexrobust devices` lists it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

/// Every adapter wgpu can see.
pub fn adapters() -> Vec<AdapterSummary> {
    let inst = instance();
    pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()))
        .into_iter()
        .map(|a| summary(&a.get_info()))
        .collect()
}

fn summary(info: &wgpu::AdapterInfo) -> AdapterSummary {
    AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
    }
}

/// A device and its queue, with what the engine needs to know about the adapter.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: AdapterSummary,
    lost: Arc<Mutex<Option<String>>>,
}

impl Gpu {
    /// The high-performance adapter, or the first whose name contains `name`
    /// (case-insensitive), and a device with the adapter's own limits.
    pub fn acquire(name: Option<&str>) -> Result<Gpu, GpuError> {
        let inst = instance();
        let adapter = match name {
            None => pollster::block_on(inst.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            }))
            .map_err(|e| GpuError::NoAdapter(e.to_string()))?,
            Some(wanted) => {
                let all = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
                let names: Vec<String> = all.iter().map(|a| a.get_info().name).collect();
                all.into_iter()
                    .find(|a| a.get_info().name.to_lowercase().contains(&wanted.to_lowercase()))
                    .ok_or_else(|| {
                        if names.is_empty() {
                            GpuError::NoAdapter("no adapters at all".into())
                        } else {
                            GpuError::NoMatchingAdapter {
                                wanted: wanted.into(),
                                available: names.join(", "),
                            }
                        }
                    })?
            }
        };
        let info = summary(&adapter.get_info());
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("hexrobust"),
            required_features: wgpu::Features::empty(),
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::RequestDevice {
            adapter: info.name.clone(),
            message: e.to_string(),
        })?;
        Ok(Gpu::from_device(device, queue, info))
    }

    /// Wraps a device the caller already has (tests make their own).
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: AdapterSummary) -> Gpu {
        let lost = Arc::new(Mutex::new(None));
        let flag = lost.clone();
        device.set_device_lost_callback(move |reason, message| {
            *flag.lock().unwrap() = Some(format!("{reason:?}: {message}"));
        });
        // Errors outside our scopes must not abort the process: keep the first one.
        let uncaptured = lost.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = uncaptured.lock().unwrap();
            if g.is_none() {
                *g = Some(format!("uncaptured error: {e}"));
            }
        }));
        Gpu {
            device,
            queue,
            info,
            lost,
        }
    }

    fn check_lost(&self) -> Result<(), GpuError> {
        match self.lost.lock().unwrap().clone() {
            Some(m) => Err(GpuError::DeviceLost(m)),
            None => Ok(()),
        }
    }

    /// Runs `f` inside out-of-memory and validation error scopes.
    fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(GpuError::OutOfMemory(format!("{what}: {e}")));
        }
        if let Some(e) = v {
            return Err(GpuError::Wgpu(format!("{what}: {e}")));
        }
        self.check_lost()?;
        Ok(out)
    }

    /// Waits for the queue to finish.
    fn wait(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| GpuError::DeviceLost(e.to_string()))?;
        self.check_lost()
    }
}

/// The simulation entry point with the override `FRICTION = friction`, bound to the
/// run, set-point, instance, state and sum buffers.
fn build_kernel(
    gpu: &Gpu,
    module: &wgpu::ShaderModule,
    friction: bool,
    buffers: [&wgpu::Buffer; 5],
) -> Result<Kernel, GpuError> {
    let device = &gpu.device;
    let pipeline = {
        let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let constants = [("FRICTION", if friction { 1.0 } else { 0.0 })];
        let p = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(if friction {
                "simulate (friction)"
            } else {
                "simulate"
            }),
            layout: None,
            module,
            entry_point: Some("simulate"),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &constants,
                ..Default::default()
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(val.pop()) {
            return Err(GpuError::Shader(e.to_string()));
        }
        p
    };
    let bind_group = gpu.scoped("binding buffers", || {
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .enumerate()
            .map(|(binding, buffer)| wgpu::BindGroupEntry {
                binding: binding as u32,
                resource: buffer.as_entire_binding(),
            })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("simulate"),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    })?;
    Ok(Kernel {
        pipeline,
        bind_group,
        chunk: None,
    })
}

/// The most instances one batch may hold on this device: every buffer within the
/// storage-binding and buffer limits, and the three per-instance buffers together
/// within `memory_budget` bytes.
pub fn batch_capacity(limits: &wgpu::Limits, memory_budget: u64) -> usize {
    let per = [
        std::mem::size_of::<GpuInstance>(),
        std::mem::size_of::<GpuState>(),
        std::mem::size_of::<GpuAccum>(),
    ];
    let biggest = *per.iter().max().unwrap() as u64;
    let binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
    let by_binding = binding / biggest;
    let by_budget = memory_budget / per.iter().sum::<usize>() as u64;
    by_binding.min(by_budget).max(1) as usize
}

/// The simulation entry point compiled for one value of the shader's `FRICTION`
/// override, with its bind group.
struct Kernel {
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    /// Steps per dispatch, learned from this kernel's first dispatch.
    chunk: Option<usize>,
}

/// A pipeline and buffers for one run (one controller over one set of set-points).
///
/// The shader is compiled without friction (`FRICTION = false`: the plant is the
/// frictionless RK4 alone) when the engine is made, and with friction the first time a
/// batch has a leg with friction. A batch without friction runs on the first, so it
/// neither executes the friction substep under a lane mask (as lavapipe does with a
/// branch) nor holds registers for it.
pub struct GpuEngine {
    gpu: Arc<Gpu>,
    module: wgpu::ShaderModule,
    plain: Kernel,
    friction: Option<Kernel>,
    run_buf: wgpu::Buffer,
    sp_buf: wgpu::Buffer,
    instances_buf: wgpu::Buffer,
    states_buf: wgpu::Buffer,
    accums_buf: wgpu::Buffer,
    readback: wgpu::Buffer,
    run: GpuRun,
    capacity: usize,
    n_steps: usize,
    first_pose: [f32; 6],
    /// The first set-point alone, for the initial state.
    setpoints0: Setpoints,
    sensor: crate::model::sensor::Sensor<f32>,
    max_groups: u32,
}

impl GpuEngine {
    /// Compiles the shader and allocates buffers for batches of up to `capacity`
    /// instances (clamped to [`batch_capacity`] with a 512 MiB budget).
    pub fn new(gpu: Arc<Gpu>, run: &RunSpec, sp: &Setpoints, capacity: usize) -> Result<Self, GpuError> {
        Self::with_shader(gpu, run, sp, capacity, &shader::shader_source())
    }

    /// As [`GpuEngine::new`] with another shader source (for the fault tests).
    pub fn with_shader(
        gpu: Arc<Gpu>,
        run: &RunSpec,
        sp: &Setpoints,
        capacity: usize,
        source: &str,
    ) -> Result<Self, GpuError> {
        use wgpu::util::DeviceExt;
        let limits = gpu.device.limits();
        let capacity = capacity.clamp(1, batch_capacity(&limits, 512 << 20));
        let device = &gpu.device;
        let module = {
            let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
            let m = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some("simulate"),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            if let Some(e) = pollster::block_on(val.pop()) {
                return Err(GpuError::Shader(e.to_string()));
            }
            m
        };
        let packed = pack_setpoints::<f32>(sp);
        let n_steps = sp.len();
        let gpu_run = GpuRun::new(run, n_steps);
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let (run_buf, sp_buf, instances_buf, states_buf, accums_buf, readback) =
            gpu.scoped("allocating buffers", || {
                let run_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("run"),
                    contents: bytemuck::bytes_of(&gpu_run),
                    usage: storage,
                });
                let sp_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("setpoints"),
                    contents: bytemuck::cast_slice(&packed),
                    usage: wgpu::BufferUsages::STORAGE,
                });
                let buf = |label, size: usize, usage| {
                    device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some(label),
                        size: size as u64,
                        usage,
                        mapped_at_creation: false,
                    })
                };
                let instances_buf = buf(
                    "instances",
                    capacity * std::mem::size_of::<GpuInstance>(),
                    storage,
                );
                let states_buf = buf("states", capacity * std::mem::size_of::<GpuState>(), storage);
                let accums_buf = buf(
                    "accums",
                    capacity * std::mem::size_of::<GpuAccum>(),
                    storage | wgpu::BufferUsages::COPY_SRC,
                );
                let readback = buf(
                    "readback",
                    capacity * std::mem::size_of::<GpuAccum>(),
                    wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                );
                (run_buf, sp_buf, instances_buf, states_buf, accums_buf, readback)
            })?;
        let sensor = crate::model::sensor::Sensor::<f32>::new(
            run.sensor_bits,
            run.geometry.stroke_m(),
            run.velocity_cutoff_hz,
            run.dt_s,
        );
        let plain = build_kernel(
            &gpu,
            &module,
            false,
            [&run_buf, &sp_buf, &instances_buf, &states_buf, &accums_buf],
        )?;
        Ok(GpuEngine {
            gpu,
            module,
            plain,
            friction: None,
            run_buf,
            sp_buf,
            instances_buf,
            states_buf,
            accums_buf,
            readback,
            run: gpu_run,
            capacity,
            n_steps,
            first_pose: sp.pose[0].map(|v| v as f32),
            setpoints0: sp.truncated(1),
            sensor,
            max_groups: limits.max_compute_workgroups_per_dimension,
        })
    }

    /// The kernel for batches with (`friction`) or without friction, compiling it the
    /// first time it is needed.
    fn kernel(&mut self, friction: bool) -> Result<&mut Kernel, GpuError> {
        if !friction {
            return Ok(&mut self.plain);
        }
        if self.friction.is_none() {
            let buffers = [
                &self.run_buf,
                &self.sp_buf,
                &self.instances_buf,
                &self.states_buf,
                &self.accums_buf,
            ];
            self.friction = Some(build_kernel(&self.gpu, &self.module, true, buffers)?);
        }
        Ok(self.friction.as_mut().expect("just built"))
    }

    /// Instances per batch.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Runs a batch of at most [`GpuEngine::capacity`] instances through the whole
    /// trajectory and returns their raw sums, in order.
    pub fn run_batch(
        &mut self,
        instances: &[InstanceSpec],
        run: &RunSpec,
    ) -> Result<Vec<Accumulator<f32>>, GpuError> {
        assert!(
            instances.len() <= self.capacity,
            "batch larger than the engine's capacity"
        );
        if instances.is_empty() {
            return Ok(Vec::new());
        }
        let n = instances.len();
        let friction = instances.iter().any(|i| {
            i.legs
                .iter()
                .any(|l| !Friction::<f32>::new(&l.friction).is_none())
        });
        let max_steps = max_steps_per_dispatch(run, friction);
        self.kernel(friction)?;
        let gi: Vec<GpuInstance> = instances.iter().map(|i| GpuInstance::new(i, run)).collect();
        // The initial state of each instance, as the CPU kernel starts it
        // ([`RunSpec::initial_leg`]; its legs' offsets from the first set-point may differ).
        let states: Vec<GpuState> = instances
            .iter()
            .map(|inst| GpuState {
                legs: std::array::from_fn(|i| {
                    let (x, v, x_prev, v_est, flank) =
                        run.initial_leg(&self.sensor, &self.setpoints0, inst, i);
                    GpuLegState {
                        x,
                        v,
                        in_contact: 0,
                        x_prev,
                        v_est,
                        integral: 0.0,
                        prev_duty: 0.0,
                        w: 0.0,
                        current: 0.0,
                        flank,
                    }
                }),
                guess: self.first_pose,
                alive: 1,
                pad: 0,
            })
            .collect();
        let accums = vec![GpuAccum::empty(); n];
        let q = &self.gpu.queue;
        q.write_buffer(&self.instances_buf, 0, bytemuck::cast_slice(&gi));
        q.write_buffer(&self.states_buf, 0, bytemuck::cast_slice(&states));
        q.write_buffer(&self.accums_buf, 0, bytemuck::cast_slice(&accums));

        let groups = (n as u32).div_ceil(WORKGROUP_SIZE);
        let gx = groups.min(self.max_groups);
        let gy = groups.div_ceil(gx);
        self.run.n_instances = n as u32;
        self.run.row_width = gx * WORKGROUP_SIZE;
        let capacity = self.capacity;
        let kernel = if friction {
            self.friction.as_mut().expect("built above")
        } else {
            &mut self.plain
        };
        let mut k = 0usize;
        while k < self.n_steps {
            // The first dispatch is short and timed; later ones aim at TARGET_DISPATCH_S.
            let steps = kernel.chunk.unwrap_or(20).min(max_steps).min(self.n_steps - k);
            self.run.step_begin = k as u32;
            self.run.step_end = (k + steps) as u32;
            let started = Instant::now();
            self.gpu.scoped("dispatching the simulation", || {
                q.write_buffer(&self.run_buf, 0, bytemuck::bytes_of(&self.run));
                let mut enc = self
                    .gpu
                    .device
                    .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some("simulate"),
                    });
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("simulate"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(&kernel.pipeline);
                    pass.set_bind_group(0, &kernel.bind_group, &[]);
                    pass.dispatch_workgroups(gx, gy, 1);
                }
                q.submit([enc.finish()]);
            })?;
            self.gpu.wait()?;
            if kernel.chunk.is_none() {
                let secs = started.elapsed().as_secs_f64().max(1e-4);
                let per_step = secs / steps as f64 * capacity as f64 / n as f64;
                kernel.chunk =
                    Some(((TARGET_DISPATCH_S / per_step) as usize).clamp(1, MAX_STEPS_PER_DISPATCH));
            }
            k += steps;
        }
        let out = self.read_accums(n)?;
        // An instance that is alive ran every step, or the device cut a dispatch short.
        if let Some((i, a)) = out
            .iter()
            .enumerate()
            .find(|(_, a)| !a.diverged && a.steps != self.n_steps)
        {
            return Err(GpuError::Wgpu(format!(
                "instance {i} ran {} of {} control steps: the device ended a dispatch early",
                a.steps, self.n_steps
            )));
        }
        Ok(out)
    }

    fn read_accums(&self, n: usize) -> Result<Vec<Accumulator<f32>>, GpuError> {
        let bytes = (n * std::mem::size_of::<GpuAccum>()) as u64;
        self.gpu.scoped("reading results back", || {
            let mut enc = self
                .gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("readback"),
                });
            enc.copy_buffer_to_buffer(&self.accums_buf, 0, &self.readback, 0, bytes);
            self.gpu.queue.submit([enc.finish()]);
        })?;
        let (tx, rx) = std::sync::mpsc::channel();
        self.readback
            .slice(..bytes)
            .map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
        self.gpu.wait()?;
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(GpuError::Wgpu(format!("mapping the results: {e}"))),
            Err(_) => return Err(GpuError::DeviceLost("the results never became readable".into())),
        }
        let out = {
            let view = self
                .readback
                .slice(..bytes)
                .get_mapped_range()
                .map_err(|e| GpuError::Wgpu(e.to_string()))?;
            let acc: &[GpuAccum] = bytemuck::cast_slice(&view);
            acc.iter().map(|a| a.to_accumulator()).collect()
        };
        self.readback.unmap();
        Ok(out)
    }
}

#[cfg(test)]
mod probes;
#[cfg(test)]
pub(crate) mod tests;
