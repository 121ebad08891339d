"""CSV files in columns: read with pyarrow, written by compiled code.

Reading: pyarrow's streaming CSV reader parses the numbers (correctly rounded) and text, a block at
a time, into columns of exactly ``chunk_rows`` rows. It is strict - no blank line, no stray space
around a number, every row its full width - so a file it refuses is read again by the plain reader
below (Python's ``csv``) from the row where pyarrow stopped: that reader accepts what the format
allows (spaces around numbers, blank lines at the end) and otherwise names the file, line and
column of the first error. Files that are well formed never reach it.

Writing: numbers in their shortest exact form, as Python's ``repr`` writes them (``0.1``, ``1.0``,
``2.5e-05``), so that a value read back is the value written and the same values give the same
bytes. ``data.shortest`` (numba) writes whole lines at 70-110 ns a number here.

Small files: pyarrow takes 0.2-0.4 s to import here, numba and the formatter's cached code 0.5 s,
longer than Python's ``csv`` and ``repr`` take for a file under SMALL_FILE bytes or a write of fewer
than SMALL_ROWS rows (a 30 s log's whole run). Those go through the plain reader and ``repr`` (the
same bytes, tested), and a run on a short log imports neither. Once the formatter is loaded, only
writes under LOADED_SMALL_ROWS rows go that way.
"""

from __future__ import annotations

import csv
import functools
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np

from data.errors import RecordingError

if TYPE_CHECKING:
    import pyarrow as pa

WRITE_CHUNK = 1 << 13  # rows formatted at a time: memory stays small whatever the length of the log
READ_BLOCK = 1 << 16  # bytes pyarrow parses at a time; it reads ~32 blocks ahead, so this bounds its memory
SMALL_FILE = 1 << 20  # [bytes] files read without pyarrow
SMALL_ROWS = 4096  # writes formatted by repr while the compiled formatter is not loaded
LOADED_SMALL_ROWS = 64  # and once it is (ten numbers a row, here: 64 rows 0.12 ms compiled, 0.5 ms by repr)
_NEEDS_QUOTES = re.compile('[,"\r\n]')  # a text cell with one of these is quoted


@functools.cache
def _arrow():
    """pyarrow and its csv module, imported on first use."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    # pyarrow's default allocator (mimalloc) keeps the pages a streaming read frees: the peak of a
    # long log's run grows by a third with it. The system allocator gives them back as fast here.
    pa.set_memory_pool(pa.system_memory_pool())
    return pa, pacsv


# -- writing -------------------------------------------------------------------------------------------


def write_header(f: BinaryIO, names: list[str] | tuple[str, ...], sep: str = ",") -> None:
    """A header line, into a file opened in binary mode."""
    f.write((sep.join(names) + "\n").encode())


def write_columns(path: Path, names: list[str], columns: list[np.ndarray], sep: str = ",") -> None:
    """A CSV file with a header line from equal-length columns (see :func:`append_columns`)."""
    with open(path, "wb") as f:
        write_header(f, names, sep)
        append_columns(f, columns, sep)


def append_columns(f: BinaryIO, columns: list[np.ndarray], sep: str = ",") -> None:
    """Rows of equal-length columns appended to a file opened in binary mode."""
    append_files([(f, columns, sep)])


def append_files(targets: list[tuple[BinaryIO, list[np.ndarray], str]]) -> None:
    """Rows appended to several files at once, each ``(file, columns, separator)``, all columns of
    one length."""
    n = len(targets[0][1][0]) if targets and targets[0][1] else 0
    if n < (LOADED_SMALL_ROWS if "data.shortest" in sys.modules else SMALL_ROWS):
        for f, columns, sep in targets:
            rows = zip(*(_plain_cells(c) for c in columns), strict=True)
            f.write("".join(sep.join(row) + "\n" for row in rows).encode())
        return
    from data.shortest import rows_text  # (numba: loaded by the first write this large)

    for lo in range(0, n, WRITE_CHUNK):
        for f, columns, sep in targets:
            f.write(rows_text([c[lo : lo + WRITE_CHUNK] for c in columns], sep, quote))


def quote(text: str) -> str:
    """A text cell as CSV writes it: in double quotes (doubled inside) where it holds , " or a line end."""
    return '"' + text.replace('"', '""') + '"' if _NEEDS_QUOTES.search(text) else text


def _plain_cells(values: np.ndarray) -> list[str]:
    """One column's cells as ``data.shortest.rows_text`` writes them, by ``repr`` and ``str``."""
    values = np.asarray(values)
    if values.dtype.kind in "US":
        return [quote(s) for s in np.asarray(values, dtype=str).tolist()]
    if values.dtype.kind in "iub":
        return [str(v) for v in values.astype(np.int64).tolist()]
    return [repr(v) for v in values.astype(np.float64).tolist()]


# -- reading -------------------------------------------------------------------------------------------


def read_header(path: Path) -> list[str]:
    """The names in a CSV file's first line, stripped ([] for an empty file)."""
    name = path.name
    with open(path, newline="") as f:
        try:
            return [h.strip() for h in next(csv.reader(f), [])]
        except UnicodeDecodeError as e:
            raise RecordingError(f"{name}: not a text CSV file ({e.reason})") from None


Columns = dict[str, np.ndarray]


def iter_columns(path: Path, header: list[str], text: set[str], chunk_rows: int) -> Iterator[tuple[Columns, int]]:
    """The rows after the header, ``chunk_rows`` at a time: each column as float64 (as text for
    the names in ``text``), with the file line of the chunk's first row. At least one chunk, maybe
    empty; every error names the file, line and column."""
    done = 0  # rows yielded so far
    if path.stat().st_size >= SMALL_FILE:
        pa, _ = _arrow()
        try:
            for columns in _arrow_chunks(path, header, text, chunk_rows):
                yield columns, done + 2
                done += len(next(iter(columns.values())))
            if done == 0:
                yield {h: np.zeros(0, dtype=str if h in text else np.float64) for h in header}, 2
            return
        except (pa.ArrowInvalid, UnicodeDecodeError):
            pass  # a file pyarrow refuses: the plain reader says why, or reads what the format allows
    yield from _plain_chunks(path, header, text, chunk_rows, skip=done)


def _arrow_chunks(path: Path, header: list[str], text: set[str], chunk_rows: int) -> Iterator[Columns]:
    pa, pacsv = _arrow()
    types = {h: pa.string() if h in text else pa.float64() for h in header}
    reader = pacsv.open_csv(
        path,
        read_options=pacsv.ReadOptions(column_names=header, skip_rows=1, block_size=READ_BLOCK, use_threads=False),
        parse_options=pacsv.ParseOptions(ignore_empty_lines=False),
        convert_options=pacsv.ConvertOptions(
            column_types=types, null_values=[], strings_can_be_null=False, quoted_strings_can_be_null=False
        ),
    )
    pending: list[pa.RecordBatch] = []
    held = 0
    for batch in reader:
        pending.append(batch)
        held += batch.num_rows
        while held >= chunk_rows:
            table = pa.Table.from_batches(pending)
            yield _numpy(table.slice(0, chunk_rows), text)
            rest = table.slice(chunk_rows)
            pending, held = rest.to_batches(), rest.num_rows
    if held:
        yield _numpy(pa.Table.from_batches(pending), text)


def _numpy(table: pa.Table, text: set[str]) -> Columns:
    out = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        values = col.to_numpy()
        out[name] = values.astype(str) if name in text else values
    return out


class RowCheck:
    """A CSV body's rows checked in file order: each as wide as the header, blank lines only at
    the end (a blank line before a row is that row's error)."""

    def __init__(self, name: str, header: list[str]):
        self.name, self.width = name, len(header)
        self.blank_at: int | None = None

    def __call__(self, row: list[str], line: int) -> bool:
        """Whether ``row`` (file line ``line``) holds data; raises where the file is malformed."""
        if not any(cell.strip() for cell in row):
            self.blank_at = self.blank_at or line
            return False
        if self.blank_at is not None:
            raise RecordingError(f"{self.name} line {self.blank_at}: expected {self.width} fields, found 0")
        if len(row) != self.width:
            raise RecordingError(
                f"{self.name} line {line}: expected {self.width} fields, found {len(row)} (truncated row?)"
            )
        return True


def _plain_chunks(
    path: Path, header: list[str], text: set[str], chunk_rows: int, skip: int
) -> Iterator[tuple[Columns, int]]:
    """Python's ``csv`` reader, for files pyarrow refuses; the first ``skip`` rows were read already."""
    name = path.name
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            next(reader, None)
        except UnicodeDecodeError as e:
            raise RecordingError(f"{name}: not a text CSV file ({e.reason})") from None
        line = 1  # the last line read
        check = RowCheck(name, header)
        first = skip == 0
        while True:
            body: list[list[str]] = []
            body_line = line + 1  # the file line of body[0]
            try:
                for row in reader:
                    line += 1
                    if not check(row, line):
                        continue
                    if skip:
                        skip -= 1
                        continue
                    if not body:
                        body_line = line
                    body.append(row)
                    if len(body) == chunk_rows:
                        break
            except UnicodeDecodeError as e:
                raise RecordingError(f"{name}: not a text CSV file ({e.reason})") from None
            if body or first:
                yield parse_cells(name, header, text, body, body_line), body_line
            first = False
            if len(body) < chunk_rows:
                return


def parse_cells(name: str, header: list[str], text: set[str], body: list[list[str]], first_line: int) -> Columns:
    columns: Columns = {}
    for j, h in enumerate(header):
        if h in text:
            columns[h] = np.array([r[j] for r in body], dtype=str) if body else np.zeros(0, dtype=str)
            continue
        cells = [r[j].strip() for r in body]
        try:
            columns[h] = np.array(cells, dtype=np.float64) if cells else np.zeros(0)
        except ValueError:
            for i, c in enumerate(cells):
                try:
                    float(c)
                except ValueError:
                    raise RecordingError(f"{name} line {i + first_line}, column '{h}': '{c}' is not a number") from None
            raise
    return columns


def read_numbers(path: Path) -> Columns:
    """A whole CSV file of numbers with a header, every column as float64."""
    header = read_header(path)
    chunks = [c for c, _ in iter_columns(path, header, set(), 1 << 62)]
    return chunks[0]
