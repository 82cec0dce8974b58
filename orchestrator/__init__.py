"""Orchestrator: scenarios, design, virtual clock, launching, recording, log tools and CLI.

From Python, two calls cover a study: `run` runs a scenario with a rule and returns its
`RunResult`; `load_run` reads a log back as a `RunLog`::

    import orchestrator
    res = orchestrator.run("paper", "st", horizon=0.05)
    log = res.load()                       # or orchestrator.load_run(res.path)

`load_sweep` reads a campaign (``sweep --campaign DIR``) back as a pandas DataFrame, one row per
finished cell.
"""

# The per-process thread settings (BLAS, Zenoh runtime) live in `agent`; importing it first sets
# them before numpy or zenoh is loaded here, and the agent processes inherit them.
import agent as _agent  # noqa: F401

__all__ = ["run", "load_run", "load_sweep", "RunLog", "RunResult"]


def __getattr__(name: str):
    # Imported on first use, so that importing the package (``python -m orchestrator --help``,
    # the agent processes) loads neither numpy nor scipy nor the MCAP reader.
    if name == "run":
        from .api import run

        return run
    if name in ("load_run", "RunLog"):
        from . import log

        return getattr(log, name)
    if name == "load_sweep":
        from .sweep.campaign import load_sweep

        return load_sweep
    if name == "RunResult":
        from .result import RunResult

        return RunResult
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
