//! Bit-for-bit tests of single shader functions against their Rust twins.
//!
//! `shaders/probes.wgsl` has one small entry point per function; [`Prober::check`]
//! runs one on a batch of input records and compares every output word with what
//! the Rust closure gives for the same record, `to_bits()` against `to_bits()`. A
//! mismatch names the probe, the record index, the input and both outputs. Inputs
//! are sweeps, deterministic pseudo-random values and the edge cases of each
//! function (zeros of both signs, tiny and large magnitudes, the neighbours of its
//! branch and rounding boundaries).

use super::layout::{GpuRun, LEGS, POSE_COORDS};
use super::tests::paper;
use super::Gpu;
use crate::kernel::RunSpec;
use crate::model::controller::{Controller, ControllerState, Law, Observation};
use crate::model::friction::{self, Friction, FrictionParams};
use crate::model::geometry::Joints;
use crate::model::plant::{self, Actuator, Disturbance, LegState};
use crate::model::real::Real;
use crate::model::{kinematics, linalg, mathf, rng, sensor::Sensor};

/// The probe module compiled once, with its bind group layout and the run buffer
/// (the kinematics probes read the joints and FK settings from `run`).
struct Prober {
    gpu: Gpu,
    module: wgpu::ShaderModule,
    layout: wgpu::PipelineLayout,
    bgl: wgpu::BindGroupLayout,
    run_buf: wgpu::Buffer,
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// Words as `f32 (hex)`, for failure messages.
fn show(words: &[u32]) -> String {
    let parts: Vec<String> = words
        .iter()
        .map(|&w| format!("{:e} (0x{w:08x})", f32::from_bits(w)))
        .collect();
    format!("[{}]", parts.join(", "))
}

impl Prober {
    fn new(gpu: Gpu, run: &GpuRun) -> Prober {
        use wgpu::util::DeviceExt;
        let device = &gpu.device;
        let source = super::shader::probe_source();
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("probes"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("probes"),
            entries: &[
                storage_entry(0, true),
                storage_entry(5, true),
                storage_entry(6, false),
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("probes"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let run_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("run"),
            contents: bytemuck::bytes_of(run),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        });
        Prober {
            gpu,
            module,
            layout,
            bgl,
            run_buf,
        }
    }

    /// Replaces what the probes read from `run`.
    fn set_run(&self, run: &GpuRun) {
        self.gpu
            .queue
            .write_buffer(&self.run_buf, 0, bytemuck::bytes_of(run));
    }

    /// Runs entry point `entry` on `inputs`: one invocation per record.
    fn run<const I: usize, const O: usize>(&self, entry: &str, inputs: &[[u32; I]]) -> Vec<[u32; O]> {
        use wgpu::util::DeviceExt;
        let device = &self.gpu.device;
        let n = inputs.len();
        assert!(n > 0);
        let out_bytes = (n * O * 4) as u64;
        let val = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&self.layout),
            module: &self.module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        let input = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("probe_in"),
            contents: bytemuck::cast_slice(inputs),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let output = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("probe_out"),
            size: out_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("probe_readback"),
            size: out_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(entry),
            layout: &self.bgl,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: self.run_buf.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: input.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: output.as_entire_binding(),
                },
            ],
        });
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(entry) });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(entry),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(super::WORKGROUP_SIZE), 1, 1);
        }
        enc.copy_buffer_to_buffer(&output, 0, &readback, 0, out_bytes);
        self.gpu.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(val.pop()) {
            panic!("probe {entry}: {e}");
        }
        let (tx, rx) = std::sync::mpsc::channel();
        readback.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.gpu.wait().unwrap();
        rx.recv().unwrap().unwrap();
        let words: Vec<u32> = bytemuck::cast_slice(&readback.slice(..).get_mapped_range().unwrap()).to_vec();
        words.chunks_exact(O).map(|c| c.try_into().unwrap()).collect()
    }

    /// Runs `entry` on `inputs` and compares every output word with `rust`'s for
    /// the same record, `to_bits()` for `to_bits()`; panics listing the first
    /// mismatches (record index, input, both outputs).
    fn check<const I: usize, const O: usize>(
        &self,
        entry: &str,
        inputs: &[[u32; I]],
        rust: impl Fn(&[u32; I]) -> [u32; O],
    ) {
        self.check_with(entry, inputs, rust, Compare::Bits)
    }

    fn check_with<const I: usize, const O: usize>(
        &self,
        entry: &str,
        inputs: &[[u32; I]],
        rust: impl Fn(&[u32; I]) -> [u32; O],
        compare: Compare,
    ) {
        let gpu = self.run::<I, O>(entry, inputs);
        let mut bad = Vec::new();
        let mut zero_signs = 0;
        for (i, (input, g)) in inputs.iter().zip(&gpu).enumerate() {
            let r = rust(input);
            if *g == r {
                continue;
            }
            // only signs of zero apart?
            let zeros_only = g
                .iter()
                .zip(&r)
                .all(|(a, b)| a == b || (a | b) & 0x7fff_ffff == 0);
            if compare == Compare::BitsUpToSignOfZero && zeros_only {
                zero_signs += 1;
                continue;
            }
            bad.push(format!(
                "  input {i}: {}\n    gpu  {}\n    rust {}",
                show(input),
                show(g),
                show(&r)
            ));
        }
        eprintln!(
            "probe {entry}: {} inputs, {} differ{}",
            inputs.len(),
            bad.len(),
            if compare == Compare::BitsUpToSignOfZero {
                format!(", {zero_signs} only in the sign of a zero")
            } else {
                String::new()
            }
        );
        assert!(
            bad.is_empty(),
            "probe {entry}: {} of {} inputs differ from Rust; the first:\n{}",
            bad.len(),
            inputs.len(),
            bad.iter().take(10).cloned().collect::<Vec<_>>().join("\n")
        );
    }
}

/// How [`Prober::check_with`] compares an output word with Rust's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Compare {
    /// Identical bits.
    Bits,
    /// Identical bits, except that +0 and −0 count as equal.
    BitsUpToSignOfZero,
}

/// The paper's PI run: the joints and the FK settings the kinematics probes use.
fn run_spec() -> RunSpec {
    paper().law_run_spec(Law::Pi)
}

fn prober(name: &str) -> Option<(Prober, RunSpec)> {
    let gpu = super::tests::test_gpu(name)?;
    let run = run_spec();
    let g = GpuRun::new(&run, 1);
    Some((Prober::new(gpu, &g), run))
}

/// Whether `gpu` rounds `a·b + c` and `(a + b) + c` as the CPU does, each operation
/// rounded on its own in the written order, on triples where fusing or reassociating
/// changes the result: `None` if it does, else what differs. The bit-identical parity
/// tier holds only on such an adapter; elsewhere the second tier judges.
pub(crate) fn tier1_rounding(gpu: Gpu) -> Option<String> {
    let run = run_spec();
    let prober = Prober::new(gpu, &GpuRun::new(&run, 1));
    let mut w = Words(11);
    let inputs: Vec<[u32; 3]> = (0..1024)
        .map(|_| {
            let a = w.range(0.5, 2.0);
            let b = w.range(0.5, 2.0);
            // c cancels most of a·b (fusing keeps the product's low bits), or of a + b
            let c = if w.next() & 1 == 0 {
                -(a * b) * w.range(0.999, 1.001)
            } else {
                -(a + b) * w.range(0.999, 1.001)
            };
            [a.to_bits(), b.to_bits(), c.to_bits()]
        })
        .collect();
    let out = prober.run::<3, 2>("probe_rounding", &inputs);
    let (mut fused, mut reassociated) = (0, 0);
    for (i, o) in inputs.iter().zip(&out) {
        let [a, b, c] = i.map(f32::from_bits);
        fused += (o[0] != (a * b + c).to_bits()) as u32;
        reassociated += (o[1] != ((a + b) + c).to_bits()) as u32;
    }
    if fused + reassociated == 0 {
        None
    } else {
        Some(format!(
            "the adapter rounds differently from the CPU ({fused} of {} products-then-sums and {reassociated} sums of three differ: contracted or reassociated)",
            inputs.len()
        ))
    }
}

/// Deterministic pseudo-random words (a counter through the hash under test's mixer
/// is fine here: the inputs need spread, not independence from the function).
struct Words(u32);

impl Words {
    fn next(&mut self) -> u32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9);
        rng::mix32(self.0 ^ 0x5bd1_e995)
    }
    /// Uniform in [lo, hi) at f32.
    fn range(&mut self, lo: f64, hi: f64) -> f32 {
        (lo + (hi - lo) * (self.next() as f64 / 4_294_967_296.0)) as f32
    }
    /// A finite f32 with a random sign, mantissa and exponent in `[e_lo, e_hi]`
    /// (biased exponents, 1..=254 for normal numbers).
    fn float(&mut self, e_lo: u32, e_hi: u32) -> f32 {
        let w = self.next();
        let e = e_lo + self.next() % (e_hi - e_lo + 1);
        f32::from_bits((w & 0x8000_0000) | (e << 23) | (w & 0x007f_ffff))
    }
}

/// `x` and its `k` neighbours on each side, in ulps.
fn around(x: f32, k: i32) -> impl Iterator<Item = f32> {
    (-k..=k).map(move |d| {
        if x == 0.0 {
            f32::from_bits(d.unsigned_abs()) * if d < 0 { -1.0 } else { 1.0 }
        } else {
            f32::from_bits((x.to_bits() as i64 + d as i64) as u32)
        }
    })
}

fn sweep(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f32> {
    (0..=n).map(move |i| (lo + (hi - lo) * i as f64 / n as f64) as f32)
}

/// Zeros, the smallest normals and subnormals, ±1 and large magnitudes.
fn common_edges() -> Vec<f32> {
    let mut v = vec![0.0f32, -0.0, 1.0, -1.0, 0.5, -0.5, 2.0, -2.0];
    for x in [f32::MIN_POSITIVE, 1e-30, 1e-20, 1e-10, 1e-7, 1e-3] {
        v.extend([x, -x]);
    }
    v
}

fn one(x: f32) -> [u32; 1] {
    [x.to_bits()]
}

fn f(w: u32) -> f32 {
    f32::from_bits(w)
}

#[test]
fn probe_mix32_and_hash4_match_rust() {
    let Some((p, _)) = prober("probe_mix32_and_hash4_match_rust") else {
        return;
    };
    let mut w = Words(1);
    let mut ins: Vec<[u32; 1]> = (0..20_000).map(|_| [w.next()]).collect();
    ins.extend([0, 1, u32::MAX, 0x8000_0000, 0x7fff_ffff, rng::SEED_KEY].map(|x| [x]));
    ins.extend((0..1000).map(|i| [i]));
    p.check("probe_mix32", &ins, |i| [rng::mix32(i[0])]);
    let mut keys: Vec<[u32; 4]> = (0..20_000)
        .map(|_| [w.next(), w.next(), w.next(), w.next()])
        .collect();
    for s in [0, 1, 7, u32::MAX] {
        for k in [0, 1, 17_939, u32::MAX] {
            keys.push([s, 3, 11, k]);
        }
    }
    keys.extend((0..2000).map(|i| [7, i / 12, i % 12, i]));
    p.check("probe_hash4", &keys, |k| [rng::hash4(k[0], k[1], k[2], k[3])]);
}

#[test]
fn probe_uniform_and_normal_match_rust() {
    let Some((p, _)) = prober("probe_uniform_and_normal_match_rust") else {
        return;
    };
    let mut w = Words(2);
    // the extreme draws (the smallest and largest uniform, where ln and sin_cos are
    // at their ends) and random words
    let mut ins: Vec<[u32; 1]> = vec![[0], [511], [512], [u32::MAX], [u32::MAX - 511], [0x8000_0000]];
    ins.extend((0..20_000).map(|_| [w.next()]));
    p.check("probe_uniform01", &ins, |i| one(rng::uniform::<f32>(i[0])));
    let mut keys: Vec<[u32; 4]> = (0..20_000)
        .map(|_| [w.next(), w.next(), w.next() % 12, w.next()])
        .collect();
    keys.extend((0..5000).map(|i| [7, i / 6, i % 6, i]));
    keys.extend([[0, 0, 0, 0], [u32::MAX, u32::MAX, 5, u32::MAX]]);
    p.check("probe_normal", &keys, |k| {
        one(rng::normal::<f32>(k[0], k[1], k[2], k[3]))
    });
}

#[test]
fn probe_sin_cos_matches_rust() {
    let Some((p, _)) = prober("probe_sin_cos_matches_rust") else {
        return;
    };
    let mut w = Words(3);
    let mut xs: Vec<f32> = common_edges();
    xs.extend(sweep(-1e4, 1e4, 40_000));
    xs.extend(sweep(-7.0, 7.0, 10_000));
    xs.extend((0..20_000).map(|_| w.range(-1e4, 1e4)));
    // the quadrant boundaries: x·2/π near a half-integer, where the rounding of k flips
    for n in -200..200 {
        let b = ((n as f64 + 0.5) * std::f64::consts::FRAC_PI_2) as f32;
        xs.extend(around(b, 3));
        let m = (n as f64 * std::f64::consts::FRAC_PI_2) as f32;
        xs.extend(around(m, 2));
    }
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_sin_cos", &ins, |i| {
        let (s, c) = mathf::sin_cos(f(i[0]));
        [s.to_bits(), c.to_bits()]
    });
}

#[test]
fn probe_exp_matches_rust() {
    let Some((p, _)) = prober("probe_exp_matches_rust") else {
        return;
    };
    let mut w = Words(4);
    let mut xs: Vec<f32> = common_edges();
    xs.extend(sweep(-87.0, 88.0, 40_000));
    xs.extend(sweep(-18.0, 0.0, 10_000)); // what tanh asks for
    xs.extend((0..20_000).map(|_| w.range(-87.0, 88.0)));
    xs.extend([-87.0, 88.0, 88.5, -87.3]);
    // x·log2(e) near a half-integer, where k flips
    for n in -125..127 {
        xs.extend(around(((n as f64 + 0.5) * std::f64::consts::LN_2) as f32, 3));
    }
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_exp", &ins, |i| one(mathf::exp(f(i[0]))));
}

#[test]
fn probe_ln_matches_rust() {
    let Some((p, _)) = prober("probe_ln_matches_rust") else {
        return;
    };
    let mut w = Words(5);
    let mut xs: Vec<f32> = vec![1.0, 0.5, 2.0, f32::MIN_POSITIVE, f32::MAX, 1e-30, 1e30, 12345.678];
    // every normal exponent, random mantissas
    xs.extend((0..30_000).map(|_| w.float(1, 254).abs()));
    // the uniform draws' range (0, 1) densely, and its ends
    xs.extend((1..=20_000u32).map(|i| i as f32 / 20_000.0));
    xs.extend([
        (1.0f64 / 16_777_216.0) as f32,
        1.0 - (1.0f64 / 16_777_216.0) as f32,
    ]);
    // the mantissa threshold 1/√2 at several exponents, and 1 ± ulps
    for e in [-20, -1, 0, 1, 20] {
        xs.extend(around(mathf::FRAC_1_SQRT_2 * 2f32.powi(e), 4));
    }
    xs.extend(around(1.0, 8));
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_ln", &ins, |i| one(mathf::ln(f(i[0]))));
}

#[test]
fn probe_tanh_matches_rust() {
    let Some((p, _)) = prober("probe_tanh_matches_rust") else {
        return;
    };
    let mut w = Words(6);
    let mut xs: Vec<f32> = common_edges();
    xs.extend(sweep(-20.0, 20.0, 40_000));
    xs.extend(sweep(-0.01, 0.01, 4_000));
    xs.extend((0..20_000).map(|_| w.range(-12.0, 12.0)));
    xs.extend(around(mathf::TANH_SATURATION, 4));
    xs.extend(around(-mathf::TANH_SATURATION, 4));
    xs.extend([1e30, -1e30, 1e10, -1e10]);
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_tanh", &ins, |i| one(mathf::tanh(f(i[0]))));
}

/// WGSL's `round` against [`mathf::round_even`], the rounding of the sensor's counts
/// (and of the angle and exponent reductions), then the whole reading.
#[test]
fn probe_sensor_rounding_matches_rust() {
    let Some((p, _)) = prober("probe_sensor_rounding_matches_rust") else {
        return;
    };
    let mut w = Words(7);
    let mut xs: Vec<f32> = common_edges();
    // every tie n + 1/2 in the 12- and 16-bit count ranges, and its neighbours
    for n in -70_000..70_000 {
        let t = n as f32 + 0.5;
        xs.push(t);
        if n % 97 == 0 {
            xs.extend(around(t, 1));
        }
    }
    xs.extend([-0.3, -0.5, -1e-30, 0.49999997, -0.49999997]);
    // either side of 2²² (where round_even switches method) and 2²³
    for b in [4_194_304.0f32, 8_388_608.0, 16_777_216.0] {
        xs.extend(around(b, 3));
        xs.extend(around(-b, 3));
        xs.extend(around(b - 0.5, 1));
    }
    xs.extend((0..20_000).map(|_| w.range(-1e5, 1e5)));
    xs.extend((0..2_000).map(|_| w.float(100, 200)));
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_round", &ins, |i| one(mathf::round_even(f(i[0]))));

    let mut reads: Vec<[u32; 4]> = Vec::new();
    for bits in [12u32, 16, 24] {
        let s = Sensor::<f32>::new(bits, 0.2032, 30.0, 1e-3);
        let rec = |x: f32, noise: f32| [x, noise, s.stroke, s.max_count].map(f32::to_bits);
        for _ in 0..10_000 {
            reads.push(rec(w.range(-0.01, 0.215), w.range(-4.0, 4.0)));
        }
        // noise that puts the count exactly on a tie, and the clamps
        for n in 0..2000 {
            reads.push(rec(0.0, n as f32 + 0.5));
            reads.push(rec(0.0, -(n as f32) - 0.5));
        }
        for x in [0.0, -0.0, -1e-30, s.stroke, 0.3, -0.01, s.stroke / 2.0] {
            reads.push(rec(x, 0.0));
            reads.push(rec(x, 0.5));
        }
    }
    p.check("probe_sensor_read", &reads, |r| {
        let s = Sensor::<f32> {
            max_count: f(r[3]),
            stroke: f(r[2]),
            alpha: 0.0,
            dt: 1.0,
        };
        one(s.read(f(r[0]), f(r[1])))
    });
}

fn pack_system(a: &[[f32; 6]; 6], b: &[f32; 6]) -> [u32; 42] {
    let mut out = [0u32; 42];
    for i in 0..6 {
        for j in 0..6 {
            out[6 * i + j] = a[i][j].to_bits();
        }
        out[36 + i] = b[i].to_bits();
    }
    out
}

/// Poses around the paper's home pose: within the workspace for `spread` 1, farther
/// out for larger values.
fn poses(w: &mut Words, home: [f32; 6], n: usize, spread: f64) -> Vec<[f32; 6]> {
    let half = [0.03, 0.03, 0.03, 0.15, 0.15, 0.15];
    (0..n)
        .map(|_| std::array::from_fn(|c| home[c] + w.range(-half[c] * spread, half[c] * spread)))
        .collect()
}

fn home() -> [f32; 6] {
    let study = paper();
    let sp = study.setpoints().unwrap().truncated(1);
    sp.pose[0].map(|v| v as f32)
}

#[test]
fn probe_solve6_matches_rust() {
    let Some((p, run)) = prober("probe_solve6_matches_rust") else {
        return;
    };
    let joints: Joints<f32> = run.geometry.joints();
    let mut w = Words(8);
    let mut sys: Vec<[u32; 42]> = Vec::new();
    let b6 = |w: &mut Words| -> [f32; 6] { std::array::from_fn(|_| w.range(-1.0, 1.0)) };
    // random dense systems, at several scales
    for scale in [1.0f32, 1e-20, 1e-3, 1e3, 1e20] {
        for _ in 0..1000 {
            let a: [[f32; 6]; 6] =
                std::array::from_fn(|_| std::array::from_fn(|_| w.range(-1.0, 1.0) * scale));
            sys.push(pack_system(&a, &b6(&mut w)));
        }
    }
    // the pose Jacobians forward kinematics solves
    for pose in poses(&mut w, home(), 2000, 2.0) {
        let (a, _) = kinematics::pose_jacobian_and_lengths(&joints, &pose);
        sys.push(pack_system(&a, &b6(&mut w)));
    }
    // singular and nearly singular: a row copied, then perturbed across the pivot
    // threshold; the zero matrix
    for k in 0..1000 {
        let mut a: [[f32; 6]; 6] = std::array::from_fn(|_| std::array::from_fn(|_| w.range(-1.0, 1.0)));
        let (r, s) = (k % 6, (k / 6) % 6);
        if r != s {
            a[r] = a[s];
            let eps = [0.0f32, 1e-7, 1e-5, 1e-4, 1e-3][k % 5];
            a[r][k % 6] += eps;
        }
        sys.push(pack_system(&a, &b6(&mut w)));
    }
    sys.push(pack_system(&[[0.0; 6]; 6], &[1.0; 6]));
    let mut ident = [[0.0f32; 6]; 6];
    for (i, row) in ident.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    sys.push(pack_system(&ident, &[1.0, -2.0, 3.0, 0.0, -0.0, 1e-30]));
    p.check("probe_solve6", &sys, |r| {
        let a: [[f32; 6]; 6] = std::array::from_fn(|i| std::array::from_fn(|j| f(r[6 * i + j])));
        let b: [f32; 6] = std::array::from_fn(|i| f(r[36 + i]));
        let mut out = [0u32; 7];
        if let Ok(x) = linalg::solve6(a, b) {
            out[0] = 1;
            for i in 0..6 {
                out[1 + i] = x[i].to_bits();
            }
        }
        out
    });
}

#[test]
fn probe_leg_lengths_and_jacobian_match_rust() {
    let Some((p, run)) = prober("probe_leg_lengths_and_jacobian_match_rust") else {
        return;
    };
    let joints: Joints<f32> = run.geometry.joints();
    let mut w = Words(9);
    let mut ps = vec![home(), [0.0; 6]];
    ps.extend(poses(&mut w, home(), 10_000, 1.0));
    ps.extend(poses(&mut w, home(), 5_000, 5.0));
    let ins: Vec<[u32; 6]> = ps.iter().map(|p| p.map(f32::to_bits)).collect();
    p.check("probe_leg_lengths", &ins, |r| {
        kinematics::leg_lengths(&joints, &r.map(f)).map(f32::to_bits)
    });
    // The Jacobian's Euler-rate columns are dots with (0, 0, 1), (−sin α, cos α, 0)
    // and (cos α cos β, sin α cos β, −sin β). At the zero pose lavapipe gives −0 for
    // row 0's α̇ column where Rust gives +0: Rust adds `w_z · 0 = +0` to a −0 partial
    // sum (+0 in IEEE), the GPU evidently drops the `+ w_z · 0` term (a compiler
    // folding `x · 0 + y` to `y`, exact except for the sign of a zero). So the
    // comparison here is bit for bit up to the sign of zero; a signed zero in the
    // matrix cannot change a nonzero solution (the FK probe compares poses bit for bit).
    const W: usize = LEGS * POSE_COORDS + LEGS;
    p.check_with(
        "probe_jacobian",
        &ins[..8000],
        |r| {
            let (a, l) = kinematics::pose_jacobian_and_lengths(&joints, &r.map(f));
            let mut out = [0u32; W];
            for i in 0..LEGS {
                for c in 0..POSE_COORDS {
                    out[POSE_COORDS * i + c] = a[i][c].to_bits();
                }
                out[LEGS * POSE_COORDS + i] = l[i].to_bits();
            }
            out
        },
        Compare::BitsUpToSignOfZero,
    );
}

#[test]
fn probe_fk_matches_rust() {
    let Some((p, run)) = prober("probe_fk_matches_rust") else {
        return;
    };
    let joints: Joints<f32> = run.geometry.joints();
    let g = GpuRun::new(&run, 1);
    let mut w = Words(10);
    let mut recs: Vec<[u32; 12]> = Vec::new();
    let rec = |l: &[f32; 6], guess: &[f32; 6]| -> [u32; 12] {
        std::array::from_fn(|i| if i < 6 { l[i] } else { guess[i - 6] }.to_bits())
    };
    // lengths of a pose, from guesses near it (the kernel's case: last frame's pose),
    // farther away, and the home pose
    for (n, spread, off) in [(4000, 1.0, 0.001), (2000, 1.0, 0.02), (1000, 2.0, 0.1)] {
        for pose in poses(&mut w, home(), n, spread) {
            let l = kinematics::leg_lengths(&joints, &pose);
            let guess: [f32; 6] = std::array::from_fn(|c| pose[c] + w.range(-off, off));
            recs.push(rec(&l, &guess));
        }
    }
    // unreachable lengths (too short, too long, inconsistent)
    for _ in 0..500 {
        let l: [f32; 6] = std::array::from_fn(|_| w.range(0.0, 2.0));
        recs.push(rec(&l, &home()));
    }
    p.check("probe_fk", &recs, |r| {
        let l: [f32; 6] = std::array::from_fn(|i| f(r[i]));
        let guess: [f32; 6] = std::array::from_fn(|i| f(r[6 + i]));
        let mut out = [0u32; 7];
        if let Some(pose) = crate::kernel::fk_fixed(&joints, &l, &guess, g.fk_iterations as usize, g.fk_tol) {
            out[0] = 1;
            for c in 0..6 {
                out[1 + c] = pose[c].to_bits();
            }
        }
        out
    });
}

/// The control law of each run kind (PI, SMC with tanh, SMC with sign, super-twisting
/// from `w = 0`, both surface laws with a nominal Coulomb term, the PI under each
/// firmware form and all of them together) on measured states around the set-point, on
/// the surface and far from it, at the PI integral's clamp, and at the firmware form's
/// edges (the integrator's deadband, the integral where conditional integration
/// switches, the guard without anti-windup). Bit for bit: the forms add only compares,
/// products and sums in the CPU's order, and the leak's factors reach the shader as the
/// CPU computes them.
///
/// `p_est` reaches the law as the kernel forms it, `payload_nominal × load per kg`.
#[test]
fn probe_control_matches_rust() {
    control_probes("probe_control_matches_rust", false);
}

/// As [`probe_control_matches_rust`], and the same law with `p_est` read straight
/// from the buffer (`probe_control`). That second form differs from Rust on lavapipe:
/// about 9 % of the SMC records give a `u` one or two ulps apart. The cause, found
/// with intermediate outputs: the products match, but the sum
/// `t1 + t2 − p_est + t3` of the equivalent control comes out as a different
/// association, e.g. `(t1 + (t2 − p_est)) + t3`: evidently lavapipe's compiler
/// reassociates this chain when `p_est` is a plain load, and leaves it alone when
/// `p_est` is a product, as in the kernel (where the parity test is bit-identical). WGSL cannot
/// forbid reassociation, so the kernel's bit parity rests on the compiler's choices
/// in its context; this test shows the hazard. Ignored because it fails there:
/// run it with `--ignored`.
#[test]
#[ignore = "fails on lavapipe: the compiler reassociates the SMC's sum when p_est is a plain load"]
fn probe_control_with_p_est_loaded_matches_rust() {
    control_probes("probe_control_with_p_est_loaded_matches_rust", true);
}

fn control_probes(name: &str, loaded: bool) {
    let Some((p, pi)) = prober(name) else {
        return;
    };
    let study = paper();
    let smc = study.law_run_spec(Law::Smc);
    let mut sign = smc.clone();
    if let crate::model::controller::Controller::Smc(c) = &mut sign.controller {
        c.switching = crate::model::controller::Switching::Sign;
    }
    let st = crate::kernel::test_specs::run_spec(&study, Law::SuperTwisting);
    // both surface laws with a nominal Coulomb term: the records' v̂ span the smooth
    // sign's whole range, from deep inside its width to saturation
    let coulomb = crate::model::controller::smc::CoulombModel {
        force: 6.0,
        width: 1e-3,
    };
    let mut smc_coulomb = smc.clone();
    if let Controller::Smc(c) = &mut smc_coulomb.controller {
        c.coulomb = coulomb;
    }
    let mut st_coulomb = st.clone();
    if let Controller::SuperTwisting(c) = &mut st_coulomb.controller {
        c.coulomb = coulomb;
    }
    // the PI under each firmware form, and all of them at once: a deadband and an
    // output deadband that the records' errors and commands straddle (0.3 mm, 2 % of
    // full duty), a leak fast enough to change the integral's low bits every sample
    let pi_form = |f: &dyn Fn(&mut crate::model::controller::PiGains<f64>)| {
        let mut r = pi.clone();
        if let Controller::Pi(g) = &mut r.controller {
            f(g);
        }
        r
    };
    use crate::model::controller::pi::AntiWindup;
    let pi_forms = [
        pi_form(&|g| g.anti_windup = AntiWindup::Conditional),
        pi_form(&|g| g.anti_windup = AntiWindup::Off),
        pi_form(&|g| g.deadband_m = 0.3e-3),
        pi_form(&|g| g.leak_per_s = 0.7),
        pi_form(&|g| g.output_deadband = 0.02),
        pi_form(&|g| {
            g.anti_windup = AntiWindup::Conditional;
            g.deadband_m = 0.3e-3;
            g.leak_per_s = 25.0;
            g.output_deadband = 0.02;
        }),
    ];
    let mut w = Words(11);
    for run in [pi.clone(), smc, sign, st, smc_coulomb, st_coulomb]
        .into_iter()
        .chain(pi_forms)
    {
        let c: crate::model::controller::Controller<f32> = run.controller.cast();
        let dt = run.dt_s as f32;
        let mut recs: Vec<[u32; 8]> = Vec::new();
        let mut rec = |v: [f32; 8]| recs.push(v.map(f32::to_bits));
        for scale in [1e-6, 1e-3, 1e-2, 0.1] {
            for _ in 0..3000 {
                let x_d = w.range(0.0, 0.2);
                let v_d = w.range(-0.2, 0.2);
                rec([
                    w.range(-scale * 0.1, scale * 0.1),
                    x_d + w.range(-scale, scale),
                    v_d + w.range(-10.0 * scale, 10.0 * scale),
                    x_d,
                    v_d,
                    w.range(-5.0, 5.0),
                    w.range(-50.0, 50.0),
                    dt,
                ]);
            }
        }
        // exactly on the set-point (s = 0: the sign function's middle branch), and
        // the integral at and past the PI clamp
        for i in 0..200 {
            let x = i as f32 * 1e-3;
            rec([0.0, x, 0.0, x, 0.0, 0.0, 0.0, dt]);
            rec([-0.0, x, 0.0, x, 0.0, 0.0, 0.0, dt]);
        }
        if let crate::model::controller::Controller::Pi(g) = c {
            let limit = 1.0 / g.i_per_m_s;
            for k in [-1.0f32, 1.0] {
                for d in [-1e-3f32, 0.0, 1e-3] {
                    rec([k * limit, 0.05 + d, 0.0, 0.05, 0.0, 0.0, 0.0, dt]);
                    rec([k * 2.0 * limit, 0.05 + d, 0.0, 0.05, 0.0, 0.0, 0.0, dt]);
                }
            }
            // the firmware's edges: errors at and beside the integrator's deadband, the
            // integral where the command saturates (conditional integration's switch)
            // with errors of both signs, and at the guard of no anti-windup
            let guard = crate::model::controller::pi::WINDUP_GUARD_DUTY as f32 / g.i_per_m_s;
            for k in [-1.0f32, 1.0] {
                for e in [
                    g.deadband_m,
                    g.deadband_m.next_up(),
                    g.deadband_m.next_down(),
                    2e-3,
                    3e-2,
                ] {
                    let stop = (1.0 - g.p_per_m * e) / g.i_per_m_s;
                    for integral in [0.0, k * stop, k * stop.next_up(), k * 0.9 * stop, k * guard] {
                        rec([integral, 0.05 - k * e, 0.0, 0.05, 0.0, 0.0, 0.0, dt]);
                        rec([integral, 0.05 + k * e, 0.0, 0.05, 0.0, 0.0, 0.0, dt]);
                    }
                }
            }
        }
        p.set_run(&GpuRun::new(&run, 1));
        let kernel_like: Vec<[u32; 9]> = recs
            .iter()
            .map(|r| {
                let mut out = [0u32; 9];
                out[..8].copy_from_slice(r);
                // p_est as a product, (p_est / 2) × 2: exact, the same p_est
                out[6] = (f(r[6]) / 2.0).to_bits();
                out[8] = 2.0f32.to_bits();
                out
            })
            .collect();
        p.check("probe_control_kernel_inputs", &kernel_like, |r| {
            let v = r.map(f);
            let mut st = crate::model::controller::ControllerState {
                integral: v[0],
                w: 0.0,
            };
            let obs = crate::model::controller::Observation {
                x: v[1],
                v: v[2],
                x_d: v[3],
                v_d: v[4],
                a_d: v[5],
                p_est: v[6] * v[8],
            };
            let cmd = c.step(&mut st, &obs, v[7]);
            [cmd.unsaturated.to_bits(), cmd.s.to_bits(), st.integral.to_bits()]
        });
        if loaded {
            p.check("probe_control", &recs, |r| {
                let v = r.map(f);
                let mut st = crate::model::controller::ControllerState {
                    integral: v[0],
                    w: 0.0,
                };
                let obs = crate::model::controller::Observation {
                    x: v[1],
                    v: v[2],
                    x_d: v[3],
                    v_d: v[4],
                    a_d: v[5],
                    p_est: v[6],
                };
                let cmd = c.step(&mut st, &obs, v[7]);
                [cmd.unsaturated.to_bits(), cmd.s.to_bits(), st.integral.to_bits()]
            });
        }
    }
}

/// WGSL's `sqrt` against Rust's `f32::sqrt` ([`Real::sqrt_k`], correctly rounded),
/// which the super-twisting law takes of `|s|`: zeros, every one of the smallest
/// subnormals and random ones, every exponent with random mantissas, the largest
/// values, perfect squares and their neighbours, and the hardest cases for rounding
/// (inputs whose square root lies next to a midpoint between two `f32`s).
#[test]
fn probe_sqrt_matches_rust() {
    let Some((p, _)) = prober("probe_sqrt_matches_rust") else {
        return;
    };
    let mut w = Words(12);
    let mut xs: Vec<f32> = vec![0.0, -0.0, 1.0, 2.0, 0.25, 4.0, f32::MIN_POSITIVE, f32::MAX];
    // subnormals: the smallest 2^16 in order, random ones, and the largest
    xs.extend((1..=1u32 << 16).map(f32::from_bits));
    xs.extend((0..20_000).map(|_| f32::from_bits(w.next() & 0x007f_ffff)));
    xs.extend(around(f32::MIN_POSITIVE, 64));
    // every exponent, random mantissas; the top of the range
    xs.extend((0..100_000).map(|_| w.float(1, 254).abs()));
    xs.extend(around(f32::MAX, 64).filter(|x| x.is_finite()));
    // |s| as the law sees it: 1e-12 to 10 m/s
    xs.extend((0..20_000).map(|_| 10f32.powf(w.range(-12.0, 1.0))));
    // perfect squares n² (exact roots) and their neighbours, even and odd exponents
    for n in 1..4096u32 {
        for scale in [1.0f32, 2.0, 0.5, 2f32.powi(-100), 2f32.powi(60)] {
            xs.extend(around((n * n) as f32 * scale, 2));
        }
    }
    // near-ties: y + half an ulp squared (in f64), rounded to f32, and its neighbours
    for _ in 0..20_000 {
        let y = w.float(52, 190).abs() as f64;
        let half = (f32::from_bits((y as f32).to_bits() + 1) as f64 - y) / 2.0;
        xs.extend(around(((y + half) * (y + half)) as f32, 2));
    }
    // the law takes the root of |s| only: no negatives (nor the NaNs that `around`
    // makes past the ends of the range)
    xs.retain(|x| (x.is_finite() && !x.is_sign_negative()) || *x == 0.0);
    let ins: Vec<[u32; 1]> = xs.iter().map(|&x| one(x)).collect();
    p.check("probe_sqrt", &ins, |i| one(<f32 as Real>::sqrt_k(f(i[0]))));
}

/// One super-twisting sample with its state in and out, `(u, s, integral, w)`,
/// against `SuperTwistingParams::step` at f32, under the tests' gains and under
/// larger ones (`k₂ Δt` up to full duty, so the clamp of `w` acts every sample): on
/// states around the set-point at several scales with `w` anywhere in [−1, 1]; on the
/// surface exactly (`s = 0`: `sgn(0) = 0`, `w` unchanged); with `|s|` tiny (down to
/// the subnormals) of both signs; with `w` at and near ±1 pushed outwards and
/// inwards; and far off the set-point, where the duty saturates.
///
/// `p_est` reaches the law as the kernel forms it, `payload_nominal × load per kg`
/// (see [`probe_control_with_p_est_loaded_matches_rust`] for why).
#[test]
fn probe_super_twisting_matches_rust() {
    let Some((p, _)) = prober("probe_super_twisting_matches_rust") else {
        return;
    };
    let study = paper();
    let base = crate::kernel::test_specs::run_spec(&study, Law::SuperTwisting);
    let mut strong = base.clone();
    if let Controller::SuperTwisting(c) = &mut strong.controller {
        c.k1 = 2.0;
        c.k2 = 1e3;
    }
    let mut w = Words(13);
    for run in [base, strong] {
        let c: Controller<f32> = run.controller.cast();
        let Controller::SuperTwisting(params) = c else {
            panic!("not a super-twisting run");
        };
        let dt = run.dt_s as f32;
        let k2dt = params.k2 * dt;
        // (integral, w, x̂, v̂, x_d, v_d, a_d, p_est, dt)
        let mut recs: Vec<[f32; 9]> = Vec::new();
        for scale in [1e-6, 1e-3, 1e-2, 0.1] {
            for _ in 0..3000 {
                let x_d = w.range(0.0, 0.2);
                let v_d = w.range(-0.2, 0.2);
                recs.push([
                    w.range(-scale * 0.1, scale * 0.1),
                    w.range(-1.0, 1.0),
                    x_d + w.range(-scale, scale),
                    v_d + w.range(-10.0 * scale, 10.0 * scale),
                    x_d,
                    v_d,
                    w.range(-5.0, 5.0),
                    w.range(-50.0, 50.0),
                    dt,
                ]);
            }
        }
        let walls = [
            -1.0f32,
            1.0,
            -1.0 + k2dt / 2.0,
            1.0 - k2dt / 2.0,
            -1.0 + k2dt,
            1.0 - k2dt,
            f32::from_bits(1.0f32.to_bits() - 1),
            -f32::from_bits(1.0f32.to_bits() - 1),
            0.0,
            -0.0,
        ];
        for i in 0..200 {
            let x = i as f32 * 1e-3;
            let w0 = walls[i % walls.len()];
            // on the set-point at rest: s = 0 exactly
            recs.push([0.0, w0, x, 0.0, x, 0.0, 0.0, 0.0, dt]);
            recs.push([
                -0.0,
                w0,
                x,
                0.0,
                x,
                0.0,
                w.range(-5.0, 5.0),
                w.range(-50.0, 50.0),
                dt,
            ]);
            // on the set-point, moving with it: s = v̂ − v_d = 0
            let v_d = w.range(-0.2, 0.2);
            recs.push([0.0, w0, x, v_d, x, v_d, 0.0, 0.0, dt]);
        }
        // |s| tiny, both signs: s = v̂ with everything else 0
        let tiny = [
            1e-3f32,
            1e-6,
            1e-10,
            1e-20,
            1e-30,
            1e-37,
            f32::MIN_POSITIVE,
            1e-40,
            1e-44,
            1e-45,
        ];
        for (i, &t) in tiny.iter().enumerate() {
            for sg in [1.0f32, -1.0] {
                for &w0 in &walls {
                    recs.push([0.0, w0, 0.05, sg * t, 0.05, 0.0, 0.0, 0.0, dt]);
                    recs.push([
                        0.0,
                        w0,
                        0.05 + i as f32 * 1e-3,
                        sg * t,
                        0.05 + i as f32 * 1e-3,
                        0.0,
                        0.1,
                        3.0,
                        dt,
                    ]);
                }
            }
        }
        // w at and near the clamp, s of either sign, pushing w out and in
        for &w0 in &walls {
            for _ in 0..200 {
                let x_d = w.range(0.0, 0.2);
                recs.push([
                    w.range(-1e-4, 1e-4),
                    w0,
                    x_d + w.range(-1e-3, 1e-3),
                    w.range(-0.05, 0.05),
                    x_d,
                    0.0,
                    0.0,
                    w.range(-50.0, 50.0),
                    dt,
                ]);
            }
        }
        // far off the set-point: the duty saturates
        for _ in 0..2000 {
            let x_d = w.range(0.0, 0.2);
            recs.push([
                w.range(-0.05, 0.05),
                w.range(-1.0, 1.0),
                w.range(0.0, 0.2032),
                w.range(-1.0, 1.0),
                x_d,
                w.range(-0.2, 0.2),
                w.range(-5.0, 5.0),
                w.range(-500.0, 500.0),
                dt,
            ]);
        }
        // p_est as a product, (p_est / 2) × 2: exact, the same p_est
        let ins: Vec<[u32; 10]> = recs
            .iter()
            .map(|r| [r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7] / 2.0, r[8], 2.0].map(f32::to_bits))
            .collect();
        // the cases are exercised: saturation, s = 0, |s| below the normals, the clamp
        let (mut saturated, mut on_surface, mut subnormal, mut clamped) = (0, 0, 0, 0);
        for r in &recs {
            let mut st = ControllerState {
                integral: r[0],
                w: r[1],
            };
            let obs = Observation {
                x: r[2],
                v: r[3],
                x_d: r[4],
                v_d: r[5],
                a_d: r[6],
                p_est: r[7],
            };
            let cmd = params.step(&mut st, &obs, dt);
            saturated += (cmd.unsaturated.abs() > 1.0) as usize;
            on_surface += (cmd.s == 0.0) as usize;
            subnormal += cmd.s.is_subnormal() as usize;
            let sg = if cmd.s > 0.0 { 1.0 } else { -1.0 };
            clamped += (cmd.s != 0.0 && (r[1] - k2dt * sg).abs() > 1.0) as usize;
        }
        eprintln!(
            "k₁ {} k₂ {}: {} records, {saturated} saturate, {on_surface} with s = 0, \
             {subnormal} with s subnormal, {clamped} with w clamped",
            params.k1,
            params.k2,
            recs.len()
        );
        assert!(saturated > 100 && on_surface >= 600 && subnormal >= 40 && clamped > 100);
        p.set_run(&GpuRun::new(&run, 1));
        p.check("probe_control_with_state", &ins, |r| {
            let v = r.map(f);
            let mut st = ControllerState {
                integral: v[0],
                w: v[1],
            };
            let obs = Observation {
                x: v[2],
                v: v[3],
                x_d: v[4],
                v_d: v[5],
                a_d: v[6],
                p_est: v[7] * v[9],
            };
            let cmd = params.step(&mut st, &obs, v[8]);
            [
                cmd.unsaturated.to_bits(),
                cmd.s.to_bits(),
                st.integral.to_bits(),
                st.w.to_bits(),
            ]
        });
    }
}

/// A leg as the friction probes pass it: the actuator, the disturbance (its half-substep
/// rotation from the host's f64, as the kernels get it) and the friction
/// (`Friction::<f32>::new`, as the kernels get it).
#[derive(Clone, Copy, Debug)]
struct FrictionLeg {
    act: Actuator<f32>,
    dist: Disturbance<f32>,
    fr: Friction<f32>,
}

impl FrictionLeg {
    fn new(act: &Actuator<f64>, fr: &FrictionParams, dist: (f64, f64, f64), half_substep: f64) -> Self {
        FrictionLeg {
            act: act.cast(),
            dist: Disturbance::new(dist.0, dist.1, dist.2, half_substep),
            fr: Friction::new(fr),
        }
    }

    /// `in_leg`'s 14 words.
    fn words(&self) -> [u32; 14] {
        let (a, d, r) = (&self.act, &self.dist, &self.fr);
        [
            a.m,
            a.b,
            a.k,
            a.f_max,
            d.amplitude_n,
            d.omega_rad_s,
            d.phase_rad,
            d.rot_c,
            d.rot_s,
            r.f_c,
            r.f_sc,
            r.inv_vs,
            r.c_drive,
            r.c_back,
        ]
        .map(f32::to_bits)
    }

    fn from_words(w: &[u32]) -> Self {
        let v: Vec<f32> = w[..14].iter().map(|&x| f(x)).collect();
        FrictionLeg {
            act: Actuator {
                m: v[0],
                b: v[1],
                k: v[2],
                f_max: v[3],
            },
            dist: Disturbance {
                amplitude_n: v[4],
                omega_rad_s: v[5],
                phase_rad: v[6],
                rot_c: v[7],
                rot_s: v[8],
            },
            fr: Friction {
                f_c: v[9],
                f_sc: v[10],
                inv_vs: v[11],
                c_drive: v[12],
                c_back: v[13],
            },
        }
    }
}

/// The actuators of the friction probes: the paper's leg (40 kg, 1500 N·s/m, no
/// spring), a light leg with a spring (fast, so that it stops and breaks away inside
/// substeps), and the paper's leg with a stiff spring (the thread load then moves
/// with `x` inside a substep).
fn friction_actuators() -> [Actuator<f64>; 3] {
    let paper = Actuator {
        m: 40.0,
        b: 1500.0,
        k: 0.0,
        f_max: 150.0,
    };
    [
        paper,
        Actuator {
            m: 4.0,
            k: 200.0,
            ..paper
        },
        Actuator { k: 2000.0, ..paper },
    ]
}

/// The frictions of the probes: the typical self-locking acme actuator, a
/// back-drivable screw (η_f 0.8, η_b 0.6), dry friction with an ideal screw (no
/// load-dependent loss: the thread-load reversal is not located), a strongly
/// self-locking screw with a large breakaway, and Coulomb friction without a Stribeck
/// excess.
fn friction_variants() -> [(&'static str, FrictionParams); 5] {
    let acme = FrictionParams::typical_acme_12v();
    [
        ("self-locking", acme),
        (
            "back-drivable",
            FrictionParams {
                forward_efficiency: 0.8,
                backdrive_efficiency: 0.6,
                ..acme
            },
        ),
        (
            "ideal screw",
            FrictionParams {
                forward_efficiency: 1.0,
                backdrive_efficiency: 1.0,
                ..acme
            },
        ),
        (
            "strongly self-locking",
            FrictionParams {
                coulomb_n: 15.0,
                breakaway_n: 30.0,
                stribeck_velocity_m_s: 5e-3,
                forward_efficiency: 0.3,
                backdrive_efficiency: -1.0,
            },
        ),
        (
            "Coulomb only",
            FrictionParams {
                coulomb_n: 5.0,
                breakaway_n: 5.0,
                ..acme
            },
        ),
    ]
}

/// The substep probe's records: the leg (14 words), then `(x, v, fm, l0, lm, l1, h)`.
fn substep_records() -> Vec<[u32; 21]> {
    let mut w = Words(14);
    let stroke = 0.2032f32;
    let mut recs: Vec<[u32; 21]> = Vec::new();
    for act in friction_actuators() {
        for (_, fr) in friction_variants() {
            let leg = FrictionLeg::new(&act, &fr, (0.0, 0.0, 0.0), 0.0);
            let words = leg.words();
            for h in [1e-3f32, 5e-4, 2.5e-4] {
                let mut rec = |x: f32, v: f32, fm: f32, l0: f32, lm: f32, l1: f32| {
                    let mut r = [0u32; 21];
                    r[..14].copy_from_slice(&words);
                    r[14..].copy_from_slice(&[x, v, fm, l0, lm, l1, h].map(f32::to_bits));
                    recs.push(r);
                };
                // a smooth load over the substep: l0, then the slope and a little curvature
                let load = |w: &mut Words, scale: f64| {
                    let l0 = w.range(-scale, scale);
                    let d = w.range(-0.3 * scale, 0.3 * scale);
                    let c = w.range(-0.05 * scale, 0.05 * scale);
                    (l0, l0 + 0.5 * d + 0.25 * c, l0 + d + c)
                };
                for _ in 0..300 {
                    // sliding at speed
                    let (l0, lm, l1) = load(&mut w, 40.0);
                    let v = w.range(1e-3, 0.12) * if w.next() & 1 == 0 { 1.0 } else { -1.0 };
                    rec(w.range(0.0, 0.2), v, w.range(-150.0, 150.0), l0, lm, l1);
                    // slow, into a stop (or not): |v| from 1e-8 to 1e-2 m/s
                    let (l0, lm, l1) = load(&mut w, 40.0);
                    let v = 10f32.powf(w.range(-8.0, -2.0)) * if w.next() & 1 == 0 { 1.0 } else { -1.0 };
                    rec(w.range(0.0, 0.2), v, w.range(-40.0, 40.0), l0, lm, l1);
                    // at rest: stuck, or breaking away at the start or inside
                    let (l0, lm, l1) = load(&mut w, 60.0);
                    rec(w.range(0.0, 0.2), 0.0, w.range(-40.0, 40.0), l0, lm, l1);
                    // the thread load reversing: l0 and l1 of opposite signs
                    let a = w.range(0.1, 30.0);
                    let b = -w.range(0.1, 30.0);
                    let (a, b) = if w.next() & 1 == 0 { (a, b) } else { (b, a) };
                    let lm = 0.5 * (a + b) + w.range(-1.0, 1.0);
                    let v = if w.next() & 1 == 0 {
                        w.range(-0.05, 0.05)
                    } else {
                        10f32.powf(w.range(-7.0, -3.0)) * if w.next() & 1 == 0 { 1.0 } else { -1.0 }
                    };
                    let x = if act.k == 0.0 {
                        w.range(0.0, 0.2)
                    } else {
                        w.range(0.0, 0.01)
                    };
                    rec(x, v, w.range(-40.0, 40.0), a, lm, b);
                    // at an end-stop
                    let (l0, lm, l1) = load(&mut w, 60.0);
                    let at = if w.next() & 1 == 0 { 0.0 } else { stroke };
                    let v = match w.next() % 3 {
                        0 => 0.0,
                        1 => w.range(-0.05, 0.05),
                        _ => w.range(-1e-4, 1e-4),
                    };
                    rec(at, v, w.range(-150.0, 150.0), l0, lm, l1);
                }
                // breakaway located inside the substep: the applied force crosses the
                // static capacity (in either direction) between the start and the end
                for _ in 0..100 {
                    let x = w.range(0.0, 0.2);
                    let kx = leg.act.k * x;
                    let fm = w.range(-30.0, 30.0);
                    let s = if w.next() & 1 == 0 { 1.0f32 } else { -1.0 };
                    // a load whose applied force ends past the capacity of the direction
                    let fl_end = s * w.range(0.0, 30.0);
                    let cap = leg.fr.static_capacity(s, fl_end);
                    let l1 = s * (cap + w.range(0.01, 5.0)) - fm + kx;
                    let l0 = l1 - s * w.range(1.0, 40.0);
                    let lm = 0.5 * (l0 + l1) + w.range(-0.5, 0.5);
                    rec(x, 0.0, fm, l0, lm, l1);
                }
            }
        }
    }
    recs
}

/// `friction::substep` at f32 against the shader's `friction_substep`, bit for bit, on
/// each probe actuator and friction at three substep lengths: legs sliding through the
/// substep; sliding slowly into a stop inside it; stuck, and breaking away inside it
/// (the applied force crossing the static capacity between its start and end) or at
/// its start; the thread load reversing while the leg slides (located and split there
/// when the screw has load-dependent losses), including into a stop; resting at
/// either end-stop with the force into it or away from it; and random states. Every
/// branch is counted and must be exercised (the counts are printed).
#[test]
fn probe_friction_substep_matches_rust() {
    let Some((p, _)) = prober("probe_friction_substep_matches_rust") else {
        return;
    };
    let recs = substep_records();
    let stroke = 0.2032f32;
    let out = |r: &[u32; 21]| {
        let leg = FrictionLeg::from_words(r);
        let v: Vec<f32> = r[14..].iter().map(|&x| f(x)).collect();
        friction::substep(&leg.act, &leg.fr, v[0], v[1], v[2], v[3], v[4], v[5], v[6])
    };
    // the branches the records take, from the inputs and the Rust results
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for r in &recs {
        let leg = FrictionLeg::from_words(r);
        let v: Vec<f32> = r[14..].iter().map(|&x| f(x)).collect();
        let (x, v0, fm, l0, lm, l1, h) = (v[0], v[1], v[2], v[3], v[4], v[5], v[6]);
        let (x1, v1) = out(r);
        let mut hit = |k| *counts.entry(k).or_default() += 1;
        if v0 != 0.0 {
            let s = if v0 < 0.0 { -1.0 } else { 1.0 };
            let (xs, _) = friction::slide_step(&leg.act, &leg.fr, s, x, v0, fm, l0, lm, l1, h);
            let loaded = leg.fr.c_drive > 0.0 || leg.fr.c_back > 0.0;
            if loaded && ((l0 - leg.act.k * x > 0.0) != (l1 - leg.act.k * xs > 0.0)) {
                hit("thread load reversed while sliding");
            }
            if v1 == 0.0 {
                hit("slid into a stop");
            } else if v1 * s < 0.0 {
                hit("stopped and broke away the other way");
            } else {
                hit("slid through");
            }
        } else if v1 != 0.0 {
            hit("broke away");
        } else if x1 != x {
            hit("broke away and stopped again");
        } else {
            hit("stuck");
        }
        if x == 0.0 || x == stroke {
            hit("at an end-stop");
        }
        if leg.fr.c_back >= 1.0 {
            hit("self-locking screw");
        } else if leg.fr.c_back > 0.0 {
            hit("back-drivable screw");
        }
    }
    eprintln!("probe_friction_substep records: {counts:?}");
    for (k, min) in [
        ("thread load reversed while sliding", 1000),
        ("slid into a stop", 1000),
        ("slid through", 1000),
        ("stuck", 1000),
        ("broke away", 1000),
        ("at an end-stop", 1000),
        ("self-locking screw", 1000),
        ("back-drivable screw", 1000),
    ] {
        let n = counts.get(k).copied().unwrap_or(0);
        assert!(n >= min, "only {n} records {k}");
    }
    p.check("probe_friction_substep", &recs, |r| {
        let (x, v) = out(r);
        [x.to_bits(), v.to_bits()]
    });
}

/// `plant::advance_with_friction` at f32 (one control period: the disturbance at the
/// stage times, the friction substeps, the end-stops and the contact logic) against
/// the shader's `advance_with_friction`, bit for bit, on each probe actuator and
/// friction, 1, 2 and 4 substeps: legs in mid-stroke moving or at rest under any
/// duty, load and disturbance; legs arriving at a stop; legs resting on a stop, in
/// contact or not, pressed into it or pulled away by less or more than their
/// breakaway. The cases (a new contact, held on a stop, leaving it, stuck, sliding)
/// are counted and must each be exercised.
#[test]
fn probe_advance_with_friction_matches_rust() {
    let Some((p, _)) = prober("probe_advance_with_friction_matches_rust") else {
        return;
    };
    let mut w = Words(15);
    let stroke = 0.2032f32;
    let dt = 1e-3f32;
    let mut recs: Vec<[u32; 23]> = Vec::new();
    for act in friction_actuators() {
        for (_, fr) in friction_variants() {
            for substeps in [1u32, 2, 4] {
                let half_substep = dt as f64 / substeps as f64 / 2.0;
                for _ in 0..150 {
                    let dist = (
                        w.range(0.0, 40.0) as f64,
                        w.range(0.0, 60.0) as f64,
                        w.range(-3.2, 3.2) as f64,
                    );
                    let leg = FrictionLeg::new(&act, &fr, dist, half_substep);
                    let words = leg.words();
                    let mut rec = |x: f32, v: f32, contact: u32, duty: f32, load: f32, t0: f32| {
                        let mut r = [0u32; 23];
                        r[..14].copy_from_slice(&words);
                        r[14] = x.to_bits();
                        r[15] = v.to_bits();
                        r[16] = contact;
                        r[17..21].copy_from_slice(&[duty, load, t0, dt].map(f32::to_bits));
                        r[21] = substeps;
                        r[22] = stroke.to_bits();
                        recs.push(r);
                    };
                    let t0 = (w.next() % 18_000) as f32 * dt;
                    // mid-stroke, any state
                    rec(
                        w.range(0.0, 0.2),
                        w.range(-0.1, 0.1),
                        0,
                        w.range(-1.0, 1.0),
                        w.range(-30.0, 30.0),
                        t0,
                    );
                    // mid-stroke at rest, small duty: stuck or breaking away
                    rec(
                        w.range(0.0, 0.2),
                        0.0,
                        0,
                        w.range(-0.2, 0.2),
                        w.range(-30.0, 30.0),
                        t0,
                    );
                    // arriving at a stop
                    let near = w.range(0.0, 2e-4);
                    let (x, v, duty) = if w.next() & 1 == 0 {
                        (near, -w.range(0.0, 0.1), -w.range(0.0, 1.0))
                    } else {
                        (stroke - near, w.range(0.0, 0.1), w.range(0.0, 1.0))
                    };
                    rec(x, v, 0, duty, w.range(-10.0, 10.0), t0);
                    // on a stop, in contact or not, pressed on or pulled away
                    let at = if w.next() & 1 == 0 { 0.0 } else { stroke };
                    let duty = if w.next() & 1 == 0 {
                        w.range(-0.3, 0.3)
                    } else {
                        w.range(-1.0, 1.0)
                    };
                    rec(at, 0.0, w.next() & 1, duty, w.range(-20.0, 20.0), t0);
                }
            }
        }
    }
    let out = |r: &[u32; 23]| {
        let leg = FrictionLeg::from_words(r);
        let mut st = LegState {
            x: f(r[14]),
            v: f(r[15]),
            in_contact: r[16] != 0,
        };
        let contacts = plant::advance_with_friction(
            &leg.act,
            &leg.fr,
            &mut st,
            f(r[17]),
            f(r[18]),
            &leg.dist,
            f(r[19]),
            f(r[20]),
            r[21],
            f(r[22]),
        );
        [st.x.to_bits(), st.v.to_bits(), st.in_contact as u32, contacts]
    };
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for r in &recs {
        let o = out(r);
        let (x0, v0, c0) = (f(r[14]), f(r[15]), r[16] != 0);
        let (x1, v1, c1) = (f(o[0]), f(o[1]), o[2] != 0);
        let mut hit = |k| *counts.entry(k).or_default() += 1;
        let on_stop = |x: f32| x == 0.0 || x == stroke;
        if o[3] > 0 {
            hit("a new contact");
        }
        if c0 && c1 && o[3] == 0 && v1 == 0.0 && x1 == x0 {
            hit("held on a stop");
        }
        if on_stop(x0) && v0 == 0.0 && !on_stop(x1) {
            hit("left a stop");
        }
        if !on_stop(x0) && v0 == 0.0 && x1 == x0 && v1 == 0.0 {
            hit("stuck in mid-stroke");
        }
        if v1 != 0.0 {
            hit("sliding at the end");
        }
        if !c0 && c1 && on_stop(x0) && v0 == 0.0 {
            hit("on a stop, not in contact, pushed past breakaway");
        }
    }
    eprintln!("probe_advance_with_friction records: {counts:?}");
    for k in [
        "a new contact",
        "held on a stop",
        "left a stop",
        "stuck in mid-stroke",
        "sliding at the end",
        "on a stop, not in contact, pushed past breakaway",
    ] {
        let n = counts.get(k).copied().unwrap_or(0);
        assert!(n >= 100, "only {n} records: {k}");
    }
    p.check("probe_advance_with_friction", &recs, out);
}

/// The pieces of the friction substep against their Rust twins, bit for bit: the
/// Stribeck curve, the sliding friction, the sliding acceleration and one sliding RK4
/// step, on each probe actuator and friction, for speeds from 1e-8 m/s to 0.1 m/s of
/// either sign, in either sliding direction, under any motor force and load.
#[test]
fn probe_friction_parts_match_rust() {
    let Some((p, _)) = prober("probe_friction_parts_match_rust") else {
        return;
    };
    let mut w = Words(16);
    let mut recs: Vec<[u32; 22]> = Vec::new();
    for act in friction_actuators() {
        for (_, fr) in friction_variants() {
            let leg = FrictionLeg::new(&act, &fr, (0.0, 0.0, 0.0), 0.0);
            for _ in 0..1000 {
                let mut r = [0u32; 22];
                r[..14].copy_from_slice(&leg.words());
                let s = if w.next() & 1 == 0 { 1.0f32 } else { -1.0 };
                let v = if w.next() & 1 == 0 {
                    w.range(-0.1, 0.1)
                } else {
                    10f32.powf(w.range(-8.0, -2.0)) * s
                };
                let la = w.range(-40.0, 40.0);
                r[14..].copy_from_slice(
                    &[
                        s,
                        w.range(0.0, 0.2),
                        v,
                        w.range(-150.0, 150.0),
                        la,
                        la + w.range(-3.0, 3.0),
                        la + w.range(-6.0, 6.0),
                        [1e-3f32, 5e-4, 2.5e-4][w.next() as usize % 3],
                    ]
                    .map(f32::to_bits),
                );
                recs.push(r);
            }
        }
    }
    p.check("probe_friction_parts", &recs, |r| {
        let leg = FrictionLeg::from_words(r);
        let v: Vec<f32> = r[14..].iter().map(|&x| f(x)).collect();
        let (s, x, vv, fm, la, lm, lb, h) = (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]);
        let fl = la - leg.act.k * x;
        let acc = friction::slide_accel(&leg.act, &leg.fr, s, x, vv, fm, la);
        let (x1, v1) = friction::slide_step(&leg.act, &leg.fr, s, x, vv, fm, la, lm, lb, h);
        [
            leg.fr.stribeck(vv).to_bits(),
            leg.fr.sliding(s, vv, fl).to_bits(),
            acc.to_bits(),
            x1.to_bits(),
            v1.to_bits(),
        ]
    });
}

/// The calls `friction::substep` makes on a substep record, as `probe_friction_locate`
/// records (the leg, a selector, 12 arguments), with the Rust results: the substep's
/// branches followed step by step to find each call's arguments (this only chooses the
/// inputs of that probe; the results are those of the Rust functions themselves).
fn substep_calls(r: &[u32; 21]) -> Vec<([u32; 27], [u32; 3])> {
    let leg = FrictionLeg::from_words(r);
    let (a, fr) = (&leg.act, &leg.fr);
    let v: Vec<f32> = r[14..].iter().map(|&x| f(x)).collect();
    let (x, v, fm, l0, lm, l1, h) = (v[0], v[1], v[2], v[3], v[4], v[5], v[6]);
    let mut calls = Vec::new();
    let mut call = |sel: u32, args: &[f32], out: [f32; 3]| {
        let mut rec = [0u32; 27];
        rec[..14].copy_from_slice(&r[..14]);
        rec[14] = sel;
        for (i, x) in args.iter().enumerate() {
            rec[15 + i] = x.to_bits();
        }
        calls.push((rec, out.map(f32::to_bits)));
    };
    let c1 = 3.0 * (lm - l0) - (l1 - lm);
    let c2 = 2.0 * ((l1 - lm) - (lm - l0));
    let (mut x, mut t0) = (x, 0.0f32);
    let dir = |y: f32| if y < 0.0 { -1.0f32 } else { 1.0 };
    if v != 0.0 {
        let s = dir(v);
        let (mut xa, mut va, mut ta) = (x, v, 0.0f32);
        let (mut x1, mut v1) = friction::slide_step(a, fr, s, x, v, fm, l0, lm, l1, h);
        let fl0 = l0 - a.k * x;
        let fl1 = l1 - a.k * x1;
        let loaded = (fr.c_drive > 0.0) | (fr.c_back > 0.0);
        if loaded & ((fl0 > 0.0) != (fl1 > 0.0)) {
            let (xr, vr, tr) =
                friction::locate_load_reversal(a, fr, s, x, v, x1, v1, fl0, fl1, fm, l0, c1, c2, h);
            call(2, &[s, x, v, x1, v1, fl0, fl1, fm, l0, c1, c2, h], [xr, vr, tr]);
            if s * vr > 0.0 {
                (xa, va, ta) = (xr, vr, tr);
                (x1, v1) = friction::slide_from(a, fr, s, xr, vr, fm, l0, c1, c2, tr, h, h);
                call(0, &[s, xr, vr, fm, l0, c1, c2, tr, h, h], [x1, v1, 0.0]);
            }
        }
        if s * v1 > 0.0 {
            return calls;
        }
        (x, t0) = friction::locate_stop(a, fr, s, ta, xa, va, x1, v1, fm, l0, c1, c2, h);
        call(1, &[s, ta, xa, va, x1, v1, fm, l0, c1, c2, h], [x, t0, 0.0]);
    }
    let kx = a.k * x;
    let fl0 = friction::interp(l0, c1, c2, t0 / h) - kx;
    let fa0 = fm + fl0;
    let s0 = dir(fa0);
    let m0 = fr.breakaway_margin(s0, fa0, fl0);
    let (tb, s) = if m0 > 0.0 {
        (t0, s0)
    } else {
        let fl1 = l1 - kx;
        let fa1 = fm + fl1;
        let s1 = dir(fa1);
        let m1 = fr.breakaway_margin(s1, fa1, fl1);
        if m1 <= 0.0 {
            return calls;
        }
        let m0s = fr.breakaway_margin(s1, fa0, fl0);
        let tb = friction::locate_breakaway(fr, s1, fm, kx, l0, c1, c2, t0, m0s, h, m1);
        call(3, &[s1, fm, kx, l0, c1, c2, t0, m0s, h, m1], [tb, 0.0, 0.0]);
        (tb, s1)
    };
    if tb != 0.0 {
        let (x1, v1) = friction::slide_from(a, fr, s, x, 0.0, fm, l0, c1, c2, tb, h, h);
        call(0, &[s, x, 0.0, fm, l0, c1, c2, tb, h, h], [x1, v1, 0.0]);
    }
    calls
}

/// The event locations and `slide_from` of the friction substep, each against its Rust
/// twin, bit for bit, on the arguments `friction::substep` passes them on the
/// records of [`probe_friction_substep_matches_rust`] (found by [`substep_calls`]):
/// where that probe says that a substep differs, this one says which piece does.
#[test]
fn probe_friction_locate_matches_rust() {
    let Some((p, _)) = prober("probe_friction_locate_matches_rust") else {
        return;
    };
    let calls: Vec<([u32; 27], [u32; 3])> = substep_records().iter().flat_map(substep_calls).collect();
    for (sel, name) in [
        "slide_from",
        "locate_stop",
        "locate_load_reversal",
        "locate_breakaway",
    ]
    .iter()
    .enumerate()
    {
        let these: Vec<&([u32; 27], [u32; 3])> = calls.iter().filter(|c| c.0[14] == sel as u32).collect();
        eprintln!("{name}: {} calls", these.len());
        assert!(these.len() >= 1000, "only {} calls of {name}", these.len());
        let recs: Vec<[u32; 27]> = these.iter().map(|c| c.0).collect();
        let want: std::collections::HashMap<[u32; 27], [u32; 3]> = these.iter().map(|c| (c.0, c.1)).collect();
        p.check("probe_friction_locate", &recs, |r| want[r]);
    }
}
