"""The paper's hyperparameter search (Table 1), validated on nominal data only, resumable.

Each configuration is one work unit: train on the nominal recordings, report the best validation
loss. Finished units are appended to ``results.jsonl`` keyed by a hash of the unit and of the data,
so an interrupted search resumes where it stopped. How units run (in this process, in a process
pool, on Ray) is the caller's choice: ``run_search`` takes a ``map_unordered`` function.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

# Table 1 of the paper: E1 (= D1), E2, batch size, learning rate, per variant.
PAPER_GRID: dict[str, dict[str, tuple]] = {
    "rng": {"e1": (5, 15, 20), "e2": (20, 30, 40), "batch_size": (16, 32, 64), "lr": (0.001, 0.01)},
    "ma": {"e1": (50, 55, 60, 65, 70), "e2": (70, 75, 80, 85, 90), "batch_size": (16, 32, 64), "lr": (0.001, 0.01)},
    "pca": {
        "e1": (120, 125, 130, 135, 140),
        "e2": (145, 150, 155, 160, 165),
        "batch_size": (16, 32, 64),
        "lr": (0.001, 0.01),
    },
}


@dataclass(frozen=True)
class Unit:
    features: str
    e1: int
    e2: int
    batch_size: int
    lr: float
    epochs: int
    seed: int
    nominal: tuple[str, ...]  # recording directories

    def key(self, data_digest: str) -> str:
        text = json.dumps({**asdict(self), "nominal": None, "data": data_digest}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def units(variants: Iterable[str], nominal: list[str], epochs: int, seed: int, limit: int | None = None) -> list[Unit]:
    """Every Table 1 combination of the chosen variants (the first ``limit`` per variant if given)."""
    out = []
    for v in variants:
        grid = PAPER_GRID[v]
        combos = list(itertools.product(grid["e1"], grid["e2"], grid["batch_size"], grid["lr"]))
        for e1, e2, bs, lr in combos[:limit]:
            out.append(Unit(v, e1, e2, bs, lr, epochs, seed, tuple(nominal)))
    return out


def data_digest(nominal: list[str]) -> str:
    """Content hash of the nominal recordings (their CSV and npy files)."""
    h = hashlib.sha256()
    for d in sorted(nominal):
        for f in sorted(Path(d).iterdir()):
            if f.is_file():
                h.update(f.name.encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:20]


def run_unit(unit: Unit) -> dict:
    """Train one configuration; return its validation result (importable, so any executor can run it)."""
    from data.recording import load_recording
    from novelty.detector import EPSNoDe

    recs = [load_recording(p) for p in unit.nominal]
    t0 = time.perf_counter()
    det = EPSNoDe(
        unit.features, unit.e1, unit.e2, unit.batch_size, unit.lr, epochs=unit.epochs, seed=unit.seed, corruption=0.0
    )  # the paper's Table 1 search, on its plain autoencoder
    det.fit(recs)
    return {
        **{k: v for k, v in asdict(unit).items() if k != "nominal"},
        "val_loss": det.result_.best_val_loss,
        "epochs_run": det.result_.epochs,
        "seconds": time.perf_counter() - t0,
    }


def run_search(
    out: str | Path,
    todo: list[Unit],
    map_unordered: Callable[[Callable, list], Iterator[dict]],
    progress: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Run the units not yet in ``out/results.jsonl``; return every result (old and new)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_file = out / "results.jsonl"
    digest = data_digest(list(todo[0].nominal)) if todo else ""
    done: dict[str, dict] = {}
    if results_file.exists():
        for line in results_file.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                done[row["key"]] = row
    pending = [u for u in todo if u.key(digest) not in done]
    by_key = {u.key(digest): u for u in pending}
    if progress:
        progress(len(todo) - len(pending), len(todo))
    with open(results_file, "a") as f:
        for result in map_unordered(run_unit, pending):
            unit = Unit(
                **{k: result[k] for k in ("features", "e1", "e2", "batch_size", "lr", "epochs", "seed")},
                nominal=todo[0].nominal,
            )
            key = unit.key(digest)
            row = {"key": key, **result}
            # One line per finished unit, flushed at once: a crash loses at most the unit in flight.
            f.write(json.dumps(row) + "\n")
            f.flush()
            done[key] = row
            by_key.pop(key, None)
            if progress:
                progress(len(todo) - len(by_key), len(todo))
    wanted = {u.key(digest) for u in todo}
    return [done[k] for k in done if k in wanted]


def best_per_variant(results: list[dict]) -> dict[str, dict]:
    """The paper's Table 2: the configuration with the lowest nominal validation loss per variant."""
    best: dict[str, dict] = {}
    for r in results:
        v = r["features"]
        if v not in best or r["val_loss"] < best[v]["val_loss"]:
            best[v] = r
    return best


def table2(best: dict[str, dict]) -> str:
    lines = [
        "| Architecture | E1,D1 | E2 | Batch size | Learning rate | nominal val. loss |",
        "|---|---|---|---|---|---|",
    ]
    for v in PAPER_GRID:
        if v in best:
            b = best[v]
            lines.append(
                f"| EPSNoDe_{v.upper()} | {b['e1']} | {b['e2']} | {b['batch_size']} | {b['lr']:g} "
                f"| {b['val_loss']:.5f} |"
            )
    return "\n".join(lines)
