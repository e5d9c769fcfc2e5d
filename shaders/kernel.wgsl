// hexrobust's simulation kernel on the GPU: whole platform instances through the
// trajectory, mirroring the CPU kernel of src/kernel/mod.rs operation for operation in
// f32 (sensor, PI, SMC or super-twisting SMC, the RK4 plant with or without actuator
// friction, the step metrics and forward kinematics at the 50 Hz frames). Host code:
// src/engine/gpu/. The module is assembled by src/engine/gpu/shader.rs: a generated
// prelude of constants, then the files of shaders/ (layout, rng, mathf, sensor, linalg,
// kinematics, controllers, friction, this one).
//
// One invocation per instance, looping over its six legs. Forward kinematics couples
// the legs at every frame (a 6x6 solve on the six lengths); with one invocation per
// leg it would need a workgroup barrier and shared memory per frame and six times the
// per-invocation bookkeeping, for work that is small next to the six plants. The cost
// of one invocation per instance is register pressure: six legs of state (~60 floats)
// live in private memory, which GPUs spill to cache; occupancy, not arithmetic, bounds
// this kernel.
//
// The kernel runs control steps [step_begin, step_end) and keeps its state in `state`
// between dispatches, so the host can split a long trajectory into dispatches that
// each finish well inside an OS watchdog.

// Whether the plant models friction at all. The host compiles the kernel twice: with
// FRICTION = false for batches whose legs have no friction, which then run the
// frictionless plant alone (no friction code to execute under a lane mask, as lavapipe
// does with branches, or to hold registers for), and with FRICTION = true for batches
// with friction, where each leg takes the frictionless plant or advance_with_friction
// by its own coefficients.
override FRICTION: bool = true;

// A leg's state after one control period with friction, and its new end-stop contacts.
struct FrictionAdvance {
    x: f32,
    v: f32,
    in_contact: u32,
    contacts: u32,
    current: f32,
}

// plant::Drive::effective_duty: the duty past the PWM deadband, sgn(d) max(|d| − δ, 0) / (1 − δ).
fn effective_duty(lp: Leg, d: f32) -> f32 {
    let m = max(abs(d) - lp.deadband, 0.0) * lp.deadband_gain;
    return select(m, -m, d < 0.0);
}

// plant::advance_with_friction for a leg with friction, from (x, v, contact) and the
// motor's current cur0 over one control period from t0 with the effective duty de held:
// the motor force F_max i on the motor side (i the electrical lag's average over each
// substep, plant::Drive::lag_substep; de itself without a lag),
// the leg load and the disturbance (at the RK4 stage times, by rotating its phasor) on
// the rod side, each substep by friction_substep, then the end-stops. A leg stuck on a
// stop keeps its contact (plant::held_on_stop), so pressing it harder later counts no
// new arrival.
fn advance_with_friction(lp: Leg, x0: f32, v0: f32, contact0: u32, de: f32, cur0: f32, load: f32, t0: f32,
    h: f32, substeps: u32, stroke: f32) -> FrictionAdvance {
    var cur = cur0;
    var x = x0;
    var v = v0;
    var contact = contact0;
    var contacts = 0u;
    let sc = sin_cos_k(lp.omega * t0 + lp.phase);
    var sn = sc.x;
    var cs = sc.y;
    for (var j = 0u; j < substeps; j++) {
        let d0 = lp.amp * sn;
        let sn1 = sn * lp.rot_c + cs * lp.rot_s;
        let cs1 = cs * lp.rot_c - sn * lp.rot_s;
        let dm = lp.amp * sn1;
        sn = sn1 * lp.rot_c + cs1 * lp.rot_s;
        cs = cs1 * lp.rot_c - sn1 * lp.rot_s;
        let d1 = lp.amp * sn;
        let gap = cur - de;
        let fm = lp.f_max * (de + gap * lp.lag_gain);
        cur = de + gap * lp.lag_decay;
        let e = friction_substep(lp, x, v, fm, load + d0, load + dm, load + d1, h);
        x = e.x;
        v = e.y;
        var hit = false;
        if (x < 0.0) {
            x = 0.0;
            v = max(v, 0.0);
            hit = true;
        } else if (x > stroke) {
            x = stroke;
            v = min(v, 0.0);
            hit = true;
        }
        let held = (contact != 0u) & (v == 0.0) & ((x == 0.0) | (x == stroke));
        let touching = hit | held;
        if (touching && contact == 0u) {
            contacts += 1u;
        }
        contact = select(0u, 1u, touching);
    }
    return FrictionAdvance(x, v, contact, contacts, cur);
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn simulate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.y * run.row_width + gid.x;
    if (id >= run.n_instances) {
        return;
    }
    var st = states[id];
    if (st.alive == 0u) {
        return;
    }
    let inst = instances[id];
    var acc = accums[id];
    let dt = run.dt;
    let h = dt / f32(run.substeps);
    for (var k = run.step_begin; k < run.step_end; k++) {
        let row = k * SETPOINT_STRIDE;
        // 1-3: sensor, controller, step metrics
        var duty: array<f32, LEGS>;
        var total = 0.0;
        for (var i = 0u; i < LEGS; i++) {
            let lp = inst.legs[i];
            var noise = 0.0;
            if (inst.noise > 0.0) {
                noise = inst.noise * normal(run.seed, inst.index, i, k);
            }
            let load_per_kg = setpoints[row + SETPOINT_LEG_FLOATS * i + 3u];
            if (lp.half_gap != 0.0) {
                // backlash: the flank the thread load at this sample presses the nut on
                let sc = sin_cos_k(lp.omega * (f32(k) * dt) + lp.phase);
                let fl = inst.payload * load_per_kg + lp.amp * sc.x - lp.k * st.legs[i].x;
                if (fl > 0.0) {
                    st.legs[i].flank = 1.0;
                } else if (fl < 0.0) {
                    st.legs[i].flank = -1.0;
                }
            }
            // the rod's extension: what the sensor and every error read
            let x_true = st.legs[i].x + lp.half_gap * st.legs[i].flank;
            let xm = sensor_read(x_true, noise, run.stroke, run.max_count);
            let raw = (xm - st.legs[i].x_prev) / dt;
            let vm = st.legs[i].v_est + run.alpha * (raw - st.legs[i].v_est);
            st.legs[i].v_est = vm;
            st.legs[i].x_prev = xm;

            let x_d = setpoints[row + SETPOINT_LEG_FLOATS * i];
            let v_d = setpoints[row + SETPOINT_LEG_FLOATS * i + 1u];
            let a_d = setpoints[row + SETPOINT_LEG_FLOATS * i + 2u];
            let p_est = inst.payload_nominal * load_per_kg;
            let cmd = control(st.legs[i].integral, st.legs[i].w, xm, vm, x_d, v_d, a_d, p_est, dt);
            st.legs[i].integral = cmd.integral;
            st.legs[i].w = cmd.w;
            let u = cmd.u;
            let s = cmd.s;
            let d = min(max(u, -1.0), 1.0);
            duty[i] = d;
            if (abs(u) > 1.0) {
                acc.saturated[i] += 1u;
            }
            let e = x_true - x_d;
            acc.sum_abs_e[i] = acc.sum_abs_e[i] + abs(e);
            acc.sum_sq_e[i] = acc.sum_sq_e[i] + e * e;
            acc.max_e[i] = max(acc.max_e[i], e);
            acc.min_e[i] = min(acc.min_e[i], e);
            let p = abs(d) * lp.power_max;
            acc.sum_power[i] = acc.sum_power[i] + p;
            acc.max_power[i] = max(acc.max_power[i], p);
            total = total + p;
            if (k != 0u) {
                acc.sum_abs_dd[i] = acc.sum_abs_dd[i] + abs(d - st.legs[i].prev_duty);
                if (d * st.legs[i].prev_duty < 0.0) {
                    acc.reversals[i] += 1u;
                }
            }
            st.legs[i].prev_duty = d;
            let sa = abs(s);
            acc.sum_abs_s = acc.sum_abs_s + sa;
            acc.sum_sq_s = acc.sum_sq_s + sa * sa;
            acc.max_abs_s = max(acc.max_abs_s, sa);
            // the bound check on the true state's sliding variable (PI: lambdas are 0)
            var lam_p = 0.0;
            var lam_i = 0.0;
            if (run.kind == CONTROLLER_SMC || run.kind == CONTROLLER_SUPER_TWISTING) {
                lam_p = run.lambda_p;
                lam_i = run.lambda_i;
            }
            let s_true = ((st.legs[i].v - v_d) + lam_p * (x_true - x_d)) + lam_i * st.legs[i].integral;
            let st_abs = abs(s_true);
            if (acc.reach_step[i] == NOT_REACHED && st_abs <= run.band) {
                acc.reach_step[i] = k;
            }
            if (acc.reach_step[i] != NOT_REACHED) {
                acc.max_s_after[i] = max(acc.max_s_after[i], st_abs);
                if (k >= acc.reach_step[i] + run.settle_steps) {
                    acc.max_s_settled[i] = max(acc.max_s_settled[i], st_abs);
                }
            }
        }
        acc.peak_total_power = max(acc.peak_total_power, total);
        acc.steps += 1u;

        // 4: forward kinematics of the true lengths at the frames
        if (k % run.log_every == 0u) {
            acc.frames += 1u;
            var goal: array<f32, LEGS>;
            for (var i = 0u; i < LEGS; i++) {
                goal[i] = run.stroke_min + (st.legs[i].x + inst.legs[i].half_gap * st.legs[i].flank);
            }
            let fk = fk_fixed(goal, st.guess);
            let a = fk.pose;
            let ok = fk.ok;
            if (ok) {
                for (var c = 0u; c < POSE_COORDS; c++) {
                    let err = a[c] - setpoints[row + SETPOINT_POSE + c];
                    acc.max_pose[c] = max(acc.max_pose[c], abs(err));
                    acc.sum_sq_pose[c] = acc.sum_sq_pose[c] + err * err;
                }
                if (abs(a[2] - setpoints[row + SETPOINT_POSE + 2u]) <= run.focus_tol) {
                    acc.focused += 1u;
                }
                st.guess = a;
            } else {
                acc.fk_failures += 1u;
                for (var c = 0u; c < POSE_COORDS; c++) {
                    st.guess[c] = setpoints[row + SETPOINT_POSE + c];
                }
            }
        }

        // 5: the plant over one control period (src/model/plant.rs): a leg without friction
        // by the RK4 of plant::advance, one with it by advance_with_friction
        if (k + 1u < run.n_steps) {
            let t0 = f32(k) * dt;
            var finite = true;
            for (var i = 0u; i < LEGS; i++) {
                let lp = inst.legs[i];
                let load = inst.payload * setpoints[row + SETPOINT_LEG_FLOATS * i + 3u];
                var x = st.legs[i].x;
                var v = st.legs[i].v;
                var contact = st.legs[i].in_contact;
                var cur = st.legs[i].current;
                let de = effective_duty(lp, duty[i]);
                if (!FRICTION || friction_is_none(lp)) {
                    let sc = sin_cos_k(lp.omega * t0 + lp.phase);
                    var sn = sc.x;
                    var cs = sc.y;
                    for (var j = 0u; j < run.substeps; j++) {
                        // the substep's motor force: the electrical lag's average over it
                        let gap = cur - de;
                        let drive = lp.f_max * (de + gap * lp.lag_gain) + load;
                        cur = de + gap * lp.lag_decay;
                        let f0 = drive + lp.amp * sn;
                        let sn1 = sn * lp.rot_c + cs * lp.rot_s;
                        let cs1 = cs * lp.rot_c - sn * lp.rot_s;
                        let fm = drive + lp.amp * sn1;
                        sn = sn1 * lp.rot_c + cs1 * lp.rot_s;
                        cs = cs1 * lp.rot_c - sn1 * lp.rot_s;
                        let f1 = drive + lp.amp * sn;
                        let k1x = v;
                        let k1v = (f0 - lp.b * v - lp.k * x) / lp.m;
                        let k2x = v + 0.5 * h * k1v;
                        let k2v = (fm - lp.b * k2x - lp.k * (x + 0.5 * h * k1x)) / lp.m;
                        let k3x = v + 0.5 * h * k2v;
                        let k3v = (fm - lp.b * k3x - lp.k * (x + 0.5 * h * k2x)) / lp.m;
                        let k4x = v + h * k3v;
                        let k4v = (f1 - lp.b * k4x - lp.k * (x + h * k3x)) / lp.m;
                        x = x + h * RK4_SIXTH * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
                        v = v + h * RK4_SIXTH * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
                        var touching = false;
                        if (x < 0.0) {
                            x = 0.0;
                            v = max(v, 0.0);
                            touching = true;
                        } else if (x > run.stroke) {
                            x = run.stroke;
                            v = min(v, 0.0);
                            touching = true;
                        }
                        if (touching && contact == 0u) {
                            acc.contacts[i] += 1u;
                        }
                        contact = select(0u, 1u, touching);
                    }
                } else {
                    let r = advance_with_friction(lp, x, v, contact, de, cur, load, t0, h, run.substeps,
                        run.stroke);
                    x = r.x;
                    v = r.v;
                    contact = r.in_contact;
                    cur = r.current;
                    acc.contacts[i] += r.contacts;
                }
                st.legs[i].x = x;
                st.legs[i].v = v;
                st.legs[i].in_contact = contact;
                st.legs[i].current = cur;
                finite = finite && abs(x) < FINITE_BOUND && abs(v) < run.runaway;
            }
            if (!finite) {
                st.alive = 0u;
                acc.diverged = 1u;
                break;
            }
        }
    }
    states[id] = st;
    accums[id] = acc;
}
