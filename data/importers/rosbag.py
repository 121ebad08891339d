"""ROS 1 and ROS 2 bags (``.bag``; a ROS 2 bag directory of ``.db3`` or ``.mcap``) through ``rosbags``.

A map (TOML) says where things are; every path is relative to the map file::

    anchors = "anchors.csv"          # anchor_id,x,y,z [m]
    tag_height = 0.3                 # optional, into meta.json
    range_variance = 0.0025          # optional [m^2]

    [ranges]
    topic = "/uwb/range"
    anchor_id = "anchor_id"          # field paths in the message, dotted
    range = "range"
    rx_power = "rssi"                # optional; fp_power too
    scale = 1.0                      # range unit in metres (0.001 for mm)
    stamp = "header.stamp"           # optional: default header.stamp if the message has one, else the bag's time

    [odometry]                       # optional; nav_msgs/Odometry gives v and omega from its twist,
    topic = "/odom"                  # other types name fields: v, omega or v_right, v_left, wheel_base

    [ground_truth]                   # optional: PoseStamped, TransformStamped or Odometry
    topic = "/mocap/pose"

    [[types]]                        # message definitions the bag does not carry
    name = "uwb_msgs/msg/Range"
    file = "Range.msg"               # or: text = "..."

Time is seconds since the first stamp of any stream (its Unix nanoseconds in ``meta.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.recording import GROUND_TRUTH, ODOMETRY, RANGES, Recording, make_table, read_anchors
from data.tomlfile import read_toml

MAP_KEYS = {"anchors", "tag_height", "range_variance", "ranges", "odometry", "ground_truth", "types"}


def _pose_of(kind: str) -> Callable[[object], tuple[object, object]]:
    """(position, orientation) of a ground-truth message, by its type."""
    return {
        "geometry_msgs/msg/PoseStamped": lambda m: (m.pose.position, m.pose.orientation),
        "geometry_msgs/msg/TransformStamped": lambda m: (m.transform.translation, m.transform.rotation),
        "nav_msgs/msg/Odometry": lambda m: (m.pose.pose.position, m.pose.pose.orientation),
    }[kind]


def _field(msg: object, path: str, where: str):
    value = msg
    for part in path.split("."):
        if not hasattr(value, part):
            raise RecordingError(f"{where}: the message has no field '{path}'")
        value = getattr(value, part)
    return value


def _stamp_ns(msg: object, path: str | None, bag_ns: int, where: str) -> int:
    if path is None:
        if not hasattr(msg, "header"):
            return bag_ns
        path = "header.stamp"
    s = _field(msg, path, where)
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _read_map(path: Path) -> dict:
    doc = read_toml(path, "import map", MAP_KEYS, RecordingError)
    for k in ("anchors", "ranges"):
        if k not in doc:
            raise RecordingError(f"{path.name}: missing key '{k}'")
    if "topic" not in doc["ranges"] or "range" not in doc["ranges"] or "anchor_id" not in doc["ranges"]:
        raise RecordingError(f"{path.name}: [ranges] needs topic, anchor_id and range")
    return doc


def _typestore(doc: dict, root: Path, name: str):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.LATEST)
    for i, t in enumerate(doc.get("types", [])):
        if "name" not in t or ("file" not in t and "text" not in t):
            raise RecordingError(f"{name}: types[{i}] needs name and file (or text)")
        text = t["text"] if "text" in t else (root / t["file"]).read_text()
        try:
            store.register(get_types_from_msg(text, t["name"]))
        except Exception as e:  # rosbags' parser errors carry no common base class
            raise RecordingError(f"{name}: types[{i}] ({t['name']}): {e}") from None
    return store


def import_rosbag(src: str | Path, map: str | Path) -> Recording:  # noqa: A002 - the user's word for it
    """Read a bag (ROS 1 file or ROS 2 directory) into a :class:`Recording` by the import map ``map``."""
    from rosbags.highlevel import AnyReader

    src, map_path = Path(src), Path(map)
    doc = _read_map(map_path)
    store = _typestore(doc, map_path.parent, map_path.name)
    streams = {k: doc[k] for k in ("ranges", "odometry", "ground_truth") if k in doc}
    rows: dict[str, list] = {k: [] for k in streams}
    if not src.exists():
        raise RecordingError(f"{src}: no such bag")
    with AnyReader([src], default_typestore=store) as reader:
        topics = {c.topic for c in reader.connections}
        for k, spec in streams.items():
            if spec.get("topic") not in topics:
                raise RecordingError(f"{map_path.name}: [{k}] topic '{spec.get('topic')}' is not in the bag")
        wanted = [c for c in reader.connections if c.topic in {s["topic"] for s in streams.values()}]
        for con, bag_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, con.msgtype)
            for k, spec in streams.items():
                if spec["topic"] == con.topic:
                    where = f"{map_path.name} [{k}]"
                    rows[k].append(
                        _row(k, spec, con.msgtype, msg, _stamp_ns(msg, spec.get("stamp"), bag_ns, where), where)
                    )
    if not rows["ranges"]:
        raise RecordingError(f"{src}: no messages on the ranges topic '{streams['ranges']['topic']}'")
    t0 = min(r[0] for rs in rows.values() for r in rs)
    tables = {k: _table(k, streams[k], sorted(rs, key=lambda r: r[0]), t0) for k, rs in rows.items() if rs}
    meta = {
        "source": "rosbag",
        "bag": src.name,
        "t0_unix_ns": int(t0),
        "units": {"t": "s", "position": "m", "range": "m"},
    }
    for k in ("tag_height", "range_variance"):
        if k in doc:
            meta[k] = float(doc[k])
    return Recording(
        anchors=read_anchors(map_path.parent / doc["anchors"]),
        ranges=tables["ranges"],
        odometry=tables.get("odometry"),
        ground_truth=tables.get("ground_truth"),
        meta=meta,
    )


def _row(kind: str, spec: dict, msgtype: str, msg: object, ns: int, where: str) -> tuple:
    if kind == "ranges":
        fields = [f for f in ("rx_power", "fp_power") if f in spec]
        return (
            ns,
            _field(msg, spec["anchor_id"], where),
            _field(msg, spec["range"], where),
            *(_field(msg, spec[f], where) for f in fields),
        )
    if kind == "odometry":
        if msgtype == "nav_msgs/msg/Odometry" and not ({"v", "omega", "v_right"} & set(spec)):
            return (ns, msg.twist.twist.linear.x, msg.twist.twist.angular.z)
        names = ("v_right", "v_left", "wheel_base") if "v_right" in spec else ("v", "omega")
        return (ns, *(_field(msg, spec[n], where) for n in names))
    try:
        p, q = _pose_of(msgtype)(msg)
    except KeyError:
        raise RecordingError(
            f"{where}: ground truth of type {msgtype} (PoseStamped, TransformStamped or Odometry)"
        ) from None
    yaw = np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
    return (ns, p.x, p.y, p.z, yaw)


def _table(kind: str, spec: dict, rows: list[tuple], t0: int):
    t = np.array([(r[0] - t0) / 1e9 for r in rows])
    cols = np.array([r[1:] for r in rows], float)
    if kind == "ranges":
        names = ["anchor_id", "range"] + [f for f in ("rx_power", "fp_power") if f in spec]
        values = dict(zip(names, cols.T, strict=True))
        values["anchor_id"] = values["anchor_id"].astype(np.int64)
        values["range"] = values["range"] * float(spec.get("scale", 1.0))
        return make_table(RANGES, t=t, **values)
    if kind == "odometry":
        names = ("v_right", "v_left", "wheel_base") if "v_right" in spec else ("v", "omega")
        return make_table(ODOMETRY, t=t, **dict(zip(names, cols.T, strict=True)))
    return make_table(GROUND_TRUTH, t=t, **dict(zip(("x", "y", "z", "yaw"), cols.T, strict=True)))
