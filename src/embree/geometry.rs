//! `Geometry`: an Embree geometry, the buffers it owns, and whatever Rust state its callbacks use.

use std::any::Any;
use std::sync::Arc;

use glam::{Affine3A, Vec3};

use super::{Device, Scene};
use crate::error::Result;
use crate::ffi;

/// The Embree geometry types microwalk uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeometryKind {
    /// `RTC_GEOMETRY_TYPE_TRIANGLE`: a triangle mesh.
    Triangle,
    /// Embree's grid primitive (`RTC_GEOMETRY_TYPE_GRID`): vertex grids split into triangles.
    Grid,
    /// `RTC_GEOMETRY_TYPE_USER`: primitives with callbacks (the walk).
    User,
    /// `RTC_GEOMETRY_TYPE_SUBDIVISION`: a subdivision surface.
    Subdivision,
    /// `RTC_GEOMETRY_TYPE_INSTANCE`: an instance of a scene.
    Instance,
}

impl GeometryKind {
    fn raw(self) -> ffi::RTCGeometryType {
        match self {
            GeometryKind::Triangle => ffi::RTC_GEOMETRY_TYPE_TRIANGLE,
            GeometryKind::Grid => ffi::RTC_GEOMETRY_TYPE_GRID,
            GeometryKind::User => ffi::RTC_GEOMETRY_TYPE_USER,
            GeometryKind::Subdivision => ffi::RTC_GEOMETRY_TYPE_SUBDIVISION,
            GeometryKind::Instance => ffi::RTC_GEOMETRY_TYPE_INSTANCE,
        }
    }
}

/// An Embree geometry. Released on drop; Rust state its callbacks read is owned here, so it
/// lives exactly as long as Embree can call them (a scene that holds the geometry holds it).
pub struct Geometry {
    raw: ffi::RTCGeometry,
    device: Device,
    kind: GeometryKind,
    /// State that Embree's callbacks, or an instanced scene, point into. Boxed so its address is
    /// stable while the `Geometry` moves; dropped after the Embree geometry is released.
    keep: Vec<Box<dyn Any + Send + Sync>>,
}

// SAFETY: an Embree geometry may be used from any thread; every mutation here takes `&mut self`,
// and the kept state is `Send + Sync`.
unsafe impl Send for Geometry {}
// SAFETY: `&Geometry` only exposes the raw handle and reads; Embree reads geometries from many
// threads while tracing a committed scene.
unsafe impl Sync for Geometry {}

impl Geometry {
    /// A new geometry of `kind` on `device`.
    pub fn new(device: &Device, kind: GeometryKind) -> Result<Geometry> {
        // SAFETY: creating a geometry on a live device; null is handled below.
        let raw = unsafe { ffi::rtcNewGeometry(device.as_raw(), kind.raw()) };
        device.check()?;
        assert!(
            !raw.is_null(),
            "rtcNewGeometry returned null without an error code"
        );
        Ok(Geometry {
            raw,
            device: device.clone(),
            kind,
            keep: Vec::new(),
        })
    }

    /// The raw handle, valid while this `Geometry` lives. Do not release it.
    pub fn as_raw(&self) -> ffi::RTCGeometry {
        self.raw
    }

    /// The geometry's type.
    pub fn kind(&self) -> GeometryKind {
        self.kind
    }

    /// The device it was made on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Copies `data` into a new buffer owned by the geometry, bound to `(ty, slot)` with
    /// `format` and a stride of `size_of::<T>()`.
    pub fn set_buffer<T: Copy>(
        &mut self,
        ty: ffi::RTCBufferType,
        slot: u32,
        format: ffi::RTCFormat,
        data: &[T],
    ) -> Result<()> {
        let stride = std::mem::size_of::<T>();
        // SAFETY: Embree allocates `data.len()` items of `stride` bytes (plus its own padding)
        // and returns a pointer to them, or null with an error code set.
        let ptr =
            unsafe { ffi::rtcSetNewGeometryBuffer(self.raw, ty, slot, format, stride, data.len()) };
        self.device.check()?;
        if !data.is_empty() {
            // SAFETY: `ptr` points to at least `data.len() * stride` writable bytes owned by
            // the geometry, not overlapping `data`; Embree aligns buffers to 16 bytes.
            unsafe {
                std::ptr::copy_nonoverlapping(data.as_ptr(), ptr as *mut T, data.len());
            }
        }
        Ok(())
    }

    /// Vertex positions (`RTC_BUFFER_TYPE_VERTEX`, slot 0, `FLOAT3`).
    pub fn set_vertices(&mut self, positions: &[Vec3]) -> Result<()> {
        let p: Vec<[f32; 3]> = positions.iter().map(|p| p.to_array()).collect();
        self.set_buffer(ffi::RTC_BUFFER_TYPE_VERTEX, 0, ffi::RTC_FORMAT_FLOAT3, &p)
    }

    /// Triangle indices (`RTC_BUFFER_TYPE_INDEX`, slot 0, `UINT3`).
    pub fn set_triangles(&mut self, triangles: &[[u32; 3]]) -> Result<()> {
        self.set_buffer(
            ffi::RTC_BUFFER_TYPE_INDEX,
            0,
            ffi::RTC_FORMAT_UINT3,
            triangles,
        )
    }

    /// The geometry mask, ANDed with each ray's mask (Embree's default is 1).
    pub fn set_mask(&mut self, mask: u32) {
        // SAFETY: a setter on a live geometry.
        unsafe { ffi::rtcSetGeometryMask(self.raw, mask) }
    }

    /// The number of primitives of a user geometry.
    pub fn set_user_primitive_count(&mut self, count: u32) -> Result<()> {
        // SAFETY: a setter on a live geometry; a wrong geometry type sets an error code.
        unsafe { ffi::rtcSetGeometryUserPrimitiveCount(self.raw, count) }
        self.device.check()
    }

    /// Makes an instance geometry instance `scene`, which it then keeps alive.
    pub fn set_instanced_scene(&mut self, scene: Arc<Scene>) -> Result<()> {
        // SAFETY: both handles are live; Embree retains the scene, and so do we (`keep`), so the
        // Rust state of the scene's geometries outlives every call Embree makes into them.
        unsafe { ffi::rtcSetGeometryInstancedScene(self.raw, scene.as_raw()) }
        self.device.check()?;
        self.keep.push(Box::new(scene));
        Ok(())
    }

    /// The object-to-world transform of an instance geometry (time step 0).
    pub fn set_transform(&mut self, xfm: &Affine3A) -> Result<()> {
        let m = glam::Mat4::from(*xfm).to_cols_array();
        // SAFETY: `m` is 16 floats, column major, as `RTC_FORMAT_FLOAT4X4_COLUMN_MAJOR` reads;
        // Embree copies it during the call.
        unsafe {
            ffi::rtcSetGeometryTransform(
                self.raw,
                0,
                ffi::RTC_FORMAT_FLOAT4X4_COLUMN_MAJOR,
                m.as_ptr().cast(),
            )
        }
        self.device.check()
    }

    /// A geometry intersection filter function (`rtcSetGeometryIntersectFilterFunction`), for
    /// renderers that write their own filters against the raw structs.
    pub fn set_intersect_filter(&mut self, filter: ffi::RTCFilterFunctionN) {
        // SAFETY: a setter on a live geometry; what the filter does is the filter's contract.
        unsafe { ffi::rtcSetGeometryIntersectFilterFunction(self.raw, filter) }
    }

    /// A geometry occlusion filter function (`rtcSetGeometryOccludedFilterFunction`).
    pub fn set_occluded_filter(&mut self, filter: ffi::RTCFilterFunctionN) {
        // SAFETY: as for `set_intersect_filter`.
        unsafe { ffi::rtcSetGeometryOccludedFilterFunction(self.raw, filter) }
    }

    /// Keeps `state` alive as long as the geometry and returns its stable address, for use as
    /// callback user data.
    pub(crate) fn keep<T: Any + Send + Sync>(&mut self, state: Box<T>) -> *const T {
        let ptr: *const T = &*state;
        self.keep.push(state);
        ptr
    }

    /// Registers the callbacks of a user geometry and their user data.
    ///
    /// # Safety
    /// `user` must stay valid for as long as Embree can call the callbacks (e.g. it points into
    /// state given to [`Geometry::keep`]), and the callbacks must not unwind and must only
    /// read `user` as the type it points to.
    pub(crate) unsafe fn set_user_callbacks(
        &mut self,
        user: *const std::ffi::c_void,
        bounds: ffi::RTCBoundsFunction,
        intersect: ffi::RTCIntersectFunctionN,
        occluded: ffi::RTCOccludedFunctionN,
    ) -> Result<()> {
        // SAFETY: live geometry; the caller guarantees `user` outlives Embree's use of it.
        unsafe {
            ffi::rtcSetGeometryUserData(self.raw, user as *mut std::ffi::c_void);
            ffi::rtcSetGeometryBoundsFunction(self.raw, bounds, std::ptr::null_mut());
            ffi::rtcSetGeometryIntersectFunction(self.raw, intersect);
            ffi::rtcSetGeometryOccludedFunction(self.raw, occluded);
        }
        self.device.check()
    }

    /// Registers the displacement function of a subdivision geometry and its user data
    /// (`rtcSetGeometryUserData`, `rtcSetGeometryDisplacementFunction`).
    ///
    /// # Safety
    /// `user` must stay valid for as long as Embree can call `displacement` (e.g. it points into
    /// state given to [`Geometry::keep`]); the function must not unwind and must only read
    /// `user` as the type it points to. Embree calls it at commit time, from several threads.
    #[cfg(feature = "lab")]
    pub(crate) unsafe fn set_displacement_function(
        &mut self,
        user: *const std::ffi::c_void,
        displacement: ffi::RTCDisplacementFunctionN,
    ) -> Result<()> {
        // SAFETY: live geometry; the caller guarantees `user` outlives Embree's use of it.
        unsafe {
            ffi::rtcSetGeometryUserData(self.raw, user as *mut std::ffi::c_void);
            ffi::rtcSetGeometryDisplacementFunction(self.raw, displacement);
        }
        self.device.check()
    }

    /// The tessellation rate of a subdivision geometry: segments per edge (Embree clamps it to
    /// 1..=4096).
    pub fn set_tessellation_rate(&mut self, rate: f32) -> Result<()> {
        // SAFETY: a setter on a live geometry; a wrong geometry type sets an error code.
        unsafe { ffi::rtcSetGeometryTessellationRate(self.raw, rate) }
        self.device.check()
    }

    /// The subdivision mode (`RTC_SUBDIVISION_MODE_*`) of topology `topology` of a subdivision
    /// geometry.
    pub fn set_subdivision_mode(
        &mut self,
        topology: u32,
        mode: ffi::RTCSubdivisionMode,
    ) -> Result<()> {
        // SAFETY: a setter on a live geometry; a bad topology id sets an error code.
        unsafe { ffi::rtcSetGeometrySubdivisionMode(self.raw, topology, mode) }
        self.device.check()
    }

    /// The kept state of type `T`, if any.
    pub fn kept<T: Any>(&self) -> Option<&T> {
        self.keep.iter().find_map(|b| b.downcast_ref::<T>())
    }

    /// Gives up the wrapper, for a geometry that a scene microwalk does not own will hold (see
    /// [`crate::embed`]): returns the raw handle, carrying one Embree reference that is now the
    /// caller's to release, and the state the geometry's callbacks point into. That state must
    /// stay alive for as long as Embree can call the callbacks; it is boxed, so moving the
    /// [`KeptState`] does not move it.
    pub(crate) fn into_raw_parts(mut self) -> (ffi::RTCGeometry, KeptState) {
        let keep = std::mem::take(&mut self.keep);
        // SAFETY: retaining a live geometry. Dropping `self` releases the wrapper's reference,
        // so the returned handle holds exactly one.
        unsafe { ffi::rtcRetainGeometry(self.raw) };
        (self.raw, KeptState(keep))
    }

    /// Commits the geometry (Embree's `rtcCommitGeometry`).
    pub fn commit(&mut self) -> Result<()> {
        // SAFETY: committing a live geometry; errors are reported through the error code.
        unsafe { ffi::rtcCommitGeometry(self.raw) }
        self.device.check()
    }
}

impl Drop for Geometry {
    fn drop(&mut self) {
        // SAFETY: drop our reference. A scene that still references the Embree geometry is a
        // `Scene` that owns this `Geometry`, so this only runs once no scene of ours uses it.
        // `keep` is dropped after this body, so state stays valid through the release.
        unsafe { ffi::rtcReleaseGeometry(self.raw) }
    }
}

/// The state a [`Geometry`]'s callbacks (or an instance's scene) use, taken out of the wrapper by
/// [`Geometry::into_raw_parts`]. Dropping it frees that state: only do so once Embree can no
/// longer call the geometry's callbacks.
pub(crate) struct KeptState(Vec<Box<dyn Any + Send + Sync>>);

impl KeptState {
    /// The kept state of type `T`, if any.
    pub(crate) fn get<T: Any>(&self) -> Option<&T> {
        self.0.iter().find_map(|b| b.downcast_ref::<T>())
    }
}

impl std::fmt::Debug for KeptState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeptState")
            .field("items", &self.0.len())
            .finish()
    }
}

impl std::fmt::Debug for Geometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Geometry")
            .field("kind", &self.kind)
            .finish()
    }
}
