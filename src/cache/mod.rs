//! The tile cache: grid-vertex heights of tiles of cells (the regions the walk steps through),
//! filled on first use and kept within a byte limit, shared by every thread tracing the mesh.
//!
//! After Embree's tessellation cache (Benthin, Woop, Nießner, Selgrad & Wald, "Efficient Ray
//! Tracing of Subdivision Surfaces using Tessellation Caching", HPG 2015):
//! - one arena of `limit` bytes, cut into a ring of segments allocated on first use, in which
//!   tiles are bump-allocated one after another; when the ring is full, allocation wraps around
//!   and overwrites the oldest segment's tiles;
//! - a table of 64-bit atomic tags, one per tile (or, when the mesh has more tiles than the
//!   table has room for, a group of eight slots per hash of tiles, eight-way associative:
//!   tiles hashed alike and all in use would otherwise evict each other on every lookup),
//!   allocated a page at a time when a tile of the page is
//!   first filled (so a large mesh of which rays reach a corner pays for that corner's tags),
//!   each the *virtual* offset of the tile's block: a count
//!   of words allocated since the cache was made, which serves as the epoch (a block at virtual
//!   offset `v` is still intact as long as allocation has not gone past `v + arena`);
//! - lookups take no lock: read the tag and the block's header (which must name the tile and
//!   the length asked for), load the words wanted (copied out, or read in place through
//!   [`Found`]), then check that allocation has not lapped the block since (so a lookup never
//!   returns another tile's data, or data being overwritten);
//! - one thread fills a missing tile, under a try-lock in its tag; others asking meanwhile
//!   compute what they need themselves rather than wait;
//! - a filler writes its block only if no thread of the segment's previous lap is still
//!   writing there and no one has begun its next lap (one lap at a time writes a segment, its
//!   writers counted); if
//!   one may be, it keeps its values to itself, so a slow writer never overwrites a newer block.
//! - once the ring has wrapped, a miss gets a block only as `admission` says: every miss while
//!   few misses are of tiles the ring recently overwrote, one in sixteen (and the tiles
//!   overwritten moments ago) while most are, so that rays sweeping over more tiles than the
//!   cache holds still find some of them, instead of each tile being overwritten just before
//!   it is wanted again. A miss not kept ([`Lookup::Declined`]) is computed by its caller.
//!
//! The values are the walk's own (the caller fills a tile with exactly what it would compute),
//! so what the cache holds never changes a result, only what it costs. They are 32-bit words
//! ([`Word`]): heights, children's boxes and, for the hierarchy inside patches, height bounds
//! (all `f32`).

mod admission;
pub mod shards;
#[cfg(all(test, feature = "lab"))]
mod walk_tests;

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering, fence};

use admission::Admission;
use shards::Shards;
use strength_reduce::StrengthReducedU64;

/// The cache's footprint and its lookups since it was made (or last reset).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// Bytes the cache holds: the pages of its tag table and the segments allocated so far, its
    /// page and segment lists and its counters.
    pub bytes: u64,
    /// Lookups that found their tile.
    pub hits: u64,
    /// Lookups that did not (the tile was then filled, or computed where it was needed).
    pub misses: u64,
}

/// The default byte limit of a mesh's cache: 256 MiB. Segments are allocated only as tiles
/// fill them, so a mesh holds no more than it uses: the built-in 2,048-triangle terrain at
/// N = 64 uses about 25 MB (every height of it), a small share of a desktop's memory; at
/// N = 1024 (5 GB of heights) the limit keeps the most recently filled twentieth.
pub const DEFAULT_CACHE_BYTES: usize = 256 << 20;

/// Segments in the ring (fewer when the limit leaves no room for them).
const MAX_SEGMENTS: usize = 64;

/// A tag with no tile.
const EMPTY: u64 = u64::MAX;

/// Tags in a page of the tag table (4 KiB).
const PAGE_TAGS: usize = 512;

/// Slots a hashed tile may be kept in: an aligned group of this many (a power of two dividing
/// [`PAGE_TAGS`], 64 bytes of tags).
const WAYS: usize = 8;

/// A value the cache holds: any 32-bit word, kept bit for bit.
pub trait Word: Copy {
    /// The word's bits.
    fn to_word(self) -> u32;
    /// The value of those bits.
    fn from_word(w: u32) -> Self;
}

impl Word for f32 {
    #[inline]
    fn to_word(self) -> u32 {
        self.to_bits()
    }
    #[inline]
    fn from_word(w: u32) -> f32 {
        f32::from_bits(w)
    }
}

impl Word for u32 {
    #[inline]
    fn to_word(self) -> u32 {
        self
    }
    #[inline]
    fn from_word(w: u32) -> u32 {
        w
    }
}

/// A tag whose tile a thread is filling: the try-lock.
const BUSY: u64 = u64::MAX - 1;

/// Words of a block's header: its key ([`key`]), as two words.
const HEADER: u64 = 2;

/// The key a block of `len` values of tile `tile` is kept under: the tile's id and, in its top
/// 16 bits, the length, so that a lookup of another length never reads a block as its own.
#[inline]
fn key(tile: u64, len: u64) -> u64 {
    debug_assert!(tile < 1 << 48 && len < 1 << 16, "tile {tile}, {len} values");
    tile | len << 48
}

/// The key in the header of the block `words` begin with (as it is now).
#[inline]
fn header(words: &[AtomicU32]) -> u64 {
    words[0].load(Ordering::Relaxed) as u64 | (words[1].load(Ordering::Relaxed) as u64) << 32
}

/// What a lookup gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lookup {
    /// The tile was cached: its values are in the buffer.
    Hit,
    /// It was not, and this thread filled it: its values are in the buffer, now cached too
    /// (unless the limit has no room for a block of its size).
    Filled,
    /// It was not, and another thread is filling it: nothing was written to the buffer.
    Busy,
    /// It was not, and the cache, pressed for room, keeps no block of it now (see
    /// `cache::admission`): nothing was written to the buffer.
    Declined,
}

/// A tile's block in the cache, read in place ([`TileCache::find`]): its words are loaded one
/// at a time, and another thread may be overwriting them meanwhile, so what was loaded is the
/// tile's only if [`Found::intact`] says so after the loads.
#[derive(Debug, Clone, Copy)]
pub struct Found<'a> {
    cache: &'a TileCache,
    /// The block's virtual offset.
    v: u64,
    /// Its values (past its header).
    words: &'a [AtomicU32],
}

impl<'a> Found<'a> {
    /// Value `i` of the tile, as it is now.
    #[inline]
    pub fn word(&self, i: usize) -> u32 {
        self.words[i].load(Ordering::Relaxed)
    }

    /// Copies values `offset..` of the tile into `out`, as they are now.
    #[inline]
    pub fn copy_to<W: Word>(&self, offset: usize, out: &mut [W]) {
        for (x, w) in out.iter_mut().zip(&self.words[offset..]) {
            *x = W::from_word(w.load(Ordering::Relaxed));
        }
    }

    /// Values `offset..offset + len` of the tile, read in place as a block of their own (intact
    /// as long as the whole block is).
    #[inline]
    pub fn part(&self, offset: usize, len: usize) -> Found<'a> {
        Found {
            words: &self.words[offset..offset + len],
            ..*self
        }
    }

    /// Starts bringing values `offset..offset + len` of the tile into the processor's caches,
    /// to be read soon: a hint, which changes no value read.
    #[inline]
    pub fn prefetch(&self, offset: usize, len: usize) {
        prefetch_lines(&self.words[offset..offset + len]);
    }

    /// [`Self::copy_to`], then whether the values were the tile's ([`Self::intact`]).
    #[inline]
    fn copy<W: Word>(&self, offset: usize, out: &mut [W]) -> bool {
        self.copy_to(offset, out);
        self.intact()
    }

    /// Whether every word loaded from the block so far was the tile's: allocation has not
    /// lapped the block since it was found.
    #[inline]
    pub fn intact(&self) -> bool {
        // If any word read was written by a later allocation's filler, its release fence
        // synchronises with this fence, so the load below sees that allocation.
        fence(Ordering::Acquire);
        self.cache.next.load(Ordering::Relaxed) <= self.v + self.cache.arena_words()
    }
}

/// A bounded, thread-safe cache of 32-bit values per tile (see the module docs).
#[derive(Debug)]
pub struct TileCache {
    /// Tags by slot, [`PAGE_TAGS`] to a page allocated on first use: a block's virtual offset,
    /// [`EMPTY`] or [`BUSY`].
    tags: Box<[OnceLock<Box<[AtomicU64]>>]>,
    /// Slots in all.
    slots: u64,
    /// Whether a tile's slot is its id (the table has one slot per tile), else a hash of it.
    direct: bool,
    segments: Box<[Segment]>,
    segment_words: u64,
    /// `segment_words` and the number of segments as divisors by multiplication: every lookup
    /// finds its block's segment and place with them, where a division would cost more than
    /// the rest of the lookup.
    by_segment_words: StrengthReducedU64,
    by_segments: StrengthReducedU64,
    /// The allocation frontier, in virtual words.
    next: AtomicU64,
    /// Bytes of tag pages and segments allocated so far.
    allocated: AtomicU64,
    /// Hits and misses, per thread.
    counts: Shards<2>,
    /// Which misses get a block once the ring has wrapped.
    admission: Admission,
}

impl TileCache {
    /// A cache of at most `limit` bytes for `tiles` tiles of usually `tile_values` values each;
    /// `None` if `limit` leaves no room for one such tile (0 disables the cache).
    pub fn new(limit: usize, tiles: u64, tile_values: usize) -> Option<TileCache> {
        let counts = Shards::<2>::default();
        let fixed = std::mem::size_of::<TileCache>() + counts.bytes();
        let block_bytes = (tile_values as u64 + HEADER) * 4;
        let limit = (limit as u64).checked_sub(fixed as u64)?;
        if tiles == 0 || limit < block_bytes + 8 {
            return None;
        }
        // A tag costs 8 bytes against a block's `block_bytes`: with one tag per tile where that
        // takes at most an eighth of the limit, lookups never conflict; else twice as many
        // hashed slots as blocks fit, in groups of eight (eight at least).
        let fit = limit / (block_bytes + 16);
        let (slots, direct) = if tiles * 8 <= limit / 8 {
            (tiles, true)
        } else {
            (
                (2 * fit)
                    .max(1)
                    .next_power_of_two()
                    .min(limit / 64)
                    .max(WAYS as u64),
                false,
            )
        };
        let slots = if direct {
            slots
        } else {
            // A power of two no larger than asked, so that the hash masks.
            1u64 << (63 - slots.leading_zeros())
        };
        // The tags and the list of their pages.
        let page = std::mem::size_of::<OnceLock<Box<[AtomicU64]>>>() as u64;
        let table = slots * 8 + slots.div_ceil(PAGE_TAGS as u64) * page;
        // The ghosts of overwritten tiles (`admission`).
        let admission = Admission::new(
            limit / admission::GHOST_SHARE,
            limit.saturating_sub(table) / block_bytes,
        );
        // The segments, each with at least a block's room.
        let rest = limit.checked_sub(table + admission.ghost_bytes())?;
        let segment = std::mem::size_of::<Segment>() as u64;
        let count = (rest / (block_bytes + segment)).min(MAX_SEGMENTS as u64);
        if count == 0 {
            return None;
        }
        let arena_words = (rest - count * segment) / 4;
        Some(TileCache {
            tags: (0..slots.div_ceil(PAGE_TAGS as u64))
                .map(|_| OnceLock::new())
                .collect(),
            slots,
            direct,
            segments: (0..count).map(|_| Segment::default()).collect(),
            segment_words: arena_words / count,
            by_segment_words: StrengthReducedU64::new(arena_words / count),
            by_segments: StrengthReducedU64::new(count),
            next: AtomicU64::new(0),
            allocated: AtomicU64::new(0),
            counts,
            admission,
        })
    }

    /// Whether a miss of `tile` gets a block: always before the ring first wraps, then as
    /// `admission` says.
    #[inline]
    fn admits(&self, tile: u64) -> bool {
        let next = self.next.load(Ordering::Relaxed);
        if next < self.arena_words() {
            return true;
        }
        self.admission.admits(tile)
    }

    #[inline]
    fn arena_words(&self) -> u64 {
        self.segment_words * self.segments.len() as u64
    }

    /// Tile `tile`'s first slot in the tag table: its page and its place in the page. A hashed
    /// tile may be kept in that slot or another of its aligned group of [`WAYS`]
    /// ([`Self::way`]), so that tiles hashed alike, all in use, do not evict each other on
    /// every lookup.
    #[inline]
    fn slot(&self, tile: u64) -> (usize, usize) {
        let i = if self.direct {
            tile
        } else {
            // A multiplicative hash (Fibonacci), masked to the table.
            tile.wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(29) & (self.slots - 1)
        };
        let i = i as usize;
        (i / PAGE_TAGS, i % PAGE_TAGS)
    }

    /// Slot `k` (of [`Self::ways`]) of a tile whose first is `(page, at)`: the first itself
    /// for `k = 0`, else another of its group, in the same page (pages hold whole groups).
    #[inline]
    fn way(&self, (page, at): (usize, usize), k: usize) -> (usize, usize) {
        (page, at ^ k)
    }

    /// The slots a tile may be kept in: one where the table is direct, else [`WAYS`].
    #[inline]
    fn ways(&self) -> usize {
        if self.direct { 1 } else { WAYS }
    }

    /// The tag in slot `(page, at)`: [`EMPTY`] while its page is not allocated.
    #[inline]
    fn tag(&self, (page, at): (usize, usize)) -> u64 {
        self.tags[page]
            .get()
            .map_or(EMPTY, |p| p[at].load(Ordering::Acquire))
    }

    /// The tag of slot `(page, at)`, its page allocated if it was not.
    fn tag_slot(&self, (page, at): (usize, usize)) -> &AtomicU64 {
        &self.tags[page].get_or_init(|| {
            // The last page holds the slots left, so the pages hold no more than the slots.
            let len = PAGE_TAGS.min((self.slots - (page * PAGE_TAGS) as u64) as usize);
            self.allocated.fetch_add(len as u64 * 8, Ordering::Relaxed);
            (0..len).map(|_| AtomicU64::new(EMPTY)).collect()
        })[at]
    }

    /// The words at virtual offset `v` (`len` of them, within one segment), if allocated.
    #[inline]
    fn block(&self, v: u64, len: u64) -> Option<&[AtomicU32]> {
        let (segment, at) = StrengthReducedU64::div_rem(v, self.by_segment_words);
        let (seg, at) = ((segment % self.by_segments) as usize, at as usize);
        self.segments[seg].words.get()?.get(at..at + len as usize)
    }

    /// Tile `tile`'s values into `out` (`out.len()` of them): from the cache if it holds them,
    /// else computed by `fill` (which must write every value of the tile, the same ones every
    /// time) and cached, unless another thread is filling the tile at the moment.
    pub fn get_or_fill<W: Word>(
        &self,
        tile: u64,
        out: &mut [W],
        fill: impl FnOnce(&mut [W]),
    ) -> Lookup {
        let len = out.len() as u64;
        if self.lookup(tile, len as usize, 0, out) {
            self.counts.add([1, 0]);
            return Lookup::Hit;
        }
        self.counts.add([0, 1]);
        if !self.admits(tile) {
            return Lookup::Declined;
        }
        // The slot of the group to fill: the first empty one, else the one not being filled
        // whose block is oldest (the ring overwrites older blocks first).
        let first = self.slot(tile);
        let mut pick: Option<((usize, usize), u64)> = None;
        for k in 0..self.ways() {
            let at = self.way(first, k);
            let tag = self.tag(at);
            if tag == EMPTY {
                pick = Some((at, tag));
                break;
            }
            if tag != BUSY && pick.is_none_or(|(_, t)| tag < t) {
                pick = Some((at, tag));
            }
        }
        let Some((at, tag)) = pick else {
            return Lookup::Busy;
        };
        let slot = self.tag_slot(at);
        if slot
            .compare_exchange(tag, BUSY, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            return Lookup::Busy;
        }
        // The try-lock is ours: the slot is released on every path, a panic in `fill` included.
        let mut lock = Release { slot, tag: EMPTY };
        fill(out);
        if let Some((v, _writing)) = self.allocate(HEADER + len)
            && let Some(block) = self.block(v, HEADER + len)
        {
            // Anyone reading this block's old contents sees the allocation above (the fence
            // orders it before these stores), so discards what it read.
            fence(Ordering::Release);
            let key = key(tile, len);
            block[0].store(key as u32, Ordering::Relaxed);
            block[1].store((key >> 32) as u32, Ordering::Relaxed);
            for (w, x) in block[HEADER as usize..].iter().zip(out.iter()) {
                w.store(x.to_word(), Ordering::Relaxed);
            }
            lock.tag = v;
        }
        Lookup::Filled
    }

    /// Words `offset..offset + out.len()` of tile `tile` (whose blocks are `len` words) into
    /// `out`, if the cache holds the tile (a hit, counted as one); false otherwise (not counted:
    /// the caller then fills the tile with [`Self::get_or_fill`], which counts the miss).
    #[inline]
    pub fn get_words<W: Word>(&self, tile: u64, len: usize, offset: usize, out: &mut [W]) -> bool {
        let found = self.lookup(tile, len, offset, out);
        if found {
            self.counts.add([1, 0]);
        }
        found
    }

    /// [`Self::get_words`], counting nothing.
    #[inline]
    fn lookup<W: Word>(&self, tile: u64, len: usize, offset: usize, out: &mut [W]) -> bool {
        debug_assert!(offset + out.len() <= len);
        self.locate(tile, len).is_some_and(|f| f.copy(offset, out))
    }

    /// Tile `tile`'s block of `len` words, to be read in place, if the cache holds it (a hit,
    /// counted as one); `None` otherwise (not counted, as for [`Self::get_words`]). What is read
    /// from it is the tile's only if [`Found::intact`] says so afterwards.
    #[inline]
    pub fn find(&self, tile: u64, len: usize) -> Option<Found<'_>> {
        let found = self.locate(tile, len)?;
        self.counts.add([1, 0]);
        Some(found)
    }

    /// Starts bringing the tags of `tile`'s slots into the processor's caches, for a lookup of
    /// the tile soon: a hint, which changes no value read.
    #[inline]
    pub fn prefetch_tag(&self, tile: u64) {
        let (page, at) = self.slot(tile);
        if let Some(p) = self.tags[page].get() {
            // A group's slots are 32 aligned bytes, in one cache line.
            prefetch(&p[at]);
        }
    }

    /// Starts bringing the block of `len` words that a tag of `tile`'s slots points at into
    /// the processor's caches (its tags are read now: best after [`Self::prefetch_tag`]).
    #[inline]
    pub fn prefetch_block(&self, tile: u64, len: usize) {
        let first = self.slot(tile);
        for k in 0..self.ways() {
            let v = self.tag(self.way(first, k));
            if v == BUSY || v == EMPTY {
                continue;
            }
            if let Some(block) = self.block(v, HEADER + len as u64) {
                prefetch_lines(block);
            }
        }
    }

    /// [`Self::find`], counting nothing: the block the tag of `tile`'s slot points at, if its
    /// header names `tile` and `len` (it may be overwritten while it is read: [`Found::intact`]).
    #[inline]
    fn locate(&self, tile: u64, len: usize) -> Option<Found<'_>> {
        let first = self.slot(tile);
        (0..self.ways()).find_map(|k| self.found_at(self.tag(self.way(first, k)), tile, len))
    }

    /// The block at `v` (a tag), if it is one whose header names `tile` and `len`.
    #[inline]
    fn found_at(&self, v: u64, tile: u64, len: usize) -> Option<Found<'_>> {
        if v == BUSY || v == EMPTY {
            return None;
        }
        let block = self.block(v, HEADER + len as u64)?;
        (header(block) == key(tile, len as u64)).then(|| Found {
            cache: self,
            v,
            words: &block[HEADER as usize..],
        })
    }

    /// Bump-allocates `words` within one segment, for writing now: `None` if a block that
    /// large cannot fit, or if writing it could meet another lap's writer over the same words
    /// (a thread still filling a block of the segment's previous lap, or one that has already
    /// begun its next lap). Then the tile is not cached, and no one waits.
    fn allocate(&self, words: u64) -> Option<(u64, Writing<'_>)> {
        let sw = self.segment_words;
        if words > sw {
            return None;
        }
        let mut cur = self.next.load(Ordering::Relaxed);
        let start = loop {
            let within = cur % sw;
            let start = if within + words > sw {
                cur - within + sw
            } else {
                cur
            };
            match self.next.compare_exchange_weak(
                cur,
                start + words,
                Ordering::SeqCst,
                Ordering::Relaxed,
            ) {
                Ok(_) => break start,
                Err(now) => cur = now,
            }
        };
        let segment = &self.segments[(start / sw) as usize % self.segments.len()];
        let lap = start / self.arena_words();
        // One lap of the ring at a time writes a segment: a writer of another lap still at it
        // (however long it stalled) makes this one give up. Once in, with sequentially
        // consistent counters and frontier, a writer that a later lap's allocation has already
        // passed gives up too, so an older block never overwrites a newer one.
        let writing = segment.enter(lap)?;
        let next_lap = start - start % sw + self.arena_words();
        if self.next.load(Ordering::SeqCst) > next_lap {
            return None;
        }
        segment.words.get_or_init(|| {
            self.allocated.fetch_add(sw * 4, Ordering::Relaxed);
            (0..sw).map(|_| AtomicU32::new(0)).collect()
        });
        segment.end.fetch_max(start + words, Ordering::Relaxed);
        if start % sw == 0 && start + sw >= self.arena_words() {
            self.remember_next_segment(start);
        }
        Some((start, writing))
    }

    /// Remembers as ghosts (`admission`) the tiles of the segment the ring overwrites after
    /// the one whose first block begins at `start`, while they are still intact: its blocks of
    /// the last lap, header after header (read as they are: a header another thread has begun
    /// to overwrite may end the list early, which only makes the ghosts fewer).
    #[cold]
    #[inline(never)]
    fn remember_next_segment(&self, start: u64) {
        let (sw, arena) = (self.segment_words, self.arena_words());
        let segment = &self.segments[(start / sw + 1) as usize % self.segments.len()];
        let Some(words) = segment.words.get() else {
            return;
        };
        // The segment's last lap began at `first`, and its blocks end at `end`.
        let first = start + sw - arena;
        let end = segment.end.load(Ordering::Relaxed);
        if end <= first || end > first + sw {
            return;
        }
        let (ghosts, made) = self.admission.ghosts();
        if made {
            self.allocated
                .fetch_add(self.admission.ghost_bytes(), Ordering::Relaxed);
        }
        let (mut at, stop) = (0, (end - first) as usize);
        while at + HEADER as usize <= stop {
            let key = header(&words[at..]);
            let (tile, len) = (key & ((1 << 48) - 1), (key >> 48) as usize);
            if len == 0 || at + HEADER as usize + len > stop {
                break;
            }
            self.admission.overwritten(ghosts, tile);
            at += HEADER as usize + len;
        }
    }

    /// The cache's footprint and lookups.
    pub fn stats(&self) -> CacheStats {
        let [hits, misses] = self.counts.sum();
        CacheStats {
            bytes: (std::mem::size_of::<TileCache>()
                + self.counts.bytes()
                + std::mem::size_of_val(&*self.tags)
                + std::mem::size_of_val(&*self.segments)) as u64
                // Tag pages and segments.
                + self.allocated.load(Ordering::Relaxed),
            hits,
            misses,
        }
    }

    /// Forgets the hit and miss counts.
    pub fn reset_counts(&self) {
        self.counts.reset();
    }
}

/// Asks the processor to bring the cache line holding `x` into its caches.
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint: it never faults, writes nothing and changes no value a load
    // returns (SSE, which it needs, is part of x86-64); `x` is a live reference anyway.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// [`prefetch`] of every cache line `words` lie in.
#[inline(always)]
fn prefetch_lines(words: &[AtomicU32]) {
    // A line holds 16 words: one word of each 16 from the first, then the last.
    for w in words.iter().step_by(16) {
        prefetch(w);
    }
    if let Some(last) = words.last() {
        prefetch(last);
    }
}

/// One segment of the ring.
#[derive(Debug, Default)]
struct Segment {
    /// Allocated on first use.
    words: OnceLock<Box<[AtomicU32]>>,
    /// The virtual end of the blocks allocated in it in its latest lap.
    end: AtomicU64,
    /// The lap of the ring whose threads are writing blocks of the segment (above
    /// [`WRITER_BITS`]) and how many they are (below).
    writers: AtomicU64,
}

/// Bits of [`Segment::writers`] that count writers.
const WRITER_BITS: u32 = 20;

impl Segment {
    /// Announces a writer of lap `lap`: `None` if threads of another lap are writing.
    fn enter(&self, lap: u64) -> Option<Writing<'_>> {
        let count_mask = (1u64 << WRITER_BITS) - 1;
        let lap = lap & (u64::MAX >> WRITER_BITS);
        let mut now = self.writers.load(Ordering::SeqCst);
        loop {
            let (their_lap, count) = (now >> WRITER_BITS, now & count_mask);
            if count != 0 && their_lap != lap || count == count_mask {
                return None;
            }
            let next = if count == 0 {
                lap << WRITER_BITS | 1
            } else {
                now + 1
            };
            match self
                .writers
                .compare_exchange_weak(now, next, Ordering::SeqCst, Ordering::SeqCst)
            {
                Ok(_) => {
                    return Some(Writing {
                        counter: &self.writers,
                    });
                }
                Err(seen) => now = seen,
            }
        }
    }
}

/// A writer of a segment's lap, announced until dropped.
struct Writing<'a> {
    counter: &'a AtomicU64,
}

impl Drop for Writing<'_> {
    fn drop(&mut self) {
        self.counter.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Releases a tag's try-lock when dropped, setting it to `tag`.
struct Release<'a> {
    slot: &'a AtomicU64,
    tag: u64,
}

impl Drop for Release<'_> {
    fn drop(&mut self) {
        self.slot.store(self.tag, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tile `t`'s values: distinct per tile and position.
    fn values(t: u64, out: &mut [f32]) {
        for (i, x) in out.iter_mut().enumerate() {
            *x = (t * 1000 + i as u64) as f32;
        }
    }

    /// Tiles of `0..5000` drawn from `seed`: mostly a few hot ones, sometimes any of them.
    fn random_tiles(seed: u64) -> impl FnMut() -> u64 {
        let mut r = crate::leaf::Rng(seed);
        move || {
            let x = r.bits();
            if x.is_multiple_of(4) {
                x % 5000
            } else {
                x % 16
            }
        }
    }

    /// Tiles for thread `thread` of 8 drawn from `seed`: mostly a few hot ones, sometimes one
    /// no thread has asked for before (never a ghost, so the cache stays unpressed and its ring
    /// turns as fast as the misses come).
    fn fresh_tiles(seed: u64, thread: u64) -> impl FnMut() -> u64 {
        let (mut r, mut k) = (crate::leaf::Rng(seed), 0);
        move || {
            let x = r.bits();
            if x.is_multiple_of(4) {
                k += 1;
                16 + 8 * k + thread
            } else {
                x % 16
            }
        }
    }

    #[test]
    fn holds_what_fits_and_never_more() {
        let c = TileCache::new(1 << 20, 100, 45).unwrap();
        let mut out = [0.0; 45];
        for t in 0..100 {
            assert_eq!(c.get_or_fill(t, &mut out, |o| values(t, o)), Lookup::Filled);
        }
        for t in 0..100 {
            let mut want = [0.0; 45];
            values(t, &mut want);
            assert_eq!(
                c.get_or_fill(t, &mut out, |_| panic!("cached")),
                Lookup::Hit
            );
            assert_eq!(out, want);
        }
        let s = c.stats();
        assert_eq!((s.hits, s.misses), (100, 100));
        assert!(s.bytes <= 1 << 20, "{s:?}");
        assert!(TileCache::new(0, 100, 45).is_none());
        assert!(TileCache::new(100, 100, 45).is_none());
    }

    /// Hits of `sweeps` sweeps over `tiles` (in order, one thread), their values checked.
    fn sweep(c: &TileCache, tiles: std::ops::Range<u64>, sweeps: usize) -> u64 {
        let (mut out, mut want) = ([0.0; 45], [0.0; 45]);
        let mut hits = 0;
        for _ in 0..sweeps {
            for t in tiles.clone() {
                values(t, &mut want);
                match c.get_or_fill(t, &mut out, |o| values(t, o)) {
                    Lookup::Hit => {
                        hits += 1;
                        assert_eq!(out, want, "tile {t}");
                    }
                    Lookup::Filled => assert_eq!(out, want, "tile {t}"),
                    Lookup::Busy | Lookup::Declined => {}
                }
            }
        }
        hits
    }

    /// Sweeps over four times the tiles a cache holds, again and again (a renderer's passes):
    /// a ring that overwrites its oldest block would have overwritten each tile just before it
    /// is wanted again, and hit never; pressed, the cache keeps some blocks long enough to be
    /// read again, about as many as it holds.
    #[test]
    fn sweeps_larger_than_the_cache_still_hit() {
        let limit = 200_000;
        let c = TileCache::new(limit, 1 << 20, 45).unwrap();
        let holds = c.arena_words() / (45 + HEADER);
        let tiles = 4 * holds;
        sweep(&c, 0..tiles, 10);
        assert!(c.admission.pressed());
        let hits = sweep(&c, 0..tiles, 10);
        // Of the 10 * tiles lookups, about 10 * holds could hit.
        assert!(
            hits * 2 > 10 * holds,
            "{hits} hits of {} lookups",
            10 * tiles
        );
        assert!(c.stats().bytes <= limit as u64, "{:?}", c.stats());
    }

    /// A cache whose ring has wrapped many times over tiles it never sees again (a view that
    /// moves on) keeps every new tile: the second sweep over each new set of tiles hits them
    /// all.
    #[test]
    fn a_cache_that_moves_on_keeps_every_new_tile() {
        let c = TileCache::new(200_000, 1 << 20, 45).unwrap();
        let holds = c.arena_words() / (45 + HEADER);
        let set = holds / 3;
        for k in 0..30 {
            let tiles = k * set..(k + 1) * set;
            sweep(&c, tiles.clone(), 1);
            assert_eq!(sweep(&c, tiles, 2), 2 * set, "set {k}");
        }
        assert!(c.next.load(Ordering::Relaxed) > 5 * c.arena_words());
        assert!(!c.admission.pressed());
    }

    /// Tiles hashed to one slot are kept side by side in its group: as many in use as it has
    /// slots stay cached, one more takes the oldest one's place.
    #[test]
    fn tiles_hashed_alike_share_a_group_of_slots() {
        let c = TileCache::new(1 << 20, 1 << 40, 16).unwrap();
        assert!(!c.direct);
        let alike: Vec<u64> = (0..)
            .filter(|&t| c.slot(t) == c.slot(7))
            .take(WAYS + 1)
            .collect();
        let (mut out, mut want) = ([0.0; 16], [0.0; 16]);
        for &t in &alike[..WAYS] {
            assert_eq!(c.get_or_fill(t, &mut out, |o| values(t, o)), Lookup::Filled);
        }
        for _ in 0..3 {
            for &t in &alike[..WAYS] {
                let got = c.get_or_fill(t, &mut out, |_| panic!("tile {t} evicted"));
                values(t, &mut want);
                assert_eq!((got, out), (Lookup::Hit, want));
                assert!(c.find(t, 16).is_some());
            }
        }
        let fifth = alike[WAYS];
        assert_eq!(
            c.get_or_fill(fifth, &mut out, |o| values(fifth, o)),
            Lookup::Filled
        );
        let kept = |t: u64| c.find(t, 16).is_some();
        assert!(kept(fifth) && !kept(alike[0]));
        assert!(alike[1..WAYS].iter().all(|&t| kept(t)));
    }

    #[test]
    fn a_panicking_fill_releases_the_lock() {
        let c = TileCache::new(1 << 16, 10, 8).unwrap();
        let mut out = [0.0; 8];
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            c.get_or_fill(3, &mut out, |_| panic!("fill"))
        }));
        assert!(r.is_err());
        assert_eq!(c.get_or_fill(3, &mut out, |o| values(3, o)), Lookup::Filled);
        assert_eq!(c.get_or_fill(3, &mut out, |o| values(3, o)), Lookup::Hit);
    }

    /// A writer that stalls while the ring goes round keeps every later lap out of its segment
    /// (a writer counted by lap parity let the lap after next in), and once it is done the
    /// segment is written again.
    #[test]
    fn a_writer_stalled_for_laps_keeps_later_laps_out_of_its_segment() {
        let c = TileCache::new(16_000, 5000, 45).unwrap();
        let words = HEADER + 45;
        let (sw, arena) = (c.segment_words, c.arena_words());
        let segment = |v: u64| (v / sw) % c.segments.len() as u64;
        let start_of = |cur: u64| {
            let within = cur % sw;
            if within + words > sw {
                cur - within + sw
            } else {
                cur
            }
        };
        let (v0, stalled) = c.allocate(words).unwrap();
        let mut later = [0; 3];
        while c.next.load(Ordering::Relaxed) < v0 + 4 * arena {
            let start = start_of(c.next.load(Ordering::Relaxed));
            let got = c.allocate(words).map(|(v, _)| v);
            let lap = start / arena;
            if segment(start) == segment(v0) && lap > v0 / arena {
                assert_eq!(got, None, "lap {lap} writes over a stalled writer");
                later[(lap - v0 / arena - 1).min(2) as usize] += 1;
            } else {
                assert_eq!(got, Some(start));
            }
        }
        assert!(later.iter().all(|&n| n > 0), "{later:?}");
        drop(stalled);
        loop {
            let start = start_of(c.next.load(Ordering::Relaxed));
            let got = c.allocate(words).map(|(v, _)| v);
            assert_eq!(got, Some(start));
            if segment(start) == segment(v0) {
                break;
            }
        }
    }

    #[test]
    fn many_threads_a_tiny_limit_and_random_tiles_never_see_wrong_values() {
        for (limit, fresh) in [8_000, 16_000, 64_000]
            .into_iter()
            .flat_map(|l| [(l, false), (l, true)])
        {
            let c = TileCache::new(limit, 1 << 20, 45).unwrap();
            let total = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..8u64)
                    .map(|th| {
                        let c = &c;
                        scope.spawn(move || {
                            let seed = 0x9e37_79b9_u64 + th;
                            let mut tiles: Box<dyn FnMut() -> u64> = if fresh {
                                Box::new(fresh_tiles(seed, th))
                            } else {
                                Box::new(random_tiles(seed))
                            };
                            let mut out = [0.0; 45];
                            let mut want = [0.0; 45];
                            let mut answered = 0;
                            for _ in 0..20_000 {
                                let t = tiles();
                                values(t, &mut want);
                                match c.get_or_fill(t, &mut out, |o| values(t, o)) {
                                    Lookup::Hit | Lookup::Filled => {
                                        assert_eq!(out, want, "tile {t}");
                                        answered += 1;
                                    }
                                    Lookup::Declined => answered += 1,
                                    Lookup::Busy => {}
                                }
                            }
                            answered
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).sum::<u64>()
            });
            let s = c.stats();
            assert!(s.bytes <= limit as u64, "{limit}: {s:?}");
            assert_eq!(s.hits + s.misses, 8 * 20_000);
            // Only lookups of a tile another thread is filling go unanswered.
            assert!(total > 8 * 10_000, "{limit}: only {total} answered");
            assert!(s.hits > 0, "{limit}: {s:?}");
        }
    }

    /// Tiles read in place ([`TileCache::find`]) while other threads fill and overwrite them:
    /// every read that [`Found::intact`] vouches for is the tile's own.
    #[test]
    fn in_place_reads_vouched_intact_are_the_tiles_own() {
        for limit in [8_000, 64_000] {
            let c = TileCache::new(limit, 1 << 20, 45).unwrap();
            let [intact, torn] = std::thread::scope(|scope| {
                let handles: Vec<_> = (0..8u64)
                    .map(|th| {
                        let c = &c;
                        scope.spawn(move || {
                            let mut tiles = fresh_tiles(0x2545_f491_u64 + th, th);
                            let (mut out, mut want) = ([0.0f32; 45], [0.0f32; 45]);
                            let mut counts = [0u64; 2];
                            for _ in 0..20_000 {
                                let t = tiles();
                                values(t, &mut want);
                                let Some(found) = c.find(t, 45) else {
                                    c.get_or_fill(t, &mut out, |o| values(t, o));
                                    continue;
                                };
                                // Word by word, as the walk reads a child's heights.
                                for (i, o) in out.iter_mut().enumerate().rev() {
                                    *o = f32::from_bits(found.word(i));
                                }
                                if found.intact() {
                                    assert_eq!(out, want, "tile {t}, limit {limit}");
                                    counts[0] += 1;
                                } else {
                                    counts[1] += 1;
                                }
                            }
                            counts
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap())
                    .fold([0, 0], |a, b| [a[0] + b[0], a[1] + b[1]])
            });
            // Many reads vouched for; at the tiny limit, which holds a few blocks, many blocks
            // overwritten while they were read, and caught.
            assert!(
                intact > 5_000 && (limit > 8_000 || torn > 1_000),
                "limit {limit}: {intact} intact, {torn} torn"
            );
            assert!(c.stats().bytes <= limit as u64);
        }
    }
}
