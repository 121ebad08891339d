"""The ``epsnode`` command line: one entry point, one sub-command per job.

Every user error (a bad file, a bad config) is printed as one line ``epsnode: error: ...`` and
exits with status 2; ``--debug`` shows the traceback instead. Heavy modules (torch, rerun) are
imported inside the commands so that ``epsnode --help`` stays instant.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data.errors import UserError
from eval import commands_novelty  # noqa: F401  (registers train, score, maps, search, reproduce)
from eval.arguments import (
    COMMANDS,
    DURATION,
    SEED,
    WORKERS,
    Parser,
    Registry,
    command,
    executor_args,
    integer,
    policy_name,
    real,
    registered_alignments,
    registered_motions,
    registered_paths,
    rerun_args,
    seed_range,
    sigma_band,
)

# -- data --------------------------------------------------------------------------------------------


# The options an importer may take, by its parameter's name: (flag, argparse keywords).
IMPORT_OPTIONS = {
    "time_offset": (
        "--time-offset",
        {"type": real(-3600.0, 3600.0), "help": "add this to the range stamps [s] instead of the offset measured"},
    ),
    "map": ("--map", {"type": Path, "help": "the import map (TOML): files or topics, columns or fields, units"}),
}


def _import_args(s: argparse.ArgumentParser) -> None:
    import inspect

    from data.importers import IMPORTERS

    datasets = s.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    for name, importer in IMPORTERS.items():
        module = sys.modules.get(importer.__module__ or "")
        doc = (module.__doc__ if module else "") or importer.__doc__ or ""
        d = datasets.add_parser(
            name,
            help=doc.strip().splitlines()[0],
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        d.add_argument("src", type=Path, help="the dataset's folder (or file)")
        d.add_argument("--out", type=Path, required=True, help="recording directory to write")
        d.add_argument("--force", action="store_true", help="replace --out if it exists")
        for k, p in inspect.signature(importer).parameters.items():
            if k in IMPORT_OPTIONS:
                flag, options = IMPORT_OPTIONS[k]
                d.add_argument(flag, required=p.default is inspect.Parameter.empty, **options)


@command(
    "import", "convert a dataset or your own logs into a recording (import DATASET --help: its options)", _import_args
)
def _import(args: argparse.Namespace) -> None:
    import inspect

    from data.importers import IMPORTERS

    if args.out.exists() and not args.force:
        raise UserError(f"{args.out} exists: give another --out, or --force to replace it")
    importer = IMPORTERS[args.dataset]
    options = {k: getattr(args, k) for k in inspect.signature(importer).parameters if k in IMPORT_OPTIONS}
    rec = importer(args.src, **{k: v for k, v in options.items() if v is not None})
    rec.save(args.out)
    extra = f"; range clock offset {rec.meta['time_offset_s']:+.4f} s" if "time_offset_s" in rec.meta else ""
    print(f"wrote {args.out}: {len(rec.ranges)} ranges, {len(rec.anchors)} anchors{extra}")
    for stream, reasons in rec.meta.get("dropped_rows", {}).items():
        counts = ", ".join(f"{n} {reason}" for reason, n in reasons.items())
        print(f"dropped {sum(reasons.values())} {stream} rows that break the format: {counts}")
    for note in rec.meta.get("import_notes", []):
        print(f"note: {note}")


def _info_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("recording", type=Path, help="a recording directory, or a model file (epsnode train)")


@command("info", "summarise a recording (streams, rates, anchors, errors) or a model (its map's coverage)", _info_args)
def _info(args: argparse.Namespace) -> None:
    if args.recording.is_file():
        from novelty.detector import EPSNoDe

        print(EPSNoDe.load(args.recording).summary(str(args.recording)))
        return
    from data import load_recording
    from data.info import summarize

    print(summarize(load_recording(args.recording), str(args.recording)))


# -- simulator -----------------------------------------------------------------------------------------


def _simulate_args(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "scenario",
        help="a built-in scenario (nominal, case-a, case-b, case-c; static-tag and drone, with --path static "
        "and flight; anchor-line: anchors near one line), a TOML file, or a generated room: generate:SEED (its "
        "nominal map), generate:SEED:K (its K-th change)",
    )
    s.add_argument("--kind", choices=["campaign", "trajectory"], default="campaign")
    s.add_argument("--seed", type=SEED, default=0, help="picks the day's variation and all noise")
    s.add_argument("--out", type=Path, required=True, help="recording directory to write")
    s.add_argument("--samples", type=integer(1, 10_000), default=20, help="campaign: ranges per anchor per grid point")
    s.add_argument(
        "--path", choices=Registry(registered_paths), default="lawnmower", metavar="PATH", help="one of: %(choices)s"
    )
    s.add_argument("--duration", type=DURATION, default=180.0, help="trajectory length [s]")
    s.add_argument(
        "--rate", type=real(0.0, 10_000.0, open_lo=True), default=40.0, help="trajectory: total TWR rate [Hz]"
    )
    s.add_argument("--full-cir", action="store_true", help="store the full 1016-sample accumulator")
    s.add_argument(
        "--tags", type=Path, metavar="TAGS.csv", help="trajectory: several tags on the robot (tag_id,x,y,z, body frame)"
    )
    s.add_argument("--plot", action="store_true", help="also write OUT.png: room, anchors, bias maps")


@command("simulate", "simulate a fingerprint campaign or a trajectory in a scenario", _simulate_args)
def _simulate(args: argparse.Namespace) -> None:
    from data.sim import load_scenario, simulate_campaign, simulate_trajectory

    scenario = load_scenario(args.scenario)
    if args.kind == "campaign":
        rec = simulate_campaign(scenario, args.seed, samples=args.samples, full_cir=args.full_cir)
    else:
        from data.recording import read_tags

        tags = read_tags(args.tags) if args.tags else None
        rec = simulate_trajectory(
            scenario,
            args.seed,
            path=args.path,
            duration=args.duration,
            twr_rate_hz=args.rate,
            full_cir=args.full_cir,
            tags=tags,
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


def _simulate_paper_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--datasets", type=integer(1, 100), default=5, help="nominal fingerprint datasets (days)")
    s.add_argument("--samples", type=integer(1, 10_000), default=20)
    s.add_argument("--trajectories", type=integer(1, 100), default=1, help="trajectories per scenario")
    s.add_argument("--duration", type=DURATION, default=180.0)


@command(
    "simulate-paper", "simulate the paper's whole protocol: nominal days, cases, trajectories", _simulate_paper_args
)
def _simulate_paper(args: argparse.Namespace) -> None:
    from data.sim.paper import write_paper_set

    manifest = write_paper_set(
        args.out, datasets=args.datasets, samples=args.samples, trajectories=args.trajectories, duration=args.duration
    )
    print(f"wrote {args.out}: {len(manifest['recordings'])} recordings (manifest.json)")


def _rooms_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("seeds", type=seed_range, help="a room's seed, or a range of them: 0-19")
    s.add_argument("--out", type=Path, required=True, help="folder for the scenario files")
    s.add_argument("--plot", action="store_true", help="also ROOM.png: the room, each change and the links it blocks")


@command("rooms", "generate rooms and their changed maps as scenario files (data/sim/generate.py)", _rooms_args)
def _rooms(args: argparse.Namespace) -> None:
    from data.sim import load_scenario
    from data.sim.generate import generate_room, write_room

    for seed in args.seeds:
        room = generate_room(seed)
        paths = write_room(room, args.out)
        kinds = ", ".join(kind for kind, _ in room.changes)
        print(f"wrote {paths[0]} and {len(paths) - 1} changed maps ({kinds})")
        if args.plot:
            from eval.figures import room_figure, save

            maps = [load_scenario(path) for path in paths]
            print(f"wrote {save(room_figure(maps), args.out / f'{room.name()}.png')}")


# -- localisation and evaluation ---------------------------------------------------------------------------


def _rerun_mode(args: argparse.Namespace) -> tuple[str | None, str | None]:
    if not args.rerun:
        return None, None
    mode, *rest = args.rerun
    if mode not in ("spawn", "save", "connect") or len(rest) > 1 or (mode == "save" and not rest):
        raise UserError("--rerun takes 'spawn', 'save FILE.rrd' or 'connect [URL]'")
    if mode == "connect":  # before any work: a missing viewer is known at once
        from eval.rerun_log import DEFAULT_VIEWER_URL, check_viewer

        check_viewer(rest[0] if rest else DEFAULT_VIEWER_URL)
    if mode == "spawn":
        from eval.rerun_log import viewer_executable

        viewer_executable()
    return mode, (rest[0] if rest else None)


def _localize_args(s: argparse.ArgumentParser) -> None:
    from localization.policies import POLICIES

    s.add_argument("recording", type=Path)
    s.add_argument(
        "--policy",
        type=policy_name,
        help=f"one of {', '.join(POLICIES)}; compose with '+' (default: gating, which no outlier drags away; "
        "with --model, the model's own: map+novelty-mix+gating, or novelty-mix+gating for a model without a radio map)",
    )
    s.add_argument("--model", type=Path, help="EPSNoDe model for the novelty and map policies")
    s.add_argument(
        "--motion", default="auto", choices=Registry(registered_motions), metavar="MODEL", help="one of: %(choices)s"
    )
    s.add_argument(
        "--sigma",
        type=real(0.0, 100.0, open_lo=True),
        help="range std [m] the run is told (default: the recording's): it goes on it while the log agrees "
        "(--sigma-band), and each anchor's learned std starts there",
    )
    s.add_argument(
        "--sigma-band",
        type=sigma_band,
        help="the told std stands while the std the anchors' innovations show agrees with it within this factor, "
        "and the run goes on each anchor's learned std once it does not (default 1.3; inf: always as told)",
    )
    s.add_argument(
        "--learn-sigma", action="store_true", help="go on each anchor's learned range std from the first range"
    )
    s.add_argument(
        "--no-steady-mode",
        action="store_true",
        help="one process noise, as told, for the models without odometry (by default a steady mode beside it)",
    )
    s.add_argument(
        "--smooth", action="store_true", help="also smooth the run (Rauch-Tung-Striebel): the best offline trajectory"
    )
    s.add_argument(
        "--output-rate",
        type=real(0.0, 1e6, open_lo=True),
        metavar="HZ",
        help="write the first state of every 1/HZ s and those states' updates (default: every state); "
        "the filter and the ATE are the whole run's",
    )
    live = s.add_mutually_exclusive_group()
    live.add_argument(
        "--follow",
        action="store_true",
        help="read the recording while another process appends rows to it; end when no file has grown for "
        "--idle seconds, or on Ctrl-C (the outputs are complete either way)",
    )
    live.add_argument(
        "--realtime",
        nargs="?",
        const=1.0,
        type=real(0.0, 1e6, open_lo=True),
        metavar="SPEED",
        help="replay a finished recording at its own pace (times SPEED, default 1)",
    )
    s.add_argument(
        "--idle",
        type=real(0.0, 1e6, open_lo=True),
        default=3.0,
        metavar="SECONDS",
        help="--follow: the writer has stopped when no file grew for this long (default: %(default)s)",
    )
    s.add_argument("--out", type=Path, required=True)
    rerun_args(s)


@command("localize", "run the EKF over a recording with a covariance policy", _localize_args)
def _localize(args: argparse.Namespace) -> None:
    from contextlib import nullcontext

    from data.follow import Follow
    from eval.pipeline import estimated_text, localize_files
    from localization.ekf import Config
    from localization.kernel import SKIPPED_EVENTS

    det = None
    if args.model:
        from novelty.detector import EPSNoDe  # torch is imported only when a model is used

        det = EPSNoDe.load(args.model)
    policy = args.policy or (det.default_policy if det is not None else "gating")
    band = {} if args.sigma_band is None else {"sigma_band": args.sigma_band}
    config = Config(
        sigma=args.sigma, motion=args.motion, learn_noise=args.learn_sigma, q_modes=not args.no_steady_mode, **band
    )
    mode, target = _rerun_mode(args)
    follow = Follow(idle_s=args.idle) if args.follow else None
    view = None
    if mode:
        from eval.rerun_log import LocalizeView

        view = LocalizeView(mode, target, args.recording, policy, live=bool(args.follow or args.realtime))
    # The run streams from the files to the files (and to the viewer, a chunk at a time).
    with view or nullcontext(), follow.interruptible() if follow else nullcontext():
        s = localize_files(
            args.recording, policy, args.out, det, config, smooth=args.smooth, output_rate=args.output_rate,
            observer=view.add if view else None, follow=follow, realtime=args.realtime,
        )  # fmt: skip
        if view:
            view.finish(s)
    for warning in s.warnings:
        print(f"warning: {warning}")
    if args.motion == "auto":
        print(f"motion auto: {s.motion} ({s.motion_reason})")
    used = f"{s.used} of {s.ranges} ranges used"
    ev = s.events
    msg = (
        f"wrote {args.out}: {s.states} states ({s.motion} model, policy {policy}), {used}; initialised at "
        f"t={ev['initialised_at']:.2f} s, {len(ev['reinitialisations'])} re-initialisations"
        + (f", {ev['side_flips']} turns to the mirror image across the anchors' line" if ev.get("side_flips") else "")
    )
    skipped = {k: ev[k] for k in SKIPPED_EVENTS if ev[k]}
    print(msg + (f"; skipped {skipped}" if skipped else ""))
    print(f"range sigma: {s.sigma_verdict}")
    if s.estimated:
        print("estimated: " + estimated_text(s.estimated))
    if s.ate is not None:
        smoothed = f" smoothed (filtered: {s.ate_filtered['rmse']:.3f} m)" if s.ate_filtered else ""
        print(
            f"ATE RMSE {s.ate['rmse']:.3f} m (p95 {s.ate['p95']:.3f} m){smoothed} against the recording's ground truth"
        )
    elif "no ground truth" not in s.ate_note:
        print(s.ate_note)


def _evaluate_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("estimate", type=Path, help="a localize output directory, trajectory.csv or a TUM file")
    s.add_argument("ground_truth", type=Path, help="a recording (its ground_truth.csv) or a ground_truth.csv")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument(
        "--align", default="none", choices=Registry(registered_alignments), metavar="HOW", help="one of: %(choices)s"
    )
    s.add_argument(
        "--max-gap",
        type=real(0.0, None, open_lo=True),
        help="no pair across a ground-truth gap longer than this [s] (default: 3 x the reference's median interval)",
    )
    s.add_argument("--offset", type=real(), default=0.0, help="added to the estimate's stamps [s]")


@command("evaluate", "an estimate against ground truth: metrics.json and figures", _evaluate_args)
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


def _ablate_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("config", type=Path, help="an ablation TOML (see the README)")
    s.add_argument("--out", type=Path, required=True)
    executor_args(s)
    rerun_args(s)


@command("ablate", "every scenario x policy x variant x seed: results.csv, summary, plots, .rrd", _ablate_args)
def _ablate(args: argparse.Namespace) -> None:
    from eval.ablation import ablate, summarize
    from eval.ablation.rooms import summarize_rooms

    mode, target = _rerun_mode(args)
    rows = ablate(
        args.config, args.out, args.executor, args.workers, args.address, rerun_mode=mode or "save", rerun_target=target
    )
    rooms = summarize_rooms(rows)  # generated rooms: the cross-room tables (every map's: summary.md)
    print(rooms or summarize(rows))
    made = ["results.csv", "summary.md", "ate_boxplots.png"] + ["rooms.png"] * bool(rooms)
    print(f"wrote {args.out}: {', '.join(made)}" + (", ablation.rrd" if not mode else ""))


def _demo_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--out", type=Path, default=Path("demo-output"))
    s.add_argument("--seeds", type=integer(1, 1000), default=2, help="simulated trajectories per scenario")
    s.add_argument("--duration", type=DURATION, default=60.0, help="length of each trajectory [s]")
    s.add_argument("--workers", type=WORKERS, help="processes (default: all cores)")
    rerun_args(s)


@command("demo", "the embedded default: simulate, train, ablate, report (about 2 minutes)", _demo_args)
def _demo(args: argparse.Namespace) -> None:
    from eval.demo import run_demo

    mode, target = _rerun_mode(args)
    print(run_demo(args.out, args.seeds, args.duration, args.workers, rerun_mode=mode or "save", rerun_target=target))
    print(f"wrote {args.out}: report.md, ate_boxplots.png, results.csv" + (", demo.rrd" if not mode else ""))


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or with the options of ``command`` alone (a run builds only its
    own: the options of ``import`` come from the importers, which another command does not load)."""
    p = Parser(prog="epsnode", description="UWB robot localisation that knows when its radio map has changed.")
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_, arguments, _) in COMMANDS.items():
        parser = sub.add_parser(name, help=help_)
        if command is None or name == command:
            arguments(parser)
    return p


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    command = next((w for w in words if not w.startswith("-")), None)
    try:
        parser = build_parser(command if command in COMMANDS else None)  # reads the plugins' registries
        args = parser.parse_args(argv)
    except UserError as e:  # a plugin that cannot load: the plugin's fault, said in one line
        if "--debug" in words:
            raise
        print(f"epsnode: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help (0), or a bad argument already said in one line (2)
        return int(e.code or 0)
    try:
        rc = COMMANDS[args.command][2](args)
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
