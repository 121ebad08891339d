"""The benchmarks run (their figures are measured by ``python -m benchmarks``, never asserted here)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_filter_benchmarks_run_and_write_their_figures(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    cmd = [sys.executable, "-m", "benchmarks", "--quick", "--only", "ekf", "kernel", "--out", str(out)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(out.read_text())
    assert figures["kernel"]["kernel_range_updates_per_s"] > 0 and figures["ekf"]["ekf_max_abs_difference"] < 1e-9


def test_two_tags_take_most_of_the_heading_error_out_where_their_ranges_are_precise() -> None:
    """With true ranges and 3 mm of white noise two tags 0.3 m apart observe the heading the one-tag
    run only infers from its motion (seed 2000: 2.3 -> 0.65 deg)."""
    from benchmarks.two_tags import two_over_one

    one, two = two_over_one(2000, 0.003, 0.003)
    assert two < 0.5 * one
