/*
 * compass_heading.h - the heading (docs/algorithm.md §7): the calibrated field rotated to the
 * horizontal with roll and pitch (the thesis' eq. 8), then heading = atan2 clockwise from
 * magnetic north. Pure functions of their arguments, physical units, callable from any context.
 */
#ifndef COMPASS_HEADING_H
#define COMPASS_HEADING_H

#ifdef USE_COMPASS

#ifdef __cplusplus
extern "C" {
#endif

/* field_ut (device frame, calibrated, uT) rotated to the horizontal by roll_deg and pitch_deg
 * (docs/algorithm.md §7.1): level_ut = (BTx, BTy, BTz), BTx along the device's x axis
 * projected on the horizontal, BTy along its y axis projected, BTz up. */
void compass_heading_level(const float field_ut[3], float roll_deg, float pitch_deg,
                           float level_ut[3]);
/* Heading of a horizontal-frame field, degrees clockwise from magnetic north, in [0, 360)
 * (docs/algorithm.md §7.2). Meaningless when the horizontal part is (near) zero. */
float compass_heading_deg(const float level_ut[3]);
/* Angle of the field below the horizontal, degrees (positive: the field points down). */
float compass_heading_dip_deg(const float level_ut[3]);

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_HEADING_H */
