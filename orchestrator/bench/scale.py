"""Section (e), ``scale``: how the ST wall time grows with the number of agents N.

The ring families (`orchestrator.bench.runs.ring_scenario`: ring8, ring16 generated from ring32;
the built-in ring32, ring64 and ring128, a ring with chords) at a short horizon, where the
observer transient makes the events crowd, over Zenoh (up to the largest ``--sizes``, N = 128 only
with ``--full``) and in-process: wall time and cost per event against N. Beside it,
``scale.events`` (from section (b)) says how the time grows with the number of events: together
they tell whether the wall time grows with the events or with N as such.
"""

from __future__ import annotations

from typing import Any

from .common import Context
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
