"""A filter that never runs away: after a kidnap, an outage, gross outliers or a burst of biased
ranges, every policy's estimate is back inside its own 2-sigma ellipse of the truth within 5 s."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data import ODOMETRY, RANGES, make_table
from data.sim import load_scenario, simulate_trajectory
from localization import kernel
from localization.ekf import localize

POLICIES = ["fixed", "gating", "robust", "residual"]


@pytest.fixture(scope="module")
def run():
    return simulate_trajectory("nominal", 21, duration=90.0)


def mahalanobis(rec, res) -> tuple[np.ndarray, np.ndarray]:
    """Per state: the position error's Mahalanobis distance under the state's own covariance, and its norm."""
    gt = rec.ground_truth
    e = np.column_stack(
        [res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y)]
    )
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.P[:, :2, :2]), e)
    return np.sqrt(d2), np.linalg.norm(e, axis=1)


def assert_recovers(rec, res, t_end: float, undisturbed, within: float = 5.0) -> None:
    """Inside the 2-sigma ellipse at some state within ``within`` s of ``t_end``; for the rest of the
    run inside it as often as the same filter on the undisturbed run (``undisturbed``: its recording
    and result) over the same span, less 0.05; and for the 5 s after, the error small. (A consistent
    filter is inside 86 % of the time, but its errors correlate over seconds: undisturbed, on the
    learned range sigma, its 5 s windows on this run range 60-100 %, so a bar on one window would
    fail a consistent filter, and pass one only as long as it is too wide.)"""
    d, err = mahalanobis(rec, res)
    first = (res.t >= t_end) & (res.t <= t_end + within)
    assert np.any(d[first] <= 2.0), f"not back inside 2 sigma within {within} s (best {d[first].min():.1f} sigma)"
    d_ref, _ = mahalanobis(*undisturbed)
    inside, inside_ref = (
        np.mean(d[res.t > t_end + within] <= 2.0),
        np.mean(d_ref[undisturbed[1].t > t_end + within] <= 2.0),
    )
    assert inside >= inside_ref - 0.05, f"{inside:.0%} inside 2 sigma after, undisturbed {inside_ref:.0%}"
    assert np.max(err[(res.t > t_end + within) & (res.t <= t_end + within + 5.0)]) < 0.3


@pytest.fixture(scope="module")
def undisturbed(run):
    """Per policy, the undisturbed run and its result (:func:`assert_recovers` compares with it)."""
    cache = {}

    def result(policy: str):
        if policy not in cache:
            cache[policy] = (run, localize(run, policy))
        return cache[policy]

    return result


def _with(rec, ranges=None, odometry=None):
    return replace(rec, ranges=ranges or rec.ranges, odometry=odometry or rec.odometry)


@pytest.mark.parametrize("policy", POLICIES)
def test_kidnap(run, undisturbed, policy: str) -> None:
    """The robot is carried about 5 m while its wheels say it stands and no range comes."""
    gt = run.ground_truth
    path = np.r_[0.0, np.cumsum(np.hypot(np.diff(gt.x), np.diff(gt.y)))]
    t1 = 40.0
    t2 = float(np.interp(np.interp(t1, gt.t, path) + 5.0, path, gt.t))
    r, o = run.ranges, run.odometry
    odo = {k: v.copy() for k, v in o.columns.items()}
    carried = (o.t > t1) & (o.t < t2)
    odo["v_right"][carried] = 0.0
    odo["v_left"][carried] = 0.0
    rec = _with(run, r.select(~((r.t > t1) & (r.t < t2))), make_table(ODOMETRY, **odo))
    res = localize(rec, policy)
    d, err = mahalanobis(rec, res)
    assert np.max(err[(res.t > t1) & (res.t <= t2)]) > 1.0  # it really was lost
    assert_recovers(rec, res, t2, undisturbed(policy))


@pytest.mark.parametrize("policy", POLICIES)
def test_a_30_s_outage(run, undisturbed, policy: str) -> None:
    r = run.ranges
    rec = _with(run, r.select(~((r.t > 30.0) & (r.t < 60.0))))
    assert_recovers(rec, localize(rec, policy), 60.0, undisturbed(policy))


@pytest.mark.parametrize("policy", POLICIES)
def test_one_range_in_20_a_gross_outlier(run, policy: str) -> None:
    """Firmware outliers as the outdoor Hanyang runs have them: ranges reported metres short."""
    rng = np.random.default_rng(5)
    cols = {k: v.copy() for k, v in run.ranges.columns.items()}
    hit = np.arange(len(cols["range"])) % 20 == 7
    cols["range"][hit] = np.maximum(cols["range"][hit] - rng.uniform(3.0, 15.0, hit.sum()), 0.0)
    rec = _with(run, make_table(RANGES, **cols))
    res = localize(rec, policy)
    d, err = mahalanobis(rec, res)
    late = res.t > 10.0
    assert np.mean(d[late] <= 2.0) >= 0.8 and np.sqrt(np.mean(err[late] ** 2)) < 0.1
    if policy == "fixed":  # the others reject or down-weight them first
        assert res.events["impossible_short_range"] >= 0.5 * hit.sum()


def test_the_simulators_gross_outliers_leave_no_policy_unbounded() -> None:
    """The simulator's firmware outliers (``[radio] outlier_rate``: one range in ten thrown 1-15 m
    short or long, its ``bias`` with it): no classical policy, ``fixed`` included, has more than 3x
    the default's ATE over three seeds (median), because every policy refuses a range more than
    10 sigma and 1 m long, as it refuses one impossibly short (each counted)."""
    sc = load_scenario("nominal")
    sc = replace(sc, radio=replace(sc.radio, outlier_rate=0.1))
    ate = {p: [] for p in ["gating", *POLICIES, "robust-gm"]}
    for seed in range(3):
        rec = simulate_trajectory(sc, seed, duration=40.0)
        clean = simulate_trajectory("nominal", seed, duration=40.0)
        jump = rec.ranges.range - clean.ranges.range
        assert 0.07 < np.mean(np.abs(jump) >= 1.0) < 0.13 and np.all(rec.ranges.range > 0)
        np.testing.assert_allclose(rec.ranges.bias - clean.ranges.bias, jump, atol=1e-12)
        for policy in ate:
            res = localize(rec, policy)
            d, err = mahalanobis(rec, res)
            ate[policy].append(np.sqrt(np.mean(err**2)))
            if policy == "fixed":
                assert res.events["implausible_long_range"] > 0 and res.events["impossible_short_range"] > 0
    default = np.median(ate["gating"])
    assert default < 0.03
    for policy, values in ate.items():
        assert np.median(values) <= 3.0 * default, (policy, values)


@pytest.mark.parametrize("policy", POLICIES)
def test_after_any_burst_every_policy_is_back_within_5_s(run, policy: str) -> None:
    """The burst below, drawn six ways: whatever the draw, back inside the 2-sigma ellipse within
    5 s. (A down-weighting policy dragged metres off kept a small NIS, and the ranges that would
    pull it back then looked impossibly short; self-consistent fixes that keep disagreeing with the
    filter now restart it too.)"""
    for draw in range(6):
        rng = np.random.default_rng(draw)
        cols = {k: v.copy() for k, v in run.ranges.columns.items()}
        burst = (cols["t"] > 30.0) & (cols["t"] < 50.0) & np.isin(cols["anchor_id"], run.anchor_ids[:2])
        cols["range"][burst] += rng.uniform(1.0, 3.0, burst.sum())
        rec = _with(run, make_table(RANGES, **cols))
        res = localize(rec, policy)
        d, _ = mahalanobis(rec, res)
        first = (res.t >= 50.0) & (res.t <= 55.0)
        assert np.any(d[first] <= 2.0), (draw, float(d[first].min()))


@pytest.mark.parametrize("policy", POLICIES)
def test_a_20_s_burst_of_biased_ranges(run, undisturbed, policy: str) -> None:
    """For 20 s every range of two anchors comes 1-3 m long (a person leaning on them, a shelf moved)."""
    rng = np.random.default_rng(6)
    cols = {k: v.copy() for k, v in run.ranges.columns.items()}
    burst = (cols["t"] > 30.0) & (cols["t"] < 50.0) & np.isin(cols["anchor_id"], run.anchor_ids[:2])
    cols["range"][burst] += rng.uniform(1.0, 3.0, burst.sum())
    rec = _with(run, make_table(RANGES, **cols))
    assert_recovers(rec, localize(rec, policy), 50.0, undisturbed(policy))


def _six_anchors_one_range_a_second(seed: int, duration: float):
    return simulate_trajectory("six-anchors", seed, duration=duration, twr_rate_hz=1.0)


@pytest.mark.parametrize("motion", ["auto", "cv2d"])
def test_one_range_a_second_round_robin_over_six_anchors(motion: str) -> None:
    """No epoch window ever holds three anchors: the filter starts from the longer init window."""
    from localization.ekf import Config

    rec = _six_anchors_one_range_a_second(3, 90.0)
    assert len(rec.anchors) == 6 and np.median(np.diff(rec.ranges.t)) == pytest.approx(1.0, abs=0.05)
    res = localize(rec, "gating", config=Config(motion=motion))
    assert res.events["initialised_at"] < 10.0
    d, err = mahalanobis(rec, res)
    late = res.t > 30.0
    # Tracks: cv2d, one range a second and nothing else, is 0.40-1.02 m after 30 s over seeds 3-12
    # (median 0.58 m; 0.55 m before its velocity forgot itself), seed 3 here 0.61 m.
    assert np.sqrt(np.mean(err[late] ** 2)) < (0.15 if motion == "auto" else 0.7)


@pytest.mark.parametrize("seed", [4, 5])
def test_one_range_a_second_with_odometry_starts_from_the_path_the_ranges_fit(seed: int) -> None:
    """Round robin over six anchors at one range a second, with odometry: no epoch's fix, and a chord
    between two fixes of stale ranges pointed these seeds' start 1-2 rad off, which the filter kept
    to the end (3.7 m after 30 s). The start fits the odometry's dead-reckoned path to the ranges
    since its first fix (kernel.align_heading): the heading right to 0.15 rad, and the filter on."""
    rec = _six_anchors_one_range_a_second(seed, 90.0)
    res = localize(rec, "gating")
    assert res.motion.name == "odometry+offset" and res.events["reinitialisations"] == []
    from tests.helpers import heading_errors

    assert abs(heading_errors(rec, res)[np.searchsorted(res.t, res.events["initialised_at"])]) < 0.15
    _, err = mahalanobis(rec, res)
    assert np.sqrt(np.mean(err[res.t > 30.0] ** 2)) < 0.1


def test_a_robot_carried_between_sparse_ranges_is_found_lost_and_starts_again() -> None:
    """One range a second and the robot carried 1.5 m at 45 s (the ranges and the truth move, the
    odometry does not): no epoch's fix ever shows the filter off, so the NIS rule reads the start's
    longer-window fix instead (kernel.watch): it restarts within 40 s, and after that the error is
    back under 0.1 m (without the rule it never restarted: 0.8 m after 105 s)."""
    from data.truth import ranging_tag_positions

    rec = _six_anchors_one_range_a_second(3, 130.0)
    r, gt = rec.ranges, rec.ground_truth
    pos = ranging_tag_positions(rec)
    anchors = rec.anchor_positions[rec.anchor_index(r.anchor_id)]
    carried = pos + np.where(r.t > 45.0, 1.5, 0.0)[:, None] * np.array([0.0, 1.0, 0.0])
    z = r.range - np.linalg.norm(pos - anchors, axis=1) + np.linalg.norm(carried - anchors, axis=1)
    moved = replace(
        rec, ranges=r.with_columns(range=z), ground_truth=gt.with_columns(y=gt.y + np.where(gt.t > 45.0, 1.5, 0.0))
    )
    res = localize(moved, "gating")
    assert any(45.0 < t < 85.0 for t in res.events["reinitialisations"]), res.events["reinitialisations"]
    _, err = mahalanobis(moved, res)
    assert np.sqrt(np.mean(err[res.t > 105.0] ** 2)) < 0.1


def test_hanyang_outdoor_runs_without_an_imu(hanyang_dir, tmp_path, capsys) -> None:
    """On each shared outdoor run (4 clustered anchors, the tag out to 50 m, gross outliers, no
    odometry): the default policy's 2-D ATE is at most the authors' IMU-aided ESKF's, and no
    classical policy runs away (each within 2x the default's)."""
    import re

    from tests.conftest import HANYANG_RUNS
    from tests.helpers import run_cli

    for run in HANYANG_RUNS:
        rec_dir = tmp_path / run.replace("/", "-")
        assert run_cli(capsys, "import", "hanyang", hanyang_dir / run, "--out", rec_dir)[0] == 0
        text = (hanyang_dir / run / "RMSD_results.txt").read_text()
        eskf_2d = float(re.search(r"ESKF RMSE_2d: ([0-9.]+)", text).group(1))
        ate = {}
        for policy in (None, "fixed", "gating", "robust", "residual"):
            args = ["localize", rec_dir, "--out", tmp_path / f"run-{policy}"] + (["--policy", policy] if policy else [])
            rc, out, err = run_cli(capsys, *args)
            assert rc == 0, err
            ate[policy] = float(re.search(r"ATE RMSE ([0-9.]+) m", out).group(1))
        assert ate[None] <= eskf_2d, (run, ate, eskf_2d)
        assert all(a <= 2 * ate[None] for a in ate.values()), (run, ate)


def test_hanyangs_persistent_range_errors_keep_the_told_sigma(hanyang_dir) -> None:
    """Hanyang's `los-a1`: its ranges' white std (2.4 cm pooled) is half the default 5 cm - what a
    simulator told twice its sigma reads - but its innovations correlate from range to range, and
    their long-run std (6.4 cm) is not below 5 cm / 1.5: the told sigma stands, every state the held
    run's, bit for bit. Learned from the first range, the smaller sigma costs it (0.72 -> 0.79 m)."""
    import math

    from data.importers import import_hanyang
    from eval.platform_study import ate
    from localization.ekf import Config

    rec = import_hanyang(hanyang_dir / "LOS/Trajectory_A/Case_1")
    res = localize(rec, "gating", config=Config(sigma_band=1.3))
    held = localize(rec, "gating", config=Config(sigma_band=math.inf))
    learned = localize(rec, "gating", config=Config(learn_noise=True))
    assert res.sigma_verdict.startswith("as told, 5.0 cm"), res.sigma_verdict
    assert np.array_equal(res.x, held.x)
    assert ate(res, rec) < 0.748 < ate(learned, rec)


def test_impossibly_short_ranges_in_a_row_mean_the_filter_is_lost(hanyang_dir) -> None:
    """Hanyang's `los-a2` has a 21.9 s gap in its ranges at 219.8 s; told 8 cm, the filter crosses it
    in the steady mode, which carries the walking tag 28 m on, and every range after the gap comes
    metres short. No NLoS shortens a range and firmware outliers come alone, so eight impossibly short
    ranges in a row are a lost filter (kernel.watch): it restarts 0.6 s after the gap, where it took
    1.2 s by the unused-range rule (ATE 1.63 m then, 0.51 m told 5 cm). Until it does, those ranges
    weigh the modes (kernel.mode_update: each mode's likelihood, at least the outliers' density),
    and the moving mode's wider prediction takes over: ATE 1.03 m when they did not, 0.74 m."""
    from data.importers import import_hanyang
    from eval.platform_study import ate
    from localization.ekf import Config

    rec = import_hanyang(hanyang_dir / "LOS/Trajectory_A/Case_2")
    res = localize(rec, "gating", config=Config(sigma=0.08))
    after_gap = [t for t in res.events["reinitialisations"] if t > 240.0]
    assert after_gap and after_gap[0] < 242.5, res.events["reinitialisations"]
    assert ate(res, rec) < 0.85


def test_labyrinth_default_finds_its_range_offset(labyrinth_dir) -> None:
    """Labyrinth's ranges all run about 10 cm long (median residual 7-15 cm per anchor): the default
    model opens its offset state once the settled filter's innovations show it, and the default
    policy's ATE falls below libRSF's best online 0.119 m; without the offset it is 0.16 m."""
    from data.importers import import_labyrinth
    from localization.ekf import Config

    rec = import_labyrinth(labyrinth_dir)
    res = localize(rec, "gating")
    plain = localize(rec, "gating", config=Config(motion="odometry"))
    _, err = mahalanobis(rec, res)
    _, err_plain = mahalanobis(rec, plain)
    assert np.sqrt(np.mean(err**2)) <= 0.12 < np.sqrt(np.mean(err_plain**2))
    assert res.motion.name == "odometry+offset" and 0.05 < res.x[-1, res.motion.index.offset] < 0.15  # found
    opened = res.diagnostics["t"][res.diagnostics["offset"] == kernel.OFFSET_OPENED]
    assert len(opened) == 1 and opened[0] - res.t[0] < 10.0


@pytest.mark.parametrize("offset", [0.0, 0.15])
def test_the_offset_state_opens_only_for_an_offset(run, offset: float) -> None:
    """Ranges without an offset: the default model runs bit for bit as the one without the state.
    Ranges 15 cm long (an uncalibrated DW1000 antenna delay): it opens, finds it, and the error is
    as small as on the clean ranges. (From about 0.2 m the start's fixes, which fit no offset, are
    no longer self-consistent and the filter does not start.)"""
    from localization.ekf import Config

    rec = _with(run, run.ranges.with_columns(range=run.ranges.range + offset))
    res = localize(rec, "gating")
    plain = localize(rec, "gating", config=Config(motion="odometry"))
    if not offset:
        np.testing.assert_array_equal(res.x[:, :3], plain.x[:, :3])
        np.testing.assert_array_equal(res.P[:, :3, :3], plain.P[:, :3, :3])
        assert np.all(res.diagnostics["offset"] == kernel.OFFSET_CLOSED)
        return
    assert res.x[-1, res.motion.index.offset] == pytest.approx(offset, abs=0.02)
    _, err = mahalanobis(rec, res)
    clean = localize(run, "gating")
    _, err_clean = mahalanobis(run, clean)
    late = np.sqrt(np.mean(err[res.t > 20.0] ** 2))
    assert late < 1.5 * np.sqrt(np.mean(err_clean[clean.t > 20.0] ** 2)) + 0.005, late


def test_anchors_along_one_wall_give_the_fix_on_the_side_the_ranges_show() -> None:
    """Eight anchors on one wall (generated room-008): every fix has a mirror image behind the wall."""
    from localization.multilateration import gauss_newton, multistart_fix

    anchors = load_scenario("generate:8").anchors
    rng = np.random.default_rng(3)
    tags = np.column_stack([rng.uniform(1.5, 8.0, 200), rng.uniform(1.0, 5.0, 200)])
    d = np.sqrt(((tags[:, None, :] - anchors[None, :, :2]) ** 2).sum(-1) + (0.35 - anchors[None, :, 2]) ** 2)
    ranges = d + rng.normal(0, 0.05, d.shape)
    centroid, _ = gauss_newton(anchors, ranges, 0.35, np.tile(anchors[:, :2].mean(0), (200, 1)))
    fix, rms, ambiguous, last = multistart_fix(anchors, ranges, 0.35, 0.05)
    wrong = np.linalg.norm(fix - tags, axis=1) > 1.0
    assert np.mean(np.linalg.norm(centroid - tags, axis=1) > 1.0) > 0.1  # Gauss-Newton from the centroid alone
    assert wrong.sum() <= 2 and np.mean(ambiguous) < 0.1 and np.all(rms[~wrong] < 0.15)
    assert np.array_equal(last, fix[np.flatnonzero(~ambiguous)[-1]])
    # Three of them cannot tell the sides: ambiguous, and then the side of the last sure fix is kept.
    three = ranges.copy()
    three[:, 3:] = np.nan
    _, _, amb3, _ = multistart_fix(anchors, three, 0.35, 0.05)
    assert amb3.mean() > 0.9
    followed, _, _, _ = multistart_fix(anchors, three, 0.35, 0.05, prior=tags[0])
    assert np.linalg.norm(followed[0] - tags[0]) < 0.5


def test_a_room_with_its_anchors_on_one_wall_is_tracked_from_the_start() -> None:
    rec = simulate_trajectory("generate:8", 0, path="lawnmower", duration=60.0)
    res = localize(rec, "gating")
    gt = rec.ground_truth
    e = np.hypot(res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y))
    assert np.sqrt(np.mean(e**2)) < 0.2 and e.max() < 1.0  # it started 14 m behind the wall, and again


def test_anchors_near_a_line_are_said_in_one_line_and_their_ambiguous_ranges_marked(tmp_path, capsys) -> None:
    """Anchors on one wall (room-008): ``localize`` warns in one line that a mirror image fits as
    well, and diagnostics.csv has the ``ambiguous`` column (1 where the range's own fix could not
    tell the side: three of them always can't); anchors spread about the room get no warning."""
    import csv

    from localization.multilateration import mirror_warning
    from tests.helpers import run_cli

    simulate_trajectory("generate:8", 0, duration=20.0).save(tmp_path / "rec")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0, err
    warnings = [line for line in out.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and "lie near one line" in warnings[0] and "mirror image" in warnings[0]
    with open(tmp_path / "run" / "diagnostics.csv") as f:
        assert {r["ambiguous"] for r in csv.DictReader(f)} <= {"0", "1"}
    rec = simulate_trajectory("generate:8", 0, duration=20.0)
    three = rec.ranges.select(np.flatnonzero(np.isin(rec.ranges.anchor_id, rec.anchor_ids[:3])))
    res = localize(replace(rec, ranges=three, anchors=rec.anchors.select(np.arange(3))), "gating")
    assert res.diagnostics["ambiguous"].mean() > 0.9
    assert mirror_warning(load_scenario("nominal").anchors, np.arange(1, 5)) is None


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["odometry+calib+offset", "cv2d+offset", "cv3d", "cvturn+offset"]),
    angle=st.floats(-np.pi, np.pi),
    point=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    seed=st.integers(0, 2**16),
)
def test_a_states_mirror_image_is_its_reflection_and_twice_is_itself(name, angle, point, seed) -> None:
    """``MotionModel.reflection``: the position reflected across the line (a point on it stays), the
    velocity with it, the heading to 2 phi - theta, a turn rate negated, height and offset kept; the
    tag's ranges to anchors on the line are the same from the mirror image; twice is the identity."""
    from localization.models import MOTIONS, range_model

    model = MOTIONS[name](0.5)
    u = np.array([np.cos(angle), np.sin(angle)])
    c = np.array(point)
    J, b = model.reflection(c, u)
    x = np.random.default_rng(seed).normal(size=model.dim)
    m = J @ x + b
    np.testing.assert_allclose(J @ m + b, x, atol=1e-9)
    i = model.index
    p, q = x[[i.x, i.y]] - c, m[[i.x, i.y]] - c
    np.testing.assert_allclose(p @ u, q @ u, atol=1e-9)  # along the line: kept
    np.testing.assert_allclose(p @ [-u[1], u[0]], -(q @ [-u[1], u[0]]), atol=1e-9)  # across: negated
    if i.heading >= 0:
        np.testing.assert_allclose(np.exp(1j * m[i.heading]), np.exp(1j * (2 * angle - x[i.heading])), atol=1e-9)
    for k in {*range(model.dim)} - {i.x, i.y, i.heading, *sum(model.reflected_vectors(), ()), *model.reflected_rates()}:
        assert m[k] == x[k]
    for a in (c + 2.0 * u, c - 3.0 * u):
        anchor = np.array([*a, 2.0])
        assert abs(range_model(x, anchor, model, 0.35)[0] - range_model(m, anchor, model, 0.35)[0]) < 1e-9


@pytest.mark.parametrize("odometry", [True, False])
def test_anchors_near_a_line_the_filter_keeps_to_the_tags_side(odometry: bool) -> None:
    """Four anchors within 12 cm of one line (``anchor-line``), random paths on both sides of it: the
    start waits for a sure fix, and the mirror image weighed on every range turns a filter that took
    the wrong side (``side_flips``): after the first 5 s the estimate is on the tag's side >= 99 % of
    the time over seeds 0-4 (before: a start on the mirror side for 5-10 s, ATE 0.4 m in the median),
    and every range it is on the wrong side is marked ``side_open`` (which marks few others)."""
    from eval.platform_study import ate, wrong_side
    from localization.multilateration import mirror_line

    wrong = n = 0
    ates, marked, marked_right = [], [], []
    for seed in range(5):
        rec = simulate_trajectory("anchor-line", seed, path="random", duration=60.0)
        rec = rec if odometry else replace(rec, odometry=None)
        res = localize(rec, "gating")
        d, gt = res.diagnostics, rec.ground_truth
        truth = np.column_stack([np.interp(d["t"], gt.t, gt.x), np.interp(d["t"], gt.t, gt.y)])
        late = d["t"] > res.t[0] + 5.0
        w = wrong_side(res.position[res.kind == 1, :2], truth, *mirror_line(rec.anchor_positions))[late]
        wrong, n = wrong + w.sum(), n + len(w)
        ates.append(ate(res, rec))
        assert set(np.unique(d["side_open"])) <= {0, 1}
        marked += list(d["side_open"][late][w])
        marked_right += list(d["side_open"][late][~w])
    assert wrong / n <= 0.01, wrong / n
    assert np.median(ates) < 0.1, ates
    assert np.all(np.array(marked) == 1) and np.mean(marked_right) < 0.2, (np.mean(marked), np.mean(marked_right))


def test_localize_says_how_often_the_state_turned_across_the_line(tmp_path, capsys) -> None:
    """``localize`` on anchors near a line: the warning, and the turns to the mirror image said as
    such in the summary line, not among the skipped rows."""
    from tests.helpers import run_cli

    simulate_trajectory("anchor-line", 0, path="random", duration=60.0).save(tmp_path / "rec")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0, err
    wrote = next(line for line in out.splitlines() if line.startswith("wrote "))
    assert "turns to the mirror image across the anchors' line" in wrote and "side_flips" not in wrote
    assert sum(line.startswith("warning: ") and "lie near one line" in line for line in out.splitlines()) == 1
