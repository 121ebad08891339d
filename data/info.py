"""A short human summary of a recording (``epsnode info``)."""

from __future__ import annotations

import numpy as np

from data.recording import Recording, Table
from data.truth import range_errors


def _stream_line(name: str, table: Table | None) -> str:
    if table is None or len(table) == 0:
        return f"  {name:<13} -"
    t = table.t
    span = t[-1] - t[0]
    rate = (len(t) - 1) / span if span > 0 else float("nan")
    return f"  {name:<13} {len(t):>7} rows  {t[0]:9.3f} .. {t[-1]:9.3f} s  {rate:8.2f} Hz"


def summarize(rec: Recording, name: str = "") -> str:
    """Streams, rates, duration, anchors and per-anchor range-error statistics where truth exists."""
    meta = rec.meta
    lines = [f"recording {name}".rstrip(), f"  source        {meta.get('source', 'unknown')}"]
    if "scenario" in meta:
        lines.append(f"  scenario      {meta['scenario']} (seed {meta.get('seed')}, kind {meta.get('kind')})")
    lines.append(f"  duration      {rec.duration:.2f} s")
    lines.append("streams")
    lines.append(_stream_line("ranges", rec.ranges))
    lines.append(_stream_line("odometry", rec.odometry))
    lines.append(_stream_line("ground_truth", rec.ground_truth))
    if rec.cir is not None:
        lines.append(f"  cir           {rec.cir.shape[0]:>7} rows of {rec.cir.shape[1]} samples")
    if rec.grid is not None:
        lines.append(f"  grid          {len(rec.grid):>7} points")
    if rec.tags is not None:
        tg = rec.tags
        rows = zip(tg.tag_id, tg.x, tg.y, tg.z, strict=True)
        arms = ", ".join(f"{t} ({x:.3f}, {y:.3f}, {z:.2f})" for t, x, y, z in rows)
        lines.append(f"  tags          {len(rec.tags):>7}: {arms}")
    for table in (rec.anchors, rec.ranges, rec.odometry, rec.ground_truth, rec.grid):
        if table is not None and table.extra:
            lines.append(f"  extra columns {table.schema.file}: {', '.join(table.extra)} (kept, not read)")
    err = range_errors(rec)
    src = "true_range column" if "true_range" in rec.ranges else "ground truth"
    lines.append("anchors" + (f"  (range - true distance [m], from the {src})" if err is not None else ""))
    header = f"  {'id':>6} {'x':>7} {'y':>7} {'z':>6} {'ranges':>7}"
    if err is not None:
        header += f" {'mean':>8} {'std':>7} {'p95':>7}"
    lines.append(header)
    for k, aid in enumerate(rec.anchor_ids):
        x, y, z = rec.anchor_positions[k]
        mask = rec.ranges.anchor_id == aid
        row = f"  {aid:>6} {x:7.3f} {y:7.3f} {z:6.2f} {int(mask.sum()):>7}"
        if err is not None:
            e = err[mask]
            e = e[np.isfinite(e)]
            if len(e):
                row += f" {e.mean():8.3f} {e.std():7.3f} {np.percentile(e, 95):7.3f}"
            else:
                row += f" {'-':>8} {'-':>7} {'-':>7}"
        lines.append(row)
    return "\n".join(lines)
