"""A tray of emulated units: K units with consecutive serials, each its own board and motion.

Owns `unit_seed()` and `batch_units()`, the one place that decides how the
units of a batch differ: unit i (serial FIRST_SERIAL + i) gets seed `seed + i`, and the seed
draws both its board (`BoardDistortion.for_unit`: hard and soft iron, radio interference, gyro
bias) and its motion's random parameters (`scenarios.make_scenario`) and noise, so no two units
of a batch calibrate alike and the same (seed, K) gives the same tray again. Used by
`python -m firmware_sim serve --units K` and by the studio's in-process `--sim --units K`.
Pure (builds objects; the units run wherever they are hosted).
"""

from __future__ import annotations

from pathlib import Path

from firmware_sim import FIRST_SERIAL
from firmware_sim.device.nvm import nvm_file_name
from firmware_sim.device.unit import EmulatedUnit

__all__ = ["FIRST_SERIAL", "batch_units", "unit_seed"]


def unit_seed(seed: int, index: int) -> int:
    """The seed of unit `index` (0-based) of a tray whose first unit has `seed`."""
    return seed + index


def batch_units(
    count: int,
    *,
    scenario: str,
    seed: int = 0,
    nvm_dir: Path | None = None,
    first_serial: int = FIRST_SERIAL,
    hard_iron_step: tuple[float, float] | None = None,
    accel_errors: bool = False,
) -> list[EmulatedUnit]:
    """`count` units, serials from `first_serial`, each with its own seeded board and motion.

    `nvm_dir`: where each keeps its NVM file (`unit-SSSSSSSS.nvm`); None = in memory.
    `hard_iron_step` (UT, S): every unit's hard iron changes by UT uT at S s (seeded direction).
    `accel_errors`: every unit's accelerometer has its seeded bias, scale and cross-axis errors
    (`BoardDistortion.with_accel_errors`)."""
    if count < 1:
        raise ValueError(f"a tray holds at least one unit, not {count}")
    units = []
    for index in range(count):
        serial = first_serial + index
        nvm_path = None if nvm_dir is None else nvm_dir / nvm_file_name(serial)
        units.append(
            EmulatedUnit(
                serial=serial,
                scenario=scenario,
                seed=unit_seed(seed, index),
                nvm_path=nvm_path,
                hard_iron_step=hard_iron_step,
                accel_errors=accel_errors,
            )
        )
    return units
