"""N = 256 agents over Zenoh on 4 hosts (network namespaces) through one router, against the
same scenario in-process; needs root (``ip netns``). The namespaces are created here and removed
at the end, even on failure (orchestrator/bench/netns.py); every process started is stopped.

    sudo python benchmarks/hosts256.py                        # regular256, 4 hosts, 0.002 s
    sudo python benchmarks/hosts256.py --sweep 1,2,4          # wall per virtual s, events/s
    sudo python benchmarks/hosts256.py --agents 64 --horizon 0.0005 --keep /tmp/h64
    sudo python benchmarks/hosts256.py --json > hosts256.json

Prints: the time from launching the host commands (all at once: the start-up storm) to every
agent ready, with its phases; the loop's wall time, events/s and wall time per virtual second;
PSS and RSS per agent process (median, max); whether the log's content is the in-process run's
(yes/no, with both digests); and whatever the host commands printed that looks like a problem.
With ``--sweep``, the same run for each number of hosts. Exit status 0 when every run was
identical to in-process and free of problems. ws256 is no family for this under st: it stops on
the Zeno watch at 4 us of virtual time, at a point over Zenoh that the records thread decides.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def report(row: dict, ref: dict) -> list[str]:
    same = row["digest"] == ref["digest"]
    return [
        f"{row['n']} agents on {row['hosts']} hosts {row['ranges']} through {row['endpoint']}",
        f"  ready           {row['ready_s']:.2f} s from launch (hosts' sessions up "
        f"{_fmt(row['hosts_s'])} s, all tokens {row['tokens_s']:.2f} s, Init {row['init_s']:.2f} s)",
        "  start-up CPU    " + ", ".join(f"{k} {_fmt(v)} s" for k, v in row["startup_cpu_s"].items())
        + f": {_fmt(row['startup_cores'])} cores busy over the ready time",
        f"  loop            {row['loop_s']:.2f} s wall for {row['events']} events = "
        f"{row['events_per_s']:.0f} events/s; {row['wall_per_virtual_s']:.0f} s wall per virtual s "
        f"(in-process: {ref['loop_s']:.2f} s, {ref['events_per_s']:.0f} events/s)",
        f"  memory / agent  PSS median {_fmt(row['pss_mib']['median'], '.1f')} MiB, max "
        f"{_fmt(row['pss_mib']['max'], '.1f')}; RSS median {_fmt(row['rss_mib']['median'], '.1f')} MiB, "
        f"max {_fmt(row['rss_mib']['max'], '.1f')} ({row['agents_measured']} agent processes)",
        f"  identical to in-process: {'yes' if same else 'NO'} (hosts {row['digest'][:16]}, "
        f"in-process {ref['digest'][:16]}); host exit codes {row['host_codes']}",
        f"  problems in the host commands' output: {len(row['problems'])}",
        *[f"    {p}" for p in row["problems"][:10]],
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--scenario", default="regular256",
                   help="built-in family (default regular256; ws256 under st goes Zeno at 4 us)")
    p.add_argument("--agents", type=int, default=None, help="resize the family's graph to N agents")
    p.add_argument("--hosts", type=int, default=4, help="namespaces (default 4)")
    p.add_argument("--horizon", type=float, default=0.002,
                   help="virtual seconds (default 0.002: 5141 events on regular256)")
    p.add_argument("--rule", default="st", help="trigger rule (default st)")
    p.add_argument("--sweep", default=None, metavar="K,K,..",
                   help="run for each number of hosts (e.g. 1,2,4) instead of --hosts alone")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--keep", default=None, metavar="DIR",
                   help="keep the logs (MCAP, host command output) in DIR instead of a temporary one")
    args = p.parse_args(argv)

    from agent import blas
    from orchestrator import hosts as hostmod
    from orchestrator.bench import hosts, netns
    from orchestrator.design import design

    why = netns.unavailable()
    if why is not None:
        print(f"hosts256: {why}", file=sys.stderr)
        return 2
    os.environ.update(blas.one_thread_env())
    sc = hosts.family(args.scenario, args.agents, args.horizon)
    hostmod.router_runtime(sc.n_agents + 8)   # as `run --listen` does: its router serves hosts
    counts = [int(k) for k in args.sweep.split(",")] if args.sweep else [args.hosts]
    dz = design(sc)
    rows = []
    with tempfile.TemporaryDirectory(prefix="hosts256-") as scratch, netns.Net(max(counts)) as net:
        tmp = args.keep or scratch
        ref = hosts.inprocess_run(sc, dz, args.rule, Path(tmp) / "inprocess.mcap")
        for k in counts:
            d = Path(tmp) / f"h{k}"
            d.mkdir()
            print(f"hosts256: {sc.name}, {args.rule}, {args.horizon:g} s on {k} hosts ...",
                  file=sys.stderr, flush=True)
            rows.append(hosts.hosts_run(sc, dz, args.rule, net, k, d))
    ok = all(r["digest"] == ref["digest"] and not r["problems"] and r["host_codes"] == [0] * r["hosts"]
             for r in rows)
    if args.json:
        print(json.dumps({"scenario": sc.name, "rule": args.rule, "horizon_s": args.horizon,
                          "loadavg": os.getloadavg(), "inprocess": ref, "runs": rows}, indent=2))
    else:
        print(f"{sc.name}, rule {args.rule}, horizon {args.horizon:g} s; {ref['events']} events, "
              f"{ref['messages']} messages; load average {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
        for r in rows:
            print("\n".join(report(r, ref)))
        if len(rows) > 1:
            print(f"{'hosts':>6}{'ready s':>9}{'loop s':>9}{'events/s':>10}{'wall s / virtual s':>20}")
            for r in rows:
                print(f"{r['hosts']:>6}{r['ready_s']:>9.2f}{r['loop_s']:>9.2f}{r['events_per_s']:>10.0f}"
                      f"{r['wall_per_virtual_s']:>20.0f}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
