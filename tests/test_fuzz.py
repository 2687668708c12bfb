"""The fuzz harness (bench/fuzz): a short run of every parser (each input
in a child process under a time limit and a memory cap) finds no crash, no
hang and no wrong acceptance; and the harness itself survives and reports
a hang, a memory blow-up, an exception and a wrong acceptance. The long
run is `tracker bench fuzz`."""

from __future__ import annotations

import pytest

from bench.fuzz.harness import run_campaign

SHORT = {"beacon": 300, "gimbal": 300, "visca": 300, "messages": 300, "logfile": 150}


# v1 gimbal frames carry no CRC: a mutation can build bytes no parser can
# tell from a frame (a duplicated frame placed right after a stray 'F', so the
# 21 bytes before it are "confirmed"). The fuzzer finds ~0.3 % of such inputs;
# the parser before #26 accepted shifted frames in 13.5 % of them.
WRONG_ALLOWED = {"gimbal": 0.01}


@pytest.mark.parametrize("target", sorted(SHORT))
def test_short_fuzz_run_finds_nothing(target):
    rep = run_campaign(target, SHORT[target], seed0=0, time_limit_s=5.0, mem_cap_mb=512)
    assert rep.inputs == SHORT[target]
    assert (rep.crashes, rep.hangs) == (0, 0), rep.findings[:5]
    assert rep.wrong <= WRONG_ALLOWED.get(target, 0.0) * rep.inputs, rep.findings[:5]
    assert rep.bytes > 0


def test_harness_reports_hangs_blowups_crashes_and_wrong_acceptances_and_goes_on():
    rep = run_campaign("_selftest", 8, seed0=0, time_limit_s=0.5, mem_cap_mb=256)
    kinds = {(f.kind, f.seed) for f in rep.findings}
    assert rep.inputs == 8
    assert ("hang", 1) in kinds and rep.hangs == 1
    assert ("crash", 2) in kinds and ("crash", 3) in kinds and rep.crashes == 2
    assert ("wrong", 4) in kinds and rep.wrong == 1
    detail = {f.seed: f.detail for f in rep.findings}
    assert "MemoryError" in detail[2] and "KeyError" in detail[3]
