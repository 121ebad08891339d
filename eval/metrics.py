"""Trajectory metrics as pure functions: ATE, RPE, per-cell error maps, NEES/NIS consistency, paired
comparisons of runs over seeds."""

from __future__ import annotations

import numpy as np


def ate(estimate: np.ndarray, truth: np.ndarray) -> dict:
    """Absolute trajectory error statistics of the position error norms [m]."""
    return error_statistics(np.linalg.norm(np.asarray(estimate) - np.asarray(truth), axis=1))


def error_statistics(e: np.ndarray) -> dict:
    """rmse, mean, median, p95, max and count of error norms [m]."""
    if len(e) == 0:
        return {k: float("nan") for k in ("rmse", "mean", "median", "p95", "max", "n")}
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "max": float(np.max(e)),
        "n": int(len(e)),
    }


class ErrorAccumulator:
    """:func:`error_statistics` of error norms that come chunk by chunk, in bounded memory: exact
    while at most ``exact`` have come (every log here but hours at kHz rates); past that, the count,
    mean, RMS and maximum stay exact sums and the median and p95 come from a histogram of bins
    0.01 % wide (from 1 um to 10 km), interpolated within their bin."""

    BIN_LO, BIN_HI, BIN_WIDTH = 1e-6, 1e4, 1e-4  # [m], and the bins' relative width

    def __init__(self, exact: int = 1 << 21):
        self.exact = exact
        self._held: list[np.ndarray] = []
        self._n = 0
        self._sum = self._sum2 = 0.0
        self._max = -np.inf
        self._counts: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self._n

    def add(self, e: np.ndarray) -> None:
        e = np.asarray(e, float)
        if not len(e):
            return
        self._n += len(e)
        self._sum += float(np.sum(e))
        self._sum2 += float(np.sum(e * e))
        self._max = max(self._max, float(np.max(e)))
        if self._counts is None and self._n <= self.exact:
            self._held.append(e)
            return
        if self._counts is None:  # past the exact limit: what was held goes into the histogram
            n_bins = int(np.ceil(np.log(self.BIN_HI / self.BIN_LO) / np.log1p(self.BIN_WIDTH))) + 2
            self._counts = np.zeros(n_bins, np.int64)
            held, self._held = self._held, []
            for h in held:
                self._bin(h)
        self._bin(e)

    def _bin(self, e: np.ndarray) -> None:
        k = np.floor(np.log(np.maximum(e, self.BIN_LO) / self.BIN_LO) / np.log1p(self.BIN_WIDTH)) + 1
        k[e < self.BIN_LO] = 0
        self._counts += np.bincount(np.minimum(k, len(self._counts) - 1).astype(np.int64), minlength=len(self._counts))

    def statistics(self) -> dict:
        if self._counts is None:
            return error_statistics(np.concatenate(self._held) if self._held else np.zeros(0))
        return {
            "rmse": float(np.sqrt(self._sum2 / self._n)),
            "mean": self._sum / self._n,
            "median": self._quantile(0.5),
            "p95": self._quantile(0.95),
            "max": self._max,
            "n": self._n,
        }

    def _quantile(self, q: float) -> float:
        rank = q * (self._n - 1)  # numpy's linear rule, on the histogram
        cum = np.cumsum(self._counts)
        k = int(np.searchsorted(cum, rank, side="right"))
        below = cum[k - 1] if k else 0
        lo = 0.0 if k == 0 else self.BIN_LO * (1 + self.BIN_WIDTH) ** (k - 1)
        hi = self.BIN_LO * (1 + self.BIN_WIDTH) ** k
        return float(min(lo + (hi - lo) * (rank - below) / max(self._counts[k], 1), self._max))


def rpe(estimate: np.ndarray, truth: np.ndarray, delta: float = 1.0) -> dict:
    """Relative position error over travelled distances of ``delta`` metres (of the ground truth).

    For each pair i, j with the truth having travelled delta between them: || (p_j - p_i)_est -
    (p_j - p_i)_true ||. Statistics as for :func:`ate`.
    """
    truth = np.asarray(truth)
    estimate = np.asarray(estimate)
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(truth, axis=0), axis=1))])
    j = np.searchsorted(travelled, travelled + delta)
    ok = j < len(truth)
    i = np.flatnonzero(ok)
    j = j[ok]
    err = (estimate[j] - estimate[i]) - (truth[j] - truth[i])
    out = ate(err, np.zeros_like(err))
    out["delta_m"] = delta
    return out


def error_map(
    truth: np.ndarray, errors: np.ndarray, origin: tuple[float, float], spacing: float, shape: tuple[int, int]
) -> np.ndarray:
    """Mean error per grid cell (cells centred on grid points), (ny, nx); NaN where nothing passed."""
    nx, ny = shape
    ix = np.round((truth[:, 0] - origin[0]) / spacing).astype(int)
    iy = np.round((truth[:, 1] - origin[1]) / spacing).astype(int)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    flat = iy[ok] * nx + ix[ok]
    sums = np.bincount(flat, weights=errors[ok], minlength=nx * ny)
    counts = np.bincount(flat, minlength=nx * ny)
    with np.errstate(invalid="ignore"):
        return (sums / counts).reshape(ny, nx)


def nees(errors: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """e^T P^-1 e for each error (n, d) and covariance (n, d, d)."""
    return np.einsum("ni,nij,nj->n", errors, np.linalg.inv(covariances), errors)


def in_band(values: np.ndarray, dof: int, probability: float = 0.95) -> float:
    """Share of values inside the two-sided chi^2(dof) band of ``probability``."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan")
    from scipy.stats import chi2  # here, not at import: `epsnode localize` never needs scipy.stats

    lo = chi2.ppf((1 - probability) / 2, dof)
    hi = chi2.ppf(1 - (1 - probability) / 2, dof)
    return float(np.mean((v >= lo) & (v <= hi)))


def consistency(errors: np.ndarray, covariances: np.ndarray, nis: np.ndarray) -> dict:
    """NEES of the 2-D position and NIS of the range updates against their 95 % chi^2 bands."""
    n = nees(errors, covariances)
    return {
        "nees_mean": float(np.mean(n)) if len(n) else float("nan"),
        "nees_in_band": in_band(n, errors.shape[1]),
        "nis_mean": float(np.nanmean(nis)) if len(nis) else float("nan"),
        "nis_in_band": in_band(nis, 1),
    }


def paired_comparison(a: np.ndarray, b: np.ndarray) -> dict:
    """How runs ``a`` compare with runs ``b`` of the same seeds (``a[k]`` and ``b[k]`` one seed).

    ``ratio`` mean(a) / mean(b); ``difference`` the mean of a - b and ``se`` its standard error;
    ``at_or_below`` how many seeds have a <= b; ``p`` the two-sided Wilcoxon signed-rank test of
    a - b (1 when every pair is equal, NaN for fewer than two seeds). Seed-to-seed spread is
    usually far larger than the difference between two policies on the same seed, so the pairs,
    not the two means' spreads, say whether a difference is more than chance.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired runs need two equal 1-D arrays, got {a.shape} and {b.shape}")
    d = a - b
    n = len(d)
    if n < 2:
        se, p = float("nan"), float("nan")
    else:
        se = float(np.std(d, ddof=1) / np.sqrt(n))
        from scipy.stats import wilcoxon

        p = 1.0 if not np.any(d) else float(wilcoxon(d).pvalue)
    return {
        "n": n,
        "ratio": float(np.mean(a) / np.mean(b)) if n and np.mean(b) > 0 else float("nan"),
        "difference": float(np.mean(d)) if n else float("nan"),
        "se": se,
        "at_or_below": int(np.sum(d <= 0)),
        "p": p,
    }
