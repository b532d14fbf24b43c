//! The built-in displacements: values, determinism, continuity, conservative and reasonably
//! tight bounds, the height map's sampling conventions and its file loading and errors.

use std::path::PathBuf;

use glam::{DVec3, Vec2, Vec3};
use microwalk::Error;
use microwalk::displacement::{
    BasePoint, BaseTriangle, Builtin, Constant, Displacement, Fbm, HeightMap, PERLIN_BOUND,
    PERLIN_HESSIAN, PERLIN_LIPSCHITZ, PERLIN_THIRD, Sine, perlin, perlin_jet,
};

/// A small deterministic generator (SplitMix64), so the tests need no extra crate.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    fn vec3(&mut self, lo: f32, hi: f32) -> Vec3 {
        Vec3::new(self.range(lo, hi), self.range(lo, hi), self.range(lo, hi))
    }
    fn vec2(&mut self, lo: f32, hi: f32) -> Vec2 {
        Vec2::new(self.range(lo, hi), self.range(lo, hi))
    }
    /// Barycentric coordinates: uniform inside, and sometimes exactly on an edge or a vertex.
    fn bary(&mut self) -> [f32; 3] {
        let (mut a, mut b) = (self.unit(), self.unit());
        if a + b > 1.0 {
            (a, b) = (1.0 - a, 1.0 - b);
        }
        match self.next_u64() % 8 {
            0 => [1.0, 0.0, 0.0],
            1 => [0.0, a, 1.0 - a],
            _ => [1.0 - a - b, a, b],
        }
    }
}

fn point(t: &BaseTriangle, bary: [f32; 3]) -> BasePoint {
    let [p0, p1, p2] = t.positions;
    let [t0, t1, t2] = t.uvs;
    BasePoint {
        prim: t.prim,
        bary,
        position: p0 * bary[0] + p1 * bary[1] + p2 * bary[2],
        uv: t0 * bary[0] + t1 * bary[1] + t2 * bary[2],
    }
}

fn at(position: Vec3) -> BasePoint {
    BasePoint {
        prim: 0,
        bary: [1.0, 0.0, 0.0],
        position,
        uv: Vec2::ZERO,
    }
}

fn at_uv(u: f32, v: f32) -> BasePoint {
    BasePoint {
        prim: 0,
        bary: [1.0, 0.0, 0.0],
        position: Vec3::ZERO,
        uv: Vec2::new(u, v),
    }
}

/// A random triangle of roughly `size` around a random centre within `spread` of the origin.
fn triangle(rng: &mut Rng, prim: u32, spread: f32, size: f32, uv_spread: f32) -> BaseTriangle {
    let c = rng.vec3(-spread, spread);
    let uc = rng.vec2(-0.2, 1.2);
    BaseTriangle {
        prim,
        positions: [0, 1, 2].map(|_| c + rng.vec3(-size, size)),
        uvs: [0, 1, 2].map(|_| uc + rng.vec2(-uv_spread, uv_spread)),
    }
}

/// Samples `d` over many random triangles of several scales; every height must lie within the
/// triangle's bounds. Returns the mean bound width, for looseness checks.
fn assert_conservative(name: &str, d: &impl Displacement, uv_spread: f32) -> f32 {
    let mut rng = Rng(0x5eed ^ name.len() as u64);
    let mut widths = 0.0;
    let mut count = 0;
    for (spread, size) in [
        (1.0, 1e-3),
        (1.0, 0.05),
        (3.0, 0.5),
        (50.0, 2.0),
        (1000.0, 0.01),
    ] {
        for prim in 0..150 {
            let t = triangle(&mut rng, prim, spread, size, uv_spread);
            let [lo, hi] = d.bounds(&t);
            assert!(
                lo.is_finite() && hi.is_finite() && lo <= hi,
                "{name}: bounds [{lo}, {hi}]"
            );
            widths += hi - lo;
            count += 1;
            for _ in 0..200 {
                let p = point(&t, rng.bary());
                let h = d.height(&p);
                assert!(
                    lo <= h && h <= hi,
                    "{name}: height {h} outside [{lo}, {hi}] at {p:?} of {t:?}"
                );
            }
        }
    }
    widths / count as f32
}

// ---------------------------------------------------------------------------------------------
// Constant and Sine
// ---------------------------------------------------------------------------------------------

#[test]
fn constant_is_c_everywhere_with_point_bounds() {
    let d = Constant(0.25);
    let mut rng = Rng(1);
    for _ in 0..100 {
        let t = triangle(&mut rng, 3, 10.0, 1.0, 1.0);
        assert_eq!(d.bounds(&t), [0.25, 0.25]);
        assert_eq!(d.height(&point(&t, rng.bary())), 0.25);
    }
    assert_eq!(Constant(-2.0).height(&at(Vec3::ONE)), -2.0);
}

#[test]
fn sine_follows_its_formula_and_is_continuous() {
    let d = Sine {
        amplitude: 0.3,
        frequency: 2.0,
        axis: Vec3::X,
    };
    // A quarter wavelength along x is a crest, half a wavelength a zero, three quarters a trough.
    assert!((d.height(&at(Vec3::new(0.125, 5.0, -3.0))) - 0.3).abs() < 1e-6);
    assert!(d.height(&at(Vec3::new(0.25, 1.0, 1.0))).abs() < 1e-6);
    assert!((d.height(&at(Vec3::new(0.375, 0.0, 0.0))) + 0.3).abs() < 1e-6);
    // Only the component along the axis matters.
    let tilted = Sine {
        amplitude: 1.0,
        frequency: 0.5,
        axis: Vec3::new(0.0, 0.6, 0.8),
    };
    let p = Vec3::new(7.0, 0.3, -0.2);
    let expected = (std::f32::consts::TAU * 0.5 * (0.6 * 0.3 - 0.8 * 0.2)).sin();
    assert!((tilted.height(&at(p)) - expected).abs() < 1e-6);
    assert_eq!(tilted.height(&at(p + Vec3::X * 3.0)), tilted.height(&at(p)));
    // Nearby points have nearby heights (slope at most amplitude · 2π · frequency).
    let mut rng = Rng(2);
    for _ in 0..1000 {
        let p = rng.vec3(-5.0, 5.0);
        let q = p + rng.vec3(-1e-3, 1e-3);
        let diff = (d.height(&at(p)) - d.height(&at(q))).abs();
        assert!(
            diff <= 0.3 * std::f32::consts::TAU * 2.0 * p.distance(q) + 1e-5,
            "{diff}"
        );
    }
}

#[test]
fn sine_bounds_are_conservative_and_tight() {
    for d in [
        Sine {
            amplitude: 0.2,
            frequency: 1.3,
            axis: Vec3::new(0.0, 0.6, 0.8),
        },
        Sine {
            amplitude: -0.05,
            frequency: 17.0,
            axis: Vec3::Y,
        },
        Sine {
            amplitude: 1.0,
            frequency: 0.01,
            axis: Vec3::new(1.0, 1.0, 1.0).normalize(),
        },
    ] {
        assert_conservative("sine", &d, 0.1);
    }
    let d = Sine {
        amplitude: 0.5,
        frequency: 1.0,
        axis: Vec3::X,
    };
    let tri = |x0: f32, x1: f32| BaseTriangle {
        prim: 0,
        positions: [
            Vec3::new(x0, 0.0, 0.0),
            Vec3::new(x1, 0.0, 0.0),
            Vec3::new(x0, 1.0, 0.0),
        ],
        uvs: [Vec2::ZERO; 3],
    };
    // A tiny triangle: the bound is about its own height range, not the amplitude.
    let [lo, hi] = d.bounds(&tri(0.0, 1e-3));
    assert!(lo <= 0.0 && hi >= 0.5 * (std::f32::consts::TAU * 1e-3).sin());
    assert!(
        hi - lo < 0.5 * std::f32::consts::TAU * 1e-3 * 1.01,
        "[{lo}, {hi}]"
    );
    // Containing the crest at x = 1/4 (but not the trough): the max is exactly the amplitude.
    let [lo, hi] = d.bounds(&tri(0.2, 0.3));
    assert!((0.5..0.5 + 1e-5).contains(&hi), "{hi}");
    assert!(
        (lo - 0.5 * (std::f32::consts::TAU * 0.2).sin()).abs() < 1e-4,
        "{lo}"
    );
    // A whole wavelength: the full range, slightly padded at most.
    let [lo, hi] = d.bounds(&tri(0.0, 1.5));
    assert!(
        (lo + 0.5).abs() < 1e-5 && (hi - 0.5).abs() < 1e-5,
        "[{lo}, {hi}]"
    );
}

// ---------------------------------------------------------------------------------------------
// Noise and Fbm
// ---------------------------------------------------------------------------------------------

/// The worst case of one noise octave over all gradient choices at cell coordinate `t`:
/// `Σ_c w_c(t) s₂(t − c)` (see `PERLIN_BOUND`), in f64.
fn worst_case(t: [f64; 3]) -> f64 {
    let fade = |t: f64| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let mut sum = 0.0;
    for corner in 0..8 {
        let mut w = 1.0;
        let mut d = [0.0; 3];
        for axis in 0..3 {
            let c = (corner >> axis) & 1;
            let f = fade(t[axis]);
            w *= if c == 1 { f } else { 1.0 - f };
            d[axis] = (t[axis] - c as f64).abs();
        }
        d.sort_by(f64::total_cmp);
        sum += w * (d[1] + d[2]);
    }
    sum
}

#[test]
fn perlin_bound_is_proved_by_branch_and_bound() {
    // The worst case F has |∂F/∂x_i| ≤ 6.625 (the argument in PERLIN_LIPSCHITZ's doc), so on a
    // box with half-widths h, F ≤ F(centre) + 6.625 Σ h. Split boxes until each is proved below
    // the target; the f32 bound keeps 0.005 beyond it for rounding.
    let target = PERLIN_BOUND as f64 - 0.005;
    let mut stack = vec![([0.5f64; 3], 0.5f64)];
    let (mut boxes, mut best) = (0u64, 0.0f64);
    while let Some((c, h)) = stack.pop() {
        boxes += 1;
        let v = worst_case(c);
        best = best.max(v);
        if v + 6.625 * 3.0 * h <= target {
            continue;
        }
        assert!(
            h > 1e-5,
            "could not prove F ≤ {target} near {c:?} (F = {v})"
        );
        let q = h / 2.0;
        for k in 0..8 {
            let s = |axis: usize| if (k >> axis) & 1 == 1 { q } else { -q };
            stack.push(([c[0] + s(0), c[1] + s(1), c[2] + s(2)], q));
        }
    }
    // And the bound is honest, not loose: the worst case really gets near it.
    assert!(
        best > 1.036 && best < 1.037,
        "max of F found {best} ({boxes} boxes)"
    );
}

/// Polynomials in one variable, coefficients from the constant term up, for the derivative
/// bounds' branch-and-bound.
mod poly {
    pub type Poly = Vec<f64>;

    pub fn add(a: &[f64], b: &[f64]) -> Poly {
        (0..a.len().max(b.len()))
            .map(|i| a.get(i).unwrap_or(&0.0) + b.get(i).unwrap_or(&0.0))
            .collect()
    }

    pub fn mul(a: &[f64], b: &[f64]) -> Poly {
        let mut r = vec![0.0; a.len() + b.len() - 1];
        for (i, x) in a.iter().enumerate() {
            for (j, y) in b.iter().enumerate() {
                r[i + j] += x * y;
            }
        }
        r
    }

    pub fn scale(a: &[f64], k: f64) -> Poly {
        a.iter().map(|x| x * k).collect()
    }

    pub fn derivative(a: &[f64]) -> Poly {
        if a.len() <= 1 {
            return vec![0.0];
        }
        (1..a.len()).map(|i| a[i] * i as f64).collect()
    }

    pub fn eval(a: &[f64], t: f64) -> f64 {
        a.iter().rev().fold(0.0, |acc, c| acc * t + c)
    }
}

/// Depth of [`RangeTable`]: `2^12` grid cells on [0, 1].
const TABLE_DEPTH: usize = 12;

/// Conservative ranges of a polynomial over the dyadic sub-intervals of [0, 1]: at the finest
/// level, the values at a cell's ends widened by `K Δ² / 8` (a C² function on a cell of width
/// `Δ` strays at most that far from its chord; `K = Σ |coefficients of f''| ≥ sup |f''|`),
/// then the union of the two halves up the levels.
struct RangeTable(Vec<[f64; 2]>);

impl RangeTable {
    fn new(p: &[f64]) -> RangeTable {
        let n = 1usize << TABLE_DEPTH;
        let curvature: f64 = poly::derivative(&poly::derivative(p))
            .iter()
            .map(|c| c.abs())
            .sum();
        let step = 1.0 / n as f64;
        let margin = curvature * step * step / 8.0;
        let values: Vec<f64> = (0..=n).map(|i| poly::eval(p, i as f64 * step)).collect();
        let mut nodes = vec![[0.0; 2]; 2 * n];
        for i in 0..n {
            let (a, b) = (values[i], values[i + 1]);
            nodes[n + i] = [a.min(b) - margin, a.max(b) + margin];
        }
        for i in (1..n).rev() {
            let (l, r) = (nodes[2 * i], nodes[2 * i + 1]);
            nodes[i] = [l[0].min(r[0]), l[1].max(r[1])];
        }
        RangeTable(nodes)
    }

    /// The range over dyadic interval `index` of level `level` (width `2^-level`); finer
    /// intervals get their finest containing cell's.
    fn range(&self, (level, index): (usize, usize)) -> [f64; 2] {
        if level <= TABLE_DEPTH {
            self.0[(1 << level) + index]
        } else {
            self.0[(1 << TABLE_DEPTH) + (index >> (level - TABLE_DEPTH))]
        }
    }
}

fn interval_mul(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let p = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]];
    [
        p[0].min(p[1]).min(p[2]).min(p[3]),
        p[0].max(p[1]).max(p[2]).max(p[3]),
    ]
}

/// Proves `|Dᵏₑ perlin| ≤ target` for unit `e`, every point and seed (`k` = 1, 2, 3), by a
/// branch-and-bound over the lattice cell and the directions; returns the boxes examined.
///
/// In a cell `n = Σ_c W_c(t) g_c · (t − c)` over the 8 corners, `W_c = φ(t_x) φ(t_y) φ(t_z)`
/// with `φ = fade` or `1 − fade` per axis, so by Leibniz `Dᵏₑ n = Σ_c g_c · u_c` with
/// `u_c = Σ_{|α| = k} (k! / α!) eᵅ v_{c,α}`, `v_{c,α} = ∂ᵅ (W_c (t − c))` componentwise:
/// component `a` is `ψ(t_a) Π_{b ≠ a} φ^{(α_b)}(t_b)` with `ψ = (d/dt)^{α_a} [φ(t)(t − c_a)]`,
/// a product of one-variable polynomials of different variables. The hash may give each corner
/// any of the 12 edge gradients, so the worst case over seeds is `F(t, e) = Σ_c s₂(u_c)`
/// (`s₂`: the sum of the two largest absolute components). F is invariant under the cube's
/// symmetries acting on `t` and `e` together, and under `t ↦ 1 − t` (all axes, with
/// `e ↦ −e`, under which `u_c` only changes sign), so it suffices to cover
/// `t ∈ [0, ½] × [0, 1]²` and `e ∝ (1, y, z)` with `0 ≤ z ≤ y ≤ 1`.
///
/// On a box, each `v_{c,α}` component's range is the product of its factors' ranges (exact
/// for independent variables, from [`RangeTable`]), `eᵅ` ranges from the monotonicity of
/// `e(y, z)`; interval sums give each `u_c` component a range, hence a bound on `F`. Boxes
/// not proved are halved along their widest side (direction sides count `weight` times).
/// f64 rounding (relative 1e-16) is far below the margins the constants keep.
fn prove_derivative_bound(k: usize, target: f64, weight: f64) -> u64 {
    let fade = [0.0, 0.0, 0.0, 10.0, -15.0, 6.0];
    let phi = [poly::add(&[1.0], &poly::scale(&fade, -1.0)), fade.to_vec()];
    // Tables of φ^{(j)} and ψ_j for both corner sides, j = 0..=3.
    let mut phi_tables: Vec<Vec<RangeTable>> = Vec::new();
    let mut psi_tables: Vec<Vec<RangeTable>> = Vec::new();
    for (side, phi) in phi.iter().enumerate() {
        let mut derivs = vec![phi.clone()];
        for j in 1..4 {
            derivs.push(poly::derivative(&derivs[j - 1]));
        }
        let line = [-(side as f64), 1.0];
        phi_tables.push(derivs.iter().map(|p| RangeTable::new(p)).collect());
        psi_tables.push(
            (0..4)
                .map(|j| {
                    let mut psi = poly::mul(&derivs[j], &line);
                    if j > 0 {
                        psi = poly::add(&psi, &poly::scale(&derivs[j - 1], j as f64));
                    }
                    RangeTable::new(&psi)
                })
                .collect(),
        );
    }
    let factorial = |n: usize| (1..=n).product::<usize>() as f64;
    let mut alphas = Vec::new();
    for a0 in 0..=k {
        for a1 in 0..=k - a0 {
            let a = [a0, a1, k - a0 - a1];
            alphas.push((
                a,
                factorial(k) / (factorial(a0) * factorial(a1) * factorial(a[2])),
            ));
        }
    }
    let interval = |(level, index): (usize, usize)| {
        let w = 1.0 / (1u64 << level) as f64;
        [index as f64 * w, (index + 1) as f64 * w]
    };
    // A box: dyadic intervals for t_x, t_y, t_z, y, z.
    let bound = |b: &[(usize, usize); 5]| -> f64 {
        let (y, z) = (interval(b[3]), interval(b[4]));
        let len = |y: f64, z: f64| (1.0 + y * y + z * z).sqrt();
        let e = [
            [1.0 / len(y[1], z[1]), 1.0 / len(y[0], z[0])],
            [y[0] / len(y[0], z[1]), y[1] / len(y[1], z[0])],
            [z[0] / len(y[1], z[0]), z[1] / len(y[0], z[1])],
        ];
        let ranges = |tables: &Vec<Vec<RangeTable>>| -> [[[[f64; 2]; 4]; 2]; 3] {
            std::array::from_fn(|a| {
                std::array::from_fn(|side| std::array::from_fn(|j| tables[side][j].range(b[a])))
            })
        };
        let (phis, psis) = (ranges(&phi_tables), ranges(&psi_tables));
        let monomials: Vec<[f64; 2]> = alphas
            .iter()
            .map(|(a, coef)| {
                let mut m = [*coef, *coef];
                for axis in 0..3 {
                    for _ in 0..a[axis] {
                        m = [m[0] * e[axis][0], m[1] * e[axis][1]];
                    }
                }
                m
            })
            .collect();
        let mut total = 0.0;
        for c in 0..8 {
            let s = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
            let mut u = [[0.0f64; 2]; 3];
            for ((a, _), m) in alphas.iter().zip(&monomials) {
                let p = [0, 1, 2].map(|axis| phis[axis][s[axis]][a[axis]]);
                let v = [
                    interval_mul(psis[0][s[0]][a[0]], interval_mul(p[1], p[2])),
                    interval_mul(psis[1][s[1]][a[1]], interval_mul(p[0], p[2])),
                    interval_mul(psis[2][s[2]][a[2]], interval_mul(p[0], p[1])),
                ];
                for (u, v) in u.iter_mut().zip(v) {
                    // v times the non-negative [m0, m1].
                    u[0] += if v[0] >= 0.0 {
                        v[0] * m[0]
                    } else {
                        v[0] * m[1]
                    };
                    u[1] += if v[1] >= 0.0 {
                        v[1] * m[1]
                    } else {
                        v[1] * m[0]
                    };
                }
            }
            let mut mag = u.map(|u| u[0].abs().max(u[1].abs()));
            mag.sort_by(f64::total_cmp);
            total += mag[1] + mag[2];
        }
        total
    };
    let mut stack = vec![[(1, 0), (0, 0), (0, 0), (0, 0), (0, 0)]];
    let mut boxes = 0u64;
    while let Some(b) = stack.pop() {
        if interval(b[4])[0] > interval(b[3])[1] {
            continue; // z > y throughout
        }
        boxes += 1;
        let f = bound(&b);
        if f <= target {
            continue;
        }
        let width = |d: usize| {
            let [lo, hi] = interval(b[d]);
            (hi - lo) * if d >= 3 { weight } else { 1.0 }
        };
        // The widest side, the first of equals (`max_by` keeps the last).
        let d = (0..5)
            .rev()
            .max_by(|&i, &j| width(i).total_cmp(&width(j)))
            .unwrap();
        let (level, index) = b[d];
        assert!(
            level < 24,
            "could not prove |D^{k} perlin| <= {target} on {:?} (bound {f})",
            b.map(interval)
        );
        for half in 0..2 {
            let mut c = b;
            c[d] = (level + 1, 2 * index + half);
            stack.push(c);
        }
    }
    boxes
}

/// `F(t, e)` of [`prove_derivative_bound`] at a point, in f64: the largest `|Dᵏₑ perlin|` at
/// cell coordinates `t` over all choices of the corner gradients.
fn worst_derivative(k: usize, t: [f64; 3], e: [f64; 3]) -> f64 {
    let fade = |j: usize, t: f64| match j {
        0 => t * t * t * (t * (t * 6.0 - 15.0) + 10.0),
        1 => 30.0 * t * t * (t - 1.0) * (t - 1.0),
        2 => 60.0 * t * (2.0 * t * t - 3.0 * t + 1.0),
        _ => 60.0 * (6.0 * t * t - 6.0 * t + 1.0),
    };
    let phi = |side: usize, j: usize, t: f64| match (side, j) {
        (1, _) => fade(j, t),
        (_, 0) => 1.0 - fade(0, t),
        _ => -fade(j, t),
    };
    // Dᵐₑ W_c for m = k - 1, k by the multinomial expansion.
    let dw = |s: [usize; 3], m: usize| {
        let mut sum = 0.0;
        for a0 in 0..=m {
            for a1 in 0..=m - a0 {
                let a = [a0, a1, m - a0 - a1];
                let f = |n: usize| (1..=n).product::<usize>() as f64;
                let coef = f(m) / (f(a[0]) * f(a[1]) * f(a[2]));
                sum += coef
                    * (0..3)
                        .map(|i| phi(s[i], a[i], t[i]) * e[i].powi(a[i] as i32))
                        .product::<f64>();
            }
        }
        sum
    };
    let mut total = 0.0;
    for c in 0..8 {
        let s = [c & 1, (c >> 1) & 1, (c >> 2) & 1];
        let (wk, wk1) = (dw(s, k), dw(s, k - 1));
        let mut u = [0, 1, 2].map(|i| (wk * (t[i] - s[i] as f64) + k as f64 * wk1 * e[i]).abs());
        u.sort_by(f64::total_cmp);
        total += u[1] + u[2];
    }
    total
}

#[test]
fn perlin_derivative_bounds_are_proved_by_branch_and_bound() {
    // The constants as proved (f32 → f64 is exact).
    for (k, bound, weight) in [
        (1, PERLIN_LIPSCHITZ as f64, 1.0),
        (2, PERLIN_HESSIAN as f64, 0.5),
        (3, PERLIN_THIRD as f64, 1.0),
    ] {
        let boxes = prove_derivative_bound(k, bound, weight);
        println!("|D^{k} perlin| <= {bound}: {boxes} boxes");
    }
    // And they are honest: the worst cases get within 4%, 25% and 4% of them (at the cell
    // centre along an axis; inside along a near-diagonal; on a face along the face normal).
    let e = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    let l = worst_derivative(1, [0.5; 3], [1.0, 0.0, 0.0]);
    let h = worst_derivative(2, [0.6008, 0.5, 0.6008], e([-0.5816, 0.5687, 0.5816]));
    let t = worst_derivative(3, [0.5, 0.0, 0.5449], [0.0, 1.0, 0.0]);
    assert!(
        (l - 3.75).abs() < 1e-9 && l > 0.96 * PERLIN_LIPSCHITZ as f64,
        "{l}"
    );
    assert!(h > 14.46 && h > 0.8 * PERLIN_HESSIAN as f64, "{h}");
    assert!(t > 150.6 && t > 0.96 * PERLIN_THIRD as f64, "{t}");
}

#[test]
fn noise_derivatives_stay_within_their_bounds() {
    // The real noise, seeds and points at random: gradient length, Hessian spectral norm
    // (largest |eᵀ H e| over sampled directions) and third directional derivatives from
    // differences of the Hessian inside a cell.
    let mut rng = Rng(13);
    let (mut grad, mut hess, mut third) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..20_000 {
        let p = rng.vec3(-30.0, 30.0).as_dvec3();
        let seed = i as u32 % 17;
        let jet = perlin_jet(p, seed);
        grad = grad.max(jet.gradient.length());
        let dir = rng.vec3(-1.0, 1.0).as_dvec3().normalize_or(DVec3::X);
        let quad = |h: &[[f64; 3]; 3], e: DVec3| {
            let he = DVec3::new(
                h[0][0] * e.x + h[0][1] * e.y + h[0][2] * e.z,
                h[1][0] * e.x + h[1][1] * e.y + h[1][2] * e.z,
                h[2][0] * e.x + h[2][1] * e.y + h[2][2] * e.z,
            );
            e.dot(he)
        };
        hess = hess.max(quad(&jet.hessian, dir).abs());
        let step = 1e-4;
        let (a, b) = (p + dir * step, p - dir * step);
        if a.floor() == b.floor() {
            let d3 = (quad(&perlin_jet(a, seed).hessian, dir)
                - quad(&perlin_jet(b, seed).hessian, dir))
                / (2.0 * step);
            third = third.max(d3.abs());
        }
    }
    assert!(grad <= PERLIN_LIPSCHITZ as f64 && grad > 1.5, "{grad}");
    assert!(hess <= PERLIN_HESSIAN as f64 && hess > 4.0, "{hess}");
    assert!(third <= PERLIN_THIRD as f64 && third > 20.0, "{third}");
    println!("sampled maxima: gradient {grad}, hessian {hess}, third {third}");
}

#[test]
fn perlin_stays_within_its_bounds_and_is_not_degenerate() {
    let mut rng = Rng(3);
    let (mut max, mut max_slope) = (0.0f32, 0.0f32);
    for i in 0..200_000 {
        let p = rng.vec3(-100.0, 100.0);
        let seed = i as u32 % 97;
        let n = perlin(p, seed);
        assert!(n.abs() <= PERLIN_BOUND, "perlin({p}, {seed}) = {n}");
        max = max.max(n.abs());
        let dir = rng.vec3(-1.0, 1.0).normalize_or(Vec3::X);
        let slope = (perlin(p + dir * 1e-3, seed) - n).abs() / 1e-3;
        max_slope = max_slope.max(slope);
    }
    assert!(max > 0.75, "noise never gets large: {max}");
    assert!(max_slope <= PERLIN_LIPSCHITZ, "slope {max_slope}");
    assert!(max_slope > 1.0, "noise is nearly flat: {max_slope}");
    // Zero on lattice points, and seeds matter.
    assert_eq!(perlin(Vec3::new(3.0, -2.0, 7.0), 5), 0.0);
    let p = Vec3::new(0.3, 0.6, 0.2);
    assert_ne!(perlin(p, 1), perlin(p, 2));
}

#[test]
fn perlin_jet_is_the_noise_with_its_derivatives() {
    let mut rng = Rng(12);
    let (mut max_err, mut max_grad, mut max_hess) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..100_000 {
        let p = rng.vec3(-50.0, 50.0);
        let seed = i as u32 % 31;
        let q = p.as_dvec3();
        let jet = perlin_jet(q, seed);
        // The f32 evaluation differs by rounding only.
        max_err = max_err.max((jet.value - perlin(p, seed) as f64).abs());
        // Central differences of the value and of the gradient.
        let h = 1e-5;
        for k in 0..3 {
            let e = DVec3::AXES[k] * h;
            let (a, b) = (perlin_jet(q + e, seed), perlin_jet(q - e, seed));
            let dv = (a.value - b.value) / (2.0 * h);
            max_grad = max_grad.max((dv - jet.gradient[k]).abs());
            for j in 0..3 {
                let dg = (a.gradient[j] - b.gradient[j]) / (2.0 * h);
                max_hess = max_hess.max((dg - jet.hessian[k][j]).abs());
            }
        }
    }
    assert!(
        max_err < 2e-6,
        "f32 perlin strays {max_err} from the exact value"
    );
    assert!(max_grad < 1e-6 && max_hess < 1e-3, "{max_grad} {max_hess}");
    println!("f32 rounding {max_err:e}, gradient {max_grad:e}, hessian {max_hess:e}");
}

fn fbm(seed: u32) -> Fbm {
    Fbm {
        amplitude: 0.4,
        frequency: 1.5,
        octaves: 6,
        lacunarity: 2.0,
        gain: 0.5,
        seed,
    }
}

#[test]
fn fbm_is_deterministic_continuous_and_seeded() {
    let (a, b) = (fbm(7), fbm(8));
    let mut rng = Rng(4);
    let (mut seed_diff, mut sum, mut sum_sq) = (0.0f32, 0.0f32, 0.0f32);
    let samples = 5000;
    // Lipschitz constant of the sum: Σ |amplitude gainⁱ| |frequency lacunarityⁱ| PERLIN_LIPSCHITZ.
    let lipschitz = 0.4 * 1.5 * 6.0 * PERLIN_LIPSCHITZ;
    for _ in 0..samples {
        let p = rng.vec3(-10.0, 10.0);
        let h = a.height(&at(p));
        assert_eq!(h, fbm(7).height(&at(p)), "not deterministic");
        let q = p + rng.vec3(-1e-4, 1e-4);
        let diff = (a.height(&at(q)) - h).abs();
        assert!(
            diff <= lipschitz * p.distance(q) + 1e-5,
            "jump {diff} over {}",
            p.distance(q)
        );
        seed_diff += (b.height(&at(p)) - h).abs();
        sum += h;
        sum_sq += h * h;
    }
    let n = samples as f32;
    let std_dev = (sum_sq / n - (sum / n).powi(2)).sqrt();
    assert!(std_dev > 0.05, "fbm barely varies: σ = {std_dev}");
    assert!(
        seed_diff / n > 0.05,
        "seeds 7 and 8 give nearly the same noise"
    );
    // No lattice artefact: integer points are not all zero.
    let at_integers: f32 = (0..20)
        .map(|i| a.height(&at(Vec3::splat(i as f32 / 1.5))).abs())
        .sum();
    assert!(at_integers > 0.1, "{at_integers}");
    assert_eq!(Fbm { octaves: 0, ..a }.height(&at(Vec3::ONE)), 0.0);
}

#[test]
fn fbm_bounds_are_conservative_and_tighter_on_small_triangles() {
    for d in [
        fbm(1),
        Fbm {
            amplitude: -1.0,
            frequency: 0.2,
            octaves: 3,
            lacunarity: 3.0,
            gain: 0.7,
            seed: 9,
        },
        Fbm {
            amplitude: 0.1,
            frequency: 20.0,
            octaves: 10,
            lacunarity: 1.9,
            gain: -0.6,
            seed: 2,
        },
    ] {
        assert_conservative("fbm", &d, 0.1);
    }
    // Stress the Lipschitz side: one octave, many triangles small enough for it to be the
    // active bound, checked at their vertices (the farthest points from the centroid).
    let one = Fbm {
        amplitude: 1.0,
        frequency: 1.0,
        octaves: 1,
        lacunarity: 2.0,
        gain: 0.5,
        seed: 4,
    };
    let mut rng = Rng(11);
    for prim in 0..20_000 {
        let t = triangle(&mut rng, prim, 20.0, 0.02, 0.0);
        let [lo, hi] = one.bounds(&t);
        assert!(
            hi - lo < 2.0 * PERLIN_BOUND,
            "the Lipschitz bound should be active"
        );
        for bary in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            rng.bary(),
        ] {
            let h = one.height(&point(&t, bary));
            assert!(
                lo <= h && h <= hi,
                "{h} outside [{lo}, {hi}] at {bary:?} of {t:?}"
            );
        }
    }
    // The global bound: Σ |amplitude gainⁱ| PERLIN_BOUND.
    let d = fbm(1);
    let global = 0.4 * (1.0 + 0.5 + 0.25 + 0.125 + 0.0625 + 0.03125) * PERLIN_BOUND;
    let big = BaseTriangle {
        prim: 0,
        positions: [Vec3::ZERO, Vec3::X * 10.0, Vec3::Y * 10.0],
        uvs: [Vec2::ZERO; 3],
    };
    let [lo, hi] = d.bounds(&big);
    assert!(
        (lo + global).abs() < 1e-4 && (hi - global).abs() < 1e-4,
        "[{lo}, {hi}] vs {global}"
    );
    // A tiny triangle is bounded much more tightly than the global range, by the Lipschitz bound.
    let c = Vec3::new(0.37, 1.21, -0.55);
    let tiny = BaseTriangle {
        prim: 0,
        positions: [c, c + Vec3::X * 1e-4, c + Vec3::Y * 1e-4],
        uvs: [Vec2::ZERO; 3],
    };
    let [lo, hi] = d.bounds(&tiny);
    assert!(hi - lo < 0.02 * 2.0 * global, "[{lo}, {hi}]");
    let h = d.height(&at(c));
    assert!(lo <= h && h <= hi);
}

/// Sub-triangle `cell` of the grid of resolution `n` over base triangle `t`, its corners
/// interpolated in f32 from the base vertices (as the mesh does), and the corners' barycentric
/// coordinates in the base triangle.
fn sub_triangle(t: &BaseTriangle, n: u32, cell: u32) -> (BaseTriangle, [[f32; 3]; 3]) {
    let c = microwalk::grid::Cell::from_index(cell, n);
    let corners = c.vertices().map(|g| g.map(|x| x as f32 / n as f32));
    let sub = BaseTriangle {
        prim: t.prim,
        positions: corners.map(|b| point(t, b).position),
        uvs: corners.map(|b| point(t, b).uv),
    };
    (sub, corners)
}

#[test]
fn fbm_bounds_hold_and_are_tight_on_sub_triangles() {
    let terrain = Fbm::TERRAIN;
    let odd = Fbm {
        amplitude: -0.3,
        frequency: 7.0,
        octaves: 7,
        lacunarity: 1.9,
        gain: -0.6,
        seed: 21,
    };
    let mut rng = Rng(15);
    for d in [terrain, odd, fbm(5)] {
        let (mut bound_width, mut sampled_width) = (0.0f64, 0.0f64);
        for prim in 0..60 {
            let t = triangle(&mut rng, prim, 3.0, 0.08, 0.1);
            for n in [1, 2, 4, 8, 16, 64, 256] {
                let cell = (rng.next_u64() % (n * n) as u64) as u32;
                let (sub, corners) = sub_triangle(&t, n, cell);
                let [lo, hi] = d.bounds(&sub);
                let (mut s_lo, mut s_hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for k in 0..60 {
                    // Corners, edge points and inside points, as blends of the base vertices.
                    let w = match k {
                        0..3 => {
                            let mut w = [0.0; 3];
                            w[k] = 1.0;
                            w
                        }
                        _ => rng.bary(),
                    };
                    let b = [0, 1, 2].map(|j| (0..3).map(|i| w[i] * corners[i][j]).sum::<f32>());
                    let h = d.height(&point(&t, b));
                    assert!(
                        lo <= h && h <= hi,
                        "{h} outside [{lo}, {hi}] on cell {cell} of {n} of {t:?}"
                    );
                    s_lo = s_lo.min(h);
                    s_hi = s_hi.max(h);
                }
                if n >= 16 {
                    bound_width += (hi - lo) as f64;
                    sampled_width += (s_hi - s_lo) as f64;
                }
            }
        }
        // On small sub-triangles (relative to the noise's finest wavelength) the bounds are
        // close to the sampled range.
        let ratio = bound_width / sampled_width;
        println!("{d:?}: bounds {ratio:.3} times the sampled range");
        if d == terrain {
            assert!(ratio < 1.6, "{d:?}: bounds {ratio} times the sampled range");
        }
    }
}

#[test]
fn fbm_bounds_survive_degenerate_and_far_triangles() {
    let d = fbm(6);
    let p = Vec3::new(0.3, -0.7, 0.2);
    let q = Vec3::new(0.31, -0.69, 0.2);
    for (positions, far) in [
        ([p, p, p], false),
        ([p, q, q], false),
        ([p, (p + q) * 0.5, q], false),
        ([p * 1e6, p * 1e6 + Vec3::X, p * 1e6 + Vec3::Y], true),
        ([p * 1e9, q * 1e9, p * 1e9 + Vec3::Z], true),
    ] {
        let t = BaseTriangle {
            prim: 0,
            positions,
            uvs: [Vec2::ZERO; 3],
        };
        let [lo, hi] = d.bounds(&t);
        assert!(lo.is_finite() && hi.is_finite() && lo <= hi, "[{lo}, {hi}]");
        let mut rng = Rng(16);
        for _ in 0..200 {
            let h = d.height(&point(&t, rng.bary()));
            assert!(
                lo <= h && h <= hi,
                "{h} outside [{lo}, {hi}] on {positions:?}"
            );
        }
        if !far {
            assert!(hi - lo < 0.2, "[{lo}, {hi}] on a tiny triangle");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// HeightMap
// ---------------------------------------------------------------------------------------------

/// A 3 x 2 map, rows top first: top row 0, 100, 200; bottom row 1000, 3000, 5000.
fn small_map(amplitude: f32, offset: f32) -> HeightMap {
    HeightMap::from_luma16(3, 2, vec![0, 100, 200, 1000, 3000, 5000], amplitude, offset).unwrap()
}

#[test]
fn height_map_is_bilinear_with_v_up_and_clamped_edges() {
    let m = small_map(65535.0, 0.0); // heights equal the 16-bit texel values
    assert_eq!(m.dimensions(), (3, 2));
    let h = |u: f32, v: f32| m.height(&at_uv(u, v));
    let close = |a: f32, b: f32| (a - b).abs() < 1e-2;
    // Texel centres: u = (i + ½)/3, v = (j + ½)/2 with j counted from the bottom row.
    for (i, bottom, top) in [(0, 1000.0, 0.0), (1, 3000.0, 100.0), (2, 5000.0, 200.0)] {
        let u = (i as f32 + 0.5) / 3.0;
        assert!(close(h(u, 0.25), bottom), "{} vs {bottom}", h(u, 0.25));
        assert!(close(h(u, 0.75), top), "{} vs {top}", h(u, 0.75));
        // Halfway between the rows.
        assert!(close(h(u, 0.5), (bottom + top) / 2.0));
    }
    // Halfway between columns, and the centre of four texels.
    assert!(close(h(1.0 / 3.0, 0.25), 2000.0));
    assert!(close(
        h(1.0 / 3.0, 0.5),
        (1000.0 + 3000.0 + 0.0 + 100.0) / 4.0
    ));
    // A quarter of the way: bilinear, not nearest.
    assert!(close(h(0.25, 0.25), 1000.0 + 0.25 * 2000.0));
    // Clamp-to-edge: beyond the border centres the border value holds; nothing wraps.
    assert!(close(h(-3.0, 0.25), 1000.0) && close(h(0.01, 0.25), 1000.0));
    assert!(close(h(5.0, -1.0), 5000.0) && close(h(0.99, 0.9), 200.0));
    assert!(
        close(h(f32::NAN, f32::NAN), 1000.0),
        "NaN uv samples the first texel"
    );
    // Amplitude and offset: offset + amplitude · t / 65535.
    let scaled = small_map(2.0, -1.0);
    assert!(
        (scaled.height(&at_uv(1.0 / 6.0, 0.25)) - (-1.0 + 2.0 * 1000.0 / 65535.0)).abs() < 1e-6
    );
}

#[test]
fn height_map_bounds_cover_the_bilinear_footprint() {
    let m = small_map(1.0, 0.5);
    let t = |a: [f32; 2], b: [f32; 2], c: [f32; 2]| BaseTriangle {
        prim: 0,
        positions: [Vec3::ZERO, Vec3::X, Vec3::Y],
        uvs: [Vec2::from(a), Vec2::from(b), Vec2::from(c)],
    };
    let s = |v: u16| 0.5 + v as f32 / 65535.0;
    // Inside the bottom-left quarter of the bottom-left texel: clamped, only that texel.
    let [lo, hi] = m.bounds(&t([0.0, 0.0], [0.1, 0.0], [0.0, 0.1]));
    assert_eq!([lo, hi], [s(1000), s(1000)]);
    // Between the centres of the left two columns in the bottom half: texels 1000 and 3000.
    let [lo, hi] = m.bounds(&t([0.2, 0.1], [0.3, 0.1], [0.2, 0.2]));
    assert_eq!([lo, hi], [s(1000), s(3000)]);
    // Everything.
    assert_eq!(
        m.bounds(&t([-1.0, -1.0], [2.0, 0.0], [0.0, 2.0])),
        [s(0), s(5000)]
    );
    // Negative amplitude flips the bounds.
    let neg = small_map(-1.0, 0.0);
    let [lo, hi] = neg.bounds(&t([-1.0, -1.0], [2.0, 0.0], [0.0, 2.0]));
    assert_eq!([lo, hi], [-5000.0 / 65535.0, 0.0]);
}

#[test]
fn height_map_bounds_are_conservative_on_a_random_texture() {
    let mut rng = Rng(5);
    let (w, h) = (37, 23);
    let texels: Vec<u16> = (0..w * h).map(|_| rng.next_u64() as u16).collect();
    for (amplitude, offset) in [(0.3, 0.1), (-2.0, 1.0)] {
        let m = HeightMap::from_luma16(w, h, texels.clone(), amplitude, offset).unwrap();
        let mean = assert_conservative("height map", &m, 0.01);
        // Triangles spanning ~a texel see a few texels, not the whole texture's range.
        assert!(mean < 0.9 * amplitude.abs(), "mean bound width {mean}");
    }
    let bytes: Vec<u8> = (0..w * h).map(|_| rng.next_u64() as u8).collect();
    let m = HeightMap::from_luma8(w, h, &bytes, 1.0, 0.0).unwrap();
    assert_conservative("8-bit height map", &m, 0.3);
}

#[test]
fn height_map_pyramid_ranges_equal_a_scan() {
    let mut rng = Rng(14);
    for (w, h) in [
        (1, 1),
        (1, 9),
        (13, 1),
        (2, 2),
        (37, 23),
        (64, 64),
        (100, 3),
        (129, 65),
    ] {
        // Random texels, and a smooth ramp (its extremes lie on the rectangles' borders).
        let random: Vec<u16> = (0..w * h).map(|_| rng.next_u64() as u16).collect();
        let ramp: Vec<u16> = (0..w * h)
            .map(|k| ((k % w) * 300 + (k / w) * 7) as u16)
            .collect();
        for texels in [random, ramp] {
            let m = HeightMap::from_luma16(w, h, texels.clone(), 1.0, 0.0).unwrap();
            // Rows are counted from the bottom; the texels are given top row first.
            let at = |i: usize, j: usize| texels[(h as usize - 1 - j) * w as usize + i];
            for _ in 0..300 {
                let mut pick = |n: u32| {
                    let (a, b) = (rng.next_u64() % n as u64, rng.next_u64() % n as u64);
                    (a.min(b) as usize, a.max(b) as usize)
                };
                let ((i0, i1), (j0, j1)) = (pick(w), pick(h));
                let mut scan = [u16::MAX, 0];
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        scan = [scan[0].min(at(i, j)), scan[1].max(at(i, j))];
                    }
                }
                assert_eq!(
                    m.texel_range(i0, i1, j0, j1),
                    scan,
                    "{w}x{h} [{i0},{i1}]x[{j0},{j1}]"
                );
            }
            let whole = m.texel_range(0, w as usize - 1, 0, h as usize - 1);
            assert_eq!(
                whole,
                [*texels.iter().min().unwrap(), *texels.iter().max().unwrap()]
            );
        }
    }
}

#[test]
fn height_map_from_texels_rejects_bad_input() {
    let msg = |r: microwalk::Result<HeightMap>| r.unwrap_err().to_string();
    assert!(msg(HeightMap::from_luma16(0, 4, vec![], 1.0, 0.0)).contains("zero size"));
    assert!(msg(HeightMap::from_luma16(2, 2, vec![0; 3], 1.0, 0.0)).contains("got 3"));
    assert!(msg(HeightMap::from_luma8(2, 2, &[0; 5], 1.0, 0.0)).contains("got 5"));
    assert!(msg(HeightMap::from_luma8(1, 1, &[0], f32::NAN, 0.0)).contains("finite"));
}

/// A fresh, empty directory for one test's files.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "microwalk-displacement-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn png_height_maps_read_back_at_8_and_16_bits() {
    let dir = temp_dir("png");
    // 2 x 2, top row first.
    let path16 = dir.join("h16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 2, vec![0u16, 65535, 1234, 40000])
        .unwrap()
        .save(&path16)
        .unwrap();
    let m = HeightMap::open(&path16, 2.0, 1.0).unwrap();
    assert_eq!(m.dimensions(), (2, 2));
    let h = |m: &HeightMap, u: f32, v: f32| m.height(&at_uv(u, v));
    assert_eq!(h(&m, 0.25, 0.75), 1.0); // top left: 0
    assert!((h(&m, 0.75, 0.75) - 3.0).abs() < 1e-6); // top right: 65535
    assert!((h(&m, 0.25, 0.25) - (1.0 + 2.0 * 1234.0 / 65535.0)).abs() < 1e-6); // bottom left
    assert!((h(&m, 0.75, 0.25) - (1.0 + 2.0 * 40000.0 / 65535.0)).abs() < 1e-6);

    let path8 = dir.join("h8.png");
    image::GrayImage::from_raw(2, 1, vec![51u8, 255])
        .unwrap()
        .save(&path8)
        .unwrap();
    let m = HeightMap::open(&path8, 1.0, 0.0).unwrap();
    assert!((h(&m, 0.25, 0.5) - 0.2).abs() < 1e-6); // 51 / 255
    assert!((h(&m, 0.75, 0.5) - 1.0).abs() < 1e-6);
    assert!((h(&m, 0.5, 0.5) - 0.6).abs() < 1e-6);

    // Grayscale with alpha: alpha is ignored.
    let path_la = dir.join("la.png");
    image::ImageBuffer::<image::LumaA<u8>, _>::from_raw(1, 1, vec![102u8, 7])
        .unwrap()
        .save(&path_la)
        .unwrap();
    let m = HeightMap::open(&path_la, 1.0, 0.0).unwrap();
    assert!((h(&m, 0.5, 0.5) - 0.4).abs() < 1e-6);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unusable_height_map_files_give_errors_naming_path_and_problem() {
    let dir = temp_dir("errors");
    let rgb = dir.join("colour.png");
    image::RgbImage::from_raw(1, 1, vec![1, 2, 3])
        .unwrap()
        .save(&rgb)
        .unwrap();
    let err = HeightMap::open(&rgb, 1.0, 0.0).unwrap_err();
    assert!(
        matches!(&err, Error::HeightMap { path, .. } if *path == rgb),
        "{err:?}"
    );
    let text = err.to_string();
    assert!(
        text.contains("colour.png") && text.contains("grayscale") && text.contains("Rgb8"),
        "{text}"
    );

    let missing = dir.join("missing.png");
    let text = HeightMap::open(&missing, 1.0, 0.0).unwrap_err().to_string();
    assert!(
        text.contains("missing.png") && text.contains("cannot read"),
        "{text}"
    );

    let garbage = dir.join("garbage.png");
    std::fs::write(&garbage, b"this is not an image at all").unwrap();
    let text = HeightMap::open(&garbage, 1.0, 0.0).unwrap_err().to_string();
    assert!(
        text.contains("garbage.png") && text.contains("cannot decode"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn builtin_dispatches_to_its_displacement() {
    let mut rng = Rng(6);
    let sine = Sine {
        amplitude: 0.1,
        frequency: 3.0,
        axis: Vec3::Z,
    };
    let map = small_map(1.0, 0.0);
    for _ in 0..100 {
        let t = triangle(&mut rng, 0, 2.0, 0.3, 0.3);
        let p = point(&t, rng.bary());
        let check = |b: Builtin, h: f32, bounds: [f32; 2]| {
            assert_eq!(b.height(&p), h);
            assert_eq!(b.bounds(&t), bounds);
        };
        check(Builtin::Constant(Constant(0.5)), 0.5, [0.5, 0.5]);
        check(Builtin::Sine(sine), sine.height(&p), sine.bounds(&t));
        check(Builtin::Fbm(fbm(3)), fbm(3).height(&p), fbm(3).bounds(&t));
        check(
            Builtin::HeightMap(map.clone()),
            map.height(&p),
            map.bounds(&t),
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Looseness of the bounds on the built-in scenes
// ---------------------------------------------------------------------------------------------

/// The corner grid vertices of patch `index` (`0..p²`) of a grid of resolution `n`: cell
/// `index` of the grid at resolution `p`, scaled by `n / p` (as `microwalk::patch::Patch`).
fn patch_corners(index: u32, p: u32, n: u32) -> (microwalk::grid::Cell, [[i32; 3]; 3]) {
    let cell = microwalk::grid::Cell::from_index(index, p);
    let m = (n / p) as i32;
    (cell, cell.vertices().map(|v| v.map(|x| x * m)))
}

/// Whether grid vertex `g` lies in the patch with these corners (as `Patch::contains`).
fn patch_contains(upper: bool, c: &[[i32; 3]; 3], g: &[i32; 3]) -> bool {
    (0..3).all(|k| {
        if upper {
            g[k] <= c[0][k].max(c[1][k]).max(c[2][k])
        } else {
            g[k] >= c[0][k].min(c[1][k]).min(c[2][k])
        }
    })
}

/// The time this thread has spent on a CPU, in nanoseconds (Linux).
fn thread_cpu_ns() -> u64 {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap();
    stat.split_whitespace().next().unwrap().parse().unwrap()
}

/// Over the `p²` patches of every triangle of scene `name` at `N = 64`: the mean of the bound's
/// height range over the patch's diameter, the same for the range of the heights sampled at the
/// patch's grid vertices, and the mean times of one `bounds` and one `height` call in
/// nanoseconds.
fn looseness(name: &str, p: u32) -> (f64, f64, f64, f64) {
    use microwalk::mesh::DisplacedMesh;
    let n = 64;
    let spec = microwalk::lab::scenes::builtin(name).unwrap();
    let mesh = DisplacedMesh::new(spec.mesh, n, spec.displacement).unwrap();
    let d = mesh.displacement();
    let grid: Vec<[i32; 3]> = (0..=n as i32)
        .flat_map(|a| (0..=n as i32 - a).map(move |b| [a, b, n as i32 - a - b]))
        .collect();
    let (mut bound_sum, mut true_sum, mut count) = (0.0f64, 0.0f64, 0usize);
    let mut subs = Vec::new();
    let mut sampled = Vec::new();
    for prim in 0..mesh.triangle_count() as u32 {
        let heights: Vec<f32> = grid
            .iter()
            .map(|g| mesh.surface_vertex(prim, g).height)
            .collect();
        for index in 0..p * p {
            let (cell, corners) = patch_corners(index, p, n);
            let v = corners.map(|g| mesh.surface_vertex(prim, &g));
            subs.push(BaseTriangle {
                prim,
                positions: v.map(|v| v.base),
                uvs: v.map(|v| v.uv),
            });
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for (g, &h) in grid.iter().zip(&heights) {
                if patch_contains(cell.upper, &corners, g) {
                    lo = lo.min(h);
                    hi = hi.max(h);
                }
            }
            sampled.push((lo, hi));
        }
    }
    // On-CPU time of this thread (the machine may be shared), over at least half a second.
    let (start, wall) = (thread_cpu_ns(), std::time::Instant::now());
    let mut calls = 0;
    let mut bounds = Vec::new();
    while calls == 0 || wall.elapsed().as_secs_f64() < 0.5 {
        bounds = subs.iter().map(|t| d.bounds(t)).collect::<Vec<[f32; 2]>>();
        calls += subs.len();
    }
    let per_call = (thread_cpu_ns() - start) as f64 / calls as f64;
    // For scale: one height evaluation at each patch's first corner.
    let points: Vec<BasePoint> = subs.iter().map(|t| point(t, [1.0, 0.0, 0.0])).collect();
    let (start, wall) = (thread_cpu_ns(), std::time::Instant::now());
    let (mut calls, mut sum) = (0, 0.0);
    while calls == 0 || wall.elapsed().as_secs_f64() < 0.2 {
        sum += points.iter().map(|p| d.height(p)).sum::<f32>();
        calls += points.len();
    }
    let per_height = (thread_cpu_ns() - start) as f64 / calls as f64;
    assert!(sum.is_finite());
    for ((t, [blo, bhi]), (lo, hi)) in subs.iter().zip(bounds).zip(sampled) {
        let tri = mesh.info(t.prim).bounds;
        let (blo, bhi) = (blo.clamp(tri[0], tri[1]), bhi.clamp(tri[0], tri[1]));
        assert!(
            blo <= lo && hi <= bhi,
            "[{lo}, {hi}] outside [{blo}, {bhi}]"
        );
        let [a, b, c] = t.positions;
        let diameter = a.distance(b).max(b.distance(c)).max(c.distance(a)) as f64;
        bound_sum += (bhi - blo) as f64 / diameter;
        true_sum += (hi - lo) as f64 / diameter;
        count += 1;
    }
    (
        bound_sum / count as f64,
        true_sum / count as f64,
        per_call,
        per_height,
    )
}

/// The bounds contain every sampled height of every patch of the built-in scenes; prints how
/// loose they are and what they cost (`--nocapture`).
#[test]
fn bounds_contain_sampled_heights_on_builtin_scenes() {
    for name in ["terrain", "sphere", "triangle"] {
        for p in [1, 2, 4, 8] {
            let (bound, truth, ns, height_ns) = looseness(name, p);
            println!(
                "{name:8} P = {p}: bound range / diameter {bound:7.4}, sampled {truth:7.4}, \
                 ratio {:5.2}; {ns:4.0} ns per bounds call, {height_ns:3.0} per height",
                bound / truth
            );
        }
    }
}
