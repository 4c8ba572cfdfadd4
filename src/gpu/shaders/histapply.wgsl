// See hist.wgsl: every pixel mapped by its four surrounding tiles' LUTs, blended bilinearly.

struct P {
    w: u32, h: u32, bins: u32, nx: u32,
    ny: u32, bw: u32, bh: u32, base: u32,
    t: f32, strength: f32, ntiles: u32, pad: u32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> img: array<f32>;
@group(0) @binding(2) var<storage, read> lut: array<f32>;
// Per column then per row: (index of the centre at or before, the next, weight of the next).
@group(0) @binding(3) var<storage, read> locs: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

fn apply_lut(o: u32, v: f32) -> f32 {
    let bins = p.bins;
    let x = clamp(clamp(v, 0.0, 1.0) * f32(bins) - 0.5, 0.0, f32(bins - 1u));
    let k = min(u32(x), bins - 2u);
    let f = x - f32(k);
    return lut[o + k] * (1.0 - f) + lut[o + k + 1u] * f;
}

fn ycbcr(q: vec3<f32>) -> vec3<f32> {
    let y = 0.299 * q.x + 0.587 * q.y + 0.114 * q.z;
    return vec3<f32>(y, 0.5 + (q.z - y) * 0.564, 0.5 + (q.x - y) * 0.713);
}

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let i = g.y * p.w + g.x;
    let cx = locs[g.x];
    let cy = locs[p.w + g.y];
    let xa = u32(cx.x);
    let xb = u32(cx.y);
    let ya = u32(cy.x);
    let yb = u32(cy.y);
    let fx = cx.z;
    let fy = cy.z;
    let pv = ycbcr(vec3<f32>(img[i * 3u], img[i * 3u + 1u], img[i * 3u + 2u]));
    var q = vec3<f32>(0.0);
    for (var c = 0u; c < 3u; c++) {
        let v = pv[c];
        let maa = apply_lut(((ya * p.nx + xa) * 3u + c) * p.bins, v);
        let mba = apply_lut(((ya * p.nx + xb) * 3u + c) * p.bins, v);
        let mab = apply_lut(((yb * p.nx + xa) * 3u + c) * p.bins, v);
        let mbb = apply_lut(((yb * p.nx + xb) * 3u + c) * p.bins, v);
        let top = maa * (1.0 - fx) + mba * fx;
        let bot = mab * (1.0 - fx) + mbb * fx;
        q[c] = v + p.strength * (top * (1.0 - fy) + bot * fy);
    }
    let y = q.x;
    let cb = q.y - 0.5;
    let cr = q.z - 0.5;
    let r = y + cr / 0.713;
    let b = y + cb / 0.564;
    let gg = (y - 0.299 * r - 0.114 * b) / 0.587;
    out[i * 3u] = clamp(r, 0.0, 1.0);
    out[i * 3u + 1u] = clamp(gg, 0.0, 1.0);
    out[i * 3u + 2u] = clamp(b, 0.0, 1.0);
}
