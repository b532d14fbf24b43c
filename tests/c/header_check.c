/*
 * Checks include/microwalk.h against the library: compiled by tests/capi_c.rs as C99 and as
 * C++17 with -Wall -Wextra -Werror, linked with libmicrowalk.a (and with libmicrowalk.so),
 * and run. It takes the address of every declared function (a missing or misnamed symbol
 * fails the link), checks that every status code's name in the library matches its name in
 * the header and that the last error follows the header's rule, and prints the layouts of
 * mw_hit_info, mw_shading, mw_mesh_options, mw_route_stats and mw_cache_stats and the header's
 * constants for the Rust side to compare.
 */
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "microwalk.h"

#define STATUS(name) {name, #name}

struct status_entry {
    mw_status code;
    const char *name;
};

static const struct status_entry statuses[] = {
    STATUS(MW_OK),
    STATUS(MW_ERROR_NULL_POINTER),
    STATUS(MW_ERROR_INVALID_ARGUMENT),
    STATUS(MW_ERROR_NON_FINITE),
    STATUS(MW_ERROR_INDEX_OUT_OF_RANGE),
    STATUS(MW_ERROR_EMPTY_MESH),
    STATUS(MW_ERROR_ZERO_AREA_TRIANGLE),
    STATUS(MW_ERROR_ZERO_NORMAL),
    STATUS(MW_ERROR_SHELL_FOLDS),
    STATUS(MW_ERROR_RESOLUTION),
    STATUS(MW_ERROR_INVALID_BOUNDS),
    STATUS(MW_ERROR_HEIGHT_MAP),
    STATUS(MW_ERROR_EMBREE),
    STATUS(MW_ERROR_PANIC),
};

#define FUNCTION(f) {(const void *)(size_t)&f, #f}

struct function_entry {
    const void *address;
    const char *name;
};

int main(void) {
    /* Casting function pointers through size_t keeps -Wpedantic quiet in C and C++. */
    const struct function_entry functions[] = {
        FUNCTION(mw_last_error),
        FUNCTION(mw_status_name),
        FUNCTION(mw_displacement_constant),
        FUNCTION(mw_displacement_sine),
        FUNCTION(mw_displacement_fbm),
        FUNCTION(mw_displacement_height_map_luma8),
        FUNCTION(mw_displacement_height_map_luma16),
        FUNCTION(mw_displacement_height_map_file),
        FUNCTION(mw_displacement_callback),
        FUNCTION(mw_displacement_free),
        FUNCTION(mw_mesh_new),
        FUNCTION(mw_mesh_free),
        FUNCTION(mw_mesh_attach),
        FUNCTION(mw_detach),
        FUNCTION(mw_mesh_new_geometry),
        FUNCTION(mw_geometry_release),
        FUNCTION(mw_mesh_hit),
        FUNCTION(mw_mesh_microtriangle),
        FUNCTION(mw_mesh_new_with_options),
        FUNCTION(mw_mesh_stats),
        FUNCTION(mw_mesh_cache_stats),
        FUNCTION(mw_shader_new),
        FUNCTION(mw_shader_shade),
        FUNCTION(mw_shader_free),
    };
    int failures = 0;
    size_t count = sizeof functions / sizeof functions[0];
    for (size_t i = 0; i < count; i++) {
        if (!functions[i].address) {
            printf("missing %s\n", functions[i].name);
            failures++;
        }
        printf("function %s\n", functions[i].name);
    }
    for (size_t i = 0; i < sizeof statuses / sizeof statuses[0]; i++) {
        const char *name = mw_status_name(statuses[i].code);
        printf("status %s %d\n", statuses[i].name, (int)statuses[i].code);
        if (strcmp(name, statuses[i].name) != 0) {
            printf("mismatch: the library names %d %s\n", (int)statuses[i].code, name);
            failures++;
        }
    }
    if (strcmp(mw_status_name((mw_status)99), "MW_STATUS_UNKNOWN") != 0) {
        printf("mismatch: unknown status\n");
        failures++;
    }
    if (strcmp(mw_last_error(), "") != 0) {
        printf("mismatch: last error is not empty at start\n");
        failures++;
    }
    /* The last error: set by a failing call, kept by the _free functions and the helpers,
     * cleared by a succeeding call. */
    mw_displacement *d = NULL;
    if (mw_displacement_constant(0.0f, NULL) != MW_ERROR_NULL_POINTER ||
        strcmp(mw_last_error(), "mw_displacement_constant: out is NULL") != 0) {
        printf("mismatch: a failing call's last error: %s\n", mw_last_error());
        failures++;
    }
    mw_displacement_free(NULL);
    mw_mesh_free(NULL);
    mw_shader_free(NULL);
    (void)mw_status_name(MW_OK);
    if (strcmp(mw_last_error(), "mw_displacement_constant: out is NULL") != 0) {
        printf("mismatch: the last error was not kept: %s\n", mw_last_error());
        failures++;
    }
    if (mw_displacement_constant(0.0f, &d) != MW_OK || strcmp(mw_last_error(), "") != 0) {
        printf("mismatch: a succeeding call did not clear the last error\n");
        failures++;
    }
    mw_displacement_free(d);
    printf("layout sizeof mw_hit_info %u\n", (unsigned)sizeof(mw_hit_info));
    printf("layout offsetof mw_hit_info.i %u\n", (unsigned)offsetof(mw_hit_info, i));
    printf("layout offsetof mw_hit_info.j %u\n", (unsigned)offsetof(mw_hit_info, j));
    printf("layout offsetof mw_hit_info.k %u\n", (unsigned)offsetof(mw_hit_info, k));
    printf("layout offsetof mw_hit_info.upper %u\n", (unsigned)offsetof(mw_hit_info, upper));
    printf("layout offsetof mw_hit_info.index %u\n", (unsigned)offsetof(mw_hit_info, index));
    printf("layout offsetof mw_hit_info.uv %u\n", (unsigned)offsetof(mw_hit_info, uv));
#define SHADING(field) \
    printf("layout offsetof mw_shading.%s %u\n", #field, (unsigned)offsetof(mw_shading, field))
    printf("layout sizeof mw_shading %u\n", (unsigned)sizeof(mw_shading));
    SHADING(point);
    SHADING(normal);
    SHADING(geometric_normal);
    SHADING(base_normal);
    SHADING(uv);
    SHADING(dpdu);
    SHADING(dpdv);
    SHADING(tangents);
    SHADING(i);
    SHADING(j);
    SHADING(k);
    SHADING(upper);
    SHADING(index);
#define OPTIONS(field)                                                                        \
    printf("layout offsetof mw_mesh_options.%s %u\n", #field,                                 \
           (unsigned)offsetof(mw_mesh_options, field))
    printf("layout sizeof mw_mesh_options %u\n", (unsigned)sizeof(mw_mesh_options));
    OPTIONS(size);
    OPTIONS(n);
    OPTIONS(patches_per_side);
    OPTIONS(hierarchy);
    OPTIONS(reserved);
    OPTIONS(cache_bytes);
    const mw_mesh_options defaults = MW_MESH_OPTIONS_INIT(64);
    printf("constant MW_MESH_OPTIONS_INIT %u %u %u %u %u %llu\n", (unsigned)defaults.size,
           (unsigned)defaults.n, (unsigned)defaults.patches_per_side,
           (unsigned)defaults.hierarchy, (unsigned)defaults.reserved,
           (unsigned long long)defaults.cache_bytes);
    printf("constant MW_CACHE_BYTES_DEFAULT %llu\n", (unsigned long long)MW_CACHE_BYTES_DEFAULT);
#define MESH_STATS(field)                                                                     \
    printf("layout offsetof mw_route_stats.%s %u\n", #field,                                   \
           (unsigned)offsetof(mw_route_stats, field))
    printf("layout sizeof mw_route_stats %u\n", (unsigned)sizeof(mw_route_stats));
    MESH_STATS(triangles);
    MESH_STATS(walk);
    MESH_STATS(general);
    MESH_STATS(normals_across_face);
    MESH_STATS(columns_cross);
    MESH_STATS(twisted_walls);
    MESH_STATS(rounding);
#define CACHE_STATS(field)                                                                    \
    printf("layout offsetof mw_cache_stats.%s %u\n", #field,                                  \
           (unsigned)offsetof(mw_cache_stats, field))
    printf("layout sizeof mw_cache_stats %u\n", (unsigned)sizeof(mw_cache_stats));
    CACHE_STATS(bytes);
    CACHE_STATS(hits);
    CACHE_STATS(misses);
    printf("constant MW_TANGENTS_UV %u\n", (unsigned)MW_TANGENTS_UV);
    printf("constant MW_TANGENTS_FRAME %u\n", (unsigned)MW_TANGENTS_FRAME);
    printf("layout sizeof mw_status %u\n", (unsigned)sizeof(mw_status));
    printf("%s\n", failures ? "FAILED" : "OK");
    return failures ? 1 : 0;
}
