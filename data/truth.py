"""Truth derived from a recording: the geometric distance behind every range."""

from __future__ import annotations

import numpy as np

from data.recording import Recording, tag_slots


def has_truth(rec: Recording) -> bool:
    """Whether the recording says how far each range truly was (:func:`true_ranges` is not None)."""
    gt = rec.ground_truth
    return "true_range" in rec.ranges or (gt is not None and len(gt) >= 2)


def tag_positions_at(rec: Recording, t: np.ndarray) -> np.ndarray | None:
    """Ground-truth tag position (n, 3) at times ``t``, linearly interpolated; NaN outside its span."""
    gt = rec.ground_truth
    if gt is None or len(gt) < 2:
        return None
    inside = (t >= gt.t[0]) & (t <= gt.t[-1])
    z = gt.z if "z" in gt else np.full(len(gt), rec.tag_height)
    pos = np.column_stack([np.interp(t, gt.t, c) for c in (gt.x, gt.y, z)])
    pos[~inside] = np.nan
    return pos


def ranging_tag_positions(rec: Recording) -> np.ndarray | None:
    """The true position (n, 3) of the tag behind each range row: the ground truth at the range's
    time, plus the tag's lever arm (tags.csv) turned by the true yaw where the truth has one (without
    yaw, the tag at the body's point); its height the truth's z where it has one, else the tag's. NaN
    outside the truth's span and for a tag tags.csv does not list; None without ground truth."""
    gt = rec.ground_truth
    if gt is None or len(gt) < 2:
        return None
    r = rec.ranges
    slot = tag_slots(rec.tags, r)
    arms = rec.tag_arms()[np.maximum(slot, 0)]
    pos = tag_positions_at(rec, r.t)
    if "z" not in gt:
        pos[:, 2] = np.where(np.isnan(pos[:, 2]), np.nan, arms[:, 2])
    if "yaw" in gt:
        yaw = np.interp(r.t, gt.t, np.unwrap(gt.yaw))
        c, s = np.cos(yaw), np.sin(yaw)
        pos[:, 0] += c * arms[:, 0] - s * arms[:, 1]
        pos[:, 1] += s * arms[:, 0] + c * arms[:, 1]
    pos[slot < 0] = np.nan
    return pos


def true_ranges(rec: Recording) -> np.ndarray | None:
    """Geometric anchor-tag distance per range row: the ``true_range`` column, else from ground truth
    (:func:`ranging_tag_positions`, lever arms included).

    Returns ``None`` when the recording holds neither (NaN for rows outside the ground truth's span).
    """
    r = rec.ranges
    if "true_range" in r:
        return r.true_range
    pos = ranging_tag_positions(rec)
    if pos is None:
        return None
    anchors = rec.anchor_positions[rec.anchor_index(r.anchor_id)]
    return np.linalg.norm(pos - anchors, axis=1)


def range_errors(rec: Recording) -> np.ndarray | None:
    """range - true distance per row (NaN where unknown), or None without any truth."""
    d = true_ranges(rec)
    return None if d is None else rec.ranges.range - d


def grid_means(rec: Recording, values: np.ndarray) -> np.ndarray:
    """Mean of per-range ``values`` for each (grid point, anchor) of a campaign: (n_points, n_anchors).

    Points follow ``rec.grid`` order, anchors ``rec.anchor_ids`` order; NaN where a pair has no range.
    """
    r = rec.ranges
    if rec.grid is None or "point_id" not in r:
        raise ValueError("grid_means needs a fingerprint campaign (grid.csv and a point_id column)")
    order = np.argsort(rec.grid.point_id)
    p = order[np.searchsorted(rec.grid.point_id[order], r.point_id)]
    a = rec.anchor_index(r.anchor_id)
    shape = (len(rec.grid), len(rec.anchor_ids))
    flat = np.ravel_multi_index((p, a), shape)
    sums = np.bincount(flat, weights=values, minlength=shape[0] * shape[1])
    counts = np.bincount(flat, minlength=shape[0] * shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        return (sums / counts).reshape(shape)
