"""Rauch-Tung-Striebel smoothing of a finished EKF run: the best trajectory an offline user's log holds.

The forward pass is the filter as it ran (its policy decided every range); the backward pass
needs, for each state k, the transition that led to it - the motion model's prediction from state
k - 1 with the odometry held then (``F_k``, ``Q_k``, the predicted ``x_k|k-1``), recomputed in numpy
from the run (the compiled prediction equals it to 1e-9). Then, from the last state back,

    C_k = P_k F_k+1^T P_k+1|k^-1,   xs_k = x_k + C_k (xs_k+1 - x_k+1|k),
    Ps_k = P_k + C_k (Ps_k+1 - P_k+1|k) C_k^T,

each segment between re-initialisations on its own. For a linear model this is filterpy's
``KalmanFilter.rts_smoother`` (tested to 1e-9); ``Ps`` is reported, so NEES still means something.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from data.recording import Recording
from localization.ekf import Result
from localization.kernel import O_COV, O_OK, O_V, O_VAR_V, O_VAR_W, O_W
from localization.models import OdometryInput
from localization.ranges import odometry_buffer


def held_inputs(rec: Recording, run: Result) -> list[OdometryInput | None]:
    """The odometry input the filter held at each state's time (the last valid row at or before
    it; ties go to odometry, as in the loop); None for a model without odometry."""
    if not run.motion.uses_odometry:
        return [None] * len(run.t)
    odo = odometry_buffer(rec.odometry)
    valid = np.flatnonzero(odo[:, O_OK] > 0)
    at = np.searchsorted(odo[valid, 0], run.t, side="right") - 1
    rows = odo[valid[np.maximum(at, 0)]]
    return [OdometryInput(r[O_V], r[O_W], r[O_VAR_V], r[O_VAR_W], r[O_COV]) for r in rows]


def segment_starts(run: Result) -> np.ndarray:
    """Indices of the states that begin anew: the first, and the first after each re-initialisation."""
    restarts = np.sort(np.asarray(run.events.get("reinitialisations", []), float))
    firsts = np.searchsorted(run.t, restarts, side="left")
    return np.unique(np.r_[0, firsts[firsts < len(run.t)]]).astype(np.int64)


def transitions(rec: Recording, run: Result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each state k: the Jacobian ``F_k`` and noise ``Q_k`` of the step from state k - 1, and the
    predicted state ``x_k|k-1`` (identity, zero and x_k-1 where no time passed; F_0 = I)."""
    n, dim = run.x.shape
    F = np.tile(np.eye(dim), (n, 1, 1))
    Q = np.zeros((n, dim, dim))
    x_pred = run.x.copy()
    u = held_inputs(rec, run)
    for k in range(1, n):
        dt = run.t[k] - run.t[k - 1]
        if run.kind[k] == 0 or dt > 0:
            x_pred[k], F[k], Q[k] = run.motion.predict(run.x[k - 1], u[k], dt)
        else:
            x_pred[k] = run.x[k - 1]
    return F, Q, x_pred


def rts_pass(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, x_pred: np.ndarray) -> tuple:
    """One segment's backward pass (arrays of the segment's states); returns smoothed (x, P)."""
    xs, Ps = x.copy(), P.copy()
    for k in range(len(x) - 2, -1, -1):
        P_pred = F[k + 1] @ P[k] @ F[k + 1].T + Q[k + 1]
        C = np.linalg.solve(P_pred.T, (P[k] @ F[k + 1].T).T).T  # P_k F^T P_pred^-1 (P_pred symmetric)
        xs[k] = x[k] + C @ (xs[k + 1] - x_pred[k + 1])
        Ps[k] = P[k] + C @ (Ps[k + 1] - P_pred) @ C.T
        Ps[k] = 0.5 * (Ps[k] + Ps[k].T)
    return xs, Ps


def smooth(rec: Recording, run: Result) -> Result:
    """The run smoothed (see the module docstring): states, covariances, position and heading."""
    F, Q, x_pred = transitions(rec, run)
    xs, Ps = run.x.copy(), run.P.copy()
    bounds = np.r_[segment_starts(run), len(run.t)]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        xs[a:b], Ps[a:b] = rts_pass(run.x[a:b], run.P[a:b], F[a:b], Q[a:b], x_pred[a:b])
    position, heading = run.motion.position(xs, rec.tag_height), run.motion.heading(xs)
    return replace(run, x=xs, P=Ps, position=position, heading=heading)
