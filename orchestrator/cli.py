"""Command line: ``python -m orchestrator <command> ...``, a thin layer over the library.

Each subcommand is a module of `orchestrator.commands` (``add_parser(sub)``, ``run(args)``).
Exit codes: 0 done, 1 the run failed, 2 bad input (usage, scenario or log), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from typing import Sequence

from .errors import LogError, OrchestratorError, RunError, ScenarioError

#: Subcommands, in the order --help lists them.
COMMANDS = ["run", "design", "count", "replay", "plot", "compare", "sweep", "bench"]

EXAMPLES = """examples:
  python -m orchestrator run
  python -m orchestrator design --json
  python -m orchestrator count logs/paper_st_seed0.mcap --json
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # exit 2 with a one-line message, as argparse does
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> tuple[argparse.ArgumentParser, dict]:
    p = _Parser(prog="python -m orchestrator",
                description="Co-simulation of observer-based event- and self-triggered "
                            "time-varying formation control (agents over Zenoh, logs in MCAP).",
                epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    modules = {}
    for name in COMMANDS:
        mod = importlib.import_module(f"orchestrator.commands.{name}")
        mod.add_parser(sub)
        modules[name] = mod
    return p, modules


class Terminated(BaseException):
    """SIGTERM, turned into an exception so that the run stops its agents and finishes its log."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    parser, modules = _parser()
    args = parser.parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return modules[args.command].run(args)
    except (ScenarioError, LogError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"error: run failed: {exc}", file=sys.stderr)
        return 1
    except OrchestratorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted (SIGINT): agents stopped, log finished", file=sys.stderr)
        return 130
    except Terminated:
        print("terminated (SIGTERM): agents stopped, log finished", file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def entry() -> None:
    raise SystemExit(main())
