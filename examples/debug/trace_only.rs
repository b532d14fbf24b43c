//! Traces seeded random rays with the walk only (for profiling with callgrind), `passes` times
//! over the same rays (the later passes find the heights the first one cached).
//! `cargo run --release --example trace_only -- terrain 16 20000 [passes] [cache-bytes] [patches-per-side]`
//! (`CAMERA=1`: the scene camera's rays instead, an image `count` pixels wide at 4:3, as the
//! bench traces; `DIFFUSE=1` with it: one cosine-distributed bounce from each camera hit, as
//! `bench --rays diffuse`; `PRETESS=1`: trace the same microtriangles pre-tessellated, for
//! comparison)

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let passes: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let camera = spec.camera;
    let device = Device::with_config("threads=1")?;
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
    let scene = if std::env::var("PRETESS").is_ok() {
        pretess_scene(&device, &mesh, 4 << 30)?
    } else {
        walk_scene(&device, &mesh)?
    };
    let rays = if std::env::var("DIFFUSE").is_ok() {
        // The bounces of the walk's own hits (the same as pretess's).
        let hits: Vec<_> = rays.iter().map(|r| scene.intersect1(r)).collect();
        mesh.reset_cache_counts();
        microwalk::lab::rays::diffuse_bounces(&rays, &hits, 1)
    } else {
        rays
    };
    let count = rays.len();
    let mut best = f64::INFINITY;
    for pass in 0..passes {
        let start = std::time::Instant::now();
        let hits = rays
            .iter()
            .filter(|r| {
                if std::env::var_os("TWICE").is_some() {
                    std::hint::black_box(scene.intersect1(r));
                }
                scene.intersect1(r).is_some()
            })
            .count();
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
