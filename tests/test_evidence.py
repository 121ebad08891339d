"""The evidence study (eval/evidence_study.py): what it measures, on rows whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from data.sim import load_scenario, simulate_trajectory
from eval.evidence_study import PREDICTORS, cir_evidence, measure


def _rows(seed: int = 0) -> list[dict]:
    """Two changed-map recordings of 400 ranges on two anchors: a fifth of them novel (0.2-1 m)."""
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(2):
        novel = np.where(rng.random(400) < 0.2, rng.uniform(0.2, 1.0, 400), rng.normal(0.0, 0.02, 400))
        row = {"changed": True, "anchor": np.tile([1, 2], 200), "novel": novel}
        row.update({name: rng.random(400) for name in PREDICTORS})  # chance
        row["score"] = novel + rng.normal(0.0, 1e-3, 400)  # a perfect predictor of the size
        row["e_i"] = -novel  # perfectly wrong
        rows.append(row)
    rows.append({**rows[0], "changed": False, "score": rng.random(400)})  # nominal maps are not read
    return rows


def test_a_perfect_predictor_scores_one_and_chance_a_half() -> None:
    by = {r["predictor"]: r for r in measure(_rows())}
    assert by["score"]["auroc_pooled"] == pytest.approx(1.0) and by["score"]["auroc_per_anchor_median"] == 1.0
    assert by["score"]["spearman_size"] > 0.99 and by["score"]["anchor_pairs"] == 4
    assert by["e_i"]["auroc_pooled"] == pytest.approx(0.0) and by["e_i"]["spearman_size"] < -0.99
    assert abs(by["-kurtosis"]["auroc_pooled"] - 0.5) < 0.06 and abs(by["-kurtosis"]["spearman_size"]) < 0.15
    assert by["score"]["ranges"] == 800 and 100 < by["score"]["novel"] < 220


def test_the_cir_evidence_of_blocked_ranges() -> None:
    rec = simulate_trajectory(load_scenario("case-c"), 0, duration=30.0)
    ev = cir_evidence(rec)
    blocked = np.asarray(rec.ranges.los) == 0
    assert blocked.any() and (~blocked).any()
    # A blocked direct path: a larger first-path deficit, the strongest sample later after it, the
    # energy spread wider (flatter), the first path a smaller share of the peak (measured: 7.0 against
    # 2.1 dB, 5 against 1 samples, kurtosis 8.6 against 20.6, 0.71 against 1.0).
    for name, margin in (("fp deficit", 3.0), ("rise time", 2.0), ("-kurtosis", 5.0), ("fp share", 0.1)):
        assert np.median(ev[name][blocked]) > np.median(ev[name][~blocked]) + margin, name
