//! Traces seeded random rays with the walk only (for profiling with callgrind), `passes` times
//! over the same rays (the later passes find the heights the first one cached), and prints each
//! pass's time a ray, the fastest warm pass's, and (on standard error) the build's two parts.
//! `cargo run --release --example trace_only -- terrain 16 20000 [passes] [cache-bytes] [patches-per-side]`
//!
//! - `CAMERA=1`: the scene camera's rays instead, an image `count` pixels wide at 4:3, as the
//!   bench traces; `DIFFUSE=1` with it: one cosine-distributed bounce from each camera hit, as
//!   `bench --rays diffuse`;
//! - `PRETESS=1`: the same microtriangles pre-tessellated (Embree's default flags, as the
//!   bench's `pretess`), for comparison; `COMPACT=1`: the walk's scene with
//!   `RTC_SCENE_FLAG_COMPACT` (Embree's 4-wide BVH over the patches);
//! - `TWICE=1`: each ray traced twice in a row (the second finds what it reads in the
//!   processor's caches: the difference from one trace is the time spent waiting on memory);
//! - `THREADS=T`: T threads taking chunks of 256 rays in turn; `RAYON=1`: the bench's own
//!   trace (`lab::metrics::trace`); `DEVICE_DEFAULT=1`: Embree's default device (all threads
//!   for the build) instead of one thread; `FLUSH_MIB=M`: M MiB read and written between
//!   passes (other work pushing the traces' data out of the processor's caches).

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{pretess_scene_with_flags, walk_scene, walk_scene_with_flags};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let passes: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let camera = spec.camera;
    let device = if std::env::var_os("DEVICE_DEFAULT").is_some() {
        Device::new()?
    } else {
        Device::with_config("threads=1")?
    };
    let built = std::time::Instant::now();
    let mut mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
    if let Some(p) = args.get(6).and_then(|s| s.parse().ok()) {
        mesh = mesh.with_patches(p)?;
    }
    if let Some(bytes) = args.get(5).and_then(|s| s.parse().ok()) {
        mesh = mesh.with_cache_bytes(bytes);
    }
    let mesh = Arc::new(mesh);
    let rays = if std::env::var("CAMERA").is_ok() {
        microwalk::lab::metrics::camera_rays(&camera, count as u32, count as u32 * 3 / 4)
    } else {
        microwalk::lab::rays::random_rays(&mesh, count, 1)
    };
    let meshed = built.elapsed();
    let scene = if std::env::var("PRETESS").is_ok() {
        pretess_scene_with_flags(&device, &mesh, 4 << 30, microwalk::ffi::RTC_SCENE_FLAG_NONE)?
    } else if std::env::var_os("COMPACT").is_some() {
        walk_scene_with_flags(&device, &mesh, microwalk::ffi::RTC_SCENE_FLAG_COMPACT)?
    } else {
        walk_scene(&device, &mesh)?
    };
    eprintln!(
        "mesh built in {:.1} ms, scene in {:.1} ms",
        meshed.as_secs_f64() * 1e3,
        (built.elapsed() - meshed).as_secs_f64() * 1e3
    );
    let rays = if std::env::var("DIFFUSE").is_ok() {
        // The bounces of the walk's own hits (the same as pretess's).
        let hits: Vec<_> = rays.iter().map(|r| scene.intersect1(r)).collect();
        mesh.reset_cache_counts();
        microwalk::lab::rays::diffuse_bounces(&rays, &hits, 1)
    } else {
        rays
    };
    let count = rays.len();
    let twice = std::env::var_os("TWICE").is_some();
    let threads: usize = std::env::var("THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(1);
    // Other work between passes, as a renderer's shading: this many MiB read and written.
    let mut other: Vec<u64> = vec![
        0;
        std::env::var("FLUSH_MIB")
            .ok()
            .and_then(|m| m.parse::<usize>().ok())
            .unwrap_or(0)
            << 17
    ];
    let mut best = f64::INFINITY;
    for pass in 0..passes {
        for (i, w) in other.iter_mut().enumerate() {
            *w = w.wrapping_add(i as u64);
        }
        std::hint::black_box(&other);
        let start = std::time::Instant::now();
        let trace = |rays: &[microwalk::embree::Ray]| {
            rays.iter()
                .filter(|r| {
                    if twice {
                        std::hint::black_box(scene.intersect1(r));
                    }
                    scene.intersect1(r).is_some()
                })
                .count()
        };
        let hits = if std::env::var_os("RAYON").is_some() {
            let (hits, _) = microwalk::lab::metrics::trace(&scene, &rays);
            hits.iter().filter(|h| h.is_some()).count()
        } else if threads > 1 {
            // Chunks of 256 rays taken in turn by the threads, as the bench's trace does.
            let next = std::sync::atomic::AtomicUsize::new(0);
            std::thread::scope(|s| {
                let workers: Vec<_> = (0..threads)
                    .map(|_| {
                        s.spawn(|| {
                            let mut hits = 0;
                            loop {
                                let at = next.fetch_add(256, std::sync::atomic::Ordering::Relaxed);
                                if at >= rays.len() {
                                    return hits;
                                }
                                hits += trace(&rays[at..(at + 256).min(rays.len())]);
                            }
                        })
                    })
                    .collect();
                workers.into_iter().map(|w| w.join().unwrap()).sum()
            })
        } else {
            trace(&rays)
        };
        let ns = start.elapsed().as_nanos() as f64 / count as f64;
        if pass > 0 {
            best = best.min(ns);
        }
        println!(
            "{hits} hits of {count}; {ns:.0} ns a ray; cache {:?}",
            mesh.cache_stats()
        );
    }
    if passes > 1 {
        println!("fastest warm pass: {best:.0} ns a ray");
    }
    Ok(())
}
