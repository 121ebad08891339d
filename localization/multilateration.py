"""Gauss-Newton multilateration (2-D position, known tag height), vectorised over many epochs.

Used to initialise and re-initialise the filter, as the multilateration-only baseline, and for the
classical ``residual`` score: the leave-one-anchor-out residual of each range.
"""

from __future__ import annotations

import math

import numpy as np

from localization import jit
from localization.jit import kernel

# Gauss-Newton stops once a step moves the fix less than this in x and in y [m]: converging
# quadratically, it is then at its least-squares point to the last bits (the next step would be ~1e-18).
STEP_TOLERANCE = 1e-9


def gauss_newton(
    anchors: np.ndarray,
    ranges: np.ndarray,
    tag_height: float,
    x0: np.ndarray,
    iterations: int = 10,
    mask: np.ndarray | None = None,
    follow: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares positions for E epochs.

    anchors (n, 3); ranges (E, n) with NaN for missing; x0 (E, 2) start points; ``mask`` (E, n)
    excludes anchors. Each epoch takes up to ``iterations`` steps, until one is below
    ``STEP_TOLERANCE``. ``follow`` > 0: epochs in time order, each starting from the one before's fix
    where that fit its ranges (RMS residual below ``follow``) rather than from its x0 - the epochs of
    consecutive ranges share all ranges but one, and two or three steps reach the fix, where one from
    afar takes six to ten. Returns positions (E, 2) and the RMS residual per epoch. Compiled where the
    filter's loop is (:func:`localization.jit.runs_compiled`), interpreted for a few epochs.
    """
    x = np.array(x0, float, copy=True, order="C").reshape(-1, 2)
    rms = np.empty(len(x))
    r = np.asarray(ranges, float) if mask is None else np.where(mask, ranges, np.nan)  # NaN: not used

    run = _gauss_newton.native if jit.runs_compiled(len(x)) else _gauss_newton.python
    run(np.ascontiguousarray(anchors, float), np.ascontiguousarray(r).reshape(len(x), -1), float(tag_height),
        x, int(iterations), rms, float(follow))  # fmt: skip
    return x, rms


@kernel(inline=True)
def _pairwise_sum(terms, k, lo, n):
    """sum(terms[lo : lo + n, k]) as numpy's ``np.sum`` adds a row - one by one below 8 terms, in
    eight partial sums up to 128, by halves past that - so that the compiled fixes are numpy's to
    the bit."""
    return _pairwise_block(terms, k, lo, n) if n <= 128 else _pairwise_halves(terms, k, lo, n)


@kernel(error_model="numpy")
def _pairwise_halves(terms, k, lo, n):
    """numpy's split of a long sum into halves (a multiple of 8 first), walked with a stack of its
    own: numba's cache does not keep a function that calls itself."""
    los, ns, stage = np.empty(64, np.int64), np.empty(64, np.int64), np.zeros(64, np.int64)
    left = np.empty(64)
    top, los[0], ns[0] = 0, lo, n
    value = 0.0  # what the last finished part summed to
    while top >= 0:
        m = ns[top]
        half = m // 2 - (m // 2) % 8
        if stage[top] == 0 and m <= 128:
            value = _pairwise_block(terms, k, los[top], m)
            top -= 1
        elif stage[top] == 0:  # the left half first
            stage[top] = 1
            top += 1
            los[top], ns[top], stage[top] = los[top - 1], half, 0
        elif stage[top] == 1:  # the left half done: the right one
            left[top], stage[top] = value, 2
            top += 1
            los[top], ns[top], stage[top] = los[top - 1] + half, m - half, 0
        else:
            value = left[top] + value
            top -= 1
    return value


@kernel(inline=True)
def _pairwise_block(terms, k, lo, n):
    if n < 8:
        s = 0.0
        for i in range(lo, lo + n):
            s += terms[i, k]
        return s
    r0, r1, r2, r3 = terms[lo, k], terms[lo + 1, k], terms[lo + 2, k], terms[lo + 3, k]
    r4, r5, r6, r7 = terms[lo + 4, k], terms[lo + 5, k], terms[lo + 6, k], terms[lo + 7, k]
    i = 8
    while i < n - n % 8:
        r0 += terms[lo + i, k]
        r1 += terms[lo + i + 1, k]
        r2 += terms[lo + i + 2, k]
        r3 += terms[lo + i + 3, k]
        r4 += terms[lo + i + 4, k]
        r5 += terms[lo + i + 5, k]
        r6 += terms[lo + i + 6, k]
        r7 += terms[lo + i + 7, k]
        i += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        s += terms[lo + i, k]
        i += 1
    return s


@kernel(error_model="numpy")
def _gauss_newton(anchors, ranges, tag_height, x, iterations, rms, follow):
    """In place: x (E, 2) moved by Gauss-Newton steps from where it is (or, with ``follow``, from the
    epoch before's fix: :func:`gauss_newton`), rms (E,) the RMS residual at the end; ranges (E, n),
    NaN where an anchor is not used.

    Below eight anchors numpy's sums add one term after the other, as the registers do here; from
    eight on the terms are kept and added in numpy's order (:func:`_pairwise_sum`)."""
    n = anchors.shape[0]
    dz2, r, w = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        d = tag_height - anchors[i, 2]
        dz2[i] = d * d
    terms = np.empty((n, 5))  # per anchor: jx^2, jx jy, jy^2, jx res, jy res
    for e in range(x.shape[0]):
        for i in range(n):
            heard = math.isfinite(ranges[e, i])
            r[i], w[i] = (ranges[e, i], 1.0) if heard else (0.0, 0.0)
        x0, x1 = x[e, 0], x[e, 1]
        if follow > 0 and e > 0 and rms[e - 1] < follow:
            x0, x1 = x[e - 1, 0], x[e - 1, 1]
        for _ in range(iterations):
            a = b = c = gx = gy = 0.0
            for i in range(n):
                dx, dy = x0 - anchors[i, 0], x1 - anchors[i, 1]
                pred = math.sqrt(dx * dx + dy * dy + dz2[i])
                inv = w[i] / max(pred, 1e-6)
                jx, jy = dx * inv, dy * inv  # the Jacobian's row, zero for an unused anchor
                res = (r[i] - pred) * w[i]
                if n < 8:
                    a, b, c, gx, gy = a + jx * jx, b + jx * jy, c + jy * jy, gx + jx * res, gy + jy * res
                else:
                    terms[i, 0], terms[i, 1], terms[i, 2] = jx * jx, jx * jy, jy * jy
                    terms[i, 3], terms[i, 4] = jx * res, jy * res
            if n >= 8:
                a, b, c = _pairwise_sum(terms, 0, 0, n), _pairwise_sum(terms, 1, 0, n), _pairwise_sum(terms, 2, 0, n)
                gx, gy = _pairwise_sum(terms, 3, 0, n), _pairwise_sum(terms, 4, 0, n)
            # The 2x2 normal equations, solved in closed form (a tiny ridge keeps them regular).
            a += 1e-9
            c += 1e-9
            det = a * c - b * b
            step0, step1 = (c * gx - b * gy) / det, (a * gy - b * gx) / det
            x0 += step0
            x1 += step1
            if abs(step0) < STEP_TOLERANCE and abs(step1) < STEP_TOLERANCE:
                break
        x[e, 0], x[e, 1] = x0, x1
        used = 0
        for i in range(n):
            dx, dy = x0 - anchors[i, 0], x1 - anchors[i, 1]
            d = r[i] - math.sqrt(dx * dx + dy * dy + dz2[i])
            terms[i, 0] = d * d if w[i] > 0 else 0.0
            used += w[i] > 0
        rms[e] = math.sqrt(_pairwise_sum(terms, 0, 0, n) / max(used, 1))


def gauss_newton_3d(
    anchors: np.ndarray, ranges: np.ndarray, x0: np.ndarray, iterations: int = 15, follow: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares 3-D positions for E epochs, where the tag's height is not known: as
    :func:`gauss_newton` (ranges (E, n), NaN for missing; x0 (E, 3); the step tolerance and
    ``follow``), from four anchors on. Returns positions (E, 3), the RMS residual, and each fix's
    height dilution sqrt((J^T J)^-1_zz): the height's sd per metre of range noise (anchors nearly
    at one height see the height poorly, and not at all in their own plane)."""
    x = np.array(x0, float, copy=True, order="C").reshape(-1, 3)
    rms, z_dop = np.empty(len(x)), np.empty(len(x))
    run = _gauss_newton_3d.native if jit.runs_compiled(len(x)) else _gauss_newton_3d.python
    r = np.ascontiguousarray(ranges, float).reshape(len(x), -1)
    run(np.ascontiguousarray(anchors, float), r, x, int(iterations), rms, z_dop, float(follow))
    return x, rms, z_dop


@kernel(error_model="numpy")
def _gauss_newton_3d(anchors, ranges, x, iterations, rms, z_dop, follow):
    """In place, as :func:`_gauss_newton` in three dimensions (the 3x3 normal equations by their
    adjugate, with the same tiny ridge)."""
    n = anchors.shape[0]
    for e in range(x.shape[0]):
        p0, p1, p2 = x[e, 0], x[e, 1], x[e, 2]
        if follow > 0 and e > 0 and rms[e - 1] < follow:
            p0, p1, p2 = x[e - 1, 0], x[e - 1, 1], x[e - 1, 2]
        izz = math.inf
        steps, done = 0, False
        while True:  # each pass measures the fix where it is, then steps unless done
            a00 = a01 = a02 = a11 = a12 = a22 = g0 = g1 = g2 = ss = 0.0
            used = 0
            for i in range(n):
                r = ranges[e, i]
                if not math.isfinite(r):
                    continue
                d0, d1, d2 = p0 - anchors[i, 0], p1 - anchors[i, 1], p2 - anchors[i, 2]
                pred = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                inv = 1.0 / max(pred, 1e-6)
                j0, j1, j2 = d0 * inv, d1 * inv, d2 * inv
                res = r - pred
                a00 += j0 * j0
                a01 += j0 * j1
                a02 += j0 * j2
                a11 += j1 * j1
                a12 += j1 * j2
                a22 += j2 * j2
                g0 += j0 * res
                g1 += j1 * res
                g2 += j2 * res
                ss += res * res
                used += 1
            a00 += 1e-9
            a11 += 1e-9
            a22 += 1e-9
            c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
            c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
            det = a00 * c00 + a01 * c01 + a02 * c02
            izz = c22 / det
            rms[e] = math.sqrt(ss / max(used, 1))
            if done or steps == iterations:
                break
            s0 = (c00 * g0 + c01 * g1 + c02 * g2) / det
            s1 = (c01 * g0 + c11 * g1 + c12 * g2) / det
            s2 = (c02 * g0 + c12 * g1 + c22 * g2) / det
            p0, p1, p2 = p0 + s0, p1 + s1, p2 + s2
            steps += 1
            done = abs(s0) < STEP_TOLERANCE and abs(s1) < STEP_TOLERANCE and abs(s2) < STEP_TOLERANCE
        x[e, 0], x[e, 1], x[e, 2] = p0, p1, p2
        z_dop[e] = math.sqrt(max(izz, 0.0))


# Two fixes more than MIRROR_DISTANCE apart are told apart by one epoch's ranges when their sums of
# squared residuals differ by more than MIRROR_EVIDENCE sigma^2. Chosen on the nominal maps of
# generated rooms 20-199 (gating, seed 0; neither tuning nor report rooms): filters lost for good
# (ATE > 0.5 m) 14 of 180 with Gauss-Newton from the centroid alone; with 9, 25 and 16 sigma^2:
# 3, 3 and 1 (room-052, lost before too), and with 16 no room worse than before.
MIRROR_DISTANCE = 1.0  # [m]
MIRROR_EVIDENCE = 16.0
# Only anchors near a line leave a fix a mirror image: their spread across the line below this share
# of their spread along it (those 14 rooms: 0.002-0.12; the built-in office: 0.83). Elsewhere one
# start from the centroid, as ever.
MIRROR_LINE = 0.25
# A fix starts from the one before it where that one's RMS residual was below this many sigma (the
# kernel's self-consistency bound): from a fix that an NLoS range dragged off it starts afresh.
FOLLOW_SIGMAS = 3.0


def _anchor_line(anchors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """The anchors' (x, y) centroid, singular values and directions about it, and whether they lie
    near one line (spread across it below ``MIRROR_LINE`` of their spread along it)."""
    xy = np.asarray(anchors, float)[:, :2]
    c = xy.mean(axis=0)
    _, sv, vt = np.linalg.svd(xy - c, full_matrices=False)
    return c, sv, vt, bool(len(sv) >= 2 and sv[1] < MIRROR_LINE * sv[0])


def mirror_line(anchors: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The line the anchors lie near in (x, y), as its point (their centroid) and unit direction;
    None where they do not (``MIRROR_LINE``)."""
    c, _, vt, near = _anchor_line(anchors)
    return (c, vt[0]) if near else None


def mirror_warning(anchors: np.ndarray, anchor_ids: np.ndarray) -> str | None:
    """One line saying that the anchors lie near one line in (x, y), so that a fix's mirror image
    across it fits the ranges as well (:func:`multistart_fix`), or None where they do not."""
    _, sv, _, near = _anchor_line(anchors)
    if not near:
        return None
    along, across = (float(v) / np.sqrt(len(anchors)) for v in sv[:2])
    ids = ", ".join(str(i) for i in np.asarray(anchor_ids))
    return (
        f"anchors {ids} lie near one line ({across:.2f} m RMS across it, {along:.2f} m along): the tag's mirror "
        "image across it fits the ranges almost as well: the filter weighs its mirror image against it on every "
        "range and turns to it when the ranges say so (side_flips); diagnostics.csv marks the ranges while the "
        "side is undecided (side_open = 1) and those whose own fix could not tell (ambiguous = 1)"
    )


def _chained_starts(
    first: np.ndarray, n: int, start: tuple[np.ndarray, float] | None, sigma: float
) -> tuple[np.ndarray, float]:
    """Start points for ``n`` epochs in a chain, and the chain's ``follow`` bound: each epoch from
    the fix before it where that one was self-consistent (``FOLLOW_SIGMAS`` sigma), the first from
    ``start`` (the fix before these epochs, and its RMS residual) if it was, else from ``first``."""
    x0 = np.tile(first, (n, 1))
    if start is not None and start[1] < FOLLOW_SIGMAS * sigma:
        x0[0] = start[0]
    return x0, FOLLOW_SIGMAS * sigma


def multistart_fix(
    anchors: np.ndarray,
    ranges: np.ndarray,
    tag_height: float,
    sigma: float,
    prior: np.ndarray | None = None,
    fresh: np.ndarray | None = None,
    start: tuple[np.ndarray, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`gauss_newton` fixes from the anchors' centroid and from either side of the line they
    spread along: per epoch the fix, its RMS residual, whether it is ambiguous (another fix, far
    from it, that the ranges cannot tell from it), and the last unambiguous fix of the ``fresh``
    epochs (else ``prior``).

    Anchors close to a line in (x, y) - all on one wall - leave every fix a mirror image across that
    line that fits the ranges almost as well, and Gauss-Newton from their centroid converges on
    either (room-008 of the report rooms: a third of its epochs, and the filter started and
    restarted 14 m outside the room). How well the two fit is the only evidence of the side: where
    their sums of squared residuals differ by more than ``MIRROR_EVIDENCE`` sigma^2 the better wins.
    Else the epoch is ambiguous (three anchors on a wall always are), and its fix is the one nearest
    the last unambiguous fix before it (``prior``: the one before these epochs), or without one the
    centroid start's. Where every start converges on one point the fix is the centroid start's, to
    the bit. Anchors spread in both directions (``MIRROR_LINE``) get one start only, the epochs in
    a chain (``gauss_newton``'s ``follow``; ``start``: the fix before them and its RMS residual).
    """
    n = len(ranges)
    n_used = np.sum(np.isfinite(ranges), axis=1)
    c, sv, vt, near = _anchor_line(anchors)
    if not near:
        x0, follow = _chained_starts(c, n, start, sigma)
        fix, rms = gauss_newton(anchors, ranges, tag_height, x0, follow=follow)
        return fix, rms, np.zeros(n, bool), prior
    reach = max(1.0, float(sv[0]) / np.sqrt(len(anchors)))  # the anchors' RMS extent along their line
    starts = (c, c + reach * vt[-1], c - reach * vt[-1])
    runs = [gauss_newton(anchors, ranges, tag_height, np.tile(x0, (n, 1))) for x0 in starts]
    fixes = np.stack([f for f, _ in runs])  # (3, E, 2)
    rmss = np.stack([r for _, r in runs])
    ssr = rmss * rmss * n_used / sigma**2  # in sigma^2
    e = np.arange(n)
    best = np.argmin(ssr, axis=0)
    far = np.linalg.norm(fixes - fixes[best, e][None], axis=2) > MIRROR_DISTANCE
    ambiguous = (far & (ssr - ssr[best, e][None] < MIRROR_EVIDENCE)).any(axis=0)
    best[~far[0]] = 0  # the centroid's own fix wherever it is in the best one's basin
    # Ambiguous epochs follow the side the last unambiguous one showed (fresh epochs only, in order).
    sure = ~ambiguous & (np.ones(n, bool) if fresh is None else fresh)
    last = np.maximum.accumulate(np.where(sure, e, -1))
    near = np.full((n, 2), np.nan)
    near[last >= 0] = fixes[best[last[last >= 0]], last[last >= 0]]
    if prior is not None:
        near[last < 0] = prior
    follow = ambiguous & np.isfinite(near[:, 0])
    side = np.argmin(np.linalg.norm(fixes - near[None], axis=2), axis=0)
    best[follow] = side[follow]
    best[ambiguous & ~follow] = 0
    k = np.flatnonzero(sure)
    last_sure = fixes[best[k[-1]], k[-1]] if len(k) else prior
    return fixes[best, e], rmss[best, e], ambiguous, last_sure


# Where the tag's height is not known, its first fix starts this far below the anchors' mean height:
# anchors hang high, tags move below them, and anchors nearly at one height leave a mirror image of
# the fix above their plane that fits as well (Gauss-Newton stays on the side it starts on).
BELOW_ANCHORS = 1.0  # [m]


def fix_3d(
    anchors: np.ndarray, ranges: np.ndarray, sigma: float, start: tuple[np.ndarray, float] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3-D fixes where the tag's height is not known (:func:`gauss_newton_3d`), the epochs in a chain
    as :func:`multistart_fix`'s (``start``: the fix before them and its RMS residual), the first
    from below the anchors (``BELOW_ANCHORS``). Returns positions (E, 3), RMS residuals, and each
    height's variance: (the RMS, at least 0.1 m, as a start takes it) times the height dilution,
    squared."""
    a = np.asarray(anchors, float)
    below = np.array([a[:, 0].mean(), a[:, 1].mean(), a[:, 2].mean() - BELOW_ANCHORS])
    x0, follow = _chained_starts(below, len(ranges), start, sigma)
    p, rms, z_dop = gauss_newton_3d(anchors, ranges, x0, follow=follow)
    return p, rms, (np.maximum(rms, 0.1) * z_dop) ** 2


def epoch_matrix(t: np.ndarray, slot: np.ndarray, values: np.ndarray, n_slots: int, window: float) -> np.ndarray:
    """For each row (rows in time order): the latest value of every slot at or before it, at most
    ``window`` s old (NaN otherwise), (n, n_slots) - ``data.epochs.latest_rows``' rows, in one pass."""

    out = np.empty((len(t), n_slots))
    run = _epoch_matrix.native if jit.runs_compiled(len(t)) else _epoch_matrix.python
    run(np.ascontiguousarray(t, float), np.ascontiguousarray(slot, np.int64), np.ascontiguousarray(values, float),
        float(window), out)  # fmt: skip
    return out


@kernel()
def _epoch_matrix(t, slot, values, window, out):
    last = np.full(out.shape[1], -1)
    for i in range(len(t)):
        last[slot[i]] = i
        for s in range(out.shape[1]):
            j = last[s]
            out[i, s] = values[j] if j >= 0 and t[i] - t[j] <= window else np.nan


def leave_one_out_residuals(anchors: np.ndarray, ranges: np.ndarray, tag_height: float, x0: np.ndarray) -> np.ndarray:
    """|r_i - ||p_(-i) - a_i||| for every epoch and anchor, p_(-i) fixed without anchor i (E, n).

    NaN where fewer than three other anchors are available (a 2-D fix needs three ranges).
    """
    e, n = ranges.shape
    out = np.full((e, n), np.nan)
    have = np.isfinite(ranges)
    dz = tag_height - anchors[:, 2]
    for i in range(n):
        mask = have.copy()
        mask[:, i] = False
        ok = have[:, i] & (mask.sum(axis=1) >= 3)
        if not ok.any():
            continue
        p, _ = gauss_newton(anchors, ranges[ok], tag_height, x0[ok], mask=mask[ok])
        pred = np.sqrt(np.sum((p - anchors[i, :2]) ** 2, axis=1) + dz[i] ** 2)
        out[ok, i] = np.abs(ranges[ok, i] - pred)
    return out
