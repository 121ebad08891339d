"""How a per-range score maps to a range error [m]: the rule both score policies are calibrated by.

Shared by the novelty detector (which fits it on its held-out nominal vectors) and the localiser's
residual policy (fitted on a nominal recording), so both scores enter the filter the same way.
"""

from __future__ import annotations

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


def nominal_q95(nominal_scores: np.ndarray) -> float:
    """The 95th percentile of a score on nominal data: the largest score that still means "nominal"."""
    s = np.asarray(nominal_scores, float)
    s = s[np.isfinite(s)]
    if len(s) == 0:
        raise UserError("cannot calibrate a score policy: no finite nominal scores")
    return float(np.percentile(s, 95.0))


def calibrate(nominal_scores: np.ndarray, scores: np.ndarray, errors: np.ndarray) -> ScoreScale:
    """The documented rule of both score policies, fitted on nominal data only.

    ``offset`` = q95 of the score on clean nominal data; ``alpha`` = the least-squares slope (through
    the origin) of known range errors on the scores' excess max(score - offset, 0), where ``scores``
    and ``errors`` come from nominal data with synthetic positive biases added (the detector's
    training corruption). R = sigma^2 + (alpha * excess)^2 then gives a range the variance of the
    error its score predicts, and leaves R = sigma^2 for 95 % of nominal ranges. No test case is
    seen; the filter's sigma does not enter, so one calibration serves recordings of any noise.
    """
    offset = nominal_q95(nominal_scores)
    ok = np.isfinite(scores) & np.isfinite(errors)
    excess = np.maximum(np.asarray(scores, float)[ok] - offset, 0.0)
    err = np.asarray(errors, float)[ok]
    den = float(np.sum(excess**2))
    if den <= 0.0:
        raise UserError("cannot calibrate a score policy: no synthetic error scores above the nominal q95")
    return ScoreScale(float(np.sum(excess * err)) / den, offset)


def synthetic_biases(rng: np.random.Generator, n: int, share: float) -> np.ndarray:
    """``n`` range errors [m]: 0, or with probability ``share`` log-uniform in [MIN_BIAS, MAX_BIAS]."""
    hit = rng.random(n) < share
    size = np.exp(rng.uniform(np.log(MIN_BIAS), np.log(MAX_BIAS), n))
    return np.where(hit, size, 0.0)
