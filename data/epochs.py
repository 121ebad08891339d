"""Epochs of a range stream: at every range row, the latest row of each anchor that is still fresh."""

from __future__ import annotations

import numpy as np


def latest_rows(t: np.ndarray, slot: np.ndarray, n_slots: int, window: float) -> tuple[np.ndarray, np.ndarray]:
    """For each row i (rows in time order): per slot, the index of the latest row at or before i
    whose age t[i] - t[j] is at most ``window`` (-1 if none), and that age (NaN if none).

    Returns ``(rows, age)``, both (n, n_slots). Causal: a row never looks ahead.
    """
    n = len(t)
    rows = -np.ones((n, n_slots), np.int64)
    age = np.full((n, n_slots), np.nan)
    for s in range(n_slots):
        mine = np.flatnonzero(slot == s)
        if len(mine) == 0:
            continue
        j = np.searchsorted(mine, np.arange(n), side="right") - 1
        ok = j >= 0
        last = mine[np.maximum(j, 0)]
        a = t - t[last]
        fresh = ok & (a <= window)
        rows[fresh, s] = last[fresh]
        age[fresh, s] = a[fresh]
    return rows, age
