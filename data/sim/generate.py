"""Rooms nobody tuned on: a generator of rooms and of the changes their radio maps go through.

``generate_room(seed)`` draws a room (its size, walls, anchors - now and then in poor geometry -,
furniture along the walls, the free area the robot drives and its fingerprint grid) and a list of
changes (a metal shelf or cabinet moved in, people standing by the robot's area, a column, a
partition of drywall, glass, wood or concrete, a door, an overhead metal plate). A change's objects
stand on the line of sight between the robot's area and an anchor, so each one biases some links:
from centimetres (a drywall partition) to metres (metal, people). Every room is valid as a
scenario file must be (the robot fits at every grid point, no anchor inside anything), and the
same seed gives the same room, change for change.

A room is written as ordinary scenario files (:func:`write_room`): ``room-SEED.toml`` (its nominal
map) and one ``room-SEED-K-KIND.toml`` per change (``extends`` the nominal one, adding its
``[[obstacles]]``). In memory, ``load_scenario("generate:SEED")`` is the nominal map and
``"generate:SEED:K"`` the K-th change. The ranges drawn from are a :class:`RoomSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from data.atomic import atomic_file
from data.errors import ScenarioError
from data.sim.geometry import segment_box_lengths
from data.sim.scenario import Grid, Scenario

# A change is large (metal, people, concrete: metres of bias, links lost) or moderate (centimetres to
# decimetres through drywall, glass, wood). Every room gets changes of both.
LARGE = ("metal-shelf", "metal-cabinet", "people", "column", "overhead-metal", "concrete-partition")
MODERATE = ("drywall-partition", "glass-partition", "wooden-partition", "wooden-door", "wooden-crate")
CHANGES = LARGE + MODERATE

GRID_SPACING = 0.5
TAG_HEIGHT = 0.35
ROBOT_RADIUS = 0.175
CLEARANCE = 0.05  # beyond the robot's radius, between anything low and the grid


@dataclass(frozen=True)
class RoomSpec:
    """What rooms are drawn from (the defaults: a lab, an office, a small hall)."""

    size: tuple[float, float] = (4.0, 15.0)  # floor side [m]
    height: tuple[float, float] = (2.6, 4.0)
    anchors: tuple[int, int] = (4, 8)
    anchor_height: tuple[float, float] = (1.2, 3.5)
    poor_geometry: float = 0.25  # share of rooms whose anchors all stand along one or two walls
    furniture: tuple[int, int] = (2, 6)
    changes: int = 2  # changed maps per room: half large, half moderate (at least one of each)


@dataclass(frozen=True)
class Room:
    seed: int
    nominal: dict  # the scenario document of the nominal map
    changes: tuple[tuple[str, list[dict]], ...]  # (kind, [[obstacles]] tables) per changed map

    def name(self, k: int = 0) -> str:
        """File stem of the nominal map (k = 0) or of the k-th change."""
        base = f"room-{self.seed:03d}"
        return base if k == 0 else f"{base}-{k}-{self.changes[k - 1][0]}"

    def document(self, k: int = 0) -> dict:
        """The whole document of a map, the nominal one's tables with the change's obstacles added."""
        if k == 0:
            return self.nominal
        kind, obstacles = self.changes[k - 1]
        description = f"{self.nominal['description']}; changed: {kind}"
        return {**self.nominal, "name": self.name(k), "description": description, "obstacles": obstacles}


def generate_room(seed: int, spec: RoomSpec | None = None) -> Room:
    """The room of ``seed`` (deterministic), with ``spec.changes`` changed maps."""
    spec = spec or RoomSpec()
    rng = np.random.default_rng([seed, 2026])
    size = np.array([rng.uniform(*spec.size), rng.uniform(*spec.size), rng.uniform(*spec.height)])
    w, d, h = size
    # The robot's free area: a rectangle away from the walls, where furniture stands.
    margin = min(rng.uniform(1.0, 1.6), 0.3 * min(w, d))
    free_lo = np.array([margin, margin]) + rng.uniform(0, 0.1, 2) * [w, d]
    free_hi = np.array([w - margin, d - margin]) - rng.uniform(0, 0.1, 2) * [w, d]
    shape = np.maximum(np.floor((free_hi - free_lo) / GRID_SPACING).astype(int) + 1, 3)
    origin = np.round(free_lo, 2)
    grid = {"origin": origin.tolist(), "shape": shape.tolist(), "spacing": GRID_SPACING}
    points = Grid(tuple(origin), tuple(shape), GRID_SPACING).points()

    anchors = _anchors(rng, spec, size)
    furniture: list[dict] = []
    for k in range(int(rng.integers(spec.furniture[0], spec.furniture[1] + 1))):
        item = _furniture(rng, k, size, points, anchors)
        if item is not None:
            furniture.append(item)
    walls = str(rng.choice(["concrete", "drywall"]))
    nominal = {
        "name": f"room-{seed:03d}",
        "description": (
            f"generated room {seed}: {w:.1f} m x {d:.1f} m x {h:.1f} m, {len(anchors)} anchors, {walls} walls"
        ),
        "room": {"size": np.round(size, 2).tolist(), "walls": walls, "floor": "concrete",
                 "ceiling": str(rng.choice(["drywall", "concrete"]))},
        "anchors": [{"id": i + 1, "position": np.round(p, 2).tolist()} for i, p in enumerate(anchors)],
        "furniture": furniture,
        "obstacles": [],
        "grid": grid,
        "robot": {"tag_height": TAG_HEIGHT, "radius": ROBOT_RADIUS},
    }  # fmt: skip
    n_large = max(1, (spec.changes + 1) // 2)
    kinds = list(rng.choice(LARGE, n_large, replace=False)) + list(
        rng.choice(MODERATE, max(1, spec.changes - n_large), replace=False)
    )
    changes = []
    for kind in kinds:
        # A kind that finds no place in this room (a crate shadows nothing in a tall one) gives way
        # to another of its class, so that every changed map has changed.
        family = LARGE if kind in LARGE else MODERATE
        others = [str(k) for k in rng.permutation(family) if k != kind and k not in {c for c, _ in changes}]
        for candidate in [str(kind), *others]:
            obstacles = _change(rng, candidate, size, points, anchors)
            if obstacles:
                changes.append((candidate, obstacles))
                break
    return Room(seed, nominal, tuple(changes))


def generated_document(name: str) -> dict:
    """The document behind ``generate:SEED`` or ``generate:SEED:K`` (default spec)."""
    parts = name.split(":")[1:]
    try:
        seed = int(parts[0])
        k = int(parts[1]) if len(parts) > 1 else 0
        if len(parts) > 2 or seed < 0:
            raise ValueError
    except (ValueError, IndexError):
        raise ScenarioError(f"'{name}': a generated room is generate:SEED or generate:SEED:K (K-th change)") from None
    room = generate_room(seed)
    if not 0 <= k <= len(room.changes):
        raise ScenarioError(f"'{name}': room {seed} has changes 1 to {len(room.changes)}")
    return room.document(k)


def write_room(room: Room, folder: str | Path) -> list[Path]:
    """The room's scenario files in ``folder``: the nominal map, then each change (extending it)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(len(room.changes) + 1):
        if k == 0:
            doc = {key: v for key, v in room.nominal.items() if v != []}
        else:
            doc = room.document(k)
            doc = {
                "name": doc["name"],
                "extends": f"{room.name()}.toml",
                "description": doc["description"],
                "obstacles": doc["obstacles"],
            }
        path = folder / f"{room.name(k)}.toml"
        with atomic_file(path, "wb") as f:
            f.write(f"# Generated by epsnode rooms (data/sim/generate.py), seed {room.seed}.\n".encode())
            tomli_w.dump(doc, f)
        paths.append(path)
    return paths


# -- drawing -------------------------------------------------------------------------------------------


def _anchors(rng, spec: RoomSpec, size: np.ndarray) -> np.ndarray:
    """Anchors on the walls (0.1-0.4 m off them), spread around the room or, in poor geometry,
    along one wall or two adjacent ones."""
    n = int(rng.integers(spec.anchors[0], spec.anchors[1] + 1))
    w, d, h = size
    poor = rng.uniform() < spec.poor_geometry
    walls = rng.choice(4, 2, replace=False) if poor else np.arange(4)
    if poor and rng.uniform() < 0.5:
        walls = walls[:1]
    out = []
    for i in range(n):
        wall = int(walls[i % len(walls)]) if i < 4 or poor else int(rng.choice(walls))
        off = rng.uniform(0.1, 0.4)
        along = rng.uniform(0.08, 0.92)
        x, y = {
            0: (along * w, off),
            1: (w - off, along * d),
            2: (along * w, d - off),
            3: (off, along * d),
        }[wall]
        z = rng.uniform(spec.anchor_height[0], min(spec.anchor_height[1], h - 0.2))
        out.append([x, y, z])
    return np.array(out)


def _fits(lo: np.ndarray, hi: np.ndarray, size: np.ndarray, points: np.ndarray, anchors: np.ndarray) -> bool:
    """Inside the room, clear of the robot at every grid point (if it reaches below the tag), and
    holding no anchor (with 5 cm to spare)."""
    if np.any(lo[:2] < 0.01) or np.any(hi[:2] > size[:2] - 0.01) or lo[2] < 0 or hi[2] >= size[2] or np.any(hi <= lo):
        return False
    if lo[2] < TAG_HEIGHT + 0.05:
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo[:2] - points, points - hi[:2])), axis=1)
        if gap.min() < ROBOT_RADIUS + CLEARANCE:
            return False
    near = np.all((anchors >= lo - 0.05) & (anchors <= hi + 0.05), axis=1)
    return not near.any()


def _box(name: str, material: str, lo, hi) -> dict:
    return {"name": name, "material": material, "min": np.round(lo, 3).tolist(), "max": np.round(hi, 3).tolist()}


FURNITURE = (
    # kind, material, height range, depth range, length range
    ("desk", "wood", (0.72, 0.78), (0.6, 0.8), (1.0, 2.4)),
    ("wardrobe", "wood", (1.8, 2.2), (0.45, 0.6), (0.8, 2.0)),
    ("filing-cabinet", "metal", (1.0, 1.4), (0.45, 0.6), (0.5, 1.2)),
    ("bookshelf", "wood", (1.6, 2.1), (0.3, 0.4), (0.8, 2.0)),
    ("window", "glass", (1.2, 1.6), (0.02, 0.02), (1.0, 2.5)),
)


def _furniture(rng, k: int, size: np.ndarray, points: np.ndarray, anchors: np.ndarray) -> dict | None:
    """One piece of furniture against a wall, or None if none fits in 30 tries."""
    for _ in range(30):
        kind, material, hr, dr, lr = FURNITURE[int(rng.integers(len(FURNITURE)))]
        height, depth, length = rng.uniform(*hr), rng.uniform(*dr), rng.uniform(*lr)
        z0 = 0.9 if kind == "window" else 0.0
        wall = int(rng.integers(4))
        w, d = size[0], size[1]
        along = rng.uniform(0, (w if wall in (0, 2) else d) - length)
        if wall == 0:
            lo, hi = [along, 0.0, z0], [along + length, depth, z0 + height]
        elif wall == 2:
            lo, hi = [along, d - depth, z0], [along + length, d, z0 + height]
        elif wall == 1:
            lo, hi = [w - depth, along, z0], [w, along + length, z0 + height]
        else:
            lo, hi = [0.0, along, z0], [depth, along + length, z0 + height]
        lo = np.r_[np.maximum(lo[:2], 0.011), lo[2]]
        hi = np.r_[np.minimum(hi[:2], size[:2] - 0.011), min(hi[2], size[2] - 0.02)]
        if _fits(lo, hi, size, points, anchors):
            return _box(f"{kind}-{k + 1}", material, lo, hi)
    return None


def _change(rng, kind: str, size: np.ndarray, points: np.ndarray, anchors: np.ndarray) -> list[dict]:
    """The objects of one change, each on a line of sight between the robot's area and an anchor
    (and blocking at least one grid point's view of an anchor)."""
    h = size[2]
    count = int(rng.integers(1, 4)) if kind == "people" else int(rng.integers(1, 3))
    tag = np.column_stack([points, np.full(len(points), TAG_HEIGHT)])
    out: list[dict] = []
    for n in range(count):
        for _ in range(100):
            a = anchors[int(rng.integers(len(anchors)))]
            g = points[int(rng.integers(len(points)))]
            link = a[:2] - g
            if kind == "overhead-metal":  # over the robot's area: it drives under the plate
                c = g + rng.uniform(-0.5, 0.5, 2)
            elif kind in ("wooden-crate", "metal-cabinet"):  # low: near the robot, or it shadows nothing
                c = g + link / np.linalg.norm(link) * rng.uniform(0.45, 1.0)
            else:
                c = g + rng.uniform(0.3, 0.85) * link
            # Long side across the link (axis-aligned: across the link's larger component).
            across = 1 if abs(link[0]) >= abs(link[1]) else 0
            lo, hi = _shape(rng, kind, c, across, h)
            if _fits(lo, hi, size, points, anchors) and _crossed(tag, anchors, lo[None], hi[None]).any():
                out.append(_box(f"{kind}-{n + 1}", _material(kind), lo, hi))
                break
    return out


def _material(kind: str) -> str:
    return {
        "metal-shelf": "metal",
        "metal-cabinet": "metal",
        "people": "human",
        "column": "concrete",
        "overhead-metal": "metal",
        "concrete-partition": "concrete",
        "drywall-partition": "drywall",
        "glass-partition": "glass",
        "wooden-partition": "wood",
        "wooden-door": "wood",
        "wooden-crate": "wood",
    }[kind]


def _shape(rng, kind: str, c: np.ndarray, across: int, room_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Footprint (length across the link, depth along it), bottom and top of one object at ``c``."""
    u = rng.uniform
    if kind == "overhead-metal":  # a plate the robot drives under (case B's, elsewhere)
        z0 = u(0.6, 1.1)
        length, depth, z1 = u(1.0, 2.0), u(0.8, 1.6), z0 + 0.01
    elif kind == "column":
        length = depth = u(0.3, 0.6)
        z0, z1 = 0.0, room_height
    else:
        length, depth, z1 = {
            "metal-shelf": lambda: (u(1.0, 2.0), u(0.4, 0.6), u(1.6, 2.2)),
            "metal-cabinet": lambda: (u(0.6, 1.0), u(0.45, 0.6), u(1.0, 1.5)),
            "people": lambda: (u(0.4, 0.5), u(0.25, 0.32), u(1.6, 1.9)),
            "concrete-partition": lambda: (u(1.0, 2.5), u(0.1, 0.15), u(1.5, 2.5)),
            "drywall-partition": lambda: (u(1.0, 3.0), u(0.08, 0.12), u(1.5, 2.5)),
            "glass-partition": lambda: (u(1.0, 3.0), u(0.01, 0.02), u(1.5, 2.2)),
            "wooden-partition": lambda: (u(1.0, 2.5), u(0.03, 0.05), u(1.2, 2.0)),
            "wooden-door": lambda: (u(0.8, 1.0), u(0.04, 0.05), 2.0),
            "wooden-crate": lambda: (u(0.6, 1.2), u(0.6, 1.0), u(0.6, 1.2)),
        }[kind]()
        z0 = 0.0
    half = np.array([length, depth]) / 2 if across == 1 else np.array([depth, length]) / 2
    return np.r_[c - half, z0], np.r_[c + half, min(z1, room_height - 0.02)]


def blocked_links(scenario: Scenario) -> np.ndarray:
    """(grid points, anchors) True where the line of sight crosses one of the scenario's obstacles."""
    p = scenario.tag_points()
    if not scenario.obstacles:
        return np.zeros((len(p), len(scenario.anchors)), bool)
    lo = np.array([b.lo for b in scenario.obstacles])
    hi = np.array([b.hi for b in scenario.obstacles])
    return _crossed(p, scenario.anchors, lo, hi)


def _crossed(points: np.ndarray, anchors: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(points, anchors) True where the segment point -> anchor crosses one of the boxes [lo, hi]."""
    a = np.repeat(points, len(anchors), axis=0)
    b = np.tile(anchors, (len(points), 1))
    return (segment_box_lengths(a, b, lo, hi).max(axis=1) > 0).reshape(len(points), len(anchors))
