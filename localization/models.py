"""Motion models (state transition + process noise) and the UWB range measurement model.

Notation follows filterpy: state ``x``, covariance ``P``, Jacobian ``F`` of the transition,
process noise ``Q``, measurement Jacobian ``H``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OdometryInput:
    """Wheel odometry over one interval: mean forward speed v, turn rate omega, and their variances."""

    v: float
    omega: float
    var_v: float
    var_omega: float
    cov_v_omega: float = 0.0


class DiffDrive:
    """State [x, y, theta]; a differential-drive robot moved by wheel odometry (midpoint integration).

    Process noise has two parts. The wheel-speed variances of the row, propagated through the
    Jacobian G of the motion with respect to (v, omega). And errors that grow with the motion itself
    rather than with time - wheel-radius and wheel-base calibration, slip - modelled as in
    Thrun et al.'s odometry model: a travelled distance d adds ``k_d |d|`` [m^2] to its variance,
    and a heading change dtheta adds ``k_turn |dtheta| + k_drift |d|`` [rad^2]. Being proportional to
    the motion, this part does not depend on the odometry rate.
    """

    dim = 3
    name = "odometry"

    def __init__(
        self,
        k_d: float = 2e-4,
        k_turn: float = 2e-3,
        k_drift: float = 2e-4,
        q_position: float = 1e-4,
        q_heading: float = 1e-6,
    ):
        self.k_d = k_d
        self.k_turn = k_turn
        self.k_drift = k_drift
        # A slow random walk [m^2/s, rad^2/s] for what neither part models - a range bias that stays
        # for seconds, an antenna-delay offset - so that P never claims more than the ranges can give.
        self.q_position = q_position
        self.q_heading = q_heading

    def predict(self, x: np.ndarray, u: OdometryInput, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (x_pred, F, Q) for moving ``dt`` seconds with input ``u``."""
        th = x[2] + 0.5 * u.omega * dt
        c, s = np.cos(th), np.sin(th)
        d = u.v * dt
        turn = u.omega * dt
        x_new = np.array([x[0] + d * c, x[1] + d * s, x[2] + turn])
        F = np.array([[1.0, 0.0, -d * s], [0.0, 1.0, d * c], [0.0, 0.0, 1.0]])
        # G = d f / d (d, dtheta): the noise of the step's distance and turn.
        G = np.array([[c, -0.5 * d * s], [s, 0.5 * d * c], [0.0, 1.0]])
        var_d = u.var_v * dt**2 + self.k_d * abs(d)
        var_turn = u.var_omega * dt**2 + self.k_turn * abs(turn) + self.k_drift * abs(d)
        cov_u = np.array([[var_d, u.cov_v_omega * dt**2], [u.cov_v_omega * dt**2, var_turn]])
        Q = G @ cov_u @ G.T + np.diag([self.q_position, self.q_position, self.q_heading]) * dt
        return x_new, F, Q

    @staticmethod
    def position(x: np.ndarray, tag_height: float) -> np.ndarray:
        """The tag's 3-D position of a state (dim,) or of states (n, dim)."""
        x = np.asarray(x)
        return np.stack([x[..., 0], x[..., 1], np.full(x.shape[:-1], tag_height)], axis=-1)

    @staticmethod
    def heading(x: np.ndarray) -> np.ndarray:
        return np.array(np.asarray(x)[..., 2])


class ConstantVelocity:
    """State [x, y, vx, vy] (2-D) or [x, y, z, vx, vy, vz] (3-D); white-noise acceleration q [m^2/s^3]."""

    def __init__(self, dims: int = 2, q: float = 0.5):
        self.dims = dims
        self.dim = 2 * dims
        self.q = q
        self.name = f"cv{dims}d"

    def predict(self, x: np.ndarray, u: None, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.dims
        F = np.eye(2 * n)
        F[:n, n:] = dt * np.eye(n)
        q = self.q
        block = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        Q = np.kron(block, np.eye(n)) + 1e-9 * np.eye(2 * n) * max(dt, 1e-3)
        return F @ x, F, Q

    def position(self, x: np.ndarray, tag_height: float) -> np.ndarray:
        """The tag's 3-D position of a state (dim,) or of states (n, dim)."""
        x = np.asarray(x)
        z = x[..., 2] if self.dims == 3 else np.full(x.shape[:-1], tag_height)
        return np.stack([x[..., 0], x[..., 1], z], axis=-1)

    def heading(self, x: np.ndarray) -> np.ndarray:
        """The direction of travel: the velocity's angle (the state holds no heading of its own)."""
        x = np.asarray(x)
        n = self.dims
        return np.arctan2(x[..., n + 1], x[..., n])


def range_model(x: np.ndarray, anchor: np.ndarray, motion, tag_height: float) -> tuple[float, np.ndarray]:
    """h(x) = ||p(x) - a|| in 3-D (tag height from the state or fixed) and its Jacobian H (1, dim)."""
    p = motion.position(x, tag_height)
    diff = p - anchor
    r = float(np.sqrt(diff @ diff))
    H = np.zeros((1, motion.dim))
    r_safe = max(r, 1e-6)
    H[0, 0] = diff[0] / r_safe
    H[0, 1] = diff[1] / r_safe
    if isinstance(motion, ConstantVelocity) and motion.dims == 3:
        H[0, 2] = diff[2] / r_safe
    return r, H
