// src/model/controller/: one leg's control law on the measured state, PI or SMC as
// run.kind says. Returns the unsaturated command u, the sliding variable s (0 under
// PI) and the new integral of the tracking error.

struct Command {
    u: f32,
    s: f32,
    integral: f32,
}

fn control(integral0: f32, xm: f32, vm: f32, x_d: f32, v_d: f32, a_d: f32, p_est: f32, dt: f32) -> Command {
    var integral = integral0;
    var u = 0.0;
    var s = 0.0;
    if (run.kind == CONTROLLER_PI) {
        let e = x_d - xm;
        let limit = 1.0 / run.i_per_m_s;
        integral = min(max(integral + e * dt, -limit), limit);
        u = run.p_per_m * e + run.i_per_m_s * integral;
    } else {
        integral = integral + (xm - x_d) * dt;
        let e = xm - x_d;
        let e_dot = vm - v_d;
        s = e_dot + run.lambda_p * e + run.lambda_i * integral;
        let equivalent = ((run.model_b - run.model_m * run.lambda_p) * vm
            + (run.model_k - run.model_m * run.lambda_i) * xm - p_est
            + run.model_m * (a_d + run.lambda_p * v_d + run.lambda_i * x_d)) / run.model_f_max;
        var sigma = 0.0;
        if (run.switching == SWITCHING_TANH) {
            sigma = tanh_k(s / run.phi);
        } else if (s > 0.0) {
            sigma = 1.0;
        } else if (s < 0.0) {
            sigma = -1.0;
        }
        u = equivalent - run.eta * sigma;
    }
    return Command(u, s, integral);
}
