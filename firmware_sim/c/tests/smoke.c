/*
 * smoke.c - C-only smoke test of the compass module, run by ../check.sh under AddressSanitizer
 * and UBSan (not compiled by setup.py: it lives in a subfolder). Exercises every entry point,
 * the bad-input paths, a tumbling calibration with a 60 uT hard iron, and the register
 * save/restore through a fake register file. Exit code 0 = pass.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "compass_test.h"

static int failures = 0;

#define CHECK(cond)                                                                               \
    do {                                                                                          \
        if (!(cond)) {                                                                            \
            printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond);                               \
            failures++;                                                                           \
        }                                                                                         \
    } while (0)

/* ---- fake register file: two devices, 256 registers each ---------------------------------- */
typedef struct {
    uint8_t fxos[256];
    uint8_t fxas[256];
    unsigned writes;
    int fxos_ctrl1_written_last;
} fake_bus_t;

static uint8_t *reg_ptr(fake_bus_t *b, uint8_t dev, uint8_t reg)
{
    return dev == COMPASS_FXOS8700_ADDR ? &b->fxos[reg] : &b->fxas[reg];
}

static uint8_t fake_read(void *ctx, uint8_t dev, uint8_t reg)
{
    return *reg_ptr((fake_bus_t *)ctx, dev, reg);
}

static void fake_write(void *ctx, uint8_t dev, uint8_t reg, uint8_t value)
{
    fake_bus_t *b = (fake_bus_t *)ctx;
    *reg_ptr(b, dev, reg) = value;
    b->writes++;
    b->fxos_ctrl1_written_last = dev == COMPASS_FXOS8700_ADDR && reg == COMPASS_FXOS8700_CTRL_REG1;
}

/* ---- synthetic orientation ------------------------------------------------------------------ */
static uint32_t lcg_state = 12345u;
static float rnd(void) /* 0..1 */
{
    lcg_state = lcg_state * 1664525u + 1013904223u;
    return (float)(lcg_state >> 8) / 16777216.0f;
}

/* device-frame vectors of world up (accel) and the field for heading/roll/pitch in degrees */
static void sample(float heading_deg, float roll_deg, float pitch_deg, const float hard_iron_ut[3],
                   int16_t mag[3], int16_t accel[3])
{
    const float d2r = 3.14159265f / 180.0f, inc = 70.0f * d2r, field = 50.0f;
    float y = -heading_deg * d2r, p = pitch_deg * d2r, r = roll_deg * d2r;
    float cy = cosf(y), sy = sinf(y), cp = cosf(p), sp = sinf(p), cr = cosf(r), sr = sinf(r);
    /* R = Rz(y) Ry(p) Rx(r); device = R^T world */
    float R[3][3] = {
        {cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr},
        {sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr},
        {-sp, cp * sr, cp * cr},
    };
    float bw[3] = {field * cosf(inc), 0.0f, -field * sinf(inc)};
    float gw[3] = {0.0f, 0.0f, COMPASS_ACCEL_COUNTS_PER_G};
    int i;
    for (i = 0; i < 3; i++) {
        float m = R[0][i] * bw[0] + R[1][i] * bw[1] + R[2][i] * bw[2] + hard_iron_ut[i];
        float a = R[0][i] * gw[0] + R[1][i] * gw[1] + R[2][i] * gw[2];
        mag[i] = (int16_t)lrintf(m * 10.0f);
        accel[i] = (int16_t)lrintf(a);
    }
}

static float angle_diff(float a, float b)
{
    float d = fmodf(a - b + 540.0f, 360.0f) - 180.0f;
    return fabsf(d);
}

int main(void)
{
    static compass_state_t s; /* static: the state is ~4 KB */
    compass_settings_t st;
    compass_output_t out;
    compass_diagnostics_t d;
    fake_bus_t bus_regs;
    compass_bus_t bus;
    fake_bus_t before;
    const float hard_iron[3] = {60.0f, -25.0f, 35.0f};
    int16_t mag[3], accel[3];
    unsigned i;

    CHECK(compass_abi_version() == COMPASS_ABI_VERSION);
    CHECK(compass_sizeof_state() == sizeof(compass_state_t));
    CHECK(compass_sizeof_output() == sizeof(compass_output_t));

    /* bad settings leave the state untouched */
    compass_settings_default(&st);
    st.rate_hz = 0;
    CHECK(compass_init(&s, &st) == COMPASS_ERR_RATE);
    st.rate_hz = 201;
    CHECK(compass_init(&s, &st) == COMPASS_ERR_RATE);
    st.rate_hz = 50;
    st.cutoff_hz = NAN;
    CHECK(compass_init(&s, &st) == COMPASS_ERR_CUTOFF);
    st.cutoff_hz = 0.0f;
    st.tilt_mode = 7;
    CHECK(compass_init(&s, &st) == COMPASS_ERR_TILT_MODE);
    st.tilt_mode = COMPASS_TILT_ACCEL;
    CHECK(compass_init(NULL, &st) == COMPASS_ERR_NULL);
    CHECK(compass_init(&s, &st) == COMPASS_OK);

    /* not running yet */
    sample(0.0f, 0.0f, 0.0f, hard_iron, mag, accel);
    CHECK(compass_update(&s, mag, accel, NULL, 0u, &out) == COMPASS_ERR_NOT_RUNNING);

    /* start through the fake register file: saves, configures, stop restores */
    memset(&bus_regs, 0, sizeof(bus_regs));
    for (i = 0; i < 256u; i++) {
        bus_regs.fxos[i] = (uint8_t)(i * 7u + 3u);
        bus_regs.fxas[i] = (uint8_t)(i * 11u + 5u);
    }
    before = bus_regs;
    bus.read = fake_read;
    bus.write = fake_write;
    bus.ctx = &bus_regs;
    CHECK(compass_start(&s, &bus) == COMPASS_OK);
    CHECK(compass_start(&s, &bus) == COMPASS_ERR_RUNNING);
    CHECK(bus_regs.fxos[COMPASS_FXOS8700_CTRL_REG1] ==
          ((compass_fxos8700_odr_code(50) << 3) | 1u));
    CHECK(bus_regs.fxos[COMPASS_FXOS8700_XYZ_DATA_CFG] == COMPASS_FXOS8700_XYZ_DATA_CFG_VALUE);
    CHECK(bus_regs.fxos[COMPASS_FXOS8700_M_CTRL_REG1] == 0x1Fu);
    CHECK(bus_regs.fxos_ctrl1_written_last);
    CHECK(bus_regs.fxas[COMPASS_FXAS21002_CTRL_REG1] == before.fxas[COMPASS_FXAS21002_CTRL_REG1]);

    /* bad inputs: NULLs, zero accel, saturation */
    CHECK(compass_update(&s, NULL, accel, NULL, 0u, &out) == COMPASS_ERR_NULL);
    CHECK(compass_update(&s, mag, accel, NULL, 0u, NULL) == COMPASS_ERR_NULL);
    {
        int16_t zero[3] = {0, 0, 0}, sat[3] = {12000, 0, 0}, asat[3] = {0, 0, 8191};
        CHECK(compass_update(&s, mag, zero, NULL, 1u, &out) == COMPASS_OK);
        CHECK(out.sample_status == COMPASS_SAMPLE_NO_GRAVITY && !out.heading_valid);
        CHECK(compass_update(&s, sat, accel, NULL, 2u, &out) == COMPASS_OK);
        CHECK(out.sample_status == COMPASS_SAMPLE_SATURATED && out.saturated);
        CHECK(compass_update(&s, mag, asat, NULL, 3u, &out) == COMPASS_OK);
        CHECK(out.sample_status == COMPASS_SAMPLE_SATURATED);
        CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
        CHECK(d.buffer_count == 0u && d.saturation_seen);
        CHECK(compass_update(&s, zero, accel, NULL, 4u, &out) == COMPASS_OK); /* zero field */
        CHECK(!out.heading_valid);
    }
    /* rate errors leave the rate unchanged */
    CHECK(compass_set_rate(&s, 0u, &bus) == COMPASS_ERR_RATE);
    CHECK(compass_set_rate(&s, 201u, &bus) == COMPASS_ERR_RATE);
    CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK && d.rate_hz == 50u && d.running);

    /* the upper half only (roll within 80 and pitch within 60 degrees of level, every heading):
     * z never points (near) down, so no fit is accepted however many cells fill */
    for (i = 0; i < 1500u; i++) {
        sample(rnd() * 360.0f, rnd() * 160.0f - 80.0f, rnd() * 120.0f - 60.0f, hard_iron, mag,
               accel);
        CHECK(compass_update(&s, mag, accel, NULL, 10u + i, &out) == COMPASS_OK);
        CHECK(!out.calibrated);
    }
    CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
    printf("partial cap: %u cells, directions 0x%02X, fit status %u\n", (unsigned)d.buffer_count,
           (unsigned)d.directions_mask, (unsigned)d.fit_status);
    CHECK(d.calibration_state == COMPASS_CAL_NONE && d.directions_mask == 0x2Fu);
    CHECK(d.buffer_count >= COMPASS_FIT_MIN_SAMPLES && d.fit_status == COMPASS_FIT_CLUSTERED);

    /* tumble: random orientations fill the buffer; the runtime fit finds the hard iron */
    for (i = 0; i < 3000u; i++) {
        float roll = rnd() * 360.0f - 180.0f;
        float pitch = asinf(2.0f * rnd() - 1.0f) * 57.2957795f;
        sample(rnd() * 360.0f, roll, pitch, hard_iron, mag, accel);
        CHECK(compass_update(&s, mag, accel, NULL, 2000u + i, &out) == COMPASS_OK);
    }
    CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
    printf("after tumble: cal state %u, fit status %u, fit error %.2f %%, B %.2f uT, "
           "V = (%.2f, %.2f, %.2f) uT, buffer %u\n",
           (unsigned)d.calibration_state, (unsigned)d.fit_status, (double)d.fit_error_pct,
           (double)d.field_ut, (double)d.hard_iron_ut[0], (double)d.hard_iron_ut[1],
           (double)d.hard_iron_ut[2], (unsigned)d.buffer_count);
    CHECK(d.calibration_state == COMPASS_CAL_RUNTIME);
    CHECK(d.buffer_count <= COMPASS_BUFFER_CAP && d.buffer_count >= COMPASS_FIT_MIN_SAMPLES);
    CHECK(fabsf(d.hard_iron_ut[0] - hard_iron[0]) < 0.5f);
    CHECK(fabsf(d.hard_iron_ut[1] - hard_iron[1]) < 0.5f);
    CHECK(fabsf(d.hard_iron_ut[2] - hard_iron[2]) < 0.5f);
    CHECK(fabsf(d.field_ut - 50.0f) < 0.5f);

    /* static, tilted: the heading is right */
    {
        const float headings[4] = {0.0f, 90.0f, 181.0f, 300.5f};
        unsigned h, k;
        for (h = 0; h < 4u; h++) {
            sample(headings[h], 20.0f, -30.0f, hard_iron, mag, accel);
            for (k = 0; k < 200u; k++) {
                CHECK(compass_update(&s, mag, accel, NULL, 5000u + h * 200u + k, &out) ==
                      COMPASS_OK);
            }
            printf("heading %.1f -> %.2f (roll %.2f, pitch %.2f)\n", (double)headings[h],
                   (double)out.heading_deg, (double)out.roll_deg, (double)out.pitch_deg);
            CHECK(out.heading_valid && angle_diff(out.heading_deg, headings[h]) < 1.5f);
            CHECK(fabsf(out.roll_deg - 20.0f) < 0.5f && fabsf(out.pitch_deg + 30.0f) < 0.5f);
        }
        CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
        CHECK(fabsf(d.dip_deg - 70.0f) < 0.5f);
    }

    /* rate change = restart: counter and buffer from zero, registers for the new rate */
    CHECK(compass_set_rate(&s, 200u, &bus) == COMPASS_OK);
    CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
    CHECK(d.rate_hz == 200u && d.samples_produced == 0u && d.buffer_count == 0u);
    CHECK(bus_regs.fxos[COMPASS_FXOS8700_CTRL_REG1] == ((1u << 3) | 1u));

    /* gyro tilt on while running configures the gyro; stop restores everything */
    CHECK(compass_set_tilt_mode(&s, 9u, &bus) == COMPASS_ERR_TILT_MODE);
    CHECK(compass_set_tilt_mode(&s, COMPASS_TILT_GYRO, &bus) == COMPASS_OK);
    CHECK(bus_regs.fxas[COMPASS_FXAS21002_CTRL_REG0] == COMPASS_FXAS21002_CTRL_REG0_VALUE);
    CHECK(bus_regs.fxas[COMPASS_FXAS21002_CTRL_REG1] == ((2u << 2) | 0x02u));
    {
        int16_t gyro[3] = {64, -64, 128};
        sample(10.0f, 5.0f, 5.0f, hard_iron, mag, accel);
        for (i = 0; i < 100u; i++) {
            CHECK(compass_update(&s, mag, accel, gyro, 20000u + i, &out) == COMPASS_OK);
        }
        gyro[0] = gyro[1] = gyro[2] = COMPASS_GYRO_NOT_MEASURED;
        CHECK(compass_update(&s, mag, accel, gyro, 20100u, &out) == COMPASS_OK);
    }
    /* fused orientation: static and tilted it finds the heading; a saturated gyro sample gives
     * no heading until the recovery is over, a saturated magnetometer sample coasts */
    CHECK(compass_set_tilt_mode(&s, COMPASS_TILT_FUSED, &bus) == COMPASS_OK);
    CHECK(bus_regs.fxas[COMPASS_FXAS21002_CTRL_REG1] == ((2u << 2) | 0x02u));
    {
        int16_t gyro[3] = {0, 0, 0}, sat_mag[3];
        unsigned n_valid = 0;
        sample(123.0f, 20.0f, -30.0f, hard_iron, mag, accel);
        for (i = 0; i < 400u; i++) {
            CHECK(compass_update(&s, mag, accel, gyro, 21000u + i, &out) == COMPASS_OK);
        }
        printf("fused: heading 123.0 -> %.2f (roll %.2f, pitch %.2f)\n", (double)out.heading_deg,
               (double)out.roll_deg, (double)out.pitch_deg);
        CHECK(out.heading_valid && angle_diff(out.heading_deg, 123.0f) < 1.5f);
        CHECK(fabsf(out.roll_deg - 20.0f) < 0.5f && fabsf(out.pitch_deg + 30.0f) < 0.5f);
        gyro[2] = COMPASS_GYRO_SATURATED_COUNTS;
        CHECK(compass_update(&s, mag, accel, gyro, 21400u, &out) == COMPASS_OK);
        CHECK(!out.heading_valid && out.saturated && out.sample_status == COMPASS_SAMPLE_SATURATED);
        gyro[2] = 0;
        for (i = 0; i < 400u; i++) {
            CHECK(compass_update(&s, mag, accel, gyro, 21401u + i, &out) == COMPASS_OK);
            n_valid += out.heading_valid;
        }
        CHECK(n_valid > 0u && n_valid < 400u && out.heading_valid);
        CHECK(angle_diff(out.heading_deg, 123.0f) < 1.5f);
        memcpy(sat_mag, mag, sizeof(sat_mag));
        sat_mag[0] = COMPASS_MAG_SATURATED_COUNTS;
        CHECK(compass_update(&s, sat_mag, accel, gyro, 21801u, &out) == COMPASS_OK);
        CHECK(out.saturated && out.heading_valid && angle_diff(out.heading_deg, 123.0f) < 1.5f);
    }
    CHECK(compass_set_tilt_mode(&s, 3u, &bus) == COMPASS_ERR_TILT_MODE);
    CHECK(compass_stop(&s, &bus) == COMPASS_OK);
    CHECK(compass_stop(&s, &bus) == COMPASS_ERR_NOT_RUNNING);
    CHECK(memcmp(bus_regs.fxos, before.fxos, sizeof(before.fxos)) == 0);
    CHECK(memcmp(bus_regs.fxas, before.fxas, sizeof(before.fxas)) == 0);
    CHECK(bus_regs.fxos_ctrl1_written_last);

    /* stored calibration: bad values refused, good ones restart the runtime fit */
    {
        float v[3] = {1.0f, 2.0f, 3.0f}, w[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
        float bad_w[9] = {1, 0, 0, 0, 0, 0, 0, 0, 1};
        CHECK(compass_set_stored_calibration(&s, v, bad_w) == COMPASS_ERR_CALIBRATION);
        v[0] = NAN;
        CHECK(compass_set_stored_calibration(&s, v, w) == COMPASS_ERR_CALIBRATION);
        v[0] = 1.0f;
        CHECK(compass_set_stored_calibration(&s, v, w) == COMPASS_OK);
        CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
        CHECK(d.calibration_state == COMPASS_CAL_STORED && d.buffer_count == 0u);
        CHECK(compass_clear_stored_calibration(&s) == COMPASS_OK);
        CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
        CHECK(d.calibration_state == COMPASS_CAL_NONE);
    }

    /* inertial calibration: bad values refused (nothing changes), a good one corrects the tilt
     * before it is computed; saturation is still judged on the raw counts */
    {
        const float k = COMPASS_ACCEL_COUNTS_PER_G / COMPASS_STANDARD_GRAVITY_MPS2;
        float b[3] = {0.5f, -0.3f, 0.2f}, sc[9] = {1.02f, 0, 0, 0, 0.98f, 0, 0, 0, 1.01f};
        float bad_sc[9] = {1, 0, 0, 0, 0, 0, 0, 0, 1}, gb[3] = {0.01f, 0.0f, 0.0f};
        int16_t raw[3], sat_a[3] = {0, 0, COMPASS_ACCEL_SATURATED_HIGH_COUNTS};
        unsigned r;
        CHECK(compass_start(&s, &bus) == COMPASS_OK);
        CHECK(compass_set_tilt_mode(&s, COMPASS_TILT_ACCEL, &bus) == COMPASS_OK);
        CHECK(compass_set_inertial_calibration(&s, b, bad_sc, gb) == COMPASS_ERR_CALIBRATION);
        CHECK(compass_set_inertial_calibration(&s, b, NULL, gb) == COMPASS_ERR_NULL);
        gb[0] = NAN;
        CHECK(compass_set_inertial_calibration(&s, b, sc, gb) == COMPASS_ERR_CALIBRATION);
        gb[0] = 0.01f;
        CHECK(s.inertial.accel_on == 0u && s.inertial.gyro_on == 0u);
        /* a tilted pose read by an accelerometer with bias b and scale S^-1 */
        sample(40.0f, 15.0f, -25.0f, hard_iron, mag, accel);
        for (r = 0; r < 3u; r++) {
            raw[r] = (int16_t)lroundf((float)accel[r] / sc[4u * r] + b[r] * k);
        }
        for (i = 0; i < 50u; i++) {
            CHECK(compass_update(&s, mag, raw, NULL, 30000u + i, &out) == COMPASS_OK);
        }
        CHECK(fabsf(out.roll_deg - 15.0f) > 0.3f || fabsf(out.pitch_deg + 25.0f) > 0.3f);
        CHECK(compass_set_inertial_calibration(&s, b, sc, gb) == COMPASS_OK);
        CHECK(s.inertial.accel_on == 1u && s.inertial.gyro_on == 1u);
        for (i = 0; i < 50u; i++) {
            CHECK(compass_update(&s, mag, raw, NULL, 30050u + i, &out) == COMPASS_OK);
        }
        printf("inertial calibration: roll %.3f (15), pitch %.3f (-25)\n", (double)out.roll_deg,
               (double)out.pitch_deg);
        CHECK(fabsf(out.roll_deg - 15.0f) < 0.1f && fabsf(out.pitch_deg + 25.0f) < 0.1f);
        /* a raw count at the range limit is saturated whatever the correction makes of it */
        CHECK(compass_update(&s, mag, sat_a, NULL, 30100u, &out) == COMPASS_OK);
        CHECK(out.saturated && out.sample_status == COMPASS_SAMPLE_SATURATED);
        CHECK(compass_set_inertial_calibration(&s, NULL, NULL, NULL) == COMPASS_OK);
        CHECK(s.inertial.accel_on == 0u && s.inertial.gyro_on == 0u);
        CHECK(compass_stop(&s, &bus) == COMPASS_OK);
    }

    /* batch update */
    {
        static int16_t bm[64 * 3], ba[64 * 3];
        static compass_output_t bo[64];
        CHECK(compass_start(&s, NULL) == COMPASS_OK);
        for (i = 0; i < 64u; i++) {
            sample((float)i * 5.0f, 0.0f, 0.0f, hard_iron, &bm[3u * i], &ba[3u * i]);
        }
        CHECK(compass_update_batch(&s, bm, ba, NULL, 0u, 64u, bo) == COMPASS_OK);
        CHECK(bo[7].packet_ready && !bo[6].packet_ready && bo[63].counter == 63u);
        CHECK(compass_update_batch(&s, NULL, ba, NULL, 0u, 1u, bo) == COMPASS_ERR_NULL);
    }

    /* pure helpers and packers */
    {
        uint8_t ijk[3], pkt[16], frame[2 + 18 * 2];
        int16_t flat[3] = {0, 0, 2048}, edge[3] = {2048, 0, 0}, zero[3] = {0, 0, 0};
        int16_t neg[3] = {-32768, -32768, -32768};
        uint16_t hd[8] = {0, 3599, 0xFFF, 3600, 1, 2, 3, 4};
        int16_t rec[18];
        compass_biquad_t c;
        compass_fit_result_t fr;
        CHECK(compass_cell_index(flat, ijk) == COMPASS_OK && ijk[0] == 3 && ijk[1] == 3 &&
              ijk[2] == 6);
        CHECK(compass_cell_index(edge, ijk) == COMPASS_OK && ijk[0] == 6 && ijk[2] == 3);
        CHECK(compass_cell_index(neg, ijk) == COMPASS_OK && ijk[0] < 7 && ijk[1] < 7 && ijk[2] < 7);
        CHECK(compass_cell_index(zero, ijk) == COMPASS_ERR_RANGE);
        CHECK(compass_crc16((const uint8_t *)"123456789", 9u) == 0x29B1u);
        compass_pack_heading_packet(hd, 0x87654321u, pkt);
        CHECK(pkt[0] == 0x00u && pkt[1] == 0x10u);                      /* 0, nibble 1 */
        CHECK(pkt[2] == 0x0Fu && pkt[3] == 0x2Eu);                      /* 3599, nibble 2 */
        CHECK(pkt[6] == 0xFFu && pkt[7] == 0x4Fu);                      /* 3600 -> invalid */
        CHECK(pkt[15] == 0x80u);                                        /* 4, nibble 8 */
        for (i = 0; i < 18u; i++) {
            rec[i] = (int16_t)(i * 1000u) - 9000;
        }
        CHECK(compass_pack_raw_frame(0x1234u, rec, 2u, frame, sizeof(frame)) == sizeof(frame));
        CHECK(frame[0] == 0x34u && frame[1] == 0x12u);
        CHECK(compass_pack_raw_frame(0x1234u, rec, 2u, frame, sizeof(frame) - 1u) == 0u);
        CHECK(compass_pack_raw_frame(0x1234u, rec, 0u, frame, sizeof(frame)) == 0u);
        CHECK(compass_pack_accel_frame(7u, rec, 2u, frame, 16u) == 16u);
        CHECK(compass_pack_accel_frame(7u, rec, 2u, frame, 15u) == 0u);
        CHECK(compass_butterworth(50.0f, 1.0f, &c) == COMPASS_OK);
        CHECK(fabsf(c.b0 + c.b1 + c.b2 + c.a1 + c.a2 - 1.0f) < 1e-5f); /* DC gain 1 */
        CHECK(compass_butterworth(50.0f, 25.0f, &c) == COMPASS_ERR_CUTOFF);
        CHECK(compass_fit_hard_iron(rec, 6u, &fr) == COMPASS_OK && fr.status == COMPASS_FIT_TOO_FEW);
        CHECK(compass_fxos8700_odr_code(0u) == 0xFFu && compass_fxas21002_odr_code(201u) == 0xFFu);
    }

    /* fuzz: random and extreme counts, settings and calibrations; the sanitizers watch */
    {
        static const int16_t extremes[] = {-32768, -32767, -12000, -8192, -8191, -1, 0,
                                           1,      2047,   2048,   8191,  12000, 32767};
        static int16_t fm[256 * 3], fa[256 * 3], fg[256 * 3];
        static compass_output_t fo[256];
        unsigned round, k;
        compass_settings_default(&st);
        CHECK(compass_init(&s, &st) == COMPASS_OK);
        CHECK(compass_start(&s, &bus) == COMPASS_OK);
        for (round = 0; round < 400u; round++) {
            uint32_t mode = (uint32_t)(rnd() * 4.0f);
            for (k = 0; k < 256u * 3u; k++) {
                if (mode == 0u) {
                    fm[k] = extremes[(unsigned)(rnd() * 12.99f)];
                    fa[k] = extremes[(unsigned)(rnd() * 12.99f)];
                    fg[k] = extremes[(unsigned)(rnd() * 12.99f)];
                } else {
                    fm[k] = (int16_t)((int32_t)(rnd() * 65535.0f) - 32768);
                    fa[k] = (int16_t)((int32_t)(rnd() * 4000.0f) - 2000);
                    fg[k] = (int16_t)((int32_t)(rnd() * 65535.0f) - 32768);
                }
            }
            CHECK(compass_update_batch(&s, fm, fa, (round & 1u) ? fg : NULL,
                                       0x7FFFFF00u + round * 256u, 256u, fo) == COMPASS_OK);
            for (k = 0; k < 256u; k++) {
                CHECK(fo[k].heading_decideg <= 3599u || fo[k].heading_decideg == 0xFFFu);
                CHECK(!fo[k].heading_valid ||
                      (fo[k].heading_deg >= 0.0f && fo[k].heading_deg < 360.0f));
                CHECK(fo[k].roll_deg >= -180.0f && fo[k].roll_deg <= 180.0f);
                CHECK(fo[k].pitch_deg >= -90.0f && fo[k].pitch_deg <= 90.0f);
            }
            CHECK(compass_get_diagnostics(&s, &d) == COMPASS_OK);
            CHECK(d.buffer_count <= COMPASS_BUFFER_CAP);
            if (round % 37u == 0u) {
                CHECK(compass_set_rate(&s, (uint16_t)(rnd() * 250.0f), &bus) != COMPASS_ERR_NULL);
                CHECK(compass_set_tilt_mode(&s, (uint8_t)(rnd() * 3.99f), &bus) != COMPASS_ERR_NULL);
                CHECK(compass_set_filter(&s, (uint8_t)(rnd() * 2.0f)) == COMPASS_OK);
            }
            if (round % 53u == 0u) {
                float v[3], w[9];
                for (k = 0; k < 3u; k++) {
                    v[k] = rnd() * 6000.0f - 3000.0f;
                }
                for (k = 0; k < 9u; k++) {
                    w[k] = rnd() * 200.0f - 100.0f;
                }
                (void)compass_set_stored_calibration(&s, v, w);
            }
            if (round % 61u == 0u) {
                compass_fit_result_t fr;
                CHECK(compass_fit_hard_iron(fm, 256u, &fr) == COMPASS_OK);
                CHECK(compass_set_cutoff(&s, rnd() * 300.0f) == COMPASS_OK);
            }
        }
        CHECK(compass_stop(&s, &bus) == COMPASS_OK);
        CHECK(memcmp(bus_regs.fxos, before.fxos, sizeof(before.fxos)) == 0);
        CHECK(memcmp(bus_regs.fxas, before.fxas, sizeof(before.fxas)) == 0);
        printf("fuzz: 102400 random/extreme samples, rate/tilt/filter/calibration changes: ok\n");
    }

    if (failures != 0) {
        printf("smoke: %d check(s) failed\n", failures);
        return 1;
    }
    printf("smoke: all checks passed\n");
    return 0;
}
