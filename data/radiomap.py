"""The nominal radio map: each anchor's mean range error as a function of where the tag is.

Multipath and the room's own NLoS links (a desk between the robot and an anchor) bias a range by
an amount that belongs to the place: the same anchor, the same spot, the same few centimetres,
day after day. The filter cannot average such an error away - it persists for as long as the robot
is there, and the filter takes it as news with every range (its NEES on the generated rooms' nominal
maps was in band 65 % of the time). Nominal recordings with ground truth show it: their range
minus the true distance, at the tag's true position. :func:`fit_radio_map` smooths those errors
into one grid per anchor; the filter subtracts the map's value at its own estimate of the tag's
position from every range (the ``map`` policy, ``localization.kernel``), and what is left is the
part of the error that is new - which is what the filter's sigma is for, and what a novelty detector
looks for.

The smoother is a Nadaraya-Watson kernel estimate with shrinkage: at a cell c,
b(c) = sum_j K(c - p_j) e_j / (sum_j K(c - p_j) + n0 K(0)), K a Gaussian of ``bandwidth``, so a cell
with few training ranges near it is pulled towards no correction, and a place never visited gets
none. The grid is 2-D (the tag's x, y; a ground robot's tag height does not change).

The map also knows where it knows. Read as a Bayesian estimate - the place's bias b drawn from
N(0, tau^2), each nearby training range an observation of it - the shrinkage above is the posterior
mean, and the posterior variance is tau^2 n0 / (n + n0), n = sum_j K(c - p_j) / K(0) the survey's
density at c in ranges (``density``). tau^2 is each anchor's bias spread (``spread``): the mean
square of the unshrunk kernel mean at its training ranges - the place's own error, without the noise
the kernel averages away. :meth:`RadioMap.variance` is that grid; with the ``map-var`` policy the
filter adds it to R where it subtracts the correction (``kernel.range_update``), so a range at a
place the survey never went keeps the anchor's whole bias spread beside the told sigma.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from data.errors import UserError
from data.recording import Recording, id_slots
from data.truth import range_errors, ranging_tag_positions

# Chosen on the tuning rooms (eval/configs/rooms-tuning.toml; see eval/docs/results.md): the
# simulator's diffuse multipath is static over about 25 cm, the filter's position error a few cm.
BANDWIDTH = 0.15  # [m], the kernel's standard deviation
SPACING = 0.05  # [m], the grid's cell
PRIOR_RANGES = 5.0  # n0: how many ranges of zero error a cell's estimate starts from


@dataclass(frozen=True)
class RadioMap:
    """One grid of range corrections [m] per anchor: ``bias[k, i, j]`` at the tag position
    ``origin + (i, j) * spacing`` for anchor ``anchor_ids[k]``; read bilinearly, edges held. Beside
    it the survey's ``density`` [ranges] per cell and each anchor's ``spread`` tau^2 [m^2], which
    give the correction's variance (:meth:`variance`, the module docstring). Without them (a map
    built by hand) the map is taken as exact: density infinite, spread 0."""

    anchor_ids: np.ndarray  # (n_anchors,)
    origin: np.ndarray  # (2,) x, y of cell (0, 0) [m]
    spacing: float
    bias: np.ndarray  # (n_anchors, nx, ny)
    density: np.ndarray | None = None  # (n_anchors, nx, ny): kernel-weighted training ranges near the cell
    spread: np.ndarray | None = None  # (n_anchors,): tau^2, each anchor's bias spread [m^2]
    prior_ranges: float = PRIOR_RANGES

    def __post_init__(self) -> None:
        b = np.asarray(self.bias)
        if b.ndim != 3 or b.shape[0] != len(self.anchor_ids) or min(b.shape[1:], default=0) < 2:
            raise UserError(f"radio map: bias grid of shape {b.shape} for {len(self.anchor_ids)} anchors")
        if not (np.isfinite(self.spacing) and self.spacing > 0) or not np.all(np.isfinite(b)):
            raise UserError("radio map: spacing and biases must be finite (spacing > 0)")
        if (self.density is None) != (self.spread is None):
            raise UserError("radio map: a density grid and a spread come together")
        if self.density is not None:
            d, v = np.asarray(self.density), np.asarray(self.spread)
            if d.shape != b.shape or v.shape != (len(self.anchor_ids),):
                raise UserError(f"radio map: density {d.shape} and spread {v.shape} for a bias grid of {b.shape}")
            if not (np.all(d >= 0) and np.all(v >= 0) and np.all(np.isfinite(v)) and self.prior_ranges >= 0):
                raise UserError("radio map: density, spread and prior_ranges must be finite and non-negative")

    def variance(self) -> np.ndarray:
        """(n_anchors, nx, ny): the correction's variance [m^2], tau^2 n0 / (n + n0) (zeros without a density)."""
        if self.density is None:
            return np.zeros(self.bias.shape)
        n0, n = self.prior_ranges, np.asarray(self.density)
        share = np.divide(n0, n + n0, out=np.ones(n.shape), where=n + n0 > 0)  # no prior, no ranges: all prior
        return np.asarray(self.spread)[:, None, None] * share

    def for_anchors(self, anchor_ids: np.ndarray, grid: np.ndarray | None = None) -> np.ndarray:
        """A grid (default: the corrections) in the order of ``anchor_ids`` (a recording's): zeros
        for an anchor the map lacks."""
        g = self.bias if grid is None else grid
        slot = id_slots(self.anchor_ids, np.asarray(anchor_ids))
        out = np.zeros((len(slot), *g.shape[1:]))
        out[slot >= 0] = g[slot[slot >= 0]]
        return out

    def covered(self, anchor: int | None = None) -> float:
        """The share of the grid's area where the correction rests more on the survey than on the
        prior (density >= n0: its variance below half of tau^2) - every anchor's, or the one at
        index ``anchor``; 1 without a density."""
        if self.density is None:
            return 1.0
        known = np.asarray(self.density) >= self.prior_ranges
        return float(np.mean(np.all(known, axis=0) if anchor is None else known[anchor]))

    def at(self, anchor_ids: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The correction of each (anchor, tag position) [m]: the same bilinear read as the filter's
        (``kernel.map_value``); 0 for an anchor the map lacks."""
        slot = id_slots(self.anchor_ids, np.asarray(anchor_ids))
        nx, ny = self.bias.shape[1:]
        u = np.clip((np.asarray(x, float) - self.origin[0]) / self.spacing, 0, nx - 1)
        v = np.clip((np.asarray(y, float) - self.origin[1]) / self.spacing, 0, ny - 1)
        i, j = np.minimum(u.astype(int), nx - 2), np.minimum(v.astype(int), ny - 2)
        fu, fv = u - i, v - j
        g, k = self.bias, np.maximum(slot, 0)
        low = g[k, i, j] * (1 - fu) + g[k, i + 1, j] * fu
        high = g[k, i, j + 1] * (1 - fu) + g[k, i + 1, j + 1] * fu
        return np.where(slot >= 0, low * (1 - fv) + high * fv, 0.0)

    def state(self) -> dict:
        s = {
            "anchor_ids": np.asarray(self.anchor_ids),
            "origin": np.asarray(self.origin, float),
            "spacing": float(self.spacing),
            "bias": np.asarray(self.bias, float),
            "prior_ranges": float(self.prior_ranges),
        }
        if self.density is not None:
            s["density"], s["spread"] = np.asarray(self.density, float), np.asarray(self.spread, float)
        return s

    @classmethod
    def from_state(cls, s: dict) -> RadioMap:
        origin, bias = np.asarray(s["origin"], float), np.asarray(s["bias"], float)
        density = None if "density" not in s else np.asarray(s["density"], float)
        spread = None if "spread" not in s else np.asarray(s["spread"], float)
        n0 = float(s["prior_ranges"])
        return cls(np.asarray(s["anchor_ids"]), origin, float(s["spacing"]), bias, density, spread, n0)


def map_samples(rec: Recording) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a radio map learns from one recording, for each range whose error ground truth tells
    (``data.truth.range_errors``): its anchor id, the tag's true x and y (lever arm included), and
    its range minus the true distance."""
    pos = ranging_tag_positions(rec)
    if pos is None:
        raise UserError(f"{rec.meta.get('name', 'recording')}: a radio map needs ground truth")
    e = range_errors(rec)
    known = np.isfinite(e) & np.isfinite(pos[:, 0])
    return rec.ranges.anchor_id[known], pos[known, 0], pos[known, 1], e[known]


def fit_radio_map(
    nominal: Sequence[Recording],
    bandwidth: float = BANDWIDTH,
    spacing: float = SPACING,
    prior_ranges: float = PRIOR_RANGES,
) -> RadioMap:
    """The radio map of nominal recordings with ground truth (see the module docstring)."""
    from scipy.ndimage import gaussian_filter

    parts = [map_samples(rec) for rec in nominal]
    ids, x, y, e = (np.concatenate(p) for p in zip(*parts, strict=True))
    if len(e) == 0:
        raise UserError("a radio map needs ranges inside the ground truth's time span")
    margin = 4 * bandwidth
    origin = np.array([x.min() - margin, y.min() - margin])
    shape = np.ceil((np.array([x.max(), y.max()]) + margin - origin) / spacing).astype(int) + 1
    anchor_ids = np.unique(ids)
    i = np.clip(np.round((x - origin[0]) / spacing).astype(int), 0, shape[0] - 1)
    j = np.clip(np.round((y - origin[1]) / spacing).astype(int), 0, shape[1] - 1)
    k = np.searchsorted(anchor_ids, ids)
    bias = np.zeros((len(anchor_ids), *shape))
    density = np.zeros((len(anchor_ids), *shape))
    spread = np.zeros(len(anchor_ids))
    s = bandwidth / spacing
    peak = 1.0 / (2 * np.pi * s * s)  # K(0) of the normalised kernel on the grid
    for a in range(len(anchor_ids)):
        m = k == a
        sums = np.zeros(shape)
        counts = np.zeros(shape)
        np.add.at(sums, (i[m], j[m]), e[m])
        np.add.at(counts, (i[m], j[m]), 1.0)
        sums = gaussian_filter(sums, s, mode="constant", truncate=4.0)
        counts = gaussian_filter(counts, s, mode="constant", truncate=4.0)
        denom = counts + prior_ranges * peak
        np.divide(sums, denom, out=bias[a], where=denom > 1e-12 * peak)  # nothing near: no correction
        density[a] = counts / peak
        # tau^2: the mean square of the place's own error (the kernel mean without shrinkage) at the
        # anchor's training ranges - the bias variance, without the noise the kernel averages away.
        local = sums[i[m], j[m]] / np.maximum(counts[i[m], j[m]], 1e-12 * peak)
        spread[a] = float(np.mean(local**2))
    return RadioMap(anchor_ids, origin, float(spacing), bias, density, spread, float(prior_ranges))
