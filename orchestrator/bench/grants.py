"""Section (g), ``grants``: sequential against conservative parallel grants, in the same run.

For the paper scenario over Zenoh (horizon of section (b)) and ring64 over Zenoh (a short
horizon: its first instants crowd), each repeat runs the sequential order and the parallel
rounds back to back, so that a noisy machine loads both alike; per pair it reports the events per
round, the wall cost per event of each order and the speed-up (events/s parallel over
sequential). The CPU floor of the parallel runs (CPU time of every process per event, over the
cores) says how close a run comes to what the machine's cores allow.

The parallelism the conservative rule leaves is a property of the run, not of the machine:
``events_per_round`` is the events over the rounds of `orchestrator.sim.conservative_rounds`
(barrier rounds, computed from the run's event instants). The projection to k cores is a model,
said as one: events run ``events_per_round`` at a time, each taking the wall time of a sequential
event (measured here), unless the CPU per event (measured in the parallel runs) over k cores is
more; wall per event(k) = max(sequential per event / events per round, CPU per event / k). It
assumes the CPU per event stays as measured and the transport does not saturate.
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


def barrier_rounds(sc: Any, dz: Any, tmp: Any) -> int:
    """`conservative_rounds` of the scenario's run (in-process: the same events)."""
    from agent.records import EventRecord

    from .. import simulation
    from ..sim import conservative_rounds
    from ..log import Log

    path = tmp / f"{sc.name}_rounds.mcap"
    simulation.run(sc, dz, "st", simulation.make_swarm("inprocess", sc.n_agents),
                   simulation.RunOptions(path=path, progress=False))
    instants: dict[int, list[int]] = {i: [] for i in range(1, sc.n_agents + 1)}
    for r in Log(path).typed_records():
        if type(r) is EventRecord:
            instants[r.agent].append(r.t_ns)
    path.unlink()
    adj = {i: tuple(j for j, _ in sc.graph.neighbours(i)) for i in instants}
    return conservative_rounds({i: sorted(ts) for i, ts in instants.items()}, adj)


def figures(pairs: list[tuple[dict[str, Any], dict[str, Any]]], ncpu: int,
            rounds: int) -> dict[str, Any]:
    """The figures of (sequential, parallel) run pairs of one scenario whose events need
    ``rounds`` conservative rounds."""
    seq0, par0 = pairs[0]
    per_round = par0["events"] / rounds
    out: dict[str, Any] = {
        "events": par0["events"], "rounds": {"sequential": seq0["rounds"], "parallel": par0["rounds"],
                                             "conservative": rounds},
        "events_per_round": per_round,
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
    seq_event = statistics.median(1e6 * p[0]["loop_s"] / p[0]["events"] for p in pairs)
    cpu_event = statistics.median(p[1]["cpu_us_per_event"]["total"] for p in pairs)
    out["projection"] = {
        "sequential_us_per_event": seq_event, "cpu_us_per_event": cpu_event,
        "us_per_event": {str(k): max(seq_event / per_round, cpu_event / k) for k in PROJECTED_CORES}}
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
    dp, dr = ctx.paper_design(), design(ring)
    out["paper"] = {"horizon_s": H, **figures(
        _pairs(ctx, f"[g] paper ST over Zenoh, sequential then parallel, horizon {H:g} s", paper, dp),
        ncpu, barrier_rounds(paper, dp, ctx.tmp))}
    out["ring64"] = {"horizon_s": Hr, **figures(
        _pairs(ctx, f"[g] ring64 ST over Zenoh, sequential then parallel, horizon {Hr:g} s", ring, dr),
        ncpu, barrier_rounds(ring, dr, ctx.tmp))}
    return out
