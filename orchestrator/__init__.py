"""Orchestrator: scenarios, design, virtual clock, launching, recording, log tools and CLI.

From Python, two calls cover a study: `run` runs a scenario with a rule and returns its
`RunResult`; `load_run` reads a log back as a `RunLog`::

    import orchestrator
    res = orchestrator.run("paper", "st", horizon=0.05)
    log = res.load()                       # or orchestrator.load_run(res.path)
"""

# The per-process thread settings (BLAS, Zenoh runtime) live in `agent`; importing it first sets
# them before numpy or zenoh is loaded here, and the agent processes inherit them.
import agent as _agent  # noqa: F401

__all__ = ["run", "load_run", "RunLog", "RunResult"]


def _log_reader():
    """The module that defines `load_run` and `RunLog`: ``orchestrator.runlog``, or where the
    log tools live as a package, ``orchestrator.log`` (or its ``runlog`` module)."""
    import importlib

    for name in (f"{__name__}.runlog", f"{__name__}.log", f"{__name__}.log.runlog"):
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # not there: try the next; a missing import in it
            if exc.name is None or not (name == exc.name or name.startswith(exc.name + ".")):
                raise  # is a real error
            continue
        if hasattr(module, "load_run"):
            return module
    raise ImportError(f"{__name__}: no module defines load_run (looked in {__name__}.runlog, "
                      f"{__name__}.log and {__name__}.log.runlog)")


def __getattr__(name: str):
    # Imported on first use, so that importing the package (``python -m orchestrator --help``,
    # the agent processes) loads neither numpy nor scipy nor the MCAP reader.
    if name == "run":
        from .api import run

        return run
    if name in ("load_run", "RunLog"):
        return getattr(_log_reader(), name)
    if name == "RunResult":
        from .result import RunResult

        return RunResult
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
