"""ROS 1 and ROS 2 bags, written here with rosbags' own writers from a simulated recording (a
vendor UWB message defined from .msg text, nav_msgs/Odometry, PoseStamped), import into the
recording they were written from; `epsnode info` says the same of both."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data import ODOMETRY, RANGES, load_recording, make_table
from data.csvio import write_columns
from data.info import summarize
from data.sim import simulate_trajectory
from tests.helpers import run_cli

UWB_MSG = "std_msgs/Header header\nuint16 anchor_id\nfloat64 range\nfloat64 rssi\nfloat64 fp_rssi\n"
UWB_TYPE = "acme_uwb/msg/Range"
MAP = """anchors = "anchors.csv"
tag_height = 0.35
[ranges]
topic = "/uwb/range"
anchor_id = "anchor_id"
range = "range"
rx_power = "rssi"
fp_power = "fp_rssi"
[odometry]
topic = "/odom"
[ground_truth]
topic = "/mocap/pose"
[[types]]
name = "acme_uwb/msg/Range"
file = "Range.msg"
"""
T0_NS = 1_700_000_000_000_000_000


def _stamp(types, t: float, ros1: bool):
    ns = T0_NS + int(round(t * 1e9))
    stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    header = types["std_msgs/msg/Header"]
    return ns, (header(seq=0, stamp=stamp, frame_id="map") if ros1 else header(stamp=stamp, frame_id="map"))


def write_bag(rec, path: Path, ros1: bool) -> None:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(UWB_MSG, UWB_TYPE))
    ty = store.types
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    g = ty["geometry_msgs/msg/Vector3"]
    with Writer1(path) if ros1 else Writer2(path, version=9) as w:
        c_rng = w.add_connection("/uwb/range", UWB_TYPE, typestore=store)
        c_odo = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        c_gt = w.add_connection("/mocap/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        r = rec.ranges
        for k in range(len(r)):
            ns, h = _stamp(ty, r.t[k], ros1)
            m = ty[UWB_TYPE](
                header=h, anchor_id=int(r.anchor_id[k]), range=r.range[k], rssi=r.rx_power[k], fp_rssi=r.fp_power[k]
            )
            w.write(c_rng, ns, ser(m, UWB_TYPE))
        o = rec.odometry
        v, omega = 0.5 * (o.v_right + o.v_left), (o.v_right - o.v_left) / o.wheel_base
        for k in range(len(o)):
            ns, h = _stamp(ty, o.t[k], ros1)
            cov = np.zeros(36)
            origin = ty["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0)
            level = ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
            pose = ty["geometry_msgs/msg/PoseWithCovariance"](
                pose=ty["geometry_msgs/msg/Pose"](position=origin, orientation=level), covariance=cov
            )
            twist = ty["geometry_msgs/msg/TwistWithCovariance"](
                twist=ty["geometry_msgs/msg/Twist"](
                    linear=g(x=v[k], y=0.0, z=0.0), angular=g(x=0.0, y=0.0, z=omega[k])
                ),
                covariance=cov,
            )
            m = ty["nav_msgs/msg/Odometry"](header=h, child_frame_id="base", pose=pose, twist=twist)
            w.write(c_odo, ns, ser(m, "nav_msgs/msg/Odometry"))
        gt = rec.ground_truth
        for k in range(len(gt)):
            ns, h = _stamp(ty, gt.t[k], ros1)
            q = ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=np.sin(gt.yaw[k] / 2), w=np.cos(gt.yaw[k] / 2))
            p = ty["geometry_msgs/msg/Point"](x=gt.x[k], y=gt.y[k], z=gt.z[k])
            m = ty["geometry_msgs/msg/PoseStamped"](
                header=h, pose=ty["geometry_msgs/msg/Pose"](position=p, orientation=q)
            )
            w.write(c_gt, ns, ser(m, "geometry_msgs/msg/PoseStamped"))


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_a_bag_imports_into_the_recording_it_was_written_from(tmp_path: Path, capsys, ros1: bool) -> None:
    rec = simulate_trajectory("nominal", 12, duration=10.0)
    # The source in the form a bag can hold: odometry as (v, omega), stamps on whole nanoseconds.
    o = rec.odometry
    odo = make_table(ODOMETRY, t=o.t, v=0.5 * (o.v_right + o.v_left), omega=(o.v_right - o.v_left) / o.wheel_base)
    a = rec.anchors
    write_columns(tmp_path / "anchors.csv", ["anchor_id", "x", "y", "z"], [a.anchor_id, a.x, a.y, a.z])
    (tmp_path / "Range.msg").write_text(UWB_MSG)
    (tmp_path / "map.toml").write_text(MAP)
    bag = tmp_path / ("run.bag" if ros1 else "run2")
    write_bag(rec, bag, ros1)
    rc, out, err = run_cli(capsys, "import", "rosbag", bag, "--map", tmp_path / "map.toml", "--out", tmp_path / "rec")
    assert rc == 0, err
    got = load_recording(tmp_path / "rec")
    shift = (got.meta["t0_unix_ns"] - T0_NS) / 1e9  # our t = 0 is the first stamp of any stream
    for name, src, dst in (
        ("ranges", rec.ranges, got.ranges),
        ("odometry", odo, got.odometry),
        ("gt", rec.ground_truth, got.ground_truth),
    ):
        np.testing.assert_allclose(dst.t + shift, src.t, rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(got.ranges.anchor_id, rec.ranges.anchor_id)
    for c in ("range", "rx_power", "fp_power"):
        np.testing.assert_array_equal(got.ranges[c], rec.ranges[c])
    np.testing.assert_array_equal(got.odometry.v, odo.v)
    np.testing.assert_array_equal(got.odometry.omega, odo.omega)
    for c in ("x", "y", "z"):
        np.testing.assert_array_equal(got.ground_truth[c], rec.ground_truth[c])
    np.testing.assert_allclose(np.angle(np.exp(1j * (got.ground_truth.yaw - rec.ground_truth.yaw))), 0, atol=1e-12)
    assert got.anchors == rec.anchors and got.tag_height == rec.tag_height
    # `epsnode info` says the same of both, but for the source line (and where their clocks start).
    r = rec.ranges
    bare = make_table(RANGES, t=r.t, anchor_id=r.anchor_id, range=r.range, rx_power=r.rx_power, fp_power=r.fp_power)
    src = rec.__class__(rec.anchors, bare, odo, rec.ground_truth, None, None, {"tag_height": 0.35})
    assert run_cli(capsys, "info", tmp_path / "rec")[0] == 0
    lines = lambda text: [ln for ln in text.splitlines()[2:] if ".." not in ln]  # noqa: E731 (stream spans start at t0)
    assert lines(summarize(got)) == lines(summarize(src))


def test_a_bad_map_is_one_line(tmp_path: Path, capsys) -> None:
    (tmp_path / "map.toml").write_text('anchors = "a.csv"\n[ranges]\ntopic = "/uwb"\n')
    (tmp_path / "x.bag").write_bytes(b"")
    rc, _, err = run_cli(
        capsys, "import", "rosbag", tmp_path / "x.bag", "--map", tmp_path / "map.toml", "--out", tmp_path / "o"
    )
    assert rc == 2 and err.count("\n") == 1 and "[ranges] needs topic, anchor_id and range" in err
    rc, _, err = run_cli(capsys, "import", "rosbag", tmp_path / "x.bag", "--out", tmp_path / "o")
    assert rc == 2 and err.count("\n") == 1 and "the following arguments are required: --map" in err
