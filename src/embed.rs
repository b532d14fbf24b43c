//! Embedding: a displaced mesh as user geometry on an Embree device and scene that microwalk
//! does not own, for renderers with their own Embree bindings (and for the C ABI, [`crate::capi`]).
//!
//! # Lifetime
//!
//! A displaced geometry's callbacks read state on the Rust side: a share of the mesh and a
//! callback log. With microwalk's own [`Scene`](crate::embree::Scene) that state is owned by the
//! [`Geometry`](crate::embree::Geometry) the scene holds. A raw scene is the renderer's, and
//! Embree 4 has no hook that reports when a geometry is destroyed, so microwalk cannot tie the
//! state's life to it. Instead the state is parked in a process-wide registry, keyed by the
//! geometry handle:
//!
//! - the state holds its own share of the mesh, so the caller may drop every `Arc` of the mesh
//!   (in C: free the mesh handle) at any time, even while scenes using it are traced;
//! - the state is freed by [`detach`] (for [`attach`]) or [`release_geometry`] (for
//!   [`new_geometry`]), which the caller calls once Embree can no longer call the geometry;
//! - a geometry never given back this way keeps its state (and mesh) until the process ends: a
//!   leak, never a dangling pointer. When Embree hands out a new geometry at the address of a
//!   registered one, the registered geometry must have been destroyed, so its state is freed
//!   then.
//!
//! Registry operations take a lock; tracing does not touch the registry.

use std::sync::{Arc, Mutex, MutexGuard};

use crate::displacement::Displacement;
use crate::embree::{Device, KeptState};
use crate::error::{Error, Result};
use crate::ffi;
use crate::geometry::{CallbackLog, user_geometry};
use crate::mesh::DisplacedMesh;

/// Who holds the Embree reference that keeps a registered geometry alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Owner {
    /// The caller, who got the geometry from [`new_geometry`].
    Caller,
    /// The scene it was attached to by [`attach`], under this id.
    Scene { scene: usize, id: u32 },
}

struct Entry {
    geometry: usize,
    owner: Owner,
    state: KeptState,
}

/// Every geometry made here whose state has not been given back.
static REGISTRY: Mutex<Vec<Entry>> = Mutex::new(Vec::new());

fn registry() -> MutexGuard<'static, Vec<Entry>> {
    // A panic while the lock was held cannot leave an entry half-made: recover the list.
    REGISTRY.lock().unwrap_or_else(|p| p.into_inner())
}

/// Registers `state` for `geometry`. An entry already there for the same handle belonged to a
/// geometry Embree has since destroyed (two live geometries never share a handle), so its state
/// is dropped, outside the lock (dropping may run a C caller's free function).
fn register(geometry: ffi::RTCGeometry, owner: Owner, state: KeptState) {
    let key = geometry as usize;
    let stale = {
        let mut entries = registry();
        let stale = entries
            .iter()
            .position(|e| e.geometry == key)
            .map(|i| entries.swap_remove(i));
        entries.push(Entry {
            geometry: key,
            owner,
            state,
        });
        stale
    };
    drop(stale);
}

/// The device `scene` was made on, as a [`Device`] that installs nothing on it.
///
/// # Safety
/// `scene` is a live scene of the linked Embree library.
unsafe fn scene_device(scene: ffi::RTCScene) -> Result<Device> {
    // SAFETY: a query on a live scene; it returns the device with one extra reference (or
    // null with an error code on this thread).
    let raw = unsafe { ffi::rtcGetSceneDevice(scene) };
    if raw.is_null() {
        crate::embree::check_raw(raw)?;
        return Err(Error::InvalidArgument(
            "rtcGetSceneDevice returned no device".into(),
        ));
    }
    // SAFETY: `raw` is live: we hold the reference `rtcGetSceneDevice` took, which is
    // released right after `from_raw` took its own.
    let device = unsafe { Device::from_raw(raw) };
    // SAFETY: gives back the reference `rtcGetSceneDevice` took.
    unsafe { ffi::rtcReleaseDevice(raw) };
    device
}

/// A committed user geometry on a device microwalk does not own, tracing `mesh` by the walk.
///
/// The returned handle carries one Embree reference, the caller's. Attach it to scenes as any
/// geometry (`rtcAttachGeometry`, `rtcAttachGeometryByID`, more than one scene if you like);
/// you may change its mask or filter functions and commit it again, but not its user data
/// pointer, which is microwalk's. Give it back with [`release_geometry`] instead of
/// `rtcReleaseGeometry` once no scene can trace it any more.
///
/// # Safety
/// `device` is null (an error) or a live device of the linked Embree library.
pub unsafe fn new_geometry<D: Displacement>(
    device: ffi::RTCDevice,
    mesh: Arc<DisplacedMesh<D>>,
) -> Result<ffi::RTCGeometry> {
    // SAFETY: the caller's contract.
    let device = unsafe { Device::from_raw(device) }?;
    let mut geometry = user_geometry(&device, mesh)?;
    geometry.commit()?;
    let (raw, state) = geometry.into_raw_parts();
    register(raw, Owner::Caller, state);
    Ok(raw)
}

/// Gives back a geometry made by [`new_geometry`]: releases the caller's Embree reference and
/// frees the state its callbacks use.
///
/// Errors, touching nothing, if `geometry` was not made by [`new_geometry`] or was given back
/// already; the handle is only compared with registered ones, never used, in that case.
///
/// # Safety
/// Embree must no longer be able to call the geometry: every scene it was attached to has been
/// released, or has detached it and been committed again (and no other reference the caller
/// holds lets a scene trace it later).
pub unsafe fn release_geometry(geometry: ffi::RTCGeometry) -> Result<()> {
    let key = geometry as usize;
    let entry = {
        let mut entries = registry();
        let Some(i) = entries.iter().position(|e| e.geometry == key) else {
            return Err(Error::InvalidArgument(format!(
                "geometry {geometry:p} was not made by new_geometry (mw_mesh_new_geometry), \
                 or was released already"
            )));
        };
        if let Owner::Scene { id, .. } = entries[i].owner {
            return Err(Error::InvalidArgument(format!(
                "geometry {geometry:p} was attached to a scene by attach (mw_mesh_attach) as \
                 geomID {id}: give it back with detach (mw_detach)"
            )));
        }
        entries.swap_remove(i)
    };
    // SAFETY: the handle is live: the caller's reference, registered by `new_geometry`, has
    // not been given back. The state is dropped after the release, when Embree can no longer
    // call the geometry (the caller's contract).
    unsafe { ffi::rtcReleaseGeometry(geometry) };
    drop(entry);
    Ok(())
}

/// Makes a user geometry tracing `mesh` on `scene`'s device, attaches it to `scene` and
/// returns its geometry id. The scene holds the only Embree reference; commit the scene
/// before tracing, as always.
///
/// The geometry belongs to `scene`: attach the mesh again to put it in another scene. Give
/// it back with [`detach`]; a scene released without that keeps the state (a leak).
///
/// # Safety
/// `scene` is a live scene of the linked Embree library, not being committed or traced while
/// this runs (Embree's rule for changing a scene).
pub unsafe fn attach<D: Displacement>(
    scene: ffi::RTCScene,
    mesh: Arc<DisplacedMesh<D>>,
) -> Result<u32> {
    if scene.is_null() {
        return Err(Error::InvalidArgument("the RTCScene is null".into()));
    }
    // SAFETY: the caller's contract.
    let device = unsafe { scene_device(scene) }?;
    let mut geometry = user_geometry(&device, mesh)?;
    geometry.commit()?;
    // SAFETY: both handles are live and of the same device; on success the scene takes its
    // own reference to the geometry.
    let id = unsafe { ffi::rtcAttachGeometry(scene, geometry.as_raw()) };
    device.check()?;
    if id == ffi::RTC_INVALID_GEOMETRY_ID {
        return Err(Error::InvalidArgument(
            "rtcAttachGeometry returned RTC_INVALID_GEOMETRY_ID".into(),
        ));
    }
    let (raw, state) = geometry.into_raw_parts();
    register(
        raw,
        Owner::Scene {
            scene: scene as usize,
            id,
        },
        state,
    );
    // SAFETY: drops the reference `into_raw_parts` handed us; the scene keeps its own, and the
    // state is registered for as long as the scene can call it.
    unsafe { ffi::rtcReleaseGeometry(raw) };
    Ok(id)
}

/// Detaches geometry `id`, attached by [`attach`], from `scene` and frees its state.
///
/// Errors, touching nothing, if no geometry was attached to `scene` under `id` by [`attach`]
/// (the scene handle is only compared with registered ones then).
///
/// # Safety
/// `scene` is a live scene, not being committed or traced while this runs; commit it before
/// tracing it again (Embree's rule after a detach), and with it every scene instancing it.
pub unsafe fn detach(scene: ffi::RTCScene, id: u32) -> Result<()> {
    let owner = Owner::Scene {
        scene: scene as usize,
        id,
    };
    let entry = {
        let mut entries = registry();
        // The newest match: an older one would be of a destroyed scene at the same address.
        let Some(i) = entries.iter().rposition(|e| e.owner == owner) else {
            return Err(Error::InvalidArgument(format!(
                "no geometry was attached to scene {scene:p} as geomID {id} by attach \
                 (mw_mesh_attach), or it was detached already"
            )));
        };
        entries.remove(i)
    };
    // SAFETY: `scene` is live (the caller's contract) and holds geometry `id`, ours.
    let device = unsafe { scene_device(scene) };
    let detached = device.and_then(|device| {
        // SAFETY: as above.
        unsafe { ffi::rtcDetachGeometry(scene, id) };
        device.check()
    });
    match detached {
        Ok(()) => {
            drop(entry);
            Ok(())
        }
        Err(e) => {
            // Still attached, as far as we know: keep its state.
            registry().push(entry);
            Err(e)
        }
    }
}

/// The first panic caught in the callbacks of a geometry made here (by [`new_geometry`] or
/// [`attach`]) since the last call, as an error; `None` if there was none or the geometry is
/// not registered. Only compares the handle with registered ones.
pub fn take_callback_error(geometry: ffi::RTCGeometry) -> Option<Error> {
    let entries = registry();
    let entry = entries.iter().find(|e| e.geometry == geometry as usize)?;
    entry.state.get::<Arc<CallbackLog>>()?.take_error()
}

/// The number of geometries whose state is registered (made here and not given back yet).
pub fn registered_count() -> usize {
    registry().len()
}
