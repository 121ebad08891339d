"""Baselines without a filter: odometry-only dead reckoning and multilateration-only fixes."""

from __future__ import annotations

import numpy as np

from data.recording import Recording
from localization.ekf import RangeContext, odometry_buffer
from localization.kernel import O_OK, O_T, O_V, O_W, R_ENOUGH, R_FIX_X, R_FIX_Y, R_T
from localization.policies import make_policy


def dead_reckoning(rec: Recording, x0: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the odometry from pose ``x0`` = (x, y, theta) at ``t0``: times and (n, 3) positions.

    Non-finite rows hold the last valid speeds, as the filter does.
    """
    buf = odometry_buffer(rec.odometry)
    t = buf[:, O_T]
    sel = np.flatnonzero(t >= t0)
    x, y, th = (float(v) for v in x0)
    out = np.empty((len(sel), 3))
    prev, v, w = t0, None, None
    for k, i in enumerate(sel):
        if buf[i, O_OK] > 0:
            v, w = buf[i, O_V], buf[i, O_W]
        dt = t[i] - prev
        if v is not None:
            mid = th + 0.5 * w * dt
            x += v * dt * np.cos(mid)
            y += v * dt * np.sin(mid)
            th += w * dt
        prev = t[i]
        out[k] = (x, y, rec.tag_height)
    return t[sel], out


def multilateration_track(rec: Recording, window: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A Gauss-Newton fix at every range row with three or more fresh anchors: times and (n, 2).

    The fixes the filter initialises from (``RangeContext``), on their own.
    """
    buf = RangeContext(rec.anchor_positions, rec.anchor_ids, rec.tag_height, window, make_policy("fixed")).buffer(
        rec.ranges
    )
    ok = buf[:, R_ENOUGH] > 0
    return buf[ok, R_T], buf[ok][:, [R_FIX_X, R_FIX_Y]]
