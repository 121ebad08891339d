"""The ablation's report: rows of numbers first (:func:`summary_rows`, :func:`paired_rows`), then
their markdown (:func:`summarize`), and the files of OUT (results.csv, summary.md, box plots)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data.atomic import atomic_file
from eval.ablation.methods import BASELINES, CLASSICAL, method
from eval.ablation.runner import RESULT_COLUMNS, started
from eval.metrics import paired_comparison

# The order of tables and the demo's policy list: the plain filter, the classical tricks, novelty, bounds.
POLICY_ORDER = (
    "fixed",
    "gating",
    "robust",
    "residual",
    "novelty",
    "novelty+bias",
    "novelty+gating",
    "novelty-mix+gating",
    "map+gating",
    "map+novelty+gating",
    "map+novelty-mix+gating",
    "oracle",
    "oracle-r",
    *BASELINES,
)


@dataclass(frozen=True)
class SummaryRow:
    """ATE RMSE of one scenario x policy x variant over its seeds."""

    scenario: str
    policy: str
    variant: str
    runs: int
    ate_mean: float
    ate_std: float
    p95_mean: float
    ratio_to_fixed: float  # NaN without a 'fixed' run of the scenario
    nees_in_band: float  # NaN where no run has a covariance


@dataclass(frozen=True)
class PairedRow:
    """A novelty policy paired seed by seed (:func:`eval.metrics.paired_comparison`) with the plain
    filter, the best classical policy of its scenario and the oracle (None: no shared seed)."""

    scenario: str
    policy: str
    variant: str
    vs_fixed: dict | None
    best_classical: str | None
    vs_classical: dict | None
    vs_oracle: dict | None


def _groups(rows: list[dict]) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["policy"], r["variant"]), []).append(r)
    return dict(sorted(groups.items(), key=_table_order))


def _table_order(item: tuple[tuple, object]) -> tuple:
    """Sort key of a ((scenario, policy, variant), runs) item: by scenario, then policy in
    ``POLICY_ORDER`` (unknown names last), then variant."""
    (scenario, policy, variant), _ = item
    rank = POLICY_ORDER.index(policy) if policy in POLICY_ORDER else len(POLICY_ORDER)
    return (scenario, rank, variant)


def summary_rows(rows: list[dict]) -> list[SummaryRow]:
    groups = _groups(rows)
    fixed = {k[0]: np.mean([r["ate_rmse"] for r in v]) for k, v in groups.items() if k[1] == "fixed"}
    out = []
    for (sc, pol, var), rs in groups.items():
        a = np.array([r["ate_rmse"] for r in rs], float)
        nees = np.array([r["nees_in_band"] for r in rs], float)
        ratio = np.mean(a) / fixed[sc] if sc in fixed and fixed[sc] > 0 else float("nan")
        p95 = float(np.mean(np.array([r["ate_p95"] for r in rs], float)))
        nees_mean = float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan")
        out.append(SummaryRow(sc, pol, var, len(rs), float(np.mean(a)), float(np.std(a)), p95, ratio, nees_mean))
    return out


def paired_rows(rows: list[dict]) -> list[PairedRow]:
    by_seed = {k: {r["seed"]: r["ate_rmse"] for r in rs} for k, rs in _groups(rows).items()}
    out = []
    for (sc, pol, var), runs in by_seed.items():
        if not method(pol).reads_novelty:
            continue
        classical = {p: np.mean(list(by_seed[(sc, p, "-")].values())) for p in CLASSICAL if (sc, p, "-") in by_seed}
        best = min(classical, key=classical.get) if classical else None
        fixed, vs, oracle = (_paired(runs, by_seed.get((sc, p, "-"), {})) for p in ("fixed", best, "oracle"))
        out.append(PairedRow(sc, pol, var, fixed, best if vs else None, vs, oracle))
    return out


def _paired(runs: dict[int, float], reference: dict[int, float]) -> dict | None:
    """:func:`eval.metrics.paired_comparison` over the seeds both ran; None if they share none."""
    seeds = sorted(set(runs) & set(reference))
    if not seeds:
        return None
    return paired_comparison(np.array([runs[s] for s in seeds]), np.array([reference[s] for s in seeds]))


def summarize(rows: list[dict]) -> str:
    """Markdown: the summary table, then the paired table (if any novelty policy ran)."""
    lines = [
        "| scenario | policy | variant | runs | ATE RMSE [m] | ATE p95 [m] | ratio to fixed | NEES in band |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary_rows(rows):
        nees = f"{r.nees_in_band:.2f}" if np.isfinite(r.nees_in_band) else "-"
        lines.append(
            f"| {r.scenario} | {r.policy} | {r.variant} | {r.runs} | {r.ate_mean:.3f} +- {r.ate_std:.3f} | "
            f"{r.p95_mean:.3f} | {r.ratio_to_fixed:.2f} | {nees} |"
        )
    paired = [_paired_line(p) for p in paired_rows(rows)]
    if not paired:
        return "\n".join(lines)
    return "\n".join(
        lines
        + [
            "",
            "Paired by seed: each novelty policy's ATE RMSE against the plain filter, the best classical policy "
            f"of its scenario (lowest mean among {', '.join(CLASSICAL)}) and the oracle. Difference: mean "
            "+- standard error of the per-seed differences [mm]; seeds: at or below the classical one; p: "
            "two-sided Wilcoxon signed-rank test of the differences.",
            "",
            "| scenario | policy | variant | / fixed | best classical | / classical | difference [mm] | seeds | p "
            "| / oracle |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *paired,
        ]
    )


def _paired_line(p: PairedRow) -> str:
    vs = p.vs_classical
    if vs:
        se = f" +- {1e3 * vs['se']:.3f}" if np.isfinite(vs["se"]) else ""  # one seed: no spread
        pv = f"{vs['p']:.2f}" if np.isfinite(vs["p"]) else "-"
        detail = (
            f"{p.best_classical} | {vs['ratio']:.4f} | {1e3 * vs['difference']:+.3f}{se} | "
            f"{vs['at_or_below']} of {vs['n']} | {pv}"
        )
    else:
        detail = "- | - | - | - | -"
    return f"| {p.scenario} | {p.policy} | {p.variant} | {_ratio(p.vs_fixed)} | {detail} | {_ratio(p.vs_oracle)} |"


def _ratio(comparison: dict | None) -> str:
    return f"{comparison['ratio']:.3f}" if comparison else "-"


def write_outputs(out: Path, rows: list[dict], cfg_text: str, extra: dict) -> None:
    """results.csv, summary.md, box plots and run.json, each written atomically into ``out``."""
    from eval import figures

    with atomic_file(out / "results.csv") as f:
        f.write(",".join(RESULT_COLUMNS) + "\n")
        for r in rows:
            f.write(",".join(_fmt(r[c]) for c in RESULT_COLUMNS) + "\n")
    from eval.ablation.rooms import room_figure, summarize_rooms

    ran = started(rows)
    rooms = summarize_rooms(ran)  # generated rooms: the cross-room tables, and their figure
    with atomic_file(out / "summary.md") as f:
        f.write(
            "# Ablation\n\n" + (rooms + "\n\n## Every map\n\n" if rooms else "") + summarize(ran) + "\n"
            + _never_started(rows) + _not_run(extra.get("not_run", []))
        )  # fmt: skip
    figures.save(figures.box_plots(ran, order=POLICY_ORDER), out / "ate_boxplots.png")
    if rooms:
        figures.save(room_figure(ran), out / "rooms.png")
    with atomic_file(out / "run.json") as f:
        json.dump({"config": cfg_text, **extra}, f, indent=2)


def _never_started(rows: list[dict]) -> str:
    """The runs left out of every table because the filter never started on their recording."""
    failed = sorted({(r["scenario"], r["seed"]) for r in rows if not r.get("started", 1)})
    if not failed:
        return ""
    listed = ", ".join(f"{sc} seed {seed}" for sc, seed in failed)
    return (
        f"\nLeft out of every table and ratio: {len(failed)} recording(s) on which the filter never started "
        f"(no self-consistent fix from three or more anchors): {listed}.\n"
    )


def _not_run(pairs: list[str]) -> str:
    """The methods a recording cannot run (``plan`` leaves them out), so that no row goes missing unsaid."""
    if not pairs:
        return ""
    return (
        f"\nNot run, as the recording cannot give what the method needs (the oracles and the detector's "
        f"policies a simulated map, odometry models and odometry-only the recording's odometry): {', '.join(pairs)}.\n"
    )


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)
