"""The scenarios and logs of a boundary search's probes (`orchestrator.sweep.boundary`): a
scenario with the searched parameter set (`scenario_at`), what the certificate guarantees for it,
the reply timeout of its network, and the probes' log names."""

from __future__ import annotations

import math
from typing import Any

from ..errors import OrchestratorError, ScenarioError
from .boundary_result import OUTAGE_PERIOD_S, SEARCHABLE, Searchable

__all__ = ["certificate_values", "check_parameter", "guaranteed", "log_glob", "probe_tag",
           "reply_timeout_s", "scenario_at"]


def check_parameter(parameter: str, option: str = "--find-boundary") -> Searchable:
    """The `Searchable` of ``parameter``; `ScenarioError` naming the ones there are otherwise."""
    if parameter not in SEARCHABLE:
        raise ScenarioError([(option, parameter,
                              f"expected a parameter the search can vary: {', '.join(SEARCHABLE)}")],
                            option)
    return SEARCHABLE[parameter]


def scenario_at(base: Any, parameter: str, value: float, params: dict[str, Any], rule: str,
                seed: int | None) -> Any:
    """``base`` for ``rule`` and ``seed``, the fixed sweep ``params`` set (`scenario_with`) and
    ``parameter`` = ``value``, validated."""
    from ..scenario import scenario_from_dict
    from .params import scenario_with

    sc = base.with_overrides(seed=seed) if seed is not None else base
    if parameter in ("network.delay", "network.loss", "network.bandwidth"):
        return scenario_with(sc, {**params, parameter: value}, rule)
    sc = scenario_with(sc, params, rule)
    data = sc.to_dict()
    net = dict(data.get("network") or {})
    if parameter == "network.burst":
        loss = net.get("loss", 0.0)
        if not isinstance(loss, (int, float)) or not 0 < loss <= 0.5:
            raise ScenarioError([("network.loss", loss if isinstance(loss, (int, float)) else "a table",
                                  "expected a probability in (0, 0.5] for network.burst to keep "
                                  "(e.g. --param network.loss=0.05)")], "--find-boundary")
        if value < 1:
            raise ScenarioError([("network.burst", value, "expected a mean burst length >= 1 "
                                  "message")], "--find-boundary")
        p_bg = 1.0 / value
        net["loss"] = {"model": "gilbert", "p_good_bad": min(1.0, loss * p_bg / (1 - loss)),
                       "p_bad_good": p_bg, "loss_good": 0.0, "loss_bad": 1.0}
    elif parameter == "network.outage_duty":
        if not 0 < value < 1:
            raise ScenarioError([("network.outage_duty", value, "expected a fraction in (0, 1)")],
                                "--find-boundary")
        periods = int(math.ceil(sc.horizon / OUTAGE_PERIOD_S))
        net["outages"] = list(net.get("outages") or []) + [
            {"agent": i, "from": k * OUTAGE_PERIOD_S, "to": (k + value) * OUTAGE_PERIOD_S}
            for k in range(periods) for i in range(1, sc.n_agents + 1)]
    data["network"] = net
    return scenario_from_dict(data, source=f"{sc.source} with {parameter} = {value:g}")


def certificate_values(scenario: Any) -> dict[str, float] | None:
    """The certificate's ``h_max`` and ``tau_star`` (s) for ``scenario``, or None when
    `orchestrator.certificate` is not installed or does not apply (imported here, when asked)."""
    try:
        from ..certificate import certificate  # type: ignore[import-not-found]
    except ImportError:
        return None
    try:
        c = certificate(scenario)
    except OrchestratorError:
        return None
    return {"h_max": float(c.h_max), "tau_star": float(c.tau_star)}


def guaranteed(parameter: str, certified: dict[str, float] | None) -> float | None:
    """What the certificate guarantees for ``parameter``: tau* (s) for the delay; None for the
    other parameters (no certified loss, bandwidth, burst or outage), or without a certificate."""
    if parameter != "network.delay" or not certified:
        return None
    tau = certified.get("tau_star")
    return tau if tau is not None and math.isfinite(tau) and tau > 0 else None


def reply_timeout_s(scenario: Any) -> float | None:
    """The ST reply timeout of ``scenario``'s network (s), None without one: how long a lost
    reply keeps its querier on the old value."""
    net = getattr(scenario, "network", None)
    if net is None:
        return None
    pairs = [(i, j) for i, j, _ in scenario.graph.edges] + [(j, i) for i, j, _ in scenario.graph.edges]
    return net.reply_timeout(pairs) / 1e9


def probe_tag(params: dict[str, Any], parameter: str, value: float) -> str:
    """The file-name part of a probe: its fixed parameters, then the searched one."""
    return "".join(f"_{k}-{v:g}" for k, v in {**params, parameter: value}.items())


def log_glob(name: str, rule: str, seed: int | None, params: dict[str, Any], parameter: str) -> str:
    """The file names of a search's logs in its directory (for the refusal to overwrite)."""
    fixed = "".join(f"_{k}-{v:g}" for k, v in params.items())
    return f"{name}_{rule}_seed{seed}{fixed}_{parameter}-*.mcap"

