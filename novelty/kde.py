"""The paper's quantitative comparison: heat maps -> PDFs by kernel density estimation -> KL divergence.

A heat map assigns a value to each grid point; its PDF is the Gaussian KDE of the grid points
weighted by those values (scipy's ``gaussian_kde``, Scott's bandwidth), evaluated on a grid four
times finer than the map's and normalised to sum to one. D_KL(P || Q) = sum p log(p / q), with P
the ground truth (true mean |range error| per point) and Q the prediction (mean e_total).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import gaussian_kde

_EPS = 1e-12


def map_pdf(points: np.ndarray, values: np.ndarray, refine: int = 4) -> np.ndarray:
    """Discrete PDF (sums to 1) of a heat map, on a grid ``refine`` times finer over the same area."""
    values = np.nan_to_num(np.asarray(values, float), nan=0.0)
    values = np.clip(values, 0.0, None)
    if values.sum() <= 0:
        values = np.ones_like(values)  # an all-zero map carries no location: uniform
    xs, ys = np.unique(points[:, 0]), np.unique(points[:, 1])
    fx = np.linspace(xs.min(), xs.max(), refine * (len(xs) - 1) + 1)
    fy = np.linspace(ys.min(), ys.max(), refine * (len(ys) - 1) + 1)
    gx, gy = np.meshgrid(fx, fy)
    kde = gaussian_kde(points.T, weights=values / values.sum())
    pdf = kde(np.vstack([gx.ravel(), gy.ravel()]))
    return pdf / pdf.sum()


def kl_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """D_KL(P || Q) of two discrete distributions on the same support (>= 0)."""
    p = np.asarray(p, float) + _EPS
    q = np.asarray(q, float) + _EPS
    p, q = p / p.sum(), q / q.sum()
    return float(np.sum(p * np.log(p / q)))


def map_kl(points: np.ndarray, truth: np.ndarray, predicted: np.ndarray) -> float:
    """KL divergence between the PDFs of the ground-truth map and the predicted map."""
    return kl_divergence(map_pdf(points, truth), map_pdf(points, predicted))
