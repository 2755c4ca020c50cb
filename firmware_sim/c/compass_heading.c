/*
 * compass_heading.c - tilt compensation and the heading arctangent (docs/algorithm.md §7).
 * Pure, no state.
 */
#include "compass_heading.h"

#ifdef USE_COMPASS

#include "compass_math.h"

void compass_heading(const float field_ut[3], float roll_deg, float pitch_deg,
                     compass_heading_t *h)
{
    float fx = field_ut[0], fy = field_ut[1], fz = field_ut[2];
    float sr = sinf(roll_deg * COMPASS_RAD_PER_DEG), cr = cosf(roll_deg * COMPASS_RAD_PER_DEG);
    float sp = sinf(pitch_deg * COMPASS_RAD_PER_DEG), cp = cosf(pitch_deg * COMPASS_RAD_PER_DEG);
    /* the field in the horizontal frame: BTx along the device's x axis projected on the
     * horizontal, BTy along its y axis projected, BTz up (eq. 8, docs/algorithm.md §7.1) */
    float btx = fx * cp + fy * sp * sr + fz * sp * cr;
    float bty = fy * cr - fz * sr;
    float btz = -fx * sp + (fy * sr + fz * cr) * cp;
    float heading_deg = atan2f(bty, btx) * COMPASS_DEG_PER_RAD; /* docs/algorithm.md §7.2 */
    if (heading_deg < 0.0f) {
        heading_deg += 360.0f;
    }
    if (heading_deg >= 360.0f) {
        heading_deg -= 360.0f;
    }
    h->horizontal_ut = sqrtf(btx * btx + bty * bty);
    h->heading_deg = heading_deg;
    h->dip_deg = atan2f(-btz, h->horizontal_ut) * COMPASS_DEG_PER_RAD;
}

#else  /* !USE_COMPASS */
typedef int compass_heading_is_empty_without_use_compass;
#endif /* USE_COMPASS */
