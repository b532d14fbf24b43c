//! The distribution over a scene's base triangles of how far the walls between cells twist
//! (the bound on how far a microtriangle reaches out of its cell's column, as
//! `DisplacedMesh::triangle_info` computes it) against the rounding of displaced points, and
//! against a cell. `cargo run --release --example twist -- terrain 64`
use microwalk::mesh::DisplacedMesh;

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let spec = microwalk::lab::scenes::builtin(&a[1])?;
    let n: u32 = a[2].parse().unwrap();
    let mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement)?;
    let mut ratios = Vec::new();
    let mut cells = Vec::new();
    let mut patch_ratios = Vec::new();
    for prim in 0..mesh.triangle_count() as u32 {
        let c = [0, 1, 2].map(|l| mesh.corner(prim, l));
        let p = c.map(|c| c.0.as_dvec3());
        let nv = c.map(|c| c.1.as_dvec3());
        let info = mesh.info(prim);
        let mut twist = 0.0f64;
        for (i, j) in [(0, 1), (1, 2), (2, 0)] {
            let e = p[j] - p[i];
            let dn = nv[j] - nv[i];
            for nn in &nv {
                twist = twist.max(dn.dot(e.cross(*nn).normalize_or_zero()).abs());
            }
        }
        let deviation = (info.shell[1] - info.shell[0]) as f64 * twist / (4.0 * n as f64);
        let shortest = (p[1] - p[0])
            .length()
            .min((p[2] - p[1]).length())
            .min((p[0] - p[2]).length());
        ratios.push(deviation / info.rounding as f64);
        // The same with the height range of the largest patch (every cell lies in one patch).
        let p2 = mesh.patches_per_side().pow(2);
        let widest = (prim * p2..(prim + 1) * p2)
            .map(|id| {
                let b = mesh.patch_bounds(id);
                (b[1] - b[0]) as f64
            })
            .fold(0.0, f64::max);
        let range = (info.shell[1] - info.shell[0]) as f64;
        patch_ratios.push(deviation * (widest / range) / info.rounding as f64);
        cells.push(deviation / (shortest / n as f64));
    }
    println!("patches per side {}", mesh.patches_per_side());
    for (name, v) in [
        ("twist / rounding", &mut ratios),
        ("twist / cell", &mut cells),
        ("twist over the widest patch / rounding", &mut patch_ratios),
    ] {
        v.sort_by(f64::total_cmp);
        let q = |f: f64| v[((v.len() - 1) as f64 * f) as usize];
        println!(
            "{name}: min {:.3e} 10% {:.3e} median {:.3e} 90% {:.3e} 99% {:.3e} max {:.3e}",
            q(0.0),
            q(0.1),
            q(0.5),
            q(0.9),
            q(0.99),
            q(1.0)
        );
    }
    let s = mesh.stats();
    println!("{s:?}");
    Ok(())
}
