"""The EKF localiser: asynchronous scalar range updates fused with a motion model.

Events (odometry rows, range rows) are processed in time order. An odometry row at t reports the
wheel speeds over the interval that ends at t; between rows the last speeds are held. Each range is
one scalar update whose noise R the covariance policy decides. The engine is a small hand-written
EKF in filterpy's notation, Joseph form; ``tests/test_ekf.py`` checks it against filterpy's
``ExtendedKalmanFilter`` to 1e-9.

Faults are handled, counted in ``Result.events`` and never crash the run:

- a range from an anchor the recording does not know, or a non-finite range: skipped;
- an event older than the filter's time (time going backwards): skipped;
- a non-finite odometry row: skipped; the last valid speeds are held;
- an outage: the filter coasts on its motion model and its covariance grows;
- divergence (NIS above its chi^2 bound for most of the last updates): re-initialised from
  multilateration, and the time reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from data.errors import UserError
from data.recording import Recording
from localization.models import ConstantVelocity, DiffDrive, OdometryInput, range_model
from localization.multilateration import epoch_matrix, gauss_newton
from localization.policies import Chain, Context, Decision, make_policy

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


class EKF:
    """x, P with predict(x_pred, F, Q) and a scalar Joseph-form update."""

    def __init__(self, x: np.ndarray, P: np.ndarray):
        self.x = np.array(x, float)
        self.P = np.array(P, float)
        self._I = np.eye(len(self.x))

    def predict(self, x_pred: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
        self.x = x_pred
        self.P = F @ self.P @ F.T + Q

    def update(self, y: float, H: np.ndarray, R: float) -> tuple[float, np.ndarray]:
        """Scalar update with innovation ``y``; returns S and the gain K."""
        PHt = self.P @ H.T  # (n, 1)
        S = float((H @ PHt)[0, 0]) + R
        K = PHt / S
        self.x = self.x + K[:, 0] * y
        I_KH = self._I - K @ H
        P = I_KH @ self.P @ I_KH.T + (K * R) @ K.T
        self.P = 0.5 * (P + P.T)
        return S, K


class FilterpyEKF:
    """The same interface on filterpy's ``ExtendedKalmanFilter``: the reference the engine is tested
    and benchmarked against. The transition is nonlinear, so ``predict_x`` is replaced by the motion
    model's prediction; ``update`` is filterpy's own (Joseph form), with z as a column vector."""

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

    score: np.ndarray  # e_i >= 0 [m], NaN = no score
    residual: np.ndarray | None = None  # signed range - reconstruction [m]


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

    @property
    def position_cov(self) -> np.ndarray:
        return self.P[:, :2, :2]


def range_sigma(rec: Recording, config: Config | None = None) -> float:
    """The range std the filter assumes [m]: the config's, else the recording's ``range_variance``, else 5 cm."""
    cfg = config or Config()
    return max(cfg.sigma or float(np.sqrt(rec.meta.get("range_variance", 0.05**2))), 1e-3)


def choose_motion(rec: Recording, name: str = "auto", q_cv: float = 0.5):
    if name == "auto":
        name = "odometry" if rec.odometry is not None and len(rec.odometry) else "cv2d"
    if name == "odometry":
        if rec.odometry is None or len(rec.odometry) == 0:
            raise UserError("--motion odometry needs odometry.csv in the recording")
        return DiffDrive()
    if name == "cv2d":
        return ConstantVelocity(2, q_cv)
    if name == "cv3d":
        return ConstantVelocity(3, q_cv)
    raise UserError(f"unknown motion model '{name}' (known: {', '.join(MOTIONS)})")


def _odometry_inputs(rec: Recording) -> tuple[np.ndarray, list[OdometryInput | None]]:
    o = rec.odometry
    t = o.t
    out: list[OdometryInput | None] = []
    wheels = "v_right" in o
    for i in range(len(o)):
        if wheels:
            vals = (o.v_right[i], o.v_left[i], o.wheel_base[i])
            var_r = o.var_right[i] if "var_right" in o else 1e-4
            var_l = o.var_left[i] if "var_left" in o else 1e-4
            ok = np.all(np.isfinite((*vals, var_r, var_l))) and vals[2] > 0
            out.append(OdometryInput.from_wheels(*vals, var_r, var_l) if ok else None)
        else:
            var_v = o.var_v[i] if "var_v" in o else 1e-4
            var_w = o.var_omega[i] if "var_omega" in o else 1e-3
            vals = (o.v[i], o.omega[i], var_v, var_w)
            out.append(OdometryInput(*map(float, vals)) if np.all(np.isfinite(vals)) else None)
    return t, out


def _merge_streams(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Interleave two streams by time, each kept in its own (file) order; ties: ``a`` first.

    A row stamped earlier than its predecessor stays where it is, so the filter sees it late and
    drops it, as it would online - sorting would silently move it back in time.
    """
    out = np.empty(len(a) + len(b), np.int64)
    i = j = k = 0
    while i < len(a) and j < len(b):
        if a[i] <= b[j]:
            out[k] = i
            i += 1
        else:
            out[k] = len(a) + j
            j += 1
        k += 1
    out[k : k + len(a) - i] = np.arange(i, len(a))
    k += len(a) - i
    out[k:] = len(a) + np.arange(j, len(b))
    return out


def localize(
    rec: Recording,
    policy: str | Chain = "fixed",
    scores: RangeScores | None = None,
    config: Config | None = None,
    alpha_novelty: float = 1.0,
    alpha_residual: float = 1.0,
    engine: type = EKF,
) -> Result:
    """Run the EKF over a recording with a covariance policy; see the module docstring.

    ``engine`` is the filter class: ``EKF``, or ``FilterpyEKF`` for the reference computation.
    """
    cfg = config or Config()
    chain = policy if isinstance(policy, Chain) else make_policy(policy, alpha_novelty, alpha_residual)
    motion = choose_motion(rec, cfg.motion, cfg.q_cv)
    r = rec.ranges
    n_r = len(r)
    sigma = range_sigma(rec, cfg)
    source = chain.score_source
    if source == "novelty" and scores is None:
        raise UserError(f"policy '{chain.name}' needs novelty scores: pass --model")
    if source == "residual" and scores is None:
        from localization.multilateration import row_residual_scores

        known_rows = np.isin(r.anchor_id, rec.anchor_ids)
        res = np.full(n_r, np.nan)
        if known_rows.any():
            sub = np.flatnonzero(known_rows)
            res[sub] = row_residual_scores(
                r.t[sub],
                rec.anchor_index(r.anchor_id[sub]),
                r.range[sub],
                rec.anchor_positions,
                rec.tag_height,
                cfg.window,
            )
        scores = RangeScores(res)
    if chain.needs_truth and "bias" not in r:
        raise UserError("the oracle policy needs the truth: a recording with a 'bias' column (simulated)")
    true_bias = r.bias if "bias" in r else np.full(n_r, np.nan)
    score = scores.score if scores is not None else np.full(n_r, np.nan)
    residual = scores.residual if scores is not None and scores.residual is not None else np.full(n_r, np.nan)

    anchors = rec.anchor_positions
    known = np.isin(r.anchor_id, rec.anchor_ids)
    slot = np.full(n_r, -1)
    slot[known] = rec.anchor_index(r.anchor_id[known])
    tag_h = rec.tag_height

    # Causal multilateration fixes at every range row (latest range per anchor within the window).
    finite = known & np.isfinite(r.range)
    m = np.full((n_r, len(anchors)), np.nan)
    if finite.any():
        idx = np.flatnonzero(finite)
        m[idx] = epoch_matrix(r.t[idx], slot[idx], r.range[idx], len(anchors), cfg.window)
    enough = np.sum(np.isfinite(m), axis=1) >= 3
    fixes = np.full((n_r, 2), np.nan)
    fix_rms = np.full(n_r, np.nan)
    if enough.any():
        x0 = np.tile(anchors[:, :2].mean(axis=0), (int(enough.sum()), 1))
        fixes[enough], fix_rms[enough] = gauss_newton(anchors, m[enough], tag_h, x0)

    # Events in time order: (time, kind, index); kind 0 = odometry, 1 = range. Stable: file order wins ties.
    use_odo = isinstance(motion, DiffDrive)
    if use_odo:
        t_odo, inputs = _odometry_inputs(rec)
    else:
        t_odo, inputs = np.zeros(0), []
    times = np.concatenate([t_odo, r.t])
    kinds = np.concatenate([np.zeros(len(t_odo), np.int8), np.ones(n_r, np.int8)])
    index = np.concatenate([np.arange(len(t_odo)), np.arange(n_r)])
    order = _merge_streams(t_odo, r.t)

    nis_bound = float(chi2.ppf(0.99, df=1))
    ev = {
        "unknown_anchor": 0,
        "nonfinite_range": 0,
        "time_backwards": 0,
        "nonfinite_odometry": 0,
        "reinitialisations": [],
        "initialised_at": None,
    }
    diag: dict[str, list] = {k: [] for k in DIAGNOSTIC_COLUMNS}
    out_t, out_x, out_P = [], [], []

    ekf = None
    t_now = -np.inf
    u_last = OdometryInput(0.0, 0.0, 1e-4, 1e-3)
    # Pre-initialisation bookkeeping (odometry model): where the robot was first fixed, how far it went.
    start_fix, travelled, turned, t_first_fix = None, 0.0, 0.0, None
    recent_nis: list[float] = []

    def initial_P(var_heading: float, rms: float) -> np.ndarray:
        s2 = max(rms if np.isfinite(rms) else 0.0, 0.1) ** 2
        if use_odo:
            return np.diag([s2, s2, var_heading])
        P0 = np.eye(motion.dim) * s2
        P0[motion.dims :, motion.dims :] = np.eye(motion.dims) * 1.0
        return P0

    for e in order:
        t, kind, i = float(times[e]), int(kinds[e]), int(index[e])
        if t < t_now:
            ev["time_backwards"] += 1
            continue
        dt = t - t_now if np.isfinite(t_now) else 0.0
        if kind == 0:
            u = inputs[i]
            if u is None:
                ev["nonfinite_odometry"] += 1
                u = u_last
            if ekf is None:
                if start_fix is not None:
                    travelled += abs(u.v) * dt
                    turned += u.omega * dt
            else:
                x_pred, F, Q = motion.predict(ekf.x, u, dt)
                ekf.predict(x_pred, F, Q)
            u_last = u
            t_now = t
        else:
            if not known[i]:
                ev["unknown_anchor"] += 1
                continue
            if not np.isfinite(r.range[i]):
                ev["nonfinite_range"] += 1
                continue
            if ekf is None:
                if use_odo and dt > 0 and start_fix is not None:
                    travelled += abs(u_last.v) * dt
                    turned += u_last.omega * dt
                t_now = t
                if not enough[i]:
                    continue
                if start_fix is None:
                    start_fix, t_first_fix = fixes[i].copy(), t
                    if not use_odo:
                        x0 = np.zeros(motion.dim)
                        x0[:2] = fixes[i]
                        if motion.dims == 3:
                            x0[2] = tag_h
                        ekf = engine(x0, initial_P(0.0, fix_rms[i]))
                        ev["initialised_at"] = t
                    continue
                moved = travelled >= cfg.init_distance
                if moved or t - t_first_fix >= cfg.init_timeout:
                    d = fixes[i] - start_fix
                    # A constant turn's chord points along the mean heading: add half the turn.
                    heading = np.arctan2(d[1], d[0]) + 0.5 * turned if moved else 0.0
                    ekf = engine(
                        np.array([fixes[i][0], fixes[i][1], heading]),
                        initial_P(0.3**2 if moved else np.pi**2, fix_rms[i]),
                    )
                    ev["initialised_at"] = t
                continue
            if dt > 0:
                x_pred, F, Q = motion.predict(ekf.x, u_last if use_odo else None, dt)
                ekf.predict(x_pred, F, Q)
            t_now = t
            h, H = range_model(ekf.x, anchors[slot[i]], motion, tag_h)
            S0 = float((H @ ekf.P @ H.T)[0, 0])
            ctx = Context(
                float(r.range[i]),
                float(r.range[i] - h),
                S0,
                sigma**2,
                float(score[i]),
                float(residual[i]),
                float(true_bias[i]),
            )
            d = chain(ctx, Decision(sigma**2))
            y = ctx.y - d.bias
            S = S0 + d.R
            nis = y * y / S
            if d.use:
                ekf.update(y, H, d.R)
            # Divergence is judged on every range, used or gated (a lost filter gates everything away),
            # with the R the policy chose; the filter restarts only from a self-consistent fix.
            recent_nis.append(nis)
            if len(recent_nis) > cfg.divergence_window:
                recent_nis.pop(0)
            if (
                len(recent_nis) == cfg.divergence_window
                and enough[i]
                and fix_rms[i] < 3 * sigma
                and np.mean(np.array(recent_nis) > nis_bound) >= cfg.divergence_fraction
            ):
                x_new = ekf.x.copy()
                x_new[:2] = fixes[i]
                ekf = engine(x_new, initial_P(0.5**2, fix_rms[i]))
                ev["reinitialisations"].append(t)
                recent_nis.clear()
            for k, v in (
                ("t", t),
                ("anchor_id", int(r.anchor_id[i])),
                ("range", float(r.range[i])),
                ("predicted", h),
                ("innovation", y),
                ("S", S),
                ("nis", nis),
                ("R", d.R),
                ("score", float(score[i])),
                ("used", int(d.use)),
                ("bias_correction", d.bias),
                ("gate", d.gate),
            ):
                diag[k].append(v)
        if ekf is not None:
            out_t.append(t_now)
            out_x.append(ekf.x.copy())
            out_P.append(ekf.P.copy())
    if ekf is None:
        raise UserError(
            "the filter never initialised: no epoch had ranges from three anchors"
            + (" and enough motion" if use_odo else "")
        )
    x = np.array(out_x)
    pos = np.array([motion.position(xi, tag_h) for xi in x])
    heading = np.array([motion.heading(xi) for xi in x])
    diagnostics = {k: np.array(v) for k, v in diag.items()}
    return Result(np.array(out_t), x, np.array(out_P), pos, heading, motion.name, diagnostics, ev)
