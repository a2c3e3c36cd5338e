"""Errors of the world package."""


class WorldError(Exception):
    """Base of every error raised by world/."""
