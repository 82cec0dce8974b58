"""Section (a), ``zenoh``: what the transport alone costs, the reference an ST event is held to.

Raw Zenoh latencies with the project's JSON5 configs (`agent.zenoh_config`): an embedded router
in this process and small echo client processes (:func:`echo_main`) that reply at once. Measured:

- the *grant* round trip: the router session (where the orchestrator sits) -> a client -> back,
  with the default FIFO handler and as ``ZenohSwarm.command`` sends it (callback into a queue);
- the client round trip (client -> router -> client), from a probe client process
  (:func:`probe_main`);
- the 3-neighbour fan-out: the probe sends 3 gets at once to the 3 echo processes and waits for
  all replies, as an agent sends its neighbour queries.

``reference_us`` = grant round trip + fan-out: the transport cost of one ST event. The CPU time
of every process (the router's threads included) over each series says what the reference costs
the machine, not only how long it takes. The helpers run as ``python -m orchestrator.bench
--echo/--probe`` (`orchestrator.bench.__main__`) and are stopped before returning, also on error.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from typing import Any, Callable

from .common import PAYLOAD_BYTES, BenchError, Context, stat, stat_if_known, summary_us
from .procfs import cpu_of, us_per

#: The latency series of one measurement, each summarised by median, p10 and p90.
SERIES = ("grant_rtt_us", "grant_rtt_callback_us", "client_rtt_us", "fanout3_us")


# --------------------------------------------------------------------------- helper processes
def echo_main(endpoint: str, key: str, token: str, profile: str = "default") -> int:
    """An echo client: replies to every query on ``key`` with its payload, at once (in the
    callback); declares ``token`` last, then lives until its stdin closes. ``profile``: the
    session settings of `.hop.PROFILES` (section (h))."""
    import zenoh

    from .hop import session_conf

    def on_query(query: Any) -> None:
        with query:
            query.reply(query.key_expr, query.payload.to_bytes() if query.payload is not None else b"")

    with zenoh.open(session_conf("agent", endpoint, profile)) as session:
        q = session.declare_queryable(key, on_query)
        tok = session.liveliness().declare_token(token)
        try:
            sys.stdin.read()            # until the bench closes the pipe (or dies)
        finally:
            tok.undeclare()
            q.undeclare()
    return 0


def probe_main(endpoint: str, keys_csv: str, samples: int, warmup: int, nbytes: int) -> int:
    """A probe client (as an agent): the client round trip to the first key, then the fan-out to
    all keys at once, as `agent.process.ZenohNet.query` sends its neighbour queries. Prints one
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


# --------------------------------------------------------------------------- one measurement
def zenoh_latency(samples: int, warmup: int, nbytes: int = PAYLOAD_BYTES,
                  timeout: float = 30.0) -> dict[str, Any]:
    """One measurement of the raw Zenoh latencies (see the module docstring). In us."""
    import zenoh

    from agent import blas, zenoh_config

    from ..launcher import free_port
    from ..swarm import new_run_id

    run = new_run_id()
    env = blas.one_thread_env()
    procs: list[subprocess.Popen] = []
    session = None
    declared: list[Any] = []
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

        def on_alive(sample: Any) -> None:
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
        # default FIFO handler, and as ZenohSwarm.command sends it (callback into a queue)
        payload = bytes(nbytes)

        def replied(ok: bool, t0: int) -> int:
            if not ok:
                raise BenchError(f"no reply from the echo process on {keys[0]}")
            return time.perf_counter_ns() - t0

        def grant_fifo() -> int:
            t0 = time.perf_counter_ns()
            ok = False
            for reply in session.get(keys[0], payload=payload, timeout=5.0):
                ok = ok or reply.ok is not None
            return replied(ok, t0)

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
            return replied(ok, t0)

        def cpu_all() -> float | None:  # this process (the router) and every helper
            helpers = cpu_of(p.pid for p in procs)
            return None if helpers is None else time.process_time() + helpers

        series: dict[str, list[int]] = {}
        cpu: dict[str, float | None] = {}
        fn: Callable[[], int]
        for name, fn in (("grant", grant_fifo), ("grant_callback", grant_callback)):
            for _ in range(warmup):
                fn()
            c0 = cpu_all()
            series[name] = [fn() for _ in range(samples)]
            cpu[name] = us_per(c0, cpu_all(), samples)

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
        cpu["fanout3"] = us_per(c0, cpu_all(), samples + warmup)
        line = _read_line(probe, timeout)
        try:
            data = json.loads(line)
        except ValueError:
            raise BenchError(f"the probe process printed {line!r}; expected its JSON samples") from None
        g, c, f = summary_us(series["grant"]), summary_us(data["client_rtt_ns"]), summary_us(data["fanout_ns"])
        return {"grant_rtt_us": g, "grant_rtt_callback_us": summary_us(series["grant_callback"]),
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


# --------------------------------------------------------------------------- the section
def measure(ctx: Context) -> dict[str, Any]:
    """Section (a) over the repeats: each latency series' median, p10 and p90, the references and
    the CPU time per round trip, each as median [min-max] over the repeats."""
    cfg = ctx.cfg
    lat = ctx.repeated(f"[a] Zenoh round trips and fan-out, {cfg['samples']} samples",
                       lambda: zenoh_latency(cfg["samples"], cfg["warmup"], cfg["payload_bytes"]))
    z: dict[str, Any] = {"payload_bytes": cfg["payload_bytes"], "samples": cfg["samples"]}
    for name in SERIES:
        z[name] = {q: stat(m[name][q] for m in lat) for q in ("median", "p10", "p90")}
    z["reference_us"] = stat(m["reference_us"] for m in lat)
    z["reference_client_us"] = stat(m["reference_client_us"] for m in lat)
    z["cpu_us"] = {k: stat_if_known([m["cpu_us"][k] for m in lat]) for k in ("grant", "fanout3", "reference")}
    return z
