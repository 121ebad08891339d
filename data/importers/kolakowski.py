"""Kolakowski's labelled UWB CIR logs (Zenodo 10.5281/zenodo.4742391, CC BY 4.0).

Static anchor-tag links in a furnished apartment, recorded with a Decawave EVK1000 running the
DecaRanging application. Each ``results/N.log`` holds, per received frame, an ``RX OK`` line
(``HLP`` = first-path index in accumulator samples, ``RSL``/``FSL`` = received / first-path
level [dBm]) followed by ``Accum Len L`` and L lines ``re, im`` (the complex CIR), and per
ranging exchange an ``Anchor ToF: ... Dist: D m DistRaw: R m ...`` line.

One recording row per ranging result: its range is ``DistRaw`` (the application's ``Dist`` adds a
constant -``Bias`` that only moves every range the same way), its CIR the magnitude of the last
frame received before it. Time is the DW1000 receive timestamp, unwrapped (the 40-bit counter
wraps every 2^40 / (128 * 499.2 MHz) = 17.2 s); each log is placed after the previous one.
The anchors are the dataset's anchor locations, the grid its tag locations (heights unknown,
so z = 0), and each row carries its log's number (``link_id``), label (``channel``, ``los``) and
the true distance from the positions.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from data.errors import RecordingError
from data.recording import ANCHORS, GRID, RANGES, Recording, make_table

CITATION = (
    "M. Kolakowski, UWB Channel Impulse Responses Registered in a Furnished Apartment, "
    "Zenodo 10.5281/zenodo.4742391, CC BY 4.0"
)
COUNTER_PERIOD_S = 2.0**40 / (128 * 499.2e6)
LABELS = {"LOS": 0, "NLOS": 1, "NDP NLOS": 2}

_RX_OK = re.compile(r"HLP\(([^)]*)\).*RSL\(([^)]*)\).*FSL\(([^)]*)\)")
_RX_TIME = re.compile(r"Rx time = ([-+\d.eE]+)")
_DIST = re.compile(r"DistRaw: ([-\d.]+) m")


def _read_csv(path: Path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    if not path.is_file():
        raise RecordingError(f"{path}: missing (is this the Kolakowski dataset folder?)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for i, row in enumerate(rows):
        for c in columns:
            if not row.get(c):
                raise RecordingError(f"{path.name} line {i + 2}, column '{c}': missing")
    return rows


def _floats(words: tuple[str, ...]) -> tuple[float, ...] | None:
    try:
        values = tuple(float(w) for w in words)
    except ValueError:
        return None
    return values if all(np.isfinite(values)) else None


def parse_log(path: Path) -> dict[str, np.ndarray]:
    """One DecaRanging log → per-range arrays: t, range, fp_index, rx_power, fp_power, cir (n, L)."""
    lines = path.read_bytes().decode("latin-1").splitlines()
    out: dict[str, list] = {k: [] for k in ("t", "range", "fp_index", "rx_power", "fp_power", "cir")}
    last_frame = None
    t_raw_prev, wraps, t_now = None, 0, None
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("RX OK"):
            m = _RX_OK.search(line)
            if m is None or i + 1 >= len(lines) or not lines[i + 1].startswith("Accum Len"):
                raise RecordingError(f"{path.name} line {i + 1}: RX OK line without its accumulator")
            n = int(lines[i + 1].split()[-1])
            block = lines[i + 2 : i + 2 + n]
            if len(block) < n:
                break  # the log ends inside an accumulator dump: the last frame is incomplete
            try:
                iq = np.array(",".join(block).replace(" ", "").split(","), dtype=np.float64).reshape(n, 2)
            except ValueError:
                raise RecordingError(f"{path.name} line {i + 3}: accumulator of {n} samples is malformed") from None
            levels = _floats(m.groups())
            # The application writes "-1.#INF" for a level it could not compute; such a frame, and
            # the ranging result that would use it, is dropped.
            last_frame = None if levels is None else (*levels, np.hypot(iq[:, 0], iq[:, 1]))
            i += 2 + n
            continue
        m = _RX_TIME.search(line)
        if m:
            t_raw = float(m.group(1))
            if t_raw_prev is not None and t_raw < t_raw_prev:
                wraps += 1
            t_raw_prev, t_now = t_raw, t_raw + wraps * COUNTER_PERIOD_S
        elif "DistRaw:" in line and last_frame is not None and t_now is not None:
            m = _DIST.search(line)
            if m is None:
                raise RecordingError(f"{path.name} line {i + 1}: ranging line without DistRaw")
            fp, rsl, fsl, mag = last_frame
            out["t"].append(t_now)
            out["range"].append(float(m.group(1)))
            out["fp_index"].append(fp)
            out["rx_power"].append(rsl)
            out["fp_power"].append(fsl)
            out["cir"].append(mag)
            last_frame = None  # each frame's CIR belongs to one ranging result
        i += 1
    if not out["t"]:
        raise RecordingError(f"{path.name}: no ranging results found")
    arrays = {k: np.asarray(v) for k, v in out.items()}
    arrays["cir"] = arrays["cir"].astype(np.float32)
    return arrays


def import_kolakowski(src: str | Path, progress: bool = True) -> Recording:
    """Read ``src`` (the dataset folder or its ``results/``) into a recording of static links."""
    src = Path(src)
    res = src / "results" if (src / "results").is_dir() else src
    anchors = _read_csv(res / "anchors.csv", ("location", "x", "y"))
    tags = _read_csv(res / "tags.csv", ("location", "x", "y"))
    pairs = {
        r["file_number"]: r for r in _read_csv(res / "pairs.csv", ("file_number", "anchor_location", "tag_location"))
    }
    labels = {r["file_id"]: r["label"] for r in _read_csv(res / "labels.csv", ("file_id", "label"))}
    a_pos = {int(r["location"]): (float(r["x"]), float(r["y"])) for r in anchors}
    g_pos = {int(r["location"]): (float(r["x"]), float(r["y"])) for r in tags}
    logs = sorted(res.glob("*.log"), key=lambda p: int(p.stem) if p.stem.isdigit() else 10**9)
    if not logs:
        raise RecordingError(f"{res}: no N.log files")

    cols: dict[str, list[np.ndarray]] = {}
    cirs, t_offset = [], 0.0
    from tqdm import tqdm  # here: the command line lists the importers without loading it

    for log in tqdm(logs, desc="kolakowski logs", disable=None if progress else True, unit="log"):
        number = log.stem
        if number not in pairs or number not in labels:
            raise RecordingError(f"{log.name}: not listed in pairs.csv and labels.csv")
        label = labels[number].strip()
        if label not in LABELS:
            raise RecordingError(f"labels.csv: file {number} has unknown label '{label}'")
        anchor, tag = int(pairs[number]["anchor_location"]), int(pairs[number]["tag_location"])
        parsed = parse_log(log)
        n = len(parsed["t"])
        true_range = float(np.hypot(*np.subtract(a_pos[anchor], g_pos[tag])))
        t = parsed["t"] - parsed["t"][0] + t_offset
        t_offset = t[-1] + 1.0
        row = {
            "t": t,
            "anchor_id": np.full(n, anchor),
            "range": parsed["range"],
            "rx_power": parsed["rx_power"],
            "fp_power": parsed["fp_power"],
            "cir_row": np.arange(n) + sum(len(c) for c in cirs),
            "fp_index": parsed["fp_index"],
            "true_range": np.full(n, true_range),
            "bias": parsed["range"] - true_range,
            "los": np.full(n, int(label == "LOS")),
            "channel": np.full(n, LABELS[label]),
            "point_id": np.full(n, tag),
            "link_id": np.full(n, int(number)),
        }
        for k, v in row.items():
            cols.setdefault(k, []).append(v)
        cirs.append(parsed["cir"])
    lengths = {c.shape[1] for c in cirs}
    if len(lengths) != 1:
        raise RecordingError(f"{res}: logs have different accumulator lengths {sorted(lengths)}")
    ids = sorted(a_pos)
    return Recording(
        anchors=make_table(
            ANCHORS,
            anchor_id=np.array(ids),
            x=np.array([a_pos[i][0] for i in ids]),
            y=np.array([a_pos[i][1] for i in ids]),
            z=np.zeros(len(ids)),
        ),
        ranges=make_table(RANGES, **{k: np.concatenate(v) for k, v in cols.items()}),
        grid=make_table(
            GRID,
            point_id=np.array(sorted(g_pos)),
            x=np.array([g_pos[i][0] for i in sorted(g_pos)]),
            y=np.array([g_pos[i][1] for i in sorted(g_pos)]),
        ),
        cir=np.concatenate(cirs),
        meta={
            "source": "kolakowski",
            "citation": CITATION,
            "frame": "2-D apartment floor plan (heights not given)",
            "units": {"t": "s (DW1000 receive time, logs placed one after another)", "range": "m", "power": "dBm"},
            "kind": "static-links",
            "cir_length": int(lengths.pop()),
            "cir_sample_ns": 1.0016,
            "channel_labels": {"0": "LOS", "1": "NLOS", "2": "NDP NLOS"},
        },
    )
