"""Small builders shared by tests."""

from __future__ import annotations

import numpy as np

from data import ANCHORS, GROUND_TRUTH, ODOMETRY, RANGES, Recording, make_table
from eval.cli import main
from eval.platform_study import heading_errors as heading_errors  # the tests' heading errors are the study's


def position_errors(rec: Recording, res) -> np.ndarray:
    """(n, 2) errors of a run's positions against the recording's ground truth interpolated to its states."""
    gt = rec.ground_truth
    return np.column_stack(
        [res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y)]
    )


def tiny_recording(n: int = 12) -> Recording:
    """A valid recording with every stream: 3 anchors, n ranges, odometry and ground truth."""
    t = np.arange(n) * 0.1
    return Recording(
        anchors=make_table(
            ANCHORS,
            anchor_id=np.array([1, 2, 3]),
            x=np.array([0.0, 4.0, 0.0]),
            y=np.array([0.0, 0.0, 3.0]),
            z=np.array([2.0, 2.0, 2.0]),
        ),
        ranges=make_table(
            RANGES,
            t=t,
            anchor_id=np.array([1, 2, 3] * (n // 3)),
            range=np.full(n, 2.5),
            true_range=np.full(n, 2.4),
            bias=np.full(n, 0.1),
            los=np.ones(n, dtype=int),
        ),
        odometry=make_table(ODOMETRY, t=t, v=np.full(n, 0.2), omega=np.zeros(n)),
        ground_truth=make_table(GROUND_TRUTH, t=t, x=1 + 0.02 * np.arange(n), y=np.ones(n)),
        meta={"source": "test"},
    )


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``epsnode ARGV`` in-process; return (status, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err
