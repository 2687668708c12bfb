"""The client side of the live-parameter query (docs/architecture.md; the
service side is common/runtime.py): a get/set request to every instance that
matches a target, the JSON replies back. Used by `tracker param`, `tracker
point`, `tracker align solve --apply` and the tests."""

from __future__ import annotations

import json

from common import topics as T
from common.bus import Bus


def param_query(bus: Bus, target: str, op: str, name: str = "", value: str = "",
                timeout_s: float = 3.0) -> list[dict]:
    """Send a get/set request to every instance matching `target` ('pointing'
    or 'host/pointing'); returns the JSON replies."""
    host, _, inst = target.rpartition("/")
    key = T.param_query_key(bus.site, host or None, inst)
    req = {"op": op}
    if name:
        req.update(name=name, value=str(value), by=bus.host)
    replies = []
    # the request travels as a JSON payload: a value may hold any character
    for r in bus.session.get(key, payload=json.dumps(req), timeout=timeout_s):
        if r.ok is not None:
            try:
                body = json.loads(r.ok.payload.to_bytes())
            except ValueError:
                body = {"ok": False, "error": "unreadable reply"}
            body["key"] = str(r.ok.key_expr)
            replies.append(body)
    return replies
