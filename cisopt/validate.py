"""Checks of input values, one home per check (base layer: imports only :mod:`cisopt.errors`).

The command line, the configuration dataclasses and the model's parameters
validate their inputs with these functions, so that every refusal reads the
same way: ``<field> must be <the accepted range>; got <what was given>``,
one line, naming the field (a CLI option, a TOML key or a dataclass field).

Example:
    >>> finite_in_range("gamma", 0.99, 0.0, 1.0)
    0.99
    >>> finite_in_range("gamma", 2.0, 0.0, 1.0)
    Traceback (most recent call last):
    ...
    cisopt.errors.InvalidParameterError: gamma must be a finite number >= 0 and <= 1; got 2.0
"""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cisopt.errors import InputFileError, InvalidParameterError, did_you_mean

__all__ = [
    "show",
    "plain_text",
    "float_range_text",
    "parse_float",
    "parse_int",
    "parse_seeds",
    "finite_in_range",
    "integer_in_range",
    "boolean",
    "string",
    "choice",
    "n_jobs",
    "input_file",
    "output_file",
    "output_dir",
]

# A plain decimal number: no underscores ("1_50"), no hex, no spaces inside.
_DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
# The words float() reads as non-finite: accepted by the parser so that the
# range check can refuse them by name ("must be a finite number; got nan").
_NONFINITE = re.compile(r"[+-]?(?:inf|infinity|nan)", re.IGNORECASE)
_INTEGER = re.compile(r"[+-]?\d+")
_SEED_PART = re.compile(r"(\d+)(?:\s*-\s*(\d+))?")


def _plain(value: Any) -> Any:
    """A numpy scalar or array as the Python value it holds (``np.float64(-3.0)`` -> ``-3.0``)."""
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value) if type(value) in (list, tuple) \
            else [_plain(v) for v in value]
    if isinstance(value, dict):
        return {_plain(k): _plain(v) for k, v in value.items()}
    return value


def show(value: Any) -> str:
    """``value`` as a refusal message shows it (``1e+300``, ``nan``, ``'big'``, ``True``).

    Numpy values show as the plain Python values they hold, inside lists,
    tuples and dicts too: ``-3.0``, not numpy 2's ``np.float64(-3.0)``.
    """
    value = _plain(value)
    if isinstance(value, bool):
        return repr(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    return repr(value)


# numpy 2's scalar reprs: np.float64(-3.0), np.int64(3), np.str_('a'), np.True_
_NUMPY_REPR = re.compile(r"\bnp\.(?:float|int|uint|complex|bool|str|bytes|longdouble|"
                         r"clongdouble|datetime64|timedelta64)\w*\(([^()]*)\)")
_NUMPY_BOOL = re.compile(r"\bnp\.(True|False)_")


def plain_text(message: str) -> str:
    """``message`` with numpy 2's scalar reprs as plain values (``np.float64(-3.0)`` -> ``-3.0``).

    The command line passes every error message through it, so that a value
    formatted with ``{x!r}`` anywhere in the library reads as the value.
    """
    return _NUMPY_BOOL.sub(r"\1", _NUMPY_REPR.sub(r"\1", str(message)))


def _bound(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e6 else f"{x:g}"


def float_range_text(lo: float | None = None, hi: float | None = None, *,
                     lo_open: bool = False, hi_open: bool = False, unit: str = "") -> str:
    """The accepted range as refusals state it, e.g. ``"> 0 and <= 10 (H)"``."""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_bound(lo)}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_bound(hi)}")
    text = " and ".join(parts)
    if unit:
        text = f"{text} ({unit})" if text else f"({unit})"
    return text


def parse_float(name: str, text: str) -> float:
    """Parse a number strictly: plain decimal notation or ``inf``/``nan`` words.

    Python's ``float()`` also reads ``"1_50"`` as 150 and ignores surrounding
    whitespace inside fields; both are refused here (surrounding whitespace of
    the whole text is stripped).
    """
    raw = str(text).strip()
    if _DECIMAL.fullmatch(raw) or _NONFINITE.fullmatch(raw):
        return float(raw)
    raise InvalidParameterError(f"{name} must be a number; got {text!r}")


def parse_int(name: str, text: str) -> int:
    """Parse an integer strictly (decimal digits with an optional sign; no ``1_0``)."""
    raw = str(text).strip()
    if _INTEGER.fullmatch(raw):
        return int(raw)
    raise InvalidParameterError(f"{name} must be an integer; got {text!r}")


def parse_seeds(name: str, text: str, *, lo: int = 0, hi: int = 2**32 - 1,
                most: int = 1000) -> tuple[int, ...]:
    """Seeds from ``"0-4"``, ``"0,2,7"`` or a mix (``"0-2,9"``): sorted, each once.

    Refused, naming ``name``: anything but integers, ranges ``a-b`` with
    ``a <= b`` and commas; a seed outside ``[lo, hi]``; more than ``most`` seeds.

    Example:
        >>> parse_seeds("--seeds", "3,0-2")
        (0, 1, 2, 3)
    """
    raw = str(text).strip()
    seeds: set[int] = set()
    for part in raw.split(","):
        m = _SEED_PART.fullmatch(part.strip())
        if m is None:
            raise InvalidParameterError(
                f"{name} must be seeds like 0-4 or 0,2,7 (integers in [{lo}, {hi}]); got "
                f"{text!r}")
        a, b = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if a > b:
            raise InvalidParameterError(f"{name}: range {part.strip()!r} runs backwards; "
                                        f"write it as {b}-{a}")
        if a < lo or b > hi:
            raise InvalidParameterError(
                f"{name} must be seeds in [{lo}, {hi}]; got {part.strip()!r}")
        if b - a + 1 + len(seeds) > most:
            raise InvalidParameterError(f"{name} may name at most {most} seeds; got {text!r}")
        seeds.update(range(a, b + 1))
    return tuple(sorted(seeds))


def finite_in_range(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                    *, lo_open: bool = False, hi_open: bool = False, unit: str = "",
                    where: str = "") -> float:
    """Return ``value`` as a float if it is a finite real number in the range, else raise.

    Args:
        name: The field, as the user wrote it (``"--gamma"``, ``"Lg"``, ``"seed"``).
        value: A real number (``bool`` and strings are refused).
        lo, hi: Bounds (``None``: unbounded on that side).
        lo_open, hi_open: Exclude the bound itself.
        unit: Unit shown after the range.
        where: Context put after the range, e.g. ``"line 5 of ops.csv"``.

    Raises:
        InvalidParameterError: ``"<name> must be a finite number <range>; got <value>"``.
    """
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if ok:
        x = float(value)
        ok = math.isfinite(x)
        if ok and lo is not None:
            ok = x > lo if lo_open else x >= lo
        if ok and hi is not None:
            ok = x < hi if hi_open else x <= hi
    if not ok:
        rng = float_range_text(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)
        ctx = f" ({where})" if where else ""
        raise InvalidParameterError(
            f"{name} must be a finite number{' ' + rng if rng else ''}{ctx}; got {show(value)}")
    return x


def integer_in_range(name: str, value: Any, lo: int | None = None, hi: int | None = None,
                     *, where: str = "") -> int:
    """Return ``value`` if it is an integer (not a bool, not a float) in ``[lo, hi]``.

    Raises:
        InvalidParameterError: ``"<name> must be an integer in [lo, hi]; got <value>"``.
    """
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if ok:
        ok = (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        if lo is not None and hi is not None:
            rng = f" in [{lo}, {hi}]"
        elif lo is not None:
            rng = f" >= {lo}"
        elif hi is not None:
            rng = f" <= {hi}"
        else:
            rng = ""
        ctx = f" ({where})" if where else ""
        raise InvalidParameterError(f"{name} must be an integer{rng}{ctx}; got {show(value)}")
    return int(value)


def boolean(name: str, value: Any, *, where: str = "") -> bool:
    """Return ``value`` if it is ``True`` or ``False`` (not ``"no"``, not 0)."""
    if not isinstance(value, bool):
        ctx = f" ({where})" if where else ""
        raise InvalidParameterError(f"{name} must be true or false{ctx}; got {show(value)}")
    return value


def string(name: str, value: Any, *, optional: bool = False, what: str = "a string",
           where: str = "") -> str | None:
    """Return ``value`` if it is a non-empty string (or ``None`` when ``optional``)."""
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value:
        ctx = f" ({where})" if where else ""
        raise InvalidParameterError(f"{name} must be {what}{ctx}; got {show(value)}")
    return value


def choice(name: str, value: Any, choices: Iterable[str], *, ignore_case: bool = False,
           where: str = "") -> str:
    """Return ``value`` if it is one of ``choices`` (a string; a registry's names ignore case)."""
    options = list(choices)
    if isinstance(value, str) and ignore_case and value.lower() in options:
        return value.lower()
    if not (isinstance(value, str) and value in options):
        ctx = f" ({where})" if where else ""
        hint = did_you_mean(value, options) if isinstance(value, str) else ""
        raise InvalidParameterError(
            f"{name} must be one of {', '.join(options)}{ctx}; got {show(value)}{hint}")
    return value


def n_jobs(name: str, value: Any, *, where: str = "") -> int:
    """A joblib worker count: a non-zero integer in [-4096, 4096] (-1: every core)."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not (ok and value != 0 and -4096 <= value <= 4096):
        ctx = f" ({where})" if where else ""
        raise InvalidParameterError(
            f"{name} must be a non-zero integer in [-4096, 4096] (-1: all cores){ctx}; "
            f"got {show(value)}")
    return int(value)


# ------------------------------------------------------------------ paths
def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def input_file(name: str, path: str | os.PathLike[str]) -> Path:
    """Return ``path`` if it is an existing, readable file.

    Raises:
        InputFileError: ``"<name> must be an existing file; got '<path>' (<why>)"``.
    """
    p = Path(path)
    why = None
    if not str(path):
        why = "an empty path"
    elif not p.exists():
        why = "does not exist"
    elif p.is_dir():
        why = "a folder"
    elif not os.access(p, os.R_OK):
        why = "not readable"
    if why:
        raise InputFileError(f"{name} must be an existing file; got {str(path)!r} ({why})")
    return p


def output_file(name: str, path: str | os.PathLike[str], *,
                suffixes: Iterable[str] | None = None, sidecar: bool = False) -> Path:
    """Return ``path`` if a file can be written there, before anything is computed.

    Refused: an empty path, an existing folder, a parent folder that does not
    exist (or is a file), a read-only folder or file, a suffix not in
    ``suffixes`` and, with ``sidecar``, a folder where ``FILE.manifest.json``
    goes.

    Raises:
        InvalidParameterError: naming ``name``, what is accepted and what was given.
    """
    p = Path(path)
    got = repr(str(path))
    if not str(path):
        raise InvalidParameterError(f"{name} must be a file path; got ''")
    if p.is_dir():
        raise InvalidParameterError(f"{name} must be a file path, not a folder; got {got} "
                                    "(an existing folder)")
    parent = p.parent
    if not parent.exists():
        raise InvalidParameterError(f"{name} must be a file in an existing folder; got {got} "
                                    f"(folder {str(parent)!r} does not exist)")
    if not parent.is_dir():
        raise InvalidParameterError(f"{name} must be a file in an existing folder; got {got} "
                                    f"({str(parent)!r} is a file)")
    if not _writable(parent) or (p.exists() and not os.access(p, os.W_OK)):
        raise InvalidParameterError(f"{name} must be a file in a writable location; got {got} "
                                    "(read-only)")
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if p.suffix.lower() not in allowed:
            raise InvalidParameterError(
                f"{name} must end in {' or '.join(allowed)}; got {got}")
    if sidecar:
        side = p.with_name(p.name + ".manifest.json")
        if side.is_dir():
            raise InvalidParameterError(
                f"{name} must leave room for its manifest {side.name!r}; got {got} "
                "(that manifest path is a folder)")
    return p


def output_dir(name: str, path: str | os.PathLike[str]) -> Path:
    """Return ``path`` if it is, or can be created as, a writable folder.

    A folder that does not exist yet is created later with its parents; the
    nearest existing ancestor must be a writable folder. An existing file is
    refused.

    Raises:
        InvalidParameterError: naming ``name``, what is accepted and what was given.
    """
    p = Path(path)
    got = repr(str(path))
    if not str(path):
        raise InvalidParameterError(f"{name} must be a folder path; got ''")
    if p.exists() and not p.is_dir():
        raise InvalidParameterError(f"{name} must be a folder; got {got} (an existing file)")
    base = p
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise InvalidParameterError(f"{name} must be a folder; got {got} "
                                    f"({str(base)!r} is a file)")
    if not _writable(base):
        raise InvalidParameterError(f"{name} must be a folder in a writable location; got "
                                    f"{got} (read-only)")
    return p
