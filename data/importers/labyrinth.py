"""The Labyrinth dataset (Tim Pfeifer, TU Chemnitz, distributed with libRSF; CC BY-SA 4.0).

A differential-drive robot in a small maze with four UWB anchors. The text format has one
measurement per line: ``range2 t range var ax ay id snr``, ``odom2diff t vr vl vy wb var_r var_l
var_y`` and, in the ground-truth file, ``point2 t x y 0 0 0 0``.

Wheel labels: dead reckoning follows the ground truth only with omega = (col4 - col3) / (2 col6),
i.e. the file's "left" column turns the robot the way a right wheel does and "distance between
wheels" is half the track (measured in ``../shared/data/README.md``). We store the physically
consistent convention of this project, omega = (v_right - v_left) / wheel_base, by swapping the
two wheel columns and doubling the wheel base.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.recording import ANCHORS, GROUND_TRUTH, ODOMETRY, RANGES, Recording, make_table

INPUT_FILE = "Indoor_UWB_Input.txt"
GT_FILE = "Indoor_UWB_GT.txt"
CITATION = "T. Pfeifer, The Labyrinth Dataset, TU Chemnitz (libRSF), CC BY-SA 4.0"


def _parse(path: Path, kinds: dict[str, int]) -> dict[str, list[tuple[int, list[float]]]]:
    out: dict[str, list[tuple[int, list[float]]]] = {k: [] for k in kinds}
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        words = line.split()
        if not words:
            continue
        kind = words[0]
        if kind not in kinds:
            raise RecordingError(f"{path.name} line {lineno}: unknown measurement type '{kind}'")
        if len(words) - 1 < kinds[kind]:
            raise RecordingError(
                f"{path.name} line {lineno}: '{kind}' needs {kinds[kind]} fields, found {len(words) - 1}"
            )
        try:
            values = [float(w) for w in words[1:]]
        except ValueError as e:
            raise RecordingError(f"{path.name} line {lineno}: {e}") from None
        out[kind].append((lineno, values))
    return out


def import_labyrinth(src: str | Path) -> Recording:
    """Read the Labyrinth text files in ``src`` into a :class:`Recording`."""
    src = Path(src)
    for name in (INPUT_FILE, GT_FILE):
        if not (src / name).is_file():
            raise RecordingError(f"{src}: {name} is missing (is this the Labyrinth dataset folder?)")
    inp = _parse(src / INPUT_FILE, {"range2": 7, "odom2diff": 8})
    gt = _parse(src / GT_FILE, {"point2": 3})
    rng = np.array([v for _, v in inp["range2"]])
    odo = np.array([v for _, v in inp["odom2diff"]])
    pts = np.array([v for _, v in gt["point2"]])
    if len(rng) == 0:
        raise RecordingError(f"{INPUT_FILE}: no range2 lines")

    ids = rng[:, 5].astype(np.int64)
    anchor_ids, first = np.unique(ids, return_index=True)
    for aid, i in zip(anchor_ids, first, strict=True):
        moved = np.flatnonzero((ids == aid) & np.any(rng[:, 3:5] != rng[i, 3:5], axis=1))
        if len(moved):
            lineno = inp["range2"][moved[0]][0]
            raise RecordingError(f"{INPUT_FILE} line {lineno}: anchor {aid} changes position")
    anchors = make_table(ANCHORS, anchor_id=anchor_ids, x=rng[first, 3], y=rng[first, 4], z=np.zeros(len(anchor_ids)))
    ranges = make_table(RANGES, t=rng[:, 0], anchor_id=ids, range=rng[:, 1])
    odometry = None
    if len(odo):
        odometry = make_table(
            ODOMETRY,
            t=odo[:, 0],
            v_right=odo[:, 2],  # the file's "left" column: see the module docstring
            v_left=odo[:, 1],
            wheel_base=2.0 * odo[:, 4],
            var_right=odo[:, 6],
            var_left=odo[:, 5],
        )
    ground_truth = make_table(GROUND_TRUTH, t=pts[:, 0], x=pts[:, 1], y=pts[:, 2]) if len(pts) else None
    meta = {
        "source": "labyrinth",
        "citation": CITATION,
        "frame": "anchors and ground truth share one 2-D frame; no heights given",
        "units": {"t": "s", "position": "m", "range": "m", "velocity": "m/s"},
        "range_variance": float(np.median(rng[:, 2])),
        "tag_height": 0.0,
    }
    return Recording(anchors=anchors, ranges=ranges, odometry=odometry, ground_truth=ground_truth, meta=meta)
