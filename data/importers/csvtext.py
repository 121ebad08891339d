"""Other people's CSV files, as the importers read them: a header, then rows of cells; a number
that is not one names its file, line and column."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data.errors import RecordingError


@dataclass(frozen=True)
class CsvText:
    path: Path
    head: list[str]
    rows: list[list[str]]
    lines: list[int]  # the file line of each row (blank lines are skipped)

    def column(self, name: str, integer: bool = False) -> np.ndarray:
        """One column as floats, or as exact Python integers (``integer``: ns stamps overflow floats)."""
        self._require(name)
        j = self.head.index(name)
        out = []
        for line, r in zip(self.lines, self.rows, strict=True):
            try:
                out.append(int(r[j]) if integer else float(r[j]))
            except (ValueError, IndexError):
                cell = r[j] if j < len(r) else ""
                raise RecordingError(
                    f"{self.path.name} line {line}, column '{name}': '{cell}' is not a number"
                ) from None
        return np.array(out, dtype=object if integer else float)

    def _require(self, name: str) -> None:
        if name not in self.head:
            raise RecordingError(f"{self.path.name} line 1: no column '{name}' (it has: {', '.join(self.head)})")

    def numbers(self, names: tuple[str, ...]) -> np.ndarray:
        """Several columns as floats, (rows, len(names))."""
        return np.column_stack([self.column(n) for n in names]) if names else np.zeros((len(self.rows), 0))

    def text(self, name: str) -> np.ndarray:
        """One column's cells as text."""
        self._require(name)
        j = self.head.index(name)
        return np.array([r[j] if j < len(r) else "" for r in self.rows], dtype=str)


def read_csv(path: Path, hint: str = "") -> CsvText:
    """``path`` read as a header and its non-blank rows; ``hint`` follows a missing file's message."""
    if not path.is_file():
        raise RecordingError(f"{path}: no such file{hint}")
    with open(path, newline="") as f:
        numbered = [(k, r) for k, r in enumerate(csv.reader(f), start=1) if any(c.strip() for c in r)]
    if not numbered:
        raise RecordingError(f"{path.name}: empty file")
    body = numbered[1:]
    return CsvText(path, [h.strip() for h in numbered[0][1]], [r for _, r in body], [k for k, _ in body])
