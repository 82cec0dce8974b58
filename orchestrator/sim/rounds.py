"""The parallelism of a run, as data: how many rounds with a barrier between them its events
need under the readiness rule (`orchestrator.sim.release`), whatever the machine.

The run's events are replayed through the environment itself, under conservative parallel
release, by agents that answer at once (so every hand-off is a round: everything that may go
goes, and all of it comes back before the next).
"""

from __future__ import annotations

from .environment import Environment
from .events import Event, Phase, Sample
from .links import IdealLinks
from .release import ConservativeParallel, Footprint, union


def conservative_rounds(instants: dict[int, list[int]], adj: dict[int, tuple[int, ...]]) -> int:
    """The rounds the events of a run need, each event of agent i writing i and reading its
    neighbours (as a self-triggered grant does). From each agent's event instants in time order
    (its samples, t = 0 included), as a log holds them."""
    env = Environment(_AtOnce(), _NoBooks(), {i: tuple((j, 1.0) for j in adj[i]) for i in adj},
                      max((ts[-1] for ts in instants.values() if ts), default=0) + 1,
                      ConservativeParallel(), IdealLinks())
    env.run(_Replay(instants, adj))
    return env.handoffs


class _Replay:
    """Each agent's events at the instants given, one after the other."""

    def __init__(self, instants: dict[int, list[int]], adj: dict[int, tuple[int, ...]]) -> None:
        self.instants = instants
        self.at = dict.fromkeys(instants, 0)
        self.fp = {i: Footprint(frozenset((i,)), frozenset(adj[i])) for i in adj}

    def start(self, env: Environment) -> None:
        for i in sorted(self.instants):
            if self.instants[i]:
                env.schedule(self.instants[i][0], Sample(i))

    def footprint(self, event: Event) -> Footprint:
        return self.fp[event.agent]

    def handle(self, env: Environment, t: int, phase: Phase, events: list[Event]) -> None:
        agents = sorted(ev.agent for ev in events)
        fp = union(self.fp[i] for i in agents)

        def done(_reports: dict) -> None:
            for i in agents:
                self.at[i] += 1
                if self.at[i] < len(self.instants[i]):
                    env.schedule(self.instants[i][self.at[i]], Sample(i))

        env.command(dict.fromkeys(agents, b""), "replay", done, fp)


class _AtOnce:
    """Agents that answer every command at once, with nothing."""

    run_id = "replay"
    transport = "replay"

    def __init__(self) -> None:
        self._done: dict[int, None] = {}

    def submit(self, commands: dict[int, bytes], what: str) -> None:
        self._done.update(dict.fromkeys(commands))

    def collect(self) -> dict:
        out, self._done = self._done, {}
        return out


class _NoBooks:
    """Nothing is recorded."""

    verdict = None

    def settle(self) -> None:
        pass

    def release(self, upto_ns: int) -> None:
        pass
