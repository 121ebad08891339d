"""Platforms other than the paper's robot: a tag on a stand and a drone, run as a new user would.

    python -m eval.platform_study --out DIR [--seeds 0-4]

Issue 30's two cases, simulated (``data/scenarios/static-tag.toml``, ``drone.toml``; the recordings
carry no odometry and do not say the tag's height):

- **a static tag** behind furniture, six anchors at 1.6-1.9 m, three of them 0.1-0.2 m long,
  ranges every 0.4 s one anchor at a time, 120 s: the default's ATE over the least-squares fix of
  each anchor's mean range (3-D: the height unknown), and its largest error after 5 s;
- **a drone flight** (3-D waypoints 0.5-2.5 m high, 0.8 m/s), ranges one at a time at 2, 5 and
  20 Hz in all, 90 s: the default's ATE over the best of {cv2d, cv3d} x {fixed, gating, robust}.

Each with the process noise learned (``--learn-q``) beside the default, and the real logs without
odometry (the four Hanyang runs, where ``../shared/data`` is present) both ways. Writes
``DIR/platforms.json`` and ``DIR/platforms.md``.
"""

from __future__ import annotations

import itertools

import numpy as np

from data.errors import UserError
from data.sim import simulate_trajectory
from eval import metrics
from eval.association import associate
from eval.noise_study import REAL, SHARED, study_arguments, write_study
from localization.ekf import Config, localize
from localization.multilateration import BELOW_ANCHORS, gauss_newton_3d

RATES = (2.0, 5.0, 20.0)
GRID = tuple(itertools.product(("cv2d", "cv3d"), ("fixed", "gating", "robust")))
WAYS = {"default": Config(), "learned q": Config(learn_q=True)}


def ate(res, rec) -> float:
    """The run's 2-D ATE RMSE against the recording's ground truth (``eval.metrics.ate``)."""
    gt = rec.ground_truth
    pairs = associate(res.t, res.position[:, :2], gt.t, np.column_stack([gt.x, gt.y]))
    return metrics.ate(pairs.estimate, pairs.truth)["rmse"]


def mean_range_fix(rec) -> np.ndarray:
    """The least-squares 3-D fix of each anchor's mean range, (x, y)."""
    r, a = rec.ranges, rec.anchor_positions
    mean = np.array([[np.mean(r.range[r.anchor_id == i]) for i in rec.anchor_ids]])
    x0 = np.array([[*a[:, :2].mean(axis=0), a[:, 2].mean() - BELOW_ANCHORS]])
    return gauss_newton_3d(a, mean, x0)[0][0, :2]


def static_rows(seeds: list[int]) -> list[dict]:
    rows = []
    for seed in seeds:
        rec = simulate_trajectory("static-tag", seed, path="static", duration=120.0, twr_rate_hz=2.5)
        truth = np.array([np.mean(rec.ground_truth.x), np.mean(rec.ground_truth.y)])
        ls = float(np.linalg.norm(mean_range_fix(rec) - truth))
        for way, cfg in WAYS.items():
            res = localize(rec, "gating", config=cfg)
            err = np.linalg.norm(res.position[:, :2] - truth, axis=1)
            rows.append({"seed": seed, "way": way, "ate": float(np.sqrt(np.mean(err**2))), "ls": ls,
                         "after_5s_max": float(err[res.t > 5.0].max())})  # fmt: skip
    return rows


def drone_rows(seeds: list[int]) -> list[dict]:
    rows = []
    for seed, rate in itertools.product(seeds, RATES):
        rec = simulate_trajectory("drone", seed, path="flight", duration=90.0, twr_rate_hz=rate)
        grid = {}
        for motion, policy in GRID:
            try:
                grid[f"{motion} {policy}"] = ate(localize(rec, policy, config=Config(motion=motion)), rec)
            except UserError:  # never started (cv2d on a height nobody gave)
                grid[f"{motion} {policy}"] = float("nan")
        best = min(v for v in grid.values() if np.isfinite(v))
        for way, cfg in WAYS.items():
            rows.append({"seed": seed, "rate": rate, "way": way, "ate": ate(localize(rec, "gating", config=cfg), rec),
                         "best": best, "grid": grid})  # fmt: skip
    return rows


def real_rows() -> list[dict]:
    from data.importers import IMPORTERS

    rows = []
    for name, (importer, where) in REAL.items():
        if name.startswith("hanyang") and (SHARED / where).exists():
            rec = IMPORTERS[importer](SHARED / where)
            for way, cfg in WAYS.items():
                rows.append({"recording": name, "way": way, "ate": ate(localize(rec, "gating", config=cfg), rec)})
    return rows


def tables(static: list[dict], drone: list[dict], real: list[dict]) -> str:
    out = ["| static tag | ATE / least squares of the mean ranges (median, worst) | largest error after 5 s [m] |",
           "|---|---|---|"]  # fmt: skip
    for way in WAYS:
        mine = [r for r in static if r["way"] == way]
        ratio = np.array([r["ate"] / r["ls"] for r in mine])
        out.append(
            f"| {way} | {np.median(ratio):.2f}, {ratio.max():.2f} | {max(r['after_5s_max'] for r in mine):.2f} |"
        )
    out += [
        "",
        "| drone, ranges in all | default: ATE / best of 6 (median, worst) | learned q: the same |",
        "|---|---|---|",
    ]
    for rate in RATES:
        cells = []
        for way in WAYS:
            ratio = np.array([r["ate"] / r["best"] for r in drone if r["rate"] == rate and r["way"] == way])
            cells.append(f"{np.median(ratio):.2f}, {ratio.max():.2f}")
        out.append(f"| {rate:g} Hz | " + " | ".join(cells) + " |")
    if real:
        out += ["", "| real log (no odometry) | default: ATE [m] | learned q: ATE [m] |", "|---|---|---|"]
        for name in dict.fromkeys(r["recording"] for r in real):
            cells = [f"{r['ate']:.3f}" for way in WAYS for r in real if (r["recording"], r["way"]) == (name, way)]
            out.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = study_arguments("eval.platform_study", __doc__).parse_args(argv)
    static, drone, real = static_rows(args.seeds), drone_rows(args.seeds), real_rows()
    write_study(args.out, "platforms", {"static": static, "drone": drone, "real": real}, tables(static, drone, real))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
