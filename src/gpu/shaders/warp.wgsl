// Backward warp out(y, x) = img(y + v, x + u) (src/synth/warp.rs warp).

struct P { w: u32, h: u32, kernel: u32, a: f32 }
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> img: array<f32>;
@group(0) @binding(2) var<storage, read> flow: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let i = g.y * p.w + g.x;
    let f = flow[i];
    let q = sample_rgb(0u, p.w, p.h, f32(g.x) + f.x, f32(g.y) + f.y, p.kernel, p.a);
    out[i * 3u] = q.x;
    out[i * 3u + 1u] = q.y;
    out[i * 3u + 2u] = q.z;
}
