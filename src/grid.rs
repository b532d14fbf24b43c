//! The barycentric grid of a base triangle (Smits, Shirley & Stark 2000, "Traversal", Fig. 6).
//!
//! Grid vertices are integer triples `(p, q, r)` with `p + q + r = N`, at barycentric
//! coordinates `(p, q, r) / N` of the triangle's vertices `(P0, P1, P2)`. The lines
//! `α = i/N`, `β = j/N`, `γ = k/N` cut the triangle into `N²` cells. A cell is labelled by the
//! paper's `(i, j, k)`: the component-wise minimum of its three grid vertices. Indices sum to
//! `N - 1` for a *lower* cell, with vertices `(i+1,j,k), (i,j+1,k), (i,j,k+1)`, and to `N - 2`
//! for an *upper* cell, with vertices `(i,j+1,k+1), (i+1,j,k+1), (i+1,j+1,k)`. Stepping to a
//! neighbour changes exactly one index by one: down from a lower cell, up from an upper one,
//! which is the paper's ring of exit flags `{iplus, jminus, kplus, iminus, jplus, kminus}`.

/// A grid vertex `(p, q, r)`, `p + q + r = N`. Signed so that stepping past an edge of the base
/// triangle shows up as a negative coordinate.
pub type GridVertex = [i32; 3];

/// A cell of the grid: the paper's `(i, j, k)` label plus which kind it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    /// The paper's `i`: the smallest first coordinate of the cell's vertices.
    pub i: u32,
    /// The paper's `j`.
    pub j: u32,
    /// The paper's `k`.
    pub k: u32,
    /// `true` for an upper cell (`i + j + k = N - 2`), `false` for a lower one (`N - 1`).
    pub upper: bool,
}

impl Cell {
    /// The cell whose grid vertices are `verts` (any order).
    pub fn from_vertices(verts: &[GridVertex; 3], n: u32) -> Cell {
        let m = |c: usize| verts[0][c].min(verts[1][c]).min(verts[2][c]) as u32;
        let (i, j, k) = (m(0), m(1), m(2));
        Cell {
            i,
            j,
            k,
            upper: i + j + k + 2 == n,
        }
    }

    /// Its three grid vertices, in the counter-clockwise order of the base triangle
    /// (so the microtriangle's normal `(v1 - v0) x (v2 - v0)` faces like the base triangle's).
    pub fn vertices(&self) -> [GridVertex; 3] {
        let (i, j, k) = (self.i as i32, self.j as i32, self.k as i32);
        if self.upper {
            [[i, j + 1, k + 1], [i + 1, j, k + 1], [i + 1, j + 1, k]]
        } else {
            [[i + 1, j, k], [i, j + 1, k], [i, j, k + 1]]
        }
    }

    /// The cell's number in `0..N²`: rows of constant `i`, lower and upper cells interleaved
    /// along `j`. This is the microtriangle's index within its base triangle, as `pretess`
    /// numbers its triangles.
    pub fn index(&self, n: u32) -> u32 {
        self.i * (2 * n - self.i) + 2 * self.j + self.upper as u32
    }

    /// The cell of row `i`, column `j` of the grid at resolution `n`, lower or `upper` (its `k`
    /// follows from `i + j + k + 1 + upper = n`); `None` past the grid's far edge.
    pub fn at(i: i32, j: i32, upper: bool, n: u32) -> Option<Cell> {
        let k = n as i32 - 1 - i - j - upper as i32;
        (i >= 0 && j >= 0 && k >= 0).then_some(Cell {
            i: i as u32,
            j: j as u32,
            k: k as u32,
            upper,
        })
    }

    /// The cells of the grid that have grid vertex `g` as a vertex, in a fixed order: the
    /// three lower ones, then the three upper ones.
    pub fn around(g: GridVertex) -> impl Iterator<Item = Cell> {
        let [p, q, r] = g;
        // Lower cells (i, j, k) with g = (i+1, j, k) etc.; upper ones with g = (i, j+1, k+1) etc.
        [
            (p - 1, q, r, false),
            (p, q - 1, r, false),
            (p, q, r - 1, false),
            (p, q - 1, r - 1, true),
            (p - 1, q, r - 1, true),
            (p - 1, q - 1, r, true),
        ]
        .into_iter()
        .filter(|&(i, j, k, _)| i >= 0 && j >= 0 && k >= 0)
        .map(|(i, j, k, upper)| Cell {
            i: i as u32,
            j: j as u32,
            k: k as u32,
            upper,
        })
    }

    /// The inverse of [`Cell::index`].
    pub fn from_index(index: u32, n: u32) -> Cell {
        // Row i starts at i (2N - i); find the largest i with that start <= index.
        let mut i = (n as f64 - ((n as f64) * (n as f64) - index as f64).max(0.0).sqrt()) as u32;
        while i > 0 && i * (2 * n - i) > index {
            i -= 1;
        }
        while i + 1 < n && (i + 1) * (2 * n - i - 1) <= index {
            i += 1;
        }
        let rest = index - i * (2 * n - i);
        let (j, upper) = (rest / 2, rest % 2 == 1);
        let k = n - 1 - i - j - upper as u32;
        Cell { i, j, k, upper }
    }

    /// The cell containing barycentric point `w` (clamped into the triangle). Points on a
    /// cell boundary go to either side.
    pub fn containing(w: [f64; 3], n: u32) -> Cell {
        let nf = n as f64;
        let x0 = (w[0] * nf).clamp(0.0, nf);
        let x1 = (w[1] * nf).clamp(0.0, nf);
        let mut i = (x0.floor() as i64).clamp(0, n as i64 - 1);
        let mut j = (x1.floor() as i64).clamp(0, n as i64 - 1);
        while i + j > n as i64 - 1 {
            // Rounding put the point past the far edge: step back along the larger coordinate.
            if x0 - i as f64 > x1 - j as f64 && i > 0 || j == 0 {
                i -= 1;
            } else {
                j -= 1;
            }
        }
        let (f0, f1) = (x0 - i as f64, x1 - j as f64);
        let upper = f0 + f1 > 1.0 && i + j <= n as i64 - 2;
        let k = n as i64 - 1 - i - j - upper as i64;
        Cell {
            i: i as u32,
            j: j as u32,
            k: k as u32,
            upper,
        }
    }
}

/// Twice the signed area of grid triangle `(a, b, c)` in the `(q, r)` plane: positive when the
/// triangle is counter-clockwise like the base triangle.
pub fn orientation(a: &GridVertex, b: &GridVertex, c: &GridVertex) -> i64 {
    let (b1, b2) = ((b[1] - a[1]) as i64, (b[2] - a[2]) as i64);
    let (c1, c2) = ((c[1] - a[1]) as i64, (c[2] - a[2]) as i64);
    b1 * c2 - b2 * c1
}

/// The third vertex of the neighbour across edge `(x, y)` of the cell `(x, y, z)`: the
/// parallelogram rule `x + y - z`.
#[inline]
pub(crate) fn across(x: &GridVertex, y: &GridVertex, z: &GridVertex) -> GridVertex {
    [x[0] + y[0] - z[0], x[1] + y[1] - z[1], x[2] + y[2] - z[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Cell::at` names every cell by its row, column and kind, and nothing past the far
    /// edge; `Cell::around` lists exactly the cells a grid vertex belongs to.
    #[test]
    fn cells_at_a_place_and_around_a_vertex() {
        for n in [1u32, 2, 5, 9] {
            let cells: Vec<Cell> = (0..n * n).map(|x| Cell::from_index(x, n)).collect();
            for c in &cells {
                assert_eq!(Cell::at(c.i as i32, c.j as i32, c.upper, n), Some(*c));
            }
            let ni = n as i32;
            assert_eq!(Cell::at(ni - 1, 0, true, n), None);
            assert_eq!(Cell::at(-1, 0, false, n), None);
            for p in 0..=ni {
                for q in 0..=ni - p {
                    let g = [p, q, ni - p - q];
                    let mut want: Vec<Cell> = cells
                        .iter()
                        .filter(|c| c.vertices().contains(&g))
                        .copied()
                        .collect();
                    let mut got: Vec<Cell> = Cell::around(g).collect();
                    want.sort();
                    got.sort();
                    assert_eq!(got, want, "N = {n}, {g:?}");
                }
            }
        }
    }

    #[test]
    fn index_is_a_bijection_onto_0_to_n_squared() {
        for n in [1u32, 2, 3, 7, 16, 33] {
            let mut seen = vec![false; (n * n) as usize];
            for i in 0..n {
                for j in 0..n - i {
                    for upper in [false, true] {
                        if upper && i + j + 2 > n {
                            continue;
                        }
                        let k = n - 1 - i - j - upper as u32;
                        let c = Cell { i, j, k, upper };
                        let idx = c.index(n);
                        assert!(!seen[idx as usize], "{c:?} index {idx} twice");
                        seen[idx as usize] = true;
                        assert_eq!(Cell::from_index(idx, n), c);
                        assert_eq!(Cell::from_vertices(&c.vertices(), n), c);
                        let [a, b, cc] = c.vertices();
                        assert_eq!(orientation(&a, &b, &cc), 1, "{c:?} not ccw");
                    }
                }
            }
            assert!(seen.iter().all(|&s| s));
        }
    }

    #[test]
    fn containing_finds_the_cell_of_its_centroid() {
        for n in [1u32, 2, 5, 64] {
            for idx in 0..n * n {
                let c = Cell::from_index(idx, n);
                let v = c.vertices();
                let w = [0, 1, 2].map(|a| (v[0][a] + v[1][a] + v[2][a]) as f64 / (3.0 * n as f64));
                assert_eq!(Cell::containing(w, n), c);
            }
        }
    }
}
