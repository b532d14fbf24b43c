//! The bench: Embree's grid primitive, laid out by `lab::grid_prim`, holds exactly `pretess`'s
//! microtriangles (seeded random rays from outside, grazing and from inside the shell, both in
//! Embree's robust mode; N = 1, 2, 3, 7, 16, 33); the walk, pretess and grid rows of a bench
//! run trace the same microtriangles on primary and diffuse rays; a row out of time stops
//! early and says so; diffuse bounces are cosine-distributed on the incoming side; the
//! `terrain-map` scene reads its generated height map; the 524,288-triangle `terrain-big`
//! costs about what its base mesh costs, at N = 16 as at 64.

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::ffi;
use microwalk::lab::bench::{self, Method};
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

fn small_config() -> bench::BenchConfig {
    bench::BenchConfig {
        width: 40,
        height: 30,
        walk_ns: vec![4, 16],
        pretess_ns: vec![4, 16],
        subdiv_rates: vec![16, 32],
        ..bench::BenchConfig::quick()
    }
}

#[test]
fn walk_pretess_and_grid_rows_trace_the_same_microtriangles() {
    let spec = scenes::builtin("terrain").unwrap();
    let device = Device::new().unwrap();
    for kind in [bench::RayKind::Primary, bench::RayKind::Diffuse] {
        let config = bench::BenchConfig {
            methods: vec![
                Method::Walk,
                Method::Pretess,
                Method::PretessRobust,
                Method::Grid,
            ],
            rays: kind,
            ..small_config()
        };
        let mut finished = 0;
        let report = bench::run(&device, &spec, &config, &mut |e| {
            if let bench::Event::Finished { .. } = e {
                finished += 1;
            }
        })
        .unwrap();
        // Rays, 8 rows, the reference and its check (subdiv is not asked for), the errors.
        assert_eq!(report.rows.len(), 10, "{kind:?}");
        assert_eq!(finished, 12, "{kind:?}");
        assert_eq!(report.oracle_rate, 32);
        assert_eq!(report.oracle_check_rate, 16);
        for n in [4, 16] {
            let rows: Vec<&bench::Row> = report.rows.iter().filter(|r| r.n == n).collect();
            let walk = rows.iter().find(|r| r.method == Method::Walk).unwrap();
            // Most bounces off the terrain leave for the sky.
            let least = if kind == bench::RayKind::Primary {
                walk.rays / 3
            } else {
                10
            };
            assert!(walk.hits > least, "{kind:?} N = {n}: {walk:?}");
            for r in rows.iter().filter(|r| r.method != Method::Subdiv) {
                assert!(!r.stopped_early && r.rays == r.rays_total, "{r:?}");
                // The CPU clock of the tracing threads is read on Linux.
                assert!(r.cpu_mrays_per_s.is_some_and(|c| c > 0.0), "{r:?}");
                // The first trace is one of those the fastest is taken from.
                assert!(
                    r.first_trace_ms > 0.0 && r.first_trace_ms >= r.trace_ms,
                    "{r:?}"
                );
                // The same hits (ties on shared edges aside), the same distances.
                assert!(
                    r.hits.abs_diff(walk.hits) <= r.rays / 1000,
                    "{kind:?}: {r:?}"
                );
                assert!(
                    (r.rms_rel_t_err - walk.rms_rel_t_err).abs() <= 1e-3 * walk.rms_rel_t_err,
                    "{kind:?}: {r:?} against {walk:?}"
                );
            }
        }
        if kind == bench::RayKind::Diffuse {
            for set in &report.ray_sets {
                let walk = report
                    .rows
                    .iter()
                    .find(|r| r.method == Method::Walk && r.n == set.n);
                assert!(set.rays > 0 && set.rays <= report.rays, "{set:?}");
                if let Some(w) = walk {
                    assert_eq!(w.rays_total, set.rays);
                }
            }
        }
        let ratios = &report.ratios;
        assert_eq!(ratios.len(), 2);
        assert!(ratios.iter().all(|r| r.throughput_vs_grid.is_some()
            && r.memory_vs_pretess.is_some()
            && r.first_image_speedup_vs_grid.is_some_and(|x| x > 0.0)
            && r.throughput_vs_pretess_64.is_none()));
        let json = serde_json::to_value(&report).unwrap();
        for key in [
            "method",
            "n",
            "build_ms",
            "trace_ms",
            "mrays_per_s",
            "memory_bytes",
            "mismatch_frac",
            "rms_rel_t_err",
            "cells_per_ray",
            "height_evals_per_ray",
            "first_trace_ms",
        ] {
            assert!(json["rows"][0].get(key).is_some(), "{key}");
        }
        let text = bench::table(&report);
        assert!(
            text.contains("best rms rel t error within a memory budget"),
            "{text}"
        );
    }
}

/// Rows whose traces take turns report what rows traced back to back report, but their times:
/// the same rows in the same order, the same hits and errors, the same walk counters.
#[test]
fn rows_in_turns_measure_what_rows_back_to_back_measure() {
    let spec = scenes::builtin("terrain").unwrap();
    let device = Device::new().unwrap();
    let config = bench::BenchConfig {
        methods: vec![
            Method::Walk,
            Method::WalkCompact,
            Method::Pretess,
            Method::Grid,
        ],
        ..small_config()
    };
    let turns = bench::run(&device, &spec, &config, &mut |_| {}).unwrap();
    let alone = bench::BenchConfig {
        back_to_back: true,
        ..config
    };
    let alone = bench::run(&device, &spec, &alone, &mut |_| {}).unwrap();
    assert!(!turns.back_to_back && alone.back_to_back);
    assert_eq!(turns.rows.len(), alone.rows.len());
    for (a, b) in turns.rows.iter().zip(&alone.rows) {
        assert_eq!((a.method, a.n), (b.method, b.n));
        assert_eq!((a.hits, a.rays), (b.hits, b.rays), "{a:?}");
        assert_eq!(a.mismatch_frac, b.mismatch_frac, "{a:?}");
        assert_eq!(a.rms_rel_t_err, b.rms_rel_t_err, "{a:?}");
        assert_eq!(a.cells_per_walk, b.cells_per_walk, "{a:?}");
    }
    assert!(bench::table(&turns).contains("in turns"));
    assert!(bench::table(&alone).contains("back to back"));
}

#[test]
fn a_row_out_of_time_stops_early_and_says_so() {
    let spec = scenes::builtin("terrain").unwrap();
    let device = Device::new().unwrap();
    let config = bench::BenchConfig {
        methods: vec![Method::Walk],
        walk_ns: vec![16],
        row_seconds: 1e-9,
        ..small_config()
    };
    let report = bench::run(&device, &spec, &config, &mut |_| {}).unwrap();
    let walk = &report.rows[0];
    assert_eq!(walk.method, Method::Walk);
    // The first ray is always traced; then the clock is read every 4 rays, so each of the
    // threads traces at most 4 more after the time is out.
    assert!(walk.stopped_early, "{walk:?}");
    assert!(
        walk.rays >= 1 && walk.rays <= 4 * report.threads as u64,
        "{walk:?}"
    );
    assert!(walk.mrays_per_s > 0.0, "{walk:?}");
    assert!(bench::table(&report).contains("! stopped after"));
}

#[test]
fn diffuse_bounces_leave_the_surface_on_the_side_the_ray_came_from() {
    let spec = scenes::builtin("sphere").unwrap();
    let device = Device::new().unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 16, spec.displacement).unwrap());
    let scene = compare::walk_scene(&device, &mesh).unwrap();
    let camera = microwalk::lab::metrics::camera_rays(&spec.camera, 64, 48);
    let (hits, _) = microwalk::lab::metrics::trace(&scene, &camera);
    let bounces = rays::diffuse_bounces(&camera, &hits, 3);
    assert_eq!(bounces.len(), hits.iter().flatten().count());
    assert_eq!(
        bounces,
        rays::diffuse_bounces(&camera, &hits, 3),
        "deterministic"
    );
    let (mut cos_sum, mut k) = (0.0f64, 0);
    for (ray, hit) in camera.iter().zip(&hits) {
        let Some(h) = hit else { continue };
        let b = bounces[k];
        k += 1;
        let n = if h.ng.dot(ray.dir) > 0.0 { -h.ng } else { h.ng }.normalize();
        let p = ray.origin + ray.dir * h.t;
        let cos = b.dir.normalize().dot(n) as f64;
        assert!(cos >= 0.0, "into the surface: {b:?}");
        assert!((b.origin - p).length() < 1e-5, "origin off the hit: {b:?}");
        cos_sum += cos;
    }
    // Cosine-distributed: the mean cosine to the normal is 2/3.
    let mean = cos_sum / k as f64;
    assert!((mean - 2.0 / 3.0).abs() < 0.02, "mean cosine {mean}");
}

#[test]
fn terrain_map_reads_a_2048_texel_height_map_from_its_file() {
    let spec = scenes::builtin("terrain-map").unwrap();
    let path = scenes::data_dir().join("terrain-map-2048x2048.png");
    assert!(path.exists());
    let microwalk::displacement::Builtin::HeightMap(map) = &spec.displacement else {
        panic!("terrain-map is displaced by a height map");
    };
    assert_eq!(map.dimensions(), (2048, 2048));
    // The texels fill the 16-bit range (the generator scales them so).
    assert_eq!(
        map.texel_range(0, 2047, 0, 2047),
        [0, 65535],
        "the generated map spans the full range"
    );
    assert_eq!(
        microwalk::displacement::HeightMap::open(&path, 0.16, -0.08).unwrap(),
        *map
    );
    assert_eq!(spec.mesh.triangles.len(), 2048);
}

#[test]
fn plots_draw_time_and_memory_against_error() {
    let spec = scenes::builtin("triangle").unwrap();
    let device = Device::new().unwrap();
    let config = bench::BenchConfig {
        methods: vec![Method::Walk, Method::Grid],
        ..small_config()
    };
    let report = bench::run(&device, &spec, &config, &mut |_| {}).unwrap();
    let dir = std::env::temp_dir();
    let id = std::process::id();
    let time = dir.join(format!("microwalk-bench-time-{id}.png"));
    let memory = dir.join(format!("microwalk-bench-memory-{id}.png"));
    microwalk::lab::plot::time_vs_error(&report, &time, 400, 300).unwrap();
    microwalk::lab::plot::memory_vs_error(&report, &memory, 400, 300).unwrap();
    for path in [&time, &memory] {
        let img = image::open(path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (400, 300));
        // Something besides the white background was drawn.
        assert!(img.pixels().filter(|p| p.0 != [255, 255, 255]).count() > 1000);
        let _ = std::fs::remove_file(path);
    }
    // Memory budgets: every method has a row within 16 MiB on one triangle.
    assert_eq!(report.best_within.len(), 2 * bench::MEMORY_BUDGETS.len());
    assert!(report.best_within.iter().all(|b| b.n.is_some()));
}

#[test]
fn terrain_big_costs_about_what_its_base_mesh_costs_at_any_n() {
    let spec = scenes::builtin("terrain-big").unwrap();
    let triangles = spec.mesh.triangles.len() as u64;
    assert_eq!(triangles, 2 * 512 * 512);
    let mut bytes = Vec::new();
    for n in [16, 64] {
        let device = Device::new().unwrap();
        let mesh =
            Arc::new(DisplacedMesh::new(spec.mesh.clone(), n, spec.displacement.clone()).unwrap());
        assert_eq!(
            mesh.patches_per_side(),
            1,
            "one Embree primitive a triangle"
        );
        let scene = compare::walk_scene(&device, &mesh).unwrap();
        let b = mesh.bytes() + device.memory().current() as u64;
        assert!(b < 350 * triangles, "N = {n}: {b} bytes");
        bytes.push(b);
        if n == 16 {
            // The same hits as with four patches a triangle.
            let four = Arc::new(
                DisplacedMesh::builder(spec.mesh.clone(), spec.displacement.clone())
                    .resolution(n)
                    .patches(2)
                    .build()
                    .unwrap(),
            );
            let other = compare::walk_scene(&device, &four).unwrap();
            let rays = rays::random_rays(&mesh, 4000, 5);
            let key = |h: Option<microwalk::embree::Hit>| {
                h.map(|h| (h.t.to_bits(), h.u.to_bits(), h.v.to_bits(), h.prim_id))
            };
            let hits = rays
                .iter()
                .filter(|r| scene.intersect1(r).is_some())
                .count();
            assert!(hits > 1000, "{hits} hits");
            for r in &rays {
                assert_eq!(key(scene.intersect1(r)), key(other.intersect1(r)), "{r:?}");
            }
        }
    }
    // The same at both N, to a few per cent.
    assert!(bytes[0].abs_diff(bytes[1]) * 50 < bytes[0], "{bytes:?}");
}
