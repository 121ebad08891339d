"""Behaviour before and after a refactoring: run the same commands on two trees, compare the files.

    python benchmarks/equivalence.py run --out DIR [--no-demo]   # in the tree under test
    python benchmarks/equivalence.py compare DIR_BEFORE DIR_AFTER

``run`` drives only the command line (``python -m eval.cli`` from the current directory), so the
same script runs unchanged on an old commit: it simulates one trajectory of every built-in scenario,
imports Labyrinth when ``../shared/data`` is present, trains small ``rng`` and ``rng-fp`` detectors,
runs ``epsnode localize`` for every policy (and both constant-velocity models) on each recording,
and ``epsnode demo``. Every command's status, stdout and stderr are kept too.

``compare`` says, file by file, whether the two runs are byte-identical; where they are not, CSV
files are compared number by number (largest absolute difference; equal when <= 1e-12). Columns
that measure time (``runtime_s``) and files that carry a wall time (``report.md``) or a recording
id (``.rrd``) are skipped. Exit status 1 if anything differs by more than the tolerance.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

POLICIES = [
    "fixed",
    "gating",
    "robust",
    "robust-gm",
    "residual",
    "novelty",
    "novelty+bias",
    "novelty+gating",
    "oracle",
    "oracle-r",
]
SCENARIOS = ["nominal", "case-a", "case-b", "case-c"]
TOLERANCE = 1e-12
SKIP_COLUMNS = {"runtime_s"}
SKIP_FILES = {"report.md"}
SKIP_SUFFIXES = {".rrd", ".pt", ".png"}


def _cli(log: list, *argv: str) -> int:
    p = subprocess.run([sys.executable, "-m", "eval.cli", *map(str, argv)], capture_output=True, text=True)
    log.append({"argv": list(map(str, argv)), "status": p.returncode, "stdout": p.stdout, "stderr": p.stderr})
    print(f"[{p.returncode}] epsnode {' '.join(map(str, argv))}", flush=True)
    return p.returncode


def run(out: Path, demo: bool) -> None:
    out.mkdir(parents=True, exist_ok=True)
    log: list = []
    train = []
    for seed, path in ((100, "lawnmower"), (101, "loop")):
        d = out / f"train-{seed}"
        _cli(
            log,
            "simulate",
            "nominal",
            "--kind",
            "trajectory",
            "--seed",
            seed,
            "--path",
            path,
            "--duration",
            60,
            "--out",
            d,
        )
        train.append(d)
    models = {}
    for v in ("rng", "rng-fp"):
        models[v] = out / f"{v}.pt"
        _cli(log, "train", *train, "--features", v, "--epochs", 40, "--seed", 0, "--out", models[v])
    recs = {}
    for sc in SCENARIOS:
        recs[sc] = out / f"rec-{sc}"
        _cli(log, "simulate", sc, "--kind", "trajectory", "--seed", 0, "--duration", 40, "--out", recs[sc])
    labyrinth = Path.cwd().parent / "shared" / "data" / "labyrinth"
    if labyrinth.is_dir():
        recs["labyrinth"] = out / "rec-labyrinth"
        _cli(log, "import", "labyrinth", labyrinth, "--out", recs["labyrinth"])
    for name, rec in recs.items():
        for pol in POLICIES:
            variants = models if "novelty" in pol else {"-": None}
            for v, model in variants.items():
                args = ["localize", rec, "--policy", pol, "--out", out / "runs" / f"{name}-{pol}-{v}"]
                _cli(log, *args, *(["--model", model] if model else []))
        for motion in ("cv2d", "cv3d"):
            _cli(
                log,
                "localize",
                rec,
                "--policy",
                "gating",
                "--motion",
                motion,
                "--out",
                out / "runs" / f"{name}-{motion}",
            )
    if demo:
        _cli(log, "demo", "--out", out / "demo")
    (out / "commands.json").write_text(json.dumps(log, indent=1) + "\n")


def _files(root: Path) -> dict[str, Path]:
    return {
        str(p.relative_to(root)): p
        for p in sorted(root.rglob("*"))
        if p.is_file() and "cache" not in p.parts and p.suffix not in SKIP_SUFFIXES and p.name not in SKIP_FILES
    }


def _csv_difference(a: Path, b: Path) -> float:
    """Largest absolute difference of two CSV files' numbers (inf where their shape or text differs)."""
    with open(a, newline="") as fa, open(b, newline="") as fb:
        ra, rb = list(csv.reader(fa)), list(csv.reader(fb))
    if len(ra) != len(rb) or not ra or ra[0] != rb[0]:
        return math.inf
    keep = [k for k, h in enumerate(ra[0]) if h not in SKIP_COLUMNS]
    worst = 0.0
    for la, lb in zip(ra[1:], rb[1:], strict=True):
        if len(la) != len(lb):
            return math.inf
        for k in keep:
            if la[k] == lb[k]:
                continue
            try:
                worst = max(worst, abs(float(la[k]) - float(lb[k])))
            except ValueError:
                return math.inf
    return worst


def _commands(path: Path) -> list[dict]:
    """A run's commands.json with its own folder written as OUT, so that two runs compare."""
    return json.loads(path.read_text().replace(json.dumps(str(path.parent))[1:-1], "OUT"))


def _bytes(path: Path, root: Path) -> bytes:
    """A file's bytes with the run's own folder written as OUT (run.json names its model files)."""
    return path.read_bytes().replace(str(root.resolve()).encode(), b"OUT").replace(str(root).encode(), b"OUT")


def _commands_difference(a: Path, b: Path) -> list[str]:
    """Commands whose status, stdout or stderr differ."""
    ca, cb = _commands(a), _commands(b)
    if [c["argv"] for c in ca] != [c["argv"] for c in cb]:
        return ["the two runs ran different commands"]
    keys = ("status", "stdout", "stderr")
    return [" ".join(x["argv"]) for x, y in zip(ca, cb, strict=True) if any(x[k] != y[k] for k in keys)]


def compare(before: Path, after: Path) -> int:
    fa, fb = _files(before), _files(after)
    failures = 0
    for name in sorted(set(fa) | set(fb)):
        if name not in fa or name not in fb:
            print(f"only in {'after' if name in fb else 'before'}: {name}")
            failures += 1
            continue
        if name == "commands.json":
            bad = _commands_difference(fa[name], fb[name])
            for cmd in bad:
                print(f"differs: the output of `epsnode {cmd}`")
            failures += len(bad)
            continue
        if _bytes(fa[name], before) == _bytes(fb[name], after):
            continue
        if name.endswith(".csv") and (d := _csv_difference(fa[name], fb[name])) <= TOLERANCE:
            if name.endswith("results.csv") and d == 0:
                continue  # equal once runtime_s is left out
            print(f"equal to {d:.1e}: {name}")
            continue
        print(f"differs: {name}" + (f" (largest difference {d:.3g})" if name.endswith(".csv") else ""))
        failures += 1
    n = len(set(fa) | set(fb))
    print(f"{n} files compared, {failures} differ beyond {TOLERANCE:g}")
    return 1 if failures else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--no-demo", action="store_true")
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    args = p.parse_args()
    if args.cmd == "run":
        run(args.out, not args.no_demo)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
