//! The walk finds the same microtriangles as `pretess` (the same microtriangles as plain Embree
//! triangles in robust mode), on every built-in scene, at N = 1, 2, 3, 7, 16, 64, over 100,000
//! seeded rays per case: from outside, grazing, and from inside the shell.

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{Agreement, compare};
use microwalk::lab::scenes;
use microwalk::mesh::DisplacedMesh;

const RAYS: usize = 100_000;
const NS: [u32; 6] = [1, 2, 3, 7, 16, 64];

fn check(scene: &str, n: u32, seed: u64) -> Agreement {
    check_spec(scene, scenes::builtin(scene).unwrap(), n, seed)
}

fn check_spec(scene: &str, spec: scenes::SceneSpec, n: u32, seed: u64) -> Agreement {
    let mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement).unwrap();
    check_mesh(scene, mesh, seed)
}

fn check_mesh<D: microwalk::displacement::Displacement>(
    scene: &str,
    mesh: DisplacedMesh<D>,
    seed: u64,
) -> Agreement {
    let device = Device::new().unwrap();
    let n = mesh.n();
    let a = compare(&device, Arc::new(mesh), RAYS, seed).unwrap();
    let case = format!("{scene} N={n} seed={seed}: {a:?}");
    assert_eq!(a.rays, RAYS as u64);
    assert_eq!(a.both_hit + a.both_miss + a.hit_mismatch, a.rays, "{case}");
    assert!(
        a.both_hit > RAYS as u64 / 3,
        "too few hits to say anything: {case}"
    );
    // At most 1 in 100,000 rays where one method hits and the other misses.
    assert!(a.hit_mismatch * 100_000 <= a.rays, "hit mismatch: {case}");
    // Every ray where the two disagree is judged by the double-precision brute force, and the
    // walk is never the one that is wrong.
    assert_eq!(a.unjudged, 0, "disagreements left unjudged: {case}");
    assert_eq!(
        a.walk_wrong, 0,
        "the walk differs from the brute force: {case}"
    );
    // A different microtriangle only on a shared edge, where both t agree to 1e-6 of the scene
    // diagonal. Such ties are decided by single-precision rounding in each method: a hit within
    // about 1e-6 (in barycentric units) of a grid line may go to either cell, which at N = 64 is
    // about 2e-4 of the hits (3 line families x 64 lines x 2e-6); so the same microtriangle for
    // at least 99.95% of the rays both hit, and all the others ties.
    assert_eq!(
        a.different_microtriangle_far, 0,
        "different microtriangle at another t: {case}"
    );
    assert!(
        a.same_microtriangle as f64 >= 0.9995 * a.both_hit as f64,
        "microtriangle: {case}"
    );
    // t within 1e-5 of the scene diagonal of the exact (double precision) intersection of the
    // same microtriangle, and of pretess's t wherever single precision is well conditioned
    // (incidence above 0.57 degrees); at more grazing incidence Embree's own f32 t drifts
    // further (see max_pretess_t_err_vs_f64), so there the bound is 1e-4.
    let tol = 1e-5 * a.scene_diagonal;
    assert!(a.max_walk_t_err_vs_f64 <= tol, "walk t vs f64: {case}");
    assert!(a.max_abs_t_err_non_grazing <= tol, "t vs pretess: {case}");
    assert!(
        a.max_abs_t_err <= 10.0 * tol,
        "t vs pretess at grazing incidence: {case}"
    );
    a
}

#[test]
fn triangle_agrees_with_pretess() {
    for (k, n) in NS.into_iter().enumerate() {
        check("triangle", n, 100 + k as u64);
    }
}

#[test]
fn terrain_agrees_with_pretess() {
    for (k, n) in NS.into_iter().enumerate() {
        check("terrain", n, 200 + k as u64);
    }
}

#[test]
fn sphere_agrees_with_pretess() {
    for (k, n) in NS.into_iter().enumerate() {
        check("sphere", n, 300 + k as u64);
    }
}

/// Patches of more than `patch::LEAF_CELLS` cells a side are walked through the hierarchy of
/// their sub-triangles: the same microtriangles, on smaller meshes so that pretess fits.
#[test]
fn hierarchy_agrees_with_pretess() {
    // Patches per side: 8 (16 at N = 1024, as many as leave patches that split only within the
    // levels whose bounds are cached; the automatic choice gives these small meshes patches of
    // 8 cells, which do not split), or 8 at N = 1024, so that patches of 128 cells a side split
    // below them.
    let cases = [
        ("terrain(4)", scenes::terrain(4), 256, 8, false),
        ("terrain(2)", scenes::terrain(2), 1024, 8, true),
        ("sphere(1)", scenes::sphere(1), 256, 8, false),
        ("sphere(0)", scenes::sphere(0), 512, 8, false),
        (
            "triangle",
            scenes::builtin("triangle").unwrap(),
            1024,
            16,
            false,
        ),
    ];
    for (k, (name, spec, n, patches, deep)) in cases.into_iter().enumerate() {
        let mesh = DisplacedMesh::builder(spec.mesh, spec.displacement)
            .resolution(n)
            .patches(patches)
            .build()
            .unwrap();
        let patch = mesh.patch(0);
        assert!(
            mesh.splits(&patch),
            "{name} N={n} does not exercise the hierarchy"
        );
        if deep {
            let child = patch.children()[0];
            let grandchild = child.children()[0];
            assert!(
                mesh.splits(&grandchild),
                "{name} N={n}: the third level's bounds are cached"
            );
        }
        check_mesh(name, mesh, 400 + k as u64);
    }
}
