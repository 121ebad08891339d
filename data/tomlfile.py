"""Reading the project's TOML files (import maps, ablation configs, scenarios) with errors that name
the file and the key: a missing file, invalid TOML, an unknown key and a value of the wrong type are
one line each."""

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


class TomlTable:
    """Typed access to one table of a TOML document that names the file and key of every problem
    (``where``: the table's own key, '' for the top level), raising ``error``."""

    def __init__(self, file: str, table: dict, where: str, error: type[UserError] = UserError):
        if not isinstance(table, dict):
            raise error(f"{file}: '{where}' must be a table")
        self.file, self.table, self.where, self.error = file, table, where, error

    def _key(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def get(self, key: str, default=None, *, required: bool = False):
        if key not in self.table:
            if required:
                raise self.error(f"{self.file}: missing key '{self._key(key)}'")
            return default
        return self.table[key]

    def number(self, key: str, default: float | None = None, *, required: bool = False, positive: bool = False):
        v = self.get(key, default, required=required)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(f"{self.file}: '{self._key(key)}' must be a number, not {v!r}")
        if positive and not v > 0:
            raise self.error(f"{self.file}: '{self._key(key)}' must be positive, not {v}")
        return float(v)

    def flag(self, key: str, default: bool = False) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self.error(f"{self.file}: '{self._key(key)}' must be true or false, not {v!r}")
        return v

    def vector(self, key: str, n: int, *, required: bool = True) -> tuple[float, ...]:
        v = self.get(key, required=required)
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        ):
            raise self.error(f"{self.file}: '{self._key(key)}' must be a list of {n} numbers, not {v!r}")
        return tuple(float(x) for x in v)

    def check_keys(self, allowed: set[str]) -> None:
        unknown = set(self.table) - allowed
        if unknown:
            known = f" (known: {', '.join(sorted(allowed))})" if allowed else ""
            raise self.error(f"{self.file}: unknown key '{self._key(sorted(unknown)[0])}'{known}")
