//! Variational refinement of a dense flow at one scale (Kroeger et al. 2016, sec. 2.3, after
//! Brox et al. 2004 and Weinzaepfel et al. 2013): the energy
//!
//! `E(du) = sum_x delta Psi(b_b r_b^2) + gamma Psi(b_x r_x^2 + b_y r_y^2)
//!        + alpha Psi(|grad(u + du)|^2 + |grad(v + dv)|^2)`
//!
//! with `Psi(s^2) = sqrt(s^2 + eps^2)`, the brightness residual `r_b = I_z + I_x du + I_y dv`,
//! the gradient residuals `r_x = I_xz + I_xx du + I_xy dv`, `r_y = I_yz + I_xy du + I_yy dv`, and
//! the normalizations `b = 1 / (|grad I|^2 + zeta^2)`, is linearized once around the current
//! flow (the target is warped once) and minimized over the increment by fixed-point iterations
//! on the robust weights, each solving the linear system by SOR sweeps.
//!
//! [`refine`] is the optimized form (slices, precomputed coefficients); [`reference_refine`] is
//! the same algorithm written plainly in f64 for the tests.

use super::plane::Plane;

/// `eps` of the robust penalty.
const EPS: f32 = 0.001;
/// `zeta` of the data-term normalization (intensities in [0, 255]).
const ZETA: f32 = 0.1;

/// Parameters of one refinement call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct VarParams {
    pub alpha: f32,
    pub delta: f32,
    pub gamma: f32,
    pub outer: usize,
    pub inner: usize,
    pub omega: f32,
}

/// Central differences with replicate border.
fn dx(p: &Plane) -> Plane {
    let mut o = Plane::zeros(p.w, p.h);
    for y in 0..p.h {
        let r = p.row(y);
        let or = &mut o.data[y * p.w..(y + 1) * p.w];
        for x in 0..p.w {
            let xl = x.saturating_sub(1);
            let xr = (x + 1).min(p.w - 1);
            or[x] = 0.5 * (r[xr] - r[xl]);
        }
    }
    o
}

fn dy(p: &Plane) -> Plane {
    let mut o = Plane::zeros(p.w, p.h);
    for y in 0..p.h {
        let ru = p.row(y.saturating_sub(1));
        let rd = p.row((y + 1).min(p.h - 1));
        let or = &mut o.data[y * p.w..(y + 1) * p.w];
        for x in 0..p.w {
            or[x] = 0.5 * (rd[x] - ru[x]);
        }
    }
    o
}

/// The linearized data terms of one scale.
struct DataTerms {
    ix: Vec<f32>,
    iy: Vec<f32>,
    iz: Vec<f32>,
    ixx: Vec<f32>,
    ixy: Vec<f32>,
    iyy: Vec<f32>,
    ixz: Vec<f32>,
    iyz: Vec<f32>,
    /// Brightness normalization times `delta` (0 where the warp leaves the frame).
    bb: Vec<f32>,
    /// Gradient normalizations times `gamma` (0 where the warp leaves the frame).
    bgx: Vec<f32>,
    bgy: Vec<f32>,
}

fn data_terms(i0: &Plane, i1: &Plane, u: &Plane, v: &Plane, prm: &VarParams) -> DataTerms {
    let (w, h) = (i0.w, i0.h);
    let mut i1w = Plane::zeros(w, h);
    let mut valid = vec![false; w * h];
    let (xm, ym) = ((w - 1) as f32, (h - 1) as f32);
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            let xs = x as f32 + u.data[k];
            let ys = y as f32 + v.data[k];
            valid[k] = xs >= 0.0 && xs <= xm && ys >= 0.0 && ys <= ym;
            i1w.data[k] = i1.bilinear(xs, ys);
        }
    }
    let (dx0, dy0) = (dx(i0), dy(i0));
    let (dx1, dy1) = (dx(&i1w), dy(&i1w));
    let (dxx0, dxy0, dyy0) = (dx(&dx0), dy(&dx0), dy(&dy0));
    let (dxx1, dxy1, dyy1) = (dx(&dx1), dy(&dx1), dy(&dy1));
    let n = w * h;
    let mut t = DataTerms {
        ix: vec![0.0; n],
        iy: vec![0.0; n],
        iz: vec![0.0; n],
        ixx: vec![0.0; n],
        ixy: vec![0.0; n],
        iyy: vec![0.0; n],
        ixz: vec![0.0; n],
        iyz: vec![0.0; n],
        bb: vec![0.0; n],
        bgx: vec![0.0; n],
        bgy: vec![0.0; n],
    };
    let z2 = ZETA * ZETA;
    for k in 0..n {
        let ix = 0.5 * (dx0.data[k] + dx1.data[k]);
        let iy = 0.5 * (dy0.data[k] + dy1.data[k]);
        let ixx = 0.5 * (dxx0.data[k] + dxx1.data[k]);
        let ixy = 0.5 * (dxy0.data[k] + dxy1.data[k]);
        let iyy = 0.5 * (dyy0.data[k] + dyy1.data[k]);
        t.ix[k] = ix;
        t.iy[k] = iy;
        t.iz[k] = i1w.data[k] - i0.data[k];
        t.ixx[k] = ixx;
        t.ixy[k] = ixy;
        t.iyy[k] = iyy;
        t.ixz[k] = dx1.data[k] - dx0.data[k];
        t.iyz[k] = dy1.data[k] - dy0.data[k];
        if valid[k] {
            t.bb[k] = prm.delta / (ix * ix + iy * iy + z2);
            t.bgx[k] = prm.gamma / (ixx * ixx + ixy * ixy + z2);
            t.bgy[k] = prm.gamma / (ixy * ixy + iyy * iyy + z2);
        }
    }
    t
}

/// `Psi'(s^2) = 1 / (2 sqrt(s^2 + eps^2))`.
#[inline(always)]
fn psi_d(s2: f32) -> f32 {
    0.5 / (s2 + EPS * EPS).sqrt()
}

/// Refines (u, v) in place (one linearization, `prm.outer` fixed-point iterations of
/// `prm.inner` SOR sweeps each). Images are in [0, 255].
pub(crate) fn refine(i0: &Plane, i1: &Plane, u: &mut Plane, v: &mut Plane, prm: &VarParams) {
    let (w, h) = (i0.w, i0.h);
    if prm.outer == 0 || w * h == 0 {
        return;
    }
    let t = data_terms(i0, i1, u, v, prm);
    let n = w * h;
    let mut du = vec![0.0f32; n];
    let mut dv = vec![0.0f32; n];
    let mut a11 = vec![0.0f32; n];
    let mut a12 = vec![0.0f32; n];
    let mut a22 = vec![0.0f32; n];
    let mut b1 = vec![0.0f32; n];
    let mut b2 = vec![0.0f32; n];
    // Smoothness weight of the edge to the right (wr) and below (wd) of each pixel.
    let mut wr = vec![0.0f32; n];
    let mut wd = vec![0.0f32; n];
    let om = prm.omega;
    for _ in 0..prm.outer {
        for k in 0..n {
            let (dk, ek) = (du[k], dv[k]);
            let rb = t.iz[k] + t.ix[k] * dk + t.iy[k] * ek;
            let wb = t.bb[k] * psi_d(t.bb[k] / prm.delta.max(1e-30) * rb * rb);
            let rx = t.ixz[k] + t.ixx[k] * dk + t.ixy[k] * ek;
            let ry = t.iyz[k] + t.ixy[k] * dk + t.iyy[k] * ek;
            let g2 = (t.bgx[k] * rx * rx + t.bgy[k] * ry * ry) / prm.gamma.max(1e-30);
            let pg = psi_d(g2);
            let (wx, wy) = (t.bgx[k] * pg, t.bgy[k] * pg);
            let (ix, iy, ixx, ixy, iyy) = (t.ix[k], t.iy[k], t.ixx[k], t.ixy[k], t.iyy[k]);
            a11[k] = wb * ix * ix + wx * ixx * ixx + wy * ixy * ixy;
            a12[k] = wb * ix * iy + wx * ixx * ixy + wy * ixy * iyy;
            a22[k] = wb * iy * iy + wx * ixy * ixy + wy * iyy * iyy;
            b1[k] = -(wb * ix * t.iz[k] + wx * ixx * t.ixz[k] + wy * ixy * t.iyz[k]);
            b2[k] = -(wb * iy * t.iz[k] + wx * ixy * t.ixz[k] + wy * iyy * t.iyz[k]);
        }
        for y in 0..h {
            for x in 0..w {
                let k = y * w + x;
                let (uk, vk) = (u.data[k] + du[k], v.data[k] + dv[k]);
                let (mut ux, mut vx, mut uy, mut vy) = (0.0, 0.0, 0.0, 0.0);
                if x + 1 < w {
                    ux = u.data[k + 1] + du[k + 1] - uk;
                    vx = v.data[k + 1] + dv[k + 1] - vk;
                }
                if y + 1 < h {
                    uy = u.data[k + w] + du[k + w] - uk;
                    vy = v.data[k + w] + dv[k + w] - vk;
                }
                let s = prm.alpha * psi_d(ux * ux + uy * uy + vx * vx + vy * vy);
                wr[k] = if x + 1 < w { s } else { 0.0 };
                wd[k] = if y + 1 < h { s } else { 0.0 };
            }
        }
        for _ in 0..prm.inner {
            for y in 0..h {
                for x in 0..w {
                    let k = y * w + x;
                    let mut sw = 0.0f32;
                    let mut su = 0.0f32;
                    let mut sv = 0.0f32;
                    if x > 0 {
                        let q = wr[k - 1];
                        sw += q;
                        su += q * (u.data[k - 1] + du[k - 1]);
                        sv += q * (v.data[k - 1] + dv[k - 1]);
                    }
                    if x + 1 < w {
                        let q = wr[k];
                        sw += q;
                        su += q * (u.data[k + 1] + du[k + 1]);
                        sv += q * (v.data[k + 1] + dv[k + 1]);
                    }
                    if y > 0 {
                        let q = wd[k - w];
                        sw += q;
                        su += q * (u.data[k - w] + du[k - w]);
                        sv += q * (v.data[k - w] + dv[k - w]);
                    }
                    if y + 1 < h {
                        let q = wd[k];
                        sw += q;
                        su += q * (u.data[k + w] + du[k + w]);
                        sv += q * (v.data[k + w] + dv[k + w]);
                    }
                    let d1 = a11[k] + sw;
                    if d1 > 1e-12 {
                        let nu = (b1[k] - a12[k] * dv[k] + su - sw * u.data[k]) / d1;
                        du[k] += om * (nu - du[k]);
                    }
                    let d2 = a22[k] + sw;
                    if d2 > 1e-12 {
                        let nv = (b2[k] - a12[k] * du[k] + sv - sw * v.data[k]) / d2;
                        dv[k] += om * (nv - dv[k]);
                    }
                }
            }
        }
    }
    for k in 0..n {
        u.data[k] += du[k];
        v.data[k] += dv[k];
    }
}

/// Plain f64 reference of [`refine`]: same discretization, written pixel by pixel with 2-D
/// indexing and explicit neighbour checks.
pub(crate) fn reference_refine(
    i0: &Plane,
    i1: &Plane,
    u: &mut Plane,
    v: &mut Plane,
    prm: &VarParams,
) {
    let (w, h) = (i0.w, i0.h);
    if prm.outer == 0 || w * h == 0 {
        return;
    }
    let at = |p: &[f64], x: isize, y: isize| {
        p[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize]
    };
    let dxr = |p: &[f64]| -> Vec<f64> {
        (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as isize, (k / w) as isize);
                0.5 * (at(p, x + 1, y) - at(p, x - 1, y))
            })
            .collect()
    };
    let dyr = |p: &[f64]| -> Vec<f64> {
        (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as isize, (k / w) as isize);
                0.5 * (at(p, x, y + 1) - at(p, x, y - 1))
            })
            .collect()
    };
    let a: Vec<f64> = i0.data.iter().map(|&q| q as f64).collect();
    let mut bw = vec![0.0f64; w * h];
    let mut valid = vec![false; w * h];
    for k in 0..w * h {
        let xs = (k % w) as f32 + u.data[k];
        let ys = (k / w) as f32 + v.data[k];
        valid[k] = xs >= 0.0 && xs <= (w - 1) as f32 && ys >= 0.0 && ys <= (h - 1) as f32;
        bw[k] = i1.bilinear(xs, ys) as f64;
    }
    let (ax, ay, bx, by) = (dxr(&a), dyr(&a), dxr(&bw), dyr(&bw));
    let (axx, axy, ayy) = (dxr(&ax), dyr(&ax), dyr(&ay));
    let (bxx, bxy, byy) = (dxr(&bx), dyr(&bx), dyr(&by));
    let (eps2, z2) = ((EPS as f64).powi(2), (ZETA as f64).powi(2));
    let psi = |s2: f64| 0.5 / (s2 + eps2).sqrt();
    let (alpha, delta, gamma) = (prm.alpha as f64, prm.delta as f64, prm.gamma as f64);
    let mut du = vec![0.0f64; w * h];
    let mut dv = vec![0.0f64; w * h];
    let uu: Vec<f64> = u.data.iter().map(|&q| q as f64).collect();
    let vv: Vec<f64> = v.data.iter().map(|&q| q as f64).collect();
    let mut coef = vec![[0.0f64; 5]; w * h];
    let mut ws = vec![0.0f64; w * h];
    for _ in 0..prm.outer {
        for k in 0..w * h {
            let ix = 0.5 * (ax[k] + bx[k]);
            let iy = 0.5 * (ay[k] + by[k]);
            let ixx = 0.5 * (axx[k] + bxx[k]);
            let ixy = 0.5 * (axy[k] + bxy[k]);
            let iyy = 0.5 * (ayy[k] + byy[k]);
            let (iz, ixz, iyz) = (bw[k] - a[k], bx[k] - ax[k], by[k] - ay[k]);
            if !valid[k] {
                coef[k] = [0.0; 5];
                continue;
            }
            let nb = 1.0 / (ix * ix + iy * iy + z2);
            let ngx = 1.0 / (ixx * ixx + ixy * ixy + z2);
            let ngy = 1.0 / (ixy * ixy + iyy * iyy + z2);
            let rb = iz + ix * du[k] + iy * dv[k];
            let rx = ixz + ixx * du[k] + ixy * dv[k];
            let ry = iyz + ixy * du[k] + iyy * dv[k];
            let wb = delta * nb * psi(nb * rb * rb);
            let pg = psi(ngx * rx * rx + ngy * ry * ry);
            let (wx, wy) = (gamma * ngx * pg, gamma * ngy * pg);
            coef[k] = [
                wb * ix * ix + wx * ixx * ixx + wy * ixy * ixy,
                wb * ix * iy + wx * ixx * ixy + wy * ixy * iyy,
                wb * iy * iy + wx * ixy * ixy + wy * iyy * iyy,
                -(wb * ix * iz + wx * ixx * ixz + wy * ixy * iyz),
                -(wb * iy * iz + wx * ixy * ixz + wy * iyy * iyz),
            ];
        }
        for y in 0..h {
            for x in 0..w {
                let k = y * w + x;
                let fu = |q: usize| uu[q] + du[q];
                let fv = |q: usize| vv[q] + dv[q];
                let (ux, vx) = if x + 1 < w {
                    (fu(k + 1) - fu(k), fv(k + 1) - fv(k))
                } else {
                    (0.0, 0.0)
                };
                let (uy, vy) = if y + 1 < h {
                    (fu(k + w) - fu(k), fv(k + w) - fv(k))
                } else {
                    (0.0, 0.0)
                };
                ws[k] = alpha * psi(ux * ux + uy * uy + vx * vx + vy * vy);
            }
        }
        for _ in 0..prm.inner {
            for y in 0..h {
                for x in 0..w {
                    let k = y * w + x;
                    // (neighbour index, weight of the shared edge)
                    let mut nbrs = Vec::with_capacity(4);
                    if x > 0 {
                        nbrs.push((k - 1, ws[k - 1]));
                    }
                    if x + 1 < w {
                        nbrs.push((k + 1, ws[k]));
                    }
                    if y > 0 {
                        nbrs.push((k - w, ws[k - w]));
                    }
                    if y + 1 < h {
                        nbrs.push((k + w, ws[k]));
                    }
                    let sw: f64 = nbrs.iter().map(|n| n.1).sum();
                    let su: f64 = nbrs.iter().map(|&(q, c)| c * (uu[q] + du[q])).sum();
                    let sv: f64 = nbrs.iter().map(|&(q, c)| c * (vv[q] + dv[q])).sum();
                    let [a11, a12, a22, b1, b2] = coef[k];
                    let om = prm.omega as f64;
                    if a11 + sw > 1e-12 {
                        let nu = (b1 - a12 * dv[k] + su - sw * uu[k]) / (a11 + sw);
                        du[k] += om * (nu - du[k]);
                    }
                    if a22 + sw > 1e-12 {
                        let nv = (b2 - a12 * du[k] + sv - sw * vv[k]) / (a22 + sw);
                        dv[k] += om * (nv - dv[k]);
                    }
                }
            }
        }
    }
    for k in 0..w * h {
        u.data[k] = (uu[k] + du[k]) as f32;
        v.data[k] = (vv[k] + dv[k]) as f32;
    }
}
