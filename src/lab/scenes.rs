//! Built-in scenes: base meshes with normals, a displacement and a camera.

use std::f32::consts::PI;
use std::path::{Path, PathBuf};

use glam::{Vec2, Vec3};

use crate::displacement::{Builtin, Fbm, HeightMap, Sine};
use crate::error::{Error, Result};
use crate::mesh::MeshData;

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Where the camera is.
    pub eye: Vec3,
    /// The point it looks at.
    pub target: Vec3,
    /// Its up direction.
    pub up: Vec3,
    /// Vertical field of view in degrees.
    pub fov_deg: f32,
}

impl Camera {
    /// The primary ray direction (unnormalised) through pixel `(x, y)` of a `w x h` image,
    /// `y` down.
    pub fn dir(&self, x: f32, y: f32, w: u32, h: u32) -> Vec3 {
        let f = (self.target - self.eye).normalize();
        let r = f.cross(self.up).normalize();
        let u = r.cross(f);
        let tan = (self.fov_deg.to_radians() * 0.5).tan();
        let aspect = w as f32 / h as f32;
        let sx = (2.0 * (x + 0.5) / w as f32 - 1.0) * tan * aspect;
        let sy = (1.0 - 2.0 * (y + 0.5) / h as f32) * tan;
        f + sx * r + sy * u
    }
}

/// A scene: what to displace, how, and from where to look.
#[derive(Clone)]
pub struct SceneSpec {
    /// The scene's name.
    pub name: String,
    /// The base mesh.
    pub mesh: MeshData,
    /// The displacement.
    pub displacement: Builtin,
    /// The camera.
    pub camera: Camera,
}

/// The names [`builtin`] knows.
pub const NAMES: [&str; 6] = [
    "triangle",
    "terrain",
    "terrain-map",
    "terrain-big",
    "sphere",
    "vase",
];

/// A built-in scene by name: `triangle` (one triangle with tilted normals and a sine ripple),
/// `terrain` (2,048 triangles over gentle hills with fbm noise), `terrain-map` (the same hills
/// displaced by a 16-bit height-map image, [`terrain_map`]), `terrain-big` (a production-size
/// base mesh: 524,288 flat triangles displaced by a 16-bit height map, [`terrain_big`]),
/// `sphere` (a closed icosphere of
/// 1,280 triangles with fbm noise), `vase` (the showcase: a vase of revolution, 12,288 triangles,
/// with fluted ridges and rings from a height map, standing on a floor).
pub fn builtin(name: &str) -> Result<SceneSpec> {
    match name {
        "triangle" => Ok(triangle()),
        "terrain" => Ok(terrain(32)),
        "terrain-map" => terrain_map(),
        "terrain-big" => terrain_big(),
        "sphere" => Ok(sphere(3)),
        "vase" => Ok(vase(128, 48)),
        _ => Err(Error::InvalidArgument(format!(
            "unknown scene {name:?} (built-in scenes: {})",
            NAMES.join(", ")
        ))),
    }
}

fn triangle() -> SceneSpec {
    let positions = vec![
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.2, 0.9, 0.0),
    ];
    // Vertex normals tilted 10 to 17 degrees from the face normal, in different directions.
    let normals = vec![
        Vec3::new(-0.2, -0.15, 1.0).normalize(),
        Vec3::new(0.3, -0.1, 1.0).normalize(),
        Vec3::new(0.0, 0.25, 1.0).normalize(),
    ];
    let uvs = Some(vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(1.0, 0.0),
        Vec2::new(0.2, 0.9),
    ]);
    SceneSpec {
        name: "triangle".into(),
        mesh: MeshData {
            positions,
            normals,
            uvs,
            triangles: vec![[0, 1, 2]],
        },
        displacement: Builtin::Sine(Sine {
            amplitude: 0.04,
            frequency: 6.0,
            axis: Vec3::new(1.0, 0.4, 0.0).normalize(),
        }),
        camera: Camera {
            eye: Vec3::new(0.45, -1.1, 0.9),
            target: Vec3::new(0.42, 0.35, 0.0),
            up: Vec3::Z,
            fov_deg: 45.0,
        },
    }
}

/// Hills `z = f(x, y)` over `[-1, 1]²`, `cells` quads a side, with analytic normals.
pub fn terrain(cells: u32) -> SceneSpec {
    let f = |x: f32, y: f32| 0.12 * (1.3 * x).sin() * (1.1 * y + 0.4).cos();
    let grad = |x: f32, y: f32| {
        Vec2::new(
            0.12 * 1.3 * (1.3 * x).cos() * (1.1 * y + 0.4).cos(),
            -0.12 * 1.1 * (1.3 * x).sin() * (1.1 * y + 0.4).sin(),
        )
    };
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..=cells {
        for i in 0..=cells {
            let (u, v) = (i as f32 / cells as f32, j as f32 / cells as f32);
            let (x, y) = (2.0 * u - 1.0, 2.0 * v - 1.0);
            positions.push(Vec3::new(x, y, f(x, y)));
            let g = grad(x, y);
            normals.push(Vec3::new(-g.x, -g.y, 1.0).normalize());
            uvs.push(Vec2::new(u, v));
        }
    }
    let row = cells + 1;
    let mut triangles = Vec::new();
    for j in 0..cells {
        for i in 0..cells {
            let a = j * row + i;
            triangles.push([a, a + 1, a + row + 1]);
            triangles.push([a, a + row + 1, a + row]);
        }
    }
    SceneSpec {
        name: "terrain".into(),
        mesh: MeshData {
            positions,
            normals,
            uvs: Some(uvs),
            triangles,
        },
        displacement: Builtin::Fbm(Fbm::TERRAIN),
        camera: Camera {
            eye: Vec3::new(-1.6, -1.9, 0.75),
            target: Vec3::new(0.1, 0.1, -0.05),
            up: Vec3::Z,
            fov_deg: 40.0,
        },
    }
}

/// Texels a side of the `terrain-map` scene's height map.
pub const TERRAIN_MAP_SIZE: u32 = 2048;

/// The folder generated lab data goes to: `MICROWALK_DATA_DIR` if set, else `generated/` in
/// this package's folder (ignored by git).
pub fn data_dir() -> PathBuf {
    std::env::var_os("MICROWALK_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("generated"))
}

/// The `terrain` hills displaced by a 16-bit grayscale height map of 2048 x 2048 texels over
/// the terrain's uv, read from [`data_dir`] as a user's image would be ([`HeightMap::open`],
/// sampled bilinearly), heights in [-0.08, 0.08] (the fbm terrain's range). The image is made
/// on first use ([`terrain_height_map`]) and then read from the file.
pub fn terrain_map() -> Result<SceneSpec> {
    let path = generated_height_map("terrain-map", TERRAIN_MAP_SIZE)?;
    let map = HeightMap::open(&path, 0.16, -0.08)?;
    let mut spec = terrain(32);
    spec.name = "terrain-map".into();
    spec.displacement = Builtin::HeightMap(map);
    Ok(spec)
}

/// The path in [`data_dir`] of the `size x size` [`terrain_height_map`] named `name`, written
/// there first if it is not there yet.
fn generated_height_map(name: &str, size: u32) -> Result<PathBuf> {
    let path = data_dir().join(format!("{name}-{size}x{size}.png"));
    if !path.exists() {
        write_terrain_height_map(&path, size)?;
    }
    Ok(path)
}

/// Quads a side of the `terrain-big` scene.
pub const TERRAIN_BIG_QUADS: u32 = 512;

/// Texels a side of the `terrain-big` scene's height map.
pub const TERRAIN_BIG_MAP_SIZE: u32 = 1024;

/// A base mesh of production size, as a user would bring one: the unit square in `z = 0`,
/// [`TERRAIN_BIG_QUADS`] quads a side (524,288 triangles) with uv `(x, y)` and one normal
/// (`+z`), displaced by a 16-bit grayscale height map of [`TERRAIN_BIG_MAP_SIZE`] texels a side
/// ([`terrain_height_map`], made on first use in [`data_dir`] and then read from the file)
/// with heights in `[0, 0.01]`; the camera frames the mesh ([`frame`]).
pub fn terrain_big() -> Result<SceneSpec> {
    let path = generated_height_map("terrain-big", TERRAIN_BIG_MAP_SIZE)?;
    let map = HeightMap::open(&path, 0.01, 0.0)?;
    let mesh = flat_grid(TERRAIN_BIG_QUADS);
    Ok(SceneSpec {
        name: "terrain-big".into(),
        camera: frame(&mesh),
        mesh,
        displacement: Builtin::HeightMap(map),
    })
}

/// The unit square in `z = 0`, `quads` quads a side of two triangles each, uv `(x, y)`, every
/// normal `+z`.
pub fn flat_grid(quads: u32) -> MeshData {
    let row = quads + 1;
    let at = |k: u32| Vec2::new((k % row) as f32, (k / row) as f32) / quads as f32;
    let uvs: Vec<Vec2> = (0..row * row).map(at).collect();
    let positions = uvs.iter().map(|t| t.extend(0.0)).collect();
    let normals = vec![Vec3::Z; uvs.len()];
    let triangles = (0..quads * quads)
        .flat_map(|q| {
            let a = (q / quads) * row + q % quads;
            [[a, a + 1, a + row + 1], [a, a + row + 1, a + row]]
        })
        .collect();
    MeshData {
        positions,
        normals,
        uvs: Some(uvs),
        triangles,
    }
}

/// Aspect ratio (width over height) of the images a [`frame`]d camera fills.
pub const FRAME_ASPECT: f32 = 4.0 / 3.0;

/// A camera that fills a [`FRAME_ASPECT`] image with the mesh's bounding box, seen from above
/// and in front at 35 degrees: up is the box's thinnest axis when it is under half of the
/// others (a terrain or a floor, looked down on), else `+y` (the OBJ convention). Every
/// corner of the box is in the view, centred, touching the image's edges on one axis.
pub fn frame(mesh: &MeshData) -> Camera {
    let (lo, hi) = mesh
        .positions
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), &p| {
            (l.min(p), h.max(p))
        });
    let (centre, extent) = ((lo + hi) * 0.5, hi - lo);
    let e = extent.to_array();
    let thin = (0..3).min_by(|&a, &b| e[a].total_cmp(&e[b])).unwrap_or(2);
    let others = (0..3)
        .filter(|&k| k != thin)
        .map(|k| e[k])
        .fold(f32::MAX, f32::min);
    let up_axis = if e[thin] < 0.5 * others { thin } else { 1 };
    let up = Vec3::from_array(std::array::from_fn(|k| (k == up_axis) as u8 as f32));
    // Front: along the next axis after up, turned 30 degrees about up, lifted 35 degrees.
    let (a, b) = (
        Vec3::from_array(std::array::from_fn(|k| {
            (k == (up_axis + 2) % 3) as u8 as f32
        })),
        Vec3::from_array(std::array::from_fn(|k| {
            (k == (up_axis + 1) % 3) as u8 as f32
        })),
    );
    let (turn, lift) = (30f32.to_radians(), 35f32.to_radians());
    let ground = -(a * turn.cos() + b * turn.sin());
    let forward = (ground * lift.cos() - up * lift.sin()).normalize();
    let fov_deg = 40.0f32;
    let right = forward.cross(up).normalize();
    let true_up = right.cross(forward);
    let tan_v = (0.5 * fov_deg.to_radians()).tan();
    let tan_h = tan_v * FRAME_ASPECT;
    let corners: [Vec3; 8] = std::array::from_fn(|k| {
        Vec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        )
    });
    // The camera looks along `forward` from `target - d forward`: the least `d` that puts
    // every corner in view (|x| <= z tan_h, |y| <= z tan_v in the camera's frame), then the
    // target moved across the view to centre the corners' image, a few times over.
    let fit = |target: Vec3| {
        corners.iter().fold(0.0f32, |d, &c| {
            let c = c - target;
            let z = c.dot(forward);
            d.max(c.dot(right).abs() / tan_h - z)
                .max(c.dot(true_up).abs() / tan_v - z)
        })
    };
    let mut target = centre;
    let mut d = fit(target);
    for _ in 0..4 {
        let eye = target - d * forward;
        let (mut x, mut y) = ([f32::MAX, f32::MIN], [f32::MAX, f32::MIN]);
        for &c in &corners {
            let c = c - eye;
            let z = c.dot(forward).max(f32::MIN_POSITIVE);
            let (px, py) = (c.dot(right) / z, c.dot(true_up) / z);
            (x[0], x[1], y[0], y[1]) = (x[0].min(px), x[1].max(px), y[0].min(py), y[1].max(py));
        }
        target += d * (0.5 * (x[0] + x[1]) * right + 0.5 * (y[0] + y[1]) * true_up);
        d = fit(target);
    }
    let d = d.max(1e-3 * extent.length().max(f32::MIN_POSITIVE));
    Camera {
        eye: target - d * forward,
        target,
        up,
        fov_deg,
    }
}

/// The texels (rows top first) of a `size x size` height map of hills: eight octaves of
/// Perlin noise (four cycles across to 512), ridged in the upper octaves, scaled to fill
/// [0, 65535]. Deterministic: the same texels on every machine.
pub fn terrain_height_map(size: u32) -> Vec<u16> {
    use rayon::prelude::*;
    let heights: Vec<f32> = (0..size * size)
        .into_par_iter()
        .map(|k| {
            let (x, y) = (
                (k % size) as f32 / size as f32,
                (k / size) as f32 / size as f32,
            );
            let (mut sum, mut amp, mut freq) = (0.0f32, 1.0f32, 4.0f32);
            for octave in 0..8u32 {
                let p = Vec3::new(x * freq, y * freq, 0.37 * octave as f32);
                let v = crate::displacement::perlin(p, 11 + octave);
                sum += amp * if octave >= 3 { 0.5 - v.abs() } else { v };
                amp *= 0.5;
                freq *= 2.0;
            }
            sum
        })
        .collect();
    let (lo, hi) = heights
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    let span = (hi - lo).max(f32::MIN_POSITIVE);
    heights
        .iter()
        .map(|&v| ((v - lo) / span * 65535.0).round() as u16)
        .collect()
}

/// Writes [`terrain_height_map`] as a 16-bit grayscale PNG at `path` (through a temporary file
/// renamed into place, so a reader never sees half a file).
fn write_terrain_height_map(path: &Path, size: u32) -> Result<()> {
    let fail = |reason: String| Error::HeightMap {
        path: path.to_path_buf(),
        reason,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| fail(format!("cannot create folder: {e}")))?;
    }
    let image = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        size,
        size,
        terrain_height_map(size),
    )
    .ok_or_else(|| fail("texel count does not match the size".into()))?;
    let tmp = path.with_extension(format!("png.tmp-{}", std::process::id()));
    image
        .save_with_format(&tmp, image::ImageFormat::Png)
        .map_err(|e| fail(format!("cannot write image: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| fail(format!("cannot rename into place: {e}")))
}

/// A unit icosphere subdivided `levels` times (20·4^levels triangles), normals radial.
pub fn sphere(levels: u32) -> SceneSpec {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut positions: Vec<Vec3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vec3::from_array(*p).normalize())
    .collect();
    let mut triangles: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::with_capacity(triangles.len() * 4);
        let mut midpoint = |a: u32, b: u32, positions: &mut Vec<Vec3>| {
            *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                positions.push(((positions[a as usize] + positions[b as usize]) * 0.5).normalize());
                positions.len() as u32 - 1
            })
        };
        for [a, b, c] in triangles {
            let ab = midpoint(a, b, &mut positions);
            let bc = midpoint(b, c, &mut positions);
            let ca = midpoint(c, a, &mut positions);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        triangles = next;
    }
    let normals = positions.clone();
    let uvs = positions
        .iter()
        .map(|p| Vec2::new(0.5 + p.z.atan2(p.x) / (2.0 * PI), 0.5 + p.y.asin() / PI))
        .collect();
    SceneSpec {
        name: "sphere".into(),
        mesh: MeshData {
            positions,
            normals,
            uvs: Some(uvs),
            triangles,
        },
        displacement: Builtin::Fbm(Fbm {
            amplitude: 0.06,
            frequency: 2.5,
            octaves: 4,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 3,
        }),
        camera: Camera {
            eye: Vec3::new(0.0, -3.2, 1.2),
            target: Vec3::ZERO,
            up: Vec3::Z,
            fov_deg: 40.0,
        },
    }
}

/// The vase's radius at height `z` in `[0, VASE_HEIGHT]`: a foot, a belly, a neck and a lip.
fn vase_radius(z: f32) -> f32 {
    let g = |c: f32, w: f32| (-((z - c) / w).powi(2)).exp();
    0.16 + 0.26 * g(0.55, 0.38) + 0.05 * g(1.48, 0.1) + 0.04 * g(0.03, 0.08)
}

/// The vase's height.
const VASE_HEIGHT: f32 = 1.55;

/// The showcase: a vase of revolution, `around` segments around and `rings` up (2 triangles
/// each), on a floor of two triangles. Normals are the analytic normals of the surface of
/// revolution. The displacement is a 16-bit height map over the vase's uv (`u` the angle,
/// `v` the height): 24 flutes between a plain foot and neck, three raised rings on the
/// shoulder, and a flat floor (the floor's uv all sample the map's flat bottom row). Column 0
/// and the last column of the map are equal, so the seam at `u = 0 = 1` matches.
pub fn vase(around: u32, rings: u32) -> SceneSpec {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    let dz = 1e-3;
    for j in 0..=rings {
        let v = j as f32 / rings as f32;
        let z = v * VASE_HEIGHT;
        let r = vase_radius(z);
        let dr = (vase_radius(z + dz) - vase_radius(z - dz)) / (2.0 * dz);
        for i in 0..=around {
            let u = i as f32 / around as f32;
            let a = u * 2.0 * PI;
            let (c, s) = (a.cos(), a.sin());
            positions.push(Vec3::new(r * c, r * s, z));
            normals.push(Vec3::new(c, s, -dr).normalize());
            uvs.push(Vec2::new(u, v));
        }
    }
    let row = around + 1;
    let mut triangles = Vec::new();
    for j in 0..rings {
        for i in 0..around {
            let a = j * row + i;
            triangles.push([a, a + 1, a + row + 1]);
            triangles.push([a, a + row + 1, a + row]);
        }
    }
    // The floor, a little below the foot so the foot's shell does not cross it.
    let base = positions.len() as u32;
    let f = 1.6;
    for (x, y) in [(-f, -f), (f, -f), (f, f), (-f, f)] {
        positions.push(Vec3::new(x, y, -0.002));
        normals.push(Vec3::Z);
        uvs.push(Vec2::new(0.5, 0.0));
    }
    triangles.push([base, base + 1, base + 2]);
    triangles.push([base, base + 2, base + 3]);

    let (w, h) = (769u32, 385u32);
    let smooth = |x: f32| x.clamp(0.0, 1.0).powi(2) * (3.0 - 2.0 * x.clamp(0.0, 1.0));
    let mut texels = Vec::with_capacity((w * h) as usize);
    // Rows top first (v = 1 at the top row).
    for row in 0..h {
        let v = 1.0 - row as f32 / (h - 1) as f32;
        for col in 0..w {
            let u = col as f32 / (w - 1) as f32;
            // Flutes: smooth rounded ridges, fading in above the foot and out below the neck.
            let flute = (0.5 - 0.5 * (2.0 * PI * 24.0 * u).cos()).powf(0.7);
            let band = smooth((v - 0.06) / 0.1) * smooth((0.62 - v) / 0.08);
            // Rings on the shoulder.
            let ring = |c: f32| (-((v - c) / 0.012).powi(2)).exp();
            let rings = ring(0.70) + ring(0.745) + ring(0.79);
            let height = (0.8 * flute * band + rings).min(1.0);
            let height = if v <= 0.01 { 0.0 } else { height };
            texels.push((height * 65535.0).round() as u16);
        }
    }
    let map = HeightMap::from_luma16(w, h, texels, 0.025, 0.0)
        .expect("the vase's height map is well formed");
    SceneSpec {
        name: "vase".into(),
        mesh: MeshData {
            positions,
            normals,
            uvs: Some(uvs),
            triangles,
        },
        displacement: Builtin::HeightMap(map),
        camera: Camera {
            eye: Vec3::new(0.35, -2.9, 1.45),
            target: Vec3::new(0.0, 0.0, 0.74),
            up: Vec3::Z,
            fov_deg: 40.0,
        },
    }
}

/// Loads an OBJ mesh (all its models, merged), computing area-weighted vertex normals when the
/// file has none.
pub fn load_obj(path: &Path) -> Result<MeshData> {
    let err = |reason: String| Error::MeshFile {
        path: path.to_path_buf(),
        reason,
    };
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj(path, &options).map_err(|e| err(e.to_string()))?;
    let mut data = MeshData::default();
    let mut have_normals = true;
    let mut uvs = Vec::new();
    for m in &models {
        let mesh = &m.mesh;
        let base = data.positions.len() as u32;
        let count = mesh.positions.len() / 3;
        data.positions.extend(
            mesh.positions
                .chunks_exact(3)
                .map(|p| Vec3::new(p[0], p[1], p[2])),
        );
        if mesh.normals.len() == mesh.positions.len() {
            data.normals.extend(
                mesh.normals
                    .chunks_exact(3)
                    .map(|n| Vec3::new(n[0], n[1], n[2])),
            );
        } else {
            have_normals = false;
        }
        if mesh.texcoords.len() / 2 == count {
            uvs.extend(
                mesh.texcoords
                    .chunks_exact(2)
                    .map(|t| Vec2::new(t[0], t[1])),
            );
        } else {
            uvs.extend(std::iter::repeat_n(Vec2::ZERO, count));
        }
        data.triangles.extend(
            mesh.indices
                .chunks_exact(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }
    if data.triangles.is_empty() {
        return Err(err("no triangles".into()));
    }
    if !have_normals {
        data.normals = vertex_normals(&data.positions, &data.triangles);
    }
    data.uvs = Some(uvs);
    Ok(data)
}

/// Area-weighted vertex normals (indices are not checked here: `DisplacedMesh::new` does).
pub fn vertex_normals(positions: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut n = vec![Vec3::ZERO; positions.len()];
    for t in triangles {
        let at = |l: usize| positions.get(t[l] as usize).copied();
        let (Some(a), Some(b), Some(c)) = (at(0), at(1), at(2)) else {
            continue;
        };
        let face = (b - a).cross(c - a);
        for &i in t {
            n[i as usize] += face;
        }
    }
    n
}
