//! The model: a base triangle mesh with vertex normals, a grid resolution `N` and a
//! displacement, validated once at construction.
//!
//! Conventions, stated once: a base triangle `(P0, P1, P2)` has the geometric normal
//! `Ng = (P1 - P0) x (P2 - P0)` (Embree's), barycentric coordinates `w = (w0, w1, w2)` with
//! Embree's `u = w1, v = w2`; the displaced surface is `S(w) = P(w) + h(w) n(w)` with the
//! unnormalised blend `n(w) = Σ wᵢ nᵢ` of the unit vertex normals.

use glam::{DVec3, Vec2, Vec3};
use rayon::prelude::*;
use strength_reduce::StrengthReducedU32;

use crate::cache::{CacheStats, DEFAULT_CACHE_BYTES, Found, Lookup, TileCache};
use crate::displacement::{
    BasePoint, BaseTriangle, Displacement, PointLanes, round_down, round_up,
};
use crate::error::{Error, Result};
use crate::grid::{Cell, GridVertex};
use crate::leaf::rows;
use crate::patch::{self, Patch};
use crate::shell::{HullFrame, SLAB_WORDS, Shell};

/// The largest grid resolution: `N²` microtriangle indices must fit in a `u32`.
pub const MAX_N: u32 = 32768;

/// A base mesh as a renderer hands it over.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshData {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// One normal per vertex, shared by the triangles that share the vertex (any length but
    /// zero; normalised here).
    pub normals: Vec<Vec3>,
    /// Optional texture coordinates, one per vertex.
    pub uvs: Option<Vec<Vec2>>,
    /// Triangles as indices into the vertex arrays, counter-clockwise seen from the side
    /// the normals face (either orientation is accepted per triangle).
    pub triangles: Vec<[u32; 3]>,
}

/// What the walk knows of one base triangle beyond its vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleInfo {
    /// The displacement's bounds `[min, max]`; heights are clamped to them.
    pub bounds: [f32; 2],
    /// The shell's height range: the bounds, padded by a hair so that the shell strictly
    /// contains every microtriangle.
    pub shell: [f32; 2],
    /// `+1` when the vertex normals lie on the side of `Ng`, `-1` when on the other.
    pub sigma: f32,
    /// How far single-precision rounding can move a displaced point of this triangle.
    pub rounding: f32,
    /// How far outside its shell a patch's microtriangles can reach, as a distance along a
    /// shell face from its edges: displaced points are off their grid lines by rounding, and
    /// the lines of grid points on a patch edge off the side through its corner lines, together
    /// at most 3 x `rounding`; a ray passing a corner line that close meets the extension of one
    /// of the two sides there within that over `sin(α/2)`, `α` the triangle's smallest angle
    /// (patches are similar to their triangle).
    pub slack: f32,
    /// How rays are traced through the triangle: by the walk, or where its assumptions about
    /// the shell do not hold, by the general route ([`crate::descent`]), and why.
    pub route: Route,
}

/// How rays are traced through a base triangle (see [`TriangleInfo::route`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Route {
    /// The walk: the shell does not fold, its walls are planar (up to rounding), rounding is
    /// a small part of a cell.
    Walk,
    /// General route: the vertex normals lie on both sides of the face (a normal in the face's
    /// plane, past 90 degrees from it, or pointing inwards).
    NormalsAcrossFace,
    /// General route: the columns along the normals cross within the height range (the shell
    /// folds through itself).
    ColumnsCross,
    /// General route: the walls between cells twist, so microtriangles reach out of their
    /// cells' columns by more than rounding.
    TwistedWalls,
    /// General route: single-precision rounding of displaced points spans a good part of a
    /// cell (far from the origin, or at a resolution near the float spacing).
    Rounding,
}

impl Route {
    /// Whether the walk traces the triangle.
    pub fn walks(self) -> bool {
        self == Route::Walk
    }
}

/// How many base triangles take each route ([`DisplacedMesh::stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "lab", derive(serde::Serialize))]
pub struct MeshStats {
    /// Base triangles.
    pub triangles: u64,
    /// Traced by the walk.
    pub walk: u64,
    /// Traced by the general route, for any of the reasons below.
    pub general: u64,
    /// General route: vertex normals on both sides of the face ([`Route::NormalsAcrossFace`]).
    pub normals_across_face: u64,
    /// General route: columns crossing within the height range ([`Route::ColumnsCross`]).
    pub columns_cross: u64,
    /// General route: walls twisting past rounding ([`Route::TwistedWalls`]).
    pub twisted_walls: u64,
    /// General route: rounding spanning cells ([`Route::Rounding`]).
    pub rounding: u64,
}

/// A displaced triangle mesh: what the walk traces and `pretess` tessellates.
pub struct DisplacedMesh<D: Displacement> {
    /// A number no other mesh of this process has had ([`Self::uid`]), renewed where the
    /// mesh changes (its patches).
    uid: u64,
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    uvs: Option<Vec<Vec2>>,
    triangles: Vec<[u32; 3]>,
    info: Vec<TriangleInfo>,
    /// Per triangle, whether its walls twist too much over its shell's whole height range: only
    /// these are decided again by their patches' ranges ([`Self::route_by_patches`]).
    twisted: Vec<bool>,
    n: u32,
    displacement: D,
    /// Patches per side `P` (see [`crate::patch`]).
    per_side: u32,
    /// The `P²` patches of a triangle, by number (their `prim` is 0).
    patch_table: Vec<Patch>,
    /// `P²`, for dividing patch ids by multiplications.
    per_triangle: StrengthReducedU32,
    /// Per triangle, which end each edge is interpolated from (see [`BaseCorners`]).
    edge_ends: Vec<[bool; 3]>,
    /// The displacement's bounds over each patch (clamped into its triangle's), by patch id:
    /// `P²` pairs of floats per base triangle.
    patch_bounds: Vec<[f32; 2]>,
    /// The levels of sub-triangles below each patch ([`Patch::children`]) whose bounds are
    /// kept in the cache, a block of 4 pairs of floats per patch for one level, 20 for two,
    /// filled when a walk first descends into the patch: as many as patches split, at most
    /// [`patch::CACHED_LEVELS`].
    /// Deeper levels are computed on the fly.
    cached_levels: u32,
    /// Whether walks descend into sub-triangles of large patches (see [`Self::splits`]).
    hierarchy: bool,
    /// Heights of the regions walks step through, by tile (see [`Self::tile`]), and the
    /// bounds of sub-triangles of patches, a block per patch after the tiles
    /// ([`Self::cached_child_bounds`]); `None` when disabled.
    cache: Option<TileCache>,
    /// The tiles of heights: the bounds block of patch `id` is tile `height_tiles + id`.
    height_tiles: u64,
    /// The cache's byte limit.
    cache_limit: usize,
    /// The depth below its patch of a walked region of a patch that splits: every such
    /// patch splits as often (see [`Self::splits`]).
    leaf_depth: u32,
    /// Whether the walk's leaves (below the patches, which split) are traced two levels down
    /// by `rows::trace_split_region` ([`Self::leaf_split_tile`]).
    split_leaves: bool,
}

/// Cells a side of the largest region whose heights are cached; walks over larger ones (the
/// patches of triangles that do not split, at large `N`) compute their heights as they go.
pub const MAX_TILE_CELLS: i32 = patch::LEAF_CELLS;

/// Grid vertices of a tile of [`MAX_TILE_CELLS`] cells a side.
pub const MAX_TILE_VERTICES: usize = ((MAX_TILE_CELLS + 1) * (MAX_TILE_CELLS + 2) / 2) as usize;

/// Walls twisting by more than this many times the rounding of displaced points (how far
/// microtriangles reach out of their cells' columns) send a triangle to the general route.
const TWIST_THRESHOLD: f64 = 1.0;

/// Where on the mesh a hit lies: see [`DisplacedMesh::locate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Located {
    /// The hit microtriangle's cell.
    pub cell: Cell,
    /// The cell's number in `0..N²` ([`Cell::index`]).
    pub index: u32,
    /// The interpolated texture coordinate.
    pub uv: Vec2,
}

/// A grid vertex of one base triangle, undisplaced and displaced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceVertex {
    /// Undisplaced position `P(w)`.
    pub base: Vec3,
    /// Blended normal `n(w)` (unnormalised).
    pub normal: Vec3,
    /// Interpolated texture coordinate (zero without uv).
    pub uv: Vec2,
    /// Clamped height.
    pub height: f32,
    /// Displaced position `P(w) + h n(w)`.
    pub point: Vec3,
}

/// A base triangle's corners (position, unit normal, uv) and, per edge, which end it is
/// interpolated from: everything [`DisplacedMesh::surface_vertex`] reads of the mesh.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BaseCorners {
    pub prim: u32,
    n: u32,
    c: [(Vec3, Vec3, Vec2); 3],
    /// For the edge opposite corner `z`: interpolate from its second end `z + 2`, not `z + 1`.
    from_second: [bool; 3],
}

impl BaseCorners {
    /// How far, per axis, a displaced point ([`DisplacedMesh::displaced`]) can be from the
    /// exact point of its exact line ([`Self::exact_line`]) at its height, heights lying in
    /// `heights`: its base point's and normal's interpolation (within 4 units of 2^-24 of the
    /// corners' largest coordinate on the axis, and of 1), the move along the normal and its
    /// rounding, together below 6 units of 2^-24 of the coordinate plus the height.
    pub fn rounding(&self, heights: [f32; 2]) -> DVec3 {
        let h = heights[0].abs().max(heights[1].abs()) as f64;
        let m = self
            .c
            .iter()
            .fold(DVec3::ZERO, |m, c| m.max(c.0.as_dvec3().abs()));
        6.0 * 2f64.powi(-24) * (m + DVec3::splat(h))
    }

    /// The corners' exact lines ([`Self::exact_line`] of the triangle's corners).
    pub(crate) fn corner_lines(&self) -> [(DVec3, DVec3); 3] {
        self.c.map(|c| (c.0.as_dvec3(), c.1.as_dvec3()))
    }

    /// The exact line of grid point `g` (any integer triple summing to `N`, also outside the
    /// triangle): base point and blended normal as affine combinations of the corners, in
    /// double precision. [`Self::interpolate`]'s single-precision values are within a few units
    /// in the last place of it.
    pub fn exact_line(&self, g: &GridVertex) -> (DVec3, DVec3) {
        let nf = self.n as f64;
        let mut p = DVec3::ZERO;
        let mut n = DVec3::ZERO;
        for (l, c) in self.c.iter().enumerate() {
            let w = g[l] as f64 / nf;
            p += w * c.0.as_dvec3();
            n += w * c.1.as_dvec3();
        }
        (p, n)
    }

    /// Base point, blended normal and uv at grid vertex `g`: corners are copied, edge points
    /// are interpolated from the edge's lower end in [`vertex_key`] order (so both triangles
    /// sharing the edge compute the same bits), interior points from all three corners.
    #[inline]
    pub(crate) fn interpolate(&self, g: &GridVertex) -> (Vec3, Vec3, Vec2) {
        let nf = self.n as f32;
        let c = &self.c;
        let zeros = g.iter().filter(|&&x| x == 0).count();
        match zeros {
            2 => {
                let l = if g[0] != 0 {
                    0
                } else if g[1] != 0 {
                    1
                } else {
                    2
                };
                c[l]
            }
            1 => {
                let z = if g[0] == 0 {
                    0
                } else if g[1] == 0 {
                    1
                } else {
                    2
                };
                let (mut a, mut b) = ((z + 1) % 3, (z + 2) % 3);
                if self.from_second[z] {
                    std::mem::swap(&mut a, &mut b);
                }
                let (wa, wb) = (g[a] as f32 / nf, g[b] as f32 / nf);
                (
                    c[a].0 * wa + c[b].0 * wb,
                    c[a].1 * wa + c[b].1 * wb,
                    c[a].2 * wa + c[b].2 * wb,
                )
            }
            _ => {
                let w = g.map(|x| x as f32 / nf);
                (
                    c[0].0 * w[0] + c[1].0 * w[1] + c[2].0 * w[2],
                    c[0].1 * w[0] + c[1].1 * w[1] + c[2].1 * w[2],
                    c[0].2 * w[0] + c[1].2 * w[1] + c[2].2 * w[2],
                )
            }
        }
    }

    /// The sub-triangle of the grid with corners `corners` (grid vertices) as the displacement
    /// sees it when asked for bounds.
    pub(crate) fn sub_triangle(&self, corners: &[GridVertex; 3]) -> BaseTriangle {
        let corners = corners.map(|g| self.interpolate(&g));
        BaseTriangle {
            prim: self.prim,
            positions: corners.map(|c| c.0),
            uvs: corners.map(|c| c.2),
        }
    }

    /// Base points, uv and barycentrics (`g / N`) of [`LANES`] grid vertices at once, given by
    /// their coordinates `g[k][lane]`, each `[coordinate][lane]`: [`Self::interpolate`]'s values
    /// up to the sign of a zero, as [`Self::lines`].
    #[inline(always)]
    pub(crate) fn points(&self, g: &[[i32; LANES]; 3]) -> Lanes<3, 2, 3> {
        let nf = self.n as f32;
        let w = g.map(|g| g.map(|x| x as f32 / nf));
        let c = &self.c;
        let blend = |f: fn(&(Vec3, Vec3, Vec2)) -> f32| -> [f32; LANES] {
            let (a, b, d) = (f(&c[0]), f(&c[1]), f(&c[2]));
            std::array::from_fn(|l| a * w[0][l] + b * w[1][l] + d * w[2][l])
        };
        (
            [blend(|c| c.0.x), blend(|c| c.0.y), blend(|c| c.0.z)],
            [blend(|c| c.2.x), blend(|c| c.2.y)],
            w,
        )
    }

    /// Base points and blended normals of [`LANES`] grid vertices at once, given by their
    /// coordinates `g[k][lane]`: `(base, normal)`, each `[axis][lane]`. [`Self::interpolate`]'s
    /// values up to the sign of a zero: its interior formula, which gives corners and edge
    /// points the values of its own cases (a weight of `N / N` is exactly one, a weight of zero
    /// adds a zero, and a sum of two terms is the same in either order).
    #[inline(always)]
    pub(crate) fn lines(&self, g: &[[i32; LANES]; 3]) -> ([[f32; LANES]; 3], [[f32; LANES]; 3]) {
        let nf = self.n as f32;
        let mut w = [[0.0; LANES]; 3];
        for k in 0..3 {
            for l in 0..LANES {
                w[k][l] = g[k][l] as f32 / nf;
            }
        }
        let c = &self.c;
        let (mut p, mut n) = ([[0.0; LANES]; 3], [[0.0; LANES]; 3]);
        for axis in 0..3 {
            let (p0, p1, p2) = (c[0].0[axis], c[1].0[axis], c[2].0[axis]);
            let (n0, n1, n2) = (c[0].1[axis], c[1].1[axis], c[2].1[axis]);
            for l in 0..LANES {
                p[axis][l] = p0 * w[0][l] + p1 * w[1][l] + p2 * w[2][l];
                n[axis][l] = n0 * w[0][l] + n1 * w[1][l] + n2 * w[2][l];
            }
        }
        (p, n)
    }
}

/// The most words of a patch's bounds block ([`DisplacedMesh::bounds_block_words`]).
const MAX_BOUNDS_BLOCK: usize = (8 + 4 * SLAB_WORDS) * patch::MAX_CACHED_PER_PATCH / 4;

/// A new [`DisplacedMesh::uid`].
fn next_uid() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// `(row, column)` in its own frame ([`Patch::local`]) of vertex number `i` of a region of `m`
/// cells a side, in [`Patch::for_each_vertex`]'s order (past its last vertex, along the row
/// beyond its last).
const fn vertex_at(m: i32, i: usize) -> (i32, i32) {
    let (mut a, mut first) = (0, 0);
    while a <= m && first + (m - a + 1) as usize <= i {
        first += (m - a + 1) as usize;
        a += 1;
    }
    (a, (i - first) as i32)
}

/// Entries of a table of [`VERTEX_AT`]: the vertices of a region of [`MAX_TILE_CELLS`] cells a
/// side, in whole runs of [`LANES`].
const VERTEX_TABLE: usize = ((MAX_TILE_CELLS + 1) * (MAX_TILE_CELLS + 2) / 2) as usize;
const VERTEX_RUNS: usize = VERTEX_TABLE.div_ceil(LANES) * LANES;

/// [`vertex_at`] by `m` up to [`MAX_TILE_CELLS`]: the rows, then the columns, by vertex number
/// (zero past the last vertex, with room for a load of 16 bytes from the last run).
static VERTEX_AT: [[[u8; VERTEX_RUNS + LANES]; 2]; MAX_TILE_CELLS as usize + 1] = {
    let mut t = [[[0; VERTEX_RUNS + LANES]; 2]; MAX_TILE_CELLS as usize + 1];
    let mut m = 0;
    while m <= MAX_TILE_CELLS {
        let mut i = 0;
        while i < ((m + 1) * (m + 2) / 2) as usize {
            let (a, b) = vertex_at(m, i);
            t[m as usize][0][i] = a as u8;
            t[m as usize][1][i] = b as u8;
            i += 1;
        }
        m += 1;
    }
    t
};

/// A height clamped into a triangle's bounds `[lo, hi]`: NaN becomes the lower bound.
#[inline(always)]
fn clamp_height(h: f32, [lo, hi]: [f32; 2]) -> f32 {
    if h >= lo { h.min(hi) } else { lo }
}

/// The displacement's bounds `[a, b]` of a sub-triangle clamped into `within`, bounds known to
/// contain its heights; `within` itself if they are not a range.
#[inline]
fn clamp_bounds([a, b]: [f32; 2], within: [f32; 2]) -> [f32; 2] {
    let [lo, hi] = within;
    if a <= b {
        [a.clamp(lo, hi), b.clamp(lo, hi)]
    } else {
        within
    }
}

/// The cell ([`Cell::from_index`]) of a region's grid of two cells a side, its corners the
/// region's in order, that is each of its children ([`Patch::children`]).
const CHILD_CELL: [usize; 4] = [3, 2, 0, 1];

/// Grid vertices [`BaseCorners::lines`] takes at once.
pub(crate) const LANES: usize = 8;

/// Three groups of values of [`LANES`] grid vertices, by coordinate and lane.
pub(crate) type Lanes<const A: usize, const B: usize, const C: usize> =
    ([[f32; LANES]; A], [[f32; LANES]; B], [[f32; LANES]; C]);

/// `f` of each triangle `0..count`, computed in parallel; on failure the error of the first
/// failing triangle, as a serial scan finds it (so the error a mesh gets does not depend on
/// the threads).
fn per_triangle<T: Send>(
    count: usize,
    f: impl Fn(usize) -> Result<T> + Sync + Send,
) -> Result<Vec<T>> {
    let all: Vec<Result<T>> = (0..count).into_par_iter().map(f).collect();
    all.into_iter().collect()
}

fn check_finite3(what: &'static str, v: &[Vec3]) -> Result<()> {
    match v.iter().position(|p| !p.is_finite()) {
        Some(index) => Err(Error::NonFinite {
            what,
            index,
            value: v[index].to_array(),
        }),
        None => Ok(()),
    }
}

/// A total order on vertices by their data (position, then normal, then uv), so that the two
/// triangles sharing an edge interpolate along it from the same end, whatever their indices.
fn vertex_key(p: Vec3, n: Vec3, uv: Vec2) -> [u32; 8] {
    let b = |x: f32| {
        let bits = x.to_bits();
        // Map IEEE order to unsigned order.
        if bits >> 31 == 1 {
            !bits
        } else {
            bits | 1 << 31
        }
    };
    [
        b(p.x),
        b(p.y),
        b(p.z),
        b(n.x),
        b(n.y),
        b(n.z),
        b(uv.x),
        b(uv.y),
    ]
}

impl<D: Displacement> DisplacedMesh<D> {
    /// Validates `data` and builds the mesh.
    ///
    /// # Errors
    /// The first problem found, named: an empty mesh, arrays of different lengths, a NaN or
    /// infinite coordinate, an index out of range, a zero-area triangle, a zero-length normal,
    /// an `N` out of `1..=MAX_N`, or invalid displacement bounds. Any finite normals and
    /// displacement are traced: triangles whose shell folds, whose walls twist or whose
    /// rounding spans cells take the general route ([`Self::stats`] counts them).
    pub fn new(data: MeshData, n: u32, displacement: D) -> Result<Self> {
        Self::with_options(data, n, displacement, None, true)
    }

    /// [`Self::new`] with `per_side` patches a side (`None`: [`patch::auto_per_side`]) and
    /// the hierarchy inside patches on or off: what the builder makes, each patch's bounds
    /// computed once.
    pub(crate) fn with_options(
        data: MeshData,
        n: u32,
        displacement: D,
        per_side: Option<u32>,
        hierarchy: bool,
    ) -> Result<Self> {
        let MeshData {
            positions,
            normals,
            uvs,
            triangles,
        } = data;
        if positions.is_empty() {
            return Err(Error::EmptyMesh("no vertices"));
        }
        if triangles.is_empty() {
            return Err(Error::EmptyMesh("no triangles"));
        }
        if n == 0 || n > MAX_N {
            return Err(Error::Resolution { n, max: MAX_N });
        }
        let expected = positions.len();
        if normals.len() != expected {
            return Err(Error::LengthMismatch {
                what: "normals",
                got: normals.len(),
                expected,
            });
        }
        if let Some(uv) = &uvs {
            if uv.len() != expected {
                return Err(Error::LengthMismatch {
                    what: "uvs",
                    got: uv.len(),
                    expected,
                });
            }
            if let Some(index) = uv.iter().position(|t| !t.is_finite()) {
                let value = [uv[index].x, uv[index].y, 0.0];
                return Err(Error::NonFinite {
                    what: "uv",
                    index,
                    value,
                });
            }
        }
        check_finite3("position", &positions)?;
        check_finite3("normal", &normals)?;
        if let Some(vertex) = normals
            .par_iter()
            .position_first(|nv| !(nv.as_dvec3().length() > 1e-30))
        {
            return Err(Error::ZeroNormal { vertex });
        }
        let unit = normals
            .par_iter()
            .map(|nv| (nv.as_dvec3() / nv.as_dvec3().length()).as_vec3())
            .collect();
        // The first bad triangle, as a serial scan would find it.
        let bad = triangles
            .par_iter()
            .enumerate()
            .find_map_first(|(triangle, t)| {
                if let Some(&index) = t.iter().find(|&&i| i as usize >= expected) {
                    return Some(Error::IndexOutOfRange {
                        triangle,
                        index,
                        vertex_count: expected,
                    });
                }
                let [a, b, c] = t.map(|i| positions[i as usize].as_dvec3());
                let (e1, e2) = (b - a, c - a);
                let area2 = e1.cross(e2).length();
                let scale = e1
                    .length_squared()
                    .max(e2.length_squared())
                    .max((c - b).length_squared());
                (!(area2 > 1e-7 * scale)).then_some(Error::ZeroAreaTriangle {
                    triangle,
                    vertices: *t,
                })
            });
        if let Some(e) = bad {
            return Err(e);
        }
        let mut mesh = DisplacedMesh {
            uid: next_uid(),
            positions,
            normals: unit,
            uvs,
            triangles,
            info: Vec::new(),
            twisted: Vec::new(),
            n,
            displacement,
            per_side: 1,
            patch_table: Vec::new(),
            per_triangle: StrengthReducedU32::new(1),
            edge_ends: Vec::new(),
            patch_bounds: Vec::new(),
            cached_levels: 0,
            hierarchy: true,
            cache: None,
            height_tiles: 0,
            cache_limit: DEFAULT_CACHE_BYTES,
            leaf_depth: 0,
            split_leaves: false,
        };
        mesh.edge_ends = (0..mesh.triangles.len() as u32)
            .into_par_iter()
            .map(|t| mesh.compute_edge_ends(t))
            .collect();
        mesh.info = per_triangle(mesh.triangles.len(), |t| mesh.triangle_info(t, None))?;
        mesh.twisted = mesh
            .info
            .iter()
            .map(|i| i.route == Route::TwistedWalls)
            .collect();
        mesh.hierarchy = hierarchy;
        let per_side = per_side.unwrap_or_else(|| patch::auto_per_side(n, mesh.triangles.len()));
        mesh.set_patches(per_side)?;
        Ok(mesh)
    }

    /// Cuts each base triangle into `per_side²` patches (Embree primitives with their own
    /// shells). The microtriangles do not change.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] if `per_side` is zero or does not divide `N`, or the patches
    /// would be more than 2³².
    pub fn with_patches(mut self, per_side: u32) -> Result<Self> {
        self.set_patches(per_side)?;
        Ok(self)
    }

    fn set_patches(&mut self, per_side: u32) -> Result<()> {
        if per_side == 0 || !self.n.is_multiple_of(per_side) {
            return Err(Error::InvalidArgument(format!(
                "{per_side} patches a side do not divide the grid resolution N = {}",
                self.n
            )));
        }
        let count = self.triangles.len() as u64 * (per_side as u64).pow(2);
        if count > u32::MAX as u64 {
            return Err(Error::InvalidArgument(format!(
                "{count} patches are more than 2^32"
            )));
        }
        self.per_side = per_side;
        self.patch_table = (0..per_side * per_side)
            .map(|i| Patch::from_id(i, per_side, self.n))
            .collect();
        self.per_triangle = StrengthReducedU32::new(per_side * per_side);
        self.uid = next_uid();
        let mut bounds = vec![[0.0f32; 2]; count as usize];
        let per = (per_side * per_side) as usize;
        bounds
            .par_chunks_mut(per)
            .enumerate()
            .for_each(|(prim, out)| self.compute_patch_bounds_of(prim as u32, out));
        self.patch_bounds = bounds;
        self.route_by_patches()?;
        self.make_cache();
        Ok(())
    }

    /// Caches the heights of the regions walks step through in at most `limit` bytes (0: no
    /// cache); the default is [`DEFAULT_CACHE_BYTES`]. The cache holds exactly the heights a
    /// walk computes, so the hits do not change; only what they cost. Replaces the current
    /// cache with an empty one.
    pub fn with_cache_bytes(mut self, limit: usize) -> Self {
        self.cache_limit = limit;
        self.make_cache();
        self
    }

    /// Bytes the mesh holds: its base mesh, what it keeps per triangle and per patch, and its
    /// cache as it is now ([`Self::cache_stats`]); Embree's BVH over the patches is Embree's
    /// (about 100 bytes a patch, see [`patch::PRIMITIVE_BUDGET`]).
    pub fn bytes(&self) -> u64 {
        fn of<T>(v: &[T]) -> u64 {
            std::mem::size_of_val(v) as u64
        }
        std::mem::size_of::<Self>() as u64
            + of(&self.positions)
            + of(&self.normals)
            + self.uvs.as_deref().map_or(0, of)
            + of(&self.triangles)
            + of(&self.info)
            + of(&self.twisted)
            + of(&self.patch_table)
            + of(&self.edge_ends)
            + of(&self.patch_bounds)
            + self.cache_stats().bytes
    }

    /// The height cache's footprint, hits and misses (all zero without a cache).
    pub fn cache_stats(&self) -> CacheStats {
        self.cache
            .as_ref()
            .map_or_else(CacheStats::default, |c| c.stats())
    }

    /// Forgets the height cache's hit and miss counts (its contents stay).
    pub fn reset_cache_counts(&self) {
        if let Some(c) = &self.cache {
            c.reset_counts();
        }
    }

    /// A new, empty cache for the current patches and hierarchy: the heights of the walked
    /// regions (where they are at most [`MAX_TILE_CELLS`] cells a side) and the bounds blocks
    /// of patches that split.
    fn make_cache(&mut self) {
        let m = (self.n / self.per_side) as i32;
        (self.leaf_depth, self.cached_levels) = if self.hierarchy {
            let levels = patch::split_levels(m);
            (levels, levels.min(patch::CACHED_LEVELS))
        } else {
            (0, 0)
        };
        let leaf = m >> self.leaf_depth;
        let patches = self.patch_count() as u64;
        // Regions traced two levels down (patches, or the hierarchy's leaves) keep one split
        // block each.
        let split = rows::culls_grandchildren(leaf);
        self.split_leaves = split && self.leaf_depth > 0;
        self.height_tiles = patches * 4u64.pow(self.leaf_depth);
        let bounds_blocks = if self.cached_levels > 0 { patches } else { 0 };
        // Blocks of a leaf's heights, else (leaves too large to cache) of bounds only.
        let values = if split {
            rows::split_block_words(leaf)
        } else if leaf <= MAX_TILE_CELLS {
            // Patches traced child by child keep their children's boxes too.
            let boxes = if self.leaf_depth == 0 && rows::culls_children(m) {
                rows::BOX_WORDS
            } else {
                0
            };
            ((leaf + 1) * (leaf + 2) / 2) as usize + boxes
        } else if bounds_blocks > 0 {
            self.bounds_block_words()
        } else {
            self.cache = None;
            return;
        };
        let tiles = self.height_tiles + bounds_blocks;
        self.cache = TileCache::new(self.cache_limit, tiles, values);
    }

    /// The cache's tile of `region`, at `depth` below patch `top`, number `index` of its level,
    /// if the walk steps through it (it does not split) and it is cached: the walked regions
    /// of a patch are all at one depth, or the patch itself, so tile `top · 4^depth + index`
    /// names one region.
    #[inline]
    pub fn tile(&self, top: u32, depth: u32, index: usize, region: &Patch) -> Option<u64> {
        self.cache.as_ref()?;
        if region.m > MAX_TILE_CELLS
            || (depth != 0 && (depth != self.leaf_depth || self.split_leaves))
        {
            return None;
        }
        Some(self.leaf_number(top, index))
    }

    /// The tile of patch `id`'s split block, if it is traced two levels down by
    /// `rows::trace_split`: where it [`rows::culls_grandchildren`] and there is a cache to keep
    /// the block.
    #[inline]
    pub(crate) fn split_tile(&self, id: u32) -> Option<u64> {
        self.cache.as_ref()?;
        let m = (self.n / self.per_side) as i32;
        (self.leaf_depth == 0 && rows::culls_grandchildren(m)).then_some(id as u64)
    }

    /// The tile of the split block of leaf `index` of patch `top`'s hierarchy, if the walk's
    /// leaves are traced two levels down by `rows::trace_split_region` (where they
    /// [`rows::culls_grandchildren`] and a cache keeps them).
    #[inline]
    pub(crate) fn leaf_split_tile(&self, top: u32, index: usize) -> Option<u64> {
        self.cache.as_ref()?;
        self.split_leaves.then(|| self.leaf_number(top, index))
    }

    /// Leaf `index` of patch `top`'s hierarchy (the patch itself where it does not split)
    /// numbered across the mesh's patches.
    #[inline]
    fn leaf_number(&self, top: u32, index: usize) -> u64 {
        top as u64 * (1 << (2 * self.leaf_depth)) + index as u64
    }

    /// The clamped heights of `region`'s grid vertices (of the triangle with corners `c`), by
    /// [`Patch::vertex_number`], into `out` (of [`Patch::vertex_count`] values): from tile
    /// `tile` of the cache (see [`Self::tile`]), or computed and cached. Nothing is written
    /// when another thread is filling the tile or the cache declines it ([`Lookup::Busy`], [`Lookup::Declined`]). Bit-identical to
    /// [`displaced`](Self::displaced)'s heights.
    pub(crate) fn tile_heights(
        &self,
        c: &BaseCorners,
        region: &Patch,
        tile: u64,
        out: &mut [f32],
    ) -> Lookup {
        debug_assert_eq!(out.len(), region.vertex_count());
        let Some(cache) = &self.cache else {
            self.region_heights(c, region, out);
            return Lookup::Filled;
        };
        cache.get_or_fill(tile, out, |out| self.region_heights(c, region, out))
    }

    /// Whether the cache can keep tile `tile` (there is a cache, and a tile).
    #[inline]
    pub(crate) fn caches_tile(&self, tile: Option<u64>) -> bool {
        tile.is_some() && self.cache.is_some()
    }

    /// [`Self::tile_heights`] where `tile` is `Some`, computed where it is not or another
    /// thread is filling it: how many heights were computed (0 when the cache had them).
    pub(crate) fn heights_into(
        &self,
        c: &BaseCorners,
        region: &Patch,
        tile: Option<u64>,
        out: &mut [f32],
    ) -> u64 {
        let fill = |out: &mut [f32]| self.region_heights(c, region, out);
        let computed = match tile {
            Some(tile) => self.cached_or(tile, out, fill),
            None => {
                fill(out);
                true
            }
        };
        computed as u64 * out.len() as u64
    }

    /// Starts bringing the tag of tile `tile` into the processor's caches, for a lookup soon
    /// ([`TileCache::prefetch_tag`]).
    #[inline]
    pub(crate) fn prefetch_tag(&self, tile: u64) {
        if let Some(c) = &self.cache {
            c.prefetch_tag(tile);
        }
    }

    /// Tile `tile` (of `len` values) in the cache, to be read in place, if it holds it
    /// ([`TileCache::find`]).
    #[inline]
    pub(crate) fn cached_tile(&self, tile: u64, len: usize) -> Option<Found<'_>> {
        self.cache.as_ref()?.find(tile, len)
    }

    /// Tile `tile`'s values from the cache into `out`, else computed by `fill` (and cached,
    /// unless there is no cache or another thread is filling the tile): whether `fill` ran.
    pub(crate) fn cached_or(
        &self,
        tile: u64,
        out: &mut [f32],
        mut fill: impl FnMut(&mut [f32]),
    ) -> bool {
        match self
            .cache
            .as_ref()
            .map(|c| c.get_or_fill(tile, out, &mut fill))
        {
            Some(Lookup::Hit) => false,
            Some(Lookup::Filled) => true,
            Some(Lookup::Busy | Lookup::Declined) | None => {
                fill(out);
                true
            }
        }
    }

    /// The clamped heights of `region`'s grid vertices, computed [`LANES`] at a time: their
    /// base points interpolated side by side ([`BaseCorners::points`]), then evaluated by the
    /// displacement (which may evaluate them side by side too, [`Displacement::heights_lanes`]).
    pub(crate) fn region_heights(&self, c: &BaseCorners, region: &Patch, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if region.m <= MAX_TILE_CELLS && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2, the only feature `region_heights_avx2`
            // enables.
            return unsafe { self.region_heights_avx2(c, region, out) };
        }
        self.region_heights_portable(c, region, out)
    }

    /// [`Self::region_heights`] in any vectors (the portable path).
    pub(crate) fn region_heights_portable(&self, c: &BaseCorners, region: &Patch, out: &mut [f32]) {
        let count = region.vertex_count();
        let table = VERTEX_AT.get(region.m as usize);
        let mut start = 0;
        while start < count {
            // The next vertices in `Patch::for_each_vertex`'s order (lanes past the last vertex
            // get grid points outside the region, computed and not used).
            let v: [GridVertex; LANES] = std::array::from_fn(|l| {
                let (a, b) = match table {
                    Some([rows, columns]) => (rows[start + l] as i32, columns[start + l] as i32),
                    None => vertex_at(region.m, start + l),
                };
                region.local(a, b)
            });
            let g = [0, 1, 2].map(|k| v.map(|v| v[k]));
            let (position, uv, bary) = c.points(&g);
            let at = PointLanes {
                prim: c.prim,
                bary,
                position,
                uv,
            };
            let len = LANES.min(count - start);
            self.lane_heights(c, at, &g, &mut out[start..start + len]);
            start += len;
        }
        self.clamp(c.prim, &mut out[..count]);
    }

    /// [`Self::region_heights`] of a region of at most [`MAX_TILE_CELLS`] cells a side, its
    /// base points interpolated in AVX2 registers: the same operations in the same order,
    /// lane by lane, as [`BaseCorners::points`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn region_heights_avx2(&self, c: &BaseCorners, region: &Patch, out: &mut [f32]) {
        use std::arch::x86_64::*;
        debug_assert!(region.m <= MAX_TILE_CELLS);
        let count = region.vertex_count();
        let [rows, columns] = &VERTEX_AT[region.m as usize];
        let origin = region.local(0, 0).map(|x| _mm256_set1_epi32(x));
        let s = _mm256_set1_epi32(if region.upper { -1 } else { 1 });
        let nf = _mm256_set1_ps(c.n as f32);
        let corner = |k: usize, f: fn(&(Vec3, Vec3, Vec2)) -> f32| _mm256_set1_ps(f(&c.c[k]));
        let zero = _mm256_setzero_ps();
        let mut start = 0;
        while start < count {
            let load = |t: &[u8; VERTEX_RUNS + LANES]| {
                let run = &t[start..start + 2 * LANES];
                // SAFETY: `run` is 16 readable bytes; the load has no alignment requirement.
                _mm256_cvtepu8_epi32(unsafe { _mm_loadu_si128(run.as_ptr().cast()) })
            };
            let (a, b) = (load(rows), load(columns));
            let g = [
                _mm256_add_epi32(origin[0], _mm256_mullo_epi32(s, a)),
                _mm256_add_epi32(origin[1], _mm256_mullo_epi32(s, b)),
                _mm256_sub_epi32(origin[2], _mm256_mullo_epi32(s, _mm256_add_epi32(a, b))),
            ];
            let w = g.map(|g| _mm256_div_ps(_mm256_cvtepi32_ps(g), nf));
            let blend = |f: fn(&(Vec3, Vec3, Vec2)) -> f32| {
                let terms = [0, 1, 2].map(|k| _mm256_mul_ps(corner(k, f), w[k]));
                _mm256_add_ps(_mm256_add_ps(terms[0], terms[1]), terms[2])
            };
            let position = [blend(|c| c.0.x), blend(|c| c.0.y), blend(|c| c.0.z)];
            let uv = [blend(|c| c.2.x), blend(|c| c.2.y)];
            let mut zeros = _mm256_setzero_ps();
            for v in position.iter().chain(&uv) {
                zeros = _mm256_or_ps(zeros, _mm256_cmp_ps::<_CMP_EQ_OQ>(*v, zero));
            }
            let mut edge = _mm256_setzero_si256();
            for g in &g {
                edge = _mm256_or_si256(edge, _mm256_cmpeq_epi32(*g, _mm256_setzero_si256()));
            }
            let own = _mm256_movemask_ps(_mm256_and_ps(zeros, _mm256_castsi256_ps(edge))) as u32;
            let lanes = |v: __m256| {
                let mut x = [0.0f32; LANES];
                // SAFETY: `x` has room for the eight values; the store needs no alignment.
                unsafe { _mm256_storeu_ps(x.as_mut_ptr(), v) };
                x
            };
            let at = PointLanes {
                prim: c.prim,
                bary: w.map(lanes),
                position: position.map(lanes),
                uv: uv.map(lanes),
            };
            let len = LANES.min(count - start);
            let out = &mut out[start..start + len];
            if own & ((1 << len) - 1) == 0 {
                self.displacement.heights_lanes(&at, out);
            } else {
                let g = g.map(|g| {
                    let mut x = [0i32; LANES];
                    // SAFETY: `x` has room for the eight values; the store needs no alignment.
                    unsafe { _mm256_storeu_si256(x.as_mut_ptr().cast(), g) };
                    x
                });
                self.lane_heights(c, at, &g, out);
            }
            start += len;
        }
        self.clamp(c.prim, &mut out[..count]);
    }

    /// The unclamped heights of the first `out.len()` points of `at`, grid vertices `g` (by
    /// coordinate and lane), interpolated side by side, into `out`: the points on the
    /// triangle's edges with a zero coordinate first taken from [`BaseCorners::interpolate`],
    /// which has formulas of its own there whose zeros may have the other sign (which a
    /// displacement could tell apart).
    #[inline(always)]
    fn lane_heights(
        &self,
        c: &BaseCorners,
        mut at: PointLanes,
        g: &[[i32; LANES]; 3],
        out: &mut [f32],
    ) {
        let vertices: [GridVertex; LANES] = std::array::from_fn(|l| [g[0][l], g[1][l], g[2][l]]);
        for (l, v) in vertices.iter().enumerate().take(out.len()) {
            let zero =
                (0..3).any(|k| at.position[k][l] == 0.0) || (0..2).any(|k| at.uv[k][l] == 0.0);
            if v.contains(&0) && zero {
                let (p, _, t) = c.interpolate(v);
                for k in 0..3 {
                    at.position[k][l] = p[k];
                }
                (at.uv[0][l], at.uv[1][l]) = (t.x, t.y);
            }
        }
        self.displacement.heights_lanes(&at, out);
    }

    /// Clamps heights of triangle `prim` into its bounds, as [`Self::height`] does.
    #[inline(always)]
    fn clamp(&self, prim: u32, heights: &mut [f32]) {
        let bounds = self.info[prim as usize].bounds;
        for h in heights {
            *h = clamp_height(*h, bounds);
        }
    }

    /// The height at grid vertex `g` of triangle `prim`, whose base point and uv are `base`
    /// and `uv`, clamped into the triangle's bounds.
    #[inline]
    fn height(&self, prim: u32, g: &GridVertex, base: Vec3, uv: Vec2) -> f32 {
        let nf = self.n as f32;
        let at = BasePoint {
            prim,
            bary: g.map(|x| x as f32 / nf),
            position: base,
            uv,
        };
        clamp_height(
            self.displacement.height(&at),
            self.info[prim as usize].bounds,
        )
    }

    /// The paper's walk: every patch walked whole, with no hierarchy inside (for measuring
    /// what the hierarchy gains). The microtriangles do not change.
    pub fn without_hierarchy(mut self) -> Self {
        self.hierarchy = false;
        self.make_cache();
        self
    }

    /// Whether a walk descends into `region`'s children (see [`Patch::children`]) rather than
    /// walking it whole: it is more than [`patch::LEAF_CELLS`] cells a side (and even).
    #[inline]
    pub fn splits(&self, region: &Patch) -> bool {
        self.splits_cells(region.m)
    }

    /// [`Self::splits`] of a region of `m` cells a side.
    #[inline]
    pub(crate) fn splits_cells(&self, m: i32) -> bool {
        self.hierarchy && m > patch::LEAF_CELLS && m % 2 == 0
    }

    /// The entry in patch `top`'s bounds block of child `c` of the region at `depth` below
    /// the patch, number `index` of its level (see [`patch::cache_slot`]); `None` below the
    /// cached levels. Every patch's block is laid out alike, so the patch does not matter.
    #[inline]
    pub(crate) fn cache_slot(
        &self,
        _top: u32,
        depth: u32,
        index: usize,
        c: usize,
    ) -> Option<usize> {
        patch::cache_slot(self.cached_levels, depth, index, c)
    }

    /// The bounds of the four children of the region at `depth` below patch `top`, number
    /// `index` of its level, from the patch's bounds block in the cache (one lookup: their
    /// entries are side by side), or the whole block computed now and cached (the first walk
    /// descending into the patch pays for its cached levels at once). `None` below the cached
    /// levels, without a cache, or while another thread is filling the block: then
    /// [`Self::bounds_within`] computes the same values.
    #[inline]
    pub(crate) fn cached_child_bounds(
        &self,
        top: u32,
        depth: u32,
        index: usize,
    ) -> Option<[[f32; 2]; 4]> {
        let mut b = [0f32; 8];
        self.cached_siblings(top, depth, index, &mut b)?;
        Some([0, 1, 2, 3].map(|c| [b[2 * c], b[2 * c + 1]]))
    }

    /// Patch `top`'s bounds block, to be read in place ([`Found::intact`] after), where the
    /// walk orders the hierarchy by hulls ([`Self::leaf_split_tile`]) and the block keeps the
    /// slabs ([`HullFrame::slabs`]) of its sub-triangles: looked up, or filled now. `None`
    /// otherwise, without a cache, or where the cache does not hold the block (another thread
    /// is filling it, or it has no room for it).
    #[inline]
    pub(crate) fn hull_block(&self, top: u32) -> Option<Found<'_>> {
        if !self.split_leaves || self.cached_levels == 0 {
            return None;
        }
        let cache = self.cache.as_ref()?;
        let (tile, len) = (self.bounds_tile(top), self.bounds_block_words());
        cache
            .find(tile, len)
            .or_else(|| self.fill_hull_block(cache, top))
    }

    /// [`Self::hull_block`] where the cache does not hold it: filled, then looked up again.
    #[cold]
    #[inline(never)]
    fn fill_hull_block<'a>(&'a self, cache: &'a TileCache, top: u32) -> Option<Found<'a>> {
        let mut block = [0f32; MAX_BOUNDS_BLOCK];
        let words = self.fill_block(cache, top, &mut block)?;
        cache.find(self.bounds_tile(top), words.len())
    }

    /// Where in a bounds block the entries of the children of the region at `depth`, number
    /// `index` of its level, begin: their bounds (a pair of floats each), then, in a
    /// [`Self::hull_block`], their slabs. `None` below the cached levels.
    #[inline]
    pub(crate) fn siblings_at(&self, depth: u32, index: usize) -> Option<usize> {
        Some(self.sibling_words() * (self.cache_slot(0, depth, index, 0)? / 4))
    }

    /// The first `out.len()` words of the entries in patch `top`'s bounds block of the
    /// children of the region at `depth`, number `index` of its level (their bounds, then
    /// their slabs where the block keeps them), read or filled as
    /// [`Self::cached_child_bounds`] says.
    #[inline]
    fn cached_siblings(&self, top: u32, depth: u32, index: usize, out: &mut [f32]) -> Option<()> {
        let first = self.siblings_at(depth, index)?;
        let cache = self.cache.as_ref()?;
        let tile = self.bounds_tile(top);
        let len = self.bounds_block_words();
        if depth == 0 {
            // The deeper levels' entries are read next: all the block's lines at once.
            cache.prefetch_block(tile, len);
        }
        if !cache.get_words(tile, len, first, out) {
            self.fill_bounds_block(cache, top, first, out)?;
        }
        Some(())
    }

    /// [`Self::cached_siblings`] where the cache does not hold patch `top`'s bounds block:
    /// the block computed and cached, its words from `first` on written to `out` (`None`
    /// while another thread fills it). Out of line: the common path stays short.
    #[cold]
    #[inline(never)]
    fn fill_bounds_block(
        &self,
        cache: &TileCache,
        top: u32,
        first: usize,
        out: &mut [f32],
    ) -> Option<()> {
        let mut block = [0f32; MAX_BOUNDS_BLOCK];
        let words = self.fill_block(cache, top, &mut block)?;
        out.copy_from_slice(&words[first..first + out.len()]);
        Some(())
    }

    /// Patch `top`'s bounds block, found in the cache or computed (and cached where there is
    /// room) in `block`: its words, `None` while another thread fills it.
    fn fill_block<'b>(
        &self,
        cache: &TileCache,
        top: u32,
        block: &'b mut [f32; MAX_BOUNDS_BLOCK],
    ) -> Option<&'b [f32]> {
        let words = &mut block[..self.bounds_block_words()];
        match cache.get_or_fill(self.bounds_tile(top), words, |words| {
            self.sub_bounds_block(top, words)
        }) {
            Lookup::Hit | Lookup::Filled => Some(words),
            Lookup::Busy | Lookup::Declined => None,
        }
    }

    /// The tile of patch `top`'s bounds block.
    #[inline]
    pub(crate) fn bounds_tile(&self, top: u32) -> u64 {
        self.height_tiles + top as u64
    }

    /// Words of a patch's bounds block: for each group of four siblings of the cached levels
    /// (by [`patch::cache_slot`]), their [`Self::sibling_words`].
    #[inline]
    fn bounds_block_words(&self) -> usize {
        self.sibling_words() * patch::cached_per_patch(self.cached_levels) / 4
    }

    /// Words of four siblings' entries in a bounds block: a pair of floats each (their bounds),
    /// then, where the walk orders the hierarchy by hulls, their slabs.
    #[inline]
    fn sibling_words(&self) -> usize {
        8 + if self.split_leaves { 4 * SLAB_WORDS } else { 0 }
    }

    /// Patch `top`'s bounds block: the bounds of its sub-triangles of the cached levels (lower
    /// then upper, by [`patch::cache_slot`]), each within its parent's, as
    /// [`Self::bounds_within`] computes them one by one.
    fn sub_bounds_block(&self, top: u32, out: &mut [f32]) {
        fn visit<D: Displacement>(
            mesh: &DisplacedMesh<D>,
            c: &BaseCorners,
            frame: Option<&HullFrame>,
            region: &Patch,
            bounds: [f32; 2],
            (depth, index): (u32, usize),
            out: &mut [f32],
        ) {
            if patch::cache_slot(mesh.cached_levels, depth, index, 0).is_none() {
                return;
            }
            let children = mesh.children_bounds(c, region, bounds);
            for (k, child) in region.children().iter().enumerate() {
                let Some(slot) = patch::cache_slot(mesh.cached_levels, depth, index, k) else {
                    return;
                };
                let b = children[k];
                let at = mesh.sibling_words() * (slot / 4);
                out[at + 2 * k..at + 2 * k + 2].copy_from_slice(&b);
                if let Some(frame) = frame {
                    let slabs = at + 8 + SLAB_WORDS * k;
                    out[slabs..slabs + SLAB_WORDS].copy_from_slice(&frame.slabs(&child.corners, b));
                }
                visit(mesh, c, frame, child, b, (depth + 1, 4 * index + k), out);
            }
        }
        let patch = self.patch(top);
        let c = self.base_corners(patch.prim);
        let frame = self
            .split_leaves
            .then(|| HullFrame::new(&c.corner_lines(), self.n));
        visit(
            self,
            &c,
            frame.as_ref(),
            &patch,
            self.patch_bounds(top),
            (0, 0),
            out,
        );
    }

    /// The bounds of `region`'s four children (in [`Patch::children`]'s order; `region` of the
    /// triangle with corners `c`), each clamped into `within`, bounds known to contain the
    /// region's heights: the displacement's over the region's grid of two cells a side
    /// ([`Displacement::grid_bounds`], whose cells are the children) where it has them, else
    /// each child's [`Self::bounds_within`]. What the walk's hierarchy below a patch uses; for
    /// the cached levels, what [`Self::cached_child_bounds`] gives where the cache holds them.
    pub(crate) fn children_bounds(
        &self,
        c: &BaseCorners,
        region: &Patch,
        within: [f32; 2],
    ) -> [[f32; 2]; 4] {
        self.children_grid_bounds(c, region, within)
            .unwrap_or_else(|| {
                region
                    .children()
                    .map(|child| self.bounds_within(c, &child, within))
            })
    }

    /// [`Self::children_bounds`] where the displacement has grid bounds over the region; else
    /// `None`, and each child's are its [`Self::bounds_within`], which a walk computes for the
    /// children it needs.
    pub(crate) fn children_grid_bounds(
        &self,
        c: &BaseCorners,
        region: &Patch,
        within: [f32; 2],
    ) -> Option<[[f32; 2]; 4]> {
        let mut cells = [[0.0f32; 2]; 4];
        let sub = c.sub_triangle(&region.corners);
        if !self.displacement.grid_bounds(&sub, 2, &mut cells) {
            return None;
        }
        Some(CHILD_CELL.map(|i| clamp_bounds(cells[i], within)))
    }

    /// The displacement's bounds over `region` (of the triangle with corners `c`) clamped into
    /// `within`, bounds known to contain its heights (those of the region it was split from);
    /// `within` itself if the displacement's are not a range.
    pub(crate) fn bounds_within(
        &self,
        c: &BaseCorners,
        region: &Patch,
        within: [f32; 2],
    ) -> [f32; 2] {
        self.corner_bounds(c, &region.corners, within)
    }

    /// The displacement's bounds over the sub-triangle of the grid with corners `corners` (grid
    /// vertices inside the triangle whose corners are `c`), clamped into `within`, bounds known
    /// to contain its heights; `within` itself if the displacement's are not a range.
    pub(crate) fn corner_bounds(
        &self,
        c: &BaseCorners,
        corners: &[GridVertex; 3],
        within: [f32; 2],
    ) -> [f32; 2] {
        clamp_bounds(self.displacement.bounds(&c.sub_triangle(corners)), within)
    }

    /// The bounds of triangle `prim`'s patches, by patch index, clamped into its triangle's:
    /// all at once where the displacement can ([`Displacement::grid_bounds`]), else one by one.
    fn compute_patch_bounds_of(&self, prim: u32, out: &mut [[f32; 2]]) {
        let triangle = self.info[prim as usize].bounds;
        if self.per_side == 1 {
            out[0] = triangle;
            return;
        }
        if self
            .displacement
            .grid_bounds(&self.base_triangle(prim), self.per_side, out)
        {
            for b in out.iter_mut() {
                *b = clamp_bounds(*b, triangle);
            }
            return;
        }
        let first = prim * out.len() as u32;
        for (id, b) in (first..).zip(out.iter_mut()) {
            *b = self.compute_patch_bounds(id);
        }
    }

    fn compute_patch_bounds(&self, id: u32) -> [f32; 2] {
        let patch = self.patch(id);
        let triangle = self.info[patch.prim as usize].bounds;
        if self.per_side == 1 {
            return triangle;
        }
        self.bounds_within(&self.base_corners(patch.prim), &patch, triangle)
    }

    /// Patches per side `P`.
    pub fn patches_per_side(&self) -> u32 {
        self.per_side
    }

    /// Patches in all: `P²` per base triangle; the Embree primitive count.
    pub fn patch_count(&self) -> u32 {
        self.patch_bounds.len() as u32
    }

    /// Patch `id` (`prim * P² + index`).
    #[inline]
    pub fn patch(&self, id: u32) -> Patch {
        let (prim, index) = StrengthReducedU32::div_rem(id, self.per_triangle);
        self.patch_table[index as usize].of(prim)
    }

    /// The displacement's bounds over patch `id`, clamped into its triangle's.
    #[inline]
    pub fn patch_bounds(&self, id: u32) -> [f32; 2] {
        self.patch_bounds[id as usize]
    }

    /// The shell of patch `id`: its corners' base points and blended normals, its padded height
    /// range, and its triangle's orientation.
    pub fn patch_shell(&self, id: u32) -> Shell {
        let patch = self.patch(id);
        self.patch_shell_of(id, &patch, &self.base_corners(patch.prim))
    }

    /// [`Self::patch_shell`] of patch `id`, which is `patch`, of the triangle with corners `c`.
    pub(crate) fn patch_shell_of(&self, id: u32, patch: &Patch, c: &BaseCorners) -> Shell {
        self.region_shell(c, patch, self.patch_bounds(id))
    }

    /// The shell of `region` (a patch or a sub-triangle of one, of a triangle whose walls are
    /// planar and whose corners are `c`) for height bounds `bounds` over it.
    pub(crate) fn region_shell(&self, c: &BaseCorners, region: &Patch, bounds: [f32; 2]) -> Shell {
        let info = &self.info[region.prim as usize];
        let lines = region.corners.map(|g| c.interpolate(&g));
        let (p, n) = (lines.map(|l| l.0.as_dvec3()), lines.map(|l| l.1.as_dvec3()));
        let diameter = (p[1] - p[0])
            .length()
            .max((p[2] - p[1]).length())
            .max((p[0] - p[2]).length());
        let [lo, hi] = patch::padded(bounds, diameter, info.rounding as f64);
        Shell {
            p,
            n,
            lo: lo as f64,
            hi: hi as f64,
            sigma: info.sigma as f64,
            slack: info.slack as f64,
        }
    }

    /// The axis-aligned box of patch `id`'s shell (which contains its microtriangles); for the
    /// general route, of its corner lines over its bounds.
    pub fn patch_box(&self, id: u32) -> (Vec3, Vec3) {
        let patch = self.patch(id);
        if !self.info[patch.prim as usize].route.walks() {
            return crate::descent::patch_box(self, id);
        }
        let s = self.patch_shell_of(id, &patch, &self.base_corners(patch.prim));
        // The box of the corners' lines over the shell's range, rounded outwards (as
        // `patch::outward_box`, written out: Embree asks for every patch's box as it builds).
        let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for h in [s.lo, s.hi] {
            for (p, n) in s.p.iter().zip(&s.n) {
                let q = *p + h * *n;
                lo = lo.min(q);
                hi = hi.max(q);
            }
        }
        let down = |v: DVec3| v.to_array().map(round_down);
        let up = |v: DVec3| v.to_array().map(round_up);
        let (lo, hi) = (Vec3::from(down(lo)), Vec3::from(up(hi)));
        // As far out as the crossings still count (rounding can put microtriangles there).
        let reach = DVec3::splat(s.slack);
        (
            Vec3::from(down(lo.as_dvec3() - reach)),
            Vec3::from(up(hi.as_dvec3() + reach)),
        )
    }

    /// Decides each triangle's route again now that its patches' bounds are known: the heights
    /// at the two ends of a cell edge lie in one patch's bounds, which bound how far its walls
    /// twist more tightly than the triangle's. Only the triangles whose walls twist too much over
    /// the shell's range ([`Self::twisted`]) can change: the patches' ranges lie within it, and
    /// nothing decided before the twist depends on them.
    fn route_by_patches(&mut self) -> Result<()> {
        let per = (self.per_side * self.per_side) as usize;
        self.info = per_triangle(self.triangles.len(), |t| {
            if !self.twisted[t] {
                return Ok(self.info[t]);
            }
            let widest = self.patch_bounds[t * per..(t + 1) * per]
                .iter()
                .map(|b| b[1] as f64 - b[0] as f64)
                .fold(0.0, f64::max);
            self.triangle_info_within(t, Some(widest), Some(self.info[t].bounds))
        })?;
        Ok(())
    }

    /// Bounds, shell range, orientation and route of triangle `t`: the walk where the shell
    /// does not fold (the Jacobian of `(w, s) -> P(w) + s n(w)` keeps one sign over the
    /// triangle and the shell's height range), its walls are planar up to rounding, and
    /// rounding is a small part of a cell; else the general route. `widest`: the largest range
    /// of heights over one of its patches, when they are known (else the shell's range is
    /// taken).
    fn triangle_info(&self, t: usize, widest: Option<f64>) -> Result<TriangleInfo> {
        self.triangle_info_within(t, widest, None)
    }

    /// [`Self::triangle_info`], with the triangle's bounds if they are known already.
    fn triangle_info_within(
        &self,
        t: usize,
        widest: Option<f64>,
        known: Option<[f32; 2]>,
    ) -> Result<TriangleInfo> {
        let tri = self.base_triangle(t as u32);
        let bounds = known.unwrap_or_else(|| self.displacement.bounds(&tri));
        let [lo, hi] = bounds;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(Error::InvalidBounds {
                triangle: t,
                min: lo,
                max: hi,
            });
        }
        let [p0, p1, p2] = tri.positions.map(|p| p.as_dvec3());
        let ng = (p1 - p0).cross(p2 - p0);
        let idx = self.triangles[t];
        let nv = idx.map(|i| self.normals[i as usize].as_dvec3());
        let dots = nv.map(|n| n.dot(ng.normalize()));
        let diameter = (p1 - p0)
            .length()
            .max((p2 - p1).length())
            .max((p0 - p2).length());
        // Displaced points are computed in single precision: each can be off by a few units in
        // the last place of the largest coordinate, far from the origin a sizeable part of a cell.
        let scale = [p0, p1, p2]
            .iter()
            .map(|p| p.abs().max_element())
            .fold(0.0, f64::max)
            + (lo.abs().max(hi.abs()) as f64);
        let rounding = 4.0 * 2f64.powi(-24) * scale;
        let shell = patch::padded(bounds, diameter, rounding);
        let shortest = (p1 - p0)
            .length()
            .min((p2 - p1).length())
            .min((p0 - p2).length());
        let cell = shortest / self.n as f64;
        let general = |route| TriangleInfo {
            bounds,
            shell,
            sigma: 1.0,
            rounding: rounding as f32,
            slack: 0.0,
            route,
        };
        let sigma = if dots.iter().all(|&d| d > 0.0) {
            1.0
        } else if dots.iter().all(|&d| d < 0.0) {
            -1.0
        } else {
            return Ok(general(Route::NormalsAcrossFace));
        };
        // det J(w, s) = n(w) . ((E1 + s N1) x (E2 + s N2)): linear in w, quadratic in s. It keeps
        // the sign of sigma over the triangle iff it does at each vertex normal, for all s.
        let (e1, e2) = (p1 - p0, p2 - p0);
        let (m1, m2) = (nv[1] - nv[0], nv[2] - nv[0]);
        let (c0, c1, c2) = (e1.cross(e2), e1.cross(m2) + m1.cross(e2), m1.cross(m2));
        let (s0, s1) = (shell[0] as f64, shell[1] as f64);
        for n in &nv {
            let q = |s: f64| sigma * n.dot(c0 + s * c1 + s * s * c2);
            let (a, b) = (n.dot(c2) * sigma, n.dot(c1) * sigma);
            let mut worst = q(s0).min(q(s1));
            if a > 0.0 {
                let vertex_s = -b / (2.0 * a);
                if vertex_s > s0 && vertex_s < s1 {
                    worst = worst.min(q(vertex_s));
                }
            }
            if !(worst > 1e-6 * c0.length() * n.length()) {
                return Ok(TriangleInfo {
                    sigma: sigma as f32,
                    ..general(Route::ColumnsCross)
                });
            }
        }
        // A microtriangle edge between grid vertices a, b one cell apart is the chord
        // (1-u)(p_a + h_a n_a) + u (p_b + h_b n_b); the wall through them is p(u) + s n(u). They
        // differ by u(1-u)(h_a - h_b)(n_a - n_b), at most (max - min)|Δn|/4 with Δn = (n_j - n_i)/N
        // along edge direction (i, j); only its part across the wall matters. Both ends of a
        // cell edge are vertices of one cell, which lies in one patch: `max - min` is at most
        // the widest range of the patches' (clamped) bounds.
        let mut twist = 0.0f64;
        for (i, j) in [(0, 1), (1, 2), (2, 0)] {
            let e = [p0, p1, p2][j] - [p0, p1, p2][i];
            let dn = nv[j] - nv[i];
            for n in &nv {
                let across = e.cross(*n).normalize_or_zero();
                twist = twist.max(dn.dot(across).abs());
            }
        }
        // How far a microtriangle can poke out of its cell's column. Up to rounding, ties and
        // slack cover it; past that, the walk's side tests cannot follow a ray along a wall.
        let range = widest.unwrap_or((shell[1] - shell[0]) as f64);
        let deviation = range * twist / (4.0 * self.n as f64);
        if deviation > TWIST_THRESHOLD * rounding {
            return Ok(TriangleInfo {
                sigma: sigma as f32,
                ..general(Route::TwistedWalls)
            });
        }
        // Rounding spanning a good part of a cell: the side tests cannot follow the ray.
        if rounding > 0.1 * cell {
            return Ok(TriangleInfo {
                sigma: sigma as f32,
                ..general(Route::Rounding)
            });
        }
        let angle = |a: DVec3, b: DVec3| a.angle_between(b);
        let smallest = angle(p1 - p0, p2 - p0)
            .min(angle(p2 - p1, p0 - p1))
            .min(angle(p0 - p2, p1 - p2));
        let slack = (3.0 * rounding / (0.5 * smallest).sin()) as f32;
        Ok(TriangleInfo {
            bounds,
            shell,
            sigma: sigma as f32,
            rounding: rounding as f32,
            slack,
            route: Route::Walk,
        })
    }

    /// How many base triangles take each route (see [`Route`]).
    pub fn stats(&self) -> MeshStats {
        let mut s = MeshStats {
            triangles: self.info.len() as u64,
            ..Default::default()
        };
        for info in &self.info {
            match info.route {
                Route::Walk => s.walk += 1,
                Route::NormalsAcrossFace => s.normals_across_face += 1,
                Route::ColumnsCross => s.columns_cross += 1,
                Route::TwistedWalls => s.twisted_walls += 1,
                Route::Rounding => s.rounding += 1,
            }
        }
        s.general = s.triangles - s.walk;
        s
    }

    /// Whether the walk traces patch `id` (else the general route does).
    #[inline]
    pub fn walks(&self, id: u32) -> bool {
        self.walks_triangle(self.patch(id).prim)
    }

    /// Whether the walk traces base triangle `prim`'s patches (else the general route does).
    #[inline]
    pub(crate) fn walks_triangle(&self, prim: u32) -> bool {
        self.info[prim as usize].route.walks()
    }

    /// A number that tells this mesh from every other of this process (and from itself before
    /// a change): what per-thread state kept across calls ([`crate::walk::HullMemo`]) is
    /// keyed by.
    #[inline]
    pub(crate) fn uid(&self) -> u64 {
        self.uid
    }

    /// The grid resolution `N`.
    pub fn n(&self) -> u32 {
        self.n
    }

    /// The displacement.
    pub fn displacement(&self) -> &D {
        &self.displacement
    }

    /// The number of base triangles.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The base triangles (vertex indices).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The vertex positions.
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }

    /// Unit vertex normals.
    pub fn normals(&self) -> &[Vec3] {
        &self.normals
    }

    /// The vertex texture coordinates, if any.
    pub fn uvs(&self) -> Option<&[Vec2]> {
        self.uvs.as_deref()
    }

    /// What the walk knows of base triangle `prim` (bounds, shell, rounding).
    ///
    /// # Panics
    /// If `prim` is not a triangle of the mesh.
    pub fn info(&self, prim: u32) -> &TriangleInfo {
        &self.info[prim as usize]
    }

    /// Vertex `l` (0, 1, 2) of triangle `prim`: position, unit normal, uv.
    #[inline]
    pub fn corner(&self, prim: u32, l: usize) -> (Vec3, Vec3, Vec2) {
        let i = self.triangles[prim as usize][l] as usize;
        let uv = self.uvs.as_ref().map_or(Vec2::ZERO, |u| u[i]);
        (self.positions[i], self.normals[i], uv)
    }

    /// The base triangle `prim` as the displacement sees it.
    pub fn base_triangle(&self, prim: u32) -> BaseTriangle {
        let c = [0, 1, 2].map(|l| self.corner(prim, l));
        BaseTriangle {
            prim,
            positions: c.map(|c| c.0),
            uvs: c.map(|c| c.2),
        }
    }

    /// The corners of base triangle `prim`, ready to interpolate grid vertices from (see
    /// [`BaseCorners`]). A walk takes them once and reuses them for every vertex.
    #[inline]
    pub(crate) fn base_corners(&self, prim: u32) -> BaseCorners {
        let [a, b, c] = self.triangles[prim as usize].map(|i| i as usize);
        let uv = |i: usize| self.uvs.as_ref().map_or(Vec2::ZERO, |u| u[i]);
        BaseCorners {
            prim,
            n: self.n,
            c: [
                (self.positions[a], self.normals[a], uv(a)),
                (self.positions[b], self.normals[b], uv(b)),
                (self.positions[c], self.normals[c], uv(c)),
            ],
            from_second: self.edge_ends[prim as usize],
        }
    }

    /// For each edge `z` of triangle `prim` (opposite corner `z`), whether it is interpolated
    /// from its second end: from its lower end in [`vertex_key`] order.
    fn compute_edge_ends(&self, prim: u32) -> [bool; 3] {
        let c = [0, 1, 2].map(|l| self.corner(prim, l));
        [0, 1, 2].map(|z| {
            let (a, b) = ((z + 1) % 3, (z + 2) % 3);
            vertex_key(c[a].0, c[a].1, c[a].2) > vertex_key(c[b].0, c[b].1, c[b].2)
        })
    }

    /// Grid vertex `g` of triangle `prim`, displaced.
    ///
    /// Computed so that a grid point on a shared edge or vertex is bit-identical from every
    /// triangle that contains it: vertices are copied, edge points are interpolated from the
    /// edge's lower end in `vertex_key` order with the same weights, and the height is asked
    /// for at that same base point.
    #[inline]
    pub fn surface_vertex(&self, prim: u32, g: &GridVertex) -> SurfaceVertex {
        self.displaced(&self.base_corners(prim), g)
    }

    /// Grid vertex `g` of the triangle whose corners are `c`, displaced; bit-identical to
    /// [`surface_vertex`](Self::surface_vertex).
    #[inline]
    pub(crate) fn displaced(&self, c: &BaseCorners, g: &GridVertex) -> SurfaceVertex {
        let (base, normal, uv) = c.interpolate(g);
        let height = self.height(c.prim, g, base, uv);
        SurfaceVertex {
            base,
            normal,
            uv,
            height,
            point: base + normal * height,
        }
    }

    /// The line of grid vertex `g`: its base point and blended normal, bit-identical to
    /// [`surface_vertex`](Self::surface_vertex)'s.
    #[inline]
    pub fn grid_line(&self, prim: u32, g: &GridVertex) -> (Vec3, Vec3) {
        let (base, normal, _) = self.base_corners(prim).interpolate(g);
        (base, normal)
    }

    /// The axis-aligned box of base triangle `prim`'s whole shell.
    pub fn shell_box(&self, prim: u32) -> (Vec3, Vec3) {
        let [lo, hi] = self.info[prim as usize].shell;
        let c = [0, 1, 2].map(|l| self.corner(prim, l));
        patch::outward_box(
            [lo, hi]
                .into_iter()
                .flat_map(|s| c.map(|(p, n, _)| p.as_dvec3() + s as f64 * n.as_dvec3())),
        )
    }

    /// The microtriangle a hit of this mesh lies on, from the hit's `primID`, `u` and `v`:
    /// its cell, the cell's number within the base triangle, and the interpolated uv there.
    /// The walk rounds a hit's `(u, v)` into the cell it hit, so this recovers it exactly.
    pub fn locate(&self, prim: u32, u: f32, v: f32) -> Located {
        let w = [1.0 - u as f64 - v as f64, u as f64, v as f64];
        let cell = Cell::containing(w, self.n);
        Located {
            cell,
            index: cell.index(self.n),
            uv: self.uv_at(prim, u, v),
        }
    }

    /// The interpolated uv at barycentric `(u, v)` of triangle `prim` (Embree's convention).
    pub fn uv_at(&self, prim: u32, u: f32, v: f32) -> Vec2 {
        let c = [0, 1, 2].map(|l| self.corner(prim, l).2);
        c[0] * (1.0 - u - v) + c[1] * u + c[2] * v
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_first_bad_triangle_is_named_whatever_the_threads() {
        use super::{DisplacedMesh, MeshData};
        use crate::displacement::Sine;
        use glam::{Vec2, Vec3};
        let nan = Sine {
            amplitude: f32::NAN,
            frequency: 1.0,
            axis: Vec3::X,
        };
        // Strips of triangles, every one with invalid (NaN) displacement bounds.
        for quads in [1u32, 2, 3, 50] {
            let positions: Vec<Vec3> = (0..=quads)
                .flat_map(|i| [Vec3::new(i as f32, 0.0, 0.0), Vec3::new(i as f32, 1.0, 0.0)])
                .collect();
            let triangles: Vec<[u32; 3]> = (0..quads)
                .flat_map(|i| {
                    let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
                    [[a, c, b], [b, c, d]]
                })
                .collect();
            let data = MeshData {
                normals: vec![Vec3::Z; positions.len()],
                uvs: Some(positions.iter().map(|p| Vec2::new(p.x, p.y)).collect()),
                positions,
                triangles,
            };
            for _ in 0..200 {
                let e = DisplacedMesh::new(data.clone(), 8, nan)
                    .err()
                    .expect("NaN bounds are refused");
                let text = e.to_string();
                assert!(text.contains("bounds of triangle 0 are invalid"), "{text}");
            }
        }
    }

    /// A height that tells the sign of a zero in every coordinate of its point and uv apart.
    #[derive(Debug, Clone, Copy)]
    struct SignOfZero;

    impl crate::displacement::Displacement for SignOfZero {
        fn height(&self, at: &crate::displacement::BasePoint) -> f32 {
            let values = at.position.to_array().into_iter().chain(at.uv.to_array());
            let signs = values
                .enumerate()
                .map(|(k, x)| if x.is_sign_negative() { 1 << k } else { 0 })
                .sum::<u32>();
            0.001 * signs as f32 + 0.01 * at.position.x - 0.02 * at.uv.y
        }

        fn bounds(&self, _triangle: &crate::displacement::BaseTriangle) -> [f32; 2] {
            [-1.0, 1.0]
        }
    }

    /// The `(cells + 1)²` vertices of a grid over `[-1, 1]²` in rows: `(i, j, x, y)`.
    fn square_grid(cells: u32) -> impl Iterator<Item = (u32, u32, f32, f32)> {
        let at = move |i: u32| 2.0 * i as f32 / cells as f32 - 1.0;
        (0..=cells).flat_map(move |j| (0..=cells).map(move |i| (i, j, at(i), at(j))))
    }

    /// Two triangles for each of the `cells²` quads of a grid of `(cells + 1)²` vertices in
    /// rows.
    fn grid_triangles(cells: u32) -> Vec<[u32; 3]> {
        let row = cells + 1;
        (0..cells * cells)
            .flat_map(|q| {
                let a = (q / cells) * row + q % cells;
                [[a, a + 1, a + row + 1], [a, a + row + 1, a + row]]
            })
            .collect()
    }

    /// A square over `[-1, 1]²` in the plane z = -0 (positive zero at two corners), its uv its
    /// (x, y) (negative zero on one side), cut into `cells²` quads.
    fn signed_zero_square(cells: u32) -> super::MeshData {
        use glam::{Vec2, Vec3};
        let mut positions = Vec::new();
        let mut uvs = Vec::new();
        for (i, j, x, y) in square_grid(cells) {
            let z = if (i + j) % cells == 0 { 0.0 } else { -0.0 };
            positions.push(Vec3::new(x, y, z));
            uvs.push(Vec2::new(if i == 0 { -0.0 } else { x }, y));
        }
        let triangles = grid_triangles(cells);
        super::MeshData {
            normals: vec![Vec3::Z; positions.len()],
            uvs: Some(uvs),
            positions,
            triangles,
        }
    }

    /// `region_heights` of every region of `mesh` down to tiles of `sides` cells, against
    /// `displaced`'s heights vertex by vertex.
    fn assert_region_heights_are_displaced<D: crate::displacement::Displacement>(
        mesh: &super::DisplacedMesh<D>,
        what: &str,
    ) {
        for id in 0..mesh.patch_count() {
            let mut regions = vec![mesh.patch(id)];
            while let Some(region) = regions.pop() {
                let c = mesh.base_corners(region.prim);
                let mut out = vec![f32::NAN; region.vertex_count()];
                mesh.region_heights(&c, &region, &mut out);
                let mut portable = vec![f32::NAN; region.vertex_count()];
                mesh.region_heights_portable(&c, &region, &mut portable);
                assert_eq!(
                    out.iter().map(|h| h.to_bits()).collect::<Vec<_>>(),
                    portable.iter().map(|h| h.to_bits()).collect::<Vec<_>>(),
                    "{what}: patch {id}, region of {} cells, portable",
                    region.m
                );
                let mut i = 0;
                region.for_each_vertex(|number, g| {
                    let want = mesh.displaced(&c, &g).height;
                    assert_eq!(
                        out[number].to_bits(),
                        want.to_bits(),
                        "{what}: patch {id}, region of {} cells, vertex {number} {g:?}",
                        region.m
                    );
                    i += 1;
                });
                assert_eq!(i, out.len());
                if region.m >= 2 && region.m % 2 == 0 {
                    regions.extend(region.children());
                }
            }
        }
    }

    #[test]
    fn child_cells_are_the_children() {
        // A region's corners and edge midpoints in its grid of two cells a side, as
        // `Patch::child_points` orders them.
        let points = [
            [2, 0, 0],
            [0, 2, 0],
            [0, 0, 2],
            [1, 1, 0],
            [0, 1, 1],
            [1, 0, 1],
        ];
        for (k, corners) in crate::patch::CHILD_CORNERS.iter().enumerate() {
            let mut child = corners.map(|i| points[i]);
            let mut cell = crate::grid::Cell::from_index(super::CHILD_CELL[k] as u32, 2).vertices();
            child.sort();
            cell.sort();
            assert_eq!(child, cell, "child {k}");
        }
    }

    #[test]
    fn region_heights_are_the_heights_of_displaced_bit_for_bit() {
        use crate::displacement::{Builtin, Fbm, HeightMap};
        // Regions of 1 to 40 cells a side (beyond the tiles' 16, the portable path), on a mesh
        // whose zeros have both signs, and on displacements that evaluate in lanes.
        for (n, p) in [(40, 1), (16, 1), (12, 1), (24, 2), (9, 3), (7, 1)] {
            let data = signed_zero_square(2);
            let mesh = super::DisplacedMesh::new(data.clone(), n, SignOfZero)
                .unwrap()
                .with_patches(p)
                .unwrap();
            assert_region_heights_are_displaced(&mesh, &format!("sign of zero, N = {n}"));
            let texels: Vec<u16> = (0..64 * 48).map(|i| (i * 7919 % 65536) as u16).collect();
            let map = HeightMap::from_luma16(64, 48, texels, 0.1, -0.05).unwrap();
            for (name, d) in [
                ("fbm", Builtin::Fbm(Fbm::TERRAIN)),
                ("height map", Builtin::HeightMap(map.clone())),
            ] {
                let mesh = super::DisplacedMesh::new(data.clone(), n, d)
                    .unwrap()
                    .with_patches(p)
                    .unwrap();
                assert_region_heights_are_displaced(&mesh, &format!("{name}, N = {n}"));
            }
        }
    }

    /// A terrain-like height field: `cells²` quads over `[-1, 1]²`, displaced by fbm.
    fn fbm_terrain(cells: u32, n: u32) -> super::DisplacedMesh<crate::displacement::Fbm> {
        use glam::{Vec2, Vec3};
        let positions: Vec<Vec3> = square_grid(cells)
            .map(|(_, _, x, y)| Vec3::new(x, y, 0.1 * (1.3 * x).sin() * y))
            .collect();
        let triangles = grid_triangles(cells);
        let data = super::MeshData {
            normals: vec![Vec3::Z; positions.len()],
            uvs: Some(vec![Vec2::ZERO; positions.len()]),
            positions,
            triangles,
        };
        super::DisplacedMesh::new(data, n, crate::displacement::Fbm::TERRAIN).unwrap()
    }

    #[test]
    fn patch_bounds_from_the_grid_contain_their_heights_and_boxes_their_shells() {
        use crate::displacement::Displacement;
        for (cells, n) in [(8, 64), (4, 16)] {
            let mesh = fbm_terrain(cells, n);
            assert!(mesh.patches_per_side() > 1);
            let per = mesh.patches_per_side().pow(2);
            for prim in 0..mesh.triangle_count() as u32 {
                // The displacement's grid bounds are what the mesh keeps, clamped.
                let mut grid = vec![[0.0f32; 2]; per as usize];
                assert!(mesh.displacement().grid_bounds(
                    &mesh.base_triangle(prim),
                    mesh.patches_per_side(),
                    &mut grid
                ));
                let tri = mesh.info(prim).bounds;
                let c = mesh.base_corners(prim);
                for index in 0..per {
                    let id = prim * per + index;
                    let [lo, hi] = mesh.patch_bounds(id);
                    assert_eq!(
                        [lo, hi],
                        grid[index as usize].map(|b| b.clamp(tri[0], tri[1]))
                    );
                    // Every grid vertex's (unclamped) height lies inside.
                    mesh.patch(id).for_each_vertex(|_, g| {
                        let (base, _, uv) = c.interpolate(&g);
                        let h = mesh.displacement().height(&crate::displacement::BasePoint {
                            prim,
                            bary: [0.0; 3],
                            position: base,
                            uv,
                        });
                        assert!(
                            lo <= h && h <= hi,
                            "{h} outside [{lo}, {hi}] at {g:?} of patch {id}"
                        );
                    });
                    // The box is the shell's corner lines' box, rounded outwards, widened by
                    // the slack.
                    let s = mesh.patch_shell(id);
                    let (blo, bhi) = crate::patch::outward_box(
                        [s.lo, s.hi]
                            .into_iter()
                            .flat_map(|h| (0..3).map(move |i| s.p[i] + h * s.n[i])),
                    );
                    let reach = glam::DVec3::splat(s.slack);
                    let want =
                        crate::patch::outward_box([blo.as_dvec3() - reach, bhi.as_dvec3() + reach]);
                    assert_eq!(mesh.patch_box(id), want, "patch {id}");
                }
            }
        }
    }
}
