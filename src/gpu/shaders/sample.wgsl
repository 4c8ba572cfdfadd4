// Samplers of an interleaved RGB image held in the binding `img` (declared by the kernel), the
// image starting at float offset `base`; borders replicated (src/synth/warp.rs sample_rgb).

fn px(base: u32, w: u32, x: i32, y: i32) -> vec3<f32> {
    let o = base + (u32(y) * w + u32(x)) * 3u;
    return vec3<f32>(img[o], img[o + 1u], img[o + 2u]);
}

// kernel 0 = bilinear, 1 = bicubic (Keys a, result clamped to [0, 1]).
fn sample_rgb(base: u32, w: u32, h: u32, x: f32, y: f32, kernel: u32, a: f32) -> vec3<f32> {
    let xc = clamp(x, 0.0, f32(w - 1u));
    let yc = clamp(y, 0.0, f32(h - 1u));
    let x0f = floor(xc);
    let y0f = floor(yc);
    let fx = xc - x0f;
    let fy = yc - y0f;
    let x0 = i32(x0f);
    let y0 = i32(y0f);
    let wm = i32(w) - 1;
    let hm = i32(h) - 1;
    if kernel == 0u {
        let x1 = min(x0 + 1, wm);
        let y1 = min(y0 + 1, hm);
        let top = px(base, w, x0, y0) * (1.0 - fx) + px(base, w, x1, y0) * fx;
        let bot = px(base, w, x0, y1) * (1.0 - fx) + px(base, w, x1, y1) * fx;
        return top * (1.0 - fy) + bot * fy;
    }
    let wx = cubic_weights(fx, a);
    let wy = cubic_weights(fy, a);
    let xs = vec4<i32>(clamp(x0 - 1, 0, wm), x0, min(x0 + 1, wm), min(x0 + 2, wm));
    var out = vec3<f32>(0.0);
    for (var j = 0; j < 4; j++) {
        let yy = clamp(y0 + j - 1, 0, hm);
        var acc = vec3<f32>(0.0);
        for (var k = 0; k < 4; k++) {
            acc = acc + wx[k] * px(base, w, xs[k], yy);
        }
        out = out + wy[j] * acc;
    }
    return clamp(out, vec3<f32>(0.0), vec3<f32>(1.0));
}
