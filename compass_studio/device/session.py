"""The stream session model: one connected unit, its configuration and its decoded streams.

Owns connect / configure (rate, filter, accelerometer data, raw stream, tilt source, buffer
refresh) / start / stop / reconnect for one unit through a `compass_studio.device.link.Link`
(bleak public API only), and the decoded data: preallocated numpy ring buffers for headings,
raw sensor records, accelerometer records and status reads, per-stream loss counters
(protocol's `CounterTracker`), latency (only where the link can tell when a sample was
produced: the emulator), reconnects.

Used by the CLI now and the GUI later; no Qt import. Everything runs on the program's one
asyncio loop: notification callbacks only decode and append; consumers pull copies
(`headings.since(...)`, `stats()`) on their own schedule. Rings are sized for `capacity_s` of
samples at the maximum rate; a consumer that reads less often loses the oldest rows (the ring
tells it how many).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import enum
import logging
import math
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass

import numpy as np
from bleak import BleakClient
from bleak.exc import BleakError

from compass_studio.device.client import CompassClient, Stream
from compass_studio.device.link import FoundUnit, Link, LinkError
from compass_studio.device.ringbuffer import RingBuffer
from protocol.control import TiltMode
from protocol.counters import CounterTracker
from protocol.errors import ProtocolError
from protocol.gatt import HEADINGS_PER_PACKET, RATE_MAX_HZ, RATE_MIN_HZ
from protocol.messages import (
    AccelFrame,
    AccelMode,
    Ctrl,
    HeadingPacket,
    Interval,
    RawFrame,
    Refresh,
    Status,
)

log = logging.getLogger(__name__)

# Ring columns (float64). Counters are the unit's 32-bit sample counters, unwrapped.
HEADING_FIELDS = ("run", "counter", "heading_deg", "arrival_s")
RAW_FIELDS = (
    "run",
    "counter",
    "mx",
    "my",
    "mz",
    "ax",
    "ay",
    "az",
    "gx",
    "gy",
    "gz",
    "arrival_s",
)  # counts; gyro NaN = not measured
ACCEL_FIELDS = ("run", "counter", "x", "y", "z", "arrival_s")  # m/s^2 or deg (config.accel)
STATUS_FIELDS = (
    "run",
    "arrival_s",
    "calibration_state",
    "fit_status",
    "fit_error_pct",
    "field_ut",
    "flags",
    "buffer_count",
    "samples_produced",
    "samples_dropped",
)


#: The one reconnect schedule of the studio and the CLI: the first try 0.5 s after the link is
#: lost, then doubling, at most 2 s between tries, for as long as the connection is wanted.
RECONNECT_FIRST_DELAY_S = 0.5
RECONNECT_MAX_DELAY_S = 2.0
#: How long one reconnect try looks for the unit's advertising before it counts as failed.
RECONNECT_FIND_TIMEOUT_S = 3.0

#: Given the link that failed, returns a usable link (the same one, or a reopened transport).
Relink = Callable[[Link], Awaitable[Link]]


def reconnect_delays_s() -> Iterator[float]:
    """Seconds to wait before each reconnect try: 0.5, 1, 2, 2, 2, ..."""
    delay_s = RECONNECT_FIRST_DELAY_S
    while True:
        yield delay_s
        delay_s = min(delay_s * 2.0, RECONNECT_MAX_DELAY_S)


class SessionState(enum.Enum):
    IDLE = "idle"
    CONNECTED = "connected"
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    CLOSED = "closed"


class SessionError(Exception):
    """The unit refused something or the link failed (message names the step)."""


@dataclass(frozen=True)
class StreamConfig:
    """What to ask the unit for."""

    rate_hz: int
    filter_on: bool = True
    accel: AccelMode = AccelMode.OFF
    raw: bool = False
    gyro_tilt: bool = False
    #: the tilt source; None: `gyro_tilt` says (gyro-aided or accelerometer tilt)
    tilt: TiltMode | None = None
    #: compass_refresh (Hz, 0 = off) while the stream is off; None: leave the unit's setting.
    #: Written at every start, since a unit that restarted is back at its default.
    refresh_hz: int | None = None

    def __post_init__(self) -> None:
        if not RATE_MIN_HZ <= self.rate_hz <= RATE_MAX_HZ:
            raise ValueError(f"rate {self.rate_hz} Hz is outside {RATE_MIN_HZ}-{RATE_MAX_HZ} Hz")
        if self.refresh_hz is not None:
            try:
                Refresh(self.refresh_hz)
            except ProtocolError as exc:
                raise ValueError(str(exc)) from None

    @property
    def tilt_mode(self) -> TiltMode:
        if self.tilt is not None:
            return TiltMode(self.tilt)
        return TiltMode.GYRO if self.gyro_tilt else TiltMode.ACCEL

    def ctrl(self, *, streaming: bool) -> Ctrl:
        return Ctrl.with_tilt(
            self.tilt_mode,
            streaming=streaming,
            filter_on=self.filter_on,
            accel_mode=self.accel,
            raw_on=self.raw,
        )


@dataclass(frozen=True)
class StreamStats:
    """Summary figures of the session so far (NaN where not measurable).

    received / lost: samples of compass_data, lost counted by the sample counters (raw_* and
    accel_* likewise for their streams), over all runs. rate_hz: samples per second of the
    current run (since the last start or rate change) between the first and the last heading
    packet's arrival. latency: arrival loop time of a heading packet minus the time
    the unit produced the newest of its 8 samples (the FIFO's own 8-sample delay is not
    included); only the emulator can tell production times, so elsewhere NaN.
    """

    received: int
    lost: int
    rate_hz: float
    latency_ms_p50: float
    latency_ms_p99: float
    reconnects: int
    latency_measurable: bool
    raw_received: int
    raw_lost: int
    accel_received: int
    accel_lost: int
    bad_packets: int


class _StreamCounter:
    """Loss counting and run numbering of one notification stream (protocol's CounterTracker).

    A run is one stretch of the unit's counter from 0: `start` (the client started the
    stream, also for a new rate: the session stops and starts), or a restart the tracker
    detects on its own (a stop/start the client did not see).
    """

    def __init__(self, bits: int) -> None:
        self.bits = bits
        self.tracker = CounterTracker(bits, expect_start=True)
        self.run = 0
        self._received_before = 0
        self._lost_before = 0

    @property
    def received(self) -> int:
        return self._received_before + self.tracker.received

    @property
    def lost(self) -> int:
        return self._lost_before + self.tracker.lost

    def start(self, run: int) -> None:
        self.tracker.restart()
        self.run = run

    def join(self, run: int) -> None:
        """The stream is switched on in the middle of run `run`: nothing before it is lost."""
        self._received_before += self.tracker.received
        self._lost_before += self.tracker.lost
        self.tracker = CounterTracker(self.bits)
        self.run = run

    def feed(self, counter: int, n: int) -> tuple[int, int]:
        """Account one packet; (run, unwrapped counter of its first sample)."""
        restarts = self.tracker.restarts
        self.tracker.feed(counter, n)
        self.run += self.tracker.restarts - restarts
        return self.run, self.tracker.last_counter or 0


class StreamSession:
    """One unit's stream session (see module docstring). Use `async with` or call `close()`.

    Construct it on the running loop. Typical use: `connect()`, `start(StreamConfig(...))`,
    pull `headings` / `raw` / `accel` rings and `stats()`, `stop()`, `close()`.
    """

    def __init__(
        self,
        link: Link,
        *,
        capacity_s: float = 120.0,
        auto_reconnect: bool = True,
        max_reconnect_attempts: int | None = None,
        relink: Relink | None = None,
    ) -> None:
        self._link = link
        n = int(capacity_s * RATE_MAX_HZ)
        self.headings = RingBuffer(n, len(HEADING_FIELDS))
        self.raw = RingBuffer(n, len(RAW_FIELDS))
        self.accel = RingBuffer(n, len(ACCEL_FIELDS))
        self.status = RingBuffer(max(64, int(capacity_s * 10)), len(STATUS_FIELDS))
        self._latency_ms = RingBuffer(n // HEADINGS_PER_PACKET + 1, 1)
        self.state = SessionState.IDLE
        self.unit: FoundUnit | None = None
        self.config: StreamConfig | None = None
        self._client: BleakClient | None = None
        self._compass: CompassClient | None = None
        self._auto_reconnect = auto_reconnect
        self._max_attempts = max_reconnect_attempts
        self._relink = relink
        self._reconnect_task: asyncio.Task[None] | None = None
        self._closing = False
        self._stream_wanted = False
        self.reconnects = 0
        #: unexpected disconnects (link losses) so far
        self.link_losses = 0
        #: outages as (lost, back) loop times; back is None while the link is still down
        self.outages: list[tuple[float, float | None]] = []
        #: tries of the reconnect in progress, the loop time of the next one, the last failure
        self.reconnect_attempts = 0
        self.next_reconnect_s: float | None = None
        self.last_reconnect_error = ""
        # Run numbers: +1 at every (re)start of the stream, when the unit's counters restart at
        # 0. start() (also for a new rate) begins a run; a restart the client did not ask for
        # is detected per stream by its counter tracker.
        self._epoch = 0
        self.bad_packets = 0
        self._data = _StreamCounter(32)
        self._raw = _StreamCounter(16)
        self._accel = _StreamCounter(32)
        # effective rate of the current run: its first packet's arrival and received count
        self._rate_run = -1
        self._run_first_arrival_s = math.nan
        self._run_first_received = 0
        self._last_arrival_s = math.nan
        # heading packets whose production time the link did not know yet (side channel of a
        # second-process emulator lags the packet): (counter, arrival s), retried per packet
        self._latency_pending: collections.deque[tuple[int, float]] = collections.deque(maxlen=64)
        self._loop_time = asyncio.get_running_loop().time

    # ---------------------------------------------------------------- lifecycle

    async def __aenter__(self) -> StreamSession:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def compass(self) -> CompassClient:
        """The compass service's client on the current connection (SessionError if none)."""
        if self._compass is None:
            raise SessionError("not connected")
        return self._compass

    @property
    def client(self) -> CompassClient:
        """The same as `compass` (the name callers of the write-back use)."""
        return self.compass

    def _connection(self) -> BleakClient:
        if self._client is None:
            raise SessionError("not connected")
        return self._client

    @property
    def link(self) -> Link:
        return self._link

    async def connect(self, address: str | None = None, *, timeout_s: float = 10.0) -> FoundUnit:
        """Find the unit (by address, or the first advertising the service) and connect."""
        unit = await self._link.find(address, timeout_s=timeout_s)
        client = self._link.client(
            unit, disconnected_callback=self._on_disconnected, timeout_s=timeout_s
        )
        try:
            await client.connect()
        except (TimeoutError, BleakError, OSError) as exc:
            raise SessionError(f"connect to {unit.name} ({unit.address}) failed: {exc}") from exc
        self._client = client
        self._compass = CompassClient(client)
        self.unit = unit
        self.state = SessionState.CONNECTED
        log.info("connected to %s (%s), MTU %d", unit.name, unit.address, client.mtu_size)
        return unit

    async def close(self) -> None:
        """Stop streaming if possible and disconnect; idempotent."""
        self._closing = True
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reconnect_task
        client = self._client
        if client is not None and client.is_connected:
            if self.state is SessionState.STREAMING and self.config is not None:
                with contextlib.suppress(BleakError, asyncio.TimeoutError, OSError):
                    await self.compass.write_ctrl(self.config.ctrl(streaming=False))
            with contextlib.suppress(BleakError, asyncio.TimeoutError, OSError):
                await client.disconnect()
        self.state = SessionState.CLOSED

    # ---------------------------------------------------------------- commands

    async def read_status(self) -> Status:
        """Read compass_status, append it to the status ring and return it."""
        status = await self.compass.read_status()
        self.status.append(
            (
                self.run,
                self._loop_time(),
                int(status.calibration_state),
                status.fit_status,
                math.nan if status.fit_error_pct is None else status.fit_error_pct,
                math.nan if status.field_ut is None else status.field_ut,
                int(status.flags),
                status.buffer_count,
                status.samples_produced,
                status.samples_dropped,
            )
        )
        return status

    async def start(self, config: StreamConfig) -> None:
        """Configure the unit (rate, then ctrl) and start streaming; subscribes first.

        If the stream is on, it is stopped first (a new run: every counter restarts at 0)."""
        old = self.config
        if self.state is SessionState.STREAMING and old is not None:
            try:
                await self.compass.write_ctrl(old.ctrl(streaming=False))
            except BleakError as exc:
                raise SessionError(f"the unit refused to stop the stream: {exc}") from exc
            self.state = SessionState.CONNECTED
        self.config = config
        self._stream_wanted = True
        await self._subscribe(config)
        try:
            if config.refresh_hz is not None:
                await self.compass.write_refresh(Refresh(config.refresh_hz))
            await self.compass.write_interval(Interval(config.rate_hz))
            # After the Write Response of a stop, no notification of the old run follows (ATT
            # keeps the order), and the unit is stopped, so the interval write restarts
            # nothing; the counter starts at 0 at the ctrl write below, on every stream.
            self._begin_run()
            await self.compass.write_ctrl(config.ctrl(streaming=True))
        except BleakError as exc:
            raise SessionError(f"the unit refused the stream settings: {exc}") from exc
        self.state = SessionState.STREAMING

    async def reconfigure(self, config: StreamConfig) -> None:
        """Change settings while streaming (GUI controls).

        A new rate restarts the unit's compass (PROTOCOL.md sec. 6: "exactly as a stop followed
        by a start"), so the session does exactly that: ctrl off, interval, ctrl on with the new
        bits. Every stream is then on when the counter restarts, so all start at counter 0 and
        nothing is counted lost. (Writing the interval while streaming and the new bits after it
        would restart the counter at the interval write while a newly enabled raw/accel stream
        only began at the ctrl write: its first samples of the run were counted lost.)
        Filter/accel/raw/tilt changes alone do not restart the counter."""
        if self.state is not SessionState.STREAMING or self.config is None:
            await self.start(config)
            return
        old = self.config
        if config.rate_hz != old.rate_hz:
            await self.start(config)  # stops first
            return
        run = self.run
        if config.raw and not old.raw:
            self._raw.join(run)
            await self.compass.subscribe(Stream.RAW, self._on_raw)
        if config.accel is not AccelMode.OFF and old.accel is AccelMode.OFF:
            self._accel.join(run)
            await self.compass.subscribe(Stream.ACCEL, self._on_accel)
        try:
            self.config = config
            await self.compass.write_ctrl(config.ctrl(streaming=True))
        except BleakError as exc:
            self.config = old
            raise SessionError(f"the unit refused the new settings: {exc}") from exc

    async def stop(self) -> None:
        """Stop streaming (the unit keeps its settings)."""
        self._stream_wanted = False
        if self.config is not None and self._client is not None and self._client.is_connected:
            await self.compass.write_ctrl(self.config.ctrl(streaming=False))
        if self.state is SessionState.STREAMING:
            self.state = SessionState.CONNECTED

    async def _subscribe(self, config: StreamConfig) -> None:
        await self.compass.subscribe(Stream.HEADINGS, self._on_data)
        if config.raw:
            await self.compass.subscribe(Stream.RAW, self._on_raw)
        if config.accel is not AccelMode.OFF:
            await self.compass.subscribe(Stream.ACCEL, self._on_accel)

    async def unsubscribe(self) -> None:
        """Stop every notification stream of the connection (best effort; none: no-op)."""
        if self._compass is not None:
            await self._compass.unsubscribe_all()

    @property
    def run(self) -> int:
        """The current run of the heading stream (1 after the first start)."""
        return self._data.run

    def _begin_run(self) -> None:
        self._epoch += 1
        for counter in (self._data, self._raw, self._accel):
            counter.start(self._epoch)

    # ---------------------------------------------------------------- notification callbacks

    def _on_data(self, data: bytearray) -> None:
        now = self._loop_time()
        try:
            packet = HeadingPacket.from_bytes(bytes(data))
        except ProtocolError:
            self.bad_packets += 1
            return
        run, first = self._data.feed(packet.first_counter, HEADINGS_PER_PACKET)
        self._epoch = max(self._epoch, run)
        if self._raw.run == run:
            self._raw.tracker.anchor(first)
        rows = np.empty((HEADINGS_PER_PACKET, len(HEADING_FIELDS)))
        rows[:, 0] = run
        rows[:, 1] = first + np.arange(HEADINGS_PER_PACKET)
        rows[:, 2] = [math.nan if h is None else h for h in packet.headings_deg]
        rows[:, 3] = now
        self.headings.extend(rows)
        if run != self._rate_run:
            self._rate_run = run
            self._run_first_arrival_s = now
            self._run_first_received = self._data.received
            self._latency_pending.clear()  # counters of another run
        self._last_arrival_s = now
        if self._link.latency_measurable:
            self._measure_latency(packet.first_counter, now)

    def _measure_latency(self, counter: int, arrival_s: float) -> None:
        pending = self._latency_pending
        pending.append((counter, arrival_s))
        while pending:
            first_counter, arrived_s = pending[0]
            produced = self._link.heading_packet_produced_s(first_counter)
            if produced is None:
                if arrival_s - arrived_s < 1.0:
                    break  # not known yet: retry with the next packet
            else:
                self._latency_ms.append(((arrived_s - produced) * 1000.0,))
            pending.popleft()

    def _on_raw(self, data: bytearray) -> None:
        now = self._loop_time()
        try:
            frame = RawFrame.from_bytes(bytes(data))
        except ProtocolError:
            self.bad_packets += 1
            return
        n = len(frame.records)
        run, first = self._raw.feed(frame.first_counter_lo, n)
        rows = np.empty((n, len(RAW_FIELDS)))
        rows[:, 0] = run
        rows[:, 1] = first + np.arange(n)
        for k, rec in enumerate(frame.records):
            rows[k, 2:5] = rec.mag_counts
            rows[k, 5:8] = rec.accel_counts
            rows[k, 8:11] = math.nan if rec.gyro_counts is None else rec.gyro_counts
        rows[:, 11] = now
        self.raw.extend(rows)

    def _on_accel(self, data: bytearray) -> None:
        now = self._loop_time()
        config = self.config
        if config is None:
            return
        try:
            frame = AccelFrame.from_bytes(bytes(data), config.accel)
        except ProtocolError:
            self.bad_packets += 1
            return
        values = frame.values
        n = len(values)
        run, first = self._accel.feed(frame.first_counter, n)
        rows = np.empty((n, len(ACCEL_FIELDS)))
        rows[:, 0] = run
        rows[:, 1] = first + np.arange(n)
        rows[:, 2:5] = values
        rows[:, 5] = now
        self.accel.extend(rows)

    # ---------------------------------------------------------------- reconnect

    def declare_link_lost(self, reason: str) -> None:
        """The caller knows the link is gone (its transport process died) before any
        disconnect event: handle it as one (reconnect on the schedule)."""
        if self._client is not None and self.state not in (
            SessionState.IDLE,
            SessionState.CLOSED,
            SessionState.RECONNECTING,
        ):
            log.warning("link lost: %s", reason)
            self.last_reconnect_error = reason
            self._on_disconnected(self._client)

    def _on_disconnected(self, _client: BleakClient) -> None:
        if self._closing or self.state in (SessionState.CLOSED, SessionState.RECONNECTING):
            return
        was_streaming = self.state is SessionState.STREAMING
        log.warning("unit disconnected%s", " while streaming" if was_streaming else "")
        self.link_losses += 1
        self.outages.append((self._loop_time(), None))
        if self._auto_reconnect and self._reconnect_task is None:
            self.state = SessionState.RECONNECTING
            self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect())
        else:
            self.state = SessionState.IDLE

    async def _reconnect(self) -> None:
        """Try again on the one schedule (`reconnect_delays_s`) until connected, closed,
        `stop_reconnecting()`, or `max_reconnect_attempts` tries."""
        self.reconnect_attempts = 0
        try:
            for attempt, delay_s in enumerate(reconnect_delays_s(), start=1):
                if self._max_attempts is not None and attempt > self._max_attempts:
                    break
                self.next_reconnect_s = self._loop_time() + delay_s
                await asyncio.sleep(delay_s)
                self.next_reconnect_s = None
                self.reconnect_attempts = attempt
                try:
                    await self._reconnect_once()
                except (TimeoutError, SessionError, LinkError, BleakError, OSError) as exc:
                    self.last_reconnect_error = str(exc) or type(exc).__name__
                    log.warning("reconnect try %d failed: %s", attempt, self.last_reconnect_error)
                    continue
                self.reconnects += 1
                self._mark_back()
                log.warning("reconnected (try %d)", attempt)
                return
            self.state = SessionState.IDLE
            log.error("gave up reconnecting after %d tries", self.reconnect_attempts)
        finally:
            self.next_reconnect_s = None
            self._reconnect_task = None

    async def _reconnect_once(self) -> None:
        if self._relink is not None:
            self._link = await self._relink(self._link)
        address = self.unit.address if self.unit else None
        await self.connect(address, timeout_s=RECONNECT_FIND_TIMEOUT_S)
        self.state = SessionState.RECONNECTING  # until the stream is back on too
        if not (self._stream_wanted and self.config is not None):
            self.state = SessionState.CONNECTED
            return
        try:
            await self.start(self.config)
        except BaseException:
            with contextlib.suppress(BleakError, TimeoutError, OSError):
                await self._connection().disconnect()
            self.state = SessionState.RECONNECTING
            raise

    def _mark_back(self) -> None:
        if self.outages and self.outages[-1][1] is None:
            self.outages[-1] = (self.outages[-1][0], self._loop_time())

    @property
    def last_arrival_s(self) -> float:
        """Loop time the newest heading packet arrived (NaN: none yet)."""
        return self._last_arrival_s

    @property
    def reconnecting(self) -> bool:
        return self._reconnect_task is not None

    async def stop_reconnecting(self) -> None:
        """Give up the reconnect in progress (the user said so): the session goes idle."""
        task = self._reconnect_task
        if task is None:
            return
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        self.state = SessionState.IDLE

    async def wait_reconnected(self) -> None:
        """Wait for a reconnect in progress (if any) to finish."""
        task = self._reconnect_task
        if task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(task)

    # ---------------------------------------------------------------- figures

    def stats(self) -> StreamStats:
        rate = math.nan
        span_s = self._last_arrival_s - self._run_first_arrival_s
        if span_s > 0 and self._rate_run == self.run:
            rate = (self._data.received - self._run_first_received) / span_s
        lat = self._latency_ms.latest()[:, 0]
        p50 = float(np.percentile(lat, 50)) if lat.size else math.nan
        p99 = float(np.percentile(lat, 99)) if lat.size else math.nan
        return StreamStats(
            received=self._data.received,
            lost=self._data.lost,
            rate_hz=rate,
            latency_ms_p50=p50,
            latency_ms_p99=p99,
            reconnects=self.reconnects,
            latency_measurable=self._link.latency_measurable,
            raw_received=self._raw.received,
            raw_lost=self._raw.lost,
            accel_received=self._accel.received,
            accel_lost=self._accel.lost,
            bad_packets=self.bad_packets,
        )
