// Both keyframes warped to t, their confidences and the (unsmoothed) weight of W0
// (src/synth/composite.rs candidates). img = I0 then I1 (RGB, 3n floats each).

struct P {
    w: u32, h: u32, kernel: u32, select_on: u32,
    t: f32, a: f32, ew: f32, ow: f32,
    agree_lo: f32, agree_hi: f32, pmax: i32, gated: u32,
    motion_k: f32, motion_tau: f32, target_gain: f32, has_bias: u32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> img: array<f32>;
// (m_edge0, m_edge1, rigid, flat bits: 1 = I0's window flat, 2 = I1's).
@group(0) @binding(2) var<storage, read> paux: array<vec4<f32>>;
// (F_t0.x, F_t0.y, F_t1.x, F_t1.y).
@group(0) @binding(3) var<storage, read> tflow: array<vec4<f32>>;
// (cov0, cov1, conf0, conf1).
@group(0) @binding(4) var<storage, read> tconf: array<vec4<f32>>;
// (|V|, stroke-target bias).
@group(0) @binding(5) var<storage, read> tmisc: array<vec2<f32>>;
// W0 (3n floats) then W1 (3n floats).
@group(0) @binding(6) var<storage, read_write> cand: array<f32>;
@group(0) @binding(7) var<storage, read_write> wt: array<f32>;

fn inside(sx: f32, sy: f32) -> bool {
    return sx >= -0.5 && sy >= -0.5 && sx <= f32(p.w) - 0.5 && sy <= f32(p.h) - 0.5;
}

// Nearest-pixel index of (x, y), clamped.
fn nearest_index(x: f32, y: f32) -> u32 {
    let xi = u32(clamp(x + 0.5, 0.0, f32(p.w - 1u)));
    let yi = u32(clamp(y + 0.5, 0.0, f32(p.h - 1u)));
    return yi * p.w + xi;
}

// The sampler of composite.rs `sample`: a bicubic sample whose window is flat takes bilinear.
fn sample_k(base: u32, bit: u32, x: f32, y: f32) -> vec3<f32> {
    var k = p.kernel;
    if k == 1u {
        let xi = u32(clamp(x, 0.0, f32(p.w - 1u)));
        let yi = u32(clamp(y, 0.0, f32(p.h - 1u)));
        let flags = u32(paux[yi * p.w + xi].w);
        if (flags & bit) != 0u {
            k = 0u;
        }
    }
    return sample_rgb(base, p.w, p.h, x, y, k, p.a);
}

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let n = p.w * p.h;
    let i = g.y * p.w + g.x;
    let fl = tflow[i];
    let cf = tconf[i];
    let sx0 = f32(g.x) + fl.x;
    let sy0 = f32(g.y) + fl.y;
    let sx1 = f32(g.x) + fl.z;
    let sy1 = f32(g.y) + fl.w;
    let q0 = sample_k(0u, 1u, sx0, sy0);
    let q1 = sample_k(n * 3u, 2u, sx1, sy1);
    cand[i * 3u] = q0.x;
    cand[i * 3u + 1u] = q0.y;
    cand[i * 3u + 2u] = q0.z;
    cand[(n + i) * 3u] = q1.x;
    cand[(n + i) * 3u + 1u] = q1.y;
    cand[(n + i) * 3u + 2u] = q1.z;
    var c0 = 0.0;
    if inside(sx0, sy0) {
        let e0 = paux[nearest_index(sx0, sy0)].x;
        c0 = min(cf.x, 1.0) * (p.ow + (1.0 - p.ow) * cf.z) * (1.0 - p.ew + p.ew * e0);
    }
    var c1 = 0.0;
    if inside(sx1, sy1) {
        let e1 = paux[nearest_index(sx1, sy1)].y;
        c1 = min(cf.y, 1.0) * (p.ow + (1.0 - p.ow) * cf.w) * (1.0 - p.ew + p.ew * e1);
    }
    var a0 = (1.0 - p.t) * (c0 + 1e-4);
    var a1 = p.t * (c1 + 1e-4);
    if p.select_on == 0u {
        wt[i] = a0 / (a0 + a1);
        return;
    }
    let dq = abs(q0 - q1);
    let d = max(max(dq.x, dq.y), dq.z);
    let occ = 1.0 - min(c0, c1);
    // Support contrast c_hi - c_lo gates both selection terms (mirrors candidates_row).
    var gate = 1.0;
    if p.gated != 0u {
        gate = clamp(max(c0, c1) - min(c0, c1), 0.0, 1.0);
    }
    var s = gate * smoothstep01(d, p.agree_lo, p.agree_hi);
    if occ > 1e-3 && s < 1.0 {
        let m = 1.0 / (1.0 + exp(-p.motion_k * (tmisc[i].x - p.motion_tau)));
        s = max(s, gate * m * occ);
    }
    if p.has_bias != 0u {
        let k = exp(p.target_gain * tmisc[i].y);
        a0 = a0 * k;
        a1 = a1 / k;
    }
    let r = clamp(a0 / a1, 1e-8, 1e8);
    let rp = powi(r, p.pmax);
    wt[i] = (1.0 - s) * (r / (1.0 + r)) + s * (rp / (1.0 + rp));
}
