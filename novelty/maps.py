"""Per-grid-point maps of a campaign: predicted novelty (e_total, e_i) and the truth (|range error|)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data.recording import Recording
from data.truth import grid_means, range_errors
from novelty.detector import Scores


@dataclass
class GridMaps:
    points: np.ndarray  # (P, 2) grid point positions, grid.csv order
    e_total: np.ndarray  # (P,) mean e_total of the point's vectors
    anchors: np.ndarray  # (P, n_anchors) mean e_i
    truth: np.ndarray  # (P,) true mean |range error| over the point's ranges (all anchors)
    truth_anchors: np.ndarray  # (P, n_anchors) true mean |range error| per anchor
    anchor_ids: np.ndarray


def grid_maps(rec: Recording, scores: Scores) -> GridMaps:
    """Average a campaign's scores and its truth per grid point."""
    if rec.grid is None or "point_id" not in rec.ranges:
        raise ValueError("grid maps need a fingerprint campaign (grid.csv and point_id)")
    err = range_errors(rec)
    if err is None:
        raise ValueError("grid maps need truth: a true_range column or ground truth")
    r = rec.ranges
    e_anchor = grid_means(rec, scores.score)
    e_total = grid_means(rec, scores.e_total)[:, 0]
    truth_anchor = grid_means(rec, np.abs(err))
    counts = grid_means(rec, np.ones(len(r)))  # 1 where the pair has ranges, NaN where not
    truth = np.nansum(truth_anchor * counts, axis=1) / np.sum(np.isfinite(counts), axis=1)
    return GridMaps(
        np.column_stack([rec.grid.x, rec.grid.y]), e_total, e_anchor, truth, truth_anchor, rec.anchor_ids.copy()
    )
