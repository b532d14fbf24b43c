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

use glam::Vec3;

use crate::displacement::Displacement;
use crate::grid::{Cell, GridVertex, across, inside};
use crate::mesh::DisplacedMesh;
use crate::microtriangle::{WatertightRay, normal};
use crate::shell::{Crossing, Line, Shell, intervals};

/// A ray as the walk takes it.
#[derive(Debug, Clone, Copy)]
pub struct WalkRay {
    pub line: Line,
    pub watertight: WatertightRay,
}

impl WalkRay {
    /// `None` for rays the walk cannot trace: a NaN or infinite origin or direction, or a zero
    /// direction.
    pub fn new(origin: Vec3, dir: Vec3) -> Option<WalkRay> {
        if !(origin.is_finite() && dir.is_finite()) || dir == Vec3::ZERO {
            return None;
        }
        Some(WalkRay {
            line: Line {
                o: origin.as_dvec3(),
                d: dir.as_dvec3(),
            },
            watertight: WatertightRay::new(origin, dir),
        })
    }
}

/// The first microtriangle a walk hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MicroHit {
    pub t: f32,
    /// Barycentric coordinates of the hit point in the base triangle (Embree's `u`, `v`).
    pub u: f32,
    pub v: f32,
    /// The cell whose microtriangle was hit.
    pub cell: Cell,
    /// The microtriangle's vertices in the base triangle's counter-clockwise order.
    pub points: [Vec3; 3],
}

impl MicroHit {
    /// The microtriangle's geometric normal `(b - a) x (c - a)`, unnormalised.
    pub fn normal(&self) -> Vec3 {
        normal(self.points[0], self.points[1], self.points[2])
    }
}

/// Work counters of walks, for the benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WalkStats {
    /// Microtriangles tested.
    pub cells: u64,
    /// Displacement evaluations.
    pub heights: u64,
    /// Walks that fell back to testing a neighbourhood of cells.
    pub fallbacks: u64,
}

/// A grid vertex during a walk: where it is, which side of the ray its line lies on, and its
/// displaced point.
#[derive(Debug, Clone, Copy)]
struct Vertex {
    g: GridVertex,
    positive: bool,
    point: Vec3,
}

struct Walker<'a, D: Displacement> {
    mesh: &'a DisplacedMesh<D>,
    prim: u32,
    ray: &'a WalkRay,
    sigma: f64,
    n: i32,
    tmin: f32,
    tmax: f32,
    /// Stop at the first hit found, not the nearest (occlusion).
    any: bool,
    best: Option<MicroHit>,
    stats: &'a mut WalkStats,
}

/// The nearest microtriangle of base triangle `prim` hit by `ray` with `t` in `[tmin, tmax]`
/// (with `any`, the first one found).
pub fn walk<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    prim: u32,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    any: bool,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    let info = mesh.info(prim);
    let corners = [0, 1, 2].map(|l| mesh.corner(prim, l));
    let shell = Shell {
        p: corners.map(|c| c.0.as_dvec3()),
        n: corners.map(|c| c.1.as_dvec3()),
        lo: info.shell[0] as f64,
        hi: info.shell[1] as f64,
        sigma: info.sigma as f64,
    };
    let crossings = shell.crossings(&ray.line);
    let mut w = Walker {
        mesh,
        prim,
        ray,
        sigma: shell.sigma,
        n: mesh.n() as i32,
        tmin,
        tmax,
        any,
        best: None,
        stats,
    };
    for (entry, exit) in intervals(&crossings) {
        let t_hi = w.best.map_or(tmax, |b| b.t) as f64;
        if entry.t > t_hi {
            break;
        }
        if exit.is_some_and(|x| x.t < tmin as f64) {
            continue;
        }
        w.interval(&entry, exit.as_ref());
        if w.best.is_some() {
            break;
        }
    }
    w.best
}

impl<D: Displacement> Walker<'_, D> {
    /// The grid vertex `g`, displaced, with the side of the ray its line lies on.
    fn vertex(&mut self, g: GridVertex) -> Vertex {
        let sv = self.mesh.surface_vertex(self.prim, &g);
        self.stats.heights += 1;
        Vertex {
            g,
            positive: self.side(sv.base, sv.normal),
            point: sv.point,
        }
    }

    /// Whether the line through `base` along `normal` lies on the positive side of the ray:
    /// the Plücker side test `σ d · (n x (o - p))`, in double precision, zero counting as
    /// positive.
    #[inline]
    fn side(&self, base: Vec3, normal: Vec3) -> bool {
        let (p, n) = (base.as_dvec3(), normal.as_dvec3());
        let line = &self.ray.line;
        self.sigma * line.d.dot(n.cross(line.o - p)) >= 0.0
    }

    /// The side of grid vertex `g` alone, without its height.
    fn positive(&self, g: &GridVertex) -> bool {
        let (base, normal) = self.mesh.grid_line(self.prim, g);
        self.side(base, normal)
    }

    /// Tests the microtriangle of the cell `(a, b, c)` (counter-clockwise).
    fn test(&mut self, a: &Vertex, b: &Vertex, c: &Vertex) {
        self.stats.cells += 1;
        let tmax = self.best.map_or(self.tmax, |h| h.t);
        let Some(hit) = self
            .ray
            .watertight
            .intersect(a.point, b.point, c.point, self.tmin, tmax)
        else {
            return;
        };
        let nf = self.n as f32;
        let bary = |k: usize| {
            (hit.lambda[0] * a.g[k] as f32
                + hit.lambda[1] * b.g[k] as f32
                + hit.lambda[2] * c.g[k] as f32)
                / nf
        };
        self.best = Some(MicroHit {
            t: hit.t,
            u: bary(1),
            v: bary(2),
            cell: Cell::from_vertices(&[a.g, b.g, c.g], self.n as u32),
            points: [a.point, b.point, c.point],
        });
    }

    /// Walks one interval of the ray inside the shell, from its entry to its exit cell.
    fn interval(&mut self, entry: &Crossing, exit: Option<&Crossing>) {
        let n = self.n;
        let stop = exit.map(|x| Cell::containing(x.w, n as u32));
        // The start: the cell the ray enters, as a counter-clockwise triple (p, q, r) whose
        // edge p -> q is the one it leaves by (p's line negative, q's positive).
        let start = match entry.side {
            Some(a) => self.side_start(a, entry.w),
            None => self.cap_start(entry.w),
        };
        let Some([mut p, mut q, mut r]) = start else {
            self.fallback(entry, exit);
            return;
        };
        let limit = 6 * n as usize + 8;
        for _ in 0..limit {
            if self.best.is_some() && self.any {
                return;
            }
            if Some(Cell::from_vertices(&[p.g, q.g, r.g], n as u32)) == stop {
                return;
            }
            // A hit ends the walk one cell later: the next cell's microtriangle can reach back
            // in front of this one where the columns twist.
            let had_hit = self.best.is_some();
            let g = across(&p.g, &q.g, &r.g);
            if !inside(&g) {
                return; // left the base triangle
            }
            let s = self.vertex(g);
            self.test(&q, &p, &s);
            if had_hit {
                return;
            }
            // The new cell is (q, p, s); it was entered across q -> p.
            (p, q, r) = if s.positive { (p, s, q) } else { (s, q, p) };
        }
    }

    /// The start at a side patch crossing over base edge `a -> a+1`: the boundary cell whose
    /// boundary edge the ray crosses inwards, searched around the crossing's position so that
    /// rounding cannot put it one cell off.
    fn side_start(&mut self, a: usize, w: [f64; 3]) -> Option<[Vertex; 3]> {
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let n = self.n;
        let on_edge = |k: i32| {
            let mut g = [0; 3];
            g[a] = n - k;
            g[b] = k;
            g
        };
        let k0 = ((w[b] * n as f64).floor() as i32).clamp(0, n - 1);
        for dk in [0, -1, 1, -2, 2] {
            let k = k0 + dk;
            if k < 0 || k >= n || !self.positive(&on_edge(k)) || self.positive(&on_edge(k + 1)) {
                continue;
            }
            let (x, y) = (self.vertex(on_edge(k)), self.vertex(on_edge(k + 1)));
            let mut tg = x.g;
            tg[a] -= 1;
            tg[c] += 1;
            let z = self.vertex(tg);
            self.test(&x, &y, &z);
            return Some(if z.positive { [y, z, x] } else { [z, x, y] });
        }
        None
    }

    /// The start at a cap crossing: the cell under the crossing, left by its one edge that
    /// the ray crosses outwards.
    fn cap_start(&mut self, w: [f64; 3]) -> Option<[Vertex; 3]> {
        let cell = Cell::containing(w, self.n as u32);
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

    /// When the side tests give no start (a ray along the normals, or through a grid line
    /// within rounding), test every cell near the interval's ends instead.
    fn fallback(&mut self, entry: &Crossing, exit: Option<&Crossing>) {
        self.stats.fallbacks += 1;
        let n = self.n as u32;
        let ends = [Some(entry), exit];
        let mut lo = [u32::MAX; 2];
        let mut hi = [0u32; 2];
        for x in ends.iter().flatten() {
            let c = Cell::containing(x.w, n);
            for (k, v) in [c.i, c.j].into_iter().enumerate() {
                lo[k] = lo[k].min(v);
                hi[k] = hi[k].max(v);
            }
        }
        let entry_cell = Cell::containing(entry.w, n);
        let span = |k: usize| {
            let (l, h) = (lo[k].saturating_sub(1), (hi[k] + 1).min(n - 1));
            if h - l > 32 {
                // A long interval: only the entry's neighbourhood.
                let v = [entry_cell.i, entry_cell.j][k];
                (v.saturating_sub(1), (v + 1).min(n - 1))
            } else {
                (l, h)
            }
        };
        let ((i0, i1), (j0, j1)) = (span(0), span(1));
        for i in i0..=i1 {
            for j in j0..=j1 {
                for upper in [false, true] {
                    if i + j + 1 + upper as u32 > n {
                        continue;
                    }
                    let k = n - 1 - i - j - upper as u32;
                    let cell = Cell { i, j, k, upper };
                    let [a, b, c] = cell.vertices().map(|g| self.vertex(g));
                    self.test(&a, &b, &c);
                    if self.any && self.best.is_some() {
                        return;
                    }
                }
            }
        }
    }
}
