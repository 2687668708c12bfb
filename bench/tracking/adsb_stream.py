"""The ADS-B fix stream of the tracking benchmark: the ADS-B simulator's
squitters (common/models/adsb_traffic.py `AdsbSim`: the followed aircraft and the
others, through the scenario's link model) as Beast frames, decoded by the
ingest core (CPR, timestamps, QNH), the followed aircraft's fixes selected
as the estimator selects them."""

from __future__ import annotations

import math
from dataclasses import replace


def adsb_fix_stream(sc, rate_hz: float, t0_unix_ns: int, fix_stream_cls):
    from common.codec.adsb import AdsbIngestCore
    from common.estimation.target import TargetSelector
    from common.models.adsb_traffic import FOLLOWED_ICAO, AdsbSim

    sca = replace(sc, source=replace(sc.source, kind="adsb", rate_hz=float(rate_hz)))
    sim = AdsbSim(sca, t0_unix_ns)
    sim.advance(sca.duration_s)
    core = AdsbIngestCore("beast", (sca.site.lat_deg, sca.site.lon_deg))
    sel = TargetSelector("adsb", FOLLOWED_ICAO)
    t_rx, fixes = [], []
    for t_arr, beast, _sbs in sim.due(math.inf):
        out = core.feed(t0_unix_ns + int(round(t_arr * 1e9)), beast)
        for m in out.fixes:
            if sel.matches(m.source, m.target_id, m.target_name):
                t_rx.append(t_arr)
                fixes.append(m)
    return fix_stream_cls(0, t_rx, fixes, sim.sent, dict(vars(sim.link.stats)),
                          {"frames_ok": core.messages_ok, "crc_errors": core.crc_errors})
