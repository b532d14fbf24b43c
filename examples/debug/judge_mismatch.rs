//! Judges the random rays (`rays::random_rays`) on which the walk and pretess disagree (one
//! hits, the other misses, or their `t` differ by more than 1e-6 of the scene diagonal) by the
//! double-precision brute force over every microtriangle (`stress::brute_force`), and
//! says who is right, apart for rays whose origin is on the surface (a hit within 1e-5 of the
//! ray's start). `cargo run --release --example judge_mismatch -- vase 32 100000 2027`
use std::sync::Arc;

use microwalk::embree::{Device, Ray};
use microwalk::lab::compare::{pretess_scene, walk_cell, walk_scene};
use microwalk::lab::rays::random_rays;
use microwalk::lab::stress::{RefHit, brute_force};
use microwalk::mesh::DisplacedMesh;

/// The nearest microtriangle of the whole mesh hit by `ray`, in double precision.
fn exact<D: microwalk::displacement::Displacement>(
    mesh: &DisplacedMesh<D>,
    ray: &Ray,
) -> Option<RefHit> {
    let mut best: Option<RefHit> = None;
    for prim in 0..mesh.triangle_count() as u32 {
        let tfar = best.map_or(ray.tfar, |b| b.t);
        if let Some(h) = brute_force(mesh, prim, &Ray { tfar, ..*ray })
            && best.is_none_or(|b| h.t < b.t)
        {
            best = Some(h);
        }
    }
    best
}

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let spec = microwalk::lab::scenes::builtin(&a[1])?;
    let n: u32 = a[2].parse().unwrap();
    let count: usize = a[3].parse().unwrap();
    let seed: u64 = a[4].parse().unwrap();
    let shown: usize = a.get(5).and_then(|s| s.parse().ok()).unwrap_or(12);
    let device = Device::new()?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement)?);
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 16 << 30)?;
    let diagonal = microwalk::lab::compare::diagonal(&mesh);
    let rays = random_rays(&mesh, count, seed);
    // [origin tie, other] x [walk right, pretess right, both right, neither]
    let mut tally = [[0u32; 4]; 2];
    let mut printed = 0;
    let mut worst = (0.0, 0);
    for (i, r) in rays.iter().enumerate() {
        let (w, p) = (walk.intersect1(r), pre.intersect1(r));
        let close = |x: Option<f32>, y: Option<f32>| match (x, y) {
            (None, None) => true,
            (Some(x), Some(y)) => {
                ((x - y).abs() as f64) * (r.dir.as_dvec3().length()) <= 1e-6 * diagonal
            }
            _ => false,
        };
        if close(w.map(|h| h.t), p.map(|h| h.t)) {
            continue;
        }
        let exact = exact(&mesh, r);
        let et = exact.map(|h| h.t);
        let (wr, pr) = (close(w.map(|h| h.t), et), close(p.map(|h| h.t), et));
        let tie = [w.map(|h| h.t), p.map(|h| h.t), et]
            .iter()
            .flatten()
            .any(|t| t.abs() < 1e-5);
        let kind = match (wr, pr) {
            (true, false) => 0,
            (false, true) => 1,
            (true, true) => 2,
            (false, false) => 3,
        };
        tally[tie as usize ^ 1][kind] += 1;
        let err = match (w, p) {
            (Some(a), Some(b)) => (a.t - b.t).abs() as f64 * r.dir.as_dvec3().length(),
            _ => 0.0,
        };
        if err > worst.0 {
            worst = (err, i);
        }
        // Every ray the walk gets wrong, and the first `shown` of the others.
        if kind != 0 || printed < shown {
            printed += 1;
            println!(
                "ray {i} ({:?} -> {:?}, tie {tie}): walk {:?} pretess {:?} f64 {:?}",
                r.origin,
                r.dir,
                w.map(|h| (h.t, walk_cell(&mesh, &h))),
                p.map(|h| (h.t, microwalk::pretess::locate(h.prim_id, n))),
                exact.map(|h| (h.t, h.prim, h.cell)),
            );
            if kind != 0 {
                let b = |v: glam::Vec3| v.to_array().map(|x| format!("{:#010x}", x.to_bits()));
                println!("  bits {:?} {:?}", b(r.origin), b(r.dir));
            }
        }
    }
    println!("largest |t err| {:.3e} on ray {}", worst.0, worst.1);
    for (name, t) in ["origin on the surface", "elsewhere"].iter().zip(tally) {
        println!(
            "{name}: walk right {}, pretess right {}, both {}, neither {}",
            t[0], t[1], t[2], t[3]
        );
    }
    Ok(())
}
