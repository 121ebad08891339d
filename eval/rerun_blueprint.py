"""The viewer's layout: tabs grouped recording -> policy -> variant, each run one view of its scene,
its panels and its summary; the grid maps of one scenario in a tab of their own."""

from __future__ import annotations

import math
from dataclasses import dataclass

import rerun.blueprint as rrb

from eval.rerun_run import SERIES_TITLES, RunInfo

TIMELINE = "time"


@dataclass
class MapsInfo:
    """The grid maps logged (``eval.rerun_log.log_map``) under ``maps/SCENARIO``."""

    scenario: str
    variants: list[str]
    anchor_ids: list[int]


def run_label(run: RunInfo, name: str) -> str:
    """A tab's name: the policy or variant as typed, and the run's ATE."""
    return f"{name} · ATE {run.ate:.3f} m" if run.ate is not None and math.isfinite(run.ate) else name


def run_view(run: RunInfo, name: str, anchor_ids: list[int], with_cir: bool, has_range_error: bool) -> rrb.Container:
    """One run: its recording's scene (room, obstacles, truth, odometry-only) with this run's path,
    estimate and ranges, over its summary; beside them the run's panels and the CIRs."""
    rec, me = run.recording, run.entity
    scene = rrb.Spatial3DView(
        origin="/",
        contents=[
            f"+ /{rec}/scene/**",
            f"+ /{rec}/obstacles/**",
            f"+ /{rec}/ground_truth",
            f"+ /{rec}/odometry_only",
            f"+ /{me}/estimate/**",
            f"+ /{me}/path/**",
            f"+ /{me}/ranges/**",
        ],
        name="scene",
    )
    summary = rrb.TextDocumentView(origin=f"{me}/summary", name="summary")
    legend = rrb.PlotLegend(visible=True)
    panels = []
    for s in SERIES_TITLES:
        if s == "range_error":
            if has_range_error:
                panels.append(
                    rrb.TimeSeriesView(origin=f"{rec}/range_error", name=SERIES_TITLES[s], plot_legend=legend)
                )
        elif s in run.series:
            panels.append(rrb.TimeSeriesView(origin=f"{me}/series/{s}", name=SERIES_TITLES[s], plot_legend=legend))
    right: list = [rrb.Grid(*panels, grid_columns=2)]
    if with_cir:
        cirs = [rrb.Spatial2DView(origin=f"{rec}/cir/anchor_{a}", name=f"CIR anchor {a}") for a in anchor_ids]
        right.append(rrb.Horizontal(*cirs))
    left = rrb.Vertical(scene, summary, row_shares=[5, 2])
    side = rrb.Vertical(*right, row_shares=[3, 1][: len(right)])
    return rrb.Horizontal(left, side, column_shares=[1, 1], name=run_label(run, name))


def maps_view(maps: MapsInfo) -> rrb.Container:
    """One map per view: e_total per detector variant and the true error, then each variant's per-anchor maps."""
    root = f"maps/{maps.scenario}"
    overview = [rrb.Spatial2DView(origin=f"{root}/e_total/{v}", name=f"e_total · {v}") for v in maps.variants]
    overview.append(rrb.Spatial2DView(origin=f"{root}/truth", name="true range error"))
    tabs = [rrb.Grid(*overview, name="e_total")]
    for v in maps.variants:
        views = [
            rrb.Spatial2DView(origin=f"{root}/e_i/{v}/anchor_{a}", name=f"e_i anchor {a}") for a in maps.anchor_ids
        ]
        tabs.append(rrb.Grid(*views, name=f"e_i per anchor · {v}"))
    return rrb.Tabs(*tabs, name=f"maps ({maps.scenario})")


def opened_recording(runs: list[RunInfo]) -> str | None:
    """The recording the viewer opens on: the first other than ``nominal`` with a novelty run."""
    return next((r.recording for r in runs if r.recording != "nominal" and r.policy.startswith("novelty")), None)


def blueprint(
    runs: list[RunInfo],
    anchor_ids: dict[str, list[int]],
    maps: MapsInfo | None = None,
    with_cir: set[str] | frozenset[str] = frozenset(),
    with_range_error: set[str] | frozenset[str] = frozenset(),
    seeds: dict[str, int] | None = None,
) -> rrb.Blueprint:
    """A tab per recording (named with its seed), in it a tab per policy and in that a tab per
    variant, each one run. It opens on the first novelty run of the first recording other than
    ``nominal`` that has one, else on the first run."""
    grouped: dict[str, dict[str, list[RunInfo]]] = {}
    for run in runs:
        grouped.setdefault(run.recording, {}).setdefault(run.policy, []).append(run)

    def view(run: RunInfo, name: str) -> rrb.Container:
        rec = run.recording
        return run_view(run, name, anchor_ids.get(rec, []), rec in with_cir, rec in with_range_error)

    tabs: list[rrb.Container] = []
    opened = None
    for rec, policies in grouped.items():
        children = []
        for policy, variants in policies.items():
            if len(variants) == 1 and variants[0].variant == "-":
                children.append(view(variants[0], policy))
            else:
                children.append(rrb.Tabs(*[view(r, r.variant) for r in variants], name=policy))
        novelty = [k for k, p in enumerate(policies) if p.startswith("novelty")]
        seed = (seeds or {}).get(rec)
        label = rec + (f" · seed {seed}" if seed is not None else "")
        tabs.append(rrb.Tabs(*children, active_tab=novelty[0] if novelty else 0, name=label))
        if rec == opened_recording(runs):
            opened = len(tabs) - 1
    if maps is not None:
        tabs.append(maps_view(maps))
    # The run's own time line, not the logging clock's (which holds only the static scene).
    time_panel = rrb.TimePanel(timeline=TIMELINE, state="collapsed")
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=opened or 0), time_panel, collapse_panels=True)
