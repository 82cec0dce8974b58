"""Command line: ``python -m orchestrator <command> ...``, a thin layer over the library.

Each subcommand is a module of `orchestrator.commands` (``add_parser(sub)``, ``run(args)``).
Exit codes: 0 done, 1 the run failed, 2 bad input (usage, scenario or log), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import signal
import sys
import threading
from typing import Sequence

from .errors import LogError, OrchestratorError, RunError, ScenarioError
from .outpaths import OutputPathError

#: Subcommands, in the order --help lists them.
COMMANDS = ["run", "design", "count", "replay", "plot", "compare", "sweep", "bench", "host",
            "router", "certs"]

EXAMPLES = """examples:
  python -m orchestrator run
  python -m orchestrator design --json
  python -m orchestrator count logs/paper_st_seed0.mcap --json
"""


#: What a negative number looks like on the command line: -1, -.5, -1e-4, -2.5E+3, -inf, -nan.
#: argparse itself takes only -1 and -.5 for numbers, and anything else that starts with "-"
#: (such as -1e-4) for an option, so that ``--monitor-period -1e-4`` ended in "expected one
#: argument" instead of reaching the check of the value.
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$",
                             re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own test (a private attribute, read when it sorts options from values):
        # negative numbers of every form are values, to be judged by the option that takes them
        self._negative_number_matcher = NEGATIVE_NUMBER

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


def scenario_message(exc: ScenarioError) -> str:
    """What the command line prints of a `ScenarioError`: its problems with their values as
    written in TOML (`orchestrator.validate.format_problem`); a single problem with a
    command-line option (``--monitor-period = -0.0001: expected a number > 0``) on one line."""
    from .validate import format_problem, format_problems

    problems = list(exc.problems)
    if len(problems) == 1:
        field, value, expected = problems[0]
        if field.startswith("-") or exc.source in (field, "command line"):
            return format_problem(field, value, expected)
    return format_problems(problems, exc.source)


def _path_message(exc: OSError) -> str:
    name = exc.filename if exc.filename is not None else "?"
    if isinstance(exc, FileExistsError):
        return f"{name}: is a file, not a directory; expected a directory"
    if isinstance(exc, NotADirectoryError):
        return f"{name}: a part of this path is a file, not a directory"
    return f"{name}: is a directory; expected a file"


def main(argv: Sequence[str] | None = None) -> int:
    parser, modules = _parser()
    args = parser.parse_args(argv)
    setup_logging(getattr(args, "verbose", 0), getattr(args, "quiet", 0))
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return modules[args.command].run(args)
    except ScenarioError as exc:
        print(f"error: {scenario_message(exc)}", file=sys.stderr)
        return 2
    except (LogError, OutputPathError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (FileExistsError, NotADirectoryError, IsADirectoryError) as exc:
        print(f"error: {_path_message(exc)}", file=sys.stderr)  # a path the checks did not see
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
