"""Your own CSV logs, read by an import map (TOML). Files are relative to SRC, the folder that holds them.

Top level:
  anchors = "anchors.csv"        the anchors' file (anchor_id,x,y,z) - or an [anchors] table, below
  tag_height = 0.3               [m], into meta.json (where the ground truth has no z)
  tags = "tags.csv"              several tags on the robot: tag_id,x,y,z in the body frame [m]
  length_unit = "mm"             m, cm or mm: every file's lengths unless its table sets its own
  timezone = "UTC"               date-time stamps without a zone are in it: UTC (the default),
                                 an offset ("+02:00") or a name ("Europe/Rome")

[anchors]                        (instead of anchors = "...")
  file = "anchors.yaml"          .csv, .yaml/.yml or .json (told by the ending)
  path = "uwb.anchors"           YAML/JSON: where the anchors are, keys joined by dots (default: all)
  anchor_id = "id"               the key (or CSV column) of the id; "{key}" where the anchors are a
                                 mapping keyed by their id (the default for a mapping)
  id_pattern = 'anchor_(\\d+)'    ids written as text ("anchor_3"): the first group is the id
  position = "pos"               a key holding [x, y, z] (default: "position", where there is
                                 one); or x = "x", y = "y", z = "z" (the defaults; dots walk into
                                 nested keys: x = "pose.x")
  length_unit = "m"

[ranges]
  file = "uwb.csv"               a file, a glob ("anchor_*.csv") or a list of files, merged in time
  file_pattern = 'anchor_(?P<anchor_id>\\d+)'
                                 values taken from each file's name: named groups anchor_id, tag_id
  t = "stamp"                    the time column; or t = ["sec", "nsec"]: whole seconds + nanoseconds
  time_unit = "ns"               s (the default), ms, us, ns, or "datetime": ISO 8601 text such as
                                 "2024-06-09 19:39:13.438740" (told without this key, too)
  epoch = "first"                t = 0 at the first stamp of any stream (the default), or a number
                                 in time_unit, or a date-time: the same for every stream that sets it
  anchor_id = "anchor"           the anchor's column (or from file_pattern, or from wide)
  id_pattern = 'A(\\d+)'          anchor ids written as text in that column: the first group
  range = "dist_mm"              the range's column
  wide = 'd_(?P<anchor_id>\\d+)(_(?P<tag_id>\\w+))?'
                                 instead of anchor_id/range: one column per anchor (and tag), whose
                                 names the pattern matches; an empty or nan cell is no range
  tag_id = "tag"                 which tag ranged (tags.csv lists several), or file_pattern's tag_id
  rx_power = "rssi"              the received level [dBm]
  fp_power = "fp_rssi"           the first path's level [dBm]
  los = "is_los"                 1 where in line of sight, else 0: numbers or words (true/false,
                                 yes/no, on/off, in any case)
  dp_detected = "direct"         1 where the direct path was the one detected (numbers or words)
  true_range = "gt_dist"         [length_unit]
  cir = 'cir_(\\d+)'              the CIR: the columns the pattern matches, in the group's order (or
                                 one column, each cell all samples: "0.1 0.3 ..."); a row whose
                                 cells are empty has none
  fp_index = "fp_idx"            the first path's index in that CIR [samples]
  length_unit = "mm"

[odometry]                       file, t, time_unit, epoch as above, and
  v = "speed"                    [length_unit/s], with omega [angle_unit/s] ...
  omega = "yaw_rate"
  v_right = "v_r"                ... or the wheels' speeds [length_unit/s] and their distance
  v_left = "v_l"                 [length_unit]
  wheel_base = "track"
  var_v = "var_speed"            optional variances: of v [(length_unit/s)^2], of omega ...
  var_omega = "var_yaw_rate"
  var_right = "var_r"            ... or of the wheels' speeds
  var_left = "var_l"
  angle_unit = "rad"             rad or deg
  length_unit = "m"

[ground_truth]                   file, t, time_unit, epoch as above, and
  x = "x"                        x, y and optionally z [length_unit]
  yaw = "heading"                optional [angle_unit]
  angle_unit = "deg"
  length_unit = "mm"

[invalid]
  drop = true                    drop the rows that break the format (a cell that is no number, NaN,
                                 a negative range, an unknown anchor) and count them in meta.json
                                 and on stdout; without it the first such cell is an error

Every other column of the ranges' files is kept, as text, in ranges.csv (a quality flag). Each
stream is ordered by time. Errors name the user's file, line and column; after the import, streams
that never meet in time, rates outside 0.1 Hz..100 kHz, durations over 30 days, ranges orders of
magnitude off the anchors' spread (or off the ground truth's distances) and a ground truth far
outside the anchors are refused, each naming the key to fix.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.importers.anchor_files import read_anchor_file
from data.importers.cells import Cells
from data.importers.csvtext import CsvText, read_csv
from data.importers.sanity import check_imported
from data.importers.stamps import DATETIME, TIME_UNITS, epoch_ns, looks_like_datetime, read_stamps, zone
from data.recording import GROUND_TRUTH, ODOMETRY, RANGES, Recording, Table, make_table, read_tags
from data.tomlfile import read_toml

LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180}
TOP_KEYS = {"anchors", "tags", "tag_height", "length_unit", "timezone", "ranges", "odometry", "ground_truth", "invalid"}
OPTIONS = {"file", "file_pattern", "t", "time_unit", "epoch", "length_unit"}
SETTINGS = OPTIONS | {"id_pattern", "wide", "cir", "angle_unit"}  # keys that name no column (t is read apart)
NAME_FIELDS = {"anchor_id", "tag_id"}  # what file_pattern and wide may take from a name


@dataclass(frozen=True)
class Stream:
    """One stream's fields by kind: each is a column the map names (or a name's group)."""

    schema: object
    required: tuple[str, ...]
    lengths: tuple[str, ...] = ()
    squared_lengths: tuple[str, ...] = ()
    angles: tuple[str, ...] = ()
    squared_angles: tuple[str, ...] = ()
    numbers: tuple[str, ...] = ()
    booleans: tuple[str, ...] = ()
    options: tuple[str, ...] = ()

    @property
    def fields(self) -> tuple[str, ...]:
        kinds = (self.lengths, self.squared_lengths, self.angles, self.squared_angles, self.numbers, self.booleans)
        return tuple(f for k in kinds for f in k)


STREAMS = {
    "ranges": Stream(
        RANGES,
        ("anchor_id", "range"),
        lengths=("range", "true_range"),
        numbers=("rx_power", "fp_power", "fp_index"),
        booleans=("los", "dp_detected"),
        options=("anchor_id", "tag_id", "id_pattern", "wide", "cir"),
    ),
    "odometry": Stream(
        ODOMETRY,
        (),
        lengths=("v", "v_right", "v_left", "wheel_base"),
        squared_lengths=("var_v", "var_right", "var_left"),
        angles=("omega",),
        squared_angles=("var_omega",),
        options=("angle_unit",),
    ),
    "ground_truth": Stream(GROUND_TRUTH, ("x", "y"), lengths=("x", "y", "z"), angles=("yaw",), options=("angle_unit",)),
}


def import_csv(src: str | Path, map: str | Path) -> Recording:  # noqa: A002 - the user's word for it
    """Read the CSV files in ``src`` into a :class:`Recording` by the import map ``map`` (see the module)."""
    src, map_path = Path(src), Path(map)
    name = map_path.name
    doc = read_toml(map_path, "import map", TOP_KEYS, RecordingError)
    if "anchors" not in doc or "ranges" not in doc:
        raise RecordingError(f"{name}: needs 'anchors' and a [ranges] table")
    drop = _drop(doc, name)
    tz = zone(str(doc.get("timezone", "UTC")), f"{name} timezone")
    length = doc.get("length_unit", "m")  # each table's own, unless it sets one
    _unit(length, LENGTH_UNITS, f"{name} length_unit")
    spec = doc["anchors"] if isinstance(doc["anchors"], dict) else {"file": doc["anchors"]}
    where = f"{name} [anchors]"
    anchors = read_anchor_file(src, spec, where, _unit(spec.get("length_unit", length), LENGTH_UNITS, where))
    read = {
        kind: _read_stream(src, kind, doc[kind], f"{name} [{kind}]", drop, tz, length)
        for kind in STREAMS
        if kind in doc
    }
    anchor_file = Path(spec["file"]).name
    _reject_ranges(read["ranges"], anchors.anchor_id, anchor_file)
    for r in read.values():
        r.cells.raise_first()
    kept = [r.stamps()[r.cells.keep()] for r in read.values()]
    first = min((int(k.min()) for k in kept if len(k)), default=0)
    tables = {kind: r.table(first) for kind, r in read.items()}
    meta: dict = {"source": "csv", "units": {"t": "s", "position": "m", "range": "m"}}
    if "tag_height" in doc:
        meta["tag_height"] = float(doc["tag_height"])
    notes = [n for r in read.values() for n in r.notes()]
    dropped = {kind: dict(r.cells.dropped) for kind, r in read.items() if r.cells.dropped}
    if dropped:
        meta["dropped_rows"] = dropped
    if notes:
        meta["import_notes"] = notes
    ranges = tables["ranges"]
    if not len(ranges):
        raise RecordingError(f"{name} [ranges]: no range rows left to import")
    rec = Recording(
        anchors=anchors,
        ranges=ranges,
        odometry=tables.get("odometry"),
        ground_truth=tables.get("ground_truth"),
        meta=meta,
        cir=read["ranges"].cir(),
        tags=read_tags(src / doc["tags"]) if "tags" in doc else None,
    )
    check_imported(rec, lambda stream, key: f"{name} [{stream}] {key}")
    return rec


def _drop(doc: dict, name: str) -> bool:
    invalid = doc.get("invalid", {})
    if not isinstance(invalid, dict) or set(invalid) - {"drop"}:
        raise RecordingError(f"{name} [invalid]: only 'drop = true' or 'drop = false'")
    value = invalid.get("drop", False)
    if not isinstance(value, bool):
        raise RecordingError(f"{name} [invalid] drop: {value!r} is not true or false")
    return value


def _unit(value: object, units: dict, where: str) -> float:
    if value not in units:
        raise RecordingError(f"{where}: '{value}' (known: {', '.join(units)})")
    return units[value]


class ReadStream:
    """One stream's files read as cells, its fields parsed, its rows not yet in time order."""

    def __init__(self, kind: str, cells: Cells, spec: dict, where: str, unit: str, tz, length: float):
        self.kind, self.cells, self.spec, self.where, self.tz = kind, cells, spec, where, tz
        self.stream = STREAMS[kind]
        fields = spec["t"] if isinstance(spec["t"], list) else [spec["t"]]
        self._stamps = read_stamps(cells, ["t"] if len(fields) == 1 else ["t_sec", "t_nsec"], unit, tz,
                                   f"{where} time_unit")  # fmt: skip
        self.epoch = epoch_ns(spec.get("epoch", "first"), unit, tz, f"{where} epoch")
        angle = _unit(spec.get("angle_unit", "rad"), ANGLE_UNITS, f"{where} angle_unit")
        scale = {f: length for f in self.stream.lengths} | {f: length**2 for f in self.stream.squared_lengths}
        scale |= {f: angle for f in self.stream.angles} | {f: angle**2 for f in self.stream.squared_angles}
        self.values: dict[str, np.ndarray] = {}
        for f in self.stream.fields:
            if f in cells:
                if f in self.stream.booleans:
                    self.values[f] = cells.booleans(f)
                elif f == "fp_index" and "cir" in spec:
                    continue  # read with the CIR: only rows that have one
                else:
                    self.values[f] = cells.numbers(f) * scale.get(f, 1.0)
        if "anchor_id" in cells:
            self.values["anchor_id"] = cells.integers("anchor_id", spec.get("id_pattern"), f"{where} id_pattern")
        self._cir_rows: np.ndarray | None = None
        if "cir" in spec:
            self._read_cir()

    def stamps(self) -> np.ndarray:
        return self._stamps.ns

    def notes(self) -> list[str]:
        if self._stamps.assumed_zone:
            return [
                f"{self.where}: date-time stamps without a zone, read in {self.tz} (the map's timezone, UTC by default)"
            ]
        return []

    def _read_cir(self) -> None:
        """The CIR columns: rows whose cells are all empty have none; the others all their samples."""
        cells = self.cells
        samples = [f for f in cells.cells if f.startswith("cir:")]
        if len(samples) == 1:  # one column: every sample in one cell
            f = samples[0]
            split = [[s for s in re.split(r"[\s,;\[\]]+", c) if s] for c in cells.cells[f].tolist()]
            has = np.array([len(s) > 0 for s in split], bool)
            width = max((len(s) for s in split), default=0)
            cells.reject(has & np.array([len(s) != width for s in split], bool), f, "CIR of another length",
                         lambda i: f"a CIR of {len(split[i])} samples, not {width}")  # fmt: skip
            for j in range(width):  # each sample a field of its own, named after the one column
                cells.cells[f"{f}#{j}"] = np.array([s[j] if len(s) == width else "0" for s in split])
                cells.column[f"{f}#{j}"] = cells.column[f]
            samples = [f"{f}#{j}" for j in range(width)]
        else:
            filled = np.column_stack([np.char.strip(cells.cells[f]).astype(str) != "" for f in samples])
            has = filled.all(axis=1)
            cells.reject(filled.any(axis=1) & ~has, samples[0], "CIR with empty samples",
                         lambda i: "some of the row's CIR cells are empty, not all")  # fmt: skip
        matrix = np.zeros((len(cells), len(samples)))
        for j, f in enumerate(samples):
            matrix[:, j] = cells.numbers(f, has)
        self._cir_rows, self._cir_matrix = has, matrix
        if "fp_index" in cells:
            self.values["fp_index"] = cells.numbers("fp_index", has)

    def _rows(self) -> np.ndarray:
        """The rows that did not break the format, in time order (a stable sort: ties keep the files')."""
        kept = np.flatnonzero(self.cells.keep())
        return kept[np.argsort(self._stamps.ns[kept], kind="stable")]

    def cir(self) -> np.ndarray | None:
        """The CIRs of the table's rows that have one, in its order (cir.npy); None without any."""
        if self._cir_rows is None:
            return None
        rows = self._rows()
        has = self._cir_rows[rows]
        return self._cir_matrix[rows[has]].astype(np.float32) if has.any() else None

    def table(self, first: int) -> Table:
        rows = self._rows()
        zero = first if self.epoch is None else self.epoch
        t = (self._stamps.ns[rows] - zero) / 1e9
        cols = {f: v[rows] for f, v in self.values.items()}
        labels = {}
        if "tag_id" in self.cells:
            labels["tag_id"] = np.char.strip(self.cells.cells["tag_id"][rows]).astype(str)
        if self._cir_rows is not None:
            has = self._cir_rows[rows]
            if has.any():
                cir_row = np.full(len(t), -1, np.int64)
                cir_row[has] = np.arange(int(has.sum()))
                cols["cir_row"] = cir_row
            else:
                cols.pop("fp_index", None)
        extra = {k[len("extra:") :]: v[rows] for k, v in self.cells.cells.items() if k.startswith("extra:")}
        # A column under a name the format knows as a label (tag_id) is that column, not an extra one.
        schema = self.stream.schema
        labels |= {h: extra.pop(h) for h in list(extra) if (c := schema.column(h)) is not None and c.dtype is str}
        self._check_fields(cols)
        return Table(self.stream.schema, make_table(self.stream.schema, t=t, **cols, **labels).columns, extra)

    def _check_fields(self, cols: dict) -> None:
        forms = self.stream.schema.alternatives  # (odometry's two)
        if forms and not any(all(f in cols for f in form) for form in forms):
            raise RecordingError(f"{self.where}: needs " + ", or ".join(" and ".join(form) for form in forms))


def _reject_ranges(read: ReadStream, anchor_ids: np.ndarray, anchor_file: str) -> None:
    cells, values = read.cells, read.values
    if "range" in values:
        r = values["range"]
        cells.reject(r < 0, "range", "negative range", lambda i: f"{cells.cells['range'][i]} is negative")
    if "anchor_id" in values:
        ids = values["anchor_id"]
        unknown = ~np.isin(ids, anchor_ids)
        say = lambda i: f"unknown anchor {ids[i]} (not in {anchor_file})"  # noqa: E731
        cells.reject(unknown, "anchor_id", "unknown anchor", say)


# -- reading the files --------------------------------------------------------------------------------


def _read_stream(src: Path, kind: str, spec: dict, where: str, drop: bool, tz, length: str) -> ReadStream:
    stream = STREAMS[kind]
    if not isinstance(spec, dict):
        raise RecordingError(f"{where}: a table of keys, not {spec!r}")
    known = OPTIONS | set(stream.fields) | set(stream.options)
    unknown = set(spec) - known
    if unknown:
        raise RecordingError(f"{where}: unknown key '{sorted(unknown)[0]}' (known: {', '.join(sorted(known))})")
    for key in ("file", "t"):
        if key not in spec:
            raise RecordingError(f"{where}: missing key '{key}'" + (" (the time column)" if key == "t" else ""))
    t = spec["t"]
    if not (isinstance(t, str) or (isinstance(t, list) and len(t) == 2 and all(isinstance(c, str) for c in t))):
        raise RecordingError(f'{where} t: a column, or ["seconds column", "nanoseconds column"]')
    texts = [read_csv(p) for p in _files(src, spec["file"], where)]
    pattern = _file_pattern(spec, where)
    named = [_name_fields(text, pattern, where) for text in texts]
    wide = re.compile(spec["wide"]) if "wide" in spec else None
    given = set(named[0]) | (set(wide.groupindex) if wide else set())
    for f in stream.required:
        if f not in spec and f not in given and not (f == "range" and wide):
            raise RecordingError(f"{where}: missing key '{f}' (the column that holds it)")
    if "cir" in spec and wide:
        raise RecordingError(f"{where}: cir needs one range a row, and wide gives several")
    parts = [_cells_of(text, spec, names, wide, where) for text, names in zip(texts, named, strict=True)]
    cells = _merge(parts, [text.path.name for text in texts], drop)
    unit = spec.get("time_unit")
    if unit is None:
        first = cells.cells["t"][0] if len(cells) and isinstance(t, str) else ""
        unit = DATETIME if first and looks_like_datetime(first) else "s"
    elif unit not in TIME_UNITS:
        raise RecordingError(f"{where} time_unit: '{unit}' (known: {', '.join(TIME_UNITS)})")
    if isinstance(t, list) and unit != "s" and "time_unit" in spec:
        raise RecordingError(f"{where} time_unit: t = [seconds, nanoseconds] has its units; leave time_unit out")
    table_length = _unit(spec.get("length_unit", length), LENGTH_UNITS, f"{where} length_unit")
    return ReadStream(kind, cells, spec, where, unit, tz, table_length)


def _files(src: Path, file: object, where: str) -> list[Path]:
    names = file if isinstance(file, list) else [file]
    if not names or not all(isinstance(n, str) for n in names):
        raise RecordingError(f"{where} file: a file name, a glob or a list of file names")
    out: list[Path] = []
    for n in names:
        if any(c in n for c in "*?["):
            found = sorted(p for p in src.glob(n) if p.is_file())
            if not found:
                raise RecordingError(f"{where} file: no file in {src} matches '{n}'")
            out += found
        else:
            out.append(src / n)
    return out


def _file_pattern(spec: dict, where: str) -> re.Pattern | None:
    if "file_pattern" not in spec:
        return None
    try:
        rx = re.compile(spec["file_pattern"])
    except (re.error, TypeError) as e:
        raise RecordingError(f"{where} file_pattern: not a regular expression ({e})") from None
    odd = set(rx.groupindex) - NAME_FIELDS
    if odd or not rx.groupindex:
        raise RecordingError(f"{where} file_pattern: name its groups anchor_id or tag_id, as (?P<anchor_id>\\d+)")
    return rx


def _name_fields(text: CsvText, rx: re.Pattern | None, where: str) -> dict[str, str]:
    if rx is None:
        return {}
    m = rx.search(text.path.name)
    if m is None:
        raise RecordingError(f"{text.path.name}: its name does not match {where} file_pattern '{rx.pattern}'")
    return {k: v for k, v in m.groupdict().items() if v is not None}


def _cells_of(text: CsvText, spec: dict, named: dict, wide: re.Pattern | None, where: str) -> tuple:
    """(cells by field, the user's column of each field, each row's line) of one file."""
    stream_fields = set(spec) - SETTINGS
    columns: dict[str, str] = {}
    t = spec["t"]
    for f, c in (("t", t),) if isinstance(t, str) else (("t_sec", t[0]), ("t_nsec", t[1])):
        columns[f] = c
    for f in sorted(stream_fields):
        if not isinstance(spec[f], str):
            raise RecordingError(f"{where} {f}: a column name, not {spec[f]!r}")
        columns[f] = spec[f]
    cir_columns = _cir_columns(text, spec, where) if "cir" in spec else []
    used = set(columns.values()) | set(cir_columns)
    cells = {f: text.text(c) for f, c in columns.items()}
    for c in cir_columns:
        cells[f"cir:{c}"] = text.text(c)
        columns[f"cir:{c}"] = c
    n = len(text.rows)
    lines = np.asarray(text.lines, np.int64)
    if wide is None:
        for f, v in named.items():
            cells[f] = np.full(n, v)
            columns[f] = f"{text.path.name} (its name)"
        extra = [h for h in text.head if h not in used] if "range" in columns else []
        cells |= {f"extra:{h}": text.text(h) for h in extra}
        return cells, columns, lines
    matched = [(h, m.groupdict()) for h in text.head if (m := wide.fullmatch(h))]
    if not matched:
        raise RecordingError(f"{text.path.name} line 1: no column matches {where} wide '{wide.pattern}'")
    grid = np.column_stack([text.text(h) for h, _ in matched])
    lowered = np.char.lower(np.char.strip(grid)).astype(str)
    row, col = np.nonzero((lowered != "") & (lowered != "nan"))  # row-major: each row's ranges in column order
    out = {f: v[row] for f, v in cells.items()}
    out["range"] = grid[row, col]
    for f in NAME_FIELDS:
        values = [g.get(f) or named.get(f) for _, g in matched]
        if any(v is not None for v in values):
            out[f] = np.array([v or "" for v in values])[col]
    for f, v in named.items():
        out.setdefault(f, np.full(len(row), v))
    column_names = np.array([h for h, _ in matched])
    columns |= {"range": "(the anchor's column)", "anchor_id": "(the anchor's column)"}
    out["_wide_column"] = column_names[col]
    for h in text.head:
        if h not in used and h not in column_names:
            out[f"extra:{h}"] = text.text(h)[row]
    return out, columns, lines[row]


def _cir_columns(text: CsvText, spec: dict, where: str) -> list[str]:
    try:
        rx = re.compile(spec["cir"])
    except (re.error, TypeError) as e:
        raise RecordingError(f"{where} cir: not a regular expression ({e})") from None
    matched = [(h, m) for h in text.head if (m := rx.fullmatch(h))]
    if not matched:
        raise RecordingError(f"{text.path.name} line 1: no column matches {where} cir '{rx.pattern}'")
    if rx.groups:
        try:
            matched.sort(key=lambda hm: int(hm[1].group(1)))
        except ValueError:
            raise RecordingError(f"{where} cir: its first group must be the sample's number, as 'cir_(\\d+)'") from None
    return [h for h, _ in matched]


def _merge(parts: list[tuple], files: list[str], drop: bool) -> Cells:
    """One stream's cells from its files (columns in the first file's order; a column that one file
    lacks is empty there)."""
    fields: list[str] = []
    for cells, _, _ in parts:
        fields += [f for f in cells if f not in fields]
    merged = {}
    for f in fields:
        merged[f] = np.concatenate([c[f] if f in c else np.full(len(lines), "") for c, _, lines in parts]).astype(str)
    columns = {}
    for _, cols, _ in parts:
        columns.update({f: c for f, c in cols.items() if f not in columns})
    file_of = np.concatenate([np.full(len(lines), k, np.int64) for k, (_, _, lines) in enumerate(parts)])
    line = np.concatenate([lines for _, _, lines in parts])
    wide_column = merged.pop("_wide_column", None)
    cells = Cells(files, file_of, line, merged, columns, drop)
    if wide_column is not None:  # a wide file's range (and anchor) come from the row's column
        cells.row_columns = {"range": wide_column, "anchor_id": wide_column}
    return cells
