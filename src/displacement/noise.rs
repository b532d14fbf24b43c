//! Gradient noise (3-D Perlin with a hash instead of tables) and its value, gradient and Hessian
//! in double precision, from which [`super::Fbm`] proves its bounds.

use glam::{DVec3, Vec3};

/// finaliser). Pure, so noise needs no tables or global state.
#[inline(always)]
pub(super) fn hash(x: i32, y: i32, z: i32, seed: u32) -> u32 {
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
#[inline(always)]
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
#[inline(always)]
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
#[inline(always)]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline(always)]
pub(super) fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + t * (b - a)
}

/// One octave of 3-D gradient noise (Perlin's improved noise, 2002: 12 edge gradients, quintic
/// fade) with lattice gradients chosen by hashing the lattice point with `seed`.
///
/// It is zero at lattice points, continuous with continuous first and second derivatives, and
/// `|perlin(p, seed)| ≤` [`PERLIN_BOUND`], `|∇perlin| ≤` [`PERLIN_LIPSCHITZ`], the Hessian's
/// norm `≤` [`PERLIN_HESSIAN`] and third directional derivatives `≤` [`PERLIN_THIRD`] for every
/// `p` and `seed` ([`perlin_jet`] gives the derivatives).
#[inline(always)]
pub fn perlin(p: Vec3, seed: u32) -> f32 {
    perlin_in::<false>(p, seed)
}

/// [`perlin`], bit for bit, for points whose coordinates are below [`SMALL_COORDINATE`] in
/// magnitude, without conversions between floats and integers that do not vectorize.
#[inline(always)]
pub(super) fn perlin_small(p: Vec3, seed: u32) -> f32 {
    perlin_in::<true>(p, seed)
}

/// Coordinates below this in magnitude may take [`perlin_small`].
pub(super) const SMALL_COORDINATE: f32 = 4_194_304.0;

/// `x.floor()` and its value as an `i32` (saturating, as `as` converts). `SMALL`: for
/// `|x| <` [`SMALL_COORDINATE`] only, in float and bit operations: `x + m − m` with
/// `m = ±2²³` rounds `x` to an integer exactly, and an integer `f` with `|f| ≤ 2²²` is the
/// mantissa of `f + 1.5 · 2²³`.
#[inline(always)]
fn lattice<const SMALL: bool>(x: f32) -> (f32, i32) {
    if SMALL {
        let m = 8_388_608.0f32.copysign(x);
        let r = (x + m) - m;
        let f = if r > x { r - 1.0 } else { r };
        // `x * 0.0` keeps the sign of -0.0.
        let f = if f == 0.0 { x * 0.0 } else { f };
        let i = ((f + 12_582_912.0).to_bits() as i32).wrapping_sub(0x4b40_0000);
        (f, i)
    } else {
        let f = floor(x);
        (f, f as i32)
    }
}

#[inline(always)]
fn perlin_in<const SMALL: bool>(p: Vec3, seed: u32) -> f32 {
    let ((fx, ix), (fy, iy), (fz, iz)) = (
        lattice::<SMALL>(p.x),
        lattice::<SMALL>(p.y),
        lattice::<SMALL>(p.z),
    );
    let f = Vec3::new(fx, fy, fz);
    let (x, y, z) = (p.x - f.x, p.y - f.y, p.z - f.z);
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

/// A bound on `|perlin(p, seed)|` over all points and seeds (proof: docs/noise-bounds.md;
/// checked by test `perlin_bound_is_proved_by_branch_and_bound`).
pub const PERLIN_BOUND: f32 = 1.05;

/// A bound on the gradient length `|∇perlin|`, hence a Lipschitz constant of [`perlin`]:
/// `|perlin(p, s) − perlin(q, s)| ≤ PERLIN_LIPSCHITZ · |p − q|` for all points and seeds (proof:
/// docs/noise-bounds.md; test `perlin_derivative_bounds_are_proved_by_branch_and_bound`).
pub const PERLIN_LIPSCHITZ: f32 = 3.9;

/// A bound on the second directional derivative, `|eᵀ ∇²perlin e| ≤ PERLIN_HESSIAN` for unit
/// `e`, for all points and seeds: the gradient is Lipschitz with this constant (proof:
/// docs/noise-bounds.md).
pub const PERLIN_HESSIAN: f32 = 18.0;

/// A bound on the third directional derivative `|D³ₑ perlin|` for unit `e` inside lattice cells;
/// the Hessian is Lipschitz with this constant everywhere (proof: docs/noise-bounds.md).
pub const PERLIN_THIRD: f32 = 156.0;

/// A bound on how far the f32 evaluation of [`perlin`] at an f32 point strays from the exact
/// noise there, as [`perlin_jet`] evaluates it in f64 (derivation: docs/noise-bounds.md).
pub const PERLIN_ROUNDING: f64 = 4e-5;

/// Value, gradient and Hessian of [`perlin`] at a point, in double precision.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NoiseJet {
    /// The noise's value.
    pub value: f64,
    /// Its gradient.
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

#[cfg(test)]
mod tests {
    #[test]
    fn small_lattice_cells_are_the_general_ones() {
        let mut x = 0x9e37_79b9_u32;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let limit = super::SMALL_COORDINATE;
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            0.49999997,
            -0.49999997,
            1.0,
            -1.0,
            limit.next_down(),
            -limit.next_down(),
            limit - 0.5,
            -limit + 0.5,
            1e-40,
            -1e-40,
        ];
        let random = (0..400_000).map(|i| {
            let r = next();
            match i % 3 {
                // Any float below the limit, by bits.
                0 => f32::from_bits(r & 0x4a7f_ffff | r & 0x8000_0000),
                // Near integers and halves.
                1 => ((r >> 8) as f32 / 64.0 - 32768.0).next_up(),
                _ => (r as f32 / u32::MAX as f32 - 0.5) * 2.0 * limit,
            }
        });
        for v in special.into_iter().chain(random) {
            if !(v.abs() < limit) {
                continue;
            }
            let (f, i) = super::lattice::<true>(v);
            let (g, j) = super::lattice::<false>(v);
            assert_eq!((f.to_bits(), i), (g.to_bits(), j), "{v:e}");
            assert_eq!(f.to_bits(), v.floor().to_bits(), "{v:e}");
        }
    }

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
}
