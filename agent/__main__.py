"""`python -m agent`: one agent process (see agent.process)."""

from .process import main

raise SystemExit(main())
