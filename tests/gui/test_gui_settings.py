"""The studio remembers the last unit, stream settings, north, site, layout and last folder
(QSettings in a private INI file under the test's tmp_path, never the user's)."""

from __future__ import annotations

import os
from pathlib import Path

from pytestqt.qtbot import QtBot

from compass_studio.gui.main_window import MainWindow
from compass_studio.gui.north import North
from compass_studio.gui.options import GuiOptions
from compass_studio.gui.settings import (
    KEYS,
    SETTINGS_PATH_ENV,
    open_settings,
    restore_studio,
    save_studio,
)

from .conftest import close_window, open_window


async def test_settings_round_trip_in_a_private_file(qtbot: QtBot, tmp_path: Path) -> None:
    settings_path = Path(os.environ[SETTINGS_PATH_ENV])
    assert settings_path.parent == tmp_path  # the conftest's private file
    assert Path(open_settings().fileName()) == settings_path
    first: MainWindow = open_window(GuiOptions(), size_px=(1366, 740))
    try:
        controls = first.stream_controls
        controls.rate_edit.setText("25")
        controls.filter_box.setChecked(False)
        controls.tilt_combo.setCurrentIndex(1)  # gyro-aided, not the default
        controls.accel_combo.setCurrentIndex(1)
        controls.mode_combo.setCurrentIndex(0)
        controls.refresh_combo.setCurrentIndex(2)  # 1 Hz, not the unit's setting
        first.north_control.set_choice(North.TRUE)
        first.site_panel.edit.setText("-33.9000, 18.4000")
        first.plot_toolbar.set_window_s(120.0)
        first.tabs.setCurrentIndex(2)
        first.last_directory = tmp_path
        save_studio(first)
    finally:
        await close_window(first)
    stored = open_settings()
    missing = [k for k in KEYS if not stored.contains(k) and k != "unit/last_address"]
    assert missing == []
    stored.setValue("unit/last_address", "C1:DE:00:00:0A:11")
    stored.sync()

    second: MainWindow = open_window(GuiOptions(), size_px=(1366, 740))
    try:
        restore_studio(second)
        controls = second.stream_controls
        assert controls.rate_edit.text() == "25"
        assert not controls.filter_box.isChecked() and controls.tilt_combo.currentIndex() == 1
        assert controls.accel_combo.currentIndex() == 1 and controls.mode_combo.currentIndex() == 0
        assert controls.refresh_combo.currentIndex() == 2
        assert second.north_control.choice() is North.TRUE
        assert second.controller.site == (-33.9, 18.4)  # applied, not only typed
        assert second.heading_plot.north.is_true
        assert second.plot_toolbar.window_s() == 120.0 and second.heading_plot.window_s == 120.0
        assert second.tabs.currentIndex() == 2
        assert second.last_directory == tmp_path
        assert second.last_unit_address == "C1:DE:00:00:0A:11"
    finally:
        await close_window(second)


async def test_odd_values_are_ignored(qtbot: QtBot) -> None:
    stored = open_settings()
    for key, value in (
        ("stream/accel", "99"),
        ("stream/filter", "perhaps"),
        ("north", "sideways"),
        ("window/plot_window_s", "soon"),
        ("window/tab", "x"),
        ("files/last_directory", "/no/such/folder"),
    ):
        stored.setValue(key, value)
    stored.sync()
    window: MainWindow = open_window(GuiOptions())
    try:
        restore_studio(window)  # nothing raised, the defaults stay
        assert window.north_control.choice() is North.MAGNETIC
        assert window.stream_controls.filter_box.isChecked()
        assert window.last_directory == Path.home()
    finally:
        await close_window(window)
