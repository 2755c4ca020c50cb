"""Sensor physics of the emulated unit: frames, WMM field, scenarios, board, quantisation."""

from __future__ import annotations

import time

import numpy as np
import pytest

from firmware_sim.device.native import FirmwareCompass, fxas21002_odr_code
from firmware_sim.world.board import BoardDistortion, radio_duty
from firmware_sim.world.physics import (
    SCENARIOS,
    TAMPERE,
    Location,
    Simulator,
    earth_field,
    gyro_odr_hz,
    simulate,
    to_counts,
    wmm_model,
)
from firmware_sim.world.scenarios import (
    MAGNET_PASS_END_S,
    MAGNET_PASS_START_S,
    TURNTABLE_CYCLE_S,
    euler_from_matrix,
    matrix_from_euler,
)
from protocol.scales import (
    GYRO_NOT_MEASURED,
    MAG_RANGE_COUNTS,
    STANDARD_GRAVITY_MPS2,
)


def _fibonacci_regions(n: int = 100) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def _regions_covered(vectors: np.ndarray) -> int:
    """Of 100 near-equal-area regions (nearest Fibonacci point), how many hold a sample."""
    v = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    return len(np.unique(np.argmax(v @ _fibonacci_regions().T, axis=1)))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_wmm_at_tampere_matches_the_model() -> None:
    ef = earth_field(TAMPERE)
    print(
        f"Tampere {ef.intensity_ut:.2f} uT, dip {ef.inclination_deg:.2f}, "
        f"decl {ef.declination_deg:.2f}, {ef.model_name}"
    )
    assert ef.intensity_ut == pytest.approx(52.77, abs=0.05)
    assert ef.inclination_deg == pytest.approx(74.40, abs=0.05)
    assert ef.declination_deg == pytest.approx(10.56, abs=0.05)
    model = wmm_model()
    assert ef.model_name == model.name
    assert model.is_valid_for(TAMPERE.year)
    equator = earth_field(Location(lat_deg=0.0, lon_deg=23.0))
    assert abs(equator.inclination_deg) < ef.inclination_deg - 30.0


def test_heading_convention_x_east_reads_90() -> None:
    rot = matrix_from_euler(90.0, 0.0, 0.0)[0]
    np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-12)  # NWU: east
    heading, pitch, roll = euler_from_matrix(matrix_from_euler([10.0, 200.0], [30.0, -20.0], 50.0))
    np.testing.assert_allclose(heading, [10.0, 200.0], atol=1e-9)
    np.testing.assert_allclose(pitch, [30.0, -20.0], atol=1e-9)
    np.testing.assert_allclose(roll, [50.0, 50.0], atol=1e-9)


@pytest.mark.parametrize("scenario", ["static-flat", "turntable", "magnet-approach"])
def test_accelerometer_reads_g_up_at_rest(scenario: str) -> None:
    rec = simulate(scenario, rate_hz=50, duration_s=20, seed=3)
    still = rec.truth.station >= 0 if scenario == "turntable" else slice(None)
    magnitude = np.linalg.norm(rec.accel_mps2[still], axis=1)
    print(f"{scenario}: |a| mean {magnitude.mean():.4f} std {magnitude.std():.4f}")
    assert magnitude.mean() == pytest.approx(STANDARD_GRAVITY_MPS2, abs=0.01)
    if scenario == "static-flat":
        assert np.mean(rec.accel_mps2[:, 2]) == pytest.approx(STANDARD_GRAVITY_MPS2, abs=0.01)
        assert np.all(np.abs(rec.accel_mps2[:, :2]) < 0.1)


def _integrate_gyro(gyro: np.ndarray, dt: float, r0: np.ndarray) -> np.ndarray:
    """Each sample's rate over the interval before it (the part's output is the mean rate over
    its last output period, physics.py)."""
    r = r0.copy()
    for k in range(1, gyro.shape[0]):
        w = gyro[k] * dt
        angle = np.linalg.norm(w)
        if angle > 0:
            axis = w / angle
            kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            r = r @ (np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx)
    return r


@pytest.mark.parametrize("scenario", ["figure-eight", "wrist-walk", "turntable"])
def test_gyro_integrates_to_the_orientation_change(scenario: str) -> None:
    rate = 200.0
    rec = simulate(
        scenario,
        rate_hz=rate,
        duration_s=10,
        seed=2,
        board=BoardDistortion.none(),
        gyro_noise_radps=0.0,
    )
    rot = rec.truth.rotation
    r_end = _integrate_gyro(rec.gyro_radps, 1.0 / rate, rot[0])
    delta = r_end.T @ rot[-1]
    err_deg = np.degrees(np.arccos(np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)))
    total_deg = np.degrees(np.sum(np.linalg.norm(rec.gyro_radps, axis=1)) / rate)
    print(f"{scenario}: rotated {total_deg:.0f} deg in 10 s, gyro integration error {err_deg:.3f}")
    assert total_deg > 45.0
    assert err_deg < 0.5


def _one_step_errors_deg(gyro: np.ndarray, dt: float, rot: np.ndarray) -> np.ndarray:
    """Angle between rot[k] and rot[k - 1] turned by gyro[k] for dt (the body-frame rotation)."""
    out = np.empty(gyro.shape[0] - 1)
    for k in range(1, gyro.shape[0]):
        w = gyro[k] * dt
        angle = float(np.linalg.norm(w))
        kx = np.zeros((3, 3))
        if angle > 0:
            a = w / angle
            kx = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        step = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)
        delta = (rot[k - 1] @ step).T @ rot[k]
        out[k - 1] = np.degrees(np.arccos(np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)))
    return out


def test_the_gyro_reads_the_mean_rate_over_its_last_output_period() -> None:
    """The part's output low-pass (about half an output period of group delay): a sample is the
    constant rate that turns the orientation one period earlier into this one, so one step of
    each sample's rate from the previous sample's orientation lands on this one (at 50 Hz,
    where the rate at the instant leads by half a sample and misses by degrees in a flick)."""
    rate = 50.0
    rec = simulate("fast-wrist", rate_hz=rate, duration_s=30, seed=1, board=BoardDistortion.none(),
                   gyro_noise_radps=0.0)  # fmt: skip
    rot = rec.truth.rotation
    err_deg = _one_step_errors_deg(rec.gyro_radps, 1.0 / rate, rot)
    # at the instant (no sample rate given), the same step misses in fast motion
    instant = Simulator("fast-wrist", seed=1, board=BoardDistortion.none(), gyro_noise_radps=0.0)
    w_now = instant.sample(rec.t_s, np.arange(len(rec))).gyro_radps
    miss_deg = _one_step_errors_deg(w_now, 1.0 / rate, rot)
    peak_dps = np.degrees(np.max(np.linalg.norm(rec.gyro_radps, axis=1)))
    print(f"peak {peak_dps:.0f} deg/s; one-sample step error: filtered max {err_deg.max():.3f} "
          f"deg, at the instant max {miss_deg.max():.2f} deg")  # fmt: skip
    assert peak_dps > 1000.0
    assert err_deg.max() < 0.05
    assert miss_deg.max() > 1.0


def test_the_gyro_output_rate_is_the_one_the_firmware_configures() -> None:
    """The filter's period is the FXAS21002C ODR the driver selects (not the stream's rate)."""
    odr_of_code = {2: 200.0, 3: 100.0, 4: 50.0, 5: 25.0, 6: 12.5}
    for rate in range(1, 201):
        assert gyro_odr_hz(rate) == odr_of_code[fxas21002_odr_code(rate)], rate


def test_field_magnitude_and_dip_match_the_wmm() -> None:
    ef = earth_field(TAMPERE)
    rec = simulate("turntable", rate_hz=20, duration_s=TURNTABLE_CYCLE_S, seed=1)
    np.testing.assert_allclose(
        np.linalg.norm(rec.truth.field_ut, axis=1), ef.intensity_ut, rtol=1e-9
    )
    still = rec.truth.station >= 0
    # gravity (specific force up) to field: 90 deg + inclination
    angle = _angle_deg(rec.accel_mps2[still], rec.truth.field_ut[still])
    print(f"dip from accel and field: {np.mean(angle) - 90:.3f} deg (WMM {ef.inclination_deg:.3f})")
    assert np.mean(angle) - 90.0 == pytest.approx(ef.inclination_deg, abs=0.1)
    # the board's distortion is what separates the measurement from the field
    corrected = rec.truth.board.correct(rec.mag_ut)
    resid = np.linalg.norm(corrected - rec.truth.field_ut, axis=1)
    assert np.sqrt(np.mean(resid**2)) == pytest.approx(0.4 * np.sqrt(3), rel=0.1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_figure_eight_covers_the_sphere_within_30_s(seed: int) -> None:
    rec = simulate("figure-eight", rate_hz=50, duration_s=30, seed=seed)
    field = _regions_covered(rec.truth.field_ut)
    gravity = _regions_covered(rec.accel_mps2)
    rates_dps = np.degrees(np.linalg.norm(rec.gyro_radps, axis=1))
    print(
        f"seed {seed}: field {field}/100, gravity {gravity}/100 regions, "
        f"peak rate {rates_dps.max():.0f} deg/s"
    )
    assert field >= 90
    assert gravity >= 90
    assert rates_dps.max() < 500.0  # well within the gyro range
    still = simulate("static-flat", rate_hz=50, duration_s=30, seed=seed)
    assert _regions_covered(still.truth.field_ut) == 1


def test_same_seed_same_bytes_and_prefix() -> None:
    a = simulate("wrist-walk", rate_hz=100, duration_s=5, seed=7).counts()
    b = simulate("wrist-walk", rate_hz=100, duration_s=5, seed=7).counts()
    c = simulate("wrist-walk", rate_hz=100, duration_s=5, seed=8).counts()
    longer = simulate("wrist-walk", rate_hz=100, duration_s=12, seed=7).counts()
    for name in ("mag", "accel", "gyro"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
        assert getattr(a, name).tobytes() != getattr(c, name).tobytes()
        assert getattr(longer, name)[: len(a)].tobytes() == getattr(a, name).tobytes()


def test_simulate_ten_minutes_at_100_hz() -> None:
    """10 min in one vectorised call (its speed: `bash scripts/bench.sh --only speed`)."""
    t0 = time.perf_counter()
    rec = simulate("wrist-walk", rate_hz=100, duration_s=600, seed=1)
    rec.counts()
    elapsed = time.perf_counter() - t0
    print(f"simulate + to_counts, 10 min at 100 Hz: {elapsed:.3f} s")
    assert len(rec) == 60000


def test_board_for_unit_is_a_typical_oloni_board() -> None:
    for seed in range(20):
        board = BoardDistortion.for_unit(seed)
        hard = np.abs(board.hard_iron_ut)
        assert 600.0 <= hard.max() <= 950.0  # one axis near saturation (seed sec. 7)
        assert np.sort(hard)[1] <= 120.0
        w = board.soft_iron
        np.testing.assert_allclose(w, w.T)
        assert np.linalg.det(w) == pytest.approx(1.0, abs=1e-9)
        assert np.max(np.abs(w - np.eye(3))) < 0.08
        x = np.random.default_rng(seed).normal(size=(5, 3)) * 50
        np.testing.assert_allclose(board.correct(board.distort(x)), x, atol=1e-9)
    assert not np.allclose(
        BoardDistortion.for_unit(1).hard_iron_ut, BoardDistortion.for_unit(2).hard_iron_ut
    )


def test_to_counts_quantises_and_saturates() -> None:
    c = to_counts(
        [[0.0, 0.0, 9.80665], [0.0, 0.0, 90.0]],
        None,
        [[12.34, -5.0, 1300.0], [0.04, -0.06, -1199.9]],
    )
    assert c.mag.tolist() == [[123, -50, MAG_RANGE_COUNTS], [0, -1, -11999]]
    assert c.accel.tolist() == [[0, 0, 1024], [0, 0, 8191]]  # 90 m/s^2 > 8 g: saturated
    assert c.saturated.tolist() == [True, True]
    assert np.all(c.gyro == GYRO_NOT_MEASURED)
    g = to_counts([0.0, 0.0, 9.8], [[np.radians(1.0), -np.radians(2100.0), 0.0]], [0.0, 0.0, 50.0])
    assert g.gyro.tolist() == [[16, -32000, 0]]
    assert g.saturated.tolist() == [False]


def test_magnet_approach_has_known_times() -> None:
    ef = earth_field(TAMPERE)
    rec = simulate("magnet-approach", rate_hz=50, duration_s=40, seed=4)
    t = rec.truth.t_s
    active = rec.truth.magnet_active
    np.testing.assert_array_equal(active, (t >= MAGNET_PASS_START_S) & (t < MAGNET_PASS_END_S))
    earth_dev = np.einsum("nji,j->ni", rec.truth.rotation, np.array(ef.vector_nwu_ut()))
    extra = np.linalg.norm(rec.truth.field_ut - earth_dev, axis=1)
    print(
        f"magnet: peak extra field {extra.max():.1f} uT, at the pass ends "
        f"{extra[active][[0, -1]].round(2)} uT"
    )
    assert extra.max() > 30.0
    assert extra[~active].max() < 1e-9
    assert extra[active][[0, -1]].max() < 0.5  # the magnet arrives from far away
    assert np.all(
        np.abs(np.linalg.norm(rec.truth.field_ut[~active], axis=1) - ef.intensity_ut) < 0.01
    )


def test_wrist_walk_steps_and_vibration() -> None:
    rec = simulate("wrist-walk", rate_hz=100, duration_s=30, seed=5)
    steps_per_s = rec.truth.steps[-1] / 30.0
    magnitude = np.linalg.norm(rec.accel_mps2, axis=1)
    spectrum = np.abs(np.fft.rfft(magnitude - magnitude.mean()))
    freqs = np.fft.rfftfreq(magnitude.size, 1 / 100)
    band = (freqs > 1.5) & (freqs < 2.5)
    print(
        f"wrist-walk: {steps_per_s:.2f} steps/s, |a| std {magnitude.std():.2f} m/s^2, "
        f"peak {freqs[band][np.argmax(spectrum[band])]:.2f} Hz"
    )
    assert 1.7 < steps_per_s < 2.1
    assert magnitude.std() > 1.0
    assert abs(freqs[band][np.argmax(spectrum[band])] - steps_per_s) < 0.1


def test_radio_interference_pulses_only_while_transmitting() -> None:
    quiet = simulate("static-flat", rate_hz=200, duration_s=2, seed=6)
    loud = simulate("static-flat", rate_hz=200, duration_s=2, seed=6, radio_active=True)
    assert not np.any(quiet.truth.interference_ut)
    amp = np.linalg.norm(loud.truth.interference_ut, axis=1)
    peak = np.linalg.norm(loud.truth.board.radio_interference_ut)
    print(f"radio interference: peak {amp.max():.2f} of {peak:.2f} uT, mean {amp.mean():.2f}")
    assert 0.0 < amp.max() <= peak + 1e-12
    assert np.any(amp == 0.0)  # pulses, not a constant offset
    np.testing.assert_allclose(loud.mag_ut - quiet.mag_ut, loud.truth.interference_ut, atol=1e-9)
    duty = radio_duty(np.arange(0.0, 1.0, 1e-4), interval_s=0.0075)
    assert duty.mean() == pytest.approx(0.0012 / 0.0075, rel=0.05)


def test_physics_frames_agree_with_the_firmware() -> None:
    """No distortion, identity stored calibration: the C firmware's heading, roll and pitch on
    simulated counts match the physics truth at every turntable station."""
    rec = simulate(
        "turntable",
        rate_hz=50,
        duration_s=TURNTABLE_CYCLE_S,
        seed=0,
        board=BoardDistortion.none(),
        noise_ut=0.0,
        accel_noise_mps2=0.0,
    )
    counts = rec.counts(with_gyro=False)
    fw = FirmwareCompass(rate_hz=50, filter_on=False)
    fw.set_stored_calibration(np.zeros(3), np.eye(3))
    out = fw.update_batch(counts.mag, counts.accel)
    still = rec.truth.station >= 0
    err = (out.heading_deg - rec.truth.heading_deg + 180.0) % 360.0 - 180.0
    print(
        f"firmware vs truth at stations: heading max {np.abs(err[still]).max():.3f} deg, "
        f"roll max {np.abs(out.roll_deg - rec.truth.roll_deg)[still].max():.3f}, "
        f"pitch max {np.abs(out.pitch_deg - rec.truth.pitch_deg)[still].max():.3f}"
    )
    assert np.all(out.heading_valid[still])
    assert np.abs(err[still]).max() < 0.5
    assert np.abs(out.roll_deg - rec.truth.roll_deg)[still].max() < 0.2
    assert np.abs(out.pitch_deg - rec.truth.pitch_deg)[still].max() < 0.2


def test_every_scenario_runs_and_unknown_is_refused() -> None:
    for name in SCENARIOS:
        rec = simulate(name, rate_hz=10, duration_s=3, seed=0)
        assert len(rec) == 30
        assert np.all(np.isfinite(rec.mag_ut))
    with pytest.raises(ValueError, match="unknown scenario"):
        simulate("moonwalk", rate_hz=10, duration_s=1)
