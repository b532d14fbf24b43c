//! A small safe layer over the raw Embree 4 bindings in [`crate::ffi`]: RAII handles that release
//! what they own, Embree's error callback turned into [`Error`](crate::Error) values, and plain
//! Rust ray and hit types.
//!
//! Every handle keeps its raw Embree handle reachable through `as_raw` so a renderer that has its
//! own bindings can mix them with ours.

mod device;
mod geometry;
mod ray;
mod scene;

pub(crate) use device::check_raw;
pub use device::{Device, MemoryCounter};
pub(crate) use geometry::KeptState;
pub use geometry::{Geometry, GeometryKind};
pub use ray::{Hit, INVALID_ID, Ray};
pub use scene::Scene;
