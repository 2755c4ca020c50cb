"""Heading accuracy on every emulator scenario, against the emulator's truth.

`python scripts/bench_heading.py [--seeds 0 1] [--json]` (also `bash scripts/bench.sh --only
heading`). Each run: a 60 s figure-eight at 50 Hz (so the unit's runtime fit has data), then the
scenario (seed + 1000, the same board) as a new stream (the compass restarted, keeping its
fit); Fusion and the ideal formulas start fresh on the scenario (they get the true calibration).
Every algorithm is scored on the scenario from 5 s into it. Samples are still where
the true body rate is below 3 deg/s, moving otherwise. Algorithms, on the same quantised samples
(the emulator's counts, so with the sensors' current ranges and saturation):
- ours with the studio's calibration, one per tilt mode: the figure-eight prefix written as a
  raw recording (physical units), calibrated by the studio's `calibrate` job as
  `compass-studio calibrate --input REC.csv --out CAL.json` does, CAL.json stored on the
  firmware as `replay --calibration CAL.json` does (the runtime fit keeps running on top), the
  prefix streamed (so the runtime fit has its data too), then the scenario as a new stream;
- ours, runtime only (a unit fresh from the factory), one per tilt mode: filter on, runtime
  calibration from an uncalibrated start, the same prefix, then the scenario;
- x-io Fusion (`imufusion`, set up as in measuring.md: NWU, gain 0.5, gyroscope range 2000,
  acceleration and magnetic rejection 10, rejection timeout 5 s), fed gyro in deg/s, accel in
  g, the magnetometer corrected with the board's TRUE calibration and the gyroscope with its
  TRUE bias removed (ours gets neither);
- the thesis's formulas, ideal: accelerometer tilt (eqs. 4, 6), tilt compensation (eq. 8) and
  atan2 in double precision on the truly calibrated field, no filter.
A sample without a valid heading counts as a 180 degree error (and is counted).
Through gyro clips (fast-wrist): the error of the headings reported on the samples with a
gyro axis at its range and in the second after each (the fused filter's recovery), and how
many had none. Also: the time after a stream start (static-flat after the figure-eight; ours:
the compass restarted, keeping its fit; Fusion: restarted) until the trailing 1 s RMS stays
under 2 degrees,
and the hard-iron step recovery of firmware_sim/device/heading_accuracy.py per tilt mode, from a
factory-fresh unit and with the board's true calibration stored (the runtime fit on top).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from compass_studio.files import calfile
from compass_studio.files.recording import RawRecording, write_raw_recording
from compass_studio.jobs.calibrate import CalibrateOptions, run_calibrate
from firmware_sim.device import heading_accuracy
from firmware_sim.device.native import TILT_MODES, FirmwareCompass
from firmware_sim.world.board import BoardDistortion
from firmware_sim.world.physics import SensorCounts, Truth, simulate
from protocol.scales import (
    ACCEL_MPS2_PER_COUNT,
    GYRO_DPS_PER_COUNT,
    GYRO_RANGE_COUNTS,
    MAG_UT_PER_COUNT,
    STANDARD_GRAVITY_MPS2,
)

FloatArray = npt.NDArray[np.float64]

RATE_HZ = 50
CAL_PREFIX_S = 60.0
SKIP_S = 5.0
STILL_DPS = 3.0
SCENARIOS: tuple[tuple[str, str, float], ...] = (
    ("still after calibration", "static-flat", 60.0),
    ("turntable", "turntable", 144.0),
    ("figure-eight", "figure-eight", 90.0),
    ("wrist-walk", "wrist-walk", 90.0),
    ("fast-wrist", "fast-wrist", 90.0),
    ("magnet-approach", "magnet-approach", 80.0),
)
SETTLE_DEG = 2.0
AFTER_CLIP_S = 1.0  # the fused filter's recovery ramp after a saturated gyro sample


@dataclass(frozen=True)
class Session:
    """A 60 s figure-eight (`prefix`, for our runtime calibration), then the scenario (`counts`,
    scored from SKIP_S on) on the same board."""

    prefix: SensorCounts
    counts: SensorCounts
    truth_heading_deg: FloatArray
    mag_true_ut: FloatArray  # the magnetometer with the board's true calibration applied
    gyro_true_dps: FloatArray  # the gyroscope with the board's true bias removed
    scored: npt.NDArray[np.bool_]
    still: npt.NDArray[np.bool_]
    clipped: npt.NDArray[np.bool_]  # a gyro axis at its range limit
    after_clip: npt.NDArray[np.bool_]  # within AFTER_CLIP_S after a clipped sample, not clipped


def _rate_dps(truth: Truth) -> FloatArray:
    rot = truth.rotation
    rel = np.einsum("nji,njk->nik", rot[:-1], rot[1:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    rate = np.degrees(np.arccos(cos)) * RATE_HZ
    return np.concatenate([rate[:1], rate])


def _clip_masks(
    gyro_counts: npt.NDArray[np.int16],
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    clipped = np.any(np.abs(gyro_counts.astype(np.int32)) >= GYRO_RANGE_COUNTS, axis=1)
    after = np.zeros(clipped.size, dtype=bool)
    for i in np.flatnonzero(clipped):
        after[i + 1 : i + 1 + round(AFTER_CLIP_S * RATE_HZ)] = True
    return clipped, after & ~clipped


def session(scenario: str, duration_s: float, seed: int, prefix_s: float = CAL_PREFIX_S) -> Session:
    board = BoardDistortion.for_unit(seed)
    prefix = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=prefix_s, seed=seed,
                      board=board, noise_ut=0.35)  # fmt: skip
    rec = simulate(scenario, rate_hz=RATE_HZ, duration_s=duration_s, seed=seed + 1000,
                   board=board, noise_ut=0.35)  # fmt: skip
    counts = rec.counts()
    clipped, after_clip = _clip_masks(counts.gyro)
    scored = np.zeros(len(rec), dtype=bool)
    scored[round(SKIP_S * RATE_HZ) :] = True
    return Session(
        prefix=prefix.counts(),
        counts=counts,
        truth_heading_deg=rec.truth.heading_deg,
        mag_true_ut=board.correct(counts.mag * MAG_UT_PER_COUNT),
        gyro_true_dps=counts.gyro * GYRO_DPS_PER_COUNT - np.degrees(board.gyro_bias_radps),
        scored=scored,
        still=_rate_dps(rec.truth) < STILL_DPS,
        clipped=clipped,
        after_clip=after_clip,
    )


def as_recording(counts: SensorCounts) -> RawRecording:
    """The counts as the studio records them: a raw recording in physical units."""
    t_s = np.arange(len(counts), dtype=np.float64) / RATE_HZ
    return RawRecording(
        t_s,
        counts.accel.astype(np.float64) * ACCEL_MPS2_PER_COUNT,
        np.radians(counts.gyro.astype(np.float64) * GYRO_DPS_PER_COUNT),
        counts.mag.astype(np.float64) * MAG_UT_PER_COUNT,
        {"rate": str(RATE_HZ)},
    )


_STUDIO_CAL: dict[bytes, tuple[FloatArray, FloatArray]] = {}  # one calibration per prefix


def studio_calibration(counts: SensorCounts) -> tuple[FloatArray, FloatArray]:
    """(offset_ut, soft_iron_inverse) from the studio's `calibrate` job on the recording of
    `counts`, read back from the calibration file it exports (as `replay --calibration` does)."""
    key = counts.mag.tobytes() + counts.accel.tobytes()
    if key in _STUDIO_CAL:
        return _STUDIO_CAL[key]
    with tempfile.TemporaryDirectory() as tmp:
        rec_path, cal_path = f"{tmp}/prefix.csv", f"{tmp}/cal.json"
        write_raw_recording(rec_path, as_recording(counts))
        options = CalibrateOptions(
            input=Path(rec_path),
            out=Path(cal_path),
            records_url=f"sqlite:///{tmp}/records.sqlite3",
        )
        asyncio.run(run_calibrate(options))
        cal = calfile.load(cal_path)
    out = (
        np.asarray(cal.offset_ut, dtype=np.float64),
        np.asarray(cal.soft_iron_inverse, dtype=np.float64),
    )
    _STUDIO_CAL[key] = out
    return out


def ours(tilt: str, *, studio_cal: bool = False) -> Callable[[Session], FloatArray]:
    def run(s: Session) -> FloatArray:
        fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt=tilt)
        if studio_cal:
            fw.set_stored_calibration(*studio_calibration(s.prefix))
        with_gyro = tilt != "accel"
        p = s.prefix
        fw.update_batch(p.mag, p.accel, p.gyro if with_gyro else None)
        fw.start()  # a new stream in the scenario: buffer and filter restart, the fit stays
        c = s.counts
        return np.asarray(
            fw.update_batch(c.mag, c.accel, c.gyro if with_gyro else None).heading_deg
        )

    return run


def _fusion_ahrs() -> object:
    import imufusion  # a benchmark-only dependency (pip install -e ".[bench]")

    settings = imufusion.AhrsSettings()
    settings.convention = imufusion.CONVENTION_NWU
    settings.gain = 0.5
    settings.gyroscope_range = 2000
    settings.acceleration_rejection = 10
    settings.magnetic_rejection = 10
    settings.rejection_timeout = 5 * RATE_HZ
    settings.sample_rate = RATE_HZ
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    return ahrs


def fusion_headings(
    counts: SensorCounts, gyro_dps: FloatArray, mag_true_ut: FloatArray
) -> FloatArray:
    """Fusion from a fresh start; gyro in deg/s (the true bias removed by the caller)."""
    ahrs: object = _fusion_ahrs()
    gyro = gyro_dps
    acc = counts.accel.astype(np.float64) * (ACCEL_MPS2_PER_COUNT / STANDARD_GRAVITY_MPS2)
    out = np.empty(len(counts))
    update, quaternion = ahrs.update, ahrs.get_quaternion  # type: ignore[attr-defined]
    for i in range(len(counts)):
        update(gyro[i], acc[i], mag_true_ut[i])
        w, x, y, z = quaternion()
        north, west = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)  # device x in NWU
        out[i] = np.degrees(np.arctan2(-west, north)) % 360.0
    return out


def fusion(s: Session) -> FloatArray:
    return fusion_headings(s.counts, s.gyro_true_dps, s.mag_true_ut)


def ideal_thesis_headings(counts: SensorCounts, mag_true_ut: FloatArray) -> FloatArray:
    g = counts.accel.astype(np.float64)
    roll = np.arctan2(g[:, 1], g[:, 2])  # eq. 4
    pitch = np.arctan2(-g[:, 0], g[:, 1] * np.sin(roll) + g[:, 2] * np.cos(roll))  # eq. 6
    b = mag_true_ut
    btx = (
        b[:, 0] * np.cos(pitch)
        + b[:, 1] * np.sin(pitch) * np.sin(roll)
        + b[:, 2] * np.sin(pitch) * np.cos(roll)
    )  # eq. 8
    bty = b[:, 1] * np.cos(roll) - b[:, 2] * np.sin(roll)
    heading = np.degrees(np.arctan2(bty, btx)) % 360.0
    return np.asarray(np.where(counts.saturated, np.nan, heading))


def ideal(s: Session) -> FloatArray:
    return ideal_thesis_headings(s.counts, s.mag_true_ut)


def algorithms() -> dict[str, Callable[[Session], FloatArray]]:
    algos: dict[str, Callable[[Session], FloatArray]] = {
        f"ours + studio calibration, {mode} tilt": ours(mode, studio_cal=True)
        for mode in TILT_MODES
    }
    algos.update({f"ours runtime-only (factory-fresh), {mode} tilt": ours(mode)
                  for mode in TILT_MODES})  # fmt: skip
    algos["Fusion (true calibration)"] = fusion
    algos["thesis formulas, ideal"] = ideal
    return algos


def stats(err: FloatArray) -> dict[str, float]:
    if err.size == 0:
        return {"rms": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "rms": float(np.sqrt(np.mean(err * err))),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
    }


def settle_after_start_s(headings: FloatArray, truth_deg: FloatArray) -> float:
    """Seconds from the start until the trailing 1 s RMS is under SETTLE_DEG for good."""
    err = heading_accuracy.heading_error_deg(headings, truth_deg)
    n = RATE_HZ
    c = np.concatenate([[0.0], np.cumsum(err * err)])
    rms = np.sqrt((c[n:] - c[:-n]) / n)  # window ending at sample n-1+i
    bad = np.flatnonzero(~(rms < SETTLE_DEG))
    if bad.size == 0:
        return 1.0  # the first full window
    if bad[-1] == rms.size - 1:
        return float("inf")
    return float((bad[-1] + 1 + n) / RATE_HZ)


def stream_start(seed: int) -> dict[str, float]:
    """Time to 2 deg after a stream start: a 60 s figure-eight, the stream stops, the unit lies
    still (static-flat) and the stream starts again."""
    board = BoardDistortion.for_unit(seed)
    cal = simulate("figure-eight", rate_hz=RATE_HZ, duration_s=CAL_PREFIX_S, seed=seed,
                   board=board, noise_ut=0.35).counts()  # fmt: skip
    rec = simulate("static-flat", rate_hz=RATE_HZ, duration_s=30.0, seed=seed + 1000, board=board,
                   noise_ut=0.35)  # fmt: skip
    c = rec.counts()
    truth = rec.truth.heading_deg
    mag_true = board.correct(c.mag * MAG_UT_PER_COUNT)
    out: dict[str, float] = {}
    for studio_cal, label in ((True, "ours + studio calibration"),
                              (False, "ours runtime-only (factory-fresh)")):  # fmt: skip
        for mode in TILT_MODES:
            fw = FirmwareCompass(rate_hz=RATE_HZ, filter_on=True, tilt=mode)
            if studio_cal:
                fw.set_stored_calibration(*studio_calibration(cal))
            fw.update_batch(cal.mag, cal.accel, None if mode == "accel" else cal.gyro)
            fw.start()  # a new stream: buffer, filter and counter restart, the fit stays
            h = fw.update_batch(c.mag, c.accel, None if mode == "accel" else c.gyro).heading_deg
            out[f"{label}, {mode} tilt"] = settle_after_start_s(np.asarray(h), truth)
    gyro_true = c.gyro * GYRO_DPS_PER_COUNT - np.degrees(board.gyro_bias_radps)
    fusion_h = fusion_headings(c, gyro_true, mag_true)
    out["Fusion (true calibration)"] = settle_after_start_s(fusion_h, truth)
    out["thesis formulas, ideal"] = settle_after_start_s(ideal_thesis_headings(c, mag_true), truth)
    return out


def measure(seeds: list[int]) -> list[dict[str, object]]:
    """One JSON-able row per scenario and algorithm (figures pooled over the seeds), then the
    stream-start and hard-iron-step rows."""
    rows: list[dict[str, object]] = []
    algos = algorithms()
    for label, scenario, duration_s in SCENARIOS:
        errs: dict[str, dict[str, list[FloatArray]]] = {
            a: {"still": [], "moving": []} for a in algos
        }
        invalid: dict[str, int] = dict.fromkeys(algos, 0)
        # through gyro clips: the errors of the samples reported, and how many were withheld
        clip_errs: dict[str, dict[str, list[FloatArray]]] = {
            a: {"clipped": [], "after": []} for a in algos
        }
        clip_withheld: dict[str, dict[str, int]] = {a: {"clipped": 0, "after": 0} for a in algos}
        scored_n = 0
        for seed in seeds:
            s = session(scenario, duration_s, seed)
            scored_n += int(s.scored.sum())
            for name, algo in algos.items():
                h = algo(s)
                e = heading_accuracy.heading_error_deg(h, s.truth_heading_deg)
                invalid[name] += int(np.sum(~np.isfinite(h) & s.scored))
                errs[name]["still"].append(e[s.scored & s.still])
                errs[name]["moving"].append(e[s.scored & ~s.still])
                for part, mask in (("clipped", s.clipped), ("after", s.after_clip)):
                    m = s.scored & mask
                    clip_errs[name][part].append(e[m & np.isfinite(h)])
                    clip_withheld[name][part] += int(np.sum(m & ~np.isfinite(h)))
        for name in algos:
            still = np.concatenate(errs[name]["still"])
            moving = np.concatenate(errs[name]["moving"])
            rows.append({
                "kind": "accuracy", "scenario": label, "algorithm": name,
                "still_n": int(still.size), "moving_n": int(moving.size),
                "still": stats(still), "moving": stats(moving),
                "invalid": invalid[name], "scored": scored_n,
            })  # fmt: skip
        for name in algos:
            clip = {part: np.concatenate(clip_errs[name][part]) for part in ("clipped", "after")}
            if clip["clipped"].size + clip_withheld[name]["clipped"] == 0:
                continue  # no gyro clip in this scenario (or the algorithm has no gyroscope)
            rows.append({
                "kind": "gyro-clip", "scenario": label, "algorithm": name,
                **{part: {"reported": int(clip[part].size), "withheld": clip_withheld[name][part],
                          **stats(clip[part])} for part in ("clipped", "after")},
            })  # fmt: skip
        print(f"  {label} done", file=sys.stderr, flush=True)
    starts = [stream_start(seed) for seed in seeds]
    for name in starts[0]:
        rows.append({"kind": "stream-start", "algorithm": name,
                     "settle_s": [st[name] for st in starts]})  # fmt: skip
    for stored, suffix in ((False, ""), (True, ", the board's calibration stored")):
        for mode in TILT_MODES:
            rec = [heading_accuracy.recovery(seed=seed, tilt=mode, stored=stored) for seed in seeds]
            rows.append({
                "kind": "hard-iron-step", "algorithm": f"ours, {mode} tilt{suffix}",
                "before_rms_deg": [r.before_rms_deg for r in rec],
                "recovered_after_s": [r.recovered_after_s for r in rec],
            })  # fmt: skip
    return rows


def _fmt(st: dict[str, float]) -> str:
    return f"{st['rms']:.2f} / {st['p95']:.2f} / {st['max']:.1f}"


def markdown(rows: list[dict[str, object]], seeds: list[int]) -> str:
    lines = [
        f"Heading error against the emulator's truth, degrees, 50 Hz, seeds {seeds} pooled "
        "(`python scripts/bench_heading.py`):",
        "",
        "| scenario | algorithm | still RMS / p95 / max | moving RMS / p95 / max "
        "| samples still / moving | without a heading |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["kind"] == "accuracy":
            lines.append(
                f"| {r['scenario']} | {r['algorithm']} | {_fmt(r['still'])} "  # type: ignore[arg-type]
                f"| {_fmt(r['moving'])} | {r['still_n']} / {r['moving_n']} "  # type: ignore[arg-type]
                f"| {r['invalid']} of {r['scored']} |"
            )
    lines += [
        "",
        "Through gyro clips: the samples with a gyro axis at its range, and the "
        f"{AFTER_CLIP_S:g} s after each; RMS / p95 / max of the error of the headings "
        "reported, and how many samples had none:",
        "",
        "| scenario | algorithm | clipped: reported, withheld | clipped: RMS / p95 / max "
        "| after: reported, withheld | after: RMS / p95 / max |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["kind"] == "gyro-clip":
            c, a = r["clipped"], r["after"]
            lines.append(
                f"| {r['scenario']} | {r['algorithm']} | {c['reported']}, {c['withheld']} "  # type: ignore[index]
                f"| {_fmt(c)} | {a['reported']}, {a['withheld']} | {_fmt(a)} |"  # type: ignore[arg-type,index]
            )
    lines += [
        "",
        "| after a stream start (static-flat) | seconds until the 1 s RMS stays < 2 deg |",
        "|---|---|",
    ]
    for r in rows:
        if r["kind"] == "stream-start":
            vals = ", ".join(
                "never (30 s)" if np.isinf(v) else f"{v:.1f}"
                for v in r["settle_s"]  # type: ignore[attr-defined]
            )
            lines.append(f"| {r['algorithm']} | {vals} |")
    lines += ["", "| hard-iron step 9 uT at 60 s, figure-eight | RMS over the 40 s before (deg) "
              "| back within max(1.5x, +1 deg) after (s) |", "|---|---|---|"]  # fmt: skip
    for r in rows:
        if r["kind"] == "hard-iron-step":
            before = ", ".join(f"{v:.2f}" for v in r["before_rms_deg"])  # type: ignore[attr-defined]
            back = ", ".join(f"{v:.1f}" for v in r["recovered_after_s"])  # type: ignore[attr-defined]
            lines.append(f"| {r['algorithm']} | {before} | {back} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1])
    parser.add_argument("--json", action="store_true", help="one JSON line per row")
    args = parser.parse_args()
    rows = measure(args.seeds)
    if args.json:
        for r in rows:
            print(json.dumps(r, separators=(",", ":")))
    else:
        print(markdown(rows, args.seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
