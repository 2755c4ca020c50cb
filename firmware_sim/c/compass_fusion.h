/*
 * compass_fusion.h - the fused orientation (docs/algorithm.md §5.4): a quaternion propagated by
 * the gyroscope and corrected by the accelerometer and the calibrated magnetometer, a
 * complementary (Mahony-type) filter in the manner of x-io's Fusion AHRS: one gain, start-up
 * and recovery with a high gain ramped down, acceleration rejection, magnetic rejection against
 * the field magnitude and dip learned from the data (seeded by the calibration's fitted field;
 * never an assumed site), a rejection timeout after which the sensor is trusted again, a gyro
 * bias learned while the unit is still, and a heading that stays defined at pitch +-90.
 * Physical units in (rad/s, unit vector + g, uT); the state is the caller-owned
 * compass_fusion_t. firmware_sim/c/README.md compares it with Fusion.
 */
#ifndef COMPASS_FUSION_H
#define COMPASS_FUSION_H

#ifdef USE_COMPASS

#include "compass_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define COMPASS_FUSION_GAIN 0.5f           /* rad/s of correction per unit of error (Fusion's) */
#define COMPASS_FUSION_STARTUP_GAIN 10.0f  /* gain at start-up and at a recovery, ramped down */
#define COMPASS_FUSION_STARTUP_S 3.0f      /* ramp from the start-up gain to the gain, s (as
                                            * Fusion's: a first sample taken in motion can be
                                            * tens of degrees off in tilt, and 1 s of ramp left
                                            * 10-20 deg for the low gain to remove over ~10 s) */
#define COMPASS_FUSION_RECOVERY_S 1.0f     /* ramp after a saturated gyro sample, s */
#define COMPASS_FUSION_AGREE_SIN2 0.00274f /* recovery ends once both corrections are within
                                              3 deg (sin^2) ... */
#define COMPASS_FUSION_AGREE_SAMPLES 3u    /* ... for this many samples in a row (also: the
                                              heading has settled after a start) */
/* Through a gyro saturation the estimate coasts on the clipped rate and its heading is reported
 * (the sample flagged saturated) while the checks below defend it; once one shows the coast
 * wrong, or cannot run on a clipped sample, the heading is withheld until the recovery ends
 * (both corrections agree again). The checks, on every sample of the recovery:
 * - the magnetometer's heading error (through the estimated tilt) and the accelerometer's tilt
 *   error, each where its gates accept the sample, beyond COMPASS_FUSION_COAST_CHECK_SIN2;
 * - a clipped sample without a usable, undisturbed field: nothing checks the rotation the gyro
 *   did not measure;
 * - more clipped samples than this since the recovery began: the rotation beyond the range is
 *   unmeasured, and a slow excess (a few deg/s beyond 2,000) adds up unseen by the 5 deg check
 *   (5 samples at 50 Hz; fast-wrist's flicks clip 1-2 samples at a time). */
#define COMPASS_FUSION_COAST_MAX_S 0.1f
#define COMPASS_FUSION_COAST_CHECK_SIN2 0.00760f /* 5 deg: a coast this far off is wrong (a
                                                    clipped 200 Hz sample of a knock turns the
                                                    estimate by 10 deg) */
#define COMPASS_FUSION_SNAP_MAX_RADPS 0.35f /* a new calibration's heading snap waits until the
                                               body turns slower than this (20 deg/s) */
/* Acceleration rejection: by |a| only. An angle gate against the estimate (Fusion's) selects
 * phases of an arm swing and biases the tilt (firmware_sim/c/README.md). */
#define COMPASS_FUSION_ACCEL_NORM_GATE 0.2f  /* accel ignored while ||a|/g - 1| > this */
/* Magnetic rejection: the heading error as sin^2 (a cross product of unit vectors), |B|, dip. */
#define COMPASS_FUSION_MAG_REJECT_SIN2 0.0301537f /* mag ignored beyond 10 deg of heading error */
#define COMPASS_FUSION_FIELD_GATE 0.08f    /* ... or ||B| - B_ref| > this * B_ref */
#define COMPASS_FUSION_DIP_GATE_DEG 25.0f   /* ... or |dip - dip_ref| > this */
#define COMPASS_FUSION_REFERENCE_TAU_S 20.0f /* time constant of the learned |B| and dip */
#define COMPASS_FUSION_TIMEOUT_S 5.0f      /* rejection timeout (Fusion's recovery trigger) */
#define COMPASS_FUSION_STILL_RADPS 0.05f   /* gyro bias learned while every axis is below this */
#define COMPASS_FUSION_STILL_S 1.0f        /* ... for this long */
#define COMPASS_FUSION_BIAS_TAU_S 8.0f     /* time constant of the learned bias (the first
                                              still samples are averaged: a fast start) */
#define COMPASS_FUSION_BIAS_BLOCK_S 0.25f  /* the bias learns from blocks of this length, each
                                              only once the next one was still too: the first
                                              samples of a motion are below the threshold
                                              and, always in the same sense on a turntable,
                                              biased the estimate by 0.04 deg/s */
/* Still and settled, the unit's heading is the magnetometer's noise through the gain and the
 * tilt's error through the dip (a tilt error d turns the measured horizontal field by about
 * d tan(dip), 3.5 d at Tampere): the magnetometer's correction takes a lower gain and the
 * accelerometer's a higher one once the gyro has been still for this long. */
#define COMPASS_FUSION_STILL_GAIN_S 0.3f
#define COMPASS_FUSION_STILL_MAG_GAIN 0.25f   /* rad/s per unit of error, still */
#define COMPASS_FUSION_STILL_ACCEL_GAIN 2.0f  /* rad/s per unit of error, still */
#define COMPASS_FUSION_VERTICAL_COS 0.05f  /* below this |x_h| (pitch beyond ~87 deg) the
                                            * heading blends in the top face's azimuth */

typedef struct {
    uint16_t rate_hz; /* 1..200 */
} compass_fusion_settings_t;

/* What one sample offers the filter; a NULL pointer = not usable this sample. */
typedef struct {
    const float *gyro_radps; /* device frame, bias not removed, clipped at the range when
                                saturated; NULL: none or not measured */
    const float *a_hat;      /* unit accelerometer vector; NULL: saturated or no gravity */
    const float *field_ut;   /* calibrated field, device frame; NULL: saturated or unusable */
    float a_norm_g;          /* |a| in g (with a_hat) */
    float expected_field_ut; /* the calibration's fitted |B| (0: none, learn it) */
    uint8_t gyro_saturated;  /* an axis at its range limit: the rotation is unknown */
    uint8_t snap_heading;    /* the calibration changed: take the heading from this field */
} compass_fusion_input_t;

typedef struct {
    float heading_deg;   /* [0, 360) */
    float roll_deg;      /* (-180, 180] */
    float pitch_deg;     /* [-90, 90] */
    float dip_deg;       /* of this sample's field against the estimated up (0 without one) */
    float horizontal_ut; /* horizontal part of this sample's field (0 without one) */
    uint8_t valid;       /* 1: heading_deg is an orientation estimate to report */
    uint8_t recovering;  /* 1: after a saturated gyro sample, until the accelerometer and the
                            magnetometer agree with the estimate again (or the ramp ends) */
    uint8_t coast_lost;  /* 1: recovering, and a check showed the coast wrong (not valid) */
    uint8_t accel_used, mag_used; /* this sample's corrections (0: rejected or not usable) */
} compass_fusion_output_t;

/* Members are private: use the functions. */
typedef struct {
    compass_fusion_settings_t settings;
    float q[4];                /* device -> world (NWU) rotation, w x y z */
    float gyro_bias_radps[3];
    float field_ref_ut;        /* learned |B| (0: none yet) */
    float dip_ref_deg;         /* learned dip */
    float ramped_gain;
    float ramp_step;           /* gain decrement per sample */
    uint32_t still_samples;
    int32_t accel_trigger, mag_trigger; /* Fusion's recovery triggers, 0..timeout samples */
    uint32_t reference_samples; /* samples in the learned reference (fast start) */
    uint8_t initialised;       /* 1: q holds an estimate */
    uint8_t ramping;           /* 1: start-up or recovery gain */
    uint8_t recovering;        /* 1: recovery after gyro saturation (the estimate coasts) */
    uint8_t accel_trusted;     /* 1: rejection timed out, the accelerometer is trusted again */
    uint8_t mag_trusted;       /* 1: rejection timed out, the magnetometer is trusted again */
    uint8_t agree_samples;     /* recovery: samples in a row whose corrections agree */
    uint8_t heading_agreed;    /* samples in a row the heading agreed with the magnetometer
                                  (COMPASS_FUSION_AGREE_SIN2) since the last start or
                                  recovery, up to
                                  COMPASS_FUSION_AGREE_SAMPLES (settled) */
    uint8_t bias_pending;      /* 1: bias_pending_radps holds a still block not yet learned */
    uint8_t coast_lost;        /* 1: recovering and a check showed the coast wrong: the heading
                                  is withheld until the recovery ends */
    uint16_t clipped_samples;  /* saturated gyro samples since the recovery began (capped) */
    float bias_block_radps[3];   /* sum of the still block being collected */
    float bias_pending_radps[3]; /* sum of the last complete still block */
    uint32_t bias_samples;       /* samples learned into the bias (fast start), capped */
    uint32_t bias_block_samples; /* samples in the block being collected */
} compass_fusion_t;

/* No estimate; settings as given (already valid). */
void compass_fusion_init(compass_fusion_t *f, const compass_fusion_settings_t *settings);
/* New rate: the ramp and the timeouts follow; the estimate stays. */
void compass_fusion_set_settings(compass_fusion_t *f, const compass_fusion_settings_t *settings);
/* The next sample starts afresh (start-up ramp, reference and bias kept). */
void compass_fusion_restart(compass_fusion_t *f);
/* One sample. */
void compass_fusion_update(compass_fusion_t *f, const compass_fusion_input_t *in,
                           compass_fusion_output_t *out);

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_FUSION_H */
