//! `subdiv`: the oracle. The base mesh as an Embree subdivision geometry in
//! `RTC_SUBDIVISION_MODE_PIN_ALL` (every edge an infinite crease, every vertex a corner, so each
//! triangle face stays flat), tessellated by Embree at rate `L` and displaced by a displacement
//! function that moves each grid point exactly as the walk's surface does:
//! `S(w) = P(w) + h(w) n(w)` with the unnormalised blend `n(w) = Σ wᵢ nᵢ` of the unit vertex
//! normals and the height clamped to the triangle's bounds.
//!
//! Embree's `(u, v)` of a triangle face are not barycentric (the face is split into three quad
//! sub-patches), so the callback recovers the barycentrics of each incoming point from its
//! position in the flat base triangle, in double precision ([`Frame::barycentric`]).
//!
//! As `L` grows, the oracle converges to the smooth displaced surface, as the walk does when
//! `N` grows: with the same height function and the same normal blend, the two differ only by
//! where each samples the surface. A triangle face at rate `L` becomes three quads of about
//! `L/2` segments a side, so about `1.5 L²` triangles per base triangle (the walk has `N²`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use glam::{DVec3, Vec3};

use crate::displacement::{BasePoint, Displacement};
use crate::embree::{Device, Geometry, GeometryKind, Scene};
use crate::error::{Error, Result};
use crate::ffi;
use crate::mesh::DisplacedMesh;
use crate::panic::{FirstPanic, guarded};

/// A base triangle prepared for barycentric recovery: `P0`, the edges `E1 = P1 - P0`,
/// `E2 = P2 - P0` and the inverse of their Gram matrix, all in `f64`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    p0: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// The inverse Gram matrix `[[a, b], [b, c]]`.
    inv: [f64; 3],
}

impl Frame {
    /// The frame of the triangle `p`. The triangle must not be degenerate (a
    /// [`DisplacedMesh`] guarantees it).
    pub fn new(p: [Vec3; 3]) -> Frame {
        let [p0, p1, p2] = p.map(|p| p.as_dvec3());
        let (e1, e2) = (p1 - p0, p2 - p0);
        let (g11, g12, g22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
        let det = g11 * g22 - g12 * g12;
        Frame {
            p0,
            e1,
            e2,
            inv: [g22 / det, -g12 / det, g11 / det],
        }
    }

    /// The barycentric coordinates `(w0, w1, w2)` of the orthogonal projection of `p` onto the
    /// triangle's plane (for a point in the plane, its barycentrics). Not clamped.
    #[inline]
    pub fn barycentric(&self, p: DVec3) -> [f64; 3] {
        let d = p - self.p0;
        let (r1, r2) = (d.dot(self.e1), d.dot(self.e2));
        let [a, b, c] = self.inv;
        let w1 = a * r1 + b * r2;
        let w2 = b * r1 + c * r2;
        [1.0 - w1 - w2, w1, w2]
    }

    /// The point of the plane with barycentrics `w`.
    pub fn point(&self, w: [f64; 3]) -> DVec3 {
        self.p0 + w[1] * self.e1 + w[2] * self.e2
    }

    /// Distance of `p` from the triangle's plane.
    pub fn plane_distance(&self, p: DVec3) -> f64 {
        (p - self.point(self.barycentric(p))).length()
    }
}

/// Barycentrics `w` clamped into the triangle: negative components to 0, then rescaled to sum
/// to 1 (what the oracle hands the displacement).
#[inline]
pub fn clamp_barycentric(w: [f64; 3]) -> [f64; 3] {
    let c = w.map(|x| x.clamp(0.0, 1.0));
    let s = c[0] + c[1] + c[2];
    if s > 0.0 {
        c.map(|x| x / s)
    } else {
        [1.0 / 3.0; 3]
    }
}

/// The displaced position of base point `p` of triangle `prim`, as the oracle computes it:
/// barycentrics `w` recovered from `p` and clamped into the triangle, then `P(w) + h(w) n(w)`
/// with the walk's normal blend, uv interpolation, height and clamping
/// ([`DisplacedMesh::surface_vertex`] does the same at grid points).
#[inline]
pub fn displace_point<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    frame: &Frame,
    prim: u32,
    p: Vec3,
) -> Vec3 {
    let w = clamp_barycentric(frame.barycentric(p.as_dvec3()));
    let wf = w.map(|x| x as f32);
    // Embree's limit points stray from the flat face by rounding (and, near irregular
    // vertices, by its patch approximation, up to ~1e-5 of the edge): displace the point of
    // the face at the recovered barycentrics instead, so the oracle's base is the walk's.
    let base = frame.point(w).as_vec3();
    let c = [0, 1, 2].map(|l| mesh.corner(prim, l));
    let normal = c[0].1 * wf[0] + c[1].1 * wf[1] + c[2].1 * wf[2];
    let uv = c[0].2 * wf[0] + c[1].2 * wf[1] + c[2].2 * wf[2];
    let at = BasePoint {
        prim,
        bary: wf,
        position: base,
        uv,
    };
    let [lo, hi] = mesh.info(prim).bounds;
    let h = mesh.displacement().height(&at);
    // The same clamp as `surface_vertex`: NaN to the lower bound, the rest into the bounds.
    let height = if h >= lo { h.min(hi) } else { lo };
    base + normal * height
}

/// What the displacement callbacks of one oracle geometry saw: points displaced, panics, and
/// how well the incoming points fit their base triangles (a check on `PIN_ALL` flatness).
#[derive(Debug, Default)]
pub struct OracleLog {
    panic: FirstPanic,
    points: AtomicU64,
    /// `f64` bits of the largest distance of an incoming point from its face's plane.
    max_plane_distance: AtomicU64,
    /// `f64` bits of the largest amount a recovered barycentric fell below 0.
    max_outside: AtomicU64,
}

impl OracleLog {
    /// Grid points displaced so far.
    pub fn points(&self) -> u64 {
        self.points.load(Ordering::Relaxed)
    }

    /// The largest distance of an incoming (undisplaced) point from its base triangle's plane.
    pub fn max_plane_distance(&self) -> f64 {
        f64::from_bits(self.max_plane_distance.load(Ordering::Relaxed))
    }

    /// The most negative recovered barycentric, as a positive amount (0 if none was negative).
    pub fn max_outside(&self) -> f64 {
        f64::from_bits(self.max_outside.load(Ordering::Relaxed))
    }

    /// The first panic caught in a callback, as an error.
    pub fn take_error(&self) -> Option<Error> {
        self.panic.take_error()
    }

    /// Non-negative `f64`s order like their bit patterns, so an atomic max on the bits works.
    fn max(slot: &AtomicU64, value: f64) {
        if value > 0.0 {
            slot.fetch_max(value.to_bits(), Ordering::Relaxed);
        }
    }
}

/// The state the displacement callback points at, owned by the `Geometry`.
struct OracleState<D: Displacement> {
    mesh: Arc<DisplacedMesh<D>>,
    frames: Vec<Frame>,
    log: Arc<OracleLog>,
}

/// Embree's subdivision geometry for `mesh` at tessellation rate `rate`, displaced like the
/// walk's surface. Attach it to a scene and commit: the displacement runs at commit time.
pub fn subdiv_geometry<D: Displacement>(
    device: &Device,
    mesh: Arc<DisplacedMesh<D>>,
    rate: f32,
) -> Result<Geometry> {
    if !(1.0..=4096.0).contains(&rate) {
        return Err(Error::InvalidArgument(format!(
            "tessellation rate {rate} is out of Embree's range 1 to 4096"
        )));
    }
    let faces = vec![3u32; mesh.triangle_count()];
    let indices: Vec<u32> = mesh.triangles().iter().flatten().copied().collect();
    let mut g = Geometry::new(device, GeometryKind::Subdivision)?;
    g.set_buffer(ffi::RTC_BUFFER_TYPE_FACE, 0, ffi::RTC_FORMAT_UINT, &faces)?;
    g.set_buffer(
        ffi::RTC_BUFFER_TYPE_INDEX,
        0,
        ffi::RTC_FORMAT_UINT,
        &indices,
    )?;
    g.set_vertices(mesh.positions())?;
    g.set_subdivision_mode(0, ffi::RTC_SUBDIVISION_MODE_PIN_ALL)?;
    g.set_tessellation_rate(rate)?;
    let frames = (0..mesh.triangle_count() as u32)
        .map(|prim| Frame::new(mesh.base_triangle(prim).positions))
        .collect();
    let log = Arc::new(OracleLog::default());
    let state = g.keep(Box::new(OracleState {
        mesh,
        frames,
        log: log.clone(),
    }));
    g.keep(Box::new(log));
    // SAFETY: `state` points into a box owned by `g` for as long as the Embree geometry lives;
    // the trampoline is instantiated for the same `D` and never unwinds.
    unsafe { g.set_displacement_function(state.cast(), Some(displace_callback::<D>))? };
    Ok(g)
}

/// The log of a geometry made by [`subdiv_geometry`].
pub fn oracle_log(geometry: &Geometry) -> Option<&Arc<OracleLog>> {
    geometry.kept::<Arc<OracleLog>>()
}

/// A committed scene (robust mode) holding `mesh` as the oracle at rate `rate`. A panic in the
/// displacement callback comes back as [`Error::CallbackPanic`].
pub fn subdiv_scene<D: Displacement>(
    device: &Device,
    mesh: Arc<DisplacedMesh<D>>,
    rate: f32,
) -> Result<Scene> {
    let mut scene = Scene::new(device)?;
    // Robust (watertight) traversal and intersection: without it rays slip through the edges
    // between Embree's grid triangles (seen on terrain at L = 128: a line of misses).
    scene.set_flags(ffi::RTC_SCENE_FLAG_ROBUST);
    let id = scene.attach(subdiv_geometry(device, mesh, rate)?)?;
    scene.commit()?;
    if let Some(e) = scene
        .geometry(id)
        .and_then(oracle_log)
        .and_then(|l| l.take_error())
    {
        return Err(e);
    }
    Ok(scene)
}

/// Bytes Embree holds for the oracle of `triangles` base triangles at rate `rate`, estimated
/// before building: three grids of `(⌈L/2⌉ + 1)²` vertices per triangle at 64 bytes each
/// (Embree 4.3.3 measured 35 to 54 bytes per grid vertex, grids plus BVH, on the built-in
/// scenes).
pub fn estimate_bytes(triangles: usize, rate: u32) -> u64 {
    let half = (rate as u64).div_ceil(2);
    let vertices = triangles as u64 * 3 * (half + 1) * (half + 1);
    vertices * 64 + triangles as u64 * 256
}

unsafe extern "C" fn displace_callback<D: Displacement>(
    args: *const ffi::RTCDisplacementFunctionNArguments,
) {
    // SAFETY: Embree passes valid arguments for the duration of the call; the user pointer is
    // the `OracleState<D>` that `subdiv_geometry::<D>` registered, alive while the geometry is.
    let args = unsafe { &*args };
    let state = unsafe { &*(args.geometryUserPtr as *const OracleState<D>) };
    let n = args.N as usize;
    if n == 0 {
        return;
    }
    // SAFETY: `P_x`, `P_y`, `P_z` are `N` floats each, owned by Embree for the call and
    // distinct arrays (Embree's SoA layout).
    let (px, py, pz) = unsafe {
        (
            std::slice::from_raw_parts_mut(args.P_x, n),
            std::slice::from_raw_parts_mut(args.P_y, n),
            std::slice::from_raw_parts_mut(args.P_z, n),
        )
    };
    let prim = args.primID;
    guarded(&state.log.panic, (), || {
        let frame = &state.frames[prim as usize];
        let (mut plane, mut outside) = (0.0f64, 0.0f64);
        for i in 0..n {
            let p = Vec3::new(px[i], py[i], pz[i]);
            let pd = p.as_dvec3();
            let w = frame.barycentric(pd);
            plane = plane.max((pd - frame.point(w)).length());
            outside = outside.max(-w[0]).max(-w[1]).max(-w[2]);
            let s = displace_point(&state.mesh, frame, prim, p);
            (px[i], py[i], pz[i]) = (s.x, s.y, s.z);
        }
        state.log.points.fetch_add(n as u64, Ordering::Relaxed);
        OracleLog::max(&state.log.max_plane_distance, plane);
        OracleLog::max(&state.log.max_outside, outside);
    });
}
