//! The numerical stress suite at a reduced ray count: every case must have zero
//! leaks, zero mismatches against its reference and zero errors. The reference is the
//! double-precision brute force (the walk's own microtriangle test over every microtriangle):
//! on every ray in the grazing and along-the-normal cases, elsewhere where the walk and
//! `pretess` (Embree's single-precision triangles) disagree; `pretess`'s own disagreements with
//! it are counted, not failures. Single-ray reproductions of fixed walk bugs follow the cases.

use glam::Vec3;
use microwalk::embree::{Device, Ray};
use microwalk::grid::Cell;
use microwalk::lab::scenes;
use microwalk::lab::stress::{self, Bench, CaseResult, EMBREE_OFFSET};
use microwalk::mesh::DisplacedMesh;

const RAYS: usize = 1000;

fn case(name: &str) -> CaseResult {
    let device = Device::new().unwrap();
    let r = stress::run_case(&device, name, RAYS, 42).unwrap();
    let text = format!("{name}: {r:?}");
    assert!(r.rays > 0, "{text}");
    assert_eq!(r.leaks, 0, "leaks: {text}");
    assert_eq!(r.mismatches, 0, "mismatches: {text}");
    assert_eq!(r.errors, 0, "errors: {text}");
    r
}

#[test]
fn sphere_inside() {
    case("sphere-inside");
}

#[test]
fn origin_in_shell() {
    case("origin-in-shell");
}

#[test]
fn segment_ends_in_shell() {
    case("segment-ends-in-shell");
}

#[test]
fn scales() {
    case("scale-1e-4");
    case("scale-1e4");
}

#[test]
fn n1() {
    case("n1");
}

#[test]
fn n4096() {
    let r = case("n4096-triangle");
    assert_eq!(r.reference, "brute force");
    case("n4096-octahedron");
}

#[test]
fn large_displacement() {
    case("large-displacement");
}

#[test]
fn tilted_normals_equal_pretess() {
    let r = case("tilted-normals");
    // Folding and twisted shells among them take the general route.
    assert!(r.general > 0 && r.rays > 0, "{r:?}");
    case("thin-shell-tilted");
}

#[test]
fn folded_shells_and_normals_past_90_degrees() {
    for name in ["folded-shell", "normals-past-90"] {
        let r = case(name);
        assert_eq!(r.reference, "pretess");
        assert!(r.general > 0, "{name}: {r:?}");
    }
}

/// The real scan (fetched with npm: a machine that cannot fetch it fails here, saying why).
#[test]
fn scan_displaced() {
    let r = case("scan-displaced");
    assert!(r.general > 0, "{r:?}");
}

#[test]
fn bad_and_extreme_rays() {
    case("bad-rays");
    case("extreme-rays");
}

#[test]
fn bad_meshes() {
    let r = case("bad-meshes");
    assert!(r.rays >= 16, "{r:?}");
}

#[test]
fn occluded() {
    case("occluded");
}

#[test]
fn far_resolution_is_the_f32_limit() {
    let (n, spacing) = stress::far_resolution();
    // The radius-2 level-2 icosphere at (148376, 1234, -223423): coordinates up to 2^18, f32
    // spacing 2^-6 there, shortest base edge 0.55, so microtriangle edges of one spacing at
    // N = 35.
    assert_eq!(spacing, 2f32.powi(-6));
    assert_eq!(n, 35);
}

#[test]
fn sphere_far() {
    case("sphere-far");
    case("sphere-far-2x");
}

#[test]
fn vertices_and_edges() {
    for name in ["base-vertices-edges", "micro-vertices-edges"] {
        let r = case(name);
        // pretess leaks some of these rays (it is counted, not asserted).
        assert!(
            r.pretess_leaks.is_some() && r.pretess_mismatches.is_some(),
            "{r:?}"
        );
    }
}

#[test]
fn along_normal() {
    let r = case("along-normal");
    assert_eq!(r.reference, "brute force");
    assert!(r.pretess_mismatches.is_some(), "{r:?}");
}

#[test]
fn grazing() {
    for name in ["grazing-terrain", "grazing-sphere"] {
        let r = case(name);
        assert_eq!(r.reference, "brute force");
        assert!(r.pretess_mismatches.is_some(), "{r:?}");
    }
}

fn ray(o: [u32; 3], d: [u32; 3]) -> Ray {
    Ray::new(
        Vec3::from_array(o.map(f32::from_bits)),
        Vec3::from_array(d.map(f32::from_bits)),
    )
}

/// The walk's answer for `ray` must be the brute force's: same base triangle and cell, same t
/// (a shared edge or vertex may go to either side at the same t); with `must_hit`, it must hit.
/// Returns the brute force's hit.
fn walk_is_exact(
    mesh: DisplacedMesh<microwalk::displacement::Builtin>,
    ray: Ray,
    must_hit: bool,
) -> Option<stress::RefHit> {
    let device = Device::new().unwrap();
    let b = Bench::new(&device, mesh, true).unwrap().exact();
    let shot = stress::Shot { ray, must_hit };
    let f = b.failures(&[shot]);
    assert!(
        f.is_empty(),
        "walk {:?} vs brute force {:?}",
        f[0].1,
        f[0].2
    );
    let exact = b.brute_force(&ray);
    assert!(exact.is_some() || !must_hit);
    exact
}

#[test]
fn repro_far_offset_leak() {
    // From inside the radius-2 sphere at Embree's offset, N = 8: pretess hits base triangle
    // 102, cell (4, 1, 2) lower, at t = 2.834619; the walk (also called directly, without
    // Embree) misses. Shells are padded by ~1e-5 of the patch size, but the displaced points are
    // f32 values rounded by up to 2^-7 there, so microtriangles stick out of their shells.
    let mesh = stress::sphere_mesh(2, 2.0, EMBREE_OFFSET, 8).unwrap();
    walk_is_exact(
        mesh,
        ray(
            [0x4810e617, 0x449a66ce, 0xc85a2feb],
            [0xbf007ed5, 0xbe97e6cb, 0x3f4ffb54],
        ),
        true,
    );
}

#[test]
fn repro_shared_edge_leak() {
    // The unit fbm sphere at N = 16; the ray from near the centre aimed exactly at a displaced
    // grid point of a shared base edge (t = 1): pretess hits base triangle 69, cell (0, 0, 14)
    // upper at t = 1; the walk misses (the watertight test itself hits base triangle 71's cell
    // 254).
    let mesh = stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16).unwrap();
    walk_is_exact(
        mesh,
        ray(
            [0x39bd0049, 0x3b4e90e1, 0x3c75d7d4],
            [0xbe7db530, 0x3f683a52, 0x3ebdfbb3],
        ),
        true,
    );
}

#[test]
fn repro_exit_at_a_tied_vertex() {
    // The unit fbm sphere at N = 16; from inside, aimed exactly at the displaced grid point
    // (0, 1, 15) of base triangle 871, on its edge shared with 870, the ray nearly in the wall
    // over that edge. In 871 it leaves the shell through that wall at t = 0.9999991, in the
    // cell (0, 1, 14) it entered, and the walk stopped there; but rounding puts the displaced
    // point off its grid line, and the ray hits the neighbouring cell (0, 0, 14) upper at t = 1
    // (870's walk, entering there, hits nothing). The vertex's side test is within rounding of
    // zero: every cell around it is tested.
    let mesh = stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16).unwrap();
    let hit = walk_is_exact(
        mesh,
        ray(
            [0xbd590c74, 0x3bfa3300, 0xbde14a1c],
            [0x3f641c1d, 0xbec6a3db, 0xbe8bba5c],
        ),
        true,
    )
    .unwrap();
    assert_eq!(hit.prim, 871, "{hit:?}");
}

#[test]
fn repro_shell_missed_at_a_corner() {
    // The unit fbm sphere at N = 16; from inside, aimed exactly at a displaced base vertex: the
    // ray hits base triangle 236's corner cell (0, 15, 0) lower at t = 1, but passes outside
    // that patch's shell (exact through its corner lines) by rounding, so it was never walked.
    // Crossings within rounding of a face's edges now count.
    let mesh = stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16).unwrap();
    let hit = walk_is_exact(
        mesh,
        ray(
            [0xbd16cfa4, 0xbbddef0d, 0x3c3d8f37],
            [0xbf438dc2, 0x3eb899a1, 0xbf09ff7f],
        ),
        true,
    )
    .unwrap();
    assert_eq!(hit.prim, 236, "{hit:?}");
}

#[test]
fn repro_along_normal_leak() {
    // The unit sphere at N = 16; origin base - 0.5 n of a grid vertex, direction its normal n
    // (= 2 origin: the ray runs along the radial line): pretess hits base triangle 589, cell
    // (4, 11, 0) lower, at t = 0.523; the walk missed. The ray lies in every wall through the
    // vertex, so no side test can say which cell around it the ray is in: its side test is a
    // tie, and every cell around it is tested.
    let mesh = stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16).unwrap();
    walk_is_exact(
        mesh,
        ray(
            [0x3e3de5de, 0x3e89dc38, 0xbec0f15b],
            [0x3ebde5de, 0x3f09dc38, 0xbf40f15b],
        ),
        true,
    );
}

#[test]
fn repro_grazing_terrain() {
    // Terrain at N = 16, a ray within 0.01 degree of a microtriangle: pretess hits base
    // triangle 1999, cell (0, 3, 11) upper at t = 1.1456. The walk once reported base triangle
    // 1996 at t = 1.1956 (its microtriangle test was single precision then); it now hits cell
    // (0, 3, 12) lower of 1999 at t = 1.1458, as the brute force does: in double precision the
    // ray passes beside pretess's microtriangle, which single precision cannot tell at this
    // incidence.
    let spec = scenes::terrain(32);
    let mesh = DisplacedMesh::new(spec.mesh, 16, spec.displacement).unwrap();
    let ray = ray(
        [0xbe34114c, 0x3ffd11ed, 0x3ee14d3d],
        [0xbea6a799, 0xbf5a5c4d, 0xbed0e9e3],
    );
    let pretess = {
        let device = Device::new().unwrap();
        let spec = scenes::terrain(32);
        let m = DisplacedMesh::new(spec.mesh, 16, spec.displacement).unwrap();
        microwalk::lab::compare::pretess_scene(&device, &m, 1 << 30)
            .unwrap()
            .intersect1(&ray)
            .unwrap()
    };
    let hit = walk_is_exact(mesh, ray, false).unwrap();
    let exact = Cell {
        i: 0,
        j: 3,
        k: 12,
        upper: false,
    };
    assert_eq!((hit.prim, hit.cell), (1999, exact), "{hit:?}");
    let (prim, cell) = microwalk::pretess::locate(pretess.prim_id, 16);
    assert_eq!(prim, 1999);
    assert_ne!(cell, exact, "{pretess:?}");
}

/// Bad rays through the command line: no hit; standard output holds the JSON alone, standard
/// error (not a terminal) one line for the finished case.
#[test]
fn cli_bad_rays_print_nothing_but_json_and_a_line_per_case() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_microwalk"))
        .args([
            "stress", "--rays", "40", "--case", "bad-rays", "--json", "-",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let log = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 1, "{log}");
    assert!(
        lines[0].starts_with("stress: [1/1] bad-rays: ") && lines[0].contains(" 0 errors in "),
        "{log}"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["cases"][0]["name"], "bad-rays");
    assert_eq!(v["total_leaks"], 0);
    assert_eq!(v["total_mismatches"], 0);
    assert_eq!(v["cases"][0]["errors"], 0);
}

/// The vase's height map is constant over its foot, neck and flutes' flanks, so flat patches
/// (one triangle test each) meet walked ones. A flat patch's edge is the straight line between
/// its rounded corners, its neighbours' microtriangles end at their own rounded vertices: the
/// walk tests the cells along a flat patch's edge when the ray passes within a cell of it.
/// Judged against the double-precision brute force over all microtriangles.
#[test]
fn flat_patches_meet_walked_ones_without_cracks() {
    let device = Device::new().unwrap();
    use rand::{Rng, SeedableRng};
    for (n, seed) in [(8, 21), (16, 22)] {
        let spec = scenes::builtin("vase").unwrap();
        let mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement).unwrap();
        let flat = (0..mesh.patch_count())
            .filter(|&id| {
                let [lo, hi] = mesh.patch_bounds(id);
                lo == hi
            })
            .count();
        assert!(flat > 1000, "N = {n}: only {flat} flat patches");
        // Random rays, and rays aimed at points on flat patches' edges (the straight lines
        // between their displaced corners), from above at random tilts.
        let mut rays = microwalk::lab::rays::random_rays(&mesh, 2000, seed);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let flat_ids: Vec<u32> = (0..mesh.patch_count())
            .filter(|&id| mesh.patch_bounds(id)[0] == mesh.patch_bounds(id)[1])
            .collect();
        for _ in 0..3000 {
            let id = flat_ids[rng.random_range(0..flat_ids.len())];
            let patch = mesh.patch(id);
            let e = rng.random_range(0..3);
            let [a, b] =
                [e, (e + 1) % 3].map(|k| mesh.surface_vertex(patch.prim, &patch.corners[k]));
            let s: f32 = rng.random();
            let target = a.point + (b.point - a.point) * s;
            let tilt = microwalk::lab::rays::random_unit(&mut rng) * 0.5;
            let dir = -(a.normal.normalize() + tilt).normalize();
            rays.push(Ray::new(target - dir * 0.3, dir));
        }
        let b = Bench::new(&device, mesh, true).unwrap().exact();
        let shots: Vec<_> = rays
            .into_iter()
            .map(|ray| stress::Shot {
                ray,
                must_hit: false,
            })
            .collect();
        // Where the height range is one value, rays from inside the shell start on the
        // surface: whether they hit it at t = 0 is a tie, decided by rounding either way.
        let at_origin = |t: f32| t < 1e-6;
        let f: Vec<_> = b
            .failures(&shots)
            .into_iter()
            .filter(|(_, walk, exact)| {
                !(walk.is_some_and(|h| at_origin(h.t))
                    || exact.flatten().is_some_and(|h| at_origin(h.t)))
            })
            .collect();
        assert!(
            f.is_empty(),
            "N = {n}: {} failures, first {:?}",
            f.len(),
            f[0]
        );
    }
}

/// Directions whose components are all below Embree's smallest reciprocal input: Embree's
/// traversal follows another line, so neither the walk's scene nor pretess's finds a hit, and
/// the walk called directly refuses the ray by the same rule (both paths agree).
#[test]
fn tiny_directions_follow_embrees_rule() {
    use microwalk::walk::{MIN_DIRECTION, WalkRay};
    let device = Device::new().unwrap();
    let b = Bench::new(
        &device,
        stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16).unwrap(),
        true,
    )
    .unwrap();
    let o = Vec3::new(0.1, -0.2, 0.05);
    for d in [
        Vec3::new(0.3, -0.5, 0.8) * 1e-30,
        Vec3::new(0.6, 0.0, -0.8) * 1e-19,
        Vec3::splat(MIN_DIRECTION.next_down()),
    ] {
        let ray = Ray::new(o, d);
        assert!(WalkRay::new(o, d).is_none(), "{d}");
        assert!(b.brute_force(&ray).is_none(), "{d}");
        assert!(
            b.shoot(&[stress::Shot {
                ray,
                must_hit: false
            }])
            .mismatches
                == 0
        );
    }
    // At the threshold and above the walk traces the ray, and through Embree it hits.
    let d = Vec3::new(0.0, 0.0, 1.0);
    assert!(WalkRay::new(o, d * MIN_DIRECTION).is_some());
    for scale in [1e-12f32, 1.0, 1e12] {
        let ray = Ray::new(o, d * scale);
        let r = b.shoot(&[stress::Shot {
            ray,
            must_hit: true,
        }]);
        assert_eq!(
            (r.leaks, r.mismatches, r.errors),
            (0, 0, 0),
            "{scale}: {r:?}"
        );
    }
}
