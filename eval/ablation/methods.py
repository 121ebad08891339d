"""What a name in an ablation's ``policies`` runs: a covariance policy through the EKF (with its
motion model, filtered or smoothed), or a baseline without the filter - and what a run gives the
metrics (:class:`Outcome`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from data.calibration import ScoreScale
from data.errors import UserError
from data.recording import Recording
from eval.trajectory_io import Trajectory
from localization.policies import make_policy

if TYPE_CHECKING:
    from localization.ekf import Result


class Source(Protocol):
    """What a method asks of a recording before it runs (``eval.ablation.plan.Item``)."""

    simulated: bool
    has_odometry: bool


class Inputs(Protocol):
    """What a run reads besides the recording (``eval.ablation.plan.Unit``)."""

    model: str  # the detector's file ('' for none)
    residual_scale: ScoreScale | None
    sigma_band: float  # the filter's range sigma's band (localization.ekf.Config.sigma_band)


@dataclass(frozen=True)
class Outcome:
    """What a method gives the metrics: the trajectory, the NIS of used ranges, restarts."""

    trajectory: Trajectory
    nis: np.ndarray | None = None
    reinitialisations: int = 0


SMOOTHED = " smoothed"


class FilterPolicy:
    """A covariance policy run through the EKF (``localization.policies``). Its name may give the
    motion model after ``@`` (``gating@odometry+calib+offset``; else ``auto``) and end in
    ``SMOOTHED``: the run then is the Rauch-Tung-Striebel smoothing of that filter's run
    (``localization.smoother``; the forward pass's decisions, the smoothed states and covariances)."""

    logged = True  # drawn in Rerun

    def __init__(self, name: str):
        from localization.ekf import choose_motion

        self.smoothed = name.endswith(SMOOTHED)
        self.policy, _, motion = name.removesuffix(SMOOTHED).partition("@")
        self.chain = make_policy(self.policy)
        self.motion = motion or "auto"
        try:
            choose_motion(self.motion)  # the filter's own check of the name
        except UserError as e:
            raise UserError(f"'{name}': {e}") from None
        try:
            choose_motion(self.motion, has_odometry=False)  # and its rule of what runs without odometry
            self.needs_odometry = False
        except UserError:
            self.needs_odometry = True

    @property
    def needs_model(self) -> bool:
        """It reads the detector: its error estimates or its radio map."""
        return "novelty" in self.chain.reads or self.chain.uses_map

    @property
    def reads_residual(self) -> bool:
        return "residual" in self.chain.reads

    @property
    def reads_novelty(self) -> bool:
        """It reads the detector's error estimates (a novelty policy, whatever its rule)."""
        return "novelty" in self.chain.reads

    @property
    def reads_score(self) -> bool:
        """It reads an error estimate for every range (novelty's or the residual's): a score panel."""
        return bool(self.chain.reads)

    def variants(self, variants: Sequence[str], item: Source) -> list[str]:
        """The detector variants it runs with on a recording; [] where it cannot run: the oracles
        need the simulator's truth, a real recording's room has no nominal map to train on, and a
        motion model that reads odometry needs the recording's."""
        if (self.chain.needs_truth or self.needs_model) and not item.simulated:
            return []
        if self.needs_odometry and not item.has_odometry:
            return []
        return list(variants) if self.needs_model else ["-"]

    def localize(self, rec: Recording, unit: Inputs) -> Result:
        """The unit's run of this policy (and motion model; smoothed, if so named)."""
        from eval.pipeline import run
        from localization.ekf import Config
        from localization.smoother import smooth
        from novelty.detector import EPSNoDe

        det = EPSNoDe.load(unit.model) if unit.model else None
        res = run(
            rec, self.policy, det, Config(motion=self.motion, sigma_band=unit.sigma_band), residual=unit.residual_scale
        )
        return smooth(rec, res) if self.smoothed else res

    def run(self, rec: Recording, unit: Inputs) -> Outcome:
        res = self.localize(rec, unit)
        nis = res.diagnostics["nis"][res.diagnostics["used"] == 1]
        trajectory = Trajectory(res.t, res.position[:, :2], res.heading, res.position_cov)
        return Outcome(trajectory, nis, len(res.events["reinitialisations"]))


class Baseline:
    """A method without the filter; its ``track`` gives times and positions."""

    needs_model = reads_residual = reads_novelty = logged = needs_odometry = False

    def variants(self, variants: Sequence[str], item: Source) -> list[str]:
        return [] if self.needs_odometry and not item.has_odometry else ["-"]

    def run(self, rec: Recording, unit: Inputs) -> Outcome:
        t, p = self.track(rec)
        return Outcome(Trajectory(t, p[:, :2], np.zeros(len(t)), None))


class DeadReckoning(Baseline):
    """Odometry alone, from where the plain filter initialised (its first estimate)."""

    needs_odometry = True

    def track(self, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        from eval.pipeline import run
        from localization.baselines import dead_reckoning

        ref = run(rec, "fixed")
        return dead_reckoning(rec, np.array([ref.x[0, 0], ref.x[0, 1], ref.heading[0]]), ref.t[0])


class Multilateration(Baseline):
    """Gauss-Newton fixes alone."""

    def track(self, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        from localization.baselines import multilateration_track

        return multilateration_track(rec)


# The robust tricks that need no learning: what a novelty policy has to beat (the best of them).
CLASSICAL = ("gating", "robust", "residual")

BASELINES: dict[str, Baseline] = {"odometry-only": DeadReckoning(), "multilateration": Multilateration()}


def method(name: str) -> FilterPolicy | Baseline:
    """What a name in ``policies`` runs: a baseline, else a filter policy (which checks the name)."""
    return BASELINES[name] if name in BASELINES else FilterPolicy(name)
