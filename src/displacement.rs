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

/// A bound on the gradient length `|∇perlin|`, hence a Lipschitz constant of [`perlin`]:
/// `|perlin(p, s) − perlin(q, s)| ≤ PERLIN_LIPSCHITZ · |p − q|` for all points and seeds.
///
/// TODO proof
pub const PERLIN_LIPSCHITZ: f32 = 3.9;

/// A bound on the second directional derivative, `|eᵀ ∇²perlin e| ≤ PERLIN_HESSIAN` for unit
/// `e` (the spectral norm of the Hessian), for all points and seeds.
///
/// TODO proof
pub const PERLIN_HESSIAN: f32 = 18.0;

/// A bound on the third directional derivative `|D³ₑ perlin|` for unit `e`, for all points and
/// seeds, inside lattice cells (where the noise is a polynomial); across cell faces the Hessian
/// is continuous, so it is Lipschitz with this constant everywhere.
///
/// TODO proof
pub const PERLIN_THIRD: f32 = 156.0;

/// A bound on how far the f32 evaluation of [`perlin`] at an f32 point strays from the exact
/// noise there. TODO analysis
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
/// TODO bounds doc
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

/// Octaves whose reach over the triangle exceeds this (in lattice cells) are modelled on its
/// four half-size sub-triangles instead, where the cubic remainder is 8 times smaller.
const SPLIT_REACH: f64 = 0.1;

/// At most this many octaves are modelled on the sub-triangles (each costs 4 noise jets).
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
        // Two bounds, intersected at the end. `sum`: each octave's interval, summed.
        // `combined`: one Taylor model of the octaves where it pays over the whole triangle
        // (`coarse`), plus one per sub-triangle of the split octaves (`fine`), plus the
        // remaining octaves' intervals (`rest`).
        let mut sum = [0.0f64; 2];
        let mut rest = [0.0f64; 2];
        let mut coarse = Model::default();
        let mut fine = [Model::default(); 4];
        let (mut split, mut total) = (0, 0.0);
        let (mut a, mut f) = (self.amplitude, self.frequency);
        for i in 0..self.octaves {
            let (aa, ff) = (a as f64, f as f64);
            a *= self.gain;
            f *= self.lacunarity;
            let global = aa.abs() * b;
            total += global;
            // How far, in noise space, the f32 input of a sample may lie from the exact image
            // of the triangle: the rounding of positions, blends and `p f + o`.
            let delta = 32.0 * EPS as f64 * (ff.abs() * m + 1.0);
            let reach = ff.abs() * whole.r + delta;
            let (seed, off) = self.octave(i);
            let off = off.as_dvec3();
            // The lattice index of every sample must fit (see NOISE_COORD_LIMIT).
            let coords_ok =
                (whole.centre * ff + off).abs().max_element() + reach < NOISE_COORD_LIMIT;
            let add = |acc: &mut [f64; 2], [lo, hi]: [f64; 2]| {
                acc[0] += lo;
                acc[1] += hi;
            };
            // Split: modelled on the sub-triangles, if they are close enough to need no more.
            let half = 0.5 * ff.abs() * whole.r + delta;
            if reach > SPLIT_REACH && split < MAX_SPLIT_OCTAVES && coords_ok && worth(half) {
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
                continue;
            }
            if !(coords_ok && worth(reach)) {
                add(&mut sum, [-global, global]);
                add(&mut rest, [-global, global]);
                continue;
            }
            let jet = perlin_jet(whole.centre * ff + off, seed);
            let o = octave_bounds(&jet, &whole.d.map(|d| d * ff), ff.abs() * whole.r, delta);
            let range = scale_range(aa, o.range);
            add(&mut sum, range);
            if o.second_order {
                coarse.add(aa, ff, &jet, o.remainder);
            } else {
                add(&mut rest, range);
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
