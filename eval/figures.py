"""Figures (matplotlib, Agg): scenes, bias maps, trajectories, heat maps. Pure plotting, no IO but
the final atomic write of each file."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402

from data.atomic import atomic_file  # noqa: E402
from data.recording import Recording  # noqa: E402
from data.sim.scenario import Scenario  # noqa: E402

MATERIAL_COLOURS = {
    "metal": "#555b66",
    "wood": "#b07a43",
    "concrete": "#9a9a9a",
    "glass": "#7fc8e8",
    "drywall": "#d9d2c5",
    "human": "#e39b8a",
}


def save(fig, path: str | Path) -> Path:
    """Write a figure atomically (PNG or any format matplotlib infers from the suffix)."""
    path = Path(path)
    with atomic_file(path, "wb") as f:
        fig.savefig(f, format=path.suffix.lstrip(".") or "png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def draw_room(ax, scenario: Scenario, grid: bool = True, fill: bool = True) -> None:
    """Top view: walls, furniture (thin outline) and obstacles (bold red), anchors and the grid."""
    sx, sy, _ = scenario.size
    ax.add_patch(Rectangle((0, 0), sx, sy, fill=False, lw=2, ec="k"))
    for box, bold in [(b, False) for b in scenario.furniture] + [(b, True) for b in scenario.obstacles]:
        (x0, y0, _), (x1, y1, _) = box.lo, box.hi
        ax.add_patch(
            Rectangle(
                (x0, y0),
                x1 - x0,
                y1 - y0,
                fc=MATERIAL_COLOURS.get(box.material.name, "#cccccc"),
                ec="red" if bold else "k",
                lw=2 if bold else 0.5,
                alpha=0.8,
                fill=fill or not bold,
            )
        )
    if grid:
        p = scenario.grid.points()
        ax.plot(p[:, 0], p[:, 1], ".", color="0.4", ms=3)
    a = scenario.anchors
    ax.plot(a[:, 0], a[:, 1], "^", color="tab:blue", ms=9)
    for aid, (x, y, _) in zip(scenario.anchor_ids, a, strict=True):
        ax.annotate(str(aid), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlim(-0.2, sx + 0.2)
    ax.set_ylim(-0.2, sy + 0.2)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def room_figure(maps: list[Scenario]):
    """A generated room: its nominal map, then each changed map with the lines of sight its
    obstacles block (grid point to anchor, in red)."""
    from data.sim.generate import blocked_links

    fig, axes = plt.subplots(1, len(maps), figsize=(4.6 * len(maps), 4.2))
    for ax, sc in zip(np.atleast_1d(axes), maps, strict=True):
        draw_room(ax, sc)
        blocked = blocked_links(sc)
        pts = sc.grid.points()
        for i, j in zip(*np.nonzero(blocked), strict=True):
            ax.plot([pts[i, 0], sc.anchors[j, 0]], [pts[i, 1], sc.anchors[j, 1]], "-", color="red", lw=0.3, alpha=0.3)
        share = f", {blocked.mean():.0%} of the links blocked" if sc.obstacles else ""
        ax.set_title(f"{sc.name}{share}", fontsize=9)
    return fig


def grid_image(scenario: Scenario, values: np.ndarray) -> np.ndarray:
    """Per-point values (point_id order) as an (ny, nx) image."""
    nx, ny = scenario.grid.shape
    return np.asarray(values, float).reshape(ny, nx)


def grid_extent(scenario: Scenario) -> list[float]:
    g = scenario.grid
    h = g.spacing / 2
    return [
        g.origin[0] - h,
        g.origin[0] + g.spacing * (g.shape[0] - 1) + h,
        g.origin[1] - h,
        g.origin[1] + g.spacing * (g.shape[1] - 1) + h,
    ]


def scenario_figure(scenario: Scenario, rec: Recording | None = None):
    """The room, and per-anchor maps of mean range bias (campaign) or bias along the path (trajectory)."""
    n = len(scenario.anchors)
    fig, axes = plt.subplots(1, 1 + (n if rec is not None else 0), figsize=(4.2 * (1 + (n if rec else 0)), 4))
    axes = np.atleast_1d(axes)
    draw_room(axes[0], scenario)
    axes[0].set_title(f"{scenario.name}")
    if rec is None or "bias" not in rec.ranges:
        return fig
    r = rec.ranges
    for k, aid in enumerate(scenario.anchor_ids):
        ax = axes[1 + k]
        draw_room(ax, scenario, grid=False, fill=False)
        m = r.anchor_id == aid
        if "point_id" in r:
            mean = np.array(
                [
                    r.bias[m & (r.point_id == p)].mean() if np.any(m & (r.point_id == p)) else np.nan
                    for p in range(len(scenario.grid.points()))
                ]
            )
            im = ax.imshow(
                grid_image(scenario, mean),
                origin="lower",
                extent=grid_extent(scenario),
                cmap="magma",
                vmin=0,
                vmax=max(0.3, np.nanmax(mean)),
            )
        else:
            gt = rec.ground_truth
            x, y = np.interp(r.t[m], gt.t, gt.x), np.interp(r.t[m], gt.t, gt.y)
            im = ax.scatter(x, y, c=r.bias[m], s=4, cmap="magma", vmin=0, vmax=0.3)
        fig.colorbar(im, ax=ax, fraction=0.046, label="mean range bias [m]")
        ax.set_title(f"anchor {aid}")
    return fig


def heatmap_grid(
    scenario: Scenario,
    maps: dict[tuple[str, str], np.ndarray],
    rows: list[str],
    cols: list[str],
    title: str = "e_total per grid point",
):
    """The paper's Fig. 4: a rows x cols grid of heat maps (variants x cases), one colour scale per row."""
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(3.6 * len(cols), 3.0 * len(rows)), squeeze=False)
    for i, row in enumerate(rows):
        vmax = np.nanmax([np.nanmax(maps[(row, c)]) for c in cols if (row, c) in maps] + [1e-9])
        for j, col in enumerate(cols):
            ax = axes[i, j]
            if (row, col) in maps:
                im = ax.imshow(
                    grid_image(scenario, maps[(row, col)]),
                    origin="lower",
                    extent=grid_extent(scenario),
                    cmap="inferno",
                    vmin=0,
                    vmax=vmax,
                )
            ax.set_title(f"{row} / {col}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(im, ax=axes[i, :].tolist(), fraction=0.02)
    fig.suptitle(title)
    return fig


def bar3d(scenario: Scenario, values: np.ndarray, title: str):
    """The paper's Fig. 5: e_total per grid point as 3-D bars."""
    p = scenario.grid.points()
    fig = plt.figure(figsize=(6, 4.5))
    ax = fig.add_subplot(projection="3d")
    w = scenario.grid.spacing * 0.6
    v = np.nan_to_num(values)
    colours = plt.cm.inferno(v / max(v.max(), 1e-9))
    ax.bar3d(p[:, 0] - w / 2, p[:, 1] - w / 2, np.zeros(len(p)), w, w, v, color=colours, shade=True)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("e_total [m]")
    ax.set_title(title)
    return fig


def map_figure(scenario: Scenario, values: np.ndarray, title: str, label: str = "[m]"):
    """One per-grid-point map over the room's outline, obstacles and anchors, with a colour bar."""
    fig, ax = plt.subplots(figsize=(4.6, 3.8))
    im = ax.imshow(
        grid_image(scenario, values), origin="lower", extent=grid_extent(scenario), cmap="inferno", vmin=0, zorder=0
    )
    sx, sy, _ = scenario.size
    ax.add_patch(Rectangle((0, 0), sx, sy, fill=False, lw=2, ec="k"))
    for box in scenario.obstacles:
        (x0, y0, _), (x1, y1, _) = box.lo, box.hi
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="red", lw=2))
    a = scenario.anchors
    ax.plot(a[:, 0], a[:, 1], "^", color="tab:cyan", ms=8, mec="k")
    for aid, (x, y, _) in zip(scenario.anchor_ids, a, strict=True):
        ax.annotate(str(aid), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlim(-0.2, sx + 0.2)
    ax.set_ylim(-0.2, sy + 0.2)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.colorbar(im, ax=ax, fraction=0.04, label=label)
    ax.set_title(title, fontsize=9)
    return fig


def anchor_maps(scenario: Scenario, values: np.ndarray, title: str, label: str = "e_i [m]"):
    """The paper's Fig. 7: one heat map per anchor (values: (points, anchors))."""
    n = values.shape[1]
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.2), squeeze=False)
    vmax = max(np.nanmax(values), 1e-9)
    for k in range(n):
        ax = axes[0, k]
        im = ax.imshow(
            grid_image(scenario, values[:, k]),
            origin="lower",
            extent=grid_extent(scenario),
            cmap="inferno",
            vmin=0,
            vmax=vmax,
        )
        a = scenario.anchors[k]
        ax.set_title(f"anchor {scenario.anchor_ids[k]} at ({a[0]:.1f}, {a[1]:.1f})", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes[0, :].tolist(), fraction=0.02, label=label)
    fig.suptitle(title)
    return fig


def trajectory_figure(arrays: dict, gt, extra: dict[str, np.ndarray] | None = None):
    """Estimate over ground truth (top view)."""
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(gt.x, gt.y, color="0.3", lw=1.5, label="ground truth")
    ax.plot(arrays["estimate"][:, 0], arrays["estimate"][:, 1], color="tab:orange", lw=1, label="estimate")
    for name, p in (extra or {}).items():
        ax.plot(p[:, 0], p[:, 1], lw=0.8, ls="--", label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    return fig


def error_over_time(arrays: dict):
    fig, ax = plt.subplots(figsize=(7, 2.8))
    ax.plot(arrays["t"], arrays["error"], lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(alpha=0.3)
    return fig


def error_map_figure(emap: np.ndarray, origin: np.ndarray, cell: float):
    fig, ax = plt.subplots(figsize=(5, 4))
    ny, nx = emap.shape
    im = ax.imshow(
        emap,
        origin="lower",
        cmap="magma",
        extent=[
            origin[0] - cell / 2,
            origin[0] + (nx - 0.5) * cell,
            origin[1] - cell / 2,
            origin[1] + (ny - 0.5) * cell,
        ],
    )
    fig.colorbar(im, ax=ax, label="mean position error [m]")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return fig


def box_plots(results: list[dict], metric: str = "ate_rmse", order: tuple[str, ...] = ()):
    """One panel per scenario (two to a row), one horizontal box per policy (and variant), policies
    in ``order`` from the top: a dozen policy names stay readable beside their boxes."""
    scenarios = sorted({r["scenario"] for r in results})
    n_cols = min(2, len(scenarios))
    n_rows = -(-len(scenarios) // n_cols)
    rank = {p: i for i, p in enumerate(order)}
    n_boxes = max(len({(r["policy"], r["variant"]) for r in results if r["scenario"] == sc}) for sc in scenarios)
    fig, axes = plt.subplots(
        n_rows, n_cols, figsize=(6.0 * n_cols, (0.8 + 0.28 * n_boxes) * n_rows), squeeze=False, sharex=True
    )
    for ax, sc in zip(axes.flat, scenarios, strict=False):  # a last odd panel stays empty
        rows = [r for r in results if r["scenario"] == sc]
        labels = sorted({(r["policy"], r["variant"]) for r in rows}, key=lambda k: (rank.get(k[0], len(rank)), k))
        data = [[r[metric] for r in rows if (r["policy"], r["variant"]) == k] for k in labels]
        ax.boxplot(
            data, orientation="horizontal", tick_labels=[p if v in ("", "-") else f"{p} ({v})" for p, v in labels]
        )
        ax.invert_yaxis()  # the first policy on top
        ax.set_title(sc)
        ax.set_xlabel(metric.replace("_", " ") + " [m]")
        ax.tick_params(axis="y", labelsize=8)
        ax.set_xscale("log")  # one scale for every panel: scenarios compare at a glance
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.grid(alpha=0.3, axis="x", which="both")
    for ax in axes.flat[len(scenarios) :]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig
