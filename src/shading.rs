//! Shading data at a hit: the displaced surface's smooth normal, the base mesh's interpolated uv
//! and normal, and tangents.
//!
//! The smooth normal is interpolated over the hit's microtriangle from normals at its three grid
//! vertices. A grid vertex's normal sums the (area-weighted) normals of every microtriangle
//! around it, over every base triangle that contains it (the neighbour across a shared edge, the
//! whole fan at a base vertex), in an order fixed by the base triangles' numbers. Each base
//! triangle's share is first turned by the rotation that takes its face normal to the
//! interpolated vertex normal at that grid vertex, as Phong shading smooths a faceted mesh: the
//! walk's surface is displaced from flat base triangles and keeps their creases, which a
//! renderer does not want to see. The displaced points and blended normals this reads are
//! bit-identical from every triangle sharing them (see [`DisplacedMesh::surface_vertex`]), so a
//! grid vertex gets the same normal from each side and the shading normal is continuous across
//! base triangles.
//!
//! On a flat base with one normal it is the displaced surface's own normal, converging with the
//! square of the cell size (a central difference); on a sphere with radial normals and a constant
//! height it is the sphere's. It needs only [`Displacement::height`], so it serves every
//! displacement, procedural or sampled. On a mesh's boundary the microtriangles around a grid
//! vertex lie on one side only, and the normal there converges with the cell size itself.
//!
//! Base triangles are adjacent where their corners have bit-identical positions and normals (so
//! vertices split for a uv seam still count as one).

use std::collections::HashMap;
use std::sync::Arc;

use glam::{DVec2, DVec3, Vec2, Vec3};

use crate::displacement::Displacement;
use crate::error::{Error, Result};
use crate::grid::{Cell, GridVertex};
use crate::mesh::DisplacedMesh;

/// How [`Shading::dpdu`] and [`Shading::dpdv`] were made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tangents {
    /// The derivatives of the displaced surface (the hit microtriangle) with respect to the
    /// mesh's uv: not unit length, not orthogonal to [`Shading::normal`] in general.
    Uv,
    /// The mesh has no uv, or uv is degenerate on the microtriangle: an orthonormal frame around
    /// [`Shading::normal`] (Duff et al., "Building an orthonormal basis, revisited", 2017).
    Frame,
}

/// What a renderer shades a hit with. Normals are unit length and face the side of the mesh's
/// vertex normals.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    /// The hit point on its microtriangle.
    pub point: Vec3,
    /// The displaced surface's smooth shading normal.
    pub normal: Vec3,
    /// The hit microtriangle's own normal (faceted).
    pub geometric_normal: Vec3,
    /// The base mesh's interpolated vertex normal.
    pub base_normal: Vec3,
    /// The base mesh's interpolated texture coordinate (zero when it has none).
    pub uv: Vec2,
    /// Tangent along `u`: see [`Shading::tangents`].
    pub dpdu: Vec3,
    /// Tangent along `v`: see [`Shading::tangents`].
    pub dpdv: Vec3,
    /// Whether the tangents are the surface's uv derivatives or a frame.
    pub tangents: Tangents,
    /// The microtriangle's cell in its base triangle.
    pub cell: Cell,
}

/// Computes [`Shading`] at hits of one displaced mesh. Holds a share of the mesh and its
/// adjacency (about 40 bytes a base triangle); `Send + Sync`, so one shader serves all threads.
pub struct Shader<D: Displacement> {
    mesh: Arc<DisplacedMesh<D>>,
    /// The welded vertex of each base triangle's corners.
    corners: Vec<[u32; 3]>,
    /// `fan[start[v]..start[v + 1]]`: the (triangle, corner) pairs at welded vertex `v`.
    start: Vec<u32>,
    fan: Vec<(u32, u8)>,
}

/// Displaced points already computed for one shading query, by base triangle and grid vertex:
/// a small open-addressed table (a query needs 12 points inside a triangle, a few dozen at a
/// base vertex; a full table only costs recomputation).
struct Points {
    keys: [u64; SLOTS],
    points: [Vec3; SLOTS],
    len: usize,
}

const SLOTS: usize = 64;
const EMPTY: u64 = u64::MAX;

impl<D: Displacement> Shader<D> {
    /// A shader for `mesh`: welds its vertices and finds the triangles around each.
    pub fn new(mesh: Arc<DisplacedMesh<D>>) -> Shader<D> {
        let key = |p: Vec3, n: Vec3| [p.x, p.y, p.z, n.x, n.y, n.z].map(f32::to_bits);
        let mut welded: HashMap<[u32; 6], u32> = HashMap::new();
        let (positions, normals) = (mesh.positions(), mesh.normals());
        let corners: Vec<[u32; 3]> = mesh
            .triangles()
            .iter()
            .map(|t| {
                t.map(|i| {
                    let next = welded.len() as u32;
                    let k = key(positions[i as usize], normals[i as usize]);
                    *welded.entry(k).or_insert(next)
                })
            })
            .collect();
        let mut start = vec![0u32; welded.len() + 1];
        for c in corners.iter().flatten() {
            start[*c as usize + 1] += 1;
        }
        for v in 0..welded.len() {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut fan = vec![(0u32, 0u8); corners.len() * 3];
        for (t, c) in corners.iter().enumerate() {
            for (l, &v) in c.iter().enumerate() {
                fan[fill[v as usize] as usize] = (t as u32, l as u8);
                fill[v as usize] += 1;
            }
        }
        Shader {
            mesh,
            corners,
            start,
            fan,
        }
    }

    /// The mesh this shader shades.
    pub fn mesh(&self) -> &Arc<DisplacedMesh<D>> {
        &self.mesh
    }

    /// Shading data at a hit of the mesh: base triangle `prim` (Embree's `primID`) and Embree's
    /// `(u, v)` there, as the walk reports them. `(u, v)` outside the triangle is clamped into it.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] if `prim` is not a triangle of the mesh or `u`, `v` is not
    /// finite.
    pub fn shade(&self, prim: u32, u: f32, v: f32) -> Result<Shading> {
        let mesh = &*self.mesh;
        if prim as usize >= mesh.triangle_count() {
            return Err(Error::InvalidArgument(format!(
                "primitive {prim} is not a triangle of the mesh ({} triangles)",
                mesh.triangle_count()
            )));
        }
        if !(u.is_finite() && v.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "the hit's barycentrics ({u}, {v}) are not finite"
            )));
        }
        let n = mesh.n();
        let w = [1.0 - u as f64 - v as f64, u as f64, v as f64];
        let cell = Cell::containing(w, n);
        let g = cell.vertices();
        let lambda = weights_in_cell(&g, w, n);
        let mut points = Points::new();
        let corners = mesh.base_corners(prim);
        let vertices = g.map(|g| mesh.displaced(&corners, &g));
        for (k, vx) in vertices.iter().enumerate() {
            points.insert(prim, g[k], vx.point);
        }
        let sigma = mesh.info(prim).sigma;
        let [a, b, c] = vertices.map(|s| s.point.as_dvec3());
        let facet = (b - a).cross(c - a) * sigma as f64;
        let geometric_normal = facet.normalize_or_zero().as_vec3();
        let smooth: DVec3 = (0..3)
            .map(|k| lambda[k] * self.normal_with(prim, &g[k], &mut points).as_dvec3())
            .sum();
        let normal = smooth
            .try_normalize()
            .map_or(geometric_normal, |s| s.as_vec3());
        let point = (lambda[0] * a + lambda[1] * b + lambda[2] * c).as_vec3();
        let base: DVec3 = (0..3)
            .map(|l| w[l] * mesh.corner(prim, l).1.as_dvec3())
            .sum();
        let base_normal = base.normalize_or_zero().as_vec3();
        let uv = mesh.uv_at(prim, u, v);
        let uv_tangents = mesh.uvs().and_then(|_| {
            let t = vertices.map(|s| s.uv.as_dvec2());
            uv_derivatives([a, b, c], t)
        });
        let (dpdu, dpdv, tangents) = match uv_tangents {
            Some((du, dv)) => (du.as_vec3(), dv.as_vec3(), Tangents::Uv),
            None => {
                let (t, b) = orthonormal_frame(normal);
                (t, b, Tangents::Frame)
            }
        };
        Ok(Shading {
            point,
            normal,
            geometric_normal,
            base_normal,
            uv,
            dpdu,
            dpdv,
            tangents,
            cell,
        })
    }

    /// The smooth normal at grid vertex `g` of base triangle `prim` (unit, facing the side of
    /// the vertex normals; zero where the microtriangles around it cancel). The same bits from
    /// every triangle that contains the grid point.
    ///
    /// # Panics
    /// If `prim` is not a triangle of the mesh or `g` is not a grid vertex of it.
    pub fn vertex_normal(&self, prim: u32, g: &GridVertex) -> Vec3 {
        assert!(
            g.iter().all(|&x| x >= 0) && g.iter().sum::<i32>() == self.mesh.n() as i32,
            "{g:?} is not a grid vertex at N = {}",
            self.mesh.n()
        );
        self.normal_with(prim, g, &mut Points::new())
    }

    fn normal_with(&self, prim: u32, g: &GridVertex, points: &mut Points) -> Vec3 {
        let mesh = &*self.mesh;
        let incident = self.incident(prim, g);
        let mut sum = DVec3::ZERO;
        for &(t, gt) in &incident[..] {
            let corners = mesh.base_corners(t);
            let sigma = mesh.info(t).sigma as f64;
            let mut point = |v: GridVertex| {
                points.get(t, v).unwrap_or_else(|| {
                    let p = mesh.displaced(&corners, &v).point;
                    points.insert(t, v, p);
                    p
                })
            };
            let mut around = DVec3::ZERO;
            for cell in Cell::around(gt) {
                let [a, b, c] = cell.vertices().map(|v| point(v).as_dvec3());
                around += (b - a).cross(c - a) * sigma;
            }
            // Turned from the base triangle's face to the interpolated vertex normal there.
            let [p0, p1, p2] = [0, 1, 2].map(|l| mesh.corner(t, l).0.as_dvec3());
            let face = ((p1 - p0).cross(p2 - p0) * sigma).normalize_or_zero();
            let smooth = corners.interpolate(&gt).1.as_dvec3().normalize_or_zero();
            sum += turn(face, smooth, around);
        }
        sum.normalize_or_zero().as_vec3()
    }

    /// Every (base triangle, grid vertex) that is the grid point `g` of `prim`, sorted.
    fn incident(&self, prim: u32, g: &GridVertex) -> Vec<(u32, GridVertex)> {
        let n = self.mesh.n() as i32;
        let c = &self.corners[prim as usize];
        let fan = |v: u32| {
            &self.fan[self.start[v as usize] as usize..self.start[v as usize + 1] as usize]
        };
        let zeros = g.iter().filter(|&&x| x == 0).count();
        let mut out: Vec<(u32, GridVertex)> = match zeros {
            2 => {
                let l = g.iter().position(|&x| x == n).unwrap_or(0);
                fan(c[l])
                    .iter()
                    .map(|&(t, lt)| {
                        let mut gt = [0; 3];
                        gt[lt as usize] = n;
                        (t, gt)
                    })
                    .collect()
            }
            1 => {
                let z = g.iter().position(|&x| x == 0).unwrap_or(0);
                let (a, b) = ((z + 1) % 3, (z + 2) % 3);
                fan(c[a])
                    .iter()
                    .filter_map(|&(t, la)| {
                        let ct = &self.corners[t as usize];
                        let lb = (0..3).find(|&l| l != la as usize && ct[l] == c[b])?;
                        let mut gt = [0; 3];
                        gt[la as usize] = g[a];
                        gt[lb] = g[b];
                        Some((t, gt))
                    })
                    .collect()
            }
            _ => vec![(prim, *g)],
        };
        out.sort_unstable();
        out.dedup();
        out
    }
}

impl Points {
    fn new() -> Points {
        Points {
            keys: [EMPTY; SLOTS],
            points: [Vec3::ZERO; SLOTS],
            len: 0,
        }
    }

    /// `(prim, q, r)` packed: `N <= 32768` fits 16 bits.
    fn key(prim: u32, g: GridVertex) -> u64 {
        (prim as u64) << 32 | (g[1] as u64) << 16 | g[2] as u64
    }

    fn slot(key: u64) -> usize {
        (key.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 58) as usize
    }

    fn get(&self, prim: u32, g: GridVertex) -> Option<Vec3> {
        let key = Self::key(prim, g);
        let mut s = Self::slot(key);
        loop {
            match self.keys[s] {
                k if k == key => return Some(self.points[s]),
                EMPTY => return None,
                _ => s = (s + 1) % SLOTS,
            }
        }
    }

    fn insert(&mut self, prim: u32, g: GridVertex, p: Vec3) {
        // Keep a free slot, so that a search always ends.
        if self.len + 1 >= SLOTS {
            return;
        }
        let key = Self::key(prim, g);
        let mut s = Self::slot(key);
        while self.keys[s] != EMPTY {
            if self.keys[s] == key {
                return;
            }
            s = (s + 1) % SLOTS;
        }
        self.keys[s] = key;
        self.points[s] = p;
        self.len += 1;
    }
}

/// `v` turned by the smallest rotation taking unit `from` to unit `to` (Rodrigues' formula;
/// `from` and `to` are on the same side, as a triangle's face normal and its vertex normals are).
fn turn(from: DVec3, to: DVec3, v: DVec3) -> DVec3 {
    let (c, w) = (from.dot(to), from.cross(to));
    if !(c > -0.999) {
        return v;
    }
    v + w.cross(v) + w.cross(w.cross(v)) / (1.0 + c)
}

/// The weights of barycentric point `w` (clamped into the triangle) in the cell whose grid
/// vertices are `g`, clamped into the cell.
fn weights_in_cell(g: &[GridVertex; 3], w: [f64; 3], n: u32) -> [f64; 3] {
    let nf = n as f64;
    let w = w.map(|x| x.max(0.0));
    let s: f64 = w.iter().sum();
    let (x, y) = (w[1] / s * nf, w[2] / s * nf);
    let (x0, y0) = (g[0][1] as f64, g[0][2] as f64);
    let (x1, y1) = (g[1][1] as f64 - x0, g[1][2] as f64 - y0);
    let (x2, y2) = (g[2][1] as f64 - x0, g[2][2] as f64 - y0);
    let (px, py) = (x - x0, y - y0);
    let det = x1 * y2 - x2 * y1;
    let l1 = ((px * y2 - x2 * py) / det).clamp(0.0, 1.0);
    let l2 = ((x1 * py - px * y1) / det).clamp(0.0, 1.0);
    let l0 = (1.0 - l1 - l2).max(0.0);
    let s = l0 + l1 + l2;
    [l0 / s, l1 / s, l2 / s]
}

/// `dP/du`, `dP/dv` of the flat triangle `p` whose corners have texture coordinates `t`; `None`
/// when the uv triangle is degenerate.
fn uv_derivatives(p: [DVec3; 3], t: [DVec2; 3]) -> Option<(DVec3, DVec3)> {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let (d1, d2) = (t[1] - t[0], t[2] - t[0]);
    let det = d1.x * d2.y - d1.y * d2.x;
    let scale = d1.length() * d2.length();
    if !(det.abs() > 1e-9 * scale) {
        return None;
    }
    let dpdu = (e1 * d2.y - e2 * d1.y) / det;
    let dpdv = (e2 * d1.x - e1 * d2.x) / det;
    (dpdu.is_finite() && dpdv.is_finite()).then_some((dpdu, dpdv))
}

/// Two unit tangents completing unit `n` to a right-handed orthonormal frame (Duff et al. 2017).
fn orthonormal_frame(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::displacement::{Constant, Sine};
    use crate::mesh::MeshData;

    /// A `k x k` grid of quads over the unit square in z = 0, normals +z, two triangles each.
    fn plane(k: u32, uvs: bool) -> MeshData {
        let mut positions = Vec::new();
        for y in 0..=k {
            for x in 0..=k {
                positions.push(Vec3::new(x as f32 / k as f32, y as f32 / k as f32, 0.0));
            }
        }
        let at = |x: u32, y: u32| y * (k + 1) + x;
        let mut triangles = Vec::new();
        for y in 0..k {
            for x in 0..k {
                triangles.push([at(x, y), at(x + 1, y), at(x + 1, y + 1)]);
                triangles.push([at(x, y), at(x + 1, y + 1), at(x, y + 1)]);
            }
        }
        MeshData {
            normals: vec![Vec3::Z; positions.len()],
            uvs: uvs.then(|| positions.iter().map(|p| Vec2::new(p.x, p.y)).collect()),
            positions,
            triangles,
        }
    }

    fn ripple() -> Sine {
        Sine {
            amplitude: 0.02,
            frequency: 1.5,
            axis: Vec3::new(0.8, 0.6, 0.0),
        }
    }

    /// The exact normal of `z = h(x, y)` for the ripple.
    fn analytic(s: &Sine, p: Vec3) -> Vec3 {
        let k = std::f64::consts::TAU * s.frequency as f64;
        let axis = s.axis.as_dvec3();
        let slope = s.amplitude as f64 * k * (k * p.as_dvec3().dot(axis)).cos();
        (DVec3::Z - slope * axis).normalize().as_vec3()
    }

    /// Seeded points (prim, u, v) spread over the mesh.
    fn samples(triangles: u32, count: usize) -> Vec<(u32, f32, f32)> {
        let mut x = 0x2545_f491_u32;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as f32 / u32::MAX as f32
        };
        (0..count)
            .map(|_| {
                let (a, b) = (next(), next());
                let (u, v) = if a + b > 1.0 {
                    (1.0 - a, 1.0 - b)
                } else {
                    (a, b)
                };
                ((next() * triangles as f32) as u32 % triangles, u, v)
            })
            .collect()
    }

    fn worst_angle(n: u32) -> f32 {
        let data = plane(2, true);
        let mesh = Arc::new(DisplacedMesh::new(data, n, ripple()).unwrap());
        let shader = Shader::new(mesh.clone());
        samples(mesh.triangle_count() as u32, 2000)
            .into_iter()
            .map(|(prim, u, v)| {
                let s = shader.shade(prim, u, v).unwrap();
                let base = mesh.positions();
                let t = mesh.triangles()[prim as usize].map(|i| base[i as usize]);
                let p = t[0] * (1.0 - u - v) + t[1] * u + t[2] * v;
                // Within a cell of the mesh's boundary the ring is one-sided: first order.
                let margin = 1.0 / (2 * n) as f32;
                if p.x.min(p.y) < margin || p.x.max(p.y) > 1.0 - margin {
                    return 0.0;
                }
                let (a, b) = (s.normal.as_dvec3(), analytic(&ripple(), p).as_dvec3());
                a.cross(b).length().atan2(a.dot(b)) as f32
            })
            .fold(0.0, f32::max)
    }

    #[test]
    fn converges_to_the_analytic_normal_quadratically() {
        let errors: Vec<f32> = [8, 32, 128].map(worst_angle).to_vec();
        // The ripple's slope reaches 0.19 rad; a faceted normal is off by up to
        // slope x k x cell / 2.
        assert!(errors[0] < 0.05, "{errors:?}");
        // Four times finer: at least eight times closer (second order, with rounding).
        assert!(errors[1] < errors[0] / 8.0, "{errors:?}");
        assert!(errors[2] < errors[1] / 8.0, "{errors:?}");
        assert!(errors[2] < 2e-4, "{errors:?}");
    }

    /// Two triangles meeting at a crease with blended normals, and a ripple across the edge.
    fn crease() -> MeshData {
        MeshData {
            positions: vec![
                Vec3::new(0.0, 0.0, 0.0),
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(0.3, 1.0, 0.2),
                Vec3::new(0.6, -0.9, 0.3),
            ],
            normals: vec![
                Vec3::new(0.0, 0.1, 1.0),
                Vec3::new(0.1, 0.0, 1.0),
                Vec3::new(-0.1, -0.2, 1.0),
                Vec3::new(0.0, 0.25, 1.0),
            ],
            uvs: None,
            // Edge (0, 1) is shared, in opposite directions.
            triangles: vec![[0, 1, 2], [1, 0, 3]],
        }
    }

    #[test]
    fn continuous_across_a_shared_edge() {
        for n in [1, 5, 16] {
            let mesh = Arc::new(DisplacedMesh::new(crease(), n, ripple()).unwrap());
            let shader = Shader::new(mesh.clone());
            let mut worst_smooth = 0.0f32;
            let mut worst_facet = 0.0f32;
            for i in 0..=200 {
                let s = i as f32 / 200.0;
                // The point (1 - s) P0 + s P1: u = s in triangle 0, v... in triangle 1 it is
                // (1 - s) at corner 1 (P0) and s at corner 0 (P1), so u = 1 - s, v = 0.
                let a = shader.shade(0, s, 0.0).unwrap();
                let b = shader.shade(1, 1.0 - s, 0.0).unwrap();
                assert!(a.point.distance(b.point) < 1e-5, "{a:?} {b:?}");
                worst_smooth = worst_smooth.max(a.normal.angle_between(b.normal));
                worst_facet = worst_facet.max(a.geometric_normal.angle_between(b.geometric_normal));
            }
            // The microtriangles' own normals jump at the crease; the smooth normal does not.
            assert!(worst_facet > 0.05, "N = {n}: facets {worst_facet}");
            assert!(
                worst_smooth < 1e-3,
                "N = {n}: smooth normal jumps {worst_smooth}"
            );
        }
    }

    #[test]
    fn grid_vertex_normals_are_identical_from_every_triangle() {
        let mesh = Arc::new(DisplacedMesh::new(plane(3, false), 7, ripple()).unwrap());
        let shader = Shader::new(mesh.clone());
        // Every grid vertex of every triangle, keyed by its displaced point's bits.
        let mut seen: HashMap<[u32; 3], Vec3> = HashMap::new();
        let n = mesh.n() as i32;
        let mut shared = 0;
        for prim in 0..mesh.triangle_count() as u32 {
            for p in 0..=n {
                for q in 0..=n - p {
                    let g = [p, q, n - p - q];
                    let key = mesh
                        .surface_vertex(prim, &g)
                        .point
                        .to_array()
                        .map(f32::to_bits);
                    let normal = shader.vertex_normal(prim, &g);
                    if let Some(other) = seen.insert(key, normal) {
                        assert_eq!(other, normal, "triangle {prim} vertex {g:?}");
                        shared += 1;
                    }
                }
            }
        }
        // 18 triangles, 3 x 3 quads: interior base vertices and edges are shared.
        assert!(shared > 100, "{shared}");
    }

    #[test]
    fn constant_height_on_a_plane_gives_the_plane_normal_and_uv_tangents() {
        let mesh = Arc::new(DisplacedMesh::new(plane(2, true), 9, Constant(0.1)).unwrap());
        let shader = Shader::new(mesh.clone());
        for (prim, u, v) in samples(8, 200) {
            let s = shader.shade(prim, u, v).unwrap();
            assert!(s.normal.distance(Vec3::Z) < 1e-6, "{s:?}");
            assert!(s.base_normal.distance(Vec3::Z) < 1e-6);
            assert!((s.point.z - 0.1).abs() < 1e-6);
            assert_eq!(s.tangents, Tangents::Uv);
            // uv is (x, y): the derivatives are the axes.
            assert!(s.dpdu.distance(Vec3::X) < 1e-4, "{s:?}");
            assert!(s.dpdv.distance(Vec3::Y) < 1e-4, "{s:?}");
            assert!((s.uv - Vec2::new(s.point.x, s.point.y)).length() < 1e-5);
        }
    }

    #[test]
    fn without_uv_the_tangents_are_an_orthonormal_frame() {
        let mesh = Arc::new(DisplacedMesh::new(crease(), 8, ripple()).unwrap());
        let shader = Shader::new(mesh);
        for (prim, u, v) in samples(2, 200) {
            let s = shader.shade(prim, u, v).unwrap();
            assert_eq!(s.tangents, Tangents::Frame);
            let (t, b, n) = (s.dpdu, s.dpdv, s.normal);
            assert!((t.length() - 1.0).abs() < 1e-5 && (b.length() - 1.0).abs() < 1e-5);
            assert!(t.dot(b).abs() < 1e-5 && t.dot(n).abs() < 1e-5 && b.dot(n).abs() < 1e-5);
            assert!(t.cross(b).distance(n) < 1e-5);
        }
    }

    /// An octahedron with radial normals.
    fn octahedron() -> MeshData {
        let positions = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
        let triangles = vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ];
        MeshData {
            normals: positions.clone(),
            positions,
            uvs: None,
            triangles,
        }
    }

    #[test]
    fn a_constant_height_on_radial_normals_shades_as_a_sphere() {
        let worst = |n: u32| {
            let mesh = Arc::new(DisplacedMesh::new(octahedron(), n, Constant(0.05)).unwrap());
            let shader = Shader::new(mesh);
            samples(8, 2000)
                .into_iter()
                .map(|(prim, u, v)| {
                    let s = shader.shade(prim, u, v).unwrap();
                    let (a, b) = (s.normal.as_dvec3(), s.point.as_dvec3().normalize());
                    a.cross(b).length().atan2(a.dot(b))
                })
                .fold(0.0, f64::max)
        };
        let errors = [4, 16, 64].map(worst);
        // The microtriangles' own normals are off the radial direction by up to half the
        // angle a cell spans; interpolated vertex normals converge with its square.
        assert!(errors[0] < 0.05, "{errors:?}");
        assert!(errors[1] < errors[0] / 8.0, "{errors:?}");
        assert!(errors[2] < errors[1] / 8.0, "{errors:?}");
    }

    #[test]
    fn bad_hits_are_errors() {
        let mesh = Arc::new(DisplacedMesh::new(crease(), 4, ripple()).unwrap());
        let shader = Shader::new(mesh);
        let e = shader.shade(2, 0.1, 0.1).unwrap_err().to_string();
        assert!(e.contains("primitive 2"), "{e}");
        let e = shader.shade(0, f32::NAN, 0.1).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        // Outside the triangle: clamped, still a point of it.
        let s = shader.shade(0, 2.0, 3.0).unwrap();
        assert!(s.normal.is_finite());
    }
}
