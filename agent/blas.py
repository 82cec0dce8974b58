"""One BLAS thread per process, set in one place.

The matrices here are at most (2n+m)^2 = 9x9: a BLAS thread pool per process made scipy's expm
100x slower (4 ms instead of 40 us) on a loaded 2-core machine, and N agent processes each
spinning one made every neighbour query ~10x slower. The variables take effect only when set
before numpy is imported; a value already in the environment is left alone (to override).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

#: The thread-count variables of the BLAS libraries numpy may be built with.
VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def set_one_thread() -> None:
    """Set every `VARIABLES` to 1 in this process's environment, where unset."""
    for var in VARIABLES:
        os.environ.setdefault(var, "1")


def one_thread_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """A copy of ``base`` (this process's environment by default) with every `VARIABLES` set to
    1 where unset: the environment of a child process."""
    env = dict(os.environ if base is None else base)
    for var in VARIABLES:
        env.setdefault(var, "1")
    return env
