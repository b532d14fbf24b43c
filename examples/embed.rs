//! Adds displaced geometry to an Embree device and scene that the renderer owns and traces
//! through its own bindings (here the raw `microwalk::ffi` calls stand in for them): one mesh
//! attached to the scene directly, and the same mesh twice more through instances of a child
//! scene. Then it traces a ray at each copy and gives everything back.
//!
//! ```sh
//! cargo run --release --example embed -- [--n N]
//! ```

use std::process::ExitCode;
use std::ptr::null_mut;
use std::sync::Arc;

use microwalk::ffi;
use microwalk::glam::{Affine3A, Mat4, Vec3};
use microwalk::{DisplacedMesh, Hit, MeshData, Ray, Shader, Sine, embed};

fn parse_args() -> Result<u32, String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match &args[..] {
        [] => Ok(32),
        [flag, n] if flag == "--n" => n.parse().map_err(|e| format!("--n {n:?}: {e}")),
        _ => Err("usage: embed [--n N]".into()),
    }
}

/// An octahedron with its radial vertex normals.
fn octahedron() -> MeshData {
    let positions = vec![Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z];
    MeshData {
        normals: positions.clone(),
        positions,
        uvs: None,
        triangles: vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ],
    }
}

/// What the renderer's own code does: trace a ray with `rtcIntersect1`.
fn intersect(scene: ffi::RTCScene, ray: &Ray) -> Option<Hit> {
    let mut rh = ray.to_raw_hit();
    // SAFETY: `scene` is a committed scene and `rh` an initialised RTCRayHit of the same
    // Embree headers; no intersection arguments.
    unsafe { ffi::rtcIntersect1(scene, &mut rh, null_mut()) };
    Hit::from_raw(&rh)
}

/// Makes an instance of `child` moved by `xfm`, attached to `scene`; returns its geomID.
///
/// # Safety
/// `device`, `scene` and `child` are live handles of one device; `scene` is not being traced.
unsafe fn add_instance(
    device: ffi::RTCDevice,
    scene: ffi::RTCScene,
    child: ffi::RTCScene,
    xfm: Affine3A,
) -> u32 {
    let m = Mat4::from(xfm).to_cols_array();
    // SAFETY: the caller's contract; Embree copies the transform, and the scene takes its own
    // reference to the instance before ours is released.
    unsafe {
        let instance = ffi::rtcNewGeometry(device, ffi::RTC_GEOMETRY_TYPE_INSTANCE);
        ffi::rtcSetGeometryInstancedScene(instance, child);
        ffi::rtcSetGeometryTransform(
            instance,
            0,
            ffi::RTC_FORMAT_FLOAT4X4_COLUMN_MAJOR,
            m.as_ptr().cast(),
        );
        ffi::rtcCommitGeometry(instance);
        let id = ffi::rtcAttachGeometry(scene, instance);
        ffi::rtcReleaseGeometry(instance);
        id
    }
}

/// The renderer's Embree handles, and what microwalk made on them.
struct Handles {
    device: ffi::RTCDevice,
    scene: ffi::RTCScene,
    child: ffi::RTCScene,
    /// The geomID of the mesh attached to `scene` by `embed::attach`.
    direct: Option<u32>,
    /// The geometry made by `embed::new_geometry`, attached to `child`.
    geometry: Option<ffi::RTCGeometry>,
}

impl Handles {
    /// Gives everything back: the attached geometry by `embed::detach`, the scenes, then our
    /// own geometry once no scene can trace it, then the device.
    ///
    /// # Safety
    /// No ray is being traced, and the handles are live.
    unsafe fn release(self) -> Result<(), String> {
        // SAFETY: the caller's contract; each handle is released once.
        unsafe {
            let detached = match self.direct {
                Some(id) => embed::detach(self.scene, id).map_err(|e| e.to_string()),
                None => Ok(()),
            };
            ffi::rtcReleaseScene(self.scene);
            ffi::rtcReleaseScene(self.child);
            let released = match self.geometry {
                Some(g) => embed::release_geometry(g).map_err(|e| e.to_string()),
                None => Ok(()),
            };
            ffi::rtcReleaseDevice(self.device);
            detached.and(released)
        }
    }
}

/// Adds the mesh to the renderer's scene directly and, through a child scene, as two
/// instances; traces a ray at each copy and prints the hits.
///
/// # Safety
/// The handles are live and nothing traces them meanwhile.
unsafe fn trace(
    h: &mut Handles,
    mesh: &Arc<DisplacedMesh<Sine>>,
    shader: &Shader<Sine>,
) -> Result<(), String> {
    // SAFETY: the caller's contract; microwalk's geometries are recorded in `h` as soon as they
    // exist, so `release` gives them back whatever happens next.
    unsafe {
        // The mesh itself, at the origin: microwalk makes the geometry and attaches it.
        let direct = embed::attach(h.scene, mesh.clone()).map_err(|e| e.to_string())?;
        h.direct = Some(direct);

        // Two more copies: one geometry in a child scene, instanced twice.
        let geometry = embed::new_geometry(h.device, mesh.clone()).map_err(|e| e.to_string())?;
        h.geometry = Some(geometry);
        ffi::rtcAttachGeometry(h.child, geometry);
        ffi::rtcCommitScene(h.child);
        let moved = [Vec3::new(3.0, 0.0, 0.0), Vec3::new(-3.0, 0.0, 0.0)];
        let left = add_instance(
            h.device,
            h.scene,
            h.child,
            Affine3A::from_translation(moved[0]),
        );
        let turned = Affine3A::from_scale_rotation_translation(
            Vec3::splat(0.5),
            microwalk::glam::Quat::from_rotation_z(0.5),
            moved[1],
        );
        let right = add_instance(h.device, h.scene, h.child, turned);
        ffi::rtcCommitScene(h.scene);
        if ffi::rtcGetDeviceError(h.device) != ffi::RTC_ERROR_NONE {
            return Err("Embree reported an error while building the scene".into());
        }
        println!(
            "scene: mesh as geometry {direct}, instances {left} and {right}; {} geometries \
             registered with microwalk",
            embed::registered_count()
        );

        for (name, at) in [
            ("direct", Vec3::ZERO),
            ("instance", moved[0]),
            ("instance", moved[1]),
        ] {
            let ray = Ray::new(at + Vec3::new(0.1, 0.2, 5.0), -Vec3::Z);
            match intersect(h.scene, &ray) {
                None => println!("{name}: miss"),
                Some(hit) => {
                    // Instanced hits carry the instance's id; prim and (u, v) are the mesh's,
                    // so shading is in the mesh's own space.
                    let s = shader
                        .shade(hit.prim_id, hit.u, hit.v)
                        .map_err(|e| e.to_string())?;
                    let instance = if hit.inst_id == microwalk::embree::INVALID_ID {
                        "none".to_string()
                    } else {
                        hit.inst_id.to_string()
                    };
                    println!(
                        "{name}: geometry {} instance {instance} triangle {} t {:.4} \
                         object-space normal {}",
                        hit.geom_id, hit.prim_id, hit.t, s.normal
                    );
                }
            }
        }
        match embed::take_callback_error(geometry) {
            Some(e) => Err(format!("a callback failed: {e}")),
            None => Ok(()),
        }
    }
}

fn run(n: u32) -> Result<(), String> {
    let ripple = Sine {
        amplitude: 0.05,
        frequency: 2.0,
        axis: Vec3::new(0.6, 0.8, 0.0),
    };
    let mesh = DisplacedMesh::builder(octahedron(), ripple)
        .resolution(n)
        .build()
        .map_err(|e| e.to_string())?;
    let mesh = Arc::new(mesh);
    let shader = Shader::new(mesh.clone());

    // SAFETY: a device and scenes made with Embree's own calls, released once by `release`.
    let mut handles = unsafe {
        let device = ffi::rtcNewDevice(c"".as_ptr());
        if device.is_null() {
            return Err("rtcNewDevice failed".into());
        }
        Handles {
            device,
            scene: ffi::rtcNewScene(device),
            child: ffi::rtcNewScene(device),
            direct: None,
            geometry: None,
        }
    };
    // SAFETY: the handles are live until `release`, which runs whatever `trace` returns.
    let traced = unsafe { trace(&mut handles, &mesh, &shader) };
    // SAFETY: nothing traces the scenes any more.
    let released = unsafe { handles.release() };
    traced.and(released)?;
    drop(shader);
    println!(
        "given back: {} geometries registered, {} share(s) of the mesh left (ours)",
        embed::registered_count(),
        Arc::strong_count(&mesh)
    );
    Ok(())
}

fn main() -> ExitCode {
    let n = match parse_args() {
        Ok(n) => n,
        Err(e) => {
            eprintln!("embed: {e}");
            return ExitCode::from(2);
        }
    };
    match run(n) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("embed: {e}");
            ExitCode::FAILURE
        }
    }
}
