//! Triangles whose walls twist by more than rounding over the triangle's height range but not
//! over any one patch's (most of the terrain at N = 64) take the walk, and it stays exact: every
//! ray's answer is the double-precision brute force's over every microtriangle.

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{diagonal, walk_scene};
use microwalk::lab::rays::random_rays;
use microwalk::lab::scenes;
use microwalk::lab::stress::brute_force;
use microwalk::mesh::DisplacedMesh;

/// The terrain at N = 64 with its default patches re-cut to one a side.
fn whole_again(spec: &scenes::SceneSpec) -> DisplacedMesh<microwalk::displacement::Builtin> {
    DisplacedMesh::new(spec.mesh.clone(), 64, spec.displacement.clone())
        .unwrap()
        .with_patches(1)
        .unwrap()
}

#[test]
fn terrain_walks_where_each_patch_bounds_the_twist_and_agrees_with_the_brute_force() {
    let spec = scenes::builtin("terrain").unwrap();
    let mesh = DisplacedMesh::new(spec.mesh.clone(), 64, spec.displacement.clone()).unwrap();
    let whole = whole_again(&spec);
    let (s, w) = (mesh.stats(), whole.stats());
    // Routes follow the patches a mesh has, not the ones it had: one patch a side from the
    // start gives the same routes as re-cutting the default patches.
    let direct = DisplacedMesh::builder(spec.mesh.clone(), spec.displacement.clone())
        .resolution(64)
        .patches(1)
        .build()
        .unwrap();
    assert_eq!(direct.stats(), w);
    let back = whole_again(&spec).with_patches(8).unwrap();
    assert_eq!(back.stats(), s);
    // With one patch a side the twist is bounded by the triangle's range: more triangles
    // take the general route.
    assert!(s.walk > w.walk, "{s:?} vs one patch a side {w:?}");
    assert!(s.walk > s.triangles / 2, "{s:?}");
    let mesh = Arc::new(mesh);
    let device = Device::new().unwrap();
    let scene = walk_scene(&device, &mesh).unwrap();
    let tol = 1e-6 * diagonal(&mesh);
    for ray in random_rays(&mesh, 3000, 64) {
        let walk = scene.intersect1(&ray).map(|h| h.t);
        let exact = (0..mesh.triangle_count() as u32)
            .filter_map(|prim| brute_force(&*mesh, prim, &ray))
            .map(|h| h.t)
            .min_by(f32::total_cmp);
        let len = ray.dir.as_dvec3().length();
        let same = match (walk, exact) {
            (None, None) => true,
            (Some(a), Some(b)) => (a as f64 - b as f64).abs() * len <= tol,
            _ => false,
        };
        assert!(same, "{ray:?}: walk {walk:?}, brute force {exact:?}");
    }
}
