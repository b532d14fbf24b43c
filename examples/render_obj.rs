//! Renders an OBJ mesh displaced by a grayscale PNG height map (over the mesh's uv) to a PNG.
//!
//! ```sh
//! cargo run --release --example render_obj -- MESH.obj HEIGHT.png OUT.png \
//!     [--n N] [--amplitude A] [--size WxH]
//! ```
//!
//! The OBJ needs texture coordinates (`vt`); vertex normals (`vn`) are used where given, else
//! computed from the faces. Polygons are split into triangle fans. The camera looks at the
//! mesh's bounding box from the front, above and to the right; shading is Lambert with the
//! displaced surface's smooth normal and a shadow ray to the sun.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use microwalk::glam::{Vec2, Vec3};
use microwalk::{Device, DisplacedMesh, HeightMap, MeshData, Ray, Scene, Shader};

const USAGE: &str = "usage: render_obj MESH.obj HEIGHT.png OUT.png [--n N] [--amplitude A] \
                     [--size WxH]";

struct Args {
    obj: PathBuf,
    height_map: PathBuf,
    out: PathBuf,
    n: u32,
    amplitude: f32,
    size: (u32, u32),
}

fn parse_args() -> Result<Args, String> {
    let mut files = Vec::new();
    let (mut n, mut amplitude, mut size) = (64, 0.05, (320, 240));
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = || it.next().ok_or(format!("{arg} needs a value\n{USAGE}"));
        match arg.as_str() {
            "--n" => {
                let v = value()?;
                n = v.parse().map_err(|e| format!("--n {v:?}: {e}"))?;
            }
            "--amplitude" => {
                let v = value()?;
                amplitude = v.parse().map_err(|e| format!("--amplitude {v:?}: {e}"))?;
            }
            "--size" => {
                let v = value()?;
                let parsed = v
                    .split_once('x')
                    .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                    .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0 && w <= 8192 && h <= 8192);
                size = parsed.ok_or(format!("--size {v:?}: expected WxH, e.g. 320x240"))?;
            }
            "-h" | "--help" => return Err(USAGE.into()),
            flag if flag.starts_with("--") => {
                return Err(format!("unknown option {flag:?}\n{USAGE}"));
            }
            file => files.push(PathBuf::from(file)),
        }
    }
    let [obj, height_map, out]: [PathBuf; 3] = files
        .try_into()
        .map_err(|f: Vec<PathBuf>| format!("expected 3 files, got {}\n{USAGE}", f.len()))?;
    Ok(Args {
        obj,
        height_map,
        out,
        n,
        amplitude,
        size,
    })
}

/// Reads the triangles, texture coordinates and normals of an OBJ file: `v`, `vt`, `vn` and `f`
/// lines (other lines are skipped). Each distinct `v/vt/vn` corner becomes one vertex.
fn read_obj(path: &Path) -> Result<MeshData, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let fail = |line: usize, what: String| format!("{}:{}: {what}", path.display(), line + 1);
    let (mut v, mut vt, mut vn) = (Vec::new(), Vec::new(), Vec::new());
    let mut corners: HashMap<(usize, usize, Option<usize>), u32> = HashMap::new();
    let mut mesh = MeshData::default();
    let mut uvs = Vec::new();
    let mut given_normals = Vec::new();
    for (line, text) in text.lines().enumerate() {
        let mut words = text.split_whitespace();
        let numbers = |words: std::str::SplitWhitespace, count: usize| {
            let x: Vec<f32> = words
                .take(count)
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|e| fail(line, format!("{e} in {text:?}")))?;
            if x.len() < count {
                return Err(fail(line, format!("expected {count} numbers in {text:?}")));
            }
            Ok(x)
        };
        match words.next() {
            Some("v") => v.push(Vec3::from_slice(&numbers(words, 3)?)),
            Some("vt") => vt.push(Vec2::from_slice(&numbers(words, 2)?)),
            Some("vn") => vn.push(Vec3::from_slice(&numbers(words, 3)?)),
            Some("f") => {
                let mut face = Vec::new();
                for corner in words {
                    // OBJ indices are 1-based; negative ones count back from the end.
                    let index = |s: Option<&str>, len: usize, what: &str| -> Result<_, String> {
                        let s = s.filter(|s| !s.is_empty());
                        let Some(s) = s else { return Ok(None) };
                        let i: i64 = s.parse().map_err(|e| fail(line, format!("{what}: {e}")))?;
                        let i = if i < 0 { len as i64 + i } else { i - 1 };
                        if i < 0 || i >= len as i64 {
                            return Err(fail(line, format!("{what} index {s} out of range")));
                        }
                        Ok(Some(i as usize))
                    };
                    let mut parts = corner.split('/');
                    let p = index(parts.next(), v.len(), "vertex")?
                        .ok_or_else(|| fail(line, format!("corner {corner:?} has no vertex")))?;
                    let t =
                        index(parts.next(), vt.len(), "texture coordinate")?.ok_or_else(|| {
                            fail(line, "a face corner has no texture coordinate (vt)".into())
                        })?;
                    let n = index(parts.next(), vn.len(), "normal")?;
                    let next = mesh.positions.len() as u32;
                    let id = *corners.entry((p, t, n)).or_insert_with(|| {
                        mesh.positions.push(v[p]);
                        uvs.push(vt[t]);
                        given_normals.push(n.map(|n| vn[n]));
                        next
                    });
                    face.push(id);
                }
                if face.len() < 3 {
                    return Err(fail(line, format!("a face with {} corners", face.len())));
                }
                for k in 1..face.len() - 1 {
                    mesh.triangles.push([face[0], face[k], face[k + 1]]);
                }
            }
            _ => {}
        }
    }
    // Vertices without a given normal get the area-weighted normal of the faces around their
    // position, so that corners split by uv seams still share one normal.
    let mut by_position: HashMap<[u32; 3], Vec3> = HashMap::new();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
        let face = (b - a).cross(c - a);
        for p in [a, b, c] {
            *by_position
                .entry(p.to_array().map(f32::to_bits))
                .or_default() += face;
        }
    }
    mesh.normals = mesh
        .positions
        .iter()
        .zip(&given_normals)
        .map(|(p, n)| n.unwrap_or_else(|| by_position[&p.to_array().map(f32::to_bits)]))
        .collect();
    mesh.uvs = Some(uvs);
    Ok(mesh)
}

fn run(args: &Args) -> Result<(), String> {
    let data = read_obj(&args.obj)?;
    let (lo, hi) = data.positions.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(*p), hi.max(*p)),
    );
    let triangles = data.triangles.len();
    let height_map =
        HeightMap::open(&args.height_map, args.amplitude, 0.0).map_err(|e| e.to_string())?;
    let mesh = DisplacedMesh::builder(data, height_map)
        .resolution(args.n)
        .build()
        .map_err(|e| e.to_string())?;
    let mesh = Arc::new(mesh);
    let device = Device::new().map_err(|e| e.to_string())?;
    let mut scene = Scene::new(&device).map_err(|e| e.to_string())?;
    let geometry = microwalk::user_geometry(&device, mesh.clone()).map_err(|e| e.to_string())?;
    scene.attach(geometry).map_err(|e| e.to_string())?;
    scene.commit().map_err(|e| e.to_string())?;
    let shader = Shader::new(mesh);

    let (w, h) = args.size;
    let centre = (lo + hi) * 0.5;
    let radius = (hi - lo).length().max(1e-6) * 0.5;
    let up = Vec3::Y;
    let eye = centre + Vec3::new(0.8, 0.9, 1.6).normalize() * radius * 2.6;
    let forward = (centre - eye).normalize();
    let right = forward.cross(up).normalize();
    let true_up = right.cross(forward);
    let sun = Vec3::new(-0.4, 1.0, 0.6).normalize();
    let tan = (25f32).to_radians().tan();
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    let mut hits = 0;
    for y in 0..h {
        for x in 0..w {
            let sx = (2.0 * (x as f32 + 0.5) / w as f32 - 1.0) * tan * w as f32 / h as f32;
            let sy = (1.0 - 2.0 * (y as f32 + 0.5) / h as f32) * tan;
            let ray = Ray::new(eye, forward + sx * right + sy * true_up);
            let colour = match scene.intersect1(&ray) {
                None => [0.6, 0.68, 0.8],
                Some(hit) => {
                    hits += 1;
                    let s = shader
                        .shade(hit.prim_id, hit.u, hit.v)
                        .map_err(|e| e.to_string())?;
                    // Light the side the camera sees.
                    let flip = if s.geometric_normal.dot(ray.dir) > 0.0 {
                        -1.0
                    } else {
                        1.0
                    };
                    let (n, ng) = (s.normal * flip, s.geometric_normal * flip);
                    let lit = n.dot(sun).max(0.0);
                    let shadow = Ray::new(s.point + ng * 1e-4 * radius, sun);
                    let sunlight = if lit > 0.0 && !scene.occluded1(&shadow) {
                        lit
                    } else {
                        0.0
                    };
                    let e = 0.25 + 0.75 * sunlight;
                    [0.8 * e, 0.7 * e, 0.55 * e]
                }
            };
            rgb.extend(colour.map(|c: f32| (c.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0) as u8));
        }
    }
    image::save_buffer(&args.out, &rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| format!("{}: {e}", args.out.display()))?;
    println!(
        "{} triangles at N = {}: {hits} of {} pixels hit -> {}",
        triangles,
        args.n,
        w * h,
        args.out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("render_obj: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("render_obj: {e}");
            ExitCode::FAILURE
        }
    }
}
