//! The C ABI from C: `include/microwalk.h` compiles cleanly as C99 and C++17, matches the
//! library, and `examples/c/render.c`, built against the header and `libmicrowalk.a` with the
//! `cc` crate's compiler, renders the same image as microwalk's Rust API, pixel for pixel.
//!
//! The programs are built into this test binary's target directory and linked like the
//! package's own binaries: against the Embree that `build.rs` found, with Debian 13's loader
//! and an RPATH when that is the project-local runtime, so they run natively. The example is
//! also built with exactly the commands docs/c-api.md gives a C user (`cargo build --release`,
//! then `cc` with `pkg-config --cflags --libs microwalk`), and `microwalk.pc`'s flags are
//! checked against the line the docs spell out.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use glam::{Affine3A, Vec2, Vec3, Vec3A};
use microwalk::displacement::{Builtin, Fbm};
use microwalk::embree::{Device, Geometry, GeometryKind, Hit, INVALID_ID, Ray, Scene};
use microwalk::geometry::user_geometry;
use microwalk::lab::compare::walk_cell;
use microwalk::mesh::{DisplacedMesh, MeshData};
use microwalk::shading::Shader;

const MANIFEST: &str = env!("CARGO_MANIFEST_DIR");

/// `target/<profile>`: where cargo put the library (this binary is in its `deps/`).
fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap().to_path_buf();
    ensure_libraries(&dir);
    dir
}

/// The two commands of docs/c-api.md's "Build and link" block: the cargo command that makes
/// the library, and the compile-and-link line (continuation lines joined).
fn documented_build() -> (String, String) {
    let doc = std::fs::read_to_string(format!("{MANIFEST}/docs/c-api.md")).unwrap();
    let section = doc
        .split("## Build and link")
        .nth(1)
        .expect("no Build and link section");
    let block = section
        .split("```sh\n")
        .nth(1)
        .and_then(|b| b.split("\n```").next())
        .expect("no sh block in Build and link");
    let joined = block.replace("\\\n", " ");
    let mut lines = joined
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" "));
    let (build, link) = (lines.next().unwrap(), lines.next().unwrap());
    assert!(lines.next().is_none(), "more than two commands:\n{block}");
    assert!(build.starts_with("cargo build"), "{build}");
    (build, link)
}

/// `cargo test` leaves the static and shared libraries in `deps/`; the C programs link the ones
/// the documented command puts in `target/<profile>/`, so run it (once per test run; a no-op
/// when up to date). In a debug test run, the same command without `--release`.
fn ensure_libraries(profile: &std::path::Path) {
    static BUILT: std::sync::Once = std::sync::Once::new();
    BUILT.call_once(|| {
        let (build, _) = documented_build();
        let release = profile.file_name().is_some_and(|n| n == "release");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.args(
            build
                .split_whitespace()
                .skip(1)
                .filter(|a| release || *a != "--release"),
        );
        cmd.current_dir(MANIFEST);
        cmd.env("CARGO_TARGET_DIR", profile.parent().unwrap());
        let status = cmd.status().expect("run cargo to build the C libraries");
        assert!(status.success(), "`{build}` failed");
    });
}

/// A fresh scratch directory for one test's programs and outputs.
fn scratch(name: &str) -> PathBuf {
    let dir = profile_dir().join("capi-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The C (or C++) compiler the `cc` crate picks for this target, with strict warnings.
fn compiler(cpp: bool) -> Command {
    let target = env!("MICROWALK_TARGET");
    let tool = cc::Build::new()
        .cargo_metadata(false)
        .cargo_warnings(false)
        .target(target)
        .host(target)
        .opt_level(2)
        .debug(false)
        .cpp(cpp)
        .get_compiler();
    let mut cmd = tool.to_command();
    cmd.args([
        if cpp { "-std=c++17" } else { "-std=c99" },
        "-Wall",
        "-Wextra",
        "-Wpedantic",
        "-Werror",
        // The example's arithmetic must round as Rust's does: no fused multiply-adds.
        "-ffp-contract=off",
    ]);
    cmd.arg(format!("-I{MANIFEST}/include"));
    // Embree's headers are not ours to keep -Wpedantic clean (an enumerator of 0xffffffff):
    // include them as system headers. The standard directories are that already, and naming
    // them with -isystem would upset the C++ library's #include_next.
    let embree = env!("MICROWALK_EMBREE_INCLUDE");
    if !["/usr/include", "/usr/local/include"].contains(&embree.trim_end_matches('/')) {
        cmd.arg("-isystem").arg(embree);
    }
    cmd
}

/// How the C programs link against libembree4: the same search path and run-time setup as
/// `build.rs` gives the package's own binaries.
fn embree_link_args() -> Vec<String> {
    let lib = env!("MICROWALK_EMBREE_LIB");
    let mut args = vec![format!("-L{lib}"), "-lembree4".to_string()];
    if let Some(local) = option_env!("MICROWALK_EMBREE_LOCAL_RUNTIME") {
        args.push("-Wl,--allow-shlib-undefined".into());
        args.push(format!("-Wl,--dynamic-linker={local}/ld-linux-x86-64.so.2"));
        args.push(format!("-Wl,--disable-new-dtags,-rpath,{local}"));
    }
    args
}

/// Link arguments for the static library: it, then the system libraries a Rust static
/// library needs on Linux (`rustc --print native-static-libs`), then Embree.
fn static_link_args() -> Vec<String> {
    let lib = profile_dir().join("libmicrowalk.a");
    assert!(lib.is_file(), "{} was not built", lib.display());
    let mut args = vec![lib.display().to_string()];
    args.extend(embree_link_args());
    for l in [
        "-lgcc_s",
        "-lutil",
        "-lrt",
        "-lpthread",
        "-lm",
        "-ldl",
        "-lc",
    ] {
        args.push(l.into());
    }
    args
}

/// Runs `cmd`, panicking with its output if it fails; returns its standard output.
fn run(mut cmd: Command, what: &str) -> String {
    let line = std::iter::once(cmd.get_program())
        .chain(cmd.get_args())
        .map(|a| a.to_string_lossy())
        .collect::<Vec<_>>()
        .join(" ");
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot run {line}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{line}\n--- stdout\n{stdout}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Compiles and links `sources` into the executable `exe` with the static library.
fn build_static(sources: &[&Path], exe: &Path, cpp: bool) {
    let mut cmd = compiler(cpp);
    if cpp {
        // The sources are C; compile them as C++.
        cmd.args(["-x", "c++"]);
    }
    cmd.args(sources).arg("-x").arg("none").arg("-o").arg(exe);
    cmd.args(static_link_args());
    run(cmd, &format!("building {}", exe.display()));
}

#[test]
fn header_compiles_cleanly_as_c99_and_cpp17() {
    let dir = scratch("header");
    for (cpp, name) in [(false, "c99.c"), (true, "cpp17.cpp")] {
        // The header alone, first thing in a translation unit: it includes what it needs.
        let unit = dir.join(name);
        std::fs::write(
            &unit,
            "#include \"microwalk.h\"\nint main(void) { return 0; }\n",
        )
        .unwrap();
        let mut cmd = compiler(cpp);
        cmd.arg("-fsyntax-only").arg(&unit);
        run(cmd, &format!("compiling the header as {name}"));
    }
}

/// The layout and status lines the header check prints.
fn check_header_program(exe: &Path) {
    let mut cmd = Command::new(exe);
    cmd.current_dir(exe.parent().unwrap());
    let out = run(cmd, "the header check");
    assert!(out.trim_end().ends_with("OK"), "{out}");
    let value = |key: &str| -> usize {
        out.lines()
            .find_map(|l| l.strip_prefix(&format!("layout {key} ")))
            .unwrap_or_else(|| panic!("no `{key}` in\n{out}"))
            .parse()
            .unwrap()
    };
    use microwalk::capi::{MwHitInfo, MwStatus};
    use std::mem::{offset_of, size_of};
    assert_eq!(value("sizeof mw_hit_info"), size_of::<MwHitInfo>());
    assert_eq!(value("offsetof mw_hit_info.i"), offset_of!(MwHitInfo, i));
    assert_eq!(value("offsetof mw_hit_info.j"), offset_of!(MwHitInfo, j));
    assert_eq!(value("offsetof mw_hit_info.k"), offset_of!(MwHitInfo, k));
    assert_eq!(
        value("offsetof mw_hit_info.upper"),
        offset_of!(MwHitInfo, upper)
    );
    assert_eq!(
        value("offsetof mw_hit_info.index"),
        offset_of!(MwHitInfo, index)
    );
    assert_eq!(value("offsetof mw_hit_info.uv"), offset_of!(MwHitInfo, uv));
    assert_eq!(value("sizeof mw_status"), size_of::<MwStatus>());
    use microwalk::capi::{MW_TANGENTS_FRAME, MW_TANGENTS_UV, MwMeshOptions, MwShading};
    macro_rules! fields {
        ($ty:ident, $c:literal, $($f:ident),*) => {
            assert_eq!(value(concat!("sizeof ", $c)), size_of::<$ty>());
            $(assert_eq!(
                value(concat!("offsetof ", $c, ".", stringify!($f))),
                offset_of!($ty, $f),
                concat!($c, ".", stringify!($f))
            );)*
        };
    }
    fields!(
        MwShading,
        "mw_shading",
        point,
        normal,
        geometric_normal,
        base_normal,
        uv,
        dpdu,
        dpdv,
        tangents,
        i,
        j,
        k,
        upper,
        index
    );
    fields!(
        MwMeshOptions,
        "mw_mesh_options",
        size,
        n,
        patches_per_side,
        hierarchy,
        reserved,
        cache_bytes
    );
    use microwalk::capi::{MW_CACHE_BYTES_DEFAULT, MwCacheStats, MwRouteStats};
    fields!(
        MwRouteStats,
        "mw_route_stats",
        triangles,
        walk,
        general,
        normals_across_face,
        columns_cross,
        twisted_walls,
        rounding
    );
    fields!(MwCacheStats, "mw_cache_stats", bytes, hits, misses);
    let constant = |key: &str| -> String {
        out.lines()
            .find_map(|l| l.strip_prefix(&format!("constant {key} ")))
            .unwrap_or_else(|| panic!("no constant `{key}` in\n{out}"))
            .to_string()
    };
    assert_eq!(constant("MW_TANGENTS_UV"), MW_TANGENTS_UV.to_string());
    assert_eq!(constant("MW_TANGENTS_FRAME"), MW_TANGENTS_FRAME.to_string());
    // The initialiser gives what mw_mesh_new uses: the default patches, the hierarchy on, the
    // default cache.
    assert_eq!(
        constant("MW_CACHE_BYTES_DEFAULT"),
        MW_CACHE_BYTES_DEFAULT.to_string()
    );
    assert_eq!(
        constant("MW_MESH_OPTIONS_INIT"),
        format!(
            "{} 64 0 1 0 {MW_CACHE_BYTES_DEFAULT}",
            size_of::<MwMeshOptions>()
        )
    );
    // Every code the library has, the header has, with the same value and name.
    for status in MwStatus::ALL {
        let line = format!(
            "status {} {}",
            status.name().to_str().unwrap(),
            status as i32
        );
        assert!(out.lines().any(|l| l == line), "no `{line}` in\n{out}");
    }
    let header_count = out.lines().filter(|l| l.starts_with("status ")).count();
    assert_eq!(header_count, MwStatus::ALL.len(), "{out}");
}

/// The `mw_` function names declared in the header, and those the library defines.
fn declared_and_defined() -> (Vec<String>, Vec<String>) {
    let names = |text: &str, marker: &str| -> Vec<String> {
        let mut v: Vec<String> = text
            .split(marker)
            .skip(1)
            .filter_map(|rest| {
                let name: String = rest
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                (name.starts_with("mw_") && rest[name.len()..].starts_with('(')).then_some(name)
            })
            .collect();
        v.sort();
        v.dedup();
        v
    };
    let header = std::fs::read_to_string(format!("{MANIFEST}/include/microwalk.h")).unwrap();
    // Declarations: a return type, a space (or `*`), the name, `(`.
    let declared = {
        let spaced = names(&header, " ");
        let starred = names(&header, "*");
        let mut v: Vec<String> = spaced.into_iter().chain(starred).collect();
        v.sort();
        v.dedup();
        v
    };
    let mut defined = Vec::new();
    for file in ["mod.rs", "displacement.rs", "mesh.rs", "shading.rs"] {
        let src = std::fs::read_to_string(format!("{MANIFEST}/src/capi/{file}")).unwrap();
        defined.extend(names(&src, "extern \"C\" fn "));
    }
    defined.sort();
    (declared, defined)
}

#[test]
fn header_declares_exactly_the_library_functions() {
    let (declared, defined) = declared_and_defined();
    assert!(defined.len() >= 22, "{defined:?}");
    assert_eq!(declared, defined);
}

#[test]
fn header_matches_the_static_library_as_c99_and_cpp17() {
    let dir = scratch("header-check");
    let source = PathBuf::from(format!("{MANIFEST}/tests/c/header_check.c"));
    for (cpp, name) in [(false, "header_check_c99"), (true, "header_check_cpp17")] {
        let exe = dir.join(name);
        build_static(&[&source], &exe, cpp);
        check_header_program(&exe);
    }
}

#[test]
fn header_matches_the_shared_library() {
    let dir = scratch("header-check-so");
    let profile = profile_dir();
    assert!(profile.join("libmicrowalk.so").is_file());
    let exe = dir.join("header_check_so");
    let mut cmd = compiler(false);
    cmd.arg(format!("{MANIFEST}/tests/c/header_check.c"))
        .arg("-o")
        .arg(&exe)
        .arg(format!("-L{}", profile.display()))
        .arg("-lmicrowalk")
        .arg(format!("-Wl,-rpath,{}", profile.display()))
        .args(embree_link_args());
    run(cmd, "linking the header check with libmicrowalk.so");
    check_header_program(&exe);
}

// ---------------------------------------------------------------------------------------------
// The renderer example against the Rust API
// ---------------------------------------------------------------------------------------------

/// `examples/c/render.c`'s scene and camera, through microwalk's Rust API.
mod reference {
    use super::*;

    pub const WIDTH: usize = 96;
    pub const HEIGHT: usize = 72;
    const GRID: u32 = 4;
    const RESOLUTION: u32 = 6;

    fn patch() -> DisplacedMesh<Builtin> {
        let side = GRID + 1;
        let mut data = MeshData::default();
        for j in 0..side {
            for i in 0..side {
                data.positions
                    .push(Vec3::new(-1.0 + 0.5 * i as f32, -1.0 + 0.5 * j as f32, 0.0));
                data.normals.push(Vec3::Z);
                data.uvs
                    .get_or_insert_with(Vec::new)
                    .push(Vec2::new(0.25 * i as f32, 0.25 * j as f32));
            }
        }
        for j in 0..GRID {
            for i in 0..GRID {
                let a = j * side + i;
                data.triangles.push([a, a + 1, a + side + 1]);
                data.triangles.push([a, a + side + 1, a + side]);
            }
        }
        let noise = Builtin::Fbm(Fbm {
            amplitude: 0.3,
            frequency: 1.5,
            octaves: 4,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 11,
        });
        DisplacedMesh::builder(data, noise)
            .resolution(RESOLUTION)
            .patches(2)
            .build()
            .unwrap()
    }

    fn ground(device: &Device) -> Geometry {
        let mut g = Geometry::new(device, GeometryKind::Triangle).unwrap();
        g.set_vertices(&[
            Vec3::new(-4.0, -2.0, -0.4),
            Vec3::new(5.0, -2.0, -0.4),
            Vec3::new(5.0, 6.0, -0.4),
            Vec3::new(-4.0, 6.0, -0.4),
        ])
        .unwrap();
        g.set_triangles(&[[0, 1, 2], [0, 2, 3]]).unwrap();
        g
    }

    /// The instance's transform's linear part, as render.c's `xfm`, column major.
    const XFM: [f32; 9] = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0];

    /// The grey level of one pixel, as `shade` in render.c computes it.
    fn shade(hit: Option<&Hit>, shader: &Shader<Builtin>, ids: [u32; 3]) -> u8 {
        let [ground_id, patch_id, instance_id] = ids;
        let Some(hit) = hit else {
            return (0.1f32 * 255.0 + 0.5) as u8;
        };
        let mesh = shader.mesh();
        let mut n = hit.ng;
        let (mut base, displaced) = if hit.inst_id == instance_id {
            (0.8f32, true)
        } else if hit.geom_id == patch_id {
            (1.0, true)
        } else {
            assert_eq!(hit.geom_id, ground_id);
            (0.5, false)
        };
        if displaced {
            n = shader.shade(hit.prim_id, hit.u, hit.v).unwrap().normal;
            if hit.inst_id == instance_id {
                let x = XFM;
                n = Vec3::new(
                    (x[0] * n.x + x[3] * n.y) + x[6] * n.z,
                    (x[1] * n.x + x[4] * n.y) + x[7] * n.z,
                    (x[2] * n.x + x[5] * n.y) + x[8] * n.z,
                );
            }
        }
        let len = (n.x * n.x + n.y * n.y + n.z * n.z).sqrt();
        let lambert = ((n.x * 0.48 + n.y * 0.6 + n.z * 0.64) / len).abs();
        if displaced {
            let (prim, cell) = walk_cell(mesh, hit);
            if cell.upper {
                base *= 0.75;
            }
            base *= 0.9 + 0.1 * mesh.uv_at(prim, hit.u, hit.v).x;
        }
        let s = base * (0.2 + 0.8 * lambert);
        (s * 255.0 + 0.5) as u8
    }

    /// The image and the per-pixel hit records render.c writes.
    pub fn render() -> (Vec<u8>, Vec<[u32; 6]>) {
        let device = Device::new().unwrap();
        let mesh = Arc::new(patch());
        let shader = Shader::new(mesh.clone());
        let mut scene = Scene::new(&device).unwrap();
        let ground_id = scene.attach(ground(&device)).unwrap();
        let patch_id = scene
            .attach(user_geometry(&device, mesh.clone()).unwrap())
            .unwrap();
        let mut instanced = Scene::new(&device).unwrap();
        instanced
            .attach(user_geometry(&device, mesh.clone()).unwrap())
            .unwrap();
        instanced.commit().unwrap();
        let mut instance = Geometry::new(&device, GeometryKind::Instance).unwrap();
        instance.set_instanced_scene(Arc::new(instanced)).unwrap();
        instance
            .set_transform(&Affine3A::from_cols(
                Vec3A::new(0.0, 1.0, 0.0),
                Vec3A::new(-1.0, 0.0, 0.0),
                Vec3A::new(0.0, 0.0, 1.0),
                Vec3A::new(2.25, 1.0, 0.125),
            ))
            .unwrap();
        let instance_id = scene.attach(instance).unwrap();
        scene.commit().unwrap();

        let eye = Vec3::new(0.5, -3.0, 2.2);
        let forward = Vec3::new(0.0, 1.0, -0.6);
        let right = Vec3::new(0.93, 0.0, 0.0);
        let up = Vec3::new(0.0, 0.36, 0.6);
        let mut image = Vec::with_capacity(WIDTH * HEIGHT);
        let mut hits = Vec::with_capacity(WIDTH * HEIGHT);
        for y in 0..HEIGHT {
            for x in 0..WIDTH {
                let sx = 2.0 * (x as f32 + 0.5) / WIDTH as f32 - 1.0;
                let sy = 1.0 - 2.0 * (y as f32 + 0.5) / HEIGHT as f32;
                let dir = Vec3::new(
                    (forward.x + right.x * sx) + up.x * sy,
                    (forward.y + right.y * sx) + up.y * sy,
                    (forward.z + right.z * sx) + up.z * sy,
                );
                let hit = scene.intersect1(&Ray::new(eye, dir));
                image.push(shade(
                    hit.as_ref(),
                    &shader,
                    [ground_id, patch_id, instance_id],
                ));
                hits.push(match hit {
                    None => [
                        INVALID_ID,
                        INVALID_ID,
                        INVALID_ID,
                        f32::INFINITY.to_bits(),
                        0,
                        0,
                    ],
                    Some(h) => [
                        h.geom_id,
                        h.inst_id,
                        h.prim_id,
                        h.t.to_bits(),
                        h.u.to_bits(),
                        h.v.to_bits(),
                    ],
                });
            }
        }
        (image, hits)
    }
}

/// The pixels of a binary PGM written by render.c.
fn read_pgm(path: &Path) -> (usize, usize, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(64)]).into_owned();
    let fields: Vec<&str> = header.split_ascii_whitespace().take(4).collect();
    assert_eq!(fields[0], "P5", "not a binary PGM");
    let (w, h): (usize, usize) = (fields[1].parse().unwrap(), fields[2].parse().unwrap());
    assert_eq!(fields[3], "255");
    let pixels = bytes[bytes.len() - w * h..].to_vec();
    (w, h, pixels)
}

#[test]
fn c_example_renders_the_rust_image_pixel_for_pixel() {
    let dir = scratch("render");
    let exe = dir.join("render");
    let source = PathBuf::from(format!("{MANIFEST}/examples/c/render.c"));
    build_static(&[&source], &exe, false);
    let (pgm, bin) = (dir.join("render.pgm"), dir.join("hits.bin"));
    let mut cmd = Command::new(&exe);
    cmd.arg(&pgm).arg(&bin);
    let out = run(cmd, "the C example");
    assert!(out.contains("wrote"), "{out}");

    let (w, h, c_image) = read_pgm(&pgm);
    assert_eq!((w, h), (reference::WIDTH, reference::HEIGHT));
    let c_hits: Vec<[u32; 6]> = std::fs::read(&bin)
        .unwrap()
        .chunks_exact(24)
        .map(|r| {
            std::array::from_fn(|k| u32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    let (rust_image, rust_hits) = reference::render();

    // The scene is what it should be: all three objects and the background are in view.
    let seen = |pred: &dyn Fn(&[u32; 6]) -> bool| rust_hits.iter().filter(|r| pred(r)).count();
    assert!(seen(&|r| r[0] == INVALID_ID) > 0, "no background");
    assert!(
        seen(&|r| r[0] == 0 && r[1] == INVALID_ID) > 200,
        "ground barely visible"
    );
    assert!(seen(&|r| r[0] == 1) > 200, "displaced patch barely visible");
    assert!(seen(&|r| r[1] == 2) > 200, "instance barely visible");

    let differing: Vec<usize> = (0..w * h).filter(|&i| c_hits[i] != rust_hits[i]).collect();
    assert!(
        differing.is_empty(),
        "{} of {} hits differ, first at pixel {}: C {:?}, Rust {:?}",
        differing.len(),
        w * h,
        differing[0],
        c_hits[differing[0]],
        rust_hits[differing[0]]
    );
    let differing = (0..w * h).filter(|&i| c_image[i] != rust_image[i]).count();
    assert_eq!(differing, 0, "{differing} pixels differ");
}

// ---------------------------------------------------------------------------------------------
// The README snippet
// ---------------------------------------------------------------------------------------------

/// The heading of the README section on C and C++.
const SECTION: &str = "\n## Using microwalk from C/C++";

/// The ```c blocks of the README section on C and C++ (`section`), or of the whole file.
fn c_blocks(markdown: &str, section: bool) -> Vec<String> {
    let text = match markdown.find(SECTION) {
        Some(start) if section => {
            let rest = &markdown[start + 1..];
            let end = rest.find("\n## ").map_or(rest.len(), |e| e + 1);
            &rest[..end]
        }
        _ => markdown,
    };
    text.split("```c\n")
        .skip(1)
        .map(|b| b.split("\n```").next().unwrap().to_string())
        .collect()
}

#[test]
fn readme_snippet_compiles_and_runs() {
    let dir = scratch("snippet");
    let mut blocks = Vec::new();
    for doc in ["README.md", "docs/c-api.md"] {
        let text = std::fs::read_to_string(format!("{MANIFEST}/{doc}")).unwrap();
        let readme = doc == "README.md";
        // The README gets its section when the lead developer pastes it in.
        if !readme || text.contains(SECTION) {
            let found = c_blocks(&text, readme);
            assert!(!found.is_empty(), "{doc} has no ```c snippet");
            blocks.extend(found.into_iter().map(|b| (doc, b)));
        }
    }
    for (k, (doc, block)) in blocks.iter().enumerate() {
        // A snippet with `main` is a program: build and run it. Others must compile.
        let source = dir.join(format!("snippet{k}.c"));
        std::fs::write(&source, block).unwrap();
        if block.contains("int main(") {
            let exe = dir.join(format!("snippet{k}"));
            build_static(&[&source], &exe, false);
            let mut cmd = Command::new(&exe);
            cmd.current_dir(&dir);
            run(cmd, &format!("the snippet {k} of {doc}"));
        } else {
            let mut cmd = compiler(false);
            cmd.arg("-fsyntax-only").arg(&source);
            run(cmd, &format!("compiling the snippet {k} of {doc}"));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The documented build line and microwalk.pc
// ---------------------------------------------------------------------------------------------

/// `target/release`, where the documented commands put the library and `microwalk.pc`.
fn release_dir() -> PathBuf {
    let profile = profile_dir();
    let release = profile.parent().unwrap().join("release");
    if release != profile {
        // A debug test run: the documented command is a release build.
        ensure_release(&release);
    }
    release
}

fn ensure_release(release: &Path) {
    let (build, _) = documented_build();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args(build.split_whitespace().skip(1))
        .current_dir(MANIFEST)
        .env("CARGO_TARGET_DIR", release.parent().unwrap());
    run(cmd, &build);
}

/// The documented link line with `my_renderer` made `source` and `exe`, and `target/release`
/// made the release directory this test run uses.
fn documented_link_line(source: &Path, exe: &Path) -> String {
    let (_, link) = documented_build();
    assert!(
        link.contains("$(PKG_CONFIG_PATH=target/release pkg-config --cflags --libs microwalk)"),
        "{link}"
    );
    let release = release_dir();
    link.replace("target/release", &release.display().to_string())
        .replace("my_renderer.c", &source.display().to_string())
        .replace("-o my_renderer", &format!("-o {}", exe.display()))
}

#[test]
fn the_documented_commands_build_the_c_example_which_renders_the_rust_image() {
    let dir = scratch("documented");
    let exe = dir.join("render");
    let source = PathBuf::from(format!("{MANIFEST}/examples/c/render.c"));
    let line = documented_link_line(&source, &exe);
    let mut sh = Command::new("sh");
    sh.arg("-c").arg(&line).current_dir(MANIFEST);
    run(sh, &format!("the documented link line `{line}`"));

    let pgm = dir.join("render.pgm");
    let mut cmd = Command::new(&exe);
    cmd.arg(&pgm);
    assert!(run(cmd, "the example").contains("wrote"));
    let (w, h, c_image) = read_pgm(&pgm);
    assert_eq!((w, h), (reference::WIDTH, reference::HEIGHT));
    let (rust_image, _) = reference::render();
    let differing = (0..w * h).filter(|&i| c_image[i] != rust_image[i]).count();
    assert_eq!(differing, 0, "{differing} pixels differ");
}

/// The flags of the docs' expanded line for `embree` ("the project-local Embree" or "a system
/// Embree 4"), `<repo>` made the repository's path: everything after `-o my_renderer`.
fn documented_expansion(embree: &str) -> Vec<String> {
    let doc = std::fs::read_to_string(format!("{MANIFEST}/docs/c-api.md")).unwrap();
    let after = doc.split(&format!("- {embree}")).nth(1).unwrap();
    let block = after
        .split("```sh\n")
        .nth(1)
        .unwrap()
        .split("\n  ```")
        .next()
        .unwrap();
    let line = block.replace("\\\n", " ").replace("<repo>", MANIFEST);
    let words: Vec<String> = line.split_whitespace().map(String::from).collect();
    let o = words.iter().position(|w| w == "-o").unwrap();
    words[o + 2..].to_vec()
}

#[test]
fn microwalk_pc_holds_the_documented_flags_of_the_embree_in_use() {
    let release = release_dir();
    let pc = release.join("microwalk.pc");
    assert!(pc.is_file(), "{} was not written", pc.display());
    let mut cmd = Command::new("pkg-config");
    cmd.args(["--cflags", "--libs", "microwalk"])
        .env("PKG_CONFIG_PATH", &release);
    let flags: Vec<String> = run(cmd, "pkg-config --cflags --libs microwalk")
        .split_whitespace()
        .map(String::from)
        .collect();
    let lib = release.join("libmicrowalk.a");
    assert!(lib.is_file(), "{} was not built", lib.display());
    assert!(flags.contains(&lib.display().to_string()), "{flags:?}");
    let embree_lib = env!("MICROWALK_EMBREE_LIB");
    let embree = if option_env!("MICROWALK_EMBREE_LOCAL_RUNTIME").is_some() {
        "the project-local Embree"
    } else if embree_lib.trim_end_matches('/') == "/usr/lib/x86_64-linux-gnu" {
        "a system Embree 4"
    } else {
        // EMBREE_DIR: the docs give no literal line; the flags must still name its library.
        assert!(flags.contains(&format!("-L{embree_lib}")), "{flags:?}");
        return;
    };
    let mut want = documented_expansion(embree);
    let default_release = format!("{MANIFEST}/target/release");
    for w in &mut want {
        *w = w.replace(&default_release, &release.display().to_string());
    }
    assert_eq!(
        flags, want,
        "pkg-config's flags differ from the docs' line for {embree}"
    );
}
