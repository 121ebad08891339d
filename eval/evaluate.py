"""``epsnode evaluate``: an estimate against motion capture -> metrics.json and figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from data.atomic import atomic_dir
from data.errors import RecordingError
from data.recording import GROUND_TRUTH, Recording, Table, load_recording, read_table
from eval import figures, metrics
from eval.association import align, associate, no_pairs_reason
from eval.trajectory_io import Trajectory, read_trajectory

CELL = 0.5  # error-map cell [m]


def load_ground_truth(path: str | Path) -> Table:
    p = Path(path)
    if p.is_dir():
        rec = load_recording(p)
        if rec.ground_truth is None:
            raise RecordingError(f"{p}: the recording has no ground_truth.csv")
        return rec.ground_truth
    if not p.is_file():
        raise RecordingError(f"{p}: no such ground-truth file or recording")
    return read_table(p, GROUND_TRUTH)


def evaluate_arrays(
    traj: Trajectory,
    gt: Table,
    alignment: str = "none",
    max_gap: float | None = None,
    offset: float = 0.0,
    nis: np.ndarray | None = None,
) -> tuple[dict, dict]:
    """All metrics of one estimate; also returns the associated arrays for figures."""
    pairs = associate(
        traj.t,
        traj.position,
        gt.t,
        np.column_stack([gt.x, gt.y]),
        gt.yaw if "yaw" in gt else None,
        max_gap=max_gap,
        offset=offset,
    )
    if len(pairs.t) == 0:
        raise RecordingError(no_pairs_reason(traj.t, gt.t, max_gap, offset))
    est, transform = align(pairs.estimate, pairs.truth, alignment)
    err = np.linalg.norm(est - pairs.truth, axis=1)
    out = {
        "pairs": int(len(pairs.t)),
        "unpaired": int(len(traj.t) - len(pairs.t)),
        "alignment": alignment,
        "transform": transform,
        "ate": metrics.ate(est, pairs.truth),
        "rpe_1m": metrics.rpe(est, pairs.truth, 1.0),
    }
    if traj.cov is not None and alignment == "none":
        cons = metrics.consistency(est - pairs.truth, traj.cov[pairs.index], nis if nis is not None else np.zeros(0))
        out["consistency"] = cons
    return out, {"t": pairs.t, "estimate": est, "truth": pairs.truth, "error": err}


def evaluate(
    estimate: str | Path,
    ground_truth: str | Path,
    out: str | Path,
    alignment: str = "none",
    max_gap: float | None = None,
    offset: float = 0.0,
) -> dict:
    traj = read_trajectory(estimate)
    gt = load_ground_truth(ground_truth)
    nis = None
    diag = (Path(estimate) if Path(estimate).is_dir() else Path(estimate).parent) / "diagnostics.csv"
    if diag.is_file():
        import csv

        with open(diag, newline="") as f:
            rows = list(csv.DictReader(f))
        nis = np.array([float(r["nis"]) for r in rows if r.get("used") == "1"])
    result, arrays = evaluate_arrays(traj, gt, alignment, max_gap, offset, nis)
    p = arrays["truth"]
    lo = np.floor(p.min(axis=0) / CELL) * CELL
    shape = tuple(int(v) for v in np.ceil((p.max(axis=0) - lo) / CELL) + 1)
    emap = metrics.error_map(p, arrays["error"], (lo[0], lo[1]), CELL, shape)
    result["error_map"] = {
        "origin": lo.tolist(),
        "cell": CELL,
        "mean_error": np.where(np.isnan(emap), None, emap).tolist(),
    }
    with atomic_dir(out) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
        figures.save(figures.trajectory_figure(arrays, gt), tmp / "trajectory.png")
        figures.save(figures.error_over_time(arrays), tmp / "error.png")
        figures.save(figures.error_map_figure(emap, lo, CELL), tmp / "error_map.png")
    return result


def run_metrics(rec: Recording, traj: Trajectory, nis: np.ndarray | None = None) -> dict:
    """Metrics of a run on a recording with ground truth (used by the ablation runner)."""
    if rec.ground_truth is None:
        return {}
    result, _ = evaluate_arrays(traj, rec.ground_truth, nis=nis)
    return result
