"""The [run] and [rule] tables of a scenario: the horizon, the rule and the periods, and the rule
parameters the rules of the run check (see `orchestrator.scenario_tables`)."""

from __future__ import annotations

import types
from typing import Mapping, NamedTuple

from agent import rules as agent_rules
from agent.errors import RuleError
from orchestrator.scenario_limits import (
    CLOCK_NOTE, CLOCK_RESOLUTION, MAX_HORIZON, READINGS_14, RUN_DEFAULTS, run_rules,
)
from orchestrator.validate import Problems, is_finite, is_number, real, toml_text

__all__ = ["Run", "read_rule_params", "read_run"]


class Run(NamedTuple):
    """[run] as read: None where refused."""

    horizon: float | None
    rule: str | None
    monitor_period: float | None
    reading_14: str
    record_period: float | None


def read_run(p: Problems, t: dict) -> Run:
    """[run]: horizon, rule (or its former name strategy), periods at least one clock tick."""
    run = {**RUN_DEFAULTS, **t}
    horizon = real(p, "run.horizon", run["horizon"], positive=True)
    if horizon is not None and horizon > MAX_HORIZON:
        p.add("run.horizon", run["horizon"], f"expected a horizon <= {MAX_HORIZON:g} s")
        horizon = None
    rule = _rule_name(p, t)
    if horizon is not None and horizon < CLOCK_RESOLUTION:
        p.add("run.horizon", run["horizon"],
              f"expected a horizon >= {CLOCK_RESOLUTION:g} s {CLOCK_NOTE}")
        horizon = None
    monitor = real(p, "run.monitor_period", run["monitor_period"], positive=True)
    if monitor is not None and monitor < CLOCK_RESOLUTION:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s {CLOCK_NOTE}")
        monitor = None
    if monitor is not None and horizon is not None and monitor >= horizon:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period < the horizon ({horizon:g} s)")
    reading = run["reading_14"]
    if reading not in READINGS_14:
        p.add("run.reading_14", reading, f"expected one of {', '.join(map(toml_text, READINGS_14))}")
    record = real(p, "run.record_period", run["record_period"], positive=True)
    if record is not None and record < CLOCK_RESOLUTION:
        p.add("run.record_period", run["record_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s {CLOCK_NOTE}")
        record = None
    return Run(horizon, rule, monitor, reading, record)


def _rule_name(p: Problems, t: dict) -> str | None:
    """run.rule (or run.strategy, not both): "both" or a rule :func:`agent.rules.get_rule`
    knows. A name it does not know yet may be a plugin's: the plugins of FORMATION_COSIM_RULES
    are loaded (:func:`agent.rules.load_plugins`) and the name looked up once more."""
    if "rule" in t and "strategy" in t:
        p.add("run.rule", {"rule": t["rule"], "strategy": t["strategy"]},
              "given together with run.strategy (the former name of run.rule); "
              "expected only one of them")
        return None
    key = "strategy" if "strategy" in t else "rule"
    name = t.get(key, RUN_DEFAULTS["rule"])
    if isinstance(name, str):
        if name == "both" or _registered(name):
            return name
        try:
            if agent_rules.load_plugins() and _registered(name):
                return name
        except RuleError as exc:  # a plugin that cannot be imported
            p.add(f"run.{key}", name, str(exc))
            return None
    p.add(f"run.{key}", name, "expected \"both\" or a registered triggering rule "
          f"({', '.join(map(toml_text, agent_rules.rule_names()))})")
    return None


def _registered(name: str) -> bool:
    try:
        agent_rules.get_rule(name)
    except RuleError:
        return False
    return True


def read_rule_params(p: Problems, t: dict,
                     rule: str | None) -> Mapping[str, bool | int | float | str]:
    """[rule]: flat scalar parameters (booleans, finite numbers, strings), checked by the rules
    of the run (:func:`agent.rules.param_problems`: names and values) when ``rule`` is valid.
    Returned read-only."""
    params: dict[str, bool | int | float | str] = {}
    for key, value in t.items():
        if not isinstance(value, (bool, int, float, str)):
            p.add(f"rule.{key}", value,
                  "expected a boolean, a number or a string (rule parameters are flat keys "
                  f"of [rule]); got {type(value).__name__}")
        elif is_number(value) and not is_finite(value):  # as every number of the file
            p.add(f"rule.{key}", value, "expected a finite number (not NaN or inf, |x| < 1.8e308)")
        else:
            params[key] = value
    if rule is not None:
        p.extend(agent_rules.param_problems(run_rules(rule), dict(params)))
    return types.MappingProxyType(params)
