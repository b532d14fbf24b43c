//! The `microwalk` command line.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use glam::Vec3;
use microwalk::displacement::{Builtin, Constant, Fbm, HeightMap, Sine};
use microwalk::embree::{Device, Geometry, GeometryKind, Ray, Scene};
use microwalk::mesh::DisplacedMesh;
use microwalk::scenes::{self, SceneSpec};

#[derive(Parser)]
#[command(
    version,
    about = "Direct ray tracing of displacement-mapped triangles on Embree 4"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the linked Embree's version, check its ABI, and trace one plain triangle.
    Info,
    /// Shoot seeded random rays at a scene with the walk and with pretess; report agreement.
    Compare(CompareArgs),
    /// Numerical stress suite: leaks, mismatches against pretess, bad input (issue 5).
    Stress(StressArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum Procedural {
    Fbm,
    Sine,
    Const,
}

/// Which scene: a built-in one, or an OBJ file with a displacement.
#[derive(Args)]
struct SceneArgs {
    /// Built-in scene: triangle, terrain or sphere.
    #[arg(long, default_value = "terrain")]
    scene: String,
    /// Load this OBJ mesh instead of the built-in scene's (normals computed when missing).
    #[arg(long)]
    obj: Option<PathBuf>,
    /// With --obj: a procedural displacement.
    #[arg(long, value_enum)]
    procedural: Option<Procedural>,
    /// With --obj: a grayscale height map image, sampled by the mesh's uv.
    #[arg(long)]
    height: Option<PathBuf>,
    /// Displacement amplitude (mesh units), for --obj.
    #[arg(long, default_value_t = 0.05)]
    amp: f32,
}

impl SceneArgs {
    fn load(&self) -> Result<SceneSpec> {
        let mut spec = scenes::builtin(&self.scene)?;
        if let Some(path) = &self.obj {
            spec.name = path.display().to_string();
            spec.mesh = scenes::load_obj(path)?;
            spec.displacement = match (&self.height, self.procedural) {
                (Some(img), _) => Builtin::HeightMap(HeightMap::open(img, self.amp, 0.0)?),
                (None, Some(Procedural::Sine)) => Builtin::Sine(Sine {
                    amplitude: self.amp,
                    frequency: 8.0,
                    axis: Vec3::new(1.0, 0.3, 0.2).normalize(),
                }),
                (None, Some(Procedural::Const)) => Builtin::Constant(Constant(self.amp)),
                (None, _) => Builtin::Fbm(Fbm {
                    amplitude: self.amp,
                    frequency: 3.0,
                    octaves: 5,
                    lacunarity: 2.0,
                    gain: 0.5,
                    seed: 1,
                }),
            };
        } else if self.height.is_some() || self.procedural.is_some() {
            anyhow::bail!("--height and --procedural go with --obj");
        }
        Ok(spec)
    }
}

#[derive(Args)]
struct CompareArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Grid resolution N.
    #[arg(long, default_value_t = 16)]
    n: u32,
    /// Number of rays.
    #[arg(long, default_value_t = 100_000)]
    rays: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the JSON result here ("-" for standard output).
    #[arg(long)]
    json: Option<String>,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Info => info(),
        Command::Compare(args) => compare(args),
        Command::Stress(args) => stress(args),
    }
}

fn write_json(target: &Option<String>, value: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    match target.as_deref() {
        None => {}
        Some("-") => println!("{text}"),
        Some(path) => {
            std::fs::write(path, text + "\n").with_context(|| format!("writing {path}"))?
        }
    }
    Ok(())
}

fn compare(args: CompareArgs) -> Result<()> {
    let spec = args.scene.load()?;
    let device = Device::new()?;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, args.n, spec.displacement)?);
    let start = std::time::Instant::now();
    let a = microwalk::compare::compare(&device, mesh, args.rays, args.seed)?;
    let mut value = serde_json::to_value(&a)?;
    value["scene"] = spec.name.clone().into();
    value["n"] = args.n.into();
    value["seed"] = args.seed.into();
    if args.json.as_deref() != Some("-") {
        let mut err = std::io::stderr();
        writeln!(
            err,
            "{}: N = {}, {} rays in {:.1} s: both hit {}, both miss {}, hit mismatch {}, \
             same microtriangle {} ({} different at a distinct t), max |t err| {:.3e} \
             ({:.3e} non-grazing; vs f64: walk {:.3e}, pretess {:.3e}; diagonal {:.3})",
            spec.name,
            args.n,
            a.rays,
            start.elapsed().as_secs_f64(),
            a.both_hit,
            a.both_miss,
            a.hit_mismatch,
            a.same_microtriangle,
            a.different_microtriangle_far,
            a.max_abs_t_err,
            a.max_abs_t_err_non_grazing,
            a.max_walk_t_err_vs_f64,
            a.max_pretess_t_err_vs_f64,
            a.scene_diagonal
        )?;
    }
    write_json(&args.json, &value)
}

#[derive(Args)]
struct StressArgs {
    /// Rays per case (a few cases use a stated fraction).
    #[arg(long, default_value_t = 100_000)]
    rays: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run only the cases whose names contain this (repeatable).
    #[arg(long)]
    case: Vec<String>,
    /// Write the JSON report here ("-" for standard output, and no table).
    #[arg(long)]
    json: Option<String>,
}

fn stress(args: StressArgs) -> Result<()> {
    let config = microwalk::stress::Config {
        rays: args.rays,
        seed: args.seed,
        only: args.case,
    };
    let report = microwalk::stress::run(&config)?;
    if args.json.as_deref() != Some("-") {
        print!("{}", microwalk::stress::table(&report));
    }
    write_json(&args.json, &serde_json::to_value(&report)?)?;
    anyhow::ensure!(
        report.total_leaks == 0 && report.total_mismatches == 0 && report.total_errors == 0,
        "{} leaks, {} mismatches, {} errors",
        report.total_leaks,
        report.total_mismatches,
        report.total_errors
    );
    Ok(())
}

fn info() -> Result<()> {
    let device = Device::new()?;
    println!(
        "Embree version {} ({})",
        device.version(),
        microwalk::embree_origin()
    );
    let c = microwalk::ffi::abi::c_layout();
    let rust = microwalk::ffi::abi::rust_layout();
    let agree = c.iter().all(|e| rust.contains(e)) && c.len() == rust.len();
    println!(
        "ABI: {} layout figures checked, Rust and C {}",
        c.len(),
        if agree { "agree" } else { "DISAGREE" }
    );
    let mut scene = Scene::new(&device)?;
    let mut g = Geometry::new(&device, GeometryKind::Triangle)?;
    g.set_vertices(&[Vec3::ZERO, Vec3::X, Vec3::Y])?;
    g.set_triangles(&[[0, 1, 2]])?;
    scene.attach(g)?;
    scene.commit()?;
    let hit = scene.intersect1(&Ray::new(Vec3::new(0.25, 0.25, 1.0), -Vec3::Z));
    println!("one triangle, one ray: {hit:?}");
    println!("Embree memory: {} bytes", device.memory().current());
    anyhow::ensure!(agree, "the Rust bindings disagree with the C headers");
    Ok(())
}
