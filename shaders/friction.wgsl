// src/model/friction.rs: actuator friction (Coulomb and Stribeck), the lead screw's
// load-dependent losses, and the plant substep that locates the stops, breakaways and
// reversals of the thread load inside it, operation for operation. The leg's
// coefficients (f_c, f_sc = F_s − F_c, inv_vs = 1/v_s, c_drive = 1/η_f − 1,
// c_back = 1 − η_b) are `Friction::<f32>::new`'s, computed by the host in f64 and
// rounded. The stick state is v == 0 exactly. WGSL has no recursion and the Rust has
// none either: a breakaway or a reversal of the load is located by LOCATE_ITERATIONS
// Illinois iterations, a stop by STOP_NEWTON_ITERATIONS Newton steps on its cubic.
//
// Two things keep the compiler (Mesa's, measured on lavapipe) from reordering the
// arithmetic: the quadratic load's coefficients are formed from two differences, so
// that every sum has two operands (the compiler reorders longer sums by its own
// ranking of the operands), and the slide from rest starts from run.rest_v, a zero read
// from the buffer, since with a literal zero velocity the compiler folds the RK4 step
// and factors (h/2) k1v + (h/2) k2v into (h/2) (k1v + k2v).

// All friction coefficients zero (Friction::is_none): the frictionless plant.
fn friction_is_none(lp: Leg) -> bool {
    return (lp.f_c == 0.0) & (lp.f_sc == 0.0) & (lp.c_drive == 0.0) & (lp.c_back == 0.0);
}

// F_c + (F_s − F_c) exp(−(v/v_s)²), the exponent floored inside exp_k's domain
fn stribeck(lp: Leg, v: f32) -> f32 {
    let u = v * lp.inv_vs;
    return lp.f_c + lp.f_sc * exp_k(max(-(u * u), STRIBECK_EXP_FLOOR));
}

// The loss per newton of the thread load fl for motion in the direction s (±1)
fn load_coefficient(lp: Leg, s: f32, fl: f32) -> f32 {
    return select(lp.c_drive, lp.c_back, s * fl > 0.0);
}

// The friction force on a leg sliding at v in the direction s under the thread load fl
fn sliding_friction(lp: Leg, s: f32, v: f32, fl: f32) -> f32 {
    return s * (stribeck(lp, v) + load_coefficient(lp, s, fl) * abs(fl));
}

// F_s + c |F_L| against motion in the direction s
fn static_capacity(lp: Leg, s: f32, fl: f32) -> f32 {
    return lp.f_c + lp.f_sc + load_coefficient(lp, s, fl) * abs(fl);
}

// How far the force fa on a resting leg exceeds its static capacity in the direction s
fn breakaway_margin(lp: Leg, s: f32, fa: f32, fl: f32) -> f32 {
    return s * fa - static_capacity(lp, s, fl);
}

// The load at the fraction u of a substep on the quadratic through its stage values
fn interp(l0: f32, c1: f32, c2: f32, u: f32) -> f32 {
    return l0 + u * (c1 + u * c2);
}

fn slide_accel(lp: Leg, s: f32, x: f32, v: f32, fm: f32, l: f32) -> f32 {
    let fl = l - lp.k * x;
    return (fm + fl - lp.b * v - sliding_friction(lp, s, v, fl)) / lp.m;
}

// One RK4 step of length h of a leg sliding in the direction s, the load la, lmid, lb
// at its start, middle and end. Returns (x, v).
fn slide_step(lp: Leg, s: f32, x: f32, v: f32, fm: f32, la: f32, lmid: f32, lb: f32, h: f32) -> vec2<f32> {
    let k1x = v;
    let k1v = slide_accel(lp, s, x, v, fm, la);
    let k2x = v + 0.5 * h * k1v;
    let k2v = slide_accel(lp, s, x + 0.5 * h * k1x, k2x, fm, lmid);
    let k3x = v + 0.5 * h * k2v;
    let k3v = slide_accel(lp, s, x + 0.5 * h * k2x, k3x, fm, lmid);
    let k4x = v + h * k3v;
    let k4v = slide_accel(lp, s, x + h * k3x, k4x, fm, lb);
    return vec2<f32>(
        x + h * RK4_SIXTH * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
        v + h * RK4_SIXTH * (k1v + 2.0 * k2v + 2.0 * k3v + k4v),
    );
}

// A sliding step from (xa, va) at the time ta into the substep to the time t
fn slide_from(lp: Leg, s: f32, xa: f32, va: f32, fm: f32, l0: f32, c1: f32, c2: f32, ta: f32, t: f32,
    h: f32) -> vec2<f32> {
    let ua = ta / h;
    let u = t / h;
    return slide_step(lp, s, xa, va, fm, interp(l0, c1, c2, ua), interp(l0, c1, c2, 0.5 * (ua + u)),
        interp(l0, c1, c2, u), t - ta);
}

// The cubic Hermite interpolant on θ ∈ [0, 1] of a velocity over a slide of length tau,
// through the end values v0, v1 and accelerations a0, a1, as
// v0 + θ (p1 + θ (p2 + θ p3)): (p1, p2, p3). tau multiplies each coefficient once, so
// that no sum has two products with a common factor for the compiler to factor out.
fn hermite_cubic(v0: f32, v1: f32, a0: f32, a1: f32, tau: f32) -> vec3<f32> {
    let dv = v1 - v0;
    let p2 = 3.0 * dv - tau * (2.0 * a0 + a1);
    let p3 = tau * (a0 + a1) - 2.0 * dv;
    return vec3<f32>(tau * a0, p2, p3);
}

// The root in [0, 1] of f0 + θ (q1 + θ (q2 + θ q3)), f0 > 0 ≥ f1 = f(1)
// (friction::cubic_root): regula falsi for a start, then STOP_NEWTON_ITERATIONS Newton
// steps kept inside the bracket (bisecting where a step would leave it)
fn cubic_root(f0: f32, f1: f32, q1: f32, q2: f32, q3: f32) -> f32 {
    var lo = 0.0;
    var hi = run.one;
    var th = f0 / (f0 - f1);
    for (var it = 0u; it < STOP_NEWTON_ITERATIONS; it++) {
        let f = f0 + th * (q1 + th * (q2 + th * q3));
        let d = q1 + th * (2.0 * q2 + 3.0 * th * q3);
        let above = f > 0.0;
        lo = select(lo, th, above);
        hi = select(th, hi, above);
        let newton = th - f / d;
        let inside = (d < 0.0) & (newton >= lo) & (newton <= hi);
        let next = select(0.5 * (lo + hi), newton, inside);
        th = select(next, th, f == 0.0);
    }
    return th;
}

// The stop of a leg sliding in the direction s from (xa, va) at ta, whose velocity v1
// at h has the other sign: the root of s v on the cubic Hermite interpolant through the
// slide's end velocities and accelerations (cubic_root on its fraction of [ta, h]), and
// the extension there by one RK4 step from ta. Returns (x, t).
fn locate_stop(lp: Leg, s: f32, ta: f32, xa: f32, va: f32, x1: f32, v1: f32, fm: f32, l0: f32, c1: f32,
    c2: f32, h: f32) -> vec2<f32> {
    let tau = h - ta;
    let acc_a = slide_accel(lp, s, xa, va, fm, interp(l0, c1, c2, ta / h));
    let acc_1 = slide_accel(lp, s, x1, v1, fm, interp(l0, c1, c2, run.one));
    let p = hermite_cubic(va, v1, acc_a, acc_1, tau);
    let th = cubic_root(s * va, s * v1, s * p.x, s * p.y, s * p.z);
    let t = ta + th * tau;
    let e = slide_from(lp, s, xa, va, fm, l0, c1, c2, ta, t, h);
    return vec2<f32>(e.x, t);
}

// The reversal of the thread load fl = l(t) − k x(t) of a leg sliding in the direction
// s from (x0, v0) at the substep's start (fl0 there, fl1 at h on the other side of
// zero): (x, v, t) at the end of the final bracket
fn locate_load_reversal(lp: Leg, s: f32, x0: f32, v0: f32, x1: f32, v1: f32, fl0: f32, fl1: f32, fm: f32,
    l0: f32, c1: f32, c2: f32, h: f32) -> vec3<f32> {
    let o = select(-1.0, 1.0, fl0 > 0.0);
    var lo = 0.0;
    var flo = o * fl0;
    var hi = h;
    var fhi = o * fl1;
    var xhi = x1;
    var vhi = v1;
    var side = 0;
    for (var it = 0u; it < LOCATE_ITERATIONS; it++) {
        let t = (lo * fhi - hi * flo) / (fhi - flo);
        let e = slide_from(lp, s, x0, v0, fm, l0, c1, c2, 0.0, t, h);
        let ft = o * (interp(l0, c1, c2, t / h) - lp.k * e.x);
        if (ft > 0.0) {
            lo = t;
            flo = ft;
            if (side == 1) {
                fhi = fhi * 0.5;
            }
            side = 1;
        } else {
            hi = t;
            fhi = ft;
            xhi = e.x;
            vhi = e.y;
            if (side == -1) {
                flo = flo * 0.5;
            }
            side = -1;
        }
    }
    return vec3<f32>(xhi, vhi, hi);
}

// The breakaway of a leg resting at x (kx = k x) between t0 (margin m0 ≤ 0) and h
// (margin m1 > 0) in the direction s: the end of the final bracket
fn locate_breakaway(lp: Leg, s: f32, fm: f32, kx: f32, l0: f32, c1: f32, c2: f32, t0: f32, m0: f32, h: f32,
    m1: f32) -> f32 {
    var lo = t0;
    var flo = m0;
    var hi = h;
    var fhi = m1;
    var side = 0;
    for (var it = 0u; it < LOCATE_ITERATIONS; it++) {
        let t = (lo * fhi - hi * flo) / (fhi - flo);
        let fl = interp(l0, c1, c2, t / h) - kx;
        let ft = breakaway_margin(lp, s, fm + fl, fl);
        if (ft > 0.0) {
            hi = t;
            fhi = ft;
            if (side == 1) {
                flo = flo * 0.5;
            }
            side = 1;
        } else {
            lo = t;
            flo = ft;
            if (side == -1) {
                fhi = fhi * 0.5;
            }
            side = -1;
        }
    }
    return hi;
}

// +1 unless y < 0
fn dir(y: f32) -> f32 {
    return select(1.0, -1.0, y < 0.0);
}

// One plant substep of length h with friction (friction::substep): the motor force fm
// held, the rod-side load before the spring l0, lm, l1 at the substep's start, middle
// and end (the quadratic through them l0 + u (c1 + u c2)). Returns the new (x, v); the
// end-stops are the caller's.
fn friction_substep(lp: Leg, x_in: f32, v: f32, fm: f32, l0: f32, lm: f32, l1: f32, h: f32) -> vec2<f32> {
    let d1 = lm - l0;
    let d2 = l1 - lm;
    let c1 = 3.0 * d1 - d2;
    let c2 = 2.0 * (d2 - d1);
    var x = x_in;
    var t0 = 0.0;
    // Phase 1: sliding.
    if (v != 0.0) {
        let s = dir(v);
        var xa = x;
        var va = v;
        var ta = 0.0;
        var e = slide_step(lp, s, x, v, fm, l0, lm, l1, h);
        // the thread load changing sign puts a corner in c |F_L|: split the step there,
        // unless the leg stops first
        let fl0 = l0 - lp.k * x;
        let fl1 = l1 - lp.k * e.x;
        let loaded = (lp.c_drive > 0.0) | (lp.c_back > 0.0);
        if (loaded & ((fl0 > 0.0) != (fl1 > 0.0))) {
            let r = locate_load_reversal(lp, s, x, v, e.x, e.y, fl0, fl1, fm, l0, c1, c2, h);
            if (s * r.y > 0.0) {
                xa = r.x;
                va = r.y;
                ta = r.z;
                e = slide_from(lp, s, r.x, r.y, fm, l0, c1, c2, r.z, h, h);
            }
        }
        if (s * e.y > 0.0) {
            return e;
        }
        let stopped = locate_stop(lp, s, ta, xa, va, e.x, e.y, fm, l0, c1, c2, h);
        x = stopped.x;
        t0 = stopped.y;
    }
    // Phase 2: at rest from t0.
    let kx = lp.k * x;
    let fl0 = interp(l0, c1, c2, t0 / h) - kx;
    let fa0 = fm + fl0;
    let s0 = dir(fa0);
    let m0 = breakaway_margin(lp, s0, fa0, fl0);
    var tb = t0;
    var s = s0;
    if (!(m0 > 0.0)) {
        let fl1 = l1 - kx;
        let fa1 = fm + fl1;
        let s1 = dir(fa1);
        let m1 = breakaway_margin(lp, s1, fa1, fl1);
        if (m1 <= 0.0) {
            return vec2<f32>(x, 0.0);
        }
        // the margin at t0 in the direction s1 (≤ 0)
        let m0s = breakaway_margin(lp, s1, fa0, fl0);
        tb = locate_breakaway(lp, s1, fm, kx, l0, c1, c2, t0, m0s, h, m1);
        s = s1;
    }
    // Slide from rest over [tb, h], from the velocity run.rest_v = 0 (see layout.wgsl).
    var e: vec2<f32>;
    if (tb == 0.0) {
        e = slide_step(lp, s, x, run.rest_v, fm, l0, lm, l1, h);
    } else {
        e = slide_from(lp, s, x, run.rest_v, fm, l0, c1, c2, tb, h, h);
    }
    if (s * e.y > 0.0) {
        return e;
    }
    return vec2<f32>(e.x, 0.0);
}
