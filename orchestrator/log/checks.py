"""Checks of decoded records against what the run can hold, derived from `schema`.

Every record a reader yields passed them: its topic one of the run's (agents 1..N), its log time
its ``t_ns`` (and ``t`` the same instant in s) within the horizon, exactly the fields its kind
declares, each of its type and meaning (an agent of the run, a condition the rule declares, a
finite norm, one of the kinds or fates), and the rules of its kind (a message is not sent to its
own sender; one age per neighbour). Also here: what a run's metadata declare (its rule and
conditions), which those checks need.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from agent.records import NS, parse_topic

from .schema import BY_CHANNEL, RUN_TOPICS, Field, Kind

#: A check of one value: why it cannot be (a phrase), or None.
Check = Callable[[Any], "str | None"]


def one_line(text: Any, limit: int = 300) -> str:
    """``text`` on one line, cut to ``limit`` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def finite(v: Any) -> bool:
    """A JSON number that is finite (booleans are not numbers here)."""
    return (type(v) is float and math.isfinite(v)) or type(v) is int


def count(v: Any) -> bool:
    """An integer >= 0."""
    return type(v) is int and v >= 0


def _norm(v: Any) -> bool:
    return finite(v) and v >= 0


def _vector(v: Any) -> bool:
    return type(v) is list and 0 < len(v) <= 4096 and all(map(finite, v))


def _shown(v: Any, width: int = 40) -> str:
    return one_line(repr(v), width)


def run_rule(run: Any) -> str | None:
    """The rule a log's ``run`` metadata names (``strategy`` in logs of older versions)."""
    if not isinstance(run, dict):
        return None
    r = run.get("rule", run.get("strategy"))
    return str(r) if r is not None else None


def declared_conditions(run: Any) -> list[str] | None:
    """The conditions a log's ``run`` metadata declares (else those of its rule, if registered)."""
    if isinstance(run, dict):
        c = run.get("conditions")
        if isinstance(c, list) and c and all(isinstance(x, str) and x for x in c):
            return list(c)
        rule = run_rule(run)
        if rule:
            try:
                from agent import rules

                return list(rules.get_rule(rule).conditions)
            except Exception:  # an unknown rule, or a plugin that is not loaded
                return None
    return None


class Checker:
    """Checks decoded records of a run of ``n`` agents (see the module's doc).

    ``conditions`` None: the run's conditions are not known (any string passes);
    ``horizon_ns`` None: no upper bound on time."""

    def __init__(self, n: int, conditions: frozenset[str] | None, horizon_ns: int | None) -> None:
        self.n = n
        self.conditions = conditions
        self.horizon_ns = horizon_ns
        self._topics: dict[str, tuple[int | None, Kind]] = {}
        self._fields: dict[str, list[tuple[str, bool, bool, Check]]] = {}

    def topic(self, name: str) -> str | None:
        """Why ``name`` is not a topic of this run, or None."""
        if name in self._topics:
            return None
        agent, chan = parse_topic(name)
        if name in RUN_TOPICS:
            pass
        elif agent is None or chan not in BY_CHANNEL or chan in RUN_TOPICS.values():
            return f"{name!r} is not a topic of this tool's logs"
        elif not 1 <= agent <= self.n:
            return f"{name!r} names agent {agent}; the run has agents 1..{self.n}"
        self._topics[name] = (agent, BY_CHANNEL[chan])
        return None

    def __call__(self, name: str, t_ns: int, obj: Any) -> str | None:
        """Why the record ``obj`` (decoded JSON) on ``name`` at log time ``t_ns`` cannot be, or None."""
        if name not in self._topics:
            problem = self.topic(name)
            if problem:
                return problem
        agent, kind = self._topics[name]
        if type(obj) is not dict:
            return f"a JSON {type(obj).__name__}, not an object"
        t = obj.get("t_ns")
        if type(t) is not int or t != t_ns:
            return f"t_ns = {_shown(t)}, its log time is {t_ns}"
        if t < 0 or (self.horizon_ns is not None and t > self.horizon_ns):
            return f"t_ns = {t} is outside the run's horizon [0, {self.horizon_ns}]"
        ts = obj.get("t")
        if type(ts) is not float or ts != t / NS:
            return f"t = {_shown(ts)} is not t_ns in s"
        keys = obj.keys()
        if not kind.required <= keys:
            return f"missing field(s) {sorted(kind.required - keys)}"
        if not keys <= kind.required | kind.optional:
            return f"unknown field(s) {sorted(keys - kind.required - kind.optional)[:4]}"
        checks = self._fields.get(kind.name)
        if checks is None:
            checks = self._fields[kind.name] = [
                (f.name, f.required, f.meaning == "own_agent", self._check(f)) for f in kind.fields
                if f.meaning not in ("log_time", "seconds")]
        for fname, required, own, check in checks:
            if own:
                v = obj[fname]
                if v != agent or type(v) is not int:
                    return f"{fname} = {_shown(v)} on the channel of agent {agent}"
            elif required or fname in obj:
                problem = check(obj[fname])
                if problem:
                    return problem
        for a, b in kind.distinct:
            if obj[a] == obj[b]:
                return f"agent {obj[a]} sends to itself"
        for a, b in kind.paired:
            if len(obj.get(a, ())) != len(obj.get(b, ())):
                return f"{a} = {_shown(obj.get(a))}, {b} = {_shown(obj.get(b))}"
        return None

    # ------------------------------------------------------------------ one field
    def _is_agent(self, v: Any) -> bool:
        return type(v) is int and 1 <= v <= self.n

    def _agent_problem(self, v: Any, what: str) -> str | None:
        if self._is_agent(v):
            return None
        return f"{what} = {_shown(v)}; the run has agents 1..{self.n}"

    def _check(self, f: Field) -> Check:
        """The check of one field's value (its type, meaning, enum, and null if it may be)."""
        name, m = f.name, f.meaning
        inner: Check
        if f.type == "integer":
            if m in ("agent", "own_agent"):  # (own_agent: checked against the channel's)
                def inner(v: Any) -> str | None:
                    return self._agent_problem(v, name)
            else:
                low = {"count": 0, "instant": 0, "arrival": -1}.get(m or "", None)

                def inner(v: Any) -> str | None:
                    ok = type(v) is int and (low is None or v >= low)
                    return None if ok else f"{name} = {_shown(v)}"
        elif f.type == "number":
            good = _norm if m == "norm" else finite

            def inner(v: Any) -> str | None:
                return None if good(v) else f"{name} = {_shown(v)}"
        elif f.type == "string":
            if m == "condition":
                def inner(v: Any) -> str | None:
                    if type(v) is str and (self.conditions is None or v in self.conditions):
                        return None
                    known = ", ".join(sorted(self.conditions or ()))
                    return f"{name} = {_shown(v)}; the rule's conditions are {known}"
            elif f.enum is not None:
                enum = f.enum

                def inner(v: Any) -> str | None:
                    if v in enum and type(v) is str:
                        return None
                    return f"{name} = {_shown(v)}; expected one of {', '.join(enum)}"
            else:
                def inner(v: Any) -> str | None:
                    return None if type(v) is str else f"{name} = {_shown(v)}"
        elif f.type == "boolean":
            def inner(v: Any) -> str | None:
                return None if type(v) is bool else f"{name} = {_shown(v)}"
        elif f.type == "vector":
            def inner(v: Any) -> str | None:
                return None if _vector(v) else f"{name} = {_shown(v, 60)}"
        elif f.type == "integers":
            element: Callable[[Any], bool] = (self._is_agent if m == "agent" else
                                              (lambda a: type(a) is int and a >= -1))

            def inner(v: Any) -> str | None:
                ok = type(v) is list and all(map(element, v))
                return None if ok else f"{name} = {_shown(v)}"
        else:  # numbers_by_name
            def inner(v: Any) -> str | None:
                ok = type(v) is dict and all(finite(x) for x in v.values())
                return None if ok else f"{name} = {_shown(v, 60)}"
        if not f.nullable:
            return inner
        return lambda v: None if v is None else inner(v)
