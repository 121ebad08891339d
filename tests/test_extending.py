"""A motion model and a policy added from outside the package, as CONTRIBUTING.md shows: each is
one class and one registry line, and the filter, the CLI and the reference replay take them."""

from __future__ import annotations

import numpy as np
import pytest

from data.sim import simulate_trajectory
from eval.cli import main
from localization.ekf import Config, localize
from localization.jit import kernel
from localization.models import MOTIONS, ConstantVelocity, MotionModel, StateIndex, predict_signature
from localization.policies import POLICIES, Policy, PolicyInputs
from localization.reference import filterpy_replay


@kernel(predict_signature)
def _predict_random_walk(x, P, u, dt, params):
    for i in range(x.shape[0]):
        P[i, i] += params[0] * dt


class RandomWalk(MotionModel):
    """State [x, y]: the tag wanders, q [m^2/s] per axis - the smallest model there is."""

    name = "toy-walk"
    dim = 2
    index = StateIndex(x=0, y=1)
    compiled = staticmethod(_predict_random_walk)

    def __init__(self, q: float = 0.05):
        self.q = q

    def params(self) -> np.ndarray:
        return np.array([self.q])

    def predict(self, x, u, dt):
        return np.array(x, float), np.eye(2), np.eye(2) * self.q * dt


class ExtraVariance(Policy):
    """Adds (0.1 m)^2 to every range: a state-independent policy needs only ``columns``."""

    name = "toy-extra"

    def columns(self, inputs: PolicyInputs):
        return np.full(len(inputs), 0.01), np.zeros(len(inputs))


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(MOTIONS, "toy-walk", lambda q_cv: RandomWalk())
    monkeypatch.setitem(POLICIES, "toy-extra", ExtraVariance)


def test_a_toy_motion_model_runs_in_the_filter_and_matches_filterpy(registered) -> None:
    rec = simulate_trajectory("nominal", 3, duration=20.0)
    res = localize(rec, "gating", config=Config(motion="toy-walk"))
    assert res.motion.name == "toy-walk" and res.x.shape[1] == 2
    assert np.isnan(res.heading).all()  # a model without a heading reports none
    gt = rec.ground_truth
    err = np.hypot(res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y))
    assert np.sqrt(np.mean(err**2)) < 0.3  # ranges alone carry a random walk
    x, P = filterpy_replay(rec, res)
    np.testing.assert_allclose(res.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.P, P, rtol=0, atol=1e-9)
    # A model that is not driven by odometry starts at the first self-consistent fix, as cv2d does.
    cv = localize(rec, "gating", config=Config(motion="cv2d"))
    assert res.t[0] == cv.t[0] and isinstance(cv.motion, ConstantVelocity)


def test_a_toy_policy_runs_from_the_command_line(registered, tmp_path, capsys) -> None:
    simulate_trajectory("nominal", 4, duration=15.0).save(tmp_path / "rec")
    assert main(["localize", str(tmp_path / "rec"), "--policy", "toy-extra+gating", "--out", str(tmp_path / "a")]) == 0
    assert main(["localize", str(tmp_path / "rec"), "--policy", "gating", "--out", str(tmp_path / "b")]) == 0
    assert main(["localize", str(tmp_path / "rec"), "--motion", "toy-walk", "--out", str(tmp_path / "c")]) == 0
    capsys.readouterr()
    import csv

    with open(tmp_path / "a" / "diagnostics.csv") as f:
        rows = list(csv.DictReader(f))
    # The toy adds 0.01 to the range variance the run went on (the told 5 cm, or the learned one once
    # the log overruled it: the `sigma` column), and the gate saw that R.
    assert np.allclose([float(r["R"]) for r in rows], [float(r["sigma"]) ** 2 + 0.01 for r in rows])
    with open(tmp_path / "c" / "trajectory.csv") as f:
        row = next(csv.DictReader(f))
    # No heading state: no heading and no heading covariance (not the state's last entry, y).
    assert row["theta"] == "nan" and row["cov_thetatheta"] == "nan", row
