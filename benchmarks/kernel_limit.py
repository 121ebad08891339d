"""The limits the filter core is measured against, on the same event buffers (``localization.kernel``
layouts); benchmark code, not a filter.

- :func:`minimal_loop`, the target's reference: a minimal compiled loop doing only an EKF's
  arithmetic - odometry predictions of a 3-state differential drive with Q = q dt I, scalar range
  updates with a fixed R (P -= P H^T H P / S) - and nothing else: no policy, no initialisation, no
  divergence check, no diagnostics.
- :func:`model_loop`, to tell the two costs apart: the filter's own arithmetic (its motion model's
  compiled prediction, its range model, its Joseph-form update, all of its states) and nothing else.
  The filter over it is the cost of what the filter does beyond an EKF; it over the minimal loop is
  the cost of the model (a Q from the wheel speeds' variances, the range offset's state, Joseph form).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from localization import kernel as K


@njit(cache=True)
def minimal_loop(odo, rng, anchors, tag_h, x, P, r_var, q, out):
    """Merge the two buffers in time order; predict on odometry, update on ranges; each event's
    state into a row of ``out`` (t, x, P), as a filter must. Returns the number of rows."""
    i = j = 0
    n_o, n_r = odo.shape[0], rng.shape[0]
    t_now = odo[0, K.O_T] if n_o else 0.0
    v = w = 0.0
    PH = np.zeros(3)
    n_out = 0
    while i < n_o or j < n_r:
        is_odo = j >= n_r or (i < n_o and odo[i, K.O_T] <= rng[j, K.R_T])
        t = odo[i, K.O_T] if is_odo else rng[j, K.R_T]
        dt = t - t_now
        t_now = t
        # predict: midpoint integration, F = I + a e0 e2^T + b e1 e2^T, Q diagonal
        th = x[2] + 0.5 * w * dt
        c, s = np.cos(th), np.sin(th)
        d = v * dt
        a, b = -d * s, d * c
        for k in range(3):
            P[0, k] += a * P[2, k]
            P[1, k] += b * P[2, k]
        for k in range(3):
            P[k, 0] += a * P[k, 2]
            P[k, 1] += b * P[k, 2]
        for k in range(3):
            P[k, k] += q * dt
        x[0] += d * c
        x[1] += d * s
        x[2] += w * dt
        out[n_out, 0] = t
        if is_odo:
            v, w = odo[i, K.O_V], odo[i, K.O_W]
            i += 1
            _row(out, n_out, x, P)
            n_out += 1
            continue
        slot = int(rng[j, K.R_SLOT])
        z = rng[j, K.R_RANGE]
        j += 1
        dx, dy, dz = x[0] - anchors[slot, 0], x[1] - anchors[slot, 1], tag_h - anchors[slot, 2]
        r = np.sqrt(dx * dx + dy * dy + dz * dz)
        h0, h1 = dx / r, dy / r
        for k in range(3):
            PH[k] = P[k, 0] * h0 + P[k, 1] * h1
        S = h0 * PH[0] + h1 * PH[1] + r_var
        y = z - r
        for k in range(3):
            x[k] += PH[k] / S * y
        for k in range(3):
            for m in range(3):
                P[k, m] -= PH[k] * PH[m] / S
        _row(out, n_out, x, P)
        n_out += 1
    return n_out


@njit(cache=True)
def _row(out, n, x, P):
    for k in range(3):
        out[n, 1 + k] = x[k]
        for m in range(3):
            out[n, 4 + 3 * k + m] = P[k, m]


_update = K.update.native
_innovation_variance = K.innovation_variance.native
_new_work = K.new_work.native
_range_model = K.range_model.native


@njit(cache=True)
def model_loop(odo, rng, anchors, tags, index, predict, mp, x, P, u, r_var, out):
    """The filter's own EKF arithmetic on the same events, and nothing else: its motion model's
    compiled prediction (the full Q, every state), its range model (lever arm, offset state) and its
    Joseph-form update with a fixed R, each event's state into a row of ``out`` - what any EKF with
    this model must compute, without the policies, starts, checks and diagnostics of the filter."""
    i = j = 0
    n_o, n_r = odo.shape[0], rng.shape[0]
    t_now = odo[0, K.O_T] if n_o else 0.0
    dim = x.shape[0]
    H, PHt = np.zeros(dim), np.zeros(dim)
    work = _new_work(dim)
    n_out = 0
    while i < n_o or j < n_r:
        is_odo = j >= n_r or (i < n_o and odo[i, K.O_T] <= rng[j, K.R_T])
        t = odo[i, K.O_T] if is_odo else rng[j, K.R_T]
        predict(x, P, u, t - t_now, mp)
        t_now = t
        if is_odo:
            for c in range(5):
                u[c] = odo[i, K.O_V + c]
            i += 1
        else:
            slot, tag = int(rng[j, K.R_SLOT]), int(rng[j, K.R_TAG])
            h = _range_model(x, anchors[slot], index, tags[tag], H)
            S = _innovation_variance(P, H, PHt) + r_var
            _update(x, P, rng[j, K.R_RANGE] - h, H, PHt, S, r_var, work, -1)
            j += 1
        out[n_out, 0] = t
        for k in range(dim):
            out[n_out, 1 + k] = x[k]
            for m in range(dim):
                out[n_out, 1 + dim + dim * k + m] = P[k, m]
        n_out += 1
    return n_out
