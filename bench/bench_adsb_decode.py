"""ADS-B decode cases for `tracker bench sources`: the ADS-B simulator's
traffic (services/sim/adsb.py: four aircraft, positions and velocities at
2 Hz each, identification, status) as a Beast stream and as SBS text,
through the ingest core in 4 KiB chunks."""

from __future__ import annotations

T0_NS = 1_780_000_000 * 10**9
CHUNK = 4096


def adsb_streams(seconds: float) -> tuple[bytes, bytes]:
    from dataclasses import replace

    from common.models.scenario import load_scenario
    from common.models.adsb_traffic import AdsbSim
    sc = load_scenario("adsb_approach", ["link.loss_good=0", "link.corrupt_prob=0"])
    sc = replace(sc, source=replace(sc.source, rate_hz=2.0), duration_s=max(sc.duration_s, seconds))
    sim = AdsbSim(sc, T0_NS)
    sim.advance(seconds)
    items = sim.due(1e12)
    return b"".join(b for _, b, _ in items), b"".join(s for _, _, s in items)


def _case(fmt: str, data: bytes, receiver):
    from common.codec.adsb import AdsbIngestCore
    chunks = [data[i:i + CHUNK] for i in range(0, len(data), CHUNK)]

    def run():
        core = AdsbIngestCore(fmt, receiver)
        for j, c in enumerate(chunks):
            core.feed(T0_NS + j, c)
        return core.messages_ok
    return run


def adsb_cases(seconds: float) -> dict:
    beast, sbs = adsb_streams(seconds)
    rx = (52.0, 5.0)
    return {"adsb-beast": _case("beast", beast, rx), "adsb-sbs": _case("sbs", sbs, rx)}
