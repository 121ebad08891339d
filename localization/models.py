"""Motion models (state transition + process noise) and the UWB range measurement model.

Notation follows filterpy: state ``x``, covariance ``P``, Jacobian ``F`` of the transition,
process noise ``Q``, measurement Jacobian ``H``.

A motion model is one object (:class:`MotionModel`) that says everything the filter needs of it:
its state size, where position and heading sit in the state, its compiled prediction and the
parameters that prediction reads, the variances of its other states at a start, and its numpy
prediction (the reference the compiled one is tested against, and filterpy's replay runs). The
filter and every caller ask the object; a new model is a new class and one line in ``MOTIONS``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from data.plugins import Registry
from localization.jit import Kernel, kernel


def predict_signature(numba):
    """The compiled prediction every model provides: predict(x, P, u, dt, params) moves x and P in
    place. u is the odometry input held at that time: v, omega, var_v, var_omega, cov_v_omega (see
    ``OdometryInput``); models that read no odometry ignore it. The filter loop calls it through this
    signature (a numba first-class function), so one compiled loop serves every model."""
    t = numba.types
    return t.void(t.float64[::1], t.float64[:, ::1], t.float64[::1], t.float64, t.float64[::1])


@dataclass(frozen=True)
class OdometryInput:
    """Wheel odometry over one interval: mean forward speed v, turn rate omega, and their variances."""

    v: float
    omega: float
    var_v: float
    var_omega: float
    cov_v_omega: float = 0.0

    def vector(self) -> np.ndarray:
        """The compiled prediction's ``u``."""
        return np.array([self.v, self.omega, self.var_v, self.var_omega, self.cov_v_omega])


@dataclass(frozen=True)
class StateIndex:
    """Where the filter finds position and heading in a state; -1 = not a state of this model
    (``z``: the tag's fixed height; ``heading``: no heading state, so none to initialise;
    ``offset``: no range offset, i.e. ranges taken as unbiased)."""

    x: int = 0
    y: int = 1
    z: int = -1
    heading: int = -1
    offset: int = -1  # a constant offset every range shares (an uncalibrated antenna delay) [m]

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z, self.heading, self.offset], np.int64)


NOISE_NONE, NOISE_SCALED, NOISE_OTHER = 0.0, 1.0, 2.0  # (MotionModel.noise_roles)


class MotionModel:
    """The contract of a motion model; subclasses set the attributes and the two predictions.

    Attributes
    ----------
    name : str
        What ``--motion`` calls it, and what the run reports.
    dim : int
        State size.
    index : StateIndex
        Where position (and heading, if any) sit in the state.
    uses_odometry : bool
        Whether it is driven by odometry rows (the filter then feeds them, and the recording needs them).
    heading_from_fixes : bool
        A heading state that no odometry drives: a start takes it from the chord the fixes travel.
    compiled : Kernel of ``predict_signature``
        The prediction the filter loop runs (``localization.jit``: compiled, or as plain Python).
    """

    name: str
    dim: int
    index: StateIndex
    uses_odometry: bool = False
    heading_from_fixes: bool = False  # a heading state no odometry drives: its start is the fixes' chord
    # The attributes that hold the process noise :meth:`noise_roles` calls ``NOISE_SCALED``.
    noise_attributes: tuple[str, ...] = ()
    compiled: Kernel

    def params(self) -> np.ndarray:
        """The float parameters ``compiled`` reads."""
        raise NotImplementedError

    def noise_roles(self) -> np.ndarray:
        """What each of :meth:`params` is to the process noise's steady mode (``Config.q_modes``):
        ``NOISE_SCALED``, a process noise intensity the mode scales; ``NOISE_OTHER``, another
        noise (the range offset's walk), left as it is; ``NOISE_NONE``, no noise (a dimension). A model
        without a scaled entry (the odometry models: their noise is the odometry's) has no modes."""
        return np.full(len(self.params()), NOISE_NONE)

    def scaled_noise(self, factor: float) -> MotionModel:
        """The same model with its scaled process noise (``NOISE_SCALED``) times ``factor``: the
        steady mode of ``Config.q_modes``, for the numpy reference (``localization.reference``)."""
        out = copy.copy(self)
        for name in self.noise_attributes:
            setattr(out, name, factor * getattr(self, name))
        return out

    def initial_variances(self) -> np.ndarray:
        """Variances (dim,) of a fresh start for the states that are neither position nor heading
        (those come from the fix and from how the heading was found)."""
        return np.zeros(self.dim)

    def predict(self, x: np.ndarray, u: OdometryInput | None, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (x_pred, F, Q) for moving ``dt`` seconds with input ``u``, in numpy."""
        raise NotImplementedError

    def reflection(self, point: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The state's mirror image across the vertical plane through the line at ``point`` along the
        unit ``direction`` in (x, y), as x' = J x + b: the position reflected, a heading theta turned
        to 2 phi - theta (phi the line's angle), and what :meth:`reflected_vectors` and
        :meth:`reflected_rates` name; height, range offset and calibration stay. The twin hypothesis
        of anchors near a line (``kernel.side_evidence``)."""
        c, (ux, uy) = np.asarray(point, float), direction
        R = np.array([[ux * ux - uy * uy, 2 * ux * uy], [2 * ux * uy, uy * uy - ux * ux]])
        J, b = np.eye(self.dim), np.zeros(self.dim)
        for i, j in [(self.index.x, self.index.y), *self.reflected_vectors()]:
            J[np.ix_([i, j], [i, j])] = R
        b[[self.index.x, self.index.y]] = c - R @ c
        for k in [self.index.heading] if self.index.heading >= 0 else []:
            J[k, k], b[k] = -1.0, 2.0 * np.arctan2(uy, ux)
        for k in self.reflected_rates():
            J[k, k] = -1.0
        return J, b

    def reflected_vectors(self) -> list[tuple[int, int]]:
        """Pairs of states that are an (x, y) vector beside the position (a velocity)."""
        return []

    def reflected_rates(self) -> list[int]:
        """States that change sign in a mirror image (a turn rate)."""
        return []

    def named_states(self) -> dict[str, int]:
        """The states beyond position, velocity and heading, by what a run reports them as."""
        return {"range offset [m]": self.index.offset} if self.index.offset >= 0 else {}

    def position(self, x: np.ndarray, tag_height: float) -> np.ndarray:
        """The tag's 3-D position of a state (dim,) or of states (n, dim)."""
        x = np.asarray(x)
        i = self.index
        z = x[..., i.z] if i.z >= 0 else np.full(x.shape[:-1], tag_height)
        return np.stack([x[..., i.x], x[..., i.y], z], axis=-1)

    def heading(self, x: np.ndarray) -> np.ndarray:
        """The heading of a state (dim,) or of states (n, dim); NaN for a model without one."""
        x = np.asarray(x)
        if self.index.heading < 0:
            return np.full(x.shape[:-1], np.nan)
        return np.array(x[..., self.index.heading])


@kernel(predict_signature)
def _predict_odometry(x, P, u, dt, mp):
    # The state's size as a constant of the code (3, or 4 with a range offset): fixed loops unroll.
    if x.shape[0] == 3:
        _odometry_step(x, P, u, dt, mp, 3)
    else:
        _odometry_step(x, P, u, dt, mp, 4)


@kernel(inline=True)
def _odometry_step(x, P, u, dt, mp, n):
    # DiffDrive.predict written out so that nothing is allocated: F = I except F[0, 2] = a,
    # F[1, 2] = b, so F P F^T is two row updates then two column updates, in place; Q = G cov_u G^T.
    # A range offset (n = 4) walks with mp[5] [m^2/s].
    v, w = u[0], u[1]
    th = x[2] + 0.5 * w * dt
    c, s = math.cos(th), math.sin(th)
    d = v * dt
    turn = w * dt
    a, b = -d * s, d * c
    for j in range(n):
        P[0, j] += a * P[2, j]
        P[1, j] += b * P[2, j]
    for i in range(n):
        P[i, 0] += a * P[i, 2]
        P[i, 1] += b * P[i, 2]
    _add_odometry_noise(P, u, dt, d, turn, c, s, mp)
    if n > 3:
        P[3, 3] += mp[5] * dt
    x[0] += d * c
    x[1] += d * s
    x[2] += turn


@kernel(inline=True)
def _add_odometry_noise(P, u, dt, d, turn, c, s, mp):
    # Q = G cov_u G^T + the random walks, added to the (x, y, theta) block; cov_u is the row's
    # wheel-speed (co)variances plus the parts that grow with the distance d and the turn.
    var_v, var_w, cov_vw = u[2], u[3], u[4]
    var_d = var_v * (dt * dt) + mp[0] * abs(d)
    var_turn = var_w * (dt * dt) + mp[1] * abs(turn) + mp[2] * abs(d)
    cov = cov_vw * (dt * dt)
    # Rows of G = d f / d (distance, turn): (c, -d s / 2), (s, d c / 2), (0, 1).
    g00, g01, g10, g11 = c, -0.5 * d * s, s, 0.5 * d * c
    q0 = (var_d * g00 + cov * g01, cov * g00 + var_turn * g01)  # cov_u @ G[0]
    q1 = (var_d * g10 + cov * g11, cov * g10 + var_turn * g11)  # cov_u @ G[1]
    P[0, 0] += g00 * q0[0] + g01 * q0[1] + mp[3] * dt
    P[1, 1] += g10 * q1[0] + g11 * q1[1] + mp[3] * dt
    P[2, 2] += var_turn + mp[4] * dt
    q01 = g00 * q1[0] + g01 * q1[1]
    P[0, 1] += q01
    P[1, 0] += q01
    P[0, 2] += q0[1]
    P[2, 0] += q0[1]
    P[1, 2] += q1[1]
    P[2, 1] += q1[1]


@kernel(predict_signature)
def _predict_odometry_calibrated(x, P, u, dt, mp):
    # The state's size as a constant of the code (5, or 6 with a range offset at 3).
    if x.shape[0] == 5:
        _calibrated_step(x, P, u, dt, mp, 5)
    else:
        _calibrated_step(x, P, u, dt, mp, 6)


@kernel(inline=True)
def _calibrated_step(x, P, u, dt, mp, n):
    # CalibratedDiffDrive.predict, in place as _predict_odometry: the turn is
    # turn (1 + e) + kappa d with kappa, e the last two states, so F = I plus
    # rows 0, 1: a (e2 + d/2 ek + turn/2 ee) and b (...), row 2: d ek + turn ee (k, e = n - 2, n - 1).
    v, w = u[0], u[1]
    k, e = n - 2, n - 1
    d = v * dt
    turn = w * dt
    dth = turn * (1.0 + x[e]) + x[k] * d
    th = x[2] + 0.5 * dth
    c, s = math.cos(th), math.sin(th)
    a, b = -d * s, d * c
    hd, ht = 0.5 * d, 0.5 * turn
    for j in range(n):
        r = P[2, j] + hd * P[k, j] + ht * P[e, j]
        P[0, j] += a * r
        P[1, j] += b * r
        P[2, j] += d * P[k, j] + turn * P[e, j]
    for i in range(n):
        r = P[i, 2] + hd * P[i, k] + ht * P[i, e]
        P[i, 0] += a * r
        P[i, 1] += b * r
        P[i, 2] += d * P[i, k] + turn * P[i, e]
    _add_odometry_noise(P, u, dt, d, turn, c, s, mp)
    if n > 5:
        P[3, 3] += mp[5] * dt
    P[k, k] += mp[6] * dt
    P[e, e] += mp[7] * dt
    x[0] += d * c
    x[1] += d * s
    x[2] += dth


class DiffDrive(MotionModel):
    """State [x, y, theta]; a differential-drive robot moved by wheel odometry (midpoint integration).

    Process noise has two parts. The wheel-speed variances of the row, propagated through the
    Jacobian G of the motion with respect to (v, omega). And errors that grow with the motion itself
    rather than with time - wheel-radius and wheel-base calibration, slip - modelled as in
    Thrun et al.'s odometry model: a travelled distance d adds ``k_d |d|`` [m^2] to its variance,
    and a heading change dtheta adds ``k_turn |dtheta| + k_drift |d|`` [rad^2]. Being proportional to
    the motion, this part does not depend on the odometry rate.
    """

    uses_odometry = True
    compiled = staticmethod(_predict_odometry)

    def __init__(
        self,
        k_d: float = 2e-4,
        k_turn: float = 2e-3,
        k_drift: float = 2e-4,
        q_position: float = 1e-4,
        q_heading: float = 1e-6,
        offset: bool = False,
    ):
        # ``offset``: a fourth state, the range offset all anchors share (see ``RANGE_OFFSET``).
        self.offset = offset
        self.dim = 4 if offset else 3
        self.name = "odometry+offset" if offset else "odometry"
        self.index = StateIndex(x=0, y=1, heading=2, offset=3 if offset else -1)
        self.k_d = k_d
        self.k_turn = k_turn
        self.k_drift = k_drift
        # A slow random walk [m^2/s, rad^2/s] for what neither part models - a range bias that stays
        # for seconds, an antenna-delay offset - so that P never claims more than the ranges can give.
        self.q_position = q_position
        self.q_heading = q_heading

    def params(self) -> np.ndarray:
        return np.array([self.k_d, self.k_turn, self.k_drift, self.q_position, self.q_heading, RANGE_OFFSET.q])

    def initial_variances(self) -> np.ndarray:
        return np.r_[np.zeros(3), [0.0] * self.offset]  # the offset closed (kernel.offset_range)

    def predict(self, x: np.ndarray, u: OdometryInput, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th = x[2] + 0.5 * u.omega * dt
        c, s = np.cos(th), np.sin(th)
        d = u.v * dt
        turn = u.omega * dt
        x_new = np.array([x[0] + d * c, x[1] + d * s, x[2] + turn, *x[3:]])
        F = np.eye(self.dim)
        F[:3, :3] = [[1.0, 0.0, -d * s], [0.0, 1.0, d * c], [0.0, 0.0, 1.0]]
        return x_new, F, self._noise(u, dt, d, turn, c, s)

    def _noise(self, u: OdometryInput, dt: float, d: float, turn: float, c: float, s: float) -> np.ndarray:
        """Q of a step of distance ``d`` and ``turn`` at midpoint heading cos/sin ``c``, ``s``: the
        noise of the distance and turn through G, and the random walks (see the class docstring)."""
        # G = d f / d (d, dtheta): the noise of the step's distance and turn.
        G = np.zeros((self.dim, 2))
        G[:3] = [[c, -0.5 * d * s], [s, 0.5 * d * c], [0.0, 1.0]]
        var_d = u.var_v * dt**2 + self.k_d * abs(d)
        var_turn = u.var_omega * dt**2 + self.k_turn * abs(turn) + self.k_drift * abs(d)
        cov_u = np.array([[var_d, u.cov_v_omega * dt**2], [u.cov_v_omega * dt**2, var_turn]])
        walk = np.zeros(self.dim)
        walk[: 3 + self.offset] = [self.q_position, self.q_position, self.q_heading] + [RANGE_OFFSET.q] * self.offset
        return G @ cov_u @ G.T + np.diag(walk) * dt


class CalibratedDiffDrive(DiffDrive):
    """DiffDrive that also estimates the odometry's calibration: state [x, y, theta, (offset),
    kappa, e]. The turn over a step is ``turn (1 + e) + kappa d``: ``kappa`` [rad/m] the heading the
    wheels gain per metre driven when their radii differ (a wheel-radius ratio 1 + r on a wheel
    base b gives kappa = r / b), ``e`` the turn's scale error (a wrong wheel base).

    DiffDrive takes these errors as noise that grows with the motion (``k_turn``, ``k_drift``), so
    when they are systematic its heading lags behind by a steady bias; as states, ranges estimate
    them and the bias goes. The priors (``sd_kappa``, ``sd_scale``) are the simulator's odometry:
    wheel radii 1 % apart on a 0.3 m wheel base (kappa sd 0.047 rad/m), a wheel base 2 % off.
    Both states start from zero at every (re)start.
    """

    compiled = staticmethod(_predict_odometry_calibrated)

    def __init__(
        self,
        sd_kappa: float = 0.05,
        sd_scale: float = 0.02,
        q_kappa: float = 1e-7,
        q_scale: float = 1e-7,
        offset: bool = False,
        **noise: float,
    ):
        super().__init__(offset=offset, **noise)
        self.dim += 2
        self.name = "odometry+calib+offset" if offset else "odometry+calib"
        self.kappa = self.dim - 2  # and the turn scale error at kappa + 1
        self.sd_kappa, self.sd_scale = sd_kappa, sd_scale
        # Random walks [(rad/m)^2/s, 1/s]: calibration that changes slowly (load, tyre wear).
        self.q_kappa, self.q_scale = q_kappa, q_scale

    def params(self) -> np.ndarray:
        return np.r_[super().params(), self.q_kappa, self.q_scale]

    def named_states(self) -> dict[str, int]:
        return {**super().named_states(), "kappa [rad/m]": self.kappa, "turn scale error": self.kappa + 1}

    def initial_variances(self) -> np.ndarray:
        return np.r_[super().initial_variances(), self.sd_kappa**2, self.sd_scale**2]

    def predict(self, x: np.ndarray, u: OdometryInput, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k, e = self.kappa, self.kappa + 1
        d = u.v * dt
        turn = u.omega * dt
        dth = turn * (1.0 + x[e]) + x[k] * d
        th = x[2] + 0.5 * dth
        c, s = np.cos(th), np.sin(th)
        x_new = np.array(x, float)
        x_new[:3] = [x[0] + d * c, x[1] + d * s, x[2] + dth]
        F = np.eye(self.dim)
        # d(x, y)/d(theta, kappa, e) through the midpoint heading; d theta/d(kappa, e) = (d, turn).
        for row, g in ((0, -d * s), (1, d * c)):
            F[row, [2, k, e]] = g * np.array([1.0, 0.5 * d, 0.5 * turn])
        F[2, [k, e]] = [d, turn]
        Q = self._noise(u, dt, d, turn, c, s)
        Q[k, k] += self.q_kappa * dt
        Q[e, e] += self.q_scale * dt
        return x_new, F, Q


# The speed spread a model without odometry expects of a moving tag [m/s per axis]: its velocity's
# stationary spread (the velocity's correlation time follows from it and q) and a start's prior.
SPEED_SD = 1.0


@kernel(inline=True)
def correlation_time(q, speed_var):
    """The velocity's correlation time tau [s] whose stationary variance q tau / 2 is ``speed_var``
    (infinite, a constant velocity, where there is no process noise)."""
    return 2.0 * speed_var / q if q > 0.0 else math.inf


@kernel(inline=True)
def velocity_decay(dt, tau):
    """One axis of an integrated Ornstein-Uhlenbeck velocity (dv = -v/tau dt + dW, white acceleration
    of intensity q) over ``dt``: the position's gain on the velocity g = tau (1 - e^(-dt/tau)), the
    velocity's decay d = e^(-dt/tau), and the process noise per unit q, (Q_pp, Q_pv, Q_vv). For dt <<
    tau it is the constant velocity's (dt, 1, dt^3/3, dt^2/2, dt), and tau = inf is that exactly;
    over a gap of many tau the prediction travels tau v, not dt v."""
    x = dt / tau
    d = math.exp(-x)
    if x < 1e-2:  # the closed forms cancel to their leading terms here: their series
        g = dt * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0 - x / 120.0))))
        qpp = dt * dt * dt * (1.0 / 3.0 - x * (0.25 - x * (7.0 / 60.0 - x / 24.0)))
        qvv = dt * (1.0 - x * (1.0 - x * (2.0 / 3.0 - x * (1.0 / 3.0 - x * 2.0 / 15.0))))
    else:
        a = 1.0 - d
        g = tau * a
        qpp = tau * tau * tau * (x - 2.0 * a + 0.5 * (1.0 - d * d))
        qvv = 0.5 * tau * (1.0 - d * d)
    return g, d, qpp, 0.5 * g * g, qvv


def decay_blocks(dt: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_decay` as one axis's (F, Q per unit q), 2 x 2 over (position, velocity)."""
    g, d, qpp, qpv, qvv = velocity_decay.py_func(dt, tau)
    return np.array([[1.0, g], [0.0, d]]), np.array([[qpp, qpv], [qpv, qvv]])


@kernel(predict_signature)
def _predict_cv(x, P, u, dt, mp):
    # ConstantVelocity.predict without allocations: F = I but g at (i, n + i) and d at (n + i, n + i)
    # (velocity_decay), so F x and F P F^T are row then column updates in place.
    n = int(mp[1])  # position dimensions; a state beyond 2n is the range offset (random walk mp[2])
    q = mp[0]
    m = x.shape[0]
    g, d, qpp, qpv, qvv = velocity_decay(dt, correlation_time(q, mp[3]))
    for i in range(n):
        x[i] += g * x[n + i]
        x[n + i] *= d
        for j in range(m):
            P[i, j] += g * P[n + i, j]
            P[n + i, j] *= d
    for i in range(n):
        for r in range(m):
            P[r, i] += g * P[r, n + i]
            P[r, n + i] *= d
    jitter = 1e-9 * max(dt, 1e-3)
    for i in range(n):
        P[i, i] += q * qpp + jitter
        P[i, n + i] += q * qpv
        P[n + i, i] += q * qpv
        P[n + i, n + i] += q * qvv + jitter
    if m > 2 * n:
        P[2 * n, 2 * n] += mp[2] * dt


class ConstantVelocity(MotionModel):
    """State [x, y, vx, vy] (2-D) or [x, y, z, vx, vy, vz] (3-D); white-noise acceleration q [m^2/s^3]
    on a velocity that forgets itself over tau = 2 ``speed_sd``^2 / q seconds (:func:`velocity_decay`,
    :func:`correlation_time`: 4 s at q = 0.5): the speed spread is the model's, what q says is how
    fast the velocity changes. The steady mode (``Config.q_modes``) scales q, and so lengthens tau."""

    compiled = staticmethod(_predict_cv)
    noise_attributes = ("q",)

    def __init__(self, dims: int = 2, q: float = 0.5, offset: bool = False, speed_sd: float = SPEED_SD):
        self.dims = dims
        self.offset = offset
        self.dim = 2 * dims + offset
        self.q = q
        self.speed_sd = speed_sd
        self.name = f"cv{dims}d" + ("+offset" if offset else "")
        self.index = StateIndex(x=0, y=1, z=2 if dims == 3 else -1, offset=2 * dims if offset else -1)

    def params(self) -> np.ndarray:
        return np.array([self.q, self.dims, RANGE_OFFSET.q, self.speed_sd**2])

    def noise_roles(self) -> np.ndarray:
        return np.array([NOISE_SCALED, NOISE_NONE, NOISE_OTHER, NOISE_NONE])

    def initial_variances(self) -> np.ndarray:
        # Speeds of the moving tag's spread; the offset closed until the ranges show one (kernel.offset_range).
        return np.r_[np.zeros(self.dims), np.full(self.dims, self.speed_sd**2), [0.0] * self.offset]

    def predict(self, x: np.ndarray, u: None, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.dims
        f, q = decay_blocks(dt, correlation_time.py_func(self.q, self.speed_sd**2))
        F = np.eye(self.dim)
        F[: 2 * n, : 2 * n] = np.kron(f, np.eye(n))
        Q = np.zeros((self.dim, self.dim))
        Q[: 2 * n, : 2 * n] = np.kron(q * self.q, np.eye(n)) + 1e-9 * np.eye(2 * n) * max(dt, 1e-3)
        if self.offset:
            Q[2 * n, 2 * n] = RANGE_OFFSET.q * dt
        return F @ x, F, Q

    def reflected_vectors(self) -> list[tuple[int, int]]:
        return [(self.dims, self.dims + 1)]

    def heading(self, x: np.ndarray) -> np.ndarray:
        """The direction of travel: the velocity's angle (the state holds no heading of its own)."""
        x = np.asarray(x)
        n = self.dims
        return np.arctan2(x[..., n + 1], x[..., n])


@kernel(predict_signature)
def _predict_cv_turn(x, P, u, dt, mp):
    # ConstantTurnRate.predict in place: F = I but the velocity's gain g at (x, vx), (y, vy) and its
    # decay d at (vx, vx), (vy, vy) (velocity_decay; tau from q and the speed variance mp[3]), and dt
    # at (heading, turn rate), so F x and F P F^T are row then column updates, as _predict_cv's.
    m = x.shape[0]
    g, d, qpp, qpv, qvv = velocity_decay(dt, correlation_time(mp[0], mp[3]))
    for i, j, gain, decay in ((0, 2, g, d), (1, 3, g, d), (4, 5, dt, 1.0)):
        x[i] += gain * x[j]
        x[j] *= decay
        for c in range(m):
            P[i, c] += gain * P[j, c]
            P[j, c] *= decay
    for i, j, gain, decay in ((0, 2, g, d), (1, 3, g, d), (4, 5, dt, 1.0)):
        for r in range(m):
            P[r, i] += gain * P[r, j]
            P[r, j] *= decay
    jitter = 1e-9 * max(dt, 1e-3)
    turn = (dt * dt * dt / 3.0, dt * dt / 2.0, dt)
    for i, j, q, (pp, pv, vv) in ((0, 2, mp[0], (qpp, qpv, qvv)), (1, 3, mp[0], (qpp, qpv, qvv)), (4, 5, mp[1], turn)):
        P[i, i] += q * pp + jitter
        P[i, j] += q * pv
        P[j, i] += q * pv
        P[j, j] += q * vv + jitter
    if m > 6:
        P[6, 6] += mp[2] * dt


class ConstantTurnRate(MotionModel):
    """State [x, y, vx, vy, theta, omega] (+ the range offset): a constant velocity, and a body heading
    theta of its own that turns at a constant rate omega; white-noise accelerations q [m^2/s^3] and
    q_turn [rad^2/s^3], the velocity forgetting itself as :class:`ConstantVelocity`'s does (the turn
    rate does not). For several tags on a body without odometry: the tags' lever arms turn with
    theta, which makes it observable from the ranges alone. The heading starts from the chord of the
    first metres the fixes travel, as an odometry model's does (``kernel.initiate``)."""

    compiled = staticmethod(_predict_cv_turn)
    heading_from_fixes = True
    # The steady mode holds the velocity, not the turn rate: a robot that drives straight between
    # turns (scaling both, three tags' ATE went 0.72 -> 0.80 x one tag's and the heading 9 -> 13 deg
    # on seeds 0-2 of the platform study: each turn seen a few ranges late).
    noise_attributes = ("q",)

    def __init__(self, q: float = 0.5, q_turn: float = 0.1, offset: bool = False, speed_sd: float = SPEED_SD):
        self.q, self.q_turn, self.offset, self.speed_sd = q, q_turn, offset, speed_sd
        self.dim = 6 + offset
        self.name = "cvturn" + ("+offset" if offset else "")
        self.index = StateIndex(x=0, y=1, heading=4, offset=6 if offset else -1)

    def params(self) -> np.ndarray:
        return np.array([self.q, self.q_turn, RANGE_OFFSET.q, self.speed_sd**2])

    def noise_roles(self) -> np.ndarray:
        return np.array([NOISE_SCALED, NOISE_OTHER, NOISE_OTHER, NOISE_NONE])

    def reflected_vectors(self) -> list[tuple[int, int]]:
        return [(2, 3)]

    def reflected_rates(self) -> list[int]:
        return [5]

    def initial_variances(self) -> np.ndarray:
        # Speeds of the moving tag's spread and turn rates within ~0.5 rad/s of rest; the offset closed.
        return np.r_[0.0, 0.0, self.speed_sd**2, self.speed_sd**2, 0.0, 0.25, [0.0] * self.offset]

    def predict(self, x: np.ndarray, u: None, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f, q = decay_blocks(dt, correlation_time.py_func(self.q, self.speed_sd**2))
        turn_f = np.array([[1.0, dt], [0.0, 1.0]])  # the turn rate does not decay
        turn_q = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        F, Q = np.eye(self.dim), np.zeros((self.dim, self.dim))
        for i, j, fb, qb in ((0, 2, f, q * self.q), (1, 3, f, q * self.q), (4, 5, turn_f, turn_q * self.q_turn)):
            F[np.ix_([i, j], [i, j])] = fb
            Q[np.ix_([i, j], [i, j])] = qb
            Q[i, i] += 1e-9 * max(dt, 1e-3)
            Q[j, j] += 1e-9 * max(dt, 1e-3)
        if self.offset:
            Q[6, 6] = RANGE_OFFSET.q * dt
        return F @ x, F, Q


@dataclass(frozen=True)
class RangeOffsetPrior:
    """The range offset state of the ``+offset`` models: once opened, a prior of ``prior_sd`` [m] (DW1000
    antenna delays left uncalibrated come out 0.1-0.3 m), a slow random walk ``q`` [m^2/s]."""

    prior_sd: float = 0.3
    q: float = 1e-6


RANGE_OFFSET = RangeOffsetPrior()

# Every motion model by name: a factory given the constant-velocity noise q_cv [m^2/s^3]; an
# installed package adds its own (data.plugins).
MOTIONS: Registry[Callable[[float], MotionModel]] = Registry(
    "epsnode.motion_models",
    {
        "odometry": lambda q_cv: DiffDrive(),
        "odometry+offset": lambda q_cv: DiffDrive(offset=True),
        "odometry+calib": lambda q_cv: CalibratedDiffDrive(),
        "odometry+calib+offset": lambda q_cv: CalibratedDiffDrive(offset=True),
        "cv2d": lambda q_cv: ConstantVelocity(2, q_cv),
        "cv2d+offset": lambda q_cv: ConstantVelocity(2, q_cv, offset=True),
        "cv3d": lambda q_cv: ConstantVelocity(3, q_cv),
        "cv3d+offset": lambda q_cv: ConstantVelocity(3, q_cv, offset=True),
        "cvturn": lambda q_cv: ConstantTurnRate(q_cv),
        "cvturn+offset": lambda q_cv: ConstantTurnRate(q_cv, offset=True),
    },
)


def range_model(
    x: np.ndarray, anchor: np.ndarray, motion: MotionModel, tag_height: float, arm: tuple[float, float] = (0.0, 0.0)
) -> tuple[float, np.ndarray]:
    """h(x) = ||p(x) + R(theta) arm - a|| in 3-D (tag height from the state or fixed; ``arm`` the
    tag's lever arm in the body frame, turned by the heading) and its Jacobian H (1, dim)."""
    p = motion.position(x, tag_height)
    i = motion.index
    H = np.zeros((1, motion.dim))
    if i.heading >= 0:
        th = float(np.asarray(x)[i.heading])
        c, s = np.cos(th), np.sin(th)
        p = p + np.array([c * arm[0] - s * arm[1], s * arm[0] + c * arm[1], 0.0])
    diff = p - anchor
    r = float(np.sqrt(diff @ diff))
    r_safe = max(r, 1e-6)
    for k, col in enumerate((i.x, i.y, i.z)):
        if col >= 0:
            H[0, col] = diff[k] / r_safe
    if i.heading >= 0:
        H[0, i.heading] = (diff[0] * (-s * arm[0] - c * arm[1]) + diff[1] * (c * arm[0] - s * arm[1])) / r_safe
    if i.offset >= 0:
        r += float(np.asarray(x)[i.offset])
        H[0, i.offset] = 1.0
    return r, H
