"""The cross-room report: in each generated room, every novelty policy against the best classical
policy of that room on its changed maps, against the oracle, and against the plain filter on its
nominal map; then the same across rooms (median, worst room, share of rooms won) beside the bars
the method has to meet. Rows first (:func:`room_rows`, :func:`across_rooms`), then markdown."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eval.ablation.methods import CLASSICAL, method


@dataclass(frozen=True)
class RoomRow:
    """One novelty policy and variant in one room; ratios of mean ATE RMSE over the runs both have."""

    room: str
    policy: str
    variant: str
    best_classical: str  # lowest mean ATE on the room's changed maps among CLASSICAL
    changed_ratio: float  # changed maps: / best classical, paired by map and seed
    oracle_ratio: float  # changed maps: / oracle (NaN without oracle runs)
    nominal_ratio: float  # nominal map: / fixed (NaN without a nominal run)
    nominal_nees: float  # nominal map: share of states with NEES in its 95 % band
    pairs: int  # (map, seed) pairs behind changed_ratio
    without_novelty: float = float("nan")  # changed maps: / the same chain without its novelty part


@dataclass(frozen=True)
class AcrossRooms:
    policy: str
    variant: str
    rooms: int
    changed_median: float
    changed_worst: float
    worst_room: str
    share_at_or_below: float  # rooms with changed_ratio <= 1
    rooms_above_110: int
    oracle_median: float
    nominal_median: float
    nominal_worst: float
    nominal_nees_median: float
    without_novelty_median: float = float("nan")
    without_novelty_worst: float = float("nan")


# What the default novelty policy must reach across the report rooms (the rooms report's bars).
BARS = (
    ("changed: median / best classical", "changed_median", "<=", 0.85),
    ("changed: share of rooms <= 1.0", "share_at_or_below", ">=", 0.80),
    ("changed: worst room / best classical", "changed_worst", "<=", 1.10),
    ("changed: median / oracle", "oracle_median", "<=", 1.30),
    ("nominal: median / fixed", "nominal_median", "<=", 1.02),
    ("nominal: worst room / fixed", "nominal_worst", "<=", 1.05),
    ("nominal: median NEES in band", "nominal_nees_median", ">=", 0.90),
)
# ... and across the random-path report rooms, where the test paths leave the survey (issue 31).
OFF_SURVEY_BARS = (
    ("changed: median / best classical", "changed_median", "<=", 0.80),
    ("changed: share of rooms <= 1.0", "share_at_or_below", ">=", 0.90),
    ("changed: worst room / best classical", "changed_worst", "<=", 1.05),
    ("changed: median / without novelty", "without_novelty_median", "<=", 0.92),
    ("changed: worst room / without novelty", "without_novelty_worst", "<=", 1.05),
    ("nominal: median / fixed", "nominal_median", "<=", 0.90),
    ("nominal: worst room / fixed", "nominal_worst", "<=", 1.0),
    ("nominal: median NEES in band", "nominal_nees_median", ">=", 0.90),
)


def without_novelty(policy: str) -> str | None:
    """The same method without the chain's parts that read the detector's error estimates
    (``map+novelty-mix+gating`` -> ``map+gating``), or None for one without such a part, or of
    nothing else. The parts are asked what they read; the motion (``@...``) is kept."""
    m = method(policy)
    if not m.reads_novelty:
        return None
    chain, at, motion = policy.partition("@")
    kept = [name for name, part in zip(chain.split("+"), m.chain.parts, strict=True) if part.reads != "novelty"]
    return "+".join(kept) + at + motion if kept else None


def _runs(rows: list[dict], policy: str, variant: str, changed: bool) -> dict[tuple, float]:
    """ATE RMSE by (map, seed) on the room's changed maps (``changed``) or on its nominal map."""
    return {
        (r["scenario"], r["seed"]): r["ate_rmse"]
        for r in rows
        if r["policy"] == policy and r["variant"] == variant and (r["scenario"] != r["room"]) == changed
    }


def _ratio(a: dict[tuple, float], b: dict[tuple, float]) -> tuple[float, int]:
    keys = sorted(set(a) & set(b))
    if not keys:
        return float("nan"), 0
    return float(np.mean([a[k] for k in keys]) / np.mean([b[k] for k in keys])), len(keys)


def room_rows(rows: list[dict]) -> list[RoomRow]:
    """A row per room (a nominal map with changed maps run beside it) and novelty policy."""
    out = []
    for room in sorted({r["room"] for r in rows if r.get("room") and r["scenario"] != r["room"]}):
        here = [r for r in rows if r["room"] == room]
        classical = {p: _runs(here, p, "-", True) for p in CLASSICAL}
        classical = {p: v for p, v in classical.items() if v}
        if not classical:
            continue
        best = min(classical, key=lambda p: np.mean(list(classical[p].values())))
        nominal_fixed = _runs(here, "fixed", "-", False)
        oracle = _runs(here, "oracle", "-", True)
        for policy, variant in sorted({(r["policy"], r["variant"]) for r in here if r["variant"] != "-"}):
            mine = _runs(here, policy, variant, True)
            ratio, pairs = _ratio(mine, classical[best])
            plain = without_novelty(policy)
            # (the chain without novelty reads the same detector's map, or none: variant "-")
            base = _runs(here, plain, variant, True) or _runs(here, plain, "-", True) if plain else {}
            nominal = [r for r in here if r["policy"] == policy and r["variant"] == variant and r["scenario"] == room]
            nees = np.array([r["nees_in_band"] for r in nominal], float)
            out.append(
                RoomRow(
                    room,
                    policy,
                    variant,
                    best,
                    ratio,
                    _ratio(mine, oracle)[0],
                    _ratio(_runs(here, policy, variant, False), nominal_fixed)[0],
                    float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan"),
                    pairs,
                    _ratio(mine, base)[0],
                )  # fmt: skip
            )
    return out


def across_rooms(rows: list[RoomRow]) -> list[AcrossRooms]:
    out = []
    for policy, variant in sorted({(r.policy, r.variant) for r in rows}):
        rs = [r for r in rows if r.policy == policy and r.variant == variant]
        changed = np.array([r.changed_ratio for r in rs])
        worst = int(np.nanargmax(changed)) if np.isfinite(changed).any() else 0
        nominal = np.array([r.nominal_ratio for r in rs])
        plain = np.array([r.without_novelty for r in rs])
        out.append(
            AcrossRooms(
                policy,
                variant,
                len(rs),
                _median(changed),
                _max(changed),
                rs[worst].room,
                float(np.mean(changed <= 1.0)),
                int(np.sum(changed > 1.10)),
                _median(np.array([r.oracle_ratio for r in rs])),
                _median(nominal),
                _max(nominal),
                _median(np.array([r.nominal_nees for r in rs])),
                _median(plain),
                _max(plain),
            )  # fmt: skip
        )
    return out


def _seed_spread(summary: list[AcrossRooms]) -> dict[tuple[str, str], tuple[float, float, int]]:
    """(policy, variant without its "/sN") -> (lowest, highest changed median, seeds), where several seeds ran."""
    by: dict[tuple[str, str], list[float]] = {}
    for a in summary:
        base, _, seed = a.variant.partition("/s")
        if seed:
            by.setdefault((a.policy, base), []).append(a.changed_median)
    return {k: (min(v), max(v), len(v)) for k, v in by.items() if len(v) > 1}


def _median(v: np.ndarray) -> float:
    return float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan")


def _max(v: np.ndarray) -> float:
    return float(np.nanmax(v)) if np.isfinite(v).any() else float("nan")


def summarize_rooms(rows: list[dict]) -> str:
    """Markdown: across rooms with the bars (met or not), then every room ("" for fewer than two
    rooms: one room's maps are read in the per-map tables)."""
    per_room = room_rows(rows)
    if len({r.room for r in per_room}) < 2:
        return ""
    lines = [
        "## Across rooms",
        "",
        "Each room's changed maps: ATE RMSE of the policy over that of the room's best classical policy "
        f"(lowest mean among {', '.join(CLASSICAL)}), paired by map and seed; its nominal map: over `fixed`.",
        "",
        "| policy | variant | rooms | changed median | worst (room) | rooms <= 1.0 | rooms > 1.10 "
        "| / oracle median | / without novelty: median, worst | nominal median | nominal worst "
        "| nominal NEES in band |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary = across_rooms(per_room)
    for a in summary:
        lines.append(
            f"| {a.policy} | {a.variant} | {a.rooms} | {a.changed_median:.3f} | {a.changed_worst:.3f} ({a.worst_room}) "
            f"| {a.share_at_or_below:.0%} | {a.rooms_above_110} | {a.oracle_median:.3f} "
            f"| {a.without_novelty_median:.3f}, {a.without_novelty_worst:.3f} | {a.nominal_median:.3f} "
            f"| {a.nominal_worst:.3f} | {a.nominal_nees_median:.2f} |"
        )
    spread = _seed_spread(summary)
    if spread:
        lines += ["", "Over detector training seeds (variants v/s0, v/s1, ...), changed median / best classical:", ""]
        lines += [f"- {p} {v}: {lo:.3f} to {hi:.3f} over {n} seeds" for (p, v), (lo, hi, n) in spread.items()]
    for title, bars in (("the lawnmower report rooms'", BARS), ("the random-path report rooms'", OFF_SURVEY_BARS)):
        lines += ["", f"Bars ({title}), per policy: met or not.", "", "| bar | target | " + " | ".join(
            f"{a.policy} {a.variant}" for a in summary) + " |", "|---|---|" + "---|" * len(summary)]  # fmt: skip
        for label, key, op, target in bars:
            cells = []
            for a in summary:
                v = getattr(a, key)
                ok = np.isfinite(v) and (v <= target if op == "<=" else v >= target)
                cells.append(f"{v:.3f} {'met' if ok else 'NOT met'}")
            lines.append(f"| {label} | {op} {target:g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Per room",
        "",
        "| room | policy | variant | best classical | changed / classical | pairs | / oracle | / without novelty "
        "| nominal / fixed | nominal NEES |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in per_room:
        lines.append(
            f"| {r.room} | {r.policy} | {r.variant} | {r.best_classical} | {r.changed_ratio:.3f} | {r.pairs} "
            f"| {r.oracle_ratio:.3f} | {r.without_novelty:.3f} | {r.nominal_ratio:.3f} | {r.nominal_nees:.2f} |"
        )
    return "\n".join(lines)


def room_figure(rows: list[dict]):
    """Per-room ratio to the best classical policy on changed maps, rooms sorted: a colour per policy,
    a marker per detector variant, its training seeds side by side in the same style."""
    import matplotlib.pyplot as plt

    per_room = room_rows(rows)
    rooms = sorted({r.room for r in per_room})
    policies = sorted({r.policy for r in per_room})
    families = sorted({r.variant.split("/")[0] for r in per_room})
    fig, ax = plt.subplots(figsize=(max(6.0, 0.35 * len(rooms) + 2), 3.6))
    colours = plt.get_cmap("tab10")
    labelled: set[tuple[str, str]] = set()
    runs = {(r.policy, r.variant) for r in per_room}
    for policy, variant in sorted(runs, key=lambda pv: (pv[0], pv[1].split("/")[0], pv[1])):
        p, family = policies.index(policy), variant.split("/")[0]
        value = {r.room: r.changed_ratio for r in per_room if (r.policy, r.variant) == (policy, variant)}
        x = np.arange(len(rooms)) + 0.5 * (p - (len(policies) - 1) / 2) / len(policies)
        y = [value.get(room, np.nan) for room in rooms]
        label = None if (policy, family) in labelled else f"{policy} {family}"
        labelled.add((policy, family))
        marker = "os^vD"[families.index(family) % 5]
        ax.plot(x, y, marker, color=colours(p % 10), ms=4, alpha=0.8, ls="none", label=label)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(0.85, color="k", lw=0.8, ls=":")
    ax.set_xticks(range(len(rooms)), rooms, rotation=90, fontsize=7)
    ax.set_yscale("log")
    ticks = [0.25, 0.5, 0.85, 1.0, 1.5, 2.0, 3.0, 5.0]
    ax.yaxis.set_minor_formatter(plt.NullFormatter())
    ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_ylabel("ATE / best classical (changed maps)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig
