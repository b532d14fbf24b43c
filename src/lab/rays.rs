//! Seeded random rays for comparing methods: from outside at the surface, grazing it, and from
//! inside the shell and the object; and the diffuse bounce rays of a path tracer.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::displacement::Displacement;
use crate::embree::{Hit, Ray};
use crate::mesh::DisplacedMesh;

/// A point of the base mesh: random triangle, uniform barycentrics. Returns the base point,
/// the blended unit normal and the triangle's height bounds.
fn random_base_point<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    rng: &mut Pcg64Mcg,
) -> (Vec3, Vec3, [f32; 2]) {
    let (prim, p, n) = random_base_sample(mesh, rng);
    (p, n.normalize(), mesh.info(prim).bounds)
}

/// A uniformly random point of a random base triangle: the triangle, its base point and its
/// blended (unnormalised) normal.
pub fn random_base_sample<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    rng: &mut Pcg64Mcg,
) -> (u32, Vec3, Vec3) {
    let prim = rng.random_range(0..mesh.triangle_count()) as u32;
    let (mut a, mut b): (f32, f32) = (rng.random(), rng.random());
    if a + b > 1.0 {
        (a, b) = (1.0 - a, 1.0 - b);
    }
    let c = [0, 1, 2].map(|l| mesh.corner(prim, l));
    let p = c[0].0 * (1.0 - a - b) + c[1].0 * a + c[2].0 * b;
    let n = c[0].1 * (1.0 - a - b) + c[1].1 * a + c[2].1 * b;
    (prim, p, n)
}

/// A uniformly random unit vector.
pub fn random_unit(rng: &mut Pcg64Mcg) -> Vec3 {
    loop {
        let v = Vec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let l = v.length_squared();
        if l > 1e-4 && l <= 1.0 {
            return v / l.sqrt();
        }
    }
}

/// The bounding sphere (centre, radius) of the mesh's base vertices.
pub fn bounding_sphere<D: Displacement>(mesh: &DisplacedMesh<D>) -> (Vec3, f32) {
    let (lo, hi) = mesh
        .positions()
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), p| {
            (l.min(*p), h.max(*p))
        });
    ((lo + hi) * 0.5, ((hi - lo) * 0.5).length())
}

/// `count` rays, deterministic in `seed`: 40% from outside aimed at the surface, 30% grazing
/// (within 5 degrees of the base surface), 30% starting inside the shell in random directions
/// (where the displacement is constant over a triangle, its shell is one height and these
/// start on the surface, up to rounding: as a renderer's rays leaving a hit without an offset
/// do, and `compare` judges them by the brute force where the methods disagree).
pub fn random_rays<D: Displacement>(mesh: &DisplacedMesh<D>, count: usize, seed: u64) -> Vec<Ray> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let (centre, radius) = bounding_sphere(mesh);
    let radius = radius.max(1e-30);
    (0..count)
        .map(|i| {
            let (p, n, [lo, hi]) = random_base_point(mesh, &mut rng);
            let h = rng.random_range(lo..=hi);
            let on_surface = p + n * h;
            match i % 10 {
                0..=3 => {
                    let origin = centre + random_unit(&mut rng) * (2.0 * radius);
                    Ray::new(origin, on_surface - origin)
                }
                4..=6 => {
                    let t = (random_unit(&mut rng) - n * n.dot(random_unit(&mut rng)))
                        .cross(n)
                        .normalize_or(n.any_orthonormal_vector());
                    let angle = rng.random_range(-5.0f32..5.0).to_radians();
                    let dir = t * angle.cos() + n * angle.sin();
                    let back = rng.random_range(0.05..0.6) * radius;
                    Ray::new(on_surface - dir * back, dir)
                }
                _ => Ray::new(on_surface, random_unit(&mut rng)),
            }
        })
        .collect()
}

/// The bounce rays of a path tracer's first diffuse bounce: for each ray of `primary` that hits
/// (`hits`, one per ray), one ray from the hit point in a cosine-distributed direction about
/// the geometric normal turned to face the incoming ray, deterministic in `seed`. The origin is
/// the hit point computed in double precision, moved off the surface along that normal by 8
/// ulps of `|p|∞ + t |d|` (the size of the rounding in a single-precision hit point), so it
/// starts on the side the ray came from. Rays that miss have no bounce.
pub fn diffuse_bounces(primary: &[Ray], hits: &[Option<Hit>], seed: u64) -> Vec<Ray> {
    assert_eq!(primary.len(), hits.len());
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    primary
        .iter()
        .zip(hits)
        .filter_map(|(ray, hit)| {
            let hit = hit.as_ref()?;
            let ng = hit.ng.as_dvec3();
            let len = ng.length();
            if !(len > 0.0 && len.is_finite() && hit.t.is_finite()) {
                return None;
            }
            let d = ray.dir.as_dvec3();
            let n = if ng.dot(d) > 0.0 { -ng / len } else { ng / len };
            let p = ray.origin.as_dvec3() + d * hit.t as f64;
            let scale = p.abs().max_element() + hit.t.abs() as f64 * d.length();
            let origin = (p + n * (8.0 * f32::EPSILON as f64 * scale)).as_vec3();
            // Cosine-distributed about n (Malley's method: a uniform disk point lifted).
            let (u1, u2): (f64, f64) = (rng.random(), rng.random());
            let (r, phi) = (u1.sqrt(), 2.0 * std::f64::consts::PI * u2);
            let (t, b) = n.any_orthonormal_pair();
            let dir = t * (r * phi.cos()) + b * (r * phi.sin()) + n * (1.0 - u1).max(0.0).sqrt();
            Some(Ray::new(origin, dir.as_vec3()))
        })
        .collect()
}
