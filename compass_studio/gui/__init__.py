"""The Compass Studio desktop GUI (PySide6 + pyqtgraph) over the Qt-free model.

`main(sim=...)` is what `compass-studio` (no subcommand) calls; `app.run(options)` builds the
QApplication, the one qasync event loop and the main window. Importing this package does not
import Qt: the heavy imports happen inside `main`.
"""

from __future__ import annotations

from typing import Any


def main(sim: bool = False, *, soak: Any = None, json_out: bool = False, **options: Any) -> int:
    """Open the studio and run until its window closes; returns the exit status.

    `sim`: offer the emulated unit. `soak`: a `gui.soak.SoakOptions` (run the soak instead,
    print its figures; `json_out`: as one JSON line). Other keyword arguments are `GuiOptions`
    fields (hci, scenario, seed, link_interval_ms, location, auto_connect).
    """
    from compass_studio.gui.app import run
    from compass_studio.gui.options import GuiOptions

    return run(GuiOptions(sim=sim, **options), soak=soak, json_out=json_out)


__all__ = ["main"]
