/*
 * count_update.c - the per-sample driver that ../measure_cost.sh runs under valgrind callgrind:
 * every row of a recording (9 int16 per row: mag, accel, gyro counts; little-endian, as
 * written by measure_cost.sh) through compass_update, first with accelerometer tilt, then with
 * gyro tilt, defaults otherwise (runtime fit on, recal every 500 samples); with `fused` only the
 * fused orientation (at the rate given, default 50 Hz; default recal interval); `inertial` last
 * sets a stored accelerometer and gyroscope calibration first (so its correction is counted).
 * Not compiled by setup.py (it lives in a subfolder).
 * Usage: count_update FILE [fit_on|fit_off] [fused [RATE [inertial]]]
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "compass.h"

#define MAX_ROWS 20000

static int16_t rows[MAX_ROWS][9];

int main(int argc, char **argv)
{
    static compass_state_t s;
    compass_settings_t st;
    compass_output_t out;
    FILE *f;
    size_t n, i;
    unsigned mode, valid = 0, first_mode = 0, end_mode = 2;
    int fused = argc > 3 && strcmp(argv[3], "fused") == 0;
    int inertial = argc > 5 && strcmp(argv[5], "inertial") == 0;
    const float accel_bias_mps2[3] = {0.11f, -0.06f, 0.14f};
    const float accel_scale[9] = {1.008f, 0.003f, -0.004f, 0.003f, 0.993f, 0.002f,
                                  -0.004f, 0.002f, 1.005f};
    const float gyro_bias_radps[3] = {0.003f, -0.002f, 0.001f};
    if (argc < 2 || (f = fopen(argv[1], "rb")) == NULL) {
        printf("usage: count_update FILE [fit_on|fit_off] [fused [RATE]]\n");
        return 2;
    }
    n = fread(rows, sizeof(rows[0]), MAX_ROWS, f);
    fclose(f);
    if (fused) {
        first_mode = COMPASS_TILT_FUSED;
        end_mode = first_mode + 1u;
    }
    for (mode = first_mode; mode < end_mode; mode++) {
        compass_settings_default(&st);
        st.tilt_mode = (uint8_t)mode;
        st.recal_interval_samples = fused ? 0u : 500u;
        if (fused && argc > 4) {
            st.rate_hz = (uint16_t)atoi(argv[4]);
        }
        st.runtime_fit_on = (uint8_t)(argc > 2 && strcmp(argv[2], "fit_off") == 0 ? 0u : 1u);
        if (compass_init(&s, &st) != COMPASS_OK || compass_start(&s, NULL) != COMPASS_OK) {
            return 1;
        }
        if (inertial && compass_set_inertial_calibration(&s, accel_bias_mps2, accel_scale,
                                                         gyro_bias_radps) != COMPASS_OK) {
            return 1;
        }
        for (i = 0; i < n; i++) {
            (void)compass_update(&s, &rows[i][0], &rows[i][3], mode ? &rows[i][6] : NULL,
                                 (uint32_t)i, &out);
            valid += out.heading_valid;
        }
    }
    printf("%u updates, %u valid headings\n", (unsigned)((end_mode - first_mode) * n), valid);
    return 0;
}
