"""The [graph] table of a scenario: explicit edges or a named family, at most MAX_AGENTS nodes,
connected (Assumption 1); read by `read_graph` (see `orchestrator.scenario_tables`)."""

from __future__ import annotations

from orchestrator import graph_families, graphs
from orchestrator.graphs import Graph, GraphError
from orchestrator.scenario_limits import MAX_AGENTS, ONE_AGENT
from orchestrator.validate import Problems, integer, toml_text

__all__ = ["FAMILY_KEYS", "read_graph"]

_FAMILY_PARAMS = {
    "ring": (),
    "ring_chords": ("chords", "step"),
    "path": (),
    "star": (),
    "complete": (),
    "random_connected": ("seed", "max_degree", "extra_edges"),
    # orchestrator.graph_families; the drawn ones default their seed to initial.seed
    "random_geometric": ("seed", "radius"),
    "knn": ("seed", "k", "mutual"),
    "delaunay": ("seed",),
    "watts_strogatz": ("seed", "k", "p"),
    "random_regular": ("seed", "d"),
    "grid": ("rows", "cols"),
}
#: Every parameter key of a family (the keys of [graph] besides n, edges, family).
FAMILY_KEYS = tuple(dict.fromkeys(k for keys in _FAMILY_PARAMS.values() for k in keys))


def read_graph(p: Problems, g: dict, present: bool, default_seed: int | None = None
               ) -> Graph | None:
    """[graph]: explicit edges (1-based, optional weights, optional n) or a family with n; at
    most MAX_AGENTS nodes; connected (Assumption 1). ``default_seed`` (the scenario's
    initial.seed) seeds a drawn family of orchestrator.graph_families without graph.seed."""
    if not present:
        return None
    n = None
    if "n" in g:
        n = integer(p, "graph.n", g["n"], 1)
        if n is not None and n > MAX_AGENTS:
            p.add("graph.n", g["n"], f"expected at most {MAX_AGENTS} agents")
            return None
        if n == 1:
            p.add("graph.n", 1, ONE_AGENT)
            return None
    if "edges" in g and "family" in g:
        p.add("graph", g, "expected either graph.edges or graph.family, not both")
        return None
    if "edges" in g:
        graph = _graph_edges(p, g, n)
    elif "family" in g:
        graph = _graph_family(p, g, n, default_seed)
    else:
        p.add("graph", g, "expected graph.edges (with optional n) or graph.family with n")
        return None
    if graph is None:
        return None
    if not graph.is_connected():
        comps = graph.components()
        p.add("graph", g,
              f"is not connected (Assumption 1): {len(comps)} components "
              f"{'; '.join(str(c) for c in comps[:5])}")
        return None
    return graph


def _graph_edges(p: Problems, g: dict, n: int | None) -> Graph | None:
    for key in FAMILY_KEYS:
        if key in g:
            p.add(f"graph.{key}", g[key], "only with graph.family")
    edges = g["edges"]
    if not isinstance(edges, list):
        p.add("graph.edges", edges, "expected a list of [i, j] or [i, j, w]")
        return None
    # every bad edge, each with all that is wrong with it (graphs.edge_problems); nodes up to
    # graph.n, or up to MAX_AGENTS when n is left to the edges
    bad = graphs.edge_problems(n if n is not None else MAX_AGENTS,
                               [e if isinstance(e, list) else None for e in edges])
    for k, what in bad:
        p.add(f"graph.edges[{k}]", edges[k], what)
    if bad:
        return None
    if n is None:
        n = max((max(e[0], e[1]) for e in edges), default=None)
        if n is None:
            p.add("graph", g, "expected graph.n or at least one edge")
            return None
    try:
        return graphs.from_edges(n, [tuple(e) for e in edges])
    except GraphError as exc:
        p.add("graph.edges", edges, str(exc))
        return None


def _graph_family(p: Problems, g: dict, n: int | None, default_seed: int | None = None
                  ) -> Graph | None:
    fam = g["family"]
    if not isinstance(fam, str) or fam not in _FAMILY_PARAMS:
        p.add("graph.family", fam, f"expected one of {', '.join(graphs.FAMILIES)}")
        return None
    if n is None and fam == "grid" and "n" not in g:
        rows, cols = g.get("rows"), g.get("cols")
        if all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (rows, cols)):
            n = rows * cols  # type: ignore[operator]
            if n > MAX_AGENTS:
                p.add("graph", g, f"has rows x cols = {n} agents; expected at most {MAX_AGENTS}")
                return None
        else:
            for key in ("rows", "cols"):
                if key not in g:
                    p.add(f"graph.{key}", None, "missing; expected an integer >= 1 for family \"grid\"")
                else:
                    integer(p, f"graph.{key}", g[key], 1)
            return None
    if n is None:
        if "n" not in g:
            p.add("graph.n", None, f"missing; expected the number of agents for family {toml_text(fam)}")
        return None
    params = {}
    for key in FAMILY_KEYS:
        if key in g:
            if key not in _FAMILY_PARAMS[fam]:
                p.add(f"graph.{key}", g[key], f"not a parameter of family {toml_text(fam)}")
            else:
                params[key] = g[key]
    if fam == "grid" and not {"rows", "cols"} <= set(params):
        p.add("graph", g, "expected graph.rows and graph.cols for family \"grid\"")
        return None
    if fam in graph_families.DRAWN and "seed" not in params:
        if default_seed is None:
            p.add("graph.seed", None, f"missing; expected a seed (an integer >= 0) for family "
                                      f"{toml_text(fam)}, here or as initial.seed")
            return None
        params["seed"] = default_seed
    if fam == "random_connected" and "seed" not in g:
        p.add("graph.seed", None, "missing; expected a seed for family \"random_connected\"")
        return None
    if fam == "ring_chords" and not params:
        p.add("graph", g, "expected graph.chords or graph.step for family \"ring_chords\"")
        return None
    try:
        return graphs.family(fam, n, **params)
    except GraphError as exc:
        # name the parameter the message is about (graphs' messages start with "step = ...")
        msg = str(exc)
        where = next((f"graph.{key}" for key in params if msg.startswith(f"{key} =")), None)
        if where is None and "chords" in params:
            where = "graph.chords"  # the chords are the only other input of the family
        p.add(where or "graph", params[where[6:]] if where else g, msg)
        return None
