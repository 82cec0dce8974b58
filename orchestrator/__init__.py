"""Orchestrator: scenarios, design, virtual clock, launching, recording, log tools and CLI."""

# The per-process thread settings (BLAS, Zenoh runtime) live in `agent`; importing it first sets
# them before numpy or zenoh is loaded here, and the agent processes inherit them.
import agent as _agent  # noqa: F401

__all__ = ["load_run", "RunLog"]


def __getattr__(name: str):
    # `from orchestrator import load_run`, imported on first use (numpy and the MCAP reader
    # stay out of the processes that import only the package).
    if name in ("load_run", "RunLog"):
        from . import runlog

        return getattr(runlog, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
