// src/model/kinematics.rs: inverse kinematics, the pose Jacobian, and forward
// kinematics as the kernel runs it (kernel::fk_fixed).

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
var<private> jac: array<array<f32, POSE_COORDS>, LEGS>;
var<private> len6: array<f32, LEGS>;

fn lengths_and_jacobian(a: array<f32, POSE_COORDS>, want_jac: bool) {
    let r = rotation(a[3], a[4], a[5]);
    let d = vec3<f32>(a[0], a[1], a[2]);
    let sa_ca = sin_cos_k(a[3]);
    let sb_cb = sin_cos_k(a[4]);
    let sa = sa_ca.x; let ca = sa_ca.y;
    let sb = sb_cb.x; let cb = sb_cb.y;
    let e0 = vec3<f32>(0.0, 0.0, 1.0);
    let e1 = vec3<f32>(-sa, ca, 0.0);
    let e2 = vec3<f32>(ca * cb, sa * cb, -sb);
    for (var i = 0u; i < LEGS; i++) {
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

// kernel::fk_fixed: exactly run.fk_iterations Newton-Raphson steps from `guess` to the
// leg lengths `goal`; not ok when the Jacobian is singular or a length residual stays
// above run.fk_tol.
struct Fk {
    ok: bool,
    pose: array<f32, POSE_COORDS>,
}

fn fk_fixed(goal: array<f32, LEGS>, guess: array<f32, POSE_COORDS>) -> Fk {
    var a = guess;
    var ok = true;
    for (var it = 0u; it < run.fk_iterations; it++) {
        lengths_and_jacobian(a, true);
        for (var i = 0u; i < LEGS; i++) {
            rhs[i] = goal[i] - len6[i];
        }
        if (!solve6()) {
            ok = false;
            break;
        }
        for (var c = 0u; c < POSE_COORDS; c++) {
            a[c] = a[c] + rhs[c];
        }
    }
    if (ok) {
        lengths_and_jacobian(a, false);
        var worst = 0.0;
        for (var i = 0u; i < LEGS; i++) {
            worst = max(worst, abs(goal[i] - len6[i]));
        }
        ok = worst <= run.fk_tol;
    }
    return Fk(ok, a);
}
