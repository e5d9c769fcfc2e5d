// hexrobust's simulation kernel on the GPU: whole platform instances through the
// trajectory, mirroring the CPU kernel of src/sim.rs operation for operation in f32
// (sensor, PI or SMC, the RK4 plant, the step metrics and forward kinematics at the
// 50 Hz frames). Host code: src/gpu.rs. Layouts: src/gpu/layout.rs (tested against the
// structs below by naga reflection).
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

struct Run {
    dt: f32,
    stroke: f32,
    stroke_min: f32,
    max_count: f32,
    alpha: f32,
    focus_tol: f32,
    fk_tol: f32,
    runaway: f32,
    kind: u32,          // 0 = PI, 1 = SMC
    switching: u32,     // 0 = tanh, 1 = sign
    p_per_m: f32,
    i_per_m_s: f32,
    lambda_p: f32,
    lambda_i: f32,
    eta: f32,
    phi: f32,
    model_m: f32,
    model_b: f32,
    model_k: f32,
    model_f_max: f32,
    substeps: u32,
    log_every: u32,
    seed: u32,
    n_steps: u32,
    step_begin: u32,
    step_end: u32,
    n_instances: u32,
    row_width: u32,
    fk_iterations: u32,
    // the band of the bound check on |s_true| (m/s)
    band: f32,
    // steps after entry before the settled maximum starts
    settle_steps: u32,
    pad2: u32,
    base: array<f32, 18>,
    platform: array<f32, 18>,
}

struct Leg {
    m: f32,
    b: f32,
    k: f32,
    f_max: f32,
    power_max: f32,
    amp: f32,
    omega: f32,
    phase: f32,
    rot_c: f32,
    rot_s: f32,
}

struct Instance {
    legs: array<Leg, 6>,
    payload: f32,
    payload_nominal: f32,
    noise: f32,
    index: u32,
}

struct LegState {
    x: f32,
    v: f32,
    in_contact: u32,
    x_prev: f32,
    v_est: f32,
    integral: f32,
    prev_duty: f32,
    pad: f32,
}

struct State {
    legs: array<LegState, 6>,
    guess: array<f32, 6>,
    alive: u32,
    pad: u32,
}

struct Accum {
    steps: u32,
    frames: u32,
    focused: u32,
    fk_failures: u32,
    diverged: u32,
    peak_total_power: f32,
    sum_abs_s: f32,
    sum_sq_s: f32,
    max_abs_s: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
    sum_abs_e: array<f32, 6>,
    sum_sq_e: array<f32, 6>,
    max_e: array<f32, 6>,
    min_e: array<f32, 6>,
    sum_power: array<f32, 6>,
    max_power: array<f32, 6>,
    sum_abs_dd: array<f32, 6>,
    reversals: array<u32, 6>,
    saturated: array<u32, 6>,
    contacts: array<u32, 6>,
    max_pose: array<f32, 6>,
    sum_sq_pose: array<f32, 6>,
    // per leg: first step with |s_true| <= band (0xffffffff before), and the largest
    // |s_true| from then on
    reach_step: array<u32, 6>,
    max_s_after: array<f32, 6>,
    max_s_settled: array<f32, 6>,
}

@group(0) @binding(0) var<storage, read> run: Run;
@group(0) @binding(1) var<storage, read> setpoints: array<f32>;
@group(0) @binding(2) var<storage, read> instances: array<Instance>;
@group(0) @binding(3) var<storage, read_write> states: array<State>;
@group(0) @binding(4) var<storage, read_write> accums: array<Accum>;

const SETPOINT_STRIDE: u32 = 32u;
const PI_F32: f32 = 3.14159274;
const FINITE_BOUND: f32 = 1e30;
const NOT_REACHED: u32 = 0xffffffffu;
const F32_EPSILON: f32 = 1.1920929e-7;

// ---------------------------------------------------------------- src/rng.rs

fn mix32(h0: u32) -> u32 {
    var h = h0;
    h ^= h >> 16u;
    h *= 0x7feb352du;
    h ^= h >> 15u;
    h *= 0x846ca68bu;
    h ^= h >> 16u;
    return h;
}

fn hash4(seed: u32, instance: u32, stream: u32, step: u32) -> u32 {
    var h = mix32(seed ^ 0x9e3779b9u);
    h = mix32(h ^ instance);
    h = mix32(h ^ stream);
    return mix32(h ^ step);
}

fn uniform01(h: u32) -> f32 {
    return f32(2u * (h >> 9u) + 1u) * (1.0 / 16777216.0);
}

fn normal(seed: u32, instance: u32, stream: u32, step: u32) -> f32 {
    let u1 = uniform01(hash4(seed, instance, 2u * stream, step));
    let u2 = uniform01(hash4(seed, instance, 2u * stream + 1u, step));
    return sqrt(-2.0 * ln_k(u1)) * sin_cos_k(2.0 * PI_F32 * u2).y;
}

// ---------------------------------------------------------------- src/mathf.rs

fn sin_cos_k(x: f32) -> vec2<f32> {
    let k = round(x * 0.636619772);
    let r = (x - k * 1.5703125) - k * 4.8382679e-4;
    let z = r * r;
    let s = r + r * z * (-1.6666655e-1 + z * (8.332161e-3 + z * -1.9515296e-4));
    let c = 1.0 - 0.5 * z + z * z * (4.1666646e-2 + z * (-1.3887316e-3 + z * 2.4433157e-5));
    let q = i32(k) & 3;
    if (q == 0) {
        return vec2<f32>(s, c);
    } else if (q == 1) {
        return vec2<f32>(c, -s);
    } else if (q == 2) {
        return vec2<f32>(-s, -c);
    }
    return vec2<f32>(-c, s);
}

fn exp_k(x: f32) -> f32 {
    let k = round(x * 1.44269504);
    let r = (x - k * 0.69335938) - k * -2.1219444e-4;
    let z = r * r;
    let p = ((((1.9875691e-4 * r + 1.3982e-3) * r + 8.333452e-3) * r + 4.1665796e-2) * r
        + 1.6666665e-1) * r + 5.0000001e-1;
    let y = p * z + (r + 1.0);
    return y * bitcast<f32>(u32(i32(k) + 127) << 23u);
}

fn ln_k(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    var e = i32((bits >> 23u) & 0xffu) - 126;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f000000u);
    if (m < 0.70710677) {
        e -= 1;
        m = m + m - 1.0;
    } else {
        m -= 1.0;
    }
    let z = m * m;
    let p = (((((((7.0376836e-2 * m - 1.151461e-1) * m + 1.1676999e-1) * m - 1.2420141e-1) * m
        + 1.4249323e-1) * m - 1.6668058e-1) * m + 2.0000714e-1) * m - 2.4999994e-1) * m
        + 3.3333331e-1;
    let ef = f32(e);
    var y = m * (z * p);
    y += ef * -2.1219444e-4;
    y += -0.5 * z;
    return (m + y) + ef * 0.69335938;
}

fn tanh_k(x: f32) -> f32 {
    let a = min(abs(x), 9.0);
    let e = exp_k(-2.0 * a);
    let t = (1.0 - e) / (1.0 + e);
    if (x < 0.0) {
        return -t;
    }
    return t;
}

// ---------------------------------------------------------------- src/kinematics.rs

fn base_joint(i: u32) -> vec3<f32> {
    return vec3<f32>(run.base[3u * i], run.base[3u * i + 1u], run.base[3u * i + 2u]);
}

fn platform_joint(i: u32) -> vec3<f32> {
    return vec3<f32>(run.platform[3u * i], run.platform[3u * i + 1u], run.platform[3u * i + 2u]);
}

// Dot, cross and norm written out so that the operation order is the CPU's.
fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn cross3(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

struct Rot {
    r0: vec3<f32>,
    r1: vec3<f32>,
    r2: vec3<f32>,
}

fn rotation(alpha: f32, beta: f32, gamma: f32) -> Rot {
    let a = sin_cos_k(alpha);
    let b = sin_cos_k(beta);
    let g = sin_cos_k(gamma);
    let sa = a.x; let ca = a.y;
    let sb = b.x; let cb = b.y;
    let sg = g.x; let cg = g.y;
    return Rot(
        vec3<f32>(ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg),
        vec3<f32>(sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg),
        vec3<f32>(-sb, cb * sg, cb * cg),
    );
}

fn mat_vec(r: Rot, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot3(r.r0, v), dot3(r.r1, v), dot3(r.r2, v));
}

// Leg lengths and the pose Jacobian at pose `a`; the Jacobian only when `want_jac`.
var<private> jac: array<array<f32, 6>, 6>;
var<private> len6: array<f32, 6>;

fn lengths_and_jacobian(a: array<f32, 6>, want_jac: bool) {
    let r = rotation(a[3], a[4], a[5]);
    let d = vec3<f32>(a[0], a[1], a[2]);
    let sa_ca = sin_cos_k(a[3]);
    let sb_cb = sin_cos_k(a[4]);
    let sa = sa_ca.x; let ca = sa_ca.y;
    let sb = sb_cb.x; let cb = sb_cb.y;
    let e0 = vec3<f32>(0.0, 0.0, 1.0);
    let e1 = vec3<f32>(-sa, ca, 0.0);
    let e2 = vec3<f32>(ca * cb, sa * cb, -sb);
    for (var i = 0u; i < 6u; i++) {
        let rp = mat_vec(r, platform_joint(i));
        let pb = rp + d;
        let q = vec3<f32>(pb.x - base_joint(i).x, pb.y - base_joint(i).y, pb.z - base_joint(i).z);
        let l = sqrt(dot3(q, q));
        len6[i] = l;
        if (want_jac) {
            let inv = 1.0 / l;
            let u = vec3<f32>(q.x * inv, q.y * inv, q.z * inv);
            let w = cross3(rp, u);
            jac[i][0] = u.x;
            jac[i][1] = u.y;
            jac[i][2] = u.z;
            jac[i][3] = dot3(w, e0);
            jac[i][4] = dot3(w, e1);
            jac[i][5] = dot3(w, e2);
        }
    }
}

// src/linalg.rs: Gaussian elimination with partial pivoting on `jac`, right side `rhs`.
var<private> rhs: array<f32, 6>;

fn solve6() -> bool {
    var amax = 0.0;
    for (var i = 0u; i < 6u; i++) {
        for (var j = 0u; j < 6u; j++) {
            amax = max(amax, abs(jac[i][j]));
        }
    }
    let tiny = amax * F32_EPSILON * 1000.0;
    for (var col = 0u; col < 6u; col++) {
        var piv = col;
        for (var r = col + 1u; r < 6u; r++) {
            if (abs(jac[r][col]) > abs(jac[piv][col])) {
                piv = r;
            }
        }
        let pivot = abs(jac[piv][col]);
        if (!(pivot > tiny)) {
            return false;
        }
        let row = jac[col];
        jac[col] = jac[piv];
        jac[piv] = row;
        let b = rhs[col];
        rhs[col] = rhs[piv];
        rhs[piv] = b;
        for (var r = col + 1u; r < 6u; r++) {
            let f = jac[r][col] / jac[col][col];
            for (var c = col; c < 6u; c++) {
                jac[r][c] = jac[r][c] - f * jac[col][c];
            }
            rhs[r] = rhs[r] - f * rhs[col];
        }
    }
    for (var rr = 0; rr < 6; rr++) {
        let r = u32(5 - rr);
        var s = rhs[r];
        for (var c = r + 1u; c < 6u; c++) {
            s = s - jac[r][c] * rhs[c];
        }
        rhs[r] = s / jac[r][r];
    }
    return true;
}

// ---------------------------------------------------------------- the kernel

@compute @workgroup_size(64)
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
        var duty: array<f32, 6>;
        var total = 0.0;
        for (var i = 0u; i < 6u; i++) {
            let lp = inst.legs[i];
            var noise = 0.0;
            if (inst.noise > 0.0) {
                noise = inst.noise * normal(run.seed, inst.index, i, k);
            }
            let x_true = st.legs[i].x;
            let counts = min(max(round(x_true / run.stroke * run.max_count + noise), 0.0), run.max_count);
            let xm = counts * run.stroke / run.max_count;
            let raw = (xm - st.legs[i].x_prev) / dt;
            let vm = st.legs[i].v_est + run.alpha * (raw - st.legs[i].v_est);
            st.legs[i].v_est = vm;
            st.legs[i].x_prev = xm;

            let x_d = setpoints[row + 4u * i];
            let v_d = setpoints[row + 4u * i + 1u];
            let a_d = setpoints[row + 4u * i + 2u];
            let load_per_kg = setpoints[row + 4u * i + 3u];
            let p_est = inst.payload_nominal * load_per_kg;
            var u = 0.0;
            var s = 0.0;
            if (run.kind == 0u) {
                let e = x_d - xm;
                let limit = 1.0 / run.i_per_m_s;
                st.legs[i].integral = min(max(st.legs[i].integral + e * dt, -limit), limit);
                u = run.p_per_m * e + run.i_per_m_s * st.legs[i].integral;
            } else {
                st.legs[i].integral = st.legs[i].integral + (xm - x_d) * dt;
                let e = xm - x_d;
                let e_dot = vm - v_d;
                s = e_dot + run.lambda_p * e + run.lambda_i * st.legs[i].integral;
                let equivalent = ((run.model_b - run.model_m * run.lambda_p) * vm
                    + (run.model_k - run.model_m * run.lambda_i) * xm - p_est
                    + run.model_m * (a_d + run.lambda_p * v_d + run.lambda_i * x_d)) / run.model_f_max;
                var sigma = 0.0;
                if (run.switching == 0u) {
                    sigma = tanh_k(s / run.phi);
                } else if (s > 0.0) {
                    sigma = 1.0;
                } else if (s < 0.0) {
                    sigma = -1.0;
                }
                u = equivalent - run.eta * sigma;
            }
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
            if (run.kind == 1u) {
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
            var goal: array<f32, 6>;
            for (var i = 0u; i < 6u; i++) {
                goal[i] = run.stroke_min + st.legs[i].x;
            }
            var a = st.guess;
            var ok = true;
            for (var it = 0u; it < run.fk_iterations; it++) {
                lengths_and_jacobian(a, true);
                for (var i = 0u; i < 6u; i++) {
                    rhs[i] = goal[i] - len6[i];
                }
                if (!solve6()) {
                    ok = false;
                    break;
                }
                for (var c = 0u; c < 6u; c++) {
                    a[c] = a[c] + rhs[c];
                }
            }
            if (ok) {
                lengths_and_jacobian(a, false);
                var worst = 0.0;
                for (var i = 0u; i < 6u; i++) {
                    worst = max(worst, abs(goal[i] - len6[i]));
                }
                ok = worst <= run.fk_tol;
            }
            if (ok) {
                for (var c = 0u; c < 6u; c++) {
                    let err = a[c] - setpoints[row + 24u + c];
                    acc.max_pose[c] = max(acc.max_pose[c], abs(err));
                    acc.sum_sq_pose[c] = acc.sum_sq_pose[c] + err * err;
                }
                if (abs(a[2] - setpoints[row + 26u]) <= run.focus_tol) {
                    acc.focused += 1u;
                }
                st.guess = a;
            } else {
                acc.fk_failures += 1u;
                for (var c = 0u; c < 6u; c++) {
                    st.guess[c] = setpoints[row + 24u + c];
                }
            }
        }

        // 5: the plant over one control period (src/plant.rs)
        if (k + 1u < run.n_steps) {
            let t0 = f32(k) * dt;
            var finite = true;
            for (var i = 0u; i < 6u; i++) {
                let lp = inst.legs[i];
                let load = inst.payload * setpoints[row + 4u * i + 3u];
                let drive = lp.f_max * duty[i] + load;
                var x = st.legs[i].x;
                var v = st.legs[i].v;
                var contact = st.legs[i].in_contact;
                let sc = sin_cos_k(lp.omega * t0 + lp.phase);
                var sn = sc.x;
                var cs = sc.y;
                for (var j = 0u; j < run.substeps; j++) {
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
                    x = x + h * 0.16666667 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
                    v = v + h * 0.16666667 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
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
                st.legs[i].x = x;
                st.legs[i].v = v;
                st.legs[i].in_contact = contact;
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
