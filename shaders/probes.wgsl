// Test entry points (src/engine/gpu/probes.rs): each reads fixed-size records of
// 32-bit words from probe_in, calls one shader function, and writes its results as
// words to probe_out, one invocation per record. Not part of the simulation module.

@group(0) @binding(5) var<storage, read> probe_in: array<u32>;
@group(0) @binding(6) var<storage, read_write> probe_out: array<u32>;

fn in_f(i: u32) -> f32 {
    return bitcast<f32>(probe_in[i]);
}

fn out_f(i: u32, v: f32) {
    probe_out[i] = bitcast<u32>(v);
}

// The record index of this invocation, or NOT_REACHED past the last record.
fn record(gid: vec3<u32>, out_words: u32) -> u32 {
    if (gid.x >= arrayLength(&probe_out) / out_words) {
        return NOT_REACHED;
    }
    return gid.x;
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_mix32(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    probe_out[n] = mix32(probe_in[n]);
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_hash4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    let b = 4u * n;
    probe_out[n] = hash4(probe_in[b], probe_in[b + 1u], probe_in[b + 2u], probe_in[b + 3u]);
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_uniform01(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, uniform01(probe_in[n]));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_normal(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    let b = 4u * n;
    out_f(n, normal(probe_in[b], probe_in[b + 1u], probe_in[b + 2u], probe_in[b + 3u]));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_sin_cos(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 2u);
    if (n == NOT_REACHED) { return; }
    let sc = sin_cos_k(in_f(n));
    out_f(2u * n, sc.x);
    out_f(2u * n + 1u, sc.y);
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_exp(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, exp_k(in_f(n)));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_ln(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, ln_k(in_f(n)));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_tanh(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, tanh_k(in_f(n)));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_sqrt(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, sqrt(in_f(n)));
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_round(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    out_f(n, round(in_f(n)));
}

// (x, noise, stroke, max_count) -> the reading
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_sensor_read(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 1u);
    if (n == NOT_REACHED) { return; }
    let b = 4u * n;
    out_f(n, sensor_read(in_f(b), in_f(b + 1u), in_f(b + 2u), in_f(b + 3u)));
}

// A row-major 6x6 matrix and a right side (42 words) -> ok (1 or 0), then x (zeros
// when singular)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_solve6(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 7u);
    if (n == NOT_REACHED) { return; }
    let b = 42u * n;
    for (var i = 0u; i < 6u; i++) {
        for (var j = 0u; j < 6u; j++) {
            jac[i][j] = in_f(b + 6u * i + j);
        }
        rhs[i] = in_f(b + 36u + i);
    }
    let ok = solve6();
    probe_out[7u * n] = select(0u, 1u, ok);
    for (var i = 0u; i < 6u; i++) {
        out_f(7u * n + 1u + i, select(0.0, rhs[i], ok));
    }
}

fn in_pose(b: u32) -> array<f32, POSE_COORDS> {
    var a: array<f32, POSE_COORDS>;
    for (var c = 0u; c < POSE_COORDS; c++) {
        a[c] = in_f(b + c);
    }
    return a;
}

// A pose -> the six leg lengths (joints from run)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_leg_lengths(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, LEGS);
    if (n == NOT_REACHED) { return; }
    lengths_and_jacobian(in_pose(POSE_COORDS * n), false);
    for (var i = 0u; i < LEGS; i++) {
        out_f(LEGS * n + i, len6[i]);
    }
}

// A pose -> the pose Jacobian (row-major) and the leg lengths
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_jacobian(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = LEGS * POSE_COORDS + LEGS;
    let n = record(gid, w);
    if (n == NOT_REACHED) { return; }
    lengths_and_jacobian(in_pose(POSE_COORDS * n), true);
    for (var i = 0u; i < LEGS; i++) {
        for (var c = 0u; c < POSE_COORDS; c++) {
            out_f(w * n + POSE_COORDS * i + c, jac[i][c]);
        }
        out_f(w * n + LEGS * POSE_COORDS + i, len6[i]);
    }
}

// Leg lengths and a guess (12 words) -> ok (1 or 0), then the pose (zeros when not ok)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_fk(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = 1u + POSE_COORDS;
    let n = record(gid, w);
    if (n == NOT_REACHED) { return; }
    let b = (LEGS + POSE_COORDS) * n;
    var goal: array<f32, LEGS>;
    for (var i = 0u; i < LEGS; i++) {
        goal[i] = in_f(b + i);
    }
    let fk = fk_fixed(goal, in_pose(b + LEGS));
    probe_out[w * n] = select(0u, 1u, fk.ok);
    for (var c = 0u; c < POSE_COORDS; c++) {
        out_f(w * n + 1u + c, select(0.0, fk.pose[c], fk.ok));
    }
}

// (integral, x̂, v̂, x_d, v_d, a_d, p_est, dt) -> (u, s, integral), under run's
// controller
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_control(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 3u);
    if (n == NOT_REACHED) { return; }
    let b = 8u * n;
    let cmd = control(in_f(b), 0.0, in_f(b + 1u), in_f(b + 2u), in_f(b + 3u), in_f(b + 4u),
        in_f(b + 5u), in_f(b + 6u), in_f(b + 7u));
    out_f(3u * n, cmd.u);
    out_f(3u * n + 1u, cmd.s);
    out_f(3u * n + 2u, cmd.integral);
}


// As probe_control, with p_est formed as the kernel forms it, payload_nominal ×
// load_per_kg: (integral, x̂, v̂, x_d, v_d, a_d, payload_nominal, dt, load_per_kg)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_control_kernel_inputs(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 3u);
    if (n == NOT_REACHED) { return; }
    let b = 9u * n;
    let p_est = in_f(b + 6u) * in_f(b + 8u);
    let cmd = control(in_f(b), 0.0, in_f(b + 1u), in_f(b + 2u), in_f(b + 3u), in_f(b + 4u),
        in_f(b + 5u), p_est, in_f(b + 7u));
    out_f(3u * n, cmd.u);
    out_f(3u * n + 1u, cmd.s);
    out_f(3u * n + 2u, cmd.integral);
}

// The control law with its state (integral and w) in and out, p_est formed as the
// kernel forms it: (integral, w, x̂, v̂, x_d, v_d, a_d, payload_nominal, dt, load_per_kg)
// -> (u, s, integral, w), under run's controller
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_control_with_state(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 4u);
    if (n == NOT_REACHED) { return; }
    let b = 10u * n;
    let p_est = in_f(b + 7u) * in_f(b + 9u);
    let cmd = control(in_f(b), in_f(b + 1u), in_f(b + 2u), in_f(b + 3u), in_f(b + 4u), in_f(b + 5u),
        in_f(b + 6u), p_est, in_f(b + 8u));
    out_f(4u * n, cmd.u);
    out_f(4u * n + 1u, cmd.s);
    out_f(4u * n + 2u, cmd.integral);
    out_f(4u * n + 3u, cmd.w);
}

// A leg for the friction probes from 14 words at b: (m, b, k, f_max, amp, omega, phase,
// rot_c, rot_s, f_c, f_sc, inv_vs, c_drive, c_back); power_max is not used there, and the
// drive is the instantaneous one without deadband or backlash
fn in_leg(b: u32) -> Leg {
    return Leg(in_f(b), in_f(b + 1u), in_f(b + 2u), in_f(b + 3u), 0.0, in_f(b + 4u), in_f(b + 5u),
        in_f(b + 6u), in_f(b + 7u), in_f(b + 8u), in_f(b + 9u), in_f(b + 10u), in_f(b + 11u), in_f(b + 12u),
        in_f(b + 13u), 0.0, 1.0, 0.0, 0.0, 0.0);
}

// One friction substep: the leg (14 words), then (x, v, fm, l0, lm, l1, h) -> (x, v)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_friction_substep(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 2u);
    if (n == NOT_REACHED) { return; }
    let b = 21u * n;
    let e = friction_substep(in_leg(b), in_f(b + 14u), in_f(b + 15u), in_f(b + 16u), in_f(b + 17u),
        in_f(b + 18u), in_f(b + 19u), in_f(b + 20u));
    out_f(2u * n, e.x);
    out_f(2u * n + 1u, e.y);
}

// One control period of a leg with friction, h formed as the kernel forms it: the leg
// (14 words), then (x, v, in_contact, duty, load, t0, dt, substeps, stroke) ->
// (x, v, in_contact, contacts)
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_advance_with_friction(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 4u);
    if (n == NOT_REACHED) { return; }
    let b = 23u * n;
    let substeps = probe_in[b + 21u];
    let h = in_f(b + 20u) / f32(substeps);
    let r = advance_with_friction(in_leg(b), in_f(b + 14u), in_f(b + 15u), probe_in[b + 16u], in_f(b + 17u),
        0.0, in_f(b + 18u), in_f(b + 19u), h, substeps, in_f(b + 22u));
    out_f(4u * n, r.x);
    out_f(4u * n + 1u, r.v);
    probe_out[4u * n + 2u] = r.in_contact;
    probe_out[4u * n + 3u] = r.contacts;
}

// The pieces of the friction substep: the leg (14 words), then (s, x, v, fm, la, lmid,
// lb, h) -> (stribeck(v), the sliding friction at (s, v, fl = la − k x), the sliding
// acceleration, and slide_step's (x, v))
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_friction_parts(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 5u);
    if (n == NOT_REACHED) { return; }
    let b = 22u * n;
    let lp = in_leg(b);
    let s = in_f(b + 14u);
    let x = in_f(b + 15u);
    let v = in_f(b + 16u);
    let fm = in_f(b + 17u);
    let la = in_f(b + 18u);
    out_f(5u * n, stribeck(lp, v));
    out_f(5u * n + 1u, sliding_friction(lp, s, v, la - lp.k * x));
    out_f(5u * n + 2u, slide_accel(lp, s, x, v, fm, la));
    let e = slide_step(lp, s, x, v, fm, la, in_f(b + 19u), in_f(b + 20u), in_f(b + 21u));
    out_f(5u * n + 3u, e.x);
    out_f(5u * n + 4u, e.y);
}

// The event locations and slide_from: the leg (14 words), a selector, then 12
// arguments -> 3 words
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_friction_locate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 3u);
    if (n == NOT_REACHED) { return; }
    let b = 27u * n;
    let lp = in_leg(b);
    let a = b + 15u;
    var o = vec3<f32>(0.0);
    switch (probe_in[b + 14u]) {
        case 0u: {
            // slide_from(s, xa, va, fm, l0, c1, c2, ta, t, h)
            let e = slide_from(lp, in_f(a), in_f(a + 1u), in_f(a + 2u), in_f(a + 3u), in_f(a + 4u), in_f(a + 5u),
                in_f(a + 6u), in_f(a + 7u), in_f(a + 8u), in_f(a + 9u));
            o = vec3<f32>(e, 0.0);
        }
        case 1u: {
            // locate_stop(s, ta, xa, va, x1, v1, fm, l0, c1, c2, h)
            let e = locate_stop(lp, in_f(a), in_f(a + 1u), in_f(a + 2u), in_f(a + 3u), in_f(a + 4u), in_f(a + 5u),
                in_f(a + 6u), in_f(a + 7u), in_f(a + 8u), in_f(a + 9u), in_f(a + 10u));
            o = vec3<f32>(e, 0.0);
        }
        case 2u: {
            // locate_load_reversal(s, x0, v0, x1, v1, fl0, fl1, fm, l0, c1, c2, h)
            o = locate_load_reversal(lp, in_f(a), in_f(a + 1u), in_f(a + 2u), in_f(a + 3u), in_f(a + 4u),
                in_f(a + 5u), in_f(a + 6u), in_f(a + 7u), in_f(a + 8u), in_f(a + 9u), in_f(a + 10u), in_f(a + 11u));
        }
        default: {
            // locate_breakaway(s, fm, kx, l0, c1, c2, t0, m0, h, m1)
            o = vec3<f32>(locate_breakaway(lp, in_f(a), in_f(a + 1u), in_f(a + 2u), in_f(a + 3u), in_f(a + 4u),
                in_f(a + 5u), in_f(a + 6u), in_f(a + 7u), in_f(a + 8u), in_f(a + 9u)), 0.0, 0.0);
        }
    }
    out_f(3u * n, o.x);
    out_f(3u * n + 1u, o.y);
    out_f(3u * n + 2u, o.z);
}

// The adapter's rounding of the kernel's basic patterns: a product then a sum (a
// driver that contracts it to a fused multiply-add rounds once instead of twice) and
// a sum of three in the written order (a driver that reassociates it rounds
// differently). Read by `tier1_rounding` in src/engine/gpu/probes.rs.
@compute @workgroup_size(WORKGROUP_SIZE)
fn probe_rounding(@builtin(global_invocation_id) gid: vec3<u32>) {
    let n = record(gid, 2u);
    if (n == NOT_REACHED) { return; }
    let b = 3u * n;
    let x = in_f(b);
    let y = in_f(b + 1u);
    let z = in_f(b + 2u);
    out_f(2u * n, x * y + z);
    out_f(2u * n + 1u, (x + y) + z);
}
