"""The in-process engine's speed on the paper scenario under ST, two trees side by side.

Each run is a fresh interpreter with one tree first on PYTHONPATH, running the paper scenario
(seed 0) under ST in-process through `orchestrator.simulation.run`; runs of the two trees
alternate (before, after, before, ...), so that the machine's load falls on both alike. It prints
per tree the median events/s (samples: the 8 initial ones and every trigger) over the loop (agents
ready .. Finish answered, as ``bench`` counts it), the median wall time of the whole run, and the
ratio after/before:

    git worktree add --detach /tmp/before <rev>
    python benchmarks/engine_speed.py --before /tmp/before --after . --repeat 3
    python benchmarks/engine_speed.py --before /tmp/before --after . --horizon 0.3 --profile
    python benchmarks/engine_speed.py --before /tmp/before --after . --together   # a shared machine

Events per CPU second (the process's CPU time over the loop, both threads) are printed beside
them: on a loaded machine they move less than wall-clock figures. With ``--together`` the two
runs of a repeat run at the same time instead of one after the other, so that a load that comes
and goes (other work on the machine) falls on both alike.

``--profile`` adds one profiled run per tree (cProfile on each thread's CPU time, the
recorder's writer thread included)
and the per-event budget by part: the agents' model (numpy calls included), commands and their
msgpack wire, the kernel (environment, release, protocol, swarm), the books, the records'
serialisation, the tallies and the MCAP writer. Profiling inflates small calls: the budget's
shares are what it tells, its absolute figures are profiled microseconds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

#: The child's program: one run, its figures as JSON on the last line of stdout.
CHILD = r"""
import cProfile, json, os, pstats, sys, tempfile, threading, time
from pathlib import Path
from orchestrator import simulation
from orchestrator.design import design
from orchestrator.scenario import load_scenario
from orchestrator.log import writer as _w

H, profile = float(sys.argv[1]), sys.argv[2] == "1"
sc = load_scenario("paper", horizon=H)
dz = design(sc)
marks = {}
profs = []
if profile:   # the recorder's thread under its own profiler
    loop = _w.Recorder._write_loop
    def _profiled(self):
        p = cProfile.Profile(time.thread_time); profs.append(p); p.enable()
        try:
            loop(self)
        finally:
            p.disable()
    _w.Recorder._write_loop = _profiled

def on_start(swarm):
    marks["ready"] = time.perf_counter()
    marks["cpu0"] = time.process_time()
    close = swarm.close
    def timed_close():
        if "end" not in marks:
            marks["end"] = time.perf_counter()
            marks["cpu1"] = time.process_time()
        close()
    swarm.close = timed_close

with tempfile.TemporaryDirectory() as tmp:
    main = cProfile.Profile(time.thread_time) if profile else None
    t0 = time.perf_counter()
    if main: main.enable()
    res = simulation.run(sc, dz, "st", simulation.make_swarm("inprocess", sc.n_agents),
                         simulation.RunOptions(path=Path(tmp) / "st.mcap", progress=False,
                                               on_start=on_start))
    if main: main.disable()
    wall = time.perf_counter() - t0
events = res.total_triggers + sc.n_agents
out = {"events": events, "wall_s": wall, "loop_s": marks["end"] - marks["ready"],
       "cpu_s": marks["cpu1"] - marks["cpu0"]}
if profile:
    st = pstats.Stats(main)
    for p in profs:
        st.add(p)
    out["stats"] = {f"{f}:{l}:{n}": [tt, {f"{cf}:{cl}:{cn}": c[3] for (cf, cl, cn), c in callers.items()}]
                    for (f, l, n), (cc, nc, tt, ct, callers) in st.stats.items()}
print(json.dumps(out))
"""

#: Parts of the per-event budget: (name, substrings of a function's file); first match wins.
PARTS = (
    ("agent model (dynamics, triggering, rules, state, core)",
     ("agent/dynamics", "agent/triggering", "agent/rules", "agent/state", "agent/core",
      "agent/formation", "agent/expressions", "numpy")),
    ("commands and wire (msgpack, runtime)", ("agent/wire", "agent/runtime", "msgpack")),
    ("kernel (environment, release, protocol, swarm)", ("orchestrator/sim/environment",
     "orchestrator/sim/release", "orchestrator/sim/protocols", "orchestrator/sim/events",
     "orchestrator/sim/links", "orchestrator/swarm", "heapq")),
    ("books (rows, D(t), Zeno watch)", ("orchestrator/sim/books", "orchestrator/metrics")),
    ("records (typed records, JSON)", ("agent/records", "json/")),
    ("tallies", ("orchestrator/tallies",)),
    ("MCAP writer (recorder, mcap, zstd)", ("orchestrator/log", "mcap/", "zstandard", "zlib")),
)


#: Builtins that wait (the writer thread idle, the run waiting for it): not work, left out.
WAITS = ("acquire' of '_thread", "time.sleep")


def _part(func: str) -> str | None:
    for name, keys in PARTS:
        if any(k in func for k in keys):
            return name
    return None


def budget(stats: dict, events: int) -> dict[str, float]:
    """Profiled microseconds per event by part: each function's own time to its file's part;
    a builtin's (no file) to its callers' parts, in proportion to the time they spent in it."""
    own: dict[str, float] = {}
    for func, (tt, callers) in stats.items():
        if any(w in func for w in WAITS):
            continue
        part = _part(func)
        if part is None and func.startswith("~"):
            total = sum(callers.values())
            for caller, t in callers.items():
                p = _part(caller) or "other"
                own[p] = own.get(p, 0.0) + (tt * t / total if total else 0.0)
            continue
        p = part or "other"
        own[p] = own.get(p, 0.0) + tt
    return {k: 1e6 * v / events for k, v in own.items()}


def _start(tree: Path, horizon: float, profile: bool = False) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
    return subprocess.Popen([sys.executable, "-c", CHILD, str(horizon), "1" if profile else "0"],
                            env=env, cwd=tree, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(p: subprocess.Popen) -> dict:
    out, err = p.communicate()
    if p.returncode != 0:
        raise SystemExit(f"a run failed (exit {p.returncode}):\n{err[-2000:]}")
    return json.loads(out.strip().splitlines()[-1])


def run_tree(tree: Path, horizon: float, profile: bool = False) -> dict:
    """One run of ``tree``'s code, its figures."""
    return _result(_start(tree, horizon, profile))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example: python benchmarks/engine_speed.py --before /tmp/before "
                                        "--after . --repeat 3 --profile")
    ap.add_argument("--before", type=Path, required=True, help="the tree before the change")
    ap.add_argument("--after", type=Path, default=Path("."), help="the tree after it (default: .)")
    ap.add_argument("--horizon", type=float, default=1.5, help="virtual seconds (default 1.5, the paper's)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per tree, alternating (default 3)")
    ap.add_argument("--profile", action="store_true",
                    help="also one profiled run per tree: the budget by part")
    ap.add_argument("--together", action="store_true",
                    help="run each repeat's two runs at the same time (a load that varies falls on "
                         "both alike; on a machine shared with other work)")
    a = ap.parse_args(argv)
    trees = {"before": a.before, "after": a.after}
    runs: dict[str, list[dict]] = {k: [] for k in trees}
    for r in range(a.repeat):
        if a.together:
            procs = {k: _start(tree, a.horizon) for k, tree in trees.items()}
            done = {k: _result(p) for k, p in procs.items()}
        for k, tree in trees.items():
            res = done[k] if a.together else run_tree(tree, a.horizon)
            runs[k].append(res)
            print(f"  run {r + 1} {k}: {res['events']} events, loop {res['loop_s']:.2f} s, "
                  f"{res['events'] / res['loop_s']:.0f} events/s, wall {res['wall_s']:.2f} s, "
                  f"loop CPU {res['cpu_s']:.2f} s",
                  file=sys.stderr)
    med = {}
    for k, rs in runs.items():
        med[k] = {"events": rs[0]["events"],
                  "events_per_s": statistics.median(x["events"] / x["loop_s"] for x in rs),
                  "wall_s": statistics.median(x["wall_s"] for x in rs),
                  "events_per_cpu_s": statistics.median(x["events"] / x["cpu_s"] for x in rs),
                  "us_per_event": statistics.median(1e6 * x["loop_s"] / x["events"] for x in rs)}
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    how = "pairs run at the same time" if a.together else "alternating runs"
    print(f"paper ST in-process, horizon {a.horizon:g} s, medians of {a.repeat} {how}"
          + (f" (load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f})" if load else ""))
    print(f"{'tree':8} {'events':>8} {'events/s':>10} {'us/event':>9} {'wall s':>8} {'events/CPU s':>13}")
    for k, m in med.items():
        print(f"{k:8} {m['events']:8d} {m['events_per_s']:10.0f} {m['us_per_event']:9.1f} {m['wall_s']:8.2f} "
              f"{m['events_per_cpu_s']:13.0f}")
    b, f = med["before"], med["after"]
    print(f"after/before: events/s x{f['events_per_s'] / b['events_per_s']:.2f}, "
          f"wall x{f['wall_s'] / b['wall_s']:.2f}, events per CPU second x"
          f"{f['events_per_cpu_s'] / b['events_per_cpu_s']:.2f}")
    if med["before"]["events"] != med["after"]["events"]:
        print("WARNING: the trees ran different numbers of events")
    if a.profile:
        budgets = {}
        for k, tree in trees.items():
            res = run_tree(tree, a.horizon, profile=True)
            budgets[k] = budget(res["stats"], res["events"])
        names = [n for n, _ in PARTS] + ["other"]
        print("\nper-event budget, profiled CPU us per event (cProfile, thread CPU time; one run per tree)")
        print(f"{'part':56} {'before':>8} {'after':>8}")
        for n in names:
            print(f"{n:56} {budgets['before'].get(n, 0.0):8.1f} {budgets['after'].get(n, 0.0):8.1f}")
        print(f"{'total':56} {sum(budgets['before'].values()):8.1f} {sum(budgets['after'].values()):8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
