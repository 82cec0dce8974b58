"""Section (f), ``event_steps``: where the wall time of one ST event over Zenoh goes, step by step.

The paper scenario once more under ST over Zenoh with `agent.trace` marks in every process (one
``perf_counter_ns`` clock for all processes of the machine), cut by
`orchestrator.timeline.breakdown` into the chain of a one-agent instant, from the grant leaving
the orchestrator to the next grant: each step's median, split into transport (Zenoh carrying
bytes between processes) and Python (in our processes). Beside the reference of section (a) and
the CPU floor of section (b), it says what bounds the cost per event.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .common import Context, stat
from .runs import timed_run, us_per_event

if TYPE_CHECKING:
    from ..design import Design
    from ..scenario import Scenario

#: Figures of a traced run, besides its steps, reported as median [min-max] over the repeats.
FIGURES = ("transport_us", "python_us", "serve_us", "total_median_us", "us_per_event")


def traced_run(sc: Scenario, dz: Design, out_dir: str | Path) -> dict[str, Any]:
    """One ST run over Zenoh with `agent.trace` marks in every process, cut into the steps of an
    event by `orchestrator.timeline.breakdown`."""
    from agent import trace

    from .. import timeline

    tdir = Path(tempfile.mkdtemp(prefix="trace-", dir=out_dir))
    old = os.environ.get(trace.ENV)
    os.environ[trace.ENV] = str(tdir)  # the agents inherit it through the launcher
    trace.configure(str(tdir))
    try:
        run = timed_run(sc, dz, "st", "zenoh", out_dir, sequential=True)  # one instant at a time: chains
    finally:
        trace.configure(old)
        if old is None:
            os.environ.pop(trace.ENV, None)
        else:
            os.environ[trace.ENV] = old
    out = timeline.breakdown(tdir)
    out["us_per_event"] = us_per_event(run)
    return out


def measure(ctx: Context, reference_us: float) -> dict[str, Any]:
    """Section (f) over the repeats, with section (a)'s reference beside it."""
    from ..scenario import load_scenario

    H = ctx.cfg["paper_horizon_s"]
    paper, dz = load_scenario("paper", horizon=H), ctx.paper_design()
    traces = ctx.repeated(f"[f] paper ST over Zenoh, traced, horizon {H:g} s",
                          lambda: traced_run(paper, dz, ctx.tmp))
    return {
        "scenario": "paper", "horizon_s": H, "instants": traces[0]["instants"],
        "steps": [{"step": st["step"], "kind": st["kind"],
                   "median_us": stat(t["steps"][k]["median_us"] for t in traces)}
                  for k, st in enumerate(traces[0]["steps"])],
        **{key: stat(t[key] for t in traces) for key in FIGURES},
        "reference_us": reference_us,
    }
