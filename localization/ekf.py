"""The EKF localiser: asynchronous scalar range updates fused with a motion model.

Events (odometry rows, range rows) are processed in time order. An odometry row at t reports the
wheel speeds over the interval that ends at t; between rows the last speeds are held. Each range is
one scalar update whose noise R the covariance policy decides. The loop itself is compiled
(``localization.kernel``; for a short log the same code runs interpreted, :func:`localization.jit.runs_compiled`)
and runs chunk by chunk, so a log streams through constant memory.
There is one way to run it, :class:`Run` (tables in, chunks of states out); :func:`localize` is
that run over an in-memory recording, as one chunk. ``tests/test_ekf.py`` checks it against
filterpy's ``ExtendedKalmanFilter`` (``localization.reference``) to 1e-9.

Faults are handled, counted in ``Result.events`` and never crash the run:

- a range from an anchor the recording does not know, or a non-finite range: skipped;
- an event older than the filter's time (time going backwards): skipped;
- a non-finite odometry row: skipped; the last valid speeds are held;
- an outage: the filter coasts on its motion model and its covariance grows;
- divergence (NIS above its chi^2 bound for most of the last updates): re-initialised from
  multilateration, and the time reported.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from data.errors import UserError
from data.prefetch import prefetch
from data.radiomap import RadioMap
from data.recording import Recording, Table
from localization import jit, stages
from localization import kernel as compiled
from localization.models import MOTIONS, NOISE_SCALED, RANGE_OFFSET, MotionModel
from localization.multilateration import mirror_line, mirror_warning
from localization.policies import Chain, gate_reason, make_policy, require_map
from localization.ranges import DEFAULT_SIGMA, RangeContext, Scorer, odometry_buffer

# What the filter records for every range (``Result.diagnostics``, ``diagnostics.csv``): the
# kernel's record, with the anchor's id for its slot and the gate's reason for its two numbers.
DIAGNOSTIC_COLUMNS = tuple(
    {"slot": "anchor_id", "gate_nis": "gate"}.get(n, n) for n in compiled.DIAG_DTYPE.names if n != "gate_threshold"
)


class NeverStarted(UserError):
    """The log ended before the filter could start: a fact about the log, not a fault of the run."""


# The NIS bound of the divergence rule: chi^2(1)'s 0.99 quantile, written out so that a run needs no
# scipy.stats import (half a second of start-up); tests/test_ekf.py holds it to scipy's value.
DIVERGENCE_NIS = 6.6348966010212145


@dataclass
class Config:
    sigma: float | None = None  # range std [m]; default from meta range_variance, else 0.05
    motion: str = "auto"
    q_cv: float = 0.5  # constant-velocity acceleration noise [m^2/s^3]
    # Odometry travel before the heading is initialised [m]; for a heading no odometry drives, the
    # fixes' chord, at least long enough for its direction to be known to 0.3 rad (kernel.initiate).
    init_distance: float = 0.4
    init_timeout: float = 5.0  # initialise without heading after this long standing still [s]
    # A fix with a mirror image across the anchors' line that fits as well (an ambiguous fix) starts
    # the filter only after this long without a sure one [s]; the state's side stays open (diagnostics
    # ``side_open``) until a sure fix agrees with it.
    init_sure_wait: float = 5.0
    divergence_window: int = 30
    divergence_fraction: float = 0.8
    window: float = 0.5  # epoch window for multilateration fixes [s]
    # A model without a heading starts once this many consecutive self-consistent fixes lie within
    # init_spread [m] of their median, from that median (one fix may be a mirror image of the tag).
    init_fixes: int = 5
    init_spread: float = 1.0
    # Where no epoch window holds three anchors (one range a second, round robin), start from each
    # anchor's latest range over init_window [s], if their fix's RMS stays within init_window_rms [m].
    init_window: float = 5.0
    init_window_rms: float = 0.5
    # A range shorter than predicted by more than short_sigmas sigma (sqrt S) and short_floor [m]
    # is impossible (ranges only ever come out long): not used, counted.
    short_sigmas: float = 5.0
    short_floor: float = 1.0
    # ... and one longer by more than long_sigmas sigma and long_floor [m] is implausible: not used, counted.
    long_sigmas: float = 10.0
    long_floor: float = 1.0
    # The +offset models' range offset opens as a state once the inlying ranges of the settled
    # filter (position variance below offset_settled [m^2]) over offset_span [s] show the middle
    # anchor's mean innovation beyond offset_open sigma and 3 standard errors (kernel.offset_range);
    # a range with NIS above offset_outlier never moves it.
    offset_open: float = 0.5
    offset_span: float = 3.0
    offset_settled: float = 0.01
    offset_outlier: float = 9.0
    # Each anchor's range variance is learned from the innovations (kernel.learn_noise), starting
    # from sigma^2 as if noise_prior_ranges ranges had shown it, over a window of noise_window ranges,
    # from the ranges within noise_clip sqrt(S) of the prediction (kernel.teaches). The run goes on
    # the told sigma while the log agrees with it (kernel.sigma_verdict: the learned white std no
    # larger than sigma_band x told, the long-run std no smaller than told / sigma_band_large; before
    # the start, the epoch fixes' scale no larger: kernel.fix_verdict), and on the learned variances
    # once it does not; sigma_band inf: always as told. learn_noise: on the learned ones from the
    # first range (on real logs that costs: Labyrinth 0.093 -> 0.108 m). 1.3 and 1.5 were chosen on
    # the noise study's seeds 0-2 and the real logs (eval/docs/method.md, results.md).
    sigma_band: float = 1.3
    sigma_band_large: float = 1.5
    learn_noise: bool = False
    noise_prior_ranges: float = 10.0
    noise_window: float = 100.0
    noise_clip: float = 3.0
    # q_modes: the motion model's process noise (a constant velocity's and turn rate's) is one of two
    # modes, moving (as told) or steady (steady_q times it: a tag that stands or drives straight), each
    # switching to the other at mode_rate per second: an interacting multiple model whose mode
    # probabilities the innovations weigh (kernel.mix_modes, kernel.mode_update). The odometry models,
    # whose noise is the odometry's, have none. steady_q and mode_rate chosen on static-tag seeds 0-2,
    # drone seeds 0-1 and the Hanyang runs (eval/docs/results.md).
    q_modes: bool = True
    steady_q: float = 2e-5
    mode_rate: float = 1e-3


@dataclass(frozen=True)
class NoiseModes:
    """The process noise's two modes (``Config.q_modes``): the moving mode is the run's own model."""

    steady: MotionModel  # the model with its learned noise times steady_q
    rate: float  # each mode's switch rate to the other [1/s]


@dataclass
class Chunk:
    """States the filter produced from one call of the compiled loop (or a whole run)."""

    t: np.ndarray
    kind: np.ndarray  # the event behind each state: 0 odometry (a prediction), 1 range (an update)
    x: np.ndarray  # (n, dim)
    P: np.ndarray  # (n, dim, dim)
    diagnostics: dict[str, np.ndarray]


@dataclass
class Result:
    t: np.ndarray
    x: np.ndarray  # (n, dim)
    P: np.ndarray  # (n, dim, dim)
    position: np.ndarray  # (n, 3)
    heading: np.ndarray  # (n,)
    motion: MotionModel
    diagnostics: dict[str, np.ndarray]
    events: dict = field(default_factory=dict)
    kind: np.ndarray | None = None  # per state: 0 after an odometry prediction, 1 after a range update
    sigma: float = float("nan")  # the range std the filter was told [m]
    sigma_verdict: str = ""  # which range std it went on, and why (``Localizer.sigma_verdict``)
    # Each start of the filter: (t, x, P) before its first range (a start after the first is a
    # re-initialisation); where the process noise has two modes, what they are.
    starts: list = field(default_factory=list)
    modes: NoiseModes | None = None
    # Where the told sigma was found too small after the start: the range (diagnostics row) after
    # whose update the covariance built on it was scaled, and by what ((learned / told)^2).
    p_scaled: tuple[int, float] | None = None

    @property
    def position_cov(self) -> np.ndarray:
        return self.P[:, :2, :2]


def range_sigma(meta: dict, config: Config | None = None) -> float:
    """The range std the filter assumes [m]: the config's, else the recording's ``range_variance``, else 5 cm."""
    cfg = config or Config()
    return max(cfg.sigma or float(np.sqrt(meta.get("range_variance", DEFAULT_SIGMA**2))), 1e-3)


def auto_motion(has_odometry: bool = True, tags_off_body: bool = False, height_known: bool = True) -> tuple[str, str]:
    """What ``--motion auto`` runs, and why in a few words: the odometry model where there is
    odometry; the constant-turn-rate model where several tags sit off the body's point without it
    (their lever arms turn with the heading it estimates); a 3-D constant velocity where the
    recording does not say the tag's height (a drone, a tag on a stand: the height is a state,
    started from 3-D fixes); else a 2-D constant velocity. Each with the
    range offset every anchor shares (an uncalibrated antenna delay) as a state. That state stays
    closed - the filter runs exactly as without it - until the settled filter's inlying innovations
    show an offset (``Config.offset_*``, ``kernel.offset_range``): the built-in scenarios' ranges
    never open it; Labyrinth's 10 cm open it after 6 s and nearly halve the error (0.16 -> 0.09 m)."""
    if has_odometry:
        return "odometry+offset", "the recording has odometry"
    if tags_off_body:
        return "cvturn+offset", "tags off the body's point and no odometry: the heading from their lever arms"
    if not height_known:
        return "cv3d+offset", "no odometry and no tag height in meta.json: the height estimated with the position"
    return "cv2d+offset", "no odometry"


def choose_motion(
    name: str = "auto",
    has_odometry: bool = True,
    q_cv: float = 0.5,
    tags_off_body: bool = False,
    height_known: bool = True,
) -> MotionModel:
    """The motion model by name (``MOTIONS``), ``auto`` as :func:`auto_motion` says."""
    if name == "auto":
        name = auto_motion(has_odometry, tags_off_body, height_known)[0]
    if name not in MOTIONS:
        raise UserError(f"unknown motion model '{name}' (known: auto, {', '.join(MOTIONS)})")
    motion = MOTIONS[name](q_cv)
    if motion.uses_odometry and not has_odometry:
        raise UserError(f"--motion {name} needs odometry.csv in the recording")
    return motion


class Localizer:
    """The streaming filter: feed odometry and range buffers as they come, read states as they leave.

    Holds the filter's state between chunks; :meth:`run` merges the two streams in time order.
    """

    def __init__(
        self,
        anchors: np.ndarray,
        anchor_ids: np.ndarray,
        tags: np.ndarray,
        motion: MotionModel,
        chain: Chain,
        sigma: float,
        config: Config | None = None,
        radio_map: RadioMap | None = None,
    ):
        cfg = config or Config()
        self.anchors = np.ascontiguousarray(anchors, float)
        self.anchor_ids = np.asarray(anchor_ids)
        # (n_tags, 3): each tag's lever arm in the body frame and its height (``Recording.tag_arms``).
        self.tags = np.ascontiguousarray(np.atleast_2d(tags), float)
        self.motion = motion
        self.chain = chain
        self._model = compiled.Model(
            np.ascontiguousarray(motion.params(), float),
            motion.index.array(),
            np.ascontiguousarray(motion.initial_variances(), float),
            np.ascontiguousarray(motion.noise_roles(), float),
        )
        # The loop's settings: the config's own (its field names) and those derived here.
        derived = {
            "nis_bound": DIVERGENCE_NIS,
            "sigma": sigma,
            "offset_prior": RANGE_OFFSET.prior_sd**2,
            "noise_forget": 1.0 - 1.0 / max(cfg.noise_window, 1.0),
            # (the noise is learned wherever the told sigma may be overruled)
            "learn_noise": cfg.learn_noise or bool(np.isfinite(cfg.sigma_band)),
            "heading_from_fixes": motion.heading_from_fixes,
            # A fix from several tags' ranges lands anywhere among them (the largest lever arm squared).
            "tag_spread2": float(np.max(np.sum(self.tags[:, :2] ** 2, axis=1))),
            # (a model whose process noise is the odometry's has none to learn)
            "q_modes": cfg.q_modes and bool(np.any(self._model.roles == NOISE_SCALED)),
        }
        values = {k: derived[k] if k in derived else getattr(cfg, k) for k in compiled.CONFIG_DTYPE.names}
        self._cfg = np.array([tuple(values[k] for k in compiled.CONFIG_DTYPE.names)], compiled.CONFIG_DTYPE)
        none = np.zeros((len(self.anchors), 0, 0))  # a grid of no cells: no map, or no map variance in R
        grid, var, geo = none, none, np.zeros(3)
        if radio_map is not None:
            grid = np.ascontiguousarray(radio_map.for_anchors(self.anchor_ids))
            if chain.uses_map_variance:
                var = np.ascontiguousarray(radio_map.for_anchors(self.anchor_ids, radio_map.variance()))
            geo = np.array([*radio_map.origin, radio_map.spacing], float)
        line = mirror_line(self.anchors)
        J, b = motion.reflection(*line) if line is not None else (np.zeros((0, 0)), np.zeros(0))
        self.scene = compiled.Scene(self.anchors, self.tags, grid, var, geo, J, b)
        self.filter = compiled.new_filter(
            motion.dim, len(self.anchors), cfg.divergence_window, cfg.init_fixes, sigma, cfg.noise_prior_ranges,
            self._model, cfg.steady_q, cfg.learn_noise,
        )  # fmt: skip
        # Each start: its time, state and covariance (a start after the first is a re-initialisation).
        self.starts: list[tuple[float, np.ndarray, np.ndarray]] = []

    @property
    def has_modes(self) -> bool:
        """Whether the process noise has two modes (``Config.q_modes``; a model with a noise to scale)."""
        return bool(self._cfg["q_modes"][0])

    @property
    def x(self) -> np.ndarray:
        return self.filter.x

    @property
    def P(self) -> np.ndarray:
        return self.filter.P

    @property
    def _state(self) -> np.void:
        return self.filter.state[0]

    @property
    def initialised_at(self) -> float | None:
        t = self._state["initialised_at"]
        return None if np.isnan(t) else float(t)

    def require_initialised(self) -> None:
        """Raise :class:`NeverStarted` if the run ended before the filter could start."""
        if self.initialised_at is None:
            raise NeverStarted(
                "the filter never initialised: no epoch had a self-consistent fix from three or more anchors"
                + (" and enough motion after it" if self.motion.index.heading >= 0 else "")
            )

    def estimates(self) -> dict[str, tuple[float, float]]:
        """What the filter estimated beyond the pose, value and sd: the motion model's other states now
        (``MotionModel.named_states``; not a range offset that is closed, held at 0 with no
        variance), the steady mode's probability (:meth:`process_noise_mode`) and each anchor's learned
        range std (:meth:`learned_sigmas`)."""
        if self.initialised_at is None:
            return {}
        closed = not self._state["offset_open"]
        out = {
            name: (float(self.x[i]), float(np.sqrt(self.P[i, i])))
            for name, i in self.motion.named_states().items()
            if not (closed and i == self.motion.index.offset)
        }
        return out | self.process_noise_mode() | self.learned_sigmas()

    def process_noise_mode(self) -> dict[str, tuple[float, float]]:
        """The process noise's steady mode probability after the last range (``Config.q_modes``), a
        point estimate (sd NaN); none without modes."""
        if not self.has_modes:
            return {}
        return {"steady mode probability": (float(self._state["steady"]), float("nan"))}

    def learned_sigmas(self) -> dict[str, tuple[float, float]]:
        """Each anchor's range std learned so far (whether the run went on it or not: :meth:`sigma_verdict`),
        and its sd (from the inverse-gamma posterior's effective count of ranges, 2 alpha: sd(sigma) ~
        sigma / sqrt(4 alpha)); none if not learned (``sigma_band`` inf)."""
        if not self._cfg["learn_noise"][0]:
            return {}
        a = self.filter.anchors
        sigma = np.sqrt(a["noise_beta"] / a["noise_alpha"])
        sd = sigma / np.sqrt(4.0 * a["noise_alpha"])
        return {f"sigma {i} [m]": (float(v), float(e)) for i, v, e in zip(self.anchor_ids, sigma, sd, strict=True)}

    def p_scaled(self) -> tuple[int, float] | None:
        """The range after whose update the verdict of too small scaled the covariance, and by what
        (kernel.sigma_verdict); None if it did not."""
        row = int(self._state["scaled_at_range"])
        if row < 0:
            return None
        return row, (float(self._state["sigma_verdict_read"]) / float(self._cfg["sigma"][0])) ** 2

    def sigma_verdict(self) -> str:
        """Which range sigma the run went on and why, in one line (``Config.sigma_band``)."""
        told = float(self._cfg["sigma"][0])
        verdict, since = int(self._state["sigma_verdict"]), float(self._state["t_sigma_verdict"])
        if not self._cfg["learn_noise"][0]:
            return f"as told, {100 * told:.1f} cm (sigma_band inf)"
        a = self.filter.anchors
        # (interpreted, as the loop of a short log is: the compiled one would load numba for two numbers)
        white, long_run = compiled.pooled_sigma.python(a, False), compiled.pooled_sigma.python(a, True)
        seen = f"the log's: white {100 * white:.1f} cm, long-run {100 * long_run:.1f} cm"
        band, large = float(self._cfg["sigma_band"][0]), float(self._cfg["sigma_band_large"][0])
        if verdict == compiled.SIGMA_TOLD:
            return f"as told, {100 * told:.1f} cm ({seen}; within {band:g} x, / {large:g})"
        if verdict == compiled.SIGMA_LEARNED:
            return f"learned from the first range (--learn-sigma; {seen})"
        read = 100 * float(self._state["sigma_verdict_read"])
        reading = {
            compiled.SIGMA_TOO_SMALL: f"too small: the white std read {read:.1f} cm, over {band:g} x it",
            compiled.SIGMA_FIXES_TOO_SMALL: f"too small: the epoch fixes' scale read {read:.1f} cm, over {band:g} x it",
            compiled.SIGMA_TOO_LARGE: f"too large: the long-run std read {read:.1f} cm, under it / {large:g}",
        }[verdict]
        why = f"the told {100 * told:.1f} cm {reading}"
        return f"learned from t={since:.2f} s, {why} (at the end, {seen})"

    @property
    def events(self) -> dict:
        ev = self.filter.events[0]
        return {
            **{name: int(ev[name]) for name in compiled.EVENTS_DTYPE.names},
            "reinitialisations": [t for t, _, _ in self.starts[1:]],
            "initialised_at": self.initialised_at,
        }

    def run(self, odometry: Iterable[np.ndarray], ranges: Iterable[np.ndarray]) -> Iterator[Chunk]:
        """Merge two streams of buffers (see ``kernel``) and yield the filter's output chunk by chunk."""
        odo_it, rng_it = iter(odometry), iter(ranges)
        odo, rng = np.zeros((0, compiled.N_ODO)), np.zeros((0, compiled.N_RNG))
        odo_done = rng_done = False
        dim = self.motion.dim
        seen = 0  # events handed to the loop so far
        while True:
            # Refill whichever buffer ran dry; a stream is done when its iterator is exhausted.
            if len(odo) == 0 and not odo_done:
                odo, odo_done = _next_buffer(odo_it, odo)
                continue
            if len(rng) == 0 and not rng_done:
                rng, rng_done = _next_buffer(rng_it, rng)
                continue
            out = compiled.new_outputs(len(odo), len(rng), dim)
            seen += len(odo) + len(rng)
            native = jit.runs_compiled(seen)
            run_chunk = compiled.run_chunk.native if native else compiled.run_chunk.python
            i, j = run_chunk(compiled.Streams(odo, odo_done, rng, rng_done), *self.loop_inputs(native), out)
            n_out, n_diag, n_starts = out.filled
            for r in out.starts[:n_starts]:
                self.starts.append((float(r[0]), r[1 : 1 + dim].copy(), r[1 + dim :].reshape(dim, dim).copy()))
            odo, rng = odo[i:], rng[j:]
            if n_out or n_diag:
                yield self._chunk(out.out[:n_out], out.diag[:n_diag])
            if odo_done and rng_done and len(odo) == 0 and len(rng) == 0:
                return

    def loop_inputs(self, native: bool) -> tuple:
        """What ``kernel.run_chunk`` reads besides the streams and the outputs: the scene, the model,
        the policy's stages, the config and the filter, each function compiled or plain Python."""
        predict = self.motion.compiled.native if native else self.motion.compiled.python
        return self.scene, predict, self._model, stages.bind(self.chain.stages, native), self._cfg, self.filter

    def _chunk(self, out: np.ndarray, diag: np.ndarray) -> Chunk:
        dim = self.motion.dim
        gate = np.full(len(diag), "", dtype=object)
        for k in np.flatnonzero(diag["used"] == 0):
            gate[k] = gate_reason(diag["gate_nis"][k], diag["gate_threshold"][k], diag["innovation"][k])
        named = {
            "anchor_id": self.anchor_ids[diag["slot"].astype(np.int64)],
            "used": diag["used"].astype(np.int64),
            "ambiguous": diag["ambiguous"].astype(np.int64),
            "side_open": diag["side_open"].astype(np.int64),
            "plausible": diag["plausible"].astype(np.int64),
            "tag": diag["tag"].astype(np.int64),
            "gate": gate.astype(str),
        }
        d = {c: named[c] if c in named else np.ascontiguousarray(diag[c]) for c in DIAGNOSTIC_COLUMNS}
        return Chunk(
            out[:, 0], out[:, 1].astype(np.int8), out[:, 2 : 2 + dim], out[:, 2 + dim :].reshape(-1, dim, dim), d
        )


def _next_buffer(it: Iterator[np.ndarray], empty: np.ndarray) -> tuple[np.ndarray, bool]:
    """The next buffer of a stream (contiguous for the compiled loop), or an empty one and True at its end."""
    buf = next(it, None)
    return (empty[:0], True) if buf is None else (np.ascontiguousarray(buf), False)


class Run:
    """One run of the filter over a recording: the only way the filter is run.

    ``head`` gives the anchors, tag height and meta; :meth:`chunks` takes the odometry and range
    tables (one each for an in-memory recording, or chunk after chunk from files) and yields the
    states as they leave the filter. The policy's error estimates come from ``scorers`` by name
    (``novelty``: a detector's; ``residual`` is built in, uncalibrated unless given).
    """

    def __init__(
        self,
        head: Recording,
        has_odometry: bool,
        policy: str | Chain = "fixed",
        scorers: Mapping[str, Scorer] | None = None,
        config: Config | None = None,
        radio_map: RadioMap | None = None,
    ):
        cfg = config or Config()
        self.chain = policy if isinstance(policy, Chain) else make_policy(policy)
        require_map(self.chain, radio_map)
        tags = head.tag_arms()
        off_body = bool(np.any(tags[:, :2] != 0))
        known = head.height_known
        self.motion = choose_motion(cfg.motion, has_odometry, cfg.q_cv, off_body, known)
        self.motion_reason = auto_motion(has_odometry, off_body, known)[1] if cfg.motion == "auto" else "as asked"
        if self.motion.index.heading < 0 and off_body:
            raise UserError(
                f"tags.csv puts tags off the body's point: --motion {self.motion.name} has no heading to turn "
                "their lever arms with (use a model with one: auto, cvturn, odometry)"
            )
        # Said once, where the anchors cannot tell a fix from its mirror image (diagnostics mark the
        # ranges), and where a model without a height state runs on a height nobody gave.
        has_z = self.motion.index.z >= 0
        unsaid = None if known or has_z else (
            f"the recording does not say the tag's height (meta.json tag_height): --motion {self.motion.name} "
            f"assumes {head.tag_height:g} m; a model with a height state (cv3d) estimates it"
        )  # fmt: skip
        self.warnings = [w for w in (mirror_warning(head.anchor_positions, head.anchor_ids), unsaid) if w]
        # Where the state has no z: the tags' mean height (multilateration fixes mix the tags' ranges).
        self.tag_height = float(np.mean(tags[:, 2]))
        anchors, ids = head.anchor_positions, head.anchor_ids
        self.sigma = sigma = range_sigma(head.meta, cfg)
        self.context = RangeContext(
            anchors, ids, self.tag_height, cfg.window, self.chain, scorers, cfg.init_window, head.tags, sigma,
            height_known=known or not has_z,
        )  # fmt: skip
        used_map = radio_map if self.chain.uses_map else None
        self.localizer = Localizer(anchors, ids, tags, self.motion, self.chain, sigma, cfg, used_map)
        self.cfg = cfg

    def chunks(self, odometry: Iterable[Table], ranges: Iterable[Table]) -> Iterator[Chunk]:
        odo = (odometry_buffer(c) for c in odometry) if self.motion.uses_odometry else iter(())
        # The range rows (their fixes, the scores) are prepared a chunk or two ahead in a thread of
        # their own, beside the loop: both release the GIL in their compiled parts.
        yield from self.localizer.run(odo, prefetch(self.context.buffer(c) for c in ranges))

    @property
    def events(self) -> dict:
        return self.localizer.events

    def require_initialised(self) -> None:
        """:meth:`Localizer.require_initialised`, its message followed by the run's warnings (the
        height nobody gave, which no fix then fits, is often why)."""
        try:
            self.localizer.require_initialised()
        except NeverStarted as e:
            raise NeverStarted("; ".join([str(e), *self.warnings])) from None

    def result(self, chunks: list[Chunk]) -> Result:
        """The whole run from its chunks (after they all left the filter)."""
        self.require_initialised()
        dim = self.motion.dim
        t = np.concatenate([c.t for c in chunks])
        x = np.concatenate([c.x for c in chunks]).reshape(-1, dim)
        P = np.concatenate([c.P for c in chunks]).reshape(-1, dim, dim)
        kind = np.concatenate([c.kind for c in chunks])
        diagnostics = {k: np.concatenate([c.diagnostics[k] for c in chunks]) for k in DIAGNOSTIC_COLUMNS}
        position, heading = self.motion.position(x, self.tag_height), self.motion.heading(x)
        modes = NoiseModes(self.motion.scaled_noise(self.cfg.steady_q), self.cfg.mode_rate)
        return Result(
            t, x, P, position, heading, self.motion, diagnostics, self.events, kind, self.sigma,
            self.localizer.sigma_verdict(), list(self.localizer.starts), modes if self.localizer.has_modes else None,
            self.localizer.p_scaled(),
        )  # fmt: skip


def localize(
    rec: Recording,
    policy: str | Chain = "fixed",
    scorers: Mapping[str, Scorer] | None = None,
    config: Config | None = None,
    radio_map: RadioMap | None = None,
) -> Result:
    """Run the EKF over an in-memory recording (one chunk) with a covariance policy; see :class:`Run`."""
    has_odo = rec.odometry is not None and len(rec.odometry) > 0
    run = Run(rec, has_odo, policy, scorers, config, radio_map)
    odometry = [rec.odometry] if has_odo else []
    return run.result(list(run.chunks(odometry, [rec.ranges])))
