"""What the filter loop reads of each row: odometry rows as its buffer, range rows with their
multilateration fix and the policy's per-range columns; and the classical ``residual`` scorer."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from data.calibration import ScoreScale, calibrate, synthetic_biases
from data.plugins import Registry
from data.recording import Recording, Table, id_slots, tag_slots
from localization import kernel
from localization.multilateration import epoch_matrix, fix_3d, leave_one_out_residuals, multistart_fix
from localization.policies import Chain, PolicyInputs, oracle_truth, require_scores

# The range std [m] where neither the user nor the recording (``range_variance``) gives one.
DEFAULT_SIGMA = 0.05


def odometry_buffer(odo: Table) -> np.ndarray:
    """The compiled loop's odometry rows (see ``kernel``) from an odometry table, wheel or (v, omega) form."""
    n = len(odo)
    buf = np.zeros((n, kernel.N_ODO))
    buf[:, kernel.O_T] = odo.t
    if "v_right" in odo:
        vr, vl, b = odo.v_right, odo.v_left, odo.wheel_base
        var_r = odo.var_right if "var_right" in odo else np.full(n, 1e-4)
        var_l = odo.var_left if "var_left" in odo else np.full(n, 1e-4)
        with np.errstate(all="ignore"):
            # v = (vr + vl) / 2, omega = (vr - vl) / b; variances propagated through that linear map.
            v, w = 0.5 * (vr + vl), (vr - vl) / b
            cols = (v, w, 0.25 * (var_r + var_l), (var_r + var_l) / b**2, 0.5 * (var_r - var_l) / b)
        ok = np.all(np.isfinite(np.column_stack([vr, vl, b, var_r, var_l])), axis=1) & (b > 0)
    else:
        var_v = odo.var_v if "var_v" in odo else np.full(n, 1e-4)
        var_w = odo.var_omega if "var_omega" in odo else np.full(n, 1e-3)
        cols = (odo.v, odo.omega, var_v, var_w, np.zeros(n))
        ok = np.all(np.isfinite(np.column_stack(cols[:4])), axis=1)
    for k, c in zip((kernel.O_V, kernel.O_W, kernel.O_VAR_V, kernel.O_VAR_W, kernel.O_COV), cols, strict=True):
        buf[:, k] = c
    buf[:, kernel.O_OK] = ok
    return buf


@dataclass(frozen=True)
class RangeRows:
    """Range rows as the scorers see them: the table (with context rows in front), each row's anchor
    slot (-1 unknown), the latest range of every anchor at that row (n, anchors; NaN: none fresh),
    and the multilateration fix of those ranges where three or more anchors are fresh."""

    table: Table
    slot: np.ndarray
    epochs: np.ndarray
    enough: np.ndarray
    fixes: np.ndarray  # (n, 2), NaN where not enough
    fix_rms: np.ndarray
    anchors: np.ndarray
    tag_height: float
    # The same over the longer init window, where the epoch window has too few anchors (else a copy).
    window_enough: np.ndarray
    window_fixes: np.ndarray
    window_rms: np.ndarray
    ambiguous: np.ndarray  # the epoch window's fix has a mirror image the ranges cannot tell from it
    # Each fix's tag height and its variance [m, m^2]: fitted (``gauss_newton_3d``) where the height
    # is not known, else the known height with no variance; the same over the init window.
    heights: np.ndarray  # (n, 2)
    window_heights: np.ndarray


# A scorer gives each range row's error estimate [m] (NaN: none): the small interface to any detector.
Scorer = Callable[[RangeRows], np.ndarray]


@dataclass(frozen=True)
class ResidualScorer:
    """The classical score: each range's leave-one-anchor-out multilateration residual, mapped to
    metres by ``scale`` (:func:`residual_calibration`; the default reads the residual as metres)."""

    scale: ScoreScale = ScoreScale()

    def __call__(self, rows: RangeRows) -> np.ndarray:
        return self.scale.error(self.raw(rows))

    @staticmethod
    def raw(rows: RangeRows) -> np.ndarray:
        score = np.full(len(rows.slot), np.nan)
        e = np.flatnonzero(rows.enough)
        if len(e):
            loo = leave_one_out_residuals(rows.anchors, rows.epochs[e], rows.tag_height, rows.fixes[e])
            score[e] = loo[np.arange(len(e)), rows.slot[e]]
        return score


# Every scorer that needs nothing but the range rows, by name: a policy reads one by that name
# (``ScoreInflation(name)``); an installed package adds its own (``data.plugins``). ``novelty`` is
# not here: it is a trained detector's (``eval.pipeline.scorers``), as is a calibrated ``residual``.
SCORERS: Registry[Callable[[], Scorer]] = Registry("epsnode.scorers", {"residual": ResidualScorer})


class RangeContext:
    """Turns range tables, chunk after chunk, into the compiled loop's range rows.

    Everything per row is causal and looks back at most one row per anchor (the latest, if fresh):
    the multilateration fix, the ``residual`` score, and the detector's vectors. So a chunk is
    prepared exactly as in one pass over the whole log by prepending the last row of every anchor
    seen so far, and dropping those rows again afterwards.
    """

    def __init__(
        self,
        anchors: np.ndarray,
        anchor_ids: np.ndarray,
        tag_height: float,
        window: float,
        chain: Chain,
        scorers: Mapping[str, Scorer] | None = None,
        init_window: float | None = None,
        tags: Table | None = None,
        sigma: float = DEFAULT_SIGMA,
        height_known: bool = True,
    ):
        self.tags = tags  # the recording's tags.csv (None: one tag)
        # Where the tag's height is not known, the fixes are 3-D (from four anchors on).
        self.height_known = height_known
        self.sigma = sigma  # the range std the fixes' evidence is weighed in (``multistart_fix``)
        self.scorers = {**{name: make() for name, make in SCORERS.items()}, **(scorers or {})}
        require_scores(chain, self.scorers)
        self.anchors = anchors
        self.anchor_ids = np.asarray(anchor_ids)
        self.tag_height = tag_height
        self.window = window
        self.init_window = max(init_window or window, window)
        self.chain = chain
        self.tail: Table | None = None
        self.last_sure: np.ndarray | None = None  # the last unambiguous fix (``multistart_fix``)
        self.last_fix: tuple[np.ndarray, float] | None = None  # the last fix and its RMS residual

    def rows(self, chunk: Table) -> RangeRows:
        """``chunk`` with the context rows in front, its fixes computed (the tail is not moved on,
        the last unambiguous fix is)."""
        rows = chunk if self.tail is None or not len(self.tail) else Table.concat([self.tail, chunk])
        slot = id_slots(self.anchor_ids, rows.anchor_id)
        fresh = np.arange(len(rows)) >= len(rows) - len(chunk)  # the context rows in front were seen
        m, enough, fixes, fix_rms, ambiguous, heights = self._fixes(rows, slot, self.window, fresh, fresh)
        w_enough, w_fixes, w_rms, w_heights = enough, fixes, fix_rms, heights
        if self.init_window > self.window and not enough[fresh].all():
            # Rows without a fix in the epoch window get one over the longer init window.
            lack = ~enough & fresh
            _, more, more_fixes, more_rms, _, more_h = self._fixes(rows, slot, self.init_window, lack, fresh, False)
            w_enough = enough | more
            w_fixes = np.where(enough[:, None], fixes, more_fixes)
            w_rms = np.where(enough, fix_rms, more_rms)
            w_heights = np.where(enough[:, None], heights, more_h)
        return RangeRows(
            rows, slot, m, enough, fixes, fix_rms, self.anchors, self.tag_height, w_enough, w_fixes, w_rms,
            ambiguous, heights, w_heights,
        )  # fmt: skip

    def _fixes(
        self,
        rows: Table,
        slot: np.ndarray,
        window: float,
        where: np.ndarray | None = None,
        fresh: np.ndarray | None = None,
        keep: bool = True,
    ):
        """Each row's latest range per anchor within ``window`` and, where three or more anchors
        have one (and ``where`` holds), their fix (``multistart_fix``), its RMS residual and whether
        it is ambiguous; ``keep``: remember the last unambiguous fix of the ``fresh`` rows, and the
        last fix, which the next chunk's first fix starts from (the context rows in front get none:
        what they would get is not used, and the chain of starts stays that of one pass)."""
        finite = (slot >= 0) & np.isfinite(rows.range)
        n = len(rows)
        m = np.full((n, len(self.anchors)), np.nan)
        idx = np.flatnonzero(finite)
        if len(idx):
            m[idx] = epoch_matrix(rows.t[idx], slot[idx], rows.range[idx], len(self.anchors), window)
        enough = np.sum(np.isfinite(m), axis=1) >= (3 if self.height_known else 4)
        if where is not None:
            enough &= where
        fixes = np.full((n, 2), np.nan)
        fix_rms = np.full(n, np.nan)
        ambiguous = np.zeros(n, bool)
        heights = np.column_stack([np.full(n, self.tag_height), np.zeros(n)])
        if enough.any():
            start = self.last_fix if keep else None
            if self.height_known:
                f = None if fresh is None else fresh[enough]
                fixes[enough], fix_rms[enough], ambiguous[enough], last = multistart_fix(
                    self.anchors, m[enough], self.tag_height, self.sigma, self.last_sure, f, start
                )
                last_fix = fixes[enough][-1]
            else:
                p, fix_rms[enough], z_var = fix_3d(self.anchors, m[enough], self.sigma, start)
                fixes[enough], heights[enough] = p[:, :2], np.column_stack([p[:, 2], z_var])
                last, last_fix = self.last_sure, p[-1]
            if keep:
                self.last_sure = last
                self.last_fix = (last_fix, fix_rms[enough][-1])
        return m, enough, fixes, fix_rms, ambiguous, heights

    def buffer(self, chunk: Table) -> np.ndarray:
        """Range rows of the compiled loop for ``chunk`` (see ``kernel``)."""
        n_tail = len(self.tail) if self.tail is not None else 0
        rows = self.rows(chunk)
        finite = (rows.slot >= 0) & np.isfinite(rows.table.range)
        truth = oracle_truth(rows.table)
        if self.chain.needs_truth:  # the oracle's check sees only the rows it would use
            truth = np.where(finite, truth, 0.0)
        inputs = PolicyInputs({s: self.scorers[s](rows) for s in self.chain.reads}, truth)
        extra, bias = self.chain.columns(inputs)
        buf = np.empty((len(rows.slot), kernel.N_RNG))
        buf[:, kernel.R_T] = rows.table.t
        buf[:, kernel.R_SLOT] = rows.slot
        buf[:, kernel.R_RANGE] = rows.table.range
        buf[:, kernel.R_SCORE] = self.chain.score(inputs)
        buf[:, kernel.R_EXTRA_VAR] = extra
        buf[:, kernel.R_BIAS] = bias
        buf[:, kernel.R_FIX_X : kernel.R_FIX_Y + 1] = rows.fixes
        buf[:, kernel.R_FIX_RMS] = rows.fix_rms
        buf[:, kernel.R_ENOUGH] = rows.enough.astype(float) + rows.ambiguous  # 2: an ambiguous fix (not bool OR)
        buf[:, kernel.R_WIN_X : kernel.R_WIN_Y + 1] = rows.window_fixes
        buf[:, kernel.R_WIN_RMS] = rows.window_rms
        buf[:, kernel.R_WIN_ENOUGH] = rows.window_enough
        buf[:, kernel.R_FIX_Z : kernel.R_FIX_Z_VAR + 1] = rows.heights
        buf[:, kernel.R_WIN_Z : kernel.R_WIN_Z_VAR + 1] = rows.window_heights
        buf[:, kernel.R_TAG] = tag_slots(self.tags, rows.table)
        # The next chunk's context: the last finite row of every anchor.
        last = [np.flatnonzero(finite & (rows.slot == s)) for s in range(len(self.anchors))]
        keep = np.array(sorted(int(ix[-1]) for ix in last if len(ix)), np.int64)
        self.tail = rows.table.select(keep)
        return buf[n_tail:]


def range_residual_scores(rec: Recording, window: float = 0.5) -> np.ndarray:
    """The raw ``residual`` score of every range row: its leave-one-anchor-out residual."""
    ctx = RangeContext(rec.anchor_positions, rec.anchor_ids, rec.tag_height, window, Chain([], "fixed"))
    return ResidualScorer.raw(ctx.rows(rec.ranges))


# Share of a nominal recording's ranges given a synthetic bias to calibrate the residual policy:
# the share of anchor entries the detector's training corruption hits (0.65 of the vectors, on
# average 2.5 of 4 anchors in each), so both score policies are calibrated on the same mix.
RESIDUAL_CALIBRATION_SHARE = 0.4


def residual_calibration(nominal: Recording, window: float = 0.5, seed: int = 0) -> ScoreScale:
    """The ``residual`` scorer's scale, fitted on a nominal recording by the rule of
    :func:`data.calibration.calibrate`: q95 of its clean scores, and the slope of known synthetic
    biases on the excess scores of the same recording with those biases added."""
    clean = range_residual_scores(nominal, window)
    bias = synthetic_biases(np.random.default_rng(seed), len(nominal.ranges), RESIDUAL_CALIBRATION_SHARE)
    biased = replace(nominal, ranges=nominal.ranges.with_columns(range=nominal.ranges.range + bias))
    return calibrate(clean, range_residual_scores(biased, window), bias)
