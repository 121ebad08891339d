"""Gauss-Newton multilateration (2-D position, known tag height), vectorised over many epochs.

Used to initialise and re-initialise the filter, as the multilateration-only baseline, and for the
classical ``residual`` score: the leave-one-anchor-out residual of each range.
"""

from __future__ import annotations

import numpy as np

from data.epochs import latest_rows


def gauss_newton(
    anchors: np.ndarray,
    ranges: np.ndarray,
    tag_height: float,
    x0: np.ndarray,
    iterations: int = 10,
    mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares positions for E epochs.

    anchors (n, 3); ranges (E, n) with NaN for missing; x0 (E, 2) start points; ``mask`` (E, n)
    excludes anchors. Returns positions (E, 2) and the RMS residual per epoch.
    """
    use = np.isfinite(ranges) if mask is None else (mask & np.isfinite(ranges))
    r = np.where(use, ranges, 0.0)
    w = use.astype(float)
    x = np.array(x0, float, copy=True)
    ax, ay = anchors[:, 0], anchors[:, 1]
    dz2 = (tag_height - anchors[:, 2]) ** 2
    for _ in range(iterations):
        dx, dy = x[:, :1] - ax, x[:, 1:] - ay  # (E, n)
        pred = np.sqrt(dx * dx + dy * dy + dz2)
        inv = w / np.maximum(pred, 1e-6)
        jx, jy = dx * inv, dy * inv  # rows of the Jacobian, zero for unused anchors
        res = (r - pred) * w
        # The 2x2 normal equations, solved in closed form (a tiny ridge keeps them regular).
        a = np.sum(jx * jx, axis=1) + 1e-9
        b = np.sum(jx * jy, axis=1)
        c = np.sum(jy * jy, axis=1) + 1e-9
        gx, gy = np.sum(jx * res, axis=1), np.sum(jy * res, axis=1)
        det = a * c - b * b
        x[:, 0] += (c * gx - b * gy) / det
        x[:, 1] += (a * gy - b * gx) / det
    dx, dy = x[:, :1] - ax, x[:, 1:] - ay
    pred = np.sqrt(dx * dx + dy * dy + dz2)
    rms = np.sqrt(np.sum(np.where(use, (r - pred) ** 2, 0.0), axis=1) / np.maximum(use.sum(axis=1), 1))
    return x, rms


def epoch_matrix(t: np.ndarray, slot: np.ndarray, values: np.ndarray, n_slots: int, window: float) -> np.ndarray:
    """For each row: the latest value of every slot at most ``window`` s old (NaN otherwise), (n, n_slots)."""
    rows, _ = latest_rows(t, slot, n_slots, window)
    return np.where(rows >= 0, values[np.maximum(rows, 0)], np.nan)


def leave_one_out_residuals(anchors: np.ndarray, ranges: np.ndarray, tag_height: float, x0: np.ndarray) -> np.ndarray:
    """|r_i - ||p_(-i) - a_i||| for every epoch and anchor, p_(-i) fixed without anchor i (E, n).

    NaN where fewer than three other anchors are available (a 2-D fix needs three ranges).
    """
    e, n = ranges.shape
    out = np.full((e, n), np.nan)
    have = np.isfinite(ranges)
    dz = tag_height - anchors[:, 2]
    for i in range(n):
        mask = have.copy()
        mask[:, i] = False
        ok = have[:, i] & (mask.sum(axis=1) >= 3)
        if not ok.any():
            continue
        p, _ = gauss_newton(anchors, ranges[ok], tag_height, x0[ok], mask=mask[ok])
        pred = np.sqrt(np.sum((p - anchors[i, :2]) ** 2, axis=1) + dz[i] ** 2)
        out[ok, i] = np.abs(ranges[ok, i] - pred)
    return out
