"""Which per-range evidence predicts a range's error best, measured before any feature is changed.

    python -m eval.evidence_study CONFIG --work DIR --out OUT [--variant rng-fp]

On the rooms of an ablation config (the tuning rooms: ``eval/configs/rooms-tuning-random.toml``,
``rooms-tuning.toml``), with the recordings and detectors its ``epsnode ablate CONFIG --out DIR``
made (made here where missing), every range of every test recording is given its **novel error**:
its true error minus the nominal radio map's value at the tag's true position - what the map does
not know, which is what a detector is for. A range is **novel** when that exceeds
``novelty.evaluation.BIAS_THRESHOLD`` (0.10 m). Each candidate predictor is then measured by

- AUROC for novel ranges, pooled over the rooms' changed maps, and per anchor (the median over
  (recording, anchor) pairs with at least ``MIN_PER_CLASS`` ranges of each class: an anchor's score
  is only read against itself);
- Spearman's rank correlation with the novel error's size, over novel ranges (does it say how much?).

Candidates (all per range row): ``score`` the detector's calibrated error estimate (what the
``novelty`` policy reads), ``e_i`` its raw reconstruction error, ``held-out e_i`` the same with the
anchor left out of its own reconstruction (``EPSNoDe.held_out_errors``), ``residual`` the
leave-one-anchor-out multilateration residual, and from the CIR: ``fp deficit`` (rx - first-path
power [dB]), ``rise time`` (samples from the first path to the strongest), ``-kurtosis`` of the
CIR window, and ``fp share`` (minus the first path's amplitude over the window's peak): each
signed so that larger means more suspect.
Where ``../shared/data`` holds Kolakowski's labelled CIR logs (real DW1000 links in a furnished
apartment), the CIR predictors are measured there too: AUROC for the NLoS label, and for a range
error above the threshold beyond the line-of-sight links' median (the ranging's constant offset).
Writes OUT/evidence.json and OUT/evidence.md.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import kurtosis, spearmanr

from data.recording import Recording, load_recording
from data.truth import range_errors, ranging_tag_positions
from eval.ablation.config import load_config
from eval.ablation.plan import prepare
from eval.noise_study import SHARED, write_study
from localization.ranges import range_residual_scores
from novelty.detector import EPSNoDe
from novelty.evaluation import BIAS_THRESHOLD, detection
from novelty.features import CIR_PRE, cir_windows, first_path_deficit

# An anchor's AUROC is read where it has this many novel ranges and this many others: fewer make it noise.
MIN_PER_CLASS = 30
CIR_PREDICTORS = ("fp deficit", "rise time", "-kurtosis", "fp share")
PREDICTORS = ("score", "e_i", "held-out e_i", "residual", *CIR_PREDICTORS)


def cir_evidence(rec: Recording) -> dict[str, np.ndarray]:
    """The CIR's summaries per range row (NaN everywhere without CIRs)."""
    n = len(rec.ranges)
    r = rec.ranges
    out = {k: np.full(n, np.nan) for k in CIR_PREDICTORS}
    if "rx_power" in r and "fp_power" in r:
        out["fp deficit"] = first_path_deficit(rec)
    if rec.cir is None or "cir_row" not in r:
        return out
    rows = np.flatnonzero(np.asarray(r.cir_row) >= 0)
    w = cir_windows(rec, rows)
    out["rise time"][rows] = np.argmax(w, axis=1) - CIR_PRE
    out["-kurtosis"][rows] = -kurtosis(w, axis=1)  # a blocked first path spreads the energy: flatter
    out["fp share"][rows] = -w[:, CIR_PRE] / np.maximum(w.max(axis=1), 1e-12)
    return out


def novel_error(rec: Recording, detector: EPSNoDe) -> np.ndarray:
    """Each range's true error less the radio map's value at the tag's true position (NaN: unknown)."""
    err = range_errors(rec)
    pos = ranging_tag_positions(rec)
    known = detector.radio_map_
    if known is None:
        return err
    ids = rec.ranges.anchor_id
    ok = np.isfinite(pos[:, 0])
    out = np.full(len(err), np.nan)
    out[ok] = err[ok] - known.at(ids[ok], pos[ok, 0], pos[ok, 1])
    return out


def evidence(rec: Recording, detector: EPSNoDe) -> dict[str, np.ndarray]:
    """Every predictor of :data:`PREDICTORS` per range row of ``rec``."""
    s = detector.score_recording(rec, held_out=True)
    out = {"score": s.error, "e_i": s.score, "held-out e_i": s.held_out}
    out["residual"] = range_residual_scores(rec, detector.config_.window)
    out.update(cir_evidence(rec))
    return out


def room_rows(config: Path, work: Path, variant: str = "rng-fp") -> list[dict]:
    """Per test recording of ``config`` (made under ``work``): its room, whether its map changed,
    and per range its anchor, novel error and every predictor, the detector's from its ``variant``
    (the first training seed's, where several were trained)."""
    cfg = replace(load_config(config), policies=["novelty"], variants=[variant])
    units, _ = prepare(cfg, work, progress=False)
    rows, seen = [], set()
    for u in units:
        if u.recording in seen or not u.simulated:
            continue
        seen.add(u.recording)
        rec, det = load_recording(u.recording), EPSNoDe.load(u.model)
        rows.append(
            {
                "room": u.room,
                "recording": Path(u.recording).name,
                "variant": u.variant,
                "changed": u.scenario != u.room,
                "anchor": np.asarray(rec.ranges.anchor_id),
                "novel": novel_error(rec, det),
                **evidence(rec, det),
            }
        )
    return rows


def measure(rows: list[dict]) -> list[dict]:
    """Per predictor: pooled and per-anchor AUROC for novel ranges, Spearman with the novel error's size."""
    changed = [r for r in rows if r["changed"]]
    out = []
    for name in PREDICTORS:
        pooled_s, pooled_y, per_anchor, sizes = [], [], [], []
        for r in changed:
            novel = r["novel"]
            ok = np.isfinite(novel) & np.isfinite(r[name])
            y = novel > BIAS_THRESHOLD
            pooled_s.append(r[name][ok])
            pooled_y.append(y[ok])
            for a in np.unique(r["anchor"]):
                m = ok & (r["anchor"] == a)
                if min(y[m].sum(), (~y[m]).sum()) >= MIN_PER_CLASS:
                    per_anchor.append(detection(r[name][m], y[m])["auroc"])
            big = ok & y
            sizes.append((r[name][big], novel[big]))
        s, y = np.concatenate(pooled_s), np.concatenate(pooled_y)
        pooled = detection(s, y)
        x, e = (np.concatenate(v) for v in zip(*sizes, strict=True))
        rho = float(spearmanr(x, e).statistic) if len(x) > 2 and np.ptp(x) > 0 else float("nan")
        out.append(
            {
                "predictor": name,
                "ranges": pooled["n"],
                "novel": pooled["positives"],
                "auroc_pooled": pooled["auroc"],
                "auroc_per_anchor_median": float(np.nanmedian(per_anchor)) if per_anchor else float("nan"),
                "anchor_pairs": len(per_anchor),
                "spearman_size": rho,
            }
        )
    return out


KOLAKOWSKI = SHARED / "kolakowski-cirs-2018"


def real_rows() -> list[dict]:
    """The CIR predictors on Kolakowski's real links (none where the folder is absent)."""
    if not KOLAKOWSKI.exists():
        return []
    from data.importers import import_kolakowski

    rec = import_kolakowski(KOLAKOWSKI, progress=False)
    ev = cir_evidence(rec)
    nlos = np.asarray(rec.ranges.channel) > 0
    # DistRaw carries the ranging's constant offset: the error beyond the line-of-sight links' median.
    err = range_errors(rec)
    long = err - np.median(err[~nlos]) > BIAS_THRESHOLD
    out = []
    for name in CIR_PREDICTORS:
        a, b = detection(ev[name], nlos), detection(ev[name], long)
        out.append({"predictor": name, "ranges": a["n"], "nlos": a["positives"], "auroc_nlos": a["auroc"],
                    "long": b["positives"], "auroc_long": b["auroc"]})  # fmt: skip
    return out


def table(results: list[dict], config: Path, real: list[dict], variant: str = "rng-fp") -> str:
    lines = [
        f"Evidence for novel ranges (novel error > {BIAS_THRESHOLD:g} m) on the changed maps of {config} "
        f"(the detector's: {variant}):",
        "",
        "| predictor | ranges | novel | AUROC pooled | AUROC per anchor (median) | (recording, anchor) pairs "
        "| Spearman with size (novel ranges) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['predictor']} | {r['ranges']} | {r['novel']} | {r['auroc_pooled']:.3f} "
            f"| {r['auroc_per_anchor_median']:.3f} | {r['anchor_pairs']} | {r['spearman_size']:.3f} |"
        )
    if real:
        lines += [
            "",
            "The CIR's summaries on Kolakowski's real links (DW1000, a furnished apartment):",
            "",
            f"| predictor | ranges | NLoS | AUROC for NLoS | error > LoS median + {BIAS_THRESHOLD:g} m "
            "| AUROC for that error |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['predictor']} | {r['ranges']} | {r['nlos']} | {r['auroc_nlos']:.3f} | {r['long']} "
            f"| {r['auroc_long']:.3f} |"
            for r in real
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.evidence_study", description=__doc__.splitlines()[0])
    p.add_argument("config", type=Path)
    p.add_argument("--work", type=Path, required=True, help="the ablation's folder (recordings, models)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--variant", default="rng-fp", help="the detector whose scores are read (default rng-fp)")
    args = p.parse_args(argv)
    results, real = measure(room_rows(args.config, args.work, args.variant)), real_rows()
    data = {"config": str(args.config), "variant": args.variant, "predictors": results, "kolakowski": real}
    write_study(args.out, "evidence", data, table(results, args.config, real, args.variant))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
