/*
 * compass_tilt.c - the up vector, roll and pitch (docs/algorithm.md §5) and the low-pass on
 * them (§6.2). Works on the caller's compass_tilt_t only.
 */
#include "compass_tilt.h"

#ifdef USE_COMPASS

#include <string.h>

#include "compass_math.h"

void compass_tilt_set_settings(compass_tilt_t *t, const compass_tilt_settings_t *settings)
{
    float rate = (float)settings->rate_hz;
    float cutoff = settings->cutoff_hz;
    t->settings = *settings;
    if (cutoff <= 0.0f) {
        cutoff = COMPASS_DEFAULT_CUTOFF_HZ;
        if (cutoff > COMPASS_DEFAULT_CUTOFF_FRACTION * rate) {
            cutoff = COMPASS_DEFAULT_CUTOFF_FRACTION * rate;
        }
    }
    if (cutoff > COMPASS_CUTOFF_MAX_FRACTION * rate) {
        cutoff = COMPASS_CUTOFF_MAX_FRACTION * rate;
    }
    (void)compass_butterworth(rate, cutoff, &t->lowpass);
}

void compass_tilt_init(compass_tilt_t *t, const compass_tilt_settings_t *settings)
{
    memset(t, 0, sizeof(*t));
    compass_tilt_set_settings(t, settings);
}

void compass_tilt_restart(compass_tilt_t *t)
{
    t->primed = 0;
    t->filter_primed = 0;
}

void compass_tilt_restart_filter(compass_tilt_t *t)
{
    t->filter_primed = 0;
}

/* The accelerometer's correction e, low-passed (docs/algorithm.md §6.2): the rotation is in
 * both a_hat and the gyro's prediction and cancels, so filtering e does not lag the tilt; what
 * it removes is the accelerometer's shock and tremor. */
static void filter_correction(compass_tilt_t *t, float e[3])
{
    unsigned i;
    if (!t->filter_primed) {
        for (i = 0; i < 3u; i++) {
            compass_biquad_init(&t->lp_accel[i], 0.0f);
        }
        t->filter_primed = 1;
    }
    for (i = 0; i < 3u; i++) {
        e[i] = compass_biquad_process(&t->lowpass, &t->lp_accel[i], e[i]);
    }
}

/* Gyro-aided up vector (docs/algorithm.md §5.2): propagate with the angular rate w (rad/s),
 * pull towards the accelerometer's up while |a| is near 1 g, renormalise. */
static void propagate_up(compass_tilt_t *t, const float a_hat[3], float a_norm_g,
                         const float w[3])
{
    float dt = 1.0f / (float)t->settings.rate_hz;
    float *u = t->up;
    float p[3], e[3] = {0.0f, 0.0f, 0.0f}, n, k;
    /* a world-fixed vector seen from the body: du/dt = u x w */
    p[0] = u[0] + dt * (u[1] * w[2] - u[2] * w[1]);
    p[1] = u[1] + dt * (u[2] * w[0] - u[0] * w[2]);
    p[2] = u[2] + dt * (u[0] * w[1] - u[1] * w[0]);
    if (fabsf(a_norm_g - 1.0f) < COMPASS_GYRO_TILT_ACCEL_GATE) {
        /* accelerometer correction: where it says up minus where the gyro says */
        e[0] = a_hat[0] - p[0];
        e[1] = a_hat[1] - p[1];
        e[2] = a_hat[2] - p[2];
    }
    if (t->settings.filter_on) {
        filter_correction(t, e);
    }
    k = dt / (COMPASS_GYRO_TILT_TAU_S + dt);
    p[0] += k * e[0];
    p[1] += k * e[1];
    p[2] += k * e[2];
    n = sqrtf(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
    if (n > 0.0f) {
        u[0] = p[0] / n;
        u[1] = p[1] / n;
        u[2] = p[2] / n;
    } else {
        memcpy(u, a_hat, 3u * sizeof(float));
    }
}

/* Roll and pitch of the up vector (the thesis' eqs. 4 and 6, docs/algorithm.md §5.1). */
static void up_to_angles(const float up[3], float *roll_deg, float *pitch_deg)
{
    float roll = atan2f(up[1], up[2]) * COMPASS_DEG_PER_RAD; /* eq. 4 */
    float sr = sinf(roll * COMPASS_RAD_PER_DEG), cr = cosf(roll * COMPASS_RAD_PER_DEG);
    *roll_deg = roll;
    *pitch_deg = atan2f(-up[0], up[1] * sr + up[2] * cr) * COMPASS_DEG_PER_RAD; /* eq. 6 */
}

/* The low-pass on an angle that wraps at +-180 degrees: filters the unwrapped angle and keeps
 * the state near 0; returns the filtered angle in [-180, 180). */
static float filter_wrapped(const compass_biquad_t *c, compass_biquad_state_t *st, float angle_deg)
{
    float u = st->x1 + compass_wrap180(angle_deg - st->x1);
    float y = compass_biquad_process(c, st, u);
    if (u > 180.0f || u < -180.0f) {
        float shift = u > 180.0f ? -360.0f : 360.0f;
        st->x1 += shift;
        st->x2 += shift;
        st->y1 += shift;
        st->y2 += shift;
    }
    return compass_wrap180(y);
}

/* Accelerometer tilt: the low-pass on roll (wrap-safe) and pitch (docs/algorithm.md §6.2). */
static void filter_angles(compass_tilt_t *t, float *roll_deg, float *pitch_deg)
{
    if (!t->filter_primed) {
        compass_biquad_init(&t->lp_roll, *roll_deg);
        compass_biquad_init(&t->lp_pitch, *pitch_deg);
        t->filter_primed = 1;
        return;
    }
    *roll_deg = filter_wrapped(&t->lowpass, &t->lp_roll, *roll_deg);
    /* the filter state keeps its overshoot; the output stays a pitch angle */
    *pitch_deg = compass_clamp(compass_biquad_process(&t->lowpass, &t->lp_pitch, *pitch_deg),
                               -90.0f, 90.0f);
}

void compass_tilt_update(compass_tilt_t *t, const float a_hat[3], float a_norm_g,
                         const float gyro_radps[3])
{
    float roll_deg, pitch_deg;
    if (t->settings.mode == COMPASS_TILT_GYRO && gyro_radps != NULL && t->primed) {
        propagate_up(t, a_hat, a_norm_g, gyro_radps);
    } else {
        memcpy(t->up, a_hat, 3u * sizeof(float));
    }
    t->primed = 1;
    up_to_angles(t->up, &roll_deg, &pitch_deg);
    if (t->settings.filter_on && t->settings.mode == COMPASS_TILT_ACCEL) {
        filter_angles(t, &roll_deg, &pitch_deg);
    } else if (!t->settings.filter_on) {
        t->filter_primed = 0;
    }
    t->roll_deg = roll_deg;
    t->pitch_deg = pitch_deg;
}

#else  /* !USE_COMPASS */
typedef int compass_tilt_is_empty_without_use_compass;
#endif /* USE_COMPASS */
