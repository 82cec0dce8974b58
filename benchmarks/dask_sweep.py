"""Throughput of a sweep on a Dask cluster over TLS against the local pool, side by side.

The cluster: a scheduler and two workers of one thread each, every one in a network namespace of
its own on one switched private /24 (tests/lan.py), every link TLS with certificates of one CA;
the client (this process) in the machine's own namespace. The local pool: two forked processes
(`orchestrator.sweep.execute.LocalPool`), forked from this process once it has made the imports
a run needs (as the workers did with ``--preload``). Both run the same cells (default: 200 runs, rule st
of the paper scenario, seeds 0-199, horizon 0.02 s: 1224 ST events, about 0.3-0.5 s a run on
an idle core), in turn (pool, cluster, pool, cluster, ... ``--repeat`` times each) so that the
load of a shared machine falls on both alike. Prints each timing, the median throughputs
(runs/s), their ratio (cluster / pool), whether the two tables are identical (wall time aside)
and the logs' content too, and the load average before and after. Needs root and iproute2.

    sudo PYTHONPATH=$PWD python benchmarks/dask_sweep.py                  # 200 runs, twice each
    sudo PYTHONPATH=$PWD python benchmarks/dask_sweep.py --runs 40 --repeat 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the namespaces' helper, shared with the tests

from orchestrator.log.digest import content_digest  # noqa: E402


def strip(row) -> dict:
    return {k: v for k, v in row.to_json().items() if k not in ("wall_time_s", "log")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per sweep (seeds 0..RUNS-1)")
    ap.add_argument("--horizon", type=float, default=0.02, help="virtual seconds per run")
    ap.add_argument("--rule", default="st")
    ap.add_argument("--repeat", type=int, default=2, help="sweeps of each, in turn")
    args = ap.parse_args(argv)

    from lan import Lan, TlsCluster, netns_unavailable
    from orchestrator.scenario import load_scenario
    from orchestrator.sweep.execute import LocalPool
    from orchestrator.sweep.plan import plan_cells

    why = netns_unavailable()
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
        return 2
    import dataclasses
    import signal

    def stop(signum, _frame):  # the namespaces and processes removed on SIGTERM and SIGINT too
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    t0 = time.perf_counter()
    planned = plan_cells(load_scenario("paper", horizon=args.horizon), [args.rule],
                         list(range(args.runs)), {}, "inprocess", Path("."))
    print(f"{args.runs} cells planned (a design each) in {time.perf_counter() - t0:.1f} s")
    from orchestrator.sweep.cluster import dask_setup

    dask_setup(None)  # the pool's forks inherit the imports a run needs, as the workers preload them
    print(f"load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    times: dict[str, list[float]] = {"pool": [], "dask": []}
    last: dict[str, tuple[list, list]] = {}
    with tempfile.TemporaryDirectory(prefix="fcs-dask-bench-") as tmp:
        tmp = Path(tmp)
        lan = Lan(3)
        try:
            tc = TlsCluster(lan, tmp / "cluster")
            t0 = time.perf_counter()
            with tc.client():
                pass
            print(f"cluster up (scheduler + 2 workers over TLS, in namespaces): "
                  f"{time.perf_counter() - t0:.1f} s")
            for k in range(args.repeat):
                for kind in ("pool", "dask"):
                    out = tmp / f"{kind}{k}"
                    out.mkdir()
                    cells = [dataclasses.replace(c, path=out / c.path.name) for c in planned]
                    t = time.perf_counter()
                    if kind == "pool":
                        rows = [o.row for o in sorted(LocalPool(2).run(cells), key=lambda o: o.index)]
                    else:
                        outcomes = list(tc.executor().run(cells))
                        bad = [o for o in outcomes if not o.ok]
                        if bad:
                            print(f"error: {len(bad)} runs failed, e.g. {bad[0].error}",
                                  file=sys.stderr)
                            return 1
                        rows = [o.row for o in sorted(outcomes, key=lambda o: o.index)]
                    wall = time.perf_counter() - t
                    times[kind].append(wall)
                    print(f"{kind:4s} #{k + 1}: {args.runs} runs in {wall:6.1f} s = "
                          f"{args.runs / wall:5.2f} runs/s   (load {os.getloadavg()[0]:.1f})",
                          flush=True)
                    if k == args.repeat - 1:
                        last[kind] = (rows, [c.path for c in cells])
        finally:
            lan.close()
        same_rows = [strip(r) for r in last["pool"][0]] == [strip(r) for r in last["dask"][0]]
        same_logs = all(content_digest(a) == content_digest(b)
                        for a, b in zip(last["pool"][1], last["dask"][1]))
    rate = {k: args.runs / statistics.median(v) for k, v in times.items()}
    print(f"median throughput: pool of 2 {rate['pool']:.2f} runs/s, dask (2 workers x 1 thread, "
          f"TLS) {rate['dask']:.2f} runs/s; ratio dask/pool {rate['dask'] / rate['pool']:.2f} "
          f"(target >= 0.85)")
    print(f"tables identical (wall time aside): {same_rows}; logs' content identical: {same_logs}")
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    return 0 if same_rows and same_logs else 1


if __name__ == "__main__":
    raise SystemExit(main())
