//! A whole sub-triangle of the grid of at most [`MAX_SIDE`] cells a side (a patch, or a child
//! of one), every microtriangle of it against one ray: its grid vertices displaced and put in
//! the ray's frame [`LANES`] at a time, then its cells' watertight sign tests four at a time,
//! row by row. The cells of a row read their vertices from two rows of the vertex table,
//! each at consecutive places, so four cells' vertices are three runs of four values.
//!
//! A patch of an even number of cells a side, 4 or more, keeps its four children's boxes
//! ([`Patch::children`]) in its tile before its heights: a ray is tested against the four boxes
//! and only the children whose box it meets within its interval are traced, nearest first,
//! until a hit is nearer than the next box (a ray that meets none reads no heights). The boxes
//! bound the very points the cells are tested on, padded outwards and met within a padded
//! interval, so no hit is lost. Boxes are computed when the tile is filled, so a patch has them
//! only where the cache keeps its tile; without, it is traced whole.
//!
//! Nothing here decides differently from the reference: a vertex's displaced point and its
//! frame are the values of [`crate::mesh::DisplacedMesh::displaced`] and
//! [`WatertightRay::frame`] (up to the sign of a zero, which no comparison sees), the sign test
//! is [`intersect_framed`]'s, and every cell that passes it is tested again by
//! [`intersect_framed`] itself, then refined, as the walk does. Testing every microtriangle
//! needs no assumption about the shell, so both routes' patches are traced this way when they
//! are small enough; it costs less than finding where the ray crosses the patch's shell.

use std::cell::RefCell;

use glam::Vec3;

use crate::cache::Found;
use crate::displacement::Displacement;
use crate::mesh::{BaseCorners, DisplacedMesh, LANES};
use crate::microtriangle::{WatertightRay, intersect_framed};
use crate::patch::Patch;
use crate::walk::{MicroHit, Query, WalkRay, WalkStats};

/// The most cells a side of a sub-triangle traced here.
pub(crate) const MAX_SIDE: i32 = 8;

/// Grid vertices of a sub-triangle of [`MAX_SIDE`] cells a side.
const MAX_VERTICES: usize = ((MAX_SIDE + 1) * (MAX_SIDE + 2) / 2) as usize;

/// Cells tested at once.
const CELLS: usize = 4;

/// Entries of a vertex table: whole batches of [`LANES`], with room for [`CELLS`] values read
/// from the last vertex on.
pub(crate) const LEN: usize = (MAX_VERTICES + CELLS - 1).div_ceil(LANES) * LANES;

/// Children of a patch ([`Patch::children`]).
const CHILDREN: usize = 4;

/// Words of a tile's children's boxes: their lower corners' x, y and z, then their upper
/// corners', each coordinate of the four children side by side.
pub(crate) const BOX_WORDS: usize = 6 * CHILDREN;

/// The most words of a tile: its children's boxes, then the heights of a patch of
/// [`MAX_SIDE`] cells a side.
const MAX_TILE: usize = MAX_VERTICES + BOX_WORDS;

/// The most cells a side of a patch traced two levels down ([`trace_split`]).
const SPLIT_SIDE: usize = 2 * MAX_SIDE as usize;

/// How far (relative to the largest coordinate) a child's box is padded outwards, and (relative
/// to `t`) the interval in which a ray meets it: far more than single-precision rounding.
const PAD: f64 = 1.0 / (1u64 << 20) as f64;

/// Whether patches of `m` cells a side keep their children's boxes in their tiles (and are
/// traced child by child where the cache holds them).
#[inline]
pub(crate) fn culls_children(m: i32) -> bool {
    m % 2 == 0 && (4..=MAX_SIDE).contains(&m)
}

/// `(row, column)` in its own frame ([`Patch::local`]) of each vertex number of a sub-triangle
/// of `m` cells a side, by `m`; `(0, 0)` past its last vertex.
const LOCAL: [[[u8; 2]; LEN]; MAX_SIDE as usize + 1] = {
    let mut t = [[[0; 2]; LEN]; MAX_SIDE as usize + 1];
    let mut m = 0;
    while m <= MAX_SIDE as usize {
        let mut number = 0;
        let mut a = 0;
        while a <= m {
            let mut b = 0;
            while b <= m - a {
                t[m][number] = [a as u8, b as u8];
                number += 1;
                b += 1;
            }
            a += 1;
        }
        m += 1;
    }
    t
};

/// The vertex numbers in a patch of `m` cells a side (by `m`) of the vertices of a child
/// (by vertex number in the child), for each way a child lies in it: at its frame's origin,
/// `m / 2` rows along, `m / 2` columns along, or (the middle child) mirrored, `(a, b)` of the
/// child at `(m/2 - a, m/2 - b)` of the patch.
const CHILD_AT: [[[u8; LEN]; CHILDREN]; SPLIT_SIDE + 1] = {
    let mut t = [[[0; LEN]; CHILDREN]; SPLIT_SIDE + 1];
    let mut m = 2;
    while m <= SPLIT_SIDE {
        let h = m / 2;
        let mut way = 0;
        while way < CHILDREN {
            let mut i = 0;
            while i < (h + 1) * (h + 2) / 2 {
                let [a, b] = LOCAL[h][i];
                let (a, b) = (a as usize, b as usize);
                let (a, b) = match way {
                    0 => (a, b),
                    1 => (h + a, b),
                    2 => (a, h + b),
                    _ => (h - a, h - b),
                };
                t[m][way][i] = (a * (2 * m + 3 - a) / 2 + b) as u8;
                i += 1;
            }
            way += 1;
        }
        m += 2;
    }
    t
};

/// [`CHILD_AT`] for `child` of `patch`: where each of its vertices is in the patch's table.
#[inline]
fn child_at(patch: &Patch, child: &Patch) -> &'static [u8] {
    &child_at_lanes(patch, child)[..child.vertex_count()]
}

/// [`child_at`] up to a whole number of [`LANES`], vertex 0 of the patch past the child's.
#[inline]
fn child_at_lanes(patch: &Patch, child: &Patch) -> &'static [u8] {
    // Its origin at (0, 0), (m/2, 0) or (0, m/2) of the patch: way 0, 1 or 2.
    let [a, b] = patch.local_of(&child.local(0, 0));
    let way = if child.upper != patch.upper {
        3
    } else {
        (a != 0) as usize + 2 * (b != 0) as usize
    };
    &CHILD_AT[patch.m as usize][way][..child.vertex_count().div_ceil(LANES) * LANES]
}

/// A sub-triangle's heights and displaced points, by vertex number, and the points in the ray's
/// frame. Past the sub-triangle's vertices its entries hold whatever an earlier one left there:
/// they fill lanes no cell reads.
pub(crate) struct Vertices {
    heights: [f32; LEN],
    point: [[f32; LEN]; 3],
    framed: [[f64; LEN]; 3],
}

/// A patch's tile and a table of vertices.
struct Scratch {
    tile: [f32; MAX_TILE],
    split: [f32; MAX_SPLIT_BLOCK],
    vertices: Vertices,
}

impl Scratch {
    const BLANK: Scratch = Scratch {
        tile: [0.0; MAX_TILE],
        split: [0.0; MAX_SPLIT_BLOCK],
        vertices: Vertices::BLANK,
    };
}

thread_local! {
    /// Each thread's tables (which would cost more to clear on every call than to fill).
    static SCRATCH: RefCell<Scratch> = const { RefCell::new(Scratch::BLANK) };
}

impl Vertices {
    const BLANK: Vertices = Vertices {
        heights: [0.0; LEN],
        point: [[0.0; LEN]; 3],
        framed: [[0.0; LEN]; 3],
    };

    /// Displaces the grid vertices of `region` (of the triangle with corners `corners`) by
    /// its heights (by vertex number) and puts them in `ray`'s frame, if there is one.
    #[inline(always)]
    fn fill(&mut self, corners: &BaseCorners, region: &Patch, ray: Option<&WatertightRay>) {
        let v = self;
        let heights = &v.heights;
        let local = &LOCAL[region.m as usize];
        let axes = ray.map(|r| (r, r.axes()));
        let (origin, s) = (region.local(0, 0), if region.upper { -1 } else { 1 });
        for start in (0..region.vertex_count()).step_by(LANES) {
            let mut g = [[0; LANES]; 3];
            for l in 0..LANES {
                let [a, b] = local[start + l].map(i32::from);
                g[0][l] = origin[0] + s * a;
                g[1][l] = origin[1] + s * b;
                g[2][l] = origin[2] - s * (a + b);
            }
            let (base, normal) = corners.lines(&g);
            let h: &[f32; LANES] = heights[start..start + LANES]
                .try_into()
                .expect("in the table");
            let mut p = [[0.0; LANES]; 3];
            for k in 0..3 {
                for l in 0..LANES {
                    p[k][l] = base[k][l] + normal[k][l] * h[l];
                }
            }
            for (point, p) in v.point.iter_mut().zip(&p) {
                point[start..start + LANES].copy_from_slice(p);
            }
            if let Some((ray, axes)) = axes {
                let f = ray.frame_lanes(&p, axes);
                for (framed, f) in v.framed.iter_mut().zip(&f) {
                    framed[start..start + LANES].copy_from_slice(f);
                }
            }
        }
    }

    /// Vertex `i`'s displaced point.
    #[inline]
    fn point(&self, i: usize) -> Vec3 {
        Vec3::new(self.point[0][i], self.point[1][i], self.point[2][i])
    }

    /// Vertex `i` in the ray's frame.
    #[inline]
    fn framed(&self, i: usize) -> [f64; 3] {
        [self.framed[0][i], self.framed[1][i], self.framed[2][i]]
    }

    /// The hit of the cell in lane `l` of `batch` of `call`'s region, whose sign test passed,
    /// with `t` in `[tmin, tmax]`: the watertight test's answer, refined as the walk refines it.
    #[cold]
    fn hit(&self, call: &Call, batch: &Batch, l: u32, [tmin, tmax]: [f32; 2]) -> Option<MicroHit> {
        let Call {
            corners,
            region,
            n,
            ray,
            ..
        } = *call;
        let at = batch.at.map(|i| i as usize + l as usize);
        let [a, b, c] = at.map(|i| self.framed(i));
        intersect_framed(a, b, c, tmin, tmax)?;
        let points = at.map(|i| self.point(i));
        let (a, b) = (batch.row as i32, (batch.column as u32 + l) as i32);
        let local = if batch.upper {
            [(a, b + 1), (a + 1, b), (a + 1, b + 1)]
        } else {
            [(a + 1, b), (a, b + 1), (a, b)]
        };
        let g = local.map(|(a, b)| region.local(a, b));
        MicroHit::refined(ray, corners.prim, g, points, [tmin, tmax], n)
    }

    /// The cells `(a, b, c)` for `a`, `b` and `c` at vertex numbers `ia + l`, `ib + l` and
    /// `ic + l` (lanes `l` of [`CELLS`]) that [`intersect_framed`]'s sign test lets through,
    /// as bits; with AVX2 instructions where `AVX2` (which the caller must ensure the
    /// processor has).
    #[inline(always)]
    fn passing<const AVX2: bool>(&self, ia: usize, ib: usize, ic: usize) -> u32 {
        #[cfg(target_arch = "x86_64")]
        if AVX2 {
            // SAFETY: `AVX2` is set only by `trace_avx2`, which runs once the processor is
            // known to support AVX2, the only feature `passing_avx2` enables.
            return unsafe { passing_avx2(&self.framed, [ia, ib, ic]) };
        }
        let run = |k: usize, i: usize| -> [f64; CELLS] {
            self.framed[k][i..i + CELLS]
                .try_into()
                .expect("within the table")
        };
        let (ax, ay) = (run(0, ia), run(1, ia));
        let (bx, by) = (run(0, ib), run(1, ib));
        let (cx, cy) = (run(0, ic), run(1, ic));
        let mut bits = 0;
        for l in 0..CELLS {
            let u = cx[l] * by[l] - cy[l] * bx[l];
            let v = ax[l] * cy[l] - ay[l] * cx[l];
            let w = bx[l] * ay[l] - by[l] * ax[l];
            let out = ((u < 0.0) | (v < 0.0) | (w < 0.0)) & ((u > 0.0) | (v > 0.0) | (w > 0.0));
            bits |= (!out as u32) << l;
        }
        bits
    }
}

/// [`Vertices::passing`] in AVX2 registers: the same products, differences and comparisons,
/// lane by lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn passing_avx2(framed: &[[f64; LEN]; 3], at: [usize; 3]) -> u32 {
    use std::arch::x86_64::*;
    let run = |k: usize, i: usize| {
        let s: &[f64; CELLS] = framed[k][i..i + CELLS]
            .try_into()
            .expect("within the table");
        _mm256_set_pd(s[3], s[2], s[1], s[0])
    };
    let [ia, ib, ic] = at;
    let (ax, ay) = (run(0, ia), run(1, ia));
    let (bx, by) = (run(0, ib), run(1, ib));
    let (cx, cy) = (run(0, ic), run(1, ic));
    let edge = |px, py, qx, qy| _mm256_sub_pd(_mm256_mul_pd(px, qy), _mm256_mul_pd(py, qx));
    let (u, v, w) = (
        edge(cx, cy, bx, by),
        edge(ax, ay, cx, cy),
        edge(bx, by, ax, ay),
    );
    let zero = _mm256_setzero_pd();
    let lt = |x| _mm256_cmp_pd::<_CMP_LT_OQ>(x, zero);
    let gt = |x| _mm256_cmp_pd::<_CMP_GT_OQ>(x, zero);
    let neg = _mm256_or_pd(_mm256_or_pd(lt(u), lt(v)), lt(w));
    let pos = _mm256_or_pd(_mm256_or_pd(gt(u), gt(v)), gt(w));
    !(_mm256_movemask_pd(_mm256_and_pd(neg, pos)) as u32) & ((1 << CELLS) - 1)
}

/// The nearest microtriangle of patch `id` of `mesh`, of at most [`MAX_SIDE`] cells a side,
/// hit by `ray` with `t` in `[tmin, tmax]` (for [`Query::Any`], the first one found), its
/// heights (and its children's boxes, where it [`culls_children`]) from the patch's tile in the
/// cache when it holds them.
#[inline(always)]
pub(crate) fn trace_patch<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    patch: &Patch,
    ray: &WalkRay,
    range: [f32; 2],
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let tile = mesh.tile(id, 0, 0, patch);
    let cached = tile.filter(|_| mesh.caches_tile(tile) && culls_children(patch.m));
    // The boxes first: a ray that meets none needs nothing else of the patch.
    let boxes = cached.map(|tile| tile_boxes(mesh, tile, patch, ray, range));
    if let Some(TileBoxes::Missed) = boxes {
        return None;
    }
    with_scratch(|scratch| {
        let corners = mesh.base_corners(patch.prim);
        // Without a cache to keep them, heights cost far more than the shell's crossings: where
        // the walk's shell holds the patch's microtriangles, a ray that passes it by has none to
        // hit. (A tile the cache keeps is filled at once: tested by rows on later rays, a patch
        // costs less time than its crossings.)
        if !mesh.caches_tile(tile)
            && mesh.walks_triangle(patch.prim)
            && !crate::walk::enters_shell(mesh, id, patch, &corners, ray, range)
        {
            return None;
        }
        let call = Call {
            corners: &corners,
            region: patch,
            n: mesh.n(),
            ray,
            range,
            query,
        };
        if let (Some(tile), Some(boxes)) = (cached, boxes) {
            return trace_tile(mesh, Some(tile), &call, boxes, scratch, stats);
        }
        let v = &mut scratch.vertices;
        let out = &mut v.heights[..patch.vertex_count()];
        stats.heights += mesh.heights_into(&corners, patch, tile, out);
        trace(&call, None, v, stats)
    })
}

/// `f` of this thread's tables, or of tables of its own where they are in use further up this
/// thread's stack (a filter function tracing a ray).
#[inline]
fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    SCRATCH.with(|scratch| match scratch.try_borrow_mut() {
        Ok(mut scratch) => f(&mut scratch),
        Err(_) => {
            let mut own = Scratch::BLANK;
            f(&mut own)
        }
    })
}

/// What the boxes of a region's children, from its tile in the cache, say of a ray.
enum TileBoxes<'a> {
    /// The cache does not hold the tile (or it was overwritten while its boxes were read).
    Uncached,
    /// It does, and the ray meets none of the boxes.
    Missed,
    /// It does, and the ray enters them here ([`entries`]); the tile, its heights to be read
    /// in place.
    Met([f64; CHILDREN], Found<'a>),
}

/// The boxes of `region`'s children (one that [`culls_children`]), read in place from tile
/// `tile` of the cache, tested against `ray` with `t` in `range`.
fn tile_boxes<'a, D: Displacement>(
    mesh: &'a DisplacedMesh<D>,
    tile: u64,
    region: &Patch,
    ray: &WalkRay,
    range: [f32; 2],
) -> TileBoxes<'a> {
    let len = BOX_WORDS + region.vertex_count();
    match mesh.cached_tile(tile, len) {
        Some(found) => found_boxes(found, ray, range),
        None => TileBoxes::Uncached,
    }
}

/// [`tile_boxes`] of a tile found in the cache.
fn found_boxes<'a>(found: Found<'a>, ray: &WalkRay, range: [f32; 2]) -> TileBoxes<'a> {
    // Copied out first: the box test on plain values runs in vector registers.
    let mut boxes = [0.0; BOX_WORDS];
    found.copy_to(0, &mut boxes);
    let enter = entries(&boxes, ray, range);
    if !found.intact() {
        TileBoxes::Uncached
    } else if enter.iter().all(|&e| e == f64::INFINITY) {
        TileBoxes::Missed
    } else {
        TileBoxes::Met(enter, found)
    }
}

/// [`trace`] of `call`'s region (one that [`culls_children`]) child by child, its children's
/// boxes and its heights from its tile in the cache (the boxes first, [`tile_boxes`], the
/// heights only if the ray meets a box), or computed and cached as tile `tile` (not cached
/// where `tile` is `None`: a child's tile within a split block).
#[inline(always)]
fn trace_tile<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    tile: Option<u64>,
    call: &Call,
    boxes: TileBoxes,
    scratch: &mut Scratch,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let Call {
        corners,
        region,
        ray,
        range,
        ..
    } = *call;
    let count = region.vertex_count();
    let Scratch {
        tile: values,
        vertices: v,
        ..
    } = scratch;
    let len = BOX_WORDS + count;
    match boxes {
        TileBoxes::Missed => None,
        TileBoxes::Met(enter, found) => {
            // Where the tile is overwritten while a child's heights are read, the child's own
            // heights are computed (the same values).
            let compute = |child: &Patch, out: &mut [f32]| mesh.region_heights(corners, child, out);
            let heights = Heights::Cached {
                found,
                compute: &compute,
            };
            trace(call, Some(Children { enter, heights }), v, stats)
        }
        TileBoxes::Uncached => {
            let mut fill = |out: &mut [f32]| {
                let (boxes, heights) = out.split_at_mut(BOX_WORDS);
                mesh.region_heights(corners, region, heights);
                child_boxes(corners, region, heights, boxes, v);
            };
            let computed = match tile {
                Some(tile) => mesh.cached_or(tile, &mut values[..len], fill),
                None => {
                    fill(&mut values[..len]);
                    true
                }
            };
            stats.heights += computed as u64 * count as u64;
            let (boxes, heights) = values[..len].split_at(BOX_WORDS);
            let enter = entries(boxes, ray, range);
            let heights = Heights::Values(heights);
            trace(call, Some(Children { enter, heights }), v, stats)
        }
    }
}

/// Whether patches of `m` cells a side, too large for [`trace_patch`], are traced two levels
/// down where the cache keeps their tiles ([`trace_split`]): each child as a region that
/// [`culls_children`].
#[inline]
pub(crate) fn culls_grandchildren(m: i32) -> bool {
    m > MAX_SIDE && m % 2 == 0 && culls_children(m / 2)
}

/// Words of the split block of a region of `m` cells a side ([`split_block`]).
#[inline]
pub(crate) fn split_block_words(m: i32) -> usize {
    BOX_WORDS + CHILDREN * child_tile_words(m)
}

/// Words of the tile of a child of a region of `m` cells a side within its split block.
#[inline]
fn child_tile_words(m: i32) -> usize {
    let h = (m / 2) as usize;
    BOX_WORDS + (h + 1) * (h + 2) / 2
}

/// The most words of a split block.
const MAX_SPLIT_BLOCK: usize = BOX_WORDS + CHILDREN * MAX_TILE;

/// The nearest microtriangle of patch `id` of `mesh` (one that [`culls_grandchildren`]) hit by
/// `ray` with `t` in `[tmin, tmax]` (for [`Query::Any`], the first one found), its split block
/// in tile `tile` of the cache ([`split_block`]): the ray is tested against the patch's
/// children's boxes (each the union of the child's own children's boxes), and the children it
/// meets are traced nearest first as [`trace_tile`] traces a tile, until a hit is nearer than
/// the next box.
pub(crate) fn trace_split<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    tile: u64,
    ray: &WalkRay,
    range: [f32; 2],
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let patch = mesh.patch(id);
    let corners = mesh.base_corners(patch.prim);
    trace_split_region(mesh, &corners, &patch, tile, ray, range, query, stats)
}

/// [`trace_split`] of `patch`, a region of the triangle with corners `corners` (a patch, or a
/// leaf of the walk's hierarchy), its split block in tile `tile`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn trace_split_region<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    corners: &BaseCorners,
    patch: &Patch,
    tile: u64,
    ray: &WalkRay,
    range: [f32; 2],
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    debug_assert!(culls_grandchildren(patch.m));
    let part = child_tile_words(patch.m);
    let len = split_block_words(patch.m);
    let call = Call {
        corners,
        region: patch,
        n: mesh.n(),
        ray,
        range,
        query,
    };
    if let Some(found) = mesh.cached_tile(tile, len) {
        let mut boxes = [0.0; BOX_WORDS];
        found.copy_to(0, &mut boxes);
        let enter = entries(&boxes, ray, range);
        if found.intact() {
            // The tiles of the children the ray meets, all asked for at once.
            for (c, &e) in enter.iter().enumerate() {
                if e < f64::INFINITY {
                    found.prefetch(BOX_WORDS + c * part, part);
                }
            }
            return nearest_child(&enter, range[1], query, |c, t_hi| {
                let child = patch.child(c);
                let call = call.child(&child, t_hi);
                let boxes = found_boxes(found.part(BOX_WORDS + c * part, part), ray, call.range);
                with_scratch(|scratch| trace_tile(mesh, None, &call, boxes, scratch, stats))
            });
        }
    }
    trace_split_computed(mesh, &call, tile, stats)
}

/// [`trace_split_region`] of `call`'s region where the cache does not hold its split block
/// (tile `tile`), or it was overwritten while its boxes were read: the block computed, and
/// cached where there is room, its children traced from it. Out of line: the common path stays
/// short.
#[cold]
#[inline(never)]
fn trace_split_computed<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    call: &Call,
    tile: u64,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let Call {
        corners,
        region: patch,
        ray,
        range,
        query,
        ..
    } = *call;
    let part = child_tile_words(patch.m);
    let len = split_block_words(patch.m);
    with_scratch(|scratch| {
        let Scratch {
            split, vertices: v, ..
        } = &mut *scratch;
        let block = &mut split[..len];
        let computed = mesh.cached_or(tile, block, |out| split_block(mesh, corners, patch, out, v));
        stats.heights += computed as u64 * patch.vertex_count() as u64;
        let enter = entries(&block[..BOX_WORDS], ray, range);
        nearest_child(&enter, range[1], query, |c, t_hi| {
            let child = patch.child(c);
            let call = call.child(&child, t_hi);
            let (boxes, heights) = block[BOX_WORDS + c * part..][..part].split_at(BOX_WORDS);
            let enter = entries(boxes, ray, call.range);
            let heights = Heights::Values(heights);
            trace(&call, Some(Children { enter, heights }), v, stats)
        })
    })
}

/// The split block of `patch` (of the triangle with corners `c`, a region that
/// [`culls_grandchildren`]) into `out` ([`split_block_words`] of them): its children's boxes
/// (each the union of the child's own four, laid out as a tile's), then each child's tile (its
/// children's boxes, then its heights), from the patch's heights computed once.
fn split_block<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    c: &BaseCorners,
    patch: &Patch,
    out: &mut [f32],
    v: &mut Vertices,
) {
    let mut all = [0.0; (SPLIT_SIDE + 1) * (SPLIT_SIDE + 2) / 2];
    let all = &mut all[..patch.vertex_count()];
    mesh.region_heights(c, patch, all);
    let (union, tiles) = out.split_at_mut(BOX_WORDS);
    for (i, values) in tiles
        .chunks_exact_mut(child_tile_words(patch.m))
        .enumerate()
    {
        let child = patch.child(i);
        let (boxes, heights) = values.split_at_mut(BOX_WORDS);
        for (h, &at) in heights.iter_mut().zip(child_at(patch, &child)) {
            *h = all[at as usize];
        }
        child_boxes(c, &child, heights, boxes, v);
        for k in 0..3 {
            let (lo, hi) = (&boxes[k * CHILDREN..], &boxes[(3 + k) * CHILDREN..]);
            union[k * CHILDREN + i] = lo[..CHILDREN].iter().fold(f32::INFINITY, |a, &x| a.min(x));
            union[(3 + k) * CHILDREN + i] = hi[..CHILDREN]
                .iter()
                .fold(f32::NEG_INFINITY, |a, &x| a.max(x));
        }
    }
}

/// The nearest hit among the children a ray meets (`enter`, from [`entries`]): `hit(c, t_hi)`
/// finds child `c`'s nearest hit with `t` at most `t_hi`; the children are tried nearest entry
/// first, each up to the best hit so far, until one's entry is beyond it (for [`Query::Any`],
/// until one has a hit).
#[inline(always)]
fn nearest_child(
    enter: &[f64; CHILDREN],
    tmax: f32,
    query: Query,
    mut hit: impl FnMut(usize, f32) -> Option<MicroHit>,
) -> Option<MicroHit> {
    let mut order = [0; CHILDREN];
    let mut met = 0;
    for c in 0..CHILDREN {
        if enter[c] < f64::INFINITY {
            let mut i = met;
            while i > 0 && enter[order[i - 1]] > enter[c] {
                order[i] = order[i - 1];
                i -= 1;
            }
            order[i] = c;
            met += 1;
        }
    }
    let mut best: Option<MicroHit> = None;
    for &c in &order[..met] {
        let t_hi = best.map_or(tmax, |h| h.t);
        if enter[c] > t_hi as f64 {
            break;
        }
        if let Some(h) = hit(c, t_hi) {
            best = Some(h);
            if query == Query::Any {
                break;
            }
        }
    }
    best
}

/// Patch `region`'s children's boxes (of the triangle with corners `corners`), its heights
/// `heights` (by vertex number), into `boxes` ([`BOX_WORDS`]): each box
/// bounds the child's displaced grid vertices as [`Vertices::fill`] computes them (the points
/// its cells are tested on), padded outwards by more than [`PAD`] times its largest coordinate.
/// `v` is a table to work in.
pub(crate) fn child_boxes(
    corners: &BaseCorners,
    region: &Patch,
    heights: &[f32],
    boxes: &mut [f32],
    v: &mut Vertices,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor supports AVX2, the only feature `child_boxes_avx2` enables.
        return unsafe { child_boxes_avx2(corners, region, heights, boxes, v) };
    }
    child_boxes_lanes(corners, region, heights, boxes, v)
}

/// [`child_boxes_lanes`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn child_boxes_avx2(
    corners: &BaseCorners,
    region: &Patch,
    heights: &[f32],
    boxes: &mut [f32],
    v: &mut Vertices,
) {
    child_boxes_lanes(corners, region, heights, boxes, v)
}

/// [`child_boxes`], with whatever vectors the caller is compiled for.
#[inline(always)]
fn child_boxes_lanes(
    corners: &BaseCorners,
    region: &Patch,
    heights: &[f32],
    boxes: &mut [f32],
    v: &mut Vertices,
) {
    // The region's points once (the lanes past its vertices are computed from whatever the
    // table holds there, and not read), each child's box from those of its vertices.
    let count = region.vertex_count();
    v.heights[..count].copy_from_slice(&heights[..count]);
    v.fill(corners, region, None);
    for c in 0..CHILDREN {
        let at = child_at(region, &region.child(c));
        for k in 0..3 {
            let point = &v.point[k];
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for &i in at {
                let x = point[i as usize];
                lo = if x < lo { x } else { lo };
                hi = if x > hi { x } else { hi };
            }
            // Twice `PAD`, less at most half an ulp of rounding.
            let pad = lo.abs().max(hi.abs()) * (2.0 * PAD as f32) + f32::MIN_POSITIVE;
            boxes[k * CHILDREN + c] = lo - pad;
            boxes[(3 + k) * CHILDREN + c] = hi + pad;
        }
    }
}

/// Where `ray` enters each child's box (`boxes`, as [`child_boxes`] lays them out) within
/// `[tmin, tmax]`, the box's interval padded by [`PAD`]; infinity where it misses it.
#[inline(always)]
fn entries(boxes: &[f32], ray: &WalkRay, range: [f32; 2]) -> [f64; CHILDREN] {
    let boxes: &[f32; BOX_WORDS] = boxes[..BOX_WORDS].try_into().expect("a tile's boxes");
    let (o, r) = (ray.line.o.to_array(), ray.inverse);
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the processor supports AVX, the only feature `entries_avx` enables.
            return unsafe { entries_avx(boxes, o, r, range) };
        }
        // SAFETY: every x86-64 processor has SSE2, the only feature `entries_sse2` enables.
        unsafe { entries_sse2(boxes, o, r, range) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    entries_lanes(boxes, o, r, range)
}

/// [`entries`] of a ray from `o` whose direction's reciprocals are `r`, child by child. The
/// boxes' corners and the ray are finite, so no value here is NaN, and the lesser and greater
/// of two are plain comparisons.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn entries_lanes(
    boxes: &[f32; BOX_WORDS],
    o: [f64; 3],
    r: [f64; 3],
    [tmin, tmax]: [f32; 2],
) -> [f64; CHILDREN] {
    let less = |a: f64, b: f64| if a < b { a } else { b };
    let more = |a: f64, b: f64| if a > b { a } else { b };
    let (mut near, mut far) = ([f64::NEG_INFINITY; CHILDREN], [f64::INFINITY; CHILDREN]);
    for k in 0..3 {
        for c in 0..CHILDREN {
            let t0 = (boxes[k * CHILDREN + c] as f64 - o[k]) * r[k];
            let t1 = (boxes[(3 + k) * CHILDREN + c] as f64 - o[k]) * r[k];
            near[c] = more(near[c], less(t0, t1));
            far[c] = less(far[c], more(t0, t1));
        }
    }
    let (tmin, tmax) = (tmin as f64, tmax as f64);
    let mut enter = [f64::INFINITY; CHILDREN];
    for c in 0..CHILDREN {
        let lo = near[c] * if near[c] > 0.0 { 1.0 - PAD } else { 1.0 + PAD };
        let hi = far[c] * if far[c] > 0.0 { 1.0 + PAD } else { 1.0 - PAD };
        let (lo, hi) = (more(lo, tmin), less(hi, tmax));
        if lo <= hi {
            enter[c] = lo;
        }
    }
    enter
}

/// [`entries_lanes`] in SSE2 registers, children 0 and 1 in one, 2 and 3 in the other: the same
/// operations in the same order, `minpd` and `maxpd` being `less` and `more` exactly.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse2")]
#[inline]
fn entries_sse2(
    boxes: &[f32; BOX_WORDS],
    o: [f64; 3],
    r: [f64; 3],
    [tmin, tmax]: [f32; 2],
) -> [f64; CHILDREN] {
    use std::arch::x86_64::*;
    let select =
        |c: __m128d, a: __m128d, b: __m128d| _mm_or_pd(_mm_and_pd(c, a), _mm_andnot_pd(c, b));
    let (zero, inf) = (_mm_setzero_pd(), _mm_set1_pd(f64::INFINITY));
    let (shrink, grow) = (_mm_set1_pd(1.0 - PAD), _mm_set1_pd(1.0 + PAD));
    let (tmin, tmax) = (_mm_set1_pd(tmin as f64), _mm_set1_pd(tmax as f64));
    let mut enter = [0.0; CHILDREN];
    for h in 0..2 {
        let pair = |i: usize| _mm_set_pd(boxes[i + 2 * h + 1] as f64, boxes[i + 2 * h] as f64);
        let (mut near, mut far) = (_mm_set1_pd(f64::NEG_INFINITY), inf);
        for k in 0..3 {
            let (ok, rk) = (_mm_set1_pd(o[k]), _mm_set1_pd(r[k]));
            let t0 = _mm_mul_pd(_mm_sub_pd(pair(k * CHILDREN), ok), rk);
            let t1 = _mm_mul_pd(_mm_sub_pd(pair((3 + k) * CHILDREN), ok), rk);
            near = _mm_max_pd(near, _mm_min_pd(t0, t1));
            far = _mm_min_pd(far, _mm_max_pd(t0, t1));
        }
        let lo = _mm_mul_pd(near, select(_mm_cmpgt_pd(near, zero), shrink, grow));
        let hi = _mm_mul_pd(far, select(_mm_cmpgt_pd(far, zero), grow, shrink));
        let (lo, hi) = (_mm_max_pd(lo, tmin), _mm_min_pd(hi, tmax));
        let met = select(_mm_cmple_pd(lo, hi), lo, inf);
        enter[2 * h] = _mm_cvtsd_f64(met);
        enter[2 * h + 1] = _mm_cvtsd_f64(_mm_unpackhi_pd(met, met));
    }
    enter
}

/// [`entries_lanes`] in AVX registers, the four children in one: the same operations in the
/// same order as [`entries_sse2`], two lanes at a time there.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn entries_avx(
    boxes: &[f32; BOX_WORDS],
    o: [f64; 3],
    r: [f64; 3],
    [tmin, tmax]: [f32; 2],
) -> [f64; CHILDREN] {
    use std::arch::x86_64::*;
    // `blendv(b, a, c)` takes `a` where `c` is set.
    let select = |c: __m256d, a: __m256d, b: __m256d| _mm256_blendv_pd(b, a, c);
    let run = |i: usize| {
        let four: &[f32; CHILDREN] = boxes[i..i + CHILDREN].try_into().expect("four corners");
        // SAFETY: `four` is four readable `f32`s; an unaligned load takes any address.
        _mm256_cvtps_pd(unsafe { _mm_loadu_ps(four.as_ptr()) })
    };
    let (zero, inf) = (_mm256_setzero_pd(), _mm256_set1_pd(f64::INFINITY));
    let (shrink, grow) = (_mm256_set1_pd(1.0 - PAD), _mm256_set1_pd(1.0 + PAD));
    let (tmin, tmax) = (_mm256_set1_pd(tmin as f64), _mm256_set1_pd(tmax as f64));
    let (mut near, mut far) = (_mm256_set1_pd(f64::NEG_INFINITY), inf);
    for k in 0..3 {
        let (ok, rk) = (_mm256_set1_pd(o[k]), _mm256_set1_pd(r[k]));
        let t0 = _mm256_mul_pd(_mm256_sub_pd(run(k * CHILDREN), ok), rk);
        let t1 = _mm256_mul_pd(_mm256_sub_pd(run((3 + k) * CHILDREN), ok), rk);
        near = _mm256_max_pd(near, _mm256_min_pd(t0, t1));
        far = _mm256_min_pd(far, _mm256_max_pd(t0, t1));
    }
    let positive = |x: __m256d| _mm256_cmp_pd::<_CMP_GT_OQ>(x, zero);
    let lo = _mm256_mul_pd(near, select(positive(near), shrink, grow));
    let hi = _mm256_mul_pd(far, select(positive(far), grow, shrink));
    let (lo, hi) = (_mm256_max_pd(lo, tmin), _mm256_min_pd(hi, tmax));
    let met = select(_mm256_cmp_pd::<_CMP_LE_OQ>(lo, hi), lo, inf);
    let mut enter = [0.0; CHILDREN];
    // SAFETY: `enter` is four writable `f64`s; an unaligned store takes any address.
    unsafe { _mm256_storeu_pd(enter.as_mut_ptr(), met) };
    enter
}

/// What [`trace`] is asked: `region` (at most [`MAX_SIDE`] cells a side, or, for a region
/// traced two levels down, the call its children's are made from) of the triangle with corners
/// `corners`, in a grid of `n` cells a side, against `ray` with `t` in `range`.
#[derive(Clone, Copy)]
pub(crate) struct Call<'a> {
    pub corners: &'a BaseCorners,
    pub region: &'a Patch,
    pub n: u32,
    pub ray: &'a WalkRay,
    pub range: [f32; 2],
    pub query: Query,
}

impl Call<'_> {
    /// The same call for `child`, a child of its region, with `t` up to `t_hi`.
    #[inline]
    fn child<'b>(&'b self, child: &'b Patch, t_hi: f32) -> Call<'b> {
        Call {
            region: child,
            range: [self.range[0], t_hi],
            ..*self
        }
    }
}

/// A patch's heights and where the ray enters its children's boxes ([`entries`]).
#[derive(Clone, Copy)]
pub(crate) struct Children<'a> {
    enter: [f64; CHILDREN],
    heights: Heights<'a>,
}

/// Where a patch's heights are.
#[derive(Clone, Copy)]
pub(crate) enum Heights<'a> {
    /// Here, by vertex number.
    Values(&'a [f32]),
    /// In its tile in the cache, after its children's boxes (read in place), and computed by
    /// `compute` (a region's heights, by vertex number) for a child whose heights were
    /// overwritten while they were read.
    Cached {
        found: Found<'a>,
        compute: &'a dyn Fn(&Patch, &mut [f32]),
    },
}

/// The nearest microtriangle of `call`'s region hit by its ray (for [`Query::Any`], the first
/// one found): with `children`, only the children the ray meets, nearest first; else all of
/// it, its grid vertices' heights in `v` (by vertex number).
pub(crate) fn trace(
    call: &Call,
    children: Option<Children>,
    v: &mut Vertices,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor supports AVX2, the only feature `trace_avx2` enables.
        return unsafe { trace_avx2(call, children, v, stats) };
    }
    trace_lanes::<false>(call, children, v, stats)
}

/// [`trace_lanes`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn trace_avx2(
    call: &Call,
    children: Option<Children>,
    v: &mut Vertices,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    trace_lanes::<true>(call, children, v, stats)
}

/// [`trace`], with whatever vectors the caller is compiled for, and AVX2 instructions for the
/// cells' sign tests where `AVX2` (set only where the processor has them).
#[inline(always)]
fn trace_lanes<const AVX2: bool>(
    call: &Call,
    children: Option<Children>,
    v: &mut Vertices,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let Some(Children { enter, heights }) = children else {
        return trace_region::<AVX2>(call, v, stats);
    };
    let Call {
        region,
        range: [_, tmax],
        query,
        ..
    } = *call;
    nearest_child(&enter, tmax, query, |c, t_hi| {
        let child = region.child(c);
        // Whole lanes (the ones past the child's vertices are read but not used), in loops of
        // a fixed length.
        let at = child_at_lanes(region, &child);
        let lanes = v.heights[..at.len()]
            .chunks_exact_mut(LANES)
            .zip(at.chunks_exact(LANES));
        match heights {
            Heights::Values(heights) => {
                for (h, at) in lanes {
                    for l in 0..LANES {
                        h[l] = heights[at[l] as usize];
                    }
                }
            }
            Heights::Cached { found, compute } => {
                for (h, at) in lanes {
                    for l in 0..LANES {
                        h[l] = f32::from_bits(found.word(BOX_WORDS + at[l] as usize));
                    }
                }
                if !found.intact() {
                    let count = child.vertex_count();
                    compute(&child, &mut v.heights[..count]);
                    stats.heights += count as u64;
                }
            }
        }
        trace_region::<AVX2>(&call.child(&child, t_hi), v, stats)
    })
}

/// [`trace_lanes`] of a whole region, its grid vertices' heights in `v`.
#[inline(always)]
fn trace_region<const AVX2: bool>(
    call: &Call,
    v: &mut Vertices,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let Call {
        corners,
        region,
        ray,
        range: [tmin, tmax],
        query,
        ..
    } = *call;
    debug_assert!((1..=MAX_SIDE).contains(&region.m));
    v.fill(corners, region, Some(&ray.watertight));
    let m = region.m as usize;
    stats.cells += (m * m) as u64;
    let mut best: Option<MicroHit> = None;
    for batch in &BATCHES[m][..BATCH_COUNT[m]] {
        let [ia, ib, ic] = batch.at.map(usize::from);
        let mut bits = v.passing::<AVX2>(ia, ib, ic) & batch.lanes as u32;
        while bits != 0 {
            let l = bits.trailing_zeros();
            bits &= bits - 1;
            let t_hi = best.map_or(tmax, |h| h.t);
            if let Some(hit) = v.hit(call, batch, l, [tmin, t_hi]) {
                best = Some(hit);
                if query == Query::Any {
                    return best;
                }
            }
        }
    }
    best
}

/// Four cells of a row tested at once: the vertex numbers of their first, second and third
/// vertices in the first lane (the others follow), which lanes are cells, and where the first
/// is in the region's own frame.
#[derive(Debug, Clone, Copy)]
struct Batch {
    at: [u8; 3],
    lanes: u8,
    upper: bool,
    row: u8,
    column: u8,
}

/// The most batches of a region: rows of `m, m - 1, ..., 1` lower and `m - 1, ..., 0` upper
/// cells, four at a time.
const MAX_BATCHES: usize = batch_count(MAX_SIDE as usize);

const fn batch_count(m: usize) -> usize {
    let mut count = 0;
    let mut a = 0;
    while a < m {
        count += (m - a).div_ceil(CELLS) + (m - a - 1).div_ceil(CELLS);
        a += 1;
    }
    count
}

/// Batches of a region of `m` cells a side, by `m`, row by row, lower cells before upper ones.
/// In its own frame, row `a` of vertices starts at number `a (2m + 3 - a) / 2`; its lower
/// cells are `(a+1, b), (a, b+1), (a, b)`, its upper ones `(a, b+1), (a+1, b), (a+1, b+1)`,
/// the order of `Cell::vertices` (a region pointing the other way mirrors its frame, and with
/// it which cells are upper).
const BATCHES: [[Batch; MAX_BATCHES]; MAX_SIDE as usize + 1] = {
    let blank = Batch {
        at: [0; 3],
        lanes: 0,
        upper: false,
        row: 0,
        column: 0,
    };
    let mut t = [[blank; MAX_BATCHES]; MAX_SIDE as usize + 1];
    let mut m = 1;
    while m <= MAX_SIDE as usize {
        let (mut k, mut row, mut a) = (0, 0, 0);
        while a < m {
            let next = row + m + 1 - a;
            let mut upper = 0;
            while upper < 2 {
                let (count, at) = if upper == 0 {
                    (m - a, [next, row + 1, row])
                } else {
                    (m - a - 1, [row + 1, next, next + 1])
                };
                let mut b = 0;
                while b < count {
                    let left = if count - b < CELLS { count - b } else { CELLS };
                    t[m][k] = Batch {
                        at: [(at[0] + b) as u8, (at[1] + b) as u8, (at[2] + b) as u8],
                        lanes: (1 << left) - 1,
                        upper: upper == 1,
                        row: a as u8,
                        column: b as u8,
                    };
                    k += 1;
                    b += CELLS;
                }
                upper += 1;
            }
            row = next;
            a += 1;
        }
        m += 1;
    }
    t
};

/// [`batch_count`] by `m`.
const BATCH_COUNT: [usize; MAX_SIDE as usize + 1] = {
    let mut t = [0; MAX_SIDE as usize + 1];
    let mut m = 0;
    while m <= MAX_SIDE as usize {
        t[m] = batch_count(m);
        m += 1;
    }
    t
};

#[cfg(test)]
mod tests {
    use glam::{Vec2, Vec3};

    use super::*;
    use crate::displacement::Fbm;
    use crate::grid::Cell;
    use crate::leaf::Rng;
    use crate::mesh::MeshData;

    /// Two triangles of a quad far from the origin, with normals tilted every way (past 90
    /// degrees from the face for `wild`, so that shells fold), displaced by a strong noise.
    fn mesh(r: &mut Rng, n: u32, per_side: u32, wild: bool) -> DisplacedMesh<Fbm> {
        tilted_mesh(r, n, per_side, if wild { 1.6 } else { 0.5 })
    }

    /// [`mesh`] with its normals tilted by up to `tilt` (as a vector added to the face's).
    fn tilted_mesh(r: &mut Rng, n: u32, per_side: u32, tilt: f32) -> DisplacedMesh<Fbm> {
        let o = Vec3::new(40.0, -3.0, 7.0);
        let positions = vec![
            o,
            o + Vec3::new(1.0, 0.1, 0.0),
            o + Vec3::new(1.1, 1.0, 0.2),
            o + Vec3::new(0.0, 0.9, -0.1),
        ];
        let normals = (0..4).map(|_| Vec3::Z + r.vec() * tilt).collect();
        let data = MeshData {
            positions,
            normals,
            uvs: Some(vec![Vec2::ZERO; 4]),
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        let fbm = Fbm {
            amplitude: 0.25,
            frequency: 3.0,
            seed: (r.next() * 1000.0) as u32,
            ..Fbm::TERRAIN
        };
        DisplacedMesh::builder(data, fbm)
            .resolution(n)
            .patches(per_side)
            .build()
            .unwrap()
    }

    /// The nearest hit (or whether there is one, for `Query::Any`) among the microtriangles of
    /// `patch`, each tested alone on `surface_vertex`'s points, as the walk tests a cell.
    fn reference(
        mesh: &DisplacedMesh<Fbm>,
        patch: &Patch,
        ray: &WalkRay,
        [tmin, tmax]: [f32; 2],
    ) -> Option<MicroHit> {
        let n = mesh.n();
        let mut best: Option<MicroHit> = None;
        for index in 0..n * n {
            let cell = Cell::from_index(index, n);
            let g = cell.vertices();
            if !g.iter().all(|g| patch.contains(g)) {
                continue;
            }
            let p = g.map(|g| mesh.surface_vertex(patch.prim, &g).point);
            let t_hi = best.map_or(tmax, |h| h.t);
            if ray
                .watertight
                .intersect(p[0], p[1], p[2], tmin, t_hi)
                .is_none()
            {
                continue;
            }
            if let Some(h) = MicroHit::refined(ray, patch.prim, g, p, [tmin, t_hi], n) {
                best = Some(h);
            }
        }
        best
    }

    /// A `t` range for a test ray: mostly the whole ray, a fifth of the time a window.
    fn t_range(r: &mut Rng) -> [f32; 2] {
        if r.next() < 0.2 {
            [r.next() * 2.0, 2.0 + r.next() * 2.0]
        } else {
            [0.0, f32::INFINITY]
        }
    }

    /// `count` rays at `patch` ([`ray`]), each with its [`t_range`].
    fn ray_batch(
        r: &mut Rng,
        mesh: &DisplacedMesh<Fbm>,
        patch: &Patch,
        count: usize,
    ) -> Vec<(WalkRay, [f32; 2])> {
        (0..count)
            .map(|_| {
                let range = t_range(r);
                (ray(r, mesh, patch), range)
            })
            .collect()
    }

    /// The rays of a test hit often enough, and miss often enough, to test both.
    fn assert_some_hit_some_miss(hits: u32, rays: u32) {
        assert!(
            hits > rays / 3 && hits < rays - rays / 10,
            "{hits} hits of {rays} rays"
        );
    }

    /// A ray at a random cell of `patch`: through one of its vertices, a point of an edge or
    /// of its inside, nearly along its plane, or anywhere near it.
    fn ray(r: &mut Rng, mesh: &DisplacedMesh<Fbm>, patch: &Patch) -> WalkRay {
        let (a, b) = ((r.next() * patch.m as f32) as i32, r.next());
        let b = (b * (patch.m - a) as f32) as i32;
        let g = [
            patch.local(a + 1, b),
            patch.local(a, b + 1),
            patch.local(a, b),
        ];
        let [p, q, s] = g.map(|g| mesh.surface_vertex(patch.prim, &g).point);
        let (x, y) = (r.next(), r.next());
        let (x, y) = if x + y > 1.0 {
            (1.0 - x, 1.0 - y)
        } else {
            (x, y)
        };
        let target = match (r.next() * 5.0) as u32 {
            0 => p,
            1 => p + (q - p) * x,
            2 => p + (q - p) * x + (s - p) * y,
            3 => {
                let normal = (q - p).cross(s - p);
                let o = p + (q - p) * (-3.0 - x) + normal * (r.signed() * 1e-3);
                return WalkRay::new(o, p + (s - p) * y - o).unwrap();
            }
            _ => p + r.vec() * 0.05,
        };
        let o = target + r.vec() * 2.0;
        WalkRay::new(o, target - o).unwrap()
    }

    /// Both paths of [`trace`] (AVX2 where the processor has it, and the portable one), on
    /// whole patches and child by child where patches keep their children's boxes, find the
    /// reference's nearest hit, bit for bit, on every side of patch from 1 to [`MAX_SIDE`]
    /// cells, lower and upper, on tame and folded shells; any-hit queries find a hit exactly
    /// when there is one; the table holds `surface_vertex`'s points; and the children's boxes
    /// leave cells out.
    #[test]
    fn same_hits_as_every_microtriangle_tested_alone() {
        let mut r = Rng(0x2545_f491_4f6c_dd1d);
        let (mut hits, mut rays, mut ties) = (0, 0, 0);
        let (mut whole_cells, mut child_cells) = (0, 0);
        for (n, per_side) in [
            (8, 1),
            (14, 2),
            (12, 3),
            (16, 4),
            (40, 8),
            (36, 6),
            (12, 6),
            (6, 6),
        ] {
            for wild in [false, true] {
                let mesh = mesh(&mut r, n, per_side, wild);
                for id in 0..mesh.patch_count() {
                    let patch = mesh.patch(id);
                    assert!(patch.m <= MAX_SIDE);
                    let corners = mesh.base_corners(patch.prim);
                    let mut v = Vertices::BLANK;
                    let count = patch.vertex_count();
                    let mut heights = vec![0.0; count];
                    mesh.heights_into(&corners, &patch, None, &mut heights);
                    let culls = culls_children(patch.m);
                    let mut boxes = [0.0; BOX_WORDS];
                    if culls {
                        let mut work = Vertices::BLANK;
                        child_boxes(&corners, &patch, &heights, &mut boxes, &mut work);
                    }
                    for _ in 0..60 {
                        let ray = ray(&mut r, &mesh, &patch);
                        let range = t_range(&mut r);
                        let want = reference(&mesh, &patch, &ray, range);
                        let key =
                            |h: Option<MicroHit>| h.map(|h| (h.t.to_bits(), h.u, h.v, h.cell));
                        let mut stats = WalkStats::default();
                        let call = |query| Call {
                            corners: &corners,
                            region: &patch,
                            n,
                            ray: &ray,
                            range,
                            query,
                        };
                        let children = culls.then(|| Children {
                            enter: entries(&boxes, &ray, range),
                            heights: Heights::Values(&heights),
                        });
                        // Each trace of children leaves a child's heights in the table.
                        let mut run = |c: Option<Children>, avx2: bool, query, stats: &mut _| {
                            v.heights[..count].copy_from_slice(&heights);
                            let call = call(query);
                            if avx2 {
                                #[cfg(target_arch = "x86_64")]
                                // SAFETY: asked for only where the processor supports AVX2.
                                return unsafe { trace_avx2(&call, c, &mut v, stats) };
                            }
                            trace_lanes::<false>(&call, c, &mut v, stats)
                        };
                        let avx2 = cfg!(target_arch = "x86_64")
                            && std::arch::is_x86_feature_detected!("avx2");
                        let mut paths = vec![run(None, false, Query::Nearest, &mut stats)];
                        if avx2 {
                            paths.push(run(None, true, Query::Nearest, &mut stats));
                        }
                        whole_cells += stats.cells;
                        let mut culled = vec![];
                        if culls {
                            let mut stats = WalkStats::default();
                            culled.push(run(children, false, Query::Nearest, &mut stats));
                            if avx2 {
                                culled.push(run(children, true, Query::Nearest, &mut stats));
                            }
                            child_cells += stats.cells;
                        }
                        // A ray through an edge or vertex hits the cells there at the same `t`:
                        // the reference (cell order) and the rows (row order) may name different
                        // ones.
                        let t = |h: Option<MicroHit>| h.map(|h| h.t.to_bits());
                        assert_eq!(t(paths[0]), t(want), "N={n} P={per_side} patch {id}");
                        if key(paths[0]) != key(want) {
                            ties += 1;
                        }
                        for got in &paths[1..] {
                            assert_eq!(key(*got), key(paths[0]));
                        }
                        for got in &culled {
                            assert_eq!(t(*got), t(want), "N={n} P={per_side} patch {id}, culled");
                            assert_eq!(key(*got), key(culled[0]));
                        }
                        let mut any = vec![run(None, avx2, Query::Any, &mut stats)];
                        if culls {
                            any.push(run(children, avx2, Query::Any, &mut stats));
                        }
                        for got in any {
                            assert_eq!(got.is_some(), want.is_some());
                        }
                        hits += want.is_some() as u32;
                        rays += 1;
                    }
                    v.heights[..count].copy_from_slice(&heights);
                    v.fill(&corners, &patch, None);
                    patch.for_each_vertex(|i, g| {
                        let sv = mesh.surface_vertex(patch.prim, &g);
                        assert_eq!(v.point(i), sv.point, "vertex {g:?}");
                    });
                }
            }
        }
        // Enough of both answers for the comparison to mean something.
        assert_some_hit_some_miss(hits, rays);
        assert!(ties < hits / 4, "{ties} ties of {hits} hits");
        assert!(
            child_cells > 0 && child_cells < whole_cells / 2,
            "children tested {child_cells} cells, whole patches {whole_cells}"
        );
    }

    /// Patches traced two levels down ([`trace_split`]) find the reference's nearest hit, bit
    /// for bit, on the pass that fills their tiles and on the passes that read them, with a
    /// cache that keeps every tile and one that keeps a few; any-hit queries find a hit exactly
    /// when there is one.
    #[test]
    fn split_patches_same_hits_as_every_microtriangle_tested_alone() {
        let mut r = Rng(0x9e37_79b9_7f4a_7c15);
        let (mut hits, mut rays) = (0, 0);
        for (n, per_side) in [(32, 2), (24, 2), (16, 1)] {
            for (wild, limit) in [(false, 64 << 20), (true, 64 << 20), (false, 6 << 10)] {
                let mesh = mesh(&mut r, n, per_side, wild).with_cache_bytes(limit);
                let batches: Vec<_> = (0..mesh.patch_count())
                    .map(|id| ray_batch(&mut r, &mesh, &mesh.patch(id), 40))
                    .collect();
                // The patches in turn, so that the small cache keeps some blocks of the first
                // pass and loses others.
                for _pass in 0..2 {
                    for (id, batch) in (0..).zip(&batches) {
                        let patch = mesh.patch(id);
                        assert!(culls_grandchildren(patch.m), "m {}", patch.m);
                        let tiles = mesh.split_tile(id).expect("a cache");
                        for (ray, range) in batch {
                            let want = reference(&mesh, &patch, ray, *range);
                            let mut stats = WalkStats::default();
                            let trace = |query, stats: &mut WalkStats| {
                                trace_split(&mesh, id, tiles, ray, *range, query, stats)
                            };
                            let got = trace(Query::Nearest, &mut stats);
                            let t = |h: Option<MicroHit>| h.map(|h| h.t.to_bits());
                            assert_eq!(t(got), t(want), "N={n} P={per_side} patch {id}");
                            let any = trace(Query::Any, &mut stats);
                            assert_eq!(any.is_some(), want.is_some());
                            hits += want.is_some() as u32;
                            rays += 1;
                        }
                    }
                }
                let stats = mesh.cache_stats();
                assert!(stats.bytes <= limit as u64, "{stats:?}");
                assert!(stats.hits > 0, "{stats:?}");
                // The small cache loses tiles and fills them again.
                let tiles = mesh.patch_count() as u64;
                assert_eq!(
                    limit < 1 << 20,
                    stats.misses > tiles,
                    "{stats:?} of {tiles} tiles"
                );
            }
        }
        assert_some_hit_some_miss(hits, rays);
    }

    /// Patches that split, traced by the walk's hierarchy down to leaves of 12 or 16 cells
    /// traced two levels down from the cache (or walked cell to cell without one), find the
    /// hits of every microtriangle tested alone: cold, warm, and with a cache that loses tiles.
    #[test]
    fn walked_patches_with_split_leaves_same_hits_as_every_microtriangle_tested_alone() {
        let mut r = Rng(0x2545_f491_4f6c_dd1d);
        let (mut hits, mut rays) = (0, 0);
        for (n, per_side) in [(64, 2), (96, 2), (128, 2)] {
            // Normals parallel (both triangles walked), nearly (one walked: this far from the
            // origin, walls twist past rounding at once) or tilted past 90 degrees (the general
            // route).
            let cases = [
                (0.0, 64 << 20),
                (0.002, 64 << 20),
                (1.6, 64 << 20),
                (0.0, 8 << 10),
                (0.0, 0),
            ];
            for (tilt, limit) in cases {
                let mesh = tilted_mesh(&mut r, n, per_side, tilt).with_cache_bytes(limit);
                let walked = mesh.stats().walk;
                assert_eq!(walked > 0, tilt < 0.01, "{:?}", mesh.stats());
                for id in 0..mesh.patch_count() {
                    let patch = mesh.patch(id);
                    assert!(mesh.splits(&patch), "N={n} P={per_side}");
                    if limit > 0 && mesh.walks(id) {
                        assert!(mesh.leaf_split_tile(id, 0).is_some(), "N={n}");
                    }
                    let batch = ray_batch(&mut r, &mesh, &patch, 25);
                    for _pass in 0..2 {
                        for (ray, [tmin, tmax]) in &batch {
                            let want = reference(&mesh, &patch, ray, [*tmin, *tmax]);
                            let mut stats = WalkStats::default();
                            let mut trace = |query| {
                                crate::geometry::trace_patch(
                                    &mesh, id, ray, *tmin, *tmax, query, &mut stats,
                                )
                            };
                            let got = trace(Query::Nearest);
                            let t = |h: Option<MicroHit>| h.map(|h| h.t.to_bits());
                            assert_eq!(
                                t(got),
                                t(want),
                                "N={n} tilt {tilt} limit {limit} patch {id}"
                            );
                            let any = trace(Query::Any);
                            assert_eq!(any.is_some(), want.is_some());
                            hits += want.is_some() as u32;
                            rays += 1;
                        }
                    }
                }
                let stats = mesh.cache_stats();
                assert!(stats.bytes <= limit as u64, "{stats:?}");
                assert_eq!(limit > 0 && walked > 0, stats.hits > 0, "{stats:?}");
            }
        }
        assert_some_hit_some_miss(hits, rays);
    }

    /// A region's hull ([`crate::shell::HullRay`]) over the least and greatest of its vertices'
    /// heights holds every one of its displaced grid vertices: a ray towards one, from any side
    /// (grazing ones too), enters the hull before it reaches the vertex.
    #[test]
    fn hulls_hold_every_displaced_point() {
        use crate::shell::{HullRay, Line};
        let mut r = Rng(0x1234_5678_9abc_def1);
        let mut tested = 0;
        for tilt in [0.0, 0.002, 0.5, 1.6] {
            let mesh = tilted_mesh(&mut r, 64, 1, tilt);
            let n = mesh.n();
            for prim in 0..2 {
                let corners = mesh.base_corners(prim);
                let heights = mesh.info(prim).bounds;
                let rounding = corners.rounding(heights);
                let height = heights[0].abs().max(heights[1].abs()) as f64;
                // The triangle, and one region of each level down to 8 cells a side.
                let mut regions = vec![mesh.patch(prim)];
                while regions.last().unwrap().m > 8 {
                    let last = *regions.last().unwrap();
                    regions.push(last.child((r.next() * 4.0) as usize));
                }
                for region in regions {
                    let mut points = Vec::new();
                    region.for_each_vertex(|_, g| points.push(mesh.surface_vertex(prim, &g)));
                    let lo = points.iter().fold(f32::INFINITY, |m, v| m.min(v.height));
                    let hi = points
                        .iter()
                        .fold(f32::NEG_INFINITY, |m, v| m.max(v.height));
                    for v in &points {
                        // From far along a random direction, or nearly along the surface.
                        let away = if r.next() < 0.5 {
                            r.vec()
                        } else {
                            let normal = v.normal.normalize();
                            let along = r.vec().reject_from(normal);
                            along + normal * (r.signed() * 1e-3)
                        };
                        let o = v.point + away.normalize() * (0.5 + 4.0 * r.next());
                        let line = Line {
                            o: o.as_dvec3(),
                            d: v.point.as_dvec3() - o.as_dvec3(),
                        };
                        let hull =
                            HullRay::new(&corners.corner_lines(), n, &line, rounding, height);
                        let c = region.corners.map(|g| hull.project(&g));
                        let entry = hull.entry([&c[0], &c[1], &c[2]], [lo, hi], [0.0, 1.0]);
                        assert!(
                            entry.is_some_and(|t| t <= 1.0),
                            "tilt {tilt} region {region:?}: {entry:?}"
                        );
                        // The same hull from its slabs kept in single precision.
                        let frame = crate::shell::HullFrame::new(&corners.corner_lines(), n);
                        let slabs = frame.slabs(&region.corners, [lo, hi]);
                        let four: [f32; 4 * crate::shell::SLAB_WORDS] =
                            std::array::from_fn(|i| slabs[i % crate::shell::SLAB_WORDS]);
                        let entries = hull.slab_entries(&four, [0.0, 1.0]);
                        assert!(
                            entries.iter().all(|e| e.is_some_and(|t| t <= 1.0)),
                            "slabs: tilt {tilt} region {region:?}: {entries:?}"
                        );
                        tested += 1;
                    }
                }
            }
        }
        assert!(tested > 4000, "{tested}");
    }

    /// Each child's vertices are where [`child_at`] says they are in its patch's table, in
    /// patches of every even side pointing either way.
    #[test]
    fn children_vertices_are_their_patch_vertices() {
        for m in (2..=SPLIT_SIDE as u32).step_by(2) {
            let lower = Patch::from_id(0, 1, m);
            let upper = (0..4)
                .map(|id| Patch::from_id(id, 2, 2 * m))
                .find(|p| p.upper)
                .unwrap();
            for patch in [lower, upper] {
                assert_eq!(patch.m, m as i32);
                for c in 0..CHILDREN {
                    let child = patch.child(c);
                    assert_eq!(child, patch.children()[c]);
                    let at = child_at(&patch, &child);
                    assert_eq!(at.len(), child.vertex_count());
                    child.for_each_vertex(|i, g| {
                        assert_eq!(patch.vertex_number(&g), at[i] as usize, "m {m} child {c}");
                    });
                }
            }
        }
    }

    /// Box entries in SSE2 registers are the scalar ones, bit for bit, over boxes of every
    /// size and place, rays along axes (huge reciprocals) and ranges that cut boxes short.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn box_entries_in_sse2_and_avx_are_the_scalar_ones() {
        let mut r = Rng(0x2545_f491_4f6c_dd1d);
        let (mut met, mut missed) = (0, 0);
        for case in 0..20_000 {
            let scale = [1e-6, 1.0, 1e3, 1e12][case % 4];
            let mut boxes = [0.0; BOX_WORDS];
            for c in 0..CHILDREN {
                for k in 0..3 {
                    let (a, b) = (r.signed() * scale as f32, r.signed() * scale as f32);
                    boxes[k * CHILDREN + c] = a.min(b);
                    boxes[(3 + k) * CHILDREN + c] = a.max(b);
                }
            }
            // Half the rays from within a box (which they meet from `t` = 0 on).
            let inside = case % 2 == 0;
            let c = (case / 2) % CHILDREN;
            let o = std::array::from_fn(|k| {
                let (lo, hi) = (boxes[k * CHILDREN + c], boxes[(3 + k) * CHILDREN + c]);
                if inside {
                    (lo as f64 + hi as f64) / 2.0
                } else {
                    r.signed() as f64 * 2.0 * scale
                }
            });
            let inverse = std::array::from_fn(|_| match (r.next() * 8.0) as u32 {
                0 => 1e300,
                1 => -1e300,
                _ => r.signed() as f64 / scale,
            });
            let t = [r.next() * 4.0, r.next() * 4.0];
            let tmin = if inside { 0.0 } else { t[0].min(t[1]) };
            let range = [
                tmin,
                if case % 3 == 0 {
                    f32::INFINITY
                } else {
                    t[0].max(t[1])
                },
            ];
            // SAFETY: every x86-64 processor has SSE2.
            let sse2 = unsafe { entries_sse2(&boxes, o, inverse, range) };
            let lanes = entries_lanes(&boxes, o, inverse, range);
            assert_eq!(
                sse2.map(f64::to_bits),
                lanes.map(f64::to_bits),
                "case {case}"
            );
            if std::arch::is_x86_feature_detected!("avx") {
                // SAFETY: the processor supports AVX.
                let avx = unsafe { entries_avx(&boxes, o, inverse, range) };
                assert_eq!(
                    avx.map(f64::to_bits),
                    lanes.map(f64::to_bits),
                    "case {case}"
                );
            }
            met += lanes.iter().filter(|e| e.is_finite()).count();
            missed += lanes.iter().filter(|e| e.is_infinite()).count();
        }
        assert!(met > 5_000 && missed > 5_000, "met {met}, missed {missed}");
    }

    /// Each batch's lanes are cells of its row, and every cell of a region is in one batch.
    #[test]
    fn batches_cover_each_cell_once() {
        for m in 1..=MAX_SIDE as usize {
            let patch = Patch::from_id(0, 1, m as u32);
            let mut seen = std::collections::HashSet::new();
            for batch in &BATCHES[m][..BATCH_COUNT[m]] {
                for l in 0..CELLS {
                    if batch.lanes & (1 << l) == 0 {
                        continue;
                    }
                    let (a, b) = (batch.row as i32, batch.column as i32 + l as i32);
                    let local = if batch.upper {
                        [(a, b + 1), (a + 1, b), (a + 1, b + 1)]
                    } else {
                        [(a + 1, b), (a, b + 1), (a, b)]
                    };
                    let g = local.map(|(a, b)| patch.local(a, b));
                    for (k, g) in g.iter().enumerate() {
                        assert_eq!(patch.vertex_number(g), batch.at[k] as usize + l);
                    }
                    let cell = Cell::from_vertices(&g, m as u32);
                    assert_eq!(cell.vertices(), g);
                    assert!(seen.insert(cell.index(m as u32)));
                }
            }
            assert_eq!(seen.len(), m * m);
        }
    }
}
