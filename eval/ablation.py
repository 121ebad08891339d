"""``epsnode ablate``: every scenario x policy x novelty variant x seed, cached, in parallel.

The CONFIG is a TOML file (documented in the README, "Ablation configs")::

    seeds = [0, 1, 2]                       # one simulated trajectory per scenario and seed
    policies = ["fixed", "gating", "robust", "residual", "novelty", "novelty+bias", "oracle"]
    variants = ["rng", "ma"]                # detectors for the novelty policies
    duration = 120.0                        # simulated trajectory length [s]
    path = "lawnmower"

    [[scenarios]]                           # simulated: a built-in name or a scenario file
    name = "case-b"

    [[recordings]]                          # recordings on disk (real data)
    name = "labyrinth"
    path = "../shared/data/labyrinth"       # a recording directory, or a dataset folder with
    import = "labyrinth"                    # ... the importer that reads it

    [training]                              # nominal data the detectors are trained on
    scenario = "nominal"
    trajectories = 3                        # seeds 100.. , paths cycle lawnmower / loop / random
    duration = 120.0
    epochs = 100

    [models]                                # or: pre-trained models, one per variant
    rng = "models/rng.pt"

Everything is checked before any work starts. Each run is cached under DIR/cache by a hash of
what determines it (recording contents, policy, model, code version), so re-running skips it.
"""

from __future__ import annotations

import hashlib
import json
import time
import tomllib
from dataclasses import asdict, astuple, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data.atomic import atomic_file
from data.calibration import ScoreScale
from data.errors import UserError
from data.recording import load_recording
from data.sim import PATHS, load_scenario, simulate_trajectory
from eval.metrics import paired_comparison
from localization.policies import make_policy
from novelty import DEFAULT_CORRUPTION, VARIANTS
from novelty.detector import EPSNoDe

CACHE_VERSION = 5
BASELINES = ("odometry-only", "multilateration")
# The robust tricks that need no learning: what a novelty policy has to beat.
CLASSICAL = ("gating", "robust", "residual")
# The order of tables and the demo's policy list: the plain filter, the classical tricks, novelty, bounds.
POLICY_ORDER = (
    "fixed",
    "gating",
    "robust",
    "residual",
    "novelty",
    "novelty+bias",
    "novelty+gating",
    "oracle",
    "oracle-r",
    *BASELINES,
)
RESULT_COLUMNS = (
    "scenario",
    "policy",
    "variant",
    "seed",
    "ate_rmse",
    "ate_mean",
    "ate_median",
    "ate_p95",
    "ate_max",
    "rpe_1m_rmse",
    "nees_in_band",
    "nis_in_band",
    "reinitialisations",
    "runtime_s",
)
TRAINING_PATHS = ("lawnmower", "loop", "random")


@dataclass
class AblationConfig:
    seeds: list[int]
    policies: list[str]
    variants: list[str]
    scenarios: list[str]
    recordings: list[dict]
    duration: float = 120.0
    path: str = "lawnmower"
    training: dict = field(default_factory=dict)
    models: dict[str, str] = field(default_factory=dict)
    source: Path = Path(".")

    def needs_detector(self) -> bool:
        return any("novelty" in make_policy(p).reads for p in self.policies if p not in BASELINES)


def _fail(file: str, msg: str) -> UserError:
    return UserError(f"{file}: {msg}")


def load_config(path: str | Path) -> AblationConfig:
    """Read and check an ablation config; every error names the file and key."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such ablation config")
    try:
        doc = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise _fail(p.name, f"not valid TOML ({e})") from None
    allowed = {"seeds", "policies", "variants", "scenarios", "recordings", "duration", "path", "training", "models"}
    for k in doc:
        if k not in allowed:
            raise _fail(p.name, f"unknown key '{k}' (known: {', '.join(sorted(allowed))})")
    cfg = AblationConfig(
        seeds=list(doc.get("seeds", [0])),
        policies=list(doc.get("policies", ["fixed"])),
        variants=list(doc.get("variants", [])),
        scenarios=[s["name"] if isinstance(s, dict) else s for s in doc.get("scenarios", [])],
        recordings=list(doc.get("recordings", [])),
        duration=float(doc.get("duration", 120.0)),
        path=str(doc.get("path", "lawnmower")),
        training=dict(doc.get("training", {})),
        models={k: str(v) for k, v in doc.get("models", {}).items()},
        source=p.parent,
    )
    check(cfg, p.name)
    return cfg


def check(cfg: AblationConfig, file: str = "config") -> None:
    """Fail before any work: unknown policies, variants without a model, missing recordings, bad scenarios."""
    if not cfg.scenarios and not cfg.recordings:
        raise _fail(file, "nothing to run: add [[scenarios]] or [[recordings]]")
    if not all(isinstance(s, int) for s in cfg.seeds) or not cfg.seeds:
        raise _fail(file, "'seeds' must be a non-empty list of integers")
    for pol in cfg.policies:
        if pol in BASELINES:
            continue
        try:
            make_policy(pol)
        except UserError as e:
            raise _fail(file, f"policies: {e}") from None
    if cfg.path not in PATHS:
        raise _fail(file, f"'path' is '{cfg.path}', known: {', '.join(PATHS)}")
    for v in cfg.variants:
        if v not in VARIANTS:
            raise _fail(file, f"variants: unknown variant '{v}' (known: {', '.join(VARIANTS)})")
    if cfg.needs_detector():
        if not cfg.variants:
            raise _fail(file, "a novelty policy is listed but 'variants' is empty")
        for v in cfg.variants:
            if v not in cfg.models and not cfg.training:
                raise _fail(file, f"variant '{v}' has no model: give [models] {v} = FILE or a [training] table")
    for v, m in cfg.models.items():
        if v not in VARIANTS:
            raise _fail(file, f"models: unknown variant '{v}'")
        if not (cfg.source / m).is_file():
            raise _fail(file, f"models.{v}: no such model file '{m}'")
    for name in cfg.scenarios:
        load_scenario(name if not (cfg.source / name).is_file() else cfg.source / name)
    allowed_tr = {"scenario", "trajectories", "duration", "epochs", "seed", "corruption"}
    for k in cfg.training:
        if k not in allowed_tr:
            raise _fail(file, f"training: unknown key '{k}' (known: {', '.join(sorted(allowed_tr))})")
    for i, r in enumerate(cfg.recordings):
        if "path" not in r:
            raise _fail(file, f"recordings[{i}]: missing key 'path'")
        path = cfg.source / r["path"]
        if not path.exists():
            raise _fail(file, f"recordings[{i}]: no such recording '{r['path']}'")
        if "import" in r:
            from data.importers import IMPORTERS

            if r["import"] not in IMPORTERS:
                raise _fail(file, f"recordings[{i}]: unknown importer '{r['import']}' (known: {', '.join(IMPORTERS)})")
        elif not (path / "meta.json").is_file():
            raise _fail(file, f"recordings[{i}]: '{r['path']}' is not a recording (give import = \"labyrinth\")")


# -- preparation -------------------------------------------------------------------------------------


def _digest_dir(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        if f.is_file():
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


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
    residual_scale: ScoreScale | None  # the residual policy's calibration; None when no policy reads it
    simulated: bool

    def key(self) -> str:
        text = json.dumps(
            [
                CACHE_VERSION,
                self.recording_digest,
                self.policy,
                self.variant,
                self.model_digest,
                None if self.residual_scale is None else [round(v, 9) for v in astuple(self.residual_scale)],
            ]
        )
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def prepare(cfg: AblationConfig, out: Path, progress: bool = True) -> tuple[list[Unit], dict]:
    """Simulate/import the recordings and train the detectors (all cached under ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    recs_dir = out / "recordings"
    items: list[tuple[str, int, Path, bool]] = []
    for name in cfg.scenarios:
        scenario = load_scenario(cfg.source / name if (cfg.source / name).is_file() else name)
        for seed in cfg.seeds:
            d = recs_dir / f"{scenario.name}-{cfg.path}-{cfg.duration:g}s-seed{seed}"
            if not (d / "meta.json").is_file():
                simulate_trajectory(scenario, seed, path=cfg.path, duration=cfg.duration).save(d)
            items.append((scenario.name, seed, d, True))
    for r in cfg.recordings:
        src = cfg.source / r["path"]
        name = r.get("name", src.name)
        if "import" in r:
            from data.importers import IMPORTERS

            d = recs_dir / f"{name}-imported"
            if not (d / "meta.json").is_file():
                IMPORTERS[r["import"]](src).save(d)
        else:
            d = src
        items.append((name, 0, d, False))

    models: dict[str, Path] = {}
    if cfg.needs_detector():
        models = train_detectors(cfg, out, progress)
    residual_scale = None
    if any("residual" in make_policy(p).reads for p in cfg.policies if p not in BASELINES):
        from localization.ranges import residual_calibration

        residual_scale = residual_calibration(load_recording(_training_recordings(cfg, out)[-1]))

    units = []
    digests = {d: _digest_dir(d) for _, _, d, _ in items}
    model_digest = {v: hashlib.sha256(p.read_bytes()).hexdigest()[:16] for v, p in models.items()}
    for scenario, seed, d, simulated in items:
        for pol in cfg.policies:
            if pol in BASELINES:
                variants = ["-"]
            else:
                chain = make_policy(pol)
                if chain.needs_truth and not simulated:
                    continue  # the oracle needs the simulator's truth
                if "novelty" in chain.reads:
                    if not simulated:
                        continue  # no nominal map of a real recording's room to train on
                    variants = cfg.variants
                else:
                    variants = ["-"]
            for v in variants:
                model = str(models[v]) if v in models else ""
                units.append(
                    Unit(
                        scenario,
                        seed,
                        pol,
                        v,
                        str(d),
                        digests[d],
                        model,
                        model_digest.get(v, ""),
                        residual_scale,
                        simulated,
                    )
                )
    return units, {
        "models": {k: str(v) for k, v in models.items()},
        "residual_calibration": None if residual_scale is None else asdict(residual_scale),
    }


def _training_recordings(cfg: AblationConfig, out: Path) -> list[Path]:
    tr = cfg.training
    scenario = load_scenario(tr.get("scenario", "nominal"))
    n = int(tr.get("trajectories", 3))
    duration = float(tr.get("duration", 120.0))
    # One more than the detector trains on: the last is kept apart to calibrate the residual policy.
    paths = []
    for k in range(n + 1):
        seed = 100 + k
        kind = TRAINING_PATHS[k % len(TRAINING_PATHS)]
        d = out / "recordings" / f"train-{scenario.name}-{kind}-{duration:g}s-seed{seed}"
        if not (d / "meta.json").is_file():
            simulate_trajectory(scenario, seed, path=kind, duration=duration).save(d)
        paths.append(d)
    return paths


def train_detectors(cfg: AblationConfig, out: Path, progress: bool) -> dict[str, Path]:
    models: dict[str, Path] = {v: cfg.source / m for v, m in cfg.models.items()}
    missing = [v for v in cfg.variants if v not in models]
    if not missing:
        return models
    paths = _training_recordings(cfg, out)[:-1]
    recs = [load_recording(p) for p in paths]
    epochs = int(cfg.training.get("epochs", 100))
    seed = int(cfg.training.get("seed", 0))
    corruption = float(cfg.training.get("corruption", DEFAULT_CORRUPTION))
    key = [CACHE_VERSION, [_digest_dir(p) for p in paths], epochs, seed, corruption]
    digest = hashlib.sha256(json.dumps(key).encode())
    for v in tqdm(missing, desc="training detectors", unit="model", disable=None if progress else True):
        f = out / "models" / f"{v}-{digest.hexdigest()[:12]}.pt"
        if not f.is_file():
            EPSNoDe(v, epochs=epochs, seed=seed, corruption=corruption).fit(recs).save(f)
        models[v] = f
    return models


# -- running -----------------------------------------------------------------------------------------


def run_unit(unit: Unit) -> dict:
    """One run (importable: any executor can call it). Returns its results.csv row."""
    from eval.evaluate import run_metrics
    from eval.pipeline import run
    from eval.trajectory_io import Trajectory
    from localization.baselines import dead_reckoning, multilateration_track

    rec = load_recording(unit.recording)
    t0 = time.perf_counter()
    reinit = 0
    nis = None
    if unit.policy == "multilateration":
        t, p = multilateration_track(rec)
        traj = Trajectory(t, p, np.zeros(len(t)), None)
    elif unit.policy == "odometry-only":
        ref = run(rec, "fixed")  # start where the filter initialised, at its first estimate
        t, p = dead_reckoning(rec, np.array([ref.x[0, 0], ref.x[0, 1], ref.heading[0]]), ref.t[0])
        traj = Trajectory(t, p[:, :2], np.zeros(len(t)), None)
    else:
        det = EPSNoDe.load(unit.model) if unit.model else None
        res = run(rec, unit.policy, det, residual=unit.residual_scale)
        traj = Trajectory(res.t, res.position[:, :2], res.heading, res.position_cov)
        nis = res.diagnostics["nis"][res.diagnostics["used"] == 1]
        reinit = len(res.events["reinitialisations"])
    runtime = time.perf_counter() - t0
    m = run_metrics(rec, traj, nis)
    ate = m.get("ate", {})
    cons = m.get("consistency", {})
    return {
        "scenario": unit.scenario,
        "policy": unit.policy,
        "variant": unit.variant,
        "seed": unit.seed,
        "ate_rmse": ate.get("rmse", np.nan),
        "ate_mean": ate.get("mean", np.nan),
        "ate_median": ate.get("median", np.nan),
        "ate_p95": ate.get("p95", np.nan),
        "ate_max": ate.get("max", np.nan),
        "rpe_1m_rmse": m.get("rpe_1m", {}).get("rmse", np.nan),
        "nees_in_band": cons.get("nees_in_band", np.nan),
        "nis_in_band": cons.get("nis_in_band", np.nan),
        "reinitialisations": reinit,
        "runtime_s": runtime,
        "key": unit.key(),
    }


def execute(units: list[Unit], out: Path, map_unordered, progress: bool = True) -> list[dict]:
    """Run the units not cached yet; return every row, in the order of ``units``."""
    cache = out / "cache"
    cache.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    todo = []
    for u in units:
        f = cache / f"{u.key()}.json"
        if f.is_file():
            rows[u.key()] = json.loads(f.read_text())
        else:
            todo.append(u)
    bar = tqdm(
        total=len(units),
        initial=len(units) - len(todo),
        desc="ablation",
        unit="run",
        disable=None if progress else True,
    )
    for row in map_unordered(run_unit, todo):
        with atomic_file(cache / f"{row['key']}.json") as f:
            json.dump(row, f)
        rows[row["key"]] = row
        bar.update()
    bar.close()
    return [rows[u.key()] for u in units]


def summarize(rows: list[dict]) -> str:
    """Markdown: ATE RMSE mean +- std per scenario x policy x variant and the ratio to ``fixed``; then
    the novelty policies paired by seed against the plain filter, the best classical policy and the
    oracle (:func:`paired_table`)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["policy"], r["variant"]), []).append(r)
    lines = [
        "| scenario | policy | variant | runs | ATE RMSE [m] | ATE p95 [m] | ratio to fixed | NEES in band |",
        "|---|---|---|---|---|---|---|---|",
    ]
    fixed = {k[0]: np.mean([r["ate_rmse"] for r in v]) for k, v in groups.items() if k[1] == "fixed"}
    for (sc, pol, var), rs in sorted(groups.items(), key=_table_order):
        a = np.array([r["ate_rmse"] for r in rs], float)
        p95 = np.array([r["ate_p95"] for r in rs], float)
        nees = np.array([r["nees_in_band"] for r in rs], float)
        ratio = np.mean(a) / fixed[sc] if sc in fixed and fixed[sc] > 0 else float("nan")
        nees_txt = f"{np.nanmean(nees):.2f}" if np.isfinite(nees).any() else "-"
        lines.append(
            f"| {sc} | {pol} | {var} | {len(rs)} | {np.mean(a):.3f} +- {np.std(a):.3f} | "
            f"{np.mean(p95):.3f} | {ratio:.2f} | {nees_txt} |"
        )
    paired = paired_table(groups)
    return "\n".join(lines + ([""] + paired if paired else []))


def paired_table(groups: dict[tuple, list[dict]]) -> list[str]:
    """Markdown rows: each novelty policy against ``fixed``, the best classical policy and ``oracle``
    of its scenario, paired by seed (:func:`eval.metrics.paired_comparison`); [] if none ran."""
    by_seed = {k: {r["seed"]: r["ate_rmse"] for r in rs} for k, rs in groups.items()}
    lines = []
    for (sc, pol, var), runs in sorted(by_seed.items(), key=_table_order):
        if "novelty" not in pol.split("+"):
            continue
        classical = {p: np.mean(list(by_seed[(sc, p, "-")].values())) for p in CLASSICAL if (sc, p, "-") in by_seed}
        best = min(classical, key=classical.get) if classical else None
        fixed, vs, oracle = (_paired(runs, by_seed.get((sc, p, "-"), {})) for p in ("fixed", best, "oracle"))
        if vs:
            se = f" +- {1e3 * vs['se']:.3f}" if np.isfinite(vs["se"]) else ""  # one seed: no spread
            p = f"{vs['p']:.2f}" if np.isfinite(vs["p"]) else "-"
            detail = (
                f"{best} | {vs['ratio']:.4f} | {1e3 * vs['difference']:+.3f}{se} | "
                f"{vs['at_or_below']} of {vs['n']} | {p}"
            )
        else:
            detail = "- | - | - | - | -"
        lines.append(f"| {sc} | {pol} | {var} | {_ratio(fixed)} | {detail} | {_ratio(oracle)} |")
    if not lines:
        return []
    return [
        "Paired by seed: each novelty policy's ATE RMSE against the plain filter, the best classical policy "
        f"of its scenario (lowest mean among {', '.join(CLASSICAL)}) and the oracle. Difference: mean "
        "+- standard error of the per-seed differences [mm]; seeds: at or below the classical one; p: "
        "two-sided Wilcoxon signed-rank test of the differences.",
        "",
        "| scenario | policy | variant | / fixed | best classical | / classical | difference [mm] | seeds | p "
        "| / oracle |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *lines,
    ]


def _paired(runs: dict[int, float], reference: dict[int, float]) -> dict | None:
    """:func:`eval.metrics.paired_comparison` over the seeds both ran; None if they share none."""
    seeds = sorted(set(runs) & set(reference))
    if not seeds:
        return None
    return paired_comparison(np.array([runs[s] for s in seeds]), np.array([reference[s] for s in seeds]))


def _ratio(comparison: dict | None) -> str:
    return f"{comparison['ratio']:.3f}" if comparison else "-"


def _table_order(item: tuple[tuple, object]) -> tuple:
    """Sort key of a ((scenario, policy, variant), runs) item: by scenario, then policy in
    ``POLICY_ORDER`` (unknown names last), then variant."""
    (scenario, policy, variant), _ = item
    rank = POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER)
    return (scenario, rank, variant)


def write_outputs(out: Path, rows: list[dict], cfg_text: str, extra: dict) -> None:
    """results.csv, summary.md and box plots, written atomically into ``out``."""
    from eval import figures

    with atomic_file(out / "results.csv") as f:
        f.write(",".join(RESULT_COLUMNS) + "\n")
        for r in rows:
            f.write(",".join(_fmt(r[c]) for c in RESULT_COLUMNS) + "\n")
    with atomic_file(out / "summary.md") as f:
        f.write("# Ablation\n\n" + summarize(rows) + "\n")
    figures.save(figures.box_plots(rows, order=POLICY_ORDER), out / "ate_boxplots.png")
    with atomic_file(out / "run.json") as f:
        json.dump({"config": cfg_text, **extra}, f, indent=2)


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)


def log_rerun(stream, cfg_units: list[Unit], rows: list[dict], first_seed_only: bool = True) -> list[str]:
    """Log the scene and, for each scenario's first seed, every policy's run; returns the run names."""
    from eval.pipeline import run
    from eval.rerun_log import entity, log_recording, log_run, log_scene
    from localization.baselines import dead_reckoning

    names = []
    logged_scene = False
    seen_rec: dict[str, object] = {}
    first_seed = {}
    for u in cfg_units:
        first_seed.setdefault(u.scenario, u.seed)
    for u in cfg_units:
        if u.policy in BASELINES or (first_seed_only and u.seed != first_seed[u.scenario]):
            continue
        first = u.recording not in seen_rec
        if first:
            seen_rec[u.recording] = load_recording(u.recording)
        rec = seen_rec[u.recording]
        det = EPSNoDe.load(u.model) if u.model else None
        res = run(rec, u.policy, det, residual=u.residual_scale)
        if first:
            scenario = load_scenario(rec.meta["scenario"]) if rec.meta.get("scenario") else None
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


def ablate(
    config_path: str | Path,
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    rerun_mode: str | None = "save",
    rerun_target: str | None = None,
    progress: bool = True,
    extra_logging=None,
) -> list[dict]:
    """The whole command: check, prepare, run (cached), write results, log to Rerun.

    ``extra_logging(stream, units)`` may add to the Rerun recording (the demo's grid maps) and
    returns whether it logged maps.
    """
    from eval.executors import make

    cfg = load_config(config_path)
    out = Path(out)
    map_unordered = make(executor, workers, address)  # fails now if, say, Ray is missing
    units, extra = prepare(cfg, out, progress)
    rows = execute(units, out, map_unordered, progress)
    write_outputs(out, rows, Path(config_path).read_text(), extra)
    if rerun_mode:
        from eval.rerun_log import blueprint, close_stream, open_stream

        target = rerun_target or (str(out / "ablation.rrd") if rerun_mode == "save" else None)
        stream = open_stream(rerun_mode, target)
        names = log_rerun(stream, units, rows)
        has_maps = bool(extra_logging(stream, units)) if extra_logging else False
        rec0 = load_recording(units[0].recording)
        stream.send_blueprint(blueprint(names, rec0.anchor_ids.tolist(), has_maps))
        close_stream(stream, rerun_mode, target)
    return rows
