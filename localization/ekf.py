"""The EKF localiser: asynchronous scalar range updates fused with a motion model.

Events (odometry rows, range rows) are processed in time order. An odometry row at t reports the
wheel speeds over the interval that ends at t; between rows the last speeds are held. Each range is
one scalar update whose noise R the covariance policy decides. The loop itself is compiled
(``localization.kernel``) and runs chunk by chunk, so a log streams through constant memory
(:class:`Localizer`); :func:`localize` runs a whole in-memory recording. ``tests/test_ekf.py``
checks it against filterpy's ``ExtendedKalmanFilter`` (:class:`FilterpyEKF`) to 1e-9.

Faults are handled, counted in ``Result.events`` and never crash the run:

- a range from an anchor the recording does not know, or a non-finite range: skipped;
- an event older than the filter's time (time going backwards): skipped;
- a non-finite odometry row: skipped; the last valid speeds are held;
- an outage: the filter coasts on its motion model and its covariance grows;
- divergence (NIS above its chi^2 bound for most of the last updates): re-initialised from
  multilateration, and the time reported.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from data.calibration import ScoreScale, calibrate, synthetic_biases
from data.errors import UserError
from data.recording import Recording, Table, anchor_slots
from localization import kernel as K
from localization.models import ConstantVelocity, DiffDrive
from localization.multilateration import epoch_matrix, gauss_newton, leave_one_out_residuals
from localization.policies import ORACLE_NEEDS_TRUTH, Chain, gate_reason, make_policy, oracle_truth

MOTIONS = ("auto", "odometry", "cv2d", "cv3d")
# What the filter records for every range (``Result.diagnostics``, ``diagnostics.csv``).
DIAGNOSTIC_COLUMNS = (
    "t",
    "anchor_id",
    "range",
    "predicted",
    "innovation",
    "S",
    "nis",
    "R",
    "score",
    "used",
    "bias_correction",
    "gate",
)


class FilterpyEKF:
    """filterpy's ``ExtendedKalmanFilter`` behind a predict/update interface: the reference the
    compiled loop is tested and benchmarked against. The transition is nonlinear, so ``predict_x``
    is replaced by the motion model's prediction; ``update`` is filterpy's own (Joseph form), with z
    as a column vector."""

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

    def update(self, y: float, H: np.ndarray, R: float) -> tuple[float, np.ndarray]:
        # filterpy forms y = z - Hx(x): hand it z = y + h with Hx returning h, i.e. z = y and Hx = 0.
        self.kf.update(np.array([[y]]), HJacobian=lambda x: H, Hx=lambda x: np.zeros((1, 1)), R=np.array([[R]]))
        return float(self.kf.S[0, 0]), self.kf.K


@dataclass
class RangeScores:
    """Per-range-row scores handed to the localiser (the small interface to any detector)."""

    score: np.ndarray  # the range's estimated error >= 0 [m] (the policy's R = sigma^2 + score^2), NaN = none


@dataclass
class Config:
    sigma: float | None = None  # range std [m]; default from meta range_variance, else 0.05
    motion: str = "auto"
    q_cv: float = 0.5  # constant-velocity acceleration noise [m^2/s^3]
    init_distance: float = 0.4  # odometry travel before the heading is initialised [m]
    init_timeout: float = 5.0  # initialise without heading after this long standing still [s]
    divergence_window: int = 30
    divergence_fraction: float = 0.8
    window: float = 0.5  # epoch window for multilateration fixes [s]


@dataclass
class Result:
    t: np.ndarray
    x: np.ndarray  # (n, dim)
    P: np.ndarray  # (n, dim, dim)
    position: np.ndarray  # (n, 3)
    heading: np.ndarray  # (n,)
    motion: str
    diagnostics: dict[str, np.ndarray]
    events: dict = field(default_factory=dict)
    kind: np.ndarray | None = None  # per state: 0 after an odometry prediction, 1 after a range update

    @property
    def position_cov(self) -> np.ndarray:
        return self.P[:, :2, :2]


def range_sigma(meta: dict, config: Config | None = None) -> float:
    """The range std the filter assumes [m]: the config's, else the recording's ``range_variance``, else 5 cm."""
    cfg = config or Config()
    return max(cfg.sigma or float(np.sqrt(meta.get("range_variance", 0.05**2))), 1e-3)


def choose_motion(name: str = "auto", has_odometry: bool = True, q_cv: float = 0.5) -> DiffDrive | ConstantVelocity:
    """The motion model by name; ``auto`` takes odometry when the recording has it."""
    if name == "auto":
        name = "odometry" if has_odometry else "cv2d"
    if name == "odometry":
        if not has_odometry:
            raise UserError("--motion odometry needs odometry.csv in the recording")
        return DiffDrive()
    if name == "cv2d":
        return ConstantVelocity(2, q_cv)
    if name == "cv3d":
        return ConstantVelocity(3, q_cv)
    raise UserError(f"unknown motion model '{name}' (known: {', '.join(MOTIONS)})")


def odometry_buffer(odo: Table) -> np.ndarray:
    """The compiled loop's odometry rows (see ``kernel``) from an odometry table, wheel or (v, omega) form."""
    n = len(odo)
    buf = np.zeros((n, K.N_ODO))
    buf[:, K.O_T] = odo.t
    if "v_right" in odo:
        vr, vl, b = odo.v_right, odo.v_left, odo.wheel_base
        var_r = odo.var_right if "var_right" in odo else np.full(n, 1e-4)
        var_l = odo.var_left if "var_left" in odo else np.full(n, 1e-4)
        with np.errstate(all="ignore"):
            # v = (vr + vl) / 2, omega = (vr - vl) / b; variances propagated through that linear map.
            v, w = 0.5 * (vr + vl), (vr - vl) / b
            cols = (v, w, 0.25 * (var_r + var_l), (var_r + var_l) / b**2, 0.5 * (var_r - var_l) / b)
        ok = np.all(np.isfinite(np.column_stack([vr, vl, b, var_r, var_l])), axis=1) & (b > 0)
    else:
        var_v = odo.var_v if "var_v" in odo else np.full(n, 1e-4)
        var_w = odo.var_omega if "var_omega" in odo else np.full(n, 1e-3)
        cols = (odo.v, odo.omega, var_v, var_w, np.zeros(n))
        ok = np.all(np.isfinite(np.column_stack(cols[:4])), axis=1)
    for k, c in zip((K.O_V, K.O_W, K.O_VAR_V, K.O_VAR_W, K.O_COV), cols, strict=True):
        buf[:, k] = c
    buf[:, K.O_OK] = ok
    return buf


# A function giving the novelty scores of a range table (the rows of a chunk, after the context rows).
Scorer = Callable[[Table], RangeScores]


class RangeContext:
    """Turns range tables, chunk after chunk, into the compiled loop's range rows.

    Everything per row is causal and looks back at most one row per anchor (the latest, if fresh):
    the multilateration fix, the ``residual`` score, and the detector's vectors. So a chunk is
    prepared exactly as in one pass over the whole log by prepending the last row of every anchor
    seen so far, and dropping those rows again afterwards.
    """

    def __init__(
        self,
        anchors: np.ndarray,
        anchor_ids: np.ndarray,
        tag_height: float,
        window: float,
        chain: Chain,
        scorer: Scorer | None = None,
    ):
        self.anchors = anchors
        self.anchor_ids = np.asarray(anchor_ids)
        self.tag_height = tag_height
        self.window = window
        self.chain = chain
        self.scorer = scorer
        self.tail: Table | None = None

    def buffer(self, chunk: Table, scores: RangeScores | None = None) -> np.ndarray:
        """Range rows for ``chunk``; ``scores`` (per row of the chunk) overrides the scorer."""
        n_tail = len(self.tail) if self.tail is not None else 0
        rows = chunk if not n_tail else _concat(self.tail, chunk)
        slot = anchor_slots(self.anchor_ids, rows.anchor_id)
        finite = (slot >= 0) & np.isfinite(rows.range)
        n = len(rows)
        m = np.full((n, len(self.anchors)), np.nan)
        idx = np.flatnonzero(finite)
        if len(idx):
            m[idx] = epoch_matrix(rows.t[idx], slot[idx], rows.range[idx], len(self.anchors), self.window)
        enough = np.sum(np.isfinite(m), axis=1) >= 3
        fixes = np.full((n, 2), np.nan)
        fix_rms = np.full(n, np.nan)
        if enough.any():
            x0 = np.tile(self.anchors[:, :2].mean(axis=0), (int(enough.sum()), 1))
            fixes[enough], fix_rms[enough] = gauss_newton(self.anchors, m[enough], self.tag_height, x0)
        score = np.full(n, np.nan)
        source = self.chain.score_source
        if scores is not None:
            score[n_tail:] = scores.score
        elif source == "residual" and enough.any():
            # The classical score: the leave-one-anchor-out residual of the row's own range.
            e = np.flatnonzero(enough)
            loo = leave_one_out_residuals(self.anchors, m[e], self.tag_height, fixes[e])
            score[e] = loo[np.arange(len(e)), slot[e]]
        elif source == "novelty":
            if self.scorer is None:
                raise UserError(f"policy '{self.chain.name}' needs novelty scores: pass --model")
            score = self.scorer(rows).score
        true_bias = oracle_truth(rows)
        if self.chain.needs_truth and not np.all(np.isfinite(true_bias[finite])):
            raise UserError(ORACLE_NEEDS_TRUTH)
        buf = np.empty((n, K.N_RNG))
        buf[:, K.R_T] = rows.t
        buf[:, K.R_SLOT] = slot
        buf[:, K.R_RANGE] = rows.range
        buf[:, K.R_SCORE] = score
        buf[:, K.R_TRUE_BIAS] = true_bias
        buf[:, K.R_FIX_X : K.R_FIX_Y + 1] = fixes
        buf[:, K.R_FIX_RMS] = fix_rms
        buf[:, K.R_ENOUGH] = enough
        # The next chunk's context: the last finite row of every anchor.
        last = [np.flatnonzero(finite & (slot == s)) for s in range(len(self.anchors))]
        keep = np.array(sorted(int(ix[-1]) for ix in last if len(ix)), np.int64)
        self.tail = rows.select(keep)
        return buf[n_tail:]


def _concat(a: Table, b: Table) -> Table:
    return Table(b.schema, {k: np.concatenate([a.columns[k], v]) for k, v in b.columns.items()})


@dataclass
class Chunk:
    """What one call of the compiled loop produced."""

    t: np.ndarray
    kind: np.ndarray  # the event behind each state: 0 odometry (a prediction), 1 range (an update)
    x: np.ndarray  # (n, dim)
    P: np.ndarray  # (n, dim, dim)
    diagnostics: dict[str, np.ndarray]


class Localizer:
    """The streaming filter: feed odometry and range buffers as they come, read states as they leave.

    Holds the filter's state between chunks; :meth:`run` merges the two streams in time order.
    """

    def __init__(
        self,
        anchors: np.ndarray,
        anchor_ids: np.ndarray,
        tag_height: float,
        motion: DiffDrive | ConstantVelocity,
        chain: Chain,
        sigma: float,
        config: Config | None = None,
    ):
        cfg = config or Config()
        self.anchors = np.ascontiguousarray(anchors, float)
        self.anchor_ids = np.asarray(anchor_ids)
        self.tag_height = float(tag_height)
        self.motion = motion
        if isinstance(motion, DiffDrive):
            self._motion_code = K.MOTION_ODOMETRY
            mp = (motion.k_d, motion.k_turn, motion.k_drift, motion.q_position, motion.q_heading, 0.0)
        else:
            self._motion_code = K.MOTION_CV2D if motion.dims == 2 else K.MOTION_CV3D
            mp = (0.0, 0.0, 0.0, 0.0, 0.0, motion.q)
        self._mp = np.array(mp, float)
        self._stages = chain.stages
        self._cfg = np.array(
            [
                cfg.init_distance,
                cfg.init_timeout,
                cfg.divergence_window,
                cfg.divergence_fraction,
                float(chi2.ppf(0.99, df=1)),
                sigma,
            ]
        )
        self.x = np.zeros(motion.dim)
        self.P = np.zeros((motion.dim, motion.dim))
        self._state = K.new_state()
        self._ring = np.zeros(cfg.divergence_window)
        self._ev = np.zeros(K.N_EVENTS, np.int64)
        self.reinitialisations: list[float] = []

    @property
    def initialised_at(self) -> float | None:
        t = self._state[K.S_INITIALISED_AT]
        return None if np.isnan(t) else float(t)

    def require_initialised(self) -> None:
        """Raise the user's error if the run ended before the filter could start."""
        if self.initialised_at is None:
            raise UserError(
                "the filter never initialised: no epoch had ranges from three anchors"
                + (" and enough motion" if isinstance(self.motion, DiffDrive) else "")
            )

    @property
    def events(self) -> dict:
        ev = self._ev
        return {
            "unknown_anchor": int(ev[K.E_UNKNOWN]),
            "nonfinite_range": int(ev[K.E_NONFINITE_RANGE]),
            "time_backwards": int(ev[K.E_BACKWARDS]),
            "nonfinite_odometry": int(ev[K.E_NONFINITE_ODO]),
            "reinitialisations": list(self.reinitialisations),
            "initialised_at": self.initialised_at,
        }

    def run(self, odometry: Iterable[np.ndarray], ranges: Iterable[np.ndarray]) -> Iterator[Chunk]:
        """Merge two streams of buffers (see ``kernel``) and yield the filter's output chunk by chunk."""
        odo_it, rng_it = iter(odometry), iter(ranges)
        odo, rng = np.zeros((0, K.N_ODO)), np.zeros((0, K.N_RNG))
        odo_done = rng_done = False
        dim = self.motion.dim
        while True:
            # Refill whichever buffer ran dry; a stream is done when its iterator is exhausted.
            if len(odo) == 0 and not odo_done:
                odo, odo_done = _next_buffer(odo_it, odo)
                continue
            if len(rng) == 0 and not rng_done:
                rng, rng_done = _next_buffer(rng_it, rng)
                continue
            n_events = len(odo) + len(rng)
            out = np.empty((n_events, 2 + dim + dim * dim))
            diag = np.empty((len(rng), K.N_DIAG))
            reinit = np.empty(len(rng))
            i, j, n_out, n_diag, n_reinit = K.run_chunk(
                odo, odo_done, rng, rng_done, self.anchors, self.tag_height, self._motion_code, self._mp,
                self._stages, self._cfg, self.x, self.P, self._state, self._ring, self._ev, out, diag, reinit,
            )  # fmt: skip
            self.reinitialisations += reinit[:n_reinit].tolist()
            odo, rng = odo[i:], rng[j:]
            if n_out or n_diag:
                yield self._chunk(out[:n_out], diag[:n_diag])
            if odo_done and rng_done and len(odo) == 0 and len(rng) == 0:
                return

    def _chunk(self, out: np.ndarray, diag: np.ndarray) -> Chunk:
        dim = self.motion.dim
        gated = diag[:, K.D_USED] == 0
        gate = np.full(len(diag), "", dtype=object)
        for k in np.flatnonzero(gated):
            gate[k] = gate_reason(diag[k, K.D_GATE_NIS], diag[k, K.D_GATE_THR])
        d = {
            "t": diag[:, K.D_T],
            "anchor_id": self.anchor_ids[diag[:, K.D_SLOT].astype(np.int64)],
            "range": diag[:, K.D_RANGE],
            "predicted": diag[:, K.D_PRED],
            "innovation": diag[:, K.D_INNOV],
            "S": diag[:, K.D_S],
            "nis": diag[:, K.D_NIS],
            "R": diag[:, K.D_R],
            "score": diag[:, K.D_SCORE],
            "used": diag[:, K.D_USED].astype(np.int64),
            "bias_correction": diag[:, K.D_BIAS],
            "gate": gate.astype(str),
        }
        return Chunk(
            out[:, 0], out[:, 1].astype(np.int8), out[:, 2 : 2 + dim], out[:, 2 + dim :].reshape(-1, dim, dim), d
        )


def _next_buffer(it: Iterator[np.ndarray], empty: np.ndarray) -> tuple[np.ndarray, bool]:
    """The next buffer of a stream (contiguous for the compiled loop), or an empty one and True at its end."""
    buf = next(it, None)
    return (empty[:0], True) if buf is None else (np.ascontiguousarray(buf), False)


def range_residual_scores(rec: Recording, window: float = 0.5) -> np.ndarray:
    """The ``residual`` policy's score of every range row: its leave-one-anchor-out residual."""
    ctx = RangeContext(rec.anchor_positions, rec.anchor_ids, rec.tag_height, window, make_policy("residual"))
    return ctx.buffer(rec.ranges)[:, K.R_SCORE]


# Share of a nominal recording's ranges given a synthetic bias to calibrate the residual policy:
# the share of anchor entries the detector's training corruption hits (0.65 of the vectors, on
# average 2.5 of 4 anchors in each), so both score policies are calibrated on the same mix.
RESIDUAL_CALIBRATION_SHARE = 0.4


def residual_calibration(nominal: Recording, window: float = 0.5, seed: int = 0) -> ScoreScale:
    """The ``residual`` policy's score scale, fitted on a nominal recording by the rule of
    :func:`data.calibration.calibrate`: q95 of its clean scores, and the slope of known synthetic
    biases on the excess scores of the same recording with those biases added."""
    clean = range_residual_scores(nominal, window)
    bias = synthetic_biases(np.random.default_rng(seed), len(nominal.ranges), RESIDUAL_CALIBRATION_SHARE)
    biased = replace(nominal, ranges=nominal.ranges.with_columns(range=nominal.ranges.range + bias))
    return calibrate(clean, range_residual_scores(biased, window), bias)


def localize(
    rec: Recording,
    policy: str | Chain = "fixed",
    scores: RangeScores | None = None,
    config: Config | None = None,
    residual_scale: ScoreScale | None = None,
) -> Result:
    """Run the EKF over an in-memory recording with a covariance policy; see the module docstring.

    The novelty policies read ``scores`` (one per range row); ``residual`` computes its own.
    """
    cfg = config or Config()
    chain = policy if isinstance(policy, Chain) else make_policy(policy, residual_scale)
    has_odo = rec.odometry is not None and len(rec.odometry) > 0
    motion = choose_motion(cfg.motion, has_odo, cfg.q_cv)
    ctx = RangeContext(rec.anchor_positions, rec.anchor_ids, rec.tag_height, cfg.window, chain)
    rng = ctx.buffer(rec.ranges, scores if chain.score_source == "novelty" else None)
    odo = [odometry_buffer(rec.odometry)] if isinstance(motion, DiffDrive) else []
    sigma = range_sigma(rec.meta, cfg)
    loc = Localizer(rec.anchor_positions, rec.anchor_ids, rec.tag_height, motion, chain, sigma, cfg)
    chunks = list(loc.run(odo, [rng]))
    loc.require_initialised()
    dim = motion.dim
    t = np.concatenate([c.t for c in chunks])
    x = np.concatenate([c.x for c in chunks]).reshape(-1, dim)
    P = np.concatenate([c.P for c in chunks]).reshape(-1, dim, dim)
    kind = np.concatenate([c.kind for c in chunks])
    diagnostics = {k: np.concatenate([c.diagnostics[k] for c in chunks]) for k in DIAGNOSTIC_COLUMNS}
    return Result(
        t, x, P, motion.position(x, rec.tag_height), motion.heading(x), motion.name, diagnostics, loc.events, kind
    )
