/*
 * compass.c - the compass as a whole: settings, lifecycle and the per-sample update as a short
 * sequence of steps, each handing its part to one module (docs/algorithm.md §1 has the flow):
 * check the sample, the inertial calibration, tilt (compass_tilt.c), stored calibration (§4.1), buffer and runtime fit
 * (compass_buffer.c, compass_fit.c), heading (compass_heading.c), FIFO (compass_packets.c).
 * The register sequences are compass_driver.c's. C99, float only, no malloc, no globals, no
 * clock, no I/O except through compass_bus_t; all state in the caller's compass_state_t.
 */
#include "compass.h"

#ifdef USE_COMPASS

#include <string.h>

#include "compass_math.h"

/* ---- settings -------------------------------------------------------------------------------- */

void compass_settings_default(compass_settings_t *settings)
{
    if (settings == NULL) {
        return;
    }
    settings->rate_hz = 50u;
    settings->filter_on = 1u;
    settings->tilt_mode = COMPASS_TILT_ACCEL;
    settings->cutoff_hz = 0.0f;
    settings->recal_interval_samples = 0u;
    settings->runtime_fit_on = 1u;
    settings->reserved[0] = settings->reserved[1] = settings->reserved[2] = 0u;
}

static int rate_ok(uint32_t rate_hz)
{
    return rate_hz >= COMPASS_RATE_MIN_HZ && rate_hz <= COMPASS_RATE_MAX_HZ;
}

static int tilt_mode_ok(uint32_t mode)
{
    return mode == COMPASS_TILT_ACCEL || mode == COMPASS_TILT_GYRO || mode == COMPASS_TILT_FUSED;
}

/* The gyroscope runs for gyro-aided tilt and the fused orientation. */
static int uses_gyro(const compass_settings_t *st)
{
    return st->tilt_mode != COMPASS_TILT_ACCEL;
}

static compass_status_t validate_settings(const compass_settings_t *st)
{
    if (!rate_ok(st->rate_hz)) {
        return COMPASS_ERR_RATE;
    }
    if (!tilt_mode_ok(st->tilt_mode)) {
        return COMPASS_ERR_TILT_MODE;
    }
    if (!compass_is_finite(st->cutoff_hz) || st->cutoff_hz < 0.0f) {
        return COMPASS_ERR_CUTOFF;
    }
    return COMPASS_OK;
}

/* The tilt module's part of the settings. */
static compass_tilt_settings_t tilt_settings(const compass_settings_t *st)
{
    compass_tilt_settings_t ts;
    ts.rate_hz = st->rate_hz;
    ts.mode = st->tilt_mode;
    ts.filter_on = st->filter_on;
    ts.cutoff_hz = st->cutoff_hz;
    return ts;
}

static uint32_t recal_interval(const compass_settings_t *st)
{
    return st->recal_interval_samples != 0u ? st->recal_interval_samples
                                            : COMPASS_RECAL_DEFAULT_S * (uint32_t)st->rate_hz;
}

static compass_fusion_settings_t fusion_settings(const compass_settings_t *st)
{
    compass_fusion_settings_t fs;
    fs.rate_hz = st->rate_hz;
    return fs;
}

/* Hand the current settings to the modules (which keep their part). */
static void apply_settings(compass_state_t *s)
{
    compass_tilt_settings_t ts = tilt_settings(&s->settings);
    compass_fusion_settings_t fs = fusion_settings(&s->settings);
    compass_tilt_set_settings(&s->tilt, &ts);
    compass_fusion_set_settings(&s->fusion, &fs);
    compass_runtime_fit_set_interval(&s->fit, recal_interval(&s->settings));
}

/* ---- restarts -------------------------------------------------------------------------------- */

/* A new calibration basis: empty buffer, no runtime fit, tilt and filter afresh. */
static void restart_runtime_fit(compass_state_t *s)
{
    compass_buffer_init(&s->buffer);
    compass_runtime_fit_drop(&s->fit);
    compass_runtime_fit_restart(&s->fit);
    compass_tilt_restart(&s->tilt);
    s->fusion_snap = 1;
    memset(s->fusion_hard_iron_ut, 0, sizeof(s->fusion_hard_iron_ut));
}

/* A new stream (start): buffer, tilt, filter, FIFO and the counters from zero; the accepted
 * runtime fit and the stored calibration stay. */
static void restart_stream(compass_state_t *s)
{
    compass_tilt_settings_t ts = tilt_settings(&s->settings);
    compass_fusion_settings_t fs = fusion_settings(&s->settings);
    compass_tilt_init(&s->tilt, &ts);
    compass_fusion_set_settings(&s->fusion, &fs);
    compass_fusion_restart(&s->fusion);
    s->fusion_snap = 0;
    s->fusion_fits_seen = s->fit.fits_accepted;
    memcpy(s->fusion_hard_iron_ut, s->fit.hard_iron_ut, sizeof(s->fusion_hard_iron_ut));
    compass_runtime_fit_set_interval(&s->fit, recal_interval(&s->settings));
    compass_buffer_init(&s->buffer);
    compass_runtime_fit_restart(&s->fit);
    compass_fifo_init(&s->fifo);
    s->counter = 0;
    s->saturation_seen = 0;
    s->last_dip_deg = 0.0f;
    s->last_field_ut = 0.0f;
}

static void stored_cal_clear(compass_stored_cal_t *c)
{
    memset(c, 0, sizeof(*c));
    c->winv[0] = c->winv[4] = c->winv[8] = 1.0f;
}

static void inertial_cal_clear(compass_inertial_cal_t *c)
{
    memset(c, 0, sizeof(*c));
    c->accel_scale[0] = c->accel_scale[4] = c->accel_scale[8] = 1.0f;
}

/* ---- lifecycle ------------------------------------------------------------------------------- */

compass_status_t compass_init(compass_state_t *s, const compass_settings_t *settings)
{
    compass_status_t st;
    compass_settings_t defaults;
    compass_tilt_settings_t ts;
    compass_fusion_settings_t fs;
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (settings == NULL) {
        compass_settings_default(&defaults);
        settings = &defaults;
    }
    st = validate_settings(settings);
    if (st != COMPASS_OK) {
        return st;
    }
    memset(s, 0, sizeof(*s));
    s->settings = *settings;
    s->settings.filter_on = settings->filter_on ? 1u : 0u;
    s->settings.runtime_fit_on = settings->runtime_fit_on ? 1u : 0u;
    ts = tilt_settings(&s->settings);
    fs = fusion_settings(&s->settings);
    compass_driver_init(&s->driver);
    compass_tilt_init(&s->tilt, &ts);
    compass_fusion_init(&s->fusion, &fs);
    compass_buffer_init(&s->buffer);
    compass_runtime_fit_init(&s->fit, recal_interval(&s->settings));
    compass_fifo_init(&s->fifo);
    stored_cal_clear(&s->stored);
    inertial_cal_clear(&s->inertial);
    return COMPASS_OK;
}

compass_status_t compass_start(compass_state_t *s, const compass_bus_t *bus)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (s->running) {
        return COMPASS_ERR_RUNNING;
    }
    restart_stream(s);
    compass_driver_start(&s->driver, bus, s->settings.rate_hz, uses_gyro(&s->settings));
    s->running = 1;
    return COMPASS_OK;
}

compass_status_t compass_stop(compass_state_t *s, const compass_bus_t *bus)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!s->running) {
        return COMPASS_ERR_NOT_RUNNING;
    }
    compass_driver_stop(&s->driver, bus);
    s->running = 0;
    return COMPASS_OK;
}

/* ---- setters --------------------------------------------------------------------------------- */

compass_status_t compass_set_rate(compass_state_t *s, uint16_t rate_hz, const compass_bus_t *bus)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!rate_ok(rate_hz)) {
        return COMPASS_ERR_RATE;
    }
    if (s->running) {
        (void)compass_stop(s, bus);
        s->settings.rate_hz = rate_hz;
        return compass_start(s, bus);
    }
    s->settings.rate_hz = rate_hz;
    apply_settings(s);
    compass_tilt_restart(&s->tilt);
    return COMPASS_OK;
}

compass_status_t compass_set_filter(compass_state_t *s, uint8_t on)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    on = on ? 1u : 0u;
    if (on && !s->settings.filter_on) {
        compass_tilt_restart_filter(&s->tilt); /* start from the current angles, no transient */
    }
    s->settings.filter_on = on;
    apply_settings(s);
    return COMPASS_OK;
}

compass_status_t compass_set_tilt_mode(compass_state_t *s, uint8_t mode, const compass_bus_t *bus)
{
    int gyro_was_on;
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!tilt_mode_ok(mode)) {
        return COMPASS_ERR_TILT_MODE;
    }
    if (mode == s->settings.tilt_mode) {
        return COMPASS_OK;
    }
    gyro_was_on = uses_gyro(&s->settings);
    s->settings.tilt_mode = mode;
    if (s->running && gyro_was_on != uses_gyro(&s->settings)) {
        compass_driver_set_gyro(&s->driver, bus, s->settings.rate_hz, uses_gyro(&s->settings));
    }
    apply_settings(s);
    compass_tilt_restart(&s->tilt); /* the filter now runs on other quantities */
    compass_fusion_restart(&s->fusion);
    return COMPASS_OK;
}

compass_status_t compass_set_cutoff(compass_state_t *s, float cutoff_hz)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!compass_is_finite(cutoff_hz) || cutoff_hz < 0.0f) {
        return COMPASS_ERR_CUTOFF;
    }
    s->settings.cutoff_hz = cutoff_hz;
    apply_settings(s);
    compass_tilt_restart_filter(&s->tilt);
    return COMPASS_OK;
}

compass_status_t compass_set_recal_interval(compass_state_t *s, uint32_t samples)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (samples == 0u) {
        return COMPASS_ERR_INTERVAL;
    }
    s->settings.recal_interval_samples = samples;
    apply_settings(s);
    return COMPASS_OK;
}

compass_status_t compass_set_runtime_fit(compass_state_t *s, uint8_t on)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    s->settings.runtime_fit_on = on ? 1u : 0u;
    if (!on) {
        compass_runtime_fit_drop(&s->fit);
        s->fusion_snap = 1;
        memset(s->fusion_hard_iron_ut, 0, sizeof(s->fusion_hard_iron_ut));
    }
    return COMPASS_OK;
}

/* ---- stored calibration (docs/algorithm.md §4.1) --------------------------------------------- */

/* 1 when V is finite and within +-3000 uT and W^-1 finite, within +-100, not singular. */
static int stored_cal_valid(const float offset_ut[3], const float m[9])
{
    size_t i;
    float det;
    for (i = 0; i < 3u; i++) {
        if (!compass_is_finite(offset_ut[i]) || fabsf(offset_ut[i]) > 3000.0f) {
            return 0;
        }
    }
    for (i = 0; i < 9u; i++) {
        if (!compass_is_finite(m[i]) || fabsf(m[i]) > 100.0f) {
            return 0;
        }
    }
    det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
          m[2] * (m[3] * m[7] - m[4] * m[6]);
    return fabsf(det) >= 1.0e-3f;
}

compass_status_t compass_set_stored_calibration(compass_state_t *s, const float offset_ut[3],
                                                const float soft_iron_inverse[9])
{
    if (s == NULL || offset_ut == NULL || soft_iron_inverse == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!stored_cal_valid(offset_ut, soft_iron_inverse)) {
        return COMPASS_ERR_CALIBRATION;
    }
    memcpy(s->stored.offset_ut, offset_ut, sizeof(s->stored.offset_ut));
    memcpy(s->stored.winv, soft_iron_inverse, sizeof(s->stored.winv));
    s->stored.on = 1;
    restart_runtime_fit(s);
    return COMPASS_OK;
}

compass_status_t compass_clear_stored_calibration(compass_state_t *s)
{
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    stored_cal_clear(&s->stored);
    restart_runtime_fit(s);
    return COMPASS_OK;
}

/* ---- stored inertial calibration (PROTOCOL.md section 9a) ------------------------------------ */

/* Loose sanity bounds: the protocol's plausibility rules are far tighter; these only keep the
 * arithmetic finite and the corrected counts in range. */
#define COMPASS_INERTIAL_ACCEL_BIAS_MAX_MPS2 78.0f /* 8 g, the accelerometer's range */
#define COMPASS_INERTIAL_GYRO_BIAS_MAX_RADPS 35.0f /* 2000 deg/s, the gyroscope's range */
#define COMPASS_INERTIAL_SCALE_MAX 10.0f

static int vec3_within(const float v[3], float limit)
{
    return compass_is_finite(v[0]) && compass_is_finite(v[1]) && compass_is_finite(v[2]) &&
           fabsf(v[0]) <= limit && fabsf(v[1]) <= limit && fabsf(v[2]) <= limit;
}

static int accel_scale_valid(const float m[9])
{
    size_t i;
    float det;
    for (i = 0; i < 9u; i++) {
        if (!compass_is_finite(m[i]) || fabsf(m[i]) > COMPASS_INERTIAL_SCALE_MAX) {
            return 0;
        }
    }
    det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
          m[2] * (m[3] * m[7] - m[4] * m[6]);
    return fabsf(det) >= 1.0e-3f;
}

compass_status_t compass_set_inertial_calibration(compass_state_t *s, const float accel_bias_mps2[3],
                                                  const float accel_scale[9],
                                                  const float gyro_bias_radps[3])
{
    const float k_accel = COMPASS_ACCEL_COUNTS_PER_G / COMPASS_STANDARD_GRAVITY_MPS2;
    const float k_gyro = COMPASS_GYRO_COUNTS_PER_DPS / COMPASS_RAD_PER_DEG;
    compass_inertial_cal_t c;
    unsigned i;
    if (s == NULL) {
        return COMPASS_ERR_NULL;
    }
    if ((accel_bias_mps2 == NULL) != (accel_scale == NULL)) {
        return COMPASS_ERR_NULL; /* the accelerometer part needs both or neither */
    }
    if ((accel_bias_mps2 != NULL && (!vec3_within(accel_bias_mps2,
                                                  COMPASS_INERTIAL_ACCEL_BIAS_MAX_MPS2) ||
                                     !accel_scale_valid(accel_scale))) ||
        (gyro_bias_radps != NULL &&
         !vec3_within(gyro_bias_radps, COMPASS_INERTIAL_GYRO_BIAS_MAX_RADPS))) {
        return COMPASS_ERR_CALIBRATION;
    }
    inertial_cal_clear(&c);
    if (accel_bias_mps2 != NULL) {
        for (i = 0; i < 3u; i++) {
            c.accel_bias_counts[i] = accel_bias_mps2[i] * k_accel;
        }
        memcpy(c.accel_scale, accel_scale, sizeof(c.accel_scale));
        c.accel_on = 1;
    }
    if (gyro_bias_radps != NULL) {
        for (i = 0; i < 3u; i++) {
            c.gyro_bias_counts[i] = gyro_bias_radps[i] * k_gyro;
        }
        c.gyro_on = 1;
    }
    s->inertial = c;
    compass_tilt_restart(&s->tilt); /* its filter holds angles of the old correction */
    compass_fusion_restart(&s->fusion);
    return COMPASS_OK;
}

/* Bc = W^-1 (Br - V) in counts, as float and rounded to int16 for the buffer. Returns 0 (and
 * 0 in bc_i16) where a component is out of int16 range. */
static int stored_cal_apply(const compass_stored_cal_t *c, const int16_t mag[3], float bc[3],
                            int16_t bc_i16[3])
{
    const float k = 1.0f / COMPASS_MAG_UT_PER_COUNT;
    float d0, d1, d2;
    int ok = 1;
    unsigned r;
    if (!c->on) {
        for (r = 0; r < 3u; r++) {
            bc[r] = (float)mag[r];
            bc_i16[r] = mag[r];
        }
        return 1;
    }
    d0 = (float)mag[0] - c->offset_ut[0] * k;
    d1 = (float)mag[1] - c->offset_ut[1] * k;
    d2 = (float)mag[2] - c->offset_ut[2] * k;
    for (r = 0; r < 3u; r++) {
        const float *w = &c->winv[3u * r];
        float v = w[0] * d0 + w[1] * d1 + w[2] * d2;
        bc[r] = v;
        if (!(v > -32767.0f && v < 32767.0f)) {
            ok = 0;
            bc_i16[r] = 0;
        } else {
            bc_i16[r] = (int16_t)(v >= 0.0f ? v + 0.5f : v - 0.5f);
        }
    }
    return ok;
}

/* ---- per sample ------------------------------------------------------------------------------ */

/* What the steps of one update hand on. */
typedef struct {
    float a[3];       /* the accelerometer after the inertial calibration, counts */
    int16_t a_i16[3]; /* the same, rounded (the buffer's orientation cell) */
    float a_norm;     /* |a|, counts */
    float bc[3];      /* the field after the stored calibration, counts */
    float f_ut[3];    /* the field after all calibration, uT */
    int16_t bc_i16[3];
    uint8_t sat_mag, sat_accel, sat_gyro, have_gravity, bc_ok, calibrated;
    compass_fusion_output_t fused; /* tilt_mode COMPASS_TILT_FUSED */
} sample_t;

static int any_at_limit(const int16_t v[3], int16_t high, int16_t low)
{
    return v[0] >= high || v[0] <= low || v[1] >= high || v[1] <= low || v[2] >= high ||
           v[2] <= low;
}

static int gyro_measured(const int16_t gyro[3])
{
    return gyro != NULL &&
           !(gyro[0] == COMPASS_GYRO_NOT_MEASURED && gyro[1] == COMPASS_GYRO_NOT_MEASURED &&
             gyro[2] == COMPASS_GYRO_NOT_MEASURED);
}

/* Step 1: saturation and gravity of the raw sample (the gyroscope's where it is used). */
static void step_check(compass_state_t *s, const int16_t mag[3], const int16_t accel[3],
                       const int16_t gyro[3], sample_t *m, compass_output_t *out)
{
    m->sat_mag = (uint8_t)any_at_limit(mag, COMPASS_MAG_SATURATED_COUNTS,
                                       -COMPASS_MAG_SATURATED_COUNTS);
    m->sat_accel = (uint8_t)any_at_limit(accel, COMPASS_ACCEL_SATURATED_HIGH_COUNTS,
                                         COMPASS_ACCEL_SATURATED_LOW_COUNTS);
    m->sat_gyro = (uint8_t)(uses_gyro(&s->settings) && gyro_measured(gyro) &&
                            any_at_limit(gyro, COMPASS_GYRO_SATURATED_COUNTS,
                                         -COMPASS_GYRO_SATURATED_COUNTS));
    if (m->sat_mag || m->sat_accel || m->sat_gyro) {
        s->saturation_seen = 1;
        out->saturated = 1;
    }
    m->a_norm = compass_norm3_counts(accel);
}

static int16_t round_to_i16(float v)
{
    if (!(v > -32767.0f)) {
        return -32767;
    }
    if (!(v < 32767.0f)) {
        return 32767;
    }
    return (int16_t)(v >= 0.0f ? v + 0.5f : v - 0.5f);
}

/* Step 1b: the stored inertial calibration on the accelerometer, a = S (a_raw - b) (the
 * gyroscope's bias comes off where its rate is used, gyro_radps). */
static void step_inertial(const compass_state_t *s, const int16_t accel[3], sample_t *m)
{
    const compass_inertial_cal_t *c = &s->inertial;
    unsigned r;
    if (!c->accel_on) {
        for (r = 0; r < 3u; r++) {
            m->a[r] = (float)accel[r];
            m->a_i16[r] = accel[r];
        }
    } else {
        float d0 = (float)accel[0] - c->accel_bias_counts[0];
        float d1 = (float)accel[1] - c->accel_bias_counts[1];
        float d2 = (float)accel[2] - c->accel_bias_counts[2];
        for (r = 0; r < 3u; r++) {
            const float *k = &c->accel_scale[3u * r];
            m->a[r] = k[0] * d0 + k[1] * d1 + k[2] * d2;
            m->a_i16[r] = round_to_i16(m->a[r]);
        }
        m->a_norm = sqrtf(m->a[0] * m->a[0] + m->a[1] * m->a[1] + m->a[2] * m->a[2]);
    }
    m->have_gravity = (uint8_t)(m->a_norm >= COMPASS_MIN_ACCEL_COUNTS);
}

/* The gyro sample in rad/s in w (returned), or NULL when it is not used: accelerometer tilt,
 * no sample, not measured, or an axis saturated. */
static const float *gyro_radps(const compass_state_t *s, const int16_t gyro[3], const sample_t *m,
                               float w[3])
{
    const float k_rad = COMPASS_RAD_PER_DEG / COMPASS_GYRO_COUNTS_PER_DPS;
    const float *b = s->inertial.gyro_bias_counts; /* zero when none */
    if (!uses_gyro(&s->settings) || !gyro_measured(gyro) || m->sat_gyro) {
        return NULL;
    }
    w[0] = ((float)gyro[0] - b[0]) * k_rad;
    w[1] = ((float)gyro[1] - b[1]) * k_rad;
    w[2] = ((float)gyro[2] - b[2]) * k_rad;
    return w;
}

/* The gyro sample in rad/s for the fused orientation, saturated or not (a clipped axis still
 * turns the estimate the right way, by at least its range), or NULL when not measured. */
static const float *fused_gyro_radps(const compass_state_t *s, const int16_t gyro[3], float w[3])
{
    const float k_rad = COMPASS_RAD_PER_DEG / COMPASS_GYRO_COUNTS_PER_DPS;
    const float *b = s->inertial.gyro_bias_counts; /* zero when none */
    if (!uses_gyro(&s->settings) || !gyro_measured(gyro)) {
        return NULL;
    }
    w[0] = ((float)gyro[0] - b[0]) * k_rad;
    w[1] = ((float)gyro[1] - b[1]) * k_rad;
    w[2] = ((float)gyro[2] - b[2]) * k_rad;
    return w;
}

/* Step 2: tilt from a usable accelerometer sample; otherwise the last angles hold. (The fused
 * orientation has its own, step_fuse.) */
static void step_tilt(compass_state_t *s, const int16_t gyro[3], const sample_t *m,
                      compass_output_t *out)
{
    if (s->settings.tilt_mode == COMPASS_TILT_FUSED) {
        return;
    }
    if (!m->sat_accel && m->have_gravity) {
        float a_hat[3], w[3];
        a_hat[0] = m->a[0] / m->a_norm;
        a_hat[1] = m->a[1] / m->a_norm;
        a_hat[2] = m->a[2] / m->a_norm;
        compass_tilt_update(&s->tilt, a_hat, m->a_norm / COMPASS_ACCEL_COUNTS_PER_G,
                            gyro_radps(s, gyro, m, w));
    }
    compass_tilt_get(&s->tilt, &out->roll_deg, &out->pitch_deg);
}

/* Step 3: stored calibration, the buffer (unsaturated samples only) and the runtime fit. */
static void step_calibrate(compass_state_t *s, const int16_t mag[3], uint32_t timestamp,
                           sample_t *m)
{
    uint8_t ijk[3];
    int new_cell = 0, cell = -1;
    m->bc_ok = (uint8_t)stored_cal_apply(&s->stored, mag, m->bc, m->bc_i16);
    if (!m->sat_mag && !m->sat_accel && m->bc_ok &&
        compass_cell_index(m->a_i16, ijk) == COMPASS_OK) {
        new_cell = compass_buffer_insert(&s->buffer, ijk, m->bc_i16, timestamp);
        cell = (ijk[0] * COMPASS_CELLS_PER_AXIS + ijk[1]) * COMPASS_CELLS_PER_AXIS + ijk[2];
    }
    compass_runtime_fit_update(&s->fit, &s->buffer, cell, new_cell, m->bc, timestamp,
                               s->settings.runtime_fit_on);
}

static uint8_t sample_status(const compass_state_t *s, const sample_t *m, float horizontal_ut)
{
    if (m->sat_mag || m->sat_accel) {
        return COMPASS_SAMPLE_SATURATED;
    }
    if (!m->have_gravity || !compass_tilt_ready(&s->tilt)) {
        return COMPASS_SAMPLE_NO_GRAVITY;
    }
    if (!(horizontal_ut > 1.0e-3f) || !m->bc_ok) {
        return COMPASS_SAMPLE_NO_FIELD;
    }
    return COMPASS_SAMPLE_OK;
}

/* On top of a stored calibration the runtime fit's hard iron is a residual, most often only
 * the fit's own noise (about 0.1 uT from 140 one-sample cells: 0.4 deg of heading where 14 uT
 * is horizontal). It is shrunk towards the stored calibration by how far it stands out of that
 * noise (positive-part James-Stein): |V|^2 against COMPASS_RESIDUAL_SHRINK x the variance of
 * a fitted centre, 3 s^2 / n (s the fit's RMS radial residual, n its cells). A change of a few
 * uT stands out by far and is followed in full. Fused mode only (the thesis's accelerometer
 * tilt and the gyro-aided tilt use the fit as it is, bit for bit as before; their heading
 * noise, 1.4 deg per sample, hides it). */
#define COMPASS_RESIDUAL_SHRINK 9.0f
static void shrink_residual(const compass_runtime_fit_t *fit, float v_ut[3])
{
    float s_ut = 0.01f * fit->fit_error_pct * fit->field_ut;
    float var = 3.0f * s_ut * s_ut / (float)(fit->fit_samples > 0u ? fit->fit_samples : 1u);
    float v2 = v_ut[0] * v_ut[0] + v_ut[1] * v_ut[1] + v_ut[2] * v_ut[2];
    float w = v2 > 0.0f ? 1.0f - COMPASS_RESIDUAL_SHRINK * var / v2 : 0.0f;
    w = w > 0.0f ? w : 0.0f;
    v_ut[0] *= w;
    v_ut[1] *= w;
    v_ut[2] *= w;
}

/* Step 4: the runtime hard iron off: the field after all calibration (docs/algorithm.md §4.1). */
static void step_field(compass_state_t *s, sample_t *m)
{
    const float k = 1.0f / COMPASS_MAG_UT_PER_COUNT;
    float hard_iron_ut[3];
    unsigned i;
    int runtime = compass_runtime_fit_get(&s->fit, hard_iron_ut);
    if (runtime && s->stored.on && s->settings.tilt_mode == COMPASS_TILT_FUSED) {
        shrink_residual(&s->fit, hard_iron_ut); /* the thesis's and the gyro mode stay exact */
    }
    m->calibrated = (uint8_t)(s->stored.on || runtime);
    for (i = 0; i < 3u; i++) {
        if (runtime) {
            m->bc[i] -= hard_iron_ut[i] * k;
        }
        m->f_ut[i] = m->bc[i] * COMPASS_MAG_UT_PER_COUNT;
    }
}

/* A refit moving the hard iron by less than this is left to the fused filter's feedback (a
 * handover restarts the filter's field reference); a change (§4.8) or the first fit is handed. */
#define COMPASS_FUSION_HANDOVER_MIN_UT 1.5f

/* Step 5 (fused orientation only): the orientation filter on this sample (compass_fusion.h);
 * a new calibration hands its heading over at the first usable field. */
static void step_fuse(compass_state_t *s, const int16_t gyro[3], sample_t *m)
{
    compass_fusion_input_t in;
    float a_hat[3], w[3];
    if (s->settings.tilt_mode != COMPASS_TILT_FUSED) {
        return;
    }
    if (s->fit.fits_accepted != s->fusion_fits_seen) {
        const float *v = s->fit.hard_iron_ut, *h = s->fusion_hard_iron_ut;
        float dx = v[0] - h[0], dy = v[1] - h[1], dz = v[2] - h[2];
        s->fusion_fits_seen = s->fit.fits_accepted;
        if (dx * dx + dy * dy + dz * dz >
            COMPASS_FUSION_HANDOVER_MIN_UT * COMPASS_FUSION_HANDOVER_MIN_UT) {
            memcpy(s->fusion_hard_iron_ut, v, sizeof(s->fusion_hard_iron_ut));
            s->fusion_snap = 1;
        }
    }
    in.gyro_radps = fused_gyro_radps(s, gyro, w);
    in.gyro_saturated = m->sat_gyro;
    in.a_hat = NULL;
    in.a_norm_g = m->a_norm / COMPASS_ACCEL_COUNTS_PER_G;
    if (!m->sat_accel && m->have_gravity) {
        a_hat[0] = m->a[0] / m->a_norm;
        a_hat[1] = m->a[1] / m->a_norm;
        a_hat[2] = m->a[2] / m->a_norm;
        in.a_hat = a_hat;
    }
    in.field_ut = (!m->sat_mag && m->bc_ok) ? m->f_ut : NULL;
    in.expected_field_ut = s->fit.have_fit ? s->fit.field_ut : 0.0f;
    /* a snap waits for slow motion: it compares this sample's field with the orientation before
     * this sample's rotation (13 deg apart at 640 deg/s and 50 Hz) */
    in.snap_heading = (uint8_t)(s->fusion_snap && m->calibrated && in.field_ut != NULL &&
                                (in.gyro_radps == NULL ||
                                 w[0] * w[0] + w[1] * w[1] + w[2] * w[2] <=
                                     COMPASS_FUSION_SNAP_MAX_RADPS * COMPASS_FUSION_SNAP_MAX_RADPS));
    if (in.snap_heading) {
        s->fusion_snap = 0;
    }
    compass_fusion_update(&s->fusion, &in, &m->fused);
}

static uint8_t fused_status(const sample_t *m)
{
    if (m->fused.valid) {
        return COMPASS_SAMPLE_OK;
    }
    if (m->sat_mag || m->sat_accel || m->sat_gyro || m->fused.recovering) {
        return COMPASS_SAMPLE_SATURATED;
    }
    return m->have_gravity ? COMPASS_SAMPLE_NO_FIELD : COMPASS_SAMPLE_NO_GRAVITY;
}

/* The fused orientation's heading; it coasts on the gyroscope through a saturated
 * accelerometer or magnetometer sample. */
static void fused_heading(const sample_t *m, compass_output_t *out, compass_heading_t *h)
{
    out->roll_deg = m->fused.roll_deg;
    out->pitch_deg = m->fused.pitch_deg;
    h->heading_deg = m->fused.heading_deg;
    h->dip_deg = m->fused.dip_deg;
    h->horizontal_ut = m->fused.horizontal_ut;
    out->sample_status = fused_status(m);
}

/* Step 6: tilt compensation and heading (docs/algorithm.md §7), or the fused orientation's. */
static void step_heading(compass_state_t *s, sample_t *m, compass_output_t *out)
{
    const float *f = m->f_ut;
    compass_heading_t h;
    out->calibrated = m->calibrated;
    if (s->settings.tilt_mode == COMPASS_TILT_FUSED) {
        fused_heading(m, out, &h);
    } else {
        compass_heading(f, out->roll_deg, out->pitch_deg, &h);
        out->sample_status = sample_status(s, m, h.horizontal_ut);
    }
    out->field_ut = sqrtf(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    out->fit_error_pct = s->fit.fit_error_pct;
    if (out->sample_status != COMPASS_SAMPLE_OK) {
        return;
    }
    if (h.horizontal_ut > 0.0f) {
        s->last_field_ut = out->field_ut;
        s->last_dip_deg = h.dip_deg;
    }
    if (!out->calibrated) {
        out->sample_status = COMPASS_SAMPLE_NOT_CALIBRATED;
        return;
    }
    out->heading_valid = 1;
    out->heading_deg = h.heading_deg;
    out->heading_decideg = compass_heading_decideg(h.heading_deg);
}

/* Step 7: the FIFO; a packet every 8th sample (docs/algorithm.md §8). */
static void step_output(compass_state_t *s, compass_output_t *out)
{
    out->fit_status = s->fit.last_status;
    out->packet_ready = (uint8_t)compass_fifo_update(&s->fifo, out->heading_decideg, s->counter,
                                                     out->packet);
    s->counter++;
}

compass_status_t compass_update(compass_state_t *s, const int16_t mag[3], const int16_t accel[3],
                                const int16_t gyro[3], uint32_t timestamp, compass_output_t *out)
{
    sample_t m;
    if (s == NULL || mag == NULL || accel == NULL || out == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (!s->running) {
        return COMPASS_ERR_NOT_RUNNING;
    }
    memset(out, 0, sizeof(*out));
    out->counter = s->counter;
    out->heading_decideg = COMPASS_HEADING_INVALID;
    step_check(s, mag, accel, gyro, &m, out);
    step_inertial(s, accel, &m);
    step_tilt(s, gyro, &m, out);
    step_calibrate(s, mag, timestamp, &m);
    step_field(s, &m);
    step_fuse(s, gyro, &m);
    step_heading(s, &m, out);
    step_output(s, out);
    return COMPASS_OK;
}

compass_status_t compass_update_batch(compass_state_t *s, const int16_t *mag, const int16_t *accel,
                                      const int16_t *gyro, uint32_t first_timestamp, size_t n,
                                      compass_output_t *out)
{
    size_t i;
    if (s == NULL || mag == NULL || accel == NULL || (out == NULL && n > 0u)) {
        return COMPASS_ERR_NULL;
    }
    for (i = 0; i < n; i++) {
        compass_status_t st = compass_update(s, &mag[3u * i], &accel[3u * i],
                                             gyro != NULL ? &gyro[3u * i] : NULL,
                                             first_timestamp + (uint32_t)i, &out[i]);
        if (st != COMPASS_OK) {
            return st;
        }
    }
    return COMPASS_OK;
}

compass_status_t compass_background_update(compass_state_t *s, const int16_t mag[3],
                                           const int16_t accel[3], uint32_t timestamp)
{
    sample_t m;
    compass_output_t unused; /* step_check notes saturation there; nothing is output */
    if (s == NULL || mag == NULL || accel == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (s->running) {
        return COMPASS_ERR_RUNNING; /* the stream's own samples feed the buffer */
    }
    memset(&unused, 0, sizeof(unused));
    step_check(s, mag, accel, NULL, &m, &unused); /* the gyroscope is in standby */
    step_inertial(s, accel, &m);
    step_calibrate(s, mag, timestamp, &m);
    return COMPASS_OK;
}

/* ---- diagnostics ----------------------------------------------------------------------------- */

static uint8_t cal_state(const compass_state_t *s)
{
    if (s->stored.on) {
        return s->fit.have_fit ? COMPASS_CAL_STORED_AND_RUNTIME : COMPASS_CAL_STORED;
    }
    return s->fit.have_fit ? COMPASS_CAL_RUNTIME : COMPASS_CAL_NONE;
}

compass_status_t compass_get_diagnostics(const compass_state_t *s, compass_diagnostics_t *d)
{
    if (s == NULL || d == NULL) {
        return COMPASS_ERR_NULL;
    }
    memset(d, 0, sizeof(*d));
    d->fit_error_pct = s->fit.fit_error_pct;
    d->field_ut = s->fit.field_ut;
    memcpy(d->hard_iron_ut, s->fit.hard_iron_ut, sizeof(d->hard_iron_ut));
    d->dip_deg = s->last_dip_deg;
    d->last_field_ut = s->last_field_ut;
    d->samples_produced = s->counter;
    d->fit_samples = s->fit.fit_samples;
    d->fits_accepted = s->fit.fits_accepted;
    d->fit_attempts = s->fit.fit_attempts;
    d->buffer_count = compass_buffer_count(&s->buffer);
    d->rate_hz = s->settings.rate_hz;
    d->calibration_state = cal_state(s);
    d->fit_status = s->fit.last_status;
    d->saturation_seen = s->saturation_seen;
    d->running = s->running;
    d->filter_on = s->settings.filter_on;
    d->tilt_mode = s->settings.tilt_mode;
    d->runtime_fit_on = s->settings.runtime_fit_on;
    d->directions_mask = compass_buffer_directions(&s->buffer);
    return COMPASS_OK;
}

#else  /* !USE_COMPASS: the firmware is built without the compass; nothing here */
typedef int compass_c_is_empty_without_use_compass;
#endif /* USE_COMPASS */
