//! The ABI proof: the C compiler's view of Embree's structs (from `abi.c`, compiled against the
//! same headers bindgen read) beside Rust's view of bindgen's structs.

use std::ffi::{CStr, c_char};
use std::mem::{offset_of, size_of};

use super::*;

#[repr(C)]
struct CEntry {
    name: *const c_char,
    value: usize,
}

unsafe extern "C" {
    fn microwalk_abi_entries(count: *mut usize) -> *const CEntry;
}

/// Every layout figure the C compiler reports, by name (`"sizeof RTCRayHit"`,
/// `"offsetof RTCHit.instPrimID"`, ...).
pub fn c_layout() -> Vec<(String, usize)> {
    let mut count = 0usize;
    // SAFETY: `microwalk_abi_entries` writes the length of a static array into `count` and
    // returns a pointer to that array; the array and its string literals live for the whole
    // program, so the slice and the `CStr`s are valid for 'static.
    unsafe {
        let ptr = microwalk_abi_entries(&mut count);
        std::slice::from_raw_parts(ptr, count)
            .iter()
            .map(|e| {
                (
                    CStr::from_ptr(e.name).to_string_lossy().into_owned(),
                    e.value,
                )
            })
            .collect()
    }
}

macro_rules! rust_layout {
    ($( size $t:ident; $( $f:ident ),* ;)*) => {
        vec![ $(
            (concat!("sizeof ", stringify!($t)).to_string(), size_of::<$t>()),
            $( (concat!("offsetof ", stringify!($t), ".", stringify!($f)).to_string(),
                offset_of!($t, $f)), )*
        )* ]
    };
}

/// The same figures as [`c_layout`], computed by Rust from bindgen's structs.
pub fn rust_layout() -> Vec<(String, usize)> {
    #[allow(unused_mut)]
    let mut v = rust_layout! {
        size RTCRay; org_x, tnear, dir_x, time, tfar, mask, id, flags;
        size RTCHit; Ng_x, u, v, primID, geomID, instID;
        size RTCRayHit; ray, hit;
        size RTCRayHit4; ;
        size RTCRayHit8; ;
        size RTCRayHit16; ;
        size RTCRay4; ;
        size RTCRay8; ;
        size RTCRay16; ;
        size RTCBounds; lower_x, upper_x;
        size RTCBoundsFunctionArguments; geometryUserPtr, primID, bounds_o;
        size RTCIntersectFunctionNArguments; valid, geometryUserPtr, primID, context, rayhit, N, geomID;
        size RTCOccludedFunctionNArguments; valid, geometryUserPtr, primID, context, ray, N, geomID;
        size RTCFilterFunctionNArguments; valid, geometryUserPtr, context, ray, hit, N;
        size RTCDisplacementFunctionNArguments; geometryUserPtr, primID, u, v, Ng_x, P_x, P_y, P_z, N;
        size RTCRayQueryContext; instID;
        size RTCIntersectArguments; context;
        size RTCOccludedArguments; context;
    };
    v.push((
        "value RTC_INVALID_GEOMETRY_ID".into(),
        RTC_INVALID_GEOMETRY_ID as usize,
    ));
    v.push((
        "value RTC_MAX_INSTANCE_LEVEL_COUNT".into(),
        RTC_MAX_INSTANCE_LEVEL_COUNT as usize,
    ));
    // Debian's 4.3.3 defines RTC_GEOMETRY_INSTANCE_ARRAY, which adds `instPrimID` to `RTCHit`;
    // build.rs sets this cfg when the linked headers do.
    #[cfg(embree_instance_array)]
    v.push((
        "offsetof RTCHit.instPrimID".to_string(),
        offset_of!(RTCHit, instPrimID),
    ));
    v
}
