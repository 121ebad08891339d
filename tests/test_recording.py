"""The recording format: lossless save/load (property test) and clear errors on malformed input."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from data import (
    ANCHORS,
    GRID,
    GROUND_TRUTH,
    ODOMETRY,
    RANGES,
    TAGS,
    Recording,
    RecordingError,
    load_recording,
    make_table,
)
from data.recording import Table, tag_slots
from tests.helpers import run_cli, tiny_recording

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
positive = st.floats(0, 1e4, allow_nan=False, allow_infinity=False, width=64)


def sorted_times(n: int):
    return hnp.arrays(np.float64, n, elements=st.floats(0, 1e5, allow_nan=False, width=64)).map(np.sort)


@st.composite
def recordings(draw) -> Recording:
    n_anchors = draw(st.integers(1, 6))
    ids = np.array(draw(st.lists(st.integers(-1000, 10**6), min_size=n_anchors, max_size=n_anchors, unique=True)))
    anchors = make_table(
        ANCHORS, anchor_id=ids, **{c: draw(hnp.arrays(np.float64, n_anchors, elements=finite)) for c in "xyz"}
    )
    n = draw(st.integers(0, 40))
    cols = {
        "t": draw(sorted_times(n)),
        "anchor_id": draw(hnp.arrays(np.int64, n, elements=st.sampled_from(list(ids)))),
        "range": draw(hnp.arrays(np.float64, n, elements=positive)),
    }
    for opt in ("rx_power", "fp_power", "true_range", "bias"):
        if draw(st.booleans()):
            cols[opt] = draw(hnp.arrays(np.float64, n, elements=finite))
    if draw(st.booleans()):
        cols["los"] = draw(hnp.arrays(np.int64, n, elements=st.integers(0, 1)))
    cir = None
    if draw(st.booleans()):
        length = draw(st.integers(1, 16))
        m = draw(st.integers(1, 10))
        cir = draw(hnp.arrays(np.float32, (m, length), elements=st.floats(0, 1e4, width=32)))
        cols["cir_row"] = draw(hnp.arrays(np.int64, n, elements=st.integers(-1, m - 1)))
        cols["fp_index"] = draw(hnp.arrays(np.float64, n, elements=st.floats(0, length - 1, width=64)))
    grid = None
    if draw(st.booleans()):
        pids = np.arange(draw(st.integers(1, 5)))
        grid = make_table(
            GRID,
            point_id=pids,
            x=draw(hnp.arrays(np.float64, len(pids), elements=finite)),
            y=draw(hnp.arrays(np.float64, len(pids), elements=finite)),
        )
        cols["point_id"] = draw(hnp.arrays(np.int64, n, elements=st.sampled_from(list(pids))))
    odometry = None
    if draw(st.booleans()):
        k = draw(st.integers(0, 20))
        form = ("v_right", "v_left", "wheel_base") if draw(st.booleans()) else ("v", "omega")
        odometry = make_table(
            ODOMETRY, t=draw(sorted_times(k)), **{c: draw(hnp.arrays(np.float64, k, elements=finite)) for c in form}
        )
    ground_truth = None
    if draw(st.booleans()):
        k = draw(st.integers(0, 20))
        extra = draw(st.sampled_from([(), ("z",), ("z", "yaw"), ("yaw",)]))
        ground_truth = make_table(
            GROUND_TRUTH,
            t=draw(sorted_times(k)),
            **{c: draw(hnp.arrays(np.float64, k, elements=finite)) for c in ("x", "y", *extra)},
        )
    tags = None
    if draw(st.booleans()):
        label = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), min_size=1, max_size=8)
        names = draw(st.lists(label.filter(lambda t: t.strip() == t), min_size=1, max_size=3, unique=True))
        arms = {c: draw(hnp.arrays(np.float64, len(names), elements=finite)) for c in "xyz"}
        tags = make_table(TAGS, tag_id=np.array(names), **arms)
        cols["tag_id"] = np.array(draw(st.lists(st.sampled_from(names), min_size=n, max_size=n)), dtype=str)
    meta = {"source": draw(st.text(max_size=20)), "seed": draw(st.integers(0, 2**31))}
    return Recording(
        anchors=anchors,
        ranges=make_table(RANGES, **cols),
        odometry=odometry,
        ground_truth=ground_truth,
        grid=grid,
        cir=cir,
        meta=meta,
        tags=tags,
    )


def assert_same(a: Recording, b: Recording) -> None:
    assert a.anchors == b.anchors
    assert a.ranges == b.ranges
    assert a.odometry == b.odometry
    assert a.ground_truth == b.ground_truth
    assert a.grid == b.grid
    assert a.tags == b.tags
    assert a.meta == b.meta
    if a.cir is None:
        assert b.cir is None
    else:
        assert b.cir.dtype == np.float32 and np.array_equal(a.cir, b.cir)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rec=recordings())
def test_save_then_load_is_lossless(rec: Recording, tmp_path_factory) -> None:
    path = tmp_path_factory.mktemp("rec") / "r"
    rec.save(path)
    assert_same(rec, load_recording(path))
    # Saving the loaded recording again gives the same bytes: the format is canonical.
    again = path.parent / "again"
    load_recording(path).save(again)
    for f in path.iterdir():
        assert f.read_bytes() == (again / f.name).read_bytes()


def test_save_replaces_atomically_and_failed_save_leaves_nothing(tmp_path: Path) -> None:
    rec = tiny_recording()
    rec.save(tmp_path / "r")
    rec.ranges.columns["range"][0] = -1.0  # now invalid: save must refuse before touching disk
    with pytest.raises(RecordingError, match="negative"):
        rec.save(tmp_path / "r2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]
    assert load_recording(tmp_path / "r").ranges.range[0] == 2.5
    # Written as a plain mkdir and open would have (the umask's modes), not tempfile's 0700 / 0600.
    mask = os.umask(0)
    os.umask(mask)
    assert (tmp_path / "r").stat().st_mode & 0o777 == 0o777 & ~mask
    assert (tmp_path / "r" / "ranges.csv").stat().st_mode & 0o777 == 0o666 & ~mask


# -- malformed inputs -----------------------------------------------------------------------------


def _edit(path: Path, file: str, fn) -> None:
    p = path / file
    p.write_text(fn(p.read_text()))


def _replace_line(n: int, new: str):
    def fn(text: str) -> str:
        lines = text.splitlines()
        lines[n] = new
        return "\n".join(lines) + "\n"

    return fn


MALFORMED = {
    "truncated csv": (
        lambda p: _edit(p, "ranges.csv", lambda s: s[: s.rindex(",")]),
        r"ranges.csv line 13: expected 6 fields, found 5 \(truncated row\?\)",
    ),
    "nan range": (
        lambda p: _edit(p, "ranges.csv", _replace_line(3, "0.2,3,nan,2.4,0.1,1")),
        r"ranges.csv line 4, column 'range': nan is not a finite number",
    ),
    "unknown anchor": (
        lambda p: _edit(p, "ranges.csv", _replace_line(2, "0.1,9,2.5,2.4,0.1,1")),
        r"ranges.csv line 3, column 'anchor_id': unknown anchor 9",
    ),
    "negative range": (
        lambda p: _edit(p, "ranges.csv", _replace_line(5, "0.4,3,-0.5,2.4,0.1,1")),
        r"ranges.csv line 6, column 'range': -0.5 is negative",
    ),
    "time backwards": (
        lambda p: _edit(p, "odometry.csv", _replace_line(4, "0.05,0.2,0.0")),
        r"odometry.csv line 5, column 't': time goes backwards",
    ),
    "missing required file": (lambda p: (p / "anchors.csv").unlink(), r"required file anchors.csv is missing"),
    "missing column": (
        lambda p: _edit(p, "ground_truth.csv", lambda s: s.replace("t,x,y", "t,x,z", 1)),
        r"ground_truth.csv line 1: required column 'y' is missing",
    ),
    "not a number": (
        lambda p: _edit(p, "anchors.csv", _replace_line(1, "1,zero,0.0,2.0")),
        r"anchors.csv line 2, column 'x': 'zero' is not a number",
    ),
    "not a recording": (lambda p: (p / "meta.json").unlink(), r"not a recording \(meta.json is missing\)"),
}


def _with_cir(path: Path, length: int) -> None:
    rec = load_recording(path)
    n = len(rec.ranges)
    rec.cir = np.ones((n, 8), dtype=np.float32)
    rec.ranges = rec.ranges.with_columns(cir_row=np.arange(n), fp_index=np.full(n, 2.0))
    rec.meta["cir_length"] = 8
    rec.save(path)
    np.save(path / "cir.npy", np.ones((n, length), dtype=np.float32))


MALFORMED["wrong cir length"] = (
    lambda p: _with_cir(p, 5),
    r"cir.npy: CIR rows have length 5, meta.json says cir_length 8",
)


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_recording_gives_one_line_and_status_2(case: str, tmp_path: Path, capsys) -> None:
    damage, message = MALFORMED[case]
    rec_dir = tmp_path / "rec"
    tiny_recording().save(rec_dir)
    damage(rec_dir)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(RecordingError, match=message):
        load_recording(rec_dir)
    rc, out, err = run_cli(capsys, "info", rec_dir)
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("epsnode: error: ")
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # nothing written


def test_directory_that_is_not_a_recording(tmp_path: Path, capsys) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    rc, _, err = run_cli(capsys, "info", tmp_path)
    assert rc == 2 and "meta.json is missing" in err
    rc, _, err = run_cli(capsys, "info", tmp_path / "nope")
    assert rc == 2 and "not a directory" in err


def test_console_script_prints_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "rec"
    tiny_recording().save(bad)
    _edit(bad, "ranges.csv", _replace_line(3, "0.2,3,nan,2.4,0.1,1"))
    p = subprocess.run([sys.executable, "-m", "eval.cli", "info", str(bad)], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and p.stderr.strip().count("\n") == 0
    p = subprocess.run([sys.executable, "-m", "eval.cli", "--debug", "info", str(bad)], capture_output=True, text=True)
    assert p.returncode == 1 and "Traceback" in p.stderr


def test_info_reports_range_errors_from_truth(tmp_path: Path, capsys) -> None:
    tiny_recording().save(tmp_path / "r")
    rc, out, _ = run_cli(capsys, "info", tmp_path / "r")
    assert rc == 0
    assert "from the true_range column" in out
    # every range is 2.5 with true distance 2.4: mean 0.100, std 0.000
    assert "   0.100   0.000   0.100" in out


def test_extra_columns_are_kept_listed_and_ignored(tmp_path, capsys) -> None:
    """A user's own columns (a note with a comma) and a tag id without tags.csv survive load and
    save, `epsnode info` lists them, the filter reads none of them; a malformed known column is
    still an error."""
    import csv

    from data.sim import simulate_trajectory
    from tests.helpers import run_cli

    rec = simulate_trajectory("nominal", 2, duration=8.0)
    rec.save(tmp_path / "plain")
    rec.save(tmp_path / "rec")
    path = tmp_path / "rec" / "ranges.csv"
    rows = list(csv.reader(path.open()))
    rows[0] += ["tag_id", "note"]
    for k, r in enumerate(rows[1:]):
        r += [f"tag-{k % 2}", 'said "hi", twice' if k == 3 else ""]
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    loaded = load_recording(tmp_path / "rec")
    assert list(loaded.ranges.extra) == ["note"]  # tag_id is the format's: a label, without tags.csv
    assert loaded.ranges.tag_id[1] == "tag-1" and loaded.ranges.extra["note"][3] == 'said "hi", twice'
    loaded.save(tmp_path / "again")
    assert load_recording(tmp_path / "again").ranges == loaded.ranges  # kept through save, quoting included
    rc, out, _ = run_cli(capsys, "info", tmp_path / "rec")
    assert rc == 0 and "extra columns ranges.csv: note" in out
    for name in ("plain", "rec"):
        assert (
            run_cli(capsys, "localize", tmp_path / name, "--policy", "gating", "--out", tmp_path / f"run-{name}")[0]
            == 0
        )
    for f in ("trajectory.csv", "diagnostics.csv"):
        assert (tmp_path / "run-plain" / f).read_bytes() == (tmp_path / "run-rec" / f).read_bytes()
    rows[5][2] = "far"
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    with pytest.raises(RecordingError, match="ranges.csv line 6, column 'range': 'far' is not a number"):
        load_recording(tmp_path / "rec")


def test_several_tags_round_trip_and_their_errors(tmp_path: Path, capsys) -> None:
    """tags.csv and the ranges' tag_id: saved and loaded, listed by `epsnode info`; a range naming a
    tag tags.csv does not list, a tag listed twice, and several tags with no tag_id column are errors."""
    from data.sim import simulate_trajectory
    from tests.helpers import run_cli

    tags = np.array([[0.1, 0.15, 0.35], [0.1, -0.15, 0.40]])
    rec = simulate_trajectory("nominal", 3, duration=5.0, tags=tags)
    rec.save(tmp_path / "rec")
    back = load_recording(tmp_path / "rec")
    assert back.tags == rec.tags and list(back.tags.tag_id) == ["1", "2"]
    assert set(back.ranges.tag_id) == {"1", "2"}
    arms, slot = back.tag_arms(), tag_slots(back.tags, back.ranges)
    np.testing.assert_array_equal(arms, tags)
    assert np.array_equal(slot, (back.ranges.tag_id == "2").astype(int))
    rc, out, _ = run_cli(capsys, "info", tmp_path / "rec")
    assert rc == 0 and "tags                2: 1 (0.100, 0.150, 0.35), 2 (0.100, -0.150, 0.40)" in out
    unknown = (lambda p: _edit(p, "ranges.csv", lambda s: s.replace(",1\n", ",7\n", 1)), r"unknown tag '7'")
    twice = (lambda p: _edit(p, "tags.csv", lambda s: s.replace("\n2,", "\n1,")), r"tag '1' appears twice")
    cases = {"unknown": unknown, "twice": twice}
    for name, (damage, message) in cases.items():
        rec.save(tmp_path / name)
        damage(tmp_path / name)
        with pytest.raises(RecordingError, match=message):
            load_recording(tmp_path / name)
    two = rec.ranges.columns.copy()
    del two["tag_id"]
    with pytest.raises(RecordingError, match="tags.csv lists 2 tags but ranges.csv has no 'tag_id' column"):
        Recording(rec.anchors, make_table(RANGES, **two), cir=rec.cir, tags=rec.tags).save(tmp_path / "no-ids")
    assert not (tmp_path / "no-ids").exists()


def test_simulate_with_a_tags_file_and_localize_it(tmp_path: Path, capsys) -> None:
    """`epsnode simulate --tags` puts the file's tags on the robot; `localize` turns their lever arms
    with the heading, and a model without one says so in one line (exit 2)."""
    from tests.helpers import run_cli

    (tmp_path / "tags.csv").write_text("tag_id,x,y,z\nleft,0.0,0.15,0.35\nright,0.0,-0.15,0.35\n")
    args = ["simulate", "nominal", "--kind", "trajectory", "--duration", "20", "--seed", "4"]
    rc, _, err = run_cli(capsys, *args, "--tags", tmp_path / "tags.csv", "--out", tmp_path / "rec")
    assert rc == 0, err
    rec = load_recording(tmp_path / "rec")
    assert list(rec.tags.tag_id) == ["left", "right"] and set(rec.ranges.tag_id) == {"left", "right"}
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--out", tmp_path / "run")
    assert rc == 0 and float(out.split("ATE RMSE ")[1].split()[0]) < 0.05, err
    rc, _, err = run_cli(capsys, "localize", tmp_path / "rec", "--motion", "cv2d", "--out", tmp_path / "cv")
    assert rc == 2 and "no heading to turn their lever arms with" in err and "Traceback" not in err
    assert not (tmp_path / "cv").exists()


def test_range_errors_from_ground_truth_turn_each_tags_lever_arm(tmp_path: Path, capsys) -> None:
    """Without the simulator's true_range column, a range's error comes from the ground truth with
    its tag's lever arm turned by the true yaw: the same errors to a few millimetres (the truth is
    sampled, the interpolation between samples is all that differs); ignoring the arms is 15 cm off."""
    from data.truth import range_errors
    from tests.helpers import run_cli

    (tmp_path / "tags.csv").write_text("tag_id,x,y,z\nleft,0.0,0.15,0.35\nright,0.0,-0.15,0.35\n")
    args = ["simulate", "nominal", "--kind", "trajectory", "--duration", "20", "--seed", "4"]
    rc, _, err = run_cli(capsys, *args, "--tags", tmp_path / "tags.csv", "--out", tmp_path / "rec")
    assert rc == 0, err
    rec = load_recording(tmp_path / "rec")
    exact = range_errors(rec)
    r = rec.ranges
    bare = Table(RANGES, {k: v for k, v in r.columns.items() if k != "true_range"}, r.extra)
    from_truth = range_errors(dataclasses.replace(rec, ranges=bare))
    ok = np.isfinite(from_truth)
    assert ok.mean() > 0.95 and np.max(np.abs(from_truth[ok] - exact[ok])) < 5e-3
    no_arms = range_errors(dataclasses.replace(rec, ranges=bare, tags=None, meta={**rec.meta, "tag_height": 0.35}))
    assert np.max(np.abs(no_arms[ok] - exact[ok])) > 0.1
