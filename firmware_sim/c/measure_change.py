"""How the runtime hard-iron fit follows a change: the board's hard iron steps mid-run.

`python firmware_sim/c/measure_change.py [--step-ut 9] [--at-s 60] [--seeds 0 1 2] [--tilt gyro]
[--stored]` replays a 50 Hz figure-eight with a hard-iron step through the firmware module and
prints, per seed: the heading RMS over the 40 s before the step, the limit max(1.5 x, +1 deg),
and when the 10 s heading RMS is back within it for good (seconds after the step; a sample
without a valid heading counts as a 180 degree error). The scoring is
firmware_sim/device/heading_accuracy.py's.
"""

from __future__ import annotations

import argparse

from firmware_sim.device.heading_accuracy import recovery


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--step-ut", type=float, default=9.0)
    parser.add_argument("--at-s", type=float, default=60.0)
    parser.add_argument("--duration-s", type=float, default=150.0)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    parser.add_argument("--tilt", choices=["accel", "gyro"], default="gyro")
    parser.add_argument("--stored", action="store_true", help="the true calibration stored")
    args = parser.parse_args()
    for seed in args.seeds:
        r = recovery(
            seed=seed, step_ut=args.step_ut, step_s=args.at_s, duration_s=args.duration_s,
            tilt=args.tilt, stored=args.stored,
        )  # fmt: skip
        print(
            f"seed {seed}: before {r.before_rms_deg:.2f} deg, limit {r.limit_deg:.2f}, back "
            f"{r.recovered_after_s:.1f} s after the step, worst 10 s RMS after "
            f"{r.worst_rms_after_deg:.1f} deg"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
