//! `mw_displacement`: the height field of a C mesh, a built-in one or a caller's callback.

use std::ffi::{CStr, c_char, c_uint, c_void};
use std::sync::Arc;

use glam::Vec3;

use super::{Failure, MwStatus, array, finite, guard, guard_void, out_slot};
use crate::displacement::{
    BasePoint, BaseTriangle, Builtin, Constant, Displacement, Fbm, HeightMap, POINT_LANES,
    PointLanes, Sine,
};
use crate::error::Error;

/// `mw_height_fn`: `float height(void *user, unsigned prim, float u, float v, const float p[3])`.
pub type MwHeightFn =
    unsafe extern "C" fn(user: *mut c_void, prim: c_uint, u: f32, v: f32, p: *const f32) -> f32;

/// `mw_heights_fn`: `void heights(void *user, unsigned prim, unsigned count, const float u[8],
/// const float v[8], const float p[24], float out[8])`, `p` by coordinate, then lane.
pub type MwHeightsFn = unsafe extern "C" fn(
    user: *mut c_void,
    prim: c_uint,
    count: c_uint,
    u: *const f32,
    v: *const f32,
    p: *const f32,
    out: *mut f32,
);

/// `mw_free_fn`: `void free_user(void *user)`.
pub type MwFreeFn = unsafe extern "C" fn(user: *mut c_void);

/// The most octaves an fbm displacement may have (more only cost time: by then the octaves'
/// frequencies are far below f32 resolution).
pub const MAX_OCTAVES: u32 = 64;

/// A caller's height function with caller-given per-triangle bounds.
pub struct Callback {
    height: MwHeightFn,
    /// The caller's function for [`POINT_LANES`] points at once, if it gave one.
    heights: Option<MwHeightsFn>,
    user: *mut c_void,
    free_user: Option<MwFreeFn>,
    bounds: Vec<[f32; 2]>,
}

// SAFETY: the header requires `height` to be callable from many threads at once with `user`,
// and `free_user` from any thread (once, when the last reference goes); the bounds are plain
// data. Nothing else is shared.
unsafe impl Send for Callback {}
// SAFETY: as above: `&Callback` only calls `height`, which the caller made thread-safe.
unsafe impl Sync for Callback {}

impl Displacement for Callback {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        let p = at.position.to_array();
        // SAFETY: `height` is the caller's function with its `user` pointer; `p` is three
        // floats alive for the call. A NaN result is clamped by the mesh like any height.
        unsafe { (self.height)(self.user, at.prim, at.bary[1], at.bary[2], p.as_ptr()) }
    }

    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        let Some(heights) = self.heights else {
            for (l, o) in out.iter_mut().enumerate() {
                *o = self.height(&at.point(l));
            }
            return;
        };
        let mut lanes = [0.0f32; POINT_LANES];
        // SAFETY: `heights` is the caller's function with its `user` pointer; `u`, `v` are
        // POINT_LANES floats, `p` 3 * POINT_LANES, `out` room for POINT_LANES, all alive for the
        // call; `count` is at most POINT_LANES.
        unsafe {
            heights(
                self.user,
                at.prim,
                out.len() as c_uint,
                at.bary[1].as_ptr(),
                at.bary[2].as_ptr(),
                at.position.as_flattened().as_ptr(),
                lanes.as_mut_ptr(),
            )
        };
        out.copy_from_slice(&lanes[..out.len()]);
    }

    fn bounds(&self, triangle: &BaseTriangle) -> [f32; 2] {
        // A triangle without bounds (not possible through `mw_mesh_new`, which checks the
        // count) gets invalid ones, which the mesh rejects.
        self.bounds
            .get(triangle.prim as usize)
            .copied()
            .unwrap_or([f32::NAN, f32::NAN])
    }
}

impl Drop for Callback {
    fn drop(&mut self) {
        if let Some(free_user) = self.free_user {
            // SAFETY: the caller's free function, called once, with the pointer it gave.
            unsafe { free_user(self.user) }
        }
    }
}

enum Kind {
    Builtin(Builtin),
    Callback(Callback),
}

/// The displacement of a mesh made through the C ABI: shared (cheap to clone), dispatched by
/// a `match` so that the walk stays monomorphic.
#[derive(Clone)]
pub struct CDisplacement(Arc<Kind>);

impl CDisplacement {
    /// A built-in displacement.
    pub fn builtin(builtin: Builtin) -> CDisplacement {
        CDisplacement(Arc::new(Kind::Builtin(builtin)))
    }

    /// For a callback displacement, the number of triangles it has bounds for.
    pub fn bounds_count(&self) -> Option<usize> {
        match &*self.0 {
            Kind::Builtin(_) => None,
            Kind::Callback(c) => Some(c.bounds.len()),
        }
    }
}

impl Displacement for CDisplacement {
    #[inline]
    fn height(&self, at: &BasePoint) -> f32 {
        match &*self.0 {
            Kind::Builtin(d) => d.height(at),
            Kind::Callback(d) => d.height(at),
        }
    }

    fn bounds(&self, triangle: &BaseTriangle) -> [f32; 2] {
        match &*self.0 {
            Kind::Builtin(d) => d.bounds(triangle),
            Kind::Callback(d) => d.bounds(triangle),
        }
    }

    fn grid_bounds(&self, triangle: &BaseTriangle, side: u32, out: &mut [[f32; 2]]) -> bool {
        match &*self.0 {
            Kind::Builtin(d) => d.grid_bounds(triangle, side, out),
            Kind::Callback(d) => d.grid_bounds(triangle, side, out),
        }
    }

    fn heights(&self, at: &[BasePoint], out: &mut [f32]) {
        match &*self.0 {
            Kind::Builtin(d) => d.heights(at, out),
            Kind::Callback(d) => d.heights(at, out),
        }
    }

    fn heights_lanes(&self, at: &PointLanes, out: &mut [f32]) {
        match &*self.0 {
            Kind::Builtin(d) => d.heights_lanes(at, out),
            Kind::Callback(d) => d.heights_lanes(at, out),
        }
    }
}

/// The opaque `mw_displacement`.
pub struct MwDisplacement {
    pub(crate) displacement: CDisplacement,
}

fn new_handle(kind: Kind) -> *mut MwDisplacement {
    Box::into_raw(Box::new(MwDisplacement {
        displacement: CDisplacement(Arc::new(kind)),
    }))
}

/// `mw_displacement_constant`: the same height everywhere.
///
/// # Safety
/// `out` is NULL or writable (see `include/microwalk.h`).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_constant(
    height: f32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_constant", || {
        // SAFETY: the function's contract.
        let out = unsafe { out_slot(out, "out") }?;
        finite("height", height)?;
        *out = new_handle(Kind::Builtin(Builtin::Constant(Constant(height))));
        Ok(())
    })
}

/// `mw_displacement_sine`: `amplitude * sin(2 pi frequency (p . axis))`.
///
/// # Safety
/// `axis` is NULL or three readable floats; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_sine(
    amplitude: f32,
    frequency: f32,
    axis: *const f32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_sine", || {
        // SAFETY: the function's contract.
        let out = unsafe { out_slot(out, "out") }?;
        // SAFETY: `axis` is NULL or three readable floats (the contract).
        let a = unsafe { array(axis, 3, "axis") }?;
        finite("amplitude", amplitude)?;
        finite("frequency", frequency)?;
        let axis = Vec3::new(a[0], a[1], a[2]);
        if !axis.is_finite() {
            return Err(Failure::new(
                MwStatus::NonFinite,
                format!("axis is not finite: {:?}", axis.to_array()),
            ));
        }
        *out = new_handle(Kind::Builtin(Builtin::Sine(Sine {
            amplitude,
            frequency,
            axis,
        })));
        Ok(())
    })
}

/// `mw_displacement_fbm`: fractal gradient noise of the base position.
///
/// # Safety
/// `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_fbm(
    amplitude: f32,
    frequency: f32,
    octaves: u32,
    lacunarity: f32,
    gain: f32,
    seed: u32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_fbm", || {
        // SAFETY: the function's contract.
        let out = unsafe { out_slot(out, "out") }?;
        finite("amplitude", amplitude)?;
        finite("frequency", frequency)?;
        finite("lacunarity", lacunarity)?;
        finite("gain", gain)?;
        if octaves > MAX_OCTAVES {
            return Err(Failure::invalid(format!(
                "octaves = {octaves} is out of range (0 to {MAX_OCTAVES})"
            )));
        }
        *out = new_handle(Kind::Builtin(Builtin::Fbm(Fbm {
            amplitude,
            frequency,
            octaves,
            lacunarity,
            gain,
            seed,
        })));
        Ok(())
    })
}

/// `MW_ERROR_NON_FINITE` for a NaN or infinite amplitude or offset, as the other constructors
/// report their parameters (checked before the texels are looked at).
fn height_map_parameters(amplitude: f32, offset: f32) -> Result<(), Failure> {
    finite("amplitude", amplitude)?;
    finite("offset", offset)
}

fn height_map(map: crate::Result<HeightMap>, out: &mut *mut MwDisplacement) -> Result<(), Failure> {
    *out = new_handle(Kind::Builtin(Builtin::HeightMap(map?)));
    Ok(())
}

/// `mw_displacement_height_map_luma8`: an 8-bit grayscale image, rows top first.
///
/// # Safety
/// `texels` is NULL or `texel_count` readable bytes; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_height_map_luma8(
    texels: *const u8,
    texel_count: usize,
    width: u32,
    height: u32,
    amplitude: f32,
    offset: f32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    let make = |texels: &[u8]| HeightMap::from_luma8(width, height, texels, amplitude, offset);
    let name = "mw_displacement_height_map_luma8";
    // SAFETY: the function's contract.
    unsafe { texel_map(name, texels, texel_count, [amplitude, offset], out, make) }
}

/// `mw_displacement_height_map_luma16`: a 16-bit grayscale image, rows top first.
///
/// # Safety
/// `texels` is NULL or `texel_count` readable `uint16_t`; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_height_map_luma16(
    texels: *const u16,
    texel_count: usize,
    width: u32,
    height: u32,
    amplitude: f32,
    offset: f32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    let make =
        |texels: &[u16]| HeightMap::from_luma16(width, height, texels.to_vec(), amplitude, offset);
    let name = "mw_displacement_height_map_luma16";
    // SAFETY: the function's contract.
    unsafe { texel_map(name, texels, texel_count, [amplitude, offset], out, make) }
}

/// The body of the height map constructor `name` from `texel_count` texels at `texels`, which
/// `make` turns into the map: checks `out`, the texels, then `amplitude` and `offset`.
///
/// # Safety
/// `texels` is NULL or `texel_count` readable values; `out` is NULL or writable.
unsafe fn texel_map<T>(
    name: &str,
    texels: *const T,
    texel_count: usize,
    [amplitude, offset]: [f32; 2],
    out: *mut *mut MwDisplacement,
    make: impl FnOnce(&[T]) -> crate::Result<HeightMap>,
) -> MwStatus {
    guard(name, || {
        // SAFETY: the function's contract.
        let out = unsafe { out_slot(out, "out") }?;
        // SAFETY: `texels` is NULL or `texel_count` readable values (the contract).
        let texels = unsafe { array(texels, texel_count, "texels") }?;
        height_map_parameters(amplitude, offset)?;
        height_map(make(texels), out)
    })
}

/// `mw_displacement_height_map_file`: a grayscale PNG file.
///
/// # Safety
/// `path` is NULL or a NUL-terminated string; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_height_map_file(
    path: *const c_char,
    amplitude: f32,
    offset: f32,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_height_map_file", || {
        // SAFETY: the function's contract.
        let out = unsafe { out_slot(out, "out") }?;
        if path.is_null() {
            return Err(Failure::null("path"));
        }
        height_map_parameters(amplitude, offset)?;
        // SAFETY: non-null and NUL-terminated per the contract.
        let bytes = unsafe { CStr::from_ptr(path) }.to_bytes();
        let path = path_from_bytes(bytes);
        height_map(HeightMap::open(path, amplitude, offset), out)
    })
}

#[cfg(unix)]
fn path_from_bytes(bytes: &[u8]) -> std::path::PathBuf {
    use std::os::unix::ffi::OsStrExt;
    std::ffi::OsStr::from_bytes(bytes).into()
}

#[cfg(not(unix))]
fn path_from_bytes(bytes: &[u8]) -> std::path::PathBuf {
    String::from_utf8_lossy(bytes).into_owned().into()
}

/// `mw_displacement_callback`: the caller's height function with per-triangle bounds.
///
/// # Safety
/// `bounds` is NULL or `2 * triangle_count` readable floats; `height` and `free_user` are
/// NULL or functions as the header describes them; `out` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_callback(
    height: Option<MwHeightFn>,
    bounds: *const f32,
    triangle_count: usize,
    user: *mut c_void,
    free_user: Option<MwFreeFn>,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_callback", || {
        let height = height.ok_or_else(|| Failure::null("height"))?;
        // SAFETY: the function's contract.
        unsafe { callback(height, None, bounds, triangle_count, user, free_user, out) }
    })
}

/// `mw_displacement_callback_lanes`: the caller's height function, and its function for
/// [`POINT_LANES`] points at once, with per-triangle bounds.
///
/// # Safety
/// As [`mw_displacement_callback`]; `heights` is NULL or a function as the header describes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_callback_lanes(
    height: Option<MwHeightFn>,
    heights: Option<MwHeightsFn>,
    bounds: *const f32,
    triangle_count: usize,
    user: *mut c_void,
    free_user: Option<MwFreeFn>,
    out: *mut *mut MwDisplacement,
) -> MwStatus {
    guard("mw_displacement_callback_lanes", || {
        let height = height.ok_or_else(|| Failure::null("height"))?;
        let heights = heights.ok_or_else(|| Failure::null("heights"))?;
        // SAFETY: the function's contract.
        unsafe {
            callback(
                height,
                Some(heights),
                bounds,
                triangle_count,
                user,
                free_user,
                out,
            )
        }
    })
}

/// The callback displacement of [`mw_displacement_callback`] and
/// [`mw_displacement_callback_lanes`], into `out`.
///
/// # Safety
/// As [`mw_displacement_callback`].
unsafe fn callback(
    height: MwHeightFn,
    heights: Option<MwHeightsFn>,
    bounds: *const f32,
    triangle_count: usize,
    user: *mut c_void,
    free_user: Option<MwFreeFn>,
    out: *mut *mut MwDisplacement,
) -> Result<(), Failure> {
    // SAFETY: the caller's contract.
    let out = unsafe { out_slot(out, "out") }?;
    if triangle_count == 0 {
        return Err(Failure::new(
            MwStatus::EmptyMesh,
            "triangle_count is 0: a callback displacement needs bounds for every triangle",
        ));
    }
    let count = triangle_count
        .checked_mul(2)
        .ok_or_else(|| Failure::invalid(format!("triangle_count {triangle_count} is too large")))?;
    // SAFETY: the caller's contract.
    let flat = unsafe { array(bounds, count, "bounds") }?;
    let bounds: Vec<[f32; 2]> = flat.chunks_exact(2).map(|b| [b[0], b[1]]).collect();
    if let Some((triangle, b)) = bounds
        .iter()
        .enumerate()
        .find(|(_, b)| !(b[0].is_finite() && b[1].is_finite() && b[0] <= b[1]))
    {
        return Err(Error::InvalidBounds {
            triangle,
            min: b[0],
            max: b[1],
        }
        .into());
    }
    // Only now does the displacement own `user` (and free it when dropped).
    *out = new_handle(Kind::Callback(Callback {
        height,
        heights,
        user,
        free_user,
        bounds,
    }));
    Ok(())
}

/// `mw_displacement_free`: releases the handle (meshes made with it keep their own reference).
///
/// # Safety
/// `displacement` is NULL or a handle from an `mw_displacement_*` function, not freed yet.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn mw_displacement_free(displacement: *mut MwDisplacement) {
    guard_void("mw_displacement_free", || {
        if !displacement.is_null() {
            // SAFETY: a handle made by `Box::into_raw` in this module, freed once (contract).
            drop(unsafe { Box::from_raw(displacement) });
        }
    })
}
