/*
 * compass_driver.c - register save/configure/restore of the FXOS8700CQ and FXAS21002C through
 * the caller's compass_bus_t (docs/algorithm.md §9), and the ODR code tables. The only module
 * that calls the bus; its state is the caller-owned compass_driver_t (one const table here).
 */
#include "compass_driver.h"

#ifdef USE_COMPASS

#include <string.h>

static const uint8_t saved_register_table[COMPASS_SAVED_REGISTER_COUNT][2] =
    COMPASS_SAVED_REGISTERS_INIT;

compass_status_t compass_saved_register(size_t i, uint8_t *device_addr7, uint8_t *reg)
{
    if (device_addr7 == NULL || reg == NULL) {
        return COMPASS_ERR_NULL;
    }
    if (i >= COMPASS_SAVED_REGISTER_COUNT) {
        return COMPASS_ERR_RANGE;
    }
    *device_addr7 = saved_register_table[i][0];
    *reg = saved_register_table[i][1];
    return COMPASS_OK;
}

/* ---- ODR codes ------------------------------------------------------------------------------- */

/* One ODR step: rates up to max_rate_hz use the sensor's ODR code `code`. */
typedef struct {
    uint16_t max_rate_hz;
    uint8_t code;
} odr_step_t;

/* The code of the first step whose max_rate_hz is >= rate_hz (steps in ascending rate), else
 * `fastest` (the slowest ODR at or above the sample rate); 0xFF for a rate out of range. */
static uint8_t odr_code(uint16_t rate_hz, const odr_step_t *steps, size_t n, uint8_t fastest)
{
    size_t i;
    if (rate_hz < COMPASS_RATE_MIN_HZ || rate_hz > COMPASS_RATE_MAX_HZ) {
        return 0xFFu;
    }
    for (i = 0; i < n; i++) {
        if (rate_hz <= steps[i].max_rate_hz) {
            return steps[i].code;
        }
    }
    return fastest;
}

uint8_t compass_fxos8700_odr_code(uint16_t rate_hz)
{
    /* Hybrid mode ODR per code 0..7: 400, 200, 100, 50, 25, 6.25, 3.125, 0.78 Hz. */
    static const odr_step_t steps[] = {{3u, 6u}, {6u, 5u}, {25u, 4u}, {50u, 3u}, {100u, 2u}};
    return odr_code(rate_hz, steps, sizeof(steps) / sizeof(steps[0]), 1u);
}

uint8_t compass_fxas21002_odr_code(uint16_t rate_hz)
{
    /* ODR per code 0..6: 800, 400, 200, 100, 50, 25, 12.5 Hz. */
    static const odr_step_t steps[] = {{12u, 6u}, {25u, 5u}, {50u, 4u}, {100u, 3u}};
    return odr_code(rate_hz, steps, sizeof(steps) / sizeof(steps[0]), 2u);
}

/* ---- bus access ------------------------------------------------------------------------------ */

static int bus_usable(const compass_bus_t *bus)
{
    return bus != NULL && bus->read != NULL && bus->write != NULL;
}

static void bus_write(const compass_bus_t *bus, uint8_t dev, uint8_t reg, uint8_t value)
{
    bus->write(bus->ctx, dev, reg, value);
}

static uint8_t saved_value(const compass_driver_t *d, uint8_t dev, uint8_t reg)
{
    size_t i;
    for (i = 0; i < COMPASS_SAVED_REGISTER_COUNT; i++) {
        if (saved_register_table[i][0] == dev && saved_register_table[i][1] == reg) {
            return d->saved_regs[i];
        }
    }
    return 0u; /* not reached: only table registers are asked for */
}

static void gyro_configure(compass_driver_t *d, const compass_bus_t *bus, uint16_t rate_hz)
{
    uint8_t odr = compass_fxas21002_odr_code(rate_hz);
    bus_write(bus, COMPASS_FXAS21002_ADDR, COMPASS_FXAS21002_CTRL_REG1, COMPASS_FXAS21002_STANDBY);
    bus_write(bus, COMPASS_FXAS21002_ADDR, COMPASS_FXAS21002_CTRL_REG0,
              COMPASS_FXAS21002_CTRL_REG0_VALUE);
    bus_write(bus, COMPASS_FXAS21002_ADDR, COMPASS_FXAS21002_CTRL_REG1,
              (uint8_t)((odr << COMPASS_FXAS21002_ODR_SHIFT) | COMPASS_FXAS21002_CTRL_REG1_ACTIVE));
    d->gyro_configured = 1;
}

static void gyro_restore(compass_driver_t *d, const compass_bus_t *bus)
{
    const uint8_t dev = COMPASS_FXAS21002_ADDR;
    bus_write(bus, dev, COMPASS_FXAS21002_CTRL_REG1, COMPASS_FXAS21002_STANDBY);
    bus_write(bus, dev, COMPASS_FXAS21002_CTRL_REG0,
              saved_value(d, dev, COMPASS_FXAS21002_CTRL_REG0));
    bus_write(bus, dev, COMPASS_FXAS21002_CTRL_REG2,
              saved_value(d, dev, COMPASS_FXAS21002_CTRL_REG2));
    bus_write(bus, dev, COMPASS_FXAS21002_CTRL_REG3,
              saved_value(d, dev, COMPASS_FXAS21002_CTRL_REG3));
    bus_write(bus, dev, COMPASS_FXAS21002_CTRL_REG1,
              saved_value(d, dev, COMPASS_FXAS21002_CTRL_REG1));
    d->gyro_configured = 0;
}

/* ---- lifecycle ------------------------------------------------------------------------------- */

void compass_driver_init(compass_driver_t *d)
{
    memset(d, 0, sizeof(*d));
}

void compass_driver_start(compass_driver_t *d, const compass_bus_t *bus, uint16_t rate_hz,
                          int gyro_on)
{
    const uint8_t dev = COMPASS_FXOS8700_ADDR;
    size_t i;
    d->regs_saved = 0;
    d->gyro_configured = 0;
    if (!bus_usable(bus)) {
        return;
    }
    for (i = 0; i < COMPASS_SAVED_REGISTER_COUNT; i++) {
        d->saved_regs[i] =
            bus->read(bus->ctx, saved_register_table[i][0], saved_register_table[i][1]);
    }
    d->regs_saved = 1;
    bus_write(bus, dev, COMPASS_FXOS8700_CTRL_REG1, COMPASS_FXOS8700_STANDBY);
    bus_write(bus, dev, COMPASS_FXOS8700_XYZ_DATA_CFG, COMPASS_FXOS8700_XYZ_DATA_CFG_VALUE);
    bus_write(bus, dev, COMPASS_FXOS8700_M_CTRL_REG1, COMPASS_FXOS8700_M_CTRL_REG1_VALUE);
    bus_write(bus, dev, COMPASS_FXOS8700_M_CTRL_REG2, COMPASS_FXOS8700_M_CTRL_REG2_VALUE);
    bus_write(bus, dev, COMPASS_FXOS8700_CTRL_REG2, COMPASS_FXOS8700_CTRL_REG2_VALUE);
    bus_write(bus, dev, COMPASS_FXOS8700_CTRL_REG1,
              (uint8_t)((compass_fxos8700_odr_code(rate_hz) << COMPASS_FXOS8700_ODR_SHIFT) |
                        COMPASS_FXOS8700_CTRL_REG1_ACTIVE));
    if (gyro_on) {
        gyro_configure(d, bus, rate_hz);
    }
}

void compass_driver_stop(compass_driver_t *d, const compass_bus_t *bus)
{
    static const uint8_t fxos_order[] = {
        COMPASS_FXOS8700_XYZ_DATA_CFG, COMPASS_FXOS8700_CTRL_REG2,   COMPASS_FXOS8700_CTRL_REG3,
        COMPASS_FXOS8700_CTRL_REG4,    COMPASS_FXOS8700_CTRL_REG5,   COMPASS_FXOS8700_M_CTRL_REG1,
        COMPASS_FXOS8700_M_CTRL_REG2,  COMPASS_FXOS8700_M_CTRL_REG3,
    };
    const uint8_t dev = COMPASS_FXOS8700_ADDR;
    size_t i;
    if (d->regs_saved && bus_usable(bus)) {
        if (d->gyro_configured) {
            gyro_restore(d, bus);
        }
        bus_write(bus, dev, COMPASS_FXOS8700_CTRL_REG1, COMPASS_FXOS8700_STANDBY);
        for (i = 0; i < sizeof(fxos_order); i++) {
            bus_write(bus, dev, fxos_order[i], saved_value(d, dev, fxos_order[i]));
        }
        bus_write(bus, dev, COMPASS_FXOS8700_CTRL_REG1,
                  saved_value(d, dev, COMPASS_FXOS8700_CTRL_REG1));
    }
    d->regs_saved = 0;
    d->gyro_configured = 0;
}

void compass_driver_set_gyro(compass_driver_t *d, const compass_bus_t *bus, uint16_t rate_hz,
                             int on)
{
    if (!d->regs_saved || !bus_usable(bus)) {
        return;
    }
    if (on) {
        gyro_configure(d, bus, rate_hz);
    } else if (d->gyro_configured) {
        gyro_restore(d, bus);
    }
}

#else  /* !USE_COMPASS */
typedef int compass_driver_is_empty_without_use_compass;
#endif /* USE_COMPASS */
