"""One declaration per value: range, unit, doc, kind and live-tunability
next to the dataclass field (pure).

A config or params dataclass declares each checked field with `param`:

    @declared
    @dataclass(frozen=True)
    class PointingParams:
        latency_s: float = param(0.10, 0.0, 1.0, "s", "lead time", live=True)

The declaration (a `ParamRange` in the field's metadata) is read by
everything that needs it: construction (`declared` validates every declared
field before the class's own __post_init__, which keeps only cross-field
checks), configuration loading (common/config.py build, through that
construction), live parameters (common/runtime.py LiveParams.add_table:
the fields declared ``live=True``), `tracker param` (the same), and the
docs generator (scripts/gen_service_docs.py: range, unit and doc columns).
`field_ranges(cls)` gives every declared field, `live_ranges(cls)` the
live ones (also `cls.PARAM_RANGES`). A refused value names the key, the
value and the allowed range. Validation runs at construction only, never
in a hot path.

A value that is not a declared field (a function's argument) or whose
bounds follow another field (grid_spacing_m within grid_extent_m) is checked
with `check_param`: the same rule and message (common/config.py's
check_range and check_choice are it too). `strict=True` refuses a number
given as text.
"""

from __future__ import annotations

import dataclasses
import inspect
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
    live: bool = False      # tunable while the service runs (tracker param set)
    lo_open: bool = False   # the value must be > lo (not >=)
    strict: bool = False    # a number must be given as a number (not as text such as "1.5")

    def describe(self) -> str:
        """The allowed values in words (for docs and messages)."""
        if self.kind == "bool":
            return "true/false"
        if self.kind == "choice":
            return ", ".join(str(c) if c != "" else "''" for c in self.choices)
        if self.kind == "str":
            return f"a name of at most {int(self.hi)} characters"
        unit = f" {self.unit}" if self.unit else ""
        if math.isinf(self.hi):     # open-ended: "> 0.0 m", "a finite number"
            if math.isinf(self.lo):
                return "a finite number" + (f" ({self.unit})" if self.unit else "")
            return f"{'>' if self.lo_open else '>='} {self.lo}{unit}"
        if math.isinf(self.lo):
            return f"<= {self.hi}{unit}"
        lo = f"({self.lo}" if self.lo_open else f"{self.lo}"
        return f"{lo}..{self.hi}{unit}"


_MISSING = dataclasses.MISSING


def param(default: Any = _MISSING, lo: float = -math.inf, hi: float = math.inf, unit: str = "",
          doc: str = "", kind: str | None = None, choices: tuple = (), *, live: bool = False,
          lo_open: bool = False, strict: bool = False, default_factory: Any = _MISSING,
          **field_kw) -> Any:
    """A dataclass field with its declaration: allowed range lo..hi (or the
    `choices`), unit, doc, kind ("float", "int", "bool", "choice", "str";
    inferred from the annotation when not given) and whether it is live.
    The class must be decorated with `declared` (which checks it)."""
    spec = ParamRange(lo, hi, unit, doc, kind or "", tuple(choices), live, lo_open, strict)
    md = dict(field_kw.pop("metadata", {}) or {})
    md["param"] = spec
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=md, **field_kw)
    return dataclasses.field(default=default, metadata=md, **field_kw)


_KIND_OF_ANNOTATION = {"float": "float", "int": "int", "bool": "bool", "str": "str"}


def declared(cls):
    """Class decorator (above @dataclass): validate every field declared with
    `param` at construction, before the class's own __post_init__; set
    `cls.PARAM_RANGES` (the live fields) and `cls.FIELD_RANGES` (all)."""
    ranges = {}
    annotations = {}
    for klass in reversed(cls.__mro__):
        annotations.update(getattr(klass, "__annotations__", {}))
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("param")
        if spec is None:
            continue
        if not spec.kind:
            ann = annotations.get(f.name)
            ann = ann if isinstance(ann, str) else getattr(ann, "__name__", "")
            kind = "choice" if spec.choices else _KIND_OF_ANNOTATION.get(ann.strip())
            if kind is None:
                raise TypeError(f"{cls.__name__}.{f.name}: give param(kind=...) for {ann!r}")
            spec = spec._replace(kind=kind)
        ranges[f.name] = spec
    cls.FIELD_RANGES = ranges
    cls.PARAM_RANGES = {n: r for n, r in ranges.items() if r.live}
    own = getattr(cls, "__post_init__", None)
    if own is not None:  # dataclass's __init__ calls self.__post_init__ by name
        def __post_init__(self, *args):
            validate_params(self, ranges)
            own(self, *args)

        __post_init__.__qualname__ = f"{cls.__qualname__}.__post_init__"
        cls.__post_init__ = __post_init__
    else:  # no __post_init__ when @dataclass ran: its __init__ calls none
        init = cls.__init__

        def __init__(self, *args, **kwargs):
            init(self, *args, **kwargs)
            validate_params(self, ranges)

        __init__.__qualname__ = f"{cls.__qualname__}.__init__"
        __init__.__signature__ = inspect.signature(init)
        cls.__init__ = __init__
    return cls


def field_ranges(cls) -> dict:
    """Every declared field of a `declared` dataclass (class or instance)."""
    return dict(getattr(cls, "FIELD_RANGES", {}))


def live_ranges(cls) -> dict:
    """The live-tunable declared fields of a `declared` dataclass."""
    return {n: r for n, r in getattr(cls, "FIELD_RANGES", {}).items() if r.live}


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
        raise ValueError(f"{name}={_shown(value)}: allowed {r.describe()}")
    if r.kind == "str":
        if isinstance(value, bool) or not isinstance(value, (str, int)):
            raise ValueError(f"{name}={value!r}: must be a name ({r.doc})")
        s = str(value).strip()
        if len(s) > r.hi or (not s and r.lo > 0) or not all(c.isalnum() or c in "_-." for c in s):
            raise ValueError(f"{name}={value!r}: must be a name of at most {int(r.hi)} letters, "
                             f"digits, '_', '-', '.' ({r.doc})")
        return s
    if isinstance(value, bool) or isinstance(value, str) and r.kind in ("float", "int") and r.strict:
        raise ValueError(f"{name}={_shown(value)}: must be {_number_text(r)}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}={_shown(value)}: must be {_number_text(r)}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={_shown(value)}: must be within {r.describe()} (a finite number)")
    if not r.lo <= v <= r.hi or (r.lo_open and v == r.lo):
        raise ValueError(f"{name}={_shown(value)}: allowed {r.describe()}"
                         + (f" (above {r.lo})" if r.lo_open and not math.isinf(r.hi) else ""))
    if r.kind == "int":
        if v != int(v):
            raise ValueError(f"{name}={value!r}: must be an integer in {r.lo}..{r.hi} {r.unit}")
        return int(v)
    return v


def _number_text(r: ParamRange) -> str:
    """'a number in 0.0..1.0 s' / 'a finite number' / 'a number > 0.0 m' (messages)."""
    what = "an integer" if r.kind == "int" else "a number"
    if math.isinf(r.lo) and math.isinf(r.hi):
        return f"a finite number{' (' + r.unit + ')' if r.unit else ''}" if r.kind != "int" else \
            "an integer"
    if math.isinf(r.lo) or math.isinf(r.hi):
        return f"{what} {r.describe()}"
    return f"{what} in {r.lo}..{r.hi} {r.unit}".rstrip()


def check_param(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf, unit: str = "",
                *, kind: str = "float", choices: tuple = (), lo_open: bool = False,
                strict: bool = False) -> Any:
    """The declared check for a value that is not a declared field: a
    function's argument, or a field whose bound depends on another field
    (a cross-field check in __post_init__). The same rule and message as a
    `param` field (coerce_param): names the key, the value and what is
    allowed; returns the value coerced to its kind. `strict`: a number must
    be given as one (not as text)."""
    spec = ParamRange(lo, hi, unit, "", kind, tuple(choices), False, lo_open, strict)
    return coerce_param({name: spec}, name, value)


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
    ranges = live_ranges(type(params)) or type(params).PARAM_RANGES
    return dataclasses.replace(params, **{name: coerce_param(ranges, name, value)})


def param_like(cls, name: str) -> Any:
    """A field declared as field `name` of `declared` dataclass `cls` (same
    default, range, unit, doc): for a config section that carries a core's
    fields flat (e.g. [supervisor] and RestartPolicy) without declaring them
    twice."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return dataclasses.field(default=f.default, default_factory=f.default_factory,
                             metadata=f.metadata)
