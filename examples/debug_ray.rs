//! Walks one ray of `random_rays` through every patch of one base triangle and compares with
//! brute force over the patch's cells. `cargo run --release --example debug_ray -- obj:/tmp/cube.obj 32 100000 1 24741 9`

use microwalk::displacement::{Builtin, Fbm};
use microwalk::grid::Cell;
use microwalk::mesh::DisplacedMesh;
use microwalk::microtriangle::WatertightRay;
use microwalk::walk::{WalkRay, WalkStats, walk};

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let path = a[1].strip_prefix("obj:").unwrap();
    let n: u32 = a[2].parse().unwrap();
    let count: usize = a[3].parse().unwrap();
    let seed: u64 = a[4].parse().unwrap();
    let index: usize = a[5].parse().unwrap();
    let prim: u32 = a[6].parse().unwrap();
    let data = microwalk::scenes::load_obj(std::path::Path::new(path))?;
    let fbm = Fbm {
        amplitude: std::env::var("AMP")
            .ok()
            .and_then(|a| a.parse().ok())
            .unwrap_or(0.05),
        frequency: 3.0,
        octaves: 5,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 1,
    };
    let mesh = DisplacedMesh::new(data, n, Builtin::Fbm(fbm))?;
    let ray = microwalk::rays::random_rays(&mesh, count, seed)[index];
    println!("ray {ray:?}");
    let wr = WalkRay::new(ray.origin, ray.dir).unwrap();
    let p2 = mesh.patches_per_side().pow(2);
    let wt = WatertightRay::new(ray.origin, ray.dir);
    for id in prim * p2..(prim + 1) * p2 {
        let mut st = WalkStats::default();
        let h = walk(&mesh, id, &wr, ray.tnear, ray.tfar, false, &mut st);
        let patch = mesh.patch(id);
        let mut brute: Option<(f32, Cell)> = None;
        for idx in 0..n * n {
            let c = Cell::from_index(idx, n);
            if !c.vertices().iter().all(|g| patch.contains(g)) {
                continue;
            }
            let p = c.vertices().map(|g| mesh.surface_vertex(prim, &g).point);
            if let Some(x) = wt.intersect(p[0], p[1], p[2], ray.tnear, ray.tfar)
                && brute.is_none_or(|b| x.t < b.0)
            {
                brute = Some((x.t, c));
            }
        }
        if h.is_some() || brute.is_some() {
            let shell = mesh.patch_shell(id);
            let cr = shell.crossings(&wr.line);
            println!(
                "patch {id} {:?}: walk {:?} brute {:?} stats {:?}\n   crossings {:?}",
                patch.cell,
                h.map(|h| (h.t, h.cell)),
                brute,
                st,
                cr.as_slice()
            );
        }
    }
    Ok(())
}
