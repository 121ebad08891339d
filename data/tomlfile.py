"""Reading the project's TOML files (import maps, ablation configs) with errors that name the file
and the key: a missing file, invalid TOML and an unknown top-level key are one line each."""

from __future__ import annotations

import tomllib
from pathlib import Path

from data.errors import UserError


def read_toml(path: str | Path, what: str, known: set[str], error: type[UserError] = UserError) -> dict:
    """The document at ``path`` (a ``what``: "import map", "ablation config"), its top-level keys
    checked against ``known``."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{p}: no such {what}")
    try:
        doc = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise error(f"{p.name}: not valid TOML ({e})") from None
    unknown = sorted(set(doc) - known)
    if unknown:
        raise error(f"{p.name}: unknown key '{unknown[0]}' (known: {', '.join(sorted(known))})")
    return doc
