//! Lists the failing rays of a stress case (as `tests/stress.rs` seeds it) and, for each, what
//! every patch of the reference's base triangle does with it: shell crossings, the walk's hit
//! and a brute-force search of the patch's cells.
//! `[N=16] [LEVEL=3] cargo run --release --example stress_fail -- base-vertices-edges 1000 42 [max]`

use glam::Vec3;
use microwalk::embree::Device;
use microwalk::grid::Cell;
use microwalk::microtriangle::WatertightRay;
use microwalk::stress::{self, Bench};
use microwalk::walk::{WalkRay, WalkStats, walk};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

fn main() -> microwalk::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let name = a[1].as_str();
    let rays: usize = a[2].parse().unwrap();
    let seed: u64 = a[3].parse().unwrap();
    let max: usize = a.get(4).map_or(5, |x| x.parse().unwrap());
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    // N=... and LEVEL=... change the sphere's resolution and icosphere level.
    let env = |k: &str, d: u32| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (sn, level) = (env("N", 16), env("LEVEL", 3));
    let device = Device::new()?;
    let (mesh, shots) = match name {
        "base-vertices-edges" | "micro-vertices-edges" => {
            let m = stress::sphere_mesh(level, 1.0, Vec3::ZERO, sn)?;
            let s = stress::aimed_rays(&m, &mut rng, rays, name == "base-vertices-edges");
            (m, s)
        }
        "along-normal" => {
            let m = stress::sphere_mesh(level, 1.0, Vec3::ZERO, sn)?;
            let s = stress::normal_rays(&m, &mut rng, rays / 2, true);
            (m, s)
        }
        "along-normal-triangle" => {
            let m = stress::sphere_mesh(level, 1.0, Vec3::ZERO, sn)?;
            let _ = stress::normal_rays(&m, &mut rng, rays / 2, true);
            let spec = microwalk::scenes::builtin("triangle")?;
            let m = microwalk::mesh::DisplacedMesh::new(spec.mesh, sn, spec.displacement)?;
            let s = stress::normal_rays(&m, &mut rng, rays - rays / 2, false);
            (m, s)
        }
        "grazing-sphere" | "grazing-terrain" => {
            let spec = if name == "grazing-terrain" {
                microwalk::scenes::terrain(32)
            } else {
                microwalk::scenes::sphere(3)
            };
            let m = microwalk::mesh::DisplacedMesh::new(spec.mesh, sn, spec.displacement)?;
            let s = stress::grazing_rays(&m, &mut rng, rays, 0.01);
            (m, s)
        }
        "tilted-normals" => {
            // As stress::tilted_normals draws them; the first configuration with a failure.
            use microwalk::displacement::{Builtin, Sine};
            use rand::Rng;
            let configs = 24usize;
            let mut found = None;
            for k in 0..configs {
                let max_tilt = 80f32.to_radians();
                let normals = [0; 4].map(|_| {
                    let tilt = rng.random_range(0.0..max_tilt);
                    let az = rng.random_range(0.0..std::f32::consts::TAU);
                    Vec3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos())
                });
                let amplitude = 0.003 * (2.0f32 / 0.003).powf(rng.random());
                let d = Builtin::Sine(Sine {
                    amplitude,
                    frequency: rng.random_range(0.3..3.0),
                    axis: microwalk::rays::random_unit(&mut rng),
                });
                let n = [4, 8, 16][k % 3];
                if let Ok(mesh) =
                    microwalk::mesh::DisplacedMesh::new(stress::quad(&normals), n, d.clone())
                {
                    let count = rays / configs + (k < rays % configs) as usize;
                    let seed: u64 = rng.random();
                    let shots: Vec<stress::Shot> = microwalk::rays::random_rays(&mesh, count, seed)
                        .into_iter()
                        .map(|ray| stress::Shot {
                            ray,
                            must_hit: false,
                        })
                        .collect();
                    let b = Bench::new(&device, mesh, true)?;
                    if found.is_none() && !b.failures(&shots).is_empty() {
                        println!("config {k}: normals {normals:?} amplitude {amplitude} N {n}");
                        found = Some((
                            microwalk::mesh::DisplacedMesh::new(stress::quad(&normals), n, d)?,
                            shots,
                        ));
                    }
                }
            }
            found.expect("no failure")
        }
        _ => panic!("case?"),
    };
    let b = Bench::new(&device, mesh, true)?;
    let fails = b.failures(&shots);
    println!("{} failures of {}", fails.len(), shots.len());
    let mesh = &b.mesh;
    let n = mesh.n();
    for (shot, w, r) in fails.iter().take(max) {
        let ray = shot.ray;
        let bits = |v: Vec3| {
            v.to_array()
                .map(|x| format!("{:08x}", x.to_bits()))
                .join(",")
        };
        println!(
            "\nBITS={},{}\n walk {:?}\n ref {:?}",
            bits(ray.origin),
            bits(ray.dir),
            w.map(|h| (h.t, h.prim_id, mesh.locate(h.prim_id, h.u, h.v).cell)),
            r
        );
        let mut bf = None::<stress::RefHit>;
        for prim in 0..mesh.triangle_count() as u32 {
            if let Some(h) = stress::brute_force(mesh, prim, &ray)
                && bf.is_none_or(|b| h.t < b.t)
            {
                bf = Some(h);
            }
        }
        println!(" brute f64 {bf:?}");
        let Some(Some(refh)) = r else { continue };
        let wr = WalkRay::new(ray.origin, ray.dir).unwrap();
        let wt = WatertightRay::new(ray.origin, ray.dir);
        let p2 = mesh.patches_per_side().pow(2);
        let mut prims = vec![refh.prim];
        if let Some(b) = bf
            && b.prim != refh.prim
        {
            prims.push(b.prim);
        }
        for prim in prims {
            println!(" prim {prim}");
            for id in prim * p2..(prim + 1) * p2 {
                let mut st = WalkStats::default();
                let h = walk(mesh, id, &wr, ray.tnear, ray.tfar, false, &mut st);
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
                let cr = mesh.patch_shell(id).crossings(&wr.line);
                if brute.is_some() {
                    let info = mesh.info(prim);
                    println!(
                        "   rounding {:e} slack {:e} reach {:e}",
                        info.rounding, info.slack, info.reach
                    );
                    for g in patch.corners {
                        let (b, nn) = mesh.grid_line(prim, &g);
                        let sv = mesh.surface_vertex(prim, &g);
                        let (b, nn) = (b.as_dvec3(), nn.as_dvec3());
                        let o = wr.line.o;
                        let d = wr.line.d;
                        let c = d.cross(nn);
                        let dist = (o - b).dot(c).abs() / c.length();
                        let q = sv.point.as_dvec3() - b;
                        let off = (q - nn * q.dot(nn) / nn.length_squared()).length();
                        println!(
                            "   corner {g:?}: ray-line distance {dist:e}, point off its line {off:e}"
                        );
                    }
                }
                if h.is_some() || brute.is_some() || cr.len > 0 {
                    println!(
                        "  patch {id} m {:?} corners {:?}: walk {:?} brute {:?} stats {:?}",
                        patch.m,
                        patch.corners,
                        h.map(|h| (h.t, h.cell)),
                        brute,
                        st
                    );
                    for c in cr.as_slice() {
                        println!("     {c:?}");
                    }
                }
            }
        }
    }
    Ok(())
}
