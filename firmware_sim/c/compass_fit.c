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

/* The samples of a fit (counts): either n rows of x, y, z (idx NULL: a caller's array) or the
 * buffer cells idx[0..n-1] of the x, y and z blocks (COMPASS_CELL_COUNT apart). */
typedef struct {
    const int16_t *b;
    const uint16_t *idx;
    size_t n;
} samples_t;

/* Run the body (the macro's last argument) for every sample with its components as floats X, Y, Z. Two loops with constant
 * strides, so each compiles to plain loads (the per-sample index arithmetic was a third of a
 * fit's cost). */
#define FOR_EACH_SAMPLE(p, ...)                                                                   \
    do {                                                                                          \
        size_t i_;                                                                                \
        if ((p).idx != NULL) {                                                                    \
            for (i_ = 0; i_ < (p).n; i_++) {                                                      \
                const int16_t *v_ = &(p).b[(p).idx[i_]];                                          \
                const float X = (float)v_[0], Y = (float)v_[COMPASS_CELL_COUNT],                  \
                            Z = (float)v_[2 * COMPASS_CELL_COUNT];                                \
                __VA_ARGS__                                                                       \
            }                                                                                     \
        } else {                                                                                  \
            for (i_ = 0; i_ < (p).n; i_++) {                                                      \
                const int16_t *v_ = &(p).b[3u * i_];                                              \
                const float X = (float)v_[0], Y = (float)v_[1], Z = (float)v_[2];                 \
                __VA_ARGS__                                                                       \
            }                                                                                     \
        }                                                                                         \
    } while (0)

/* Sums of the samples (exact: at most COMPASS_FIT_MAX_SAMPLES int16 values). */
static void sample_sums(samples_t p, int32_t sum[3])
{
    size_t i;
    int32_t sx = 0, sy = 0, sz = 0;
    if (p.idx != NULL) {
        for (i = 0; i < p.n; i++) {
            const int16_t *v = &p.b[p.idx[i]];
            sx += v[0];
            sy += v[COMPASS_CELL_COUNT];
            sz += v[2 * COMPASS_CELL_COUNT];
        }
    } else {
        for (i = 0; i < p.n; i++) {
            sx += p.b[3u * i];
            sy += p.b[3u * i + 1u];
            sz += p.b[3u * i + 2u];
        }
    }
    sum[0] = sx;
    sum[1] = sy;
    sum[2] = sz;
}

/* One pass over d = b - mean (counts, not yet scaled: the float ranges allow it and the scale
 * is applied to the sums afterwards, docs/algorithm.md §4.4): scatter sum(d d^T) as (xx, yy,
 * zz, xy, xz, yz), rhs = sum(d |d|^2); returns sum |d|^2. */
static float moments(samples_t p, const float mean[3], float scat[6], float rhs[3])
{
    float c = 0.0f, sxx = 0.0f, syy = 0.0f, szz = 0.0f, sxy = 0.0f, sxz = 0.0f, syz = 0.0f;
    float rx = 0.0f, ry = 0.0f, rz = 0.0f;
    const float mx = mean[0], my = mean[1], mz = mean[2];
    FOR_EACH_SAMPLE(p, {
        float dx = X - mx, dy = Y - my, dz = Z - mz;
        float d2 = dx * dx + dy * dy + dz * dz;
        sxx += dx * dx;
        syy += dy * dy;
        szz += dz * dz;
        sxy += dx * dy;
        sxz += dx * dz;
        syz += dy * dz;
        rx += dx * d2;
        ry += dy * d2;
        rz += dz * d2;
        c += d2;
    });
    scat[0] = sxx;
    scat[1] = syy;
    scat[2] = szz;
    scat[3] = sxy;
    scat[4] = sxz;
    scat[5] = syz;
    rhs[0] = rx;
    rhs[1] = ry;
    rhs[2] = rz;
    return c;
}

/* A sphere |b - centre| = radius in counts, for scoring samples against it. */
typedef struct {
    float centre[3];
    float radius;
    float radius2;
} sphere_t;

/* Sum of the squared algebraic residuals (|b - centre|^2 - radius^2)^2 of the samples for the
 * new sphere (counts^4), and, when cur is given, for cur too with the number of samples farther
 * than tol (counts) from it: the re-scoring of the fit in use (docs/algorithm.md §4.6). */
static float residual_energy(samples_t p, const sphere_t *fit, const sphere_t *cur, float tol,
                             float *e_cur, uint32_t *n_off)
{
    float e = 0.0f, ec = 0.0f;
    const float fx = fit->centre[0], fy = fit->centre[1], fz = fit->centre[2];
    const float f2 = fit->radius2;
    uint32_t off = 0;
    if (cur == NULL) {
        FOR_EACH_SAMPLE(p, {
            float dx = X - fx, dy = Y - fy, dz = Z - fz;
            float r = dx * dx + dy * dy + dz * dz - f2;
            e += r * r;
        });
        return e;
    }
    {
        const float cx = cur->centre[0], cy = cur->centre[1], cz = cur->centre[2];
        const float c2 = cur->radius2;
        /* |b - V| - B beyond +-tol  <=>  |q - B^2| beyond about tol (2 B + tol) */
        const float lim = tol * (2.0f * cur->radius + tol);
        FOR_EACH_SAMPLE(p, {
            float dx = X - fx, dy = Y - fy, dz = Z - fz;
            float r = dx * dx + dy * dy + dz * dz - f2;
            float ux = X - cx, uy = Y - cy, uz = Z - cz;
            float rc = ux * ux + uy * uy + uz * uz - c2;
            e += r * r;
            ec += rc * rc;
            off += fabsf(rc) > lim ? 1u : 0u;
        });
    }
    *e_cur = ec;
    *n_off = off;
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

/* What a re-scoring of the fit in use reports (fit_core with cur given). */
typedef struct {
    float fit_error_pct; /* of the fit in use on these samples, NXP's definition */
    uint32_t n_off;      /* samples farther than the tolerance from it */
} rescore_t;

/*
 * The 4-parameter fit |b - V|^2 = B^2 (docs/algorithm.md §4.2 and §4.4). With the samples
 * centred on their mean m and scaled by their RMS spread s, d = (b - m) / s, the model
 * |d|^2 = 2 d.w + c has orthogonal columns: S (2w) = mean(d |d|^2), c = mean |d|^2. Then
 * V = m + s w, B = s sqrt(c + |w|^2); fit error 100 sqrt(E / N) / (2 B^2) on the algebraic
 * residuals (NXP's definition). The sums run on b - m in counts and are scaled after. With cur
 * given (counts), the same residual pass also re-scores that sphere (out).
 */
static void fit_core(samples_t p, compass_fit_result_t *res, const sphere_t *cur, float tol,
                     rescore_t *out)
{
    int32_t sum[3];
    float mean[3], s, scat[6], rhs[3], w2[3], w[3], c, r2, e, lmin, inv_n, inv_c, k3;
    float e_cur = 0.0f;
    uint32_t n_off = 0;
    sphere_t fit;
    unsigned i;

    memset(res, 0, sizeof(*res));
    res->n_samples = (uint32_t)p.n;
    if (p.n < COMPASS_FIT_MIN_SAMPLES) {
        res->status = COMPASS_FIT_TOO_FEW;
        return;
    }
    sample_sums(p, sum);
    inv_n = 1.0f / (float)p.n;
    mean[0] = (float)sum[0] * inv_n;
    mean[1] = (float)sum[1] * inv_n;
    mean[2] = (float)sum[2] * inv_n;
    c = moments(p, mean, scat, rhs) * inv_n; /* mean |b - m|^2 = s^2 */
    s = sqrtf(c);
    if (!(s > 0.5f)) { /* all samples within 0.05 uT of each other */
        res->status = COMPASS_FIT_SINGULAR;
        return;
    }
    /* to the scaled units d = (b - m) / s: scatter / s^2, rhs / s^3, c = 1 */
    inv_c = inv_n / c;
    k3 = inv_c / s;
    for (i = 0; i < 6u; i++) {
        scat[i] *= inv_c;
    }
    rhs[0] *= k3;
    rhs[1] *= k3;
    rhs[2] *= k3;
    c = 1.0f;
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
    for (i = 0; i < 3u; i++) {
        fit.centre[i] = mean[i] + s * w[i];
        res->hard_iron_ut[i] = fit.centre[i] * COMPASS_MAG_UT_PER_COUNT;
    }
    fit.radius2 = s * s * r2;
    fit.radius = sqrtf(fit.radius2);
    res->field_ut = fit.radius * COMPASS_MAG_UT_PER_COUNT;
    e = residual_energy(p, &fit, cur, tol, &e_cur, &n_off);
    res->fit_error_pct = 100.0f * sqrtf(e * inv_n) / (2.0f * fit.radius2);
    res->status = solved_status(res, c, r2);
    if (cur != NULL) {
        out->fit_error_pct = 100.0f * sqrtf(e_cur * inv_n) / (2.0f * cur->radius2);
        out->n_off = n_off;
    }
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
    p.idx = NULL;
    p.n = n;
    fit_core(p, res, NULL, 0.0f, NULL);
    return COMPASS_OK;
}

/* ---- the runtime fit ------------------------------------------------------------------------- */

/* No cell marked, no change pending (docs/algorithm.md §4.8). */
static void clear_marks(compass_runtime_fit_t *rf)
{
    memset(rf->marked, 0, sizeof(rf->marked));
    rf->marked_count = 0;
    rf->marked_tried = 0;
    rf->change_since = 0;
}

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
    rf->change_tol_ut = 0.0f;
    rf->last_status = COMPASS_FIT_NOT_RUN;
    rf->refill_cells = 0;
    clear_marks(rf);
}

void compass_runtime_fit_restart(compass_runtime_fit_t *rf)
{
    rf->samples_since_attempt = 0;
    rf->last_status = COMPASS_FIT_NOT_RUN;
    rf->refill_cells = 0;
    clear_marks(rf); /* the buffer restarts: its cells are new */
}

static unsigned popcount6(uint8_t mask)
{
    unsigned n = 0, b;
    for (b = 0; b < 6u; b++) {
        n += (mask >> b) & 1u;
    }
    return n;
}

/* The fit in use as a sphere in counts, and the change tolerance in counts. */
static sphere_t current_sphere(const compass_runtime_fit_t *rf)
{
    const float k = 1.0f / COMPASS_MAG_UT_PER_COUNT;
    sphere_t c;
    c.centre[0] = rf->hard_iron_ut[0] * k;
    c.centre[1] = rf->hard_iron_ut[1] * k;
    c.centre[2] = rf->hard_iron_ut[2] * k;
    c.radius = rf->field_ut * k;
    c.radius2 = c.radius * c.radius;
    return c;
}

/* 1 when res fits its cells about as well as the fit in use fitted its own: one consistent
 * field, not a mixture of old and new hard iron or a disturbance (docs/algorithm.md §4.8). */
static int consistent(const compass_runtime_fit_t *rf, const compass_fit_result_t *res)
{
    float max_err = COMPASS_FIT_CHANGE_ERR_FACTOR * rf->fit_error_pct;
    if (max_err < COMPASS_FIT_CHANGE_ERR_MIN_PCT) {
        max_err = COMPASS_FIT_CHANGE_ERR_MIN_PCT;
    }
    return res->fit_error_pct <= max_err;
}

/* The accept rule (docs/algorithm.md §4.6): 1 if res (a valid fit) replaces the current one,
 * given the re-scoring of the current one on the same cells. */
static int accepts(const compass_runtime_fit_t *rf, const compass_fit_result_t *res,
                   const rescore_t *cur)
{
    uint32_t more = rf->fit_samples / COMPASS_FIT_MORE_CELLS_DIV;
    if (!rf->have_fit) {
        return 1;
    }
    if (more < COMPASS_FIT_MORE_CELLS_MIN) {
        more = COMPASS_FIT_MORE_CELLS_MIN;
    }
    if (cur->n_off >= COMPASS_FIT_CHANGE_CELLS && res->fit_error_pct < cur->fit_error_pct &&
        consistent(rf, res)) {
        return 1; /* stale: many orientations off it, and the new fit explains them better */
    }
    if (res->n_samples <= rf->refill_cells && res->fit_error_pct < cur->fit_error_pct &&
        consistent(rf, res)) {
        return 1; /* refilling after a change: all cells are new, the fit explains them better */
    }
    return res->fit_error_pct <= rf->fit_error_aged_pct || res->n_samples >= rf->fit_samples + more;
}

static void accept(compass_runtime_fit_t *rf, const compass_fit_result_t *res)
{
    float rms_radial_ut;
    memcpy(rf->hard_iron_ut, res->hard_iron_ut, sizeof(rf->hard_iron_ut));
    rf->field_ut = res->field_ut;
    rf->fit_error_pct = res->fit_error_pct;
    rf->fit_error_aged_pct = res->fit_error_pct;
    rf->fit_samples = res->n_samples;
    rf->fits_accepted++;
    rf->have_fit = 1;
    /* fit error = 100 rms(|b - V|^2 - B^2) / (2 B^2) ~ 100 rms(|b - V| - B) / B */
    rms_radial_ut = 0.01f * res->fit_error_pct * res->field_ut;
    rf->change_tol_ut = COMPASS_FIT_CHANGE_SIGMAS * rms_radial_ut;
    if (rf->change_tol_ut < COMPASS_FIT_CHANGE_MIN_UT) {
        rf->change_tol_ut = COMPASS_FIT_CHANGE_MIN_UT;
    }
    clear_marks(rf);
}

static samples_t buffer_samples(const compass_buffer_t *buf, const uint16_t *idx, size_t n)
{
    samples_t p;
    p.b = &buf->b[0][0][0][0];
    p.idx = idx;
    p.n = n;
    return p;
}

void compass_runtime_fit_attempt(compass_runtime_fit_t *rf, const compass_buffer_t *buf,
                                 int periodic)
{
    compass_fit_result_t res;
    uint16_t idx[COMPASS_BUFFER_CAP];
    uint8_t directions;
    uint16_t n;
    sphere_t cur;
    rescore_t score = {0.0f, 0u};
    rf->samples_since_attempt = 0;
    rf->fit_attempts++;
    if (periodic && rf->have_fit) {
        rf->fit_error_aged_pct *= 1.0f + COMPASS_FIT_AGING; /* the calibration grows older */
    }
    n = compass_buffer_gather(buf, idx, &directions, 0, 0u, 0u);
    cur = current_sphere(rf);
    fit_core(buffer_samples(buf, idx, n), &res, rf->have_fit ? &cur : NULL,
             rf->change_tol_ut / COMPASS_MAG_UT_PER_COUNT, &score);
    if (res.status == COMPASS_FIT_OK && popcount6(directions) < COMPASS_FIT_MIN_DIRECTIONS) {
        res.status = COMPASS_FIT_CLUSTERED; /* a partial cap fits well with its centre off */
    }
    if (res.status == COMPASS_FIT_OK && !accepts(rf, &res, &score)) {
        res.status = COMPASS_FIT_WORSE_THAN_CURRENT;
    }
    rf->last_status = res.status;
    if (res.status == COMPASS_FIT_OK) {
        accept(rf, &res);
    }
}

/* Enough cells marked: fit the cells written since the first mark alone (§4.8). */
static void change_attempt(compass_runtime_fit_t *rf, compass_buffer_t *buf, uint32_t now)
{
    compass_fit_result_t res;
    uint16_t idx[COMPASS_BUFFER_CAP];
    uint8_t directions;
    uint16_t n;
    rf->marked_tried = rf->marked_count;
    rf->fit_attempts++;
    n = compass_buffer_gather(buf, idx, &directions, 1, rf->change_since, now);
    fit_core(buffer_samples(buf, idx, n), &res, NULL, 0.0f, NULL);
    if (res.status == COMPASS_FIT_OK && popcount6(directions) < COMPASS_FIT_MIN_DIRECTIONS) {
        res.status = COMPASS_FIT_CLUSTERED;
    }
    if (res.status == COMPASS_FIT_OK && !consistent(rf, &res)) {
        res.status = COMPASS_FIT_WORSE_THAN_CURRENT; /* not one consistent change */
    }
    rf->last_status = res.status;
    if (res.status != COMPASS_FIT_OK) {
        return;
    }
    n = compass_buffer_count(buf);
    compass_buffer_drop_before(buf, rf->change_since, now); /* they hold the old hard iron */
    accept(rf, &res);
    rf->refill_cells = n; /* until the buffer holds as many again, refit as cells come in */
}

void compass_runtime_fit_note(compass_runtime_fit_t *rf, compass_buffer_t *buf, unsigned cell,
                              const float b[3], uint32_t timestamp)
{
    const float k = COMPASS_MAG_UT_PER_COUNT;
    float dx = b[0] * k - rf->hard_iron_ut[0];
    float dy = b[1] * k - rf->hard_iron_ut[1];
    float dz = b[2] * k - rf->hard_iron_ut[2];
    float off_ut = fabsf(sqrtf(dx * dx + dy * dy + dz * dz) - rf->field_ut);
    uint8_t bit = (uint8_t)(1u << (cell & 7u));
    uint8_t *byte = &rf->marked[cell >> 3];
    if (off_ut > rf->change_tol_ut) {
        if (!(*byte & bit)) {
            if (rf->marked_count == 0u) {
                rf->change_since = timestamp & COMPASS_TIMESTAMP_MASK;
            }
            *byte = (uint8_t)(*byte | bit);
            rf->marked_count++;
        }
    } else if (*byte & bit) {
        *byte = (uint8_t)(*byte & ~bit);
        rf->marked_count--;
        if (rf->marked_count == 0u) {
            rf->marked_tried = 0; /* it passed: a new change starts afresh */
        }
    }
    if (rf->marked_count >= COMPASS_FIT_CHANGE_CELLS &&
        (rf->marked_tried == 0u ||
         rf->marked_count >= rf->marked_tried + COMPASS_FIT_CHANGE_RETRY_CELLS)) {
        change_attempt(rf, buf, timestamp);
    }
}

#else  /* !USE_COMPASS */
typedef int compass_fit_is_empty_without_use_compass;
#endif /* USE_COMPASS */
