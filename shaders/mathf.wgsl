// src/model/mathf.rs: the portable elementary functions, operation for operation.

fn sin_cos_k(x: f32) -> vec2<f32> {
    let k = round(x * TWO_OVER_PI);
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let z = r * r;
    let s = r + r * z * (SIN_S1 + z * (SIN_S2 + z * SIN_S3));
    let c = 1.0 - 0.5 * z + z * z * (COS_C1 + z * (COS_C2 + z * COS_C3));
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
    let k = round(x * LOG2_E);
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let z = r * r;
    let p = ((((EXP_P0 * r + EXP_P1) * r + EXP_P2) * r + EXP_P3) * r + EXP_P4) * r + EXP_P5;
    let y = p * z + (r + 1.0);
    return y * bitcast<f32>(u32(i32(k) + 127) << 23u);
}

fn ln_k(x: f32) -> f32 {
    let bits = bitcast<u32>(x);
    var e = i32((bits >> 23u) & 0xffu) - 126;
    var m = bitcast<f32>((bits & 0x007fffffu) | 0x3f000000u);
    if (m < FRAC_1_SQRT_2) {
        e -= 1;
        m = m + m - 1.0;
    } else {
        m -= 1.0;
    }
    let z = m * m;
    let p = (((((((LN_P0 * m - LN_P1) * m + LN_P2) * m - LN_P3) * m + LN_P4) * m - LN_P5) * m
        + LN_P6) * m - LN_P7) * m + LN_P8;
    let ef = f32(e);
    var y = m * (z * p);
    y += ef * LN2_LO;
    y += -0.5 * z;
    return (m + y) + ef * LN2_HI;
}

fn tanh_k(x: f32) -> f32 {
    let a = min(abs(x), TANH_SATURATION);
    let e = exp_k(-2.0 * a);
    let t = (1.0 - e) / (1.0 + e);
    if (x < 0.0) {
        return -t;
    }
    return t;
}
