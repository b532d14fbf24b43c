//! Camera rays at a displaced OBJ mesh (the general route on a real scan), for profiling:
//! `cargo run --release --example scan_camera -- mesh.obj AMPLITUDE` (fbm, N = 32, the terrain
//! scene's camera, 80x60 rays, one thread; `PASSES=2` traces them twice, the second time with
//! the height cache warm). Prints the time a ray, the cache's statistics and the callbacks'
//! counters.

use std::sync::Arc;

use microwalk::displacement::{Builtin, Fbm};
use microwalk::embree::Device;
use microwalk::geometry::callback_log;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let path = a.get(1).expect("usage: scan_camera mesh.obj AMPLITUDE");
    let data = microwalk::lab::scenes::load_obj(std::path::Path::new(path))?;
    let amp: f32 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.3);
    let passes: u32 = std::env::var("PASSES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let d = Builtin::Fbm(Fbm {
        amplitude: amp,
        frequency: 3.0,
        octaves: 5,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 1,
    });
    let mesh = Arc::new(DisplacedMesh::new(data, 32, d)?);
    let cam = microwalk::lab::scenes::builtin("terrain")?.camera;
    let device = Device::with_config("threads=1")?;
    let scene = walk_scene(&device, &mesh)?;
    let log = callback_log(scene.geometry(0).expect("the mesh's geometry"))
        .expect("the walk's callback log");
    let (w, h) = (80u32, 60u32);
    let t = std::time::Instant::now();
    let mut hits = 0;
    for _ in 0..passes {
        for y in 0..h {
            for x in 0..w {
                let d = cam.dir(x as f32, y as f32, w, h);
                hits += scene
                    .intersect1(&microwalk::embree::Ray::new(cam.eye, d))
                    .is_some() as u32;
            }
        }
    }
    println!(
        "{hits} hits, {:?} per ray, cache {:?}\n{:?}",
        t.elapsed() / (w * h * passes),
        mesh.cache_stats(),
        log.counters()
    );
    Ok(())
}
