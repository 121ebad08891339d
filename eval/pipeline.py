"""Glue between the detector and the localiser: scores -> the filter's small interface, and one run."""

from __future__ import annotations

from typing import TYPE_CHECKING

from data.recording import Recording
from localization.ekf import Config, RangeScores, Result, localize, range_sigma
from localization.multilateration import row_residual_scores
from localization.policies import calibrate_alpha, make_policy

if TYPE_CHECKING:  # torch loads only when a detector is really used
    from novelty.detector import EPSNoDe


def novelty_scores(det: EPSNoDe, rec: Recording) -> RangeScores:
    s = det.score_recording(rec)
    return RangeScores(s.score, s.residual)


def residual_alpha(nominal: Recording, sigma: float, window: float = 0.5) -> float:
    """Calibrate the residual policy on a nominal recording (same rule as the novelty policy)."""
    r = nominal.ranges
    scores = row_residual_scores(
        r.t, nominal.anchor_index(r.anchor_id), r.range, nominal.anchor_positions, nominal.tag_height, window
    )
    return calibrate_alpha(scores, sigma)


def run(
    rec: Recording,
    policy: str,
    detector: EPSNoDe | None = None,
    config: Config | None = None,
    alpha_residual: float = 1.0,
) -> Result:
    """Localise ``rec`` with ``policy``; the novelty policies read ``detector``'s scores.

    The novelty policy's alpha follows the documented rule from the detector's nominal held-out
    scores: alpha = sigma / p95.
    """
    chain = make_policy(policy)
    scores = None
    alpha_novelty = 1.0
    if chain.score_source == "novelty":
        if detector is None:
            from data.errors import UserError

            raise UserError(f"policy '{policy}' needs a novelty model (--model)")
        scores = novelty_scores(detector, rec)
        alpha_novelty = range_sigma(rec, config) / max(detector.nominal_p95_, 1e-6)
    return localize(rec, make_policy(policy, alpha_novelty, alpha_residual), scores, config)
