"""Two tags 0.3 m apart against one: the heading RMS (after the first 10 s) of nominal 60 s runs,
with the simulator's ranges and with true ranges plus white noise, under the gating policy, with
the default motion model and with the one that estimates the odometry's calibration.

    python -m benchmarks.two_tags            # seeds 2000-2003, every range model and motion below

An experiment behind method.md's "Several tags", not a speed figure: what two tags can take out of
the heading error is set by how well their ranges tell the two lever arms apart.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from data.sim import simulate_trajectory
from localization.ekf import Config, localize

TWO_TAGS = np.array([[0.0, 0.15, 0.35], [0.0, -0.15, 0.35]])
# (label, white range noise [m] replacing the simulator's ranges (None: its own), the filter's sigma [m])
RANGE_MODELS = [
    ("simulator's ranges, default sigma", None, None),
    ("simulator's ranges, sigma 2.7 cm (their spread)", None, 0.027),
    ("true ranges + 1.7 cm white noise", 0.017, 0.017),
    ("true ranges + 3 mm white noise", 0.003, 0.003),
]


def heading_rms_deg(rec, res, after: float = 10.0) -> float:
    yaw = np.interp(res.t, rec.ground_truth.t, np.unwrap(rec.ground_truth.yaw))
    err = np.degrees(np.angle(np.exp(1j * (res.heading - yaw))))
    return float(np.sqrt(np.mean(err[res.t > after] ** 2)))


MOTIONS = ["auto", "odometry+calib+offset"]


def two_over_one(seed: int, noise: float | None, sigma: float | None, motion: str = "auto") -> tuple[float, float]:
    """The one-tag and the two-tag run's heading RMS [deg] of one seed under one range model."""
    rms = []
    for tags in (None, TWO_TAGS):
        rec = simulate_trajectory("nominal", seed, duration=60.0, tags=tags)
        if noise is not None:
            r = rec.ranges
            white = np.random.default_rng(seed).normal(0.0, noise, len(r))
            rec = replace(rec, ranges=r.with_columns(range=r.true_range + white))
        rms.append(heading_rms_deg(rec, localize(rec, "gating", config=Config(sigma=sigma, motion=motion))))
    return rms[0], rms[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.two_tags", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="*", default=[2000, 2001, 2002, 2003])
    args = p.parse_args(argv)
    for motion in MOTIONS:
        for label, noise, sigma in RANGE_MODELS:
            ratios = []
            label = f"{motion}, {label}"
            for seed in args.seeds:
                one, two = two_over_one(seed, noise, sigma, motion)
                ratios.append(two / one)
                print(f"{label:<72} seed {seed}: one tag {one:.2f} deg, two {two:.2f} deg, {ratios[-1]:.2f}x")
            print(f"{label:<72} two over one: {min(ratios):.2f}-{max(ratios):.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
