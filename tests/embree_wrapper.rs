//! The safe Embree layer against the real library: hits, misses, errors, memory.

use glam::Vec3;
use microwalk::embree::{Device, Geometry, GeometryKind, INVALID_ID, Ray, Scene};
use microwalk::{Error, ffi};

/// Two triangles making the unit square in the z = 0 plane, split along its diagonal.
fn two_triangles(device: &Device) -> Geometry {
    let mut g = Geometry::new(device, GeometryKind::Triangle).unwrap();
    g.set_vertices(&[
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(1.0, 1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    ])
    .unwrap();
    g.set_triangles(&[[0, 1, 2], [0, 2, 3]]).unwrap();
    g
}

#[test]
fn device_reports_embree_4() {
    let device = Device::new().unwrap();
    assert!(device.version() >= 40000, "version {}", device.version());
}

#[test]
fn two_triangle_scene_is_hit_at_expected_t_prim_and_normal() {
    let device = Device::new().unwrap();
    let mut scene = Scene::new(&device).unwrap();
    let id = scene.attach(two_triangles(&device)).unwrap();
    scene.commit().unwrap();

    // Below the diagonal y < x: triangle 0. Above: triangle 1.
    let hit = scene
        .intersect1(&Ray::new(Vec3::new(0.75, 0.25, 2.0), -Vec3::Z))
        .unwrap();
    assert_eq!(hit.geom_id, id);
    assert_eq!(hit.prim_id, 0);
    assert!((hit.t - 2.0).abs() < 1e-6, "t = {}", hit.t);
    assert_eq!(hit.inst_id, INVALID_ID);
    // Embree's Ng for (p0, p1, p2) is (p1 - p0) x (p2 - p0): +z for these counter-clockwise
    // triangles.
    let n = hit.ng.normalize();
    assert!((n - Vec3::Z).length() < 1e-6, "Ng = {:?}", hit.ng);
    // u, v: barycentrics of p1 and p2 in triangle 0 at (0.75, 0.25): 0.5 and 0.25.
    assert!(
        (hit.u - 0.5).abs() < 1e-6 && (hit.v - 0.25).abs() < 1e-6,
        "{hit:?}"
    );

    let hit = scene
        .intersect1(&Ray::new(Vec3::new(0.2, 0.7, -3.0), Vec3::Z))
        .unwrap();
    assert_eq!(hit.prim_id, 1);
    assert!((hit.t - 3.0).abs() < 1e-6);

    assert!(scene.occluded1(&Ray::new(Vec3::new(0.2, 0.7, -3.0), Vec3::Z)));
    assert!(!scene.occluded1(&Ray::new(Vec3::new(0.2, 0.7, -3.0), Vec3::Z).segment(0.0, 2.9)));
}

#[test]
fn a_miss_reports_no_hit() {
    let device = Device::new().unwrap();
    let mut scene = Scene::new(&device).unwrap();
    scene.attach(two_triangles(&device)).unwrap();
    scene.commit().unwrap();
    assert_eq!(
        scene.intersect1(&Ray::new(Vec3::new(1.5, 0.5, 1.0), -Vec3::Z)),
        None
    );
    assert_eq!(
        scene.intersect1(&Ray::new(Vec3::new(0.5, 0.5, 1.0), Vec3::Z)),
        None
    );
    assert!(!scene.occluded1(&Ray::new(Vec3::new(1.5, 0.5, 1.0), -Vec3::Z)));
}

#[test]
fn packets_agree_with_single_rays() {
    let device = Device::new().unwrap();
    let mut scene = Scene::new(&device).unwrap();
    scene.attach(two_triangles(&device)).unwrap();
    scene.commit().unwrap();
    for width in [4usize, 8, 16] {
        let rays: Vec<Option<Ray>> = (0..width)
            .map(|i| {
                let x = -0.2 + 1.4 * i as f32 / width as f32;
                (i % 3 != 2).then(|| Ray::new(Vec3::new(x, 0.3, 1.0), -Vec3::Z))
            })
            .collect();
        let packet = scene.intersect_packet(&rays);
        let occluded = scene.occluded_packet(&rays);
        for (i, ray) in rays.iter().enumerate() {
            let single = ray.and_then(|r| scene.intersect1(&r));
            assert_eq!(packet[i], single, "width {width} lane {i}");
            assert_eq!(occluded[i], single.is_some(), "width {width} lane {i}");
        }
    }
}

#[test]
fn invalid_calls_come_back_as_embree_errors() {
    let device = Device::new().unwrap();
    let mut g = Geometry::new(&device, GeometryKind::Triangle).unwrap();
    // A triangle mesh has no user primitive count.
    let e = g.set_user_primitive_count(3).unwrap_err();
    assert_embree_error(&e, ffi::RTC_ERROR_INVALID_OPERATION);
    // A triangle mesh has one index buffer slot, 0.
    let e = g
        .set_buffer(
            ffi::RTC_BUFFER_TYPE_INDEX,
            7,
            ffi::RTC_FORMAT_UINT3,
            &[[0u32; 3]],
        )
        .unwrap_err();
    assert_embree_error(&e, ffi::RTC_ERROR_INVALID_ARGUMENT);
    // The errors were consumed: the device is clean again.
    device.check().unwrap();
}

fn assert_embree_error(e: &Error, expected: u32) {
    match e {
        Error::Embree {
            code,
            name,
            message,
        } => {
            assert_eq!(*code, expected, "{name}: {message}");
            assert!(name.starts_with("RTC_ERROR_"), "{name}");
            assert!(!message.is_empty());
            assert!(e.to_string().contains(name.as_str()), "{e}");
        }
        other => panic!("expected an Embree error, got {other:?}"),
    }
}

#[test]
fn invalid_device_config_is_an_error() {
    match Device::with_config("threads=notanumber,frobnicate=1") {
        Err(Error::Embree { code, .. }) => assert_ne!(code, ffi::RTC_ERROR_NONE),
        Ok(_) => panic!("an invalid config string made a device"),
        Err(e) => panic!("unexpected error {e}"),
    }
}

#[test]
fn memory_counter_rises_on_commit_and_returns_after_release() {
    let device = Device::new().unwrap();
    let start = device.memory().current();
    {
        let mut scene = Scene::new(&device).unwrap();
        let mut g = Geometry::new(&device, GeometryKind::Triangle).unwrap();
        // Enough triangles that Embree must allocate for the BVH.
        let n = 64;
        let mut v = Vec::new();
        let mut t = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let b = v.len() as u32;
                v.push(Vec3::new(i as f32, j as f32, 0.0));
                v.push(Vec3::new(i as f32 + 1.0, j as f32, 0.0));
                v.push(Vec3::new(i as f32, j as f32 + 1.0, 0.0));
                t.push([b, b + 1, b + 2]);
            }
        }
        g.set_vertices(&v).unwrap();
        g.set_triangles(&t).unwrap();
        scene.attach(g).unwrap();
        scene.commit().unwrap();
        let during = device.memory().current();
        assert!(
            during > start + 10_000,
            "memory {start} -> {during} after commit"
        );
        assert!(device.memory().peak() >= during);
    }
    assert_eq!(
        device.memory().current(),
        start,
        "memory not returned after release"
    );
}
