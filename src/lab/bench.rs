//! `bench`: the three ways of getting a displaced surface into Embree, side by side on the same
//! scene and the same camera rays: `walk` (ours, at grid resolution N), `pretess` (the walk's
//! microtriangles as plain Embree triangles) and `subdiv` (Embree's displaced subdivision at
//! tessellation rate L, [`crate::lab::oracle`]).
//!
//! Every row is built, traced on all cores, its hits kept and its scene dropped. The finest
//! `subdiv` rate that fits the memory budget (or the one asked for) is the reference every row
//! is measured against, traced with a guard against the pinholes of Embree's tessellation
//! ([`metrics::trace_guarded`]); each row is also measured against the reference at half that
//! rate, and the difference shows how much the figures still depend on the oracle's own
//! resolution (the doubling check).

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use crate::embree::{Device, Hit, Ray, Scene};
use crate::error::{Error, Result};
use crate::geometry;
use crate::lab::compare;
use crate::lab::heap;
use crate::lab::metrics::{self, ErrorMetrics};
use crate::lab::oracle;
use crate::lab::scenes::SceneSpec;
use crate::mesh::DisplacedMesh;

/// The three methods, and the walk without patches (the paper's walk over whole triangles,
/// to measure what the patch hierarchy gains).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The walk of this crate.
    Walk,
    #[serde(rename = "walk-flat")]
    /// The paper's walk: no patches, no hierarchy.
    WalkFlat,
    /// The walk's microtriangles as Embree triangles.
    Pretess,
    /// Embree's displaced subdivision surfaces.
    Subdiv,
}

impl Method {
    /// The method's name as the command line and the reports spell it.
    pub fn name(self) -> &'static str {
        match self {
            Method::Walk => "walk",
            Method::WalkFlat => "walk-flat",
            Method::Pretess => "pretess",
            Method::Subdiv => "subdiv",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Method> {
        match s {
            "walk" => Ok(Method::Walk),
            "walk-flat" => Ok(Method::WalkFlat),
            "pretess" => Ok(Method::Pretess),
            "subdiv" => Ok(Method::Subdiv),
            _ => Err(Error::InvalidArgument(format!(
                "unknown method {s:?} (walk, walk-flat, pretess or subdiv)"
            ))),
        }
    }
}

/// Bytes a method is expected to need for `triangles` base triangles at resolution `n` (N or
/// L), Embree's and ours, at the peak of its build, before it is built. `pretess`: 8.5 times
/// its vertex and index buffers ([`crate::pretess::buffer_bytes`]), which it holds in
/// per-triangle lists, merged lists and Embree's copy while Embree builds its BVH;
/// `subdiv`: [`oracle::estimate_bytes`]; `walk`: the base mesh.
pub fn estimate_bytes(method: Method, triangles: usize, n: u32) -> u64 {
    let t = triangles as u64;
    let n64 = n as u64;
    match method {
        Method::Walk | Method::WalkFlat => t * 200,
        Method::Pretess => {
            // Measured on Embree 4.3.3 (terrain, N = 4..64): Embree's peak is 6 times the
            // buffers and our build-time heap 2 times.
            let buffers = t * ((n64 + 1) * (n64 + 2) / 2 * 12 + n64 * n64 * 12);
            buffers * 17 / 2
        }
        Method::Subdiv => oracle::estimate_bytes(triangles, n),
    }
}

/// A built scene and what building it cost.
pub struct Built {
    /// The committed scene.
    pub scene: Scene,
    /// The mesh the walk traces (walk methods only), for shading its hits.
    pub mesh: Option<Arc<DisplacedMesh<crate::displacement::Builtin>>>,
    /// Wall time of mesh validation, geometry setup and commit.
    pub build_ms: f64,
    /// Bytes Embree holds for it after the commit (its memory monitor).
    pub embree_bytes: i64,
    /// The most bytes Embree held during the build.
    pub embree_peak_bytes: i64,
    /// Rust heap kept alive by it after the build, when the counting allocator is installed.
    pub heap_bytes: Option<i64>,
    /// The most Rust heap used during the build above what was live before it.
    pub heap_peak_bytes: Option<i64>,
}

impl Built {
    /// Embree's bytes plus ours.
    pub fn memory_bytes(&self) -> i64 {
        self.embree_bytes + self.heap_bytes.unwrap_or(0).max(0)
    }
}

/// Builds `spec` with `method` at resolution `n`, refusing (with [`Error::TooLarge`], before
/// allocating anything) when [`estimate_bytes`] exceeds `budget`.
pub fn build(
    device: &Device,
    spec: &SceneSpec,
    method: Method,
    n: u32,
    budget: u64,
) -> Result<Built> {
    let estimate = estimate_bytes(method, spec.mesh.triangles.len(), n);
    if estimate > budget {
        return Err(Error::TooLarge {
            what: format!(
                "{} at {} = {n} on {} triangles (estimated)",
                method.name(),
                if method == Method::Subdiv { "L" } else { "N" },
                spec.mesh.triangles.len()
            ),
            bytes: estimate,
            budget,
        });
    }
    let (embree0, heap0) = (device.memory().current(), heap::current());
    device.memory().reset_peak();
    heap::reset_peak();
    let start = Instant::now();
    let mesh_n = if method == Method::Subdiv { 1 } else { n };
    let mesh = DisplacedMesh::new(spec.mesh.clone(), mesh_n, spec.displacement.clone())?;
    let (scene, mesh) = match method {
        Method::Walk => {
            let mesh = Arc::new(mesh);
            (compare::walk_scene(device, &mesh)?, Some(mesh))
        }
        Method::WalkFlat => {
            let mesh = Arc::new(mesh.with_patches(1)?.without_hierarchy());
            (compare::walk_scene(device, &mesh)?, Some(mesh))
        }
        Method::Pretess => {
            // The microtriangles are in Embree's buffers now: pretess keeps nothing of ours.
            let scene = compare::pretess_scene(device, &mesh, budget)?;
            drop(mesh);
            (scene, None)
        }
        Method::Subdiv => (
            oracle::subdiv_scene(device, Arc::new(mesh), n as f32)?,
            None,
        ),
    };
    let build_ms = start.elapsed().as_secs_f64() * 1e3;
    let heap_bytes = heap::current().zip(heap0).map(|(a, b)| a - b);
    let heap_peak_bytes = heap::peak().zip(heap0).map(|(a, b)| a - b);
    Ok(Built {
        scene,
        mesh,
        build_ms,
        embree_bytes: device.memory().current() - embree0,
        embree_peak_bytes: device.memory().peak() - embree0,
        heap_bytes,
        heap_peak_bytes,
    })
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Camera rays: one per pixel of a `width x height` image of the scene's camera.
    pub width: u32,
    /// Height of the ray image.
    pub height: u32,
    /// Grid resolutions of the walk rows.
    pub walk_ns: Vec<u32>,
    /// Grid resolutions of the pretess rows.
    pub pretess_ns: Vec<u32>,
    /// `subdiv` rates, ascending. The finest one built is the reference unless `oracle_rate`.
    pub subdiv_rates: Vec<u32>,
    /// The reference rate; `None`: the finest of `subdiv_rates` within the budget.
    pub oracle_rate: Option<u32>,
    /// Bytes any one build may need (estimated beforehand).
    pub budget: u64,
}

/// Powers of two from `lo` to `hi`.
pub fn doublings(lo: u32, hi: u32) -> Vec<u32> {
    std::iter::successors(Some(lo), |&n| n.checked_mul(2))
        .take_while(|&n| n <= hi)
        .collect()
}

impl BenchConfig {
    /// The full run: walk N = 4..1024, pretess the same N, subdiv L = 4..1024 (each within an
    /// 8 GiB budget), on 256 x 192 rays.
    pub fn full() -> BenchConfig {
        BenchConfig {
            width: 256,
            height: 192,
            walk_ns: doublings(4, 1024),
            pretess_ns: doublings(4, 1024),
            subdiv_rates: doublings(4, 1024),
            oracle_rate: None,
            budget: 8 << 30,
        }
    }

    /// A run that finishes in under a minute on 2 cores: 80 x 60 rays, walk N = 4..1024,
    /// pretess and subdiv within a 1 GiB budget.
    pub fn quick() -> BenchConfig {
        BenchConfig {
            width: 80,
            height: 60,
            budget: 1 << 30,
            ..BenchConfig::full()
        }
    }
}

/// One measured row.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The method.
    pub method: Method,
    /// N for walk and pretess, L for subdiv.
    pub n: u32,
    /// Build time in milliseconds.
    pub build_ms: f64,
    /// The fastest of the traces of all the rays on all cores (traces shorter than 0.2 s are
    /// repeated, up to 20 times).
    pub trace_ms: f64,
    /// Millions of rays a second, all threads.
    pub mrays_per_s: f64,
    /// Embree's bytes plus our heap, kept after the build.
    pub memory_bytes: i64,
    /// Bytes Embree holds after the build.
    pub embree_bytes: i64,
    /// Rust heap kept by the build (with the counting allocator).
    pub heap_bytes: Option<i64>,
    /// Peaks during the build (Embree's, and our heap's above what was live before).
    pub embree_peak_bytes: i64,
    /// Most Rust heap used during the build.
    pub heap_peak_bytes: Option<i64>,
    /// Rays that hit.
    pub hits: u64,
    /// Against the reference at `oracle_rate`.
    pub mismatch_frac: f64,
    /// RMS of the relative `t` error against the reference.
    pub rms_rel_t_err: f64,
    /// 99th percentile of the relative `t` error.
    pub p99_rel_t_err: f64,
    /// Largest relative `t` error.
    pub max_rel_t_err: f64,
    /// Mean angle between the geometric normals and the reference's, in degrees.
    pub mean_normal_angle_deg: f64,
    /// The same two figures against the reference at half the rate (the doubling check).
    pub mismatch_frac_half_ref: f64,
    /// RMS of the relative `t` error against the reference at half its rate.
    pub rms_rel_t_err_half_ref: f64,
    /// Walk only: microtriangles tested per ray walked into a shell.
    pub cells_per_walk: Option<f64>,
    /// Walk only: walks (one per patch whose shell box a ray reached) per ray.
    pub walks_per_ray: Option<f64>,
    /// Walk only: microtriangles tested per ray traced (`cells_per_walk * walks_per_ray`).
    pub cells_per_ray: Option<f64>,
    /// Walk only: displacement evaluations per ray traced.
    pub height_evals_per_ray: Option<f64>,
    /// Walk only: sub-triangle bounds computed per ray traced (the hierarchy inside patches).
    pub bounds_per_ray: Option<f64>,
    /// This row is the reference itself.
    pub reference: bool,
    /// The doubling check passes: measuring against the reference at half its rate moves both
    /// the RMS figure and the mismatch fraction by less than the figure itself (so the row's
    /// error is resolved by the oracle, not the oracle's own). False for the reference row.
    pub resolved: bool,
}

/// A configuration left out, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    /// The method.
    pub method: Method,
    /// Its resolution or rate.
    pub n: u32,
    /// Why it was skipped.
    pub reason: String,
}

/// Everything a bench run measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The scene's name.
    pub scene: String,
    /// Rays traced per row.
    pub rays: u64,
    /// Width of the ray image.
    pub width: u32,
    /// Height of the ray image.
    pub height: u32,
    /// Base triangles.
    pub triangles: usize,
    /// Threads used.
    pub threads: usize,
    /// The reference's subdivision rate.
    pub oracle_rate: u32,
    /// The rate of the reference's own check (half its rate).
    pub oracle_check_rate: u32,
    /// Reference rays patched by the pinhole guard ([`metrics::trace_guarded`]), at the
    /// reference rate and at the check rate.
    pub oracle_pinholes: usize,
    /// Pinholes patched in the check's rays.
    pub oracle_check_pinholes: usize,
    /// The scene's diagonal, the unit of relative errors.
    pub scene_diagonal: f64,
    /// The memory budget per build.
    pub budget_bytes: u64,
    /// One row per method and resolution.
    pub rows: Vec<Row>,
    /// Configurations over the budget.
    pub skipped: Vec<Skipped>,
}

/// Progress as the bench goes: `(done, total, what is being done now)`.
pub type Progress<'a> = dyn FnMut(usize, usize, &str) + 'a;

struct Measured {
    method: Method,
    n: u32,
    build_ms: f64,
    memory_bytes: i64,
    embree_bytes: i64,
    heap_bytes: Option<i64>,
    embree_peak_bytes: i64,
    heap_peak_bytes: Option<i64>,
    trace_ms: f64,
    hits: Vec<Option<Hit>>,
    /// Subdiv only: the hits traced as a reference ([`metrics::trace_guarded`]) and how many
    /// pinholes that patched.
    guarded: Option<(Vec<Option<Hit>>, usize)>,
    cells_per_walk: Option<f64>,
    walks_per_ray: Option<f64>,
    cells_per_ray: Option<f64>,
    height_evals_per_ray: Option<f64>,
    bounds_per_ray: Option<f64>,
}

/// How far the guard's companion rays are turned (radians): far wider than Embree's cracks
/// (about 1e-6 of the distance), far narrower than a pixel of the bench's images.
pub const GUARD_EPS: f32 = 2e-5;

/// Builds, traces (keeping the hits), and drops the scene.
fn measure(
    device: &Device,
    spec: &SceneSpec,
    method: Method,
    n: u32,
    budget: u64,
    rays: &[Ray],
) -> Result<Measured> {
    let built = build(device, spec, method, n, budget)?;
    let log = matches!(method, Method::Walk | Method::WalkFlat)
        .then(|| built.scene.geometry(0).and_then(geometry::callback_log))
        .flatten()
        .cloned();
    if let Some(l) = &log {
        l.reset_counters();
    }
    // Short traces are repeated (same rays, same hits) for up to 0.2 s and the fastest kept.
    let (hits, mut elapsed) = metrics::trace(&built.scene, rays);
    let (mut spent, mut repeats) = (elapsed, 1);
    while spent.as_secs_f64() < 0.2 && repeats < 20 {
        let (_, again) = metrics::trace(&built.scene, rays);
        elapsed = elapsed.min(again);
        spent += again;
        repeats += 1;
    }
    let (mut cells_per_walk, mut walks_per_ray) = (None, None);
    let (mut cells_per_ray, mut height_evals_per_ray, mut bounds_per_ray) = (None, None, None);
    if let Some(l) = &log {
        if let Some(e) = l.take_error() {
            return Err(e);
        }
        let c = l.counters();
        let traced = (rays.len().max(1) * repeats) as f64;
        cells_per_walk = Some(c.cells as f64 / c.walks.max(1) as f64);
        walks_per_ray = Some(c.walks as f64 / traced);
        cells_per_ray = Some(c.cells as f64 / traced);
        height_evals_per_ray = Some(c.heights as f64 / traced);
        bounds_per_ray = Some(c.bounds as f64 / traced);
    }
    let guarded =
        (method == Method::Subdiv).then(|| metrics::trace_guarded(&built.scene, rays, GUARD_EPS));
    Ok(Measured {
        method,
        n,
        build_ms: built.build_ms,
        memory_bytes: built.memory_bytes(),
        embree_bytes: built.embree_bytes,
        heap_bytes: built.heap_bytes,
        embree_peak_bytes: built.embree_peak_bytes,
        heap_peak_bytes: built.heap_peak_bytes,
        trace_ms: elapsed.as_secs_f64() * 1e3,
        hits,
        guarded,
        cells_per_walk,
        walks_per_ray,
        cells_per_ray,
        height_evals_per_ray,
        bounds_per_ray,
    })
}

/// Runs the bench on `spec` (its camera's rays), reporting progress to `progress`.
pub fn run(
    device: &Device,
    spec: &SceneSpec,
    config: &BenchConfig,
    progress: &mut Progress,
) -> Result<BenchReport> {
    let rays = metrics::camera_rays(&spec.camera, config.width, config.height);
    let triangles = spec.mesh.triangles.len();
    let probe = DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone())?;
    let diagonal = compare::diagonal(&probe);
    drop(probe);

    let mut rates: Vec<u32> = config.subdiv_rates.clone();
    if let Some(r) = config.oracle_rate {
        rates.retain(|&l| l < r);
        if r >= 2 && !rates.contains(&(r / 2)) {
            rates.push(r / 2);
        }
        rates.push(r);
        rates.sort_unstable();
        rates.dedup();
    }
    let mut plan: Vec<(Method, u32)> = Vec::new();
    plan.extend(config.walk_ns.iter().map(|&n| (Method::Walk, n)));
    plan.extend(config.walk_ns.iter().map(|&n| (Method::WalkFlat, n)));
    plan.extend(config.pretess_ns.iter().map(|&n| (Method::Pretess, n)));
    plan.extend(rates.iter().map(|&l| (Method::Subdiv, l)));

    let mut measured: Vec<Measured> = Vec::new();
    let mut skipped = Vec::new();
    let total = plan.len();
    for (i, &(method, n)) in plan.iter().enumerate() {
        progress(i, total, &format!("{} {}", method.name(), n));
        let estimate = estimate_bytes(method, triangles, n);
        if estimate > config.budget {
            skipped.push(Skipped {
                method,
                n,
                reason: format!(
                    "needs an estimated {} > budget {}",
                    human_bytes(estimate as i64),
                    human_bytes(config.budget as i64)
                ),
            });
            continue;
        }
        measured.push(measure(device, spec, method, n, config.budget, &rays)?);
    }
    progress(total, total, "errors");

    let subdiv: Vec<&Measured> = measured
        .iter()
        .filter(|m| m.method == Method::Subdiv)
        .collect();
    let reference = match config.oracle_rate {
        Some(r) => subdiv.iter().find(|m| m.n == r).copied(),
        None => subdiv.last().copied(),
    }
    .ok_or_else(|| {
        Error::InvalidArgument("no subdiv rate fits the budget: no reference to measure".into())
    })?;
    let oracle_rate = reference.n;
    let (reference_hits, oracle_pinholes) = reference.guarded.as_ref().expect("subdiv row");
    let half = subdiv
        .iter()
        .filter(|m| m.n < oracle_rate)
        .max_by_key(|m| m.n)
        .copied()
        .unwrap_or(reference);
    let (half_hits, check_pinholes) = half.guarded.as_ref().expect("subdiv row");
    let threads = rayon::current_num_threads();
    let rows = measured
        .iter()
        .map(|m| {
            let e: ErrorMetrics = metrics::errors(&m.hits, reference_hits, &rays, diagonal);
            let h = metrics::errors(&m.hits, half_hits, &rays, diagonal);
            Row {
                method: m.method,
                n: m.n,
                build_ms: m.build_ms,
                trace_ms: m.trace_ms,
                mrays_per_s: rays.len() as f64 / (m.trace_ms * 1e3),
                memory_bytes: m.memory_bytes,
                embree_bytes: m.embree_bytes,
                heap_bytes: m.heap_bytes,
                embree_peak_bytes: m.embree_peak_bytes,
                heap_peak_bytes: m.heap_peak_bytes,
                hits: m.hits.iter().filter(|h| h.is_some()).count() as u64,
                mismatch_frac: e.mismatch_frac,
                rms_rel_t_err: e.rms_rel_t_err,
                p99_rel_t_err: e.p99_rel_t_err,
                max_rel_t_err: e.max_rel_t_err,
                mean_normal_angle_deg: e.mean_normal_angle_deg,
                mismatch_frac_half_ref: h.mismatch_frac,
                rms_rel_t_err_half_ref: h.rms_rel_t_err,
                cells_per_walk: m.cells_per_walk,
                walks_per_ray: m.walks_per_ray,
                cells_per_ray: m.cells_per_ray,
                height_evals_per_ray: m.height_evals_per_ray,
                bounds_per_ray: m.bounds_per_ray,
                reference: m.method == Method::Subdiv && m.n == oracle_rate,
                resolved: (e.rms_rel_t_err - h.rms_rel_t_err).abs() < e.rms_rel_t_err
                    && ((e.mismatch_frac - h.mismatch_frac).abs() < e.mismatch_frac
                        || e.mismatch_frac + h.mismatch_frac == 0.0),
            }
        })
        .collect();
    Ok(BenchReport {
        scene: spec.name.clone(),
        rays: rays.len() as u64,
        width: config.width,
        height: config.height,
        triangles,
        threads,
        oracle_rate,
        oracle_check_rate: half.n,
        oracle_pinholes: *oracle_pinholes,
        oracle_check_pinholes: *check_pinholes,
        scene_diagonal: diagonal,
        budget_bytes: config.budget,
        rows,
        skipped,
    })
}

/// `1.5 GiB`, `12.0 MiB`, `800 B`.
pub fn human_bytes(b: i64) -> String {
    let x = b as f64;
    let a = x.abs();
    if a >= (1u64 << 30) as f64 {
        format!("{:.2} GiB", x / (1u64 << 30) as f64)
    } else if a >= (1u64 << 20) as f64 {
        format!("{:.1} MiB", x / (1u64 << 20) as f64)
    } else if a >= 1024.0 {
        format!("{:.1} KiB", x / 1024.0)
    } else {
        format!("{b} B")
    }
}

/// The report as a plain-text table (the doubling check in the last column: how much the RMS
/// figure moves when the reference's rate is halved).
pub fn table(report: &BenchReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "scene {}: {} triangles, {} rays ({}x{}), {} threads; reference subdiv L = {} (check: L = {}; \
         pinholes patched {} and {}); distances relative to the scene diagonal {:.3}",
        report.scene,
        report.triangles,
        report.rays,
        report.width,
        report.height,
        report.threads,
        report.oracle_rate,
        report.oracle_check_rate,
        report.oracle_pinholes,
        report.oracle_check_pinholes,
        report.scene_diagonal
    );
    let _ = writeln!(
        s,
        "{:<8} {:>5} {:>10} {:>10} {:>8} {:>11} {:>9} {:>11} {:>11} {:>11} {:>7} {:>10}",
        "method",
        "N/L",
        "build ms",
        "trace ms",
        "Mrays/s",
        "memory",
        "mismatch",
        "rms rel t",
        "p99 rel t",
        "max rel t",
        "normal°",
        "rms@L/2"
    );
    for r in &report.rows {
        let err = |x: f64| {
            if r.reference {
                "ref".to_string()
            } else {
                format!("{x:.3e}{}", if r.resolved { " " } else { "*" })
            }
        };
        let _ = writeln!(
            s,
            "{:<8} {:>5} {:>10.1} {:>10.1} {:>8.3} {:>11} {:>9} {:>11} {:>11} {:>11} {:>7.3} {:>10}",
            r.method.name(),
            r.n,
            r.build_ms,
            r.trace_ms,
            r.mrays_per_s,
            human_bytes(r.memory_bytes),
            if r.reference {
                "ref".to_string()
            } else {
                format!("{:.2e}", r.mismatch_frac)
            },
            err(r.rms_rel_t_err),
            err(r.p99_rel_t_err),
            err(r.max_rel_t_err),
            r.mean_normal_angle_deg,
            format!("{:.3e}", r.rms_rel_t_err_half_ref),
        );
    }
    let _ = writeln!(
        s,
        "* not resolved by the reference: against subdiv L = {} the RMS figure (or the \
         mismatch) moves by as much as it is (rms@L/2)",
        report.oracle_check_rate
    );
    for k in &report.skipped {
        let _ = writeln!(s, "skipped {} {}: {}", k.method.name(), k.n, k.reason);
    }
    s
}
