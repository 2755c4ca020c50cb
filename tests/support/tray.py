"""Helpers for the tray tests (no tests here): a tray whose unit is powered off mid-run."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any


@contextlib.asynccontextmanager
async def tray_losing_a_unit(spec: Any, victim: int, after_s: float) -> AsyncIterator[Any]:
    """The real tray link; `after_s` into it, unit `victim` is powered off for good."""
    from compass_studio.device.link import open_link

    async with open_link(spec) as link:

        async def power_off() -> None:
            await asyncio.sleep(after_s)
            await link.emulated.peripherals[victim].close()

        task = asyncio.get_running_loop().create_task(power_off())
        try:
            yield link
        finally:
            task.cancel()
