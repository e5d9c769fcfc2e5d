//! One platform instance through the whole trajectory: the 1 kHz loop that ties the
//! sensor, a controller, the plant and the metrics together.
//!
//! Order within control step k (t_k = k T):
//! 1. every leg's sensor samples the true extension `x(t_k)` (quantised, noisy) and
//!    updates its velocity estimate;
//! 2. the controller computes the duty from the reading and the set-point at t_k;
//! 3. the metrics take the true error `x(t_k) − x_d(t_k)` and the duty;
//! 4. the plant advances to t_{k+1} with the duty held.
//!
//! Every `log_every` steps (the 50 Hz frames) forward kinematics of the true leg
//! lengths gives the platform pose, compared with the desired pose.

use crate::controller::{Controller, ControllerState, Observation};
use crate::geometry::Joints;
use crate::kinematics::{self, FkOptions, Pose};
use crate::metrics::{Accumulator, RunMetrics};
use crate::plant::{self, Actuator, Disturbance, LegState};
use crate::real::Real;
use crate::rng;
use crate::sensor::{Sensor, SensorState};
use crate::trajectory::Setpoints;

/// Everything one instance needs, at precision `T`.
#[derive(Clone, Debug)]
pub struct Scenario<T> {
    pub joints: Joints<T>,
    /// True actuator of each leg.
    pub plant: [Actuator<T>; 6],
    /// Disturbance on each leg.
    pub disturbance: [Disturbance<T>; 6],
    /// True payload mass (kg) and the controller's estimate of it (kg).
    pub payload_kg: T,
    pub payload_nominal_kg: T,
    /// Each actuator's power at full duty (W).
    pub power_max_w: [T; 6],
    pub sensor: Sensor<T>,
    pub controller: Controller<T>,
    /// RK4 substeps per control period.
    pub substeps: u32,
    /// Control steps per logged frame (20 for 50 Hz at 1 kHz).
    pub log_every: usize,
    /// Focus tolerance on the z error (m).
    pub focus_tol_m: T,
    /// Random-number key.
    pub seed: u32,
    pub instance: u32,
}

/// One recorded control step, in report units (mm, mm/s, W, degrees).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct TraceStep {
    pub t_s: f64,
    pub l_d_mm: [f64; 6],
    pub l_mm: [f64; 6],
    pub l_meas_mm: [f64; 6],
    pub v_est_mm_s: [f64; 6],
    pub e_mm: [f64; 6],
    pub duty: [f64; 6],
    pub power_w: [f64; 6],
    pub s_mm_s: [f64; 6],
    pub abs_error_sum_mm: f64,
    pub total_power_w: f64,
    /// Desired pose (mm, deg).
    pub pose_d: [f64; 6],
    /// Pose from forward kinematics of the true lengths (mm, deg), on frames only.
    pub pose: Option<[f64; 6]>,
}

/// A run's time series.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    pub steps: Vec<TraceStep>,
}

/// Which steps to record: none, frames only (50 Hz) or every control step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Record {
    None,
    Frames,
    Every,
}

fn pose_report(p: &[f64; 6]) -> [f64; 6] {
    [p[0] * 1e3, p[1] * 1e3, p[2] * 1e3, p[3].to_degrees(), p[4].to_degrees(), p[5].to_degrees()]
}

/// Extension rate above which a run counts as diverged (m/s): ten times any
/// actuator's plausible no-load speed.
const RUNAWAY_SPEED_M_S: f64 = 10.0;

/// Runs one instance through the set-points.
pub fn simulate<T: Real>(sc: &Scenario<T>, sp: &Setpoints, record: Record) -> (RunMetrics, Trace) {
    let dt = T::c(sp.dt_s);
    let stroke = sc.sensor.stroke;
    let fk_opts = FkOptions::for_precision::<T>();
    let mut acc = Accumulator::<T>::default();
    let mut trace = Trace::default();
    let mut legs = [LegState::<T>::default(); 6];
    let mut sensors = [SensorState::<T>::default(); 6];
    let mut ctrl = [ControllerState::<T>::default(); 6];
    for i in 0..6 {
        legs[i].x = T::c(sp.x_d[0][i]);
        legs[i].v = T::c(sp.v_d[0][i]);
        sensors[i] = sc.sensor.start(sc.sensor.read(legs[i].x, T::zero()));
    }
    let mut fk_guess: Pose<T> = sp.pose[0].map(T::c);
    let runaway = T::c(RUNAWAY_SPEED_M_S);
    let stream_noise = 0u32;
    for k in 0..sp.len() {
        let t = T::c(k as f64 * sp.dt_s);
        let mut e = [T::zero(); 6];
        let mut duty = [T::zero(); 6];
        let mut unsat = [T::zero(); 6];
        let mut power = [T::zero(); 6];
        let mut s = [T::zero(); 6];
        let mut meas = [(T::zero(), T::zero()); 6];
        for i in 0..6 {
            let xi = if sc.sensor.noise_counts > T::zero() {
                rng::normal::<T>(sc.seed, sc.instance, stream_noise + i as u32, k as u32)
            } else {
                T::zero()
            };
            meas[i] = sc.sensor.sample(&mut sensors[i], legs[i].x, xi);
            let x_d = T::c(sp.x_d[k][i]);
            let obs = Observation {
                x: meas[i].0,
                v: meas[i].1,
                x_d,
                v_d: T::c(sp.v_d[k][i]),
                a_d: T::c(sp.a_d[k][i]),
                p_est: sc.payload_nominal_kg * T::c(sp.load_per_kg[k][i]),
            };
            let cmd = sc.controller.step(&mut ctrl[i], &obs, dt);
            e[i] = legs[i].x - x_d;
            duty[i] = cmd.duty;
            unsat[i] = cmd.unsaturated;
            s[i] = cmd.s;
            power[i] = cmd.duty.abs() * sc.power_max_w[i];
        }
        acc.add_step(&e, &duty, &unsat, &power, &s);

        let frame = k % sc.log_every == 0;
        let mut pose_out = None;
        if frame {
            let lengths: [T; 6] = std::array::from_fn(|i| sc.joints.stroke_min + legs[i].x);
            match kinematics::forward(&sc.joints, &lengths, &fk_guess, fk_opts) {
                Ok((pose, _)) => {
                    let err: [T; 6] = std::array::from_fn(|c| pose[c] - T::c(sp.pose[k][c]));
                    acc.add_frame(&err, sc.focus_tol_m);
                    fk_guess = pose;
                    pose_out = Some(pose_report(&pose.map(|v| v.f64())));
                }
                Err(_) => acc.add_failed_frame(),
            }
        }
        if record == Record::Every || (record == Record::Frames && frame) {
            let mm = |v: T| v.f64() * 1e3;
            trace.steps.push(TraceStep {
                t_s: t.f64(),
                l_d_mm: std::array::from_fn(|i| (sp.x_d[k][i] + sc.joints.stroke_min.f64()) * 1e3),
                l_mm: std::array::from_fn(|i| mm(legs[i].x + sc.joints.stroke_min)),
                l_meas_mm: std::array::from_fn(|i| mm(meas[i].0 + sc.joints.stroke_min)),
                v_est_mm_s: std::array::from_fn(|i| mm(meas[i].1)),
                e_mm: e.map(mm),
                duty: duty.map(|d| d.f64()),
                power_w: power.map(|p| p.f64()),
                s_mm_s: s.map(mm),
                abs_error_sum_mm: e.iter().map(|v| mm(v.abs())).sum(),
                total_power_w: power.iter().map(|p| p.f64()).sum(),
                pose_d: pose_report(&sp.pose[k]),
                pose: pose_out,
            });
        }

        if k + 1 == sp.len() {
            break;
        }
        for i in 0..6 {
            let load = sc.payload_kg * T::c(sp.load_per_kg[k][i]);
            acc.contacts[i] += plant::advance(
                &sc.plant[i],
                &mut legs[i],
                duty[i],
                load,
                &sc.disturbance[i],
                t,
                dt,
                sc.substeps,
                stroke,
            );
            if !(legs[i].x.is_finite() && legs[i].v.abs() < runaway) {
                acc.diverged = true;
            }
        }
        if acc.diverged {
            break;
        }
    }
    (acc.finish(sc.controller.kind(), sp.dt_s), trace)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerKind;
    use crate::study::Study;
    use std::path::Path;

    fn paper() -> Study {
        Study::parse(include_str!("../studies/paper.toml"), Path::new("studies/paper.toml")).unwrap()
    }

    fn headline(m: &RunMetrics) -> Vec<(&'static str, f64)> {
        let mut v = vec![
            ("mean_abs_error_sum_mm", m.mean_abs_error_sum_mm),
            ("peak_leg_error_mm", m.peak_leg_error_mm),
            ("mean_power_w", m.mean_power_w),
            ("focus_yield", m.focus_yield),
            ("mean_abs_duty_change_per_step", m.chattering.mean_abs_duty_change_per_step),
            ("max_pose_error.x_mm", m.max_pose_error.x_mm),
            ("max_pose_error.z_mm", m.max_pose_error.z_mm),
            ("rms_pose_error.z_mm", m.rms_pose_error.z_mm),
        ];
        for l in &m.legs {
            v.push(("leg rms_error_mm", l.rms_error_mm));
        }
        v
    }

    /// Item 3 of the model issue: refining the plant's internal step (RK4 substeps per
    /// 1 ms control period) from the study's 8 to 64 changes the study's metrics by
    /// less than 1e-3 relative.
    #[test]
    fn refining_the_internal_step_changes_metrics_by_less_than_1e_3() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        for kind in ControllerKind::ALL {
            let mut coarse = st.scenario::<f64>(kind);
            coarse.substeps = 8;
            let mut fine = coarse.clone();
            fine.substeps = 64;
            let (a, _) = simulate(&coarse, &sp, Record::None);
            let (b, _) = simulate(&fine, &sp, Record::None);
            for ((name, x), (_, y)) in headline(&a).into_iter().zip(headline(&b)) {
                let rel = (x - y).abs() / y.abs().max(1e-12);
                assert!(rel < 1e-3, "{}: {name}: {x} (8 substeps) vs {y} (64): relative {rel:.2e}", kind.label());
            }
        }
    }

    /// The f32 mirror against the f64 reference on the paper's study. The loop is
    /// chaotic at the level of single quantisation counts (a rounding difference flips
    /// a 12-bit count, which changes the next duty), so the paths are compared on the
    /// run's statistics, not step by step: 2 % on averages over the run.
    #[test]
    fn f32_path_agrees_with_the_f64_reference_on_the_run_metrics() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        for kind in ControllerKind::ALL {
            let (a, _) = simulate(&st.scenario::<f32>(kind), &sp, Record::None);
            let (b, _) = simulate(&st.scenario::<f64>(kind), &sp, Record::None);
            for (name, x, y) in [
                ("mean_abs_error_sum_mm", a.mean_abs_error_sum_mm, b.mean_abs_error_sum_mm),
                ("mean_power_w", a.mean_power_w, b.mean_power_w),
                ("rms_pose_error.z_mm", a.rms_pose_error.z_mm, b.rms_pose_error.z_mm),
            ] {
                let rel = (x - y).abs() / y.abs();
                assert!(rel < 0.02, "{}: {name}: f32 {x} vs f64 {y} ({rel:.2e})", kind.label());
            }
        }
    }

    #[test]
    fn a_diverging_instance_is_flagged_and_stops() {
        let st = paper();
        let sp = st.setpoints().unwrap();
        let mut sc = st.scenario::<f64>(ControllerKind::Smc);
        // a plant with negative damping runs away
        for a in &mut sc.plant {
            a.b = -1e5;
        }
        let (m, _) = simulate(&sc, &sp, Record::None);
        assert!(m.diverged);
        assert!(m.control_steps < sp.len());
    }
}
