"""Importers, run on the real public datasets in ../shared/data."""

from __future__ import annotations

import numpy as np

from data import load_recording
from data.importers.kolakowski import LABELS
from tests.helpers import run_cli


def test_labyrinth_import(labyrinth_dir, tmp_path, capsys) -> None:
    out = tmp_path / "lab"
    rc, stdout, _ = run_cli(capsys, "import", "labyrinth", labyrinth_dir, "--out", out)
    assert rc == 0
    rec = load_recording(out)
    assert (len(rec.ranges), len(rec.odometry), len(rec.ground_truth), len(rec.anchors)) == (233, 233, 233, 4)
    assert sorted(rec.anchor_ids) == [105, 107, 108, 109]
    # Dead reckoning with our convention omega = (v_right - v_left) / wheel_base follows the truth
    # (best initial heading, which the data does not give); the opposite turn sign does not.
    o, gt = rec.odometry, rec.ground_truth
    v = 0.5 * (o.v_right + o.v_left)
    dt = np.diff(o.t, prepend=o.t[0])

    def dead_reckoning_rmse(sign: float) -> float:
        w = sign * (o.v_right - o.v_left) / o.wheel_base
        errs = []
        for yaw0 in np.linspace(-np.pi, np.pi, 181):
            th = yaw0 + np.cumsum(w * dt)
            x = gt.x[0] + np.cumsum(v * np.cos(th) * dt)
            y = gt.y[0] + np.cumsum(v * np.sin(th) * dt)
            errs.append(np.sqrt(np.mean((x - gt.x) ** 2 + (y - gt.y) ** 2)))
        return min(errs)

    assert dead_reckoning_rmse(+1) < 0.15
    assert dead_reckoning_rmse(-1) > 0.8

    rc, stdout, _ = run_cli(capsys, "info", out)
    assert rc == 0
    assert "range - true distance [m], from the ground truth" in stdout
    rows = [
        line.split() for line in stdout.splitlines() if line.strip().split()[:1] in (["105"], ["107"], ["108"], ["109"])
    ]
    assert len(rows) == 4
    for row in rows:
        mean, std, p95 = map(float, row[-3:])
        assert 0.0 < mean < 0.3 and 0.0 < std < 0.3 and p95 > mean  # UWB ranges are biased long


def test_kolakowski_import(kolakowski_recording, tmp_path) -> None:
    rec = kolakowski_recording
    r = rec.ranges
    assert rec.cir.shape[1] == 1016
    assert len(np.unique(r.link_id)) == 36
    assert np.all(r.cir_row >= 0)
    assert {int(c): int(np.sum(np.unique(r.link_id[r.channel == c]) > 0)) for c in LABELS.values()} == {
        0: 10,
        1: 13,
        2: 13,
    }
    per_link = {lid: np.median(r.bias[r.link_id == lid]) for lid in np.unique(r.link_id)}
    los_links = np.unique(r.link_id[r.los == 1])
    # LOS ranges lie within a few decimetres of the true distance (the worst LOS link is 0.67 m long).
    assert all(-0.1 < per_link[k] < 0.7 for k in los_links)
    assert np.median([per_link[k] for k in los_links]) < 0.2
    ndp = np.unique(r.link_id[r.channel == 2])
    assert np.median([per_link[k] for k in ndp]) > 2 * np.median([per_link[k] for k in los_links])
    # The first path sits where the CIR rises: well above the noise floor.
    row = 0
    fp = int(r.fp_index[row])
    cir = rec.cir[r.cir_row[row]]
    assert cir[fp : fp + 5].max() > 5 * np.median(cir[: fp - 20])
    rec.save(tmp_path / "k")
    assert load_recording(tmp_path / "k").ranges == r


def _authors_rmse(run_dir, rec, estimate_file: str) -> tuple[float, float]:
    """Their Technical_validation/localization_error_analysis.py, on our recording's ground truth:
    the run's window (trajectory A: from x > 49.3, y > -5 to x <= 12, y > 3.4), reference rows with
    |z| < 0.5, the reference interpolated (clamped) at each estimate's stamp, z compared as z + 1."""
    import csv

    with open(run_dir / "trajectory.csv") as f:
        raw = np.array([[float(v) for v in r[:4]] for r in list(csv.reader(f))[1:]])
    start = next(i for i, r in enumerate(raw) if r[1] > 49.3 and r[2] > -5)
    end = next(i for i, r in enumerate(raw) if i > start and r[1] <= 12 and r[2] > 3.4)
    t0 = rec.meta["t0_unix_ns"]
    lo, hi = (raw[start, 0] - t0) / 1e9, (raw[end, 0] - t0) / 1e9
    gt = rec.ground_truth
    sel = (gt.t >= lo) & (gt.t <= hi) & (np.abs(gt.z) < 0.5)
    with open(run_dir / estimate_file) as f:
        est = np.array([[float(v) for v in r[:4]] for r in list(csv.reader(f))[1:]])
    t = (est[:, 0] - t0) / 1e9
    est = est[(t >= lo) & (t <= hi)]
    t = t[(t >= lo) & (t <= hi)]
    ref = np.column_stack([np.interp(t, gt.t[sel], c[sel]) for c in (gt.x, gt.y, gt.z)])
    d2 = np.sum((ref[:, :2] - est[:, 1:3]) ** 2, axis=1)
    return float(np.sqrt(np.mean(d2 + (ref[:, 2] + 1 - est[:, 3]) ** 2))), float(np.sqrt(np.mean(d2)))


def test_hanyang_import_reproduces_the_authors_rmse(hanyang_dir, tmp_path, capsys) -> None:
    """Frame and clock are right: the authors' RMSE of their own ESKF and LS, recomputed from our
    recording's reference, to 1e-6 (their RMSD_results.txt), on every shared run."""
    import re

    from tests.conftest import HANYANG_RUNS

    for run in HANYANG_RUNS:
        out = tmp_path / run.replace("/", "-")
        rc, stdout, _ = run_cli(capsys, "import", "hanyang", hanyang_dir / run, "--out", out)
        assert rc == 0 and "4 anchors" in stdout
        rec = load_recording(out)
        stated = dict(
            re.findall(r"^(\w+ RMSE(?:_2d)?): ([0-9.]+)", (hanyang_dir / run / "RMSD_results.txt").read_text(), re.M)
        )
        for name, file in (("ESKF", "ESKF.csv"), ("LS", "LS.csv")):
            rmse, rmse_2d = _authors_rmse(hanyang_dir / run, rec, file)
            assert abs(rmse - float(stated[f"{name} RMSE"])) < 1e-6, (run, name, rmse)
            assert abs(rmse_2d - float(stated[f"{name} RMSE_2d"])) < 1e-6, (run, name, rmse_2d)
        # The range stamps run late against the reference's clock: measured, moved, written down.
        assert -0.5 < rec.meta["time_offset_s"] < -0.1
        assert rec.meta["tag_height"] == 1.0 and len(rec.anchors) == 4 and rec.odometry is None
        assert {"rx_power", "fp_power"} <= set(rec.ranges.columns)


def test_hanyang_time_offset_can_be_given(hanyang_dir) -> None:
    from data.importers import import_hanyang

    run = hanyang_dir / "LOS/Trajectory_A/Case_1"
    given = import_hanyang(run, time_offset=0.0)
    measured = import_hanyang(run)
    assert given.meta["time_offset_source"] == "given" and given.meta["time_offset_s"] == 0.0
    np.testing.assert_allclose(measured.ranges.t - given.ranges.t, measured.meta["time_offset_s"], atol=1e-9)
