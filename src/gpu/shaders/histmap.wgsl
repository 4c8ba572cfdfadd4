// See hist.wgsl: the LUT of one tile and channel (histmatch.rs `mapping`), with the CDFs walked
// by running sums instead of stored arrays.

struct P {
    w: u32, h: u32, bins: u32, nx: u32,
    ny: u32, bw: u32, bh: u32, base: u32,
    t: f32, strength: f32, ntiles: u32, pad: u32,
}
@group(0) @binding(0) var<uniform> p: P;
// Counts of the frame (u32) and the keyframes' mixed histogram (f32 bits), tile-major, then
// channel, then bin.
@group(0) @binding(1) var<storage, read> cgen: array<u32>;
@group(0) @binding(2) var<storage, read> cref: array<u32>;
@group(0) @binding(4) var<storage, read_write> lut: array<f32>;

var<private> off: u32;

fn hg(k: u32) -> f32 {
    return f32(cgen[off + k]);
}
fn hr(k: u32) -> f32 {
    return bitcast<f32>(cref[off + k]);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    let id = g.x;
    if id >= p.ntiles * 3u {
        return;
    }
    off = id * p.bins;
    let bins = p.bins;
    var totg = 0.0;
    var totr = 0.0;
    for (var k = 0u; k < bins; k++) {
        totg = totg + hg(k);
        totr = totr + hr(k);
    }
    totg = max(totg, 1e-12);
    totr = max(totr, 1e-12);
    // Cursor over fg for the bin loop: fgk = F_gen(k), fgk1 = F_gen(k + 1).
    var sg = 0.0;
    var fgk = 0.0;
    // Cursor of the inverse over F_ref: frj = F_ref(jr), frj1 = F_ref(jr + 1), sr its raw sum.
    var jr = 0u;
    var sr = hr(0u) / totr;
    var frj = 0.0;
    var frj1 = min(sr, 1.0);
    // The same over F_gen.
    var jg = 0u;
    var sgi = hg(0u) / totg;
    var fgj = 0.0;
    var fgj1 = min(sgi, 1.0);
    for (var k = 0u; k < bins; k++) {
        sg = sg + hg(k) / totg;
        let fgk1 = min(sg, 1.0);
        let q = 0.5 * (fgk + fgk1);
        fgk = fgk1;
        while jr + 1u < bins && frj1 < q {
            jr = jr + 1u;
            frj = frj1;
            sr = sr + hr(jr) / totr;
            frj1 = min(sr, 1.0);
        }
        var fr = 0.5;
        if frj1 > frj {
            fr = clamp((q - frj) / (frj1 - frj), 0.0, 1.0);
        }
        while jg + 1u < bins && fgj1 < q {
            jg = jg + 1u;
            fgj = fgj1;
            sgi = sgi + hg(jg) / totg;
            fgj1 = min(sgi, 1.0);
        }
        var fq = 0.5;
        if fgj1 > fgj {
            fq = clamp((q - fgj) / (fgj1 - fgj), 0.0, 1.0);
        }
        lut[off + k] = (f32(jr) + fr) / f32(bins) - (f32(jg) + fq) / f32(bins);
    }
}
