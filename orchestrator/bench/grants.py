"""Section (g), ``grants``: sequential against conservative parallel grants, in the same run.

For the paper scenario over Zenoh (horizon of section (b)) and ring64 over Zenoh (a short
horizon: its first instants crowd), each repeat runs the sequential order and the parallel
rounds back to back, so that a noisy machine loads both alike; per pair it reports the events per
round, the wall cost per event of each order and the speed-up (events/s parallel over
sequential). The CPU floor of the parallel runs (CPU time of every process per event, over the
cores) says how close a run comes to what the machine's cores allow.

The projection to k cores is a model, said as one: a round costs the larger of its chain of
hand-offs (the wall time of a sequential round, one instant, measured here) and the CPU time of
its events spread over k cores (measured per parallel round here); wall per event(k) =
max(sequential round, CPU per parallel round / k) / events per parallel round. It assumes the
CPU per event stays as measured and the transport does not saturate.
"""

from __future__ import annotations

import os
import statistics
from typing import Any

from .common import Context, stat, stat_of
from .runs import ring_scenario, timed_run

#: Core counts the projection is made for.
PROJECTED_CORES = (1, 2, 4, 8, 16)


def _pairs(ctx: Context, label: str, sc: Any, dz: Any) -> list[tuple[dict, dict]]:
    return ctx.repeated(label, lambda: (timed_run(sc, dz, "st", "zenoh", ctx.tmp, sequential=True),
                                        timed_run(sc, dz, "st", "zenoh", ctx.tmp)))


def figures(pairs: list[tuple[dict[str, Any], dict[str, Any]]], ncpu: int) -> dict[str, Any]:
    """The figures of (sequential, parallel) run pairs of one scenario."""
    seq0, par0 = pairs[0]
    out: dict[str, Any] = {
        "events": par0["events"], "rounds": {"sequential": seq0["rounds"], "parallel": par0["rounds"]},
        "events_per_round": par0["events"] / par0["rounds"],
        "us_per_event": {"sequential": stat_of(pairs, lambda p: 1e6 * p[0]["loop_s"] / p[0]["events"]),
                         "parallel": stat_of(pairs, lambda p: 1e6 * p[1]["loop_s"] / p[1]["events"])},
        "speedup": stat_of(pairs, lambda p: p[0]["loop_s"] / p[1]["loop_s"]),
    }
    if any(p[1]["cpu_us_per_event"]["total"] is None for p in pairs):
        return out
    floor = [p[1]["cpu_us_per_event"]["total"] / ncpu for p in pairs]
    out["cpu_floor_us"] = stat(floor)
    out["ratio_to_cpu_floor"] = stat(1e6 * p[1]["loop_s"] / p[1]["events"] / f
                                     for p, f in zip(pairs, floor))
    seq_round = statistics.median(1e6 * p[0]["loop_s"] / p[0]["rounds"] for p in pairs)
    cpu_round = statistics.median(p[1]["cpu_us_per_event"]["total"] * p[1]["events"] / p[1]["rounds"]
                                  for p in pairs)
    per_round = par0["events"] / par0["rounds"]
    out["projection"] = {
        "sequential_round_us": seq_round, "cpu_per_parallel_round_us": cpu_round,
        "us_per_event": {str(k): max(seq_round, cpu_round / k) / per_round for k in PROJECTED_CORES}}
    return out


def measure(ctx: Context) -> dict[str, Any]:
    """Section (g): paper and ring64 over Zenoh, sequential and parallel in the same repeats."""
    from ..design import design
    from ..scenario import load_scenario

    ncpu = os.cpu_count() or 1
    H, Hr = ctx.cfg["paper_horizon_s"], ctx.cfg["grants_ring_horizon_s"]
    paper = load_scenario("paper", horizon=H)
    ring = ring_scenario(64, Hr)
    out: dict[str, Any] = {"cpus": ncpu}
    out["paper"] = {"horizon_s": H, **figures(
        _pairs(ctx, f"[g] paper ST over Zenoh, sequential then parallel, horizon {H:g} s", paper,
               ctx.paper_design()), ncpu)}
    out["ring64"] = {"horizon_s": Hr, **figures(
        _pairs(ctx, f"[g] ring64 ST over Zenoh, sequential then parallel, horizon {Hr:g} s", ring,
               design(ring)), ncpu)}
    return out
