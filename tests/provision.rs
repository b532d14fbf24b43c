//! `scripts/find-libclang`, the check `scripts/provision-embree` relies on, run against fake
//! library trees: a library only counts if its name is one bindgen's loader accepts and it loads.

use std::path::{Path, PathBuf};
use std::process::Command;

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/find-libclang")
}

/// Runs the check with `root` prefixed to every searched path; `Some(path)` when it finds one.
fn find_under(root: &Path) -> Option<String> {
    let out = Command::new(script())
        .args(["--root".as_ref(), root.as_os_str()])
        .env_remove("LIBCLANG_PATH")
        .output()
        .expect("run scripts/find-libclang");
    out.status
        .success()
        .then(|| String::from_utf8(out.stdout).unwrap().trim().to_owned())
}

/// A fresh empty tree under the target directory.
fn tree(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("libclang-trees")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("usr/lib/x86_64-linux-gnu")).unwrap();
    std::fs::create_dir_all(dir.join("usr/lib/llvm-14/lib")).unwrap();
    dir
}

/// The real libclang this build used (the build cannot have run without one).
fn real_libclang() -> String {
    find_under(Path::new("/")).expect("no libclang on this machine, yet bindgen ran")
}

#[test]
fn libclang_cpp_alone_is_missing() {
    let root = tree("cpp-only");
    // The real libclang-cpp where Debian puts it, as on a machine with only libclang-cpp14.
    let cpp = Path::new("/usr/lib/x86_64-linux-gnu/libclang-cpp.so.14");
    let fake = root.join("usr/lib/x86_64-linux-gnu/libclang-cpp.so.14");
    if cpp.exists() {
        std::os::unix::fs::symlink(cpp, &fake).unwrap();
    } else {
        std::fs::write(&fake, b"\x7fELF not libclang").unwrap();
    }
    std::os::unix::fs::symlink(&fake, root.join("usr/lib/llvm-14/lib/libclang-cpp.so")).unwrap();
    assert_eq!(find_under(&root), None);
}

#[test]
fn a_name_without_the_library_is_missing() {
    let root = tree("names-only");
    for name in ["libclang.so", "libclang-14.so.1", "libclang.so.14"] {
        std::fs::write(
            root.join("usr/lib/x86_64-linux-gnu").join(name),
            b"not a library",
        )
        .unwrap();
    }
    assert_eq!(find_under(&root), None);
}

#[test]
fn every_name_bindgen_loads_is_found() {
    let real = real_libclang();
    for (dir, name) in [
        ("usr/lib/x86_64-linux-gnu", "libclang.so"),
        ("usr/lib/x86_64-linux-gnu", "libclang-14.so"),
        ("usr/lib/x86_64-linux-gnu", "libclang.so.14"),
        ("usr/lib/x86_64-linux-gnu", "libclang-14.so.1"),
        ("usr/lib/llvm-14/lib", "libclang-14.0.6.so"),
    ] {
        let root = tree(&format!("real-{name}"));
        let path = root.join(dir).join(name);
        std::os::unix::fs::symlink(&real, &path).unwrap();
        assert_eq!(
            find_under(&root).as_deref(),
            Some(path.to_str().unwrap()),
            "{name}"
        );
    }
}

#[test]
fn other_libraries_named_like_libclang_are_not_taken() {
    let real = real_libclang();
    let root = tree("lookalikes");
    for name in ["libclang-cpp.so", "libclangBasic.so.14", "libclang_rt.so"] {
        let path = root.join("usr/lib/x86_64-linux-gnu").join(name);
        std::os::unix::fs::symlink(&real, path).unwrap();
    }
    assert_eq!(find_under(&root), None);
}

fn provision(args: &[&str]) -> std::process::Output {
    Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/provision-embree"))
        .args(args)
        .output()
        .expect("run scripts/provision-embree")
}

/// Where this crate built and its tests run, everything `scripts/provision-embree` provides is in
/// place: `--check`, which installs nothing, finds every part present and exits 0 (a second run
/// of the README's commands has nothing to do).
#[test]
fn check_finds_everything_in_place_where_the_crate_built() {
    let out = provision(&["--check"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "provision-embree --check failed:\n{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for part in [
        "C and C++ compilers and headers: present",
        "CA certificates: present",
        "libclang: present (",
        "Embree 4: ",
    ] {
        assert!(text.contains(part), "no '{part}' in:\n{text}");
    }
    assert!(!text.contains("missing"), "{text}");
    assert!(text.contains("nothing to do"), "{text}");
}

#[test]
fn an_unknown_argument_is_refused_before_anything_runs() {
    let out = provision(&["--install-everything"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown argument '--install-everything'")
    );
}
