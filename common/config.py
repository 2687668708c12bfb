"""Configuration: TOML files into typed, validated config dataclasses.

A service's config is a dataclass whose fields have defaults; a TOML table
maps onto it. `build(cls, table, where)` checks every key: an unknown key,
a wrong type or a value that the dataclass's `__post_init__` refuses raises
`ConfigError` naming the key (dotted, with the file), the value and what is
allowed. Nested dataclasses map to sub-tables.

Command-line overrides use dotted paths: `--set pointing.latency_s=0.5`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
import typing
from pathlib import Path
from typing import Any

from common.params import check_param


class ConfigError(ValueError):
    """A bad configuration value: the message names key, value and what is allowed."""


def load_toml(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r}: no such file")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(p)!r}: not valid TOML: {e}") from None


def _finite(value) -> bool:
    """A finite int or float that a float can hold (an int of 400 digits
    cannot: math.isfinite would raise OverflowError)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _short(value) -> str:
    """repr(value), shortened for messages (a 400-digit integer, a long string)."""
    r = repr(value)
    return r if len(r) <= 60 else f"{r[:40]}...({len(r)} characters)"


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp, value, key: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={_short(value)}: expected a table")
        return build(tp, value, key)
    if tp is bool:
        if type(value) is not bool:
            raise ConfigError(f"{key}={_short(value)}: expected true or false")
        return value
    if tp is int:
        if type(value) is not int:
            raise ConfigError(f"{key}={_short(value)}: expected an integer")
        return value
    if tp is float:
        if type(value) not in (int, float) or not _finite(value):
            raise ConfigError(f"{key}={_short(value)}: expected a finite number "
                              f"(at most {sys.float_info.max:.3g} in magnitude)")
        return float(value)
    if tp is str:
        if type(value) is not str:
            raise ConfigError(f"{key}={_short(value)}: expected a string")
        return value
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={_short(value)}: expected a list")
        inner = args[0] if args else Any
        if inner is Any:
            return list(value)
        conv = [_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(conv) if origin is tuple else conv
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={_short(value)}: expected a table")
        return dict(value)
    return value


def build(cls, table: dict | None, where: str = ""):
    """Build dataclass `cls` from a TOML table, validating every key.

    A required field (no default) that the table leaves out is refused by
    name; a field whose metadata has "missing" says what to give (e.g. the
    [site] table: `-c deploy/config/site.toml`)."""
    if table is not None and not isinstance(table, dict):
        raise ConfigError(f"{where or 'config'}={_short(table)}: expected a table "
                          f"([{where}] with its keys)")
    table = dict(table or {})
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init]
    names = {f.name for f in fields}
    kw = {}
    for k, v in table.items():
        key = f"{where}.{k}" if where else k
        if k not in names:
            raise ConfigError(f"{key}: unknown key; allowed: {', '.join(sorted(names))}")
        kw[k] = _convert(hints[k], v, key)
    for f in fields:
        if f.name not in kw and f.default is dataclasses.MISSING \
                and f.default_factory is dataclasses.MISSING:
            key = f"{where}.{f.name}" if where else f.name
            what = (f"the [{f.name}] table is missing" if dataclasses.is_dataclass(hints[f.name])
                    else f"{key}: missing (required)")
            hint = f.metadata.get("missing", "")
            raise ConfigError(f"{where + ': ' if where else ''}{what}{': ' + hint if hint else ''}")
    try:
        return cls(**kw)
    except ConfigError:
        raise
    except (ValueError, TypeError, ArithmeticError) as e:
        msg = str(e)
        raise ConfigError(f"{where + ': ' if where else ''}{msg}") from None


def apply_overrides(table: dict, overrides: list[str]) -> dict:
    """Apply `a.b.c=value` strings (value parsed as TOML, else a string)."""
    out = dict(table)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(f"override {ov!r}: expected key=value")
        path, raw = ov.split("=", 1)
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node = out
        parts = path.strip().split(".")
        for p in parts[:-1]:
            nxt = node.get(p)
            if not isinstance(nxt, dict):
                nxt = {}
            node[p] = dict(nxt)
            node = node[p]
        node[parts[-1]] = value
    return out


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    """Raise ValueError naming `name` unless lo <= value <= hi (a finite
    number, not text): common/params.py check_param, the declared fields' rule."""
    check_param(name, value, lo, hi, strict=True)
    return value


def check_choice(name: str, value, allowed) -> Any:
    """Raise ValueError naming `name` unless value is one of `allowed` (check_param)."""
    return check_param(name, value, kind="choice", choices=tuple(allowed))


def to_table(obj) -> dict:
    """A config dataclass back to a plain dict (for printing/saving)."""
    return dataclasses.asdict(obj)
