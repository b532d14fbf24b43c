//! The leaf test of the general route ([`crate::descent`]): every microtriangle of a leaf (a
//! sub-triangle of at most [`LEAF_SIDE`] cells a side) against one ray, with what the
//! watertight test does per vertex done once per grid vertex of the leaf.
//!
//! [`WatertightRay::intersect`] translates and shears each of a triangle's three vertices into
//! the ray's frame, then forms three edge functions from them. The transform of a vertex
//! depends only on the vertex and the ray, so a leaf transforms each of its (up to 15) grid
//! vertices once ([`WatertightRay::frame`]) and tests each cell from them
//! ([`intersect_framed`]): the same operations on the same operands in the same order as the
//! reference, so every decision, `t` and weight is the same, bit for bit.
//!
//! There is no whole-leaf rejection before the cells' tests. The obvious one, every vertex on
//! one side of the ray (all `x > 0` in its frame, say), is not implied by the reference: an
//! edge function `fl(px qy) - fl(py qx)` never takes the wrong sign but can round to zero, and
//! for a microtriangle whose three vertices lie within rounding of one line through the ray
//! (a sliver, or a ray in its plane) the other two can then share a sign, so the reference
//! reports a hit that a vertex test would have rejected. Ruling that out needs each edge's
//! value, which costs as much as the cells' sign tests themselves.

pub(crate) mod rows;

use glam::Vec3;

use crate::descent::LEAF_SIDE;
use crate::grid::{Cell, GridVertex};
use crate::microtriangle::{TriangleHit, WatertightRay, intersect_framed};

/// Slots a row of a leaf's vertex table: grid vertex `g` is slot
/// `(g[0] - lo[0]) * STRIDE + (g[1] - lo[1])`, `lo` the least coordinates of the leaf's corners.
pub(crate) const STRIDE: usize = (LEAF_SIDE + 1) as usize;

/// Slots of a leaf's vertex table.
pub(crate) const SLOTS: usize = STRIDE * STRIDE;

/// The most cells of a leaf.
const MAX_CELLS: usize = (LEAF_SIDE * LEAF_SIDE) as usize;

/// A cell of a leaf: the slots of its three grid vertices ([`Cell::vertices`] order).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct LeafCell {
    pub slots: [u8; 3],
    upper: bool,
}

/// The cells of a leaf in the order they are tested, and which slots their vertices use.
#[derive(Debug, Clone)]
pub(crate) struct Leaf {
    lo: [i32; 2],
    n: i32,
    cells: [LeafCell; MAX_CELLS],
    len: usize,
    used: u32,
}

impl Leaf {
    /// An empty leaf whose corners' least first and second coordinates are `lo`, of a grid of
    /// `n` cells a side.
    #[inline]
    pub fn new(lo: [i32; 2], n: u32) -> Leaf {
        Leaf {
            lo,
            n: n as i32,
            cells: [LeafCell::default(); MAX_CELLS],
            len: 0,
            used: 0,
        }
    }

    /// Adds the lower or upper cell at `(i, j)`, whose vertices lie within [`LEAF_SIDE`] of
    /// `lo` on the first two coordinates.
    #[inline]
    pub fn push(&mut self, i: i32, j: i32, upper: bool) {
        let (a, b) = (i - self.lo[0], j - self.lo[1]);
        debug_assert!((0..LEAF_SIDE).contains(&a) && (0..LEAF_SIDE).contains(&b));
        let s = (a as usize * STRIDE + b as usize) as u8;
        // The slots of `Cell::vertices`: lower `(i+1, j), (i, j+1), (i, j)`, upper
        // `(i, j+1), (i+1, j), (i+1, j+1)` on the first two coordinates.
        let row = STRIDE as u8;
        let slots = if upper {
            [s + 1, s + row, s + row + 1]
        } else {
            [s + row, s + 1, s]
        };
        self.used |= 1 << slots[0] | 1 << slots[1] | 1 << slots[2];
        self.cells[self.len] = LeafCell { slots, upper };
        self.len += 1;
    }

    /// The same cells at another place: `lo` and `n` as in [`Leaf::new`] (slots are relative
    /// to `lo`).
    #[inline]
    pub fn moved(&self, lo: [i32; 2], n: u32) -> Leaf {
        Leaf {
            lo,
            n: n as i32,
            ..self.clone()
        }
    }

    /// Its cells, in the order they were added.
    #[inline]
    pub fn cells(&self) -> &[LeafCell] {
        &self.cells[..self.len]
    }

    /// The slots its cells' vertices use, as bits.
    #[inline]
    pub fn used(&self) -> u32 {
        self.used
    }

    /// The grid vertex of `slot`.
    #[inline]
    pub fn vertex(&self, slot: usize) -> GridVertex {
        /// Each slot's row and column.
        const ROW_COLUMN: [[u8; 2]; 32] = {
            let mut t = [[0; 2]; 32];
            let mut s = 0;
            while s < 32 {
                t[s] = [(s / STRIDE) as u8, (s % STRIDE) as u8];
                s += 1;
            }
            t
        };
        let [r, c] = ROW_COLUMN[slot & 31];
        let a = self.lo[0] + r as i32;
        let b = self.lo[1] + c as i32;
        [a, b, self.n - a - b]
    }

    /// The cell of `c`, one of its cells.
    #[inline]
    pub fn cell(&self, c: &LeafCell) -> Cell {
        // Its least coordinates: of its first vertex for an upper cell, else of its third.
        let [a, b, k] = self.vertex(c.slots[if c.upper { 0 } else { 2 }] as usize);
        let (i, j) = if c.upper { (a, b - 1) } else { (a, b) };
        Cell {
            i: i as u32,
            j: j as u32,
            k: (k - 1) as u32,
            upper: c.upper,
        }
    }
}

/// Calls `f` with each slot of `used`, lowest first.
#[inline]
pub(crate) fn for_each_slot(used: u32, mut f: impl FnMut(usize)) {
    let mut bits = used;
    while bits != 0 {
        f(bits.trailing_zeros() as usize);
        bits &= bits - 1;
    }
}

/// A leaf's displaced points in a ray's frame, by slot (the table is a power of two long, so
/// that a slot, masked, needs no bounds check).
#[derive(Debug, Clone, Default)]
pub(crate) struct Framed {
    v: [[f64; 3]; 32],
}

/// `slot` as an index into [`Framed`]'s table.
#[inline(always)]
fn index(slot: u8) -> usize {
    slot as usize & 31
}

const _: () = assert!(SLOTS <= 32);

impl Framed {
    /// The points of the slots `used` (`points` by slot) in `ray`'s frame.
    #[cfg(test)]
    pub fn new(ray: &WatertightRay, points: &[Vec3; SLOTS], used: u32) -> Framed {
        let mut framed = Framed::default();
        framed.fill(ray, points, used);
        framed
    }

    /// Puts the points of the slots `used` (`points` by slot) in `ray`'s frame, in place (the
    /// table is not copied out of a constructor on the hot path).
    #[inline]
    pub fn fill(&mut self, ray: &WatertightRay, points: &[Vec3; SLOTS], used: u32) {
        /// The loop with the ray's axes as constants.
        #[inline(always)]
        fn all(
            v: &mut [[f64; 3]; 32],
            ray: &WatertightRay,
            points: &[Vec3; SLOTS],
            used: u32,
            axes: [usize; 3],
        ) {
            for_each_slot(used, |s| v[s & 31] = ray.frame_at(points[s], axes));
        }
        let v = &mut self.v;
        match ray.axes() {
            [1, 2, 0] => all(v, ray, points, used, [1, 2, 0]),
            [2, 1, 0] => all(v, ray, points, used, [2, 1, 0]),
            [2, 0, 1] => all(v, ray, points, used, [2, 0, 1]),
            [0, 2, 1] => all(v, ray, points, used, [0, 2, 1]),
            [0, 1, 2] => all(v, ray, points, used, [0, 1, 2]),
            axes => all(v, ray, points, used, axes),
        }
    }

    /// The watertight test of `cell`'s microtriangle: the same answer as
    /// [`WatertightRay::intersect`] on its displaced points, bit for bit.
    #[inline]
    pub fn intersect(&self, cell: &LeafCell, tmin: f32, tmax: f32) -> Option<TriangleHit> {
        let [a, b, c] = cell.slots.map(|s| self.v[index(s)]);
        intersect_framed(a, b, c, tmin, tmax)
    }
}

/// A small xorshift generator for the leaves' tests.
#[cfg(test)]
pub(crate) struct Rng(pub u64);

#[cfg(test)]
impl Rng {
    /// The next 64 bits.
    pub fn bits(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// In `[0, 1)`.
    pub fn next(&mut self) -> f32 {
        (self.bits() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// In `[-1, 1)`.
    pub fn signed(&mut self) -> f32 {
        self.next() * 2.0 - 1.0
    }

    /// Each component in `[-1, 1)`.
    pub fn vec(&mut self) -> Vec3 {
        Vec3::new(self.signed(), self.signed(), self.signed())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A leaf of a grid of `n` cells a side: the cells of the sub-triangle with corners
    /// `lo + (side, 0, 0)`, `lo + (0, side, 0)`, `lo + (0, 0, side)`.
    fn leaf(lo: GridVertex, side: i32, n: u32) -> Leaf {
        let mut leaf = Leaf::new([lo[0], lo[1]], n);
        for i in lo[0]..lo[0] + side {
            for j in lo[1]..lo[1] + side {
                for upper in [false, true] {
                    let k = n as i32 - 1 - i - j - upper as i32;
                    if k < lo[2] {
                        continue;
                    }
                    leaf.push(i, j, upper);
                }
            }
        }
        leaf
    }

    /// Displaced points of a leaf's slots: a tilted plane, bumped, folded or collapsed.
    fn points(r: &mut Rng, leaf: &Leaf, kind: u32) -> [Vec3; SLOTS] {
        let (origin, e1, e2, up) = (r.vec() * 10.0, r.vec(), r.vec(), r.vec());
        let line = r.vec();
        let mut out = [Vec3::ZERO; SLOTS];
        for_each_slot(leaf.used(), |s| {
            let g = leaf.vertex(s);
            let (a, b) = (g[0] as f32, g[1] as f32);
            let flat = origin + e1 * a + e2 * b;
            out[s] = match kind {
                // A smooth surface.
                0 => flat + up * (0.3 * (a * 1.7).sin() * (b * 0.9).cos()),
                // Folded: points thrown about, microtriangles crossing each other.
                1 => flat + up * (r.signed() * 3.0),
                // Exactly planar (a flat patch).
                2 => flat,
                // All on one line (every microtriangle degenerate), or one point.
                3 => origin + line * (a - b),
                _ => origin,
            };
        });
        out
    }

    /// A ray at the leaf: through a vertex, through a point of an edge, into a cell, grazing a
    /// cell's plane, or anywhere near it.
    fn ray(r: &mut Rng, leaf: &Leaf, p: &[Vec3; SLOTS]) -> WatertightRay {
        let cells = leaf.cells();
        let c = &cells[(r.next() * cells.len() as f32) as usize % cells.len()];
        let [a, b, cc] = c.slots.map(|s| p[s as usize]);
        let target = match (r.next() * 5.0) as u32 {
            0 => a,
            1 => a + (b - a) * r.next(),
            2 => {
                let (x, y) = (r.next(), r.next());
                let (x, y) = if x + y > 1.0 {
                    (1.0 - x, 1.0 - y)
                } else {
                    (x, y)
                };
                a + (b - a) * x + (cc - a) * y
            }
            3 => {
                // Along the cell's plane, nearly: the origin is in the plane, off by a hair.
                let n = (b - a).cross(cc - a);
                let o = a + (b - a) * (-2.0 - r.next()) + n * (r.signed() * 1e-7);
                return WatertightRay::new(o, a + (cc - a) * r.next() - o);
            }
            _ => a + r.vec() * 2.0,
        };
        let o = target + r.vec() * 5.0;
        let dir = if r.next() < 0.1 {
            // An axis-aligned direction, where shear terms vanish.
            let d = target - o;
            let k = d.abs().max_position();
            Vec3::AXES[k] * d[k].signum()
        } else {
            target - o
        };
        WatertightRay::new(o, dir)
    }

    /// The leaf test and the reference, [`WatertightRay::intersect`] on each microtriangle's
    /// displaced points, give the same answer for every cell, on smooth, folded, flat and
    /// degenerate leaves, for rays through shared vertices and edges and grazing rays.
    #[test]
    fn same_answers_as_the_watertight_test() {
        let mut r = Rng(0x9e37_79b9_7f4a_7c15);
        let (mut hits, mut tested) = (0u64, 0u64);
        for round in 0..40_000 {
            let n = 16;
            let lo = [(r.next() * 8.0) as i32, (r.next() * 4.0) as i32, 0];
            let side = 1 + (r.next() * LEAF_SIDE as f32) as i32 % LEAF_SIDE;
            let lo = [lo[0], lo[1], n - side - lo[0] - lo[1]];
            let leaf = leaf(lo, side, n as u32);
            if leaf.cells().is_empty() {
                continue;
            }
            let kind = [0, 0, 1, 1, 2, 3, 4][round % 7];
            let p = points(&mut r, &leaf, kind);
            for _ in 0..4 {
                let ray = ray(&mut r, &leaf, &p);
                let framed = Framed::new(&ray, &p, leaf.used());
                let (tmin, tmax) = if r.next() < 0.2 {
                    (r.next() * 5.0, 5.0 + r.next() * 5.0)
                } else {
                    (0.0, f32::INFINITY)
                };
                for c in leaf.cells() {
                    let [a, b, cc] = c.slots.map(|s| p[s as usize]);
                    let want = ray.intersect(a, b, cc, tmin, tmax);
                    let got = framed.intersect(c, tmin, tmax);
                    let bits = |h: Option<TriangleHit>| {
                        h.map(|h| (h.t.to_bits(), h.lambda.map(f32::to_bits)))
                    };
                    assert_eq!(
                        bits(got),
                        bits(want),
                        "cell {:?} of a kind-{kind} leaf",
                        leaf.cell(c)
                    );
                    tested += 1;
                    hits += want.is_some() as u64;
                }
            }
        }
        // Enough of both answers for the comparison to mean something.
        assert!(
            tested > 1_000_000 && hits > 50_000,
            "{hits} hits of {tested}"
        );
    }

    #[test]
    fn slots_name_the_cells_vertices() {
        let leaf = leaf([3, 2, 7], LEAF_SIDE, 16);
        assert_eq!(leaf.cells().len(), (LEAF_SIDE * LEAF_SIDE) as usize);
        for c in leaf.cells() {
            let cell = leaf.cell(c);
            assert_eq!(cell.i + cell.j + cell.k + cell.upper as u32, 15);
            let g = cell.vertices();
            for (k, s) in c.slots.iter().enumerate() {
                assert_eq!(leaf.vertex(*s as usize), g[k]);
                assert!(leaf.used() & (1 << s) != 0);
            }
        }
        assert_eq!(leaf.used().count_ones(), 15);
    }
}
