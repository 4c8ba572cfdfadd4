// Edge-direction adaptive anti-aliasing, paper eq. 23-24 (src/post/antialias.rs antialias).

struct P {
    w: u32, h: u32, max_len: u32, pad: u32,
    thr: f32, inv_s: f32, inv_c: f32, pad2: f32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> img: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

fn lum_at(x: u32, y: u32) -> f32 {
    let o = (y * p.w + x) * 3u;
    return 0.299 * img[o] + 0.587 * img[o + 1u] + 0.114 * img[o + 2u];
}

fn bilinear(x: f32, y: f32) -> vec3<f32> {
    let xc = clamp(x, 0.0, f32(p.w - 1u));
    let yc = clamp(y, 0.0, f32(p.h - 1u));
    let x0 = u32(xc);
    let y0 = u32(yc);
    let x1 = min(x0 + 1u, p.w - 1u);
    let y1 = min(y0 + 1u, p.h - 1u);
    let fx = xc - f32(x0);
    let fy = yc - f32(y0);
    let a = px(0u, p.w, i32(x0), i32(y0)) * (1.0 - fx) + px(0u, p.w, i32(x1), i32(y0)) * fx;
    let b = px(0u, p.w, i32(x0), i32(y1)) * (1.0 - fx) + px(0u, p.w, i32(x1), i32(y1)) * fx;
    return a * (1.0 - fy) + b * fy;
}

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let x = g.x;
    let r = g.y;
    let i = r * p.w + x;
    let c0 = px(0u, p.w, i32(x), i32(r));
    out[i * 3u] = c0.x;
    out[i * 3u + 1u] = c0.y;
    out[i * 3u + 2u] = c0.z;
    let rm = u32(max(i32(r) - 1, 0));
    let rp = min(r + 1u, p.h - 1u);
    let xm = u32(max(i32(x) - 1, 0));
    let xp = min(x + 1u, p.w - 1u);
    let gx = (lum_at(xp, rm) + 2.0 * lum_at(xp, r) + lum_at(xp, rp))
        - (lum_at(xm, rm) + 2.0 * lum_at(xm, r) + lum_at(xm, rp));
    let gy = (lum_at(xm, rp) + 2.0 * lum_at(x, rp) + lum_at(xp, rp))
        - (lum_at(xm, rm) + 2.0 * lum_at(x, rm) + lum_at(xp, rm));
    let m = 0.25 * sqrt(gx * gx + gy * gy);
    if m <= p.thr {
        return;
    }
    let s = clamp((m - p.thr) / max(1.0 - p.thr, 1e-6), 0.0, 1.0);
    let l = 1u + u32(round_pos(f32(p.max_len - 1u) * s));
    let nx = gx / (4.0 * m);
    let ny = gy / (4.0 * m);
    var acc = c0;
    var wsum = 1.0;
    for (var k = 1u; k <= l; k++) {
        for (var sg = 0; sg < 2; sg++) {
            var d = f32(k);
            if sg == 0 {
                d = -d;
            }
            let q = bilinear(f32(x) + d * nx, f32(r) + d * ny);
            let dq = q - c0;
            let dc = dot(dq, dq);
            let wgt = exp(-(d * d) * p.inv_s - dc * p.inv_c);
            acc = acc + wgt * q;
            wsum = wsum + wgt;
        }
    }
    let o = acc / wsum;
    out[i * 3u] = o.x;
    out[i * 3u + 1u] = o.y;
    out[i * 3u + 2u] = o.z;
}
