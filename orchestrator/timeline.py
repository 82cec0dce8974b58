"""Where the wall time of a self-triggered event goes over Zenoh, from the marks of `agent.trace`.

An ST instant with one agent due is a chain: the orchestrator's grant crosses to the agent, which
queries its neighbours, they answer, it computes p_i and its next instant, and its report crosses
back; the next grant follows. `breakdown` cuts every such instant of a traced run into these steps
and gives each step's median in us. Steps that are Zenoh carrying bytes between processes are
``transport``, steps inside our processes ``python`` (hand-offs between threads included); the
neighbours' step is ``both`` (their 2-3 queries arrive one after another while they serve), and
the Python of one serve is given apart (``serve_us``).
"""

from __future__ import annotations

import statistics
from pathlib import Path

#: (name, first mark, second mark, kind): the chain of one instant, in order.
STEPS: tuple[tuple[str, str, str, str], ...] = (
    ("grant: orchestrator -> agent", "o0", "c0", "transport"),
    ("agent: command to its main thread", "c0", "c1", "python"),
    ("agent: decode, query payloads, 2-3 gets", "c1", "q0", "python"),
    ("queries: agent -> first neighbour", "q0", "s0", "transport"),
    ("neighbours: first query in .. last reply out", "s0", "s1", "both"),
    ("replies: last neighbour -> agent", "s1", "qr", "transport"),
    ("agent: p_i, next instant, report", "qr", "c2", "python"),
    ("agent: reply call", "c2", "c3", "python"),
    ("report: agent -> orchestrator", "c3", "ocb", "transport"),
    ("orchestrator: callback to main thread", "ocb", "om", "python"),
    ("orchestrator: record hand-off, next grant", "om", "next", "python"),
)


def read_marks(directory: str | Path) -> list[tuple[int, str, list[str]]]:
    """Every mark of every process of a traced run, in time order."""
    marks = []
    for path in Path(directory).glob("trace_*.txt"):
        for line in path.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2:
                marks.append((int(parts[0]), parts[1], parts[2:]))
    marks.sort(key=lambda m: m[0])
    return marks


def _instants(marks: list[tuple[int, str, list[str]]]) -> list[dict[str, int]]:
    """The first/last time of each mark between one grant and the next, for one-agent instants."""
    out: list[dict[str, int]] = []
    cur: dict[str, int] | None = None
    single = False
    for t, step, args in marks:
        if step == "o0":
            if cur is not None and single:
                cur["next"] = t
                out.append(cur)
            cur, single = {"o0": t}, args[:1] == ["1"]
            continue
        if cur is None:
            continue
        if step in ("c0", "c1", "q0", "c2", "c3", "s0", "ocb"):
            cur.setdefault(step, t)       # the first: the agent's, the first neighbour's
        elif step in ("s1", "qr"):
            cur[step] = t                 # the last neighbour's, the last reply
        elif step == "om" and args[:1] == ["reply"]:
            cur.setdefault("om", t)
    return out


def breakdown(directory: str | Path) -> dict:
    """Median us per step over the one-agent instants of a traced run, and the sums by kind."""
    marks = read_marks(directory)
    rows = [r for r in _instants(marks)
            if all(a in r and b in r and r[b] >= r[a] for _, a, b, _ in STEPS)]
    steps = []
    for name, a, b, kind in STEPS:
        vals = [(r[b] - r[a]) / 1000 for r in rows]
        steps.append({"step": name, "kind": kind,
                      "median_us": statistics.median(vals) if vals else None})
    total = [(r["next"] - r["o0"]) / 1000 for r in rows]
    serves = _serves(marks)
    sums = {k: sum(s["median_us"] or 0.0 for s in steps if s["kind"] == k) for k in ("transport", "python")}
    return {"instants": len(rows), "steps": steps,
            "transport_us": sums["transport"], "python_us": sums["python"],
            "serve_us": statistics.median(serves) if serves else None,
            "total_median_us": statistics.median(total) if total else None}


def _serves(marks: list[tuple[int, str, list[str]]]) -> list[float]:
    """us of each state query served (s0 .. s1 of the same agent)."""
    started: dict[str, int] = {}
    out = []
    for t, step, args in marks:
        if step == "s0" and args:
            started[args[0]] = t
        elif step == "s1" and args and args[0] in started:
            out.append((t - started.pop(args[0])) / 1000)
    return out
