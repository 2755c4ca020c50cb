"""The fused orientation mode (firmware_sim/c/compass_fusion.c) through the ctypes module, the
emulated unit over BLE and the `replay` console script: accuracy against the emulator's truth
(bounds the thesis's accelerometer tilt and the gyro-aided tilt fail), saturation, no NaN as a
valid heading, the mode over the control characteristic, the default tilt rule and replay's
one row per input row with its `saturated` column."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from compass_studio.device.link import LinkSpec, open_link
from compass_studio.device.session import StreamConfig, StreamSession
from compass_studio.files.recording import read_heading_csv, write_raw_recording
from firmware_sim.device.native import FirmwareCompass, SampleStatus
from firmware_sim.world.physics import simulate
from protocol.control import TILT_MODE_NAMES, Ctrl, TiltMode, default_tilt
from protocol.scales import (
    GYRO_DPS_PER_COUNT,
    GYRO_RANGE_COUNTS,
    MAG_RANGE_COUNTS,
    MAG_UT_PER_COUNT,
)
from tests.support.cli import raw_from_sim, run_cli

RATE_HZ = 50
SETTLE_S = 3.0


def _heading_errors(scenario: str, tilt: str, *, seed: int = 0, duration_s: float = 60.0):
    """Per-sample heading error (deg) after SETTLE_S with the board's true calibration stored
    and the runtime fit off (the tilt path plus noise), and the valid flags."""
    rec = simulate(
        scenario, rate_hz=float(RATE_HZ), duration_s=duration_s, seed=seed, noise_ut=0.35
    )
    board = rec.truth.board
    compass = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt=tilt, runtime_fit=False)
    compass.set_stored_calibration(board.hard_iron_ut, board.soft_iron_inverse)
    counts = rec.counts()
    out = compass.update_batch(counts.mag, counts.accel, None if tilt == "accel" else counts.gyro)
    skip = int(SETTLE_S * RATE_HZ)
    err = (out.heading_deg[skip:] - rec.truth.heading_deg[skip:] + 180.0) % 360.0 - 180.0
    return err, np.asarray(out.heading_valid[skip:], dtype=bool)


def _rms(scenario: str, tilt: str, **kw: object) -> float:
    err, valid = _heading_errors(scenario, tilt, **kw)  # type: ignore[arg-type]
    assert valid.all(), f"{scenario} {tilt}: {np.count_nonzero(~valid)} samples without heading"
    return float(np.sqrt(np.mean(err**2)))


@pytest.mark.parametrize("scenario", ["static-flat", "turntable"])
def test_fused_still_heading_is_far_under_the_magnetometer_noise(scenario: str) -> None:
    """Still: the instantaneous heading carries the magnetometer's noise (about 1.4 deg RMS at
    Tampere); the fused one averages it."""
    accel, gyro, fused = (_rms(scenario, t) for t in ("accel", "gyro", "fused"))
    print(f"{scenario} heading RMS: accel {accel:.2f}, gyro {gyro:.2f}, fused {fused:.2f} deg")
    assert fused < 0.5 * accel and fused < 0.5 * gyro
    assert fused < 1.0


@pytest.mark.parametrize("scenario", ["figure-eight", "wrist-walk"])
def test_fused_moving_heading_beats_both_old_modes(scenario: str) -> None:
    accel, gyro, fused = (_rms(scenario, t) for t in ("accel", "gyro", "fused"))
    print(f"{scenario} heading RMS: accel {accel:.2f}, gyro {gyro:.2f}, fused {fused:.2f} deg")
    assert fused < 0.8 * gyro and fused < 0.2 * accel
    assert fused < 6.0


def test_fused_rejects_a_passing_magnet() -> None:
    """magnet-approach: a dipole passes; the fused heading rejects the disturbed field (|B|,
    dip and heading against what it learned) and coasts on the gyroscope."""
    accel, fused = _rms("magnet-approach", "accel"), _rms("magnet-approach", "fused")
    print(f"magnet-approach heading RMS: accel {accel:.2f}, fused {fused:.2f} deg")
    assert fused < 0.3 * accel and fused < 3.0


def _static_counts(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """n noise-free samples of a still unit (Tampere-like field, heading 40 deg, tilted), its
    counts and the true heading."""
    rec = simulate(
        "static-flat", rate_hz=float(RATE_HZ), duration_s=n / RATE_HZ, seed=3, noise_ut=0.0
    )
    counts = rec.counts()
    return (
        np.array(counts.mag, copy=True),
        np.array(counts.accel, copy=True),
        np.array(counts.gyro, copy=True),
        float(np.median(rec.truth.heading_deg)),
    )


@pytest.mark.parametrize("mag_saturated_too", [False, True])
def test_a_knock_the_gyro_clips_is_never_reported(mag_saturated_too: bool) -> None:
    n = 40 * RATE_HZ
    mag, accel, gyro, _truth = _static_counts(n)
    rec = simulate("static-flat", rate_hz=float(RATE_HZ), duration_s=1.0, seed=3, noise_ut=0.0)
    board = rec.truth.board
    # a magnetometer axis saturated for 2 s at 20 s; a gyro burst beyond the range at 30 s (a
    # knock: the unit turns 90 deg about z within 0.1 s, more than the gyro can measure)
    mag_sat = slice(20 * RATE_HZ, 22 * RATE_HZ)
    mag[mag_sat, 0] = MAG_RANGE_COUNTS
    gyro_sat = slice(30 * RATE_HZ, 30 * RATE_HZ + 5)
    gyro[gyro_sat, 2] = GYRO_RANGE_COUNTS
    if mag_saturated_too:  # nothing can check the coast during the burst
        mag[gyro_sat, 0] = MAG_RANGE_COUNTS
    compass = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="fused", runtime_fit=False)
    compass.set_stored_calibration(board.hard_iron_ut, board.soft_iron_inverse)
    out = compass.update_batch(mag, accel, gyro)
    valid = np.asarray(out.heading_valid, dtype=bool)
    saturated = np.asarray(out.saturated, dtype=bool)
    heading = np.asarray(out.heading_deg)
    before = float(np.median(heading[15 * RATE_HZ : 20 * RATE_HZ]))
    # every sample flagged exactly where an axis is at its limit
    flagged = np.zeros(n, dtype=bool)
    flagged[mag_sat] = True
    flagged[gyro_sat] = True
    assert np.array_equal(saturated, flagged)
    # the saturated magnetometer: the heading coasts on the gyroscope, valid and unchanged
    assert valid[mag_sat].all()
    assert np.max(np.abs((heading[mag_sat] - before + 180) % 360 - 180)) < 0.5
    # the clipped gyroscope turned the estimate 40 deg a sample while the unit stood still: the
    # magnetometer shows it (or, saturated too, cannot check it), so no heading during the
    # burst and the recovery that follows ...
    assert not valid[gyro_sat].any()
    assert np.all(np.asarray(out.status)[gyro_sat] == SampleStatus.SATURATED)
    invalid_after = np.nonzero(~valid[gyro_sat.stop :])[0]
    assert 0 < invalid_after.size <= 2 * RATE_HZ
    # ... and once valid again it is right (the clipped rotation was not believed)
    back = gyro_sat.stop + int(invalid_after.max()) + 1
    err = (heading[back:] - before + 180) % 360 - 180
    assert valid[back:].all() and np.max(np.abs(err)) < 3.0
    # a valid heading is never NaN and always in [0, 360)
    assert np.all(np.isfinite(heading[valid])) and np.all(
        (heading[valid] >= 0) & (heading[valid] < 360)
    )


_FLAT_FIELD_UT = (14.0, 50.9)  # horizontal, down (Tampere-like)


def _flat_turn(rate_dps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A level unit turning about the vertical at rate_dps (heading rate, one value per sample,
    the mean over the interval before it, as the part's output filter gives): noise-free counts
    mag, accel, gyro (clipped at the range) and the true heading (deg)."""
    heading = 30.0 + np.cumsum(rate_dps) / RATE_HZ
    psi = np.radians(heading)
    h_ut, down_ut = _FLAT_FIELD_UT
    # device frame (x forward, y left, z up): the field of a level unit at heading psi
    field = np.stack([h_ut * np.cos(psi), h_ut * np.sin(psi), np.full_like(psi, -down_ut)], 1)
    mag = np.rint(field / MAG_UT_PER_COUNT).astype(np.int16)
    accel = np.tile(np.array([0, 0, 1024], dtype=np.int16), (rate_dps.size, 1))
    w_z = np.clip(np.rint(-rate_dps / GYRO_DPS_PER_COUNT), -GYRO_RANGE_COUNTS, GYRO_RANGE_COUNTS)
    gyro = np.zeros((rate_dps.size, 3), dtype=np.int16)
    gyro[:, 2] = w_z.astype(np.int16)
    return mag, accel, gyro, heading % 360.0


def _run_flat(rate_dps: np.ndarray):
    mag, accel, gyro, truth = _flat_turn(rate_dps)
    compass = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt="fused", runtime_fit=False)
    compass.set_stored_calibration(np.zeros(3), np.eye(3))
    out = compass.update_batch(mag, accel, gyro)
    err = (np.asarray(out.heading_deg) - truth + 180.0) % 360.0 - 180.0
    clipped = np.any(np.abs(gyro.astype(np.int32)) >= GYRO_RANGE_COUNTS, axis=1)
    return out, err, clipped


def _flick_rate_dps(peak_dps: float, duration_s: float) -> np.ndarray:
    """10 s still, a flick out and back (angle A sin^2(pi x), peak rate pi A / T) as interval
    means, then 5 s still."""
    t = np.arange(1, int((15.0 + duration_s) * RATE_HZ) + 1) / RATE_HZ
    amplitude = peak_dps * duration_s / np.pi
    x = np.clip((t - 10.0) / duration_s, 0.0, 1.0)
    angle = amplitude * np.sin(np.pi * x) ** 2
    return np.diff(np.concatenate([[0.0], angle])) * RATE_HZ


def test_a_clipped_flick_is_coasted_and_reported() -> None:
    """A flick peaking just beyond the range (the clipped samples turn the estimate by a little
    less than the unit turned): the heading is reported through it, the clipped samples flagged
    saturated, and what is reported is right; the recovery pulls it back."""
    out, err, clipped = _run_flat(_flick_rate_dps(2100.0, 0.4))
    valid = np.asarray(out.heading_valid, dtype=bool)
    saturated = np.asarray(out.saturated, dtype=bool)
    first = int(np.argmax(clipped))
    print(f"{clipped.sum()} clipped samples; error through the flick and 1 s after: max "
          f"{np.max(np.abs(err[first - 10 : first + RATE_HZ])):.2f} deg")  # fmt: skip
    assert 1 <= clipped.sum() <= 5
    assert np.array_equal(saturated, clipped)
    assert valid[5 * RATE_HZ :].all()
    assert np.max(np.abs(err[5 * RATE_HZ :])) < 3.0
    assert np.max(np.abs(err[first + RATE_HZ :])) < 0.5


def test_a_clip_longer_than_the_bound_is_withheld() -> None:
    """Just beyond the range for 0.3 s: each sample misses a fraction of a degree, which no
    reference shows yet, but the rotation beyond the range is unmeasured: after 0.1 s of
    clipped samples the heading is withheld until the accelerometer and the magnetometer agree
    again, and then right."""
    rate = np.zeros(20 * RATE_HZ)
    rate[10 * RATE_HZ : int(10.3 * RATE_HZ)] = 2010.0
    out, err, clipped = _run_flat(rate)
    valid = np.asarray(out.heading_valid, dtype=bool)
    first = int(np.argmax(clipped))
    bound = int(0.1 * RATE_HZ)
    assert clipped.sum() == int(0.3 * RATE_HZ)
    assert valid[first : first + bound].all()  # within the bound: coasted and reported
    assert np.max(np.abs(err[first : first + bound])) < 1.0
    assert not valid[first + bound : first + clipped.sum()].any()
    assert np.all(np.asarray(out.status)[first + bound : first + clipped.sum()]
                  == SampleStatus.SATURATED)  # fmt: skip
    back = first + clipped.sum() + int(np.argmax(valid[first + clipped.sum() :]))
    assert back - first < 2 * RATE_HZ
    assert valid[back:].all() and np.max(np.abs(err[back:])) < 3.0


def test_random_and_extreme_counts_never_give_a_nan_valid_heading() -> None:
    rng = np.random.default_rng(5)
    compass = FirmwareCompass(rate_hz=100, filter_on=True, tilt="fused")
    extremes = np.array([-32768, -32767, -12000, -8192, -1, 0, 1, 8191, 12000, 32000, 32767])
    for _round in range(20):
        n = 500
        mag = rng.choice(extremes, (n, 3)) if _round % 2 else rng.integers(-32768, 32767, (n, 3))
        accel = rng.integers(-8192, 8191, (n, 3))
        gyro = rng.integers(-32767, 32767, (n, 3))
        out = compass.update_batch(
            mag.astype(np.int16), accel.astype(np.int16), gyro.astype(np.int16)
        )
        heading = np.asarray(out.heading_deg)[np.asarray(out.heading_valid, dtype=bool)]
        assert np.all(np.isfinite(heading)) and np.all((heading >= 0) & (heading < 360))
        assert np.all(np.isfinite(out.roll_deg)) and np.all(np.isfinite(out.pitch_deg))


def test_the_tilt_modes_are_defined_once_in_protocol() -> None:
    assert TILT_MODE_NAMES == ("accel", "gyro", "fused")
    assert [TiltMode.from_label(n).label for n in TILT_MODE_NAMES] == list(TILT_MODE_NAMES)
    assert default_tilt(gyro_has_data=True) is TiltMode.FUSED
    assert default_tilt(gyro_has_data=False) is TiltMode.ACCEL
    for name in TILT_MODE_NAMES:
        assert FirmwareCompass(tilt=name).tilt == name


async def test_the_fused_mode_round_trips_over_ble() -> None:
    async with (
        open_link(LinkSpec(sim=True, scenario="figure-eight")) as link,
        StreamSession(link, capacity_s=10) as session,
    ):
        await session.connect(timeout_s=5)
        await session.start(StreamConfig(rate_hz=50, raw=True, tilt=TiltMode.FUSED))
        await asyncio.sleep(1.0)
        status = await session.read_status()
        raw = session.raw.latest()
        await session.start(StreamConfig(rate_hz=50, raw=True, tilt=TiltMode.ACCEL))
        await asyncio.sleep(0.5)
        status_accel = await session.read_status()
        await session.stop()
    assert status.ctrl.tilt is TiltMode.FUSED and status.ctrl.value & 0x60 == 0x40
    assert Ctrl.from_value(status.ctrl.value) == status.ctrl
    assert raw.shape[0] > 10 and np.isfinite(raw[-5:, 8:11]).all()  # the gyroscope runs
    assert status_accel.ctrl.tilt is TiltMode.ACCEL


def _recording(tmp_path: Path, name: str, *, gyro: bool, tilt_meta: str | None) -> Path:
    rec = raw_from_sim(simulate("figure-eight", rate_hz=50.0, duration_s=12.0, seed=4), gyro=gyro)
    meta = dict(rec.metadata)
    if tilt_meta is not None:
        meta["tilt"] = tilt_meta
    src = tmp_path / name
    write_raw_recording(src, rec, metadata=meta)
    return src


@pytest.mark.parametrize(
    ("gyro", "tilt_meta", "want"),
    [
        (True, None, "fused"),
        (False, None, "accel"),
        (True, "GYRO", "gyro"),
        (True, "accel", "accel"),
    ],
)
def test_replay_default_tilt_rule(
    tmp_path: Path, gyro: bool, tilt_meta: str | None, want: str
) -> None:
    src = _recording(tmp_path, "in.csv", gyro=gyro, tilt_meta=tilt_meta)
    out = tmp_path / "out.csv"
    proc, _ = run_cli("replay", src, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert read_heading_csv(out).metadata["tilt"] == want


def test_replay_fused_needs_gyro_columns(tmp_path: Path) -> None:
    src = _recording(tmp_path, "in.csv", gyro=False, tilt_meta=None)
    proc, _ = run_cli("replay", src, "--out", tmp_path / "out.csv", "--tilt", "fused")
    assert proc.returncode == 2
    assert "--tilt fused needs gyroscope columns" in proc.stderr
    assert not (tmp_path / "out.csv").exists()


def test_replay_fused_writes_one_row_per_input_row_with_saturated(tmp_path: Path) -> None:
    rec = raw_from_sim(simulate("figure-eight", rate_hz=50.0, duration_s=20.0, seed=4))
    rec.accel_mps2[300:310, 2] = 200.0  # a shock beyond 8 g: saturated, the row stays
    src = tmp_path / "in.csv"
    write_raw_recording(src, rec)
    out = tmp_path / "out.csv"
    proc, _ = run_cli("replay", src, "--out", out, "--tilt", "fused")
    assert proc.returncode == 0, proc.stderr
    table = read_heading_csv(out)
    assert np.array_equal(table.t_s, np.round(rec.t_s, 6))
    saturated = np.array([int(v) for v in table.extra["saturated"]])
    assert set(saturated.tolist()) <= {0, 1}
    assert np.array_equal(np.nonzero(saturated)[0], np.arange(300, 310))
    valid = np.isfinite(table.heading_deg)
    assert valid[-200:].all()  # calibrated by then
    assert np.all((table.heading_deg[valid] >= 0) & (table.heading_deg[valid] < 360))


def test_stream_defaults_to_fused_and_replay_follows_its_metadata(tmp_path: Path) -> None:
    """A live unit has a gyroscope: `stream` asks for the fused orientation by default; the raw
    recording carries the gyro axes and `# tilt: fused`, which `replay`'s default then reads."""
    raw = tmp_path / "raw.csv"
    proc, _ = run_cli(
        "stream", "--sim", "--rate", "50", "--mode", "raw", "--duration", "4", "--out", raw
    )
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "replay.csv"
    proc, _ = run_cli("replay", raw, "--out", out, "--calibration", "none")
    assert proc.returncode == 0, proc.stderr
    head = raw.read_text().splitlines()
    assert "# tilt: fused" in head
    assert read_heading_csv(out).metadata["tilt"] == "fused"
    header = next(line for line in head if line.startswith("t_s,")).split(",")
    rows = [line.split(",") for line in head if line[:1].isdigit()]
    assert len(rows) > 100
    assert all(r[header.index("gx_radps")] != "" for r in rows[20:])  # the gyroscope runs
