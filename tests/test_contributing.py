"""CONTRIBUTING.md's examples as code: each Python block is ruff-clean and runs, and what it
registers works - the motion model in the filter (its heading: none, not a state entry), the
policy in a chain, the gate compiled and interpreted alike, the score from the command line, the
importer from the command line."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from data.importers import IMPORTERS
from data.sim import simulate_trajectory
from localization import jit
from localization.ekf import Config, localize
from localization.models import MOTIONS
from localization.policies import POLICIES
from localization.ranges import SCORERS
from tests.helpers import run_cli

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "CONTRIBUTING.md").read_text(), re.S)


def test_every_python_block_is_ruff_clean(tmp_path: Path) -> None:
    assert len(BLOCKS) == 5  # a motion model, a policy, a gate, a score, an importer
    for k, block in enumerate(BLOCKS):
        path = tmp_path / f"block_{k}.py"
        path.write_text(block)
        ruff = subprocess.run(
            [str(Path(sys.executable).parent / "ruff"), "check", "--config", str(ROOT / "pyproject.toml"), str(path)],
            capture_output=True,
            text=True,
        )
        assert ruff.returncode == 0, f"block {k}:\n{ruff.stdout}"


@pytest.fixture
def registered(tmp_path_factory):
    """The blocks run as modules of their own (numba caches a kernel beside its file), their
    registrations undone afterwards."""
    added = ((MOTIONS, "walk"), (POLICIES, "floor"), (POLICIES, "cap"), (SCORERS, "fix-rms"))
    added += ((POLICIES, "fix-rms"), (IMPORTERS, "yourset"))
    assert not any(name in registry for registry, name in added)
    where = tmp_path_factory.mktemp("contributing")
    for k, block in enumerate(BLOCKS):
        path = where / f"contributing_block_{k}.py"
        path.write_text(block)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        spec.loader.exec_module(importlib.util.module_from_spec(spec))
    yield
    for registry, name in added:
        registry.pop(name, None)


def test_the_motion_model_runs_in_the_filter_and_has_no_heading(registered) -> None:
    rec = simulate_trajectory("nominal", 3, duration=15.0)
    res = localize(rec, "gating", config=Config(motion="walk"))
    assert res.motion.name == "walk" and np.isnan(res.heading).all()
    gt = rec.ground_truth
    err = np.hypot(res.position[:, 0] - np.interp(res.t, gt.t, gt.x), res.position[:, 1] - np.interp(res.t, gt.t, gt.y))
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_the_policy_floors_r_in_a_chain(registered) -> None:
    rec = simulate_trajectory("nominal", 3, duration=10.0)
    d = localize(rec, "floor+gating").diagnostics
    assert np.allclose(d["R"], d["sigma"] ** 2 + 0.01)  # the range variance the run went on, and the floor's 0.01


def test_the_gate_rejects_what_it_says_compiled_and_interpreted_alike(registered, monkeypatch) -> None:
    rec = simulate_trajectory("case-c", 3, duration=40.0)  # NLoS ranges 0.2-1 m long
    d = localize(rec, "cap").diagnostics
    rejected = d["used"] == 0
    assert 0 < rejected.sum() < len(rejected)
    np.testing.assert_array_equal(rejected, np.abs(d["innovation"]) > 0.15)
    assert all(g.startswith("nis ") for g in d["gate"][rejected])
    monkeypatch.setattr(jit, "INTERPRETED_EVENTS", 0)  # the same run, compiled
    compiled = localize(rec, "cap").diagnostics
    for name in ("innovation", "R", "used", "gate"):
        np.testing.assert_array_equal(compiled[name], d[name])


def test_the_score_weighs_ranges_from_the_command_line(registered, tmp_path: Path, capsys) -> None:
    simulate_trajectory("nominal", 3, duration=15.0).save(tmp_path / "rec")
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--policy", "fix-rms+gating", "--out", tmp_path / "o")
    assert rc == 0, err
    import csv

    with open(tmp_path / "o" / "diagnostics.csv") as f:
        rows = list(csv.DictReader(f))
    score = np.array([float(r["score"]) for r in rows])
    R = np.array([float(r["R"]) for r in rows])
    sigma = np.array([float(r["sigma"]) for r in rows])
    has = np.isfinite(score)
    assert has.mean() > 0.9 and np.all(score[has] >= 0)
    np.testing.assert_allclose(R[has], sigma[has] ** 2 + score[has] ** 2, rtol=1e-12)  # sigma^2 + err^2


def test_the_importer_imports_from_the_command_line(registered, tmp_path: Path, capsys) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "anchors.csv").write_text("id,x,y,z\n1,0,0,2\n2,6,0,2\n3,6,5,2\n4,0,5,2\n")
    (src / "ranges.csv").write_text("t,id,d\n" + "".join(f"{0.1 * k:.1f},{1 + k % 4},3.5\n" for k in range(40)))
    rc, out, err = run_cli(capsys, "import", "yourset", src, "--out", tmp_path / "rec")
    assert rc == 0, err
    from data import load_recording

    rec = load_recording(tmp_path / "rec")
    assert len(rec.ranges) == 40 and rec.anchor_ids.tolist() == [1, 2, 3, 4]
    rc, out, err = run_cli(capsys, "import", "yourset", tmp_path / "nowhere", "--out", tmp_path / "rec2")
    assert rc == 2 and "nowhere" in err and err.count("\n") == 1
