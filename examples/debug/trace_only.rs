//! Traces seeded random rays with the walk only (for profiling with callgrind), `passes` times
//! over the same rays (the later passes find the heights the first one cached).
//! `cargo run --release --example trace_only -- terrain 16 20000 [passes] [cache-bytes] [patches-per-side]`

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(20_000);
    let passes: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let device = Device::with_config("threads=1")?;
    let mut mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
    if let Some(p) = args.get(6).and_then(|s| s.parse().ok()) {
        mesh = mesh.with_patches(p)?;
    }
    if let Some(bytes) = args.get(5).and_then(|s| s.parse().ok()) {
        mesh = mesh.with_cache_bytes(bytes);
    }
    let mesh = Arc::new(mesh);
    let rays = microwalk::lab::rays::random_rays(&mesh, count, 1);
    let scene = walk_scene(&device, &mesh)?;
    for _ in 0..passes {
        let hits = rays
            .iter()
            .filter(|r| scene.intersect1(r).is_some())
            .count();
        println!("{hits} hits of {count}; cache {:?}", mesh.cache_stats());
    }
    Ok(())
}
