"""The reference computation: a plain loop over filterpy's ``ExtendedKalmanFilter``.

It replays a finished run - the same recording, the same events in the same order, the motion and
range models of ``localization.models`` in numpy, and the decisions the policy took (R, used, bias
from the diagnostics) - starting from the run's first state. The compiled filter must agree with it
to 1e-9 (``tests/test_ekf.py``), and ``benchmarks`` times the two against each other.
"""

from __future__ import annotations

import numpy as np

from data.recording import Recording
from localization.ekf import FilterpyEKF, Result, odometry_buffer
from localization.kernel import O_COV, O_OK, O_V, O_VAR_V, O_VAR_W, O_W
from localization.models import ConstantVelocity, DiffDrive, OdometryInput, range_model


def filterpy_replay(rec: Recording, run: Result) -> tuple[np.ndarray, np.ndarray]:
    """States x (n, dim) and covariances P (n, dim, dim) of ``run`` recomputed with filterpy.

    For recordings whose time never goes backwards. Where the run re-initialised, the replay
    restarts from the run's state too (a re-initialisation is a reset, not filter arithmetic).
    """
    dim = run.x.shape[1]
    if run.motion == "odometry":
        motion = DiffDrive()
        odo = odometry_buffer(rec.odometry)
        valid = np.flatnonzero(odo[:, O_OK] > 0)
    else:
        motion = ConstantVelocity(2 if dim == 4 else 3)
    anchors = dict(zip(rec.anchor_ids.tolist(), rec.anchor_positions, strict=True))
    d = run.diagnostics
    restarts = set(run.events.get("reinitialisations", []))
    kf = FilterpyEKF(run.x[0], run.P[0])
    xs, Ps = [run.x[0].copy()], [run.P[0].copy()]
    n_range = int(run.kind[0] == 1)
    for k in range(1, len(run.t)):
        dt = run.t[k] - run.t[k - 1]
        u = None
        if run.motion == "odometry":
            # The speeds held at t: the last valid odometry row at or before it (ties: odometry first).
            row = odo[valid[np.searchsorted(odo[valid, 0], run.t[k], side="right") - 1]]
            u = OdometryInput(row[O_V], row[O_W], row[O_VAR_V], row[O_VAR_W], row[O_COV])
        if run.kind[k] == 0 or dt > 0:
            kf.predict(*motion.predict(kf.x, u, dt))
        if run.kind[k] == 1:
            i = n_range
            n_range += 1
            h, H = range_model(kf.x, anchors[int(d["anchor_id"][i])], motion, rec.tag_height)
            if d["used"][i]:
                kf.update(d["range"][i] - h - d["bias_correction"][i], H, d["R"][i])
            if run.t[k] in restarts:
                kf = FilterpyEKF(run.x[k], run.P[k])
        xs.append(kf.x.copy())
        Ps.append(np.array(kf.P))
    return np.array(xs), np.array(Ps)
