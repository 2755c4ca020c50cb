/*
 * compass_fusion.c - the fused orientation filter (docs/algorithm.md §5.4, compass_fusion.h).
 * Works on the caller's compass_fusion_t only; single precision, no trigonometry in the
 * propagation; the outputs' four arctangents per sample are a polynomial (atan2_deg).
 */
#include "compass_fusion.h"

#ifdef USE_COMPASS

#include <string.h>

#include "compass_math.h"


static float rate_of(const compass_fusion_t *f)
{
    return (float)f->settings.rate_hz;
}

static int32_t timeout_samples(const compass_fusion_t *f)
{
    return (int32_t)(COMPASS_FUSION_TIMEOUT_S * rate_of(f));
}

static void start_ramp(compass_fusion_t *f, float period_s)
{
    f->ramped_gain = COMPASS_FUSION_STARTUP_GAIN;
    f->ramp_step = (COMPASS_FUSION_STARTUP_GAIN - COMPASS_FUSION_GAIN) / (period_s * rate_of(f));
    f->ramping = 1;
    f->accel_trigger = f->mag_trigger = 0;
    f->accel_trusted = f->mag_trusted = 0;
    f->agree_samples = 0;
    f->heading_agreed = 0;
}

void compass_fusion_set_settings(compass_fusion_t *f, const compass_fusion_settings_t *settings)
{
    f->settings = *settings;
    if (f->ramping) {
        start_ramp(f, COMPASS_FUSION_STARTUP_S);
    }
}

void compass_fusion_init(compass_fusion_t *f, const compass_fusion_settings_t *settings)
{
    memset(f, 0, sizeof(*f));
    f->settings = *settings;
    f->q[0] = 1.0f;
    compass_fusion_restart(f);
}

/* Stillness ended (or not known): the bias blocks collected so far are dropped. */
static void still_broken(compass_fusion_t *f)
{
    f->still_samples = 0;
    f->bias_block_samples = 0;
    f->bias_pending = 0;
    f->bias_block_radps[0] = f->bias_block_radps[1] = f->bias_block_radps[2] = 0.0f;
}

static void end_recovery(compass_fusion_t *f)
{
    f->recovering = 0;
    f->coast_lost = 0;
    f->clipped_samples = 0;
}

/* A check during a recovery showed the coasted estimate wrong (or unbounded). */
static void coast_check(compass_fusion_t *f, int wrong)
{
    if (f->recovering && wrong) {
        f->coast_lost = 1;
    }
}

void compass_fusion_restart(compass_fusion_t *f)
{
    f->initialised = 0;
    end_recovery(f);
    still_broken(f);
    start_ramp(f, COMPASS_FUSION_STARTUP_S);
}

/* ---- small vector and rotation helpers ------------------------------------------------------- */

/* atan2(y, x) in degrees, within 0.0006 deg (Abramowitz & Stegun 4.4.47 on the octant, |error|
 * <= 1e-5 rad): a quarter of libm's atan2f cost, and the outputs are 0.01-0.1 deg. 0 at (0, 0). */
static float atan2_deg(float y, float x)
{
    float ax = fabsf(x), ay = fabsf(y), lo = ax < ay ? ax : ay, hi = ax < ay ? ay : ax;
    float r, r2, a;
    if (!(hi > 0.0f)) {
        return 0.0f;
    }
    r = lo / hi;
    r2 = r * r;
    a = r * (0.9998660f + r2 * (-0.3302995f + r2 * (0.1801410f + r2 * (-0.0851330f +
                                                                        r2 * 0.0208351f))));
    if (ay > ax) {
        a = 1.57079633f - a;
    }
    if (x < 0.0f) {
        a = 3.14159265f - a;
    }
    a *= COMPASS_DEG_PER_RAD;
    return y < 0.0f ? -a : a;
}

static void cross(const float a[3], const float b[3], float c[3])
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static float dot(const float a[3], const float b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* v / |v| in place; 0 (v unchanged) when |v| is (near) zero. */
static int normalise(float v[3])
{
    float n2 = dot(v, v);
    float k;
    if (!(n2 > 1.0e-12f)) {
        return 0;
    }
    k = 1.0f / sqrtf(n2);
    v[0] *= k;
    v[1] *= k;
    v[2] *= k;
    return 1;
}

/* Rows 0-2 of R(q) (device -> world NWU) as needed: north, west and up seen from the device are
 * the rows; rows[3*r + c] = R[r][c]. */
static void rotation(const float q[4], float r[9])
{
    float w = q[0], x = q[1], y = q[2], z = q[3];
    r[0] = 1.0f - 2.0f * (y * y + z * z);
    r[1] = 2.0f * (x * y - w * z);
    r[2] = 2.0f * (x * z + w * y);
    r[3] = 2.0f * (x * y + w * z);
    r[4] = 1.0f - 2.0f * (x * x + z * z);
    r[5] = 2.0f * (y * z - w * x);
    r[6] = 2.0f * (x * z - w * y);
    r[7] = 2.0f * (y * z + w * x);
    r[8] = 1.0f - 2.0f * (x * x + y * y);
}

/* The quaternion of a rotation matrix (Shepperd's method: the largest pivot, no trig). */
static void quaternion_of(const float r[9], float q[4])
{
    float tr = r[0] + r[4] + r[8], s;
    if (tr > 0.0f) {
        s = 2.0f * sqrtf(tr + 1.0f);
        q[0] = 0.25f * s;
        q[1] = (r[7] - r[5]) / s;
        q[2] = (r[2] - r[6]) / s;
        q[3] = (r[3] - r[1]) / s;
    } else if (r[0] > r[4] && r[0] > r[8]) {
        s = 2.0f * sqrtf(1.0f + r[0] - r[4] - r[8]);
        q[0] = (r[7] - r[5]) / s;
        q[1] = 0.25f * s;
        q[2] = (r[1] + r[3]) / s;
        q[3] = (r[2] + r[6]) / s;
    } else if (r[4] > r[8]) {
        s = 2.0f * sqrtf(1.0f + r[4] - r[0] - r[8]);
        q[0] = (r[2] - r[6]) / s;
        q[1] = (r[1] + r[3]) / s;
        q[2] = 0.25f * s;
        q[3] = (r[5] + r[7]) / s;
    } else {
        s = 2.0f * sqrtf(1.0f + r[8] - r[0] - r[4]);
        q[0] = (r[3] - r[1]) / s;
        q[1] = (r[2] + r[6]) / s;
        q[2] = (r[5] + r[7]) / s;
        q[3] = 0.25f * s;
    }
}

static int quaternion_normalise(float q[4])
{
    float n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    float k;
    if (!(n2 > 1.0e-12f) || !compass_is_finite(n2)) {
        return 0;
    }
    k = 1.0f / sqrtf(n2);
    q[0] *= k;
    q[1] *= k;
    q[2] *= k;
    q[3] *= k;
    return 1;
}

/* The orientation straight from one accelerometer and magnetometer sample (up and west seen
 * from the device); 0 when the field is (near) vertical. */
static int orientation_from(const float a_hat[3], const float field_ut[3], float q[4])
{
    float r[9], west[3], north[3];
    cross(a_hat, field_ut, west); /* up x B = |B_h| west */
    if (!normalise(west)) {
        return 0;
    }
    cross(west, a_hat, north);
    r[0] = north[0], r[1] = north[1], r[2] = north[2];
    r[3] = west[0], r[4] = west[1], r[5] = west[2];
    r[6] = a_hat[0], r[7] = a_hat[1], r[8] = a_hat[2];
    quaternion_of(r, q);
    return quaternion_normalise(q);
}

/* Turn q about the world's vertical so that the estimated west is the measured one (the
 * heading from this field, the tilt kept): the calibration changed under the estimate. */
static void snap_heading(float q[4], const float r[9], const float west_meas[3])
{
    float a = r[0] * west_meas[0] + r[1] * west_meas[1] + r[2] * west_meas[2];
    float b = r[3] * west_meas[0] + r[4] * west_meas[1] + r[5] * west_meas[2];
    float n = sqrtf(a * a + b * b), cw, cz, w, x, y, z;
    if (!(n > 1.0e-6f)) {
        return;
    }
    /* the rotation taking (a, b) to (0, 1): (1 + u.v, u x v), normalised */
    cw = 1.0f + b / n;
    cz = a / n;
    if (cw < 1.0e-6f) {
        cw = 0.0f;
        cz = 1.0f;
    }
    w = q[0], x = q[1], y = q[2], z = q[3];
    q[0] = cw * w - cz * z;
    q[1] = cw * x - cz * y;
    q[2] = cw * y + cz * x;
    q[3] = cw * z + cz * w;
    (void)quaternion_normalise(q);
}

/* Fusion's feedback: the cross product of measured and estimated directions (sine of the error,
 * about the axis that turns one into the other), full length beyond 90 degrees. */
static void feedback(const float measured[3], const float estimated[3], float e[3])
{
    cross(measured, estimated, e);
    if (dot(measured, estimated) < 0.0f) {
        (void)normalise(e);
    }
}

/* Fusion's recovery trigger: +1 per rejected sample, -9 per accepted one, within 0..timeout;
 * at the timeout the sensor is trusted again until the trigger is back at 0. Returns 1 when
 * the sample's correction is used. */
static int rejection(compass_fusion_t *f, int32_t *trigger, uint8_t *trusted, int accept)
{
    int32_t limit = timeout_samples(f);
    *trigger += accept ? -9 : 1;
    if (*trigger < 0) {
        *trigger = 0;
    }
    if (*trigger >= limit) {
        *trigger = limit;
        if (!*trusted) {
            *trusted = 2; /* just timed out */
        }
    } else if (*trigger == 0) {
        *trusted = 0;
    }
    return accept || *trusted;
}

/* The learned |B| and dip follow accepted samples (fast at first, then with the time constant). */
static void learn_reference(compass_fusion_t *f, float field_norm_ut, float dip_deg)
{
    uint32_t full = (uint32_t)(COMPASS_FUSION_REFERENCE_TAU_S * rate_of(f));
    float k;
    if (f->reference_samples < full) {
        f->reference_samples++;
    }
    k = 1.0f / (float)f->reference_samples;
    if (f->field_ref_ut <= 0.0f) {
        f->field_ref_ut = field_norm_ut;
        f->dip_ref_deg = dip_deg;
        return;
    }
    f->field_ref_ut += k * (field_norm_ut - f->field_ref_ut);
    f->dip_ref_deg += k * (dip_deg - f->dip_ref_deg);
}

/* The gyro bias follows the gyro while every axis has been near the bias for
 * COMPASS_FUSION_STILL_S (Fusion's FusionOffset does the same), from blocks of
 * COMPASS_FUSION_BIAS_BLOCK_S: a block is learned only once the block after it was still too,
 * so the first samples of the next motion (below the threshold, but turning) never are. The
 * first samples are averaged (fast start), then the time constant applies. */
static void learn_bias(compass_fusion_t *f, const float w[3])
{
    float *b = f->gyro_bias_radps;
    uint32_t block = (uint32_t)(COMPASS_FUSION_BIAS_BLOCK_S * rate_of(f));
    uint32_t full = (uint32_t)(COMPASS_FUSION_BIAS_TAU_S * rate_of(f));
    float k;
    unsigned i;
    for (i = 0; i < 3u; i++) {
        if (fabsf(w[i] - b[i]) > COMPASS_FUSION_STILL_RADPS) {
            still_broken(f);
            return;
        }
    }
    if (f->still_samples < (uint32_t)(COMPASS_FUSION_STILL_S * rate_of(f))) {
        f->still_samples++;
        return;
    }
    block = block < 1u ? 1u : block;
    for (i = 0; i < 3u; i++) {
        f->bias_block_radps[i] += w[i];
    }
    if (++f->bias_block_samples < block) {
        return;
    }
    if (f->bias_pending) {
        f->bias_samples += block;
        if (f->bias_samples > full) {
            f->bias_samples = full > block ? full : block;
        }
        k = (float)block / (float)f->bias_samples;
        for (i = 0; i < 3u; i++) {
            b[i] += (f->bias_pending_radps[i] / (float)block - b[i]) * k;
        }
    }
    for (i = 0; i < 3u; i++) {
        f->bias_pending_radps[i] = f->bias_block_radps[i];
        f->bias_block_radps[i] = 0.0f;
    }
    f->bias_pending = 1;
    f->bias_block_samples = 0;
}

/* Still and settled: the corrections' gains for a unit at rest (COMPASS_FUSION_STILL_MAG_GAIN
 * and COMPASS_FUSION_STILL_ACCEL_GAIN instead of the gain), as factors on the feedback. */
static void still_gains(const compass_fusion_t *f, float ea[3], float em[3])
{
    float ka = COMPASS_FUSION_STILL_ACCEL_GAIN / COMPASS_FUSION_GAIN;
    float km = COMPASS_FUSION_STILL_MAG_GAIN / COMPASS_FUSION_GAIN;
    if (f->ramping || f->heading_agreed < COMPASS_FUSION_AGREE_SAMPLES ||
        f->still_samples < (uint32_t)(COMPASS_FUSION_STILL_GAIN_S * rate_of(f))) {
        return;
    }
    ea[0] *= ka, ea[1] *= ka, ea[2] *= ka;
    em[0] *= km, em[1] *= km, em[2] *= km;
}

/* ---- the update, in steps -------------------------------------------------------------------- */

/* The accelerometer's correction (0 when rejected or unusable). */
static void accel_correction(compass_fusion_t *f, const compass_fusion_input_t *in,
                             const float up_est[3], float e[3], compass_fusion_output_t *out)
{
    int accept;
    e[0] = e[1] = e[2] = 0.0f;
    if (in->a_hat == NULL) {
        return;
    }
    feedback(in->a_hat, up_est, e);
    /* a rejected sample counts towards the timeout, whichever gate refused it */
    accept = fabsf(in->a_norm_g - 1.0f) <= COMPASS_FUSION_ACCEL_NORM_GATE;
    coast_check(f, accept && dot(e, e) > COMPASS_FUSION_COAST_CHECK_SIN2);
    if (!rejection(f, &f->accel_trigger, &f->accel_trusted, accept)) {
        e[0] = e[1] = e[2] = 0.0f;
        return;
    }
    out->accel_used = 1;
}

/* The magnetometer's correction, about the vertical only (0 when rejected or unusable). */
static void mag_correction(compass_fusion_t *f, const compass_fusion_input_t *in, const float r[9],
                           float e[3], compass_fusion_output_t *out)
{
    const float *up_est = &r[6], *west_est = &r[3];
    float west[3], b_norm, down_ut;
    int accept, disturbed, settled;
    e[0] = e[1] = e[2] = 0.0f;
    if (in->field_ut == NULL) {
        return;
    }
    b_norm = sqrtf(dot(in->field_ut, in->field_ut));
    cross(up_est, in->field_ut, west);
    if (!(b_norm > 1.0e-3f) || !normalise(west)) {
        coast_check(f, in->gyro_saturated); /* a (near) vertical field checks no heading */
        return;
    }
    down_ut = -dot(in->field_ut, up_est);
    out->horizontal_ut = sqrtf(compass_clamp(b_norm * b_norm - down_ut * down_ut, 0.0f, 1.0e9f));
    out->dip_deg = atan2_deg(down_ut, out->horizontal_ut);
    if (in->snap_heading) {
        /* a new calibration: its heading now, its field as the reference. No high-gain ramp:
         * the tilt is still right, and a high gain in motion would follow the accelerometer's
         * linear accelerations (as accelerometer tilt does). */
        feedback(west, west_est, e);
        if (dot(e, e) > COMPASS_FUSION_MAG_REJECT_SIN2) {
            /* only a change the feedback would reject: within that, snapping to one sample
             * would put its noise into the heading, and the feedback follows anyway */
            snap_heading(f->q, r, west);
        }
        e[0] = e[1] = e[2] = 0.0f;
        f->reference_samples = 0;
        f->field_ref_ut = 0.0f;
        f->mag_trigger = 0;
        f->mag_trusted = 0;
        learn_reference(f, in->expected_field_ut > 0.0f ? in->expected_field_ut : b_norm,
                        out->dip_deg);
        return;
    }
    feedback(west, west_est, e);
    disturbed = f->field_ref_ut > 0.0f &&
                (fabsf(b_norm - f->field_ref_ut) > COMPASS_FUSION_FIELD_GATE * f->field_ref_ut ||
                 fabsf(out->dip_deg - f->dip_ref_deg) > COMPASS_FUSION_DIP_GATE_DEG);
    /* Until the heading has once agreed with the field, the heading-error gate is off (it
     * would reject the correction that settles a start-up estimate tens of degrees off, taken
     * from a sample in motion, until the timeout) and the correction keeps the start-up gain
     * after the ramp (the magnetometer, unlike the accelerometer, sees no linear acceleration;
     * the correction is about the vertical, the tilt keeps the normal gain). */
    coast_check(f, disturbed ? in->gyro_saturated
                              : dot(e, e) > COMPASS_FUSION_COAST_CHECK_SIN2);
    settled = f->heading_agreed >= COMPASS_FUSION_AGREE_SAMPLES;
    if (!settled) {
        f->heading_agreed = dot(e, e) <= COMPASS_FUSION_AGREE_SIN2 ? f->heading_agreed + 1u : 0u;
    }
    accept = !disturbed && (f->ramping || !settled ||
                            dot(e, e) <= COMPASS_FUSION_MAG_REJECT_SIN2);
    if (!rejection(f, &f->mag_trigger, &f->mag_trusted, accept)) {
        e[0] = e[1] = e[2] = 0.0f;
        return;
    }
    if (f->mag_trusted == 2) {
        f->mag_trusted = 1;
        f->reference_samples = 0; /* trusted again: the reference re-learns today's field */
        f->field_ref_ut = 0.0f;
    }
    learn_reference(f, b_norm, out->dip_deg);
    out->mag_used = 1;
    if (!settled && !f->ramping) {
        float k = COMPASS_FUSION_STARTUP_GAIN / f->ramped_gain;
        e[0] *= k;
        e[1] *= k;
        e[2] *= k;
    }
}

/* q = q (x) exp(v), v = dt/2 k u, renormalised: the sample's rotation (u = the gyro, k = 1)
 * or the correction (u = the feedback, k = its gain). The rotation itself, not its first-order
 * step (q + q (x) v): at 50 Hz a wrist turns 20-40 degrees per sample, where the first-order
 * step loses 1-2 % of the angle every sample (2 atan(|v|) instead of 2 |v|) and a fast turn and
 * back leaves the estimate several degrees off. cos and sin(n)/n to the n^4 term (|v| = 0.35
 * rad at 2,000 deg/s and 50 Hz: within 2e-5). */
static void propagate(compass_fusion_t *f, const float u[3], float gain)
{
    float k = 0.5f * gain / rate_of(f), v[3], *q = f->q, n2, c, sn;
    float qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    v[0] = k * u[0];
    v[1] = k * u[1];
    v[2] = k * u[2];
    n2 = dot(v, v);
    c = 1.0f - n2 * (0.5f - n2 * (1.0f / 24.0f));
    sn = 1.0f - n2 * (1.0f / 6.0f - n2 * (1.0f / 120.0f));
    v[0] *= sn;
    v[1] *= sn;
    v[2] *= sn;
    q[0] = c * qw - qx * v[0] - qy * v[1] - qz * v[2];
    q[1] = c * qx + qw * v[0] + qy * v[2] - qz * v[1];
    q[2] = c * qy + qw * v[1] - qx * v[2] + qz * v[0];
    q[3] = c * qz + qw * v[2] + qx * v[1] - qy * v[0];
    if (!quaternion_normalise(q)) {
        f->initialised = 0; /* never carry a NaN on: start again from the next sample */
    }
}

/* A recovery ends early once the estimate agrees with both references: the accelerometer's and
 * the magnetometer's corrections both used and within COMPASS_FUSION_AGREE_SIN2 for
 * COMPASS_FUSION_AGREE_SAMPLES samples in a row (the high gain has pulled the orientation
 * back; waiting for the whole ramp would only withhold good headings). */
static void check_recovered(compass_fusion_t *f, const float ea[3], const float em[3],
                            const compass_fusion_output_t *out)
{
    if (!f->recovering) {
        return;
    }
    if (out->accel_used && out->mag_used && dot(ea, ea) <= COMPASS_FUSION_AGREE_SIN2 &&
        dot(em, em) <= COMPASS_FUSION_AGREE_SIN2) {
        if (++f->agree_samples >= COMPASS_FUSION_AGREE_SAMPLES) {
            end_recovery(f);
        }
    } else {
        f->agree_samples = 0;
    }
}

static void ramp_down(compass_fusion_t *f)
{
    if (!f->ramping) {
        return;
    }
    f->ramped_gain -= f->ramp_step;
    if (f->ramped_gain <= COMPASS_FUSION_GAIN) {
        f->ramped_gain = COMPASS_FUSION_GAIN;
        f->ramping = 0;
        end_recovery(f);
        /* the dip learned during the ramp was measured against a tilt still settling (a first
         * sample taken in motion can be tens of degrees off): learn it again from here, or it
         * marks the settled field as disturbed until the rejection timeout */
        f->reference_samples = 0;
        f->field_ref_ut = 0.0f;
    }
}

/* Heading, roll and pitch of q. The heading is the azimuth of the device's x axis; beyond about
 * 87 degrees of pitch the top face's azimuth blends in (all of it at +-90, where x is vertical
 * and its azimuth undefined), so the heading is continuous and defined everywhere. */
static void angles(const float r[9], compass_fusion_output_t *out)
{
    float hx = r[0], hy = r[3];
    float c = sqrtf(hx * hx + hy * hy), heading;
    if (c < COMPASS_FUSION_VERTICAL_COS) {
        float k = 1.0f - c / COMPASS_FUSION_VERTICAL_COS;
        k = r[6] < 0.0f ? k : -k; /* nose down: the top face looks ahead */
        hx += k * r[2];
        hy += k * r[5];
    }
    heading = atan2_deg(-hy, hx);
    if (heading < 0.0f) {
        heading += 360.0f;
    }
    if (heading >= 360.0f) {
        heading -= 360.0f;
    }
    out->heading_deg = heading;
    out->roll_deg = atan2_deg(r[7], r[8]);
    out->pitch_deg = atan2_deg(-r[6], sqrtf(r[7] * r[7] + r[8] * r[8]));
}

/* The first estimate, straight from the accelerometer and the magnetometer. */
static int initialise(compass_fusion_t *f, const compass_fusion_input_t *in)
{
    if (in->a_hat == NULL || in->field_ut == NULL || !orientation_from(in->a_hat, in->field_ut, f->q)) {
        return 0;
    }
    f->initialised = 1;
    return 1;
}

void compass_fusion_update(compass_fusion_t *f, const compass_fusion_input_t *in,
                           compass_fusion_output_t *out)
{
    float r[9], ea[3], em[3], w[3] = {0.0f, 0.0f, 0.0f};
    int have_gyro = in->gyro_radps != NULL, fresh = 0;
    memset(out, 0, sizeof(*out));
    if (in->gyro_saturated) {
        /* the rotation is known only in part (the clipped axis at least its range): coast on
         * it and correct hard afterwards (Fusion's recovery: a high gain for a short time).
         * The coasted heading is reported unless a check shows it wrong (coast_check) or the
         * clip lasts longer than the unmeasured rotation can be bounded */
        f->recovering = 1;
        if (f->clipped_samples < 0xFFFFu) {
            f->clipped_samples++;
        }
        coast_check(f, (float)f->clipped_samples > COMPASS_FUSION_COAST_MAX_S * rate_of(f) ||
                           in->field_ut == NULL);
        still_broken(f);
        start_ramp(f, COMPASS_FUSION_RECOVERY_S);
    }
    if (!f->initialised || !have_gyro) {
        /* no estimate yet, or no gyroscope: the orientation of this sample alone */
        if (!initialise(f, in)) {
            if (f->initialised) {
                rotation(f->q, r);
                angles(r, out);
            }
            return;
        }
        fresh = 1; /* already this sample's orientation: no rotation to add */
    }
    if (have_gyro) {
        /* predict, then correct: the sample's rotation first, so that its accelerometer and
         * magnetometer are compared with the orientation at their own instant (compared with
         * the one before, a turn shows as an error: a lag that biased the heading on a
         * turntable and, at the recovery gain, threw it 20-30 deg off after a fast flick) */
        w[0] = in->gyro_radps[0] - f->gyro_bias_radps[0];
        w[1] = in->gyro_radps[1] - f->gyro_bias_radps[1];
        w[2] = in->gyro_radps[2] - f->gyro_bias_radps[2];
        if (!fresh) {
            propagate(f, w, 1.0f);
        }
        rotation(f->q, r);
        accel_correction(f, in, &r[6], ea, out);
        mag_correction(f, in, r, em, out);
        if (f->recovering && !(out->accel_used && dot(ea, ea) <= COMPASS_FUSION_AGREE_SIN2)) {
            /* recovering and the tilt not yet right: the magnetometer's correction would turn
             * the heading by the tilt's error through the dip (d tan(dip), 3.5 d at Tampere; a
             * clipped flick leaves 5-15 deg of roll), so the heading coasts on the gyroscope
             * until the accelerometer agrees (withheld samples: 11.4 -> 2.7 deg RMS) */
            em[0] = em[1] = em[2] = 0.0f;
            out->mag_used = 0;
        }
        check_recovered(f, ea, em, out);
        still_gains(f, ea, em);
        ea[0] += em[0], ea[1] += em[1], ea[2] += em[2];
        propagate(f, ea, f->ramped_gain);
        if (!in->gyro_saturated) {
            learn_bias(f, in->gyro_radps);
        }
        ramp_down(f);
        rotation(f->q, r);
    } else {
        rotation(f->q, r);
        if (in->field_ut != NULL) {
            mag_correction(f, in, r, em, out); /* for the dip and the horizontal field only */
        }
    }
    angles(r, out);
    out->recovering = f->recovering;
    out->coast_lost = f->coast_lost;
    out->valid = (uint8_t)(f->initialised && !f->coast_lost);
}

#else  /* !USE_COMPASS */
typedef int compass_fusion_is_empty_without_use_compass;
#endif /* USE_COMPASS */
