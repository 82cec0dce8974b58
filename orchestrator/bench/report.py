"""The report of a bench run: the machine it ran on, the figures against their targets, and the
readable table (``--json`` prints the same results as one JSON object instead).

The table has one block per section, in the order they run: (a) raw Zenoh, (b) paper ST, (f) one
ST event step by step, (c) start-up, (d) ET, (e) scale, (g) grants, then the targets. Every figure is shown
as ``median [min-max]`` over the repeats, so the spread of a loaded machine stays visible.
"""

from __future__ import annotations

import os
from typing import Any

#: The targets the figures are held to.
TARGET_READY_S = {32: 1.5, 64: 3.0}
TARGET_ST_RATIO = 1.3
TARGET_INPROCESS_EVENTS_PER_S = 10_000
#: Parallel grants over Zenoh: wall per event at most this many times the CPU floor (paper) ...
TARGET_PARALLEL_CPU_FLOOR = 1.15
#: ... and events/s at least these many times the sequential order's.
TARGET_SPEEDUP = {"paper": 1.4, "ring64": 1.6}


# --------------------------------------------------------------------------- machine and targets
def loadavg() -> list[float] | None:
    """The load averages (1, 5, 15 min), rounded; None where the system has none."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    import platform

    try:
        from importlib.metadata import version

        zv = version("eclipse-zenoh")
    except Exception:  # noqa: BLE001 - informative only
        zv = None
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
            "zenoh": zv, "loadavg_start": loadavg()}


def _target(value: float | None, op: str, limit: float) -> dict[str, Any]:
    """One figure against its target: ``op`` is "<=" (at most) or ">=" (at least)."""
    met = None if value is None else (value <= limit if op == "<=" else value >= limit)
    return {"value": value, "target": f"{op} {limit}", "met": met}


def targets(out: dict[str, Any]) -> dict[str, Any]:
    """The figures held to a target: value (median), target and whether it is met (None: not
    measured, e.g. N = 32 and 64 are not started by --quick)."""
    ready = {r["n"]: r["ready_s"]["median"] for r in out["startup"] if r["launcher"] == "fork"}
    t = {f"ready_{n}_s": _target(ready.get(n), "<=", limit) for n, limit in TARGET_READY_S.items()}
    t["st_zenoh_ratio"] = _target(out["paper_st"]["zenoh"]["ratio_to_reference"]["median"],
                                  "<=", TARGET_ST_RATIO)
    t["inprocess_events_per_s"] = _target(out["paper_st"]["inprocess"]["events_per_s"]["median"],
                                          ">=", TARGET_INPROCESS_EVENTS_PER_S)
    g = out.get("grants")
    if g:
        t["parallel_to_cpu_floor"] = _target((g["paper"].get("ratio_to_cpu_floor") or {}).get("median"),
                                             "<=", TARGET_PARALLEL_CPU_FLOOR)
        for name, limit in TARGET_SPEEDUP.items():
            t[f"speedup_{name}"] = _target(g[name]["speedup"]["median"], ">=", limit)
    return t


# --------------------------------------------------------------------------- the table
def _fmt(s: dict[str, Any] | None, scale: float = 1.0, digits: int = 3) -> str:
    """``median [min-max]`` of a stat (just the median when there is one value)."""
    if s is None or s.get("median") is None:
        return "-"
    m = s["median"] * scale

    def g(x: float) -> str:
        return f"{x:.{digits}g}"

    if s.get("n", 1) <= 1 or s["min"] == s["max"]:
        return g(m)
    return f"{g(m)} [{g(s['min'] * scale)}-{g(s['max'] * scale)}]"


def _table(headers: list[str], rows: list[list[str]]) -> str:
    """Left-aligned columns under a header line and a rule."""
    w = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(headers)]
    line = "  ".join(h.ljust(w[k]) for k, h in enumerate(headers))
    out = [line, "  ".join("-" * x for x in w)]
    out += ["  ".join(c.ljust(w[k]) for k, c in enumerate(r)) for r in rows]
    return "\n".join(out)


def _header(res: dict[str, Any]) -> str:
    cfg, m = res["settings"], res["machine"]
    return (f"formation-cosim bench: repeat {cfg['repeat']}{' (quick)' if cfg['quick'] else ''}, "
            f"{m['cpus']} CPUs, Python {m['python']}, zenoh {m['zenoh']}, "
            f"load average {m['loadavg_start']} -> {m.get('loadavg_end')}; "
            f"figures: median [min-max] over the repeats")


def _zenoh(res: dict[str, Any]) -> str:
    z = res["zenoh"]
    rows = [[label, _fmt(z[key]["median"]), _fmt(z[key]["p10"]), _fmt(z[key]["p90"])]
            for label, key in (("grant round trip (router session -> client), FIFO handler", "grant_rtt_us"),
                               ("  same, callback + queue as ZenohSwarm.command", "grant_rtt_callback_us"),
                               ("client round trip (client -> router -> client)", "client_rtt_us"),
                               ("fan-out to 3 neighbours (client, 3 gets at once)", "fanout3_us"))]
    rows.append(["reference = grant round trip + fan-out", _fmt(z["reference_us"]), "", ""])
    rows.append(["  with the client round trip instead", _fmt(z["reference_client_us"]), "", ""])
    if z["cpu_us"]["reference"] is not None:
        rows.append(["CPU time of all processes per grant round trip", _fmt(z["cpu_us"]["grant"]), "", ""])
        rows.append(["  per fan-out; reference (grant + fan-out)",
                     f"{_fmt(z['cpu_us']['fanout3'])}; {_fmt(z['cpu_us']['reference'])}", "", ""])
    return (f"(a) raw Zenoh, {z['samples']} samples of {z['payload_bytes']} B each, us\n"
            + _table(["", "median", "p10", "p90"], rows))


def _paper_st(res: dict[str, Any]) -> str:
    p, cpus = res["paper_st"], res["machine"]["cpus"]
    rows = []
    for tr in ("zenoh", "inprocess"):
        f = p[tr]
        rows.append([tr, str(f["events"]), str(f["messages"]), _fmt(f["wall_s"]), _fmt(f["loop_s"]),
                     _fmt(f["events_per_s"]), _fmt(f["messages_per_s"]), _fmt(f["us_per_event"]),
                     _fmt(f.get("ratio_to_reference")) if tr == "zenoh" else "-"])
    text = (f"(b) paper scenario, ST, horizon {p['horizon_s']:g} s (events = samples incl. t = 0; "
            f"per event = loop time / events; reference {p['reference_us']:.0f} us)\n"
            + _table(["transport", "events", "messages", "wall s", "loop s", "events/s",
                      "messages/s", "us/event", "/ reference"], rows)
            + f"\nZenoh cost per event / (client round trip + fan-out, {p['reference_client_us']:.0f} us): "
              f"{_fmt(p['zenoh']['ratio_to_reference_client'])}"
            + f"\nZenoh cost per event / in-process: {_fmt(p['zenoh_over_inprocess'])}"
            + f"\nZenoh minus in-process per event (what the transport adds): "
              f"{_fmt(p['transport_us_per_event'])} us = {_fmt(p['transport_ratio_to_reference'])} x reference")
    c = p["zenoh"]["cpu_us_per_event"]
    if c["total"] is not None and "cpu_floor_us" in p["zenoh"]:
        text += (f"\nCPU per event over Zenoh, us: orchestrator and its router {_fmt(c['orchestrator'])}, "
                 f"agents {_fmt(c['agents'])}, total {_fmt(c['total'])}; on {cpus} CPUs no event "
                 f"can take less than {_fmt(p['zenoh']['cpu_floor_us'])} us = "
                 f"{_fmt(p['zenoh']['cpu_floor_ratio_to_reference'])} x reference (CPU of the reference: "
                 f"{_fmt(res['zenoh']['cpu_us']['reference'])} us)")
    ci = p["inprocess"]["cpu_us_per_event"]
    if ci["total"] is not None:
        text += f"\nCPU per event in-process, us: {_fmt(ci['total'])}"
    fl = p["inprocess_floor"]
    return text + (f"\nIn-process floor, the same records and wire messages made alone, us per event: MCAP "
                   f"{_fmt(fl['recording_us'])} + msgpack {_fmt(fl['wire_us'])} = {_fmt(fl['total_us'])}, "
                   f"at most {_fmt(fl['max_events_per_s'])} events/s with no model at all")


def _event_steps(res: dict[str, Any]) -> str | None:
    f = res.get("event_steps")
    if not f:
        return None
    rows = [[st["step"], st["kind"], _fmt(st["median_us"])] for st in f["steps"]]
    return (f"(f) one ST event over Zenoh, step by step (paper, horizon {f['horizon_s']:g} s, "
            f"{f['instants']} one-agent instants traced; medians in us)\n"
            + _table(["step", "kind", "us"], rows)
            + f"\ntransport steps {_fmt(f['transport_us'])} us (reference {f['reference_us']:.0f}), "
              f"python steps {_fmt(f['python_us'])} us, one neighbour's serve {_fmt(f['serve_us'])} us; "
              f"chain median {_fmt(f['total_median_us'])} us, this run {_fmt(f['us_per_event'])} us/event")


def _startup(res: dict[str, Any]) -> str:
    rows = [[str(r["n"]), r["launcher"], _fmt(r["ready_s"]), _fmt(r["ready_ms_per_agent"]),
             _fmt(r["pss_mib_per_agent"]), _fmt(r["rss_mib_per_agent"])] for r in res["startup"]]
    return ("(c) agent start-up (ZenohSwarm.start: spawn, liveliness, Init answered) and memory per agent\n"
            + _table(["N", "launcher", "ready s", "ms/agent", "PSS MiB", "RSS MiB"], rows))


def _et(res: dict[str, Any]) -> str:
    e = res["et"]
    rows = [[tr, str(e[tr]["triggers"]), str(e[tr]["messages"]), _fmt(e[tr]["loop_s"]),
             _fmt(e[tr]["us_per_check"]), _fmt(e[tr]["us_per_agent_check"]), _fmt(e[tr]["messages_per_s"])]
            for tr in ("zenoh", "inprocess")]
    return (f"(d) paper scenario, ET, horizon {e['horizon_s']:g} s = {e['checks']} monitoring checks "
            f"of {e['agents']} agents\n"
            + _table(["transport", "triggers", "messages", "loop s", "us/check", "us/agent-check",
                      "messages/s"], rows))


def _scale(res: dict[str, Any]) -> str:
    s = res["scale"]
    rows = [[str(r["n"]), r["scenario"], r["transport"], str(r["events"]), str(r["messages"]),
             _fmt(r["wall_s"]), _fmt(r["loop_s"]), _fmt(r["us_per_event"]), _fmt(r["events_per_s"])]
            for r in s["rows"]]
    lines = [f"(e) scale: ST, horizon {s['horizon_s']:g} s, against N\n"
             + _table(["N", "scenario", "transport", "events", "messages", "wall s", "loop s",
                       "us/event", "events/s"], rows)]
    ev = s["events"]
    for tr in ("zenoh", "inprocess"):
        x = ev[tr]
        lines.append(f"against events ({tr}, {ev['scenario']} ST, horizons {ev['horizons_s'][0]:g} and "
                     f"{ev['horizons_s'][1]:g} s): events {x['events'][0]} -> {x['events'][1]} "
                     f"(x{x['event_ratio']:.3g}), loop time x{_fmt(x['wall_ratio'])}, "
                     f"(time ratio) / (event ratio) = {_fmt(x['linearity'])} (1 = linear in events)")
    return "\n".join(lines)


def _grants(res: dict[str, Any]) -> str | None:
    g = res.get("grants")
    if not g:
        return None
    rows, proj = [], []
    for name in ("paper", "ring64"):
        f = g[name]
        rows.append([name, f"{f['horizon_s']:g}", str(f["events"]), str(f["rounds"]["sequential"]),
                     str(f["rounds"]["parallel"]), str(f["rounds"]["conservative"]),
                     f"{f['events_per_round']:.2f}",
                     _fmt(f["us_per_event"]["sequential"]), _fmt(f["us_per_event"]["parallel"]),
                     _fmt(f["speedup"]), _fmt(f.get("cpu_floor_us")), _fmt(f.get("ratio_to_cpu_floor"))])
        p = f.get("projection")
        if p:
            proj.append(f"{name}: " + ", ".join(f"{k} cores {v:.0f}" for k, v in p["us_per_event"].items())
                        + f" us/event (sequential {p['sequential_us_per_event']:.0f} us/event, "
                          f"CPU {p['cpu_us_per_event']:.0f} us/event)")
    text = (f"(g) grants over Zenoh, sequential then parallel in each repeat (ST; speed-up = events/s "
            f"parallel / sequential; CPU floor = CPU of all processes per event / {g['cpus']} CPUs; "
            f"batches par = grant batches sent without a barrier; rounds = conservative rounds with "
            f"one, the run's parallelism)\n"
            + _table(["scenario", "horizon s", "events", "rounds seq", "batches par", "rounds",
                      "events/round",
                      "us/event seq", "us/event par", "speed-up", "CPU floor us", "par / floor"], rows))
    if proj:
        text += ("\nprojection (a model, not a measurement: events/round at a time at the sequential "
                 "cost each, unless the CPU per event over k cores is more):\n  " + "\n  ".join(proj))
    return text


#: How the targets table names each figure.
TARGET_NAMES = {"ready_32_s": "N = 32 agents ready, s", "ready_64_s": "N = 64 agents ready, s",
                "st_zenoh_ratio": "ST over Zenoh per event / reference",
                "inprocess_events_per_s": "ST in-process events/s",
                "parallel_to_cpu_floor": "paper ST over Zenoh, parallel per event / CPU floor",
                "speedup_paper": "paper ST over Zenoh, parallel / sequential events/s",
                "speedup_ring64": "ring64 ST over Zenoh, parallel / sequential events/s"}


def _targets(res: dict[str, Any]) -> str:
    rows = []
    for k, t in res["targets"].items():
        v = t["value"]
        rows.append([TARGET_NAMES.get(k, k), "-" if v is None else f"{v:.4g}", t["target"],
                     "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")])
    return "targets\n" + _table(["figure", "median", "target", ""], rows)


def format_report(res: dict[str, Any]) -> str:
    """The readable report: one table per section, figures as ``median [min-max]`` over repeats."""
    parts = [_header(res), _zenoh(res), _paper_st(res), _event_steps(res), _startup(res), _et(res),
             _scale(res), _grants(res), _targets(res), f"bench took {res['elapsed_s']:.0f} s"]
    return "\n\n".join(p for p in parts if p is not None)
