"""Command line: ``python -m orchestrator <command> ...``, a thin layer over the library.

Each subcommand is a module of `orchestrator.commands` (``add_parser(sub)``, ``run(args)``).
Exit codes: 0 done, 1 the run failed, 2 bad input (usage, scenario or log), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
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
        verbosity = sub.choices[name].add_argument_group("log output")
        verbosity.add_argument("-v", "--verbose", action="count", default=0,
                               help="more log output (-v: debug)")
        verbosity.add_argument("-q", "--quiet", action="count", default=0,
                               help="less log output (-q: warnings and errors only, -qq: errors)")
    return p, modules


class _Formatter(logging.Formatter):
    """``warning: ...`` for warnings and errors, the bare message below (as a CLI prints)."""

    def format(self, record: logging.LogRecord) -> str:
        msg = super().format(record)
        return f"{record.levelname.lower()}: {msg}" if record.levelno >= logging.WARNING else msg


def setup_logging(verbose: int = 0, quiet: int = 0) -> None:
    """Log records of the library to stderr: info by default, -v debug, -q warnings, -qq errors."""
    level = {-2: logging.ERROR, -1: logging.WARNING, 0: logging.INFO}.get(
        max(-2, verbose - quiet), logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter("%(message)s"))
    root = logging.getLogger()
    for h in [h for h in root.handlers if getattr(h, "_formation_cosim", False)]:
        root.removeHandler(h)
    handler._formation_cosim = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(max(level, logging.WARNING))  # other libraries: warnings and errors only
    for name in ("orchestrator", "agent"):
        logging.getLogger(name).setLevel(level)


class Terminated(BaseException):
    """SIGTERM, turned into an exception so that the run stops its agents and finishes its log."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    parser, modules = _parser()
    args = parser.parse_args(argv)
    setup_logging(getattr(args, "verbose", 0), getattr(args, "quiet", 0))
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
