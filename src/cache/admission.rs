//! Which missed tiles get a block once the cache's ring has wrapped.
//!
//! A ring that overwrites its oldest blocks holds nothing a ray needs when the rays sweep, pass
//! after pass, over more tiles than it holds (each pass of a renderer's image, or its bounce
//! rays spread over the mesh): every tile is overwritten just before it is wanted again, and
//! every lookup pays for a fill that no one reads. So the cache remembers which tiles it
//! overwrote, and when (*ghosts*: per hash of a tile, the latest overwritten tile's 16-bit
//! fingerprint and the count of misses then; a table of a sixteenth of the limit, which
//! remembers many more tiles than the ring holds, so that it recognises a sweep many times
//! larger than the cache), and counts, over windows of misses, how many were of ghosts. Where
//! a quarter or more were, the cache is *pressed*: a miss then gets a block with probability
//! 1/[`PRESSED_ODDS`] (by a hash of the tile and the count of misses, a new draw each miss),
//! and the others are computed by their caller without being kept;
//! the blocks then live long enough to be read again, and about as many lookups hit as the
//! cache holds tiles of the sweep, where none did. A tile missed soon after it was overwritten
//! (within a sixteenth of the blocks the ring holds, in misses) was still in use: it gets its
//! block back, so that the few tiles most rays read stay however many others pass by. Where
//! few misses are of ghosts (under a sixteenth: tiles never cached, a view moved on), every
//! miss gets a block, as before the ring wrapped.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// While pressed, one miss in this many gets a block.
const PRESSED_ODDS: u64 = 16;

/// Misses in a window (a power of two).
const WINDOW: u64 = 512;

/// The share of the cache's limit its ghosts may take: one part in this many.
pub(super) const GHOST_SHARE: u64 = 16;

/// The cache's memory of the tiles it overwrote, and its pressure.
#[derive(Debug)]
pub(super) struct Admission {
    /// Per hash of a tile, the fingerprint (high 16 bits, never 0) of the last overwritten tile
    /// of that hash and the low 16 bits of `misses` when it was; allocated when the ring first
    /// wraps.
    ghosts: OnceLock<Box<[AtomicU32]>>,
    /// Entries of `ghosts` (a power of two).
    entries: u64,
    /// Misses counted since the ring first wrapped: the clock of the ghosts.
    misses: AtomicU64,
    /// Misses of ghosts in the current window.
    window_ghosts: AtomicU64,
    /// Whether the last window judged the cache pressed.
    pressed: AtomicBool,
    /// A ghost younger than this (in misses) was still in use when it was overwritten.
    recent: u64,
}

/// A 64-bit hash of a tile (Fibonacci, then mixed), from which its ghost entry and its
/// fingerprint are taken.
#[inline]
fn hash(tile: u64) -> u64 {
    let h = tile.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    h ^ h >> 29
}

impl Admission {
    /// Ghosts in at most `bytes` bytes (at least 64 of them), for a ring of `blocks` blocks.
    pub(super) fn new(bytes: u64, blocks: u64) -> Admission {
        let entries = (bytes / 4).max(64);
        Admission {
            ghosts: OnceLock::new(),
            entries: 1 << (63 - entries.leading_zeros()),
            misses: AtomicU64::new(0),
            window_ghosts: AtomicU64::new(0),
            pressed: AtomicBool::new(false),
            recent: (blocks / 16).clamp(16, 1 << 14),
        }
    }

    /// Bytes the ghosts take once allocated.
    pub(super) fn ghost_bytes(&self) -> u64 {
        self.entries * 4
    }

    /// The ghosts, allocated if they were not (the ring has wrapped: call only then); and
    /// whether this call allocated them.
    pub(super) fn ghosts(&self) -> (&[AtomicU32], bool) {
        let mut made = false;
        let g = self.ghosts.get_or_init(|| {
            made = true;
            (0..self.entries).map(|_| AtomicU32::new(0)).collect()
        });
        (g, made)
    }

    /// The entry and fingerprint (in the high 16 bits) of `tile`.
    #[inline]
    fn place(&self, tile: u64) -> (usize, u32) {
        let h = hash(tile);
        let fingerprint = ((h >> 48) as u32).max(1) << 16;
        ((h & (self.entries - 1)) as usize, fingerprint)
    }

    /// Remembers that `tile`'s block is overwritten now.
    pub(super) fn overwritten(&self, ghosts: &[AtomicU32], tile: u64) {
        let (at, fingerprint) = self.place(tile);
        let now = self.misses.load(Ordering::Relaxed) as u32 & 0xffff;
        ghosts[at].store(fingerprint | now, Ordering::Relaxed);
    }

    /// How many misses ago `tile` was overwritten, if it is a ghost (its entry names it,
    /// unless a tile hashed alike was overwritten since); `now` is the count of misses.
    fn ghost_age(&self, tile: u64, now: u64) -> Option<u64> {
        let (at, fingerprint) = self.place(tile);
        let e = self.ghosts.get()?[at].load(Ordering::Relaxed);
        (e & 0xffff_0000 == fingerprint).then(|| (now as u32).wrapping_sub(e) as u64 & 0xffff)
    }

    /// Whether a miss of `tile` gets a block; counts it, and the thread that closes a window
    /// judges the pressure.
    pub(super) fn admits(&self, tile: u64) -> bool {
        let now = self.misses.fetch_add(1, Ordering::Relaxed) + 1;
        let age = self.ghost_age(tile, now);
        if age.is_some() {
            self.window_ghosts.fetch_add(1, Ordering::Relaxed);
        }
        if now.is_multiple_of(WINDOW) {
            let ghosts = self.window_ghosts.swap(0, Ordering::Relaxed);
            if 4 * ghosts > WINDOW {
                self.pressed.store(true, Ordering::Relaxed);
            } else if 16 * ghosts < WINDOW {
                self.pressed.store(false, Ordering::Relaxed);
            }
        }
        !self.pressed.load(Ordering::Relaxed)
            || age.is_some_and(|a| a < self.recent)
            || hash(tile ^ now.wrapping_mul(0x2545_f491_4f6c_dd1d)).is_multiple_of(PRESSED_ODDS)
    }

    /// Whether the last window judged the cache pressed.
    #[cfg(test)]
    pub(super) fn pressed(&self) -> bool {
        self.pressed.load(Ordering::Relaxed)
    }
}
