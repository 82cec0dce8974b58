"""`count`: triggers by condition and messages per agent of a log, from its summary."""

from __future__ import annotations

import argparse
import json


def add_parser(sub) -> None:
    c = sub.add_parser("count", help="count triggers and messages per agent in a log",
                       description="Triggers by condition and messages per agent, read from the "
                                   "log's summary (a scan if the file was never finished).",
                       epilog="example:\n  python -m orchestrator count logs/paper_st_seed0.mcap --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("log", help="MCAP file written by `run`")
    c.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from .. import logread, report

    t = logread.tallies(args.log)
    if args.json:
        print(json.dumps(t, indent=2))
    else:
        print(report.tally_table(t, f"{args.log}: strategy {t.get('strategy')}"))
        tot = t["totals"]
        print(f"totals: {tot['triggers']} triggers, {tot['messages']} messages")
    return 0


