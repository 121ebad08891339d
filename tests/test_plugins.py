"""A user's package extends the registries through entry points (``data.plugins``): installed as a
distribution on the path (its ``.dist-info`` with ``entry_points.txt``, what ``pip install``
writes), its policy is in ``epsnode localize --help`` and runs, with no edit of ours."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from data.plugins import Registry
from data.sim import simulate_trajectory

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = '''
import numpy as np
from localization.policies import Policy


class Floor(Policy):
    """Never trust a range to better than 10 cm."""

    name = "floor"

    def columns(self, inputs):
        return np.full(len(inputs), 0.01), np.zeros(len(inputs))
'''


def _install(site: Path, entry_points: str) -> None:
    """A distribution as pip leaves it in site-packages: the module and its metadata."""
    site.mkdir(exist_ok=True)
    (site / "floor_plugin.py").write_text(PLUGIN)
    info = site / "floor_plugin-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: floor-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)


def _epsnode(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], capture_output=True, text=True, env=env, cwd=ROOT)


def test_an_installed_plugin_policy_is_in_the_help_and_runs(tmp_path: Path) -> None:
    _install(tmp_path / "site", "[epsnode.policies]\nfloor = floor_plugin:Floor\n")
    simulate_trajectory("nominal", 2, duration=10.0).save(tmp_path / "rec")
    helped = _epsnode(tmp_path / "site", "localize", "--help")
    assert helped.returncode == 0 and "floor" in helped.stdout.replace("\n", " "), helped.stdout
    ran = _epsnode(tmp_path / "site", "localize", str(tmp_path / "rec"), "--policy", "floor+gating", "--out",
                   str(tmp_path / "run"))  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    assert "policy floor+gating" in ran.stdout and (tmp_path / "run" / "trajectory.csv").is_file()
    without = _epsnode(tmp_path / "empty", "localize", str(tmp_path / "rec"), "--policy", "floor", "--out",
                       str(tmp_path / "run2"))  # fmt: skip
    assert without.returncode == 2 and "unknown policy 'floor'" in without.stderr


def test_a_plugin_that_takes_a_built_in_name_or_fails_to_load_is_named(tmp_path: Path) -> None:
    _install(tmp_path / "site", "[epsnode.policies]\ngating = floor_plugin:Floor\n")
    taken = _epsnode(tmp_path / "site", "localize", "--help")
    assert taken.returncode == 2 and "'gating' is built in" in taken.stderr and "floor-plugin" in taken.stderr
    assert "Traceback" not in taken.stderr
    _install(tmp_path / "site", "[epsnode.policies]\nfloor = floor_plugin:Missing\n")
    broken = _epsnode(tmp_path / "site", "localize", "--help")
    assert broken.returncode == 2 and "failed to load: AttributeError" in broken.stderr, broken.stderr


def test_a_registry_reads_its_group_once_and_takes_entries_from_code(monkeypatch) -> None:
    calls = []

    def entry_points(group: str):
        calls.append(group)
        return []

    monkeypatch.setattr("data.plugins.entry_points", entry_points)
    reg = Registry("epsnode.test", {"a": 1})
    reg["b"] = 2
    assert dict(reg) == {"a": 1, "b": 2} and list(reg) == ["a", "b"] and calls == ["epsnode.test"]
    del reg["b"]
    assert "b" not in reg and len(reg) == 1 and calls == ["epsnode.test"]
    with pytest.raises(KeyError):
        reg["c"]
