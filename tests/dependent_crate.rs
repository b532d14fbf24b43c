//! A new crate made of the README's "Using it from Rust" blocks (the `[dependencies]` lines with
//! `default-features = false`, the dependent's `build.rs` and the example program) builds
//! without the lab's crates, and its program runs and prints a hit, on whichever Embree
//! microwalk's build found (with the project-local runtime only through that `build.rs`).
//!
//! The crate lives in `target/tmp/dependent-crate/` with its own target folder (so the inner
//! cargo never waits for this package's build lock), kept between runs: the first run compiles
//! the core and its dependencies once, later runs only check them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

/// The crates that only the lab feature brings in.
const LAB_CRATES: [&str; 11] = [
    "anyhow",
    "clap",
    "font8x8",
    "indicatif",
    "plotters",
    "plotters-backend",
    "rand",
    "rand_pcg",
    "serde",
    "serde_json",
    "tobj",
];

/// The fenced blocks of the README section headed `## Using it from Rust`, as (language, body).
fn readme_rust_section_blocks() -> Vec<(String, String)> {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
        .expect("read README.md");
    let start = readme
        .find("\n## Using it from Rust\n")
        .expect("README.md has a section \"Using it from Rust\"");
    let section = &readme[start + 1..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |e| e + 3)];
    let mut blocks = Vec::new();
    let mut lines = section.lines();
    while let Some(line) = lines.next() {
        if let Some(lang) = line.strip_prefix("```") {
            let body: Vec<&str> = lines.by_ref().take_while(|l| *l != "```").collect();
            blocks.push((lang.to_string(), body.join("\n") + "\n"));
        }
    }
    blocks
}

/// Writes `contents` to `path` unless it already holds them (so that cargo sees no change).
fn write_if_changed(path: &Path, contents: &str) {
    if std::fs::read_to_string(path).ok().as_deref() != Some(contents) {
        std::fs::write(path, contents).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
    }
}

/// Writes the dependent crate from the README's blocks and returns its folder.
fn write_dependent_crate() -> PathBuf {
    let blocks = readme_rust_section_blocks();
    let langs: Vec<&str> = blocks.iter().map(|(l, _)| l.as_str()).collect();
    assert_eq!(
        langs,
        ["toml", "rust", "rust"],
        "the section should hold the [dependencies] lines, the build.rs and the program"
    );
    let (deps, build_rs, main_rs) = (&blocks[0].1, &blocks[1].1, &blocks[2].1);
    assert!(
        build_rs.contains("DEP_EMBREE4_RUNTIME_LIB_DIR"),
        "the first Rust block is the dependent's build.rs:\n{build_rs}"
    );
    assert!(
        main_rs.contains("fn main()"),
        "the second Rust block is a program:\n{main_rs}"
    );

    let manifest_dir = env!("CARGO_MANIFEST_DIR");
    assert!(
        !manifest_dir.contains('\''),
        "{manifest_dir} in a TOML literal string"
    );
    let documented = "path = \"../microwalk\"";
    assert!(deps.contains(documented), "no `{documented}` in\n{deps}");
    let deps = deps.replace(documented, &format!("path = '{manifest_dir}'"));
    let cargo_toml = format!(
        "[package]\nname = \"dependent\"\nversion = \"0.1.0\"\nedition = \"2024\"\n\n\
         # Its own workspace, not a member of the microwalk package above it.\n[workspace]\n\n\
         {deps}"
    );

    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dependent-crate");
    std::fs::create_dir_all(dir.join("src")).expect("create the dependent crate's folder");
    write_if_changed(&dir.join("Cargo.toml"), &cargo_toml);
    write_if_changed(&dir.join("build.rs"), build_rs);
    write_if_changed(&dir.join("src/main.rs"), main_rs);
    // microwalk's own lock file: the same versions it is tested with, nothing to resolve
    // anew (cargo drops the entries this crate does not use).
    let lock = std::fs::read_to_string(Path::new(manifest_dir).join("Cargo.lock"))
        .expect("read Cargo.lock");
    write_if_changed(&dir.join("Cargo.lock"), &lock);
    dir
}

/// Runs cargo with `args` in the dependent crate, with its own target folder, offline (every
/// crate it needs was fetched to build this package).
fn cargo(dir: &Path, args: &[&str]) -> Output {
    let started = Instant::now();
    let out = Command::new(env!("CARGO"))
        .args(args)
        .arg("--offline")
        .current_dir(dir)
        .env("CARGO_TARGET_DIR", dir.join("target"))
        .output()
        .expect("run cargo");
    eprintln!(
        "cargo {args:?} in {}: {} after {:.1} s",
        dir.display(),
        out.status,
        started.elapsed().as_secs_f64()
    );
    assert!(
        out.status.success(),
        "cargo {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The crate names in `cargo tree` output (each line: tree drawing, name, version, notes).
fn tree_crates(tree: &str) -> Vec<String> {
    tree.lines()
        .filter_map(|l| {
            l.trim_start_matches(|c: char| !c.is_ascii_alphanumeric())
                .split(' ')
                .next()
        })
        .filter(|name| !name.is_empty())
        .map(str::to_string)
        .collect()
}

#[test]
fn a_crate_without_default_features_builds_without_the_lab_and_runs_the_readme_example() {
    let dir = write_dependent_crate();

    let tree = cargo(&dir, &["tree", "-e", "normal"]);
    let tree = String::from_utf8(tree.stdout).expect("cargo tree prints UTF-8");
    let crates = tree_crates(&tree);
    assert_eq!(
        crates.first().map(String::as_str),
        Some("dependent"),
        "{tree}"
    );
    assert!(crates.iter().any(|c| c == "microwalk"), "{tree}");
    let lab: Vec<&String> = crates
        .iter()
        .filter(|c| LAB_CRATES.contains(&c.as_str()))
        .collect();
    assert!(lab.is_empty(), "lab crates {lab:?} in\n{tree}");

    cargo(&dir, &["build", "--bin", "dependent"]);
    let exe = dir.join("target/debug/dependent");
    // The program finds Embree by itself: through its RPATH (the build.rs) with the
    // project-local runtime, or the system's library.
    let out = Command::new(&exe)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap_or_else(|e| panic!("run {}: {e}", exe.display()));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "{} failed ({}):\n{stdout}{stderr}",
        exe.display(),
        out.status
    );
    // `t = 5.0053, point [0.1, 0.2, -0.0053], normal [..], uv [0, 0]`: the ray from z = 5 down
    // the z axis at (0.1, 0.2) hits the square, displaced by at most the noise's amplitude 0.05.
    let line = stdout
        .lines()
        .find(|l| l.starts_with("t = "))
        .unwrap_or_else(|| panic!("no hit printed:\n{stdout}{stderr}"));
    let t: f32 = line["t = ".len()..line.find(',').unwrap()]
        .parse()
        .unwrap_or_else(|e| panic!("t in {line:?}: {e}"));
    assert!((t - 5.0).abs() <= 0.05, "{line}");
    let point = &line[line.find("point [").expect("a point") + "point [".len()..];
    let point: Vec<f32> = point[..point.find(']').unwrap()]
        .split(',')
        .map(|x| x.trim().parse().unwrap())
        .collect();
    assert!(
        (point[0] - 0.1).abs() < 1e-5 && (point[1] - 0.2).abs() < 1e-5,
        "{line}"
    );
    assert!((point[2] - (5.0 - t)).abs() < 1e-4, "{line}");
}
