"""``epsnode demo``: the embedded default, end to end, in about two minutes.

Simulates the paper's room (small and seeded), trains the ``rng`` and ``rng-fp`` detectors on nominal
trajectories, runs the ablation on ``case-b`` and ``case-c`` trajectories (and ``nominal``, to show
what novelty weighting costs when nothing changed), adds the real Labyrinth recording when
``../shared/data`` is present, prints the table and writes ``report.md``, its figures and
``demo.rrd`` into OUT.
"""

from __future__ import annotations

import time
from pathlib import Path

from eval.ablation import POLICY_ORDER, AblationConfig, RecordingSpec, TrainingSpec, ablate, summarize

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"

POLICIES = list(POLICY_ORDER)


def demo_config(labyrinth: Path | None, seeds: int = 2, duration: float = 60.0) -> AblationConfig:
    """The demo's ablation, as data: every policy on nominal, case B and case C, two detectors."""
    return AblationConfig(
        seeds=list(range(seeds)),
        policies=POLICIES,
        variants=["rng", "rng-fp"],
        scenarios=["nominal", "case-b", "case-c"],
        recordings=[RecordingSpec(str(labyrinth), "labyrinth", "labyrinth")] if labyrinth is not None else [],
        duration=duration,
        path="lawnmower",
        training=TrainingSpec("nominal", trajectories=3, duration=duration, epochs=300),
    )


def log_grid_maps(stream, units):
    """The paper's maps for case B: e_total per detector, e_i per anchor, and the true range error
    (``eval.rerun_blueprint.MapsInfo``, or None without a detector)."""
    import numpy as np

    from data.sim import load_scenario, simulate_campaign
    from eval.rerun_blueprint import MapsInfo
    from eval.rerun_log import log_map
    from novelty.detector import EPSNoDe
    from novelty.maps import grid_maps

    models = {u.variant: u.model for u in units if u.model}
    if not models:
        return None
    scenario = load_scenario("case-b")
    root = f"maps/{scenario.name}"
    campaign = simulate_campaign(scenario, 1000, samples=10)
    truth, anchor_ids = None, []
    for variant, path in sorted(models.items()):
        m = grid_maps(campaign, EPSNoDe.load(path).score_recording(campaign))
        log_map(stream, f"{root}/e_total/{variant}", scenario, m.e_total, f"{scenario.name}: e_total, {variant} [m]")
        for k, aid in enumerate(m.anchor_ids):
            title = f"{scenario.name}: e_i of anchor {aid}, {variant} [m]"
            log_map(stream, f"{root}/e_i/{variant}/anchor_{aid}", scenario, m.anchors[:, k], title)
        truth, anchor_ids = m.truth, [int(a) for a in m.anchor_ids]
    title = f"{scenario.name}: mean |range - true distance| [m]"
    log_map(stream, f"{root}/truth", scenario, np.asarray(truth), title)
    return MapsInfo(scenario.name, sorted(models), anchor_ids)


def run_demo(
    out: str | Path,
    seeds: int = 2,
    duration: float = 60.0,
    workers: int | None = None,
    rerun_mode: str = "save",
    rerun_target: str | None = None,
    progress: bool = True,
) -> str:
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labyrinth = SHARED / "labyrinth"
    cfg = demo_config(labyrinth if labyrinth.is_dir() else None, seeds, duration)
    header = "# Written by `epsnode demo`; run it again with `epsnode ablate demo.toml --out DIR`.\n"
    (out / "demo.toml").write_text(header + cfg.to_toml())
    target = rerun_target or (str(out / "demo.rrd") if rerun_mode == "save" else None)
    rows = ablate(
        cfg,
        out,
        workers=workers,
        rerun_mode=rerun_mode,
        rerun_target=target,
        progress=progress,
        extra_logging=log_grid_maps,
    )
    table = summarize(rows)
    elapsed = time.perf_counter() - t0
    report = [
        "# epsnode demo",
        "",
        "Simulated office (the paper's protocol): detectors trained on nominal trajectories only, "
        f"{seeds} seeds x {duration:g} s per scenario"
        + ("; plus the real Labyrinth recording (Pfeifer, TU Chemnitz, CC BY-SA 4.0)." if labyrinth.is_dir() else "."),
        "",
        table,
        "",
        "![ATE per policy](ate_boxplots.png)",
        "",
        f"Open the recording: `rerun {Path(target).name if target else 'demo.rrd'}`. Ran in {elapsed:.0f} s.",
        "",
    ]
    (out / "report.md").write_text("\n".join(report))
    return table
