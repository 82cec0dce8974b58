"""One agent of the swarm: dynamics, observer, trigger rules, wire format and its process."""

import os as _os

# One BLAS thread: the matrices here are at most (2n+m)^2 = 9x9, and a BLAS thread pool per
# process made scipy's expm 100x slower (4 ms instead of 40 us) on a loaded 2-core machine.
# Effective only when this package is imported before numpy; the agent processes always are.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

# One Zenoh receive thread per process instead of two: an event wakes 4-5 processes in turn, and
# the second thread only added context switches (-10% CPU and wall per ST event over Zenoh on 2
# cores, `python -m orchestrator bench`). Read when Zenoh starts its runtime; set it to override.
_os.environ.setdefault("ZENOH_RUNTIME", "(rx: (worker_threads: 1))")
