"""The recording: what a robot's UWB tag, wheel encoders and motion capture logged in one session.

(Longer than the ~400 lines a module here keeps to: the schemas, their row and column checks, the
in-memory loader and the streaming reader share those checks and their messages, which name file,
line and column; split apart, each would need the others' internals.)

On disk a recording is a directory (the format is documented in the README)::

    meta.json          format version, source, frame, units (and scenario + seed when simulated)
    anchors.csv        anchor_id,x,y,z
    ranges.csv         t,anchor_id,range[,rx_power,fp_power,cir_row,fp_index,true_range,bias,los,...]
    cir.npy            float32 CIR magnitudes, shape (n, L)       (optional)
    grid.csv           point_id,x,y                               (optional, fingerprint campaigns)
    tags.csv           tag_id,x,y,z  (body frame; z its height)   (optional, several tags; ranges name theirs)
    odometry.csv       t,v_right,v_left,wheel_base  or  t,v,omega (optional)
    ground_truth.csv   t,x,y[,z,yaw]                              (optional, motion capture)

Every table is a :class:`Table`: named 1-D numpy columns of one length. Loading validates
everything and raises :class:`~data.errors.RecordingError` naming file, line and column.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data.atomic import atomic_dir
from data.csvio import Columns, iter_columns, read_header, write_columns
from data.errors import RecordingError

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Column:
    name: str
    dtype: type = float  # float, int, or str (a label, kept as its text)
    required: bool = True


@dataclass(frozen=True)
class Schema:
    """Columns of one CSV file; ``alternatives`` lists further required sets (odometry's two forms)."""

    file: str
    columns: tuple[Column, ...]
    alternatives: tuple[tuple[str, ...], ...] = ()
    time_column: str | None = "t"

    def column(self, name: str) -> Column | None:
        return next((c for c in self.columns if c.name == name), None)


ANCHORS = Schema(
    "anchors.csv",
    (Column("anchor_id", int), Column("x"), Column("y"), Column("z")),
    time_column=None,
)
RANGES = Schema(
    "ranges.csv",
    (
        Column("t"),
        Column("anchor_id", int),
        Column("range"),
        Column("rx_power", required=False),  # received level [dBm]
        Column("fp_power", required=False),  # first-path level [dBm]
        Column("cir_row", int, required=False),  # row of cir.npy, -1 = no CIR for this range
        Column("fp_index", required=False),  # first-path index within that CIR row [samples]
        Column("true_range", required=False),  # truth: geometric distance [m]
        Column("bias", required=False),  # truth: range - true_range [m]
        Column("los", int, required=False),  # truth: 1 = line of sight, 0 = not
        Column("dp_detected", int, required=False),  # truth: 1 = the direct path was the detected one
        Column("channel", int, required=False),  # label: 0 LOS, 1 NLOS (attenuated), 2 NDP (no direct path)
        Column("point_id", int, required=False),  # fingerprint campaign: grid point the robot stood at
        Column("link_id", int, required=False),  # static links: which recorded link (log file) a row is from
        Column("tag_id", str, required=False),  # which of the robot's tags (tags.csv) ranged; a label
    ),
)
ODOMETRY = Schema(
    "odometry.csv",
    (
        Column("t"),
        Column("v_right", required=False),
        Column("v_left", required=False),
        Column("wheel_base", required=False),
        Column("v", required=False),
        Column("omega", required=False),
        Column("var_right", required=False),
        Column("var_left", required=False),
        Column("var_v", required=False),
        Column("var_omega", required=False),
    ),
    alternatives=(("v_right", "v_left", "wheel_base"), ("v", "omega")),
)
GROUND_TRUTH = Schema(
    "ground_truth.csv",
    (Column("t"), Column("x"), Column("y"), Column("z", required=False), Column("yaw", required=False)),
)
GRID = Schema("grid.csv", (Column("point_id", int), Column("x"), Column("y")), time_column=None)
# The robot's tags in its body frame (x forward, y left, from the point the state and the ground
# truth follow) and each one's height above the floor; without it, one tag at that point.
TAGS = Schema("tags.csv", (Column("tag_id", str), Column("x"), Column("y"), Column("z")), time_column=None)

CHANNEL_NAMES = {0: "LOS", 1: "NLOS", 2: "NDP NLOS"}


class Table:
    """Named 1-D numpy columns of equal length, in schema order. ``table.t``, ``table["t"]``."""

    def __init__(self, schema: Schema, columns: dict[str, np.ndarray], extra: dict[str, np.ndarray] | None = None):
        extra = dict(extra or {})
        n = {len(v) for v in (*columns.values(), *extra.values())}
        if len(n) > 1:
            raise RecordingError(f"{schema.file}: columns have different lengths {sorted(n)}")
        known = {c.name for c in schema.columns}
        unknown = set(columns) - known
        if unknown:
            raise RecordingError(f"{schema.file}: unknown column(s) {sorted(unknown)}")
        if set(extra) & known:
            raise RecordingError(
                f"{schema.file}: '{sorted(set(extra) & known)[0]}' is a known column, not an extra one"
            )
        self.schema = schema
        dtypes = {int: np.int64, float: np.float64, str: str}
        self.columns = {
            c.name: np.asarray(columns[c.name], dtype=dtypes[c.dtype]) for c in schema.columns if c.name in columns
        }
        # Columns the format does not know (a user's tag id, a vendor's quality flag): kept as the
        # text they were, written back on save, read by nothing in epsnode.
        self.extra = {k: np.asarray(v, dtype=str) for k, v in extra.items()}

    @staticmethod
    def concat(parts: list[Table]) -> Table:
        """The rows of ``parts`` (same schema and columns) one after the other."""
        first = parts[0]
        cols = {k: np.concatenate([p.columns[k] for p in parts]) for k in first.columns}
        extra = {k: np.concatenate([p.extra[k] for p in parts]) for k in first.extra}
        return Table(first.schema, cols, extra)

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["columns"][name]
        except KeyError:
            raise AttributeError(name) from None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def get(self, name: str) -> np.ndarray | None:
        return self.columns.get(name)

    def select(self, mask: np.ndarray) -> Table:
        """Rows where ``mask`` holds (a boolean mask or an index array)."""
        return Table(
            self.schema, {k: v[mask] for k, v in self.columns.items()}, {k: v[mask] for k, v in self.extra.items()}
        )

    def with_columns(self, **columns: np.ndarray) -> Table:
        return Table(self.schema, {**self.columns, **columns}, self.extra)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Table) or other.schema != self.schema or other.columns.keys() != self.columns.keys():
            return False
        if other.extra.keys() != self.extra.keys():
            return False
        same = all(np.array_equal(v, other.columns[k]) for k, v in self.columns.items())
        return same and all(np.array_equal(v, other.extra[k]) for k, v in self.extra.items())

    def __repr__(self) -> str:
        extra = f", extra={list(self.extra)}" if self.extra else ""
        return f"Table({self.schema.file}, {len(self)} rows, columns={list(self.columns)}{extra})"


@dataclass
class Recording:
    """One session: anchors, ranges (with optional CIRs), odometry, ground truth, grid, metadata."""

    anchors: Table
    ranges: Table
    odometry: Table | None = None
    ground_truth: Table | None = None
    grid: Table | None = None
    cir: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    tags: Table | None = None  # several tags on the robot (tags.csv); None: one, at the body's point

    # Construction does not validate, so code (and fault-injection tests) can build any recording;
    # ``save`` and ``load_recording`` always do, and ``validate(rec)`` is public.

    # -- convenience -------------------------------------------------------------------------------
    @property
    def anchor_ids(self) -> np.ndarray:
        return self.anchors.anchor_id

    @property
    def anchor_positions(self) -> np.ndarray:
        """(n_anchors, 3) positions [m], in ``anchor_ids`` order."""
        return np.column_stack([self.anchors.x, self.anchors.y, self.anchors.z])

    def anchor_index(self, anchor_id: np.ndarray) -> np.ndarray:
        """Position of each id in ``anchor_ids`` (ids are validated to be known)."""
        return id_slots(self.anchor_ids, anchor_id)

    @property
    def tag_height(self) -> float:
        """The tag's height above the floor [m] when ground truth has no z (meta ``tag_height``)."""
        return float(self.meta.get("tag_height", 0.0))

    @property
    def height_known(self) -> bool:
        """Whether the recording says how high its tags are: meta ``tag_height``, or ``tags.csv``."""
        return "tag_height" in self.meta or self.tags is not None

    @property
    def duration(self) -> float:
        t = [tab.t for tab in (self.ranges, self.odometry, self.ground_truth) if tab is not None and len(tab)]
        if not t:
            return 0.0
        return float(max(x[-1] for x in t) - min(x[0] for x in t))

    def subset(self, mask: np.ndarray) -> Recording:
        """The same recording with only the range rows where ``mask`` holds (CIRs stay addressable)."""
        return Recording(
            self.anchors,
            self.ranges.select(mask),
            self.odometry,
            self.ground_truth,
            self.grid,
            self.cir,
            dict(self.meta),
            self.tags,
        )

    def tag_arms(self) -> np.ndarray:
        """Each tag's (x, y, z) in the body frame (z: its height): one tag at the body's point and
        tag height when the recording names none."""
        return tag_arms(self.tags, self.tag_height)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording atomically: into a temporary sibling directory, then renamed."""
        validate(self)
        with atomic_dir(path) as tmp:
            meta = {"format_version": FORMAT_VERSION, **self.meta}
            (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
            for table in (self.anchors, self.ranges, self.odometry, self.ground_truth, self.grid, self.tags):
                if table is not None:
                    write_table(tmp / table.schema.file, table)
            if self.cir is not None:
                np.save(tmp / "cir.npy", np.ascontiguousarray(self.cir, dtype=np.float32))
        return Path(path)


def tag_arms(tags: Table | None, tag_height: float) -> np.ndarray:
    """:meth:`Recording.tag_arms` for a tags table (or None)."""
    if tags is None:
        return np.array([[0.0, 0.0, tag_height]])
    return np.column_stack([tags.x, tags.y, tags.z])


def tag_slots(tags: Table | None, ranges: Table) -> np.ndarray:
    """Each range's row in :func:`tag_arms` (-1: a tag tags.csv does not list)."""
    if tags is None or "tag_id" not in ranges:  # one tag (validated: tags.csv then lists one)
        return np.zeros(len(ranges), np.int64)
    return id_slots(tags.tag_id, ranges.tag_id)


def id_slots(known: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Position of each of ``ids`` in ``known`` (anchor ids, tag ids); -1 for an id that is not there."""
    known = np.asarray(known)
    order = np.argsort(known)
    slot = order[np.clip(np.searchsorted(known[order], ids), 0, len(order) - 1)]
    return np.where(known[slot] == ids, slot, -1)


# -- CSV (data.csvio does the reading and writing) -------------------------------------------------------


def write_table(path: Path, table: Table) -> None:
    names = list(table.columns) + list(table.extra)
    write_columns(path, names, [table.columns[k] for k in table.columns] + [table.extra[k] for k in table.extra])


def read_anchors(path: Path) -> Table:
    """An anchors file (``anchor_id,x,y,z``) read and checked as a recording's anchors.csv is;
    importers read their users' anchor files with it."""
    return _read_checked(path, ANCHORS, check_anchors, "anchors")


def read_tags(path: Path) -> Table:
    """A tags file (``tag_id,x,y,z``, body frame) read and checked as a recording's tags.csv is."""
    return _read_checked(path, TAGS, check_tags, "tags")


def _read_checked(path: Path, schema: Schema, check, what: str) -> Table:
    if not path.is_file():
        raise RecordingError(f"{path}: no such {what} file")
    table = read_table(path, schema)
    check_rows(table)
    check(table)
    return table


def read_table(path: Path, schema: Schema) -> Table:
    """Parse a CSV with a header, check columns and numbers, name the line and column of any error."""
    chunks = list(iter_table(path, schema))
    if len(chunks) == 1:
        return chunks[0]
    return Table.concat(chunks)


def iter_table(path: Path, schema: Schema, chunk_rows: int = 1 << 62) -> Iterator[Table]:
    """:func:`read_table` ``chunk_rows`` rows at a time (at least one table, maybe empty), so that a
    long log streams; errors name the line and column as for the whole file."""
    header = read_header(path)
    check_header(path.name, schema, header)
    yield from tables(path.name, schema, header, iter_columns(path, header, text_columns(schema, header), chunk_rows))


def text_columns(schema: Schema, header: list[str]) -> set[str]:
    """The columns of ``header`` read as text: labels, and those the format does not know (kept)."""
    return {h for h in header if schema.column(h) is None or schema.column(h).dtype is str}


def tables(name: str, schema: Schema, header: list[str], chunks: Iterable[tuple[Columns, int]]) -> Iterator[Table]:
    """Tables of a file's parsed chunks (columns, file line of the first row): integer columns
    checked, the columns the format does not know kept as extras."""
    unknown = {h for h in header if schema.column(h) is None}
    for columns, first_line in chunks:
        for h, values in columns.items():
            col = schema.column(h)
            if col is not None and col.dtype is int:
                columns[h] = _integers(name, h, values, first_line)
        known = {h: v for h, v in columns.items() if h not in unknown}
        yield Table(schema, known, {h: columns[h] for h in header if h in unknown})


def _integers(name: str, column: str, values: np.ndarray, first_line: int) -> np.ndarray:
    bad = np.flatnonzero(~np.isfinite(values) | (values != np.round(values)))
    if len(bad):
        i = bad[0]
        raise RecordingError(
            f"{name} line {i + first_line}, column '{column}': '{float(values[i])!r}' is not an integer"
        )
    return values.astype(np.int64)


def check_header(name: str, schema: Schema, header: list[str]) -> None:
    if not header:
        raise RecordingError(f"{name}: empty file, expected a header line")
    if any(not h for h in header):
        raise RecordingError(f"{name} line 1: column {header.index('') + 1} has no name")
    if len(set(header)) != len(header):
        raise RecordingError(f"{name} line 1: a column appears twice")
    missing = [c.name for c in schema.columns if c.required and c.name not in header]
    if missing:
        raise RecordingError(f"{name} line 1: required column '{missing[0]}' is missing")
    if schema.alternatives and not any(all(a in header for a in alt) for alt in schema.alternatives):
        forms = " or ".join("(" + ",".join(a) + ")" for a in schema.alternatives)
        raise RecordingError(f"{name} line 1: needs the columns {forms}")


# -- validation ------------------------------------------------------------------------------------


def _fail_at(file: str, column: str, index: int, what: str) -> RecordingError:
    # Data row i sits on line i + 2 (line 1 is the header).
    return RecordingError(f"{file} line {index + 2}, column '{column}': {what}")


def validate(rec: Recording) -> None:
    """Check a recording as a whole; raise :class:`RecordingError` at the first violation."""
    for table in (rec.anchors, rec.ranges, rec.odometry, rec.ground_truth, rec.grid, rec.tags):
        if table is not None:
            check_rows(table)
    check_anchors(rec.anchors)
    if rec.cir is not None:
        check_cir_array(rec.cir, rec.meta)
    grid_ids = rec.grid.point_id if rec.grid is not None else None
    if rec.tags is not None:
        check_tags(rec.tags)
    check_ranges(
        rec.ranges, rec.anchors.anchor_id, rec.cir.shape if rec.cir is not None else None, grid_ids, tags=rec.tags
    )


def check_rows(table: Table, first_row: int = 0, previous_t: float | None = None) -> None:
    """Numbers finite, time never going backwards; rows counted from ``first_row`` (a chunk of a file,
    whose previous chunk ended at ``previous_t``)."""
    f = table.schema.file
    for name, values in table.columns.items():
        if values.dtype.kind == "f":
            bad = np.flatnonzero(~np.isfinite(values))
            if len(bad):
                raise _fail_at(f, name, first_row + bad[0], f"{values[bad[0]]} is not a finite number")
    tc = table.schema.time_column
    if tc and tc in table and len(table):
        t = table[tc] if previous_t is None else np.r_[previous_t, table[tc]]
        back = np.flatnonzero(np.diff(t) < 0)
        if len(back):
            i = back[0] + 1
            row = first_row + i - (previous_t is not None)
            raise _fail_at(f, tc, row, f"time goes backwards ({t[i]} after {t[i - 1]})")


def check_anchors(anchors: Table) -> None:
    if len(anchors) == 0:
        raise RecordingError("anchors.csv: no anchors")
    ids = anchors.anchor_id
    if len(np.unique(ids)) != len(ids):
        dup = ids[np.flatnonzero(np.diff(np.sort(ids)) == 0)[0]]
        raise RecordingError(f"anchors.csv, column 'anchor_id': anchor {dup} appears twice")


def check_tags(tags: Table) -> None:
    if len(tags) == 0:
        raise RecordingError("tags.csv: no tags")
    ids = tags.tag_id.tolist()
    if len(set(ids)) != len(ids):
        dup = next(t for t in ids if ids.count(t) > 1)
        raise RecordingError(f"tags.csv, column 'tag_id': tag '{dup}' appears twice")


def check_ranges(
    r: Table,
    anchor_ids: np.ndarray,
    cir_shape: tuple[int, int] | None = None,
    grid_ids: np.ndarray | None = None,
    first_row: int = 0,
    tags: Table | None = None,
) -> None:
    """What ranges.csv must satisfy given the anchors, the CIR array's shape, the grid and the tags
    (without tags.csv, a ``tag_id`` column is only a label)."""

    def fail(column: str, i: int, what: str) -> RecordingError:
        return _fail_at("ranges.csv", column, first_row + i, what)

    unknown = np.flatnonzero(~np.isin(r.anchor_id, anchor_ids))
    if len(unknown):
        i = unknown[0]
        raise fail("anchor_id", i, f"unknown anchor {r.anchor_id[i]} (not in anchors.csv)")
    negative = np.flatnonzero(r.range < 0)
    if len(negative):
        raise fail("range", negative[0], f"{r.range[negative[0]]} is negative")
    for flag in ("los", "dp_detected"):
        if flag in r:
            bad = np.flatnonzero(~np.isin(r[flag], (0, 1)))
            if len(bad):
                raise fail(flag, bad[0], f"{r[flag][bad[0]]} is not 0 or 1")
    if "channel" in r:
        bad = np.flatnonzero(~np.isin(r.channel, list(CHANNEL_NAMES)))
        if len(bad):
            raise fail("channel", bad[0], f"{r.channel[bad[0]]} is not 0, 1 or 2")
    if cir_shape is None:
        if "cir_row" in r and np.any(r.cir_row >= 0):
            raise RecordingError("ranges.csv has a 'cir_row' column but cir.npy is missing")
    else:
        if "cir_row" not in r:
            raise RecordingError("cir.npy is present but ranges.csv has no 'cir_row' column")
        bad = np.flatnonzero((r.cir_row < -1) | (r.cir_row >= cir_shape[0]))
        if len(bad):
            i = bad[0]
            raise fail("cir_row", i, f"{r.cir_row[i]} is outside cir.npy's {cir_shape[0]} rows")
        if "fp_index" in r:
            bad = np.flatnonzero((r.cir_row >= 0) & ((r.fp_index < 0) | (r.fp_index >= cir_shape[1])))
            if len(bad):
                i = bad[0]
                raise fail("fp_index", i, f"{r.fp_index[i]} is outside the CIR length {cir_shape[1]}")
    if tags is not None:
        if "tag_id" in r:
            bad = np.flatnonzero(~np.isin(r.tag_id, tags.tag_id))
            if len(bad):
                raise fail("tag_id", bad[0], f"unknown tag '{r.tag_id[bad[0]]}' (not in tags.csv)")
        elif len(tags) > 1:
            raise RecordingError(f"tags.csv lists {len(tags)} tags but ranges.csv has no 'tag_id' column")
    if "point_id" in r:
        if grid_ids is None:
            raise RecordingError("ranges.csv has a 'point_id' column but grid.csv is missing")
        bad = np.flatnonzero(~np.isin(r.point_id, grid_ids))
        if len(bad):
            raise fail("point_id", bad[0], f"grid point {r.point_id[bad[0]]} is not in grid.csv")


def check_cir_array(cir: np.ndarray, meta: dict, finite: bool = True) -> None:
    """cir.npy's shape and type (and, unless ``finite`` is False, that every value is finite)."""
    if cir.ndim != 2:
        raise RecordingError(f"cir.npy: expected a 2-D array (n, L) of CIR magnitudes, found shape {cir.shape}")
    if cir.dtype.kind != "f":
        raise RecordingError(f"cir.npy: expected float magnitudes, found dtype {cir.dtype}")
    expected_len = meta.get("cir_length")
    if expected_len is not None and cir.shape[1] != int(expected_len):
        raise RecordingError(f"cir.npy: CIR rows have length {cir.shape[1]}, meta.json says cir_length {expected_len}")
    if finite and not np.all(np.isfinite(cir)):
        row = int(np.flatnonzero(~np.all(np.isfinite(cir), axis=1))[0])
        raise RecordingError(f"cir.npy: row {row} holds a non-finite value")


# -- loading -----------------------------------------------------------------------------------------


def load_recording(path: str | os.PathLike) -> Recording:
    """Read and validate a recording directory."""
    files = RecordingFiles(path)
    rec = Recording(
        anchors=files.anchors,
        ranges=read_table(files.root / RANGES.file, RANGES),
        odometry=files._read(ODOMETRY),
        ground_truth=files._read(GROUND_TRUTH),
        grid=files.grid,
        cir=files.cir(),
        meta=files.meta,
        tags=files.tags,
    )
    validate(rec)
    return rec


class RecordingFiles:
    """A recording directory opened for streaming: meta, anchors and grid are read (they are small),
    the long tables are read chunk by chunk and checked as they come, and ``cir.npy`` is mapped."""

    def __init__(self, path: str | os.PathLike):
        root = Path(path)
        if not root.is_dir():
            raise RecordingError(f"{root}: not a directory (a recording is a directory holding meta.json, ...)")
        meta_path = root / "meta.json"
        if not meta_path.is_file():
            raise RecordingError(f"{root}: not a recording (meta.json is missing)")
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RecordingError(f"meta.json: not valid JSON ({e})") from None
        if not isinstance(meta, dict):
            raise RecordingError("meta.json: expected a JSON object")
        version = meta.pop("format_version", None)
        if version != FORMAT_VERSION:
            raise RecordingError(f"meta.json: format_version {version!r} is not supported (expected {FORMAT_VERSION})")
        for required in (ANCHORS, RANGES):
            if not (root / required.file).is_file():
                raise RecordingError(f"{root}: required file {required.file} is missing")
        self.root = root
        self.meta = meta
        self.anchors = read_anchors(root / ANCHORS.file)
        self.grid = self._read(GRID)
        if self.grid is not None:
            check_rows(self.grid)
        self.tags = read_tags(root / TAGS.file) if self.has(TAGS) else None

    def head(self) -> Recording:
        """The small part as a recording without ranges: anchors, grid and meta."""
        empty = Table(RANGES, {"t": np.zeros(0), "anchor_id": np.zeros(0, np.int64), "range": np.zeros(0)})
        return Recording(self.anchors, empty, grid=self.grid, meta=self.meta, tags=self.tags)

    def has(self, schema: Schema) -> bool:
        return (self.root / schema.file).is_file()

    def columns(self, schema: Schema) -> list[str]:
        """The column names in the header of one table's file ([] if it is absent)."""
        if not self.has(schema):
            return []
        return read_header(self.root / schema.file)

    def _read(self, schema: Schema) -> Table | None:
        return read_table(self.root / schema.file, schema) if self.has(schema) else None

    def cir(self, mmap: bool = False) -> np.ndarray | None:
        """The CIR array (memory-mapped if ``mmap``); its shape and type are checked here, its values
        by :func:`validate` when the whole recording is loaded."""
        if not (self.root / "cir.npy").is_file():
            return None
        try:
            cir = np.load(self.root / "cir.npy", allow_pickle=False, mmap_mode="r" if mmap else None)
        except (ValueError, OSError) as e:
            raise RecordingError(f"cir.npy: cannot be read ({e})") from None
        check_cir_array(cir, self.meta, finite=False)
        return cir

    def chunks(self, schema: Schema, chunk_rows: int) -> Iterator[Table]:
        """The rows of one long table, checked chunk by chunk (ranges against anchors, CIRs, grid)."""
        return self.checked(schema, iter_table(self.root / schema.file, schema, chunk_rows))

    def checked(self, schema: Schema, parts: Iterable[Table]) -> Iterator[Table]:
        """``parts`` of one long table, in file order, each checked as :meth:`chunks` checks them."""
        if schema is RANGES:
            cir = self.cir(mmap=True)
            cir_shape = cir.shape if cir is not None else None
            grid_ids = self.grid.point_id if self.grid is not None else None
        first, previous_t = 0, None
        for table in parts:
            check_rows(table, first, previous_t)
            if schema is RANGES:
                check_ranges(table, self.anchors.anchor_id, cir_shape, grid_ids, first, self.tags)
            if len(table):
                first += len(table)
                previous_t = float(table.t[-1])
            yield table


def make_table(schema: Schema, **columns: np.ndarray) -> Table:
    """Build a table in code, e.g. ``make_table(RANGES, t=t, anchor_id=ids, range=r)``."""
    return Table(schema, columns)
