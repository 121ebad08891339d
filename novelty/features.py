"""The paper's three feature variants, each a transform fitted on nominal data only.

- ``rng``: the anchors' ranges (N = number of anchors).
- ``ma``:  per anchor, its range and the first ``PEAKS`` peaks of a 2-period moving average of its
  CIR magnitude: each peak's amplitude and its delay after the first path [samples].
- ``pca``: the ranges plus a PCA of the anchors' concatenated CIR windows keeping 90 % of the
  variance (the paper: 4 x 152 = 608 -> 68 components).
- ``rng-fp`` (epsnode's, beyond the paper): per anchor, its range and its first-path power deficit
  ``rx_power - fp_power`` [dB], the summary of the CIR that every DW1000/DW3000 reports. A blocked
  direct path weakens the first path against the total (Decawave's NLoS indicator), so this column
  tells *which* anchor is off even when every range of a vector is.

Each anchor's range is one column; ``blocks[i]`` lists every column that belongs to anchor i (for
``pca`` the shared components belong to no anchor). Standardisation is done by the detector.
"""

from __future__ import annotations

import numpy as np
from sklearn.decomposition import PCA

from data.errors import UserError
from data.recording import Recording
from novelty import VARIANTS
from novelty.vectors import Vectors

CIR_LENGTH = 152  # the paper's CIR window
CIR_PRE = 8  # samples of the window before the first path
PEAKS = 6
PEAK_FLOOR = 0.1  # a peak must reach this fraction of the window's strongest sample


class FeatureError(UserError):
    pass


def cir_windows(rec: Recording, rows: np.ndarray) -> np.ndarray:
    """(len(rows), CIR_LENGTH) CIR magnitudes starting CIR_PRE samples before each row's first path."""
    r = rec.ranges
    if rec.cir is None or "cir_row" not in r or "fp_index" not in r:
        raise FeatureError("this feature variant needs CIRs (cir.npy with cir_row and fp_index columns)")
    cir_row = r.cir_row[rows]
    if np.any(cir_row < 0):
        raise FeatureError("some ranges have no CIR (cir_row = -1)")
    length = rec.cir.shape[1]
    if length < CIR_LENGTH:
        raise FeatureError(f"CIRs of {length} samples are shorter than the {CIR_LENGTH} the features use")
    start = np.clip(np.floor(r.fp_index[rows]).astype(np.int64) - CIR_PRE, 0, length - CIR_LENGTH)
    return rec.cir[cir_row[:, None], start[:, None] + np.arange(CIR_LENGTH)].astype(np.float64)


def first_path_deficit(rec: Recording) -> np.ndarray:
    """Per range row: received minus first-path power [dB] (large when the direct path is blocked)."""
    r = rec.ranges
    if "rx_power" not in r or "fp_power" not in r:
        raise FeatureError("the rng-fp variant needs the rx_power and fp_power columns in ranges.csv")
    deficit = np.asarray(r.rx_power, float) - np.asarray(r.fp_power, float)
    # Files never get here with non-finite values (the loader names their line); an in-memory
    # recording or a streamed chunk might, where a file line number would be wrong: name the row.
    bad = np.flatnonzero(~np.isfinite(deficit))
    if len(bad):
        raise FeatureError(f"range row {bad[0]}: rx_power or fp_power is not finite (rng-fp needs both)")
    return deficit


def ma_peaks(windows: np.ndarray) -> np.ndarray:
    """First PEAKS peaks of the 2-period moving average: (n, 2*PEAKS) = amplitudes then delays.

    Delays are in samples after the first path. A window with fewer peaks pads amplitude 0 and
    delay CIR_LENGTH (documented, so the padding is a value the model can learn, not a hole).
    """
    smooth = 0.5 * (windows[:, 1:] + windows[:, :-1])  # 2-period moving average
    s = smooth[:, 1:-1]
    is_peak = (s > smooth[:, :-2]) & (s >= smooth[:, 2:]) & (s >= PEAK_FLOOR * smooth.max(axis=1, keepdims=True))
    is_peak[:, : max(CIR_PRE - 3, 0)] = False  # nothing before the first path's pulse counts
    pos = np.arange(s.shape[1]) + 1
    amps = np.zeros((len(windows), PEAKS))
    delays = np.full((len(windows), PEAKS), float(CIR_LENGTH))
    order = np.where(is_peak, pos[None, :], np.iinfo(np.int64).max)
    first = np.sort(order, axis=1)[:, :PEAKS]
    valid = first < np.iinfo(np.int64).max
    rows = np.repeat(np.arange(len(windows))[:, None], PEAKS, axis=1)
    idx = np.where(valid, first, 0)
    amps[valid] = smooth[rows[valid], idx[valid]]
    # +0.5: a 2-period average of samples k and k+1 sits between them.
    delays[valid] = idx[valid] + 0.5 - CIR_PRE
    return np.hstack([amps, delays])


class Features:
    """A fitted feature transform: vectors of a recording → matrix X (V, N)."""

    def __init__(self, variant: str, n_slots: int):
        if variant not in VARIANTS:
            raise FeatureError(f"unknown feature variant '{variant}' (known: {', '.join(VARIANTS)})")
        self.variant = variant
        self.n_slots = n_slots
        self.pca_mean: np.ndarray | None = None
        self.pca_components: np.ndarray | None = None

    # -- layout -------------------------------------------------------------------------------------
    @property
    def per_slot(self) -> int:
        return {"ma": 1 + 2 * PEAKS, "rng-fp": 2}.get(self.variant, 1)

    @property
    def n_features(self) -> int:
        extra = 0 if self.pca_components is None else len(self.pca_components)
        return self.n_slots * self.per_slot + extra

    @property
    def range_columns(self) -> np.ndarray:
        return np.arange(self.n_slots) * self.per_slot

    @property
    def power_columns(self) -> np.ndarray:
        """The first-path power deficit columns (``rng-fp``; empty for the others)."""
        return self.range_columns + 1 if self.variant == "rng-fp" else np.zeros(0, np.int64)

    def blocks(self) -> list[np.ndarray]:
        return [np.arange(i * self.per_slot, (i + 1) * self.per_slot) for i in range(self.n_slots)]

    # -- fitting and transforming ---------------------------------------------------------------------
    def fit(self, recs: list[Recording], vecs: list[Vectors], seed: int = 0) -> Features:
        if self.variant == "pca":
            cirs = np.vstack([self._cir_block(rec, v.rows[v.complete]) for rec, v in zip(recs, vecs, strict=True)])
            pca = PCA(n_components=0.90, svd_solver="full", random_state=seed).fit(cirs)
            self.pca_mean, self.pca_components = pca.mean_, pca.components_
        return self

    def _cir_block(self, rec: Recording, rows: np.ndarray) -> np.ndarray:
        return np.hstack([cir_windows(rec, rows[:, s]) for s in range(rows.shape[1])])

    def transform(self, rec: Recording, vec: Vectors) -> tuple[np.ndarray, np.ndarray]:
        """Feature matrix for the complete vectors, and their indices into ``vec``."""
        if vec.rows.shape[1] != self.n_slots:
            raise FeatureError(f"the model expects {self.n_slots} anchors, this recording has {vec.rows.shape[1]}")
        keep = np.flatnonzero(vec.complete)
        rows = vec.rows[keep]
        ranges = rec.ranges.range[rows]
        if self.variant == "rng":
            return ranges, keep
        if self.variant == "rng-fp":
            deficit = first_path_deficit(rec)[rows]
            return np.stack([ranges, deficit], axis=2).reshape(len(rows), -1), keep
        if self.variant == "ma":
            parts = []
            for s in range(self.n_slots):
                parts += [ranges[:, s : s + 1], ma_peaks(cir_windows(rec, rows[:, s]))]
            return np.hstack(parts), keep
        comps = (self._cir_block(rec, rows) - self.pca_mean) @ self.pca_components.T
        return np.hstack([ranges, comps]), keep

    # -- persistence --------------------------------------------------------------------------------
    def state(self) -> dict:
        out: dict = {"variant": self.variant, "n_slots": self.n_slots}
        if self.pca_components is not None:
            out["pca_mean"] = self.pca_mean
            out["pca_components"] = self.pca_components
        return out

    @classmethod
    def from_state(cls, state: dict) -> Features:
        f = cls(str(state["variant"]), int(state["n_slots"]))
        if "pca_components" in state:
            f.pca_mean = np.asarray(state["pca_mean"], float)
            f.pca_components = np.asarray(state["pca_components"], float)
        return f
