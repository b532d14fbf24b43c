/* Reports the layout of Embree's ABI structs as the C compiler sees them through the headers of
 * the library being linked. The Rust test `abi` compares every entry with bindgen's structs. */
#include <stddef.h>
#include <embree4/rtcore.h>

struct microwalk_abi_entry {
    const char *name;
    size_t value;
};

#define SIZE(T) {"sizeof " #T, sizeof(struct T)}
#define OFF(T, f) {"offsetof " #T "." #f, offsetof(struct T, f)}

static const struct microwalk_abi_entry entries[] = {
    SIZE(RTCRay), OFF(RTCRay, org_x), OFF(RTCRay, tnear), OFF(RTCRay, dir_x), OFF(RTCRay, time),
    OFF(RTCRay, tfar), OFF(RTCRay, mask), OFF(RTCRay, id), OFF(RTCRay, flags),
    SIZE(RTCHit), OFF(RTCHit, Ng_x), OFF(RTCHit, u), OFF(RTCHit, v), OFF(RTCHit, primID),
    OFF(RTCHit, geomID), OFF(RTCHit, instID),
#if defined(RTC_GEOMETRY_INSTANCE_ARRAY)
    OFF(RTCHit, instPrimID),
#endif
    SIZE(RTCRayHit), OFF(RTCRayHit, ray), OFF(RTCRayHit, hit),
    SIZE(RTCRayHit4), SIZE(RTCRayHit8), SIZE(RTCRayHit16),
    SIZE(RTCRay4), SIZE(RTCRay8), SIZE(RTCRay16),
    SIZE(RTCBounds), OFF(RTCBounds, lower_x), OFF(RTCBounds, upper_x),
    SIZE(RTCBoundsFunctionArguments), OFF(RTCBoundsFunctionArguments, geometryUserPtr),
    OFF(RTCBoundsFunctionArguments, primID), OFF(RTCBoundsFunctionArguments, bounds_o),
    SIZE(RTCIntersectFunctionNArguments), OFF(RTCIntersectFunctionNArguments, valid),
    OFF(RTCIntersectFunctionNArguments, geometryUserPtr),
    OFF(RTCIntersectFunctionNArguments, primID), OFF(RTCIntersectFunctionNArguments, context),
    OFF(RTCIntersectFunctionNArguments, rayhit), OFF(RTCIntersectFunctionNArguments, N),
    OFF(RTCIntersectFunctionNArguments, geomID),
    SIZE(RTCOccludedFunctionNArguments), OFF(RTCOccludedFunctionNArguments, valid),
    OFF(RTCOccludedFunctionNArguments, geometryUserPtr),
    OFF(RTCOccludedFunctionNArguments, primID), OFF(RTCOccludedFunctionNArguments, context),
    OFF(RTCOccludedFunctionNArguments, ray), OFF(RTCOccludedFunctionNArguments, N),
    OFF(RTCOccludedFunctionNArguments, geomID),
    SIZE(RTCFilterFunctionNArguments), OFF(RTCFilterFunctionNArguments, valid),
    OFF(RTCFilterFunctionNArguments, geometryUserPtr), OFF(RTCFilterFunctionNArguments, context),
    OFF(RTCFilterFunctionNArguments, ray), OFF(RTCFilterFunctionNArguments, hit),
    OFF(RTCFilterFunctionNArguments, N),
    SIZE(RTCDisplacementFunctionNArguments),
    OFF(RTCDisplacementFunctionNArguments, geometryUserPtr),
    OFF(RTCDisplacementFunctionNArguments, primID), OFF(RTCDisplacementFunctionNArguments, u),
    OFF(RTCDisplacementFunctionNArguments, v), OFF(RTCDisplacementFunctionNArguments, Ng_x),
    OFF(RTCDisplacementFunctionNArguments, P_x), OFF(RTCDisplacementFunctionNArguments, P_y),
    OFF(RTCDisplacementFunctionNArguments, P_z), OFF(RTCDisplacementFunctionNArguments, N),
    SIZE(RTCRayQueryContext), OFF(RTCRayQueryContext, instID),
    SIZE(RTCIntersectArguments), OFF(RTCIntersectArguments, context),
    SIZE(RTCOccludedArguments), OFF(RTCOccludedArguments, context),
    {"value RTC_INVALID_GEOMETRY_ID", RTC_INVALID_GEOMETRY_ID},
    {"value RTC_MAX_INSTANCE_LEVEL_COUNT", RTC_MAX_INSTANCE_LEVEL_COUNT},
};

const struct microwalk_abi_entry *microwalk_abi_entries(size_t *count) {
    *count = sizeof(entries) / sizeof(entries[0]);
    return entries;
}
