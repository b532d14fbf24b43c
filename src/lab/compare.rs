//! `compare`: the walk against `pretess`, ray for ray, on the same scene; where they disagree,
//! both against the double-precision brute force.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;
use serde::Serialize;

use crate::displacement::Displacement;
use crate::embree::{Device, Hit, Ray, Scene};
use crate::error::{Error, Result};
use crate::lab::rays;
use crate::mesh::DisplacedMesh;
use crate::{geometry, pretess};

/// Agreement of the walk with `pretess` over a set of rays.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Agreement {
    /// Rays shot.
    pub rays: u64,
    /// Rays both methods hit.
    pub both_hit: u64,
    /// Rays both methods missed.
    pub both_miss: u64,
    /// One method hits and the other misses.
    pub hit_mismatch: u64,
    /// Of the rays both hit, those where both report the same base triangle and cell.
    pub same_microtriangle: u64,
    /// Of the rays both hit on different microtriangles, those whose `t` differ by more than
    /// 1e-6 of the scene diagonal (a different cell at the same `t` is a hit on a shared edge).
    pub different_microtriangle_far: u64,
    /// Largest `|t_walk - t_pretess|` over the rays both hit, as a distance along the ray.
    pub max_abs_t_err: f64,
    /// The same over rays meeting the hit microtriangle at more than 0.57 degrees
    /// (`|cos| >= 0.01` to its normal): at grazing incidence single-precision `t` of either
    /// method is ill-conditioned.
    pub max_abs_t_err_non_grazing: f64,
    /// Largest distance between the walk's `t` and the same microtriangle intersected in
    /// double precision, and the same for `pretess`: who is closer to exact.
    pub max_walk_t_err_vs_f64: f64,
    /// Largest `t` error of pretess against the double-precision reference.
    pub max_pretess_t_err_vs_f64: f64,
    /// The scene's diagonal, the unit of relative errors.
    pub scene_diagonal: f64,
    /// The mesh's base triangles traced by the general route ([`crate::mesh::MeshStats`]).
    pub general_triangles: u64,
    /// Rays on which the two methods disagree (one hits and the other misses, or their `t`
    /// differ by more than 1e-6 of the scene diagonal), judged by the double-precision brute
    /// force over every microtriangle, with the walk's own test on the same single-precision
    /// vertices ([`crate::lab::stress::brute_force`]): the exact answer. At most
    /// [`MAX_JUDGED`] rays a comparison.
    pub judged: u64,
    /// Of the judged rays, those where the walk's answer is not the brute force's (a hit
    /// where it finds none or the reverse, or `t` further than 1e-6 of the diagonal from it).
    pub walk_wrong: u64,
    /// The same for `pretess`.
    pub pretess_wrong: u64,
    /// Rays on which the methods disagree beyond the first [`MAX_JUDGED`], not judged.
    pub unjudged: u64,
}

/// The most rays a comparison judges by the brute force (each costs a box test per base
/// triangle and a search of the triangles it enters).
pub const MAX_JUDGED: u64 = 10_000;

/// Whether hits `a` and `b` of a ray of length `len` are the same answer: both none, or `t`
/// within `tol` along the ray.
fn same_answer(a: Option<f32>, b: Option<f32>, len: f64, tol: f64) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => (a as f64 - b as f64).abs() * len <= tol,
        _ => false,
    }
}

/// The nearest microtriangle of the whole mesh `ray` hits, by the brute force over each base
/// triangle.
fn exact_t<D: Displacement>(mesh: &DisplacedMesh<D>, ray: &Ray) -> Option<f32> {
    let mut best: Option<f32> = None;
    for prim in 0..mesh.triangle_count() as u32 {
        let tfar = best.unwrap_or(ray.tfar);
        if let Some(h) = crate::lab::stress::brute_force(mesh, prim, &Ray { tfar, ..*ray })
            && best.is_none_or(|b| h.t < b)
        {
            best = Some(h.t);
        }
    }
    best
}

/// The base triangle and cell a walk hit is in.
pub fn walk_cell<D: Displacement>(mesh: &DisplacedMesh<D>, hit: &Hit) -> (u32, crate::grid::Cell) {
    (hit.prim_id, mesh.locate(hit.prim_id, hit.u, hit.v).cell)
}

/// A committed scene holding `mesh` traced by the walk, with Embree's default scene flags (what
/// a renderer's scene has unless it asks otherwise; as for pretess and grid).
pub fn walk_scene<D: Displacement>(device: &Device, mesh: &Arc<DisplacedMesh<D>>) -> Result<Scene> {
    walk_scene_with_flags(device, mesh, crate::ffi::RTC_SCENE_FLAG_NONE)
}

/// [`walk_scene`] with scene `flags`. With `RTC_SCENE_FLAG_COMPACT` Embree builds a 4-wide BVH
/// over the patches rather than an 8-wide one: less memory from about 500,000 patches on, about
/// 5% slower to trace (docs/benchmarks.md, "Compact or default BVH").
pub fn walk_scene_with_flags<D: Displacement>(
    device: &Device,
    mesh: &Arc<DisplacedMesh<D>>,
    flags: crate::ffi::RTCSceneFlags,
) -> Result<Scene> {
    let mut scene = Scene::new(device)?;
    scene.set_flags(flags);
    scene.attach(geometry::user_geometry(device, mesh.clone())?)?;
    scene.commit()?;
    Ok(scene)
}

/// A committed scene holding `mesh`'s microtriangles as Embree triangles (robust mode).
pub fn pretess_scene<D: Displacement>(
    device: &Device,
    mesh: &DisplacedMesh<D>,
    budget: u64,
) -> Result<Scene> {
    pretess_scene_with_flags(device, mesh, budget, crate::ffi::RTC_SCENE_FLAG_ROBUST)
}

/// The same with scene `flags` (`RTC_SCENE_FLAG_NONE`: Embree's default, for speed).
pub fn pretess_scene_with_flags<D: Displacement>(
    device: &Device,
    mesh: &DisplacedMesh<D>,
    budget: u64,
    flags: crate::ffi::RTCSceneFlags,
) -> Result<Scene> {
    let mut scene = Scene::new(device)?;
    scene.set_flags(flags);
    scene.attach(pretess::geometry(device, mesh, budget)?)?;
    scene.commit()?;
    Ok(scene)
}

/// The scene's diagonal: of the box of all shells.
pub fn diagonal<D: Displacement>(mesh: &DisplacedMesh<D>) -> f64 {
    let (lo, hi) = (0..mesh.triangle_count() as u32)
        .map(|p| mesh.shell_box(p))
        .fold(
            (glam::Vec3::INFINITY, glam::Vec3::NEG_INFINITY),
            |(l, h), (a, b)| (l.min(a), h.max(b)),
        );
    (hi - lo).as_dvec3().length()
}

/// Traces `rays` with both scenes and tallies the agreement.
pub fn agreement<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    walk: &Scene,
    pretess: &Scene,
    rays: &[Ray],
    diagonal: f64,
) -> Agreement {
    agreement_with(
        mesh,
        walk,
        &|h: &Hit| walk_cell(mesh, h),
        pretess,
        rays,
        diagonal,
    )
}

/// [`agreement`] of any scene of `mesh`'s microtriangles with `pretess`: `locate` gives the
/// base triangle and cell of the scene's hits (the `walk` fields are then that scene's).
pub fn agreement_with<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    walk: &Scene,
    locate: &(dyn Fn(&Hit) -> (u32, crate::grid::Cell) + Sync),
    pretess: &Scene,
    rays: &[Ray],
    diagonal: f64,
) -> Agreement {
    let judging = AtomicU64::new(MAX_JUDGED);
    tally_rays(mesh, walk, locate, pretess, rays, diagonal, &judging)
}

/// [`agreement_with`], judging disagreements by the brute force while `judging` (rays left to
/// judge) is not used up.
fn tally_rays<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    walk: &Scene,
    locate: &(dyn Fn(&Hit) -> (u32, crate::grid::Cell) + Sync),
    pretess: &Scene,
    rays: &[Ray],
    diagonal: f64,
    judging: &AtomicU64,
) -> Agreement {
    let n = mesh.n();
    let tally = |a: Agreement, ray: &Ray| {
        let mut a = a;
        a.rays += 1;
        let (w, p) = (walk.intersect1(ray), pretess.intersect1(ray));
        let (wt, pt) = (w.map(|h| h.t), p.map(|h| h.t));
        let (len, tol) = (ray.dir.as_dvec3().length(), 1e-6 * diagonal);
        if !same_answer(wt, pt, len, tol) {
            let left =
                judging.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |k| k.checked_sub(1));
            if left.is_ok() {
                let exact = exact_t(mesh, ray);
                a.judged += 1;
                a.walk_wrong += !same_answer(wt, exact, len, tol) as u64;
                a.pretess_wrong += !same_answer(pt, exact, len, tol) as u64;
            } else {
                a.unjudged += 1;
            }
        }
        match (w, p) {
            (None, None) => a.both_miss += 1,
            (Some(_), None) | (None, Some(_)) => a.hit_mismatch += 1,
            (Some(w), Some(p)) => {
                a.both_hit += 1;
                let len = ray.dir.as_dvec3().length();
                let err = (w.t as f64 - p.t as f64).abs() * len;
                a.max_abs_t_err = a.max_abs_t_err.max(err);
                let (prim, cell) = pretess::locate(p.prim_id, n);
                let pts = cell
                    .vertices()
                    .map(|g| mesh.surface_vertex(prim, &g).point.as_dvec3());
                let ng = (pts[1] - pts[0]).cross(pts[2] - pts[0]);
                let (o, d) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
                let cos = d.dot(ng).abs() / (len * ng.length());
                if cos >= 0.01 {
                    a.max_abs_t_err_non_grazing = a.max_abs_t_err_non_grazing.max(err);
                }
                if locate(&w) == (prim, cell) {
                    a.same_microtriangle += 1;
                    let exact = (pts[0] - o).dot(ng) / d.dot(ng);
                    let (we, pe) = (
                        (w.t as f64 - exact).abs() * len,
                        (p.t as f64 - exact).abs() * len,
                    );
                    a.max_walk_t_err_vs_f64 = a.max_walk_t_err_vs_f64.max(we);
                    a.max_pretess_t_err_vs_f64 = a.max_pretess_t_err_vs_f64.max(pe);
                } else if err > 1e-6 * diagonal {
                    a.different_microtriangle_far += 1;
                }
            }
        }
        a
    };
    let mut total = rays
        .par_chunks(4096)
        .map(|chunk| chunk.iter().fold(Agreement::default(), tally))
        .reduce(Agreement::default, merge);
    total.scene_diagonal = diagonal;
    total
}

fn merge(a: Agreement, b: Agreement) -> Agreement {
    Agreement {
        rays: a.rays + b.rays,
        both_hit: a.both_hit + b.both_hit,
        both_miss: a.both_miss + b.both_miss,
        hit_mismatch: a.hit_mismatch + b.hit_mismatch,
        same_microtriangle: a.same_microtriangle + b.same_microtriangle,
        different_microtriangle_far: a.different_microtriangle_far + b.different_microtriangle_far,
        max_abs_t_err: a.max_abs_t_err.max(b.max_abs_t_err),
        max_abs_t_err_non_grazing: a.max_abs_t_err_non_grazing.max(b.max_abs_t_err_non_grazing),
        max_walk_t_err_vs_f64: a.max_walk_t_err_vs_f64.max(b.max_walk_t_err_vs_f64),
        max_pretess_t_err_vs_f64: a.max_pretess_t_err_vs_f64.max(b.max_pretess_t_err_vs_f64),
        scene_diagonal: a.scene_diagonal.max(b.scene_diagonal),
        general_triangles: a.general_triangles.max(b.general_triangles),
        judged: a.judged + b.judged,
        walk_wrong: a.walk_wrong + b.walk_wrong,
        pretess_wrong: a.pretess_wrong + b.pretess_wrong,
        unjudged: a.unjudged + b.unjudged,
    }
}

/// The most bytes the comparison's pretess reference may need at the peak of its build.
pub const PRETESS_BUDGET: u64 = 20 << 30;

/// The whole comparison: build both scenes for `mesh`, shoot `count` seeded rays.
pub fn compare<D: Displacement>(
    device: &Device,
    mesh: Arc<DisplacedMesh<D>>,
    count: usize,
    seed: u64,
) -> Result<Agreement> {
    compare_with_progress(device, mesh, count, seed, &mut |_| {})
}

pub use crate::lab::progress::Step;

/// [`compare`], reporting each stage (building the walk, building pretess, making the rays)
/// when done and the tracing as it goes (in 64 blocks of rays).
pub fn compare_with_progress<D: Displacement>(
    device: &Device,
    mesh: Arc<DisplacedMesh<D>>,
    count: usize,
    seed: u64,
    progress: &mut dyn FnMut(Step),
) -> Result<Agreement> {
    let mut stage = |name: &str, f: &mut dyn FnMut() -> Result<()>| -> Result<()> {
        let start = std::time::Instant::now();
        f()?;
        progress(Step {
            stage: name,
            done: 1,
            total: 1,
            seconds: start.elapsed().as_secs_f64(),
        });
        Ok(())
    };
    let (mut walk, mut pre, mut rays) = (None, None, Vec::new());
    stage("walk scene", &mut || {
        walk = Some(walk_scene(device, &mesh)?);
        Ok(())
    })?;
    // Refused before it is built when its estimated peak (Embree's BVH and our lists, not only
    // its buffers) would pass the budget: on a machine of 24 GiB the kernel kills it otherwise.
    let need = crate::lab::bench::estimate_bytes(
        crate::lab::bench::Method::Pretess,
        mesh.triangle_count(),
        mesh.n(),
    );
    if need > PRETESS_BUDGET {
        return Err(Error::TooLarge {
            what: format!(
                "the pretess reference at N = {} of {} triangles (estimated peak)",
                mesh.n(),
                mesh.triangle_count()
            ),
            bytes: need,
            budget: PRETESS_BUDGET,
        });
    }
    stage("pretess scene", &mut || {
        pre = Some(pretess_scene(device, &mesh, PRETESS_BUDGET)?);
        Ok(())
    })?;
    stage("rays", &mut || {
        rays = rays::random_rays(&mesh, count, seed);
        Ok(())
    })?;
    let (walk, pre) = (walk.expect("built"), pre.expect("built"));
    let d = diagonal(&mesh);
    let block = count.div_ceil(64).max(1);
    let start = std::time::Instant::now();
    let mut total = Agreement::default();
    let judging = AtomicU64::new(MAX_JUDGED);
    let locate = |h: &Hit| walk_cell(&mesh, h);
    for part in rays.chunks(block) {
        let a = tally_rays(&mesh, &walk, &locate, &pre, part, d, &judging);
        total = merge(total, a);
        progress(Step {
            stage: "tracing",
            done: total.rays,
            total: rays.len() as u64,
            seconds: start.elapsed().as_secs_f64(),
        });
    }
    total.scene_diagonal = d;
    total.general_triangles = mesh.stats().general;
    Ok(total)
}
