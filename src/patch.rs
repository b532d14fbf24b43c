//! Patches: each base triangle's grid cut into `P x P` sub-triangles of `m = N / P` cells a
//! side (the cells of the grid at resolution `P`, scaled by `m`), registered with Embree as one
//! user primitive each. Each patch gets its own shell from the displacement's bounds over it,
//! so Embree's BVH does the coarse levels of the hierarchy: a ray is only walked through the
//! patches whose tight box it enters.

use glam::{DVec3, Vec3};

use crate::displacement::{round_down, round_up};
use crate::grid::{Cell, GridVertex};
use crate::leaf::rows;

/// The largest number of patches a side: `P² ≤ 64` primitives per base triangle keeps
/// Embree's BVH a few megabytes for thousands of triangles.
pub(crate) const MAX_PER_SIDE: u32 = 8;

/// The most Embree primitives (patches) [`auto_per_side`] gives a mesh: Embree's BVH over
/// user primitives costs about 100 bytes each, so this keeps it near 100 MB however large the
/// mesh, and every mesh of up to 16,384 triangles keeps 64 patches a triangle.
pub const PRIMITIVE_BUDGET: u64 = 1 << 20;

/// Patches (or sub-triangles of them) of at most this many cells a side are walked cell by
/// cell; larger ones are split into their four children ([`Patch::children`]), each with its
/// own shell, and only the children the ray's interval enters are walked, nearest first.
pub const LEAF_CELLS: i32 = 16;

/// How many levels of children below each patch keep their bounds once computed.
pub(crate) const CACHED_LEVELS: u32 = 2;

/// Entries of a patch's bounds block at [`CACHED_LEVELS`] levels.
pub(crate) const MAX_CACHED_PER_PATCH: usize = 20;

/// Cache entries per patch for `levels` cached levels: `4 + 16 + ...`.
#[inline]
pub(crate) fn cached_per_patch(levels: u32) -> usize {
    // 4^(levels + 1) by a shift (a power with a variable exponent is a loop).
    ((1usize << (2 * (levels + 1))) - 4) / 3
}

/// How many times a patch of `m` cells a side splits before its children are walked.
pub(crate) fn split_levels(mut m: i32) -> u32 {
    let mut levels = 0;
    while m > LEAF_CELLS && m % 2 == 0 {
        m /= 2;
        levels += 1;
    }
    levels
}

/// Where in a patch's cache entries (of `levels` cached levels) the bounds of child `c` (0..4)
/// of a region go: the region is at `depth` below the patch (0 for the patch itself) and has
/// number `index` among the `4^depth` regions of its level. `None` below the cached levels.
#[inline]
pub(crate) fn cache_slot(levels: u32, depth: u32, index: usize, c: usize) -> Option<usize> {
    let level = depth + 1;
    (level <= levels).then(|| cached_per_patch(level - 1) + 4 * index + c)
}

/// The patches per side a mesh of `triangles` base triangles at resolution `N` gets unless
/// told otherwise, keeping the patches (`triangles x P²`) within [`PRIMITIVE_BUDGET`] and at
/// least two cells a side: the fewest that make patches of at most 8 (`rows::MAX_SIDE`) cells a
/// side (traced by testing every microtriangle, `leaf::rows`, cheaper than a walk) where the
/// budget holds them; else the largest divisor of `N` not above 8 (`MAX_PER_SIDE`) or `N / 8`
/// that it holds; 1 if none does. Large meshes get one patch a triangle, the walk's hierarchy
/// inside it culling what Embree's BVH would, so that the build costs what the base mesh does.
/// Smaller patches than 8 cells a side are not sought: below N = 64 they traced up to half as
/// fast again, or slower, for two to five times the memory (docs/benchmarks.md, "Patches for
/// small N").
pub fn auto_per_side(n: u32, triangles: usize) -> u32 {
    let fits =
        |p: u32| n.is_multiple_of(p) && triangles as u64 * (p as u64).pow(2) <= PRIMITIVE_BUDGET;
    let rows = (n.div_ceil(rows::MAX_SIDE as u32)..=n / 2)
        .find(|&p| n.is_multiple_of(p))
        .filter(|&p| fits(p));
    rows.unwrap_or_else(|| {
        let most = MAX_PER_SIDE.max(n / rows::MAX_SIDE as u32);
        (1..=most.min(n / 2)).rev().find(|&p| fits(p)).unwrap_or(1)
    })
}

/// A patch of a base triangle, or a sub-triangle of one (see [`Patch::children`]): a
/// triangle of the grid whose corners are grid vertices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Patch {
    /// The base triangle.
    pub prim: u32,
    /// Cells a side.
    pub m: i32,
    /// Whether it points the other way from its base triangle (as upper cells do).
    pub upper: bool,
    /// Its corner grid vertices (at resolution `N`), counter-clockwise.
    pub corners: [GridVertex; 3],
    /// The corners' component-wise minimum for a lower patch, maximum for an upper one: the
    /// bound [`Patch::contains`] tests against.
    limit: GridVertex,
}

/// The corners of each child of [`Patch::children`] among [`Patch::child_points`].
pub(crate) const CHILD_CORNERS: [[usize; 3]; 4] = [[0, 3, 5], [3, 1, 4], [5, 4, 2], [4, 5, 3]];

impl Patch {
    /// Patch `id` (`prim * P² + cell.index(P)`) of a mesh with `per_side` patches a side at
    /// resolution `n`.
    pub fn from_id(id: u32, per_side: u32, n: u32) -> Patch {
        let per = per_side * per_side;
        let cell = Cell::from_index(id % per, per_side);
        let m = (n / per_side) as i32;
        let corners = cell.vertices().map(|v| v.map(|x| x * m));
        Patch::new(id / per, m, cell.upper, corners)
    }

    /// The same patch of base triangle `prim`.
    #[inline]
    pub fn of(self, prim: u32) -> Patch {
        Patch { prim, ..self }
    }

    fn new(prim: u32, m: i32, upper: bool, corners: [GridVertex; 3]) -> Patch {
        let pick = |k: usize| {
            let (a, b, c) = (corners[0][k], corners[1][k], corners[2][k]);
            if upper {
                a.max(b).max(c)
            } else {
                a.min(b).min(c)
            }
        };
        Patch {
            prim,
            m,
            upper,
            corners,
            limit: [pick(0), pick(1), pick(2)],
        }
    }

    /// The four half-size sub-triangles of a patch with an even number of cells a side, cut at
    /// its edges' midpoints: the three at its corners (0, 1, 2), then the middle one, which
    /// points the other way. They tile the patch's cells exactly once.
    pub fn children(&self) -> [Patch; 4] {
        debug_assert!(self.m % 2 == 0, "children of an odd patch");
        // The midpoints once for the four (a loop, not an array's map, which does not inline).
        let points = self.child_points();
        let mut out = [*self; 4];
        for (c, child) in out.iter_mut().enumerate() {
            *child = self.child_among(&points, c);
        }
        out
    }

    /// Child `c` of [`Patch::children`] (its corners picked by table, not by branches).
    #[inline(always)]
    pub fn child(&self, c: usize) -> Patch {
        debug_assert!(self.m % 2 == 0 && c < 4, "child {c} of an odd patch");
        self.child_among(&self.child_points(), c)
    }

    /// Child `c`, its corners `CHILD_CORNERS[c]` of `points` ([`Patch::child_points`]).
    #[inline(always)]
    pub(crate) fn child_among(&self, points: &[GridVertex; 6], c: usize) -> Patch {
        let [i, j, k] = CHILD_CORNERS[c];
        let corners = [points[i], points[j], points[k]];
        Patch::new(self.prim, self.m / 2, self.upper ^ (c == 3), corners)
    }

    /// The corners of the patch's children: its own corners, then its edges' midpoints (the
    /// corners of child `c` are `CHILD_CORNERS[c]` of them).
    #[inline(always)]
    pub(crate) fn child_points(&self) -> [GridVertex; 6] {
        let [a, b, d] = self.corners;
        // Coordinates are at least 0: halving is a shift.
        let mid = |p: GridVertex, q: GridVertex| [0, 1, 2].map(|k| (p[k] + q[k]) >> 1);
        [a, b, d, mid(a, b), mid(b, d), mid(d, a)]
    }

    /// Whether grid vertex `g` lies in the patch: a lower patch is where every coordinate is at
    /// least its corners' minimum, an upper one where every coordinate is at most their maximum.
    #[inline]
    pub fn contains(&self, g: &GridVertex) -> bool {
        if self.upper {
            (0..3).all(|k| g[k] <= self.limit[k])
        } else {
            (0..3).all(|k| g[k] >= self.limit[k])
        }
    }

    /// The grid vertex at `(a, b)` in its own frame ([`Patch::vertex_number`]'s rows and
    /// columns): `a` and `b` steps from its limit along the first two coordinates, inwards.
    #[inline]
    pub(crate) fn local(&self, a: i32, b: i32) -> GridVertex {
        let s = if self.upper { -1 } else { 1 };
        let l = self.limit;
        [l[0] + s * a, l[1] + s * b, l[2] + s * (self.m - a - b)]
    }

    /// The `(a, b)` in its own frame ([`Patch::local`]) of grid vertex `g`, which it contains.
    #[inline]
    pub(crate) fn local_of(&self, g: &GridVertex) -> [usize; 2] {
        [0, 1].map(|k| (g[k] - self.limit[k]).unsigned_abs() as usize)
    }

    /// Its grid vertices: `(m + 1)(m + 2) / 2`.
    #[inline]
    pub fn vertex_count(&self) -> usize {
        let m = self.m as usize;
        (m + 1) * (m + 2) / 2
    }

    /// The number in `0..vertex_count()` of grid vertex `g`, which it contains: rows of its
    /// first coordinate's distance from the limit, then the second's.
    #[inline]
    pub fn vertex_number(&self, g: &GridVertex) -> usize {
        let [a, b] = self.local_of(g);
        let m = self.m as usize;
        // Rows 0..a hold m + 1, m, ..., m + 2 - a vertices.
        a * (2 * m + 3 - a) / 2 + b
    }

    /// The grid vertex numbered `index` (the inverse of [`Patch::vertex_number`]), in order:
    /// calls `f(number, vertex)` for every grid vertex of the patch.
    pub fn for_each_vertex(&self, mut f: impl FnMut(usize, GridVertex)) {
        let mut number = 0;
        for a in 0..=self.m {
            for b in 0..=self.m - a {
                f(number, self.local(a, b));
                number += 1;
            }
        }
    }

    /// The grid position (in base-triangle barycentrics) of patch-local barycentrics `l`.
    pub fn to_base(&self, l: [f64; 3], n: u32) -> [f64; 3] {
        let c = &self.corners;
        let nf = n as f64;
        [0, 1, 2]
            .map(|k| (l[0] * c[0][k] as f64 + l[1] * c[1][k] as f64 + l[2] * c[2][k] as f64) / nf)
    }
}

/// The shell's height range for bounds `[lo, hi]` of a (sub-)triangle of the given diameter,
/// padded by a hair, plus `rounding` (how far single-precision rounding can move a displaced
/// point), so that the shell strictly contains its microtriangles.
pub(crate) fn padded(bounds: [f32; 2], diameter: f64, rounding: f64) -> [f32; 2] {
    let [lo, hi] = bounds;
    let pad = 1e-5 * diameter + 1e-5 * (lo.abs().max(hi.abs()) as f64) + rounding;
    [(lo as f64 - pad) as f32, (hi as f64 + pad) as f32]
}

/// The f32 box containing the points, rounded outwards.
pub(crate) fn outward_box(points: impl IntoIterator<Item = DVec3>) -> (Vec3, Vec3) {
    let mut lo = DVec3::INFINITY;
    let mut hi = DVec3::NEG_INFINITY;
    for p in points {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    let (down, up) = (round_down, round_up);
    (
        Vec3::new(down(lo.x), down(lo.y), down(lo.z)),
        Vec3::new(up(hi.x), up(hi.y), up(hi.z)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patches_tile_the_grid_exactly_once() {
        for (n, p) in [(8u32, 4u32), (12, 3), (64, 8), (6, 1)] {
            let mut owner = vec![None; (n * n) as usize];
            for id in 0..p * p {
                let patch = Patch::from_id(id, p, n);
                for idx in 0..n * n {
                    let cell = Cell::from_index(idx, n);
                    if cell.vertices().iter().all(|g| patch.contains(g)) {
                        assert!(
                            owner[idx as usize].is_none(),
                            "cell {cell:?} in two patches"
                        );
                        owner[idx as usize] = Some(id);
                    }
                }
            }
            assert!(
                owner.iter().all(|o| o.is_some()),
                "N={n} P={p}: a cell in no patch"
            );
        }
    }

    #[test]
    fn children_tile_their_patch_exactly_once() {
        let n = 48u32;
        for id in 0..9 {
            let top = Patch::from_id(id, 3, n);
            // Two levels: 16 cells a side, then 8, then 4.
            let mut level = vec![top];
            for _ in 0..2 {
                level = level.iter().flat_map(|p| p.children()).collect();
            }
            for idx in 0..n * n {
                let cell = Cell::from_index(idx, n);
                let inside = |p: &Patch| cell.vertices().iter().all(|g| p.contains(g));
                let owners = level.iter().filter(|p| inside(p)).count();
                assert_eq!(owners, inside(&top) as usize, "cell {cell:?} of patch {id}");
            }
            for p in &level {
                assert_eq!(p.m, 4);
                // Counter-clockwise like the base triangle: the same orientation in the
                // (w1, w2) plane.
                let [a, b, c] = p.corners;
                let cross = (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1]);
                assert!(cross > 0, "{p:?}");
            }
        }
    }

    #[test]
    fn vertex_numbers_enumerate_each_patch_vertex_once() {
        let n = 64u32;
        for id in 0..16 {
            let top = Patch::from_id(id, 4, n);
            for region in std::iter::once(top).chain(top.children()) {
                let mut seen = vec![false; region.vertex_count()];
                let mut count = 0;
                region.for_each_vertex(|i, g| {
                    assert!(region.contains(&g), "{g:?} of {region:?}");
                    assert_eq!(g.iter().sum::<i32>(), n as i32);
                    assert_eq!(region.vertex_number(&g), i);
                    assert!(!seen[i]);
                    seen[i] = true;
                    count += 1;
                });
                assert_eq!(count, region.vertex_count());
                // Every grid vertex of the triangle it contains is among them.
                let inside = (0..=n as i32)
                    .flat_map(|p| (0..=n as i32 - p).map(move |q| [p, q, n as i32 - p - q]))
                    .filter(|g| region.contains(g))
                    .count();
                assert_eq!(inside, count);
            }
        }
    }

    #[test]
    fn auto_per_side_divides_n() {
        for n in 1..200 {
            let p = auto_per_side(n, 1);
            assert_eq!(n % p, 0);
            assert!(p == 1 || n / p >= 2);
            // Patches rows trace wherever N has a divisor making them, else at most 8.
            let rows = (2..=rows::MAX_SIDE as u32).any(|m| n % m == 0 && n / m >= 1);
            assert!(
                n / p <= rows::MAX_SIDE as u32 || !rows || p <= MAX_PER_SIDE,
                "N={n}: P={p}"
            );
        }
        assert_eq!(auto_per_side(64, 1), 8);
        assert_eq!(auto_per_side(128, 1), 16);
        assert_eq!(auto_per_side(100, 1), 20);
        assert_eq!(auto_per_side(1024, 1), 128);
        assert_eq!(auto_per_side(16, 1), 2);
        assert_eq!(auto_per_side(32, 1), 4);
        assert_eq!(auto_per_side(48, 1), 6);
        assert_eq!(auto_per_side(8, 1), 1);
        assert_eq!(auto_per_side(7, 1), 1);
        assert_eq!(auto_per_side(11, 1), 1);
        assert_eq!(cached_per_patch(CACHED_LEVELS), MAX_CACHED_PER_PATCH);
    }

    #[test]
    fn auto_per_side_keeps_the_primitives_within_the_budget() {
        // The built-in terrain keeps 64 patches a triangle; a 512 x 512-quad terrain one.
        assert_eq!(auto_per_side(64, 2048), 8);
        assert_eq!(auto_per_side(16, 2048), 2);
        assert_eq!(auto_per_side(64, 12_288), 8);
        assert_eq!(auto_per_side(64, 524_288), 1);
        assert_eq!(auto_per_side(16, 524_288), 1);
        // 100,000 triangles: 4 patches (P = 2) fit, 16 do not.
        assert_eq!(auto_per_side(64, 100_000), 2);
        // 48 has the divisor 3: 9 patches.
        assert_eq!(auto_per_side(48, 100_000), 3);
        // From N = 128 the terrain gets 256 patches a triangle (8 cells a side at 128, 16 at
        // 256), where the budget holds it: enough that at N = 1024 no patch splits below its
        // cached levels.
        assert_eq!(auto_per_side(128, 2048), 16);
        assert_eq!(auto_per_side(256, 2048), 16);
        assert_eq!(auto_per_side(512, 2048), 16);
        assert_eq!(auto_per_side(1024, 2048), 16);
        assert_eq!(split_levels(1024 / 16), CACHED_LEVELS);
        assert_eq!(auto_per_side(2048, 2048), 16);
        assert_eq!(auto_per_side(1024, 12_288), 8);
        for n in 1..100 {
            for t in [1usize, 1000, 20_000, 300_000, 2_000_000] {
                let p = auto_per_side(n, t);
                assert_eq!(n % p, 0);
                assert!(p == 1 || t as u64 * (p as u64).pow(2) <= PRIMITIVE_BUDGET);
                assert!(p <= auto_per_side(n, 1));
                assert!(p <= MAX_PER_SIDE.max(n / 8) || n / p <= rows::MAX_SIDE as u32);
            }
        }
    }
}
