//! The walk: the ray's path through the barycentric grid of one base triangle, testing one
//! microtriangle per cell (Smits, Shirley & Stark 2000, "Traversal", Fig. 7).
//!
//! Each grid vertex `v` carries the line `p_v + s n_v` (its base point along its blended
//! normal), and the ray passes on one side of it: the sign of the Plücker side test
//! `d · (n_v x (o - p_v))`. A cell whose three lines do not all lie on the same side of the ray
//! is one the ray passes through. Entered across the edge `(x, y)`, the ray leaves across
//! `(y, z)` or `(z, x)`, whichever joins lines on opposite sides, i.e. by the side of the far
//! vertex's line alone. In counter-clockwise order, an edge whose first line is on the positive
//! side and second on the negative is crossed inwards, the reverse outwards; that fixes the
//! direction without the paper's flag table. Each side test is computed once per vertex, from
//! bit-identical data on every triangle sharing it, so neighbouring walks agree on every
//! decision.

use glam::{DVec3, Vec3};

use crate::cache::{Found, Lookup};
use crate::displacement::Displacement;
use crate::grid::{Cell, GridVertex, across};
use crate::mesh::{BaseCorners, DisplacedMesh, MAX_TILE_VERTICES};
use crate::microtriangle::{WatertightRay, intersect_framed, normal, refine};
use crate::patch::Patch;
use crate::shell::{Crossing, Crossings, HullRay, Line, SLAB_WORDS, intervals};

/// A ray as the walk takes it.
#[derive(Debug, Clone, Copy)]
pub struct WalkRay {
    /// The ray in double precision (for shells and side tests).
    pub line: Line,
    /// The ray prepared for the watertight microtriangle test.
    pub watertight: WatertightRay,
    /// The reciprocals of the direction's components (a zero's as a huge finite one, so that
    /// `0 * r` stays 0), for slab tests against boxes.
    pub(crate) inverse: [f64; 3],
}

/// Embree's rule for tiny directions: its traversal takes the reciprocal of each direction
/// component no smaller in magnitude than this (`min_rcp_input`), replacing smaller ones by it
/// (positive), so a ray whose components are all smaller is followed along another line and
/// finds nothing. The walk traces no such ray either, whether Embree calls it or not.
pub const MIN_DIRECTION: f32 = 1e-18;

impl WalkRay {
    /// `None` for rays the walk cannot trace: a NaN or infinite origin or direction, or a
    /// direction whose components are all below [`MIN_DIRECTION`] in magnitude (zero included).
    pub fn new(origin: Vec3, dir: Vec3) -> Option<WalkRay> {
        if !(origin.is_finite() && dir.is_finite() && dir.abs().max_element() >= MIN_DIRECTION) {
            return None;
        }
        let d = dir.as_dvec3();
        Some(WalkRay {
            line: Line {
                o: origin.as_dvec3(),
                d,
            },
            watertight: WatertightRay::new(origin, dir),
            inverse: d.to_array().map(|d| if d == 0.0 { 1e300 } else { 1.0 / d }),
        })
    }
}

/// What a query wants of a trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Query {
    /// The nearest hit (`rtcIntersect*`).
    Nearest,
    /// Any hit (`rtcOccluded*`): the first one found will do.
    Any,
}

/// The first microtriangle a walk hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MicroHit {
    /// The base triangle (Embree's `primID`).
    pub prim: u32,
    /// Ray parameter of the hit.
    pub t: f32,
    /// Barycentric coordinates of the hit point in the base triangle (Embree's `u`, `v`).
    pub u: f32,
    /// See `u`.
    pub v: f32,
    /// The cell whose microtriangle was hit.
    pub cell: Cell,
    /// The microtriangle's vertices in the base triangle's counter-clockwise order.
    pub points: [Vec3; 3],
}

impl MicroHit {
    /// The hit of the microtriangle of triangle `prim` (of a grid of `n` cells a side) with
    /// grid vertices `g` (in [`Cell::vertices`] order) and displaced points `points`, which the
    /// watertight test found: `t` and weights recomputed in double precision ([`refine`]).
    /// `None` with `t` outside `[tmin, tmax]`, or for a microtriangle that rounding collapsed to
    /// a segment or point: it has no inside to hit, and its neighbours cover the surface there.
    pub(crate) fn refined(
        ray: &WalkRay,
        prim: u32,
        g: [GridVertex; 3],
        points: [Vec3; 3],
        [tmin, tmax]: [f32; 2],
        n: u32,
    ) -> Option<MicroHit> {
        let line = &ray.line;
        let [a, b, c] = points;
        let (t, lambda) = refine(line.o.as_vec3(), line.d.as_vec3(), a, b, c)?;
        let t = t as f32;
        if !(t >= tmin && t <= tmax) {
            return None;
        }
        let cell = Cell::from_vertices(&g, n);
        let [u, v] = cell_barycentrics(lambda, [&g[0], &g[1], &g[2]], cell, n);
        Some(MicroHit {
            prim,
            t,
            u,
            v,
            cell,
            points,
        })
    }

    /// The microtriangle's geometric normal `(b - a) x (c - a)`, unnormalised.
    pub fn normal(&self) -> Vec3 {
        normal(self.points[0], self.points[1], self.points[2])
    }
}

/// Embree's `(u, v)` of the point with weights `lambda` on the microtriangle of `cell`, whose
/// grid vertices are `g`. Rounded to single precision, a point within rounding of a cell edge
/// could land in the neighbour; such points are pulled towards the cell's centre by the least
/// amount (at most a millionth of a cell) that keeps [`Cell::containing`] on `cell`, so that a
/// hit's microtriangle can always be recovered from its `(u, v)`.
pub(crate) fn cell_barycentrics(
    lambda: [f64; 3],
    g: [&GridVertex; 3],
    cell: Cell,
    n: u32,
) -> [f32; 2] {
    let nf = n as f64;
    let w = |k: usize| {
        (lambda[0] * g[0][k] as f64 + lambda[1] * g[1][k] as f64 + lambda[2] * g[2][k] as f64) / nf
    };
    let centre = |k: usize| (g[0][k] + g[1][k] + g[2][k]) as f64 / (3.0 * nf);
    let mut pull = 0.0;
    loop {
        let at = |k: usize| ((1.0 - pull) * w(k) + pull * centre(k)) as f32;
        let (u, v) = (at(1), at(2));
        let back = [1.0 - u as f64 - v as f64, u as f64, v as f64];
        if Cell::containing(back, n) == cell || pull >= 1e-6 {
            return [u, v];
        }
        pull = if pull == 0.0 { 1e-9 } else { pull * 4.0 };
    }
}

/// Cells a flat patch tests around where the ray meets its plane before handing the ray to the
/// general route instead (a ray nearly along the plane).
const MAX_FLAT_CELLS: usize = 16;

/// Tied vertices (see `Walker::tie`) remembered per interval; a ray with more is in a
/// degenerate position for long (along the normals), and its whole interval is tested.
const MAX_TIES: usize = 8;

/// Work counters of walks, for the benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WalkStats {
    /// Microtriangles tested.
    pub cells: u64,
    /// Displacement evaluations.
    pub heights: u64,
    /// Sub-triangle bounds computed during walks (the hierarchy below the patches).
    pub bounds: u64,
    /// Boxes the general route ([`crate::descent`]) tested the ray against.
    pub boxes: u64,
}

/// A grid vertex during a walk: where it is, which side of the ray its line lies on, its
/// displaced point, and that point in the ray's sheared frame ([`WatertightRay::frame`]),
/// computed once for all the cells that share the vertex.
#[derive(Debug, Clone, Copy)]
struct Vertex {
    g: GridVertex,
    positive: bool,
    point: Vec3,
    framed: [f64; 3],
}

/// Where the walk takes the heights of the region it steps through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Heights {
    /// From the cache's tile of this id, not looked up yet.
    Tile(u64),
    /// In [`Walker::heights`].
    Ready,
    /// Computed vertex by vertex (the region is not a tile, or another thread is filling it).
    Computed,
}

struct Walker<'a, D: Displacement> {
    mesh: &'a DisplacedMesh<D>,
    prim: u32,
    /// The patch walked (or descended into).
    top: u32,
    /// Where the current region's heights come from.
    source: Heights,
    /// The current region's heights by [`Patch::vertex_number`], when `source` is `Ready`.
    heights: [f32; MAX_TILE_VERTICES],
    /// The base triangle's corners, read once for all the walk's vertices.
    corners: BaseCorners,
    patch: Patch,
    ray: &'a WalkRay,
    /// How far displaced points can be from their exact lines' points
    /// ([`BaseCorners::rounding`]), for the boxes of the hierarchy (zero when it is not used).
    rounding: DVec3,
    sigma: f64,
    n: i32,
    /// Cells a side of the patch.
    m: i32,
    tmin: f32,
    tmax: f32,
    query: Query,
    /// A side test within this of zero is a tie: rounding moves displaced points off their
    /// grid lines, so the ray may hit any microtriangle around such a vertex, not only those on
    /// the side its sign picks.
    tie: f64,
    /// The grid vertices found tied, whose cells are all tested after the interval's walk
    /// (more than fit: the interval's box of cells is).
    ties: [GridVertex; MAX_TIES],
    tie_count: usize,
    best: Option<MicroHit>,
    /// Where the hierarchy's leaves are traced by `leaf::rows` from the cache (the regions
    /// ordered by their hulls, not walked and ordered by their shells): the tile of the
    /// patch's first leaf's split block, leaf `index`'s `index` on.
    rows_leaves: Option<u64>,
    /// With `rows_leaves`, the ray against the hulls that order the hierarchy's regions.
    hull: Option<&'a HullRay>,
    /// With `hull`, the patch's bounds block holding its cached levels' slabs, read in place.
    hull_block: Option<Found<'a>>,
    stats: &'a mut WalkStats,
}

/// What a walk prepares per base triangle and ray for the hulls of its patch's hierarchy, kept
/// by the caller for the next walk of the same ray: Embree asks about several patches of one
/// triangle for a ray. Its owner keeps it for one ray and [`HullMemo::clear`]s it for the
/// next.
#[derive(Debug, Default)]
pub(crate) struct HullMemo {
    /// The mesh ([`DisplacedMesh::uid`]) and triangle it was made for, the hull ray and the
    /// displaced points' rounding ([`BaseCorners::rounding`]).
    entry: Option<((u64, u32), (HullRay, DVec3))>,
}

impl HullMemo {
    pub(crate) const EMPTY: HullMemo = HullMemo { entry: None };

    /// Forgets what it holds (the ray changed).
    #[inline]
    pub(crate) fn clear(&mut self) {
        self.entry = None;
    }

    /// Whether it holds what was made for `key`.
    #[cfg(test)]
    pub(crate) fn holds(&self, key: (u64, u32)) -> bool {
        self.entry.as_ref().is_some_and(|(k, _)| *k == key)
    }

    /// What it holds for `key`, made by `make` unless it holds it already.
    #[inline]
    pub(crate) fn get(
        &mut self,
        key: (u64, u32),
        make: impl FnOnce() -> (HullRay, DVec3),
    ) -> &(HullRay, DVec3) {
        if self.entry.as_ref().is_none_or(|(k, _)| *k != key) {
            self.entry = Some((key, make()));
        }
        &self.entry.as_ref().expect("filled above").1
    }
}

/// The nearest microtriangle of patch `patch_id` (see [`crate::patch`]) hit by `ray` with `t`
/// in `[tmin, tmax]` (for [`Query::Any`], the first one found).
pub fn walk<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    patch_id: u32,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    walk_with(mesh, patch_id, ray, tmin, tmax, query, stats, None)
}

/// [`walk`], with what an earlier walk of `ray` prepared in `memo` where there is one (and
/// what this one prepares kept there).
#[allow(clippy::too_many_arguments)]
pub(crate) fn walk_with<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    patch_id: u32,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
    memo: Option<&mut HullMemo>,
) -> Option<MicroHit> {
    let own;
    let patch = mesh.patch(patch_id);
    let corners = mesh.base_corners(patch.prim);
    let bounds = mesh.patch_bounds(patch_id);
    let flat = bounds[0] == bounds[1];
    let rows_leaves = mesh.leaf_split_tile(patch_id, 0);
    // Where leaves are traced by rows, regions are ordered by their hulls, the patch's first:
    // a ray that misses the patch's hull (as about half of those Embree sends do) needs no
    // walker.
    let mut hull_route = None;
    if !flat && rows_leaves.is_some() && mesh.splits(&patch) {
        // The bounds block is read first, once the hull ray is ready.
        mesh.prefetch_tag(mesh.bounds_tile(patch_id));
        let make = || {
            let heights = mesh.info(patch.prim).bounds;
            let rounding = corners.rounding(heights);
            let height = heights[0].abs().max(heights[1].abs()) as f64;
            let lines = corners.corner_lines();
            let hull = HullRay::new(&lines, mesh.n(), &ray.line, rounding, height);
            (hull, rounding)
        };
        let (hull, rounding) = match memo {
            Some(memo) => memo.get((mesh.uid(), patch.prim), make),
            None => {
                own = make();
                &own
            }
        };
        hull.region_entry(&patch.corners, bounds, [tmin as f64, tmax as f64])?;
        hull_route = Some((hull, *rounding));
    }
    let mut w = Walker {
        mesh,
        prim: patch.prim,
        top: patch_id,
        source: mesh
            .tile(patch_id, 0, 0, &patch)
            .map_or(Heights::Computed, Heights::Tile),
        heights: [0.0; MAX_TILE_VERTICES],
        corners,
        patch,
        ray,
        rounding: DVec3::ZERO,
        sigma: mesh.info(patch.prim).sigma as f64,
        n: mesh.n() as i32,
        m: (mesh.n() / mesh.patches_per_side()) as i32,
        tmin,
        tmax,
        query,
        // |side| is |d| |n| times the distance of the ray from the vertex's line (at most, for
        // skew lines); |n| <= 1 for blends of unit normals, displaced points are within
        // `rounding` of their lines, and twice that covers the lines of interior grid points.
        tie: 2.0 * mesh.info(patch.prim).rounding as f64 * ray.line.d.length(),
        ties: [[0; 3]; MAX_TIES],
        tie_count: 0,
        best: None,
        rows_leaves,
        hull: None,
        hull_block: None,
        stats,
    };
    if flat {
        w.flat();
        return w.best;
    }
    if let Some((hull, rounding)) = hull_route {
        w.rounding = rounding;
        w.hull = Some(hull);
        w.hull_block = mesh.hull_block(patch_id);
        w.descend(patch, bounds, patch_id, 0, 0);
        return w.best;
    }
    let crossings = mesh
        .patch_shell_of(patch_id, &patch, &corners)
        .crossings(&ray.line);
    if mesh.splits(&patch) {
        if w.entry(&crossings).is_some() {
            w.rounding = corners.rounding(mesh.info(patch.prim).bounds);
            w.descend(patch, bounds, patch_id, 0, 0);
        }
    } else {
        w.intervals(&crossings);
    }
    w.best
}

/// Whether `ray` comes into (or within rounding of) the shell of patch `id`, which is `patch`,
/// of the triangle with corners `corners`, with `t` in `[tmin, tmax]`: where the walk's
/// assumptions hold (its triangle [`DisplacedMesh::walks`]), no microtriangle of the patch can
/// be hit otherwise. A flat patch's shell is not used (see [`Walker::flat`]): it counts as
/// entered.
pub(crate) fn enters_shell<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    patch: &Patch,
    corners: &BaseCorners,
    ray: &WalkRay,
    [tmin, tmax]: [f32; 2],
) -> bool {
    let bounds = mesh.patch_bounds(id);
    if bounds[0] == bounds[1] {
        return true;
    }
    let crossings = mesh.patch_shell_of(id, patch, corners).crossings(&ray.line);
    first_entry(&crossings, tmin, tmax).is_some()
}

/// Where the ray first enters the shell with these crossings within `[tmin, tmax]`: the
/// entry's `t` (the ray's start if it starts inside).
fn first_entry(crossings: &Crossings, tmin: f32, tmax: f32) -> Option<f64> {
    let (t_lo, t_hi) = (tmin as f64, tmax as f64);
    intervals(crossings)
        .find(|(_, exit)| exit.is_none_or(|x| x.t >= t_lo))
        .map(|(entry, _)| entry.t.max(t_lo))
        .filter(|&t| t <= t_hi)
}

impl<D: Displacement> Walker<'_, D> {
    /// Whether the query is answered: any hit will do, and there is one.
    #[inline]
    fn done(&self) -> bool {
        self.query == Query::Any && self.best.is_some()
    }

    /// The farthest `t` a hit can still have: the nearest hit's so far, else `tmax`.
    #[inline]
    fn t_hi(&self) -> f32 {
        self.best.map_or(self.tmax, |h| h.t)
    }

    /// Where the ray first enters the shell with these crossings within `[tmin, t]`, `t` the
    /// nearest hit so far or `tmax`: the entry's `t` (the ray's start if it starts inside).
    fn entry(&self, crossings: &Crossings) -> Option<f64> {
        first_entry(crossings, self.tmin, self.t_hi())
    }

    /// Walks every interval of the ray inside the current patch's shell (with these
    /// crossings) that can hold a hit nearer than the best so far.
    fn intervals(&mut self, crossings: &Crossings) {
        for (entry, exit) in intervals(crossings) {
            let t_hi = self.t_hi() as f64;
            if entry.t > t_hi || self.done() {
                break;
            }
            if exit.is_some_and(|x| x.t < self.tmin as f64) {
                continue;
            }
            if entry.near {
                // A near pass: the side tests cannot follow a ray outside the shell.
                self.fallback();
            } else {
                self.interval(&entry, exit.as_ref());
            }
            self.test_ties();
        }
    }

    /// The bounds of child `c` of `region` (`child`; `bounds` the region's), from `group`, the
    /// four children's, computed when the first is asked for
    /// ([`DisplacedMesh::children_grid_bounds`]; where the displacement has no grid bounds over
    /// the region, each child's own, [`DisplacedMesh::bounds_within`], as it is asked for).
    #[inline]
    fn child_bounds(
        &mut self,
        group: &mut Option<Option<[[f32; 2]; 4]>>,
        region: &Patch,
        child: &Patch,
        c: usize,
        bounds: [f32; 2],
    ) -> [f32; 2] {
        let mesh = self.mesh;
        let grid = *group.get_or_insert_with(|| {
            let grid = mesh.children_grid_bounds(&self.corners, region, bounds);
            self.stats.bounds += 4 * grid.is_some() as u64;
            grid
        });
        grid.map_or_else(
            || {
                self.stats.bounds += 1;
                mesh.bounds_within(&self.corners, child, bounds)
            },
            |g| g[c],
        )
    }

    /// The hierarchy inside a patch: tests the ray against the shells of `region`'s four
    /// children (bounds from patch `top`'s cache for the first levels, else computed now, for
    /// children whose shell with `region`'s bounds the ray enters) and visits those it enters,
    /// nearest first, until the best hit is nearer than the next child's entry. Children small
    /// enough are walked; a flat child is one triangle. Where leaves are traced by rows, the
    /// children's hulls ([`HullRay`]) order them instead of their shells: from their slabs in
    /// the patch's bounds block for the cached levels, else from their corners.
    /// `region` is at `depth` below its patch, number `index` of its level.
    fn descend(&mut self, region: Patch, bounds: [f32; 2], top: u32, depth: u32, index: usize) {
        // Entry, child number and bounds of each child, sorted; the shells' crossings stay put
        // (they are large to move).
        let mut order: [(f64, usize, [f32; 2]); 4] = [(f64::INFINITY, 0, bounds); 4];
        let mut shells: [Option<Crossings>; 4] = [None; 4];
        // The children are made as they are needed (most are not visited).
        let child_points = region.child_points();
        let entered = |t: f64, b: [f32; 2]| if b[0] == b[1] { f64::NEG_INFINITY } else { t };
        if let Some(hull) = self.hull {
            let range = [self.tmin as f64, self.t_hi() as f64];
            let block = self.hull_block.zip(self.mesh.siblings_at(depth, index));
            let slabbed = block.and_then(|(found, at)| {
                let mut words = [0f32; 8 + 4 * SLAB_WORDS];
                found.copy_to(at, &mut words);
                let entries = hull.slab_entries(words[8..].try_into().expect("slabs"), range);
                let cached = [0, 1, 2, 3].map(|c| [words[2 * c], words[2 * c + 1]]);
                found.intact().then_some((cached, entries))
            });
            if let Some((cached, entries)) = slabbed {
                for c in 0..4 {
                    order[c].1 = c;
                    order[c].2 = cached[c];
                    if let Some(t) = entries[c] {
                        order[c].0 = entered(t, cached[c]);
                    }
                }
            } else {
                // The four children's bounds, computed together when the first is needed.
                let mut group = None;
                for (c, entry) in order.iter_mut().enumerate() {
                    entry.1 = c;
                    let child = region.child_among(&child_points, c);
                    let [a, b, d] = child.corners.map(|g| hull.project(&g));
                    let corners = [&a, &b, &d];
                    // Bounds cost more than a hull: first the hull with the parent's bounds.
                    if hull.entry(corners, bounds, range).is_none() {
                        continue;
                    }
                    let b = self.child_bounds(&mut group, &region, &child, c, bounds);
                    entry.2 = b;
                    if let Some(t) = hull.entry(corners, b, range) {
                        entry.0 = entered(t, b);
                    }
                }
            }
        } else {
            let cached = self.mesh.cached_child_bounds(top, depth, index);
            // Without them, the four children's bounds, computed together when the first is
            // needed.
            let mut group = None;
            for c in 0..4 {
                order[c].1 = c;
                let child = &region.child_among(&child_points, c);
                let b = match cached.map(|b| b[c]) {
                    Some(b) => b,
                    None => {
                        // Bounds cost more than a shell test: first see whether the ray enters
                        // the child's box, then its shell, with its parent's bounds, which
                        // contain its own.
                        if !self.meets_box(child, bounds) {
                            continue;
                        }
                        let loose = self
                            .mesh
                            .region_shell(&self.corners, child, bounds)
                            .crossings(&self.ray.line);
                        if self.entry(&loose).is_none() {
                            continue;
                        }
                        self.child_bounds(&mut group, &region, child, c, bounds)
                    }
                };
                order[c].2 = b;
                if !self.meets_box(child, b) {
                    continue;
                }
                if b[0] == b[1] {
                    // Flat: its one triangle is tested first, at no cost of ordering.
                    order[c].0 = f64::NEG_INFINITY;
                    continue;
                }
                let crossings = self
                    .mesh
                    .region_shell(&self.corners, child, b)
                    .crossings(&self.ray.line);
                if let Some(t) = self.entry(&crossings) {
                    order[c].0 = t;
                    shells[c] = Some(crossings);
                }
            }
        }
        // Nearest first, ties in order of the children: an insertion sort of four (the ones
        // before `i` are sorted, and of lower child numbers), in less code than a general sort.
        for i in 1..4 {
            let x = order[i];
            let mut j = i;
            while j > 0 && order[j - 1].0.total_cmp(&x.0).is_gt() {
                order[j] = order[j - 1];
                j -= 1;
            }
            order[j] = x;
        }
        if let Some(found) = self.hull_block {
            // The entries of the children the ray may visit, in the bounds block.
            let t_hi = self.t_hi() as f64;
            for &(t, c, _) in &order {
                if t <= t_hi
                    && t < f64::INFINITY
                    && let Some(at) = self.mesh.siblings_at(depth + 1, 4 * index + c)
                {
                    found.prefetch(at, 8 + 4 * SLAB_WORDS);
                }
            }
        }
        if let Some(first) = self
            .rows_leaves
            .filter(|_| !self.mesh.splits_cells(region.m / 2))
        {
            // The tags of the leaves the ray may visit, all asked for at once.
            let t_hi = self.t_hi() as f64;
            for &(t, c, _) in &order {
                if t <= t_hi && t < f64::INFINITY {
                    self.mesh.prefetch_tag(first + (4 * index + c) as u64);
                }
            }
        }
        for (t, c, b) in order {
            let t_hi = self.t_hi() as f64;
            // Children the ray misses sort last, at infinity (which a ray's tmax may be).
            if t > t_hi || t == f64::INFINITY || self.done() {
                return;
            }
            let child = region.child_among(&child_points, c);
            let (depth, index) = (depth + 1, 4 * index + c);
            if b[0] == b[1] {
                self.enter(child, depth, index);
                self.flat();
            } else if let Some(first) = self.rows_leaves {
                if self.mesh.splits(&child) {
                    self.descend(child, b, top, depth, index);
                } else {
                    self.rows_leaf(&child, first + index as u64);
                }
            } else if let Some(crossings) = &shells[c] {
                if self.mesh.splits(&child) {
                    self.descend(child, b, top, depth, index);
                } else {
                    self.enter(child, depth, index);
                    self.intervals(crossings);
                }
            }
        }
    }

    /// Whether the ray meets the box of `region` over heights `bounds` within `[tmin, t]`, `t`
    /// the nearest hit so far or `tmax`: a test cheaper than the shell's, which skips only
    /// regions none of whose microtriangles the ray can hit there (the box holds them all, as
    /// for the general route's boxes), so the walk's answer is unchanged.
    #[inline]
    fn meets_box(&self, region: &Patch, bounds: [f32; 2]) -> bool {
        let (lo, hi) =
            crate::descent::corners_box(&self.corners, &region.corners, bounds, self.rounding);
        let l = &self.ray.line;
        let t_hi = self.t_hi() as f64;
        crate::descent::box_entry(l.o, l.d, lo, hi, self.tmin as f64, t_hi).is_some()
    }

    /// Traces a leaf of the walk's patch, `region`, by `leaf::rows` from its tiles `tiles..`
    /// (every microtriangle of the children whose boxes the ray meets).
    fn rows_leaf(&mut self, region: &Patch, tiles: u64) {
        let tmax = self.t_hi();
        if let Some(h) = crate::leaf::rows::trace_split_region(
            self.mesh,
            &self.corners,
            region,
            tiles,
            self.ray,
            [self.tmin, tmax],
            self.query,
            self.stats,
        ) {
            self.best = Some(h);
        }
    }

    /// Makes `region`, at `depth` below the walk's patch and number `index` of its level, the
    /// patch the walk steps through.
    fn enter(&mut self, region: Patch, depth: u32, index: usize) {
        self.patch = region;
        self.m = region.m;
        self.source = self
            .mesh
            .tile(self.top, depth, index, &region)
            .map_or(Heights::Computed, Heights::Tile);
    }

    /// Base point, blended normal and displaced point of grid vertex `g` of the current
    /// region: bit-identical to [`DisplacedMesh::displaced`], with the height from the
    /// region's tile when it is cached.
    #[inline]
    fn displaced(&mut self, g: &GridVertex) -> (Vec3, Vec3, Vec3) {
        if let Heights::Tile(tile) = self.source {
            self.source = self.load_tile(tile);
        }
        if self.source == Heights::Ready && self.patch.contains(g) {
            let h = self.heights[self.patch.vertex_number(g)];
            let (base, normal, _) = self.corners.interpolate(g);
            return (base, normal, base + normal * h);
        }
        self.stats.heights += 1;
        let sv = self.mesh.displaced(&self.corners, g);
        (sv.base, sv.normal, sv.point)
    }

    /// The current region's heights from tile `tile`, or filled into it.
    #[cold]
    fn load_tile(&mut self, tile: u64) -> Heights {
        let count = self.patch.vertex_count();
        let out = &mut self.heights[..count];
        match self
            .mesh
            .tile_heights(&self.corners, &self.patch, tile, out)
        {
            Lookup::Hit => Heights::Ready,
            Lookup::Filled => {
                self.stats.heights += count as u64;
                Heights::Ready
            }
            Lookup::Busy | Lookup::Declined => Heights::Computed,
        }
    }

    /// The grid vertex `g`, displaced, with the side of the ray its line lies on.
    fn vertex(&mut self, g: GridVertex) -> Vertex {
        let (base, normal, point) = self.displaced(&g);
        let side = self.side(base, normal);
        if side.abs() <= self.tie {
            self.tied(g);
        }
        Vertex {
            g,
            positive: side >= 0.0,
            point,
            framed: self.ray.watertight.frame(point),
        }
    }

    /// The Plücker side test `σ d · (n x (o - p))` of the line through `base` along `normal`,
    /// in double precision: the line lies on the positive side of the ray where it is at least
    /// zero.
    #[inline]
    fn side(&self, base: Vec3, normal: Vec3) -> f64 {
        let (p, n) = (base.as_dvec3(), normal.as_dvec3());
        let line = &self.ray.line;
        self.sigma * line.d.dot(n.cross(line.o - p))
    }

    /// Records grid vertex `g` as tied (see [`Walker::tie`]).
    #[cold]
    fn tied(&mut self, g: GridVertex) {
        if self.ties[..self.tie_count.min(MAX_TIES)].contains(&g) {
            return;
        }
        if self.tie_count < MAX_TIES {
            self.ties[self.tie_count] = g;
        }
        self.tie_count += 1;
    }

    /// Tests every cell of the patch around each tied vertex of the interval just walked (or,
    /// if there were more than [`MAX_TIES`], the interval's box of cells), then forgets them.
    fn test_ties(&mut self) {
        if self.tie_count == 0 {
            return;
        }
        let count = self.tie_count;
        if count > MAX_TIES {
            self.fallback();
        } else {
            for t in 0..count {
                for cell in Cell::around(self.ties[t]) {
                    let g = cell.vertices();
                    if !g.iter().all(|g| self.patch.contains(g)) {
                        continue;
                    }
                    let [a, b, c] = g.map(|g| self.vertex(g));
                    self.test(&a, &b, &c);
                    if self.done() {
                        break;
                    }
                }
            }
        }
        self.tie_count = 0;
    }

    /// The side of grid vertex `g` alone, without its height.
    fn positive(&self, g: &GridVertex) -> bool {
        let (base, normal, _) = self.corners.interpolate(g);
        self.side(base, normal) >= 0.0
    }

    /// Tests the microtriangle of the cell `(a, b, c)` (counter-clockwise).
    fn test(&mut self, a: &Vertex, b: &Vertex, c: &Vertex) {
        self.stats.cells += 1;
        let tmax = self.t_hi();
        // The watertight test decides whether (on the vertices in the ray's frame: the same
        // answer as `WatertightRay::intersect`, bit for bit); `refine` says where.
        if intersect_framed(a.framed, b.framed, c.framed, self.tmin, tmax).is_none() {
            return;
        }
        let (g, points) = ([a.g, b.g, c.g], [a.point, b.point, c.point]);
        let range = [self.tmin, tmax];
        if let Some(h) = MicroHit::refined(self.ray, self.prim, g, points, range, self.n as u32) {
            self.best = Some(h);
        }
    }

    /// Walks one interval of the ray inside the shell, from its entry to its exit cell.
    fn interval(&mut self, entry: &Crossing, exit: Option<&Crossing>) {
        let n = self.n;
        let stop = exit.map(|x| Cell::containing(self.to_base(x.w), n as u32));
        let stop_inside = stop.is_some_and(|c| c.vertices().iter().all(|g| self.patch.contains(g)));
        // The start: the cell the ray enters, as a counter-clockwise triple (p, q, r) whose
        // edge p -> q is the one it leaves by (p's line negative, q's positive).
        let start = match entry.side {
            Some(a) => self.side_start(a, entry.w),
            None => self.cap_start(self.to_base(entry.w)),
        };
        let Some([mut p, mut q, mut r]) = start else {
            self.fallback();
            return;
        };
        let limit = 6 * self.m as usize + 8;
        for _ in 0..limit {
            if self.done() {
                return;
            }
            if Some(Cell::from_vertices(&[p.g, q.g, r.g], n as u32)) == stop {
                return;
            }
            // A hit ends the walk one cell later: rounding can put the next cell's
            // microtriangle in front of this one.
            let had_hit = self.best.is_some();
            let g = across(&p.g, &q.g, &r.g);
            if !self.patch.contains(&g) {
                if stop_inside && !had_hit {
                    // Left the patch before the exit cell: where the ray runs nearly along the
                    // normals, the grid is too coarse for the side tests to follow it.
                    self.fallback();
                }
                return;
            }
            let s = self.vertex(g);
            self.test(&q, &p, &s);
            if had_hit {
                return;
            }
            // The new cell is (q, p, s); it was entered across q -> p.
            (p, q, r) = if s.positive { (p, s, q) } else { (s, q, p) };
        }
        self.fallback();
    }

    /// Base-triangle barycentrics of a crossing at patch barycentrics `l`.
    fn to_base(&self, l: [f64; 3]) -> [f64; 3] {
        self.patch.to_base(l, self.n as u32)
    }

    /// The start at a crossing of the side over patch edge `a -> a+1` at patch barycentrics
    /// `l`: the boundary cell whose boundary edge the ray crosses inwards, searched around the
    /// crossing so that rounding cannot put it one cell off.
    fn side_start(&mut self, a: usize, l: [f64; 3]) -> Option<[Vertex; 3]> {
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let (m, corners) = (self.m, self.patch.corners);
        let step = |to: usize| [0, 1, 2].map(|k| (corners[to][k] - corners[a][k]) / m);
        let (along, inward) = (step(b), step(c));
        let on_edge = |k: i32| [0, 1, 2].map(|i| corners[a][i] + k * along[i]);
        let k0 = ((l[b] * m as f64).floor() as i32).clamp(0, m - 1);
        for dk in [0, -1, 1, -2, 2] {
            let k = k0 + dk;
            if k < 0 || k >= m || !self.positive(&on_edge(k)) || self.positive(&on_edge(k + 1)) {
                continue;
            }
            let (x, y) = (self.vertex(on_edge(k)), self.vertex(on_edge(k + 1)));
            let z = self.vertex([0, 1, 2].map(|i| x.g[i] + inward[i]));
            self.test(&x, &y, &z);
            return Some(if z.positive { [y, z, x] } else { [z, x, y] });
        }
        None
    }

    /// The start at a cap crossing: the cell under the crossing, left by its one edge that
    /// the ray crosses outwards.
    fn cap_start(&mut self, w: [f64; 3]) -> Option<[Vertex; 3]> {
        let cell = self.cell_in_patch(w);
        let [a, b, c] = cell.vertices().map(|g| self.vertex(g));
        self.test(&a, &b, &c);
        if !a.positive && b.positive {
            Some([a, b, c])
        } else if !b.positive && c.positive {
            Some([b, c, a])
        } else if !c.positive && a.positive {
            Some([c, a, b])
        } else {
            None
        }
    }

    /// The cell containing base barycentrics `w`, or if rounding put that cell outside the
    /// patch, the patch cell nearest to it.
    fn cell_in_patch(&self, w: [f64; 3]) -> Cell {
        let n = self.n as u32;
        let cell = Cell::containing(w, n);
        if cell.vertices().iter().all(|g| self.patch.contains(g)) {
            return cell;
        }
        // Pull the point a little towards the patch centre until it lands inside.
        let c = self.patch.corners;
        let centre = [0, 1, 2].map(|k| (c[0][k] + c[1][k] + c[2][k]) as f64 / (3.0 * n as f64));
        let mut f = 1e-6;
        loop {
            let p = [0, 1, 2].map(|k| (1.0 - f) * w[k] + f * centre[k]);
            let cell = Cell::containing(p, n);
            if f >= 1.0 || cell.vertices().iter().all(|g| self.patch.contains(g)) {
                return cell;
            }
            f *= 4.0;
        }
    }

    /// A patch whose heights are all one value: its exact surface is one plane triangle `T*`,
    /// and its microtriangles' vertices are within rounding `ρ` of it, as are the corners of
    /// the triangle `T` through its displaced corners. Every microtriangle is then within `2ρ`
    /// of `T`'s plane, and the point of it a ray hits projects onto that plane within `2ρ` of
    /// the point of `T` with the barycentrics of the hit's exact position in its cell. So the
    /// ray can hit only where it is within `2ρ` of the plane, and only cells whose barycentric
    /// range meets that stretch of the ray's projection widened by `2ρ`: those are tested one
    /// by one (the general route takes a ray running along the plane).
    fn flat(&mut self) {
        let points = self.patch.corners.map(|g| self.displaced(&g).2.as_dvec3());
        let [a, b, c] = points;
        let (e1, e2) = (b - a, c - a);
        let normal = e1.cross(e2);
        let area2 = normal.length();
        if !(area2 > 0.0 && area2.is_finite()) {
            self.fallback();
            return;
        }
        let unit = normal / area2;
        let rho = self
            .corners
            .rounding(self.mesh.info(self.prim).bounds)
            .length();
        let reach = 2.0 * rho * (1.0 + 1e-9);
        // Where the ray is within `reach` of the plane, inside [tmin, t of the best hit].
        let line = &self.ray.line;
        let (s0, sd) = ((line.o - a).dot(unit), line.d.dot(unit));
        let tmax = self.t_hi() as f64;
        let (t0, t1) = if sd == 0.0 {
            if s0.abs() > reach {
                return;
            }
            (f64::NEG_INFINITY, f64::INFINITY)
        } else {
            let (x, y) = ((-reach - s0) / sd, (reach - s0) / sd);
            (x.min(y), x.max(y))
        };
        let pad = 1e-9 * (t0.abs().max(t1.abs()));
        let (t0, t1) = ((t0 - pad).max(self.tmin as f64), (t1 + pad).min(tmax));
        if !(t0 <= t1) {
            return;
        }
        if !(t0.is_finite() && t1.is_finite()) {
            self.fallback();
            return;
        }
        // Grid coordinates (base barycentrics times N) of the projections of the stretch's
        // ends onto the plane, by least squares in `T`'s barycentrics.
        let (d00, d01, d11) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
        let denom = d00 * d11 - d01 * d01;
        let corners = self.patch.corners;
        let grid = |t: f64| {
            let v = line.o + line.d * t - a;
            let (d20, d21) = (v.dot(e1), v.dot(e2));
            let l1 = (d11 * d20 - d01 * d21) / denom;
            let l2 = (d00 * d21 - d01 * d20) / denom;
            let l = [1.0 - l1 - l2, l1, l2];
            [0, 1, 2].map(|k| (0..3).map(|i| l[i] * corners[i][k] as f64).sum::<f64>())
        };
        let (x0, x1) = (grid(t0), grid(t1));
        // `2ρ` across `T` is at most `2ρ / altitude` in each of its barycentrics, and a grid
        // coordinate moves by at most `2m` times the largest change of them.
        let longest = e1.length().max(e2.length()).max((c - b).length());
        let altitude = area2 / longest;
        let m = self.patch.m as f64;
        let widen = 2.0 * m * reach / altitude * (1.0 + 1e-6) + 1e-9;
        let lo = [0, 1, 2].map(|k| x0[k].min(x1[k]) - widen);
        let hi = [0, 1, 2].map(|k| x0[k].max(x1[k]) + widen);
        if !lo.iter().chain(&hi).all(|x| x.is_finite()) {
            self.fallback();
            return;
        }
        let n = self.n;
        let range = |k: usize| {
            (
                lo[k].floor().max(0.0) as i32,
                hi[k].floor().min((n - 1) as f64) as i32,
            )
        };
        let ((i0, i1), (j0, j1)) = (range(0), range(1));
        if i1 < i0 || j1 < j0 {
            return;
        }
        if ((i1 - i0 + 1) * (j1 - j0 + 1)) as usize > MAX_FLAT_CELLS {
            self.fallback();
            return;
        }
        for i in i0..=i1 {
            for j in j0..=j1 {
                for upper in [false, true] {
                    let Some(cell) = Cell::at(i, j, upper, n as u32) else {
                        continue;
                    };
                    if (cell.k as f64) > hi[2] || ((cell.k + 1) as f64) < lo[2] {
                        continue;
                    }
                    let g = cell.vertices();
                    if !g.iter().all(|g| self.patch.contains(g)) {
                        continue;
                    }
                    let [a, b, c] = g.map(|g| {
                        let point = self.displaced(&g).2;
                        Vertex {
                            g,
                            positive: false,
                            point,
                            framed: self.ray.watertight.frame(point),
                        }
                    });
                    self.test(&a, &b, &c);
                    if self.done() {
                        return;
                    }
                }
            }
        }
    }

    /// When the side tests give no start or lose the ray (a ray nearly along the normals, or
    /// through a grid line within rounding), the current patch or sub-triangle is traced by the
    /// general route ([`crate::descent`]), which tests exactly its microtriangles nearer than
    /// the best hit so far.
    fn fallback(&mut self) {
        let bounds = self.mesh.corner_bounds(
            &self.corners,
            &self.patch.corners,
            self.mesh.info(self.prim).bounds,
        );
        let tmax = self.t_hi();
        if let Some(h) = crate::descent::trace_region(
            self.mesh,
            &self.corners,
            &self.patch,
            bounds,
            self.ray,
            self.tmin,
            tmax,
            self.query,
            self.stats,
        ) && self.best.is_none_or(|b| h.t < b.t)
        {
            self.best = Some(h);
        }
    }
}
