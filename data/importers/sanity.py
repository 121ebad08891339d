"""Checks of an imported recording as a whole, which catch a wrong unit or clock in the map: each
failure is one line naming the map's key to fix.

A file in the wrong unit still parses; what gives it away is the recording around it - streams that
never meet in time, a rate or duration no logger has, ranges a thousand times the room, a ground
truth kilometres from the anchors.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from data.errors import RecordingError
from data.recording import Recording, Table
from data.truth import true_ranges

MAX_DURATION_S = 30 * 86_400.0
MIN_RATE_HZ, MAX_RATE_HZ = 0.1, 100_000.0
MAX_SPAN_RATIO = 100.0  # two streams of one session: their durations this far apart means a wrong unit
# Ranges over the anchors' spread (without ground truth), and over the true distances (with it):
# outside these, "orders of magnitude" off - a length unit, not NLoS.
SPREAD_RATIO = (0.01, 100.0)
TRUTH_RATIO = (0.1, 10.0)
# Ground truth this many times the anchors' span outside them is a length unit: a robot may drive
# far from a small cluster (Hanyang's runs reach 14-18 times their 2.6-3.4 m span), not 1000 times.
PLACE_RATIO = 100.0

Key = Callable[[str, str], str]  # (stream, key) -> how the map names it: "[ranges] time_unit"


def check_imported(rec: Recording, key: Key) -> None:
    """Raise :class:`RecordingError` at the first sign of a wrong unit, clock or epoch in the map."""
    streams = {"ranges": rec.ranges, "odometry": rec.odometry, "ground_truth": rec.ground_truth}
    streams = {k: v for k, v in streams.items() if v is not None and len(v)}
    for name, table in streams.items():
        _check_clock(name, table, key)
    for name, table in streams.items():
        if name != "ranges":
            _check_overlap(name, table, rec.ranges, key)
    anchors = rec.anchor_positions
    if rec.ground_truth is not None and len(rec.ground_truth):
        _check_truth_place(rec.ground_truth, anchors, key)
    _check_range_scale(rec, anchors, key)


def _check_clock(name: str, table: Table, key: Key) -> None:
    t = table.t
    span = float(t[-1] - t[0])
    fix = f"check {key(name, 'time_unit')}"
    if span > MAX_DURATION_S:
        raise RecordingError(f"{name}: the stamps span {span:.3g} s, over 30 days: {fix}")
    if len(t) < 2:
        return
    if span <= 0:
        raise RecordingError(f"{name}: all {len(t)} rows have one stamp: {fix}")
    rate = (len(t) - 1) / span
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise RecordingError(f"{name}: {rate:.3g} rows a second (0.1 Hz to 100 kHz expected): {fix}")


def _check_overlap(name: str, table: Table, ranges: Table, key: Key) -> None:
    a0, a1, b0, b1 = float(table.t[0]), float(table.t[-1]), float(ranges.t[0]), float(ranges.t[-1])
    fix = f"check {key(name, 'time_unit')} and {key(name, 'epoch')} (and the ranges')"
    if a1 < b0 or b1 < a0:
        meet = f"its stamps {a0:.6g}..{a1:.6g} s never meet the ranges' {b0:.6g}..{b1:.6g}"
        raise RecordingError(f"{name}: {meet}: {fix}")
    spans = sorted((a1 - a0, b1 - b0))
    if spans[0] > 0 and spans[1] / spans[0] > MAX_SPAN_RATIO:
        raise RecordingError(
            f"{name}: its stamps span {a1 - a0:.4g} s, the ranges' {b1 - b0:.4g} s, over 100 times apart: {fix}"
        )


def _check_truth_place(gt: Table, anchors: np.ndarray, key: Key) -> None:
    lo, hi = anchors[:, :2].min(axis=0), anchors[:, :2].max(axis=0)
    size = max(float(np.linalg.norm(hi - lo)), 1.0)
    p = np.column_stack([gt.x, gt.y])
    outside = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)
    far = float(outside.max())
    if far > PLACE_RATIO * size:
        raise RecordingError(
            f"ground_truth: positions reach {far:.4g} m outside the anchors, which span {size:.3g} m: "
            f"check {key('ground_truth', 'length_unit')} (or {key('anchors', 'length_unit')})"
        )


def _check_range_scale(rec: Recording, anchors: np.ndarray, key: Key) -> None:
    r = rec.ranges
    fix = f"check {key('ranges', 'length_unit')} (or {key('anchors', 'length_unit')})"
    positive = r.range > 0
    if not positive.any():
        return
    d = true_ranges(rec)
    ok = positive & np.isfinite(d) & (d > 0.1) if d is not None else np.zeros(len(r), bool)
    if ok.sum() >= 10:
        ratio = float(np.median(r.range[ok] / d[ok]))
        if not TRUTH_RATIO[0] <= ratio <= TRUTH_RATIO[1]:
            raise RecordingError(f"ranges: {ratio:.3g} times the distances the ground truth gives: {fix}")
        return
    spread = float(np.max(np.linalg.norm(anchors[:, None] - anchors[None], axis=2)))
    if spread < 1e-3:
        return
    ratio = float(np.median(r.range[positive])) / spread
    if not SPREAD_RATIO[0] <= ratio <= SPREAD_RATIO[1]:
        raise RecordingError(
            f"ranges: their median {np.median(r.range[positive]):.4g} m is {ratio:.3g} times the anchors' "
            f"spread {spread:.3g} m: {fix}"
        )
