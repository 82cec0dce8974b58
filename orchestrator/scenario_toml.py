"""A scenario's data (`orchestrator.scenario.Scenario.to_dict`) written as TOML text, in the
layout `orchestrator.scenario.load_scenario` reads back."""

from __future__ import annotations

import math
import re

__all__ = ["toml_key", "toml_value", "to_toml"]


def toml_value(v) -> str:
    """A TOML value: a boolean, number, string or array of them."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        out = v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{out}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def toml_key(k: str) -> str:
    """A bare key, or a quoted one (the keys of [rule] are free)."""
    return k if _BARE_KEY.fullmatch(k) else toml_value(k)


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def to_toml(data: dict) -> str:
    """``data``'s top-level values, then each table, as TOML text."""
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{toml_key(k)} = {toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{toml_key(k)}]")
            for kk, vv in v.items():
                lines.append(f"{toml_key(kk)} = {toml_value(vv)}")
    return "\n".join(lines) + "\n"
