"""Files of a localisation run: trajectory.csv, diagnostics.csv, trajectory.tum (for evo users).

Every number is written in its shortest exact form (``data.csvio``), the TUM file's too: a Unix
stamp keeps its milliseconds.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data.csvio import WRITE_CHUNK, append_files, read_header, read_numbers, write_header
from data.errors import RecordingError
from localization.ekf import DIAGNOSTIC_COLUMNS
from localization.models import MotionModel

TRAJECTORY_COLUMNS = (
    "t",
    "x",
    "y",
    "theta",
    "cov_xx",
    "cov_xy",
    "cov_yy",
    "cov_xtheta",
    "cov_ytheta",
    "cov_thetatheta",
)


@dataclass
class Trajectory:
    t: np.ndarray
    position: np.ndarray  # (n, 2)
    theta: np.ndarray
    cov: np.ndarray | None  # (n, 2, 2) position covariance


class RunWriter:
    """Writes a run's three files as its states come, so that a long run streams to disk; a context
    manager, whose clean exit writes what is held.

    The filter hands over what each of its chunks gave, pieces often of a few hundred rows, and
    formatting costs per call as well as per number: rows are held until ``FLUSH_ROWS`` have come.
    They are formatted and written by two threads of the writer's own, one for the states' two files
    and one for the diagnostics (the formatter releases the GIL), beside the filter's next chunks;
    at most ``PENDING`` flushes wait for each, so memory stays bounded, and an error there comes
    back at the next write or at the exit.

    ``rate`` [Hz]: write only the first state of every 1/rate s (counted from t = 0) and the
    diagnostics of those that are range updates - a 2 kHz log's files at the rate a user reads them;
    the filter and what is computed from its states (the ATE) are unchanged. None: every state.
    """

    FLUSH_ROWS = WRITE_CHUNK
    PENDING = 2

    def __init__(self, out: Path, motion: MotionModel, rate: float | None = None):
        self.rate = rate
        self._tick = -np.inf  # the 1/rate period of the last state written
        self.heading = motion.index.heading
        self._files = [open(out / name, "wb") for name in ("trajectory.csv", "diagnostics.csv", "trajectory.tum")]
        write_header(self._files[0], TRAJECTORY_COLUMNS)
        write_header(self._files[1], DIAGNOSTIC_COLUMNS)
        self._states: list[list[np.ndarray]] = []  # pieces held: t, x, y, theta, the six covariances, z
        self._diagnostics: list[list[np.ndarray]] = []  # and DIAGNOSTIC_COLUMNS
        # One thread a file group: each file's pieces stay in order.
        self._threads = [ThreadPoolExecutor(max_workers=1, thread_name_prefix="run-writer") for _ in range(2)]
        self._pending: list[deque[Future]] = [deque(), deque()]

    def write(
        self,
        t: np.ndarray,
        position: np.ndarray,
        heading: np.ndarray,
        P: np.ndarray,
        diagnostics: dict,
        kind: np.ndarray,
    ) -> None:
        """States (t, position (n, 3), heading, P (n, dim, dim)), their kinds (1: a range update) and
        the diagnostics of their range updates, in order."""
        if self.rate is not None:
            tick = np.floor(t * self.rate)
            keep = tick != np.r_[self._tick, tick[:-1]]
            if len(t):
                self._tick = tick[-1]
            update = kind == 1
            diagnostics = {k: np.asarray(v)[keep[update]] for k, v in diagnostics.items()}
            t, position, heading, P = t[keep], position[keep], heading[keep], P[keep]
        h = self.heading
        if h >= 0:
            cov = [P[:, 0, 0], P[:, 0, 1], P[:, 1, 1], P[:, 0, h], P[:, 1, h], P[:, h, h]]
        else:  # no heading state (constant velocity: the heading is the velocity's direction)
            nan = np.full(len(P), np.nan)
            cov = [P[:, 0, 0], P[:, 0, 1], P[:, 1, 1], nan, nan, nan]
        self._states.append([t, position[:, 0], position[:, 1], heading, *cov, position[:, 2]])
        self._diagnostics.append([np.asarray(diagnostics[k]) for k in DIAGNOSTIC_COLUMNS])
        self._flush(self.FLUSH_ROWS)

    def _flush(self, at_least: int) -> None:
        if self._states and sum(len(p[0]) for p in self._states) >= max(at_least, 1):
            t, x, y, heading, *cov, z = (np.concatenate(c) for c in zip(*self._states, strict=True))
            half = heading / 2
            zero = np.zeros(len(t))
            tum = [t, x, y, z, zero, zero, np.sin(half), np.cos(half)]
            self._submit(0, [(self._files[0], [t, x, y, heading, *cov], ","), (self._files[2], tum, " ")])
            self._states = []
        if self._diagnostics and sum(len(p[0]) for p in self._diagnostics) >= max(at_least, 1):
            self._submit(1, [(self._files[1], [np.concatenate(c) for c in zip(*self._diagnostics, strict=True)], ",")])
            self._diagnostics = []

    def _submit(self, group: int, targets: list) -> None:
        pending = self._pending[group]
        pending.append(self._threads[group].submit(append_files, targets))
        while len(pending) > self.PENDING:
            pending.popleft().result()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, kind, *_) -> None:
        try:
            if kind is None:  # (a run that failed leaves its files to the caller's clean-up)
                self._flush(0)
            for pending in self._pending:
                while pending:
                    pending.popleft().result()
        finally:
            for thread in self._threads:
                thread.shutdown(wait=True, cancel_futures=True)
            for f in self._files:
                f.close()


def read_trajectory(path: str | Path) -> Trajectory:
    """An estimate: a run directory, its trajectory.csv, or a TUM file (t x y z qx qy qz qw)."""
    p = Path(path)
    if p.is_dir():
        p = p / "trajectory.csv"
    if not p.is_file():
        raise RecordingError(f"{p}: no such trajectory file")
    if p.suffix == ".csv":
        if not {"t", "x", "y"} <= set(read_header(p)):
            raise RecordingError(f"{p.name} line 1: needs columns t,x,y")
        col = read_numbers(p)
        cov = None
        if {"cov_xx", "cov_xy", "cov_yy"} <= set(col):
            cov = np.stack(
                [np.stack([col["cov_xx"], col["cov_xy"]], -1), np.stack([col["cov_xy"], col["cov_yy"]], -1)], 1
            )
        theta = col.get("theta", np.zeros(len(col["t"])))
        return Trajectory(col["t"], np.column_stack([col["x"], col["y"]]), theta, cov)
    try:
        data = np.loadtxt(p, ndmin=2)
    except ValueError as e:
        raise RecordingError(f"{p.name}: not a TUM trajectory ({e})") from None
    if data.shape[1] != 8:
        raise RecordingError(f"{p.name}: a TUM line has 8 numbers (t x y z qx qy qz qw), found {data.shape[1]}")
    qx, qy, qz, qw = data[:, 4:8].T
    theta = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    return Trajectory(data[:, 0], data[:, 1:3], theta, None)
