"""`agent.trace` marks and `orchestrator.timeline.breakdown` on a hand-made timeline."""

from __future__ import annotations

import pytest

from agent import trace
from orchestrator import timeline


def _write(path, lines):
    path.write_text("".join(" ".join(map(str, ln)) + "\n" for ln in lines))


def test_breakdown_of_hand_made_instants(tmp_path):
    # two one-agent instants (agent 1 querying 2 and 3), then a two-agent instant (skipped),
    # each process in its own file as the real run writes them
    orch, a1, a2, a3 = [], [], [], []
    for base, d in ((0, 0), (10_000, 1_000)):  # the second instant is 1 us slower in one step
        orch += [(base, "o0", 1), (base + 1000 + 8000 + 900, "ocb", 1), (base + 10_000 - 50, "om", "reply", 1)]
        a1 += [(base + 100, "c0", 1), (base + 150, "c1", 1), (base + 300, "q0", 1),
               (base + 2000 + d, "qr", 1, 2), (base + 2200 + d, "qr", 1, 3), (base + 2500 + d, "c2", 1),
               (base + 2600 + d, "c3", 1)]
        a2 += [(base + 600, "s0", 2), (base + 900, "s1", 2)]
        a3 += [(base + 700, "s0", 3), (base + 1100, "s1", 3)]
    orch += [(20_000, "o0", 2), (30_000, "o0", 1)]
    for name, lines in (("trace_1.txt", orch), ("trace_2.txt", a1), ("trace_3.txt", a2), ("trace_4.txt", a3)):
        _write(tmp_path / name, lines)
    b = timeline.breakdown(tmp_path)
    assert b["instants"] == 2
    got = {st["step"]: st["median_us"] for st in b["steps"]}
    assert got["grant: orchestrator -> agent"] == pytest.approx(0.1)
    assert got["agent: decode, query payloads, 2-3 gets"] == pytest.approx(0.15)
    assert got["queries: agent -> first neighbour"] == pytest.approx(0.3)
    assert got["neighbours: first query in .. last reply out"] == pytest.approx(0.5)
    assert got["replies: last neighbour -> agent"] == pytest.approx((1.1 + 2.1) / 2)
    assert got["report: agent -> orchestrator"] == pytest.approx((9.9 - 2.6 + 9.9 - 3.6) / 2)
    assert got["orchestrator: record hand-off, next grant"] == pytest.approx(0.05)
    assert b["serve_us"] == pytest.approx(0.35)  # serves of 0.3 and 0.4 us
    assert b["total_median_us"] == pytest.approx(10.0)
    assert b["transport_us"] + b["python_us"] + got["neighbours: first query in .. last reply out"] \
        == pytest.approx(sum(got.values()))


def test_marks_only_when_configured(tmp_path):
    trace.configure(None)
    assert not trace.enabled()
    trace.mark("o0", 1)
    assert trace.flush() is None
    trace.configure(str(tmp_path))
    try:
        assert trace.enabled()
        trace.mark("o0", 1)
        trace.mark("om", "reply", 1)
        path = trace.flush()
    finally:
        trace.configure(None)
    lines = open(path).read().split("\n")
    assert [ln.split()[1:] for ln in lines if ln] == [["o0", "1"], ["om", "reply", "1"]]
    assert int(lines[0].split()[0]) <= int(lines[1].split()[0])
