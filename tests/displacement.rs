//! The built-in displacements: values, determinism, continuity, conservative and reasonably
//! tight bounds, the height map's sampling conventions and its file loading and errors.

use std::path::PathBuf;

use glam::{Vec2, Vec3};
use microwalk::Error;
use microwalk::displacement::{
    BasePoint, BaseTriangle, Builtin, Constant, Displacement, Fbm, HeightMap, PERLIN_BOUND,
    PERLIN_LIPSCHITZ, Sine, perlin,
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
