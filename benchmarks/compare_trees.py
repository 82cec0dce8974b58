"""The cost per event of two source trees of the project, measured side by side in one run.

Each repeat runs the same cells once per tree, alternating the trees, each run in a fresh
process whose imports come from its tree (PYTHONPATH), so that a loaded machine weighs on both
alike; the figures are medians over the repeats, and the ratio is B over A per repeat.

    git worktree add /tmp/before <rev>
    python benchmarks/compare_trees.py /tmp/before . --repeat 5

A cell is the paper scenario under a rule over a transport, for a horizon; its cost per event is
the loop time (agents ready .. Finish answered, `orchestrator.bench.runs.timed_run`) over its
events (triggers and the initial samples).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ONE = r"""
import json, sys, tempfile
from orchestrator.bench.runs import timed_run
from orchestrator.design import design
from orchestrator.scenario import load_scenario
rule, transport, horizon = sys.argv[1], sys.argv[2], float(sys.argv[3])
sc = load_scenario("paper", horizon=horizon)
with tempfile.TemporaryDirectory() as tmp:
    r = timed_run(sc, design(sc), rule, transport, tmp)
print(json.dumps({"loop_s": r["loop_s"], "events": r["events"]}))
"""

CELLS = (("st", "inprocess", 0.5), ("st", "zenoh", 0.2), ("et", "inprocess", 0.2), ("predict", "inprocess", 0.5))


def one(tree: Path, rule: str, transport: str, horizon: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()))
    out = subprocess.run([sys.executable, "-c", ONE, rule, transport, repr(horizon)], env=env,
                         cwd=tempfile.gettempdir(), capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path, help="tree A (the reference)")
    ap.add_argument("b", type=Path, help="tree B")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cells", help="rule/transport/horizon,... (default: "
                    + ",".join(f"{r}/{t}/{h:g}" for r, t, h in CELLS) + ")")
    args = ap.parse_args(argv)
    cells = CELLS if not args.cells else [
        (r, t, float(h)) for r, t, h in (c.split("/") for c in args.cells.split(","))]
    print(f"{'cell':28} {'events':>7} {'A us/event':>11} {'B us/event':>11} {'B/A median':>11}  [min-max]")
    for rule, transport, horizon in cells:
        a, b, ratios = [], [], []
        events = None
        for k in range(args.repeat):
            order = (args.a, args.b) if k % 2 == 0 else (args.b, args.a)
            got = {tree: one(tree, rule, transport, horizon) for tree in order}
            ra, rb = got[args.a], got[args.b]
            if ra["events"] != rb["events"]:
                print(f"{rule}/{transport}: the trees made {ra['events']} and {rb['events']} events")
                return 1
            events = ra["events"]
            a.append(ra["loop_s"] / events * 1e6)
            b.append(rb["loop_s"] / events * 1e6)
            ratios.append(b[-1] / a[-1])
        print(f"{rule + ' ' + transport + f' {horizon:g} s':28} {events:>7} {statistics.median(a):>11.1f} "
              f"{statistics.median(b):>11.1f} {statistics.median(ratios):>11.3f}  "
              f"[{min(ratios):.3f}-{max(ratios):.3f}]", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
