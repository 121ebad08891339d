"""Baselines without a filter: odometry-only dead reckoning and multilateration-only fixes."""

from __future__ import annotations

import numpy as np

from data.recording import Recording
from localization.kernel import O_OK, O_T, O_V, O_W
from localization.policies import make_policy
from localization.ranges import RangeContext, odometry_buffer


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
    ctx = RangeContext(rec.anchor_positions, rec.anchor_ids, rec.tag_height, window, make_policy("fixed"))
    rows = ctx.rows(rec.ranges)
    return rows.table.t[rows.enough], rows.fixes[rows.enough]
