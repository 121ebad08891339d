"""Scenarios are data: a TOML file describes a room, its materials, anchors, furniture, obstacles,
the fingerprint grid, the robot and the radio. The built-in ones live in ``data/scenarios``.

A case file may say ``extends = "nominal"`` (a built-in name or a path relative to the file): it
inherits every table of the parent, replaces the tables it sets itself, and *appends* its
``[[obstacles]]`` to the parent's, so the rest of the room stays exactly as it was.
See the README ("Scenario files") for every key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from data.errors import ScenarioError
from data.sim.geometry import Box, Face
from data.sim.materials import MATERIALS, Material
from data.tomlfile import TomlTable

BUILTIN = ("nominal", "case-a", "case-b", "case-c")  # the paper's office and its three cases
# Built-in rooms for other platforms than the paper's robot (their trajectories: ``PATHS``' static and
# flight): a tag on a stand behind obstacles, a drone's flight hall; a hall whose anchors lie near
# one line (every fix has a mirror image across it); and the office with six anchors, for ranges too
# sparse for an epoch's fix.
PLATFORMS = ("static-tag", "drone", "anchor-line", "six-anchors")
NAMED = BUILTIN + PLATFORMS

_TOP_KEYS = {
    "name",
    "description",
    "extends",
    "room",
    "materials",
    "anchors",
    "furniture",
    "obstacles",
    "grid",
    "robot",
    "radio",
    "variation",
}


@dataclass(frozen=True)
class Radio:
    """Receiver and channel constants (defaults model a DW1000 on channel 2, PRF 64 MHz)."""

    sample_ns: float = 1.0016  # accumulator sample period
    bandwidth_hz: float = 499.2e6
    rolloff: float = 1.0  # raised-cosine pulse roll-off
    snr_1m_db: float = 50.0  # first-path peak over noise std, free space at 1 m
    threshold: float = 6.0  # leading-edge threshold in noise standard deviations
    peak_fraction: float = 0.08  # ... and at least this fraction of the strongest path
    range_noise_std: float = 0.02  # timestamp jitter [m]
    power_ref_dbm: float = -60.0  # level of the 1 m free-space first path [dBm]
    diffuse: bool = True  # the IEEE 802.15.4a diffuse tail
    diffuse_los_db: float = 10.0  # diffuse energy below the free-space direct path, LOS
    diffuse_nlos_db: float = 3.0  # ... when the direct path is obstructed
    diffuse_onset_ns: float = 5.0  # LOS: the diffuse tail builds up over this time after the direct path
    # Gross outliers, as firmware gives them: this share of a trajectory's ranges is thrown outlier_min
    # to outlier_max metres short or long (long where short would not stay positive). 0: none.
    outlier_rate: float = 0.0
    outlier_min: float = 1.0
    outlier_max: float = 15.0


@dataclass(frozen=True)
class Variation:
    """Day-to-day variation of one dataset (one seed)."""

    antenna_delay_std: float = 0.005  # per-anchor offset [m]
    snr_std_db: float = 1.5  # receiver noise level
    person_probability: float = 0.5  # someone stands in the room (never on a grid line of sight)
    diffuse_day_weight: float = 0.25  # share of the diffuse tail that changes from day to day


@dataclass(frozen=True)
class Robot:
    tag_height: float = 0.35
    speed: float = 0.3  # cruise speed [m/s]
    wheel_base: float = 0.30  # nominal wheel base [m]
    radius: float = 0.175  # the chassis around the tag [m]: no box lower than the tag may come closer
    shield_db: float = 15.0  # loss of paths reaching the tag from below (the chassis under it)


@dataclass(frozen=True)
class Grid:
    origin: tuple[float, float]
    shape: tuple[int, int]  # nx, ny
    spacing: float

    def points(self) -> np.ndarray:
        """(nx*ny, 2) grid points, row-major in y then x (point_id = index)."""
        xs = self.origin[0] + self.spacing * np.arange(self.shape[0])
        ys = self.origin[1] + self.spacing * np.arange(self.shape[1])
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    size: tuple[float, float, float]
    surfaces: dict[str, Material]  # walls, floor, ceiling
    anchor_ids: np.ndarray
    anchors: np.ndarray  # (n, 3)
    furniture: tuple[Box, ...]
    obstacles: tuple[Box, ...]
    grid: Grid
    robot: Robot = field(default_factory=Robot)
    radio: Radio = field(default_factory=Radio)
    variation: Variation = field(default_factory=Variation)
    source: str = ""
    digest: str = ""  # of the file it was read from, or of a generated room's document

    @property
    def boxes(self) -> tuple[Box, ...]:
        return self.furniture + self.obstacles

    def room_faces(self) -> list[Face]:
        """The six inner surfaces of the room, each reflecting towards the inside."""
        lo, hi = np.zeros(3), np.array(self.size, float)
        faces = []
        for axis in range(3):
            kind = "floor" if axis == 2 else "walls"
            faces.append(Face(axis, 0.0, lo, hi, 1.0, self.surfaces[kind], f"room.{'xyz'[axis]}-"))
            top = "ceiling" if axis == 2 else "walls"
            faces.append(Face(axis, float(hi[axis]), lo, hi, -1.0, self.surfaces[top], f"room.{'xyz'[axis]}+"))
        return faces

    def tag_points(self) -> np.ndarray:
        """Grid points at the tag's height, (n, 3)."""
        p = self.grid.points()
        return np.column_stack([p, np.full(len(p), self.robot.tag_height)])


# -- loading -------------------------------------------------------------------------------------


def _builtin_path(name: str) -> Path:
    return Path(str(resources.files("data") / "scenarios" / f"{name}.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """A built-in scenario name or a path to a TOML file."""
    if str(name_or_path) in NAMED:
        return _builtin_path(str(name_or_path))
    p = Path(name_or_path)
    if not p.is_file():
        raise ScenarioError(f"{p}: no such scenario file (built-in scenarios: {', '.join(NAMED)})")
    return p


def read_document(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    if path.resolve() in seen:
        raise ScenarioError(f"{path.name}: 'extends' forms a cycle")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path.name}: not valid TOML ({e})") from None
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise ScenarioError(f"{path.name}: unknown key '{sorted(unknown)[0]}' (known: {', '.join(sorted(_TOP_KEYS))})")
    parent_ref = doc.pop("extends", None)
    if parent_ref is None:
        return doc
    parent_path = _builtin_path(parent_ref) if parent_ref in NAMED else (path.parent / parent_ref)
    if not parent_path.is_file():
        raise ScenarioError(f"{path.name}: extends '{parent_ref}', which is neither built in nor a file")
    parent = read_document(parent_path, (*seen, path.resolve()))
    merged = {**parent, **{k: v for k, v in doc.items() if k != "obstacles"}}
    merged["obstacles"] = list(parent.get("obstacles", [])) + list(doc.get("obstacles", []))
    merged["materials"] = {**parent.get("materials", {}), **doc.get("materials", {})}
    return merged


def _table(file: str, table: dict, where: str) -> TomlTable:
    """A table of a scenario document (its errors are ``ScenarioError``)."""
    return TomlTable(file, table, where, ScenarioError)


def _dataclass_from(cls, reader: TomlTable):
    fields = cls.__dataclass_fields__
    reader.check_keys(set(fields))
    kwargs = {}
    for name, f in fields.items():
        if name in reader.table:
            default = f.default
            if isinstance(default, bool):
                v = reader.get(name)
                if not isinstance(v, bool):
                    raise ScenarioError(f"{reader.file}: '{reader._key(name)}' must be true or false")
                kwargs[name] = v
            else:
                kwargs[name] = reader.number(name)
    return cls(**kwargs)


def build_scenario(doc: dict, file: str, source: str, default_name: str = "", digest: str = "") -> Scenario:
    """A scenario from its TOML document (``extends`` already merged), checked as a file is;
    ``file`` names it in errors."""
    top = _table(file, doc, "")

    materials = dict(MATERIALS)
    for mname, spec in top.get("materials", {}).items():
        r = _table(file, spec, f"materials.{mname}")
        r.check_keys({"eps_r", "sigma", "metal"})
        metal = bool(r.get("metal", False))
        materials[mname] = Material(
            mname,
            eps_r=r.number("eps_r", 1.0 if metal else None, required=not metal),
            sigma=r.number("sigma", 1e7 if metal else None, required=not metal),
            metal=metal,
        )

    def material(r: TomlTable, key: str = "material") -> Material:
        m = r.get(key, required=True)
        if m not in materials:
            raise ScenarioError(
                f"{file}: '{r._key(key)}' is the unknown material '{m}' (known: {', '.join(sorted(materials))})"
            )
        return materials[m]

    room = _table(file, top.get("room", required=True), "room")
    room.check_keys({"size", "walls", "floor", "ceiling"})
    size = room.vector("size", 3)
    if min(size) <= 0:
        raise ScenarioError(f"{file}: 'room.size' must be positive")
    surfaces = {k: material(room, k) for k in ("walls", "floor", "ceiling")}
    lo, hi = np.zeros(3), np.array(size)

    anchors = top.get("anchors", required=True)
    if not isinstance(anchors, list) or not anchors:
        raise ScenarioError(f"{file}: 'anchors' must be a non-empty list of [[anchors]] tables")
    ids, pos = [], []
    for i, a in enumerate(anchors):
        r = _table(file, a, f"anchors[{i}]")
        r.check_keys({"id", "position"})
        aid = r.get("id", required=True)
        if not isinstance(aid, int) or isinstance(aid, bool):
            raise ScenarioError(f"{file}: 'anchors[{i}].id' must be an integer")
        p = np.array(r.vector("position", 3))
        if np.any(p <= lo) or np.any(p >= hi):
            where = "(" + ", ".join(f"{v:g}" for v in p) + ")"
            raise ScenarioError(f"{file}: 'anchors[{i}].position' {where} is outside the room {tuple(size)}")
        ids.append(aid)
        pos.append(p)
    if len(set(ids)) != len(ids):
        raise ScenarioError(f"{file}: two anchors share an id")

    def boxes(key: str) -> tuple[Box, ...]:
        items = top.get(key, [])
        if not isinstance(items, list):
            raise ScenarioError(f"{file}: '{key}' must be a list of [[{key}]] tables")
        out = []
        for i, b in enumerate(items):
            r = _table(file, b, f"{key}[{i}]")
            r.check_keys({"name", "material", "min", "max"})
            bmin, bmax = r.vector("min", 3), r.vector("max", 3)
            if any(a >= b for a, b in zip(bmin, bmax, strict=True)):
                raise ScenarioError(f"{file}: '{key}[{i}]': min must be below max on every axis")
            out.append(Box(str(r.get("name", f"{key}-{i}")), bmin, bmax, material(r)))
        return tuple(out)

    furniture, obstacles = boxes("furniture"), boxes("obstacles")
    g = _table(file, top.get("grid", required=True), "grid")
    g.check_keys({"origin", "shape", "spacing"})
    shape = g.get("shape", required=True)
    if not (isinstance(shape, list) and len(shape) == 2 and all(isinstance(s, int) and s > 0 for s in shape)):
        raise ScenarioError(f"{file}: 'grid.shape' must be two positive integers [nx, ny]")
    grid = Grid(g.vector("origin", 2), (shape[0], shape[1]), g.number("spacing", required=True, positive=True))
    robot = _dataclass_from(Robot, _table(file, top.get("robot", {}), "robot"))
    radio = _dataclass_from(Radio, _table(file, top.get("radio", {}), "radio"))
    variation = _dataclass_from(Variation, _table(file, top.get("variation", {}), "variation"))

    scenario = Scenario(
        name=str(top.get("name", default_name or file)),
        description=str(top.get("description", "")),
        size=size,
        surfaces=surfaces,
        anchor_ids=np.array(ids, dtype=np.int64),
        anchors=np.array(pos),
        furniture=furniture,
        obstacles=obstacles,
        grid=grid,
        robot=robot,
        radio=radio,
        variation=variation,
        source=source,
        digest=digest,
    )
    pts = scenario.tag_points()
    if np.any(pts <= lo) or np.any(pts >= hi):
        raise ScenarioError(f"{file}: the grid (at tag height {robot.tag_height} m) leaves the room")
    for box in scenario.boxes:
        inside = box.contains(pts)
        if inside.any():
            x, y, _ = pts[np.flatnonzero(inside)[0]]
            raise ScenarioError(f"{file}: grid point ({x:g}, {y:g}) lies inside '{box.name}'")
        # The robot stands at every grid point: its chassis must fit beside anything it cannot pass under.
        if box.lo[2] < robot.tag_height:
            gap = box.horizontal_gap(pts[:, :2])
            if np.any(gap < robot.radius - 1e-9):
                x, y, _ = pts[np.argmin(gap)]
                raise ScenarioError(
                    f"{file}: the robot (radius {robot.radius:g} m) does not fit at grid point ({x:g}, {y:g}): "
                    f"'{box.name}' is {gap.min():.3f} m away"
                )
        if box.contains(scenario.anchors).any():
            raise ScenarioError(f"{file}: an anchor lies inside '{box.name}'")
    return scenario
