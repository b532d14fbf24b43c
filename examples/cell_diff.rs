//! Lists rays where the walk and pretess report different microtriangles.
//! `cargo run --release --example cell_diff -- terrain 64 100000 205`

use std::sync::Arc;

use microwalk::compare::{pretess_scene, walk_cell, walk_scene};
use microwalk::embree::Device;
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(64);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let seed: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let spec = microwalk::scenes::builtin(name)?;
    let device = Device::new()?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement)?);
    let rays = microwalk::rays::random_rays(&mesh, count, seed);
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 16 << 30)?;
    for (i, r) in rays.iter().enumerate() {
        if let (Some(w), Some(p)) = (walk.intersect1(r), pre.intersect1(r)) {
            let wc = walk_cell(&w, n);
            let pc = microwalk::pretess::locate(p.prim_id, n);
            if wc != pc {
                println!(
                    "ray {i} (kind {}): walk t {} {:?} uv ({}, {}) | pretess t {} {:?} | dt {:.2e}",
                    i % 10,
                    w.t,
                    wc,
                    w.u,
                    w.v,
                    p.t,
                    pc,
                    (w.t - p.t).abs()
                );
            }
        }
    }
    Ok(())
}
