"""`bench`: what the co-simulation costs on this machine against the raw Zenoh transport."""

from __future__ import annotations

import argparse
import json

EXAMPLES = """examples:
  python -m orchestrator bench --quick             # about 1 min (see below): every figure, small sizes
  python -m orchestrator bench --repeat 3          # about 13 min (see below): N = 8, 32, 64 (+128 in-process)
  python -m orchestrator bench --sizes 8,32 --json > bench.json
  python -m orchestrator bench --full              # N = 128 over Zenoh too
  python -m orchestrator bench --against-n 8,32,128,512,1000 --rules st,predict
                                                   # only: in-process cost against N (6-regular)

Sections: (a) raw Zenoh round trips and 3-neighbour fan-out, with their CPU time, (b) the paper
scenario under ST over Zenoh and in-process (cost per event against (a), CPU time per event and
the floor it sets, the in-process floor of records and wire messages), (f) one ST event over
Zenoh step by step (traced), (c) agent start-up and memory per agent, (d) ET cost per monitoring
check, (e) scale: ST against N and against the number of events, (g) sequential against
parallel grants; then what bounds the figures: each headline figure beside the measured factor
that bounds it (the transport's round trips, the CPU time per event over the cores, the records'
share, the run's parallelism).
Figures are medians over --repeat runs with their spread [min-max]; progress goes to stderr.
Times above: measured on 2 cores: --quick 77 s idle (load average 1.0, one run, 2026-12-20) and
50-71 s loaded (median of 3 runs 62 s, load average 3-10: this machine's speed varies by hours),
--repeat 3 13 min (one run, load average 15-24). The report ends with how long the bench took.
"""


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text}: expected comma-separated agent counts, e.g. 8,32,64") from None
    if not sizes or min(sizes) < 3:
        raise argparse.ArgumentTypeError(f"{text}: expected agent counts >= 3")
    return sizes


def _positive(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise argparse.ArgumentTypeError(f"{text}: expected an integer >= 1")
    return k


HELP = "measure the co-simulation's costs against raw Zenoh on this machine"
DESCRIPTION = ("Measure, in one run and side by side: raw Zenoh latencies, the paper scenario's cost "
               "per event (ST, Zenoh and in-process) and what bounds it (CPU time, floors, the steps "
               "of an event), agent start-up and memory, the ET cost per check, and how wall time "
               "grows with N and with the number of events.")


def add_parser(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench", help=HELP, description=DESCRIPTION, epilog=EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("--repeat", type=_positive, default=1, help="repeat each figure K times (default 1)")
    b.add_argument("--quick", action="store_true",
                   help="short horizons, fewer samples, N = 8 and 16: a smoke run of every figure, "
                        "about a minute on 2 cores (77 s idle; 50-71 s at load average 3-10)")
    b.add_argument("--sizes", type=_sizes, default=None,
                   help="agent counts for start-up and scale (default 8,32,64; --quick: 8,16)")
    b.add_argument("--samples", type=_positive, default=None,
                   help="latency samples per Zenoh figure (default 500; --quick: 100)")
    b.add_argument("--full", action="store_true",
                   help="also run N = 128 over Zenoh (default: in-process only)")
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--against-n", type=_sizes, default=None, metavar="SIZES",
                   help="instead of the sections above: in-process runs of a random 6-regular "
                        "graph of each N (e.g. 8,32,128,512,1000): wall time per virtual second, "
                        "events/s, CPU time per event, peak RSS against the estimate")
    b.add_argument("--rules", default="st", help="with --against-n: the rules, e.g. st,predict (default st)")
    b.add_argument("--horizon", type=float, default=None,
                   help="with --against-n: virtual seconds per run (default 0.002)")


def run(args: argparse.Namespace) -> int:
    from ..bench import format_report, run_bench, settings

    if args.against_n:
        from ..bench import scale
        from ..bench.common import progress

        res = scale.against_n(args.against_n, args.rules.split(","),
                              args.horizon or scale.AGAINST_N_HORIZON_S, args.repeat, progress)
        print(json.dumps(res, indent=2) if args.json else scale.format_against_n(res))
        return 0

    cfg = settings(repeat=args.repeat, quick=args.quick, sizes=args.sizes, full=args.full,
                   samples=args.samples)
    res = run_bench(cfg)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(format_report(res))
    return 0
