//! Times the walk and pretess separately on a built-in scene and prints the walk's counters.
//! `cargo run --release --example profile_walk -- terrain 16 100000 [patches-per-side]`
//! (`NOPRE=1`: without pretess)

use std::sync::Arc;
use std::time::Instant;

use microwalk::embree::Device;
use microwalk::geometry::callback_log;
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let device = Device::new()?;
    let t = Instant::now();
    let mut mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
    if let Some(p) = args.get(4).and_then(|s| s.parse().ok()) {
        mesh = mesh.with_patches(p)?;
    }
    println!("mesh build {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    println!(
        "{} patches a side; routes: {:?}",
        mesh.patches_per_side(),
        mesh.stats()
    );
    let mesh = Arc::new(mesh);
    let rays = microwalk::lab::rays::random_rays(&mesh, count, 1);
    let t = Instant::now();
    let walk = walk_scene(&device, &mesh)?;
    println!("walk build {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let t = Instant::now();
    // Pretess is skipped where it would not fit in 4 GiB (N in the hundreds).
    let pre = match std::env::var("NOPRE") {
        Ok(_) => Err(microwalk::Error::InvalidArgument("NOPRE is set".into())),
        Err(_) => pretess_scene(&device, &mesh, 4 << 30),
    };
    match &pre {
        Ok(_) => println!("pretess build {:.1} ms", t.elapsed().as_secs_f64() * 1e3),
        Err(e) => println!("pretess skipped: {e}"),
    }
    let t = Instant::now();
    let hits = rays.iter().filter(|r| walk.intersect1(r).is_some()).count();
    let dt = t.elapsed().as_secs_f64();
    let log = callback_log(walk.geometry(0).unwrap()).unwrap();
    let c = log.counters();
    let per_ray = |x: u64| x as f64 / count as f64;
    println!(
        "walk: {hits} hits, {:.2} us/ray, {:.2} callbacks/ray ({:.2} general), {:.2} cells/ray, \
         {:.2} heights/ray, {:.2} bounds/ray, {:.2} boxes/ray",
        dt * 1e6 / count as f64,
        per_ray(c.walks),
        per_ray(c.general),
        per_ray(c.cells),
        per_ray(c.heights),
        per_ray(c.bounds),
        per_ray(c.boxes)
    );
    // Again, with the bounds the first pass cached (as the later rays of a render see them).
    log.reset_counters();
    let t = Instant::now();
    let again = rays.iter().filter(|r| walk.intersect1(r).is_some()).count();
    let c = log.counters();
    println!(
        "walk again: {again} hits, {:.2} us/ray, {:.2} cells/ray, {:.2} heights/ray, {:.2} bounds/ray",
        t.elapsed().as_secs_f64() * 1e6 / count as f64,
        per_ray(c.cells),
        per_ray(c.heights),
        per_ray(c.bounds)
    );
    let Ok(pre) = pre else { return Ok(()) };
    let t = Instant::now();
    let hits = rays.iter().filter(|r| pre.intersect1(r).is_some()).count();
    println!(
        "pretess: {hits} hits, {:.2} us/ray",
        t.elapsed().as_secs_f64() * 1e6 / count as f64
    );
    Ok(())
}
