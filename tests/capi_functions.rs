//! The C ABI and the Rust `embed` API doing their jobs: a caller's height callback traced from
//! many threads gives exactly the hits of the same displacement in Rust, NaN heights are
//! clamped, the hit queries name the microtriangle that was hit, and geometries attached to
//! raw Embree handles trace like microwalk's own scenes and give all their state back.

use std::collections::HashSet;
use std::ffi::{CStr, c_uint, c_void};
use std::ptr::{null, null_mut};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use glam::Vec3;
use rayon::prelude::*;

use microwalk::capi::*;
use microwalk::displacement::{BasePoint, Displacement, Fbm, Sine};
use microwalk::embree::{Device, Hit, Ray, Scene};
use microwalk::grid::Cell;
use microwalk::lab::compare::walk_scene;
use microwalk::lab::{rays, scenes};
use microwalk::mesh::{DisplacedMesh, MeshData};
use microwalk::{embed, ffi};

/// Tests that count registered geometries or mesh references run one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

#[track_caller]
fn ok(status: MwStatus) {
    // SAFETY: never NULL.
    let text = unsafe { CStr::from_ptr(mw_last_error()) };
    assert_eq!(status, MwStatus::Ok, "{text:?}");
}

/// `data`'s arrays, flat as the C constructors take them.
struct CArrays {
    positions: Vec<f32>,
    normals: Vec<f32>,
    uvs: Option<Vec<f32>>,
    indices: Vec<u32>,
}

impl CArrays {
    fn of(data: &MeshData) -> CArrays {
        let flat = |v: &[Vec3]| v.iter().flat_map(|p| p.to_array()).collect();
        CArrays {
            positions: flat(&data.positions),
            normals: flat(&data.normals),
            uvs: data
                .uvs
                .as_ref()
                .map(|u| u.iter().flat_map(|t| t.to_array()).collect()),
            indices: data.triangles.iter().flatten().copied().collect(),
        }
    }

    fn uvs(&self) -> *const f32 {
        self.uvs.as_ref().map_or(null(), |u| u.as_ptr())
    }

    fn vertex_count(&self) -> usize {
        self.positions.len() / 3
    }

    fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }
}

/// A mesh through `mw_mesh_new` from `data`.
fn c_mesh(data: &MeshData, n: u32, d: *const MwDisplacement) -> *mut MwMesh {
    let a = CArrays::of(data);
    let mut mesh = null_mut();
    // SAFETY: the arrays hold what the counts say.
    ok(unsafe {
        mw_mesh_new(
            a.positions.as_ptr(),
            a.normals.as_ptr(),
            a.uvs(),
            a.vertex_count(),
            a.indices.as_ptr(),
            a.triangle_count(),
            n,
            d,
            &mut mesh,
        )
    });
    mesh
}

/// A mesh through `mw_mesh_new_with_options` from `data`.
fn c_mesh_with(data: &MeshData, options: &MwMeshOptions, d: *const MwDisplacement) -> *mut MwMesh {
    let a = CArrays::of(data);
    let mut mesh = null_mut();
    // SAFETY: the arrays hold what the counts say.
    ok(unsafe {
        mw_mesh_new_with_options(
            a.positions.as_ptr(),
            a.normals.as_ptr(),
            a.uvs(),
            a.vertex_count(),
            a.indices.as_ptr(),
            a.triangle_count(),
            options,
            d,
            &mut mesh,
        )
    });
    mesh
}

/// The options `mw_mesh_new` uses (`MW_MESH_OPTIONS_INIT(n)`).
fn default_options(n: u32) -> MwMeshOptions {
    MwMeshOptions {
        size: std::mem::size_of::<MwMeshOptions>(),
        n,
        patches_per_side: 0,
        hierarchy: 1,
        reserved: 0,
        cache_bytes: MW_CACHE_BYTES_DEFAULT,
    }
}

/// Attaches `mesh` to a new scene on `device`, traces it with `trace`, then detaches it and
/// frees the mesh.
fn trace_attached<T>(device: &Device, mesh: *mut MwMesh, trace: impl FnOnce(&Scene) -> T) -> T {
    let mut scene = Scene::new(device).unwrap();
    let mut id = 0;
    // SAFETY: live handles.
    ok(unsafe { mw_mesh_attach(mesh, scene.as_raw(), &mut id) });
    scene.commit().unwrap();
    let traced = trace(&scene);
    // SAFETY: no thread traces the scene now; the mesh is freed once.
    unsafe {
        ok(mw_detach(scene.as_raw(), id));
        mw_mesh_free(mesh);
    }
    traced
}

// ---------------------------------------------------------------------------------------------
// A caller's callback
// ---------------------------------------------------------------------------------------------

const RIPPLE: Sine = Sine {
    amplitude: 0.03,
    frequency: 3.0,
    axis: Vec3::new(0.6, 0.8, 0.0),
};

static CALLS: AtomicU64 = AtomicU64::new(0);
static THREADS: Mutex<Option<HashSet<std::thread::ThreadId>>> = Mutex::new(None);
static RIPPLE_FREED: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static SEEN: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// A C-style height function: the same sine as `RIPPLE`, through the C signature.
unsafe extern "C" fn ripple(user: *mut c_void, prim: c_uint, u: f32, v: f32, p: *const f32) -> f32 {
    CALLS.fetch_add(1, Ordering::Relaxed);
    if !SEEN.get() {
        SEEN.set(true);
        let mut t = THREADS.lock().unwrap();
        t.get_or_insert_with(HashSet::new)
            .insert(std::thread::current().id());
    }
    // SAFETY: `user` is the `Sine` the test passed; `p` is three floats.
    let (sine, p) = unsafe { (&*(user as *const Sine), std::slice::from_raw_parts(p, 3)) };
    sine.height(&BasePoint {
        prim,
        bary: [1.0 - u - v, u, v],
        position: Vec3::from_slice(p),
        uv: glam::Vec2::ZERO,
    })
}

unsafe extern "C" fn ripple_free(user: *mut c_void) {
    assert_eq!(user as *const Sine, &RIPPLE as *const Sine);
    RIPPLE_FREED.fetch_add(1, Ordering::SeqCst);
}

#[test]
fn a_callback_traced_from_many_threads_hits_exactly_like_the_rust_displacement() {
    let _serial = serial();
    let data = scenes::terrain(8).mesh;
    let n = 12;
    let rust_mesh = Arc::new(DisplacedMesh::new(data.clone(), n, RIPPLE).unwrap());
    // The caller's bounds: here exactly the ones the Rust displacement computes.
    let bounds: Vec<f32> = (0..rust_mesh.triangle_count() as u32)
        .flat_map(|t| RIPPLE.bounds(&rust_mesh.base_triangle(t)))
        .collect();
    let mut d = null_mut();
    // SAFETY: `bounds` holds 2 floats per triangle; RIPPLE is a static, alive for ever.
    ok(unsafe {
        mw_displacement_callback(
            Some(ripple),
            bounds.as_ptr(),
            rust_mesh.triangle_count(),
            &RIPPLE as *const Sine as *mut c_void,
            Some(ripple_free),
            &mut d,
        )
    });
    // No cache: every walk computes its heights through the callback, on its own thread.
    let options = MwMeshOptions {
        cache_bytes: 0,
        ..default_options(n)
    };
    let mesh = c_mesh_with(&data, &options, d);
    // SAFETY: live handles, each freed once. The mesh holds the displacement.
    unsafe { mw_displacement_free(d) };

    let device = Device::new().unwrap();
    let mut scene = Scene::new(&device).unwrap();
    let mut id = 0;
    // SAFETY: a live mesh and scene.
    ok(unsafe { mw_mesh_attach(mesh, scene.as_raw(), &mut id) });
    // Freeing the handle right away is safe: the geometry holds the mesh.
    unsafe { mw_mesh_free(mesh) };
    assert_eq!(RIPPLE_FREED.load(Ordering::SeqCst), 0);
    scene.commit().unwrap();
    let reference = walk_scene(&device, &rust_mesh).unwrap();

    let rays = rays::random_rays(&rust_mesh, 6000, 11);
    // Threads of their own, each tracing its share (a pool's second thread may wake only once
    // the first has traced everything).
    let workers = rayon::current_num_threads().max(2);
    let share = rays.len().div_ceil(workers);
    let (c_hits, c_occluded): (Vec<Option<Hit>>, Vec<bool>) = std::thread::scope(|s| {
        let parts: Vec<_> = rays
            .chunks(share)
            .map(|part| {
                let scene = &scene;
                s.spawn(move || {
                    let hits: Vec<Option<Hit>> = part.iter().map(|r| scene.intersect1(r)).collect();
                    let occluded: Vec<bool> = part.iter().map(|r| scene.occluded1(r)).collect();
                    (hits, occluded)
                })
            })
            .collect();
        let (mut hits, mut occluded) = (Vec::new(), Vec::new());
        for part in parts {
            let (h, o) = part.join().unwrap();
            hits.extend(h);
            occluded.extend(o);
        }
        (hits, occluded)
    });
    for (i, r) in rays.iter().enumerate() {
        let want = reference.intersect1(r);
        assert_eq!(c_hits[i].is_some(), want.is_some(), "ray {i}");
        if let (Some(c), Some(w)) = (c_hits[i], want) {
            assert_eq!(c, Hit { geom_id: id, ..w }, "ray {i}");
        }
        assert_eq!(c_occluded[i], reference.occluded1(r), "ray {i}");
    }
    let hits = c_hits.iter().flatten().count();
    assert!(hits > 3000, "only {hits} of {} rays hit", rays.len());
    assert!(CALLS.load(Ordering::Relaxed) > 0);
    let threads = THREADS.lock().unwrap().as_ref().map_or(0, |t| t.len());
    assert!(
        threads >= workers,
        "the callback ran on {threads} thread(s) of {workers}"
    );

    // SAFETY: no thread traces the scene now; it is released after the detach.
    ok(unsafe { mw_detach(scene.as_raw(), id) });
    // The geometry's state held the last reference to the displacement.
    assert_eq!(RIPPLE_FREED.load(Ordering::SeqCst), 1);
}

static LANE_CALLS: AtomicU64 = AtomicU64::new(0);

/// `ripple` for up to 8 points at once through the C signature of `mw_heights_fn`.
unsafe extern "C" fn ripple_lanes(
    user: *mut c_void,
    prim: c_uint,
    count: c_uint,
    u: *const f32,
    v: *const f32,
    p: *const f32,
    out: *mut f32,
) {
    assert!((1..=8).contains(&count), "{count} points");
    LANE_CALLS.fetch_add(1, Ordering::Relaxed);
    // SAFETY: the header's contract: 8 floats of u and v, 24 of p, room for 8 in out.
    let (u, v, p, out) = unsafe {
        (
            std::slice::from_raw_parts(u, 8),
            std::slice::from_raw_parts(v, 8),
            std::slice::from_raw_parts(p, 24),
            std::slice::from_raw_parts_mut(out, 8),
        )
    };
    for l in 0..count as usize {
        let point = [p[l], p[8 + l], p[16 + l]];
        // SAFETY: as `ripple` is called by the mesh.
        out[l] = unsafe { ripple(user, prim, u[l], v[l], point.as_ptr()) };
    }
}

#[test]
fn a_lanes_callback_fills_the_cache_and_hits_exactly_like_the_rust_displacement() {
    let _serial = serial();
    let data = scenes::terrain(6).mesh;
    for n in [16, 64, 256] {
        let rust_mesh = DisplacedMesh::new(data.clone(), n, RIPPLE).unwrap();
        let bounds: Vec<f32> = (0..rust_mesh.triangle_count() as u32)
            .flat_map(|t| RIPPLE.bounds(&rust_mesh.base_triangle(t)))
            .collect();
        let mut d = null_mut();
        // SAFETY: `bounds` holds 2 floats per triangle; RIPPLE is a static, alive for ever.
        ok(unsafe {
            mw_displacement_callback_lanes(
                Some(ripple),
                Some(ripple_lanes),
                bounds.as_ptr(),
                rust_mesh.triangle_count(),
                &RIPPLE as *const Sine as *mut c_void,
                None,
                &mut d,
            )
        });
        let mesh = c_mesh(&data, n, d);
        // SAFETY: a live handle, freed once; the mesh holds the displacement.
        unsafe { mw_displacement_free(d) };
        let device = Device::new().unwrap();
        let reference = walk_scene(&device, &Arc::new(rust_mesh)).unwrap();
        let rays = rays::random_rays(&reference_mesh(&data, n), 3000, 17);
        let before = LANE_CALLS.load(Ordering::Relaxed);
        let hits = trace_attached(&device, mesh, |scene| {
            rays.iter()
                .map(|r| {
                    scene
                        .intersect1(r)
                        .map(|h| (h.prim_id, h.t.to_bits(), h.u.to_bits()))
                })
                .collect::<Vec<_>>()
        });
        let want: Vec<_> = rays
            .iter()
            .map(|r| {
                reference
                    .intersect1(r)
                    .map(|h| (h.prim_id, h.t.to_bits(), h.u.to_bits()))
            })
            .collect();
        if let Some(i) = (0..rays.len()).find(|&i| hits[i] != want[i]) {
            panic!("N = {n}, ray {i}: {:?} against {:?}", hits[i], want[i]);
        }
        assert!(hits.iter().flatten().count() > 1000, "N = {n}");
        assert!(
            LANE_CALLS.load(Ordering::Relaxed) > before,
            "N = {n}: heights never called"
        );
    }
}

/// The Rust mesh of `data` with `RIPPLE` at resolution `n`.
fn reference_mesh(data: &MeshData, n: u32) -> DisplacedMesh<Sine> {
    DisplacedMesh::new(data.clone(), n, RIPPLE).unwrap()
}

unsafe extern "C" fn nan(_: *mut c_void, _: c_uint, _: f32, _: f32, _: *const f32) -> f32 {
    f32::NAN
}

#[test]
fn nan_heights_become_the_lower_bound() {
    let _serial = serial();
    let data = MeshData {
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
        normals: vec![Vec3::Z; 3],
        uvs: None,
        triangles: vec![[0, 1, 2]],
    };
    let bounds = [-0.2f32, 0.3];
    let mut d = null_mut();
    // SAFETY: one triangle's bounds; no user data.
    ok(unsafe {
        mw_displacement_callback(Some(nan), bounds.as_ptr(), 1, null_mut(), None, &mut d)
    });
    let mesh = c_mesh(&data, 5, d);
    unsafe { mw_displacement_free(d) };
    let device = Device::new().unwrap();
    let ray = Ray::new(Vec3::new(0.2, 0.3, 1.0), -Vec3::Z);
    let hit = trace_attached(&device, mesh, |scene| scene.intersect1(&ray))
        .expect("a hit on the clamped surface");
    assert!((hit.t - 1.2).abs() < 1e-5, "t = {}", hit.t);
}

// ---------------------------------------------------------------------------------------------
// Hit queries
// ---------------------------------------------------------------------------------------------

#[test]
fn hit_queries_name_the_microtriangle_that_was_hit() {
    let _serial = serial();
    let data = scenes::terrain(4).mesh;
    let n = 7;
    let d = terrain_fbm();
    let mesh = c_mesh(&data, n, d);
    unsafe { mw_displacement_free(d) };
    let rust_mesh = DisplacedMesh::new(data.clone(), n, TERRAIN_FBM).unwrap();
    let device = Device::new().unwrap();
    let checked = trace_attached(&device, mesh, |scene| {
        check_hit_queries(scene, mesh, &rust_mesh)
    });
    assert!(checked > 500, "only {checked} hits checked");
}

/// Checks `mw_mesh_hit` and `mw_mesh_microtriangle` against `rust_mesh` at the hits of seeded
/// random rays on `scene`, which traces `mesh`; returns how many hits it checked.
fn check_hit_queries(scene: &Scene, mesh: *mut MwMesh, rust_mesh: &DisplacedMesh<Fbm>) -> usize {
    let n = rust_mesh.n();
    let mut checked = 0;
    for r in rays::random_rays(rust_mesh, 4000, 5) {
        let Some(hit) = scene.intersect1(&r) else {
            continue;
        };
        // The walk rounds a hit's (u, v) into the cell it hit, so even a hit on a cell's edge
        // names its own microtriangle.
        let w = [
            1.0 - hit.u as f64 - hit.v as f64,
            hit.u as f64,
            hit.v as f64,
        ];
        let mut info = MwHitInfo::default();
        ok(unsafe { mw_mesh_hit(mesh, hit.prim_id, hit.u, hit.v, &mut info) });
        let cell = Cell::containing(w, n);
        assert_eq!(
            (info.i, info.j, info.k, info.upper, info.index),
            (cell.i, cell.j, cell.k, cell.upper as u32, cell.index(n))
        );
        assert_eq!(Cell::from_index(info.index, n), cell);
        let uv = rust_mesh.uv_at(hit.prim_id, hit.u, hit.v);
        assert_eq!(info.uv, uv.to_array());

        // The hit point lies on the microtriangle the query returns, and Ng is its normal.
        let mut v = [0.0f32; 9];
        ok(unsafe { mw_mesh_microtriangle(mesh, hit.prim_id, info.index, v.as_mut_ptr()) });
        let [a, b, c] = [0, 3, 6].map(|k| Vec3::from_slice(&v[k..k + 3]).as_dvec3());
        for (l, g) in cell.vertices().iter().enumerate() {
            let want = rust_mesh.surface_vertex(hit.prim_id, g).point.as_dvec3();
            assert_eq!([a, b, c][l], want);
        }
        let normal = (b - a).cross(c - a).normalize();
        let p = r.at(hit.t).as_dvec3();
        let scale = (b - a).length().max((c - a).length());
        assert!(
            (p - a).dot(normal).abs() < 1e-4 * scale.max(1.0),
            "off the plane"
        );
        assert!(hit.ng.as_dvec3().normalize().dot(normal) > 0.9999);
        checked += 1;
    }
    checked
}

#[test]
fn microtriangle_vertices_come_in_the_documented_order() {
    // A flat triangle lifted by 0.25: grid vertex (p, q, r) of an N = 4 grid sits at
    // (q / 4, r / 4, 0.25), exactly in binary.
    let n = 4u32;
    let positions = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let normals = [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
    let indices = [0u32, 1, 2];
    let mut d = null_mut();
    ok(unsafe { mw_displacement_constant(0.25, &mut d) });
    let mut mesh = null_mut();
    ok(unsafe {
        mw_mesh_new(
            positions.as_ptr(),
            normals.as_ptr(),
            null(),
            3,
            indices.as_ptr(),
            1,
            n,
            d,
            &mut mesh,
        )
    });
    unsafe { mw_displacement_free(d) };
    let at = |[_, q, r]: [u32; 3]| [q as f32 / n as f32, r as f32 / n as f32, 0.25];
    let mut seen = 0;
    for i in 0..n {
        for j in 0..n - i {
            for upper in [0u32, 1] {
                let Some(k) = (n - 1 - i - j).checked_sub(upper) else {
                    continue;
                };
                // The header's numbering and vertex order.
                let index = i * (2 * n - i) + 2 * j + upper;
                let grid = if upper == 1 {
                    [[i, j + 1, k + 1], [i + 1, j, k + 1], [i + 1, j + 1, k]]
                } else {
                    [[i + 1, j, k], [i, j + 1, k], [i, j, k + 1]]
                };
                let want: Vec<f32> = grid.into_iter().flat_map(at).collect();
                let mut v = [0.0f32; 9];
                ok(unsafe { mw_mesh_microtriangle(mesh, 0, index, v.as_mut_ptr()) });
                assert_eq!(v.to_vec(), want, "cell ({i}, {j}, {k}) upper {upper}");
                // Counter-clockwise seen from +z, as the base triangle.
                let (a, b, c) = (&v[0..3], &v[3..6], &v[6..9]);
                let cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
                assert!(
                    cross > 0.0,
                    "cell ({i}, {j}, {k}) upper {upper} is clockwise"
                );
                // mw_mesh_hit names the same cell at the microtriangle's centre.
                let (u, w) = ((a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0);
                let mut info = MwHitInfo::default();
                ok(unsafe { mw_mesh_hit(mesh, 0, u, w, &mut info) });
                assert_eq!(
                    (info.i, info.j, info.k, info.upper, info.index),
                    (i, j, k, upper, index)
                );
                seen += 1;
            }
        }
    }
    assert_eq!(seen, n * n);
    unsafe { mw_mesh_free(mesh) };
}

// ---------------------------------------------------------------------------------------------
// The Rust embed API on raw Embree handles
// ---------------------------------------------------------------------------------------------

/// A ray traced with raw calls, as a renderer with its own bindings would.
fn raw_intersect(scene: ffi::RTCScene, ray: &Ray) -> Option<Hit> {
    let mut rh = ray.to_raw_hit();
    // SAFETY: a committed scene and an initialised RTCRayHit of the linked headers.
    unsafe { ffi::rtcIntersect1(scene, &mut rh, null_mut()) };
    Hit::from_raw(&rh)
}

#[test]
fn embed_attaches_to_raw_handles_and_gives_all_state_back() {
    let _serial = serial();
    let spec = scenes::builtin("sphere").unwrap();
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 6, spec.displacement).unwrap());
    let before = embed::registered_count();

    // A device and scenes made with raw calls: microwalk owns none of them.
    // SAFETY: plain Embree calls on handles this test owns; each is released once at the end.
    unsafe {
        let device = ffi::rtcNewDevice(c"".as_ptr());
        assert!(!device.is_null());
        let scene = ffi::rtcNewScene(device);
        let other = ffi::rtcNewScene(device);

        let id = embed::attach(scene, mesh.clone()).unwrap();
        ffi::rtcCommitScene(scene);
        let g = embed::new_geometry(device, mesh.clone()).unwrap();
        let other_id = ffi::rtcAttachGeometry(other, g);
        ffi::rtcCommitScene(other);
        assert_eq!(ffi::rtcGetDeviceError(device), ffi::RTC_ERROR_NONE);
        assert_eq!(embed::registered_count(), before + 2);
        assert_eq!(Arc::strong_count(&mesh), 3, "each geometry holds the mesh");
        assert!(embed::take_callback_error(g).is_none());

        let reference_device = Device::new().unwrap();
        let reference = walk_scene(&reference_device, &mesh).unwrap();
        let rays = rays::random_rays(&mesh, 2000, 3);
        let mut hits = 0;
        for r in &rays {
            let want = reference.intersect1(r);
            let got = raw_intersect(scene, r);
            assert_eq!(got, want.map(|w| Hit { geom_id: id, ..w }));
            let got = raw_intersect(other, r);
            assert_eq!(
                got,
                want.map(|w| Hit {
                    geom_id: other_id,
                    ..w
                })
            );
            hits += want.is_some() as usize;
        }
        assert!(hits > 1000, "{hits}");

        // Giving back: a detach for the attached geometry, a release for ours.
        assert!(embed::release_geometry(ffi::rtcGetGeometry(scene, id)).is_err());
        embed::detach(scene, id).unwrap();
        assert!(embed::detach(scene, id).is_err());
        ffi::rtcReleaseScene(scene);
        ffi::rtcReleaseScene(other);
        embed::release_geometry(g).unwrap();
        assert!(embed::release_geometry(g).is_err());
        assert_eq!(ffi::rtcGetDeviceError(device), ffi::RTC_ERROR_NONE);
        ffi::rtcReleaseDevice(device);
    }
    assert_eq!(embed::registered_count(), before);
    assert_eq!(
        Arc::strong_count(&mesh),
        1,
        "every geometry's state was freed"
    );
}

// ---------------------------------------------------------------------------------------------
// Shading
// ---------------------------------------------------------------------------------------------

/// The Rust [`Shading`](microwalk::Shading) as the C struct, field for field.
fn as_c(s: &microwalk::Shading, n: u32) -> MwShading {
    MwShading {
        point: s.point.to_array(),
        normal: s.normal.to_array(),
        geometric_normal: s.geometric_normal.to_array(),
        base_normal: s.base_normal.to_array(),
        uv: s.uv.to_array(),
        dpdu: s.dpdu.to_array(),
        dpdv: s.dpdv.to_array(),
        tangents: match s.tangents {
            microwalk::Tangents::Uv => MW_TANGENTS_UV,
            microwalk::Tangents::Frame => MW_TANGENTS_FRAME,
        },
        i: s.cell.i,
        j: s.cell.j,
        k: s.cell.k,
        upper: s.cell.upper as u32,
        index: s.cell.index(n),
    }
}

/// Every float of a shading as bits (so that -0.0 and 0.0 differ and NaN equals itself).
fn bits(s: &MwShading) -> Vec<u32> {
    let floats = [
        &s.point[..],
        &s.normal,
        &s.geometric_normal,
        &s.base_normal,
        &s.uv,
        &s.dpdu,
        &s.dpdv,
    ];
    let mut v: Vec<u32> = floats
        .iter()
        .flat_map(|f| f.iter().map(|x| x.to_bits()))
        .collect();
    v.extend([s.tangents, s.i, s.j, s.k, s.upper, s.index]);
    v
}

#[test]
fn c_shading_is_the_rust_shading_bit_for_bit_from_many_threads() {
    use rand::{Rng, SeedableRng};
    let _serial = serial();
    // A terrain with uvs (uv tangents) and a sphere without (frames), both with shared edges
    // and vertices whose normals the shader sums over several base triangles.
    let terrain = scenes::terrain(4).mesh;
    let mut sphere = scenes::sphere(1).mesh;
    sphere.uvs = None;
    let mut uv_tangents = 0;
    for (data, n) in [(terrain, 7), (sphere, 5)] {
        let d = terrain_fbm();
        let mesh = c_mesh(&data, n, d);
        let traced_mesh = c_mesh(&data, n, d);
        unsafe { mw_displacement_free(d) };
        let mut shader = null_mut();
        ok(unsafe { mw_shader_new(mesh, &mut shader) });
        // The shader keeps the mesh alive.
        unsafe { mw_mesh_free(mesh) };
        let rust_mesh = Arc::new(DisplacedMesh::new(data.clone(), n, TERRAIN_FBM).unwrap());
        let rust = microwalk::Shader::new(rust_mesh.clone());

        // Hits traced through a C geometry of the same mesh, and random (prim, u, v), some
        // outside the triangle (clamped), on base edges and vertices.
        let device = Device::new().unwrap();
        let mut queries: Vec<(u32, f32, f32)> = trace_attached(&device, traced_mesh, |scene| {
            rays::random_rays(&rust_mesh, 3000, 9)
                .iter()
                .filter_map(|r| scene.intersect1(r))
                .map(|h| (h.prim_id, h.u, h.v))
                .collect()
        });
        let traced = queries.len();
        assert!(traced > 1000, "only {traced} hits");
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(17);
        let triangles = data.triangles.len() as u32;
        for _ in 0..3000 {
            let prim = rng.random_range(0..triangles);
            let (u, v) = match rng.random_range(0..4) {
                0 => (rng.random_range(-0.2..1.2), rng.random_range(-0.2..1.2)),
                1 => {
                    let t = rng.random_range(0..=n) as f32 / n as f32;
                    [(t, 0.0), (0.0, t), (t, 1.0 - t)][rng.random_range(0..3)]
                }
                _ => {
                    let u: f32 = rng.random_range(0.0..1.0);
                    (u, rng.random_range(0.0..=1.0 - u))
                }
            };
            queries.push((prim, u, v));
        }
        let c_shader = shader as usize;
        let c: Vec<MwShading> = queries
            .par_iter()
            .map(|&(prim, u, v)| {
                let mut s = MwShading::default();
                ok(unsafe { mw_shader_shade(c_shader as *const MwShader, prim, u, v, &mut s) });
                s
            })
            .collect();
        for (k, &(prim, u, v)) in queries.iter().enumerate() {
            let want = as_c(&rust.shade(prim, u, v).unwrap(), n);
            assert_eq!(
                bits(&c[k]),
                bits(&want),
                "prim {prim} ({u}, {v}): C {:?}, Rust {want:?}",
                c[k]
            );
            assert!((Vec3::from(c[k].normal).length() - 1.0).abs() < 1e-5);
            if data.uvs.is_none() {
                assert_eq!(c[k].tangents, MW_TANGENTS_FRAME);
            } else {
                uv_tangents += (c[k].tangents == MW_TANGENTS_UV) as usize;
            }
        }
        unsafe { mw_shader_free(shader) };
    }
    // The terrain's uvs give uv tangents (all but degenerate spots).
    assert!(uv_tangents > 3500, "{uv_tangents} uv tangents");
}

#[test]
fn mesh_options_keep_the_hits() {
    let _serial = serial();
    let data = scenes::terrain(3).mesh;
    let n = 48;
    let d = terrain_fbm();
    let rust_mesh = DisplacedMesh::new(data.clone(), n, TERRAIN_FBM).unwrap();
    let rays = rays::random_rays(&rust_mesh, 3000, 21);
    let device = Device::new().unwrap();
    let mut images = Vec::new();
    for (patches, hierarchy) in [(0, 1), (1, 0), (1, 1), (4, 0), (48, 1)] {
        let options = MwMeshOptions {
            patches_per_side: patches,
            hierarchy,
            ..default_options(n)
        };
        let mesh = c_mesh_with(&data, &options, d);
        let hits: Vec<Option<[u32; 4]>> = trace_attached(&device, mesh, |scene| {
            rays.iter()
                .map(|r| {
                    scene
                        .intersect1(r)
                        .map(|h| [h.prim_id, h.t.to_bits(), h.u.to_bits(), h.v.to_bits()])
                })
                .collect()
        });
        images.push(hits);
    }
    let hit = images[0].iter().filter(|h| h.is_some()).count();
    assert!(hit > 1000, "only {hit} hits");
    for (k, hits) in images.iter().enumerate().skip(1) {
        let differ = (0..rays.len()).filter(|&i| hits[i] != images[0][i]).count();
        assert_eq!(
            differ,
            0,
            "options {k}: {differ} of {} hits differ",
            rays.len()
        );
    }
    // SAFETY: freed once.
    unsafe { mw_displacement_free(d) };
}

// ---------------------------------------------------------------------------------------------
// Mesh and cache figures
// ---------------------------------------------------------------------------------------------

const TERRAIN_FBM: Fbm = Fbm {
    amplitude: 0.08,
    frequency: 2.0,
    octaves: 4,
    lacunarity: 2.0,
    gain: 0.5,
    seed: 3,
};

fn terrain_fbm() -> *mut MwDisplacement {
    let mut d = null_mut();
    // SAFETY: `d` is writable.
    ok(unsafe { mw_displacement_fbm(0.08, 2.0, 4, 2.0, 0.5, 3, &mut d) });
    d
}

/// A scene holding only `geometry`, with Embree's default flags.
fn scene_of(device: &Device, geometry: microwalk::Geometry) -> Scene {
    let mut scene = Scene::new(device).unwrap();
    scene.attach(geometry).unwrap();
    scene.commit().unwrap();
    scene
}

#[test]
fn c_mesh_and_cache_stats_are_the_rust_ones_also_for_a_folding_mesh() {
    let _serial = serial();
    let d = terrain_fbm();
    // A sphere, which the walk traces whole (the built-in terrain's walls twist: it takes the
    // general route throughout).
    let plain = scenes::sphere(1).mesh;
    // Every fifth normal pointing inwards: those triangles' shells fold.
    let mut folding = plain.clone();
    for k in (0..folding.normals.len()).step_by(5) {
        folding.normals[k] = -folding.normals[k];
    }
    let device = Device::new().unwrap();
    let n = 32;
    for (data, folds) in [(plain, false), (folding, true)] {
        let rust = Arc::new(DisplacedMesh::new(data.clone(), n, TERRAIN_FBM).unwrap());
        let mesh = c_mesh(&data, n, d);
        let mut stats = MwRouteStats::default();
        // SAFETY: a live mesh; `stats` is writable.
        ok(unsafe { mw_mesh_stats(mesh, &mut stats) });
        let want = rust.stats();
        assert_eq!(
            stats,
            MwRouteStats {
                triangles: want.triangles,
                walk: want.walk,
                general: want.general,
                normals_across_face: want.normals_across_face,
                columns_cross: want.columns_cross,
                twisted_walls: want.twisted_walls,
                rounding: want.rounding,
            }
        );
        assert_eq!(stats.triangles, data.triangles.len() as u64);
        assert_eq!(stats.general > 0, folds, "{stats:?}");
        assert!(stats.walk > 0, "{stats:?}");
        println!("{stats:?}");
        assert_eq!(stats.walk + stats.general, stats.triangles);
        if folds {
            assert!(stats.normals_across_face > 0, "{stats:?}");
        }

        // The same rays, one after another, through scenes built alike: the same lookups.
        let mut c_geometry = null_mut();
        // SAFETY: live handles; the geometry is given back below.
        ok(unsafe { mw_mesh_new_geometry(mesh, device.as_raw(), &mut c_geometry) });
        let mut c_scene = Scene::new(&device).unwrap();
        // SAFETY: a live scene and a committed geometry of the same device.
        unsafe { ffi::rtcAttachGeometry(c_scene.as_raw(), c_geometry) };
        c_scene.commit().unwrap();
        let reference = scene_of(
            &device,
            microwalk::user_geometry(&device, rust.clone()).unwrap(),
        );
        let rays = rays::random_rays(&rust, 2000, 5);
        let mut hits = 0;
        for (i, r) in rays.iter().enumerate() {
            let (c, w) = (c_scene.intersect1(r), reference.intersect1(r));
            assert_eq!(c, w, "ray {i}");
            hits += c.is_some() as usize;
        }
        assert!(hits > 500, "only {hits} hits");
        let mut cache = MwCacheStats::default();
        // SAFETY: a live mesh; `cache` is writable.
        ok(unsafe { mw_mesh_cache_stats(mesh, &mut cache) });
        let want = rust.cache_stats();
        assert_eq!(
            cache,
            MwCacheStats {
                bytes: want.bytes,
                hits: want.hits,
                misses: want.misses,
            }
        );
        assert!(cache.misses > 0 && cache.hits > 0, "{cache:?}");
        drop(c_scene);
        // SAFETY: the only scene holding it is released; the handles are freed once.
        unsafe {
            ok(mw_geometry_release(c_geometry));
            mw_mesh_free(mesh);
        }
    }
    // SAFETY: freed once.
    unsafe { mw_displacement_free(d) };
}

#[test]
fn cache_limits_are_kept_and_keep_the_hits() {
    let _serial = serial();
    let data = scenes::sphere(2).mesh;
    let n = 48;
    let d = terrain_fbm();
    let rust_mesh = DisplacedMesh::new(data.clone(), n, TERRAIN_FBM).unwrap();
    let rays = rays::random_rays(&rust_mesh, 4000, 23);
    let device = Device::new().unwrap();
    let small = 256u64 << 10;
    let mut images = Vec::new();
    for cache_bytes in [MW_CACHE_BYTES_DEFAULT, 0, small] {
        let options = MwMeshOptions {
            cache_bytes,
            ..default_options(n)
        };
        let mesh = c_mesh_with(&data, &options, d);
        let (hits, cache) = trace_attached(&device, mesh, |scene| {
            // From many threads at once: the limit holds under contention too.
            let hits: Vec<Option<Hit>> = rays.par_iter().map(|r| scene.intersect1(r)).collect();
            let mut cache = MwCacheStats {
                bytes: 1,
                hits: 1,
                misses: 1,
            };
            // SAFETY: a live mesh; `cache` is writable.
            ok(unsafe { mw_mesh_cache_stats(mesh, &mut cache) });
            (hits, cache)
        });
        println!("cache_bytes {cache_bytes}: {cache:?}");
        match cache_bytes {
            0 => assert_eq!(cache, MwCacheStats::default()),
            MW_CACHE_BYTES_DEFAULT => {
                assert!(cache.bytes <= microwalk::cache::DEFAULT_CACHE_BYTES as u64);
                assert!(cache.bytes > small && cache.hits > 0, "{cache:?}");
            }
            limit => {
                assert!(cache.bytes > 0 && cache.bytes <= limit, "{cache:?}");
                assert!(cache.misses > 0, "{cache:?}");
            }
        }
        images.push(hits);
    }
    assert!(images[0].iter().flatten().count() > 1500);
    for (k, hits) in images.iter().enumerate().skip(1) {
        assert!(*hits == images[0], "cache setting {k} changed the hits");
    }
    // SAFETY: freed once.
    unsafe { mw_displacement_free(d) };
}
