"""The kernel of virtual time, with a scripted swarm: given these next instants and reports, these
commands in this order, in this many hand-offs, for each protocol and both release policies.

The scripted swarm answers every command at once from a script (no agent code runs), and logs
the commands it gets, decoded; the books are a stand-in that keeps what it is given and the
points up to which records were released.
"""

from __future__ import annotations

import heapq
from typing import Callable

import pytest

from agent import wire
from agent.records import KIND_PUSH, KIND_REPLY, EventRecord, MessageRecord, message_wire
from orchestrator.errors import RunError
from orchestrator.network import read_network
from orchestrator.sim import (ClockError, ConservativeParallel, Environment, Footprint, IdealLinks,
                              NetworkLinks, Phase, Sequential, conservative_rounds)
from orchestrator.sim.events import Checks, Control, Due, Planning, PushArrival, Sample
from orchestrator.sim.protocols import Monitored, Predictive, SelfTriggeredIdeal, SelfTriggeredNetwork
from orchestrator.validate import Problems

RUN = "0badcafe"
PATH3 = {1: (2,), 2: (1, 3), 3: (2,)}          # 1 - 2 - 3
RING4 = {1: (2, 4), 2: (1, 3), 3: (2, 4), 4: (3, 1)}
RELEASES = {"sequential": Sequential, "parallel": ConservativeParallel}


class ScriptedSwarm:
    """Answers each command with ``answer(agent, message)``; ``log`` holds what it was sent:
    one entry per submission, ``(kind, {agent: message})``."""

    transport = "scripted"

    def __init__(self, answer: Callable[[int, wire.Message], wire.Report]) -> None:
        self.run_id = RUN
        self.answer = answer
        self.log: list[tuple[str, dict[int, wire.Message]]] = []
        self._done: dict[int, wire.Report] = {}

    def start(self, configs) -> None:
        pass

    def submit(self, commands: dict[int, bytes], what: str) -> None:
        msgs = {i: wire.decode(b, run=RUN) for i, b in sorted(commands.items())}
        self.log.append((type(next(iter(msgs.values()))).__name__, msgs))
        for i, m in msgs.items():
            assert i not in self._done, f"agent {i} commanded twice at once"
            self._done[i] = self.answer(i, m)

    def collect(self) -> dict[int, wire.Report]:
        out, self._done = self._done, {}
        return out

    def command(self, commands: dict[int, bytes], what: str) -> dict[int, wire.Report]:
        self.submit(commands, what)
        return dict(sorted(self.collect().items()))

    def close(self) -> None:
        pass


class StubBooks:
    """What the environment hands the books: records by agent, and the release points."""

    def __init__(self) -> None:
        self.added: list[tuple[int, list, list]] = []
        self.released: list[int] = []
        self.verdict = None

    def add(self, agent, events=(), messages=(), samples=()) -> None:
        self.added.append((agent, list(events), list(messages)))

    def add_wire(self, agent, events, messages, samples) -> None:
        self.add(agent, [EventRecord.from_wire(agent, v) for v in events],
                 [m if type(m) is MessageRecord else MessageRecord.from_wire(m) for m in messages])

    def settle(self) -> None:
        pass

    def release(self, upto_ns: int) -> None:
        self.released.append(upto_ns)


def report(i: int, next_ns: int = -1, events=(), messages=()) -> wire.Report:
    return wire.Report(run=RUN, agent=i, error=None, culprit=-1, next_ns=next_ns,
                       events=list(events), messages=list(messages), telemetry=[])


def env_of(swarm, adj, horizon: int, release: str, links=None) -> Environment:
    nbrs = {i: tuple((j, 1.0) for j in adj[i]) for i in adj}
    return Environment(swarm, StubBooks(), nbrs, horizon, RELEASES[release](),
                       links or IdealLinks())


def brief(log) -> list[tuple]:
    """The log as (kind, t, {agent: what is particular to it}), one entry per submission."""
    out = []
    for kind, msgs in log:
        m0 = next(iter(msgs.values()))
        detail = {}
        for i, m in msgs.items():
            if kind in ("Grant", "Schedule"):
                detail[i] = tuple(m.cotriggered)
            elif kind == "Fetch":
                detail[i] = tuple(m.targets)
            elif kind == "Apply":
                detail[i] = (m.t_sample_ns, tuple(m.use))
            elif kind == "PushStep":
                detail[i] = tuple(m.senders)
            else:
                detail[i] = ()
        out.append((kind, m0.t_ns if hasattr(m0, "t_ns") else m0.t0_ns, detail))
    return out


# ---------------------------------------------------------------------------- the environment
def test_events_come_out_by_time_then_phase_then_the_order_scheduled() -> None:
    seen: list[tuple[int, str]] = []

    class Recorder:
        def start(self, env):
            env.schedule(5, Planning(1))
            env.schedule(5, Sample(2))
            env.schedule(5, Sample(3))
            env.schedule(2, Control(1))

        def footprint(self, ev):
            return Footprint(frozenset((ev.agent,)))

        def handle(self, env, t, phase, events):
            seen.append((t, phase.name, tuple(e.agent for e in events)))

    env = env_of(ScriptedSwarm(lambda i, m: report(i)), {1: (), 2: (), 3: ()}, 100, "sequential")
    env.run(Recorder())
    assert seen == [(2, "CONTROL", (1,)), (5, "SAMPLE", (2, 3)), (5, "PLANNING", (1,))]
    # after each hand-off, everything before the earliest work still to do
    assert env.books.released == [5, 100]


def test_time_never_goes_back_and_an_earlier_phase_now_is_a_bounded_micro_step() -> None:
    class Pingpong:
        def start(self, env):
            env.schedule(3, Control(1))

        def footprint(self, ev):
            return Footprint(frozenset((1,)))

        def handle(self, env, t, phase, events):
            with pytest.raises(ClockError, match="before the current instant 3 ns"):
                env.schedule(2, Sample(1))
            # a push at t after a control event at t, and a control event after that push ...
            env.schedule(t, PushArrival(1, 1, 0) if phase == Phase.CONTROL else Control(1))

    env = env_of(ScriptedSwarm(lambda i, m: report(i)), {1: ()}, 100, "sequential")
    with pytest.raises(RunError, match="did not settle in 64 micro-steps"):
        env.run(Pingpong())
    with pytest.raises(RunError, match="agent 2 asked for t = 7 ns at t = 7 ns; expected a later"):
        env.later_instant(2, 7, 7)


# ---------------------------------------------------------------------------- the readiness rule
def st_select(pending: dict[int, int], adj, horizon: int = 100) -> list[list[int]]:
    """The groups conservative parallel release hands over first, of Sample events at
    ``pending`` with the self-triggered footprints (write i, read its neighbours)."""
    queue = [(t, 0, k, Sample(i)) for k, (i, t) in enumerate(sorted(pending.items()))]
    heapq.heapify(queue)
    fps = {i: Footprint(frozenset((i,)), frozenset(adj[i])) for i in adj}
    groups = ConservativeParallel().select(queue, horizon, lambda ev: fps[ev.agent], set(), set(), len(adj))
    return [sorted(it[3].agent for it in g) for g, _ in groups]


@pytest.mark.parametrize("pending, adj, expected", [
    ({1: 5, 2: 7, 3: 5}, PATH3, [[1], [3]]),         # both ends before the middle: together
    ({1: 5, 2: 5, 3: 9}, PATH3, [[1, 2]]),           # same-instant neighbours: one group, no 3
    ({1: 5, 2: 5, 3: 4}, PATH3, [[3]]),              # 2 waits for 3; 1 waits for 2, due with it
    ({1: 3, 2: 3, 3: 3}, PATH3, [[1, 2, 3]]),        # all at one instant, as sequentially
    ({1: 1, 2: 2, 3: 1, 4: 2}, RING4, [[1], [3]]),   # opposite corners of the ring
    ({1: 1, 2: 1, 3: 1, 4: 0}, RING4, [[4]]),        # 1 and 3 wait for 4; 2, due with them, waits too
    ({1: 100, 2: 7, 3: 100}, PATH3, [[2]]),          # at the horizon: never
])
def test_the_first_groups_are_those_no_earlier_neighbour_holds_back(pending, adj, expected) -> None:
    assert st_select(pending, adj) == expected


def test_every_group_has_the_earliest_instants_and_no_neighbours_at_different_ones() -> None:
    import random

    rng = random.Random(7)
    ring = {i: ((i - 2) % 12 + 1, i % 12 + 1) for i in range(1, 13)}
    for _ in range(300):
        pending = {i: rng.randrange(4) for i in ring}
        batch = [i for g in st_select(pending, ring) for i in g]
        first = min(pending.values())
        assert {i for i, t in pending.items() if t == first} <= set(batch)
        for i in batch:
            assert all(pending[j] >= pending[i] for j in ring[i])
            assert all(j in batch for j in ring[i] if pending[j] == pending[i])


def test_a_command_in_flight_holds_back_its_agents_and_their_readers_only() -> None:
    queue = [(9, 0, 0, Sample(3)), (9, 0, 1, Sample(4)), (9, 0, 2, Sample(6))]
    adj = {3: (2, 4), 4: (3, 5), 6: (5, 7)}
    fps = {i: Footprint(frozenset((i,)), frozenset(adj[i])) for i in adj}
    # agent 2's grant is in flight (writes 2, reads 1 and 3): 3 reads 2, 4 is read by 3 (held back
    # behind it), 6 neither
    got = ConservativeParallel().select(queue, 100, lambda ev: fps[ev.agent], {2}, {1, 3}, 8)
    assert [[it[3].agent for it in g] for g, _ in got] == [[6]]


def test_conservative_rounds_of_a_log_by_hand() -> None:
    # t=0: all three (one instant); then 2 at 3; then 1 and 3 at 5 together
    assert conservative_rounds({1: [0, 5], 2: [0, 3], 3: [0, 5]}, PATH3) == 3
    # 1, 3 at 2 together; 2 at 4; 1 at 6
    assert conservative_rounds({1: [0, 2, 6], 2: [0, 4], 3: [0, 2]}, PATH3) == 4


# ---------------------------------------------------------------------------- the protocols
def st_script(nexts: dict[int, list[int]]):
    """Answers a Grant with the agent's next instant (or nothing when a Schedule follows), a
    Schedule with it, from the agent's list of next instants."""
    it = {i: iter(v) for i, v in nexts.items()}

    def answer(i: int, m) -> wire.Report:
        if type(m) is wire.Grant and m.cotriggered:
            return report(i)
        return report(i, next(it[i]))
    return answer


def per_agent(log) -> dict[int, list[tuple]]:
    """Each agent's commands in the order it got them: (kind, t, what is particular to it)."""
    out: dict[int, list[tuple]] = {}
    for kind, msgs in log:
        for i, m in msgs.items():
            (_, _, detail), = brief([(kind, {i: m})])
            out.setdefault(i, []).append((kind, m.t_ns, detail[i]))
    return out


@pytest.mark.parametrize("release", ["sequential", "parallel"])
def test_self_triggered_ideal_commands(release: str) -> None:
    swarm = ScriptedSwarm(st_script({1: [5, 200], 2: [7, 200], 3: [6, 9, 200]}))
    env = env_of(swarm, PATH3, 100, release)
    env.run(SelfTriggeredIdeal(PATH3))
    # the same commands, each agent's in the same order, whatever the release
    assert per_agent(swarm.log) == {
        1: [("Grant", 0, (2,)), ("Schedule", 0, (2,)), ("Grant", 5, ())],
        2: [("Grant", 0, (1, 3)), ("Schedule", 0, (1, 3)), ("Grant", 7, ())],
        3: [("Grant", 0, (2,)), ("Schedule", 0, (2,)), ("Grant", 6, ()), ("Grant", 9, ())],
    }
    sent = [(k, sorted((i, m.t_ns) for i, m in msgs.items())) for k, msgs in swarm.log]
    if release == "sequential":
        assert sent[2:] == [("Grant", [(1, 5)]), ("Grant", [(3, 6)]), ("Grant", [(2, 7)]),
                            ("Grant", [(3, 9)])]
        assert env.handoffs == 6
    else:   # 1 at 5 and 3 at 6 read 2 (due at 7) and nothing else: one hand-off, one submission
        assert sent[2:] == [("Grant", [(1, 5), (3, 6)]), ("Grant", [(2, 7)]), ("Grant", [(3, 9)])]
        assert env.handoffs == 5


def test_the_ideal_protocol_refuses_an_instant_that_is_not_later() -> None:
    swarm = ScriptedSwarm(st_script({1: [5, 5], 2: [7], 3: [6]}))
    env = env_of(swarm, PATH3, 100, "sequential")
    with pytest.raises(RunError, match="agent 1 asked for t = 5 ns at t = 5 ns"):
        env.run(SelfTriggeredIdeal(PATH3))


def network_script(nexts: dict[int, list[int]]):
    """Fetch: the replies its agent received; Apply: the next instant from the list."""
    it = {i: iter(v) for i, v in nexts.items()}
    zn, zq = [0.0] * 3, [0.0]

    def answer(i: int, m) -> wire.Report:
        if type(m) is wire.Fetch:
            size = wire.encoded_size(wire.StateReply(RUN, m.t_ns, 1, zn, zq, zn))
            return report(i, messages=[message_wire(m.t_ns, j, i, KIND_REPLY, size) for j in m.targets])
        return report(i, next(it[i]))
    return answer


def delay_links(delay_s: float, **table) -> NetworkLinks:
    p = Problems()
    spec = read_network(p, {"delay": delay_s, **table}, 0, 3)
    assert not p
    return NetworkLinks(spec)


@pytest.mark.parametrize("release", ["sequential", "parallel"])
def test_self_triggered_through_a_network_commands(release: str) -> None:
    swarm = ScriptedSwarm(network_script({1: [10_000, 10**9], 2: [10**9], 3: [10**9]}))
    env = env_of(swarm, PATH3, 20_000, release, delay_links(1e-6))
    proto = SelfTriggeredNetwork(PATH3, timeout_ns=8_000, retries=0, n=3, q=1)
    env.run(proto)
    # queries at 0 arrive at 1 us (Fetch), replies at 2 us (Apply with what was answered at 1 us);
    # agent 1 again at 10 us
    assert sorted(brief(swarm.log), key=lambda c: (c[1], c[0])) == [
        ("Fetch", 1000, {1: (2,), 2: (1, 3), 3: (2,)}),
        ("Apply", 2000, {1: (0, (1000,)), 2: (0, (1000, 1000)), 3: (0, (1000,))}),
        ("Fetch", 11000, {1: (2,)}),
        ("Apply", 12000, {1: (10000, (11000,))}),
    ]
    queries = [m for _, _, ms in env.books.added for m in ms if m.kind == "query"]
    assert [(m.t_ns, m.sender, m.receiver, m.fate, m.arrival_ns) for m in queries] == [
        (0, 1, 2, "delivered", 1000), (0, 2, 1, "delivered", 1000), (0, 2, 3, "delivered", 1000),
        (0, 3, 2, "delivered", 1000), (10000, 1, 2, "delivered", 11000)]


def test_a_lost_reply_is_waited_for_until_the_timeout_then_resent() -> None:
    swarm = ScriptedSwarm(network_script({1: [10**9], 2: [10**9]}))
    adj = {1: (2,), 2: (1,)}
    env = env_of(swarm, adj, 30_000, "sequential",
                 delay_links(1e-6, outages=[{"agent": 2, "from": 0.0, "to": 5e-6}]))
    env.run(SelfTriggeredNetwork(adj, timeout_ns=8_000, retries=1, n=3, q=1))
    # every query and reply of agent 2 is lost until 5 us; the re-sends at the timeout (8 us)
    # get through: Fetch at 9 us, Apply at 10 us with what was answered then
    assert brief(swarm.log) == [("Fetch", 9000, {1: (2,), 2: (1,)}),
                                ("Apply", 10000, {1: (0, (9000,)), 2: (0, (9000,))})]
    resent = [m for _, _, ms in env.books.added for m in ms if m.resent]
    assert [(m.t_ns, m.sender) for m in resent] == [(8000, 1), (8000, 2)]


@pytest.mark.parametrize("release", ["sequential", "parallel"])
@pytest.mark.parametrize("ideal", [True, False])
def test_monitored_windows(release: str, ideal: bool) -> None:
    swarm = ScriptedSwarm(lambda i, m: report(i))
    links = IdealLinks() if ideal else delay_links(0.0, loss=0.0)
    if not ideal:   # every publication of the window, as the links carried it
        def answer(i, m, period=1000, nbrs=PATH3):
            def size(t):
                return wire.encoded_size(wire.Estimate(RUN, t, i, [0.0] * 3))
            return report(i, messages=[message_wire(t, i, j, "publication", size(t))
                                       for t in range(m.t0_ns, m.t1_ns, period) for j in nbrs[i]])
        swarm.answer = answer
    env = env_of(swarm, PATH3, 25_000, release, links)
    env.run(Monitored(PATH3, 1000, 1e-5, 3))
    assert [(k, m0.t0_ns, m0.t1_ns) for k, msgs in swarm.log for m0 in [msgs[1]]] == [
        ("Window" if ideal else "NetWindow", a, b) for a, b in [(0, 10000), (10000, 20000), (20000, 25000)]]
    if not ideal:   # a zero delay: each check uses the publication of that check
        assert swarm.log[1][1][2].use[:4] == [10000, 10000, 11000, 11000]


@pytest.mark.parametrize("release", ["sequential", "parallel"])
def test_predictive_pushes_then_control_then_plans(release: str) -> None:
    """Agent 1 pushes at t = 0 (reaching 2 at once); 2's control event pushes again (reaching
    1 and 3): a further push step of the instant, then the plans of everyone involved."""
    def answer(i: int, m) -> wire.Report:
        push = [message_wire(m.t_ns, i, j, KIND_PUSH, 40) for j in PATH3[i]]
        if type(m) is wire.PushStep:
            return report(i, messages=push if (i == 1 and m.t_ns == 0 and not m.senders) else [])
        if type(m) is wire.ControlStep:
            fire = i == 2 and m.t_ns == 0
            return report(i, events=[[0, "13", 1.0, 1.0, 0.0, -1, {}]] if fire else [],
                          messages=push if fire else [])
        return report(i, 50 if m.t_ns == 0 else 200)   # PlanStep
    swarm = ScriptedSwarm(answer)
    env = env_of(swarm, PATH3, 100, release)
    env.run(Predictive(PATH3))
    got = sorted(brief(swarm.log), key=lambda c: c[1])
    at0 = [(k, d) for k, t, d in got if t == 0]
    merged: dict[str, dict] = {}
    order = []
    for k, d in at0:   # the parallel release may split one step in two; the agents' work is the same
        if not order or order[-1] != k:
            order.append(k)
        merged.setdefault(k + str(order.count(k)), {}).update(d)
    assert order == ["PushStep", "ControlStep", "PushStep", "ControlStep", "PlanStep"]
    assert merged == {"PushStep1": {1: (), 2: (1,), 3: ()}, "ControlStep1": {1: (), 2: (), 3: ()},
                      "PushStep2": {1: (2,), 3: (2,)}, "ControlStep2": {1: (), 3: ()},
                      "PlanStep1": {1: (), 2: (), 3: ()}}
    assert {d for k, t, ds in got if t == 50 for d in ds} == {1, 2, 3}


def test_under_parallel_release_work_may_make_events_only_within_its_footprint() -> None:
    class Leaky:
        def start(self, env):
            env.schedule(0, Sample(1))

        def footprint(self, ev):
            return Footprint(frozenset((ev.agent,)), frozenset(PATH3[ev.agent]))

        def handle(self, env, t, phase, events):
            env.schedule(t + 5, Sample(3))   # agent 1's work making an event of agent 3

    env = env_of(ScriptedSwarm(lambda i, m: report(i)), PATH3, 100, "parallel")
    with pytest.raises(RunError, match=r"Sample\(agent=3\) \(writes \[3\], reads \[2\]\) was made by "
                                       r"work that writes \[1\] and reads \[2\]"):
        env.run(Leaky())
    env = env_of(ScriptedSwarm(lambda i, m: report(i)), PATH3, 100, "sequential")
    env.run(Leaky())      # one group at a time: nothing runs beside it, nothing to check


def test_conflict_components_are_those_of_the_pairwise_definition() -> None:
    """`release._components` joins footprints agent by agent; the groups are those of the
    definition taken pair by pair (one writes what the other writes or reads), on random
    footprints, in the same order."""
    import random

    from orchestrator.sim.release import Footprint, _components

    def pairwise(fps):
        groups: list[set[int]] = []
        for a, fa in enumerate(fps):
            hit = [g for g in groups if any(
                not fa.writes.isdisjoint(fps[b].writes | fps[b].reads)
                or not fps[b].writes.isdisjoint(fa.reads) for b in g)]
            merged = {a}.union(*hit)
            groups = [g for g in groups if g not in hit] + [merged]
        return sorted(sorted(g) for g in groups)

    rng = random.Random(1)
    for _ in range(2000):
        n_agents = rng.randint(4, 15)
        fps = [Footprint(frozenset(rng.sample(range(n_agents), rng.randint(0, 3))),
                         frozenset(rng.sample(range(n_agents), rng.randint(0, 4))))
               for _ in range(rng.randint(2, 12))]
        assert _components(fps) == pairwise(fps), fps
