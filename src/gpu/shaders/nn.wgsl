// Layers of the refinement network on CHW f32 tensors (batch 1), one thread per output value:
// grouped convolution (depthwise: groups = channels; pointwise: 1x1), transposed convolution,
// nearest upsampling by integer factors, and elementwise activations. `act` fuses an
// activation into conv / convt: 0 none, 1 LeakyReLU(alpha), 2 ReLU, 3 sigmoid, 4 tanh,
// 5 multiplication by alpha; softmax normalizes the channels of each pixel.

struct P {
    ic: u32, ih: u32, iw: u32, oc: u32,
    oh: u32, ow: u32, kh: u32, kw: u32,
    sh: u32, sw: u32, ph: u32, pw: u32,
    groups: u32, act: u32, alpha: f32, has_bias: u32,
    dh: u32, dw: u32, n: u32, pad: u32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> wgt: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

fn activate(v: f32) -> f32 {
    if p.act == 1u {
        return select(v * p.alpha, v, v >= 0.0);
    }
    if p.act == 2u {
        return max(v, 0.0);
    }
    if p.act == 3u {
        return 1.0 / (1.0 + exp(-v));
    }
    if p.act == 4u {
        // tanh without overflow: sign(v) (1 - e^{-2|v|}) / (1 + e^{-2|v|}).
        let e = exp(-2.0 * abs(v));
        return sign(v) * (1.0 - e) / (1.0 + e);
    }
    if p.act == 5u {
        return v * p.alpha;
    }
    return v;
}

// Linear index of the thread (dispatched as (ceil(ow/16), ceil(oh/16), oc)).
@compute @workgroup_size(16, 16)
fn conv(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.ow || g.y >= p.oh || g.z >= p.oc {
        return;
    }
    let o = g.z;
    let icg = p.ic / p.groups;
    let ocg = p.oc / p.groups;
    let grp = o / ocg;
    var s = 0.0;
    if p.has_bias != 0u {
        s = bias[o];
    }
    for (var c = 0u; c < icg; c++) {
        let ci = grp * icg + c;
        for (var ky = 0u; ky < p.kh; ky++) {
            let iy = i32(g.y * p.sh + ky * p.dh) - i32(p.ph);
            if iy < 0 || iy >= i32(p.ih) {
                continue;
            }
            for (var kx = 0u; kx < p.kw; kx++) {
                let ix = i32(g.x * p.sw + kx * p.dw) - i32(p.pw);
                if ix < 0 || ix >= i32(p.iw) {
                    continue;
                }
                let wv = wgt[((o * icg + c) * p.kh + ky) * p.kw + kx];
                s = s + wv * x[(ci * p.ih + u32(iy)) * p.iw + u32(ix)];
            }
        }
    }
    y[(o * p.oh + g.y) * p.ow + g.x] = activate(s);
}

// ConvTranspose (weights ic x oc/groups x kh x kw): out(oy) gathers the inputs iy with
// oy = iy * s - pad + ky.
@compute @workgroup_size(16, 16)
fn convt(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.ow || g.y >= p.oh || g.z >= p.oc {
        return;
    }
    let o = g.z;
    let icg = p.ic / p.groups;
    let ocg = p.oc / p.groups;
    let grp = o / ocg;
    let og = o % ocg;
    var s = 0.0;
    if p.has_bias != 0u {
        s = bias[o];
    }
    for (var c = 0u; c < icg; c++) {
        let ci = grp * icg + c;
        for (var ky = 0u; ky < p.kh; ky++) {
            let ny = i32(g.y + p.ph) - i32(ky * p.dh);
            if ny < 0 || ny % i32(p.sh) != 0 {
                continue;
            }
            let iy = ny / i32(p.sh);
            if iy >= i32(p.ih) {
                continue;
            }
            for (var kx = 0u; kx < p.kw; kx++) {
                let nx = i32(g.x + p.pw) - i32(kx * p.dw);
                if nx < 0 || nx % i32(p.sw) != 0 {
                    continue;
                }
                let ix = nx / i32(p.sw);
                if ix >= i32(p.iw) {
                    continue;
                }
                let wv = wgt[((ci * ocg + og) * p.kh + ky) * p.kw + kx];
                s = s + wv * x[(ci * p.ih + u32(iy)) * p.iw + u32(ix)];
            }
        }
    }
    y[(o * p.oh + g.y) * p.ow + g.x] = activate(s);
}

// Nearest upsampling by integer factors (sh, sw): y(c, oy, ox) = x(c, oy / sh, ox / sw).
@compute @workgroup_size(16, 16)
fn upsample(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.ow || g.y >= p.oh || g.z >= p.oc {
        return;
    }
    y[(g.z * p.oh + g.y) * p.ow + g.x] = x[(g.z * p.ih + g.y / p.sh) * p.iw + g.x / p.sw];
}

// Elementwise activation over n values (dispatched 1-D as (ceil(n / 256), 1, 1) of 16x16).
@compute @workgroup_size(16, 16)
fn act(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = (g.y * nw.x * 16u) + g.x;
    if i >= p.n {
        return;
    }
    y[i] = activate(x[i]);
}

// Elementwise sum y = x + wgt over n values.
@compute @workgroup_size(16, 16)
fn add(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = (g.y * nw.x * 16u) + g.x;
    if i >= p.n {
        return;
    }
    y[i] = x[i] + wgt[i];
}

// Softmax over the ic = p.ic channels of each of the n = p.n pixels (CHW), max subtracted.
@compute @workgroup_size(16, 16)
fn softmax(@builtin(global_invocation_id) g: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = (g.y * nw.x * 16u) + g.x;
    if i >= p.n {
        return;
    }
    var m = x[i];
    for (var c = 1u; c < p.ic; c++) {
        m = max(m, x[c * p.n + i]);
    }
    var s = 0.0;
    for (var c = 0u; c < p.ic; c++) {
        s = s + exp(x[c * p.n + i] - m);
    }
    for (var c = 0u; c < p.ic; c++) {
        y[c * p.n + i] = exp(x[c * p.n + i] - m) / s;
    }
}
