/*
 * microwalk.h: the C and C++ interface of microwalk, which ray traces displacement-mapped
 * triangles directly (no tessellation) as Embree 4 user geometry in your own RTCDevice and
 * RTCScene.
 *
 * Link with libmicrowalk.a (plus -lembree4 and the system libraries a Rust static library
 * needs, on Linux: -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc) or with libmicrowalk.so.
 * `cargo build --release` makes both and target/release/microwalk.pc, which holds the exact
 * flags: cc ... $(PKG_CONFIG_PATH=target/release pkg-config --cflags --libs microwalk).
 * This header is written by hand; microwalk's test suite checks it against the library
 * (names, values, layouts) and compiles it with -Wall -Wextra -Werror as C99 and C++17.
 * Guide: docs/c-api.md.
 *
 * Conventions, stated once:
 * - Every function that can fail returns an mw_status; MW_OK is 0. On failure nothing was
 *   created, output handles are set to NULL (output ids to RTC_INVALID_GEOMETRY_ID), and
 *   mw_last_error() describes the problem. No function aborts or unwinds on bad input.
 * - Each such function lists, under "Returns:", every code it returns and when. Besides those,
 *   any of them may return MW_ERROR_PANIC, which reports a bug in microwalk, never a mistake
 *   of the caller.
 * - The last error: every function that returns an mw_status sets mw_last_error() to a text
 *   naming the problem when it fails and to "" when it succeeds. The functions that return
 *   nothing (the _free functions), mw_last_error and mw_status_name leave it unchanged, so
 *   handles can be freed while an error is being reported. Each function says which it does
 *   ("Last error:").
 * - A required pointer that is NULL gives MW_ERROR_NULL_POINTER; a misaligned one gives
 *   MW_ERROR_INVALID_ARGUMENT. Handles are checked for NULL only: a freed, foreign or garbage
 *   pointer is undefined behaviour, as with any C library.
 * - Barycentric coordinates follow Embree: a point of a triangle (p0, p1, p2) is
 *   (1 - u - v) p0 + u p1 + v p2, and Ng = (p1 - p0) x (p2 - p0).
 * - The displaced surface of a triangle is S(u, v) = P(u, v) + h(u, v) n(u, v), with P the
 *   base point and n the linear blend of the unit vertex normals. Heights are clamped to each
 *   triangle's displacement bounds; a NaN height becomes the lower bound.
 * - Each base triangle is cut into N x N microtriangles. A hit on a displaced geometry reports
 *   primID = the base triangle and (u, v) = the base barycentrics of the hit point; Ng is the
 *   hit microtriangle's (unnormalised) normal. mw_mesh_hit() tells which microtriangle;
 *   mw_shader_shade() gives the smooth shading normal, uv and tangents there.
 * - All functions may be called from any thread. mw_last_error() is per thread.
 */
#ifndef MICROWALK_H
#define MICROWALK_H

#include <stddef.h>
#include <stdint.h>

#include <embree4/rtcore.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------------------------------
 * Status codes and error text
 * ---------------------------------------------------------------------------------------- */

typedef enum mw_status {
    MW_OK = 0,
    /* A required pointer argument is NULL. */
    MW_ERROR_NULL_POINTER = 1,
    /* An argument is out of range, a count overflows, a pointer is misaligned, or a handle
     * was not made by microwalk (or was given back already). */
    MW_ERROR_INVALID_ARGUMENT = 2,
    /* A coordinate or parameter is NaN or infinite. */
    MW_ERROR_NON_FINITE = 3,
    /* A vertex, triangle or microtriangle index is out of range. */
    MW_ERROR_INDEX_OUT_OF_RANGE = 4,
    /* The mesh has no vertices or no triangles. */
    MW_ERROR_EMPTY_MESH = 5,
    /* A triangle has (numerically) zero area. */
    MW_ERROR_ZERO_AREA_TRIANGLE = 6,
    /* A vertex normal has (near) zero length. */
    MW_ERROR_ZERO_NORMAL = 7,
    /* No longer returned by any function: meshes whose shells fold (vertex normals on both
     * sides of the face, or too tilted for the height range) are traced by the general route
     * (see mw_mesh_stats). The value stays reserved so that the other codes keep theirs. */
    MW_ERROR_SHELL_FOLDS = 8,
    /* The grid resolution N is out of range (1 to 32768). */
    MW_ERROR_RESOLUTION = 9,
    /* Displacement bounds are not finite or have min > max. */
    MW_ERROR_INVALID_BOUNDS = 10,
    /* A height map cannot be read or used (size, format, file). */
    MW_ERROR_HEIGHT_MAP = 11,
    /* Embree reported an error. */
    MW_ERROR_EMBREE = 12,
    /* An internal error (a bug in microwalk), caught before it reached you. */
    MW_ERROR_PANIC = 13
} mw_status;

/* The error text of the last call on this thread of a function returning an mw_status, ""
 * if it succeeded (or none was made), e.g.
 * "mw_mesh_new: triangle 3 refers to vertex 9, but the mesh has 8 vertices".
 * Never NULL. Valid until the next call of such a function on this thread; copy it to keep it.
 * Last error: unchanged. */
const char *mw_last_error(void);

/* The name of a status code, e.g. "MW_ERROR_NULL_POINTER"; "MW_STATUS_UNKNOWN" for any
 * other value. A static string.
 * Last error: unchanged. */
const char *mw_status_name(mw_status status);

/* ------------------------------------------------------------------------------------------
 * Displacements
 *
 * A displacement is made once and may be used by many meshes; each mesh keeps its own
 * reference, so the handle may be freed right after the meshes are made.
 * ---------------------------------------------------------------------------------------- */

typedef struct mw_displacement mw_displacement;

/* The caller's height function: the height at the point (u, v) of base triangle prim, whose
 * undisplaced position is p (p[0], p[1], p[2], valid during the call). Points on an edge or
 * vertex shared by two triangles get bit-identical p from both, so a height that depends on p
 * alone is continuous.
 *
 * It is called while Embree traces rays, from many threads at once, and by
 * mw_mesh_microtriangle: it must be thread-safe, must not change the scenes being traced, and
 * must not throw (a C++ exception escaping it terminates the process). Its result is clamped
 * to the triangle's bounds; NaN becomes the lower bound. */
typedef float (*mw_height_fn)(void *user, unsigned int prim, float u, float v,
                              const float p[3]);

/* The caller's heights of count (1 to 8) points of base triangle prim at once, side by side, as
 * the cache asks for a tile's grid vertices: point l at (u[l], v[l]), undisplaced position
 * (p[l], p[8 + l], p[16 + l]) (all valid during the call; lanes from count on hold points of
 * the triangle's plane, which it may read and ignore). It writes out[0] to out[count - 1]
 * (out has room for 8), each bit for bit what the mw_height_fn given with it returns for that
 * point. Called as mw_height_fn is: thread-safe, not changing the scenes, never throwing. */
typedef void (*mw_heights_fn)(void *user, unsigned int prim, unsigned int count,
                              const float u[8], const float v[8], const float p[24],
                              float out[8]);

/* Frees the user pointer of a callback displacement; called once, from whichever thread drops
 * the last reference (mw_displacement_free, mw_mesh_free, mw_detach, mw_geometry_release). */
typedef void (*mw_free_fn)(void *user);

/* The same height everywhere: the base surface offset along its normals.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 *   MW_ERROR_NON_FINITE         height is NaN or infinite
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_constant(float height, mw_displacement **out);

/* A plane wave: h = amplitude * sin(2 pi frequency (p . axis)), axis[3] used as given.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       axis or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   axis or out is misaligned
 *   MW_ERROR_NON_FINITE         amplitude, frequency or a component of axis is NaN or infinite
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_sine(float amplitude, float frequency, const float axis[3],
                               mw_displacement **out);

/* Fractal gradient noise of the base position: octaves (0 to 64) of Perlin noise, the first
 * with the given amplitude and frequency (cells per unit length), each next one scaled by
 * gain and lacunarity. Deterministic for a seed.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned, or octaves > 64
 *   MW_ERROR_NON_FINITE         amplitude, frequency, lacunarity or gain is NaN or infinite
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_fbm(float amplitude, float frequency, uint32_t octaves,
                              float lacunarity, float gain, uint32_t seed,
                              mw_displacement **out);

/* A grayscale height map over the mesh's texture coordinates: h = offset + amplitude * t,
 * with the texel value t in [0, 1], sampled bilinearly, clamped at the edges. u runs left to
 * right, v bottom to top. texels holds texel_count = width * height values in rows, TOP row
 * first (as images are stored); they are copied. 8-bit values mean t = value / 255.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       texels or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned, or texel_count exceeds what memory can hold
 *   MW_ERROR_NON_FINITE         amplitude or offset is NaN or infinite
 *   MW_ERROR_HEIGHT_MAP         width or height is 0, or texel_count is not width * height
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_height_map_luma8(const uint8_t *texels, size_t texel_count,
                                           uint32_t width, uint32_t height, float amplitude,
                                           float offset, mw_displacement **out);

/* As mw_displacement_height_map_luma8, with 16-bit values: t = value / 65535.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       texels or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   texels or out is misaligned, or texel_count exceeds what
 *                               memory can hold
 *   MW_ERROR_NON_FINITE         amplitude or offset is NaN or infinite
 *   MW_ERROR_HEIGHT_MAP         width or height is 0, or texel_count is not width * height
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_height_map_luma16(const uint16_t *texels, size_t texel_count,
                                            uint32_t width, uint32_t height, float amplitude,
                                            float offset, mw_displacement **out);

/* A grayscale (8- or 16-bit, alpha ignored) PNG file as a height map, as above.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       path or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 *   MW_ERROR_NON_FINITE         amplitude or offset is NaN or infinite
 *   MW_ERROR_HEIGHT_MAP         the file cannot be read, is not a PNG, or is not grayscale
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_height_map_file(const char *path, float amplitude, float offset,
                                          mw_displacement **out);

/* The caller's height function. bounds holds 2 * triangle_count floats, min and max of the
 * height over each triangle in turn (conservative: heights outside are clamped to them; they
 * size the shell each ray walks through, so tighter is faster). The bounds are copied.
 * The mesh using it must have exactly triangle_count triangles.
 * On success the displacement owns user and calls free_user(user) (if not NULL) when its last
 * reference goes; on failure it does not.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       height, bounds or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   bounds or out is misaligned, or triangle_count is too large
 *   MW_ERROR_EMPTY_MESH         triangle_count is 0
 *   MW_ERROR_INVALID_BOUNDS     a bound is NaN or infinite, or a triangle's min > max
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_callback(mw_height_fn height, const float *bounds,
                                   size_t triangle_count, void *user, mw_free_fn free_user,
                                   mw_displacement **out);

/* As mw_displacement_callback, with heights for 8 points at a time beside height for one (the
 * cache fills its tiles through heights; single points, such as mw_mesh_microtriangle's, go
 * through height): for a renderer whose height evaluates points side by side (SIMD noise, a
 * texture sampler). Both must give the same value at the same point.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       height, heights, bounds or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   bounds or out is misaligned, or triangle_count is too large
 *   MW_ERROR_EMPTY_MESH         triangle_count is 0
 *   MW_ERROR_INVALID_BOUNDS     a bound is NaN or infinite, or a triangle's min > max
 * Last error: set on failure, cleared on success. */
mw_status mw_displacement_callback_lanes(mw_height_fn height, mw_heights_fn heights,
                                         const float *bounds, size_t triangle_count, void *user,
                                         mw_free_fn free_user, mw_displacement **out);

/* Releases the handle. NULL is ignored.
 * Last error: unchanged. */
void mw_displacement_free(mw_displacement *displacement);

/* ------------------------------------------------------------------------------------------
 * Meshes
 * ---------------------------------------------------------------------------------------- */

typedef struct mw_mesh mw_mesh;

/* A displaced triangle mesh. All arrays are copied:
 *   positions  3 * vertex_count floats (x, y, z per vertex)
 *   normals    3 * vertex_count floats, one normal per vertex, any nonzero length
 *   uvs        2 * vertex_count floats, or NULL for none (height maps then sample uv = 0)
 *   indices    3 * triangle_count vertex indices, counter-clockwise as Embree's
 *   n          the grid resolution: N x N microtriangles per triangle, 1 to 32768
 * The first problem found is reported. Unusual but valid meshes are traced, not refused: a
 * triangle whose shell folds (a normal pointing inwards, normals too tilted for the height
 * range) is traced by a general route instead of the walk (mw_mesh_stats counts them).
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER        positions, normals, indices, displacement or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT    an array or out is misaligned, a count is too large, or a
 *                                callback displacement has bounds for another triangle_count
 *   MW_ERROR_NON_FINITE          a position, normal or uv is NaN or infinite
 *   MW_ERROR_INDEX_OUT_OF_RANGE  an index is not below vertex_count
 *   MW_ERROR_EMPTY_MESH          vertex_count or triangle_count is 0
 *   MW_ERROR_ZERO_AREA_TRIANGLE  a triangle has (numerically) zero area
 *   MW_ERROR_ZERO_NORMAL         a normal has (near) zero length
 *   MW_ERROR_RESOLUTION          n is 0 or above 32768
 *   MW_ERROR_INVALID_BOUNDS      the displacement's bounds over a triangle are not finite
 *                                (e.g. a height map whose offset + amplitude overflows)
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_new(const float *positions, const float *normals, const float *uvs,
                      size_t vertex_count, const uint32_t *indices, size_t triangle_count,
                      uint32_t n, const mw_displacement *displacement, mw_mesh **out);

/* How mw_mesh_new_with_options builds a mesh. Set size to sizeof(mw_mesh_options): later
 * versions of this header may add fields at the end, and the size tells the library which
 * fields you have. None of these options changes the microtriangles or the hits, only how fast
 * rays find them. MW_MESH_OPTIONS_INIT(n) gives the options mw_mesh_new uses. */
typedef struct mw_mesh_options {
    size_t size;
    /* The grid resolution N, as mw_mesh_new's n. */
    uint32_t n;
    /* Patches per side P, dividing N: each triangle becomes P x P Embree primitives, each
     * with its own shell, so that Embree's BVH skips empty space. 0: the automatic choice,
     * per mesh, keeping triangles x P x P within about a million primitives: the fewest that
     * make patches of at most 8 cells a side (each of whose microtriangles is tested, as are
     * those of patches of 12 or 16 cells where the cache keeps their tiles) where
     * they fit, else the largest divisor of N up to 8 or N / 8 that fits (P = 8 at N = 64 up
     * to 16,384 triangles, 1 from 262,144). */
    uint32_t patches_per_side;
    /* 1: walks descend through a hierarchy of sub-triangles inside large patches (the
     * default); 0: each patch is walked whole, as the paper does. */
    uint32_t hierarchy;
    /* Must be 0. (The padding before cache_bytes, made explicit.) */
    uint32_t reserved;
    /* The most bytes the mesh's cache of the heights walks compute (and of the bounds of
     * sub-triangles inside large patches) may hold: 0 for no cache, MW_CACHE_BYTES_DEFAULT for
     * the default (256 MiB); values beyond what memory can address are clamped. The cache
     * holds the values bit for bit, so the hits stay the same. Its footprint is allocated as
     * tiles fill it; mw_mesh_cache_stats reports it. A limit below what the rays read slows
     * them down to about the speed of no cache, not below it (once full, a cache whose misses
     * are mostly of tiles it has just overwritten keeps only some of them). */
    uint64_t cache_bytes;
} mw_mesh_options;

/* mw_mesh_options.cache_bytes: the default limit of the height cache. */
#define MW_CACHE_BYTES_DEFAULT UINT64_MAX

#define MW_MESH_OPTIONS_INIT(n) {sizeof(mw_mesh_options), (n), 0, 1, 0, MW_CACHE_BYTES_DEFAULT}

/* As mw_mesh_new, with the resolution and the options from options (copied).
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER        positions, normals, indices, options, displacement or out is
 *                                NULL
 *   MW_ERROR_INVALID_ARGUMENT    as mw_mesh_new; or options is misaligned, options->size is
 *                                not sizeof(mw_mesh_options), options->hierarchy is not 0 or
 *                                1, options->reserved is not 0, or
 *                                options->patches_per_side does not divide n
 *   MW_ERROR_NON_FINITE          a position, normal or uv is NaN or infinite
 *   MW_ERROR_INDEX_OUT_OF_RANGE  an index is not below vertex_count
 *   MW_ERROR_EMPTY_MESH          vertex_count or triangle_count is 0
 *   MW_ERROR_ZERO_AREA_TRIANGLE  a triangle has (numerically) zero area
 *   MW_ERROR_ZERO_NORMAL         a normal has (near) zero length
 *   MW_ERROR_RESOLUTION          options->n is 0 or above 32768
 *   MW_ERROR_INVALID_BOUNDS      the displacement's bounds over a triangle are not finite
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_new_with_options(const float *positions, const float *normals,
                                   const float *uvs, size_t vertex_count,
                                   const uint32_t *indices, size_t triangle_count,
                                   const mw_mesh_options *options,
                                   const mw_displacement *displacement, mw_mesh **out);

/* Releases the handle. NULL is ignored. Safe at any time, even while scenes holding
 * geometries of the mesh are traced: each geometry keeps the mesh data alive itself.
 * Last error: unchanged. */
void mw_mesh_free(mw_mesh *mesh);

/* How many of a mesh's base triangles each route traces: the walk, or the general route
 * (boxes of sub-triangles), which traces the triangles the walk cannot, for the first of the
 * reasons below that applies. general = triangles - walk = the sum of the four reasons. Both
 * routes trace the same displaced surface; the general route is slower. */
typedef struct mw_route_stats {
    uint64_t triangles;
    uint64_t walk;
    uint64_t general;
    /* The vertex normals lie on both sides of the face (one in the face's plane, past 90
     * degrees from it, or pointing inwards). */
    uint64_t normals_across_face;
    /* The columns along the normals cross within the height range. */
    uint64_t columns_cross;
    /* The walls between cells twist: microtriangles reach out of their cells' columns by
     * more than rounding. */
    uint64_t twisted_walls;
    /* Single-precision rounding of displaced points spans a good part of a cell (far from
     * the origin, or at a resolution near the float spacing). */
    uint64_t rounding;
} mw_route_stats;

/* Writes the mesh's route counts to *out (zeroed on failure).
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       mesh or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_stats(const mw_mesh *mesh, mw_route_stats *out);

/* The mesh's height cache (see mw_mesh_options.cache_bytes): its footprint in bytes (never
 * above its limit) and its lookups since the mesh was made, over all its geometries. All zero
 * without a cache. */
typedef struct mw_cache_stats {
    uint64_t bytes;
    uint64_t hits;
    uint64_t misses;
} mw_cache_stats;

/* Writes the mesh's cache figures to *out (zeroed on failure). It may be called while rays
 * are traced; the counts are then a snapshot.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       mesh or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_cache_stats(const mw_mesh *mesh, mw_cache_stats *out);

/* ------------------------------------------------------------------------------------------
 * Geometries in your Embree scenes
 *
 * Lifetime. A displaced geometry's callbacks read microwalk state (a reference to the mesh).
 * Embree 4 tells nobody when a geometry is destroyed, so that state is kept until you give it
 * back, in one of two ways:
 *
 *   1. mw_mesh_attach(mesh, scene, &geomID) ... mw_detach(scene, geomID)
 *      The scene holds the geometry. mw_detach detaches it and frees the state; call it
 *      before releasing the scene, while no thread commits or traces the scene, and commit
 *      the scene (and scenes instancing it) before tracing it again.
 *
 *   2. mw_mesh_new_geometry(mesh, device, &geometry) ... mw_geometry_release(geometry)
 *      You hold the geometry (one Embree reference) and attach it where you like, also to
 *      several scenes or by ID. mw_geometry_release replaces rtcReleaseGeometry: call it
 *      once no scene can trace the geometry any more (every scene holding it released, or
 *      detached from it and committed again). It releases your reference and the state.
 *
 * Freeing the mesh handle is always safe. Forgetting to give a geometry back is a leak (its
 * state and mesh stay allocated until the process ends, or until Embree hands out a new
 * geometry at the destroyed one's address), never a crash. Giving it back while a scene can
 * still trace it is undefined behaviour, exactly as freeing a buffer Embree still uses.
 *
 * The geometry's user data pointer belongs to microwalk: do not change it. You may set its
 * mask, filter functions, build quality etc. and commit it again. microwalk installs nothing
 * on your device; it reads Embree errors with rtcGetDeviceError, so read errors your own
 * calls left pending on the thread before calling these functions.
 * ---------------------------------------------------------------------------------------- */

/* Makes a committed user geometry of the mesh on the scene's device, attaches it to the scene
 * and writes its geomID. The scene holds the only reference; commit the scene before tracing.
 * The geometry belongs to this scene: attach the mesh again to use it in another one.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       mesh, scene or out_geom_id is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out_geom_id is misaligned, or Embree gave no geomID
 *   MW_ERROR_EMBREE             Embree reported an error (also one that your own calls left
 *                               unread on this thread: read those first, see above)
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_attach(const mw_mesh *mesh, RTCScene scene, unsigned int *out_geom_id);

/* Detaches geometry geom_id, attached to scene by mw_mesh_attach, and frees its state.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       scene is NULL
 *   MW_ERROR_INVALID_ARGUMENT   no such attachment is registered (nothing is touched)
 *   MW_ERROR_EMBREE             Embree reported an error (also one that your own calls left
 *                               unread on this thread: read those first, see above)
 *                               (the attachment is kept)
 * Last error: set on failure, cleared on success. */
mw_status mw_detach(RTCScene scene, unsigned int geom_id);

/* Makes a committed user geometry of the mesh on device and writes it to *out, with one
 * Embree reference that is yours. Give it back with mw_geometry_release.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       mesh, device or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 *   MW_ERROR_EMBREE             Embree reported an error (also one that your own calls left
 *                               unread on this thread: read those first, see above)
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_new_geometry(const mw_mesh *mesh, RTCDevice device, RTCGeometry *out);

/* Gives back a geometry made by mw_mesh_new_geometry: releases your reference and its state.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       geometry is NULL
 *   MW_ERROR_INVALID_ARGUMENT   geometry was not made by mw_mesh_new_geometry, or was given
 *                               back already (nothing is touched)
 * Last error: set on failure, cleared on success. */
mw_status mw_geometry_release(RTCGeometry geometry);

/* ------------------------------------------------------------------------------------------
 * Hits
 * ---------------------------------------------------------------------------------------- */

/* Which microtriangle a hit is on. Cells are labelled as in Smits, Shirley & Stark (2000):
 * (i, j, k) is the component-wise minimum of the cell's three grid vertices, each a triple
 * (p, q, r) with p + q + r = N at barycentric (p, q, r) / N of (p0, p1, p2). */
typedef struct mw_hit_info {
    uint32_t i, j, k;
    /* 1 for an upper cell (i + j + k = N - 2), 0 for a lower one (i + j + k = N - 1). */
    uint32_t upper;
    /* The microtriangle's number in 0 .. N*N - 1 within its base triangle:
     * i (2N - i) + 2 j + upper. */
    uint32_t index;
    /* The texture coordinate interpolated at (u, v); (0, 0) when the mesh has no uvs. */
    float uv[2];
} mw_hit_info;

/* The microtriangle and texture coordinate of a hit reported on a geometry of mesh, from the
 * hit's primID, u and v (with instancing: the mesh of the geometry geomID names in the
 * instanced scene). microwalk rounds each hit's (u, v) into the cell it hit, so this names
 * the hit microtriangle exactly, even for a hit on a cell's edge. Other (u, v) outside the
 * triangle are clamped into it.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER        mesh or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT    out is misaligned
 *   MW_ERROR_INDEX_OUT_OF_RANGE  the mesh has no triangle prim
 *   MW_ERROR_NON_FINITE          u or v is NaN or infinite
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_hit(const mw_mesh *mesh, unsigned int prim, float u, float v,
                      mw_hit_info *out);

/* The three displaced vertices of microtriangle index (0 .. N*N - 1) of triangle prim,
 * written to out_vertices[9] (x, y, z each). Calls the height function. They are the grid
 * vertices of the microtriangle's cell (i, j, k) (labelled as in mw_hit_info), in this order:
 *   lower cell: (i+1, j, k), (i, j+1, k), (i, j, k+1)
 *   upper cell: (i, j+1, k+1), (i+1, j, k+1), (i+1, j+1, k)
 * Both orders are counter-clockwise as the base triangle (p0, p1, p2).
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER        mesh or out_vertices is NULL
 *   MW_ERROR_INVALID_ARGUMENT    out_vertices is misaligned
 *   MW_ERROR_INDEX_OUT_OF_RANGE  the mesh has no triangle prim, or index >= N * N
 * Last error: set on failure, cleared on success. */
mw_status mw_mesh_microtriangle(const mw_mesh *mesh, unsigned int prim, uint32_t index,
                                float out_vertices[9]);

/* ------------------------------------------------------------------------------------------
 * Shading
 *
 * A shader computes what a renderer shades a hit with: the displaced surface's smooth normal
 * (interpolated over the hit microtriangle from normals at its grid vertices, each summed over
 * the microtriangles around it in every base triangle containing it, so it is continuous
 * across base triangles), the hit microtriangle's own normal, the base mesh's normal and uv,
 * and tangents. It holds its own reference to the mesh (the mesh handle may be freed first) and
 * the mesh's adjacency. One shader may be used by any number of threads at once (only
 * mw_shader_free must wait until none uses it); mw_shader_shade calls the height function (see
 * mw_height_fn).
 * ---------------------------------------------------------------------------------------- */

typedef struct mw_shader mw_shader;

/* mw_shading.tangents: dpdu and dpdv are the derivatives of the displaced surface (the hit
 * microtriangle) along the mesh's u and v: neither unit length nor orthogonal to normal. */
#define MW_TANGENTS_UV 0u
/* mw_shading.tangents: the mesh has no uvs, or they are degenerate on the microtriangle; dpdu
 * and dpdv are an orthonormal frame around normal. */
#define MW_TANGENTS_FRAME 1u

/* The shading data at a hit. Normals are unit length, in the mesh's object space, and face the
 * side of the mesh's vertex normals (with instancing, transform them to world space yourself,
 * as Embree's Ng). */
typedef struct mw_shading {
    /* The hit point on its microtriangle. */
    float point[3];
    /* The displaced surface's smooth shading normal. */
    float normal[3];
    /* The hit microtriangle's own (faceted) normal: Ng normalised. */
    float geometric_normal[3];
    /* The base mesh's interpolated vertex normal. */
    float base_normal[3];
    /* The base mesh's interpolated texture coordinate; (0, 0) when it has none. */
    float uv[2];
    /* Tangents along u and v: see tangents. */
    float dpdu[3];
    float dpdv[3];
    /* MW_TANGENTS_UV or MW_TANGENTS_FRAME. */
    uint32_t tangents;
    /* The hit microtriangle, as in mw_hit_info. */
    uint32_t i, j, k, upper, index;
} mw_shading;

/* A shader for the hits of mesh's geometries.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER       mesh or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT   out is misaligned
 * Last error: set on failure, cleared on success. */
mw_status mw_shader_new(const mw_mesh *mesh, mw_shader **out);

/* The shading data at a hit reported on a geometry of the shader's mesh, from the hit's
 * primID, u and v (as for mw_mesh_hit). (u, v) outside the triangle is clamped into it. On
 * failure *out is zeroed.
 * Returns: MW_OK
 *   MW_ERROR_NULL_POINTER        shader or out is NULL
 *   MW_ERROR_INVALID_ARGUMENT    out is misaligned
 *   MW_ERROR_INDEX_OUT_OF_RANGE  the mesh has no triangle prim
 *   MW_ERROR_NON_FINITE          u or v is NaN or infinite
 * Last error: set on failure, cleared on success. */
mw_status mw_shader_shade(const mw_shader *shader, unsigned int prim, float u, float v,
                          mw_shading *out);

/* Releases the handle. NULL is ignored. No other thread may be using the shader.
 * Last error: unchanged. */
void mw_shader_free(mw_shader *shader);

#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* MICROWALK_H */
