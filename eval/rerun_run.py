"""One localisation run in Rerun, logged as its states come (a chunk at a time, live or offline).

Entity layout under ``RUN`` (``REC/POLICY`` or ``REC/POLICY/VARIANT``, see :func:`eval.rerun_log.run_entity`)::

    RUN/estimate, RUN/estimate/covariance        the current state and its 3-sigma ellipse ("time" line)
    RUN/ranges/anchor_ID                         the latest range to each anchor, coloured by its score
    RUN/series/{score,R,residual,nis}/anchor_ID  per-anchor time series, one row per range
    RUN/series/R/sigma2, RUN/series/residual/dropped
    RUN/series/position_error                    |estimate - truth| [m], where the truth covers it
    RUN/path, RUN/path/covariance                the whole estimated path (static), coloured by its error
    RUN/summary                                  a text panel: scenario, seed, policy, ATE, NEES, ...

A viewer needs no more than a few points a second to be read, and a 2 kHz log would otherwise
send millions of rows: the states are thinned to ``STATE_RATE_HZ`` (the first state of each
period), the ranges' lines to ``RANGE_LINE_HZ`` per anchor, and each per-anchor series to
``SERIES_RATE_HZ`` by its peaks (the range of largest |value| in each period, so that no spike
is lost). Ranges a policy dropped are all kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
from matplotlib import colormaps

from data.recording import Recording
from data.truth import tag_positions_at
from eval import metrics
from localization.models import MotionModel

TIMELINE = "time"
STATE_RATE_HZ = 5.0
ELLIPSE_RATE_HZ = 2.0
RANGE_LINE_HZ = 2.0
SERIES_RATE_HZ = 2.5
ELLIPSE_SIGMAS = 3.0  # n-sigma of the drawn covariance ellipses
PATH_ELLIPSE_EVERY_S = 2.0  # an ellipse along the static path every this many seconds
ERROR_SCALE_M = 0.5  # the path's colour: 0 m cyan ... this or more magenta
PATH_CMAP = "cool"  # light at both ends: it stands out from the black ground truth
LIVE_PATH_EVERY_S = 1.0  # a live run's path is redrawn at most this often (wall clock)
PATH_COLOUR = [40, 110, 220]  # the path without ground truth to colour it by

# Panel titles carry their units; the viewer draws no axis label of its own.
SERIES_TITLES = {
    "position_error": "position error [m]",
    "range_error": "range - true distance [m]",
    "score": "score: estimated range error [m]",
    "R": "R [m^2]",
    "sigma": "learned range std [m]",
    "steady": "steady mode probability [-]",
    "residual": "residual [m]",
    "nis": "NIS [-]",
}


def colour_scale(values: np.ndarray, vmax: float, cmap: str = "plasma") -> np.ndarray:
    """uint8 RGB of ``values`` on ``cmap`` from 0 to ``vmax`` (NaN at the low end)."""
    v = np.nan_to_num(np.asarray(values, float) / max(vmax, 1e-9), nan=0.0)
    return (colormaps[cmap](np.clip(v, 0, 1))[:, :3] * 255).astype(np.uint8)


def anchor_colours(n: int) -> np.ndarray:
    """One colour per anchor slot (uint8 RGB), the same in the scene and in every panel."""
    return (colormaps["tab10"](np.arange(n) % 10)[:, :3] * 255).astype(np.uint8)


class Stride:
    """The first stamp of each 1/rate s, across calls (a run's chunks)."""

    def __init__(self, rate_hz: float):
        self.rate = rate_hz
        self.last = -np.inf

    def keep(self, t: np.ndarray) -> np.ndarray:
        bins = np.floor(np.asarray(t) * self.rate)
        idx = np.flatnonzero(np.diff(bins, prepend=self.last) > 0)
        if len(idx):
            self.last = bins[idx[-1]]
        return idx


def peaks(t: np.ndarray, v: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices (in time order) of the largest |v| in each 1/rate s of ``t`` (NaN counts lowest)."""
    if len(t) == 0:
        return np.zeros(0, np.int64)
    bins = np.floor(np.asarray(t) * rate_hz)
    size = np.nan_to_num(np.abs(np.asarray(v, float)), nan=-1.0)
    order = np.lexsort((-size, bins))
    first = np.r_[True, np.diff(bins[order]) > 0]
    return np.sort(order[first])


def flat_runs(v: np.ndarray) -> np.ndarray:
    """Indices without the inner points of runs of equal values: a line through the rest draws the same."""
    v = np.asarray(v)
    if len(v) < 3:
        return np.arange(len(v))
    inner = np.r_[False, (v[1:-1] == v[:-2]) & (v[1:-1] == v[2:]), False]
    return np.flatnonzero(~inner)


def ellipses(P: np.ndarray, sigmas: float) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes and quaternions (x, y, z, w) of the ``sigmas`` ellipses of 2-D position covariances."""
    w, v = np.linalg.eigh(P[:, :2, :2])
    angle = np.arctan2(v[:, 1, 1], v[:, 0, 1])
    n = len(P)
    quats = np.column_stack([np.zeros(n), np.zeros(n), np.sin(angle / 2), np.cos(angle / 2)])
    half = np.column_stack(
        [sigmas * np.sqrt(np.maximum(w[:, 1], 0)), sigmas * np.sqrt(np.maximum(w[:, 0], 0)), np.full(n, 0.005)]
    )
    return half, quats


@dataclass
class RunInfo:
    """What the blueprint needs of a logged run."""

    entity: str  # REC/POLICY[/VARIANT]
    recording: str  # the recording's entity
    policy: str  # as the user types it
    variant: str = "-"
    seed: int | None = None
    ate: float | None = None
    series: list[str] = field(default_factory=list)  # the panels that have data, in SERIES_TITLES order


def series_shown(
    has_truth: bool, has_ranges: bool, has_score: bool, learns_sigma: bool = False, has_modes: bool = False
) -> list[str]:
    """The panels a run's data fills (in ``SERIES_TITLES`` order; the range error is the recording's)."""
    shown = ["position_error"] if has_truth else []
    if has_ranges:
        shown += (["score"] if has_score else []) + ["R"] + (["sigma"] if learns_sigma else [])
        shown += (["steady"] if has_modes else []) + ["residual", "nis"]
    return shown


class RunLogger:
    """Logs one run's states as they come (:meth:`add`, once per chunk) and its path, errors and
    summary at the end (:meth:`finish`)."""

    def __init__(
        self,
        stream: rr.RecordingStream,
        info: RunInfo,
        anchor_ids: np.ndarray,
        anchor_positions: np.ndarray,
        live: bool = False,
    ):
        self.stream, self.info, self.name = stream, info, info.entity
        self.anchor_ids = np.asarray(anchor_ids)
        self.anchor_positions = np.asarray(anchor_positions)
        self.colours = anchor_colours(len(self.anchor_ids))
        self.live = live
        self._states = Stride(STATE_RATE_HZ)
        self._ellipses = Stride(ELLIPSE_RATE_HZ)
        self._lines = [Stride(RANGE_LINE_HZ) for _ in self.anchor_ids]
        self._styled: set[str] = set()
        self._t: list[np.ndarray] = []  # the thinned states, for the path and the errors at the end
        self._p: list[np.ndarray] = []
        self._P: list[np.ndarray] = []
        self._span = (np.inf, -np.inf)  # of the diagnostics (R's nominal line)
        self._drawn = 0.0  # wall clock of the live path's last drawing
        self._vmax = None  # the score's colour scale: fixed by the first chunk with a finite score
        self.has_ranges = False  # (the panels to show: series_shown)
        self._sigma_span = (np.inf, -np.inf)  # of the nominal sigma: a learned one moves
        self.has_modes = False  # whether the process noise has modes (diagnostics' steady)

    # -- per chunk ---------------------------------------------------------------------------------
    def add(self, t: np.ndarray, position: np.ndarray, P: np.ndarray, diagnostics: dict[str, np.ndarray]) -> None:
        """One chunk of states (time-ordered, after the previous chunk's) and its range updates."""
        if len(t) == 0:
            return
        keep = self._states.keep(t)
        if len(keep):
            self._state_columns(t[keep], position[keep], P[keep])
        d = diagnostics
        if len(d["t"]):
            self.has_ranges = True
            self._range_columns(t, position, d)
        if self.live and time.monotonic() - self._drawn > LIVE_PATH_EVERY_S:
            self._draw_path(None)
            self._drawn = time.monotonic()

    def _state_columns(self, t: np.ndarray, position: np.ndarray, P: np.ndarray) -> None:
        self._t.append(t)
        self._p.append(position)
        self._P.append(P[:, :2, :2])
        times = [rr.TimeColumn(TIMELINE, duration=t)]
        self._style(f"{self.name}/estimate", rr.Points3D.from_fields(radii=[0.05], colors=[[230, 60, 30]]))
        self.stream.send_columns(
            f"{self.name}/estimate", indexes=times, columns=rr.Points3D.columns(positions=position)
        )
        e = self._ellipses.keep(t)
        half, quats = ellipses(P[e], ELLIPSE_SIGMAS)
        self.stream.send_columns(
            f"{self.name}/estimate/covariance",
            indexes=[rr.TimeColumn(TIMELINE, duration=t[e])],
            columns=rr.Ellipsoids3D.columns(centers=position[e], half_sizes=half, quaternions=quats),
        )

    def _range_columns(self, t: np.ndarray, position: np.ndarray, d: dict[str, np.ndarray]) -> None:
        est = np.column_stack([np.interp(d["t"], t, position[:, k]) for k in range(3)])
        score = d["score"]
        if self._vmax is None and np.isfinite(score).any():
            self._vmax = max(float(np.nanpercentile(score, 99)), 1e-6)
        good = np.array([[60, 200, 90]], np.uint8)  # a range without a score
        colours = np.where(np.isfinite(score)[:, None], colour_scale(score, self._vmax or 1.0), good)
        colours[d["used"] == 0] = [220, 30, 30]  # dropped by the policy
        self._span = (min(self._span[0], d["t"][0]), max(self._span[1], d["t"][-1]))
        self._sigma_span = (min(self._sigma_span[0], d["sigma"].min()), max(self._sigma_span[1], d["sigma"].max()))
        for k, aid in enumerate(self.anchor_ids):
            m = np.flatnonzero(d["anchor_id"] == aid)
            if len(m) == 0:
                continue
            lines = m[self._lines[k].keep(d["t"][m])]
            if len(lines):
                strips = np.stack([est[lines], np.broadcast_to(self.anchor_positions[k], (len(lines), 3))], axis=1)
                self.stream.send_columns(
                    f"{self.name}/ranges/anchor_{aid}",
                    indexes=[rr.TimeColumn(TIMELINE, duration=d["t"][lines])],
                    columns=rr.LineStrips3D.columns(strips=strips, colors=colours[lines]),
                )
            style = rr.SeriesLines(colors=[self.colours[k]], names=[f"anchor {aid}"])
            panels = {"score": score, "R": d["R"], "sigma": d["sigma"], "residual": d["innovation"], "nis": d["nis"]}
            for series, values in panels.items():
                v = values[m]
                if series == "score" and not np.isfinite(v).any():
                    continue  # a policy that reads no score has no score panel (NaN, never a flat 0)
                keep = peaks(d["t"][m], v, SERIES_RATE_HZ)
                keep = keep[flat_runs(v[keep])]
                self._scalars(series, f"anchor_{aid}", d["t"][m][keep], v[keep], style)
        steady = np.flatnonzero(np.isfinite(d["steady"]))
        if len(steady):  # one probability for the run, not per anchor
            self.has_modes = True
            # (each bin's lowest: the spells of the moving mode are what the panel is for)
            keep = steady[peaks(d["t"][steady], 1.0 - d["steady"][steady], SERIES_RATE_HZ)]
            keep = keep[flat_runs(d["steady"][keep])]
            style = rr.SeriesLines(colors=[[40, 40, 40]], names=["steady mode"])
            self._scalars("steady", "probability", d["t"][keep], d["steady"][keep], style)
        dropped = np.flatnonzero(d["used"] == 0)
        if len(dropped):
            style = rr.SeriesPoints(colors=[[220, 30, 30]], names=["dropped"], markers=["cross"], marker_sizes=[3.0])
            self._scalars("residual", "dropped", d["t"][dropped], d["innovation"][dropped], style)

    def _scalars(self, series: str, leaf: str, t: np.ndarray, values: np.ndarray, style) -> None:
        if len(t) == 0:
            return
        path = f"{self.name}/series/{series}/{leaf}"
        self._style(path, style)
        indexes = [rr.TimeColumn(TIMELINE, duration=t)]
        self.stream.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values, float)))

    def _style(self, path: str, style) -> None:
        if path not in self._styled:
            self.stream.log(path, style, static=True)
            self._styled.add(path)

    # -- at the end --------------------------------------------------------------------------------
    def finish(self, rec: Recording, summary: dict[str, str], sigma: float) -> None:
        """The path coloured by its error against ``rec``'s ground truth (if any), the error series,
        the nominal R (``sigma``^2, the run's), and the summary panel (``summary``: line name ->
        text, in order)."""
        summary = dict(summary)
        t, p, P = self._held()
        truth = tag_positions_at(rec, t) if len(t) else None
        offset = p[:, :2] - truth[:, :2] if truth is not None else np.full((len(t), 2), np.nan)
        error = np.linalg.norm(offset, axis=1)
        keep = np.isfinite(error)
        if keep.any():
            shown = np.flatnonzero(keep)[peaks(t[keep], error[keep], SERIES_RATE_HZ)]
            style = rr.SeriesLines(colors=[[30, 30, 30]], names=["|estimate - truth|"])
            self._scalars("position_error", "error", t[shown], error[shown], style)
            nees = metrics.nees(offset[keep], P[keep])
            summary.setdefault("NEES in band", f"{metrics.in_band(nees, 2):.0%} (of the viewer's states)")
        self._draw_path(error)
        if len(t):
            every = Stride(1.0 / PATH_ELLIPSE_EVERY_S).keep(t)
            half, quats = ellipses(P[every], ELLIPSE_SIGMAS)
            self.stream.log(
                f"{self.name}/path/covariance",
                rr.Ellipsoids3D(centers=p[every], half_sizes=half, quaternions=quats, colors=[[120, 120, 220]]),
                static=True,
            )
        if np.isfinite(sigma) and np.isfinite(self._span[0]):
            style = rr.SeriesLines(colors=[[40, 40, 40]], names=["nominal sigma^2"], widths=[2.0])
            self._scalars("R", "sigma2", np.array(self._span), np.full(2, sigma**2), style)
        text = " · ".join(f"**{k}** {v}" for k, v in summary.items())
        scale = (
            f"Path colour: position error, cyan 0 m ... magenta >= {ERROR_SCALE_M:g} m; ellipses "
            f"{ELLIPSE_SIGMAS:g} sigma."
        )
        title = self.info.policy + (f" · {self.info.variant}" if self.info.variant != "-" else "")
        self.stream.log(
            f"{self.name}/summary",
            rr.TextDocument(f"#### {title}\n\n{text}\n\n{scale}", media_type=rr.MediaType.MARKDOWN),
            static=True,
        )

    @property
    def learns_sigma(self) -> bool:
        """Whether the run's nominal range std moved (a learned one): the sigma panel is shown."""
        return self._sigma_span[1] > self._sigma_span[0]

    @property
    def has_score(self) -> bool:
        return self._vmax is not None

    def _held(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self._t:
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 2, 2))
        return np.concatenate(self._t), np.concatenate(self._p), np.concatenate(self._P)

    def _draw_path(self, error: np.ndarray | None) -> None:
        t, p, _ = self._held()
        if len(t) < 2:
            return
        if error is None or not np.isfinite(error).any():
            path = rr.LineStrips3D([p], colors=[PATH_COLOUR], labels=[f"estimate ({self.info.policy})"])
        else:  # a segment per state, coloured by the error at its start
            segments = np.stack([p[:-1], p[1:]], axis=1)
            colours = colour_scale(error[:-1], ERROR_SCALE_M, PATH_CMAP)
            colours[~np.isfinite(error[:-1])] = PATH_COLOUR
            path = rr.LineStrips3D(segments, colors=colours, radii=0.015)
        self.stream.log(f"{self.name}/path", path, static=True)


def estimated_states(motion: MotionModel, x: np.ndarray, P: np.ndarray) -> dict[str, tuple[float, float]]:
    """The motion model's other states at a run's end, value and sd, where the filter estimated them."""
    return {name: (float(x[i]), float(np.sqrt(P[i, i]))) for name, i in motion.named_states().items() if P[i, i] > 0}
