//! The walk inside Embree: ray packets, filter functions, instances, threads and panics.

use std::sync::Arc;

use glam::{Affine3A, Quat, Vec3};
use microwalk::displacement::{BasePoint, BaseTriangle, Displacement};
use microwalk::embree::{Device, Geometry, GeometryKind, Hit, INVALID_ID, Ray, Scene};
use microwalk::error::Error;
use microwalk::ffi;
use microwalk::geometry::{callback_log, user_geometry};
use microwalk::lab::compare::{pretess_scene, walk_scene};
use microwalk::lab::{rays, scenes};
use microwalk::mesh::DisplacedMesh;

fn sphere(n: u32) -> Arc<DisplacedMesh<microwalk::displacement::Builtin>> {
    let spec = scenes::sphere(2);
    Arc::new(DisplacedMesh::new(spec.mesh, n, spec.displacement).unwrap())
}

#[test]
fn packets_of_4_8_16_agree_with_single_rays() {
    let device = Device::new().unwrap();
    let mesh = sphere(8);
    let scene = walk_scene(&device, &mesh).unwrap();
    let rays = rays::random_rays(&mesh, 16 * 64, 11);
    for width in [4usize, 8, 16] {
        for (c, chunk) in rays.chunks(width).enumerate() {
            // Leave some lanes invalid.
            let lanes: Vec<Option<Ray>> = chunk
                .iter()
                .enumerate()
                .map(|(i, r)| ((i + c) % 5 != 4).then_some(*r))
                .collect();
            let hits = scene.intersect_packet(&lanes);
            let occluded = scene.occluded_packet(&lanes);
            for (i, lane) in lanes.iter().enumerate() {
                let single = lane.and_then(|r| scene.intersect1(&r));
                assert_eq!(hits[i], single, "width {width} chunk {c} lane {i}");
                assert_eq!(occluded[i], lane.is_some_and(|r| scene.occluded1(&r)));
                assert_eq!(
                    occluded[i],
                    single.is_some(),
                    "width {width} chunk {c} lane {i}"
                );
            }
        }
    }
}

/// Rejects every hit.
unsafe extern "C" fn reject_all(args: *const ffi::RTCFilterFunctionNArguments) {
    // SAFETY: Embree passes valid filter arguments whose `valid` has `N` entries.
    unsafe {
        let args = &*args;
        for i in 0..args.N as usize {
            *args.valid.add(i) = 0;
        }
    }
}

/// Rejects hits on front faces (geometric normal against the ray), so rays pass through the
/// near side of a closed surface and hit its far side from inside.
unsafe extern "C" fn reject_front_faces(args: *const ffi::RTCFilterFunctionNArguments) {
    // SAFETY: valid arguments for `N` lanes; RTCRayN and RTCHitN are SoA arrays of `N` floats
    // per field (rtcore_ray.h): dir is fields 4..7 of the ray, Ng fields 0..3 of the hit.
    unsafe {
        let args = &*args;
        let n = args.N as usize;
        let (ray, hit) = (args.ray as *const f32, args.hit as *const f32);
        for i in 0..n {
            let d = [4, 5, 6].map(|f| *ray.add(f * n + i));
            let g = [0, 1, 2].map(|f| *hit.add(f * n + i));
            if d[0] * g[0] + d[1] * g[1] + d[2] * g[2] < 0.0 {
                *args.valid.add(i) = 0;
            }
        }
    }
}

fn filtered_scene(device: &Device, mut g: Geometry, filter: ffi::RTCFilterFunctionN) -> Scene {
    g.set_intersect_filter(filter);
    g.set_occluded_filter(filter);
    let mut scene = Scene::new(device).unwrap();
    scene.set_flags(ffi::RTC_SCENE_FLAG_ROBUST);
    scene.attach(g).unwrap();
    scene.commit().unwrap();
    scene
}

#[test]
fn a_filter_rejecting_every_hit_lets_rays_pass_through() {
    let device = Device::new().unwrap();
    let mesh = sphere(4);
    let plain = walk_scene(&device, &mesh).unwrap();
    let scene = filtered_scene(
        &device,
        user_geometry(&device, mesh.clone()).unwrap(),
        Some(reject_all),
    );
    let rays = rays::random_rays(&mesh, 2000, 5);
    let hit = rays
        .iter()
        .filter(|r| plain.intersect1(r).is_some())
        .count();
    assert!(hit > 1000, "only {hit} rays hit without the filter");
    for r in &rays {
        assert_eq!(scene.intersect1(r), None);
        assert!(!scene.occluded1(r));
    }
}

/// Ray `i` of a spiral of rays from three radii out (about `centre`) towards points within half
/// a unit of the centre.
fn towards_the_middle(i: u32, centre: Vec3, radius: f32) -> Ray {
    let a = i as f32 * 2.399;
    let origin = centre + Vec3::new(a.cos(), a.sin(), 0.3 * (a * 0.7).sin()) * 3.0 * radius;
    let target = centre + Vec3::new((a * 1.3).sin(), (a * 0.9).cos(), (a * 2.1).sin()) * 0.5;
    Ray::new(origin, target - origin)
}

#[test]
fn a_filter_rejecting_front_faces_finds_the_same_back_faces_as_pretess() {
    let device = Device::new().unwrap();
    let mesh = sphere(6);
    let walk = filtered_scene(
        &device,
        user_geometry(&device, mesh.clone()).unwrap(),
        Some(reject_front_faces),
    );
    let pre = filtered_scene(
        &device,
        microwalk::pretess::geometry(&device, &mesh, 1 << 30).unwrap(),
        Some(reject_front_faces),
    );
    let (centre, radius) = rays::bounding_sphere(&mesh);
    let mut through = 0;
    for i in 0..3000 {
        // From outside towards the sphere: the first accepted hit is on the far side.
        let ray = towards_the_middle(i, centre, radius);
        let (w, p) = (walk.intersect1(&ray), pre.intersect1(&ray));
        assert_eq!(
            w.is_some(),
            p.is_some(),
            "ray {i}: walk {w:?} pretess {p:?}"
        );
        if let (Some(w), Some(p)) = (w, p) {
            through += 1;
            assert!(
                (w.t - p.t).abs() <= 1e-5 * (1.0 + p.t),
                "ray {i}: walk {w:?} pretess {p:?}"
            );
            assert!(w.ng.dot(ray.dir) >= 0.0);
        }
        assert_eq!(walk.occluded1(&ray), pre.occluded1(&ray), "ray {i}");
    }
    assert!(through > 2500, "only {through} rays reached a back face");
}

/// The scene `trace_then_reject_front_faces` traces its probes in, and what they hit.
type Probed = (Option<Arc<Scene>>, Vec<(Ray, Option<Hit>)>);

thread_local! {
    static PROBED: std::cell::RefCell<Probed> = const { std::cell::RefCell::new((None, Vec::new())) };
}

/// A ray other than the one tested (with origin `o` and direction `d`), towards the sphere
/// (about the origin) from the other side.
fn probe(o: Vec3, d: Vec3) -> Ray {
    Ray::new(-o, o + 0.1 * d.normalize() + Vec3::new(0.1, -0.05, 0.02))
}

/// Traces a probe ray (another walk, on this thread, while the walk that called this filter
/// holds its prepared ray) for each candidate, then rejects front faces as
/// `reject_front_faces` does.
unsafe extern "C" fn trace_then_reject_front_faces(args: *const ffi::RTCFilterFunctionNArguments) {
    // SAFETY: as in `reject_front_faces`; org is fields 0..3 of the ray.
    unsafe {
        let a = &*args;
        let n = a.N as usize;
        let ray = a.ray as *const f32;
        for i in 0..n {
            if *a.valid.add(i) == 0 {
                continue;
            }
            let o = Vec3::from([0, 1, 2].map(|f| *ray.add(f * n + i)));
            let d = Vec3::from([4, 5, 6].map(|f| *ray.add(f * n + i)));
            let probe = probe(o, d);
            PROBED.with(|p| {
                let mut p = p.borrow_mut();
                let hit = p.0.as_ref().expect("a probe scene").intersect1(&probe);
                p.1.push((probe, hit));
            });
        }
        reject_front_faces(args);
    }
}

/// A filter function that traces rays through the walk (nested inside the walk that offered
/// the hit, on the same thread, which keeps its prepared ray meanwhile) changes neither the
/// outer hits nor the inner ones.
#[test]
fn a_filter_tracing_rays_through_the_walk_changes_no_hit() {
    let device = Device::new().unwrap();
    let mesh = sphere(6);
    let plain = Arc::new(walk_scene(&device, &mesh).unwrap());
    let rejecting = filtered_scene(
        &device,
        user_geometry(&device, mesh.clone()).unwrap(),
        Some(reject_front_faces),
    );
    let probing = filtered_scene(
        &device,
        user_geometry(&device, mesh.clone()).unwrap(),
        Some(trace_then_reject_front_faces),
    );
    PROBED.with(|p| p.borrow_mut().0 = Some(plain.clone()));
    let (centre, radius) = rays::bounding_sphere(&mesh);
    let mut through = 0;
    for i in 0..1500 {
        let ray = towards_the_middle(i, centre, radius);
        let want = rejecting.intersect1(&ray);
        assert_eq!(probing.intersect1(&ray), want, "ray {i}");
        assert_eq!(
            probing.occluded1(&ray),
            rejecting.occluded1(&ray),
            "ray {i}"
        );
        through += want.is_some() as usize;
    }
    assert!(through > 1200, "only {through} rays reached a back face");
    let probes = PROBED.with(|p| std::mem::take(&mut p.borrow_mut().1));
    assert!(probes.len() > 2 * through, "{} probes", probes.len());
    let hits = probes.iter().filter(|(_, h)| h.is_some()).count();
    assert!(
        hits > probes.len() / 4,
        "{hits} of {} probes hit",
        probes.len()
    );
    for (probe, hit) in &probes {
        assert_eq!(plain.intersect1(probe), *hit, "{probe:?}");
    }
}

fn instanced(device: &Device, object: Scene, xfm: &Affine3A) -> (Scene, u32) {
    let mut inst = Geometry::new(device, GeometryKind::Instance).unwrap();
    inst.set_instanced_scene(Arc::new(object)).unwrap();
    inst.set_transform(xfm).unwrap();
    let mut world = Scene::new(device).unwrap();
    // A plain triangle first, so the instance's id is not 0.
    let mut tri = Geometry::new(device, GeometryKind::Triangle).unwrap();
    tri.set_vertices(&[
        Vec3::new(50.0, 0.0, 0.0),
        Vec3::new(51.0, 0.0, 0.0),
        Vec3::new(50.0, 1.0, 0.0),
    ])
    .unwrap();
    tri.set_triangles(&[[0, 1, 2]]).unwrap();
    world.attach(tri).unwrap();
    let id = world.attach(inst).unwrap();
    world.commit().unwrap();
    (world, id)
}

#[test]
fn under_an_instance_the_hit_is_transformed_and_carries_the_inst_id() {
    let device = Device::new().unwrap();
    let mesh = sphere(8);
    let xfm = Affine3A::from_scale_rotation_translation(
        Vec3::splat(2.5),
        Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 1.1),
        Vec3::new(10.0, -4.0, 3.0),
    );
    let (world, inst_id) = instanced(&device, walk_scene(&device, &mesh).unwrap(), &xfm);
    let object = walk_scene(&device, &mesh).unwrap();
    let (pre_world, _) = instanced(
        &device,
        pretess_scene(&device, &mesh, 1 << 30).unwrap(),
        &xfm,
    );
    let mut hits = 0;
    for r in rays::random_rays(&mesh, 3000, 9) {
        let world_ray = Ray::new(xfm.transform_point3(r.origin), xfm.transform_vector3(r.dir));
        let w = world.intersect1(&world_ray);
        let o = object.intersect1(&r);
        let p = pre_world.intersect1(&world_ray);
        assert_eq!(w.is_some(), o.is_some(), "{r:?}");
        assert_eq!(w.is_some(), p.is_some(), "{r:?}");
        let (Some(w), Some(o), Some(p)) = (w, o, p) else {
            continue;
        };
        hits += 1;
        assert_eq!(w.inst_id, inst_id);
        assert_eq!(o.inst_id, INVALID_ID);
        assert_eq!((w.geom_id, w.prim_id), (o.geom_id, o.prim_id));
        // The instanced walk equals instanced pretess (the same transformed ray, the same
        // microtriangles). Against the untransformed walk, Embree's instance transform rounds
        // the ray: at grazing incidence that moves t by a few 1e-5, so there only the point is
        // compared, below.
        assert!(
            (w.t - p.t).abs() <= 2e-5 * (1.0 + p.t),
            "walk {w:?} pretess {p:?}"
        );
        // Embree reports instanced normals in object space, as pretess shows.
        assert!(
            w.ng.normalize().dot(p.ng.normalize()) > 0.999,
            "walk {w:?} pretess {p:?}"
        );
        let world_hit = world_ray.at(w.t);
        assert!((xfm.inverse().transform_point3(world_hit) - r.at(o.t)).length() < 1e-4);
    }
    assert!(hits > 1500);
}

/// A primary-ray image as raw bytes: t, primID, u, v per pixel.
fn image_bytes(scene: &Scene, camera: &scenes::Camera, size: u32) -> Vec<u8> {
    use rayon::prelude::*;
    (0..size * size)
        .into_par_iter()
        .flat_map_iter(|p| {
            let (x, y) = ((p % size) as f32, (p / size) as f32);
            let h = scene.intersect1(&Ray::new(camera.eye, camera.dir(x, y, size, size)));
            let (t, prim, u, v) = h.map_or((-1.0, u32::MAX, 0.0, 0.0), |h: Hit| {
                (h.t, h.prim_id, h.u, h.v)
            });
            [t.to_bits(), prim, u.to_bits(), v.to_bits()]
                .into_iter()
                .flat_map(u32::to_le_bytes)
        })
        .collect()
}

#[test]
fn an_image_from_two_threads_equals_one_from_one_thread() {
    let device = Device::with_config("threads=2").unwrap();
    let spec = scenes::builtin("terrain").unwrap();
    let camera = spec.camera;
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 16, spec.displacement).unwrap());
    let scene = walk_scene(&device, &mesh).unwrap();
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let one = pool(1).install(|| image_bytes(&scene, &camera, 96));
    let two = pool(2).install(|| image_bytes(&scene, &camera, 96));
    assert_eq!(one.len(), 96 * 96 * 16);
    assert!(one == two, "images differ");
    let hit_pixels = one.chunks(16).filter(|p| p[4..8] != [255; 4]).count();
    assert!(hit_pixels > 96 * 96 / 4, "only {hit_pixels} pixels hit");
}

/// A displacement that panics on part of the mesh.
struct Panicky;

impl Displacement for Panicky {
    fn height(&self, at: &BasePoint) -> f32 {
        if at.position.x > 0.5 {
            panic!("height asked at x = {} > 0.5", at.position.x);
        }
        0.01
    }

    fn bounds(&self, _: &BaseTriangle) -> [f32; 2] {
        [0.0, 0.02]
    }
}

#[test]
fn a_panic_in_a_callback_reports_no_hit_and_is_recorded() {
    let device = Device::new().unwrap();
    let spec = scenes::sphere(1);
    let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 4, Panicky).unwrap());
    let mut scene = Scene::new(&device).unwrap();
    let id = scene.attach(user_geometry(&device, mesh).unwrap()).unwrap();
    scene.commit().unwrap();
    let log = callback_log(scene.geometry(id).unwrap()).unwrap().clone();
    assert!(log.take_error().is_none());
    // Far from x > 0.5: hits as usual.
    let left = scene
        .intersect1(&Ray::new(Vec3::new(-3.0, 0.0, 0.0), Vec3::X))
        .unwrap();
    assert!((left.t - (3.0 - 1.01)).abs() < 0.02, "{left:?}");
    assert!(log.take_error().is_none());
    // Into the panicking half: no hit, no crash, and the panic is recorded.
    let right = scene.intersect1(&Ray::new(Vec3::new(3.0, 0.0, 0.0), -Vec3::X));
    let shadow = scene.occluded1(&Ray::new(Vec3::new(3.0, 0.1, 0.0), -Vec3::X).segment(0.0, 2.5));
    match log.take_error() {
        Some(Error::CallbackPanic(text)) => assert!(text.contains("> 0.5"), "{text}"),
        other => {
            panic!("expected a recorded panic, got {other:?} (hit {right:?}, shadow {shadow})")
        }
    }
    // The ray may still hit the far side (x < 0.5) after the near side's walk panicked.
    if let Some(h) = right {
        assert!(h.t > 3.0, "{h:?}");
    }
}

/// What the walk prepares per triangle for a ray is kept on its thread while Embree asks about
/// the triangle's other patches for the same ray: a ray traced through one mesh and at once
/// through another (the same triangles at another resolution: the same triangle is often the
/// last of one and the first of the other) gets each mesh's own hits, as when the meshes are
/// traced one after the other. Both meshes' patches split (128 cells a side), so the
/// hierarchy's hulls order their regions.
#[test]
fn a_ray_traced_through_two_meshes_in_turn_gets_each_ones_hits() {
    let device = Device::new().unwrap();
    let spec = scenes::builtin("terrain").unwrap();
    let at = |n: u32, patches: u32| {
        let mesh = DisplacedMesh::builder(spec.mesh.clone(), spec.displacement.clone())
            .resolution(n)
            .patches(patches)
            .build()
            .unwrap();
        assert!(mesh.splits(&mesh.patch(0)));
        Arc::new(mesh)
    };
    let (a, b) = (at(1024, 8), at(512, 4));
    let rays = rays::random_rays(&a, 3000, 5);
    let (a, b) = (
        walk_scene(&device, &a).unwrap(),
        walk_scene(&device, &b).unwrap(),
    );
    let in_turn: Vec<_> = rays
        .iter()
        .map(|r| (a.intersect1(r), b.intersect1(r)))
        .collect();
    let apart: Vec<_> = rays.iter().map(|r| a.intersect1(r)).collect();
    let apart = apart.into_iter().zip(rays.iter().map(|r| b.intersect1(r)));
    let mut both = 0;
    for (i, (turn, apart)) in in_turn.iter().zip(apart).enumerate() {
        assert_eq!(*turn, apart, "ray {i}");
        both += (turn.0.is_some() && turn.1.is_some()) as usize;
    }
    assert!(both > rays.len() / 4, "only {both} rays hit both meshes");
}
