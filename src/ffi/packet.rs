//! Access to Embree's structure-of-arrays ray and hit packets of run-time width N
//! (`RTCRayN`, `RTCHitN`, `RTCRayHitN`), as the `RTCRayN_*`/`RTCHitN_*` inline helpers of
//! `rtcore_ray.h` do in C: field f of lane i is float or uint number `f * N + i`.

use super::{RTC_MAX_INSTANCE_LEVEL_COUNT, RTCRayHitN, RTCRayN};

/// Field numbers of `RTCRayN` (in units of N 4-byte words).
pub mod ray {
    pub const ORG_X: usize = 0;
    pub const ORG_Y: usize = 1;
    pub const ORG_Z: usize = 2;
    pub const TNEAR: usize = 3;
    pub const DIR_X: usize = 4;
    pub const DIR_Y: usize = 5;
    pub const DIR_Z: usize = 6;
    pub const TIME: usize = 7;
    pub const TFAR: usize = 8;
    pub const MASK: usize = 9;
    pub const ID: usize = 10;
    pub const FLAGS: usize = 11;
    /// Words per lane of an `RTCRayN`.
    pub const WORDS: usize = 12;
}

/// Field numbers of `RTCHitN` (in units of N 4-byte words).
pub mod hit {
    pub const NG_X: usize = 0;
    pub const NG_Y: usize = 1;
    pub const NG_Z: usize = 2;
    pub const U: usize = 3;
    pub const V: usize = 4;
    pub const PRIM_ID: usize = 5;
    pub const GEOM_ID: usize = 6;
    pub const INST_ID: usize = 7;
}

/// A view of one SoA packet of width `n`, pointing at its first 4-byte word.
#[derive(Clone, Copy)]
pub struct Soa {
    base: *mut u32,
    n: usize,
}

impl Soa {
    /// The ray part of a packet.
    ///
    /// # Safety
    /// `ptr` must point to an `RTCRayN` of width `n` that stays valid and unaliased by other
    /// writers for as long as the view is used.
    pub unsafe fn ray(ptr: *mut RTCRayN, n: u32) -> Soa {
        Soa {
            base: ptr.cast(),
            n: n as usize,
        }
    }

    /// The ray and hit parts of an `RTCRayHitN` of width `n`, which is an `RTCRayN` followed by
    /// an `RTCHitN`. Same safety contract as [`Soa::ray`].
    pub unsafe fn ray_hit(ptr: *mut RTCRayHitN, n: u32) -> (Soa, Soa) {
        let base: *mut u32 = ptr.cast();
        let n = n as usize;
        (
            Soa { base, n },
            Soa {
                base: base.add(ray::WORDS * n),
                n,
            },
        )
    }

    /// Reads float field `field` of lane `i`.
    ///
    /// # Safety
    /// `i < n` and `field` must be a float field of the packet this view was made for.
    #[inline]
    pub unsafe fn f(&self, field: usize, i: usize) -> f32 {
        f32::from_bits(*self.base.add(field * self.n + i))
    }

    /// Writes float field `field` of lane `i`. Same contract as [`Soa::f`].
    #[inline]
    pub unsafe fn set_f(&self, field: usize, i: usize, value: f32) {
        *self.base.add(field * self.n + i) = value.to_bits();
    }

    /// Reads unsigned field `field` of lane `i`. Same contract as [`Soa::f`].
    #[inline]
    pub unsafe fn u(&self, field: usize, i: usize) -> u32 {
        *self.base.add(field * self.n + i)
    }

    /// Writes unsigned field `field` of lane `i`. Same contract as [`Soa::f`].
    #[inline]
    pub unsafe fn set_u(&self, field: usize, i: usize, value: u32) {
        *self.base.add(field * self.n + i) = value;
    }

    /// Writes `instID[level]` of lane `i` of a hit packet.
    #[inline]
    pub unsafe fn set_inst_id(&self, i: usize, level: usize, value: u32) {
        debug_assert!(level < RTC_MAX_INSTANCE_LEVEL_COUNT as usize);
        *self.base.add((hit::INST_ID + level) * self.n + i) = value;
    }

    /// Writes `instPrimID[level]` of lane `i` of a hit packet (only in headers with
    /// `RTC_GEOMETRY_INSTANCE_ARRAY`).
    #[cfg(embree_instance_array)]
    #[inline]
    pub unsafe fn set_inst_prim_id(&self, i: usize, level: usize, value: u32) {
        let l = RTC_MAX_INSTANCE_LEVEL_COUNT as usize;
        *self.base.add((hit::INST_ID + l + level) * self.n + i) = value;
    }
}
