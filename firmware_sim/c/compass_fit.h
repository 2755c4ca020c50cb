/*
 * compass_fit.h - the runtime hard-iron calibration (docs/algorithm.md §4): the 4-parameter
 * least-squares fit of a set of samples with its gates, and the runtime fit over the
 * measurement buffer with its accept rule (compass_runtime_fit_t, caller-owned).
 */
#ifndef COMPASS_FIT_H
#define COMPASS_FIT_H

#ifdef USE_COMPASS

#include "compass_buffer.h"
#include "compass_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- the fit and its gates (docs/algorithm.md §4.2-4.5) ------------------------------------ */
#define COMPASS_FIT_MIN_SAMPLES 24        /* distinct cells before a fit is attempted */
#define COMPASS_FIT_MAX_SAMPLES 65535u    /* compass_fit_hard_iron: int32 sums stay exact */
#define COMPASS_FIT_MIN_SPREAD 0.15f      /* sqrt(smallest / total variance) of the samples */
#define COMPASS_FIT_MIN_SPREAD_RADIUS 0.15f /* RMS spread about the centroid / fitted radius */
#define COMPASS_FIT_SINGULAR_EPS 1.0e-5f  /* smallest eigenvalue of the normalised scatter */
#define COMPASS_FIELD_MIN_UT 10.0f        /* plausible geomagnetic field */
#define COMPASS_FIELD_MAX_UT 90.0f
#define COMPASS_FIT_ERROR_MAX_PCT 10.0f   /* refuse fits above this fit error */
/*
 * Accept rule of the runtime fit (docs/algorithm.md §4.6; measured in firmware_sim/c/README.md):
 * - Coverage: every fit needs all six axis directions (+x, -x, +y, -y, +z, -z) in the buffer
 *   (compass_buffer_directions, COMPASS_FIT_DIRECTION_BINS); otherwise COMPASS_FIT_CLUSTERED.
 * - The first valid fit is accepted. A later valid fit replaces the current one when its fit
 *   error is <= the current (aged) fit error, or when it rests on substantially more cells:
 *   n >= n_current + max(COMPASS_FIT_MORE_CELLS_MIN, n_current / COMPASS_FIT_MORE_CELLS_DIV).
 *   Else COMPASS_FIT_WORSE_THAN_CURRENT.
 * - Aging: at every periodic attempt the current fit error used for the comparison grows by
 *   COMPASS_FIT_AGING, so a stale calibration is eventually replaced by consistent new data.
 * - Re-scoring: every attempt also scores the fit in use on the current buffer; when many
 *   cells (>= COMPASS_FIT_CHANGE_CELLS) lie off it by more than the change tolerance, the
 *   new fit explains today's buffer better and is consistent (its fit error at most the
 *   bound below), the new fit replaces it.
 * Following a change (docs/algorithm.md §4.8): every buffered sample is compared with the fit
 * in use; a cell whose latest sample lies off it by more than the tolerance (max(
 * COMPASS_FIT_CHANGE_MIN_UT, COMPASS_FIT_CHANGE_SIGMAS x the fit's RMS radial residual)) is
 * marked, a cell whose latest sample agrees again is unmarked. A disturbance that passes marks
 * the few cells it was seen in and they clear when revisited; a change of the board's hard iron
 * marks every orientation the unit visits. Once COMPASS_FIT_CHANGE_CELLS cells are marked, the
 * cells written since the first mark are fitted alone; a valid fit of them (all six directions,
 * fit error at most max(COMPASS_FIT_CHANGE_ERR_FACTOR x the fit in use's,
 * COMPASS_FIT_CHANGE_ERR_MIN_PCT)) replaces the fit in use and the older cells are dropped
 * from the buffer (they hold the old hard iron). Otherwise it is tried again after
 * COMPASS_FIT_CHANGE_RETRY_CELLS more marks.
 * Refill: after a change refit, until the buffer holds as many cells as it did before it
 * (refill_cells), every valid fit that scores a lower fit error on the buffer (all of it
 * written since the change) than the fit in use re-scored on the same cells, and is consistent,
 * replaces it: the fit converges as new orientations come in instead of waiting for
 * COMPASS_FIT_MORE_CELLS_MIN more cells.
 */
#define COMPASS_FIT_MIN_DIRECTIONS 6u
#define COMPASS_FIT_MORE_CELLS_MIN 8u
#define COMPASS_FIT_MORE_CELLS_DIV 8u
#define COMPASS_FIT_AGING 0.05f
#define COMPASS_RECAL_DEFAULT_S 60u       /* default recal interval: 60 s of samples */
#define COMPASS_FIT_CHANGE_CELLS 16u      /* marked cells: a change seen in many orientations */
#define COMPASS_FIT_CHANGE_RETRY_CELLS 4u
#define COMPASS_FIT_CHANGE_MIN_UT 1.5f    /* tolerance floor: ~4 sigma of one sample's noise */
#define COMPASS_FIT_CHANGE_SIGMAS 3.0f
#define COMPASS_FIT_CHANGE_ERR_FACTOR 1.5f
#define COMPASS_FIT_CHANGE_ERR_MIN_PCT 1.0f
#define COMPASS_CELL_MASK_BYTES ((COMPASS_CELL_COUNT + 7) / 8)

typedef enum {
    COMPASS_FIT_NOT_RUN = 0,           /* no fit attempted since the last restart */
    COMPASS_FIT_OK = 1,                /* accepted */
    COMPASS_FIT_TOO_FEW = 2,           /* fewer than COMPASS_FIT_MIN_SAMPLES samples */
    COMPASS_FIT_CLUSTERED = 3,         /* samples do not span enough orientations (or not all
                                        * six axis directions, COMPASS_FIT_MIN_DIRECTIONS) */
    COMPASS_FIT_SINGULAR = 4,          /* normal equations singular (degenerate samples) */
    COMPASS_FIT_FIELD_IMPLAUSIBLE = 5, /* fitted field outside 10..90 uT */
    COMPASS_FIT_ERROR_TOO_HIGH = 6,    /* fit error above COMPASS_FIT_ERROR_MAX_PCT */
    COMPASS_FIT_WORSE_THAN_CURRENT = 7 /* valid, but the current calibration is better */
} compass_fit_status_t;

typedef struct {
    float hard_iron_ut[3];
    float field_ut;
    float fit_error_pct;
    float spread;           /* sqrt(smallest / total variance) of the samples, 0..0.577 */
    uint32_t n_samples;
    uint8_t status;         /* compass_fit_status_t (never WORSE_THAN_CURRENT here) */
    uint8_t reserved[3];
} compass_fit_result_t;

/* 4-parameter hard-iron fit of n samples (n*3 counts, 0.1 uT) with the gates of
 * docs/algorithm.md §4.5; COMPASS_ERR_RANGE when n > COMPASS_FIT_MAX_SAMPLES. */
compass_status_t compass_fit_hard_iron(const int16_t *mag, size_t n, compass_fit_result_t *res);

/* ---- the runtime fit over the buffer (docs/algorithm.md §4.6-4.7) -------------------------- */
/* Members are private: use the functions. */
typedef struct {
    float hard_iron_ut[3];    /* of the accepted fit, uT */
    float field_ut;
    float fit_error_pct;
    float fit_error_aged_pct; /* fit error of the accepted fit, aged (accept rule) */
    uint32_t fit_samples;     /* cells in the accepted fit */
    uint32_t fits_accepted;   /* since init */
    uint32_t fit_attempts;    /* since init */
    uint32_t samples_since_attempt;
    uint32_t interval_samples; /* periodic attempt every this many samples */
    float change_tol_ut;       /* a sample this far off the fit in use marks its cell */
    uint32_t change_since;     /* timestamp (31 bits) of the first mark */
    uint16_t marked_count;     /* cells marked (off the fit in use) */
    uint16_t marked_tried;     /* marked_count at the last change attempt (0: none yet) */
    uint8_t marked[COMPASS_CELL_MASK_BYTES]; /* bit per cell (cell = i*49 + j*7 + k) */
    uint8_t have_fit;          /* 1: an accepted fit is in use */
    uint8_t last_status;       /* compass_fit_status_t of the last attempt */
    uint16_t refill_cells;     /* after a change: cells the buffer held before it (0: none) */
} compass_runtime_fit_t;

/* No fit, counters zero, periodic attempts every interval_samples (> 0). */
void compass_runtime_fit_init(compass_runtime_fit_t *rf, uint32_t interval_samples);
void compass_runtime_fit_set_interval(compass_runtime_fit_t *rf, uint32_t interval_samples);
/* Drop the accepted fit (status back to COMPASS_FIT_NOT_RUN); the counters stay. */
void compass_runtime_fit_drop(compass_runtime_fit_t *rf);
/* A new stream: the periodic interval and the status restart; the accepted fit stays. */
void compass_runtime_fit_restart(compass_runtime_fit_t *rf);
/* Fit the buffer now and apply the accept rule (docs/algorithm.md §4.6); periodic: age the
 * accepted fit first. Usually called through compass_runtime_fit_update. */
void compass_runtime_fit_attempt(compass_runtime_fit_t *rf, const compass_buffer_t *buf,
                                 int periodic);
/* Compare a sample just written into buffer cell `cell` (b: counts, after the stored
 * calibration) with the fit in use, mark or unmark the cell, and try a change refit when
 * enough cells are marked (docs/algorithm.md §4.8). Usually called through
 * compass_runtime_fit_update. */
void compass_runtime_fit_note(compass_runtime_fit_t *rf, compass_buffer_t *buf, unsigned cell,
                              const float b[3], uint32_t timestamp);
/* After each sample: with `cell` >= 0 the sample b (counts) was just written into that buffer
 * cell (new_cell: a cell came in use); attempt a fit when a new cell came in use with at least
 * COMPASS_FIT_MIN_SAMPLES cells, note the sample against the fit in use, and attempt every
 * interval_samples samples (the periodic one ages the accepted fit first). enabled = 0: count
 * the sample, attempt nothing. Inline: it runs every sample, the attempts are calls. */
static inline void compass_runtime_fit_update(compass_runtime_fit_t *rf, compass_buffer_t *buf,
                                              int cell, int new_cell, const float b[3],
                                              uint32_t timestamp, int enabled)
{
    if (new_cell && enabled && compass_buffer_count(buf) >= COMPASS_FIT_MIN_SAMPLES) {
        compass_runtime_fit_attempt(rf, buf, 0);
    }
    if (cell >= 0 && enabled && rf->have_fit) {
        compass_runtime_fit_note(rf, buf, (unsigned)cell, b, timestamp);
    }
    rf->samples_since_attempt++;
    if (enabled && rf->samples_since_attempt >= rf->interval_samples) {
        compass_runtime_fit_attempt(rf, buf, 1);
    }
}
/* 1 when an accepted fit is in use; then hard_iron_ut gets its hard iron (uT). */
static inline int compass_runtime_fit_get(const compass_runtime_fit_t *rf, float hard_iron_ut[3])
{
    if (rf->have_fit) {
        hard_iron_ut[0] = rf->hard_iron_ut[0];
        hard_iron_ut[1] = rf->hard_iron_ut[1];
        hard_iron_ut[2] = rf->hard_iron_ut[2];
    }
    return rf->have_fit;
}

#ifdef __cplusplus
}
#endif

#endif /* USE_COMPASS */
#endif /* COMPASS_FIT_H */
