"""Section (e), ``scale``: how the ST wall time grows with the number of agents N.

The ring families (`orchestrator.bench.runs.ring_scenario`: ring8, ring16 generated from ring32;
the built-in ring32, ring64 and ring128, a ring with chords) at a short horizon, where the
observer transient makes the events crowd, over Zenoh (up to the largest ``--sizes``, N = 128 only
with ``--full``) and in-process: wall time and cost per event against N. Beside it,
``scale.events`` (from section (b)) says how the time grows with the number of events: together
they tell whether the wall time grows with the events or with N as such.

``bench --against-n SIZES`` (:func:`against_n`, instead of the sections) runs a family of constant
degree, random 6-regular graphs of regular256's agents (:func:`regular_scenario`), in-process at
each N: a cost per event that grows with N there is the simulator's, not the graph's.
"""

from __future__ import annotations

from typing import Any

from .common import Context, stat_of
from .runs import rates, ring_scenario, timed_run


def measure(ctx: Context, against_events: dict[str, Any]) -> dict[str, Any]:
    """Section (e), with section (b)'s ``scale.events`` figures."""
    Hs = ctx.cfg["scale_horizon_s"]
    rows = []
    for transport, sizes in (("zenoh", ctx.cfg["scale_zenoh_sizes"]),
                             ("inprocess", ctx.cfg["scale_inprocess_sizes"])):
        for n in sizes:
            sc = ring_scenario(n, Hs)
            dz = ctx.ring(n)[1]
            runs = ctx.repeated(f"[e] {sc.name} ST over {transport}, horizon {Hs:g} s",
                                lambda: timed_run(sc, dz, "st", transport, ctx.tmp))
            rows.append({"n": n, "scenario": sc.name, "transport": transport,
                         "graph": sc.graph.family, "edges": len(sc.graph.edges), **rates(runs)})
    return {"rule": "st", "horizon_s": Hs, "rows": rows, "events": against_events}


# --------------------------------------------------------------------------- against N, in-process
#: The family of ``bench --against-n``: regular256's scenario (paper agents, circular formation,
#: gains "auto") on a random 6-regular graph of N agents (graph.seed 0): every agent has degree
#: 6 at every N, so a cost per event that grows with N is the simulator's, not the graph's.
AGAINST_N_GRAPH = {"family": "random_regular", "d": 6, "seed": 0}
#: Virtual seconds per run of ``bench --against-n`` (the observer transient: events crowd).
AGAINST_N_HORIZON_S = 2e-3


def regular_scenario(n: int, horizon: float) -> Any:
    """regular256's scenario on a random 6-regular graph of ``n`` agents, at ``horizon``."""
    from ..scenario import load_scenario, scenario_from_dict

    data = load_scenario("regular256").to_dict()
    data["name"] = f"regular{n}"
    data["description"] = f"random 6-regular graph of {n} paper agents (bench family)"
    data["graph"] = {**AGAINST_N_GRAPH, "n": n}
    data["initial"] = {"seed": 0}
    data["control"].update(beta="auto", gamma="auto")
    data["run"]["horizon"] = horizon
    return scenario_from_dict(data, source=f"bench:regular{n}")


def against_n(sizes: list[int], rules: list[str], horizon: float = AGAINST_N_HORIZON_S,
              repeat: int = 1, say: Any = None) -> dict[str, Any]:
    """``bench --against-n``: per N and rule, in-process runs of `regular_scenario`: events, wall
    time per virtual second and events per second of the loop (agents ready .. finished),
    the CPU time per event, and the peak RSS of this process after the run (ru_maxrss, which
    only grows) beside the estimate of `orchestrator.capacity`."""
    import resource
    import tempfile
    from pathlib import Path

    from ..capacity import estimate_memory
    from ..design import design

    say = say or (lambda msg: None)
    rows = []
    with tempfile.TemporaryDirectory(prefix="cosim-bench-n-") as tmp:
        for n in sizes:
            sc = regular_scenario(n, horizon)
            dz = design(sc)
            for rule in rules:
                runs = []
                for k in range(repeat):
                    say(f"[against N] regular{n} {rule}, horizon {horizon:g} s ({k + 1}/{repeat})")
                    runs.append(timed_run(sc, dz, rule, "inprocess", tmp))
                r = rates(runs)
                rows.append({
                    "n": n, "rule": rule, "edges": len(sc.graph.edges), **r,
                    "wall_per_virtual_s": stat_of(runs, lambda x: x["loop_s"] / horizon),
                    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                    "estimate_mb": estimate_memory(n, "inprocess").total_mb,
                })
                Path(tmp, f"{sc.name}_{rule}_inprocess.mcap").unlink(missing_ok=True)
    return {"horizon_s": horizon, "family": "random 6-regular (regular256's agents)", "rows": rows}


def format_against_n(res: dict[str, Any]) -> str:
    """The table of `against_n`: medians [min-max] over the repeats."""
    from .report import _fmt, _table

    rows = [[str(r["n"]), r["rule"], str(r["events"]), str(r["messages"]), _fmt(r["loop_s"]),
             _fmt(r["wall_per_virtual_s"]), _fmt(r["events_per_s"]), _fmt(r["us_per_event"]),
             _fmt(r["cpu_us_per_event"]["orchestrator"]),
             f"{r['peak_rss_mb']:.0f} / {r['estimate_mb']:.0f}"]
            for r in res["rows"]]
    return (f"against N, in-process: {res['family']}, horizon {res['horizon_s']:g} s\n"
            + _table(["N", "rule", "events", "messages", "loop s", "wall s/virtual s", "events/s",
                      "us/event", "CPU us/event", "peak RSS / estimate MB"], rows))
