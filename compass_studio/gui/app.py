"""Start the studio: the QApplication, the program's one asyncio loop (qasync) and the window.

Owns `run(options) -> int`, the GUI's entry point (the CLI's no-subcommand path calls it).
The qasync loop runs on the Qt GUI thread for the program's whole lifetime; BLE (bleak over
Bumble or the OS stack), the display clock and every command share it. When the window closes
the controller stops the stream, disconnects and closes the link before the loop ends.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import importlib
import json
import logging
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from compass_studio.gui.soak import SoakOptions

log = logging.getLogger(__name__)


#: the window size of a soak: a 1366x768 laptop screen less its task bar
SOAK_WINDOW_PX = (1366, 740)


def run(
    options: Any = None,
    *,
    argv: list[str] | None = None,
    soak: SoakOptions | None = None,
    json_out: bool = False,
) -> int:
    """Open the main window and run until it closes (or, with `soak`, run the soak and print
    its figures). `options`: a `GuiOptions`, the CLI's argparse namespace (its `sim`, `hci`,
    `scenario`, `seed`, `link_interval_ms`, `location` attributes are used where present), a
    dict or None. Returns the exit status."""
    import qasync
    from PySide6.QtWidgets import QApplication

    from compass_studio.gui.main_window import MainWindow
    from compass_studio.gui.options import GuiOptions

    opts = GuiOptions.from_any(options)
    app = QApplication.instance() or QApplication(argv if argv is not None else sys.argv[:1])
    assert isinstance(app, QApplication)
    app.setApplicationName("Compass Studio")
    app.setQuitOnLastWindowClosed(False)
    loop = qasync.QEventLoop(app)
    asyncio.set_event_loop(loop)

    if soak is not None:
        opts = dataclasses.replace(opts, auto_connect=True)

    async def main() -> int:
        if soak is not None:
            return await _soak(opts, soak, json_out=json_out)
        from compass_studio.gui.settings import restore_studio, save_studio

        closed = asyncio.Event()
        window = MainWindow(opts)
        window.sig_closed.connect(closed.set)
        window.resize(1600, 980)
        restore_studio(window)  # the last session's settings and layout
        window.show()
        await window.start_up()
        freeze_startup_objects()
        await closed.wait()
        save_studio(window)
        await window.controller.close()
        await _delete(window)
        return 0

    try:
        with loop:
            return int(loop.run_until_complete(main()))
    except KeyboardInterrupt:
        return 130
    finally:
        asyncio.set_event_loop(None)


#: imported before the freeze: the record store's SQLAlchemy, else imported at the first
#: write-back or record mid-stream, whose new objects then cost a 46-73 ms full collection
PRELOADED_MODULES = ("sqlalchemy", "sqlalchemy.dialects.sqlite")


def freeze_startup_objects() -> None:
    """Collect once, then move every object alive (modules, widgets, plot items: some 170,000)
    out of the collector's reach. Otherwise each full collection walks them all on the GUI
    thread: 40-160 ms, a stall of several frames, every time enough new objects survive."""
    for name in PRELOADED_MODULES:
        importlib.import_module(name)
    gc.collect()
    gc.freeze()


async def _soak(opts: Any, soak: SoakOptions, *, json_out: bool) -> int:
    from compass_studio.gui.main_window import MainWindow
    from compass_studio.gui.soak import SoakError, run_soak

    window = MainWindow(opts)
    window.resize(*SOAK_WINDOW_PX)
    window.show()
    freeze_startup_objects()
    try:
        result = await run_soak(window, soak)
    except SoakError as exc:
        sys.stderr.write(f"compass-studio: error: {exc}\n")
        return 1
    finally:
        await window.controller.close()
        window.close()
        await _delete(window)
    if json_out:
        sys.stdout.write(json.dumps(result, separators=(",", ":")) + "\n")
    else:
        sys.stdout.write("".join(f"{key}: {value}\n" for key, value in result.items()))
    return 0


async def _delete(window: Any) -> None:
    """Delete the window's Qt objects now, on the loop: left to Python's garbage collector, a
    window is destroyed at a random moment after its plot items' wrappers are gone."""
    window.deleteLater()
    await asyncio.sleep(0.05)
