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

impl WatertightRay {
    /// Vertex `p` in the ray's sheared frame: `[x, y, z]`, the same values (same operations on
    /// the same operands) as [`Self::intersect`] computes for each of a triangle's vertices,
    /// so that a vertex shared by several triangles is transformed once.
    #[inline]
    pub fn frame(&self, p: Vec3) -> [f64; 3] {
        self.frame_at(p, self.axes())
    }

    /// The ray's axes `[kx, ky, kz]`: the dominant one last.
    #[inline]
    pub fn axes(&self) -> [usize; 3] {
        [self.kx, self.ky, self.kz]
    }

    /// [`Self::frame`] with the ray's axes given: `axes` must be [`Self::axes`]. Called with
    /// constants, a loop over many vertices picks their components without indexing.
    #[inline(always)]
    pub fn frame_at(&self, p: Vec3, [kx, ky, kz]: [usize; 3]) -> [f64; 3] {
        debug_assert_eq!([kx, ky, kz], self.axes());
        // `(p - o)[k]` is `p[k] - o[k]`, component by component: the same values as
        // `intersect`'s `(p.as_dvec3() - o)[k]`.
        let (p, o) = ([p.x, p.y, p.z, 0.0], [self.o.x, self.o.y, self.o.z, 0.0]);
        let a = |k: usize| p[k & 3] as f64 - o[k & 3];
        let (ax, ay, az) = (a(kx), a(ky), a(kz));
        [ax - self.sx * az, ay - self.sy * az, self.sz * az]
    }

    /// [`Self::frame_at`] of `L` points at once, given as `p[axis][lane]`: the same values,
    /// `[x, y, z]` each by lane.
    #[inline(always)]
    pub fn frame_lanes<const L: usize>(
        &self,
        p: &[[f32; L]; 3],
        [kx, ky, kz]: [usize; 3],
    ) -> [[f64; L]; 3] {
        debug_assert_eq!([kx, ky, kz], self.axes());
        let o = [self.o.x, self.o.y, self.o.z];
        let (px, py, pz) = (&p[kx], &p[ky], &p[kz]);
        let (ox, oy, oz) = (o[kx], o[ky], o[kz]);
        let mut f = [[0.0; L]; 3];
        for l in 0..L {
            let (ax, ay, az) = (px[l] as f64 - ox, py[l] as f64 - oy, pz[l] as f64 - oz);
            f[0][l] = ax - self.sx * az;
            f[1][l] = ay - self.sy * az;
            f[2][l] = self.sz * az;
        }
        f
    }
}

/// [`WatertightRay::intersect`] for triangle `(a, b, c)` given by its vertices in the ray's
/// frame ([`WatertightRay::frame`]): the same operations in the same order, so the same answer,
/// bit for bit.
#[inline]
pub fn intersect_framed(
    [ax, ay, az]: [f64; 3],
    [bx, by, bz]: [f64; 3],
    [cx, cy, cz]: [f64; 3],
    tmin: f32,
    tmax: f32,
) -> Option<TriangleHit> {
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
    line_plane(o, d, p.map(|v| v.as_dvec3()))
}

/// [`plane_hit`] for a triangle given in double precision (Möller–Trumbore without the inside
/// test).
pub fn line_plane(o: DVec3, d: DVec3, [a, b, c]: [DVec3; 3]) -> Option<(f64, [f64; 3])> {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn xorshift(seed: u64) -> impl FnMut() -> f32 {
        let mut state = seed;
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    #[test]
    fn hits_where_the_ray_meets_the_triangle_and_nowhere_else() {
        let (a, b, c) = (Vec3::ZERO, Vec3::X, Vec3::Y);
        let ray = WatertightRay::new(Vec3::new(0.25, 0.25, 2.0), -Vec3::Z);
        let hit = ray.intersect(a, b, c, 0.0, f32::INFINITY).unwrap();
        assert_eq!(hit.t, 2.0);
        assert_eq!(hit.lambda, [0.5, 0.25, 0.25]);
        // Double-sided: the other winding hits too, with its own weights.
        let back = ray.intersect(a, c, b, 0.0, f32::INFINITY).unwrap();
        assert_eq!((back.t, back.lambda), (2.0, [0.5, 0.25, 0.25]));
        // Outside the triangle, behind the origin, or beyond tmax: no hit.
        let off = WatertightRay::new(Vec3::new(0.75, 0.75, 2.0), -Vec3::Z);
        assert_eq!(off.intersect(a, b, c, 0.0, f32::INFINITY), None);
        assert_eq!(ray.intersect(a, b, c, 0.0, 1.5), None);
        assert_eq!(ray.intersect(a, b, c, 2.5, 10.0), None);
        let away = WatertightRay::new(Vec3::new(0.25, 0.25, 2.0), Vec3::Z);
        assert_eq!(away.intersect(a, b, c, 0.0, f32::INFINITY), None);
        // A ray in the triangle's plane: no hit (det = 0), whatever its direction.
        let grazing = WatertightRay::new(Vec3::new(-1.0, 0.25, 0.0), Vec3::X);
        assert_eq!(grazing.intersect(a, b, c, 0.0, f32::INFINITY), None);
    }

    /// Rays aimed at single-precision points of a shared edge or vertex hit at least one of the
    /// triangles that share it, from every direction: no cracks.
    #[test]
    fn rays_through_shared_edges_and_vertices_hit_a_neighbour() {
        let mut r = xorshift(0x2545_f491_4f6c_dd1d);
        for _ in 0..20_000 {
            let mut p = || Vec3::new(r() * 2.0 - 1.0, r() * 2.0 - 1.0, r() * 0.2 - 0.1);
            // A fan of four triangles around `centre`, its corners spread so that no angle at
            // the centre nears 180 degrees (the fan folds in no view of a steep ray): the edges
            // centre-corner[k] are shared.
            let centre = p();
            let corners = [0, 1, 2, 3].map(|k| {
                let angle = (k as f32 + (r() - 0.5) * 0.4) * std::f32::consts::FRAC_PI_2;
                let radius = 2.0 + r();
                centre + Vec3::new(angle.cos() * radius, angle.sin() * radius, r() * 0.2 - 0.1)
            });
            let s = r();
            let k = (r() * 4.0) as usize % 4;
            let target = if r() < 0.2 {
                centre
            } else {
                centre + (corners[k] - centre) * s
            };
            let o = target + Vec3::new(r() - 0.5, r() - 0.5, 1.0 + r()) * 3.0;
            let ray = WatertightRay::new(o, target - o);
            let hits = (0..4)
                .filter(|&j| {
                    let (a, b) = (corners[j], corners[(j + 1) % 4]);
                    ray.intersect(centre, a, b, 0.0, f32::INFINITY).is_some()
                })
                .count();
            assert!(
                hits >= 1,
                "ray from {o} to {target} slipped through the fan"
            );
        }
    }

    #[test]
    fn refine_places_the_hit_on_the_plane_in_double_precision() {
        let (a, b, c) = (
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        );
        let o = Vec3::new(1.0, 1.0, 1.0);
        let (t, l) = refine(o, -o, a, b, c).unwrap();
        assert!((t - 2.0 / 3.0).abs() < 1e-15, "{t}");
        assert!(l.iter().all(|w| (w - 1.0 / 3.0).abs() < 1e-15), "{l:?}");
        assert_eq!(
            plane_hit(o.as_dvec3(), DVec3::X, [a, b, c]).map(|h| h.0),
            Some(-2.0)
        );
        assert_eq!(refine(o, Vec3::new(1.0, -1.0, 0.0), a, b, c), None);
        assert_eq!(refine(o, -o, a, a, c), None);
    }
}
