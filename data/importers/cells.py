"""A stream's text cells gathered from a user's files, parsed with every error named by the user's
file, line and column - or, where the map says ``[invalid] drop = true``, the row dropped and counted.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable

import numpy as np

from data.errors import RecordingError

TRUE_WORDS = {"1", "true", "t", "yes", "y", "on"}
FALSE_WORDS = {"0", "false", "f", "no", "n", "off"}


class Cells:
    """Rows of one stream: per field its cells as text, per row the file and line they came from.

    ``column[field]`` names the user's column of a field (for messages). Parsing marks a row bad
    where a cell breaks the format; with ``drop`` the row is left out at the end (:meth:`keep`) and
    counted by reason, else :meth:`raise_first` names the first bad cell in file order.
    """

    def __init__(
        self,
        files: list[str],
        file_of: np.ndarray,
        line: np.ndarray,
        cells: dict[str, np.ndarray],
        column: dict[str, str],
        drop: bool,
    ):
        self.files = files
        self.file_of = file_of
        self.line = line
        self.cells = cells
        self.column = column
        self.drop = drop
        self.bad = np.zeros(len(line), bool)
        self.dropped: Counter[str] = Counter()
        # A field whose column differs row by row (a wide file: each anchor's range its own column).
        self.row_columns: dict[str, np.ndarray] = {}
        self._first: tuple[int, str] | None = None  # (row, message) of the first bad cell

    def __len__(self) -> int:
        return len(self.line)

    def __contains__(self, field: str) -> bool:
        return field in self.cells

    def where(self, i: int, field: str | None = None) -> str:
        """The user's file and line of row ``i`` (and the column of ``field``)."""
        place = f"{self.files[self.file_of[i]]} line {self.line[i]}"
        if field is None:
            return place
        column = self.row_columns[field][i] if field in self.row_columns else self.column.get(field, field)
        return f"{place}, column '{column}'"

    def reject(self, mask: np.ndarray, field: str | None, reason: str, say: Callable[[int], str]) -> None:
        """Rows ``mask`` break the format: they are dropped (counted under ``reason``), or without
        ``drop`` the first of them is remembered for :meth:`raise_first`, ``say(i)`` telling what is
        wrong with row i."""
        mask = mask & ~self.bad
        if not mask.any():
            return
        self.bad |= mask
        if self.drop:
            self.dropped[reason] += int(mask.sum())
            return
        i = int(np.flatnonzero(mask)[0])
        if self._first is None or i < self._first[0]:
            self._first = (i, f"{self.where(i, field)}: {say(i)} (or drop such rows: [invalid] drop = true)")

    def raise_first(self) -> None:
        """Raise the first bad cell's error, if any (rows in file order)."""
        if self._first is not None:
            raise RecordingError(self._first[1])

    def numbers(self, field: str, rows: np.ndarray | None = None) -> np.ndarray:
        """The field as floats (a cell that is not a finite number breaks the format); only ``rows``
        (a mask) where given, the others 0."""
        text = self.cells[field]
        if rows is not None:
            text = np.where(rows, text, "0")
        unparsed = np.zeros(len(text), bool)
        try:
            values = text.astype(float)
        except ValueError:  # some cell is no number: find them one by one
            parsed = [_float(c) for c in text.tolist()]
            unparsed = np.array([p is None for p in parsed], bool)
            values = np.array([np.nan if p is None else p for p in parsed])
        self.reject(unparsed, field, "not a number", lambda i: f"'{text[i]}' is not a number")
        self.reject(~np.isfinite(values), field, "not finite", lambda i: f"{text[i]} is not finite")
        return values

    def integers(self, field: str, pattern: str | None = None, key: str = "") -> np.ndarray:
        """The field as integers (ids), each the first group of ``pattern`` where one is given."""
        text = self.cells[field]
        rx = re.compile(pattern) if pattern else None
        values = np.zeros(len(text), np.int64)
        bad = np.zeros(len(text), bool)
        for k, cell in enumerate(text.tolist()):
            value = _integer(cell, rx)
            if value is None:
                bad[k] = True
            else:
                values[k] = value
        hint = f" (set {key})" if key and rx is None else ""
        self.reject(bad, field, "not an integer id", lambda i: f"'{text[i]}' is not an integer{hint}")
        return values

    def booleans(self, field: str) -> np.ndarray:
        """The field as 1/0: numbers 1 and 0, or words (true/false, yes/no, on/off, in any case)."""
        text = np.char.lower(np.char.strip(self.cells[field])).astype(str)
        yes, no = np.isin(text, list(TRUE_WORDS)), np.isin(text, list(FALSE_WORDS))
        shown = self.cells[field]
        self.reject(~(yes | no), field, "not a boolean", lambda i: f"'{shown[i]}' is not 1/0 or true/false")
        return yes.astype(np.int64)

    def keep(self) -> np.ndarray:
        """The rows that did not break the format."""
        return ~self.bad


def _float(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None


def id_text(cell: str, rx: re.Pattern | None) -> str | None:
    """An id's text in ``cell``: the first group of ``rx`` (or its whole match), else the cell; None
    where ``rx`` does not match."""
    text = cell.strip()
    if rx is None:
        return text
    m = rx.search(text)
    return None if m is None else (m.group(1) if m.groups() else m.group(0))


def _integer(cell: str, rx: re.Pattern | None) -> int | None:
    text = id_text(cell, rx)
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        try:  # "3.0" from a logger that writes every number as a float
            f = float(text)
        except ValueError:
            return None
        return int(f) if f.is_integer() else None
