/*
 * compass_filter.h - the second-order Butterworth low-pass as one biquad (docs/algorithm.md §6),
 * in the shape of CMSIS-DSP's arm_biquad_cascade_df1_f32: the caller owns the coefficients
 * (compass_biquad_t) and every filter's state (compass_biquad_state_t); coefficients and state
 * are initialised separately and the process step reads the coefficients, updates one state.
 * Pure functions of their arguments; callable from any context.
 */
#ifndef COMPASS_FILTER_H
#define COMPASS_FILTER_H

#ifdef USE_COMPASS

#include "compass_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Coefficients, CMSIS-DSP order {b0, b1, b2, a1, a2}:
 * y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] + a1 y[k-1] + a2 y[k-2]
 * (the thesis' sign convention of eq. 16, which is also CMSIS-DSP's: docs/algorithm.md §6.1). */
typedef struct {
    float b0, b1, b2;
    float a1, a2;
} compass_biquad_t;

/* One filter's history: the last two inputs and outputs. */
typedef struct {
    float x1, x2, y1, y2;
} compass_biquad_state_t;

/* Coefficient init: Butterworth 2nd-order low-pass by the bilinear transform, prewarped
 * (docs/algorithm.md §6.1). COMPASS_ERR_RATE / COMPASS_ERR_CUTOFF for a rate <= 0 or a cutoff
 * outside (0, rate / 2); c is unchanged then. */
compass_status_t compass_butterworth(float rate_hz, float cutoff_hz, compass_biquad_t *c);

/* State init: the filter's steady state for a constant input x (no start-up transient). */
void compass_biquad_init(compass_biquad_state_t *st, float x);

/* Process one sample x; returns y[k]. Inline: it runs several times a sample. */
static inline float compass_biquad_process(const compass_biquad_t *c, compass_biquad_state_t *st,
                                           float x)
{
    float y = c->b0 * x + c->b1 * st->x1 + c->b2 * st->x2 + c->a1 * st->y1 + c->a2 * st->y2;
    st->x2 = st->x1;
    st->x1 = x;
    st->y2 = st->y1;
    st->y1 = y;
    return y;
}

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_FILTER_H */
