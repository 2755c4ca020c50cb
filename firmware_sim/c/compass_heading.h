/*
 * compass_heading.h - the heading (docs/algorithm.md §7): the calibrated field rotated to the
 * horizontal with roll and pitch (the thesis' eq. 8), then heading = atan2, clockwise from
 * magnetic north. One pure function of its arguments, physical units, callable from any
 * context.
 */
#ifndef COMPASS_HEADING_H
#define COMPASS_HEADING_H

#ifdef USE_COMPASS

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float heading_deg;   /* [0, 360), clockwise from magnetic north (x pointing east: 90) */
    float dip_deg;       /* angle of the field below the horizontal */
    float horizontal_ut; /* |(BTx, BTy)|: the heading is meaningless when it is (near) 0 */
} compass_heading_t;

/* Heading of field_ut (device frame, calibrated, uT) at roll_deg and pitch_deg
 * (docs/algorithm.md §7.1-7.2). */
void compass_heading(const float field_ut[3], float roll_deg, float pitch_deg,
                     compass_heading_t *h);

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_HEADING_H */
