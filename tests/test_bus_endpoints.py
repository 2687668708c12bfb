"""Where a process's Zenoh mode and endpoints come from (common/bus.py,
ENDPOINT_RULE): an explicit value (--connect/--listen/--mode, TRACKER_CONNECT,
the [bus] table) wins; else the Zenoh config file's own; else the default.
Checked on the resolved BusConfig and on the Zenoh config it hands to Zenoh;
the documented commands against a secure router are in tests/test_secure.py."""

from __future__ import annotations

import argparse
import json
import os

import pytest

from common.bus import DEFAULT_CONNECT, BusConfig, add_bus_arguments, bus_config_from_args, router_config


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p.parse_args(list(argv))


def _zenoh_file(tmp_path, body: dict) -> str:
    path = tmp_path / "z.json5"
    path.write_text(json.dumps(body))
    return str(path)


def _sent(cfg: BusConfig, key: str):
    return json.loads(cfg.zenoh_config_obj().get_json(key))


@pytest.fixture(autouse=True)
def _no_env(monkeypatch):
    monkeypatch.delenv("TRACKER_CONNECT", raising=False)
    monkeypatch.delenv("TRACKER_SITE", raising=False)


def test_a_zenoh_file_with_endpoints_keeps_them_when_nothing_explicit_is_given(tmp_path):
    zf = _zenoh_file(tmp_path, {"mode": "client", "connect": {"endpoints": ["tls/127.0.0.1:7999"]}})
    cfg = bus_config_from_args(_args("--zenoh-config", zf))
    assert cfg.connect == ["tls/127.0.0.1:7999"]
    assert cfg.origin["connect"].startswith("the Zenoh config")
    assert _sent(cfg, "connect/endpoints") == ["tls/127.0.0.1:7999"]
    assert "tls/127.0.0.1:7999 (the Zenoh config" in cfg.describe()


def test_explicit_connect_overrides_the_file_from_each_place(tmp_path, monkeypatch):
    zf = _zenoh_file(tmp_path, {"connect": {"endpoints": ["tls/127.0.0.1:7999"]}})
    cfg = bus_config_from_args(_args("--zenoh-config", zf, "--connect", "tls/10.0.0.1:7447"))
    assert cfg.connect == ["tls/10.0.0.1:7447"] and cfg.origin["connect"] == "--connect"
    assert _sent(cfg, "connect/endpoints") == ["tls/10.0.0.1:7447"]
    # a [bus] connect in the service's config
    cfg = bus_config_from_args(_args("--zenoh-config", zf), {"connect": ["tls/10.0.0.2:7447"]})
    assert cfg.connect == ["tls/10.0.0.2:7447"] and "[bus]" in cfg.origin["connect"]
    # TRACKER_CONNECT beats [bus]; --connect beats both
    monkeypatch.setenv("TRACKER_CONNECT", "tls/10.0.0.3:7447")
    cfg = bus_config_from_args(_args("--zenoh-config", zf), {"connect": ["tls/10.0.0.2:7447"]})
    assert cfg.connect == ["tls/10.0.0.3:7447"] and cfg.origin["connect"] == "TRACKER_CONNECT"
    cfg = bus_config_from_args(_args("--zenoh-config", zf, "--connect", "tls/10.0.0.1:7447"))
    assert cfg.connect == ["tls/10.0.0.1:7447"] and cfg.origin["connect"] == "--connect"


def test_a_file_without_endpoints_and_no_flag_gets_the_default(tmp_path):
    zf = _zenoh_file(tmp_path, {"scouting": {"multicast": {"enabled": False}}})
    cfg = bus_config_from_args(_args("--zenoh-config", zf))
    assert cfg.connect == [DEFAULT_CONNECT] and cfg.origin["connect"] == "default"
    assert cfg.mode == "client" and cfg.origin["mode"] == "default"
    assert _sent(cfg, "connect/endpoints") == [DEFAULT_CONNECT]
    cfg = bus_config_from_args(_args())
    assert cfg.connect == [DEFAULT_CONNECT] and cfg.listen == []
    assert _sent(cfg, "mode") == "client"


def test_mode_and_listen_follow_the_same_rule(tmp_path):
    zf = _zenoh_file(tmp_path, {"mode": "peer", "listen": {"endpoints": ["tcp/127.0.0.1:7998"]},
                                "connect": {"endpoints": []}})
    cfg = bus_config_from_args(_args("--zenoh-config", zf))
    assert cfg.mode == "peer" and cfg.origin["mode"].startswith("the Zenoh config")
    assert cfg.listen == ["tcp/127.0.0.1:7998"]
    assert _sent(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7998"]
    cfg = bus_config_from_args(_args("--zenoh-config", zf, "--mode", "client",
                                     "--listen", "tcp/127.0.0.1:7997"))
    assert cfg.mode == "client" and cfg.origin["mode"] == "--mode"
    assert _sent(cfg, "mode") == "client"
    assert cfg.listen == ["tcp/127.0.0.1:7997"] and cfg.origin["listen"] == "--listen"


def test_a_mode_dependent_endpoint_list_is_read_for_the_mode_in_use(tmp_path):
    zf = _zenoh_file(tmp_path, {"mode": "router",
                                "listen": {"endpoints": {"router": ["tls/0.0.0.0:7447"], "peer": []}}})
    cfg = router_config(None, None, zf)
    assert cfg.listen == ["tls/0.0.0.0:7447"] and cfg.connect == []
    # a router without a file listens on the default endpoint
    cfg = router_config(None, None, "")
    assert cfg.listen == [DEFAULT_CONNECT] and cfg.origin["listen"] == "default"


def test_bad_bus_values_name_the_key():
    with pytest.raises(ValueError, match="bus: expected a table"):
        bus_config_from_args(_args(), 5)
    with pytest.raises(ValueError, match="bus.colour: unknown key"):
        bus_config_from_args(_args(), {"colour": "red"})
    with pytest.raises(ValueError, match="bus.host=5"):
        bus_config_from_args(_args(), {"host": 5})
    with pytest.raises(ValueError, match="bus.connect=5"):
        bus_config_from_args(_args(), {"connect": 5})
    with pytest.raises(ValueError, match="bus.zenoh_config=5"):
        bus_config_from_args(_args(), {"zenoh_config": 5})
    with pytest.raises(ValueError, match="bus.connect endpoint 'x'"):
        bus_config_from_args(_args(), {"connect": "x"})


def test_the_shipped_router_configs_carry_the_bus_link_timing():
    """deploy/zenoh/*.json5 are written by hand for field crews: they must
    hold the same lease, keep-alive, handshake timeout and retry as the bus
    gives routers it configures itself (common/bus.py LINK_TIMING)."""
    from pathlib import Path

    import zenoh

    from common.bus import (BLOCK_WAIT_BEFORE_CLOSE_US, KEEP_ALIVE, LEASE_MS, OPEN_TIMEOUT_MS, RETRY,
                            ROUTER_CONNECT_TIMEOUT_MS)
    files = sorted((Path(__file__).resolve().parents[1] / "deploy" / "zenoh").glob("*.json5"))
    assert files
    generated = router_config(["tcp/127.0.0.1:7447"], ["tcp/10.0.0.1:7447"]).zenoh_config_obj()
    for f in files + [None]:
        conf = zenoh.Config.from_file(str(f)) if f else generated
        get = lambda k: json.loads(conf.get_json(k))  # noqa: E731
        where = f.name if f else "router_config()"
        assert get("mode") == "router", where
        assert get("transport/link/tx/lease") == LEASE_MS, where
        assert get("transport/link/tx/keep_alive") == KEEP_ALIVE, where
        assert get("transport/link/tx/queue/congestion_control/block/wait_before_close") == \
            BLOCK_WAIT_BEFORE_CLOSE_US, where
        assert get("transport/unicast/open_timeout") == OPEN_TIMEOUT_MS, where
        assert get("transport/unicast/accept_timeout") == OPEN_TIMEOUT_MS, where
        assert get("connect/timeout_ms") == ROUTER_CONNECT_TIMEOUT_MS, where
        assert get("connect/retry") == RETRY and get("listen/retry") == RETRY, where


def test_routers_get_two_workers_per_zenoh_pool_and_services_their_own(monkeypatch):
    """A router's link close can block a thread for seconds (SO_LINGER on a dead
    link): routers run two workers per pool; the services keep their one-thread
    layout, also when they inherit a router's setting (tracker up); an operator's
    own ZENOH_RUNTIME is kept."""
    from common import bus as B
    # GIVEN nothing set WHEN a router opens THEN it gets the router layout
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    B._configure_runtime("router")
    assert os.environ["ZENOH_RUNTIME"] == B.ROUTER_ZENOH_RUNTIME
    # WHEN a service started from that environment opens THEN it gets the services' layout
    B._configure_runtime("client")
    assert os.environ["ZENOH_RUNTIME"] == B.ZENOH_RUNTIME_DEFAULT
    # AND a router started from a service's environment gets the router layout again
    B._configure_runtime("router")
    assert os.environ["ZENOH_RUNTIME"] == B.ROUTER_ZENOH_RUNTIME
    # GIVEN an operator's own setting THEN neither changes it
    monkeypatch.setenv("ZENOH_RUNTIME", "(app: (worker_threads: 3))")
    B._configure_runtime("router")
    B._configure_runtime("client")
    assert os.environ["ZENOH_RUNTIME"] == "(app: (worker_threads: 3))"
