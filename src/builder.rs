//! [`DisplacedMeshBuilder`]: a [`DisplacedMesh`] with its options named.

use crate::displacement::Displacement;
use crate::error::Result;
use crate::mesh::{DisplacedMesh, MeshData};

/// The grid resolution a builder uses unless told otherwise.
pub const DEFAULT_RESOLUTION: u32 = 64;

/// Options for building a [`DisplacedMesh`]; made by [`DisplacedMesh::builder`].
///
/// ```no_run
/// # fn main() -> microwalk::Result<()> {
/// use microwalk::{Constant, DisplacedMesh, MeshData};
/// # let data = MeshData::default();
/// let mesh = DisplacedMesh::builder(data, Constant(0.1))
///     .resolution(256)
///     .patches(8)
///     .build()?;
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
#[must_use = "a builder does nothing until `build` is called"]
pub struct DisplacedMeshBuilder<D: Displacement> {
    data: MeshData,
    displacement: D,
    n: u32,
    patches: Option<u32>,
    hierarchy: bool,
    cache_bytes: Option<usize>,
}

impl<D: Displacement> DisplacedMesh<D> {
    /// A builder for a mesh of `data` displaced by `displacement`, at grid resolution
    /// [`DEFAULT_RESOLUTION`], with the default patches and the hierarchy inside them.
    pub fn builder(data: MeshData, displacement: D) -> DisplacedMeshBuilder<D> {
        DisplacedMeshBuilder {
            data,
            displacement,
            n: DEFAULT_RESOLUTION,
            patches: None,
            hierarchy: true,
            cache_bytes: None,
        }
    }
}

impl<D: Displacement> DisplacedMeshBuilder<D> {
    /// The grid resolution `N`: each base triangle is cut into `N²` microtriangles, in
    /// `1..=`[`MAX_N`](crate::MAX_N).
    pub fn resolution(mut self, n: u32) -> Self {
        self.n = n;
        self
    }

    /// Patches per side `P` (must divide `N`): each base triangle becomes `P²` Embree
    /// primitives, each with its own shell, so that Embree's BVH skips empty space. The
    /// default ([`auto_per_side`](crate::patch::auto_per_side)) keeps the mesh within about a
    /// million primitives: the fewest that make patches of at most 8 cells a side (whose every
    /// microtriangle is tested, the fastest way through a patch; patches of 12 or 16 cells are
    /// too, two levels down, where the cache keeps their tiles) where that fits, else the
    /// largest divisor of `N` up to 8 or `N / 8` that does (`P = 8` at `N = 64` up to 16,384
    /// triangles, 1 from 262,144; `N / 8` below where 8 divides `N`). More, smaller patches
    /// can trace faster (Embree's BVH culls their boxes for less than a callback costs) for a
    /// longer build and more memory (Embree keeps each primitive); fewer, larger ones build
    /// faster: README, "How fast, and how much memory". The microtriangles do not change.
    pub fn patches(mut self, per_side: u32) -> Self {
        self.patches = Some(per_side);
        self
    }

    /// Whether walks descend through a hierarchy of sub-triangles inside large patches (on by
    /// default); off, each patch is walked whole, as the paper does. The microtriangles do not
    /// change.
    pub fn hierarchy(mut self, on: bool) -> Self {
        self.hierarchy = on;
        self
    }

    /// The most bytes the cache may hold (0: no cache; the default is
    /// [`DEFAULT_CACHE_BYTES`](crate::cache::DEFAULT_CACHE_BYTES)). The cache keeps the heights
    /// walks compute and the bounds of the sub-triangles they descend through inside large
    /// patches, bit for bit, so the hits do not change; only what they cost. A limit smaller
    /// than what the rays read costs throughput gracefully, from the fully cached speed down to
    /// about that of no cache, never below it: once the cache is full and most misses are of
    /// tiles it recently overwrote, it keeps only some of them (see `cache::admission`).
    pub fn cache_bytes(mut self, limit: usize) -> Self {
        self.cache_bytes = Some(limit);
        self
    }

    /// Validates the data and builds the mesh.
    ///
    /// # Errors
    /// Every error of [`DisplacedMesh::new`], and [`Error::InvalidArgument`](crate::Error) if
    /// the patches per side do not divide `N`.
    pub fn build(self) -> Result<DisplacedMesh<D>> {
        let mesh = DisplacedMesh::with_options(
            self.data,
            self.n,
            self.displacement,
            self.patches,
            self.hierarchy,
        )?;
        Ok(match self.cache_bytes {
            Some(limit) => mesh.with_cache_bytes(limit),
            None => mesh,
        })
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::*;
    use crate::displacement::Sine;

    fn triangle() -> MeshData {
        MeshData {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            normals: vec![Vec3::Z; 3],
            uvs: None,
            triangles: vec![[0, 1, 2]],
        }
    }

    fn ripple() -> Sine {
        Sine {
            amplitude: 0.05,
            frequency: 2.0,
            axis: Vec3::X,
        }
    }

    fn error(b: DisplacedMeshBuilder<Sine>) -> String {
        match b.build() {
            Ok(_) => panic!("built"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn options_reach_the_mesh() {
        let mesh = DisplacedMesh::builder(triangle(), ripple())
            .build()
            .unwrap();
        assert_eq!(mesh.n(), DEFAULT_RESOLUTION);
        assert_eq!(
            mesh.patches_per_side(),
            crate::patch::auto_per_side(DEFAULT_RESOLUTION, 1)
        );
        let mesh = DisplacedMesh::builder(triangle(), ripple())
            .resolution(48)
            .patches(3)
            .hierarchy(false)
            .build()
            .unwrap();
        assert_eq!((mesh.n(), mesh.patches_per_side()), (48, 3));
        assert_eq!(mesh.patch_count(), 9);
        // Without the hierarchy no patch splits, however large.
        let big = DisplacedMesh::builder(triangle(), ripple())
            .resolution(1024)
            .patches(1)
            .hierarchy(false)
            .build()
            .unwrap();
        assert!(!big.splits(&big.patch(0)));
        let split = DisplacedMesh::builder(triangle(), ripple())
            .resolution(1024)
            .patches(1)
            .build()
            .unwrap();
        assert!(split.splits(&split.patch(0)));
        // The cache's limit: none at all, or at most the bytes given.
        let uncached = DisplacedMesh::builder(triangle(), ripple())
            .cache_bytes(0)
            .build()
            .unwrap();
        assert_eq!(uncached.cache_stats().bytes, 0);
        let cached = DisplacedMesh::builder(triangle(), ripple())
            .patches(4)
            .cache_bytes(64 << 10)
            .build()
            .unwrap();
        let bytes = cached.cache_stats().bytes;
        assert!(bytes > 0 && bytes <= 64 << 10, "{bytes}");
    }

    #[test]
    fn bad_options_are_errors() {
        let e = error(DisplacedMesh::builder(triangle(), ripple()).resolution(0));
        assert!(e.contains("N = 0"), "{e}");
        let e = error(
            DisplacedMesh::builder(triangle(), ripple())
                .resolution(10)
                .patches(3),
        );
        assert!(e.contains("do not divide"), "{e}");
    }
}
