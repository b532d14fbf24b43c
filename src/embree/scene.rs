//! `Scene`: an Embree scene that owns its geometries, and the ray queries on it.

use std::collections::BTreeMap;
use std::mem::MaybeUninit;

use glam::Vec3;

use super::ray::empty_raw_hit;
use super::{Device, Geometry, Hit, INVALID_ID, Ray};
use crate::error::Result;
use crate::ffi;
use crate::ffi::packet::{Soa, hit, ray};

/// An Embree scene. Geometries are moved in by [`Scene::attach`] and owned by the scene, so
/// the state their callbacks use lives as long as Embree can reach it.
///
/// Mutation takes `&mut self` and tracing `&self`, so the borrow checker enforces Embree's rule
/// that a scene is not modified while rays are traced; tracing from many threads at once is
/// what Embree is made for.
pub struct Scene {
    raw: ffi::RTCScene,
    device: Device,
    geometries: BTreeMap<u32, Geometry>,
    committed: bool,
}

// SAFETY: Embree scenes may be used from any thread; mutation goes through `&mut self`.
unsafe impl Send for Scene {}
// SAFETY: `&Scene` only traces rays (`rtcIntersect*`/`rtcOccluded*`) and queries bounds, which
// Embree allows from many threads at once on a committed scene; the owned geometries are `Sync`.
unsafe impl Sync for Scene {}

/// A ray packet of any width up to 16, aligned as `RTCRayHit16` must be.
type PacketBuffer = MaybeUninit<ffi::RTCRayHit16>;

/// A packet's valid mask. Embree loads it with aligned vector loads, so it is 64-byte aligned.
#[repr(C, align(64))]
struct ValidMask([i32; 16]);

impl Scene {
    /// An empty scene on `device`.
    ///
    /// # Errors
    /// [`Error::Embree`](crate::Error::Embree) if Embree cannot make one.
    pub fn new(device: &Device) -> Result<Scene> {
        // SAFETY: creating a scene on a live device; null comes with an error code.
        let raw = unsafe { ffi::rtcNewScene(device.as_raw()) };
        device.check()?;
        assert!(
            !raw.is_null(),
            "rtcNewScene returned null without an error code"
        );
        Ok(Scene {
            raw,
            device: device.clone(),
            geometries: BTreeMap::new(),
            committed: false,
        })
    }

    /// The raw handle, valid while this `Scene` lives. Do not release it.
    pub fn as_raw(&self) -> ffi::RTCScene {
        self.raw
    }

    /// The device the scene was made on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Scene flags (`RTC_SCENE_FLAG_*`), e.g. `RTC_SCENE_FLAG_ROBUST`.
    pub fn set_flags(&mut self, flags: ffi::RTCSceneFlags) {
        // SAFETY: a setter on a live scene.
        unsafe { ffi::rtcSetSceneFlags(self.raw, flags) }
        self.committed = false;
    }

    /// BVH build quality (`RTC_BUILD_QUALITY_*`).
    pub fn set_build_quality(&mut self, quality: ffi::RTCBuildQuality) {
        // SAFETY: a setter on a live scene.
        unsafe { ffi::rtcSetSceneBuildQuality(self.raw, quality) }
        self.committed = false;
    }

    /// Commits `geometry`, attaches it and takes ownership; returns its geometry id.
    ///
    /// # Errors
    /// [`Error::Embree`](crate::Error::Embree) if Embree refuses the geometry (e.g. one of
    /// another device).
    pub fn attach(&mut self, mut geometry: Geometry) -> Result<u32> {
        geometry.commit()?;
        // SAFETY: both handles are live; the scene retains the geometry, and we keep the Rust
        // `Geometry` (and its callback state) in `self.geometries` until it is detached.
        let id = unsafe { ffi::rtcAttachGeometry(self.raw, geometry.as_raw()) };
        self.device.check()?;
        self.geometries.insert(id, geometry);
        self.committed = false;
        Ok(id)
    }

    /// Detaches geometry `id` and gives it back.
    pub fn detach(&mut self, id: u32) -> Option<Geometry> {
        let g = self.geometries.remove(&id)?;
        // SAFETY: `id` was attached to this scene; after this Embree no longer reaches it from
        // this scene (the next commit drops it from the BVH).
        unsafe { ffi::rtcDetachGeometry(self.raw, id) }
        self.committed = false;
        Some(g)
    }

    /// The attached geometry `id`.
    pub fn geometry(&self, id: u32) -> Option<&Geometry> {
        self.geometries.get(&id)
    }

    /// Builds the BVH. Must be called after changes and before tracing.
    ///
    /// # Errors
    /// [`Error::Embree`](crate::Error::Embree) if the build fails (e.g. out of memory).
    pub fn commit(&mut self) -> Result<()> {
        // SAFETY: committing a live scene; errors (e.g. a geometry without an index buffer)
        // come back through the error code.
        unsafe { ffi::rtcCommitScene(self.raw) }
        self.device.check()?;
        self.committed = true;
        Ok(())
    }

    /// Whether the scene has been committed since its last change.
    pub fn is_committed(&self) -> bool {
        self.committed
    }

    /// The scene's bounding box (lower, upper).
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.assert_committed();
        let mut b = ffi::RTCBounds::default();
        // SAFETY: `b` is a valid, 16-byte aligned `RTCBounds` (bindgen keeps the C alignment).
        unsafe { ffi::rtcGetSceneBounds(self.raw, &mut b) };
        (
            Vec3::new(b.lower_x, b.lower_y, b.lower_z),
            Vec3::new(b.upper_x, b.upper_y, b.upper_z),
        )
    }

    fn assert_committed(&self) {
        assert!(
            self.committed,
            "microwalk: trace on a Scene that was changed but not committed"
        );
    }

    /// The first hit along `ray`, or `None`.
    ///
    /// # Panics
    /// If the scene changed since its last [`commit`](Scene::commit).
    pub fn intersect1(&self, ray: &Ray) -> Option<Hit> {
        self.assert_committed();
        let mut rh = ray.to_raw_hit();
        // SAFETY: `rh` is an initialised `RTCRayHit` from the headers of the linked library
        // (the ABI test proves the layout); args may be null.
        unsafe { ffi::rtcIntersect1(self.raw, &mut rh, std::ptr::null_mut()) };
        Hit::from_raw(&rh)
    }

    /// Whether anything is hit along `ray` within `[tnear, tfar]`.
    ///
    /// # Panics
    /// If the scene changed since its last [`commit`](Scene::commit).
    pub fn occluded1(&self, ray: &Ray) -> bool {
        self.assert_committed();
        let mut r = ray.to_raw();
        // SAFETY: as for `intersect1`, with an `RTCRay`.
        unsafe { ffi::rtcOccluded1(self.raw, &mut r, std::ptr::null_mut()) };
        r.tfar == f32::NEG_INFINITY
    }

    /// Traces a packet of 4, 8 or 16 lanes with `rtcIntersect4/8/16`; `None` lanes are invalid.
    ///
    /// # Panics
    /// If `rays.len()` is not 4, 8 or 16, or the scene is not committed.
    pub fn intersect_packet(&self, rays: &[Option<Ray>]) -> Vec<Option<Hit>> {
        self.assert_committed();
        let (mut buf, valid) = fill_packet(rays, true);
        let n = rays.len() as u32;
        let p = buf.as_mut_ptr();
        // SAFETY: `buf` is an `RTCRayHit16`-sized, 64-byte aligned buffer whose first lanes hold
        // an `RTCRayHitN` of width n, as `rtcIntersect{n}` reads it; `valid` has n entries.
        unsafe {
            match n {
                4 => ffi::rtcIntersect4(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut()),
                8 => ffi::rtcIntersect8(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut()),
                _ => {
                    ffi::rtcIntersect16(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut())
                }
            }
        }
        // SAFETY: the packet is initialised and of width n.
        let (r, h) = unsafe { Soa::ray_hit(p.cast(), n) };
        (0..n as usize)
            .map(|i| {
                // SAFETY: i < n, and the fields are the named fields of an RTCRayHitN.
                unsafe {
                    (rays[i].is_some() && h.u(hit::GEOM_ID, i) != INVALID_ID).then(|| Hit {
                        t: r.f(ray::TFAR, i),
                        u: h.f(hit::U, i),
                        v: h.f(hit::V, i),
                        ng: Vec3::new(h.f(hit::NG_X, i), h.f(hit::NG_Y, i), h.f(hit::NG_Z, i)),
                        geom_id: h.u(hit::GEOM_ID, i),
                        prim_id: h.u(hit::PRIM_ID, i),
                        inst_id: h.u(hit::INST_ID, i),
                    })
                }
            })
            .collect()
    }

    /// Occlusion for a packet of 4, 8 or 16 lanes with `rtcOccluded4/8/16`; `None` lanes are
    /// invalid and report `false`.
    ///
    /// # Panics
    /// As [`intersect_packet`](Scene::intersect_packet).
    pub fn occluded_packet(&self, rays: &[Option<Ray>]) -> Vec<bool> {
        self.assert_committed();
        let (mut buf, valid) = fill_packet(rays, false);
        let n = rays.len() as u32;
        let p = buf.as_mut_ptr();
        // SAFETY: as in `intersect_packet`; the ray part of the buffer is an `RTCRayN`.
        unsafe {
            match n {
                4 => ffi::rtcOccluded4(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut()),
                8 => ffi::rtcOccluded8(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut()),
                _ => ffi::rtcOccluded16(valid.0.as_ptr(), self.raw, p.cast(), std::ptr::null_mut()),
            }
        }
        // SAFETY: the packet is initialised and of width n.
        let r = unsafe { Soa::ray(p.cast(), n) };
        (0..n as usize)
            // SAFETY: i < n, TFAR is a float field.
            .map(|i| rays[i].is_some() && unsafe { r.f(ray::TFAR, i) } == f32::NEG_INFINITY)
            .collect()
    }
}

/// Writes `rays` into a zeroed packet buffer of width `rays.len()`, with empty hits when
/// `with_hit`, and returns it with its valid mask.
fn fill_packet(rays: &[Option<Ray>], with_hit: bool) -> (Box<PacketBuffer>, ValidMask) {
    let n = rays.len();
    assert!(
        matches!(n, 4 | 8 | 16),
        "ray packets have 4, 8 or 16 lanes, not {n}"
    );
    let mut buf: Box<PacketBuffer> = Box::new(MaybeUninit::zeroed());
    let mut valid = ValidMask([0; 16]);
    for (v, r) in valid.0.iter_mut().zip(rays) {
        *v = if r.is_some() { -1 } else { 0 };
    }
    // SAFETY: the buffer is zeroed (a valid bit pattern for every field) and large enough for
    // an `RTCRayHitN` of any n <= 16; `ray_hit` views it at width n.
    let (r, h) = unsafe { Soa::ray_hit(buf.as_mut_ptr().cast(), n as u32) };
    let blank = empty_raw_hit();
    for (i, ray) in rays.iter().enumerate() {
        let ray = ray
            .unwrap_or(Ray::new(Vec3::ZERO, Vec3::Z).segment(0.0, -1.0))
            .to_raw();
        // SAFETY: i < n; each index is the field of the same name in `RTCRayN`/`RTCHitN`.
        unsafe {
            r.set_f(ray::ORG_X, i, ray.org_x);
            r.set_f(ray::ORG_Y, i, ray.org_y);
            r.set_f(ray::ORG_Z, i, ray.org_z);
            r.set_f(ray::TNEAR, i, ray.tnear);
            r.set_f(ray::DIR_X, i, ray.dir_x);
            r.set_f(ray::DIR_Y, i, ray.dir_y);
            r.set_f(ray::DIR_Z, i, ray.dir_z);
            r.set_f(ray::TIME, i, ray.time);
            r.set_f(ray::TFAR, i, ray.tfar);
            r.set_u(ray::MASK, i, ray.mask);
            if with_hit {
                h.set_u(hit::GEOM_ID, i, blank.geomID);
                h.set_u(hit::PRIM_ID, i, blank.primID);
                h.set_inst_id(i, 0, blank.instID[0]);
            }
        }
    }
    (buf, valid)
}

impl Drop for Scene {
    fn drop(&mut self) {
        // SAFETY: release our reference to the Embree scene; the owned geometries (and their
        // callback state) are dropped after this, once the scene no longer needs them. An
        // instance that instances this scene holds an `Arc<Scene>`, so this runs only when no
        // instance of ours can reach it.
        unsafe { ffi::rtcReleaseScene(self.raw) }
    }
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("geometries", &self.geometries.len())
            .field("committed", &self.committed)
            .finish()
    }
}
