"""Results of costly pure functions kept by the content of their arguments, computed once.

A sweep builds and designs one scenario per cell, and the cells of a study differ in a few
values (the seed, the network, the rule): the model's checks, the graph's eigenvalues, the check
of the formation's condition (15) and the design are the same for most of them. They are kept
here by what decides them, frozen into a hashable key (`content_key`), never by object identity:
equal content gives back the result computed the first time, content that differs in any way
(a type, a key's order, the last bit of a float) is computed anew. Each memo holds a few
results (least recently used dropped first), so a long-lived process does not grow.
"""

from __future__ import annotations

import struct
import threading
from collections import OrderedDict
from typing import Any, Callable, Hashable

import numpy as np

from orchestrator.validate import Problems

__all__ = ["ContentMemo", "Unkeyable", "array_key", "content_key", "memo_reader"]

#: Results kept per memo.
MEMO_SIZE = 8


class Unkeyable(Exception):
    """A value `content_key` cannot freeze: the call is then computed, and not kept."""


def _float_key(v: float) -> bytes:
    return struct.pack("<d", v)  # every bit: -0.0 is not 0.0, each NaN its own


def content_key(value: Any) -> Hashable:
    """``value`` (plain data as TOML or JSON gives it: dicts, lists, tuples, str, int, float,
    bool, None; numpy arrays) as a hashable key, each value tagged with its type so that
    ``1``, ``1.0`` and ``True``, or a list and a tuple, are different keys, and dicts in their
    key order. Raises `Unkeyable` for any other type."""
    t = type(value)
    if t is str or t is int or t is bool or value is None:
        return (t.__name__, value)
    if t is float:
        return ("float", _float_key(value))
    if t is dict:
        return ("dict", tuple((content_key(k), content_key(v)) for k, v in value.items()))
    if t is list or t is tuple:
        return (t.__name__, tuple(content_key(v) for v in value))
    if t is complex:
        return ("complex", _float_key(value.real), _float_key(value.imag))
    if t is np.ndarray:
        return array_key(value)
    raise Unkeyable(t.__name__)


def array_key(a: np.ndarray | None) -> Hashable:
    """An array's content as a key: its dtype, shape and bytes (None for None)."""
    if a is None:
        return None
    if a.dtype.hasobject:
        raise Unkeyable("object array")
    return ("ndarray", a.dtype.str, a.shape, np.ascontiguousarray(a).tobytes())


class ContentMemo:
    """A bounded map from content keys to results, least recently used dropped first."""

    def __init__(self, size: int = MEMO_SIZE) -> None:
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """The result kept for ``key``, else ``compute()`` kept and returned."""
        found, result = self.lookup(key)
        if not found:
            result = compute()
            self.put(key, result)
        return result

    def lookup(self, key: Hashable) -> tuple[bool, Any]:
        """(True, result) when ``key`` is kept, else (False, None)."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return True, self._items[key]
            self.misses += 1
            return False, None

    def put(self, key: Hashable, result: Any) -> None:
        """Keep ``result`` for ``key``."""
        with self._lock:
            self._items[key] = result
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def clear(self) -> None:
        """Forget every result."""
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


def memo_reader(memo: ContentMemo, key: Callable[[], Hashable], read: Callable[..., Any],
                p: Problems, *args: Any) -> Any:
    """``read(p, *args)``, a scenario table's reader (`orchestrator.scenario_tables`), through
    ``memo``: a read that found no problem is kept under ``key()`` (the content of everything
    the reader uses) and given back for equal content. A read with problems is not kept (its
    problems name the values given, and such a read is rare and cheap), nor one whose content
    cannot be keyed (`Unkeyable`, or nested too deeply)."""
    try:
        k = key()
    except (Unkeyable, RecursionError):  # a table nested too deeply to key: read it as given
        return read(p, *args)
    found, result = memo.lookup(k)
    if found:
        return result
    mine = Problems()
    result = read(mine, *args)
    p.extend(mine.items)
    if not mine.items:
        memo.put(k, result)
    return result
