//! Rays with tiny directions (length `SCALE`, default 1e-30) from inside the sphere: how many
//! hit through Embree (walk and pretess scenes) and by the brute force.
//! `cargo run --release --example tiny_dir -- [scale] [rays]`

use glam::Vec3;
use microwalk::embree::{Device, Ray};
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::lab::rays::random_unit;
use microwalk::lab::stress;
use rand::SeedableRng;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let scale: f32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1e-30);
    let count: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let device = Device::new()?;
    let mesh = std::sync::Arc::new(stress::sphere_mesh(3, 1.0, Vec3::ZERO, 16)?);
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 1 << 30)?;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let (mut w, mut p, mut b) = (0, 0, 0);
    for _ in 0..count {
        let ray = Ray::new(random_unit(&mut rng) * 0.5, random_unit(&mut rng) * scale);
        w += walk.intersect1(&ray).is_some() as u32;
        p += pre.intersect1(&ray).is_some() as u32;
        b += (0..mesh.triangle_count() as u32)
            .any(|prim| stress::brute_force(&mesh, prim, &ray).is_some()) as u32;
    }
    println!(
        "direction length {scale:e}: of {count} rays, walk {w}, pretess {p}, brute force {b} hit"
    );
    Ok(())
}
