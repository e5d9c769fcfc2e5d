//! The shader source, assembled from one Rust source of truth for its numbers.
//!
//! WGSL has no includes, so the host builds the module: a generated prelude of
//! `const` declarations, then the files of `shaders/` in [`FILES`] order (each file
//! mirrors a Rust module and uses the prelude's names instead of literals). The
//! prelude is written from the Rust constants themselves: integers as `u32`
//! literals, `f32` values in Rust's shortest round-trip form with the `f` suffix, so
//! the WGSL front end parses them straight to the same `f32` bits (a test checks it
//! through naga).

use crate::engine::gpu::layout::{
    ANTI_WINDUP_CLAMP, ANTI_WINDUP_CONDITIONAL, ANTI_WINDUP_NONE, CONTROLLER_PI, CONTROLLER_SMC,
    CONTROLLER_SUPER_TWISTING, LEGS, POSE_COORDS, SWITCHING_SIGN, SWITCHING_TANH,
};
use crate::engine::gpu::WORKGROUP_SIZE;
use crate::kernel::{FINITE_BOUND, NOT_REACHED, SETPOINT_LEG_FLOATS, SETPOINT_POSE, SETPOINT_STRIDE};
use crate::model::{friction, linalg, mathf, rng};

/// The shader files in the order the module concatenates them.
pub const FILES: &[(&str, &str)] = &[
    ("layout.wgsl", include_str!("../../../shaders/layout.wgsl")),
    ("rng.wgsl", include_str!("../../../shaders/rng.wgsl")),
    ("mathf.wgsl", include_str!("../../../shaders/mathf.wgsl")),
    ("sensor.wgsl", include_str!("../../../shaders/sensor.wgsl")),
    ("linalg.wgsl", include_str!("../../../shaders/linalg.wgsl")),
    (
        "kinematics.wgsl",
        include_str!("../../../shaders/kinematics.wgsl"),
    ),
    (
        "controllers.wgsl",
        include_str!("../../../shaders/controllers.wgsl"),
    ),
    ("friction.wgsl", include_str!("../../../shaders/friction.wgsl")),
    ("kernel.wgsl", include_str!("../../../shaders/kernel.wgsl")),
];

/// The FP32 peak microbenchmark ([`super::peak`]): a module of its own, without the
/// prelude.
pub const PEAK: (&str, &str) = ("peak.wgsl", include_str!("../../../shaders/peak.wgsl"));

/// Test entry points, appended to the module by [`probe_source`] only.
pub const PROBES: (&str, &str) = ("probes.wgsl", include_str!("../../../shaders/probes.wgsl"));

/// A constant of the prelude.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    U32(u32),
    F32(f32),
}

/// Every constant the shader takes from Rust, by its WGSL name.
pub fn constants() -> Vec<(&'static str, Value)> {
    use Value::{F32, U32};
    let u = |x: usize| U32(u32::try_from(x).expect("fits a u32"));
    vec![
        // layout and codes
        ("LEGS", u(LEGS)),
        ("POSE_COORDS", u(POSE_COORDS)),
        ("JOINT_FLOATS", u(3 * LEGS)),
        ("WORKGROUP_SIZE", U32(WORKGROUP_SIZE)),
        ("CONTROLLER_PI", U32(CONTROLLER_PI)),
        ("CONTROLLER_SMC", U32(CONTROLLER_SMC)),
        ("CONTROLLER_SUPER_TWISTING", U32(CONTROLLER_SUPER_TWISTING)),
        ("SWITCHING_TANH", U32(SWITCHING_TANH)),
        ("SWITCHING_SIGN", U32(SWITCHING_SIGN)),
        ("ANTI_WINDUP_CLAMP", U32(ANTI_WINDUP_CLAMP)),
        ("ANTI_WINDUP_CONDITIONAL", U32(ANTI_WINDUP_CONDITIONAL)),
        ("ANTI_WINDUP_NONE", U32(ANTI_WINDUP_NONE)),
        // the PI's integral guard without anti-windup (`PiGains::step` converts it the
        // same way)
        (
            "WINDUP_GUARD_DUTY",
            F32(crate::model::controller::pi::WINDUP_GUARD_DUTY as f32),
        ),
        ("SETPOINT_STRIDE", u(SETPOINT_STRIDE)),
        ("SETPOINT_LEG_FLOATS", u(SETPOINT_LEG_FLOATS)),
        ("SETPOINT_POSE", u(SETPOINT_POSE)),
        // sentinels
        ("FINITE_BOUND", F32(FINITE_BOUND as f32)),
        ("NOT_REACHED", U32(NOT_REACHED)),
        // the plant's RK4 weight (`plant::rk4_step` converts 1/6 the same way)
        ("RK4_SIXTH", F32((1.0f64 / 6.0) as f32)),
        // rng
        ("MIX_MUL1", U32(rng::MIX_MUL1)),
        ("MIX_MUL2", U32(rng::MIX_MUL2)),
        ("SEED_KEY", U32(rng::SEED_KEY)),
        ("UNIFORM_SCALE", F32(rng::UNIFORM_SCALE as f32)),
        ("PI_F32", F32(std::f32::consts::PI)),
        // linalg
        ("F32_EPSILON", F32(f32::EPSILON)),
        ("PIVOT_EPSILONS", F32(linalg::PIVOT_EPSILONS as f32)),
        // mathf
        ("TWO_OVER_PI", F32(mathf::TWO_OVER_PI)),
        ("PIO2_HI", F32(mathf::PIO2_HI)),
        ("PIO2_LO", F32(mathf::PIO2_LO)),
        ("SIN_S1", F32(mathf::SIN_S1)),
        ("SIN_S2", F32(mathf::SIN_S2)),
        ("SIN_S3", F32(mathf::SIN_S3)),
        ("COS_C1", F32(mathf::COS_C1)),
        ("COS_C2", F32(mathf::COS_C2)),
        ("COS_C3", F32(mathf::COS_C3)),
        ("LOG2_E", F32(mathf::LOG2_E)),
        ("LN2_HI", F32(mathf::LN2_HI)),
        ("LN2_LO", F32(mathf::LN2_LO)),
        ("EXP_P0", F32(mathf::EXP_P0)),
        ("EXP_P1", F32(mathf::EXP_P1)),
        ("EXP_P2", F32(mathf::EXP_P2)),
        ("EXP_P3", F32(mathf::EXP_P3)),
        ("EXP_P4", F32(mathf::EXP_P4)),
        ("EXP_P5", F32(mathf::EXP_P5)),
        ("LN_P0", F32(mathf::LN_P0)),
        ("LN_P1", F32(mathf::LN_P1)),
        ("LN_P2", F32(mathf::LN_P2)),
        ("LN_P3", F32(mathf::LN_P3)),
        ("LN_P4", F32(mathf::LN_P4)),
        ("LN_P5", F32(mathf::LN_P5)),
        ("LN_P6", F32(mathf::LN_P6)),
        ("LN_P7", F32(mathf::LN_P7)),
        ("LN_P8", F32(mathf::LN_P8)),
        ("FRAC_1_SQRT_2", F32(mathf::FRAC_1_SQRT_2)),
        ("TANH_SATURATION", F32(mathf::TANH_SATURATION)),
        // friction: the event locations' iteration count and the Stribeck exponent's floor
        // (`Friction::stribeck` converts it the same way)
        ("LOCATE_ITERATIONS", U32(friction::LOCATE_ITERATIONS)),
        ("STOP_NEWTON_ITERATIONS", U32(friction::STOP_NEWTON_ITERATIONS)),
        ("STRIBECK_EXP_FLOOR", F32(friction::STRIBECK_EXP_FLOOR as f32)),
    ]
}

/// An `f32` as a WGSL literal that parses back to the same bits: Rust's shortest
/// round-trip decimal with the `f` suffix (a concrete `f32` literal, parsed directly
/// to `f32`, not through an abstract float). Negative values are a negated literal.
pub fn wgsl_f32(x: f32) -> String {
    assert!(x.is_finite(), "WGSL has no literal for {x}");
    let s = format!("{:?}", x.abs());
    let s = if s.contains(['.', 'e']) {
        s
    } else {
        format!("{s}.0")
    };
    if x.is_sign_negative() {
        format!("-{s}f")
    } else {
        format!("{s}f")
    }
}

/// The generated `const` declarations.
pub fn prelude() -> String {
    let mut out =
        String::from("// generated by src/engine/gpu/shader.rs from the Rust constants; do not edit\n");
    for (name, v) in constants() {
        let line = match v {
            Value::U32(x) => format!("const {name}: u32 = {x}u;\n"),
            Value::F32(x) => format!("const {name}: f32 = {};\n", wgsl_f32(x)),
        };
        out.push_str(&line);
    }
    out
}

fn assemble(files: &[(&str, &str)]) -> String {
    let mut out = prelude();
    for (name, text) in files {
        out.push_str(&format!(
            "\n// ---------------------------------------------------------------- shaders/{name}\n"
        ));
        out.push_str(text);
    }
    out
}

/// The simulation module: prelude, then [`FILES`], its leg loops unrolled.
pub fn shader_source() -> String {
    unroll_leg_loops(&assemble(FILES))
}

/// The loop header that [`unroll_leg_loops`] unrolls.
pub const LEG_LOOP: &str = "for (var i = 0u; i < LEGS; i++) {";

/// Every loop `for (var i = 0u; i < LEGS; i++) { body }` (the header alone on its
/// line) written out as `LEGS` blocks `{ let i = 0u; body } { let i = 1u; body } …`.
pub fn unroll_leg_loops(src: &str) -> String {
    let lines: Vec<&str> = src.lines().collect();
    let mut out = String::with_capacity(src.len() * 4);
    let mut n = 0;
    while n < lines.len() {
        let line = lines[n];
        if line.trim() != LEG_LOOP {
            out.push_str(line);
            out.push('\n');
            n += 1;
            continue;
        }
        let indent = &line[..line.len() - line.trim_start().len()];
        // the body: up to the line that closes the header's brace
        let mut depth = 1i32;
        let mut end = n + 1;
        while end < lines.len() {
            for ch in lines[end].chars() {
                match ch {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if depth == 0 {
                break;
            }
            end += 1;
        }
        assert!(
            depth == 0 && lines[end].trim() == "}",
            "unbalanced leg loop at line {n}"
        );
        let body = unroll_leg_loops(&lines[n + 1..end].join("\n"));
        for leg in 0..LEGS {
            out.push_str(&format!("{indent}{{\n{indent}    let i = {leg}u;\n"));
            out.push_str(&body);
            out.push_str(&format!("{indent}}}\n"));
        }
        n = end + 1;
    }
    out
}

/// The simulation module with the probe entry points of `shaders/probes.wgsl`.
pub fn probe_source() -> String {
    let mut files = FILES.to_vec();
    files.push(PROBES);
    assemble(&files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A leg loop becomes six blocks, each binding `i` to its leg, with the body's own
    /// braces and any loop inside it kept; other loops and text are left alone; and the
    /// assembled module has no leg loop left.
    #[test]
    fn leg_loops_are_written_out_once_per_leg() {
        let src = "fn f() {\n    for (var i = 0u; i < LEGS; i++) {\n        if (a[i] > 0.0) {\n            b[i] = 1.0;\n        }\n        for (var j = 0u; j < 2u; j++) {\n            c[i] += 1.0;\n        }\n    }\n    for (var k = 0u; k < 3u; k++) {\n        d[k] = 0.0;\n    }\n}\n";
        let out = unroll_leg_loops(src);
        assert!(!out.contains(LEG_LOOP), "{out}");
        for leg in 0..LEGS {
            assert_eq!(out.matches(&format!("let i = {leg}u;")).count(), 1, "{out}");
        }
        assert_eq!(out.matches("b[i] = 1.0;").count(), LEGS);
        assert_eq!(out.matches("for (var j = 0u; j < 2u; j++) {").count(), LEGS);
        assert_eq!(out.matches("for (var k = 0u; k < 3u; k++) {").count(), 1);
        assert_eq!(out.matches('{').count(), out.matches('}').count());
        assert!(!shader_source().contains(LEG_LOOP));
        assert!(FILES.iter().any(|(_, text)| text.contains(LEG_LOOP)));
    }
}
