//! Recycled scratch buffers, the one pool of the library: a fresh multi-megabyte allocation
//! costs a page fault per 4 KiB page on every call (the allocator hands such sizes back to the
//! kernel), so the stages take their per-pixel temporaries (pyramids, gradients, flows at t,
//! splat accumulators, candidates) from these process-wide pools and give them back when a call
//! is done. Repeated calls on frames of one size then reuse the same memory. Any number of
//! threads may take at once (a pool that has nothing that fits just allocates).

use std::sync::Mutex;

/// Most buffers a pool keeps.
const KEEP: usize = 128;
/// Most bytes a pool keeps over all its buffers.
const KEEP_BYTES: usize = 512 << 20;

/// A pool of `Vec<T>` buffers.
pub(crate) struct Pool<T>(Mutex<Vec<Vec<T>>>);

impl<T: Copy + Default> Pool<T> {
    const fn new() -> Self {
        Pool(Mutex::new(Vec::new()))
    }

    /// The smallest pooled buffer of capacity >= `n`, if any.
    fn pop(&self, n: usize) -> Option<Vec<T>> {
        let mut p = self.0.lock().ok()?;
        let k = p
            .iter()
            .enumerate()
            .filter(|(_, b)| b.capacity() >= n)
            .min_by_key(|(_, b)| b.capacity())
            .map(|(k, _)| k)?;
        Some(p.swap_remove(k))
    }

    /// A zero-filled (`T::default()`) buffer of length `n`.
    pub fn take(&self, n: usize) -> Vec<T> {
        match self.pop(n) {
            Some(mut v) => {
                v.clear();
                v.resize(n, T::default());
                v
            }
            None => vec![T::default(); n],
        }
    }

    /// A buffer of length `n` holding whatever values it held before (zeros where it grew), for
    /// outputs that the caller overwrites completely: saves the zero fill.
    pub fn take_dirty(&self, n: usize) -> Vec<T> {
        match self.pop(n) {
            Some(mut v) => {
                if v.len() >= n {
                    v.truncate(n);
                } else {
                    v.resize(n, T::default());
                }
                v
            }
            None => vec![T::default(); n],
        }
    }

    /// Returns a buffer to the pool (dropped when it is empty or the pool is full).
    pub fn give(&self, v: Vec<T>) {
        if v.capacity() == 0 {
            return;
        }
        if let Ok(mut p) = self.0.lock() {
            let held: usize = p.iter().map(|q| q.capacity()).sum();
            if p.len() < KEEP && (held + v.capacity()) * std::mem::size_of::<T>() <= KEEP_BYTES {
                p.push(v);
            }
        }
    }
}

/// Scalar planes (luma, gradients, flow components, weights, coverage).
pub(crate) static F1: Pool<f32> = Pool::new();
/// 2-vector fields (flows at t).
pub(crate) static F2: Pool<[f32; 2]> = Pool::new();
/// 4-vector fields (splat accumulators, padded RGB candidates).
pub(crate) static F4: Pool<[f32; 4]> = Pool::new();

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taken_buffers_are_zeroed_and_sized() {
        let p: Pool<f32> = Pool::new();
        let mut a = p.take(10);
        a.iter_mut().for_each(|v| *v = 3.0);
        p.give(a);
        let b = p.take(7);
        assert_eq!(b.len(), 7);
        assert!(b.iter().all(|&v| v == 0.0));
        let c = p.take(20);
        assert_eq!(c.len(), 20);
        assert!(c.iter().all(|&v| v == 0.0));
        p.give(c);
        let d = p.take_dirty(15);
        assert_eq!(d.len(), 15);
    }

    #[test]
    fn the_smallest_buffer_that_fits_is_reused() {
        let p: Pool<f32> = Pool::new();
        p.give(Vec::with_capacity(100));
        p.give(Vec::with_capacity(10));
        p.give(Vec::with_capacity(50));
        assert_eq!(p.take(40).capacity(), 50);
        assert_eq!(p.take(5).capacity(), 10);
        // Nothing left that fits 200: a new buffer; the 100 stays pooled.
        assert_eq!(p.take(200).len(), 200);
        assert_eq!(p.take_dirty(60).capacity(), 100);
    }

    #[test]
    fn the_pool_keeps_at_most_its_byte_cap() {
        let p: Pool<[f32; 4]> = Pool::new();
        let per = KEEP_BYTES / 16 / 3 + 1;
        for _ in 0..3 {
            p.give(Vec::with_capacity(per));
        }
        assert_eq!(p.0.lock().unwrap().len(), 2);
    }
}
