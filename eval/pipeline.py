"""Glue between the detector and the localiser: scores -> the filter's small interface, and one run."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from data.atomic import atomic_dir
from data.calibration import ScoreScale
from data.errors import UserError
from data.recording import GROUND_TRUTH, ODOMETRY, RANGES, Recording, RecordingFiles, Table, load_recording
from eval.association import associate
from eval.metrics import error_statistics
from eval.trajectory_io import RunWriter, write_run
from localization.ekf import (
    Config,
    Localizer,
    RangeContext,
    RangeScores,
    Result,
    choose_motion,
    localize,
    odometry_buffer,
    range_sigma,
)
from localization.models import DiffDrive
from localization.policies import Chain, make_policy

if TYPE_CHECKING:  # torch loads only when a detector is really used
    from novelty.detector import EPSNoDe


def novelty_scores(det: EPSNoDe, rec: Recording) -> RangeScores:
    s = det.score_recording(rec)
    return RangeScores(s.error)


def run(
    rec: Recording,
    policy: str,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
    residual_scale: ScoreScale | None = None,
) -> Result:
    """Localise ``rec`` with ``policy``; the novelty policies read ``detector``'s scores.

    Both score policies follow the rule of :func:`data.calibration.calibrate_scores`: the novelty
    policy reads the error estimate the detector fitted on its held-out nominal vectors, ``residual``
    the scale ``residual_scale`` (:func:`localization.ekf.residual_calibration` of a nominal recording);
    without one, the residual's score counts as a range error in metres (alpha 1, offset 0).
    """
    chain = calibrated_policy(policy, detector, residual_scale)
    scores = novelty_scores(detector, rec) if chain.score_source == "novelty" else None
    return localize(rec, chain, scores, config)


def calibrated_policy(policy: str, detector: EPSNoDe | None = None, residual_scale: ScoreScale | None = None) -> Chain:
    """The policy ``policy`` with its score policies calibrated (see :func:`run`)."""
    chain = make_policy(policy, residual_scale)
    if chain.score_source == "novelty" and detector is None:
        raise UserError(f"policy '{policy}' needs a novelty model (--model)")
    return chain


CHUNK_ROWS = 10_000  # rows of ranges.csv / odometry.csv read at a time by the streaming localiser


@dataclass
class StreamSummary:
    out: Path
    motion: str
    states: int
    ranges: int
    used: int
    events: dict
    ate: dict | None  # against the recording's ground truth, if it has one


def localize_files(
    recording: str | Path,
    policy: str,
    out: str | Path,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
    chunk_rows: int = CHUNK_ROWS,
) -> StreamSummary:
    """``epsnode localize``: stream a recording directory through the filter into ``out``.

    Ranges and odometry are read, checked and filtered ``chunk_rows`` at a time, the three output
    files are written as the states come (into a temporary directory renamed at the end), and the
    ATE against ground truth is accumulated on the way, so memory does not grow with the log.
    """
    cfg = config or Config()
    files = RecordingFiles(recording)
    has_odo = files.has(ODOMETRY)
    motion = choose_motion(cfg.motion, has_odo, cfg.q_cv)
    sigma = range_sigma(files.meta, cfg)
    chain = calibrated_policy(policy, detector)
    head = files.head()
    anchors, ids, tag_h = head.anchor_positions, head.anchor_ids, head.tag_height
    scorer = None
    if chain.score_source == "novelty":
        cir = files.cir(mmap=True) if detector.features_.variant != "rng" else None

        with open(files.root / RANGES.file) as f:
            if "point_id" in [h.strip() for h in f.readline().split(",")]:
                # A campaign's vectors group each grid point's rows wherever they are: score it whole.
                chunk_rows = 1 << 62

        def scorer(rows: Table) -> RangeScores:
            return novelty_scores(detector, replace(head, ranges=rows, cir=cir))

    ctx = RangeContext(anchors, ids, tag_h, cfg.window, chain, scorer)
    loc = Localizer(anchors, ids, tag_h, motion, chain, sigma, cfg)
    odo_chunks = (
        (odometry_buffer(c) for c in files.chunks(ODOMETRY, chunk_rows)) if isinstance(motion, DiffDrive) else iter(())
    )
    rng_chunks = (ctx.buffer(c) for c in files.chunks(RANGES, chunk_rows))
    truth = _TruthCursor(files.chunks(GROUND_TRUTH, chunk_rows)) if files.has(GROUND_TRUTH) else None
    errors: list[np.ndarray] = []
    states = n_ranges = n_used = 0
    with atomic_dir(out) as tmp:
        writer = RunWriter(tmp, motion.name)
        try:
            for chunk in loc.run(odo_chunks, rng_chunks):
                pos = motion.position(chunk.x, tag_h)
                writer.write(chunk.t, pos, motion.heading(chunk.x), chunk.P, chunk.diagnostics)
                states += len(chunk.t)
                n_ranges += len(chunk.diagnostics["used"])
                n_used += int(np.sum(chunk.diagnostics["used"]))
                if truth is not None:
                    errors.append(truth.errors(chunk.t, pos[:, :2]))
        finally:
            writer.close()
        loc.require_initialised()
    ate = error_statistics(np.concatenate(errors)) if truth is not None and errors else None
    return StreamSummary(Path(out), motion.name, states, n_ranges, n_used, loc.events, ate)


def localize_in_memory(
    recording: str | Path,
    policy: str,
    out: str | Path,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
) -> tuple[Recording, Result, StreamSummary]:
    """:func:`localize_files` for a caller that needs the whole run too (the Rerun view): the
    recording is loaded, run once, and its files written from the result."""
    rec = load_recording(recording)
    res = run(rec, policy, detector, config)
    with atomic_dir(out) as tmp:
        write_run(tmp, res)
    used = res.diagnostics["used"]
    ate = None
    if rec.ground_truth is not None:
        gt = rec.ground_truth
        pairs = associate(res.t, res.position[:, :2], gt.t, np.column_stack([gt.x, gt.y]))
        ate = error_statistics(np.linalg.norm(pairs.estimate - pairs.truth, axis=1))
    summary = StreamSummary(Path(out), res.motion, len(res.t), len(used), int(np.sum(used)), res.events, ate)
    return rec, res, summary


class _TruthCursor:
    """Ground truth read chunk by chunk alongside a run's (time-ordered) states: error norms at
    the states' stamps, paired as :func:`eval.association.associate` pairs them."""

    def __init__(self, chunks):
        self._chunks = chunks
        self._t = np.zeros(0)
        self._p = np.zeros((0, 2))
        self._done = False

    def errors(self, t: np.ndarray, p: np.ndarray) -> np.ndarray:
        # Hold every truth sample up to the first one after the last stamp (its right neighbour).
        while not self._done and (len(self._t) == 0 or self._t[-1] <= t[-1]):
            c = next(self._chunks, None)
            if c is None:
                self._done = True
            else:
                self._t = np.r_[self._t, c.t]
                self._p = np.r_[self._p, np.column_stack([c.x, c.y])]
        if len(self._t) == 0:
            return np.zeros(0)
        pairs = associate(t, p, self._t, self._p)
        # Keep the last sample at or before the next chunk's first stamp (its left neighbour).
        keep = max(int(np.searchsorted(self._t, t[-1], side="right")) - 1, 0)
        self._t, self._p = self._t[keep:], self._p[keep:]
        return np.linalg.norm(pairs.estimate - pairs.truth, axis=1)
