"""The chain's messages built by filling their slots in place (state_msg,
setpoint_msg) are the messages the keyword constructors build: every field,
the same bytes on the wire."""

from __future__ import annotations

import math

from bench.bench_hotpath import SITE, frames
from common import messages as M
from common.estimation.fixes import FixConverter
from common.estimation.fusion import FusedTracker
from common.pointing.law import PointingLaw, new_track_sample
from common.pointing.mount import MountModel
from common.radio import RadioIngestCore
from services.estimator.service import EstimatorConfig, state_msg
from services.pointing.service import (UNWIND_NOTE, PointingConfig, placeholder_setpoint, pos_sigma_m,
                                       setpoint_msg)


def _state_by_keywords(st, t_now_ns, updated):
    fid = st.last_fix_id if isinstance(st.last_fix_id, tuple) else (-1, -1, 0, 0)
    return M.TrackState(
        t_sample_ns=t_now_ns, status=st.status, pos_enu_m=tuple(st.pos_enu_m),
        vel_enu_mps=tuple(st.vel_enu_mps), cov_m=list(st.cov), updated=updated,
        fix_seq=fid[0], fix_frame_id=fid[1], fix_t_rx_ns=fid[2], fix_t_sample_ns=fid[3],
        fix_age_s=st.fix_age_s, optical_status=st.optical_status,
        optical_since_ns=(int(st.optical_since_s * 1e9) if st.optical_since_s == st.optical_since_s
                          else 0),
        gps_bias_enu_m=tuple(st.bias_enu_m))


def _setpoint_by_keywords(sp, t_ns, provenance):
    holding = sp.holding or sp.mode.startswith("manual") or sp.mode == "scan"
    src = None if holding else provenance.get(sp.track_seq)
    return M.GimbalSetpoint(
        t_sample_ns=t_ns, el_shaft_rad=sp.el_shaft_rad, az_shaft_rad=sp.az_shaft_rad,
        el_rate_rad_s=sp.el_rate_rad_s, az_rate_rad_s=sp.az_rate_rad_s,
        lead_enu_m=tuple(sp.lead_enu_m) if sp.lead_enu_m else (math.nan,) * 3,
        slant_range_m=sp.slant_range_m if math.isfinite(sp.slant_range_m) else math.nan,
        mode=sp.mode, reason=sp.reason, latency_s=sp.lead_time_s if math.isfinite(sp.lead_time_s) else 0.0,
        track_seq=sp.track_seq if src else -1,
        track_t_sample_ns=src[0] if src else 0, fix_t_rx_ns=src[1] if src else 0,
        unwinding=UNWIND_NOTE in sp.notes, notes=",".join(sp.notes),
        sigma_rad=math.nan if holding else sp.sigma_rad)


def _same(a: M.Message, b: M.Message) -> None:
    assert type(a) is type(b)
    assert a.encode() == b.encode()          # every field (an unset slot would raise)
    assert repr(a) == repr(b)
    back = type(a).decode(a.encode())
    assert back.encode() == b.encode()


def test_state_and_setpoint_messages_are_the_keyword_built_ones():
    ecfg = EstimatorConfig(site=SITE)
    kf = FusedTracker(ecfg.filter, ecfg.fusion)
    conv = FixConverter(ecfg.site, ecfg.v1_latency_s)
    core = RadioIngestCore()
    pcfg = PointingConfig()
    law = PointingLaw(pcfg.law, MountModel(pcfg.mount), pcfg.travel)
    law.set_measured_position(0.3, 0.4)
    provenance: dict = {}
    n_states = n_setpoints = 0
    assert kf.state_at(0.0) is None
    for i, (t_rx, fr) in enumerate(frames(60, 50.0)):
        for fix_msg in core.feed(t_rx, fr).fixes:
            fix_msg.seq = i + 1
            t_now = (t_rx + 200_000) * 1e-9
            res = kf.update_fix(conv.convert(fix_msg, None), t_now)
            st = kf.state_at(t_now)
            if st is None:
                continue
            for updated in (res.accepted, not res.accepted):
                _same(state_msg(st, t_rx + 200_000, updated), _state_by_keywords(st, t_rx + 200_000, updated))
                n_states += 1
            ts = state_msg(st, t_rx + 200_000, True)
            ts.seq = i + 1
            provenance[ts.seq] = (ts.t_sample_ns, ts.fix_t_rx_ns)
            sample = new_track_sample(ts.seq, ts.t_sample_ns * 1e-9, ts.pos_enu_m, ts.vel_enu_mps,
                                      ts.status, ts.fix_age_s, pos_sigma_m(ts.cov_m))
            sp = law.on_track(sample, t_now + 1e-4, None)
            if sp is not None:
                for prov in (provenance, {}):       # with and without the track's provenance
                    _same(setpoint_msg(sp, t_rx, prov), _setpoint_by_keywords(sp, t_rx, prov))
                    n_setpoints += 1
    hold = placeholder_setpoint(1.0, 0.2, -0.5, "no track sample yet")
    _same(setpoint_msg(hold, 5, provenance), _setpoint_by_keywords(hold, 5, provenance))
    assert n_states >= 100 and n_setpoints >= 50, (n_states, n_setpoints)


def test_command_message_is_the_keyword_built_one():
    from dataclasses import replace

    from common.pointing.safety_gate import Command, SafetyGate
    from services.gimbal.service import GimbalConfig, command_msg
    gcfg = GimbalConfig(port="/dev/null", armed=True)
    gate = SafetyGate(replace(gcfg.safety, start_armed=True), gcfg.travel)
    line = b"E0.300000\nA0.400000\n"
    cmds = []
    for i in range(40):
        t = 10.0 + i * 0.005
        gate.on_feedback(t, 0.3, 0.4)
        sp = M.GimbalSetpoint(el_shaft_rad=0.3 + 0.001 * i, az_shaft_rad=0.4, mode="track", track_seq=i,
                              fix_t_rx_ns=1000 + i, seq=i + 1, t_pub_ns=5000 + i)
        gate.on_setpoint(t, sp)
        cmd = gate.tick(t)
        if cmd is not None:
            cmds.append(cmd)
    cmds.append(Command(11.0, 0.31, 0.41, "holding", True, False, None))      # a hold: no source
    assert len(cmds) >= 30
    for cmd in cmds:
        for reason in ("dead man", ""):
            s = cmd.source
            ref = M.GimbalCommand(
                el_shaft_rad=cmd.el_rad, az_shaft_rad=cmd.az_rad, line=line.decode(),
                state=cmd.state, reason=reason if cmd.hold else "",
                setpoint_seq=s.seq if s is not None else -1,
                setpoint_t_pub_ns=s.t_pub_ns if s is not None else 0,
                track_seq=s.track_seq if s is not None else -1,
                fix_t_rx_ns=s.fix_t_rx_ns if s is not None else 0)
            _same(command_msg(cmd, line, reason), ref)


def test_update_result_of_an_in_order_fix_has_every_field():
    """TrackFilter.update_fix fills its UpdateResult's slots in place: the
    same result the constructor builds from the same values."""
    from dataclasses import fields

    from common.estimation.ekf import UpdateResult
    ecfg = EstimatorConfig(site=SITE)
    kf = FusedTracker(ecfg.filter, ecfg.fusion)
    conv = FixConverter(ecfg.site, ecfg.v1_latency_s)
    core = RadioIngestCore()
    n = 0
    for t_rx, fr in frames(20, 50.0):
        for fix_msg in core.feed(t_rx, fr).fixes:
            fix = conv.convert(fix_msg, None)
            res = kf.update_fix(fix, (t_rx + 200_000) * 1e-9)
            ref = UpdateResult(*[getattr(res, f.name) for f in fields(UpdateResult)])
            assert res == ref and type(res) is UpdateResult
            assert res.fix_id == fix.fix_id and res.timing == "in_order" and res.accepted
            assert res.lateness_s == (t_rx + 200_000) * 1e-9 - fix.t_sample_s
            n += 1
    assert n == 20
