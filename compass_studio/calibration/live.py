"""The live calibrator: feed samples as they stream, refit a few times a second off the caller's
thread, read immutable snapshots.

Owns `LiveCalibrator` and `LiveSnapshot`.

What a refit sees: every unsaturated sample fed since the last `reset()`, through the scatter
matrix (`scatter.ScatterAccumulator`: 1,200 fixed sums, updated per sample), and the
selector's bounded set of distinct samples (coverage, the dip, the views). So a refit costs the
same after ten seconds as after ten minutes, and nothing grows with the stream.

Threads: `feed()`, `reset()`, `refit_now()` and `close()` are called from ONE caller thread (the
asyncio loop's, or the CLI's); they only touch the selector and the sums and are cheap. A
recording may be fed whole in one call (the selector thins long blocks at once). Every refit
(`engine.calibrate`) runs on a `concurrent.futures` executor (by default a private
one-thread pool), at most one at a time; its result is published as a new `LiveSnapshot` under a
lock, so `snapshot` / `accepted` may be read from any thread (the GUI pulls them on its display
timer). An `on_snapshot` callback, if given, runs on the worker thread: keep it tiny (e.g. hand
the snapshot to the loop with `loop.call_soon_threadsafe`).

Refits are scheduled on stream time (the samples' `t_s`), not on the wall clock, so replaying a
recording gives the same sequence of fits as the live stream did: a refit is due every
`refit_interval_s` (0.25 s) of stream time while new samples were kept.

After a new calibration is written to the unit, call `reset()`: samples measured under the old
calibration must not feed the next fit (stale buffers caused 10-15 degree errors elsewhere).
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from compass_studio.calibration.engine import calibrate
from compass_studio.calibration.expected import ExpectedField
from compass_studio.calibration.model import QualityReport, Verdict
from compass_studio.calibration.quality import DEFAULT_GATES, Gates
from compass_studio.calibration.sample_selector import SampleSelector, SampleSet
from compass_studio.calibration.scatter import Scatter, ScatterAccumulator

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LiveSnapshot:
    """One refit's outcome. `accepted` is the newest report with verdict GOOD or ACCEPTABLE
    (possibly from an earlier refit), the one a technician may write to the unit."""

    sequence: int  # refit number since the last reset, from 1
    report: QualityReport
    accepted: QualityReport | None
    stream_time_s: float  # t_s of the newest sample the refit saw
    samples_offered: int
    samples_kept: int
    compute_s: float  # wall time the refit took on the worker
    samples_fitted: int = 0  # every sample the fit used (all fed since reset, unsaturated)


class LiveCalibrator:
    """Feed raw samples; refits run on an executor; read `snapshot` at any time."""

    def __init__(
        self,
        *,
        expected: ExpectedField | None = None,
        gates: Gates = DEFAULT_GATES,
        refit_interval_s: float = 0.25,
        capacity: int = 650,
        executor: concurrent.futures.Executor | None = None,
        on_snapshot: Callable[[LiveSnapshot], None] | None = None,
        saturation_ut: float | None = None,
    ) -> None:
        self.expected = expected
        self.gates = gates
        self.refit_interval_s = float(refit_interval_s)
        self._selector = SampleSelector(capacity, saturation_ut=saturation_ut)
        self._scatter = ScatterAccumulator()
        self._saturation_ut = saturation_ut
        self._own_executor = executor is None
        self._executor = executor or concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="calibration"
        )
        self._on_snapshot = on_snapshot
        self._lock = threading.Lock()
        self._snapshot: LiveSnapshot | None = None
        self._pending: concurrent.futures.Future[LiveSnapshot | None] | None = None
        self._generation = 0
        self._sequence = 0
        self._last_refit_t_s: float | None = None
        self._last_t_s = 0.0
        self._kept_since_refit = 0
        self._centre_applied: tuple[float, float, float] | None = None
        self._closed = False

    # --- reading (any thread) ----------------------------------------------------------------
    @property
    def snapshot(self) -> LiveSnapshot | None:
        with self._lock:
            return self._snapshot

    @property
    def accepted(self) -> QualityReport | None:
        snap = self.snapshot
        return snap.accepted if snap else None

    def kept_samples(self) -> SampleSet:
        """A copy of the kept samples (for plots); call from the feeding thread."""
        return self._selector.snapshot()

    # --- feeding (caller's thread) -----------------------------------------------------------
    def feed(
        self,
        mag_ut: npt.ArrayLike,
        accel_mps2: npt.ArrayLike | None = None,
        t_s: npt.ArrayLike | None = None,
        saturated: npt.ArrayLike | None = None,
        *,
        refit: bool = True,
    ) -> concurrent.futures.Future[LiveSnapshot | None] | None:
        """Offer N raw samples (N x 3 uT; accel N x 3 m/s^2; t_s (N,); saturated (N,) or (N, 3)).
        `refit=False`: no refit even if one is due (the caller is about to ask for one).

        Without `t_s` the samples are stamped with the monotonic clock (refits then follow wall
        time); pass the stream's own times whenever they are known (replay is deterministic).

        Returns the future of a refit if this call started one, else None.
        """
        if self._closed:
            raise RuntimeError("LiveCalibrator is closed")
        mags = np.asarray(mag_ut, dtype=np.float64).reshape(-1, 3)
        if len(mags) == 0:
            return None
        times = (
            np.asarray(t_s, dtype=np.float64).reshape(-1)
            if t_s is not None
            else np.full(len(mags), time.monotonic())
        )
        self._apply_centre()
        self._scatter.add(mags[~self._saturated_rows(mags, saturated)])
        self._kept_since_refit += self._selector.offer_many(mags, accel_mps2, times, saturated)
        self._last_t_s = float(times[-1])
        if self._last_refit_t_s is None:
            self._last_refit_t_s = float(times[0])
        due = self._last_t_s - self._last_refit_t_s >= self.refit_interval_s
        if refit and due and self._kept_since_refit and not self.busy:
            return self.refit_now()
        return None

    @property
    def busy(self) -> bool:
        return self._pending is not None and not self._pending.done()

    def refit_now(self) -> concurrent.futures.Future[LiveSnapshot | None]:
        """Start a refit on the samples kept so far (even if one is not due)."""
        samples = self._selector.snapshot()
        scatter = self._scatter.snapshot()
        self._last_refit_t_s = self._last_t_s
        self._kept_since_refit = 0
        self._sequence += 1
        job = (self._generation, self._sequence, samples, scatter, self._last_t_s)
        self._pending = self._executor.submit(self._refit, *job)
        return self._pending

    def wait(self, timeout_s: float | None = None) -> LiveSnapshot | None:
        """Block until the pending refit (if any) is done; returns the current snapshot."""
        pending = self._pending
        if pending is not None:
            pending.result(timeout=timeout_s)
        return self.snapshot

    def reset(self) -> None:
        """Forget samples and fits (call after a calibration was written to the unit)."""
        self._generation += 1
        self._selector.reset()
        self._scatter.reset()
        self._sequence = 0
        self._last_refit_t_s = None
        self._kept_since_refit = 0
        self._centre_applied = None
        with self._lock:
            self._snapshot = None

    def close(self) -> None:
        """Wait for the running refit and shut a private executor down."""
        self._closed = True
        if self._own_executor:
            self._executor.shutdown(wait=True, cancel_futures=True)

    def close_soon(self) -> None:
        """Like close(), without waiting for a refit in progress (it finishes on its own)."""
        self._closed = True
        if self._own_executor:
            self._executor.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> LiveCalibrator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ---------------------------------------------------------------------------
    def _apply_centre(self) -> None:
        """Use the accepted fit's hard iron for the selector's direction test."""
        accepted = self.accepted
        if accepted is None or accepted.fit is None:
            return
        centre = accepted.fit.offset_ut
        if centre != self._centre_applied:
            self._selector.set_centre(centre)
            self._centre_applied = centre

    def _saturated_rows(
        self, mags: npt.NDArray[np.float64], saturated: npt.ArrayLike | None
    ) -> npt.NDArray[np.bool_]:
        """Rows the fit must not see: flagged saturated (any axis), or at the sensor's limit."""
        if saturated is not None:
            flags = np.asarray(saturated, dtype=bool).reshape(len(mags), -1)
            return np.asarray(flags.any(axis=1), dtype=bool)
        if self._saturation_ut is not None:
            return np.asarray(np.any(np.abs(mags) >= self._saturation_ut, axis=1), dtype=bool)
        return np.zeros(len(mags), dtype=bool)

    def _refit(
        self,
        generation: int,
        sequence: int,
        samples: SampleSet,
        scatter: Scatter,
        stream_time_s: float,
    ) -> LiveSnapshot | None:
        start = time.perf_counter()
        previous_snapshot = self.snapshot
        previous: Verdict | None = (
            previous_snapshot.report.verdict if previous_snapshot is not None else None
        )
        try:
            report = calibrate(
                samples,
                scatter=scatter,
                expected=self.expected,
                previous=previous,
                gates=self.gates,
            )
        except Exception:  # noqa: BLE001 - a bug, not bad data: log it, keep the last snapshot
            _log.exception("refit %d failed", sequence)
            return None
        accepted = (
            report
            if report.accepted
            else (previous_snapshot.accepted if previous_snapshot is not None else None)
        )
        snap = LiveSnapshot(
            sequence=sequence,
            report=report,
            accepted=accepted,
            stream_time_s=stream_time_s,
            samples_offered=samples.offered,
            samples_kept=len(samples),
            compute_s=time.perf_counter() - start,
            samples_fitted=scatter.count,
        )
        with self._lock:
            if generation != self._generation:
                return None  # reset() happened meanwhile: this fit used stale samples
            self._snapshot = snap
        _log.debug("refit %d: %s", sequence, report.summary())
        if self._on_snapshot is not None:
            try:
                self._on_snapshot(snap)
            except Exception:  # noqa: BLE001 - the caller's callback must not stop refits
                _log.exception("on_snapshot callback failed")
        return snap
