"""Section (h), ``hop``: the Zenoh hop under each way of sending it, side by side in one run.

Every event over Zenoh pays a grant round trip (the orchestrator's router session -> an agent ->
back) and a fan-out (an agent's queries to its neighbours, all at once, through the router). This
section measures both for each *variant* of how the query is sent, interleaved sample by sample
(A B C A B C ...) in the same processes, so that the load of a shared machine falls on every
variant alike:

- ``get``: ``session.get`` per query (a querier declared and dropped per call; what section (a)
  measures);
- ``querier``: a querier declared once per key (`agent.process.ZenohNet`, ``ZenohSwarm``);
- ``querier_express``: the same with ``express=True`` (the message leaves at once instead of
  waiting for a batch to fill; a reply takes its query's QoS);
- ``querier_express_ih``: express and priority ``INTERACTIVE_HIGH``.

Then the same under each session *profile* of `PROFILES`, set in every process (router, echoes,
probe): ``no_batching`` (``transport/link/tx/queue/batching/enabled: false``) and ``lowlatency``
(``transport/unicast/lowlatency: true``, which needs ``qos/enabled: false``): settings of the
session instead of the query.
Each figure is the median over the samples, then median [min-max] over the repeats.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from .common import BenchError, Context, stat, summary_us

#: Variant name -> keyword arguments of ``declare_querier`` (None: ``session.get`` per query).
VARIANTS: dict[str, dict[str, Any] | None] = {
    "get": None,
    "querier": {},
    "querier_express": {"express": True},
    "querier_express_ih": {"express": True, "priority": "INTERACTIVE_HIGH"},
}


#: Session profile -> the settings it inserts into the project's configs (JSON5 values).
PROFILES: dict[str, dict[str, str]] = {
    "default": {},
    "no_batching": {"transport/link/tx/queue/batching/enabled": "false"},
    "lowlatency": {"transport/unicast/lowlatency": "true", "transport/unicast/qos/enabled": "false"},
}


def session_conf(kind: str, endpoint: str, profile: str = "default"):
    """The project's config of ``kind`` ("router" listens, "agent" connects) under ``profile``."""
    from agent import zenoh_config

    conf = (zenoh_config.load("router", listen=endpoint) if kind == "router"
            else zenoh_config.load("agent", connect=endpoint))
    for key, value in PROFILES[profile].items():
        conf.insert_json5(key, value)
    return conf


def _qos(opts: dict[str, Any]) -> dict[str, Any]:
    import zenoh

    out = dict(opts)
    if "priority" in out:
        out["priority"] = getattr(zenoh.Priority, out["priority"])
    return out


class Sender:
    """Sends one query per call to each of ``keys`` by one variant and waits for every reply."""

    def __init__(self, session, keys: list[str], opts: dict[str, Any] | None) -> None:
        import zenoh

        self.session, self.keys = session, keys
        self.queriers = None if opts is None else [
            session.declare_querier(k, timeout=5.0, consolidation=zenoh.ConsolidationMode.NONE, **_qos(opts))
            for k in keys]

    def wait_matching(self, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while self.queriers and not all(q.matching_status.matching for q in self.queriers):
            if time.monotonic() > deadline:
                raise BenchError(f"queriers of {self.keys} found no queryable within {timeout} s")
            time.sleep(0.01)

    def once(self, payload: bytes) -> int:
        t0 = time.perf_counter_ns()
        if self.queriers is None:
            pending = [self.session.get(k, payload=payload, timeout=5.0) for k in self.keys]
        else:
            pending = [q.get(payload=payload) for q in self.queriers]
        for k, handler in zip(self.keys, pending):
            if not any(reply.ok is not None for reply in list(handler)):
                raise BenchError(f"no reply from {k}")
        return time.perf_counter_ns() - t0

    def close(self) -> None:
        for q in self.queriers or ():
            q.undeclare()


def interleaved(senders: dict[str, Sender], samples: int, warmup: int, nbytes: int) -> dict[str, list[int]]:
    """``samples`` round trips of every sender, interleaved one by one (after ``warmup`` each)."""
    payload = bytes(nbytes)
    for s in senders.values():
        s.wait_matching()
        for _ in range(warmup):
            s.once(payload)
    out: dict[str, list[int]] = {name: [] for name in senders}
    for _ in range(samples):
        for name, s in senders.items():
            out[name].append(s.once(payload))
    return out


def probe_main(endpoint: str, keys_csv: str, samples: int, warmup: int, nbytes: int,
               profile: str = "default") -> int:
    """The fan-out of every variant from a client process (as an agent); one JSON line of ns."""
    import zenoh

    with zenoh.open(session_conf("agent", endpoint, profile)) as session:
        senders = {name: Sender(session, keys_csv.split(","), opts) for name, opts in VARIANTS.items()}
        try:
            out = interleaved(senders, samples, warmup, nbytes)
        finally:
            for s in senders.values():
                s.close()
    print(json.dumps(out), flush=True)
    return 0


def hop_latency(samples: int, warmup: int, nbytes: int, profile: str = "default",
                timeout: float = 60.0) -> dict[str, Any]:
    """One measurement: grant round trip and 3-way fan-out of every variant, in us (medians)."""
    import zenoh

    from agent import blas

    from ..launcher import free_port
    from ..swarm import new_run_id
    from .zenoh_ref import _helper, _read_line, _stop

    run = new_run_id()
    env = blas.one_thread_env()
    procs: list = []
    session = None
    senders: dict[str, Sender] = {}
    try:
        endpoint = None
        for _ in range(5):
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            try:
                session = zenoh.open(session_conf("router", endpoint, profile))
                break
            except zenoh.ZError:
                session = None
        if session is None:
            raise BenchError("cannot open the embedded Zenoh router on 127.0.0.1")
        keys = [f"cosim/hop-{run}/echo/{k}" for k in range(1, 4)]
        flag = ["--profile", profile]
        for k, key in enumerate(keys, 1):
            procs.append(_helper(["--echo", endpoint, key, f"cosim/hop-{run}/alive/{k}", *flag], env))
        deadline = time.monotonic() + timeout
        while len(list(session.liveliness().get(f"cosim/hop-{run}/alive/*", timeout=1.0))) < 3:
            for p in procs:
                if p.poll() is not None:
                    raise BenchError(f"an echo process (pid {p.pid}) exited with code {p.returncode}")
            if time.monotonic() > deadline:
                raise BenchError(f"echo processes not ready within {timeout} s")
            time.sleep(0.05)
        senders = {name: Sender(session, keys[:1], opts) for name, opts in VARIANTS.items()}
        grants = interleaved(senders, samples, warmup, nbytes)
        probe = _helper(["--hop-probe", endpoint, ",".join(keys), str(samples), str(warmup), str(nbytes),
                         *flag], env)
        procs.append(probe)
        line = _read_line(probe, timeout)
        try:
            fan = json.loads(line)
        except ValueError:
            raise BenchError(f"the probe process printed {line!r}; expected its JSON samples") from None
        return {name: {"grant_rtt_us": summary_us(grants[name])["median"],
                       "fanout3_us": summary_us(fan[name])["median"]} for name in VARIANTS}
    finally:
        for s in senders.values():
            try:
                s.close()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        _stop(procs)
        if session is not None:
            session.close()


def measure(ctx: Context) -> dict[str, Any]:
    """Section (h): every variant under every profile; {profile: {variant: {figure: stat}}}."""
    cfg = ctx.cfg
    out: dict[str, Any] = {"samples": cfg["samples"], "payload_bytes": cfg["payload_bytes"],
                           "profiles": {}}
    for profile in PROFILES:
        runs = ctx.repeated(f"[h] the Zenoh hop by variant, profile {profile}",
                            lambda: hop_latency(cfg["samples"], cfg["warmup"], cfg["payload_bytes"], profile))
        out["profiles"][profile] = {
            name: {fig: stat(r[name][fig] for r in runs) for fig in ("grant_rtt_us", "fanout3_us")}
            for name in VARIANTS}
    return out


def format_hop(h: dict[str, Any]) -> list[str]:
    """The section's table lines: variant, grant round trip, fan-out (medians [min-max], us)."""
    def f(s: dict[str, Any]) -> str:
        return "-" if s["median"] is None else f"{s['median']:.0f} [{s['min']:.0f}-{s['max']:.0f}]"

    lines = [f"(h) the Zenoh hop by variant ({h['samples']} samples each, interleaved; us)",
             f"  {'variant':<22}{'profile':<14}{'grant round trip':>20}{'3-way fan-out':>20}"]
    for profile, variants in h["profiles"].items():
        for name, v in variants.items():
            lines.append(f"  {name:<22}{profile:<14}{f(v['grant_rtt_us']):>20}{f(v['fanout3_us']):>20}")
    return lines


if __name__ == "__main__":  # pragma: no cover - a quick look: python -m orchestrator.bench.hop
    from .common import settings

    cfg = settings(samples=int(sys.argv[1]) if len(sys.argv) > 1 else 300)
    res = measure(Context(cfg, None, lambda m: print(m, file=sys.stderr)))  # type: ignore[arg-type]
    print("\n".join(format_hop(res)))
