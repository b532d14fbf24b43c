//! Lists the random rays (`rays::random_rays`) on which the walk and pretess disagree, with
//! both hits. `cargo run --release --example find_mismatch -- vase 16 20000 1`
use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let spec = microwalk::lab::scenes::builtin(&a[1])?;
    let n: u32 = a[2].parse().unwrap();
    let count: usize = a[3].parse().unwrap();
    let seed: u64 = a[4].parse().unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement)?);
    let device = Device::new()?;
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 8 << 30)?;
    let rays = microwalk::lab::rays::random_rays(&mesh, count, seed);
    // Rays starting on the surface (a t within 1e-5 of 0) are ties either way and not counted.
    let on_surface = |t: f32| t.abs() < 1e-5;
    let (mut shown, mut real, mut ties) = (0, 0, 0);
    for (i, r) in rays.iter().enumerate() {
        let (w, p) = (walk.intersect1(r), pre.intersect1(r));
        let differ = match (&w, &p) {
            (Some(a), Some(b)) => (a.t - b.t).abs() > 1e-4,
            (None, None) => false,
            _ => true,
        };
        let tie = w.iter().chain(p.iter()).any(|h| on_surface(h.t));
        if differ && tie {
            ties += 1;
            continue;
        }
        real += differ as u32;
        if differ && shown < 12 {
            shown += 1;
            let pp = p.map(|h| {
                let tri = h.prim_id / (n * n);
                (h.t, tri, mesh.info(tri).route)
            });
            println!(
                "ray {i}: walk {:?} pretess (t, prim, route) {:?}",
                w.map(|h| (h.t, h.prim_id)),
                pp
            );
        }
    }
    println!("{real} rays differ; {ties} more differ only by a hit at the ray's origin");
    Ok(())
}
