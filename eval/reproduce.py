"""``epsnode reproduce``: the paper's evaluation end to end, on simulated cases and real CIRs.

Simulates D nominal fingerprint datasets and one dataset per case, trains each variant with the
paper's best setting (Table 2) on the nominal data only, and writes into OUT:

- ``report.md``: the Table 3 analogue (KL between the truth and predicted map PDFs) beside the
  paper's numbers, per-measurement AUROC / AP of e_i for |bias| > 0.10 m, and, when the Kolakowski
  logs are available, AUROC for LOS vs NLOS and LOS vs NDP NLOS on held-out links;
- ``results.json`` with every number; figures: the 3 x 3 heat maps (variants x cases), the truth
  maps, a 3-D bar plot of e_total and per-anchor maps for case B.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from tqdm import tqdm

from data.atomic import atomic_dir
from data.sim import load_scenario, simulate_campaign
from data.sim.paper import CASE_SEED, CASES
from eval import figures
from novelty import DEFAULT_CORRUPTION, VARIANTS
from novelty.detector import EPSNoDe
from novelty.evaluation import bias_detection, link_split_detection, map_divergence
from novelty.maps import grid_maps

PAPER_TABLE3 = {"rng": (0.15, 0.19, 0.14), "ma": (0.50, 0.46, 0.31), "pca": (0.83, 1.36, 2.15)}


def reproduce(
    out: str | Path,
    datasets: int = 5,
    samples: int = 20,
    epochs: int = 300,
    seed: int = 0,
    variants: tuple[str, ...] = VARIANTS,
    corruption: float = DEFAULT_CORRUPTION,
    kolakowski=None,
    kolakowski_splits: int = 3,
    progress: bool = True,
) -> dict:
    t0 = time.perf_counter()
    steps = tqdm(
        total=1 + 2 * len(variants) * (1 + len(CASES)) + (len(variants) if kolakowski is not None else 0),
        desc="reproduce",
        unit="step",
        disable=None if progress else True,
    )
    nominal = [simulate_campaign("nominal", s, samples=samples) for s in range(datasets)]
    cases = {c: simulate_campaign(c, CASE_SEED, samples=samples) for c in CASES}
    steps.update()
    results: dict = {
        "datasets": datasets,
        "samples_per_anchor": samples,
        "epochs": epochs,
        "seed": seed,
        "corruption": corruption,
        "kl": {},
        "detection": {},
        "training": {},
    }
    # The paper's plain autoencoders, then (beyond the paper) the same ones trained as denoising
    # autoencoders, epsnode's default; the figures show the paper's.
    runs = [(v, v, 0.0) for v in variants] + [(f"{v}+denoising", v, corruption) for v in variants]
    maps: dict = {}
    for name, v, share in runs:
        det = EPSNoDe(v, epochs=epochs, seed=seed, corruption=share).fit(nominal)
        steps.update()
        maps.update(_score_cases(det, name, cases, results, steps.update))
    if kolakowski is not None:
        results["kolakowski"] = {}
        for v in variants:
            results["kolakowski"][v] = link_split_detection(
                kolakowski, v, splits=kolakowski_splits, seed=seed, epochs=epochs, corruption=0.0
            )
            steps.update()
    steps.close()
    results["seconds"] = time.perf_counter() - t0

    _write(out, results, maps, variants)
    return results


def _score_cases(det: EPSNoDe, name: str, cases: dict, results: dict, step) -> dict:
    """One detector's training figures, map divergence and detection on every case, into
    ``results``; returns its grid maps if it is a plain (paper) autoencoder."""
    results["training"][name] = {
        "n_features": det.n_features_in_,
        "epochs": det.result_.epochs,
        "val_loss": det.result_.best_val_loss,
    }
    maps = {}
    for c, rec in cases.items():
        scores = det.score_recording(rec)
        results["kl"].setdefault(name, {})[c] = map_divergence(rec, scores)
        results["detection"].setdefault(name, {})[c] = bias_detection(rec, scores)
        if det.corruption == 0.0:
            maps[(det.features, c)] = grid_maps(rec, scores)
        step()
    return maps


def _write(out: str | Path, results: dict, maps: dict, variants: tuple[str, ...]) -> None:
    """The figures, results.json and report.md, into ``out`` at once."""
    scenario = load_scenario("nominal")
    with atomic_dir(out) as tmp:
        figures.save(
            figures.heatmap_grid(scenario, {k: m.e_total for k, m in maps.items()}, list(variants), list(CASES)),
            tmp / "heatmaps.png",
        )
        truth = {("truth", c): maps[(variants[0], c)].truth for c in CASES}
        figures.save(
            figures.heatmap_grid(
                scenario, truth, ["truth"], list(CASES), title="true mean |range error| per grid point"
            ),
            tmp / "truth.png",
        )
        focus = "ma" if "ma" in variants else variants[0]
        figures.save(
            figures.bar3d(scenario, maps[(focus, "case-b")].e_total, f"EPSNoDe_{focus.upper()}, case B"),
            tmp / "bar3d-case-b.png",
        )
        figures.save(
            figures.anchor_maps(
                scenario, maps[(focus, "case-b")].anchors, f"EPSNoDe_{focus.upper()}, case B: e_i per anchor"
            ),
            tmp / "anchors-case-b.png",
        )
        (tmp / "results.json").write_text(json.dumps(results, indent=2) + "\n")
        (tmp / "report.md").write_text(report_markdown(results, variants))


def _rows(variants: tuple[str, ...]) -> list[tuple[str, str]]:
    """Result keys and table labels: the paper's plain autoencoders, then the denoising ones."""
    plain = [(v, f"EPSNoDe_{v.upper()}") for v in variants]
    return plain + [(f"{v}+denoising", f"EPSNoDe_{v.upper()}, denoising (epsnode)") for v in variants]


def report_markdown(results: dict, variants: tuple[str, ...]) -> str:
    lines = [
        "# EPSNoDe reproduction",
        "",
        f"{results['datasets']} nominal datasets x {results['samples_per_anchor']} ranges per anchor and grid "
        f"point; one dataset per case; at most {results['epochs']} epochs, seed {results['seed']}.",
        "",
        "## Table 3: KL divergence, truth map PDF vs predicted map PDF (lower is better)",
        "",
        "| Architecture | Case A | Case B | Case C | paper: A | paper: B | paper: C |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, label in _rows(variants):
        kl = results["kl"][name]
        paper = PAPER_TABLE3[name] if name in PAPER_TABLE3 else ("", "", "")
        lines.append(
            f"| {label} | "
            + " | ".join(f"{kl[c]:.3f}" for c in CASES)
            + " | "
            + " | ".join(f"{p:.2f}" if p != "" else "-" for p in paper)
            + " |"
        )
    lines += [
        "",
        "## Per-measurement detection of |bias| > 0.10 m by e_i (AUROC / average precision)",
        "",
        "| Architecture | Case A | Case B | Case C |",
        "|---|---|---|---|",
    ]
    for name, label in _rows(variants):
        d = results["detection"][name]
        cells = [f"{d[c]['auroc']:.3f} / {d[c]['ap']:.3f} ({d[c]['positives']} of {d[c]['n']})" for c in CASES]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if "kolakowski" in results:
        lines += _kolakowski_table(results["kolakowski"], variants)
    lines += [
        "",
        "![e_total heat maps](heatmaps.png)",
        "",
        "![truth](truth.png)",
        "",
        "![3-D bars](bar3d-case-b.png)",
        "",
        "![per-anchor maps](anchors-case-b.png)",
        "",
        f"Ran in {results['seconds']:.0f} s.",
        "",
    ]
    return "\n".join(lines)


def _kolakowski_table(kolakowski: dict, variants: tuple[str, ...]) -> list[str]:
    lines = [
        "",
        "## Real CIRs (Kolakowski): trained on LOS links only, held-out links, AUROC (mean +- std over link splits)",
        "",
        "| Architecture | LOS vs NLOS | LOS vs NDP NLOS |",
        "|---|---|---|",
    ]
    for v in variants:
        k = kolakowski[v]
        lines.append(
            f"| EPSNoDe_{v.upper()} | {k['los_vs_nlos']['mean']:.3f} +- {k['los_vs_nlos']['std']:.3f} | "
            f"{k['los_vs_ndp']['mean']:.3f} +- {k['los_vs_ndp']['std']:.3f} |"
        )
    return lines
