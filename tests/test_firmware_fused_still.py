"""The fused orientation (firmware_sim/c/compass_fusion.c) at rest and across a change: the gyro
bias is learned from still samples only, the runtime fit's noise on top of a stored calibration
does not reach the heading, and a hard-iron step is followed in the fused mode too (the
contract of firmware_sim/device/heading_accuracy.py)."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.device import heading_accuracy
from firmware_sim.device.native import FirmwareCompass
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import simulate

RATE_HZ = 50
BACK_WITHIN_S = 45.0  # the contract: back within max(1.5x, +1 deg) no later than this


def _still_rms_deg(
    seed: int, *, runtime_fit: bool, gyro_offset_counts: tuple[int, int, int] = (0, 0, 0)
) -> float:
    """Heading RMS of a still unit (static-flat, 60 s, scored from 10 s) after a 60 s
    figure-eight on the same board, its true calibration stored, fused mode."""
    board = BoardDistortion.for_unit(seed)
    prefix = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=60.0, seed=seed, board=board,
                      noise_ut=0.35).counts()  # fmt: skip
    rec = simulate("static-flat", rate_hz=RATE_HZ, duration_s=60.0, seed=seed + 1000, board=board,
                   noise_ut=0.35)  # fmt: skip
    fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="fused", runtime_fit=runtime_fit)
    fw.set_stored_calibration(board.hard_iron_ut, board.soft_iron_inverse)
    fw.update_batch(prefix.mag, prefix.accel, prefix.gyro)
    fw.start()
    c = rec.counts()
    gyro = (c.gyro.astype(np.int32) + np.asarray(gyro_offset_counts)).astype(np.int16)
    out = fw.update_batch(c.mag, c.accel, gyro)
    err = heading_accuracy.heading_error_deg(np.asarray(out.heading_deg), rec.truth.heading_deg)
    return float(np.sqrt(np.mean(err[10 * RATE_HZ :] ** 2)))


@pytest.mark.parametrize("seed", [1, 2])
def test_the_runtime_fits_noise_on_a_stored_calibration_stays_out_of_the_heading(seed: int) -> None:
    """With the true calibration stored, the runtime fit (which keeps running on top of it)
    finds a residual hard iron that is only its own noise, 0.05-0.1 uT: taken as it is, it cost
    0.3 deg on this still unit (0.39 against 0.08 on seed 1)."""
    with_fit, without = (_still_rms_deg(seed, runtime_fit=on) for on in (True, False))
    print(f"seed {seed}: still heading RMS {with_fit:.3f} with the runtime fit, {without:.3f} off")
    assert with_fit < without + 0.05


def test_a_gyro_bias_is_learned_while_still() -> None:
    """An extra 0.5 deg/s of gyro bias about every axis (8 counts) on a still unit: learned
    within the first seconds, the heading as good as without it (unlearned, at the still gain
    it would turn the heading by about 2 deg)."""
    plain = _still_rms_deg(0, runtime_fit=False)
    biased = _still_rms_deg(0, runtime_fit=False, gyro_offset_counts=(8, -8, 8))
    print(f"still heading RMS {plain:.3f}, with 0.5 deg/s more bias {biased:.3f}")
    assert biased < plain + 0.05
    assert biased < 0.3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_fused_heading_follows_a_9_ut_step(seed: int) -> None:
    """The contract: back within the limit no later than 45 s after the step, and staying there
    (a 10 s window may leave it before: seed 2's does by 0.3 deg on the same run without a step)."""
    r = heading_accuracy.recovery(seed=seed, tilt="fused")
    print(
        f"seed {seed}: RMS over the 40 s before {r.before_rms_deg:.2f} deg, limit "
        f"{r.limit_deg:.2f}, back {r.recovered_after_s:.1f} s after the step, worst after "
        f"{r.worst_rms_after_deg:.1f}"
    )
    assert r.before_rms_deg < 3.0  # the fused level on a figure-eight, not a broken one
    assert r.recovered_after_s <= BACK_WITHIN_S


def _stored_step(runtime_fit: bool) -> tuple[heading_accuracy.Recovery, np.ndarray, np.ndarray]:
    """The contract's step (seed 2, 9 uT at 60 s of a 150 s figure-eight) on the board's true
    calibration from before it, fused: the recovery, the runtime fit's residual hard iron at the
    end and the step as the stored calibration sees it, W^-1 step (uT)."""
    rec = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=150.0, seed=2, noise_ut=0.35,
                   hard_iron_step=(9.0, 60.0))  # fmt: skip
    board = rec.truth.board
    c = rec.counts()
    fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="fused", runtime_fit=runtime_fit)
    fw.set_stored_calibration(board.hard_iron_ut, board.soft_iron_inverse)
    out = fw.update_batch(c.mag, c.accel, c.gyro)
    err = heading_accuracy.heading_error_deg(out.heading_deg, rec.truth.heading_deg)
    r = heading_accuracy.recovery_of(rec.t_s, err, RATE_HZ, 60.0)
    step_seen = board.soft_iron_inverse @ board.hard_iron_step_ut
    return r, np.array(fw.diagnostics().hard_iron_ut), step_seen


def test_the_fused_heading_follows_a_step_on_a_stored_calibration() -> None:
    """The runtime fit on top of the stored calibration takes the step as its residual and the
    heading never leaves the contract's limit: the fused filter rejects the stepped field until
    the change refit hands it the new one (a small refit in between is not handed over, which
    would restart the filter's field reference: the heading then went 13.7 deg off). With the
    runtime fit off the same step throws the heading off for good (a step that matters)."""
    r, residual_ut, step_seen_ut = _stored_step(runtime_fit=True)
    off, _, _ = _stored_step(runtime_fit=False)
    miss_ut = float(np.linalg.norm(residual_ut - step_seen_ut))
    print(f"stored: before {r.before_rms_deg:.2f}, worst after {r.worst_rms_after_deg:.1f}, back "
          f"{r.recovered_after_s:.1f} s after; the residual {miss_ut:.2f} uT off the step; "
          f"runtime fit off: worst after {off.worst_rms_after_deg:.1f}")  # fmt: skip
    assert off.worst_rms_after_deg > off.limit_deg and off.recovered_after_s == np.inf
    assert miss_ut < 1.0  # the runtime fit followed the 9 uT step
    assert r.recovered_after_s <= BACK_WITHIN_S
    assert r.worst_rms_after_deg < r.limit_deg
