//! Lists the failing rays of a stress case (as `tests/stress.rs` seeds it) and, for each, what
//! every patch of the reference's base triangle does with it: shell crossings, the walk's hit
//! and a brute-force search of the patch's cells.
//! `[N=16] [LEVEL=3] cargo run --release --example stress_fail -- base-vertices-edges 1000 42 [max]`

use glam::Vec3;
use microwalk::embree::Device;
use microwalk::lab::stress::{self, Bench};
use microwalk::walk::{Query, WalkRay, WalkStats, walk};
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
            let spec = microwalk::lab::scenes::builtin("triangle")?;
            let m = microwalk::mesh::DisplacedMesh::new(spec.mesh, sn, spec.displacement)?;
            let s = stress::normal_rays(&m, &mut rng, rays - rays / 2, false);
            (m, s)
        }
        "grazing-sphere" | "grazing-terrain" => {
            let spec = if name == "grazing-terrain" {
                microwalk::lab::scenes::terrain(32)
            } else {
                microwalk::lab::scenes::sphere(3)
            };
            let m = microwalk::mesh::DisplacedMesh::new(spec.mesh, sn, spec.displacement)?;
            let s = stress::grazing_rays(&m, &mut rng, rays, 0.01);
            (m, s)
        }
        "tilted-normals" => {
            // As stress::tilted_normals draws them; the first configuration with a failure.
            use rand::Rng;
            let mut found = None;
            for k in 0..stress::TILTED_CONFIGS {
                let c = stress::tilted_config(&mut rng, k, rays);
                let build = || {
                    let quad = stress::quad(&c.normals);
                    microwalk::mesh::DisplacedMesh::new(quad, c.n, c.displacement.clone())
                };
                if let Ok(mesh) = build() {
                    let seed: u64 = rng.random();
                    let shots: Vec<stress::Shot> =
                        microwalk::lab::rays::random_rays(&mesh, c.rays, seed)
                            .into_iter()
                            .map(|ray| stress::Shot {
                                ray,
                                must_hit: false,
                            })
                            .collect();
                    let b = Bench::new(&device, mesh, true)?;
                    if found.is_none() && !b.failures(&shots).is_empty() {
                        println!("config {k}: normals {:?} N {}", c.normals, c.n);
                        found = Some((build()?, shots));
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
                let h = walk(mesh, id, &wr, ray.tnear, ray.tfar, Query::Nearest, &mut st);
                let patch = mesh.patch(id);
                let brute = stress::patch_brute_force(mesh, id, &ray);
                let cr = mesh.patch_shell(id).crossings(&wr.line);
                if brute.is_some() {
                    let info = mesh.info(prim);
                    println!(
                        "   rounding {:e} slack {:e} route {:?}",
                        info.rounding, info.slack, info.route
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
                if h.is_some() || brute.is_some() || !cr.as_slice().is_empty() {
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
