// The output pass of synthesize (src/synth/mod.rs): weighted candidates, the flow-failure
// blend, temporal rigidity (rigid_value), then the stream's hold rule (TemporalState::apply)
// against the previous emitted frame, which this pass replaces. mode 0 = composite, 1 = copy
// I0, 2 = copy I1 (synthesize's keyframe cases).

struct P {
    w: u32, h: u32, mode: u32, has_rigid: u32,
    t: f32, fail: f32, hold: f32, has_prev: u32,
    release: f32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read> keys: array<f32>;
@group(0) @binding(2) var<storage, read> paux: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> cand: array<f32>;
@group(0) @binding(4) var<storage, read> wt: array<f32>;
@group(0) @binding(5) var<storage, read_write> prev: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;
// Per pixel of this t: (|V| at x, stroke-target bias); rigidity is released by the motion
// passing x at t, as in the CPU output pass.
@group(0) @binding(7) var<storage, read> tmisc: array<vec2<f32>>;

@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let n = p.w * p.h;
    let i = g.y * p.w + g.x;
    let k = i * 3u;
    var v = vec3<f32>(0.0);
    let p0 = vec3<f32>(keys[k], keys[k + 1u], keys[k + 2u]);
    let p1 = vec3<f32>(keys[3u * n + k], keys[3u * n + k + 1u], keys[3u * n + k + 2u]);
    if p.mode == 1u {
        v = p0;
    } else if p.mode == 2u {
        v = p1;
    } else {
        let w0 = wt[i];
        let c0 = vec3<f32>(cand[k], cand[k + 1u], cand[k + 2u]);
        let c1 = vec3<f32>(cand[3u * n + k], cand[3u * n + k + 1u], cand[3u * n + k + 2u]);
        v = w0 * c0 + (1.0 - w0) * c1;
        if p.fail > 0.0 {
            let b = (1.0 - p.t) * p0 + p.t * p1;
            v = (1.0 - p.fail) * v + p.fail * b;
        }
        if p.has_rigid != 0u {
            let r = paux[i].z * clamp(1.0 - tmisc[i].x * p.release, 0.0, 1.0);
            if r > 0.0 {
                let near = (1.0 - p.t) * p0 + p.t * p1;
                let gg = min(2.0 * r, 1.0);
                if gg >= 1.0 {
                    v = near;
                } else {
                    v = (1.0 - gg) * v + gg * near;
                }
            }
        }
    }
    if p.has_prev != 0u && paux[i].z > 0.5 {
        let q = vec3<f32>(prev[k], prev[k + 1u], prev[k + 2u]);
        for (var c = 0; c < 3; c++) {
            if abs(v[c] - q[c]) < p.hold {
                v[c] = q[c];
            }
        }
    }
    prev[k] = v.x;
    prev[k + 1u] = v.y;
    prev[k + 2u] = v.z;
    out[k] = v.x;
    out[k + 1u] = v.y;
    out[k + 2u] = v.z;
}
