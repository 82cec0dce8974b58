"""The boundary search's report: one line per probe and per finished search, the table of
boundaries with the medians per rule and their ratio to the certificate, and the JSON form
(what `sweep --find-boundary` prints; the search itself is `orchestrator.sweep.boundary`)."""

from __future__ import annotations

import statistics
from typing import Iterable, Sequence

from .bisection import BELOW, FOUND
from .boundary import DIVERGED, SEARCHABLE, SETTLES, UNSETTLED, Boundary, Probe

# ------------------------------------------------------------------------------- the report
def _fmt(v: float | None, unit: str) -> str:
    if v is None:
        return "-"
    if unit == "s":
        return f"{v * 1e3:.4g} ms"
    return f"{v:.4g}" + (f" {unit}" if unit else "")


def format_probe(rule: str, seed: int | None, params: dict, p: Probe, parameter: str) -> str:
    """One progress line: ``st seed 0 network.delay = 7.6 ms: settles (1.31 s)``."""
    unit = SEARCHABLE[parameter].unit
    fixed = "".join(f" {k}={v:g}" for k, v in params.items())
    what = {SETTLES: f"settles ({p.settling_s:.3f} s)" if p.settling_s is not None else "settles",
            UNSETTLED: "does not settle" + (f" (D_final {p.D_final:.3g})" if p.D_final is not None else ""),
            DIVERGED: f"diverges at {p.diverged_at:.3f} s" if p.diverged_at is not None else "diverges"}
    return f"{rule} seed {seed}{fixed} {parameter} = {_fmt(p.value, unit)}: {what[p.outcome]}"


def format_done(b: Boundary) -> str:
    """The line that ends a search: ``st seed 0: network.delay boundary 7.6 ms [7.3 ms, 8 ms], 9 runs``."""
    unit = SEARCHABLE[b.parameter].unit
    fixed = "".join(f" {k}={v:g}" for k, v in b.params.items())
    br = b.bracket
    where = f" [{_fmt(br[0], unit)}, {_fmt(br[1], unit)}]" if br else ""
    return (f"{b.rule} seed {b.seed}{fixed}: {b.parameter} boundary {_where(b, unit)}{where}, "
            f"{b.runs} runs")


def _where(b: Boundary, unit: str) -> str:
    if b.status == FOUND:
        return _fmt(b.value, unit) + (" (non-monotone)" if b.non_monotone else "")
    s = f"< {_fmt(b.lo, unit)}" if b.status == BELOW else f"> {_fmt(b.hi, unit)}"
    return s + (" (non-monotone)" if b.non_monotone else "")


def format_table(bs: Sequence[Boundary]) -> str:
    """The boundaries: one line per (parameters, rule, seed), then the median per rule."""
    return "\n".join(table_lines(bs))


def table_lines(bs: Sequence[Boundary]) -> list[str]:
    """`format_table`'s lines."""
    if not bs:
        return []
    parameter = bs[0].parameter
    unit = SEARCHABLE[parameter].unit
    pnames = list(bs[0].params)
    head = ["rule", "seed", *pnames, parameter, "bracket", "first failure", "runs", "ratio"]
    rows = []
    for b in bs:
        br = b.bracket
        rows.append([b.rule, str(b.seed), *(f"{b.params[k]:g}" for k in pnames), _where(b, unit),
                     f"[{_fmt(br[0], unit)}, {_fmt(br[1], unit)}]" if br else "-",
                     b.failure or "-", str(b.runs),
                     f"{b.ratio:.3g}" if b.ratio is not None else "n/a"])
    lines = _aligned(head, rows)
    lines.append("")
    shead = ["rule", *pnames, f"median {parameter}", "range over seeds", "found", "runs", "ratio"]
    srows = []
    for combo in _unique([tuple(b.params.items()) for b in bs]):
        for rule in _unique([b.rule for b in bs]):
            group = [b for b in bs if b.rule == rule and tuple(b.params.items()) == combo]
            if not group:
                continue
            vals = [b.value for b in group if b.value is not None]
            med = statistics.median(vals) if len(vals) == len(group) else None
            g = group[0].guaranteed
            keyed = _ordered(group, unit)
            if med is None:      # some out of the range: the median when found ones decide it
                med = _median_found(keyed)
            srows.append([rule, *(f"{v:g}" for _, v in combo),
                          _fmt(med, unit) if med is not None else _median_text(keyed),
                          f"{keyed[0][1]} - {keyed[-1][1]}" if len(keyed) > 1 else keyed[0][1],
                          f"{len(vals)}/{len(group)}", str(sum(b.runs for b in group)),
                          f"{med / g:.3g}" if med is not None and g else "n/a"])
    lines += _aligned(shead, srows)
    b0 = bs[0]
    lines.append("")
    lines.append(f"(a run settles when it does not diverge and D(t) stays within 5 % of D(0) from "
                 f"some grid instant to the horizon, {b0.horizon:g} s: the boundary depends on it; "
                 f"+-{b0.rel_tol * 100:g} % (half-width of the bracket); ratio: "
                 + ("boundary / tau*, the delay the certificate guarantees" if parameter == "network.delay"
                    else "n/a, the certificate gives no value for this parameter") + ")")
    if b0.certified is None:
        lines.append("(no certificate here: orchestrator.certificate is not installed or does not "
                     "apply to this scenario)")
    else:
        c = b0.certified
        lines.append(f"(certificate: a periodic hold of the coupling is stable up to h_max = "
                     f"{_fmt(c['h_max'], 's')}, a uniform delay up to tau* = {_fmt(c['tau_star'], 's')})")
    querying = _querying([b.rule for b in bs])
    for combo in _unique([tuple(b.params.items()) for b in bs]) if querying else ():
        b = next(x for x in bs if tuple(x.params.items()) == combo)
        if b.reply_timeout_s is not None and b.certified is not None:
            fixed = ", ".join(f"{k} = {v:g}" for k, v in combo) or "the scenario's network"
            lines.append(f"(at {fixed}: a lost reply holds {', '.join(querying)} on the old value "
                         f"for the reply timeout, {_fmt(b.reply_timeout_s, 's')} = "
                         f"{b.reply_timeout_s / b.certified['h_max']:.2g} h_max)")
    return lines


def _querying(rules: Sequence[str]) -> list[str]:
    """Those of ``rules`` that query their neighbours at their instants (mode "scheduled"), in
    order: the reply timeout is theirs; a monitored or predictive rule has no replies to lose."""
    from agent.rules import RuleError, get_rule

    out = []
    for r in _unique(rules):
        try:
            if get_rule(r).mode == "scheduled":
                out.append(r)
        except RuleError:
            pass
    return out


def _ordered(group: Sequence[Boundary], unit: str) -> list[tuple[float, str, bool]]:
    """The boundaries of ``group`` in increasing order, each with its text and whether it was
    found; one out of the range sorts just outside it (``< lo``, ``> hi``)."""
    keyed = []
    for b in group:
        if b.value is not None:
            keyed.append((b.value, _fmt(b.value, unit), True))
        elif b.status == BELOW:
            keyed.append((b.lo * (1 - 1e-9), f"< {_fmt(b.lo, unit)}", False))
        else:
            keyed.append((b.hi * (1 + 1e-9), f"> {_fmt(b.hi, unit)}", False))
    return sorted(keyed)


def _median_found(keyed: list[tuple[float, str, bool]]) -> float | None:
    """The median over seeds of `_ordered` boundaries when the middle one (or two) were found,
    whatever the others: e.g. < lo, 2, 3, 14, > hi has the median 3; None when a boundary out
    of the range is in the middle."""
    n = len(keyed)
    mid = keyed[n // 2: n // 2 + 1] if n % 2 else keyed[n // 2 - 1: n // 2 + 1]
    return statistics.mean(k[0] for k in mid) if mid and all(k[2] for k in mid) else None


def _median_text(keyed: list[tuple[float, str, bool]]) -> str:
    """The median over seeds when some boundaries are out of the range (`_ordered`): an
    inequality when an out-of-range one decides it."""
    n = len(keyed)
    if n % 2:
        return keyed[n // 2][1]
    a, c = keyed[n // 2 - 1], keyed[n // 2]
    return a[1] if a[1] == c[1] else f"{a[1]} .. {c[1]}"


def _unique(xs: Iterable) -> list:
    out: list = []
    for x in xs:
        if x not in out:
            out.append(x)
    return out


def _aligned(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return [fmt(head), fmt(["-" * w for w in widths]), *(fmt(r) for r in rows)]


def to_json(bs: Sequence[Boundary], scenario: str, elapsed_s: float | None = None) -> dict:
    """The boundaries as one JSON object."""
    return {"scenario": scenario, "boundaries": [b.to_json() for b in bs],
            **({"wall_time_s": elapsed_s} if elapsed_s is not None else {})}
