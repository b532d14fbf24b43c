/*
 * A renderer's use of microwalk from C: the renderer's own Embree device and scene hold an
 * ordinary triangle mesh (the ground), a displaced mesh attached with mw_mesh_attach, and an
 * instance of a second scene holding a geometry of the same mesh made with
 * mw_mesh_new_geometry. The mesh is made with mw_mesh_new_with_options (two patches a side).
 * It traces a small image with rtcIntersect1 and shades each hit by its normal (on the
 * displaced mesh, the smooth normal mw_shader_shade gives, turned into world space for the
 * instance), its object and the microtriangle mw_mesh_hit reports.
 *
 *   render OUT.pgm [HITS.bin]
 *
 * writes the image as a binary PGM and, optionally, every pixel's hit as six little-endian
 * uint32 (geomID, instID, primID, then the bits of t, u and v). The test suite builds this
 * file against include/microwalk.h and libmicrowalk.a, runs it, and compares both outputs
 * with the same scene traced through microwalk's Rust API (tests/capi_c.rs), pixel for pixel
 * and bit for bit: keep the two in step.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <embree4/rtcore.h>

#include "microwalk.h"

enum { WIDTH = 96, HEIGHT = 72, GRID = 4, RESOLUTION = 6 };

static void check(mw_status status, const char *what) {
    if (status != MW_OK) {
        fprintf(stderr, "render: %s failed: %s: %s\n", what, mw_status_name(status),
                mw_last_error());
        exit(1);
    }
}

static void check_embree(RTCDevice device, const char *what) {
    enum RTCError error = rtcGetDeviceError(device);
    if (error != RTC_ERROR_NONE) {
        fprintf(stderr, "render: %s failed: %s\n", what, rtcGetErrorString(error));
        exit(1);
    }
}

/* The ground: a quad at z = -0.4, as an ordinary Embree triangle mesh. */
static unsigned int attach_ground(RTCDevice device, RTCScene scene) {
    static const float vertices[4][3] = {
        {-4.0f, -2.0f, -0.4f}, {5.0f, -2.0f, -0.4f}, {5.0f, 6.0f, -0.4f}, {-4.0f, 6.0f, -0.4f}};
    static const unsigned int triangles[2][3] = {{0, 1, 2}, {0, 2, 3}};
    RTCGeometry ground = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
    float *v = (float *)rtcSetNewGeometryBuffer(ground, RTC_BUFFER_TYPE_VERTEX, 0,
                                                RTC_FORMAT_FLOAT3, 3 * sizeof(float), 4);
    unsigned int *t = (unsigned int *)rtcSetNewGeometryBuffer(
        ground, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned int), 2);
    check_embree(device, "the ground's buffers");
    memcpy(v, vertices, sizeof vertices);
    memcpy(t, triangles, sizeof triangles);
    rtcCommitGeometry(ground);
    unsigned int id = rtcAttachGeometry(scene, ground);
    rtcReleaseGeometry(ground);
    check_embree(device, "attaching the ground");
    return id;
}

/* The displaced patch: GRID x GRID quads over [-1, 1]^2 in the plane z = 0, normals +z,
 * uv over [0, 1]^2, displaced by fractal noise. */
static mw_mesh *make_patch(void) {
    enum { SIDE = GRID + 1, VERTICES = SIDE * SIDE, TRIANGLES = 2 * GRID * GRID };
    float positions[VERTICES][3], normals[VERTICES][3], uvs[VERTICES][2];
    uint32_t indices[TRIANGLES][3];
    for (int j = 0; j < SIDE; j++) {
        for (int i = 0; i < SIDE; i++) {
            int k = j * SIDE + i;
            positions[k][0] = -1.0f + 0.5f * (float)i;
            positions[k][1] = -1.0f + 0.5f * (float)j;
            positions[k][2] = 0.0f;
            normals[k][0] = 0.0f;
            normals[k][1] = 0.0f;
            normals[k][2] = 1.0f;
            uvs[k][0] = 0.25f * (float)i;
            uvs[k][1] = 0.25f * (float)j;
        }
    }
    int t = 0;
    for (int j = 0; j < GRID; j++) {
        for (int i = 0; i < GRID; i++) {
            uint32_t a = (uint32_t)(j * SIDE + i);
            uint32_t row = SIDE;
            indices[t][0] = a, indices[t][1] = a + 1, indices[t][2] = a + row + 1, t++;
            indices[t][0] = a, indices[t][1] = a + row + 1, indices[t][2] = a + row, t++;
        }
    }
    mw_displacement *noise = NULL;
    check(mw_displacement_fbm(0.3f, 1.5f, 4, 2.0f, 0.5f, 11, &noise), "mw_displacement_fbm");
    /* Two patches a side instead of the default three; the hits do not change. */
    mw_mesh_options options = MW_MESH_OPTIONS_INIT(RESOLUTION);
    options.patches_per_side = 2;
    mw_mesh *mesh = NULL;
    check(mw_mesh_new_with_options(&positions[0][0], &normals[0][0], &uvs[0][0], VERTICES,
                                   &indices[0][0], TRIANGLES, &options, noise, &mesh),
          "mw_mesh_new_with_options");
    /* The mesh holds its own reference to the displacement. */
    mw_displacement_free(noise);
    return mesh;
}

struct ids {
    unsigned int ground, patch, instance;
};

/* The instance's transform, column major: a quarter turn about z, then a move. */
static const float xfm[12] = {0.0f, 1.0f, 0.0f,  -1.0f, 0.0f, 0.0f,
                              0.0f, 0.0f, 1.0f,  2.25f, 1.0f, 0.125f};

/* One pixel's grey level: background, or the hit's object brightness times a Lambert term
 * (of the smooth normal on the displaced mesh, of Ng on the ground), darker on upper
 * microtriangles and a little brighter with the texture coordinate u. */
static unsigned char shade(const struct RTCRayHit *rh, const mw_mesh *mesh,
                           const mw_shader *shader, const struct ids *ids) {
    if (rh->hit.geomID == RTC_INVALID_GEOMETRY_ID) {
        return (unsigned char)(0.1f * 255.0f + 0.5f);
    }
    float nx = rh->hit.Ng_x, ny = rh->hit.Ng_y, nz = rh->hit.Ng_z;
    float base;
    int displaced;
    if (rh->hit.instID[0] == ids->instance) {
        base = 0.8f, displaced = 1;
    } else if (rh->hit.geomID == ids->patch) {
        base = 1.0f, displaced = 1;
    } else {
        base = 0.5f, displaced = 0;
    }
    if (displaced) {
        /* The smooth normal is in the mesh's object space: for the instance, turn it by the
         * transform's linear part (a rotation, so no inverse transpose is needed). */
        mw_shading s;
        check(mw_shader_shade(shader, rh->hit.primID, rh->hit.u, rh->hit.v, &s),
              "mw_shader_shade");
        nx = s.normal[0], ny = s.normal[1], nz = s.normal[2];
        if (rh->hit.instID[0] == ids->instance) {
            float wx = (xfm[0] * nx + xfm[3] * ny) + xfm[6] * nz;
            float wy = (xfm[1] * nx + xfm[4] * ny) + xfm[7] * nz;
            float wz = (xfm[2] * nx + xfm[5] * ny) + xfm[8] * nz;
            nx = wx, ny = wy, nz = wz;
        }
    }
    float len = sqrtf(nx * nx + ny * ny + nz * nz);
    float lambert = fabsf((nx * 0.48f + ny * 0.6f + nz * 0.64f) / len);
    if (displaced) {
        /* With instancing, geomID names the geometry in the instanced scene: here always a
         * geometry of the same mesh. */
        mw_hit_info info;
        check(mw_mesh_hit(mesh, rh->hit.primID, rh->hit.u, rh->hit.v, &info), "mw_mesh_hit");
        if (info.upper) {
            base = base * 0.75f;
        }
        base = base * (0.9f + 0.1f * info.uv[0]);
    }
    float s = base * (0.2f + 0.8f * lambert);
    return (unsigned char)(s * 255.0f + 0.5f);
}

static uint32_t bits(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: render OUT.pgm [HITS.bin]\n");
        return 2;
    }
    RTCDevice device = rtcNewDevice(NULL);
    if (!device) {
        fprintf(stderr, "render: rtcNewDevice failed: %s\n",
                rtcGetErrorString(rtcGetDeviceError(NULL)));
        return 1;
    }
    RTCScene scene = rtcNewScene(device);
    struct ids ids;
    ids.ground = attach_ground(device, scene);

    mw_mesh *mesh = make_patch();
    /* The shader holds its own reference to the mesh; one shader serves all threads. */
    mw_shader *shader = NULL;
    check(mw_shader_new(mesh, &shader), "mw_shader_new");
    /* Way 1: the scene holds the displaced geometry; mw_detach gives it back. */
    check(mw_mesh_attach(mesh, scene, &ids.patch), "mw_mesh_attach");

    /* Way 2: we hold a geometry of the same mesh, put it in a scene of its own and instance
     * that scene, turned a quarter turn about z and moved. */
    RTCGeometry copy = NULL;
    check(mw_mesh_new_geometry(mesh, device, &copy), "mw_mesh_new_geometry");
    RTCScene instanced = rtcNewScene(device);
    rtcAttachGeometry(instanced, copy);
    rtcCommitScene(instanced);
    RTCGeometry instance = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_INSTANCE);
    rtcSetGeometryInstancedScene(instance, instanced);
    rtcSetGeometryTransform(instance, 0, RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, xfm);
    rtcCommitGeometry(instance);
    ids.instance = rtcAttachGeometry(scene, instance);
    rtcReleaseGeometry(instance);
    rtcCommitScene(scene);
    check_embree(device, "building the scene");

    static unsigned char image[HEIGHT][WIDTH];
    static uint32_t hits[HEIGHT][WIDTH][6];
    const float eye[3] = {0.5f, -3.0f, 2.2f};
    const float forward[3] = {0.0f, 1.0f, -0.6f};
    const float right[3] = {0.93f, 0.0f, 0.0f};
    const float up[3] = {0.0f, 0.36f, 0.6f};
    for (int y = 0; y < HEIGHT; y++) {
        for (int x = 0; x < WIDTH; x++) {
            float sx = 2.0f * ((float)x + 0.5f) / (float)WIDTH - 1.0f;
            float sy = 1.0f - 2.0f * ((float)y + 0.5f) / (float)HEIGHT;
            struct RTCRayHit rh;
            memset(&rh, 0, sizeof rh);
            rh.ray.org_x = eye[0], rh.ray.org_y = eye[1], rh.ray.org_z = eye[2];
            rh.ray.dir_x = (forward[0] + right[0] * sx) + up[0] * sy;
            rh.ray.dir_y = (forward[1] + right[1] * sx) + up[1] * sy;
            rh.ray.dir_z = (forward[2] + right[2] * sx) + up[2] * sy;
            rh.ray.tnear = 0.0f;
            rh.ray.tfar = INFINITY;
            rh.ray.mask = 0xFFFFFFFFu;
            rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
            rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
            rtcIntersect1(scene, &rh, NULL);
            image[y][x] = shade(&rh, mesh, shader, &ids);
            uint32_t *h = hits[y][x];
            if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) {
                h[0] = h[1] = h[2] = RTC_INVALID_GEOMETRY_ID;
                h[3] = bits(INFINITY), h[4] = 0, h[5] = 0;
            } else {
                h[0] = rh.hit.geomID, h[1] = rh.hit.instID[0], h[2] = rh.hit.primID;
                h[3] = bits(rh.ray.tfar), h[4] = bits(rh.hit.u), h[5] = bits(rh.hit.v);
            }
        }
    }
    check_embree(device, "tracing");

    FILE *out = fopen(argv[1], "wb");
    if (!out || fprintf(out, "P5\n%d %d\n255\n", WIDTH, HEIGHT) < 0 ||
        fwrite(image, 1, sizeof image, out) != sizeof image || fclose(out) != 0) {
        fprintf(stderr, "render: cannot write %s\n", argv[1]);
        return 1;
    }
    if (argc > 2) {
        FILE *f = fopen(argv[2], "wb");
        if (!f || fwrite(hits, 1, sizeof hits, f) != sizeof hits || fclose(f) != 0) {
            fprintf(stderr, "render: cannot write %s\n", argv[2]);
            return 1;
        }
    }

    /* Teardown, leaking nothing: give back the attached geometry while its scene is alive,
     * release the scenes (the top one holds the instance, which holds the instanced scene,
     * which holds our copy), then give back our copy, then the mesh and the device. */
    check(mw_detach(scene, ids.patch), "mw_detach");
    rtcReleaseScene(scene);
    rtcReleaseScene(instanced);
    check(mw_geometry_release(copy), "mw_geometry_release");
    mw_shader_free(shader);
    mw_mesh_free(mesh);
    check_embree(device, "teardown");
    rtcReleaseDevice(device);
    printf("render: wrote %s (%d x %d)\n", argv[1], WIDTH, HEIGHT);
    return 0;
}
