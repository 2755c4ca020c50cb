"""Stalled tests for tests/test_timeouts.py, which runs them in a child pytest with a short
timeout (this file is not named test_*.py, so the suite never collects it by itself).
"""

from __future__ import annotations

import asyncio
import threading


async def test_waits_forever_on_asyncio() -> None:
    await asyncio.Event().wait()


def test_blocks_on_a_lock() -> None:
    threading.Event().wait()


def test_after_the_stalls() -> None:
    assert 1 + 1 == 2
