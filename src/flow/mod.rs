//! Stage [B]: dense optical flow, occlusion, motion-boundary and motion-heatmap masks.
//!
//! Takes two BT.601 luma images in [0, 1] ([`crate::frame::luma`]) and gives dense flow fields:
//! [`estimate_flow`] for one direction, [`bidirectional`] for V01 and V10 with their masks
//! (section II.C of the paper): the forward-backward occlusion mask (error > 2 px) with a soft
//! confidence, the motion-boundary confidence `M_edge = exp(-|grad V| / sigma_v)`, the motion
//! heatmap `M_high_motion = 1 / (1 + exp(-k (|V| - tau)))` (eq. 21, tau = 5, k = 2) and the static
//! mask `M_static = 1 - |V| / max|V|` (used by eqs. 18-19).
//!
//! The estimator follows Dense Inverse Search (Kroeger et al., ECCV 2016), written here from the
//! paper: a 2x2-area image pyramid; at each scale from coarse to fine, inverse compositional
//! Gauss-Newton on mean-normalized patches laid on a stride (initialized from the coarser scale,
//! with spatial propagation between neighbours), densification by weighted patch averaging, and
//! variational refinement (brightness and gradient constancy, robust smoothness; SOR). Work stops
//! at `finest_scale` and the flow is upsampled (optionally refined once more at full size).
//! [`bidirectional`] upsamples each direction and computes its masks in one pass over the
//! full-size rows (`finish.rs`; the opposite flow of the forward-backward check is sampled at
//! the finest searched scale), so the full-size planes are written once and never read back;
//! [`compute_masks`] gives the same masks from two full-size flows.
//! Options and presets: [`FlowOptions`]. Also: Middlebury `.flo` I/O ([`FlowField`]), colour-wheel
//! visualization ([`flow_to_color`]), backward warping ([`backward_warp_bilinear`]) and the CLI
//! entry ([`tool::run_flow_tool`]).

mod field;
mod finish;
mod masks;
mod matches;
mod options;
mod patch;
mod plane;
mod simd;
pub mod tool;
mod variational;
mod viz;
mod warp;

pub use field::FlowField;
pub use masks::{compute_masks, FlowMasks};
pub use options::{FlowOptions, MaskOptions, MaskSet, Quality};
pub use viz::flow_to_color;
pub use warp::{backward_warp_bilinear, backward_warp_bilinear_rgb, backward_warp_reference};

use crate::error::{Error, Result};
use crate::frame::GrayF32;
use patch::{Grid, LevelImages};
use plane::{Padded, Plane};
use variational::VarParams;

/// Intensities are scaled from [0, 1] to this range internally (see [`FlowOptions`]).
const INTENSITY_SCALE: f32 = 255.0;

/// Both flows of a pair and the masks of each direction.
#[derive(Clone, Debug)]
pub struct FlowPair {
    /// V01: frame 0 -> frame 1, defined on frame 0's pixels.
    pub forward: FlowField,
    /// V10: frame 1 -> frame 0, defined on frame 1's pixels.
    pub backward: FlowField,
    /// Masks of V01 (on frame 0's pixels).
    pub forward_masks: FlowMasks,
    /// Masks of V10 (on frame 1's pixels).
    pub backward_masks: FlowMasks,
}

/// The scales a run uses: patch search from `coarsest` down to `finest`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Scales {
    finest: usize,
    coarsest: usize,
}

fn scales_for(w: usize, h: usize, o: &FlowOptions) -> Result<Scales> {
    let p = o.patch_size;
    if w < p || h < p {
        return Err(Error::frame_size(
            "flow",
            w,
            h,
            format!("is smaller than the patch size {p} (expected at least {p}x{p})"),
        ));
    }
    // Largest scale whose image still holds a patch in both directions.
    let mut smax = 0;
    while (w >> (smax + 1)) >= p && (h >> (smax + 1)) >= p && smax < 12 {
        smax += 1;
    }
    let finest = o.finest_scale.min(smax);
    let auto = {
        // Coarsest side about 4 patches long.
        let r = w.max(h) as f32 / (4 * p) as f32;
        if r > 1.0 {
            (r.log2() + 0.5).floor() as usize
        } else {
            0
        }
    };
    let coarsest = o.coarsest_scale.unwrap_or(auto).clamp(finest, smax);
    Ok(Scales { finest, coarsest })
}

/// One image's pyramid with what both roles (reference and target) need. All storage is pooled
/// ([`crate::scratch`]) and given back by [`Prepared::recycle`].
struct Prepared {
    /// Width and height of every scale `0..=coarsest`.
    dims: Vec<(usize, usize)>,
    /// `levels[s]` for scales `1..=coarsest`; `levels[0]` (the input scaled to [0, 255]) holds
    /// data only where it is used (patch search at scale 0 or a full-resolution refinement).
    levels: Vec<Plane>,
    /// Sobel gradients, `grads[s]` for scales `finest..=coarsest` (empty planes elsewhere).
    grads: Vec<(Plane, Plane)>,
    /// Padded copies for sampling as a target, same indexing.
    padded: Vec<Padded>,
}

impl Prepared {
    fn recycle(self) {
        self.levels.into_iter().for_each(Plane::recycle);
        for (gx, gy) in self.grads {
            gx.recycle();
            gy.recycle();
        }
        self.padded.into_iter().for_each(Padded::recycle);
    }
}

/// The pyramid of `img` (checked for non-finite values on the way: `name` is its name in the
/// message). Scale 1 is computed from the input directly; scale 0 is copied only when
/// `keep_full`.
fn prepare(name: &str, img: &GrayF32, sc: Scales, p: usize, keep_full: bool) -> Result<Prepared> {
    let (h, w) = img.dim();
    let std = img.as_standard_layout();
    let src = std.as_slice().expect("standard layout");
    if !plane::all_finite(src) {
        return Err(Error::format(
            "flow",
            format!("image {name} has non-finite values (expected luma in [0, 1])"),
        ));
    }
    let mut levels = Vec::with_capacity(sc.coarsest + 1);
    if keep_full || sc.coarsest == 0 {
        let mut l0 = Plane::pooled_dirty(w, h);
        l0.data
            .iter_mut()
            .zip(src)
            .for_each(|(d, &v)| *d = v * INTENSITY_SCALE);
        levels.push(l0);
    } else {
        levels.push(Plane {
            w,
            h,
            data: Vec::new(),
        });
    }
    if sc.coarsest >= 1 {
        levels.push(plane::downsample2_slice(src, w, h, INTENSITY_SCALE));
    }
    for s in 2..=sc.coarsest {
        let next = plane::downsample2(&levels[s - 1]);
        levels.push(next);
    }
    let dims = levels.iter().map(|l| (l.w, l.h)).collect();
    let mut grads = Vec::with_capacity(levels.len());
    let mut padded = Vec::with_capacity(levels.len());
    for (s, l) in levels.iter().enumerate() {
        if s >= sc.finest {
            grads.push(plane::sobel(l));
            padded.push(Padded::new(l, p + 2));
        } else {
            grads.push((Plane::zeros(0, 0), Plane::zeros(0, 0)));
            padded.push(Padded {
                w: 0,
                h: 0,
                pad: 0,
                stride: 0,
                data: Vec::new(),
            });
        }
    }
    Ok(Prepared {
        dims,
        levels,
        grads,
        padded,
    })
}

/// Whether scale 0 of the pyramid is used by a run with these options.
fn needs_full(sc: Scales, o: &FlowOptions) -> bool {
    sc.finest == 0 || o.full_res_iterations > 0
}

fn check_pair(a: &GrayF32, b: &GrayF32) -> Result<()> {
    if a.dim() != b.dim() {
        return Err(Error::mismatch(
            "flow",
            format!(
                "frames differ in size ({}x{} vs {}x{})",
                a.ncols(),
                a.nrows(),
                b.ncols(),
                b.nrows()
            ),
        ));
    }
    Ok(())
}

/// Both pyramids of a pair, in parallel.
fn prepare_pair(
    a: &GrayF32,
    b: &GrayF32,
    sc: Scales,
    o: &FlowOptions,
) -> Result<(Prepared, Prepared)> {
    let full = needs_full(sc, o);
    let (pa, pb) = rayon::join(
        || prepare("A", a, sc, o.patch_size, full),
        || prepare("B", b, sc, o.patch_size, full),
    );
    match (pa, pb) {
        (Ok(pa), Ok(pb)) => Ok((pa, pb)),
        // Give back whichever pyramid was built.
        (Err(e), Ok(p)) | (Ok(p), Err(e)) => {
            p.recycle();
            Err(e)
        }
        (Err(e), Err(_)) => Err(e),
    }
}

/// One direction from `a` (reference) to `b` (target) down to the finest searched scale: the
/// flow there, in that scale's pixels.
fn coarse_direction(
    a: &Prepared,
    b: &Prepared,
    sc: Scales,
    o: &FlowOptions,
    init: Option<&FlowField>,
    pm: &PairMatches,
    reversed: bool,
) -> (Plane, Plane) {
    let p = o.patch_size;
    let var = var_params(o);
    let top = &a.levels[sc.coarsest];
    let (mut fu, mut fv) = match init {
        Some(fl) => {
            let f = 1.0 / (1u32 << sc.coarsest) as f32;
            let iu = Plane::from_array(&fl.u, 1.0);
            let iv = Plane::from_array(&fl.v, 1.0);
            (
                plane::downsample_flow(&iu, top.w, top.h, f),
                plane::downsample_flow(&iv, top.w, top.h, f),
            )
        }
        None => (Plane::zeros(top.w, top.h), Plane::zeros(top.w, top.h)),
    };
    for s in (sc.finest..=sc.coarsest).rev() {
        let (i0, i1) = (&a.levels[s], &b.levels[s]);
        if fu.w != i0.w || fu.h != i0.h {
            let (nu, nv) = (
                plane::upsample_flow(&fu, i0.w, i0.h, 2.0),
                plane::upsample_flow(&fv, i0.w, i0.h, 2.0),
            );
            fu.recycle();
            fv.recycle();
            (fu, fv) = (nu, nv);
        }
        let grid = Grid::new(i0.w, i0.h, p, o.patch_stride);
        let mut start = Vec::with_capacity(grid.len());
        for &y0 in &grid.ys {
            for &x0 in &grid.xs {
                let k = (y0 + p / 2) * i0.w + x0 + p / 2;
                start.push([fu.data[k], fv.data[k]]);
            }
        }
        let lv = LevelImages {
            i0,
            gx: &a.grads[s].0,
            gy: &a.grads[s].1,
            i1: &b.padded[s],
        };
        // One search pass from `init`; after a jump (wide search, seeds) it spreads what was
        // found to the neighbours.
        let spread = |init: &[[f32; 2]]| {
            patch::search_level(
                &lv,
                &grid,
                init,
                o.gd_iterations,
                o.spatial_propagation,
                o.cpu,
            )
        };
        let mut found = spread(&start);
        if o.wide_search > 0 && s == wide_scale(a.dims[0], sc) {
            let radius = o.wide_search >> s;
            let changed =
                patch::wide_search(&lv, &grid, &mut found, radius, o.gd_iterations, o.cpu);
            if changed > 0 {
                found = spread(&found);
            }
        }
        if o.match_seeds && o.wide_search > 0 && s == pm.search {
            // Seeds from sparse matches for the patches still badly explained.
            let poor = patch::poor_patches(&lv, &grid, &found, o.cpu);
            if poor.len() >= 8 && poor.len() as f32 >= o.match_seeds_gate * grid.len() as f32 {
                let seeds = pm.seeds(reversed, (i0.w, i0.h), &grid, &poor, o.cpu);
                let changed = patch::candidate_search(
                    &lv,
                    &grid,
                    &mut found,
                    &poor,
                    &seeds,
                    o.gd_iterations,
                    o.cpu,
                );
                if changed > 0 {
                    found = spread(&found);
                }
            }
        }
        patch::densify(i0, &b.padded[s], &grid, &found, &mut fu, &mut fv, o.cpu);
        variational::refine(i0, i1, &mut fu, &mut fv, &var);
    }
    (fu, fv)
}

/// The sparse-match features of a pair (`matches::features`), each image's computed at most
/// once, by whichever direction asks first, and shared by both.
struct PairMatches<'a> {
    a: &'a Prepared,
    b: &'a Prepared,
    /// Scale of the descriptors.
    feat: usize,
    /// Scale whose patch search the matches seed.
    search: usize,
    radius: usize,
    fa: std::sync::OnceLock<matches::Features>,
    fb: std::sync::OnceLock<matches::Features>,
}

impl<'a> PairMatches<'a> {
    /// The features of a run with these options: descriptors one scale finer than the scale
    /// they seed, which is one finer than the wide search's.
    fn new(a: &'a Prepared, b: &'a Prepared, sc: Scales, o: &FlowOptions) -> PairMatches<'a> {
        let ws = wide_scale(a.dims[0], sc);
        let search = ws.saturating_sub(1).clamp(sc.finest, sc.coarsest);
        // `levels[0]` holds data only when the search reaches scale 0.
        let feat = if search >= 2 { search - 1 } else { search };
        PairMatches {
            a,
            b,
            feat,
            search,
            radius: o.wide_search >> feat,
            fa: std::sync::OnceLock::new(),
            fb: std::sync::OnceLock::new(),
        }
    }

    /// The seeds of the patch search at scale `search` (`grid`, frame `w x h`) of the
    /// direction from A (from B when `reversed`): matches of the reference image's features
    /// near the badly fitting patches `poor`. The features are computed sequentially on first
    /// use (no rayon inside the once-cells: a task waiting for one must not be the one that
    /// would run it).
    fn seeds(
        &self,
        reversed: bool,
        (w, h): (usize, usize),
        grid: &Grid,
        poor: &[u32],
        cpu: crate::cpu::CpuLevel,
    ) -> patch::Seeds {
        let get_a = || {
            self.fa
                .get_or_init(|| matches::features(&self.a.levels[self.feat], cpu))
        };
        let get_b = || {
            self.fb
                .get_or_init(|| matches::features(&self.b.levels[self.feat], cpu))
        };
        // Each direction computes its own reference's features first.
        let (fr, ft) = if reversed {
            let r = get_b();
            (r, get_a())
        } else {
            let r = get_a();
            (r, get_b())
        };
        // Pixel centres: x at scale `feat` is (x + 0.5) f - 0.5 at scale `search`.
        let f = 2f32.powi(self.feat as i32 - self.search as i32);
        // Where a seed can reach a poor patch: a mask over the search scale in 4-pixel cells.
        let reach = patch::Seeds::reach(grid.p);
        let (mw, mh) = (w / 4 + 1, h / 4 + 1);
        let mut near = vec![false; mw * mh];
        let r = (reach / 4.0).ceil() as isize + 1;
        let nc = grid.xs.len();
        for &k in poor {
            let k = k as usize;
            let cx = ((grid.xs[k % nc] + grid.p / 2) / 4) as isize;
            let cy = ((grid.ys[k / nc] + grid.p / 2) / 4) as isize;
            for y in (cy - r).max(0)..=(cy + r).min(mh as isize - 1) {
                for x in (cx - r).max(0)..=(cx + r).min(mw as isize - 1) {
                    near[y as usize * mw + x as usize] = true;
                }
            }
        }
        let wanted = |x: usize, y: usize| {
            let xs = ((x as f32 + 0.5) * f - 0.5).max(0.0) as usize / 4;
            let ys = ((y as f32 + 0.5) * f - 0.5).max(0.0) as usize / 4;
            near[ys.min(mh - 1) * mw + xs.min(mw - 1)]
        };
        let m = matches::match_features(fr, ft, self.radius, wanted, cpu);
        let pts: Vec<[f32; 4]> = m
            .iter()
            .map(|m| {
                [
                    (m.xa + 0.5) * f - 0.5,
                    (m.ya + 0.5) * f - 0.5,
                    (m.xb - m.xa) * f,
                    (m.yb - m.ya) * f,
                ]
            })
            .collect();
        patch::Seeds::new(&pts, w, h, grid.p)
    }
}

/// The scale of the exhaustive search for badly fitting patches: the finest one whose longer
/// side is at most 96 pixels (there an 8-pixel patch covers an object of about 1/12 of the
/// frame), within the searched scales.
fn wide_scale((w, h): (usize, usize), sc: Scales) -> usize {
    let mut s = 0;
    while (w.max(h) >> s) > 96 {
        s += 1;
    }
    s.clamp(sc.finest, sc.coarsest)
}

fn var_params(o: &FlowOptions) -> VarParams {
    VarParams {
        alpha: o.alpha,
        delta: o.delta,
        gamma: o.gamma,
        outer: o.var_iterations,
        inner: o.sor_iterations,
        omega: o.sor_omega,
        cpu: o.cpu,
    }
}

/// One direction: flow from `a` (reference) to `b` (target), at full resolution.
fn run_direction(
    a: &Prepared,
    b: &Prepared,
    sc: Scales,
    o: &FlowOptions,
    init: Option<&FlowField>,
    out: &mut FlowField,
) {
    let pm = PairMatches::new(a, b, sc, o);
    let (fu, fv) = coarse_direction(a, b, sc, o, init, &pm, false);
    to_full(a, b, sc, o, (&fu, &fv), out);
    fu.recycle();
    fv.recycle();
}

/// The flow `(fu, fv)` of the finest searched scale brought to full resolution into `out`
/// (with the extra full-resolution refinement where the options ask for it).
fn to_full(
    a: &Prepared,
    b: &Prepared,
    sc: Scales,
    o: &FlowOptions,
    (fu, fv): (&Plane, &Plane),
    out: &mut FlowField,
) {
    let (w0, h0) = a.dims[0];
    fit_field(out, w0, h0);
    let ou = out.u.as_slice_mut().expect("standard layout");
    let ov = out.v.as_slice_mut().expect("standard layout");
    if sc.finest == 0 {
        ou.copy_from_slice(&fu.data);
        ov.copy_from_slice(&fv.data);
    } else if o.full_res_iterations == 0 {
        // One bilinear step from the finest searched scale straight into the output (as DIS
        // does).
        let f = (1u32 << sc.finest) as f32;
        plane::upsample_flow_into(fu, w0, h0, f, ou);
        plane::upsample_flow_into(fv, w0, h0, f, ov);
    } else {
        let f = (1u32 << sc.finest) as f32;
        let mut uf = plane::upsample_flow(fu, w0, h0, f);
        let mut vf = plane::upsample_flow(fv, w0, h0, f);
        let full = VarParams {
            outer: o.full_res_iterations,
            ..var_params(o)
        };
        variational::refine(&a.levels[0], &b.levels[0], &mut uf, &mut vf, &full);
        ou.copy_from_slice(&uf.data);
        ov.copy_from_slice(&vf.data);
        uf.recycle();
        vf.recycle();
    }
}

/// Makes both components of `f` standard-layout `h x w` arrays, reusing their storage when
/// they already are.
fn fit_field(f: &mut FlowField, w: usize, h: usize) {
    for a in [&mut f.u, &mut f.v] {
        if a.dim() != (h, w) || !a.is_standard_layout() {
            *a = ndarray::Array2::zeros((h, w));
        }
    }
}

fn check_init(a: &GrayF32, init: Option<&FlowField>) -> Result<()> {
    if let Some(f) = init {
        if f.u.dim() != a.dim() || f.v.dim() != a.dim() {
            return Err(Error::mismatch(
                "flow",
                format!(
                    "initial flow is {}x{} but the frames are {}x{}",
                    f.width(),
                    f.height(),
                    a.ncols(),
                    a.nrows()
                ),
            ));
        }
        if f.u.iter().chain(f.v.iter()).any(|v| !v.is_finite()) {
            return Err(Error::format("flow", "initial flow has non-finite values"));
        }
    }
    Ok(())
}

/// Dense flow from `a` to `b`: pixel (x, y) of `a` matches (x + u, y + v) of `b`.
///
/// `a`, `b` are BT.601 luma in [0, 1] of the same size, at least `patch_size` pixels in each
/// direction. `init` (same size; e.g. the previous pair's flow in a stream) replaces the zero
/// start at the coarsest scale. Errors on invalid options, mismatched sizes, non-finite values
/// or images smaller than a patch.
pub fn estimate_flow(
    a: &GrayF32,
    b: &GrayF32,
    opts: &FlowOptions,
    init: Option<&FlowField>,
) -> Result<FlowField> {
    opts.validate()?;
    check_pair(a, b)?;
    check_init(a, init)?;
    let sc = scales_for(a.ncols(), a.nrows(), opts)?;
    let (pa, pb) = prepare_pair(a, b, sc, opts)?;
    let mut f = FlowField::zeros(0, 0);
    run_direction(&pa, &pb, sc, opts, init, &mut f);
    pa.recycle();
    pb.recycle();
    Ok(f)
}

/// Both flows of a pair (V01 and V10, computed in parallel on shared pyramids) and the masks of
/// each direction with default [`MaskOptions`].
pub fn bidirectional(a: &GrayF32, b: &GrayF32, opts: &FlowOptions) -> Result<FlowPair> {
    let mopts = MaskOptions {
        cpu: opts.cpu,
        ..MaskOptions::default()
    };
    bidirectional_with(a, b, opts, &mopts)
}

/// [`bidirectional`] with explicit mask options.
pub fn bidirectional_with(
    a: &GrayF32,
    b: &GrayF32,
    opts: &FlowOptions,
    mopts: &MaskOptions,
) -> Result<FlowPair> {
    let mut pair = FlowPair::empty();
    bidirectional_into(a, b, opts, mopts, &mut pair)?;
    Ok(pair)
}

impl FlowPair {
    /// A pair of 0 x 0 flows and masks: a buffer for [`bidirectional_into`] to fill.
    pub fn empty() -> FlowPair {
        FlowPair {
            forward: FlowField::zeros(0, 0),
            backward: FlowField::zeros(0, 0),
            forward_masks: FlowMasks::empty(),
            backward_masks: FlowMasks::empty(),
        }
    }
}

/// [`bidirectional_with`] into `out`, reusing its 16 arrays where they already have the
/// frames' size: a stream of equally sized pairs that hands the same `FlowPair` back each time
/// allocates (and page-faults) no output memory. The internal pyramids and scratch buffers come
/// from a process-wide pool in every form. Every element of `out` is written; on error `out`
/// is left as it was or partly written.
pub fn bidirectional_into(
    a: &GrayF32,
    b: &GrayF32,
    opts: &FlowOptions,
    mopts: &MaskOptions,
    out: &mut FlowPair,
) -> Result<()> {
    opts.validate()?;
    mopts.validate()?;
    check_pair(a, b)?;
    let sc = scales_for(a.ncols(), a.nrows(), opts)?;
    let (pa, pb) = prepare_pair(a, b, sc, opts)?;
    let FlowPair {
        forward,
        backward,
        forward_masks,
        backward_masks,
    } = out;
    let pm = PairMatches::new(&pa, &pb, sc, opts);
    let ((fu, fv), (bu, bv)) = rayon::join(
        || coarse_direction(&pa, &pb, sc, opts, None, &pm, false),
        || coarse_direction(&pb, &pa, sc, opts, None, &pm, true),
    );
    if opts.full_res_iterations == 0 {
        // The masks in the same pass as the upsampling (`finish`).
        let (fc, bc) = (
            finish::CoarseFlow { u: &fu, v: &fv },
            finish::CoarseFlow { u: &bu, v: &bv },
        );
        let (w0, h0) = pa.dims[0];
        let f = (1u32 << sc.finest) as f32;
        rayon::join(
            || finish::finish_direction(&fc, &bc, w0, h0, f, mopts, forward, forward_masks),
            || finish::finish_direction(&bc, &fc, w0, h0, f, mopts, backward, backward_masks),
        );
    } else {
        rayon::join(
            || to_full(&pa, &pb, sc, opts, (&fu, &fv), forward),
            || to_full(&pb, &pa, sc, opts, (&bu, &bv), backward),
        );
        let (f, bk) = (&*forward, &*backward);
        rayon::join(
            || masks::compute_masks_into(f, bk, mopts, forward_masks),
            || masks::compute_masks_into(bk, f, mopts, backward_masks),
        );
    }
    pa.recycle();
    pb.recycle();
    for p in [fu, fv, bu, bv] {
        p.recycle();
    }
    Ok(())
}

#[cfg(test)]
mod tests;
