"""The costly tables of a scenario read once per content (`orchestrator.content_memo`).

Building a scenario checks its model (ranks, PBH tests), places or checks its observer, computes
its graph's Laplacian eigenvalues and checks its formation's condition (15) on a grid of every
agent and instant: most of the time `orchestrator.scenario.load_scenario` takes. A sweep builds
two scenarios per cell whose [model], [observer], [graph] and [formation] tables are the same,
so each ``kept_<table>`` here reads its table with `orchestrator.scenario_tables` the first time
and gives the same result back for a table of equal content and equal inputs (everything the
reader uses is in the key). A table read with problems is read again each time, so its
problems are always those of the values given. The results are immutable (arrays read-only,
`Graph` and `Formation` frozen), so one can serve many scenarios.
"""

from __future__ import annotations

import numpy as np

from orchestrator.content_memo import ContentMemo, array_key, content_key, memo_reader
from orchestrator.formation import Formation
from orchestrator.graphs import Graph
from orchestrator.scenario_tables import Model, read_formation, read_graph, read_model, read_observer
from orchestrator.validate import Problems

__all__ = ["MEMOS", "clear", "kept_formation", "kept_graph", "kept_model", "kept_observer"]

_MODEL = ContentMemo()
_OBSERVER = ContentMemo()
_GRAPH = ContentMemo()
_FORMATION = ContentMemo()
#: The memos by table, for tests and `clear`.
MEMOS = {"model": _MODEL, "observer": _OBSERVER, "graph": _GRAPH, "formation": _FORMATION}


def clear() -> None:
    """Forget every table read."""
    for memo in MEMOS.values():
        memo.clear()


def _frozen(a: np.ndarray | None) -> np.ndarray | None:
    if a is not None:
        a.setflags(write=False)
    return a


def _read_model(p: Problems, model: dict, present: bool) -> Model:
    m = read_model(p, model, present)
    return Model(_frozen(m.A), _frozen(m.B), _frozen(m.C), m.observable)


def kept_model(p: Problems, model: dict, present: bool) -> Model:
    """`read_model`, kept by the table's content."""
    return memo_reader(_MODEL, lambda: (content_key(model), present), _read_model, p,
                       model, present)


def _read_observer(p: Problems, obs: dict, present: bool, model: Model) -> tuple:
    G, poles = read_observer(p, obs, present, model)
    return _frozen(G), poles


def kept_observer(p: Problems, obs: dict, present: bool, model: Model) -> tuple:
    """`read_observer`, kept by the table's content and the model's A, C and observability."""
    return memo_reader(
        _OBSERVER,
        lambda: (content_key(obs), present, array_key(model.A), array_key(model.C),
                 model.observable),
        _read_observer, p, obs, present, model)


def kept_graph(p: Problems, g: dict, present: bool, default_seed: int | None = None
               ) -> Graph | None:
    """`read_graph`, kept by the table's content (and the default seed, which only a family
    reads)."""
    return memo_reader(
        _GRAPH,
        lambda: (content_key(g), present, default_seed if "family" in g else None),
        read_graph, p, g, present, default_seed)


def kept_formation(p: Problems, t: dict, present: bool, model: Model, N: int | None,
                   horizon: float | None, h_dot_known) -> Formation | None:
    """`read_formation`, kept by the table's content, the model's A and B, the number of
    agents, the horizon checked and the h_dot texts known."""
    return memo_reader(
        _FORMATION,
        lambda: (content_key(t), present, array_key(model.A), array_key(model.B),
                 content_key(N), content_key(horizon),
                 content_key(tuple(h_dot_known) if h_dot_known is not None else None)),
        read_formation, p, t, present, model, N, horizon, h_dot_known)
