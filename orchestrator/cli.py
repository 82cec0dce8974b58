"""Command line: ``python -m orchestrator {run,design,count} ...``. A thin layer over the library.

Exit codes: 0 done, 1 the run failed, 2 bad input (usage, scenario or log), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from .errors import LogError, OrchestratorError, RunError, ScenarioError

EXAMPLES_RUN = """examples:
  python -m orchestrator run                         # paper scenario, ST and ET, over Zenoh
  python -m orchestrator run --strategy st --transport inprocess --horizon 0.5
  python -m orchestrator run my_scenario.toml --seed 3 --out logs/
  python -m orchestrator run --monitor-period 5e-5 --strategy et
"""

EXAMPLES_TOP = """examples:
  python -m orchestrator run
  python -m orchestrator design --json
  python -m orchestrator count logs/paper_st_seed0.mcap --json
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # exit 2 with a one-line message, as argparse does
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m orchestrator",
                description="Co-simulation of observer-based event- and self-triggered "
                            "time-varying formation control (agents over Zenoh, logs in MCAP).",
                epilog=EXAMPLES_TOP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("run", help="run a scenario (default: the paper's, both strategies)",
                       description="Run a scenario and write one MCAP log per strategy.",
                       epilog=EXAMPLES_RUN, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("scenario", nargs="?", default=None,
                   help="scenario TOML file or built-in name (default: paper)")
    r.add_argument("--strategy", default=None,
                   help="st, et, both, or any registered rule (default: the scenario's, paper: both)")
    r.add_argument("--seed", type=int, default=None, help="seed of the initial states")
    r.add_argument("--horizon", type=float, default=None, help="virtual seconds to simulate")
    r.add_argument("--transport", choices=("zenoh", "inprocess"), default="zenoh",
                   help="agent processes over Zenoh (default) or in-process direct calls")
    r.add_argument("--out", default="logs", help="directory of the MCAP logs (default: logs)")
    r.add_argument("--monitor-period", type=float, default=None, dest="monitor_period",
                   help="ET monitoring period in s (default 1e-4)")
    r.add_argument("--connect", default=None,
                   help="Zenoh router endpoint to use instead of the embedded one, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--timeout", type=float, default=10.0,
                   help="seconds an agent may take to answer a command (default 10)")
    r.add_argument("--json", action="store_true", help="print the results as JSON")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")

    d = sub.add_parser("design", help="print the design report (gains, thresholds, conditions)",
                       description="Design the gains of a scenario and check every condition of "
                                   "Theorems 1-4; violated conditions are reported, not fixed.",
                       epilog="examples:\n  python -m orchestrator design\n  python -m orchestrator design my.toml --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("scenario", nargs="?", default=None, help="scenario TOML file or built-in name")
    d.add_argument("--json", action="store_true", help="print the report as JSON")

    c = sub.add_parser("count", help="count triggers and messages per agent in a log",
                       description="Triggers by condition and messages per agent, read from the "
                                   "log's summary (a scan if the file was never finished).",
                       epilog="example:\n  python -m orchestrator count logs/paper_st_seed0.mcap --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("log", help="MCAP file written by `run`")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def _strategies(arg: str | None, scenario) -> list[str]:
    s = arg or scenario.strategy
    return ["et", "st"] if s == "both" else [s]


def cmd_run(args: argparse.Namespace) -> int:
    from agent.rules import RULES

    from . import report, simulation
    from .design import design, require_runnable
    from .scenario import load_scenario

    overrides = {k: getattr(args, k) for k in ("seed", "horizon", "monitor_period")
                 if getattr(args, k) is not None}
    sc = load_scenario(args.scenario, **overrides)
    strategies = _strategies(args.strategy, sc)
    unknown = [s for s in strategies if s not in RULES]
    if unknown:
        raise ScenarioError([("strategy", unknown[0], f"one of both, {', '.join(sorted(RULES))}")],
                            "--strategy")
    dz = design(sc)
    require_runnable(dz)
    results = []
    for s in strategies:
        res = simulation.run(sc, dz, s, transport=args.transport, out_dir=args.out,
                             connect=args.connect, timeout=args.timeout,
                             progress=False if args.no_progress else None)
        results.append(res)
        if not args.json:
            print(report.run_summary(res))
            print()
    by = {r.strategy: r for r in results}
    if args.json:
        print(json.dumps({r.strategy: {**r.tallies(), "log": str(r.path), "wall_time_s": r.wall_time_s,
                                       "transport": r.transport} for r in results}, indent=2))
    elif "et" in by and "st" in by:
        print(report.saving_line(by["et"], by["st"]))
    return 0


def cmd_design(args: argparse.Namespace) -> int:
    from .design import design, format_report
    from .scenario import load_scenario

    dz = design(load_scenario(args.scenario))
    if args.json:
        print(json.dumps(dz.to_dict(), indent=2))
    else:
        print(format_report(dz))
    return 0


def cmd_count(args: argparse.Namespace) -> int:
    from . import logread, report

    t = logread.tallies(args.log)
    if args.json:
        print(json.dumps(t, indent=2))
    else:
        print(report.tally_table(t, f"{args.log}: strategy {t.get('strategy')}"))
        tot = t["totals"]
        print(f"totals: {tot['triggers']} triggers, {tot['messages']} messages")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    handler = {"run": cmd_run, "design": cmd_design, "count": cmd_count}[args.command]
    try:
        return handler(args)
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
        print("interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    raise SystemExit(main())
