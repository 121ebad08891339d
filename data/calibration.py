"""How per-range scores map to a range error [m]: the rule both score policies are calibrated by.

Shared by the novelty detector (which fits it on its held-out nominal vectors, for its two scores
of each anchor) and the localiser's residual policy (fitted on a nominal recording, one score), so
both enter the filter the same way: R = sigma^2 + (estimated error)^2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from data.errors import UserError

# Synthetic NLoS biases for calibration and the denoising autoencoder: log-uniform in this range [m],
# so that centimetres and metres are both seen (NLoS and multipath only lengthen ranges).
MIN_BIAS = 0.05
MAX_BIAS = 3.0


@dataclass(frozen=True)
class ScoreScale:
    """How a score maps to a range error: error ~ alpha * max(score - offset, 0) [m]."""

    alpha: float = 1.0
    offset: float = 0.0

    def error(self, score: np.ndarray) -> np.ndarray:
        """alpha * max(score - offset, 0): the range error [m] this score accounts for (NaN stays NaN)."""
        return self.alpha * np.maximum(np.asarray(score, float) - self.offset, 0.0)


def nominal_q95(nominal_scores: np.ndarray) -> float:
    """The 95th percentile of a score on nominal data: the largest score that still means "nominal"."""
    s = np.asarray(nominal_scores, float)
    s = s[np.isfinite(s)]
    if len(s) == 0:
        raise UserError("cannot calibrate a score policy: no finite nominal scores")
    return float(np.percentile(s, 95.0))


def calibrate_scores(
    nominal_scores: Sequence[np.ndarray], scores: Sequence[np.ndarray], errors: np.ndarray
) -> tuple[ScoreScale, ...]:
    """The documented rule of both score policies, fitted on nominal data only, for k scores.

    Each score's ``offset`` = its q95 on clean nominal data; the ``alpha`` = the non-negative least
    squares fit of known range errors on the scores' excesses max(score - offset, 0), where
    ``scores`` and ``errors`` come from nominal data with synthetic positive biases added (the
    detector's training corruption). The estimated error sum_k alpha_k (score_k - offset_k)+ then
    gives R = sigma^2 + error^2, and R = sigma^2 for ranges whose scores all look nominal. No test
    case is seen; the filter's sigma does not enter, so one calibration serves recordings of any noise.
    """
    offsets = [nominal_q95(s) for s in nominal_scores]
    err = np.asarray(errors, float)
    excess = np.column_stack([np.maximum(np.asarray(s, float) - q, 0.0) for s, q in zip(scores, offsets, strict=True)])
    ok = np.all(np.isfinite(excess), axis=1) & np.isfinite(err)
    if not np.any(excess[ok] > 0.0):
        raise UserError("cannot calibrate a score policy: no synthetic error scores above the nominal q95")
    from scipy.optimize import nnls  # here: loading a recording or running the filter needs no scipy.optimize

    alpha, _ = nnls(excess[ok], err[ok])
    return tuple(ScoreScale(float(a), q) for a, q in zip(alpha, offsets, strict=True))


def calibrate(nominal_scores: np.ndarray, scores: np.ndarray, errors: np.ndarray) -> ScoreScale:
    """:func:`calibrate_scores` for one score (the residual policy's)."""
    return calibrate_scores([nominal_scores], [scores], errors)[0]


def estimated_error(scales: Sequence[ScoreScale], scores: Sequence[np.ndarray]) -> np.ndarray:
    """sum_k alpha_k max(score_k - offset_k, 0) [m]: the range error the scores account for."""
    return sum(sc.error(s) for sc, s in zip(scales, scores, strict=True))


def synthetic_biases(rng: np.random.Generator, n: int, share: float) -> np.ndarray:
    """``n`` range errors [m]: 0, or with probability ``share`` log-uniform in [MIN_BIAS, MAX_BIAS]."""
    hit = rng.random(n) < share
    size = np.exp(rng.uniform(np.log(MIN_BIAS), np.log(MAX_BIAS), n))
    return np.where(hit, size, 0.0)
