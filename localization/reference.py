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

    For recordings whose time never goes backwards. The replay begins from each of the run's starts
    (``Result.starts``: a re-initialisation is a reset, not filter arithmetic). Where the process
    noise has two modes (``Result.modes``), it runs one filterpy filter per mode and the interacting
    multiple model's mixing, mode probabilities and mixture in numpy (``kernel.mix_modes``,
    ``kernel.mode_update``). Where the verdict on the told sigma scaled the covariance
    (``Result.p_scaled``), so does the replay, after that range.
    """
    motion = run.motion
    models = [motion] if run.modes is None else [motion, run.modes.steady]
    inputs = held_inputs(rec, run)
    anchors = dict(zip(rec.anchor_ids.tolist(), rec.anchor_positions, strict=True))
    tags = rec.tag_arms()
    d = run.diagnostics
    starts = sorted(run.starts, key=lambda s: s[0])
    start_times = np.array([s[0] for s in starts])
    xs, Ps = [], []
    n_range = 0
    for k in range(len(run.t)):
        begun = start_times <= run.t[k]
        if k > 0:
            begun &= start_times > run.t[k - 1]
        if k == 0 or np.any(begun):
            t_start, x0, P0 = starts[int(np.flatnonzero(begun)[-1])]
            kfs = [FilterpyEKF(x0, P0) for _ in models]
            steady, t_prev, t_mode = 0.5, t_start, t_start
        dt = run.t[k] - t_prev
        t_prev = run.t[k]
        if run.kind[k] == 0 or dt > 0:
            for kf, model in zip(kfs, models, strict=True):
                kf.predict(*model.predict(kf.x, inputs[k], dt))
        if run.kind[k] == 1:
            i = n_range
            n_range += 1
            if len(kfs) == 2:
                steady = _mix(kfs, steady, run.modes.rate * (run.t[k] - t_mode))
                t_mode = run.t[k]
            o, offset = motion.index.offset, d["offset"][i]
            tag = tags[int(d["tag"][i])]
            loglik = []
            for kf in kfs:
                if offset in (kernel.OFFSET_CLOSED, kernel.OFFSET_OPENED):  # held out: no (co)variance
                    kf.P[o, :] = kf.P[:, o] = 0.0
                h, H = range_model(kf.x, anchors[int(d["anchor_id"][i])], motion, tag[2], tag[:2])
                y = d["range"][i] - h - d["bias_correction"][i]
                S = (H @ kf.P @ H.T).item() + d["R"][i]
                if d["plausible"][i]:
                    loglik.append(-0.5 * (np.log(S) + min(y * y / S, kernel.MODE_CLIP)))
                else:  # at least the outliers' density
                    loglik.append(max(-0.5 * (np.log(2 * np.pi * S) + y * y / S), np.log(kernel.MODE_OUTLIER)))
                if d["used"][i] and offset == kernel.OFFSET_HELD:
                    kf.update_holding(y, H, d["R"][i], o)
                elif d["used"][i]:  # closed, its gain is 0 as it is
                    kf.update(y, H, d["R"][i])
                if offset == kernel.OFFSET_OPENED:  # after the update, at the mean the run found
                    kf.x[o], kf.P[o, o] = run.x[k, o], RANGE_OFFSET.prior_sd**2
            if len(kfs) == 2:  # the mode probabilities weigh every range, used or not
                logit = np.log(steady / (1 - steady)) + loglik[1] - loglik[0]
                steady = 1 / (1 + np.exp(-np.clip(logit, -kernel.MODE_LOGIT, kernel.MODE_LOGIT)))
        x, P = _mixture(kfs, steady)
        if run.kind[k] == 1 and run.p_scaled is not None and i == run.p_scaled[0]:
            # The told sigma found too small: the covariance built on it scaled (kernel.sigma_verdict).
            P = P * run.p_scaled[1]
            for kf in kfs:
                kf.P[...] *= run.p_scaled[1]
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps)


def _mixture(kfs: list[FilterpyEKF], steady: float) -> tuple[np.ndarray, np.ndarray]:
    """The modes' mixture: mean, and covariance with the spread of the means (one mode: itself)."""
    if len(kfs) == 1:
        return kfs[0].x.copy(), np.array(kfs[0].P)
    moving, kf_steady = kfs
    d = kf_steady.x - moving.x
    return moving.x + steady * d, (1 - steady) * moving.P + steady * kf_steady.P + steady * (1 - steady) * np.outer(
        d, d
    )


def _mix(kfs: list[FilterpyEKF], steady: float, rate_dt: float) -> float:
    """The IMM's mixing step for two modes that switch to each other at ``rate_dt`` (rate times the
    time since the last range): each mode's state from both; returns the steady mode's prior probability."""
    p = 0.5 * (1 - np.exp(-2 * rate_dt))
    prior = steady * (1 - p) + (1 - steady) * p
    a, b = steady * (1 - p) / prior, (1 - steady) * (1 - p) / (1 - prior)  # each mode's share of its own
    moving, kf_steady = kfs
    d = kf_steady.x - moving.x
    xm, xs, Pm, Ps = moving.x.copy(), kf_steady.x.copy(), np.array(moving.P), np.array(kf_steady.P)
    kf_steady.kf.x = (a * xs + (1 - a) * xm).reshape(-1, 1)
    moving.kf.x = (b * xm + (1 - b) * xs).reshape(-1, 1)
    kf_steady.kf.P = a * Ps + (1 - a) * Pm + a * (1 - a) * np.outer(d, d)
    moving.kf.P = b * Pm + (1 - b) * Ps + b * (1 - b) * np.outer(d, d)
    return prior
