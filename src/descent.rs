//! The general route: a ray traced through a patch by a hierarchy of boxes over sub-triangles
//! of its grid, where the walk's assumptions about the shell do not hold (normals on both sides
//! of the face, columns that cross, walls that twist, rounding that spans cells).
//!
//! With the unnormalised normal blend, a point `P(w) + h n(w)` of a sub-triangle is the convex
//! combination, with the weights of `w` in the sub-triangle, of the points `Pᵢ + h nᵢ` on its
//! corner lines. So the box of the six points where the corner lines meet the displacement's
//! bounds over the sub-triangle contains every displaced point inside it, whatever the normals
//! do: no assumption about the shell is needed. Sub-triangles are visited nearest box first,
//! skipping those behind the best hit so far, down to a few cells a side, where every
//! microtriangle is tested with the walk's own watertight test and refinement, on vertices
//! from `DisplacedMesh::displaced`: the same microtriangles as `pretess`, exact by
//! construction.

use std::sync::OnceLock;

use glam::{DVec3, Vec3};

use crate::displacement::Displacement;
use crate::grid::GridVertex;
use crate::leaf::{Framed, Leaf, SLOTS, for_each_slot};
use crate::mesh::{BaseCorners, DisplacedMesh, MAX_TILE_CELLS, MAX_TILE_VERTICES};
use crate::patch::{self, Patch};
use crate::walk::{MicroHit, Query, WalkRay, WalkStats};

/// Sub-triangles of at most this many cells a side are leaves: each of their microtriangles
/// is tested.
pub const LEAF_SIDE: i32 = 4;

/// A sub-triangle of the grid during the descent: its corners (grid vertices, counter-clockwise,
/// some possibly outside the patch it is cut from, see [`Region::children`]), cells a side,
/// orientation.
#[derive(Debug, Clone, Copy)]
struct Region {
    corners: [GridVertex; 3],
    m: i32,
    upper: bool,
    /// Limits `lo <= g <= hi` on grid vertices of its cells: the region's own and all its
    /// ancestors' (the patch's included), so that cells a region reaches past its parent are
    /// left to the siblings they belong to.
    lo: GridVertex,
    hi: GridVertex,
}

impl Region {
    fn of(p: &Patch) -> Region {
        Region::new(p.corners, p.m, p.upper, [i32::MIN; 3], [i32::MAX; 3])
    }

    fn new(
        corners: [GridVertex; 3],
        m: i32,
        upper: bool,
        lo: GridVertex,
        hi: GridVertex,
    ) -> Region {
        let [a, b, c] = corners;
        let (mut lo, mut hi) = (lo, hi);
        for k in 0..3 {
            if upper {
                hi[k] = hi[k].min(a[k].max(b[k]).max(c[k]));
            } else {
                lo[k] = lo[k].max(a[k].min(b[k]).min(c[k]));
            }
        }
        Region {
            corners,
            m,
            upper,
            lo,
            hi,
        }
    }

    /// Four sub-triangles covering the region's cells exactly once: the three at its corners,
    /// `⌊m/2⌋` cells a side, and the middle one, pointing the other way. For even `m` these are
    /// [`Patch::children`]; for odd `m = 2s + 1` the middle one has `s + 2` cells a side and
    /// reaches one cell past each corner of the region (those cells are not the region's:
    /// [`Region::lo`] and [`Region::hi`] leave them out, and regions reaching out keep their
    /// parent's bounds).
    fn children(&self) -> [Region; 4] {
        let [a, b, c] = self.corners;
        let m = self.m;
        let step = |from: GridVertex, to: GridVertex| [0, 1, 2].map(|k| (to[k] - from[k]) / m);
        let at = |from: GridVertex, e: GridVertex, f: GridVertex, x: i32, y: i32| {
            [0, 1, 2].map(|k| from[k] + x * e[k] + y * f[k])
        };
        let (ab, ac, bc) = (step(a, b), step(a, c), step(b, c));
        let neg = |e: GridVertex| e.map(|x| -x);
        let (ba, ca, cb) = (neg(ab), neg(ac), neg(bc));
        let s = m / 2;
        let q = (m + 1) / 2;
        let side = |corners| Region::new(corners, s, self.upper, self.lo, self.hi);
        [
            side([a, at(a, ab, ac, s, 0), at(a, ab, ac, 0, s)]),
            side([at(b, ba, bc, s, 0), b, at(b, ba, bc, 0, s)]),
            side([at(c, ca, cb, s, 0), at(c, ca, cb, 0, s), c]),
            Region::new(
                [
                    at(a, ab, ac, q, q),
                    at(b, ba, bc, q, q),
                    at(c, ca, cb, q, q),
                ],
                3 * q - m,
                !self.upper,
                self.lo,
                self.hi,
            ),
        ]
    }

    /// Whether grid vertex `g` lies in the region and all its ancestors.
    #[inline]
    fn contains(&self, g: &GridVertex) -> bool {
        (0..3).all(|k| g[k] >= self.lo[k] && g[k] <= self.hi[k])
    }
}

/// The box of a region: the corner lines over the height range `bounds`, padded for rounding.
fn region_box(
    c: &BaseCorners,
    region: &Region,
    bounds: [f32; 2],
    rounding: DVec3,
) -> (DVec3, DVec3) {
    corners_box(c, &region.corners, bounds, rounding)
}

/// The box of the sub-triangle with grid corners `corners` of the triangle `c`, over the
/// height range `bounds`, padded by `rounding` ([`BaseCorners::rounding`]): it holds every
/// displaced point of the sub-triangle's grid vertices whose heights lie in `bounds`, so every
/// point of its microtriangles.
#[inline]
pub(crate) fn corners_box(
    c: &BaseCorners,
    corners: &[GridVertex; 3],
    bounds: [f32; 2],
    rounding: DVec3,
) -> (DVec3, DVec3) {
    let lines = corners.map(|g| c.exact_line(&g));
    let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
    for (p, n) in &lines {
        for h in bounds {
            let x = *p + h as f64 * *n;
            lo = lo.min(x);
            hi = hi.max(x);
        }
    }
    // Single-precision displaced points are within `rounding` (per axis) of the exact points of
    // the exact lines, which the box of the exact corner lines contains.
    let pad = rounding + DVec3::splat(1e-9 * (hi - lo).max_element());
    (lo - pad, hi + pad)
}

/// Where the line enters the box, if it meets it within `[t0, t1]`: slabs in double precision,
/// widened by more than their rounding.
pub(crate) fn box_entry(o: DVec3, d: DVec3, lo: DVec3, hi: DVec3, t0: f64, t1: f64) -> Option<f64> {
    let (mut a, mut b) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        // `lo - o` loses the last bits of the larger of the two: widen by as much.
        let pad = 1e-14 * (o[k].abs() + lo[k].abs().max(hi[k].abs()));
        let (l, h) = (lo[k] - pad, hi[k] + pad);
        if d[k] == 0.0 {
            if o[k] < l || o[k] > h {
                return None;
            }
            continue;
        }
        let (x, y) = ((l - o[k]) / d[k], (h - o[k]) / d[k]);
        a = a.max(x.min(y));
        b = b.min(x.max(y));
    }
    let slack = 1e-12 * (a.abs().max(b.abs()));
    let (a, b) = (a - slack, b + slack);
    let t0p = t0 - 1e-9 * t0.abs();
    let t1p = t1 + 1e-9 * t1.abs();
    (a <= b && b >= t0p && a <= t1p).then_some(a.max(t0))
}

struct Descent<'a, D: Displacement> {
    mesh: &'a DisplacedMesh<D>,
    corners: BaseCorners,
    /// The patch whose cells are traced: leaves test only cells inside it.
    patch: Patch,
    ray: &'a WalkRay,
    n: u32,
    /// How far displaced points can be from their exact lines' points ([`BaseCorners::rounding`]).
    rounding: DVec3,
    tmin: f32,
    tmax: f32,
    query: Query,
    best: Option<MicroHit>,
    stats: &'a mut WalkStats,
    /// The patch's tile in the height cache, until its heights are loaded into `heights`.
    tile: Option<u64>,
    /// Whether `heights` holds the patch's heights (by [`Patch::vertex_number`]).
    ready: bool,
    heights: [f32; MAX_TILE_VERTICES],
}

/// The nearest microtriangle of patch `patch_id` hit by `ray` with `t` in `[tmin, tmax]` (for
/// [`Query::Any`], the first one found), by the general route.
pub fn trace<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    patch_id: u32,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let patch = mesh.patch(patch_id);
    let corners = mesh.base_corners(patch.prim);
    // Embree calls this only for rays that met the patch's box ([`patch_box`], the root's
    // box rounded outward), so the root's box test is not repeated: boxes only cull, every
    // microtriangle of the patch lying in it, so the answer is the same either way.
    descend(
        mesh,
        &corners,
        &patch,
        mesh.tile(patch_id, 0, 0, &patch),
        mesh.patch_bounds(patch_id),
        false,
        ray,
        [tmin, tmax],
        query,
        stats,
    )
}

/// As [`trace`], for `region`, a patch or a sub-triangle of one ([`Patch::children`]) of the
/// triangle with corners `corners`, whose heights lie in `bounds`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn trace_region<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    corners: &BaseCorners,
    region: &Patch,
    bounds: [f32; 2],
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    descend(
        mesh,
        corners,
        region,
        None,
        bounds,
        true,
        ray,
        [tmin, tmax],
        query,
        stats,
    )
}

/// [`trace_region`], with the heights of `region` from the cache's tile `tile` when it has one;
/// `root_box`: whether to test the ray against `region`'s box before visiting it.
#[allow(clippy::too_many_arguments)]
fn descend<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    corners: &BaseCorners,
    region: &Patch,
    tile: Option<u64>,
    bounds: [f32; 2],
    root_box: bool,
    ray: &WalkRay,
    [tmin, tmax]: [f32; 2],
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    if !(tmin <= tmax) {
        return None;
    }
    let mut d = Descent {
        mesh,
        corners: *corners,
        patch: *region,
        ray,
        n: mesh.n(),
        rounding: corners.rounding(mesh.info(region.prim).bounds),
        tmin,
        tmax,
        query,
        best: None,
        stats,
        tile,
        ready: false,
        heights: [0.0; MAX_TILE_VERTICES],
    };
    let root = Region::of(region);
    if root_box {
        let (lo, hi) = region_box(&d.corners, &root, bounds, d.rounding);
        d.entry(lo, hi)?;
    }
    d.visit(root, bounds);
    d.best
}

/// The box of patch `id` as the general route bounds it (its Embree primitive's box).
pub fn patch_box<D: Displacement>(mesh: &DisplacedMesh<D>, id: u32) -> (Vec3, Vec3) {
    let p = mesh.patch(id);
    let corners = mesh.base_corners(p.prim);
    let (lo, hi) = region_box(
        &corners,
        &Region::of(&p),
        mesh.patch_bounds(id),
        corners.rounding(mesh.info(p.prim).bounds),
    );
    patch::outward_box([lo, hi])
}

impl<D: Displacement> Descent<'_, D> {
    /// Whether the query is answered: any hit will do, and there is one.
    #[inline]
    fn done(&self) -> bool {
        self.query == Query::Any && self.best.is_some()
    }

    /// Whether `heights` holds the patch's heights (by [`Patch::vertex_number`]): for a patch of
    /// at most [`MAX_TILE_CELLS`] cells a side they are loaded on first use, from its tile when
    /// the cache has it, else computed (bit-identical either way); larger patches have none.
    fn heights_ready(&mut self) -> bool {
        if self.ready || self.patch.m > MAX_TILE_CELLS {
            return self.ready;
        }
        let count = self.patch.vertex_count();
        let heights = &mut self.heights[..count];
        self.stats.heights +=
            self.mesh
                .heights_into(&self.corners, &self.patch, self.tile.take(), heights);
        self.ready = true;
        true
    }

    /// The range of the heights of the grid vertices of the sub-triangle with corners
    /// `corners`, all of them in the patch, from `heights`: every point of its microtriangles
    /// lies in its box over this range (see [`corners_box`]), and no tighter range has that.
    fn heights_range(&self, corners: &[GridVertex; 3]) -> [f32; 2] {
        let lo = [0, 1, 2].map(|k| corners[0][k].min(corners[1][k]).min(corners[2][k]));
        let hi = [0, 1, 2].map(|k| corners[0][k].max(corners[1][k]).max(corners[2][k]));
        let n = self.n as i32;
        let (mut a, mut b) = (f32::INFINITY, f32::NEG_INFINITY);
        // The sub-triangle's vertices are the grid vertices within `lo..=hi` on every axis;
        // each row of the first coordinate is a run of consecutive vertex numbers.
        for i in lo[0]..=hi[0] {
            let (j0, j1) = (lo[1].max(n - i - hi[2]), hi[1].min(n - i - lo[2]));
            if j0 > j1 {
                continue;
            }
            let (x, y) = (
                self.patch.vertex_number(&[i, j0, n - i - j0]),
                self.patch.vertex_number(&[i, j1, n - i - j1]),
            );
            for &h in &self.heights[x.min(y)..=x.max(y)] {
                a = a.min(h);
                b = b.max(h);
            }
        }
        [a, b]
    }

    /// The displaced points of the leaf's grid vertices (slots [`Leaf::used`]) into `out`:
    /// bit-identical to [`DisplacedMesh::displaced`], with the heights from the patch's
    /// [`Self::heights_ready`] where it has them.
    fn point(&mut self, leaf: &Leaf, out: &mut [Vec3; SLOTS]) {
        let ready = self.heights_ready();
        for_each_slot(leaf.used(), |s| {
            let g = leaf.vertex(s);
            out[s] = if ready && self.patch.contains(&g) {
                let h = self.heights[self.patch.vertex_number(&g)];
                let (base, normal, _) = self.corners.interpolate(&g);
                base + normal * h
            } else {
                self.stats.heights += 1;
                self.mesh.displaced(&self.corners, &g).point
            };
        });
    }

    /// The far end of the `t` range still worth searching.
    fn t_hi(&self) -> f32 {
        self.best.map_or(self.tmax, |b| b.t)
    }

    fn entry(&mut self, lo: DVec3, hi: DVec3) -> Option<f64> {
        self.stats.boxes += 1;
        let l = &self.ray.line;
        box_entry(l.o, l.d, lo, hi, self.tmin as f64, self.t_hi() as f64)
    }

    /// Visits `region` (whose box the ray enters; heights in `bounds`): its leaves' cells, or
    /// its children nearest first.
    fn visit(&mut self, region: Region, bounds: [f32; 2]) {
        if region.m <= LEAF_SIDE {
            self.leaf(&region);
            return;
        }
        let mut order = [(f64::INFINITY, 0usize, bounds); 4];
        let children = region.children();
        for (k, child) in children.iter().enumerate() {
            order[k].1 = k;
            // Bounds cost more than a box test: first see whether the ray enters the child's
            // box with its parent's bounds, which contain its own.
            let (lo, hi) = region_box(&self.corners, child, bounds, self.rounding);
            let Some(mut t) = self.entry(lo, hi) else {
                continue;
            };
            // The displacement's bounds over the child where it lies in the patch, else
            // (reaching past it) the parent's.
            if child.corners.iter().all(|g| region.contains(g)) {
                self.stats.bounds += 1;
                let b = if self.heights_ready() {
                    self.heights_range(&child.corners)
                } else {
                    self.mesh
                        .corner_bounds(&self.corners, &child.corners, bounds)
                };
                if b != bounds {
                    let (lo, hi) = region_box(&self.corners, child, b, self.rounding);
                    match self.entry(lo, hi) {
                        Some(tight) => t = tight,
                        None => continue,
                    }
                }
                order[k].2 = b;
            }
            order[k].0 = t;
        }
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        for (t, k, b) in order {
            if t == f64::INFINITY || t > self.t_hi() as f64 * (1.0 + 1e-9) || self.done() {
                return;
            }
            self.visit(children[k], b);
        }
    }

    /// Tests every microtriangle of the leaf `region` inside the patch: its grid vertices
    /// displaced and put in the ray's frame once ([`crate::leaf`]), then its cells in order.
    fn leaf(&mut self, region: &Region) {
        let leaf = leaf_cells(region, self.n);
        if leaf.cells().is_empty() {
            return;
        }
        let mut points = [Vec3::ZERO; SLOTS];
        self.point(&leaf, &mut points);
        let mut framed = Framed::default();
        framed.fill(&self.ray.watertight, &points, leaf.used());
        let mut tested = 0;
        for c in leaf.cells() {
            tested += 1;
            let tmax = self.t_hi();
            if framed.intersect(c, self.tmin, tmax).is_none() {
                continue;
            }
            let p = c.slots.map(|s| points[s as usize]);
            let g = leaf.cell(c).vertices();
            let range = [self.tmin, tmax];
            if let Some(h) = MicroHit::refined(self.ray, self.patch.prim, g, p, range, self.n) {
                self.best = Some(h);
            }
            if self.done() {
                break;
            }
        }
        self.stats.cells += tested;
    }
}

/// The cells of leaf `region` (of a grid of `n` cells a side), in the order they are tested:
/// rows of `i`, then `j`, the lower cell before the upper one.
fn leaf_cells(region: &Region, n: u32) -> Leaf {
    let [a, b, c] = region.corners;
    let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
    let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
    // A whole sub-triangle of the grid, not cut by its ancestors' limits: its cells relative
    // to `lo` depend only on its side and orientation.
    let whole = (0..3).all(|k| {
        lo[k] >= 0
            && if region.upper {
                region.hi[k] == hi[k] && region.lo[k] <= lo[k]
            } else {
                region.lo[k] == lo[k] && region.hi[k] >= hi[k]
            }
    });
    if whole && (1..=LEAF_SIDE).contains(&region.m) {
        static WHOLE: OnceLock<Vec<Leaf>> = OnceLock::new();
        let table = WHOLE.get_or_init(|| {
            (0..2 * LEAF_SIDE)
                .map(|t| {
                    let (m, upper) = (t / 2 + 1, t % 2 == 1);
                    let corners = if upper {
                        [[0, m, m], [m, 0, m], [m, m, 0]]
                    } else {
                        [[m, 0, 0], [0, m, 0], [0, 0, m]]
                    };
                    let canonical = Region::new(corners, m, upper, [i32::MIN; 3], [i32::MAX; 3]);
                    scan_leaf_cells(&canonical, (m * (1 + upper as i32)) as u32)
                })
                .collect()
        });
        let t = 2 * (region.m - 1) + region.upper as i32;
        return table[t as usize].moved([lo[0], lo[1]], n);
    }
    scan_leaf_cells(region, n)
}

/// [`leaf_cells`], by a scan of the leaf's bounding box.
fn scan_leaf_cells(region: &Region, n: u32) -> Leaf {
    let [a, b, c] = region.corners;
    let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
    let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
    let mut leaf = Leaf::new([lo[0], lo[1]], n);
    // A cell's vertices span `i..=i+1`, `j..=j+1`, `k..=k+1` (lower and upper alike), so they
    // all lie in the region ([`Region::contains`]) exactly when `rlo <= (i, j, k) < rhi`.
    let (rlo, rhi) = (region.lo, region.hi);
    let (klo, khi) = (rlo[2].max(0), rhi[2]);
    let n = n as i32;
    for i in lo[0].max(0).max(rlo[0])..hi[0].min(rhi[0]) {
        for j in lo[1].max(0).max(rlo[1])..hi[1].min(rhi[1]) {
            let k = n - 1 - i - j;
            if k >= klo && k < khi {
                leaf.push(i, j, false);
            }
            if k > klo && k - 1 < khi {
                leaf.push(i, j, true);
            }
        }
    }
    leaf
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Cell;

    /// Every cell of a patch in exactly one leaf, for even and odd sides.
    #[test]
    fn leaves_tile_the_patch_exactly_once() {
        for (n, per_side) in [(48u32, 1u32), (45, 1), (35, 5), (27, 3), (13, 1), (64, 8)] {
            for id in 0..per_side * per_side {
                let patch = Patch::from_id(id, per_side, n);
                let mut count = vec![0u32; (n * n) as usize];
                let mut stack = vec![Region::of(&patch)];
                while let Some(r) = stack.pop() {
                    if r.m <= LEAF_SIDE {
                        for idx in 0..n * n {
                            let cell = Cell::from_index(idx, n);
                            let g = cell.vertices();
                            if g.iter().all(|g| r.contains(g)) {
                                count[idx as usize] += 1;
                            }
                        }
                    } else {
                        stack.extend(r.children());
                    }
                }
                for idx in 0..n * n {
                    let cell = Cell::from_index(idx, n);
                    let inside = cell.vertices().iter().all(|g| patch.contains(g));
                    assert_eq!(
                        count[idx as usize], inside as u32,
                        "N={n} P={per_side} patch {id} cell {cell:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn children_are_counter_clockwise_grid_triangles() {
        let patch = Patch::from_id(0, 1, 45);
        let mut stack = vec![Region::of(&patch)];
        while let Some(r) = stack.pop() {
            let [a, b, c] = r.corners;
            for g in r.corners {
                assert_eq!(g[0] + g[1] + g[2], 45);
            }
            let cross = (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]);
            assert_eq!(cross, r.m * r.m, "{r:?}");
            if r.m > LEAF_SIDE {
                stack.extend(r.children());
            }
        }
    }

    /// [`leaf_cells`] lists exactly the cells of a leaf whose vertices the region contains, in
    /// the order of a scan of its bounding box.
    #[test]
    fn leaf_cells_are_the_regions_cells_in_scan_order() {
        for (n, per_side) in [
            (48u32, 1u32),
            (45, 1),
            (35, 5),
            (27, 3),
            (13, 1),
            (64, 8),
            (4, 1),
        ] {
            for id in 0..per_side * per_side {
                let mut stack = vec![Region::of(&Patch::from_id(id, per_side, n))];
                while let Some(r) = stack.pop() {
                    if r.m > LEAF_SIDE {
                        stack.extend(r.children());
                        continue;
                    }
                    let [a, b, c] = r.corners;
                    let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
                    let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
                    let mut want = Vec::new();
                    for i in lo[0].max(0)..hi[0] {
                        for j in lo[1].max(0)..hi[1] {
                            for upper in [false, true] {
                                if let Some(cell) = Cell::at(i, j, upper, n)
                                    && cell.vertices().iter().all(|g| r.contains(g))
                                {
                                    want.push(cell);
                                }
                            }
                        }
                    }
                    let leaf = leaf_cells(&r, n);
                    let got: Vec<Cell> = leaf.cells().iter().map(|c| leaf.cell(c)).collect();
                    assert_eq!(got, want, "N={n} P={per_side} patch {id} {r:?}");
                    let scan = scan_leaf_cells(&r, n);
                    assert_eq!(scan.used(), leaf.used());
                    let scanned: Vec<Cell> = scan.cells().iter().map(|c| scan.cell(c)).collect();
                    assert_eq!(scanned, want);
                    for c in leaf.cells() {
                        let g = leaf.cell(c).vertices();
                        for (k, s) in c.slots.iter().enumerate() {
                            assert_eq!(leaf.vertex(*s as usize), g[k]);
                        }
                    }
                }
            }
        }
    }
}
