// src/model/sensor.rs: the quantised reading (WGSL's round is half to even, as
// mathf::round_even).

fn sensor_read(x: f32, noise: f32, stroke: f32, max_count: f32) -> f32 {
    let counts = min(max(round(x / stroke * max_count + noise), 0.0), max_count);
    return counts * stroke / max_count;
}
