"""The EKF: equivalence with filterpy, consistency, faults, initialisation and recovery, real data."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from data import ODOMETRY, RANGES, Recording, make_table
from data.sim import simulate_trajectory
from eval.metrics import in_band, nees
from localization.ekf import EKF, FilterpyEKF, localize
from localization.models import DiffDrive, OdometryInput
from localization.policies import Context, Decision, Gating, Robust, calibrate_alpha, make_policy


@pytest.fixture(scope="module")
def nominal_runs():
    return [simulate_trajectory("nominal", seed, duration=120.0) for seed in (2000, 2001)]


def position_errors(rec: Recording, res) -> np.ndarray:
    gt = rec.ground_truth
    return np.column_stack(
        [res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y)]
    )


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), steps=st.integers(5, 60))
def test_engine_matches_filterpy_and_keeps_P_positive_definite(seed: int, steps: int) -> None:
    rng = np.random.default_rng(seed)
    motion = DiffDrive()
    x0 = np.array([rng.uniform(0, 5), rng.uniform(0, 5), rng.uniform(-np.pi, np.pi)])
    P0 = np.diag(rng.uniform(0.01, 1.0, 3))
    ours, ref = EKF(x0, P0), FilterpyEKF(x0, P0)
    anchor = np.array([rng.uniform(-3, 8), rng.uniform(-3, 8), 2.0])
    for _ in range(steps):
        u = OdometryInput(rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), 1e-4, 1e-3)
        dt = rng.uniform(0.005, 0.5)
        for f in (ours, ref):
            f.predict(*motion.predict(f.x, u, dt))
        h = float(np.linalg.norm(np.array([ours.x[0], ours.x[1], 0.3]) - anchor))
        H = np.array([[(ours.x[0] - anchor[0]) / h, (ours.x[1] - anchor[1]) / h, 0.0]])
        y, R = rng.normal(0, 0.3), rng.uniform(1e-4, 1.0)
        ours.update(y, H, R)
        ref.update(y, H, R)
        np.testing.assert_allclose(ours.x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ours.P, ref.P, rtol=0, atol=1e-9)
        assert np.allclose(ours.P, ours.P.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(ours.P) > 0)


@pytest.mark.parametrize("policy", ["fixed", "gating", "robust"])
def test_localize_matches_filterpy_on_a_recording(policy: str) -> None:
    rec = simulate_trajectory("case-b", 7, duration=40.0)
    a = localize(rec, policy)
    b = localize(rec, policy, engine=FilterpyEKF)
    assert len(a.t) == len(b.t) > 1000
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-9)


def test_nominal_consistency(nominal_runs) -> None:
    for rec in nominal_runs:
        res = localize(rec, "fixed")
        e = position_errors(rec, res)
        assert in_band(nees(e, res.P[:, :2, :2]), 2) >= 0.90
        d = res.diagnostics
        assert in_band(d["nis"][d["used"] == 1], 1) >= 0.90
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.05
        assert res.events["reinitialisations"] == []


def test_initialisation_does_not_use_ground_truth(nominal_runs) -> None:
    rec = nominal_runs[0]
    blind = Recording(rec.anchors, rec.ranges, rec.odometry, None, None, rec.cir, dict(rec.meta))
    a, b = localize(rec, "fixed"), localize(blind, "fixed")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.events["initialised_at"] < 5.0
    # The heading comes from the first metres of motion: within a few degrees of the truth.
    gt = rec.ground_truth
    yaw0 = np.interp(a.t[0], gt.t, np.unwrap(gt.yaw))
    assert abs(np.angle(np.exp(1j * (a.heading[0] - yaw0)))) < np.radians(20)


def test_faults_are_handled(nominal_runs) -> None:
    rec = nominal_runs[1]
    r, o = rec.ranges, rec.odometry
    # A 10 s UWB outage, ranges from an unknown anchor, a range stamped in the past, NaN odometry.
    keep = ~((r.t > 40) & (r.t < 50))
    cols = {k: v[keep].copy() for k, v in r.columns.items()}
    cols["anchor_id"][::97] = 99
    cols["t"][500] = cols["t"][499] - 1.0
    odo = {k: v.copy() for k, v in o.columns.items()}
    odo["v_right"][1000:1010] = np.nan
    bad = Recording(
        rec.anchors,
        make_table(RANGES, **cols),
        make_table(ODOMETRY, **odo),
        rec.ground_truth,
        None,
        rec.cir,
        dict(rec.meta),
    )
    res = localize(bad, "fixed")
    ev = res.events
    assert ev["unknown_anchor"] == len(cols["t"][::97])
    assert ev["time_backwards"] >= 1
    assert ev["nonfinite_odometry"] == 10
    # During the outage the filter coasts on odometry: its covariance grows, the error stays bounded.
    gap = (res.t > 40.5) & (res.t < 50)
    trace = res.P[gap, 0, 0] + res.P[gap, 1, 1]
    assert trace[-1] > 3 * trace[0]
    e = np.linalg.norm(position_errors(bad, res), axis=1)
    assert e[gap].max() < 0.5
    assert np.sqrt(np.mean(e[res.t > 55] ** 2)) < 0.05  # and recovers once ranges return


def test_divergence_is_detected_and_recovered() -> None:
    rec = simulate_trajectory("nominal", 11, duration=80.0)
    r, o = rec.ranges, rec.odometry
    # Wheels slip: odometry says "standing" for 12 s while the robot drives on, and UWB is out meanwhile.
    keep = ~((r.t > 30) & (r.t < 42))
    odo = {k: v.copy() for k, v in o.columns.items()}
    stuck = (o.t > 30) & (o.t < 42)
    odo["v_right"][stuck] = 0.0
    odo["v_left"][stuck] = 0.0
    bad = Recording(
        rec.anchors, r.select(keep), make_table(ODOMETRY, **odo), rec.ground_truth, None, rec.cir, dict(rec.meta)
    )
    res = localize(bad, "gating")
    assert any(t > 42 for t in res.events["reinitialisations"])
    e = np.linalg.norm(position_errors(bad, res), axis=1)
    assert e[(res.t > 30) & (res.t < 43)].max() > 1.0  # it really was lost
    assert np.sqrt(np.mean(e[res.t > 55] ** 2)) < 0.1  # and found again


def test_constant_velocity_model_without_odometry(nominal_runs) -> None:
    rec = nominal_runs[0]
    no_odo = Recording(rec.anchors, rec.ranges, None, rec.ground_truth, None, rec.cir, dict(rec.meta))
    res = localize(no_odo, "fixed")
    assert res.motion == "cv2d" and res.x.shape[1] == 4
    assert np.sqrt(np.mean(np.sum(position_errors(no_odo, res) ** 2, axis=1))) < 0.1
    res3 = localize(no_odo, "fixed", config=__import__("localization.ekf", fromlist=["Config"]).Config(motion="cv3d"))
    assert res3.motion == "cv3d" and res3.x.shape[1] == 6


def test_policies_known_answers() -> None:
    ctx = Context(z=5.0, y=1.0, S0=0.01, sigma2=0.0025)
    d0 = Decision(0.0025)
    g = Gating(0.99)
    assert g.threshold == pytest.approx(chi2.ppf(0.99, 1))
    assert not g(ctx, d0).use and g(Context(5.0, 0.01, 0.01, 0.0025), d0).use
    robust = Robust()(ctx, d0)
    assert robust.R > 10 * d0.R  # a 1 m outlier is strongly down-weighted
    assert Robust()(Context(5.0, 0.01, 0.01, 0.0025), d0).R == pytest.approx(d0.R)  # inliers untouched
    nov = make_policy("novelty+gating", alpha_novelty=2.0)
    d = nov(Context(5.0, 1.0, 0.01, 0.0025, score=0.5), d0)
    assert d.R == pytest.approx(0.0025 + 1.0) and d.use  # inflated first, so the gate lets it through
    assert make_policy("novelty+bias")(Context(5.0, 1.0, 0.01, 0.0025, score=0.5, residual=0.4), d0).bias == 0.4
    assert make_policy("oracle")(Context(5.0, 1.0, 0.01, 0.0025, true_bias=0.7), d0).bias == 0.7
    assert calibrate_alpha(np.array([0.01] * 95 + [1.0] * 5), 0.05) == pytest.approx(
        0.05 / np.percentile(np.array([0.01] * 95 + [1.0] * 5), 95)
    )


def test_labyrinth_policies_run(labyrinth_dir) -> None:
    from data.importers import import_labyrinth
    from localization.baselines import dead_reckoning, multilateration_track

    rec = import_labyrinth(labyrinth_dir)
    gt = rec.ground_truth
    out = {}
    for policy in ("fixed", "gating", "robust", "residual"):
        res = localize(rec, policy)
        out[policy] = np.sqrt(np.mean(np.sum(position_errors(rec, res) ** 2, axis=1)))
    t, p = multilateration_track(rec)
    multi = np.sqrt(np.mean((p[:, 0] - np.interp(t, gt.t, gt.x)) ** 2 + (p[:, 1] - np.interp(t, gt.t, gt.y)) ** 2))
    res = localize(rec, "fixed")
    t, p = dead_reckoning(rec, np.array([res.x[0, 0], res.x[0, 1], res.heading[0]]), res.t[0])
    odo = np.sqrt(np.mean((p[:, 0] - np.interp(t, gt.t, gt.x)) ** 2 + (p[:, 1] - np.interp(t, gt.t, gt.y)) ** 2))
    assert all(v < 0.3 for v in out.values()), out
    assert min(out.values()) < multi < odo  # fusion beats either sensor alone
