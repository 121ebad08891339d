"""A user's own CSV logs (a vendor tool's export, a logger's files), read by a map (TOML); the files
and the anchors' file are relative to SRC, the folder that holds them::

    anchors = "anchors.csv"            # anchor_id,x,y,z [m] (or name them: see [anchors] below)
    tag_height = 0.3                   # optional, into meta.json

    [ranges]
    file = "uwb.csv"
    t = "stamp_ns"                     # the time column ...
    time_unit = "ns"                   # ... in s, ms, us or ns
    epoch = "first"                    # t = 0 at the first stamp of any stream, or a number in that unit
    anchor_id = "anchor"
    range = "dist_mm"
    length_unit = "mm"                 # m, cm or mm (ranges; positions of [ground_truth])
    rx_power = "rssi"                  # optional; fp_power too

    [odometry]                         # optional: t and v, omega (or v_right, v_left, wheel_base)
    [ground_truth]                     # optional: t, x, y and optionally z, yaw

Every other column of the ranges file is kept, as text, in ranges.csv (a quality flag; a ``tag_id``
column is the format's own, which names the tag in tags.csv where the robot carries several).
A cell that is not a number names its file, line and column.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.importers.csvtext import CsvText, read_csv
from data.recording import GROUND_TRUTH, ODOMETRY, RANGES, Recording, Table, make_table, read_anchors
from data.tomlfile import read_toml

TIME_UNITS = {"s": 1, "ms": 10**3, "us": 10**6, "ns": 10**9}
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
STREAMS = {
    "ranges": (RANGES, ("anchor_id", "range"), ("rx_power", "fp_power")),
    "odometry": (ODOMETRY, (), ("v", "omega", "v_right", "v_left", "wheel_base", "var_v", "var_omega")),
    "ground_truth": (GROUND_TRUTH, ("x", "y"), ("z", "yaw")),
}
OPTIONS = {"file", "t", "time_unit", "epoch", "length_unit"}


def _stamps(text: CsvText, spec: dict, where: str) -> np.ndarray:
    """The time column as exact integers in its unit (a nanosecond stamp does not fit a float)."""
    if "t" not in spec:
        raise RecordingError(f"{where}: missing key 't' (the time column)")
    unit = spec.get("time_unit", "s")
    if unit not in TIME_UNITS:
        raise RecordingError(f"{where}: time_unit '{unit}' (known: {', '.join(TIME_UNITS)})")
    return text.column(spec["t"], integer=unit != "s")


def import_csv(src: str | Path, map: str | Path) -> Recording:  # noqa: A002 - the user's word for it
    """Read the CSV files in ``src`` into a :class:`Recording` by the import map ``map``."""
    src, map_path = Path(src), Path(map)
    doc = read_toml(map_path, "import map", {"anchors", "tag_height", *STREAMS}, RecordingError)
    if "anchors" not in doc or "ranges" not in doc:
        raise RecordingError(f"{map_path.name}: needs 'anchors' and a [ranges] table")
    read = {}
    for kind in STREAMS:
        if kind in doc:
            spec, where = doc[kind], f"{map_path.name} [{kind}]"
            if "file" not in spec:
                raise RecordingError(f"{where}: missing key 'file'")
            text = read_csv(src / spec["file"])
            read[kind] = (spec, where, text, _stamps(text, spec, where))
    first = min(_ns(min(stamps), spec.get("time_unit", "s")) for spec, _, _, stamps in read.values())
    tables = {kind: _table(kind, *r, first) for kind, r in read.items()}
    meta = {"source": "csv", "units": {"t": "s", "position": "m", "range": "m"}}
    if "tag_height" in doc:
        meta["tag_height"] = float(doc["tag_height"])
    return Recording(
        anchors=read_anchors(src / doc["anchors"]),
        ranges=tables["ranges"],
        odometry=tables.get("odometry"),
        ground_truth=tables.get("ground_truth"),
        meta=meta,
    )


def _ns(stamp, unit: str) -> int:
    """A stamp in ``unit`` as integer nanoseconds (exact for the integer units)."""
    if unit == "s":
        return round(float(stamp) * 1e9)
    return int(stamp) * (10**9 // TIME_UNITS[unit])


def _table(kind: str, spec: dict, where: str, text: CsvText, stamps: np.ndarray, first: int) -> Table:
    schema, required, optional = STREAMS[kind]
    unknown = set(spec) - OPTIONS - set(required) - set(optional) - ({"anchor_id"} if kind == "ranges" else set())
    if unknown:
        raise RecordingError(f"{where}: unknown key '{sorted(unknown)[0]}'")
    unit = spec.get("time_unit", "s")
    epoch = spec.get("epoch", "first")
    zero = first if epoch == "first" else _ns(epoch, unit)
    # Nanoseconds as exact integers, then one division: a Unix stamp in ns does not fit a float.
    t = np.array([(_ns(s, unit) - zero) / 1e9 for s in stamps], float)
    length = spec.get("length_unit", "m")
    if length not in LENGTH_UNITS:
        raise RecordingError(f"{where}: length_unit '{length}' (known: {', '.join(LENGTH_UNITS)})")
    cols = {}
    for name in (*required, *optional):
        if name in spec:
            values = text.column(spec[name], integer=name == "anchor_id")
            if name in ("range", "x", "y", "z"):
                values = values * LENGTH_UNITS[length]
            cols[name] = values.astype(np.int64) if name == "anchor_id" else values
        elif name in required:
            raise RecordingError(f"{where}: missing key '{name}' (the column that holds it)")
    used = {spec[k] for k in spec if k not in OPTIONS - {"t"}} | {spec["t"]}
    extra = {h: text.text(h) for h in text.head if h not in used} if kind == "ranges" else {}
    # A column under a name the format knows as a label (tag_id) is that column, not an extra one.
    labels = {h: extra.pop(h) for h in list(extra) if (c := schema.column(h)) is not None and c.dtype is str}
    return Table(schema, make_table(schema, t=t, **cols, **labels).columns, extra)
