/*
 * compass_filter.c - Butterworth coefficients and the biquad step (docs/algorithm.md §6).
 * Pure functions of their arguments, no state of their own, callable from any context.
 */
#include "compass_filter.h"

#ifdef USE_COMPASS

#include "compass_math.h"

compass_status_t compass_butterworth(float rate_hz, float cutoff_hz, compass_biquad_t *c)
{
    float k, k2, norm;
    const float sqrt2 = 1.41421356f;
    if (c == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!compass_is_finite(rate_hz) || rate_hz <= 0.0f) {
        return COMPASS_ERR_RATE;
    }
    if (!compass_is_finite(cutoff_hz) || cutoff_hz <= 0.0f || cutoff_hz >= 0.5f * rate_hz) {
        return COMPASS_ERR_CUTOFF;
    }
    k = tanf(COMPASS_PI_F * cutoff_hz / rate_hz); /* prewarped analog cutoff */
    k2 = k * k;
    norm = 1.0f / (1.0f + sqrt2 * k + k2);
    c->b0 = k2 * norm;
    c->b1 = 2.0f * c->b0;
    c->b2 = c->b0;
    c->a1 = -2.0f * (k2 - 1.0f) * norm;      /* + a1 y[k-1] (docs/algorithm.md §6.1) */
    c->a2 = -(1.0f - sqrt2 * k + k2) * norm; /* + a2 y[k-2] */
    return COMPASS_OK;
}

void compass_biquad_init(compass_biquad_state_t *st, float x)
{
    st->x1 = st->x2 = st->y1 = st->y2 = x;
}

#else  /* !USE_COMPASS */
typedef int compass_filter_is_empty_without_use_compass;
#endif /* USE_COMPASS */
