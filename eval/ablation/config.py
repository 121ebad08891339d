"""The ablation's config: typed, read from TOML and checked before any work (errors name file and key).

    seeds = [0, 1, 2]                       # one simulated trajectory per scenario and seed
    policies = ["fixed", "gating", "robust", "residual", "novelty", "novelty+bias", "oracle"]
                                            # a filter policy may name its motion model after '@'
                                            # ("gating@odometry+calib+offset"; else auto) and end
                                            # in " smoothed" (its Rauch-Tung-Striebel smoothing)
    smooth = false                          # true: every filter policy also runs " smoothed"
    sigma_band = 1.3                        # the filter's range sigma's band (Config.sigma_band:
                                            # the told sigma while the log agrees within it; inf:
                                            # always as told)
    variants = ["rng", "ma"]                # detectors for the novelty policies
    duration = 120.0                        # simulated trajectory length [s]
    path = "lawnmower"

    [[scenarios]]                           # simulated: a built-in name or a scenario file
    name = "case-b"

    rooms = "0-19"                          # generated rooms (or a list of seeds): each room's
                                            # nominal map and its changed maps, its detector
                                            # trained and its residual calibrated on its own
                                            # nominal map (``data.sim.generate``)

    [[recordings]]                          # recordings on disk (real data)
    name = "labyrinth"
    path = "../shared/data/labyrinth"       # a recording directory, or a dataset folder with
    import = "labyrinth"                    # ... the importer that reads it

    [training]                              # nominal data the detectors are trained on
    scenario = "nominal"
    trajectories = 3                        # seeds 100.. , paths cycle lawnmower / loop / random
    duration = 120.0
    epochs = 100
    seeds = [0, 1, 2]                       # detector training seeds (default: seed = 0); with
                                            # more than one, each is a variant "rng/s1", ...

    [models]                                # or: pre-trained models, one per variant
    rng = "models/rng.pt"

Besides the filter's policies, ``policies`` may name the baselines of ``eval.ablation.methods.BASELINES``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from data.errors import UserError
from data.radiomap import BANDWIDTH
from data.sim import PATHS, Scenario, load_scenario
from data.tomlfile import TomlTable, read_toml
from localization.ekf import Config
from novelty import DEFAULT_CORRUPTION, VARIANTS


@dataclass(frozen=True)
class RecordingSpec:
    path: str
    name: str | None = None
    importer: str | None = None  # the TOML key is 'import'


@dataclass(frozen=True)
class TrainingSpec:
    scenario: str = "nominal"
    trajectories: int = 3
    duration: float = 120.0
    epochs: int = 100
    seed: int = 0
    corruption: float = DEFAULT_CORRUPTION
    map_bandwidth: float = BANDWIDTH  # the radio map's smoothing [m] (data.radiomap)
    seeds: tuple[int, ...] = ()  # several training seeds (each a variant of its own); () = (seed,)

    def training_seeds(self) -> tuple[int, ...]:
        return tuple(self.seeds) or (self.seed,)

    def label(self, variant: str, seed: int) -> str:
        """The variant's name in the results: "rng", or "rng/s1" when several seeds train it."""
        return variant if len(self.training_seeds()) == 1 else f"{variant}/s{seed}"


@dataclass
class AblationConfig:
    seeds: list[int] = field(default_factory=lambda: [0])
    policies: list[str] = field(default_factory=lambda: ["fixed"])
    variants: list[str] = field(default_factory=list)
    scenarios: list[str] = field(default_factory=list)
    rooms: list[int] = field(default_factory=list)  # seeds of generated rooms
    recordings: list[RecordingSpec] = field(default_factory=list)
    duration: float = 120.0
    path: str = "lawnmower"
    training: TrainingSpec | None = None
    models: dict[str, str] = field(default_factory=dict)
    smooth: bool = False  # every filter policy also smoothed (a " smoothed" policy of its own)
    sigma_band: float = Config.sigma_band  # every filter run's (localization.ekf.Config.sigma_band)
    source: Path = Path(".")  # the folder relative paths are read from

    def method_names(self) -> list[str]:
        """What runs: ``policies``, and with ``smooth`` each filter policy's smoothed run after them."""
        from eval.ablation.methods import BASELINES, SMOOTHED

        extra = [p + SMOOTHED for p in self.policies if p not in BASELINES and not p.endswith(SMOOTHED)]
        return self.policies + [p for p in extra if p not in self.policies] if self.smooth else list(self.policies)

    def needs_detector(self) -> bool:
        from eval.ablation.methods import method

        return any(method(p).needs_model for p in self.policies)

    def scenario(self, name: str) -> Scenario:
        """A scenario by built-in name or by file (relative to the config)."""
        path = self.source / name
        return load_scenario(path if path.is_file() else name)

    def maps(self) -> list[tuple[str, str]]:
        """Every simulated map as (scenario, the nominal scenario its detector is trained on): the
        listed scenarios with [training]'s, then each generated room's maps with its own."""
        trained_on = (self.training or TrainingSpec()).scenario
        out = [(name, trained_on) for name in self.scenarios]
        if self.rooms:
            from data.sim.generate import generate_room

            for seed in self.rooms:
                changes = len(generate_room(seed).changes)
                out += [(f"generate:{seed}:{k}", f"generate:{seed}") for k in range(changes + 1)]
        return out

    def to_toml(self) -> str:
        doc: dict = {
            "seeds": self.seeds,
            "policies": self.policies,
            "variants": self.variants,
            "duration": self.duration,
            "path": self.path,
            "scenarios": [{"name": s} for s in self.scenarios],
        }
        if self.rooms:
            doc["rooms"] = self.rooms
        if self.recordings:
            doc["recordings"] = [
                {k: v for k, v in (("name", r.name), ("path", r.path), ("import", r.importer)) if v is not None}
                for r in self.recordings
            ]
        if self.training is not None:
            doc["training"] = {k: list(v) if k == "seeds" else v for k, v in vars(self.training).items() if v != ()}
        if self.models:
            doc["models"] = self.models
        if self.smooth:
            doc["smooth"] = True
        if self.sigma_band != Config.sigma_band:
            doc["sigma_band"] = self.sigma_band
        return tomli_w.dumps(doc)


_KEYS = {
    "seeds", "policies", "variants", "scenarios", "rooms", "recordings", "duration", "path", "training", "models",
    "smooth", "sigma_band",
}  # fmt: skip


def load_config(path: str | Path) -> AblationConfig:
    """Read and check an ablation config; every error names the file and key."""
    p = Path(path)
    cfg = parse_config(read_toml(p, "ablation config", _KEYS), p.name, p.parent)
    check(cfg, p.name)
    return cfg


def parse_config(doc: dict, file: str, source: Path) -> AblationConfig:
    top = TomlTable(file, doc, "")
    recordings = []
    for i, r in enumerate(top.get("recordings", [])):
        rec = TomlTable(file, r, f"recordings[{i}]")
        rec.check_keys({"path", "name", "import"})
        recordings.append(RecordingSpec(str(rec.get("path", required=True)), rec.get("name"), rec.get("import")))
    training = None
    if "training" in doc:
        tr = TomlTable(file, doc["training"], "training")
        tr.check_keys(set(TrainingSpec.__dataclass_fields__))
        fields = {k: tuple(v) if k == "seeds" and isinstance(v, list) else v for k, v in tr.table.items()}
        training = TrainingSpec(**fields)
    return AblationConfig(
        seeds=list(top.get("seeds", [0])),
        rooms=_rooms(file, top.get("rooms", [])),
        policies=[str(p) for p in top.get("policies", ["fixed"])],
        variants=[str(v) for v in top.get("variants", [])],
        scenarios=[s["name"] if isinstance(s, dict) else s for s in top.get("scenarios", [])],
        recordings=recordings,
        duration=top.number("duration", 120.0),
        path=str(top.get("path", "lawnmower")),
        training=training,
        models={k: str(v) for k, v in top.get("models", {}).items()},
        smooth=top.flag("smooth", False),
        sigma_band=top.number("sigma_band", Config.sigma_band),
        source=source,
    )


def _rooms(file: str, value) -> list[int]:
    """``rooms``: a list of seeds, or "A-B" (inclusive; ``eval.arguments.seed_range``)."""
    from argparse import ArgumentTypeError

    from eval.arguments import seed_range

    if isinstance(value, str):
        try:
            return seed_range(value)
        except ArgumentTypeError as e:
            raise UserError(f"{file}: 'rooms' must be a list of room seeds or a range \"A-B\" ({e})") from None
    elif isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        return list(value)
    raise UserError(f"{file}: 'rooms' must be a list of room seeds or a range \"A-B\", not {value!r}")


def check(cfg: AblationConfig, file: str = "config") -> None:
    """Fail before any work: unknown policies, variants without a model, missing recordings, bad scenarios."""
    from eval.ablation.methods import method

    if not cfg.scenarios and not cfg.rooms and not cfg.recordings:
        raise UserError(f"{file}: nothing to run: add [[scenarios]], rooms or [[recordings]]")
    if not cfg.seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in cfg.seeds):
        raise UserError(f"{file}: 'seeds' must be a non-empty list of integers >= 0")
    if not 0 < cfg.duration <= 86_400:
        raise UserError(f"{file}: 'duration' must be in (0, 86400] s, not {cfg.duration:g}")
    if not cfg.sigma_band >= 1.0:
        raise UserError(
            f"{file}: 'sigma_band' must be >= 1 (inf: the range sigma always as told), not {cfg.sigma_band:g}"
        )
    for pol in cfg.method_names():
        try:
            method(pol)
        except UserError as e:
            raise UserError(f"{file}: policies: {e}") from None
    if cfg.path not in PATHS:
        raise UserError(f"{file}: 'path' is '{cfg.path}', known: {', '.join(PATHS)}")
    for v in cfg.variants:
        if v not in VARIANTS:
            raise UserError(f"{file}: variants: unknown variant '{v}' (known: {', '.join(VARIANTS)})")
    if cfg.needs_detector():
        if not cfg.variants:
            raise UserError(f"{file}: a novelty policy is listed but 'variants' is empty")
        for v in cfg.variants:
            if v not in cfg.models and cfg.training is None:
                raise UserError(f"{file}: variant '{v}' has no model: give [models] {v} = FILE or a [training] table")
    for v, m in cfg.models.items():
        if v not in VARIANTS:
            raise UserError(f"{file}: models: unknown variant '{v}'")
        if not (cfg.source / m).is_file():
            raise UserError(f"{file}: models.{v}: no such model file '{m}'")
    for name in cfg.scenarios:
        cfg.scenario(name)
    _check_training(cfg.training, file)
    _check_recordings(cfg, file)


def _check_training(tr: TrainingSpec | None, file: str) -> None:
    if tr is None:
        return
    if not (isinstance(tr.trajectories, int) and tr.trajectories >= 1):
        raise UserError(f"{file}: training.trajectories must be an integer >= 1, not {tr.trajectories!r}")
    if not (isinstance(tr.epochs, int) and tr.epochs >= 1):
        raise UserError(f"{file}: training.epochs must be an integer >= 1, not {tr.epochs!r}")
    if not (isinstance(tr.seed, int) and tr.seed >= 0):
        raise UserError(f"{file}: training.seed must be an integer >= 0, not {tr.seed!r}")
    seeds = tr.seeds
    if not (isinstance(seeds, tuple) and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds)):
        raise UserError(f"{file}: training.seeds must be a list of integers >= 0, not {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise UserError(f"{file}: training.seeds lists a seed twice")
    if not (isinstance(tr.duration, int | float) and 0 < tr.duration <= 86_400):
        raise UserError(f"{file}: training.duration must be in (0, 86400] s, not {tr.duration!r}")
    if not (isinstance(tr.corruption, int | float) and 0 <= tr.corruption <= 1):
        raise UserError(f"{file}: training.corruption must be a share in [0, 1], not {tr.corruption!r}")
    if not (isinstance(tr.map_bandwidth, int | float) and 0 < tr.map_bandwidth <= 10):
        raise UserError(f"{file}: training.map_bandwidth must be in (0, 10] m, not {tr.map_bandwidth!r}")


def _check_recordings(cfg: AblationConfig, file: str) -> None:
    from data.importers import IMPORTERS

    for i, r in enumerate(cfg.recordings):
        path = cfg.source / r.path
        if not path.exists():
            raise UserError(f"{file}: recordings[{i}]: no such recording '{r.path}'")
        if r.importer is not None:
            if r.importer not in IMPORTERS:
                known = ", ".join(IMPORTERS)
                raise UserError(f"{file}: recordings[{i}]: unknown importer '{r.importer}' (known: {known})")
        elif not (path / "meta.json").is_file():
            raise UserError(f"{file}: recordings[{i}]: '{r.path}' is not a recording (give import = \"labyrinth\")")
