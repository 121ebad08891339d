"""Running the ablation's units: one unit's metrics (importable, so any executor can call it), and
the cache under OUT/cache that lets a re-run skip what it has."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data.atomic import atomic_file
from data.recording import load_recording
from eval.ablation.methods import method
from eval.ablation.plan import Unit

RESULT_COLUMNS = (
    "scenario",
    "room",  # the nominal map the run's detector and calibration come from (generated rooms: its name)
    "policy",
    "variant",
    "seed",
    "ate_rmse",
    "ate_mean",
    "ate_median",
    "ate_p95",
    "ate_max",
    "rpe_1m_rmse",
    "nees_in_band",
    "nis_in_band",
    "reinitialisations",
    "started",  # 0: the filter never started on this recording (its metrics are empty)
    "runtime_s",
)


def run_unit(unit: Unit) -> dict:
    """One run; returns its results.csv row (and its cache ``key``)."""
    from eval.evaluate import run_metrics
    from localization.ekf import NeverStarted

    rec = load_recording(unit.recording)
    t0 = time.perf_counter()
    try:
        outcome = method(unit.policy).run(rec, unit)
    except NeverStarted:
        # A recording on which no fix was ever self-consistent (a metal shelf hiding two of five
        # anchors all the time): every filter policy fails alike, the sweep goes on and says so.
        outcome = None
    runtime = time.perf_counter() - t0
    m = run_metrics(rec, outcome.trajectory, outcome.nis) if outcome is not None else {}
    ate, cons = m.get("ate", {}), m.get("consistency", {})
    return {
        "scenario": unit.scenario,
        "room": unit.room,
        "policy": unit.policy,
        "variant": unit.variant,
        "seed": unit.seed,
        **{f"ate_{k}": ate.get(k, np.nan) for k in ("rmse", "mean", "median", "p95", "max")},
        "rpe_1m_rmse": m.get("rpe_1m", {}).get("rmse", np.nan),
        "nees_in_band": cons.get("nees_in_band", np.nan),
        "nis_in_band": cons.get("nis_in_band", np.nan),
        "reinitialisations": outcome.reinitialisations if outcome is not None else 0,
        "started": int(outcome is not None),
        "runtime_s": runtime,
        "key": unit.key(),
    }


def execute(
    units: list[Unit], out: Path, map_unordered: Callable[[Callable, list], Iterator[dict]], progress: bool = True
) -> list[dict]:
    """Run the units not cached yet; return every row, in the order of ``units``."""
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    todo = []
    for u in units:
        f = cache / f"{u.key()}.json"
        if f.is_file():
            rows[u.key()] = {"started": 1, **json.loads(f.read_text())}  # (rows cached before the column)
        else:
            todo.append(u)
    # Longest first (a unit costs about as much as its recording has ranges and odometry), so that no
    # worker is left with a long unit while the others have finished.
    todo.sort(key=_cost, reverse=True)
    disable = None if progress else True
    bar = tqdm(total=len(units), initial=len(units) - len(todo), desc="ablation", unit="run", disable=disable)
    for row in map_unordered(run_unit, todo):
        with atomic_file(cache / f"{row['key']}.json") as f:
            json.dump(row, f)
        rows[row["key"]] = row
        bar.update()
    bar.close()
    return [rows[u.key()] for u in units]


def started(rows: list[dict]) -> list[dict]:
    """The rows of runs whose filter started: what every table, ratio and figure compares."""
    return [r for r in rows if r.get("started", 1)]


def _cost(unit: Unit) -> int:
    root = Path(unit.recording)
    return sum((root / f).stat().st_size for f in ("ranges.csv", "odometry.csv") if (root / f).is_file())
