//! The bounds queries a height-map scene makes of its map: how many the build makes and the
//! walk's trace makes per ray (warm: the second of two passes over the scene camera's rays, an
//! image `width` pixels wide at 4:3), how large their uv footprints are in texels, and the time
//! per query of the trace's queries replayed on the map alone (`REPEATS` times, default 200).
//! `cargo run --release --example bounds_queries -- terrain-map 64 80`

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use microwalk::displacement::{BasePoint, BaseTriangle, Builtin, Displacement};
use microwalk::embree::Device;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::DisplacedMesh;

/// Forwards to the scene's displacement, recording each bounds query's footprint.
struct Recording {
    inner: Builtin,
    texels: (f32, f32),
    on: AtomicBool,
    sizes: Mutex<Vec<(u32, u32)>>,
    triangles: Mutex<Vec<BaseTriangle>>,
}

impl Displacement for Recording {
    fn height(&self, at: &BasePoint) -> f32 {
        self.inner.height(at)
    }
    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        if self.on.load(Ordering::Relaxed) {
            let [a, b, c] = t.uvs;
            let (lo, hi) = (a.min(b).min(c), a.max(b).max(c));
            let w = ((hi.x - lo.x) * self.texels.0).ceil() as u32 + 1;
            let h = ((hi.y - lo.y) * self.texels.1).ceil() as u32 + 1;
            self.sizes.lock().unwrap().push((w, h));
            self.triangles.lock().unwrap().push(*t);
        }
        self.inner.bounds(t)
    }
    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        self.inner.heights(at, out)
    }
}

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let name = args.get(1).map_or("terrain-map", |s| s.as_str());
    let n: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(64);
    let width: u32 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(80);
    let spec = microwalk::lab::scenes::builtin(name)?;
    let Builtin::HeightMap(map) = &spec.displacement else {
        panic!("{name} is not displaced by a height map");
    };
    let (w, h) = map.dimensions();
    let recording = Recording {
        inner: spec.displacement.clone(),
        texels: (w as f32, h as f32),
        on: AtomicBool::new(true),
        sizes: Mutex::new(Vec::new()),
        triangles: Mutex::new(Vec::new()),
    };
    let device = Device::with_config("threads=1")?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, n, recording)?);
    let rays = microwalk::lab::metrics::camera_rays(&spec.camera, width, width * 3 / 4);
    let scene = walk_scene(&device, &mesh)?;
    let built = std::mem::take(&mut *mesh.displacement().sizes.lock().unwrap());
    mesh.displacement().triangles.lock().unwrap().clear();
    println!("{} bounds queries building", built.len());
    histogram(&built);
    for pass in 0..2 {
        mesh.displacement().on.store(pass == 1, Ordering::Relaxed);
        let hits = rays
            .iter()
            .filter(|r| scene.intersect1(r).is_some())
            .count();
        println!("pass {pass}: {hits} hits of {}", rays.len());
    }
    let sizes = mesh.displacement().sizes.lock().unwrap().clone();
    println!(
        "{} bounds queries, {:.2} per ray",
        sizes.len(),
        sizes.len() as f64 / rays.len() as f64
    );
    histogram(&sizes);
    // Replay the queries on the height map alone, timed.
    let triangles = mesh.displacement().triangles.lock().unwrap().clone();
    let repeats: usize = std::env::var("REPEATS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let start = std::time::Instant::now();
    let mut sum = 0.0f32;
    for _ in 0..repeats {
        for t in &triangles {
            let [a, b] = map.bounds(std::hint::black_box(t));
            sum += a + b;
        }
    }
    let ns = start.elapsed().as_nanos() as f64 / (repeats * triangles.len()) as f64;
    println!("replayed: {ns:.1} ns per query (checksum {sum})");
    Ok(())
}

/// Prints how many footprints have their longer side in each power-of-two range.
fn histogram(sizes: &[(u32, u32)]) {
    let mut hist = std::collections::BTreeMap::new();
    for (a, b) in sizes {
        *hist.entry(a.max(b).next_power_of_two()).or_insert(0usize) += 1;
    }
    for (side, count) in hist {
        println!("  longer side <= {side:5} texels: {count}");
    }
}
