"""The RTS smoother: filterpy's own on a linear model, better and still consistent on simulated
runs, the best of Labyrinth's log, and the same from files as in memory."""

from __future__ import annotations

import numpy as np
import pytest

from data import load_recording
from data.sim import simulate_trajectory
from eval.association import associate
from eval.metrics import in_band, nees
from localization.ekf import Config, localize
from localization.smoother import smooth, transitions
from tests.helpers import run_cli


def errors(rec, res) -> tuple[np.ndarray, np.ndarray]:
    gt = rec.ground_truth
    pairs = associate(res.t, res.position[:, :2], gt.t, np.column_stack([gt.x, gt.y]))
    return pairs.estimate - pairs.truth, pairs.index


def test_a_linear_model_is_smoothed_as_filterpy_smooths_it() -> None:
    from filterpy.kalman import KalmanFilter

    rec = simulate_trajectory("nominal", 8, duration=20.0)
    run = localize(rec, "gating", config=Config(motion="cv2d"))
    F, Q, x_pred = transitions(rec, run)
    np.testing.assert_allclose(x_pred, np.einsum("nij,nj->ni", F, np.r_[run.x[:1], run.x[:-1]]), atol=1e-12)
    x_ref, P_ref, _, _ = KalmanFilter(dim_x=4, dim_z=1).rts_smoother(run.x.copy(), run.P.copy(), F, Q)
    ours = smooth(rec, run)
    np.testing.assert_allclose(ours.x, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours.P, P_ref, rtol=0, atol=1e-9)


def test_smoothing_nominal_runs_is_better_and_consistent() -> None:
    ratios, bands = [], []
    for seed in range(2000, 2004):
        rec = simulate_trajectory("nominal", seed, duration=60.0)
        run = localize(rec, "gating")
        e_f, _ = errors(rec, run)
        sm = smooth(rec, run)
        e_s, idx = errors(rec, sm)
        ratios.append(np.sqrt(np.mean(np.sum(e_s**2, 1)) / np.mean(np.sum(e_f**2, 1))))
        bands.append(in_band(nees(e_s, sm.P[idx, :2, :2]), 2))
        assert np.all(np.linalg.eigvalsh(sm.P[:, :2, :2]) > 0)
    # The smoothed ATE at most 0.78 x the filtered one, each run (0.59-0.76 x here on the learned
    # range sigma; 0.46-0.70 x held at the told 5 cm, twice the simulator's, where the filtered run
    # is the worse: 1.27-1.90 cm against 1.41-1.55 cm, smoothed 0.87-1.02 cm against 0.91-1.13 cm).
    assert max(ratios) <= 0.78, ratios
    assert min(bands) >= 0.90, bands  # and its covariance still says how far off it is


def test_labyrinth_smoothed(labyrinth_dir) -> None:
    """libRSF's batch estimator reaches 0.088 m (Gaussian) and 0.055 m (its best mixture) here. (The
    plain odometry model, without the range offset: 0.123 m on the learned range sigma, 0.114 m
    held as told.)"""
    from data.importers import import_labyrinth

    rec = import_labyrinth(labyrinth_dir)
    default = smooth(rec, localize(rec, "gating"))
    plain = smooth(rec, localize(rec, "gating", config=Config(motion="odometry")))
    runs = {"plain": plain, "default": default}
    ate = {k: float(np.sqrt(np.mean(np.sum(errors(rec, r)[0] ** 2, 1)))) for k, r in runs.items()}
    assert ate["plain"] < 0.13 and ate["default"] <= 0.088, ate


@pytest.mark.parametrize("motion", ["auto", "cv2d"])
def test_localize_smooth_from_files_equals_smoothing_in_memory(tmp_path, capsys, motion: str) -> None:
    from eval.trajectory_io import read_trajectory

    rec = simulate_trajectory("case-c", 9, duration=30.0)
    rec.save(tmp_path / "rec")
    rc, out, _ = run_cli(
        capsys, "localize", tmp_path / "rec", "--motion", motion, "--smooth", "--out", tmp_path / "run"
    )
    assert rc == 0 and "smoothed (filtered:" in out
    mem = smooth(
        load_recording(tmp_path / "rec"),
        localize(load_recording(tmp_path / "rec"), "gating", config=Config(motion=motion)),
    )
    tr = read_trajectory(tmp_path / "run")
    np.testing.assert_array_equal(tr.t, mem.t)
    np.testing.assert_allclose(tr.position, mem.position[:, :2], rtol=0, atol=0)
    np.testing.assert_allclose(tr.cov[:, 0, 1], mem.P[:, 0, 1], rtol=0, atol=0)
