/*
 * link_image.c - a firmware image that calls the whole public API once, for ../check.sh to link
 * for the Cortex-M4F with --gc-sections and report what the compass costs in a real image
 * (test hooks and unused code dropped). Not compiled by setup.py (it lives in a subfolder).
 */
#include "compass.h"
static compass_state_t s;
static compass_output_t out;
static compass_diagnostics_t d;
static int16_t m[3], a[3] = {0, 0, 2048}, g[3];
static uint8_t rd(void *c, uint8_t dev, uint8_t reg) { (void)c; return (uint8_t)(dev + reg); }
static void wr(void *c, uint8_t dev, uint8_t reg, uint8_t v) { (void)c; (void)dev; (void)reg; (void)v; }
int main(void)
{
    compass_settings_t st;
    compass_bus_t bus = {rd, wr, 0};
    float v[3] = {0, 0, 0}, w[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    uint32_t i;
    compass_settings_default(&st);
    compass_init(&s, &st);
    compass_start(&s, &bus);
    compass_set_stored_calibration(&s, v, w);
    compass_set_inertial_calibration(&s, v, w, v);
    compass_set_filter(&s, 1);
    compass_set_cutoff(&s, 2.0f);
    compass_set_recal_interval(&s, 100);
    compass_set_runtime_fit(&s, 1);
    compass_set_tilt_mode(&s, 1, &bus);
    for (i = 0; i < 100u; i++) {
        compass_update(&s, m, a, g, i, &out);
    }
    compass_get_diagnostics(&s, &d);
    compass_set_rate(&s, 100, &bus);
    compass_stop(&s, &bus);
    compass_background_update(&s, m, a, 200u);
    compass_clear_stored_calibration(&s);
    return out.heading_valid + d.running;
}
