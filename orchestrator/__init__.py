"""Orchestrator: scenarios, design, virtual clock, launching, recording, log tools and CLI."""

# The per-process thread settings (BLAS, Zenoh runtime) live in `agent`; importing it first sets
# them before numpy or zenoh is loaded here, and the agent processes inherit them.
import agent as _agent  # noqa: F401
