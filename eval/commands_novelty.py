"""The novelty commands of ``epsnode``: train, score, maps, search, reproduce (see ``eval.cli``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from data.errors import UserError
from data.radiomap import BANDWIDTH
from eval.arguments import COUNT, SEED, SHARE, command, executor_args, integer, real
from novelty import DEFAULT_CORRUPTION, VARIANTS
from novelty.search import PAPER_GRID  # stdlib only: keeps --help instant


def _train_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("nominal", nargs="+", type=Path, help="nominal recordings (campaigns or trajectories)")
    s.add_argument("--features", choices=VARIANTS, default="rng")
    s.add_argument("--e1", type=integer(1, 100_000), help="E1 = D1 width (default: the paper's best for the variant)")
    s.add_argument("--e2", type=integer(1, 100_000), help="E2 (latent) width")
    s.add_argument("--batch-size", type=integer(1, 10**7))
    s.add_argument("--lr", type=real(0.0, 10.0, open_lo=True))
    s.add_argument("--epochs", type=COUNT, default=300)
    s.add_argument(
        "--patience", type=integer(0, 10**6), default=25, help="early stopping on the nominal validation split"
    )
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument(
        "--corruption",
        type=SHARE,
        default=DEFAULT_CORRUPTION,
        help="share of training vectors with synthetic NLoS (1..n ranges lengthened by 5 cm - 3 m), target "
        f"clean: a denoising autoencoder (default {DEFAULT_CORRUPTION}; 0 trains the paper's plain autoencoder)",
    )
    s.add_argument(
        "--map-bandwidth",
        type=real(0.0, 10.0, open_lo=True),
        default=BANDWIDTH,
        help=f"the radio map's smoothing [m], fitted where the recordings have ground truth (default {BANDWIDTH})",
    )
    s.add_argument("--out", type=Path, required=True, help="model file to write")


@command("train", "train an EPSNoDe detector on nominal recordings", _train_args)
def _train(args: argparse.Namespace) -> None:
    from data import load_recording
    from novelty.detector import EPSNoDe

    recs = [load_recording(p) for p in args.nominal]
    det = EPSNoDe(
        args.features,
        args.e1,
        args.e2,
        args.batch_size,
        args.lr,
        epochs=args.epochs,
        patience=args.patience,
        seed=args.seed,
        progress=True,
        corruption=args.corruption,
        map_bandwidth=args.map_bandwidth,
    ).fit(recs)
    det.save(args.out)
    r = det.result_
    print(
        f"wrote {args.out}: EPSNoDe_{args.features.upper()} N={det.n_features_in_} E1={det.config_.e1} "
        f"E2={det.config_.e2}, {r.epochs} epochs, best nominal validation loss {r.best_val_loss:.5f} "
        f"(epoch {r.best_epoch + 1}); "
        + (
            f"radio map of {det.radio_map_.bias.shape[1]} x {det.radio_map_.bias.shape[2]} cells"
            if det.radio_map_ is not None
            else "no radio map (a nominal recording has no ground truth)"
        )
    )


def _score_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("model", type=Path)
    s.add_argument("recording", type=Path)
    s.add_argument("--out", type=Path, required=True)


@command("score", "score every range of a recording: scores.csv", _score_args)
def _score(args: argparse.Namespace) -> None:
    import numpy as np

    from data import load_recording
    from data.atomic import atomic_dir
    from data.csvio import write_columns
    from novelty.detector import EPSNoDe

    det = EPSNoDe.load(args.model)
    rec = load_recording(args.recording)
    s = det.score_recording(rec)
    with atomic_dir(args.out) as tmp:
        write_columns(
            tmp / "scores.csv",
            ["t", "anchor_id", "score", "e_total", "error"],
            [rec.ranges.t, rec.ranges.anchor_id, s.score, s.e_total, s.error],
        )
    scored = np.isfinite(s.score)
    print(
        f"wrote {args.out}/scores.csv: {int(scored.sum())} of {len(scored)} ranges scored, "
        f"median e_i {np.nanmedian(s.score):.4f} m, median e_total {np.nanmedian(s.e_total):.4f} m"
    )


def _maps_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("model", type=Path)
    s.add_argument("recording", type=Path)
    s.add_argument("--scenario", help="scenario for the figures (default: the recording's)")
    s.add_argument("--out", type=Path, required=True)


@command("maps", "per-grid-point maps of a campaign: maps.csv and heat maps", _maps_args)
def _maps(args: argparse.Namespace) -> None:
    import numpy as np

    from data import load_recording
    from data.atomic import atomic_dir
    from data.csvio import write_columns
    from data.sim import load_scenario
    from eval import figures
    from novelty.detector import EPSNoDe
    from novelty.kde import map_kl
    from novelty.maps import grid_maps

    det = EPSNoDe.load(args.model)
    rec = load_recording(args.recording)
    if rec.grid is None:
        raise UserError(f"{args.recording}: maps need a fingerprint campaign (grid.csv)")
    m = grid_maps(rec, det.score_recording(rec))
    names = ["point_id", "x", "y", "e_total"] + [f"e_{a}" for a in m.anchor_ids] + ["truth"]
    columns = [rec.grid.point_id, m.points[:, 0], m.points[:, 1], m.e_total, *m.anchors.T, m.truth]
    with atomic_dir(args.out) as tmp:
        write_columns(tmp / "maps.csv", names, columns)
        scenario = load_scenario(args.scenario or rec.meta.get("scenario", "nominal"))
        figures.save(
            figures.heatmap_grid(
                scenario,
                {("e_total", "model"): m.e_total, ("e_total", "truth"): m.truth},
                ["e_total"],
                ["model", "truth"],
            ),
            tmp / "e_total.png",
        )
        figures.save(figures.anchor_maps(scenario, m.anchors, "e_i per anchor"), tmp / "anchors.png")
        figures.save(figures.bar3d(scenario, m.e_total, "e_total"), tmp / "bar3d.png")
    kl = map_kl(m.points, m.truth, m.e_total) if np.all(np.isfinite(m.truth)) else float("nan")
    print(f"wrote {args.out}: maps.csv, e_total.png, anchors.png, bar3d.png; KL(truth || e_total) = {kl:.3f}")


def _search_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("nominal", nargs="+", type=Path)
    s.add_argument("--features", nargs="+", choices=list(PAPER_GRID), default=list(PAPER_GRID))
    s.add_argument("--epochs", type=COUNT, default=300)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--limit", type=COUNT, help="only the first N configurations per variant")
    executor_args(s)
    s.add_argument("--out", type=Path, required=True, help="directory of results.jsonl (reused to resume)")


@command("search", "the paper's hyperparameter search (Table 1), resumable", _search_args)
def _search(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from eval.executors import make
    from novelty.search import best_per_variant, run_search, table2, units

    todo = units(args.features, [str(p) for p in args.nominal], args.epochs, args.seed, args.limit)
    bar = tqdm(total=len(todo), desc="search", unit="config", disable=None)

    def progress(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    results = run_search(args.out, todo, make(args.executor, args.workers, args.address), progress)
    bar.close()
    print(table2(best_per_variant(results)))


def _reproduce_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--datasets", type=integer(1, 100), default=5)
    s.add_argument("--samples", type=integer(1, 10_000), default=20)
    s.add_argument("--epochs", type=COUNT, default=300)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated feature variants")
    s.add_argument(
        "--corruption",
        type=real(0.0, 1.0, open_lo=True),
        default=DEFAULT_CORRUPTION,
        help=f"the denoising rows' corruption share, in (0, 1] (default {DEFAULT_CORRUPTION})",
    )
    s.add_argument(
        "--kolakowski",
        type=Path,
        default=Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kolakowski-cirs-2018",
        help="the Kolakowski dataset folder (skipped when absent)",
    )


@command("reproduce", "the paper's evaluation: Table 3 analogue and AUROC tables", _reproduce_args)
def _reproduce(args: argparse.Namespace) -> None:
    from eval.reproduce import reproduce

    kolakowski = None
    if args.kolakowski is not None and args.kolakowski.is_dir():
        from data.importers import import_kolakowski

        kolakowski = import_kolakowski(args.kolakowski)
    variants = tuple(v.strip() for v in args.variants.split(","))
    unknown = [v for v in variants if v not in VARIANTS]  # an empty --variants gives [''], unknown too
    if unknown:
        raise UserError(f"--variants: unknown variant '{unknown[0]}' (known: {', '.join(VARIANTS)})")
    reproduce(
        args.out,
        datasets=args.datasets,
        samples=args.samples,
        epochs=args.epochs,
        seed=args.seed,
        variants=variants,
        corruption=args.corruption,
        kolakowski=kolakowski,
    )
    print((Path(args.out) / "report.md").read_text())
