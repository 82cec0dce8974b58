"""`count`: triggers by condition, messages by kind, bytes and inter-event times per agent of a log."""

from __future__ import annotations

import argparse
import json

from ..report import pipe_safe


def add_parser(sub) -> None:
    c = sub.add_parser("count", help="count triggers and messages per agent in a log",
                       description="Per agent: triggers by condition, messages sent and received by "
                                   "kind (query, reply, publication), bytes, mean and minimum "
                                   "inter-event time; totals. Read from the log's summary, without "
                                   "reading the messages; by a full scan, with a warning, if the "
                                   "file was never finished (an interrupted run).",
                       epilog="examples:\n  python -m orchestrator count logs/paper_st_seed0.mcap\n"
                              "  python -m orchestrator count logs/paper_st_seed0.mcap --json",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("log", help="MCAP file written by `run`")
    c.add_argument("--json", action="store_true", help="print one JSON object")


@pipe_safe
def run(args: argparse.Namespace) -> int:
    from .. import logread, report

    t = logread.tallies(args.log)
    if args.json:
        print(json.dumps(t, indent=2))
    else:
        print(report.tally_table(t, f"{args.log}: rule {t.get('rule', t.get('strategy'))}"))
        tot = t["totals"]
        print(f"totals: {tot['triggers']} triggers, {tot['messages']} messages, "
              f"{tot.get('bytes', 0)} bytes")
    return 0
