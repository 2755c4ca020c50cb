"""Stalled GUI tests for tests/test_timeouts.py, which runs them in a child pytest with a short
timeout (this file is not named test_*.py, so the suite never collects it by itself).
"""

from __future__ import annotations

import asyncio
import threading


async def test_waits_forever_on_an_idle_qt_loop() -> None:
    await asyncio.Event().wait()  # nothing ever sets it: the qasync loop idles inside Qt


async def test_blocks_the_qt_loop() -> None:
    threading.Event().wait()  # the loop's own thread is stuck: no callback ever runs


def test_after_the_stall() -> None:
    assert 1 + 1 == 2
