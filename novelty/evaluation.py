"""Measuring a detector: per-measurement detection (AUROC, AP) and the map KL of the paper's Table 3."""

from __future__ import annotations

import numpy as np
from sklearn.metrics import average_precision_score, roc_auc_score

from data.recording import Recording
from data.truth import range_errors
from novelty.detector import Scores
from novelty.kde import map_kl
from novelty.maps import grid_maps

BIAS_THRESHOLD = 0.10  # a range counts as corrupted when |bias| exceeds this [m]


def detection(scores: np.ndarray, positive: np.ndarray) -> dict:
    """AUROC and average precision of ``scores`` for the boolean labels ``positive`` (NaN scores dropped)."""
    ok = np.isfinite(scores)
    y, s = positive[ok], scores[ok]
    out = {"n": int(ok.sum()), "positives": int(y.sum()), "auroc": float("nan"), "ap": float("nan")}
    if 0 < y.sum() < len(y):
        out["auroc"] = float(roc_auc_score(y, s))
        out["ap"] = float(average_precision_score(y, s))
    return out


def bias_detection(rec: Recording, scores: Scores, threshold: float = BIAS_THRESHOLD) -> dict:
    """How well e_i flags ranges whose |bias| exceeds ``threshold``."""
    err = range_errors(rec)
    if err is None:
        raise ValueError("bias detection needs truth (true_range or ground truth)")
    return detection(scores.score, np.abs(err) > threshold)


def map_divergence(rec: Recording, scores: Scores) -> float:
    """The paper's Table 3 entry: KL(truth map PDF || predicted e_total map PDF)."""
    maps = grid_maps(rec, scores)
    return map_kl(maps.points, maps.truth, maps.e_total)


def link_split_detection(
    rec: Recording, variant: str, splits: int = 5, train_fraction: float = 0.6, seed: int = 0, **detector_kwargs
) -> dict:
    """Static labelled links (Kolakowski): train on a share of the LOS links, score all other links.

    Splits are by link, never by sample: a test link was never seen in training. Returns the mean
    and spread over ``splits`` random splits of AUROC for LOS vs NLOS and LOS vs NDP NLOS.
    """
    from novelty.detector import EPSNoDe

    r = rec.ranges
    if "channel" not in r or "link_id" not in r:
        raise ValueError("link detection needs 'channel' and 'link_id' columns (a Kolakowski import)")
    los_links = np.unique(r.link_id[r.channel == 0])
    rng = np.random.default_rng(seed)
    out: dict[str, list[float]] = {"los_vs_nlos": [], "los_vs_ndp": []}
    for k in range(splits):
        train_links = rng.choice(los_links, int(round(train_fraction * len(los_links))), replace=False)
        train_rows = np.isin(r.link_id, train_links)
        det = EPSNoDe(variant, seed=seed + k, **detector_kwargs).fit(rec.subset(train_rows))
        test = rec.subset(~train_rows)
        s = det.score_recording(test).score
        ch = test.ranges.channel
        for name, other in (("los_vs_nlos", 1), ("los_vs_ndp", 2)):
            m = (ch == 0) | (ch == other)
            out[name].append(detection(s[m], ch[m] == other)["auroc"])
    return {name: {"mean": float(np.mean(v)), "std": float(np.std(v)), "splits": v} for name, v in out.items()}
