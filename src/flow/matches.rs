//! Sparse descriptor matches across a pair, for displacements beyond the pyramid's reach
//! (issue 19): Harris corners (one per cell) on a lightly smoothed scale of each image, a
//! binary intensity-comparison descriptor (BRIEF: Calonder et al., ECCV 2010, 256 tests with
//! Gaussian-distributed offsets, compared by Hamming distance), and matches kept only when they
//! are mutual nearest neighbours and clearly better than the second best elsewhere (Lowe's ratio
//! test). The matches seed the patch search ([`super::patch::candidate_search`]) where the
//! coarse-to-fine flow leaves patches unexplained. Features are computed once per image (lazily,
//! by the direction that needs them first); each direction matches only the features of its
//! reference image near its own badly fitting patches. Everything here is sequential (it runs
//! inside one direction's task).

use crate::cpu::CpuLevel;

use super::plane::Plane;
use crate::scratch::F1;

/// Half side of the descriptor's window (pixels of the matching scale).
const HALF: usize = 12;
/// Side of the cells in which one corner (the strongest) is kept.
const CELL: usize = 6;
/// Number of tests (bits) of a descriptor, in u64 words.
const WORDS: usize = 4;
/// A corner must have at least this fraction of the image's strongest Harris response.
const REL_RESPONSE: f32 = 2e-5;
/// Largest Hamming distance (of 256) of an accepted match.
const MAX_DIST: u32 = 64;
/// Best distance at most this fraction of the second best (away from the best) for a match.
const RATIO: f32 = 0.8;

/// One match: point `(xa, ya)` of image A corresponds to `(xb, yb)` of image B (pixels of the
/// matching scale).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Match {
    pub xa: f32,
    pub ya: f32,
    pub xb: f32,
    pub yb: f32,
}

/// Corners and descriptors of one image.
pub(crate) struct Features {
    pub pts: Vec<(usize, usize)>,
    desc: Vec<[u64; WORDS]>,
}

/// Binomial [1 4 6 4 1] / 16 smoothing of one row (replicate border) into `out`.
#[inline(always)]
fn smooth_row(r: &[f32], out: &mut [f32]) {
    let w = r.len();
    let at = |x: isize| r[x.clamp(0, w as isize - 1) as usize];
    let edge = |x: usize| {
        let x = x as isize;
        (at(x - 2) + 4.0 * at(x - 1) + 6.0 * at(x) + 4.0 * at(x + 1) + at(x + 2)) / 16.0
    };
    for x in (0..2.min(w)).chain(w.saturating_sub(2).max(2)..w) {
        out[x] = edge(x);
    }
    for x in 2..w.saturating_sub(2) {
        out[x] = (r[x - 2] + 4.0 * r[x - 1] + 6.0 * r[x] + 4.0 * r[x + 1] + r[x + 2]) / 16.0;
    }
}

/// Binomial [1 4 6 4 1] / 16 smoothing, separable, replicate border.
#[inline(always)]
fn smooth(p: &Plane) -> Plane {
    let (w, h) = (p.w, p.h);
    // Every element of both is written.
    let mut tmp = F1.take_dirty(w * h);
    for (y, t) in tmp.chunks_exact_mut(w).enumerate() {
        smooth_row(p.row(y), t);
    }
    let mut out = F1.take_dirty(w * h);
    let hm = h as isize - 1;
    for (y, o) in out.chunks_exact_mut(w).enumerate() {
        let y = y as isize;
        let at = |d: isize| (y + d).clamp(0, hm) as usize * w;
        let (k0, k1, k2, k3, k4) = (at(-2), at(-1), at(0), at(1), at(2));
        let (r0, r1, r2) = (&tmp[k0..k0 + w], &tmp[k1..k1 + w], &tmp[k2..k2 + w]);
        let (r3, r4) = (&tmp[k3..k3 + w], &tmp[k4..k4 + w]);
        for x in 0..w {
            o[x] = (r0[x] + 4.0 * r1[x] + 6.0 * r2[x] + 4.0 * r3[x] + r4[x]) / 16.0;
        }
    }
    F1.give(tmp);
    Plane { w, h, data: out }
}

/// Sums over a 5x5 window (zero outside rows/columns 2 .. n - 2 of the result).
#[inline(always)]
fn box5(a: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut t = F1.take(w * h);
    for (tr, ar) in t.chunks_exact_mut(w).zip(a.chunks_exact(w)) {
        for x in 2..w.saturating_sub(2) {
            tr[x] = ar[x - 2] + ar[x - 1] + ar[x] + ar[x + 1] + ar[x + 2];
        }
    }
    let mut o = F1.take(w * h);
    for y in 2..h.saturating_sub(2) {
        let (o_row, rows) = (&mut o[y * w..(y + 1) * w], &t[(y - 2) * w..(y + 3) * w]);
        let (r0, rest) = rows.split_at(w);
        let (r1, rest) = rest.split_at(w);
        let (r2, rest) = rest.split_at(w);
        let (r3, r4) = rest.split_at(w);
        for x in 0..w {
            o_row[x] = r0[x] + r1[x] + r2[x] + r3[x] + r4[x];
        }
    }
    F1.give(t);
    o
}

/// Harris response `det M - 0.04 tr^2 M` of the structure tensor summed over a 5x5 window
/// (central differences); 0 within 3 pixels of the border.
#[inline(always)]
fn harris(s: &Plane) -> Vec<f32> {
    let (w, h) = (s.w, s.h);
    let mut xx = F1.take(w * h);
    let mut xy = F1.take(w * h);
    let mut yy = F1.take(w * h);
    for y in 1..h.saturating_sub(1) {
        let (up, mid, dn) = (s.row(y - 1), s.row(y), s.row(y + 1));
        let o = y * w;
        for x in 1..w - 1 {
            let gx = 0.5 * (mid[x + 1] - mid[x - 1]);
            let gy = 0.5 * (dn[x] - up[x]);
            xx[o + x] = gx * gx;
            xy[o + x] = gx * gy;
            yy[o + x] = gy * gy;
        }
    }
    let (sxx, sxy, syy) = (box5(&xx, w, h), box5(&xy, w, h), box5(&yy, w, h));
    let mut r = F1.take(w * h);
    for y in 3..h.saturating_sub(3) {
        for x in 3..w.saturating_sub(3) {
            let k = y * w + x;
            let tr = sxx[k] + syy[k];
            r[k] = sxx[k] * syy[k] - sxy[k] * sxy[k] - 0.04 * tr * tr;
        }
    }
    for v in [xx, xy, yy, sxx, sxy, syy] {
        F1.give(v);
    }
    r
}

/// The tests of a descriptor: pairs of pixel offsets `(dx, dy)` from the corner.
type Pattern = [[(i8, i8); 2]; 64 * WORDS];

/// Orientation bins of the steered tests (ORB uses 30; 32 keeps the bin index a shift).
const ANGLES: usize = 32;

/// The test pattern: pairs of points in the window, Gaussian distributed around the centre
/// (sigma = window side / 5, as in BRIEF's G II), clamped to the window; a fixed sequence. Then
/// the pattern rotated to each of [`ANGLES`] orientations (rounded, clamped to the window), as
/// pixel offsets.
fn patterns() -> &'static [Pattern; ANGLES] {
    static P: std::sync::OnceLock<[Pattern; ANGLES]> = std::sync::OnceLock::new();
    P.get_or_init(|| {
        // xorshift64*: fixed seed, so the descriptor is the same in every run.
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            (state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        };
        let sigma = (2 * HALF) as f64 / 5.0;
        let lim = HALF as f64;
        let mut gauss = || {
            // Sum of four uniforms: mean 2, variance 1/3.
            let s: f64 = (0..4).map(|_| next()).sum();
            ((s - 2.0) * 3f64.sqrt() * sigma).round().clamp(-lim, lim)
        };
        let mut base = [[(0.0f64, 0.0f64); 2]; 64 * WORDS];
        for t in base.iter_mut() {
            *t = [(gauss(), gauss()), (gauss(), gauss())];
        }
        let mut out: [Pattern; ANGLES] = [[[(0, 0); 2]; 64 * WORDS]; ANGLES];
        for (k, rot) in out.iter_mut().enumerate() {
            let th = k as f64 * std::f64::consts::TAU / ANGLES as f64;
            let (sn, cs) = th.sin_cos();
            let r = |(x, y): (f64, f64)| {
                (
                    (cs * x - sn * y).round().clamp(-lim, lim) as i8,
                    (sn * x + cs * y).round().clamp(-lim, lim) as i8,
                )
            };
            for (o, b) in rot.iter_mut().zip(&base) {
                *o = [r(b[0]), r(b[1])];
            }
        }
        out
    })
}

/// The corners of `img` (one per [`CELL`] x [`CELL`] cell, at least [`REL_RESPONSE`] of the
/// strongest response) and their steered descriptors.
pub(crate) fn features(img: &Plane, cpu: CpuLevel) -> Features {
    #[cfg(target_arch = "x86_64")]
    if cpu.avx2() {
        // SAFETY: `avx2()` checked that the CPU supports AVX2.
        return unsafe { features_avx2(img) };
    }
    let _ = cpu;
    features_body(img)
}

/// [`features_body`] compiled with AVX2 (the same operations: no FMA, so the same values).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn features_avx2(img: &Plane) -> Features {
    features_body(img)
}

#[inline(always)]
fn features_body(img: &Plane) -> Features {
    let (w, h) = (img.w, img.h);
    let mut pts = Vec::new();
    let mut desc = Vec::new();
    if w <= 2 * HALF + 2 || h <= 2 * HALF + 2 {
        return Features { pts, desc };
    }
    let s = smooth(img);
    let r = harris(&s);
    let rmax = r.iter().copied().fold(0.0f32, f32::max);
    if rmax <= 0.0 {
        F1.give(r);
        s.recycle();
        return Features { pts, desc };
    }
    let thr = REL_RESPONSE * rmax;
    let pats = patterns();
    let (lo, hix, hiy) = (HALF + 1, w - HALF - 1, h - HALF - 1);
    for cy in (lo..hiy).step_by(CELL) {
        for cx in (lo..hix).step_by(CELL) {
            let mut best = (thr, usize::MAX, 0);
            for y in cy..(cy + CELL).min(hiy) {
                for x in cx..(cx + CELL).min(hix) {
                    let v = r[y * w + x];
                    if v > best.0 {
                        best = (v, x, y);
                    }
                }
            }
            if best.1 == usize::MAX {
                continue;
            }
            let (x, y) = (best.1, best.2);
            // Orientation by the intensity centroid of the disc (Rosin 1999, as ORB): the tests
            // are rotated by it, so the descriptor follows a rotating layer.
            let (mut m10, mut m01) = (0.0f32, 0.0f32);
            let rr = (HALF * HALF) as isize;
            for dy in -(HALF as isize)..=HALF as isize {
                let row = &s.data[(y as isize + dy) as usize * w..][..w];
                let mut rs = 0.0f32;
                for dx in -(HALF as isize)..=HALF as isize {
                    if dx * dx + dy * dy <= rr {
                        let v = row[(x as isize + dx) as usize];
                        m10 += dx as f32 * v;
                        rs += v;
                    }
                }
                m01 += dy as f32 * rs;
            }
            let bin = if m10.hypot(m01) > 1e-3 {
                let a = m01.atan2(m10).rem_euclid(std::f32::consts::TAU);
                ((a * ANGLES as f32 / std::f32::consts::TAU + 0.5) as usize) % ANGLES
            } else {
                0
            };
            let c = y * w + x;
            let mut d = [0u64; WORDS];
            for (word, tests) in d.iter_mut().zip(pats[bin].chunks_exact(64)) {
                let mut bits = 0u64;
                for (b, t) in tests.iter().enumerate() {
                    let p0 = (c as isize + t[0].1 as isize * w as isize + t[0].0 as isize) as usize;
                    let p1 = (c as isize + t[1].1 as isize * w as isize + t[1].0 as isize) as usize;
                    bits |= ((s.data[p0] < s.data[p1]) as u64) << b;
                }
                *word = bits;
            }
            pts.push((x, y));
            desc.push(d);
        }
    }
    F1.give(r);
    s.recycle();
    Features { pts, desc }
}

/// The nearest descriptor of `fb` to `d` among those whose point is within `radius` of `p`,
/// and the second nearest farther than 2 pixels from it: `(distance, index, second)`. One pass
/// keeping the four lowest distances (ties: lower index first); when all four lie within 2
/// pixels of the best, the fourth stands in for the second (a lower bound of it, so the ratio
/// test only gets stricter). Plain loops: a closure here would be compiled without the target
/// features of [`nearest_popcnt`].
#[inline(always)]
fn nearest_body(
    d: &[u64; WORDS],
    (x, y): (usize, usize),
    fb: &Features,
    radius: usize,
) -> Option<(u32, usize, u32)> {
    let r2 = (radius * radius) as isize;
    let mut top = [(u32::MAX, usize::MAX); 4];
    for (j, (&(xb, yb), db)) in fb.pts.iter().zip(&fb.desc).enumerate() {
        let (dx, dy) = (xb as isize - x as isize, yb as isize - y as isize);
        if dx * dx + dy * dy > r2 {
            continue;
        }
        let e = (d[0] ^ db[0]).count_ones()
            + (d[1] ^ db[1]).count_ones()
            + (d[2] ^ db[2]).count_ones()
            + (d[3] ^ db[3]).count_ones();
        if e < top[3].0 {
            let mut k = 3;
            while k > 0 && e < top[k - 1].0 {
                top[k] = top[k - 1];
                k -= 1;
            }
            top[k] = (e, j);
        }
    }
    if top[0].1 == usize::MAX {
        return None;
    }
    let (bx, by) = fb.pts[top[0].1];
    let mut second = top[3].0;
    for &(e, j) in &top[1..] {
        if j == usize::MAX {
            second = 256;
            break;
        }
        let (x, y) = fb.pts[j];
        if (x as isize - bx as isize).abs() > 2 || (y as isize - by as isize).abs() > 2 {
            second = e;
            break;
        }
    }
    Some((top[0].0, top[0].1, second.min(256)))
}

/// [`nearest_body`] compiled with the POPCNT instruction (the portable form counts bits by
/// shifts and masks); same values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "popcnt")]
unsafe fn nearest_popcnt(
    d: &[u64; WORDS],
    p: (usize, usize),
    fb: &Features,
    radius: usize,
) -> Option<(u32, usize, u32)> {
    nearest_body(d, p, fb, radius)
}

fn nearest(
    d: &[u64; WORDS],
    p: (usize, usize),
    fb: &Features,
    radius: usize,
    cpu: CpuLevel,
) -> Option<(u32, usize, u32)> {
    #[cfg(target_arch = "x86_64")]
    if cpu.avx2() && std::arch::is_x86_feature_detected!("popcnt") {
        // SAFETY: the CPU supports POPCNT (checked above).
        return unsafe { nearest_popcnt(d, p, fb, radius) };
    }
    let _ = cpu;
    nearest_body(d, p, fb, radius)
}

/// Mutual, unambiguous descriptor matches from `fa` to `fb` (features of two images of the
/// same size) with displacements of at most `radius` pixels, for the features of `fa` that
/// `wanted` keeps (by position). Deterministic; sequential.
pub(crate) fn match_features(
    fa: &Features,
    fb: &Features,
    radius: usize,
    wanted: impl Fn(usize, usize) -> bool,
    cpu: CpuLevel,
) -> Vec<Match> {
    let mut out = Vec::new();
    for (i, (&pa, da)) in fa.pts.iter().zip(&fa.desc).enumerate() {
        if !wanted(pa.0, pa.1) {
            continue;
        }
        let Some((d, j, d2)) = nearest(da, pa, fb, radius, cpu) else {
            continue;
        };
        if d > MAX_DIST || d as f32 > RATIO * d2 as f32 {
            continue;
        }
        // Mutual: `i` must be `j`'s best in A.
        match nearest(&fb.desc[j], fb.pts[j], fa, radius, cpu) {
            Some((_, k, _)) if k == i => {}
            _ => continue,
        }
        let (xb, yb) = fb.pts[j];
        out.push(Match {
            xa: pa.0 as f32,
            ya: pa.1 as f32,
            xb: xb as f32,
            yb: yb as f32,
        });
    }
    out
}

/// [`match_features`] of two images, every feature wanted.
#[cfg(test)]
pub(crate) fn match_pair(a: &Plane, b: &Plane, radius: usize) -> Vec<Match> {
    match_features(
        &features(a, CpuLevel::detect()),
        &features(b, CpuLevel::detect()),
        radius,
        |_, _| true,
        CpuLevel::detect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture (sum of blobs), intensities in about [0, 255].
    fn texture(w: usize, h: usize, seed: u64) -> Plane {
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as f32 / (1u64 << 31) as f32
        };
        let blobs: Vec<(f32, f32, f32, f32)> = (0..200)
            .map(|_| {
                (
                    rnd() * w as f32,
                    rnd() * h as f32,
                    2.0 + 6.0 * rnd(),
                    rnd() * 2.0 - 1.0,
                )
            })
            .collect();
        let mut data = vec![128.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.0;
                for &(bx, by, r, a) in &blobs {
                    let d2 = (x as f32 - bx).powi(2) + (y as f32 - by).powi(2);
                    v += a * (-d2 / (2.0 * r * r)).exp();
                }
                data[y * w + x] = 128.0 + 60.0 * v;
            }
        }
        Plane { w, h, data }
    }

    #[test]
    fn matches_find_a_large_translation() {
        let (w, h) = (200, 120);
        let big = texture(w + 80, h, 7);
        let crop = |x0: usize| {
            let mut data = vec![0.0; w * h];
            for y in 0..h {
                data[y * w..(y + 1) * w].copy_from_slice(&big.data[y * big.w + x0..][..w]);
            }
            Plane { w, h, data }
        };
        // A's point (x, y) is at (x - 60, y) in B.
        let (a, b) = (crop(0), crop(60));
        let m = match_pair(&a, &b, 100);
        assert!(m.len() >= 20, "only {} matches", m.len());
        let good = m
            .iter()
            .filter(|m| (m.xb - m.xa + 60.0).abs() <= 1.0 && (m.yb - m.ya).abs() <= 1.0)
            .count();
        assert!(
            good * 10 >= m.len() * 9,
            "{good} of {} matches are right",
            m.len()
        );
        // Nothing beyond the radius.
        assert!(match_pair(&a, &b, 40)
            .iter()
            .all(|m| (m.xb - m.xa).hypot(m.yb - m.ya) <= 40.0));
    }

    #[test]
    fn popcnt_and_avx2_features_and_matches_equal_portable() {
        let a = texture(160, 100, 3);
        let b = texture(160, 100, 4);
        let (fa, fb) = (
            features(&a, CpuLevel::detect()),
            features(&b, CpuLevel::detect()),
        );
        // The AVX2 copy computes the same features.
        let (ra, rb) = (
            features(&a, CpuLevel::Reference),
            features(&b, CpuLevel::Reference),
        );
        assert_eq!((&fa.pts, &fa.desc), (&ra.pts, &ra.desc));
        assert_eq!((&fb.pts, &fb.desc), (&rb.pts, &rb.desc));
        assert!(fa.pts.len() > 50 && fb.pts.len() > 50);
        for (p, d) in fa.pts.iter().zip(&fa.desc) {
            assert_eq!(
                nearest(d, *p, &fb, 60, CpuLevel::Reference),
                nearest(d, *p, &fb, 60, CpuLevel::detect())
            );
        }
        let all = match_features(&fa, &fb, 60, |_, _| true, CpuLevel::Reference);
        let fast = match_features(&fa, &fb, 60, |_, _| true, CpuLevel::detect());
        assert_eq!(all, fast);
        // A subset of the features gives the subset of the matches.
        let left = match_features(&fa, &fb, 60, |x, _| x < 80, CpuLevel::detect());
        let want: Vec<Match> = all.iter().copied().filter(|m| m.xa < 80.0).collect();
        assert_eq!(left, want);
    }

    #[test]
    fn flat_images_have_no_matches() {
        let a = Plane {
            w: 64,
            h: 64,
            data: vec![100.0; 64 * 64],
        };
        assert!(match_pair(&a, &a, 50).is_empty());
        let tiny = Plane {
            w: 10,
            h: 10,
            data: vec![0.0; 100],
        };
        assert!(match_pair(&tiny, &tiny, 50).is_empty());
    }
}
