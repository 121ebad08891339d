"""A vendor's CSV log - millimetres, nanosecond Unix stamps, its own extra columns - imports with
a map into the recording it was written from; the extra columns ride along; a bad cell is named."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
