//! Lists rays where the walk and pretess report different microtriangles.
//! `cargo run --release --example cell_diff -- terrain 64 100000 205`

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{pretess_scene, walk_cell, walk_scene};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(64);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let seed: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut spec =
        microwalk::lab::scenes::builtin(name.strip_prefix("obj:").map_or(name, |_| "triangle"))?;
    if let Some(path) = name.strip_prefix("obj:") {
        spec.mesh = microwalk::lab::scenes::load_obj(std::path::Path::new(path))?;
        spec.displacement = microwalk::displacement::Builtin::Fbm(microwalk::displacement::Fbm {
            amplitude: std::env::var("AMP")
                .ok()
                .and_then(|a| a.parse().ok())
                .unwrap_or(0.05),
            frequency: 3.0,
            octaves: 5,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 1,
        });
    }
    let device = Device::new()?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement)?);
    let rays = microwalk::lab::rays::random_rays(&mesh, count, seed);
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 16 << 30)?;
    use rayon::prelude::*;
    let lines: Vec<String> = rays
        .par_iter()
        .enumerate()
        .filter_map(|(i, r)| {
            let (wh, ph) = (walk.intersect1(r), pre.intersect1(r));
            if wh.is_some() != ph.is_some() {
                return Some(format!(
                    "ray {i} (kind {}): walk {wh:?} pretess {ph:?}",
                    i % 10
                ));
            }
            let (w, p) = (wh?, ph?);
            let wc = walk_cell(&mesh, &w);
            let pc = microwalk::pretess::locate(p.prim_id, n);
            (wc != pc && (w.t - p.t).abs() > 1e-5).then(|| {
                format!(
                    "ray {i} (kind {}): walk t {} {:?} uv ({}, {}) | pretess t {} {:?} | dt {:.2e}",
                    i % 10,
                    w.t,
                    wc,
                    w.u,
                    w.v,
                    p.t,
                    pc,
                    (w.t - p.t).abs()
                )
            })
        })
        .collect();
    for l in lines {
        println!("{l}");
    }
    Ok(())
}
