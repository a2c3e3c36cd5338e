"""Errors of the recorder package."""


class RecorderError(Exception):
    """Base of every error raised by recorder/."""


class LogError(RecorderError, ValueError):
    """A file that is not a readable run log, or lacks what is asked of it."""
