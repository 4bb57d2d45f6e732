"""Exceptions raised by cisopt.

Every exception derives from :class:`CisoptError` and also from the built-in
exception a caller would expect (``ValueError``, ``ImportError``, ...), so
``except ValueError`` keeps working. Messages say what was expected and what
was received.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = [
    "CisoptError",
    "InvalidParameterError",
    "InvalidOperatingPointError",
    "InputFileError",
    "did_you_mean",
]


class CisoptError(Exception):
    """Base class of every error raised by cisopt."""


class InvalidParameterError(CisoptError, ValueError):
    """A configuration or model parameter is unknown or out of its range."""


class InvalidOperatingPointError(CisoptError, ValueError):
    """An operating point (vd, id, iq) is non-finite or non-physical."""


class InputFileError(CisoptError, ValueError):
    """An input file is missing, unreadable, or lacks a required column."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """Return a ``" (did you mean 'x'?)"`` hint, or an empty string.

    Example:
        >>> did_you_mean("Lgg", ["Lf", "Lg"])
        " (did you mean 'Lg'?)"
    """
    match = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return f" (did you mean {match[0]!r}?)" if match else ""
