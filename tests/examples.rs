//! Runs the user examples (`examples/*.rs`) with small arguments and checks what they print
//! and write.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The example `name`, built (or found up to date) by cargo in this test's profile, next to
/// this test's binary.
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary's path");
    // target/<profile>/deps/examples-<hash>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("the test binary is in target/<profile>/deps");
    let path = profile_dir.join("examples").join(name);
    {
        let release = profile_dir.file_name().is_some_and(|p| p == "release");
        let mut cargo = Command::new(env!("CARGO"));
        cargo.args(["build", "--example", name]);
        if release {
            cargo.arg("--release");
        }
        let status = cargo.status().expect("run cargo");
        assert!(status.success(), "building example {name} failed");
    }
    assert!(path.exists(), "no example binary at {}", path.display());
    path
}

fn run(name: &str, args: &[&str]) -> Output {
    let out = Command::new(example(name))
        .args(args)
        .output()
        .expect("run the example");
    eprintln!(
        "{name} {args:?}: {}\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The three numbers of a printed vector `[x, y, z]` after `label`.
fn vector(text: &str, label: &str) -> [f32; 3] {
    let line = text
        .lines()
        .find(|l| l.starts_with(label))
        .unwrap_or_else(|| panic!("no line {label:?} in\n{text}"));
    let inside = &line[line.find('[').unwrap() + 1..line.find(']').unwrap()];
    let v: Vec<f32> = inside
        .split(',')
        .map(|x| x.trim().parse().unwrap())
        .collect();
    [v[0], v[1], v[2]]
}

#[test]
fn trace_one_ray_prints_the_hit_and_its_shading() {
    let out = run("trace_one_ray", &["--n", "16"]);
    assert!(out.status.success());
    let text = stdout(&out);
    assert!(
        text.contains("8 base triangles at N = 16 (2048 microtriangles)"),
        "{text}"
    );
    assert!(text.contains("hit: t "), "{text}");
    // The default ray runs down the z axis at (0.1, 0.2): it hits the displaced octahedron's top
    // near z = 0.7 (the face x + y + z = 1, moved by at most the noise's amplitude).
    let p = vector(&text, "point:");
    assert!(
        (p[0] - 0.1).abs() < 1e-5 && (p[1] - 0.2).abs() < 1e-5,
        "{p:?}"
    );
    assert!((p[2] - 0.7).abs() < 0.15, "{p:?}");
    let n = vector(&text, "shading normal:");
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    assert!((len - 1.0).abs() < 1e-5 && n[2] > 0.0, "{n:?}");
    assert!(text.contains("tangents (Frame)"), "{text}");

    let out = run("trace_one_ray", &["--origin", "5,5,5", "--dir", "1,0,0"]);
    assert!(out.status.success());
    assert!(stdout(&out).contains("miss"));

    let out = run("trace_one_ray", &["--dir", "1,2"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("expected three numbers"),
        "{}",
        stderr(&out)
    );
    let out = run("trace_one_ray", &["--n", "0"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("N = 0 is out of range"),
        "{}",
        stderr(&out)
    );
}

/// Writes a bumpy square of `k x k` quads with uv and normals as OBJ (the normals only on half
/// the corners, so both paths are taken), and a ring pattern as an 8-bit PNG.
fn write_inputs(dir: &Path, k: usize) -> (PathBuf, PathBuf) {
    let mut obj = String::from("# a test square\n");
    for y in 0..=k {
        for x in 0..=k {
            let (u, v) = (x as f32 / k as f32, y as f32 / k as f32);
            obj += &format!("v {} {} 0\nvt {u} {v}\nvn 0 0 1\n", u - 0.5, v - 0.5);
        }
    }
    let at = |x: usize, y: usize| y * (k + 1) + x + 1;
    for y in 0..k {
        for x in 0..k {
            let (a, b, c, d) = (at(x, y), at(x + 1, y), at(x + 1, y + 1), at(x, y + 1));
            if (x + y) % 2 == 0 {
                obj += &format!("f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c} {d}/{d}/{d}\n");
            } else {
                obj += &format!("f {a}/{a} {b}/{b} {c}/{c} {d}/{d}\n");
            }
        }
    }
    let obj_path = dir.join("square.obj");
    std::fs::write(&obj_path, obj).unwrap();
    let size = 64u32;
    let texels: Vec<u8> = (0..size * size)
        .map(|i| {
            let (x, y) = ((i % size) as f32 - 32.0, (i / size) as f32 - 32.0);
            (127.5 + 127.5 * ((x * x + y * y).sqrt() * 0.4).sin()) as u8
        })
        .collect();
    let png_path = dir.join("rings.png");
    image::save_buffer(&png_path, &texels, size, size, image::ExtendedColorType::L8).unwrap();
    (obj_path, png_path)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("microwalk-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn render_obj_renders_a_displaced_obj_to_a_png() {
    let dir = temp_dir("render-obj");
    let (obj, png) = write_inputs(&dir, 4);
    let out_path = dir.join("out.png");
    let (obj, png, out_s) = (
        obj.to_str().unwrap(),
        png.to_str().unwrap(),
        out_path.to_str().unwrap(),
    );
    let out = run(
        "render_obj",
        &[obj, png, out_s, "--n", "16", "--size", "64x48"],
    );
    assert!(out.status.success());
    let text = stdout(&out);
    assert!(text.contains("32 triangles at N = 16"), "{text}");
    let image = image::open(&out_path).unwrap().to_rgb8();
    assert_eq!(image.dimensions(), (64, 48));
    // The square fills the middle of the frame; the rings make its shading vary.
    let hits: usize = text
        .split(": ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap();
    assert!(hits > 64 * 48 / 5, "{hits} pixels hit");
    let centre: Vec<u8> = (16..32).map(|x| image.get_pixel(x * 2, 24)[0]).collect();
    let (lo, hi) = (centre.iter().min().unwrap(), centre.iter().max().unwrap());
    assert!(hi - lo > 10, "flat shading across the rings: {centre:?}");

    // Bad input: clear errors, no panics.
    let missing = dir.join("missing.obj");
    let out = run("render_obj", &[missing.to_str().unwrap(), png, out_s]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("missing.obj"), "{}", stderr(&out));
    let out = run("render_obj", &[obj, obj, out_s]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("square.obj"), "{}", stderr(&out));
    let no_uv = dir.join("no-uv.obj");
    std::fs::write(&no_uv, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let out = run("render_obj", &[no_uv.to_str().unwrap(), png, out_s]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("no texture coordinate"),
        "{}",
        stderr(&out)
    );
    let out = run("render_obj", &[obj, png]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("expected 3 files"),
        "{}",
        stderr(&out)
    );
    let out = run("render_obj", &[obj, png, out_s, "--size", "0x5"]);
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn embed_adds_displaced_geometry_and_instances_to_a_renderers_scene() {
    let out = run("embed", &["--n", "16"]);
    assert!(out.status.success());
    let text = stdout(&out);
    assert!(
        text.contains("instances 1 and 2; 2 geometries registered"),
        "{text}"
    );
    let lines: Vec<&str> = text.lines().filter(|l| l.contains(": geometry ")).collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert!(
        lines[0].starts_with("direct: geometry 0 instance none triangle 0"),
        "{text}"
    );
    // The first instance is only moved: the same hit, in another instance.
    assert!(
        lines[1].starts_with("instance: geometry 0 instance 1 triangle 0"),
        "{text}"
    );
    let t = |l: &str| -> f32 {
        l.split(" t ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert_eq!(t(lines[0]), t(lines[1]), "{text}");
    assert!(
        lines[2].starts_with("instance: geometry 0 instance 2"),
        "{text}"
    );
    assert!(
        t(lines[2]) > t(lines[0]),
        "the half-size copy is hit farther down: {text}"
    );
    assert!(
        text.contains("given back: 0 geometries registered, 1 share(s) of the mesh left"),
        "{text}"
    );
    let out = run("embed", &["--n", "x"]);
    assert_eq!(out.status.code(), Some(2));
    let out = run("embed", &["--n", "3"]);
    assert!(out.status.success(), "any N works: {}", stderr(&out));
}
