"""The one validation layer: every number, flag and choice from a scene file, ``--set``, a CLI
flag or an API keyword goes through these functions.

A failure raises :class:`~jamctl.errors.InputError` with one line ``WHERE: KEY: what is wrong;
allowed: <in words>`` (``WHERE`` is the file, or absent for flags and keywords). NaN and +-inf
are never allowed; ranges are stated in words ("a finite number > 0").
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from jamctl.errors import InputError


@dataclass(frozen=True)
class Range:
    """Allowed values of a number: bounds (None = unbounded), open or closed, integer or not."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False

    def contains(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def words(self) -> str:
        what = "an integer" if self.integer else "a finite number"
        lo, hi = (None if b is None else _bound(b, self.integer) for b in (self.lo, self.hi))
        if lo is not None and hi is not None:
            return (
                f"{what} in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
            )
        if lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {lo}"
        if hi is not None:
            return f"{what} {'<' if self.hi_open else '<='} {hi}"
        return what


def _bound(b: float, integer: bool) -> str:
    """A range's bound as words: an integer range's bounds in full (4294967295, not 4.29e+09)."""
    return str(int(b)) if integer and float(b).is_integer() else f"{b:g}"


ANY = Range()
POSITIVE = Range(0, None, lo_open=True)
NON_NEGATIVE = Range(0)
OPEN_UNIT = Range(-1, 1, True, True)
UNIT_INTERVAL = Range(0, 1)
COUNT = Range(1, None, integer=True)


def _fail(where: str | None, key: str, msg: str) -> InputError:
    return InputError(f"{where}: {key}: {msg}" if where else f"{key}: {msg}")


def number(key: str, v: Any, rng: Range = ANY, where: str | None = None) -> float | int:
    """A finite number (an ``int`` if ``rng.integer``) inside ``rng``; returns it (NumPy
    scalars as Python's ``int`` or ``float``; an ``int`` given where any number is allowed as
    a ``float``: a huge one made NumPy arrays of objects)."""
    ok = isinstance(v, numbers.Integral) if rng.integer else isinstance(v, numbers.Real)
    if isinstance(v, (bool, np.bool_)) or not ok:
        raise _fail(where, key, f"{v!r} is not {rng.words()}")
    shown = int(v) if isinstance(v, numbers.Integral) else float(v)  # as messages write it
    try:
        v = int(v) if rng.integer else float(v)
    except OverflowError:  # an int beyond the largest float
        raise _fail(where, key, f"an integer of {len(str(abs(shown)))} digits is not allowed; "
                                f"allowed: {rng.words()}") from None  # fmt: skip
    if not math.isfinite(v):
        raise _fail(where, key, f"{shown!r} is not allowed; allowed: {rng.words()}")
    if not rng.contains(v):
        raise _fail(where, key, f"{shown!r} is out of range; allowed: {rng.words()}")
    return v


def boolean(key: str, v: Any, where: str | None = None) -> bool:
    """``True`` or ``False`` (a NumPy boolean as Python's)."""
    if not isinstance(v, (bool, np.bool_)):
        raise _fail(where, key, f"{v!r} is not allowed; allowed: true or false")
    return bool(v)


def choice(key: str, v: Any, allowed, where: str | None = None):
    if v not in allowed:
        raise _fail(where, key, f"{v!r} is not allowed; allowed: {', '.join(map(str, allowed))}")
    return v


def number_list(key: str, text: str, rng: Range = ANY) -> list[float]:
    """A comma-separated list of numbers from a CLI flag (at least one)."""
    parts = [p.strip() for p in str(text).split(",")]
    if not text or not all(parts):
        raise _fail(
            None,
            key,
            f"{text!r} is not allowed; allowed: a comma-separated list of "
            f"numbers, each {rng.words()}",
        )
    out = []
    for p in parts:
        try:
            val = float(p)
        except ValueError:
            raise _fail(None, key, f"{p!r} is not a number; allowed: {rng.words()}") from None
        out.append(number(key, val, rng))
    return out


def level_key(level: float) -> str:
    """The key of a traction level in outputs: the shortest text that reads back to exactly
    this value (``1.1``, ``1.2227781``; ``1`` for 1.0), so two levels never share a key."""
    text = repr(float(level))
    return text[:-2] if text.endswith(".0") else text


def distinct_levels(key: str, levels, where: str | None = None) -> list[float]:
    """``levels`` as floats, refused if two are the same number."""
    out = [float(x) for x in levels]
    if len(set(out)) != len(out):
        dup = next(x for x in out if out.count(x) > 1)
        raise _fail(where, key, f"{level_key(dup)} is given twice; allowed: distinct levels")
    return out


def out_dir(key: str, v: Any) -> str:
    """A non-empty output directory path."""
    if not isinstance(v, str) or not v.strip():
        raise _fail(None, key, f"{v!r} is not allowed; allowed: a non-empty directory path")
    return v


def phase_arguments(**a) -> dict:
    """The phase-diagram settings (flags or keywords), checked together and returned as
    Python numbers (a NumPy integer reached the JSON writer)."""
    a = dict(a)
    a["rg_min"] = number("rg_min", a["rg_min"], OPEN_UNIT)
    a["rg_max"] = number("rg_max", a["rg_max"], Range(a["rg_min"], 1, True, True))
    a["points"] = number("points", a["points"], Range(2, None, integer=True))
    a["level_min"] = number("level_min", a["level_min"], POSITIVE)
    a["level_max"] = number("level_max", a["level_max"], Range(a["level_min"], None, lo_open=True))
    a["level_points"] = number("level_points", a["level_points"], Range(2, None, integer=True))
    a["gamma0_points"] = number("gamma0_points", a["gamma0_points"], COUNT)
    a["gamma0_max"] = number("gamma0_max", a["gamma0_max"], NON_NEGATIVE)
    if a["gamma0_max"] == 0 and a["gamma0_points"] > 1:  # every row would be gamma_0 = 0 again
        raise InputError(f"gamma0_max: 0 is not allowed with {a['gamma0_points']} pre-shear "
                         "points (each would be 0); allowed: a number > 0 (the grid's end), or "
                         "one pre-shear point (0 alone)")  # fmt: skip
    a["mu_s"] = number("mu_s", a["mu_s"], POSITIVE)
    if a["workers"] is not None:
        a["workers"] = number("workers", a["workers"], COUNT)
    return a
