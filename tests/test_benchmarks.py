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


def test_the_table_shows_each_figure_beside_its_target_with_commit_and_machine() -> None:
    from benchmarks.__main__ import table

    text = table({
        "machine": {"commit": "abc1234", "tree_changed": False, "cpu": "Some CPU", "python": "3.11.7", "cpus": 2},
        "targets": {"speedup": {"op": ">=", "target": 3.0}, "rss": {"op": "<=", "target": 1.0}},
        "long": {"speedup": 2.52, "rss": 0.98, "why": "skipped: no data here"},
    })  # fmt: skip
    assert "commit `abc1234`, on 2 cores of Some CPU" in text
    assert "| long | `speedup` | 2.52 | >= 3: **not met** |" in text
    assert "| long | `rss` | 0.98 | <= 1: met |" in text and "| long | `why` | skipped: no data here |  |" in text
