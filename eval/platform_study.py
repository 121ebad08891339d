"""Platforms other than the paper's robot (a tag on a stand, a drone), anchors near one line, several
tags without odometry and gross outliers, each run as a new user would (the defaults, no flags).

    python -m eval.platform_study --out DIR [--seeds 0-4]

Issue 30's two cases, simulated (``data/scenarios/static-tag.toml``, ``drone.toml``; the recordings
carry no odometry and do not say the tag's height):

- **a static tag** behind furniture, six anchors at 1.6-1.9 m, three of them 0.1-0.2 m long,
  ranges every 0.4 s one anchor at a time, 120 s: the default's ATE over the least-squares fix of
  each anchor's mean range (3-D: the height unknown), and its largest error after 5 s;
- **a drone flight** (3-D waypoints 0.5-2.5 m high, 0.8 m/s), ranges one at a time at 2, 5 and
  20 Hz in all, 90 s: the default's ATE over the best of {cv2d, cv3d} x {fixed, gating, robust}.

Each with one process noise as told (``--no-steady-mode``) beside the default, and the real logs
without odometry (the four Hanyang runs, where ``../shared/data`` is present) both ways. Then:

- **anchors near one line** (``anchor-line.toml``: four anchors within 12 cm of a line across an
  empty hall, random paths on both sides of it, 60 s), with odometry and without, for ``gating``
  (the default), ``fixed`` and ``robust``: the share of the time after the first 5 s that the
  estimate is on the tag's side (counted where the tag is >= 0.5 m from the line), and how much of
  the wrong side's time ``diagnostics`` marks ``side_open``;
- **three tags without odometry** (0.15 m apart across the nominal robot, 60 s): ATE and heading RMS
  after 5 s, against the centre tag's own ranges alone;
- **gross outliers** (the nominal room, one range in ten 1-15 m short or long, 60 s): each policy's
  ATE over the default's;
- **ranges too sparse for a fix** (``six-anchors.toml``: the nominal office, six anchors, one range a
  second round robin, with odometry, 90 s): the default's ATE, its start's heading error and when it
  started, and its restarts.

Writes ``DIR/platforms.json`` and ``DIR/platforms.md``.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from data.errors import UserError
from data.recording import Recording, tag_slots
from data.sim import load_scenario, simulate_trajectory
from eval import metrics
from eval.association import associate
from eval.noise_study import REAL, SHARED, study_arguments, write_study
from localization.ekf import Config, localize
from localization.multilateration import BELOW_ANCHORS, gauss_newton_3d, mirror_line, mirror_warning

RATES = (2.0, 5.0, 20.0)
SIDE_POLICIES = ("gating", "fixed", "robust")
OUTLIER_POLICIES = ("gating", "fixed", "robust", "robust-gm", "residual")
THREE_TAGS = np.array([[0.0, 0.15, 0.35], [0.0, -0.15, 0.35], [0.0, 0.0, 0.35]])  # the last at the body's point
GRID = tuple(itertools.product(("cv2d", "cv3d"), ("fixed", "gating", "robust")))
WAYS = {"default": Config(), "one process noise": Config(q_modes=False)}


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


def wrong_side(est: np.ndarray, truth: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Where an estimate (n, 2) lies nearer the mirror image of the truth across the line than the
    truth itself, counted only where the truth is >= 0.5 m from the line (nearer, the two are one)."""
    d = truth - point
    mirror = point + 2 * (d @ direction)[:, None] * direction[None] - d
    far = np.linalg.norm(truth - mirror, axis=1) >= 1.0
    return far & (np.linalg.norm(est - truth, axis=1) > np.linalg.norm(est - mirror, axis=1))


def side_rows(seeds: list[int]) -> list[dict]:
    rows = []
    for seed, odometry in itertools.product(seeds, (True, False)):
        rec = simulate_trajectory("anchor-line", seed, path="random", duration=60.0)
        rec = rec if odometry else replace(rec, odometry=None)
        point, direction = mirror_line(rec.anchor_positions)
        for policy in SIDE_POLICIES:
            res = localize(rec, policy)
            d, gt = res.diagnostics, rec.ground_truth
            truth = np.column_stack([np.interp(d["t"], gt.t, gt.x), np.interp(d["t"], gt.t, gt.y)])
            wrong = wrong_side(res.position[res.kind == 1, :2], truth, point, direction)[d["t"] > res.t[0] + 5.0]
            marked = d["side_open"][d["t"] > res.t[0] + 5.0] == 1
            rows.append({"seed": seed, "odometry": odometry, "policy": policy, "ate": ate(res, rec),
                         "wrong": int(wrong.sum()), "ranges": len(wrong), "wrong_marked": int((wrong & marked).sum()),
                         "flips": res.events["side_flips"], "restarts": len(res.events["reinitialisations"]),
                         "warned": mirror_warning(rec.anchor_positions, rec.anchor_ids) is not None})  # fmt: skip
    return rows


def centre_tag_alone(rec: Recording) -> Recording:
    """A recording of ``THREE_TAGS`` cut to the ranges of the tag at the body's point, as one tag."""
    centre = np.flatnonzero(tag_slots(rec.tags, rec.ranges) == 2)
    return replace(rec, ranges=rec.ranges.select(centre), tags=None, meta={**rec.meta, "tag_height": 0.35})


def heading_errors(rec: Recording, res) -> np.ndarray:
    """(n,) the run's heading errors [rad] in (-pi, pi] against the recording's ground-truth yaw."""
    yaw = np.interp(res.t, rec.ground_truth.t, np.unwrap(rec.ground_truth.yaw))
    return np.angle(np.exp(1j * (res.heading - yaw)))


def tags_rows(seeds: list[int]) -> list[dict]:
    rows = []
    for seed in seeds:
        bare = replace(simulate_trajectory("nominal", seed, duration=60.0, tags=THREE_TAGS), odometry=None)
        res = localize(bare, "gating")
        heading = heading_errors(bare, res)[res.t > res.t[0] + 5.0]
        one = centre_tag_alone(bare)
        rows.append({"seed": seed, "motion": res.motion.name, "ate": ate(res, bare),
                     "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(heading**2)))),
                     "one_tag": ate(localize(one, "gating"), one)})  # fmt: skip
    return rows


def sparse_rows(seeds: list[int]) -> list[dict]:
    rows = []
    for seed in seeds:
        rec = simulate_trajectory("six-anchors", seed, duration=90.0, twr_rate_hz=1.0)
        res = localize(rec, "gating")
        off = heading_errors(rec, res)[np.searchsorted(res.t, res.events["initialised_at"])]
        rows.append({"seed": seed, "ate": ate(res, rec), "start_heading_deg": float(np.degrees(abs(off))),
                     "started": float(res.events["initialised_at"]),
                     "restarts": len(res.events["reinitialisations"])})  # fmt: skip
    return rows


def outlier_rows(seeds: list[int]) -> list[dict]:
    sc = load_scenario("nominal")
    sc = replace(sc, radio=replace(sc.radio, outlier_rate=0.1))
    rows = []
    for seed in seeds:
        rec = simulate_trajectory(sc, seed, duration=60.0)
        rows.append({"seed": seed, **{p: ate(localize(rec, p), rec) for p in OUTLIER_POLICIES}})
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


def side_table(side: list[dict]) -> list[str]:
    if not side:
        return []
    out = [
        "",
        "| anchors near a line | policy | side right after 5 s (pooled; worst run) | runs >= 99 % "
        "| wrong side marked side_open | ATE median, worst [m] | side flips | warned |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for odometry, policy in itertools.product((True, False), SIDE_POLICIES):
        mine = [r for r in side if (r["odometry"], r["policy"]) == (odometry, policy)]
        wrong, n = sum(r["wrong"] for r in mine), sum(r["ranges"] for r in mine)
        right = [1 - r["wrong"] / r["ranges"] for r in mine]
        marked = f"{sum(r['wrong_marked'] for r in mine) / wrong:.2f}" if wrong else "–"
        ates = [r["ate"] for r in mine]
        out.append(
            f"| {'odometry' if odometry else 'no odometry'} | {policy} | {1 - wrong / n:.4f}; {min(right):.3f} | "
            f"{sum(x >= 0.99 for x in right)} of {len(mine)} | {marked} | {np.median(ates):.3f}, {max(ates):.3f} | "
            f"{sum(r['flips'] for r in mine)} | {sum(r['warned'] for r in mine)} of {len(mine)} |"
        )
    return out


def median_worst(values, digits: int) -> str:
    """A table cell: the median and the largest of ``values``."""
    return f"{np.median(values):.{digits}f}, {np.max(values):.{digits}f}"


def seed_row(header: str, rows: list[dict], cells: list[str]) -> list[str]:
    """A one-row table of a study over seeds: its header, and the row named by the seeds' span."""
    name = f"seeds {rows[0]['seed']}-{rows[-1]['seed']}"
    return ["", header, "|---" * (len(cells) + 1) + "|", "| " + " | ".join([name, *cells]) + " |"]


def tags_table(tags: list[dict]) -> list[str]:
    if not tags:
        return []
    ratio = [r["ate"] / r["one_tag"] for r in tags]
    header = ("| three tags, no odometry | motion | ATE [m] (median, worst) | / the centre tag's ranges alone "
              "(median, worst) | heading RMS after 5 s [deg] (median, worst) |")  # fmt: skip
    cells = [tags[0]["motion"], median_worst([r["ate"] for r in tags], 3), median_worst(ratio, 2)]
    return seed_row(header, tags, cells + [median_worst([r["heading_rms_deg"] for r in tags], 1)])


def sparse_table(sparse: list[dict]) -> list[str]:
    if not sparse:
        return []
    header = ("| one range a second, odometry | ATE [m] (median, worst) | the start's heading error [deg] "
              "(median, worst) | started [s] (latest) | restarts |")  # fmt: skip
    cells = [median_worst([r["ate"] for r in sparse], 3), median_worst([r["start_heading_deg"] for r in sparse], 1)]
    cells += [f"{max(r['started'] for r in sparse):.1f}", str(sum(r["restarts"] for r in sparse))]
    return seed_row(header, sparse, cells)


def outlier_table(outliers: list[dict]) -> list[str]:
    if not outliers:
        return []
    out = ["", "| gross outliers (1 in 10) | ATE median [m] | / the default's (median, worst seed) |", "|---|---|---|"]
    for p in OUTLIER_POLICIES:
        ratio = np.array([r[p] / r["gating"] for r in outliers])
        out.append(f"| {p} | {np.median([r[p] for r in outliers]):.3f} | {np.median(ratio):.2f}, {ratio.max():.2f} |")
    return out


def tables(static: list[dict], drone: list[dict], real: list[dict], side=(), tags=(), outliers=(), sparse=()) -> str:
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
        "| drone, ranges in all | default: ATE / best of 6 (median, worst) | one process noise: the same |",
        "|---|---|---|",
    ]
    for rate in RATES:
        cells = []
        for way in WAYS:
            ratio = np.array([r["ate"] / r["best"] for r in drone if r["rate"] == rate and r["way"] == way])
            cells.append(f"{np.median(ratio):.2f}, {ratio.max():.2f}")
        out.append(f"| {rate:g} Hz | " + " | ".join(cells) + " |")
    if real:
        out += ["", "| real log (no odometry) | default: ATE [m] | one process noise: ATE [m] |", "|---|---|---|"]
        for name in dict.fromkeys(r["recording"] for r in real):
            cells = [f"{r['ate']:.3f}" for way in WAYS for r in real if (r["recording"], r["way"]) == (name, way)]
            out.append(f"| {name} | " + " | ".join(cells) + " |")
    out += side_table(side) + tags_table(tags) + outlier_table(outliers) + sparse_table(sparse)
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = study_arguments("eval.platform_study", __doc__).parse_args(argv)
    static, drone, real = static_rows(args.seeds), drone_rows(args.seeds), real_rows()
    side, tags, outliers = side_rows(args.seeds), tags_rows(args.seeds), outlier_rows(args.seeds)
    sparse = sparse_rows(args.seeds)
    parts = (static, drone, real, side, tags, outliers, sparse)
    data = dict(zip(("static", "drone", "real", "side", "tags", "outliers", "sparse"), parts, strict=True))
    write_study(args.out, "platforms", data, tables(*parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
