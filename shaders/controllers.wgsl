// src/model/controller/: one leg's control law on the measured state, PI, SMC or
// super-twisting SMC as run.kind says. Returns the unsaturated command u, the sliding
// variable s (0 under PI), the new integral of the tracking error and the new
// super-twisting integrator w (passed through unchanged under the other laws).

struct Command {
    u: f32,
    s: f32,
    integral: f32,
    w: f32,
}

// sgn(s) with sgn(0) = 0
fn sign_k(s: f32) -> f32 {
    if (s > 0.0) {
        return 1.0;
    } else if (s < 0.0) {
        return -1.0;
    }
    return 0.0;
}

fn control(integral0: f32, w0: f32, xm: f32, vm: f32, x_d: f32, v_d: f32, a_d: f32, p_est: f32, dt: f32) -> Command {
    var integral = integral0;
    var w = w0;
    var u = 0.0;
    var s = 0.0;
    if (run.kind == CONTROLLER_PI) {
        // pi.rs: PiGains::step, the firmware's form from run.pi_* (the leak's factors
        // computed on the host by pi::leak_factors, as the CPU computes them)
        let e = x_d - xm;
        var kept = integral;
        var weight = dt;
        if (run.pi_leak > 0.0) {
            kept = run.pi_leak_rho * integral;
            weight = run.pi_leak_weight;
        }
        let integrates = abs(e) >= run.pi_deadband;
        var next = kept;
        if (integrates) {
            next = kept + e * weight;
        }
        if (run.pi_anti_windup == ANTI_WINDUP_CLAMP) {
            let limit = 1.0 / run.i_per_m_s;
            next = min(max(next, -limit), limit);
        } else if (run.pi_anti_windup == ANTI_WINDUP_CONDITIONAL) {
            let trial = run.p_per_m * e + run.i_per_m_s * next;
            if (integrates && abs(trial) > 1.0 && trial * e > 0.0) {
                next = kept;
            }
        } else {
            let guard = WINDUP_GUARD_DUTY / run.i_per_m_s;
            next = min(max(next, -guard), guard);
        }
        integral = next;
        u = run.p_per_m * e + run.i_per_m_s * integral;
        if (abs(u) < run.pi_output_deadband) {
            u = 0.0;
        }
    } else {
        // the surface and the equivalent control that SMC and super-twisting share
        // (smc.rs: sliding_variable, equivalent_control)
        integral = integral + (xm - x_d) * dt;
        let e = xm - x_d;
        let e_dot = vm - v_d;
        s = e_dot + run.lambda_p * e + run.lambda_i * integral;
        var f = (run.model_b - run.model_m * run.lambda_p) * vm
            + (run.model_k - run.model_m * run.lambda_i) * xm - p_est
            + run.model_m * (a_d + run.lambda_p * v_d + run.lambda_i * x_d);
        // the nominal Coulomb term, only when there is one (smc.rs: CoulombModel)
        if (run.coulomb_model > 0.0) {
            f = f + run.coulomb_model * tanh_k(vm / run.coulomb_width);
        }
        let equivalent = f / run.model_f_max;
        if (run.kind == CONTROLLER_SUPER_TWISTING) {
            // super_twisting.rs: w enters the duty before its own (clamped) update
            let sg = sign_k(s);
            u = equivalent - run.k1 * sqrt(abs(s)) * sg + w0;
            w = min(max(w0 - run.k2 * dt * sg, -1.0), 1.0);
        } else {
            var sigma = 0.0;
            if (run.switching == SWITCHING_TANH) {
                sigma = tanh_k(s / run.phi);
            } else {
                sigma = sign_k(s);
            }
            u = equivalent - run.eta * sigma;
        }
    }
    return Command(u, s, integral, w);
}
