//! The work per ray of a stress case's mesh: routes, walks, cells, heights, bounds and boxes
//! per ray, this thread's CPU time per ray (steadier than wall time on a shared machine),
//! and the median and slowest wall time per ray.
//! `cargo run --release --example route_cost -- sphere-far|sphere|scan|terrain|vase[@camera] [N]
//! [rays]`

use std::sync::Arc;
use std::time::Instant;

use microwalk::embree::Device;
use microwalk::geometry::callback_log;
use microwalk::lab::compare::walk_scene;
use microwalk::lab::stress::{self, EMBREE_OFFSET};
use microwalk::lab::{rays, scan, scenes};
use microwalk::mesh::DisplacedMesh;
use rand::SeedableRng;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("sphere-far", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(35);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let device = Device::new()?;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let (mesh, list) = match name {
        "sphere-far" => {
            let m = stress::sphere_mesh(2, 2.0, EMBREE_OFFSET, n)?;
            let l = stress::inside_rays(&mut rng, EMBREE_OFFSET, 1.5, count);
            (m, l.into_iter().map(|s| s.ray).collect::<Vec<_>>())
        }
        "sphere" => {
            let m = stress::sphere_mesh(3, 1.0, glam::Vec3::ZERO, n)?;
            let l = stress::inside_rays(&mut rng, glam::Vec3::ZERO, 0.8, count);
            (m, l.into_iter().map(|s| s.ray).collect())
        }
        "scan" => {
            let data = scan::bunny(scan::Normals::Area)?;
            let size = scan::bunny_size(&data);
            let m = DisplacedMesh::new(data, n, scan::fbm(0.03 * size, size))?;
            let l = rays::random_rays(&m, count, 1);
            (m, l)
        }
        other => {
            // `NAME` for the seeded random rays, `NAME@camera` for the scene camera's rays
            // through a grid of pixels (as the benchmark shoots them).
            let (scene, camera) = match other.strip_suffix("@camera") {
                Some(s) => (s, true),
                None => (other, false),
            };
            let spec = scenes::builtin(scene)?;
            let cam = spec.camera;
            let m = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
            let l = if camera {
                let side = (count as f64).sqrt().ceil() as u32;
                (0..count as u32)
                    .map(|k| {
                        let d = cam.dir((k % side) as f32, (k / side) as f32, side, side);
                        microwalk::embree::Ray::new(cam.eye, d)
                    })
                    .collect()
            } else {
                rays::random_rays(&m, count, 1)
            };
            (m, l)
        }
    };
    println!("{name} N = {n}: {:?}", mesh.stats());
    let mesh = Arc::new(mesh);
    let walk = walk_scene(&device, &mesh)?;
    let log = callback_log(walk.geometry(0).unwrap()).unwrap();
    log.reset_counters();
    let cpu0 = cpu_ns();
    let mut times = Vec::with_capacity(list.len());
    let mut hits = 0;
    for r in &list {
        let t = Instant::now();
        hits += walk.intersect1(r).is_some() as usize;
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let cpu = (cpu_ns() - cpu0) as f64 / 1e3 / count as f64;
    let c = log.counters();
    let per = |x: u64| x as f64 / count as f64;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "{hits} hits; per ray: {:.2} walks ({:.2} general), {:.1} cells, {:.1} heights, {:.1} \
         bounds, {:.1} boxes; {cpu:.2} us of CPU; median {:.1} us, slowest {:.1} us",
        per(c.walks),
        per(c.general),
        per(c.cells),
        per(c.heights),
        per(c.bounds),
        per(c.boxes),
        sorted[sorted.len() / 2],
        sorted[sorted.len() - 1]
    );
    Ok(())
}

/// This thread's time on the CPU so far, in nanoseconds (Linux: first field of schedstat).
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}
