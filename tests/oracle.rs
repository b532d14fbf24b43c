//! The oracle (Embree's displaced subdivision) and the error metrics against it: barycentric
//! recovery, convergence of the walk to the oracle, walk and pretess agreeing, the bench's
//! report, rendering, and a panicking displacement.

use std::sync::Arc;

use glam::Vec3;
use microwalk::Error;
use microwalk::displacement::{BasePoint, BaseTriangle, Builtin, Displacement, Sine};
use microwalk::embree::{Device, Hit, Ray};
use microwalk::lab::bench::{self, BenchConfig, Method};
use microwalk::lab::metrics::{self, ErrorMetrics};
use microwalk::lab::oracle::{self, Frame};
use microwalk::lab::scenes::{self, SceneSpec};
use microwalk::lab::{compare, render};
use microwalk::mesh::DisplacedMesh;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The `triangle` scene with a gentler ripple (three cycles across instead of six): smooth at
/// the scale of the grids tested here.
fn smooth_triangle() -> SceneSpec {
    let mut spec = scenes::builtin("triangle").unwrap();
    spec.displacement = Builtin::Sine(Sine {
        amplitude: 0.04,
        frequency: 3.0,
        axis: Vec3::new(1.0, 0.4, 0.0).normalize(),
    });
    spec
}

fn trace_method(
    device: &Device,
    spec: &SceneSpec,
    method: Method,
    n: u32,
    rays: &[Ray],
) -> Vec<Option<Hit>> {
    let built = bench::build(device, spec, method, n, 4 << 30).unwrap();
    metrics::trace(&built.scene, rays).0
}

fn diagonal(spec: &SceneSpec) -> f64 {
    compare::diagonal(&DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone()).unwrap())
}

#[test]
fn barycentric_recovery_is_exact_to_1e5_on_random_triangles() {
    let mut rng = Pcg64Mcg::seed_from_u64(11);
    let (mut worst, mut residual) = (0.0f64, 0.0f64);
    let mut triangles = 0;
    while triangles < 2000 {
        // Triangles of sizes 0.1 to 3 anywhere in [-3, 3]³: the f32 rounding of a point is
        // then below 1e-6 of the triangle's size, so the recovery itself is what is tested.
        let offset = Vec3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
        );
        let scale: f32 = rng.random_range(0.1..3.0);
        let mut v = || {
            offset
                + scale
                    * Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    )
        };
        let p = [v(), v(), v()];
        // Skip slivers: twice the area against the longest edge squared (an equilateral
        // triangle has 0.87).
        let [a, b, c] = p.map(|x| x.as_dvec3());
        let longest = (b - a)
            .length_squared()
            .max((c - b).length_squared())
            .max((a - c).length_squared());
        if (b - a).cross(c - a).length() < 0.1 * longest {
            continue;
        }
        triangles += 1;
        let frame = Frame::new(p);
        for _ in 0..50 {
            let (mut s, mut t): (f32, f32) = (rng.random(), rng.random());
            if s + t > 1.0 {
                (s, t) = (1.0 - s, 1.0 - t);
            }
            let w = [1.0 - s - t, s, t];
            // The point as f32 arithmetic gives it (as Embree hands it over).
            let point = p[0] * w[0] + p[1] * w[1] + p[2] * w[2];
            let got = frame.barycentric(point.as_dvec3());
            for k in 0..3 {
                worst = worst.max((got[k] - w[k] as f64).abs());
            }
            // And the recovered barycentrics give back the point.
            let back = frame.point(got);
            residual = residual.max((back - point.as_dvec3()).length() / scale as f64);
        }
    }
    assert!(worst < 1e-5, "worst barycentric error {worst:e}");
    // Off by no more than the f32 rounding of the point itself (which leaves the plane).
    assert!(
        residual < 1e-5,
        "recovered point off by {residual:e} of the size"
    );
}

#[test]
fn embree_hands_the_displacement_flat_points_inside_their_faces() {
    let device = Device::new().unwrap();
    for name in ["triangle", "terrain"] {
        let spec = scenes::builtin(name).unwrap();
        let mesh =
            Arc::new(DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone()).unwrap());
        let mut scene = microwalk::embree::Scene::new(&device).unwrap();
        let id = scene
            .attach(oracle::subdiv_geometry(&device, mesh, 16.0).unwrap())
            .unwrap();
        scene.commit().unwrap();
        let log = oracle::oracle_log(scene.geometry(id).unwrap()).unwrap();
        let tris = spec.mesh.triangles.len() as u64;
        // Three 9x9 grids per triangle face at rate 16.
        assert!(
            log.points() >= tris * 3 * 81,
            "{name}: {} points",
            log.points()
        );
        assert!(
            log.max_plane_distance() < 1e-5,
            "{name}: points stray {:e} from their face's plane",
            log.max_plane_distance()
        );
        assert!(
            log.max_outside() < 1e-4,
            "{name}: a point's barycentric is {:e} below 0",
            log.max_outside()
        );
    }
}

#[test]
fn the_displaced_oracle_point_is_the_walks_surface_at_grid_vertices() {
    // At a grid vertex the walk's surface point and the oracle's displaced point coincide.
    let spec = smooth_triangle();
    let n = 16;
    let mesh = DisplacedMesh::new(spec.mesh.clone(), n, spec.displacement.clone()).unwrap();
    let frame = Frame::new(mesh.base_triangle(0).positions);
    let mut worst = 0.0f32;
    for p in 0..=n as i32 {
        for q in 0..=(n as i32 - p) {
            let g = [p, q, n as i32 - p - q];
            let sv = mesh.surface_vertex(0, &g);
            let o = oracle::displace_point(&mesh, &frame, 0, sv.base);
            worst = worst.max((o - sv.point).length());
        }
    }
    assert!(
        worst < 1e-6,
        "oracle and walk differ by {worst:e} at grid vertices"
    );
}

/// Errors of the walk at each N against the oracle at `rate`, and at `rate / 2`.
fn walk_errors(
    device: &Device,
    spec: &SceneSpec,
    ns: &[u32],
    rate: u32,
    rays: &[Ray],
) -> Vec<(u32, ErrorMetrics, ErrorMetrics)> {
    let d = diagonal(spec);
    let reference = trace_method(device, spec, Method::Subdiv, rate, rays);
    let half = trace_method(device, spec, Method::Subdiv, rate / 2, rays);
    ns.iter()
        .map(|&n| {
            let hits = trace_method(device, spec, Method::Walk, n, rays);
            (
                n,
                metrics::errors(&hits, &reference, rays, d),
                metrics::errors(&hits, &half, rays, d),
            )
        })
        .collect()
}

#[test]
fn the_walk_converges_to_the_oracle_as_n_doubles() {
    let device = Device::new().unwrap();
    let spec = smooth_triangle();
    let rays = metrics::camera_rays(&spec.camera, 96, 96);
    let rows = walk_errors(&device, &spec, &[4, 8, 16, 32, 64], 512, &rays);
    for (n, e, h) in &rows {
        eprintln!(
            "N = {n}: rms {:.3e} (against L/2: {:.3e}), mismatch {:.2e}, both hit {}",
            e.rms_rel_t_err, h.rms_rel_t_err, e.mismatch_frac, e.both_hit
        );
        assert!(e.both_hit > 1000, "the camera sees the triangle");
        // The doubling check: halving the oracle's rate moves the figure by much less than it.
        assert!(
            (e.rms_rel_t_err - h.rms_rel_t_err).abs() < 0.1 * e.rms_rel_t_err,
            "N = {n}: the oracle does not resolve the error"
        );
    }
    for w in rows.windows(2) {
        let ((n0, e0, _), (n1, e1, _)) = (&w[0], &w[1]);
        assert!(
            e1.rms_rel_t_err < 0.75 * e0.rms_rel_t_err,
            "rms error does not fall from N = {n0} ({:e}) to N = {n1} ({:e})",
            e0.rms_rel_t_err,
            e1.rms_rel_t_err
        );
    }
    let (_, e64, _) = &rows[4];
    assert!(
        e64.rms_rel_t_err < 1e-3,
        "rms at N = 64: {:e}",
        e64.rms_rel_t_err
    );
}

#[test]
fn walk_and_pretess_report_the_same_error() {
    let device = Device::new().unwrap();
    for (name, ns, rate, size) in [
        ("triangle", &[4u32, 16, 64][..], 256u32, 96u32),
        ("sphere", &[4, 16][..], 16, 48),
    ] {
        let spec = scenes::builtin(name).unwrap();
        let rays = metrics::camera_rays(&spec.camera, size, size);
        let d = diagonal(&spec);
        let reference = trace_method(&device, &spec, Method::Subdiv, rate, &rays);
        for &n in ns {
            let w = trace_method(&device, &spec, Method::Walk, n, &rays);
            let p = trace_method(&device, &spec, Method::Pretess, n, &rays);
            let (ew, ep) = (
                metrics::errors(&w, &reference, &rays, d),
                metrics::errors(&p, &reference, &rays, d),
            );
            eprintln!(
                "{name} N = {n}: walk rms {:.6e} mismatch {:.3e}, pretess rms {:.6e} mismatch {:.3e}",
                ew.rms_rel_t_err, ew.mismatch_frac, ep.rms_rel_t_err, ep.mismatch_frac
            );
            assert!(
                (ew.rms_rel_t_err - ep.rms_rel_t_err).abs() < 1e-6,
                "{name} N = {n}: rms walk {:e} pretess {:e}",
                ew.rms_rel_t_err,
                ep.rms_rel_t_err
            );
            assert!(
                (ew.mismatch_frac - ep.mismatch_frac).abs() < 1e-6,
                "{name} N = {n}: mismatch walk {:e} pretess {:e}",
                ew.mismatch_frac,
                ep.mismatch_frac
            );
        }
    }
}

#[test]
fn bench_reports_every_row_with_its_json_keys() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("triangle").unwrap();
    let config = BenchConfig {
        width: 32,
        height: 24,
        walk_ns: vec![4, 8],
        pretess_ns: vec![4, 8, 4096],
        subdiv_rates: vec![4, 8, 16, 4096],
        oracle_rate: None,
        budget: 256 << 20,
        methods: vec![
            Method::Walk,
            Method::WalkFlat,
            Method::Pretess,
            Method::Subdiv,
        ],
        ..BenchConfig::quick()
    };
    let mut steps = Vec::new();
    let report = bench::run(&device, &spec, &config, &mut |event| {
        if let bench::Event::Finished { index, total, .. } = event {
            steps.push((index + 1, total))
        }
    })
    .unwrap();
    assert_eq!(report.rays, 32 * 24);
    assert_eq!(report.oracle_rate, 16, "the finest rate within the budget");
    assert_eq!(report.oracle_check_rate, 8);
    let skipped: Vec<_> = report.skipped.iter().map(|s| (s.method, s.n)).collect();
    assert_eq!(
        skipped,
        vec![(Method::Pretess, 4096), (Method::Subdiv, 4096)]
    );
    // walk and walk-flat at N = 4, 8; pretess at 4, 8; subdiv at 4, 8, 16.
    assert_eq!(report.rows.len(), 9);
    assert_eq!(
        report
            .rows
            .iter()
            .filter(|r| r.method == Method::WalkFlat)
            .count(),
        2
    );
    assert_eq!(steps.last().map(|s| s.0), Some(steps[0].1));
    let value = serde_json::to_value(&report).unwrap();
    for key in ["scene", "rays", "rows"] {
        assert!(value.get(key).is_some(), "missing {key}");
    }
    for row in value["rows"].as_array().unwrap() {
        for key in [
            "method",
            "n",
            "build_ms",
            "trace_ms",
            "mrays_per_s",
            "memory_bytes",
            "mismatch_frac",
            "rms_rel_t_err",
        ] {
            assert!(row.get(key).is_some(), "row lacks {key}: {row}");
        }
        assert!(row["memory_bytes"].as_i64().unwrap() > 0, "{row}");
        // The walk's work counters: every traced ray tests at least one microtriangle on
        // average in this scene, and each test needs heights (the general route shares a
        // leaf's vertices among its cells, at most two cells per new vertex).
        if row["method"] == "walk" || row["method"] == "walk-flat" {
            let cells = row["cells_per_ray"].as_f64().unwrap();
            let heights = row["height_evals_per_ray"].as_f64().unwrap();
            assert!(cells > 0.0 && heights > 0.0, "{row}");
        } else {
            assert!(row["cells_per_ray"].is_null(), "{row}");
        }
    }
    let reference: Vec<_> = report.rows.iter().filter(|r| r.reference).collect();
    assert_eq!(reference.len(), 1);
    assert_eq!(reference[0].rms_rel_t_err, 0.0);
    // The table names every method and the skipped configurations.
    let table = bench::table(&report);
    for word in [
        "walk",
        "walk-flat",
        "pretess",
        "subdiv",
        "skipped pretess 4096",
    ] {
        assert!(table.contains(word), "table lacks {word}:\n{table}");
    }
    let plot = std::env::temp_dir().join(format!("microwalk-plot-{}.png", std::process::id()));
    microwalk::lab::plot::time_vs_error(&report, &plot, 400, 300).unwrap();
    let img = image::open(&plot).unwrap();
    assert_eq!((img.width(), img.height()), (400, 300));
    let _ = std::fs::remove_file(&plot);
}

#[test]
fn render_gives_the_same_picture_with_walk_and_pretess() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("triangle").unwrap();
    let d = diagonal(&spec);
    let frames: Vec<_> = [Method::Walk, Method::Pretess]
        .iter()
        .map(|&m| {
            let built = bench::build(&device, &spec, m, 32, 1 << 30).unwrap();
            render::render(
                &built.scene,
                &spec.camera,
                64,
                48,
                (1e-4 * d) as f32,
                &render::Geometric,
                &mut |_| {},
            )
        })
        .collect();
    let (a, b) = (&frames[0].image, &frames[1].image);
    let hits = frames[0].hits.iter().filter(|h| h.is_some()).count();
    assert!(hits > 250, "{hits} pixels see the triangle");
    let differing = a
        .rgb
        .chunks(3)
        .zip(b.rgb.chunks(3))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 2))
        .count();
    assert!(differing <= 2, "{differing} pixels differ");
    // Lit and unlit (shadowed or turned away) surface pixels both occur: shading is not flat.
    let lum: Vec<u32> = a
        .rgb
        .chunks(3)
        .zip(&frames[0].hits)
        .filter(|(_, h)| h.is_some())
        .map(|(p, _)| p.iter().map(|&x| x as u32).sum())
        .collect();
    let (lo, hi) = (lum.iter().min().unwrap(), lum.iter().max().unwrap());
    assert!(hi - lo > 60, "luminance range {lo}..{hi}");
}

/// A displacement whose height panics on triangle 1.
struct PanicsOnOne;

impl Displacement for PanicsOnOne {
    fn height(&self, at: &BasePoint) -> f32 {
        if at.prim == 1 {
            panic!("height refused on triangle 1");
        }
        0.01
    }
    fn bounds(&self, _t: &BaseTriangle) -> [f32; 2] {
        [0.0, 0.02]
    }
}

#[test]
fn a_panicking_displacement_is_reported_not_unwound_into_embree() {
    let device = Device::new().unwrap();
    let spec = scenes::terrain(2);
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 1, PanicsOnOne).unwrap());
    match oracle::subdiv_scene(&device, mesh, 8.0) {
        Err(Error::CallbackPanic(text)) => assert!(text.contains("triangle 1"), "{text}"),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("the panic went unreported"),
    }
}

#[test]
fn bad_rates_and_budgets_are_refused() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("terrain").unwrap();
    let mesh =
        Arc::new(DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone()).unwrap());
    assert!(matches!(
        oracle::subdiv_geometry(&device, mesh.clone(), 0.0),
        Err(Error::InvalidArgument(_))
    ));
    assert!(matches!(
        oracle::subdiv_geometry(&device, mesh, f32::NAN),
        Err(Error::InvalidArgument(_))
    ));
    let before = device.memory().current();
    assert!(matches!(
        bench::build(&device, &spec, Method::Pretess, 1024, 8 << 30),
        Err(Error::TooLarge { .. })
    ));
    assert!(matches!(
        bench::build(&device, &spec, Method::Subdiv, 4096, 8 << 30),
        Err(Error::TooLarge { .. })
    ));
    assert_eq!(device.memory().current(), before, "nothing was built");
}

#[test]
fn the_reference_trace_patches_embrees_pinholes() {
    // A flat mesh (height 0): Embree's tessellation alone. Vertical rays exactly on the lines
    // where a face's quad sub-patches meet (w1 = w2) and on shared base edges fall through
    // cracks of rounding width; the guarded trace patches them and changes nothing else.
    let device = Device::new().unwrap();
    let mut spec = scenes::terrain(3);
    spec.displacement = Builtin::Constant(microwalk::displacement::Constant(0.0));
    let mesh =
        Arc::new(DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone()).unwrap());
    let scene = oracle::subdiv_scene(&device, mesh.clone(), 128.0).unwrap();
    let mut rays = Vec::new();
    let k = 400;
    for prim in 0..mesh.triangle_count() as u32 {
        let frame = Frame::new(mesh.base_triangle(prim).positions);
        for i in 1..k {
            let s = i as f64 / k as f64;
            // On w1 = w2 (from vertex 0 to the opposite midpoint) and on the edge w0 = 0.
            for w in [[1.0 - s, s / 2.0, s / 2.0], [0.0, s, 1.0 - s]] {
                let p = frame.point(w).as_vec3();
                // Not on the mesh's outer boundary, where the companions fall off the mesh.
                if p.x.abs() < 0.999 && p.y.abs() < 0.999 {
                    rays.push(Ray::new(p + Vec3::Z, -Vec3::Z));
                }
            }
        }
    }
    let (plain, _) = metrics::trace(&scene, &rays);
    let (guarded, patched) = metrics::trace_guarded(&scene, &rays, bench::GUARD_EPS);
    let misses = plain.iter().filter(|h| h.is_none()).count();
    eprintln!("{} rays: {misses} miss, {patched} patched", rays.len());
    assert!(
        misses > 0,
        "no crack met: the test no longer tests the guard"
    );
    assert_eq!(patched, misses);
    for (g, p) in guarded.iter().zip(&plain) {
        let g = g.expect("every guarded ray hits the flat mesh");
        assert!((g.t - 1.0).abs() < 1e-5, "t {}", g.t);
        if let Some(p) = p {
            assert_eq!(g.t, p.t, "a hit was changed");
        }
    }
}
