"""All-sample fits from the scatter matrix, the predicted heading error, the bulk sample
selection, the live calibrator's bounded state, the record table's new columns, and the
prediction through the installed console script (synthetic data and the emulator's physics)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa

from compass_studio.calibration import (
    FitError,
    FitModel,
    LiveCalibrator,
    SampleSelector,
    Verdict,
    calibrate,
    expected_field,
    fit,
    fit_scatter,
    scatter_of,
    true_heading_error_deg,
)
from compass_studio.calibration.heading_error import predict
from compass_studio.calibration.scatter import ScatterAccumulator
from compass_studio.files import calfile
from compass_studio.files.recording import write_raw_recording
from compass_studio.files.records import RecordStore, make_table
from firmware_sim.world.physics import simulate
from tests.support.cli import raw_from_sim, run_cli

B_UT = 50.0
V_UT = np.array([35.0, -620.0, 80.0])
W = np.array([[1.04, 0.02, -0.015], [0.02, 0.97, 0.01], [-0.015, 0.01, 1.0]])
W = W / np.cbrt(np.linalg.det(W))
INCLINATION_DEG = 74.4


def _sphere(n: int, rng: np.random.Generator, noise_ut: float = 0.35) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return (B_UT * d) @ W.T + V_UT + rng.normal(scale=noise_ut, size=d.shape)


@pytest.mark.parametrize("model", [FitModel.HARD_IRON, FitModel.DIAGONAL, FitModel.ELLIPSOID])
def test_scatter_fit_equals_the_algebraic_fit_of_the_samples(model: FitModel) -> None:
    raw = _sphere(3000, np.random.default_rng(int(model)))
    direct = fit(raw, model, refine=False)
    from_sums = fit_scatter(scatter_of(raw), model)
    print(f"\n{int(model)}: V {from_sums.offset} vs {direct.offset}")
    assert np.allclose(from_sums.offset, direct.offset, atol=1e-6)
    assert np.allclose(
        from_sums.soft_iron_inverse_matrix, direct.soft_iron_inverse_matrix, atol=1e-8
    )
    assert from_sums.field_ut == pytest.approx(direct.field_ut, rel=1e-9)
    assert from_sums.fit_error_pct == pytest.approx(direct.fit_error_pct, rel=1e-6)
    assert from_sums.rms_residual_ut == pytest.approx(direct.rms_residual_ut, rel=0.05)
    assert from_sums.sample_count == 3000


def test_accumulating_in_chunks_is_one_pass_over_everything() -> None:
    raw = _sphere(20000, np.random.default_rng(1))
    acc = ScatterAccumulator()
    for chunk in np.array_split(raw, 397):
        acc.add(chunk)
    acc.add(np.full((5, 3), np.nan))  # skipped, not counted
    chunked = fit_scatter(acc.snapshot(), FitModel.ELLIPSOID)
    whole = fit_scatter(scatter_of(raw), FitModel.ELLIPSOID)
    assert len(acc) == 20000
    assert acc.snapshot().matrix.shape == (10, 10)  # what is kept does not grow
    assert np.allclose(chunked.offset, whole.offset, atol=1e-7)
    assert np.abs(chunked.offset - V_UT).max() < 0.05


def test_degenerate_scatter_fits_say_what_is_wrong() -> None:
    with pytest.raises(FitError, match="same point"):
        fit_scatter(scatter_of(np.tile([10.0, 20.0, 30.0], (50, 1))), FitModel.ELLIPSOID)
    with pytest.raises(FitError, match="at least 10"):
        fit_scatter(scatter_of(np.eye(3)), FitModel.ELLIPSOID)


def test_predicted_heading_error_bounds_the_true_one() -> None:
    """Many noise draws of one motion: the 95 % prediction covers the true worst heading error
    in most of them and is never wildly pessimistic."""
    rng = np.random.default_rng(5)
    d = rng.normal(size=(1500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    clean = (B_UT * d) @ W.T + V_UT
    covered = tight = 0
    draws = 60
    for _ in range(draws):
        result = fit_scatter(scatter_of(clean + rng.normal(scale=0.35, size=clean.shape)), 10)
        predicted = predict(result, INCLINATION_DEG)
        true_deg = true_heading_error_deg(
            result.offset,
            result.soft_iron_inverse_matrix,
            hard_iron_ut=V_UT,
            soft_iron=W,
            field_ut=B_UT,
            inclination_deg=INCLINATION_DEG,
        )
        assert 0.0 < predicted.rms_deg < predicted.worst_deg
        covered += true_deg <= predicted.worst_deg
        tight += predicted.worst_deg <= 3 * true_deg + 0.1
    print(f"\ntrue <= predicted in {covered}/{draws}, predicted <= 3 true + 0.1 in {tight}")
    assert covered >= 0.85 * draws
    assert tight >= 0.9 * draws


def _board_heading_error_deg(result: Any, board: Any, site: Any) -> float:
    """The true heading error of a fit of `board`'s field at `site` (the validation's poses)."""
    return true_heading_error_deg(
        result.offset,
        result.soft_iron_inverse_matrix,
        hard_iron_ut=board.hard_iron_ut,
        soft_iron=board.soft_iron,
        field_ut=site.intensity_ut,
        inclination_deg=site.inclination_deg,
    )


def test_the_fit_is_not_biased_by_noise() -> None:
    """Noise enters the monomials squared; uncorrected, the algebraic fit of a cap (no -Z down)
    at 1.5 uT is off by 14 standard errors of the mean over 40 draws (0.48 uT). The fit removes
    that part, so the mean error over the draws is within a few of its standard errors."""
    rng = np.random.default_rng(11)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    clean = (B_UT * d[d[:, 2] > -0.3]) @ W.T + V_UT
    w_inv = np.linalg.inv(W)
    w_inv /= np.cbrt(np.linalg.det(w_inv))
    errors = []
    for _ in range(40):
        result = fit_scatter(scatter_of(clean + rng.normal(scale=1.5, size=clean.shape)), 10)
        errors.append(
            np.concatenate(
                [result.offset - V_UT, (result.soft_iron_inverse_matrix - w_inv).ravel()]
            )
        )
    e = np.array(errors)
    t = np.abs(e.mean(axis=0)) / (e.std(axis=0) / np.sqrt(len(e)))
    print(f"\nlargest |mean error| / standard error over the parameters: {t.max():.2f}")
    assert t.max() < 4.5


def test_prediction_covers_the_truth_on_an_emulated_motion() -> None:
    """One emulated 10 s figure-eight, fresh sensor noise (0.35 uT, quantised to the 0.1 uT
    count) per draw: the 95 % prediction covers the true worst heading error in most draws."""
    site = expected_field(61.4978, 23.7610)
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=10.0, seed=217, noise_ut=0.0)
    board = rec.truth.board
    rng = np.random.default_rng(3)
    covered = tight = 0
    draws = 40
    for _ in range(draws):
        noisy = rec.mag_ut + rng.normal(scale=0.35, size=rec.mag_ut.shape)
        result = fit_scatter(scatter_of(np.round(noisy / 0.1) * 0.1), 10)
        predicted = predict(result, site.inclination_deg).worst_deg
        true_deg = _board_heading_error_deg(result, board, site)
        covered += true_deg <= predicted
        tight += predicted <= 3 * true_deg + 0.1
    print(f"\ntrue <= predicted in {covered}/{draws}, predicted <= 3 true + 0.1 in {tight}")
    assert covered >= 0.85 * draws
    assert tight >= 0.9 * draws


@pytest.mark.parametrize(("dof", "chi_95"), [(1, 1.959964), (3, 2.795483), (9, 4.113268)])
def test_the_radial_quantile_of_one_direction_is_the_chi_quantile(dof: int, chi_95: float) -> None:
    from compass_studio.calibration.heading_error import _radial_quantile

    assert _radial_quantile(np.full(256, 2.0), dof, 0.95) == pytest.approx(2 * chi_95, rel=1e-4)


@pytest.mark.parametrize(
    ("dof", "residual_dof", "t_95"),
    [(1, 10.0, 2.228139), (3, 30.0, 2.960877), (9, 30.0, 4.460521), (9, 2240.0, 4.117818)],
)
def test_an_estimated_noise_variance_gives_the_multivariate_t_radius(
    dof: int, residual_dof: float, t_95: float
) -> None:
    """With the noise variance estimated from `residual_dof` residuals, the radius's 95 % is
    sqrt(dof F(0.95; dof, residual_dof)) (for one dimension Student's t, 2.228 at 10)."""
    from compass_studio.calibration.heading_error import _radial_quantile

    got = _radial_quantile(np.full(256, 1.0), dof, 0.95, residual_dof)
    assert got == pytest.approx(t_95, rel=1e-4)
    assert got > _radial_quantile(np.full(256, 1.0), dof, 0.95)  # heavier than chi's


def _ar1(shape: tuple[int, int], rho: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance AR(1) noise along the first axis (a sensor's internal low-pass)."""
    white = rng.standard_normal(shape)
    out = np.empty(shape)
    out[0] = white[0]
    for k in range(1, shape[0]):
        out[k] = rho * out[k - 1] + np.sqrt(1.0 - rho * rho) * white[k]
    return out


@pytest.mark.parametrize(("rho", "least_covered"), [(0.0, 0.85), (0.5, 0.85)])
def test_the_prediction_covers_the_truth_under_correlated_noise(
    rho: float, least_covered: float
) -> None:
    """Noise correlated from sample to sample (AR(1), lag-1 correlation 0.5) adds up coherently
    along a slow motion: its effective sample count is a third of the samples. The fit measures
    the residuals' lag-1 correlation from the scatter's lag sum and widens its covariance; with
    the samples' order unknown (no lag sum) the prediction covered under half of the draws."""
    import dataclasses

    site = expected_field(61.4978, 23.7610)
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=10.0, seed=217, noise_ut=0.0)
    board = rec.truth.board
    rng = np.random.default_rng(8)
    covered = covered_unordered = tight = 0
    draws = 40
    for _ in range(draws):
        noisy = rec.mag_ut + 0.35 * _ar1(rec.mag_ut.shape, rho, rng)
        scat = scatter_of(np.round(noisy / 0.1) * 0.1)
        result = fit_scatter(scat, 10)
        unordered = fit_scatter(dataclasses.replace(scat, lag_matrix=None), 10)
        assert np.allclose(result.offset, unordered.offset)  # the fit itself is the same
        predicted = predict(result, site.inclination_deg).worst_deg
        true_deg = _board_heading_error_deg(result, board, site)
        covered += true_deg <= predicted
        covered_unordered += true_deg <= predict(unordered, site.inclination_deg).worst_deg
        tight += predicted <= 3 * true_deg + 0.1
    print(f"\nrho {rho}: true <= predicted in {covered}/{draws} ({covered_unordered} unordered)")
    assert covered >= least_covered * draws
    assert tight >= 0.9 * draws
    if rho > 0.0:
        assert covered_unordered < 0.7 * draws


def test_the_lag_sum_continues_across_chunks() -> None:
    raw = _sphere(3000, np.random.default_rng(4))
    acc = ScatterAccumulator()
    for chunk in np.array_split(raw, 37):
        acc.add(chunk)
    chunked, whole = acc.snapshot().lag_matrix, scatter_of(raw).lag_matrix
    assert chunked is not None and whole is not None
    assert np.allclose(chunked, whole, rtol=1e-12, atol=1e-9)


def test_the_prediction_is_the_quantile_of_many_draws(monkeypatch: pytest.MonkeyPatch) -> None:
    """The 95 % figures from 256 directions with the radius integrated agree with the plain
    percentiles of 40,000 draws of the same covariance (the path a biased simpler model takes,
    here with the fit as its own reference: no bias)."""
    from compass_studio.calibration import heading_error

    site = expected_field(61.4978, 23.7610)
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=10.0, seed=217, noise_ut=0.35)
    result = fit_scatter(scatter_of(np.round(rec.mag_ut / 0.1) * 0.1), 10)
    radial = predict(result, site.inclination_deg)
    many = np.random.default_rng(11).standard_normal((10, 40_000))
    monkeypatch.setattr(heading_error, "_Z", many)
    drawn = predict(result, site.inclination_deg, reference=result)
    print(f"\nradial {radial}\ndrawn  {drawn}")
    assert radial.worst_deg == pytest.approx(drawn.worst_deg, rel=0.025)
    assert radial.rms_deg == pytest.approx(drawn.rms_deg, rel=0.025)
    assert radial.field_error_ut == pytest.approx(drawn.field_error_ut, rel=0.025)


@pytest.mark.parametrize("model", [FitModel.ELLIPSOID, FitModel.DIAGONAL])
def test_the_covariance_follows_the_noise_on_a_strongly_stretched_ellipsoid(
    model: FitModel,
) -> None:
    """Where the ellipsoid's gradient varies over its surface (soft iron 1.35 / 1 / 0.7) each
    sample's residual has its own variance: the predicted spread of the hard iron matches the
    spread over fresh noise draws on every axis (with equal weights it was 11-12 % off here)."""
    from compass_studio.calibration.scatter import calibration_from

    rng = np.random.default_rng(5)
    d = rng.standard_normal((400, 3))
    clean = 50.0 * (d / np.linalg.norm(d, axis=1, keepdims=True)) @ np.diag([1.35, 1.0, 0.7])
    clean += np.array([30.0, -20.0, 10.0])
    offsets, predicted = [], []
    for _ in range(400):
        result = fit_scatter(scatter_of(clean + rng.normal(scale=0.5, size=clean.shape)), model)
        unc = result.uncertainty
        assert unc is not None
        step = 1e-6
        jac = [
            (calibration_from(unc, unc.parameters + step * row)[0] - result.offset) / step
            for row in unc.perturbations
        ]
        predicted.append(np.sum(np.square(jac), axis=0))  # variance of each axis
        offsets.append(result.offset)
    ratio = np.std(offsets, axis=0) / np.sqrt(np.mean(predicted, axis=0))
    print(f"\nempirical / predicted std of the hard iron: {np.round(ratio, 3)}")
    assert np.all((ratio > 0.9) & (ratio < 1.1))


def test_a_simpler_model_carries_the_distortion_it_leaves() -> None:
    """Against the 10-parameter fit as reference, a 4-parameter fit of a board with soft iron
    is predicted to be worse by about what it really leaves, so the richer model wins."""
    raw = _sphere(2000, np.random.default_rng(3))
    scat = scatter_of(raw)
    full = fit_scatter(scat, FitModel.ELLIPSOID)
    hard = fit_scatter(scat, FitModel.HARD_IRON)
    truth = {"hard_iron_ut": V_UT, "soft_iron": W, "field_ut": B_UT}
    true_hard = true_heading_error_deg(
        hard.offset, hard.soft_iron_inverse_matrix, inclination_deg=INCLINATION_DEG, **truth
    )
    pred_hard = predict(hard, INCLINATION_DEG, reference=full).worst_deg
    pred_full = predict(full, INCLINATION_DEG).worst_deg
    print(
        f"\n4-parameter: {true_hard:.2f} deg true, {pred_hard:.2f} predicted; 10: {pred_full:.2f}"
    )
    assert true_hard > 1.0
    assert 0.8 * true_hard < pred_hard < 1.5 * true_hard
    assert pred_full < pred_hard
    sel = SampleSelector()
    sel.offer_many(raw)
    report = calibrate(sel.snapshot(), scatter=scat)
    assert report.fit is not None and report.fit.model is FitModel.ELLIPSOID
    assert report.verdict is Verdict.GOOD


def test_a_board_without_soft_iron_may_keep_the_simpler_model() -> None:
    rng = np.random.default_rng(8)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    raw = B_UT * d + V_UT + rng.normal(scale=0.35, size=d.shape)
    sel = SampleSelector()
    sel.offer_many(raw)
    report = calibrate(sel.snapshot(), scatter=scatter_of(raw))
    assert report.accepted and report.fit is not None
    print(f"\nno soft iron: {report.summary()}")
    # whichever model won, it is the one with the lowest predicted error and it is accurate
    assert np.abs(report.fit.offset - V_UT).max() < 0.05


def test_bulk_offer_counts_everything_and_keeps_a_covering_set() -> None:
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=45.0, seed=2, noise_ut=0.35)
    counts = rec.counts()
    mag = counts.mag * 0.1
    one_by_one, bulk = SampleSelector(), SampleSelector()
    for k in range(0, len(rec), 50):  # live-sized blocks take the one-by-one path
        sl = slice(k, k + 50)
        one_by_one.offer_many(mag[sl], rec.accel_mps2[sl], rec.t_s[sl], counts.saturated[sl])
    bulk.offer_many(mag, rec.accel_mps2, rec.t_s, counts.saturated)
    a, b = one_by_one.snapshot(), bulk.snapshot()
    print(f"\nkept one by one {len(a)}, in bulk {len(b)} of {len(rec)}")
    assert a.offered == b.offered == len(rec)
    assert a.saturated_per_axis == b.saturated_per_axis
    assert 0.7 * len(a) <= len(b) <= min(1.3 * len(a), bulk.capacity)
    # every kept sample is a measured one, never an average
    measured = {tuple(row) for row in np.round(mag, 6)}
    assert all(tuple(row) in measured for row in np.round(b.mag_ut, 6))


def test_live_calibrator_fits_every_sample_with_bounded_state() -> None:
    rec = simulate("figure-eight", rate_hz=200.0, duration_s=40.0, seed=4, noise_ut=0.35)
    counts = rec.counts()
    mag = counts.mag * 0.1
    site = expected_field(61.4978, 23.7610)
    refits = 0
    with LiveCalibrator(expected=site, capacity=300) as live:
        for k in range(0, len(rec), 50):
            sl = slice(k, k + 50)
            future = live.feed(mag[sl], rec.accel_mps2[sl], rec.t_s[sl], counts.saturated[sl])
            if future is not None:
                future.result(timeout=30)
                refits += 1
        snap = live.refit_now().result(timeout=30)
        assert snap is not None
        live.reset()
        assert live.snapshot is None
    unsaturated = len(rec) - int(counts.saturated.sum())
    print(f"\n{refits} refits; kept {snap.samples_kept}, fitted {snap.samples_fitted}")
    assert refits >= 100
    assert snap.samples_kept <= 300
    assert snap.samples_fitted == snap.report.figures.samples_fitted == unsaturated
    assert snap.report.accepted
    assert snap.report.figures.predicted_heading_error_deg is not None


def test_an_older_record_table_gets_the_new_columns(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'old.db'}"
    engine = sa.create_engine(url)
    metadata = sa.MetaData()
    new = make_table(sa.MetaData())
    old_cols = [
        sa.Column(c.name, c.type, primary_key=c.primary_key, nullable=c.nullable)
        for c in new.columns
        if not c.name.startswith("predicted_") and c.name != "source"  # the first schema
    ]
    sa.Table(new.name, metadata, *old_cols).create(engine)
    engine.dispose()
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=30.0, seed=0, noise_ut=0.35)
    mag = rec.counts().mag * 0.1
    sel = SampleSelector()
    sel.offer_many(mag)
    report = calibrate(sel.snapshot(), scatter=scatter_of(mag))
    from compass_studio.files.records import record_from_report

    with RecordStore(url) as store:
        store.add(record_from_report(report, serial=7))
        (stored,) = store.list()
    assert stored.predicted_heading_error_deg == pytest.approx(
        report.figures.predicted_heading_error_deg
    )


def test_prediction_through_the_console_script(tmp_path: Path) -> None:
    rec = simulate("figure-eight", rate_hz=50.0, duration_s=45.0, seed=11, noise_ut=0.35)
    path = tmp_path / "fig8.csv"
    write_raw_recording(path, raw_from_sim(rec))
    out = tmp_path / "cal.json"
    db = f"sqlite:///{tmp_path / 'r.db'}"
    args = ("calibrate", "--input", path, "--location", "61.4978,23.7610", "--records", db)
    proc, _ = run_cli(*args, "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    board = rec.truth.board
    true_deg = true_heading_error_deg(
        result["hard_iron_uT"],
        result["soft_iron"],
        hard_iron_ut=board.hard_iron_ut,
        soft_iron=board.soft_iron,
        field_ut=rec.truth.earth.intensity_ut,
        inclination_deg=rec.truth.earth.inclination_deg,
    )
    predicted = result["predicted_heading_error_deg"]
    print(f"\n{result['verdict']}: true {true_deg:.3f} deg, predicted {predicted:.3f} deg")
    assert result["verdict"] == "good"
    assert true_deg <= 3 * predicted and predicted <= 3 * true_deg + 0.1
    quality = calfile.load(out).quality
    assert quality["predicted_heading_error_deg"] == pytest.approx(predicted, rel=1e-5)
    with RecordStore(db) as store:
        assert store.list()[0].predicted_heading_rms_deg == pytest.approx(
            result["predicted_heading_rms_deg"], rel=1e-5
        )
    human, _ = run_cli(*args)
    assert "heading error" in human.stdout and "predicted, 95 %" in human.stdout
