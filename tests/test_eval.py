"""Evaluation: metric known answers, association, the ablation runner, Rerun output, the demo."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from data.errors import UserError
from data.recording import load_recording
from data.sim import simulate_trajectory
from eval import metrics
from eval.ablation import summarize
from eval.association import align, associate, umeyama
from eval.rerun_log import entity_counts
from localization.ekf import Config, localize
from tests.helpers import position_errors, run_cli


def test_shifted_trajectory_has_ate_of_the_shift() -> None:
    t = np.linspace(0, 10, 200)
    truth = np.column_stack([np.cos(t), np.sin(2 * t)])
    est = truth + np.array([0.06, 0.08])  # |shift| = 0.1 m
    a = metrics.ate(est, truth)
    for k in ("rmse", "mean", "median", "p95", "max"):
        assert a[k] == pytest.approx(0.1)
    aligned, _ = align(est, truth, "se2")
    assert metrics.ate(aligned, truth)["rmse"] < 1e-9
    assert metrics.rpe(est, truth, 0.5)["rmse"] < 1e-12  # a constant shift moves no relative motion


def test_umeyama_recovers_rotation_translation_scale() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 2))
    ang = 0.7
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    dst = 1.8 * src @ R.T + np.array([3.0, -2.0])
    R_hat, t_hat, s_hat = umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(R_hat, R, atol=1e-10)
    np.testing.assert_allclose(t_hat, [3.0, -2.0], atol=1e-10)
    assert s_hat == pytest.approx(1.8)
    R2, _, s2 = umeyama(src, dst, with_scale=False)
    np.testing.assert_allclose(R2, R, atol=1e-10)
    assert s2 == 1.0


def test_association_interpolates_and_refuses_gaps() -> None:
    t_gt = np.array([0.0, 0.1, 0.2, 1.0, 1.1])
    p_gt = np.column_stack([t_gt * 10, np.zeros(5)])
    yaw = np.array([3.1, -3.1, -3.0, 0.0, 0.0])
    pairs = associate(np.array([0.05, 0.6, 1.05, 2.0]), np.zeros((4, 2)), t_gt, p_gt, yaw, max_gap=0.15)
    np.testing.assert_array_equal(pairs.index, [0, 2])  # 0.6 s falls in a 0.8 s gap; 2.0 s is outside
    np.testing.assert_allclose(pairs.truth[:, 0], [0.5, 10.5])
    assert abs(abs(pairs.truth_yaw[0]) - np.pi) < 0.01  # on the circle, not through zero
    shifted = associate(np.array([0.0]), np.zeros((1, 2)), t_gt, p_gt, offset=0.05)
    np.testing.assert_allclose(shifted.truth[0, 0], 0.5)


def test_error_map_and_consistency_known_answers() -> None:
    truth = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 0.0], [1.0, 1.0]])
    m = metrics.error_map(truth, np.array([1.0, 3.0, 5.0, 7.0]), (0.0, 0.0), 1.0, (2, 2))
    np.testing.assert_allclose(m, [[2.0, 5.0], [np.nan, 7.0]])
    rng = np.random.default_rng(1)
    cov = np.tile(np.diag([0.04, 0.01]), (20000, 1, 1))
    e = rng.multivariate_normal([0, 0], cov[0], size=20000)
    assert metrics.in_band(metrics.nees(e, cov), 2) == pytest.approx(0.95, abs=0.01)


def test_paired_comparison_known_answers() -> None:
    b = np.linspace(0.010, 0.019, 10)
    worse = metrics.paired_comparison(b + 0.001, b)  # 1 mm worse on every seed
    assert worse["n"] == 10 and worse["at_or_below"] == 0
    assert worse["difference"] == pytest.approx(0.001) and worse["se"] == pytest.approx(0.0, abs=1e-15)
    assert worse["ratio"] == pytest.approx(np.mean(b + 0.001) / np.mean(b))
    # all ten signs alike: the exact two-sided signed-rank p is 2 / 2^10
    assert worse["p"] == pytest.approx(2 / 1024)
    assert metrics.paired_comparison(b - 0.001, b)["at_or_below"] == 10
    same = metrics.paired_comparison(b, b)
    assert same["p"] == 1.0 and same["at_or_below"] == 10 and same["ratio"] == 1.0
    # + 1, 2, 3 and - 4 mm: W = min(1 + 2 + 3, 4) = 4; of the 16 sign patterns 7 give W+ <= 4: p = 2 x 7 / 16
    mixed = metrics.paired_comparison(b[:4] + np.array([1e-3, 2e-3, 3e-3, -4e-3]), b[:4])
    assert mixed["p"] == pytest.approx(14 / 16) and mixed["at_or_below"] == 1
    one = metrics.paired_comparison(b[:1], b[:1] + 0.001)
    assert one["n"] == 1 and np.isnan(one["se"]) and np.isnan(one["p"])
    with pytest.raises(ValueError, match="paired"):
        metrics.paired_comparison(b, b[:3])


def test_ablation_summary_pairs_novelty_with_the_best_classical_policy() -> None:
    base = np.linspace(0.010, 0.019, 10)
    per_policy = {"fixed": base + 0.5, "gating": base, "robust": base + 0.004, "oracle": base - 0.002}
    rows = [
        {"scenario": "case-b", "policy": p, "variant": "-", "seed": k, "ate_rmse": a[k]}
        for p, a in per_policy.items()
        for k in range(10)
    ]
    rows += [
        {"scenario": "case-b", "policy": "novelty", "variant": "rng", "seed": k, "ate_rmse": base[k] - 0.001}
        for k in range(10)
    ]
    for r in rows:
        r.update(ate_p95=r["ate_rmse"], nees_in_band=float("nan"))
    table = summarize(rows)
    line = next(x for x in table.splitlines() if x.startswith("| case-b | novelty | rng | 0.0"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    # against gating (robust is worse), 1 mm better on each of the ten seeds
    assert cells[4:9] == [
        "gating",
        f"{np.mean(base - 0.001) / np.mean(base):.4f}",
        "-1.000 +- 0.000",
        "10 of 10",
        "0.00",
    ]
    assert float(cells[3]) == pytest.approx(np.mean(base - 0.001) / np.mean(base + 0.5), abs=5e-4)
    assert float(cells[9]) == pytest.approx(np.mean(base - 0.001) / np.mean(base - 0.002), abs=5e-4)
    assert "Paired by seed" not in summarize([r for r in rows if r["policy"] != "novelty"])


def _estimated(out: str) -> dict[str, tuple[float, float]]:
    """``localize``'s "estimated:" line as {state: (value, sd)}."""
    line = next(x for x in out.splitlines() if x.startswith("estimated: "))
    found = re.findall(r"([^;]+?) ([+-][0-9.]+) \(sd ([0-9.]+)\)", line[len("estimated: ") :])
    return {k.strip(): (float(v), float(sd)) for k, v, sd in found}


def test_localize_reports_the_states_it_estimated(tmp_path: Path, capsys, labyrinth_dir) -> None:
    """Labyrinth's antenna delay (ranges ~10 cm long) and, with the calibration states, the wheels'
    calibration on a simulated run, told on the command line with their sd."""
    run_cli(capsys, "import", "labyrinth", labyrinth_dir, "--out", tmp_path / "lab")
    rc, out, _ = run_cli(capsys, "localize", tmp_path / "lab", "--out", tmp_path / "run")
    offset, sd = _estimated(out)["range offset [m]"]
    assert rc == 0 and 0.05 < offset < 0.15 and 0 < sd < 0.02
    simulate_trajectory("nominal", 2000, duration=120.0).save(tmp_path / "rec")
    rc, out, _ = run_cli(capsys, "localize", tmp_path / "rec", "--motion", "odometry+calib", "--out", tmp_path / "cal")
    found = _estimated(out)
    states = sorted(k for k in found if not k.startswith("sigma "))
    assert rc == 0 and states == ["kappa [rad/m]", "turn scale error"]
    # and each anchor's range sigma as the log reads it (the told 5 cm too large for the simulator's)
    sigmas = [found[f"sigma {i} [m]"][0] for i in load_recording(tmp_path / "rec").anchor_ids]
    assert all(0.015 < s < 0.04 for s in sigmas), sigmas
    assert abs(found["kappa [rad/m]"][0] - 0.0588) < 0.01 and found["kappa [rad/m]"][1] < 0.01  # drawn: 0.0588


def test_localize_then_evaluate_cli(tmp_path: Path, capsys) -> None:
    rec = simulate_trajectory("case-c", 4, duration=30.0)
    rec.save(tmp_path / "rec")
    rc, out, _ = run_cli(capsys, "localize", tmp_path / "rec", "--policy", "gating", "--out", tmp_path / "run")
    assert rc == 0 and "ATE RMSE" in out
    # The default model's range offset stayed closed: only the anchors' range sigmas are estimated.
    assert all(k.startswith("sigma ") for k in _estimated(out)), out
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "diagnostics.csv",
        "trajectory.csv",
        "trajectory.tum",
    ]
    rc, out, _ = run_cli(capsys, "evaluate", tmp_path / "run", tmp_path / "rec", "--out", tmp_path / "ev")
    assert rc == 0
    import json

    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["ate"]["rmse"] < 0.1 and m["consistency"]["nees_in_band"] > 0.5
    rc, out2, _ = run_cli(
        capsys, "evaluate", tmp_path / "run" / "trajectory.tum", tmp_path / "rec", "--out", tmp_path / "ev2"
    )
    m2 = json.loads((tmp_path / "ev2" / "metrics.json").read_text())
    assert m2["ate"]["rmse"] == pytest.approx(m["ate"]["rmse"], abs=1e-6)  # the TUM file holds the same path


BAD_CONFIGS = {
    "unknown policy": (
        'policies = ["fixed", "kalman-magic"]\n[[scenarios]]\nname = "nominal"\n',
        "unknown policy 'kalman-magic'",
    ),
    "missing recording": (
        'policies = ["fixed"]\n[[recordings]]\npath = "nowhere"\n',
        "recordings[0]: no such recording 'nowhere'",
    ),
    "variant without a model": (
        'policies = ["novelty"]\nvariants = ["rng"]\n[[scenarios]]\nname = "case-b"\n',
        "variant 'rng' has no model",
    ),
    "unknown key": ('polices = ["fixed"]\n[[scenarios]]\nname = "nominal"\n', "unknown key 'polices'"),
    "unknown motion model": (
        'policies = ["gating@segway"]\n[[scenarios]]\nname = "nominal"\n',
        "policies: 'gating@segway': unknown motion model 'segway' (known: auto, odometry,",
    ),
    "a misspelt training key": (
        'policies = ["fixed"]\n[training]\nepoch = 3\n[[scenarios]]\nname = "nominal"\n',
        "a.toml: unknown key 'training.epoch' (known: corruption, duration, epochs,",
    ),
    "a recording without its path": (
        'policies = ["fixed"]\n[[recordings]]\nname = "mine"\n',
        "a.toml: missing key 'recordings[0].path'",
    ),
    "duration not a number": (
        'policies = ["fixed"]\nduration = "long"\n[[scenarios]]\nname = "nominal"\n',
        "a.toml: 'duration' must be a number, not 'long'",
    ),
    "smooth not a flag": (
        'policies = ["fixed"]\nsmooth = "yes"\n[[scenarios]]\nname = "nominal"\n',
        "'smooth' must be true or false, not 'yes'",
    ),
    "a sigma band below 1": (
        'policies = ["fixed"]\nsigma_band = 0.5\n[[scenarios]]\nname = "nominal"\n',
        "a.toml: 'sigma_band' must be >= 1 (inf: the range sigma always as told), not 0.5",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_ablation_configs_fail_before_any_work(case: str, tmp_path: Path, capsys) -> None:
    text, message = BAD_CONFIGS[case]
    (tmp_path / "a.toml").write_text(text)
    rc, out, err = run_cli(capsys, "ablate", tmp_path / "a.toml", "--out", tmp_path / "out")
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "out").exists()


def test_ablation_caches_and_is_reproducible(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "a.toml"
    cfg.write_text(
        'seeds = [0]\npolicies = ["fixed", "robust", "oracle", "odometry-only"]\nduration = 20.0\n'
        '[[scenarios]]\nname = "case-c"\n'
    )
    args = ["ablate", cfg, "--out", tmp_path / "out", "--workers", "1"]
    rc, out, _ = run_cli(capsys, *args)
    assert rc == 0
    first = (tmp_path / "out" / "results.csv").read_text()
    lines = first.splitlines()
    assert lines[0].startswith("scenario,room,policy,variant,seed,ate_rmse,ate_mean,ate_median,ate_p95")
    assert len(lines) == 5 and (tmp_path / "out" / "ablation.rrd").is_file()
    cached = sorted((tmp_path / "out" / "cache").iterdir())
    assert len(cached) == 4
    mtimes = [p.stat().st_mtime_ns for p in cached]
    rc, out2, _ = run_cli(capsys, *args)
    assert [p.stat().st_mtime_ns for p in sorted((tmp_path / "out" / "cache").iterdir())] == mtimes  # skipped
    again = (tmp_path / "out" / "results.csv").read_text()
    strip = [line.rsplit(",", 1)[0] for line in again.splitlines()]  # runtime_s differs by nature
    assert strip == [line.rsplit(",", 1)[0] for line in first.splitlines()]
    rows = {line.split(",")[2]: float(line.split(",")[5]) for line in lines[1:]}
    assert rows["oracle"] <= rows["robust"] <= rows["fixed"]


def test_an_ablations_sigma_band_reaches_the_filter_and_its_runs_cache(tmp_path: Path, capsys) -> None:
    """``sigma_band = inf`` in a config runs every filter held at the told range sigma (the run
    localize gives with ``Config(sigma_band=inf)``, not the default's), each run cached apart from
    the default's: the same folder then holds both."""
    import math

    text = 'seeds = [0]\npolicies = ["gating"]\nduration = 20.0\n[[scenarios]]\nname = "nominal"\n'
    (tmp_path / "held.toml").write_text("sigma_band = inf\n" + text)
    (tmp_path / "band.toml").write_text(text)
    ate = {}
    for name in ("held", "band"):
        rc, _, err = run_cli(capsys, "ablate", tmp_path / f"{name}.toml", "--out", tmp_path / "out", "--workers", "1")
        assert rc == 0, err
        row = (tmp_path / "out" / "results.csv").read_text().splitlines()[1]
        ate[name] = float(row.split(",")[5])
    assert len(list((tmp_path / "out" / "cache").iterdir())) == 2
    rec = simulate_trajectory("nominal", 0, duration=20.0)
    for name, band in (("held", math.inf), ("band", Config.sigma_band)):
        e = position_errors(rec, localize(rec, "gating", config=Config(sigma_band=band)))
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) == pytest.approx(ate[name], rel=1e-5), name  # (csv: 6 digits)
    assert ate["held"] != ate["band"]  # the simulator's told 5 cm is twice its scatter: the band learns it


def test_ablation_runs_motion_models_and_smoothed_variants(tmp_path: Path, capsys) -> None:
    """A policy names its motion model after '@'; ``smooth = true`` adds every filter policy's
    smoothed run (not the baselines'): rows, figures and Rerun entities of their own, and each row
    the run that localize and smooth give."""
    from eval.ablation import load_config
    from localization.smoother import smooth

    cfg = tmp_path / "a.toml"
    cfg.write_text(
        'seeds = [0]\npolicies = ["fixed", "gating@odometry+calib+offset", "odometry-only"]\nsmooth = true\n'
        'duration = 20.0\n[[scenarios]]\nname = "case-c"\n'
    )
    assert load_config(cfg).method_names()[3:] == ["fixed smoothed", "gating@odometry+calib+offset smoothed"]
    rc, _, _ = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out", "--workers", "1")
    lines = (tmp_path / "out" / "results.csv").read_text().splitlines()[1:]
    ate = {line.split(",")[2]: float(line.split(",")[5]) for line in lines}
    calibrated = "gating@odometry+calib+offset"
    assert rc == 0 and len(ate) == 5 and ate[calibrated + " smoothed"] < ate[calibrated]
    rec = simulate_trajectory("case-c", 0, duration=20.0)
    res = localize(rec, "gating", config=Config(motion="odometry+calib+offset"))
    for run, name in ((res, calibrated), (smooth(rec, res), calibrated + " smoothed")):
        e = position_errors(rec, run)
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) == pytest.approx(ate[name], rel=0.02), name
    counts = entity_counts(tmp_path / "out" / "ablation.rrd")
    assert "/case-c/gating_odometry_calib_offset_smoothed/estimate" in counts
    assert not any("odometry_only_smoothed" in k for k in counts)


def test_ablation_leaves_out_and_names_what_a_recording_cannot_run(tmp_path: Path, capsys) -> None:
    """A recording without odometry (as the outdoor Hanyang runs): an odometry motion model,
    odometry-only and the oracle are not run on it - before any work, and said in summary.md -
    while the policies the filter can run there (its constant-velocity model) are."""
    rec = tmp_path / "no-odometry"
    simulate_trajectory("case-c", 0, duration=20.0).save(rec)
    (rec / "odometry.csv").unlink()
    cfg = tmp_path / "a.toml"
    cfg.write_text(
        'seeds = [0]\npolicies = ["fixed", "gating@odometry+calib+offset", "odometry-only", "oracle"]\n'
        f'[[recordings]]\nname = "outdoor"\npath = "{rec}"\n'
    )
    rc, _, _ = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out", "--workers", "1")
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()[1:]
    assert rc == 0 and [r.split(",")[2] for r in rows] == ["fixed"]
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "gating@odometry+calib+offset on outdoor, odometry-only on outdoor, oracle on outdoor" in summary


def test_demo_writes_report_figures_and_a_complete_rrd(small_demo: Path) -> None:
    out = small_demo
    table = (out / "summary.md").read_text()
    assert "| case-b | novelty | rng |" in table and "| case-b | novelty | rng-fp |" in table
    for name in ("report.md", "ate_boxplots.png", "results.csv", "summary.md", "demo.rrd"):
        assert (out / name).is_file(), name
    counts = entity_counts(out / "demo.rrd")
    need = [
        "/case-b/scene/room",
        "/case-b/scene/furniture",
        "/case-b/scene/anchors",
        "/nominal/scene/room",
        "/case-b/obstacles",
        "/case-b/ground_truth",
        "/case-b/odometry_only",
        "/case-b/novelty/rng/estimate",
        "/case-b/novelty/rng/estimate/covariance",
        "/case-b/novelty/rng/path",
        "/case-b/novelty/rng/summary",
        "/maps/case-b/e_total/rng",
        "/maps/case-b/e_total/rng-fp",
        "/maps/case-b/truth",
        "/maps/case-b/e_i/rng/anchor_1",
    ]
    need += [
        f"/case-b/novelty/rng/series/{s}/anchor_{a}" for s in ("residual", "nis", "R", "score") for a in range(1, 5)
    ]
    need += [f"/case-b/novelty/rng/ranges/anchor_{a}" for a in range(1, 5)]
    need += ["/case-b/novelty/rng/series/R/sigma2", "/case-c/gating/series/residual/dropped"]  # sigma^2; gated
    need += [f"/case-b/cir/anchor_{a}" for a in range(1, 5)] + [f"/case-b/range_error/anchor_{a}" for a in range(1, 5)]
    missing = [n for n in need if n not in counts]
    assert not missing, missing
    # 5 states a second over the run's 30 s, the ranges' lines 2 a second per anchor.
    assert 140 <= counts["/case-b/novelty/rng/estimate"] <= 151
    assert 55 <= counts["/case-b/novelty/rng/ranges/anchor_1"] <= 61
    import rerun.chunk as rc

    assert rc.RrdReader(str(out / "demo.rrd")).blueprints()  # a layout travels with the recording


def test_shipped_ablation_configs_are_valid() -> None:
    from eval.ablation import load_config

    configs = Path(__file__).resolve().parents[1] / "eval" / "configs"
    cfg, held_out = (load_config(configs / f"ablation-{n}.toml") for n in ("10-seeds", "held-out-seeds"))
    assert len(cfg.seeds) == 10 and cfg.needs_detector() and set(cfg.scenarios) == {"nominal", "case-b", "case-c"}
    assert len(held_out.seeds) == 10 and not set(held_out.seeds) & set(cfg.seeds)
    assert (held_out.policies, held_out.variants, held_out.training) == (cfg.policies, cfg.variants, cfg.training)
    offline = load_config(configs / "offline-smoothed.toml")  # each filter policy filtered and smoothed
    assert offline.smooth and len(offline.method_names()) == 2 * len(offline.policies) == 14


def test_reproduce_writes_the_tables_for_plain_and_denoising(tmp_path: Path) -> None:
    from eval.reproduce import reproduce

    res = reproduce(tmp_path / "rep", datasets=2, samples=3, epochs=3, variants=("rng",), progress=False)
    assert set(res["detection"]) == {"rng", "rng+denoising"}
    for name in ("rng", "rng+denoising"):
        assert set(res["kl"][name]) == {"case-a", "case-b", "case-c"}
        # Under the plate the biases are metres: even three epochs rank them above the clean ranges.
        assert res["detection"][name]["case-b"]["auroc"] > 0.7, res["detection"][name]["case-b"]
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "| EPSNoDe_RNG |" in report and "| EPSNoDe_RNG, denoising (epsnode) |" in report
    written = {p.name for p in (tmp_path / "rep").iterdir()}
    assert {"report.md", "results.json", "heatmaps.png", "truth.png"} <= written
    assert json.loads((tmp_path / "rep" / "results.json").read_text())["epochs"] == 3


@pytest.mark.parametrize(
    "args, message",
    [
        (["--variants", "rng,cir"], "--variants: unknown variant 'cir' (known: rng, ma, pca, rng-fp)"),
        (["--corruption", "0"], "argument --corruption: 0 is outside (0, 1]"),
    ],
)
def test_reproduce_refuses_bad_options_before_any_work(tmp_path: Path, capsys, args, message) -> None:
    rc, out, err = run_cli(capsys, "reproduce", *args, "--out", tmp_path / "rep")
    assert rc == 2 and out == "" and message in err and err.count("\n") == 1
    assert not (tmp_path / "rep").exists()


def test_rerun_connect_without_a_viewer_fails_before_any_work(tmp_path: Path, capsys) -> None:
    simulate_trajectory("nominal", 4, duration=10.0).save(tmp_path / "rec")
    url = "rerun+http://127.0.0.1:1/proxy"  # nothing listens on port 1
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run", "--rerun", "connect", url)
    assert rc == 2 and "no Rerun viewer at " + url in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_localize_with_rerun_writes_what_the_streamed_run_writes(tmp_path: Path, capsys) -> None:
    simulate_trajectory("case-b", 4, duration=20.0).save(tmp_path / "rec")
    rc, streamed, _ = run_cli(capsys, "localize", tmp_path / "rec", "--policy", "gating", "--out", tmp_path / "a")
    assert rc == 0
    rrd = tmp_path / "view.rrd"
    rc, viewed, _ = run_cli(
        capsys, "localize", tmp_path / "rec", "--policy", "gating", "--out", tmp_path / "b", "--rerun", "save", rrd
    )
    counts = entity_counts(rrd)
    assert rc == 0 and rrd.is_file() and not Path(f"{rrd}.tmp").exists()
    # What the demo carries for its recording: the scenario's obstacles, the odometry-only path, the
    # run's path, errors and summary.
    for entity in ("obstacles", "scene/furniture", "odometry_only", "ground_truth", "range_error/anchor_1",
                   "gating/path", "gating/series/position_error/error", "gating/summary"):  # fmt: skip
        assert f"/rec/{entity}" in counts, entity
    assert viewed.replace(str(tmp_path / "b"), "OUT") == streamed.replace(str(tmp_path / "a"), "OUT")
    for name in ("trajectory.csv", "diagnostics.csv", "trajectory.tum"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_localize_learns_each_anchors_sigma_and_shows_it(tmp_path: Path, capsys) -> None:
    """--learn-sigma, told four times the truth: the estimated line gives each anchor's learned
    sigma, near the simulator's 5 cm; the viewer gets each anchor's learned sigma over time."""
    simulate_trajectory("nominal", 4, duration=30.0).save(tmp_path / "rec")
    rrd = tmp_path / "view.rrd"
    args = ["--sigma", "0.2", "--learn-sigma", "--out", tmp_path / "run", "--rerun", "save", rrd]
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", *args)
    assert rc == 0, err
    sigmas = {k: v for k, v in _estimated(out).items() if k.startswith("sigma ")}
    assert sorted(sigmas) == [f"sigma {a} [m]" for a in (1, 2, 3, 4)]
    assert all(0.03 < v < 0.09 and 0 < sd < 0.02 for v, sd in sigmas.values()), sigmas
    counts = entity_counts(rrd)
    assert all(f"/rec/gating/series/sigma/anchor_{a}" in counts for a in (1, 2, 3, 4))


def test_localize_says_which_range_sigma_it_went_on_and_why(tmp_path: Path, capsys) -> None:
    """Told a quarter of the simulator's sigma, by default (``--sigma-band 1.3``) the run says the log
    overruled it (``range sigma:`` learned, the told one too small); with ``--sigma-band inf`` it
    holds it and says so; a band below 1 is refused before any work (exit 2, the option named)."""
    simulate_trajectory("nominal", 4, duration=20.0).save(tmp_path / "rec")
    args = ["--sigma", "0.0125", "--out", tmp_path / "a"]
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", *args)
    assert rc == 0, err
    line = next(x for x in out.splitlines() if x.startswith("range sigma: "))
    assert line.startswith("range sigma: learned from t=") and "1.2 cm too small" in line, line
    args = ["--sigma", "0.0125", "--sigma-band", "inf", "--out", tmp_path / "b"]
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", *args)
    assert rc == 0 and "range sigma: as told, 1.2 cm (sigma_band inf)" in out, out + err
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--sigma-band", "0.5", "--out", tmp_path / "c")
    assert rc == 2 and "--sigma-band" in err and "0.5 is outside [1, " in err, err
    assert not (tmp_path / "c").exists()


def test_localize_says_and_shows_the_steady_mode_of_a_tag_that_stands(tmp_path: Path, capsys) -> None:
    """A tag on a stand, no odometry: the estimated line gives the steady mode's probability at the
    end (near 1), ``diagnostics.csv`` has it per range, and the viewer gets its panel; an odometry
    run has none of them."""
    import csv

    simulate_trajectory("static-tag", 3, path="static", duration=40.0, twr_rate_hz=2.5).save(tmp_path / "rec")
    rrd = tmp_path / "view.rrd"
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run", "--rerun", "save", rrd)
    assert rc == 0, err
    assert float(re.search(r"steady mode probability \+([0-9.]+)", out).group(1)) > 0.9
    with open(tmp_path / "run" / "diagnostics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[-1]["steady"]) > 0.9 and {r["plausible"] for r in rows} == {"1"}
    assert "/rec/gating/series/steady/probability" in entity_counts(rrd)
    simulate_trajectory("nominal", 4, duration=10.0).save(tmp_path / "wheels")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "wheels", "--out", tmp_path / "run2")
    assert rc == 0, err
    assert "steady mode" not in out


@pytest.mark.parametrize("rate_hz", [1, 8, 100, 1000])
def test_evaluate_pairs_with_a_reference_at_its_own_rate(rate_hz: int, tmp_path: Path, capsys) -> None:
    """The association gap follows the reference's rate: 1 Hz GNSS and 1 kHz mocap both give a number."""
    import json

    from data import GROUND_TRUTH, make_table
    from data.csvio import write_columns

    rec = simulate_trajectory("nominal", 6, duration=20.0)
    rec.save(tmp_path / "rec")
    assert run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")[0] == 0
    gt = rec.ground_truth
    t = np.arange(gt.t[0], gt.t[-1], 1.0 / rate_hz)
    ref = make_table(GROUND_TRUTH, t=t, x=np.interp(t, gt.t, gt.x), y=np.interp(t, gt.t, gt.y))
    write_columns(tmp_path / "gt.csv", ["t", "x", "y"], [ref.t, ref.x, ref.y])
    rc, out, err = run_cli(capsys, "evaluate", tmp_path / "run", tmp_path / "gt.csv", "--out", tmp_path / "ev")
    assert rc == 0, err
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert np.isfinite(m["ate"]["rmse"]) and m["ate"]["rmse"] < 0.1
    assert m["pairs"] >= 0.9 * (m["pairs"] + m["unpaired"])  # all but the states past its last sample


def test_no_ate_is_one_line_saying_why(tmp_path: Path, capsys) -> None:
    rec = simulate_trajectory("nominal", 6, duration=10.0)
    rec.save(tmp_path / "rec")
    assert run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")[0] == 0
    args = ["evaluate", tmp_path / "run", tmp_path / "rec", "--out", tmp_path / "ev", "--offset", "1000"]
    rc, out, err = run_cli(capsys, *args)
    assert rc == 2 and err.count("\n") == 1 and "do not overlap" in err and "nan" not in err.lower()
    args[-1] = "0.0037"  # between two motion-capture samples, so no stamp matches one exactly
    rc, out, err = run_cli(capsys, *args, "--max-gap", "1e-6")
    assert rc == 2 and "gap longer than 1e-06 s" in err


def test_ablation_of_a_scenario_file_writes_its_rrd_and_a_failure_leaves_nothing(
    tmp_path: Path, capsys, monkeypatch
) -> None:
    """The Rerun view loads a scenario given as a file by that file (not by its name), and a
    recording that fails half-way leaves no ablation.rrd.tmp behind."""
    (tmp_path / "room.toml").write_text('name = "my-room"\nextends = "nominal"\n')
    cfg = tmp_path / "a.toml"
    cfg.write_text('seeds = [0]\npolicies = ["fixed"]\nduration = 10.0\n[[scenarios]]\nname = "room.toml"\n')
    rc, _, err = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out", "--workers", "1")
    assert rc == 0, err
    assert (tmp_path / "out" / "ablation.rrd").is_file() and not (tmp_path / "out" / "ablation.rrd.tmp").exists()
    assert "/my-room/scene/room" in entity_counts(tmp_path / "out" / "ablation.rrd")

    def broken(*args, **kwargs):
        raise UserError("the view broke")

    monkeypatch.setattr("eval.ablation.rerun.log_runs", broken)
    rc, _, err = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "out2", "--workers", "1")
    assert rc == 2 and "the view broke" in err
    assert not (tmp_path / "out2" / "ablation.rrd.tmp").exists() and not (tmp_path / "out2" / "ablation.rrd").exists()


def test_rerun_spawn_finds_the_viewer_beside_the_interpreter(tmp_path: Path, capsys, monkeypatch) -> None:
    import sys

    from eval import rerun_log

    monkeypatch.setenv("PATH", str(tmp_path))  # not on PATH: as `.venv/bin/epsnode` runs it
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        assert rerun_log.viewer_executable() == beside
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))  # nowhere at all
    simulate_trajectory("nominal", 4, duration=10.0).save(tmp_path / "rec")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run", "--rerun", "spawn")
    assert rc == 2 and err.count("\n") == 1 and "no Rerun viewer found" in err
    assert not (tmp_path / "run").exists()  # known before any work


def test_localize_imports_only_what_it_uses(tmp_path: Path) -> None:
    """`epsnode localize` on a recording (no model, no viewer) imports none of the heavy libraries it
    does not use: every one is start-up time and memory of each run (issue 20's start-up); a short
    one (20 s) not even pyarrow (``data.csvio.SMALL_FILE``)."""
    import subprocess
    import sys

    simulate_trajectory("nominal", 0, duration=20.0).save(tmp_path / "rec")
    heavy = [
        "torch", "matplotlib", "ray", "rerun", "sklearn", "filterpy", "scipy.linalg", "scipy.stats",
        "scipy.special", "scipy.optimize", "scipy.ndimage", "data.importers", "data.sim", "pyarrow",
    ]  # fmt: skip
    code = (
        "import sys; from eval.cli import main\n"
        f"rc = main(['localize', {str(tmp_path / 'rec')!r}, '--out', {str(tmp_path / 'out')!r}])\n"
        f"print(rc, *[m for m in {heavy!r} if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split()[-1] == "0", out  # it ran, and nothing heavy came with it
    assert (tmp_path / "out" / "trajectory.csv").is_file()


def test_the_streamed_ate_is_exact_up_to_its_limit_and_within_a_bin_past_it() -> None:
    """The ATE of a streamed run holds its error norms up to a limit (numpy's statistics, to the
    bit), and past it sums and a histogram: bounded memory for an hour at 2 kHz."""
    from eval.metrics import ErrorAccumulator, error_statistics

    rng = np.random.default_rng(4)
    e = np.abs(rng.normal(0.02, 0.01, 50_000)) + rng.exponential(0.01, 50_000)
    e[::997] = 0.0  # a state exactly on the truth
    exact, binned = ErrorAccumulator(), ErrorAccumulator(exact=10_000)
    for part in np.array_split(e, 37):
        exact.add(part)
        binned.add(part)
    assert exact.statistics() == error_statistics(e)
    got, want = binned.statistics(), error_statistics(e)
    assert got["n"] == want["n"] and got["max"] == want["max"]
    for k in ("rmse", "mean", "median", "p95"):
        assert got[k] == pytest.approx(want[k], rel=2e-4), k
    assert binned._held == [] and binned._counts is not None  # (the errors themselves are gone)


def test_the_noise_studys_range_error_profile_finds_a_range_scale_error() -> None:
    """Ranges 1 % long and 5 cm late, one of them a gross outlier 5 m long: per anchor, the slope of
    the ranges less the truth against the distance is 1 cm/m and their scatter that of 1 % of the
    distance; the outlier is left out."""
    from eval.noise_study import range_error_profile

    rec = simulate_trajectory("nominal", 0, duration=10.0)
    d = rec.ranges.true_range
    z = 1.01 * d + 0.05
    z[3] += 5.0
    profile = range_error_profile(replace(rec, ranges=rec.ranges.with_columns(range=z)))
    np.testing.assert_allclose(profile["truth_slope"], 0.01, atol=1e-9)
    ids = rec.ranges.anchor_id
    sd = [np.std(0.01 * d[(ids == i) & (np.arange(len(d)) != 3)]) for i in rec.anchor_ids]
    np.testing.assert_allclose(profile["truth_sd"], sd, rtol=1e-9)


def test_the_noise_studys_table_reads_each_way_against_its_own_told_true_run() -> None:
    """eval.noise_study's table: per scenario and factor, each way's ATE over the same way's ATE
    told the truth, seed by seed (median, worst), the median NEES in band, and in how many seeds the
    band overruled the told sigma; known answers."""
    from eval.noise_study import FACTORS, table

    rows = [
        {"scenario": "s", "seed": seed, "factor": f, "way": way, "ate": ate, "nees_in_band": band,
         "overruled": way == "band 1.3" and f != 1.0 and seed == 0}
        for seed, base in ((0, 0.1), (1, 0.2))
        for way, scale in (("band 1.3", 0.5), ("learned", 1.0), ("as told", 3.0))
        for f in FACTORS
        for ate, band in [((base * (1.0 + (f != 1.0) * (seed + 1) * 0.1 * scale)), 0.9 - 0.1 * seed)]
    ]  # fmt: skip
    lines = {line.split(" | ")[1]: line for line in table(rows).splitlines() if line.startswith("| s |")}
    assert lines["1"] == "| s | 1 | 1.000, 1.000 | 0.85 | 1.000, 1.000 | 0.85 | 1.000, 1.000 | 0.85 | 0 of 2 |"
    # seed 0: 1.05 (band), 1.1 (learned) and 1.3 (as told); seed 1: 1.1, 1.2 and 1.6
    assert lines["4"] == "| s | 4 | 1.075, 1.100 | 0.85 | 1.150, 1.200 | 0.85 | 1.450, 1.600 | 0.85 | 1 of 2 |"
