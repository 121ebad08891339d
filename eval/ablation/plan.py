"""The ablation's plan: what each listed policy is (a filter policy or a baseline), the recordings
and detectors it needs (simulated, imported, trained: all cached under OUT), and the units of work."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator
from dataclasses import asdict, astuple, dataclass
from pathlib import Path

from tqdm import tqdm

from data.calibration import ScoreScale
from data.recording import ODOMETRY, RecordingFiles, load_recording
from data.sim import simulate_trajectory
from eval.ablation.config import AblationConfig, TrainingSpec
from eval.ablation.methods import method
from localization.ekf import Config

# Bumped when a run's result or a detector changes for the same inputs: a run's (Unit.key) when the
# filter does, a detector's (its training key) when its training does.
CACHE_VERSION = 10
MODEL_CACHE_VERSION = 9
TRAINING_PATHS = ("lawnmower", "loop", "random")


@dataclass(frozen=True)
class Unit:
    """One run: a recording on disk, a policy, a variant ('-' when the policy reads no detector)."""

    scenario: str
    seed: int
    policy: str
    variant: str
    recording: str
    recording_digest: str
    model: str
    model_digest: str
    residual_scale: ScoreScale | None  # the residual scorer's calibration; None when no policy reads it
    simulated: bool
    scenario_source: str = ""  # the scenario's built-in name or file, as the config gave it ('' if real)
    room: str = ""  # the nominal map its detector and calibration come from ('' if real)
    sigma_band: float = Config.sigma_band  # the filter's (AblationConfig.sigma_band)

    def key(self) -> str:
        scale = None if self.residual_scale is None else [round(v, 9) for v in astuple(self.residual_scale)]
        what = [CACHE_VERSION, self.recording_digest, self.policy, self.variant, self.model_digest, scale]
        text = json.dumps([*what, repr(self.sigma_band)])
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def _digest_dir(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        if f.is_file():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class Item:
    """A recording the ablation runs on."""

    scenario: str
    seed: int
    path: Path
    simulated: bool
    source: str = ""
    trained_on: str = ""  # the nominal scenario of its detector and calibration ('' if real)
    has_odometry: bool = True


def recordings(cfg: AblationConfig, out: Path) -> list[Item]:
    """Simulate the maps' trajectories and import the real recordings (cached under ``out``)."""
    from data.importers import IMPORTERS

    items = []
    for name, trained_on in cfg.maps():
        scenario = cfg.scenario(name)
        for seed in cfg.seeds:
            d = out / "recordings" / f"{scenario.name}-{cfg.path}-{cfg.duration:g}s-seed{seed}"
            if not (d / "meta.json").is_file():
                simulate_trajectory(scenario, seed, path=cfg.path, duration=cfg.duration).save(d)
            items.append(Item(scenario.name, seed, d, True, name, trained_on))
    for r in cfg.recordings:
        src = cfg.source / r.path
        name = r.name or src.name
        d = src
        if r.importer is not None:
            d = out / "recordings" / f"{name}-imported"
            if not (d / "meta.json").is_file():
                IMPORTERS[r.importer](src).save(d)
        items.append(Item(name, 0, d, False, has_odometry=RecordingFiles(d).has(ODOMETRY)))
    return items


def training_recordings(cfg: AblationConfig, out: Path, nominal: str) -> list[Path]:
    """The nominal trajectories of ``[training]`` in the scenario ``nominal``, and one more kept
    apart to calibrate ``residual``."""
    tr = cfg.training or TrainingSpec()
    scenario = cfg.scenario(nominal)
    paths = []
    for k in range(tr.trajectories + 1):
        seed = 100 + k
        kind = TRAINING_PATHS[k % len(TRAINING_PATHS)]
        d = out / "recordings" / f"train-{scenario.name}-{kind}-{tr.duration:g}s-seed{seed}"
        if not (d / "meta.json").is_file():
            simulate_trajectory(scenario, seed, path=kind, duration=tr.duration).save(d)
        paths.append(d)
    return paths


@dataclass(frozen=True)
class Training:
    """One detector to train: a unit of work like a run, so that any executor trains them side by side."""

    variant: str
    seed: int
    epochs: int
    corruption: float
    map_bandwidth: float
    recordings: tuple[str, ...]
    model: str  # where it is saved


def train(job: Training) -> str:
    """Train and save one detector, on one thread whatever the executor (torch's sums then run in
    the same order in this process, a pool's worker or Ray's: the same seed gives the same model)."""
    import torch

    from novelty.detector import EPSNoDe

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        recs = [load_recording(p) for p in job.recordings]
        det = EPSNoDe(
            job.variant, epochs=job.epochs, seed=job.seed, corruption=job.corruption, map_bandwidth=job.map_bandwidth
        )
        det.fit(recs).save(job.model)
    finally:
        torch.set_num_threads(threads)
    return job.model


def detectors(cfg: AblationConfig, out: Path, nominal: str) -> tuple[dict[str, Path], list[Training]]:
    """The detector of every variant (by its label: ``TrainingSpec.label``) for the maps of the
    scenario ``nominal`` - given, or trained on its nominal trajectories once per training seed -
    and the trainings still to do (their models not cached under OUT/models yet)."""
    models: dict[str, Path] = {v: cfg.source / m for v, m in cfg.models.items()}
    tr = cfg.training
    todo = [(v, seed) for v in cfg.variants if v not in models for seed in tr.training_seeds()]
    if not todo:
        return models, []
    paths = training_recordings(cfg, out, nominal)[:-1]
    jobs = []
    for v, seed in todo:
        key = [MODEL_CACHE_VERSION, [_digest_dir(p) for p in paths], tr.epochs, seed, tr.corruption, tr.map_bandwidth]
        digest = hashlib.sha256(json.dumps(key).encode()).hexdigest()[:12]
        f = out / "models" / f"{v}-{digest}.pt"
        if not f.is_file():
            job = Training(v, seed, tr.epochs, tr.corruption, tr.map_bandwidth, tuple(str(p) for p in paths), str(f))
            jobs.append(job)
        models[tr.label(v, seed)] = f
    return models, jobs


def _here(fn: Callable, items: list) -> Iterator:
    return map(fn, items)


def _labels(cfg: AblationConfig, variants: list[str]) -> list[str]:
    """A policy's variants as the results name them: one per detector training seed for a
    detector trained here (not one given in [models], not '-')."""
    tr = cfg.training
    out = []
    for v in variants:
        trained = tr is not None and v in cfg.variants and v not in cfg.models
        out += [tr.label(v, seed) for seed in tr.training_seeds()] if trained else [v]
    return out


def prepare(
    cfg: AblationConfig, out: Path, progress: bool = True, map_unordered: Callable | None = None
) -> tuple[list[Unit], dict]:
    """Every unit of the ablation, with what it needs made (detectors trained on ``map_unordered``,
    an executor; default: here, one after the other); and what was made (for run.json)."""
    from localization.ranges import residual_calibration

    out.mkdir(parents=True, exist_ok=True)
    items = recordings(cfg, out)
    methods = {p: method(p) for p in cfg.method_names()}
    # One detector and one residual calibration per nominal map the simulated maps come from
    # (real recordings only: [training]'s map).
    nominals = sorted({it.trained_on for it in items if it.simulated}) or [(cfg.training or TrainingSpec()).scenario]
    models, jobs = {}, []
    if cfg.needs_detector():
        for n in nominals:
            models[n], more = detectors(cfg, out, n)
            jobs += more
    (out / "models").mkdir(parents=True, exist_ok=True)
    trained = (map_unordered or _here)(train, jobs)
    for _ in tqdm(trained, total=len(jobs), desc="training detectors", unit="model", disable=not progress or None):
        pass
    residual = {}
    if any(m.reads_residual for m in methods.values()):
        for n in nominals:
            residual[n] = residual_calibration(load_recording(training_recordings(cfg, out, n)[-1]))
    room = {n: cfg.scenario(n).name for n in {it.trained_on for it in items if it.simulated}}
    digests = {it.path: _digest_dir(it.path) for it in items}
    model_digest = {
        (n, v): hashlib.sha256(p.read_bytes()).hexdigest()[:16] for n, ms in models.items() for v, p in ms.items()
    }
    units, not_run = [], []
    for it in items:
        nominal = it.trained_on or nominals[0]
        for pol, m in methods.items():
            variants = m.variants(cfg.variants, it)
            if not variants:
                not_run.append(f"{pol} on {it.scenario}")
            for v in _labels(cfg, variants):
                model = models.get(nominal, {}).get(v)
                units.append(
                    Unit(
                        it.scenario,
                        it.seed,
                        pol,
                        v,
                        str(it.path),
                        digests[it.path],
                        str(model) if model else "",
                        model_digest.get((nominal, v), ""),
                        residual.get(nominal),
                        it.simulated,
                        it.source,
                        room[nominal] if it.simulated else "",
                        cfg.sigma_band,
                    )  # fmt: skip
                )
    made = {
        "not_run": not_run,
        "models": {n: {v: str(p) for v, p in ms.items()} for n, ms in models.items()},
        "residual_calibration": {n: asdict(r) for n, r in residual.items()},
    }
    return units, made
