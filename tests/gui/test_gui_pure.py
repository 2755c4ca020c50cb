"""Qt-free parts of the GUI: input parsing, projections, grading, WMM label, option mapping."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from compass_studio.calibration import REGION_CENTRES, Limit
from compass_studio.calibration.wmm import parse_site, site_field, wmm_info
from compass_studio.device.link import default_sim_nvm_dir, sim_site_lat_lon_deg
from compass_studio.gui.calibration_panel import grade
from compass_studio.gui.coverage_map import hemisphere_xy
from compass_studio.gui.heading_plot import compass_point
from compass_studio.gui.options import GuiOptions
from compass_studio.gui.stream_controls import parse_rate


@pytest.mark.parametrize("text", ["1", "50", " 200 ", "100 Hz", "25hz"])
def test_parse_rate_accepts_the_units_range(text: str) -> None:
    assert 1 <= parse_rate(text) <= 200


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("0", "out of range"),
        ("201", "out of range"),
        ("500", "1-200 Hz"),
        ("-5", "out of range"),
        ("fast", "not a rate"),
        ("", "Enter a sample rate"),
        ("12.5", "whole Hz"),
    ],
)
def test_parse_rate_explains_bad_input(text: str, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        parse_rate(text)


def test_parse_site() -> None:
    assert parse_site("61.4978, 23.7610") == (61.4978, 23.761)
    assert parse_site("-33.9 18.4") == (-33.9, 18.4)
    for bad, words in (("91, 0", "latitude"), ("0, 181", "longitude"), ("x, y", "numbers")):
        with pytest.raises(ValueError, match=words):
            parse_site(bad)


def test_wmm_label_names_model_and_epoch() -> None:
    info = wmm_info()
    print("WMM:", info.label())
    assert info.name.startswith("WMM-")
    assert info.epoch == pytest.approx(float(info.name.removeprefix("WMM-")))
    assert str(int(info.epoch)) in info.label()
    tampere = site_field(61.4978, 23.7610)
    assert 50.0 < tampere.intensity_ut < 56.0
    assert tampere.inclination_deg is not None and 72.0 < tampere.inclination_deg < 77.0


def test_hemisphere_projection_is_equal_area_and_splits_regions() -> None:
    upper = REGION_CENTRES[REGION_CENTRES[:, 2] >= 0]
    lower = REGION_CENTRES[REGION_CENTRES[:, 2] < 0]
    assert len(upper) == len(lower) == 50
    for pts, up in ((upper, True), (lower, False)):
        r = np.linalg.norm(hemisphere_xy(pts, up), axis=1)
        assert np.all(r <= np.sqrt(2.0) + 1e-9)
        # equal area: the fraction of points inside radius rho is rho^2 / 2 of the hemisphere
        inside = np.mean(r <= 1.0)
        assert inside == pytest.approx(0.5, abs=0.08)
    # +X maps to the right rim on both discs, +Z to the upper disc's centre
    assert hemisphere_xy(np.array([[1.0, 0, 0]]), True)[0] == pytest.approx([np.sqrt(2), 0])
    assert hemisphere_xy(np.array([[0, 0, 1.0]]), True)[0] == pytest.approx([0, 0])
    assert hemisphere_xy(np.array([[0, 1.0, 0]]), False)[0, 1] < 0  # seen from below


def test_grade_uses_good_and_acceptable_limits() -> None:
    limit = Limit(1.0, 1.5, 2.0, 2.5)
    assert [grade(v, limit) for v in (0.5, 1.0, 1.7, 3.0)] == [
        "good",
        "good",
        "acceptable",
        "poor",
    ]
    assert grade(None, limit) == "" and grade(float("nan"), limit) == ""


def test_compass_points() -> None:
    assert [compass_point(h) for h in (0, 44, 46, 90, 180, 270, 359.9)] == [
        "N",
        "NE",
        "NE",
        "E",
        "S",
        "W",
        "N",
    ]


def test_options_from_cli_namespace() -> None:
    ns = argparse.Namespace(sim=True, verbose=0, command=None)
    opts = GuiOptions.from_any(ns)
    spec = opts.link_spec()
    assert spec.sim and spec.scenario == "figure-eight"
    assert opts.site() == sim_site_lat_lon_deg()  # the emulated unit's site, from the link
    assert opts.site() is not None
    assert spec.sim_process  # the GUI runs the emulated unit in a second process
    assert spec.nvm_dir == default_sim_nvm_dir() and spec.nvm_dir is not None
    assert GuiOptions(sim=True, sim_process=False).link_spec().sim_process is False
    assert GuiOptions.from_any(None).link_spec().sim is False
    assert GuiOptions(hci="tcp-client:127.0.0.1:1").link_spec().scenario is None
    # the emulated board's accelerometer errors, for the IMU tab (`compass-studio --sim
    # --accel-errors`), reach the emulated unit's link, and only it
    ns = argparse.Namespace(sim=True, accel_errors=True)
    assert GuiOptions.from_any(ns).link_spec().accel_errors is True
    assert GuiOptions(sim=False, accel_errors=True).link_spec().accel_errors is False


def test_lost_counts_are_red_only_when_nonzero() -> None:
    from compass_studio.gui.status_bar import _lost

    assert _lost(0) == "lost 0"
    assert "color:#cf222e" in _lost(3) and "lost 3" in _lost(3)


def test_display_ticks_make_up_an_overrun_and_drop_ticks_only_when_far_behind() -> None:
    from compass_studio.gui.display_clock import MIN_IDLE_S, next_tick

    period = 1.0 / 30.0
    due, wait = next_tick(0.0, 0.010, period)  # a 10 ms frame: the next tick on schedule
    assert due == pytest.approx(period) and wait == pytest.approx(period - 0.010)
    due, wait = next_tick(0.0, 0.050, period)  # overran by half a period: sooner, not skipped
    assert due == pytest.approx(period) and wait == pytest.approx(MIN_IDLE_S)
    # three long frames in a row keep the schedule (each next tick MIN_IDLE_S after the frame)
    due, ends = 0.0, 0.0
    for _ in range(3):
        ends = max(ends, due) + 0.045
        due, wait = next_tick(due, ends, period)
        ends += wait
    assert due == pytest.approx(3 * period) and wait == pytest.approx(MIN_IDLE_S)
    due, wait = next_tick(0.0, 0.200, period)  # six periods behind: start again from now
    assert due == pytest.approx(0.200 + MIN_IDLE_S) and wait == pytest.approx(MIN_IDLE_S)


def test_figure_gates_read_as_the_grades_are_given() -> None:
    """A figure on its limit is graded good, so the gate text says "≤", never "<"."""
    from compass_studio.calibration import LiveCalibrator
    from compass_studio.gui.calibration_panel import figure_rows
    from firmware_sim.world.physics import simulate

    rec = simulate("figure-eight", rate_hz=50.0, duration_s=30.0, seed=2)
    with LiveCalibrator(saturation_ut=1200.0) as calibrator:
        calibrator.feed(rec.mag_ut, rec.accel_mps2, t_s=rec.t_s, refit=False)
        snapshot = calibrator.refit_now().result(timeout=60)
    assert snapshot is not None
    graded = [row for row in figure_rows(snapshot.report) if row.gate.startswith("good")]
    assert len(graded) >= 6
    for row in graded:
        assert "≤" in row.gate and "<" not in row.gate, row
