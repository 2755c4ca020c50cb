/*
 * compass.h - the Oloni electronic compass module (firmware, C99). The one header to include.
 *
 * Compiled in with `#define USE_COMPASS` (for example -DUSE_COMPASS); without it every header
 * and source of the module compiles to nothing, so a firmware build can drop the compass.
 *
 * What it does (docs/algorithm.md, the thesis' design with its two equation typos fixed):
 * mag + accel (+ gyro) counts in, one heading per sample out, in a short sequence of steps
 * (compass.c, compass_update), each step one module with its own caller-owned state:
 *   compass_driver.h   the sensors' registers: saved at start, restored at stop (§9)
 *   compass_tilt.h     roll and pitch from the accelerometer or gyro-aided (§5)
 *   compass_fusion.h   the fused orientation: gyro + accel + calibrated mag (§5.4)
 *   compass_filter.h   the Butterworth biquad, CMSIS-DSP shape (§6)
 *   compass_buffer.h   the 7x7x7 orientation-indexed measurement buffer (§3)
 *   compass_fit.h      the 4-parameter hard-iron fit and its accept rule (§4)
 *   compass_heading.h  tilt compensation and heading = atan2 (§7), pure
 *   compass_packets.h  the heading FIFO and the GATT byte packing (§8)
 * The stored calibration (measured by the studio, written to the unit) is applied first:
 * Bc = W^-1 (Br - V) (§4.1); so is the stored inertial calibration, a = S (a_raw - b) and
 * w = w_raw - b, before tilt and fusion (saturation is judged on the raw counts). compass_test.h holds the ABI probes and test hooks (not for
 * firmware callers).
 *
 * Frame (everywhere in the project, docs/algorithm.md §2): device x forward, y left, z up,
 * right-handed. The accelerometer reports specific force: flat and level reads +1 g on z.
 * Angles: with world north-west-up and the device-to-world rotation R = Rz(-heading) Ry(pitch)
 * Rx(roll), roll is the right-handed rotation about x (positive: left side up) and pitch about
 * y (positive: nose down). x pointing east reads heading 90.
 *
 * Rules: no malloc, no globals, no clock (time is a sample-counter argument), no I/O except
 * through the caller's register-access hooks, single-precision float only. All memory lives in
 * compass_state_t, which the caller owns; all its members are private.
 * Thread/ISR contract: every function on one state must be called from one context at a time
 * (for example the magnetometer data-ready handler); the functions are re-entrant across states.
 */
#ifndef COMPASS_H
#define COMPASS_H

#ifdef USE_COMPASS

#include "compass_buffer.h"
#include "compass_driver.h"
#include "compass_filter.h"
#include "compass_fit.h"
#include "compass_fusion.h"
#include "compass_heading.h"
#include "compass_packets.h"
#include "compass_tilt.h"
#include "compass_types.h"

#ifdef __cplusplus
extern "C" {
#endif

#define COMPASS_ABI_VERSION 6u /* bump on any change of a struct or signature of the module */

typedef enum {
    COMPASS_CAL_NONE = 0,
    COMPASS_CAL_RUNTIME = 1,           /* runtime hard-iron fit only */
    COMPASS_CAL_STORED = 2,            /* stored calibration only */
    COMPASS_CAL_STORED_AND_RUNTIME = 3 /* stored, plus a runtime residual hard iron */
} compass_cal_state_t;

/* Why a sample has no valid heading (compass_output_t.sample_status). */
typedef enum {
    COMPASS_SAMPLE_OK = 0,
    COMPASS_SAMPLE_NOT_CALIBRATED = 1, /* neither stored nor runtime calibration yet */
    COMPASS_SAMPLE_SATURATED = 2,      /* a mag or accel axis at its range limit */
    COMPASS_SAMPLE_NO_GRAVITY = 3,     /* accelerometer vector (near) zero */
    COMPASS_SAMPLE_NO_FIELD = 4        /* horizontal field (near) zero */
} compass_sample_status_t;

/* ---- structs crossing the API (each has a compass_sizeof_* function, compass_test.h) ------- */
typedef struct {
    uint16_t rate_hz;                /* 1..200 */
    uint8_t filter_on;               /* Butterworth low-pass (docs/algorithm.md §6.2): 0 / 1 */
    uint8_t tilt_mode;               /* compass_tilt_mode_t */
    float cutoff_hz;                 /* low-pass cutoff; 0 = default (compass_tilt.h) */
    uint32_t recal_interval_samples; /* periodic refit; 0 = COMPASS_RECAL_DEFAULT_S at rate */
    uint8_t runtime_fit_on;          /* 1: runtime hard-iron fit (default); 0: stored only */
    uint8_t reserved[3];
} compass_settings_t;

typedef struct {
    float heading_deg;        /* [0, 360) when heading_valid, else 0 */
    float roll_deg;           /* (-180, 180], after the low-pass when on (accel tilt) */
    float pitch_deg;          /* [-90, 90] */
    float field_ut;           /* |Bc| of this sample after all calibration, uT */
    float fit_error_pct;      /* of the calibration in use (0 when none) */
    uint32_t counter;         /* sample counter of this sample (0 at start) */
    uint16_t heading_decideg; /* 0..3599, or COMPASS_HEADING_INVALID */
    uint8_t heading_valid;
    uint8_t calibrated;
    uint8_t saturated;
    uint8_t packet_ready;     /* 1: packet holds the FIFO's 16 bytes (this sample was the 8th) */
    uint8_t sample_status;    /* compass_sample_status_t */
    uint8_t fit_status;       /* compass_fit_status_t of the last attempt */
    uint8_t packet[COMPASS_HEADING_PACKET_LEN];
} compass_output_t;

typedef struct {
    float fit_error_pct;    /* of the runtime calibration in use */
    float field_ut;         /* fitted field magnitude B (runtime fit), uT */
    float hard_iron_ut[3];  /* runtime hard iron (residual after the stored calibration), uT */
    float dip_deg;          /* angle of the field below the horizontal, last sample */
    float last_field_ut;    /* |Bc| of the last sample, uT */
    uint32_t samples_produced; /* since start */
    uint32_t fit_samples;   /* samples in the runtime fit in use */
    uint32_t fits_accepted; /* since init */
    uint32_t fit_attempts;  /* since init */
    uint16_t buffer_count;
    uint16_t rate_hz;
    uint8_t calibration_state; /* compass_cal_state_t */
    uint8_t fit_status;        /* last attempt, compass_fit_status_t */
    uint8_t saturation_seen;   /* since start */
    uint8_t running;
    uint8_t filter_on;
    uint8_t tilt_mode;
    uint8_t runtime_fit_on;
    uint8_t directions_mask; /* axis directions the buffer covers: bit 2a down, 2a+1 up */
} compass_diagnostics_t;

/* The stored calibration Bc = W^-1 (Br - V) (docs/algorithm.md §4.1). */
typedef struct {
    float offset_ut[3]; /* V */
    float winv[9];      /* W^-1, row-major; identity when none */
    uint8_t on;
} compass_stored_cal_t;

/* The stored inertial calibration (PROTOCOL.md section 9a), in the sensors' counts:
 * accelerometer a = S (a_raw - b), gyroscope w = w_raw - b. */
typedef struct {
    float accel_bias_counts[3]; /* b */
    float accel_scale[9];       /* S, row-major; identity when none */
    float gyro_bias_counts[3];  /* zero when none */
    uint8_t accel_on;
    uint8_t gyro_on;
} compass_inertial_cal_t;

/* The whole compass: one state per module, plus the stream's counters. All members are
 * private: use the functions. */
typedef struct {
    compass_settings_t settings; /* as set; the modules hold their part of it */
    compass_driver_t driver;
    compass_tilt_t tilt;
    compass_fusion_t fusion; /* tilt_mode COMPASS_TILT_FUSED */
    compass_buffer_t buffer;
    compass_runtime_fit_t fit;
    compass_fifo_t fifo;
    compass_stored_cal_t stored;
    compass_inertial_cal_t inertial;
    float last_dip_deg;
    float last_field_ut;
    uint32_t counter; /* samples since start */
    uint32_t fusion_fits_seen; /* fits_accepted the fused heading last looked at */
    float fusion_hard_iron_ut[3]; /* runtime hard iron the fused heading was last handed */
    uint8_t running;
    uint8_t saturation_seen;
    uint8_t fusion_snap; /* 1: the calibration changed; the fused heading takes it over */
} compass_state_t;

/* ---- lifecycle ------------------------------------------------------------------------------ */
/* Defaults: 50 Hz, filter on, accelerometer tilt, default cutoff and recal interval, runtime
 * fit on. */
void compass_settings_default(compass_settings_t *settings);
/* Validate settings and reset the whole state (no calibration, stopped). On error: unchanged. */
compass_status_t compass_init(compass_state_t *s, const compass_settings_t *settings);
/* Start: save every register of the table through bus (NULL: no sensor access), write the
 * compass settings, clear buffer, filter, FIFO and the sample counter. Calibrations (stored and
 * the accepted runtime fit) are kept. */
compass_status_t compass_start(compass_state_t *s, const compass_bus_t *bus);
/* Stop: sensors to standby, restore the saved registers (CTRL_REG1 last). */
compass_status_t compass_stop(compass_state_t *s, const compass_bus_t *bus);
/* Rate 1..200 Hz. Running: stop + start at the new rate (buffer, filter, counter restart). On
 * error nothing changes. */
compass_status_t compass_set_rate(compass_state_t *s, uint16_t rate_hz, const compass_bus_t *bus);
compass_status_t compass_set_filter(compass_state_t *s, uint8_t on);
/* Tilt source (compass_tilt_mode_t: accelerometer, gyro-aided, fused); while running, switches
 * the gyroscope on (or restores it) through bus. */
compass_status_t compass_set_tilt_mode(compass_state_t *s, uint8_t mode, const compass_bus_t *bus);
/* Low-pass cutoff (0 = default); recomputes coefficients and restarts the filter. */
compass_status_t compass_set_cutoff(compass_state_t *s, float cutoff_hz);
compass_status_t compass_set_recal_interval(compass_state_t *s, uint32_t samples);
/* Runtime hard-iron fit on/off. Off: the runtime fit in use is dropped (only the stored
 * calibration applies; the buffer keeps filling); on again: fits resume at the next new cell. */
compass_status_t compass_set_runtime_fit(compass_state_t *s, uint8_t on);
/* Stored calibration Bc = W^-1 (Br - V): offset V in uT, W^-1 row-major 3x3. Setting or
 * clearing it restarts buffer, runtime fit and filter. */
compass_status_t compass_set_stored_calibration(compass_state_t *s, const float offset_ut[3],
                                                const float soft_iron_inverse[9]);
compass_status_t compass_clear_stored_calibration(compass_state_t *s);
/* Stored inertial calibration: accelerometer a = S (a_raw - b), b in m/s^2 and S row-major 3x3
 * (both NULL: none); gyroscope w = w_raw - b, b in rad/s (NULL: none). Applied to every sample
 * before tilt, fusion and the buffer's orientation cell; saturation stays judged on the raw
 * counts. Restarts the tilt filter and the fused orientation (the magnetometer's buffer and
 * runtime fit stay). COMPASS_ERR_CALIBRATION (nothing changes) for a value that is not finite,
 * a bias beyond the sensor's range or an S that is singular or beyond +-10. */
compass_status_t compass_set_inertial_calibration(compass_state_t *s, const float accel_bias_mps2[3],
                                                  const float accel_scale[9],
                                                  const float gyro_bias_radps[3]);

/* ---- per sample ----------------------------------------------------------------------------- */
/* One sample at the configured rate: mag counts (0.1 uT), accel counts (COMPASS_ACCEL_COUNTS_PER_G),
 * gyro counts (COMPASS_GYRO_COUNTS_PER_DPS; NULL or all three COMPASS_GYRO_NOT_MEASURED: none), timestamp = the caller's
 * sample counter (only its low 31 bits are stored). Always fills out unless it returns an
 * error; problems with the sample itself are reported in out->sample_status. */
compass_status_t compass_update(compass_state_t *s, const int16_t mag[3], const int16_t accel[3],
                                const int16_t gyro[3], uint32_t timestamp, compass_output_t *out);
/* n samples (arrays of n*3, gyro may be NULL), timestamps first_timestamp + i, n outputs. */
compass_status_t compass_update_batch(compass_state_t *s, const int16_t *mag, const int16_t *accel,
                                      const int16_t *gyro, uint32_t first_timestamp, size_t n,
                                      compass_output_t *out);
/* While stopped (docs/algorithm.md §4.9): one background sample (mag and accel counts, as for
 * compass_update) into the buffer and the runtime fit, so a change of the board's field is
 * followed while no stream runs; no heading, no FIFO, no tilt. The caller's firmware takes
 * them at a low rate (the protocol's compass_refresh). COMPASS_ERR_RUNNING while running. */
compass_status_t compass_background_update(compass_state_t *s, const int16_t mag[3],
                                           const int16_t accel[3], uint32_t timestamp);
compass_status_t compass_get_diagnostics(const compass_state_t *s, compass_diagnostics_t *d);

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_H */
