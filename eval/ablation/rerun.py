"""The ablation in Rerun: each scenario's first seed, its scene and its run by every filter policy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from data.recording import load_recording
from eval.ablation.config import AblationConfig
from eval.ablation.plan import Unit, method


@dataclass
class Logged:
    """What :func:`log_runs` logged, for the blueprint: the runs' entity names, each recording's
    anchor ids, and the recordings with CIRs."""

    runs: list[str] = field(default_factory=list)
    anchor_ids: dict[str, list[int]] = field(default_factory=dict)
    with_cir: set[str] = field(default_factory=set)


def log_runs(stream, cfg: AblationConfig, units: list[Unit]) -> Logged:
    """Log, for each scenario's first seed, its scene and every filter policy's run. Scenarios are
    read as the config gave them (a built-in name, a file or a generated room); of generated rooms,
    the first room's maps only."""
    from eval.rerun_log import entity, has_cir, log_recording, log_run, log_scene
    from localization.baselines import dead_reckoning

    logged = Logged()
    seen: dict[str, object] = {}
    first_seed: dict[str, int] = {}
    # One room: generated rooms each have their own walls and anchors, and twenty rooms' runs make
    # a recording of half a gigabyte. The first room's maps are logged, and the real recordings.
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
        res = method(u.policy).localize(rec, u)
        rec_name = entity(u.scenario)
        if first:
            scenario = cfg.scenario(u.scenario_source) if u.scenario_source else None
            log_scene(stream, rec_name, scenario, rec)
            odo = None
            if rec.odometry is not None:
                _, odo = dead_reckoning(rec, np.array([res.x[0, 0], res.x[0, 1], res.heading[0]]), res.t[0])
            log_recording(stream, rec_name, rec, odo, scenario)
            logged.anchor_ids[rec_name] = rec.anchor_ids.tolist()
            if has_cir(rec):
                logged.with_cir.add(rec_name)
        name = entity(f"{u.scenario}/{u.policy}" + (f"-{u.variant}" if u.variant != "-" else ""))
        log_run(stream, name, rec, res)
        logged.runs.append(name)
    return logged
