"""The ablation in Rerun: the scene, and each scenario's first seed run by every filter policy."""

from __future__ import annotations

import numpy as np

from data.recording import load_recording
from eval.ablation.config import AblationConfig
from eval.ablation.plan import Unit, method


def log_runs(stream, cfg: AblationConfig, units: list[Unit]) -> list[str]:
    """Log the scene and, for each scenario's first seed, every filter policy's run; returns the
    runs' entity names. Scenarios are read as the config gave them (a built-in name, a file or a
    generated room); of generated rooms, the first room's maps only."""
    from eval.pipeline import run
    from eval.rerun_log import entity, log_recording, log_run, log_scene
    from localization.baselines import dead_reckoning
    from novelty.detector import EPSNoDe

    names = []
    logged_scene = False
    seen: dict[str, object] = {}
    first_seed: dict[str, int] = {}
    # One room in the scene: generated rooms each have their own walls and anchors, which drawn
    # together hide each other (and twenty rooms' runs make a recording of half a gigabyte). The
    # first room's maps are logged, and the real recordings (no room).
    rooms = [u.room for u in units if u.room]
    units = [u for u in units if not u.room or u.room == rooms[0]]
    for u in units:
        first_seed.setdefault(u.scenario, u.seed)
    for u in units:
        if not method(u.policy).logged or u.seed != first_seed[u.scenario]:
            continue
        first = u.recording not in seen
        if first:
            seen[u.recording] = load_recording(u.recording)
        rec = seen[u.recording]
        res = run(rec, u.policy, EPSNoDe.load(u.model) if u.model else None, residual=u.residual_scale)
        if first:
            scenario = cfg.scenario(u.scenario_source) if u.scenario_source else None
            if not logged_scene and scenario is not None:
                log_scene(stream, scenario, rec)
                logged_scene = True
            odo = None
            if rec.odometry is not None:
                _, odo = dead_reckoning(rec, np.array([res.x[0, 0], res.x[0, 1], res.heading[0]]), res.t[0])
            log_recording(stream, entity(u.scenario), rec, odo, scenario)
        name = entity(f"{u.scenario}/{u.policy}" + (f"-{u.variant}" if u.variant != "-" else ""))
        log_run(stream, name, rec, res)
        names.append(name)
    return names
