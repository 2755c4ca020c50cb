"""Fits, sample selection, coverage and the verdict on synthetic ellipsoid data (no emulator)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from compass_studio.calibration import (
    REGION_CENTRES,
    REGION_COUNT,
    FitError,
    FitModel,
    QualityFigures,
    SampleSelector,
    Verdict,
    calibrate,
    coverage,
    fit,
    turn_hint,
)
from compass_studio.calibration.coverage import region_of
from compass_studio.calibration.quality import DEFAULT_GATES, graded, refusals

B_UT = 50.0
V_UT = np.array([35.0, -420.0, 80.0])
W = np.array([[1.04, 0.02, -0.015], [0.02, 0.97, 0.01], [-0.015, 0.01, 1.0]])
W = W / np.cbrt(np.linalg.det(W))


def _directions(n: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _raw(directions: np.ndarray, rng: np.random.Generator, noise_ut: float = 0.3) -> np.ndarray:
    return (B_UT * directions) @ W.T + V_UT + rng.normal(scale=noise_ut, size=directions.shape)


@pytest.mark.parametrize("model", [FitModel.HARD_IRON, FitModel.DIAGONAL, FitModel.ELLIPSOID])
def test_each_model_recovers_what_it_can_represent(model: FitModel) -> None:
    rng = np.random.default_rng(int(model))
    w_model = {
        FitModel.HARD_IRON: np.eye(3),
        FitModel.DIAGONAL: np.diag(np.diag(W)) / np.cbrt(np.prod(np.diag(W))),
        FitModel.ELLIPSOID: W,
    }[model]
    d = _directions(500, rng)
    raw = (B_UT * d) @ w_model.T + V_UT + rng.normal(scale=0.3, size=d.shape)
    result = fit(raw, model)
    w_inv_true = np.linalg.inv(w_model)
    v_err = float(np.abs(result.offset - V_UT).max())
    w_err = float(np.abs(result.soft_iron_inverse_matrix - w_inv_true).max())
    print(
        f"\n{int(model)}-parameter: V error {v_err:.3f} uT, W^-1 error {w_err:.4f}, "
        f"fit error {result.fit_error_pct:.2f} %, RMS {result.rms_residual_ut:.3f} uT"
    )
    assert result.model is model
    assert v_err < 0.1
    assert w_err < 0.003
    assert abs(result.field_ut - B_UT) < 0.1
    assert abs(np.linalg.det(result.soft_iron_inverse_matrix) - 1.0) < 1e-9
    w = result.soft_iron_inverse_matrix
    assert np.allclose(w, w.T)
    # RMS residual is the noise (0.3 uT per axis -> ~0.3 uT radially), fit error ~ radial %
    assert 0.2 < result.rms_residual_ut < 0.45
    assert result.calibrated_ut.shape == (500, 3)
    assert not result.calibrated_ut.flags.writeable
    assert np.allclose(result.apply(raw[:3]), result.calibrated_ut[:3])
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.field_ut = 1.0  # type: ignore[misc]


def test_richer_models_fit_distorted_data_better() -> None:
    rng = np.random.default_rng(5)
    raw = _raw(_directions(400, rng), rng)
    errors = [fit(raw, m).rms_residual_ut for m in (4, 7, 10)]
    print(f"\nRMS residual 4/7/10 on a full ellipsoid: {np.round(errors, 3)} uT")
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.45


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((20, 3)), "same point"),
        (np.ones((3, 3)), "at least 4"),
        (np.full((20, 3), np.nan), "NaN"),
        (np.zeros((20, 2)), "N x 3"),
    ],
)
def test_fit_errors_say_what_is_wrong(bad: np.ndarray, words: str) -> None:
    with pytest.raises(FitError, match=words):
        fit(bad, FitModel.HARD_IRON)


def test_selector_keeps_distinct_unaveraged_samples_and_is_bounded() -> None:
    rng = np.random.default_rng(2)
    sel = SampleSelector(capacity=200)
    raw = _raw(_directions(5000, rng), rng)
    kept = sel.offer_many(raw, t_s=np.arange(5000) * 0.02)
    snap = sel.snapshot()
    assert len(snap) == 200 < kept  # full: older samples gave way to newer distinct ones
    # every kept sample is one of the offered samples, bit for bit (never averaged)
    offered = {tuple(row) for row in raw}
    assert all(tuple(row) in offered for row in snap.mag_ut)
    # pairwise separation >= 5 uT
    d = np.linalg.norm(snap.mag_ut[:, None, :] - snap.mag_ut[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    print(f"\nselector: {kept} kept of 5000 offered, capacity 200, closest pair {d.min():.2f} uT")
    assert d.min() >= 5.0
    # a sample right next to a kept one adds nothing
    assert not sel.offer(snap.mag_ut[-1] + 0.5)
    # when full, the oldest kept sample gives way to a new distinct one
    oldest_t = float(snap.t_s.min())
    far = V_UT + np.array([0.0, 0.0, 200.0])
    assert sel.offer(far, t_s=1e6)
    assert float(sel.snapshot().t_s.min()) > oldest_t


def test_selector_direction_test_and_saturation() -> None:
    sel = SampleSelector(min_separation_ut=0.01, min_separation_deg=5.0)
    sel.set_centre([0.0, 0.0, 0.0])
    assert sel.offer([50.0, 0.0, 0.0])
    # 3 deg away in direction (2.6 uT): dropped by the direction test
    a = math.radians(3.0)
    assert not sel.offer([50 * math.cos(a), 50 * math.sin(a), 0.0])
    a = math.radians(7.0)
    assert sel.offer([50 * math.cos(a), 50 * math.sin(a), 0.0])
    assert not sel.offer([1200.0, 0.0, 0.0], saturated=[True, False, False])
    assert not sel.offer([0.0, -1200.0, 0.0], saturated=True)
    snap = sel.snapshot()
    assert snap.saturated_per_axis == (1, 1, 0)
    assert snap.saturated_axes == ("X", "Y")
    assert len(snap) == 2
    sel.reset()
    assert len(sel) == 0 and sel.snapshot().offered == 0


def test_regions_are_about_equal_area() -> None:
    rng = np.random.default_rng(3)
    counts = np.bincount(region_of(_directions(200_000, rng)), minlength=REGION_COUNT)
    spread = counts.std() / counts.mean()
    print(f"\nregion areas: {REGION_COUNT} regions, relative spread {100 * spread:.1f} %")
    assert len(REGION_CENTRES) == REGION_COUNT == 100
    assert counts.min() > 0.8 * counts.mean() and counts.max() < 1.2 * counts.mean()


def test_coverage_of_a_full_and_a_half_sphere() -> None:
    rng = np.random.default_rng(4)
    full = coverage(B_UT * _directions(2000, rng))
    assert full.gaps_pct < 1.0 and full.wobble_pct < 2.0 and not full.empty_regions
    assert full.hint == ""
    d = _directions(2000, rng)
    upper = d[d[:, 2] > 0.1]  # nothing with the field along -Z
    half = coverage(B_UT * upper, inclination_deg=74.0)
    print(
        f"\nhalf sphere: gaps {half.gaps_pct:.1f} %, wobble {half.wobble_pct:.1f} %, "
        f"{len(half.empty_regions)} empty, hint: {half.hint!r}"
    )
    assert 40.0 < half.gaps_pct < 65.0
    assert half.wobble_pct > 20.0
    assert half.hint == "rotate the unit to point its -Z axis down"
    assert all(REGION_CENTRES[i][2] < 0.3 for i in half.empty_regions)
    assert turn_hint(half.empty_regions, inclination_deg=-70.0).endswith("-Z axis up")


def _figures(**changes: Any) -> QualityFigures:
    base = QualityFigures(
        sample_count=300,
        gaps_pct=5.0,
        variance_pct=0.7,
        wobble_pct=2.0,
        fit_error_pct=0.4,
        rms_residual_ut=0.4,
        field_ut=52.0,
        predicted_heading_error_deg=0.3,
        predicted_field_error_ut=0.1,
    )
    return dataclasses.replace(base, **changes)


def test_verdict_follows_the_predicted_heading_error_with_hysteresis() -> None:
    h = DEFAULT_GATES.heading_error_deg
    between_good = (h.good_enter + h.good_exit) / 2
    between_acc = (h.acceptable_enter + h.acceptable_exit) / 2

    def verdict(deg: float, previous: Verdict | None) -> Verdict:
        return graded(_figures(predicted_heading_error_deg=deg), None, previous)[0]

    assert verdict(0.3, None) is Verdict.GOOD
    # in the good band's hysteresis: GOOD stays GOOD, anything else becomes ACCEPTABLE
    assert verdict(between_good, Verdict.GOOD) is Verdict.GOOD
    v, reasons = graded(_figures(predicted_heading_error_deg=between_good), None, None)
    assert v is Verdict.ACCEPTABLE and reasons[0].code == "heading_error"
    assert verdict(h.good_exit + 0.1, Verdict.GOOD) is Verdict.ACCEPTABLE
    # acceptable band's hysteresis
    assert verdict(between_acc, Verdict.ACCEPTABLE) is Verdict.ACCEPTABLE
    assert verdict(between_acc, Verdict.POOR) is Verdict.POOR
    v, reasons = graded(_figures(predicted_heading_error_deg=h.acceptable_exit + 1), None, None)
    assert v is Verdict.POOR
    assert "predicted heading error" in reasons[0].message and reasons[0].hint
    # coverage figures no longer grade: gaps that used to make a fit poor leave it GOOD
    assert graded(_figures(gaps_pct=39.0, wobble_pct=20.0), None, None)[0] is Verdict.GOOD
    # no prediction at all is never good
    assert verdict(math.inf, None) is Verdict.POOR
    no_prediction = _figures(predicted_heading_error_deg=None)
    assert graded(no_prediction, None, None)[0] is Verdict.POOR


@pytest.mark.parametrize(
    "changes, code, words",
    [
        ({"field_ut": 112.0}, "field_range", "magnet or steel"),
        (
            {"field_ut": 70.0, "expected_field_ut": 50.0, "field_deviation_pct": 40.0},
            "field_vs_model",
            "World Magnetic Model",
        ),
        ({"soft_iron_diagonal_max": 6.0}, "soft_iron", "soft-iron"),
        ({"saturated_fraction": 0.05, "saturated_axes": ("X",)}, "saturation", "battery charger"),
        ({"gaps_pct": 99.0}, "coverage", "rotate"),
        ({"predicted_field_error_ut": 3.0}, "partial_arc", "could be 3.0 uT off"),
        ({"predicted_field_error_ut": math.inf}, "partial_arc", "cannot be bounded"),
        ({"sample_count": 3}, "too_few_samples", "rotate"),
        ({"dip_deg": 50.0, "expected_inclination_deg": 74.0}, "dip", "distorted"),
        ({"dip_deg": 70.0, "dip_std_deg": 25.0}, "dip", "varies by 25 deg"),
    ],
)
def test_refusals_have_reasons_and_hints(changes: dict[str, object], code: str, words: str) -> None:
    reasons = refusals(_figures(**changes), None)
    assert [r.code for r in reasons] == [code]
    text = reasons[0].message + " " + reasons[0].hint
    print(f"\n{code}: {reasons[0].message} -> {reasons[0].hint}")
    assert words in text
    assert reasons[0].refuses


def test_calibrate_refuses_a_partial_arc_and_accepts_the_sphere() -> None:
    rng = np.random.default_rng(6)
    d = _directions(4000, rng)
    cap = d[d[:, 0] > 0.6]  # a cap around +X only
    sel = SampleSelector()
    sel.offer_many(_raw(cap, rng))
    partial = calibrate(sel.snapshot())
    sel.offer_many(_raw(d, rng))
    whole = calibrate(sel.snapshot())
    print(f"\ncap: {partial.summary()}\nsphere: {whole.summary()}")
    assert partial.verdict is Verdict.REFUSED
    assert any(r.code == "partial_arc" for r in partial.reasons)
    assert partial.figures.gaps_pct < DEFAULT_GATES.refuse_gaps_pct  # not coverage's doing
    assert whole.accepted and whole.fit is not None and whole.fit.model is FitModel.ELLIPSOID
    assert np.abs(whole.fit.offset - V_UT).max() < 0.15


def test_selector_refreshes_a_stale_sample_but_never_averages() -> None:
    sel = SampleSelector(refresh_s=60.0)
    assert sel.offer([10.0, 0.0, 0.0], t_s=0.0)
    assert sel.offer([30.0, 0.0, 0.0], t_s=0.0)
    assert not sel.offer([11.0, 0.0, 0.0], t_s=30.0)  # near-duplicate, kept one is fresh
    assert sel.offer([11.0, 0.0, 0.0], t_s=61.0)  # kept one is stale: replaced, not averaged
    snap = sel.snapshot()
    assert len(snap) == 2
    assert sorted(snap.mag_ut[:, 0].tolist()) == [11.0, 30.0]
    assert sel.offer([19.0, 0.0, 0.0], t_s=62.0)
    assert not sel.offer([15.0, 0.0, 0.0], t_s=500.0)  # close to two kept samples: dropped
    assert len(sel) == 3
