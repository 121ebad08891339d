"""Errors that a user can fix: the CLI prints them as one line and exits with status 2."""


class UserError(Exception):
    """Base class for every error caused by the user's input rather than by a bug."""


class RecordingError(UserError):
    """A recording on disk (or in memory) breaks the format: names the file, row and column."""


class ScenarioError(UserError):
    """A scenario file is malformed: names the file and key."""
