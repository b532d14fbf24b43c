use microwalk::displacement::{Builtin, Fbm};
use microwalk::embree::Device;
use microwalk::geometry::callback_log;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::DisplacedMesh;
use std::sync::Arc;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let data = microwalk::lab::scenes::load_obj(std::path::Path::new(&a[1])).unwrap();
    let amp: f32 = a[2].parse().unwrap();
    let d = Builtin::Fbm(Fbm {
        amplitude: amp,
        frequency: 3.0,
        octaves: 5,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 1,
    });
    let mesh = Arc::new(DisplacedMesh::new(data, 32, d).unwrap());
    let cam = microwalk::lab::scenes::builtin("terrain").unwrap().camera;
    let device = Device::with_config("threads=1").unwrap();
    let scene = walk_scene(&device, &mesh).unwrap();
    let log = callback_log(scene.geometry(0).unwrap()).unwrap();
    let (w, h) = (80u32, 60u32);
    let t = std::time::Instant::now();
    let mut hits = 0;
    for y in 0..h {
        for x in 0..w {
            let d = cam.dir(x as f32, y as f32, w, h);
            hits += scene
                .intersect1(&microwalk::embree::Ray::new(cam.eye, d))
                .is_some() as u32;
        }
    }
    println!(
        "{hits} hits, {:?} per ray, cache {:?}\n{:?}",
        t.elapsed() / (w * h),
        mesh.cache_stats(),
        log.counters()
    );
}
