//! Every C function with bad arguments: NULL pointers, NaN data, out-of-range indices and
//! counts, misaligned pointers, foreign handles. Each call must return the right code and a
//! text naming the problem, leave its outputs NULL (or invalid), and crash nothing.

use std::ffi::{CStr, CString, c_uint, c_void};
use std::ptr::{null, null_mut};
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

/// Asserts the call returned `code` and the error text contains every one of `words`.
#[track_caller]
fn expect(status: MwStatus, code: MwStatus, words: &[&str]) {
    let text = last_error();
    assert_eq!(status, code, "error text: {text:?}");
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
        expect(
            luma8(texels.as_ptr(), 4, 2, 2, f32::NAN, &mut d),
            MwStatus::HeightMap,
            &["must be finite"],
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
