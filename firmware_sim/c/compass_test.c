/*
 * compass_test.c - the ABI probes and test hooks declared in compass_test.h. Pure or working on
 * the caller's state only; for the host binding and the tests.
 */
#include "compass_test.h"

#ifdef USE_COMPASS

#include <string.h>

uint32_t compass_abi_version(void) { return COMPASS_ABI_VERSION; }
size_t compass_sizeof_state(void) { return sizeof(compass_state_t); }
size_t compass_sizeof_settings(void) { return sizeof(compass_settings_t); }
size_t compass_sizeof_output(void) { return sizeof(compass_output_t); }
size_t compass_sizeof_diagnostics(void) { return sizeof(compass_diagnostics_t); }
size_t compass_sizeof_fit_result(void) { return sizeof(compass_fit_result_t); }
size_t compass_sizeof_biquad(void) { return sizeof(compass_biquad_t); }
size_t compass_sizeof_bus(void) { return sizeof(compass_bus_t); }

static void probe_output(compass_output_t *out)
{
    unsigned i;
    memset(out, 0, sizeof(*out));
    out->heading_deg = 1.5f;
    out->roll_deg = 2.5f;
    out->pitch_deg = 3.5f;
    out->field_ut = 4.5f;
    out->fit_error_pct = 5.5f;
    out->counter = 0x01020304u;
    out->heading_decideg = 0x0506u;
    out->heading_valid = 7u;
    out->calibrated = 8u;
    out->saturated = 9u;
    out->packet_ready = 10u;
    out->sample_status = 11u;
    out->fit_status = 12u;
    for (i = 0; i < COMPASS_HEADING_PACKET_LEN; i++) {
        out->packet[i] = (uint8_t)(100u + i);
    }
}

static void probe_diagnostics(compass_diagnostics_t *diag)
{
    memset(diag, 0, sizeof(*diag));
    diag->fit_error_pct = 1.5f;
    diag->field_ut = 2.5f;
    diag->hard_iron_ut[0] = 3.5f;
    diag->hard_iron_ut[1] = 4.5f;
    diag->hard_iron_ut[2] = 5.5f;
    diag->dip_deg = 6.5f;
    diag->last_field_ut = 7.5f;
    diag->samples_produced = 0x01020304u;
    diag->fit_samples = 0x05060708u;
    diag->fits_accepted = 0x090A0B0Cu;
    diag->fit_attempts = 0x0D0E0F10u;
    diag->buffer_count = 0x1112u;
    diag->rate_hz = 0x1314u;
    diag->calibration_state = 21u;
    diag->fit_status = 22u;
    diag->saturation_seen = 23u;
    diag->running = 24u;
    diag->filter_on = 25u;
    diag->tilt_mode = 26u;
    diag->runtime_fit_on = 27u;
    diag->directions_mask = 28u;
}

static void probe_fit(compass_fit_result_t *fit)
{
    memset(fit, 0, sizeof(*fit));
    fit->hard_iron_ut[0] = 1.5f;
    fit->hard_iron_ut[1] = 2.5f;
    fit->hard_iron_ut[2] = 3.5f;
    fit->field_ut = 4.5f;
    fit->fit_error_pct = 5.5f;
    fit->spread = 6.5f;
    fit->n_samples = 0x01020304u;
    fit->status = 7u;
}

static void probe_settings(compass_settings_t *settings)
{
    memset(settings, 0, sizeof(*settings));
    settings->rate_hz = 0x0102u;
    settings->filter_on = 3u;
    settings->tilt_mode = 4u;
    settings->cutoff_hz = 5.5f;
    settings->recal_interval_samples = 0x06070809u;
    settings->runtime_fit_on = 10u;
}

void compass_layout_probe(compass_output_t *out, compass_diagnostics_t *diag,
                          compass_fit_result_t *fit, compass_settings_t *settings)
{
    if (out != NULL) {
        probe_output(out);
    }
    if (diag != NULL) {
        probe_diagnostics(diag);
    }
    if (fit != NULL) {
        probe_fit(fit);
    }
    if (settings != NULL) {
        probe_settings(settings);
    }
}

compass_status_t compass_debug_buffer(const compass_state_t *s, int16_t *b, int32_t *ts)
{
    if (s == NULL || b == NULL || ts == NULL) {
        return COMPASS_ERR_NULL;
    }
    memcpy(b, s->buffer.b, sizeof(s->buffer.b));
    memcpy(ts, s->buffer.ts, sizeof(s->buffer.ts));
    return COMPASS_OK;
}

compass_status_t compass_debug_buffer_insert(compass_state_t *s, const uint8_t ijk[3],
                                             const int16_t b[3], uint32_t timestamp)
{
    if (s == NULL || ijk == NULL || b == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (ijk[0] >= COMPASS_CELLS_PER_AXIS || ijk[1] >= COMPASS_CELLS_PER_AXIS ||
        ijk[2] >= COMPASS_CELLS_PER_AXIS) {
        return COMPASS_ERR_RANGE;
    }
    (void)compass_buffer_insert(&s->buffer, ijk, b, timestamp);
    return COMPASS_OK;
}

#else  /* !USE_COMPASS */
typedef int compass_test_is_empty_without_use_compass;
#endif /* USE_COMPASS */
