"""CSV in columns (data.csvio): numbers written exactly as repr writes them, files pyarrow refuses
read by the plain reader from where it stopped, errors naming the line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from data import RANGES, RecordingError, csvio
from data.csvio import read_numbers, write_columns
from data.recording import iter_table, read_table
from data.shortest import rows_text
from eval.trajectory_io import read_trajectory

# Every float64, and the magnitudes where repr's notation changes (1e-4, 1e16) or Ryu's arithmetic
# has its special cases (subnormals, 2^53, powers of five and ten), dense.
edges = st.sampled_from([5e-324, 1e-310, 1e-10, 1e-5, 1e-4, 1.0, 1e10, 1e15, 1e16, 1e17, 2.0**53, 1e300]).flatmap(
    lambda m: st.floats(-3 * m, 3 * m, width=64)
)


def written(values: np.ndarray) -> list[str]:
    """What the compiled writer writes for one column, cell by cell."""
    return bytes(rows_text([values], ",", csvio.quote)).decode().splitlines()


@settings(max_examples=300, deadline=None)
@given(values=hnp.arrays(np.float64, st.integers(1, 40), elements=st.floats(width=64) | edges))
def test_numbers_are_written_as_repr_writes_them(values: np.ndarray) -> None:
    assert written(values) == [repr(float(v)) for v in values]


def test_many_doubles_are_written_as_repr_writes_them() -> None:
    """Every bit pattern is a double: half a million drawn at random, and values of every magnitude
    with few digits (the cases where the shortest digits are short)."""
    rng = np.random.default_rng(7)
    v = np.r_[
        rng.integers(0, 2**64, 500_000, dtype=np.uint64).view(np.float64),
        rng.integers(1, 10, 100_000) * 10.0 ** rng.integers(-320, 308, 100_000),
        np.round(rng.normal(size=100_000) * 1000, 3),
    ]
    for part in np.array_split(v, 4):
        assert written(part) == [repr(float(x)) for x in part]


@settings(max_examples=150, deadline=None)
@given(
    numbers=hnp.arrays(np.float64, st.integers(0, 30), elements=st.floats(width=64) | edges),
    words=st.lists(st.text(st.sampled_from('ab ,"\r\n'), max_size=4), min_size=30, max_size=30),
)
def test_a_small_write_is_the_bytes_the_compiled_writer_writes(numbers: np.ndarray, words: list[str]) -> None:
    """Under SMALL_ROWS rows (LOADED_SMALL_ROWS once the formatter is loaded) the cells are written by
    repr and str, without it: the same bytes."""
    import io

    n = len(numbers)
    columns = [numbers, np.arange(n) - 3, np.array(words[:n], dtype=str), numbers[::-1].copy()]
    out = {}
    for small in (n + 1, 0):  # every write plain, then none
        f = io.BytesIO()
        with pytest.MonkeyPatch.context() as m:
            m.setattr(csvio, "SMALL_ROWS", small)
            m.setattr(csvio, "LOADED_SMALL_ROWS", small)
            csvio.append_files([(f, columns, ","), (f, columns[:2], " ")])
        out[small] = f.getvalue()
    assert out[n + 1] == out[0]


def test_a_small_file_reads_as_pyarrow_reads_it(tmp_path: Path, monkeypatch) -> None:
    v = np.random.default_rng(1).normal(size=(200, 3)) * [1e-6, 1.0, 1e12]
    write_columns(tmp_path / "a.csv", ["a", "b", "c"], list(v.T))
    plain = read_numbers(tmp_path / "a.csv")
    monkeypatch.setattr(csvio, "SMALL_FILE", 0)
    arrow = read_numbers(tmp_path / "a.csv")
    for k in "abc":
        np.testing.assert_array_equal(plain[k], arrow[k])
        np.testing.assert_array_equal(plain[k], v[:, "abc".index(k)])


def test_known_forms() -> None:
    v = np.array([0.0, -0.0, 1.0, 0.1, 2.5e-05, -1.5e-06, 1e-07, 1e16, 1e15, 1700000000.123, np.nan, -np.inf])
    expected = ["0.0", "-0.0", "1.0", "0.1", "2.5e-05", "-1.5e-06", "1e-07", "1e+16", "1000000000000000.0"]
    assert written(v) == [*expected, "1700000000.123", "nan", "-inf"]
    assert written(np.array([3, -7, np.iinfo(np.int64).min], np.int64)) == ["3", "-7", str(np.iinfo(np.int64).min)]
    assert written(np.array(["a,b", "", 'say "hi"'])) == ['"a,b"', "", '"say ""hi"""']


@pytest.mark.parametrize("chunk", [1, 3, 1000])
def test_a_file_pyarrow_refuses_is_read_on_from_where_it_stopped(tmp_path: Path, chunk: int, monkeypatch) -> None:
    """Spaces around numbers from row 5 on and blank lines at the end: pyarrow refuses them, the
    plain reader takes over; no row is lost or read twice, whatever the chunk size (pyarrow reads
    64-byte blocks here, so that it has yielded rows before it stops)."""
    monkeypatch.setattr(csvio, "READ_BLOCK", 64)
    monkeypatch.setattr(csvio, "SMALL_FILE", 0)  # a file this small is read by the plain reader anyway
    n = 12
    rows = [f"{0.1 * i!r},1,{1.0 + i}" for i in range(n)]
    rows[5:] = [f" {r.replace(',', ' , ')} " for r in rows[5:]]
    (tmp_path / "ranges.csv").write_text("t,anchor_id,range\n" + "\n".join(rows) + "\n\n\n")
    chunks = list(iter_table(tmp_path / "ranges.csv", RANGES, chunk))
    assert all(len(c) == chunk for c in chunks[:-1])
    table = read_table(tmp_path / "ranges.csv", RANGES)
    np.testing.assert_array_equal(np.concatenate([c.range for c in chunks]), 1.0 + np.arange(n))
    np.testing.assert_array_equal(table.t, 0.1 * np.arange(n))


def test_an_error_past_the_first_chunks_names_its_line(tmp_path: Path) -> None:
    rows = [f"{i}.0,1,2.0" for i in range(50)]
    rows[37] = "37.0,1,two"
    (tmp_path / "ranges.csv").write_text("t,anchor_id,range\n" + "\n".join(rows) + "\n")
    with pytest.raises(RecordingError, match=r"ranges.csv line 39, column 'range': 'two' is not a number"):
        list(iter_table(tmp_path / "ranges.csv", RANGES, 10))
    rows[37] = ""  # a blank line before the end
    (tmp_path / "ranges.csv").write_text("t,anchor_id,range\n" + "\n".join(rows) + "\n")
    with pytest.raises(RecordingError, match=r"ranges.csv line 39: expected 3 fields, found 0"):
        list(iter_table(tmp_path / "ranges.csv", RANGES, 10))


def test_write_then_read_is_exact_and_a_unix_stamp_keeps_its_milliseconds(tmp_path: Path) -> None:
    t = 1_700_000_000.0 + np.arange(5) * 0.001
    x = np.random.default_rng(0).normal(size=5) * 1e-5
    write_columns(tmp_path / "a.csv", ["t", "x", "y"], [t, x, -x])
    back = read_numbers(tmp_path / "a.csv")
    np.testing.assert_array_equal(back["t"], t)
    np.testing.assert_array_equal(back["x"], x)
    write_columns(tmp_path / "a.tum", ["#"], [t], sep=" ")
    assert len(set((tmp_path / "a.tum").read_text().split()[1:])) == 5  # %.9g would write 1.7e+09 five times
    assert read_trajectory(tmp_path / "a.csv").t.tolist() == t.tolist()
