"""The filter's inner loop, compiled with numba: events in, states and diagnostics out.

``localization.ekf`` prepares the inputs (multilateration fixes, scores) and reads the outputs; this
module only does arithmetic on arrays, one chunk of events at a time, so that a log of any length
streams through a constant amount of memory. Everything it computes is written down in numpy in
``localization.models`` (motion and range models) and ``localization.policies`` (what each policy
does); ``tests/test_ekf.py`` holds the two to 1e-12 and the whole run to filterpy's EKF to 1e-9.

Layouts (column indices are the constants below):

- odometry buffer ``odo`` (n, 7): t, v, omega, var_v, var_omega, cov_v_omega, ok (1 = finite row);
- range buffer ``rng`` (n, 9): t, slot (-1 = unknown anchor), range, score, true bias,
  fix x, fix y, fix RMS, enough (1 = a multilateration fix from three or more anchors);
- ``state`` (N_STATE,): the scalars that carry over from one chunk to the next;
- output rows ``out``: t, event kind (0 odometry, 1 range), x (dim), P (dim * dim, row-major).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# -- buffers -----------------------------------------------------------------------------------------
O_T, O_V, O_W, O_VAR_V, O_VAR_W, O_COV, O_OK = range(7)
N_ODO = 7
R_T, R_SLOT, R_RANGE, R_SCORE, R_TRUE_BIAS, R_FIX_X, R_FIX_Y, R_FIX_RMS, R_ENOUGH = range(9)
N_RNG = 9
# Diagnostics per range update.
D_T, D_SLOT, D_RANGE, D_PRED, D_INNOV, D_S, D_NIS, D_R, D_SCORE, D_USED, D_BIAS, D_GATE_NIS, D_GATE_THR = range(13)
N_DIAG = 13

# -- carried state -----------------------------------------------------------------------------------
(
    S_T_NOW,
    S_INITIALISED,
    S_HAVE_START,
    S_START_X,
    S_START_Y,
    S_TRAVELLED,
    S_TURNED,
    S_T_FIRST_FIX,
    S_U_V,
    S_U_W,
    S_U_VAR_V,
    S_U_VAR_W,
    S_U_COV,
    S_NIS_COUNT,
    S_NIS_HEAD,
    S_INITIALISED_AT,
) = range(16)
N_STATE = 16
# Event counters.
E_UNKNOWN, E_NONFINITE_RANGE, E_BACKWARDS, E_NONFINITE_ODO = range(4)
N_EVENTS = 4

# -- motion models -----------------------------------------------------------------------------------
MOTION_ODOMETRY, MOTION_CV2D, MOTION_CV3D = 0, 1, 2
# motion parameters: k_d, k_turn, k_drift, q_position, q_heading, q_cv
M_KD, M_KTURN, M_KDRIFT, M_QPOS, M_QHEAD, M_QCV = range(6)

# -- policy stages -----------------------------------------------------------------------------------
# Each stage is (code, p0, p1): gating (threshold), huber (k, iterations), geman-mcclure (c,
# iterations), inflate (alpha, offset), bias, oracle, oracle-r.
(
    STAGE_FIXED,
    STAGE_GATING,
    STAGE_HUBER,
    STAGE_GEMAN_MCCLURE,
    STAGE_INFLATE,
    STAGE_BIAS,
    STAGE_ORACLE,
    STAGE_ORACLE_R,
) = range(8)

# config: init_distance, init_timeout, divergence_window, divergence_fraction, nis_bound, sigma
C_INIT_DISTANCE, C_INIT_TIMEOUT, C_DIV_WINDOW, C_DIV_FRACTION, C_NIS_BOUND, C_SIGMA = range(6)


def new_state() -> np.ndarray:
    s = np.zeros(N_STATE)
    s[S_T_NOW] = -np.inf
    s[S_U_VAR_V], s[S_U_VAR_W] = 1e-4, 1e-3  # speeds held before the first odometry row
    s[S_INITIALISED_AT] = np.nan
    return s


@njit(cache=True)
def apply_policy(stages, y, S0, sigma2, score, true_bias):
    """Run the policy stages on one range; returns (R, use, bias, gate_nis, gate_threshold)."""
    R = sigma2
    use = True
    bias = 0.0
    gate_nis = np.nan
    gate_thr = np.nan
    for k in range(stages.shape[0]):
        code = int(stages[k, 0])
        if code == STAGE_GATING:
            yb = y - bias
            nis = yb * yb / (S0 + R)
            if nis > stages[k, 1]:
                use = False
                gate_nis = nis
                gate_thr = stages[k, 1]
        elif code == STAGE_HUBER or code == STAGE_GEMAN_MCCLURE:
            yb = y - bias
            R0 = R
            sigma = np.sqrt(R0)
            for _ in range(int(stages[k, 2])):
                u = abs(yb * R / (S0 + R)) / sigma  # normalised post-fit residual
                if code == STAGE_HUBER:
                    w = 1.0 if u <= stages[k, 1] else stages[k, 1] / u
                else:
                    w = 1.0 / (1.0 + (u / stages[k, 1]) ** 2) ** 2
                R = R0 / max(w, 1e-6)
        elif code == STAGE_INFLATE:
            if np.isfinite(score):
                R = R + (stages[k, 1] * max(score - stages[k, 2], 0.0)) ** 2
        elif code == STAGE_BIAS:
            if np.isfinite(score):
                bias = bias + max(0.0, score)
        elif code == STAGE_ORACLE:
            bias = bias + true_bias
        elif code == STAGE_ORACLE_R:
            R = R + true_bias * true_bias
    return R, use, bias, gate_nis, gate_thr


@njit(cache=True)
def _predict_odometry(x, P, v, w, var_v, var_w, cov_vw, dt, mp):
    th = x[2] + 0.5 * w * dt
    c, s = np.cos(th), np.sin(th)
    d = v * dt
    turn = w * dt
    F = np.array([[1.0, 0.0, -d * s], [0.0, 1.0, d * c], [0.0, 0.0, 1.0]])
    G = np.array([[c, -0.5 * d * s], [s, 0.5 * d * c], [0.0, 1.0]])
    var_d = var_v * dt**2 + mp[M_KD] * abs(d)
    var_turn = var_w * dt**2 + mp[M_KTURN] * abs(turn) + mp[M_KDRIFT] * abs(d)
    cu = np.array([[var_d, cov_vw * dt**2], [cov_vw * dt**2, var_turn]])
    Q = G @ cu @ G.T
    Q[0, 0] += mp[M_QPOS] * dt
    Q[1, 1] += mp[M_QPOS] * dt
    Q[2, 2] += mp[M_QHEAD] * dt
    x[0] += d * c
    x[1] += d * s
    x[2] += turn
    P[:, :] = F @ P @ F.T + Q


@njit(cache=True)
def _predict_cv(x, P, dims, q, dt):
    n = dims
    F = np.eye(2 * n)
    for i in range(n):
        F[i, n + i] = dt
    Q = np.zeros((2 * n, 2 * n))
    for i in range(n):
        Q[i, i] = q * dt**3 / 3
        Q[i, n + i] = q * dt**2 / 2
        Q[n + i, i] = q * dt**2 / 2
        Q[n + i, n + i] = q * dt
    for i in range(2 * n):
        Q[i, i] += 1e-9 * max(dt, 1e-3)
    x[:] = F @ x
    P[:, :] = F @ P @ F.T + Q


@njit(cache=True)
def _predict(x, P, motion, st, dt, mp):
    if motion == MOTION_ODOMETRY:
        _predict_odometry(x, P, st[S_U_V], st[S_U_W], st[S_U_VAR_V], st[S_U_VAR_W], st[S_U_COV], dt, mp)
    else:
        _predict_cv(x, P, 2 if motion == MOTION_CV2D else 3, mp[M_QCV], dt)


@njit(cache=True)
def _range_model(x, anchor, motion, tag_h):
    dim = x.shape[0]
    z = x[2] if motion == MOTION_CV3D else tag_h
    dx, dy, dz = x[0] - anchor[0], x[1] - anchor[1], z - anchor[2]
    r = np.sqrt(dx * dx + dy * dy + dz * dz)
    rs = max(r, 1e-6)
    H = np.zeros(dim)
    H[0] = dx / rs
    H[1] = dy / rs
    if motion == MOTION_CV3D:
        H[2] = dz / rs
    return r, H


@njit(cache=True)
def _update(x, P, y, H, R):
    """Scalar Joseph-form update (filterpy's ``ExtendedKalmanFilter.update``, dim_z = 1)."""
    n = x.shape[0]
    PHt = P @ H
    S = H @ PHt + R
    K = PHt / S
    for i in range(n):
        x[i] += K[i] * y
    I_KH = np.eye(n) - np.outer(K, H)
    Pn = I_KH @ P @ I_KH.T + np.outer(K, K) * R
    P[:, :] = 0.5 * (Pn + Pn.T)


@njit(cache=True)
def _initial_P(P, motion, var_heading, rms):
    r = rms if np.isfinite(rms) else 0.0
    s2 = max(r, 0.1) ** 2
    n = P.shape[0]
    P[:, :] = 0.0
    if motion == MOTION_ODOMETRY:
        P[0, 0], P[1, 1], P[2, 2] = s2, s2, var_heading
    else:
        dims = n // 2
        for i in range(dims):
            P[i, i] = s2
            P[dims + i, dims + i] = 1.0


@njit(cache=True)
def _emit(out, n_out, t, kind, x, P):
    n = x.shape[0]
    out[n_out, 0] = t
    out[n_out, 1] = kind
    for i in range(n):
        out[n_out, 2 + i] = x[i]
        for j in range(n):
            out[n_out, 2 + n + i * n + j] = P[i, j]


@njit(cache=True)
def run_chunk(
    odo, odo_done, rng, rng_done, anchors, tag_h, motion, mp, stages, cfg, x, P, st, ring, ev, out, diag, reinit
):
    """Process the events of the two buffers in time order until one runs dry (and is not done).

    Ties go to odometry; each stream keeps its own (file) order, so a row stamped earlier than
    its predecessor is seen late and dropped, as online. Returns (odometry rows consumed, range
    rows consumed, rows of ``out``, rows of ``diag``, rows of ``reinit``) for this call.
    """
    i = j = 0
    n_out = n_diag = n_reinit = 0
    n_o, n_r = odo.shape[0], rng.shape[0]
    odometry = motion == MOTION_ODOMETRY
    sigma2 = cfg[C_SIGMA] ** 2
    window = int(cfg[C_DIV_WINDOW])
    while True:
        if i < n_o and j < n_r:
            is_odo = odo[i, O_T] <= rng[j, R_T]
        elif i < n_o and rng_done:
            is_odo = True
        elif j < n_r and odo_done:
            is_odo = False
        else:
            break
        t = odo[i, O_T] if is_odo else rng[j, R_T]
        k = i if is_odo else j
        if is_odo:
            i += 1
        else:
            j += 1
        t_now = st[S_T_NOW]
        if t < t_now:
            ev[E_BACKWARDS] += 1
            continue
        dt = t - t_now if np.isfinite(t_now) else 0.0
        initialised = st[S_INITIALISED] > 0
        if is_odo:
            if odo[k, O_OK] > 0:
                st[S_U_V], st[S_U_W] = odo[k, O_V], odo[k, O_W]
                st[S_U_VAR_V], st[S_U_VAR_W], st[S_U_COV] = odo[k, O_VAR_V], odo[k, O_VAR_W], odo[k, O_COV]
            else:
                ev[E_NONFINITE_ODO] += 1  # hold the last valid speeds
            if not initialised:
                if st[S_HAVE_START] > 0:
                    st[S_TRAVELLED] += abs(st[S_U_V]) * dt
                    st[S_TURNED] += st[S_U_W] * dt
            else:
                _predict(x, P, motion, st, dt, mp)
            st[S_T_NOW] = t
        else:
            slot = int(rng[k, R_SLOT])
            if slot < 0:
                ev[E_UNKNOWN] += 1
                continue
            z = rng[k, R_RANGE]
            if not np.isfinite(z):
                ev[E_NONFINITE_RANGE] += 1
                continue
            enough = rng[k, R_ENOUGH] > 0
            fx, fy, rms = rng[k, R_FIX_X], rng[k, R_FIX_Y], rng[k, R_FIX_RMS]
            if not initialised:
                if odometry and dt > 0 and st[S_HAVE_START] > 0:
                    st[S_TRAVELLED] += abs(st[S_U_V]) * dt
                    st[S_TURNED] += st[S_U_W] * dt
                st[S_T_NOW] = t
                # Start, as a restart does, only from a self-consistent fix: four ranges of which one
                # is an NLoS range give a fix metres off, and a heading from it that never recovers.
                if not (enough and rms < 3 * cfg[C_SIGMA]):
                    continue
                if st[S_HAVE_START] == 0:
                    st[S_HAVE_START], st[S_START_X], st[S_START_Y], st[S_T_FIRST_FIX] = 1.0, fx, fy, t
                    if not odometry:
                        x[:] = 0.0
                        x[0], x[1] = fx, fy
                        if motion == MOTION_CV3D:
                            x[2] = tag_h
                        _initial_P(P, motion, 0.0, rms)
                        st[S_INITIALISED], st[S_INITIALISED_AT] = 1.0, t
                    continue
                moved = st[S_TRAVELLED] >= cfg[C_INIT_DISTANCE]
                if moved or t - st[S_T_FIRST_FIX] >= cfg[C_INIT_TIMEOUT]:
                    # A constant turn's chord points along the mean heading: add half the turn.
                    heading = np.arctan2(fy - st[S_START_Y], fx - st[S_START_X]) + 0.5 * st[S_TURNED] if moved else 0.0
                    x[0], x[1], x[2] = fx, fy, heading
                    _initial_P(P, motion, 0.3**2 if moved else np.pi**2, rms)
                    st[S_INITIALISED], st[S_INITIALISED_AT] = 1.0, t
                continue
            if dt > 0:
                _predict(x, P, motion, st, dt, mp)
            st[S_T_NOW] = t
            h, H = _range_model(x, anchors[slot], motion, tag_h)
            S0 = H @ P @ H
            y0 = z - h
            R, use, bias, gate_nis, gate_thr = apply_policy(
                stages, y0, S0, sigma2, rng[k, R_SCORE], rng[k, R_TRUE_BIAS]
            )
            y = y0 - bias
            S = S0 + R
            nis = y * y / S
            if use:
                _update(x, P, y, H, R)
            # Divergence is judged on every range, used or gated (a lost filter gates everything
            # away), with the R the policy chose; the filter restarts only from a self-consistent fix.
            head = int(st[S_NIS_HEAD])
            ring[head] = nis
            st[S_NIS_HEAD] = (head + 1) % window
            st[S_NIS_COUNT] = min(st[S_NIS_COUNT] + 1, window)
            if st[S_NIS_COUNT] == window and enough and rms < 3 * cfg[C_SIGMA]:
                above = 0
                for q in range(window):
                    if ring[q] > cfg[C_NIS_BOUND]:
                        above += 1
                if above / window >= cfg[C_DIV_FRACTION]:
                    x[0], x[1] = fx, fy
                    _initial_P(P, motion, 0.5**2, rms)
                    reinit[n_reinit] = t
                    n_reinit += 1
                    st[S_NIS_COUNT], st[S_NIS_HEAD] = 0.0, 0.0
            dg = diag[n_diag]
            dg[D_T], dg[D_SLOT], dg[D_RANGE], dg[D_PRED], dg[D_INNOV] = t, slot, z, h, y
            dg[D_S], dg[D_NIS], dg[D_R], dg[D_SCORE] = S, nis, R, rng[k, R_SCORE]
            dg[D_USED], dg[D_BIAS], dg[D_GATE_NIS], dg[D_GATE_THR] = 1.0 if use else 0.0, bias, gate_nis, gate_thr
            n_diag += 1
        if st[S_INITIALISED] > 0:
            _emit(out, n_out, st[S_T_NOW], 0.0 if is_odo else 1.0, x, P)
            n_out += 1
    return i, j, n_out, n_diag, n_reinit
