// Helpers shared by every kernel (prepended to each shader).

fn smoothstep01(x: f32, lo: f32, hi: f32) -> f32 {
    let s = clamp((x - lo) / (hi - lo), 0.0, 1.0);
    return s * s * (3.0 - 2.0 * s);
}

// Rust's f32::round for x >= 0 (half away from zero; WGSL's round is half to even).
fn round_pos(x: f32) -> f32 {
    return floor(x + 0.5);
}

// Integer power by repeated squaring (the order of Rust's powi).
fn powi(b: f32, n: i32) -> f32 {
    var r = 1.0;
    var x = b;
    var e = n;
    loop {
        if (e & 1) != 0 {
            r = r * x;
        }
        e = e >> 1u;
        if e == 0 {
            break;
        }
        x = x * x;
    }
    return r;
}

// Keys cubic convolution weights for taps -1, 0, 1, 2 around fraction f.
fn cubic_weights(f: f32, a: f32) -> vec4<f32> {
    let x0 = 1.0 + f;
    let x1 = f;
    let x2 = 1.0 - f;
    let x3 = 2.0 - f;
    let far0 = ((a * x0 - 5.0 * a) * x0 + 8.0 * a) * x0 - 4.0 * a;
    let near1 = ((a + 2.0) * x1 - (a + 3.0)) * x1 * x1 + 1.0;
    let near2 = ((a + 2.0) * x2 - (a + 3.0)) * x2 * x2 + 1.0;
    let far3 = ((a * x3 - 5.0 * a) * x3 + 8.0 * a) * x3 - 4.0 * a;
    return vec4<f32>(far0, near1, near2, far3);
}

fn luma3(p: vec3<f32>) -> f32 {
    return 0.299 * p.x + 0.587 * p.y + 0.114 * p.z;
}
