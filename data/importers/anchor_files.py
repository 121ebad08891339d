"""Anchors from a user's file - CSV, YAML or JSON - named by keys of the import map."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.importers.cells import id_text
from data.importers.csvtext import read_csv
from data.recording import ANCHORS, Table, check_anchors, make_table

ANCHOR_KEYS = {"file", "path", "anchor_id", "id_pattern", "position", "x", "y", "z", "length_unit"}
KEY = "{key}"  # anchor_id = "{key}": the id is the mapping's key (anchor_1: {x: ..})


def read_anchor_file(src: Path, spec: dict, where: str, length: float) -> Table:
    """The anchors of ``spec`` (the map's ``[anchors]`` table, or just its file) in metres."""
    unknown = set(spec) - ANCHOR_KEYS
    if unknown:
        raise RecordingError(f"{where}: unknown key '{sorted(unknown)[0]}' (known: {', '.join(sorted(ANCHOR_KEYS))})")
    if "file" not in spec:
        raise RecordingError(f"{where}: missing key 'file'")
    path = src / spec["file"]
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml", ".json"):
        ids, xyz = _from_document(path, spec, where)
    else:
        ids, xyz = _from_csv(path, spec, where)
    pattern = re.compile(spec["id_pattern"]) if "id_pattern" in spec else None
    anchor_ids = np.array([_anchor_id(v, pattern, path.name, where) for v in ids], np.int64)
    table = make_table(ANCHORS, anchor_id=anchor_ids, x=xyz[:, 0] * length, y=xyz[:, 1] * length, z=xyz[:, 2] * length)
    try:
        check_anchors(table)
    except RecordingError as e:
        raise RecordingError(f"{path.name}: {str(e).split(': ', 1)[-1]}") from None
    return table


def _from_csv(path: Path, spec: dict, where: str) -> tuple[list, np.ndarray]:
    text = read_csv(path)
    id_column = spec.get("anchor_id", "anchor_id")
    if id_column not in text.head:
        raise RecordingError(f"{path.name} line 1: no column '{id_column}' (set {where} anchor_id)")
    ids = text.text(id_column)
    xyz = np.column_stack([text.column(spec.get(c, c)) for c in "xyz"])
    return ids.tolist(), xyz


def _from_document(path: Path, spec: dict, where: str) -> tuple[list, np.ndarray]:
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    doc = _load_document(path)
    node = doc
    for part in _parts(spec.get("path", "")):
        node = _step(node, part)
        if node is None:
            raise RecordingError(f"{path.name}: no '{spec['path']}' in it ({where} path)")
    if isinstance(node, dict):
        records = list(node.items())
        default_id = KEY
    elif isinstance(node, list):
        records = [(None, r) for r in node]
        default_id = "anchor_id"
    else:
        raise RecordingError(f"{path.name}: the anchors are neither a list nor a mapping (set {where} path)")
    if not records:
        raise RecordingError(f"{path.name}: no anchors")
    id_key = spec.get("anchor_id", default_id)
    ids, xyz = [], []
    for k, (key, record) in enumerate(records):
        label = f"{path.name}: anchor {key if key is not None else k + 1}"
        if id_key == KEY:
            if key is None:
                raise RecordingError(f"{path.name}: a list has no keys: set {where} anchor_id to the id's key")
            ids.append(key)
        else:
            value = _lookup(record, id_key)
            if value is None:
                raise RecordingError(f"{label}: no key '{id_key}' ({where} anchor_id)")
            ids.append(value)
        xyz.append(_position(record, spec, label, where))
    return ids, np.array(xyz, float)


def _load_document(path: Path):
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise RecordingError(f"{path.name}: not valid JSON ({e})") from None
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise RecordingError(f"{path.name}: not valid YAML ({' '.join(str(e).split())})") from None


def _position(record, spec: dict, label: str, where: str) -> list[float]:
    named = any(c in spec for c in "xyz")
    if not named and isinstance(record, dict) and "position" in record and not all(c in record for c in "xyz"):
        spec = {**spec, "position": "position"}  # the usual key, unless x, y, z are named or there
    if "position" in spec or isinstance(record, list):
        value = record if "position" not in spec else _lookup(record, spec["position"])
        if not isinstance(value, list | tuple) or len(value) != 3:
            raise RecordingError(f"{label}: position is not [x, y, z] ({where} position)")
        return [_number(v, label, "position") for v in value]
    out = []
    for c in "xyz":
        value = _lookup(record, spec.get(c, c))
        if value is None:
            raise RecordingError(f"{label}: no key '{spec.get(c, c)}' ({where} {c}, or position = KEY of [x, y, z])")
        out.append(_number(value, label, spec.get(c, c)))
    return out


def _number(value, label: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise RecordingError(f"{label}, key '{key}': {value!r} is not a number")
    try:
        f = float(value)
    except ValueError:
        raise RecordingError(f"{label}, key '{key}': '{value}' is not a number") from None
    if not np.isfinite(f):
        raise RecordingError(f"{label}, key '{key}': {value} is not finite")
    return f


def _parts(path: str) -> list[str]:
    return [p for p in str(path).split(".") if p]


def _step(node, part: str):
    if isinstance(node, dict):
        return node.get(part, node.get(int(part)) if part.isdigit() else None)
    if isinstance(node, list) and part.isdigit() and int(part) < len(node):
        return node[int(part)]
    return None


def _lookup(record, key: str):
    """``record``'s value at ``key``, dots walking into nested mappings and lists ("pose.position.x")."""
    node = record
    for part in _parts(key):
        node = _step(node, part)
        if node is None:
            return None
    return node


def _anchor_id(value, pattern: re.Pattern | None, file: str, where: str) -> int:
    text = id_text(str(value), pattern)
    if text is None:
        raise RecordingError(
            f"{file}: anchor id '{str(value).strip()}' does not match {where} id_pattern '{pattern.pattern}'"
        )
    if isinstance(value, int) and not isinstance(value, bool) and pattern is None:
        return value
    try:
        return int(text)
    except ValueError:
        hint = "" if pattern is not None else f": set {where} id_pattern (e.g. 'anchor_(\\d+)')"
        raise RecordingError(f"{file}: anchor id '{text}' is not an integer{hint}") from None
