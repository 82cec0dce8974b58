"""The scaling study: messages, events, formation error and wall time against the number of agents.

Two graph families, each generated at every N from the built-in ``regular256`` scenario (the
paper's agents, circular formation with phase 2 pi (i-1)/N, gains ``"auto"`` from lambda_2 and
lambda_N, `orchestrator.gains`) with only its ``[graph]`` table changed:

- ``regular``: random 6-regular (``family = "random_regular"``, d = 6, graph.seed = 0);
- ``ws``: Watts-Strogatz small world (``family = "watts_strogatz"``, k = 6, p = 0.1, seed 0).

N = 8 is these families at 8 agents, not the paper's own graph (its degrees are 2-3, these 6).
Every (family, N) is one sweep (`orchestrator.sweep.run_sweep`, in-process, ``--jobs`` forked
workers) over the rules and seeds; per (family, N, rule) the table gives the medians over the
seeds of messages and events (triggers) per agent per virtual second, the settling time (5 % of
D(0), "-" when D has not settled by the horizon), the final D and the wall time per virtual
second. Horizons are set per N (``--horizon N=S``): the early transient, where events crowd, is
what a short horizon sees, so the per-agent rates are comparable between sizes only at one
horizon; ``--common S`` runs every size at S too.

    PYTHONPATH=$PWD python benchmarks/scaling.py --estimate            # one short run per (N, rule)
    PYTHONPATH=$PWD python benchmarks/scaling.py --big regular1000:st:0.01   # one big run, memory
    PYTHONPATH=$PWD python benchmarks/scaling.py --sizes 8,32,128,512 --seeds 0-2 --jobs 2 \\
        --horizon 8=0.05,32=0.05,128=0.02,512=0.01 --out logs/scaling \\
        --json docs/figures/scaling.json --figure docs/figures/scaling.png

Writes the rows as JSON (every run and the medians) and CSV (the medians) and the figure, and
prints the markdown table. Logs go under ``--out`` and are removed after their row is read
(``--keep-logs`` keeps them: ET at N = 512 writes hundreds of MB).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


#: The families of the study: name -> (the [graph] table without n, words for the table).
FAMILIES: dict[str, tuple[dict[str, Any], str]] = {
    "regular": ({"family": "random_regular", "d": 6, "seed": 0}, "random 6-regular"),
    "ws": ({"family": "watts_strogatz", "k": 6, "p": 0.1, "seed": 0}, "Watts-Strogatz k = 6, p = 0.1"),
}
RULES = ("st", "et", "predict")


def family_scenario_path(family: str, n: int, out: Path) -> Path:
    """The TOML file of ``family`` at ``n`` agents (regular256's scenario, its [graph] replaced),
    written under ``out``/scenarios; its name is ``<family><n>``."""
    from orchestrator.scenario import load_scenario, scenario_from_dict

    data = load_scenario("regular256").to_dict()
    graph, words = FAMILIES[family]
    data["name"] = f"{family}{n}"
    data["description"] = f"{words} graph of {n} paper agents (scaling study), circular formation"
    data["graph"] = {**graph, "n": n}
    data["initial"] = {"seed": 0}
    data["control"]["beta"] = "auto"
    data["control"]["gamma"] = "auto"
    sc = scenario_from_dict(data, source=f"scaling:{family}{n}")
    path = out / "scenarios" / f"{sc.name}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(sc.to_toml())
    return path


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.median(vals) if vals else None


def run_size(family: str, n: int, horizon: float, rules: list[str], seeds: list[int], jobs: int,
             out: Path, keep_logs: bool) -> tuple[list[dict], list[dict]]:
    """One sweep of (family, n) at ``horizon``: (every run's row, the medians per rule)."""
    from orchestrator.sweep import run_sweep

    path = family_scenario_path(family, n, out)
    logs = out / f"{family}{n}_h{horizon:g}"
    t0 = time.perf_counter()
    sw = run_sweep(str(path), rules, seeds, horizon=horizon, out_dir=logs, progress=False,
                   jobs=jobs, overwrite=True)
    took = time.perf_counter() - t0
    runs = []
    for r in sw.rows:
        runs.append({
            "family": family, "n": n, "horizon_s": horizon, "rule": r.rule, "seed": r.seed,
            "messages": r.messages, "events": r.events, "settling_5pct_D0_s": r.settling_5pct_D0,
            "D0": r.D0, "D_final": r.D_final, "diverged_at_s": r.diverged_at,
            "wall_s": r.wall_time_s,
            "messages_per_agent_s": r.messages / (n * horizon),
            "events_per_agent_s": r.events / (n * horizon),
            "wall_per_virtual_s": r.wall_time_s / horizon,
            "events_per_wall_s": (r.events + n) / r.wall_time_s,
        })
    if not keep_logs:
        shutil.rmtree(logs, ignore_errors=True)
    summary = summarise(runs)
    print(f"[scaling] {family}{n} at {horizon:g} s: {len(runs)} runs in {took:.0f} s "
          f"(load average {os.getloadavg()[0]:.1f})", file=sys.stderr, flush=True)
    return runs, summary


def summarise(runs: list[dict]) -> list[dict]:
    """The medians over the seeds per (family, N, horizon, rule), in the order first met, with
    the saving of messages against ``et`` at the same (family, N, horizon). A run that stopped
    without a formation error (D(0) unknown, not diverged) was stopped by the environment's
    Zeno watch: it is counted in ``stopped`` and left out of the medians."""
    keys: list[tuple] = []
    for r in runs:
        k = (r["family"], r["n"], r["horizon_s"], r["rule"])
        if k not in keys:
            keys.append(k)
    summary = []
    for family, n, horizon, rule in keys:
        rs = [x for x in runs if (x["family"], x["n"], x["horizon_s"], x["rule"]) == (family, n, horizon, rule)]
        stopped = [x for x in rs if x["D0"] is None and x["diverged_at_s"] is None]
        ok = [x for x in rs if x not in stopped]
        row = {"family": family, "n": n, "horizon_s": horizon, "rule": rule, "seeds": len(rs)}
        for key in ("messages_per_agent_s", "events_per_agent_s", "settling_5pct_D0_s", "D_final",
                    "wall_per_virtual_s", "events_per_wall_s", "wall_s"):
            row[key] = _median([x[key] for x in ok])
        row["settled"] = sum(x["settling_5pct_D0_s"] is not None for x in ok)
        row["diverged"] = sum(x["diverged_at_s"] is not None for x in ok)
        row["stopped"] = len(stopped)
        summary.append(row)
    for s in summary:
        et = next((e for e in summary if e["rule"] == "et" and
                   (e["family"], e["n"], e["horizon_s"]) == (s["family"], s["n"], s["horizon_s"])), None)
        s["message_saving_vs_et"] = (None if et is None or not et["messages_per_agent_s"]
                                     or s["messages_per_agent_s"] is None
                                     else 1.0 - s["messages_per_agent_s"] / et["messages_per_agent_s"])
    return summary


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None:
        return "-"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def markdown(summary: list[dict]) -> str:
    """The medians as a markdown table, one row per (family, N, rule)."""
    lines = ["| family | N | horizon | rule | messages /agent/s | saving vs et | events /agent/s "
             "| settling 5 % D(0) | final D | wall s / virtual s | events / wall s |",
             "| --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for s in summary:
        sav = s.get("message_saving_vs_et")
        note = (f" ({s['diverged']} diverged)" if s["diverged"] else "") + \
            (f" ({s['stopped']} of {s['seeds']} stopped: Zeno)" if s.get("stopped") else "")
        lines.append(
            f"| {s['family']} | {s['n']} | {s['horizon_s']:g} s | {s['rule']} "
            f"| {_fmt(s['messages_per_agent_s'])} | {'-' if sav is None or s['rule'] == 'et' else f'{100 * sav:.1f} %'} "
            f"| {_fmt(s['events_per_agent_s'])} | {_fmt(s['settling_5pct_D0_s'])} "
            f"| {_fmt(s['D_final'])}{note} "
            f"| {_fmt(s['wall_per_virtual_s'])} | {_fmt(s['events_per_wall_s'])} |")
    return "\n".join(lines)


def figure(summary: list[dict], path: Path) -> Path:
    """Four panels against N (log-log): messages and events per agent per virtual second, wall
    time per virtual second, final D; one line per (rule, family)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("messages_per_agent_s", "messages per agent per virtual s"),
              ("events_per_agent_s", "events (triggers) per agent per virtual s"),
              ("wall_per_virtual_s", "wall s per virtual s (in-process)"),
              ("D_final", "final formation error D"))
    colours = {"st": "tab:blue", "et": "tab:red", "predict": "tab:green"}
    styles = {"regular": "-o", "ws": "--s"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    horizons = sorted({s["horizon_s"] for s in summary},
                      key=lambda h: -sum(s["horizon_s"] == h for s in summary))
    for ax, (key, title) in zip(axes.flat, panels):
        for family in sorted({s["family"] for s in summary}):
            for rule in sorted({s["rule"] for s in summary}):
                for h in horizons:   # the horizon of most rows in full, the others faint
                    pts = sorted((s["n"], s[key]) for s in summary if s["family"] == family
                                 and s["rule"] == rule and s["horizon_s"] == h and s[key])
                    if pts:
                        main = h == horizons[0]
                        ax.plot(*zip(*pts), styles.get(family, "-x"), color=colours.get(rule),
                                alpha=1.0 if main else 0.45, lw=1.6 if main else 1.0,
                                label=f"{rule}, {family}, {h:g} s")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("agents N")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    axes.flat[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Scaling, in-process, gains auto; horizons " + ", ".join(f"{h:g} s" for h in horizons)
                 + " (faint); medians over seeds", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def estimate(sizes: list[int], rules: list[str], family: str, horizon: float, out: Path) -> list[dict]:
    """One run per (N, rule) of seed 0 at ``horizon``: wall time per virtual second, to choose
    the study's horizons (the transient's event rate falls after the first milliseconds, so
    this over-estimates a longer run's cost per virtual second)."""
    from orchestrator import run as run_one
    from orchestrator.scenario import load_scenario

    rows = []
    for n in sizes:
        sc = load_scenario(str(family_scenario_path(family, n, out)), horizon=horizon)
        for rule in rules:
            t0 = time.perf_counter()
            c0 = time.process_time()
            res = run_one(sc, rule, out=out / "estimate", overwrite=True)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            res.path.unlink(missing_ok=True)
            rows.append({"n": n, "rule": rule, "horizon_s": horizon, "wall_s": wall, "cpu_s": cpu,
                         "events": res.total_triggers + n, "messages": res.total_messages,
                         "wall_per_virtual_s": wall / horizon, "cpu_per_virtual_s": cpu / horizon})
            print(f"[estimate] {family}{n} {rule} {horizon:g} s: wall {wall:.1f} s, CPU {cpu:.1f} s, "
                  f"{res.total_triggers + n} events, {res.total_messages} messages; "
                  f"{cpu / horizon:.0f} CPU s per virtual s", file=sys.stderr, flush=True)
    return rows


def big_run(scenario: str, rule: str, horizon: float, out: Path, target: float = 0.5) -> dict:
    """One in-process run of a built-in (e.g. ``regular1000``) at ``horizon``: wall and CPU
    time, events and events per wall second, this process's peak RSS (ru_maxrss: run it in a
    process of its own) beside `orchestrator.capacity.estimate_memory`, and the wall time of
    ``target`` virtual seconds extrapolated linearly (an upper bound when ``horizon`` is in the
    transient, where events crowd)."""
    import resource

    from orchestrator import run as run_one
    from orchestrator.capacity import estimate_memory
    from orchestrator.scenario import load_scenario

    t0 = time.perf_counter()
    sc = load_scenario(scenario, horizon=horizon)
    loaded = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_one(sc, rule, out=out, overwrite=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    size = res.path.stat().st_size
    res.path.unlink(missing_ok=True)
    events = res.total_triggers + sc.n_agents
    row = {"scenario": scenario, "n": sc.n_agents, "rule": rule, "horizon_s": horizon,
           "load_s": loaded, "wall_s": wall, "cpu_s": cpu, "events": events,
           "messages": res.total_messages, "events_per_wall_s": events / wall,
           "events_per_cpu_s": events / cpu, "wall_per_virtual_s": wall / horizon,
           f"wall_for_{target:g}_s_extrapolated": wall * target / horizon,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "estimate_mb": estimate_memory(sc.n_agents, "inprocess").total_mb, "log_mb": size / 1e6,
           "load_average": os.getloadavg()}
    print(json.dumps(row), flush=True)
    return row


def _horizons(text: str, sizes: list[int], default: float) -> dict[int, float]:
    out = {n: default for n in sizes}
    for part in filter(None, (text or "").split(",")):
        n, _, h = part.partition("=")
        out[int(n)] = float(h)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="8,32,128,512", help="agent counts, e.g. 8,32,128,512")
    ap.add_argument("--families", default="regular,ws", help=f"of {', '.join(FAMILIES)}")
    ap.add_argument("--rules", default=",".join(RULES))
    ap.add_argument("--seeds", default="0-2", help="e.g. 0-2 or 0,1,2")
    ap.add_argument("--horizon", default="", help="per N, e.g. 8=0.05,512=0.01 (default --default-horizon)")
    ap.add_argument("--default-horizon", type=float, default=0.05)
    ap.add_argument("--jobs", type=int, default=2, help="forked sweep workers (default 2)")
    ap.add_argument("--out", default="logs/scaling", help="scenario files and logs")
    ap.add_argument("--json", default="docs/figures/scaling.json", help="every run and the medians")
    ap.add_argument("--csv", default="docs/figures/scaling.csv", help="the medians")
    ap.add_argument("--figure", default="docs/figures/scaling.png")
    ap.add_argument("--keep-logs", action="store_true")
    ap.add_argument("--add", metavar="JSON", action="append", default=[],
                    help="start from the rows of an earlier study's --json (e.g. other sizes or seeds)")
    ap.add_argument("--big", metavar="SCENARIO:RULE:HORIZON",
                    help="only one run of a built-in, e.g. regular1000:st:0.01 (wall, events/s, "
                         "peak RSS against the capacity estimate)")
    ap.add_argument("--estimate", action="store_true",
                    help="only one short run (--default-horizon, seed 0, first family) per (N, rule)")
    args = ap.parse_args(argv)

    from orchestrator.sweep import parse_seeds

    sizes = [int(x) for x in args.sizes.split(",") if x]
    families = args.families.split(",")
    rules = args.rules.split(",")
    out = Path(args.out)
    if args.big:
        name, rule, h = args.big.split(":")
        big_run(name, rule, float(h), out / "big")
        return 0
    if args.estimate:
        rows = estimate(sizes, rules, families[0], args.default_horizon, out)
        print(json.dumps(rows, indent=1))
        return 0
    seeds = parse_seeds(args.seeds)
    horizons = _horizons(args.horizon, sizes, args.default_horizon)
    started = time.perf_counter()
    all_runs: list[dict] = []
    for earlier in args.add:
        all_runs += json.loads(Path(earlier).read_text())["runs"]
    if not sizes:   # --sizes "": only the table, figure and files of the --add studies
        _write(args, all_runs, started)
    for n in sizes:
        for family in families:
            runs, _ = run_size(family, n, horizons[n], rules, seeds, args.jobs, out, args.keep_logs)
            all_runs += runs
            _write(args, all_runs, started)   # after every size: a partial study is kept
    print(markdown(summarise(all_runs)))
    return 0


def _write(args: argparse.Namespace, runs: list[dict], started: float) -> None:
    summary = summarise(runs)
    meta = {"command": " ".join(sys.argv), "wall_s": time.perf_counter() - started,
            "load_average": os.getloadavg(), "cpus": os.cpu_count(),
            "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"meta": meta, "summary": summary, "runs": runs}, indent=1))
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(summary[0]))
            w.writeheader()
            w.writerows(summary)
    if args.figure:
        figure(summary, Path(args.figure))


if __name__ == "__main__":
    sys.exit(main())
