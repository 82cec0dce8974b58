"""`python -m orchestrator`: see orchestrator.cli."""

from .cli import main

raise SystemExit(main())
