"""How a scheduled rule's instants are granted to the agents, without a network.

Sequentially (`sequential_loop`): one instant at a time, in time order; the agents due at that
instant are granted together (the same-instant rule: they first sample, then schedule with the
p_j of their neighbours that sampled too).

In conservative parallel rounds (`parallel_loop`, the default): a round grants at once every
agent i whose pending instant t_i comes no later than those of all its neighbours, and whose
neighbours due at t_i are granted too; rounds overlap (no barrier): as soon as reports come back,
the agents that now qualify are granted, the agents still running and their neighbours waiting. Such events cannot change one another's results: an
event of agent i reads the states of its neighbours at t_i, and no neighbour has an event
before t_i that is still to run; two neighbours are in one round only at one instant, where the
same-instant rule orders them as it does sequentially. Chandy and Misra's conservative
synchronisation keeps the same safety condition; ns-3's distributed scheduler grants windows
on the same grounds. The events and every record are those of the sequential order (the
recorder writes them in log-time order); only the number of hand-offs, and the wall time, change.
"""

from __future__ import annotations

from typing import Callable

from agent import wire

from .clock import Clock
from .errors import RunError
from .swarm import Swarm, pipelined

Nbrs = dict[int, tuple[tuple[int, float], ...]]

__all__ = ["conservative_rounds", "grant_round", "later_instant", "parallel_batch", "parallel_loop", "sequential_loop"]


def grant_round(swarm: Swarm, due: dict[int, int], cot: dict[int, list[int]],
                what: str) -> dict[int, wire.Report]:
    """Grant each agent i of ``due`` its instant ``due[i]``; ``cot[i]``: its neighbours due at
    the same instant (they sample first, then all of them schedule). Returns each agent's
    report, its two parts joined, with its next instant checked to be later."""
    reports = swarm.command({i: wire.Grant(swarm.run, t, cot[i]).encode() for i, t in due.items()},
                            f"Grant {what}")
    second = {i: wire.Schedule(swarm.run, due[i], cot[i]).encode() for i in due if cot[i]}
    if second:
        later = swarm.command(second, f"Schedule {what}")
        for i, r in later.items():
            reports[i] = _joined(reports[i], r)
    for i, t in due.items():
        later_instant(i, t, reports[i].next_ns)
    return reports


def later_instant(agent: int, t_ns: int, next_ns: int) -> int:
    """``next_ns``, the next instant agent ``agent`` asked for at ``t_ns``, checked to be later."""
    if next_ns <= t_ns:
        raise RunError(f"agent {agent} asked for t = {next_ns} ns at t = {t_ns} ns; expected a "
                       f"later instant", agent=agent)
    return next_ns


def sequential_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable) -> int:
    """Grant each agent its instants in (time, agent id) order, one instant per round.
    Returns the number of rounds."""
    for i in sorted(nbrs):
        clock.schedule(0, i)
    rounds = 0
    while clock.pending():
        t, due = clock.pop_due()
        rounds += 1
        batch = sorted(due)
        cot = {i: [j for j, _ in nbrs[i] if j in due] for i in batch}
        reports = grant_round(swarm, dict.fromkeys(batch, t), cot, f"at t = {t} ns")
        absorb(reports)
        for i in batch:
            clock.schedule(reports[i].next_ns, i)
    return rounds


def parallel_batch(pending: dict[int, int], adj: dict[int, tuple[int, ...]],
                   horizon_ns: int, busy: set[int] | frozenset[int] = frozenset(),
                   among: set[int] | None = None) -> list[int]:
    """The agents a conservative round grants: i with t_i = ``pending[i]`` before the horizon,
    no neighbour pending before t_i, and every neighbour pending at t_i in the round too.
    In agent-id order; never empty while an instant is pending and nothing is ``busy`` (the
    earliest ones qualify). ``busy``: agents granted whose reports have not come back (their
    next instants are not known): neither they nor their neighbours qualify. ``among``: look
    only at these agents (and their same-instant neighbours): those whose neighbourhood changed
    since every agent that qualified was granted."""
    pool = set(pending) if among is None else set(among)
    todo = list(pool)
    while todo:  # same-instant neighbours go together: look at them too
        i = todo.pop()
        t = pending[i]
        for j in adj[i]:
            if pending[j] == t and j not in pool:
                pool.add(j)
                todo.append(j)
    ok = {i for i in pool
          if (t := pending[i]) < horizon_ns and i not in busy
          and all(pending[j] >= t and j not in busy for j in adj[i])}
    changed = True
    while changed:  # a same-instant neighbour left out takes its neighbours at that instant along
        changed = False
        for i in list(ok):
            t = pending[i]
            if any(pending[j] == t and j not in ok for j in adj[i]):
                ok.discard(i)
                changed = True
    return sorted(ok)


def parallel_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable) -> int:
    """Conservative grants without a barrier between rounds: whenever reports come back, every
    agent that now qualifies (`parallel_batch`, the agents still running counted as busy) is
    granted at once, so the cores stay busy while slow events finish. A group of same-instant
    neighbours is one job: its Grants, then its Schedules. A swarm without ``submit`` and
    ``collect`` (`orchestrator.swarm.Pipelined`) runs each batch at once. Returns the number of
    grant batches sent (the rounds)."""
    pipe = pipelined(swarm)
    adj = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
    pending = dict.fromkeys(sorted(nbrs), 0)
    horizon = clock.horizon_ns
    busy: dict[int, int] = {}                        # agent -> its job
    jobs: dict[int, dict] = {}                       # job -> {"due", "cot", "phase", "got"}
    job_ids = 0
    batches = 0
    changed: set[int] | None = None   # whose neighbourhood changed (None: everyone's, at first)
    while True:
        batch = parallel_batch(pending, adj, horizon, set(busy), changed)
        if batch:
            batches += 1
            due = {i: pending[i] for i in batch}
            cot = {i: [j for j in adj[i] if j in due and due[j] == due[i]] for i in batch}
            for group in _groups(batch, cot):
                job_ids += 1
                jobs[job_ids] = {"due": {i: due[i] for i in group}, "cot": {i: cot[i] for i in group},
                                 "phase": "grant", "got": {}}
                for i in group:
                    busy[i] = job_ids
            pipe.submit({i: wire.Grant(swarm.run, due[i], cot[i]).encode() for i in batch},
                         _what("Grant", due))
        elif not busy:
            return batches
        done: dict[int, wire.Report] = {}
        for i, rep in pipe.collect().items():
            jid = busy[i]
            job = jobs[jid]
            got = job["got"]
            if i in got:     # its Schedule's report
                rep = _joined(got[i], rep)
            got[i] = rep
            if job["phase"] == "grant" and len(got) == len(job["due"]):
                second = {k: wire.Schedule(swarm.run, job["due"][k], job["cot"][k]).encode()
                          for k in job["due"] if job["cot"][k]}
                if second:
                    job["phase"] = "schedule"
                    job["left"] = set(second)
                    pipe.submit(second, _what("Schedule", {k: job["due"][k] for k in second}))
                    continue
                job["left"] = set()
            elif job["phase"] == "schedule":
                job["left"].discard(i)
            else:
                continue
            if not job["left"]:
                for k, t in job["due"].items():
                    done[k] = got[k]
                    pending[k] = later_instant(k, t, got[k].next_ns)
                    del busy[k]
                del jobs[jid]
        changed = set(done)
        for k in done:
            changed.update(adj[k])
        if done:
            absorb(dict(sorted(done.items())))
            clock.advance(min(pending.values()))


def _joined(a: wire.Report, b: wire.Report) -> wire.Report:
    """An agent's Grant and Schedule reports as one, in order (its next instant is the second's)."""
    return wire.Report(a.run, a.agent, None, -1, b.next_ns, a.events + b.events,
                       a.messages + b.messages, a.telemetry + b.telemetry)


def _groups(batch: list[int], cot: dict[int, list[int]]) -> list[list[int]]:
    """The batch split into its groups of same-instant neighbours (connected through ``cot``)."""
    seen: set[int] = set()
    out = []
    for i in batch:
        if i in seen:
            continue
        group, todo = [], [i]
        seen.add(i)
        while todo:
            k = todo.pop()
            group.append(k)
            for j in cot[k]:
                if j not in seen:
                    seen.add(j)
                    todo.append(j)
        out.append(sorted(group))
    return out


def _what(kind: str, due: dict[int, int]) -> str:
    lo, hi = min(due.values()), max(due.values())
    return f"{kind} at t = {lo} ns" if lo == hi else f"{kind} of a round at t = {lo}..{hi} ns"


def conservative_rounds(instants: dict[int, list[int]], adj: dict[int, tuple[int, ...]]) -> int:
    """How many rounds with a barrier between them (each granting `parallel_batch`) the events
    of a run need: the parallelism the conservative rule leaves, whatever the machine. From each
    agent's event instants in time order (its samples, t = 0 included), as a log holds them."""
    at = dict.fromkeys(instants, 0)
    end = max((ts[-1] for ts in instants.values() if ts), default=0) + 1
    pending = {i: ts[0] if ts else end for i, ts in instants.items()}
    rounds = 0
    while True:
        batch = parallel_batch(pending, adj, end)
        if not batch:
            return rounds
        rounds += 1
        for i in batch:
            at[i] += 1
            ts = instants[i]
            pending[i] = ts[at[i]] if at[i] < len(ts) else end
