//! The displaced mesh as Embree user geometry: one user primitive per base triangle, whose
//! bounds are its shell's box and whose intersect and occluded callbacks run the walk.
//!
//! The callbacks are `extern "C"` trampolines monomorphised over the displacement type. They
//! read shared, immutable state through `&` (Embree calls them from many threads at once),
//! never unwind into Embree (a panic is caught, the lane reports no hit, and the panic's text is
//! recorded in the geometry's [`CallbackLog`]), and hand every candidate hit to Embree's filter
//! functions before accepting it.

use std::cell::{Cell, UnsafeCell};
use std::sync::Arc;

use glam::Vec3;

use crate::cache::shards::Shards;
use crate::descent;
use crate::displacement::Displacement;
use crate::embree::{Device, Geometry, GeometryKind};
use crate::error::{Error, Result};
use crate::ffi;
use crate::ffi::packet::{Soa, hit, ray};
use crate::leaf::rows;
use crate::mesh::DisplacedMesh;
use crate::panic::FirstPanic;
use crate::patch::Patch;
use crate::walk::{HullMemo, MicroHit, Query, WalkRay, WalkStats, walk_with};

/// What the callbacks of one displaced geometry did: panics caught and work counted (per
/// thread, so that counting never makes the threads tracing it contend).
#[derive(Debug, Default)]
pub struct CallbackLog {
    panic: FirstPanic,
    /// Walks, cells, heights, bounds, rays on the general route, its boxes.
    counts: Shards<6>,
}

/// Work the walks of one geometry did since the counters were last reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Walks: one per patch whose box a ray reached.
    pub walks: u64,
    /// Microtriangles tested.
    pub cells: u64,
    /// Displacement evaluations.
    pub heights: u64,
    /// Sub-triangle bounds computed (the hierarchy below the patches).
    pub bounds: u64,
    /// Of the walks, those by the general route ([`crate::descent`]).
    pub general: u64,
    /// Boxes the general route tested.
    pub boxes: u64,
}

impl CallbackLog {
    /// The first panic caught in a callback since the last call, as an error.
    pub fn take_error(&self) -> Option<Error> {
        self.panic.take_error()
    }

    /// The walks' work since the last reset.
    pub fn counters(&self) -> Counters {
        let [walks, cells, heights, bounds, general, boxes] = self.counts.sum();
        Counters {
            walks,
            cells,
            heights,
            bounds,
            general,
            boxes,
        }
    }

    /// Sets the work counters to zero.
    pub fn reset_counters(&self) {
        self.counts.reset();
    }

    fn count(&self, stats: &WalkStats, rays: u64, general: bool) {
        self.counts.add([
            rays,
            stats.cells,
            stats.heights,
            stats.bounds,
            if general { rays } else { 0 },
            stats.boxes,
        ]);
    }
}

/// The state Embree's callbacks point at, owned by the `Geometry`.
struct CallbackState<D: Displacement> {
    mesh: Arc<DisplacedMesh<D>>,
    log: Arc<CallbackLog>,
}

/// An Embree user geometry tracing `mesh` by the walk. Attach it to a scene with
/// [`Scene::attach`](crate::embree::Scene::attach); the geometry owns (a share of) the mesh, so
/// the callbacks' data lives as long as Embree can call them.
///
/// # Errors
/// [`Error::Embree`] if Embree refuses the geometry (e.g. more patches than it takes).
pub fn user_geometry<D: Displacement>(
    device: &Device,
    mesh: Arc<DisplacedMesh<D>>,
) -> Result<Geometry> {
    let count = mesh.patch_count();
    let mut g = Geometry::new(device, GeometryKind::User)?;
    g.set_user_primitive_count(count)?;
    let log = Arc::new(CallbackLog::default());
    let state = g.keep(Box::new(CallbackState {
        mesh,
        log: log.clone(),
    }));
    g.keep(Box::new(log));
    // SAFETY: `state` points into a box owned by `g` for as long as the Embree geometry lives;
    // the trampolines are instantiated for the same `D` and never unwind.
    unsafe {
        g.set_user_callbacks(
            state.cast(),
            Some(bounds_callback::<D>),
            Some(intersect_callback::<D>),
            Some(occluded_callback::<D>),
        )?;
    }
    Ok(g)
}

/// The callback log of a geometry made by [`user_geometry`].
pub fn callback_log(geometry: &Geometry) -> Option<&Arc<CallbackLog>> {
    geometry.kept::<Arc<CallbackLog>>()
}

/// Runs `f`, catching a panic: the panic is recorded in `log` and `fallback` returned.
fn guarded<R>(log: &CallbackLog, fallback: R, f: impl FnOnce() -> R) -> R {
    crate::panic::guarded(&log.panic, fallback, f)
}

unsafe extern "C" fn bounds_callback<D: Displacement>(
    args: *const ffi::RTCBoundsFunctionArguments,
) {
    // SAFETY: Embree passes valid arguments whose user pointer is the `CallbackState<D>` that
    // `user_geometry::<D>` registered, alive while the geometry is.
    let args = unsafe { &*args };
    let state = unsafe { &*(args.geometryUserPtr as *const CallbackState<D>) };
    let (lo, hi) = guarded(&state.log, (Vec3::INFINITY, Vec3::NEG_INFINITY), || {
        state.mesh.patch_box(args.primID)
    });
    // SAFETY: `bounds_o` points to an `RTCBounds` Embree owns for the duration of the call.
    // Bounds with lower > upper (after a panic) make Embree drop the primitive.
    let b = unsafe { &mut *args.bounds_o };
    (b.lower_x, b.lower_y, b.lower_z) = (lo.x, lo.y, lo.z);
    (b.upper_x, b.upper_y, b.upper_z) = (hi.x, hi.y, hi.z);
}

/// One lane of a ray packet, read from Embree's SoA layout.
struct Lane {
    origin: Vec3,
    dir: Vec3,
    tnear: f32,
    tfar: f32,
}

/// # Safety
/// `r` views a valid `RTCRayN` and `i` is below its width.
unsafe fn read_lane(r: &Soa, i: usize) -> Lane {
    // SAFETY: per the function's contract.
    unsafe {
        Lane {
            origin: Vec3::new(r.f(ray::ORG_X, i), r.f(ray::ORG_Y, i), r.f(ray::ORG_Z, i)),
            dir: Vec3::new(r.f(ray::DIR_X, i), r.f(ray::DIR_Y, i), r.f(ray::DIR_Z, i)),
            tnear: r.f(ray::TNEAR, i),
            tfar: r.f(ray::TFAR, i),
        }
    }
}

/// Walks `prim` for one lane and offers hits to `accept` (nearest first for
/// [`Query::Nearest`]) until it takes one. After a rejected hit the walk resumes just behind
/// it. Returns the accepted hit.
#[inline(always)]
fn first_accepted<D: Displacement>(
    state: &CallbackState<D>,
    prim: u32,
    lane: &Lane,
    query: Query,
    mut accept: impl FnMut(&MicroHit) -> bool,
) -> Option<MicroHit> {
    if !(lane.tnear <= lane.tfar) || lane.tnear.is_nan() {
        return None;
    }
    let (own, mut loan);
    let (walk_ray, mut memo) = match Loan::of(lane.origin, lane.dir) {
        Ok(lent) => {
            loan = lent;
            let (ray, memo) = loan.lent();
            (ray, Some(memo))
        }
        Err(Lent) => {
            own = WalkRay::new(lane.origin, lane.dir)?;
            (&own, None)
        }
        Err(Untraceable) => return None,
    };
    let mut stats = WalkStats::default();
    let mut tmin = lane.tnear;
    let mut found = None;
    let patch = state.mesh.patch(prim);
    let general = !state.mesh.walks_triangle(patch.prim);
    // Each rejected hit moves tmin strictly forward, so this ends; bound it all the same.
    for _ in 0..1024 {
        let Some(h) = trace_patch_of(
            &state.mesh,
            prim,
            &patch,
            walk_ray,
            tmin,
            lane.tfar,
            query,
            &mut stats,
            memo.as_deref_mut(),
        ) else {
            break;
        };
        if accept(&h) {
            found = Some(h);
            break;
        }
        tmin = h.t.next_up();
    }
    state.log.count(&stats, 1, general);
    found
}

/// The ray this thread prepared last ([`Loan`]).
struct LastRay {
    /// Its origin's and direction's bits.
    key: Cell<[u32; 6]>,
    /// The ray, `None` until one is prepared.
    ray: UnsafeCell<Option<WalkRay>>,
    /// What the walks of the ray prepared per triangle.
    hull: UnsafeCell<HullMemo>,
    /// Whether `ray` is lent (to a callback further up this thread's stack).
    lent: Cell<bool>,
}

thread_local! {
    static LAST_RAY: LastRay = const {
        LastRay {
            key: Cell::new([0; 6]),
            ray: UnsafeCell::new(None),
            hull: UnsafeCell::new(HullMemo::EMPTY),
            lent: Cell::new(false),
        }
    };
}

/// This thread's [`LAST_RAY`], lent: the ray in it while the loan lasts.
struct Loan {
    last: &'static LastRay,
}

/// Why no [`Loan`] was made.
#[derive(Debug)]
enum NoLoan {
    /// This thread's ray is lent already (to a callback further up its stack: a filter
    /// function tracing a ray).
    Lent,
    /// [`WalkRay::new`] refuses the ray.
    Untraceable,
}
use NoLoan::{Lent, Untraceable};

impl Loan {
    /// [`WalkRay::new`]`(origin, dir)`, prepared once for the several patches Embree asks
    /// about one ray, lent in place.
    #[inline]
    fn of(origin: Vec3, dir: Vec3) -> std::result::Result<Loan, NoLoan> {
        // SAFETY: `LastRay` has no destructor and is initialised by a constant, so its storage
        // stays valid and unmoved for as long as this thread runs; a `Loan` (not `Send`, its
        // fields being `Cell`s) is dropped on this thread before the callback returns.
        let last: &'static LastRay = LAST_RAY.with(|last| unsafe { &*(last as *const LastRay) });
        if last.lent.get() {
            return Err(Lent);
        }
        let o = origin.to_array().map(f32::to_bits);
        let d = dir.to_array().map(f32::to_bits);
        let key = [o[0], o[1], o[2], d[0], d[1], d[2]];
        // SAFETY: the ray is not lent, so no reference to it or its memo is alive (only this
        // thread reaches them): these are the only ones.
        let (slot, hull) = unsafe { (&mut *last.ray.get(), &mut *last.hull.get()) };
        if slot.is_none() || last.key.get() != key {
            *slot = Some(WalkRay::new(origin, dir).ok_or(Untraceable)?);
            hull.clear();
            last.key.set(key);
        }
        last.lent.set(true);
        Ok(Loan { last })
    }

    /// The lent ray, and what its walks keep per triangle.
    #[inline]
    fn lent(&mut self) -> (&WalkRay, &mut HullMemo) {
        // SAFETY: while the loan lasts (`lent` set, until it is dropped), nothing else writes
        // the slot, which `of` filled, or reaches the memo: the memo's one reference is this
        // one, borrowed from the loan (not `Copy`, and borrowed mutably here).
        let (ray, hull) = unsafe { (&*self.last.ray.get(), &mut *self.last.hull.get()) };
        (ray.as_ref().expect("a lent ray is prepared"), hull)
    }
}

impl Drop for Loan {
    fn drop(&mut self) {
        self.last.lent.set(false);
    }
}

/// Origins farther than this from 0 on some axis are checked against [`collapses`].
const FAR: f64 = 1e15;

/// Whether every point of the box `b` is, in double precision, where the origin `o` is: `p - o`
/// rounds to `-o` on every axis (it does for the box's corners, and is monotone in `p`). Then
/// the watertight test sees every microtriangle in it as a point and finds no hit: such rays
/// (origins around 1e30) are answered without visiting a cell.
fn collapses(o: glam::DVec3, b: (Vec3, Vec3)) -> bool {
    (0..3).all(|k| {
        let (lo, hi) = (b.0[k] as f64, b.1[k] as f64);
        lo - o[k] == -o[k] && hi - o[k] == -o[k]
    })
}

/// The nearest microtriangle of patch `id` hit by `ray` with `t` in `[tmin, tmax]` (for
/// [`Query::Any`], the first one found): by the walk where the patch's triangle allows it, else by the general
/// route ([`crate::mesh::Route`]).
pub fn trace_patch<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
) -> Option<MicroHit> {
    trace_patch_of(
        mesh,
        id,
        &mesh.patch(id),
        ray,
        tmin,
        tmax,
        query,
        stats,
        None,
    )
}

/// [`trace_patch`] of patch `id`, which is `patch`, with what earlier walks of `ray` kept in
/// `memo` where there is one.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn trace_patch_of<D: Displacement>(
    mesh: &DisplacedMesh<D>,
    id: u32,
    patch: &Patch,
    ray: &WalkRay,
    tmin: f32,
    tmax: f32,
    query: Query,
    stats: &mut WalkStats,
    memo: Option<&mut HullMemo>,
) -> Option<MicroHit> {
    if ray.line.o.abs().max_element() > FAR && collapses(ray.line.o, mesh.patch_box(id)) {
        return None;
    }
    if patch.m <= rows::MAX_SIDE {
        rows::trace_patch(mesh, id, patch, ray, [tmin, tmax], query, stats)
    } else if let Some(tiles) = mesh.split_tile(id) {
        rows::trace_split(mesh, id, tiles, ray, [tmin, tmax], query, stats)
    } else if mesh.walks_triangle(patch.prim) {
        walk_with(mesh, id, ray, tmin, tmax, query, stats, memo)
    } else {
        descent::trace(mesh, id, ray, tmin, tmax, query, stats)
    }
}

unsafe extern "C" fn intersect_callback<D: Displacement>(
    args: *const ffi::RTCIntersectFunctionNArguments,
) {
    // SAFETY: Embree passes valid arguments for the duration of the call.
    let args = unsafe { &*args };
    // Single rays (`rtcIntersect1`, the common case) get code for a width known to be 1.
    // SAFETY: `N` is the arguments' width, as `intersect_lanes` requires.
    unsafe {
        if args.N == 1 {
            intersect_lanes::<D>(args, 1)
        } else {
            intersect_lanes::<D>(args, args.N)
        }
    }
}

/// [`intersect_callback`] of `args`, whose width `N` is `n`.
///
/// # Safety
/// `args` are valid arguments Embree passed to [`intersect_callback`], and `n == args.N`.
#[inline(always)]
unsafe fn intersect_lanes<D: Displacement>(args: &ffi::RTCIntersectFunctionNArguments, n: u32) {
    // SAFETY: the user pointer is our `CallbackState<D>` (see `bounds_callback`); `valid` has
    // `N` entries and `rayhit` is an `RTCRayHitN` of width `N`.
    let state = unsafe { &*(args.geometryUserPtr as *const CallbackState<D>) };
    let valid = unsafe { std::slice::from_raw_parts_mut(args.valid, n as usize) };
    let (rays, hits) = unsafe { Soa::ray_hit(args.rayhit, n) };
    // SAFETY: the context is valid for the call (Embree always passes one).
    let context = unsafe { &*args.context };
    for (i, v) in valid.iter_mut().enumerate() {
        if *v != -1 {
            continue;
        }
        *v = 0;
        // SAFETY: i < N.
        let lane = unsafe { read_lane(&rays, i) };
        // The hit is written in place, not returned through the guard (which would copy it).
        let mut accepted = None;
        guarded(&state.log, (), || {
            accepted = first_accepted(state, args.primID, &lane, Query::Nearest, |h| {
                // SAFETY: builds this lane's candidate as Embree's 1-wide ray and hit, asks
                // Embree's filters (which may read and write only those), as the Embree
                // documentation prescribes for user geometry.
                unsafe { filter_intersection(args, context, &rays, i, h) }
            })
        });
        if let Some(h) = accepted {
            let ng = h.normal();
            // SAFETY: i < N; the fields written are this lane's hit and tfar.
            unsafe {
                rays.set_f(ray::TFAR, i, h.t);
                hits.set_f(hit::NG_X, i, ng.x);
                hits.set_f(hit::NG_Y, i, ng.y);
                hits.set_f(hit::NG_Z, i, ng.z);
                hits.set_f(hit::U, i, h.u);
                hits.set_f(hit::V, i, h.v);
                hits.set_u(hit::PRIM_ID, i, h.prim);
                hits.set_u(hit::GEOM_ID, i, args.geomID);
                hits.set_inst_id(i, 0, context.instID[0]);
                #[cfg(embree_instance_array)]
                hits.set_inst_prim_id(i, 0, context.instPrimID[0]);
            }
            *v = -1;
        }
    }
}

/// Candidate `h` of primitive `prim` of geometry `geom` as an `RTCHit`.
fn candidate(
    prim: u32,
    geom: u32,
    context: &ffi::RTCRayQueryContext,
    h: &MicroHit,
    ng: Vec3,
) -> ffi::RTCHit {
    ffi::RTCHit {
        Ng_x: ng.x,
        Ng_y: ng.y,
        Ng_z: ng.z,
        u: h.u,
        v: h.v,
        primID: prim,
        geomID: geom,
        instID: context.instID,
        #[cfg(embree_instance_array)]
        instPrimID: context.instPrimID,
    }
}

/// Offers candidate `h` of lane `i` to Embree's intersection filters; true if accepted.
///
/// # Safety
/// `args` and `context` are the callback's; `rays` views its ray packet and `i < N`.
unsafe fn filter_intersection(
    args: &ffi::RTCIntersectFunctionNArguments,
    context: &ffi::RTCRayQueryContext,
    rays: &Soa,
    i: usize,
    h: &MicroHit,
) -> bool {
    // SAFETY: as this function's contract.
    let mut ray = unsafe { lane_ray(rays, i, h.t) };
    let mut hit = candidate(h.prim, args.geomID, context, h, h.normal());
    let mut mask: i32 = -1;
    let fargs = filter_args(
        &mut mask,
        args.geometryUserPtr,
        args.context,
        &mut ray,
        &mut hit,
    );
    // SAFETY: `fargs` describes a valid 1-wide ray and hit living on this stack frame.
    unsafe { ffi::rtcInvokeIntersectFilterFromGeometry(args, &fargs) };
    mask == -1
}

/// Lane `i` of `rays` as a single ray ending at a candidate's `tfar`.
///
/// # Safety
/// `rays` is the `RTCRayN` of the callback and `i < N`.
unsafe fn lane_ray(rays: &Soa, i: usize, tfar: f32) -> ffi::RTCRay {
    // SAFETY: the contract above; MASK and TIME are fields of RTCRayN.
    let lane = unsafe { read_lane(rays, i) };
    crate::embree::Ray {
        origin: lane.origin,
        dir: lane.dir,
        tnear: lane.tnear,
        tfar,
        mask: unsafe { rays.u(ray::MASK, i) },
        time: unsafe { rays.f(ray::TIME, i) },
    }
    .to_raw()
}

/// The arguments of a filter function over one ray and hit.
fn filter_args(
    valid: &mut i32,
    user: *mut std::ffi::c_void,
    context: *mut ffi::RTCRayQueryContext,
    ray: &mut ffi::RTCRay,
    hit: &mut ffi::RTCHit,
) -> ffi::RTCFilterFunctionNArguments {
    ffi::RTCFilterFunctionNArguments {
        valid,
        geometryUserPtr: user,
        context,
        ray: (ray as *mut ffi::RTCRay).cast(),
        hit: (hit as *mut ffi::RTCHit).cast(),
        N: 1,
    }
}

unsafe extern "C" fn occluded_callback<D: Displacement>(
    args: *const ffi::RTCOccludedFunctionNArguments,
) {
    // SAFETY: Embree passes valid arguments for the duration of the call.
    let args = unsafe { &*args };
    // SAFETY: as in `intersect_callback`.
    unsafe {
        if args.N == 1 {
            occluded_lanes::<D>(args, 1)
        } else {
            occluded_lanes::<D>(args, args.N)
        }
    }
}

/// [`occluded_callback`] of `args`, whose width `N` is `n`.
///
/// # Safety
/// `args` are valid arguments Embree passed to [`occluded_callback`], and `n == args.N`.
#[inline(always)]
unsafe fn occluded_lanes<D: Displacement>(args: &ffi::RTCOccludedFunctionNArguments, n: u32) {
    // SAFETY: as in `intersect_lanes`, with `ray` an `RTCRayN` of width `N`.
    let state = unsafe { &*(args.geometryUserPtr as *const CallbackState<D>) };
    let valid = unsafe { std::slice::from_raw_parts_mut(args.valid, n as usize) };
    let rays = unsafe { Soa::ray(args.ray, n) };
    let context = unsafe { &*args.context };
    for (i, v) in valid.iter_mut().enumerate() {
        if *v != -1 {
            continue;
        }
        *v = 0;
        // SAFETY: i < N.
        let lane = unsafe { read_lane(&rays, i) };
        let occluded = guarded(&state.log, false, || {
            first_accepted(state, args.primID, &lane, Query::Any, |h| {
                // SAFETY: as for the intersection filter.
                unsafe { filter_occlusion(args, context, &rays, i, h) }
            })
            .is_some()
        });
        if occluded {
            // SAFETY: i < N; tfar = -inf marks an occluded lane.
            unsafe { rays.set_f(ray::TFAR, i, f32::NEG_INFINITY) };
            *v = -1;
        }
    }
}

/// Offers candidate `h` of lane `i` to Embree's occlusion filters; true if accepted.
///
/// # Safety
/// As [`filter_intersection`].
unsafe fn filter_occlusion(
    args: &ffi::RTCOccludedFunctionNArguments,
    context: &ffi::RTCRayQueryContext,
    rays: &Soa,
    i: usize,
    h: &MicroHit,
) -> bool {
    // SAFETY: as this function's contract.
    let mut ray = unsafe { lane_ray(rays, i, h.t) };
    // Shadow rays compute no shading data: occlusion candidates carry Ng = 0.
    let mut hit = candidate(h.prim, args.geomID, context, h, Vec3::ZERO);
    let mut mask: i32 = -1;
    let fargs = filter_args(
        &mut mask,
        args.geometryUserPtr,
        args.context,
        &mut ray,
        &mut hit,
    );
    // SAFETY: `fargs` describes a valid 1-wide ray and hit living on this stack frame.
    unsafe { ffi::rtcInvokeOccludedFilterFromGeometry(args, &fargs) };
    mask == -1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A callback's loan of the prepared ray keeps it: a nested callback on the same thread
    /// gets none (and prepares its own), and the next one after the loan ends gets its own ray.
    /// What walks kept for a ray ([`HullMemo`]) lasts while the ray does.
    #[test]
    fn a_lent_ray_is_kept_until_given_back() {
        let (a, b) = (Vec3::new(1.0, 2.0, 3.0), Vec3::new(-4.0, 0.5, 2.0));
        let (da, db) = (Vec3::X, Vec3::new(0.0, 1.0, 1.0));
        let mut outer = Loan::of(a, da).expect("a loan");
        assert!(matches!(Loan::of(b, db), Err(Lent)));
        let (ray, memo) = outer.lent();
        assert_eq!(ray.line.o, a.as_dvec3());
        let corners = [glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z].map(|p| (p, p));
        let line = ray.line;
        memo.get((7, 3), || {
            let hull = crate::shell::HullRay::new(&corners, 4, &line, glam::DVec3::ZERO, 1.0);
            (hull, glam::DVec3::ZERO)
        });
        assert!(memo.holds((7, 3)));
        drop(outer);
        let mut again = Loan::of(a, da).expect("a loan");
        assert!(again.lent().1.holds((7, 3)), "the same ray keeps its memo");
        drop(again);
        let mut next = Loan::of(b, db).expect("a loan");
        let (ray, memo) = next.lent();
        assert_eq!(ray.line.o, b.as_dvec3());
        assert_eq!(ray.line.d, db.as_dvec3());
        assert!(!memo.holds((7, 3)), "another ray starts with none");
        drop(next);
        assert!(matches!(Loan::of(a, Vec3::ZERO), Err(Untraceable)));
        let mut last = Loan::of(a, da).expect("a loan");
        assert_eq!(last.lent().0.line.o, a.as_dvec3());
    }
}
