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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="epsnode",
        description="UWB robot localisation that knows when its radio map has changed.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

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
