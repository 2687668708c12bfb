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
import tomllib
import typing
from pathlib import Path
from typing import Any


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


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(tp, value, key: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={value!r}: expected a table")
        return build(tp, value, key)
    if tp is bool:
        if type(value) is not bool:
            raise ConfigError(f"{key}={value!r}: expected true or false")
        return value
    if tp is int:
        if type(value) is not int:
            raise ConfigError(f"{key}={value!r}: expected an integer")
        return value
    if tp is float:
        if type(value) not in (int, float) or not math.isfinite(value):
            raise ConfigError(f"{key}={value!r}: expected a finite number")
        return float(value)
    if tp is str:
        if type(value) is not str:
            raise ConfigError(f"{key}={value!r}: expected a string")
        return value
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}={value!r}: expected a list")
        inner = args[0] if args else Any
        if inner is Any:
            return list(value)
        conv = [_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(conv) if origin is tuple else conv
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}={value!r}: expected a table")
        return dict(value)
    return value


def build(cls, table: dict | None, where: str = ""):
    """Build dataclass `cls` from a TOML table, validating every key."""
    table = dict(table or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    kw = {}
    for k, v in table.items():
        key = f"{where}.{k}" if where else k
        if k not in names:
            raise ConfigError(f"{key}: unknown key; allowed: {', '.join(sorted(names))}")
        kw[k] = _convert(hints[k], v, key)
    try:
        return cls(**kw)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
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
    """Raise ValueError naming `name` unless lo <= value <= hi (finite)."""
    if not isinstance(value, (int, float)) or not math.isfinite(value) or not lo <= value <= hi:
        raise ValueError(f"{name}={value!r}: allowed {lo}..{hi}")
    return value


def check_choice(name: str, value, allowed) -> Any:
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: allowed {', '.join(map(str, allowed))}")
    return value


def to_table(obj) -> dict:
    """A config dataclass back to a plain dict (for printing/saving)."""
    return dataclasses.asdict(obj)
