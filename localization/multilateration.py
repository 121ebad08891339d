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


# Two fixes more than MIRROR_DISTANCE apart are told apart by one epoch's ranges when their sums of
# squared residuals differ by more than MIRROR_EVIDENCE sigma^2. Chosen on the nominal maps of
# generated rooms 20-199 (gating, seed 0; neither tuning nor report rooms): filters lost for good
# (ATE > 0.5 m) 14 of 180 with Gauss-Newton from the centroid alone; with 9, 25 and 16 sigma^2:
# 3, 3 and 1 (room-052, lost before too), and with 16 no room worse than before.
MIRROR_DISTANCE = 1.0  # [m]
MIRROR_EVIDENCE = 16.0
# Only anchors near a line leave a fix a mirror image: their spread across the line below this share
# of their spread along it (those 14 rooms: 0.002-0.12; the built-in office: 0.83). Elsewhere one
# start from the centroid, as ever.
MIRROR_LINE = 0.25


def multistart_fix(
    anchors: np.ndarray,
    ranges: np.ndarray,
    tag_height: float,
    sigma: float,
    prior: np.ndarray | None = None,
    fresh: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`gauss_newton` fixes from the anchors' centroid and from either side of the line they
    spread along: per epoch the fix, its RMS residual, whether it is ambiguous (another fix, far
    from it, that the ranges cannot tell from it), and the last unambiguous fix of the ``fresh``
    epochs (else ``prior``).

    Anchors close to a line in (x, y) - all on one wall - leave every fix a mirror image across that
    line that fits the ranges almost as well, and Gauss-Newton from their centroid converges on
    either (room-008 of the report rooms: a third of its epochs, and the filter started and
    restarted 14 m outside the room). How well the two fit is the only evidence of the side: where
    their sums of squared residuals differ by more than ``MIRROR_EVIDENCE`` sigma^2 the better wins.
    Else the epoch is ambiguous (three anchors on a wall always are), and its fix is the one nearest
    the last unambiguous fix before it (``prior``: the one before these epochs), or without one the
    centroid start's. Where every start converges on one point the fix is the centroid start's, to
    the bit; anchors spread in both directions (``MIRROR_LINE``) get that one start only.
    """
    n = len(ranges)
    n_used = np.sum(np.isfinite(ranges), axis=1)
    c = anchors[:, :2].mean(axis=0)
    _, sv, vt = np.linalg.svd(anchors[:, :2] - c, full_matrices=False)
    if len(sv) < 2 or sv[1] >= MIRROR_LINE * sv[0]:
        fix, rms = gauss_newton(anchors, ranges, tag_height, np.tile(c, (n, 1)))
        return fix, rms, np.zeros(n, bool), prior
    reach = max(1.0, float(sv[0]) / np.sqrt(len(anchors)))  # the anchors' RMS extent along their line
    starts = (c, c + reach * vt[-1], c - reach * vt[-1])
    runs = [gauss_newton(anchors, ranges, tag_height, np.tile(x0, (n, 1))) for x0 in starts]
    fixes = np.stack([f for f, _ in runs])  # (3, E, 2)
    rmss = np.stack([r for _, r in runs])
    ssr = rmss * rmss * n_used / sigma**2  # in sigma^2
    e = np.arange(n)
    best = np.argmin(ssr, axis=0)
    far = np.linalg.norm(fixes - fixes[best, e][None], axis=2) > MIRROR_DISTANCE
    ambiguous = (far & (ssr - ssr[best, e][None] < MIRROR_EVIDENCE)).any(axis=0)
    best[~far[0]] = 0  # the centroid's own fix wherever it is in the best one's basin
    # Ambiguous epochs follow the side the last unambiguous one showed (fresh epochs only, in order).
    sure = ~ambiguous & (np.ones(n, bool) if fresh is None else fresh)
    last = np.maximum.accumulate(np.where(sure, e, -1))
    near = np.full((n, 2), np.nan)
    near[last >= 0] = fixes[best[last[last >= 0]], last[last >= 0]]
    if prior is not None:
        near[last < 0] = prior
    follow = ambiguous & np.isfinite(near[:, 0])
    side = np.argmin(np.linalg.norm(fixes - near[None], axis=2), axis=0)
    best[follow] = side[follow]
    best[ambiguous & ~follow] = 0
    k = np.flatnonzero(sure)
    last_sure = fixes[best[k[-1]], k[-1]] if len(k) else prior
    return fixes[best, e], rmss[best, e], ambiguous, last_sure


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
