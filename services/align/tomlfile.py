"""Set keys of one table in a TOML configuration file, keeping the rest of
the file (comments included) as it is.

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
import re
import tomllib
from pathlib import Path

MARK = "# tracker align:"


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write a non-finite value {v!r}")
        return repr(v)
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def _is_header(line: str) -> bool:
    return bool(re.match(r"^\s*\[", line))


def set_table(path, table: str, values: dict, comments=()) -> Path:
    path = Path(path)
    old = path.read_text() if path.exists() else ""
    if old:
        try:
            before = tomllib.loads(old)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML ({e}); not changed") from None
        node = before
        for part in table.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else {}
    lines = old.splitlines()
    hdr = re.compile(r"^\s*\[\s*" + re.escape(table) + r"\s*\]\s*(#.*)?$")
    idx = next((i for i, ln in enumerate(lines) if hdr.match(ln)), None)
    new_comments = [f"{MARK} {c}" for c in comments]
    if idx is None:
        block = ([""] if lines and lines[-1].strip() else []) + [f"[{table}]"] + new_comments
        block += [f"{k} = {toml_value(v)}" for k, v in values.items()]
        lines = lines + block
    else:
        end = next((j for j in range(idx + 1, len(lines)) if _is_header(lines[j])), len(lines))
        body = [ln for ln in lines[idx + 1:end] if not ln.strip().startswith(MARK)]
        done = set()
        for k, v in values.items():
            key_re = re.compile(r"^\s*" + re.escape(k) + r"\s*=")
            for j, ln in enumerate(body):
                if key_re.match(ln):
                    body[j] = f"{k} = {toml_value(v)}"
                    done.add(k)
                    break
        last_key = max((j for j, ln in enumerate(body) if re.match(r"^\s*[A-Za-z0-9_\-\"']+\s*=", ln)),
                       default=-1)
        extra = [f"{k} = {toml_value(v)}" for k, v in values.items() if k not in done]
        body = body[:last_key + 1] + extra + body[last_key + 1:]
        lines = lines[:idx + 1] + new_comments + body + lines[end:]
    text = "\n".join(lines) + "\n"
    try:
        after = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: [{table}] is defined in a form this tool does not edit (inline "
                         f"table or dotted keys?): {e}; set these by hand: "
                         + ", ".join(f"{k} = {toml_value(v)}" for k, v in values.items())) from None
    node = after
    for part in table.split("."):
        node = node.get(part, {})
    for k, v in values.items():
        got = node.get(k)
        if got != v and not (isinstance(v, float) and isinstance(got, (int, float)) and math.isclose(got, v)):
            raise ValueError(f"{path}: writing [{table}] {k} did not read back ({got!r} != {v!r}); not changed")
    if old:
        path.with_name(path.name + ".bak").write_text(old)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path
