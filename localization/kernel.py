"""The filter's inner loop, compiled with numba: events in, states and diagnostics out.

``localization.ekf`` prepares the inputs (multilateration fixes, the policies' per-range R and bias)
and reads the outputs; this module only does arithmetic on arrays, one chunk of events at a time,
so that a log of any length streams through a constant amount of memory. The loop
(:func:`run_chunk`) only orders the events; each role is one function with one contract, as Stone
Soup splits a tracker:

- :func:`odometry_event`: hold the odometry input, predict, emit a state;
- :func:`fix_scale`: the epoch fixes' own RMS scale, which bounds what a self-consistent fix is
  where the told sigma is larger (:func:`_self_consistent`);
- :func:`initiate`: before a start (and after a restart), start from self-consistent fixes - or,
  where the ranges are too sparse for an epoch's fix and odometry drives the heading, from the
  odometry's path fitted to them (:func:`align_heading`);
- :func:`range_update`: predict to the range, measure (:func:`range_model`), weigh and gate (the
  policy's compiled stages, ``localization.stages``), refuse what no range can be (impossibly
  short, implausibly long), update (:func:`update`), and the range offset's part
  (:func:`offset_range`);
- :func:`mix_modes` and :func:`mode_update`: where the process noise has two modes (moving and
  steady), the interacting multiple model's mixing, per-mode updates and mode probabilities;
- :func:`nominal_variance`, :func:`learn_noise` and :func:`sigma_verdict`: each anchor's range
  variance, learned from its innovations, and whether the run goes on the told sigma or on the
  learned one (:func:`fix_verdict` before the start, from the epoch fixes);
- :func:`watch`: detect a lost filter and send it back to :func:`initiate`.

The motion model comes in as its compiled prediction (``localization.models.predict_signature``)
and the ``StateIndex`` of its state, the policy as its stages, so neither is named here.
``tests/test_ekf.py`` holds the compiled steps to the numpy models to 1e-9 and the whole run to
filterpy's EKF to 1e-9.

Inputs, bundled by role (``typing.NamedTuple``, which numba reads as tuples):

- :class:`Streams`: the odometry buffer ``odo`` (n, 7): t, v, omega, var_v, var_omega,
  cov_v_omega, ok (1 = finite row); the range buffer ``rng`` (n, 19): t, slot (-1 = unknown
  anchor), range, score (what the policy read, for the diagnostics), added variance and bias (the
  policy's state-independent part), fix x, fix y, fix RMS, enough (1 = a multilateration fix from
  three or more anchors, 2 = one with a mirror image the ranges fit as well:
  ``multilateration.multistart_fix``), the same fix over the longer init window (for starting where
  ranges are too sparse for the first), the tag's row in the scene's ``tags``, and each fix's
  tag height and its variance (fitted where the height is not known: ``ranges.RangeRows``); and
  whether each stream has ended;
- :class:`Scene`: the anchors (n, 3), the tags (n_tags, 3): each tag's lever arm in the body frame
  and its height, and the nominal radio map ``radio_map`` (n_anchors, nx, ny) with ``map_geo``
  (origin x, y, spacing): its range corrections, read at the filter's tag position (:func:`map_value`;
  no cells: no map). Its value joins the policy's bias, so the diagnostics' ``bias_correction``
  holds both; and ``map_var``, the same shape or no cells, the correction's variance there, which
  joins R and the nominal variance the gate tests against (the ``map-var`` policy);
- ``predict``, the motion model's compiled prediction, and :class:`Model`: its parameters, state
  index and start variances;
- ``localization.stages.Stages``: the policy's stages;
- ``cfg``: one :data:`CONFIG_DTYPE` record (a 1-element array);
- :class:`Filter`: what carries over from one chunk to the next - ``x``, ``P``, the odometry input
  ``u`` (5,) held since the last valid row, one :data:`STATE_DTYPE` record, one
  :data:`ANCHOR_DTYPE` record per anchor, the divergence rule's NIS ring, the event counters
  (:data:`EVENTS_DTYPE`), the start's fixes, each process-noise mode's own x and P, and scratch
  space;
- :class:`Outputs`: rows ``out`` (t, event kind (0 odometry, 1 range), x (dim), P (dim * dim,
  row-major)), one :data:`DIAG_DTYPE` record per range update, the starts (t, x, P as ``out``), and
  how many of each this chunk filled (``filled``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from localization.jit import kernel, the_loop
from localization.models import NOISE_SCALED, predict_signature
from localization.multilateration import MIRROR_DISTANCE
from localization.stages import N_STAGES, run_stages, stage_signature

# -- buffers -----------------------------------------------------------------------------------------
O_T, O_V, O_W, O_VAR_V, O_VAR_W, O_COV, O_OK = range(7)
N_ODO = 7
R_T, R_SLOT, R_RANGE, R_SCORE, R_EXTRA_VAR, R_BIAS, R_FIX_X, R_FIX_Y, R_FIX_RMS, R_ENOUGH = range(10)
R_WIN_X, R_WIN_Y, R_WIN_RMS, R_WIN_ENOUGH = range(10, 14)  # the same over the longer init window
R_TAG = 14  # the ranging tag's row in ``tags`` (-1: unknown)
R_FIX_Z, R_FIX_Z_VAR, R_WIN_Z, R_WIN_Z_VAR = range(15, 19)  # the fixes' heights and their variances
N_RNG = 19
# The model's StateIndex as an array.
I_X, I_Y, I_Z, I_HEADING, I_OFFSET = range(5)


def _records(*names: str, dtype: type = np.float64) -> list[tuple[str, type]]:
    return [(n, dtype) for n in names]


def _aligned(fields: list) -> np.dtype:
    """A record type whose fields sit at their natural alignment (what numba reads fastest)."""
    return np.dtype(fields, align=True)


# What the loop records for every range update (``ekf.DIAGNOSTIC_COLUMNS`` is read off it).
DIAG_DTYPE = _aligned(
    _records(*"t slot range predicted innovation S nis R score used bias_correction gate_nis".split())
    + _records("gate_threshold", "offset", "tag", "sigma", "ambiguous", "side_open", "steady", "plausible")
)
# What carries over from one chunk to the next, beyond x and P.
STATE_DTYPE = _aligned(
    [
        ("t_now", np.float64),  # the filter's time (-inf before the first event)
        ("initialised", np.bool_),
        ("initialised_at", np.float64),  # the first start (NaN: none yet)
        # The start: the first fix a heading's chord starts from (or the agreed fixes' median), its
        # time and RMS, whether it came from the longer window; the motion since; the fixes held.
        ("have_start", np.bool_),
        ("start_x", np.float64),
        ("start_y", np.float64),
        ("start_rms", np.float64),
        ("start_z", np.float64),  # and the fixes' tag height, with its variance
        ("start_z_var", np.float64),
        ("start_loose", np.bool_),
        ("t_first_fix", np.float64),
        ("travelled", np.float64),
        ("turned", np.float64),
        # The odometry's dead-reckoned position since the first fix, in its frame (its heading there
        # is ``turned``), and how many ranges ``Filter.align`` holds since then (``align_heading``).
        ("dr_x", np.float64),
        ("dr_y", np.float64),
        ("n_align", np.int64),
        ("n_fixes", np.int64),
        # The side of the anchors' line: the first self-consistent fix of this start's attempt (NaN:
        # none yet), and whether the state's side is still open - no sure fix (one whose mirror image
        # fits clearly worse) has been seen since the attempt began, nor agreed with the state since
        # it started or last turned to its mirror image (side_evidence).
        ("t_wait", np.float64),
        ("t_moved", np.float64),  # when the heading's chord first reached init_distance (NaN: not yet)
        ("side_llr", np.float64),  # anchors near a line: the log-likelihood of the mirror image over the state
        ("t_near_line", np.float64),  # when the state was last within half MIRROR_DISTANCE of that line
        ("side_open", np.bool_),
        # The divergence rule: the NIS ring's fill, head and count above the bound; how many
        # self-consistent fixes in a row disagreed with the state.
        ("nis_count", np.int64),
        ("nis_head", np.int64),
        ("nis_above", np.int64),
        ("fix_far", np.int64),
        # The epoch fixes' own scale: the running mean square RMS of the self-consistent ones, sigma^2
        # counting as one, each weighing at least 1 / FIX_SCALE_FIXES (:func:`fix_scale`); their count.
        ("fix_rms2", np.float64),
        ("n_fix_rms", np.int64),
        # Whether the run goes on the told sigma or the learned one (a ``SIGMA_*`` code: sigma_verdict,
        # fix_verdict), since when, and the std that decided it.
        ("sigma_verdict", np.int64),
        ("t_sigma_verdict", np.float64),
        ("sigma_verdict_read", np.float64),
        # The ranges processed so far (diagnostics rows), and the one after whose update the verdict
        # of too small scaled the covariance (-1: none; ``Result.p_scaled``, the reference replays it).
        ("n_ranges", np.int64),
        ("scaled_at_range", np.int64),
        ("unused", np.int64),  # ranges in a row not used
        ("short_run", np.int64),  # ranges in a row impossibly short
        # The range offset: open, the value it opens at, its evidence's first range (NaN: none).
        ("offset_open", np.bool_),
        ("offset_value", np.float64),
        ("offset_t0", np.float64),
        # The process noise's two modes (mode_update): the steady mode's probability, and the last
        # range's time.
        ("steady", np.float64),
        ("t_mode", np.float64),
    ]
)
# Per anchor: its range variance learned from the innovations (:func:`learn_noise`: the inverse-gamma
# posterior's shape and scale), how its inlying innovations correlate from one range to the next (the
# last one normalised, NaN: none; the forgetting sums of its squares and of its products with the
# previous), and the closed range offset's evidence (:func:`offset_range`: the count, sum and sum of
# squares of its inlying innovations).
ANCHOR_DTYPE = _aligned(
    _records("noise_alpha", "noise_beta", "noise_last", "noise_c0", "noise_c1")
    + _records("offset_n", "offset_sum", "offset_sumsq")
)
# The rows skipped, by why; then what else the filter counts (turns to the mirror image, side_evidence).
SKIPPED_EVENTS = (
    *"unknown_anchor nonfinite_range time_backwards nonfinite_odometry impossible_short_range".split(),
    "implausible_long_range",
)
EVENTS_DTYPE = _aligned(_records(*SKIPPED_EVENTS, "side_flips", dtype=np.int64))
# The run's settings (``ekf.Config`` says what each means; ``nis_bound`` is the divergence rule's,
# ``sigma`` the nominal range std, ``offset_prior`` the opened offset's variance).
CONFIG_DTYPE = _aligned(
    _records(*"init_distance init_timeout divergence_fraction nis_bound sigma init_spread short_sigmas".split())
    + _records(*"short_floor init_window_rms offset_open offset_span offset_settled offset_outlier".split())
    + _records("long_sigmas", "long_floor")
    + _records("offset_prior", "noise_forget", "noise_clip", "noise_prior_ranges", "sigma_band", "sigma_band_large")
    + _records("init_sure_wait", "tag_spread2", "mode_rate")
    + [("divergence_window", np.int64), ("learn_noise", np.bool_), ("heading_from_fixes", np.bool_)]
    + [("q_modes", np.bool_)]
)

# A self-consistent fix this far from the state (Mahalanobis^2 under P plus the fix's spread)
# disagrees with it: chi^2(2)'s 0.999 quantile, -2 ln(1 - 0.999).
FIX_FAR_D2 = -2.0 * np.log(1e-3)
# A filter whose position variance (x plus y) passes this has lost the tag, whatever its NIS: (10 m)^2.
LOST_VARIANCE = 100.0
# ... or whose last SHORT_RUN ranges were all impossibly short (``watch``).
SHORT_RUN = 8
# The epoch fixes' RMS scale (fix_scale) remembers about this many self-consistent fixes.
FIX_SCALE_FIXES = 50
# The run's range sigma (``sigma_verdict``): as told; learned because the innovations show the told
# one too small or too large, or the epoch fixes before the start too small (``fix_verdict``); or
# learned from the start (``Config.learn_noise``).
SIGMA_TOLD, SIGMA_TOO_SMALL, SIGMA_TOO_LARGE, SIGMA_LEARNED, SIGMA_FIXES_TOO_SMALL = 0, 1, 2, 3, 4
# An innovation inlies for the correlation (:func:`learn_noise`) within INLIER sqrt(S); the
# correlation starts at 0 as if CORRELATION_PRIOR pairs had shown it, and reads at most RHO_MAX (a
# long-run variance of at most 9 white ones).
INLIER, CORRELATION_PRIOR, RHO_MAX = 2.0, 10.0, 0.8
# Before the start, the fixes overrule a told sigma too small (:func:`fix_verdict`) once the scale
# holds this many of them.
VERDICT_FIXES = 5
# The start from ranges too sparse for an epoch's fix (``align_heading``): how many ranges it holds,
# how many it needs, from how many anchors, over how much odometry travel [m].
ALIGN_RANGES, ALIGN_MIN, ALIGN_ANCHORS, ALIGN_TRAVEL = 40, 8, 3, 1.5
# The side of anchors near a line (:func:`side_evidence`): the evidence forgets over ~SIDE_WINDOW
# ranges (about a second of a 40 Hz round robin); the filter turns to its mirror image once that
# explains them SIDE_FLIP (ln 100) better, and its side is decided once it explains them SIDE_SURE
# (ln 10) better than its mirror image. Chosen on anchor-line.toml seeds 0-4 among windows 25-200 and
# bounds ln 20-ln 1000 (eval/docs/results.md); room-1004 of the tuning rooms never turns with any.
SIDE_WINDOW, SIDE_FLIP, SIDE_SURE = 50.0, 4.605170185988092, 2.302585092994046
# A state turns only while its side is open or within SIDE_RECENT [s] of passing within half the
# fixes' mirror distance of the line (its mirror image then within MIRROR_DISTANCE of it).
SIDE_RECENT = 5.0
# The process noise's modes (mode_update): a range's y^2 counts at most MODE_CLIP times its S (one
# gross outlier moves the modes a bounded step); the log-odds between them stay within MODE_LOGIT, a
# guard for the arithmetic only (Config.mode_rate bounds them first, at about ln(1 / (rate dt))):
# clamped at ln 1000 - 8, anchor-line seed 2 stayed 1-2 s on the wrong side unmarked.
MODE_CLIP, MODE_LOGIT = 9.0, 30.0
# ... and a range the filter finds implausible counts at least the outliers' density: one in ten
# ranges spread over 30 m (the Hanyang runs' firmware outliers lie 7-19 m short).
MODE_OUTLIER = 0.1 / 30.0

# What a range did with the model's range offset (diagnostics ``offset``): the model has none; the
# offset is closed (held at 0, out of the filter); it opened at this range; it is open and the range
# moved it; it is open and the range, an outlier, did not.
OFFSET_NONE, OFFSET_CLOSED, OFFSET_OPENED, OFFSET_MOVED, OFFSET_HELD = -1.0, 0.0, 1.0, 2.0, 3.0
# Anchors whose innovations must be in before the offset can open, and ranges each of them needs.
OFFSET_MIN_ANCHORS, OFFSET_MIN_RANGES = 3, 10


class Streams(NamedTuple):
    odo: np.ndarray
    odo_done: bool
    rng: np.ndarray
    rng_done: bool


class Scene(NamedTuple):
    anchors: np.ndarray
    tags: np.ndarray
    radio_map: np.ndarray
    map_var: np.ndarray
    map_geo: np.ndarray
    # Anchors near a line: the state's mirror image across it, x' = mirror_J x + mirror_b
    # (``MotionModel.reflection``); (0, 0) and (0,) where the anchors are spread.
    mirror_J: np.ndarray
    mirror_b: np.ndarray


class Model(NamedTuple):
    params: np.ndarray  # what its prediction (``predict``, passed beside it) reads, as told
    index: np.ndarray
    init_var: np.ndarray
    roles: np.ndarray  # what each of params is to the steady mode (``MotionModel.noise_roles``)


class Filter(NamedTuple):
    x: np.ndarray
    P: np.ndarray
    u: np.ndarray
    state: np.ndarray  # (1,) STATE_DTYPE
    anchors: np.ndarray  # (n_anchors,) ANCHOR_DTYPE
    ring: np.ndarray  # (divergence_window,)
    events: np.ndarray  # (1,) EVENTS_DTYPE
    fixes: np.ndarray  # (init_fixes, 5): the start's last fixes (x, y, RMS, height, its variance)
    # (ALIGN_RANGES, 6): the ranges since the start's first fix, each with the dead-reckoned pose
    # (x, y, heading) it came at, its anchor's slot, the range and the tag's row in ``Scene.tags``;
    # scratch (7, 3) for their fit (``align_heading``: its normal matrix, gradient and inverse)
    align: np.ndarray
    align_work: np.ndarray
    H: np.ndarray  # scratch: one range's Jacobian row, P H^T, the update's work (new_work)
    PHt: np.ndarray
    work: np.ndarray
    order: np.ndarray  # scratch (max(n_anchors, init_fixes), 2): what is sorted (offset evidence, medians)
    # The model's parameters the prediction runs with (the moving mode's where there are two); scratch.
    mp: np.ndarray
    xd: np.ndarray
    # The process noise's two modes (``cfg.q_modes``): the steady mode's parameters (the scaled noise
    # times ``steady_q``), each mode's own state and covariance; scratch.
    steady: np.ndarray
    x_moving: np.ndarray
    P_moving: np.ndarray
    x_steady: np.ndarray
    P_steady: np.ndarray
    PHd: np.ndarray


class Outputs(NamedTuple):
    out: np.ndarray
    diag: np.ndarray
    starts: np.ndarray
    filled: np.ndarray  # (3,) int64: rows of out, diag, starts this chunk


def new_filter(
    dim: int,
    n_anchors: int,
    window: int,
    init_fixes: int,
    sigma: float,
    prior_ranges: float,
    model: Model,
    steady_q: float = 1.0,
    learned: bool = False,
) -> Filter:
    """A filter that has seen nothing: standing still, with some doubt about the odometry input,
    each anchor's range variance sigma^2 as if ``prior_ranges`` ranges had shown it (the run on the
    told sigma, or on the learned one from the start where ``learned``), and the model's process
    noise as told (and ``steady_q`` of it in the steady mode)."""
    anchors = np.zeros(n_anchors, ANCHOR_DTYPE)
    forget_noise.py_func(anchors, prior_ranges, sigma)
    state = np.zeros(1, STATE_DTYPE)
    state["t_now"] = -np.inf
    state["fix_rms2"], state["n_fix_rms"] = sigma * sigma, 1
    state["sigma_verdict"] = SIGMA_LEARNED if learned else SIGMA_TOLD
    state["t_sigma_verdict"] = -np.inf if learned else np.nan
    state["scaled_at_range"] = -1
    state["initialised_at"] = state["offset_t0"] = state["t_wait"] = state["t_moved"] = np.nan
    state["steady"] = 0.5
    state["side_open"] = True
    return Filter(
        np.zeros(dim), np.zeros((dim, dim)), np.array([0.0, 0.0, 1e-4, 1e-3, 0.0]), state,
        anchors, np.zeros(window), np.zeros(1, EVENTS_DTYPE),
        np.zeros((max(init_fixes, 1), 5)), np.zeros((ALIGN_RANGES, 6)), np.zeros((7, 3)),
        np.zeros(dim), np.zeros(dim), new_work.py_func(dim),
        np.zeros((max(n_anchors, init_fixes, 1), 2)),
        model.params.copy(), np.zeros(dim),
        np.where(model.roles == NOISE_SCALED, steady_q * model.params, model.params),
        np.zeros(dim), np.zeros((dim, dim)), np.zeros(dim), np.zeros((dim, dim)), np.zeros(dim),
    )  # fmt: skip


def new_outputs(n_odo: int, n_rng: int, dim: int) -> Outputs:
    """Room for every state and diagnostic a chunk of ``n_odo`` + ``n_rng`` events can give."""
    return Outputs(
        np.empty((n_odo + n_rng, 2 + dim + dim * dim)),
        np.empty(n_rng, DIAG_DTYPE),
        np.empty((n_rng, 1 + dim + dim * dim)),
        np.zeros(3, np.int64),
    )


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
def map_value(grid, geo, slot, px, py):
    """The radio map's value for anchor ``slot``'s range at the tag position (px, py) - its
    correction [m], or the correction's variance - from its grid (``data.radiomap.RadioMap``,
    ``geo`` = origin x, y and spacing) read bilinearly, edges held; 0 without a map (a grid of no
    cells). Its slope is left out of H: the map is a correction of the range at the estimate, not a
    model the filter linearises."""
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
def initial_P(P, index, init_var, var_heading, rms, var_z):
    """A start's covariance: the fix's spread on position (on a height state, at least ``var_z``,
    a fitted height's), ``var_heading`` on a heading state, the model's own variances on the rest."""
    r = rms if math.isfinite(rms) else 0.0
    m = max(r, 0.1)
    s2 = m * m
    P[:, :] = 0.0
    for i in range(P.shape[0]):
        P[i, i] = init_var[i]
    for k in range(3):
        if index[k] >= 0:
            P[index[k], index[k]] = s2
    if index[I_Z] >= 0:
        P[index[I_Z], index[I_Z]] = max(s2, var_z)
    if index[I_HEADING] >= 0:
        P[index[I_HEADING], index[I_HEADING]] = var_heading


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


@kernel()
def _emit(out, t, kind, x, P):
    n_out = out.filled[0]
    n = x.shape[0]
    rows = out.out
    rows[n_out, 0] = t
    rows[n_out, 1] = kind
    for i in range(n):
        rows[n_out, 2 + i] = x[i]
        for j in range(n):
            rows[n_out, 2 + n + i * n + j] = P[i, j]
    out.filled[0] = n_out + 1


@kernel()
def _started(f, t, out):
    """Mark the filter started at ``t`` and record its start (t, x, P: a start after the first is a
    re-initialisation; the reference replay begins from each)."""
    st = f.state[0]
    st["initialised"] = True
    st["offset_open"], st["offset_t0"] = False, np.nan  # (and offset_range clears its sums)
    if math.isnan(st["initialised_at"]):
        st["initialised_at"] = t
    row = out.starts[out.filled[2]]
    n = f.x.shape[0]
    row[0] = t
    for i in range(n):
        row[1 + i] = f.x[i]
        for j in range(n):
            row[1 + n + i * n + j] = f.P[i, j]
    out.filled[2] += 1


@kernel()
def _agreed_start(fixes, st, fx, fy, rms, fz, fz_var, spread, order):
    """Keep the last ``len(fixes)`` self-consistent fixes; True once they all lie within ``spread``
    of their median, which (with their largest RMS, their median height and its largest variance)
    is left in the state's start_x/y (start_rms, start_z, start_z_var).

    One epoch's ranges can fit a mirror image of the tag as well as the tag (outdoors the anchors
    stand clustered); fixes that agree over several epochs do not.
    """
    n = st["n_fixes"]
    if n == fixes.shape[0]:
        for q in range(n - 1):
            for col in range(5):
                fixes[q, col] = fixes[q + 1, col]
        n -= 1
    fixes[n, 0], fixes[n, 1], fixes[n, 2], fixes[n, 3], fixes[n, 4] = fx, fy, rms, fz, fz_var
    n += 1
    st["n_fixes"] = n
    if n < fixes.shape[0]:
        return False
    mx, my = _median(fixes, 0, n, order), _median(fixes, 1, n, order)
    for q in range(n):
        dx, dy = fixes[q, 0] - mx, fixes[q, 1] - my
        if math.sqrt(dx * dx + dy * dy) > spread:
            return False
    worst, worst_z = fixes[0, 2], fixes[0, 4]  # (finite: only self-consistent fixes are kept)
    for q in range(1, n):
        worst, worst_z = max(worst, fixes[q, 2]), max(worst_z, fixes[q, 4])
    st["start_x"], st["start_y"], st["start_rms"] = mx, my, worst
    st["start_z"], st["start_z_var"] = _median(fixes, 3, n, order), worst_z
    return True


@kernel()
def _start(f, model, fx, fy, fz, fz_var, heading, var_heading, rms):
    x, index = f.x, model.index
    x[:] = 0.0
    x[index[I_X]], x[index[I_Y]] = fx, fy
    if index[I_Z] >= 0:
        x[index[I_Z]] = fz
    if index[I_HEADING] >= 0:
        x[index[I_HEADING]] = heading
    initial_P(f.P, index, model.init_var, var_heading, rms, fz_var)
    f.state[0]["steady"], f.state[0]["t_mode"] = 0.5, f.state[0]["t_now"]
    _copy_state(f.x, f.P, f.x_moving, f.P_moving)
    _copy_state(f.x, f.P, f.x_steady, f.P_steady)
    f.state[0]["side_llr"] = 0.0
    f.state[0]["t_near_line"] = -np.inf


@kernel()
def _hold_range(f, st, scene, row):
    """Keep a range of the start's wait, with the dead-reckoned pose it came at (``align_heading``)."""
    k = st["n_align"]
    if k >= ALIGN_RANGES or not math.isfinite(row[R_RANGE]):
        return
    f.align[k, 0], f.align[k, 1], f.align[k, 2] = st["dr_x"], st["dr_y"], st["turned"]
    f.align[k, 3], f.align[k, 4], f.align[k, 5] = row[R_SLOT], row[R_RANGE], max(row[R_TAG], 0.0)
    st["n_align"] = k + 1


@kernel()
def _align_cost(f, n, scene, x0, y0, heading, sd, J, g):
    """The start's alignment: the robust cost of the held ranges for the first fix's pose (x0, y0,
    heading), each range's residual |tag - anchor| - range with the tag where the dead-reckoned path
    puts it (Huber at 2 ``sd``); its Gauss-Newton normal matrix into ``J`` (3 x 3), gradient into ``g``."""
    J[:, :] = 0.0
    g[:] = 0.0
    cost = 0.0
    c0, s0 = math.cos(heading), math.sin(heading)
    for k in range(n):
        dx, dy, dh = f.align[k, 0], f.align[k, 1], f.align[k, 2]
        tag, a = scene.tags[int(f.align[k, 5])], scene.anchors[int(f.align[k, 3])]
        ch, sh = math.cos(heading + dh), math.sin(heading + dh)
        px = x0 + c0 * dx - s0 * dy + ch * tag[0] - sh * tag[1]
        py = y0 + s0 * dx + c0 * dy + sh * tag[0] + ch * tag[1]
        ex, ey, ez = px - a[0], py - a[1], tag[2] - a[2]
        d = max(math.sqrt(ex * ex + ey * ey + ez * ez), 1e-6)
        r = d - f.align[k, 4]
        gx = -s0 * dx - c0 * dy - sh * tag[0] - ch * tag[1]  # d px / d heading
        gy = c0 * dx - s0 * dy + ch * tag[0] - sh * tag[1]
        jac = (ex / d, ey / d, (ex * gx + ey * gy) / d)
        w = 1.0 if abs(r) <= 2.0 * sd else 2.0 * sd / abs(r)
        cost += w * r * r
        for i in range(3):
            g[i] += w * jac[i] * r
            for j in range(3):
                J[i, j] += w * jac[i] * jac[j]
    return cost


@kernel()
def _anchors_seen(f, n):
    """How many different anchors the start's held ranges come from."""
    seen = 0
    for k in range(n):
        new = True
        for m in range(k):
            if f.align[m, 3] == f.align[k, 3]:
                new = False
                break
        seen += 1 if new else 0
    return seen


@kernel()
def _inverse3(A, out):
    """The inverse of the symmetric positive definite 3 x 3 ``A`` into ``out`` (adjugate over the
    determinant); False where ``A`` is singular."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    if not det > 1e-300:
        return False
    out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    return True


@kernel()
def _align_from(f, n, scene, sd, heading, x0, y0):
    """Gauss-Newton on the alignment's pose from (x0, y0, ``heading``): (converged, x, y, heading, cost)."""
    J, g, inv = f.align_work[0:3], f.align_work[3], f.align_work[4:7]
    h0 = heading
    for _ in range(30):
        _align_cost(f, n, scene, x0, y0, h0, sd, J, g)
        if not _inverse3(J, inv):
            return False, x0, y0, h0, np.inf
        s0 = inv[0, 0] * g[0] + inv[0, 1] * g[1] + inv[0, 2] * g[2]
        s1 = inv[1, 0] * g[0] + inv[1, 1] * g[1] + inv[1, 2] * g[2]
        s2 = inv[2, 0] * g[0] + inv[2, 1] * g[1] + inv[2, 2] * g[2]
        x0, y0, h0 = x0 - s0, y0 - s1, h0 - s2
        if abs(s0) + abs(s1) + abs(s2) < 1e-7:
            break
    return True, x0, y0, h0, _align_cost(f, n, scene, x0, y0, h0, sd, J, g)


@kernel()
def align_heading(f, st, scene, c):
    """Where no epoch holds three anchors, the start's pose from the ranges since its first fix: the
    pose (x, y, heading) at that fix that puts the odometry's dead-reckoned path where those ranges
    say, by Gauss-Newton from twelve headings around the circle (from the first fix's position each
    time). The best fit is taken unless a minimum half a radian or more from it fits nearly as well
    (within 9 of the fit's noise variances) or its heading is not known to 0.3 rad. Returns (ok, x,
    y, heading now, the heading's variance, the position's RMS); not ok with too few ranges
    (``ALIGN_MIN``) or anchors (``ALIGN_ANCHORS``)."""
    fail = (False, 0.0, 0.0, 0.0, 0.0, 0.0)
    n = st["n_align"]
    if n < ALIGN_MIN or _anchors_seen(f, n) < ALIGN_ANCHORS:
        return fail
    sd = max(c["sigma"], 0.05)
    best, bx, by, bh = np.inf, 0.0, 0.0, 0.0
    for q in range(12):
        ok, x0, y0, h0, cost = _align_from(f, n, scene, sd, 2.0 * math.pi * q / 12.0, st["start_x"], st["start_y"])
        if ok and cost < best:
            best, bx, by, bh = cost, x0, y0, h0
    if not best < np.inf:
        return fail
    noise = max(best / max(n - 3, 1), sd * sd)
    for q in range(12):  # (again: the scratch holds no list of the minima)
        ok, x0, y0, h0, cost = _align_from(f, n, scene, sd, 2.0 * math.pi * q / 12.0, st["start_x"], st["start_y"])
        apart = abs(math.atan2(math.sin(h0 - bh), math.cos(h0 - bh)))
        if ok and apart > 0.5 and cost < best + 9.0 * noise:  # another heading explains them about as well
            return fail
    J, g, inv = f.align_work[0:3], f.align_work[3], f.align_work[4:7]
    _align_cost(f, n, scene, bx, by, bh, sd, J, g)
    if not _inverse3(J, inv) or inv[2, 2] * noise > 0.3 * 0.3:
        return fail
    c0, s0 = math.cos(bh), math.sin(bh)
    x_now = bx + c0 * st["dr_x"] - s0 * st["dr_y"]
    y_now = by + s0 * st["dr_x"] + c0 * st["dr_y"]
    heading = math.atan2(math.sin(bh + st["turned"]), math.cos(bh + st["turned"]))
    rms = max(math.sqrt((inv[0, 0] + inv[1, 1]) * noise), math.sqrt(noise))
    return True, x_now, y_now, heading, max(inv[2, 2] * noise, 0.05 * 0.05), rms


@kernel()
def _travel(st, u, dt):
    """The motion since the start's first fix, from the odometry input held (for the heading's chord),
    and the pose it dead-reckons to in the first fix's frame (``align_heading``)."""
    st["travelled"] += abs(u[0]) * dt
    mid = st["turned"] + 0.5 * u[1] * dt
    st["dr_x"] += u[0] * dt * math.cos(mid)
    st["dr_y"] += u[0] * dt * math.sin(mid)
    st["turned"] += u[1] * dt


@kernel()
def odometry_event(row, dt, predict, c, f, out):
    """One odometry row, ``dt`` after the filter's time: hold its input (the last valid one if it is
    not finite), predict a started filter and emit its state; before a start, add up the motion."""
    st = f.state[0]
    t = row[O_T]
    if row[O_OK] > 0:
        for k in range(5):
            f.u[k] = row[O_V + k]
    else:
        f.events[0]["nonfinite_odometry"] += 1  # hold the last valid speeds
    if not st["initialised"]:
        if st["have_start"]:
            _travel(st, f.u, dt)
    else:
        predict_step(predict, f, dt, c)
    st["t_now"] = t
    if st["initialised"]:
        _emit(out, t, 0.0, f.x, f.P)


@kernel(inline=True)
def predict_step(predict, f, dt, c):
    """The model's prediction over ``dt`` (``f.mp``); where the process noise has two modes, each
    mode's with its own (``f.mp``, ``f.steady``), and x and P their mixture."""
    if c["q_modes"]:
        predict(f.x_moving, f.P_moving, f.u, dt, f.mp)
        predict(f.x_steady, f.P_steady, f.u, dt, f.steady)
        combine_modes(f)
        return
    predict(f.x, f.P, f.u, dt, f.mp)


@kernel(inline=True)
def mix_modes(f, c, t):
    """The process noise's two modes at a range, ``t``: each switched to the other at ``mode_rate``
    per second since the last range (the IMM's mixing step: each mode's state from both, weighted by
    how likely it came from each, the spread between them included), and the two mixed into the
    filter's own x and P with the steady mode's prior probability (everything that reads the state -
    the gate, the offset, the side, the watch - reads that)."""
    st = f.state[0]
    n = f.x.shape[0]
    p = 0.5 * (1.0 - math.exp(-2.0 * c["mode_rate"] * max(t - st["t_mode"], 0.0)))
    steady = st["steady"]
    prior = steady * (1.0 - p) + (1.0 - steady) * p
    a = steady * (1.0 - p) / prior  # the steady mode's share of its own mixed state
    b = (1.0 - steady) * (1.0 - p) / (1.0 - prior)  # the moving mode's of its own
    d = f.PHd
    for i in range(n):
        d[i] = f.x_steady[i] - f.x_moving[i]
    for i in range(n):
        xs, xm = f.x_steady[i], f.x_moving[i]
        f.x_steady[i] = a * xs + (1.0 - a) * xm
        f.x_moving[i] = b * xm + (1.0 - b) * xs
        for j in range(n):
            ps, pm, dd = f.P_steady[i, j], f.P_moving[i, j], d[i] * d[j]
            f.P_steady[i, j] = a * ps + (1.0 - a) * pm + a * (1.0 - a) * dd
            f.P_moving[i, j] = b * pm + (1.0 - b) * ps + b * (1.0 - b) * dd
    st["steady"], st["t_mode"] = prior, t
    combine_modes(f)


@kernel(inline=True)
def combine_modes(f):
    """The filter's x and P: the two modes' mixture (mean, covariance and spread) at the steady mode's
    probability."""
    n = f.x.shape[0]
    w = f.state[0]["steady"]
    d = f.PHd
    for i in range(n):
        d[i] = f.x_steady[i] - f.x_moving[i]
        f.x[i] = f.x_moving[i] + w * d[i]
    for i in range(n):
        for j in range(n):
            f.P[i, j] = (1.0 - w) * f.P_moving[i, j] + w * f.P_steady[i, j] + w * (1.0 - w) * d[i] * d[j]


@kernel(inline=True)
def _mode_loglik(x, P, scene, index, tag, slot, z, bias, R, use, frozen, plausible, f):
    """One mode's range: its own prediction and innovation, its update where ``use``; returns its
    innovation's log-likelihood. A range the filter finds plausible counts y^2 clipped at MODE_CLIP S
    (an outlier a bounded miss); one it does not, the Gaussian's density or the outliers' (MODE_OUTLIER
    per metre), whichever is larger: a range both modes miss moves neither, as a bounded miss would
    not (the narrower mode would win it), and one the other mode explains weighs for that mode."""
    h = range_model(x, scene.anchors[slot], index, tag, f.H)
    S = innovation_variance(P, f.H, f.PHt) + R
    y = z - h - bias
    if use:
        update(x, P, y, f.H, f.PHt, S, R, f.work, frozen)
    if plausible:
        return -0.5 * (math.log(S) + min(y * y / S, MODE_CLIP))
    return max(-0.5 * (math.log(2.0 * math.pi * S) + y * y / S), math.log(MODE_OUTLIER))


@kernel(inline=True)
def mode_update(f, scene, index, tag, slot, z, bias, R, plausible, use, frozen):
    """One range of the two process-noise modes (an interacting multiple model, Blom & Bar-Shalom
    1988): each mode's update (:func:`update`, where ``use``) and the steady mode's posterior
    probability from the two innovation likelihoods (:func:`_mode_loglik`; used or not: a steady
    filter gates the very ranges that show it moving, and after a gap in the ranges the steady mode's
    velocity may have carried the filter so far that they look impossibly short); then x and P are
    their mixture."""
    st = f.state[0]
    ll_move = _mode_loglik(f.x_moving, f.P_moving, scene, index, tag, slot, z, bias, R, use, frozen, plausible, f)
    ll_steady = _mode_loglik(f.x_steady, f.P_steady, scene, index, tag, slot, z, bias, R, use, frozen, plausible, f)
    steady = st["steady"]
    logit = math.log(steady / (1.0 - steady)) + ll_steady - ll_move
    st["steady"] = 1.0 / (1.0 + math.exp(-min(max(logit, -MODE_LOGIT), MODE_LOGIT)))
    combine_modes(f)


@kernel(inline=True)
def _copy_state(x, P, to_x, to_P):
    n = x.shape[0]
    for i in range(n):
        to_x[i] = x[i]
        for j in range(n):
            to_P[i, j] = P[i, j]


@kernel()
def _self_consistent(row, c, st):
    """Whether a range row's epoch fix is self-consistent: from three or more anchors, its RMS
    residual below 3 sigma (a fix with one NLoS range in it is metres off) - or below 3 times twice
    the self-consistent fixes' own RMS scale where that is smaller (:func:`fix_scale`): a sigma told
    four times too large lets a fix with an NLoS range through (case C: 0.57 m RMS, 1 m off, under
    3 x 20 cm), the fixes' residuals do not. (Twice: a fix's RMS over n ranges with p unknowns is
    sqrt((n - p) / n) sigma, 0.58-0.87 sigma for 3-8 anchors, so a sigma told right keeps its bound.)"""
    return row[R_ENOUGH] > 0 and row[R_FIX_RMS] < _consistent_rms(c, st)


@kernel()
def _consistent_rms(c, st):
    return 3.0 * min(c["sigma"], 2.0 * math.sqrt(st["fix_rms2"]))


@kernel()
def fix_scale(row, c, st):
    """One range row's epoch fix on the fixes' RMS scale: a self-consistent fix's squared RMS joins
    their running mean (sigma^2 its first member, so the scale starts where the told sigma puts it;
    each new fix weighs 1 / FIX_SCALE_FIXES once it holds that many, a memory of about as many
    fixes). Those beyond the bound are NLoS or outliers and do not count. Returns whether the fix
    is self-consistent: the one place a row's is decided, for the start and the watch. (The same
    after its own update: a fix under the bound moves the scale towards its RMS, never the bound
    below it.)"""
    if not _self_consistent(row, c, st):
        return False
    n = min(st["n_fix_rms"] + 1, FIX_SCALE_FIXES)
    st["fix_rms2"] += (row[R_FIX_RMS] * row[R_FIX_RMS] - st["fix_rms2"]) / n
    st["n_fix_rms"] = n
    return True


@kernel()
def _window_fix_agrees(row, c):
    """Whether the longer init window's fix (each anchor's latest range over ``init_window``) exists
    and its RMS residual stays within ``init_window_rms``."""
    return row[R_WIN_ENOUGH] > 0 and row[R_WIN_RMS] < c["init_window_rms"]


@kernel()
def initiate(row, consistent, dt, scene, model, c, f, out):
    """One range before the filter started: start, as a restart does, only from a self-consistent
    fix (four ranges of which one is an NLoS range give a fix metres off, and a heading from it that
    never recovers). A model without a heading starts once ``len(f.fixes)`` such fixes agree
    (:func:`_agreed_start`); one with a heading takes the first fix and, after ``init_distance`` of
    odometry travel (of the fixes' own, for a model whose heading no odometry drives) or
    ``init_timeout`` standing still, the chord to the current one. ``consistent``: whether the row's
    epoch fix is self-consistent (:func:`fix_scale` decides it)."""
    st = f.state[0]
    t = row[R_T]
    needs_heading = model.index[I_HEADING] >= 0
    if needs_heading and dt > 0 and st["have_start"]:
        _travel(st, f.u, dt)
    st["t_now"] = t
    if needs_heading and st["have_start"] and not c["heading_from_fixes"]:
        _hold_range(f, st, scene, row)
    fx, fy, rms = row[R_FIX_X], row[R_FIX_Y], row[R_FIX_RMS]
    fz, fz_var = row[R_FIX_Z], row[R_FIX_Z_VAR]
    enough = row[R_ENOUGH] > 0
    loose = False
    if not enough and _window_fix_agrees(row, c):
        # Ranges too sparse for a fix in the epoch window (one anchor a second, round robin):
        # each anchor's latest range over the longer window, if they still agree.
        fx, fy, rms = row[R_WIN_X], row[R_WIN_Y], row[R_WIN_RMS]
        fz, fz_var = row[R_WIN_Z], row[R_WIN_Z_VAR]
        consistent = loose = True
    if not consistent:
        return
    # A fix the anchors cannot tell from its mirror image starts nothing while a sure one may yet
    # come (``init_sure_wait``): a start on the wrong side holds until motion gives it away.
    # (The longer window's fix is not solved from both sides: it is taken as sure.)
    if math.isnan(st["t_wait"]):
        st["t_wait"] = t
    ambiguous = not loose and row[R_ENOUGH] >= 2
    if not ambiguous:
        st["side_open"] = False
    elif st["side_open"] and t - st["t_wait"] < c["init_sure_wait"]:
        return
    if not needs_heading:
        if _agreed_start(f.fixes, st, fx, fy, rms, fz, fz_var, c["init_spread"], f.order):
            x0, y0, z0, var_z = st["start_x"], st["start_y"], st["start_z"], st["start_z_var"]
            _start(f, model, x0, y0, z0, var_z, 0.0, 0.0, st["start_rms"])
            _started(f, t, out)
        return
    if not st["have_start"]:
        st["have_start"], st["start_x"], st["start_y"], st["t_first_fix"] = True, fx, fy, t
        st["start_loose"], st["start_rms"] = loose, rms
        if not c["heading_from_fixes"]:
            _hold_range(f, st, scene, row)
        return
    need = c["init_distance"]
    if c["heading_from_fixes"]:  # no odometry: the way the fixes went, far enough to know it to 0.3 rad
        # (the two fixes' errors - at least sigma, else their RMS residual; with several tags, anywhere
        # among them: ``tag_spread2`` - across the chord)
        spread = max(st["start_rms"], c["sigma"]) ** 2 + max(rms, c["sigma"]) ** 2 + 2.0 * c["tag_spread2"]
        st["travelled"] = math.hypot(fx - st["start_x"], fy - st["start_y"])
        need = max(need, math.sqrt(spread) / 0.3)
    moved = st["travelled"] >= need
    if moved and math.isnan(st["t_moved"]):
        st["t_moved"] = t
    # An ambiguous fix at the chord's end may be the mirror image of where the tag went (it followed
    # the side of a sure fix the tag has since crossed away from): end the chord on a sure one.
    if moved and ambiguous and t - st["t_moved"] < c["init_sure_wait"]:
        return
    # A chord between fixes from stale ranges says little of the heading: where the odometry drives
    # the heading, the ranges since the first fix are fitted to its dead-reckoned path instead.
    # (It waits for enough travel and ranges to tell the heading, until it holds ALIGN_RANGES.)
    stale = loose or st["start_loose"]
    if moved and stale and not c["heading_from_fixes"] and st["n_align"] < ALIGN_RANGES:
        if st["travelled"] < ALIGN_TRAVEL:
            return
        ok, x0, y0, heading, var_heading, spread_rms = align_heading(f, st, scene, c)
        if ok:
            _start(f, model, x0, y0, fz, fz_var, heading, var_heading, spread_rms)
            _started(f, t, out)
        return
    if moved or t - st["t_first_fix"] >= c["init_timeout"]:
        # A constant turn's chord points along the mean heading: add half the turn.
        heading = math.atan2(fy - st["start_y"], fx - st["start_x"]) + 0.5 * st["turned"] if moved else 0.0
        known = moved and not stale  # (else the heading is left open)
        spread_rms = math.sqrt(rms * rms + c["tag_spread2"])  # the fix lands anywhere among the tags
        _start(f, model, fx, fy, fz, fz_var, heading, 0.3**2 if known else np.pi**2, spread_rms)
        _started(f, t, out)


@kernel(inline=True)
def side_evidence(f, scene, index, tag, anchor, y, S):
    """One used range's evidence between the state and its mirror image across the anchors' line, a
    hypothesis the ranges barely tell apart (the twin of a bank of two filters, whose second member
    is tied to the first by the reflection): the log-likelihood ratio of the mirror image, forgetting
    over ``SIDE_WINDOW`` ranges, each range's NIS clipped at 9, and never below -``SIDE_FLIP`` (a
    barrier, as Page's CUSUM has: evidence piled up on one side of the line must not delay the turn
    once the tag has crossed it). Only ranges the filter takes count: an NLoS range its policy
    refuses can favour either side. True where it passes ``SIDE_FLIP``: the state is to turn to its
    mirror image (:func:`turn_to_mirror`), which now holds the evidence. A range is marked
    ``side_open`` while the side is open (:func:`watch`) or while the state explains the ranges less
    than ``SIDE_SURE`` better than its mirror image. ``y``, ``S``: the range's innovation and its
    variance under the nominal R."""
    st = f.state[0]
    J, b = scene.mirror_J, scene.mirror_b
    ix, iy = index[I_X], index[I_Y]
    px, py = tag_xy(f.x, index, tag)
    mx = J[ix, ix] * px + J[ix, iy] * py + b[ix]
    my = J[iy, ix] * px + J[iy, iy] * py + b[iy]
    z = f.x[index[I_Z]] if index[I_Z] >= 0 else tag[2]
    dz2 = (z - anchor[2]) * (z - anchor[2])
    here = math.sqrt((px - anchor[0]) ** 2 + (py - anchor[1]) ** 2 + dz2)
    there = math.sqrt((mx - anchor[0]) ** 2 + (my - anchor[1]) ** 2 + dz2)
    ym = y - (there - here)  # the same range's innovation at the mirror image
    if (mx - px) ** 2 + (my - py) ** 2 < MIRROR_DISTANCE * MIRROR_DISTANCE:
        st["t_near_line"] = st["t_now"]
    term = 0.5 * (min(y * y / S, 9.0) - min(ym * ym / S, 9.0))
    llr = max((1.0 - 1.0 / SIDE_WINDOW) * st["side_llr"] + term, -SIDE_FLIP)
    # Only a state whose side is open, or that passed near the line of late, turns: a tag held on one
    # side (anchors along a wall) whose ranges an NLoS obstacle bends stays where it is.
    recent = st["side_open"] or st["t_now"] - st["t_near_line"] < SIDE_RECENT
    turn = llr > SIDE_FLIP and recent
    st["side_llr"] = -llr if turn else min(llr, SIDE_FLIP)
    return turn


@kernel(inline=True)
def turn_to_mirror(f, scene):
    """The state turns to its mirror image: x' = J x + b, P' = J P J^T, and each process-noise mode's
    state the same (through the scratch xd / work); counted as ``side_flips``, and its side open until
    a sure fix agrees with it."""
    _reflect_state(f.x, f.P, scene, f)
    _reflect_state(f.x_moving, f.P_moving, scene, f)
    _reflect_state(f.x_steady, f.P_steady, scene, f)
    f.events[0]["side_flips"] += 1
    f.state[0]["side_open"] = True


@kernel(inline=True)
def _reflect_state(x, P, scene, f):
    J, b = scene.mirror_J, scene.mirror_b
    n = x.shape[0]
    for i in range(n):
        v = b[i]
        for k in range(n):
            v += J[i, k] * x[k]
        f.xd[i] = v
    for i in range(n):
        x[i] = f.xd[i]
    _reflect_covariance(P, J, f.work)


@kernel(inline=True)
def _reflect_covariance(P, J, work):
    """P = J P J^T in place, J a reflection (symmetric: J^T = J); ``work``: (dim, dim) scratch or larger."""
    _product(J, P, work)
    _product(work, J, P)


@kernel(inline=True)
def _product(A, B, out):
    """out = A B for square (n, n) A and B (``out`` may be larger), without allocating."""
    n = B.shape[0]
    for i in range(n):
        for j in range(n):
            v = 0.0
            for k in range(n):
                v += A[i, k] * B[k, j]
            out[i, j] = v


@kernel()
def range_update(row, consistent, dt, scene, predict, model, stages, c, f, out):
    """One range of a started filter, ``dt`` after its time: predict to it, weigh and gate it,
    update, record it, and :func:`watch` for a lost filter (``consistent``: its epoch fix's verdict)."""
    st = f.state[0]
    t = row[R_T]
    index = model.index
    if dt > 0:
        predict_step(predict, f, dt, c)
    st["t_now"] = t
    modes = c["q_modes"]
    if modes:
        mix_modes(f, c, t)
    slot, tag = int(row[R_SLOT]), int(row[R_TAG])
    if index[I_OFFSET] >= 0 and not st["offset_open"]:
        _close(f.P, index[I_OFFSET])
        if modes:
            _close(f.P_moving, index[I_OFFSET])
            _close(f.P_steady, index[I_OFFSET])
    z = row[R_RANGE]
    h = range_model(f.x, scene.anchors[slot], index, scene.tags[tag], f.H)
    S0 = innovation_variance(f.P, f.H, f.PHt)
    y0 = z - h
    bias = row[R_BIAS]
    sigma2 = nominal_variance(f.anchors[slot], c, st["sigma_verdict"])
    # A nominal range's variance: the anchor's sigma^2, and with ``map-var`` the map's variance at
    # the tag's place (its whole bias spread where the survey never went).
    map_var = 0.0
    if scene.radio_map.shape[1] > 0:
        px, py = tag_xy(f.x, index, scene.tags[tag])
        bias += map_value(scene.radio_map, scene.map_geo, slot, px, py)
        if scene.map_var.shape[1] > 0:
            map_var = map_value(scene.map_var, scene.map_geo, slot, px, py)
    nominal = sigma2 + map_var
    R, use, gate_nis, gate_thr = run_stages(stages, y0, S0, nominal + row[R_EXTRA_VAR], bias, nominal)
    y = y0 - bias
    S = S0 + R
    nis = y * y / S
    # No physics shortens a range: NLoS and multipath only lengthen it. A range far shorter than
    # the prediction (a firmware outlier, -7 to -19 m on the outdoor Hanyang runs) is impossible
    # whatever the policy: it is not used, and counted. "Far" is both many sigma and a metre: a
    # plain filter dragged by NLoS ranges predicts its line-of-sight ranges too long, and dropping
    # those would leave it only the NLoS ones (at 1 m rather than 2, `fixed` refuses the simulator's
    # short outliers of 1-2 m, and no built-in case, tuning room or real log loses a range it
    # needs: eval/docs/results.md). (A lost filter sees such ranges too; the divergence check still
    # reads them and restarts it.)
    sd = math.sqrt(S)
    short = y < -max(c["short_sigmas"] * sd, c["short_floor"])
    long = y > max(c["long_sigmas"] * sd, c["long_floor"])
    st["short_run"] = st["short_run"] + 1 if short else 0
    if use and short:
        use = False
        gate_nis, gate_thr = nis, -c["short_sigmas"]
        f.events[0]["impossible_short_range"] += 1
    # A range longer than predicted by both many sigma and metres is no nominal range and no
    # multipath, and whatever the policy it is not used, and counted: a firmware outlier or a blocked
    # range of metres, which would drag a policy that weighs every range alike (``fixed``) away.
    elif use and long:
        use = False
        gate_nis, gate_thr = nis, -c["long_sigmas"]
        f.events[0]["implausible_long_range"] += 1
    offset = OFFSET_NONE if index[I_OFFSET] < 0 else (OFFSET_HELD if st["offset_open"] else OFFSET_CLOSED)
    # The mirror image's evidence from the ranges the filter takes (an NLoS range it gates away can
    # favour either side); a turn to it follows this range's update.
    twin = scene.mirror_J.shape[0] > 0
    # (weighed against the told sigma, as the offset is: a learned R smaller than it would make the
    # side sure on fewer ranges, and anchor-line seed 6 sure of the wrong one)
    told = c["sigma"] * c["sigma"] + map_var
    turn = twin and use and side_evidence(f, scene, index, scene.tags[tag], scene.anchors[slot], y, S0 + told)
    if use:
        # (The offset's evidence is weighed against the told sigma: a learned R holds the offset too.)
        offset = offset_range(f, index, slot, c, t, y, S0, c["sigma"] * c["sigma"])
        frozen = index[I_OFFSET] if offset != OFFSET_MOVED else -1
        if modes:
            mode_update(f, scene, index, scene.tags[tag], slot, z, bias, R, True, True, frozen)
        else:
            update(f.x, f.P, y, f.H, f.PHt, S, R, f.work, frozen)
        if offset == OFFSET_OPENED:
            if c["learn_noise"]:
                forget_noise(f.anchors, c["noise_prior_ranges"], c["sigma"])
            f.x[index[I_OFFSET]] = st["offset_value"]
            f.P[index[I_OFFSET], index[I_OFFSET]] = c["offset_prior"]
            if modes:
                for xm, Pm in ((f.x_moving, f.P_moving), (f.x_steady, f.P_steady)):
                    xm[index[I_OFFSET]] = st["offset_value"]
                    Pm[index[I_OFFSET], index[I_OFFSET]] = c["offset_prior"]
    elif modes:
        mode_update(f, scene, index, scene.tags[tag], slot, z, bias, R, not (short or long), False, -1)
    if turn:
        turn_to_mirror(f, scene)
    if c["learn_noise"]:
        if teaches(f.anchors[slot], st["sigma_verdict"], use, y, S0, c["noise_clip"]):
            learn_noise(f.anchors[slot], y, S0, c)
        if st["sigma_verdict"] == SIGMA_TOLD:
            sigma_verdict(f, c, t, modes)
    watch(row, consistent, nis, use, c, index, f)
    dg = out.diag[out.filled[1]]
    dg["t"], dg["slot"], dg["range"], dg["predicted"], dg["innovation"] = t, slot, z, h, y
    dg["S"], dg["nis"], dg["R"], dg["score"] = S, nis, R, row[R_SCORE]
    dg["used"], dg["bias_correction"] = 1.0 if use else 0.0, bias
    dg["gate_nis"], dg["gate_threshold"], dg["offset"], dg["tag"] = gate_nis, gate_thr, offset, tag
    dg["sigma"], dg["ambiguous"] = math.sqrt(sigma2), 1.0 if row[R_ENOUGH] >= 2 else 0.0
    undecided = st["side_open"] or (twin and st["side_llr"] > -SIDE_SURE)
    dg["side_open"] = 1.0 if undecided else 0.0
    dg["steady"] = st["steady"] if modes else np.nan
    dg["plausible"] = 0.0 if short or long else 1.0
    out.filled[1] += 1
    st["n_ranges"] += 1
    _emit(out, t, 1.0, f.x, f.P)


@kernel()
def teaches(anchor, verdict, use, y, S0, clip):
    """Whether a range is evidence on its anchor's range variance (:func:`learn_noise`): only one
    within ``clip`` sqrt(S) of the prediction, S = S0 + the learned R - beyond it lies NLoS, a burst
    or a lost filter, not the ranges' scatter. Clipped there and taught (as the variance learned
    from the first range is, ``SIGMA_LEARNED``), a burst of ranges metres long ratchets R up range
    by range (S with the R it has grown): a false verdict of too small, or a filter that believes no
    range after the burst and drifts back for seconds. Truncated, R read from a told sigma too small
    still climbs to the truth, from below: a normal's std within 1.5 of its own is 0.74, within 3 of
    its own 0.99. Told too large, only a range the run uses teaches (what the gate refuses is NLoS,
    whose persistent excess would inflate the long-run variance the run goes on)."""
    if verdict == SIGMA_LEARNED:
        return True
    S = S0 + anchor["noise_beta"] / anchor["noise_alpha"]
    return (use or verdict != SIGMA_TOO_LARGE) and y * y <= clip * clip * S


@kernel()
def nominal_variance(anchor, c, verdict):
    """The range variance of a nominal range of this anchor: as told, or learned (:func:`learn_noise`)
    once the log has overruled the told sigma (``verdict``: :func:`sigma_verdict`) - as far from the
    told one as the log demands, no further: the nearer of its two readings, the white variance where
    the told sigma is too small (the long-run one is larger still), the long-run one where it is too
    large (the white one is smaller still)."""
    if verdict == SIGMA_TOLD:
        return c["sigma"] * c["sigma"]
    white = anchor["noise_beta"] / anchor["noise_alpha"]
    return white * long_run_factor(anchor) if verdict == SIGMA_TOO_LARGE else white


@kernel()
def forget_noise(anchors, prior_ranges, sigma):
    """Every anchor's learned range variance at its prior, sigma^2 as if ``prior_ranges`` ranges had
    shown it, and its innovations' correlation at 0: at the start, and when the range offset opens
    (the innovations before it carried it)."""
    for a in range(anchors.shape[0]):
        anchors[a]["noise_alpha"] = 0.5 * prior_ranges
        anchors[a]["noise_beta"] = 0.5 * prior_ranges * sigma * sigma
        anchors[a]["noise_last"], anchors[a]["noise_c0"], anchors[a]["noise_c1"] = np.nan, CORRELATION_PRIOR, 0.0


@kernel()
def learn_noise(anchor, y, S0, c):
    """One range's evidence on its anchor's range variance R: the variational-Bayes adaptive Kalman
    filter's step for a scalar measurement (Sarkka & Nummenmaa 2009, one iteration). R's posterior
    is inverse-gamma (alpha, beta), R = beta / alpha; each range first forgets (alpha and beta times
    ``noise_forget``, a window of 1 / (1 - forget) ranges), then adds half a range's worth: alpha +=
    1/2, beta += (e^2 + H P+ H^T) / 2, with e = y R / S the post-fit residual and H P+ H^T = S0 R / S
    under the learned R (S = S0 + R) - whether the run goes on it or on the told sigma: the estimate
    is the one a filter on the learned R would make, so that a told sigma can be judged against it
    (:func:`sigma_verdict`). Which ranges teach: :func:`teaches`, which takes none beyond ``noise_clip``
    sqrt(S); learned from the first range (``SIGMA_LEARNED``) every range teaches, its innovation
    clipped there first, so that an NLoS range or a gross outlier moves R by a bounded step, where
    its square would set R alone.

    Then how the anchor's innovations correlate from one range to the next: of consecutive inlying
    ones (within INLIER sqrt(S), normalised by it; NLoS excursions are not the ranges' scatter), the
    forgetting sums of u^2 and u u_prev, from CORRELATION_PRIOR pairs of no correlation
    (:func:`long_run_factor` reads them).
    """
    R = anchor["noise_beta"] / anchor["noise_alpha"]
    S = S0 + R
    bound = c["noise_clip"] * c["noise_clip"] * S
    y2 = min(y * y, bound)
    k = R / S
    forget = c["noise_forget"]
    anchor["noise_alpha"] = forget * anchor["noise_alpha"] + 0.5
    anchor["noise_beta"] = forget * anchor["noise_beta"] + 0.5 * (y2 * k * k + S0 * k)
    u = y / math.sqrt(S)
    if abs(u) > INLIER:
        anchor["noise_last"] = np.nan
        return
    if not math.isnan(anchor["noise_last"]):
        anchor["noise_c0"] = forget * anchor["noise_c0"] + u * u
        anchor["noise_c1"] = forget * anchor["noise_c1"] + u * anchor["noise_last"]
    anchor["noise_last"] = u


@kernel()
def long_run_factor(anchor):
    """The anchor's long-run range variance over its white one, (1 + rho) / (1 - rho), with rho the
    lag-one correlation of its inlying innovations (0 to RHO_MAX): errors that persist from range to
    range (multipath along a path, a slowly moving bias) do not average away as white ones do."""
    rho = min(max(anchor["noise_c1"] / anchor["noise_c0"], 0.0), RHO_MAX)
    return (1.0 + rho) / (1.0 - rho)


@kernel()
def pooled_sigma(anchors, long_run):
    """The anchors' learned range std, pooled (the geometric mean): white, or long-run (each white
    variance times its :func:`long_run_factor`)."""
    total = 0.0
    for a in range(anchors.shape[0]):
        v = anchors[a]["noise_beta"] / anchors[a]["noise_alpha"]
        if long_run:
            v *= long_run_factor(anchors[a])
        total += math.log(v)
    return math.exp(0.5 * total / anchors.shape[0])


@kernel()
def sigma_verdict(f, c, t, modes):
    """Whether the log has overruled the told sigma, after one more range: the run goes on as told
    while the anchors' learned std agrees with it - the white std no larger than ``sigma_band`` x
    told, and the long-run std no smaller than told / ``sigma_band_large`` (two one-sided tests, each
    on the reading the other failure cannot fake: persistent errors make the long-run std the larger,
    and a told sigma is only too large if even that is smaller; the second demands more, as a sigma
    told too large costs accuracy by degrees where one too small locks the gate out). Beyond, the run
    goes on the learned variances for good; where the told sigma was too small, the covariance built
    on it is scaled by (learned / told)^2, as a posterior fed by ranges scales with their variance."""
    st = f.state[0]
    band, sigma = c["sigma_band"], c["sigma"]
    white = pooled_sigma(f.anchors, False)
    if white > band * sigma:
        st["sigma_verdict"], st["t_sigma_verdict"], st["sigma_verdict_read"] = SIGMA_TOO_SMALL, t, white
        st["scaled_at_range"] = st["n_ranges"]
        k = (white / sigma) ** 2
        for i in range(f.P.shape[0]):
            for j in range(f.P.shape[1]):
                f.P[i, j] *= k
                if modes:
                    f.P_moving[i, j] *= k
                    f.P_steady[i, j] *= k
        return
    long_run = pooled_sigma(f.anchors, True)
    if long_run * c["sigma_band_large"] < sigma:
        st["sigma_verdict"], st["t_sigma_verdict"], st["sigma_verdict_read"] = SIGMA_TOO_LARGE, t, long_run


@kernel()
def fix_verdict(anchors, c, st, t):
    """Before the start, the epoch fixes' evidence on a told sigma too small (no innovations yet):
    once their RMS scale (:func:`fix_scale`) holds VERDICT_FIXES fixes, a scale beyond ``sigma_band``
    x told overrules it, and each anchor's learned variance starts there - twice the fixes' mean
    square RMS, n / (n - p) for four anchors in the plane (more anchors read it up to 1.4 x high:
    towards the safer, wider sigma). A told sigma too small starts a filter that believes it, and
    its gate then refuses the ranges that would show it."""
    if st["n_fix_rms"] < VERDICT_FIXES:
        return
    s2 = 2.0 * st["fix_rms2"]
    if s2 > (c["sigma_band"] * c["sigma"]) ** 2:
        st["sigma_verdict"], st["t_sigma_verdict"] = SIGMA_FIXES_TOO_SMALL, t
        st["sigma_verdict_read"] = math.sqrt(s2)
        for a in range(anchors.shape[0]):
            anchors[a]["noise_beta"] = anchors[a]["noise_alpha"] * s2


@kernel()
def watch(row, consistent, nis, used, c, index, f):
    """The divergence rule, on every range, used or gated (a lost filter gates everything away), with
    the R the policy chose: the filter is lost when most of the last ``divergence_window`` NIS lie
    above the bound while the ranges give a self-consistent fix, or when that many such fixes in a
    row disagree with the state, or when that many ranges in a row were not used - ranges too
    sparse for any epoch's fix (a drone's one range a second) leave the first two rules blind, and a
    filter that explains none of them is lost whatever the fixes say; as is one whose position
    variance passes ``LOST_VARIANCE``. Lost, it starts again from scratch, as at the beginning - a
    fix, and a heading from the next metres of motion: resetting only the position keeps a heading
    that may be half a turn off (a robot carried and turned), and a covariance that believes it.
    ``consistent``: whether the row's epoch fix is self-consistent (:func:`fix_scale` decides it)."""
    st = f.state[0]
    window, bound = c["divergence_window"], c["nis_bound"]
    # The last ``window`` NIS in a ring, with a running count of those above the bound.
    head = st["nis_head"]
    if st["nis_count"] == window and f.ring[head] > bound:
        st["nis_above"] -= 1
    f.ring[head] = nis
    if nis > bound:
        st["nis_above"] += 1
    st["nis_head"] = head + 1 if head + 1 < window else 0  # (a ring; no integer division per range)
    st["nis_count"] = min(st["nis_count"] + 1, window)
    # The second sign of a lost filter: self-consistent fixes that keep disagreeing with it. A
    # policy that down-weights (robust) keeps its NIS small however far off it is, and after a
    # burst of long ranges the ranges that would pull it back look impossibly short.
    # (An ambiguous fix says nothing against the state: its mirror image may be where the robot is.)
    if consistent and row[R_ENOUGH] < 2:
        far = _fix_distance2(f.x, f.P, index, row[R_FIX_X], row[R_FIX_Y], row[R_FIX_RMS]) > FIX_FAR_D2
        st["fix_far"] = st["fix_far"] + 1 if far else 0
        if not far:  # a sure fix where the state is: its side is the tag's
            st["side_open"] = False
    # Where the ranges are too sparse for an epoch's fix, the start's fix over the longer window is
    # the evidence that the ranges agree among themselves and so that the filter, not they, is off.
    agree = consistent or (row[R_ENOUGH] == 0 and _window_fix_agrees(row, c))
    nis_lost = st["nis_count"] == window and agree and st["nis_above"] / window >= c["divergence_fraction"]
    st["unused"] = 0 if used else st["unused"] + 1
    spread = f.P[index[I_X], index[I_X]] + f.P[index[I_Y], index[I_Y]]
    # (Ranges impossibly short in a row: no NLoS shortens a range, and firmware outliers come alone.)
    short_lost = st["short_run"] >= SHORT_RUN
    if nis_lost or short_lost or st["fix_far"] >= window or st["unused"] >= window or spread > LOST_VARIANCE:
        st["initialised"], st["have_start"], st["n_fixes"] = False, False, 0
        st["travelled"], st["turned"], st["dr_x"], st["dr_y"], st["n_align"] = 0.0, 0.0, 0.0, 0.0, 0
        st["t_wait"], st["t_moved"], st["side_open"] = np.nan, np.nan, True
        st["nis_count"], st["nis_head"], st["nis_above"], st["fix_far"], st["unused"] = 0, 0, 0, 0, 0
        st["short_run"] = 0


@kernel()
def offset_range(f, index, slot, c, t, y, S0, sigma2):
    """The range offset's part in one range's update: returns its ``OFFSET_*`` code; the update
    gives the offset no gain unless the code is ``OFFSET_MOVED``.

    A model's offset state (an antenna delay every range shares) starts closed: held at 0 with no
    variance, so that where ranges carry no offset the filter runs exactly as the model without it
    (estimating a state that is not there costs accuracy: 2 % on the simulator's nominal runs).
    While closed, the innovations of ranges that the settled filter (position variance below
    ``offset_settled``) finds inlying are summed per anchor (``f.anchors``). Once they span
    ``offset_span`` seconds (a start's first seconds are not yet settled, whatever P says), and
    OFFSET_MIN_ANCHORS anchors have OFFSET_MIN_RANGES each, the middle of those anchors' mean
    innovations is the offset's evidence: a delay lengthens every anchor's ranges, where NLoS and
    multipath lengthen some anchors' (the middle anchor, the one nearer zero of two, moves only
    when more than half do). Beyond ``offset_open`` sigma and 3 standard errors (the anchors'
    median), the state opens at that value with the prior's variance, after this range's update.
    Open, an outlying range (NIS against the nominal R above ``offset_outlier``) does not move it: a
    burst of NLoS ranges on some anchors is not a delay of all of them, and would outlive the burst
    in a state that barely walks.
    """
    o = index[I_OFFSET]
    if o < 0:
        return OFFSET_NONE
    st = f.state[0]
    outlier = y * y / (S0 + sigma2) > c["offset_outlier"]
    if st["offset_open"]:
        return OFFSET_HELD if outlier else OFFSET_MOVED
    P = f.P
    if outlier or P[index[I_X], index[I_X]] + P[index[I_Y], index[I_Y]] >= c["offset_settled"]:
        return OFFSET_CLOSED
    ev = f.anchors
    if math.isnan(st["offset_t0"]):  # a fresh start
        for a in range(ev.shape[0]):
            ev[a]["offset_n"], ev[a]["offset_sum"], ev[a]["offset_sumsq"] = 0.0, 0.0, 0.0
        st["offset_t0"] = t
    e = ev[slot]
    e["offset_n"] += 1.0
    e["offset_sum"] += y
    e["offset_sumsq"] += y * y
    if t - st["offset_t0"] < c["offset_span"]:
        return OFFSET_CLOSED
    value = _offset_evidence(ev, f.order, c["offset_open"] * math.sqrt(sigma2))
    if math.isnan(value):
        return OFFSET_CLOSED
    st["offset_open"], st["offset_value"] = True, value
    return OFFSET_OPENED


@kernel()
def _offset_evidence(ev, order, bound):
    """The offset the anchors' evidence shows (:func:`offset_range`), or NaN while it shows none."""
    # The offset's value is one anchor's mean innovation or 0, so while no anchor's mean comes near
    # the opening bound the offset stays closed whatever the standard errors: the usual case, told
    # without a division or square root per anchor (the margin is far wider than their rounding).
    k = 0
    near = False
    for a in range(ev.shape[0]):
        n = ev[a]["offset_n"]
        if n >= OFFSET_MIN_RANGES:
            k += 1
            near = near or abs(ev[a]["offset_sum"]) > (1.0 - 1e-9) * bound * n
    if k < OFFSET_MIN_ANCHORS or not near:
        return math.nan
    # Each anchor's mean and standard error into ``order``, sorted in place (a handful of anchors;
    # nothing is allocated per range).
    k = 0
    for a in range(ev.shape[0]):
        n = ev[a]["offset_n"]
        if n >= OFFSET_MIN_RANGES:
            mean = ev[a]["offset_sum"] / n
            order[k, 0], order[k, 1] = mean, math.sqrt(max(ev[a]["offset_sumsq"] / n - mean * mean, 0.0) / n)
            k += 1
    _sort_column(order, 0, k)
    _sort_column(order, 1, k)
    # The middle anchor, the one nearer zero where k is even: half the anchors long is not enough.
    lower, upper = order[(k - 1) // 2, 0], order[k // 2, 0]
    value = lower if lower > 0 else (upper if upper < 0 else 0.0)
    se = 0.5 * (order[(k - 1) // 2, 1] + order[k // 2, 1])  # the anchors' median standard error
    if abs(value) <= max(bound, 3.0 * se):
        return math.nan
    return value


@kernel()
def _median(a, col, n, order):
    """The median of ``a[:n, col]`` (as numpy's), sorted in ``order``'s first column: no allocation."""
    for i in range(n):
        order[i, 0] = a[i, col]
    _sort_column(order, 0, n)
    if n % 2:
        return order[n // 2, 0]
    return (order[n // 2 - 1, 0] + order[n // 2, 0]) / 2.0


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
def _known_range(row, events):
    """Whether a range row can be used: its anchor and tag known, its range finite (else counted)."""
    if row[R_SLOT] < 0 or row[R_TAG] < 0:
        events[0]["unknown_anchor"] += 1
        return False
    if not math.isfinite(row[R_RANGE]):
        events[0]["nonfinite_range"] += 1
        return False
    return True


def _run_chunk_signature(numba):
    t = numba.types
    f1, f2, f3, i1 = t.float64[::1], t.float64[:, ::1], t.float64[:, :, ::1], t.int64[::1]

    def records(dtype):
        return t.Array(numba.from_dtype(dtype), 1, "C")

    def named(cls, *members):
        return t.NamedTuple(members, cls)

    from localization.stages import Stages

    stages = named(Stages, t.UniTuple(t.FunctionType(stage_signature(numba)), N_STAGES), f2)
    return t.UniTuple(t.int64, 2)(
        named(Streams, f2, t.boolean, f2, t.boolean),
        named(Scene, f2, f2, f3, f3, f1, f2, f1),
        t.FunctionType(predict_signature(numba)),
        named(Model, f1, i1, f1, f1),
        stages,
        records(CONFIG_DTYPE),
        named(
            Filter, f1, f2, f1, records(STATE_DTYPE), records(ANCHOR_DTYPE), f1, records(EVENTS_DTYPE),
            f2, f2, f2, f1, f1, f2, f2, f1, f1, f1, f1, f2, f1, f2, f1,
        ),
        named(Outputs, f2, records(DIAG_DTYPE), f2, i1),
    )  # fmt: skip


# Compiled without numba's reference counting (``nrt=False``): the roles take their arrays bundled in
# tuples, and counting a reference for every array each role reads, with an atomic add and subtract,
# took 70 % of the loop's time (3x slower than the loop of separate arrays it replaced). The loop
# allocates nothing, so it needs no counting: its scratch space comes in with the filter.
@the_loop
@kernel(_run_chunk_signature, nrt=False)
def run_chunk(streams, scene, predict, model, stages, cfg, f, out):
    """Process the events of the two buffers in time order until one runs dry (and is not done).

    Ties go to odometry; each stream keeps its own (file) order, so a row stamped earlier than
    its predecessor is seen late and dropped, as online. Returns the (odometry, range) rows
    consumed; ``out.filled`` counts what the chunk gave.
    """
    i = j = 0
    odo, rng = streams.odo, streams.rng
    n_o, n_r = odo.shape[0], rng.shape[0]
    c, st = cfg[0], f.state[0]
    while True:
        if i < n_o and j < n_r:
            is_odo = odo[i, O_T] <= rng[j, R_T]
        elif i < n_o and streams.rng_done:
            is_odo = True
        elif j < n_r and streams.odo_done:
            is_odo = False
        else:
            break
        row = odo[i] if is_odo else rng[j]
        if is_odo:
            i += 1
        else:
            j += 1
        t, t_now = row[0], st["t_now"]
        if t < t_now:
            f.events[0]["time_backwards"] += 1
            continue
        dt = t - t_now if math.isfinite(t_now) else 0.0
        if is_odo:
            odometry_event(row, dt, predict, c, f, out)
        elif _known_range(row, f.events):
            consistent = fix_scale(row, c, st)
            if st["initialised"]:
                range_update(row, consistent, dt, scene, predict, model, stages, c, f, out)
            else:
                if consistent and c["learn_noise"] and st["sigma_verdict"] == SIGMA_TOLD:
                    fix_verdict(f.anchors, c, st, t)
                initiate(row, consistent, dt, scene, model, c, f, out)
    return i, j
