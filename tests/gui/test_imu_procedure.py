"""The six-position procedure's live state (Qt-free): faces counted only after a still hold on
them, moves and half-way tilts named, the face asked for next, the sample cap; and the
panel's pure helpers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from compass_studio.calibration.inertial import AccelCalibration, GyroCalibration
from compass_studio.calibration.model import Verdict
from compass_studio.gui.imu_calibration import save_paths
from compass_studio.gui.imu_panel import accel_rows, face_label, gyro_rows
from compass_studio.gui.imu_procedure import (
    FACE_ORDER,
    HOLD_NEEDED_S,
    MAX_PROCEDURE_S,
    ImuProcedure,
)
from firmware_sim.world.physics import simulate

RATE_HZ = 50.0
G = 9.80665


def _feed(proc: ImuProcedure, t: np.ndarray, a: np.ndarray, g: np.ndarray, step: int = 5) -> None:
    for i in range(0, len(t), step):  # 0.1 s chunks at 50 Hz, as the controller's feed
        proc.feed(t[i : i + step], a[i : i + step], g[i : i + step])


def _still(face: str, seconds: float, t0: float = 0.0, seed: int = 1) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    n = round(seconds * RATE_HZ)
    t = t0 + np.arange(n) / RATE_HZ
    up = np.zeros(3)
    up["XYZ".index(face[1])] = G if face[0] == "+" else -G
    a = up + rng.normal(0.0, 0.01, (n, 3))
    g = rng.normal(0.0, 0.003, (n, 3))
    return t, a, g


def test_six_face_motion_marks_every_face_in_its_order() -> None:
    rec = simulate("six-face", rate_hz=RATE_HZ, duration_s=37.0, seed=3)
    proc = ImuProcedure()
    assert proc.view().next_face == FACE_ORDER[0] and not proc.view().started
    proc.feed(rec.t_s[:10], rec.accel_mps2[:10], rec.gyro_radps[:10])
    assert proc.view().samples == 0  # not started: nothing kept
    proc.start()
    seen_moving = False
    for i in range(0, len(rec.t_s), 5):
        proc.feed(rec.t_s[i : i + 5], rec.accel_mps2[i : i + 5], rec.gyro_radps[i : i + 5])
        view = proc.view()
        seen_moving = seen_moving or view.motion.startswith("moving")
        if not view.still:
            assert view.hold_s == 0.0
    view = proc.view()
    assert view.complete and view.next_face is None
    assert set(view.done) == set(FACE_ORDER)
    assert seen_moving and view.gyro_measured
    assert view.samples == len(rec.t_s)
    t, a, g = proc.arrays()
    assert np.array_equal(t, rec.t_s) and np.array_equal(a, rec.accel_mps2)
    assert np.array_equal(g, rec.gyro_radps)


def test_a_short_hold_does_not_count_and_the_face_it_lies_on_is_asked_for() -> None:
    proc = ImuProcedure()
    proc.start()
    _feed(proc, *_still("-X", HOLD_NEEDED_S - 1.0))
    view = proc.view()
    assert view.still and view.current_face == "-X" and view.done == ()
    assert view.next_face == "-X"  # the face it lies on, not the first of the order
    assert 0.5 < view.hold_s < HOLD_NEEDED_S
    _feed(proc, *_still("-X", 2.0, t0=HOLD_NEEDED_S - 1.0, seed=2))
    assert proc.view().done == ("-X",)
    assert proc.view().next_face == FACE_ORDER[0]  # done: back to the order


def test_shaking_and_half_way_tilts_are_named_and_never_count() -> None:
    proc = ImuProcedure()
    proc.start()
    t, a, g = _still("+Z", 5.0)
    shaken = a + np.sin(2 * math.pi * 3 * t)[:, None] * 0.5
    _feed(proc, t, shaken, g)
    view = proc.view()
    assert not view.still and "accelerometer varies" in view.motion and view.done == ()
    t2, a2, g2 = _still("+Z", 5.0, t0=5.0)
    tilt = math.radians(35.0)  # between +Z and +X
    a2 = np.column_stack([G * math.sin(tilt) + 0 * t2, 0 * t2, G * math.cos(tilt) + 0 * t2])
    _feed(proc, t2, a2, g2)
    view = proc.view()
    assert not view.still and "between faces" in view.motion and view.done == ()
    t3, a3, g3 = _still("+Z", 5.0, t0=10.0)
    g3 = g3 + np.array([0.0, 0.0, 0.3])  # turning about Z while flat
    g3[::2] -= np.array([0.0, 0.0, 0.3])
    _feed(proc, t3, a3, g3)
    assert "turning" in proc.view().motion and proc.view().done == ()


def test_without_a_gyroscope_holds_count_by_the_accelerometer() -> None:
    proc = ImuProcedure()
    proc.start()
    t, a, _ = _still("+Y", 4.0)
    _feed(proc, t, a, np.full_like(a, np.nan))
    view = proc.view()
    assert view.done == ("+Y",) and not view.gyro_measured


def test_the_procedure_keeps_at_most_its_cap_then_says_so() -> None:
    proc = ImuProcedure()
    proc.start()
    t, a, g = _still("+Z", 2.0)
    proc.feed(t, a, g)
    proc.feed(t + MAX_PROCEDURE_S + 10.0, a, g)
    view = proc.view()
    assert view.full and view.samples == len(t)
    proc.start()
    assert proc.view().samples == 0 and not proc.view().full and proc.view().started
    proc.stop()
    assert not proc.view().started


def test_panel_helpers() -> None:
    assert face_label("+Z") == ("+Z up", "lay it on its −Z side, +Z axis pointing up")
    assert face_label("-X")[0] == "−X up"
    accel = AccelCalibration(
        Verdict.GOOD,
        (0.1, -0.2, 0.0),
        ((1.01, 0.002, 0.0), (0.002, 0.99, 0.0), (0.0, 0.0, 1.0)),
        0.004,
        6,
        tuple(FACE_ORDER),
        6,
        7,
    )
    rows = dict(accel_rows(accel))
    assert rows["bias (m/s²)"] == "+0.1000  -0.2000  +0.0000"
    assert rows["positions seen"].startswith("6 of 6")
    gyro = GyroCalibration(Verdict.REFUSED, (0.0, 0.0, 0.0), (math.nan,) * 3, 0.2)
    assert dict(gyro_rows(gyro))["noise (mrad/s)"] == "–  –  –"


@pytest.mark.parametrize(
    ("name", "accel", "gyro"),
    [
        ("imu.json", "imu-accel.json", "imu-gyro.json"),
        ("unit", "unit-accel.json", "unit-gyro.json"),
    ],
)
def test_save_paths(name: str, accel: str, gyro: str) -> None:
    a, g = save_paths(Path("/x") / name)
    assert (a.name, g.name) == (accel, gyro)


def test_per_sensor_writer_writes_accel_then_gyro_and_stops_at_a_failure() -> None:
    import asyncio
    from dataclasses import replace
    from types import SimpleNamespace

    from compass_studio.gui.imu_calibration import ImuResult, per_sensor_writer

    accel = AccelCalibration(
        Verdict.GOOD, (0.0,) * 3, ((1.0, 0.0, 0.0),) * 3, 0.0, 6, tuple(FACE_ORDER), 6, 7
    )
    gyro = GyroCalibration(Verdict.GOOD, (0.001,) * 3, (0.004,) * 3, 20.0)
    result = ImuResult(accel, gyro, "", 100, 10.0, G, "test", 1, "1.0.0", None)
    written: list[object] = []
    answers = [True, True]

    async def write_one(client: object, cal: object) -> SimpleNamespace:
        written.append(cal)
        return SimpleNamespace(ok=answers[len(written) - 1], summary=lambda: "done")

    writer = per_sensor_writer(write_one, lambda: "client")
    answer = asyncio.run(writer(result))
    assert written == [accel, gyro] and answer.ok and str(answer) == "accel: done; gyro: done"
    written.clear()
    answers[0] = False
    answer = asyncio.run(writer(result))
    assert written == [accel] and not answer.ok  # the gyroscope's is not tried
    written.clear()
    answers[0] = True
    answer = asyncio.run(writer(replace(result, gyro=None)))
    assert written == [accel] and answer.ok
