"""What the studio remembers between runs (QSettings): the last unit, the stream settings
(rate, filter, tilt, accelerometer data, mode), north, the site, the window layout (geometry,
dock and splitter state, plot window, tab) and the last folder a file dialog used.

Owns `open_settings`, `restore_studio` and `save_studio`. GUI thread. The settings live where
Qt keeps an application's settings for this user, unless `COMPASS_STUDIO_SETTINGS` names an
INI file (tests use a private one, never the user's). A value that does not fit (an old or
hand-edited file) is ignored, never an error: the widget keeps its default.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from PySide6.QtCore import QByteArray, QSettings
from PySide6.QtWidgets import QSplitter

from compass_studio.gui.north import North

if TYPE_CHECKING:
    from compass_studio.gui.main_window import MainWindow

SETTINGS_PATH_ENV = "COMPASS_STUDIO_SETTINGS"
ORGANISATION = "Compass Studio"
APPLICATION = "Compass Studio"
#: the keys written (tests check each one round-trips)
KEYS = (
    "unit/last_address",
    "stream/rate",
    "stream/filter",
    "stream/tilt",
    "stream/accel",
    "stream/mode",
    "north",
    "site",
    "window/geometry",
    "window/state",
    "window/splitter",
    "window/plot_window_s",
    "window/tab",
    "files/last_directory",
)


def open_settings() -> QSettings:
    path = os.environ.get(SETTINGS_PATH_ENV)
    if path:
        return QSettings(path, QSettings.Format.IniFormat)
    return QSettings(ORGANISATION, APPLICATION)


def _int(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def _bool(value: Any) -> bool | None:
    if isinstance(value, bool):
        return value
    if str(value).lower() in ("true", "1"):
        return True
    if str(value).lower() in ("false", "0"):
        return False
    return None


def save_studio(window: MainWindow, settings: QSettings | None = None) -> None:
    s = settings or open_settings()
    c = window.controller
    unit = c.session.unit if c.session is not None else None
    if unit is not None:
        s.setValue("unit/last_address", unit.address)
    controls = window.stream_controls
    s.setValue("stream/rate", controls.rate_edit.text().strip())
    s.setValue("stream/filter", controls.filter_box.isChecked())
    s.setValue("stream/tilt", controls.tilt_combo.currentIndex())
    s.setValue("stream/accel", controls.accel_combo.currentIndex())
    s.setValue("stream/mode", controls.mode_combo.currentIndex())
    s.setValue("stream/refresh", controls.refresh_combo.currentIndex())
    s.setValue("north", window.north_control.choice().value)
    s.setValue("site", window.site_panel.edit.text().strip())
    s.setValue("window/geometry", window.saveGeometry())
    s.setValue("window/state", window.saveState())
    splitter = window.centralWidget()
    if isinstance(splitter, QSplitter):
        s.setValue("window/splitter", splitter.saveState())
    s.setValue("window/plot_window_s", window.plot_toolbar.window_s())
    s.setValue("window/tab", window.tabs.currentIndex())
    s.setValue("files/last_directory", str(window.last_directory))
    s.sync()


def restore_studio(window: MainWindow, settings: QSettings | None = None) -> None:
    """Apply what was saved (before the window shows; the site before the first scan)."""
    s = settings or open_settings()
    controls = window.stream_controls
    rate = s.value("stream/rate")
    if isinstance(rate, str) and rate:
        controls.rate_edit.setText(rate)
    filter_on = _bool(s.value("stream/filter"))
    if filter_on is not None:
        controls.filter_box.setChecked(filter_on)
    for key, combo in (
        ("stream/tilt", controls.tilt_combo),
        ("stream/accel", controls.accel_combo),
        ("stream/mode", controls.mode_combo),
        ("stream/refresh", controls.refresh_combo),
    ):
        index = _int(s.value(key))
        if index is not None and 0 <= index < combo.count():
            combo.setCurrentIndex(index)
    north = s.value("north")
    if north in (n.value for n in North):
        window.north_control.set_choice(North(north))
    site = s.value("site")
    if isinstance(site, str) and site and window.options.location is None:
        window.site_panel.edit.setText(site)
        window.site_panel.apply_button.click()
    for key, restore in (
        ("window/geometry", window.restoreGeometry),
        ("window/state", window.restoreState),
    ):
        value = s.value(key)
        if isinstance(value, QByteArray):
            restore(value)
    splitter = window.centralWidget()
    value = s.value("window/splitter")
    if isinstance(splitter, QSplitter) and isinstance(value, QByteArray):
        splitter.restoreState(value)
    with contextlib.suppress(TypeError, ValueError):
        window.plot_toolbar.set_window_s(float(s.value("window/plot_window_s")))
    tab = _int(s.value("window/tab"))
    if tab is not None and 0 <= tab < window.tabs.count():
        window.tabs.setCurrentIndex(tab)
    folder = s.value("files/last_directory")
    if isinstance(folder, str) and folder and Path(folder).is_dir():
        window.last_directory = Path(folder)
    address = s.value("unit/last_address")
    window.last_unit_address = address if isinstance(address, str) and address else None
