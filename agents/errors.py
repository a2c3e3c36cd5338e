"""Errors of the agents package."""


class AgentsError(Exception):
    """Base of every error raised by agents/."""


class ShapeError(AgentsError, ValueError):
    """A desired shape that is not a finite, closed, non-degenerate curve."""


class ConfigError(AgentsError, ValueError):
    """A controller parameter out of its range."""


class ObservationError(AgentsError, ValueError):
    """An observation the controller cannot act on (e.g. Method 1 without a heading)."""
