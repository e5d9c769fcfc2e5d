// The buffers: structs mirrored field for field by the #[repr(C)] structs of
// src/engine/gpu/layout.rs (a test compares every offset through naga), and the
// bindings of the simulation entry point. Array lengths and codes come from the
// generated prelude (src/engine/gpu/shader.rs).

struct Run {
    dt: f32,
    stroke: f32,
    stroke_min: f32,
    max_count: f32,
    alpha: f32,
    focus_tol: f32,
    fk_tol: f32,
    runaway: f32,
    kind: u32,          // CONTROLLER_PI, CONTROLLER_SMC or CONTROLLER_SUPER_TWISTING
    switching: u32,     // SWITCHING_TANH or SWITCHING_SIGN
    p_per_m: f32,
    i_per_m_s: f32,
    // the PI's firmware form: ANTI_WINDUP_CLAMP, _CONDITIONAL or _NONE; the integrator's
    // deadband (m); its leak (1/s; 0: none) and the leak's factors over one period,
    // rho and the error's weight (s); the output deadband (fraction of full duty)
    pi_anti_windup: u32,
    pi_deadband: f32,
    pi_leak: f32,
    pi_leak_rho: f32,
    pi_leak_weight: f32,
    pi_output_deadband: f32,
    lambda_p: f32,
    lambda_i: f32,
    eta: f32,
    phi: f32,
    // the super-twisting gains (duty per sqrt(m/s), duty per second)
    k1: f32,
    k2: f32,
    model_m: f32,
    model_b: f32,
    model_k: f32,
    model_f_max: f32,
    // the surface laws' nominal Coulomb term F_c (N; 0: none) and its smooth sign's
    // width (m/s)
    coulomb_model: f32,
    coulomb_width: f32,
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
    // 0: the velocity a leg at rest breaks away from, read from here so that the
    // compiler cannot specialise the friction substep's RK4 step on a constant zero
    rest_v: f32,
    // 1: the end of a substep as a fraction of it, read from here for the same reason
    // (a literal one lets the compiler fold l0 + 1 (c1 + 1 c2) into a longer sum that it
    // may reorder)
    one: f32,
    base: array<f32, JOINT_FLOATS>,
    platform: array<f32, JOINT_FLOATS>,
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
    // the actuator's friction as friction::Friction::<f32>::new gives it: F_c, F_s − F_c,
    // 1/v_s, the screw's losses per newton of load 1/η_f − 1 and 1 − η_b (all zero but
    // inv_vs: no friction)
    f_c: f32,
    f_sc: f32,
    inv_vs: f32,
    c_drive: f32,
    c_back: f32,
    // the drive as plant::Drive::<f32>::new gives it: the PWM deadband δ and 1/(1 − δ),
    // the electrical lag's exp(−h/τ) and substep-average weight (both 0: no lag), half
    // the backlash (m); the leg is 20 words
    deadband: f32,
    deadband_gain: f32,
    lag_decay: f32,
    lag_gain: f32,
    half_gap: f32,
}

struct Instance {
    legs: array<Leg, LEGS>,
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
    // the super-twisting integrator (duty; 0 under the other laws)
    w: f32,
    // the motor's current as a fraction of full duty (the electrical lag's state)
    current: f32,
    // the flank the nut rests on, ±1 (backlash's state)
    flank: f32,
}

struct State {
    legs: array<LegState, LEGS>,
    guess: array<f32, POSE_COORDS>,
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
    sum_abs_e: array<f32, LEGS>,
    sum_sq_e: array<f32, LEGS>,
    max_e: array<f32, LEGS>,
    min_e: array<f32, LEGS>,
    sum_power: array<f32, LEGS>,
    max_power: array<f32, LEGS>,
    sum_abs_dd: array<f32, LEGS>,
    reversals: array<u32, LEGS>,
    saturated: array<u32, LEGS>,
    contacts: array<u32, LEGS>,
    max_pose: array<f32, POSE_COORDS>,
    sum_sq_pose: array<f32, POSE_COORDS>,
    // per leg: first step with |s_true| <= band (NOT_REACHED before), and the largest
    // |s_true| from then on
    reach_step: array<u32, LEGS>,
    max_s_after: array<f32, LEGS>,
    max_s_settled: array<f32, LEGS>,
}

@group(0) @binding(0) var<storage, read> run: Run;
@group(0) @binding(1) var<storage, read> setpoints: array<f32>;
@group(0) @binding(2) var<storage, read> instances: array<Instance>;
@group(0) @binding(3) var<storage, read_write> states: array<State>;
@group(0) @binding(4) var<storage, read_write> accums: array<Accum>;
