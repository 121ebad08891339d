"""Recordings: the format, validation, IO, importers of real datasets and the UWB simulator."""

from data.errors import RecordingError, ScenarioError, UserError
from data.recording import (
    ANCHORS,
    GRID,
    GROUND_TRUTH,
    ODOMETRY,
    RANGES,
    TAGS,
    Recording,
    Table,
    load_recording,
    make_table,
    validate,
)

__all__ = [
    "ANCHORS",
    "GRID",
    "GROUND_TRUTH",
    "ODOMETRY",
    "RANGES",
    "TAGS",
    "Recording",
    "RecordingError",
    "ScenarioError",
    "Table",
    "UserError",
    "load_recording",
    "make_table",
    "validate",
]
