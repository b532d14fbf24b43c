//! microwalk: ray tracing displacement-mapped triangles directly, as Embree 4 user geometry.

pub mod embree;
pub mod error;
pub mod ffi;

pub use error::{Error, Result};

/// Where the build found Embree 4 (EMBREE_DIR, the project-local runtime, or the system).
pub fn embree_origin() -> &'static str {
    env!("MICROWALK_EMBREE_ORIGIN")
}
