//! Flow visualization with the Middlebury colour wheel (Baker et al., "A Database and
//! Evaluation Methodology for Optical Flow", 2011): hue encodes direction, saturation the
//! magnitude relative to the largest finite magnitude in the field (white = no motion).

use super::field::FlowField;

/// Number of hues between the primary/secondary colours of the wheel (R-Y, Y-G, G-C, C-B, B-M,
/// M-R), as in the Middlebury code's description.
const SEGMENTS: [usize; 6] = [15, 6, 4, 11, 13, 6];

fn wheel() -> Vec<[f32; 3]> {
    let mut w = Vec::with_capacity(SEGMENTS.iter().sum());
    // Each segment ramps one channel between the two anchor colours.
    let anchors: [[f32; 3]; 7] = [
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 1.0, 1.0],
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
    ];
    for (s, &n) in SEGMENTS.iter().enumerate() {
        for i in 0..n {
            let t = i as f32 / n as f32;
            let (a, b) = (anchors[s], anchors[s + 1]);
            w.push([
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                a[2] + t * (b[2] - a[2]),
            ]);
        }
    }
    w
}

/// Colours a flow field; pixels with non-finite flow are black.
pub fn flow_to_color(flow: &FlowField) -> image::RgbImage {
    let (w, h) = (flow.width(), flow.height());
    let mut img = image::RgbImage::new(w as u32, h as u32);
    let mut maxr = 0.0f32;
    for (u, v) in flow.u.iter().zip(flow.v.iter()) {
        let r = (u * u + v * v).sqrt();
        if r.is_finite() {
            maxr = maxr.max(r);
        }
    }
    let maxr = maxr.max(1e-6);
    let cw = wheel();
    let n = cw.len();
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (flow.u[[y, x]], flow.v[[y, x]]);
            if !(u.is_finite() && v.is_finite()) {
                img.put_pixel(x as u32, y as u32, image::Rgb([0, 0, 0]));
                continue;
            }
            let (u, v) = (u / maxr, v / maxr);
            let rad = (u * u + v * v).sqrt();
            let a = (-v).atan2(-u) / std::f32::consts::PI;
            let fk = (a + 1.0) / 2.0 * (n - 1) as f32;
            let k0 = (fk.floor() as usize).min(n - 1);
            let k1 = (k0 + 1) % n;
            let f = fk - k0 as f32;
            let mut px = [0u8; 3];
            for c in 0..3 {
                let col = (1.0 - f) * cw[k0][c] + f * cw[k1][c];
                let col = if rad <= 1.0 {
                    1.0 - rad * (1.0 - col)
                } else {
                    col * 0.75
                };
                px[c] = (255.0 * col).round().clamp(0.0, 255.0) as u8;
            }
            img.put_pixel(x as u32, y as u32, image::Rgb(px));
        }
    }
    img
}
