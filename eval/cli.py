"""The ``epsnode`` command line: one entry point, one sub-command per job.

Every user error (a bad file, a bad config) is printed as one line ``epsnode: error: ...`` and
exits with status 2; ``--debug`` shows the traceback instead. Heavy modules (torch, rerun) are
imported inside the commands so that ``epsnode --help`` stays instant.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from data.errors import UserError
from novelty import DEFAULT_CORRUPTION, VARIANTS
from novelty.search import PAPER_GRID  # stdlib only: keeps --help instant

COMMANDS: dict[str, Callable[[argparse.Namespace], int | None]] = {}


def command(name: str):
    def register(fn):
        COMMANDS[name] = fn
        return fn

    return register


# -- data --------------------------------------------------------------------------------------------


@command("import")
def _import(args: argparse.Namespace) -> None:
    from data.importers import IMPORTERS

    rec = IMPORTERS[args.dataset](args.src)
    rec.save(args.out)
    print(f"wrote {args.out}: {len(rec.ranges)} ranges, {len(rec.anchors)} anchors")


@command("info")
def _info(args: argparse.Namespace) -> None:
    from data import load_recording
    from data.info import summarize

    print(summarize(load_recording(args.recording), str(args.recording)))


# -- simulator -----------------------------------------------------------------------------------------


@command("simulate")
def _simulate(args: argparse.Namespace) -> None:
    from data.sim import load_scenario, simulate_campaign, simulate_trajectory

    scenario = load_scenario(args.scenario)
    if args.kind == "campaign":
        rec = simulate_campaign(scenario, args.seed, samples=args.samples, full_cir=args.full_cir)
    else:
        rec = simulate_trajectory(
            scenario, args.seed, path=args.path, duration=args.duration, twr_rate_hz=args.rate, full_cir=args.full_cir
        )
    rec.save(args.out)
    print(
        f"wrote {args.out}: {len(rec.ranges)} ranges ({rec.meta['lost_measurements']} exchanges lost), "
        f"{len(rec.anchors)} anchors, {rec.duration:.1f} s"
    )
    if args.plot:
        from eval.figures import save, scenario_figure

        png = save(scenario_figure(scenario, rec), Path(args.out).with_suffix(".png"))
        print(f"wrote {png}")


@command("simulate-paper")
def _simulate_paper(args: argparse.Namespace) -> None:
    from data.sim.paper import write_paper_set

    manifest = write_paper_set(
        args.out, datasets=args.datasets, samples=args.samples, trajectories=args.trajectories, duration=args.duration
    )
    print(f"wrote {args.out}: {len(manifest['recordings'])} recordings (manifest.json)")


# -- novelty ---------------------------------------------------------------------------------------------


@command("train")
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
    ).fit(recs)
    det.save(args.out)
    r = det.result_
    print(
        f"wrote {args.out}: EPSNoDe_{args.features.upper()} N={det.n_features_in_} E1={det.config_.e1} "
        f"E2={det.config_.e2}, {r.epochs} epochs, best nominal validation loss {r.best_val_loss:.5f} "
        f"(epoch {r.best_epoch + 1})"
    )


@command("score")
def _score(args: argparse.Namespace) -> None:
    import numpy as np

    from data import load_recording
    from data.atomic import atomic_dir
    from data.recording import write_columns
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


@command("maps")
def _maps(args: argparse.Namespace) -> None:
    import numpy as np

    from data import load_recording
    from data.atomic import atomic_dir
    from data.recording import write_columns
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


@command("search")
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


@command("reproduce")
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
    if not 0.0 < args.corruption <= 1.0:
        raise UserError(f"--corruption must be in (0, 1] (the denoising rows' share), not {args.corruption:g}")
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


# -- localisation and evaluation ---------------------------------------------------------------------------


def _rerun_args(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--rerun",
        nargs="+",
        metavar=("MODE", "TARGET"),
        help="log to Rerun: 'spawn' (live viewer), 'save FILE.rrd', 'connect [URL]'",
    )


def _rerun_mode(args: argparse.Namespace) -> tuple[str | None, str | None]:
    if not args.rerun:
        return None, None
    mode, *rest = args.rerun
    if mode not in ("spawn", "save", "connect") or len(rest) > 1 or (mode == "save" and not rest):
        raise UserError("--rerun takes 'spawn', 'save FILE.rrd' or 'connect [URL]'")
    if mode == "connect":  # before any work: a missing viewer is known at once
        from eval.rerun_log import DEFAULT_VIEWER_URL, check_viewer

        check_viewer(rest[0] if rest else DEFAULT_VIEWER_URL)
    return mode, (rest[0] if rest else None)


@command("localize")
def _localize(args: argparse.Namespace) -> None:
    from eval.pipeline import localize_files, localize_in_memory
    from localization.ekf import Config
    from localization.policies import make_policy

    chain = make_policy(args.policy)  # a bad policy fails before the recording is read
    det = None
    if args.model:
        from novelty.detector import EPSNoDe  # torch is imported only when a model is used

        det = EPSNoDe.load(args.model)
    if chain.score_source == "novelty" and det is None:
        raise UserError(f"policy '{args.policy}' needs a novelty model: --model MODEL")
    config = Config(sigma=args.sigma, motion=args.motion)
    mode, target = _rerun_mode(args)
    # The run streams from the files to the files; only the Rerun view needs it all in memory.
    if mode:
        rec, res, s = localize_in_memory(args.recording, args.policy, args.out, det, config)
    else:
        s = localize_files(args.recording, args.policy, args.out, det, config)
    used = f"{s.used} of {s.ranges} ranges used"
    ev = s.events
    msg = (
        f"wrote {args.out}: {s.states} states ({s.motion} model), {used}; initialised at "
        f"t={ev['initialised_at']:.2f} s, {len(ev['reinitialisations'])} re-initialisations"
    )
    skipped = {k: v for k, v in ev.items() if isinstance(v, int) and v}
    print(msg + (f"; skipped {skipped}" if skipped else ""))
    if s.ate is not None:
        print(f"ATE RMSE {s.ate['rmse']:.3f} m (p95 {s.ate['p95']:.3f} m) against the recording's ground truth")
    if mode:
        from data.sim import load_scenario
        from eval.rerun_log import blueprint, close_stream, log_recording, log_run, log_scene, open_stream

        stream = open_stream(mode, target)
        scenario = load_scenario(rec.meta["scenario"]) if rec.meta.get("scenario") else None
        log_scene(stream, scenario, rec)
        name = Path(args.recording).name
        log_recording(stream, name, rec)
        log_run(stream, f"{name}/{args.policy}", rec, res)
        stream.send_blueprint(blueprint([f"{name}/{args.policy}"], rec.anchor_ids.tolist(), False))
        close_stream(stream, mode, target)


@command("evaluate")
def _evaluate(args: argparse.Namespace) -> None:
    from eval.evaluate import evaluate

    m = evaluate(args.estimate, args.ground_truth, args.out, args.align, args.max_gap, args.offset)
    a = m["ate"]
    print(f"wrote {args.out}: metrics.json, trajectory.png, error.png, error_map.png")
    print(
        f"ATE RMSE {a['rmse']:.3f} m, mean {a['mean']:.3f}, median {a['median']:.3f}, p95 {a['p95']:.3f}, "
        f"max {a['max']:.3f} ({m['pairs']} pairs, alignment {m['alignment']}); RPE(1 m) RMSE "
        f"{m['rpe_1m']['rmse']:.3f} m"
    )
    if "consistency" in m:
        c = m["consistency"]
        print(f"NEES in its 95 % band {c['nees_in_band']:.0%}, NIS {c['nis_in_band']:.0%}")


@command("ablate")
def _ablate(args: argparse.Namespace) -> None:
    from eval.ablation import ablate, summarize

    mode, target = _rerun_mode(args)
    rows = ablate(
        args.config, args.out, args.executor, args.workers, args.address, rerun_mode=mode or "save", rerun_target=target
    )
    print(summarize(rows))
    print(f"wrote {args.out}: results.csv, summary.md, ate_boxplots.png" + (", ablation.rrd" if not mode else ""))


@command("demo")
def _demo(args: argparse.Namespace) -> None:
    from eval.demo import run_demo

    mode, target = _rerun_mode(args)
    print(run_demo(args.out, args.seeds, args.duration, args.workers, rerun_mode=mode or "save", rerun_target=target))
    print(f"wrote {args.out}: report.md, ate_boxplots.png, results.csv" + (", demo.rrd" if not mode else ""))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="epsnode",
        description="UWB robot localisation that knows when its radio map has changed.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("demo", help="the embedded default: simulate, train, ablate, report (about 2 minutes)")
    s.add_argument("--out", type=Path, default=Path("demo-output"))
    s.add_argument("--seeds", type=int, default=2, help="simulated trajectories per scenario")
    s.add_argument("--duration", type=float, default=60.0, help="length of each trajectory [s]")
    s.add_argument("--workers", type=int, help="processes (default: all cores)")
    _rerun_args(s)

    s = sub.add_parser("import", help="convert a public dataset into a recording")
    s.add_argument("dataset", choices=["labyrinth", "kolakowski"])
    s.add_argument("src", type=Path, help="the dataset's folder")
    s.add_argument("--out", type=Path, required=True, help="recording directory to write")

    s = sub.add_parser("info", help="summarise a recording: streams, rates, anchors, range errors")
    s.add_argument("recording", type=Path)

    s = sub.add_parser("simulate", help="simulate a fingerprint campaign or a trajectory in a scenario")
    s.add_argument("scenario", help="a built-in scenario (nominal, case-a, case-b, case-c) or a TOML file")
    s.add_argument("--kind", choices=["campaign", "trajectory"], default="campaign")
    s.add_argument("--seed", type=int, default=0, help="picks the day's variation and all noise")
    s.add_argument("--out", type=Path, required=True, help="recording directory to write")
    s.add_argument("--samples", type=int, default=20, help="campaign: ranges per anchor per grid point")
    s.add_argument("--path", choices=["lawnmower", "loop", "random"], default="lawnmower")
    s.add_argument("--duration", type=float, default=180.0, help="trajectory length [s]")
    s.add_argument("--rate", type=float, default=40.0, help="trajectory: total TWR rate [Hz], round robin")
    s.add_argument("--full-cir", action="store_true", help="store the full 1016-sample accumulator")
    s.add_argument("--plot", action="store_true", help="also write OUT.png: room, anchors, bias maps")

    s = sub.add_parser("simulate-paper", help="simulate the paper's whole protocol: nominal days, cases, trajectories")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--datasets", type=int, default=5, help="nominal fingerprint datasets (days)")
    s.add_argument("--samples", type=int, default=20)
    s.add_argument("--trajectories", type=int, default=1, help="trajectories per scenario")
    s.add_argument("--duration", type=float, default=180.0)

    s = sub.add_parser("localize", help="run the EKF over a recording with a covariance policy")
    s.add_argument("recording", type=Path)
    s.add_argument(
        "--policy",
        default="fixed",
        help="fixed, gating, robust, residual, novelty, novelty+bias, oracle, oracle-r; compose with '+'",
    )
    s.add_argument("--model", type=Path, help="EPSNoDe model for the novelty policies")
    s.add_argument("--motion", default="auto", choices=["auto", "odometry", "cv2d", "cv3d"])
    s.add_argument("--sigma", type=float, help="range std [m] (default: the recording's range_variance)")
    s.add_argument("--out", type=Path, required=True)
    _rerun_args(s)

    s = sub.add_parser("evaluate", help="an estimate against ground truth: metrics.json and figures")
    s.add_argument("estimate", type=Path, help="a localize output directory, trajectory.csv or a TUM file")
    s.add_argument("ground_truth", type=Path, help="a recording (its ground_truth.csv) or a ground_truth.csv")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--align", default="none", choices=["none", "se2", "umeyama", "umeyama-scale"])
    s.add_argument("--max-gap", type=float, default=0.1, help="no pair across a ground-truth gap longer than this [s]")
    s.add_argument("--offset", type=float, default=0.0, help="added to the estimate's stamps [s]")

    s = sub.add_parser("ablate", help="every scenario x policy x variant x seed: results.csv, summary, plots, .rrd")
    s.add_argument("config", type=Path, help="an ablation TOML (see the README)")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--executor", choices=["local", "ray"], default="local")
    s.add_argument("--workers", type=int)
    s.add_argument("--address", help="ray: cluster address (default: a local Ray)")
    _rerun_args(s)

    s = sub.add_parser("train", help="train an EPSNoDe detector on nominal recordings")
    s.add_argument("nominal", nargs="+", type=Path, help="nominal recordings (campaigns or trajectories)")
    s.add_argument("--features", choices=list(VARIANTS), default="rng")
    s.add_argument("--e1", type=int, help="E1 = D1 width (default: the paper's best for the variant)")
    s.add_argument("--e2", type=int, help="E2 (latent) width")
    s.add_argument("--batch-size", type=int)
    s.add_argument("--lr", type=float)
    s.add_argument("--epochs", type=int, default=300)
    s.add_argument("--patience", type=int, default=25, help="early stopping on the nominal validation split")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--corruption",
        type=float,
        default=DEFAULT_CORRUPTION,
        help="share of training vectors with synthetic NLoS (1..n ranges lengthened by 5 cm - 3 m), target "
        "clean: a denoising "
        f"autoencoder (default {DEFAULT_CORRUPTION}; 0 trains the paper's plain autoencoder)",
    )
    s.add_argument("--out", type=Path, required=True, help="model file to write")

    s = sub.add_parser("score", help="score every range of a recording: scores.csv")
    s.add_argument("model", type=Path)
    s.add_argument("recording", type=Path)
    s.add_argument("--out", type=Path, required=True)

    s = sub.add_parser("maps", help="per-grid-point maps of a campaign: maps.csv and heat maps")
    s.add_argument("model", type=Path)
    s.add_argument("recording", type=Path)
    s.add_argument("--scenario", help="scenario for the figures (default: the recording's)")
    s.add_argument("--out", type=Path, required=True)

    s = sub.add_parser("search", help="the paper's hyperparameter search (Table 1), resumable")
    s.add_argument("nominal", nargs="+", type=Path)
    s.add_argument("--features", nargs="+", choices=list(PAPER_GRID), default=list(PAPER_GRID))
    s.add_argument("--epochs", type=int, default=300)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--limit", type=int, help="only the first N configurations per variant")
    s.add_argument("--executor", choices=["local", "ray"], default="local")
    s.add_argument("--workers", type=int, help="local executor: processes (default: all cores)")
    s.add_argument("--address", help="ray executor: cluster address (default: a local Ray)")
    s.add_argument("--out", type=Path, required=True, help="directory of results.jsonl (reused to resume)")

    s = sub.add_parser("reproduce", help="the paper's evaluation: Table 3 analogue and AUROC tables")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--datasets", type=int, default=5)
    s.add_argument("--samples", type=int, default=20)
    s.add_argument("--epochs", type=int, default=300)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated feature variants")
    s.add_argument(
        "--corruption",
        type=float,
        default=DEFAULT_CORRUPTION,
        help=f"the denoising rows' corruption share (default {DEFAULT_CORRUPTION})",
    )
    s.add_argument(
        "--kolakowski",
        type=Path,
        default=Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kolakowski-cirs-2018",
        help="the Kolakowski dataset folder (skipped when absent)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = COMMANDS[args.command](args)
    except (UserError, OSError) as e:
        # OSError here is a path the user gave (missing, unreadable, not writable).
        if args.debug:
            raise
        print(f"epsnode: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("epsnode: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
