//! Stage \[A\]: stroke analysis (paper section II.A, eq. 1-8).
//!
//! Takes one RGB working frame, gives its [`StrokeFields`]: the adaptive Canny edge map E
//! (eq. 1-3), the Bezier contour set C (eq. 4), the structure-tensor direction field D with its
//! coherence (eq. 5), the thickness field T (exact Euclidean distance transform), the local
//! variance and entropy of the Lab lightness (eq. 6-7) and the transparency alpha and density rho
//! (eq. 8). [`analyze`] computes all of them in one call; [`edges_and_contours`] computes only
//! E and C (what the synthesis stage needs for a generated frame). The building blocks are public
//! for reuse: [`gaussian_blur`], [`sobel`], [`canny`], [`trace_contours`], [`fit_bezier`],
//! [`rasterize_contours`], [`edt`], [`structure_tensor`], [`lab_l`]. Each fast kernel has a
//! plain per-pixel twin in [`mod@reference`] that the tests compare it with.
//!
//! Coordinates: x = column, y = row (down), pixel centres at integer positions; angles in
//! radians in that frame. Data parallel work runs on the current rayon pool (call inside
//! `pool.install(..)` to use a pool of your own). Hot loops pick an AVX2 variant at run time
//! when the CPU has it (`CpuLevel::detect`). The `tool` module implements `brushflow analyze`.

use std::time::Instant;

use ndarray::Array2;

use crate::cpu::CpuLevel;
use crate::frame::RgbF32;
use crate::scratch::F1;
use crate::{Error, Result};

mod bezier;
mod canny;
mod contour;
mod edt;
mod filter;
pub mod reference;
mod tensor;
mod texture;
pub mod tool;

pub use bezier::{fit_bezier, fit_bezier_stats, rasterize_contours, FitStats};
pub use canny::{canny, canny_at, CannyThresholds};
pub use contour::trace_contours;
pub use edt::edt;
pub use filter::{gaussian_blur, gaussian_blur_at, gaussian_kernel, gray, lab_l, sobel};
pub use tensor::{direction_coherence, fast_atan2, structure_tensor, StructureTensor};
pub use texture::fast_exp;

/// A cubic Bezier segment, control points P0..P3 as (x, y) in pixels (eq. 4).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubicBezier {
    pub p: [[f32; 2]; 4],
}

/// A traced contour: a chain of cubic Bezier segments, end of one = start of the next.
#[derive(Clone, Debug, PartialEq)]
pub struct Contour {
    pub segments: Vec<CubicBezier>,
    /// True when the chain is a loop (last segment ends at the first one's start).
    pub closed: bool,
}

/// All stroke fields of one frame. Every array has shape (height, width).
#[derive(Clone, Debug)]
pub struct StrokeFields {
    pub width: usize,
    pub height: usize,
    /// Binary edge map E (1 = edge) from adaptive Canny.
    pub edges: Array2<u8>,
    /// Bezier contour set C.
    pub contours: Vec<Contour>,
    /// Direction field D: angle in radians of the dominant (stroke-crossing) gradient direction,
    /// in (-pi/2, pi/2] (an orientation: theta and theta + pi are the same), x right, y down;
    /// D = (cos theta, sin theta). 0 where the coherence is 0.
    pub direction: Array2<f32>,
    /// Structure-tensor coherence (l1 - l2) / (l1 + l2), 0 where flat.
    pub coherence: Array2<f32>,
    /// Thickness field T (Euclidean distance transform of the stroke mask), pixels: the stroke
    /// mask is every non-edge pixel, so T is the exact distance to the nearest edge pixel (0 on
    /// edges, the image diagonal when the frame has no edge at all).
    pub thickness: Array2<f32>,
    /// Local variance of Lab L (eq. 6), with L = L* / 100 in [0, 1].
    pub variance: Array2<f32>,
    /// Local Shannon entropy H of the gray-level histogram (eq. 7), bits.
    pub entropy: Array2<f32>,
    /// Transparency alpha = sigmoid(kappa1 (sigma - tau1)) (eq. 8).
    pub alpha: Array2<f32>,
    /// Density rho = H / H_max * alpha (eq. 8).
    pub density: Array2<f32>,
}

/// Parameters of the stroke analysis. Plain data with a documented [`Default`]; checked by
/// [`StrokeOptions::validate`] before any work starts.
#[derive(Clone, Debug, PartialEq)]
pub struct StrokeOptions {
    /// Standard deviation sigma of the Gaussian of eq. 1, pixels. Default 1.4: the classic Canny
    /// value; it removes JPEG/h264 block noise and canvas grain at 640x360 while keeping edges of
    /// strokes 3 px apart separate.
    pub gaussian_sigma: f32,
    /// k of T_high = mu_M + k sigma_M (mu_M, sigma_M over the gradient magnitude of all pixels).
    /// Default 1.0: on the dev paintings, anime and Sintel frames this keeps the stroke and
    /// object outlines and drops the weak canvas texture (see the report / analyze images).
    pub canny_k: f32,
    /// T_low = low_ratio * T_high. Default 0.4, the usual 2:5 Canny hysteresis ratio: weak edges
    /// continue a strong one through soft parts of a stroke outline.
    pub low_ratio: f32,
    /// Floor of T_high in raw Sobel units (eq. 2 is unnormalized: a smoothed step of height 1
    /// peaks near 2.3). Default 0.05 (a step of about 5 gray levels): keeps a flat or noise-only
    /// image from turning its noise into edges, since mu + k sigma alone scales with the noise.
    pub min_high_threshold: f32,
    /// Chains with fewer pixels are not vectorized (specks and junction stubs). Default 5.
    pub min_chain_points: usize,
    /// Maximum point-to-curve distance of the Bezier fit, pixels. Default 1.0: the pixel grid's
    /// own uncertainty; smaller only follows the staircase of the raster edge.
    pub bezier_tolerance: f32,
    /// Standard deviation of the Gaussian window w of the structure tensor (eq. 5), pixels.
    /// Default 2.0 (a 13 px window): wide enough to average the two flanks of a thin stroke into
    /// one orientation, narrow enough to follow the curvature of a brush stroke.
    pub tensor_sigma: f32,
    /// Side of the square window of the local variance and entropy (eq. 6-7), odd, pixels.
    /// Default 9: 81 samples per window, enough for a 32-bin histogram to tell texture from a
    /// flat wash, and about the width of one brush stroke at 640x360.
    pub window: usize,
    /// kappa1 of eq. 8, the steepness of alpha over the local standard deviation of L* / 100.
    /// Default 60: alpha goes from 0.1 to 0.9 over a 0.073 (7 L*) change of the local spread.
    pub kappa1: f32,
    /// tau1 of eq. 8, the local standard deviation of L* / 100 at which alpha = 0.5.
    /// Default 0.04 (4 L*): flat washes and compression noise (< 1-2 L*) stay transparent,
    /// painted texture (typically 5-15 L*) becomes opaque.
    pub tau1: f32,
    /// Number of gray levels of the entropy histogram (eq. 7); H_max = log2(bins). Default 16
    /// (levels 6.25 L* apart): a 9x9 window holds 81 samples, about 5 per level, so the
    /// histogram estimate of H is far less biased than with 32 or more levels (and each window
    /// sum costs half as much).
    pub entropy_bins: usize,
    /// Largest accepted frame (width * height). Default 2^25 (about 8K UHD).
    pub max_pixels: usize,
    /// Which kernel forms run. Default [`CpuLevel::detect`]; `CpuLevel::Reference` runs the
    /// plain-Rust twins (what the tests compare the fast forms with).
    pub cpu: CpuLevel,
}

impl Default for StrokeOptions {
    fn default() -> Self {
        StrokeOptions {
            gaussian_sigma: 1.4,
            canny_k: 1.0,
            low_ratio: 0.4,
            min_high_threshold: 0.05,
            min_chain_points: 5,
            bezier_tolerance: 1.0,
            tensor_sigma: 2.0,
            window: 9,
            kappa1: 60.0,
            tau1: 0.04,
            entropy_bins: 16,
            max_pixels: 1 << 25,
            cpu: CpuLevel::detect(),
        }
    }
}

impl StrokeOptions {
    /// Preset for detailed line art: less smoothing and a lower threshold (more, finer edges).
    pub fn fine() -> Self {
        StrokeOptions {
            gaussian_sigma: 1.0,
            canny_k: 0.5,
            window: 7,
            ..Self::default()
        }
    }

    /// Preset for noisy or heavily textured footage: more smoothing, only the strongest edges.
    pub fn coarse() -> Self {
        StrokeOptions {
            gaussian_sigma: 2.0,
            canny_k: 1.5,
            tensor_sigma: 3.0,
            window: 11,
            ..Self::default()
        }
    }

    /// Checks every parameter; the error names the field, its value and the allowed range.
    pub fn validate(&self) -> Result<()> {
        fn check(ok: bool, name: &str, value: String, range: &str) -> Result<()> {
            if ok {
                Ok(())
            } else {
                Err(Error::bad_option(
                    "stroke options",
                    format!("invalid {name} {value} (expected {range})"),
                ))
            }
        }
        let f = |v: f32| v.is_finite();
        check(
            f(self.gaussian_sigma) && self.gaussian_sigma > 0.0 && self.gaussian_sigma <= 20.0,
            "gaussian_sigma",
            self.gaussian_sigma.to_string(),
            "> 0, <= 20",
        )?;
        check(
            f(self.canny_k) && (-10.0..=50.0).contains(&self.canny_k),
            "canny_k",
            self.canny_k.to_string(),
            ">= -10, <= 50",
        )?;
        check(
            f(self.low_ratio) && self.low_ratio > 0.0 && self.low_ratio <= 1.0,
            "low_ratio",
            self.low_ratio.to_string(),
            "> 0, <= 1",
        )?;
        check(
            f(self.min_high_threshold) && self.min_high_threshold >= 0.0,
            "min_high_threshold",
            self.min_high_threshold.to_string(),
            ">= 0, finite",
        )?;
        check(
            self.min_chain_points >= 2,
            "min_chain_points",
            self.min_chain_points.to_string(),
            ">= 2",
        )?;
        check(
            f(self.bezier_tolerance)
                && self.bezier_tolerance > 0.0
                && self.bezier_tolerance <= 100.0,
            "bezier_tolerance",
            self.bezier_tolerance.to_string(),
            "> 0, <= 100",
        )?;
        check(
            f(self.tensor_sigma) && self.tensor_sigma >= 0.0 && self.tensor_sigma <= 20.0,
            "tensor_sigma",
            self.tensor_sigma.to_string(),
            ">= 0, <= 20",
        )?;
        check(
            self.window % 2 == 1 && (1..=63).contains(&self.window),
            "window",
            self.window.to_string(),
            "odd, >= 1, <= 63",
        )?;
        check(
            f(self.kappa1) && self.kappa1 > 0.0,
            "kappa1",
            self.kappa1.to_string(),
            "> 0, finite",
        )?;
        check(f(self.tau1), "tau1", self.tau1.to_string(), "finite")?;
        check(
            (2..=256).contains(&self.entropy_bins),
            "entropy_bins",
            self.entropy_bins.to_string(),
            ">= 2, <= 256",
        )?;
        check(
            self.max_pixels >= 1,
            "max_pixels",
            self.max_pixels.to_string(),
            ">= 1",
        )?;
        Ok(())
    }
}

/// Wall time of one analysis step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepTiming {
    /// Step name (`gray`, `gaussian`, `sobel`, `canny`, `trace`, `bezier`, `tensor`, `edt`,
    /// `lab`, `variance`, `entropy`, `alpha_density`).
    pub step: &'static str,
    /// Milliseconds.
    pub ms: f64,
}

/// What one [`analyze_with_report`] call measured besides the fields themselves.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AnalysisReport {
    /// The Canny thresholds used (zeros for an empty image).
    pub thresholds: Option<CannyThresholds>,
    /// Number of contours in C.
    pub contour_count: usize,
    /// Number of Bezier segments over all contours.
    pub segment_count: usize,
    /// Number of traced chain points that were fitted.
    pub fitted_points: usize,
    /// Mean distance (px) from the fitted points to their curve at their parameter.
    pub mean_fit_error: f64,
    /// Largest such distance (px).
    pub max_fit_error: f32,
    /// Per-step wall times, in execution order.
    pub timings: Vec<StepTiming>,
    /// Total wall time (ms).
    pub total_ms: f64,
}

/// E and C only: the edge map and its Bezier contours.
#[derive(Clone, Debug)]
pub struct EdgeContours {
    /// Binary edge map (1 = edge), (height, width).
    pub edges: Array2<u8>,
    /// Bezier contour set.
    pub contours: Vec<Contour>,
    /// Canny thresholds used.
    pub thresholds: CannyThresholds,
}

/// Local variance (eq. 6) of a plane over a clipped `window` x `window` box (odd window).
pub fn local_variance(l: &crate::frame::GrayF32, window: usize) -> Result<crate::frame::GrayF32> {
    check_window(window)?;
    let (h, w) = l.dim();
    let v = texture::local_variance(&filter::plane_slice(l), w, h, window);
    Ok(Array2::from_shape_vec((h, w), v).expect("shape matches"))
}

/// Local Shannon entropy (eq. 7, bits) of a [0, 1] plane with `bins` gray levels over a clipped
/// `window` x `window` box (odd window).
pub fn local_entropy(
    l: &crate::frame::GrayF32,
    window: usize,
    bins: usize,
) -> Result<crate::frame::GrayF32> {
    check_window(window)?;
    if !(2..=256).contains(&bins) {
        return Err(Error::bad_option(
            "local_entropy",
            format!("invalid bins {bins} (expected >= 2, <= 256)"),
        ));
    }
    let (h, w) = l.dim();
    let v = texture::local_entropy(&filter::plane_slice(l), w, h, window, bins);
    Ok(Array2::from_shape_vec((h, w), v).expect("shape matches"))
}

fn check_window(window: usize) -> Result<()> {
    if window % 2 == 1 && window <= 63 {
        Ok(())
    } else {
        Err(Error::bad_option(
            "window",
            format!("{window} (expected odd, >= 1, <= 63)"),
        ))
    }
}

/// Shape checks shared by the entry points: (h, w) of a 3-channel image within the limit.
fn check_image(img: &RgbF32, opts: &StrokeOptions) -> Result<(usize, usize)> {
    opts.validate()?;
    let (h, w, c) = img.dim();
    if c != 3 {
        return Err(Error::mismatch(
            "stroke analysis",
            format!("image has {c} channels (expected 3, RGB)"),
        ));
    }
    if w.checked_mul(h).is_none_or(|n| n > opts.max_pixels) {
        return Err(Error::frame_size(
            "stroke analysis",
            w,
            h,
            format!("is over the limit of {} pixels", opts.max_pixels),
        ));
    }
    Ok((h, w))
}

/// Turns traced chains into Bezier contours (chains shorter than `min_chain_points` dropped),
/// in parallel; returns the contours and the fit statistics.
fn vectorize(chains: &[Vec<[f32; 2]>], opts: &StrokeOptions) -> (Vec<Contour>, FitStats) {
    use rayon::prelude::*;
    let fitted: Vec<(Contour, FitStats)> = chains
        .par_iter()
        .filter(|c| c.len() >= opts.min_chain_points)
        .map(|c| {
            let closed = c.len() >= 4 && c.first() == c.last();
            let (segments, st) = fit_bezier_stats(c, opts.bezier_tolerance);
            (Contour { segments, closed }, st)
        })
        .filter(|(c, _)| !c.segments.is_empty())
        .collect();
    let mut total = FitStats::default();
    let mut contours = Vec::with_capacity(fitted.len());
    for (c, st) in fitted {
        total.points += st.points;
        total.error_sum += st.error_sum;
        total.error_max = total.error_max.max(st.error_max);
        contours.push(c);
    }
    (contours, total)
}

/// Adaptive Canny edges and their Bezier contours only (steps 1-2 of [`analyze`]).
pub fn edges_and_contours(img: &RgbF32, opts: &StrokeOptions) -> Result<EdgeContours> {
    let (h, w) = check_image(img, opts)?;
    let g = filter::gray_slice(img.view());
    let smooth =
        filter::convolve_separable(&g, w, h, &gaussian_kernel(opts.gaussian_sigma), opts.cpu);
    let (gx, gy) = filter::sobel_slices(&smooth, w, h);
    let (edges, thresholds) = canny::canny_from_gradients(&gx, &gy, w, h, opts);
    let chains = contour::trace_slice(&edges, w, h);
    let (contours, _) = vectorize(&chains, opts);
    Ok(EdgeContours {
        edges: Array2::from_shape_vec((h, w), edges).expect("shape matches"),
        contours,
        thresholds,
    })
}

/// All stroke fields of one frame (see [`StrokeFields`]); `img` is (h, w, 3) RGB in [0, 1].
///
/// After the shared gray / Gaussian / Sobel steps, the geometric branch (Canny, tracing, Bezier
/// fit, EDT, partly sequential) and the texture branch (structure tensor, Lab, variance,
/// entropy, alpha / density) run side by side with `rayon::join`, so the sequential parts of one
/// overlap the parallel work of the other. A 0-pixel, 1-pixel or constant image gives a valid
/// result with no edges and no contours (thickness is then the image diagonal everywhere: no
/// stroke boundary within the frame).
pub fn analyze(img: &RgbF32, opts: &StrokeOptions) -> Result<StrokeFields> {
    analyze_impl(img, opts, true).map(|(f, _)| f)
}

/// [`analyze`] plus contour statistics and the wall time of every step. The steps run one after
/// the other here (no branch overlap), so each time is that step's own; the fields are identical
/// to [`analyze`]'s.
pub fn analyze_with_report(
    img: &RgbF32,
    opts: &StrokeOptions,
) -> Result<(StrokeFields, AnalysisReport)> {
    analyze_impl(img, opts, false)
}

/// Records the wall time of consecutive steps.
struct Laps {
    clock: Instant,
    timings: Vec<StepTiming>,
}

impl Laps {
    fn new() -> Self {
        Laps {
            clock: Instant::now(),
            timings: Vec::with_capacity(12),
        }
    }
    fn lap(&mut self, step: &'static str) {
        let now = Instant::now();
        self.timings.push(StepTiming {
            step,
            ms: (now - self.clock).as_secs_f64() * 1e3,
        });
        self.clock = now;
    }
}

/// Output of the geometric branch: edges, contours, fit statistics, thickness.
struct Geometry {
    edges: Vec<u8>,
    thresholds: CannyThresholds,
    contours: Vec<Contour>,
    fit: FitStats,
    thickness: Vec<f32>,
}

/// Output of the texture branch.
struct Texture {
    direction: Vec<f32>,
    coherence: Vec<f32>,
    variance: Vec<f32>,
    entropy: Vec<f32>,
    alpha: Vec<f32>,
    density: Vec<f32>,
}

fn geometry_branch(
    gx: &[f32],
    gy: &[f32],
    w: usize,
    h: usize,
    opts: &StrokeOptions,
    laps: &mut Laps,
) -> Geometry {
    let (edges, thresholds) = canny::canny_from_gradients(gx, gy, w, h, opts);
    laps.lap("canny");
    let chains = contour::trace_slice(&edges, w, h);
    laps.lap("trace");
    let (contours, fit) = vectorize(&chains, opts);
    laps.lap("bezier");
    let stroke_mask: Vec<u8> = edges.iter().map(|&e| (e == 0) as u8).collect();
    let diag = ((w * w + h * h) as f32).sqrt();
    let mut thickness = edt::edt_slice(&stroke_mask, w, h, opts.cpu);
    thickness.iter_mut().for_each(|t| *t = t.min(diag));
    laps.lap("edt");
    Geometry {
        edges,
        thresholds,
        contours,
        fit,
        thickness,
    }
}

fn texture_branch(
    img: &RgbF32,
    gx: &[f32],
    gy: &[f32],
    w: usize,
    h: usize,
    opts: &StrokeOptions,
    laps: &mut Laps,
) -> Texture {
    let (jxx, jxy, jyy) = tensor::tensor_slices(gx, gy, w, h, opts.tensor_sigma, opts.cpu);
    let (direction, coherence) = tensor::direction_slices(&jxx, &jxy, &jyy, opts.cpu);
    for p in [jxx, jxy, jyy] {
        F1.give(p);
    }
    laps.lap("tensor");
    let l = filter::lab_l_slice(img.view(), opts.cpu);
    laps.lap("lab");
    let variance = texture::local_variance(&l, w, h, opts.window);
    laps.lap("variance");
    let entropy = texture::local_entropy(&l, w, h, opts.window, opts.entropy_bins);
    F1.give(l);
    laps.lap("entropy");
    let (alpha, density) = texture::alpha_density(
        &variance,
        &entropy,
        opts.kappa1,
        opts.tau1,
        opts.entropy_bins,
        opts.cpu,
    );
    laps.lap("alpha_density");
    Texture {
        direction,
        coherence,
        variance,
        entropy,
        alpha,
        density,
    }
}

fn analyze_impl(
    img: &RgbF32,
    opts: &StrokeOptions,
    overlap: bool,
) -> Result<(StrokeFields, AnalysisReport)> {
    let (h, w) = check_image(img, opts)?;
    let t_all = Instant::now();
    let mut laps = Laps::new();
    let g = filter::gray_slice(img.view());
    laps.lap("gray");
    let smooth =
        filter::convolve_separable(&g, w, h, &gaussian_kernel(opts.gaussian_sigma), opts.cpu);
    F1.give(g);
    laps.lap("gaussian");
    let (gx, gy) = filter::sobel_slices(&smooth, w, h);
    F1.give(smooth);
    laps.lap("sobel");
    let (geo, tex) = if overlap {
        let (mut la, mut lb) = (Laps::new(), Laps::new());
        let (geo, tex) = rayon::join(
            || geometry_branch(&gx, &gy, w, h, opts, &mut la),
            || texture_branch(img, &gx, &gy, w, h, opts, &mut lb),
        );
        laps.timings.extend(la.timings);
        laps.timings.extend(lb.timings);
        (geo, tex)
    } else {
        let geo = geometry_branch(&gx, &gy, w, h, opts, &mut laps);
        let tex = texture_branch(img, &gx, &gy, w, h, opts, &mut laps);
        (geo, tex)
    };
    F1.give(gx);
    F1.give(gy);
    let mk = |v: Vec<f32>| Array2::from_shape_vec((h, w), v).expect("shape matches");
    let fit = geo.fit;
    let segment_count = geo.contours.iter().map(|c| c.segments.len()).sum();
    let report = AnalysisReport {
        thresholds: Some(geo.thresholds),
        contour_count: geo.contours.len(),
        segment_count,
        fitted_points: fit.points,
        mean_fit_error: if fit.points > 0 {
            fit.error_sum / fit.points as f64
        } else {
            0.0
        },
        max_fit_error: fit.error_max,
        timings: laps.timings,
        total_ms: t_all.elapsed().as_secs_f64() * 1e3,
    };
    let fields = StrokeFields {
        width: w,
        height: h,
        edges: Array2::from_shape_vec((h, w), geo.edges).expect("shape matches"),
        contours: geo.contours,
        direction: mk(tex.direction),
        coherence: mk(tex.coherence),
        thickness: mk(geo.thickness),
        variance: mk(tex.variance),
        entropy: mk(tex.entropy),
        alpha: mk(tex.alpha),
        density: mk(tex.density),
    };
    Ok((fields, report))
}
