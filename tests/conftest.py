"""Shared fixtures. Real-data tests skip with a reason when ../shared/data is absent (a user's clone)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("EPSNODE_SHARED_DATA", ROOT.parent / "shared" / "data"))
LABYRINTH = SHARED_DATA / "labyrinth"
KOLAKOWSKI = SHARED_DATA / "kolakowski-cirs-2018"
HANYANG = SHARED_DATA / "hanyang" / "Dynamic_measurements"
HANYANG_RUNS = [f"{c}/Trajectory_A/Case_{k}" for c in ("LOS", "NLOS") for k in (1, 2)]


def require(path: Path) -> Path:
    if not path.is_dir():
        pytest.skip(f"real dataset not present at {path} (it is beside the repository in CI)")
    return path


@pytest.fixture(scope="session")
def labyrinth_dir() -> Path:
    return require(LABYRINTH)


@pytest.fixture(scope="session")
def kolakowski_dir() -> Path:
    return require(KOLAKOWSKI)


@pytest.fixture(scope="session")
def kolakowski_recording(kolakowski_dir):
    from data.importers import import_kolakowski

    return import_kolakowski(kolakowski_dir, progress=False)


@pytest.fixture(scope="session")
def hanyang_dir() -> Path:
    return require(HANYANG)


@pytest.fixture(scope="session")
def small_demo(tmp_path_factory) -> Path:
    """``epsnode demo`` with one seed of 30 s (its outputs, its .rrd), made once for the tests that read it."""
    from eval.demo import run_demo

    out = tmp_path_factory.mktemp("demo") / "demo"
    run_demo(out, seeds=1, duration=30.0, workers=2, progress=False)
    return out
