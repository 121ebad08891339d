"""The odometry's calibration as states (``odometry+calib+offset``) against the default model
(``odometry+offset``): heading and position RMS of the same runs, model against model.

    python -m benchmarks.calibration                  # the four scenarios (seeds 0-3, 90 s), Labyrinth
    python -m benchmarks.calibration --rooms tuning   # and every map of rooms 1000-1009 (seeds 0-2)

An experiment behind method.md's "Odometry calibration", not a speed figure. Rooms: ``tuning``
(1000-1009, lawnmower), ``report`` (0-19, lawnmower), ``random`` (200-209, random paths) - the
rooms of ``eval/configs/rooms-*.toml``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.two_tags import heading_rms_deg
from data.sim import load_scenario, simulate_trajectory
from localization.ekf import Config, NeverStarted, localize

MODELS = ("odometry+offset", "odometry+calib+offset")
SCENARIOS = ("nominal", "case-a", "case-b", "case-c")
ROOMS = {
    "tuning": (range(1000, 1010), "lawnmower"),
    "report": (range(20), "lawnmower"),
    "random": (range(200, 210), "random"),
}
LABYRINTH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "labyrinth"


def position_rms(rec, res, after: float = 0.0) -> float:
    """RMS [m] of the horizontal position error against the ground truth, interpolated to the states."""
    gt, keep = rec.ground_truth, res.t > after
    e = res.position[keep, :2] - np.column_stack(
        [np.interp(res.t[keep], gt.t, gt.x), np.interp(res.t[keep], gt.t, gt.y)]
    )
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def both_models(rec, policy: str = "gating") -> list:
    """The run of each of ``MODELS`` (None where the filter does not start)."""
    runs = []
    for motion in MODELS:
        try:
            runs.append(localize(rec, policy, config=Config(motion=motion)))
        except NeverStarted:
            runs.append(None)
    return runs


def scenarios(seeds: range, duration: float) -> None:
    for name in SCENARIOS:
        rows = []
        for seed in seeds:
            rec = simulate_trajectory(name, seed, duration=duration)
            rows.append([(heading_rms_deg(rec, r, 10.0), position_rms(rec, r, 10.0)) for r in both_models(rec)])
        h, p = np.array(rows).transpose(2, 1, 0)  # (quantity, model, seed)
        print(
            f"{name:<8} gating, seeds {seeds.start}-{seeds.stop - 1}:"
            f" heading {h[0].mean():.2f} -> {h[1].mean():.2f} deg,"
            f" position RMS {100 * p[0].mean():.2f} -> {100 * p[1].mean():.2f} cm (means over seeds)",
            flush=True,
        )


def labyrinth() -> None:
    if not LABYRINTH.is_dir():
        print(f"Labyrinth: not at {LABYRINTH}, skipped")
        return
    from data.importers import import_labyrinth

    rec = import_labyrinth(LABYRINTH)
    for policy in ("fixed", "gating", "robust"):
        a, b = (position_rms(rec, r) for r in both_models(rec, policy))
        print(f"Labyrinth {policy:<7} position RMS {100 * a:.1f} -> {100 * b:.1f} cm", flush=True)


def rooms(which: str, seeds: range = range(3), duration: float = 60.0) -> None:
    from data.sim.generate import generate_room

    numbers, path = ROOMS[which]
    ratios: dict[str, list[tuple[float, str]]] = {"fixed": [], "gating": []}
    for room in numbers:
        for k in range(len(generate_room(room).changes) + 1):
            scenario = load_scenario(f"generate:{room}:{k}")
            for seed in seeds:
                rec = simulate_trajectory(scenario, seed, path=path, duration=duration)
                for policy, out in ratios.items():
                    a, b = both_models(rec, policy)
                    if a is not None and b is not None:
                        pa, pb = position_rms(rec, a), position_rms(rec, b)
                        out.append((pb / pa, f"room {room}:{k} seed {seed}, {pa:.3f} -> {pb:.3f} m"))
    for policy, runs in ratios.items():
        r = np.array([ratio for ratio, _ in runs])
        print(
            f"rooms {which} ({numbers.start}-{numbers.stop - 1}, {path}) {policy:<6} {len(r)} runs: position RMS"
            f" calibrated over default median {np.median(r):.3f}x, 10-90 % {np.percentile(r, 10):.3f}-"
            f"{np.percentile(r, 90):.3f}x, worst {r.max():.3f}x ({runs[int(np.argmax(r))][1]}),"
            f" better in {100 * np.mean(r < 1):.0f} %",
            flush=True,
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.calibration", description=__doc__.splitlines()[0])
    p.add_argument("--rooms", nargs="*", choices=sorted(ROOMS), default=[])
    args = p.parse_args(argv)
    scenarios(range(4), 90.0)
    labyrinth()
    for which in args.rooms:
        rooms(which)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
