//! Walks one ray of `random_rays` through every patch of one base triangle and compares with
//! brute force over the patch's cells. `cargo run --release --example debug_ray -- obj:cube.obj 32 100000 1 24741 9`

use microwalk::displacement::{Builtin, Fbm};
use microwalk::mesh::DisplacedMesh;
use microwalk::walk::{Query, WalkRay, WalkStats, walk};

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let path = a[1]
        .strip_prefix("obj:")
        .or(a[1].strip_prefix("scene:"))
        .unwrap();
    let n: u32 = a[2].parse().unwrap();
    let count: usize = a[3].parse().unwrap();
    let seed: u64 = a[4].parse().unwrap();
    let index: usize = a[5].parse().unwrap();
    let prim: u32 = a[6].parse().unwrap();
    let mesh = if let Ok(spec) = microwalk::lab::scenes::builtin(path) {
        DisplacedMesh::new(spec.mesh, n, spec.displacement)?
    } else {
        let data = microwalk::lab::scenes::load_obj(std::path::Path::new(path))?;
        let amplitude = std::env::var("AMP")
            .ok()
            .and_then(|a| a.parse().ok())
            .unwrap_or(0.05);
        let fbm = Fbm {
            amplitude,
            frequency: 3.0,
            octaves: 5,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 1,
        };
        DisplacedMesh::new(data, n, Builtin::Fbm(fbm))?
    };
    // BITS=ox,oy,oz,dx,dy,dz (hex f32 bits) gives the ray directly.
    let ray = match std::env::var("BITS") {
        Ok(b) => {
            let v: Vec<f32> = b
                .split(',')
                .map(|x| f32::from_bits(u32::from_str_radix(x, 16).unwrap()))
                .collect();
            microwalk::embree::Ray::new(
                glam::Vec3::new(v[0], v[1], v[2]),
                glam::Vec3::new(v[3], v[4], v[5]),
            )
        }
        Err(_) => microwalk::lab::rays::random_rays(&mesh, count, seed)[index],
    };
    println!("ray {ray:?}");
    if std::env::var("ALL").is_ok() {
        let best = (0..mesh.triangle_count() as u32)
            .filter_map(|prim| microwalk::lab::stress::brute_force(&mesh, prim, &ray))
            .min_by(|a, b| a.t.total_cmp(&b.t));
        println!("brute over all microtriangles: {best:?}");
    }
    let wr = WalkRay::new(ray.origin, ray.dir).unwrap();
    let p2 = mesh.patches_per_side().pow(2);
    for id in prim * p2..(prim + 1) * p2 {
        let mut st = WalkStats::default();
        let h = walk(&mesh, id, &wr, ray.tnear, ray.tfar, Query::Nearest, &mut st);
        let patch = mesh.patch(id);
        let brute = microwalk::lab::stress::patch_brute_force(&mesh, id, &ray);
        if h.is_some() || brute.is_some() {
            let shell = mesh.patch_shell(id);
            let cr = shell.crossings(&wr.line);
            println!(
                "patch {id} {:?}: walk {:?} brute {:?} stats {:?}\n   crossings {:?}",
                patch.corners,
                h.map(|h| (h.t, h.cell)),
                brute,
                st,
                cr.as_slice()
            );
        }
    }
    Ok(())
}
