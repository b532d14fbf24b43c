//! Fractal Brownian motion over [`super::noise`], with bounds proved from Taylor models of each
//! octave over the triangle.

use glam::{DVec3, Vec3};

use super::noise::*;
use super::{BasePoint, BaseTriangle, Displacement, EPS, PointLanes, round_down, round_up};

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

/// The largest coordinate magnitude of the triangle's corners: it scales the rounding of
/// positions and scaled positions.
fn largest_coordinate(t: &BaseTriangle) -> f64 {
    t.positions
        .iter()
        .map(|p| p.abs().max_element())
        .fold(0.0, f32::max) as f64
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
/// Bounds over a triangle combine global, Lipschitz, first- and second-order Taylor bounds of
/// each octave, proved from the noise's derivative bounds (docs/noise-bounds.md); a call costs
/// up to about ten noise jets (each like 2 to 3 f32 noise evaluations).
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
    /// The built-in terrain's noise: 5 octaves from 2 cells a unit, 0.08 high.
    pub const TERRAIN: Fbm = Fbm {
        amplitude: 0.08,
        frequency: 2.0,
        octaves: 5,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 7,
    };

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

/// Points evaluated together by [`Fbm::heights`].
const LANES: usize = 8;

impl Fbm {
    /// [`Displacement::height`] at `LANES` positions (by coordinate), lane by lane the same
    /// operations in the same order, so bit-identical to it; written as loops over lanes so
    /// that the compiler evaluates them side by side in vector registers.
    #[inline(always)]
    fn lanes(&self, p: &[[f32; LANES]; 3]) -> [f32; LANES] {
        let (mut a, mut f) = (self.amplitude, self.frequency);
        let mut sum = [0.0f32; LANES];
        for i in 0..self.octaves {
            let (seed, off) = self.octave(i);
            let q: [[f32; LANES]; 3] = std::array::from_fn(|k| {
                let o = off[k];
                std::array::from_fn(|l| p[k][l] * f + o)
            });
            // The same noise, without float-integer conversions where every coordinate allows.
            let mut small = true;
            for c in &q {
                for x in c {
                    small &= x.abs() < SMALL_COORDINATE;
                }
            }
            if small {
                for l in 0..LANES {
                    sum[l] += a * perlin_small(Vec3::new(q[0][l], q[1][l], q[2][l]), seed);
                }
            } else {
                for l in 0..LANES {
                    sum[l] += a * perlin(Vec3::new(q[0][l], q[1][l], q[2][l]), seed);
                }
            }
            a *= self.gain;
            f *= self.lacunarity;
        }
        sum
    }

    /// [`Fbm::lanes`] compiled for AVX2 (8 lanes in one register).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn lanes_avx2(&self, p: &[[f32; LANES]; 3]) -> [f32; LANES] {
        self.lanes(p)
    }

    /// [`Fbm::lanes`] with the widest vectors the processor has, chosen at run time.
    #[inline]
    fn lanes_best(&self, p: &[[f32; LANES]; 3]) -> [f32; LANES] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2, the only feature `lanes_avx2` enables.
            return unsafe { self.lanes_avx2(p) };
        }
        self.lanes(p)
    }

    /// [`Displacement::height`] at a base position.
    #[inline]
    fn height_at(&self, position: Vec3) -> f32 {
        let (mut a, mut f, mut sum) = (self.amplitude, self.frequency, 0.0);
        for i in 0..self.octaves {
            let (seed, off) = self.octave(i);
            sum += a * perlin(position * f + off, seed);
            a *= self.gain;
            f *= self.lacunarity;
        }
        sum
    }
}

impl Fbm {
    /// Bounds from Taylor models of each octave about the centre of the triangle `p` (see
    /// [`Fbm`]), `whole` its region and `m` its largest coordinate magnitude.
    fn taylor_bounds(&self, p: &[DVec3; 3], whole: &Region, m: f64) -> [f32; 2] {
        let p = *p;
        let whole = *whole;
        let mut subs: Option<[Region; 4]> = None;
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

/// The most sub-triangles a side per cell [`Fbm::sampled_grid_bounds`] samples.
const MAX_GRID_SAMPLE_SIDE: usize = 4;

/// How much wider than the Taylor models' cubic remainders [`Fbm::sampled_grid_bounds`] lets
/// its curvature term be: its exact maximum on each sub-triangle takes most of it back (the
/// heights vary much more over a sub-triangle than the curvature term, but at extremes).
const GRID_RATIO: f64 = 4.0;

impl Fbm {
    /// Whether every octave's noise coordinates over the triangle (`whole`, largest coordinate
    /// magnitude `m`) are within [`NOISE_COORD_LIMIT`].
    fn coordinates_fit(&self, whole: &Region, m: f64) -> bool {
        let mut f = self.frequency;
        (0..self.octaves).all(|i| {
            let ff = (f as f64).abs();
            f *= self.lacunarity;
            let reach = ff * whole.r + 32.0 * EPS as f64 * (ff * m + 1.0);
            let (_, off) = self.octave(i);
            (whole.centre * ff + off.as_dvec3()).abs().max_element() + reach < NOISE_COORD_LIMIT
        })
    }

    /// The sub-triangles a side per cell for [`Fbm::sampled_grid_bounds`] over cells like
    /// `cell` (a cell's region; largest coordinate magnitude `m`): the fewest whose curvature
    /// term `½ M (r / k)²` is within [`GRID_RATIO`] times the Taylor models' cubic remainders on
    /// the cell (what [`Fbm::taylor_bounds`] would pay), if at most [`MAX_GRID_SAMPLE_SIDE`].
    fn grid_sample_side(&self, cell: &Region, m: f64) -> Option<usize> {
        let b = PERLIN_BOUND as f64;
        let (h2, h3) = (PERLIN_HESSIAN as f64, PERLIN_THIRD as f64);
        let (mut a, mut f) = (self.amplitude, self.frequency);
        // The sampled bound's Hessian term, and the Taylor models' remainders, the two widest
        // of those reaching past SPLIT_REACH (the ones split) 8 times smaller.
        let (mut hess, mut taylor, mut widest) = (0.0, 0.0, [0.0f64; MAX_SPLIT_OCTAVES]);
        for _ in 0..self.octaves {
            let (aa, ff) = ((a as f64).abs(), (f as f64).abs());
            a *= self.gain;
            f *= self.lacunarity;
            let delta = 32.0 * EPS as f64 * (ff * m + 1.0);
            let reach = ff * cell.r + delta;
            hess += aa * ff * ff * h2;
            let rem = aa * (h3 * reach.powi(3) / 6.0).min(b);
            taylor += rem;
            if reach > SPLIT_REACH
                && let Some(k) = widest.iter().position(|&w| rem > w)
            {
                widest[k..].rotate_right(1);
                widest[k] = rem;
            }
        }
        let taylor = taylor - widest.iter().sum::<f64>() * (7.0 / 8.0);
        if hess == 0.0 || cell.r == 0.0 {
            return Some(1);
        }
        // The smallest k with ½ hess (r / k)² ≤ GRID_RATIO taylor.
        let k = (cell.r * (0.5 * hess / (GRID_RATIO * taylor)).sqrt())
            .ceil()
            .max(1.0);
        (k <= MAX_GRID_SAMPLE_SIDE as f64).then_some(k as usize)
    }
}

/// The maximum over the triangle `(s, t) ≥ 0, s + t ≤ 1` of the concave quadratic
/// `s0 + a1 s + a2 t − ½ (m11 s² + 2 m12 s t + m22 t²)` with `a1 = s1 − s0 + ½ m11`,
/// `a2 = s2 − s0 + ½ m22` (positive semi-definite `m`): the interior critical point if it is
/// inside, else the best of the vertices and the edges' critical points.
fn concave_max(s0: f64, s1: f64, s2: f64, m11: f64, m12: f64, m22: f64) -> f64 {
    let (a1, a2) = (s1 - s0 + 0.5 * m11, s2 - s0 + 0.5 * m22);
    let det = m11 * m22 - m12 * m12;
    if det > 0.0 {
        let s = (m22 * a1 - m12 * a2) / det;
        let t = (m11 * a2 - m12 * a1) / det;
        if s > 0.0 && t > 0.0 && s + t < 1.0 {
            return s0 + a1 * s + a2 * t - 0.5 * (m11 * s * s + 2.0 * m12 * s * t + m22 * t * t);
        }
    }
    let mut best = s0.max(s1).max(s2);
    // Along t = 0 and s = 0.
    for (a, m) in [(a1, m11), (a2, m22)] {
        if m > 0.0 && a > 0.0 && a < m {
            best = best.max(s0 + 0.5 * a * a / m);
        }
    }
    // Along s + t = 1 (s = 1 − w, t = w), from the first vertex's value s1.
    let (slope, curv) = (a2 - a1 + m11 - m12, m11 - 2.0 * m12 + m22);
    if curv > 0.0 && slope > 0.0 && slope < curv {
        best = best.max(s1 + 0.5 * slope * slope / curv);
    }
    best
}

impl Fbm {
    /// [`Displacement::grid_bounds`] from heights sampled on the grid of `k` times `side`
    /// cells a side over the triangle, shared by the cells. On each of a cell's `k²`
    /// sub-triangles, Taylor's theorem from a point `x` to each vertex `vⱼ` gives
    /// `|h(x) − Σ wⱼ h(vⱼ)| ≤ ½ M Σ wⱼ |vⱼ − x|²` (`w` the barycentric weights of `x`,
    /// `M = Σ |aᵢ| fᵢ²` [`PERLIN_HESSIAN`] a bound on the second directional derivatives), a
    /// concave (convex) quadratic whose exact maximum (minimum) over the sub-triangle bounds
    /// the heights there. Widened for the f32 evaluation of the samples and of the heights asked
    /// for and their points' straying, as [`Fbm::taylor_bounds`]. `None` (then ask `bounds`)
    /// where a cell would need more than [`MAX_GRID_SAMPLE_SIDE`] sub-triangles a side to be
    /// about as tight as the Taylor models, far out, or with a NaN sample.
    fn sampled_grid_bounds(&self, t: &BaseTriangle, side: u32, out: &mut [[f32; 2]]) -> Option<()> {
        let n = side as usize;
        if n == 0 || out.len() != n * n {
            return None;
        }
        let p = t.positions.map(|p| p.as_dvec3());
        let whole = Region::new(p);
        let m = largest_coordinate(t);
        // A cell is the triangle scaled by 1 / side: its smallest ball's radius is r / side.
        if !self.coordinates_fit(&whole, m) {
            return None;
        }
        let cell = Region {
            r: whole.r / side as f64,
            ..whole
        };
        let k = self.grid_sample_side(&cell, m)?;
        self.grid_bounds_sampled(&p, &whole, m, side, k, out)
    }

    /// [`Fbm::sampled_grid_bounds`] with `k` sub-triangles a side per cell.
    fn grid_bounds_sampled(
        &self,
        p: &[DVec3; 3],
        whole: &Region,
        m: f64,
        side: u32,
        k: usize,
        out: &mut [[f32; 2]],
    ) -> Option<()> {
        let n = side as usize;
        let big = n * k;
        let (b, l, h2) = (
            PERLIN_BOUND as f64,
            PERLIN_LIPSCHITZ as f64,
            PERLIN_HESSIAN as f64,
        );
        let (mut a, mut f) = (self.amplitude, self.frequency);
        let (mut hess, mut lip, mut widen, mut total) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..self.octaves {
            let (aa, ff) = ((a as f64).abs(), (f as f64).abs());
            a *= self.gain;
            f *= self.lacunarity;
            let delta = 32.0 * EPS as f64 * (ff * m + 1.0);
            hess += aa * ff * ff * h2;
            lip += aa * ff * l;
            widen += aa * (PERLIN_ROUNDING + l * delta);
            total += aa * b;
        }
        let hess = hess * (1.0 + 1e-9);
        // The heights at the grid vertices g (Σ g = big) at (g0 p0 + g1 p1 + g2 p2) / big,
        // rounded to f32, row g1 after row, by g2.
        let start = |g1: usize| g1 * (big + 1) - g1 * g1.saturating_sub(1) / 2;
        let count = (big + 1) * (big + 2) / 2;
        let mut samples = vec![0.0f32; count];
        let inv = 1.0 / big as f64;
        let mut lanes = [[0.0f32; LANES]; 3];
        let mut filled = 0;
        let mut at = 0;
        let mut nan = false;
        let mut flush = |lanes: &[[f32; LANES]; 3], used: usize, at: usize, samples: &mut [f32]| {
            let h = self.lanes_best(lanes);
            samples[at..at + used].copy_from_slice(&h[..used]);
            nan |= h[..used].iter().any(|h| h.is_nan());
        };
        for g1 in 0..=big {
            for g2 in 0..=big - g1 {
                let g0 = big - g1 - g2;
                let v = (p[0] * g0 as f64 + p[1] * g1 as f64 + p[2] * g2 as f64) * inv;
                for (c, x) in lanes.iter_mut().zip(v.to_array()) {
                    c[filled] = x as f32;
                }
                filled += 1;
                if filled == LANES {
                    flush(&lanes, LANES, at, &mut samples);
                    at += LANES;
                    filled = 0;
                }
            }
        }
        if filled > 0 {
            flush(&lanes, filled, at, &mut samples);
        }
        if nan {
            return None;
        }
        // The sub-triangles' edges (the same quadratic form for both orientations).
        let (u1, u2) = ((p[1] - p[0]) * inv, (p[2] - p[0]) * inv);
        let (m11, m12, m22) = (hess * u1.dot(u1), hess * u1.dot(u2), hess * u2.dot(u2));
        // The f64 grid points are off the exact ones by rounding far below an ulp of `m`: their
        // sub-triangles cover the triangle up to `gap`, and their edges are within `gap` of u1
        // and u2, which moves ½ M Σ wⱼ |vⱼ − x|² by at most `bend`.
        let gap = 1e-14 * (m + whole.r);
        let umax = u1.length().max(u2.length());
        let bend = 4.0 * hess * (umax * gap + gap * gap);
        // The most the bump ½ M Σ wⱼ |vⱼ − x|² can add on a sub-triangle: ½ M ρ² (ρ = r / big).
        let rho = whole.r * inv + gap;
        let bump = 0.5 * hess * rho * rho;
        let slack = (self.octaves as f64 + 2.0) * EPS as f64 * total;
        let margin = 2.0 * (widen + slack) + lip * gap + bend + 1e-12 * total;
        let ki = k as i32;
        const SIDE: usize = MAX_GRID_SAMPLE_SIDE + 1;
        let mut vals = [[0.0f64; SIDE]; SIDE];
        for (index, out) in out.iter_mut().enumerate() {
            let cell = crate::grid::Cell::from_index(index as u32, side);
            let v = cell.vertices();
            // The cell's samples by (a, b): grid vertex k v0 + a (v1 − v0) + b (v2 − v0).
            let (g1, g2) = (v[0][1] * ki, v[0][2] * ki);
            let (d1, d2) = (
                [v[1][1] - v[0][1], v[1][2] - v[0][2]],
                [v[2][1] - v[0][1], v[2][2] - v[0][2]],
            );
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for a in 0..=ki {
                for b in 0..=ki - a {
                    let q1 = (g1 + a * d1[0] + b * d2[0]) as usize;
                    let q2 = (g2 + a * d1[1] + b * d2[1]) as usize;
                    let s = samples[start(q1) + q2] as f64;
                    vals[a as usize][b as usize] = s;
                    if s < lo {
                        lo = s;
                    }
                    if s > hi {
                        hi = s;
                    }
                }
            }
            let (mut top, mut bottom) = (hi, lo);
            // Sub-triangles: (a, b) with its neighbours along d1 and d2, and (a + 1, b + 1)
            // with its neighbours back along them; only those that can beat the best so far.
            let mut visit = |s0: f64, s1: f64, s2: f64| {
                if s0.max(s1).max(s2) + bump > top {
                    top = top.max(concave_max(s0, s1, s2, m11, m12, m22));
                }
                if s0.min(s1).min(s2) - bump < bottom {
                    bottom = bottom.min(-concave_max(-s0, -s1, -s2, m11, m12, m22));
                }
            };
            for a in 0..k {
                for b in 0..k - a {
                    visit(vals[a][b], vals[a + 1][b], vals[a][b + 1]);
                    if a + b + 2 <= k {
                        visit(vals[a + 1][b + 1], vals[a][b + 1], vals[a + 1][b]);
                    }
                }
            }
            let lo = (bottom - margin).max(-total - slack);
            let hi = (top + margin).min(total + slack);
            *out = [round_down(lo), round_up(hi)];
        }
        Some(())
    }
}

impl Displacement for Fbm {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        self.height_at(at.position)
    }

    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        let mut chunks = at.chunks(LANES);
        for (c, o) in (&mut chunks).zip(out.chunks_mut(LANES)) {
            // A short last chunk repeats its last point in the spare lanes.
            let p = [0, 1, 2].map(|k| std::array::from_fn(|l| c[l.min(c.len() - 1)].position[k]));
            o.copy_from_slice(&self.lanes_best(&p)[..c.len()]);
        }
    }

    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        let h = self.lanes_best(&at.position);
        out.copy_from_slice(&h[..out.len()]);
    }

    fn grid_bounds(&self, t: &BaseTriangle, side: u32, out: &mut [[f32; 2]]) -> bool {
        self.sampled_grid_bounds(t, side, out).is_some()
    }

    fn bounds(&self, t: &BaseTriangle) -> [f32; 2] {
        let p = t.positions.map(|p| p.as_dvec3());
        let whole = Region::new(p);
        let m = largest_coordinate(t);
        self.taylor_bounds(&p, &whole, m)
    }
}

// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;

    /// Positions of every kind: ordinary, on lattice lines, negative zero, far out (beyond
    /// 2^23 and 2^31 in noise space), and not finite.
    fn positions(count: usize) -> Vec<Vec3> {
        let mut x = 0x853c_49e6_748f_ea9b_u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let special = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -2.5,
            8_388_607.5,
            8_388_608.0,
            -8_388_609.0,
            3.0e9,
            -3.0e9,
            f32::MAX,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            1e-40,
        ];
        (0..count)
            .map(|_| {
                let mut c = || {
                    let r = next();
                    match r % 8 {
                        0 => special[(r >> 8) as usize % special.len()],
                        1 => ((r >> 8) % 64) as f32 / 16.0 - 2.0,
                        2 => f32::from_bits((r >> 16) as u32),
                        _ => ((r >> 11) as f64 / (1u64 << 53) as f64 * 20.0 - 10.0) as f32,
                    }
                };
                Vec3::new(c(), c(), c())
            })
            .collect()
    }

    /// The same bits, or both NaN (whose sign and payload vector units may set otherwise; the
    /// mesh clamps every NaN height to one value).
    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || a.is_nan() && b.is_nan()
    }

    #[test]
    fn heights_in_lanes_are_the_scalar_heights_bit_for_bit() {
        let fbms = [
            Fbm {
                amplitude: 0.2,
                frequency: 3.0,
                octaves: 5,
                lacunarity: 2.0,
                gain: 0.5,
                seed: 7,
            },
            Fbm {
                amplitude: -1.5,
                frequency: 0.37,
                octaves: 9,
                lacunarity: 2.17,
                gain: 0.61,
                seed: 0xdead_beef,
            },
        ];
        let p = positions(200_003);
        let points: Vec<BasePoint> = p
            .iter()
            .map(|&position| BasePoint {
                prim: 0,
                bary: [1.0, 0.0, 0.0],
                position,
                uv: glam::Vec2::ZERO,
            })
            .collect();
        for fbm in &fbms {
            // In runs of every length from 1 to 20, as callers ask (the last chunk short).
            let mut lanes = vec![0.0; p.len()];
            let (mut at, mut len) = (0, 1);
            while at < p.len() {
                let end = (at + len).min(p.len());
                fbm.heights(&points[at..end], &mut lanes[at..end]);
                (at, len) = (end, len % 20 + 1);
            }
            for (i, a) in lanes.iter().enumerate() {
                let want = fbm.height(&points[i]);
                assert!(same(*a, want), "{fbm:?} at {:?}: {a} {want}", p[i]);
            }
            // Both vector paths, whichever the processor picks at run time.
            for c in p.chunks_exact(LANES).take(20_000) {
                let q = [0, 1, 2].map(|k| std::array::from_fn(|l| c[l][k]));
                let want: [f32; LANES] = std::array::from_fn(|l| fbm.height_at(c[l]));
                let lanes = fbm.lanes(&q);
                assert!((0..LANES).all(|l| same(lanes[l], want[l])));
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the processor supports AVX2.
                    let avx = unsafe { fbm.lanes_avx2(&q) };
                    assert!((0..LANES).all(|l| same(avx[l], want[l])));
                }
            }
        }
    }

    /// A small xorshift generator of numbers in [0, 1).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut x = seed;
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn concave_max_is_the_maximum_over_the_triangle() {
        let mut rnd = uniform(0x9e37_79b9_7f4a_7c15);
        for case in 0..3000 {
            let v = |r: &mut dyn FnMut() -> f64| DVec3::new(r() - 0.5, r() - 0.5, r() - 0.5);
            let (u1, u2) = (v(&mut rnd), v(&mut rnd));
            // Curvatures from none to dominant, values from flat to steep.
            let m = [0.0, 0.1, 1.0, 10.0, 100.0][case % 5];
            let scale = [0.001, 0.1, 1.0][case % 3];
            let s = [0, 1, 2].map(|_| (rnd() - 0.5) * scale);
            let (m11, m12, m22) = (m * u1.dot(u1), m * u1.dot(u2), m * u2.dot(u2));
            let got = concave_max(s[0], s[1], s[2], m11, m12, m22);
            let f = |a: f64, b: f64| {
                s[0] + a * (s[1] - s[0] + 0.5 * m11) + b * (s[2] - s[0] + 0.5 * m22)
                    - 0.5 * (m11 * a * a + 2.0 * m12 * a * b + m22 * b * b)
            };
            let steps = 200;
            let mut best = f64::NEG_INFINITY;
            for i in 0..=steps {
                for j in 0..=steps - i {
                    best = best.max(f(i as f64 / steps as f64, j as f64 / steps as f64));
                }
            }
            // Never below a sampled value; above the best sample by at most the grid's miss.
            let tol = 1e-12 * (1.0 + scale + m);
            assert!(got >= best - tol, "case {case}: {got} below sampled {best}");
            assert!(
                got <= best + (m + scale) * 1e-3 + tol,
                "case {case}: {got} far above sampled {best}"
            );
        }
    }

    /// Base triangles of several sizes (legs `size`), around random centres within `spread`.
    fn base_triangles(
        rnd: &mut impl FnMut() -> f64,
        count: usize,
        spread: f64,
        size: f64,
    ) -> Vec<BaseTriangle> {
        (0..count)
            .map(|_| {
                let mut v = |s: f64| {
                    Vec3::new(
                        ((rnd() - 0.5) * s) as f32,
                        ((rnd() - 0.5) * s) as f32,
                        ((rnd() - 0.5) * s) as f32,
                    )
                };
                let c = v(2.0 * spread);
                BaseTriangle {
                    prim: 0,
                    positions: [c, c + v(2.0 * size), c + v(2.0 * size)],
                    uvs: [glam::Vec2::ZERO; 3],
                }
            })
            .collect()
    }

    /// The point with barycentric coordinates `w` (summing to 1 in f32) interpolated in f32
    /// from the corners, as the mesh does.
    fn blend(t: &BaseTriangle, w: [f32; 3]) -> Vec3 {
        t.positions[0] * w[0] + t.positions[1] * w[1] + t.positions[2] * w[2]
    }

    #[test]
    fn grid_bounds_contain_every_height_of_every_cell_and_match_the_taylor_models() {
        let terrain = Fbm::TERRAIN;
        let odd = Fbm {
            amplitude: -0.3,
            frequency: 7.0,
            octaves: 7,
            lacunarity: 1.9,
            gain: -0.6,
            seed: 21,
        };
        let flat = Fbm {
            amplitude: 0.5,
            frequency: 0.3,
            octaves: 2,
            lacunarity: 3.0,
            gain: 0.2,
            seed: 3,
        };
        let mut rnd = uniform(0x2545_f491_4f6c_dd1d);
        let mut sampled = 0;
        let mut widths = [0.0f64; 2];
        for d in [terrain, odd, flat] {
            for (spread, size, count) in [
                (1.0, 0.0625, 12),
                (1.0, 0.01, 8),
                (3.0, 0.3, 6),
                (2000.0, 0.05, 4),
            ] {
                for t in base_triangles(&mut rnd, count, spread, size) {
                    for side in [2u32, 4, 8, 16] {
                        let mut out = vec![[0.0f32; 2]; (side * side) as usize];
                        if !d.grid_bounds(&t, side, &mut out) {
                            continue;
                        }
                        sampled += 1;
                        // Every grid vertex of the cell at 8 times the resolution, and random
                        // points inside: many per cell.
                        let fine = side * 8;
                        for (index, &[lo, hi]) in out.iter().enumerate() {
                            let cell = crate::grid::Cell::from_index(index as u32, side);
                            let v = cell.vertices();
                            let check = |w: [f32; 3]| {
                                let h = d.height_at(blend(&t, w));
                                assert!(
                                    lo <= h && h <= hi,
                                    "{d:?}: {h} outside [{lo}, {hi}] at {w:?} of cell {index} of {side} of {t:?}"
                                );
                            };
                            for a in 0..=8i32 {
                                for b in 0..=8 - a {
                                    let g = [0, 1, 2].map(|c| {
                                        8 * v[0][c]
                                            + a * (v[1][c] - v[0][c])
                                            + b * (v[2][c] - v[0][c])
                                    });
                                    check(g.map(|x| x as f32 / fine as f32));
                                }
                            }
                            for _ in 0..150 {
                                let (mut x, mut y) = (rnd(), rnd());
                                if x + y > 1.0 {
                                    (x, y) = (1.0 - x, 1.0 - y);
                                }
                                let w = [0, 1, 2].map(|c| {
                                    (v[0][c] as f64 * (1.0 - x - y)
                                        + v[1][c] as f64 * x
                                        + v[2][c] as f64 * y)
                                        / side as f64
                                });
                                check(w.map(|w| w as f32));
                            }
                        }
                    }
                }
            }
        }
        assert!(sampled > 100, "only {sampled} grids sampled");
        // On the terrain scene's patches (right triangles with legs 1/16, 8 patches a side),
        // at least as tight as the Taylor models on each patch (the mesh's corners).
        for _ in 0..40 {
            let c = Vec3::new(rnd() as f32 * 2.0 - 1.0, rnd() as f32 * 2.0 - 1.0, 0.1);
            let leg = 0.0625;
            let t = BaseTriangle {
                prim: 0,
                positions: [c, c + Vec3::X * leg, c + Vec3::new(leg, leg, 0.02 * leg)],
                uvs: [glam::Vec2::ZERO; 3],
            };
            let mut out = vec![[0.0f32; 2]; 64];
            assert!(terrain.grid_bounds(&t, 8, &mut out));
            for (index, &[lo, hi]) in out.iter().enumerate() {
                let v = crate::grid::Cell::from_index(index as u32, 8).vertices();
                let sub = BaseTriangle {
                    positions: v.map(|g| blend(&t, g.map(|x| x as f32 / 8.0))),
                    ..t
                };
                let [a, b] = terrain.bounds(&sub);
                widths[0] += (hi - lo) as f64;
                widths[1] += (b - a) as f64;
            }
        }
        let ratio = widths[0] / widths[1];
        println!("terrain patches: grid bounds {ratio:.3} times as wide as the Taylor models'");
        assert!(ratio < 1.0, "grid bounds {ratio} times the Taylor models'");
    }

    #[test]
    fn grid_bounds_decline_far_out_and_large_cells() {
        let d = Fbm {
            amplitude: 1.0,
            frequency: 1.0,
            octaves: 6,
            lacunarity: 2.0,
            gain: 0.5,
            seed: 1,
        };
        let t = |c: Vec3, s: f32| BaseTriangle {
            prim: 0,
            positions: [c, c + Vec3::X * s, c + Vec3::Y * s],
            uvs: [glam::Vec2::ZERO; 3],
        };
        let mut out = vec![[0.0f32; 2]; 4];
        // Far out (noise coordinates past 2^24): the Taylor models' per-octave fallback.
        assert!(!d.grid_bounds(&t(Vec3::splat(3e7), 1.0), 2, &mut out));
        // Cells spanning many lattice cells of the finest octave.
        assert!(!d.grid_bounds(&t(Vec3::ZERO, 10.0), 2, &mut out));
        // A wrong length of `out`.
        assert!(!d.grid_bounds(&t(Vec3::ZERO, 0.01), 3, &mut out));
        assert!(d.grid_bounds(&t(Vec3::ZERO, 0.01), 2, &mut out));
    }
}
