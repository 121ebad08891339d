"""The Ray executor runs the same work units as the local one, with identical results."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import run_cli

ray = pytest.importorskip("ray", reason="the Ray executor is the optional extra epsnode[ray]")


@pytest.fixture
def local_ray():
    yield
    ray.shutdown()


def test_local_and_ray_executors_give_identical_results(tmp_path: Path, capsys, local_ray) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        'seeds = [0, 1]\npolicies = ["fixed", "gating", "robust"]\nduration = 15.0\n[[scenarios]]\nname = "case-b"\n'
    )
    rc, _, _ = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "local", "--workers", "1")
    assert rc == 0
    rc, _, _ = run_cli(capsys, "ablate", cfg, "--out", tmp_path / "ray", "--executor", "ray")
    assert rc == 0
    assert ray.is_initialized()  # it really ran on Ray

    def rows(d: str) -> list[str]:
        # Everything but the last column, runtime_s, which is a measurement of the run itself.
        return [line.rsplit(",", 1)[0] for line in (tmp_path / d / "results.csv").read_text().splitlines()]

    assert len(rows("local")) == 7
    assert rows("local") == rows("ray")
