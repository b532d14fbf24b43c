//! Plain Rust rays and hits, converted to and from Embree's `RTCRayHit`.

use glam::Vec3;

use crate::ffi;

/// Embree's `RTC_INVALID_GEOMETRY_ID`: no geometry, primitive or instance.
pub const INVALID_ID: u32 = ffi::RTC_INVALID_GEOMETRY_ID;

/// A ray `origin + t * dir` for `t` in `[tnear, tfar]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Origin.
    pub origin: Vec3,
    /// Direction (any length but zero; `t` is in its units).
    pub dir: Vec3,
    /// Start of the ray's segment.
    pub tnear: f32,
    /// End of the ray's segment (infinity for a whole ray).
    pub tfar: f32,
    /// Ray mask, ANDed with each geometry's mask (Embree's default geometry mask is 1).
    pub mask: u32,
    /// Time for motion blur (Embree's `time`).
    pub time: f32,
}

impl Ray {
    /// A ray over `[0, inf)` with every mask bit set.
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray {
            origin,
            dir,
            tnear: 0.0,
            tfar: f32::INFINITY,
            mask: u32::MAX,
            time: 0.0,
        }
    }

    /// The same ray restricted to `[tnear, tfar]`.
    pub fn segment(self, tnear: f32, tfar: f32) -> Ray {
        Ray {
            tnear,
            tfar,
            ..self
        }
    }

    /// The point at parameter `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + t * self.dir
    }

    /// Embree's `RTCRay`.
    pub fn to_raw(&self) -> ffi::RTCRay {
        ffi::RTCRay {
            org_x: self.origin.x,
            org_y: self.origin.y,
            org_z: self.origin.z,
            tnear: self.tnear,
            dir_x: self.dir.x,
            dir_y: self.dir.y,
            dir_z: self.dir.z,
            time: self.time,
            tfar: self.tfar,
            mask: self.mask,
            id: 0,
            flags: 0,
        }
    }

    /// Embree's `RTCRayHit` with no hit recorded yet.
    pub fn to_raw_hit(&self) -> ffi::RTCRayHit {
        ffi::RTCRayHit {
            ray: self.to_raw(),
            hit: empty_raw_hit(),
        }
    }
}

/// An `RTCHit` with every id invalid, as Embree wants it before a query.
pub(crate) fn empty_raw_hit() -> ffi::RTCHit {
    ffi::RTCHit {
        geomID: INVALID_ID,
        primID: INVALID_ID,
        instID: [INVALID_ID; ffi::RTC_MAX_INSTANCE_LEVEL_COUNT as usize],
        ..Default::default()
    }
}

/// The first hit along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Barycentric coordinates of the hit in the hit primitive (Embree's convention:
    /// the point is `(1 - u - v) p0 + u p1 + v p2`).
    pub u: f32,
    /// See `u`.
    pub v: f32,
    /// Geometric normal, unnormalised, as Embree returns it.
    pub ng: Vec3,
    /// Embree's `geomID`: the hit geometry.
    pub geom_id: u32,
    /// Embree's `primID`: for the walk's geometry, the base triangle.
    pub prim_id: u32,
    /// Id of the instance the hit is in ([`INVALID_ID`] when not instanced).
    pub inst_id: u32,
}

impl Hit {
    /// The hit recorded in an `RTCRayHit` after `rtcIntersect1`, if any.
    pub fn from_raw(rh: &ffi::RTCRayHit) -> Option<Hit> {
        (rh.hit.geomID != INVALID_ID).then(|| Hit {
            t: rh.ray.tfar,
            u: rh.hit.u,
            v: rh.hit.v,
            ng: Vec3::new(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z),
            geom_id: rh.hit.geomID,
            prim_id: rh.hit.primID,
            inst_id: rh.hit.instID[0],
        })
    }
}
