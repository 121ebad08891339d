"""Platforms other than the paper's robot: a tag on a stand and a drone, whose logs carry no odometry
and do not say the tag's height - the simulator's cases, the 3-D fixes, and what ``auto`` runs."""

from __future__ import annotations

import itertools
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from data.sim import simulate_trajectory
from eval.platform_study import ate, mean_range_fix
from localization.ekf import Config, Run, localize
from localization.multilateration import gauss_newton_3d


def test_3d_fixes_known_answers() -> None:
    """Noise-free ranges give the tag to a nanometre, its height too; anchors at nearly one height
    leave a mirror image above their plane, and a start below finds the tag below; their height
    dilution is larger than that of anchors spread in height."""
    tag = np.array([2.5, 2.0, 0.75])
    spread = np.array([[0, 0, 0.3], [6, 0, 2.8], [6, 5, 1.2], [0, 5, 2.5], [3, -1, 0.5], [3, 6, 2.9]])
    flat = np.column_stack([spread[:, :2], [1.6, 1.9, 1.7, 1.8, 1.75, 1.65]])
    for anchors in (spread, flat):
        d = np.linalg.norm(anchors - tag, axis=1)[None]
        below = np.array([[3.0, 2.5, anchors[:, 2].mean() - 1.0]])
        p, rms, _ = gauss_newton_3d(anchors, d, below)
        np.testing.assert_allclose(p[0], tag, atol=1e-9)
        assert rms[0] < 1e-9
    d = np.linalg.norm(flat - tag, axis=1)[None]
    above, _, _ = gauss_newton_3d(flat, d, np.array([[3.0, 2.5, 2.8]]))
    assert above[0, 2] > 2.2  # the mirror image, above the anchors' plane
    dop = [gauss_newton_3d(a, np.linalg.norm(a - tag, axis=1)[None], np.array([[3.0, 2.5, 0.5]]))[2][0]
           for a in (spread, flat)]  # fmt: skip
    assert dop[1] > dop[0]


def test_the_static_tag_scenario() -> None:
    """The stand behind furniture: no odometry, the height unsaid (ground truth has it), three anchors'
    ranges 0.1-0.2 m long and the others' within 5 cm, the ranges scattering ~2 cm."""
    rec = simulate_trajectory("static-tag", 0, path="static", duration=60.0, twr_rate_hz=2.5)
    assert rec.odometry is None and "tag_height" not in rec.meta and not rec.height_known
    assert np.ptp(rec.ground_truth.x) < 0.01 and abs(np.mean(rec.ground_truth.z) - 0.75) < 0.01
    r = rec.ranges
    bias = np.array([np.mean(r.bias[r.anchor_id == a]) for a in rec.anchor_ids])
    scatter = np.array([np.std(r.range[r.anchor_id == a]) for a in rec.anchor_ids])
    assert np.all((bias[:3] > 0.1) & (bias[:3] < 0.2)) and np.all(np.abs(bias[3:]) < 0.05)
    assert np.all(scatter[3:] < 0.04)


def test_the_flight_goes_up_and_down() -> None:
    rec = simulate_trajectory("drone", 0, path="flight", duration=60.0, twr_rate_hz=10.0)
    assert rec.odometry is None and not rec.height_known
    z = rec.ground_truth.z
    assert z.min() < 1.2 and z.max() > 1.8 and z.max() < 2.6
    with pytest.raises(Exception, match="carries one tag"):
        simulate_trajectory("drone", 0, path="flight", duration=5.0, tags=np.array([[0.1, 0, 0.3], [-0.1, 0, 0.3]]))


def test_auto_runs_a_height_state_where_the_height_is_unsaid() -> None:
    """No odometry and no tag height: ``auto`` runs cv3d+offset, started from 3-D fixes, and says why;
    a model without a height state on such a log says what it assumes."""
    rec = simulate_trajectory("drone", 1, path="flight", duration=30.0, twr_rate_hz=10.0)
    run = Run(rec, False, "gating")
    assert run.motion.name == "cv3d+offset" and "no tag height" in run.motion_reason
    assert not run.context.height_known and run.warnings == []
    flat = Run(rec, False, "gating", config=Config(motion="cv2d"))
    assert any("does not say the tag's height" in w for w in flat.warnings)
    res = localize(rec, "gating")
    gz = np.interp(res.t, rec.ground_truth.t, rec.ground_truth.z)
    assert np.sqrt(np.mean((res.position[:, 2] - gz) ** 2)) < 0.6  # the height followed (anchors at 2.0-2.6 m)


@pytest.mark.parametrize("seed,rate", [(0, 20.0), (1, 5.0)])
def test_a_drone_flight_default_is_near_the_best_model_and_policy(seed: int, rate: float) -> None:
    """Issue 30's drone: the default's ATE within 1.2 x the best of {cv2d, cv3d} x {fixed, gating,
    robust} (cv2d, on a height nobody gave, mostly never starts)."""
    rec = simulate_trajectory("drone", seed, path="flight", duration=60.0, twr_rate_hz=rate)
    default = ate(localize(rec, "gating"), rec)
    best = np.inf
    for motion, policy in itertools.product(("cv2d", "cv3d"), ("fixed", "gating", "robust")):
        try:
            best = min(best, ate(localize(rec, policy, config=Config(motion=motion)), rec))
        except Exception:  # (the filter never initialised)
            continue
    assert default <= 1.2 * best, (default, best)


def test_a_static_tag_makes_no_excursion_and_is_as_good_as_least_squares() -> None:
    """The stand: after 5 s the default never strays a metre (it did 47 m on the real log this case
    is made after), and the steady mode of the process noise takes over (its probability > 0.9 after
    the first 20 s): the ATE is within issue 30's 1.2 x the least-squares fix of the mean ranges
    (one process noise at a walking pace followed each NLoS range: 2 x). Seed 5: not among those the
    modes' constants were chosen on."""
    rec = simulate_trajectory("static-tag", 5, path="static", duration=120.0, twr_rate_hz=2.5)
    res = localize(rec, "gating")
    one = localize(rec, "gating", config=Config(q_modes=False))
    truth = np.array([np.mean(rec.ground_truth.x), np.mean(rec.ground_truth.y)])
    err, err_one = (np.linalg.norm(r.position[:, :2] - truth, axis=1) for r in (res, one))
    assert err[res.t > 5].max() < 1.0
    ls = np.linalg.norm(mean_range_fix(rec) - truth)
    assert np.sqrt(np.mean(err**2)) < 1.2 * ls < np.sqrt(np.mean(err_one**2))
    assert np.all(res.diagnostics["steady"][res.diagnostics["t"] > 20.0] > 0.9)


def test_simulate_and_localize_a_flight_from_the_command_line(tmp_path) -> None:
    cli = [sys.executable, "-m", "eval.cli"]
    rec = tmp_path / "flight"
    subprocess.run(
        [*cli, "simulate", "drone", "--kind", "trajectory", "--path", "flight", "--rate", "10", "--duration", "30",
         "--out", str(rec)], check=True, capture_output=True,
    )  # fmt: skip
    p = subprocess.run([*cli, "localize", str(rec), "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "motion auto: cv3d+offset (no odometry and no tag height in meta.json" in p.stdout
    flat = subprocess.run(
        [*cli, "localize", str(rec), "--motion", "cv2d", "--out", str(tmp_path / "flat")],
        capture_output=True,
        text=True,
    )
    assert flat.returncode == 2 and "Traceback" not in flat.stderr
    assert "does not say the tag's height" in flat.stderr and not (tmp_path / "flat").exists()


def test_the_odometry_models_have_no_process_noise_modes() -> None:
    """An odometry model's process noise is the odometry's: no steady mode, the run bit for bit as
    with one process noise."""
    rec = simulate_trajectory("nominal", 2, duration=30.0)
    a, b = localize(rec, "gating"), localize(rec, "gating", config=Config(q_modes=False))
    assert a.modes is None and np.all(np.isnan(a.diagnostics["steady"]))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


def test_a_filter_lost_between_sparse_ranges_starts_again() -> None:
    """One range every half second over eight anchors: no epoch holds a fix, so the NIS and fix
    rules cannot see the filter lose the drone. Here it is carried off - at 45 s it jumps 30 m (a
    jump of a few metres it follows), its ranges from then on the jumped flight's - and the ranges it
    no longer uses, or its position variance, show it lost: it restarts and finds the drone again
    (where it was 30 m off)."""
    rec = simulate_trajectory("drone", 2, path="flight", duration=90.0, twr_rate_hz=2.0)
    assert not localize(rec, "gating").events["reinitialisations"]  # (never lost while it flies on)
    gt, r = rec.ground_truth, rec.ranges
    jump = np.where(gt.t >= 45.0, 30.0, 0.0)
    gt = gt.with_columns(x=gt.x + jump)
    tag = np.column_stack([np.interp(r.t, gt.t, gt.x), np.interp(r.t, gt.t, gt.y), np.interp(r.t, gt.t, gt.z)])
    far = np.linalg.norm(tag - rec.anchor_positions[rec.anchor_index(r.anchor_id)], axis=1)
    noise = 0.05 * np.random.default_rng(0).standard_normal(len(r))
    rec = replace(rec, ground_truth=gt, ranges=r.with_columns(range=np.where(r.t >= 45.0, far + noise, r.range)))
    res = localize(rec, "gating")
    assert res.events["reinitialisations"]
    late = res.t > 70.0
    err = np.hypot(res.position[late, 0] - np.interp(res.t[late], gt.t, gt.x),
                   res.position[late, 1] - np.interp(res.t[late], gt.t, gt.y))  # fmt: skip
    assert err.max() < 3.0  # (30 m outside the anchors' hall their geometry is poor: not the 0.5 m inside)


def test_a_walking_tag_that_stops_during_an_outage_is_not_carried_on() -> None:
    """Ranges stop for 20 s while a tag without odometry walks, and the tag stops. The moving mode's
    prediction travels the velocity's correlation time's worth (tau = 2 speed_sd^2 / q: 4 s), not
    the gap's (a constant velocity carried a real walking log's tag 28 m through a 22 s outage);
    the steady mode, a velocity held, travels the gap's. Either way the filter is where the tag is
    within 5 s of the ranges' return (the moving mode's position variance, past the lost rule's
    bound after 20 s, starts it over from a fix)."""
    rec = simulate_trajectory("nominal", 4, duration=60.0)
    gt = rec.ground_truth
    t0 = 20.0
    j = np.searchsorted(gt.t, t0)
    hold = gt.t > t0  # the tag stops where the ranges stop; they resume at t0 + 20 s
    gt = gt.with_columns(x=np.where(hold, gt.x[j], gt.x), y=np.where(hold, gt.y[j], gt.y))
    anchors = rec.anchor_positions[rec.anchor_index(rec.ranges.anchor_id)]
    tag = np.column_stack([np.interp(rec.ranges.t, gt.t, gt.x), np.interp(rec.ranges.t, gt.t, gt.y),
                           np.full(len(rec.ranges), rec.tag_height)])  # fmt: skip
    noise = 0.02 * np.random.default_rng(0).standard_normal(len(tag))
    ranges = rec.ranges.with_columns(range=np.linalg.norm(tag - anchors, axis=1) + noise)
    rec = replace(rec, odometry=None, ranges=ranges.select((ranges.t < t0) | (ranges.t > t0 + 20.0)), ground_truth=gt)
    for modes in (False, True):
        res = localize(rec, "gating", config=Config(motion="cv2d", q_modes=modes))
        before, after = np.flatnonzero(res.t < t0)[-1], np.flatnonzero(res.t > t0 + 20.0)[0]
        v = np.hypot(*res.x[before, 2:4])
        assert v > 0.2  # (walking into the gap)
        if not modes:
            coast = res.motion.predict(res.x[before], None, res.t[after] - res.t[before])[0]
            assert np.hypot(*(coast[:2] - res.x[before, :2])) < 4.0 * v  # not 20 v
        late = res.t > t0 + 25.0
        assert np.hypot(res.position[late, 0] - gt.x[j], res.position[late, 1] - gt.y[j]).max() < 0.2


def test_the_platform_study_tables_known_answers(tmp_path) -> None:
    """``eval.platform_study``'s tables from rows of known ratios: medians and worst of each way."""
    from eval.platform_study import RATES, main, tables

    ways = [("default", 0.2, 0.5), ("default", 0.3, 0.6), ("one process noise", 0.12, 0.3)]
    static = [{"seed": s, "way": w, "ate": a, "ls": 0.1, "after_5s_max": m} for s, (w, a, m) in enumerate(ways)]
    drone = [
        {"seed": 0, "rate": r, "way": w, "ate": a * r, "best": r, "grid": {}}
        for r in RATES
        for w, a in (("default", 1.5), ("one process noise", 1.1))
    ]
    real = [{"recording": "x", "way": w, "ate": a} for w, a in (("default", 0.5), ("one process noise", 0.7))]
    text = tables(static, drone, real)
    assert "| default | 2.50, 3.00 | 0.60 |" in text and "| one process noise | 1.20, 1.20 | 0.30 |" in text
    assert "| 5 Hz | 1.50, 1.50 | 1.10, 1.10 |" in text and "| x | 0.500 | 0.700 |" in text
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "p"), "--seeds", "x"])
    assert not (tmp_path / "p").exists()


def test_several_tags_start_from_a_chord_longer_than_the_fixes_spread() -> None:
    """Three tags 0.15 m off the body's point, no odometry: an epoch's fix mixes the tags' ranges and
    lands anywhere among them, so a 0.4 m chord between two fixes can point anywhere (seed 6 started
    80 deg off and was 1.12 x the centre tag's own ATE). The chord now runs until its direction is
    known to 0.3 rad (0.75 m here): below one tag's ATE on seeds 5-7 (0.79-0.92 x)."""
    from eval.platform_study import THREE_TAGS, centre_tag_alone

    for seed in (5, 6, 7):
        bare = replace(simulate_trajectory("nominal", seed, duration=60.0, tags=THREE_TAGS), odometry=None)
        res = localize(bare, "gating")
        one = centre_tag_alone(bare)
        assert ate(res, bare) < ate(localize(one, "gating"), one), seed
