//! `pretess`: the exact reference. The same microtriangles the walk tests, written out as an
//! ordinary Embree triangle mesh, so that the two can be compared hit for hit.
//!
//! Triangle `prim * N² + cell.index(N)` is the microtriangle of cell `cell` of base triangle
//! `prim`, with its vertices in [`Cell::vertices`] order and positions from
//! [`DisplacedMesh::surface_vertex`], bit for bit what the walk computes.

use glam::Vec3;
use rayon::prelude::*;

use crate::displacement::Displacement;
use crate::embree::{Device, Geometry, GeometryKind};
use crate::error::{Error, Result};
use crate::grid::Cell;
use crate::mesh::DisplacedMesh;

/// Bytes of the vertex and index buffers `pretess` needs for `mesh` (Embree's BVH comes on top:
/// about as much again).
pub fn buffer_bytes<D: Displacement>(mesh: &DisplacedMesh<D>) -> u64 {
    let n = mesh.n() as u64;
    let tris = mesh.triangle_count() as u64;
    tris * ((n + 1) * (n + 2) / 2 * 12 + n * n * 12)
}

/// The microtriangles of base triangle `prim`: its grid vertices' displaced points and the
/// cells' vertex indices into them, in cell-index order.
pub fn microtriangles<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    prim: u32,
) -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let n = mesh.n() as i32;
    // Grid vertex (p, q, r) is number row_start(p) + q, rows of decreasing length N + 1 - p.
    let row_start = |p: i32| (p * (n + 1) - p * (p - 1) / 2) as u32;
    let mut points = Vec::with_capacity(((n + 1) * (n + 2) / 2) as usize);
    for p in 0..=n {
        for q in 0..=n - p {
            points.push(mesh.surface_vertex(prim, &[p, q, n - p - q]).point);
        }
    }
    let cells = (0..mesh.n() * mesh.n())
        .map(|index| {
            Cell::from_index(index, mesh.n())
                .vertices()
                .map(|g| row_start(g[0]) + g[1] as u32)
        })
        .collect();
    (points, cells)
}

/// Builds the pre-tessellated mesh as one Embree triangle geometry, refusing when its buffers
/// would exceed `budget_bytes`.
pub fn geometry<D: Displacement>(
    device: &Device,
    mesh: &DisplacedMesh<D>,
    budget_bytes: u64,
) -> Result<Geometry> {
    let bytes = buffer_bytes(mesh);
    if bytes > budget_bytes {
        return Err(Error::TooLarge {
            what: format!(
                "pretess at N = {} of {} triangles",
                mesh.n(),
                mesh.triangle_count()
            ),
            bytes,
            budget: budget_bytes,
        });
    }
    let per: Vec<(Vec<Vec3>, Vec<[u32; 3]>)> = (0..mesh.triangle_count() as u32)
        .into_par_iter()
        .map(|prim| microtriangles(mesh, prim))
        .collect();
    let vertex_count: usize = per.iter().map(|(p, _)| p.len()).sum();
    if vertex_count > u32::MAX as usize {
        return Err(Error::TooLarge {
            what: "pretess vertex count".into(),
            bytes: vertex_count as u64,
            budget: u32::MAX as u64,
        });
    }
    let mut points = Vec::with_capacity(vertex_count);
    let mut tris = Vec::with_capacity(mesh.triangle_count() * (mesh.n() * mesh.n()) as usize);
    for (p, t) in per {
        let base = points.len() as u32;
        points.extend(p);
        tris.extend(t.into_iter().map(|c| c.map(|i| i + base)));
    }
    let mut g = Geometry::new(device, GeometryKind::Triangle)?;
    g.set_vertices(&points)?;
    g.set_triangles(&tris)?;
    Ok(g)
}

/// Base triangle and cell of `pretess` triangle `prim_id`.
pub fn locate(prim_id: u32, n: u32) -> (u32, Cell) {
    let per = n * n;
    (prim_id / per, Cell::from_index(prim_id % per, n))
}
