//! Displacement: the height field `h` that moves each point of a base triangle along its
//! interpolated normal, and the conservative bounds the shell is built from.
//!
//! The surface is `S(w) = P(w) + h(w) n(w)` where `w = (w0, w1, w2)` are barycentric
//! coordinates, `P(w) = Σ wᵢ Pᵢ`, and `n(w) = Σ wᵢ nᵢ` is the **unnormalised** linear blend of
//! the unit vertex normals. With this blend the shell's caps are flat triangles and its sides are
//! exact bilinear patches (see [`crate::shell`]).

use std::path::{Path, PathBuf};

use glam::{DVec3, Vec2, Vec3};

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

/// `x.floor()`, inline: without SSE4.1 the standard one is a call into libm, three per octave.
/// Equal to it for every `f32` (below 2^23 in magnitude through the integer conversion; above,
/// every float is already an integer; NaN gives NaN).
#[inline]
fn floor(x: f32) -> f32 {
    if !(x.abs() < 8_388_608.0) {
        return x;
    }
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        // `x * 0.0` keeps the sign of -0.0.
        if t == 0.0 { x * 0.0 } else { t }
    }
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
/// `|perlin(p, seed)| ≤` [`PERLIN_BOUND`], `|∇perlin| ≤` [`PERLIN_LIPSCHITZ`], the Hessian's
/// norm `≤` [`PERLIN_HESSIAN`] and third directional derivatives `≤` [`PERLIN_THIRD`] for every
/// `p` and `seed` ([`perlin_jet`] gives the derivatives).
#[inline]
pub fn perlin(p: Vec3, seed: u32) -> f32 {
    let f = Vec3::new(floor(p.x), floor(p.y), floor(p.z));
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
/// the f32 rounding of the evaluation (at most [`PERLIN_ROUNDING`]). A simpler analytic bound is
/// 1.5, see [`PERLIN_LIPSCHITZ`]. Actual seeds rarely approach the worst case (random samples
/// peak near 0.9).
pub const PERLIN_BOUND: f32 = 1.05;

/// A bound on the gradient length `|∇perlin|`, hence a Lipschitz constant of [`perlin`]:
/// `|perlin(p, s) − perlin(q, s)| ≤ PERLIN_LIPSCHITZ · |p − q|` for all points and seeds.
///
/// **Proof** (numerical, test `perlin_derivative_bounds_are_proved_by_branch_and_bound`). In a
/// lattice cell, with `t ∈ [0, 1]³` the position in the cell, `n = Σ_c W_c(t) g_c · (t − c)`
/// over the 8 corners `c`, where `W_c = φ(t_x) φ(t_y) φ(t_z)` with `φ = fade` or `1 − fade`
/// per axis. For a unit direction `e`, `Dₑn = Σ_c g_c · u_c` with
/// `u_c = (DₑW_c)(t − c) + W_c e`. The hash can give each corner any of the 12 edge gradients,
/// so `|Dₑn| ≤ F(t, e) = Σ_c s₂(u_c)` (`s₂`: the sum of the two largest absolute components,
/// the largest `g · u` over edge gradients). A branch-and-bound over `t` and `e` (reduced by the
/// cube's symmetries) bounds `F` on boxes by interval arithmetic on products of one-variable
/// factors, and proves `F ≤ 3.9` everywhere. The maximum of `F` is 3.75, at the cell's centre
/// along an axis; sampled gradients of actual seeds peak near 2.9.
///
/// A simple analytic bound, used by [`PERLIN_BOUND`]'s proof: per axis,
/// `∂n/∂x = Σ_c ∂W_c/∂x (g_c · d_c) + Σ_c W_c g_c,x`. The second sum is at most 1 (a
/// convex combination of components in [−1, 1]). In the first, `|∂W_c/∂x| = fade'(t_x) W_y W_z`
/// with `fade' ≤ 15/8`, and `|g · d| ≤ |d_x| + |d_y| + |d_z|`; summed over corners this is
/// `fade'(t_x) (1 + 2 m(t_y) + 2 m(t_z))` with `m(t) = t (1 − fade t) + (1 − t) fade t`, and
/// `m(t) − ½ = (t − ½)(1 − 2 fade t) ≤ 0`. So `|∂n/∂x| ≤ 15/8 · 3 + 1 = 6.625` (for the worst
/// case of [`PERLIN_BOUND`] too), and `|∇n| ≤ √3 · 6.625 ≈ 11.5`. (The same `m ≤ ½` gives
/// `|n| ≤ 1.5` directly.)
pub const PERLIN_LIPSCHITZ: f32 = 3.9;

/// A bound on the second directional derivative, `|eᵀ ∇²perlin e| ≤ PERLIN_HESSIAN` for unit
/// `e` (the spectral norm of the Hessian), for all points and seeds; so the gradient is
/// Lipschitz with this constant.
///
/// **Proof** as for [`PERLIN_LIPSCHITZ`], with `u_c = (D²ₑW_c)(t − c) + 2 (DₑW_c) e` (Leibniz;
/// `g · (t − c)` is linear): the branch-and-bound proves `F ≤ 18`. The worst case over
/// gradient choices is about 14.47 (inside the cell, along a near-diagonal); sampled Hessians
/// of actual seeds peak near 11.
pub const PERLIN_HESSIAN: f32 = 18.0;

/// A bound on the third directional derivative `|D³ₑ perlin|` for unit `e`, for all points and
/// seeds, inside lattice cells (where the noise is a polynomial). Across cell faces the Hessian
/// is continuous, so it is Lipschitz with this constant everywhere:
/// `|eᵀ (∇²n(p) − ∇²n(q)) e| ≤ PERLIN_THIRD · |p − q|` for unit `e`.
///
/// **Proof** as for [`PERLIN_LIPSCHITZ`], with `u_c = (D³ₑW_c)(t − c) + 3 (D²ₑW_c) e`: the
/// branch-and-bound proves `F ≤ 156`. The worst case over gradient choices is about 150.67,
/// on a cell face along its normal (where the fade's third derivative is 60); sampled values of
/// actual seeds peak near 80.
pub const PERLIN_THIRD: f32 = 156.0;

/// A bound on how far the f32 evaluation of [`perlin`] at an f32 point `p` strays from the
/// exact noise at `p` (the function [`perlin_jet`] evaluates in f64).
///
/// With `u = 2^-24` the unit roundoff, each operation rounding by a factor `1 + θ`, `|θ| ≤ u`
/// (to first order in `u`): `p − ⌊p⌋` is exact; `x − 1` errs by at most `u/2`, so an
/// edge-gradient term `±a ± b` (`|a|, |b| ≤ 1`) by at most `2u`. In
/// `fade(t) = t·t·t·(t (6t − 15) + 10)` the inner factors err by at most `6u, 21u, 30u, 40u`
/// (inside out) and `t³` by `2u t³`, so `fade` by at most `2u + 40u t³ + u ≤ 43u`. A
/// `lerp(a, b, t) = a + t (b − a)` of values within `E` of exact ones of magnitude `M ≤ 2`
/// (the terms `g · d` lie in [−2, 2], and so do lerps of them), with `t` within `43u`, errs by
/// at most `E + 2M · 43u + 5Mu = E + 182u`. Three levels of lerps: `2u + 3 · 182u = 548u <
/// 3.3e-5`; 4e-5 leaves room for the second-order terms. (Sampled errors stay near 1e-6.)
pub const PERLIN_ROUNDING: f64 = 4e-5;

/// Value, gradient and Hessian of [`perlin`] at a point, in double precision.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NoiseJet {
    pub value: f64,
    pub gradient: DVec3,
    /// Symmetric, row-major.
    pub hessian: [[f64; 3]; 3],
}

/// The gradient vectors `g` of [`grad`], `grad(h, x, y, z) = g · (x, y, z)`, by `h >> 28`.
const GRADIENTS: [[f64; 3]; 16] = {
    let mut table = [[0.0; 3]; 16];
    let mut h = 0;
    while h < 16 {
        // u is x for h < 8, else y; v is y for h < 4, x for 12 and 14, else z.
        let u = if h < 8 { 0 } else { 1 };
        let v = if h < 4 {
            1
        } else if h == 12 || h == 14 {
            0
        } else {
            2
        };
        table[h][u] += if h & 1 == 0 { 1.0 } else { -1.0 };
        table[h][v] += if h & 2 == 0 { 1.0 } else { -1.0 };
        h += 1;
    }
    table
};

/// The quintic fade and its first two derivatives, in f64.
#[inline]
fn fade3(t: f64) -> [f64; 3] {
    let s = t - 1.0;
    [
        t * t * t * (t * (t * 6.0 - 15.0) + 10.0),
        30.0 * t * t * s * s,
        60.0 * t * s * (2.0 * t - 1.0),
    ]
}

/// A value with its gradient and Hessian, for [`perlin_jet`].
#[derive(Clone, Copy)]
struct Jet {
    v: f64,
    gx: f64,
    gy: f64,
    gz: f64,
    xx: f64,
    yy: f64,
    zz: f64,
    xy: f64,
    xz: f64,
    yz: f64,
}

/// The lattice corner's term `g · d`: a linear function (no curvature).
#[inline(always)]
fn corner(h: u32, dx: f64, dy: f64, dz: f64) -> Jet {
    let [gx, gy, gz] = GRADIENTS[(h >> 28) as usize];
    Jet {
        v: gx * dx + gy * dy + gz * dz,
        gx,
        gy,
        gz,
        xx: 0.0,
        yy: 0.0,
        zz: 0.0,
        xy: 0.0,
        xz: 0.0,
        yz: 0.0,
    }
}

/// `a + u (b − a)` where `u = [u, u', u'']` depends on coordinate `K` only: with `w = b − a`,
/// `∂ᵢ(u w) = u ∂ᵢw + [i = K] u' w` and
/// `∂ᵢ∂ⱼ(u w) = u ∂ᵢ∂ⱼw + [i = K] u' ∂ⱼw + [j = K] u' ∂ᵢw + [i = j = K] u'' w`.
#[inline(always)]
fn lerp_jet<const K: usize>(a: &Jet, b: &Jet, [u, du, ddu]: [f64; 3]) -> Jet {
    let w = Jet {
        v: b.v - a.v,
        gx: b.gx - a.gx,
        gy: b.gy - a.gy,
        gz: b.gz - a.gz,
        xx: b.xx - a.xx,
        yy: b.yy - a.yy,
        zz: b.zz - a.zz,
        xy: b.xy - a.xy,
        xz: b.xz - a.xz,
        yz: b.yz - a.yz,
    };
    let mut r = Jet {
        v: a.v + u * w.v,
        gx: a.gx + u * w.gx,
        gy: a.gy + u * w.gy,
        gz: a.gz + u * w.gz,
        xx: a.xx + u * w.xx,
        yy: a.yy + u * w.yy,
        zz: a.zz + u * w.zz,
        xy: a.xy + u * w.xy,
        xz: a.xz + u * w.xz,
        yz: a.yz + u * w.yz,
    };
    match K {
        0 => {
            r.gx += du * w.v;
            r.xx += 2.0 * du * w.gx + ddu * w.v;
            r.xy += du * w.gy;
            r.xz += du * w.gz;
        }
        1 => {
            r.gy += du * w.v;
            r.yy += 2.0 * du * w.gy + ddu * w.v;
            r.xy += du * w.gx;
            r.yz += du * w.gz;
        }
        _ => {
            r.gz += du * w.v;
            r.zz += 2.0 * du * w.gz + ddu * w.v;
            r.xz += du * w.gx;
            r.yz += du * w.gy;
        }
    }
    r
}

/// The exact value, gradient and Hessian of the function [`perlin`] evaluates (its f32 result
/// differs by rounding only), computed in f64 at `p`, whose coordinates must be below `2³¹` in
/// magnitude.
pub fn perlin_jet(p: DVec3, seed: u32) -> NoiseJet {
    // `floor`, without a library call: exact for these coordinates.
    let floor = |x: f64| {
        let t = x as i64 as f64;
        if t > x { t - 1.0 } else { t }
    };
    let (fx, fy, fz) = (floor(p.x), floor(p.y), floor(p.z));
    let (x, y, z) = (p.x - fx, p.y - fy, p.z - fz);
    let (ix, iy, iz) = (fx as i64 as i32, fy as i64 as i32, fz as i64 as i32);
    let (jx, jy, jz) = (ix.wrapping_add(1), iy.wrapping_add(1), iz.wrapping_add(1));
    let (u, v, w) = (fade3(x), fade3(y), fade3(z));
    let g = |cx: i32, cy: i32, cz: i32, dx: f64, dy: f64, dz: f64| {
        corner(hash(cx, cy, cz, seed), dx, dy, dz)
    };
    let (x1, y1, z1) = (x - 1.0, y - 1.0, z - 1.0);
    let n = lerp_jet::<2>(
        &lerp_jet::<1>(
            &lerp_jet::<0>(&g(ix, iy, iz, x, y, z), &g(jx, iy, iz, x1, y, z), u),
            &lerp_jet::<0>(&g(ix, jy, iz, x, y1, z), &g(jx, jy, iz, x1, y1, z), u),
            v,
        ),
        &lerp_jet::<1>(
            &lerp_jet::<0>(&g(ix, iy, jz, x, y, z1), &g(jx, iy, jz, x1, y, z1), u),
            &lerp_jet::<0>(&g(ix, jy, jz, x, y1, z1), &g(jx, jy, jz, x1, y1, z1), u),
            v,
        ),
        w,
    );
    NoiseJet {
        value: n.v,
        gradient: DVec3::new(n.gx, n.gy, n.gz),
        hessian: [[n.xx, n.xy, n.xz], [n.xy, n.yy, n.yz], [n.xz, n.yz, n.zz]],
    }
}

/// One octave's noise over a triangle, in noise units (see [`Fbm`]).
struct OctaveBounds {
    /// The tightest of the global, Lipschitz and first-order bounds.
    range: [f64; 2],
    /// The remainder of the second-order Taylor model, with its widening for `delta` and the
    /// rounding of the f32 evaluation.
    remainder: f64,
    /// Whether the second-order model promises to be tighter than `range`.
    second_order: bool,
}

/// Bounds of `perlin` over the points within `delta` (noise space) of the triangle `q + d[i]`
/// (`d[i]` in noise space), where `jet` is taken at `q` and `r = max |d[i]|`.
fn octave_bounds(jet: &NoiseJet, d: &[DVec3; 3], r: f64, delta: f64) -> OctaveBounds {
    let (l, h2, h3) = (
        PERLIN_LIPSCHITZ as f64,
        PERLIN_HESSIAN as f64,
        PERLIN_THIRD as f64,
    );
    let b = PERLIN_BOUND as f64;
    let reach = r + delta;
    let g = jet.gradient;
    let gl = g.length();
    let v = jet.value;
    // Lipschitz, sharpened: along a segment from q, |∇n| ≤ min(L, |g| + H s).
    let e = if gl >= l {
        l * reach
    } else {
        let knee = (l - gl) / h2;
        if reach <= knee {
            reach * (gl + 0.5 * h2 * reach)
        } else {
            knee * (gl + 0.5 * h2 * knee) + l * (reach - knee)
        }
    };
    // First order: n(q + x) ≤ v + g·x + ½ H |x|² for x = d + η, |η| ≤ delta, whose maximum
    // over the triangle is at a vertex (it is convex in d); likewise for the minimum.
    let (mut up, mut down) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut lin_lo, mut lin_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for d in d {
        let (lin, rem) = (g.dot(*d), 0.5 * h2 * (d.length() + delta).powi(2));
        up = up.max(lin + rem);
        down = down.min(lin - rem);
        lin_lo = lin_lo.min(lin);
        lin_hi = lin_hi.max(lin);
    }
    // Rounding of the f32 evaluation (the global bound has it).
    let lo = (v - e).max(v + down - gl * delta) - PERLIN_ROUNDING;
    let hi = (v + e).min(v + up + gl * delta) + PERLIN_ROUNDING;
    let (lo, hi) = (lo.max(-b), hi.min(b));
    // Second order: n(q + x) = v + g·x + ½ xᵀ H x ± T |x|³ / 6; the quadratic part over the
    // points within delta of the triangle strays from its range over the triangle by at most
    // (|g| + |H| r) delta + ½ |H| delta² (|H| the Frobenius norm).
    let frob = jet
        .hessian
        .iter()
        .flatten()
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt();
    let remainder = (gl + frob * r) * delta
        + 0.5 * frob * delta * delta
        + h3 * reach * reach * reach / 6.0
        + PERLIN_ROUNDING;
    // The quadratic part's range is about the linear part's (its own curvature is paid for in
    // the first-order remainder too).
    let second_order = (lin_hi - lin_lo) + 2.0 * remainder < hi - lo;
    OctaveBounds {
        range: [lo, hi],
        remainder,
        second_order,
    }
}

/// `H x` for a symmetric 3 x 3 matrix.
#[inline]
fn mat_vec(h: &[[f64; 3]; 3], x: DVec3) -> DVec3 {
    DVec3::new(
        h[0][0] * x.x + h[0][1] * x.y + h[0][2] * x.z,
        h[1][0] * x.x + h[1][1] * x.y + h[1][2] * x.z,
        h[2][0] * x.x + h[2][1] * x.y + h[2][2] * x.z,
    )
}

/// The centre of the smallest ball containing the triangle: the midpoint of the longest edge
/// if the triangle is right or obtuse there, else the circumcentre (the centroid if degenerate).
fn enclosing_centre(p: &[DVec3; 3]) -> DVec3 {
    for i in 0..3 {
        let (a, b, c) = (p[i], p[(i + 1) % 3], p[(i + 2) % 3]);
        // The angle at a is right or obtuse: the ball on the opposite edge bc.
        if (b - a).dot(c - a) <= 0.0 {
            return (b + c) * 0.5;
        }
    }
    let (a, b, c) = (p[0], p[1] - p[0], p[2] - p[0]);
    let n = b.cross(c);
    let n2 = n.length_squared();
    if !(n2 > 0.0) {
        return (p[0] + p[1] + p[2]) / 3.0;
    }
    a + (n.cross(b) * c.length_squared() + c.cross(n) * b.length_squared()) / (2.0 * n2)
}

/// The exact range of `q(x) = g · x + ½ xᵀ H x` over the triangle with vertices `d` (symmetric
/// `H`): the extremes lie at a vertex, at the critical point of an
/// edge, or at the critical point inside.
fn quadratic_range(g: DVec3, h: &[[f64; 3]; 3], d: &[DVec3; 3]) -> [f64; 2] {
    // On x = d0 + s e1 + u e2: q = q0 + a1 s + a2 u + ½ (m11 s² + 2 m12 s u + m22 u²).
    let (e1, e2) = (d[1] - d[0], d[2] - d[0]);
    let (hd0, he1, he2) = (mat_vec(h, d[0]), mat_vec(h, e1), mat_vec(h, e2));
    let base = g + hd0;
    let q0 = d[0].dot(g + hd0 * 0.5);
    let (a1, a2) = (base.dot(e1), base.dot(e2));
    let (m11, m12, m22) = (e1.dot(he1), e1.dot(he2), e2.dot(he2));
    let q = |s: f64, u: f64| {
        q0 + a1 * s + a2 * u + 0.5 * (m11 * s * s + 2.0 * m12 * s * u + m22 * u * u)
    };
    let (q1, q2) = (q0 + a1 + 0.5 * m11, q0 + a2 + 0.5 * m22);
    let mut lo = q0.min(q1).min(q2);
    let mut hi = q0.max(q1).max(q2);
    let mut take = |v: f64| {
        lo = lo.min(v);
        hi = hi.max(v);
    };
    // The edges' critical points: along u = 0, along s = 0, and from (1, 0) to (0, 1).
    let critical = |slope: f64, curv: f64| -slope / curv;
    let s = critical(a1, m11);
    if s > 0.0 && s < 1.0 {
        take(q(s, 0.0));
    }
    let u = critical(a2, m22);
    if u > 0.0 && u < 1.0 {
        take(q(0.0, u));
    }
    let w = critical(a2 + m12 - a1 - m11, m11 - 2.0 * m12 + m22);
    if w > 0.0 && w < 1.0 {
        take(q(1.0 - w, w));
    }
    // Inside: ∇q = 0.
    let det = m11 * m22 - m12 * m12;
    if det != 0.0 {
        let s = (m12 * a2 - m22 * a1) / det;
        let u = (m12 * a1 - m11 * a2) / det;
        if s > 0.0 && u > 0.0 && s + u < 1.0 {
            take(q(s, u));
        }
    }
    [lo, hi]
}

/// Fractal Brownian motion: a sum of `octaves` [`perlin`] octaves at the base position,
/// `h = Σᵢ amplitude · gainⁱ · perlin(frequency · lacunarityⁱ · position + oᵢ, sᵢ)`, where the
/// octave seed `sᵢ` and sub-cell offset `oᵢ ∈ [0, 1)³` are hashed from `seed` and `i` (the
/// offsets keep the octaves' zeros at lattice points from lining up). Deterministic for a seed
/// and continuous across shared edges.
///
/// **Bounds** over a triangle (or sub-triangle, see [`Displacement::bounds`]) combine, per
/// octave `i` with amplitude `aᵢ` and frequency `fᵢ`, in noise space (lattice cells), around
/// `c` the centre of the triangle's smallest enclosing ball (radius `r`), with `R = fᵢ r + δ`
/// where `δ` covers the f32 rounding of a sample's input `p fᵢ + oᵢ`:
/// - global: `|n| ≤` [`PERLIN_BOUND`];
/// - Lipschitz, sharpened by the gradient `g` at `c`: along a segment from `c`,
///   `|∇n| ≤ min(L, |g| + H s)` ([`PERLIN_LIPSCHITZ`], [`PERLIN_HESSIAN`]);
/// - first order: `n(c + x) ≤ n(c) + g·x + ½ H |x|²`, whose maximum over the triangle is at a
///   vertex (it is convex), and likewise for the minimum;
/// - second order: `n(c + x) = n(c) + g·x + ½ xᵀ∇²n(c) x ± T |x|³ / 6` ([`PERLIN_THIRD`]: the
///   Hessian is `T`-Lipschitz), with the quadratic part's exact range over the triangle
///   (vertices, edges' and interior critical points).
///
/// The value, gradient and Hessian at `c` are exact ([`perlin_jet`], f64); every bound adds
/// [`PERLIN_ROUNDING`] for the f32 evaluation, and the sum a final slack for the f32 products
/// and running sum. Two sums are intersected: the octaves' tightest intervals added up; and one
/// second-order model of all the octaves where it is the tightest, summed as one quadratic
/// before taking its range (so that the octaves' extremes need not coincide), plus the other
/// octaves' intervals. Octaves reaching more than a tenth of a cell over the triangle (at most
/// two of them) are modelled on its four half-size sub-triangles instead, where the cubic
/// remainder is 8 times smaller, the other octaves' model shifted onto each. Octaves that reach
/// too far for any of this to beat the global bound cost nothing. A call costs up to about ten
/// noise jets (each like 2 to 3 f32 noise evaluations).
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

/// Noise-space coordinates beyond which the bounds fall back to the global bound (the lattice
/// index must fit an `i32`, and f32 inputs are then whole numbers anyway).
const NOISE_COORD_LIMIT: f64 = (1u32 << 24) as f64;

/// Octaves whose reach over the triangle exceeds this (in lattice cells) may be modelled on its
/// four half-size sub-triangles instead, where the cubic remainder is 8 times smaller.
const SPLIT_REACH: f64 = 0.1;

/// At most this many octaves are modelled on the sub-triangles (each costs 4 noise jets): those
/// whose unsplit bound would be widest.
const MAX_SPLIT_OCTAVES: usize = 2;

/// A triangle as the Taylor models see it: vertices relative to the centre of its smallest
/// enclosing ball, and that ball's radius.
#[derive(Clone, Copy)]
struct Region {
    centre: DVec3,
    d: [DVec3; 3],
    r: f64,
}

impl Region {
    fn new(p: [DVec3; 3]) -> Region {
        let centre = enclosing_centre(&p);
        let d = p.map(|p| p - centre);
        let r = d.iter().map(|d| d.length()).fold(0.0, f64::max);
        Region { centre, d, r }
    }

    /// The four half-size sub-triangles of the midpoint subdivision of the triangle `p` with
    /// this region. Each is the triangle scaled by ½, about a vertex for the three at the
    /// corners, by `x ↦ (3 g − x) / 2` (`g` the centroid) for the middle one, so their balls
    /// are the triangle's, scaled the same way.
    fn split(&self, p: &[DVec3; 3]) -> [Region; 4] {
        let half = self.d.map(|d| d * 0.5);
        let corner = |k: usize| Region {
            centre: (p[k] + self.centre) * 0.5,
            d: half,
            r: 0.5 * self.r,
        };
        let g3 = p[0] + p[1] + p[2];
        [
            corner(0),
            corner(1),
            corner(2),
            Region {
                centre: (g3 - self.centre) * 0.5,
                d: half.map(|d| -d),
                r: 0.5 * self.r,
            },
        ]
    }
}

/// A sum of octaves' second-order Taylor models, `value + grad·y + ½ yᵀ hess y ± rem` at
/// `y = x − centre` (position space).
#[derive(Clone, Copy, Default)]
struct Model {
    value: f64,
    grad: DVec3,
    hess: [[f64; 3]; 3],
    rem: f64,
}

impl Model {
    /// Adds octave `a · n(f x + o)` whose jet is taken at the model's centre.
    fn add(&mut self, a: f64, f: f64, jet: &NoiseJet, remainder: f64) {
        self.value += a * jet.value;
        self.grad += jet.gradient * (a * f);
        for (row, jet_row) in self.hess.iter_mut().zip(&jet.hessian) {
            for (h, j) in row.iter_mut().zip(jet_row) {
                *h += a * f * f * j;
            }
        }
        self.rem += a.abs() * remainder;
    }

    /// The same model about a centre `shift` further along.
    fn shifted(&self, shift: DVec3) -> Model {
        let hs = mat_vec(&self.hess, shift);
        Model {
            value: self.value + shift.dot(self.grad + hs * 0.5),
            grad: self.grad + hs,
            ..*self
        }
    }

    fn plus(&self, o: &Model) -> Model {
        let mut hess = self.hess;
        for (row, o_row) in hess.iter_mut().zip(&o.hess) {
            for (h, x) in row.iter_mut().zip(o_row) {
                *h += x;
            }
        }
        Model {
            value: self.value + o.value,
            grad: self.grad + o.grad,
            hess,
            rem: self.rem + o.rem,
        }
    }

    /// Bounds over a triangle with vertices `d` relative to the model's centre.
    fn range(&self, d: &[DVec3; 3]) -> [f64; 2] {
        let [lo, hi] = quadratic_range(self.grad, &self.hess, d);
        [self.value + lo - self.rem, self.value + hi + self.rem]
    }
}

/// `[a·lo, a·hi]` ordered.
#[inline]
fn scale_range(a: f64, [lo, hi]: [f64; 2]) -> [f64; 2] {
    if a >= 0.0 {
        [a * lo, a * hi]
    } else {
        [a * hi, a * lo]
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
        let p = t.positions.map(|p| p.as_dvec3());
        let whole = Region::new(p);
        let mut subs: Option<[Region; 4]> = None;
        // Largest coordinate magnitude: scales the rounding of positions and scaled positions.
        let m = t
            .positions
            .iter()
            .map(|p| p.abs().max_element())
            .fold(0.0, f32::max) as f64;
        let b = PERLIN_BOUND as f64;
        // Whether an octave reaching this far (noise space) is worth a jet: its Lipschitz or
        // cubic remainder bound stays clearly below the global one.
        let worth = |reach: f64| {
            PERLIN_LIPSCHITZ as f64 * reach < b
                || PERLIN_THIRD as f64 * reach * reach * reach / 6.0 < 0.75 * b
        };
        // Octave i's amplitude and frequency (the f32 running products `height` uses), how far
        // its samples' f32 inputs may stray from the exact image of the triangle in noise space
        // (the rounding of positions, blends and `p f + o`), and its reach over the triangle
        // and over a half-size sub-triangle.
        let octaves = || {
            let (mut a, mut f) = (self.amplitude, self.frequency);
            (0..self.octaves).map(move |i| {
                let (aa, ff) = (a as f64, f as f64);
                a *= self.gain;
                f *= self.lacunarity;
                let delta = 32.0 * EPS as f64 * (ff.abs() * m + 1.0);
                let reach = ff.abs() * whole.r + delta;
                let half = 0.5 * ff.abs() * whole.r + delta;
                (i, aa, ff, delta, reach, half)
            })
        };
        // The octaves to split: reaching far, but their halves within reach, and the widest
        // cubic remainders (capped at the global bound) among those.
        let mut chosen = [(0.0f64, u32::MAX); MAX_SPLIT_OCTAVES];
        for (i, aa, _, _, reach, half) in octaves() {
            if reach > SPLIT_REACH && worth(half) {
                let score = aa.abs() * (PERLIN_THIRD as f64 * reach.powi(3) / 6.0).min(b);
                if let Some(k) = chosen.iter().position(|c| score > c.0) {
                    chosen[k..].rotate_right(1);
                    chosen[k] = (score, i);
                }
            }
        }
        // Two bounds, intersected at the end. `sum`: each octave's interval, summed.
        // `combined`: one Taylor model of the octaves where it pays over the whole triangle
        // (`coarse`), plus one per sub-triangle of the split octaves (`fine`), plus the
        // remaining octaves' intervals (`rest`).
        let mut sum = [0.0f64; 2];
        let mut rest = [0.0f64; 2];
        let mut coarse = Model::default();
        let mut fine = [Model::default(); 4];
        let (mut split, mut total) = (0, 0.0);
        let add = |acc: &mut [f64; 2], [lo, hi]: [f64; 2]| {
            acc[0] += lo;
            acc[1] += hi;
        };
        for (i, aa, ff, delta, reach, half) in octaves() {
            let global = aa.abs() * b;
            total += global;
            let (seed, off) = self.octave(i);
            let off = off.as_dvec3();
            // The lattice index of every sample must fit (see NOISE_COORD_LIMIT).
            let coords_ok =
                (whole.centre * ff + off).abs().max_element() + reach < NOISE_COORD_LIMIT;
            if coords_ok && chosen.iter().any(|c| c.1 == i) {
                // Split: modelled on the sub-triangles.
                debug_assert!(worth(half));
                let subs = subs.get_or_insert_with(|| whole.split(&p));
                let mut range = [f64::INFINITY, f64::NEG_INFINITY];
                let mut parts = [(NoiseJet::default(), 0.0); 4];
                let mut modelled = true;
                for (s, part) in subs.iter().zip(&mut parts) {
                    let jet = perlin_jet(s.centre * ff + off, seed);
                    let o = octave_bounds(&jet, &s.d.map(|d| d * ff), ff.abs() * s.r, delta);
                    let [lo, hi] = scale_range(aa, o.range);
                    range = [range[0].min(lo), range[1].max(hi)];
                    modelled &= o.second_order;
                    *part = (jet, o.remainder);
                }
                add(&mut sum, range);
                if modelled {
                    split += 1;
                    for (f, (jet, remainder)) in fine.iter_mut().zip(&parts) {
                        f.add(aa, ff, jet, *remainder);
                    }
                } else {
                    add(&mut rest, range);
                }
            } else if coords_ok && worth(reach) {
                // Modelled over the whole triangle.
                let jet = perlin_jet(whole.centre * ff + off, seed);
                let o = octave_bounds(&jet, &whole.d.map(|d| d * ff), ff.abs() * whole.r, delta);
                let range = scale_range(aa, o.range);
                add(&mut sum, range);
                if o.second_order {
                    coarse.add(aa, ff, &jet, o.remainder);
                } else {
                    add(&mut rest, range);
                }
            } else {
                add(&mut sum, [-global, global]);
                add(&mut rest, [-global, global]);
            }
        }
        let combined = match &subs {
            Some(subs) if split > 0 => {
                let mut r = [f64::INFINITY, f64::NEG_INFINITY];
                for (s, fm) in subs.iter().zip(&fine) {
                    // Both models about the whole triangle's centre, over the sub-triangle.
                    let shift = s.centre - whole.centre;
                    let model = coarse.plus(&fm.shifted(-shift));
                    let [lo, hi] = model.range(&s.d.map(|d| d + shift));
                    r = [r[0].min(lo), r[1].max(hi)];
                }
                r
            }
            _ => coarse.range(&whole.d),
        };
        let lo = sum[0].max(rest[0] + combined[0]);
        let hi = sum[1].min(rest[1] + combined[1]);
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
/// bounding box, scaled like the heights; they are exact in the sense that the sampled heights
/// use the same monotone f32 operations. The min/max over that texel rectangle comes from a
/// min-max pyramid built with the map (about a third as many entries as texels, each a min and a
/// max: two thirds of the texels' memory), in a few dozen lookups typically and at most about
/// the rectangle's perimeter, never a scan of its area (see [`HeightMap::texel_range`]).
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
    /// The min-max pyramid over `texels`, levels 1, 2, … (level 0 is `texels`).
    pyramid: Vec<PyramidLevel>,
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
        let pyramid = build_pyramid(width as usize, height as usize, &texels);
        Ok(HeightMap {
            width,
            height,
            texels,
            amplitude,
            offset,
            scale: amplitude / 65535.0,
            pyramid,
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
        let [min, max] = self.texel_range(i0, i1, j0, j1);
        let (a, b) = (self.scaled(min as f32), self.scaled(max as f32));
        [a.min(b), a.max(b)]
    }

    /// The smallest and largest 16-bit texel value over columns `i0..=i1` and rows `j0..=j1`
    /// (rows counted from the bottom), exactly, from the min-max pyramid.
    ///
    /// The query starts at the coarsest level where the rectangle meets at most 2 x 2 blocks
    /// and descends level by level: a block inside the rectangle contributes its min and max, a
    /// block straddling its border is opened (its children at the next level examined) only if
    /// its own min-max range reaches beyond what has been found so far. So a query costs a
    /// handful of lookups when the extremes lie well inside, and at worst the blocks along the
    /// rectangle's border, O(width + height) lookups, never a scan of its area.
    ///
    /// Panics if the rectangle is empty or leaves the image.
    pub fn texel_range(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> [u16; 2] {
        self.texel_range_counted(i0, i1, j0, j1).0
    }

    /// [`texel_range`](Self::texel_range) and the number of pyramid entries it looked at.
    fn texel_range_counted(&self, i0: usize, i1: usize, j0: usize, j1: usize) -> ([u16; 2], usize) {
        let (w, h) = (self.width as usize, self.height as usize);
        assert!(
            i0 <= i1 && i1 < w && j0 <= j1 && j1 < h,
            "texel rectangle [{i0}, {i1}] x [{j0}, {j1}] outside {w} x {h}"
        );
        // The coarsest level at which the rectangle spans at most two blocks a side.
        let mut k = 0;
        while k < self.pyramid.len() && ((i1 >> k) - (i0 >> k) > 1 || (j1 >> k) - (j0 >> k) > 1) {
            k += 1;
        }
        let entry = |k: usize, x: usize, y: usize| -> [u16; 2] {
            if k == 0 {
                let v = self.texels[y * w + x];
                [v, v]
            } else {
                let level = &self.pyramid[k - 1];
                level.minmax[y * level.width + x]
            }
        };
        let mut range = [u16::MAX, 0u16];
        let mut lookups = 0;
        // Blocks at level k meeting the rectangle but not inside it.
        let mut frontier: Vec<(usize, usize)> = Vec::new();
        let mut next: Vec<(usize, usize)> = Vec::new();
        let inside = |k: usize, x: usize, y: usize| {
            x << k >= i0
                && ((x + 1) << k).min(w) - 1 <= i1
                && y << k >= j0
                && ((y + 1) << k).min(h) - 1 <= j1
        };
        let take = |[lo, hi]: &mut [u16; 2], [a, b]: [u16; 2]| {
            *lo = (*lo).min(a);
            *hi = (*hi).max(b);
        };
        for y in j0 >> k..=j1 >> k {
            for x in i0 >> k..=i1 >> k {
                if inside(k, x, y) {
                    take(&mut range, entry(k, x, y));
                    lookups += 1;
                } else {
                    frontier.push((x, y));
                }
            }
        }
        while !frontier.is_empty() {
            // k > 0 here: every texel meeting the rectangle is inside it.
            next.clear();
            let (cw, ch) = match k {
                1 => (w, h),
                _ => (self.pyramid[k - 2].width, self.pyramid[k - 2].height),
            };
            for &(x, y) in &frontier {
                let [a, b] = entry(k, x, y);
                lookups += 1;
                if a >= range[0] && b <= range[1] {
                    continue; // nothing in it can widen the range
                }
                let (ci0, ci1) = (
                    (2 * x).max(i0 >> (k - 1)),
                    (2 * x + 1).min(cw - 1).min(i1 >> (k - 1)),
                );
                let (cj0, cj1) = (
                    (2 * y).max(j0 >> (k - 1)),
                    (2 * y + 1).min(ch - 1).min(j1 >> (k - 1)),
                );
                for cy in cj0..=cj1 {
                    for cx in ci0..=ci1 {
                        if inside(k - 1, cx, cy) {
                            take(&mut range, entry(k - 1, cx, cy));
                            lookups += 1;
                        } else {
                            next.push((cx, cy));
                        }
                    }
                }
            }
            std::mem::swap(&mut frontier, &mut next);
            k -= 1;
        }
        (range, lookups)
    }
}

/// One level `k ≥ 1` of a height map's min-max pyramid: the min and max texel of each
/// `2^k x 2^k` block (clipped at the image's right and top edges).
#[derive(Debug, Clone, PartialEq)]
struct PyramidLevel {
    width: usize,
    height: usize,
    minmax: Vec<[u16; 2]>,
}

/// The levels `1, 2, …` of the min-max pyramid over `texels` (`width x height`, row-major), up
/// to a single block: about a third as many entries as texels, each two `u16`.
fn build_pyramid(width: usize, height: usize, texels: &[u16]) -> Vec<PyramidLevel> {
    let mut levels: Vec<PyramidLevel> = Vec::new();
    let (mut w, mut h) = (width, height);
    while w > 1 || h > 1 {
        let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
        let prev = levels.last();
        let at = |x: usize, y: usize| match prev {
            None => [texels[y * w + x]; 2],
            Some(l) => l.minmax[y * w + x],
        };
        let mut minmax = Vec::with_capacity(nw * nh);
        for y in 0..nh {
            for x in 0..nw {
                let mut m = [u16::MAX, 0];
                for cy in 2 * y..(2 * y + 2).min(h) {
                    for cx in 2 * x..(2 * x + 2).min(w) {
                        let [a, b] = at(cx, cy);
                        m = [m[0].min(a), m[1].max(b)];
                    }
                }
                minmax.push(m);
            }
        }
        levels.push(PyramidLevel {
            width: nw,
            height: nh,
            minmax,
        });
        (w, h) = (nw, nh);
    }
    levels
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

#[cfg(test)]
mod tests {
    #[test]
    fn inline_floor_is_the_standard_floor() {
        let mut x = 0x2545_f491_u32;
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            8_388_607.5,
            -8_388_607.5,
            8_388_608.0,
            1e30,
            -1e30,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-40,
            -1e-40,
        ];
        let random = (0..200_000).map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            f32::from_bits(x)
        });
        for v in special.into_iter().chain(random) {
            if v.is_nan() {
                assert!(super::floor(v).is_nan());
            } else {
                assert_eq!(super::floor(v).to_bits(), v.floor().to_bits(), "{v:e}");
            }
        }
    }

    use super::*;

    /// Pyramid lookups per query on a 1024 x 1024 map, random rectangles: few on noise (the
    /// extremes found inside prune the border) and on a ramp (extremes at the corners), about
    /// the border's length at worst on a ridge (every row's maximum on the border).
    #[test]
    fn height_map_queries_look_at_few_pyramid_entries() {
        let n = 1024usize;
        let mut state = 0x9e37_79b9_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let noise: Vec<u16> = (0..n * n).map(|_| next() as u16).collect();
        let ramp: Vec<u16> = (0..n * n)
            .map(|k| ((k % n) * 40 + (k / n) * 20) as u16)
            .collect();
        // A ramp along x with noise across: every row's maximum is on the right border.
        let ridge: Vec<u16> = (0..n * n)
            .map(|k| ((k % n) * 60 + (next() % 50) as usize) as u16)
            .collect();
        for (name, texels) in [("noise", noise), ("ramp", ramp), ("ridge", ridge)] {
            let m = HeightMap::from_luma16(n as u32, n as u32, texels, 1.0, 0.0).unwrap();
            let (mut total, mut worst, mut worst_side) = (0, 0, 0);
            let queries = 2000;
            for _ in 0..queries {
                let side = 1 + (next() % 512) as usize;
                let (i0, j0) = (
                    (next() as usize) % (n - side + 1),
                    (next() as usize) % (n - side + 1),
                );
                let (_, lookups) = m.texel_range_counted(i0, i0 + side - 1, j0, j0 + side - 1);
                total += lookups;
                if lookups > worst {
                    (worst, worst_side) = (lookups, side);
                }
                assert!(
                    lookups <= 16 * side + 64,
                    "{name}: {lookups} lookups for side {side}"
                );
            }
            println!(
                "{name}: {:.1} lookups per query on average, at most {worst} (side {worst_side})",
                total as f64 / queries as f64
            );
        }
    }
}
