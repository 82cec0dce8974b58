"""The floors under the cost of an ST event: what no schedule or implementation of this design
can beat, so that a figure can be read against what bounds it.

- The *CPU floor* (``paper_st.zenoh.cpu_floor_us``): the CPU time all processes spend per event
  (orchestrator with its router, agents), over the machine's cores. No schedule runs an event in
  less wall time, whatever the transport's latency.
- The *in-process floor* (``paper_st.inprocess_floor``): the MCAP records (one per event, one per
  message) and the msgpack wire messages (a grant, a query and a reply per neighbour, a report) of
  the same events, made alone without the model, in CPU time (as the in-process runs' CPU time per
  event, which it is a part of): the most events/s the in-process transport could reach with one
  record per message and the real wire format.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from .common import Context, stat, stat_of


def cpu_floor(runs: list[dict[str, Any]], reference_us: float) -> dict[str, Any]:
    """``cpu_floor_us`` and ``cpu_floor_ratio_to_reference`` of repeated runs over Zenoh; empty
    when their CPU time is not known (no /proc)."""
    if any(r["cpu_us_per_event"]["total"] is None for r in runs):
        return {}
    ncpu = os.cpu_count() or 1
    return {"cpu_floor_us": stat_of(runs, lambda r: r["cpu_us_per_event"]["total"] / ncpu),
            "cpu_floor_ratio_to_reference": stat_of(
                runs, lambda r: r["cpu_us_per_event"]["total"] / ncpu / reference_us)}


def inprocess_floor(events: int, messages: int, out_dir: str | Path) -> dict[str, float]:
    """What an in-process ST event costs at the least whatever the model computes: its MCAP
    records (one event record, one per message) and its msgpack wire (a grant, a query and a reply
    per neighbour, a report), made alone in the same numbers as a run. In us of CPU time per
    event (this process's, the recorder's writer thread included, as the in-process runs' CPU
    time is measured), so that other work on a loaded machine does not inflate it."""
    from agent import wire
    from agent.records import event_json, message_json

    from ..log import Recorder

    deg = max(1, round(messages / events / 2))          # neighbours queried per event
    path = Path(out_dir) / "floor.mcap"
    rec = Recorder(path, 8, {})
    details = {"T1": 0.0123456789, "T2": 1.0123456789e-05, "phi1": 1234.56789}
    ev = [1234567, "58", 12.345678901234, 1.2345678901234, 0.012345678901234, 1244567, details]
    t0 = time.process_time()
    for k in range(events):  # as a run records a report: each record's bytes from its wire form
        rec.event_data(1 + k % 8, 1234567, event_json(1 + k % 8, ev), k)
    for k in range(messages):
        m = [1234567 + k, 1 + k % 8, 1 + (k + 1) % 8, "query" if k % 2 else "reply", 57]
        rec.message_data(m[1], m[0], message_json(m), m[1], k)
    rec.finish()
    recording = 1e6 * (time.process_time() - t0) / events
    path.unlink(missing_ok=True)
    run, vec = "0123abcd", [1.2345678901234, -2.345678901234, 3.45678901234]
    report = wire.Report(run=run, agent=3, error=None, culprit=-1, next_ns=1244567,
                         events=[[1234567, "58", 12.3, 1.2, 0.01, 1244567, details]],
                         messages=[[1234567, 3, 2, "query", 40], [1234567, 2, 3, "reply", 95]] * deg,
                         telemetry=[])
    n = min(events, 2000)
    t0 = time.process_time()
    for k in range(n):
        wire.decode(wire.Grant(run, 1234567 + k, []).encode(), wire.Grant, run=run)
        for j in range(deg):
            wire.decode(wire.StateQuery(run, 1234567 + k, 3, j, 0).encode(), wire.StateQuery, run=run)
            wire.decode(wire.StateReply(run, 1234567 + k, j, vec, [vec[0]], vec).encode(), wire.StateReply, run=run)
        wire.decode(report.encode(), wire.Report, run=run)
    wire_us = 1e6 * (time.process_time() - t0) / n
    return {"recording_us": recording, "wire_us": wire_us, "total_us": recording + wire_us,
            "max_events_per_s": 1e6 / (recording + wire_us)}


def measure_inprocess(ctx: Context, events: int, messages: int) -> dict[str, Any]:
    """The in-process floor over the repeats (no progress line: it takes well under a second)."""
    floors = [inprocess_floor(events, messages, ctx.tmp) for _ in range(ctx.repeat)]
    return {k: stat(f[k] for f in floors) for k in floors[0]}
