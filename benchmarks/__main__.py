"""Measure epsnode's speed and memory in one run; print each figure beside its target; write JSON.

    python -m benchmarks --out benchmarks/results.json [--quick]
    python -m benchmarks --only kernel long --baseline REV    # against another commit, alternating
    python -m benchmarks table benchmarks/results.json --out eval/docs/benchmarks.md

``table`` writes the JSON's figures as one markdown table, with the commit and machine that made them.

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


def _peak_child_rss_mb(module: str, *args: str, code: Path | None = None) -> tuple[float, float]:
    """Wall time and peak RSS [MB] of ``python -m module args`` in a child process (importing the
    epsnode found in ``code`` if given: another checkout's, ahead of this one)."""
    env = dict(os.environ, PYTHONPATH=str(code)) if code else None
    with tempfile.NamedTemporaryFile("r", suffix=".hwm") as hwm:
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-c", _WRAP, hwm.name, module, *args],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd=code,
            env=env,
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


def _simulate_in_child(path: Path, duration: float, n_anchors: int, rate: float | None = None) -> None:
    """Simulate in a child process, so that this process stays small for the measurements after it."""
    code = (
        "import pathlib; from benchmarks.__main__ import _simulate_long; "
        f"_simulate_long(pathlib.Path({str(path)!r}), {duration}, {n_anchors}, {rate})"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _simulate_long(path: Path, duration: float, n_anchors: int, rate: float | None = None) -> None:
    """The nominal office with ``n_anchors`` on an ellipse, ranges at ``rate`` Hz in all (10 Hz per
    anchor by default); a high rate's recording is made in blocks and saved without its CIRs (a
    range-only run does not read them)."""
    import dataclasses

    from data.recording import RANGES, Table
    from data.sim import load_scenario, simulate_trajectory

    sc = load_scenario("nominal")
    if n_anchors != len(sc.anchors):
        ang = np.linspace(0, 2 * np.pi, n_anchors, endpoint=False)
        c = np.array(sc.size[:2]) / 2
        pos = np.column_stack([c[0] + 2.6 * np.cos(ang), c[1] + 2.3 * np.sin(ang), np.full(n_anchors, 2.0)])
        sc = dataclasses.replace(sc, anchors=pos, anchor_ids=np.arange(1, n_anchors + 1))
    if rate is None:
        simulate_trajectory(sc, 0, duration=duration, twr_rate_hz=10.0 * n_anchors).save(path)
        return
    rec = simulate_trajectory(sc, 0, duration=duration, twr_rate_hz=rate, measure_block=50_000)
    r = rec.ranges
    ranges = Table(RANGES, {k: v for k, v in r.columns.items() if k not in ("cir_row", "fp_index")}, r.extra)
    meta = {k: v for k, v in rec.meta.items() if k != "cir_length"}
    dataclasses.replace(rec, ranges=ranges, cir=None, meta=meta).save(path)


def _event_buffers(rec):
    """The odometry and range buffers the compiled loop reads for ``rec``, and the run they are for."""
    from localization.ekf import Run
    from localization.ranges import odometry_buffer

    run = Run(rec, True, "fixed")
    odo = np.ascontiguousarray(odometry_buffer(rec.odometry))
    rng = np.ascontiguousarray(run.context.buffer(rec.ranges))
    return run, odo, rng


def _kernel(quick: bool, baseline: str | None) -> dict:
    return bench_kernel_against(quick, baseline) if baseline else bench_kernel(quick)


def bench_kernel_against(quick: bool, baseline: str, rounds: int = 3) -> dict:
    """:func:`bench_kernel` here and in a worktree of ``baseline``, each in a child process, taking
    turns ``rounds`` times: the best events/s of each and their ratio (>= 1: no speed lost)."""
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        old = _baseline_worktree(d / "baseline", baseline)
        if old is None:
            return {"skipped": f"no git worktree of {baseline} (not a git checkout?)"}
        best = {"old": 0.0, "new": 0.0}
        try:
            for _ in range(rounds):
                for name, code in (("old", old), ("new", None)):
                    out = d / f"{name}.json"
                    args = ["--only", "kernel", "--out", str(out)] + (["--quick"] if quick else [])
                    env = dict(os.environ, PYTHONPATH=str(code)) if code else None
                    subprocess.run(
                        [sys.executable, "-m", "benchmarks", *args], check=True, capture_output=True, cwd=code, env=env
                    )
                    best[name] = max(best[name], json.loads(out.read_text())["kernel"]["kernel_events_per_s"])
        finally:
            _remove_worktree(old)
    return {
        "kernel_baseline_events_per_s": best["old"],
        "kernel_events_per_s": best["new"],
        "kernel_over_baseline_speed": best["new"] / best["old"],
    }


def bench_kernel(quick: bool) -> dict:
    """The compiled loop alone (``kernel.run_chunk`` over prepared buffers) against the minimal loop
    of ``benchmarks.kernel_limit`` on the same events: range updates/s and the ratio of the two."""
    from benchmarks.kernel_limit import minimal_loop, model_loop
    from data.sim import simulate_trajectory
    from localization import kernel as K
    from localization.ekf import Run

    rec = simulate_trajectory("nominal", 0, duration=120.0 if quick else 600.0)
    run, odo, rng = _event_buffers(rec)
    L = run.localizer
    dim = run.motion.dim
    n_events = len(odo) + len(rng)
    used = []

    def ours():
        fresh = Run(rec, True, "fixed").localizer  # a filter that has seen nothing
        out = K.new_outputs(len(odo), len(rng), dim)
        inputs = fresh.loop_inputs(native=True)
        t0 = time.perf_counter()
        K.run_chunk(K.Streams(odo, True, rng, True), *inputs, out)
        elapsed = time.perf_counter() - t0
        used.append(int(out.diag["used"][: out.filled[1]].sum()))
        return elapsed

    def limit():
        x, P, out = np.array([2.0, 1.5, 0.0]), np.eye(3) * 0.1, np.empty((n_events, 13))
        t0 = time.perf_counter()
        minimal_loop(odo, rng, L.anchors, L.tags[0, 2], x, P, 0.05**2, 1e-4, out)
        return time.perf_counter() - t0

    def model():
        x, P, u = np.r_[2.0, 1.5, np.zeros(dim - 2)], np.eye(dim) * 0.1, np.array([0.0, 0.0, 1e-4, 1e-3, 0.0])
        out = np.empty((n_events, 1 + dim + dim * dim))
        predict = run.motion.compiled.native
        index, params = run.motion.index.array(), np.ascontiguousarray(run.motion.params(), float)
        t0 = time.perf_counter()
        model_loop(odo, rng, L.anchors, L.tags, index, predict, params, x, P, u, 0.05**2, out)
        return time.perf_counter() - t0

    ours(), limit(), model()  # compile / load the caches
    # Interleaved, so that the machine's drift during the run falls on all three alike.
    times = np.array([[ours(), limit(), model()] for _ in range(7)]).min(axis=0)
    t_ours, t_limit, t_model = times
    return {
        "kernel_events": n_events,
        "kernel_range_updates_per_s": used[-1] / t_ours,
        "kernel_events_per_s": n_events / t_ours,
        "minimal_loop_events_per_s": n_events / t_limit,
        "kernel_over_minimal_loop": t_ours / t_limit,
        "model_arithmetic_loop_events_per_s": n_events / t_model,
        "kernel_over_model_arithmetic_loop": t_ours / t_model,
        "model_arithmetic_over_minimal_loop": t_model / t_limit,
    }


# The code the speed targets are measured against: the commit before the columnar IO and
# the allocation-free filter core. Run from a git worktree, in the same run as today's code.
BASELINE_COMMIT = "37bf2e9"


def _baseline_worktree(where: Path, commit: str = BASELINE_COMMIT) -> Path | None:
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        ["git", "-C", str(root), "worktree", "add", "--detach", str(where), commit], capture_output=True
    )
    return where if done.returncode == 0 else None


def _remove_worktree(where: Path) -> None:
    root = Path(__file__).resolve().parents[1]
    subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(where)], capture_output=True)


def _alternating(repeat: int, out: Path, codes: dict[str, Path | None], *args: str) -> dict[str, tuple[float, float]]:
    """``epsnode ARGS --out out/NAME`` with each checkout of ``codes`` (None: this one): once each to
    warm numba's and the page cache, then ``repeat`` rounds taking turns, so that the machine's drift
    falls on all alike. Per name: the best wall time and the highest peak RSS [MB]."""
    for name, code in codes.items():
        _peak_child_rss_mb("eval.cli", *args, "--out", str(out / f"warm-{name}"), code=code)
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in codes}
    for _ in range(repeat):
        for name, code in codes.items():
            runs[name].append(_peak_child_rss_mb("eval.cli", *args, "--out", str(out / name), code=code))
    return {name: (min(w for w, _ in r), max(m for _, m in r)) for name, r in runs.items()}


def bench_localize_long(quick: bool, baseline: str = BASELINE_COMMIT) -> dict:
    """``epsnode localize --policy fixed`` on a simulated 30-minute log (5 with --quick), today's
    code against the baseline commit's, each in fresh processes; the outputs compared."""
    from data.csvio import read_numbers, write_columns

    minutes = 5 if quick else 30
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        _simulate_in_child(d / "rec", 60.0 * minutes, 4)
        old = _baseline_worktree(d / "baseline", baseline)
        if old is None:
            return {"skipped": f"no git worktree of {baseline} (not a git checkout?)"}
        try:
            best = _alternating(3, d, {"old": old, "new": None}, "localize", str(d / "rec"), "--policy", "fixed")
        finally:
            _remove_worktree(old)
        (t_old, m_old), (t_new, m_new) = best["old"], best["new"]
        a, b = read_numbers(d / "old" / "trajectory.csv"), read_numbers(d / "new" / "trajectory.csv")
        # The same states to rounding (the filter core's arithmetic was reordered) ...
        diff = max(float(np.nanmax(np.abs(a[k] - b[k]))) for k in a)
        # ... and the same bytes for the same numbers: today's writer gives the baseline's file back.
        old_text = (d / "old" / "trajectory.csv").read_bytes()
        write_columns(d / "rewritten.csv", list(a), list(a.values()))
        same_bytes = (d / "rewritten.csv").read_bytes() == old_text
    return {
        f"localize_{minutes}min_baseline_s": t_old,
        f"localize_{minutes}min_s": t_new,
        f"localize_{minutes}min_speedup": t_old / t_new,
        f"localize_{minutes}min_baseline_peak_rss_mb": m_old,
        f"localize_{minutes}min_peak_rss_mb": m_new,
        f"localize_{minutes}min_peak_rss_over_baseline": m_new / m_old,
        f"localize_{minutes}min_max_state_difference": diff,
        f"localize_{minutes}min_outputs_rewritten_byte_identical": float(same_bytes),
    }


# The code before the high-rate work (compiled fixes and writer, --output-rate, larger chunks).
HIGH_RATE_BASELINE = "cd3e6ad"


def _same_decisions(a: Path, b: Path) -> tuple[float, bool]:
    """Two runs' outputs side by side: the largest difference of their states (every trajectory.csv
    column) and whether diagnostics.csv has the same rows, each range used or not alike (a later
    commit may add diagnostics columns: ``sigma``, ``ambiguous``)."""
    import csv

    from data.csvio import read_numbers

    ta, tb = read_numbers(a / "trajectory.csv"), read_numbers(b / "trajectory.csv")
    if list(ta) != list(tb) or len(ta["t"]) != len(tb["t"]):
        return float("inf"), False
    diff = max(float(np.nanmax(np.abs(ta[k] - tb[k]), initial=0.0)) for k in ta)
    with open(a / "diagnostics.csv", newline="") as fa, open(b / "diagnostics.csv", newline="") as fb:
        ra, rb = csv.DictReader(fa), csv.DictReader(fb)
        same = all(x["t"] == y["t"] and x["used"] == y["used"] for x, y in zip(ra, rb, strict=False))
        same = same and next(ra, None) is None and next(rb, None) is None
    return diff, same


def bench_high_rate(quick: bool) -> dict:
    """``epsnode localize`` (gating) on a simulated 2 kHz, 8-anchor log of 10 minutes (1 with
    --quick): today's code against HIGH_RATE_BASELINE's, alternating, every state written; then
    today's with ``--output-rate 100`` (ranges a second, end to end); and, without --quick, the peak
    memory of an hour of the same rate (the log six times over, each copy 10 minutes later)."""
    minutes = 1 if quick else 10
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        _simulate_in_child(d / "rec", 60.0 * minutes, 8, 2000.0)
        n_ranges = sum(1 for _ in open(d / "rec" / "ranges.csv")) - 1
        old = _baseline_worktree(d / "baseline", HIGH_RATE_BASELINE)
        if old is None:
            return {"skipped": f"no git worktree of {HIGH_RATE_BASELINE} (not a git checkout?)"}
        try:
            best = _alternating(3, d, {"old": old, "new": None}, "localize", str(d / "rec"))
        finally:
            _remove_worktree(old)
        # The fixes stop at a nanometre's step and start from the one before (not ten steps from the
        # centroid): the same states to rounding, and the same decisions.
        diff, same = _same_decisions(d / "old", d / "new")
        thin = _alternating(3, d, {"thin": None}, "localize", str(d / "rec"), "--output-rate", "100")["thin"]
        out = {
            "high_rate_ranges": n_ranges,
            f"high_rate_{minutes}min_baseline_s": best["old"][0],
            f"high_rate_{minutes}min_s": best["new"][0],
            "high_rate_speedup": best["old"][0] / best["new"][0],
            "high_rate_max_state_difference": diff,
            "high_rate_same_ranges_used": float(same),
            "high_rate_output_rate_100_s": thin[0],
            "high_rate_output_rate_100_ranges_per_s": n_ranges / thin[0],
            "high_rate_output_rate_100_peak_rss_mb": thin[1],
        }
        if not quick:
            _repeat_recording(d / "rec", d / "hour", 6, 60.0 * minutes)
            hour = _alternating(1, d, {"hour": None}, "localize", str(d / "hour"), "--output-rate", "100")["hour"]
            out["high_rate_1h_output_rate_100_s"] = hour[0]
            out["high_rate_1h_peak_rss_mb"] = hour[1]
            out["high_rate_1h_peak_rss_over_10min"] = hour[1] / thin[1]
    return out


def _repeat_recording(src: Path, dst: Path, times: int, period: float) -> None:
    """``src`` ``times`` over, copy k shifted by k * period [s] (the robot jumps back to its start)."""
    import dataclasses

    from data import load_recording
    from data.recording import Table

    rec = load_recording(src)

    def repeated(table: Table) -> Table:
        cols = {
            k: np.concatenate([v + i * period if k == "t" else v for i in range(times)])
            for k, v in table.columns.items()
        }
        return Table(table.schema, cols, {k: np.concatenate([v] * times) for k, v in table.extra.items()})

    parts = {name: repeated(getattr(rec, name)) for name in ("ranges", "odometry", "ground_truth")}
    dataclasses.replace(rec, **parts).save(dst)


def bench_labyrinth() -> dict:
    """``epsnode localize`` on the real 30 s Labyrinth recording, wall time of the whole command,
    today's code and the baseline commit's alternating (best of five each): the issue's 1.4 s was
    the baseline's on the machine of its day, so the ratio is what carries from one machine to another."""
    src = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "labyrinth"
    if not src.is_dir():
        return {"skipped": f"{src} is absent"}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rec = d / "lab"
        subprocess.run(
            [sys.executable, "-m", "eval.cli", "import", "labyrinth", str(src), "--out", str(rec)],
            check=True,
            capture_output=True,
        )
        old = _baseline_worktree(d / "baseline")
        try:
            codes = {"new": None} if old is None else {"new": None, "old": old}
            best = _alternating(5, d, codes, "localize", str(rec))
        finally:
            if old is not None:
                _remove_worktree(old)
    out = {"localize_labyrinth_wall_s": best["new"][0], "localize_labyrinth_peak_rss_mb": best["new"][1]}
    if "old" in best:
        out["localize_labyrinth_baseline_wall_s"] = best["old"][0]
        out["localize_labyrinth_speedup"] = best["old"][0] / best["new"][0]
    return out


def bench_ablation(quick: bool) -> dict:
    """The ablation's own speed: its units (recordings prepared and cached first) run with 1 and 2
    local workers, and on a local Ray when Ray is installed; results.csv rows compared.

    A worker starts in about 2 s here (imports, compiled code loaded): the sweep is sized like a
    real one - every policy on each recording, half a minute of runs on one worker - so that the
    figure is the sweep's and not the start-up's.
    """
    from eval.ablation import AblationConfig, execute, prepare
    from eval.executors import local

    policies = ["fixed", "gating", "robust", "robust-gm", "residual", "residual+gating", "gating+robust", "oracle"]
    cfg = AblationConfig(
        seeds=list(range(4 if quick else 10)),
        policies=policies[:4] if quick else policies,
        scenarios=["case-b", "case-c"],
        duration=120.0 if quick else 600.0,
    )
    out: dict = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        units, _ = prepare(cfg, d / "prepared", progress=False)
        results = {}
        for name, executor in (("1_worker", local(1)), ("2_workers", local(2))):
            t0 = time.perf_counter()
            rows = execute(units, d / name, executor, progress=False)
            out[f"ablation_units_per_s_{name}"] = len(units) / (time.perf_counter() - t0)
            results[name] = [{k: v for k, v in r.items() if k != "runtime_s"} for r in rows]
        try:
            import ray

            from eval.executors import ray as ray_executor

            t0 = time.perf_counter()
            rows = execute(units, d / "ray", ray_executor(), progress=False)
            out["ablation_units_per_s_ray"] = len(units) / (time.perf_counter() - t0)
            results["ray"] = [{k: v for k, v in r.items() if k != "runtime_s"} for r in rows]
            ray.shutdown()
        except ImportError:
            pass
    out["ablation_units"] = len(units)
    out["ablation_speedup_2_workers"] = out["ablation_units_per_s_2_workers"] / out["ablation_units_per_s_1_worker"]
    out["ablation_results_equal_across_executors"] = float(all(r == results["1_worker"] for r in results.values()))
    return out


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
    "kernel_range_updates_per_s": (">=", 1_000_000.0),
    "kernel_over_minimal_loop": ("<=", 2.0),
    "localize_30min_speedup": (">=", 5.0),
    "localize_30min_peak_rss_over_baseline": ("<=", 1.0),
    "localize_30min_max_state_difference": ("<=", 1e-9),
    "localize_30min_outputs_rewritten_byte_identical": (">=", 1.0),
    "localize_labyrinth_wall_s": ("<=", 0.5),
    "ablation_speedup_2_workers": (">=", 1.7),
    "ablation_results_equal_across_executors": (">=", 1.0),
    "high_rate_speedup": (">=", 3.0),
    "high_rate_output_rate_100_ranges_per_s": (">=", 300_000.0),
    "high_rate_max_state_difference": ("<=", 1e-9),
    "high_rate_same_ranges_used": (">=", 1.0),
    "high_rate_1h_peak_rss_over_10min": ("<=", 1.25),
}


def _machine() -> dict:
    """Where the figures come from: the commit (and whether the tree had changes), the CPU, Python."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
        return done.stdout.strip() if done.returncode == 0 else ""

    cpu = next((line.split(":", 1)[1].strip() for line in _cpuinfo() if line.startswith("model name")), "")
    return {
        "commit": git("rev-parse", "--short", "HEAD"),
        "tree_changed": bool(git("status", "--porcelain", "--untracked-files=no")),
        "cpu": cpu or platform.processor(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
    }


def _cpuinfo() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []


def table(results: dict) -> str:
    """The figures of one ``python -m benchmarks`` run as markdown: each beside its target, if any."""
    m = results.get("machine", {})
    changed = " (with uncommitted changes)" if m.get("tree_changed") else ""
    lines = [
        "# Benchmarks: the latest run",
        "",
        "Written by `python -m benchmarks table benchmarks/results.json --out eval/docs/benchmarks.md` from",
        f"`python -m benchmarks` at commit `{m.get('commit', '?')}`{changed}, on {m.get('cpus', '?')} cores of "
        f"{m.get('cpu') or '?'} (Python {m.get('python', '?')}). Ratios are of runs alternating in that one run.",
        "",
        "| part | figure | value | target |",
        "|---|---|---|---|",
    ]
    targets = results.get("targets", {})
    for part, figures in results.items():
        if part in ("machine", "targets") or not isinstance(figures, dict):
            continue
        for name, value in figures.items():
            shown = value if isinstance(value, str) else f"{value:.4g}"
            goal = ""
            if name in targets and not isinstance(value, str):
                op, target = targets[name]["op"], targets[name]["target"]
                ok = value >= target if op == ">=" else value <= target
                goal = f"{op} {target:g}: " + ("met" if ok else "**not met**")
            lines.append(f"| {part} | `{name}` | {shown} | {goal} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["table"]:
        t = argparse.ArgumentParser(prog="python -m benchmarks table")
        t.add_argument("results", type=Path)
        t.add_argument("--out", type=Path, required=True)
        a = t.parse_args(argv[1:])
        text = table(json.loads(a.results.read_text()))
        tmp = a.out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(a.out)
        print(f"wrote {a.out}")
        return 0
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("benchmarks/results.json"))
    p.add_argument("--quick", action="store_true", help="shorter logs, no 16x scaling (a smoke run)")
    names = ["ekf", "kernel", "novelty", "simulator", "demo", "scaling", "long", "high-rate", "labyrinth", "ablation"]
    p.add_argument("--skip", nargs="*", default=[], choices=names)
    p.add_argument("--only", nargs="*", default=[], choices=names, help="run just these")
    p.add_argument(
        "--baseline",
        metavar="REV",
        help=f"kernel and long against this commit, alternating (default: kernel alone; long: {BASELINE_COMMIT})",
    )
    args = p.parse_args(argv)
    results: dict = {"machine": _machine()}
    for name, fn in (
        ("ekf", lambda: bench_ekf(args.quick)),
        ("kernel", lambda: _kernel(args.quick, args.baseline)),
        ("novelty", lambda: bench_novelty(args.quick)),
        ("simulator", lambda: bench_simulator(args.quick)),
        ("demo", bench_demo),
        ("scaling", lambda: bench_scaling(args.quick)),
        ("long", lambda: bench_localize_long(args.quick, args.baseline or BASELINE_COMMIT)),
        ("high-rate", lambda: bench_high_rate(args.quick)),
        ("labyrinth", bench_labyrinth),
        ("ablation", lambda: bench_ablation(args.quick)),
    ):
        if name in args.skip or (args.only and name not in args.only):
            continue
        print(f"[{name}]", flush=True)
        part = fn()
        results[name] = part
        for k, v in part.items():
            if isinstance(v, str):  # a part that could not run here, and why
                print(f"  {k:<48} {v}", flush=True)
                continue
            line = f"  {k:<48} {v:>14.6g}"
            # The speed targets are against each part's own baseline, not another commit's.
            if k in TARGETS and not (args.baseline and name in ("kernel", "long") and "speedup" in k):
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
