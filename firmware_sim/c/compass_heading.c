/*
 * compass_heading.c - tilt compensation and the heading arctangent (docs/algorithm.md §7).
 * Pure functions, no state.
 */
#include "compass_heading.h"

#ifdef USE_COMPASS

#include "compass_math.h"

void compass_heading_level(const float field_ut[3], float roll_deg, float pitch_deg,
                           float level_ut[3])
{
    float fx = field_ut[0], fy = field_ut[1], fz = field_ut[2];
    float sr = sinf(roll_deg * COMPASS_RAD_PER_DEG), cr = cosf(roll_deg * COMPASS_RAD_PER_DEG);
    float sp = sinf(pitch_deg * COMPASS_RAD_PER_DEG), cp = cosf(pitch_deg * COMPASS_RAD_PER_DEG);
    level_ut[0] = fx * cp + fy * sp * sr + fz * sp * cr; /* eq. 8 */
    level_ut[1] = fy * cr - fz * sr;                     /* eq. 8 */
    level_ut[2] = -fx * sp + (fy * sr + fz * cr) * cp;
}

float compass_heading_deg(const float level_ut[3])
{
    /* eq. 15 in our frame (docs/algorithm.md §2, §7.2) */
    float heading_deg = atan2f(level_ut[1], level_ut[0]) * COMPASS_DEG_PER_RAD;
    if (heading_deg < 0.0f) {
        heading_deg += 360.0f;
    }
    if (heading_deg >= 360.0f) {
        heading_deg -= 360.0f;
    }
    return heading_deg;
}

float compass_heading_dip_deg(const float level_ut[3])
{
    float bh = sqrtf(level_ut[0] * level_ut[0] + level_ut[1] * level_ut[1]);
    return atan2f(-level_ut[2], bh) * COMPASS_DEG_PER_RAD;
}

#else  /* !USE_COMPASS */
typedef int compass_heading_is_empty_without_use_compass;
#endif /* USE_COMPASS */
