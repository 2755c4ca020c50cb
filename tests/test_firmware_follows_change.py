"""The runtime hard-iron fit follows a change of the board's hard iron (a step mid-run), with and
without a stored calibration, and a disturbance that passes does not move it."""

from __future__ import annotations

import numpy as np
import pytest

from compass_studio.files.recording import RawRecording
from compass_studio.jobs.replay_engine import StoredCalibration, replay
from firmware_sim.device import heading_accuracy as mc
from firmware_sim.device.native import FirmwareCompass
from firmware_sim.world.physics import simulate

STEP_UT, STEP_S, DURATION_S, RATE_HZ = 9.0, 60.0, 150.0, 50
BACK_WITHIN_S = 45.0  # the contract: back within max(1.5x, +1 deg) no later than this


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_runtime_fit_follows_a_9_ut_step(seed: int) -> None:
    r = mc.recovery(seed=seed, step_ut=STEP_UT, step_s=STEP_S, duration_s=DURATION_S)
    print(
        f"seed {seed}: RMS over the 40 s before {r.before_rms_deg:.2f} deg, limit "
        f"{r.limit_deg:.2f}, back {r.recovered_after_s:.1f} s after the step, worst after "
        f"{r.worst_rms_after_deg:.1f}"
    )
    assert r.worst_rms_after_deg > r.limit_deg  # the step did throw the heading off
    assert r.recovered_after_s <= BACK_WITHIN_S  # ... and it came back, to stay (to 90 s after)


def test_stored_calibration_does_not_freeze_the_offset() -> None:
    r = mc.recovery(seed=1, step_ut=STEP_UT, step_s=STEP_S, duration_s=DURATION_S, stored=True)
    print(f"stored: before {r.before_rms_deg:.2f}, back {r.recovered_after_s:.1f} s after")
    assert r.worst_rms_after_deg > r.limit_deg
    assert r.recovered_after_s <= BACK_WITHIN_S


def test_replay_with_a_calibration_file_follows_the_step() -> None:
    rec = simulate(
        "figure-eight", rate_hz=RATE_HZ, duration_s=DURATION_S, seed=2, noise_ut=0.35,
        hard_iron_step=(STEP_UT, STEP_S),
    )  # fmt: skip
    raw = RawRecording(
        t_s=rec.t_s, accel_mps2=rec.accel_mps2, gyro_radps=rec.gyro_radps, mag_ut=rec.mag_ut,
        metadata={"rate": str(RATE_HZ)},
    )  # fmt: skip
    board = rec.truth.board
    stored = StoredCalibration.from_arrays(board.hard_iron_ut, board.soft_iron_inverse)
    out = replay(raw, filter_on=True, tilt="gyro", calibration=stored)
    assert len(out) == len(raw)  # one row per input row
    err = mc.heading_error_deg(out.heading_deg, rec.truth.heading_deg)
    r = mc.recovery_of(rec.t_s, err, RATE_HZ, STEP_S)
    print(f"replay --calibration: before {r.before_rms_deg:.2f}, back {r.recovered_after_s:.1f} s")
    assert r.worst_rms_after_deg > r.limit_deg
    assert r.recovered_after_s <= BACK_WITHIN_S


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_after_a_change_the_fit_keeps_up_as_the_buffer_refills(seed: int) -> None:
    """The change refit empties the cells of the old hard iron; until the buffer holds as many
    cells again, each fit of the new cells replaces the one in use (before: a fit on 8 or more
    cells more was needed, the fit in use lagged 11-14 cells behind the buffer)."""
    rec = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=DURATION_S, seed=seed,
                   noise_ut=0.35, hard_iron_step=(STEP_UT, STEP_S))  # fmt: skip
    c = rec.counts()
    fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="gyro")
    rows = []
    for k in range(0, len(rec), RATE_HZ // 2):
        sl = slice(k, k + RATE_HZ // 2)
        fw.update_batch(c.mag[sl], c.accel[sl], c.gyro[sl])
        d = fw.diagnostics()
        rows.append((d.buffer_count, d.fit_samples))
    counts = np.array(rows)
    drops = np.flatnonzero(np.diff(counts[:, 0]) < -20)
    assert drops.size == 1  # one change refit, the old cells emptied
    full = counts[drops[0], 0]
    refill = counts[drops[0] + 1 :]
    refill = refill[refill[:, 0] <= full]
    lag = refill[:, 0] - refill[:, 1]
    print(f"buffer {full} -> {refill[0, 0]} cells at the change refit; over the refill the fit in "
          f"use is at most {lag.max()} cells behind the buffer")  # fmt: skip
    assert refill[-1, 0] == full  # it did refill
    assert lag.max() < 8


def test_a_passing_magnet_does_not_move_the_fit() -> None:
    """Calibrated on a figure-eight, then lying still while a magnet passes at 8 cm for 12 s:
    the cell it lies in goes off the fit and back; no refit is accepted, the hard iron stays."""
    cal = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=60.0, seed=4, noise_ut=0.35)
    still = simulate("magnet-approach", rate_hz=RATE_HZ, duration_s=40.0, seed=4, noise_ut=0.35)
    fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="gyro")
    c = cal.counts()
    fw.update_batch(c.mag, c.accel, c.gyro)
    before = fw.diagnostics()
    assert before.fits_accepted >= 1
    s = still.counts()
    fw.update_batch(s.mag, s.accel, s.gyro)
    after = fw.diagnostics()
    print(f"fits accepted {before.fits_accepted} -> {after.fits_accepted}")
    assert np.any(still.truth.magnet_active)
    assert after.fits_accepted == before.fits_accepted
    np.testing.assert_array_equal(after.hard_iron_ut, before.hard_iron_ut)


def test_no_step_no_change_refits_that_move_the_heading() -> None:
    """Without a change, the marks stay few: the fit in use after the buffer is full stays
    within 0.5 uT of where it was (seed 5, 150 s)."""
    rec = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=DURATION_S, seed=5, noise_ut=0.35)
    c = rec.counts()
    fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="gyro")
    hard_iron = []
    for k in range(0, len(rec), RATE_HZ * 10):
        sl = slice(k, k + RATE_HZ * 10)
        fw.update_batch(c.mag[sl], c.accel[sl], c.gyro[sl])
        hard_iron.append(fw.diagnostics().hard_iron_ut)
    late = np.array(hard_iron[6:])  # from 70 s on
    spread = np.linalg.norm(late - late.mean(axis=0), axis=1).max()
    print(f"hard iron from 70 s on within {spread:.3f} uT of its mean")
    assert spread < 0.5
