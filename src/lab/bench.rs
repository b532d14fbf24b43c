//! `bench`: the ways of getting a displaced surface into Embree, side by side on the same
//! scene and the same rays: `walk` (ours, at grid resolution N, in a scene with Embree's default
//! flags; `walk-compact`, with its compact flag; and `walk-flat`, without the patch
//! hierarchy), `pretess` (the walk's microtriangles as plain Embree triangles, with
//! Embree's default scene flags: what a user picks for speed), `pretess-robust` (the same in
//! Embree's robust mode), `grid` (the same points in Embree's grid primitive,
//! [`crate::lab::grid_prim`]) and `subdiv` (Embree's displaced subdivision at tessellation
//! rate L, [`crate::lab::oracle`]).
//!
//! The rays are the scene camera's ([`RayKind::Primary`]) or one cosine-distributed bounce from
//! each camera hit ([`RayKind::Diffuse`], the incoherent rays of a path tracer), generated once
//! for each N from the walk at that N (the same microtriangles as pretess and grid), and traced
//! by every method at that N; subdiv at rate L traces those of N = L.
//!
//! Every row is built, traced on all cores within a time budget (a row out of time stops early
//! and says so), its hits kept and its scene dropped. The finest `subdiv` rate that fits the
//! memory budget (or the one asked for) is the reference every row is measured against, traced
//! with a guard against the pinholes of Embree's tessellation ([`metrics::trace_guarded`]);
//! each row is also measured against the reference at half that rate, and the difference shows
//! how much the figures still depend on the oracle's own resolution (the doubling check).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::builder::DisplacedMeshBuilder;
use crate::displacement::{Builtin, Displacement};
use crate::embree::{Device, Hit, Ray, Scene};
use crate::error::{Error, Result};
use crate::ffi;
use crate::geometry;
use crate::lab::compare;
use crate::lab::grid_prim;
use crate::lab::heap;
use crate::lab::metrics::{self, ErrorMetrics};
use crate::lab::oracle;
use crate::lab::rays;
use crate::lab::scenes::SceneSpec;
use crate::mesh::DisplacedMesh;

/// The methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The walk of this crate.
    Walk,
    /// The walk in a scene with `RTC_SCENE_FLAG_COMPACT` (Embree's 4-wide BVH over the patches,
    /// where `walk` has Embree's default flags and its 8-wide one).
    #[serde(rename = "walk-compact")]
    WalkCompact,
    /// The walk without patches (the paper's walk over whole triangles, to measure what the
    /// patch hierarchy gains).
    #[serde(rename = "walk-flat")]
    /// The paper's walk: no patches, no hierarchy.
    WalkFlat,
    /// Embree triangles, default scene flags.
    Pretess,
    /// Embree triangles, `RTC_SCENE_FLAG_ROBUST`.
    #[serde(rename = "pretess-robust")]
    PretessRobust,
    /// Embree's grid primitive, default scene flags.
    Grid,
    /// Embree's displaced subdivision surfaces (the oracle).
    Subdiv,
}

impl Method {
    /// Every method, in the order the bench runs them.
    pub const ALL: [Method; 7] = [
        Method::Walk,
        Method::WalkCompact,
        Method::WalkFlat,
        Method::Pretess,
        Method::PretessRobust,
        Method::Grid,
        Method::Subdiv,
    ];

    /// The method's name as the command line and the reports spell it.
    pub fn name(self) -> &'static str {
        match self {
            Method::Walk => "walk",
            Method::WalkCompact => "walk-compact",
            Method::WalkFlat => "walk-flat",
            Method::Pretess => "pretess",
            Method::PretessRobust => "pretess-robust",
            Method::Grid => "grid",
            Method::Subdiv => "subdiv",
        }
    }

    fn is_walk(self) -> bool {
        matches!(self, Method::Walk | Method::WalkCompact | Method::WalkFlat)
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Method> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "unknown method {s:?} ({})",
                    Method::ALL.map(Method::name).join(", ")
                ))
            })
    }
}

/// Which rays the bench traces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RayKind {
    /// One camera ray per pixel.
    Primary,
    /// One cosine-distributed bounce ray from each camera hit ([`rays::diffuse_bounces`]).
    Diffuse,
}

impl std::str::FromStr for RayKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<RayKind> {
        match s {
            "primary" => Ok(RayKind::Primary),
            "diffuse" => Ok(RayKind::Diffuse),
            _ => Err(Error::InvalidArgument(format!(
                "unknown ray kind {s:?} (primary or diffuse)"
            ))),
        }
    }
}

/// Bytes a method is expected to need for `triangles` base triangles at resolution `n` (N or
/// L), Embree's and ours, at the peak of its build, before it is built. `pretess`: 8.5 times
/// its vertex and index buffers ([`crate::pretess::buffer_bytes`]), which it holds in
/// per-triangle lists, merged lists and Embree's copy while Embree builds its BVH; `grid`:
/// GRID_PEAK times its buffers ([`grid_prim::buffer_bytes`]); `subdiv`:
/// [`oracle::estimate_bytes`]; `walk`: the base mesh and its patches (at the automatic
/// patches per side, [`crate::patch::auto_per_side`]), without the height cache's growth.
pub fn estimate_bytes(method: Method, triangles: usize, n: u32) -> u64 {
    let t = triangles as u64;
    let n64 = n as u64;
    match method {
        // Measured (terrain, terrain-big): about 110 bytes a patch (Embree's BVH over them,
        // their bounds) and 180 a base triangle.
        Method::Walk | Method::WalkCompact => {
            t * (180 + 110 * (crate::patch::auto_per_side(n, triangles) as u64).pow(2))
        }
        Method::WalkFlat => t * 300,
        Method::Pretess | Method::PretessRobust => {
            // Measured on Embree 4.3.3 (terrain, N = 4..64): Embree's peak is 6 times the
            // buffers and our build-time heap 2 times.
            let buffers = t * ((n64 + 1) * (n64 + 2) / 2 * 12 + n64 * n64 * 12);
            buffers * 17 / 2
        }
        Method::Grid => grid_prim::buffer_bytes(triangles, n) * GRID_PEAK,
        Method::Subdiv => oracle::estimate_bytes(triangles, n),
    }
}

/// The peak bytes of a grid build over its buffers: our per-triangle lists and merged copy,
/// Embree's copy and its BVH. Measured on Embree 4.3.3 (terrain, N = 4..64): 4.0 to 4.7.
const GRID_PEAK: u64 = 5;

/// A built scene and what building it cost.
pub struct Built {
    /// The committed scene.
    pub scene: Scene,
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
    /// The mesh the walk traces (walk methods only), for shading its hits and what it measures
    /// while tracing.
    pub mesh: Option<Arc<DisplacedMesh<Builtin>>>,
    /// The walk's cache bytes after the build (in `heap_bytes` already).
    pub cache_bytes: u64,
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
    build_with(device, spec, method, n, budget, WalkSetup::default())
}

/// How the walk's rows make their mesh (the other methods ignore it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WalkSetup {
    /// Patches a side (`None`: the automatic choice, [`crate::patch::auto_per_side`]).
    pub patches: Option<u32>,
    /// The height cache's byte limit (`None`: the default,
    /// [`crate::cache::DEFAULT_CACHE_BYTES`]).
    pub cache_bytes: Option<usize>,
}

impl WalkSetup {
    /// `builder` with these patches and this cache limit where they are given.
    pub fn apply<D: Displacement>(
        self,
        builder: DisplacedMeshBuilder<D>,
    ) -> DisplacedMeshBuilder<D> {
        let builder = match self.patches {
            Some(p) => builder.patches(p),
            None => builder,
        };
        match self.cache_bytes {
            Some(b) => builder.cache_bytes(b),
            None => builder,
        }
    }
}

/// [`build`], the walk made as `walk` says.
pub fn build_with(
    device: &Device,
    spec: &SceneSpec,
    method: Method,
    n: u32,
    budget: u64,
    walk: WalkSetup,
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
    let (per_side, hierarchy) = match method {
        Method::Walk | Method::WalkCompact => (walk.patches, true),
        Method::WalkFlat => (Some(1), false),
        _ => (None, true),
    };
    let mesh = WalkSetup {
        patches: per_side,
        ..walk
    }
    .apply(
        DisplacedMesh::builder(spec.mesh.clone(), spec.displacement.clone())
            .resolution(mesh_n)
            .hierarchy(hierarchy),
    )
    .build()?;
    let mut walk_mesh = None;
    let scene = match method {
        Method::Walk | Method::WalkCompact | Method::WalkFlat => {
            let mesh = Arc::new(mesh);
            walk_mesh = Some(mesh.clone());
            let flags = if method == Method::WalkCompact {
                ffi::RTC_SCENE_FLAG_COMPACT
            } else {
                ffi::RTC_SCENE_FLAG_NONE
            };
            compare::walk_scene_with_flags(device, &mesh, flags)?
        }
        Method::Pretess | Method::PretessRobust => {
            let flags = if method == Method::Pretess {
                ffi::RTC_SCENE_FLAG_NONE
            } else {
                ffi::RTC_SCENE_FLAG_ROBUST
            };
            // The microtriangles are in Embree's buffers now: pretess keeps nothing of ours.
            let scene = compare::pretess_scene_with_flags(device, &mesh, budget, flags)?;
            drop(mesh);
            scene
        }
        Method::Grid => {
            let scene = grid_prim::scene(device, &mesh, budget, ffi::RTC_SCENE_FLAG_NONE)?;
            drop(mesh);
            scene
        }
        Method::Subdiv => oracle::subdiv_scene(device, Arc::new(mesh), n as f32)?,
    };
    let build_ms = start.elapsed().as_secs_f64() * 1e3;
    let heap_bytes = heap::current().zip(heap0).map(|(a, b)| a - b);
    let heap_peak_bytes = heap::peak().zip(heap0).map(|(a, b)| a - b);
    Ok(Built {
        scene,
        build_ms,
        embree_bytes: device.memory().current() - embree0,
        embree_peak_bytes: device.memory().peak() - embree0,
        heap_bytes,
        heap_peak_bytes,
        cache_bytes: walk_mesh.as_ref().map_or(0, |m| m.cache_stats().bytes),
        mesh: walk_mesh,
    })
}

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Camera rays: one per pixel of a `width x height` image of the scene's camera.
    pub width: u32,
    /// Height of the ray image.
    pub height: u32,
    /// The rows to run; the reference subdiv rates are built whether `subdiv` is here or not.
    pub methods: Vec<Method>,
    /// Camera rays, or one diffuse bounce from each camera hit.
    pub rays: RayKind,
    /// Seed of the diffuse bounces' directions.
    pub seed: u64,
    /// N of walk and walk-flat.
    pub walk_ns: Vec<u32>,
    /// N of pretess, pretess-robust and grid.
    pub pretess_ns: Vec<u32>,
    /// `subdiv` rates, ascending. The finest one built is the reference unless `oracle_rate`.
    pub subdiv_rates: Vec<u32>,
    /// The reference rate; `None`: the finest of `subdiv_rates` within the budget.
    pub oracle_rate: Option<u32>,
    /// Bytes any one build may need (estimated beforehand).
    pub budget: u64,
    /// Time one row's trace may take: no chunk of rays is started after it (the row then says
    /// how many rays it traced).
    pub row_seconds: f64,
    /// How the walk's rows make their mesh: its patches, its cache's limit.
    pub walk: WalkSetup,
    /// Each row's repeated traces back to back, rather than in turns with the other rows of
    /// its N (see [`interleaved`]).
    pub back_to_back: bool,
}

/// Powers of two from `lo` to `hi`.
pub fn doublings(lo: u32, hi: u32) -> Vec<u32> {
    std::iter::successors(Some(lo), |&n| n.checked_mul(2))
        .take_while(|&n| n <= hi)
        .collect()
}

impl BenchConfig {
    /// The full run: every method, walk N = 4..1024, pretess and grid the same N, subdiv
    /// L = 4..1024 (each within an 8 GiB budget), on 256 x 192 camera rays, 30 s a row.
    pub fn full() -> BenchConfig {
        BenchConfig {
            width: 256,
            height: 192,
            methods: Method::ALL.to_vec(),
            rays: RayKind::Primary,
            seed: 1,
            walk_ns: doublings(4, 1024),
            pretess_ns: doublings(4, 1024),
            subdiv_rates: doublings(4, 1024),
            oracle_rate: None,
            budget: 8 << 30,
            row_seconds: 30.0,
            walk: WalkSetup::default(),
            back_to_back: false,
        }
    }

    /// A short run: 80 x 60 rays, a 2 GiB budget (pretess fits up to N = 64 on `terrain`),
    /// subdiv up to L = 64, 10 s a row.
    pub fn quick() -> BenchConfig {
        BenchConfig {
            width: 80,
            height: 60,
            budget: 2 << 30,
            subdiv_rates: doublings(4, 64),
            row_seconds: 10.0,
            ..BenchConfig::full()
        }
    }
}

/// What a walk row's height cache held and how often it answered, once the mesh has one.
#[derive(Debug, Clone, Copy)]
struct CacheFigures {
    bytes: u64,
    hit_rate: f64,
}

/// The walk rows' `cache_bytes` and `cache_hit_rate`, read after the row's traces. What the
/// cache grew by during the traces is added to the row's `memory_bytes` (what it held after
/// the build is in the build's heap bytes already). `None` with the cache disabled.
fn walk_cache(mesh: &DisplacedMesh<Builtin>) -> Option<CacheFigures> {
    let s = mesh.cache_stats();
    let lookups = s.hits + s.misses;
    (s.bytes > 0 || lookups > 0).then(|| CacheFigures {
        bytes: s.bytes,
        hit_rate: if lookups > 0 {
            s.hits as f64 / lookups as f64
        } else {
            0.0
        },
    })
}

/// One measured row.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The method.
    pub method: Method,
    /// N for walk, pretess and grid, L for subdiv.
    pub n: u32,
    /// Build time in milliseconds.
    pub build_ms: f64,
    /// The fastest of the traces of the row's rays on all cores (repeated for 0.2 s, up to 20
    /// times, and at least twice where the first took under a quarter of the row's time).
    pub trace_ms: f64,
    /// Millions of rays a second, all threads.
    pub mrays_per_s: f64,
    /// CPU time of the fastest trace (all threads; the least of the repeats).
    pub trace_cpu_ms: Option<f64>,
    /// The first trace of the row's rays, wall time: the walk's height cache starts empty
    /// there, as in a renderer's first frame (build plus this is the time to a first image).
    pub first_trace_ms: f64,
    /// CPU time of the first trace (all threads).
    pub first_trace_cpu_ms: Option<f64>,
    /// Rays per CPU-second times the threads, in millions: the throughput with the threads
    /// never preempted, which on a shared machine wall time does not give.
    pub cpu_mrays_per_s: Option<f64>,
    /// Rays this row traced (all of its ray set unless it stopped early).
    pub rays: u64,
    /// Rays in the row's ray set.
    pub rays_total: u64,
    /// The row ran out of time ([`BenchConfig::row_seconds`]) and traced only `rays` of them
    /// (a uniform sample of chunks, [`metrics::trace_within`]); its figures are over those.
    pub stopped_early: bool,
    /// Embree's bytes plus our heap, kept after the build (plus the walk's height cache).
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
    /// Walk only: the height cache's bytes after the traces.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cache_bytes: Option<u64>,
    /// Walk only: the fraction of height-cache lookups it answered.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cache_hit_rate: Option<f64>,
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

/// The rays of one N.
#[derive(Debug, Clone, Serialize)]
pub struct RaySet {
    /// The resolution whose rays these are.
    pub n: u32,
    /// How many.
    pub rays: u64,
    /// Where they come from.
    pub source: String,
}

/// A walk row beside the Embree rows: throughput as a multiple of theirs (above 1: the walk is
/// faster; from CPU-time throughput where measured, [`Row::cpu_mrays_per_s`]), build speed-up (their build time over the walk's) and memory as a fraction of
/// theirs. `None` where the other row was not run.
#[derive(Debug, Clone, Serialize)]
pub struct Ratios {
    /// The walk row's resolution.
    pub n: u32,
    /// Walk throughput over pretess's at the same N.
    pub throughput_vs_pretess: Option<f64>,
    /// Walk throughput over grid's at the same N.
    pub throughput_vs_grid: Option<f64>,
    /// Walk throughput over pretess's at N = 64.
    pub throughput_vs_pretess_64: Option<f64>,
    /// Walk throughput over grid's at N = 64.
    pub throughput_vs_grid_64: Option<f64>,
    /// Pretess's build time over the walk's, same N.
    pub build_speedup_vs_pretess: Option<f64>,
    /// Grid's build time over the walk's, same N.
    pub build_speedup_vs_grid: Option<f64>,
    /// Pretess's time to a first image (build and first trace, wall time) over the walk's,
    /// same N.
    pub first_image_speedup_vs_pretess: Option<f64>,
    /// Grid's time to a first image over the walk's, same N.
    pub first_image_speedup_vs_grid: Option<f64>,
    /// Walk memory over pretess's, same N.
    pub memory_vs_pretess: Option<f64>,
    /// Walk memory over grid's, same N.
    pub memory_vs_grid: Option<f64>,
}

/// The best error a method reaches within a memory budget.
#[derive(Debug, Clone, Serialize)]
pub struct BestWithin {
    /// The method.
    pub method: Method,
    /// The memory budget, bytes.
    pub budget_bytes: u64,
    /// The row (its N or L) with the smallest `rms_rel_t_err` among those within the budget.
    pub n: Option<u32>,
    /// That row's RMS relative t error.
    pub rms_rel_t_err: Option<f64>,
    /// That row's hit/miss mismatch fraction.
    pub mismatch_frac: Option<f64>,
}

/// The memory budgets of [`BenchReport::best_within`].
pub const MEMORY_BUDGETS: [u64; 3] = [16 << 20, 128 << 20, 1 << 30];

/// Everything a bench run measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The scene's name.
    pub scene: String,
    /// Camera rays (one per pixel).
    pub rays: u64,
    /// Camera rays or diffuse bounces.
    pub ray_kind: RayKind,
    /// The rays each N traced.
    pub ray_sets: Vec<RaySet>,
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
    /// reference rate and at the check rate, over all ray sets.
    pub oracle_pinholes: usize,
    /// Pinholes patched in the check's rays.
    pub oracle_check_pinholes: usize,
    /// The scene's diagonal, the unit of relative errors.
    pub scene_diagonal: f64,
    /// The memory budget per build.
    pub budget_bytes: u64,
    /// The per-row time budget, seconds.
    pub row_seconds: f64,
    /// Whether each row's repeated traces ran back to back ([`BenchConfig::back_to_back`]),
    /// not in turns with the other rows of its N.
    pub back_to_back: bool,
    /// One row per method and resolution.
    pub rows: Vec<Row>,
    /// Configurations over the budget.
    pub skipped: Vec<Skipped>,
    /// Walk rows beside the Embree rows.
    pub ratios: Vec<Ratios>,
    /// The best error of each method within each of [`MEMORY_BUDGETS`].
    pub best_within: Vec<BestWithin>,
}

pub use crate::lab::progress::Event;

/// Progress as the bench goes.
pub type Progress<'a> = dyn FnMut(Event) + 'a;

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
    trace_cpu_ms: Option<f64>,
    first_trace_ms: f64,
    first_trace_cpu_ms: Option<f64>,
    traced: metrics::Traced,
    cells_per_walk: Option<f64>,
    walks_per_ray: Option<f64>,
    cells_per_ray: Option<f64>,
    height_evals_per_ray: Option<f64>,
    bounds_per_ray: Option<f64>,
    cache: Option<CacheFigures>,
    cache_at_build: u64,
}

/// How far the guard's companion rays are turned (radians): far wider than Embree's cracks
/// (about 1e-6 of the distance), far narrower than a pixel of the bench's images.
pub const GUARD_EPS: f32 = 2e-5;

/// A reference's guarded hits on every ray set, and the pinholes patched.
type Guarded = (BTreeMap<u32, Vec<Option<Hit>>>, usize);

/// A row built and traced once, kept for its repeated traces ([`Pending::repeat`]).
struct Pending {
    method: Method,
    n: u32,
    built: Built,
    log: Option<Arc<geometry::CallbackLog>>,
    traced: metrics::Traced,
    first_elapsed: Duration,
    first_cpu: Option<Duration>,
    /// The fastest trace so far, wall and CPU time apart.
    elapsed: Duration,
    cpu: Option<Duration>,
    /// Time spent tracing, and the traces (the first one included).
    spent: Duration,
    repeats: usize,
    /// Whether the first trace took less than a quarter of the row's time.
    short: bool,
}

impl Pending {
    /// Builds the row and traces its rays once within `row_seconds` (keeping the hits).
    fn start(
        device: &Device,
        spec: &SceneSpec,
        method: Method,
        n: u32,
        config: &BenchConfig,
        rays: &[Ray],
    ) -> Result<Pending> {
        let built = build_with(device, spec, method, n, config.budget, config.walk)?;
        let log = method
            .is_walk()
            .then(|| built.scene.geometry(0).and_then(geometry::callback_log))
            .flatten()
            .cloned();
        if let Some(l) = &log {
            l.reset_counters();
        }
        let budget = Duration::from_secs_f64(config.row_seconds.max(0.0));
        let cpu0 = metrics::process_cpu_time();
        let traced = metrics::trace_within(&built.scene, rays, budget);
        let cpu = cpu0.zip(metrics::process_cpu_time()).map(|(a, b)| b - a);
        let elapsed = traced.elapsed;
        Ok(Pending {
            method,
            n,
            built,
            log,
            short: elapsed < budget / 4,
            traced,
            first_elapsed: elapsed,
            first_cpu: cpu,
            elapsed,
            cpu,
            spent: elapsed,
            repeats: 1,
        })
    }

    /// Whether the row traces its rays again: complete traces are repeated (same rays, same
    /// hits) and the fastest kept, for up to 0.2 s in all, and at least twice where the first
    /// took less than a quarter of the row's time (the walk's first trace fills its cache,
    /// which later ones read, as a renderer's later frames do).
    fn wants_more(&self) -> bool {
        !self.traced.stopped_early()
            && self.repeats < 20
            && (self.spent.as_secs_f64() < 0.2 || (self.short && self.repeats < 3))
    }

    /// Traces the row's rays again, keeping the fastest trace.
    fn repeat(&mut self, rays: &[Ray]) {
        let cpu0 = metrics::process_cpu_time();
        let (_, again) = metrics::trace(&self.built.scene, rays);
        let again_cpu = cpu0.zip(metrics::process_cpu_time()).map(|(a, b)| b - a);
        self.cpu = self.cpu.zip(again_cpu).map(|(a, b)| a.min(b));
        self.elapsed = self.elapsed.min(again);
        self.spent += again;
        self.repeats += 1;
    }

    /// What the row measured, and its scene dropped; a subdiv row that is a reference first
    /// traces every ray set guarded.
    fn finish(
        self,
        rays: &[Ray],
        guard_sets: Option<&RaySets>,
    ) -> Result<(Measured, Option<Guarded>)> {
        let Pending {
            method,
            n,
            built,
            log,
            traced,
            first_elapsed,
            first_cpu,
            elapsed,
            cpu,
            repeats,
            ..
        } = self;
        let (mut cells_per_walk, mut walks_per_ray) = (None, None);
        let (mut cells_per_ray, mut height_evals_per_ray, mut bounds_per_ray) = (None, None, None);
        if let Some(l) = &log {
            if let Some(e) = l.take_error() {
                return Err(e);
            }
            let c = l.counters();
            // The counters cover the first (maybe partial) trace and the repeats.
            let all = (traced.traced + rays.len() * (repeats - 1)).max(1) as f64;
            cells_per_walk = Some(c.cells as f64 / c.walks.max(1) as f64);
            walks_per_ray = Some(c.walks as f64 / all);
            cells_per_ray = Some(c.cells as f64 / all);
            height_evals_per_ray = Some(c.heights as f64 / all);
            bounds_per_ray = Some(c.bounds as f64 / all);
        }
        let cache = built.mesh.as_deref().and_then(walk_cache);
        let guarded = guard_sets.map(|sets| {
            let mut pinholes = 0;
            let hits = sets
                .iter()
                .map(|(&k, set)| {
                    let (h, p) = metrics::trace_guarded(&built.scene, set, GUARD_EPS);
                    pinholes += p;
                    (k, h)
                })
                .collect();
            (hits, pinholes)
        });
        Ok((
            Measured {
                method,
                n,
                build_ms: built.build_ms,
                memory_bytes: built.memory_bytes(),
                embree_bytes: built.embree_bytes,
                heap_bytes: built.heap_bytes,
                embree_peak_bytes: built.embree_peak_bytes,
                heap_peak_bytes: built.heap_peak_bytes,
                trace_ms: elapsed.as_secs_f64() * 1e3,
                trace_cpu_ms: cpu.map(|c| c.as_secs_f64() * 1e3),
                first_trace_ms: first_elapsed.as_secs_f64() * 1e3,
                first_trace_cpu_ms: first_cpu.map(|c| c.as_secs_f64() * 1e3),
                traced,
                cells_per_walk,
                walks_per_ray,
                cells_per_ray,
                height_evals_per_ray,
                bounds_per_ray,
                cache,
                cache_at_build: built.cache_bytes,
            },
            guarded,
        ))
    }
}

/// The rows of `plan` measured together, by index: those of one N but subdiv's, whose builds'
/// estimates fit `budget` together, so that their repeated traces take turns (one each, round
/// after round): a change in the machine's speed meets them alike, and no row finds in the
/// processor's caches what its own previous trace of the same rays left there (a renderer
/// does other work between two frames). Any other row, and every row where `back_to_back`,
/// alone.
fn interleaved(
    plan: &[(Method, u32)],
    triangles: usize,
    budget: u64,
    back_to_back: bool,
) -> Vec<Vec<usize>> {
    if back_to_back {
        return (0..plan.len()).map(|i| vec![i]).collect();
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut ns: Vec<u32> = plan
        .iter()
        .filter(|p| p.0 != Method::Subdiv)
        .map(|p| p.1)
        .collect();
    ns.sort_unstable();
    ns.dedup();
    for n in ns {
        let mut group = Vec::new();
        let mut bytes = 0u64;
        for (i, &(method, m)) in plan.iter().enumerate() {
            if method == Method::Subdiv || m != n {
                continue;
            }
            let estimate = estimate_bytes(method, triangles, n);
            if !group.is_empty() && bytes.saturating_add(estimate) > budget {
                groups.push(std::mem::take(&mut group));
                bytes = 0;
            }
            group.push(i);
            bytes = bytes.saturating_add(estimate);
        }
        groups.push(group);
    }
    groups.extend(
        plan.iter()
            .enumerate()
            .filter(|p| p.1.0 == Method::Subdiv)
            .map(|p| vec![p.0]),
    );
    groups
}

/// The rays of each N.
type RaySets = BTreeMap<u32, Arc<Vec<Ray>>>;

/// The ray set of every N in `ns`: the camera's rays, or the bounces off the walk at that N.
fn ray_sets(
    device: &Device,
    spec: &SceneSpec,
    config: &BenchConfig,
    camera: &Arc<Vec<Ray>>,
    ns: &[u32],
    progress: &mut dyn FnMut(u32),
) -> Result<(RaySets, Vec<RaySet>)> {
    let mut sets = BTreeMap::new();
    let mut info = Vec::new();
    for &n in ns {
        let (set, source) = match config.rays {
            RayKind::Primary => (camera.clone(), "camera".to_string()),
            RayKind::Diffuse => {
                progress(n);
                let walk = build_with(device, spec, Method::Walk, n, config.budget, config.walk)?;
                let (hits, _) = metrics::trace(&walk.scene, camera);
                let bounces = rays::diffuse_bounces(camera, &hits, config.seed);
                (
                    Arc::new(bounces),
                    format!(
                        "cosine bounces off the walk at N = {n}, seed {}",
                        config.seed
                    ),
                )
            }
        };
        info.push(RaySet {
            n,
            rays: set.len() as u64,
            source,
        });
        sets.insert(n, set);
    }
    Ok((sets, info))
}

/// Runs the bench on `spec`, reporting progress to `progress`.
pub fn run(
    device: &Device,
    spec: &SceneSpec,
    config: &BenchConfig,
    progress: &mut Progress,
) -> Result<BenchReport> {
    let camera = Arc::new(metrics::camera_rays(
        &spec.camera,
        config.width,
        config.height,
    ));
    let triangles = spec.mesh.triangles.len();
    let probe = DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone())?;
    let diagonal = compare::diagonal(&probe);
    drop(probe);
    let fits = |m: Method, n: u32| estimate_bytes(m, triangles, n) <= config.budget;

    // The reference and its check are decided before anything is built.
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
    let oracle_rate = match config.oracle_rate {
        Some(r) if fits(Method::Subdiv, r) => r,
        Some(r) => {
            return Err(Error::TooLarge {
                what: format!("the reference subdiv at L = {r} (estimated)"),
                bytes: estimate_bytes(Method::Subdiv, triangles, r),
                budget: config.budget,
            });
        }
        None => rates
            .iter()
            .rev()
            .copied()
            .find(|&l| fits(Method::Subdiv, l))
            .ok_or_else(|| {
                Error::InvalidArgument(
                    "no subdiv rate fits the budget: no reference to measure".into(),
                )
            })?,
    };
    let check_rate = rates
        .iter()
        .rev()
        .copied()
        .find(|&l| l < oracle_rate)
        .unwrap_or(oracle_rate);
    if !config.methods.contains(&Method::Subdiv) {
        rates.retain(|&l| l == oracle_rate || l == check_rate);
    }

    let mut plan: Vec<(Method, u32)> = Vec::new();
    for &m in &config.methods {
        let ns = match m {
            Method::Walk | Method::WalkCompact | Method::WalkFlat => &config.walk_ns,
            Method::Pretess | Method::PretessRobust | Method::Grid => &config.pretess_ns,
            Method::Subdiv => continue,
        };
        plan.extend(ns.iter().map(|&n| (m, n)));
    }
    plan.extend(rates.iter().map(|&l| (Method::Subdiv, l)));
    let mut skipped = Vec::new();
    plan.retain(|&(method, n)| {
        let estimate = estimate_bytes(method, triangles, n);
        let ok = estimate <= config.budget;
        if !ok {
            skipped.push(Skipped {
                method,
                n,
                reason: format!(
                    "needs an estimated {} > budget {}",
                    human_bytes(estimate as i64),
                    human_bytes(config.budget as i64)
                ),
            });
        }
        ok
    });

    let mut ns: Vec<u32> = plan.iter().map(|p| p.1).collect();
    ns.sort_unstable();
    ns.dedup();
    let total = plan.len() + 2;
    progress(Event::Started {
        index: 0,
        total,
        what: format!("{:?} rays", config.rays).to_lowercase(),
    });
    let rays_start = Instant::now();
    let (sets, ray_set_info) = ray_sets(device, spec, config, &camera, &ns, &mut |n| {
        progress(Event::Started {
            index: 0,
            total,
            what: format!("diffuse rays off the walk at N = {n}"),
        })
    })?;
    progress(Event::Finished {
        index: 0,
        total,
        line: format!(
            "rays: {} set(s), {} to {} rays, in {:.1} s",
            sets.len(),
            ray_set_info.iter().map(|r| r.rays).min().unwrap_or(0),
            ray_set_info.iter().map(|r| r.rays).max().unwrap_or(0),
            rays_start.elapsed().as_secs_f64()
        ),
    });

    // Measured group by group (`interleaved`), kept in the plan's order.
    let mut measured: Vec<(usize, Measured)> = Vec::new();
    let (mut reference, mut check): (Option<Guarded>, Option<Guarded>) = (None, None);
    let what = |(method, n): (Method, u32)| {
        let rate = if method == Method::Subdiv {
            "L ="
        } else {
            "N ="
        };
        format!("{} {rate} {n}", method.name())
    };
    for group in interleaved(&plan, triangles, config.budget, config.back_to_back) {
        let mut pending: Vec<(usize, Pending, Instant)> = Vec::new();
        for &i in &group {
            let (method, n) = plan[i];
            let index = i + 1;
            progress(Event::Started {
                index,
                total,
                what: what(plan[i]),
            });
            let row_start = Instant::now();
            match Pending::start(device, spec, method, n, config, &sets[&n]) {
                Ok(p) => pending.push((i, p, row_start)),
                // Larger than the estimate said, found while building: skipped, saying so.
                Err(Error::TooLarge {
                    what,
                    bytes,
                    budget,
                }) => {
                    let reason = format!(
                        "{what} needs {} > budget {}",
                        human_bytes(bytes as i64),
                        human_bytes(budget as i64)
                    );
                    progress(Event::Finished {
                        index,
                        total,
                        line: format!("{what}: skipped, {reason}"),
                    });
                    skipped.push(Skipped { method, n, reason });
                }
                Err(e) => return Err(e),
            }
        }
        // The group's repeated traces take turns, one trace a row a round.
        loop {
            let mut traced = false;
            for (_, p, _) in &mut pending {
                if p.wants_more() {
                    p.repeat(&sets[&p.n]);
                    traced = true;
                }
            }
            if !traced {
                break;
            }
        }
        for (i, p, row_start) in pending {
            let (method, n) = plan[i];
            let index = i + 1;
            let is_ref = method == Method::Subdiv && n == oracle_rate;
            let is_check = method == Method::Subdiv && n == check_rate;
            let (m, guarded) = p.finish(&sets[&n], (is_ref || is_check).then_some(&sets))?;
            let mut line = format!(
                "{}: build {:.1} ms, trace {:.1} ms, {:.3} Mrays/s ({} on the CPU clock), {}",
                what(plan[i]),
                m.build_ms,
                m.trace_ms,
                m.traced.traced as f64 / (m.trace_ms * 1e3),
                m.trace_cpu_ms.map_or("-".to_string(), |c| format!(
                    "{:.3}",
                    m.traced.traced as f64 * rayon::current_num_threads() as f64 / (c * 1e3)
                )),
                human_bytes(m.memory_bytes)
            );
            if m.traced.stopped_early() {
                line += &format!(
                    ", stopped after {:.0} s with {} of {} rays",
                    config.row_seconds,
                    m.traced.traced,
                    m.traced.hits.len()
                );
            }
            line += &format!(" ({:.1} s)", row_start.elapsed().as_secs_f64());
            progress(Event::Finished { index, total, line });
            if is_check {
                check = guarded.clone();
            }
            if is_ref {
                reference = guarded;
            }
            measured.push((i, m));
        }
    }
    measured.sort_by_key(|m| m.0);
    let measured: Vec<Measured> = measured.into_iter().map(|m| m.1).collect();
    progress(Event::Started {
        index: total - 1,
        total,
        what: "errors".into(),
    });
    let (reference_hits, oracle_pinholes) =
        reference.ok_or_else(|| Error::InvalidArgument("the reference was not built".into()))?;
    // The check is the reference itself when no coarser rate was built.
    let (check_hits, check_pinholes) = check.unwrap_or_else(|| (reference_hits.clone(), 0));
    let threads = rayon::current_num_threads();
    let rows: Vec<Row> = measured
        .iter()
        .map(|m| {
            let set = &sets[&m.n];
            // Over the rays the row traced.
            let keep: Vec<usize> = (0..set.len())
                .filter(|&k| m.traced.hits[k].is_some())
                .collect();
            let hits: Vec<Option<Hit>> = keep.iter().map(|&k| m.traced.hits[k].unwrap()).collect();
            let pick = |all: &[Option<Hit>]| -> Vec<Option<Hit>> {
                keep.iter().map(|&k| all[k]).collect()
            };
            let rays: Vec<Ray> = keep.iter().map(|&k| set[k]).collect();
            let e: ErrorMetrics =
                metrics::errors(&hits, &pick(&reference_hits[&m.n]), &rays, diagonal);
            let h = metrics::errors(&hits, &pick(&check_hits[&m.n]), &rays, diagonal);
            let traced = m.traced.traced as u64;
            Row {
                method: m.method,
                n: m.n,
                build_ms: m.build_ms,
                trace_ms: m.trace_ms,
                mrays_per_s: traced as f64 / (m.trace_ms * 1e3),
                trace_cpu_ms: m.trace_cpu_ms,
                first_trace_ms: m.first_trace_ms,
                first_trace_cpu_ms: m.first_trace_cpu_ms,
                cpu_mrays_per_s: m
                    .trace_cpu_ms
                    .map(|c| traced as f64 * threads as f64 / (c * 1e3)),
                rays: traced,
                rays_total: set.len() as u64,
                stopped_early: m.traced.stopped_early(),
                memory_bytes: m.memory_bytes
                    + m.cache
                        .map_or(0, |c| c.bytes.saturating_sub(m.cache_at_build) as i64),
                embree_bytes: m.embree_bytes,
                heap_bytes: m.heap_bytes,
                embree_peak_bytes: m.embree_peak_bytes,
                heap_peak_bytes: m.heap_peak_bytes,
                hits: hits.iter().filter(|h| h.is_some()).count() as u64,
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
                cache_bytes: m.cache.map(|c| c.bytes),
                cache_hit_rate: m.cache.map(|c| c.hit_rate),
                reference: m.method == Method::Subdiv && m.n == oracle_rate,
                resolved: (e.rms_rel_t_err - h.rms_rel_t_err).abs() < e.rms_rel_t_err
                    && ((e.mismatch_frac - h.mismatch_frac).abs() < e.mismatch_frac
                        || e.mismatch_frac + h.mismatch_frac == 0.0),
            }
        })
        .collect();
    let ratios = ratios(&rows);
    let best_within = best_within(&rows, &config.methods);
    progress(Event::Finished {
        index: total - 1,
        total,
        line: "errors measured".into(),
    });
    Ok(BenchReport {
        scene: spec.name.clone(),
        rays: camera.len() as u64,
        ray_kind: config.rays,
        ray_sets: ray_set_info,
        width: config.width,
        height: config.height,
        triangles,
        threads,
        oracle_rate,
        oracle_check_rate: check_rate,
        oracle_pinholes,
        oracle_check_pinholes: check_pinholes,
        scene_diagonal: diagonal,
        budget_bytes: config.budget,
        row_seconds: config.row_seconds,
        back_to_back: config.back_to_back,
        rows,
        skipped,
        ratios,
        best_within,
    })
}

/// The walk rows beside pretess and grid at the same N and at N = 64.
pub fn ratios(rows: &[Row]) -> Vec<Ratios> {
    let find = |m: Method, n: u32| rows.iter().find(|r| r.method == m && r.n == n);
    let per = |a: Option<&Row>, b: Option<&Row>, f: &dyn Fn(&Row, &Row) -> f64| {
        a.zip(b).map(|(a, b)| f(a, b))
    };
    // CPU-time throughput where both rows have it: on a shared machine wall time mostly
    // measures the other processes.
    let speed = |w: &Row, o: &Row| match (w.cpu_mrays_per_s, o.cpu_mrays_per_s) {
        (Some(a), Some(b)) => a / b,
        _ => w.mrays_per_s / o.mrays_per_s,
    };
    let build = |w: &Row, o: &Row| o.build_ms / w.build_ms;
    let image =
        |w: &Row, o: &Row| (o.build_ms + o.first_trace_ms) / (w.build_ms + w.first_trace_ms);
    let memory = |w: &Row, o: &Row| w.memory_bytes as f64 / o.memory_bytes as f64;
    rows.iter()
        .filter(|r| r.method == Method::Walk)
        .map(|w| {
            let (p, g) = (find(Method::Pretess, w.n), find(Method::Grid, w.n));
            let (p64, g64) = (find(Method::Pretess, 64), find(Method::Grid, 64));
            Ratios {
                n: w.n,
                throughput_vs_pretess: per(Some(w), p, &speed),
                throughput_vs_grid: per(Some(w), g, &speed),
                throughput_vs_pretess_64: per(Some(w), p64, &speed),
                throughput_vs_grid_64: per(Some(w), g64, &speed),
                build_speedup_vs_pretess: per(Some(w), p, &build),
                build_speedup_vs_grid: per(Some(w), g, &build),
                first_image_speedup_vs_pretess: per(Some(w), p, &image),
                first_image_speedup_vs_grid: per(Some(w), g, &image),
                memory_vs_pretess: per(Some(w), p, &memory),
                memory_vs_grid: per(Some(w), g, &memory),
            }
        })
        .collect()
}

/// For each method and each of [`MEMORY_BUDGETS`], the row of least RMS error within it.
pub fn best_within(rows: &[Row], methods: &[Method]) -> Vec<BestWithin> {
    let mut out = Vec::new();
    for &method in methods {
        for budget in MEMORY_BUDGETS {
            let best = rows
                .iter()
                .filter(|r| r.method == method && !r.reference)
                .filter(|r| r.memory_bytes >= 0 && r.memory_bytes as u64 <= budget)
                .min_by(|a, b| a.rms_rel_t_err.total_cmp(&b.rms_rel_t_err));
            out.push(BestWithin {
                method,
                budget_bytes: budget,
                n: best.map(|r| r.n),
                rms_rel_t_err: best.map(|r| r.rms_rel_t_err),
                mismatch_frac: best.map(|r| r.mismatch_frac),
            });
        }
    }
    out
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

/// The report as plain text: the rows (the doubling check in the last column: how much the
/// RMS figure moves when the reference's rate is halved), the walk rows' ratios, and the best
/// error each method reaches within 16 MiB, 128 MiB and 1 GiB.
pub fn table(report: &BenchReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "scene {}: {} triangles, {} rays ({}x{} camera, {} rays), {} threads; reference subdiv \
         L = {} (check: L = {}; pinholes patched {} and {}); distances relative to the scene \
         diagonal {:.3}",
        report.scene,
        report.triangles,
        report.rays,
        report.width,
        report.height,
        format!("{:?}", report.ray_kind).to_lowercase(),
        report.threads,
        report.oracle_rate,
        report.oracle_check_rate,
        report.oracle_pinholes,
        report.oracle_check_pinholes,
        report.scene_diagonal
    );
    let _ = writeln!(
        s,
        "{}",
        if report.back_to_back {
            "each row's repeated traces back to back (--back-to-back)"
        } else {
            "the repeated traces of the rows of one N in turns, one each a round"
        }
    );
    if report.ray_kind == RayKind::Diffuse {
        let _ = writeln!(
            s,
            "rays of each N: one cosine bounce from each camera hit of the walk at that N \
             (subdiv at L: those of N = L); their origins are on that N's surface, so the errors \
             below count where the reference's surface lies on the other side of an origin (the \
             surface's own error is the primary rays'); {}",
            report
                .ray_sets
                .iter()
                .map(|r| format!("N = {}: {}", r.n, r.rays))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let _ = writeln!(
        s,
        "{:<14} {:>5} {:>10} {:>10} {:>8} {:>8} {:>11} {:>9} {:>11} {:>11} {:>11} {:>7} {:>10}",
        "method",
        "N/L",
        "build ms",
        "trace ms",
        "Mrays/s",
        "cpu Mr/s",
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
            "{:<14} {:>5} {:>10.1} {:>10.1} {:>8.3} {:>8} {:>11} {:>9} {:>11} {:>11} {:>11} {:>7.3} {:>10}{}",
            r.method.name(),
            r.n,
            r.build_ms,
            r.trace_ms,
            r.mrays_per_s,
            r.cpu_mrays_per_s
                .map_or("-".to_string(), |c| format!("{c:.3}")),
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
            if r.stopped_early {
                format!(
                    "  ! stopped after {:.0} s: {} of {} rays",
                    report.row_seconds, r.rays, r.rays_total
                )
            } else {
                String::new()
            }
        );
    }
    let _ = writeln!(
        s,
        "* not resolved by the reference: against subdiv L = {} the RMS figure (or the \
         mismatch) moves by as much as it is (rms@L/2)",
        report.oracle_check_rate
    );
    if report.rows.iter().any(|r| r.stopped_early) {
        let _ = writeln!(
            s,
            "! the row's trace ran out of its {:.0} s: its figures are over the rays it traced \
             (a uniform sample of chunks of 64 neighbouring rays, the last ones in part)",
            report.row_seconds
        );
    }
    for k in &report.skipped {
        let _ = writeln!(s, "skipped {} {}: {}", k.method.name(), k.n, k.reason);
    }
    if !report.ratios.is_empty() {
        let x = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let _ = writeln!(
            s,
            "\nwalk beside Embree (throughput: walk cpu Mrays/s over theirs; build: their build \
             time over the walk's; image: their build and first trace over the walk's; memory: \
             the walk's over theirs)"
        );
        let _ = writeln!(
            s,
            "{:>5} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
            "N",
            "thr/pre",
            "thr/grid",
            "thr/pre64",
            "thr/grid64",
            "build/pre",
            "build/grid",
            "image/pre",
            "image/grid",
            "mem/pre",
            "mem/grid"
        );
        for r in &report.ratios {
            let _ = writeln!(
                s,
                "{:>5} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
                r.n,
                x(r.throughput_vs_pretess),
                x(r.throughput_vs_grid),
                x(r.throughput_vs_pretess_64),
                x(r.throughput_vs_grid_64),
                x(r.build_speedup_vs_pretess),
                x(r.build_speedup_vs_grid),
                x(r.first_image_speedup_vs_pretess),
                x(r.first_image_speedup_vs_grid),
                x(r.memory_vs_pretess),
                x(r.memory_vs_grid)
            );
        }
    }
    let _ = writeln!(
        s,
        "\nbest rms rel t error within a memory budget (N or L of that row)"
    );
    let _ = writeln!(
        s,
        "{:<14} {:>20} {:>20} {:>20}",
        "method", "16 MiB", "128 MiB", "1 GiB"
    );
    let mut methods: Vec<Method> = report.best_within.iter().map(|b| b.method).collect();
    methods.dedup();
    for m in methods {
        let cells: Vec<String> = MEMORY_BUDGETS
            .iter()
            .map(|&budget| {
                report
                    .best_within
                    .iter()
                    .find(|b| b.method == m && b.budget_bytes == budget)
                    .and_then(|b| b.n.zip(b.rms_rel_t_err))
                    .map_or("-".to_string(), |(n, e)| format!("{e:.3e} ({n})"))
            })
            .collect();
        let _ = writeln!(
            s,
            "{:<14} {:>20} {:>20} {:>20}",
            m.name(),
            cells[0],
            cells[1],
            cells[2]
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rows of one N take turns together, in the plan's order, within the budget; subdiv's
    /// rows and, back to back, every row, alone.
    #[test]
    fn rows_of_one_n_take_turns_within_the_budget() {
        let plan = [
            (Method::Walk, 16),
            (Method::Walk, 64),
            (Method::Pretess, 16),
            (Method::Pretess, 64),
            (Method::Grid, 64),
            (Method::Subdiv, 16),
            (Method::Subdiv, 32),
        ];
        let triangles = 2048;
        let all = 8 << 30;
        assert_eq!(
            interleaved(&plan, triangles, all, false),
            vec![vec![0, 2], vec![1, 3, 4], vec![5], vec![6]]
        );
        assert_eq!(
            interleaved(&plan, triangles, all, true),
            (0..plan.len()).map(|i| vec![i]).collect::<Vec<_>>()
        );
        // A budget that holds pretess at N = 64 but not grid beside it.
        let pretess = estimate_bytes(Method::Pretess, triangles, 64);
        let walk = estimate_bytes(Method::Walk, triangles, 64);
        assert!(estimate_bytes(Method::Grid, triangles, 64) < pretess);
        let budget = walk + pretess;
        assert_eq!(
            interleaved(&plan, triangles, budget, false),
            vec![vec![0, 2], vec![1, 3], vec![4], vec![5], vec![6]]
        );
    }
}
