"""The paper's scenarios behave as the paper describes; seeds are reproducible; bad files fail clearly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data.sim import load_scenario, simulate_campaign, simulate_trajectory
from data.sim.channel import BoxSet
from data.truth import grid_means
from tests.helpers import run_cli


@pytest.fixture(scope="module")
def campaigns() -> dict:
    out = {"nominal": [simulate_campaign("nominal", seed) for seed in range(5)]}
    for case in ("case-a", "case-b", "case-c"):
        out[case] = simulate_campaign(case, 1000)
    return out


def test_nominal_grid_is_clean(campaigns) -> None:
    mean_bias = np.mean([grid_means(r, r.ranges.bias) for r in campaigns["nominal"]], axis=0)
    assert np.all(np.abs(mean_bias) <= 0.05), np.abs(mean_bias).max()
    assert all(np.all(r.ranges.los == 1) for r in campaigns["nominal"])


def _blocked(case: str) -> np.ndarray:
    """Per (point, anchor): the direct path is blocked by a heavy case obstacle (metal, or > 20 dB of
    concrete) - the grid points "behind the obstacles" for that anchor."""
    sc = load_scenario(case)
    pts = sc.tag_points()
    heavy = BoxSet(tuple(b for b in sc.obstacles if b.material.name in ("metal", "concrete")))
    blocked = np.zeros((len(pts), len(sc.anchors)), bool)
    for k, anchor in enumerate(sc.anchors):
        hard, loss, _, _ = heavy.transmission(np.tile(anchor, (len(pts), 1)), pts)
        blocked[:, k] = hard | (loss > 20)
    return blocked


@pytest.mark.parametrize("case", ["case-b", "case-c"])
def test_obstacles_bias_the_obstructed_anchors_only(campaigns, case: str) -> None:
    rec = campaigns[case]
    mean_bias = grid_means(rec, rec.ranges.bias)
    los = grid_means(rec, rec.ranges.los.astype(float))
    blocked = _blocked(case)
    assert blocked.sum() >= 8  # "NLoS at several grid points"
    assert np.all(mean_bias[blocked] >= 0.20), np.sort(mean_bias[blocked])
    # Every unobstructed pair stays as good as in the nominal room.
    clear = los == 1
    assert clear.sum() >= 140
    assert np.all(np.abs(mean_bias[clear]) <= 0.05), np.abs(mean_bias[clear]).max()


def test_case_a_changes_the_top_rows_only_mildly(campaigns) -> None:
    nominal = np.mean([grid_means(r, r.ranges.bias) for r in campaigns["nominal"]], axis=0)
    rec = campaigns["case-a"]
    change = np.abs(grid_means(rec, rec.ranges.bias) - nominal)
    nx, ny = load_scenario("case-a").grid.shape
    rows = np.repeat(np.arange(ny), nx)
    assert np.all(rec.ranges.los == 1)  # the plate beside the grid hides no anchor
    assert change[rows >= ny - 2].max() <= 0.15
    assert change[rows < ny - 2].max() <= 0.05


def test_same_seed_same_bytes_other_seed_other_noise(tmp_path: Path, capsys) -> None:
    for name in ("a", "b"):
        rc, _, _ = run_cli(
            capsys,
            "simulate",
            "case-c",
            "--kind",
            "trajectory",
            "--duration",
            "20",
            "--seed",
            "7",
            "--out",
            tmp_path / name,
        )
        assert rc == 0
    run_cli(
        capsys, "simulate", "case-c", "--kind", "trajectory", "--duration", "20", "--seed", "8", "--out", tmp_path / "c"
    )
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert files == ["anchors.csv", "cir.npy", "ground_truth.csv", "meta.json", "odometry.csv", "ranges.csv"]
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert (tmp_path / "a" / "ranges.csv").read_bytes() != (tmp_path / "c" / "ranges.csv").read_bytes()
    assert (tmp_path / "a" / "odometry.csv").read_bytes() != (tmp_path / "c" / "odometry.csv").read_bytes()


def test_trajectory_streams_and_drifting_odometry() -> None:
    rec = simulate_trajectory("nominal", 3, duration=60.0)
    dur = 60.0
    assert abs(len(rec.ranges) / dur - 40) < 1.5
    assert abs(len(rec.odometry) / dur - 50) < 1
    assert abs(len(rec.ground_truth) / dur - 100) < 1
    assert np.all(np.diff(rec.ranges.anchor_id[:8]) != 0)  # round robin
    o, gt = rec.odometry, rec.ground_truth
    v = 0.5 * (o.v_right + o.v_left)
    w = (o.v_right - o.v_left) / o.wheel_base
    dt = np.diff(o.t, prepend=0.0)
    th = gt.yaw[0] + np.cumsum(w * dt)
    x = gt.x[0] + np.cumsum(v * np.cos(th) * dt)
    y = gt.y[0] + np.cumsum(v * np.sin(th) * dt)
    end = np.hypot(x[-1] - np.interp(o.t[-1], gt.t, gt.x), y[-1] - np.interp(o.t[-1], gt.t, gt.y))
    assert 0.05 < end < 3.0  # dead reckoning drifts, as on a real robot, but it is odometry
    # Motion capture has millimetre noise around the tag at the robot's height.
    assert np.std(gt.z - load_scenario("nominal").robot.tag_height) < 0.002


def test_a_high_rate_log_simulated_in_blocks_is_seeded_and_has_the_same_channel() -> None:
    """measure_block bounds the simulator's memory: other draws than one pass (each block its own
    stream) but the same for the same seed, the same streams and the same range errors' law."""
    whole = simulate_trajectory("case-c", 3, duration=20.0, twr_rate_hz=400.0)
    a = simulate_trajectory("case-c", 3, duration=20.0, twr_rate_hz=400.0, measure_block=1000)
    b = simulate_trajectory("case-c", 3, duration=20.0, twr_rate_hz=400.0, measure_block=1000)
    assert a.ranges == b.ranges and np.array_equal(a.cir, b.cir)
    assert not np.array_equal(a.ranges.range, whole.ranges.range)
    np.testing.assert_array_equal(a.ranges.true_range, whole.ranges.true_range)  # the same geometry
    assert a.odometry == whole.odometry and a.ground_truth == whole.ground_truth
    for rec in (a, whole):  # the same blocked lines of sight, biased as much
        assert abs(np.median(rec.ranges.bias[rec.ranges.los == 1])) < 0.03
    np.testing.assert_array_equal(a.ranges.los, whole.ranges.los)
    nlos = whole.ranges.los == 0
    assert nlos.sum() > 100
    assert abs(np.median(a.ranges.bias[nlos]) - np.median(whole.ranges.bias[nlos])) < 0.05


BAD = {
    "missing key": (
        '[room]\nsize=[5,5,3]\nwalls="concrete"\nfloor="concrete"\nceiling="drywall"\n'
        "[[anchors]]\nid=1\nposition=[1,1,2]\n",
        "missing key 'grid'",
    ),
    "unknown material": (
        'extends = "nominal"\n[[obstacles]]\nname="x"\nmaterial="unobtainium"\nmin=[0.1,0.1,0]\nmax=[0.2,0.2,1]\n',
        "'obstacles[0].material' is the unknown material 'unobtainium'",
    ),
    "anchor outside": (
        'extends = "nominal"\n[[anchors]]\nid=9\nposition=[1,1,4]\n',
        "'anchors[0].position' (1, 1, 4) is outside the room",
    ),
    "grid in obstacle": (
        'extends = "nominal"\n[[obstacles]]\nname="box"\nmaterial="wood"\nmin=[2.9,1.9,0]\nmax=[3.1,2.1,1]\n',
        "grid point (3, 2) lies inside 'box'",
    ),
    "robot does not fit": (
        'extends = "nominal"\n[[obstacles]]\nname="post"\nmaterial="metal"\nmin=[3.1,2.1,0]\nmax=[3.2,2.2,1]\n',
        "the robot (radius 0.175 m) does not fit at grid point (3, 2): 'post' is 0.141 m away",
    ),
    "typo": ('extends = "nominal"\n[robot]\ntag_hieght = 0.3\n', "unknown key 'robot.tag_hieght'"),
    "not toml": ("[room\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_files(case: str, tmp_path: Path, capsys) -> None:
    text, message = BAD[case]
    f = tmp_path / "bad.toml"
    f.write_text(text)
    rc, out, err = run_cli(capsys, "simulate", f, "--out", tmp_path / "rec")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "rec").exists()
