"""Errors of the bus package."""


class BusError(Exception):
    """Base of every error raised by bus/."""


class MessageError(BusError, ValueError):
    """A message that cannot be accepted; ``reason`` is a short code for counting drops."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason
