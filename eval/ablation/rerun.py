"""The ablation in Rerun: each scenario's first seed, its scene and its run by every filter policy."""

from __future__ import annotations

import numpy as np

from data.recording import load_recording
from data.truth import has_truth
from eval.ablation.config import AblationConfig
from eval.ablation.methods import method
from eval.ablation.plan import Unit
from eval.pipeline import estimated_text


def summary_lines(u: Unit, row: dict, estimated: dict[str, tuple[float, float]]) -> dict[str, str]:
    """The summary panel's lines for one unit's run and its metrics row (``results.csv``'s)."""

    def number(key: str, fmt: str) -> str:
        v = row.get(key)
        return format(float(v), fmt) if v not in (None, "") and float(v) == float(v) else "-"

    lines = {
        "scenario": u.scenario,
        "seed": str(u.seed),
        "ATE RMSE": f"{number('ate_rmse', '.3f')} m (p95 {number('ate_p95', '.3f')} m)",
        "NEES in band": number("nees_in_band", ".0%"),
        "NIS in band": number("nis_in_band", ".0%"),
        "re-initialisations": number("reinitialisations", ".0f"),
    }
    if estimated:
        lines["estimated"] = estimated_text(estimated)
    return lines


def log_runs(stream, cfg: AblationConfig, units: list[Unit], rows: list[dict], maps=None) -> None:
    """Log, for each scenario's first seed, its scene and every filter policy's run, with the
    blueprint (``eval.rerun_blueprint``; ``maps``: the grid maps logged already, if any). Scenarios
    are read as the config gave them (a built-in name, a file or a generated room); of generated
    rooms, the first room's only.

    The blueprint goes first (each run's panels follow from its policy and its recording): a web
    viewer reads the file in order, and with the layout and the time line known it draws each
    panel as its data arrives. The recording the viewer opens on is logged first; then each run is
    computed, logged and let go."""
    from eval.rerun_blueprint import blueprint, opened_recording
    from eval.rerun_log import entity, has_cir, log_recording, log_scene, run_entity
    from eval.rerun_run import RunInfo, RunLogger, estimated_states, series_shown
    from localization.baselines import dead_reckoning

    # One room: generated rooms each have their own walls and anchors, and twenty rooms' runs make
    # a recording of half a gigabyte. The first room's runs are logged, and the real recordings.
    rooms = [u.room for u in units if u.room]
    pairs = [(u, r) for u, r in zip(units, rows, strict=True) if not u.room or u.room == rooms[0]]
    first_seed: dict[str, int] = {}
    for u, _ in pairs:
        first_seed.setdefault(u.scenario, u.seed)
    pairs = [(u, r) for u, r in pairs if method(u.policy).logged and u.seed == first_seed[u.scenario]]
    recordings = {u.recording: load_recording(u.recording) for u, _ in pairs}
    names = {u.recording: entity(u.scenario) for u, _ in pairs}
    infos = []
    for u, row in pairs:
        rec = recordings[u.recording]
        ate = float(row["ate_rmse"]) if row.get("ate_rmse") not in (None, "") else None
        name = names[u.recording]
        info = RunInfo(run_entity(name, u.policy, u.variant), name, u.policy, u.variant, u.seed, ate)
        info.series = series_shown(rec.ground_truth is not None, len(rec.ranges) > 0, method(u.policy).reads_score)
        infos.append(info)
    anchor_ids = {names[k]: rec.anchor_ids.tolist() for k, rec in recordings.items()}
    seeds = {names[u.recording]: u.seed for u, _ in pairs}
    cir = {names[k] for k, rec in recordings.items() if has_cir(rec)}
    errors = {names[k] for k, rec in recordings.items() if has_truth(rec)}
    stream.send_blueprint(blueprint(infos, anchor_ids, maps, cir, errors, seeds))
    opened = opened_recording(infos)
    logged: set[str] = set()
    for (u, row), info in sorted(zip(pairs, infos, strict=True), key=lambda p: p[1].recording != opened):
        rec = recordings[u.recording]
        res = method(u.policy).localize(rec, u)
        if u.recording not in logged:
            logged.add(u.recording)
            scenario = cfg.scenario(u.scenario_source) if u.scenario_source else None
            log_scene(stream, info.recording, scenario, rec)
            odo = None
            if rec.odometry is not None:
                _, odo = dead_reckoning(rec, np.array([res.x[0, 0], res.x[0, 1], res.heading[0]]), res.t[0])
            log_recording(stream, info.recording, rec, odo)
        logger = RunLogger(stream, info, rec.anchor_ids, rec.anchor_positions)
        logger.add(res.t, res.position, res.P, res.diagnostics)
        lines = summary_lines(u, row, estimated_states(res.motion, res.x[-1], res.P[-1]))
        logger.finish(rec, lines, res.sigma)
