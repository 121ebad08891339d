"""Time stamps as loggers write them, read as exact integer nanoseconds: numbers in a unit (a Unix
stamp in ns does not fit a float), whole seconds and nanoseconds in two columns (ROS), and ISO 8601
date-times with or without a zone."""

from __future__ import annotations

import re
from datetime import UTC, datetime, timedelta, timezone, tzinfo
from decimal import Decimal, InvalidOperation

import numpy as np

from data.errors import RecordingError
from data.importers.cells import Cells

NS = {"s": 10**9, "ms": 10**6, "us": 10**3, "ns": 1}
DATETIME = "datetime"
TIME_UNITS = (*NS, DATETIME)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
# The fraction of a second, read apart: datetime keeps microseconds, a logger may write nanoseconds.
_FRACTION = re.compile(r"(?<=\d\d:\d\d:\d\d)[.,](\d+)")
_OFFSET = re.compile(r"^([+-])(\d\d):?(\d\d)$")
# A float holds a stamp in seconds to the nanosecond only below this (2^53 ns): larger ones (Unix
# seconds) are read as decimals.
_FLOAT_EXACT_S = 2**53 / 1e9


def zone(name: str, where: str) -> tzinfo:
    """A time zone from the map: "UTC", an offset ("+02:00", "-0530") or an IANA name ("Europe/Rome")."""
    if name.upper() in ("UTC", "Z"):
        return UTC
    m = _OFFSET.match(name)
    if m:
        sign = 1 if m.group(1) == "+" else -1
        return timezone(sign * timedelta(hours=int(m.group(2)), minutes=int(m.group(3))))
    try:
        from zoneinfo import ZoneInfo

        return ZoneInfo(name)
    except (ValueError, KeyError, OSError):
        known = "give UTC, an offset like +02:00, or a name like Europe/Rome"
        raise RecordingError(f"{where}: '{name}' ({known})") from None


def datetime_ns(text: str, tz: tzinfo) -> tuple[int, bool] | None:
    """An ISO 8601 date-time as integer ns since 1970 UTC, and whether it had a zone of its own
    (else it is read in ``tz``); None if it is not one."""
    text = text.strip()
    fraction = 0
    m = _FRACTION.search(text)
    if m:
        fraction = int(m.group(1)[:9].ljust(9, "0"))
        text = text[: m.start()] + text[m.end() :]
    try:
        d = datetime.fromisoformat(text)
    except ValueError:
        return None
    zoned = d.tzinfo is not None
    if not zoned:
        d = d.replace(tzinfo=tz)
    return (d - _EPOCH) // timedelta(seconds=1) * 10**9 + fraction, zoned


def looks_like_datetime(cell: str) -> bool:
    return datetime_ns(cell, UTC) is not None


class Stamps:
    """A stream's stamps in ns (int64) and what was assumed reading them (a zone, for the import's notes)."""

    def __init__(self, ns: np.ndarray, assumed_zone: bool):
        self.ns = ns
        self.assumed_zone = assumed_zone


def read_stamps(cells: Cells, fields: list[str], unit: str, tz: tzinfo, key: str) -> Stamps:
    """The stamps of ``cells``: one field in ``unit`` (a number, or a date-time), or two fields of
    whole seconds and nanoseconds. A cell that is no stamp breaks the format."""
    n = len(cells)
    ns = np.zeros(n, np.int64)
    bad = np.zeros(n, bool)
    assumed = False
    if len(fields) == 2:
        sec, nsec = (cells.integers(f) for f in fields)
        return Stamps(sec * 10**9 + nsec, False)
    text = cells.cells[fields[0]]
    if unit == DATETIME:
        for k, cell in enumerate(text.tolist()):
            got = datetime_ns(cell, tz)
            if got is None:
                bad[k] = True
            else:
                ns[k], zoned = got
                assumed |= not zoned
        cells.reject(bad, fields[0], "not a date-time", lambda i: f"'{text[i]}' is not an ISO 8601 date-time")
        return Stamps(ns, assumed)
    scale = NS[unit]
    try:
        if unit == "s":
            seconds = text.astype(float)
            if np.all(np.abs(seconds) < _FLOAT_EXACT_S):
                return Stamps(np.round(seconds * 1e9).astype(np.int64), False)
            raise ValueError  # Unix seconds: as decimals, exactly
        return Stamps(text.astype(np.int64) * scale, False)
    except (ValueError, OverflowError):
        pass
    for k, cell in enumerate(text.tolist()):
        try:
            value = int((Decimal(cell.strip()) * scale).to_integral_value())
        except (InvalidOperation, ValueError):
            bad[k] = True
            continue
        if abs(value) >= 2**63:  # beyond 1678..2262 as nanoseconds since 1970
            raise RecordingError(f"{cells.where(k, fields[0])}: {cell.strip()} {unit} is no time stamp: check {key}")
        ns[k] = value
    if bad.any() and looks_like_datetime(text[np.flatnonzero(bad)[0]]):
        i = int(np.flatnonzero(bad)[0])
        raise RecordingError(f"{cells.where(i, fields[0])}: '{text[i]}' is a date-time: set {key} = \"{DATETIME}\"")
    cells.reject(bad, fields[0], "not a number", lambda i: f"'{text[i]}' is not a number")
    return Stamps(ns, False)


def epoch_ns(epoch: object, unit: str, tz: tzinfo, where: str) -> int | None:
    """The map's ``epoch`` as ns: None for "first" (the first stamp of any stream)."""
    if epoch == "first":
        return None
    if isinstance(epoch, datetime):  # a TOML date-time: epoch = 2024-06-09T19:39:13Z
        epoch = epoch.isoformat()
    if isinstance(epoch, bool) or not isinstance(epoch, int | float | str):
        epoch = repr(epoch)
    if isinstance(epoch, str):
        got = datetime_ns(epoch, tz)
        if got is not None:
            return got[0]
        if unit == DATETIME:
            raise RecordingError(f"{where}: epoch '{epoch}' is neither \"first\" nor a date-time")
        try:
            epoch = Decimal(epoch)
        except InvalidOperation:
            raise RecordingError(
                f"{where}: epoch '{epoch}' is neither \"first\" nor a number of {unit} (nor a date-time)"
            ) from None
    if unit == DATETIME:
        raise RecordingError(f"{where}: epoch {epoch} is a number, the stamps are date-times: give a date-time")
    return int((Decimal(str(epoch)) * NS[unit]).to_integral_value())
