//! Temporal rigidity (eq. 18-19): static regions where the keyframes agree take the
//! keyframe-consistent value instead of a resampled one; `TemporalState` holds tiny changes.

use brushflow::flow::FlowField;
use brushflow::frame::RgbF32;
use brushflow::synth::{synthesize, Ablate, PairContext, SynthOptions, TemporalState};

fn texture(w: usize, h: usize, seed: u32) -> RgbF32 {
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(7);
    RgbF32::from_shape_fn((h, w, 3), |(y, x, c)| {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        let n = (s % 1000) as f32 / 1000.0;
        (0.3 + 0.2 * ((x as f32 * 0.3 + c as f32).sin() * (y as f32 * 0.2).cos()) + 0.3 * n)
            .clamp(0.0, 1.0)
    })
}

/// A static textured frame with a small square that moves 8 px; the flow of the static part
/// carries +-0.15 px of estimator noise.
fn scene() -> (RgbF32, RgbF32, FlowField, FlowField) {
    let (w, h) = (96, 64);
    let bg = texture(w, h, 3);
    let put = |x0: usize| {
        let mut img = bg.clone();
        for y in 20..36 {
            for x in x0..x0 + 16 {
                for c in 0..3 {
                    img[[y, x, c]] = 0.9 - 0.2 * c as f32;
                }
            }
        }
        img
    };
    let (i0, i1) = (put(10), put(18));
    let noise =
        |i: usize, k: usize| (((i * 2654435761 + k * 40503) % 1000) as f32 / 1000.0 - 0.5) * 0.3;
    let mut v01 = FlowField::zeros(w, h);
    let mut v10 = FlowField::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            v01.u[[y, x]] = noise(i, 1);
            v01.v[[y, x]] = noise(i, 2);
            v10.u[[y, x]] = noise(i, 3);
            v10.v[[y, x]] = noise(i, 4);
            if (20..36).contains(&y) && (10..26).contains(&x) {
                v01.u[[y, x]] = 8.0;
            }
            if (20..36).contains(&y) && (18..34).contains(&x) {
                v10.u[[y, x]] = -8.0;
            }
        }
    }
    (i0, i1, v01, v10)
}

fn static_error(out: &RgbF32, i0: &RgbF32) -> f32 {
    let (h, w, _) = out.dim();
    let mut s = 0f32;
    let mut n = 0;
    for y in 0..h {
        for x in 0..w {
            if (14..42).contains(&y) && (4..40).contains(&x) {
                continue;
            }
            for c in 0..3 {
                s += (out[[y, x, c]] - i0[[y, x, c]]).abs();
                n += 1;
            }
        }
    }
    s / n as f32 * 255.0
}

#[test]
fn rigidity_keeps_static_texture_from_being_resampled() {
    let (i0, i1, v01, v10) = scene();
    let on = SynthOptions::default();
    let off = SynthOptions {
        ablate: Ablate::parse("rigidity").unwrap(),
        ..SynthOptions::default()
    };
    let ctx_on = PairContext::new(&i0, &i1, &v01, &v10, None, &on).unwrap();
    let ctx_off = PairContext::new(&i0, &i1, &v01, &v10, None, &off).unwrap();
    for t in [0.25f32, 0.5, 0.75] {
        let e_on = static_error(&synthesize(&ctx_on, t, &on).unwrap(), &i0);
        let e_off = static_error(&synthesize(&ctx_off, t, &off).unwrap(), &i0);
        eprintln!("t={t}: static-region MAE {e_on:.3} with rigidity, {e_off:.3} without");
        assert!(e_off > 0.1, "test flow noise too small to matter ({e_off})");
        assert!(
            e_on < 0.5 * e_off,
            "rigidity did not steady the static region: {e_on} vs {e_off}"
        );
    }
}

#[test]
fn temporal_state_holds_tiny_changes_in_rigid_pixels() {
    let (i0, i1, v01, v10) = scene();
    let o = SynthOptions::default();
    let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &o).unwrap();
    let mut st = TemporalState::default();
    let mut first = i0.clone();
    st.apply(&ctx, &mut first);
    assert_eq!(first, i0, "the first frame passes unchanged");
    // A frame that differs from the previous one by less than the hold everywhere static.
    let mut next = i0.mapv(|v| (v + 0.5 / 255.0).min(1.0));
    st.apply(&ctx, &mut next);
    let held = static_error(&next, &i0);
    assert!(held < 0.1, "rigid pixels were not held: MAE {held}");
    // A large change passes through.
    let mut big = i0.mapv(|v| (v * 0.5).min(1.0));
    let want = big.clone();
    st.apply(&ctx, &mut big);
    assert_eq!(big, want);
}

/// `seed(k)` is `reset()` then `apply` on a copy of `k`: the frames after it are held alike,
/// also after a reset that keeps the buffer (the stream's per-pair restart), and a reset
/// forgets the last frame (the next frame passes unchanged).
#[test]
fn temporal_state_seed_equals_reset_and_apply() {
    let (i0, i1, v01, v10) = scene();
    let o = SynthOptions::default();
    let ctx = PairContext::new(&i0, &i1, &v01, &v10, None, &o).unwrap();
    let next = i0.mapv(|v| (v + 0.5 / 255.0).min(1.0));
    let (mut a, mut b) = (TemporalState::default(), TemporalState::default());
    for round in 0..3 {
        a.reset();
        let mut copy = i0.clone();
        a.apply(&ctx, &mut copy);
        b.seed(&i0);
        let (mut na, mut nb) = (next.clone(), next.clone());
        a.apply(&ctx, &mut na);
        b.apply(&ctx, &mut nb);
        assert_eq!(na, nb, "round {round}");
        assert_ne!(na, next, "round {round}: nothing was held");
    }
    b.reset();
    let mut after = next.clone();
    b.apply(&ctx, &mut after);
    assert_eq!(after, next, "a reset must forget the last frame");
}
