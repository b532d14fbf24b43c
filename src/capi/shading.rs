//! `mw_shader`: shading data (smooth normal, base normal, uv, tangents) at the hits Embree
//! reports on a mesh's geometries.

use std::ffi::c_uint;

use super::displacement::CDisplacement;
use super::mesh::{MwMesh, check_hit, mesh_ref};
use super::{Failure, MwStatus, guard, guard_void, out_slot, out_value};
use crate::shading::{Shader, Tangents};

/// The opaque `mw_shader`: a [`Shader`] holding one share of its mesh.
pub struct MwShader {
    pub(crate) shader: Shader<CDisplacement>,
}

/// `MW_TANGENTS_UV`: `dpdu`, `dpdv` are the displaced surface's derivatives along the uv.
pub const MW_TANGENTS_UV: u32 = 0;
/// `MW_TANGENTS_FRAME`: `dpdu`, `dpdv` are an orthonormal frame around the smooth normal.
pub const MW_TANGENTS_FRAME: u32 = 1;

/// `mw_shading`: what a renderer shades a hit with (see [`crate::Shading`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MwShading {
    /// The hit point on its microtriangle.
    pub point: [f32; 3],
    /// The displaced surface's smooth shading normal (unit).
    pub normal: [f32; 3],
    /// The hit microtriangle's own normal (unit).
    pub geometric_normal: [f32; 3],
    /// The base mesh's interpolated vertex normal (unit).
    pub base_normal: [f32; 3],
    /// The base mesh's interpolated texture coordinate (0, 0 when it has none).
    pub uv: [f32; 2],
    /// Tangent along u.
    pub dpdu: [f32; 3],
    /// Tangent along v.
    pub dpdv: [f32; 3],
    /// [`MW_TANGENTS_UV`] or [`MW_TANGENTS_FRAME`].
    pub tangents: u32,
    /// The hit microtriangle's cell `(i, j, k)`.
    pub i: u32,
    /// The cell's `j` index.
    pub j: u32,
    /// The cell's `k` index.
    pub k: u32,
    /// 1 for an upper cell, 0 for a lower one.
    pub upper: u32,
    /// The microtriangle's number within its base triangle.
    pub index: u32,
}

/// `mw_shader_new`: a shader for the mesh (welds its vertices, finds each one's triangles).
///
/// # Safety
/// `mesh` is NULL or a live handle from `mw_mesh_new`; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_shader_new(mesh: *const MwMesh, out: *mut *mut MwShader) -> MwStatus {
    guard("mw_shader_new", || {
        // SAFETY: `out` is NULL or writable (the contract).
        let out = unsafe { out_slot(out, "out") }?;
        // SAFETY: `mesh` is NULL or live (the contract).
        let mesh = unsafe { mesh_ref(mesh) }?;
        *out = Box::into_raw(Box::new(MwShader {
            shader: Shader::new(mesh.clone()),
        }));
        Ok(())
    })
}

/// `mw_shader_shade`: the shading data at a hit's `(primID, u, v)`.
///
/// # Safety
/// `shader` is NULL or a live handle from `mw_shader_new`; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_shader_shade(
    shader: *const MwShader,
    prim: c_uint,
    u: f32,
    v: f32,
    out: *mut MwShading,
) -> MwStatus {
    guard("mw_shader_shade", || {
        // SAFETY: `out` is NULL or writable (the contract).
        let out = unsafe { out_value(out, "out", MwShading::default()) }?;
        if shader.is_null() {
            return Err(Failure::null("shader"));
        }
        // SAFETY: a live handle per the contract.
        let shader = unsafe { &(*shader).shader };
        let mesh = shader.mesh();
        check_hit(mesh, prim, u, v)?;
        let s = shader.shade(prim, u, v)?;
        *out = MwShading {
            point: s.point.to_array(),
            normal: s.normal.to_array(),
            geometric_normal: s.geometric_normal.to_array(),
            base_normal: s.base_normal.to_array(),
            uv: s.uv.to_array(),
            dpdu: s.dpdu.to_array(),
            dpdv: s.dpdv.to_array(),
            tangents: match s.tangents {
                Tangents::Uv => MW_TANGENTS_UV,
                Tangents::Frame => MW_TANGENTS_FRAME,
            },
            i: s.cell.i,
            j: s.cell.j,
            k: s.cell.k,
            upper: s.cell.upper as u32,
            index: s.cell.index(mesh.n()),
        };
        Ok(())
    })
}

/// `mw_shader_free`: releases the handle (and its share of the mesh).
///
/// # Safety
/// `shader` is NULL or a handle from `mw_shader_new`, not freed yet, that no other thread is
/// using.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_shader_free(shader: *mut MwShader) {
    guard_void("mw_shader_free", || {
        if !shader.is_null() {
            // SAFETY: a handle made by `Box::into_raw` in `mw_shader_new`, freed once (contract).
            drop(unsafe { Box::from_raw(shader) });
        }
    })
}
