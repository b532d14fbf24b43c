//! The ray–microtriangle test: Woop, Benthin & Wald, "Watertight Ray/Triangle Intersection"
//! (JCGT 2013). Rays through a shared edge or vertex hit at least one of the triangles that
//! share it, with no epsilons, which is what keeps the walk from leaking between cells.

use glam::{DVec3, Vec3};

/// A ray prepared for the watertight test: its dominant axis and shear.
#[derive(Debug, Clone, Copy)]
pub struct WatertightRay {
    pub origin: Vec3,
    kx: usize,
    ky: usize,
    kz: usize,
    sx: f32,
    sy: f32,
    sz: f32,
}

/// A hit of a microtriangle: `t` and the barycentric weights of its three vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleHit {
    pub t: f32,
    pub lambda: [f32; 3],
}

impl WatertightRay {
    /// Prepares `origin + t dir`. `dir` must be finite and non-zero.
    pub fn new(origin: Vec3, dir: Vec3) -> WatertightRay {
        let a = dir.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if dir[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        WatertightRay {
            origin,
            kx,
            ky,
            kz,
            sx: dir[kx] / dir[kz],
            sy: dir[ky] / dir[kz],
            sz: 1.0 / dir[kz],
        }
    }

    /// The hit of triangle `(a, b, c)` with `t` in `[tmin, tmax]`, if any (double-sided).
    #[inline]
    pub fn intersect(
        &self,
        a: Vec3,
        b: Vec3,
        c: Vec3,
        tmin: f32,
        tmax: f32,
    ) -> Option<TriangleHit> {
        let (kx, ky, kz) = (self.kx, self.ky, self.kz);
        let (a, b, c) = (a - self.origin, b - self.origin, c - self.origin);
        let ax = a[kx] - self.sx * a[kz];
        let ay = a[ky] - self.sy * a[kz];
        let bx = b[kx] - self.sx * b[kz];
        let by = b[ky] - self.sy * b[kz];
        let cx = c[kx] - self.sx * c[kz];
        let cy = c[ky] - self.sy * c[kz];
        let mut u = cx * by - cy * bx;
        let mut v = ax * cy - ay * cx;
        let mut w = bx * ay - by * ax;
        if u == 0.0 || v == 0.0 || w == 0.0 {
            // Exactly on an edge in single precision: decide it in double, as the paper does.
            let d =
                |p: f32, q: f32, r: f32, s: f32| (p as f64 * q as f64 - r as f64 * s as f64) as f32;
            u = d(cx, by, cy, bx);
            v = d(ax, cy, ay, cx);
            w = d(bx, ay, by, ax);
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let (az, bz, cz) = (self.sz * a[kz], self.sz * b[kz], self.sz * c[kz]);
        let t_scaled = u * az + v * bz + w * cz;
        let inv = 1.0 / det;
        let t = t_scaled * inv;
        if !(t >= tmin && t <= tmax) {
            return None;
        }
        Some(TriangleHit {
            t,
            lambda: [u * inv, v * inv, w * inv],
        })
    }
}

/// The geometric normal `(b - a) x (c - a)` (Embree's convention for triangle `(a, b, c)`),
/// computed in double precision and rounded.
pub fn normal(a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
    let n: DVec3 = (b - a).cross(c - a);
    n.as_vec3()
}

/// `t` and barycentric weights of the hit of a triangle the watertight test found, recomputed
/// in double precision from the same single-precision data (the watertight test decides
/// *whether*; this says *where* as exactly as the data allow, which matters at grazing
/// incidence). The weights are clamped into the triangle, as the watertight test has already
/// placed the hit there. `None` for a degenerate triangle.
pub fn refine(origin: Vec3, dir: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Option<(f64, [f64; 3])> {
    let (o, d) = (origin.as_dvec3(), dir.as_dvec3());
    let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let l1 = s.dot(p) * inv;
    let q = s.cross(e1);
    let l2 = d.dot(q) * inv;
    let t = e2.dot(q) * inv;
    let (l1, l2) = (l1.clamp(0.0, 1.0), l2.clamp(0.0, 1.0));
    let l0 = (1.0 - l1 - l2).max(0.0);
    let sum = l0 + l1 + l2;
    Some((t, [l0 / sum, l1 / sum, l2 / sum]))
}
