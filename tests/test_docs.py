"""The README for users: short, every relative link resolves, and its Python example runs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "CONTRIBUTING.md", "eval/docs/results.md", "eval/docs/method.md"]


def _anchors(path: Path) -> set[str]:
    heads = re.findall(r"^#+ (.*)$", path.read_text(), re.M)
    return {re.sub(r"[^a-z0-9 -]", "", h.lower()).replace(" ", "-") for h in heads}


@pytest.mark.parametrize("doc", DOCS)
def test_every_relative_link_resolves(doc: str) -> None:
    path = ROOT / doc
    for target in re.findall(r"\]\(([^)]+)\)", path.read_text()):
        if target.startswith(("http://", "https://")):
            continue
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve()
        assert dest.exists(), f"{doc}: {target}"
        assert not anchor or anchor in _anchors(dest), f"{doc}: {target}"


def test_the_readme_is_short() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300


def test_the_readme_python_example_runs(tmp_path: Path, monkeypatch) -> None:
    from data.sim import simulate_trajectory

    text = (ROOT / "README.md").read_text()
    code = re.search(r"## Python API\n\n```python\n(.*?)```", text, re.S).group(1)
    simulate_trajectory("case-c", 1, duration=20.0).save(tmp_path / "rec")
    for k in (1, 2):
        simulate_trajectory("nominal", 100 + k, duration=20.0).save(tmp_path / f"nominal-{k}")
    monkeypatch.chdir(tmp_path)
    code = code.replace("epochs=100", "epochs=5")  # the example's detector, trained briefly
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - our own documentation
    assert namespace["novel"].motion.name == "odometry+offset" and len(namespace["best"].t) == len(namespace["res"].t)
