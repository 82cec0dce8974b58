"""Text tables of runs: triggers per agent by condition (the paper's Tables 1 and 2), messages,
settling times, and the saving of one run against another."""

from __future__ import annotations

from typing import Any


def _fmt_s(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f} s"


def tally_table(t: dict[str, Any], title: str | None = None) -> str:
    """Per-agent table of a run's tallies (the object `count --json` prints)."""
    agents = t["agents"]
    conds = list(t.get("conditions") or sorted({c for a in agents for c in a["triggers"]["by_condition"]}))
    ids = [a["id"] for a in agents]
    widest = max([len(str(a["messages"]["bytes_sent"])) for a in agents] + [5])
    w = widest + 1
    head = f"{'agent':<28}" + "".join(f"{i:>{w}}" for i in ids) + f"{'total':>{w + 2}}"
    lines = [title or f"strategy {t.get('strategy')}", head]

    def row(label: str, vals: list[int]) -> str:
        return f"{label:<28}" + "".join(f"{v:>{w}}" for v in vals) + f"{sum(vals):>{w + 2}}"

    for c in conds:
        lines.append(row(f"triggers under ({c})", [a["triggers"]["by_condition"].get(c, 0) for a in agents]))
    lines.append(row("triggers, total", [a["triggers"]["total"] for a in agents]))
    lines.append(row("messages sent", [a["messages"]["sent"] for a in agents]))
    lines.append(row("messages received", [a["messages"]["received"] for a in agents]))
    lines.append(row("bytes sent", [a["messages"]["bytes_sent"] for a in agents]))
    mins = [a["inter_event"]["min_s"] for a in agents]
    lines.append(f"{'min inter-event (ms)':<28}" + "".join(
        f"{(m * 1e3 if m is not None else float('nan')):>{w}.3f}" for m in mins))
    return "\n".join(lines)


def run_summary(result: Any) -> str:
    """Tables and figures of one finished run (`simulation.RunResult`)."""
    s = result.settling
    t = result.tallies()
    lines = [tally_table(t, f"== {result.strategy} over {result.transport}: {result.path}"),
             f"formation error D(t) = max ||z_i - z_j||: D(0) = {s.get('D0', float('nan')):.4g}, "
             f"peak {s.get('D_peak', float('nan')):.4g} at {s.get('t_peak', float('nan')):.3f} s, "
             f"final {s.get('D_final', float('nan')):.3g}",
             f"settling time: 5% of D(0) {_fmt_s(s.get('settling_5pct_D0'))}, 2% of D(0) "
             f"{_fmt_s(s.get('settling_2pct_D0'))}; 5% of peak {_fmt_s(s.get('settling_5pct_peak'))}, "
             f"2% of peak {_fmt_s(s.get('settling_2pct_peak'))}",
             f"observed minimum inter-event time {_fmt_s(result.min_inter_event_s)}; "
             f"wall time {result.wall_time_s:.2f} s; events {result.total_triggers}, "
             f"messages {result.total_messages}"]
    return "\n".join(lines)


def saving_line(et: Any, st: Any) -> str:
    """Messages of ST against ET."""
    m_et, m_st = et.total_messages, st.total_messages
    pct = 100.0 * (1 - m_st / m_et) if m_et else float("nan")
    return (f"messages: {st.strategy} {m_st} vs {et.strategy} {m_et}: {st.strategy} saves {pct:.1f}% "
            f"({m_et - m_st} fewer)")
