// The learned method's device steps around the network (src/model/features.rs is the CPU
// reference): `features` computes every full-resolution input channel of one pixel (time flows,
// bicubic candidates W0 / W1, bilinear occlusion confidences and M_edge, carried flow magnitude,
// motion heatmap of eq. 21, Sobel edges of the composite's luma, candidate difference);
// `downsample` forms the padded half-resolution CHW network input by 2x2 means (and the
// downsampled guide); `compose` upsamples the network's weights and residual with the joint
// bilateral filter and mixes the candidates.

struct P {
    w: u32, h: u32, hn: u32, wn: u32,
    hp: u32, wp: u32, t: f32, inv: f32,
    a0: f32, b0: f32, a1: f32, b1: f32,
    tau: f32, k: f32, _p0: u32, _p1: u32,
}
@group(0) @binding(0) var<uniform> p: P;
// The keyframes I0 (floats 0 .. 3n) and I1 (3n .. 6n), interleaved RGB (the samplers read `img`).
@group(0) @binding(1) var<storage, read> img: array<f32>;
// Per pixel: (V01.u, V01.v, V10.u, V10.v) and (fb_err0, fb_err1, M_edge0, M_edge1).
@group(0) @binding(2) var<storage, read> pflow: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> pmask: array<vec4<f32>>;
// The composite C (interleaved RGB).
@group(0) @binding(4) var<storage, read> comp: array<f32>;
// W0 (floats 0 .. 3n) and W1 (3n .. 6n), interleaved RGB.
@group(0) @binding(5) var<storage, read_write> wc: array<f32>;
// Planar full-resolution channels: diff, occ0, occ1, M_edge0, M_edge1, M_high_motion, edges,
// carried |V|.
@group(0) @binding(6) var<storage, read_write> aux: array<f32>;
// The network input (17 x hp x wp) and the downsampled guide (hn x wn).
@group(0) @binding(7) var<storage, read_write> xin: array<f32>;
@group(0) @binding(8) var<storage, read_write> gl: array<f32>;
// The network output (6 x hp x wp) and the refined frame (interleaved RGB).
@group(0) @binding(9) var<storage, read> yout: array<f32>;
@group(0) @binding(10) var<storage, read_write> outp: array<f32>;

fn crgb(i: u32) -> vec3<f32> {
    return vec3<f32>(comp[i * 3u], comp[i * 3u + 1u], comp[i * 3u + 2u]);
}

fn clum(x: i32, y: i32) -> f32 {
    let xc = u32(clamp(x, 0, i32(p.w) - 1));
    let yc = u32(clamp(y, 0, i32(p.h) - 1));
    return luma3(crgb(yc * p.w + xc));
}

// Bilinear taps of a backward warp to (x, y), borders replicated: indices and (fx, fy).
struct Taps { i: vec4<u32>, f: vec2<f32> }

fn taps(x: f32, y: f32) -> Taps {
    let sx = clamp(x, 0.0, f32(p.w - 1u));
    let sy = clamp(y, 0.0, f32(p.h - 1u));
    let x0 = u32(floor(sx));
    let y0 = u32(floor(sy));
    let x1 = min(x0 + 1u, p.w - 1u);
    let y1 = min(y0 + 1u, p.h - 1u);
    return Taps(
        vec4<u32>(y0 * p.w + x0, y0 * p.w + x1, y1 * p.w + x0, y1 * p.w + x1),
        vec2<f32>(sx - f32(x0), sy - f32(y0)),
    );
}

fn bil(v: vec4<f32>, f: vec2<f32>) -> f32 {
    return (1.0 - f.y) * ((1.0 - f.x) * v.x + f.x * v.y) + f.y * ((1.0 - f.x) * v.z + f.x * v.w);
}

fn conf(e: f32) -> f32 {
    return exp(-max(e, 0.0) / 2.0);
}

fn vmag(k: u32) -> f32 {
    let f = pflow[k];
    return sqrt(f.x * f.x + f.y * f.y);
}

@compute @workgroup_size(16, 16)
fn features(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let n = p.w * p.h;
    let i = g.y * p.w + g.x;
    let fl = pflow[i];
    let f0 = vec2<f32>(fl.x * p.a0 + fl.z * p.b0, fl.y * p.a0 + fl.w * p.b0);
    let f1 = vec2<f32>(fl.x * p.a1 + fl.z * p.b1, fl.y * p.a1 + fl.w * p.b1);
    let xf = f32(g.x);
    let yf = f32(g.y);
    let w0 = sample_rgb(0u, p.w, p.h, xf + f0.x, yf + f0.y, 1u, -0.5);
    let w1 = sample_rgb(3u * n, p.w, p.h, xf + f1.x, yf + f1.y, 1u, -0.5);
    let t0 = taps(xf + f0.x, yf + f0.y);
    let t1 = taps(xf + f1.x, yf + f1.y);
    let m00 = pmask[t0.i.x];
    let m01 = pmask[t0.i.y];
    let m02 = pmask[t0.i.z];
    let m03 = pmask[t0.i.w];
    let m10 = pmask[t1.i.x];
    let m11 = pmask[t1.i.y];
    let m12 = pmask[t1.i.z];
    let m13 = pmask[t1.i.w];
    let occ0 = bil(vec4<f32>(conf(m00.x), conf(m01.x), conf(m02.x), conf(m03.x)), t0.f);
    let occ1 = bil(vec4<f32>(conf(m10.y), conf(m11.y), conf(m12.y), conf(m13.y)), t1.f);
    let me0 = bil(vec4<f32>(m00.z, m01.z, m02.z, m03.z), t0.f);
    let me1 = bil(vec4<f32>(m10.w, m11.w, m12.w, m13.w), t1.f);
    let vm = bil(vec4<f32>(vmag(t0.i.x), vmag(t0.i.y), vmag(t0.i.z), vmag(t0.i.w)), t0.f);
    let hm = 1.0 / (1.0 + exp(-p.k * (vm - p.tau)));
    let x = i32(g.x);
    let y = i32(g.y);
    let gx = clum(x + 1, y - 1) + 2.0 * clum(x + 1, y) + clum(x + 1, y + 1)
        - clum(x - 1, y - 1) - 2.0 * clum(x - 1, y) - clum(x - 1, y + 1);
    let gy = clum(x - 1, y + 1) + 2.0 * clum(x, y + 1) + clum(x + 1, y + 1)
        - clum(x - 1, y - 1) - 2.0 * clum(x, y - 1) - clum(x + 1, y - 1);
    let edge = min(sqrt(gx * gx + gy * gy) * 0.25, 1.0);
    let d = abs(w0 - w1);
    let diff = (d.x + d.y + d.z) / 3.0;
    let k = i * 3u;
    wc[k] = w0.x;
    wc[k + 1u] = w0.y;
    wc[k + 2u] = w0.z;
    wc[3u * n + k] = w1.x;
    wc[3u * n + k + 1u] = w1.y;
    wc[3u * n + k + 2u] = w1.z;
    aux[i] = diff;
    aux[n + i] = occ0;
    aux[2u * n + i] = occ1;
    aux[3u * n + i] = me0;
    aux[4u * n + i] = me1;
    aux[5u * n + i] = hm;
    aux[6u * n + i] = edge;
    aux[7u * n + i] = vm;
}

// Channel c (0 .. 15) of full-resolution pixel i: C, W0, W1, then the aux planes 0 .. 6.
fn feat(c: u32, i: u32) -> f32 {
    let n = p.w * p.h;
    if c < 3u {
        return comp[i * 3u + c];
    }
    if c < 9u {
        let q = c - 3u;
        return wc[(q / 3u) * 3u * n + i * 3u + q % 3u];
    }
    return aux[(c - 9u) * n + i];
}

@compute @workgroup_size(16, 16)
fn downsample(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.wp || g.y >= p.hp {
        return;
    }
    let sx = min(g.x, p.wn - 1u);
    let sy = min(g.y, p.hn - 1u);
    let plane = p.hp * p.wp;
    let o = g.y * p.wp + g.x;
    let y0 = 2u * sy;
    let y1 = min(y0 + 2u, p.h);
    let x0 = 2u * sx;
    let x1 = min(x0 + 2u, p.w);
    let cnt = f32((y1 - y0) * (x1 - x0));
    for (var c = 0u; c < 16u; c++) {
        var s = 0.0;
        for (var yy = y0; yy < y1; yy++) {
            for (var xx = x0; xx < x1; xx++) {
                s = s + feat(c, yy * p.w + xx);
            }
        }
        xin[c * plane + o] = s / cnt;
    }
    xin[16u * plane + o] = p.t;
    if g.x < p.wn && g.y < p.hn {
        var s = 0.0;
        for (var yy = y0; yy < y1; yy++) {
            for (var xx = x0; xx < x1; xx++) {
                s = s + luma3(crgb(yy * p.w + xx));
            }
        }
        gl[g.y * p.wn + g.x] = s / cnt;
    }
}

// Low-resolution taps of a 2x upsampling (features.rs up_taps): (lo, hi, weight of hi).
fn up_taps(i: u32, n: u32) -> vec3<f32> {
    let q = max((f32(i) + 0.5) / 2.0 - 0.5, 0.0);
    let lo = min(u32(floor(q)), n - 1u);
    let hi = min(lo + 1u, n - 1u);
    return vec3<f32>(f32(lo), f32(hi), q - f32(lo));
}

@compute @workgroup_size(16, 16)
fn compose(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let n = p.w * p.h;
    let i = g.y * p.w + g.x;
    let ty = up_taps(g.y, p.hn);
    let tx = up_taps(g.x, p.wn);
    let ys = vec4<u32>(u32(ty.x), u32(ty.x), u32(ty.y), u32(ty.y));
    let xs = vec4<u32>(u32(tx.x), u32(tx.y), u32(tx.x), u32(tx.y));
    let fy = ty.z;
    let fx = tx.z;
    let s = vec4<f32>((1.0 - fy) * (1.0 - fx), (1.0 - fy) * fx, fy * (1.0 - fx), fy * fx);
    let gv = luma3(crgb(i));
    var ws = vec4<f32>(0.0);
    var sum = 0.0;
    for (var j = 0u; j < 4u; j++) {
        let d = gv - gl[ys[j] * p.wn + xs[j]];
        ws[j] = s[j] * exp(-d * d * p.inv);
        sum = sum + ws[j];
    }
    if sum < 1e-12 {
        ws = s;
        sum = 1.0;
    }
    let plane = p.hp * p.wp;
    var up: array<f32, 6>;
    for (var c = 0u; c < 6u; c++) {
        var v = 0.0;
        for (var j = 0u; j < 4u; j++) {
            v = v + ws[j] * yout[c * plane + ys[j] * p.wp + xs[j]];
        }
        up[c] = v / sum;
    }
    let k = i * 3u;
    for (var c = 0u; c < 3u; c++) {
        let v = up[3u + c] + up[0] * comp[k + c] + up[1] * wc[k + c] + up[2] * wc[3u * n + k + c];
        outp[k + c] = clamp(v, 0.0, 1.0);
    }
}
