//! How loose the patches' boxes (Embree's primitives: the box of each patch's shell) are
//! against the boxes of their displaced grid vertices, and the patches' height bounds against
//! the range of their vertices' heights, averaged over the patches of a built-in scene.
//! `cargo run --release --example box_slack -- terrain 64`
use microwalk::mesh::DisplacedMesh;
fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(64);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
    let (mut hr, mut zr, mut vr, mut cnt) = (0.0f64, 0.0f64, 0.0f64, 0);
    for id in 0..mesh.patch_count() {
        let p = mesh.patch(id);
        let b = mesh.patch_bounds(id);
        let (lo, hi) = mesh.patch_box(id);
        let (mut hmin, mut hmax) = (f32::INFINITY, f32::NEG_INFINITY);
        let (mut plo, mut phi) = (glam::Vec3::INFINITY, glam::Vec3::NEG_INFINITY);
        p.for_each_vertex(|_, g| {
            let v = mesh.surface_vertex(p.prim, &g);
            hmin = hmin.min(v.height);
            hmax = hmax.max(v.height);
            plo = plo.min(v.point);
            phi = phi.max(v.point);
        });
        let vol = |a: glam::Vec3, b: glam::Vec3| {
            ((b - a).x as f64).max(1e-9)
                * ((b - a).y as f64).max(1e-9)
                * ((b - a).z as f64).max(1e-9)
        };
        hr += ((b[1] - b[0]) / (hmax - hmin).max(1e-9)) as f64;
        zr += ((hi.z - lo.z) / (phi.z - plo.z).max(1e-9)) as f64;
        vr += vol(lo, hi) / vol(plo, phi);
        cnt += 1;
    }
    let c = cnt as f64;
    println!(
        "{name} N={n}: patches {cnt}; mean bound range / true range {:.2}; box z / points z {:.2}; box volume / points' box volume {:.2}",
        hr / c,
        zr / c,
        vr / c
    );
    Ok(())
}
