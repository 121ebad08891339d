"""Covariance policies: how much the filter trusts one range, and whether it uses it at all.

A chain of policies sees a :class:`Context` - the range, its innovation ``y``, ``S0 = H P H^T`` (the
innovation variance before measurement noise), the anchor's score at that epoch and, in simulation,
the truth - and returns a :class:`Decision` (R, use, bias). Policies compose left to right:
``novelty+gating`` first inflates R by the novelty score, then gates with S = S0 + R. Each policy is
a stage (a code and its parameters) that the compiled filter loop runs (``kernel.apply_policy``);
:meth:`Chain.decide` runs the same code for one range. Names:

==============  =========================================================================================
fixed           R = sigma^2
gating          reject when the NIS y^2 / S exceeds the chi^2(1) quantile at ``gate_probability``
robust          iterated M-estimator on the normalised post-fit residual (Huber, or Geman-McClure)
residual        R = sigma^2 + (alpha (e - q)+)^2, e the leave-one-anchor-out multilateration residual
novelty         R = sigma^2 + err_i^2, err_i = sum_k alpha_k (s_k - q_k)+ over the detector's scores of the
                range's anchor (e_i and its block score), q_k and alpha_k fitted on nominal data
novelty+bias    novelty, and the range is corrected by that error estimate: z - err_i
oracle          the simulator's truth: the true error of every range whose line of sight is blocked
                is removed, R = sigma^2 (a perfect detector and bias estimate)
oracle-r        the novelty rule fed that truth: R = sigma^2 + b^2, b the true error of a blocked
                range (not removed), 0 for a line-of-sight range
==============  =========================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from data.calibration import ScoreScale
from data.errors import UserError
from data.recording import Table
from localization import kernel as compiled


@dataclass(frozen=True)
class Context:
    z: float  # the range [m]
    y: float  # innovation z - h(x)  (before any bias correction)
    S0: float  # H P H^T
    sigma2: float  # nominal range variance
    score: float = float("nan")  # the anchor's score at this epoch (NaN: none)
    true_bias: float = float("nan")  # simulation only: see :func:`oracle_truth`


@dataclass(frozen=True)
class Decision:
    R: float
    use: bool = True
    bias: float = 0.0  # subtracted from the range before the update
    gate: str = ""  # why a range was rejected


ORACLE_NEEDS_TRUTH = "the oracle policies need the truth: a recording with 'bias' and 'los' columns (simulated)"


def gate_reason(nis: float, threshold: float) -> str:
    return f"nis {nis:.1f} > {threshold:.2f}"


class Policy:
    """One stage of a chain. Its arithmetic runs compiled inside the filter loop
    (``localization.compiled.apply_policy``); a policy object only names its stage and parameters."""

    name = "policy"

    def stage(self) -> tuple[int, float, float]:
        raise NotImplementedError


class Fixed(Policy):
    name = "fixed"

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_FIXED, 0.0, 0.0)


@dataclass
class Gating(Policy):
    """Reject when the NIS y^2 / (S0 + R) exceeds the chi^2(1) quantile at ``probability``."""

    probability: float = 0.99
    name: str = "gating"

    @property
    def threshold(self) -> float:
        return float(chi2.ppf(self.probability, df=1))

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_GATING, self.threshold, 0.0)


@dataclass
class Robust(Policy):
    """Iteratively reweighted scalar update (as Crazyflie's robust UWB update).

    The post-fit residual of a scalar update with noise R is e = y R / (S0 + R). Its normalised size
    u = e / sigma gives the weight w(u) (Huber: min(1, k/|u|); Geman-McClure: 1 / (1 + (u/c)^2)^2),
    and R = sigma^2 / w; a few iterations reach the fixed point.
    """

    kernel: str = "huber"
    k: float = 1.345
    c: float = 2.0
    iterations: int = 6
    name: str = "robust"

    def stage(self) -> tuple[int, float, float]:
        if self.kernel == "huber":
            return (compiled.STAGE_HUBER, self.k, float(self.iterations))
        return (compiled.STAGE_GEMAN_MCCLURE, self.c, float(self.iterations))


@dataclass
class ScoreInflation(Policy):
    """R = sigma^2 + (alpha * max(score - offset, 0))^2. A NaN score (no complete vector) leaves R.

    ``offset`` is how large the score gets on nominal data (its 95th percentile): a score inside
    that range says nothing a nominal range would not; its excess, times ``alpha``, estimates the
    range's error in metres (see :func:`calibrate`).
    """

    alpha: float
    offset: float = 0.0
    name: str = "novelty"

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_INFLATE, float(self.alpha), float(self.offset))


class BiasFromScore(Policy):
    """Subtract the error the novelty scores estimate (NLoS biases are positive, so it is >= 0).

    The estimate, not the raw reconstruction excess max(0, y_i - y_hat_i) this policy used before:
    that excess is positive on 41 % of clean nominal ranges (1.7 cm on average over all of them), and
    subtracting it doubled the plain filter's ATE on a nominal room; the estimate is 0 wherever the
    scores look nominal (91 % of those ranges; 1.6 mm on average)."""

    name = "bias"

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_BIAS, 0.0, 0.0)


def oracle_truth(rows: Table) -> np.ndarray:
    """What the oracles know of each range row: its true error if its line of sight is blocked
    (``los`` 0), 0 for a line-of-sight range; NaN for every row if the recording lacks either column.

    A line-of-sight range keeps its few centimetres of jitter and nominal multipath: sigma^2 is there
    for them, and a novelty detector has nothing to find in them. Knowing those too would beat the
    plain filter on a nominal room (by 0.56x in the simulator), a bound on perfect ranging rather
    than on detecting what the map change did.
    """
    if "bias" not in rows or "los" not in rows:
        return np.full(len(rows), np.nan)
    return np.where(rows.los == 0, rows.bias, 0.0)


class Oracle(Policy):
    """Remove the true error of every range whose line of sight is blocked (R stays sigma^2)."""

    name = "oracle"

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_ORACLE, 0.0, 0.0)


class OracleWeight(Policy):
    """R = sigma^2 + b^2 with b the :func:`oracle_truth`, which stays in the range: the novelty rule
    with a perfect error estimate. A reference for policies that only re-weight
    ranges (``oracle`` also removes the error, which re-weighting cannot)."""

    name = "oracle-r"

    def stage(self) -> tuple[int, float, float]:
        return (compiled.STAGE_ORACLE_R, 0.0, 0.0)


class Chain:
    """Policies applied left to right; what the filter calls for every range."""

    def __init__(self, parts: list[Policy], name: str):
        self.parts = parts
        self.name = name

    @property
    def stages(self) -> np.ndarray:
        """(n, 3) rows of (code, p0, p1), the form the compiled loop reads."""
        return np.array([p.stage() for p in self.parts], float).reshape(-1, 3)

    def decide(self, ctx: Context) -> Decision:
        """The decision for one range, computed by the same code the filter runs."""
        if self.needs_truth and not np.isfinite(ctx.true_bias):
            raise UserError(ORACLE_NEEDS_TRUTH)
        R, use, bias, gate_nis, gate_thr = compiled.apply_policy(
            self.stages, ctx.y, ctx.S0, ctx.sigma2, ctx.score, ctx.true_bias
        )
        return Decision(R, bool(use), bias, "" if use else gate_reason(gate_nis, gate_thr))

    @property
    def score_source(self) -> str | None:
        """Which per-range score the chain reads: 'novelty', 'residual' or None."""
        for p in self.parts:
            if isinstance(p, ScoreInflation):
                return p.name
            if isinstance(p, BiasFromScore):
                return "novelty"
        return None

    @property
    def needs_truth(self) -> bool:
        return any(isinstance(p, (Oracle, OracleWeight)) for p in self.parts)


BASE_POLICIES = ("fixed", "gating", "robust", "residual", "novelty", "bias", "oracle", "oracle-r")
POLICIES = ("fixed", "gating", "robust", "residual", "novelty", "novelty+bias", "oracle", "oracle-r")


def make_policy(name: str, residual: ScoreScale | None = None) -> Chain:
    """A policy by name; ``a+b`` composes (``novelty+gating``, ``residual+robust``, ...).

    ``residual`` is the residual policy's calibration; the novelty policies read a detector's error
    estimate, calibrated already (in metres: alpha 1, offset 0)."""
    residual = residual or ScoreScale()
    parts: list[Policy] = []
    for part in name.split("+"):
        if part == "fixed":
            parts.append(Fixed())
        elif part == "gating":
            parts.append(Gating())
        elif part == "robust":
            parts.append(Robust())
        elif part == "robust-gm":
            parts.append(Robust(kernel="geman-mcclure"))
        elif part == "residual":
            parts.append(ScoreInflation(residual.alpha, residual.offset, name="residual"))
        elif part == "novelty":
            parts.append(ScoreInflation(1.0, 0.0, name="novelty"))
        elif part == "bias":
            if not any(isinstance(p, ScoreInflation) and p.name == "novelty" for p in parts):
                raise UserError("'bias' corrects ranges from the novelty model: write it as 'novelty+bias'")
            parts.append(BiasFromScore())
        elif part == "oracle":
            parts.append(Oracle())
        elif part == "oracle-r":
            parts.append(OracleWeight())
        else:
            known = ", ".join(POLICIES)
            raise UserError(f"unknown policy '{name}' (known: {known}, robust-gm; compose with '+')")
    return Chain(parts, name)
