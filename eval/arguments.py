"""What the command line's options accept: each numeric option has its domain, checked at parse
time, and a bad value is one line and exit status 2 - never a traceback, never a silent default."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Iterable, Iterator


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its usage text is what ``--help`` is for)."""

    def error(self, message: str):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, not '{text}'") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{value} is outside [{_bound(lo)}, {_bound(hi)}]")
        return value

    return parse


def real(lo: float | None = None, hi: float | None = None, open_lo: bool = False) -> Callable[[str], float]:
    """A finite number in [lo, hi] (or (lo, hi] with ``open_lo``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, not '{text}'") from None
        below = lo is not None and (value <= lo if open_lo else value < lo)
        if not math.isfinite(value) or below or (hi is not None and value > hi):
            left = "(" if open_lo else "["
            raise argparse.ArgumentTypeError(f"{text} is outside {left}{_bound(lo)}, {_bound(hi)}]")
        return value

    return parse


def sigma_band(text: str) -> float:
    """``--sigma-band``: a factor of at least 1, or ``inf`` (the told sigma always stands)."""
    if text.strip().lower() in ("inf", "infinity"):
        return math.inf
    return real(1.0, 1e6)(text)


def _bound(v: float | None) -> str:
    return "-inf" if v is None else f"{v:g}"


SEED = integer(0, 2**32 - 1)


def seed_range(text: str) -> list[int]:
    """Seeds as '7' or '0-19' (inclusive): the command line's and the ablation config's form."""
    lo, _, hi = text.partition("-")
    first = SEED(lo)
    last = SEED(hi) if hi else first
    if last < first:
        raise argparse.ArgumentTypeError(f"'{text}': the range ends before it starts")
    return list(range(first, last + 1))


COUNT = integer(1, 10**6)
SHARE = real(0.0, 1.0)
DURATION = real(0.0, 86_400.0, open_lo=True)  # [s]: up to a day
WORKERS = integer(1, 1024)


class Registry:
    """argparse ``choices`` read from a registry when first needed, so that a command imports
    what it uses (numba for the motion models, say) and nothing else."""

    def __init__(self, load: Callable[[], Iterable[str]]):
        self._load = load

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._load()))

    def __contains__(self, name: object) -> bool:
        return name in list(self._load())


def policy_name(text: str) -> str:
    """A policy as ``localization.policies.make_policy`` reads it (``a+b`` composes)."""
    from data.errors import UserError
    from localization.policies import make_policy

    try:
        make_policy(text)
    except UserError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def rerun_args(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--rerun",
        nargs="+",
        metavar=("MODE", "TARGET"),
        help="log to Rerun: 'spawn' (live viewer), 'save FILE.rrd', 'connect [URL]'",
    )


# -- the commands, and the registries their options read ------------------------------------------

COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable]] = {}


def command(name: str, help: str, arguments: Callable[[argparse.ArgumentParser], None]):
    """Register a sub-command: its one-line help, the function adding its options, its handler."""

    def register(fn):
        COMMANDS[name] = (help, arguments, fn)
        return fn

    return register


def registered_paths() -> tuple[str, ...]:
    from data.sim import PATHS

    return PATHS


def registered_motions() -> list[str]:
    from localization.models import MOTIONS

    return ["auto", *MOTIONS]


def registered_alignments() -> tuple[str, ...]:
    from eval.association import ALIGNMENTS

    return ALIGNMENTS


def registered_executors() -> tuple[str, ...]:
    from eval.executors import EXECUTORS

    return EXECUTORS


def executor_args(s: argparse.ArgumentParser) -> None:
    s.add_argument(
        "--executor",
        choices=Registry(registered_executors),
        default="local",
        metavar="NAME",
        help="one of: %(choices)s",
    )
    s.add_argument("--workers", type=WORKERS, help="local executor: processes (default: all cores)")
    s.add_argument("--address", help="ray executor: cluster address (default: a local Ray)")
