"""The Hanyang outdoor UWB dataset (ADIP laboratory, Hanyang University; Apache-2.0).

One run folder holds ``A3.csv A5.csv A9.csv A12.csv`` (one DWM1001 anchor each: ``field.stamp`` [ns,
Unix], ``field.id``, the anchor's ``field.x/y/z`` [m], ``field.distanceFromTag`` [m], ``field.rssi``
and ``field.rssi_fp`` [dBm]) and ``trajectory.csv`` (``timestamp`` [ns], ``x,y,z`` [m],
``heading_degrees``: RTK GNSS in the anchors' frame, 8 Hz). There is no odometry.

- Time: seconds since the run's first stamp (range or reference). The range stamps run late against
  the reference's clock; the importer measures that offset (:func:`measure_time_offset`: the shift
  of the range stamps that best explains the ranges by the reference's distances to the anchors)
  and moves the ranges onto the reference's clock, or uses ``time_offset`` if given. Both the
  offset and how it was found go into ``meta.json``.
- Heights: the reference's z is its antenna's, about 0 m; the tag rides 1 m above it (the authors'
  own error script compares their estimate's z with the reference's z + 1), so ``tag_height`` is 1.
- Ranges that cannot be distances (negative: the firmware's gross outliers reach -19.6 m; not
  finite), and the one row whose power reads -inf dBm, are dropped and counted in ``meta.json``;
  the filter deals with the rest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.importers.csvtext import CsvText, read_csv
from data.recording import ANCHORS, GROUND_TRUTH, RANGES, Recording, make_table

ANCHOR_FILES = ("A3.csv", "A5.csv", "A9.csv", "A12.csv")
REFERENCE_FILE = "trajectory.csv"
TAG_HEIGHT = 1.0  # [m] above the reference's antenna
CITATION = "ADIP lab, Hanyang University: Comprehensive outdoor UWB dataset (cucudasluv/UWB-dataset), Apache-2.0"
ANCHOR_COLUMNS = (
    "field.stamp", "field.id", "field.x", "field.y", "field.z", "field.distanceFromTag", "field.rssi", "field.rssi_fp",
)  # fmt: skip


def _read(path: Path) -> CsvText:
    return read_csv(path, " (is this a Hanyang run folder, e.g. .../LOS/Trajectory_A/Case_1?)")


def measure_time_offset(
    t: np.ndarray, anchor_pos: np.ndarray, ranges: np.ndarray, ref_t: np.ndarray, ref_xyz: np.ndarray
) -> float:
    """The shift [s] to add to the range stamps that best explains the ranges by the reference.

    For each candidate shift d, the median |range - ||p(t + d) - a|||, p the reference interpolated;
    a coarse grid over +-1 s (10 ms) then a fine one (0.5 ms) around its best. The median makes it
    robust to the gross outliers and to NLoS ranges.
    """

    def cost(d: float) -> float:
        tt = t + d
        ok = (tt >= ref_t[0]) & (tt <= ref_t[-1])
        p = np.column_stack([np.interp(tt[ok], ref_t, ref_xyz[:, k]) for k in range(3)])
        return float(np.median(np.abs(ranges[ok] - np.linalg.norm(p - anchor_pos[ok], axis=1))))

    coarse = np.arange(-1.0, 1.0 + 1e-9, 0.01)
    best = coarse[np.argmin([cost(d) for d in coarse])]
    fine = best + np.arange(-0.01, 0.01 + 1e-9, 0.0005)
    return float(fine[np.argmin([cost(d) for d in fine])])


def import_hanyang(src: str | Path, time_offset: float | None = None) -> Recording:
    """Read one Hanyang run folder into a :class:`Recording` (see the module docstring)."""
    src = Path(src)
    stamps, per_anchor = [], []
    for name in ANCHOR_FILES:
        text = _read(src / name)
        if not text.rows:
            raise RecordingError(f"{name}: no rows")
        stamps.append(text.column("field.stamp", integer=True).astype(np.int64))  # ns: exact
        per_anchor.append(text.numbers(ANCHOR_COLUMNS[1:]))
    ref = _read(src / REFERENCE_FILE).numbers(("timestamp", "x", "y", "z"))
    t0 = min(int(s.min()) for s in stamps)
    t0 = min(t0, int(ref[:, 0].min()))
    ref_t = (ref[:, 0] - t0) / 1e9  # the file's stamps are floats already (1.7e18, resolved to 256 ns)
    if np.any(np.diff(ref_t) <= 0):
        raise RecordingError(f"{REFERENCE_FILE}: timestamps must increase")

    anchor_rows = []
    for name, a in zip(ANCHOR_FILES, per_anchor, strict=True):
        aid = np.unique(a[:, 0])
        moved = np.any(a[:, 1:4] != a[0, 1:4], axis=1)
        if len(aid) != 1 or moved.any():
            raise RecordingError(f"{name}: one anchor at one place expected (ids {aid.astype(int).tolist()})")
        anchor_rows.append((int(aid[0]), *a[0, 1:4]))
    anchor_rows.sort()
    ids = np.array([r[0] for r in anchor_rows], np.int64)
    anchors = make_table(
        ANCHORS, anchor_id=ids, x=np.array([r[1] for r in anchor_rows]), y=np.array([r[2] for r in anchor_rows]),
        z=np.array([r[3] for r in anchor_rows]),
    )  # fmt: skip

    t = np.concatenate([(s - t0) / 1e9 for s in stamps])
    values = np.concatenate(per_anchor)
    rng = values[:, 4]
    distance = np.isfinite(rng) & (rng >= 0)
    powers = np.all(np.isfinite(values[:, 5:7]), axis=1)  # one row reads -inf dBm (nothing received)
    keep = distance & powers
    order = np.argsort(t[keep], kind="stable")
    t, values = t[keep][order], values[keep][order]
    pos = values[:, 1:4]
    tag = np.column_stack([ref[:, 1], ref[:, 2], ref[:, 3] + TAG_HEIGHT])
    measured = time_offset is None
    offset = measure_time_offset(t, pos, values[:, 4], ref_t, tag) if measured else float(time_offset)
    ranges = make_table(
        RANGES, t=t + offset, anchor_id=values[:, 0].astype(np.int64), range=values[:, 4],
        rx_power=values[:, 5], fp_power=values[:, 6],
    )  # fmt: skip
    ground_truth = make_table(GROUND_TRUTH, t=ref_t, x=ref[:, 1], y=ref[:, 2], z=ref[:, 3])
    meta = {
        "source": "hanyang",
        "citation": CITATION,
        "run": "/".join(src.resolve().parts[-3:]),
        "frame": "the anchors' frame (the authors converted RTK GNSS into it); ground truth z is the antenna's",
        "units": {"t": "s", "position": "m", "range": "m", "power": "dBm"},
        "t0_unix_ns": t0,
        "tag_height": TAG_HEIGHT,
        "time_offset_s": offset,
        "time_offset_source": "measured (median range residual against the reference)" if measured else "given",
        "dropped_ranges": {
            "negative_or_not_finite": int(np.sum(~distance)),
            "power_not_finite": int(np.sum(distance & ~powers)),
        },
    }
    return Recording(anchors=anchors, ranges=ranges, ground_truth=ground_truth, meta=meta)
