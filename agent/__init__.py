"""One agent of the swarm: dynamics, observer, trigger rules, wire format and its process."""

import os as _os

from .blas import set_one_thread as _set_one_thread

# One BLAS thread (see agent.blas). Effective only when this package is imported before numpy;
# the agent processes always are.
_set_one_thread()

# One Zenoh receive thread per process instead of two: an event wakes 4-5 processes in turn, and
# the second thread only added context switches (-10% CPU and wall per ST event over Zenoh on 2
# cores, `python -m orchestrator bench`). Read when Zenoh starts its runtime; set it to override.
_os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")
