/*
 * compass_types.h - what every part of the compass module shares: the status codes, the sample
 * rate range and the sensor scales and limits of the unit (the same values as
 * protocol/scales.py). Included by compass.h; a caller includes compass.h, not this file.
 */
#ifndef COMPASS_TYPES_H
#define COMPASS_TYPES_H

#ifdef USE_COMPASS

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define COMPASS_RATE_MIN_HZ 1u
#define COMPASS_RATE_MAX_HZ 200u

/* ---- sensor scales of the emulated/real unit (same values as protocol/scales.py) ----------- */
#define COMPASS_MAG_UT_PER_COUNT 0.1f            /* FXOS8700CQ magnetometer */
#define COMPASS_ACCEL_COUNTS_PER_G 1024.0f       /* FXOS8700CQ +-8 g, 14-bit */
#define COMPASS_STANDARD_GRAVITY_MPS2 9.80665f   /* g in the inertial calibration's m/s^2 */
#define COMPASS_GYRO_COUNTS_PER_DPS 16.0f        /* FXAS21002C +-2000 deg/s */
#define COMPASS_MAG_SATURATED_COUNTS 12000       /* |count| >= this: saturated (+-1200 uT) */
#define COMPASS_ACCEL_SATURATED_HIGH_COUNTS 8191 /* count >= this: saturated (14-bit limit) */
#define COMPASS_ACCEL_SATURATED_LOW_COUNTS (-8192) /* count <= this: saturated */
#define COMPASS_GYRO_SATURATED_COUNTS 32000      /* |count| >= this: saturated (+-2000 deg/s) */
#define COMPASS_GYRO_NOT_MEASURED INT16_MIN      /* on all three axes: no gyro sample */

typedef enum {
    COMPASS_OK = 0,
    COMPASS_ERR_NULL = 1,        /* a required pointer was NULL */
    COMPASS_ERR_RATE = 2,        /* rate outside 1..200 Hz */
    COMPASS_ERR_CUTOFF = 3,      /* cutoff not finite or negative */
    COMPASS_ERR_TILT_MODE = 4,   /* unknown compass_tilt_mode_t */
    COMPASS_ERR_NOT_RUNNING = 5, /* update/stop while stopped */
    COMPASS_ERR_RUNNING = 6,     /* start while running */
    COMPASS_ERR_CALIBRATION = 7, /* stored calibration not finite, or W^-1 singular */
    COMPASS_ERR_RANGE = 8,       /* an index or length argument out of range */
    COMPASS_ERR_INTERVAL = 9     /* recal interval 0 samples */
} compass_status_t;

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_TYPES_H */
