"""A deep copy of plain data (a scenario's tables as TOML or JSON gives them), fast.

`copy.deepcopy` dispatches on every value through its generic machinery; a scenario's raw tables,
copied three times per build, are dicts and lists of numbers and strings, which `copy_data`
copies directly with the same result: every dict and list a new one, shared ones shared in the
copy as in the original (and a container holding itself copied as such), atomic values as they
are, any other value by `copy.deepcopy` itself.
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = ["copy_data"]

_ATOMIC = frozenset({str, int, float, bool, type(None), complex, bytes})


def copy_data(value: Any) -> Any:
    """``copy.deepcopy(value)``, faster on dicts and lists of atomic values."""
    return _copy(value, {})


def _copy(v: Any, memo: dict) -> Any:
    t = type(v)
    if t in _ATOMIC:
        return v
    if t is dict:
        done = memo.get(id(v))
        if done is not None:
            return done
        out: dict = {}
        memo[id(v)] = out
        for k, x in v.items():
            out[k if type(k) in _ATOMIC else _copy(k, memo)] = x if type(x) in _ATOMIC else _copy(x, memo)
        return out
    if t is list:
        done = memo.get(id(v))
        if done is not None:
            return done
        lst: list = []
        memo[id(v)] = lst
        lst.extend(x if type(x) in _ATOMIC else _copy(x, memo) for x in v)
        return lst
    return copy.deepcopy(v, memo)
