//! What a C caller's height callback for 8 points at once (`mw_displacement_callback_lanes`)
//! saves against one for single points (`mw_displacement_callback`): the terrain's own
//! displacement behind both (its 8-point path evaluating the 8 side by side, as a caller's
//! vectorised function would), the scene camera's rays traced `passes` times on one thread, the
//! first pass filling the cache. Prints each pass's time a ray for both meshes and for the same
//! displacement in Rust (whose bounds of patches are its own, where a callback's are the base
//! triangle's), taking turns pass by pass.
//! `cargo run --release --example capi_lanes -- [N] [width] [passes]`

use std::ffi::{c_uint, c_void};
use std::ptr::null_mut;
use std::time::Instant;

use microwalk::capi::*;
use microwalk::displacement::{BasePoint, Builtin, Displacement, POINT_LANES, PointLanes};
use microwalk::embree::{Device, Scene};
use microwalk::mesh::DisplacedMesh;

/// The single-point callback: the displacement's height of the point.
unsafe extern "C" fn height(user: *mut c_void, prim: c_uint, u: f32, v: f32, p: *const f32) -> f32 {
    // SAFETY: `user` is the `Builtin` main passes, alive while the meshes are; `p` is three
    // floats (the header's contract).
    let (d, p) = unsafe { (&*(user as *const Builtin), std::slice::from_raw_parts(p, 3)) };
    d.height(&BasePoint {
        prim,
        bary: [1.0 - u - v, u, v],
        position: glam::Vec3::from_slice(p),
        uv: glam::Vec2::ZERO,
    })
}

/// The 8-point callback: the displacement's heights of the points, side by side.
unsafe extern "C" fn heights(
    user: *mut c_void,
    prim: c_uint,
    count: c_uint,
    u: *const f32,
    v: *const f32,
    p: *const f32,
    out: *mut f32,
) {
    // SAFETY: as `height`; 8 floats of u and v, 24 of p, room for 8 in out (the header's
    // contract).
    let (d, u, v, p, out) = unsafe {
        (
            &*(user as *const Builtin),
            std::slice::from_raw_parts(u, POINT_LANES),
            std::slice::from_raw_parts(v, POINT_LANES),
            std::slice::from_raw_parts(p, 3 * POINT_LANES),
            std::slice::from_raw_parts_mut(out, POINT_LANES),
        )
    };
    let lane = |k: usize| -> [f32; POINT_LANES] { std::array::from_fn(|l| p[k * POINT_LANES + l]) };
    let points = PointLanes {
        prim,
        bary: [
            std::array::from_fn(|l| 1.0 - u[l] - v[l]),
            u.try_into().unwrap(),
            v.try_into().unwrap(),
        ],
        position: [lane(0), lane(1), lane(2)],
        uv: [[0.0; POINT_LANES]; 2],
    };
    d.heights_lanes(&points, &mut out[..count as usize]);
}

fn main() -> microwalk::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: u32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(64);
    let width: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(256);
    let passes: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let spec = microwalk::lab::scenes::builtin("terrain")?;
    let data = &spec.mesh;
    let probe = DisplacedMesh::new(data.clone(), 1, spec.displacement.clone())?;
    let bounds: Vec<f32> = (0..probe.triangle_count() as u32)
        .flat_map(|t| spec.displacement.bounds(&probe.base_triangle(t)))
        .collect();
    let flat = |v: &[glam::Vec3]| v.iter().flat_map(|p| p.to_array()).collect::<Vec<f32>>();
    let (positions, normals) = (flat(&data.positions), flat(&data.normals));
    let indices: Vec<u32> = data.triangles.iter().flatten().copied().collect();
    let user = &spec.displacement as *const Builtin as *mut c_void;
    let device = Device::with_config("threads=1")?;
    let mut scenes = Vec::new();
    for lanes in [false, true] {
        let mut d = null_mut();
        // SAFETY: `bounds` holds two floats a triangle; `user` outlives the meshes.
        let status = unsafe {
            if lanes {
                mw_displacement_callback_lanes(
                    Some(height),
                    Some(heights),
                    bounds.as_ptr(),
                    probe.triangle_count(),
                    user,
                    None,
                    &mut d,
                )
            } else {
                mw_displacement_callback(
                    Some(height),
                    bounds.as_ptr(),
                    probe.triangle_count(),
                    user,
                    None,
                    &mut d,
                )
            }
        };
        assert_eq!(status, MwStatus::Ok);
        let mut mesh = null_mut();
        let mut scene = Scene::new(&device)?;
        let mut id = 0;
        // SAFETY: the arrays hold what the counts say; live handles, the displacement freed
        // once (the mesh keeps its own reference).
        unsafe {
            let status = mw_mesh_new(
                positions.as_ptr(),
                normals.as_ptr(),
                null_mut(),
                data.positions.len(),
                indices.as_ptr(),
                data.triangles.len(),
                n,
                d,
                &mut mesh,
            );
            assert_eq!(status, MwStatus::Ok);
            mw_displacement_free(d);
            assert_eq!(mw_mesh_attach(mesh, scene.as_raw(), &mut id), MwStatus::Ok);
            mw_mesh_free(mesh);
        }
        scene.commit()?;
        scenes.push((scene, id));
    }
    let rust = std::sync::Arc::new(DisplacedMesh::new(
        data.clone(),
        n,
        spec.displacement.clone(),
    )?);
    let rust_scene = microwalk::lab::compare::walk_scene(&device, &rust)?;
    let rays = microwalk::lab::metrics::camera_rays(&spec.camera, width, width * 3 / 4);
    for pass in 0..passes {
        let mut line = format!("pass {pass}:");
        let all = [
            (&scenes[0].0, "single points"),
            (&scenes[1].0, "8 points"),
            (&rust_scene, "Rust"),
        ];
        for (scene, name) in all {
            let start = Instant::now();
            let hits = rays
                .iter()
                .filter(|r| scene.intersect1(r).is_some())
                .count();
            let ns = start.elapsed().as_nanos() as f64 / rays.len() as f64;
            line += &format!("  {name} {ns:.0} ns a ray ({hits} hits)");
        }
        println!("{line}");
    }
    for (scene, id) in &scenes {
        // SAFETY: a live scene no thread traces now; the geometry attached by `mw_mesh_attach`.
        assert_eq!(unsafe { mw_detach(scene.as_raw(), *id) }, MwStatus::Ok);
    }
    Ok(())
}
