"""The paper's experimental protocol as one set of simulated recordings.

Layout under OUT (``manifest.json`` lists it)::

    nominal/campaign-seed0 ... campaign-seed{D-1}     D nominal fingerprint datasets (days)
    case-a/campaign, case-b/campaign, case-c/campaign one test dataset per case (another day)
    {scenario}/trajectory-{path}-seed{s}              trajectories in every scenario
"""

from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from data.atomic import atomic_dir
from data.sim.load import load_scenario
from data.sim.scenario import BUILTIN
from data.sim.simulate import simulate_campaign, simulate_trajectory

CASES = BUILTIN[1:]  # the paper's cases A, B and C
CASE_SEED = 1000  # test days are never among the nominal training days
TRAJECTORY_SEED = 2000


def write_paper_set(
    out: str | Path,
    datasets: int = 5,
    samples: int = 20,
    trajectories: int = 1,
    duration: float = 180.0,
    path: str = "lawnmower",
    progress: bool = True,
) -> dict:
    """Simulate the whole set into ``out`` (atomically) and return its manifest."""
    jobs = [("nominal", "campaign", s, f"nominal/campaign-seed{s}") for s in range(datasets)]
    jobs += [(c, "campaign", CASE_SEED, f"{c}/campaign") for c in CASES]
    jobs += [
        (sc, "trajectory", TRAJECTORY_SEED + k, f"{sc}/trajectory-{path}-seed{TRAJECTORY_SEED + k}")
        for sc in BUILTIN
        for k in range(trajectories)
    ]
    scenarios = {name: load_scenario(name) for name in BUILTIN}
    manifest: dict = {"datasets": datasets, "samples_per_anchor": samples, "recordings": []}
    with atomic_dir(out) as tmp:
        for name, kind, seed, rel in tqdm(jobs, desc="paper set", unit="rec", disable=None if progress else True):
            if kind == "campaign":
                rec = simulate_campaign(scenarios[name], seed, samples=samples)
            else:
                rec = simulate_trajectory(scenarios[name], seed, path=path, duration=duration)
            rec.save(tmp / rel)
            manifest["recordings"].append({"scenario": name, "kind": kind, "seed": seed, "path": rel})
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest
