"""Covariance policies: how much the filter trusts one range, and whether it uses it at all.

A policy has up to two parts, as Stone Soup splits measurement models from gaters:

- what does not depend on the filter's state - an added variance and a bias per range, from an
  error estimate in metres (a scorer's: the detector's, the multilateration residual's) or from
  the simulator's truth - computed as columns for a whole chunk before the loop (:meth:`Policy.columns`);
- what needs the state (the innovation) - gating, the M-estimators - run inside the compiled loop
  as a compiled stage (:meth:`Policy.stage`, the contract in ``localization.stages``).

A chain ``a+b+...`` sums its parts' columns (R = sigma^2 + added variances, the range corrected by
the biases), then runs their stages in the order written, each seeing the R before it - except the
gate, which asks whether a range is consistent with a nominal one and so tests against
S = S0 + sigma^2 whatever the chain added. ``novelty+gating`` (or ``gating+novelty``) rejects what a
nominal range could not be, then weights the rest by sigma^2 + err^2. The gate is nominal because
a gate widened by the inflation lets the ranges the detector suspects through it (on the tuning
rooms, ``eval/configs/rooms-tuning.toml``: 0.999 x the best classical policy in the median room
against 1.004 x, the worst room 1.03 x against 1.08 x).
Names (``POLICIES``):

==============  =========================================================================================
fixed           R = sigma^2
gating          reject when the NIS y^2 / S exceeds the chi^2(1) quantile at ``gate_probability``
robust          iterated M-estimator on the normalised post-fit residual (Huber; robust-gm: Geman-McClure)
residual        R = sigma^2 + err^2, err the calibrated leave-one-anchor-out multilateration residual
novelty         R = sigma^2 + err^2, err the detector's error estimate of the range
novelty-mix     the same inflation where the innovation agrees: a max-mixture of a nominal and a
                positively biased NLoS likelihood, the score's prior on NLoS (``ScoreMixture``)
bias            the range corrected by the detector's error estimate: z - err (``novelty+bias``)
map             the range corrected by the nominal radio map at the filter's tag position
                (``data.radiomap``, fitted with the model on its recordings' ground truth)
map-var         R (and the gate's nominal variance) + the radio map's variance at the tag position
oracle          the simulator's truth: the true error of every range whose line of sight is blocked
                is removed, R = sigma^2 (a perfect detector and bias estimate)
oracle-r        the novelty rule fed that truth: R = sigma^2 + b^2, b the true error of a blocked
                range (not removed), 0 for a line-of-sight range
==============  =========================================================================================

A new policy is a class with ``columns`` (and a ``stage`` only if it needs the innovation: a kernel of
``stages.stage_signature``) and one line in ``POLICIES``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from statistics import NormalDist

import numpy as np

from data.errors import UserError
from data.plugins import Registry
from data.recording import Table
from localization.jit import kernel
from localization.stages import Stage, bind, run_stages, stage_signature


@dataclass(frozen=True)
class PolicyInputs:
    """What the state-independent parts read, per range row: error estimates [m] by source (NaN:
    none for that row) and the oracles' truth (:func:`oracle_truth`)."""

    errors: Mapping[str, np.ndarray]
    truth: np.ndarray

    def __len__(self) -> int:
        return len(self.truth)


@dataclass(frozen=True)
class Context:
    """One range, for :meth:`Chain.decide`."""

    z: float  # the range [m]
    y: float  # innovation z - h(x)  (before any bias correction)
    S0: float  # H P H^T
    sigma2: float  # nominal range variance
    score: float = float("nan")  # the error estimate [m] of whatever source the chain reads (NaN: none)
    true_bias: float = float("nan")  # simulation only: see :func:`oracle_truth`


@dataclass(frozen=True)
class Decision:
    R: float
    use: bool = True
    bias: float = 0.0  # subtracted from the range before the update
    gate: str = ""  # why a range was rejected


ORACLE_NEEDS_TRUTH = "the oracle policies need the truth: a recording with 'bias' and 'los' columns (simulated)"


def gate_reason(nis: float, threshold: float, innovation: float = 0.0) -> str:
    """Why a range was not used: the gate's NIS over its threshold; a negative threshold -k marks a
    range more than k sigma shorter (or, with a positive innovation, longer) than predicted, which
    every policy refuses (``kernel.range_update``)."""
    if threshold < 0:
        kind, side = ("long", "above") if innovation > 0 else ("short", "below")
        return f"{kind}: {np.sqrt(nis):.1f} sigma {side} the prediction (> {-threshold:g})"
    return f"nis {nis:.1f} > {threshold:.2f}"


class Policy:
    """One part of a chain. ``reads`` names the error estimate it needs (a scorer of that name),
    ``needs_truth`` whether it reads the simulator's truth, ``uses_map`` whether the filter
    corrects each range by the nominal radio map (``data.radiomap``) at its tag position."""

    name = "policy"
    reads: str | None = None
    needs_truth = False
    uses_map = False
    uses_map_variance = False  # whether R holds the radio map's variance at the tag position

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray] | None:
        """Added variance [m^2] and bias [m] per range row, or None for none."""
        return None

    def stage(self) -> Stage | None:
        """The compiled stage of a part that needs the innovation (``localization.stages``), or None."""
        return None


class Fixed(Policy):
    name = "fixed"


@dataclass
class Gating(Policy):
    """Reject when the NIS y^2 / (S0 + R) exceeds the chi^2(1) quantile at ``probability``."""

    probability: float = 0.99
    name: str = "gating"

    @property
    def threshold(self) -> float:
        # chi^2(1)'s quantile is the square of the normal's at (1 + p) / 2. The standard library's
        # (Wichura's AS241, ~1e-16) rather than scipy's: importing scipy.special or scipy.stats
        # costs every run's start 0.1-0.5 s. tests/test_ekf.py holds it to scipy.stats.chi2.ppf.
        return NormalDist().inv_cdf(0.5 + 0.5 * self.probability) ** 2

    def stage(self) -> Stage:
        return Stage(gate, (self.threshold,))


@kernel(stage_signature)
def gate(y, S0, R, bias, R_nominal, p):
    """:class:`Gating`'s stage (p: the threshold). It asks whether the range is consistent with a
    nominal one, so it tests the innovation against S0 + ``R_nominal`` (sigma^2), not against the R
    an error estimate inflated: that would widen the gate for the very ranges the estimate suspects."""
    yb = y - bias
    nis = yb * yb / (S0 + R_nominal)
    if nis > p[0]:
        return R, 0.0, nis, p[0]
    return R, 1.0, math.nan, math.nan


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

    def stage(self) -> Stage:
        if self.kernel == "huber":
            return Stage(m_estimator, (self.k, float(self.iterations), 0.0))
        return Stage(m_estimator, (self.c, float(self.iterations), 1.0))


@kernel(stage_signature)
def m_estimator(y, S0, R, bias, R_nominal, p):
    """:class:`Robust`'s stage (p: k or c, iterations, 0 for Huber or 1 for Geman-McClure): R0 / w
    iterated, w = min(1, k / |u|) or 1 / (1 + (u/c)^2)^2."""
    yb = y - bias
    R0 = R
    sigma = math.sqrt(R0)
    for _ in range(int(p[1])):
        u = abs(yb * R / (S0 + R)) / sigma  # normalised post-fit residual
        if p[2] == 0.0:
            w = 1.0 if u <= p[0] else p[0] / u
        else:
            v = u / p[0]
            q = 1.0 + v * v
            w = 1.0 / (q * q)
        R = R0 / max(w, 1e-6)
    return R, 1.0, math.nan, math.nan


@dataclass
class ScoreInflation(Policy):
    """R = sigma^2 + err^2 with err the error estimate [m] of source ``reads``; a NaN estimate (no
    complete vector, no fix) leaves R. The scorer is calibrated already (see ``data.calibration``)."""

    reads: str = "novelty"

    @property
    def name(self) -> str:
        return self.reads

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray]:
        err = inputs.errors[self.reads]
        return np.where(np.isfinite(err), err**2, 0.0), np.zeros(len(err))


# P(non-nominal) of a range whose score is above its nominal q95 (err > 0), before its innovation is
# seen: the mixture's prior (``novelty-mix``; chosen on the tuning rooms, eval/docs/results.md).
PRIOR_FLAGGED = 0.5


@dataclass
class ScoreMixture(ScoreInflation):
    """The score as evidence, not as a variance: a max-mixture of two likelihoods, the score their prior.

    A range whose error estimate err is above 0 is either nominal, y ~ N(0, S0 + R_nominal), or
    NLoS: y ~ N(err, S0 + R_nominal + err^2), positively biased by about what the score estimates
    (NLoS only lengthens a range). With the prior ``prior`` on NLoS, the component with the larger
    posterior weight is taken (Olson & Agarwal's max-mixture): NLoS inflates R as ``novelty`` does,
    nominal keeps R_nominal - the innovation overrules a score that flags a range the state says is
    fine. A range whose score looks nominal (err = 0) keeps R_nominal."""

    reads: str = "novelty"
    prior: float = PRIOR_FLAGGED

    @property
    def name(self) -> str:
        return f"{self.reads}-mix"

    def stage(self) -> Stage:
        return Stage(max_mixture, (math.log(self.prior / (1.0 - self.prior)),))


@kernel(stage_signature)
def max_mixture(y, S0, R, bias, R_nominal, p):
    """:class:`ScoreMixture`'s stage (p: the prior's log-odds). err^2 is what the chain before it
    added to R_nominal (its ``columns``)."""
    extra = R - R_nominal
    if extra <= 0.0:
        return R, 1.0, math.nan, math.nan
    err = math.sqrt(extra)
    yb = y - bias
    s_nominal = S0 + R_nominal
    s_nlos = s_nominal + extra
    d = yb - err
    # log of pi N(yb; err, s_nlos) - log of (1 - pi) N(yb; 0, s_nominal)
    log_ratio = p[0] - 0.5 * (d * d / s_nlos - yb * yb / s_nominal + math.log(s_nlos / s_nominal))
    return (R if log_ratio > 0.0 else R_nominal), 1.0, math.nan, math.nan


class BiasFromScore(Policy):
    """Subtract the error the novelty scores estimate (NLoS biases are positive, so it is >= 0).

    The estimate, not the raw reconstruction excess max(0, y_i - y_hat_i): that excess is positive
    on 41 % of clean nominal ranges (1.7 cm on average over all of them), and subtracting it doubled
    the plain filter's ATE on a nominal room; the estimate is 0 wherever the scores look nominal (91 %
    of those ranges; 1.6 mm on average)."""

    name = "bias"
    reads = "novelty"

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray]:
        err = inputs.errors[self.reads]
        return np.zeros(len(err)), np.where(np.isfinite(err), np.maximum(0.0, err), 0.0)


class MapCorrection(Policy):
    """Subtract the nominal radio map's range error at the filter's tag position (in the compiled
    loop: it depends on the state). The map comes with the model (fitted on its nominal
    recordings' ground truth) and holds what the room does to every range where nothing changed:
    multipath, the furniture's own NLoS links. What is left of a range's error is what the map has
    not seen - noise, and a change."""

    name = "map"
    uses_map = True


class MapVariance(Policy):
    """Add the radio map's variance at the filter's tag position to R, and to the nominal variance
    the gate tests against (``RadioMap.variance``): small where the survey went, the anchor's whole
    bias spread where it never did. It does not correct: compose it with ``map``."""

    name = "map-var"
    uses_map = True
    uses_map_variance = True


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
    needs_truth = True

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(len(inputs)), inputs.truth


class OracleWeight(Policy):
    """R = sigma^2 + b^2 with b the :func:`oracle_truth`, which stays in the range: the novelty rule
    with a perfect error estimate. A reference for policies that only re-weight
    ranges (``oracle`` also removes the error, which re-weighting cannot)."""

    name = "oracle-r"
    needs_truth = True

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray]:
        return inputs.truth * inputs.truth, np.zeros(len(inputs))


# Every policy by name; a chain composes them with '+'; an installed package adds its own (data.plugins).
POLICIES: Registry[Callable[[], Policy]] = Registry(
    "epsnode.policies",
    {
        "fixed": Fixed,
        "gating": Gating,
        "robust": Robust,
        "robust-gm": lambda: Robust(kernel="geman-mcclure"),
        "residual": lambda: ScoreInflation("residual"),
        "novelty": lambda: ScoreInflation("novelty"),
        "novelty-mix": lambda: ScoreMixture("novelty"),
        "bias": BiasFromScore,
        "map": MapCorrection,
        "map-var": MapVariance,
        "oracle": Oracle,
        "oracle-r": OracleWeight,
    },
)


@dataclass
class Chain:
    """Policies applied as the module docstring says; what the filter calls for every range."""

    parts: list[Policy]
    name: str
    stages: list[Stage] = field(init=False)  # the parts' compiled stages, in the order written

    def __post_init__(self) -> None:
        self.stages = [s for s in (p.stage() for p in self.parts) if s is not None]

    @property
    def reads(self) -> list[str]:
        """The error estimates the chain reads, in order (each from a scorer of that name)."""
        return list(dict.fromkeys(p.reads for p in self.parts if p.reads))

    @property
    def needs_truth(self) -> bool:
        return any(p.needs_truth for p in self.parts)

    @property
    def uses_map(self) -> bool:
        return any(p.uses_map for p in self.parts)

    @property
    def uses_map_variance(self) -> bool:
        return any(p.uses_map_variance for p in self.parts)

    def columns(self, inputs: PolicyInputs) -> tuple[np.ndarray, np.ndarray]:
        """Added variance and bias per row: the sum over the parts (the state-independent part)."""
        if self.needs_truth and not np.all(np.isfinite(inputs.truth)):
            raise UserError(ORACLE_NEEDS_TRUTH)
        extra, bias = np.zeros(len(inputs)), np.zeros(len(inputs))
        for p in self.parts:
            c = p.columns(inputs)
            if c is not None:
                extra, bias = extra + c[0], bias + c[1]
        return extra, bias

    def score(self, inputs: PolicyInputs) -> np.ndarray:
        """The error estimate the chain reads first, per row (the diagnostics' ``score``); NaN if none."""
        return inputs.errors[self.reads[0]] if self.reads else np.full(len(inputs), np.nan)

    def decide(self, ctx: Context) -> Decision:
        """The decision for one range, computed by the same code the filter runs."""
        inputs = PolicyInputs({s: np.array([ctx.score]) for s in self.reads}, np.array([ctx.true_bias]))
        extra, bias = self.columns(inputs)
        R0 = ctx.sigma2
        # Interpreted (the same bits as compiled): one range is not worth loading numba for.
        stages = bind(self.stages, native=False)
        R, use, gate_nis, gate_thr = run_stages.python(stages, ctx.y, ctx.S0, R0 + extra[0], bias[0], R0)
        return Decision(R, bool(use), float(bias[0]), "" if use else gate_reason(gate_nis, gate_thr))


def make_policy(name: str) -> Chain:
    """A policy by name; ``a+b`` composes (``novelty+gating``, ``residual+robust``, ...)."""
    parts = []
    for part in name.split("+"):
        if part not in POLICIES:
            known = ", ".join(POLICIES)
            raise UserError(f"unknown policy '{name}' (known: {known}; compose with '+')")
        parts.append(POLICIES[part]())
    return Chain(parts, name)


def require_map(chain: Chain, radio_map: object | None) -> None:
    """The one check that a chain that corrects by the radio map has one."""
    if chain.uses_map and radio_map is None:
        raise UserError(
            f"policy '{chain.name}' needs a radio map: --model MODEL, trained on recordings with ground truth"
        )


def require_scores(chain: Chain, available: Mapping[str, object]) -> None:
    """The one check that a chain's error estimates can be had; the novelty one needs a model."""
    for source in chain.reads:
        if source not in available:
            raise UserError(f"policy '{chain.name}' needs a {source} model: --model MODEL")
