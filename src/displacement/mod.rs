//! Displacement: the height field `h` that moves each point of a base triangle along its
//! interpolated normal, and the conservative bounds the shell is built from.
//!
//! The surface is `S(w) = P(w) + h(w) n(w)` where `w = (w0, w1, w2)` are barycentric
//! coordinates, `P(w) = Σ wᵢ Pᵢ`, and `n(w) = Σ wᵢ nᵢ` is the **unnormalised** linear blend of
//! the unit vertex normals. With this blend the shell's caps are flat triangles and its sides are
//! exact bilinear patches (see [`crate::shell`]).

use glam::{Vec2, Vec3};

/// Where a height is asked for: a point of a base triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BasePoint {
    /// The base triangle (Embree's `primID`).
    pub prim: u32,
    /// Barycentric coordinates `(w0, w1, w2)` in the triangle's own vertex order.
    pub bary: [f32; 3],
    /// The undisplaced position `P(w)`. Points on a shared edge or vertex get bit-identical
    /// positions from both triangles, so a height that depends only on `position` (or `uv`) is
    /// continuous across the mesh.
    pub position: Vec3,
    /// The interpolated texture coordinate (zero when the mesh has none).
    pub uv: Vec2,
}

/// Points a height is asked for at once by [`Displacement::heights_lanes`].
pub const POINT_LANES: usize = 8;

/// [`POINT_LANES`] points of one base triangle side by side, each value by coordinate and lane
/// (`position[1][l]` is lane `l`'s y): a tile's grid vertices as the walk asks for their heights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointLanes {
    /// The base triangle (Embree's `primID`).
    pub prim: u32,
    /// Barycentric coordinates, as [`BasePoint::bary`].
    pub bary: [[f32; POINT_LANES]; 3],
    /// Undisplaced positions, as [`BasePoint::position`].
    pub position: [[f32; POINT_LANES]; 3],
    /// Texture coordinates, as [`BasePoint::uv`].
    pub uv: [[f32; POINT_LANES]; 2],
}

impl PointLanes {
    /// Lane `l`'s point.
    #[inline]
    pub fn point(&self, l: usize) -> BasePoint {
        BasePoint {
            prim: self.prim,
            bary: [self.bary[0][l], self.bary[1][l], self.bary[2][l]],
            position: Vec3::new(
                self.position[0][l],
                self.position[1][l],
                self.position[2][l],
            ),
            uv: Vec2::new(self.uv[0][l], self.uv[1][l]),
        }
    }
}

/// A triangle as the displacement sees it when asked for bounds: a base triangle, or a
/// sub-triangle of one (a patch, or a level of a hierarchy over its grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseTriangle {
    /// The base triangle (Embree's `primID`), also when this is a sub-triangle of it.
    pub prim: u32,
    /// The undisplaced corner positions, in the base triangle's orientation.
    pub positions: [Vec3; 3],
    /// The corners' texture coordinates (zero when the mesh has none).
    pub uvs: [Vec2; 3],
}

/// A height field over a mesh. Callbacks are monomorphised over the implementing type, so
/// `height` is a direct (inlinable) call in the walk's inner loop.
pub trait Displacement: Send + Sync + 'static {
    /// The height at a point of a base triangle, in the same units as the mesh.
    fn height(&self, at: &BasePoint) -> f32;

    /// Conservative bounds `[min, max]` of `height` over a triangle.
    ///
    /// It is asked for whole base triangles and for **any sub-triangle of one** (patches, the
    /// levels of a hierarchy): `triangle.prim` is then the base triangle's, and `positions` and
    /// `uvs` are the sub-triangle's corners, interpolated from the base triangle's vertices.
    /// The bounds must hold for `height` at every point inside that triangle, as the mesh asks
    /// for it: its `BasePoint` is interpolated from the base triangle's vertices in f32, so it
    /// may stray from the exact sub-triangle by a few ulps of the coordinates (the
    /// implementations here allow 16 ulps of the largest corner coordinate). Smaller triangles
    /// should get tighter bounds: they decide how tight the shells are, hence how fast the walk
    /// is. Heights outside a base triangle's bounds are clamped to them, so the surface always
    /// lies inside its shell.
    fn bounds(&self, triangle: &BaseTriangle) -> [f32; 2];

    /// Bounds over every cell of the grid of `side` cells a side over a triangle (a base
    /// triangle or any sub-triangle of one, as for [`Self::bounds`]), at once: `out[i]`
    /// (`side²` entries) for cell [`crate::grid::Cell::from_index`]`(i, side)`, with the same
    /// contract as [`Self::bounds`] on that sub-triangle. Returns `false`, and leaves `out`
    /// alone, where it has nothing better than asking [`Self::bounds`] cell by cell (the
    /// default). The mesh asks it for its patches (over base triangles) and, with `side` 2,
    /// for the four children of each region of the hierarchy inside a patch.
    fn grid_bounds(&self, triangle: &BaseTriangle, side: u32, out: &mut [[f32; 2]]) -> bool {
        let _ = (triangle, side, out);
        false
    }

    /// The heights at many points: `out[i]` is bit for bit `height(&at[i])`, or NaN where it
    /// is NaN (the slices have one length). Implementations may evaluate several points at once (SIMD); the walk asks
    /// for a tile of grid vertices at a time.
    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        for (o, a) in out.iter_mut().zip(at) {
            *o = self.height(a);
        }
    }

    /// The heights at the first `out.len()` (at most [`POINT_LANES`]) points of `at`, given side
    /// by side: `out[l]` is bit for bit `height(&at.point(l))`, or NaN where it is NaN. The
    /// other lanes hold points of the same plane, possibly outside the triangle, which an
    /// implementation may evaluate and drop. The default asks [`Self::heights`].
    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        let points: [BasePoint; POINT_LANES] = std::array::from_fn(|l| at.point(l));
        self.heights(&points[..out.len()], out);
    }
}

/// `f32::EPSILON` as a shorthand in the rounding margins below.
const EPS: f32 = f32::EPSILON;

// ---------------------------------------------------------------------------------------------
// Constant
// ---------------------------------------------------------------------------------------------

/// The same height `c` everywhere: the base surface offset along its normals. Bounds `[c, c]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constant(pub f32);

impl Displacement for Constant {
    #[inline]
    fn height(&self, _at: &BasePoint) -> f32 {
        self.0
    }

    fn bounds(&self, _triangle: &BaseTriangle) -> [f32; 2] {
        [self.0, self.0]
    }
}

// ---------------------------------------------------------------------------------------------
// Sine
// ---------------------------------------------------------------------------------------------

/// A plane-wave ripple `h = amplitude · sin(2π · frequency · (position · axis))`.
///
/// It depends only on the base position, so it is continuous across shared edges. `axis` is
/// used as given (normally a unit vector; its length scales the frequency). With a unit axis,
/// `frequency` is in cycles per unit length along the axis.
///
/// Bounds are tight per triangle: the phase is linear in position, so over a triangle it spans
/// the interval between its smallest and largest vertex phase (widened by a rounding margin);
/// the sine's extremes over that interval are ±1 if it contains a crest (trough), otherwise the
/// larger (smaller) endpoint value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sine {
    /// Peak height (may be negative, which flips the ripple).
    pub amplitude: f32,
    /// Cycles per unit of `position · axis`.
    pub frequency: f32,
    /// The direction the wave travels along.
    pub axis: Vec3,
}

impl Sine {
    /// The angular wave number `2π · frequency`, computed identically in `height` and `bounds`.
    #[inline]
    fn wave_number(&self) -> f32 {
        std::f32::consts::TAU * self.frequency
    }
}

impl Displacement for Sine {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        self.amplitude * (self.wave_number() * at.position.dot(self.axis)).sin()
    }

    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        use std::f64::consts::{FRAC_PI_2, TAU};
        let k = self.wave_number() as f64;
        let axis = self.axis.as_dvec3();
        let phases = t.positions.map(|p| k * p.as_dvec3().dot(axis));
        // How far the f32 phase of a sample can stray from the exact phase of the exact point:
        // rounding of the barycentric blend, of the dot product and of the product with k, all a
        // few ulps of the largest term `|k| Σ |axis_j| max |P_j|`.
        let max_abs = t.positions.iter().fold(Vec3::ZERO, |m, p| m.max(p.abs()));
        let scale = k.abs() * axis.abs().dot(max_abs.as_dvec3());
        let margin = 16.0 * EPS as f64 * (scale + 1.0);
        let lo = phases.iter().copied().fold(f64::INFINITY, f64::min) - margin;
        let hi = phases.iter().copied().fold(f64::NEG_INFINITY, f64::max) + margin;
        // Does [lo, hi] contain c + 2πn for some integer n?
        let contains = |c: f64| c + TAU * ((lo - c) / TAU).ceil() <= hi;
        let span = hi - lo;
        let (s_lo, s_hi) = if span.is_nan() || span >= TAU {
            (-1.0, 1.0)
        } else {
            let (a, b) = (lo.sin(), hi.sin());
            let max = if contains(FRAC_PI_2) { 1.0 } else { a.max(b) };
            let min = if contains(-FRAC_PI_2) { -1.0 } else { a.min(b) };
            (min, max)
        };
        // f32 sin and the product with the amplitude round by an ulp or two.
        let slack = 4.0 * EPS as f64;
        let s_lo = (s_lo - slack).max(-1.0 - slack);
        let s_hi = (s_hi + slack).min(1.0 + slack);
        let amp = self.amplitude as f64;
        let (lo, hi) = if amp >= 0.0 {
            (amp * s_lo, amp * s_hi)
        } else {
            (amp * s_hi, amp * s_lo)
        };
        [round_down(lo), round_up(hi)]
    }
}

/// The largest f32 not above `x`.
pub(crate) fn round_down(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) > x { f.next_down() } else { f }
}

/// The smallest f32 not below `x`.
pub(crate) fn round_up(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) < x { f.next_up() } else { f }
}

mod fbm;
mod height_map;
mod noise;

pub use fbm::Fbm;
pub use height_map::HeightMap;
pub use noise::{
    NoiseJet, PERLIN_BOUND, PERLIN_HESSIAN, PERLIN_LIPSCHITZ, PERLIN_ROUNDING, PERLIN_THIRD,
    perlin, perlin_jet,
};

// ---------------------------------------------------------------------------------------------
// Builtin
// ---------------------------------------------------------------------------------------------

/// One of the built-in displacements, chosen at run time (for the command line). Dispatch is a
/// `match`, so it stays monomorphic and allocation-free.
#[derive(Debug, Clone, PartialEq)]
pub enum Builtin {
    /// See [`Constant`].
    Constant(Constant),
    /// See [`Sine`].
    Sine(Sine),
    /// See [`Fbm`].
    Fbm(Fbm),
    /// See [`HeightMap`].
    HeightMap(HeightMap),
}

impl Displacement for Builtin {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        match self {
            Builtin::Constant(d) => d.height(at),
            Builtin::Sine(d) => d.height(at),
            Builtin::Fbm(d) => d.height(at),
            Builtin::HeightMap(d) => d.height(at),
        }
    }

    fn bounds(&self, triangle: &BaseTriangle) -> [f32; 2] {
        match self {
            Builtin::Constant(d) => d.bounds(triangle),
            Builtin::Sine(d) => d.bounds(triangle),
            Builtin::Fbm(d) => d.bounds(triangle),
            Builtin::HeightMap(d) => d.bounds(triangle),
        }
    }

    fn grid_bounds(&self, triangle: &BaseTriangle, side: u32, out: &mut [[f32; 2]]) -> bool {
        match self {
            Builtin::Constant(d) => d.grid_bounds(triangle, side, out),
            Builtin::Sine(d) => d.grid_bounds(triangle, side, out),
            Builtin::Fbm(d) => d.grid_bounds(triangle, side, out),
            Builtin::HeightMap(d) => d.grid_bounds(triangle, side, out),
        }
    }

    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        match self {
            Builtin::Constant(d) => d.heights(at, out),
            Builtin::Sine(d) => d.heights(at, out),
            Builtin::Fbm(d) => d.heights(at, out),
            Builtin::HeightMap(d) => d.heights(at, out),
        }
    }

    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        match self {
            Builtin::Constant(d) => d.heights_lanes(at, out),
            Builtin::Sine(d) => d.heights_lanes(at, out),
            Builtin::Fbm(d) => d.heights_lanes(at, out),
            Builtin::HeightMap(d) => d.heights_lanes(at, out),
        }
    }
}
