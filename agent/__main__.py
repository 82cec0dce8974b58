"""`python -m agent`: one agent process (see agent.process)."""

from .blas import set_one_thread

set_one_thread()   # before numpy is imported (see agent.blas)

from .process import main  # noqa: E402

raise SystemExit(main())
