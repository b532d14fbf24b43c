//! `mw_mesh`: a displaced mesh from caller arrays, its geometries in the caller's Embree scenes,
//! and queries of the hits Embree reports for it.

use std::ffi::c_uint;
use std::sync::Arc;

use glam::{Vec2, Vec3};

use super::displacement::{CDisplacement, MwDisplacement};
use super::{Failure, MwStatus, array, guard, guard_void, out_slot, out_value};
use crate::cache::CacheStats;
use crate::embed;
use crate::ffi;
use crate::grid::Cell;
use crate::mesh::{DisplacedMesh, MeshData, MeshStats};

/// `MW_CACHE_BYTES_DEFAULT`: `mw_mesh_options.cache_bytes` asking for the default height cache
/// limit ([`crate::cache::DEFAULT_CACHE_BYTES`]).
pub const MW_CACHE_BYTES_DEFAULT: u64 = u64::MAX;

/// `mw_mesh_options`: how `mw_mesh_new_with_options` builds a mesh. `size` is
/// `sizeof(mw_mesh_options)` as the caller's header defines it, so that later fields can be
/// added at the end.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MwMeshOptions {
    /// `sizeof(mw_mesh_options)`.
    pub size: usize,
    /// The grid resolution `N`.
    pub n: u32,
    /// Patches per side (dividing `N`), or 0 for the automatic choice
    /// ([`crate::patch::auto_per_side`]).
    pub patches_per_side: u32,
    /// 1: walks descend through the hierarchy inside large patches (the default); 0: off.
    pub hierarchy: u32,
    /// Must be 0: makes the padding before `cache_bytes` explicit, so C and Rust agree.
    pub reserved: u32,
    /// The height cache's byte limit ([`MW_CACHE_BYTES_DEFAULT`]: the default; 0: no cache).
    /// Values above `usize::MAX` clamp to it.
    pub cache_bytes: u64,
}

/// `mw_route_stats`: how many base triangles take each route ([`MeshStats`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MwRouteStats {
    /// Base triangles.
    pub triangles: u64,
    /// Traced by the walk.
    pub walk: u64,
    /// Traced by the general route, for any of the reasons below.
    pub general: u64,
    /// General route: vertex normals on both sides of the face.
    pub normals_across_face: u64,
    /// General route: columns crossing within the height range.
    pub columns_cross: u64,
    /// General route: walls twisting past rounding.
    pub twisted_walls: u64,
    /// General route: rounding spanning cells.
    pub rounding: u64,
}

impl From<MeshStats> for MwRouteStats {
    fn from(s: MeshStats) -> MwRouteStats {
        MwRouteStats {
            triangles: s.triangles,
            walk: s.walk,
            general: s.general,
            normals_across_face: s.normals_across_face,
            columns_cross: s.columns_cross,
            twisted_walls: s.twisted_walls,
            rounding: s.rounding,
        }
    }
}

/// `mw_cache_stats`: the height cache's footprint and lookups ([`CacheStats`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MwCacheStats {
    /// Bytes the cache holds.
    pub bytes: u64,
    /// Lookups that found their tile.
    pub hits: u64,
    /// Lookups that did not.
    pub misses: u64,
}

impl From<CacheStats> for MwCacheStats {
    fn from(s: CacheStats) -> MwCacheStats {
        MwCacheStats {
            bytes: s.bytes,
            hits: s.hits,
            misses: s.misses,
        }
    }
}

/// The opaque `mw_mesh`: one share of the mesh. Geometries made from it hold their own.
pub struct MwMesh {
    pub(crate) mesh: Arc<DisplacedMesh<CDisplacement>>,
}

/// `mw_hit_info`: the microtriangle a hit is on, and the texture coordinate there.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MwHitInfo {
    /// The cell's `(i, j, k)` label in the base triangle's grid.
    pub i: u32,
    /// The cell's `j` index.
    pub j: u32,
    /// The cell's `k` index.
    pub k: u32,
    /// 1 for an upper cell (`i + j + k = N - 2`), 0 for a lower one (`N - 1`).
    pub upper: u32,
    /// The microtriangle's number in `0 .. N*N - 1` within its base triangle.
    pub index: u32,
    /// The interpolated texture coordinate (0, 0 when the mesh has none).
    pub uv: [f32; 2],
}

/// The mesh behind a handle.
///
/// # Safety
/// `mesh` is NULL or a live handle from `mw_mesh_new`.
pub(crate) unsafe fn mesh_ref<'a>(
    mesh: *const MwMesh,
) -> Result<&'a Arc<DisplacedMesh<CDisplacement>>, Failure> {
    if mesh.is_null() {
        return Err(Failure::null("mesh"));
    }
    // SAFETY: a live handle per the contract.
    Ok(unsafe { &(*mesh).mesh })
}

/// `mw_mesh_new`: validates the arrays and builds the mesh with the default options.
///
/// # Safety
/// Each pointer is NULL or points to the number of readable items the header gives it
/// (`uvs` may be NULL: no texture coordinates); `out` is NULL or writable.
#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn mw_mesh_new(
    positions: *const f32,
    normals: *const f32,
    uvs: *const f32,
    vertex_count: usize,
    indices: *const u32,
    triangle_count: usize,
    n: u32,
    displacement: *const MwDisplacement,
    out: *mut *mut MwMesh,
) -> MwStatus {
    let arrays = Arrays {
        positions,
        normals,
        uvs,
        vertex_count,
        indices,
        triangle_count,
    };
    let settings = || Ok(Settings::defaults(n));
    // SAFETY: the function's contract.
    unsafe { new_mesh("mw_mesh_new", &arrays, settings, displacement, out) }
}

/// `mw_mesh_new_with_options`: as `mw_mesh_new`, with the resolution, patches, hierarchy and
/// height cache limit from `options`.
///
/// # Safety
/// As `mw_mesh_new`; `options` is NULL or points to a readable `mw_mesh_options` of at least
/// the `size` it gives.
#[unsafe(no_mangle)]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn mw_mesh_new_with_options(
    positions: *const f32,
    normals: *const f32,
    uvs: *const f32,
    vertex_count: usize,
    indices: *const u32,
    triangle_count: usize,
    options: *const MwMeshOptions,
    displacement: *const MwDisplacement,
    out: *mut *mut MwMesh,
) -> MwStatus {
    let arrays = Arrays {
        positions,
        normals,
        uvs,
        vertex_count,
        indices,
        triangle_count,
    };
    // SAFETY: `options` is NULL or readable (the contract).
    let settings = || unsafe { Settings::read(options) };
    // SAFETY: the function's contract.
    unsafe {
        new_mesh(
            "mw_mesh_new_with_options",
            &arrays,
            settings,
            displacement,
            out,
        )
    }
}

/// The caller's mesh arrays, as `mw_mesh_new` takes them.
struct Arrays {
    positions: *const f32,
    normals: *const f32,
    uvs: *const f32,
    vertex_count: usize,
    indices: *const u32,
    triangle_count: usize,
}

/// How a constructor builds the mesh: `mw_mesh_new`'s defaults, or read from `mw_mesh_options`.
struct Settings {
    n: u32,
    patches: Option<u32>,
    hierarchy: bool,
    cache_bytes: Option<usize>,
}

impl Settings {
    /// What `mw_mesh_new` uses (`MW_MESH_OPTIONS_INIT(n)`).
    fn defaults(n: u32) -> Settings {
        Settings {
            n,
            patches: None,
            hierarchy: true,
            cache_bytes: None,
        }
    }

    /// The caller's options, checked.
    ///
    /// # Safety
    /// `options` is NULL or points to a readable `mw_mesh_options` of at least the `size` it
    /// gives.
    unsafe fn read(options: *const MwMeshOptions) -> Result<Settings, Failure> {
        if options.is_null() {
            return Err(Failure::null("options"));
        }
        if !options.is_aligned() {
            return Err(Failure::invalid("options is not aligned"));
        }
        // SAFETY: non-null and aligned; the caller's `size` is read first, the rest only once
        // it says the struct is this one.
        let size = unsafe { (*options).size };
        if size != std::mem::size_of::<MwMeshOptions>() {
            return Err(Failure::invalid(format!(
                "options->size is {size}, not sizeof(mw_mesh_options) = {}",
                std::mem::size_of::<MwMeshOptions>()
            )));
        }
        // SAFETY: a whole readable struct per the contract and its size.
        let o = unsafe { *options };
        let hierarchy = match o.hierarchy {
            0 => false,
            1 => true,
            h => {
                return Err(Failure::invalid(format!(
                    "options->hierarchy is {h}, not 0 or 1"
                )));
            }
        };
        if o.reserved != 0 {
            return Err(Failure::invalid(format!(
                "options->reserved is {}, not 0",
                o.reserved
            )));
        }
        Ok(Settings {
            n: o.n,
            patches: (o.patches_per_side != 0).then_some(o.patches_per_side),
            hierarchy,
            cache_bytes: (o.cache_bytes != MW_CACHE_BYTES_DEFAULT)
                .then(|| usize::try_from(o.cache_bytes).unwrap_or(usize::MAX)),
        })
    }
}

/// The body of the constructor `name`: checks `out`, then the settings, the displacement and
/// the arrays, and builds the mesh into `out`.
///
/// # Safety
/// As `mw_mesh_new`.
unsafe fn new_mesh(
    name: &str,
    arrays: &Arrays,
    settings: impl FnOnce() -> Result<Settings, Failure>,
    displacement: *const MwDisplacement,
    out: *mut *mut MwMesh,
) -> MwStatus {
    guard(name, || {
        // SAFETY: `out` is NULL or writable (the contract).
        let out = unsafe { out_slot(out, "out") }?;
        let settings = settings()?;
        if displacement.is_null() {
            return Err(Failure::null("displacement"));
        }
        // SAFETY: a live handle per the contract.
        let displacement = unsafe { &(*displacement).displacement };
        // SAFETY: the contract.
        let data = unsafe { mesh_data(arrays) }?;
        if let Some(count) = displacement.bounds_count()
            && count != arrays.triangle_count
        {
            return Err(Failure::invalid(format!(
                "the callback displacement has bounds for {count} triangles but the mesh has \
                 {}",
                arrays.triangle_count
            )));
        }
        let mut builder = DisplacedMesh::builder(data, displacement.clone())
            .resolution(settings.n)
            .hierarchy(settings.hierarchy);
        if let Some(p) = settings.patches {
            builder = builder.patches(p);
        }
        if let Some(limit) = settings.cache_bytes {
            builder = builder.cache_bytes(limit);
        }
        *out = Box::into_raw(Box::new(MwMesh {
            mesh: Arc::new(builder.build()?),
        }));
        Ok(())
    })
}

/// The caller's arrays, checked and copied.
///
/// # Safety
/// Each pointer is NULL or points to the number of readable items the header gives it.
unsafe fn mesh_data(arrays: &Arrays) -> Result<MeshData, Failure> {
    let &Arrays {
        positions,
        normals,
        uvs,
        vertex_count,
        indices,
        triangle_count,
    } = arrays;
    let floats = |k: usize| {
        vertex_count
            .checked_mul(k)
            .ok_or_else(|| Failure::invalid(format!("vertex_count {vertex_count} is too large")))
    };
    // SAFETY: each array is NULL or holds the count of readable floats the header gives it
    // (the contract); `array` checks NULL, alignment and size before making a slice.
    let p = unsafe { array(positions, floats(3)?, "positions") }?;
    // SAFETY: as above.
    let nv = unsafe { array(normals, floats(3)?, "normals") }?;
    let uv = if uvs.is_null() {
        None
    } else {
        // SAFETY: as above.
        Some(unsafe { array(uvs, floats(2)?, "uvs") }?)
    };
    let index_count = triangle_count
        .checked_mul(3)
        .ok_or_else(|| Failure::invalid(format!("triangle_count {triangle_count} is too large")))?;
    // SAFETY: as above, `3 * triangle_count` indices.
    let idx = unsafe { array(indices, index_count, "indices") }?;
    let vec3 = |a: &[f32]| a.chunks_exact(3).map(Vec3::from_slice).collect();
    Ok(MeshData {
        positions: vec3(p),
        normals: vec3(nv),
        uvs: uv.map(|a| a.chunks_exact(2).map(Vec2::from_slice).collect()),
        triangles: idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
    })
}

/// `mw_mesh_free`: releases the handle. Safe at any time: geometries made from the mesh keep
/// their own reference.
///
/// # Safety
/// `mesh` is NULL or a handle from `mw_mesh_new`, not freed yet.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_free(mesh: *mut MwMesh) {
    guard_void("mw_mesh_free", || {
        if !mesh.is_null() {
            // SAFETY: a handle made by `Box::into_raw` in `mw_mesh_new`, freed once (contract).
            drop(unsafe { Box::from_raw(mesh) });
        }
    })
}

/// Writes `value` to the caller's `out` (zeroed first, so that a failure leaves it zeroed).
///
/// # Safety
/// `mesh` is NULL or live; `out` is NULL or writable.
unsafe fn write_stats<T: Copy + Default>(
    mesh: *const MwMesh,
    out: *mut T,
    value: impl FnOnce(&DisplacedMesh<CDisplacement>) -> T,
) -> Result<(), Failure> {
    // SAFETY: `out` is NULL or writable (the contract).
    let out = unsafe { out_value(out, "out", T::default()) }?;
    // SAFETY: the function's contract.
    let mesh = unsafe { mesh_ref(mesh) }?;
    *out = value(mesh);
    Ok(())
}

/// `mw_mesh_stats`: how many of the mesh's triangles the walk traces, how many the general
/// route, and why.
///
/// # Safety
/// `mesh` is NULL or live; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_stats(mesh: *const MwMesh, out: *mut MwRouteStats) -> MwStatus {
    guard("mw_mesh_stats", || {
        // SAFETY: the function's contract.
        unsafe { write_stats(mesh, out, |m| m.stats().into()) }
    })
}

/// `mw_mesh_cache_stats`: the height cache's footprint, hits and misses so far.
///
/// # Safety
/// `mesh` is NULL or live; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_cache_stats(
    mesh: *const MwMesh,
    out: *mut MwCacheStats,
) -> MwStatus {
    guard("mw_mesh_cache_stats", || {
        // SAFETY: the function's contract.
        unsafe { write_stats(mesh, out, |m| m.cache_stats().into()) }
    })
}

/// `mw_mesh_attach`: makes a geometry of the mesh on the scene's device and attaches it.
///
/// # Safety
/// `mesh` is NULL or live; `scene` is NULL or a live `RTCScene` that is not being committed or
/// traced; `out_geom_id` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_attach(
    mesh: *const MwMesh,
    scene: ffi::RTCScene,
    out_geom_id: *mut c_uint,
) -> MwStatus {
    guard("mw_mesh_attach", || {
        let invalid = ffi::RTC_INVALID_GEOMETRY_ID;
        // SAFETY: `out_geom_id` is NULL or writable (the contract).
        let out = unsafe { out_value(out_geom_id, "out_geom_id", invalid) }?;
        // SAFETY: the function's contract.
        let mesh = unsafe { mesh_ref(mesh) }?;
        if scene.is_null() {
            return Err(Failure::null("scene"));
        }
        // SAFETY: a live scene, not being committed or traced (the contract).
        *out = unsafe { embed::attach(scene, mesh.clone()) }?;
        Ok(())
    })
}

/// `mw_detach`: detaches a geometry attached by `mw_mesh_attach` and frees its state.
///
/// # Safety
/// `scene` is NULL or a live `RTCScene` that is not being committed or traced.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_detach(scene: ffi::RTCScene, geom_id: c_uint) -> MwStatus {
    guard("mw_detach", || {
        if scene.is_null() {
            return Err(Failure::null("scene"));
        }
        // SAFETY: the function's contract; `detach` checks the pair is registered before it
        // touches the scene.
        unsafe { embed::detach(scene, geom_id) }?;
        Ok(())
    })
}

/// `mw_mesh_new_geometry`: a committed geometry of the mesh on `device`, owned by the caller.
///
/// # Safety
/// `mesh` is NULL or live; `device` is NULL or a live `RTCDevice`; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_new_geometry(
    mesh: *const MwMesh,
    device: ffi::RTCDevice,
    out: *mut ffi::RTCGeometry,
) -> MwStatus {
    guard("mw_mesh_new_geometry", || {
        // SAFETY: `out` is NULL or writable (the contract).
        let out = unsafe { out_slot(out, "out") }?;
        // SAFETY: `mesh` is NULL or live (the contract).
        let mesh = unsafe { mesh_ref(mesh) }?;
        if device.is_null() {
            return Err(Failure::null("device"));
        }
        // SAFETY: a live device per the contract.
        *out = unsafe { embed::new_geometry(device, mesh.clone()) }?;
        Ok(())
    })
}

/// `mw_geometry_release`: gives back a geometry from `mw_mesh_new_geometry`.
///
/// # Safety
/// No scene can trace `geometry` any more (see the header).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_geometry_release(geometry: ffi::RTCGeometry) -> MwStatus {
    guard("mw_geometry_release", || {
        if geometry.is_null() {
            return Err(Failure::null("geometry"));
        }
        // SAFETY: the function's contract; `release_geometry` checks the handle is registered
        // before it touches it.
        unsafe { embed::release_geometry(geometry) }?;
        Ok(())
    })
}

/// Checks that `prim` is a triangle of `mesh`.
fn check_prim(mesh: &DisplacedMesh<CDisplacement>, prim: c_uint) -> Result<(), Failure> {
    if (prim as usize) < mesh.triangle_count() {
        Ok(())
    } else {
        Err(Failure::new(
            MwStatus::IndexOutOfRange,
            format!(
                "prim {prim} is out of range: the mesh has {} triangles",
                mesh.triangle_count()
            ),
        ))
    }
}

/// Checks that `(prim, u, v)` can be a hit on `mesh`: a triangle of it, finite barycentrics.
pub(crate) fn check_hit(
    mesh: &DisplacedMesh<CDisplacement>,
    prim: c_uint,
    u: f32,
    v: f32,
) -> Result<(), Failure> {
    check_prim(mesh, prim)?;
    if u.is_finite() && v.is_finite() {
        Ok(())
    } else {
        Err(Failure::new(
            MwStatus::NonFinite,
            format!("u and v are not both finite: ({u}, {v})"),
        ))
    }
}

/// `mw_mesh_hit`: the microtriangle and texture coordinate at a hit's `(primID, u, v)`.
///
/// # Safety
/// `mesh` is NULL or live; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_hit(
    mesh: *const MwMesh,
    prim: c_uint,
    u: f32,
    v: f32,
    out: *mut MwHitInfo,
) -> MwStatus {
    guard("mw_mesh_hit", || {
        // SAFETY: `out` is NULL or writable (the contract).
        let out = unsafe { out_value(out, "out", MwHitInfo::default()) }?;
        // SAFETY: the function's contract.
        let mesh = unsafe { mesh_ref(mesh) }?;
        check_hit(mesh, prim, u, v)?;
        let n = mesh.n();
        let w = [1.0 - u as f64 - v as f64, u as f64, v as f64];
        let cell = Cell::containing(w, n);
        let uv = mesh.uv_at(prim, u, v);
        *out = MwHitInfo {
            i: cell.i,
            j: cell.j,
            k: cell.k,
            upper: cell.upper as u32,
            index: cell.index(n),
            uv: uv.to_array(),
        };
        Ok(())
    })
}

/// `mw_mesh_microtriangle`: the three displaced vertices of microtriangle `index` of `prim`.
///
/// # Safety
/// `mesh` is NULL or live; `out_vertices` is NULL or 9 writable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_mesh_microtriangle(
    mesh: *const MwMesh,
    prim: c_uint,
    index: u32,
    out_vertices: *mut f32,
) -> MwStatus {
    guard("mw_mesh_microtriangle", || {
        let out_vertices = out_vertices.cast::<[f32; 9]>();
        // SAFETY: `out_vertices` is NULL or 9 writable floats (the contract), as aligned as one.
        let out = unsafe { out_value(out_vertices, "out_vertices", [0.0; 9]) }?;
        // SAFETY: the function's contract.
        let mesh = unsafe { mesh_ref(mesh) }?;
        check_prim(mesh, prim)?;
        let n = mesh.n();
        let cells = n as u64 * n as u64;
        if index as u64 >= cells {
            return Err(Failure::new(
                MwStatus::IndexOutOfRange,
                format!(
                    "microtriangle index {index} is out of range: with N = {n} a triangle has \
                     {cells} microtriangles"
                ),
            ));
        }
        let cell = Cell::from_index(index, n);
        for (l, g) in cell.vertices().iter().enumerate() {
            let p = mesh.surface_vertex(prim, g).point;
            out[3 * l..3 * l + 3].copy_from_slice(&p.to_array());
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use std::ptr::{null, null_mut};

    use super::*;
    use crate::capi::mw_displacement_constant;

    /// A mesh of one triangle through `mw_mesh_new_with_options`.
    fn with_options(n: u32, patches_per_side: u32, hierarchy: u32) -> *mut MwMesh {
        let positions = [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let normals = [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        let indices = [0u32, 1, 2];
        let options = MwMeshOptions {
            size: std::mem::size_of::<MwMeshOptions>(),
            n,
            patches_per_side,
            hierarchy,
            reserved: 0,
            cache_bytes: MW_CACHE_BYTES_DEFAULT,
        };
        let (mut d, mut mesh) = (null_mut(), null_mut());
        // SAFETY: `d` is writable; the arrays hold 3 vertices and 1 triangle.
        unsafe {
            assert_eq!(mw_displacement_constant(0.1, &mut d), MwStatus::Ok);
            let status = mw_mesh_new_with_options(
                positions.as_ptr(),
                normals.as_ptr(),
                null(),
                3,
                indices.as_ptr(),
                1,
                &options,
                d,
                &mut mesh,
            );
            crate::capi::mw_displacement_free(d);
            assert_eq!(status, MwStatus::Ok);
        }
        mesh
    }

    #[test]
    fn options_reach_the_mesh() {
        for (n, patches, hierarchy, want_patches, splits) in [
            (1024, 0, 1, crate::patch::auto_per_side(1024, 1), true),
            (1024, 1, 1, 1, true),
            (1024, 1, 0, 1, false),
            (48, 3, 1, 3, false),
        ] {
            let handle = with_options(n, patches, hierarchy);
            // SAFETY: a live handle from `with_options`.
            let mesh = unsafe { &(*handle).mesh };
            assert_eq!(mesh.n(), n);
            assert_eq!(mesh.patches_per_side(), want_patches);
            if patches == 1 {
                assert_eq!(mesh.splits(&mesh.patch(0)), splits, "{hierarchy}");
            }
            // SAFETY: freed once.
            unsafe { mw_mesh_free(handle) };
        }
    }
}
