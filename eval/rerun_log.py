"""Rerun logging (rerun-sdk 0.41): each recording's scene, its runs on a time line, grid heat maps,
and a blueprint that shows one recording and one run at a time.

Entity layout (``REC`` names a recording, e.g. ``case-b``; ``POLICY`` a run on it, e.g. ``novelty-rng``)::

    REC/scene/{room,furniture,anchors,grid}                              the recording's room (static)
    REC/obstacles                                                        the scenario's novelties (boxes)
    REC/ground_truth, REC/odometry_only                                  paths (static line strips)
    REC/cir/anchor_ID                                                    the current CIR of each anchor
    REC/POLICY/estimate, REC/POLICY/estimate/covariance                  on the "time" line
    REC/POLICY/ranges                                                    tag -> anchor lines, coloured by score
    REC/POLICY/series/{residual,nis,R,score}/anchor_ID                   per-anchor time series
    REC/POLICY/series/R/sigma2, REC/POLICY/series/residual/gated         nominal R; ranges the policy dropped
    maps/e_total/VARIANT, maps/e_i/VARIANT/anchor_ID, maps/truth         grid heat maps (images)

Each anchor has one colour everywhere (its point in the scene, its line in every panel), so the
panels need no legend over their data. Everything time-varying is sent with ``send_columns``: one
call per entity, not one per sample.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from matplotlib import colormaps

from data.errors import UserError
from data.recording import Recording
from data.sim.scenario import Scenario
from localization.ekf import Result

TIMELINE = "time"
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
        if mode == "save" and target:
            stream.disconnect()
            _partial(target).unlink(missing_ok=True)
        raise
    close_stream(stream, mode, target)


def close_stream(stream: rr.RecordingStream, mode: str, target: str | None = None) -> None:
    """Flush; a saved recording is closed and renamed into place."""
    stream.flush()
    if mode == "save" and target:
        stream.disconnect()
        _partial(target).replace(target)


def _colour(values: np.ndarray, vmax: float, cmap: str = "plasma") -> np.ndarray:
    v = np.nan_to_num(np.asarray(values, float) / max(vmax, 1e-9), nan=0.0)
    return (colormaps[cmap](np.clip(v, 0, 1))[:, :3] * 255).astype(np.uint8)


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
    'gating_cv2d_smoothed')."""
    return name.replace("+", "_").replace("@", "_").replace(" ", "_")


def anchor_colours(n: int) -> np.ndarray:
    """One colour per anchor slot (uint8 RGB), the same in the scene and in every panel."""
    return (colormaps["tab10"](np.arange(n) % 10)[:, :3] * 255).astype(np.uint8)


def log_scene(stream: rr.RecordingStream, name: str, scenario: Scenario | None, rec: Recording) -> None:
    """The recording's room, furniture and grid (if simulated) and its anchors, under ``name/scene`` (static)."""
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
    scenario: Scenario | None = None,
    cir_rate_hz: float = 5.0,
) -> None:
    """What belongs to a recording, not to a run: its obstacles, ground truth, odometry-only path, CIRs."""
    if scenario is not None:
        log_boxes(stream, f"{name}/obstacles", scenario.obstacles, [220, 40, 40])
    gt = rec.ground_truth
    if gt is not None and len(gt):
        z = gt.z if "z" in gt else np.full(len(gt), rec.tag_height)
        stream.log(
            f"{name}/ground_truth",
            rr.LineStrips3D([np.column_stack([gt.x, gt.y, z])], colors=[[30, 30, 30]]),
            static=True,
        )
    if odometry_only is not None and len(odometry_only):
        stream.log(f"{name}/odometry_only", rr.LineStrips3D([odometry_only], colors=[[160, 160, 160]]), static=True)
    log_cirs(stream, name, rec, cir_rate_hz)


def log_run(stream: rr.RecordingStream, name: str, rec: Recording, res: Result) -> None:
    """One localisation run on the time line."""
    times = rr.TimeColumn(TIMELINE, duration=res.t)
    stream.send_columns(
        f"{name}/estimate",
        indexes=[times],
        columns=rr.Points3D.columns(positions=res.position, radii=np.full(len(res.t), 0.04)),
    )
    # The 2-sigma covariance ellipse of the position, 10 times a second.
    keep = np.flatnonzero(np.diff(np.floor(res.t * 10), prepend=-1) > 0)
    cov = res.P[keep][:, :2, :2]
    w, v = np.linalg.eigh(cov)
    angle = np.arctan2(v[:, 1, 1], v[:, 0, 1])
    quats = np.column_stack([np.zeros(len(keep)), np.zeros(len(keep)), np.sin(angle / 2), np.cos(angle / 2)])
    half = np.column_stack(
        [2 * np.sqrt(np.maximum(w[:, 1], 0)), 2 * np.sqrt(np.maximum(w[:, 0], 0)), np.full(len(keep), 0.005)]
    )
    stream.send_columns(
        f"{name}/estimate/covariance",
        indexes=[rr.TimeColumn(TIMELINE, duration=res.t[keep])],
        columns=rr.Ellipsoids3D.columns(centers=res.position[keep], half_sizes=half, quaternions=quats),
    )
    d = res.diagnostics
    if len(d["t"]) == 0:
        return
    # Each range as a line from the estimated tag to its anchor, coloured by its score.
    est = np.column_stack([np.interp(d["t"], res.t, res.position[:, k]) for k in range(3)])
    slot = rec.anchor_index(d["anchor_id"])
    strips = np.stack([est, rec.anchor_positions[slot]], axis=1)
    score = d["score"]
    vmax = np.nanpercentile(score, 99) if np.isfinite(score).any() else 1.0
    colours = np.where(np.isfinite(score)[:, None], _colour(score, vmax), np.array([[60, 200, 90]], np.uint8))
    stream.send_columns(
        f"{name}/ranges",
        indexes=[rr.TimeColumn(TIMELINE, duration=d["t"])],
        columns=rr.LineStrips3D.columns(strips=strips, colors=colours),
    )
    colours = anchor_colours(len(rec.anchor_ids))
    for k, aid in enumerate(rec.anchor_ids):
        m = d["anchor_id"] == aid
        if not m.any():
            continue
        idx = [rr.TimeColumn(TIMELINE, duration=d["t"][m])]
        for series, values in (("residual", d["innovation"]), ("nis", d["nis"]), ("R", d["R"]), ("score", score)):
            path = f"{name}/series/{series}/anchor_{aid}"
            stream.log(path, rr.SeriesLines(colors=[colours[k]], names=[f"anchor {aid}"]), static=True)
            scalars = rr.Scalars.columns(scalars=np.nan_to_num(values[m], nan=0.0))
            stream.send_columns(path, indexes=idx, columns=scalars)
    # R against the nominal sigma^2 it was inflated from, and the ranges the policy dropped (gate,
    # impossible) as red crosses on the residuals.
    if np.isfinite(res.sigma):
        ends = d["t"][[0, -1]]
        path = f"{name}/series/R/sigma2"
        stream.log(path, rr.SeriesLines(colors=[[40, 40, 40]], names=["sigma^2"], widths=[2.0]), static=True)
        scalars = rr.Scalars.columns(scalars=[res.sigma**2] * 2)
        stream.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=ends)], columns=scalars)
    gated = d["used"] == 0
    if gated.any():
        path = f"{name}/series/residual/gated"
        marks = rr.SeriesPoints(colors=[[220, 30, 30]], names=["dropped"], markers=["cross"], marker_sizes=[3.0])
        stream.log(path, marks, static=True)
        stream.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=d["t"][gated])],
            columns=rr.Scalars.columns(scalars=np.nan_to_num(d["innovation"][gated], nan=0.0)),
        )


def has_cir(rec: Recording) -> bool:
    """Whether the recording holds CIRs for its ranges (and so gets CIR panels)."""
    return rec.cir is not None and "cir_row" in rec.ranges


def log_cirs(stream: rr.RecordingStream, name: str, rec: Recording, rate_hz: float) -> None:
    """The latest CIR of each anchor, a few times a second, as a 2-D line (sample index, magnitude)."""
    r = rec.ranges
    if not has_cir(rec):
        return
    colours = anchor_colours(len(rec.anchor_ids))
    for k, aid in enumerate(rec.anchor_ids):
        rows = np.flatnonzero((r.anchor_id == aid) & (r.cir_row >= 0))
        if len(rows) == 0:
            continue
        keep = rows[np.diff(np.floor(r.t[rows] * rate_hz), prepend=-1) > 0]
        cir = rec.cir[r.cir_row[keep]]
        x = np.broadcast_to(np.arange(cir.shape[1]), cir.shape)
        strips = np.stack([x, -cir], axis=-1).astype(np.float32)  # image y grows downwards
        stream.send_columns(
            f"{name}/cir/anchor_{aid}",
            indexes=[rr.TimeColumn(TIMELINE, duration=r.t[keep])],
            columns=rr.LineStrips2D.columns(strips=strips, colors=np.repeat(colours[k : k + 1], len(keep), axis=0)),
        )


def log_map(stream: rr.RecordingStream, path: str, scenario: Scenario, values: np.ndarray) -> None:
    """A per-grid-point map as a colour image (row 0 at the top is the grid's last row)."""
    nx, ny = scenario.grid.shape
    img = np.asarray(values, float).reshape(ny, nx)[::-1]
    vmax = np.nanmax(img) if np.isfinite(img).any() else 1.0
    rgb = _colour(img.ravel(), vmax, "inferno").reshape(ny, nx, 3)
    stream.log(path, rr.Image(rgb), static=True)


SERIES = ("score", "R", "residual", "nis")


def _run_view(run: str, rec_name: str, anchor_ids: list[int], with_cir: bool) -> rrb.Container:
    """One run: the scene with its recording's room, obstacles and paths and this run's estimate and
    ranges (nothing of another recording or run), beside the run's panels and the CIRs."""
    scene = rrb.Spatial3DView(
        origin="/",
        contents=[
            f"+ /{rec_name}/scene/**",
            f"+ /{rec_name}/obstacles/**",
            f"+ /{rec_name}/ground_truth",
            f"+ /{rec_name}/odometry_only",
            f"+ /{run}/estimate/**",
            f"+ /{run}/ranges",
        ],
        name="scene",
    )
    no_legend = rrb.PlotLegend(visible=False)  # anchors are told apart by colour, as in the scene
    panels = [rrb.TimeSeriesView(origin=f"{run}/series/{s}", name=s, plot_legend=no_legend) for s in SERIES]
    right: list = [rrb.Vertical(*panels)]
    if with_cir:
        cirs = [rrb.Spatial2DView(origin=f"{rec_name}/cir/anchor_{a}", name=f"CIR {a}") for a in anchor_ids]
        right.append(rrb.Horizontal(*cirs))
    side = rrb.Vertical(*right, row_shares=[3, 1][: len(right)])
    return rrb.Horizontal(scene, side, column_shares=[1, 1], name=run.split("/", 1)[1])


def blueprint(
    runs: list[str], anchor_ids: dict[str, list[int]], has_maps: bool, with_cir: Collection[str] = ()
) -> rrb.Blueprint:
    """A tab per recording, and in it a tab per run (``REC/POLICY``): one scenario and one run on
    screen at a time. It opens on the first novelty run of the first recording with a changed map
    (a recording other than ``nominal`` that has one), else on the first run; the maps get a tab."""
    by_rec: dict[str, list[str]] = {}
    for run in runs:
        by_rec.setdefault(run.split("/")[0], []).append(run)

    def novelty(run: str) -> bool:
        return run.split("/", 1)[1].startswith("novelty")

    tabs = []
    for rec_name, rec_runs in by_rec.items():
        views = [_run_view(r, rec_name, anchor_ids.get(rec_name, []), rec_name in with_cir) for r in rec_runs]
        focus = next((k for k, r in enumerate(rec_runs) if novelty(r)), 0)
        tabs.append(rrb.Tabs(*views, active_tab=focus, name=rec_name))
    first = next((k for k, (n, rs) in enumerate(by_rec.items()) if n != "nominal" and any(map(novelty, rs))), 0)
    if has_maps:
        tabs.append(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="maps/e_total", name="e_total maps"),
                rrb.Spatial2DView(origin="maps/truth", name="true error"),
                name="maps",
            )
        )
    # The run's own time line, not the logging clock's (which holds only the static scene).
    time_panel = rrb.TimePanel(timeline=TIMELINE, state="collapsed")
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=first), time_panel, collapse_panels=True)


def entity_counts(path: str | Path) -> dict[str, int]:
    """Rows per entity in an .rrd file (for tests and for ``epsnode`` users checking a recording)."""
    import rerun.chunk as rc

    counts: dict[str, int] = {}
    for chunk in rc.RrdReader(str(path)).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def log_single_run(mode: str, target: str | None, rec: Recording, name: str, policy: str, res: Result) -> None:
    """``epsnode localize --rerun``: the recording's scene, its streams and one run, with a blueprint."""
    from data.sim import load_scenario

    scenario = load_scenario(rec.meta["scenario"]) if rec.meta.get("scenario") else None
    with recording(mode, target) as stream:
        log_scene(stream, name, scenario, rec)
        log_recording(stream, name, rec)
        log_run(stream, f"{name}/{policy}", rec, res)
        cir = [name] if has_cir(rec) else []
        stream.send_blueprint(blueprint([f"{name}/{policy}"], {name: rec.anchor_ids.tolist()}, False, cir))
