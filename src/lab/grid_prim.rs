//! `grid`: the walk's microtriangles in Embree's grid primitive (`RTC_GEOMETRY_TYPE_GRID`), the
//! lean pre-tessellation an Embree user reaches for (12 bytes a vertex, no index buffer).
//!
//! # The layout
//!
//! Embree treats a `width x height` vertex grid as quads `(x, y)` with corners `v0 = (x, y)`,
//! `v1 = (x + 1, y)`, `v2 = (x + 1, y + 1)`, `v3 = (x, y + 1)`, each split along `v1 v3` into
//! the triangles `(v0, v1, v3)` and `(v2, v3, v1)`. Give grid vertex `(p, q, r)` (`p + q + r =
//! N`) of a base triangle the grid coordinates `(x, y) = (q, r)`. Then the lower cell `(i, j,
//! k)` (`i + j + k = N - 1`), with vertices `(i+1, j, k), (i, j+1, k), (i, j, k+1)`, is exactly
//! `(v0, v1, v3)` of quad `(j, k)`, and the upper cell `(i, j, k)` (`i + j + k = N - 2`), with
//! vertices `(i, j+1, k+1), (i+1, j, k+1), (i+1, j+1, k)`, is exactly `(v2, v3, v1)` of the
//! same quad, in the same vertex order. The vertices are [`DisplacedMesh::surface_vertex`], the
//! very points `pretess` and the walk use, so every microtriangle is the same triangle, bit for
//! bit. (Embree's 8-wide path tests the second triangle as `(v2, v1, v3)` and flips its normal
//! back: the same triangle.)
//!
//! A base triangle is half of that square: quads on the diagonal (`x + y = N - 1`) hold a lower
//! cell only, and quads beyond it nothing. Grids are rectangles, so each base triangle is cut
//! into bands of `H` quad rows ([`band_height`]), each a grid as wide as its bottom row. Grid
//! vertices beyond the triangle (`x + y > N`) repeat their row's last vertex `(N - y, y)` bit
//! for bit, which makes every triangle of a quad that is not a cell have two equal vertices:
//! its normal is exactly zero, and Embree (both its default and robust tests) rejects a zero
//! denominator, so it is never hit. What differs from `pretess`: nothing in the surface; the
//! memory holds those repeated vertices and the rows shared by two bands twice (both
//! [`layout`]), and Embree's BVH spans the degenerate quads (at most `H / N` of the quads).
//!
//! Hits report `primID` = the grid (`prim * bands + band`) and `u`, `v` over the whole grid;
//! [`locate`] maps them back to a base triangle and cell.

use glam::Vec3;
use rayon::prelude::*;

use crate::displacement::Displacement;
use crate::embree::{Device, Geometry, GeometryKind, Scene};
use crate::error::{Error, Result};
use crate::ffi;
use crate::grid::Cell;
use crate::mesh::DisplacedMesh;

/// Embree's largest grid side, in vertices.
const MAX_SIDE: u32 = 32767;

/// How a base triangle at resolution `n` is cut into grids.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// The grid resolution N.
    pub n: u32,
    /// Quad rows per band (the last band may have fewer).
    pub band: u32,
    /// Bands (grids) per base triangle.
    pub bands: u32,
    /// Vertices stored per base triangle, repeats included.
    pub vertices: u64,
}

/// The bands of a layout: `(first vertex row y0, quad rows h)`.
fn bands(n: u32, band: u32) -> impl Iterator<Item = (u32, u32)> {
    (0..n)
        .step_by(band as usize)
        .map(move |y0| (y0, band.min(n - y0)))
}

fn vertices_of(n: u32, band: u32) -> u64 {
    bands(n, band)
        .map(|(y0, h)| (h as u64 + 1) * (n - y0 + 1) as u64)
        .sum()
}

/// Embree's leaves of the grids: sub-grids of up to 2 x 2 quads (3 x 3 vertices).
fn subgrids_of(n: u32, band: u32) -> u64 {
    bands(n, band)
        .map(|(y0, h)| (n - y0).div_ceil(2) as u64 * h.div_ceil(2) as u64)
        .sum()
}

/// The band height for resolution `n`: the one that stores the fewest bytes, counting 12 per
/// vertex and, for Embree's BVH, about 16 per sub-grid of 2 x 2 quads (a rough figure: it only
/// ranks the choices). Tall bands waste the degenerate quads beyond the diagonal (about `N H /
/// 2`), short ones repeat the rows two bands share (about `N² / 2H` vertices) and leave
/// sub-grids half full, so it lands near `sqrt(N)`: 6 at N = 64, 28 at N = 1024.
pub fn band_height(n: u32) -> u32 {
    (1..=n.max(1))
        .min_by_key(|&h| {
            (
                12 * vertices_of(n, h) + 16 * subgrids_of(n, h),
                u32::MAX - h,
            )
        })
        .unwrap_or(1)
}

/// The layout at resolution `n`.
pub fn layout(n: u32) -> Layout {
    let band = band_height(n);
    Layout {
        n,
        band,
        bands: n.div_ceil(band),
        vertices: vertices_of(n, band),
    }
}

/// Bytes of the vertex and grid buffers for `triangles` base triangles at resolution `n`
/// (Embree's BVH comes on top).
pub fn buffer_bytes(triangles: usize, n: u32) -> u64 {
    let l = layout(n);
    triangles as u64 * (l.vertices * 12 + l.bands as u64 * 12)
}

/// The grid vertices of base triangle `prim`, band after band, rows bottom (`y = y0`) up, with
/// the points beyond the triangle repeating their row's last vertex; and the grids.
pub fn grids<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    prim: u32,
    l: &Layout,
) -> (Vec<Vec3>, Vec<ffi::RTCGrid>) {
    let n = l.n as i32;
    // Each grid vertex of the triangle once: row y holds x = 0..=N - y.
    let row_start = |y: i32| (y * (n + 1) - y * (y - 1) / 2) as usize;
    let mut real = Vec::with_capacity(((n + 1) * (n + 2) / 2) as usize);
    for y in 0..=n {
        for x in 0..=n - y {
            real.push(mesh.surface_vertex(prim, &[n - x - y, x, y]).point);
        }
    }
    let mut points = Vec::with_capacity(l.vertices as usize);
    let mut out = Vec::with_capacity(l.bands as usize);
    for (y0, h) in bands(l.n, l.band) {
        let width = l.n - y0 + 1;
        out.push(ffi::RTCGrid {
            startVertexID: points.len() as u32,
            stride: width,
            width: width as u16,
            height: (h + 1) as u16,
        });
        for y in y0 as i32..=(y0 + h) as i32 {
            for x in 0..width as i32 {
                let x = x.min(n - y);
                points.push(real[row_start(y) + x as usize]);
            }
        }
    }
    (points, out)
}

/// The grid geometry of `mesh`, refusing when its buffers would exceed `budget_bytes` or a
/// grid would be wider than Embree allows.
pub fn geometry<D: Displacement>(
    device: &Device,
    mesh: &DisplacedMesh<D>,
    budget_bytes: u64,
) -> Result<Geometry> {
    let l = layout(mesh.n());
    if mesh.n() + 1 > MAX_SIDE {
        return Err(Error::InvalidArgument(format!(
            "grid at N = {}: Embree's grids are at most {MAX_SIDE} vertices wide",
            mesh.n()
        )));
    }
    let bytes = buffer_bytes(mesh.triangle_count(), mesh.n());
    let total = mesh.triangle_count() as u64 * l.vertices;
    if bytes > budget_bytes || total > u32::MAX as u64 {
        return Err(Error::TooLarge {
            what: format!(
                "grid at N = {} of {} triangles",
                mesh.n(),
                mesh.triangle_count()
            ),
            bytes,
            budget: budget_bytes.min(u32::MAX as u64 * 12),
        });
    }
    let per: Vec<(Vec<Vec3>, Vec<ffi::RTCGrid>)> = (0..mesh.triangle_count() as u32)
        .into_par_iter()
        .map(|prim| grids(mesh, prim, &l))
        .collect();
    let mut points: Vec<[f32; 3]> = Vec::with_capacity(total as usize);
    let mut all = Vec::with_capacity(mesh.triangle_count() * l.bands as usize);
    for (p, g) in per {
        let base = points.len() as u32;
        points.extend(p.iter().map(|v| v.to_array()));
        all.extend(g.into_iter().map(|g| ffi::RTCGrid {
            startVertexID: g.startVertexID + base,
            ..g
        }));
    }
    let mut g = Geometry::new(device, GeometryKind::Grid)?;
    g.set_buffer(
        ffi::RTC_BUFFER_TYPE_VERTEX,
        0,
        ffi::RTC_FORMAT_FLOAT3,
        &points,
    )?;
    g.set_buffer(ffi::RTC_BUFFER_TYPE_GRID, 0, ffi::RTC_FORMAT_GRID, &all)?;
    Ok(g)
}

/// A committed scene holding `mesh`'s microtriangles as Embree grids, with scene `flags`.
pub fn scene<D: Displacement>(
    device: &Device,
    mesh: &DisplacedMesh<D>,
    budget: u64,
    flags: ffi::RTCSceneFlags,
) -> Result<Scene> {
    let mut scene = Scene::new(device)?;
    scene.set_flags(flags);
    scene.attach(geometry(device, mesh, budget)?)?;
    scene.commit()?;
    Ok(scene)
}

/// The base triangle and cell of a grid hit (`primID`, and `u`, `v` over the grid) at
/// resolution `n`. On a cell's edge the rounding of Embree's `u`, `v` may pick either side.
pub fn locate(prim_id: u32, u: f32, v: f32, n: u32) -> (u32, Cell) {
    let l = layout(n);
    let (prim, band) = (prim_id / l.bands, prim_id % l.bands);
    let y0 = band * l.band;
    let h = l.band.min(n - y0);
    let fx = (u.clamp(0.0, 1.0) as f64) * (n - y0) as f64;
    let fy = (v.clamp(0.0, 1.0) as f64) * h as f64;
    let x = (fx.floor() as u32).min(n - y0 - 1);
    let y = (fy.floor() as u32).min(h - 1);
    let (x, y, upper) = {
        let (dx, dy) = (fx - x as f64, fy - y as f64);
        let yy = y0 + y;
        // Beyond the diagonal only the lower cell exists.
        let upper = dx + dy > 1.0 && x + yy + 2 <= n;
        (x.min(n - 1 - yy), yy, upper)
    };
    let k = y;
    let j = x;
    let i = n - 1 - j - k - upper as u32;
    (prim, Cell { i, j, k, upper })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_cover_every_row_once() {
        for n in [1, 2, 3, 7, 16, 64, 100, 1024] {
            let l = layout(n);
            let rows: u32 = bands(n, l.band).map(|(_, h)| h).sum();
            assert_eq!(rows, n, "N = {n}");
            assert_eq!(bands(n, l.band).count() as u32, l.bands, "N = {n}");
            // The layout never stores more than the full square would.
            assert!(
                l.vertices <= (n as u64 + 1).pow(2) + n as u64 + 1,
                "N = {n}: {l:?}"
            );
        }
    }
}
