/*
 * compass_math.h - small single-precision helpers shared by the compass sources. Internal: not
 * included by compass.h and not for callers. Pure, static inline, no state.
 */
#ifndef COMPASS_MATH_H
#define COMPASS_MATH_H

#ifdef USE_COMPASS

#include <math.h>
#include <stdint.h>

#define COMPASS_PI_F 3.14159265358979f
#define COMPASS_DEG_PER_RAD (180.0f / COMPASS_PI_F)
#define COMPASS_RAD_PER_DEG (COMPASS_PI_F / 180.0f)

/* 1 for a finite x, 0 for NaN and +-inf (without isfinite(), which may promote to double). */
static inline int compass_is_finite(float x)
{
    return (x == x) && (x - x == 0.0f);
}

/* x_deg wrapped to [-180, 180). */
static inline float compass_wrap180(float x_deg)
{
    return x_deg - 360.0f * floorf((x_deg + 180.0f) / 360.0f);
}

static inline float compass_clamp(float x, float lo, float hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* Euclidean length of a vector of int16 counts. */
static inline float compass_norm3_counts(const int16_t v[3])
{
    float x = (float)v[0], y = (float)v[1], z = (float)v[2];
    return sqrtf(x * x + y * y + z * z);
}

#endif /* USE_COMPASS */
#endif /* COMPASS_MATH_H */
