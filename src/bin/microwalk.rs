//! The `microwalk` command line.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Args, Parser, Subcommand, ValueEnum};
use glam::Vec3;
use microwalk::displacement::{Builtin, Constant, Fbm, HeightMap, Sine};
use microwalk::embree::{Device, Geometry, GeometryKind, Ray, Scene};
use microwalk::lab::bench::Method;
use microwalk::lab::progress::{Progress, Step};
use microwalk::lab::scenes::{self, SceneSpec};
use microwalk::mesh::DisplacedMesh;

/// Counts the Rust heap, so that `bench` reports our bytes beside Embree's.
#[global_allocator]
static ALLOC: microwalk::lab::heap::CountingAlloc = microwalk::lab::heap::CountingAlloc;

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
    /// Time, memory and error of walk, pretess, grid and subdiv on the scene camera's rays (or
    /// their diffuse bounces), against Embree's displaced subdivision at a high rate (the
    /// oracle).
    ///
    /// How long it takes (measured on 2 cores shared with other work): a full run (every
    /// method on terrain, 256x192 rays, an 8 GiB budget) about 1.5 minutes, peaking at 6 GB of
    /// memory; `--quick --size 256x192 --methods walk,pretess,grid --min-n 64 --max-n 64` about
    /// 5 seconds.
    ///
    /// Progress goes to standard error: a bar on a terminal, else a line per finished row.
    Bench(BenchArgs),
    /// Render a shaded image of a scene (diffuse plus shadow rays) with one method.
    ///
    /// Progress goes to standard error: a bar of the image's rows on a terminal, else a line
    /// per finished pass.
    Render(RenderArgs),
    /// Numerical stress suite: leaks, mismatches against the exact reference and errors over
    /// named cases (hard rays, extreme scales and resolutions, bad rays and meshes); fails if
    /// any case has one.
    ///
    /// Progress goes to standard error: a bar on a terminal, else a line per finished case.
    Stress(StressArgs),
}

/// `8GiB`, `512MiB`, `100KiB`, `4096` (bytes).
fn parse_bytes(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let (num, mul) = [
        ("GiB", 1u64 << 30),
        ("MiB", 1 << 20),
        ("KiB", 1 << 10),
        ("B", 1),
    ]
    .iter()
    .find_map(|(suffix, m)| t.strip_suffix(suffix).map(|n| (n, *m)))
    .unwrap_or((t, 1));
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a size like 8GiB, 512MiB or 4096"))?;
    Ok((v * mul as f64) as u64)
}

/// `640x480`.
/// `WxH+X+Y`: a rectangle of `W x H` pixels whose top left corner is `(X, Y)`.
fn parse_crop(s: &str) -> std::result::Result<[u32; 4], String> {
    let (size, at) = s
        .split_once('+')
        .ok_or_else(|| format!("{s:?} is not a crop like 300x300+600+420"))?;
    let (w, h) = parse_size(size)?;
    let (x, y) = at
        .split_once('+')
        .ok_or_else(|| format!("{s:?} is not a crop like 300x300+600+420"))?;
    let x: u32 = x.trim().parse().map_err(|_| format!("bad x in {s:?}"))?;
    let y: u32 = y.trim().parse().map_err(|_| format!("bad y in {s:?}"))?;
    Ok([x, y, w, h])
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{s:?} is not a size like 640x480"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in {s:?}"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in {s:?}"))?;
    if w == 0 || h == 0 {
        return Err(format!("{s:?}: width and height must be positive"));
    }
    Ok((w, h))
}

#[derive(Args)]
struct BenchArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Write the report as JSON here ("-" for standard output).
    #[arg(long)]
    json: Option<String>,
    /// Draw trace time against error (log-log) into this PNG, and memory against error into
    /// the same name with "-memory" before the extension.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Repeat each row's traces back to back, not in turns with the other rows of its N (the
    /// default: the rows then meet the machine's changes of speed alike, and none finds its
    /// previous trace's data still in the processor's caches).
    #[arg(long)]
    back_to_back: bool,
    /// A short run: 80x60 rays, a 2 GiB budget, subdiv up to L = 64, 10 s a row.
    #[arg(long)]
    quick: bool,
    /// The rows to run, comma-separated (default: all): walk in a scene with Embree's default
    /// flags (an 8-wide BVH), walk-compact with its compact flag (4-wide), walk-flat the walk
    /// without patches, pretess Embree's triangles with its default flags, pretess-robust with
    /// its robust flag, grid Embree's grid primitive. The reference subdiv rates are built
    /// either way.
    #[arg(long, value_delimiter = ',', value_parser = method_parser())]
    methods: Option<Vec<Method>>,
    /// primary: the camera's rays; diffuse: one cosine-distributed bounce from each camera hit
    /// of the walk at the row's N (the same rays for every method at that N).
    #[arg(long, default_value = "primary")]
    rays: String,
    /// Seed of the diffuse bounces.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds one row's trace may take; a row out of time stops early and says so (default
    /// 30; quick 10).
    #[arg(long)]
    row_seconds: Option<f64>,
    /// Rays: one per pixel of a WxH image of the scene camera (default 256x192; quick 80x60).
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// Memory one build may take, estimated before building (default 8GiB; quick 2GiB).
    #[arg(long, value_parser = parse_bytes)]
    budget: Option<u64>,
    /// The reference subdiv rate (default: the finest of the subdiv rates within the budget).
    #[arg(long)]
    oracle_rate: Option<u32>,
    /// Largest walk, pretess and grid N (powers of two from --min-n).
    #[arg(long, default_value_t = 1024)]
    max_n: u32,
    /// Smallest walk, pretess and grid N.
    #[arg(long, default_value_t = 4)]
    min_n: u32,
    /// Largest subdiv rate L (powers of two from 4; Embree's limit is 4096; default 1024,
    /// quick 64).
    #[arg(long)]
    max_l: Option<u32>,
}

/// A method's name, checked against [`Method::ALL`] (which `--help` lists).
fn method_parser() -> impl TypedValueParser<Value = Method> {
    PossibleValuesParser::new(Method::ALL.map(Method::name)).try_map(|s| s.parse::<Method>())
}

#[derive(Args)]
struct RenderArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// The method tracing the image (as `bench --methods` names them).
    #[arg(long, value_parser = method_parser(), default_value = "walk")]
    method: Method,
    /// Grid resolution N (walk, walk-compact, walk-flat, pretess, pretess-robust, grid) or
    /// tessellation rate L (subdiv).
    #[arg(long, default_value_t = 64)]
    n: u32,
    /// Image size, WxH pixels.
    #[arg(long, value_parser = parse_size, default_value = "640x480")]
    size: (u32, u32),
    /// The PNG to write.
    #[arg(long, default_value = "render.png")]
    out: PathBuf,
    /// Also write a false-colour image of the depth difference to the oracle (to the --out
    /// name with "-diff" before the extension).
    #[arg(long)]
    diff: bool,
    /// The oracle's rate for --diff (default: the finest power of two up to 1024 within the
    /// budget).
    #[arg(long)]
    oracle_rate: Option<u32>,
    /// Memory a build may take, estimated before building.
    #[arg(long, value_parser = parse_bytes, default_value = "4GiB")]
    budget: u64,
    /// Light the walk's hits with the displaced surface's smooth normal, or with each
    /// microtriangle's own (faceted) normal. Other methods always use the geometric normal.
    #[arg(long, value_enum, default_value = "smooth")]
    shading: ShadingArg,
    /// Write only this part of the image, `WxH+X+Y` (e.g. 300x300+600+420).
    #[arg(long, value_parser = parse_crop)]
    crop: Option<[u32; 4]>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ShadingArg {
    Smooth,
    Geometric,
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
    /// Built-in scene (terrain-map: a 16-bit height map, made on first use; terrain-big:
    /// 524,288 triangles and a 16-bit height map).
    #[arg(long, default_value = "terrain", value_parser = PossibleValuesParser::new(scenes::NAMES))]
    scene: String,
    /// Load this OBJ mesh instead of the built-in scene's (normals computed when missing),
    /// seen by a camera that frames it.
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
    /// The walk's patches per side P (dividing N; default: the automatic choice, patches of at
    /// most 8 cells a side where about a million primitives hold them, else up to 8 or N / 8 a
    /// side that fit: P = 8 at N = 64 for meshes up to 16,384 triangles, fewer for larger ones).
    #[arg(long)]
    patches: Option<u32>,
    /// The walk's height-cache limit (default 256MiB; 0: no cache).
    #[arg(long, value_parser = parse_bytes)]
    cache: Option<u64>,
}

impl SceneArgs {
    /// How the walk makes its mesh.
    fn walk(&self) -> microwalk::lab::bench::WalkSetup {
        microwalk::lab::bench::WalkSetup {
            patches: self.patches,
            cache_bytes: self.cache.map(|b| usize::try_from(b).unwrap_or(usize::MAX)),
        }
    }

    fn load(&self) -> Result<SceneSpec> {
        let mut spec = scenes::builtin(&self.scene)?;
        if let Some(path) = &self.obj {
            spec.name = path.display().to_string();
            spec.mesh = scenes::load_obj(path)?;
            spec.camera = scenes::frame(&spec.mesh);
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
    /// Seed of the random rays.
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
        Command::Bench(args) => bench(args),
        Command::Render(args) => render(args),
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
    let mesh = args
        .scene
        .walk()
        .apply(DisplacedMesh::builder(spec.mesh, spec.displacement).resolution(args.n));
    let mesh = Arc::new(mesh.build()?);
    let triangles = mesh.triangle_count();
    let start = std::time::Instant::now();
    let show = Progress::new("compare");
    let a = microwalk::lab::compare::compare_with_progress(
        &device,
        mesh,
        args.rays,
        args.seed,
        &mut |step| show.step(step),
    )?;
    show.clear();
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
             ({:.3e} non-grazing; vs f64: walk {:.3e}, pretess {:.3e}; diagonal {:.3}); {} of {} \
             triangles by the general route; disagreements judged by the f64 brute force: {} \
             ({} not judged), walk wrong {}, pretess wrong {}",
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
            a.scene_diagonal,
            a.general_triangles,
            triangles,
            a.judged,
            a.unjudged,
            a.walk_wrong,
            a.pretess_wrong
        )?;
    }
    write_json(&args.json, &value)
}

fn bench(args: BenchArgs) -> Result<()> {
    use microwalk::lab::bench::{self, BenchConfig, RayKind};
    let spec = args.scene.load()?;
    let mut config = if args.quick {
        BenchConfig::quick()
    } else {
        BenchConfig::full()
    };
    if let Some((w, h)) = args.size {
        (config.width, config.height) = (w, h);
    }
    if let Some(b) = args.budget {
        config.budget = b;
    }
    if let Some(m) = &args.methods {
        let mut methods = m.clone();
        methods.sort_unstable();
        methods.dedup();
        config.methods = methods;
    }
    config.rays = args.rays.parse::<RayKind>()?;
    config.seed = args.seed;
    if let Some(t) = args.row_seconds {
        anyhow::ensure!(t > 0.0, "--row-seconds must be positive");
        config.row_seconds = t;
    }
    anyhow::ensure!(args.min_n >= 1, "--min-n must be positive");
    config.walk_ns = bench::doublings(args.min_n, args.max_n);
    config.pretess_ns = bench::doublings(args.min_n, args.max_n);
    if let Some(l) = args.max_l {
        config.subdiv_rates = bench::doublings(4, l.min(4096));
    }
    config.oracle_rate = args.oracle_rate;
    config.walk = args.scene.walk();
    config.back_to_back = args.back_to_back;
    let device = Device::new()?;
    let show = Progress::new("bench");
    let start = std::time::Instant::now();
    let report = bench::run(&device, &spec, &config, &mut |event| show.event(event))?;
    show.clear();
    let seconds = start.elapsed().as_secs_f64();
    if args.json.as_deref() != Some("-") {
        print!("{}", bench::table(&report));
        println!("total {seconds:.1} s");
    }
    for s in report
        .skipped
        .iter()
        .filter(|_| args.json.as_deref() == Some("-"))
    {
        eprintln!(
            "microwalk bench: skipped {} at {}: {}",
            s.method.name(),
            s.n,
            s.reason
        );
    }
    if let Some(path) = &args.plot {
        microwalk::lab::plot::time_vs_error(&report, path, 900, 640)?;
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        let ext = path
            .extension()
            .map_or("png".into(), |e| e.to_string_lossy());
        let memory = path.with_file_name(format!("{stem}-memory.{ext}"));
        microwalk::lab::plot::memory_vs_error(&report, &memory, 900, 640)?;
        eprintln!(
            "plots written to {} and {}",
            path.display(),
            memory.display()
        );
    }
    let mut value = serde_json::to_value(&report)?;
    value["seconds"] = seconds.into();
    write_json(&args.json, &value)
}

fn render(args: RenderArgs) -> Result<()> {
    use microwalk::lab::{bench, render};
    let spec = args.scene.load()?;
    let device = Device::new()?;
    let method = args.method;
    let show = Progress::new("render");
    let built = bench::build_with(
        &device,
        &spec,
        method,
        args.n,
        args.budget,
        args.scene.walk(),
    )?;
    show.finished(&format!(
        "{} built in {:.1} ms",
        method.name(),
        built.build_ms
    ));
    let (w, h) = args.size;
    let probe = DisplacedMesh::new(spec.mesh.clone(), 1, spec.displacement.clone())?;
    let diagonal = microwalk::lab::compare::diagonal(&probe);
    let offset = (1e-4 * diagonal) as f32;
    let step: &mut dyn FnMut(Step) = &mut |s| show.step(s);
    let frame = match (&built.mesh, args.shading) {
        (Some(mesh), ShadingArg::Smooth) => {
            let smooth = render::Smooth {
                // The walk scenes hold one geometry.
                geom_id: 0,
                shader: microwalk::shading::Shader::new(mesh.clone()),
            };
            render::render(&built.scene, &spec.camera, w, h, offset, &smooth, step)
        }
        _ => {
            let geometric = render::Geometric;
            render::render(&built.scene, &spec.camera, w, h, offset, &geometric, step)
        }
    };
    match args.crop {
        Some([x, y, cw, ch]) => frame.image.crop(x, y, cw, ch)?.save(&args.out)?,
        None => frame.image.save(&args.out)?,
    }
    let mrays = (frame.rays.len() as u64 + frame.shadow_rays) as f64
        / (frame.primary + frame.shadow).as_secs_f64()
        / 1e6;
    show.suspend(|| println!(
        "{} {} {} = {}: build {:.1} ms ({}), primary {} rays {:.1} ms, shading normals {:.1} ms, \
         shadow {} rays {:.1} ms ({mrays:.3} Mrays/s on {} threads) -> {}",
        spec.name,
        method.name(),
        if method == bench::Method::Subdiv {
            "L"
        } else {
            "N"
        },
        args.n,
        built.build_ms,
        bench::human_bytes(built.memory_bytes()),
        frame.rays.len(),
        frame.primary.as_secs_f64() * 1e3,
        frame.shading.as_secs_f64() * 1e3,
        frame.shadow_rays,
        frame.shadow.as_secs_f64() * 1e3,
        rayon::current_num_threads(),
        args.out.display()
    ));
    if args.diff {
        let rate = match args.oracle_rate {
            Some(r) => r,
            None => bench::doublings(4, 1024)
                .into_iter()
                .rev()
                .find(|&l| {
                    bench::estimate_bytes(bench::Method::Subdiv, spec.mesh.triangles.len(), l)
                        <= args.budget
                })
                .context("no oracle rate fits the budget")?,
        };
        drop(built);
        let oracle = bench::build(&device, &spec, bench::Method::Subdiv, rate, args.budget)?;
        show.finished(&format!("oracle built in {:.1} ms", oracle.build_ms));
        let (mut reference, mut pinholes) = (Vec::with_capacity(frame.rays.len()), 0);
        render::by_rows(w, h, "oracle rays", step, |r| {
            let (hits, patched) = microwalk::lab::metrics::trace_guarded(
                &oracle.scene,
                &frame.rays[r],
                bench::GUARD_EPS,
            );
            reference.extend(hits);
            pinholes += patched;
        });
        let e = microwalk::lab::metrics::errors(&frame.hits, &reference, &frame.rays, diagonal);
        let img = render::depth_diff(&frame.hits, &reference, &frame.rays, diagonal, w, h);
        let stem = args.out.file_stem().unwrap_or_default().to_string_lossy();
        let ext = args
            .out
            .extension()
            .map_or("png".into(), |e| e.to_string_lossy());
        let path = args.out.with_file_name(format!("{stem}-diff.{ext}"));
        img.save(&path)?;
        show.clear();
        println!(
            "against subdiv L = {rate} (built in {:.1} ms; {pinholes} pinholes patched): \
             mismatch {:.3e}, rms rel t {:.3e}, \
             p99 {:.3e}, max {:.3e}, normals {:.3} deg -> {} (log10 of |dt|/diagonal from -7, \
             blue, to -2, red; white: hit/miss mismatch)",
            oracle.build_ms,
            e.mismatch_frac,
            e.rms_rel_t_err,
            e.p99_rel_t_err,
            e.max_rel_t_err,
            e.mean_normal_angle_deg,
            path.display()
        );
    }
    Ok(())
}

#[derive(Args)]
struct StressArgs {
    /// Rays per case (a few cases use a stated fraction).
    #[arg(long, default_value_t = 100_000)]
    rays: usize,
    /// Seed of the cases' random rays.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run only the cases whose names contain this (repeatable).
    #[arg(long, long_help = case_help())]
    case: Vec<String>,
    /// Write the JSON report here ("-" for standard output, and no table).
    #[arg(long)]
    json: Option<String>,
}

/// `--case`'s long help: what it does and the cases there are.
fn case_help() -> String {
    let names: Vec<&str> = microwalk::lab::stress::CASES.iter().map(|c| c.0).collect();
    format!(
        "Run only the cases whose names contain this (repeatable). The cases: {}",
        names.join(", ")
    )
}

fn stress(args: StressArgs) -> Result<()> {
    let config = microwalk::lab::stress::Config {
        rays: args.rays,
        seed: args.seed,
        only: args.case,
    };
    let show = Progress::new("stress");
    let report = microwalk::lab::stress::run_with_progress(&config, &mut |e| show.event(e))?;
    show.clear();
    if args.json.as_deref() != Some("-") {
        print!("{}", microwalk::lab::stress::table(&report));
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
