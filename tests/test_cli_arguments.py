"""Every numeric option of every command, tried with 0, -1, nan, inf and 1e308: it either runs or
says in one line what is wrong (exit status 2) - never a traceback, never a silent default."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from data.sim import simulate_trajectory
from eval.arguments import COMMANDS, Parser
from eval.cli import build_parser, main

VALUES = ("0", "-1", "nan", "inf", "1e308")
# Commands cheap enough to run for real whenever their options are accepted; the others (hours of
# simulation and training at worst) are checked at parse time, that the value arrives as given.
RUN = {"import", "simulate", "train", "localize", "evaluate"}


def numeric_options() -> list[tuple[str, str]]:
    out = []
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, cmd in sub.choices.items():
        # A command's own options, and those of its sub-commands (import DATASET): base_args picks one.
        parsers = [cmd] + [
            p for a in cmd._actions if isinstance(a, argparse._SubParsersAction) for p in a.choices.values()
        ]
        for action in (a for p in parsers for a in p._actions):
            # Our domains are closures named 'parse' (eval.arguments.integer / real).
            if action.option_strings and getattr(action.type, "__name__", "") == "parse":
                out.append((name, action.option_strings[0]))
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli")
    simulate_trajectory("nominal", 0, duration=8.0).save(root / "rec")
    assert main(["localize", str(root / "rec"), "--out", str(root / "run")]) == 0
    return {"root": root, "rec": root / "rec", "run": root / "run"}


def base_args(command: str, f: dict[str, Path], out: Path) -> list[str]:
    rec, run = str(f["rec"]), str(f["run"])
    return {
        "import": ["hanyang", str(f["root"] / "no-such-dataset"), "--out", str(out)],
        "simulate": ["nominal", "--kind", "trajectory", "--duration", "2", "--out", str(out)],
        "simulate-paper": ["--out", str(out)],
        "train": [rec, "--epochs", "1", "--out", str(out / "m.pt")],
        "localize": [rec, "--out", str(out)],
        "evaluate": [run, rec, "--out", str(out)],
        "search": [rec, "--out", str(out)],
        "reproduce": ["--out", str(out)],
        "ablate": ["config.toml", "--out", str(out)],
        "demo": ["--out", str(out)],
    }[command]


def test_every_command_with_a_numeric_option_is_covered() -> None:
    covered = {c for c, _ in numeric_options()}
    assert covered == {"import", "simulate", "simulate-paper", "train", "localize", "evaluate", "search",
                       "reproduce", "ablate", "demo"}  # fmt: skip
    assert len(numeric_options()) >= 30
    assert set(COMMANDS) >= covered


@pytest.mark.parametrize(("command", "option"), numeric_options())
def test_numeric_option_edge_values(command: str, option: str, files, tmp_path: Path, capsys) -> None:
    for value in VALUES:
        out = tmp_path / f"out-{value}"
        argv = [command, *base_args(command, files, out), option, value]
        try:
            parsed = build_parser().parse_args(argv)
        except SystemExit as e:
            err = capsys.readouterr().err
            assert e.code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (argv, err)
            assert f"argument {option}" in err, err
            continue
        dest = option.lstrip("-").replace("-", "_")
        assert float(getattr(parsed, dest)) == float(value), (argv, "a silent default")
        if command not in RUN:
            continue
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc == 0 or (rc == 2 and len(err.strip().splitlines()) == 1), (argv, rc, err)
        assert "Traceback" not in err


def test_a_parse_error_is_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        Parser(prog="x").parse_args(["--nope"])
    assert e.value.code == 2
    assert capsys.readouterr().err == "x: error: unrecognized arguments: --nope\n"
