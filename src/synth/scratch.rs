//! Recycled scratch buffers of the synthesis: every `synthesize` call needs about 25 MB of
//! per-pixel temporaries at 640x360 (splat accumulators, flows at t, the two candidates, the
//! selection weight). Allocating them afresh costs a page fault per 4 KiB page on every call
//! (the allocator hands such sizes back to the kernel), so they are taken from and given back to
//! small process-wide pools instead; a buffer comes back zero-filled with the requested length.
//! Any number of threads may synthesize at once (a pool that is empty just allocates).

use std::sync::Mutex;

/// Most buffers a pool keeps (enough for two concurrent `synthesize` calls).
const KEEP: usize = 16;

pub(crate) struct Pool<T>(Mutex<Vec<Vec<T>>>);

impl<T: Copy + Default> Pool<T> {
    const fn new() -> Self {
        Pool(Mutex::new(Vec::new()))
    }
    /// Some pooled buffer (preferably one of capacity >= `n`), or a new empty one.
    fn pop(&self, n: usize) -> Vec<T> {
        self.0
            .lock()
            .ok()
            .and_then(|mut p| {
                let k = p.iter().position(|b| b.capacity() >= n);
                k.map(|k| p.swap_remove(k)).or_else(|| p.pop())
            })
            .unwrap_or_default()
    }
    /// A zero-filled (`T::default()`) buffer of length `n`.
    pub fn take(&self, n: usize) -> Vec<T> {
        let mut v = self.pop(n);
        v.clear();
        v.resize(n, T::default());
        v
    }
    /// A buffer of length `n` holding whatever values it held before (zeros where it grew), for
    /// outputs that the caller overwrites completely: saves the zero fill.
    pub fn take_dirty(&self, n: usize) -> Vec<T> {
        let mut v = self.pop(n);
        if v.len() >= n {
            v.truncate(n);
        } else {
            v.resize(n, T::default());
        }
        v
    }
    /// Returns a buffer to the pool (dropped when the pool is full).
    pub fn give(&self, v: Vec<T>) {
        if let Ok(mut p) = self.0.lock() {
            if p.len() < KEEP {
                p.push(v);
            }
        }
    }
}

/// Scalar fields (weights, magnitudes, coverage).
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
}
