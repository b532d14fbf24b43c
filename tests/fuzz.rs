//! Property-based fuzzing (proptest; `cargo fuzz` needs a nightly toolchain and `cargo-fuzz`,
//! which this project does not require) of the two entry points that take outside data: the
//! constructor, with arbitrary small meshes, resolutions and displacements, and the ray query,
//! with arbitrary ray bits. Neither may panic; a built mesh must trace; a hit must lie within
//! `[tnear, tfar]`; callbacks must record no panic.
//!
//! `PROPTEST_CASES=100000 cargo test --release --test fuzz` runs longer.

use std::sync::{Arc, OnceLock};

use glam::{Vec2, Vec3};
use microwalk::displacement::{Builtin, Constant, Sine};
use microwalk::embree::{Device, Ray, Scene};
use microwalk::geometry::callback_log;
use microwalk::lab::compare::walk_scene;
use microwalk::mesh::{DisplacedMesh, MeshData};
use proptest::prelude::*;

/// Floats of every kind: ordinary small values most of the time, and any bit pattern
/// (NaN, infinities, subnormals, huge) otherwise.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -4.0f32..4.0,
        1 => proptest::num::f32::ANY,
        1 => any::<u32>().prop_map(f32::from_bits),
        1 => Just(0.0f32),
    ]
}

fn vec3() -> impl Strategy<Value = Vec3> {
    (float(), float(), float()).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn mesh_data() -> impl Strategy<Value = MeshData> {
    (1usize..7).prop_flat_map(|vertices| {
        (
            proptest::collection::vec(vec3(), vertices),
            proptest::collection::vec(vec3(), vertices),
            proptest::option::of(proptest::collection::vec(
                (float(), float()).prop_map(|(u, v)| Vec2::new(u, v)),
                vertices,
            )),
            proptest::collection::vec([0u32..8, 0u32..8, 0u32..8], 0..6),
        )
            .prop_map(|(positions, normals, uvs, triangles)| MeshData {
                positions,
                normals,
                uvs,
                triangles,
            })
    })
}

fn displacement() -> impl Strategy<Value = Builtin> {
    prop_oneof![
        float().prop_map(|h| Builtin::Constant(Constant(h))),
        (float(), float(), vec3()).prop_map(|(amplitude, frequency, axis)| Builtin::Sine(Sine {
            amplitude,
            frequency,
            axis,
        })),
    ]
}

fn device() -> &'static Device {
    static DEVICE: OnceLock<Device> = OnceLock::new();
    DEVICE.get_or_init(|| Device::new().unwrap())
}

fn in_range(ray: &Ray, t: f32) -> bool {
    t.is_finite() && t >= ray.tnear && t <= ray.tfar
}

proptest! {
    // 512 cases by default; PROPTEST_CASES sets more for a longer run.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(512),
        ..ProptestConfig::default()
    })]

    /// The constructor returns an error or a mesh that traces: never a panic.
    #[test]
    fn constructor_never_panics(data in mesh_data(), n in 0u32..20, d in displacement(),
                                rays in proptest::collection::vec((vec3(), vec3()), 4)) {
        let Ok(mesh) = DisplacedMesh::new(data, n, d) else { return Ok(()); };
        let mesh = Arc::new(mesh);
        let scene = walk_scene(device(), &mesh).unwrap();
        for (o, dir) in rays {
            let ray = Ray::new(o, dir);
            if let Some(h) = scene.intersect1(&ray) {
                prop_assert!(in_range(&ray, h.t), "{ray:?} {h:?}");
            }
            let _ = scene.occluded1(&ray);
        }
        let log = callback_log(scene.geometry(0).unwrap()).unwrap();
        prop_assert!(log.take_error().is_none());
    }

    /// Arbitrary rays at a fixed displaced sphere: no panic, hits within [tnear, tfar].
    #[test]
    fn rays_never_panic(o in vec3(), dir in vec3(), tnear in float(), tfar in float()) {
        static SCENE: OnceLock<Scene> = OnceLock::new();
        let scene = SCENE.get_or_init(|| {
            let spec = microwalk::lab::scenes::sphere(1);
            let mesh = Arc::new(DisplacedMesh::new(spec.mesh, 8, spec.displacement).unwrap());
            walk_scene(device(), &mesh).unwrap()
        });
        for ray in [Ray::new(o, dir), Ray::new(o, dir).segment(tnear, tfar)] {
            if let Some(h) = scene.intersect1(&ray) {
                prop_assert!(in_range(&ray, h.t), "{ray:?} {h:?}");
            }
            let _ = scene.occluded1(&ray);
        }
        let log = callback_log(scene.geometry(0).unwrap()).unwrap();
        prop_assert!(log.take_error().is_none());
    }
}
