"""The studio's batch in a real window (offscreen Qt, qasync loop) against three emulated units
in-process on one virtual radio: Run batch scans, connects and calibrates every unit without a
click per unit; a tile per unit with its own serial; each gets a verdict; accepted units are
written and the written ones counted; a click on a tile puts its unit in the full views; a unit
powered off in the middle shows its tile as lost while the others finish; records carry
station, operator and batch.
"""

from __future__ import annotations

import asyncio

import pytest
from PySide6.QtCore import QPoint, Qt
from pytestqt.qtbot import QtBot

from compass_studio.device.session import SessionState
from compass_studio.files.records import RecordStore
from compass_studio.gui.batch_tiles import UnitTile
from compass_studio.gui.controller import Busy
from compass_studio.gui.main_window import MainWindow
from compass_studio.gui.options import GuiOptions

from .conftest import close_window, open_window, wait_until

pytest.importorskip("firmware_sim.device.unit")

UNITS = 3
VICTIM = 1  # the second unit (serial 0x0A12) is powered off in the middle


def _focused_serial(window: MainWindow) -> int | None:
    status = window.controller.unit_status
    return status.serial if status is not None else None


async def _click(qtbot: QtBot, tile: UnitTile) -> None:
    qtbot.mouseClick(tile, Qt.MouseButton.LeftButton, pos=QPoint(10, 10))
    await asyncio.sleep(0)


@pytest.mark.timeout(360)
async def test_a_batch_of_three_runs_without_a_click_per_unit(qtbot: QtBot) -> None:
    options = GuiOptions(sim=True, sim_process=False, units=UNITS, scenario="figure-eight")
    window: MainWindow = open_window(options, (1366, 740))
    c = window.controller
    panel = window.batch_panel
    try:
        await window.start_up()
        window.tabs.setCurrentWidget(panel)
        panel.duration.setValue(20)
        panel.write_box.setChecked(True)
        panel.station_edit.setText("line-2")
        panel.operator_edit.setText("eva")
        panel.batch_edit.setText("B-tiles")
        window.menu_actions["batch"].trigger()  # Unit > Run batch: the one click
        assert panel.runner.running and not panel.run_button.isEnabled()
        await wait_until(lambda: c.busy is Busy.BATCH, 10, "the studio busy with the batch")

        await wait_until(lambda: len(panel.tiles) == UNITS, 60, "a tile per unit")
        await wait_until(
            lambda: all(t.text("serial").startswith("0x") for t in panel.tiles.values()),
            60,
            "every tile showing its serial",
        )
        serials = {t.text("serial") for t in panel.tiles.values()}
        assert serials == {"0x00000A11", "0x00000A12", "0x00000A13"}
        await wait_until(
            lambda: all(t.text("link") == "live" for t in panel.tiles.values()),
            60,
            "every unit streaming",
        )

        # one unit in focus in the full views, another at a click
        await wait_until(lambda: _focused_serial(window) is not None, 30, "a unit in focus")
        tiles = list(panel.tiles.values())
        other = next(t for t in tiles if t.text("serial") != f"0x{_focused_serial(window):08X}")
        await _click(qtbot, other)
        assert f"0x{_focused_serial(window):08X}" == other.text("serial")
        assert f"serial {_focused_serial(window):#06x}" in window.device_panel.info.text()
        focused = c.session
        assert focused is not None and focused.unit is not None
        assert focused.unit.address == other.address
        # the batch owns every connection: no Disconnect of the unit in focus while it runs
        assert not window.device_panel.disconnect_button.isEnabled()
        await wait_until(lambda: window.heading_plot.points_drawn > 50, 30, "focus headings")
        third = next(t for t in tiles if t is not other)
        await _click(qtbot, third)
        assert f"0x{_focused_serial(window):08X}" == third.text("serial")
        assert c.session is not None and c.session is not focused

        # every unit gets a live verdict; the window still fits a 1366x768 laptop
        await wait_until(
            lambda: all(t.text("verdict").startswith("so far: ") for t in panel.tiles.values()),
            60,
            "a live verdict on every tile",
        )
        minimum = window.minimumSize().expandedTo(window.minimumSizeHint())
        assert minimum.width() <= 1366 and minimum.height() <= 740

        # the second unit's power goes off for good: its tile says lost, the others go on
        victim = panel.tiles["C1:DE:00:00:0A:12"]
        assert c.link is not None
        await c.link.emulated.peripherals[VICTIM].close()
        await wait_until(lambda: "lost" in victim.text("link"), 30, "the victim's tile lost")
        assert victim.text("rate") == "-"  # no rate shown without data
        await wait_until(
            lambda: all(
                t.text("rate").endswith(" Hz") for t in panel.tiles.values() if t is not victim
            ),
            30,
            "the others still streaming",
        )

        await wait_until(lambda: not panel.runner.running, 240, "the batch to finish")
        summary = panel.runner.summary
        assert summary is not None and len(summary.units) == UNITS
        assert victim.text("link") == "lost" and victim.toolTip()
        assert victim.text("verdict") == "-" and victim.text("written") == "-"
        others = [t for t in panel.tiles.values() if t is not victim]
        for tile in others:
            assert tile.text("link") == "done"
            assert tile.text("verdict") in ("good", "acceptable", "poor", "refused")
            accepted = tile.text("verdict") in ("good", "acceptable")
            assert tile.text("written") == ("yes" if accepted else "no")
        written = sum(t.text("written") == "yes" for t in panel.tiles.values())
        assert summary.written == written and summary.failed == 1
        assert f"{written} written, 1 failed" in panel.summary_label.text()
        assert c.busy is Busy.NONE and c.session is None and panel.run_button.isEnabled()

        with RecordStore(None) as store:
            stored = store.list(batch="B-tiles")
        assert sorted(r.serial for r in stored) == [0x0A11, 0x0A13]
        assert {(r.station, r.operator) for r in stored} == {("line-2", "eva")}
        assert sum(r.written for r in stored) == written
    finally:
        await close_window(window)


async def test_a_bad_batch_label_is_refused_with_a_message_and_nothing_runs(qtbot: QtBot) -> None:
    options = GuiOptions(sim=True, sim_process=False, units=2)
    window: MainWindow = open_window(options)
    panel = window.batch_panel
    try:
        panel.station_edit.setText("x" * 200)
        panel.run_button.click()
        await wait_until(lambda: not panel.runner.running, 10, "the batch refused")
        assert "--station" in window.message.text() and "128" in window.message.text()
        assert panel.run_button.isEnabled() and not panel.tiles
        assert window.controller.link is None  # nothing was opened
    finally:
        await close_window(window)


async def test_stop_ends_every_unit_of_a_running_batch(qtbot: QtBot) -> None:
    options = GuiOptions(sim=True, sim_process=False, units=2)
    window: MainWindow = open_window(options)
    c = window.controller
    panel = window.batch_panel
    try:
        window.tabs.setCurrentWidget(panel)
        panel.duration.setValue(300)
        panel.batch_edit.setText("B-stopped")
        panel.run_button.click()
        await wait_until(
            lambda: (
                len(panel.tiles) == 2
                and all(t.text("link") == "live" for t in panel.tiles.values())
            ),
            60,
            "both units streaming",
        )
        sessions = [run.session for run in panel.runner.runs.values()]
        panel.stop_button.click()
        await wait_until(lambda: not panel.runner.running, 30, "the batch to stop")
        assert all(s.state is SessionState.CLOSED for s in sessions), [s.state for s in sessions]
        assert c.busy is Busy.NONE and c.session is None
        assert "stopped" in panel.summary_label.text() and panel.run_button.isEnabled()
        with RecordStore(None) as store:
            assert store.list(batch="B-stopped") == []
    finally:
        await close_window(window)


def test_a_tile_sets_its_labels_only_when_their_text_changes(
    qtbot: QtBot, monkeypatch: pytest.MonkeyPatch
) -> None:
    from PySide6.QtWidgets import QLabel

    from compass_studio.gui.batch_runner import TileState

    tile = UnitTile("C1:DE:00:00:0A:11", "Oloni-0A11")
    qtbot.addWidget(tile)
    state = TileState("0x00000A11", "live", "50 Hz", "40 %", "so far: poor", "-", "poor")
    tile.show_state(state)
    calls: list[str] = []
    original = QLabel.setText
    monkeypatch.setattr(
        QLabel, "setText", lambda self, text: (calls.append(text), original(self, text))
    )
    tile.show_state(state)  # the same texts: nothing is set
    assert calls == []
    tile.show_state(TileState("0x00000A11", "live", "50 Hz", "52 %", "so far: poor", "-", "poor"))
    assert calls == ["coverage 52 %"]
    assert tile.text("coverage") == "52 %" and tile.text("verdict") == "so far: poor"
