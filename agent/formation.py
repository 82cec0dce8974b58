"""h_i(t) of every agent of a formation, from its expressions, cached by (agent, instant).

An event of agent i at t needs h_i(t) and the h_j(t) of the neighbours that answered it, and each
neighbour computed its own h_j(t) to answer: the same values, several times per event. One
`Formation` per (expressions, N) is shared by the agent cores of a process while any of them
lives (the agents of an in-process run), so each value is computed once while it is in the
cache. The values are pure functions of (expressions, N, i, t): the cache never changes a result.
"""

from __future__ import annotations

import threading
import weakref
from typing import Callable

import numpy as np

from .expressions import bind_all, parse

#: Values kept per formation before the cache starts over (a value is reused within the event
#: that computed it: a neighbour's h_j(t) by the agent it answered).
CACHE_SIZE = 4096

_SHARED: weakref.WeakValueDictionary[tuple[tuple[str, ...], int], "Formation"] = weakref.WeakValueDictionary()
_lock = threading.Lock()


class Formation:
    """h_i(t) for agents 1..N of the formation ``texts`` (one expression per state component)."""

    def __init__(self, texts: tuple[str, ...], n_agents: int) -> None:
        self.exprs = tuple(parse(s) for s in texts)
        self.n_agents = n_agents
        self._of: dict[int, Callable[[float], list[float]]] = {}   # agent -> its bound h
        self._cache: dict[tuple[int, int], np.ndarray] = {}

    @classmethod
    def shared(cls, texts: tuple[str, ...], n_agents: int) -> "Formation":
        """The `Formation` of ``texts`` and ``n_agents`` of this process (made on first use)."""
        key = (tuple(texts), n_agents)
        with _lock:
            f = _SHARED.get(key)
            if f is None:
                f = _SHARED[key] = cls(key[0], n_agents)
        return f

    def h(self, i: int, t_ns: int) -> np.ndarray:
        """h_i(t) at ``t_ns`` (read-only: it is shared)."""
        key = (i, t_ns)
        v = self._cache.get(key)
        if v is None:
            fn = self._of.get(i)
            if fn is None:
                fn = self._of[i] = bind_all(self.exprs, i, self.n_agents)
            v = np.array(fn(t_ns / 1e9))
            v.setflags(write=False)
            if len(self._cache) >= CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = v
        return v
