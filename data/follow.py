"""Reading a recording while it is written, or a finished one at its own pace.

:class:`Follow` tails a recording's CSV files: each complete line that another process appends is
parsed, checked and handed on as soon as it is there. The recording ends when none of its files
has grown for ``idle_s`` seconds (the writer stopped), or on Ctrl-C: either way the rows read so
far are a whole run, so the outputs come out complete. :func:`paced` hands a finished table's rows
on no faster than their stamps, for a replay in real time.
"""

from __future__ import annotations

import csv
import itertools
import signal
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from data.csvio import Columns, RowCheck, parse_cells
from data.errors import RecordingError
from data.recording import RecordingFiles, Schema, Table, check_header, tables, text_columns


class Follow:
    """Tail a recording's files until its writer stops (``idle_s`` without growth) or Ctrl-C.

    ``poll_s`` is how often a file that has no new line is looked at again."""

    def __init__(self, idle_s: float = 3.0, poll_s: float = 0.05):
        self.idle_s = idle_s
        self.poll_s = poll_s
        self._grew = time.monotonic()  # the last time any followed file grew
        self._stop = threading.Event()

    def files(self, files: RecordingFiles) -> FollowedFiles:
        return FollowedFiles(files, self)

    def stop(self) -> None:
        """End the recording here: every tail hands on what it has and ends."""
        self._stop.set()

    def ended(self) -> bool:
        return self._stop.is_set() or time.monotonic() - self._grew > self.idle_s

    def grew(self) -> None:
        self._grew = time.monotonic()

    @contextmanager
    def interruptible(self) -> Iterator[None]:
        """Ctrl-C ends the recording (:meth:`stop`) instead of the program, while this holds."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.signal(signal.SIGINT, lambda *_: self.stop())
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)

    def lines(self, path: Path) -> Iterator[tuple[list[bytes], int]]:
        """The complete lines appended to ``path`` as they come, in batches, with the file line
        number of each batch's first line (the header is line 1)."""
        with open(path, "rb") as f:
            pending = b""
            line = 1
            while True:
                data = f.read(1 << 20)
                if data:
                    self.grew()
                    pending += data
                    cut = pending.rfind(b"\n") + 1
                    if cut:
                        batch, pending = pending[:cut].splitlines(), pending[cut:]
                        yield batch, line
                        line += len(batch)
                    continue
                if self.ended():
                    # A last line without its newline: the writer's last row if it stopped by
                    # itself, half a row if Ctrl-C cut it (dropped: what was read stays a whole run).
                    if pending.strip() and not self._stop.is_set():
                        yield [pending], line
                    return
                time.sleep(self.poll_s)


class FollowedFiles:
    """A :class:`data.recording.RecordingFiles` whose long tables are tailed (:class:`Follow`)."""

    def __init__(self, files: RecordingFiles, follow: Follow):
        self._files, self._follow = files, follow

    def __getattr__(self, name: str):
        return getattr(self._files, name)

    def chunks(self, schema: Schema, chunk_rows: int) -> Iterator[Table]:
        """The table's rows as they are appended, checked as ``RecordingFiles.chunks`` checks them
        (``chunk_rows`` at most at a time)."""
        path = self._files.root / schema.file
        header, lines = _header(path, self._follow.lines(path))
        check_header(path.name, schema, header)
        parsed = _columns(path.name, header, text_columns(schema, header), lines, chunk_rows)
        return self._files.checked(schema, tables(path.name, schema, header, parsed))


def _header(path: Path, lines: Iterator[tuple[list[bytes], int]]) -> tuple[list[str], Iterator]:
    """The header from the first line, and the lines after it."""
    for batch, _ in lines:
        if batch:
            header = [h.strip() for h in next(csv.reader([_text(path.name, batch[0])]), [])]
            return header, itertools.chain([(batch[1:], 2)], lines)
    raise RecordingError(f"{path.name}: empty file (expected a header line)")


def _text(name: str, line: bytes) -> str:
    try:
        return line.decode()
    except UnicodeDecodeError as e:
        raise RecordingError(f"{name}: not a text CSV file ({e.reason})") from None


def _columns(
    name: str, header: list[str], text: set[str], lines: Iterable[tuple[list[bytes], int]], chunk_rows: int
) -> Iterator[tuple[Columns, int]]:
    check = RowCheck(name, header)  # across batches: a blank line is allowed only at the end
    for batch, first_line in lines:
        # The rows kept start at first_line: blank lines can only trail (a row after one raises).
        rows = [row for k, row in enumerate(csv.reader(_text(name, b) for b in batch)) if check(row, first_line + k)]
        for start in range(0, len(rows), chunk_rows):
            yield (
                parse_cells(name, header, text, rows[start : start + chunk_rows], first_line + start),
                first_line + start,
            )


def paced(parts: Iterable[Table], speed: float = 1.0, step_s: float = 0.05) -> Iterator[Table]:
    """``parts`` (time-ordered tables) handed on in slices of ``step_s`` of log time, each no
    earlier than its stamps at ``speed`` times real time: a finished log replayed as it was made."""
    start = None
    for table in parts:
        if len(table) == 0:
            continue
        t = table.t
        if start is None:
            start = (time.monotonic(), float(t[0]))
        bins = np.floor((t - start[1]) / step_s)
        cuts = np.flatnonzero(np.diff(bins)) + 1
        for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(t)], strict=True):
            due = start[0] + (float(t[lo]) - start[1]) / speed
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            yield table.select(np.arange(lo, hi))
