"""`python -m agent`: one agent process (see agent.process)."""

import os

# Before numpy is imported: one BLAS thread per agent process (see orchestrator.swarm).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from .process import main  # noqa: E402

raise SystemExit(main())
