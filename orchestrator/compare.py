"""Two runs side by side: messages per agent and in total, the saving of the second against the
first, triggers, settling times, final formation error, minimum inter-event time.

`compare_tallies` works on tallies objects (`count --json`, `RunResult.tallies()`), so
``run --rule both`` prints the same table as ``compare ET.mcap ST.mcap`` without reading
the logs back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SETTLING_KEYS = ("settling_5pct_D0", "settling_2pct_D0", "settling_5pct_peak", "settling_2pct_peak")


def saving_pct(base: float, other: float) -> float | None:
    """How much fewer ``other`` is than ``base``, in percent (None when base is 0)."""
    return 100.0 * (1.0 - other / base) if base else None


def _rule(t: dict[str, Any]) -> Any:
    """The rule of a tallies object (``strategy`` in those of older logs)."""
    return t.get("rule", t.get("strategy"))


def compare_tallies(a: dict[str, Any], b: dict[str, Any], labels: tuple[str, str] | None = None,
                    logs: tuple[str | None, str | None] = (None, None)) -> dict[str, Any]:
    """The comparison of run ``b`` against the baseline ``a`` (both tallies objects)."""
    if labels is None:
        la, lb = str(_rule(a)), str(_rule(b))
        if la == lb:
            la, lb = f"{la} (A)", f"{lb} (B)"
        labels = (la, lb)
    by_a = {x["id"]: x for x in a["agents"]}
    by_b = {x["id"]: x for x in b["agents"]}
    agents = []
    for i in sorted(set(by_a) | set(by_b)):
        xa, xb = by_a.get(i), by_b.get(i)
        ma = xa["messages"]["sent"] if xa else 0
        mb = xb["messages"]["sent"] if xb else 0
        agents.append({
            "id": i,
            "messages": [ma, mb],
            "saving_pct": saving_pct(ma, mb),
            "triggers": [xa["triggers"]["total"] if xa else 0, xb["triggers"]["total"] if xb else 0],
            "min_inter_event_s": [xa["inter_event"]["min_s"] if xa else None,
                                  xb["inter_event"]["min_s"] if xb else None],
        })
        for key in ("delivered", "lost", "resent"):   # under a network (None: that run had none)
            agents[-1][key] = [(x or {}).get("messages", {}).get(key) for x in (xa, xb)]
        agents[-1]["age_mean_s"] = [((x or {}).get("age_of_information") or {}).get("mean_s")
                                    for x in (xa, xb)]
        agents[-1]["age_max_s"] = [((x or {}).get("age_of_information") or {}).get("max_s")
                                   for x in (xa, xb)]
    ta, tb = a["totals"], b["totals"]
    sa, sb = a.get("settling") or {}, b.get("settling") or {}
    return {
        "runs": [{"label": labels[0], "rule": _rule(a), "log": logs[0], "horizon": a.get("horizon")},
                 {"label": labels[1], "rule": _rule(b), "log": logs[1], "horizon": b.get("horizon")}],
        "agents": agents,
        "totals": {
            "messages": [ta["messages"], tb["messages"]],
            "saving_pct": saving_pct(ta["messages"], tb["messages"]),
            "bytes": [ta.get("bytes"), tb.get("bytes")],
            "bytes_saving_pct": saving_pct(ta.get("bytes") or 0, tb.get("bytes") or 0),
            "triggers": [ta["triggers"], tb["triggers"]],
            **{key: [ta.get(key), tb.get(key)] for key in ("delivered", "lost", "resent")},
            "age_mean_s": [(ta.get("age_of_information") or {}).get("mean_s"),
                           (tb.get("age_of_information") or {}).get("mean_s")],
            "age_max_s": [(ta.get("age_of_information") or {}).get("max_s"),
                          (tb.get("age_of_information") or {}).get("max_s")],
        },
        "settling": {k: [sa.get(k), sb.get(k)] for k in SETTLING_KEYS},
        "D0": [sa.get("D0"), sb.get("D0")],
        "D_peak": [sa.get("D_peak"), sb.get("D_peak")],
        "D_final": [sa.get("D_final"), sb.get("D_final")],
        "min_inter_event_s": [a.get("min_inter_event_s"), b.get("min_inter_event_s")],
        "notes": [],
    }


def _scenario_differences(ma: dict, mb: dict) -> list[str]:
    """Top-level scenario sections that differ between two logs (the rule aside)."""
    sa, sb = ma.get("scenario"), mb.get("scenario")
    if not isinstance(sa, dict) or not isinstance(sb, dict):
        return []
    out = []
    for k in sorted(set(sa) | set(sb)):
        va, vb = sa.get(k), sb.get(k)
        if k == "run" and isinstance(va, dict) and isinstance(vb, dict):
            va = {x: y for x, y in va.items() if x not in ("rule", "strategy")}
            vb = {x: y for x, y in vb.items() if x not in ("rule", "strategy")}
        if va != vb:
            out.append(k)
    return out


def compare(path_a: str | Path, path_b: str | Path) -> dict[str, Any]:
    """Compare two logs (the first is the baseline); reads their tallies and scenarios.

    Each run's entry says ``completed``, ``virtual_time_reached_s`` and ``incomplete`` (the
    label ``incomplete: stopped at X s of Y s (...)`` or None); a run that did not complete is
    also named in ``notes``. A damaged log raises `LogError` (the comparison needs its records)."""
    from .log import open_log, tallies

    la, lb = open_log(path_a), open_log(path_b)
    ta, tb = tallies(la), tallies(lb)
    labels = None
    if _rule(ta) == _rule(tb):
        labels = (Path(path_a).stem, Path(path_b).stem)
        if labels[0] == labels[1]:
            labels = (str(path_a), str(path_b))
    out = compare_tallies(ta, tb, labels, (str(path_a), str(path_b)))
    for run, t in zip(out["runs"], (ta, tb)):
        run.update(completed=t.get("completed", True),
                   virtual_time_reached_s=t.get("virtual_time_reached_s"),
                   incomplete=t.get("incomplete"))
        if run["incomplete"]:
            out["notes"].append(f"{run['label']}: {run['incomplete']}")
    diff = _scenario_differences(la.metadata(), lb.metadata())
    if diff:
        out["notes"].append("the two runs are of different scenarios (they differ in "
                            + ", ".join(diff) + ")")
    return out
