"""Live-tunable parameter tables (pure).

A service core declares its tunable parameters as a PARAM_RANGES table of
`ParamRange` (range, unit, doc, kind); its frozen params dataclass calls
`validate_params` in __post_init__, and the live-tuning layer
(common/runtime.py LiveParams) validates a `set` with `coerce_param` and
applies it with `replace_param`. A refused value names the key, the value
and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple


class ParamRange(NamedTuple):
    """Allowed range of one live-tunable parameter.

    ``kind`` is "float", "int", "bool", "choice" (then ``choices``) or "str"
    (a name: letters, digits, '_', '-', '.', at most ``hi`` characters; ""
    allowed when ``lo`` is 0)."""

    lo: float
    hi: float
    unit: str
    doc: str
    kind: str = "float"
    choices: tuple = ()


def coerce_param(ranges: dict, name: str, value: Any) -> Any:
    """Validate `value` for parameter `name` against a PARAM_RANGES table.

    Returns the value coerced to the parameter's kind; raises ValueError
    naming the key, the value and the allowed range."""
    if name not in ranges:
        raise ValueError(f"unknown parameter {name!r}; known: {', '.join(sorted(ranges))}")
    r = ranges[name]
    if r.kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "on", "off"):
            return value.lower() in ("true", "1", "on")
        if isinstance(value, (int, float)) and value in (0, 1):
            return bool(value)
        raise ValueError(f"{name}={value!r}: must be a boolean (true/false)")
    if r.kind == "choice":
        for c in r.choices:
            if value == c or (isinstance(value, str) and not isinstance(c, str)
                              and _num_or_none(value) == c):
                return c
        raise ValueError(f"{name}={value!r}: allowed {', '.join(map(repr, r.choices))}")
    if r.kind == "str":
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise ValueError(f"{name}={value!r}: must be a name ({r.doc})")
        s = str(value).strip()
        if len(s) > r.hi or (not s and r.lo > 0) or not all(c.isalnum() or c in "_-." for c in s):
            raise ValueError(f"{name}={value!r}: must be a name of at most {int(r.hi)} letters, "
                             f"digits, '_', '-', '.' ({r.doc})")
        return s
    if isinstance(value, bool):
        raise ValueError(f"{name}={value!r}: must be a number in {r.lo}..{r.hi} {r.unit}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}={_shown(value)}: must be a number in {r.lo}..{r.hi} {r.unit}") from None
    if not math.isfinite(v) or not r.lo <= v <= r.hi:
        raise ValueError(f"{name}={_shown(value)}: must be within {r.lo}..{r.hi} {r.unit}")
    if r.kind == "int":
        if v != int(v):
            raise ValueError(f"{name}={value!r}: must be an integer in {r.lo}..{r.hi} {r.unit}")
        return int(v)
    return v


def _shown(value) -> str:
    """repr(value), shortened for messages (a 400-digit number, a long string)."""
    r = repr(value)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


def _num_or_none(s: str):
    try:
        return float(s)
    except (ValueError, OverflowError):
        return None


def validate_params(obj: Any, ranges: dict) -> None:
    """Check every field of dataclass `obj` listed in `ranges` (for __post_init__)."""
    for name in ranges:
        v = getattr(obj, name)
        c = coerce_param(ranges, name, v)
        if c is not v:  # normalise e.g. 3 -> 3.0, "true" -> True
            object.__setattr__(obj, name, c)


def replace_param(params: Any, name: str, value: Any) -> Any:
    """A copy of frozen params dataclass with one field set, validated.

    This is what the live-tuning layer calls for ``param set``."""
    ranges = type(params).PARAM_RANGES
    return dataclasses.replace(params, **{name: coerce_param(ranges, name, value)})
