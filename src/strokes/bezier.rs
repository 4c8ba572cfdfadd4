//! Piecewise least-squares cubic Bezier fitting of point chains (eq. 4) and rasterization of
//! Bezier contours back into a skeleton edge map.
//!
//! The fit follows P. J. Schneider's method ("An algorithm for automatically fitting digitized
//! curves", Graphics Gems, 1990): chord-length parameterization, least-squares control points
//! P1, P2 along fixed end tangents with P0, P3 at the chain ends, Newton-Raphson
//! reparameterization while the error is close to the tolerance, and splitting at the worst
//! point (with a shared centre tangent, so the chain stays G1 continuous) until the maximum
//! point-to-curve distance is below the tolerance. The chain is split with an explicit work
//! stack, never by deep recursion.
//!
//! [`rasterize_contours`] samples every segment at <= 0.5 px steps and joins the samples with
//! 8-connected lines: that is how the synthesis stage turns interpolated control points (eq. 12)
//! into the skeleton edge map E_target of eq. 13.

use ndarray::Array2;

use super::{Contour, CubicBezier};

type P = [f32; 2];

#[inline]
fn sub(a: P, b: P) -> P {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
fn add(a: P, b: P) -> P {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
fn scale(a: P, s: f32) -> P {
    [a[0] * s, a[1] * s]
}
#[inline]
fn dot(a: P, b: P) -> f32 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
fn norm(a: P) -> f32 {
    dot(a, a).sqrt()
}
fn normalize_or(a: P, fallback: P) -> P {
    let l = norm(a);
    if l > 1e-12 && l.is_finite() {
        scale(a, 1.0 / l)
    } else {
        fallback
    }
}

impl CubicBezier {
    /// The point B(t) of eq. 4.
    pub fn eval(&self, t: f32) -> [f32; 2] {
        let s = 1.0 - t;
        let (b0, b1, b2, b3) = (s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t);
        let p = &self.p;
        [
            b0 * p[0][0] + b1 * p[1][0] + b2 * p[2][0] + b3 * p[3][0],
            b0 * p[0][1] + b1 * p[1][1] + b2 * p[2][1] + b3 * p[3][1],
        ]
    }

    /// First derivative B'(t).
    pub fn derivative(&self, t: f32) -> [f32; 2] {
        let s = 1.0 - t;
        let p = &self.p;
        let d = |k: usize| {
            3.0 * (s * s * (p[1][k] - p[0][k])
                + 2.0 * s * t * (p[2][k] - p[1][k])
                + t * t * (p[3][k] - p[2][k]))
        };
        [d(0), d(1)]
    }

    /// Second derivative B''(t).
    pub fn second_derivative(&self, t: f32) -> [f32; 2] {
        let s = 1.0 - t;
        let p = &self.p;
        let d = |k: usize| {
            6.0 * (s * (p[2][k] - 2.0 * p[1][k] + p[0][k])
                + t * (p[3][k] - 2.0 * p[2][k] + p[1][k]))
        };
        [d(0), d(1)]
    }

    /// Length of the control polygon (an upper bound of the arc length).
    pub fn control_length(&self) -> f32 {
        norm(sub(self.p[1], self.p[0]))
            + norm(sub(self.p[2], self.p[1]))
            + norm(sub(self.p[3], self.p[2]))
    }
}

/// Fit statistics of one chain.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FitStats {
    /// Number of points fitted.
    pub points: usize,
    /// Sum over points of the distance to the fitted curve at the point's parameter.
    pub error_sum: f64,
    /// Largest such distance.
    pub error_max: f32,
}

/// Fits a chain of points with cubic Bezier segments whose maximum point-to-curve distance is
/// below `tol` pixels (where the points allow it). A chain whose first and last points coincide is
/// treated as closed (smooth at the seam). Fewer than 2 distinct points give no segment.
pub fn fit_bezier(points: &[[f32; 2]], tol: f32) -> Vec<CubicBezier> {
    fit_bezier_stats(points, tol).0
}

/// [`fit_bezier`] plus its error statistics.
pub fn fit_bezier_stats(points: &[[f32; 2]], tol: f32) -> (Vec<CubicBezier>, FitStats) {
    // Drop consecutive duplicates and non-finite points: they break the parameterization.
    let mut d: Vec<P> = Vec::with_capacity(points.len());
    for &p in points {
        if !(p[0].is_finite() && p[1].is_finite()) {
            continue;
        }
        if d.last().is_none_or(|&q| q != p) {
            d.push(p);
        }
    }
    let mut stats = FitStats::default();
    if d.len() < 2 {
        return (Vec::new(), stats);
    }
    let tol = if tol > 0.0 && tol.is_finite() {
        tol
    } else {
        1.0
    };
    let n = d.len();
    let closed = n >= 4 && d[0] == d[n - 1];
    let reach = 3.min(n - 1);
    let chord = normalize_or(sub(d[n - 1], d[0]), [1.0, 0.0]);
    let (t1, t2) = if closed {
        let t = normalize_or(sub(d[reach], d[n - 1 - reach]), chord);
        (t, scale(t, -1.0))
    } else {
        (
            normalize_or(sub(d[reach], d[0]), chord),
            normalize_or(sub(d[n - 1 - reach], d[n - 1]), scale(chord, -1.0)),
        )
    };
    let mut out = Vec::new();
    // Work stack of (first, last, tangent at first, tangent at last); left parts on top.
    let mut work = vec![(0usize, n - 1, t1, t2)];
    let mut u = Vec::new();
    while let Some((first, last, ta, tb)) = work.pop() {
        let pts = &d[first..=last];
        match fit_one(pts, ta, tb, tol, &mut u) {
            Ok((bez, err)) => {
                out.push(bez);
                // Point errors of this segment (the first point is shared with the previous one).
                let skip = if first == 0 { 0 } else { 1 };
                for (i, &p) in pts.iter().enumerate().skip(skip) {
                    let e = norm(sub(bez.eval(u[i]), p));
                    stats.error_sum += e as f64;
                    stats.error_max = stats.error_max.max(e);
                }
                stats.points += pts.len() - skip;
                let _ = err;
            }
            Err(split) => {
                let s = first + split;
                let r = 3.min(s - first).min(last - s).max(1);
                let tc = normalize_or(
                    sub(d[s - r], d[s + r]),
                    normalize_or(sub(d[s - 1], d[s + 1]), chord),
                );
                work.push((s, last, scale(tc, -1.0), tb));
                work.push((first, s, ta, tc));
            }
        }
    }
    (out, stats)
}

/// Most Newton reparameterization rounds per attempt.
const NEWTON_ROUNDS: usize = 6;

/// Fits one segment to `d` (>= 2 points). Ok((segment, max error)) when the maximum distance is
/// below `tol`; Err(split index into `d`) otherwise. `u` receives the final parameters.
fn fit_one(d: &[P], ta: P, tb: P, tol: f32, u: &mut Vec<f32>) -> Result<(CubicBezier, f32), usize> {
    let n = d.len();
    let (p0, p3) = (d[0], d[n - 1]);
    if n == 2 {
        let dist = norm(sub(p3, p0)) / 3.0;
        u.clear();
        u.extend([0.0, 1.0]);
        let bez = CubicBezier {
            p: [p0, add(p0, scale(ta, dist)), add(p3, scale(tb, dist)), p3],
        };
        return Ok((bez, 0.0));
    }
    chord_length_parameterize(d, u);
    let mut bez = generate_bezier(d, u, ta, tb);
    let (mut err, mut split) = max_error(d, &bez, u, tol);
    if err < tol {
        return Ok((bez, err));
    }
    if err < 4.0 * tol {
        for _ in 0..NEWTON_ROUNDS {
            reparameterize(d, &bez, u);
            bez = generate_bezier(d, u, ta, tb);
            let (e, s) = max_error(d, &bez, u, tol);
            let improved = e < err * 0.99;
            err = e;
            split = s;
            if err < tol {
                return Ok((bez, err));
            }
            if !improved {
                break;
            }
        }
    }
    Err(split)
}

fn chord_length_parameterize(d: &[P], u: &mut Vec<f32>) {
    u.clear();
    u.push(0.0);
    let mut acc = 0.0f32;
    for w in d.windows(2) {
        acc += norm(sub(w[1], w[0]));
        u.push(acc);
    }
    let total = acc.max(1e-12);
    u.iter_mut().for_each(|v| *v /= total);
    *u.last_mut().expect("non-empty") = 1.0;
}

/// Least-squares P1 = P0 + a1 ta, P2 = P3 + a2 tb for the parameters `u`.
fn generate_bezier(d: &[P], u: &[f32], ta: P, tb: P) -> CubicBezier {
    let n = d.len();
    let (p0, p3) = (d[0], d[n - 1]);
    let (mut c00, mut c01, mut c11, mut x0, mut x1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (&p, &t) in d.iter().zip(u) {
        let s = 1.0 - t;
        let (b0, b1, b2, b3) = (s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t);
        let a0 = scale(ta, b1);
        let a1 = scale(tb, b2);
        c00 += dot(a0, a0) as f64;
        c01 += dot(a0, a1) as f64;
        c11 += dot(a1, a1) as f64;
        let base = add(scale(p0, b0 + b1), scale(p3, b2 + b3));
        let tmp = sub(p, base);
        x0 += dot(a0, tmp) as f64;
        x1 += dot(a1, tmp) as f64;
    }
    let det = c00 * c11 - c01 * c01;
    let seg = norm(sub(p3, p0));
    // Handles longer than the polyline itself only come from folded or tiny point sets.
    let arc: f32 = d.windows(2).map(|q| norm(sub(q[1], q[0]))).sum();
    let eps = 1e-6 * seg.max(1e-6);
    let (mut a1, mut a2) = if det.abs() > 1e-12 {
        (
            ((x0 * c11 - x1 * c01) / det) as f32,
            ((c00 * x1 - c01 * x0) / det) as f32,
        )
    } else {
        (0.0, 0.0)
    };
    let sane = |a: f32| a > eps && a <= arc; // false for NaN
    if !sane(a1) || !sane(a2) {
        // Degenerate, backwards or runaway handles: Wu/Barsky heuristic, a third of the chord.
        a1 = seg / 3.0;
        a2 = seg / 3.0;
    }
    CubicBezier {
        p: [p0, add(p0, scale(ta, a1)), add(p3, scale(tb, a2)), p3],
    }
}

/// Maximum distance from the points to the curve at their parameters, and where (never an end).
/// The curve between two consecutive points is checked too (its point at the mid parameter
/// against the chord of the two points), so a loop or bulge between samples cannot pass.
fn max_error(d: &[P], bez: &CubicBezier, u: &[f32], tol: f32) -> (f32, usize) {
    let n = d.len();
    let mut best = (0.0f32, n / 2);
    for i in 1..n - 1 {
        let e = norm(sub(bez.eval(u[i]), d[i]));
        if e > best.0 {
            best = (e, i);
        }
    }
    if best.0 >= tol {
        // Fails already; the split point is the worst data point.
        return best;
    }
    for i in 0..n - 1 {
        let m = bez.eval(0.5 * (u[i] + u[i + 1]));
        let e = point_segment_distance(m, d[i], d[i + 1]);
        if e > best.0 {
            best = (e, (i + 1).clamp(1, n - 2));
        }
    }
    best
}

/// Distance from `p` to the segment `a`-`b`.
fn point_segment_distance(p: P, a: P, b: P) -> f32 {
    let ab = sub(b, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 {
        (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    norm(sub(p, add(a, scale(ab, t))))
}

/// One Newton-Raphson step per point on f(u) = (B(u) - p) . B'(u).
fn reparameterize(d: &[P], bez: &CubicBezier, u: &mut [f32]) {
    let n = d.len();
    for i in 1..n - 1 {
        let t = u[i];
        let q = sub(bez.eval(t), d[i]);
        let q1 = bez.derivative(t);
        let q2 = bez.second_derivative(t);
        let num = dot(q, q1);
        let den = dot(q1, q1) + dot(q, q2);
        if den.abs() > 1e-12 {
            let nt = t - num / den;
            if nt.is_finite() {
                u[i] = nt.clamp(0.0, 1.0);
            }
        }
    }
    // Keep the parameters ordered so the split point stays meaningful.
    for i in 1..n {
        if u[i] < u[i - 1] {
            u[i] = u[i - 1];
        }
    }
}

/// Rasterizes Bezier contours into a (h, w) skeleton map (1 = on a curve): every segment is
/// sampled at steps of at most 0.5 px and consecutive samples are joined by 8-connected lines.
/// Parts outside the image and non-finite control points are skipped.
pub fn rasterize_contours(contours: &[Contour], w: usize, h: usize) -> Array2<u8> {
    let mut out = Array2::<u8>::zeros((h, w));
    if w == 0 || h == 0 {
        return out;
    }
    let buf = out.as_slice_mut().expect("standard layout");
    // No segment is sampled more finely than the image can show (bounds absurd control points).
    let max_len = 4.0 * (w + h) as f32;
    for c in contours {
        for seg in &c.segments {
            if seg.p.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
                continue;
            }
            let len = seg.control_length().min(max_len);
            let steps = ((len / 0.5).ceil() as usize).max(1);
            let mut prev = round_px(seg.eval(0.0));
            plot(buf, w, h, prev);
            for k in 1..=steps {
                let cur = round_px(seg.eval(k as f32 / steps as f32));
                line(buf, w, h, prev, cur);
                prev = cur;
            }
        }
    }
    out
}

fn round_px(p: P) -> (i64, i64) {
    // Clamp far outside values so the line walk stays bounded.
    let c = |v: f32| v.round().clamp(-1.0e6, 1.0e6) as i64;
    (c(p[0]), c(p[1]))
}

#[inline]
fn plot(buf: &mut [u8], w: usize, h: usize, (x, y): (i64, i64)) {
    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
        buf[y as usize * w + x as usize] = 1;
    }
}

/// Bresenham line between two pixel positions (inclusive), 8-connected.
fn line(buf: &mut [u8], w: usize, h: usize, a: (i64, i64), b: (i64, i64)) {
    let (mut x, mut y) = a;
    let (dx, dy) = ((b.0 - x).abs(), -(b.1 - y).abs());
    let (sx, sy) = (if x < b.0 { 1 } else { -1 }, if y < b.1 { 1 } else { -1 });
    let mut err = dx + dy;
    loop {
        plot(buf, w, h, (x, y));
        if (x, y) == b {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}
