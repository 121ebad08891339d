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
