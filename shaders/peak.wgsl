// The FP32 peak microbenchmark of src/engine/gpu/peak.rs: every invocation runs
// `iterations` passes of 32 independent fused multiply-add chains (eight vec4), with
// the multiplier and addend read from a buffer so that no compiler can fold them, and
// writes the chains' sum so that none is dead code. Each pass is 32 FMAs, 64 flops.
// `mad_peak` is the same with `x * a + b` written out (a multiply and an add, which a
// driver may or may not fuse), for adapters whose `fma` is slower than the pair.

struct PeakParams {
    a: f32,
    b: f32,
    iterations: u32,
    row_width: u32,
}

@group(0) @binding(0) var<storage, read> params: PeakParams;
@group(0) @binding(1) var<storage, read_write> sink: array<f32>;

@compute @workgroup_size(64)
fn fma_peak(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_width;
    let a = vec4<f32>(params.a);
    let b = vec4<f32>(params.b);
    let s = f32(i & 1023u) * 1e-6;
    var x0 = vec4<f32>(s, s + 0.01, s + 0.02, s + 0.03);
    var x1 = x0 + vec4<f32>(0.1);
    var x2 = x0 + vec4<f32>(0.2);
    var x3 = x0 + vec4<f32>(0.3);
    var x4 = x0 + vec4<f32>(0.4);
    var x5 = x0 + vec4<f32>(0.5);
    var x6 = x0 + vec4<f32>(0.6);
    var x7 = x0 + vec4<f32>(0.7);
    for (var k = 0u; k < params.iterations; k = k + 1u) {
        x0 = fma(x0, a, b);
        x1 = fma(x1, a, b);
        x2 = fma(x2, a, b);
        x3 = fma(x3, a, b);
        x4 = fma(x4, a, b);
        x5 = fma(x5, a, b);
        x6 = fma(x6, a, b);
        x7 = fma(x7, a, b);
    }
    let t = ((x0 + x1) + (x2 + x3)) + ((x4 + x5) + (x6 + x7));
    sink[i] = (t.x + t.y) + (t.z + t.w);
}

@compute @workgroup_size(64)
fn mad_peak(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_width;
    let a = vec4<f32>(params.a);
    let b = vec4<f32>(params.b);
    let s = f32(i & 1023u) * 1e-6;
    var x0 = vec4<f32>(s, s + 0.01, s + 0.02, s + 0.03);
    var x1 = x0 + vec4<f32>(0.1);
    var x2 = x0 + vec4<f32>(0.2);
    var x3 = x0 + vec4<f32>(0.3);
    var x4 = x0 + vec4<f32>(0.4);
    var x5 = x0 + vec4<f32>(0.5);
    var x6 = x0 + vec4<f32>(0.6);
    var x7 = x0 + vec4<f32>(0.7);
    for (var k = 0u; k < params.iterations; k = k + 1u) {
        x0 = x0 * a + b;
        x1 = x1 * a + b;
        x2 = x2 * a + b;
        x3 = x3 * a + b;
        x4 = x4 * a + b;
        x5 = x5 * a + b;
        x6 = x6 * a + b;
        x7 = x7 * a + b;
    }
    let t = ((x0 + x1) + (x2 + x3)) + ((x4 + x5) + (x6 + x7));
    sink[i] = (t.x + t.y) + (t.z + t.w);
}
