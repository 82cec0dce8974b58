"""``python -m orchestrator bench``: what the co-simulation costs on this machine, against what the
transport itself costs, in one run and side by side (issue 6).

Sections (each figure repeated ``repeat`` times, reported as median and spread min-max):

- ``zenoh``: raw Zenoh latencies with the project's JSON5 configs (`agent.zenoh_config`), an
  embedded router in this process and small echo client processes (`_echo_main`) that reply at
  once: the *grant* round trip (the router session, as the orchestrator, -> a client -> back),
  the client round trip (client -> router -> client) and the 3-neighbour fan-out (one client, 3
  gets at once to 3 echo processes, until all replied), measured from a probe client process
  (`_probe_main`) as an agent issues its neighbour queries. ``reference_us`` = grant round trip +
  fan-out: the transport cost of one ST event.
- ``paper_st``: the paper scenario under ST over Zenoh and in-process: wall time, events/s,
  messages/s, the wall cost per event and its ratio to ``reference_us`` (over Zenoh), and what
  Zenoh adds per event over the same events computed in-process.
  ``inprocess_floor``: the MCAP records and msgpack messages of the same events made alone,
  without the model: the most events/s the in-process transport could reach.
- ``startup``: time until N agents are ready (`ZenohSwarm.start` including the Init command)
  with the fork launcher for every N, and fresh interpreters (``exec``) for the smallest N as the
  reference; memory per agent (PSS from ``/proc/<pid>/smaps_rollup``, RSS when unavailable).
- ``et``: the ET baseline's cost per monitoring check (every agent publishes and evaluates).
- ``scale``: ST wall time against N (ring families, a short horizon), and against the number
  of events (the paper scenario at the horizon and a tenth of it: (time ratio) / (event ratio)
  is 1 when the cost is linear in events).
- ``event_steps``: one traced ST run over Zenoh (`agent.trace`, `orchestrator.timeline`): the
  median wall time of each step of an event, from the grant leaving the orchestrator to the next
  grant, split into transport (Zenoh between processes) and Python (in our processes). With
  ``paper_st.zenoh.cpu_floor_us`` (all processes' CPU per event over the CPUs: no schedule runs
  an event faster) it says what bounds the cost per event.
- ``targets``: the figures of issue 6 against their targets.

Events are samples: every agent's sample at t = 0 and every triggering event after it (each is
one grant and one query per neighbour). The cost per event is the *loop* time (from the agents
ready to the end of the Finish command) over the events, so start-up and shut-down are not
charged to the events; the total wall time is reported too.

Everything runs on 127.0.0.1; every process started here is stopped before returning, also on
error. Logs go to a temporary directory that is removed at the end.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

#: Issue 6 targets.
TARGET_READY_S = {32: 1.5, 64: 3.0}
TARGET_ST_RATIO = 1.3
TARGET_INPROCESS_EVENTS_PER_S = 20_000.0

#: Bytes of each echo query payload (an ST state query and its reply are ~100-200 bytes).
PAYLOAD_BYTES = 160


class BenchError(RuntimeError):
    """A benchmark step could not be carried out (a helper process failed, timed out, ...)."""


# --------------------------------------------------------------------------- settings
def settings(*, repeat: int = 1, quick: bool = False, sizes: list[int] | None = None,
             full: bool = False, samples: int | None = None) -> dict:
    """Every knob of a bench run (what ``--quick`` changes is here, in one place)."""
    if repeat < 1:
        raise ValueError(f"repeat = {repeat!r}: expected an integer >= 1")
    if sizes is None:
        sizes = [8, 16] if quick else [8, 32, 64]
    sizes = sorted(set(int(n) for n in sizes))
    if not sizes or sizes[0] < 3:
        raise ValueError(f"sizes = {sizes!r}: expected agent counts >= 3")
    scale_inprocess = list(sizes)
    if not quick and 128 not in scale_inprocess:
        scale_inprocess.append(128)
    scale_zenoh = [n for n in scale_inprocess if n <= max(sizes) or full]
    return {
        "repeat": int(repeat), "quick": bool(quick), "full": bool(full), "sizes": sizes,
        "samples": int(samples) if samples else (100 if quick else 500),
        "warmup": 10 if quick else 50,
        "payload_bytes": PAYLOAD_BYTES,
        "paper_horizon_s": 0.01 if quick else 0.2,
        "paper_short_horizon_s": 0.001 if quick else 0.02,
        "et_horizon_s": 0.005 if quick else 0.02,
        "scale_horizon_s": 5e-5 if quick else 2e-5,
        "scale_zenoh_sizes": scale_zenoh,
        "scale_inprocess_sizes": scale_inprocess,
        "exec_reference_size": sizes[0],
    }


# --------------------------------------------------------------------------- statistics
def stat(values: list[float]) -> dict:
    """Median and spread (min-max) of one figure over the repeats."""
    vals = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "n": len(vals)}


def _quantile(sorted_vals: list[float], q: float) -> float:
    k = (len(sorted_vals) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return sorted_vals[lo] + (sorted_vals[hi] - sorted_vals[lo]) * (k - lo)


def _summary_us(samples_ns: list[int]) -> dict:
    """Median and p10/p90 of one series of latency samples, in us."""
    s = sorted(x / 1000.0 for x in samples_ns)
    return {"median": statistics.median(s), "p10": _quantile(s, 0.1), "p90": _quantile(s, 0.9),
            "samples": len(s)}


def _progress(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- helper processes
def _echo_main(endpoint: str, key: str, token: str) -> int:
    """An echo client: replies to every query on ``key`` with its payload, at once (in the
    callback); declares ``token`` last, then lives until its stdin closes."""
    import zenoh

    from agent import zenoh_config

    def on_query(query) -> None:
        with query:
            query.reply(query.key_expr, query.payload.to_bytes() if query.payload is not None else b"")

    with zenoh.open(zenoh_config.load("agent", connect=endpoint)) as session:
        q = session.declare_queryable(key, on_query)
        tok = session.liveliness().declare_token(token)
        try:
            sys.stdin.read()            # until the bench closes the pipe (or dies)
        finally:
            tok.undeclare()
            q.undeclare()
    return 0


def _probe_main(endpoint: str, keys_csv: str, samples: int, warmup: int, nbytes: int) -> int:
    """A probe client (as an agent): the client round trip to the first key, then the fan-out to
    all keys at once, as `agent.process.ZenohNet.query` issues its neighbour queries. Prints one
    JSON line of samples in ns."""
    import zenoh

    from agent import zenoh_config

    keys = keys_csv.split(",")
    payload = bytes(nbytes)
    out: dict[str, list[int]] = {"client_rtt_ns": [], "fanout_ns": []}
    with zenoh.open(zenoh_config.load("agent", connect=endpoint)) as session:
        def one(target: list[str]) -> int:
            t0 = time.perf_counter_ns()
            pending = [session.get(k, payload=payload, timeout=5.0) for k in target]
            for k, handler in zip(target, pending):
                got = False
                for reply in handler:
                    if reply.ok is not None:
                        got = True
                if not got:
                    raise BenchError(f"no reply from {k}")
            return time.perf_counter_ns() - t0

        for name, target in (("client_rtt_ns", keys[:1]), ("fanout_ns", keys)):
            if name == "fanout_ns":  # the bench reads every process's CPU time around this phase
                print("fanout", flush=True)
                sys.stdin.readline()
            for _ in range(warmup):
                one(target)
            out[name] = [one(target) for _ in range(samples)]
        print("fanout-done", flush=True)
    print(json.dumps(out), flush=True)
    return 0


def _helper(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "orchestrator.bench", *args], env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _stop(procs: list[subprocess.Popen]) -> None:
    """Close each helper's stdin (it exits), then terminate and kill what is left, by pid."""
    for p in procs:
        try:
            if p.stdin is not None:
                p.stdin.close()
        except OSError:
            pass
    deadline = time.monotonic() + 3.0
    for p in procs:
        try:
            p.wait(max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.terminate()
            try:
                p.wait(1.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if p.stdout is not None:
            p.stdout.close()


def zenoh_latency(samples: int, warmup: int, nbytes: int = PAYLOAD_BYTES,
                  timeout: float = 30.0) -> dict:
    """One measurement of the raw Zenoh latencies (see the module docstring). In us."""
    import queue

    import zenoh

    from agent import zenoh_config

    from .swarm import free_port, new_run_id

    run = new_run_id()
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    procs: list[subprocess.Popen] = []
    session = None
    declared: list = []
    try:
        endpoint = None
        for _ in range(5):
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            try:
                session = zenoh.open(zenoh_config.load("router", listen=endpoint))
                break
            except zenoh.ZError:
                session = None
        if session is None:
            raise BenchError("cannot open the embedded Zenoh router on 127.0.0.1")
        keys = [f"cosim/bench-{run}/echo/{k}" for k in range(1, 4)]
        alive: set[str] = set()
        cond = threading.Condition()

        def on_alive(sample) -> None:
            with cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    alive.add(str(sample.key_expr))
                cond.notify_all()

        declared.append(session.liveliness().declare_subscriber(
            f"cosim/bench-{run}/alive/*", on_alive, history=True))
        tokens = [f"cosim/bench-{run}/alive/{k}" for k in range(1, 4)]
        for key, tok in zip(keys, tokens):
            procs.append(_helper(["--echo", endpoint, key, tok], env))
        deadline = time.monotonic() + timeout
        with cond:
            while not set(tokens) <= alive:
                for p in procs:
                    if p.poll() is not None:
                        raise BenchError(f"an echo process (pid {p.pid}) exited with code {p.returncode}")
                if time.monotonic() > deadline:
                    raise BenchError(f"echo processes not ready within {timeout} s")
                cond.wait(0.1)

        # grant round trip from the router session (the orchestrator's place): raw, with the
        # default FIFO handler, and as ZenohSwarm.command issues it (callback into a queue)
        payload = bytes(nbytes)

        def grant_fifo() -> int:
            t0 = time.perf_counter_ns()
            ok = False
            for reply in session.get(keys[0], payload=payload, timeout=5.0):
                ok = ok or reply.ok is not None
            if not ok:
                raise BenchError(f"no reply from the echo process on {keys[0]}")
            return time.perf_counter_ns() - t0

        def grant_callback() -> int:
            events: queue.SimpleQueue = queue.SimpleQueue()
            t0 = time.perf_counter_ns()
            session.get(keys[0], zenoh.handlers.Callback(
                lambda r: events.put(r.ok is not None), drop=lambda: events.put(None), indirect=False),
                payload=payload, timeout=5.0)
            ok = False
            while True:
                got = events.get(timeout=10.0)
                if got is None:
                    break
                ok = ok or got
            if not ok:
                raise BenchError(f"no reply from the echo process on {keys[0]}")
            return time.perf_counter_ns() - t0

        def cpu_all() -> float | None:  # this process (the router) and every helper
            helpers = [_cpu_s(p.pid) for p in procs]
            return None if None in helpers else time.process_time() + sum(helpers)  # type: ignore[arg-type]

        series: dict[str, list[int]] = {}
        cpu: dict[str, float | None] = {}
        for name, fn in (("grant", grant_fifo), ("grant_callback", grant_callback)):
            for _ in range(warmup):
                fn()
            c0 = cpu_all()
            series[name] = [fn() for _ in range(samples)]
            c1 = cpu_all()
            cpu[name] = None if c0 is None or c1 is None else 1e6 * (c1 - c0) / samples

        probe = _helper(["--probe", endpoint, ",".join(keys), str(samples), str(warmup), str(nbytes)], env)
        procs.append(probe)
        for expected in ("fanout", "fanout-done"):
            line = _read_line(probe, timeout)
            if line.strip() != expected:
                raise BenchError(f"the probe process printed {line!r}; expected {expected!r}")
            if expected == "fanout":
                c0 = cpu_all()
                assert probe.stdin is not None
                probe.stdin.write("go\n")
                probe.stdin.flush()
        c1 = cpu_all()
        cpu["fanout3"] = None if c0 is None or c1 is None else 1e6 * (c1 - c0) / (samples + warmup)
        line = _read_line(probe, timeout)
        try:
            data = json.loads(line)
        except ValueError:
            raise BenchError(f"the probe process printed {line!r}; expected its JSON samples") from None
        g, c, f = _summary_us(series["grant"]), _summary_us(data["client_rtt_ns"]), _summary_us(data["fanout_ns"])
        return {"grant_rtt_us": g, "grant_rtt_callback_us": _summary_us(series["grant_callback"]),
                "client_rtt_us": c, "fanout3_us": f,
                "reference_us": g["median"] + f["median"],
                "reference_client_us": c["median"] + f["median"],
                # CPU time of all processes (router included) per grant and per fan-out
                "cpu_us": {"grant": cpu["grant"], "fanout3": cpu["fanout3"],
                           "reference": None if cpu["grant"] is None or cpu["fanout3"] is None
                           else cpu["grant"] + cpu["fanout3"]}}
    finally:
        _stop(procs)
        for d in reversed(declared):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        if session is not None:
            session.close()


def _read_line(p: subprocess.Popen, timeout: float) -> str:
    """The first line of a helper's stdout, within ``timeout`` s."""
    box: list[str] = []
    t = threading.Thread(target=lambda: box.append(p.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    t.start()
    t.join(timeout)
    if not box or not box[0]:
        rc = p.poll()
        raise BenchError(f"the probe process (pid {p.pid}) gave no result within {timeout} s"
                         + (f" (exit code {rc})" if rc is not None else ""))
    return box[0]


# --------------------------------------------------------------------------- scenarios
def ring_scenario(n: int, horizon: float | None = None):
    """The ring family of size ``n``: the built-in ``ring<n>`` when there is one (ring32, ring64,
    ring128), else ring32's scenario on an n-ring with beta = min(1.1, 1.9 lambda_2) so that
    beta < 2 lambda_2 holds. ``horizon``: also sets the monitoring and record periods to fit it."""
    from . import graphs
    from .scenario import builtin_scenarios, load_scenario, scenario_from_dict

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
        sc = _with_horizon(sc, horizon)
    return sc


def _with_horizon(sc, horizon: float):
    return sc.with_overrides(horizon=horizon, monitor_period=min(sc.monitor_period, horizon / 10),
                             record_period=min(sc.record_period, horizon / 10))


# --------------------------------------------------------------------------- measured runs
def timed_run(sc, dz, rule: str, transport: str, out_dir: str | Path) -> dict:
    """One simulation run, with its loop time (agents ready .. Finish answered) apart from the
    total wall time (which includes start-up and shut-down), and the CPU time every process of
    the run spent in the loop (None where /proc is not there)."""
    from . import simulation

    marks: dict[str, Any] = {}

    def cpu_now(swarm) -> dict[str, float | None]:
        agents = [_cpu_s(p.pid) for p in getattr(swarm, "procs", {}).values()]
        return {"orchestrator": time.process_time(),
                "agents": sum(agents) if agents and None not in agents else (0.0 if not agents else None)}

    def on_swarm(swarm) -> None:
        marks["ready"] = time.perf_counter()
        marks["cpu0"] = cpu_now(swarm)
        close = swarm.close

        def timed_close() -> None:
            if "end" not in marks:
                marks["end"] = time.perf_counter()
                marks["cpu1"] = cpu_now(swarm)
            close()

        swarm.close = timed_close  # type: ignore[method-assign]

    path = Path(out_dir) / f"{sc.name}_{rule}_{transport}.mcap"
    res = simulation.run(sc, dz, rule, transport=transport, path=path, progress=False,
                         on_swarm=on_swarm)
    path.unlink(missing_ok=True)
    loop = marks["end"] - marks["ready"]
    events = res.total_triggers + sc.n_agents
    cpu: dict[str, float | None] = {}
    for part in ("orchestrator", "agents"):
        a, b = marks["cpu0"][part], marks["cpu1"][part]
        cpu[part] = None if a is None or b is None else 1e6 * (b - a) / events
    cpu["total"] = None if None in cpu.values() else sum(cpu.values())  # type: ignore[arg-type]
    return {"wall_s": res.wall_time_s, "loop_s": loop, "events": events,
            "triggers": res.total_triggers, "messages": res.total_messages, "cpu_us_per_event": cpu}


def _cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) of a process so far, from /proc; None if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def inprocess_floor(events: int, messages: int, out_dir: str | Path) -> dict:
    """What an in-process ST event costs at the least whatever the model computes: its MCAP
    records (one event record, one per message) and its msgpack wire (a grant, a query and a reply
    per neighbour, a report), made alone in the same numbers as a run. In us per event."""
    from agent import wire

    from .recorder import Recorder

    deg = max(1, round(messages / events / 2))          # neighbours queried per event
    path = Path(out_dir) / "floor.mcap"
    rec = Recorder(path, 8, {})
    ev = {"t": 0.001234567, "t_ns": 1234567, "agent": 3, "condition": "58", "p_norm": 12.345678901234,
          "e_norm": 1.2345678901234, "eps_norm": 0.012345678901234, "next_t": 0.001244567,
          "T1": 0.0123456789, "T2": 1.0123456789e-05,
          "details": {"T1": 0.0123456789, "T2": 1.0123456789e-05, "phi1": 1234.56789}}
    t0 = time.perf_counter()
    for k in range(events):
        rec.event(1 + k % 8, ev)
    for k in range(messages):
        rec.message(1234567 + k, 1 + k % 8, 1 + (k + 1) % 8, "query" if k % 2 else "reply", 57)
    rec.finish()
    recording = 1e6 * (time.perf_counter() - t0) / events
    path.unlink(missing_ok=True)
    run, vec = "0123abcd", [1.2345678901234, -2.345678901234, 3.45678901234]
    report = wire.Report(run, 3, None, 1244567, [[1234567, "58", 12.3, 1.2, 0.01, 1244567, ev["details"]]],
                         [[1234567, 3, 2, "query", 40], [1234567, 2, 3, "reply", 95]] * deg, [])
    n = min(events, 2000)
    t0 = time.perf_counter()
    for k in range(n):
        wire.decode(wire.Grant(run, 1234567 + k, []).encode(), wire.Grant, run=run)
        for j in range(deg):
            wire.decode(wire.StateQuery(run, 1234567 + k, 3, j, 0).encode(), wire.StateQuery, run=run)
            wire.decode(wire.StateReply(run, 1234567 + k, j, vec, [vec[0]], vec).encode(), wire.StateReply, run=run)
        wire.decode(report.encode(), wire.Report, run=run)
    wire_us = 1e6 * (time.perf_counter() - t0) / n
    return {"recording_us": recording, "wire_us": wire_us, "total_us": recording + wire_us,
            "max_events_per_s": 1e6 / (recording + wire_us)}


def traced_run(sc, dz, out_dir: str | Path) -> dict:
    """One ST run over Zenoh with `agent.trace` marks in every process, cut into the steps of an
    event by `orchestrator.timeline.breakdown`."""
    from agent import trace

    from . import timeline

    tdir = Path(tempfile.mkdtemp(prefix="trace-", dir=out_dir))
    old = os.environ.get(trace.ENV)
    os.environ[trace.ENV] = str(tdir)  # the agents inherit it through the launcher
    trace.configure(str(tdir))
    try:
        run = timed_run(sc, dz, "st", "zenoh", out_dir)
    finally:
        trace.configure(old)
        if old is None:
            os.environ.pop(trace.ENV, None)
        else:
            os.environ[trace.ENV] = old
    out = timeline.breakdown(tdir)
    out["us_per_event"] = 1e6 * run["loop_s"] / run["events"]
    return out


def _rates(runs: list[dict]) -> dict:
    """Figures of repeated runs of one configuration."""
    r0 = runs[0]
    return {
        "events": r0["events"], "triggers": r0["triggers"], "messages": r0["messages"],
        "wall_s": stat([r["wall_s"] for r in runs]),
        "loop_s": stat([r["loop_s"] for r in runs]),
        "events_per_s": stat([r["events"] / r["loop_s"] for r in runs]),
        "messages_per_s": stat([r["messages"] / r["loop_s"] for r in runs]),
        "us_per_event": stat([1e6 * r["loop_s"] / r["events"] for r in runs]),
        "cpu_us_per_event": {part: stat([r["cpu_us_per_event"][part] for r in runs])
                             if all(r["cpu_us_per_event"][part] is not None for r in runs) else None
                             for part in ("orchestrator", "agents", "total")},
    }


def _memory_kib(pid: int) -> tuple[int | None, int | None]:
    """(PSS, RSS) of a process in KiB; PSS None when smaps_rollup is unavailable."""
    pss = rss = None
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    pss = int(line.split()[1])
                elif line.startswith("Rss:"):
                    rss = int(line.split()[1])
    except OSError:
        pass
    if rss is None:
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        rss = int(line.split()[1])
        except OSError:
            pass
    return pss, rss


def startup_once(n: int, launcher: str, design_cache: dict) -> dict:
    """Time until n agents are ready (ZenohSwarm.start with build_configs: spawn, liveliness,
    Init answered), and their memory; the swarm is closed before returning."""
    from .design import design
    from .simulation import build_configs
    from .swarm import ZenohSwarm

    if n not in design_cache:
        sc = ring_scenario(n)
        design_cache[n] = (sc, design(sc))
    sc, dz = design_cache[n]
    swarm = ZenohSwarm(n, launcher=launcher, timeout=30.0, start_timeout=120.0)
    try:
        configs = build_configs(sc, dz, "st", swarm.run)
        t0 = time.perf_counter()
        swarm.start(configs)
        ready = time.perf_counter() - t0
        mem = [_memory_kib(p.pid) for p in swarm.procs.values()]
    finally:
        swarm.close()
    pss = [m[0] for m in mem if m[0] is not None]
    rss = [m[1] for m in mem if m[1] is not None]
    return {"ready_s": ready,
            "pss_mib": statistics.median(pss) / 1024 if len(pss) == len(mem) and pss else None,
            "rss_mib": statistics.median(rss) / 1024 if rss else None}


# --------------------------------------------------------------------------- the benchmark
def run_bench(cfg: dict, progress: Callable[[str], None] | None = _progress) -> dict:
    """Run every section of the benchmark with the settings ``cfg`` (see :func:`settings`) and
    return the results as JSON-able data."""
    from .design import design
    from .scenario import load_scenario

    say = progress or (lambda msg: None)
    K = cfg["repeat"]
    t_start = time.perf_counter()
    out: dict[str, Any] = {"machine": _machine(), "settings": dict(cfg)}

    # (a) raw Zenoh
    lat = []
    for k in range(K):
        say(f"[a] Zenoh round trips and fan-out, {cfg['samples']} samples ({k + 1}/{K})")
        lat.append(zenoh_latency(cfg["samples"], cfg["warmup"], cfg["payload_bytes"]))
    z: dict[str, Any] = {"payload_bytes": cfg["payload_bytes"], "samples": cfg["samples"]}
    for name in ("grant_rtt_us", "grant_rtt_callback_us", "client_rtt_us", "fanout3_us"):
        z[name] = {q: stat([m[name][q] for m in lat]) for q in ("median", "p10", "p90")}
    z["reference_us"] = stat([m["reference_us"] for m in lat])
    z["reference_client_us"] = stat([m["reference_client_us"] for m in lat])
    z["cpu_us"] = {k: stat([m["cpu_us"][k] for m in lat]) if all(m["cpu_us"][k] is not None for m in lat)
                   else None for k in ("grant", "fanout3", "reference")}
    out["zenoh"] = z
    ref = z["reference_us"]["median"]
    ref_client = z["reference_client_us"]["median"]

    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        # (b) paper ST, and (e) linearity in events: the same at a shorter horizon (events
        # crowd the start of a run, the observer transient: a tenth of the horizon has ~40%
        # of the events)
        H, Hh = cfg["paper_horizon_s"], cfg["paper_short_horizon_s"]
        paper = load_scenario("paper", horizon=H)
        half = load_scenario("paper", horizon=Hh)
        dz_paper = design(paper)
        pst: dict[str, Any] = {"scenario": "paper", "horizon_s": H}
        lin: dict[str, Any] = {"scenario": "paper", "rule": "st", "horizons_s": [Hh, H]}
        per_event: dict[str, list[float]] = {}
        for transport in ("zenoh", "inprocess"):
            full_runs, half_runs = [], []
            for k in range(K):
                say(f"[b] paper ST over {transport}, horizons {H:g} s and {Hh:g} s ({k + 1}/{K})")
                full_runs.append(timed_run(paper, dz_paper, "st", transport, tmp))
                half_runs.append(timed_run(half, dz_paper, "st", transport, tmp))
            fig = _rates(full_runs)
            per_event[transport] = [r["loop_s"] / r["events"] for r in full_runs]
            if transport == "zenoh":
                fig["ratio_to_reference"] = stat([1e6 * r["loop_s"] / r["events"] / ref for r in full_runs])
                # no schedule runs an event in less wall time than its CPU time over the cores
                ncpu = os.cpu_count() or 1
                if fig["cpu_us_per_event"]["total"] is not None:
                    fig["cpu_floor_us"] = stat([r["cpu_us_per_event"]["total"] / ncpu for r in full_runs])
                    fig["cpu_floor_ratio_to_reference"] = stat(
                        [r["cpu_us_per_event"]["total"] / ncpu / ref for r in full_runs])
                fig["ratio_to_reference_client"] = stat(
                    [1e6 * r["loop_s"] / r["events"] / ref_client for r in full_runs])
            pst[transport] = fig
            lin[transport] = {
                "events": [half_runs[0]["events"], full_runs[0]["events"]],
                "loop_s": [stat([r["loop_s"] for r in half_runs]), fig["loop_s"]],
                "event_ratio": full_runs[0]["events"] / half_runs[0]["events"],
                "wall_ratio": stat([f["loop_s"] / h["loop_s"] for f, h in zip(full_runs, half_runs)]),
            }
            lin[transport]["linearity"] = stat(
                [f["loop_s"] / h["loop_s"] / lin[transport]["event_ratio"]
                 for f, h in zip(full_runs, half_runs)])
        pst["reference_us"] = ref
        pst["reference_client_us"] = ref_client
        floors = [inprocess_floor(pst["inprocess"]["events"], pst["inprocess"]["messages"], tmp) for _ in range(K)]
        pst["inprocess_floor"] = {k: stat([f[k] for f in floors]) for k in floors[0]}
        pairs = list(zip(per_event["zenoh"], per_event["inprocess"]))
        pst["zenoh_over_inprocess"] = stat([a / b for a, b in pairs])
        # what Zenoh adds per event over the same events computed in-process, against (a)
        pst["transport_us_per_event"] = stat([1e6 * (a - b) for a, b in pairs])
        pst["transport_ratio_to_reference"] = stat([1e6 * (a - b) / ref for a, b in pairs])
        out["paper_st"] = pst

        # (f) where the time of an ST event goes over Zenoh: the traced chain of one instant
        traces = []
        for k in range(K):
            say(f"[f] paper ST over Zenoh, traced, horizon {H:g} s ({k + 1}/{K})")
            traces.append(traced_run(paper, dz_paper, tmp))
        out["event_steps"] = {
            "scenario": "paper", "horizon_s": H, "instants": traces[0]["instants"],
            "steps": [{"step": st["step"], "kind": st["kind"],
                       "median_us": stat([t["steps"][k]["median_us"] for t in traces])}
                      for k, st in enumerate(traces[0]["steps"])],
            **{key: stat([t[key] for t in traces])
               for key in ("transport_us", "python_us", "serve_us", "total_median_us", "us_per_event")},
            "reference_us": ref,
        }

        # (c) start-up and memory
        cache: dict = {}
        rows = []
        plan = [(n, "fork") for n in cfg["sizes"]] + [(cfg["exec_reference_size"], "exec")]
        for n, launcher in plan:
            runs = []
            for k in range(K):
                say(f"[c] start-up of {n} agents, launcher {launcher} ({k + 1}/{K})")
                runs.append(startup_once(n, launcher, cache))
            rows.append({"n": n, "launcher": launcher,
                         "ready_s": stat([r["ready_s"] for r in runs]),
                         "ready_ms_per_agent": stat([1e3 * r["ready_s"] / n for r in runs]),
                         "memory": "pss" if runs[0]["pss_mib"] is not None else "rss",
                         "pss_mib_per_agent": stat([r["pss_mib"] for r in runs]),
                         "rss_mib_per_agent": stat([r["rss_mib"] for r in runs])})
        out["startup"] = rows

        # (d) ET cost per monitoring check
        He = cfg["et_horizon_s"]
        et_sc = load_scenario("paper", horizon=He)
        checks = int(round(He / et_sc.monitor_period))
        et: dict[str, Any] = {"scenario": "paper", "horizon_s": He, "monitor_period_s": et_sc.monitor_period,
                              "checks": checks, "agents": et_sc.n_agents}
        for transport in ("zenoh", "inprocess"):
            runs = []
            for k in range(K):
                say(f"[d] paper ET over {transport}, horizon {He:g} s ({k + 1}/{K})")
                runs.append(timed_run(et_sc, dz_paper, "et", transport, tmp))
            et[transport] = {
                "triggers": runs[0]["triggers"], "messages": runs[0]["messages"],
                "wall_s": stat([r["wall_s"] for r in runs]), "loop_s": stat([r["loop_s"] for r in runs]),
                "us_per_check": stat([1e6 * r["loop_s"] / checks for r in runs]),
                "us_per_agent_check": stat([1e6 * r["loop_s"] / checks / et_sc.n_agents for r in runs]),
                "messages_per_s": stat([r["messages"] / r["loop_s"] for r in runs]),
            }
        out["et"] = et

        # (e) scale: ST wall time against N
        Hs = cfg["scale_horizon_s"]
        scale_rows = []
        for transport, sizes in (("zenoh", cfg["scale_zenoh_sizes"]), ("inprocess", cfg["scale_inprocess_sizes"])):
            for n in sizes:
                sc = ring_scenario(n, Hs)
                if n not in cache:
                    cache[n] = (ring_scenario(n), design(ring_scenario(n)))
                dz = cache[n][1]
                runs = []
                for k in range(K):
                    say(f"[e] {sc.name} ST over {transport}, horizon {Hs:g} s ({k + 1}/{K})")
                    runs.append(timed_run(sc, dz, "st", transport, tmp))
                scale_rows.append({"n": n, "scenario": sc.name, "transport": transport,
                                   "graph": sc.graph.family, "edges": len(sc.graph.edges), **_rates(runs)})
        out["scale"] = {"rule": "st", "horizon_s": Hs, "rows": scale_rows, "events": lin}

    out["targets"] = _targets(out)
    out["elapsed_s"] = time.perf_counter() - t_start
    out["machine"]["loadavg_end"] = _loadavg()
    return out


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _machine() -> dict:
    import platform

    try:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    except Exception:  # noqa: BLE001 - informative only
        zv = None
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
            "zenoh": zv, "loadavg_start": _loadavg()}


def _targets(out: dict) -> dict:
    t: dict[str, Any] = {}
    ready = {r["n"]: r["ready_s"]["median"] for r in out["startup"] if r["launcher"] == "fork"}
    for n, limit in TARGET_READY_S.items():
        v = ready.get(n)
        t[f"ready_{n}_s"] = {"value": v, "target": f"<= {limit}", "met": None if v is None else v <= limit}
    v = out["paper_st"]["zenoh"]["ratio_to_reference"]["median"]
    t["st_zenoh_ratio"] = {"value": v, "target": f"<= {TARGET_ST_RATIO}",
                           "met": None if v is None else v <= TARGET_ST_RATIO}
    v = out["paper_st"]["inprocess"]["events_per_s"]["median"]
    t["inprocess_events_per_s"] = {"value": v, "target": f">= {TARGET_INPROCESS_EVENTS_PER_S:g}",
                                   "met": None if v is None else v >= TARGET_INPROCESS_EVENTS_PER_S}
    return t


# --------------------------------------------------------------------------- the table
def _fmt(s: dict | None, scale: float = 1.0, digits: int = 3) -> str:
    """``median [min-max]`` of a stat (just the median when there is one value)."""
    if s is None or s.get("median") is None:
        return "-"
    m = s["median"] * scale

    def g(x: float) -> str:
        return f"{x:.{digits}g}"

    if s.get("n", 1) <= 1 or s["min"] == s["max"]:
        return g(m)
    return f"{g(m)} [{g(s['min'] * scale)}-{g(s['max'] * scale)}]"


def _table(headers: list[str], rows: list[list[str]]) -> str:
    w = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(headers)]
    line = "  ".join(h.ljust(w[k]) for k, h in enumerate(headers))
    out = [line, "  ".join("-" * x for x in w)]
    out += ["  ".join(c.ljust(w[k]) for k, c in enumerate(r)) for r in rows]
    return "\n".join(out)


def format_report(res: dict) -> str:
    """The readable report: one table per section, figures as ``median [min-max]`` over repeats."""
    cfg, m = res["settings"], res["machine"]
    parts = [f"formation-cosim bench: repeat {cfg['repeat']}{' (quick)' if cfg['quick'] else ''}, "
             f"{m['cpus']} CPUs, Python {m['python']}, zenoh {m['zenoh']}, "
             f"load average {m['loadavg_start']} -> {m.get('loadavg_end')}; "
             f"figures: median [min-max] over the repeats"]

    z = res["zenoh"]
    rows = [[label, _fmt(z[key]["median"]), _fmt(z[key]["p10"]), _fmt(z[key]["p90"])]
            for label, key in (("grant round trip (router session -> client), FIFO handler", "grant_rtt_us"),
                               ("  same, callback + queue as ZenohSwarm.command", "grant_rtt_callback_us"),
                               ("client round trip (client -> router -> client)", "client_rtt_us"),
                               ("fan-out to 3 neighbours (client, 3 gets at once)", "fanout3_us"))]
    rows.append(["reference = grant round trip + fan-out", _fmt(z["reference_us"]), "", ""])
    rows.append(["  with the client round trip instead", _fmt(z["reference_client_us"]), "", ""])
    if z["cpu_us"]["reference"] is not None:
        rows.append(["CPU time of all processes per grant round trip", _fmt(z["cpu_us"]["grant"]), "", ""])
        rows.append(["  per fan-out; reference (grant + fan-out)",
                     f"{_fmt(z['cpu_us']['fanout3'])}; {_fmt(z['cpu_us']['reference'])}", "", ""])
    parts.append(f"(a) raw Zenoh, {z['samples']} samples of {z['payload_bytes']} B each, us\n"
                 + _table(["", "median", "p10", "p90"], rows))

    p = res["paper_st"]
    rows = []
    for tr in ("zenoh", "inprocess"):
        f = p[tr]
        rows.append([tr, str(f["events"]), str(f["messages"]), _fmt(f["wall_s"]), _fmt(f["loop_s"]),
                     _fmt(f["events_per_s"]), _fmt(f["messages_per_s"]), _fmt(f["us_per_event"]),
                     _fmt(f.get("ratio_to_reference")) if tr == "zenoh" else "-"])
    parts.append(f"(b) paper scenario, ST, horizon {p['horizon_s']:g} s (events = samples incl. t = 0; "
                 f"per event = loop time / events; reference {p['reference_us']:.0f} us)\n"
                 + _table(["transport", "events", "messages", "wall s", "loop s", "events/s",
                           "messages/s", "us/event", "/ reference"], rows)
                 + f"\nZenoh cost per event / (client round trip + fan-out, {p['reference_client_us']:.0f} us): "
                   f"{_fmt(p['zenoh']['ratio_to_reference_client'])}"
                 + f"\nZenoh cost per event / in-process: {_fmt(p['zenoh_over_inprocess'])}"
                 + f"\nZenoh minus in-process per event (what the transport adds): "
                   f"{_fmt(p['transport_us_per_event'])} us = {_fmt(p['transport_ratio_to_reference'])} x reference")
    c = p["zenoh"]["cpu_us_per_event"]
    if c["total"] is not None and "cpu_floor_us" in p["zenoh"]:
        parts[-1] += (f"\nCPU per event over Zenoh, us: orchestrator and its router {_fmt(c['orchestrator'])}, "
                      f"agents {_fmt(c['agents'])}, total {_fmt(c['total'])}; on {m['cpus']} CPUs no event "
                      f"can take less than {_fmt(p['zenoh']['cpu_floor_us'])} us = "
                      f"{_fmt(p['zenoh']['cpu_floor_ratio_to_reference'])} x reference (CPU of the reference: "
                      f"{_fmt(res['zenoh']['cpu_us']['reference'])} us)")
    ci = p["inprocess"]["cpu_us_per_event"]
    if ci["total"] is not None:
        parts[-1] += f"\nCPU per event in-process, us: {_fmt(ci['total'])}"
    fl = p["inprocess_floor"]
    parts[-1] += (f"\nIn-process floor, the same records and wire messages made alone, us per event: MCAP "
                  f"{_fmt(fl['recording_us'])} + msgpack {_fmt(fl['wire_us'])} = {_fmt(fl['total_us'])}, "
                  f"at most {_fmt(fl['max_events_per_s'])} events/s with no model at all")

    f = res.get("event_steps")
    if f:
        rows = [[st["step"], st["kind"], _fmt(st["median_us"])] for st in f["steps"]]
        parts.append(f"(f) one ST event over Zenoh, step by step (paper, horizon {f['horizon_s']:g} s, "
                     f"{f['instants']} one-agent instants traced; medians in us)\n"
                     + _table(["step", "kind", "us"], rows)
                     + f"\ntransport steps {_fmt(f['transport_us'])} us (reference {f['reference_us']:.0f}), "
                       f"python steps {_fmt(f['python_us'])} us, one neighbour's serve {_fmt(f['serve_us'])} us; "
                       f"chain median {_fmt(f['total_median_us'])} us, this run {_fmt(f['us_per_event'])} us/event")

    rows = [[str(r["n"]), r["launcher"], _fmt(r["ready_s"]), _fmt(r["ready_ms_per_agent"]),
             _fmt(r["pss_mib_per_agent"]), _fmt(r["rss_mib_per_agent"])] for r in res["startup"]]
    parts.append("(c) agent start-up (ZenohSwarm.start: spawn, liveliness, Init answered) and memory per agent\n"
                 + _table(["N", "launcher", "ready s", "ms/agent", "PSS MiB", "RSS MiB"], rows))

    e = res["et"]
    rows = [[tr, str(e[tr]["triggers"]), str(e[tr]["messages"]), _fmt(e[tr]["loop_s"]),
             _fmt(e[tr]["us_per_check"]), _fmt(e[tr]["us_per_agent_check"]), _fmt(e[tr]["messages_per_s"])]
            for tr in ("zenoh", "inprocess")]
    parts.append(f"(d) paper scenario, ET, horizon {e['horizon_s']:g} s = {e['checks']} monitoring checks "
                 f"of {e['agents']} agents\n"
                 + _table(["transport", "triggers", "messages", "loop s", "us/check", "us/agent-check",
                           "messages/s"], rows))

    s = res["scale"]
    rows = [[str(r["n"]), r["scenario"], r["transport"], str(r["events"]), str(r["messages"]),
             _fmt(r["wall_s"]), _fmt(r["loop_s"]), _fmt(r["us_per_event"]), _fmt(r["events_per_s"])]
            for r in s["rows"]]
    lines = [f"(e) scale: ST, horizon {s['horizon_s']:g} s, against N\n"
             + _table(["N", "scenario", "transport", "events", "messages", "wall s", "loop s",
                       "us/event", "events/s"], rows)]
    ev = s["events"]
    for tr in ("zenoh", "inprocess"):
        x = ev[tr]
        lines.append(f"against events ({tr}, {ev['scenario']} ST, horizons {ev['horizons_s'][0]:g} and "
                     f"{ev['horizons_s'][1]:g} s): events {x['events'][0]} -> {x['events'][1]} "
                     f"(x{x['event_ratio']:.3g}), loop time x{_fmt(x['wall_ratio'])}, "
                     f"(time ratio) / (event ratio) = {_fmt(x['linearity'])} (1 = linear in events)")
    parts.append("\n".join(lines))

    rows = []
    names = {"ready_32_s": "N = 32 agents ready, s", "ready_64_s": "N = 64 agents ready, s",
             "st_zenoh_ratio": "ST over Zenoh per event / reference",
             "inprocess_events_per_s": "ST in-process events/s"}
    for k, t in res["targets"].items():
        v = t["value"]
        rows.append([names.get(k, k), "-" if v is None else f"{v:.4g}", t["target"],
                     "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")])
    parts.append("targets (issue 6)\n" + _table(["figure", "median", "target", ""], rows))
    parts.append(f"bench took {res['elapsed_s']:.0f} s")
    return "\n\n".join(parts)


# --------------------------------------------------------------------------- helper entry point
def _helper_main(argv: list[str]) -> int:
    """``python -m orchestrator.bench --echo ENDPOINT KEY TOKEN`` or
    ``--probe ENDPOINT KEYS SAMPLES WARMUP BYTES``: the helper processes of the Zenoh section."""
    if len(argv) == 4 and argv[0] == "--echo":
        return _echo_main(argv[1], argv[2], argv[3])
    if len(argv) == 6 and argv[0] == "--probe":
        return _probe_main(argv[1], argv[2], int(argv[3]), int(argv[4]), int(argv[5]))
    print("usage: python -m orchestrator.bench --echo ENDPOINT KEY TOKEN | "
          "--probe ENDPOINT KEYS SAMPLES WARMUP BYTES  (helpers of `python -m orchestrator bench`)",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(_helper_main(sys.argv[1:]))
