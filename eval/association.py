"""Associating an estimated trajectory with motion capture, and aligning the two (as evo does).

Pure functions on arrays: no files, no plots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ALIGNMENTS = ("none", "se2", "umeyama", "umeyama-scale")


@dataclass
class Pairs:
    t: np.ndarray  # (n,) estimate stamps that found a ground-truth partner
    estimate: np.ndarray  # (n, 2) estimated positions
    truth: np.ndarray  # (n, 2) ground truth interpolated at those stamps
    truth_yaw: np.ndarray | None  # (n,) interpolated on the circle, if ground truth has yaw
    index: np.ndarray  # (n,) indices into the estimate


# A pair may span a ground-truth interval up to this many times the reference's median interval.
GAP_FACTOR = 3.0


def default_max_gap(t_gt: np.ndarray) -> float:
    """The longest ground-truth interval a pair may be interpolated across: ``GAP_FACTOR`` times the
    reference's own median sampling interval (1 Hz GNSS: 3 s; 100 Hz motion capture: 30 ms), so a
    pair never bridges what that reference itself would call a dropout."""
    dt = np.diff(np.asarray(t_gt, float))
    dt = dt[dt > 0]
    return GAP_FACTOR * float(np.median(dt)) if len(dt) else 0.0


def associate(
    t_est: np.ndarray,
    p_est: np.ndarray,
    t_gt: np.ndarray,
    p_gt: np.ndarray,
    yaw_gt: np.ndarray | None = None,
    max_gap: float | None = None,
    offset: float = 0.0,
) -> Pairs:
    """Interpolate ground truth at the estimate's stamps (+ ``offset``).

    Positions are interpolated linearly, yaw on the circle. A stamp whose two neighbouring
    ground-truth samples are more than ``max_gap`` seconds apart (default: :func:`default_max_gap`
    of the reference), or that lies outside the ground truth, gets no pair.
    """
    if max_gap is None:
        max_gap = default_max_gap(t_gt)
    t = np.asarray(t_est, float) + offset
    j = np.searchsorted(t_gt, t)
    inside = (j > 0) & (j < len(t_gt))
    exact = np.isin(t, t_gt)
    j = np.clip(j, 1, len(t_gt) - 1)
    gap = t_gt[j] - t_gt[j - 1]
    ok = (inside & (gap <= max_gap)) | exact
    idx = np.flatnonzero(ok)
    tt = t[idx]
    truth = np.column_stack([np.interp(tt, t_gt, p_gt[:, k]) for k in range(2)])
    yaw = None
    if yaw_gt is not None:
        c = np.interp(tt, t_gt, np.cos(yaw_gt))
        s = np.interp(tt, t_gt, np.sin(yaw_gt))
        yaw = np.arctan2(s, c)
    return Pairs(t_est[idx], np.asarray(p_est)[idx, :2], truth, yaw, idx)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991). Returns R, t, s."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(src.shape[1])
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[-1, -1] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / np.mean(np.sum(xs**2, axis=1))) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def align(estimate: np.ndarray, truth: np.ndarray, method: str = "none") -> tuple[np.ndarray, dict]:
    """Apply an alignment of the estimate onto the truth; returns the aligned estimate and the transform."""
    if method == "none":
        return estimate, {"rotation": np.eye(2).tolist(), "translation": [0.0, 0.0], "scale": 1.0}
    if method not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {method!r} (known: {', '.join(ALIGNMENTS)})")
    R, t, s = umeyama(estimate, truth, with_scale=method == "umeyama-scale")
    aligned = s * estimate @ R.T + t
    return aligned, {"rotation": R.tolist(), "translation": t.tolist(), "scale": s}


def no_pairs_reason(t_est: np.ndarray, t_gt: np.ndarray, max_gap: float | None, offset: float = 0.0) -> str:
    """Why no estimate stamp found a ground-truth partner, in one line."""
    if len(t_est) == 0 or len(t_gt) == 0:
        return f"no ATE: the {'estimate' if len(t_est) == 0 else 'ground truth'} is empty"
    gap = default_max_gap(t_gt) if max_gap is None else max_gap
    e0, e1 = float(np.min(t_est)) + offset, float(np.max(t_est)) + offset
    g0, g1 = float(np.min(t_gt)), float(np.max(t_gt))
    if e1 < g0 or e0 > g1:
        return (
            f"no ATE: the estimate spans {e0:.3f}-{e1:.3f} s, the ground truth {g0:.3f}-{g1:.3f} s: "
            "they do not overlap (is one clock offset? see --offset)"
        )
    return f"no ATE: every estimate stamp falls in a ground-truth gap longer than {gap:.3g} s (see --max-gap)"
