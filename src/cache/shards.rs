//! Counters kept per thread: each thread adds to its own cache line, and a reader sums them,
//! so counting on a hot path never makes threads contend for one shared atomic.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// How many threads get a shard of their own; the others share one more (correct, only
/// slower).
const SHARDS: usize = 32;

/// One shard of `K` counters, alone on its cache lines.
#[derive(Debug)]
#[repr(align(128))]
struct Shard<const K: usize>([AtomicU64; K]);

impl<const K: usize> Default for Shard<K> {
    fn default() -> Self {
        Shard(std::array::from_fn(|_| AtomicU64::new(0)))
    }
}

/// `K` counters, sharded by thread.
#[derive(Debug)]
pub struct Shards<const K: usize> {
    shards: Box<[Shard<K>]>,
}

impl<const K: usize> Default for Shards<K> {
    fn default() -> Self {
        Shards {
            shards: (0..=SHARDS).map(|_| Shard::default()).collect(),
        }
    }
}

/// This thread's shard number, assigned on first use: the first [`SHARDS`] threads each own
/// one, later threads share the last.
#[inline]
fn shard_index() -> usize {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    thread_local! {
        static INDEX: usize = NEXT.fetch_add(1, Ordering::Relaxed).min(SHARDS);
    }
    INDEX.with(|i| *i)
}

impl<const K: usize> Shards<K> {
    /// Adds `values` to this thread's counters. A shard only its thread writes is added to by a
    /// plain load and store, without the locked instruction (and its fence) of `fetch_add`.
    #[inline]
    pub fn add(&self, values: [u64; K]) {
        let i = shard_index();
        let shard = &self.shards[i];
        if i < SHARDS {
            for (c, v) in shard.0.iter().zip(values) {
                c.store(c.load(Ordering::Relaxed).wrapping_add(v), Ordering::Relaxed);
            }
        } else {
            for (c, v) in shard.0.iter().zip(values) {
                c.fetch_add(v, Ordering::Relaxed);
            }
        }
    }

    /// The sums over all threads.
    pub fn sum(&self) -> [u64; K] {
        let mut total = [0; K];
        for s in self.shards.iter() {
            for (t, c) in total.iter_mut().zip(&s.0) {
                *t += c.load(Ordering::Relaxed);
            }
        }
        total
    }

    /// Sets every count back to zero (while no thread adds: an add under way may restore its
    /// shard's old count).
    pub fn reset(&self) {
        for s in self.shards.iter() {
            for c in &s.0 {
                c.store(0, Ordering::Relaxed);
            }
        }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        std::mem::size_of_val(&*self.shards)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_what_every_thread_added() {
        let s = Shards::<2>::default();
        std::thread::scope(|scope| {
            for t in 0..40u64 {
                let s = &s;
                scope.spawn(move || {
                    for _ in 0..1000 {
                        s.add([1, t]);
                    }
                });
            }
        });
        assert_eq!(s.sum(), [40_000, 1000 * (0..40).sum::<u64>()]);
        s.reset();
        assert_eq!(s.sum(), [0, 0]);
    }
}
