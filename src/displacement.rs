//! Displacement: the height field `h` that moves each point of a base triangle along its
//! interpolated normal, and the conservative bounds the shell is built from.
//!
//! The surface is `S(w) = P(w) + h(w) n(w)` where `w = (w0, w1, w2)` are barycentric
//! coordinates, `P(w) = Σ wᵢ Pᵢ`, and `n(w) = Σ wᵢ nᵢ` is the **unnormalised** linear blend of
//! the unit vertex normals. With this blend the shell's caps are flat triangles and its sides are
//! exact bilinear patches (see [`crate::shell`]).

use std::path::{Path, PathBuf};

use glam::{Vec2, Vec3};

use crate::error::{Error, Result};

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

/// A base triangle as the displacement sees it when asked for bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseTriangle {
    /// The base triangle (Embree's `primID`).
    pub prim: u32,
    /// The undisplaced vertex positions, in the triangle's own vertex order.
    pub positions: [Vec3; 3],
    /// The vertex texture coordinates (zero when the mesh has none).
    pub uvs: [Vec2; 3],
}

/// A height field over a mesh. Callbacks are monomorphised over the implementing type, so
/// `height` is a direct (inlinable) call in the walk's inner loop.
pub trait Displacement: Send + Sync + 'static {
    /// The height at a point of a base triangle, in the same units as the mesh.
    fn height(&self, at: &BasePoint) -> f32;

    /// Conservative bounds `[min, max]` of `height` over the whole triangle. Heights outside
    /// them are clamped to them, so the surface always lies inside its shell.
    fn bounds(&self, triangle: &BaseTriangle) -> [f32; 2];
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
fn round_down(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) > x { f.next_down() } else { f }
}

/// The smallest f32 not below `x`.
fn round_up(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) < x { f.next_up() } else { f }
}

// ---------------------------------------------------------------------------------------------
// Fractal gradient noise
// ---------------------------------------------------------------------------------------------

/// A 32-bit integer hash of a lattice point and a seed (additive mix, then the `lowbias32`
/// finaliser). Pure, so noise needs no tables or global state.
#[inline]
fn hash(x: i32, y: i32, z: i32, seed: u32) -> u32 {
    let mut h = seed
        .wrapping_add((x as u32).wrapping_mul(0x8da6_b343))
        .wrapping_add((y as u32).wrapping_mul(0xd816_3841))
        .wrapping_add((z as u32).wrapping_mul(0xcb1a_b31f));
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^ (h >> 16)
}

/// Perlin's gradient selection: one of the 12 cube-edge vectors `(±1, ±1, 0)` and
/// permutations (16 cases, 4 of them repeated), dotted with `(x, y, z)`.
#[inline]
fn grad(h: u32, x: f32, y: f32, z: f32) -> f32 {
    let h = h >> 28;
    let u = if h < 8 { x } else { y };
    let v = if h < 4 {
        y
    } else if h == 12 || h == 14 {
        x
    } else {
        z
    };
    (if h & 1 == 0 { u } else { -u }) + (if h & 2 == 0 { v } else { -v })
}

/// The quintic fade `6t⁵ − 15t⁴ + 10t³` (`fade(1 − t) = 1 − fade(t)`).
#[inline]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + t * (b - a)
}

/// One octave of 3-D gradient noise (Perlin's improved noise, 2002: 12 edge gradients, quintic
/// fade) with lattice gradients chosen by hashing the lattice point with `seed`.
///
/// It is zero at lattice points, continuous with continuous first and second derivatives, and
/// `|perlin(p, seed)| ≤` [`PERLIN_BOUND`] and `|∇perlin| ≤` [`PERLIN_LIPSCHITZ`] for every `p`
/// and `seed`.
#[inline]
pub fn perlin(p: Vec3, seed: u32) -> f32 {
    let f = p.floor();
    let (x, y, z) = (p.x - f.x, p.y - f.y, p.z - f.z);
    let (ix, iy, iz) = (f.x as i32, f.y as i32, f.z as i32);
    let (jx, jy, jz) = (ix.wrapping_add(1), iy.wrapping_add(1), iz.wrapping_add(1));
    let (u, v, w) = (fade(x), fade(y), fade(z));
    let g = |cx: i32, cy: i32, cz: i32, dx: f32, dy: f32, dz: f32| {
        grad(hash(cx, cy, cz, seed), dx, dy, dz)
    };
    let (x1, y1, z1) = (x - 1.0, y - 1.0, z - 1.0);
    lerp(
        lerp(
            lerp(g(ix, iy, iz, x, y, z), g(jx, iy, iz, x1, y, z), u),
            lerp(g(ix, jy, iz, x, y1, z), g(jx, jy, iz, x1, y1, z), u),
            v,
        ),
        lerp(
            lerp(g(ix, iy, jz, x, y, z1), g(jx, iy, jz, x1, y, z1), u),
            lerp(g(ix, jy, jz, x, y1, z1), g(jx, jy, jz, x1, y1, z1), u),
            v,
        ),
        w,
    )
}

/// A bound on `|perlin(p, seed)|` over all points and seeds.
///
/// In a lattice cell the noise is `Σ_c w_c(t) g_c · (t − c)` over the 8 corners `c`, with weights
/// `w_c ≥ 0` (products of fades) summing to 1. The hash can give every corner any gradient, so
/// the worst case over seeds is `F(t) = Σ_c w_c(t) s₂(t − c)`, where `s₂` is the sum of the two
/// largest absolute components (the best `g · d` for an edge gradient). Its maximum over the cell
/// is ≈ 1.03635, at t ≈ (0.355, 0.48, 0.5) and its images under the cell's symmetries (the known
/// ≈ 1.036 range of improved noise). A branch-and-bound over the cell with the Lipschitz constant
/// `|∂F/∂t_i| ≤ 6.625` (the argument of [`PERLIN_LIPSCHITZ`] applies to `F` as well) proves
/// `F ≤ 1.045` (test `perlin_bound_is_proved_by_branch_and_bound`); the remaining 0.005 absorbs
/// the f32 rounding of the evaluation (about 1e-6). A simpler analytic bound is 1.5, see
/// [`PERLIN_LIPSCHITZ`]. Actual seeds rarely approach the worst case (random samples peak near
/// 0.9).
pub const PERLIN_BOUND: f32 = 1.05;

/// A bound on the gradient length `|∇perlin|`, hence a Lipschitz constant of [`perlin`].
///
/// Per axis, `∂n/∂x = Σ_c ∂w_c/∂x (g_c · d_c) + Σ_c w_c g_c,x`. The second sum is at most 1 (a
/// convex combination of components in [−1, 1]). In the first, `|∂w_c/∂x| = fade'(t_x) W_y W_z`
/// with `fade' ≤ 15/8`, and `|g · d| ≤ |d_x| + |d_y| + |d_z|`; summed over corners this is
/// `fade'(t_x) (1 + 2 m(t_y) + 2 m(t_z))` with `m(t) = t (1 − fade t) + (1 − t) fade t`, and
/// `m(t) − ½ = (t − ½)(1 − 2 fade t) ≤ 0`. So `|∂n/∂x| ≤ 15/8 · 3 + 1 = 6.625`, and
/// `|∇n| ≤ √3 · 6.625 ≈ 11.475`. (The same `m ≤ ½` gives `|n| ≤ 1.5` directly.)
pub const PERLIN_LIPSCHITZ: f32 = 11.5;

/// Fractal Brownian motion: a sum of `octaves` [`perlin`] octaves at the base position,
/// `h = Σᵢ amplitude · gainⁱ · perlin(frequency · lacunarityⁱ · position + oᵢ, sᵢ)`, where the
/// octave seed `sᵢ` and sub-cell offset `oᵢ ∈ [0, 1)³` are hashed from `seed` and `i` (the
/// offsets keep the octaves' zeros at lattice points from lining up). Deterministic for a seed
/// and continuous across shared edges.
///
/// Bounds: each octave lies within `|amplitude · gainⁱ| · PERLIN_BOUND` ([`PERLIN_BOUND`]), and
/// within its value at the triangle's centroid ± `|amplitude · gainⁱ| · |frequency ·
/// lacunarityⁱ| · PERLIN_LIPSCHITZ · r` (`r` the largest centroid-to-vertex distance, plus a
/// rounding margin) ([`PERLIN_LIPSCHITZ`]); the tighter of the two is taken per octave and the
/// octaves' ranges are summed. Low octaves on small triangles therefore get tight bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fbm {
    /// Height scale of the first octave.
    pub amplitude: f32,
    /// Lattice cells per unit length of the first octave.
    pub frequency: f32,
    /// Number of octaves (0 gives a flat zero height).
    pub octaves: u32,
    /// Frequency ratio between successive octaves (typically 2).
    pub lacunarity: f32,
    /// Amplitude ratio between successive octaves (typically 0.5).
    pub gain: f32,
    /// Selects the noise; different seeds give unrelated noise.
    pub seed: u32,
}

impl Fbm {
    /// Octave `i`'s seed and offset, hashed from the seed.
    #[inline]
    fn octave(&self, i: u32) -> (u32, Vec3) {
        let h = hash(i as i32, 0x5bd1_e995_u32 as i32, 0, self.seed);
        let off = Vec3::new(
            (h & 1023) as f32,
            ((h >> 10) & 1023) as f32,
            ((h >> 20) & 1023) as f32,
        );
        (h, off * (1.0 / 1024.0))
    }
}

impl Displacement for Fbm {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        let (mut a, mut f, mut sum) = (self.amplitude, self.frequency, 0.0);
        for i in 0..self.octaves {
            let (seed, off) = self.octave(i);
            sum += a * perlin(at.position * f + off, seed);
            a *= self.gain;
            f *= self.lacunarity;
        }
        sum
    }

    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        let [p0, p1, p2] = t.positions;
        let centroid = (p0 + p1 + p2) / 3.0;
        let r = t
            .positions
            .iter()
            .map(|p| p.distance(centroid))
            .fold(0.0, f32::max);
        // Largest coordinate magnitude: scales the rounding of positions and scaled positions.
        let m = t
            .positions
            .iter()
            .map(|p| p.abs().max_element())
            .fold(0.0, f32::max);
        let (mut a, mut f) = (self.amplitude, self.frequency);
        let (mut lo, mut hi, mut total) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..self.octaves {
            let (seed, off) = self.octave(i);
            let (abs_a, abs_f) = (a.abs() as f64, f.abs() as f64);
            let global = abs_a * PERLIN_BOUND as f64;
            let c = (a * perlin(centroid * f + off, seed)) as f64;
            // Distance in noise space between the f32 inputs of a sample and of the centroid:
            // the triangle's extent plus the rounding of positions, blends and `p f + o`.
            let reach = abs_f * (r as f64 + 16.0 * (EPS * m) as f64)
                + 16.0 * EPS as f64 * (abs_f * m as f64 + 2.0);
            let e = abs_a * (PERLIN_LIPSCHITZ as f64 * reach + 1e-5);
            lo += (c - e).max(-global);
            hi += (c + e).min(global);
            total += global;
            a *= self.gain;
            f *= self.lacunarity;
        }
        // The f32 products and the running sum round by at most an ulp or two of each term.
        let slack = (self.octaves as f64 + 2.0) * EPS as f64 * total;
        [round_down(lo - slack), round_up(hi + slack)]
    }
}

// ---------------------------------------------------------------------------------------------
// Height map
// ---------------------------------------------------------------------------------------------

/// The path reported for height maps built from in-memory texels.
const IN_MEMORY: &str = "<in-memory texels>";

/// A grayscale image as a height field over the mesh's texture coordinates:
/// `h = offset + amplitude · texel`, with the texel value in [0, 1] (8-bit values / 255, 16-bit
/// values / 65535), sampled bilinearly.
///
/// Conventions: `u` runs left to right and `v` **bottom to top**: `v = 0` is the bottom edge of the
/// image (its last row), `v = 1` the top (its first row), as in OpenGL and OBJ files. Texel
/// `(column i, row j from the bottom)` has its centre at `((i + ½)/width, (j + ½)/height)`.
/// Addressing is **clamp-to-edge**: outside the centres of the border texels the border value
/// is held, so `uv` outside [0, 1]² never wraps.
///
/// Bounds are the min/max of the texels touched by the bilinear footprint of the triangle's uv
/// bounding box (a scan of that texel rectangle), scaled like the heights; they are exact in the
/// sense that the sampled heights use the same monotone f32 operations.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightMap {
    width: u32,
    height: u32,
    /// Rows bottom to top, 16-bit (8-bit images scaled by 257, exact).
    texels: Vec<u16>,
    amplitude: f32,
    offset: f32,
    /// `amplitude / 65535`: applied to a 16-bit texel value.
    scale: f32,
}

impl HeightMap {
    /// Reads a grayscale image (any format the `image` crate is built with; PNG here) of 8 or 16
    /// bits, with or without alpha (alpha is ignored). Errors name the path: unreadable file,
    /// undecodable data, a colour image (the reason names its colour type), or zero size.
    pub fn open(path: impl AsRef<Path>, amplitude: f32, offset: f32) -> Result<HeightMap> {
        let path = path.as_ref();
        let fail = |reason: String| Error::HeightMap {
            path: path.to_path_buf(),
            reason,
        };
        let image = image::ImageReader::open(path)
            .map_err(|e| fail(format!("cannot read file: {e}")))?
            .with_guessed_format()
            .map_err(|e| fail(format!("cannot read file: {e}")))?
            .decode()
            .map_err(|e| fail(format!("cannot decode image: {e}")))?;
        let (width, height) = (image.width(), image.height());
        let texels: Vec<u16> = match image {
            image::DynamicImage::ImageLuma8(b) => {
                b.into_raw().into_iter().map(|v| v as u16 * 257).collect()
            }
            image::DynamicImage::ImageLumaA8(b) => b
                .into_raw()
                .chunks_exact(2)
                .map(|p| p[0] as u16 * 257)
                .collect(),
            image::DynamicImage::ImageLuma16(b) => b.into_raw(),
            image::DynamicImage::ImageLumaA16(b) => {
                b.into_raw().chunks_exact(2).map(|p| p[0]).collect()
            }
            other => {
                return Err(fail(format!(
                    "not a grayscale image: colour type {:?} (expected L8, L16, La8 or La16; \
                     convert the image to grayscale)",
                    other.color()
                )));
            }
        };
        Self::build(width, height, texels, amplitude, offset, path)
    }

    /// A height map from 16-bit texels in row-major order, **top row first** (as images are
    /// stored), `width · height` of them; texel value `t` means `t / 65535`.
    pub fn from_luma16(
        width: u32,
        height: u32,
        texels: Vec<u16>,
        amplitude: f32,
        offset: f32,
    ) -> Result<HeightMap> {
        Self::build(
            width,
            height,
            texels,
            amplitude,
            offset,
            Path::new(IN_MEMORY),
        )
    }

    /// A height map from 8-bit texels in row-major order, top row first; `t` means `t / 255`.
    pub fn from_luma8(
        width: u32,
        height: u32,
        texels: &[u8],
        amplitude: f32,
        offset: f32,
    ) -> Result<HeightMap> {
        let texels = texels.iter().map(|&v| v as u16 * 257).collect();
        Self::build(
            width,
            height,
            texels,
            amplitude,
            offset,
            Path::new(IN_MEMORY),
        )
    }

    fn build(
        width: u32,
        height: u32,
        mut texels: Vec<u16>,
        amplitude: f32,
        offset: f32,
        path: &Path,
    ) -> Result<HeightMap> {
        let fail = |reason: String| Error::HeightMap {
            path: PathBuf::from(path),
            reason,
        };
        if width == 0 || height == 0 {
            return Err(fail(format!("image has zero size ({width} x {height})")));
        }
        let expected = (width as usize).checked_mul(height as usize);
        if expected != Some(texels.len()) {
            return Err(fail(format!(
                "{width} x {height} image needs {width}·{height} texels, got {}",
                texels.len()
            )));
        }
        if !amplitude.is_finite() || !offset.is_finite() {
            return Err(fail(format!(
                "amplitude {amplitude} and offset {offset} must be finite"
            )));
        }
        // Store rows bottom to top so that row index = v · height − ½.
        let w = width as usize;
        for j in 0..height as usize / 2 {
            let (top, bottom) = texels.split_at_mut((height as usize - 1 - j) * w);
            top[j * w..(j + 1) * w].swap_with_slice(&mut bottom[..w]);
        }
        Ok(HeightMap {
            width,
            height,
            texels,
            amplitude,
            offset,
            scale: amplitude / 65535.0,
        })
    }

    /// Image size in texels, `(width, height)`.
    pub fn dimensions(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Height of a texel value 1 above a texel value 0.
    pub fn amplitude(&self) -> f32 {
        self.amplitude
    }

    /// Height of a texel value 0.
    pub fn offset(&self) -> f32 {
        self.offset
    }

    /// The 16-bit value at column `i`, row `j` counted from the bottom.
    #[inline]
    fn texel(&self, i: usize, j: usize) -> f32 {
        self.texels[j * self.width as usize + i] as f32
    }

    /// Texel-space coordinate along one axis, clamped to the border centres (NaN goes to 0).
    #[inline]
    fn coord(t: f32, n: u32) -> f32 {
        (t * n as f32 - 0.5).max(0.0).min((n - 1) as f32)
    }

    /// `offset + amplitude · value/65535`, monotone in `value`.
    #[inline]
    fn scaled(&self, value: f32) -> f32 {
        self.offset + self.scale * value
    }

    /// The bilinearly interpolated height at a texture coordinate.
    #[inline]
    pub fn sample(&self, uv: Vec2) -> f32 {
        let x = Self::coord(uv.x, self.width);
        let y = Self::coord(uv.y, self.height);
        let (i0, j0) = (x as usize, y as usize);
        let i1 = (i0 + 1).min(self.width as usize - 1);
        let j1 = (j0 + 1).min(self.height as usize - 1);
        let (fx, fy) = (x - i0 as f32, y - j0 as f32);
        let bottom = lerp(self.texel(i0, j0), self.texel(i1, j0), fx);
        let top = lerp(self.texel(i0, j1), self.texel(i1, j1), fx);
        self.scaled(lerp(bottom, top, fy))
    }

    /// The texel index range `[first, last]` that bilinear samples at coordinates in `[lo, hi]`
    /// give nonzero weight: `[⌊x_min⌋, ⌈x_max⌉]` in clamped texel space.
    fn footprint(lo: f32, hi: f32, n: u32) -> (usize, usize) {
        // A small widening covers the rounding of interpolated sample coordinates.
        let pad = 8.0 * EPS * lo.abs().max(hi.abs()).max(1.0);
        let first = Self::coord(lo - pad, n) as usize;
        // The right-hand neighbour of texel k has weight 0 at x = k exactly (`a + 0·(b − a) = a`),
        // so the footprint ends at ⌈x_max⌉; `coord` already clamps it to the last texel.
        let last = Self::coord(hi + pad, n).ceil() as usize;
        (first, last)
    }
}

impl Displacement for HeightMap {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        self.sample(at.uv)
    }

    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        let [a, b, c] = t.uvs;
        let (lo, hi) = (a.min(b).min(c), a.max(b).max(c));
        if !(lo.is_finite() && hi.is_finite()) {
            // NaN coordinates sample the corner texel, infinite ones an edge: use everything.
            return self.range(0, self.width as usize - 1, 0, self.height as usize - 1);
        }
        let (i0, i1) = Self::footprint(lo.x, hi.x, self.width);
        let (j0, j1) = Self::footprint(lo.y, hi.y, self.height);
        self.range(i0, i1, j0, j1)
    }
}

impl HeightMap {
    /// Scaled min/max over the texel rectangle `[i0, i1] × [j0, j1]`.
    fn range(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> [f32; 2] {
        let w = self.width as usize;
        let (mut min, mut max) = (u16::MAX, 0u16);
        for j in j0..=j1 {
            for &v in &self.texels[j * w + i0..=j * w + i1] {
                min = min.min(v);
                max = max.max(v);
            }
        }
        let (a, b) = (self.scaled(min as f32), self.scaled(max as f32));
        [a.min(b), a.max(b)]
    }
}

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
}
