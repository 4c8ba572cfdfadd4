// Separable box mean of radius r, windows clipped at the borders (composite.rs box_smooth):
// `horizontal` from src into dst, then `vertical` from dst back into src.

struct P { w: u32, h: u32, r: u32, pad: u32 }
@group(0) @binding(0) var<uniform> p: P;
@group(0) @binding(1) var<storage, read_write> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(16, 16)
fn horizontal(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let x0 = u32(max(i32(g.x) - i32(p.r), 0));
    let x1 = min(g.x + p.r, p.w - 1u);
    var s = 0.0;
    for (var x = x0; x <= x1; x++) {
        s = s + src[g.y * p.w + x];
    }
    dst[g.y * p.w + g.x] = s / f32(x1 - x0 + 1u);
}

@compute @workgroup_size(16, 16)
fn vertical(@builtin(global_invocation_id) g: vec3<u32>) {
    if g.x >= p.w || g.y >= p.h {
        return;
    }
    let y0 = u32(max(i32(g.y) - i32(p.r), 0));
    let y1 = min(g.y + p.r, p.h - 1u);
    var s = 0.0;
    for (var y = y0; y <= y1; y++) {
        s = s + dst[y * p.w + g.x];
    }
    src[g.y * p.w + g.x] = s * (1.0 / f32(y1 - y0 + 1u));
}
