//! `stress`: the numerical stress suite. Named cases, each shooting seeded rays at a
//! displaced mesh with the walk and, where it applies, with `pretess` (Embree's own triangles
//! in robust mode) on the very same rays, and counting what went wrong:
//!
//! - **leaks**: rays that must hit (from inside a closed displaced surface, or aimed at it from
//!   outside along a normal) and miss;
//! - **mismatches**: rays where the walk's answer differs from the exact reference, a
//!   brute-force search of the microtriangles with the walk's own test (watertight in double
//!   precision on the single-precision vertices, [`brute_force`]): one hits and the other
//!   misses, or they hit different microtriangles at distinct `t` (a different microtriangle at
//!   the same `t`, within rounding, is a hit on a shared edge or vertex). Where `pretess` runs,
//!   the brute force is asked only where the walk and `pretess` disagree, except in the cases
//!   where single precision decides many rays (grazing, along the normals: reference
//!   `brute force`), where it is asked for every ray;
//! - **errors**: panics caught in callbacks, hits outside `[tnear, tfar]`, hits of rays that must
//!   not hit (bad rays), and constructions that did not fail as they should;
//! - **general**: base triangles of the case's meshes traced by the general route
//!   ([`crate::descent`]: folding or twisted shells, rounding spanning cells), not failures;
//! - **median / slowest** time a ray takes through the walk's scene (`intersect1`, or
//!   `occluded1` for `occluded`), the slowest few timed again alone (best of three) so that a
//!   thread switch does not count.
//!
//! `pretess_leaks`, `pretess_mismatches` and `pretess_errors` count the same for `pretess`
//! (Embree's triangles, single precision) on the same rays.

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use glam::{DVec3, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::lab::rays::random_unit;
use rayon::prelude::*;
use serde::Serialize;

use crate::displacement::{Builtin, Constant, Displacement, Fbm, Sine};
use crate::embree::{Device, Hit, Ray, Scene};
use crate::error::{Error, Result};
use crate::grid::{Cell, GridVertex};
use crate::lab::compare::{diagonal, pretess_scene, walk_cell, walk_scene};
use crate::lab::progress::Event;
use crate::lab::{rays, scenes};
use crate::mesh::{DisplacedMesh, MAX_N, MeshData};
use crate::microtriangle::{WatertightRay, refine};
use crate::{geometry, pretess};

/// The offset of Embree's own watertightness test (`verify`'s `watertight_*` tests).
pub const EMBREE_OFFSET: Vec3 = Vec3::new(148376.0, 1234.0, -223423.0);

/// What to run.
#[derive(Debug, Clone)]
pub struct Config {
    /// Rays per case (some cases use a stated fraction of it).
    pub rays: usize,
    /// The random seed.
    pub seed: u64,
    /// Only the cases whose names contain one of these (all if empty).
    pub only: Vec<String>,
}

/// The outcome of one case.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CaseResult {
    /// The case's name.
    pub name: String,
    /// What the case does.
    pub what: String,
    /// Grid resolution (the largest, where a case uses several).
    pub n: u32,
    /// Rays shot.
    pub rays: u64,
    /// Rays that must hit and did not.
    pub leaks: u64,
    /// Rays whose hit differs from the reference's.
    pub mismatches: u64,
    /// Rays that gave an error.
    pub errors: u64,
    /// Base triangles traced by the general route, over the case's meshes.
    pub general: u64,
    /// Median time of one ray through the walk's scene, in microseconds.
    pub median_ray_us: f64,
    /// Slowest time of one ray through the walk's scene, in microseconds.
    pub slowest_ray_us: f64,
    /// Each ray's time (microseconds), until [`run`] sums them up.
    #[serde(skip)]
    pub ray_us: Vec<f32>,
    /// What mismatches are counted against: `pretess`, `brute force` or `none`.
    pub reference: String,
    /// The same counts for `pretess` on the same rays, where it applies.
    pub pretess_leaks: Option<u64>,
    /// Rays where `pretess` differs from the brute force (asked where the walk and `pretess`
    /// disagree, or on every ray where the reference is `brute force`).
    pub pretess_mismatches: Option<u64>,
    /// Errors of pretess on the same rays, where it is run.
    pub pretess_errors: Option<u64>,
    /// Largest `|t_walk - t_ref|` (as a distance, relative to the scene diagonal) over the rays
    /// both hit on the same microtriangle.
    pub max_rel_t_err: f64,
    /// For `bad-meshes`: the inputs that were not rejected as they should be.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub failed: Vec<String>,
}

/// The whole suite's outcome.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// The random seed.
    pub seed: u64,
    /// Rays per case.
    pub rays_per_case: u64,
    /// One result per case.
    pub cases: Vec<CaseResult>,
    /// Rays over all cases.
    pub total_rays: u64,
    /// Leaks over all cases.
    pub total_leaks: u64,
    /// Mismatches over all cases.
    pub total_mismatches: u64,
    /// Errors over all cases.
    pub total_errors: u64,
    /// Base triangles on the general route over all cases.
    pub total_general: u64,
    /// Pretess's leaks over all cases.
    pub total_pretess_leaks: u64,
    /// Pretess's mismatches over all cases.
    pub total_pretess_mismatches: u64,
    /// Pretess's errors over all cases.
    pub total_pretess_errors: u64,
    /// Wall time of the run.
    pub seconds: f64,
}

/// The cases, in order: name and what it does.
pub const CASES: [(&str, &str); 25] = [
    (
        "sphere-inside",
        "closed fbm icosphere (1,280 triangles), N = 16: rays from inside outwards",
    ),
    (
        "sphere-far",
        "radius-2 icosphere at Embree's watertightness offset, at the largest N whose \
         microtriangle edges are at least one f32 spacing there: rays from inside",
    ),
    (
        "sphere-far-2x",
        "as sphere-far at twice that N (grid points collapse onto the same floats)",
    ),
    (
        "base-vertices-edges",
        "sphere N = 16: rays from inside aimed exactly at displaced base vertices, shared-edge \
         grid points and points of microtriangle edges on shared base edges",
    ),
    (
        "micro-vertices-edges",
        "sphere N = 16: rays from inside aimed exactly at interior grid vertices and \
         microtriangle edges",
    ),
    (
        "grazing-terrain",
        "terrain N = 16: rays within 0.01 degree of a microtriangle's plane",
    ),
    (
        "grazing-sphere",
        "sphere N = 16: rays within 0.01 degree of a microtriangle's plane",
    ),
    (
        "along-normal",
        "sphere N = 16: rays exactly along grid-vertex normals, outwards from inside and \
         inwards from outside (all must hit); tilted triangle N = 16 the same (vs pretess)",
    ),
    (
        "origin-in-shell",
        "triangle, terrain, sphere at N = 16: origins inside the shell, random directions",
    ),
    (
        "segment-ends-in-shell",
        "triangle, terrain, sphere at N = 16: [tnear, tfar] ending (or starting) inside the \
         shell",
    ),
    (
        "scale-1e-4",
        "the sphere scene scaled by 1e-4 (displacement too), N = 16: from inside, and random",
    ),
    (
        "scale-1e4",
        "the sphere scene scaled by 1e4, N = 16: from inside, and random",
    ),
    (
        "n1",
        "N = 1: sphere from inside and random, triangle random",
    ),
    (
        "n4096-triangle",
        "the tilted triangle at N = 4096 (16.8M microtriangles) against a brute-force \
         hierarchical search of them (rays / 20)",
    ),
    (
        "n4096-octahedron",
        "closed displaced octahedron at N = 4096 (134M microtriangles): rays from inside",
    ),
    (
        "large-displacement",
        "sine amplitude 1 to 2 times the triangle (steep folded microtriangles) over a quad with \
         parallel normals, N = 8 and 32",
    ),
    (
        "tilted-normals",
        "random quads, vertex normals tilted up to 80 degrees, sine amplitude up to 2x the \
         size (folding shells among them): equal to pretess",
    ),
    (
        "folded-shell",
        "quads whose shells fold: normals tilted 80 degrees towards each other under sines of \
         amplitude 0.3 to 1 (columns cross), one normal pointing inwards, one in the face's \
         plane; N = 8, 16, 32",
    ),
    (
        "normals-past-90",
        "random quads with vertex normals tilted 60 to 150 degrees from the face (past 90: on \
         the other side), sine amplitude up to the quad's size",
    ),
    (
        "scan-displaced",
        "the Stanford bunny (a real scan, fetched with npm; area-weighted vertex normals), fbm \
         at 3% of its height, N = 16",
    ),
    (
        "thin-shell-tilted",
        "vertex normals tilted 80 degrees towards each other under a large constant \
         displacement (an accepted, strongly bent shell)",
    ),
    (
        "bad-rays",
        "NaN / infinite origin or direction, zero direction, tnear > tfar, NaN bounds: no hit, \
         through intersect1, occluded1 and packets",
    ),
    (
        "extreme-rays",
        "finite but extreme rays (tiny and huge directions, far origins): no crash, answers \
         within [tnear, tfar]",
    ),
    (
        "bad-meshes",
        "construction errors: each bad input rejected with its own error",
    ),
    (
        "occluded",
        "sphere N = 16, rays from inside: occluded1 must be true (the any-hit path)",
    ),
];

/// Runs the suite.
pub fn run(config: &Config) -> Result<Report> {
    run_with_progress(config, &mut |_| {})
}

/// How often [`run_with_progress`] reports the rays a case has shot.
const REPORT_EVERY: Duration = Duration::from_millis(250);

thread_local! {
    /// Where [`tally`] counts the rays it has shot, on the thread [`run_with_progress`] runs a
    /// case on (none elsewhere).
    static SHOT: RefCell<Option<Arc<AtomicU64>>> = const { RefCell::new(None) };
}

/// [`run`], reporting each case as it starts, the rays it has shot as it goes (every quarter
/// of a second) and a line when it is done.
pub fn run_with_progress(config: &Config, progress: &mut dyn FnMut(Event)) -> Result<Report> {
    let start = std::time::Instant::now();
    let device = Device::new()?;
    let mut report = Report {
        seed: config.seed,
        rays_per_case: config.rays as u64,
        ..Default::default()
    };
    let chosen: Vec<(usize, &(&str, &str))> = CASES
        .iter()
        .enumerate()
        .filter(|(_, (name, _))| {
            config.only.is_empty() || config.only.iter().any(|o| name.contains(o.as_str()))
        })
        .collect();
    let total = chosen.len();
    for (index, &(k, (name, what))) in chosen.iter().enumerate() {
        let seed = config
            .seed
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(k as u64);
        let case_start = std::time::Instant::now();
        let shot = Arc::new(AtomicU64::new(0));
        let done = AtomicBool::new(false);
        let here = std::thread::current();
        // The case runs on a thread of its own, so that this one reports its rays as it goes.
        let mut r = std::thread::scope(|scope| {
            let case = scope.spawn(|| {
                SHOT.set(Some(shot.clone()));
                let r = run_case(&device, name, config.rays, seed);
                done.store(true, Ordering::Release);
                here.unpark();
                r
            });
            loop {
                let what = format!("{name}: {} rays", shot.load(Ordering::Relaxed));
                progress(Event::Started { index, total, what });
                if done.load(Ordering::Acquire) || case.is_finished() {
                    break;
                }
                std::thread::park_timeout(REPORT_EVERY);
            }
            case.join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
        })?;
        let mut times = std::mem::take(&mut r.ray_us);
        times.sort_unstable_by(f32::total_cmp);
        if !times.is_empty() {
            r.median_ray_us = times[times.len() / 2] as f64;
            r.slowest_ray_us = times[times.len() - 1] as f64;
        }
        r.name = name.to_string();
        r.what = what.to_string();
        report.total_rays += r.rays;
        report.total_leaks += r.leaks;
        report.total_mismatches += r.mismatches;
        report.total_errors += r.errors;
        report.total_general += r.general;
        report.total_pretess_leaks += r.pretess_leaks.unwrap_or(0);
        report.total_pretess_mismatches += r.pretess_mismatches.unwrap_or(0);
        report.total_pretess_errors += r.pretess_errors.unwrap_or(0);
        let line = format!(
            "{name}: {} rays, {} leaks, {} mismatches, {} errors in {:.1} s",
            r.rays,
            r.leaks,
            r.mismatches,
            r.errors,
            case_start.elapsed().as_secs_f64()
        );
        progress(Event::Finished { index, total, line });
        report.cases.push(r);
    }
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// Runs the case `name` with `rays` rays.
pub fn run_case(device: &Device, name: &str, rays: usize, seed: u64) -> Result<CaseResult> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let rays = rays.max(1);
    let r = match name {
        "sphere-inside" => {
            let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?;
            let list = inside_rays(&mut rng, Vec3::ZERO, 0.8, rays);
            b.shoot(&list)
        }
        "sphere-far" | "sphere-far-2x" => {
            let (n, _) = far_resolution();
            let n = if name == "sphere-far" { n } else { 2 * n };
            let b = Bench::new(device, sphere_mesh(2, 2.0, EMBREE_OFFSET, n)?, true)?;
            let list = inside_rays(&mut rng, EMBREE_OFFSET, 1.5, rays);
            b.shoot(&list)
        }
        "base-vertices-edges" | "micro-vertices-edges" => {
            let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?;
            let list = aimed_rays(&b.mesh, &mut rng, rays, name == "base-vertices-edges");
            b.shoot(&list)
        }
        "grazing-terrain" | "grazing-sphere" => {
            let spec = if name == "grazing-terrain" {
                scenes::terrain(32)
            } else {
                scenes::sphere(3)
            };
            let b = Bench::new(device, build(spec.mesh, 16, spec.displacement)?, true)?.exact();
            let list = grazing_rays(&b.mesh, &mut rng, rays, 0.01);
            b.shoot(&list)
        }
        "along-normal" => {
            let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?.exact();
            let mut r = b.shoot(&normal_rays(&b.mesh, &mut rng, rays / 2, true));
            let spec = scenes::builtin("triangle")?;
            let t = Bench::new(device, build(spec.mesh, 16, spec.displacement)?, true)?.exact();
            r.merge(&t.shoot(&normal_rays(&t.mesh, &mut rng, rays - rays / 2, false)));
            r
        }
        "origin-in-shell" | "segment-ends-in-shell" => {
            let mut total = CaseResult::default();
            for (k, scene) in ["triangle", "terrain", "sphere"].iter().enumerate() {
                let spec = scenes::builtin(scene)?;
                let b = Bench::new(device, build(spec.mesh, 16, spec.displacement)?, true)?;
                let count = rays / 3 + (k < rays % 3) as usize;
                let list = if name == "origin-in-shell" {
                    in_shell_rays(&b.mesh, &mut rng, count)
                } else {
                    segment_rays(&b.mesh, &mut rng, count)
                };
                total.merge(&b.shoot(&list));
            }
            total
        }
        "scale-1e-4" | "scale-1e4" => {
            let s = if name == "scale-1e-4" { 1e-4 } else { 1e4 };
            let b = Bench::new(device, sphere_mesh(3, s, Vec3::ZERO, 16)?, true)?;
            let mut list = inside_rays(&mut rng, Vec3::ZERO, 0.8 * s, rays / 2);
            list.extend(random(&b.mesh, rays - rays / 2, rng.random()));
            b.shoot(&list)
        }
        "n1" => {
            let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 1)?, true)?;
            let mut list = inside_rays(&mut rng, Vec3::ZERO, 0.8, rays / 3);
            list.extend(random(&b.mesh, rays / 3, rng.random()));
            let mut r = b.shoot(&list);
            let spec = scenes::builtin("triangle")?;
            let t = Bench::new(device, build(spec.mesh, 1, spec.displacement)?, true)?;
            r.merge(&t.shoot(&random(&t.mesh, rays - 2 * (rays / 3), rng.random())));
            r
        }
        "n4096-triangle" => {
            let spec = scenes::builtin("triangle")?;
            let b = Bench::new(device, build(spec.mesh, 4096, spec.displacement)?, false)?;
            let list = random(&b.mesh, (rays / 20).max(1), rng.random());
            b.shoot(&list)
        }
        "n4096-octahedron" => {
            let b = Bench::new(device, octahedron(4096)?, false)?;
            let list = inside_rays(&mut rng, Vec3::ZERO, 0.3, rays);
            b.shoot(&list)
        }
        "large-displacement" => {
            let mut total = CaseResult::default();
            for (k, (n, amp)) in [(8, 1.0), (32, 2.0)].into_iter().enumerate() {
                let mesh = build(
                    quad(&[Vec3::Z; 4]),
                    n,
                    Builtin::Sine(Sine {
                        amplitude: amp,
                        frequency: 1.3,
                        axis: Vec3::new(1.0, 0.6, 0.0).normalize(),
                    }),
                )?;
                let b = Bench::new(device, mesh, true)?;
                let count = rays / 2 + (k == 0 && rays % 2 == 1) as usize;
                total.merge(&b.shoot(&random(&b.mesh, count, rng.random())));
                total.n = total.n.max(n);
            }
            total
        }
        "tilted-normals" => tilted_normals(device, &mut rng, rays)?,
        "folded-shell" => folded_shell(device, &mut rng, rays)?,
        "normals-past-90" => normals_past_90(device, &mut rng, rays)?,
        "scan-displaced" => {
            let data = crate::lab::scan::bunny(crate::lab::scan::Normals::Area)?;
            let size = crate::lab::scan::bunny_size(&data);
            let d = crate::lab::scan::fbm(0.03 * size, size);
            let b = Bench::new(device, build(data, 16, d)?, true)?;
            b.shoot(&random(&b.mesh, rays, rng.random()))
        }
        "thin-shell-tilted" => {
            let tilt = |x: f32, y: f32| Vec3::new(x, y, 0.18).normalize();
            let normals = [
                tilt(1.0, 1.0),
                tilt(-1.0, 1.0),
                tilt(1.0, -1.0),
                tilt(-1.0, -1.0),
            ];
            let b = Bench::new(
                device,
                build(quad(&normals), 16, Builtin::Constant(Constant(1.0)))?,
                true,
            )?;
            let mut total = b.shoot(&random(&b.mesh, rays / 2, rng.random()));
            let b = Bench::new(
                device,
                build(
                    quad(&normals),
                    16,
                    Builtin::Sine(Sine {
                        amplitude: 0.01,
                        frequency: 3.0,
                        axis: Vec3::X,
                    }),
                )?,
                true,
            )?;
            total.merge(&b.shoot(&random(&b.mesh, rays - rays / 2, rng.random())));
            total
        }
        "bad-rays" => bad_rays(device, rays)?,
        "extreme-rays" => extreme_rays(device, &mut rng, rays)?,
        "bad-meshes" => bad_meshes(),
        "occluded" => {
            let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?;
            let list = inside_rays(&mut rng, Vec3::ZERO, 0.8, rays);
            b.occluded(&list)
        }
        _ => {
            return Err(Error::InvalidArgument(format!(
                "unknown stress case {name:?}"
            )));
        }
    };
    Ok(r)
}

impl CaseResult {
    fn merge(&mut self, o: &CaseResult) {
        self.n = self.n.max(o.n);
        self.rays += o.rays;
        self.leaks += o.leaks;
        self.mismatches += o.mismatches;
        self.errors += o.errors;
        self.general += o.general;
        self.ray_us.extend_from_slice(&o.ray_us);
        if self.reference.is_empty() || self.reference == "none" {
            self.reference = o.reference.clone();
        }
        let add = |a: Option<u64>, b: Option<u64>| match (a, b) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or(0) + b.unwrap_or(0)),
        };
        self.pretess_leaks = add(self.pretess_leaks, o.pretess_leaks);
        self.pretess_mismatches = add(self.pretess_mismatches, o.pretess_mismatches);
        self.pretess_errors = add(self.pretess_errors, o.pretess_errors);
        self.max_rel_t_err = self.max_rel_t_err.max(o.max_rel_t_err);
        self.failed.extend(o.failed.iter().cloned());
    }
}

/// A ray and whether it must hit (a miss is a leak).
#[derive(Debug, Clone, Copy)]
pub struct Shot {
    /// The ray.
    pub ray: Ray,
    /// Whether it must hit (it aims at the surface).
    pub must_hit: bool,
}

/// The microtriangle a reference found: `t`, base triangle, cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefHit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// The base triangle.
    pub prim: u32,
    /// The hit microtriangle's cell.
    pub cell: Cell,
}

/// A mesh with its walk scene and, if it is small enough, its `pretess` scene.
pub struct Bench {
    /// The mesh.
    pub mesh: Arc<DisplacedMesh<Builtin>>,
    walk: Scene,
    pretess: Option<Scene>,
    diagonal: f64,
    /// Judge every ray by the brute force, not only those where the walk and `pretess`
    /// disagree.
    exact: bool,
    /// Each base triangle's box for the brute force (see [`node_box`]).
    boxes: Vec<(DVec3, DVec3)>,
}

/// How one ray was judged.
#[derive(Debug, Clone, Copy, Default)]
struct Verdict {
    /// Whether the walk's answer is the reference's (`None`: no reference).
    walk: Option<bool>,
    /// Whether `pretess`'s is (`None`: no `pretess`).
    pretess: Option<bool>,
    /// Relative `t` error of the walk where it hit the reference's microtriangle.
    err: f64,
}

/// The budget for `pretess` buffers in this suite.
const PRETESS_BUDGET: u64 = 1 << 30;

impl Bench {
    /// The scenes for `mesh`; with `with_pretess`, `pretess` is the reference, else (for power
    /// of two `N` and a mesh of one base triangle) the brute-force search is, else nothing.
    pub fn new(device: &Device, mesh: DisplacedMesh<Builtin>, with_pretess: bool) -> Result<Bench> {
        let mesh = Arc::new(mesh);
        let walk = walk_scene(device, &mesh)?;
        let pretess = if with_pretess {
            Some(pretess_scene(device, &mesh, PRETESS_BUDGET)?)
        } else {
            None
        };
        let n = mesh.n() as i32;
        let whole = [[n, 0, 0], [0, n, 0], [0, 0, n]];
        let boxes = if with_pretess || mesh.triangle_count() == 1 {
            (0..mesh.triangle_count() as u32)
                .into_par_iter()
                .map(|prim| node_box(&mesh, prim, &whole))
                .collect()
        } else {
            Vec::new()
        };
        Ok(Bench {
            diagonal: diagonal(&mesh),
            mesh,
            walk,
            pretess,
            exact: false,
            boxes,
        })
    }

    /// Judges every ray by the brute force (`pretess`, if built, is judged by it too).
    pub fn exact(mut self) -> Bench {
        self.exact = true;
        self
    }

    /// Where the brute force can be afforded: with `pretess` (a mesh that small), or for a
    /// single base triangle.
    fn brute_force_applies(&self) -> bool {
        !self.boxes.is_empty()
    }

    /// The nearest microtriangle of the whole mesh `ray` hits, by [`brute_force`] over the base
    /// triangles whose boxes it meets.
    pub fn brute_force(&self, ray: &Ray) -> Option<RefHit> {
        let (o, d) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
        let mut best: Option<RefHit> = None;
        for (prim, (lo, hi)) in self.boxes.iter().enumerate() {
            let tfar = best.map_or(ray.tfar, |b| b.t);
            if !ray_box(o, d, *lo, *hi, ray.tnear as f64, tfar as f64) {
                continue;
            }
            let r = Ray { tfar, ..*ray };
            if let Some(h) = brute_force(&self.mesh, prim as u32, &r)
                && best.is_none_or(|b| h.t < b.t)
            {
                best = Some(h);
            }
        }
        best
    }

    fn pretess_hit(&self, ray: &Ray) -> Option<Option<RefHit>> {
        let p = self.pretess.as_ref()?;
        Some(p.intersect1(ray).map(|h| {
            let (prim, cell) = pretess::locate(h.prim_id, self.mesh.n());
            RefHit { t: h.t, prim, cell }
        }))
    }

    /// Judges the walk's answer `w` and `pretess`'s `p` for `ray`.
    fn judge(&self, ray: &Ray, w: Option<&Hit>, p: Option<Option<RefHit>>) -> Verdict {
        let w = w.map(|h| {
            let (prim, cell) = walk_cell(&self.mesh, h);
            RefHit { t: h.t, prim, cell }
        });
        if let Some(p) = p
            && !self.exact
        {
            let (same, err) = self.agree(ray, w.as_ref(), p.as_ref());
            if same {
                return Verdict {
                    walk: Some(true),
                    pretess: Some(true),
                    err,
                };
            }
        }
        if !self.brute_force_applies() {
            return Verdict::default();
        }
        let exact = self.brute_force(ray);
        let (walk, err) = self.agree(ray, w.as_ref(), exact.as_ref());
        Verdict {
            walk: Some(walk),
            pretess: p.map(|p| self.agree(ray, p.as_ref(), exact.as_ref()).0),
            err,
        }
    }

    fn reference_name(&self) -> &'static str {
        if self.pretess.is_some() && !self.exact {
            "pretess"
        } else if self.brute_force_applies() {
            "brute force"
        } else {
            "none"
        }
    }

    /// Traces every shot with the walk and the reference and tallies.
    pub fn shoot(&self, shots: &[Shot]) -> CaseResult {
        let one = |s: &Shot| {
            let mut r = CaseResult {
                rays: 1,
                ..Default::default()
            };
            let start = std::time::Instant::now();
            let w = self.walk.intersect1(&s.ray);
            r.ray_us.push(start.elapsed().as_secs_f32() * 1e6);
            if let Some(h) = &w
                && !hit_in_range(&s.ray, h)
            {
                r.errors += 1;
            }
            if s.must_hit && w.is_none() {
                r.leaks += 1;
            }
            let p = self.pretess_hit(&s.ray);
            if let Some(p) = &p {
                r.pretess_leaks = Some((s.must_hit && p.is_none()) as u64);
                r.pretess_errors = Some(0);
            }
            let v = self.judge(&s.ray, w.as_ref(), p);
            r.mismatches += (v.walk == Some(false)) as u64;
            r.pretess_mismatches = v.pretess.map(|ok| !ok as u64);
            r.max_rel_t_err = v.err;
            r
        };
        let mut total = tally(shots, one);
        retime(&mut total.ray_us, shots, |r| {
            self.walk.intersect1(r);
        });
        total.errors += self.panics();
        total.n = self.mesh.n();
        total.general = self.mesh.stats().general;
        total.reference = self.reference_name().into();
        if self.pretess.is_some() && total.pretess_leaks.is_none() {
            total.pretess_leaks = Some(0);
            total.pretess_mismatches = Some(0);
            total.pretess_errors = Some(0);
        }
        total
    }

    /// The shots that leak or mismatch, with the walk's and the reference's answers (the brute
    /// force's where it applies, else `pretess`'s), for reproducing failures.
    pub fn failures(&self, shots: &[Shot]) -> Vec<(Shot, Option<Hit>, Option<Option<RefHit>>)> {
        shots
            .par_iter()
            .filter_map(|s| {
                let w = self.walk.intersect1(&s.ray);
                let p = self.pretess_hit(&s.ray);
                let v = self.judge(&s.ray, w.as_ref(), p);
                let r = if self.brute_force_applies() {
                    Some(self.brute_force(&s.ray))
                } else {
                    p
                };
                (v.walk == Some(false) || (s.must_hit && w.is_none())).then_some((*s, w, r))
            })
            .collect()
    }

    /// `occluded1` for every shot: a must-hit shot that is not occluded is a leak.
    pub fn occluded(&self, shots: &[Shot]) -> CaseResult {
        let one = |s: &Shot| {
            let mut r = CaseResult {
                rays: 1,
                ..Default::default()
            };
            let start = std::time::Instant::now();
            let occluded = self.walk.occluded1(&s.ray);
            r.ray_us.push(start.elapsed().as_secs_f32() * 1e6);
            if s.must_hit && !occluded {
                r.leaks += 1;
            }
            if let Some(p) = &self.pretess {
                r.pretess_leaks = Some((s.must_hit && !p.occluded1(&s.ray)) as u64);
                r.pretess_errors = Some(0);
                // Occlusion must agree with whether the nearest-hit query hits: pretess's, or
                // where they differ, the brute force's.
                let hit = p.intersect1(&s.ray).is_some();
                let (walk_ok, pretess_ok) = if occluded == hit {
                    (true, true)
                } else {
                    let exact = self.brute_force(&s.ray).is_some();
                    (occluded == exact, hit == exact)
                };
                r.mismatches += !walk_ok as u64;
                r.pretess_mismatches = Some(!pretess_ok as u64);
            }
            r
        };
        let mut total = tally(shots, one);
        retime(&mut total.ray_us, shots, |r| {
            self.walk.occluded1(r);
        });
        total.errors += self.panics();
        total.n = self.mesh.n();
        total.general = self.mesh.stats().general;
        total.reference = self.reference_name().into();
        total
    }

    /// Panics caught in the walk's callbacks (1 if any).
    fn panics(&self) -> u64 {
        self.walk
            .geometry(0)
            .and_then(geometry::callback_log)
            .and_then(|l| l.take_error())
            .is_some() as u64
    }

    /// Whether hit `w` agrees with the reference `r`, and the relative `t` error where both hit
    /// the same microtriangle.
    fn agree(&self, ray: &Ray, w: Option<&RefHit>, r: Option<&RefHit>) -> (bool, f64) {
        match (w, r) {
            (None, None) => (true, 0.0),
            (Some(_), None) | (None, Some(_)) => (false, 0.0),
            (Some(w), Some(r)) => {
                let len = ray.dir.as_dvec3().length();
                let err = (w.t as f64 - r.t as f64).abs() * len / self.diagonal;
                if (w.prim, w.cell) == (r.prim, r.cell) {
                    return (true, err);
                }
                // A different microtriangle: a tie on a shared edge or vertex if the t agree
                // within what single precision can tell at this incidence.
                let pts = r
                    .cell
                    .vertices()
                    .map(|g| self.mesh.surface_vertex(r.prim, &g).point.as_dvec3());
                let ng = (pts[1] - pts[0]).cross(pts[2] - pts[0]);
                let cos = (ray.dir.as_dvec3().dot(ng).abs() / (len * ng.length())).max(1e-3);
                (err <= 1e-6 / cos, 0.0)
            }
        }
    }
}

/// `one` for every shot, in parallel, tallied; the rays' times kept in the shots' order.
fn tally(shots: &[Shot], one: impl Fn(&Shot) -> CaseResult + Sync) -> CaseResult {
    let shot = SHOT.with_borrow(Clone::clone);
    shots
        .par_chunks(1024)
        .map(|chunk| {
            let r = chunk.iter().fold(CaseResult::default(), |mut a, s| {
                a.merge(&one(s));
                a
            });
            if let Some(shot) = &shot {
                shot.fetch_add(chunk.len() as u64, Ordering::Relaxed);
            }
            r
        })
        .reduce(CaseResult::default, |mut a, b| {
            a.merge(&b);
            a
        })
}

/// How many of the slowest rays are timed again alone.
const RETIMED: usize = 16;

/// Times the slowest rays of `times` (one per shot, in order) again with `run`, alone, best
/// of three: a ray timed among parallel ones may have waited for the processor.
fn retime(times: &mut [f32], shots: &[Shot], run: impl Fn(&Ray)) {
    if times.len() != shots.len() {
        return;
    }
    let mut order: Vec<usize> = (0..times.len()).collect();
    order.sort_unstable_by(|&a, &b| times[b].total_cmp(&times[a]));
    for &k in order.iter().take(RETIMED) {
        let best = (0..3)
            .map(|_| {
                let start = std::time::Instant::now();
                run(&shots[k].ray);
                start.elapsed().as_secs_f32() * 1e6
            })
            .fold(f32::INFINITY, f32::min);
        times[k] = times[k].min(best);
    }
}

fn hit_in_range(ray: &Ray, h: &Hit) -> bool {
    h.t.is_finite() && h.t >= ray.tnear && h.t <= ray.tfar
}

fn build(data: MeshData, n: u32, d: Builtin) -> Result<DisplacedMesh<Builtin>> {
    DisplacedMesh::new(data, n, d)
}

/// The icosphere of `levels` subdivisions, radius `scale`, centred at `offset`, with the sphere
/// scene's fbm scaled along.
pub fn sphere_mesh(
    levels: u32,
    scale: f32,
    offset: Vec3,
    n: u32,
) -> Result<DisplacedMesh<Builtin>> {
    let spec = scenes::sphere(levels);
    let mut mesh = spec.mesh;
    for p in &mut mesh.positions {
        *p = *p * scale + offset;
    }
    let Builtin::Fbm(f) = spec.displacement else {
        unreachable!("the sphere scene has fbm")
    };
    let d = Builtin::Fbm(Fbm {
        amplitude: f.amplitude * scale,
        frequency: f.frequency / scale,
        ..f
    });
    build(mesh, n, d)
}

/// The resolution for `sphere-far`: the largest `N` whose shortest microtriangle edge (of the
/// radius-2 level-2 icosphere at [`EMBREE_OFFSET`]) is at least the f32 spacing at the largest
/// coordinate there; and that spacing.
pub fn far_resolution() -> (u32, f32) {
    let spec = scenes::sphere(2);
    let p: Vec<Vec3> = spec
        .mesh
        .positions
        .iter()
        .map(|p| *p * 2.0 + EMBREE_OFFSET)
        .collect();
    let biggest = p.iter().map(|p| p.abs().max_element()).fold(0.0, f32::max);
    let spacing = biggest.next_up() - biggest;
    let shortest = spec
        .mesh
        .triangles
        .iter()
        .flat_map(|t| {
            [(0, 1), (1, 2), (2, 0)].map(|(a, b)| {
                let (x, y) = (
                    spec.mesh.positions[t[a] as usize],
                    spec.mesh.positions[t[b] as usize],
                );
                ((x - y) * 2.0).length()
            })
        })
        .fold(f32::INFINITY, f32::min);
    (((shortest / spacing) as u32).max(1), spacing)
}

/// Rays from uniform points of the ball `(centre, radius)` in random directions: all must hit.
pub fn inside_rays(rng: &mut Pcg64Mcg, centre: Vec3, radius: f32, count: usize) -> Vec<Shot> {
    (0..count)
        .map(|_| {
            let r = radius * rng.random::<f32>().cbrt();
            let o = centre + random_unit(rng) * r;
            Shot {
                ray: Ray::new(o, random_unit(rng)),
                must_hit: true,
            }
        })
        .collect()
}

/// The seeded random rays of [`rays::random_rays`] (outside, grazing 5 degrees, in the shell).
fn random(mesh: &DisplacedMesh<Builtin>, count: usize, seed: u64) -> Vec<Shot> {
    rays::random_rays(mesh, count, seed)
        .into_iter()
        .map(|ray| Shot {
            ray,
            must_hit: false,
        })
        .collect()
}

/// Rays from inside the (origin-centred) sphere aimed exactly at displaced grid points and at
/// points of microtriangle edges: on base vertices and shared base edges (`base`), or inside the
/// base triangles.
pub fn aimed_rays(
    mesh: &DisplacedMesh<Builtin>,
    rng: &mut Pcg64Mcg,
    count: usize,
    base: bool,
) -> Vec<Shot> {
    let n = mesh.n() as i32;
    (0..count)
        .map(|k| {
            let prim = rng.random_range(0..mesh.triangle_count()) as u32;
            let point = |g: GridVertex| mesh.surface_vertex(prim, &g).point;
            let target = if base {
                match k % 3 {
                    0 => point(match rng.random_range(0..3) {
                        0 => [n, 0, 0],
                        1 => [0, n, 0],
                        _ => [0, 0, n],
                    }),
                    1 => {
                        let q = rng.random_range(1..n.max(2));
                        point(edge_vertex(rng.random_range(0..3), q.min(n), n))
                    }
                    _ => {
                        // A point of a microtriangle edge on a base edge.
                        let e = rng.random_range(0..3);
                        let q = rng.random_range(0..n);
                        let (a, b) = (point(edge_vertex(e, q, n)), point(edge_vertex(e, q + 1, n)));
                        a.lerp(b, rng.random())
                    }
                }
            } else {
                let g = interior_vertex(rng, n);
                if k % 2 == 0 || n < 3 {
                    point(g)
                } else {
                    // Along one of its six edges.
                    let dirs = [
                        [1, -1, 0],
                        [1, 0, -1],
                        [0, 1, -1],
                        [-1, 1, 0],
                        [-1, 0, 1],
                        [0, -1, 1],
                    ];
                    let d = dirs[rng.random_range(0..6)];
                    let h = [g[0] + d[0], g[1] + d[1], g[2] + d[2]];
                    point(g).lerp(point(h), rng.random())
                }
            };
            let origin = random_unit(rng) * 0.5 * rng.random::<f32>();
            Shot {
                ray: Ray::new(origin, target - origin),
                must_hit: true,
            }
        })
        .collect()
}

/// Grid vertex `q` steps along base edge `e` (from vertex `e` to `e + 1`).
fn edge_vertex(e: usize, q: i32, n: i32) -> GridVertex {
    let mut g = [0; 3];
    g[e] = n - q;
    g[(e + 1) % 3] = q;
    g
}

/// A random grid vertex not on the base triangle's boundary (on it if `N < 3`).
fn interior_vertex(rng: &mut Pcg64Mcg, n: i32) -> GridVertex {
    if n < 3 {
        return [n, 0, 0];
    }
    loop {
        let p = rng.random_range(1..n - 1);
        let q = rng.random_range(1..n - 1);
        if p + q < n {
            return [p, q, n - p - q];
        }
    }
}

/// Rays within `degrees` of the plane of a random microtriangle, through a random point of it.
pub fn grazing_rays(
    mesh: &DisplacedMesh<Builtin>,
    rng: &mut Pcg64Mcg,
    count: usize,
    degrees: f32,
) -> Vec<Shot> {
    let n = mesh.n();
    let diag = diagonal(mesh) as f32;
    (0..count)
        .map(|_| {
            let prim = rng.random_range(0..mesh.triangle_count()) as u32;
            let cell = Cell::from_index(rng.random_range(0..n * n), n);
            let p = cell.vertices().map(|g| mesh.surface_vertex(prim, &g).point);
            let (mut a, mut b): (f32, f32) = (rng.random(), rng.random());
            if a + b > 1.0 {
                (a, b) = (1.0 - a, 1.0 - b);
            }
            let on = p[0] * (1.0 - a - b) + p[1] * a + p[2] * b;
            let ng = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or(Vec3::Z);
            let t = ng
                .cross(random_unit(rng))
                .normalize_or(ng.any_orthonormal_vector());
            let angle = rng.random_range(-degrees..degrees).to_radians();
            let dir = t * angle.cos() + ng * angle.sin();
            let back = rng.random_range(0.02..0.6) * diag;
            Shot {
                ray: Ray::new(on - dir * back, dir),
                must_hit: false,
            }
        })
        .collect()
}

/// Rays exactly along the line of a random grid vertex. On a closed sphere (`closed`), half
/// outwards from inside and half inwards from outside, all must hit; else up and down along it.
pub fn normal_rays(
    mesh: &DisplacedMesh<Builtin>,
    rng: &mut Pcg64Mcg,
    count: usize,
    closed: bool,
) -> Vec<Shot> {
    let n = mesh.n() as i32;
    (0..count)
        .map(|k| {
            let prim = rng.random_range(0..mesh.triangle_count()) as u32;
            let p = rng.random_range(0..=n);
            let q = rng.random_range(0..=n - p);
            let g = [p, q, n - p - q];
            let (base, normal) = mesh.grid_line(prim, &g);
            let ray = if k % 2 == 0 {
                Ray::new(base - normal * 0.5, normal)
            } else {
                Ray::new(base + normal * 0.5, -normal)
            };
            Shot {
                ray,
                must_hit: closed,
            }
        })
        .collect()
}

/// A random point of the shell of a random base triangle: `P(w) + s n(w)`, `s` in the shell's
/// height range.
fn shell_point(mesh: &DisplacedMesh<Builtin>, rng: &mut Pcg64Mcg) -> Vec3 {
    let (prim, p, nrm) = crate::lab::rays::random_base_sample(mesh, rng);
    let [lo, hi] = mesh.info(prim).shell;
    p + nrm * rng.random_range(lo..=hi)
}

/// `count` rays starting inside `mesh`'s shells, in random directions.
pub fn in_shell_rays(mesh: &DisplacedMesh<Builtin>, rng: &mut Pcg64Mcg, count: usize) -> Vec<Shot> {
    (0..count)
        .map(|_| Shot {
            ray: Ray::new(shell_point(mesh, rng), random_unit(rng)),
            must_hit: false,
        })
        .collect()
}

/// Rays from outside through a point `X` of the shell, as segments: ending at `X` (`tfar` = 1),
/// or starting there (`tnear` = 1).
pub fn segment_rays(mesh: &DisplacedMesh<Builtin>, rng: &mut Pcg64Mcg, count: usize) -> Vec<Shot> {
    let (centre, radius) = rays::bounding_sphere(mesh);
    (0..count)
        .map(|k| {
            let x = shell_point(mesh, rng);
            let o = centre + random_unit(rng) * (2.0 * radius.max(1e-30));
            let ray = Ray::new(o, x - o);
            let ray = match k % 3 {
                0 => ray.segment(0.0, 1.0),
                1 => ray.segment(rng.random_range(0.0..1.0), 1.0),
                _ => ray.segment(1.0, f32::INFINITY),
            };
            Shot {
                ray,
                must_hit: false,
            }
        })
        .collect()
}

/// The unit square `[0,1]² × {0}` as two triangles, with the given vertex normals.
pub fn quad(normals: &[Vec3; 4]) -> MeshData {
    MeshData {
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)],
        normals: normals.to_vec(),
        uvs: Some(vec![Vec2::ZERO, Vec2::X, Vec2::Y, Vec2::ONE]),
        triangles: vec![[0, 1, 2], [1, 3, 2]],
    }
}

/// A closed octahedron of circumradius 1, radial normals, a small fbm.
pub fn octahedron(n: u32) -> Result<DisplacedMesh<Builtin>> {
    let positions = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    let mut triangles = Vec::new();
    for &x in &[0u32, 1] {
        for &y in &[2u32, 3] {
            for &z in &[4u32, 5] {
                let (px, py, pz) = (
                    positions[x as usize],
                    positions[y as usize],
                    positions[z as usize],
                );
                // Outward: (py - px) x (pz - px) along the face's outward direction.
                let ng = (py - px).cross(pz - px);
                if ng.dot(px + py + pz) > 0.0 {
                    triangles.push([x, y, z]);
                } else {
                    triangles.push([x, z, y]);
                }
            }
        }
    }
    let data = MeshData {
        normals: positions.clone(),
        uvs: None,
        positions,
        triangles,
    };
    build(
        data,
        n,
        Builtin::Fbm(Fbm {
            amplitude: 0.02,
            frequency: 3.0,
            octaves: 3,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 11,
        }),
    )
}

/// Configurations of the tilted-normals case: random quads with vertex normals tilted up to 80
/// degrees and sine displacements up to twice the quad's size, each compared with `pretess`.
pub const TILTED_CONFIGS: usize = 24;

/// One configuration of the tilted-normals case: a quad's four vertex normals, a sine
/// displacement, a resolution, and its share of the case's rays.
pub struct TiltedConfig {
    /// The four vertex normals (of a quad of two triangles).
    pub normals: [Vec3; 4],
    /// The displacement.
    pub displacement: Builtin,
    /// The grid resolution.
    pub n: u32,
    /// Rays to shoot.
    pub rays: usize,
}

/// Configuration `k` of [`TILTED_CONFIGS`], drawn from `rng`, for a case of `rays` rays:
/// normals tilted up to 80 degrees in random directions, amplitudes log-uniform in [0.003, 2].
pub fn tilted_config(rng: &mut Pcg64Mcg, k: usize, rays: usize) -> TiltedConfig {
    let max_tilt = 80f32.to_radians();
    let normals = [0; 4].map(|_| {
        let tilt = rng.random_range(0.0..max_tilt);
        let az = rng.random_range(0.0..std::f32::consts::TAU);
        Vec3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos())
    });
    let amplitude = 0.003 * (2.0f32 / 0.003).powf(rng.random());
    let displacement = Builtin::Sine(Sine {
        amplitude,
        frequency: rng.random_range(0.3..3.0),
        axis: random_unit(rng),
    });
    TiltedConfig {
        normals,
        displacement,
        n: [4, 8, 16][k % 3],
        rays: rays / TILTED_CONFIGS + (k < rays % TILTED_CONFIGS) as usize,
    }
}

fn tilted_normals(device: &Device, rng: &mut Pcg64Mcg, rays: usize) -> Result<CaseResult> {
    let mut total = CaseResult {
        reference: "pretess".into(),
        pretess_leaks: Some(0),
        pretess_mismatches: Some(0),
        pretess_errors: Some(0),
        ..Default::default()
    };
    for k in 0..TILTED_CONFIGS {
        let c = tilted_config(rng, k, rays);
        match DisplacedMesh::new(quad(&c.normals), c.n, c.displacement) {
            Err(_) => total.errors += 1,
            Ok(mesh) => {
                let b = Bench::new(device, mesh, true)?;
                total.merge(&b.shoot(&random(&b.mesh, c.rays, rng.random())));
            }
        }
    }
    Ok(total)
}

/// Quads whose shells fold, each against `pretess` on its share of the rays.
fn folded_shell(device: &Device, rng: &mut Pcg64Mcg, rays: usize) -> Result<CaseResult> {
    let tilt = |x: f32, y: f32| Vec3::new(x, y, 0.18).normalize();
    let towards = [
        tilt(1.0, 1.0),
        tilt(-1.0, 1.0),
        tilt(1.0, -1.0),
        tilt(-1.0, -1.0),
    ];
    let inwards = [
        Vec3::Z,
        -Vec3::Z,
        Vec3::Z,
        Vec3::new(0.3, 0.2, 1.0).normalize(),
    ];
    let in_face = [
        Vec3::X,
        Vec3::Z,
        Vec3::new(0.2, 0.3, 1.0).normalize(),
        Vec3::Z,
    ];
    let sine = |amplitude: f32| {
        Builtin::Sine(Sine {
            amplitude,
            frequency: 1.0,
            axis: Vec3::new(1.0, 0.4, 0.0).normalize(),
        })
    };
    let configs = [
        (towards, sine(1.0), 8),
        (towards, sine(0.3), 16),
        (towards, sine(0.6), 32),
        (inwards, sine(0.2), 16),
        (in_face, sine(0.2), 16),
        (inwards, Builtin::Constant(Constant(0.1)), 32),
    ];
    let mut total = CaseResult::default();
    let shares = configs.len();
    for (k, (normals, d, n)) in configs.into_iter().enumerate() {
        let b = Bench::new(device, build(quad(&normals), n, d)?, true)?;
        let count = rays / shares + (k < rays % shares) as usize;
        total.merge(&b.shoot(&random(&b.mesh, count, rng.random())));
    }
    Ok(total)
}

/// Random quads with normals tilted 60 to 150 degrees from the face, against `pretess`.
fn normals_past_90(device: &Device, rng: &mut Pcg64Mcg, rays: usize) -> Result<CaseResult> {
    let mut total = CaseResult::default();
    for k in 0..TILTED_CONFIGS {
        let normals = [0; 4].map(|_| {
            let tilt = rng.random_range(60f32.to_radians()..150f32.to_radians());
            let az = rng.random_range(0.0..std::f32::consts::TAU);
            Vec3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos())
        });
        let d = Builtin::Sine(Sine {
            amplitude: 0.003 * (1.0f32 / 0.003).powf(rng.random()),
            frequency: rng.random_range(0.3..3.0),
            axis: random_unit(rng),
        });
        let b = Bench::new(device, build(quad(&normals), [4, 8, 16][k % 3], d)?, true)?;
        let count = rays / TILTED_CONFIGS + (k < rays % TILTED_CONFIGS) as usize;
        total.merge(&b.shoot(&random(&b.mesh, count, rng.random())));
    }
    Ok(total)
}

/// Bad rays: none may hit, through any entry point, in the walk or `pretess`.
pub fn bad_ray_list() -> Vec<Ray> {
    let (nan, inf) = (f32::NAN, f32::INFINITY);
    let o = Vec3::new(0.1, 0.2, 0.05);
    let d = Vec3::new(0.3, -0.2, 1.0);
    let mut list = Vec::new();
    for bad in [nan, inf, -inf] {
        for axis in 0..3 {
            let mut bo = o;
            bo[axis] = bad;
            list.push(Ray::new(bo, d));
            let mut bd = d;
            bd[axis] = bad;
            list.push(Ray::new(o, bd));
        }
        list.push(Ray::new(Vec3::splat(bad), Vec3::splat(bad)));
    }
    list.push(Ray::new(o, Vec3::ZERO));
    list.push(Ray::new(o, Vec3::new(0.0, -0.0, 0.0)));
    list.push(Ray::new(o, d).segment(1.0, 0.5));
    list.push(Ray::new(o, d).segment(0.0, -1.0));
    list.push(Ray::new(o, d).segment(inf, inf));
    list.push(Ray::new(o, d).segment(nan, inf));
    list.push(Ray::new(o, d).segment(0.0, nan));
    list.push(Ray::new(o, d).segment(nan, nan));
    list
}

fn bad_rays(device: &Device, rays: usize) -> Result<CaseResult> {
    let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?;
    let pre = b.pretess.as_ref().expect("pretess");
    let list = bad_ray_list();
    let good = Ray::new(Vec3::ZERO, Vec3::new(0.3, -0.2, 1.0));
    let rounds = rays.div_ceil(list.len()).clamp(1, 64);
    let mut r = CaseResult {
        n: 16,
        reference: "none".into(),
        pretess_leaks: Some(0),
        pretess_errors: Some(0),
        ..Default::default()
    };
    let check = |scene: &Scene| -> u64 {
        let mut errors = 0;
        for ray in &list {
            errors += scene.intersect1(ray).is_some() as u64;
            errors += scene.occluded1(ray) as u64;
        }
        // Packets: bad lanes next to a good one.
        for width in [4usize, 8, 16] {
            for chunk in list.chunks(width - 1) {
                let mut lanes: Vec<Option<Ray>> = vec![Some(good)];
                lanes.extend(chunk.iter().map(|r| Some(*r)));
                lanes.resize(width, None);
                let hits = scene.intersect_packet(&lanes);
                errors += hits[0].is_none() as u64;
                errors += hits[1..].iter().filter(|h| h.is_some()).count() as u64;
            }
        }
        errors
    };
    for _ in 0..rounds {
        r.rays += list.len() as u64;
        r.errors += check(&b.walk);
        *r.pretess_errors.as_mut().unwrap() += check(pre);
    }
    r.errors += b.panics();
    Ok(r)
}

/// Finite but extreme rays: no panic, any hit within `[tnear, tfar]` (and the same answer as
/// `pretess` is not required: single precision cannot represent them faithfully).
fn extreme_rays(device: &Device, rng: &mut Pcg64Mcg, rays: usize) -> Result<CaseResult> {
    let b = Bench::new(device, sphere_mesh(3, 1.0, Vec3::ZERO, 16)?, true)?;
    let list: Vec<Ray> = (0..rays)
        .map(|k| {
            let o = random_unit(rng) * 0.5;
            let d = random_unit(rng);
            match k % 6 {
                0 => Ray::new(o, d * 1e-30),
                1 => Ray::new(o, d * 1e30),
                2 => Ray::new(o, d * f32::MIN_POSITIVE),
                3 => Ray::new(d * 1e30, -d),
                4 => Ray::new(o, d).segment(0.0, f32::MAX),
                _ => Ray::new(o, d).segment(-f32::MAX, f32::MAX),
            }
        })
        .collect();
    let shots: Vec<Shot> = list
        .iter()
        .map(|&ray| Shot {
            ray,
            must_hit: false,
        })
        .collect();
    let mut r = tally(&shots, |s| {
        let start = std::time::Instant::now();
        let hit = b.walk.intersect1(&s.ray);
        let us = start.elapsed().as_secs_f32() * 1e6;
        let _ = b.walk.occluded1(&s.ray);
        CaseResult {
            rays: 1,
            errors: hit.is_some_and(|h| !hit_in_range(&s.ray, &h)) as u64,
            ray_us: vec![us],
            ..Default::default()
        }
    });
    retime(&mut r.ray_us, &shots, |ray| {
        b.walk.intersect1(ray);
    });
    r.n = 16;
    r.errors += b.panics();
    r.reference = "none".into();
    Ok(r)
}

/// One bad construction input and (part of) the text its error must have.
pub struct BadInput {
    /// The case's name.
    pub name: &'static str,
    /// The mesh data.
    pub data: MeshData,
    /// The grid resolution.
    pub n: u32,
    /// The displacement.
    pub displacement: Builtin,
    /// A part of the error text it must give.
    pub expected: &'static str,
}

/// Bad constructions, one per error the constructor can give (see also tests/mesh_errors.rs).
pub fn bad_inputs() -> Vec<BadInput> {
    let good = || quad(&[Vec3::Z; 4]);
    let case = |name, f: &dyn Fn(&mut MeshData), n, expected| {
        let mut data = good();
        f(&mut data);
        BadInput {
            name,
            data,
            n,
            displacement: Builtin::Constant(Constant(0.01)),
            expected,
        }
    };
    let mut list = vec![
        case(
            "empty",
            &|m| *m = MeshData::default(),
            8,
            "mesh is empty: no vertices",
        ),
        case(
            "no triangles",
            &|m| m.triangles.clear(),
            8,
            "mesh is empty: no triangles",
        ),
        case("N = 0", &|_| {}, 0, "grid resolution N = 0 is out of range"),
        case(
            "N too large",
            &|_| {},
            MAX_N + 1,
            "out of range (1 to 32768)",
        ),
        case(
            "NaN position",
            &|m| m.positions[0].x = f32::NAN,
            8,
            "position 0 is not finite",
        ),
        case(
            "inf position",
            &|m| m.positions[3].z = f32::INFINITY,
            8,
            "position 3 is not finite",
        ),
        case(
            "NaN normal",
            &|m| m.normals[1].y = f32::NAN,
            8,
            "normal 1 is not finite",
        ),
        case(
            "inf uv",
            &|m| m.uvs.as_mut().unwrap()[2].y = f32::INFINITY,
            8,
            "uv 2 is not finite",
        ),
        case(
            "zero normal",
            &|m| m.normals[3] = Vec3::ZERO,
            8,
            "vertex normal 3 has zero length",
        ),
        case(
            "tiny normal",
            &|m| m.normals[3] = Vec3::splat(1e-40),
            8,
            "vertex normal 3 has zero length",
        ),
        case(
            "index out of range",
            &|m| m.triangles[0][2] = u32::MAX,
            8,
            "refers to vertex 4294967295",
        ),
        case(
            "zero area",
            &|m| m.triangles[1] = [3, 3, 2],
            8,
            "triangle 1 has zero area",
        ),
        case(
            "sliver",
            &|m| m.positions[2] = Vec3::new(0.5, 1e-8, 0.0),
            8,
            "triangle 0 has zero area",
        ),
        case(
            "short normals",
            &|m| {
                m.normals.pop();
            },
            8,
            "normals has 3 entries",
        ),
    ];
    list.push(BadInput {
        name: "infinite displacement",
        data: good(),
        n: 8,
        displacement: Builtin::Constant(Constant(f32::INFINITY)),
        expected: "displacement bounds of triangle 0 are invalid",
    });
    list.push(BadInput {
        name: "NaN displacement",
        data: good(),
        n: 8,
        displacement: Builtin::Sine(Sine {
            amplitude: f32::NAN,
            frequency: 1.0,
            axis: Vec3::X,
        }),
        expected: "displacement bounds of triangle 0 are invalid",
    });
    list
}

fn bad_meshes() -> CaseResult {
    let list = bad_inputs();
    let mut r = CaseResult {
        rays: list.len() as u64,
        reference: "none".into(),
        ..Default::default()
    };
    for b in list {
        // A panic is a failure too, shown with its text.
        let outcome =
            crate::panic::catch(|| DisplacedMesh::new(b.data, b.n, b.displacement).map(|_| ()));
        let fine = matches!(&outcome, Ok(Err(e)) if e.to_string().contains(b.expected));
        if !fine {
            r.errors += 1;
            r.failed.push(format!(
                "{}: {:?}",
                b.name,
                outcome.map(|o| o.err().map(|e| e.to_string()))
            ));
        }
    }
    r
}

/// The nearest microtriangle of patch `id` hit by `ray` within `[tnear, tfar]`, by the
/// watertight test on every cell of the patch: its `t` and cell (for debugging a walk patch by
/// patch; [`brute_force`] is the reference).
pub fn patch_brute_force<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    ray: &Ray,
) -> Option<(f32, Cell)> {
    let (patch, n) = (mesh.patch(id), mesh.n());
    let wt = WatertightRay::new(ray.origin, ray.dir);
    let mut best: Option<(f32, Cell)> = None;
    for idx in 0..n * n {
        let c = Cell::from_index(idx, n);
        if !c.vertices().iter().all(|g| patch.contains(g)) {
            continue;
        }
        let p = c
            .vertices()
            .map(|g| mesh.surface_vertex(patch.prim, &g).point);
        if let Some(x) = wt.intersect(p[0], p[1], p[2], ray.tnear, ray.tfar)
            && best.is_none_or(|b| x.t < b.0)
        {
            best = Some((x.t, c));
        }
    }
    best
}

/// The nearest microtriangle of base triangle `prim` hit by `ray`, by brute force over a
/// hierarchy of the grid: sub-triangles of the grid are culled by [`node_box`], halved while
/// their side is even, and the cells of the rest are tested exactly as the walk tests them
/// (watertight test in double precision on the single-precision vertices, `t` refined in
/// double precision).
pub fn brute_force<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    prim: u32,
    ray: &Ray,
) -> Option<RefHit> {
    let n = mesh.n() as i32;
    // The rays the walk traces (and Embree can), see `walk::MIN_DIRECTION`.
    crate::walk::WalkRay::new(ray.origin, ray.dir)?;
    if !(ray.tnear <= ray.tfar) {
        return None;
    }
    let wt = WatertightRay::new(ray.origin, ray.dir);
    let (o, d) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
    let mut best: Option<RefHit> = None;
    let mut stack: Vec<([GridVertex; 3], i32)> = vec![([[n, 0, 0], [0, n, 0], [0, 0, n]], n)];
    while let Some((c, m)) = stack.pop() {
        let tmax = best.map_or(ray.tfar, |b| b.t);
        let (bl, bh) = node_box(mesh, prim, &c);
        if !ray_box(o, d, bl, bh, ray.tnear as f64, tmax as f64) {
            continue;
        }
        if m % 2 == 1 {
            // Test every cell of the sub-triangle: a lower one is where each coordinate is at
            // least its corners' minimum, an upper one where each is at most their maximum.
            let min = [0, 1, 2].map(|k| c[0][k].min(c[1][k]).min(c[2][k]));
            let max = [0, 1, 2].map(|k| c[0][k].max(c[1][k]).max(c[2][k]));
            let lower = min[0] + min[1] + min[2] == n - m;
            let inside = |g: &GridVertex| {
                (0..3).all(|k| {
                    if lower {
                        g[k] >= min[k]
                    } else {
                        g[k] <= max[k]
                    }
                })
            };
            for i in min[0].max(0)..max[0] {
                for j in min[1].max(0)..max[1] {
                    for upper in [false, true] {
                        let Some(cell) = Cell::at(i, j, upper, n as u32) else {
                            continue;
                        };
                        let g = cell.vertices();
                        if !g.iter().all(inside) {
                            continue;
                        }
                        let tmax = best.map_or(ray.tfar, |b| b.t);
                        let p = g.map(|g| mesh.surface_vertex(prim, &g).point);
                        let Some(hit) = wt.intersect(p[0], p[1], p[2], ray.tnear, tmax) else {
                            continue;
                        };
                        let t = match refine(ray.origin, ray.dir, p[0], p[1], p[2]) {
                            Some((t, _)) if (t as f32) >= ray.tnear && (t as f32) <= tmax => {
                                t as f32
                            }
                            Some(_) => continue,
                            None => hit.t,
                        };
                        best = Some(RefHit { t, prim, cell });
                    }
                }
            }
            continue;
        }
        let mid = |a: &GridVertex, b: &GridVertex| [0, 1, 2].map(|k| (a[k] + b[k]) / 2);
        let (ab, bc, ca) = (mid(&c[0], &c[1]), mid(&c[1], &c[2]), mid(&c[2], &c[0]));
        let h = m / 2;
        stack.push(([c[0], ab, ca], h));
        stack.push(([ab, c[1], bc], h));
        stack.push(([ca, bc, c[2]], h));
        stack.push(([bc, ca, ab], h));
    }
    best
}

/// A box containing the microtriangles of the sub-triangle of base triangle `prim` with grid
/// corners `c`: of its corner lines over the shell's height range (the convex hull of those six
/// points contains the columns), padded for rounding of the grid points.
pub fn node_box<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    prim: u32,
    c: &[GridVertex; 3],
) -> (DVec3, DVec3) {
    let [lo, hi] = mesh.info(prim).shell;
    let mut bl = DVec3::INFINITY;
    let mut bh = DVec3::NEG_INFINITY;
    for g in c {
        let (base, normal) = mesh.grid_line(prim, g);
        for s in [lo, hi] {
            let q = base.as_dvec3() + s as f64 * normal.as_dvec3();
            bl = bl.min(q);
            bh = bh.max(q);
        }
    }
    let pad = 1e-5 * (bh - bl).max_element() + 1e-6 * bl.abs().max(bh.abs()).max_element();
    (bl - pad, bh + pad)
}

/// Whether the ray meets the box within `[t0, t1]` (slabs in double precision, padded).
fn ray_box(o: DVec3, d: DVec3, lo: DVec3, hi: DVec3, t0: f64, t1: f64) -> bool {
    let (mut a, mut b) = (t0 - 1e-9 * t0.abs(), t1 + 1e-9 * t1.abs());
    for k in 0..3 {
        if d[k] == 0.0 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return false;
            }
            continue;
        }
        let (x, y) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        let (x, y) = (x.min(y), x.max(y));
        a = a.max(x);
        b = b.min(y);
        if a > b {
            return false;
        }
    }
    true
}

/// The report as a table.
pub fn table(report: &Report) -> String {
    let opt = |x: Option<u64>| x.map_or("-".to_string(), |v| v.to_string());
    let mut s = format!(
        "{:<22} {:>5} {:>9} {:>6} {:>10} {:>6} {:>8} {:>12} {:>8} {:>8} {:>9} {:>13} {:>9} {:>10}\n",
        "case",
        "N",
        "rays",
        "leaks",
        "mismatches",
        "errors",
        "general",
        "reference",
        "pt leaks",
        "pt mism",
        "pt errors",
        "max rel t err",
        "median us",
        "slowest us"
    );
    for c in &report.cases {
        s += &format!(
            "{:<22} {:>5} {:>9} {:>6} {:>10} {:>6} {:>8} {:>12} {:>8} {:>8} {:>9} {:>13.1e} {:>9.1} {:>10.1}\n",
            c.name,
            c.n,
            c.rays,
            c.leaks,
            c.mismatches,
            c.errors,
            c.general,
            c.reference,
            opt(c.pretess_leaks),
            opt(c.pretess_mismatches),
            opt(c.pretess_errors),
            c.max_rel_t_err,
            c.median_ray_us,
            c.slowest_ray_us
        );
    }
    s += &format!(
        "total: {} rays, {} leaks, {} mismatches, {} errors, {} general triangles; pretess {} leaks, {} \
         mismatches, {} errors; {:.1} s\n",
        report.total_rays,
        report.total_leaks,
        report.total_mismatches,
        report.total_errors,
        report.total_general,
        report.total_pretess_leaks,
        report.total_pretess_mismatches,
        report.total_pretess_errors,
        report.seconds
    );
    s
}
