"""Runs with the agents on several hosts (network namespaces, `.netns`), measured: the hosts
section, run by ``benchmarks/hosts256.py`` (it needs root, so ``bench`` does not run it).

`hosts_run` is one run as ``run --launch none --listen`` makes it across hosts: the orchestrator
here, its embedded router listening on the namespaces' side of host 1's veth, and one
``python -m orchestrator host`` command per namespace starting that host's share of the agents
(contiguous ids). The host commands are all launched at once, right after the router is up (the
start-up storm: every agent of every host connects within the same second), and the run is timed
as `.startup` and `.runs` time theirs:

- ``ready_s``: from launching the host commands to every agent ready (`ZenohSwarm.start`
  returned: tokens seen, command queriers matched, Init answered by all), with its phases
  ``hosts_s`` (every host command's session up: interpreter, imports, connection),
  ``tokens_s`` (every agent's token seen) and ``init_s`` (the Init command);
- ``loop_s``: from ready to the end of the Finish command, over the events (each agent's sample
  at t = 0 and every trigger after it) and over the virtual time;
- the CPU time every process spent on the start-up (orchestrator with its router, host commands,
  launchers, agents) and its sum over ``ready_s``: the cores it kept busy (2 on 2 cores: the
  start-up is bound by CPU);
- memory per agent (PSS and RSS from /proc/PID/smaps_rollup), read once every agent is ready;
- the log's content digest (`content_digest`: topic, log time, publish time and payload of every
  message, as ``benchmarks/log_digests.py``), to hold against the in-process run's.
"""

from __future__ import annotations

import logging
import statistics
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..log.digest import content_digest
from .common import BenchError
from .netns import Net, ROOT, children
from .procfs import cpu_of, memory_kib

if TYPE_CHECKING:
    from ..design import Design
    from ..scenario import Scenario

#: What in a host command's output counts as a problem (start-up storm: there must be none).
PROBLEMS = ("error", "warning", "Traceback", "refused", "cannot")


def family(name: str, n: int | None = None, horizon: float | None = None) -> Scenario:
    """Built-in scenario ``name`` (ws256, regular256, ...) with its graph resized to ``n`` agents
    (same family, degree and seed; gains "auto" follow the new graph) and at ``horizon``."""
    import tomllib

    from ..scenario import _builtin_dir, load_scenario, scenario_from_dict
    from .runs import with_horizon

    data = tomllib.loads((_builtin_dir() / f"{name}.toml").read_text(encoding="utf-8"))
    if n is None or n == data["graph"].get("n"):
        sc = load_scenario(name)
    else:   # the graph of the file is never built: a 256-node random regular one takes seconds
        base = name.rstrip("0123456789") or name
        data["name"] = f"{base}{n}"
        data["graph"] = {**data["graph"], "n": n}
        sc = scenario_from_dict(data, source=f"bench:{base}{n}")
    return with_horizon(sc, horizon) if horizon is not None else sc


def split(n: int, k: int) -> list[tuple[int, int]]:
    """Agents 1..n in ``k`` contiguous ranges (first, last), as even as they come."""
    if not 1 <= k <= n:
        raise BenchError(f"{k} hosts for {n} agents: expected 1 <= hosts <= agents")
    bounds = [round(n * h / k) for h in range(k + 1)]
    return [(bounds[h] + 1, bounds[h + 1]) for h in range(k)]


def inprocess_run(sc: Scenario, dz: Design, rule: str, out: Path) -> dict[str, Any]:
    """The same scenario in-process: its digest and times (the reference of `hosts_run`)."""
    from .. import simulation

    marks: dict[str, float] = {}

    def on_start(_swarm: Any) -> None:
        marks["ready"] = time.perf_counter()

    t0 = time.perf_counter()
    res = simulation.run(sc, dz, rule, simulation.make_swarm("inprocess", sc.n_agents),
                         simulation.RunOptions(path=out, progress=False, on_start=on_start))
    loop = time.perf_counter() - marks["ready"]
    events = res.total_triggers + sc.n_agents
    return {"digest": content_digest(out), "events": events, "messages": res.total_messages,
            "wall_s": time.perf_counter() - t0, "loop_s": loop, "events_per_s": events / loop,
            "wall_per_virtual_s": loop / sc.horizon}


def hosts_run(sc: Scenario, dz: Design, rule: str, net: Net, n_hosts: int, out_dir: Path, *,
              timeout: float = 30.0, start_timeout: float = 120.0) -> dict[str, Any]:
    """One run of ``sc`` with its agents on the first ``n_hosts`` namespaces of ``net`` (see the
    module's docstring). Every process it starts is gone when it returns, also on error."""
    from .. import simulation
    from ..errors import RunError
    from ..swarm import ZenohSwarm

    if len(net.hosts) < n_hosts:
        raise BenchError(f"{n_hosts} hosts wanted, the net has {len(net.hosts)}")
    n = sc.n_agents
    endpoint = f"tcp/{net.router_ip}:{net.free_port()}"
    ranges = split(n, n_hosts)
    logs = [out_dir / f"host{h + 1}.log" for h in range(n_hosts)]
    procs: list[Any] = []
    marks: dict[str, Any] = {}
    agent_timeout = max(0.1, 0.7 * timeout)

    class HostsSwarm(ZenohSwarm):
        """The swarm of ``run --launch none --listen``, launching the host commands once its
        router is up, and noting when each phase of the start-up ended."""

        def _open(self) -> None:
            super()._open()
            marks["launch"] = time.perf_counter()
            marks["cpu0"] = time.process_time()
            for h, (lo, hi) in enumerate(ranges):
                procs.append(net.start(net.hosts[h], [
                    "-m", "orchestrator", "host", "--connect", endpoint, "--run", self.run_id,
                    "--agents", f"{lo}-{hi}", "--timeout", repr(agent_timeout),
                    "--start-timeout", repr(start_timeout)], logs[h], cwd=ROOT))
            threading.Thread(target=self._watch_hosts, daemon=True).start()

        def _watch_hosts(self) -> None:
            while "hosts" not in marks and "end" not in marks:
                d = self._hostdir
                if d is not None and d.present() >= n_hosts:
                    marks["hosts"] = time.perf_counter()
                time.sleep(0.005)

        def _match_queriers(self, ids, deadline) -> None:
            marks["tokens"] = time.perf_counter()
            super()._match_queriers(ids, deadline)

    def on_start(swarm: Any) -> None:
        marks["ready"] = time.perf_counter()
        launchers = [launcher for p in procs for launcher in children(p.pid)]
        agents = [a for launcher in launchers for a in children(launcher)]
        marks["memory"] = [memory_kib(a) for a in agents]
        marks["cpu"] = {"orchestrator": time.process_time() - marks["cpu0"],
                        "host_commands": cpu_of(p.pid for p in procs),
                        "launchers": cpu_of(launchers), "agents": cpu_of(agents)}
        close = swarm.close

        def timed_close() -> None:
            marks.setdefault("end", time.perf_counter())
            close()

        swarm.close = timed_close

    swarm = HostsSwarm(n, launcher="none", listen=endpoint, timeout=timeout, start_timeout=start_timeout)
    quiet = logging.getLogger("orchestrator.swarm.zenoh")
    level = quiet.level
    quiet.setLevel(logging.ERROR)   # the "start each agent with ..." hint of launch none
    path = out_dir / f"{sc.name}_{rule}_{n_hosts}hosts.mcap"
    try:
        try:
            res = simulation.run(sc, dz, rule, swarm, simulation.RunOptions(path=path, progress=False,
                                                                           on_start=on_start))
        except RunError as exc:   # with what the host commands said about it
            for p in procs:
                try:
                    p.wait(10)
                except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: killed below
                    pass
            said = [f"host {h + 1}: {ln}" for h, f in enumerate(logs) if f.exists()
                    for ln in f.read_text().splitlines() if any(w in ln for w in PROBLEMS)]
            raise BenchError(f"{exc}; the host commands said: {' | '.join(said[:12]) or 'nothing'}") from None
        codes = []
        for p in procs:
            try:
                codes.append(p.wait(30))
            except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: reported as None
                codes.append(None)
    finally:
        quiet.setLevel(level)
        marks.setdefault("end", time.perf_counter())
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    problems = [f"host {h + 1}: {ln}" for h, f in enumerate(logs) for ln in f.read_text().splitlines()
                if any(w in ln for w in PROBLEMS)]
    events = res.total_triggers + n
    loop = marks["end"] - marks["ready"]
    pss = [m[0] for m in marks["memory"] if m[0] is not None]
    rss = [m[1] for m in marks["memory"] if m[1] is not None]

    def mib(vals: list[int]) -> dict[str, float | None]:
        return {"median": statistics.median(vals) / 1024 if vals else None,
                "max": max(vals) / 1024 if vals else None}

    t0 = marks["launch"]
    return {"n": n, "hosts": n_hosts, "ranges": ranges, "endpoint": endpoint,
            "ready_s": marks["ready"] - t0,
            "hosts_s": marks["hosts"] - t0 if "hosts" in marks else None,
            "tokens_s": marks["tokens"] - t0, "init_s": marks["ready"] - marks["tokens"],
            "loop_s": loop, "wall_s": res.wall_time_s, "events": events, "messages": res.total_messages,
            "events_per_s": events / loop, "wall_per_virtual_s": loop / sc.horizon,
            "startup_cpu_s": marks["cpu"],
            "startup_cores": (None if None in marks["cpu"].values() else
                              sum(marks["cpu"].values()) / (marks["ready"] - t0)),
            "agents_measured": len(marks["memory"]), "pss_mib": mib(pss), "rss_mib": mib(rss),
            "host_codes": codes, "problems": problems, "digest": content_digest(path)}
