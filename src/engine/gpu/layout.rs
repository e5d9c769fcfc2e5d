//! The buffers the shader reads and writes, as `#[repr(C)]` structs that bytemuck can
//! cast. Each mirrors a struct of `shaders/layout.wgsl` field for field; a test
//! checks every field's offset and the struct's size against naga's layout of the
//! WGSL. Only 4-byte scalars and arrays of them are used, so there is no padding
//! rule to get wrong: WGSL's storage layout and `repr(C)` agree by construction.

use crate::kernel::metrics::Accumulator;
use crate::kernel::{InstanceSpec, RunSpec};
use crate::model::controller::pi::{self, AntiWindup};
use crate::model::controller::{Controller, Switching};
use crate::model::friction::Friction;
use crate::model::plant::Drive;
use crate::model::sensor::Sensor;
use bytemuck::{Pod, Zeroable};

/// Legs of the platform: the length of every per-leg array here and in the shader.
pub const LEGS: usize = 6;

/// Coordinates of a pose `[x, y, z, α, β, γ]`.
pub const POSE_COORDS: usize = 6;

/// `Run::kind`: which control law.
pub const CONTROLLER_PI: u32 = 0;
pub const CONTROLLER_SMC: u32 = 1;
pub const CONTROLLER_SUPER_TWISTING: u32 = 2;

/// `Run::pi_anti_windup`: the PI's anti-windup.
pub const ANTI_WINDUP_CLAMP: u32 = 0;
pub const ANTI_WINDUP_CONDITIONAL: u32 = 1;
pub const ANTI_WINDUP_NONE: u32 = 2;

/// `Run::switching`: the SMC's switching function.
pub const SWITCHING_TANH: u32 = 0;
pub const SWITCHING_SIGN: u32 = 1;

/// `struct Run`: what every instance of a dispatch shares.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuRun {
    pub dt: f32,
    pub stroke: f32,
    pub stroke_min: f32,
    pub max_count: f32,
    pub alpha: f32,
    pub focus_tol: f32,
    pub fk_tol: f32,
    pub runaway: f32,
    pub kind: u32,
    pub switching: u32,
    pub p_per_m: f32,
    pub i_per_m_s: f32,
    /// The PI's firmware form ([`crate::model::controller::pi`]): its anti-windup
    /// (`ANTI_WINDUP_*`), the integrator's deadband (m), its leak λ (1/s; 0: none) with
    /// the leak's factors over one control period as [`pi::leak_factors`] gives them in
    /// f32 (ρ, and the error's weight in s), and the output deadband (fraction of full
    /// duty).
    pub pi_anti_windup: u32,
    pub pi_deadband: f32,
    pub pi_leak: f32,
    pub pi_leak_rho: f32,
    pub pi_leak_weight: f32,
    pub pi_output_deadband: f32,
    pub lambda_p: f32,
    pub lambda_i: f32,
    pub eta: f32,
    pub phi: f32,
    /// The super-twisting gains (duty per √(m/s), duty per second).
    pub k1: f32,
    pub k2: f32,
    pub model_m: f32,
    pub model_b: f32,
    pub model_k: f32,
    pub model_f_max: f32,
    /// The surface laws' nominal Coulomb term: `F̂_c` (N; 0: none) and the width `w` of
    /// its smooth sign (m/s).
    pub coulomb_model: f32,
    pub coulomb_width: f32,
    pub substeps: u32,
    pub log_every: u32,
    pub seed: u32,
    pub n_steps: u32,
    pub step_begin: u32,
    pub step_end: u32,
    pub n_instances: u32,
    pub row_width: u32,
    pub fk_iterations: u32,
    /// The band of the bound check on |s_true| (m/s; +∞: none).
    pub band: f32,
    /// Steps after entry before the settled maximum starts.
    pub settle_steps: u32,
    /// The velocity a leg at rest breaks away from: 0 (m/s). The friction substep reads
    /// it from here rather than writing the literal, so that the shader compiler cannot
    /// specialise the RK4 step on a constant zero velocity (Mesa then factors
    /// `(h/2) k1v + (h/2) k2v` into `(h/2) (k1v + k2v)`, which rounds differently from
    /// the CPU's step).
    pub rest_v: f32,
    /// 1, read from here for the same reason: the end of a substep as a fraction of
    /// it, where a literal one would let the compiler fold `l0 + 1 (c1 + 1 c2)` into a
    /// sum of three terms that it may then reorder.
    pub one: f32,
    pub base: [f32; 3 * LEGS],
    pub platform: [f32; 3 * LEGS],
}

/// `struct Leg`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuLeg {
    pub m: f32,
    pub b: f32,
    pub k: f32,
    pub f_max: f32,
    pub power_max: f32,
    pub amp: f32,
    pub omega: f32,
    pub phase: f32,
    pub rot_c: f32,
    pub rot_s: f32,
    /// The actuator's friction, [`Friction::<f32>::new`]'s coefficients: Coulomb F_c,
    /// Stribeck excess F_s − F_c, 1/v_s, and the screw's losses per newton of load while
    /// the motor drives (1/η_f − 1) and while the load drives (1 − η_b).
    pub f_c: f32,
    pub f_sc: f32,
    pub inv_vs: f32,
    pub c_drive: f32,
    pub c_back: f32,
    /// The drive, [`Drive::<f32>::new`]'s coefficients: the PWM deadband δ and
    /// 1/(1 − δ), the electrical lag's e^{−h/τ} and substep-average weight, and half
    /// the backlash (m). The leg is 20 words (an instance a whole number of 16-byte
    /// rows).
    pub deadband: f32,
    pub deadband_gain: f32,
    pub lag_decay: f32,
    pub lag_gain: f32,
    pub half_gap: f32,
}

/// `struct Instance`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuInstance {
    pub legs: [GpuLeg; LEGS],
    pub payload: f32,
    pub payload_nominal: f32,
    pub noise: f32,
    pub index: u32,
}

/// `struct LegState`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuLegState {
    pub x: f32,
    pub v: f32,
    pub in_contact: u32,
    pub x_prev: f32,
    pub v_est: f32,
    pub integral: f32,
    pub prev_duty: f32,
    /// The super-twisting integrator (duty; 0 under the other laws).
    pub w: f32,
    /// The motor's current as a fraction of full duty (the electrical lag's state).
    pub current: f32,
    /// The flank the nut rests on, ±1 (backlash's state).
    pub flank: f32,
}

/// `struct State`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuState {
    pub legs: [GpuLegState; LEGS],
    pub guess: [f32; POSE_COORDS],
    pub alive: u32,
    pub pad: u32,
}

/// `struct Accum`: the raw sums of [`Accumulator`].
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GpuAccum {
    pub steps: u32,
    pub frames: u32,
    pub focused: u32,
    pub fk_failures: u32,
    pub diverged: u32,
    pub peak_total_power: f32,
    pub sum_abs_s: f32,
    pub sum_sq_s: f32,
    pub max_abs_s: f32,
    pub pad0: u32,
    pub pad1: u32,
    pub pad2: u32,
    pub sum_abs_e: [f32; 6],
    pub sum_sq_e: [f32; 6],
    pub max_e: [f32; 6],
    pub min_e: [f32; 6],
    pub sum_power: [f32; 6],
    pub max_power: [f32; 6],
    pub sum_abs_dd: [f32; 6],
    pub reversals: [u32; 6],
    pub saturated: [u32; 6],
    pub contacts: [u32; 6],
    pub max_pose: [f32; 6],
    pub sum_sq_pose: [f32; 6],
    pub reach_step: [u32; 6],
    pub max_s_after: [f32; 6],
    pub max_s_settled: [f32; 6],
}

impl GpuRun {
    /// The shared parameters of `run` over `n_steps` control steps.
    pub fn new(run: &RunSpec, n_steps: usize) -> Self {
        let joints = run.geometry.joints::<f32>();
        let sensor = Sensor::<f32>::new(
            run.sensor_bits,
            run.geometry.stroke_m(),
            run.velocity_cutoff_hz,
            run.dt_s,
        );
        let flat = |p: &[[f32; 3]; 6]| {
            let mut out = [0.0f32; 18];
            for i in 0..6 {
                out[3 * i..3 * i + 3].copy_from_slice(&p[i]);
            }
            out
        };
        let c: Controller<f32> = run.controller.cast();
        let mut g = GpuRun {
            dt: run.dt_s as f32,
            stroke: sensor.stroke,
            stroke_min: joints.stroke_min,
            max_count: sensor.max_count,
            alpha: sensor.alpha,
            focus_tol: run.focus_tol_m as f32,
            fk_tol: run.fk_options::<f32>().tolerance_m as f32,
            runaway: crate::kernel::RUNAWAY_SPEED_M_S as f32,
            substeps: run.substeps,
            log_every: run.log_every as u32,
            seed: run.seed,
            n_steps: n_steps as u32,
            fk_iterations: run.fk_iterations as u32,
            band: run.kernel_band_m_s() as f32,
            settle_steps: run.settle_steps,
            rest_v: 0.0,
            one: 1.0,
            base: flat(&joints.base),
            platform: flat(&joints.platform),
            ..Zeroable::zeroed()
        };
        match c {
            Controller::Pi(p) => {
                g.kind = CONTROLLER_PI;
                g.p_per_m = p.p_per_m;
                g.i_per_m_s = p.i_per_m_s;
                g.pi_anti_windup = match p.anti_windup {
                    AntiWindup::Clamp => ANTI_WINDUP_CLAMP,
                    AntiWindup::Conditional => ANTI_WINDUP_CONDITIONAL,
                    AntiWindup::Off => ANTI_WINDUP_NONE,
                };
                g.pi_deadband = p.deadband_m;
                g.pi_leak = p.leak_per_s;
                (g.pi_leak_rho, g.pi_leak_weight) = pi::leak_factors(p.leak_per_s, run.dt_s as f32);
                g.pi_output_deadband = p.output_deadband;
            }
            Controller::Smc(s) => {
                g.kind = CONTROLLER_SMC;
                g.switching = match s.switching {
                    Switching::Tanh => SWITCHING_TANH,
                    Switching::Sign => SWITCHING_SIGN,
                };
                g.lambda_p = s.lambda_p;
                g.lambda_i = s.lambda_i;
                g.eta = s.eta;
                g.phi = s.phi;
                g.model_m = s.model.m;
                g.model_b = s.model.b;
                g.model_k = s.model.k;
                g.model_f_max = s.model.f_max;
                g.coulomb_model = s.coulomb.force;
                g.coulomb_width = s.coulomb.width;
            }
            Controller::SuperTwisting(s) => {
                g.kind = CONTROLLER_SUPER_TWISTING;
                g.lambda_p = s.lambda_p;
                g.lambda_i = s.lambda_i;
                g.k1 = s.k1;
                g.k2 = s.k2;
                g.model_m = s.model.m;
                g.model_b = s.model.b;
                g.model_k = s.model.k;
                g.model_f_max = s.model.f_max;
                g.coulomb_model = s.coulomb.force;
                g.coulomb_width = s.coulomb.width;
            }
        }
        g
    }
}

impl GpuInstance {
    /// An instance at f32, with the disturbance's half-substep rotation and the friction
    /// coefficients computed in f64 exactly as the CPU kernel computes them.
    pub fn new(inst: &InstanceSpec, run: &RunSpec) -> Self {
        let half_substep = run.dt_s / run.substeps as f64 / 2.0;
        GpuInstance {
            legs: std::array::from_fn(|i| {
                let l = &inst.legs[i];
                let d = crate::model::plant::Disturbance::<f32>::new(
                    l.disturbance_amplitude_n,
                    l.disturbance_omega_rad_s,
                    l.disturbance_phase_rad,
                    half_substep,
                );
                let fr = Friction::<f32>::new(&l.friction);
                let dr = Drive::<f32>::new(&l.drive, 2.0 * half_substep);
                GpuLeg {
                    m: l.actuator.m as f32,
                    b: l.actuator.b as f32,
                    k: l.actuator.k as f32,
                    f_max: l.actuator.f_max as f32,
                    power_max: l.power_max_w as f32,
                    amp: d.amplitude_n,
                    omega: d.omega_rad_s,
                    phase: d.phase_rad,
                    rot_c: d.rot_c,
                    rot_s: d.rot_s,
                    f_c: fr.f_c,
                    f_sc: fr.f_sc,
                    inv_vs: fr.inv_vs,
                    c_drive: fr.c_drive,
                    c_back: fr.c_back,
                    deadband: dr.deadband,
                    deadband_gain: dr.deadband_gain,
                    lag_decay: dr.lag_decay,
                    lag_gain: dr.lag_gain,
                    half_gap: dr.half_gap,
                }
            }),
            payload: inst.payload_kg as f32,
            payload_nominal: inst.payload_nominal_kg as f32,
            noise: inst.noise_counts as f32,
            index: inst.index,
        }
    }
}

impl GpuAccum {
    /// Empty sums (extremes at ±∞), as [`Accumulator::default`].
    pub fn empty() -> Self {
        GpuAccum::from(&Accumulator::<f32>::default())
    }

    /// Back to the kernel-independent form.
    pub fn to_accumulator(&self) -> Accumulator<f32> {
        Accumulator {
            steps: self.steps as usize,
            sum_abs_e: self.sum_abs_e,
            sum_sq_e: self.sum_sq_e,
            max_e: self.max_e,
            min_e: self.min_e,
            sum_power: self.sum_power,
            max_power: self.max_power,
            peak_total_power: self.peak_total_power,
            sum_abs_dd: self.sum_abs_dd,
            reversals: self.reversals,
            saturated: self.saturated,
            sum_abs_s: self.sum_abs_s,
            sum_sq_s: self.sum_sq_s,
            max_abs_s: self.max_abs_s,
            frames: self.frames as usize,
            focused: self.focused as usize,
            max_pose: self.max_pose,
            sum_sq_pose: self.sum_sq_pose,
            contacts: self.contacts,
            reach_step: self.reach_step,
            max_s_after: self.max_s_after,
            max_s_settled: self.max_s_settled,
            fk_failures: self.fk_failures,
            diverged: self.diverged != 0,
        }
    }
}

impl From<&Accumulator<f32>> for GpuAccum {
    fn from(a: &Accumulator<f32>) -> Self {
        GpuAccum {
            steps: a.steps as u32,
            frames: a.frames as u32,
            focused: a.focused as u32,
            fk_failures: a.fk_failures,
            diverged: a.diverged as u32,
            peak_total_power: a.peak_total_power,
            sum_abs_s: a.sum_abs_s,
            sum_sq_s: a.sum_sq_s,
            max_abs_s: a.max_abs_s,
            pad0: 0,
            pad1: 0,
            pad2: 0,
            sum_abs_e: a.sum_abs_e,
            sum_sq_e: a.sum_sq_e,
            max_e: a.max_e,
            min_e: a.min_e,
            sum_power: a.sum_power,
            max_power: a.max_power,
            sum_abs_dd: a.sum_abs_dd,
            reversals: a.reversals,
            saturated: a.saturated,
            contacts: a.contacts,
            max_pose: a.max_pose,
            sum_sq_pose: a.sum_sq_pose,
            reach_step: a.reach_step,
            max_s_after: a.max_s_after,
            max_s_settled: a.max_s_settled,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    /// naga's view of a WGSL struct: member name → offset, and the struct's size.
    fn wgsl_layout(name: &str) -> (Vec<(String, u32)>, u32) {
        let source = crate::engine::gpu::shader::shader_source();
        let module = naga::front::wgsl::parse_str(&source).expect("the shader parses");
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).unwrap();
        for (handle, ty) in module.types.iter() {
            if ty.name.as_deref() == Some(name) {
                if let naga::TypeInner::Struct { members, span } = &ty.inner {
                    let fields = members
                        .iter()
                        .map(|m| (m.name.clone().unwrap(), m.offset))
                        .collect();
                    assert_eq!(layouter[handle].size, *span);
                    return (fields, *span);
                }
            }
        }
        panic!("no struct {name} in the shader");
    }

    macro_rules! check_layout {
        ($rust:ty, $wgsl:literal, [$($field:ident),* $(,)?]) => {{
            let (fields, size) = wgsl_layout($wgsl);
            let rust: Vec<(&str, usize)> = vec![$((stringify!($field), offset_of!($rust, $field))),*];
            assert_eq!(fields.len(), rust.len(), "{}: WGSL has {} members, Rust {}", $wgsl, fields.len(), rust.len());
            for ((wn, wo), (rn, ro)) in fields.iter().zip(&rust) {
                assert_eq!(wn, rn, "{}: member order", $wgsl);
                assert_eq!(*wo as usize, *ro, "{}.{}: WGSL offset {} vs Rust {}", $wgsl, wn, wo, ro);
            }
            assert_eq!(size as usize, size_of::<$rust>(), "{}: size", $wgsl);
        }};
    }

    /// Every struct the host shares with the shader (through a storage binding,
    /// directly, as an array's element or as a member) is one the test below checks.
    #[test]
    fn every_host_shared_wgsl_struct_is_checked() {
        let source = crate::engine::gpu::shader::shader_source();
        let module = naga::front::wgsl::parse_str(&source).unwrap();
        let mut shared = std::collections::BTreeSet::new();
        let mut todo: Vec<naga::Handle<naga::Type>> = module
            .global_variables
            .iter()
            .filter(|(_, g)| matches!(g.space, naga::AddressSpace::Storage { .. }))
            .map(|(_, g)| g.ty)
            .collect();
        while let Some(t) = todo.pop() {
            let ty = &module.types[t];
            match &ty.inner {
                naga::TypeInner::Struct { members, .. } => {
                    shared.insert(ty.name.clone().unwrap());
                    todo.extend(members.iter().map(|m| m.ty));
                }
                naga::TypeInner::Array { base, .. } => todo.push(*base),
                _ => {}
            }
        }
        let checked: std::collections::BTreeSet<String> =
            ["Run", "Leg", "Instance", "LegState", "State", "Accum"]
                .map(String::from)
                .into();
        assert_eq!(shared, checked);
    }

    #[test]
    fn rust_structs_match_the_wgsl_layout() {
        check_layout!(
            GpuRun,
            "Run",
            [
                dt,
                stroke,
                stroke_min,
                max_count,
                alpha,
                focus_tol,
                fk_tol,
                runaway,
                kind,
                switching,
                p_per_m,
                i_per_m_s,
                pi_anti_windup,
                pi_deadband,
                pi_leak,
                pi_leak_rho,
                pi_leak_weight,
                pi_output_deadband,
                lambda_p,
                lambda_i,
                eta,
                phi,
                k1,
                k2,
                model_m,
                model_b,
                model_k,
                model_f_max,
                coulomb_model,
                coulomb_width,
                substeps,
                log_every,
                seed,
                n_steps,
                step_begin,
                step_end,
                n_instances,
                row_width,
                fk_iterations,
                band,
                settle_steps,
                rest_v,
                one,
                base,
                platform
            ]
        );
        check_layout!(
            GpuLeg,
            "Leg",
            [
                m,
                b,
                k,
                f_max,
                power_max,
                amp,
                omega,
                phase,
                rot_c,
                rot_s,
                f_c,
                f_sc,
                inv_vs,
                c_drive,
                c_back,
                deadband,
                deadband_gain,
                lag_decay,
                lag_gain,
                half_gap
            ]
        );
        check_layout!(
            GpuInstance,
            "Instance",
            [legs, payload, payload_nominal, noise, index]
        );
        check_layout!(
            GpuLegState,
            "LegState",
            [x, v, in_contact, x_prev, v_est, integral, prev_duty, w, current, flank]
        );
        check_layout!(GpuState, "State", [legs, guess, alive, pad]);
        check_layout!(
            GpuAccum,
            "Accum",
            [
                steps,
                frames,
                focused,
                fk_failures,
                diverged,
                peak_total_power,
                sum_abs_s,
                sum_sq_s,
                max_abs_s,
                pad0,
                pad1,
                pad2,
                sum_abs_e,
                sum_sq_e,
                max_e,
                min_e,
                sum_power,
                max_power,
                sum_abs_dd,
                reversals,
                saturated,
                contacts,
                max_pose,
                sum_sq_pose,
                reach_step,
                max_s_after,
                max_s_settled
            ]
        );
    }
}
