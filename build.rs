//! Finds Debian's (or any) Embree 4, generates bindings from the headers of the library that is
//! linked, compiles the small C file that reports Embree's struct layouts for the ABI test, and
//! writes `target/<profile>/microwalk.pc`, the flags a C program links the library with.
//!
//! Search order: `EMBREE_DIR`, the project-local Debian 13 runtime in `.embree/` (made by
//! `scripts/provision-embree`), then the system (pkg-config `embree4`, then standard paths).

use std::env;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Where Embree 4 was found, and whether it is the project-local Debian 13 runtime, which needs
/// its own loader and libc at run time.
struct Embree {
    include: PathBuf,
    lib: PathBuf,
    local_runtime: bool,
    origin: &'static str,
}

const PROVISION_HINT: &str = "run `scripts/provision-embree` (it installs libclang-dev and, on \
Debian 12, unpacks Debian 13's Embree 4 into .embree/), or set EMBREE_DIR to an Embree 4 prefix";

fn main() {
    println!("cargo:rerun-if-env-changed=EMBREE_DIR");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=src/ffi/abi.c");
    println!("cargo:rerun-if-changed=.embree/.provisioned");

    let embree = find_embree().unwrap_or_else(|| {
        panic!("\n\nmicrowalk: Embree 4 not found.\nTo fix: {PROVISION_HINT}.\n\n");
    });
    println!("cargo:rustc-env=MICROWALK_EMBREE_ORIGIN={}", embree.origin);
    // For the tests that build C programs against include/microwalk.h and the static library.
    let (include, lib) = (embree.include.display(), embree.lib.display());
    let target = env::var("TARGET").unwrap();
    println!("cargo:rustc-env=MICROWALK_EMBREE_INCLUDE={include}");
    println!("cargo:rustc-env=MICROWALK_EMBREE_LIB={lib}");
    println!("cargo:rustc-env=MICROWALK_TARGET={target}");
    link(&embree);
    write_pkg_config(&embree);
    println!("cargo::rustc-check-cfg=cfg(embree_instance_array)");
    let config = std::fs::read_to_string(embree.include.join("embree4/rtcore_config.h"))
        .expect("read rtcore_config.h");
    if config.contains("#define RTC_GEOMETRY_INSTANCE_ARRAY") {
        println!("cargo:rustc-cfg=embree_instance_array");
    }
    generate_bindings(&embree);
    compile_abi_probe(&embree);
}

fn find_embree() -> Option<Embree> {
    if let Some(dir) = env::var_os("EMBREE_DIR") {
        let dir = PathBuf::from(dir);
        let lib = ["lib", "lib64", "lib/x86_64-linux-gnu"]
            .iter()
            .map(|l| dir.join(l))
            .find(|l| has_embree_lib(l))
            .unwrap_or_else(|| panic!("EMBREE_DIR={} has no lib*/libembree4.so", dir.display()));
        return Some(Embree {
            include: dir.join("include"),
            lib,
            local_runtime: false,
            origin: "EMBREE_DIR",
        });
    }

    let local = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap()).join(".embree/usr");
    let local_lib = local.join("lib/x86_64-linux-gnu");
    if has_embree_headers(&local.join("include")) && has_embree_lib(&local_lib) {
        return Some(Embree {
            include: local.join("include"),
            lib: local_lib,
            local_runtime: true,
            origin: "the project-local Debian 13 runtime in .embree/",
        });
    }

    if let Some(found) = pkg_config_embree4() {
        return Some(found);
    }
    for (inc, lib) in [
        ("/usr/include", "/usr/lib/x86_64-linux-gnu"),
        ("/usr/include", "/usr/lib64"),
        ("/usr/local/include", "/usr/local/lib"),
    ] {
        if has_embree_headers(Path::new(inc)) && has_embree_lib(Path::new(lib)) {
            return Some(Embree {
                include: inc.into(),
                lib: lib.into(),
                local_runtime: false,
                origin: "the system",
            });
        }
    }
    None
}

fn has_embree_headers(include: &Path) -> bool {
    include.join("embree4/rtcore.h").is_file()
}

fn has_embree_lib(lib: &Path) -> bool {
    lib.join("libembree4.so").exists()
}

fn pkg_config_embree4() -> Option<Embree> {
    let var = |name: &str| -> Option<PathBuf> {
        let out = Command::new("pkg-config")
            .args(["--variable", name, "embree4"])
            .output()
            .ok()?;
        let s = String::from_utf8(out.stdout).ok()?;
        let s = s.trim();
        (out.status.success() && !s.is_empty()).then(|| PathBuf::from(s))
    };
    let include = var("includedir")?;
    let lib = var("libdir")?;
    (has_embree_headers(&include) && has_embree_lib(&lib)).then_some(Embree {
        include,
        lib,
        local_runtime: false,
        origin: "the system (pkg-config embree4)",
    })
}

fn link(embree: &Embree) {
    println!("cargo:rustc-link-search=native={}", embree.lib.display());
    println!("cargo:rustc-link-lib=dylib=embree4");
    if embree.local_runtime {
        // Debian 13's libraries need glibc 2.38 and reference symbols that Debian 12's
        // link-time libc lacks; at run time they must be loaded by Debian 13's own loader,
        // with an RPATH (not RUNPATH, which libembree4 would not use for libtbb.so.12).
        for flag in &embree_link_flags(embree)[2..] {
            println!("cargo:rustc-link-arg={flag}");
        }
        println!(
            "cargo:rustc-env=MICROWALK_EMBREE_LOCAL_RUNTIME={}",
            embree.lib.display()
        );
        // Link args reach only this package's targets. A dependent's build script gets this
        // as DEP_EMBREE4_RUNTIME_LIB_DIR (`links = "embree4"`) and passes the same three
        // flags for its own binaries (README, "Using it from Rust").
        println!("cargo:runtime_lib_dir={}", embree.lib.display());
    }
}

/// The linker flags a program needs for Embree as found: the library, and for the project-local
/// runtime the loader and RPATH that `link` gives this package's own programs.
fn embree_link_flags(embree: &Embree) -> Vec<String> {
    let lib = embree.lib.display();
    let mut flags = vec![format!("-L{lib}"), "-lembree4".to_string()];
    if embree.local_runtime {
        flags.push("-Wl,--allow-shlib-undefined".into());
        flags.push(format!("-Wl,--dynamic-linker={lib}/ld-linux-x86-64.so.2"));
        flags.push(format!("-Wl,--disable-new-dtags,-rpath,{lib}"));
    }
    flags
}

/// The system libraries a Rust static library needs on this target, as rustc reports them for
/// an empty one (`--print native-static-libs`).
fn native_static_libs() -> String {
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let source = out.join("native_libs_probe.rs");
    std::fs::write(&source, "pub fn probe() {}\n").expect("write the native-libs probe");
    let rustc = env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let output = Command::new(rustc)
        .args([
            "--crate-type",
            "staticlib",
            "--print",
            "native-static-libs",
            "--target",
        ])
        .arg(env::var("TARGET").unwrap())
        .arg("-o")
        .arg(out.join("libnative_libs_probe.a"))
        .arg(&source)
        .output()
        .expect("run rustc --print native-static-libs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    stderr
        .lines()
        .find_map(|l| l.split("native-static-libs:").nth(1))
        .map(|libs| libs.trim().to_string())
        .unwrap_or_else(|| panic!("rustc printed no native-static-libs:\n{stderr}"))
}

/// Writes `microwalk.pc` into `target/<profile>/`, beside the `libmicrowalk.a` that `cargo
/// build` puts there, so that a C program is built with exactly the flags this build found:
/// `PKG_CONFIG_PATH=target/release pkg-config --cflags --libs microwalk` (docs/c-api.md).
fn write_pkg_config(embree: &Embree) {
    // OUT_DIR is <target dir>/<profile>/build/microwalk-<hash>/out.
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let profile = out
        .ancestors()
        .nth(3)
        .expect("OUT_DIR inside target/<profile>");
    let manifest = env::var("CARGO_MANIFEST_DIR").unwrap();
    let libs = embree_link_flags(embree).join(" ");
    let pc = format!(
        "prefix={manifest}\n\
         libdir={}\n\
         includedir=${{prefix}}/include\n\
         \n\
         Name: microwalk\n\
         Description: Ray tracing displacement-mapped triangles directly, as Embree 4 user \
         geometry (static library)\n\
         Version: {}\n\
         Cflags: -I${{includedir}} -I{}\n\
         Libs: ${{libdir}}/libmicrowalk.a {libs} {}\n",
        profile.display(),
        env::var("CARGO_PKG_VERSION").unwrap(),
        embree.include.display(),
        native_static_libs(),
    );
    let path = profile.join("microwalk.pc");
    if std::fs::read_to_string(&path).ok().as_deref() != Some(pc.as_str()) {
        std::fs::write(&path, pc).expect("write microwalk.pc");
    }
}

fn generate_bindings(embree: &Embree) {
    let header = embree.include.join("embree4/rtcore.h");
    let bindings = bindgen::Builder::default()
        .header(header.to_string_lossy())
        .clang_arg(format!("-I{}", embree.include.display()))
        .allowlist_function("rtc.*")
        .allowlist_type("RTC.*")
        .allowlist_var("RTC_.*")
        .default_enum_style(bindgen::EnumVariation::Consts)
        .prepend_enum_name(false)
        .derive_default(true)
        .derive_debug(true)
        .layout_tests(false)
        .generate()
        .unwrap_or_else(|e| {
            panic!(
                "bindgen failed on {}: {e}. {PROVISION_HINT}",
                header.display()
            )
        });
    let out = PathBuf::from(env::var("OUT_DIR").unwrap()).join("embree_bindings.rs");
    bindings.write_to_file(&out).expect("write bindings");
}

fn compile_abi_probe(embree: &Embree) {
    cc::Build::new()
        .file("src/ffi/abi.c")
        .include(&embree.include)
        .warnings(true)
        .extra_warnings(true)
        .warnings_into_errors(true)
        .compile("microwalk_abi_probe");
}
