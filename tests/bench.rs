//! The bench's methods trace the same surface: Embree's grid primitive, laid out by
//! `lab::grid_prim`, holds exactly `pretess`'s microtriangles (seeded random rays from outside,
//! grazing and from inside the shell, both in Embree's robust mode; N = 1, 2, 3, 7, 16, 33).

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::ffi;
use microwalk::lab::compare::{self, Agreement};
use microwalk::lab::{grid_prim, rays, scenes};
use microwalk::mesh::DisplacedMesh;

const RAYS: usize = 50_000;

fn grid_against_pretess(scene: &str, n: u32, seed: u64) -> Agreement {
    let spec = scenes::builtin(scene).unwrap();
    let device = Device::new().unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement).unwrap());
    let grid = grid_prim::scene(&device, &mesh, 1 << 30, ffi::RTC_SCENE_FLAG_ROBUST).unwrap();
    let pre = compare::pretess_scene(&device, &mesh, 1 << 30).unwrap();
    let rays = rays::random_rays(&mesh, RAYS, seed);
    let locate = |h: &microwalk::embree::Hit| grid_prim::locate(h.prim_id, h.u, h.v, n);
    compare::agreement_with(&mesh, &grid, &locate, &pre, &rays, compare::diagonal(&mesh))
}

#[test]
fn grid_primitive_holds_exactly_the_microtriangles_of_pretess() {
    for scene in ["triangle", "terrain", "sphere"] {
        for (k, n) in [1u32, 2, 3, 7, 16, 33].into_iter().enumerate() {
            let a = grid_against_pretess(scene, n, 11 + k as u64);
            let case = format!("{scene} N={n}: {a:?}");
            assert_eq!(a.rays, RAYS as u64);
            assert!(a.both_hit > RAYS as u64 / 3, "too few hits: {case}");
            assert_eq!(a.hit_mismatch, 0, "hit/miss differs: {case}");
            assert_eq!(
                a.different_microtriangle_far, 0,
                "another cell at another t: {case}"
            );
            // Ties on shared edges only: at least 99.9% of the hits on the same cell.
            assert!(a.same_microtriangle * 1000 >= a.both_hit * 999, "{case}");
            // Same triangles, same vertex order, single-precision t from a differently
            // organised test: as close to the exact t as pretess is.
            let d = a.scene_diagonal;
            assert!(a.max_abs_t_err_non_grazing <= 2e-6 * d, "{case}");
            assert!(
                a.max_walk_t_err_vs_f64 <= 2.0 * a.max_pretess_t_err_vs_f64 + 1e-6 * d,
                "{case}"
            );
        }
    }
}
