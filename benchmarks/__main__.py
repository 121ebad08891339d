"""Measure epsnode's speed and memory in one run; print each figure beside its target; write JSON.

    python -m benchmarks --out benchmarks/results.json [--quick]

Ratios are measured in the same run on the same machine (a noisy one: quote them, not the seconds).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_ekf(quick: bool) -> dict:
    """The whole filter (``localize``: fixes, policy, compiled loop) against a plain loop over
    filterpy's ``ExtendedKalmanFilter`` doing the same predictions and updates on the same events."""
    from data.sim import simulate_trajectory
    from localization.ekf import localize
    from localization.reference import filterpy_replay

    rec = simulate_trajectory("case-b", 1, duration=60.0 if quick else 180.0)
    localize(rec, "fixed")  # compile (numba caches it on disk)
    ours = localize(rec, "fixed")
    x_ref, P_ref = filterpy_replay(rec, ours)
    diff = float(max(np.abs(ours.x - x_ref).max(), np.abs(ours.P - P_ref).max()))
    n = int(np.sum(ours.diagnostics["used"]))
    t_ours = _best(lambda: localize(rec, "fixed"))
    t_ref = _best(lambda: filterpy_replay(rec, ours))
    return {
        "range_updates": n,
        "ekf_updates_per_s": n / t_ours,
        "filterpy_updates_per_s": n / t_ref,
        "ekf_speedup_vs_filterpy": t_ref / t_ours,
        "ekf_max_abs_difference": diff,
    }


def bench_novelty(quick: bool) -> dict:
    from data.sim import simulate_campaign
    from novelty.detector import EPSNoDe

    nominal = [simulate_campaign("nominal", s) for s in range(5)]
    out: dict = {}
    t0 = time.perf_counter()
    det = EPSNoDe("rng", seed=0, corruption=0.0).fit(nominal)  # the paper's best: 15/30, batch 32, lr 1e-3
    out["train_rng_paper_setting_s"] = time.perf_counter() - t0
    out["train_rng_epochs"] = det.result_.epochs
    for v in ("rng", "ma", "pca"):
        d = EPSNoDe(v, epochs=10, patience=10**6, seed=0)
        t0 = time.perf_counter()
        d.fit(nominal[:2] if quick else nominal)
        out[f"train_{v}_s_per_epoch"] = (time.perf_counter() - t0) / 10
    x = np.random.default_rng(0).normal(size=(1_000_000, 4)) * det.scale_ + det.mean_
    t = _best(lambda: det.score_samples(x))
    out["scoring_vectors_per_s"] = len(x) / t
    return out


def bench_simulator(quick: bool) -> dict:
    from data.sim import load_scenario, simulate_campaign, simulate_trajectory

    sc = load_scenario("nominal")
    t0 = time.perf_counter()
    n = sum(len(simulate_campaign(sc, s).ranges) for s in range(5))
    n += len(simulate_trajectory(sc, 0, duration=180.0).ranges)
    el = time.perf_counter() - t0
    return {"simulator_measurements_per_s": n / el, "paper_set_5_campaigns_plus_3min_trajectory_s": el}


# The measured command runs in a child that writes its own high-water mark (VmHWM, reset by exec) on
# exit: a parent's rusage would also count the pages a forked child shared with this big process.
_WRAP = """
import runpy, sys
out, module, *args = sys.argv[1:]
sys.argv = [module, *args]
try:
    runpy.run_module(module, run_name="__main__", alter_sys=True)
except SystemExit as e:
    if e.code not in (0, None):
        raise
finally:
    with open("/proc/self/status") as f:
        hwm = next(line for line in f if line.startswith("VmHWM")).split()[1]
    with open(out, "w") as f:
        f.write(hwm)
"""


def _peak_child_rss_mb(module: str, *args: str) -> tuple[float, float]:
    """Wall time and peak RSS [MB] of ``python -m module args`` in a child process."""
    with tempfile.NamedTemporaryFile("r", suffix=".hwm") as hwm:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-c", _WRAP, hwm.name, module, *args],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wall = time.perf_counter() - t0
        return wall, int(open(hwm.name).read()) / 1024  # VmHWM is in kB


def bench_demo() -> dict:
    with tempfile.TemporaryDirectory() as d:
        wall, rss = _peak_child_rss_mb("eval.cli", "demo", "--out", str(Path(d) / "demo"))
    return {"demo_wall_s": wall, "demo_peak_rss_mb": rss}


def bench_scaling(quick: bool) -> dict:
    """localize time and peak memory (each in a fresh process) for longer logs and more anchors."""
    out: dict = {}
    lengths = (1, 4) if quick else (1, 4, 16)
    with tempfile.TemporaryDirectory() as d:
        for k in lengths:
            rec_dir = Path(d) / f"len{k}"
            _simulate_in_child(rec_dir, 600.0 * k, 4)
            wall, rss = _peak_child_rss_mb("eval.cli", "localize", str(rec_dir), "--out", str(Path(d) / f"out{k}"))
            out[f"localize_{k}x_s"] = wall
            out[f"localize_{k}x_peak_rss_mb"] = rss
        for n in (4, 8, 16):
            rec_dir = Path(d) / f"anchors{n}"
            _simulate_in_child(rec_dir, 120.0, n)
            wall, rss = _peak_child_rss_mb("eval.cli", "localize", str(rec_dir), "--out", str(Path(d) / f"outa{n}"))
            out[f"localize_{n}_anchors_s"] = wall
            out[f"localize_{n}_anchors_peak_rss_mb"] = rss
    # Streamed means flat: the longest log's peak memory over the shortest's. Linear means the
    # time each further 1x of log costs stays the same (the fixed start-up cost cancels).
    top = lengths[-1]
    out[f"localize_peak_rss_{top}x_over_1x"] = out[f"localize_{top}x_peak_rss_mb"] / out["localize_1x_peak_rss_mb"]
    if len(lengths) >= 3:
        a, b, c = lengths
        slope_ab = (out[f"localize_{b}x_s"] - out[f"localize_{a}x_s"]) / (b - a)
        slope_bc = (out[f"localize_{c}x_s"] - out[f"localize_{b}x_s"]) / (c - b)
        out["localize_time_per_1x_16x_vs_4x"] = slope_bc / slope_ab
    return out


def _simulate_in_child(path: Path, duration: float, n_anchors: int) -> None:
    """Simulate in a child process, so that this process stays small for the measurements after it."""
    code = (
        "import pathlib; from benchmarks.__main__ import _simulate_long; "
        f"_simulate_long(pathlib.Path({str(path)!r}), {duration}, {n_anchors})"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _simulate_long(path: Path, duration: float, n_anchors: int) -> None:
    import dataclasses

    from data.sim import load_scenario, simulate_trajectory

    sc = load_scenario("nominal")
    if n_anchors != len(sc.anchors):
        ang = np.linspace(0, 2 * np.pi, n_anchors, endpoint=False)
        c = np.array(sc.size[:2]) / 2
        pos = np.column_stack([c[0] + 2.6 * np.cos(ang), c[1] + 2.3 * np.sin(ang), np.full(n_anchors, 2.0)])
        sc = dataclasses.replace(sc, anchors=pos, anchor_ids=np.arange(1, n_anchors + 1))
    simulate_trajectory(sc, 0, duration=duration, twr_rate_hz=10.0 * n_anchors).save(path)


TARGETS = {
    "ekf_speedup_vs_filterpy": (">=", 10.0),
    "scoring_vectors_per_s": (">=", 1_000_000.0),
    "train_rng_paper_setting_s": ("<=", 60.0),
    "paper_set_5_campaigns_plus_3min_trajectory_s": ("<=", 60.0),
    "demo_wall_s": ("<=", 180.0),
    "demo_peak_rss_mb": ("<=", 2048.0),
    "ekf_max_abs_difference": ("<=", 1e-9),
    "localize_peak_rss_16x_over_1x": ("<=", 1.25),
    "localize_peak_rss_4x_over_1x": ("<=", 1.25),
    "localize_time_per_1x_16x_vs_4x": ("<=", 1.25),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("benchmarks/results.json"))
    p.add_argument("--quick", action="store_true", help="shorter logs, no 16x scaling (a smoke run)")
    p.add_argument("--skip", nargs="*", default=[], choices=["ekf", "novelty", "simulator", "demo", "scaling"])
    args = p.parse_args(argv)
    results: dict = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}
    }
    for name, fn in (
        ("ekf", lambda: bench_ekf(args.quick)),
        ("novelty", lambda: bench_novelty(args.quick)),
        ("simulator", lambda: bench_simulator(args.quick)),
        ("demo", bench_demo),
        ("scaling", lambda: bench_scaling(args.quick)),
    ):
        if name in args.skip:
            continue
        print(f"[{name}]", flush=True)
        part = fn()
        results[name] = part
        for k, v in part.items():
            line = f"  {k:<48} {v:>14.6g}"
            if k in TARGETS:
                op, target = TARGETS[k]
                ok = v >= target if op == ">=" else v <= target
                line += f"   target {op} {target:g}  {'met' if ok else 'NOT met'}"
            print(line, flush=True)
    results["targets"] = {k: {"op": op, "target": t} for k, (op, t) in TARGETS.items()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
