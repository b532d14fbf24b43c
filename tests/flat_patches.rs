//! Patches of constant height are traced exactly: the walk finds the microtriangle the
//! double-precision brute force over every microtriangle finds (the same test on the same
//! single-precision vertices), for rays starting on the surface and rays grazing it, where the
//! flat triangle through a patch's rounded corners and its microtriangles differ by rounding.

use std::sync::Arc;

use glam::Vec3;
use microwalk::displacement::{Builtin, Constant, Displacement};
use microwalk::embree::{Device, Ray};
use microwalk::lab::compare::{walk_cell, walk_scene};
use microwalk::lab::rays::{random_base_sample, random_unit};
use microwalk::lab::scenes;
use microwalk::lab::stress::brute_force;
use microwalk::mesh::DisplacedMesh;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The walk's answer for `ray` equals the brute force's over all base triangles: the same hit
/// or miss, microtriangle and `t`.
fn agree<D: Displacement>(mesh: &DisplacedMesh<D>, scene: &microwalk::embree::Scene, ray: &Ray) {
    let walk = scene.intersect1(ray).map(|h| {
        let (prim, cell) = walk_cell(mesh, &h);
        (prim, cell, h.t)
    });
    let exact = (0..mesh.triangle_count() as u32)
        .filter_map(|prim| brute_force(mesh, prim, ray))
        .min_by(|a, b| a.t.total_cmp(&b.t))
        .map(|h| (h.prim, h.cell, h.t));
    assert_eq!(walk, exact, "{ray:?}");
}

/// Rays of the vase at N = 32 (seed 2027 of `rays::random_rays`) that the walk answered wrongly
/// in flat patches (its foot, neck and floor): starting on the surface, it hit the flat triangle
/// through the patch's corners at `t` about 1e-8 where no microtriangle is (one of them with the
/// microtriangles' own hit 2.3 further on), and passing a silhouette within rounding.
#[test]
fn vase_rays_in_flat_patches() {
    let bits: [([u32; 3], [u32; 3]); 7] = [
        (
            [0xbd0a366a, 0x3e4e4e28, 0x3fc1eaf4],
            [0xbec74c1b, 0xbcbd3072, 0x3f6bbc45],
        ),
        (
            [0x3dae9a1a, 0x3e1681de, 0x3faaa287],
            [0xbf2a3fb4, 0x3e0315d7, 0xbf3c5ab9],
        ),
        (
            [0x3e1c77e6, 0x3dd29c9d, 0x3fb1e7e9],
            [0xbedb21c2, 0xbf32843b, 0xbf132f20],
        ),
        (
            [0xbe13539e, 0xbe38deaa, 0x3f7bcea8],
            [0x3eefe289, 0x3f430c73, 0xbee4f626],
        ),
        (
            [0x3e76647a, 0x3d16dbae, 0x3d71e3da],
            [0xbf78bd28, 0x3ce48a84, 0x3e7076f6],
        ),
        (
            [0x3eb74a78, 0x3f871121, 0x3f7305a9],
            [0xbee40c40, 0xbf490134, 0x3edc49a6],
        ),
        (
            [0x3dc3a5f0, 0xbe13a53e, 0x3fad079a],
            [0x3f258d21, 0x3ef7e252, 0xbf16e34c],
        ),
    ];
    let spec = scenes::builtin("vase").unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 32, spec.displacement).unwrap());
    let device = Device::new().unwrap();
    let scene = walk_scene(&device, &mesh).unwrap();
    for (o, d) in bits {
        let v = |b: [u32; 3]| Vec3::from_array(b.map(f32::from_bits));
        agree(&mesh, &scene, &Ray::new(v(o), v(d)));
    }
}

/// A triangle with tilted normals at constant height (every patch flat), at several `N`: rays
/// from points of the surface (computed in single precision, so a hair off it) in random
/// directions, and rays grazing it within a degree.
#[test]
fn constant_height_on_and_along_the_surface() {
    let device = Device::new().unwrap();
    for (k, n) in [1u32, 5, 16, 64].into_iter().enumerate() {
        let spec = scenes::builtin("triangle").unwrap();
        let d = Builtin::Constant(Constant(0.03));
        let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, d).unwrap());
        let scene = walk_scene(&device, &mesh).unwrap();
        let mut rng = Pcg64Mcg::seed_from_u64(40 + k as u64);
        for i in 0..4000 {
            let (_, p, nrm) = random_base_sample(&mesh, &mut rng);
            let on = p + nrm * 0.03;
            let ray = if i % 2 == 0 {
                Ray::new(on, random_unit(&mut rng))
            } else {
                let along = random_unit(&mut rng).cross(nrm).normalize();
                let angle = rng.random_range(-1.0f32..1.0).to_radians();
                let dir = along * angle.cos() + nrm.normalize() * angle.sin();
                Ray::new(on - dir * rng.random_range(0.05f32..0.5), dir)
            };
            agree(&mesh, &scene, &ray);
        }
    }
}

/// `compare` judges the rays on which the walk and `pretess` disagree by the brute force: on
/// the vase, whose foot, neck and floor are flat and a third of whose rays start on the
/// surface, the walk is never wrong.
#[test]
fn compare_judges_disagreements_by_the_brute_force() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("vase").unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 8, spec.displacement).unwrap());
    let a = microwalk::lab::compare::compare(&device, mesh, 20_000, 2027).unwrap();
    eprintln!("{a:?}");
    assert!(a.both_hit > 10_000, "{a:?}");
    assert_eq!(a.unjudged, 0, "{a:?}");
    assert_eq!(a.walk_wrong, 0, "{a:?}");
    assert!(a.judged >= a.hit_mismatch, "{a:?}");
    assert!(a.judged >= a.pretess_wrong, "{a:?}");
}
