"""Reading the JSON files that options name (run configurations, shapes, link tables,
initial positions), with every way such a file can fail named. Free of heavy imports."""

from __future__ import annotations

import json
from pathlib import Path


class JsonFileError(ValueError):
    """A JSON file that cannot be read or parsed; the message names the file and why.
    Callers raise their own package's error from it."""


def read_json(path: str | Path, what: str = "file") -> object:
    """The JSON value of the file at ``path``; JsonFileError, naming ``what`` and ``path``,
    where it cannot be read, is not UTF-8, is not JSON (an integer of over 4300 digits
    included) or is nested too deep for Python's parser."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise JsonFileError(f"cannot read {what} {str(path)!r}: {exc}") from None
    try:
        return json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer of over 4300 digits
        raise JsonFileError(f"{what} {str(path)!r} is not valid JSON: {exc}") from None
    except RecursionError:
        raise JsonFileError(f"{what} {str(path)!r}: JSON nested too deep") from None
