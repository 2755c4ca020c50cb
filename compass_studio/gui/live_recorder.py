"""Recording the live stream from the studio into the raw recording format (raw mode) or the
heading CSV (heading-only mode), with the `stream` command's writers and sinks: the same files
`compass-studio stream --out` writes, nothing new.

Owns `LiveRecorder` and `recording_metadata`. Qt-free; runs on the asyncio loop's thread (it
reads the session's rings, which are not thread-safe): the window's record panel calls
`drain()` a few times a second and `finish()` once. Rows go to an atomically opened temporary
file next to the target, handed to the OS at every drain and fsynced every `FSYNC_PERIOD_S`;
the target appears when the recording is finished, and a failed recording leaves no file.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from compass_studio.device.reader import StreamReader
from compass_studio.device.session import SessionState, StreamSession
from compass_studio.files.recording import open_heading_csv_writer, open_raw_recording_writer
from compass_studio.files.streamsink import HeadingSink, RawSink, heading_extra_columns
from compass_studio.jobs.stream import CALIBRATION_NAMES
from protocol import AccelMode, Status
from protocol.control import TiltMode

#: the file's rows reach the disk (fsync) this often (s); the OS gets them at every drain
FSYNC_PERIOD_S = 5.0
FloatArray = npt.NDArray[np.float64]
_ACCEL_NAMES = {AccelMode.OFF: "off", AccelMode.MPS2: "mps2", AccelMode.DEGREES: "deg"}


class RecorderError(Exception):
    """The recording cannot start or go on (the message says why, in one line)."""


@dataclass(frozen=True)
class RecordingProgress:
    path: Path
    rows: int
    duration_s: float
    size_bytes: int
    mode: str  # raw | heading

    def text(self) -> str:
        size = self.size_bytes / 1e6
        return (
            f"● REC {self.duration_s:6.1f} s, {size:.2f} MB, {self.rows} rows ({self.mode}) "
            f"→ {self.path.name}"
        )


def recording_metadata(
    session: StreamSession,
    status: Status | None,
    site: tuple[float, float] | None,
    started: dt.datetime,
) -> dict[str, object]:
    """The `stream` command's metadata lines, from the studio's session and its last status."""
    config = session.config
    if config is None:
        raise RecorderError("start a stream first: there is nothing to record")
    unit = session.unit
    meta: dict[str, object] = {
        "source": f"compass-studio studio, {session.link.spec.description}",
        "unit": unit.name if unit else "unknown",
        "address": unit.address if unit else "unknown",
        "serial": f"0x{status.serial:08X}" if status else "unknown",
        "firmware": status.firmware_text if status else "unknown",
        "rate": config.rate_hz,
        "filter": "on" if config.filter_on else "off",
        "tilt": config.tilt_mode.label,
        "accel": _ACCEL_NAMES[config.accel],
        "mode": "raw" if config.raw else "heading",
        "calibration": CALIBRATION_NAMES.get(status.calibration_state, "unknown")
        if status
        else "unknown",
        "location": "unknown" if site is None else f"{site[0]:.6f},{site[1]:.6f}",
        "date": started.date().isoformat(),
        "start_time": started.isoformat(timespec="milliseconds"),
    }
    return meta


class LiveRecorder:
    """One recording of `session`'s stream from now on, into `path`."""

    def __init__(self, session: StreamSession, path: Path, metadata: dict[str, object]) -> None:
        config = session.config
        if config is None or session.state is not SessionState.STREAMING:
            raise RecorderError("start a stream first: there is nothing to record")
        if path.is_dir():
            raise RecorderError(f"{path} is a directory")
        self.session = session
        self.config = config
        self.path = path
        self.mode = "raw" if config.raw else "heading"
        self._stack = contextlib.ExitStack()
        accel = _ACCEL_NAMES[config.accel]
        try:
            if config.raw:
                raw_writer = self._stack.enter_context(
                    open_raw_recording_writer(
                        path,
                        with_gyro=config.tilt_mode is not TiltMode.ACCEL,
                        extra_columns=RawSink.EXTRA_COLUMNS,
                        metadata=metadata,
                    )
                )
                self.sink: RawSink | HeadingSink = RawSink(raw_writer, config.rate_hz)
            else:
                heading_writer = self._stack.enter_context(
                    open_heading_csv_writer(
                        path, extra_columns=heading_extra_columns(accel), metadata=metadata
                    )
                )
                self.sink = HeadingSink(heading_writer, config.rate_hz, accel)
        except OSError as exc:
            self._stack.close()
            raise RecorderError(f"cannot write {path}: {exc.strerror or exc}") from None
        # from now on: every row appended after this point, exactly once, in stream time
        self._reader = StreamReader(session, skip_held=True)
        self._first_t_s = math.nan
        self._last_fsync_s = time.monotonic()
        self.finished = False

    @property
    def missed(self) -> int:
        """Rows the session's rings overwrote before the recorder read them."""
        return sum(self._reader.missed.values())

    def drain(self, *, final: bool = False) -> None:
        """Write what arrived since the last drain; RecorderError if the stream changed."""
        if self.session.config is not self.config:
            raise RecorderError("the stream was restarted with other settings")
        new = self._reader.read(final=final)
        try:
            if isinstance(self.sink, RawSink):
                self.sink.pull(new.headings, new.raw)
            else:
                self.sink.pull(new.headings, new.accel, new.status)
            self.sink.writer.flush()
            if time.monotonic() - self._last_fsync_s >= FSYNC_PERIOD_S:
                self._last_fsync_s = time.monotonic()
                os.fsync(self.sink.writer.fileno())
        except OSError as exc:
            self.abort()
            raise RecorderError(f"writing {self.path} failed: {exc.strerror or exc}") from None
        if math.isnan(self._first_t_s) and self.sink.rows_written:
            self._first_t_s = self._t0()

    def _t0(self) -> float:
        # the first row's t_s: the sink's clock minus what it wrote since (rows / rate)
        return self.sink.last_t_s - (self.sink.rows_written - 1) / self.config.rate_hz

    def progress(self) -> RecordingProgress:
        try:
            size = os.fstat(self.sink.writer.fileno()).st_size
        except (OSError, ValueError):
            size = 0
        rows = self.sink.rows_written
        duration = 0.0 if rows == 0 else self.sink.last_t_s - self._first_t_s
        return RecordingProgress(self.path, rows, max(0.0, duration), size, self.mode)

    def finish(self) -> RecordingProgress:
        """Write the rest and put the file in place; returns the final figures."""
        if self.finished:
            return self.progress()
        try:
            self.drain(final=True)
        except RecorderError:
            if self.finished:
                raise
        self.sink.finish()
        progress = self.progress()
        self.finished = True
        try:
            self._stack.close()
        except OSError as exc:
            raise RecorderError(f"finishing {self.path} failed: {exc.strerror or exc}") from None
        if progress.rows == 0:
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise RecorderError("nothing was recorded: no sample arrived (no file written)")
        return progress

    def abort(self) -> None:
        """Stop without a file: the temporary file is removed."""
        if self.finished:
            return
        self.finished = True
        with contextlib.suppress(Exception):
            self._stack.__exit__(RecorderError, RecorderError("aborted"), None)
