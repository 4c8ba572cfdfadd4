// Local histogram matching in YCbCr, paper eq. 25 (src/post/histmatch.rs):
// `count` builds each tile's per-channel histogram (one workgroup per tile), `map` turns the
// frame's and the keyframes' histograms of a tile and channel into the displacement LUT at the
// bin centres (one thread per tile and channel), `apply` maps every pixel through its four
// surrounding tiles' LUTs, blended bilinearly between tile centres.

const MAXB: u32 = 1024u;

struct P {
    w: u32, h: u32, bins: u32, nx: u32,
    ny: u32, bw: u32, bh: u32, base: u32,
    t: f32, strength: f32, ntiles: u32, pad: u32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> img: array<f32>;
// Tile origins: x origins then y origins.
@group(0) @binding(2) var<storage, read> origins: array<u32>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;

var<workgroup> hist: array<atomic<u32>, 3072>;

fn ycbcr(q: vec3<f32>) -> vec3<f32> {
    let y = 0.299 * q.x + 0.587 * q.y + 0.114 * q.z;
    return vec3<f32>(y, 0.5 + (q.z - y) * 0.564, 0.5 + (q.x - y) * 0.713);
}

fn bin_of(v: f32) -> u32 {
    return min(u32(clamp(v, 0.0, 1.0) * f32(p.bins)), p.bins - 1u);
}

@compute @workgroup_size(256)
fn count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let tile = wg.x + wg.y * 65535u;
    let nb = 3u * p.bins;
    for (var k = li; k < nb; k += 256u) {
        atomicStore(&hist[k], 0u);
    }
    workgroupBarrier();
    if tile < p.ntiles {
        let x0 = origins[tile % p.nx];
        let y0 = origins[p.nx + tile / p.nx];
        let npx = p.bw * p.bh;
        for (var j = li; j < npx; j += 256u) {
            let x = x0 + j % p.bw;
            let y = y0 + j / p.bw;
            let o = p.base + (y * p.w + x) * 3u;
            let c = ycbcr(vec3<f32>(img[o], img[o + 1u], img[o + 2u]));
            atomicAdd(&hist[bin_of(c.x)], 1u);
            atomicAdd(&hist[p.bins + bin_of(c.y)], 1u);
            atomicAdd(&hist[2u * p.bins + bin_of(c.z)], 1u);
        }
    }
    workgroupBarrier();
    if tile < p.ntiles {
        for (var k = li; k < nb; k += 256u) {
            counts[tile * nb + k] = atomicLoad(&hist[k]);
        }
    }
}

// The keyframes' histogram mixed by (1 - t, t), as f32 bits in `counts`: one thread per tile
// and channel adds (1 - t) for I0's pixel then t for I1's, pixel by pixel in row order, the
// same float additions in the same order as histmatch.rs (the mapping is discontinuous where
// CDFs tie, so the sums must agree exactly, not just closely). I0 at float 0, I1 at p.base.
@compute @workgroup_size(64)
fn refcount(@builtin(global_invocation_id) g: vec3<u32>) {
    let id = g.x;
    if id >= p.ntiles * 3u {
        return;
    }
    let tile = id / 3u;
    let c = id % 3u;
    let off = id * p.bins;
    for (var k = 0u; k < p.bins; k++) {
        counts[off + k] = bitcast<u32>(0.0);
    }
    let x0 = origins[tile % p.nx];
    let y0 = origins[p.nx + tile / p.nx];
    for (var y = y0; y < y0 + p.bh; y++) {
        for (var x = x0; x < x0 + p.bw; x++) {
            let o = (y * p.w + x) * 3u;
            let v0 = ycbcr(vec3<f32>(img[o], img[o + 1u], img[o + 2u]))[c];
            let q = p.base + o;
            let v1 = ycbcr(vec3<f32>(img[q], img[q + 1u], img[q + 2u]))[c];
            let b0 = off + bin_of(v0);
            counts[b0] = bitcast<u32>(bitcast<f32>(counts[b0]) + (1.0 - p.t));
            let b1 = off + bin_of(v1);
            counts[b1] = bitcast<u32>(bitcast<f32>(counts[b1]) + p.t);
        }
    }
}
