"""The reference computation: a plain loop over filterpy's ``ExtendedKalmanFilter``.

It replays a finished run - the same recording, the same events in the same order, the run's own
motion model in numpy (``MotionModel.predict``) and ``models.range_model``, and the decisions the
policy took (R, used, bias from the diagnostics) and what each range did with the model's range
offset (closed, opened, moved or held: ``kernel.OFFSET_*``) - starting from the run's first state. The
compiled filter must agree with it to 1e-9 (``tests/test_ekf.py``), and ``benchmarks`` times the two
against each other.
"""

from __future__ import annotations

import numpy as np

from data.recording import Recording
from localization import kernel
from localization.ekf import Result
from localization.models import RANGE_OFFSET, range_model
from localization.smoother import held_inputs


class FilterpyEKF:
    """filterpy's ``ExtendedKalmanFilter`` behind a predict/update interface. The transition is
    nonlinear, so ``predict_x`` is replaced by the motion model's prediction; ``update`` is
    filterpy's own (Joseph form), with z as a column vector."""

    def __init__(self, x: np.ndarray, P: np.ndarray):
        from filterpy.kalman import ExtendedKalmanFilter

        n = len(x)
        self.kf = ExtendedKalmanFilter(dim_x=n, dim_z=1)
        self.kf.x = np.array(x, float).reshape(n, 1)
        self.kf.P = np.array(P, float)
        self._x_pred = None
        self.kf.predict_x = lambda u=0: setattr(self.kf, "x", self._x_pred.reshape(n, 1))

    @property
    def x(self) -> np.ndarray:
        return self.kf.x[:, 0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def predict(self, x_pred: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
        self._x_pred = np.asarray(x_pred, float)
        self.kf.F = F
        self.kf.Q = Q
        self.kf.predict()

    def update_holding(self, y: float, H: np.ndarray, R: float, held: int) -> None:
        """The update with state ``held`` given no gain (a consider update). filterpy has none: the
        Joseph form with that gain's entry zeroed, in numpy."""
        P = self.kf.P
        K = P @ H.T / (H @ P @ H.T + R).item()
        K[held] = 0.0
        A = np.eye(len(K)) - K @ H
        self.kf.x = self.kf.x + K * y
        self.kf.P = A @ P @ A.T + K @ K.T * R

    def update(self, y: float, H: np.ndarray, R: float) -> tuple[float, np.ndarray]:
        # filterpy forms y = z - Hx(x): hand it z = y + h with Hx returning h, i.e. z = y and Hx = 0.
        self.kf.update(np.array([[y]]), HJacobian=lambda x: H, Hx=lambda x: np.zeros((1, 1)), R=np.array([[R]]))
        return float(self.kf.S[0, 0]), self.kf.K


def filterpy_replay(rec: Recording, run: Result) -> tuple[np.ndarray, np.ndarray]:
    """States x (n, dim) and covariances P (n, dim, dim) of ``run`` recomputed with filterpy.

    For recordings whose time never goes backwards. Where the run re-initialised, the replay
    starts again from the run's first state after it (a re-initialisation is a reset, not filter
    arithmetic).
    """
    motion = run.motion
    inputs = held_inputs(rec, run)
    anchors = dict(zip(rec.anchor_ids.tolist(), rec.anchor_positions, strict=True))
    tags = rec.tag_arms()
    d = run.diagnostics
    restarts = np.sort(run.events.get("reinitialisations", []))
    kf = FilterpyEKF(run.x[0], run.P[0])
    xs, Ps = [run.x[0].copy()], [run.P[0].copy()]
    n_range = int(run.kind[0] == 1)
    for k in range(1, len(run.t)):
        dt = run.t[k] - run.t[k - 1]
        if np.any((restarts > run.t[k - 1]) & (restarts <= run.t[k])):
            # The filter was lost and started again in between: this state begins anew, as the first.
            kf = FilterpyEKF(run.x[k], run.P[k])
            n_range += int(run.kind[k] == 1)
            xs.append(run.x[k].copy())
            Ps.append(run.P[k].copy())
            continue
        if run.kind[k] == 0 or dt > 0:
            kf.predict(*motion.predict(kf.x, inputs[k], dt))
        if run.kind[k] == 1:
            i = n_range
            n_range += 1
            o, offset = motion.index.offset, d["offset"][i]
            if offset in (kernel.OFFSET_CLOSED, kernel.OFFSET_OPENED):  # held out: no (co)variance
                kf.P[o, :] = kf.P[:, o] = 0.0
            tag = tags[int(d["tag"][i])]
            h, H = range_model(kf.x, anchors[int(d["anchor_id"][i])], motion, tag[2], tag[:2])
            y = d["range"][i] - h - d["bias_correction"][i]
            if d["used"][i] and offset == kernel.OFFSET_HELD:
                kf.update_holding(y, H, d["R"][i], o)
            elif d["used"][i]:  # closed, its gain is 0 as it is
                kf.update(y, H, d["R"][i])
            if offset == kernel.OFFSET_OPENED:  # after the update, at the mean the run found
                kf.x[o], kf.P[o, o] = run.x[k, o], RANGE_OFFSET.prior_sd**2
        xs.append(kf.x.copy())
        Ps.append(np.array(kf.P))
    return np.array(xs), np.array(Ps)
