"""The EKF: equivalence with filterpy, consistency, faults, initialisation and recovery, real data."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from data import ODOMETRY, RANGES, Recording, RecordingError, UserError, load_recording, make_table
from data.calibration import ScoreScale, calibrate, calibrate_scores, estimated_error, nominal_q95
from data.sim import simulate_trajectory
from eval.evaluate import run_metrics
from eval.metrics import in_band, nees
from eval.pipeline import localize_files, run
from eval.platform_study import THREE_TAGS
from eval.trajectory_io import read_trajectory
from localization import kernel
from localization.ekf import Config, choose_motion, localize
from localization.models import MOTIONS, OdometryInput, range_model
from localization.policies import Context, Gating, make_policy
from localization.ranges import ResidualScorer
from localization.reference import FilterpyEKF, filterpy_replay
from tests.helpers import heading_errors, position_errors


@pytest.fixture(scope="module")
def nominal_runs():
    return [simulate_trajectory("nominal", seed, duration=120.0) for seed in (2000, 2001)]


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    steps=st.integers(5, 60),
    motion_name=st.sampled_from(sorted(MOTIONS)),
)
def test_compiled_steps_match_the_numpy_models_and_filterpy(seed: int, steps: int, motion_name: str) -> None:
    """The compiled predict and update against models.py in numpy and filterpy's EKF; P stays SPD."""
    rng = np.random.default_rng(seed)
    motion = choose_motion(motion_name)
    dim = motion.dim
    x0 = rng.uniform(-1, 5, dim)
    P0 = np.diag(rng.uniform(0.01, 1.0, dim))
    x, P = x0.copy(), P0.copy()
    ref = FilterpyEKF(x0, P0)
    anchor = np.array([rng.uniform(-3, 8), rng.uniform(-3, 8), 2.0])
    for _ in range(steps):
        u = OdometryInput(rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), 1e-4, 1e-3, rng.uniform(-1e-5, 1e-5))
        dt = rng.uniform(0.005, 0.5)
        motion.compiled(x, P, u.vector(), dt, motion.params())
        ref.predict(*motion.predict(ref.x, u if motion.uses_odometry else None, dt))
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, ref.P, rtol=0, atol=1e-9)
        arm = rng.uniform(-0.5, 0.5, 2)  # the tag's lever arm (turned by a heading state, if any)
        arm = arm if motion.index.heading >= 0 else np.zeros(2)
        h, H = range_model(x, anchor, motion, 0.3, arm)
        H_c = np.full(dim, np.nan)
        h_c = kernel.range_model(x, anchor, motion.index.array(), np.r_[arm, 0.3], H_c)
        assert h_c == pytest.approx(h, abs=1e-9) and np.allclose(H_c, H[0], rtol=0, atol=1e-9)
        y, R = rng.normal(0, 0.3), rng.uniform(1e-4, 1.0)
        held = motion.index.offset if rng.uniform() < 0.3 else -1  # the offset given no gain
        before = x.copy()
        PHt = np.full(dim, np.nan)
        S = kernel.innovation_variance(P, H[0], PHt) + R
        kernel.update(x, P, y, H[0], PHt, S, R, kernel.new_work(dim), held)
        if held >= 0:
            ref.update_holding(y, H, R, held)
            assert x[held] == before[held]  # not moved
        else:
            ref.update(y, H, R)
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, ref.P, rtol=0, atol=1e-9)
        assert np.allclose(P, P.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("offset", [0.0, 0.15])
@pytest.mark.parametrize("policy", ["fixed", "gating", "robust", "novelty+bias"])
def test_localize_matches_a_plain_filterpy_loop_on_a_recording(policy: str, offset: float) -> None:
    """The default model carries the range offset: closed (held out) on the simulator's ranges, and
    opened, moved and held on ranges that run ``offset`` long."""
    rec = simulate_trajectory("case-b", 7, duration=40.0)
    rec = replace(rec, ranges=rec.ranges.with_columns(range=rec.ranges.range + offset))
    noise = np.random.default_rng(7).normal(0, 0.05, len(rec.ranges))
    errors = 3.0 * np.abs(noise)  # any error estimates: the replay takes the decisions as they were
    a = localize(rec, policy, {"novelty": lambda rows: errors})
    x, P = filterpy_replay(rec, a)
    assert len(a.t) > 1000 and np.sum(a.diagnostics["used"]) > 500
    codes = set(np.unique(a.diagnostics["offset"][a.diagnostics["used"] == 1]))
    if policy != "novelty+bias":  # (whose made-up bias corrections move the ranges' mean)
        # Held: an outlier used (the gate rejects those first).
        held = {kernel.OFFSET_HELD} if policy in ("fixed", "robust") else set()
        opened = {kernel.OFFSET_CLOSED, kernel.OFFSET_OPENED, kernel.OFFSET_MOVED} | held
        assert codes == (opened if offset else {kernel.OFFSET_CLOSED}), codes
    if policy == "gating":
        assert np.sum(a.diagnostics["used"] == 0) > 10  # decisions that matter are replayed too
    np.testing.assert_allclose(a.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.P, P, rtol=0, atol=1e-9)


@pytest.mark.parametrize("motion", ["cv2d+offset", "cv3d+offset", "cvturn+offset"])
def test_the_process_noise_modes_match_filterpy(motion: str) -> None:
    """Without odometry the default's process noise has two modes (an interacting multiple model):
    one filterpy filter per mode, the mixing, mode probabilities and mixture in numpy
    (``reference.filterpy_replay``) give the run's states to 1e-9 - with the offset opened and moved,
    ranges gated away, and an 8 s gap in the ranges after which they come impossibly short (the modes
    still weigh them all, those by the outliers' density where it is larger: with them left out the
    replay is 0.1-1.8 m off the run). A robot that drives straight and turns needs both modes; the
    odometry models have none."""
    rec = simulate_trajectory("case-b", 3, duration=40.0, tags=THREE_TAGS if motion.startswith("cvturn") else None)
    r = rec.ranges
    kept = np.flatnonzero((r.t < 20.0) | (r.t > 28.0))
    rec = replace(rec, odometry=None, ranges=r.select(kept).with_columns(range=r.range[kept] + 0.15))
    res = localize(rec, "gating", config=Config(motion=motion))
    assert res.modes is not None and res.modes.steady.name == res.motion.name
    d = res.diagnostics
    assert np.sum(d["used"] == 0) > 10 and np.sum(d["plausible"] == 0) > 10
    if motion == "cv2d+offset":  # (the others' start takes longer to settle: no offset opens in 40 s)
        assert {kernel.OFFSET_MOVED, kernel.OFFSET_HELD} <= set(d["offset"])
    assert d["steady"].min() < 0.1 and d["steady"].max() > 0.9
    x, P = filterpy_replay(rec, res)
    np.testing.assert_allclose(res.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.P, P, rtol=0, atol=1e-9)
    assert localize(simulate_trajectory("case-b", 3, duration=5.0), "gating").modes is None


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-4, 30.0), st.floats(1e-4, 30.0), st.floats(0.5, 1e6))
def test_the_velocity_decay_composes_and_is_a_constant_velocity_for_short_steps(a: float, b: float, tau: float) -> None:
    """An integrated Ornstein-Uhlenbeck velocity (``models.velocity_decay``): predicting a then b
    seconds is predicting a + b (F(a + b) = F(b) F(a), Q(a + b) = F(b) Q(a) F(b)^T + Q(b)), across the
    switch between its series and its closed form; tau = inf is the constant velocity exactly; a
    long gap travels tau v, and the velocity's variance settles at q tau / 2 - the model's speed
    spread (``SPEED_SD``^2 at every q)."""
    from localization.models import SPEED_SD, ConstantVelocity, decay_blocks

    Fa, Qa = decay_blocks(a, tau)
    Fb, Qb = decay_blocks(b, tau)
    F, Q = decay_blocks(a + b, tau)
    np.testing.assert_allclose(F, Fb @ Fa, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(Q, Fb @ Qa @ Fb.T + Qb, rtol=1e-8, atol=1e-300)
    F, Q = decay_blocks(a, np.inf)
    np.testing.assert_array_equal(F, [[1.0, a], [0.0, 1.0]])
    np.testing.assert_allclose(Q, [[a**3 / 3, a**2 / 2], [a**2 / 2, a]], rtol=1e-15)
    F, Q = decay_blocks(1e3 * tau, tau)
    assert F[0, 1] == pytest.approx(tau) and Q[1, 1] == pytest.approx(tau / 2)
    for q in (0.05, 0.5, 5.0):
        _, _, Qm = ConstantVelocity(2, q).predict(np.zeros(4), None, 1e4)
        assert Qm[2, 2] - 1e-9 * 1e4 == pytest.approx(SPEED_SD**2, rel=1e-9)  # (less the model's jitter)


@pytest.mark.parametrize("name", ["cv2d", "cv3d+offset", "cvturn+offset"])
def test_the_still_mode_scales_only_the_learned_process_noise(name: str) -> None:
    """``MotionModel.scaled_noise`` (the reference's steady mode) is the kernel's: the parameters whose
    role is ``NOISE_SCALED`` times the factor, the others as they are."""
    from localization.models import NOISE_SCALED

    motion = MOTIONS[name](0.5)
    steady = motion.scaled_noise(1e-3)
    np.testing.assert_array_equal(
        steady.params(), np.where(motion.noise_roles() == NOISE_SCALED, 1e-3 * motion.params(), motion.params())
    )
    assert motion.params()[0] == 0.5  # (a copy: the model itself unchanged)


@pytest.mark.parametrize("policy", ["fixed", "gating"])
def test_two_tags_match_filterpy_and_make_the_heading_observable_at_a_standstill(policy: str) -> None:
    """Two tags 0.3 m apart on a robot that only turns to face its first waypoint and stands: the
    filter (lever arms in its range model) equals the filterpy replay; with one tag the heading is
    unobservable (its sd stays near 180 deg), with two it is found from the ranges alone."""
    from data.sim import load_scenario

    sc = load_scenario("nominal")
    sc = replace(sc, robot=replace(sc.robot, speed=0.0))
    two = np.array([[0.0, 0.15, 0.35], [0.0, -0.15, 0.35]])
    res, err = {}, {}
    for name, tags in (("one", None), ("two", two)):
        rec = simulate_trajectory(sc, 5, duration=30.0, tags=tags)
        res[name] = localize(rec, policy)
        err[name] = np.degrees(np.abs(heading_errors(rec, res[name])))
        if name == "two":
            x, P = filterpy_replay(rec, res[name])
            np.testing.assert_allclose(res[name].x, x, rtol=0, atol=1e-9)
            np.testing.assert_allclose(res[name].P, P, rtol=0, atol=1e-9)
    late = {k: r.t > 15.0 for k, r in res.items()}
    sd = {k: np.degrees(np.sqrt(r.P[late[k], 2, 2])) for k, r in res.items()}
    assert sd["one"].min() > 90.0  # nothing tells the heading of a standing robot with one tag
    assert sd["two"].max() < 5.0 and err["two"][late["two"]].max() < 15.0  # (the room's multipath: ~8 deg)


def test_nominal_consistency(nominal_runs) -> None:
    for rec in nominal_runs:
        res = localize(rec, "fixed")
        e = position_errors(rec, res)
        assert in_band(nees(e, res.P[:, :2, :2]), 2) >= 0.90
        d = res.diagnostics
        assert in_band(d["nis"][d["used"] == 1], 1) >= 0.90
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.05
        assert res.events["reinitialisations"] == []


def test_calibration_states_find_the_odometrys_errors(nominal_runs) -> None:
    """The simulator's wheels: radii 1 % apart, a wheel base 2 % off (its meta says by how much). The
    plain model's heading lags by a steady 3-5 deg; the calibrated one finds kappa and the turn
    scale within three of its standard deviations and 0.01 of the truth, and the lag goes. (Its NEES
    lies below the band more often than the plain model's: the errors shrink, the range sigma stays.)"""
    for rec in nominal_runs:
        o = rec.meta["odometry_truth"]
        r, left, base = o["scale_right"], o["scale_left"], o["wheel_base"]
        # turn_true = turn_odo (1 + e) + kappa d_odo, solved from how the simulator scales the wheels.
        kappa = -4 * (r - left) / (base * (r + left) ** 2)
        scale = 2 * rec.odometry.wheel_base[0] / (base * (r + left)) - 1
        plain = localize(rec, "gating", config=Config(motion="odometry+offset"))
        res = localize(rec, "gating", config=Config(motion="odometry+calib+offset"))
        k = res.motion.kappa
        for i, truth in ((k, kappa), (k + 1, scale)):
            assert abs(res.x[-1, i] - truth) < min(0.01, 3 * np.sqrt(res.P[-1, i, i])), (i, res.x[-1, i], truth)
        late = plain.t > 20.0
        lag = [np.sqrt(np.mean(heading_errors(rec, run)[late] ** 2)) for run in (plain, res)]
        assert lag[0] > np.radians(3) and lag[1] < 0.4 * lag[0], np.degrees(lag)
        e = position_errors(rec, res)
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < np.sqrt(
            np.mean(np.sum(position_errors(rec, plain) ** 2, axis=1))
        )
        # P claims no more than it has (NEES over the 97.5 % point of chi^2(2) = 7.38 at most as often).
        assert np.mean(nees(e, res.P[:, :2, :2]) > 7.38) < 0.025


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


def test_initialisation_waits_for_a_self_consistent_fix() -> None:
    # Case C, seed 4: the robot starts behind the metal column for one anchor (its ranges 2 m long).
    rec = simulate_trajectory("case-c", 4, duration=30.0)
    first = rec.ranges.t[np.abs(rec.ranges.bias) < 0.1]
    blocked_until = rec.ranges.t[(np.abs(rec.ranges.bias) > 1.0) & (rec.ranges.t < 5.0)].max()
    res = localize(rec, "gating")
    # A start from the inconsistent fix (1.2 m off) gave a heading 1.9 rad wrong and a lost filter.
    assert res.events["initialised_at"] > blocked_until > first[0]
    gt = rec.ground_truth
    err = np.hypot(res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y))
    assert np.sqrt(np.mean(err**2)) < 0.05


def test_a_sigma_told_four_times_too_large_does_not_let_an_nlos_fix_start_the_filter() -> None:
    """Case C, seed 0: from 1.1 s one anchor's ranges run 1.4-2.2 m long behind the metal column, and
    the epoch fixes with them have 0.45-0.76 m RMS - under the start's 3 sigma when sigma is told
    20 cm (four times the truth). The fixes' own RMS scale (kernel.fix_scale: ~2 cm before then)
    bounds them instead, so the start waits for a clean fix as when told the truth: the first state
    within 10 cm of the truth, and learning sigma, the ATE within 1.25 x the told-truth run's (a
    start from the NLoS fix, 1 m off, gave 5.8 x; held at 4 sigma, 5.2 x told-true)."""
    rec = simulate_trajectory("case-c", 0, duration=60.0)
    true = float(np.sqrt(rec.meta["range_variance"]))

    def ate(res):
        return float(np.sqrt(np.mean(np.sum(position_errors(rec, res) ** 2, axis=1))))

    told = localize(rec, "gating", config=Config(sigma=true, learn_noise=True))
    wide = localize(rec, "gating", config=Config(sigma=4 * true, learn_noise=True))
    assert np.hypot(*position_errors(rec, wide)[0]) < 0.1
    assert wide.events["reinitialisations"] == []
    assert ate(wide) <= 1.25 * ate(told)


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
    bad = _slipping(simulate_trajectory("nominal", 11, duration=80.0))  # (defined below)
    res = localize(bad, "gating")
    assert any(t > 42 for t in res.events["reinitialisations"])
    e = np.linalg.norm(position_errors(bad, res), axis=1)
    assert e[(res.t > 30) & (res.t < 43)].max() > 1.0  # it really was lost
    assert np.sqrt(np.mean(e[res.t > 55] ** 2)) < 0.1  # and found again


def test_constant_velocity_model_without_odometry(nominal_runs) -> None:
    rec = nominal_runs[0]
    no_odo = Recording(rec.anchors, rec.ranges, None, rec.ground_truth, None, rec.cir, dict(rec.meta))
    res = localize(no_odo, "fixed")
    assert res.motion.name == "cv2d+offset" and res.x.shape[1] == 5
    assert np.sqrt(np.mean(np.sum(position_errors(no_odo, res) ** 2, axis=1))) < 0.1
    res3 = localize(no_odo, "fixed", config=Config(motion="cv3d"))
    assert res3.motion.name == "cv3d" and res3.x.shape[1] == 6


def test_policies_known_answers() -> None:
    outlier = Context(z=5.0, y=1.0, S0=0.01, sigma2=0.0025)
    inlier = Context(5.0, 0.01, 0.01, 0.0025)
    gating = make_policy("gating")
    for p in (0.5, 0.9, 0.95, 0.99, 0.999, 0.9999):  # the standard library's quantile, to scipy's
        assert Gating(p).threshold == pytest.approx(chi2.ppf(p, 1), rel=1e-13, abs=0)
    d = gating.decide(outlier)
    assert not d.use and d.gate == f"nis {1.0 / 0.0125:.1f} > {chi2.ppf(0.99, 1):.2f}"
    assert gating.decide(inlier).use and gating.decide(inlier).gate == ""
    robust = make_policy("robust")
    assert robust.decide(outlier).R > 10 * 0.0025  # a 1 m outlier is strongly down-weighted
    assert robust.decide(inlier).R == pytest.approx(0.0025)  # inliers untouched
    # The Huber fixed point by hand: u = |y| R / (S0 + R) / sigma, w = k / u, R = sigma^2 / w.
    R = 0.0025
    for _ in range(6):
        u = 1.0 * R / (0.01 + R) / 0.05
        R = 0.0025 / min(1.0, 1.345 / u)
    assert robust.decide(outlier).R == pytest.approx(R, rel=1e-12)
    assert make_policy("robust-gm").decide(outlier).R > robust.decide(outlier).R  # redescending: harder
    nov = make_policy("novelty+gating")  # the detector's score is its error estimate [m] already
    d = nov.decide(Context(5.0, 1.0, 0.01, 0.0025, score=1.0))
    # The gate tests the range against a nominal one (S0 + sigma^2), not against the R the score
    # inflated: a 1 m innovation is rejected however much the detector expected it ...
    assert not d.use and d.gate == f"nis {1.0 / 0.0125:.1f} > {chi2.ppf(0.99, 1):.2f}"
    # ... and one that passes is weighted by sigma^2 + err^2.
    d = nov.decide(Context(5.0, 0.05, 0.01, 0.0025, score=0.3))
    assert d.use and d.R == pytest.approx(0.0025 + 0.09)
    assert nov.decide(Context(5.0, 0.01, 0.01, 0.0025, score=0.0)).R == 0.0025  # nothing unexplained: as it is
    assert nov.decide(Context(5.0, 1.0, 0.01, 0.0025)).R == 0.0025  # no score: no information
    # The residual scorer maps its raw score to metres by its calibration: 2 x (0.6 - 0.1) = 1 m.
    scale = ResidualScorer(ScoreScale(alpha=2.0, offset=0.1)).scale
    res = make_policy("residual+gating")
    d = res.decide(Context(5.0, 0.05, 0.01, 0.0025, score=float(scale.error(0.6))))
    assert d.R == pytest.approx(0.0025 + 1.0) and d.use
    assert res.decide(Context(5.0, 0.01, 0.01, 0.0025, score=float(scale.error(0.09)))).R == 0.0025  # nominal
    # The mixture (prior 0.5 on NLoS for a flagged range): the innovation decides whether the
    # score's inflation holds. log-odds of NLoS = -(y - e)^2 / 2(S + e^2) + y^2 / 2S - log((S + e^2) / S) / 2.
    mix = make_policy("novelty-mix+gating")
    S, e = 0.01 + 0.0025, 0.3

    def nlos_log_odds(y: float) -> float:
        return -0.5 * ((y - e) ** 2 / (S + e * e) - y * y / S + np.log((S + e * e) / S))

    assert nlos_log_odds(0.02) < 0 and mix.decide(Context(5.0, 0.02, 0.01, 0.0025, score=e)).R == 0.0025  # overruled
    assert nlos_log_odds(0.25) > 0
    assert mix.decide(Context(5.0, 0.25, 0.01, 0.0025, score=e)).R == pytest.approx(0.0025 + e * e)  # NLoS: inflated
    assert not mix.decide(Context(5.0, 1.0, 0.01, 0.0025, score=e)).use  # the gate still rejects
    assert mix.decide(Context(5.0, 0.25, 0.01, 0.0025, score=0.0)).R == 0.0025  # nominal score: nominal
    corrected = make_policy("novelty+bias").decide(Context(5.0, 1.0, 0.01, 0.0025, score=0.4))
    assert corrected.bias == 0.4 and corrected.R == pytest.approx(0.0025 + 0.16)  # removed, and still inflated
    assert make_policy("novelty+bias").decide(Context(5.0, 1.0, 0.01, 0.0025)).bias == 0  # no score: as it is
    assert make_policy("oracle").decide(Context(5.0, 1.0, 0.01, 0.0025, true_bias=0.7)).bias == 0.7
    with pytest.raises(UserError, match="oracle"):
        make_policy("oracle").decide(outlier)
    weighted = make_policy("oracle-r").decide(Context(5.0, 1.0, 0.01, 0.0025, true_bias=0.7))
    assert weighted.R == pytest.approx(0.0025 + 0.49) and weighted.bias == 0.0 and weighted.use
    with pytest.raises(UserError, match="oracle"):
        make_policy("oracle-r").decide(outlier)
    scores = np.r_[np.full(95, 0.01), np.full(5, 1.0), np.nan]  # NaN: no score, ignored
    assert nominal_q95(scores) == pytest.approx(np.percentile(scores[:-1], 95))
    # The rule by hand: offset = nominal q95; alpha = sum(excess * error) / sum(excess^2).
    nominal = np.linspace(0.0, 0.1, 101)
    q = nominal_q95(nominal)
    assert q == pytest.approx(0.095)
    biased = q + np.array([-0.05, 0.2, 0.5, np.nan, 1.0])  # excess 0, 0.2, 0.5, (NaN: ignored), 1.0
    errors = np.array([0.0, 0.4, 1.0, 5.0, 2.0])
    cal = calibrate(nominal, biased, errors)
    assert cal.offset == pytest.approx(q) and cal.alpha == pytest.approx(2.58 / 1.29)
    with pytest.raises(UserError, match="no synthetic error scores above"):
        calibrate(nominal, np.full(5, 0.01), errors)
    # Two scores (the detector's e_i and block score): the non-negative least-squares answer. Errors
    # made as 2 x excess_1 + 0.5 x excess_2 give back those slopes; a score that only adds noise to
    # the fit gets alpha 0, never a negative one that would shrink R below sigma^2.
    rng = np.random.default_rng(3)
    s1, s2 = rng.uniform(0, 1, 200), rng.uniform(0, 10, 200)
    x1, x2 = np.maximum(s1 - q, 0), np.maximum(s2 - 10 * q, 0)
    e1, e2 = calibrate_scores([nominal, nominal * 10], [s1, s2], 2.0 * x1 + 0.5 * x2)
    assert (e1.alpha, e1.offset, e2.alpha, e2.offset) == pytest.approx((2.0, q, 0.5, 10 * q))
    errors = 2.0 * x1 - 0.3 * x2  # plain least squares would give the second score alpha -0.3
    f1, f2 = calibrate_scores([nominal, nominal * 10], [s1, s2], errors)
    assert f2.alpha == 0.0 and f1.alpha == pytest.approx(calibrate(nominal, s1, errors).alpha)
    both = estimated_error((e1, e2), (np.array([q + 0.1, np.nan]), np.array([10 * q + 1.0, 0.0])))
    np.testing.assert_allclose(both, [0.2 + 0.5, np.nan])


def test_oracles_know_only_what_the_map_change_did(nominal_runs) -> None:
    """The oracles correct (or weight) a range by its true error only where its line of sight is
    blocked: on a nominal room they are the plain filter, to the bit."""
    rec = nominal_runs[0]
    assert np.all(rec.ranges.los == 1)  # nothing in the nominal room blocks a line of sight
    fixed = localize(rec, "fixed")
    for name in ("oracle", "oracle-r"):
        res = localize(rec, name)
        np.testing.assert_array_equal(res.position, fixed.position)
        np.testing.assert_array_equal(res.P, fixed.P)
    blocked = simulate_trajectory("case-c", 3, duration=40.0)
    r = blocked.ranges
    assert 0 < np.sum(r.los == 0) < len(r)
    d = localize(blocked, "oracle").diagnostics
    row = {(float(t), int(a)): i for i, (t, a) in enumerate(zip(r.t, r.anchor_id, strict=True))}
    i = np.array([row[(float(t), int(a))] for t, a in zip(d["t"], d["anchor_id"], strict=True)])
    np.testing.assert_array_equal(d["bias_correction"], np.where(r.los[i] == 0, r.bias[i], 0.0))
    w = localize(blocked, "oracle-r").diagnostics
    np.testing.assert_allclose(w["R"], w["sigma"] ** 2 + np.where(r.los[i] == 0, r.bias[i], 0.0) ** 2, rtol=1e-12)
    no_flag = replace(blocked, ranges=make_table(RANGES, **{k: v for k, v in r.columns.items() if k != "los"}))
    with pytest.raises(UserError, match="'bias' and 'los'"):
        localize(no_flag, "oracle")


@pytest.mark.parametrize(
    ("scenario", "policy"),
    [
        ("case-c", "fixed"),
        ("case-c", "residual"),
        ("case-c", "novelty+bias"),
        ("generate:8", "gating"),  # anchors along one wall: the fixes' side carried from chunk to chunk
        ("generate:8", "map+novelty+gating"),  # and the radio map read in the streamed loop
        ("drone", "gating"),  # no odometry: the process noise's two modes carried from chunk to chunk
    ],
)
def test_streaming_from_files_equals_the_in_memory_run(tmp_path, monkeypatch, scenario: str, policy: str) -> None:
    from eval.trajectory_io import RunWriter

    monkeypatch.setattr(RunWriter, "FLUSH_ROWS", 1000)  # the writer's held rows go out mid-run too
    flight = {"path": "flight", "twr_rate_hz": 20.0} if scenario == "drone" else {}
    rec = simulate_trajectory(scenario, 5, duration=60.0, **flight)
    rec.save(tmp_path / "rec")
    det = None
    if "novelty" in policy:
        from novelty.detector import EPSNoDe

        nominal = "nominal" if scenario == "case-c" else scenario
        det = EPSNoDe("rng", epochs=5, seed=0).fit(simulate_trajectory(nominal, 100, duration=30.0))
    res = run(load_recording(tmp_path / "rec"), policy, det)
    assert (res.modes is not None) == (scenario == "drone")
    s = localize_files(tmp_path / "rec", policy, tmp_path / "run", det, chunk_rows=333)  # many chunks
    tr = read_trajectory(tmp_path / "run")
    np.testing.assert_array_equal(tr.t, res.t)
    np.testing.assert_array_equal(tr.position, res.position[:, :2])
    for i, j in ((0, 0), (0, 1), (1, 1)):  # trajectory.csv holds P's upper triangle
        np.testing.assert_array_equal(tr.cov[:, i, j], res.P[:, i, j])
    assert s.events == res.events and s.states == len(res.t)
    assert s.ate == run_metrics(rec, tr)["ate"]


def test_an_output_rate_writes_the_first_state_of_each_period_and_the_run_is_the_same(tmp_path) -> None:
    """--output-rate thins the files, not the filter: the states written are the full run's rows at
    the first stamp of each 1/rate s, the diagnostics those of the updates among them, the ATE the
    whole run's."""
    from data.csvio import iter_columns, read_header, read_numbers

    simulate_trajectory("case-c", 4, duration=30.0).save(tmp_path / "rec")
    full = localize_files(tmp_path / "rec", "gating", tmp_path / "full", chunk_rows=500)
    thin = localize_files(tmp_path / "rec", "gating", tmp_path / "thin", chunk_rows=500, output_rate=5.0)
    assert thin.ate == full.ate and thin.states == full.states and thin.used == full.used
    a, b = read_numbers(tmp_path / "full" / "trajectory.csv"), read_numbers(tmp_path / "thin" / "trajectory.csv")
    tick = np.floor(a["t"] * 5.0)
    first = np.r_[True, tick[1:] != tick[:-1]]
    assert abs(first.sum() - 5 * (a["t"][-1] - a["t"][0])) <= 2  # five a second over the run
    for k in a:
        np.testing.assert_array_equal(b[k], a[k][first])

    def diagnostics(run: str) -> dict:
        path = tmp_path / run / "diagnostics.csv"
        return next(iter_columns(path, read_header(path), {"gate"}, 1 << 62))[0]

    da, db = diagnostics("full"), diagnostics("thin")
    np.testing.assert_array_equal(db["t"], a["t"][first][np.isin(a["t"][first], da["t"])])
    np.testing.assert_array_equal(db["nis"], da["nis"][np.isin(da["t"], db["t"])])
    tum = np.loadtxt(tmp_path / "thin" / "trajectory.tum", ndmin=2)
    np.testing.assert_array_equal(tum[:, 0], b["t"])


def test_the_compiled_gauss_newton_is_numpys_to_the_bit() -> None:
    """The fixes' Gauss-Newton, compiled, against the numpy formula it replaced (numpy's pairwise
    sums from eight anchors up, one term after another below), each epoch stopping after its first
    step below the tolerance: the same bits, 3 to 150 anchors."""
    from localization.multilateration import STEP_TOLERANCE, _gauss_newton, gauss_newton

    def numpy_fix(anchors, ranges, tag_height, x0):
        use = np.isfinite(ranges)
        r, w, x = np.where(use, ranges, 0.0), use.astype(float), np.array(x0, float)
        ax, ay, dz2 = anchors[:, 0], anchors[:, 1], (tag_height - anchors[:, 2]) ** 2
        going = np.ones(len(x), bool)
        for _ in range(10):
            dx, dy = x[:, :1] - ax, x[:, 1:] - ay
            pred = np.sqrt(dx * dx + dy * dy + dz2)
            inv = w / np.maximum(pred, 1e-6)
            jx, jy, res = dx * inv, dy * inv, (r - pred) * w
            a, b = np.sum(jx * jx, axis=1) + 1e-9, np.sum(jx * jy, axis=1)
            c, gx, gy = np.sum(jy * jy, axis=1) + 1e-9, np.sum(jx * res, axis=1), np.sum(jy * res, axis=1)
            det = a * c - b * b
            step = np.column_stack([(c * gx - b * gy) / det, (a * gy - b * gx) / det])
            x[going] += step[going]
            going &= np.any(np.abs(step) >= STEP_TOLERANCE, axis=1)
        pred = np.sqrt((x[:, :1] - ax) ** 2 + (x[:, 1:] - ay) ** 2 + dz2)
        return x, np.sqrt(np.sum(np.where(use, (r - pred) ** 2, 0.0), axis=1) / np.maximum(use.sum(axis=1), 1))

    rng = np.random.default_rng(3)
    for n in (3, 5, 7, 8, 9, 12, 16, 23, 150):
        anchors = np.column_stack([rng.uniform(0, 12, n), rng.uniform(0, 9, n), rng.uniform(1.5, 2.8, n)])
        tags = np.column_stack([rng.uniform(-2, 14, 400), rng.uniform(-2, 11, 400)])
        d = np.linalg.norm(np.c_[tags, np.full(400, 0.3)][:, None] - anchors[None], axis=2)
        d = d + rng.normal(0, 0.05, d.shape) + (rng.random(d.shape) < 0.1) * rng.uniform(0, 2, d.shape)
        d[rng.random(d.shape) < 0.2] = np.nan
        x0 = np.tile(anchors[:, :2].mean(axis=0), (400, 1))
        want = numpy_fix(anchors, d, 0.3, x0)
        got = gauss_newton(anchors, d, 0.3, x0)
        x, rms = x0.copy(), np.empty(400)
        _gauss_newton.python(anchors, d, 0.3, x, 10, rms, 0.0)  # the body interpreted: the same bits too
        for g in (got, (x, rms)):
            np.testing.assert_array_equal(g[0], want[0])
            np.testing.assert_array_equal(g[1], want[1])


@settings(max_examples=60, deadline=None)
@given(
    gaps=st.lists(st.floats(0.0, 0.4), min_size=1, max_size=60),
    slots=st.lists(st.integers(0, 4), min_size=60, max_size=60),
    window=st.floats(0.0, 1.0),
)
def test_the_compiled_epoch_matrix_reads_the_rows_latest_rows_finds(gaps, slots, window) -> None:
    """epoch_matrix, compiled, against data.epochs.latest_rows (the novelty vectors' epochs): each
    row's latest value of every slot within the window, ties of time included."""
    from data.epochs import latest_rows
    from localization.multilateration import _epoch_matrix, epoch_matrix

    t = np.cumsum(np.round(gaps, 2))  # rounded: equal stamps happen
    slot = np.array(slots[: len(t)], np.int64)
    values = np.arange(len(t), dtype=float) * 1.5
    rows, _ = latest_rows(t, slot, 5, window)
    want = np.where(rows >= 0, values[np.maximum(rows, 0)], np.nan)
    np.testing.assert_array_equal(epoch_matrix(t, slot, values, 5, window), want)
    out = np.empty((len(t), 5))
    _epoch_matrix.python(t, slot, values, window, out)
    np.testing.assert_array_equal(out, want)


def test_a_bad_row_deep_in_a_streamed_file_names_its_line_and_writes_nothing(tmp_path) -> None:
    simulate_trajectory("nominal", 3, duration=30.0).save(tmp_path / "rec")
    path = tmp_path / "rec" / "ranges.csv"
    lines = path.read_text().splitlines()
    cells = lines[900].split(",")
    cells[2] = "-1.5"
    lines[900] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match="ranges.csv line 901, column 'range': -1.5 is negative"):
        localize_files(tmp_path / "rec", "fixed", tmp_path / "run", chunk_rows=100)
    assert not (tmp_path / "run").exists() and [p.name for p in tmp_path.iterdir()] == ["rec"]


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


def test_gauss_newton_and_leave_one_out_known_answers() -> None:
    from localization.multilateration import gauss_newton, leave_one_out_residuals

    anchors = np.array([[0.0, 0.0, 2.0], [4.0, 0.0, 2.5], [0.0, 3.0, 1.5], [4.0, 3.0, 2.0]])
    tag = np.array([1.5, 1.0, 0.3])
    exact = np.linalg.norm(anchors - tag, axis=1)
    biased = exact + np.array([0.0, 0.5, 0.0, 0.0])  # anchor 2 behind an obstacle
    three = np.r_[exact[:3], np.nan]  # anchor 4 not heard
    ranges = np.vstack([exact, biased, three])
    x0 = np.tile(anchors[:, :2].mean(axis=0), (3, 1))
    p, rms = gauss_newton(anchors, ranges, tag[2], x0)
    np.testing.assert_allclose(p[[0, 2]], [tag[:2], tag[:2]], atol=1e-9)  # exact ranges: the tag itself
    assert rms[0] < 1e-9 and rms[2] < 1e-9 and rms[1] > 0.05  # the biased epoch does not fit
    loo = leave_one_out_residuals(anchors, ranges, tag[2], p)
    np.testing.assert_allclose(loo[0], 0.0, atol=1e-9)
    # Without anchor 2 the other three fix the tag exactly, so its residual is its bias; each other
    # anchor's fix includes the biased range and leaves a residual of its own.
    assert loo[1, 1] == pytest.approx(0.5, abs=1e-9)
    assert np.all(loo[1, [0, 2, 3]] > 0.01)
    assert np.all(np.isnan(loo[2]))  # three anchors: no fix without one of them


def test_the_divergence_bound_is_the_chi2_quantile() -> None:
    from localization.ekf import DIVERGENCE_NIS

    assert DIVERGENCE_NIS == float(chi2.ppf(0.99, df=1))


def _both_ways(monkeypatch, rec: Recording, policy: str, **kw):
    """``localize`` with the kernels interpreted, then compiled (``localization.jit.runs_compiled``)."""
    import localization.jit as jit

    out = []
    for compiled_loop in (False, True):
        monkeypatch.setattr(jit, "runs_compiled", lambda events, c=compiled_loop: c)
        out.append(localize(rec, policy, **kw))
    return out


def _assert_same_bits(a, b) -> None:
    for name in ("t", "x", "P"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    for k, col in a.diagnostics.items():
        assert np.array_equal(col, b.diagnostics[k], equal_nan=np.asarray(col).dtype.kind == "f"), k
    assert a.events == b.events


def _slipping(rec: Recording) -> Recording:
    """Wheels that say "standing" for 12 s while the robot drives on, UWB out meanwhile: lost, restarted."""
    r, o = rec.ranges, rec.odometry
    odo = {k: v.copy() for k, v in o.columns.items()}
    stuck = (o.t > 30) & (o.t < 42)
    odo["v_right"][stuck] = odo["v_left"][stuck] = 0.0
    keep = ~((r.t > 30) & (r.t < 42))
    return Recording(
        rec.anchors, r.select(keep), make_table(ODOMETRY, **odo), rec.ground_truth, None, rec.cir, dict(rec.meta)
    )


@pytest.mark.parametrize(
    "case",
    ["policies", "offset", "calibration", "two-tags", "no-odometry", "radio-map", "restart", "labyrinth", "flight"],
)
def test_the_interpreted_loop_gives_the_compiled_loops_bits(case: str, monkeypatch, request) -> None:
    """The loop's two ways of running (``localization.jit``) agree bit for bit - states,
    covariances, every diagnostic, the event counts - through each branch of the kernel: every
    stage of the policies, the range offset opening, lever arms, a model without heading, the
    radio map's reads, a lost filter's restart; and real ranges (Labyrinth: the start from the
    longer window's fix, the offset opening on its 10 cm); a drone's flight (3-D fixes where the
    height is unsaid, the process noise learned)."""
    from data.radiomap import fit_radio_map

    rec = simulate_trajectory("case-b", 7, duration=40.0)
    runs = []
    if case == "policies":
        errors = 3.0 * np.abs(np.random.default_rng(7).normal(0, 0.05, len(rec.ranges)))
        for policy in ("fixed", "gating", "robust", "robust-gm", "novelty+bias+gating", "oracle"):
            runs.append(_both_ways(monkeypatch, rec, policy, scorers={"novelty": lambda rows: errors}))
    elif case == "offset":
        longer = replace(rec, ranges=rec.ranges.with_columns(range=rec.ranges.range + 0.15))
        runs.append(_both_ways(monkeypatch, longer, "gating"))
        assert kernel.OFFSET_OPENED in runs[0][0].diagnostics["offset"]
    elif case == "calibration":  # with the offset opening too (state 3 before the two of calibration)
        longer = replace(rec, ranges=rec.ranges.with_columns(range=rec.ranges.range + 0.15))
        runs.append(_both_ways(monkeypatch, longer, "gating", config=Config(motion="odometry+calib+offset")))
        assert kernel.OFFSET_OPENED in runs[0][0].diagnostics["offset"]
    elif case == "two-tags":
        two = np.array([[0.0, 0.15, 0.35], [0.0, -0.15, 0.35]])
        runs.append(_both_ways(monkeypatch, simulate_trajectory("nominal", 5, duration=30.0, tags=two), "gating"))
    elif case == "no-odometry":
        runs.append(_both_ways(monkeypatch, replace(rec, odometry=None), "gating", config=Config(motion="cv3d")))
    elif case == "radio-map":
        radio_map = fit_radio_map([simulate_trajectory("nominal", s, duration=40.0) for s in (1, 2)])
        runs.append(_both_ways(monkeypatch, rec, "map+gating", radio_map=radio_map))
        assert np.any(runs[0][0].diagnostics["bias_correction"] != 0)
    elif case == "flight":
        flight = simulate_trajectory("drone", 3, path="flight", duration=30.0, twr_rate_hz=10.0)
        runs.append(_both_ways(monkeypatch, flight, "gating"))  # (the process noise's two modes)
        runs.append(_both_ways(monkeypatch, flight, "robust", config=Config(learn_noise=True)))
    elif case == "restart":
        runs.append(_both_ways(monkeypatch, _slipping(simulate_trajectory("nominal", 11, duration=80.0)), "gating"))
        assert any(t > 42 for t in runs[0][0].events["reinitialisations"])
    else:
        from data.importers import import_labyrinth

        lab = import_labyrinth(request.getfixturevalue("labyrinth_dir"))
        for policy in ("fixed", "gating", "robust", "residual"):
            runs.append(_both_ways(monkeypatch, lab, policy))
    for python, native in runs:
        _assert_same_bits(python, native)


@pytest.mark.parametrize("band", ["inf", "1.3"])
def test_a_short_log_runs_without_numba(tmp_path, band: str) -> None:
    """A log of a few hundred events is filtered without importing numba (its load costs ~1 s) - and
    with the range sigma's verdict (``sigma_band`` 1.3), whose one-line report reads its readings
    interpreted too."""
    import subprocess
    import sys

    simulate_trajectory("nominal", 3, duration=8.0).save(tmp_path / "rec")
    code = (
        "import sys; from data import load_recording; from localization.ekf import Config, localize\n"
        f"rec = load_recording({str(tmp_path / 'rec')!r})\n"
        f"res = localize(rec, 'gating', config=Config(sigma_band=float({band!r})))\n"
        "print(len(res.t), 'numba' in sys.modules, res.sigma_verdict.endswith('(sigma_band inf)'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert int(out[0]) > 100 and out[1] == "False" and out[2] == str(band == "inf")


def test_each_anchors_sigma_is_learned_from_the_log_whatever_it_was_told() -> None:
    """Told a quarter or four times the recording's sigma, the filter learns each anchor's range
    variance from its innovations (``learn_noise``, kernel.learn_noise): the learned sigmas end
    within 25 % of those learned when told the truth, and the ATE within 15 % of that run's. Held as
    told (``sigma_band`` inf), R is sigma^2 exactly, and four times too wide costs accuracy."""
    rec = simulate_trajectory("nominal", 2, duration=60.0)
    true = float(np.sqrt(rec.meta["range_variance"]))

    def ate(res):
        return float(np.sqrt(np.mean(np.sum(position_errors(rec, res) ** 2, axis=1))))

    told = localize(rec, "gating", config=Config(sigma=true, learn_noise=True))
    learned = {}
    for f in (0.25, 4.0):
        res = localize(rec, "gating", config=Config(sigma=f * true, learn_noise=True))
        learned[f] = res
        assert ate(res) <= 1.15 * ate(told), f
        end = res.diagnostics["sigma"][-200:]
        assert np.all(np.abs(end / told.diagnostics["sigma"][-200:] - 1) < 0.25), f
    held = localize(rec, "gating", config=Config(sigma=4 * true, sigma_band=math.inf))
    assert np.all(held.diagnostics["R"] == (4 * true) ** 2) and np.all(held.diagnostics["sigma"] == 4 * true)
    assert ate(held) > ate(learned[4.0])


@pytest.mark.parametrize("factor", [0.25, 4.0])
def test_the_log_overrules_a_told_sigma_four_times_off_and_the_run_goes_on_what_it_learned(factor) -> None:
    """``Config.sigma_band`` 1.3 (the default): told a quarter of the recording's sigma, the epoch fixes
    overrule it before the start (kernel.fix_verdict; a filter started on it believes ranges the
    gate then refuses), told four times it, the innovations' long-run std does (kernel.sigma_verdict);
    either way R is then each anchor's learned variance, the ATE within 1.15 x the run told the
    truth (1.03 and 1.00 x here; held as told 1.96 and 1.64 x), and the verdict says which and why."""
    rec = simulate_trajectory("generate:1003", 1, duration=60.0)
    true = float(np.sqrt(rec.meta["range_variance"]))

    def ate(res):
        return float(np.sqrt(np.mean(np.sum(position_errors(rec, res) ** 2, axis=1))))

    told = localize(rec, "gating", config=Config(sigma=true, sigma_band=1.3))
    res = localize(rec, "gating", config=Config(sigma=factor * true, sigma_band=1.3))
    held = localize(rec, "gating", config=Config(sigma=factor * true, sigma_band=math.inf))
    why = "too small" if factor < 1 else "too large"
    assert res.sigma_verdict.startswith("learned from t=") and why in res.sigma_verdict, res.sigma_verdict
    assert not np.any(res.diagnostics["sigma"][-100:] == factor * true)
    assert ate(res) <= 1.15 * ate(told) < ate(held)


def test_a_told_sigma_within_the_band_stands_exactly() -> None:
    """Told the recording's own sigma, a generated room's log agrees within the band (its white std
    smaller, its multipath persisting from range to range: the long-run std near the told): R is
    sigma^2 exactly and every state is the held run's (``sigma_band`` inf), bit for bit."""
    rec = simulate_trajectory("generate:1003", 1, duration=60.0)
    res = localize(rec, "gating")
    held = localize(rec, "gating", config=Config(sigma_band=math.inf))
    assert res.sigma_verdict.startswith("as told") and held.sigma_verdict.endswith("(sigma_band inf)")
    assert np.array_equal(res.x, held.x) and np.array_equal(res.P, held.P)


@given(rho=st.floats(0.0, 0.75), seed=st.integers(0, 2**32 - 1))
@settings(max_examples=25, deadline=None)
def test_the_long_run_factor_reads_the_innovations_lag_one_correlation(rho: float, seed: int) -> None:
    """kernel.learn_noise's correlation sums on an AR(1) sequence of innovations (S0 = 0, so S is the
    learned variance): long_run_factor reads (1 + rho) / (1 - rho) within the sampling error of a
    ~100-range window, and 1 for white innovations (rho = 0, the factor's floor)."""
    rng = np.random.default_rng(seed)
    anchors = np.zeros(1, kernel.ANCHOR_DTYPE)
    kernel.forget_noise.py_func(anchors, 10.0, 0.05)
    c = np.zeros(1, kernel.CONFIG_DTYPE)[0]
    c["noise_forget"], c["noise_clip"] = 1.0 - 1.0 / 100.0, 3.0
    e = 0.0
    for _ in range(3000):
        e = rho * e + np.sqrt(1.0 - rho * rho) * rng.normal(0.0, 0.05)
        kernel.learn_noise.py_func(anchors[0], e, 0.0, c)
    got = kernel.long_run_factor.py_func(anchors[0])
    r = anchors[0]["noise_c1"] / anchors[0]["noise_c0"]
    assert abs(r - rho) < 0.3, (r, rho)
    assert got >= 1.0 and abs(np.log(got) - np.log((1 + max(r, 0.0)) / (1 - max(r, 0.0)))) < 1e-9


@pytest.mark.parametrize("seed", [2, 3])
def test_the_learned_sigma_forgets_the_ranges_from_before_the_offset_opened(seed: int) -> None:
    """Every range 12 cm long (Labyrinth's ranges run ~10 cm long), ~60 ranges per anchor: the
    innovations before the range offset opens carry it, and kept they would double two anchors'
    learned sigma to the end of the log (2.0-2.6 x on these seeds); forgotten when it opens, each
    anchor's learned sigma ends within 30 % of the same log's without the offset."""
    rec = simulate_trajectory("nominal", seed, duration=60.0, twr_rate_hz=4.0)
    long = replace(rec, ranges=rec.ranges.with_columns(range=rec.ranges.range + 0.12))
    config = Config(sigma=float(np.sqrt(rec.meta["range_variance"])), learn_noise=True)

    def learned(r) -> tuple[np.ndarray, bool]:
        dg = localize(r, "gating", config=config).diagnostics
        ids = np.unique(dg["anchor_id"])
        return np.array([dg["sigma"][dg["anchor_id"] == i][-1] for i in ids]), bool(np.any(dg["offset"] == 1.0))

    (plain, _), (offset, opened) = learned(rec), learned(long)
    assert opened
    assert np.all(np.abs(offset / plain - 1) < 0.3), offset / plain


def test_several_tags_without_odometry_run_the_turn_rate_model_and_find_the_heading(tmp_path, capsys) -> None:
    """Three tags on a robot without odometry: ``auto`` says it runs the constant-turn-rate model
    and why; the heading comes from the lever arms (RMS < 0.25 rad after the first 5 s), the run equals
    the filterpy replay, and the ATE is below that of the body-point tag's ranges alone."""
    from eval.platform_study import THREE_TAGS, centre_tag_alone
    from tests.helpers import run_cli

    bare = replace(simulate_trajectory("nominal", 4, duration=60.0, tags=THREE_TAGS), odometry=None)
    res = localize(bare, "gating")
    assert res.motion.name == "cvturn+offset"
    late = res.t > res.t[0] + 5.0
    assert np.sqrt(np.mean(heading_errors(bare, res)[late] ** 2)) < 0.25
    x, P = filterpy_replay(bare, res)
    np.testing.assert_allclose(res.x, x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.P, P, rtol=0, atol=1e-9)
    one = centre_tag_alone(bare)
    single = localize(one, "gating")
    assert single.motion.name == "cv2d+offset"

    def ate(rec, r):
        return np.sqrt(np.mean(np.sum(position_errors(rec, r) ** 2, axis=1)))

    assert ate(bare, res) < ate(one, single)
    bare.save(tmp_path / "rec")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0, err
    assert "motion auto: cvturn+offset (tags off the body's point and no odometry" in out


def test_chained_fixes_are_the_independent_ones() -> None:
    """Fixes of consecutive epochs along a path, each started from the one before's (``follow``),
    are those from the centroid to a nanometre wherever they fit their ranges; an outlying epoch's
    (an NLoS range in it: the fix the filter does not trust, where ten steps leave Gauss-Newton
    short of a minimum from either start) fits as badly, and the next one starts from its own x0
    again and gets the same fix too."""
    from localization.multilateration import gauss_newton

    rng = np.random.default_rng(5)
    anchors = np.array([[0.0, 0.0, 2.0], [8.0, 0.0, 2.2], [8.0, 6.0, 1.9], [0.0, 6.0, 2.1], [4.0, 3.0, 2.6]])
    s = np.linspace(0, 2 * np.pi, 500)
    tags = np.column_stack([4 + 3 * np.cos(s), 3 + 2 * np.sin(s), np.full(500, 0.3)])
    d = np.linalg.norm(tags[:, None] - anchors[None], axis=2) + rng.normal(0, 0.05, (500, 5))
    d[::37, 2] += 3.0  # NLoS epochs: their fixes are metres off, and the next is not started from them
    x0 = np.tile(anchors[:, :2].mean(axis=0), (500, 1))
    alone, rms_alone = gauss_newton(anchors, d, 0.3, x0)
    chained, rms_chained = gauss_newton(anchors, d, 0.3, x0, follow=0.15)
    fits = rms_alone < 0.15
    assert not fits[::37].any() and fits.mean() > 0.9
    np.testing.assert_allclose(chained[fits], alone[fits], atol=1e-9, rtol=0)
    np.testing.assert_allclose(rms_chained[fits], rms_alone[fits], atol=1e-9, rtol=0)
    assert np.all(rms_chained[~fits] > 0.15)
