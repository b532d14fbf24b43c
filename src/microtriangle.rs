//! The ray–microtriangle test: Woop, Benthin & Wald, "Watertight Ray/Triangle Intersection"
//! (JCGT 2013). Rays through a shared edge or vertex hit at least one of the triangles that
//! share it, with no epsilons, which is what keeps the walk from leaking between cells.

use glam::{DVec3, Vec3};

/// A ray prepared for the watertight test: its dominant axis and shear.
///
/// The test runs in double precision on the single-precision vertices. The edge function of an
/// edge depends only on its two vertices and the ray, computed the same way for both triangles
/// that share it, so the test stays watertight; double precision keeps it right for rays at
/// grazing incidence too, where single-precision edge functions are rounding noise (a ray
/// 0.01 degree off a microtriangle's plane, 1 unit away, was seen to miss an interior point).
#[derive(Debug, Clone, Copy)]
pub struct WatertightRay {
    /// The ray's origin.
    pub origin: Vec3,
    o: DVec3,
    kx: usize,
    ky: usize,
    kz: usize,
    sx: f64,
    sy: f64,
    sz: f64,
}

/// A hit of a microtriangle: `t` and the barycentric weights of its three vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleHit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Barycentric weights of the hit in the microtriangle.
    pub lambda: [f32; 3],
}

impl WatertightRay {
    /// Prepares `origin + t dir`. `dir` must be finite and non-zero.
    pub fn new(origin: Vec3, dir: Vec3) -> WatertightRay {
        let d = dir.as_dvec3();
        let a = d.abs();
        let kz = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        WatertightRay {
            origin,
            o: origin.as_dvec3(),
            kx,
            ky,
            kz,
            sx: d[kx] / d[kz],
            sy: d[ky] / d[kz],
            sz: 1.0 / d[kz],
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
        let (a, b, c) = (
            a.as_dvec3() - self.o,
            b.as_dvec3() - self.o,
            c.as_dvec3() - self.o,
        );
        let ax = a[kx] - self.sx * a[kz];
        let ay = a[ky] - self.sy * a[kz];
        let bx = b[kx] - self.sx * b[kz];
        let by = b[ky] - self.sy * b[kz];
        let cx = c[kx] - self.sx * c[kz];
        let cy = c[ky] - self.sy * c[kz];
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let (az, bz, cz) = (self.sz * a[kz], self.sz * b[kz], self.sz * c[kz]);
        let inv = 1.0 / det;
        let t = ((u * az + v * bz + w * cz) * inv) as f32;
        if !(t >= tmin && t <= tmax) {
            return None;
        }
        Some(TriangleHit {
            t,
            lambda: [(u * inv) as f32, (v * inv) as f32, (w * inv) as f32],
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
    let (t, [_, l1, l2]) = plane_hit(origin.as_dvec3(), dir.as_dvec3(), [a, b, c])?;
    let (l1, l2) = (l1.clamp(0.0, 1.0), l2.clamp(0.0, 1.0));
    let l0 = (1.0 - l1 - l2).max(0.0);
    let sum = l0 + l1 + l2;
    Some((t, [l0 / sum, l1 / sum, l2 / sum]))
}

/// Where the line `o + t d` meets the plane of the triangle `p`, in double precision: `t` and
/// the point's barycentric weights, not clamped (outside the triangle some are negative).
/// `None` for a line parallel to the plane or a degenerate triangle.
pub fn plane_hit(o: DVec3, d: DVec3, p: [Vec3; 3]) -> Option<(f64, [f64; 3])> {
    let [a, b, c] = p.map(|v| v.as_dvec3());
    let (e1, e2) = (b - a, c - a);
    let q = d.cross(e2);
    let det = e1.dot(q);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let l1 = s.dot(q) * inv;
    let r = s.cross(e1);
    let l2 = d.dot(r) * inv;
    let t = e2.dot(r) * inv;
    Some((t, [1.0 - l1 - l2, l1, l2]))
}
