"""The filter's inner loop, compiled with numba: events in, states and diagnostics out.

``localization.ekf`` prepares the inputs (multilateration fixes, the policies' per-range R and bias)
and reads the outputs; this module only does arithmetic on arrays, one chunk of events at a time,
so that a log of any length streams through a constant amount of memory. The motion model comes
in as its compiled prediction (``localization.models.predict_signature``) and the ``StateIndex``
of its state, so no model is named here. ``tests/test_ekf.py`` holds the compiled steps to the
numpy models to 1e-9 and the whole run to filterpy's EKF to 1e-9.

Layouts (column indices are the constants below):

- odometry buffer ``odo`` (n, 7): t, v, omega, var_v, var_omega, cov_v_omega, ok (1 = finite row);
- range buffer ``rng`` (n, 15): t, slot (-1 = unknown anchor), range, score (what the policy read,
  for the diagnostics), added variance and bias (the policy's state-independent part), fix x,
  fix y, fix RMS, enough (1 = a multilateration fix from three or more anchors, 2 = one with a
  mirror image the ranges fit as well: ``multilateration.multistart_fix``), the same
  fix over the longer init window (for starting where ranges are too sparse for the first), and
  the tag's row in ``tags`` (n_tags, 3): each tag's lever arm in the body frame and its height;
- ``u`` (5,): the odometry input held since the last valid row (v, omega and their (co)variances);
- ``state`` (N_STATE,): the scalars that carry over from one chunk to the next;
- output rows ``out``: t, event kind (0 odometry, 1 range), x (dim), P (dim * dim, row-major);
- diagnostics ``diag``: one record of ``DIAG_DTYPE`` per range update;
- ``radio_map`` (n_anchors, nx, ny) and ``map_geo`` (origin x, y, spacing): the nominal radio map's
  range corrections, read at the filter's tag position (:func:`map_bias`; no cells: no map). Its
  value joins the policy's bias, so the diagnostics' ``bias_correction`` holds both.
"""

from __future__ import annotations

import math

import numpy as np

from localization.jit import kernel, the_loop
from localization.models import predict_signature
from localization.stages import STAGE_GATING, STAGE_GEMAN_MCCLURE, STAGE_HUBER

# -- buffers -----------------------------------------------------------------------------------------
O_T, O_V, O_W, O_VAR_V, O_VAR_W, O_COV, O_OK = range(7)
N_ODO = 7
R_T, R_SLOT, R_RANGE, R_SCORE, R_EXTRA_VAR, R_BIAS, R_FIX_X, R_FIX_Y, R_FIX_RMS, R_ENOUGH = range(10)
R_WIN_X, R_WIN_Y, R_WIN_RMS, R_WIN_ENOUGH = range(10, 14)  # the same over the longer init window
R_TAG = 14  # the ranging tag's row in ``tags`` (-1: unknown)
N_RNG = 15
# What the loop records for every range update (``ekf.DIAGNOSTIC_COLUMNS`` is read off it).
DIAG_DTYPE = np.dtype(
    [
        (name, np.float64)
        for name in (
            "t",
            "slot",
            "range",
            "predicted",
            "innovation",
            "S",
            "nis",
            "R",
            "score",
            "used",
            "bias_correction",
            "gate_nis",
            "gate_threshold",
            "offset",
            "tag",
        )
    ]
)

# A self-consistent fix this far from the state (Mahalanobis^2 under P plus the fix's spread)
# disagrees with it: chi^2(2)'s 0.999 quantile, -2 ln(1 - 0.999).
FIX_FAR_D2 = -2.0 * np.log(1e-3)

# What a range did with the model's range offset (diagnostics ``offset``): the model has none; the
# offset is closed (held at 0, out of the filter); it opened at this range; it is open and the range
# moved it; it is open and the range, an outlier, did not.
OFFSET_NONE, OFFSET_CLOSED, OFFSET_OPENED, OFFSET_MOVED, OFFSET_HELD = -1.0, 0.0, 1.0, 2.0, 3.0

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
    S_NIS_COUNT,
    S_NIS_HEAD,
    S_INITIALISED_AT,
    S_N_FIXES,
    S_START_RMS,
    S_START_LOOSE,
    S_NIS_ABOVE,
    S_OFFSET_OPEN,
    S_OFFSET_VALUE,
    S_OFFSET_T0,  # the first range of the closed offset's evidence (NaN: none since the start)
    S_FIX_FAR,
) = range(19)
N_STATE = 19
# Event counters.
E_UNKNOWN, E_NONFINITE_RANGE, E_BACKWARDS, E_NONFINITE_ODO, E_SHORT = range(5)
N_EVENTS = 5
# The model's StateIndex as an array.
I_X, I_Y, I_Z, I_HEADING, I_OFFSET = range(5)


# config: init_distance, init_timeout, divergence_window, divergence_fraction, nis_bound, sigma,
# init_spread (how far the start's fixes may lie from their median), short_sigmas and short_floor,
# the init window's RMS bound (see run_chunk), and the range offset's opening rule (see _offset_range)
(C_INIT_DISTANCE, C_INIT_TIMEOUT, C_DIV_WINDOW, C_DIV_FRACTION, C_NIS_BOUND, C_SIGMA) = range(6)
C_INIT_SPREAD, C_SHORT, C_SHORT_M, C_WIN_RMS = range(6, 10)
C_OFFSET_OPEN, C_OFFSET_SPAN, C_OFFSET_SETTLED, C_OFFSET_OUTLIER, C_OFFSET_PRIOR = range(10, 15)


def new_state() -> np.ndarray:
    s = np.zeros(N_STATE)
    s[S_T_NOW] = -np.inf
    s[S_INITIALISED_AT] = np.nan
    s[S_OFFSET_T0] = np.nan
    return s


def new_input() -> np.ndarray:
    """The odometry input held before the first odometry row: standing still, with some doubt."""
    return np.array([0.0, 0.0, 1e-4, 1e-3, 0.0])


@kernel()
def apply_stages(stages, y, S0, R, bias, R_nominal):
    """Run the state-dependent policy stages on one range whose state-independent part gave
    (R, bias); returns (R, use, gate_nis, gate_threshold). The gate asks whether the range is
    consistent with a nominal one, so it tests the innovation against S0 + ``R_nominal`` (sigma^2),
    not against the R an error estimate inflated: that would widen the gate for the very ranges
    the estimate suspects."""
    use = True
    gate_nis = np.nan
    gate_thr = np.nan
    for k in range(stages.shape[0]):
        code = int(stages[k, 0])
        if code == STAGE_GATING:
            yb = y - bias
            nis = yb * yb / (S0 + R_nominal)
            if nis > stages[k, 1]:
                use = False
                gate_nis = nis
                gate_thr = stages[k, 1]
        elif code == STAGE_HUBER or code == STAGE_GEMAN_MCCLURE:
            yb = y - bias
            R0 = R
            sigma = math.sqrt(R0)
            for _ in range(int(stages[k, 2])):
                u = abs(yb * R / (S0 + R)) / sigma  # normalised post-fit residual
                if code == STAGE_HUBER:
                    w = 1.0 if u <= stages[k, 1] else stages[k, 1] / u
                else:
                    v = u / stages[k, 1]
                    q = 1.0 + v * v
                    w = 1.0 / (q * q)
                R = R0 / max(w, 1e-6)
    return R, use, gate_nis, gate_thr


@kernel()
def tag_xy(x, index, tag):
    """Where the tag at ``tag`` = (x, y, z) in the body frame is, for the state ``x``: the body's
    point plus the lever arm turned by the heading (no turning for a tag at the body's point)."""
    px, py = x[index[I_X]], x[index[I_Y]]
    h = index[I_HEADING]
    if h >= 0 and (tag[0] != 0.0 or tag[1] != 0.0):
        c, s = math.cos(x[h]), math.sin(x[h])
        px += c * tag[0] - s * tag[1]
        py += s * tag[0] + c * tag[1]
    return px, py


@kernel()
def range_model(x, anchor, index, tag, H):
    """h(x), with its Jacobian row written into ``H`` (dim,), for the position at ``index`` and a
    tag at ``tag`` = (x, y, z): its lever arm in the body frame and its height (``models.range_model``).
    The lever arm turns with the heading, which makes the heading observable from ranges alone."""
    z = x[index[I_Z]] if index[I_Z] >= 0 else tag[2]
    px, py = tag_xy(x, index, tag)
    h = index[I_HEADING]
    arm = h >= 0 and (tag[0] != 0.0 or tag[1] != 0.0)
    dx, dy, dz = px - anchor[0], py - anchor[1], z - anchor[2]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    rs = max(r, 1e-6)
    H[:] = 0.0
    H[index[I_X]] = dx / rs
    H[index[I_Y]] = dy / rs
    if arm:
        c, s = math.cos(x[h]), math.sin(x[h])
        H[h] = (dx * (-s * tag[0] - c * tag[1]) + dy * (c * tag[0] - s * tag[1])) / rs
    if index[I_Z] >= 0:
        H[index[I_Z]] = dz / rs
    if index[I_OFFSET] >= 0:  # a range offset every anchor's range shares (antenna delay)
        r += x[index[I_OFFSET]]
        H[index[I_OFFSET]] = 1.0
    return r


@kernel()
def map_bias(grid, geo, slot, px, py):
    """The radio map's correction [m] of anchor ``slot``'s range at the tag position (px, py): its
    grid (``data.radiomap.RadioMap``, ``geo`` = origin x, y and spacing) read bilinearly, edges
    held; 0 without a map (a grid of no cells). Its slope is left out of H: the map is a
    correction of the range at the estimate, not a model the filter linearises."""
    nx, ny = grid.shape[1], grid.shape[2]
    if nx < 2 or ny < 2:
        return 0.0
    u = min(max((px - geo[0]) / geo[2], 0.0), nx - 1.0)
    v = min(max((py - geo[1]) / geo[2], 0.0), ny - 1.0)
    i, j = min(int(u), nx - 2), min(int(v), ny - 2)
    fu, fv = u - i, v - j
    g = grid[slot]
    low = g[i, j] * (1 - fu) + g[i + 1, j] * fu
    high = g[i, j + 1] * (1 - fu) + g[i + 1, j + 1] * fu
    return low * (1 - fv) + high * fv


@kernel()
def innovation_variance(P, H, PHt):
    """H P H^T for one range, with P H^T written into ``PHt`` (dim,) for :func:`update`."""
    n = H.shape[0]
    # The models' state sizes as constants of the code, so that the loops unroll and P stays in
    # registers (here and in update); the same operations in the same order as the general loop.
    if n == 3:
        return _innovation_variance(P, H, PHt, 3)
    if n == 4:
        return _innovation_variance(P, H, PHt, 4)
    if n == 5:
        return _innovation_variance(P, H, PHt, 5)
    if n == 6:
        return _innovation_variance(P, H, PHt, 6)
    return _innovation_variance(P, H, PHt, n)


@kernel(inline=True)
def _innovation_variance(P, H, PHt, n):
    s = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * H[j]
        PHt[i] = acc
        s += H[i] * acc
    return s


@kernel()
def new_work(dim):
    """Scratch space for :func:`update`, allocated once per chunk rather than once per range."""
    return np.zeros((dim + 2, dim))


@kernel()
def update(x, P, y, H, PHt, S, R, work, frozen):
    """Scalar Joseph-form update (filterpy's ``ExtendedKalmanFilter.update``, dim_z = 1):
    P = (I - K H) P (I - K H)^T + K R K^T, symmetrised; ``PHt`` = P H^T and S = H P H^T + R
    (:func:`innovation_variance`).

    ``frozen`` (a state index, or -1) gets no gain: the range moves every other state and the
    frozen one's covariance still counts in S (it is a "consider" state for this range). The Joseph
    form holds for any gain, so P stays the covariance of the estimate that results.

    Written out over ``work`` (:func:`new_work`) so that a range allocates nothing, and with
    I - K H applied as the rank-one change it is: T = P - K (P H^T)^T, then T - (T H^T) K^T, which
    is the same product in O(dim^2) instead of two dim^3 matrix products.
    """
    n = x.shape[0]
    if n == 3:
        _update(x, P, y, H, PHt, S, R, work, frozen, 3)
    elif n == 4:
        _update(x, P, y, H, PHt, S, R, work, frozen, 4)
    elif n == 5:
        _update(x, P, y, H, PHt, S, R, work, frozen, 5)
    elif n == 6:
        _update(x, P, y, H, PHt, S, R, work, frozen, 6)
    else:
        _update(x, P, y, H, PHt, S, R, work, frozen, n)


@kernel(inline=True)
def _update(x, P, y, H, PHt, S, R, work, frozen, n):
    T = work[:n]
    K, TH = work[n], work[n + 1]
    for i in range(n):
        K[i] = PHt[i] / S
    if frozen >= 0:
        K[frozen] = 0.0
    for i in range(n):
        x[i] += K[i] * y
    for i in range(n):
        acc = 0.0
        for j in range(n):
            T[i, j] = P[i, j] - K[i] * PHt[j]  # (I - K H) P, P being symmetric
            acc += T[i, j] * H[j]
        TH[i] = acc
    for i in range(n):
        for j in range(n):
            P[i, j] = T[i, j] - TH[i] * K[j] + K[i] * K[j] * R
    for i in range(n):
        for j in range(i + 1, n):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m


@kernel()
def initial_P(P, index, init_var, var_heading, rms):
    """A start's covariance: the fix's spread on position, ``var_heading`` on a heading state, the
    model's own variances on the rest."""
    r = rms if math.isfinite(rms) else 0.0
    m = max(r, 0.1)
    s2 = m * m
    P[:, :] = 0.0
    for i in range(P.shape[0]):
        P[i, i] = init_var[i]
    for k in range(3):
        if index[k] >= 0:
            P[index[k], index[k]] = s2
    if index[I_HEADING] >= 0:
        P[index[I_HEADING], index[I_HEADING]] = var_heading


@kernel()
def _emit(out, n_out, t, kind, x, P):
    n = x.shape[0]
    out[n_out, 0] = t
    out[n_out, 1] = kind
    for i in range(n):
        out[n_out, 2 + i] = x[i]
        for j in range(n):
            out[n_out, 2 + n + i * n + j] = P[i, j]


@kernel()
def _started(st, t, reinit, n_reinit):
    """Mark the filter started at ``t``; a start after the first is a re-initialisation, recorded."""
    st[S_INITIALISED] = 1.0
    st[S_OFFSET_OPEN], st[S_OFFSET_T0] = 0.0, np.nan  # (and _offset_range clears its sums)
    if math.isnan(st[S_INITIALISED_AT]):
        st[S_INITIALISED_AT] = t
    else:
        reinit[n_reinit] = t
        n_reinit += 1
    return n_reinit


@kernel()
def _agreed_start(fixbuf, st, fx, fy, rms, spread):
    """Keep the last ``len(fixbuf)`` self-consistent fixes; True once they all lie within
    ``spread`` of their median, which (with their largest RMS) is left in S_START_X/Y (S_START_RMS).

    One epoch's ranges can fit a mirror image of the tag as well as the tag (outdoors the anchors
    stand clustered); fixes that agree over several epochs do not.
    """
    n = int(st[S_N_FIXES])
    if n == fixbuf.shape[0]:
        for q in range(n - 1):
            fixbuf[q, :] = fixbuf[q + 1, :]
        n -= 1
    fixbuf[n, 0], fixbuf[n, 1], fixbuf[n, 2] = fx, fy, rms
    n += 1
    st[S_N_FIXES] = n
    if n < fixbuf.shape[0]:
        return False
    mx, my = np.median(fixbuf[:, 0]), np.median(fixbuf[:, 1])
    for q in range(n):
        dx, dy = fixbuf[q, 0] - mx, fixbuf[q, 1] - my
        if math.sqrt(dx * dx + dy * dy) > spread:
            return False
    st[S_START_X], st[S_START_Y], st[S_START_RMS] = mx, my, np.max(fixbuf[:, 2])
    return True


@kernel()
def _fix_distance2(x, P, index, fx, fy, rms):
    """The squared Mahalanobis distance of a fix from the state's position, under the position's
    covariance plus the fix's own spread (its RMS, at least 0.1 m, as a start takes it)."""
    ex, ey = fx - x[index[I_X]], fy - x[index[I_Y]]
    m = max(rms, 0.1)
    f2 = m * m
    a11, a22 = P[index[I_X], index[I_X]] + f2, P[index[I_Y], index[I_Y]] + f2
    a12 = P[index[I_X], index[I_Y]]
    return (a22 * ex * ex - 2.0 * a12 * ex * ey + a11 * ey * ey) / (a11 * a22 - a12 * a12)


@kernel()
def _close(P, o):
    """Hold state ``o`` out of the filter: no variance, no covariance (what its random walk added
    since the last range is dropped), so that every other state moves as in a model without it."""
    for i in range(P.shape[0]):
        P[o, i] = 0.0
        P[i, o] = 0.0


# Anchors whose innovations must be in before the offset can open, and ranges each of them needs.
OFFSET_MIN_ANCHORS, OFFSET_MIN_RANGES = 3, 10


@kernel()
def _offset_range(P, index, st, sums, slot, cfg, t, y, S0, sigma2):
    """The range offset's part in one range's update: returns its ``OFFSET_*`` code; the update
    gives the offset no gain unless the code is ``OFFSET_MOVED``.

    A model's offset state (an antenna delay every range shares) starts closed: held at 0 with no
    variance, so that where ranges carry no offset the filter runs exactly as the model without it
    (estimating a state that is not there costs accuracy: 2 % on the simulator's nominal runs).
    While closed, the innovations of ranges that the settled filter (position variance below
    C_OFFSET_SETTLED) finds inlying are summed per anchor (``sums`` (n_anchors, 5): count, sum,
    sum of squares, and two scratch columns). Once they span C_OFFSET_SPAN seconds (a start's first
    seconds are not yet settled, whatever P says), and OFFSET_MIN_ANCHORS anchors have
    OFFSET_MIN_RANGES each, the middle of those anchors' mean innovations is the offset's evidence:
    a delay lengthens every anchor's ranges, where NLoS and multipath lengthen some anchors' (the
    middle anchor, the one nearer zero of two, moves only when more than half do). Beyond C_OFFSET_OPEN sigma and 3
    standard errors (the anchors' median), the state opens at that value with the prior's variance,
    after this range's update (:func:`_open_offset`). Open, an outlying range (NIS against the
    nominal R above C_OFFSET_OUTLIER) does not move it: a burst of NLoS ranges on some anchors is not
    a delay of all of them, and would outlive the burst in a state that barely walks.
    """
    o = index[I_OFFSET]
    if o < 0:
        return OFFSET_NONE
    outlier = y * y / (S0 + sigma2) > cfg[C_OFFSET_OUTLIER]
    if st[S_OFFSET_OPEN] > 0:
        return OFFSET_HELD if outlier else OFFSET_MOVED
    if outlier or P[index[I_X], index[I_X]] + P[index[I_Y], index[I_Y]] >= cfg[C_OFFSET_SETTLED]:
        return OFFSET_CLOSED
    if math.isnan(st[S_OFFSET_T0]):  # a fresh start
        sums[:, :] = 0.0
        st[S_OFFSET_T0] = t
    sums[slot, 0] += 1.0
    sums[slot, 1] += y
    sums[slot, 2] += y * y
    if t - st[S_OFFSET_T0] < cfg[C_OFFSET_SPAN]:
        return OFFSET_CLOSED
    # The offset's value is one anchor's mean innovation or 0, so while no anchor's mean comes near
    # the opening bound the offset stays closed whatever the standard errors: the usual case, told
    # without a division or square root per anchor (the margin is far wider than their rounding).
    bound = cfg[C_OFFSET_OPEN] * math.sqrt(sigma2)
    k = 0
    near = False
    for a in range(sums.shape[0]):
        n = sums[a, 0]
        if n >= OFFSET_MIN_RANGES:
            k += 1
            near = near or abs(sums[a, 1]) > (1.0 - 1e-9) * bound * n
    if k < OFFSET_MIN_ANCHORS or not near:
        return OFFSET_CLOSED
    # Each anchor's mean and standard error into the scratch columns 3 and 4, sorted in place (a
    # handful of anchors; nothing is allocated per range).
    k = 0
    for a in range(sums.shape[0]):
        n = sums[a, 0]
        if n >= OFFSET_MIN_RANGES:
            mean = sums[a, 1] / n
            sums[k, 3], sums[k, 4] = mean, math.sqrt(max(sums[a, 2] / n - mean * mean, 0.0) / n)
            k += 1
    _sort_column(sums, 3, k)
    _sort_column(sums, 4, k)
    # The middle anchor, the one nearer zero where k is even: half the anchors long is not enough.
    lower, upper = sums[(k - 1) // 2, 3], sums[k // 2, 3]
    value = lower if lower > 0 else (upper if upper < 0 else 0.0)
    se = 0.5 * (sums[(k - 1) // 2, 4] + sums[k // 2, 4])  # the anchors' median standard error
    if abs(value) <= max(bound, 3.0 * se):
        return OFFSET_CLOSED
    st[S_OFFSET_OPEN], st[S_OFFSET_VALUE] = 1.0, value
    return OFFSET_OPENED


@kernel()
def _sort_column(a, col, k):
    """Insertion sort of ``a[:k, col]`` in place."""
    for i in range(1, k):
        v = a[i, col]
        j = i - 1
        while j >= 0 and a[j, col] > v:
            a[j + 1, col] = a[j, col]
            j -= 1
        a[j + 1, col] = v


@kernel()
def _open_offset(x, P, o, st, prior):
    """Open the offset state, after the range that showed it updated the filter as closed."""
    x[o] = st[S_OFFSET_VALUE]
    P[o, o] = prior


@kernel()
def _start(x, P, index, init_var, fx, fy, tag_h, heading, var_heading, rms):
    x[:] = 0.0
    x[index[I_X]], x[index[I_Y]] = fx, fy
    if index[I_Z] >= 0:
        x[index[I_Z]] = tag_h
    if index[I_HEADING] >= 0:
        x[index[I_HEADING]] = heading
    initial_P(P, index, init_var, var_heading, rms)


def _run_chunk_signature(numba):
    t = numba.types
    f1, f2, f3 = t.float64[::1], t.float64[:, ::1], t.float64[:, :, ::1]
    diag = t.Array(numba.from_dtype(DIAG_DTYPE), 1, "C")
    return t.UniTuple(t.int64, 5)(
        f2, t.boolean, f2, t.boolean, f2, f2, t.FunctionType(predict_signature(numba)), f1, t.int64[::1], f1, f2,
        f1, f1, f2, f1, f1, f1, t.int64[::1], f2, diag, f1, f2, f2, f3, f1,
    )  # fmt: skip


@the_loop
@kernel(_run_chunk_signature)
def run_chunk(
    odo, odo_done, rng, rng_done, anchors, tags, predict, mp, index, init_var, stages, cfg,
    x, P, u, st, ring, ev, out, diag, reinit, fixbuf, offset_sums, radio_map, map_geo,
):  # fmt: skip
    """Process the events of the two buffers in time order until one runs dry (and is not done).

    Ties go to odometry; each stream keeps its own (file) order, so a row stamped earlier than
    its predecessor is seen late and dropped, as online. A model with a heading state waits for
    odometry motion to find its heading before it starts. Returns (odometry rows consumed, range
    rows consumed, rows of ``out``, rows of ``diag``, rows of ``reinit``) for this call.
    """
    i = j = 0
    n_out = n_diag = n_reinit = 0
    n_o, n_r = odo.shape[0], rng.shape[0]
    needs_heading = index[I_HEADING] >= 0
    sigma2 = cfg[C_SIGMA] * cfg[C_SIGMA]
    window = int(cfg[C_DIV_WINDOW])
    H, PHt = np.zeros(x.shape[0]), np.zeros(x.shape[0])
    work = new_work(x.shape[0])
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
        dt = t - t_now if math.isfinite(t_now) else 0.0
        initialised = st[S_INITIALISED] > 0
        if is_odo:
            if odo[k, O_OK] > 0:
                for c in range(5):
                    u[c] = odo[k, O_V + c]
            else:
                ev[E_NONFINITE_ODO] += 1  # hold the last valid speeds
            if not initialised:
                if st[S_HAVE_START] > 0:
                    st[S_TRAVELLED] += abs(u[0]) * dt
                    st[S_TURNED] += u[1] * dt
            else:
                predict(x, P, u, dt, mp)
            st[S_T_NOW] = t
            if st[S_INITIALISED] > 0:
                _emit(out, n_out, t, 0.0, x, P)
                n_out += 1
            continue
        slot = int(rng[k, R_SLOT])
        tag = int(rng[k, R_TAG])
        if slot < 0 or tag < 0:
            ev[E_UNKNOWN] += 1
            continue
        z = rng[k, R_RANGE]
        if not math.isfinite(z):
            ev[E_NONFINITE_RANGE] += 1
            continue
        enough = rng[k, R_ENOUGH] > 0
        fx, fy, rms = rng[k, R_FIX_X], rng[k, R_FIX_Y], rng[k, R_FIX_RMS]
        consistent = enough and rms < 3 * cfg[C_SIGMA]
        if not initialised:
            if needs_heading and dt > 0 and st[S_HAVE_START] > 0:
                st[S_TRAVELLED] += abs(u[0]) * dt
                st[S_TURNED] += u[1] * dt
            st[S_T_NOW] = t
            # Start, as a restart does, only from a self-consistent fix: four ranges of which one
            # is an NLoS range give a fix metres off, and a heading from it that never recovers.
            if not enough and rng[k, R_WIN_ENOUGH] > 0 and rng[k, R_WIN_RMS] < cfg[C_WIN_RMS]:
                # Ranges too sparse for a fix in the epoch window (one anchor a second, round robin):
                # each anchor's latest range over the longer window, if they still agree.
                fx, fy, rms = rng[k, R_WIN_X], rng[k, R_WIN_Y], rng[k, R_WIN_RMS]
                consistent = loose = True
            else:
                loose = False
            if not consistent:
                continue
            if not needs_heading:
                if _agreed_start(fixbuf, st, fx, fy, rms, cfg[C_INIT_SPREAD]):
                    _start(x, P, index, init_var, st[S_START_X], st[S_START_Y], tags[0, 2], 0.0, 0.0, st[S_START_RMS])
                    n_reinit = _started(st, t, reinit, n_reinit)
                continue
            if st[S_HAVE_START] == 0:
                st[S_HAVE_START], st[S_START_X], st[S_START_Y], st[S_T_FIRST_FIX] = 1.0, fx, fy, t
                st[S_START_LOOSE] = 1.0 if loose else 0.0
                continue
            moved = st[S_TRAVELLED] >= cfg[C_INIT_DISTANCE]
            if moved or t - st[S_T_FIRST_FIX] >= cfg[C_INIT_TIMEOUT]:
                # A constant turn's chord points along the mean heading: add half the turn.
                heading = math.atan2(fy - st[S_START_Y], fx - st[S_START_X]) + 0.5 * st[S_TURNED] if moved else 0.0
                # A chord between fixes from stale ranges says little of the heading: leave it open.
                known = moved and not loose and st[S_START_LOOSE] == 0
                _start(x, P, index, init_var, fx, fy, tags[0, 2], heading, 0.3**2 if known else np.pi**2, rms)
                n_reinit = _started(st, t, reinit, n_reinit)
            continue
        if dt > 0:
            predict(x, P, u, dt, mp)
        st[S_T_NOW] = t
        if index[I_OFFSET] >= 0 and st[S_OFFSET_OPEN] == 0:
            _close(P, index[I_OFFSET])
        h = range_model(x, anchors[slot], index, tags[tag], H)
        S0 = innovation_variance(P, H, PHt)
        y0 = z - h
        bias = rng[k, R_BIAS]
        if radio_map.shape[1] > 0:
            px, py = tag_xy(x, index, tags[tag])
            bias += map_bias(radio_map, map_geo, slot, px, py)
        R, use, gate_nis, gate_thr = apply_stages(stages, y0, S0, sigma2 + rng[k, R_EXTRA_VAR], bias, sigma2)
        y = y0 - bias
        S = S0 + R
        nis = y * y / S
        # No physics shortens a range: NLoS and multipath only lengthen it. A range far shorter than
        # the prediction (a firmware outlier, -7 to -19 m on the outdoor Hanyang runs) is impossible
        # whatever the policy: it is not used, and counted. "Far" is both many sigma and metres: a
        # plain filter dragged by NLoS ranges predicts its line-of-sight ranges up to a metre or so
        # too long, and dropping those would leave it only the NLoS ones. (A lost filter sees such
        # ranges too; the divergence check below still reads them and restarts it.)
        if use and y < -max(cfg[C_SHORT] * math.sqrt(S), cfg[C_SHORT_M]):
            use = False
            gate_nis, gate_thr = nis, -cfg[C_SHORT]
            ev[E_SHORT] += 1
        offset = OFFSET_NONE if index[I_OFFSET] < 0 else (OFFSET_HELD if st[S_OFFSET_OPEN] > 0 else OFFSET_CLOSED)
        if use:
            offset = _offset_range(P, index, st, offset_sums, slot, cfg, t, y, S0, sigma2)
            update(x, P, y, H, PHt, S, R, work, index[I_OFFSET] if offset != OFFSET_MOVED else -1)
            if offset == OFFSET_OPENED:
                _open_offset(x, P, index[I_OFFSET], st, cfg[C_OFFSET_PRIOR])
        # Divergence is judged on every range, used or gated (a lost filter gates everything
        # away), with the R the policy chose; the filter restarts only from a self-consistent fix.
        # The last ``window`` NIS in a ring, with a running count of those above the bound.
        head = int(st[S_NIS_HEAD])
        if st[S_NIS_COUNT] == window and ring[head] > cfg[C_NIS_BOUND]:
            st[S_NIS_ABOVE] -= 1
        ring[head] = nis
        if nis > cfg[C_NIS_BOUND]:
            st[S_NIS_ABOVE] += 1
        st[S_NIS_HEAD] = head + 1 if head + 1 < window else 0  # (a ring; no integer division per range)
        st[S_NIS_COUNT] = min(st[S_NIS_COUNT] + 1, window)
        # The second sign of a lost filter: self-consistent fixes that keep disagreeing with it. A
        # policy that down-weights (robust) keeps its NIS small however far off it is, and after a
        # burst of long ranges the ranges that would pull it back look impossibly short.
        # (An ambiguous fix says nothing against the state: its mirror image may be where the robot is.)
        if consistent and rng[k, R_ENOUGH] < 2:
            far = _fix_distance2(x, P, index, fx, fy, rms) > FIX_FAR_D2
            st[S_FIX_FAR] = st[S_FIX_FAR] + 1.0 if far else 0.0
        nis_lost = st[S_NIS_COUNT] == window and consistent and st[S_NIS_ABOVE] / window >= cfg[C_DIV_FRACTION]
        if nis_lost or st[S_FIX_FAR] >= window:
            # Lost: start again from scratch, as at the beginning - a fix, and a heading from
            # the next metres of motion. Resetting only the position keeps a heading that may be
            # half a turn off (a robot carried and turned), and a covariance that believes it.
            st[S_INITIALISED], st[S_HAVE_START], st[S_N_FIXES] = 0.0, 0.0, 0.0
            st[S_TRAVELLED], st[S_TURNED] = 0.0, 0.0
            st[S_NIS_COUNT], st[S_NIS_HEAD], st[S_NIS_ABOVE], st[S_FIX_FAR] = 0.0, 0.0, 0.0, 0.0
        dg = diag[n_diag]
        dg["t"], dg["slot"], dg["range"], dg["predicted"], dg["innovation"] = t, slot, z, h, y
        dg["S"], dg["nis"], dg["R"], dg["score"] = S, nis, R, rng[k, R_SCORE]
        dg["used"], dg["bias_correction"] = 1.0 if use else 0.0, bias
        dg["gate_nis"], dg["gate_threshold"], dg["offset"], dg["tag"] = gate_nis, gate_thr, offset, tag
        n_diag += 1
        _emit(out, n_out, t, 1.0, x, P)
        n_out += 1
    return i, j, n_out, n_diag, n_reinit
