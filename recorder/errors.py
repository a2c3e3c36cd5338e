"""Errors of the recorder package."""


class RecorderError(Exception):
    """Base of every error raised by recorder/."""


class LogError(RecorderError, ValueError):
    """A file that is not a readable run log, or lacks what is asked of it."""


class CurveError(RecorderError, ValueError):
    """A point sequence given to the Fréchet distance that is not one (shape, NaN, empty)."""


class EvaluationError(RecorderError, ValueError):
    """A run log that was read but cannot be scored (no complete period, no telemetry, ...)."""
