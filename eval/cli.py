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
