"""Accelerometer and gyroscope calibration from still holds, on synthetic recordings with known
errors: a six-position procedure, free rotation with pauses, and too few faces."""

from __future__ import annotations

import numpy as np
import pytest

from compass_studio.calibration.inertial import calibrate_accel, calibrate_gyro, find_holds
from compass_studio.calibration.model import Verdict
from protocol import STANDARD_GRAVITY_MPS2 as G

RATE_HZ = 100.0
S_TRUE = np.array([[1.03, 0.008, -0.006], [0.008, 0.975, 0.01], [-0.006, 0.01, 1.012]])
B_TRUE = np.array([0.21, -0.14, 0.33])
GYRO_BIAS = np.array([0.004, -0.0025, 0.0031])
SIX_FACES = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1.0]])


def _recording(
    ups: np.ndarray, hold_s: float, seed: int, move_s: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hold each 'up' direction (device frame) for hold_s, turning between them in move_s."""
    rng = np.random.default_rng(seed)
    parts_up, parts_w = [], []
    n_hold, n_move = int(hold_s * RATE_HZ), int(move_s * RATE_HZ)
    for k, up in enumerate(ups):
        up = up / np.linalg.norm(up)
        parts_up.append(np.tile(up, (n_hold, 1)))
        parts_w.append(np.zeros((n_hold, 3)))
        if k + 1 < len(ups):
            nxt = ups[k + 1] / np.linalg.norm(ups[k + 1])
            s = np.linspace(0.0, 1.0, n_move)[:, None]
            path = (1 - s) * up + s * nxt
            parts_up.append(path / np.linalg.norm(path, axis=1, keepdims=True))
            axis = np.cross(up, nxt)
            angle = float(np.arccos(np.clip(up @ nxt, -1, 1)))
            rate = axis / max(np.linalg.norm(axis), 1e-9) * angle / move_s
            parts_w.append(np.tile(rate, (n_move, 1)))
    up = np.concatenate(parts_up)
    w = np.concatenate(parts_w)
    t = np.arange(len(up)) / RATE_HZ
    true_accel = (
        G * up + rng.normal(scale=0.3, size=up.shape) * (np.linalg.norm(w, axis=1) > 0)[:, None]
    )
    raw = true_accel @ np.linalg.inv(S_TRUE).T + B_TRUE + rng.normal(scale=0.012, size=up.shape)
    gyro = w + GYRO_BIAS + rng.normal(scale=0.0045, size=up.shape)
    return t, raw, gyro


def test_six_positions_give_bias_and_scale_and_the_gyro_bias() -> None:
    t, accel, gyro = _recording(SIX_FACES, hold_s=4.0, seed=1)
    holds = find_holds(t, accel, gyro)
    cal = calibrate_accel(t, accel, gyro)
    print(f"\nsix positions: {len(holds)} holds, {cal}")
    assert len(holds) == 6
    assert cal.positions_seen == 6 and cal.model == 7
    assert cal.verdict is Verdict.GOOD
    assert np.abs(np.array(cal.bias_mps2) - B_TRUE).max() < 0.02
    # the diagonal model recovers the scale factors; cross-axis terms need more directions
    assert np.abs(np.diag(cal.scale) - np.diag(S_TRUE)).max() < 0.003
    corrected = cal.apply(accel[holds[0].start : holds[0].stop]).mean(axis=0)
    assert np.linalg.norm(corrected) == pytest.approx(G, abs=0.02)
    gyro_cal = calibrate_gyro(t, accel, gyro)
    print(f"gyro: {gyro_cal}")
    assert gyro_cal.verdict is Verdict.GOOD and gyro_cal.still_s > 20.0
    assert np.abs(np.array(gyro_cal.bias_radps) - GYRO_BIAS).max() < 3e-4
    assert np.array(gyro_cal.noise_radps) == pytest.approx(0.0045, rel=0.15)


def test_free_rotation_with_pauses_fits_the_cross_axis_terms() -> None:
    rng = np.random.default_rng(4)
    ups = rng.normal(size=(24, 3))
    t, accel, gyro = _recording(ups, hold_s=2.0, seed=2)
    cal = calibrate_accel(t, accel, gyro)
    print(f"\nfree rotation: {cal}")
    assert cal.model == 10
    assert cal.verdict in (Verdict.GOOD, Verdict.ACCEPTABLE)
    assert np.abs(np.array(cal.bias_mps2) - B_TRUE).max() < 0.03
    assert np.abs(np.array(cal.scale) - S_TRUE).max() < 0.004


def test_too_few_faces_or_no_stillness_are_refused_with_a_reason() -> None:
    t, accel, gyro = _recording(SIX_FACES[:4], hold_s=3.0, seed=3)
    cal = calibrate_accel(t, accel, gyro)
    assert cal.verdict is Verdict.REFUSED and cal.positions_seen == 4
    assert "missing -Y, -Z" in cal.reasons[0]
    moving = calibrate_gyro(t[:50], accel[:50] + np.linspace(0, 5, 50)[:, None], gyro[:50])
    assert moving.verdict is Verdict.REFUSED and "still" in moving.reasons[0]
    with pytest.raises(ValueError, match="same number of rows"):
        find_holds(t, accel[:-1], gyro)
