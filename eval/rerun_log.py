"""Rerun logging (rerun-sdk 0.41): streams, each recording's scene and what belongs to it, grid maps.

Entity layout (``REC`` names a recording, e.g. ``case-b``; its runs are ``eval.rerun_run``'s)::

    REC/scene/{room,furniture,anchors,grid}      the recording's room (static)
    REC/obstacles                                the scenario's novelties (boxes)
    REC/ground_truth, REC/odometry_only          labelled paths (static line strips)
    REC/range_error/anchor_ID                    range - true distance, where the truth allows ("time")
    REC/cir/anchor_ID                            the current CIR of each anchor, a few times a second
    maps/SCENARIO/{e_total/VARIANT,e_i/VARIANT/anchor_ID,truth}  grid maps as figures (colour bar, room)

Each anchor has one colour everywhere (its point in the scene, its line in every panel). Everything
time-varying is sent with ``send_columns``: one call per entity and chunk, not one per sample.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from data.errors import UserError
from data.recording import Recording
from data.sim.scenario import Scenario
from data.truth import has_truth, range_errors
from eval.rerun_blueprint import blueprint
from eval.rerun_run import SERIES_RATE_HZ, TIMELINE, RunInfo, RunLogger, Stride, anchor_colours, peaks, series_shown

if TYPE_CHECKING:
    from eval.pipeline import StreamSummary

MODES = ("spawn", "save", "connect")


def _partial(target: str) -> Path:
    return Path(target).with_name(Path(target).name + ".tmp")


def open_stream(mode: str, target: str | None = None, app: str = "epsnode") -> rr.RecordingStream:
    """A recording stream that spawns a viewer, saves to ``target`` (.rrd) or connects to ``target`` (URL).

    A saved recording is written to ``target.tmp`` and renamed by :func:`close_stream` once complete.
    """
    stream = rr.RecordingStream(app, recording_id=app)  # a fixed id: the same run gives the same recording
    if mode == "spawn":
        rr.spawn(executable_path=str(viewer_executable()), recording=stream)
    elif mode == "save":
        if not target:
            raise UserError("--rerun save needs a file: --rerun save OUT.rrd")
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        stream.save(str(_partial(target)))
    elif mode == "connect":
        url = target or DEFAULT_VIEWER_URL
        check_viewer(url)
        stream.connect_grpc(url)
    else:
        raise UserError(f"unknown --rerun mode '{mode}' (known: {', '.join(MODES)})")
    return stream


DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"  # where `rerun` listens by default


def viewer_executable() -> Path:
    """The Rerun viewer: on PATH, or beside this interpreter (a venv's bin, which need not be on
    PATH: `.venv/bin/epsnode ... --rerun spawn`); a one-line error if there is none."""
    import shutil
    import sys

    found = shutil.which("rerun")
    if found:
        return Path(found)
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return beside
    raise UserError(
        f"--rerun spawn: no Rerun viewer found (not on PATH, nor beside {sys.executable}); "
        "install rerun-sdk, or use --rerun save FILE.rrd"
    )


def check_viewer(url: str) -> None:
    """Fail now, clearly, if nothing listens at the viewer's address (rerun would only log errors)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1))
    if not parts.hostname:
        raise UserError(f"--rerun connect: '{url}' is not a viewer URL (like {DEFAULT_VIEWER_URL})")
    try:
        with socket.create_connection((parts.hostname, parts.port or 9876), timeout=2.0):
            pass
    except OSError as e:
        raise UserError(
            f"--rerun connect: no Rerun viewer at {url} ({e.strerror or e}); start one with `rerun`, "
            "or use --rerun spawn / --rerun save FILE.rrd"
        ) from None


@contextmanager
def recording(mode: str, target: str | None = None) -> Iterator[rr.RecordingStream]:
    """:func:`open_stream` ... :func:`close_stream`; if logging fails, a saved recording's partial
    file is removed, so nothing half-written is left behind."""
    stream = open_stream(mode, target)
    try:
        yield stream
    except BaseException:
        abandon_stream(stream, mode, target)
        raise
    close_stream(stream, mode, target)


def abandon_stream(stream: rr.RecordingStream, mode: str, target: str | None = None) -> None:
    """After a failure: a saved recording's partial file is removed (nothing half-written is left)."""
    if mode == "save" and target:
        stream.disconnect()
        _partial(target).unlink(missing_ok=True)


def close_stream(stream: rr.RecordingStream, mode: str, target: str | None = None) -> None:
    """Flush; a saved recording is closed and renamed into place."""
    stream.flush()
    if mode == "save" and target:
        stream.disconnect()
        _partial(target).replace(target)


def log_boxes(stream: rr.RecordingStream, path: str, boxes, colour: list[int]) -> None:
    if boxes:
        lo = np.array([b.lo for b in boxes])
        hi = np.array([b.hi for b in boxes])
        stream.log(
            path,
            rr.Boxes3D(
                centers=(lo + hi) / 2,
                half_sizes=(hi - lo) / 2,
                labels=[b.name for b in boxes],
                colors=[colour] * len(boxes),
            ),
            static=True,
        )


def entity(name: str) -> str:
    """An entity-path-safe name ('novelty+gating' -> 'novelty_gating', 'gating@cv2d smoothed' ->
    'gating_cv2d_smoothed', 'rng/s0' -> 'rng_s0')."""
    return name.replace("+", "_").replace("@", "_").replace(" ", "_").replace("/", "_")


def run_entity(recording: str, policy: str, variant: str = "-") -> str:
    """A run's entity: ``REC/POLICY``, or ``REC/POLICY/VARIANT`` for a policy that reads a detector."""
    return "/".join([entity(recording), entity(policy)] + ([entity(variant)] if variant != "-" else []))


def log_scene(stream: rr.RecordingStream, name: str, scenario: Scenario | None, rec: Recording) -> None:
    """The recording's room, furniture, obstacles and grid (if simulated) and its anchors (static)."""
    if scenario is not None:
        size = np.array(scenario.size)
        stream.log(
            f"{name}/scene/room",
            rr.Boxes3D(
                centers=[size / 2],
                half_sizes=[size / 2],
                colors=[[120, 120, 120]],
                fill_mode=rr.components.FillMode.MajorWireframe,
            ),
            static=True,
        )
        log_boxes(stream, f"{name}/scene/furniture", scenario.furniture, [150, 110, 70])
        log_boxes(stream, f"{name}/obstacles", scenario.obstacles, [220, 40, 40])
        g = scenario.tag_points()
        stream.log(f"{name}/scene/grid", rr.Points3D(g, radii=0.015, colors=[[90, 90, 90]]), static=True)
    stream.log(
        f"{name}/scene/anchors",
        rr.Points3D(
            rec.anchor_positions,
            radii=0.08,
            colors=anchor_colours(len(rec.anchor_ids)),
            labels=[f"anchor {a}" for a in rec.anchor_ids],
        ),
        static=True,
    )


def log_recording(
    stream: rr.RecordingStream,
    name: str,
    rec: Recording,
    odometry_only: np.ndarray | None = None,
    cir_rate_hz: float = 1.0,
) -> None:
    """What belongs to a recording, not to a run: its ground truth, odometry-only path, range errors
    and CIRs."""
    gt = rec.ground_truth
    if gt is not None and len(gt):
        z = gt.z if "z" in gt else np.full(len(gt), rec.tag_height)
        stream.log(
            f"{name}/ground_truth",
            rr.LineStrips3D([np.column_stack([gt.x, gt.y, z])], colors=[[30, 30, 30]], labels=["ground truth"]),
            static=True,
        )
    if odometry_only is not None and len(odometry_only):
        path = rr.LineStrips3D([odometry_only], colors=[[160, 160, 160]], labels=["odometry only"])
        stream.log(f"{name}/odometry_only", path, static=True)
    log_cirs(stream, name, rec, cir_rate_hz)
    log_range_errors(stream, name, rec)


def log_range_errors(stream: rr.RecordingStream, name: str, rec: Recording) -> None:
    """Each range minus the true tag-anchor distance, per anchor, where the truth allows (its
    peaks, as the runs' series: ``eval.rerun_run.peaks``)."""
    errors = range_errors(rec)
    if errors is None:
        return
    r = rec.ranges
    colours = anchor_colours(len(rec.anchor_ids))
    for k, aid in enumerate(rec.anchor_ids):
        m = np.flatnonzero((r.anchor_id == aid) & np.isfinite(errors))
        if len(m) == 0:
            continue
        m = m[peaks(r.t[m], errors[m], SERIES_RATE_HZ)]
        path = f"{name}/range_error/anchor_{aid}"
        stream.log(path, rr.SeriesLines(colors=[colours[k]], names=[f"anchor {aid}"]), static=True)
        stream.send_columns(
            path, indexes=[rr.TimeColumn(TIMELINE, duration=r.t[m])], columns=rr.Scalars.columns(scalars=errors[m])
        )


def has_cir(rec: Recording) -> bool:
    """Whether the recording holds CIRs for its ranges (and so gets CIR panels)."""
    return rec.cir is not None and "cir_row" in rec.ranges


def log_cirs(stream: rr.RecordingStream, name: str, rec: Recording, rate_hz: float) -> None:
    """The latest CIR of each anchor, ``rate_hz`` times a second, as a 2-D line (sample index, magnitude)."""
    r = rec.ranges
    if not has_cir(rec):
        return
    colours = anchor_colours(len(rec.anchor_ids))
    for k, aid in enumerate(rec.anchor_ids):
        rows = np.flatnonzero((r.anchor_id == aid) & (r.cir_row >= 0))
        if len(rows) == 0:
            continue
        keep = rows[Stride(rate_hz).keep(r.t[rows])]
        cir = rec.cir[r.cir_row[keep]]
        x = np.broadcast_to(np.arange(cir.shape[1]), cir.shape)
        strips = np.stack([x, -cir], axis=-1).astype(np.float32)  # image y grows downwards
        stream.send_columns(
            f"{name}/cir/anchor_{aid}",
            indexes=[rr.TimeColumn(TIMELINE, duration=r.t[keep])],
            columns=rr.LineStrips2D.columns(strips=strips, colors=np.repeat(colours[k : k + 1], len(keep), axis=0)),
        )


def log_map(stream: rr.RecordingStream, path: str, scenario: Scenario, values: np.ndarray, title: str) -> None:
    """A per-grid-point map as a figure: the values over the room, its outline, anchors and
    obstacles, axes in metres and a colour bar."""
    import io

    from eval import figures

    buf = io.BytesIO()
    fig = figures.map_figure(scenario, values, title)
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    figures.plt.close(fig)
    stream.log(path, rr.EncodedImage(contents=buf.getvalue(), media_type="image/png"), static=True)


def entity_counts(path: str | Path) -> dict[str, int]:
    """Rows per entity in an .rrd file (for tests and for ``epsnode`` users checking a recording)."""
    import rerun.chunk as rc

    counts: dict[str, int] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


class LocalizeView:
    """``epsnode localize --rerun``: the recording's scene before the run, each chunk of states as it
    is computed (:meth:`add`), then what the finished recording holds (truth, odometry-only path,
    range errors, CIRs) and the run's summary (:meth:`finish`). A context manager: if the run fails,
    a saved recording's partial file is removed."""

    def __init__(self, mode: str, target: str | None, recording_dir: Path, policy: str, live: bool):
        from data.recording import GROUND_TRUTH, RecordingFiles
        from data.sim import load_scenario

        self.mode, self.target, self.dir, self.policy = mode, target, Path(recording_dir), policy
        files = RecordingFiles(recording_dir)
        head = files.head()
        self.meta = head.meta
        self.name = entity(self.dir.name)
        scenario = load_scenario(self.meta["scenario"]) if self.meta.get("scenario") else None
        self.stream = open_stream(mode, target)
        log_scene(self.stream, self.name, scenario, head)
        seed = self.meta.get("seed")
        self.info = RunInfo(run_entity(self.name, policy), self.name, policy, seed=seed)
        self.logger = RunLogger(self.stream, self.info, head.anchor_ids, head.anchor_positions, live)
        self._anchors = {self.name: head.anchor_ids.tolist()}
        self._seeds = {self.name: seed} if seed is not None else {}
        # The layout to watch while the run is live; the panels that got data replace it at the end.
        self.info.series = series_shown(files.has(GROUND_TRUTH), True, True)
        self.stream.send_blueprint(blueprint([self.info], self._anchors, seeds=self._seeds))

    def __enter__(self) -> LocalizeView:
        return self

    def add(self, t: np.ndarray, position: np.ndarray, P: np.ndarray, diagnostics: dict[str, np.ndarray]) -> None:
        self.logger.add(t, position, P, diagnostics)

    def finish(self, s: StreamSummary) -> None:
        """The finished recording's paths and errors, and the run's summary."""
        from data import load_recording
        from localization.baselines import dead_reckoning

        rec = load_recording(self.dir)
        odo = None
        if rec.odometry is not None and s.start is not None:
            _, odo = dead_reckoning(rec, s.start[:3], float(s.start[3]))
        log_recording(self.stream, self.name, rec, odo)
        self.info.ate = s.ate["rmse"] if s.ate else None
        self.logger.finish(rec, self._summary(s), s.sigma)
        log = self.logger
        self.info.series = series_shown(
            rec.ground_truth is not None, log.has_ranges, log.has_score, log.learns_sigma, log.has_modes
        )
        cir = {self.name} if has_cir(rec) else set()
        errors = {self.name} if has_truth(rec) else set()
        self.stream.send_blueprint(blueprint([self.info], self._anchors, None, cir, errors, self._seeds))

    def _summary(self, s: StreamSummary) -> dict[str, str]:
        from eval.pipeline import estimated_text

        scenario = self.meta.get("scenario")
        lines = {
            "recording": f"{self.dir}" + (f" (scenario {scenario})" if scenario else ""),
            "seed": str(self.meta.get("seed", "-")),
            "policy": self.policy,
            "motion model": s.motion,
            "ATE RMSE": f"{s.ate['rmse']:.3f} m (p95 {s.ate['p95']:.3f} m)" if s.ate else s.ate_note or "-",
            "re-initialisations": str(len(s.events["reinitialisations"])),
            "ranges used": f"{s.used} of {s.ranges}",
        }
        if s.estimated:
            lines["estimated"] = estimated_text(s.estimated)
        return lines

    def __exit__(self, kind, value, tb) -> None:
        if kind is not None:
            abandon_stream(self.stream, self.mode, self.target)
        else:
            close_stream(self.stream, self.mode, self.target)
