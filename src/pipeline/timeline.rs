//! The source timeline: held frames (dedup), timestamp jumps (cuts) and segments.
//!
//! Takes source frames in order and gives each one a [`Role`]: a distinct drawing (a keyframe,
//! possibly right after a timestamp jump that counts as a cut) or a held repeat of the drawing
//! before it. The `flow` stage then plans output times over every source interval as before, but
//! synthesizes them between the distinct drawings around them, at their true times, so
//! animation drawn on twos or threes moves on every output frame instead of stuttering.
//! [`Span`] describes a frame-exact part of a long source whose outputs, concatenated with
//! its neighbours', equal one whole run bit for bit. No paper equation lives here.
//!
//! The held-frame test ([`DedupOptions`]): both frames' BT.601 luma is averaged over
//! `block` x `block` tiles (a downscale that averages compression noise away), and frame B
//! repeats frame A when (1) the largest tile difference is below `tile_tol` (a small moving part,
//! a mouth or a blink, changes its tiles by far more), (2) the mean tile difference is below
//! `mean_tol`, and (3) the difference is not a coherent motion: a least-squares fit of one
//! global translation v to the tile difference (B - A = -grad(A) . v, on the tile grid) explains
//! less than `motion_max` of its energy. Test (3) is what keeps slow pans out: measured on the
//! dev paintings, a pan of 0.05 to 0.5 pixel per frame is explained at 0.57 to 0.61, while the
//! difference between two x264 (crf 28) encodings of the same frame is explained at < 0.01 and
//! has tiles up to 8.7/255 apart, mean < 0.14/255 (`tests/cli/users_dedup.rs` checks both). A
//! run (a drawing and its repeats) is deduplicated only when it spans at most `max_hold`
//! source frames and a different drawing follows it (not the end of the stream, not a timestamp
//! jump): longer runs are genuine still shots and stay as they are.
//!
//! Horizons (what makes [`Span`]s exact): a frame's role depends on at most `max_hold` frames
//! before and after it; a timestamp cut on the two frames around it; the in-betweens of a pair
//! only on that pair (the `composite` method's temporal rigidity restarts at every pair, seeded
//! with the pair's first keyframe, and the flow has no warm start). So a segment starting at
//! source frame N warms up on the [`Span::warmup`] = K frames before N (K = 2 `max_hold` + 1
//! = 9 with the defaults when dedup is on, 0 when it is off) and reads `max_hold` + 1 frames
//! past its end.

use std::collections::VecDeque;

use crate::frame::{Frame, Rational};
use crate::{Error, Result};

/// Options of the held-frame test (see the module docs). `Default`: 8x8 tiles, largest tile
/// difference < 12/255, mean < 0.3/255, translation-explained fraction < 0.25, runs of at most
/// 4 source frames (drawings on ones to fours).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DedupOptions {
    /// Tile side of the luma downscale, in pixels (>= 1).
    pub block: usize,
    /// Largest tile difference (in [0, 1] luma units) that still counts as held.
    pub tile_tol: f32,
    /// Largest mean tile difference that still counts as held.
    pub mean_tol: f32,
    /// Largest fraction of the difference a global translation may explain (0..1).
    pub motion_max: f32,
    /// Longest run (drawing plus repeats, in source frames) that is deduplicated, 2..=16.
    pub max_hold: usize,
}

impl Default for DedupOptions {
    fn default() -> Self {
        DedupOptions {
            block: 8,
            tile_tol: 12.0 / 255.0,
            mean_tol: 0.3 / 255.0,
            motion_max: 0.25,
            max_hold: 4,
        }
    }
}

impl DedupOptions {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if self.block == 0 || self.block > 64 {
            return Err(Error::OutOfRange {
                what: "dedup block",
                value: self.block.to_string(),
                min: "1".into(),
                max: "64".into(),
            });
        }
        if !(self.tile_tol.is_finite() && self.tile_tol >= 0.0 && self.tile_tol <= 1.0)
            || !(self.mean_tol.is_finite() && self.mean_tol >= 0.0 && self.mean_tol <= 1.0)
            || !(self.motion_max.is_finite() && (0.0..=1.0).contains(&self.motion_max))
        {
            return Err(Error::bad_option(
                "dedup",
                "tolerances and motion_max must be in 0 ..= 1",
            ));
        }
        if !(2..=16).contains(&self.max_hold) {
            return Err(Error::OutOfRange {
                what: "dedup max_hold",
                value: self.max_hold.to_string(),
                min: "2".into(),
                max: "16".into(),
            });
        }
        Ok(())
    }
}

/// Luma averaged over `block` x `block` tiles (edge tiles average what they cover).
#[derive(Clone, Debug, PartialEq)]
pub struct Signature {
    w: usize,
    h: usize,
    tiles: Vec<f32>,
}

impl Signature {
    /// The signature of a frame.
    pub fn of(frame: &Frame, block: usize) -> Signature {
        let (fw, fh) = frame.size();
        let b = block.max(1);
        let (w, h) = (fw.div_ceil(b), fh.div_ceil(b));
        let mut sum = vec![0f32; w * h];
        let mut cnt = vec![0u32; w * h];
        let raw = frame.rgb.as_raw();
        // RGBA frames are seen as the flow sees them: (premultiplied luma + alpha) / 2, so a
        // change of the alpha alone is a change.
        let alpha = frame.alpha.as_ref().map(|a| a.as_raw());
        for y in 0..fh {
            let ty = y / b;
            for x in 0..fw {
                let p = &raw[(y * fw + x) * 3..(y * fw + x) * 3 + 3];
                let mut l = 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32;
                if let Some(a) = alpha {
                    let a = a[y * fw + x] as f32;
                    l = 0.5 * (l * a / 255.0 + a);
                }
                let t = ty * w + x / b;
                sum[t] += l;
                cnt[t] += 1;
            }
        }
        let tiles = sum
            .iter()
            .zip(&cnt)
            .map(|(&s, &c)| s / (255.0 * c.max(1) as f32))
            .collect();
        Signature { w, h, tiles }
    }

    /// The held-test statistics against `o`: (largest tile difference, mean tile difference,
    /// fraction explained by a global translation); `None` when the sizes differ.
    pub fn distance(&self, o: &Signature) -> Option<(f32, f32, f32)> {
        if (self.w, self.h) != (o.w, o.h) || self.tiles.is_empty() {
            return None;
        }
        let (mut max, mut sum) = (0f32, 0f64);
        for (a, b) in self.tiles.iter().zip(&o.tiles) {
            let d = (a - b).abs();
            max = max.max(d);
            sum += d as f64;
        }
        let mean = (sum / self.tiles.len() as f64) as f32;
        Some((max, mean, self.explained(o)))
    }

    /// Fraction of the energy of `o - self` on the interior tiles that the best global
    /// translation explains (linearized: d = -(gx vx + gy vy), gradients of the mean image).
    fn explained(&self, o: &Signature) -> f32 {
        let (w, h) = (self.w, self.h);
        if w < 3 || h < 3 {
            return 0.0;
        }
        let m = |x: usize, y: usize| 0.5 * (self.tiles[y * w + x] + o.tiles[y * w + x]) as f64;
        let (mut xx, mut xy, mut yy, mut xd, mut yd, mut dd) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let gx = 0.5 * (m(x + 1, y) - m(x - 1, y));
                let gy = 0.5 * (m(x, y + 1) - m(x, y - 1));
                let d = (o.tiles[y * w + x] - self.tiles[y * w + x]) as f64;
                xx += gx * gx;
                xy += gx * gy;
                yy += gy * gy;
                xd += gx * d;
                yd += gy * d;
                dd += d * d;
            }
        }
        let det = xx * yy - xy * xy;
        if dd <= 0.0 || det <= 1e-18 * (xx + yy).max(1e-30) {
            return 0.0;
        }
        // The least-squares v makes the explained energy r^T G^-1 r, r = -(xd, yd).
        let e = (yy * xd * xd - 2.0 * xy * xd * yd + xx * yd * yd) / det;
        (e / dd).clamp(0.0, 1.0) as f32
    }
}

/// True when frame `b` repeats frame `a` under `opts` (see the module docs).
pub fn is_held(a: &Frame, b: &Frame, opts: &DedupOptions) -> bool {
    let (sa, sb) = (Signature::of(a, opts.block), Signature::of(b, opts.block));
    held_by(&sa, &sb, opts)
}

fn held_by(a: &Signature, b: &Signature, opts: &DedupOptions) -> bool {
    a.distance(b).is_some_and(|(max, mean, explained)| {
        max < opts.tile_tol && mean < opts.mean_tol && explained < opts.motion_max
    })
}

/// What a source frame is on the timeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// A distinct drawing: a keyframe. `cut_before`: the timestamp jump from the frame before
    /// it is larger than the gap limit, so nothing is interpolated across it.
    Distinct {
        /// A timestamp jump precedes this frame.
        cut_before: bool,
    },
    /// A repeat of the drawing before it: its output times are synthesized between the
    /// drawings around it.
    Held,
}

/// Assigns [`Role`]s to source frames in order. A drawing comes out as soon as it arrives;
/// its repeats wait (at most `max_hold` - 1 frames) until the run is settled.
pub struct Classifier {
    dedup: Option<DedupOptions>,
    gap: Option<Rational>,
    /// Repeats of the current drawing not yet resolved.
    pending: VecDeque<Frame>,
    /// Frames in the current run so far (the drawing and its repeats).
    run_len: usize,
    /// Signature and pts of the last frame seen.
    last: Option<(Option<Signature>, Rational)>,
    held: u64,
    cuts: u64,
}

impl Classifier {
    /// A classifier; `dedup: None` marks every frame distinct; `gap`: the largest timestamp
    /// step that is not a cut (`None`: never cut).
    pub fn new(dedup: Option<DedupOptions>, gap: Option<Rational>) -> Classifier {
        Classifier {
            dedup,
            gap,
            pending: VecDeque::new(),
            run_len: 0,
            last: None,
            held: 0,
            cuts: 0,
        }
    }

    /// Held repeats found so far.
    pub fn held(&self) -> u64 {
        self.held
    }

    /// Timestamp cuts found so far.
    pub fn cuts(&self) -> u64 {
        self.cuts
    }

    /// Takes the next frame; returns the frames resolved by it, in order.
    pub fn push(&mut self, frame: Frame) -> Vec<(Frame, Role)> {
        let sig = self.dedup.map(|d| Signature::of(&frame, d.block));
        let cut = match (&self.last, self.gap) {
            (Some((_, p)), Some(gap)) => frame.pts.checked_sub(*p).is_some_and(|step| step > gap),
            _ => false,
        };
        self.cuts += cut as u64;
        let same = match (&self.dedup, &self.last, &sig) {
            (Some(d), Some((Some(prev), _)), Some(s)) => !cut && held_by(prev, s, d),
            _ => false,
        };
        self.last = Some((sig, frame.pts));
        let max_hold = self.dedup.map_or(1, |d| d.max_hold);
        let mut out = Vec::new();
        if same {
            self.run_len += 1;
            if self.run_len > max_hold {
                // A still shot, not a held drawing: everything in it stays.
                self.flush_distinct(&mut out);
                out.push((frame, Role::Distinct { cut_before: false }));
            } else {
                self.pending.push_back(frame);
            }
            return out;
        }
        if cut {
            // A jump ends the run like the end of the stream: nothing is held across it.
            self.flush_distinct(&mut out);
        } else {
            // A new drawing ends the run: its repeats are held.
            self.held += self.pending.len() as u64;
            out.extend(self.pending.drain(..).map(|f| (f, Role::Held)));
        }
        self.run_len = 1;
        out.push((frame, Role::Distinct { cut_before: cut }));
        out
    }

    /// Ends the stream: the repeats still waiting are distinct (a run at the end has no next
    /// drawing to move towards).
    pub fn finish(&mut self) -> Vec<(Frame, Role)> {
        let mut out = Vec::new();
        self.flush_distinct(&mut out);
        out
    }

    fn flush_distinct(&mut self, out: &mut Vec<(Frame, Role)>) {
        out.extend(
            self.pending
                .drain(..)
                .map(|f| (f, Role::Distinct { cut_before: false })),
        );
    }
}

/// A frame-exact part of a source: it emits source frames `start .. start + frames` and every
/// in-between up to source frame `start + frames` (read, not emitted), so consecutive
/// segments' outputs concatenate to one whole run bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Span {
    /// First source frame emitted (0-based).
    pub start: u64,
    /// Number of source frames (and their intervals) emitted, >= 1.
    pub frames: u64,
}

impl Span {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        if self.frames == 0 {
            return Err(Error::bad_option("--frames", "0 is empty (expected >= 1)"));
        }
        self.start
            .checked_add(self.frames)
            .and_then(|e| e.checked_add(64))
            .ok_or_else(|| Error::Overflow("--start + --frames"))?;
        Ok(())
    }

    /// K, the frames before `start` read (not emitted) to warm up the carried state:
    /// 2 `max_hold` + 1 with dedup, 0 without (see the module docs).
    pub fn warmup(dedup: Option<&DedupOptions>) -> u64 {
        dedup.map(|d| 2 * d.max_hold as u64 + 1).unwrap_or(0)
    }

    /// Frames after the last emitted interval read to settle held runs: `max_hold` + 1 with
    /// dedup, 0 without (the frame `start + frames` itself is always read).
    pub fn lookahead(dedup: Option<&DedupOptions>) -> u64 {
        dedup.map(|d| d.max_hold as u64 + 1).unwrap_or(0)
    }

    /// The first source frame read.
    pub fn first_read(&self, dedup: Option<&DedupOptions>) -> u64 {
        self.start.saturating_sub(Self::warmup(dedup))
    }

    /// The last source frame read (inclusive).
    pub fn last_read(&self, dedup: Option<&DedupOptions>) -> u64 {
        self.start + self.frames + Self::lookahead(dedup)
    }

    /// True when the outputs of the source interval starting at frame `i` are emitted.
    pub fn emits(&self, i: u64) -> bool {
        i >= self.start && i - self.start < self.frames
    }
}

/// A source limited to the frames a [`Span`] reads (frames before are decoded and dropped;
/// reading stops after the last).
pub struct SegmentSource {
    inner: Box<dyn crate::io::Source>,
    first: u64,
    last: u64,
    next: u64,
    info: crate::io::StreamInfo,
}

impl SegmentSource {
    /// Wraps `inner` for `seg`.
    pub fn new(
        inner: Box<dyn crate::io::Source>,
        seg: &Span,
        dedup: Option<&DedupOptions>,
    ) -> SegmentSource {
        let (first, last) = (seg.first_read(dedup), seg.last_read(dedup));
        let mut info = inner.info().clone();
        info.frames = info.frames.map(|n| n.min(last + 1).saturating_sub(first));
        SegmentSource {
            inner,
            first,
            last,
            next: 0,
            info,
        }
    }
}

impl Iterator for SegmentSource {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Result<Frame>> {
        loop {
            if self.next > self.last {
                return None;
            }
            let item = self.inner.next()?;
            let i = self.next;
            self.next += 1;
            match item {
                Ok(f) if i < self.first => drop(f),
                other => return Some(other),
            }
        }
    }
}

impl crate::io::Source for SegmentSource {
    fn info(&self) -> &crate::io::StreamInfo {
        &self.info
    }

    fn depth(&self) -> u8 {
        self.inner.depth()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(i: u64, v: u8) -> Frame {
        let mut img = image::RgbImage::new(8, 8);
        for (x, _, p) in img.enumerate_pixels_mut() {
            *p = image::Rgb([v.wrapping_add(x as u8 * 20), v, v]);
        }
        Frame::new(i, Rational::from_int(i), img)
    }

    fn roles(values: &[u8], dedup: Option<DedupOptions>) -> Vec<Role> {
        let mut c = Classifier::new(dedup, None);
        let mut out = Vec::new();
        for (i, &v) in values.iter().enumerate() {
            out.extend(c.push(frame(i as u64, v)));
        }
        out.extend(c.finish());
        for (k, (f, _)) in out.iter().enumerate() {
            assert_eq!(f.index, k as u64, "frames come out in order");
        }
        out.into_iter().map(|(_, r)| r).collect()
    }

    const D: Role = Role::Distinct { cut_before: false };
    const H: Role = Role::Held;

    #[test]
    fn twos_are_held_long_runs_and_the_tail_are_not() {
        let d = Some(DedupOptions::default());
        assert_eq!(
            roles(&[0, 0, 50, 50, 100, 100, 150], d),
            [D, H, D, H, D, H, D]
        );
        // Five equal frames (longer than max_hold 4) are a still shot.
        assert_eq!(roles(&[0, 0, 0, 0, 0, 90], d), [D, D, D, D, D, D]);
        // A run at the end has no next drawing.
        assert_eq!(roles(&[0, 90, 90], d), [D, D, D]);
        assert_eq!(roles(&[0, 0, 90], None), [D, D, D]);
    }

    #[test]
    fn gap_is_a_cut_and_ends_runs() {
        let mut c = Classifier::new(Some(DedupOptions::default()), Some(Rational::from_int(2)));
        let mut out = Vec::new();
        for (i, pts) in [0u64, 1, 5, 6].into_iter().enumerate() {
            let mut f = frame(i as u64, 10);
            f.pts = Rational::from_int(pts);
            out.extend(c.push(f));
        }
        out.extend(c.finish());
        let r: Vec<Role> = out.into_iter().map(|(_, r)| r).collect();
        // 0 and 1 are equal but no drawing follows inside the timeline (a jump does): kept.
        assert_eq!(r, [D, D, Role::Distinct { cut_before: true }, D]);
        assert_eq!(c.cuts(), 1);
    }

    #[test]
    fn segment_ranges() {
        let s = Span {
            start: 20,
            frames: 10,
        };
        let d = DedupOptions::default();
        assert_eq!(s.first_read(Some(&d)), 11);
        assert_eq!(s.last_read(Some(&d)), 35);
        assert_eq!(s.first_read(None), 20);
        assert!(s.emits(20) && s.emits(29) && !s.emits(30) && !s.emits(19));
        assert!(Span {
            start: 0,
            frames: 0
        }
        .validate()
        .is_err());
    }
}
