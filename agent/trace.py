"""A wall-clock timeline of the steps of an event, to find where its time goes (diagnostics only:
nothing in the model reads it).

With ``FORMATION_COSIM_TRACE=DIR`` in the environment (inherited by the agents), every process
of a run keeps ``(perf_counter_ns, step, agent, ...)`` marks in memory and writes them to
``DIR/trace_<pid>.txt`` when it ends (`flush`). ``perf_counter_ns`` is CLOCK_MONOTONIC on Linux,
one clock for all processes of a machine, so the marks of the orchestrator and of the agents
interleave into one timeline (`orchestrator.timeline` reads it). Unset, `mark` does nothing.
"""

from __future__ import annotations

import os
import time

ENV = "FORMATION_COSIM_TRACE"

_marks: list[tuple] = []
_now = time.perf_counter_ns


def _record(step: str, *args: object) -> None:
    _marks.append((_now(), step, *args))


def _off(step: str, *args: object) -> None:
    pass


def enabled() -> bool:
    return mark is _record


def configure(directory: str | None) -> None:
    """Turn the marks on, to be written to ``directory``, or off (None). At import the module
    takes ``$FORMATION_COSIM_TRACE``."""
    global mark, _dir
    _dir = directory or None
    mark = _record if _dir else _off


def flush() -> str | None:
    """Write this process's marks to ``DIR/trace_<pid>.txt`` (appending) and forget them."""
    if not _dir or not _marks:
        return None
    path = os.path.join(_dir, f"trace_{os.getpid()}.txt")
    with open(path, "a") as f:
        f.writelines(" ".join(map(str, m)) + "\n" for m in _marks)
    _marks.clear()
    return path


_dir: str | None = None
mark = _off
configure(os.environ.get(ENV))
