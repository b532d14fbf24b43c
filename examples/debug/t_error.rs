//! Finds the rays where the walk's and pretess's t differ most, and compares both with the
//! same microtriangle intersected in double precision.
//! `cargo run --release --example t_error -- sphere 16 200000`

use std::sync::Arc;

use microwalk::embree::Device;
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("sphere", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(16);
    let count: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let device = Device::new()?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement)?);
    let rays = microwalk::lab::rays::random_rays(&mesh, count, 1);
    let walk = walk_scene(&device, &mesh)?;
    let pre = pretess_scene(&device, &mesh, 16 << 30)?;
    let mut worst: Vec<(f64, usize)> = Vec::new();
    for (i, r) in rays.iter().enumerate() {
        if let (Some(w), Some(p)) = (walk.intersect1(r), pre.intersect1(r)) {
            let e = (w.t as f64 - p.t as f64).abs() * r.dir.as_dvec3().length();
            worst.push((e, i));
        }
    }
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    for &(e, i) in worst.iter().take(8) {
        let r = &rays[i];
        let w = walk.intersect1(r).unwrap();
        let p = pre.intersect1(r).unwrap();
        let (prim, cell) = microwalk::pretess::locate(p.prim_id, n);
        let pts = cell
            .vertices()
            .map(|g| mesh.surface_vertex(prim, &g).point.as_dvec3());
        let (o, d) = (r.origin.as_dvec3(), r.dir.as_dvec3());
        let ng = (pts[1] - pts[0]).cross(pts[2] - pts[0]);
        let t64 = (pts[0] - o).dot(ng) / d.dot(ng);
        let cos = d.normalize().dot(ng.normalize()).abs();
        println!(
            "err {e:.2e}: walk t {} pretess t {} f64 t {t64:.9} |cos| {cos:.2e} |d| {:.3} i {i}",
            w.t,
            p.t,
            d.length()
        );
    }
    Ok(())
}
