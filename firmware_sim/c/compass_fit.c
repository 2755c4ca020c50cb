/*
 * compass_fit.c - the 4-parameter hard-iron fit (docs/algorithm.md §4.2-4.5: centred and scaled
 * linear least squares in float, a closed-form smallest eigenvalue and a 3x3 Cholesky solve)
 * and the runtime fit over the measurement buffer with its accept rule (§4.6-4.7). Works on
 * the caller's compass_runtime_fit_t and reads the caller's compass_buffer_t.
 */
#include "compass_fit.h"

#ifdef USE_COMPASS

#include <string.h>

#include "compass_math.h"

/* ---- linear algebra -------------------------------------------------------------------------- */

/* Smallest eigenvalue of a symmetric 3x3 (xx, yy, zz, xy, xz, yz), closed form. */
static float smallest_eigenvalue(const float m[6])
{
    float p1 = m[3] * m[3] + m[4] * m[4] + m[5] * m[5];
    float q = (m[0] + m[1] + m[2]) / 3.0f;
    float d0 = m[0] - q, d1 = m[1] - q, d2 = m[2] - q;
    float p2 = d0 * d0 + d1 * d1 + d2 * d2 + 2.0f * p1;
    float p, r, phi, det, bxy, bxz, byz;
    if (p2 <= 0.0f) {
        return q;
    }
    p = sqrtf(p2 / 6.0f);
    /* det((A - qI) / p) / 2 */
    d0 /= p;
    d1 /= p;
    d2 /= p;
    bxy = m[3] / p;
    bxz = m[4] / p;
    byz = m[5] / p;
    det = d0 * (d1 * d2 - byz * byz) - bxy * (bxy * d2 - byz * bxz) + bxz * (bxy * byz - d1 * bxz);
    r = compass_clamp(det * 0.5f, -1.0f, 1.0f);
    phi = acosf(r) / 3.0f;
    return q + 2.0f * p * cosf(phi + 2.0f * COMPASS_PI_F / 3.0f);
}

/* Solve the symmetric positive definite 3x3 system m x = rhs by Cholesky; 0 if not SPD. */
static int solve_spd3(const float m[6], const float rhs[3], float x[3])
{
    float l00, l10, l20, l11, l21, l22, t;
    float y0, y1, y2;
    if (m[0] <= 0.0f) {
        return 0;
    }
    l00 = sqrtf(m[0]);
    l10 = m[3] / l00;
    l20 = m[4] / l00;
    t = m[1] - l10 * l10;
    if (t <= 0.0f) {
        return 0;
    }
    l11 = sqrtf(t);
    l21 = (m[5] - l20 * l10) / l11;
    t = m[2] - l20 * l20 - l21 * l21;
    if (t <= 0.0f) {
        return 0;
    }
    l22 = sqrtf(t);
    y0 = rhs[0] / l00;
    y1 = (rhs[1] - l10 * y0) / l11;
    y2 = (rhs[2] - l20 * y0 - l21 * y1) / l22;
    x[2] = y2 / l22;
    x[1] = (y1 - l21 * x[2]) / l11;
    x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00;
    return 1;
}

/* ---- the samples ----------------------------------------------------------------------------- */

/* A strided view of int16 samples (counts): component c of slot i is b[i * sample_stride +
 * c * comp_stride]; with ts given, slot i is empty when ts[i] < 0. */
typedef struct {
    const int16_t *b;
    size_t comp_stride, sample_stride;
    const int32_t *ts;
    size_t n_slots;
} samples_t;

/* Slot i minus mean[], times scale, in d[]; 0 if the slot is empty. A scale of 1 is exact. */
static int slot_delta(samples_t p, size_t i, const float mean[3], float scale, float d[3])
{
    const int16_t *v = &p.b[i * p.sample_stride];
    if (p.ts != NULL && p.ts[i] < 0) {
        return 0;
    }
    d[0] = ((float)v[0] - mean[0]) * scale;
    d[1] = ((float)v[p.comp_stride] - mean[1]) * scale;
    d[2] = ((float)v[2u * p.comp_stride] - mean[2]) * scale;
    return 1;
}

/* Number of samples and their sums (exact: at most COMPASS_FIT_MAX_SAMPLES int16 values). */
static uint32_t sample_sums(samples_t p, int32_t sum[3])
{
    size_t i;
    uint32_t n = 0;
    sum[0] = sum[1] = sum[2] = 0;
    for (i = 0; i < p.n_slots; i++) {
        const int16_t *v = &p.b[i * p.sample_stride];
        if (p.ts != NULL && p.ts[i] < 0) {
            continue;
        }
        sum[0] += v[0];
        sum[1] += v[p.comp_stride];
        sum[2] += v[2u * p.comp_stride];
        n++;
    }
    return n;
}

/* RMS distance of the samples from mean (counts). */
static float rms_spread(samples_t p, const float mean[3], float inv_n)
{
    size_t i;
    float s2 = 0.0f;
    for (i = 0; i < p.n_slots; i++) {
        float d[3];
        if (slot_delta(p, i, mean, 1.0f, d)) {
            s2 += d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        }
    }
    return sqrtf(s2 * inv_n);
}

/* Moments of d = (b - mean) / s (docs/algorithm.md §4.4): scatter S = mean(d d^T) as (xx, yy,
 * zz, xy, xz, yz), rhs = mean(d |d|^2); returns c = mean |d|^2. */
static float moments(samples_t p, const float mean[3], float inv_s, float inv_n,
                     float scat[6], float rhs[3])
{
    size_t i;
    float c = 0.0f;
    memset(scat, 0, 6u * sizeof(float));
    rhs[0] = rhs[1] = rhs[2] = 0.0f;
    for (i = 0; i < p.n_slots; i++) {
        float d[3], dx, dy, dz, d2;
        if (!slot_delta(p, i, mean, inv_s, d)) {
            continue;
        }
        dx = d[0];
        dy = d[1];
        dz = d[2];
        d2 = dx * dx + dy * dy + dz * dz;
        scat[0] += dx * dx;
        scat[1] += dy * dy;
        scat[2] += dz * dz;
        scat[3] += dx * dy;
        scat[4] += dx * dz;
        scat[5] += dy * dz;
        rhs[0] += dx * d2;
        rhs[1] += dy * d2;
        rhs[2] += dz * d2;
        c += d2;
    }
    for (i = 0; i < 6u; i++) {
        scat[i] *= inv_n;
    }
    rhs[0] *= inv_n;
    rhs[1] *= inv_n;
    rhs[2] *= inv_n;
    return c * inv_n;
}

/* Sum of the squared algebraic residuals |d|^2 - 2 d.w - c of the model. */
static float residual_energy(samples_t p, const float mean[3], float inv_s,
                             const float w[3], float c)
{
    size_t i;
    float e = 0.0f;
    for (i = 0; i < p.n_slots; i++) {
        float d[3], r;
        if (slot_delta(p, i, mean, inv_s, d)) {
            r = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] -
                2.0f * (d[0] * w[0] + d[1] * w[1] + d[2] * w[2]) - c;
            e += r * r;
        }
    }
    return e;
}

/* ---- the fit --------------------------------------------------------------------------------- */

/* The gates a solved fit must pass (docs/algorithm.md §4.5). */
static uint8_t solved_status(const compass_fit_result_t *res, float c, float r2)
{
    if (sqrtf(c / r2) < COMPASS_FIT_MIN_SPREAD_RADIUS) {
        return COMPASS_FIT_CLUSTERED;
    }
    if (!(res->field_ut >= COMPASS_FIELD_MIN_UT && res->field_ut <= COMPASS_FIELD_MAX_UT)) {
        return COMPASS_FIT_FIELD_IMPLAUSIBLE;
    }
    if (!(res->fit_error_pct <= COMPASS_FIT_ERROR_MAX_PCT)) {
        return COMPASS_FIT_ERROR_TOO_HIGH;
    }
    return COMPASS_FIT_OK;
}

/*
 * The 4-parameter fit |b - V|^2 = B^2 (docs/algorithm.md §4.2 and §4.4). With the samples
 * centred on their mean m and scaled by their RMS spread s, d = (b - m) / s, the model
 * |d|^2 = 2 d.w + c has orthogonal columns: S (2w) = mean(d |d|^2), c = mean |d|^2. Then
 * V = m + s w, B = s sqrt(c + |w|^2); fit error 100 sqrt(E / N) / (2 B^2) on the algebraic
 * residuals (NXP's definition), in the scaled units.
 */
static void fit_core(samples_t p, compass_fit_result_t *res)
{
    int32_t sum[3];
    uint32_t n;
    float mean[3], s, scat[6], rhs[3], w2[3], w[3], c, r2, e, lmin, inv_n, inv_s;

    memset(res, 0, sizeof(*res));
    n = sample_sums(p, sum);
    res->n_samples = n;
    if (n < COMPASS_FIT_MIN_SAMPLES) {
        res->status = COMPASS_FIT_TOO_FEW;
        return;
    }
    inv_n = 1.0f / (float)n;
    mean[0] = (float)sum[0] * inv_n;
    mean[1] = (float)sum[1] * inv_n;
    mean[2] = (float)sum[2] * inv_n;
    s = rms_spread(p, mean, inv_n);
    if (!(s > 0.5f)) { /* all samples within 0.05 uT of each other */
        res->status = COMPASS_FIT_SINGULAR;
        return;
    }
    inv_s = 1.0f / s;
    c = moments(p, mean, inv_s, inv_n, scat, rhs);
    lmin = smallest_eigenvalue(scat);
    res->spread = lmin > 0.0f ? sqrtf(lmin / c) : 0.0f;
    if (lmin < COMPASS_FIT_SINGULAR_EPS * c || !solve_spd3(scat, rhs, w2)) {
        res->status = COMPASS_FIT_SINGULAR;
        return;
    }
    if (res->spread < COMPASS_FIT_MIN_SPREAD) {
        res->status = COMPASS_FIT_CLUSTERED;
        return;
    }
    w[0] = 0.5f * w2[0];
    w[1] = 0.5f * w2[1];
    w[2] = 0.5f * w2[2];
    r2 = c + w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    res->hard_iron_ut[0] = (mean[0] + s * w[0]) * COMPASS_MAG_UT_PER_COUNT;
    res->hard_iron_ut[1] = (mean[1] + s * w[1]) * COMPASS_MAG_UT_PER_COUNT;
    res->hard_iron_ut[2] = (mean[2] + s * w[2]) * COMPASS_MAG_UT_PER_COUNT;
    res->field_ut = s * sqrtf(r2) * COMPASS_MAG_UT_PER_COUNT;
    e = residual_energy(p, mean, inv_s, w, c);
    res->fit_error_pct = 100.0f * sqrtf(e * inv_n) / (2.0f * r2);
    res->status = solved_status(res, c, r2);
}

compass_status_t compass_fit_hard_iron(const int16_t *mag, size_t n, compass_fit_result_t *res)
{
    samples_t p;
    if (mag == NULL || res == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (n > COMPASS_FIT_MAX_SAMPLES) {
        return COMPASS_ERR_RANGE;
    }
    p.b = mag;
    p.comp_stride = 1u;
    p.sample_stride = 3u;
    p.ts = NULL;
    p.n_slots = n;
    fit_core(p, res);
    return COMPASS_OK;
}

/* ---- the runtime fit ------------------------------------------------------------------------- */

void compass_runtime_fit_init(compass_runtime_fit_t *rf, uint32_t interval_samples)
{
    memset(rf, 0, sizeof(*rf));
    rf->interval_samples = interval_samples;
    rf->last_status = COMPASS_FIT_NOT_RUN;
}

void compass_runtime_fit_set_interval(compass_runtime_fit_t *rf, uint32_t interval_samples)
{
    rf->interval_samples = interval_samples;
}

void compass_runtime_fit_drop(compass_runtime_fit_t *rf)
{
    rf->have_fit = 0;
    rf->hard_iron_ut[0] = rf->hard_iron_ut[1] = rf->hard_iron_ut[2] = 0.0f;
    rf->field_ut = 0.0f;
    rf->fit_error_pct = 0.0f;
    rf->fit_error_aged_pct = 0.0f;
    rf->fit_samples = 0;
    rf->last_status = COMPASS_FIT_NOT_RUN;
}

void compass_runtime_fit_restart(compass_runtime_fit_t *rf)
{
    rf->samples_since_attempt = 0;
    rf->last_status = COMPASS_FIT_NOT_RUN;
}

static unsigned popcount6(uint8_t mask)
{
    unsigned n = 0, b;
    for (b = 0; b < 6u; b++) {
        n += (mask >> b) & 1u;
    }
    return n;
}

/* The accept rule (docs/algorithm.md §4.6): 1 if res (a valid fit) replaces the current one. */
static int accepts(const compass_runtime_fit_t *rf, const compass_fit_result_t *res)
{
    uint32_t more = rf->fit_samples / COMPASS_FIT_MORE_CELLS_DIV;
    if (!rf->have_fit) {
        return 1;
    }
    if (more < COMPASS_FIT_MORE_CELLS_MIN) {
        more = COMPASS_FIT_MORE_CELLS_MIN;
    }
    return res->fit_error_pct <= rf->fit_error_aged_pct || res->n_samples >= rf->fit_samples + more;
}

void compass_runtime_fit_attempt(compass_runtime_fit_t *rf, const compass_buffer_t *buf,
                                 int periodic)
{
    compass_fit_result_t res;
    samples_t p;
    rf->samples_since_attempt = 0;
    rf->fit_attempts++;
    if (periodic && rf->have_fit) {
        rf->fit_error_aged_pct *= 1.0f + COMPASS_FIT_AGING; /* the calibration grows older */
    }
    p.b = &buf->b[0][0][0][0];
    p.comp_stride = COMPASS_CELL_COUNT;
    p.sample_stride = 1u;
    p.ts = &buf->ts[0][0][0];
    p.n_slots = COMPASS_CELL_COUNT;
    fit_core(p, &res);
    if (res.status == COMPASS_FIT_OK &&
        popcount6(compass_buffer_directions(buf)) < COMPASS_FIT_MIN_DIRECTIONS) {
        res.status = COMPASS_FIT_CLUSTERED; /* a partial cap fits well with its centre off */
    }
    if (res.status == COMPASS_FIT_OK && !accepts(rf, &res)) {
        res.status = COMPASS_FIT_WORSE_THAN_CURRENT;
    }
    rf->last_status = res.status;
    if (res.status != COMPASS_FIT_OK) {
        return;
    }
    memcpy(rf->hard_iron_ut, res.hard_iron_ut, sizeof(rf->hard_iron_ut));
    rf->field_ut = res.field_ut;
    rf->fit_error_pct = res.fit_error_pct;
    rf->fit_error_aged_pct = res.fit_error_pct;
    rf->fit_samples = res.n_samples;
    rf->fits_accepted++;
    rf->have_fit = 1;
}

#else  /* !USE_COMPASS */
typedef int compass_fit_is_empty_without_use_compass;
#endif /* USE_COMPASS */
