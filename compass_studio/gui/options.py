"""What the studio was started with (`GuiOptions`) and the link it asks for. Qt-free, any thread.

Owns the translation from the CLI's argparse namespace (or keyword arguments) to a
`compass_studio.device.link.LinkSpec`. The GUI's emulated unit defaults to the `figure-eight`
motion so
a newcomer sees a live calibration at once; it runs in a second process (the link factory's
`sim_process`) so the GUI thread's paints cannot make it drop packets, and keeps its NVM in the
per-user directory (`link.default_sim_nvm_dir()`) so a calibration committed on one motion is
still there on the next. Everything the GUI knows about the emulator comes from `link`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from compass_studio.device.link import (
    LinkSpec,
    default_sim_nvm_dir,
    sim_scenarios,
    sim_site_lat_lon_deg,
)

#: The emulated unit's motion when the GUI starts with --sim and no scenario is given.
GUI_SIM_SCENARIO = "figure-eight"


@dataclass(frozen=True)
class GuiOptions:
    """Start-up options of the GUI (all optional)."""

    sim: bool = False
    hci: str | None = None
    scenario: str | None = None
    seed: int = 0
    link_interval_ms: float | None = None
    location: tuple[float, float] | None = None  # site latitude, longitude (deg)
    auto_connect: bool = False  # scan and connect to the first unit at start-up
    sim_process: bool = True  # the emulated unit in a second process (False: in-process)
    sim_nvm_dir: Path | None = None  # the emulated unit's NVM; None: default_sim_nvm_dir()
    hard_iron_step: tuple[float, float] | None = None  # (UT, S): the emulated board's change
    accel_errors: bool = False  # the emulated board's accelerometer errors (seeded)
    units: int = 1  # emulated units (a tray, for the batch): serials 0x0A11 on

    @classmethod
    def from_any(cls, value: Any) -> GuiOptions:
        """Accept a `GuiOptions`, an argparse namespace, a dict or None."""
        if isinstance(value, GuiOptions):
            return value
        if value is None:
            return cls()
        get = value.get if isinstance(value, dict) else lambda k, d=None: getattr(value, k, d)
        location = get("location", None)
        nvm_dir = get("sim_nvm_dir", None)
        step = get("hard_iron_step", None)
        return cls(
            sim=bool(get("sim", False)),
            hci=get("hci", None),
            scenario=get("scenario", None),
            seed=int(get("seed", 0) or 0),
            link_interval_ms=get("link_interval_ms", None),
            location=(float(location[0]), float(location[1])) if location else None,
            auto_connect=bool(get("auto_connect", False)),
            sim_process=bool(get("sim_process", True)),
            sim_nvm_dir=Path(nvm_dir) if nvm_dir else None,
            hard_iron_step=(float(step[0]), float(step[1])) if step else None,
            accel_errors=bool(get("accel_errors", False)),
            units=int(get("units", 1) or 1),
        )

    def link_spec(self, scenario: str | None = None) -> LinkSpec:
        """The link to open; `scenario` overrides the emulated unit's motion."""
        chosen = scenario or self.scenario or (GUI_SIM_SCENARIO if self.sim else None)
        return LinkSpec(
            sim=self.sim,
            hci=self.hci,
            scenario=chosen if self.sim else None,
            seed=self.seed,
            link_interval_ms=self.link_interval_ms if self.sim else None,
            sim_process=self.sim and self.sim_process,
            nvm_dir=(self.sim_nvm_dir or default_sim_nvm_dir()) if self.sim else None,
            hard_iron_step=self.hard_iron_step if self.sim else None,
            accel_errors=self.accel_errors and self.sim,
            units=self.units if self.sim else 1,
        )

    def site(self) -> tuple[float, float] | None:
        """The site to compare the field with: given, else the emulated unit's with --sim."""
        if self.location is not None:
            return self.location
        return sim_site_lat_lon_deg() if self.sim else None

    def with_scenario(self, scenario: str) -> GuiOptions:
        return replace(self, scenario=scenario)


def gui_sim_scenarios() -> tuple[str, ...]:
    """Motions the emulated unit offers (names only, for the device panel's chooser)."""
    return sim_scenarios() or (GUI_SIM_SCENARIO,)
