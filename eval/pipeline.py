"""Glue between the detector and the localiser: scorers by name, and a run from files or memory.

Both go through ``localization.ekf.Run``; both measure ATE with :class:`TruthCursor`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from data.atomic import atomic_dir
from data.calibration import ScoreScale
from data.follow import Follow, paced
from data.prefetch import prefetch
from data.radiomap import RadioMap
from data.recording import GROUND_TRUTH, ODOMETRY, RANGES, Recording, RecordingFiles, Table
from eval.association import associate, default_max_gap, no_pairs_reason
from eval.metrics import ErrorAccumulator
from eval.trajectory_io import RunWriter
from localization.ekf import Config, Result, Run, localize
from localization.ranges import RangeRows, ResidualScorer, Scorer

if TYPE_CHECKING:  # torch loads only when a detector is really used
    from novelty.detector import EPSNoDe


def scorers(
    head: Recording,
    detector: EPSNoDe | None = None,
    residual: ScoreScale | None = None,
    cir: np.ndarray | None = None,
) -> dict[str, Scorer]:
    """The error estimates a run can read: ``novelty`` from ``detector`` (given the recording's
    anchors, meta and CIRs), ``residual`` with its calibration (:func:`localization.ranges.residual_calibration`;
    without one the residual counts as metres)."""
    out: dict[str, Scorer] = {"residual": ResidualScorer(residual or ScoreScale())}
    if detector is not None:

        def novelty(rows: RangeRows) -> np.ndarray:
            return detector.score_recording(replace(head, ranges=rows.table, cir=cir)).error

        out["novelty"] = novelty
    return out


def run(
    rec: Recording,
    policy: str,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
    residual: ScoreScale | None = None,
) -> Result:
    """Localise the in-memory ``rec`` with ``policy``, the novelty policies reading ``detector``
    (and ``map``, its radio map)."""
    return localize(rec, policy, scorers(rec, detector, residual, rec.cir), config, radio_map(detector))


def radio_map(detector: EPSNoDe | None) -> RadioMap | None:
    """The detector's nominal radio map (None: no detector, or one trained without ground truth)."""
    return None if detector is None else detector.radio_map_


Observer = Callable[[np.ndarray, np.ndarray, np.ndarray, dict], None]

# Rows of ranges.csv / odometry.csv read at a time by the streaming localiser (its peak memory): on
# the high-rate benchmark's 2 kHz log 10 000 took 0.79x the time of 2 500, for 15 MB more peak.
CHUNK_ROWS = 10_000


@dataclass
class StreamSummary:
    out: Path
    motion: str
    states: int
    ranges: int
    used: int
    events: dict
    ate: dict | None  # against the recording's ground truth, if it has one and any state pairs with it
    ate_note: str = ""  # why there is no ATE, in one line
    ate_filtered: dict | None = None  # smoothing: the filter's own ATE, beside the smoothed ``ate``
    # The motion model's other states at the run's end, (value, sd): ``Localizer.estimates``.
    estimated: dict[str, tuple[float, float]] = field(default_factory=dict)
    motion_reason: str = ""  # why the motion model (``Run.motion_reason``: auto's rule, or "as asked")
    warnings: list[str] = field(default_factory=list)  # what the user must know of the run (``Run.warnings``)
    start: np.ndarray | None = None  # the first state's x, y, heading and t
    sigma: float = float("nan")  # the range std the run was told [m]
    sigma_verdict: str = ""  # which range std the run went on and why (``Localizer.sigma_verdict``)


def localize_files(
    recording: str | Path,
    policy: str,
    out: str | Path,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
    chunk_rows: int = CHUNK_ROWS,
    smooth: bool = False,
    output_rate: float | None = None,
    observer: Observer | None = None,
    follow: Follow | None = None,
    realtime: float | None = None,
) -> StreamSummary:
    """``epsnode localize``: stream a recording directory through the filter into ``out``.

    Ranges and odometry are read, checked and filtered ``chunk_rows`` at a time, the three output
    files are written as the states come (into a temporary directory renamed at the end), and the
    ATE against ground truth is accumulated on the way, so memory does not grow with the log.
    ``observer(t, position, P, diagnostics)`` sees each chunk of states as it leaves the filter
    (the Rerun view); with ``smooth``, the smoothed run once at the end. ``follow``: read the files
    while another process appends to them, until it stops (``data.follow``); ``realtime``: hand
    the ranges to the filter no faster than ``realtime`` times their own pace. ``smooth`` keeps the
    run to smooth it (``localization.smoother``): trajectory.csv and .tum then hold the smoothed
    states and covariances, diagnostics.csv the forward pass's decisions, and ``ate`` is the
    smoothed trajectory's (``ate_filtered`` the filter's). ``output_rate`` [Hz]: the files hold
    the first state of every 1/rate s and those states' updates (``RunWriter``); the ATE and the
    counts are the whole run's.
    """
    files = RecordingFiles(recording)
    head = files.head()
    cir = files.cir(mmap=True) if detector is not None else None
    if detector is not None and "point_id" in files.columns(RANGES):
        chunk_rows = 1 << 62  # a campaign's vectors group each grid point's rows wherever they are: one chunk
    r = Run(head, files.has(ODOMETRY), policy, scorers(head, detector, None, cir), config, radio_map(detector))
    if follow is not None:
        files = follow.files(files)
    odometry = files.chunks(ODOMETRY, chunk_rows) if files.has(ODOMETRY) else iter(())
    odometry_read: list[Table] = []  # the smoother needs the held inputs again: keep what streams by
    if smooth:
        odometry = _keeping(odometry, odometry_read)
    truth = TruthCursor(files.chunks(GROUND_TRUTH, chunk_rows)) if files.has(GROUND_TRUTH) else None
    errors = ErrorAccumulator()  # of the states' positions against the truth: the ATE, in bounded memory
    kept = []
    states = n_ranges = n_used = 0
    span = (np.inf, -np.inf)  # of the states
    start = None  # the first state's x, y, heading, t
    with atomic_dir(out) as tmp:
        with RunWriter(tmp, r.motion, output_rate) as writer:
            # The range file is parsed a chunk or two ahead, beside the filter (data.prefetch).
            ranges = prefetch(files.chunks(RANGES, chunk_rows))
            for chunk in r.chunks(odometry, paced(ranges, realtime) if realtime else ranges):
                pos = r.motion.position(chunk.x, head.tag_height)
                if not smooth:
                    writer.write(chunk.t, pos, r.motion.heading(chunk.x), chunk.P, chunk.diagnostics, chunk.kind)
                    if observer is not None:
                        observer(chunk.t, pos, chunk.P, chunk.diagnostics)
                states += len(chunk.t)
                if len(chunk.t) and start is None:
                    start = np.array([pos[0, 0], pos[0, 1], r.motion.heading(chunk.x[:1])[0], chunk.t[0]])
                if len(chunk.t):
                    span = (min(span[0], chunk.t[0]), max(span[1], chunk.t[-1]))
                n_ranges += len(chunk.diagnostics["used"])
                n_used += int(np.sum(chunk.diagnostics["used"]))
                if truth is not None:
                    errors.add(truth.errors(chunk.t, pos[:, :2]))
                if smooth:
                    kept.append(chunk)
            r.require_initialised()
            result = r.result(kept) if smooth else None
            if smooth:
                from localization.smoother import smooth as rts

                odo = Table.concat(odometry_read) if odometry_read else None
                result = rts(replace(head, odometry=odo), result)
                writer.write(result.t, result.position, result.heading, result.P, result.diagnostics, result.kind)
                if observer is not None:
                    observer(result.t, result.position, result.P, result.diagnostics)
    ate, note = _ate(errors, truth, span)
    filtered = None
    if smooth and files.has(GROUND_TRUTH):
        filtered = ate
        cursor = TruthCursor(files.chunks(GROUND_TRUTH, chunk_rows))
        smoothed = ErrorAccumulator()
        smoothed.add(cursor.errors(result.t, result.position[:, :2]))
        ate, note = _ate(smoothed, cursor, span)
    return StreamSummary(
        Path(out),
        r.motion.name,
        states,
        n_ranges,
        n_used,
        r.events,
        ate,
        note,
        ate_filtered=filtered,
        estimated=r.localizer.estimates(),
        start=start,
        sigma=r.sigma,
        sigma_verdict=r.localizer.sigma_verdict(),
        motion_reason=r.motion_reason,
        warnings=list(r.warnings),
    )


def estimated_text(estimated: dict[str, tuple[float, float]]) -> str:
    """What the filter estimated beyond the pose, as ``localize`` prints it after ``estimated:``."""
    sd_text = {k: f" (sd {sd:.4f})" if np.isfinite(sd) else "" for k, (_, sd) in estimated.items()}  # NaN: none
    return "; ".join(f"{k} {v:+.4f}{sd_text[k]}" for k, (v, _) in estimated.items())


def _keeping(chunks: Iterator[Table], into: list[Table]) -> Iterator[Table]:
    """The chunks as they come, each also appended to ``into``."""
    for chunk in chunks:
        into.append(chunk)
        yield chunk


def _ate(errors: ErrorAccumulator, truth: TruthCursor | None, span: tuple) -> tuple[dict | None, str]:
    """ATE statistics of the paired error norms, or None and why not (one line)."""
    if truth is None:
        return None, "no ATE: the recording has no ground truth"
    if errors.n:
        return errors.statistics(), ""
    return None, no_pairs_reason(np.array(span), np.array(truth.span), truth.max_gap)


class TruthCursor:
    """Ground truth read chunk by chunk alongside a run's (time-ordered) states: error norms at
    the states' stamps, paired as :func:`eval.association.associate` pairs them."""

    def __init__(self, chunks: Iterator[Table]):
        self._chunks = chunks
        self._t = np.zeros(0)
        self._p = np.zeros((0, 2))
        self._done = False
        self.max_gap: float | None = None  # from the reference's first chunk: its own rate
        self.span = (np.inf, -np.inf)  # of the truth read so far

    def errors(self, t: np.ndarray, p: np.ndarray) -> np.ndarray:
        # Hold every truth sample up to the first one after the last stamp (its right neighbour).
        while not self._done and (len(self._t) == 0 or self._t[-1] <= t[-1]):
            c = next(self._chunks, None)
            if c is None:
                self._done = True
            else:
                if self.max_gap is None:
                    self.max_gap = default_max_gap(c.t)
                if len(c.t):
                    self.span = (min(self.span[0], c.t[0]), max(self.span[1], c.t[-1]))
                self._t = np.r_[self._t, c.t]
                self._p = np.r_[self._p, np.column_stack([c.x, c.y])]
        if len(self._t) == 0:
            return np.zeros(0)
        pairs = associate(t, p, self._t, self._p, max_gap=self.max_gap)
        # Keep the last sample at or before the next chunk's first stamp (its left neighbour).
        keep = max(int(np.searchsorted(self._t, t[-1], side="right")) - 1, 0)
        self._t, self._p = self._t[keep:], self._p[keep:]
        return np.linalg.norm(pairs.estimate - pairs.truth, axis=1)
