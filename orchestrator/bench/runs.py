"""Measured simulation runs, the unit every section after (a) is made of.

:func:`timed_run` runs one scenario through `orchestrator.simulation.run` and separates its
*loop* time (from the agents ready to the end of the Finish command) from the total wall time,
so that start-up and shut-down are not charged to the events; it also reads the CPU time every
process of the run spent in the loop. Events are samples: every agent's sample at t = 0 and
every triggering event after it (each is one grant and one query per neighbour).
:func:`rates` turns repeated runs of one configuration into the figures the sections report,
and :func:`ring_scenario` makes the ring family that start-up and scale run at any N.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .common import stat_if_known, stat_of
from .procfs import cpu_of, us_per

if TYPE_CHECKING:
    from ..design import Design
    from ..scenario import Scenario

#: The processes a run's CPU time is split into.
CPU_PARTS = ("orchestrator", "agents")


# --------------------------------------------------------------------------- scenarios
def ring_scenario(n: int, horizon: float | None = None) -> Scenario:
    """The ring family of size ``n``: the built-in ``ring<n>`` when there is one (ring32, ring64,
    ring128), else ring32's scenario on an n-ring with beta = min(1.1, 1.9 lambda_2) so that
    beta < 2 lambda_2 holds. ``horizon``: also sets the monitoring and record periods to fit it."""
    from .. import graphs
    from ..scenario import builtin_scenarios, load_scenario, scenario_from_dict

    name = f"ring{n}"
    if name in builtin_scenarios():
        sc = load_scenario(name)
    else:
        data = load_scenario("ring32").to_dict()
        lam2 = graphs.ring(n).lambda_2
        data["name"] = name
        data["description"] = f"{n} paper agents on a ring (bench family), circular formation"
        data["graph"] = {"family": "ring", "n": n}
        data["control"]["beta"] = float(f"{min(1.1, 1.9 * lam2):.4g}")
        data.pop("initial", None)
        data["initial"] = {"seed": 0}
        sc = scenario_from_dict(data, source=f"bench:{name}")
    if horizon is not None:
        sc = with_horizon(sc, horizon)
    return sc


def with_horizon(sc: Scenario, horizon: float) -> Scenario:
    """``sc`` at another horizon, its monitoring and record periods at most a tenth of it."""
    return sc.with_overrides(horizon=horizon, monitor_period=min(sc.monitor_period, horizon / 10),
                             record_period=min(sc.record_period, horizon / 10))


# --------------------------------------------------------------------------- measured runs
def _cpu_now(swarm: Any) -> dict[str, float | None]:
    """CPU seconds so far of the orchestrator (with its embedded router) and of all agents."""
    return {"orchestrator": time.process_time(),
            "agents": cpu_of(p.pid for p in getattr(swarm, "procs", {}).values())}


def timed_run(sc: Scenario, dz: Design, rule: str, transport: str, out_dir: str | Path,
              sequential: bool = False) -> dict[str, Any]:
    """One simulation run, with its loop time (agents ready .. Finish answered) apart from the
    total wall time (which includes start-up and shut-down), and the CPU time every process of
    the run spent in the loop (None where /proc is not there). ``sequential``: grant one instant
    at a time instead of in parallel rounds; ``rounds`` says how many rounds the grants took."""
    from .. import simulation

    marks: dict[str, Any] = {}

    def on_start(swarm: Any) -> None:
        marks["ready"] = time.perf_counter()
        marks["cpu0"] = _cpu_now(swarm)
        close = swarm.close

        def timed_close() -> None:
            if "end" not in marks:
                marks["end"] = time.perf_counter()
                marks["cpu1"] = _cpu_now(swarm)
            close()

        swarm.close = timed_close  # type: ignore[method-assign]

    path = Path(out_dir) / f"{sc.name}_{rule}_{transport}.mcap"
    res = simulation.run(sc, dz, rule, simulation.make_swarm(transport, sc.n_agents),
                         simulation.RunOptions(path=path, progress=False, on_start=on_start,
                                               sequential=sequential))
    path.unlink(missing_ok=True)
    loop = marks["end"] - marks["ready"]
    events = res.total_triggers + sc.n_agents
    cpu: dict[str, float | None] = {
        part: us_per(marks["cpu0"][part], marks["cpu1"][part], events) for part in CPU_PARTS}
    cpu["total"] = None if None in cpu.values() else sum(cpu.values())  # type: ignore[arg-type]
    return {"wall_s": res.wall_time_s, "loop_s": loop, "events": events,
            "triggers": res.total_triggers, "messages": res.total_messages, "cpu_us_per_event": cpu,
            "rounds": (res.grants or {}).get("rounds")}


def us_per_event(run: dict[str, Any]) -> float:
    """The wall cost of one event of a run: its loop time over its events, in us."""
    return 1e6 * run["loop_s"] / run["events"]


def rates(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Figures of repeated runs of one configuration."""
    r0 = runs[0]
    return {
        "events": r0["events"], "triggers": r0["triggers"], "messages": r0["messages"],
        "rounds": r0.get("rounds"),
        "wall_s": stat_of(runs, lambda r: r["wall_s"]),
        "loop_s": stat_of(runs, lambda r: r["loop_s"]),
        "events_per_s": stat_of(runs, lambda r: r["events"] / r["loop_s"]),
        "messages_per_s": stat_of(runs, lambda r: r["messages"] / r["loop_s"]),
        "us_per_event": stat_of(runs, us_per_event),
        "cpu_us_per_event": {part: stat_if_known([r["cpu_us_per_event"][part] for r in runs])
                             for part in (*CPU_PARTS, "total")},
    }
