"""``epsnode ablate``: every scenario x policy x novelty variant x seed, cached, in parallel.

In its roles: ``config`` (the typed TOML config and its checks), ``plan`` (what each policy is,
the recordings and detectors it needs, the units), ``runner`` (one unit, the cache), ``report``
(rows, then markdown and files), ``rerun`` (the Rerun view). Each run is cached under DIR/cache by
a hash of what determines it (recording contents, policy, model, calibration, code version).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from eval.ablation.config import AblationConfig, RecordingSpec, TrainingSpec, check, load_config
from eval.ablation.methods import BASELINES
from eval.ablation.plan import Unit, prepare
from eval.ablation.report import CLASSICAL, POLICY_ORDER, paired_rows, summarize, summary_rows, write_outputs
from eval.ablation.runner import RESULT_COLUMNS, execute, run_unit

__all__ = [
    "BASELINES",
    "CLASSICAL",
    "POLICY_ORDER",
    "RESULT_COLUMNS",
    "AblationConfig",
    "RecordingSpec",
    "TrainingSpec",
    "Unit",
    "ablate",
    "check",
    "execute",
    "load_config",
    "paired_rows",
    "prepare",
    "run_unit",
    "summarize",
    "summary_rows",
]


def ablate(
    config: str | Path | AblationConfig,
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    rerun_mode: str | None = "save",
    rerun_target: str | None = None,
    progress: bool = True,
    extra_logging: Callable | None = None,
) -> list[dict]:
    """The whole command: check, prepare, run (cached), write results, log to Rerun.

    ``config`` is a TOML file or a config built as data (checked all the same).
    ``extra_logging(stream, units)`` may add to the Rerun recording (the demo's grid maps) and
    returns the ``eval.rerun_blueprint.MapsInfo`` of the maps it logged, or None.
    """
    from eval.executors import make

    if isinstance(config, AblationConfig):
        cfg = config
        check(cfg)
    else:
        cfg = load_config(config)
    out = Path(out)
    map_unordered = make(executor, workers, address)  # fails now if, say, Ray is missing
    units, made = prepare(cfg, out, progress, map_unordered)
    rows = execute(units, out, map_unordered, progress)
    text = cfg.to_toml() if isinstance(config, AblationConfig) else Path(config).read_text()
    write_outputs(out, rows, text, made)
    if rerun_mode:
        from eval.ablation.rerun import log_runs
        from eval.rerun_log import recording

        target = rerun_target or (str(out / "ablation.rrd") if rerun_mode == "save" else None)
        with recording(rerun_mode, target) as stream:
            ran = [(u, r) for u, r in zip(units, rows, strict=True) if r.get("started", 1)]  # (as in the tables)
            maps = extra_logging(stream, units) if extra_logging else None
            log_runs(stream, cfg, [u for u, _ in ran], [r for _, r in ran], maps)
    return rows
