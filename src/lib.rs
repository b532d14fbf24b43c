//! microwalk: ray tracing displacement-mapped triangles directly, as Embree 4 user geometry.
//!
//! A [`DisplacedMesh`] holds a base triangle mesh ([`MeshData`]: positions, vertex normals,
//! optional uv), a grid resolution `N` and a [`Displacement`]. [`user_geometry`] makes it an
//! Embree user geometry: each ray walks the base triangle's barycentric grid of `N²`
//! microtriangles to its first hit (Smits, Shirley & Stark 2000), so memory stays at the size of
//! the base mesh. Hits report the base triangle (`prim_id`) and its barycentrics; a [`Shader`]
//! turns them into [`Shading`] data. [`embed`] adds displaced meshes to an Embree scene the
//! renderer owns; [`capi`] is the same for C and C++.
//!
//! Conventions: a base triangle `(P0, P1, P2)` has the geometric normal
//! `Ng = (P1 - P0) x (P2 - P0)` (Embree's) and barycentrics `w = (w0, w1, w2)` with Embree's
//! `u = w1`, `v = w2`; the displaced surface is `S(w) = P(w) + h(w) n(w)`, `n(w) = Σ wᵢ nᵢ` the
//! unnormalised blend of the unit vertex normals, with heights clamped into the displacement's
//! bounds.
//!
//! The README (its Rust example is compiled and run as a doctest) shows a complete program, and
//! `examples/` more.

// `!(x > y)` is how this crate rejects NaN along with small values; keep it readable as is.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![deny(missing_docs)]

pub mod builder;
pub mod cache;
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
mod leaf;
pub mod mesh;
pub mod microtriangle;
mod panic;
pub mod patch;
pub mod pretess;
pub mod shading;
pub mod shell;
pub mod walk;

pub use builder::DisplacedMeshBuilder;
pub use cache::CacheStats;
pub use displacement::{
    BasePoint, BaseTriangle, Builtin, Constant, Displacement, Fbm, HeightMap, PointLanes, Sine,
};
pub use embree::{Device, Geometry, Hit, Ray, Scene};
pub use error::{Error, Result};
pub use geometry::{CallbackLog, Counters, user_geometry};
/// The vector types of this crate's API.
pub use glam;
pub use grid::Cell;
pub use mesh::{DisplacedMesh, Located, MAX_N, MeshData, MeshStats, Route};
pub use shading::{Shader, Shading, Tangents};

/// The README's code blocks, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;

/// Where the build found Embree 4 (EMBREE_DIR, the project-local runtime, or the system).
pub fn embree_origin() -> &'static str {
    env!("MICROWALK_EMBREE_ORIGIN")
}
