"""The filter told the wrong range sigma: how far its ATE and NEES move.

    python -m eval.noise_study --out DIR [--seeds 0-4] [--duration 60]

For each scenario (``nominal``, ``case-c`` and a generated tuning room) and seed, one simulated
trajectory; the default filter (``gating``, the ``auto`` motion model) runs told ``f`` x the
recording's true sigma for every ``f`` in :data:`FACTORS`, each of :data:`WAYS`: the told sigma
while the log agrees with it within ``Config.sigma_band`` 1.3, the learned one once it does not
(the default); each anchor's noise learned from the first range (``Config.learn_noise``,
``--learn-sigma``); and held as told (``--sigma-band inf``). Per scenario, factor and
way, the table gives the ATE over the same way's ATE told the true sigma (median and worst over
seeds), the share of time the 2-D NEES is in its 95 % band (median) and, with the band, in how many
seeds the log overruled the told sigma.
Then the real logs of ``../shared/data`` (where present: Labyrinth and the four Hanyang runs), told
their own sigma, each way, with the band's verdict, each anchor's learned sigma at the end and
how its ranges less the true distances scatter and grow with the distance. Writes
``DIR/noise.json`` and ``DIR/noise.md``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from data.atomic import atomic_dir
from data.sim import simulate_trajectory
from data.truth import range_errors, true_ranges
from eval.arguments import seed_range
from eval.evaluate import run_metrics
from eval.pipeline import run
from eval.trajectory_io import Trajectory
from localization.ekf import Config, range_sigma

FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
HANYANG = "hanyang/Dynamic_measurements/{}/Trajectory_A/Case_{}"
REAL = {"labyrinth": ("labyrinth", "labyrinth")} | {
    f"hanyang-{kind.lower()}-a{case}": ("hanyang", HANYANG.format(kind, case))
    for kind in ("LOS", "NLOS")
    for case in (1, 2)
}
SCENARIOS = ("nominal", "case-c", "generate:1003")  # a tuning room (rooms-tuning.toml: 1000-1009)
POLICY = "gating"
# Each way's settings beside the told sigma: the band (the default), learned from the first range, held as told.
WAYS = {"band 1.3": {"sigma_band": 1.3}, "learned": {"learn_noise": True}, "as told": {"sigma_band": math.inf}}


def one_run(rec, sigma: float, way: str) -> dict:
    res = run(rec, POLICY, config=Config(sigma=sigma, **WAYS[way]))
    traj = Trajectory(res.t, res.position[:, :2], res.heading, res.position_cov)
    dg = res.diagnostics
    m = run_metrics(rec, traj, dg["nis"][dg["used"] == 1])
    last = [dg["sigma"][dg["anchor_id"] == i][-1] for i in rec.anchor_ids if np.any(dg["anchor_id"] == i)]
    return {
        "ate": m["ate"]["rmse"], "nees_in_band": m["consistency"]["nees_in_band"], "sigma_end": last,
        "verdict": res.sigma_verdict, "overruled": not res.sigma_verdict.startswith("as told"),
    }  # fmt: skip


def range_error_profile(rec) -> dict:
    """Per anchor, of the ranges less the true distances within 1 m of them (no gross outliers): their
    scatter about their mean [m], and the slope of a line fitted against the true distance [m/m]."""
    errors, distances = range_errors(rec), true_ranges(rec)
    sd, slope = [], []
    for i in rec.anchor_ids:
        near = (rec.ranges.anchor_id == i) & (np.abs(errors) < 1.0)
        if near.sum() < 3:
            continue
        sd.append(float(np.std(errors[near])))
        slope.append(float(np.polyfit(distances[near], errors[near], 1)[0]))
    return {"truth_sd": sd, "truth_slope": slope}


def study(seeds: list[int], duration: float) -> list[dict]:
    rows = []
    for scenario in SCENARIOS:
        for seed in seeds:
            rec = simulate_trajectory(scenario, seed, duration=duration)
            true = range_sigma(rec.meta)
            for way in WAYS:
                for f in FACTORS:
                    rows.append({"scenario": scenario, "seed": seed, "factor": f, "way": way}
                                | one_run(rec, f * true, way))  # fmt: skip
                    print(f"{scenario} seed {seed} x{f} {way}: ATE {rows[-1]['ate']:.3f} m", flush=True)
    return rows


def real_logs() -> list[dict]:
    """The shared real logs, told their own sigma, learned and as told (none where they are absent)."""
    from data.importers import IMPORTERS

    rows = []
    for name, (importer, where) in REAL.items():
        if not (SHARED / where).exists():
            continue
        rec = IMPORTERS[importer](SHARED / where)
        profile = range_error_profile(rec)
        for way in WAYS:
            rows.append({"recording": name, "way": way} | one_run(rec, range_sigma(rec.meta), way) | profile)
    return rows


def real_table(rows: list[dict]) -> str:
    out = [
        "| recording | " + " | ".join(f"{w}: ATE [m] | NEES in band" for w in WAYS)
        + " | band 1.3: range sigma | learned sigma, each anchor [cm] | ranges less the truth: scatter [cm]"
        " | and their slope [cm/m] |",
        "|---|" + "---|---|" * len(WAYS) + "---|---|---|---|",
    ]  # fmt: skip
    for name in dict.fromkeys(r["recording"] for r in rows):
        ways = {r["way"]: r for r in rows if r["recording"] == name}
        cells = [f"{ways[w]['ate']:.3f} | {ways[w]['nees_in_band']:.2f}" for w in WAYS]
        cells.append(ways["band 1.3"]["verdict"])
        for k in ("sigma_end", "truth_sd", "truth_slope"):
            cells.append(" / ".join(f"{100 * v:.1f}" for v in ways["learned"][k]))
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def table(rows: list[dict]) -> str:
    """One line per scenario and factor: each way's ATE ratio to told-true and NEES in band, and in how
    many seeds the band 1.3 went on the learned sigma."""
    out = [
        "| scenario | told / true sigma | "
        + " | ".join(f"{w}: ATE / told true (median, worst) | NEES in band" for w in WAYS)
        + " | band 1.3: seeds overruled |",
        "|---|---|" + "---|---|" * len(WAYS) + "---|",
    ]  # fmt: skip
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        for f in FACTORS:
            cells = []
            for way in WAYS:
                same = [r for r in rows if (r["scenario"], r["way"]) == (scenario, way)]
                mine = [r for r in same if r["factor"] == f]
                ref = {r["seed"]: r["ate"] for r in same if r["factor"] == 1.0}
                ratio = np.array([r["ate"] / ref[r["seed"]] for r in mine])
                band = np.median([r["nees_in_band"] for r in mine])
                cells += [f"{np.median(ratio):.3f}, {ratio.max():.3f}", f"{band:.2f}"]
            mine = [r for r in rows if (r["scenario"], r["way"], r["factor"]) == (scenario, "band 1.3", f)]
            cells.append(f"{sum(r['overruled'] for r in mine)} of {len(mine)}")
            out.append(f"| {scenario} | {f:g} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def study_arguments(prog: str, doc: str) -> argparse.ArgumentParser:
    """A study's command line: ``--out DIR`` and ``--seeds`` (0-4 unless given)."""
    p = argparse.ArgumentParser(prog=f"python -m {prog}", description=doc.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=seed_range, default=list(range(5)))
    return p


def write_study(out: Path, stem: str, data: dict, text: str) -> None:
    """A study's rows (``OUT/STEM.json``) and tables (``OUT/STEM.md``), the folder written whole or
    not at all; the tables printed."""
    with atomic_dir(out) as tmp:
        (tmp / f"{stem}.json").write_text(json.dumps(data, indent=1) + "\n")
        (tmp / f"{stem}.md").write_text(text)
    print(text)


def main(argv: list[str] | None = None) -> int:
    p = study_arguments("eval.noise_study", __doc__)
    p.add_argument("--duration", type=float, default=60.0)
    args = p.parse_args(argv)
    rows, real = study(args.seeds, args.duration), real_logs()
    write_study(
        args.out, "noise", {"simulated": rows, "real": real}, table(rows) + ("\n" + real_table(real) if real else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
