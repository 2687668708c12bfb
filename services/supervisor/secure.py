"""The secure Zenoh profile: mutual TLS on every link and access control by
role (docs/security.md).

Identities are per ROLE (certificate common name = role), not per host.
The routers enforce the policy below on their links (default deny); a
client holds one role's certificate and key, and the CA certificate.

    ROLES                    every role and what it may do (one table)
    access_control(site)     the routers' `access_control` section
    router_config(...)       a router's JSON5 config (TLS listen/connect + ACL)
    client_config(role, ...) a client's JSON5 config for one role
    write_json5(path, conf)  write a config (JSON is valid JSON5)

Command line (for a laptop, or to refresh the templates in deploy/secure/):

    python -m services.supervisor.secure client --role viewer \\
        --certs-dir ~/tracker-certs --connect tls/192.168.50.10:7447 -o viewer.json5
    python -m services.supervisor.secure router --certs-dir /etc/tracker/certs \\
        --listen tls/0.0.0.0:7447 --connect tls/192.168.50.11:7447 -o router.json5
    python -m services.supervisor.secure templates deploy/secure

then e.g. `tracker echo track/state --zenoh-config viewer.json5`.

Zenoh access-control messages (1.10): put, delete, declare_subscriber, query,
declare_queryable, reply, liveliness_token, declare_liveliness_subscriber,
liveliness_query; flows ingress (into the router from that link) and egress
(from the router out to that link).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import zenoh

from common import topics as T
from common.bus import LINK_TIMING, RETRY, ROUTER_CONNECT_TIMEOUT_MS

ROOT = T.ROOT
FAST_RETRY = RETRY   # the bus's reconnect timing (common/bus.py)

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


@dataclass(frozen=True)
class Role:
    name: str
    doc: str
    publishes: tuple[str, ...] = ()   # keys (below tracker/<site>/) it may put
    reads: tuple[str, ...] = ()       # keys it may subscribe to (besides health)
    reports: bool = True              # a service: liveliness token, status, param queryable
    requests: bool = False            # may send behaviour-changing requests (operator)


# Every role and its rights, in one place. Keys are relative to tracker/<site>/.
# Status, parameters and liveliness ("health") are readable by every role.
ROLES: dict[str, Role] = {r.name: r for r in (
    Role("router", "a host's Zenoh router: routers trust each other (all messages between "
         "routers); each router enforces this table on its own clients", reports=False),
    Role("supervisor", "`tracker up`: its own liveliness, status and param queryable only"),
    Role("ingest", "radio ingest: publishes radio/*", publishes=("radio/**",)),
    Role("estimator", "estimator: reads radio/* and optical/detection, publishes track/*",
         publishes=("track/**",), reads=("radio/**", "track/**", "optical/detection")),
    Role("pointing", "pointing: the only role that may put pointing/setpoint",
         publishes=("pointing/setpoint",),
         reads=("track/**", "pointing/**", "gimbal/**", "zoom/**", "radio/**")),
    Role("gimbal", "gimbal I/O: the only role that publishes gimbal/feedback, command, event",
         publishes=("gimbal/feedback", "gimbal/command", "gimbal/event"),
         reads=("pointing/**", "gimbal/**", "track/**")),
    Role("zoom", "zoom camera: publishes zoom/*",
         publishes=("zoom/**",), reads=("pointing/**", "track/**", "zoom/**", "gimbal/**",
                                        "optical/detection")),
    Role("optical", "optical service: publishes optical/* (detections, previews)",
         publishes=("optical/**",), reads=("gimbal/**", "track/**", "zoom/**", "optical/**")),
    Role("logger", "logger: reads everything, publishes nothing but its health",
         reads=("**",)),
    Role("viz", "viewer bridge: reads everything, publishes nothing but its health",
         reads=("**",)),
    Role("operator", "operator tools: read everything; requests that the owning service "
         "validates: parameter queries (svc/*/*/param), manual pointing (pointing/manual)",
         publishes=("pointing/manual",), reads=("**",), reports=False, requests=True),
    Role("viewer", "remote viewers and subscribers: read-only (subscribe, liveliness get)",
         reads=("**",), reports=False),
)}

HEALTH_KEYS = ("alive/**", "svc/*/*/status", "svc/*/*/params")
PARAM_KEY = "svc/*/*/param"


def _latest_keys(patterns: tuple[str, ...]) -> list[str]:
    """The topics marked latest_on_request (common/topics.py) that the given
    key patterns cover: the only keys on which latest-value gets are
    allowed (never svc/...: a query there is an operator's request)."""
    return [t.name for t in T.TOPICS if t.latest_on_request
            and any(zenoh.KeyExpr(pat).includes(zenoh.KeyExpr(t.name)) for pat in patterns)]


def _batch_keys(patterns: tuple[str, ...]) -> list[str]:
    """The batch topics (batch/<name>, common/topics.py `batched`) of the
    topics the given key patterns cover: a role that may put a batched topic
    also puts its batches (common/bus.py does, in every publisher of one)."""
    out = []
    for t in T.TOPICS:
        if t.batched and any(zenoh.KeyExpr(pat).includes(zenoh.KeyExpr(t.name)) for pat in patterns):
            b = T.BATCH_OF[t.name].name
            out += [b, b + "/**"] if t.per_source else [b]   # per source, like the topic
    return out


def _k(site: str, rel: str) -> str:
    return f"{ROOT}/{site}/{rel}"


def _rule(rid: str, messages: list[str], flows: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "messages": messages, "flows": flows,
            "key_exprs": keys}


def access_control(site: str = "*", roles: dict[str, Role] | None = None) -> dict:
    """The routers' access_control section: default deny, one subject per
    role (by certificate common name), rules built from ROLES."""
    roles = roles or ROLES
    rules: list[dict] = []
    policies: list[dict] = []
    subjects = [{"id": r, "cert_common_names": [r]} for r in roles]
    health = [_k(site, k) for k in HEALTH_KEYS]
    param = [_k(site, PARAM_KEY)]

    rules.append(_rule("router-all", ALL_MESSAGES, ["ingress", "egress"], ["**"]))
    # every authenticated role may watch health (liveliness, status, params)
    rules.append(_rule("health-declare", ["declare_subscriber", "declare_liveliness_subscriber",
                                          "liveliness_query"], ["ingress"], health))
    rules.append(_rule("health-receive", ["put", "liveliness_token", "reply"], ["egress"], health))
    # a service reports its own health and serves its parameter queryable
    rules.append(_rule("report-health", ["put", "liveliness_token"], ["ingress"],
                       [_k(site, "alive/**"), _k(site, "svc/*/*/status"),
                        _k(site, "svc/*/*/params")]))
    rules.append(_rule("serve-params-declare", ["declare_queryable", "reply"], ["ingress"], param))
    rules.append(_rule("serve-params-receive", ["query"], ["egress"], param))
    # the operator's requests (validated by the owning service)
    rules.append(_rule("request-params", ["query"], ["ingress"], param))
    rules.append(_rule("request-params-reply", ["reply", "declare_queryable"], ["egress"], param))

    for name, r in roles.items():
        if name == "router":
            policies.append({"id": "router", "rules": ["router-all"], "subjects": ["router"]})
            continue
        rids = ["health-declare", "health-receive"]
        if r.reports:
            rids += ["report-health", "serve-params-declare", "serve-params-receive"]
        if r.requests:
            rids += ["request-params", "request-params-reply"]
        if r.publishes:
            keys = [_k(site, k) for k in r.publishes + tuple(_batch_keys(r.publishes))]
            rules.append(_rule(f"publish-{name}", ["put"], ["ingress"], keys))
            # publishers learn of matching subscribers (matching status)
            rules.append(_rule(f"publish-{name}-match", ["declare_subscriber"], ["egress"], keys))
            rids += [f"publish-{name}", f"publish-{name}-match"]
            served = [_k(site, k) for k in _latest_keys(r.publishes)]
            if served:  # it answers latest-value gets on its own topics (bus.LatestReader)
                rules.append(_rule(f"publish-{name}-latest", ["declare_queryable", "reply"],
                                   ["ingress"], served))
                rules.append(_rule(f"publish-{name}-latest-ask", ["query"], ["egress"], served))
                rids += [f"publish-{name}-latest", f"publish-{name}-latest-ask"]
        if r.reads:
            keys = [_k(site, k) for k in r.reads]
            rules.append(_rule(f"read-{name}-declare", ["declare_subscriber"], ["ingress"], keys))
            rules.append(_rule(f"read-{name}-receive", ["put"], ["egress"], keys))
            rids += [f"read-{name}-declare", f"read-{name}-receive"]
            latest = [_k(site, k) for k in _latest_keys(r.reads)]
            if latest:  # it may ask a publisher for the latest value (a read)
                rules.append(_rule(f"read-{name}-latest", ["query"], ["ingress"], latest))
                rules.append(_rule(f"read-{name}-latest-reply", ["reply", "declare_queryable"],
                                   ["egress"], latest))
                rids += [f"read-{name}-latest", f"read-{name}-latest-reply"]
        policies.append({"id": name, "rules": rids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _tls(certs_dir: str, role: str, *, listen: bool) -> dict:
    d = str(certs_dir)
    tls = {
        "root_ca_certificate": os.path.join(d, "ca.pem"),
        "connect_private_key": os.path.join(d, f"{role}.key"),
        "connect_certificate": os.path.join(d, f"{role}.pem"),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    if listen:
        tls["listen_private_key"] = os.path.join(d, f"{role}.key")
        tls["listen_certificate"] = os.path.join(d, f"{role}.pem")
    return tls


def _check_endpoints(what: str, eps: list[str]) -> list[str]:
    for ep in eps:
        if not ep.startswith("tls/"):
            raise ValueError(f"secure.{what} endpoint {ep!r}: the secure profile uses tls/ "
                             f"endpoints only (mutual TLS on every link)")
    return list(eps)


def _transport(tls: dict) -> dict:
    """A router's transport: TLS plus the bus's link timing between routers
    (lease, keep-alive, handshake timeout: common/bus.py LINK_TIMING)."""
    t = copy.deepcopy(LINK_TIMING["transport"])
    t["link"]["tls"] = tls
    return t


def router_config(certs_dir: str, listen: list[str], connect: list[str] | None = None, *,
                  site: str = "*", role: str = "router") -> dict:
    """A router's config: TLS listen/connect with the router certificate,
    mutual TLS, fast reconnect, multicast scouting off, access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": _check_endpoints("listen", listen), "retry": dict(FAST_RETRY)},
        "connect": {"endpoints": _check_endpoints("connect", connect or []),
                    "exit_on_failure": False, "timeout_ms": ROUTER_CONNECT_TIMEOUT_MS,
                    "retry": dict(FAST_RETRY)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": _transport(_tls(certs_dir, role, listen=True)),
        "access_control": access_control(site),
    }


def client_config(role: str, certs_dir: str, connect: list[str]) -> dict:
    """A client's config for `role`: connects over mutual TLS with the role's
    certificate (`--zenoh-config FILE` on any tracker command)."""
    if role not in ROLES or role == "router":
        raise ValueError(f"secure.role={role!r}: allowed "
                         f"{', '.join(r for r in ROLES if r != 'router')}")
    return {
        "mode": "client",
        "connect": {"endpoints": _check_endpoints("connect", connect), "retry": dict(FAST_RETRY)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": _tls(certs_dir, role, listen=False)}},
    }


def write_json5(path: str | Path, conf: dict, comment: str = "") -> Path:
    """Write a config as JSON (valid JSON5), with an optional // header."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    head = "".join(f"// {ln}\n" for ln in comment.splitlines()) if comment else ""
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(head + json.dumps(conf, indent=2) + "\n")
    os.replace(tmp, p)
    return p


def check_certs(certs_dir: str, roles: list[str]) -> None:
    """Raise ValueError naming the missing file if a certificate is absent."""
    for f in ["ca.pem"] + [f"{r}.{x}" for r in roles for x in ("pem", "key")]:
        if not os.path.isfile(os.path.join(certs_dir, f)):
            raise ValueError(f"secure.certs_dir={certs_dir!r}: missing {f} "
                             f"(make it with deploy/secure/make-certs.sh)")


TEMPLATE_CERTS = "/etc/tracker/certs"


def write_templates(out_dir: str | Path) -> list[Path]:
    """The checked-in examples in deploy/secure/ (tests check they match)."""
    out = Path(out_dir)
    hdr = ("Generated by `python -m services.supervisor.secure templates deploy/secure`:\n"
           "edit services/supervisor/secure.py (ROLES), not this file.\n")
    files = [
        write_json5(out / "router-mast.json5",
                    router_config(TEMPLATE_CERTS, ["tls/127.0.0.1:7447", "tls/192.168.50.10:7447"],
                                  []), hdr + "mast: the router the others connect to."),
        write_json5(out / "router-tripod.json5",
                    router_config(TEMPLATE_CERTS, ["tls/127.0.0.1:7447", "tls/192.168.50.11:7447"],
                                  ["tls/192.168.50.10:7447"]),
                    hdr + "tripod: connects to the mast router."),
        write_json5(out / "router-laptop.json5",
                    router_config(TEMPLATE_CERTS, ["tls/127.0.0.1:7447", "tls/192.168.50.12:7447"],
                                  ["tls/192.168.50.10:7447", "tls/192.168.50.11:7447"]),
                    hdr + "laptop: connects to the mast and tripod routers."),
    ]
    for role in ("operator", "viewer", "pointing"):
        files.append(write_json5(out / f"client-{role}.json5",
                                 client_config(role, TEMPLATE_CERTS, ["tls/127.0.0.1:7447"]),
                                 hdr + f"a client with the {role} role on this host's router."))
    return files


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.supervisor.secure", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("client", help="write a client config for a role")
    c.add_argument("--role", required=True, choices=[r for r in ROLES if r != "router"])
    c.add_argument("--certs-dir", required=True)
    c.add_argument("--connect", action="append", required=True, metavar="tls/HOST:PORT")
    c.add_argument("-o", "--out", required=True)
    r = sub.add_parser("router", help="write a router config")
    r.add_argument("--certs-dir", required=True)
    r.add_argument("--listen", action="append", required=True, metavar="tls/ADDR:PORT")
    r.add_argument("--connect", action="append", default=[], metavar="tls/HOST:PORT")
    r.add_argument("--site", default="*", help="restrict the rules to one site (default: any)")
    r.add_argument("-o", "--out", required=True)
    t = sub.add_parser("templates", help="rewrite the examples in a directory (deploy/secure)")
    t.add_argument("dir")
    a = p.parse_args(argv)
    try:
        if a.cmd == "client":
            path = write_json5(a.out, client_config(a.role, a.certs_dir, a.connect),
                               f"tracker client, role {a.role}")
        elif a.cmd == "router":
            path = write_json5(a.out, router_config(a.certs_dir, a.listen, a.connect, site=a.site),
                               "tracker router (mutual TLS + access control)")
        else:
            for f in write_templates(a.dir):
                print(f)
            return 0
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
