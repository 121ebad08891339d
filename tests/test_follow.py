"""A recording read while it is written (``localize --follow``) and a finished one replayed at its
own pace (``--realtime``): the states come as the rows do, and the outputs are the offline run's."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from data.follow import Follow, paced
from data.recording import RANGES, iter_table
from data.sim import simulate_trajectory
from eval.pipeline import localize_files
from tests.helpers import run_cli

LONG = ("ranges.csv", "odometry.csv", "ground_truth.csv")
OUTPUTS = ("trajectory.csv", "diagnostics.csv", "trajectory.tum")


def _rows_by_time(src: Path) -> tuple[dict[str, str], list[tuple[float, str, str]]]:
    """Each long file's header, and all their rows merged in time order (as a logger writes them)."""
    headers, rows = {}, []
    for name in LONG:
        header, *lines = (src / name).read_text().splitlines(keepends=True)
        headers[name] = header
        t = header.strip().split(",").index("t")
        rows += [(float(line.split(",")[t]), name, line) for line in lines]
    rows.sort(key=lambda r: r[0])
    return headers, rows


def _start_live(src: Path, live: Path) -> list[tuple[float, str, str]]:
    """``live``: the recording's small files and the long files' headers; returns the rows to append."""
    live.mkdir()
    for p in src.iterdir():
        if p.name not in LONG:
            shutil.copy(p, live / p.name)
    headers, rows = _rows_by_time(src)
    for name, header in headers.items():
        (live / name).write_text(header)
    return rows


def _append(live: Path, rows, log_s_per_step: float, pause_s: float, done: threading.Event) -> None:
    """Append ``rows`` in steps of ``log_s_per_step`` of log time, ``pause_s`` apart; a step's
    last row may be cut in the middle and finished in the next step, as a real writer's may."""
    files = {name: (live / name).open("a") for name in LONG}
    try:
        t0, k = rows[0][0], 0
        step = 1
        while k < len(rows):
            while k < len(rows) and rows[k][0] < t0 + step * log_s_per_step:
                _, name, line = rows[k]
                files[name].write(line)
                k += 1
            if k < len(rows):  # half of the next line now, the rest with the next step
                _, name, line = rows[k]
                files[name].write(line[: len(line) // 2])
                rows[k] = (rows[k][0], name, line[len(line) // 2 :])
            for f in files.values():
                f.flush()
            step += 1
            time.sleep(pause_s)
    finally:
        for f in files.values():
            f.close()
        done.set()


def test_follow_sees_states_before_the_writer_stops_and_ends_with_the_offline_run(tmp_path: Path) -> None:
    simulate_trajectory("case-b", 3, duration=20.0).save(tmp_path / "rec")
    offline = localize_files(tmp_path / "rec", "gating", tmp_path / "offline")
    rows = _start_live(tmp_path / "rec", tmp_path / "live")
    done = threading.Event()
    arrived: list[tuple[float, bool]] = []  # (last stamp of a chunk, the writer still writing)

    def observer(t, position, P, diagnostics) -> None:
        arrived.append((float(t[-1]), not done.is_set()))

    writer = threading.Thread(target=_append, args=(tmp_path / "live", rows, 1.0, 0.1, done))
    writer.start()
    s = localize_files(tmp_path / "live", "gating", tmp_path / "run", observer=observer, follow=Follow(idle_s=1.0))
    writer.join()
    early = [t for t, writing in arrived if writing]
    assert len(early) >= 10 and early[-1] > 15.0, arrived[:5]  # states came all through the writing
    assert len(arrived) > 10  # a chunk at a time, not one at the end
    for name in OUTPUTS:
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "offline" / name).read_bytes(), name
    assert s.ate == offline.ate and s.states == offline.states and s.events == offline.events


def test_a_bad_row_appended_while_following_is_named_and_nothing_is_left(tmp_path: Path) -> None:
    from data.errors import RecordingError

    simulate_trajectory("nominal", 3, duration=5.0).save(tmp_path / "rec")
    rows = _start_live(tmp_path / "rec", tmp_path / "live")
    with (tmp_path / "live" / "ranges.csv").open("a") as f:
        f.writelines(line for _, name, line in rows[:40] if name == "ranges.csv")
        f.write("1.5,2,not-a-range" + ",0" * 8 + "\n")
    with pytest.raises(RecordingError, match=r"ranges.csv line \d+, column 'range': 'not-a-range' is not a number"):
        localize_files(tmp_path / "live", "gating", tmp_path / "run", follow=Follow(idle_s=0.3))
    assert not (tmp_path / "run").exists()


def test_following_reads_blank_lines_as_the_offline_reader_does(tmp_path: Path) -> None:
    """A blank line at the end is allowed, as when the file is read whole; a row after one is refused."""
    from data.errors import RecordingError

    simulate_trajectory("nominal", 3, duration=5.0).save(tmp_path / "rec")
    rows = _start_live(tmp_path / "rec", tmp_path / "live")
    for name in LONG:
        with (tmp_path / "live" / name).open("a") as f:
            f.writelines(line for _, n, line in rows if n == name)
            f.write("\n" if name == "ranges.csv" else "")
    offline = localize_files(tmp_path / "live", "gating", tmp_path / "offline")  # the file read whole
    followed = localize_files(tmp_path / "live", "gating", tmp_path / "run", follow=Follow(idle_s=0.3))
    assert followed.ate == offline.ate and followed.states == offline.states
    with (tmp_path / "live" / "ranges.csv").open("a") as f:
        f.write("\n" + [line for _, n, line in rows if n == "ranges.csv"][-1])
    for follow in (Follow(idle_s=0.3), None):  # followed, and read whole
        with pytest.raises(RecordingError, match=r"ranges.csv line \d+: expected \d+ fields, found 0"):
            localize_files(tmp_path / "live", "gating", tmp_path / "run2", follow=follow)


def test_paced_hands_rows_on_no_faster_than_their_stamps(tmp_path: Path) -> None:
    simulate_trajectory("nominal", 3, duration=2.0).save(tmp_path / "rec")
    whole = next(iter_table(tmp_path / "rec" / "ranges.csv", RANGES))
    start = time.monotonic()
    seen, parts = [], []
    for part in paced([whole], speed=4.0):
        seen.append((time.monotonic() - start, float(part.t[0]) - float(whole.t[0])))
        parts.append(part.t)
    lag = np.array([wall - log / 4.0 for wall, log in seen])
    assert (lag > -0.005).all() and len(seen) > 10  # never early
    assert seen[-1][0] > 0.9 * (whole.t[-1] - whole.t[0]) / 4.0  # and not all at once
    np.testing.assert_array_equal(np.concatenate(parts), whole.t)


def test_localize_follow_ends_on_ctrl_c_with_complete_outputs_and_viewer_file(tmp_path: Path) -> None:
    """The command, as a user runs it beside a logger: Ctrl-C ends the follow, and the outputs and
    the .rrd are those of the rows read until then (a cut last line dropped)."""
    from data import load_recording
    from eval.rerun_log import entity_counts

    simulate_trajectory("case-b", 3, duration=20.0).save(tmp_path / "rec")
    rows = _start_live(tmp_path / "rec", tmp_path / "live")
    done = threading.Event()
    writer = threading.Thread(target=_append, args=(tmp_path / "live", rows[: len(rows) // 2], 1.0, 0.1, done))
    epsnode = [sys.executable, "-m", "eval.cli"]
    args = ["localize", str(tmp_path / "live"), "--follow", "--idle", "60", "--out", str(tmp_path / "run")]
    proc = subprocess.Popen([*epsnode, *args, "--rerun", "save", str(tmp_path / "live.rrd")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[1])  # fmt: skip
    writer.start()
    writer.join()
    time.sleep(3.0)  # the follower reads the last rows (its start-up included)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "wrote" in out and "Traceback" not in err
    for name in OUTPUTS:
        assert (tmp_path / "run" / name).is_file()
    counts = entity_counts(tmp_path / "live.rrd")
    assert counts["/live/gating/estimate"] > 30 and "/live/gating/summary" in counts  # ~10 s at 5 states/s
    # What the follower read is a whole recording, and its offline run is the same run.
    for name in LONG:  # drop a cut last line, as the follower did
        text = (tmp_path / "live" / name).read_text()
        (tmp_path / "live" / name).write_text(text[: text.rfind("\n") + 1])
    load_recording(tmp_path / "live")
    localize_files(tmp_path / "live", "gating", tmp_path / "offline")
    for name in OUTPUTS:
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "offline" / name).read_bytes(), name


def test_localize_realtime_takes_the_log_s_time_and_writes_the_offline_run(tmp_path: Path, capsys) -> None:
    simulate_trajectory("nominal", 3, duration=10.0).save(tmp_path / "rec")
    localize_files(tmp_path / "rec", "gating", tmp_path / "offline")
    start = time.monotonic()
    rc, out, err = run_cli(capsys, "localize", tmp_path / "rec", "--realtime", "5", "--out", tmp_path / "run")
    took = time.monotonic() - start
    assert rc == 0, err
    assert took > 0.9 * 10.0 / 5 - 0.5  # the ranges span ~9.5 s of log at 5 x real time
    for name in OUTPUTS:
        assert (tmp_path / "run" / name).read_bytes() == (tmp_path / "offline" / name).read_bytes(), name
