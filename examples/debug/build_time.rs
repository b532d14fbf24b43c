//! Times the walk's build phases on a built-in scene: the mesh (bounds of triangles and
//! patches) and Embree's BVH over the patch boxes, best of `repeats`.
//! `cargo run --release --example build_time -- terrain 64 [repeats] [threads]` (`QUALITY=low`,
//! `medium` or `high`: that Embree build quality; `COMPACT=1`: with compact nodes; `BOXES=1`:
//! time the patch boxes alone; `PATCHES=P`: P patches a side)

use std::sync::Arc;
use std::time::Instant;

use microwalk::embree::Device;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::DisplacedMesh;

/// CPU time of all this process's threads so far, in ms (Linux).
fn cpu_ms() -> f64 {
    let mut ns = 0u64;
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for t in tasks.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|x| x.parse().ok())
                    .unwrap_or(0);
            }
        }
    }
    ns as f64 * 1e-6
}

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(64);
    let repeats: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5);
    let threads: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(2);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let device = Device::with_config(&format!("threads={threads}"))?;
    let (mut mesh_ms, mut scene_ms) = (f64::INFINITY, f64::INFINITY);
    let (mut mesh_cpu, mut scene_cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..repeats {
        let data = spec.mesh.clone();
        let cpu0 = cpu_ms();
        let start = Instant::now();
        let mut builder = DisplacedMesh::builder(data, spec.displacement.clone()).resolution(n);
        if let Some(p) = std::env::var("PATCHES").ok().and_then(|p| p.parse().ok()) {
            builder = builder.patches(p);
        }
        let mesh = Arc::new(builder.build()?);
        let built = Instant::now();
        let cpu1 = cpu_ms();
        let scene = match std::env::var("QUALITY").as_deref() {
            Ok(q) => {
                let mut scene = microwalk::embree::Scene::new(&device)?;
                if std::env::var("COMPACT").is_ok() {
                    scene.set_flags(microwalk::ffi::RTC_SCENE_FLAG_COMPACT);
                }
                scene.set_build_quality(match q {
                    "low" => microwalk::ffi::RTC_BUILD_QUALITY_LOW,
                    "high" => microwalk::ffi::RTC_BUILD_QUALITY_HIGH,
                    _ => microwalk::ffi::RTC_BUILD_QUALITY_MEDIUM,
                });
                scene.attach(microwalk::geometry::user_geometry(&device, mesh.clone())?)?;
                scene.commit()?;
                scene
            }
            Err(_) => walk_scene(&device, &mesh)?,
        };
        let done = Instant::now();
        let cpu2 = cpu_ms();
        mesh_cpu = mesh_cpu.min(cpu1 - cpu0);
        scene_cpu = scene_cpu.min(cpu2 - cpu1);
        if std::env::var("BOXES").is_ok() {
            let t = Instant::now();
            let mut s = 0.0f32;
            for id in 0..mesh.patch_count() {
                s += mesh.patch_box(id).0.x;
            }
            println!(
                "patch boxes serial {:.1} ms ({s})",
                t.elapsed().as_secs_f64() * 1e3
            );
        }
        mesh_ms = mesh_ms.min((built - start).as_secs_f64() * 1e3);
        scene_ms = scene_ms.min((done - built).as_secs_f64() * 1e3);
        drop(scene);
    }
    println!(
        "{name} N = {n}: mesh {mesh_ms:.1} ms, scene {scene_ms:.1} ms; CPU time mesh \
         {mesh_cpu:.1} ms, scene {scene_cpu:.1} ms (best of {repeats})"
    );
    Ok(())
}
