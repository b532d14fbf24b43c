//! The shell: the bounding volume of one displaced triangle and where a ray crosses it.
//!
//! With the unnormalised normal blend, every displaced point lies on a segment
//! `P(w) + s n(w)`, `s ∈ [min, max]`, so the shell is bounded by two flat *caps* (the bottom
//! triangle at `Pᵢ + min nᵢ`, the top at `Pᵢ + max nᵢ`) and three *side patches*, exact bilinear
//! patches `p(u) + s n(u)` over the base edges. The walk starts where the ray (as a line) enters
//! the shell and stops where it leaves (Smits, Shirley & Stark 2000, "Initialization"); a ray can
//! be inside the shell over several intervals, which are walked in turn.

use glam::DVec3;

use crate::microtriangle::line_plane;

/// Where the ray line crosses the shell's boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// Ray parameter.
    pub t: f64,
    /// Barycentric position of the crossing in the base triangle.
    pub w: [f64; 3],
    /// Whether the ray enters the shell here (else it leaves).
    pub entering: bool,
    /// The side patch crossed: `Some(a)` for the patch over base edge `a -> a+1 (mod 3)`;
    /// `None` for a cap.
    pub side: Option<usize>,
    /// Outside the face, within `Shell::slack` of its edges: the ray passes the shell that
    /// close without (as far as double precision tells) entering it, and may still hit a
    /// microtriangle sticking out by rounding. Such crossings make intervals of their own (see
    /// `intervals`).
    pub near: bool,
}

/// The ray as the shell and the walk see it, in double precision.
#[derive(Debug, Clone, Copy)]
pub struct Line {
    /// Origin.
    pub o: DVec3,
    /// Direction.
    pub d: DVec3,
}

/// A triangle's shell: base vertices, unit vertex normals, height range and orientation.
#[derive(Debug, Clone, Copy)]
pub struct Shell {
    /// The base vertices.
    pub(crate) p: [DVec3; 3],
    /// The vertex normals (blends of unit ones for a patch's corners).
    pub(crate) n: [DVec3; 3],
    /// The height range's lower end.
    pub(crate) lo: f64,
    /// The height range's upper end.
    pub(crate) hi: f64,
    /// `+1` if the normals face along `Ng = (P1 - P0) x (P2 - P0)`, else `-1`.
    pub(crate) sigma: f64,
    /// How far (a distance) outside a face's edges a crossing still counts: microtriangle
    /// vertices are single-precision points, off the grid lines the sides are made of by
    /// rounding, so a ray passing that close outside the shell may still hit one of its
    /// microtriangles (see [`crate::mesh::TriangleInfo::slack`]).
    pub(crate) slack: f64,
}

/// Up to eight crossings: two caps, and each side patch at most twice.
#[derive(Debug, Clone, Copy)]
pub struct Crossings {
    pub(crate) list: [Crossing; 8],
    pub(crate) len: usize,
}

impl Crossings {
    fn push(&mut self, c: Crossing) {
        if self.len < self.list.len() {
            self.list[self.len] = c;
            self.len += 1;
        }
    }

    /// The crossings, in the order found.
    pub fn as_slice(&self) -> &[Crossing] {
        &self.list[..self.len]
    }
}

/// How far outside `[0, 1]` an edge or cap parameter may fall and still count, so that a ray
/// through a seam between two shell faces is seen by at least one of them.
const EDGE_TOL: f64 = 1e-9;

impl Shell {
    /// Every crossing of the ray line with the shell's boundary, sorted by `t`.
    pub fn crossings(&self, ray: &Line) -> Crossings {
        let blank = Crossing {
            t: 0.0,
            w: [0.0; 3],
            entering: false,
            side: None,
            near: false,
        };
        let mut out = Crossings {
            list: [blank; 8],
            len: 0,
        };
        for (s, outward) in [(self.lo, -1.0), (self.hi, 1.0)] {
            let c = [0, 1, 2].map(|i| self.p[i] + s * self.n[i]);
            if let Some(x) = cap_crossing(ray, &c, outward * self.sigma, self.slack) {
                out.push(x);
            }
        }
        for a in 0..3 {
            self.side_crossings(ray, a, &mut out);
        }
        out.list[..out.len].sort_by(|x, y| x.t.total_cmp(&y.t));
        out
    }

    /// Crossings with the side patch over edge `a -> b = a + 1`: the roots in `u` of
    /// `d · (n(u) x (o - p(u))) = c0 + c1 u + c2 u²`, where the ray meets the line
    /// `p(u) + s n(u)`, kept if `s` is within the shell's height range.
    fn side_crossings(&self, ray: &Line, a: usize, out: &mut Crossings) {
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        let (pa, e) = (self.p[a], self.p[b] - self.p[a]);
        let (na, m) = (self.n[a], self.n[b] - self.n[a]);
        let q = ray.o - pa;
        let c0 = ray.d.dot(na.cross(q));
        let c1 = ray.d.dot(m.cross(q) - na.cross(e));
        let c2 = -ray.d.dot(m.cross(e));
        let mut roots = [f64::NAN; 2];
        let scale = c0.abs().max(c1.abs());
        if c2.abs() <= 1e-12 * scale {
            if c1 != 0.0 {
                roots[0] = -c0 / c1;
            }
        } else {
            let disc = c1 * c1 - 4.0 * c2 * c0;
            if disc >= 0.0 {
                let qq = -0.5 * (c1 + c1.signum() * disc.sqrt());
                roots[0] = qq / c2;
                if qq != 0.0 {
                    roots[1] = c0 / qq;
                }
            }
        }
        let reach = self.slack;
        for u in roots {
            // Beyond the edge's ends (by distance along it), rounding can still put a
            // microtriangle there.
            let beyond = (-u).max(u - 1.0);
            let mut near = beyond > EDGE_TOL;
            if near && !(beyond * beyond * e.length_squared() <= reach * reach) {
                continue;
            }
            let u = u.clamp(0.0, 1.0);
            let (p, n) = (pa + u * e, na + u * m);
            // Closest approach of the ray line and the line p + s n (they meet at a root).
            let dn = ray.d.cross(n);
            let dn2 = dn.length_squared();
            if !(dn2 > 0.0) {
                continue;
            }
            let r = p - ray.o;
            let t = r.cross(n).dot(dn) / dn2;
            let s = r.cross(ray.d).dot(dn) / dn2;
            let slack = EDGE_TOL * (self.hi - self.lo).abs().max(1e-30);
            if !(s >= self.lo - slack && s <= self.hi + slack) {
                // Beyond the caps' edges: by distance along the normal.
                let beyond = (self.lo - s).max(s - self.hi);
                if !(beyond * beyond * n.length_squared() <= reach * reach) {
                    continue;
                }
                near = true;
            }
            let outward = self.sigma * (e + s * m).cross(n);
            let mut w = [0.0; 3];
            w[a] = 1.0 - u;
            w[b] = u;
            w[c] = 0.0;
            out.push(Crossing {
                t,
                w,
                entering: ray.d.dot(outward) < 0.0,
                side: Some(a),
                near,
            });
        }
    }
}

/// The crossing with a cap triangle `c`, whose outward normal is `orient * (c1-c0) x (c2-c0)`;
/// also within distance `reach` outside its edges.
fn cap_crossing(ray: &Line, c: &[DVec3; 3], orient: f64, reach: f64) -> Option<Crossing> {
    let (t, [w0, w1, w2]) = line_plane(ray.o, ray.d, *c)?;
    let near = !(w0 >= -EDGE_TOL && w1 >= -EDGE_TOL && w2 >= -EDGE_TOL);
    if near {
        // Weight `w_i` is minus the distance past the edge opposite vertex `i` over that
        // vertex's altitude `|e1 x e2| / |edge|`.
        let (e1, e2) = (c[1] - c[0], c[2] - c[0]);
        let area = e1.cross(e2).length();
        let edges = [c[2] - c[1], e2, e1];
        let near = [w0, w1, w2]
            .iter()
            .zip(edges)
            .all(|(&w, e)| w >= -EDGE_TOL || -w * area <= reach * e.length());
        if !near {
            return None;
        }
    }
    let clamp = |x: f64| x.max(0.0);
    let (w0, w1, w2) = (clamp(w0), clamp(w1), clamp(w2));
    let sum = w0 + w1 + w2;
    let outward = orient * (c[1] - c[0]).cross(c[2] - c[0]);
    Some(Crossing {
        t,
        w: [w0 / sum, w1 / sum, w2 / sum],
        entering: ray.d.dot(outward) < 0.0,
        side: None,
        near,
    })
}

/// The intervals `[entry, exit]` where the ray line is inside the shell, in order of `t`: each
/// entering crossing opens one and the next leaving crossing closes it; `None` as exit means
/// the walk runs until it leaves the triangle. Outside the shell, a run of consecutive
/// [`Crossing::near`] crossings (a near pass) is an interval from its first to its last, with
/// `entry.near` set; inside one, near crossings are passed over.
pub(crate) fn intervals(
    crossings: &Crossings,
) -> impl Iterator<Item = (Crossing, Option<Crossing>)> + '_ {
    let list = crossings.as_slice();
    let mut i = 0;
    std::iter::from_fn(move || {
        while i < list.len() && !list[i].entering || list.get(i).is_some_and(|x| x.near) {
            if list[i].near {
                let first = list[i];
                while i + 1 < list.len() && list[i + 1].near {
                    i += 1;
                }
                let last = list[i];
                i += 1;
                return Some((first, Some(last)));
            }
            i += 1;
        }
        if i >= list.len() {
            return None;
        }
        let entry = list[i];
        i += 1;
        // Coincident extra entries (a ray through a seam of two faces) and near passes stay in
        // this interval.
        while i < list.len() && (list[i].entering || list[i].near) {
            i += 1;
        }
        let exit = (i < list.len()).then(|| list[i]);
        i += 1;
        Some((entry, exit))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hull's slabs in SSE2 and AVX registers (where the processor has AVX) give what the
    /// scalar form gives, bit for bit, rays along a slab and infinite reciprocals included; and
    /// so do slabs kept in single precision ([`HullRay::slab_entries`]).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn hull_spans_in_sse2_and_avx_are_the_scalar_ones() {
        let avx = std::arch::is_x86_feature_detected!("avx");
        let mut r = crate::leaf::Rng(0x9e37_79b9_7f4a_7c15);
        let value = |r: &mut crate::leaf::Rng, scale: f64| {
            let x = r.signed() as f64 * scale;
            match (r.next() * 16.0) as u32 {
                0 => 0.0,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                _ => x,
            }
        };
        let (mut met, mut missed, mut slabs_met, mut regions_met) = (0, 0, 0, 0);
        for case in 0..20_000 {
            let scale = [1e-6, 1.0, 1e3, 1e12][case % 4];
            let finite = |r: &mut crate::leaf::Rng| r.signed() as f64 * scale;
            let corner = |r: &mut crate::leaf::Rng| Projected {
                p: std::array::from_fn(|_| finite(r)),
                m: std::array::from_fn(|_| finite(r) * 0.1),
            };
            let corners = [corner(&mut r), corner(&mut r), corner(&mut r)];
            let (a, b) = (r.signed(), r.signed());
            let bounds = [a.min(b), a.max(b)];
            let mut hull = HullRay {
                points: [[0.0; 4]; 3],
                normals: [[0.0; 4]; 3],
                origin: std::array::from_fn(|_| finite(&mut r)),
                inverse: [0.0; 4],
                origin_rel: std::array::from_fn(|_| finite(&mut r)),
                pad: std::array::from_fn(|_| (r.next() as f64) * scale * 1e-6),
                n: 1.0,
            };
            hull.inverse = std::array::from_fn(|_| value(&mut r, 1.0 / scale));
            if case % 7 == 0 {
                // The origin on a slab's face: a zero times an infinite reciprocal.
                hull.origin[0] = corners[0].p[0] + bounds[0] as f64 * corners[0].m[0];
            }
            let c = [&corners[0], &corners[1], &corners[2]];
            let bits = |s: Option<(f64, f64)>| s.map(|(a, b)| (a.to_bits(), b.to_bits()));
            // SAFETY: every x86-64 processor has SSE2.
            let sse2 = unsafe { hull.span_sse2(c, bounds) };
            let lanes = bits(hull.span_lanes(c, bounds));
            assert_eq!(bits(sse2), lanes, "{hull:?} {corners:?}");
            if avx {
                // SAFETY: the processor supports AVX.
                let avx = unsafe { hull.span_avx(c, bounds) };
                assert_eq!(bits(avx), lanes, "AVX: {hull:?} {corners:?}");
            }
            match sse2 {
                Some(_) => met += 1,
                None => missed += 1,
            }
            // Slabs kept in single precision, met from the origin relative to them.
            let slabs: [f32; 4 * SLAB_WORDS] = std::array::from_fn(|i| {
                let x = finite(&mut r) as f32;
                if i % SLAB_WORDS < 4 { x } else { x.abs() + x }
            });
            let range = if case % 2 == 0 {
                [-f64::MAX, f64::MAX]
            } else {
                [finite(&mut r).min(0.0), finite(&mut r).abs()]
            };
            let entries = |e: [Option<f64>; 4]| e.map(|e| e.map(f64::to_bits));
            let lanes = entries(hull.slab_entries_lanes(&slabs, range));
            if avx {
                // SAFETY: the processor supports AVX.
                let avx = unsafe { hull.slab_entries_avx(&slabs, range) };
                assert_eq!(entries(avx), lanes, "slabs, AVX: {hull:?} {slabs:?}");
            }
            slabs_met += lanes.iter().filter(|e| e.is_some()).count();
            // A region's corners projected in registers, as `project` projects them.
            hull.points = std::array::from_fn(|_| std::array::from_fn(|_| finite(&mut r)));
            hull.normals = std::array::from_fn(|_| std::array::from_fn(|_| finite(&mut r)));
            hull.n = (1 + (r.next() * 4096.0) as u32) as f64;
            let grid = |r: &mut crate::leaf::Rng| {
                let (i, j) = (r.next() as f64 * hull.n, r.next() as f64 * hull.n);
                let (i, j) = (i.min(hull.n - j) as i32, j as i32);
                [hull.n as i32 - i - j, i, j]
            };
            let region = [grid(&mut r), grid(&mut r), grid(&mut r)];
            let [a, b, c] = region.map(|g| hull.project(&g));
            let lanes = hull
                .span_lanes([&a, &b, &c], bounds)
                .and_then(|span| within(span, range));
            if avx {
                // SAFETY: the processor supports AVX.
                let avx = unsafe { hull.region_entry_avx(&region, bounds, range) };
                assert_eq!(
                    avx.map(f64::to_bits),
                    lanes.map(f64::to_bits),
                    "region, AVX"
                );
            }
            regions_met += usize::from(lanes.is_some());
        }
        assert!(met > 1000 && missed > 1000, "{met} {missed}");
        assert!(slabs_met > 1000 && slabs_met < 70_000, "{slabs_met}");
        assert!(regions_met > 500 && regions_met < 19_500, "{regions_met}");
    }

    fn crossing(t: f64, entering: bool, near: bool) -> Crossing {
        Crossing {
            t,
            w: [1.0 / 3.0; 3],
            entering,
            side: None,
            near,
        }
    }

    fn list(cs: &[Crossing]) -> Crossings {
        let mut out = Crossings {
            list: [crossing(0.0, false, false); 8],
            len: 0,
        };
        cs.iter().for_each(|&c| out.push(c));
        out
    }

    /// `(entry t, exit t, entry is a near pass)` of every interval.
    fn spans(cs: &[Crossing]) -> Vec<(f64, Option<f64>, bool)> {
        intervals(&list(cs))
            .map(|(a, b)| (a.t, b.map(|b| b.t), a.near))
            .collect()
    }

    #[test]
    fn entries_open_and_leaves_close_intervals() {
        let (i, o) = (true, false);
        let c = |t, e| crossing(t, e, false);
        assert_eq!(spans(&[c(1.0, i), c(2.0, o)]), [(1.0, Some(2.0), false)]);
        assert_eq!(
            spans(&[c(1.0, i), c(2.0, o), c(3.0, i), c(4.0, o)]),
            [(1.0, Some(2.0), false), (3.0, Some(4.0), false)]
        );
        // No exit: the walk runs until it leaves the triangle.
        assert_eq!(spans(&[c(1.0, i)]), [(1.0, None, false)]);
        // A leave before any entry opens nothing.
        assert_eq!(
            spans(&[c(0.5, o), c(1.0, i), c(2.0, o)]),
            [(1.0, Some(2.0), false)]
        );
        // Coincident entries (a ray through a seam of two faces) make one interval.
        assert_eq!(
            spans(&[c(1.0, i), c(1.0, i), c(2.0, o)]),
            [(1.0, Some(2.0), false)]
        );
        assert_eq!(spans(&[]), []);
    }

    #[test]
    fn near_passes_make_intervals_of_their_own_and_never_cut_real_ones() {
        let c = |t, e| crossing(t, e, false);
        let near = |t, e| crossing(t, e, true);
        // Outside: a run of near crossings is one interval, first to last.
        assert_eq!(
            spans(&[near(1.0, true), near(1.5, false)]),
            [(1.0, Some(1.5), true)]
        );
        assert_eq!(spans(&[near(1.0, false)]), [(1.0, Some(1.0), true)]);
        // Inside a real interval near crossings are passed over.
        assert_eq!(
            spans(&[
                c(1.0, true),
                near(1.5, false),
                near(1.6, true),
                c(2.0, false)
            ]),
            [(1.0, Some(2.0), false)]
        );
        // A near pass, then a real interval, then another near pass.
        assert_eq!(
            spans(&[
                near(0.5, true),
                near(0.6, false),
                c(1.0, true),
                c(2.0, false),
                near(3.0, true)
            ]),
            [
                (0.5, Some(0.6), true),
                (1.0, Some(2.0), false),
                (3.0, Some(3.0), true)
            ]
        );
    }

    /// A right prism (every normal the face normal): inside exactly where the point projects
    /// into the triangle and its height is within the range. Random lines: every point of a real
    /// interval is inside, every point outside all intervals is outside (away from the faces).
    #[test]
    fn intervals_of_a_prism_are_where_the_line_is_inside() {
        let p = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(0.5, 1.5, 0.0),
        ];
        let shell = Shell {
            p,
            n: [DVec3::Z; 3],
            lo: -0.25,
            hi: 0.5,
            sigma: 1.0,
            slack: 0.0,
        };
        // Signed distance inside the prism: positive inside, negative outside.
        let depth = |x: DVec3| {
            let e = |a: DVec3, b: DVec3| (b - a).x * (x - a).y - (b - a).y * (x - a).x;
            let edges = [e(p[0], p[1]), e(p[1], p[2]), e(p[2], p[0])];
            let scale = [
                (p[1] - p[0]).length(),
                (p[2] - p[1]).length(),
                (p[0] - p[2]).length(),
            ];
            let d = edges
                .iter()
                .zip(scale)
                .map(|(e, s)| e / s)
                .fold(f64::MAX, f64::min);
            d.min((x.z - shell.lo).min(shell.hi - x.z))
        };
        let inside = |x: DVec3, margin: f64| depth(x) > margin;
        let outside = |x: DVec3, margin: f64| depth(x) < -margin;
        let mut state = 0x853c_49e6_748f_ea9b_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut real, mut samples) = (0, 0);
        for _ in 0..4000 {
            let o = DVec3::new(next() * 4.0 - 1.0, next() * 4.0 - 1.5, next() * 3.0 - 1.5);
            let target = DVec3::new(next() * 2.4 - 0.2, next() * 1.8 - 0.2, next() - 0.4);
            let ray = Line { o, d: target - o };
            let spans: Vec<_> = intervals(&shell.crossings(&ray))
                .filter(|(a, _)| !a.near)
                .map(|(a, b)| (a.t, b.map_or(f64::INFINITY, |b| b.t)))
                .collect();
            for k in 0..64 {
                let t = -1.0 + 4.0 * k as f64 / 63.0;
                let x = o + t * ray.d;
                let within = spans.iter().any(|&(a, b)| t >= a && t <= b);
                if within {
                    assert!(!outside(x, 1e-9), "t = {t} in {spans:?} but outside");
                } else {
                    assert!(!inside(x, 1e-9), "t = {t} not in {spans:?} but inside");
                }
                samples += 1;
            }
            real += spans.len();
        }
        assert!(
            real > 1000,
            "only {real} intervals in 4000 lines ({samples} samples)"
        );
    }
}

/// Where a ray whose line is in a hull from `enter` to `exit` (its slabs' [`HullRay::span_lanes`])
/// enters it within `[t0, t1]`, with slack for the rounding of both: `None` if it does not.
#[inline(always)]
fn within((enter, exit): (f64, f64), [t0, t1]: [f64; 2]) -> Option<f64> {
    let slack = 1e-12 * enter.abs().max(exit.abs());
    let (enter, exit) = (enter - slack, exit + slack);
    let (t0p, t1p) = (t0 - 1e-9 * t0.abs(), t1 + 1e-9 * t1.abs());
    (enter <= exit && exit >= t0p && enter <= t1p).then_some(enter.max(t0))
}

/// The ray against the *hulls* of a triangle's regions: a convex volume holding every displaced
/// point of a region (a sub-triangle of the grid over a height range), cheaper to meet than its
/// shell ([`Shell::crossings`] solves for bilinear sides).
///
/// A region's shell lies in the convex hull of its six corners (`Σ wᵢ (pᵢ + h nᵢ)` is a convex
/// combination of the `pᵢ + lo nᵢ` and `pᵢ + hi nᵢ`), so in the slab, along any direction,
/// between the least and greatest projection of those corners. Every region's edges are
/// parallel to the base triangle's, so four directions serve them all: the base triangle's
/// normal (its caps) and, for each edge, the normal in the base plane (its sides). The slabs
/// are as tight as the shell where the normals are nearly parallel. Projections of a grid
/// point's exact line are affine in the grid point, from the corners' once per ray.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HullRay {
    /// Per corner, its base point's and normal's dot products with each direction (the
    /// directions side by side, as [`Projected`] holds them).
    points: [[f64; 4]; 3],
    normals: [[f64; 4]; 3],
    /// Per direction, the ray's origin's projection and the reciprocal of its direction's (0
    /// where the ray runs along the slab).
    origin: [f64; 4],
    inverse: [f64; 4],
    /// Per direction, the origin's projection less the first corner's base point's: where
    /// [`HullFrame::slabs`] measure from.
    origin_rel: [f64; 4],
    /// Per direction, how far a displaced point's projection can be from its exact one's, with
    /// more than this arithmetic's own rounding.
    pad: [f64; 4],
    /// Cells a side of the grid.
    n: f64,
}

/// A grid point's exact line as [`HullRay`] sees it: per direction, the projections of its base
/// point and normal (direction by direction in lanes, which [`HullRay::entry`] takes together).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projected {
    p: [f64; 4],
    m: [f64; 4],
}

impl Projected {
    /// Zero in every lane (a placeholder until a projection is written).
    const ZERO: Projected = Projected {
        p: [0.0; 4],
        m: [0.0; 4],
    };
}

/// Words of a region's slabs ([`HullFrame::slabs`]).
pub(crate) const SLAB_WORDS: usize = 8;

/// The half of a [`HullRay`] that does not depend on the ray: the four directions, and per
/// corner of the triangle its exact line's projections on them. A region's slabs follow from
/// them alone ([`HullFrame::slabs`]), so they can be computed once and kept.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HullFrame {
    dirs: [DVec3; 4],
    points: [[f64; 4]; 3],
    normals: [[f64; 4]; 3],
    n: f64,
}

impl HullFrame {
    /// The frame of the triangle whose corners' exact lines are `corners`, in a grid of `n`
    /// cells a side.
    pub(crate) fn new(corners: &[(DVec3, DVec3); 3], n: u32) -> HullFrame {
        let [a, b, c] = [corners[0].0, corners[1].0, corners[2].0];
        let face = (b - a).cross(c - a);
        let dirs = [
            face,
            (b - a).cross(face),
            (c - b).cross(face),
            (a - c).cross(face),
        ];
        let (mut points, mut normals) = ([[0.0; 4]; 3], [[0.0; 4]; 3]);
        for (k, v) in dirs.iter().enumerate() {
            for (l, corner) in corners.iter().enumerate() {
                points[l][k] = v.dot(corner.0);
                normals[l][k] = v.dot(corner.1);
            }
        }
        HullFrame {
            dirs,
            points,
            normals,
            n: n as f64,
        }
    }

    /// The slabs of the hull of the region with grid corners `corners` over heights `bounds`:
    /// per direction the least, then per direction the greatest projection of its six corners
    /// (those [`HullRay::entry`] takes the extremes of), less the triangle's first corner's base
    /// point's, rounded outwards to single precision. [`HullRay::slab_entries`] meets them.
    pub(crate) fn slabs(
        &self,
        corners: &[crate::grid::GridVertex; 3],
        bounds: [f32; 2],
    ) -> [f32; SLAB_WORDS] {
        let (lo, hi) = (bounds[0] as f64, bounds[1] as f64);
        let c = corners.map(|g| project(&self.points, &self.normals, self.n, &g));
        let mut out = [0.0; SLAB_WORDS];
        for k in 0..4 {
            let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in &c {
                for h in [lo, hi] {
                    let x = p.p[k] + h * p.m[k];
                    min = min.min(x);
                    max = max.max(x);
                }
            }
            let from = self.points[0][k];
            out[k] = crate::displacement::round_down(min - from);
            out[4 + k] = crate::displacement::round_up(max - from);
        }
        out
    }
}

/// Grid point `g`'s exact line projected, from the projections of the corners' (`points`,
/// `normals`) in a grid of `n` cells a side: affine in the grid point.
#[inline(always)]
fn project(
    points: &[[f64; 4]; 3],
    normals: &[[f64; 4]; 3],
    n: f64,
    g: &crate::grid::GridVertex,
) -> Projected {
    let w = [g[0] as f64 / n, g[1] as f64 / n, g[2] as f64 / n];
    // Direction by direction in lanes.
    let (p, m) = (points, normals);
    let mut out = Projected::ZERO;
    for k in 0..4 {
        out.p[k] = w[0] * p[0][k] + w[1] * p[1][k] + w[2] * p[2][k];
        out.m[k] = w[0] * m[0][k] + w[1] * m[1][k] + w[2] * m[2][k];
    }
    out
}

/// Four `f64`s into an AVX register.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
fn load(x: &[f64; 4]) -> std::arch::x86_64::__m256d {
    // SAFETY: `x` is four readable `f64`s; an unaligned load takes any address.
    unsafe { std::arch::x86_64::_mm256_loadu_pd(x.as_ptr()) }
}

impl HullRay {
    /// The ray `line` against the regions of the triangle whose corners' exact lines (base
    /// point, blended normal) are `corners`, in a grid of `n` cells a side, displaced points
    /// being within `rounding` per axis of their exact ones at heights of at most `height` in
    /// magnitude.
    pub(crate) fn new(
        corners: &[(DVec3, DVec3); 3],
        n: u32,
        line: &Line,
        rounding: DVec3,
        height: f64,
    ) -> HullRay {
        let HullFrame {
            dirs,
            points,
            normals,
            n,
        } = HullFrame::new(corners, n);
        // Loops, not arrays' maps (which do not inline here).
        let (mut origin, mut inverse, mut pad) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        let mut origin_rel = [0.0; 4];
        let largest = |x: &[[f64; 4]; 3], k: usize| x.iter().fold(0f64, |m, v| m.max(v[k].abs()));
        for (k, v) in dirs.iter().enumerate() {
            origin[k] = v.dot(line.o);
            origin_rel[k] = origin[k] - points[0][k];
            let d = v.dot(line.d);
            inverse[k] = if d == 0.0 { 0.0 } else { 1.0 / d };
            let scale = origin[k].abs() + largest(&points, k) + height * largest(&normals, k);
            pad[k] = v.abs().dot(rounding) + 1e-12 * scale;
        }
        HullRay {
            points,
            normals,
            origin,
            inverse,
            origin_rel,
            pad,
            n,
        }
    }

    /// Grid point `g`'s exact line, projected.
    #[inline(always)]
    pub(crate) fn project(&self, g: &crate::grid::GridVertex) -> Projected {
        project(&self.points, &self.normals, self.n, g)
    }

    /// Where the ray enters, within `[t0, t1]`, the hull of the region whose corners are
    /// `corners` (projected) over heights `bounds`: `None` where it misses it.
    #[inline]
    pub(crate) fn entry(
        &self,
        corners: [&Projected; 3],
        bounds: [f32; 2],
        range: [f64; 2],
    ) -> Option<f64> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx") {
                // SAFETY: the processor supports AVX, the only feature `entry_avx` enables.
                return unsafe { self.entry_avx(corners, bounds, range) };
            }
            // SAFETY: every x86-64 processor has SSE2, the only feature `span_sse2` enables.
            within(unsafe { self.span_sse2(corners, bounds) }?, range)
        }
        #[cfg(not(target_arch = "x86_64"))]
        within(self.span_lanes(corners, bounds)?, range)
    }

    /// [`Self::entry`] by [`Self::span_avx`], in one function compiled for AVX (a call and its
    /// returned pair fewer).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn entry_avx(
        &self,
        corners: [&Projected; 3],
        bounds: [f32; 2],
        range: [f64; 2],
    ) -> Option<f64> {
        within(self.span_avx(corners, bounds)?, range)
    }

    /// [`Self::entry`] of the region whose grid corners are `corners`: their projections
    /// made here (in AVX registers where the processor has them), bit for bit those of
    /// [`Self::project`].
    #[inline]
    pub(crate) fn region_entry(
        &self,
        corners: &[crate::grid::GridVertex; 3],
        bounds: [f32; 2],
        range: [f64; 2],
    ) -> Option<f64> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the processor supports AVX, the only feature `region_entry_avx` enables.
            return unsafe { self.region_entry_avx(corners, bounds, range) };
        }
        // Projected one by one (an array's `map` is not inlined here).
        let [a, b, c] = [
            self.project(&corners[0]),
            self.project(&corners[1]),
            self.project(&corners[2]),
        ];
        self.entry([&a, &b, &c], bounds, range)
    }

    /// [`Self::region_entry`] in AVX registers: [`project`]'s sums in its order, then
    /// [`Self::span_avx`]'s operations.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn region_entry_avx(
        &self,
        corners: &[crate::grid::GridVertex; 3],
        bounds: [f32; 2],
        range: [f64; 2],
    ) -> Option<f64> {
        use std::arch::x86_64::*;
        let (p, m) = (
            self.points.map(|x| load(&x)),
            self.normals.map(|x| load(&x)),
        );
        let project = |g: &crate::grid::GridVertex| {
            let w = [0, 1, 2].map(|i| _mm256_set1_pd(g[i] as f64 / self.n));
            let sum = |x: &[__m256d; 3]| {
                let first = _mm256_add_pd(_mm256_mul_pd(w[0], x[0]), _mm256_mul_pd(w[1], x[1]));
                _mm256_add_pd(first, _mm256_mul_pd(w[2], x[2]))
            };
            (sum(&p), sum(&m))
        };
        let projected = [
            project(&corners[0]),
            project(&corners[1]),
            project(&corners[2]),
        ];
        within(self.corner_span_avx(projected, bounds)?, range)
    }

    /// Where the ray enters, within `range`, the hulls of four regions whose slabs
    /// ([`HullFrame::slabs`], of this ray's triangle) are `slabs`, one after another: `None`
    /// for those it misses. The same test as [`Self::entry`]'s, on slabs computed before.
    #[inline]
    pub(crate) fn slab_entries(
        &self,
        slabs: &[f32; 4 * SLAB_WORDS],
        range: [f64; 2],
    ) -> [Option<f64>; 4] {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the processor supports AVX, the only feature `slab_entries_avx` enables.
            return unsafe { self.slab_entries_avx(slabs, range) };
        }
        self.slab_entries_lanes(slabs, range)
    }

    /// [`Self::slab_entries`] in plain arithmetic.
    #[inline]
    fn slab_entries_lanes(
        &self,
        slabs: &[f32; 4 * SLAB_WORDS],
        range: [f64; 2],
    ) -> [Option<f64>; 4] {
        let mut out = [None; 4];
        for (c, s) in slabs.chunks_exact(SLAB_WORDS).enumerate() {
            let (mut min, mut max) = ([0.0; 4], [0.0; 4]);
            for k in 0..4 {
                (min[k], max[k]) = (s[k] as f64, s[4 + k] as f64);
            }
            out[c] = self
                .slab_span_lanes(min, max, &self.origin_rel)
                .and_then(|span| within(span, range));
        }
        out
    }

    /// [`Self::slab_entries_lanes`] in AVX registers, bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn slab_entries_avx(&self, slabs: &[f32; 4 * SLAB_WORDS], range: [f64; 2]) -> [Option<f64>; 4] {
        use std::arch::x86_64::*;
        let (o, s) = (load(&self.origin_rel), slabs.as_ptr());
        let mut out = [None; 4];
        for (c, out) in out.iter_mut().enumerate() {
            // SAFETY: child `c`'s slabs are the eight readable `f32`s from `c * SLAB_WORDS`
            // (c < 4); unaligned loads take any address.
            let (min, max) = unsafe {
                let at = s.add(c * SLAB_WORDS);
                (
                    _mm256_cvtps_pd(_mm_loadu_ps(at)),
                    _mm256_cvtps_pd(_mm_loadu_ps(at.add(4))),
                )
            };
            if let Some(span) = self.slab_span_avx(min, max, o) {
                *out = within(span, range);
            }
        }
        out
    }

    /// Where the ray line enters and leaves the four slabs of the region's hull (before any
    /// slack), `None` if it runs along one outside it: the four directions side by side, in
    /// plain comparisons (no value here is NaN but those of an infinite reciprocal times 0,
    /// which say nothing). [`Self::span_sse2`] computes the same, bit for bit.
    #[cfg_attr(
        all(target_arch = "x86_64", not(test)),
        allow(
            dead_code,
            reason = "on x86-64 only the tests run it, against span_sse2 and span_avx"
        )
    )]
    #[inline]
    fn span_lanes(&self, corners: [&Projected; 3], bounds: [f32; 2]) -> Option<(f64, f64)> {
        let (lo, hi) = (bounds[0] as f64, bounds[1] as f64);
        let less = |a: f64, b: f64| if a < b { a } else { b };
        let more = |a: f64, b: f64| if a > b { a } else { b };
        let span = |c: &Projected, k: usize| {
            let (x, y) = (c.p[k] + lo * c.m[k], c.p[k] + hi * c.m[k]);
            (less(x, y), more(x, y))
        };
        let mut min = [0.0; 4];
        let mut max = [0.0; 4];
        for k in 0..4 {
            (min[k], max[k]) = span(corners[0], k);
        }
        for c in &corners[1..] {
            for k in 0..4 {
                let (x, y) = span(c, k);
                min[k] = less(min[k], x);
                max[k] = more(max[k], y);
            }
        }
        self.slab_span_lanes(min, max, &self.origin)
    }

    /// The tail of [`Self::span_lanes`]: where the ray line, from `origin` (per direction),
    /// enters and leaves the slabs from `min` to `max` widened by the pad.
    #[inline]
    fn slab_span_lanes(
        &self,
        min: [f64; 4],
        max: [f64; 4],
        origin: &[f64; 4],
    ) -> Option<(f64, f64)> {
        let less = |a: f64, b: f64| if a < b { a } else { b };
        let more = |a: f64, b: f64| if a > b { a } else { b };
        let (mut near, mut far) = ([0.0; 4], [0.0; 4]);
        let mut outside = false;
        for k in 0..4 {
            let (min, max) = (min[k] - self.pad[k], max[k] + self.pad[k]);
            let (o, r) = (origin[k], self.inverse[k]);
            let (x, y) = ((min - o) * r, (max - o) * r);
            let (a, b) = (if r > 0.0 { x } else { y }, if r > 0.0 { y } else { x });
            // A ray along the slab meets it everywhere or nowhere.
            let along = r == 0.0;
            outside |= along & ((o < min) | (o > max));
            near[k] = if !along && a > f64::NEG_INFINITY {
                a
            } else {
                f64::NEG_INFINITY
            };
            far[k] = if !along && b < f64::INFINITY {
                b
            } else {
                f64::INFINITY
            };
        }
        // Reduced as the vector form pairs them: directions 0 with 2, 1 with 3.
        let enter = more(more(near[0], near[2]), more(near[1], near[3]));
        let exit = less(less(far[0], far[2]), less(far[1], far[3]));
        (!outside).then_some((enter, exit))
    }

    /// [`Self::span_lanes`] in SSE2 registers (every x86-64 processor has them), directions 0
    /// and 1 in one, 2 and 3 in the other: the same operations in the same order, `minpd` and
    /// `maxpd` being `less` and `more` exactly (each gives its second operand unless the first
    /// is less, or greater).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "sse2")]
    #[inline]
    fn span_sse2(&self, corners: [&Projected; 3], bounds: [f32; 2]) -> Option<(f64, f64)> {
        use std::arch::x86_64::*;
        let pair = |x: &[f64; 4], h: usize| _mm_set_pd(x[2 * h + 1], x[2 * h]);
        let (lo, hi) = (_mm_set1_pd(bounds[0] as f64), _mm_set1_pd(bounds[1] as f64));
        let (neg_inf, inf, zero) = (
            _mm_set1_pd(f64::NEG_INFINITY),
            _mm_set1_pd(f64::INFINITY),
            _mm_setzero_pd(),
        );
        let select =
            |c: __m128d, a: __m128d, b: __m128d| _mm_or_pd(_mm_and_pd(c, a), _mm_andnot_pd(c, b));
        let mut near = [zero; 2];
        let mut far = [zero; 2];
        let mut outside = 0;
        for h in 0..2 {
            let span = |c: &Projected| {
                let (p, m) = (pair(&c.p, h), pair(&c.m, h));
                let (x, y) = (
                    _mm_add_pd(p, _mm_mul_pd(lo, m)),
                    _mm_add_pd(p, _mm_mul_pd(hi, m)),
                );
                (_mm_min_pd(x, y), _mm_max_pd(x, y))
            };
            let (mut min, mut max) = span(corners[0]);
            for c in &corners[1..] {
                let (x, y) = span(c);
                min = _mm_min_pd(min, x);
                max = _mm_max_pd(max, y);
            }
            let pad = pair(&self.pad, h);
            let (min, max) = (_mm_sub_pd(min, pad), _mm_add_pd(max, pad));
            let (o, r) = (pair(&self.origin, h), pair(&self.inverse, h));
            let (x, y) = (
                _mm_mul_pd(_mm_sub_pd(min, o), r),
                _mm_mul_pd(_mm_sub_pd(max, o), r),
            );
            let positive = _mm_cmpgt_pd(r, zero);
            let (a, b) = (select(positive, x, y), select(positive, y, x));
            let along = _mm_cmpeq_pd(r, zero);
            let out = _mm_and_pd(along, _mm_or_pd(_mm_cmplt_pd(o, min), _mm_cmpgt_pd(o, max)));
            outside |= _mm_movemask_pd(out);
            let (a_ok, b_ok) = (
                _mm_andnot_pd(along, _mm_cmpgt_pd(a, neg_inf)),
                _mm_andnot_pd(along, _mm_cmplt_pd(b, inf)),
            );
            near[h] = select(a_ok, a, neg_inf);
            far[h] = select(b_ok, b, inf);
        }
        // Lanes (0, 1) against (2, 3), then the two lanes: as `span_lanes` reduces them.
        let (enter, exit) = (_mm_max_pd(near[0], near[1]), _mm_min_pd(far[0], far[1]));
        let enter = _mm_max_sd(enter, _mm_unpackhi_pd(enter, enter));
        let exit = _mm_min_sd(exit, _mm_unpackhi_pd(exit, exit));
        (outside == 0).then_some((_mm_cvtsd_f64(enter), _mm_cvtsd_f64(exit)))
    }

    /// [`Self::span_sse2`] in AVX registers, the four directions in one: the same operations
    /// in the same order, two lanes at a time there (`blendv` on a comparison's mask selects
    /// as its `and`, `andnot` and `or` do).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    fn span_avx(&self, corners: [&Projected; 3], bounds: [f32; 2]) -> Option<(f64, f64)> {
        self.corner_span_avx(corners.map(|c| (load(&c.p), load(&c.m))), bounds)
    }

    /// [`Self::span_avx`] of corners projected in registers (point, normal).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    fn corner_span_avx(
        &self,
        corners: [(std::arch::x86_64::__m256d, std::arch::x86_64::__m256d); 3],
        bounds: [f32; 2],
    ) -> Option<(f64, f64)> {
        use std::arch::x86_64::*;
        let (lo, hi) = (
            _mm256_set1_pd(bounds[0] as f64),
            _mm256_set1_pd(bounds[1] as f64),
        );
        let span = |(p, m): (__m256d, __m256d)| {
            let (x, y) = (
                _mm256_add_pd(p, _mm256_mul_pd(lo, m)),
                _mm256_add_pd(p, _mm256_mul_pd(hi, m)),
            );
            (_mm256_min_pd(x, y), _mm256_max_pd(x, y))
        };
        let (mut min, mut max) = span(corners[0]);
        for c in &corners[1..] {
            let (x, y) = span(*c);
            min = _mm256_min_pd(min, x);
            max = _mm256_max_pd(max, y);
        }
        self.slab_span_avx(min, max, load(&self.origin))
    }

    /// The tail of [`Self::span_avx`], as [`Self::slab_span_lanes`]: the same operations in
    /// the same order.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    #[inline]
    fn slab_span_avx(
        &self,
        min: std::arch::x86_64::__m256d,
        max: std::arch::x86_64::__m256d,
        o: std::arch::x86_64::__m256d,
    ) -> Option<(f64, f64)> {
        use std::arch::x86_64::*;
        let (neg_inf, inf, zero) = (
            _mm256_set1_pd(f64::NEG_INFINITY),
            _mm256_set1_pd(f64::INFINITY),
            _mm256_setzero_pd(),
        );
        // `blendv(b, a, c)` takes `a` where `c` is set.
        let select = |c: __m256d, a: __m256d, b: __m256d| _mm256_blendv_pd(b, a, c);
        let pad = load(&self.pad);
        let (min, max) = (_mm256_sub_pd(min, pad), _mm256_add_pd(max, pad));
        let r = load(&self.inverse);
        let (x, y) = (
            _mm256_mul_pd(_mm256_sub_pd(min, o), r),
            _mm256_mul_pd(_mm256_sub_pd(max, o), r),
        );
        let positive = _mm256_cmp_pd::<_CMP_GT_OQ>(r, zero);
        let (a, b) = (select(positive, x, y), select(positive, y, x));
        let along = _mm256_cmp_pd::<_CMP_EQ_OQ>(r, zero);
        let out = _mm256_and_pd(
            along,
            _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_LT_OQ>(o, min),
                _mm256_cmp_pd::<_CMP_GT_OQ>(o, max),
            ),
        );
        let outside = _mm256_movemask_pd(out);
        let (a_ok, b_ok) = (
            _mm256_andnot_pd(along, _mm256_cmp_pd::<_CMP_GT_OQ>(a, neg_inf)),
            _mm256_andnot_pd(along, _mm256_cmp_pd::<_CMP_LT_OQ>(b, inf)),
        );
        let (near, far) = (select(a_ok, a, neg_inf), select(b_ok, b, inf));
        // Lanes (0, 1) against (2, 3), then the two lanes: as `span_sse2` reduces them.
        let halves = |x: __m256d| (_mm256_castpd256_pd128(x), _mm256_extractf128_pd::<1>(x));
        let ((n01, n23), (f01, f23)) = (halves(near), halves(far));
        let (enter, exit) = (_mm_max_pd(n01, n23), _mm_min_pd(f01, f23));
        let enter = _mm_max_sd(enter, _mm_unpackhi_pd(enter, enter));
        let exit = _mm_min_sd(exit, _mm_unpackhi_pd(exit, exit));
        (outside == 0).then_some((_mm_cvtsd_f64(enter), _mm_cvtsd_f64(exit)))
    }
}
