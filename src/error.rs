//! The library's error type: everything that can go wrong building or tracing a displaced mesh,
//! with Embree's own code and message where Embree reported it.

use std::path::PathBuf;

/// A microwalk error. Every variant's `Display` names the problem and where it is.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Embree reported an error through its error callback or `rtcGetDeviceError`.
    #[error("Embree error {name} ({code}): {message}")]
    Embree {
        /// Embree's `RTCError` code.
        code: u32,
        /// The code's name, e.g. `RTC_ERROR_INVALID_OPERATION`.
        name: String,
        /// The message Embree passed to its error callback (or the code's name if none came).
        message: String,
    },
    /// The mesh has no triangles (or no vertices).
    #[error("mesh is empty: {0}")]
    EmptyMesh(&'static str),
    /// Two per-vertex arrays disagree in length.
    #[error("{what} has {got} entries but the mesh has {expected} vertices")]
    LengthMismatch {
        /// Which array.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The number of vertices.
        expected: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("{what} {index} is not finite: {value:?}")]
    NonFinite {
        /// Which array.
        what: &'static str,
        /// The entry's index.
        index: usize,
        /// Its value (uv padded with a zero).
        value: [f32; 3],
    },
    /// A triangle refers to a vertex that does not exist.
    #[error(
        "triangle {triangle} refers to vertex {index}, but the mesh has {vertex_count} vertices"
    )]
    IndexOutOfRange {
        /// The triangle.
        triangle: usize,
        /// The index it holds.
        index: u32,
        /// The number of vertices.
        vertex_count: usize,
    },
    /// A triangle has (numerically) zero area.
    #[error("triangle {triangle} has zero area (vertices {vertices:?})")]
    ZeroAreaTriangle {
        /// The triangle.
        triangle: usize,
        /// Its vertex indices.
        vertices: [u32; 3],
    },
    /// A vertex normal is zero (or too short to normalise).
    #[error("vertex normal {vertex} has zero length")]
    ZeroNormal {
        /// The vertex.
        vertex: usize,
    },
    /// Not returned by `DisplacedMesh::new`: triangles whose shell folds are traced by the
    /// general route ([`crate::mesh::Route`]). Kept so that the C interface's status numbers
    /// (`MW_ERROR_SHELL_FOLDS`) stay as they are.
    #[error("triangle {triangle}: the displacement shell folds: {reason}")]
    ShellFolds {
        /// The triangle.
        triangle: usize,
        /// What folds, and what to change.
        reason: String,
    },
    /// The grid resolution is out of range.
    #[error("grid resolution N = {n} is out of range (1 to {max})")]
    Resolution {
        /// The resolution asked for.
        n: u32,
        /// The largest allowed ([`crate::MAX_N`]).
        max: u32,
    },
    /// A displacement's bounds are not finite or have min > max.
    #[error("displacement bounds of triangle {triangle} are invalid: [{min}, {max}]")]
    InvalidBounds {
        /// The triangle.
        triangle: usize,
        /// The lower bound given.
        min: f32,
        /// The upper bound given.
        max: f32,
    },
    /// A height map could not be used.
    #[error("height map {path:?}: {reason}")]
    HeightMap {
        /// The file (or a placeholder for one made in memory).
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A mesh file could not be read.
    #[error("mesh file {path:?}: {reason}")]
    MeshFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Memory needed exceeds what is allowed.
    #[error("{what} needs {bytes} bytes, more than the budget of {budget} bytes")]
    TooLarge {
        /// What was to be built.
        what: String,
        /// The bytes it needs (estimated).
        bytes: u64,
        /// The bytes allowed.
        budget: u64,
    },
    /// Rust code called from an Embree callback panicked; the ray reported no hit.
    #[error("a callback panicked inside Embree: {0}")]
    CallbackPanic(String),
    /// Any other invalid argument.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, Error>;
