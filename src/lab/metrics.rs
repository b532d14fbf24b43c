//! Error metrics of one method's hits against a reference's (the oracle's), ray for ray, and
//! the parallel tracing that produces the hits.

use std::time::{Duration, Instant};

use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;

use crate::embree::{Hit, Ray, Scene};
use crate::lab::scenes::Camera;

/// One primary ray per pixel of a `width x height` image, row by row from the top.
pub fn camera_rays(camera: &Camera, width: u32, height: u32) -> Vec<Ray> {
    (0..height)
        .flat_map(|y| {
            (0..width)
                .map(move |x| Ray::new(camera.eye, camera.dir(x as f32, y as f32, width, height)))
        })
        .collect()
}

/// CPU time used so far by all threads of this process (`CLOCK_PROCESS_CPUTIME_ID`), or `None`
/// where it cannot be read. Around a trace it is the tracing threads' time: unlike wall time it
/// does not count what other processes on a shared machine take from them.
pub fn process_cpu_time() -> Option<Duration> {
    #[cfg(all(target_os = "linux", target_pointer_width = "64"))]
    {
        /// `struct timespec` of 64-bit Linux: two `long`s.
        #[repr(C)]
        struct Timespec {
            tv_sec: i64,
            tv_nsec: i64,
        }
        unsafe extern "C" {
            fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
        }
        const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
        let mut ts = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: the C library's clock_gettime writes one `struct timespec` (laid out as
        // `Timespec` on 64-bit Linux) through a pointer to a live, writable value.
        let rc = unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
        (rc == 0).then(|| Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32))
    }
    #[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
    {
        None
    }
}

/// Traces `rays` on all cores (rayon) and returns the first hits and the wall time.
pub fn trace(scene: &Scene, rays: &[Ray]) -> (Vec<Option<Hit>>, Duration) {
    let start = Instant::now();
    let hits = rays
        .par_chunks(256)
        .flat_map_iter(|chunk| chunk.iter().map(|r| scene.intersect1(r)))
        .collect();
    (hits, start.elapsed())
}

/// What [`trace_within`] traced.
#[derive(Debug, Clone)]
pub struct Traced {
    /// One entry a ray: `None` for a ray left untraced when the time ran out.
    pub hits: Vec<Option<Option<Hit>>>,
    /// Rays traced.
    pub traced: usize,
    /// Wall time spent tracing.
    pub elapsed: Duration,
}

impl Traced {
    /// Whether the time ran out before every ray was traced.
    pub fn stopped_early(&self) -> bool {
        self.traced < self.hits.len()
    }
}

/// Rays a chunk of [`trace_within`]: neighbours in a camera's image, so a chunk stays coherent.
const CHUNK: usize = 64;

/// Traces `rays` on all cores in chunks of 64 visited in a fixed shuffled order, tracing no
/// ray after `budget` has passed once one ray is done (the clock is read every 4 rays, so a
/// trace overruns by at most 4 rays a thread). A trace stopped early has traced a uniform
/// sample of the chunks (the last ones in part), not the top of the image.
pub fn trace_within(scene: &Scene, rays: &[Ray], budget: Duration) -> Traced {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    use std::sync::atomic::{AtomicBool, Ordering};
    let chunks = rays.len().div_ceil(CHUNK);
    let mut order: Vec<usize> = (0..chunks).collect();
    order.shuffle(&mut rand_pcg::Pcg64Mcg::seed_from_u64(0x5eed));
    let started = AtomicBool::new(false);
    let start = Instant::now();
    let done: Vec<(usize, Vec<Option<Option<Hit>>>)> = order
        .par_iter()
        .map(|&c| {
            let part = &rays[c * CHUNK..((c + 1) * CHUNK).min(rays.len())];
            let mut out = vec![None; part.len()];
            for (k, r) in part.iter().enumerate() {
                if k % 4 == 0 && started.load(Ordering::Relaxed) && start.elapsed() > budget {
                    break;
                }
                out[k] = Some(scene.intersect1(r));
                if k == 0 && !started.load(Ordering::Relaxed) {
                    started.store(true, Ordering::Relaxed);
                }
            }
            (c, out)
        })
        .collect();
    let elapsed = start.elapsed();
    let mut hits = vec![None; rays.len()];
    for (c, part) in done {
        hits[c * CHUNK..c * CHUNK + part.len()].copy_from_slice(&part);
    }
    let traced = hits.iter().filter(|h| h.is_some()).count();
    Traced {
        hits,
        traced,
        elapsed,
    }
}

/// Traces `rays` for use as a reference, guarding against pinholes: each ray is traced with
/// six companions whose directions are turned by `eps` radians, at 60 degree steps around it.
/// Where at least four companions hit and agree on `t` to within `1e-3` of their median, and the
/// ray itself misses or lands more than `1e-2` of `t` away from them, the ray went through a
/// crack narrower than the companions' spread (a crack line holds at most the two companions
/// that point along it; a straight silhouette through the ray leaves at most three on one
/// side). It then gets the median companion's hit, with `t` scaled to its own direction.
/// Returns the hits and how many were patched so.
///
/// Why: Embree's subdivision tessellation has such cracks even without displacement (shared
/// edges between a face's quad sub-patches, and between faces, are evaluated per patch and
/// differ by rounding): on the flat terrain base at rate 128, vertical rays exactly on those
/// edges miss, and camera rays on displaced surfaces meet about one crack per 10⁴ to 10⁵ rays.
pub fn trace_guarded(scene: &Scene, rays: &[Ray], eps: f32) -> (Vec<Option<Hit>>, usize) {
    let patched: Vec<(Option<Hit>, bool)> = rays
        .par_chunks(64)
        .flat_map_iter(|chunk| {
            chunk.iter().map(|ray| {
                let centre = scene.intersect1(ray);
                let len = ray.dir.length();
                let u = ray.dir.any_orthonormal_vector();
                let v = ray.dir.cross(u).normalize();
                let mut ts: Vec<(f32, Hit)> = (0..6)
                    .filter_map(|k| {
                        let a = k as f32 * std::f32::consts::FRAC_PI_3;
                        let r = Ray {
                            dir: ray.dir + (u * a.cos() + v * a.sin()) * (eps * len),
                            ..*ray
                        };
                        // The parameter along the turned ray, scaled to the original's direction.
                        scene
                            .intersect1(&r)
                            .map(|h| (h.t * r.dir.length() / len, h))
                    })
                    .collect();
                if ts.len() < 4 {
                    return (centre, false);
                }
                ts.sort_by(|a, b| a.0.total_cmp(&b.0));
                let (median, hit) = ts[ts.len() / 2];
                let agree = ts
                    .iter()
                    .filter(|t| (t.0 - median).abs() <= 1e-3 * median)
                    .count();
                if agree < 4 {
                    return (centre, false);
                }
                match centre {
                    Some(c) if (c.t - median).abs() <= 1e-2 * median => (centre, false),
                    _ => (Some(Hit { t: median, ..hit }), true),
                }
            })
        })
        .collect();
    let count = patched.iter().filter(|p| p.1).count();
    (patched.into_iter().map(|p| p.0).collect(), count)
}

/// How far one method's hits are from a reference's, over the same rays.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ErrorMetrics {
    /// Rays compared.
    pub rays: u64,
    /// Rays that both hit.
    pub both_hit: u64,
    /// Rays where one hits and the other misses.
    pub mismatch: u64,
    /// `mismatch / rays`.
    pub mismatch_frac: f64,
    /// Over the rays both hit: RMS of `|t - t_ref| · |dir|` (a distance) relative to the scene
    /// diagonal.
    pub rms_rel_t_err: f64,
    /// The same, largest.
    pub max_rel_t_err: f64,
    /// 99th percentile of the same.
    pub p99_rel_t_err: f64,
    /// Mean angle in degrees between the two geometric normals, each turned to face the ray
    /// (so that a method's winding convention does not count), over the rays both hit.
    pub mean_normal_angle_deg: f64,
}

/// The metrics of `hits` against `reference` on `rays` (three slices of one length), with
/// distances relative to `diagonal`.
pub fn errors(
    hits: &[Option<Hit>],
    reference: &[Option<Hit>],
    rays: &[Ray],
    diagonal: f64,
) -> ErrorMetrics {
    assert_eq!(hits.len(), reference.len());
    assert_eq!(hits.len(), rays.len());
    let mut m = ErrorMetrics {
        rays: rays.len() as u64,
        ..Default::default()
    };
    let mut errs = Vec::new();
    let (mut angle_sum, mut angles) = (0.0f64, 0u64);
    for ((h, r), ray) in hits.iter().zip(reference).zip(rays) {
        match (h, r) {
            (None, None) => {}
            (Some(_), None) | (None, Some(_)) => m.mismatch += 1,
            (Some(h), Some(r)) => {
                m.both_hit += 1;
                let d = ray.dir.as_dvec3();
                let e = (h.t as f64 - r.t as f64).abs() * d.length() / diagonal;
                errs.push(e);
                if let Some(a) = facing_angle(h.ng, r.ng, ray.dir) {
                    angle_sum += a;
                    angles += 1;
                }
            }
        }
    }
    m.mismatch_frac = m.mismatch as f64 / m.rays.max(1) as f64;
    if !errs.is_empty() {
        m.rms_rel_t_err = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        m.max_rel_t_err = errs.iter().copied().fold(0.0, f64::max);
        let k = ((errs.len() as f64 * 0.99).ceil() as usize).clamp(1, errs.len()) - 1;
        m.p99_rel_t_err = *errs.select_nth_unstable_by(k, |a, b| a.total_cmp(b)).1;
    }
    if angles > 0 {
        m.mean_normal_angle_deg = angle_sum / angles as f64;
    }
    m
}

/// The angle in degrees between `a` and `b` after turning each to face against `dir`; `None`
/// when either is zero or not finite.
fn facing_angle(a: Vec3, b: Vec3, dir: Vec3) -> Option<f64> {
    let (a, b, d) = (a.as_dvec3(), b.as_dvec3(), dir.as_dvec3());
    let (la, lb) = (a.length(), b.length());
    if !(la > 0.0 && lb > 0.0 && la.is_finite() && lb.is_finite()) {
        return None;
    }
    let fa = if a.dot(d) > 0.0 { -a / la } else { a / la };
    let fb = if b.dot(d) > 0.0 { -b / lb } else { b / lb };
    Some(fa.dot(fb).clamp(-1.0, 1.0).acos().to_degrees())
}
