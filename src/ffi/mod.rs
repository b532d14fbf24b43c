//! The raw layer: bindgen's output for the Embree 4 headers of the library actually linked
//! (see `build.rs`), plus the SoA accessors of Embree's ray packets, which are `static inline`
//! in C and so not generated. Nothing here is hand-edited binding text.

#![allow(
    non_upper_case_globals,
    non_camel_case_types,
    non_snake_case,
    dead_code
)]
#![allow(clippy::all)]
#![allow(unsafe_op_in_unsafe_fn)]

// bindgen output: documented by the Embree headers, not here.
#[allow(missing_docs)]
mod bindings {
    include!(concat!(env!("OUT_DIR"), "/embree_bindings.rs"));
}
pub use bindings::*;

pub mod abi;
pub(crate) mod packet;

/// `RTC_INVALID_GEOMETRY_ID`, a cast macro (`((unsigned int)-1)`) that bindgen cannot evaluate;
/// the ABI test checks it against the C value.
pub const RTC_INVALID_GEOMETRY_ID: u32 = u32::MAX;
