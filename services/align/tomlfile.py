"""Set keys of one table in a TOML configuration file, keeping the rest of
the file (comments and layout included) as it is, with tomlkit.

`set_table(path, "site", {...}, comments=[...])` replaces or adds each key
of `[site]` (adding the table at the end if missing), replaces earlier
comment lines this tool wrote (prefix "# tracker align:"), checks that the
result parses and reads back the values, keeps the previous file as
FILE.bak and writes atomically. A table defined in another form (an inline
table `site = {...}`, dotted keys) is refused with a message instead of
being guessed at.
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path

import tomlkit
from tomlkit.items import Comment, Table

MARK = "# tracker align:"


def toml_value(v) -> str:
    """One TOML value as text (tomlkit's writer; non-finite floats refused:
    a configuration value must be a number a reader can use)."""
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"cannot write a non-finite value {v!r}")
    return tomlkit.item(v).as_string()


def _by_hand(values: dict) -> str:
    return ", ".join(f"{k} = {toml_value(v)}" for k, v in values.items())


def set_table(path, table: str, values: dict, comments=()) -> Path:
    path = Path(path)
    old = path.read_text() if path.exists() else ""
    try:
        doc = tomlkit.parse(old)
    except Exception as e:   # noqa: BLE001 - tomlkit's parse errors have no common base
        raise ValueError(f"{path}: not valid TOML ({e}); not changed") from None
    for v in values.values():
        toml_value(v)                      # refuse what cannot be written before touching anything
    node = doc
    parts = table.split(".")
    for i, part in enumerate(parts):
        if part not in node:
            node[part] = tomlkit.table()
        nxt = node[part]
        if not isinstance(nxt, Table) or (nxt.is_super_table() and i == len(parts) - 1):
            raise ValueError(f"{path}: [{table}] is defined in a form this tool does not edit "
                             f"(inline table or dotted keys); set these by hand: {_by_hand(values)}")
        node = nxt
    # this tool's earlier comments go; the new ones lead the table
    body = node.value.body
    body[:] = [(k, item) for k, item in body
               if not (k is None and isinstance(item, Comment) and item.as_string().strip().startswith(MARK))]
    for k, v in values.items():
        node[k] = v
    for j, c in enumerate(comments):
        body.insert(j, (None, tomlkit.comment(f"{MARK[2:]} {c}")))
    text = tomlkit.dumps(doc)
    if not text.endswith("\n"):
        text += "\n"
    try:
        after = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: [{table}] did not read back as TOML ({e}); set these by hand: "
                         f"{_by_hand(values)}") from None
    got_node = after
    for part in parts:
        got_node = got_node.get(part, {})
    for k, v in values.items():
        got = got_node.get(k)
        if got != v and not (isinstance(v, float) and isinstance(got, (int, float)) and math.isclose(got, v)):
            raise ValueError(f"{path}: writing [{table}] {k} did not read back ({got!r} != {v!r}); not changed")
    if old:
        path.with_name(path.name + ".bak").write_text(old)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path
