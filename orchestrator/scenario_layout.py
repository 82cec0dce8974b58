"""The layout of a scenario file: its sections and their keys, checked before any table is read
(unknown keys, missing sections, sections that are not tables), and its name and description."""

from __future__ import annotations

from orchestrator.scenario_graph_table import FAMILY_KEYS
from orchestrator.scenario_limits import RUN_ALIASES, RUN_DEFAULTS, THRESHOLDS
from orchestrator.validate import Problems

__all__ = ["ANY_KEYS", "REQUIRED_SECTIONS", "SECTIONS", "header", "tables"]

#: The sections of a file and their keys (None: a top-level value, not a table).
SECTIONS = {
    "name": None,
    "description": None,
    "model": ("A", "B", "C"),
    "observer": ("G", "poles"),
    "control": ("alpha", "beta", "gamma", "kappa"),
    "thresholds": THRESHOLDS,
    "graph": ("n", "edges", "family") + FAMILY_KEYS,
    "formation": ("h", "h_dot", "v", "planar"),
    "initial": ("seed", "x", "x_hat"),
    "run": tuple(RUN_DEFAULTS),
    "rule": (),  # any keys: the rules of the run check them
    "network": (),  # checked by orchestrator.network.read_network
}
ANY_KEYS = ("rule", "network")
REQUIRED_SECTIONS = ("model", "observer", "control", "thresholds", "graph", "formation", "initial")


def tables(p: Problems, raw: dict) -> dict[str, dict]:
    """Unknown keys, missing sections, sections that are not tables; every section as a dict
    (empty when absent or not a table)."""
    for key in raw:
        if key not in SECTIONS:
            p.add(key, raw[key], f"unknown key; expected one of {', '.join(SECTIONS)}")
    sec: dict[str, dict] = {}
    for name, keys in SECTIONS.items():
        if keys is None:
            continue
        value = raw.get(name)
        if value is None:
            if name in REQUIRED_SECTIONS:
                p.add(name, None, f"missing section [{name}]")
            sec[name] = {}
            continue
        if not isinstance(value, dict):
            p.add(name, value, f"expected a table [{name}]")
            sec[name] = {}
            continue
        if name not in ANY_KEYS:
            aliases = RUN_ALIASES if name == "run" else {}
            for key in value:
                if key not in keys and key not in aliases:
                    p.add(f"{name}.{key}", value[key],
                          f"unknown key; expected one of {', '.join(keys)}")
        sec[name] = value
    return sec


def header(p: Problems, raw: dict, default_name: str) -> tuple[str, str]:
    """(name, description)."""
    name = raw.get("name", default_name)
    if not isinstance(name, str) or not name:
        p.add("name", name, "expected a non-empty string")
        name = default_name
    description = raw.get("description", "")
    if not isinstance(description, str):
        p.add("description", description, "expected a string")
        description = ""
    return name, description

