//! microwalk: ray tracing displacement-mapped triangles directly, as Embree 4 user geometry.
//!
//! Data flows mesh -> shell -> walk -> Embree hit: a [`mesh::DisplacedMesh`] holds the base
//! triangles, vertex normals, grid resolution `N` and a [`displacement::Displacement`]; each
//! triangle's [`shell`] bounds its displaced surface and tells where a ray enters it; the
//! [`walk`] steps through the triangle's barycentric [`grid`] testing one [`microtriangle`] per
//! cell; [`geometry`] registers it all with Embree as user geometry. [`pretess`] writes the same
//! microtriangles as an ordinary Embree triangle mesh: the exact reference.

// `!(x > y)` is how this crate rejects NaN along with small values; keep it readable as is.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod capi;
pub mod descent;
pub mod displacement;
pub mod embed;
pub mod embree;
pub mod error;
pub mod ffi;
pub mod geometry;
pub mod grid;
#[cfg(feature = "lab")]
pub mod lab;
pub mod mesh;
pub mod microtriangle;
pub mod patch;
pub mod pretess;
pub mod shell;
pub mod walk;

pub use error::{Error, Result};

/// Where the build found Embree 4 (EMBREE_DIR, the project-local runtime, or the system).
pub fn embree_origin() -> &'static str {
    env!("MICROWALK_EMBREE_ORIGIN")
}
