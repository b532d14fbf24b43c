//! Every C function with bad arguments: NULL pointers, NaN data, out-of-range indices and
//! counts, misaligned pointers, foreign handles. Each call must return the right code and a
//! text naming the problem, leave its outputs NULL (or invalid), and crash nothing.
//!
//! The header is the contract: every code a function's comment lists under "Returns:" is
//! produced here by a call that should produce it, no call returns a code its function does not
//! list, and every function sets or keeps `mw_last_error` as its "Last error:" line says.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::{CStr, CString, c_uint, c_void};
use std::ptr::{null, null_mut};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

use microwalk::capi::*;
use microwalk::embree::{Device, Geometry, GeometryKind, Scene};
use microwalk::ffi;

fn last_error() -> String {
    // SAFETY: mw_last_error never returns NULL; the text lives until the next call.
    unsafe { CStr::from_ptr(mw_last_error()) }
        .to_string_lossy()
        .into_owned()
}

/// What the header says of one function.
#[derive(Debug)]
struct Documented {
    /// The codes listed under "Returns:" (empty for a function returning no status).
    codes: Vec<MwStatus>,
    /// The "Last error:" line, e.g. "set on failure, cleared on success.".
    last_error: String,
}

const SETS: &str = "set on failure, cleared on success.";
const KEEPS: &str = "unchanged.";

/// Each `mw_` function the header declares, with the comment block right above it.
fn header_docs() -> &'static BTreeMap<String, Documented> {
    static DOCS: OnceLock<BTreeMap<String, Documented>> = OnceLock::new();
    DOCS.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/include/microwalk.h");
        let header = std::fs::read_to_string(path).unwrap();
        let mut docs = BTreeMap::new();
        let mut comment: Vec<&str> = Vec::new();
        let mut in_comment = false;
        let mut last_comment: Vec<&str> = Vec::new();
        for line in header.lines() {
            if in_comment || line.starts_with("/*") {
                in_comment = !line.contains("*/");
                comment.push(line);
                if !in_comment {
                    last_comment = std::mem::take(&mut comment);
                }
                continue;
            }
            // A declaration: at column 0, not a typedef, `... mw_name(`.
            let declared = (!line.starts_with(' ') && !line.starts_with("typedef"))
                .then(|| line.split('(').next().unwrap())
                .and_then(|head| head.rsplit([' ', '*']).next())
                .filter(|name| name.starts_with("mw_") && line.contains('('));
            if let Some(name) = declared {
                let doc = parse_doc(name, &last_comment);
                assert!(docs.insert(name.to_string(), doc).is_none(), "{name} twice");
            }
            if !line.trim().is_empty() {
                last_comment.clear();
            }
        }
        docs
    })
}

/// The "Returns:" codes and the "Last error:" line of one function's comment.
fn parse_doc(name: &str, comment: &[&str]) -> Documented {
    assert!(!comment.is_empty(), "{name} has no comment");
    let body: Vec<String> = comment
        .iter()
        .map(|l| {
            let l = l
                .trim_start()
                .trim_start_matches("/*")
                .trim_start_matches('*');
            l.trim_end().trim_end_matches("*/").trim().to_string()
        })
        .collect();
    let last_error = body
        .iter()
        .find_map(|l| l.strip_prefix("Last error: "))
        .unwrap_or_else(|| panic!("{name}'s comment has no \"Last error:\" line"))
        .to_string();
    let mut codes = Vec::new();
    if let Some(start) = body.iter().position(|l| l.starts_with("Returns:")) {
        for l in &body[start..] {
            if l.starts_with("Last error:") {
                break;
            }
            let first = l.trim_start_matches("Returns:").split_whitespace().next();
            if let Some(code) = first.filter(|w| w.starts_with("MW_")) {
                let status = MwStatus::ALL
                    .into_iter()
                    .find(|s| s.name().to_str().unwrap() == code)
                    .unwrap_or_else(|| panic!("{name} lists an unknown code {code}"));
                codes.push(status);
            }
        }
    }
    Documented { codes, last_error }
}

/// The codes the header lists for `function`, with `MW_ERROR_PANIC`, which the conventions
/// allow every function returning a status (only for a microwalk bug: no test expects it).
fn documented_codes(function: &str) -> Vec<MwStatus> {
    let doc = header_docs()
        .get(function)
        .unwrap_or_else(|| panic!("the header does not declare {function}"));
    assert!(!doc.codes.is_empty(), "{function} lists no codes");
    doc.codes.iter().copied().chain([MwStatus::Panic]).collect()
}

/// Asserts the call returned `code`, a code its function documents, and the error text (which
/// names the function) contains every one of `words`.
#[track_caller]
fn expect(status: MwStatus, code: MwStatus, words: &[&str]) {
    let text = last_error();
    assert_eq!(status, code, "error text: {text:?}");
    let function = text.split(':').next().unwrap();
    assert!(
        documented_codes(function).contains(&code),
        "{function} returned {code:?}, which the header does not list for it"
    );
    for w in words {
        assert!(text.contains(w), "error text {text:?} lacks {w:?}");
    }
}

#[track_caller]
fn expect_ok(status: MwStatus) {
    let text = last_error();
    assert_eq!(status, MwStatus::Ok, "error text: {text:?}");
    assert_eq!(text, "", "a success leaves the error text empty");
}

const POSITIONS: [f32; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
const NORMALS: [f32; 9] = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
const UVS: [f32; 6] = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
const INDICES: [u32; 3] = [0, 1, 2];

fn constant(h: f32) -> *mut MwDisplacement {
    let mut d = null_mut();
    // SAFETY: `d` is writable.
    expect_ok(unsafe { mw_displacement_constant(h, &mut d) });
    d
}

/// `mw_mesh_new` on the given arrays (3 vertices unless the arrays say otherwise), N = 4.
fn new_mesh(
    positions: &[f32],
    normals: &[f32],
    indices: &[u32],
    n: u32,
    d: *const MwDisplacement,
) -> (MwStatus, *mut MwMesh) {
    let mut mesh = null_mut();
    // SAFETY: the arrays hold what the counts say.
    let status = unsafe {
        mw_mesh_new(
            positions.as_ptr(),
            normals.as_ptr(),
            null(),
            positions.len() / 3,
            indices.as_ptr(),
            indices.len() / 3,
            n,
            d,
            &mut mesh,
        )
    };
    (status, mesh)
}

fn good_mesh() -> *mut MwMesh {
    let d = constant(0.1);
    let (status, mesh) = new_mesh(&POSITIONS, &NORMALS, &INDICES, 4, d);
    expect_ok(status);
    // SAFETY: a live handle, freed once.
    unsafe { mw_displacement_free(d) };
    mesh
}

/// A pointer one byte into a float array: misaligned for `f32`.
fn misaligned(buf: &[f32]) -> *const f32 {
    (buf.as_ptr() as *const u8).wrapping_add(1) as *const f32
}

#[test]
fn error_text_and_status_names() {
    let d = constant(1.0);
    unsafe { mw_displacement_free(d) };
    for status in MwStatus::ALL {
        let name = unsafe { CStr::from_ptr(mw_status_name(status as i32)) };
        assert_eq!(name, status.name());
    }
    for bad in [-1, 14, 99, i32::MAX, i32::MIN] {
        let name = unsafe { CStr::from_ptr(mw_status_name(bad)) };
        assert_eq!(name.to_str().unwrap(), "MW_STATUS_UNKNOWN");
    }
    // The text belongs to the thread that made the call.
    let status = unsafe { mw_displacement_constant(f32::NAN, &mut null_mut()) };
    expect(
        status,
        MwStatus::NonFinite,
        &["mw_displacement_constant", "height"],
    );
    std::thread::spawn(|| assert_eq!(last_error(), ""))
        .join()
        .unwrap();
    assert!(last_error().contains("height"));
}

#[test]
fn procedural_displacements_reject_bad_arguments() {
    let mut d = std::ptr::dangling_mut::<MwDisplacement>(); // not NULL: cleared on failure
    unsafe {
        expect(
            mw_displacement_constant(0.0, null_mut()),
            MwStatus::NullPointer,
            &["mw_displacement_constant: out is NULL"],
        );
        for h in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            expect(
                mw_displacement_constant(h, &mut d),
                MwStatus::NonFinite,
                &["height"],
            );
            assert!(d.is_null());
        }

        let axis = [1.0f32, 0.0, 0.0];
        expect(
            mw_displacement_sine(1.0, 1.0, axis.as_ptr(), null_mut()),
            MwStatus::NullPointer,
            &["out is NULL"],
        );
        expect(
            mw_displacement_sine(1.0, 1.0, null(), &mut d),
            MwStatus::NullPointer,
            &["axis is NULL"],
        );
        expect(
            mw_displacement_sine(f32::NAN, 1.0, axis.as_ptr(), &mut d),
            MwStatus::NonFinite,
            &["amplitude"],
        );
        expect(
            mw_displacement_sine(1.0, f32::INFINITY, axis.as_ptr(), &mut d),
            MwStatus::NonFinite,
            &["frequency"],
        );
        let nan_axis = [0.0f32, f32::NAN, 0.0];
        expect(
            mw_displacement_sine(1.0, 1.0, nan_axis.as_ptr(), &mut d),
            MwStatus::NonFinite,
            &["axis is not finite"],
        );
        let buf = [0.0f32; 4];
        expect(
            mw_displacement_sine(1.0, 1.0, misaligned(&buf), &mut d),
            MwStatus::InvalidArgument,
            &["axis is not aligned"],
        );
        assert!(d.is_null());

        let fbm = |a: f32, f: f32, o: u32, l: f32, g: f32, out: *mut *mut MwDisplacement| {
            mw_displacement_fbm(a, f, o, l, g, 1, out)
        };
        expect(
            fbm(1.0, 1.0, 4, 2.0, 0.5, null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            fbm(f32::NAN, 1.0, 4, 2.0, 0.5, &mut d),
            MwStatus::NonFinite,
            &["amplitude"],
        );
        expect(
            fbm(1.0, f32::NAN, 4, 2.0, 0.5, &mut d),
            MwStatus::NonFinite,
            &["frequency"],
        );
        expect(
            fbm(1.0, 1.0, 4, f32::NAN, 0.5, &mut d),
            MwStatus::NonFinite,
            &["lacunarity"],
        );
        expect(
            fbm(1.0, 1.0, 4, 2.0, f32::NAN, &mut d),
            MwStatus::NonFinite,
            &["gain"],
        );
        expect(
            fbm(1.0, 1.0, 65, 2.0, 0.5, &mut d),
            MwStatus::InvalidArgument,
            &["octaves = 65 is out of range"],
        );
        assert!(d.is_null());
        expect_ok(fbm(1.0, 1.0, 64, 2.0, 0.5, &mut d));
        mw_displacement_free(d);
        mw_displacement_free(null_mut());
    }
}

#[test]
fn height_maps_reject_bad_arguments() {
    let mut d = null_mut();
    let texels = [0u8, 64, 128, 255];
    let wide = [0u16, 1000, 40000, 65535, 7];
    unsafe {
        let luma8 = |t: *const u8, n: usize, w: u32, h: u32, a: f32, out| {
            mw_displacement_height_map_luma8(t, n, w, h, a, 0.0, out)
        };
        expect(
            luma8(texels.as_ptr(), 4, 2, 2, 1.0, null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            luma8(null(), 4, 2, 2, 1.0, &mut d),
            MwStatus::NullPointer,
            &["texels is NULL"],
        );
        expect(
            luma8(texels.as_ptr(), 3, 2, 2, 1.0, &mut d),
            MwStatus::HeightMap,
            &["2 x 2 image needs", "got 3"],
        );
        expect(
            luma8(texels.as_ptr(), 0, 0, 2, 1.0, &mut d),
            MwStatus::HeightMap,
            &["zero size"],
        );
        // NaN or infinite parameters, as in the other constructors.
        expect(
            luma8(texels.as_ptr(), 4, 2, 2, f32::NAN, &mut d),
            MwStatus::NonFinite,
            &["mw_displacement_height_map_luma8: amplitude is not finite: NaN"],
        );
        expect(
            mw_displacement_height_map_luma8(texels.as_ptr(), 4, 2, 2, 1.0, f32::INFINITY, &mut d),
            MwStatus::NonFinite,
            &["offset is not finite: inf"],
        );
        // A count no buffer can have: rejected before anything is read.
        expect(
            luma8(texels.as_ptr(), usize::MAX, 2, 2, 1.0, &mut d),
            MwStatus::InvalidArgument,
            &["more than memory can"],
        );
        expect(
            luma8(texels.as_ptr(), 4, u32::MAX, u32::MAX, 1.0, &mut d),
            MwStatus::HeightMap,
            &["got 4"],
        );
        assert!(d.is_null());
        expect_ok(luma8(texels.as_ptr(), 4, 2, 2, 1.0, &mut d));
        mw_displacement_free(d);

        let luma16 = |t: *const u16, n: usize, out| {
            mw_displacement_height_map_luma16(t, n, 2, 2, 1.0, 0.0, out)
        };
        expect(
            luma16(wide.as_ptr(), 4, null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            luma16(null(), 4, &mut d),
            MwStatus::NullPointer,
            &["texels is NULL"],
        );
        expect(
            luma16(wide.as_ptr(), 5, &mut d),
            MwStatus::HeightMap,
            &["got 5"],
        );
        expect(
            mw_displacement_height_map_luma16(wide.as_ptr(), 4, 2, 2, f32::NAN, 0.0, &mut d),
            MwStatus::NonFinite,
            &["mw_displacement_height_map_luma16: amplitude is not finite"],
        );
        expect(
            mw_displacement_height_map_luma16(wide.as_ptr(), 4, 2, 2, 1.0, -f32::INFINITY, &mut d),
            MwStatus::NonFinite,
            &["offset is not finite: -inf"],
        );
        let odd = (wide.as_ptr() as *const u8).wrapping_add(1) as *const u16;
        expect(
            luma16(odd, 4, &mut d),
            MwStatus::InvalidArgument,
            &["texels is not aligned"],
        );
        expect(
            luma16(wide.as_ptr(), usize::MAX / 2 + 1, &mut d),
            MwStatus::InvalidArgument,
            &["more than memory can"],
        );
        assert!(d.is_null());
        expect_ok(luma16(wide.as_ptr(), 4, &mut d));
        mw_displacement_free(d);

        let dir = std::env::temp_dir().join(format!("microwalk-capi-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str| CString::new(dir.join(name).to_str().unwrap()).unwrap();
        let open = |path: *const std::ffi::c_char, out| {
            mw_displacement_height_map_file(path, 1.0, 0.0, out)
        };
        let gray = file("gray.png");
        image::GrayImage::from_raw(2, 2, texels.to_vec())
            .unwrap()
            .save(dir.join("gray.png"))
            .unwrap();
        expect(
            open(gray.as_ptr(), null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            open(null(), &mut d),
            MwStatus::NullPointer,
            &["path is NULL"],
        );
        // A valid PNG with a NaN or infinite parameter.
        expect(
            mw_displacement_height_map_file(gray.as_ptr(), f32::NAN, 0.0, &mut d),
            MwStatus::NonFinite,
            &["mw_displacement_height_map_file: amplitude is not finite"],
        );
        expect(
            mw_displacement_height_map_file(gray.as_ptr(), 1.0, f32::INFINITY, &mut d),
            MwStatus::NonFinite,
            &["offset is not finite"],
        );
        expect(
            open(file("missing.png").as_ptr(), &mut d),
            MwStatus::HeightMap,
            &["missing.png", "cannot read file"],
        );
        image::RgbImage::new(2, 2)
            .save(dir.join("rgb.png"))
            .unwrap();
        expect(
            open(file("rgb.png").as_ptr(), &mut d),
            MwStatus::HeightMap,
            &["not a grayscale image"],
        );
        std::fs::write(dir.join("junk.png"), b"not a png").unwrap();
        expect(
            open(file("junk.png").as_ptr(), &mut d),
            MwStatus::HeightMap,
            &["junk.png"],
        );
        assert!(d.is_null());
        expect_ok(open(gray.as_ptr(), &mut d));
        mw_displacement_free(d);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

static FREED: AtomicUsize = AtomicUsize::new(0);

unsafe extern "C" fn flat(
    _user: *mut c_void,
    _prim: c_uint,
    _u: f32,
    _v: f32,
    _p: *const f32,
) -> f32 {
    0.0
}

unsafe extern "C" fn flat_lanes(
    _user: *mut c_void,
    _prim: c_uint,
    count: c_uint,
    _u: *const f32,
    _v: *const f32,
    _p: *const f32,
    out: *mut f32,
) {
    // SAFETY: the header's contract: `out` has room for 8, `count` is at most 8.
    unsafe { std::slice::from_raw_parts_mut(out, count as usize) }.fill(0.0);
}

unsafe extern "C" fn count_free(user: *mut c_void) {
    assert_eq!(user as usize, 0xC0FFEE);
    FREED.fetch_add(1, Ordering::SeqCst);
}

#[test]
fn callback_displacements_reject_bad_arguments_and_free_user_once() {
    let mut d = null_mut();
    let user = 0xC0FFEE as *mut c_void;
    let bounds = [-0.1f32, 0.1, -0.2, 0.2];
    unsafe {
        let cb = |h, b: *const f32, n: usize, out| {
            mw_displacement_callback(h, b, n, user, Some(count_free), out)
        };
        expect(
            cb(Some(flat), bounds.as_ptr(), 2, null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            cb(None, bounds.as_ptr(), 2, &mut d),
            MwStatus::NullPointer,
            &["height is NULL"],
        );
        expect(
            cb(Some(flat), null(), 2, &mut d),
            MwStatus::NullPointer,
            &["bounds is NULL"],
        );
        expect(
            cb(Some(flat), bounds.as_ptr(), 0, &mut d),
            MwStatus::EmptyMesh,
            &["triangle_count is 0"],
        );
        let nan = [0.0f32, 0.1, f32::NAN, 0.2];
        expect(
            cb(Some(flat), nan.as_ptr(), 2, &mut d),
            MwStatus::InvalidBounds,
            &["triangle 1", "NaN"],
        );
        let inverted = [0.2f32, 0.1];
        expect(
            cb(Some(flat), inverted.as_ptr(), 1, &mut d),
            MwStatus::InvalidBounds,
            &["triangle 0", "[0.2, 0.1]"],
        );
        let infinite = [f32::NEG_INFINITY, 0.1];
        expect(
            cb(Some(flat), infinite.as_ptr(), 1, &mut d),
            MwStatus::InvalidBounds,
            &["inf"],
        );
        expect(
            cb(Some(flat), bounds.as_ptr(), usize::MAX, &mut d),
            MwStatus::InvalidArgument,
            &["too large"],
        );
        expect(
            cb(Some(flat), bounds.as_ptr(), usize::MAX / 4, &mut d),
            MwStatus::InvalidArgument,
            &["more than memory can"],
        );
        expect(
            cb(Some(flat), misaligned(&bounds), 1, &mut d),
            MwStatus::InvalidArgument,
            &["bounds is not aligned"],
        );
        assert!(d.is_null());
        // Failed calls did not take ownership of `user`.
        assert_eq!(FREED.load(Ordering::SeqCst), 0);

        // A mesh needs bounds for exactly its triangles.
        expect_ok(cb(Some(flat), bounds.as_ptr(), 2, &mut d));
        let (status, mesh) = new_mesh(&POSITIONS, &NORMALS, &INDICES, 4, d);
        expect(
            status,
            MwStatus::InvalidArgument,
            &["bounds for 2 triangles but the mesh has 1"],
        );
        assert!(mesh.is_null());
        mw_displacement_free(d);
        assert_eq!(FREED.load(Ordering::SeqCst), 1);

        // The mesh keeps the displacement (and `user`) alive after the handle is freed.
        expect_ok(cb(Some(flat), bounds.as_ptr(), 1, &mut d));
        let (status, mesh) = new_mesh(&POSITIONS, &NORMALS, &INDICES, 4, d);
        expect_ok(status);
        mw_displacement_free(d);
        assert_eq!(FREED.load(Ordering::SeqCst), 1);
        mw_mesh_free(mesh);
        assert_eq!(FREED.load(Ordering::SeqCst), 2);
    }
}

#[test]
fn mesh_new_rejects_bad_arguments() {
    let d = constant(0.05);
    let mut mesh = std::ptr::dangling_mut::<MwMesh>();
    let (p, n, i) = (POSITIONS.as_ptr(), NORMALS.as_ptr(), INDICES.as_ptr());
    unsafe {
        let call = |p, n, uv, vc, i, tc, res, d, out| mw_mesh_new(p, n, uv, vc, i, tc, res, d, out);
        expect(
            call(p, n, null(), 3, i, 1, 4, d, null_mut()),
            MwStatus::NullPointer,
            &["out"],
        );
        expect(
            call(p, n, null(), 3, i, 1, 4, null(), &mut mesh),
            MwStatus::NullPointer,
            &["displacement is NULL"],
        );
        assert!(mesh.is_null());
        expect(
            call(null(), n, null(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::NullPointer,
            &["positions is NULL"],
        );
        expect(
            call(p, null(), null(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::NullPointer,
            &["normals is NULL"],
        );
        expect(
            call(p, n, null(), 3, null(), 1, 4, d, &mut mesh),
            MwStatus::NullPointer,
            &["indices is NULL"],
        );
        expect(
            call(misaligned(&POSITIONS), n, null(), 2, i, 1, 4, d, &mut mesh),
            MwStatus::InvalidArgument,
            &["positions is not aligned"],
        );
        expect(
            call(p, n, null(), usize::MAX, i, 1, 4, d, &mut mesh),
            MwStatus::InvalidArgument,
            &["vertex_count", "too large"],
        );
        expect(
            call(p, n, null(), usize::MAX / 8, i, 1, 4, d, &mut mesh),
            MwStatus::InvalidArgument,
            &["positions would hold"],
        );
        expect(
            call(p, n, null(), 3, i, usize::MAX, 4, d, &mut mesh),
            MwStatus::InvalidArgument,
            &["triangle_count", "too large"],
        );
        expect(
            call(p, n, null(), 0, i, 1, 4, d, &mut mesh),
            MwStatus::EmptyMesh,
            &["vertices"],
        );
        expect(
            call(p, n, null(), 3, i, 0, 4, d, &mut mesh),
            MwStatus::EmptyMesh,
            &["triangles"],
        );

        // NaN (and infinite) data, named by array and index.
        let mut bad = POSITIONS;
        bad[4] = f32::NAN;
        expect(
            call(bad.as_ptr(), n, null(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::NonFinite,
            &["position 1 is not finite"],
        );
        let mut bad = NORMALS;
        bad[8] = f32::INFINITY;
        expect(
            call(p, bad.as_ptr(), null(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::NonFinite,
            &["normal 2 is not finite"],
        );
        let mut bad = UVS;
        bad[1] = f32::NAN;
        expect(
            call(p, n, bad.as_ptr(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::NonFinite,
            &["uv 0 is not finite"],
        );

        // Out-of-range indices.
        let bad = [0u32, 1, 7];
        expect(
            call(p, n, null(), 3, bad.as_ptr(), 1, 4, d, &mut mesh),
            MwStatus::IndexOutOfRange,
            &["triangle 0 refers to vertex 7, but the mesh has 3 vertices"],
        );
        let bad = [0u32, 1, u32::MAX];
        expect(
            call(p, n, null(), 3, bad.as_ptr(), 1, 4, d, &mut mesh),
            MwStatus::IndexOutOfRange,
            &["4294967295"],
        );

        // Degenerate geometry, resolution, folding shells.
        let bad = [0u32, 1, 1];
        expect(
            call(p, n, null(), 3, bad.as_ptr(), 1, 4, d, &mut mesh),
            MwStatus::ZeroAreaTriangle,
            &["triangle 0 has zero area"],
        );
        let mut bad = NORMALS;
        bad[5] = 0.0;
        expect(
            call(p, bad.as_ptr(), null(), 3, i, 1, 4, d, &mut mesh),
            MwStatus::ZeroNormal,
            &["vertex normal 1"],
        );
        for res in [0, 32769, u32::MAX] {
            expect(
                call(p, n, null(), 3, i, 1, res, d, &mut mesh),
                MwStatus::Resolution,
                &["out of range (1 to 32768)"],
            );
        }
        // A normal pointing inwards is traced (by the general route), not refused.
        let mut inwards = NORMALS;
        inwards[8] = -1.0;
        expect_ok(call(p, inwards.as_ptr(), null(), 3, i, 1, 4, d, &mut mesh));
        mw_mesh_free(mesh);
        mesh = null_mut();

        expect_ok(call(p, n, UVS.as_ptr(), 3, i, 1, 32768, d, &mut mesh));
        mw_mesh_free(mesh);
        mw_mesh_free(null_mut());
        mw_displacement_free(d);
    }
}

#[test]
fn geometry_functions_reject_bad_arguments_and_foreign_handles() {
    let device = Device::new().unwrap();
    let mut scene = Scene::new(&device).unwrap();
    let mesh = good_mesh();
    unsafe {
        let mut id: c_uint = 0;
        expect(
            mw_mesh_attach(null(), scene.as_raw(), &mut id),
            MwStatus::NullPointer,
            &["mw_mesh_attach: mesh is NULL"],
        );
        assert_eq!(id, ffi::RTC_INVALID_GEOMETRY_ID);
        id = 0;
        expect(
            mw_mesh_attach(mesh, null_mut(), &mut id),
            MwStatus::NullPointer,
            &["scene is NULL"],
        );
        assert_eq!(id, ffi::RTC_INVALID_GEOMETRY_ID);
        expect(
            mw_mesh_attach(mesh, scene.as_raw(), null_mut()),
            MwStatus::NullPointer,
            &["out_geom_id is NULL"],
        );

        expect(
            mw_detach(null_mut(), 0),
            MwStatus::NullPointer,
            &["mw_detach: scene is NULL"],
        );
        expect(
            mw_detach(scene.as_raw(), 0),
            MwStatus::InvalidArgument,
            &["no geometry was attached", "as geomID 0"],
        );

        // A geometry the scene holds that microwalk did not attach is left alone.
        let plain = scene
            .attach({
                let mut g = Geometry::new(&device, GeometryKind::Triangle).unwrap();
                g.set_vertices(&[glam::Vec3::ZERO, glam::Vec3::X, glam::Vec3::Y])
                    .unwrap();
                g.set_triangles(&[[0, 1, 2]]).unwrap();
                g
            })
            .unwrap();
        expect(
            mw_detach(scene.as_raw(), plain),
            MwStatus::InvalidArgument,
            &["no geometry"],
        );
        let plain_raw = scene.geometry(plain).unwrap().as_raw();
        expect(
            mw_geometry_release(plain_raw),
            MwStatus::InvalidArgument,
            &["was not made by new_geometry"],
        );

        expect_ok(mw_mesh_attach(mesh, scene.as_raw(), &mut id));
        assert_ne!(id, plain);
        // An attached geometry is given back with mw_detach, not mw_geometry_release.
        let attached = ffi::rtcGetGeometry(scene.as_raw(), id);
        expect(
            mw_geometry_release(attached),
            MwStatus::InvalidArgument,
            &["mw_detach", "detach"],
        );
        expect(
            mw_detach(scene.as_raw(), id + 1),
            MwStatus::InvalidArgument,
            &["no geometry was attached"],
        );
        expect_ok(mw_detach(scene.as_raw(), id));
        expect(
            mw_detach(scene.as_raw(), id),
            MwStatus::InvalidArgument,
            &["detached already"],
        );
        scene.commit().unwrap();

        let mut g = 1usize as ffi::RTCGeometry;
        expect(
            mw_mesh_new_geometry(null(), device.as_raw(), &mut g),
            MwStatus::NullPointer,
            &["mw_mesh_new_geometry: mesh is NULL"],
        );
        assert!(g.is_null());
        expect(
            mw_mesh_new_geometry(mesh, null_mut(), &mut g),
            MwStatus::NullPointer,
            &["device is NULL"],
        );
        expect(
            mw_mesh_new_geometry(mesh, device.as_raw(), null_mut()),
            MwStatus::NullPointer,
            &["out is NULL"],
        );
        expect(
            mw_geometry_release(null_mut()),
            MwStatus::NullPointer,
            &["mw_geometry_release: geometry is NULL"],
        );
        expect_ok(mw_mesh_new_geometry(mesh, device.as_raw(), &mut g));
        assert!(!g.is_null());
        expect_ok(mw_geometry_release(g));
        expect(
            mw_geometry_release(g),
            MwStatus::InvalidArgument,
            &["released already"],
        );

        // The plain geometry was not touched: the scene still traces it.
        let hit = scene.intersect1(&microwalk::embree::Ray::new(
            glam::Vec3::new(0.2, 0.2, 1.0),
            -glam::Vec3::Z,
        ));
        assert_eq!(hit.map(|h| h.geom_id), Some(plain));
        mw_mesh_free(mesh);
    }
}

#[test]
fn hit_queries_reject_bad_arguments() {
    let mesh = good_mesh();
    let mut info = MwHitInfo {
        i: 9,
        ..Default::default()
    };
    let mut vertices = [7.0f32; 9];
    unsafe {
        expect(
            mw_mesh_hit(null(), 0, 0.2, 0.2, &mut info),
            MwStatus::NullPointer,
            &["mw_mesh_hit: mesh is NULL"],
        );
        assert_eq!(info, MwHitInfo::default());
        expect(
            mw_mesh_hit(mesh, 0, 0.2, 0.2, null_mut()),
            MwStatus::NullPointer,
            &["out is NULL"],
        );
        expect(
            mw_mesh_hit(mesh, 1, 0.2, 0.2, &mut info),
            MwStatus::IndexOutOfRange,
            &["prim 1 is out of range: the mesh has 1 triangles"],
        );
        expect(
            mw_mesh_hit(mesh, u32::MAX, 0.2, 0.2, &mut info),
            MwStatus::IndexOutOfRange,
            &[],
        );
        expect(
            mw_mesh_hit(mesh, 0, f32::NAN, 0.2, &mut info),
            MwStatus::NonFinite,
            &["u and v"],
        );
        expect(
            mw_mesh_hit(mesh, 0, 0.2, f32::INFINITY, &mut info),
            MwStatus::NonFinite,
            &["inf"],
        );
        // Slightly outside the triangle: clamped, not an error.
        expect_ok(mw_mesh_hit(mesh, 0, -1e-7, 1.0 + 1e-7, &mut info));
        assert!(info.index < 16);
        // Far outside (finite): clamped too, whatever the hit that produced it.
        for (u, v) in [(1e30, -1e30), (f32::MAX, f32::MAX), (-f32::MAX, 0.5)] {
            expect_ok(mw_mesh_hit(mesh, 0, u, v, &mut info));
            assert!(info.index < 16);
        }

        expect(
            mw_mesh_microtriangle(null(), 0, 0, vertices.as_mut_ptr()),
            MwStatus::NullPointer,
            &["mw_mesh_microtriangle: mesh is NULL"],
        );
        assert_eq!(vertices, [0.0; 9]);
        expect(
            mw_mesh_microtriangle(mesh, 0, 0, null_mut()),
            MwStatus::NullPointer,
            &["out_vertices is NULL"],
        );
        expect(
            mw_mesh_microtriangle(mesh, 3, 0, vertices.as_mut_ptr()),
            MwStatus::IndexOutOfRange,
            &["prim 3"],
        );
        expect(
            mw_mesh_microtriangle(mesh, 0, 16, vertices.as_mut_ptr()),
            MwStatus::IndexOutOfRange,
            &["microtriangle index 16 is out of range: with N = 4 a triangle has 16"],
        );
        expect(
            mw_mesh_microtriangle(mesh, 0, u32::MAX, vertices.as_mut_ptr()),
            MwStatus::IndexOutOfRange,
            &[],
        );
        let mut buf = [0.0f32; 10];
        let odd = (buf.as_mut_ptr() as *mut u8).wrapping_add(1) as *mut f32;
        expect(
            mw_mesh_microtriangle(mesh, 0, 0, odd),
            MwStatus::InvalidArgument,
            &["not aligned"],
        );
        expect_ok(mw_mesh_microtriangle(mesh, 0, 15, vertices.as_mut_ptr()));
        mw_mesh_free(mesh);
    }
}

#[test]
fn stats_reject_bad_arguments_and_zero_their_output() {
    let mesh = good_mesh();
    let mut stats = MwRouteStats {
        walk: 9,
        ..Default::default()
    };
    let mut cache = MwCacheStats {
        hits: 9,
        ..Default::default()
    };
    let mut buf = [0u64; 8];
    unsafe {
        expect(
            mw_mesh_stats(null(), &mut stats),
            MwStatus::NullPointer,
            &["mw_mesh_stats: mesh is NULL"],
        );
        assert_eq!(stats, MwRouteStats::default());
        expect(
            mw_mesh_stats(mesh, null_mut()),
            MwStatus::NullPointer,
            &["mw_mesh_stats: out is NULL"],
        );
        expect(
            mw_mesh_stats(mesh, misaligned_out(buf.as_mut_ptr())),
            MwStatus::InvalidArgument,
            &["mw_mesh_stats: out is not aligned"],
        );
        expect_ok(mw_mesh_stats(mesh, &mut stats));
        assert_eq!((stats.triangles, stats.walk, stats.general), (1, 1, 0));
        expect(
            mw_mesh_cache_stats(null(), &mut cache),
            MwStatus::NullPointer,
            &["mw_mesh_cache_stats: mesh is NULL"],
        );
        assert_eq!(cache, MwCacheStats::default());
        expect(
            mw_mesh_cache_stats(mesh, null_mut()),
            MwStatus::NullPointer,
            &["mw_mesh_cache_stats: out is NULL"],
        );
        expect(
            mw_mesh_cache_stats(mesh, misaligned_out(buf.as_mut_ptr())),
            MwStatus::InvalidArgument,
            &["mw_mesh_cache_stats: out is not aligned"],
        );
        assert_eq!(buf, [0; 8], "a misaligned output is not written");
        expect_ok(mw_mesh_cache_stats(mesh, &mut cache));
        // Nothing traced yet: no lookups.
        assert_eq!((cache.hits, cache.misses), (0, 0));
        mw_mesh_free(mesh);
    }
}

#[test]
fn mesh_options_reject_bad_arguments() {
    let d = constant(0.1);
    let good = MwMeshOptions {
        size: std::mem::size_of::<MwMeshOptions>(),
        n: 12,
        patches_per_side: 4,
        hierarchy: 0,
        reserved: 0,
        cache_bytes: 0,
    };
    let with = |o: *const MwMeshOptions| {
        let mut mesh = std::ptr::dangling_mut::<MwMesh>();
        // SAFETY: the arrays hold 3 vertices and 1 triangle; `o` is NULL or readable.
        let status = unsafe {
            mw_mesh_new_with_options(
                POSITIONS.as_ptr(),
                NORMALS.as_ptr(),
                null(),
                3,
                INDICES.as_ptr(),
                1,
                o,
                d,
                &mut mesh,
            )
        };
        (status, mesh)
    };
    let (status, mesh) = with(&good);
    expect_ok(status);
    // SAFETY: the mesh this call made.
    unsafe { mw_mesh_free(mesh) };
    // Every cache limit is valid: none, small, default, above usize::MAX on 32-bit targets.
    for cache_bytes in [
        0,
        1,
        4096,
        1 << 40,
        MW_CACHE_BYTES_DEFAULT - 1,
        MW_CACHE_BYTES_DEFAULT,
    ] {
        let (status, mesh) = with(&MwMeshOptions {
            cache_bytes,
            ..good
        });
        expect_ok(status);
        // SAFETY: the mesh this call made.
        unsafe { mw_mesh_free(mesh) };
    }
    let cases: [(MwMeshOptions, MwStatus, &str); 7] = [
        (
            MwMeshOptions { size: 8, ..good },
            MwStatus::InvalidArgument,
            "options->size is 8, not sizeof(mw_mesh_options)",
        ),
        (
            MwMeshOptions {
                size: usize::MAX,
                ..good
            },
            MwStatus::InvalidArgument,
            "options->size",
        ),
        (
            MwMeshOptions {
                hierarchy: 2,
                ..good
            },
            MwStatus::InvalidArgument,
            "options->hierarchy is 2, not 0 or 1",
        ),
        (
            MwMeshOptions {
                reserved: 7,
                ..good
            },
            MwStatus::InvalidArgument,
            "options->reserved is 7, not 0",
        ),
        (
            MwMeshOptions {
                patches_per_side: 5,
                ..good
            },
            MwStatus::InvalidArgument,
            "5 patches a side do not divide the grid resolution N = 12",
        ),
        (
            MwMeshOptions { n: 0, ..good },
            MwStatus::Resolution,
            "N = 0",
        ),
        (
            MwMeshOptions { n: 40000, ..good },
            MwStatus::Resolution,
            "40000",
        ),
    ];
    for (options, code, words) in cases {
        let (status, mesh) = with(&options);
        expect(status, code, &["mw_mesh_new_with_options: ", words]);
        assert!(mesh.is_null(), "{options:?}");
    }
    let (status, mesh) = with(null());
    expect(status, MwStatus::NullPointer, &["options is NULL"]);
    assert!(mesh.is_null());
    let mut buf = [0u64; 4];
    let (status, mesh) = with(misaligned_out(buf.as_mut_ptr()));
    expect(
        status,
        MwStatus::InvalidArgument,
        &["options is not aligned"],
    );
    assert!(mesh.is_null());
    // SAFETY: a live handle, freed once.
    unsafe { mw_displacement_free(d) };
}

#[test]
fn shading_rejects_bad_arguments() {
    let mesh = good_mesh();
    let mut shader = std::ptr::dangling_mut::<MwShader>();
    let filled = MwShading {
        point: [7.0; 3],
        index: 9,
        ..Default::default()
    };
    let mut out = filled;
    unsafe {
        expect(
            mw_shader_new(null(), &mut shader),
            MwStatus::NullPointer,
            &["mw_shader_new: mesh is NULL"],
        );
        assert!(shader.is_null());
        expect(
            mw_shader_new(mesh, null_mut()),
            MwStatus::NullPointer,
            &["mw_shader_new: out is NULL"],
        );
        expect_ok(mw_shader_new(mesh, &mut shader));
        // The shader keeps its own share of the mesh.
        mw_mesh_free(mesh);
        expect(
            mw_shader_shade(null(), 0, 0.2, 0.2, &mut out),
            MwStatus::NullPointer,
            &["mw_shader_shade: shader is NULL"],
        );
        assert_eq!(out, MwShading::default(), "not zeroed on failure");
        expect(
            mw_shader_shade(shader, 0, 0.2, 0.2, null_mut()),
            MwStatus::NullPointer,
            &["out is NULL"],
        );
        for prim in [1, u32::MAX] {
            out = filled;
            expect(
                mw_shader_shade(shader, prim, 0.2, 0.2, &mut out),
                MwStatus::IndexOutOfRange,
                &[&format!(
                    "prim {prim} is out of range: the mesh has 1 triangles"
                )],
            );
            assert_eq!(out, MwShading::default());
        }
        for (u, v) in [
            (f32::NAN, 0.2),
            (0.2, f32::INFINITY),
            (f32::NEG_INFINITY, 0.0),
        ] {
            out = filled;
            expect(
                mw_shader_shade(shader, 0, u, v, &mut out),
                MwStatus::NonFinite,
                &["u and v are not both finite"],
            );
            assert_eq!(out, MwShading::default());
        }
        let mut buf = [0u64; 20];
        expect(
            mw_shader_shade(shader, 0, 0.2, 0.2, misaligned_out(buf.as_mut_ptr())),
            MwStatus::InvalidArgument,
            &["out is not aligned"],
        );
        // Outside the triangle (finite): clamped, not an error.
        for (u, v) in [
            (-1e-7, 1.0 + 1e-7),
            (1e30, -1e30),
            (f32::MAX, f32::MAX),
            (-f32::MAX, 0.5),
        ] {
            expect_ok(mw_shader_shade(shader, 0, u, v, &mut out));
            assert!(out.index < 16, "{u} {v}: {out:?}");
            assert!(out.normal.iter().all(|c| c.is_finite()), "{out:?}");
        }
        // A flat triangle with normals +z, displaced by a constant: the normal is +z.
        expect_ok(mw_shader_shade(shader, 0, 0.2, 0.3, &mut out));
        assert_eq!(out.normal, [0.0, 0.0, 1.0]);
        assert_eq!(out.tangents, MW_TANGENTS_FRAME, "the mesh has no uv");
        mw_shader_free(shader);
    }
}

// ---------------------------------------------------------------------------------------------
// The header's contract, function by function
// ---------------------------------------------------------------------------------------------

const PLANTED: &str = "mw_displacement_fbm: octaves = 99 is out of range (0 to 64)";

/// Leaves another call's failure as this thread's error text.
fn plant_error() {
    let mut d = null_mut();
    // SAFETY: `d` is writable.
    let status = unsafe { mw_displacement_fbm(1.0, 1.0, 99, 2.0, 0.5, 0, &mut d) };
    assert_eq!(
        (status, last_error().as_str()),
        (MwStatus::InvalidArgument, PLANTED)
    );
}

/// Runs `call` on top of a planted error: its status and the error text right after it.
fn probe(call: impl FnOnce() -> MwStatus) -> (MwStatus, String) {
    plant_error();
    let status = call();
    (status, last_error())
}

/// An output pointer one byte off its alignment.
fn misaligned_out<T>(buf: *mut u64) -> *mut T {
    (buf as *mut u8).wrapping_add(1) as *mut T
}

/// Leaves an error of the caller's own Embree calls unread on `device`.
fn leave_embree_error(device: &Device) {
    // SAFETY: a query on a live device; an unknown property only records an error.
    unsafe { ffi::rtcGetDeviceProperty(device.as_raw(), 0x7777_7777 as ffi::RTCDeviceProperty) };
}

type Keeper<'a> = (&'static str, Box<dyn FnMut() + 'a>);

type Case<'a> = (
    &'static str,
    MwStatus,
    Box<dyn FnMut() -> (MwStatus, String) + 'a>,
);

#[test]
fn every_documented_code_comes_back_and_the_last_error_follows_the_rule() {
    use MwStatus::*;
    let device = Device::new().unwrap();
    let scene = Scene::new(&device).unwrap();
    let (dev, sc) = (device.as_raw(), scene.as_raw());
    let mesh = good_mesh();
    let d = constant(0.1);
    let axis = [1.0f32, 0.0, 0.0];
    let texels = [0u8, 64, 128, 255];
    let wide = [0u16, 1000, 40000, 65535];
    let bounds = [-0.1f32, 0.1];
    let (p, n, i) = (POSITIONS.as_ptr(), NORMALS.as_ptr(), INDICES.as_ptr());
    let dir = std::env::temp_dir().join(format!("microwalk-contract-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    image::GrayImage::from_raw(2, 2, texels.to_vec())
        .unwrap()
        .save(dir.join("gray.png"))
        .unwrap();
    let png = CString::new(dir.join("gray.png").to_str().unwrap()).unwrap();
    let missing = CString::new(dir.join("missing.png").to_str().unwrap()).unwrap();
    // A height map whose top value, offset + amplitude, overflows to infinity.
    let overflowing = {
        let mut h = null_mut();
        let top = [255u8];
        expect_ok(unsafe {
            mw_displacement_height_map_luma8(top.as_ptr(), 1, 1, 1, f32::MAX, f32::MAX, &mut h)
        });
        h
    };

    /// A displacement constructor's outcome; the handle it made (if any) is freed.
    fn made(call: impl FnOnce(*mut *mut MwDisplacement) -> MwStatus) -> (MwStatus, String) {
        let mut out = null_mut();
        let r = probe(|| call(&mut out));
        // SAFETY: NULL or a live handle of this call.
        unsafe { mw_displacement_free(out) };
        r
    }
    let new_mesh_with = |p: *const f32,
                         n: *const f32,
                         uv: *const f32,
                         vc: usize,
                         i: *const u32,
                         tc: usize,
                         res: u32,
                         d: *const MwDisplacement| {
        let mut out = null_mut();
        // SAFETY: the arrays hold what the counts say (or the call rejects them unread).
        let r = probe(|| unsafe { mw_mesh_new(p, n, uv, vc, i, tc, res, d, &mut out) });
        // SAFETY: NULL or the mesh this call made.
        unsafe { mw_mesh_free(out) };
        r
    };
    let with_options = |p: *const f32,
                        n: *const f32,
                        vc: usize,
                        i: *const u32,
                        tc: usize,
                        o: *const MwMeshOptions,
                        d: *const MwDisplacement| {
        let mut out = null_mut();
        // SAFETY: the arrays hold what the counts say (or the call rejects them unread).
        let r = probe(|| unsafe {
            mw_mesh_new_with_options(p, n, UVS.as_ptr(), vc, i, tc, o, d, &mut out)
        });
        // SAFETY: NULL or the mesh this call made.
        unsafe { mw_mesh_free(out) };
        r
    };
    let options = |n: u32, patches: u32, hierarchy: u32| MwMeshOptions {
        size: std::mem::size_of::<MwMeshOptions>(),
        n,
        patches_per_side: patches,
        hierarchy,
        reserved: 0,
        cache_bytes: MW_CACHE_BYTES_DEFAULT,
    };
    let (opt4, opt0, opt_bad_patches) = (options(4, 2, 0), options(0, 0, 1), options(4, 3, 1));
    let (opt4, opt0, opt_bad_patches) =
        (&raw const opt4, &raw const opt0, &raw const opt_bad_patches);
    let mut opt_buf = [0u64; 4];
    let opt_misaligned: *const MwMeshOptions = misaligned_out(opt_buf.as_mut_ptr());
    let shader = {
        let mut s = null_mut();
        // SAFETY: a live mesh.
        expect_ok(unsafe { mw_shader_new(mesh, &mut s) });
        s
    };
    let mut shading = MwShading::default();
    let shading = &raw mut shading;
    let attach = || {
        let mut id = 0;
        // SAFETY: live handles.
        expect_ok(unsafe { mw_mesh_attach(mesh, sc, &mut id) });
        id
    };
    let new_geometry = || {
        let mut g = null_mut();
        // SAFETY: live handles.
        expect_ok(unsafe { mw_mesh_new_geometry(mesh, dev, &mut g) });
        g
    };
    let zero_normal = {
        let mut bad = NORMALS;
        bad[5] = 0.0;
        bad
    };
    let nan_position = {
        let mut bad = POSITIONS;
        bad[4] = f32::NAN;
        bad
    };
    let (bad_index, flat_triangle) = ([0u32, 1, 7], [0u32, 1, 1]);
    let inverted = [0.2f32, 0.1];
    let mut info = MwHitInfo::default();
    let info = &raw mut info;
    let mut vertices = [0.0f32; 9];
    let vertices = vertices.as_mut_ptr();
    let mut mesh_stats = MwRouteStats::default();
    let mesh_stats = &raw mut mesh_stats;
    let mut cache_stats = MwCacheStats::default();
    let cache_stats = &raw mut cache_stats;
    let mut buf = [0u64; 3];
    let buf = buf.as_mut_ptr();

    // SAFETY (every call below): the pointers are live handles, NULL, or arrays of the sizes
    // the counts give, except the deliberately misaligned ones, which are rejected unread.
    let mut cases: Vec<Case> = vec![
        (
            "mw_displacement_constant",
            Ok,
            Box::new(|| made(|o| unsafe { mw_displacement_constant(0.5, o) })),
        ),
        (
            "mw_displacement_constant",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_displacement_constant(0.5, null_mut()) })),
        ),
        (
            "mw_displacement_constant",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_displacement_constant(0.5, misaligned_out(buf)) })),
        ),
        (
            "mw_displacement_constant",
            NonFinite,
            Box::new(|| made(|o| unsafe { mw_displacement_constant(f32::NAN, o) })),
        ),
        (
            "mw_displacement_sine",
            Ok,
            Box::new(|| made(|o| unsafe { mw_displacement_sine(1.0, 2.0, axis.as_ptr(), o) })),
        ),
        (
            "mw_displacement_sine",
            NullPointer,
            Box::new(|| made(|o| unsafe { mw_displacement_sine(1.0, 2.0, null(), o) })),
        ),
        (
            "mw_displacement_sine",
            InvalidArgument,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_sine(1.0, 2.0, misaligned(&POSITIONS), o) })
            }),
        ),
        (
            "mw_displacement_sine",
            NonFinite,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_sine(1.0, f32::INFINITY, axis.as_ptr(), o) })
            }),
        ),
        (
            "mw_displacement_fbm",
            Ok,
            Box::new(|| made(|o| unsafe { mw_displacement_fbm(1.0, 1.0, 4, 2.0, 0.5, 1, o) })),
        ),
        (
            "mw_displacement_fbm",
            NullPointer,
            Box::new(|| {
                probe(|| unsafe { mw_displacement_fbm(1.0, 1.0, 4, 2.0, 0.5, 1, null_mut()) })
            }),
        ),
        (
            "mw_displacement_fbm",
            InvalidArgument,
            Box::new(|| made(|o| unsafe { mw_displacement_fbm(1.0, 1.0, 65, 2.0, 0.5, 1, o) })),
        ),
        (
            "mw_displacement_fbm",
            NonFinite,
            Box::new(|| made(|o| unsafe { mw_displacement_fbm(1.0, 1.0, 4, 2.0, f32::NAN, 1, o) })),
        ),
        (
            "mw_displacement_height_map_luma8",
            Ok,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma8(texels.as_ptr(), 4, 2, 2, 1.0, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma8",
            NullPointer,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_height_map_luma8(null(), 4, 2, 2, 1.0, 0.0, o) })
            }),
        ),
        (
            "mw_displacement_height_map_luma8",
            InvalidArgument,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma8(texels.as_ptr(), usize::MAX, 2, 2, 1.0, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma8",
            NonFinite,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma8(texels.as_ptr(), 4, 2, 2, f32::NAN, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma8",
            HeightMap,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma8(texels.as_ptr(), 3, 2, 2, 1.0, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma16",
            Ok,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma16(wide.as_ptr(), 4, 2, 2, 1.0, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma16",
            NullPointer,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_height_map_luma16(null(), 4, 2, 2, 1.0, 0.0, o) })
            }),
        ),
        (
            "mw_displacement_height_map_luma16",
            InvalidArgument,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma16(
                        (wide.as_ptr() as *const u8).wrapping_add(1) as *const u16,
                        2,
                        2,
                        1,
                        1.0,
                        0.0,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma16",
            NonFinite,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma16(wide.as_ptr(), 4, 2, 2, 1.0, f32::NAN, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_luma16",
            HeightMap,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_height_map_luma16(wide.as_ptr(), 4, 0, 4, 1.0, 0.0, o)
                })
            }),
        ),
        (
            "mw_displacement_height_map_file",
            Ok,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_height_map_file(png.as_ptr(), 1.0, 0.0, o) })
            }),
        ),
        (
            "mw_displacement_height_map_file",
            NullPointer,
            Box::new(|| made(|o| unsafe { mw_displacement_height_map_file(null(), 1.0, 0.0, o) })),
        ),
        (
            "mw_displacement_height_map_file",
            InvalidArgument,
            Box::new(|| {
                probe(|| unsafe {
                    mw_displacement_height_map_file(png.as_ptr(), 1.0, 0.0, misaligned_out(buf))
                })
            }),
        ),
        (
            "mw_displacement_height_map_file",
            NonFinite,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_height_map_file(png.as_ptr(), f32::NAN, 0.0, o) })
            }),
        ),
        (
            "mw_displacement_height_map_file",
            HeightMap,
            Box::new(|| {
                made(|o| unsafe { mw_displacement_height_map_file(missing.as_ptr(), 1.0, 0.0, o) })
            }),
        ),
        (
            "mw_displacement_callback",
            Ok,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback(Some(flat), bounds.as_ptr(), 1, null_mut(), None, o)
                })
            }),
        ),
        (
            "mw_displacement_callback",
            NullPointer,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback(None, bounds.as_ptr(), 1, null_mut(), None, o)
                })
            }),
        ),
        (
            "mw_displacement_callback",
            InvalidArgument,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback(
                        Some(flat),
                        misaligned(&bounds),
                        1,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_callback",
            EmptyMesh,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback(Some(flat), bounds.as_ptr(), 0, null_mut(), None, o)
                })
            }),
        ),
        (
            "mw_displacement_callback",
            InvalidBounds,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback(Some(flat), inverted.as_ptr(), 1, null_mut(), None, o)
                })
            }),
        ),
        (
            "mw_displacement_callback_lanes",
            Ok,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback_lanes(
                        Some(flat),
                        Some(flat_lanes),
                        bounds.as_ptr(),
                        1,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_callback_lanes",
            NullPointer,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback_lanes(
                        Some(flat),
                        None,
                        bounds.as_ptr(),
                        1,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_callback_lanes",
            InvalidArgument,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback_lanes(
                        Some(flat),
                        Some(flat_lanes),
                        misaligned(&bounds),
                        1,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_callback_lanes",
            EmptyMesh,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback_lanes(
                        Some(flat),
                        Some(flat_lanes),
                        bounds.as_ptr(),
                        0,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_displacement_callback_lanes",
            InvalidBounds,
            Box::new(|| {
                made(|o| unsafe {
                    mw_displacement_callback_lanes(
                        Some(flat),
                        Some(flat_lanes),
                        inverted.as_ptr(),
                        1,
                        null_mut(),
                        None,
                        o,
                    )
                })
            }),
        ),
        (
            "mw_mesh_new",
            Ok,
            Box::new(|| new_mesh_with(p, n, UVS.as_ptr(), 3, i, 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            NullPointer,
            Box::new(|| new_mesh_with(p, n, null(), 3, i, 1, 4, null())),
        ),
        (
            "mw_mesh_new",
            InvalidArgument,
            Box::new(|| new_mesh_with(misaligned(&POSITIONS), n, null(), 2, i, 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            NonFinite,
            Box::new(|| new_mesh_with(nan_position.as_ptr(), n, null(), 3, i, 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            IndexOutOfRange,
            Box::new(|| new_mesh_with(p, n, null(), 3, bad_index.as_ptr(), 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            EmptyMesh,
            Box::new(|| new_mesh_with(p, n, null(), 3, i, 0, 4, d)),
        ),
        (
            "mw_mesh_new",
            ZeroAreaTriangle,
            Box::new(|| new_mesh_with(p, n, null(), 3, flat_triangle.as_ptr(), 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            ZeroNormal,
            Box::new(|| new_mesh_with(p, zero_normal.as_ptr(), null(), 3, i, 1, 4, d)),
        ),
        (
            "mw_mesh_new",
            Resolution,
            Box::new(|| new_mesh_with(p, n, null(), 3, i, 1, 0, d)),
        ),
        (
            "mw_mesh_new",
            InvalidBounds,
            Box::new(|| new_mesh_with(p, n, null(), 3, i, 1, 4, overflowing)),
        ),
        (
            "mw_mesh_attach",
            Ok,
            Box::new(|| {
                let mut id = 0;
                let r = probe(|| unsafe { mw_mesh_attach(mesh, sc, &mut id) });
                expect_ok(unsafe { mw_detach(sc, id) });
                r
            }),
        ),
        (
            "mw_mesh_attach",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_attach(mesh, null_mut(), &mut 0) })),
        ),
        (
            "mw_mesh_attach",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_mesh_attach(mesh, sc, misaligned_out(buf)) })),
        ),
        (
            "mw_mesh_attach",
            Embree,
            Box::new(|| {
                leave_embree_error(&device);
                probe(|| unsafe { mw_mesh_attach(mesh, sc, &mut 0) })
            }),
        ),
        (
            "mw_detach",
            Ok,
            Box::new(|| {
                let id = attach();
                probe(|| unsafe { mw_detach(sc, id) })
            }),
        ),
        (
            "mw_detach",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_detach(null_mut(), 0) })),
        ),
        (
            "mw_detach",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_detach(sc, 12345) })),
        ),
        (
            "mw_detach",
            Embree,
            Box::new(|| {
                let id = attach();
                leave_embree_error(&device);
                let r = probe(|| unsafe { mw_detach(sc, id) });
                // The attachment was kept: it is given back now.
                expect_ok(unsafe { mw_detach(sc, id) });
                r
            }),
        ),
        (
            "mw_mesh_new_geometry",
            Ok,
            Box::new(|| {
                let mut g = null_mut();
                let r = probe(|| unsafe { mw_mesh_new_geometry(mesh, dev, &mut g) });
                expect_ok(unsafe { mw_geometry_release(g) });
                r
            }),
        ),
        (
            "mw_mesh_new_geometry",
            NullPointer,
            Box::new(|| {
                probe(|| unsafe { mw_mesh_new_geometry(mesh, null_mut(), &mut null_mut()) })
            }),
        ),
        (
            "mw_mesh_new_geometry",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_mesh_new_geometry(mesh, dev, misaligned_out(buf)) })),
        ),
        (
            "mw_mesh_new_geometry",
            Embree,
            Box::new(|| {
                leave_embree_error(&device);
                probe(|| unsafe { mw_mesh_new_geometry(mesh, dev, &mut null_mut()) })
            }),
        ),
        (
            "mw_geometry_release",
            Ok,
            Box::new(|| {
                let g = new_geometry();
                probe(|| unsafe { mw_geometry_release(g) })
            }),
        ),
        (
            "mw_geometry_release",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_geometry_release(null_mut()) })),
        ),
        (
            "mw_geometry_release",
            InvalidArgument,
            Box::new(|| {
                let g = new_geometry();
                expect_ok(unsafe { mw_geometry_release(g) });
                probe(|| unsafe { mw_geometry_release(g) })
            }),
        ),
        (
            "mw_mesh_hit",
            Ok,
            Box::new(|| probe(|| unsafe { mw_mesh_hit(mesh, 0, 0.2, 0.3, info) })),
        ),
        (
            "mw_mesh_hit",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_hit(null(), 0, 0.2, 0.3, info) })),
        ),
        (
            "mw_mesh_hit",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_mesh_hit(mesh, 0, 0.2, 0.3, misaligned_out(buf)) })),
        ),
        (
            "mw_mesh_hit",
            IndexOutOfRange,
            Box::new(|| probe(|| unsafe { mw_mesh_hit(mesh, 1, 0.2, 0.3, info) })),
        ),
        (
            "mw_mesh_hit",
            NonFinite,
            Box::new(|| probe(|| unsafe { mw_mesh_hit(mesh, 0, f32::NAN, 0.3, info) })),
        ),
        (
            "mw_mesh_new_with_options",
            Ok,
            Box::new(|| with_options(p, n, 3, i, 1, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            NullPointer,
            Box::new(|| with_options(p, n, 3, i, 1, null(), d)),
        ),
        (
            "mw_mesh_new_with_options",
            InvalidArgument,
            Box::new(|| with_options(p, n, 3, i, 1, opt_bad_patches, d)),
        ),
        (
            "mw_mesh_new_with_options",
            NonFinite,
            Box::new(|| with_options(nan_position.as_ptr(), n, 3, i, 1, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            IndexOutOfRange,
            Box::new(|| with_options(p, n, 3, bad_index.as_ptr(), 1, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            EmptyMesh,
            Box::new(|| with_options(p, n, 3, i, 0, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            ZeroAreaTriangle,
            Box::new(|| with_options(p, n, 3, flat_triangle.as_ptr(), 1, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            ZeroNormal,
            Box::new(|| with_options(p, zero_normal.as_ptr(), 3, i, 1, opt4, d)),
        ),
        (
            "mw_mesh_new_with_options",
            Resolution,
            Box::new(|| with_options(p, n, 3, i, 1, opt0, d)),
        ),
        (
            "mw_mesh_new_with_options",
            InvalidBounds,
            Box::new(|| with_options(p, n, 3, i, 1, opt4, overflowing)),
        ),
        (
            "mw_mesh_new_with_options",
            InvalidArgument,
            Box::new(|| with_options(p, n, 3, i, 1, opt_misaligned, d)),
        ),
        (
            "mw_mesh_stats",
            Ok,
            Box::new(|| probe(|| unsafe { mw_mesh_stats(mesh, mesh_stats) })),
        ),
        (
            "mw_mesh_stats",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_stats(null(), mesh_stats) })),
        ),
        (
            "mw_mesh_stats",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_stats(mesh, null_mut()) })),
        ),
        (
            "mw_mesh_stats",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_mesh_stats(mesh, misaligned_out(buf)) })),
        ),
        (
            "mw_mesh_cache_stats",
            Ok,
            Box::new(|| probe(|| unsafe { mw_mesh_cache_stats(mesh, cache_stats) })),
        ),
        (
            "mw_mesh_cache_stats",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_cache_stats(null(), cache_stats) })),
        ),
        (
            "mw_mesh_cache_stats",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_cache_stats(mesh, null_mut()) })),
        ),
        (
            "mw_mesh_cache_stats",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_mesh_cache_stats(mesh, misaligned_out(buf)) })),
        ),
        (
            "mw_shader_new",
            Ok,
            Box::new(|| {
                let mut s = null_mut();
                let r = probe(|| unsafe { mw_shader_new(mesh, &mut s) });
                unsafe { mw_shader_free(s) };
                r
            }),
        ),
        (
            "mw_shader_new",
            NullPointer,
            Box::new(|| {
                let mut s = null_mut();
                probe(|| unsafe { mw_shader_new(null(), &mut s) })
            }),
        ),
        (
            "mw_shader_new",
            InvalidArgument,
            Box::new(|| probe(|| unsafe { mw_shader_new(mesh, misaligned_out(buf)) })),
        ),
        (
            "mw_shader_shade",
            Ok,
            Box::new(|| probe(|| unsafe { mw_shader_shade(shader, 0, 0.2, 0.3, shading) })),
        ),
        (
            "mw_shader_shade",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_shader_shade(null(), 0, 0.2, 0.3, shading) })),
        ),
        (
            "mw_shader_shade",
            InvalidArgument,
            Box::new(|| {
                probe(|| unsafe { mw_shader_shade(shader, 0, 0.2, 0.3, misaligned_out(buf)) })
            }),
        ),
        (
            "mw_shader_shade",
            IndexOutOfRange,
            Box::new(|| probe(|| unsafe { mw_shader_shade(shader, 1, 0.2, 0.3, shading) })),
        ),
        (
            "mw_shader_shade",
            NonFinite,
            Box::new(|| {
                probe(|| unsafe { mw_shader_shade(shader, 0, 0.2, f32::INFINITY, shading) })
            }),
        ),
        (
            "mw_mesh_microtriangle",
            Ok,
            Box::new(|| probe(|| unsafe { mw_mesh_microtriangle(mesh, 0, 15, vertices) })),
        ),
        (
            "mw_mesh_microtriangle",
            NullPointer,
            Box::new(|| probe(|| unsafe { mw_mesh_microtriangle(mesh, 0, 15, null_mut()) })),
        ),
        (
            "mw_mesh_microtriangle",
            InvalidArgument,
            Box::new(|| {
                probe(|| unsafe { mw_mesh_microtriangle(mesh, 0, 15, misaligned_out(buf)) })
            }),
        ),
        (
            "mw_mesh_microtriangle",
            IndexOutOfRange,
            Box::new(|| probe(|| unsafe { mw_mesh_microtriangle(mesh, 0, 16, vertices) })),
        ),
    ];

    let docs = header_docs();
    let mut returned = BTreeSet::new();
    for (function, code, call) in &mut cases {
        let (status, text) = call();
        assert_eq!(status, *code, "{function}: {text:?}");
        assert!(
            documented_codes(function).contains(code),
            "{function} returned {code:?}, which the header does not list for it"
        );
        // Set on failure (naming the function), cleared on success.
        if *code == Ok {
            assert_eq!(
                text, "",
                "{function} succeeded but did not clear the error text"
            );
        } else {
            assert!(
                text.starts_with(&format!("{function}: ")),
                "{function} failed but left the error text {text:?}"
            );
        }
        assert_eq!(docs[*function].last_error, SETS, "{function}");
        returned.insert((function.to_string(), *code as i32));
    }
    // Every code listed for a function, MW_OK included, came back from some call.
    let listed: BTreeSet<(String, i32)> = docs
        .iter()
        .flat_map(|(f, doc)| doc.codes.iter().map(move |c| (f.clone(), *c as i32)))
        .collect();
    let never: Vec<_> = listed.difference(&returned).collect();
    assert!(never.is_empty(), "listed but never returned: {never:?}");
    let unlisted: Vec<_> = returned.difference(&listed).collect();
    assert!(unlisted.is_empty(), "returned but not listed: {unlisted:?}");

    // The functions without a status leave the error text alone, whatever they do.
    let mut keepers: Vec<Keeper> = vec![
        (
            "mw_last_error",
            Box::new(|| {
                let _ = mw_last_error();
            }),
        ),
        (
            "mw_status_name",
            Box::new(|| {
                let _ = mw_status_name(3);
                let _ = mw_status_name(-1);
            }),
        ),
        (
            "mw_displacement_free",
            Box::new(|| unsafe {
                mw_displacement_free(null_mut());
                mw_displacement_free(constant_quietly());
            }),
        ),
        (
            "mw_mesh_free",
            Box::new(|| unsafe {
                mw_mesh_free(null_mut());
                mw_mesh_free(mesh_quietly(d));
            }),
        ),
        (
            "mw_shader_free",
            Box::new(|| unsafe {
                mw_shader_free(null_mut());
                mw_shader_free(shader_quietly(mesh));
            }),
        ),
    ];
    for (function, call) in &mut keepers {
        plant_error();
        call();
        assert_eq!(last_error(), PLANTED, "{function} changed the error text");
        assert_eq!(docs[*function].last_error, KEEPS, "{function}");
        assert!(docs[*function].codes.is_empty(), "{function} lists codes");
    }
    // That is every function the header declares.
    let tested: BTreeSet<&str> = cases
        .iter()
        .map(|c| c.0)
        .chain(keepers.iter().map(|k| k.0))
        .collect();
    let declared: BTreeSet<&str> = docs.keys().map(|k| k.as_str()).collect();
    assert_eq!(tested, declared);
    assert_eq!(declared.len(), 25);

    drop(cases);
    unsafe {
        mw_shader_free(shader);
        mw_mesh_free(mesh);
        mw_displacement_free(d);
        mw_displacement_free(overflowing);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A displacement made with the error text left as it was before (made on another thread).
fn constant_quietly() -> *mut MwDisplacement {
    let d = std::thread::spawn(|| constant(0.2) as usize)
        .join()
        .unwrap();
    d as *mut MwDisplacement
}

/// A mesh made on another thread, so that this thread's error text stays as it is.
fn mesh_quietly(d: *mut MwDisplacement) -> *mut MwMesh {
    let d = d as usize;
    std::thread::spawn(move || {
        let (status, mesh) = new_mesh(
            &POSITIONS,
            &NORMALS,
            &INDICES,
            4,
            d as *const MwDisplacement,
        );
        expect_ok(status);
        mesh as usize
    })
    .join()
    .unwrap() as *mut MwMesh
}

/// A shader made on another thread, so that this thread's error text stays as it is.
fn shader_quietly(mesh: *mut MwMesh) -> *mut MwShader {
    let mesh = mesh as usize;
    std::thread::spawn(move || {
        let mut s = null_mut();
        // SAFETY: a live mesh; `s` is writable.
        expect_ok(unsafe { mw_shader_new(mesh as *const MwMesh, &mut s) });
        s as usize
    })
    .join()
    .unwrap() as *mut MwShader
}
