"""A vendor's CSV log - millimetres, nanosecond Unix stamps, its own extra columns - imports with
a map into the recording it was written from; the extra columns ride along; a bad cell is named."""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from data import load_recording
from data.csvio import write_columns
from data.sim import simulate_trajectory
from tests.helpers import run_cli

T0_NS = 1_712_345_678_123_456_789
MAP = """anchors = "anchors.csv"
tag_height = 0.35
[ranges]
file = "uwb_log.csv"
t = "stamp_ns"
time_unit = "ns"
anchor_id = "anchor"
range = "dist_mm"
length_unit = "mm"
rx_power = "rssi_dbm"
[odometry]
file = "wheels.csv"
t = "stamp_ns"
time_unit = "ns"
v = "speed"
omega = "yaw_rate"
[ground_truth]
file = "mocap.csv"
t = "time_ms"
time_unit = "ms"
x = "x_mm"
y = "y_mm"
length_unit = "mm"
"""


def test_a_csv_log_in_mm_with_ns_stamps_and_extra_columns(tmp_path: Path, capsys) -> None:
    rec = simulate_trajectory("nominal", 13, duration=10.0)
    r, o, gt, a = rec.ranges, rec.odometry, rec.ground_truth, rec.anchors
    ns = lambda t: np.array([T0_NS + int(round(v * 1e9)) for v in t], dtype=object)  # noqa: E731
    tag = np.array([f"tag-{k % 2}" for k in range(len(r))])
    note = np.array(['"ok, twice"' if k == 5 else "ok" for k in range(len(r))])  # a comma inside, quoted
    write_columns(tmp_path / "anchors.csv", ["anchor_id", "x", "y", "z"], [a.anchor_id, a.x, a.y, a.z])
    rows = ["stamp_ns,anchor,dist_mm,rssi_dbm,tag_id,note"] + [
        f"{s},{i},{float(d)!r},{float(p)!r},{g},{n}"
        for s, i, d, p, g, n in zip(ns(r.t), r.anchor_id, r.range * 1000, r.rx_power, tag, note, strict=True)
    ]
    (tmp_path / "uwb_log.csv").write_text("\n".join(rows) + "\n")
    v, w = 0.5 * (o.v_right + o.v_left), (o.v_right - o.v_left) / o.wheel_base
    (tmp_path / "wheels.csv").write_text(
        "stamp_ns,speed,yaw_rate\n"
        + "".join(f"{s},{float(a)!r},{float(b)!r}\n" for s, a, b in zip(ns(o.t), v, w, strict=True))
    )
    ms = np.round(gt.t * 1000).astype(np.int64) + T0_NS // 10**6  # whole milliseconds, the same clock
    (tmp_path / "mocap.csv").write_text(
        "time_ms,x_mm,y_mm\n"
        + "".join(f"{m},{float(x * 1000)!r},{float(y * 1000)!r}\n" for m, x, y in zip(ms, gt.x, gt.y, strict=True))
    )
    (tmp_path / "map.toml").write_text(MAP)
    rc, out, err = run_cli(capsys, "import", "csv", tmp_path, "--map", tmp_path / "map.toml", "--out", tmp_path / "rec")
    assert rc == 0, err
    got = load_recording(tmp_path / "rec")
    shift = got.ranges.t[0] - r.t[0]
    np.testing.assert_allclose(got.ranges.t - shift, r.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.ranges.range, r.range, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(got.ranges.anchor_id, r.anchor_id)
    np.testing.assert_allclose(got.odometry.v, v, rtol=1e-15)
    np.testing.assert_allclose(got.ground_truth.x, gt.x, rtol=1e-12, atol=1e-15)
    expected = np.array([(int(m) * 10**6 - T0_NS) / 1e9 for m in ms])  # ms stamps on the ranges' ns clock
    np.testing.assert_allclose(got.ground_truth.t - shift, expected, rtol=0, atol=1e-9)
    assert list(got.ranges.extra) == ["note"]  # and tag_id is the format's own (a label without tags.csv)
    assert got.ranges.tag_id[1] == "tag-1" and got.ranges.extra["note"][5] == "ok, twice"
    rc, out, _ = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0 and float(out.split("ATE RMSE ")[1].split()[0]) < 0.05  # the log localises as the original


def test_a_bad_cell_names_file_line_and_column(tmp_path: Path, capsys) -> None:
    (tmp_path / "anchors.csv").write_text("anchor_id,x,y,z\n1,0,0,2\n2,4,0,2\n3,0,3,2\n")
    (tmp_path / "uwb_log.csv").write_text("stamp_ns,anchor,dist_mm\n100,1,2500\n200,2,n/a\n")
    (tmp_path / "map.toml").write_text(
        'anchors = "anchors.csv"\n[ranges]\nfile = "uwb_log.csv"\nt = "stamp_ns"\ntime_unit = "ns"\n'
        'anchor_id = "anchor"\nrange = "dist_mm"\nlength_unit = "mm"\n'
    )
    rc, _, err = run_cli(capsys, "import", "csv", tmp_path, "--map", tmp_path / "map.toml", "--out", tmp_path / "rec")
    assert rc == 2 and err.count("\n") == 1 and "uwb_log.csv line 3, column 'dist_mm': 'n/a' is not a number" in err
    assert not (tmp_path / "rec").exists()


# -- logs in the shapes loggers write them -------------------------------------------------------------

START = datetime(2024, 6, 9, 19, 39, 13, 438740)


def _stamp(t: float) -> str:
    """A logger's local date-time text, microseconds (ISO 8601 with a space, no zone)."""
    return (START + timedelta(microseconds=round(t * 1e6))).isoformat(sep=" ")


def _nominal(seed: int = 13, duration: float = 10.0, **kw):
    return simulate_trajectory("nominal", seed, duration=duration, **kw)


def _import(capsys, src: Path, map_text: str, *more: str) -> tuple[int, str, str]:
    (src / "map.toml").write_text(map_text)
    return run_cli(capsys, "import", "csv", src, "--map", src / "map.toml", "--out", src / "rec", *more)


def _imported(capsys, src: Path, map_text: str):
    """The recording the map imports (the import must succeed)."""
    rc, _, err = _import(capsys, src, map_text)
    assert rc == 0, err
    return load_recording(src / "rec")


def test_per_anchor_files_with_date_times_and_yaml_anchors(tmp_path: Path, capsys) -> None:
    rec = _nominal()
    r, a, gt = rec.ranges, rec.anchors, rec.ground_truth
    us = lambda t: np.round(np.asarray(t) * 1e6) / 1e6  # noqa: E731 (what microsecond stamps keep)
    for aid in a.anchor_id:
        mine = r.anchor_id == aid
        rows = "".join(f"{_stamp(t)},{float(d)!r}\n" for t, d in zip(r.t[mine], r.range[mine], strict=True))
        (tmp_path / f"anchor_{aid}.csv").write_text("Time,Range\n" + rows)
    xyz = zip(a.anchor_id, a.x.tolist(), a.y.tolist(), a.z.tolist(), strict=True)
    poses = "".join(f"    anchor_{i}:\n      position: [{x!r}, {y!r}, {z!r}]\n" for i, x, y, z in xyz)
    (tmp_path / "anchors.yaml").write_text("uwb:\n  frame: world\n  anchors:\n" + poses)
    (tmp_path / "mocap.csv").write_text(
        "time,x,y,z\n"
        + "".join(
            f"{_stamp(t)},{x!r},{y!r},{z!r}\n"
            for t, x, y, z in zip(gt.t, gt.x.tolist(), gt.y.tolist(), gt.z.tolist(), strict=True)
        )  # fmt: skip
    )
    rc, out, err = _import(
        capsys,
        tmp_path,
        """timezone = "+02:00"
tag_height = 0.35
[anchors]
file = "anchors.yaml"
path = "uwb.anchors"
id_pattern = 'anchor_(\\d+)'
[ranges]
file = "anchor_*.csv"
file_pattern = 'anchor_(?P<anchor_id>\\d+)\\.csv'
t = "Time"
range = "Range"
[ground_truth]
file = "mocap.csv"
t = "time"
x = "x"
y = "y"
z = "z"
""",
    )
    assert rc == 0, err
    assert "[ranges]: date-time stamps without a zone, read in UTC+02:00" in out  # what was assumed, said
    got = load_recording(tmp_path / "rec")
    order = np.lexsort((r.anchor_id, us(r.t)))  # merged in time; a tie keeps the files' order
    zero = min(us(r.t).min(), us(gt.t).min())  # epoch "first": the first stamp of any stream
    np.testing.assert_array_equal(got.ranges.anchor_id, r.anchor_id[order])
    np.testing.assert_allclose(got.ranges.t, us(r.t)[order] - zero, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got.ranges.range, r.range[order])
    np.testing.assert_array_equal(got.anchors.x, a.x)
    np.testing.assert_allclose(got.ground_truth.t, us(gt.t) - zero, rtol=0, atol=1e-9)
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0 and float(out.split("ATE RMSE ")[1].split()[0]) < 0.05, err


def test_a_list_of_files_and_json_anchors_keyed_by_id(tmp_path: Path, capsys) -> None:
    rec = _nominal(duration=6.0)
    r, a = rec.ranges, rec.anchors
    for k, half in enumerate((r.t < 3.0, r.t >= 3.0)):
        rows = "".join(
            f"{float(t)!r};{i};{float(d)!r}\n"
            for t, i, d in zip(r.t[half], r.anchor_id[half], r.range[half], strict=True)
        )
        (tmp_path / f"part{k}.csv").write_text("t,id,d\n" + rows.replace(";", ","))
    anchors = {str(i): {"pose": {"x": x, "y": y, "z": z}} for i, x, y, z in zip(
        a.anchor_id.tolist(), a.x.tolist(), a.y.tolist(), a.z.tolist(), strict=True)}  # fmt: skip
    (tmp_path / "anchors.json").write_text(json.dumps(anchors))
    got = _imported(
        capsys,
        tmp_path,
        """[anchors]
file = "anchors.json"
x = "pose.x"
y = "pose.y"
z = "pose.z"
[ranges]
file = ["part0.csv", "part1.csv"]
t = "t"
anchor_id = "id"
range = "d"
""",
    )
    np.testing.assert_array_equal(got.ranges.range, r.range)
    np.testing.assert_array_equal(got.anchors.anchor_id, a.anchor_id)


def test_one_wide_file_with_a_column_per_anchor_and_tag(tmp_path: Path, capsys) -> None:
    arms = np.array([[0.15, 0.0, 0.35], [-0.15, 0.0, 0.35]])
    rec = _nominal(duration=8.0, tags=arms)
    r, a = rec.ranges, rec.anchors
    pairs = [(int(i), str(g)) for i in a.anchor_id for g in rec.tags.tag_id]
    head = "time," + ",".join(f"dist_a{i}_t{g}" for i, g in pairs) + ",quality"
    lines = []
    for k in range(len(r)):  # one row per range, the other pairs' cells empty (as a wide logger writes)
        cells = ["" if (int(r.anchor_id[k]), str(r.tag_id[k])) != p else repr(float(r.range[k])) for p in pairs]
        lines.append(f"{float(r.t[k])!r}," + ",".join(cells) + ",good")
    (tmp_path / "wide.csv").write_text(head + "\n" + "\n".join(lines) + "\n")
    (tmp_path / "tags.csv").write_text("tag_id,x,y,z\n1,0.15,0.0,0.35\n2,-0.15,0.0,0.35\n")
    write_columns(tmp_path / "anchors.csv", ["anchor_id", "x", "y", "z"], [a.anchor_id, a.x, a.y, a.z])
    got = _imported(
        capsys,
        tmp_path,
        """anchors = "anchors.csv"
tags = "tags.csv"
[ranges]
file = "wide.csv"
t = "time"
wide = 'dist_a(?P<anchor_id>\\d+)_t(?P<tag_id>\\w+)'
""",
    )
    np.testing.assert_array_equal(got.ranges.range, r.range)
    np.testing.assert_array_equal(got.ranges.anchor_id, r.anchor_id)
    np.testing.assert_array_equal(got.ranges.tag_id, r.tag_id)
    assert got.tags is not None and list(got.ranges.extra) == ["quality"]


def test_ros_sec_nsec_stamps_word_booleans_and_a_cir_for_some_ranges(tmp_path: Path, capsys) -> None:
    rec = _nominal(duration=4.0)
    r, a = rec.ranges, rec.anchors
    sec0 = 1_717_961_953
    ns = sec0 * 10**9 + np.round(r.t * 1e9).astype(np.int64)
    has_cir = np.arange(len(r)) % 3 == 0
    cir = rec.cir[r.cir_row]
    width = cir.shape[1]
    rows = []
    for k in range(len(r)):
        samples = ",".join(repr(float(v)) for v in cir[k]) if has_cir[k] else "," * (width - 1)
        fp = repr(float(r.fp_index[k])) if has_cir[k] else ""
        rows.append(f"{ns[k] // 10**9},{ns[k] % 10**9},{r.anchor_id[k]},{float(r.range[k])!r},"
                    f"{'True' if r.los[k] else 'False'},{fp},{samples}")  # fmt: skip
    head = "sec,nsec,anchor,range,los,fp," + ",".join(f"cir_{j}" for j in range(width))
    (tmp_path / "uwb.csv").write_text(head + "\n" + "\n".join(rows) + "\n")
    write_columns(tmp_path / "anchors.csv", ["anchor_id", "x", "y", "z"], [a.anchor_id, a.x, a.y, a.z])
    got = _imported(
        capsys,
        tmp_path,
        """anchors = "anchors.csv"
[ranges]
file = "uwb.csv"
t = ["sec", "nsec"]
anchor_id = "anchor"
range = "range"
los = "los"
cir = 'cir_(\\d+)'
fp_index = "fp"
""",
    )
    np.testing.assert_allclose(got.ranges.t, (ns - ns[0]) / 1e9, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got.ranges.los, r.los)
    assert np.array_equal(got.ranges.cir_row >= 0, has_cir) and got.cir.shape == (has_cir.sum(), width)
    np.testing.assert_array_equal(got.cir, cir[has_cir].astype(np.float32))
    np.testing.assert_array_equal(got.ranges.fp_index[has_cir], r.fp_index[has_cir])


# -- the mistakes a new user makes: one line each, exit 2, nothing written -------------------------------


def _small_log(src: Path, duration: float = 6.0, ns_stamps: bool = True):
    rec = _nominal(duration=duration)
    r, a, gt = rec.ranges, rec.anchors, rec.ground_truth
    write_columns(src / "anchors.csv", ["anchor_id", "x", "y", "z"], [a.anchor_id, a.x, a.y, a.z])
    stamp = (lambda t: f"{T0_NS + int(round(t * 1e9))}") if ns_stamps else (lambda t: repr(float(t)))  # noqa: E731
    (src / "uwb.csv").write_text("t,anchor,d\n" + "".join(
        f"{stamp(t)},{i},{float(d)!r}\n" for t, i, d in zip(r.t, r.anchor_id, r.range, strict=True)))  # fmt: skip
    (src / "mocap.csv").write_text("t,x,y\n" + "".join(
        f"{stamp(t)},{float(x)!r},{float(y)!r}\n" for t, x, y in zip(gt.t, gt.x, gt.y, strict=True)))  # fmt: skip
    return rec


RANGES_NS = '[ranges]\nfile = "uwb.csv"\nt = "t"\ntime_unit = "ns"\nanchor_id = "anchor"\nrange = "d"\n'
TRUTH = '[ground_truth]\nfile = "mocap.csv"\nt = "t"\nx = "x"\ny = "y"\n'


@pytest.mark.parametrize(
    ("map_text", "expected"),
    [
        # ground truth without its time_unit under ns stamps: read as seconds, 1e9 times too long
        ('anchors = "anchors.csv"\n' + RANGES_NS + TRUTH, "[ground_truth] time_unit"),
        # metre ranges said to be millimetres
        (
            'anchors = "anchors.csv"\n'
            + RANGES_NS.replace("time_unit", 'length_unit = "mm"\ntime_unit')
            + TRUTH
            + 'time_unit = "ns"\n',
            "[ranges] length_unit",
        ),  # fmt: skip
        # a word where the epoch goes
        ('anchors = "anchors.csv"\n' + RANGES_NS + 'epoch = "start"\n', "epoch 'start' is neither"),
        # anchors as a table without its file
        ('[anchors]\nid_pattern = "(\\\\d+)"\n' + RANGES_NS, "[anchors]: missing key 'file'"),
        # several files that are not there
        ('anchors = "anchors.csv"\n' + RANGES_NS.replace('"uwb.csv"', '"anchor_*.csv"'), "no file in"),
        ('anchors = "anchors.csv"\n' + RANGES_NS.replace('"uwb.csv"', '["uwb.csv", "more.csv"]'), "more.csv: no such"),
    ],
)
def test_a_mistake_in_the_map_is_one_line_naming_the_key(tmp_path: Path, capsys, map_text: str, expected: str) -> None:
    _small_log(tmp_path)
    rc, _, err = _import(capsys, tmp_path, map_text)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err and expected in err, err
    assert not (tmp_path / "rec").exists() and not list(tmp_path.glob(".rec*"))


def test_an_epoch_as_a_toml_date_time_under_unix_ns_stamps(tmp_path: Path, capsys) -> None:
    rec = _small_log(tmp_path)
    got = _imported(capsys, tmp_path, 'anchors = "anchors.csv"\n' + RANGES_NS + "epoch = 2024-04-05T19:34:38Z\n")
    np.testing.assert_allclose(got.ranges.t, rec.ranges.t + 0.123456789, rtol=0, atol=1e-9)  # T0_NS's fraction


def test_truth_in_mm_beside_ranges_in_m_is_refused(tmp_path: Path, capsys) -> None:
    rec = _small_log(tmp_path, ns_stamps=False)
    gt = rec.ground_truth
    mm = "".join(
        f"{float(t)!r},{float(x * 1000)!r},{float(y * 1000)!r}\n" for t, x, y in zip(gt.t, gt.x, gt.y, strict=True)
    )
    (tmp_path / "mocap.csv").write_text("t,x,y\n" + mm)
    plain = 'anchors = "anchors.csv"\n' + RANGES_NS.replace('time_unit = "ns"\n', "") + TRUTH
    rc, _, err = _import(capsys, tmp_path, plain)
    assert rc == 2 and "[ground_truth] length_unit" in err, err
    # A length_unit of its own fixes it; the top level's applies to every file, the ranges' to theirs.
    rc, _, err = _import(capsys, tmp_path, plain + 'length_unit = "mm"\n')
    assert rc == 0, err
    np.testing.assert_allclose(load_recording(tmp_path / "rec").ground_truth.x, gt.x, rtol=1e-12)


def test_truth_far_from_a_small_anchor_cluster_is_no_unit_mistake() -> None:
    """Hanyang's runs drive up to 48 m from anchors spanning 2.6-3.4 m: accepted; the same truth in
    mm is refused, naming the key to fix."""
    from data import GROUND_TRUTH, make_table
    from data.errors import RecordingError
    from data.importers.sanity import _check_truth_place

    anchors = np.array([[0.0, 0.0, 1.0], [2.8, 0.0, 1.2], [0.0, 1.5, 1.1], [2.8, 1.5, 0.9]])
    t = np.linspace(0.0, 60.0, 200)
    x, y = 1.4 + 45.0 * np.sin(t / 20.0), 0.75 + 30.0 * np.sin(t / 10.0)
    key = "[{}] {}".format
    _check_truth_place(make_table(GROUND_TRUTH, t=t, x=x, y=y), anchors, key)
    with pytest.raises(RecordingError, match=r"\[ground_truth\] length_unit"):
        _check_truth_place(make_table(GROUND_TRUTH, t=t, x=1000 * x, y=1000 * y), anchors, key)


def test_negative_ranges_name_the_users_file_or_are_dropped_and_counted(tmp_path: Path, capsys) -> None:
    _small_log(tmp_path)
    lines = (tmp_path / "uwb.csv").read_text().splitlines()
    for k in (4, 9):
        t, i, _ = lines[k].split(",")
        lines[k] = f"{t},{i},-0.25"
    lines[12] = lines[12].rsplit(",", 1)[0] + ",nan"
    (tmp_path / "uwb.csv").write_text("\n".join(lines) + "\n")
    map_text = 'anchors = "anchors.csv"\n' + RANGES_NS
    rc, _, err = _import(capsys, tmp_path, map_text)
    assert rc == 2 and err.count("\n") == 1 and "uwb.csv line 5, column 'd': -0.25 is negative" in err, err
    rc, out, err = _import(capsys, tmp_path, map_text + "[invalid]\ndrop = true\n")
    assert rc == 0, err
    assert "dropped 3 ranges rows that break the format: 1 not finite, 2 negative range" in out
    got = load_recording(tmp_path / "rec")
    assert got.meta["dropped_rows"] == {"ranges": {"not finite": 1, "negative range": 2}}
    assert len(got.ranges) == len(lines) - 1 - 3


def test_an_existing_out_is_refused_unless_forced(tmp_path: Path, capsys) -> None:
    _small_log(tmp_path)
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "mine.txt").write_text("keep me")
    map_text = 'anchors = "anchors.csv"\n' + RANGES_NS
    rc, _, err = _import(capsys, tmp_path, map_text)
    assert rc == 2 and err.count("\n") == 1 and "exists" in err and "--force" in err
    assert (tmp_path / "rec" / "mine.txt").read_text() == "keep me"
    assert _import(capsys, tmp_path, map_text, "--force")[0] == 0
    assert not (tmp_path / "rec" / "mine.txt").exists() and (tmp_path / "rec" / "ranges.csv").is_file()


def test_the_help_lists_every_key_of_the_map(capsys) -> None:
    from data.importers.anchor_files import ANCHOR_KEYS
    from data.importers.mapped_csv import OPTIONS, STREAMS, TOP_KEYS

    rc, out, _ = run_cli(capsys, "import", "csv", "--help")
    assert rc == 0
    keys = TOP_KEYS | OPTIONS | ANCHOR_KEYS | {"drop"}
    keys |= {k for s in STREAMS.values() for k in (*s.fields, *s.options, *s.required)}
    missing = sorted(k for k in keys if f"{k} = " not in out and f"[{k}]" not in out and f"{k}," not in out)
    assert not missing, missing
