"""Baselines without a filter: odometry-only dead reckoning and multilateration-only fixes."""

from __future__ import annotations

import numpy as np

from data.recording import Recording
from localization.ekf import _odometry_inputs
from localization.multilateration import epoch_matrix, gauss_newton


def dead_reckoning(rec: Recording, x0: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the odometry from pose ``x0`` = (x, y, theta) at ``t0``: times and (n, 3) positions.

    Non-finite rows hold the last valid speeds, as the filter does.
    """
    t, inputs = _odometry_inputs(rec)
    sel = np.flatnonzero(t >= t0)
    x, y, th = (float(v) for v in x0)
    out = np.empty((len(sel), 3))
    prev, last = t0, None
    for k, i in enumerate(sel):
        u = inputs[i] or last
        dt = t[i] - prev
        if u is not None:
            mid = th + 0.5 * u.omega * dt
            x += u.v * dt * np.cos(mid)
            y += u.v * dt * np.sin(mid)
            th += u.omega * dt
            last = u
        prev = t[i]
        out[k] = (x, y, rec.tag_height)
    return t[sel], out


def multilateration_track(rec: Recording, window: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A Gauss-Newton fix at every range row with three or more fresh anchors: times and (n, 2)."""
    r = rec.ranges
    known = np.isin(r.anchor_id, rec.anchor_ids) & np.isfinite(r.range)
    idx = np.flatnonzero(known)
    m = epoch_matrix(r.t[idx], rec.anchor_index(r.anchor_id[idx]), r.range[idx], len(rec.anchor_ids), window)
    ok = np.sum(np.isfinite(m), axis=1) >= 3
    x0 = np.tile(rec.anchor_positions[:, :2].mean(axis=0), (int(ok.sum()), 1))
    p, _ = gauss_newton(rec.anchor_positions, m[ok], rec.tag_height, x0)
    return r.t[idx][ok], p
