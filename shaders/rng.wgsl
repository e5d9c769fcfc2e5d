// src/model/rng.rs: counter-based random numbers keyed by (seed, instance, stream, step).

fn mix32(h0: u32) -> u32 {
    var h = h0;
    h ^= h >> 16u;
    h *= MIX_MUL1;
    h ^= h >> 15u;
    h *= MIX_MUL2;
    h ^= h >> 16u;
    return h;
}

fn hash4(seed: u32, instance: u32, stream: u32, step: u32) -> u32 {
    var h = mix32(seed ^ SEED_KEY);
    h = mix32(h ^ instance);
    h = mix32(h ^ stream);
    return mix32(h ^ step);
}

fn uniform01(h: u32) -> f32 {
    return f32(2u * (h >> 9u) + 1u) * UNIFORM_SCALE;
}

fn normal(seed: u32, instance: u32, stream: u32, step: u32) -> f32 {
    let u1 = uniform01(hash4(seed, instance, 2u * stream, step));
    let u2 = uniform01(hash4(seed, instance, 2u * stream + 1u, step));
    return sqrt(-2.0 * ln_k(u1)) * sin_cos_k(2.0 * PI_F32 * u2).y;
}
