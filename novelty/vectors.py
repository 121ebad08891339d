"""Fingerprint vectors: which ranges (and CIRs) of a recording form one input of the detector.

Three ways to group a recording's range rows into vectors, each row of the matrix ``rows`` holding
the range-row index used for each anchor:

- **campaign** (the recording has ``point_id``): the robot stands at a grid point and ranges K
  times to every anchor; vector k at a point holds the k-th range of each anchor there. Rounds in
  which an anchor's exchange was lost are dropped (a point keeps min_k count of vectors).
- **epochs** (trajectories): one vector per range row, holding the latest range of every anchor
  that is at most ``window`` seconds old, and each one's age. An anchor with no range in the
  window is *missing*: its entry is -1 and the vector is flagged incomplete. Incomplete vectors are
  not scored (their scores are NaN, which the localiser reads as "no information"); they are never
  zero-filled.
- **links** (static single links such as Kolakowski's): every row is its own one-anchor vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data.epochs import latest_rows
from data.recording import Recording


@dataclass
class Vectors:
    rows: np.ndarray  # (V, n_slots) range-row index per slot, -1 where missing
    age: np.ndarray  # (V, n_slots) age of each slot's range at the vector's time [s] (NaN if missing)
    owner: np.ndarray  # (n_ranges,) which vector scores each range row (-1: none)
    slot_of_row: np.ndarray  # (n_ranges,) the slot (anchor) of each range row
    mode: str

    @property
    def complete(self) -> np.ndarray:
        return np.all(self.rows >= 0, axis=1)


def mode_of(rec: Recording) -> str:
    if rec.meta.get("kind") == "static-links":
        return "links"
    return "campaign" if "point_id" in rec.ranges else "epochs"


def build_vectors(rec: Recording, mode: str | None = None, window: float = 0.5) -> Vectors:
    mode = mode or mode_of(rec)
    r = rec.ranges
    n = len(r)
    if mode == "links":
        rows = np.arange(n)[:, None]
        return Vectors(rows, np.zeros((n, 1)), np.arange(n), np.zeros(n, np.int64), mode)
    slot = rec.anchor_index(r.anchor_id)
    n_slots = len(rec.anchor_ids)
    if mode == "campaign":
        return _campaign(rec, slot, n_slots)
    if mode == "epochs":
        return _epochs(r.t, slot, n_slots, window)
    raise ValueError(f"unknown vector mode {mode!r}")


def _campaign(rec: Recording, slot: np.ndarray, n_slots: int) -> Vectors:
    r = rec.ranges
    n = len(r)
    # k = how many earlier ranges of the same (point, anchor) precede this row.
    key = r.point_id * n_slots + slot
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    counts = np.diff(np.r_[starts, n])
    k = np.empty(n, np.int64)
    k[order] = np.arange(n) - np.repeat(starts, counts)
    points = np.unique(r.point_id)
    # Vectors per point: the smallest count over that point's anchors (incomplete rounds dropped).
    count = np.zeros((len(points), n_slots), np.int64)
    pidx = np.searchsorted(points, r.point_id)
    np.add.at(count, (pidx, slot), 1)
    per_point = count.min(axis=1)
    base = np.r_[0, np.cumsum(per_point)[:-1]]
    keep = k < per_point[pidx]
    vec = np.where(keep, base[pidx] + k, -1)
    rows = -np.ones((int(per_point.sum()), n_slots), np.int64)
    rows[vec[keep], slot[keep]] = np.flatnonzero(keep)
    return Vectors(rows, np.zeros(rows.shape), vec, slot, "campaign")


def _epochs(t: np.ndarray, slot: np.ndarray, n_slots: int, window: float) -> Vectors:
    rows, age = latest_rows(t, slot, n_slots, window)
    return Vectors(rows, age, np.arange(len(t)), slot, "epochs")
