//! Builds a displaced mesh, traces one ray through it and prints the hit and its shading data.
//!
//! ```sh
//! cargo run --release --example trace_one_ray -- [--n N] [--origin X,Y,Z] [--dir X,Y,Z]
//! ```
//!
//! The mesh is an octahedron with radial vertex normals (a coarse sphere) displaced by fractal
//! noise; the default ray comes from +z towards the centre.

use std::process::ExitCode;
use std::sync::Arc;

use microwalk::glam::Vec3;
use microwalk::{Device, DisplacedMesh, Fbm, MeshData, Ray, Scene, Shader};

struct Args {
    n: u32,
    origin: Vec3,
    dir: Vec3,
}

const USAGE: &str = "usage: trace_one_ray [--n N] [--origin X,Y,Z] [--dir X,Y,Z]";

fn parse_vec3(flag: &str, s: &str) -> Result<Vec3, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{flag} {s:?}: {e}"))?;
    match v[..] {
        [x, y, z] => Ok(Vec3::new(x, y, z)),
        _ => Err(format!("{flag} {s:?}: expected three numbers like 0,0,5")),
    }
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        n: 64,
        origin: Vec3::new(0.1, 0.2, 5.0),
        dir: -Vec3::Z,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value\n{USAGE}"));
        match flag.as_str() {
            "--n" => {
                let v = value()?;
                args.n = v.parse().map_err(|e| format!("--n {v:?}: {e}"))?;
            }
            "--origin" => args.origin = parse_vec3("--origin", &value()?)?,
            "--dir" => args.dir = parse_vec3("--dir", &value()?)?,
            "-h" | "--help" => return Err(USAGE.into()),
            other => return Err(format!("unknown argument {other:?}\n{USAGE}")),
        }
    }
    Ok(args)
}

/// An octahedron with its radial vertex normals.
fn octahedron() -> MeshData {
    let positions = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    MeshData {
        normals: positions.clone(),
        positions,
        uvs: None,
        triangles: vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ],
    }
}

fn run(args: &Args) -> microwalk::Result<()> {
    let noise = Fbm {
        amplitude: 0.05,
        frequency: 3.0,
        octaves: 4,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 7,
    };
    let mesh = DisplacedMesh::builder(octahedron(), noise)
        .resolution(args.n)
        .build()?;
    let mesh = Arc::new(mesh);
    let device = Device::new()?;
    let mut scene = Scene::new(&device)?;
    let id = scene.attach(microwalk::user_geometry(&device, mesh.clone())?)?;
    scene.commit()?;
    println!(
        "mesh: {} base triangles at N = {} ({} microtriangles)",
        mesh.triangle_count(),
        mesh.n(),
        mesh.triangle_count() as u64 * (mesh.n() as u64).pow(2)
    );
    let ray = Ray::new(args.origin, args.dir);
    println!("ray: origin {} direction {}", ray.origin, ray.dir);
    let Some(hit) = scene.intersect1(&ray) else {
        println!("miss");
        return Ok(());
    };
    debug_assert_eq!(hit.geom_id, id);
    println!(
        "hit: t {} base triangle {} (u, v) = ({}, {})",
        hit.t, hit.prim_id, hit.u, hit.v
    );
    let s = Shader::new(mesh).shade(hit.prim_id, hit.u, hit.v)?;
    println!("point: {}", s.point);
    println!("shading normal: {}", s.normal);
    println!("microtriangle normal: {}", s.geometric_normal);
    println!("base normal: {}", s.base_normal);
    println!("uv: {}", s.uv);
    println!("tangents ({:?}): {} {}", s.tangents, s.dpdu, s.dpdv);
    println!(
        "cell: (i, j, k) = ({}, {}, {}) {}",
        s.cell.i,
        s.cell.j,
        s.cell.k,
        if s.cell.upper { "upper" } else { "lower" }
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("trace_one_ray: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trace_one_ray: {e}");
            ExitCode::FAILURE
        }
    }
}
