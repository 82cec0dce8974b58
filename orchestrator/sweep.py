"""Sweeps: several rules, seeds and parameter values on one scenario, one table of what each costs.

Every combination (parameter values x seed x rule) is one ordinary run (`orchestrator.simulation.run`,
in-process by default) writing its own MCAP log. From each run the sweep takes the messages and
events (the tallies), the settling times and the final formation error D(T) (the run's figures),
the wall time, and the violations of (13) sampled on the recording grid, read back from the log's
``/agent_<i>/state`` records: a grid sample of agent i violates (13) when
``e_norm > mu_e * p_norm`` (||p_i(t_k) - p_i(t)|| > mu_e ||p_i(t)||).

Parameters that can be swept are scenario fields (`SWEEPABLE`); each value gives a new scenario
built through `scenario_from_dict`, validated and designed again, so a value the scenario cannot
take is refused with its field named, as when loading a file.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

from .errors import ScenarioError
from .outpaths import output_dir, refuse_existing

#: Sweepable parameters: name -> (section, key) of the scenario's TOML layout (`Scenario.to_dict`).
SWEEPABLE: dict[str, tuple[str, str]] = {
    "kappa": ("control", "kappa"),
    "alpha": ("control", "alpha"),
    "beta": ("control", "beta"),
    "gamma": ("control", "gamma"),
    "mu_e": ("thresholds", "mu_e"),
    "mu_E": ("thresholds", "mu_E"),
    "monitor_period": ("run", "monitor_period"),
    "record_period": ("run", "record_period"),
    # the network between the agents (docs/network.md): constant values of its table's keys
    "network.delay": ("network", "delay"),
    "network.loss": ("network", "loss"),
    "network.bandwidth": ("network", "bandwidth"),
    "network.reply_timeout": ("network", "reply_timeout"),
    "network.retries": ("network", "retries"),
}


def parse_seeds(text: str) -> list[int]:
    """``"0-4"``, ``"0,3,7"`` or ``"0-2,9"`` -> the seeds, in the order given, without repeats."""
    out: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        try:
            if "-" in part[1:]:
                lo_s, hi_s = part.split("-", 1)
                lo, hi = int(lo_s), int(hi_s)
                if hi < lo:
                    raise ValueError
                vals = range(lo, hi + 1)
            else:
                vals = [int(part)]
        except ValueError:
            raise ScenarioError([("--seeds", text, f"expected seeds like 0-4 or 0,3,7; bad part {part!r}")],
                                "--seeds") from None
        for v in vals:
            if v < 0:
                raise ScenarioError([("--seeds", text, "expected seeds >= 0")], "--seeds")
            if v not in out:
                out.append(v)
    if not out:
        raise ScenarioError([("--seeds", text, "expected at least one seed")], "--seeds")
    return out


def _param_value(v: str) -> float | int | bool:
    v = v.strip()
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    try:
        return int(v)
    except ValueError:
        return float(v)


def parse_param(text: str) -> tuple[str, list[float | int | bool]]:
    """``"kappa=2,3"`` -> ("kappa", [2, 3]); ``"rule.scan_step=1e-6,2e-6"`` sweeps a parameter of
    the rule (the scenario's ``[rule]`` table; checked by the rule when the run starts)."""
    name, sep, vals = str(text).partition("=")
    name = name.strip()
    is_rule = name.startswith("rule.") and len(name) > len("rule.")
    if not sep or not (is_rule or name in SWEEPABLE):
        raise ScenarioError([("--param", text, f"expected NAME=V1,V2,... with NAME one of "
                                               f"{', '.join(SWEEPABLE)}, or rule.<parameter>")],
                            "--param")
    try:
        values = [_param_value(v) for v in vals.split(",") if v.strip()]
    except ValueError:
        raise ScenarioError([("--param", text, "expected numbers (or true/false) after '='")],
                            "--param") from None
    if not values:
        raise ScenarioError([("--param", text, "expected at least one value after '='")], "--param")
    return name, values


def scenario_with(scenario: Any, params: dict[str, Any], rule: str | None = None) -> Any:
    """A copy of ``scenario`` with the given `SWEEPABLE` fields and ``rule.<name>`` parameters
    replaced, validated again. With ``rule``, the copy runs that rule and keeps only the
    parameters it declares (a sweep's ``[rule]`` table serves several rules)."""
    if not params and rule is None:
        return scenario
    from agent.rules import get_rule

    from .scenario import scenario_from_dict

    data = scenario.to_dict()
    for name, value in params.items():
        section, key = ("rule", name[len("rule."):]) if name.startswith("rule.") else SWEEPABLE[name]
        if section == "network" and key == "bandwidth" and value == 0:
            data.setdefault("network", {})  # bandwidth 0 in a sweep: no sending time
            data["network"].pop("bandwidth", None)
            continue
        data[section] = {**data.get(section, {}), key: value}
    if rule is not None:
        data["run"] = {**data.get("run", {}), "rule": rule}
        declared = {p.name for p in get_rule(rule).params}
        kept = {k: v for k, v in (data.get("rule") or {}).items() if k in declared}
        data.pop("rule", None)
        if kept:
            data["rule"] = kept
    from .validate import toml_text

    shown = ", ".join(f"{k} = {toml_text(v)}" for k, v in params.items())
    return scenario_from_dict(data, source=f"{scenario.source} with {shown}" if shown else scenario.source)


def violations_13(path: str | Path, mu_e: float, n_agents: int) -> tuple[int, int]:
    """(violations, samples): grid samples of ``/agent_<i>/state`` with e_norm > mu_e * p_norm."""
    from agent.records import agent_topics

    from .logread import iter_records

    bad = total = 0
    for _topic, _t, rec in iter_records(path, topics=agent_topics(n_agents, ("state",))):
        total += 1
        if rec["e_norm"] > mu_e * rec["p_norm"]:
            bad += 1
    return bad, total


@dataclass(frozen=True)
class SweepRow:
    """One run of a sweep."""

    rule: str
    seed: int | None
    params: dict
    messages: int
    events: int
    by_condition: dict
    settling_5pct_D0: float | None
    settling_2pct_D0: float | None
    settling_5pct_peak: float | None
    D0: float | None
    D_final: float | None
    violations_13: int
    samples: int
    wall_time_s: float
    log: str
    diverged_at: float | None = None    # s: the formation diverged there and the run stopped
    delivered: int | None = None        # under a network: messages delivered, lost
    lost: int | None = None
    age_mean_s: float | None = None     # under a network: mean age of the values used

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class Sweep:
    """A sweep's rows, in run order, and what produced them."""

    scenario: str
    horizon: float
    transport: str
    rules: list[str]
    seeds: list[int]
    params: dict[str, list[float]]
    rows: list[SweepRow] = field(default_factory=list)

    def combos(self) -> list[dict[str, float]]:
        names = list(self.params)
        return [dict(zip(names, vals)) for vals in itertools.product(*(self.params[n] for n in names))]

    def summary(self) -> list[dict]:
        """Per (parameters, rule): sums over the seeds, and the saving of messages against ``st``
        (or the first rule) with the same parameters."""
        out = []
        for combo in self.combos():
            groups = {}
            for rule in self.rules:
                rs = [r for r in self.rows if r.rule == rule and r.params == combo]
                if not rs:
                    continue
                settle = [r.settling_5pct_D0 for r in rs]
                groups[rule] = {
                    "rule": rule, "params": combo, "runs": len(rs),
                    "messages": sum(r.messages for r in rs), "events": sum(r.events for r in rs),
                    "violations_13": sum(r.violations_13 for r in rs),
                    "settling_5pct_D0": settle,
                    "D_final_max": max((r.D_final for r in rs if r.D_final is not None), default=None),
                    "diverged": sum(r.diverged_at is not None for r in rs),
                    "wall_time_s": sum(r.wall_time_s for r in rs),
                }
            ref = "st" if "st" in groups else (next(iter(groups)) if groups else None)
            for rule, g in groups.items():
                base = groups[ref]["messages"] if ref else 0
                g["reference"] = ref
                g["message_saving_vs_reference"] = (1 - g["messages"] / base) if base else None
                out.append(g)
        return out

    def to_json(self) -> dict:
        return {"scenario": self.scenario, "horizon": self.horizon, "transport": self.transport,
                "rules": self.rules, "seeds": self.seeds, "params": self.params,
                "runs": [r.to_json() for r in self.rows], "summary": self.summary()}


def run_sweep(source: str | None, rules: Sequence[str], seeds: Sequence[int],
              params: dict[str, list[float]] | None = None, *, horizon: float | None = None,
              transport: str = "inprocess", out_dir: str | Path = "logs/sweep",
              progress: bool | None = None, on_row: Callable[[SweepRow], None] | None = None,
              jobs: int = 1, overwrite: bool = True) -> Sweep:
    """Run every (parameters, seed, rule) combination of a scenario; returns the `Sweep`.

    Logs go to ``out_dir`` as ``<scenario>_<rule>_seed<N>[_<param>-<value>...].mcap``; with
    ``overwrite = False`` (the command line's default) a log that exists already is refused
    before any run starts (`orchestrator.outpaths.OutputPathError`), as is an ``out_dir``
    that is a file. ``jobs`` > 1 runs that many in-process runs at once in forked worker
    processes (one per core is what a run can use); the rows, their order and the logs are the
    same as with ``jobs = 1``. ``progress``: None shows it on stderr (a bar on a terminal, else
    a line per 10 % of the runs, `orchestrator.progress.Progress`), False not at all.
    """
    from agent.rules import RuleError, get_rule, load_plugins

    from .design import design, require_runnable
    from .scenario import load_scenario

    params = dict(params or {})
    try:
        load_plugins()
        for r in rules:
            get_rule(r)
    except RuleError as exc:
        raise ScenarioError([("--rules", ",".join(rules), str(exc))], "--rules") from None
    if jobs < 1:
        raise ScenarioError([("--jobs", jobs, "expected an integer >= 1")], "--jobs")
    if jobs > 1 and transport != "inprocess":
        raise ScenarioError([("--jobs", jobs, "expected 1 with --transport zenoh (runs over Zenoh "
                              "already use every core; parallel runs would only share them)")], "--jobs")
    base = load_scenario(source, horizon=horizon)
    from agent.rules import param_problems

    problems = param_problems(rules, base.rule_params)
    if problems:
        raise ScenarioError(problems, "--rules")
    sw = Sweep(base.name, base.horizon, transport, list(rules), list(seeds), params)
    out_dir = output_dir(out_dir, "--out", "the MCAP logs")
    tasks: list[_Task] = []
    for combo in sw.combos():
        given = {**base.rule_params,
                 **{k[len("rule."):]: v for k, v in combo.items() if k.startswith("rule.")}}
        problems = param_problems(rules, given)
        if problems:
            raise ScenarioError(problems, "--param")
        tag = "".join(f"_{k}-{v:g}" for k, v in combo.items())
        for seed in seeds:
            dz = None
            for rule in rules:
                sc = scenario_with(base.with_overrides(seed=seed), combo, rule)
                if dz is None:  # the design does not depend on the rule
                    dz = design(sc)
                    require_runnable(dz)
                tasks.append(_Task(rule, seed, dict(combo), sc, dz, transport,
                                   out_dir / f"{sc.name}_{rule}_seed{seed}{tag}.mcap", tag))
    jobs = min(jobs, len(tasks)) if tasks else 1
    if jobs > 1 and "fork" not in multiprocessing.get_all_start_methods():
        raise ScenarioError([("--jobs", jobs, "expected 1 on this platform (no fork)")], "--jobs")
    refuse_existing([t.path for t in tasks], overwrite,
                    elsewhere="--out DIR for another directory")
    output_dir(out_dir, "--out", "the MCAP logs", create=True)
    bar = None
    if progress is not False:
        from .progress import Progress

        # no tqdm monitor thread when the workers fork from this process
        bar = Progress(len(tasks), "sweep", unit="run", monitor=jobs == 1)

    def one_by_one() -> Iterator[SweepRow]:
        for task in tasks:
            if bar is not None:
                bar.set_postfix_str(f"{task.rule} seed {task.seed}{' ' + task.tag[1:] if task.tag else ''}")
            yield _run_task(task)

    rows = _run_parallel(tasks, jobs) if jobs > 1 else one_by_one()
    try:
        for row in rows:
            sw.rows.append(row)
            if on_row is not None:
                on_row(row)
            if bar is not None:
                bar.update(1)
    finally:
        rows.close()  # a parallel sweep stopped early interrupts its runs in flight
        if bar is not None:
            bar.close()
    return sw


@dataclass(frozen=True)
class _Task:
    """One run of a sweep, everything it needs (workers get it through fork, not pickling: a
    scenario holds compiled expressions)."""

    rule: str
    seed: int | None
    params: dict
    scenario: Any
    design: Any
    transport: str
    path: Path
    tag: str


def _run_task(task: _Task) -> SweepRow:
    from . import simulation

    t0 = time.perf_counter()
    swarm = simulation.make_swarm(task.transport, task.scenario.n_agents)
    res = simulation.run(task.scenario, task.design, task.rule, swarm,
                         simulation.RunOptions(path=task.path, progress=False))
    wall = time.perf_counter() - t0
    bad, samples = violations_13(task.path, float(task.design.mu_e), task.scenario.n_agents)
    by_cond: dict[str, int] = {}
    for a in res.agents:
        for c, k in a["triggers"]["by_condition"].items():
            by_cond[c] = by_cond.get(c, 0) + int(k)
    st = res.settling
    tot = res.tallies["totals"]
    div = res.diverged
    return SweepRow(
        rule=task.rule, seed=task.seed, params=dict(task.params), messages=res.total_messages,
        events=res.total_triggers, by_condition=by_cond,
        settling_5pct_D0=st.get("settling_5pct_D0"), settling_2pct_D0=st.get("settling_2pct_D0"),
        settling_5pct_peak=st.get("settling_5pct_peak"),
        D0=st.get("D0"), D_final=None if div else st.get("D_final"), violations_13=bad,
        samples=samples, wall_time_s=wall, log=str(task.path),
        diverged_at=div["t"] if div else None, delivered=tot.get("delivered"),
        lost=tot.get("lost"), age_mean_s=(tot.get("age_of_information") or {}).get("mean_s"))


#: The tasks of the parallel sweep being run: set before the workers fork, read by them by index.
_TASKS: list[_Task] = []


def _worker(k: int, conn: Any) -> None:
    """A forked worker: run task k, send its row (or what went wrong, as text) and exit."""
    try:
        conn.send(("row", _run_task(_TASKS[k])))
    except KeyboardInterrupt:
        conn.send(("error", "interrupted"))
    except BaseException as exc:  # noqa: BLE001 - reported by the parent
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _run_parallel(tasks: list[_Task], jobs: int) -> Iterator[SweepRow]:
    """The rows of ``tasks`` in task order, computed by up to ``jobs`` forked workers at a time
    (one process per run; no Zenoh session or other thread is open here when they fork). When
    the caller stops early (an error, Ctrl-C), the runs in flight get SIGINT, finish their logs
    as interrupted, and are waited for; no further run starts."""
    import os
    import signal
    from multiprocessing.connection import wait

    from .errors import RunError

    global _TASKS
    _TASKS = tasks
    ctx = multiprocessing.get_context("fork")
    running: dict[int, tuple[Any, Any]] = {}
    done: dict[int, tuple[str, Any]] = {}
    started = emitted = 0
    try:
        while emitted < len(tasks):
            while started < len(tasks) and len(running) < jobs:
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_worker, args=(started, send), daemon=True)
                proc.start()
                send.close()
                running[started] = (proc, recv)
                started += 1
            ready = wait([recv for _, recv in running.values()])
            for k, (proc, recv) in list(running.items()):
                if recv not in ready:
                    continue
                try:
                    done[k] = recv.recv()
                except EOFError:
                    proc.join()
                    done[k] = ("error", f"its worker process ended with exit code {proc.exitcode}")
                proc.join()
                recv.close()
                del running[k]
            while emitted in done:
                kind, value = done.pop(emitted)
                t = tasks[emitted]
                if kind != "row":
                    raise RunError(f"run {t.rule}, seed {t.seed}{' ' + t.tag[1:] if t.tag else ''} "
                                   f"({t.path}): {value}")
                yield value
                emitted += 1
    finally:
        for proc, _ in running.values():
            try:
                os.kill(proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for proc, recv in running.values():
            proc.join(10.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
            recv.close()


# ---------------------------------------------------------------------------- output
def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def format_table(sw: Sweep) -> str:
    """One line per run, then the sums per rule (and parameters) with the saving against st."""
    pnames = list(sw.params)
    net = any(r.lost is not None for r in sw.rows)
    head = (["rule", "seed"] + pnames + ["messages"] + (["lost", "age ms"] if net else [])
            + ["events", "by condition", "settle5%D0", "settle2%D0", "D_final", "viol(13)", "wall s"])
    body = []
    for r in sw.rows:
        conds = " ".join(f"{c}:{k}" for c, k in r.by_condition.items())
        final = (f"diverged@{r.diverged_at:.3g}s" if r.diverged_at is not None
                 else f"{r.D_final:.4g}" if r.D_final is not None else "-")
        extra = ([str(r.lost) if r.lost is not None else "-",
                  f"{1e3 * r.age_mean_s:.3g}" if r.age_mean_s is not None else "-"] if net else [])
        body.append([r.rule, str(r.seed)] + [f"{r.params[p]:g}" for p in pnames] + [str(r.messages)]
                    + extra + [str(r.events), conds, _s(r.settling_5pct_D0), _s(r.settling_2pct_D0),
                               final, f"{r.violations_13}/{r.samples}", f"{r.wall_time_s:.1f}"])
    lines = [f"sweep of {sw.scenario}, horizon {sw.horizon:g} s, {sw.transport}, seeds "
             f"{','.join(map(str, sw.seeds))}"]
    lines += _columns(head, body)
    summ = sw.summary()
    if summ:
        lines.append("")
        lines.append(f"sums over seeds {','.join(map(str, sw.seeds))}")
        h2 = ["rule"] + pnames + ["messages", "events", "viol(13)", "diverged", "saving", "vs"]
        b2 = []
        for g in summ:
            sv = g["message_saving_vs_reference"]
            b2.append([g["rule"]] + [f"{g['params'][p]:g}" for p in pnames] + [
                str(g["messages"]), str(g["events"]), str(g["violations_13"]),
                f"{g['diverged']}/{g['runs']}",
                "-" if sv is None or g["rule"] == g["reference"] else f"{100 * sv:+.1f}%",
                g["reference"] or "-"])
        lines += _columns(h2, b2)
    return "\n".join(lines)


_LEFT = ("rule", "by condition", "vs")


def _columns(head: list[str], body: Iterable[list[str]]) -> list[str]:
    """Aligned text columns: names and conditions to the left, numbers to the right."""
    body = list(body)
    widths = [max([len(head[c])] + [len(row[c]) for row in body]) for c in range(len(head))]

    def fmt(row: list[str]) -> str:
        return "  ".join(v.ljust(w) if head[c] in _LEFT else v.rjust(w)
                         for c, (v, w) in enumerate(zip(row, widths))).rstrip()

    return [fmt(head)] + [fmt(r) for r in body]


def to_json_text(sw: Sweep) -> str:
    return json.dumps(sw.to_json(), indent=2)


def figure(sw: Sweep, path: str | Path) -> Path:
    """With swept parameters, `figure_vs_params`; without, messages against final formation
    error D(T), one marker series per rule."""
    if sw.params:
        return figure_vs_params(sw, path)
    return figure_scatter(sw, path)


def figure_vs_params(sw: Sweep, path: str | Path) -> Path:
    """Final formation error, settling time (5 % of D(0)) and messages (rows) against each swept
    parameter (columns): one colour per rule, one line style per value of the other parameters;
    the median over the seeds (with one line per rule, the seeds' range as a band); a diverged
    run is an x at the top of the D panel."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    import numpy as np

    names = list(sw.params)
    fig = Figure(figsize=(4.2 * len(names) + 1.5, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, len(names), squeeze=False, sharex="col")
    metrics = (("D_final", "final D(T)"), ("settling_5pct_D0", "settling, 5% of D(0) (s)"),
               ("messages", "messages (total)"))
    styles = ("-", "--", ":", "-.")
    for c, name in enumerate(names):
        others = [n for n in names if n != name]
        rules = [r for r in sw.rules if any(x.rule == r for x in sw.rows)]
        combos = sorted({tuple(r.params[o] for o in others) for r in sw.rows})
        for ci, rule in enumerate(rules):
            colour = f"C{ci}"
            for k, ov in enumerate(combos):
                rs = [r for r in sw.rows if r.rule == rule and tuple(r.params[o] for o in others) == ov]
                xs = sorted({r.params[name] for r in rs})
                for row, (attr, ylabel) in enumerate(metrics):
                    ax = axes[row][c]
                    med, lo, hi = [], [], []
                    for x in xs:
                        vals = [getattr(r, attr) for r in rs if r.params[name] == x]
                        vals = [v for v in vals if v is not None]
                        med.append(float(np.median(vals)) if vals else np.nan)
                        lo.append(min(vals) if vals else np.nan)
                        hi.append(max(vals) if vals else np.nan)
                    ax.plot(xs, med, marker="o", ms=3, color=colour, ls=styles[k % len(styles)])
                    if len(combos) == 1:
                        ax.fill_between(xs, lo, hi, alpha=0.12, color=colour)
                    if attr == "D_final":
                        div = [r.params[name] for r in rs if r.diverged_at is not None]
                        if div:
                            ax.plot(div, [1.0] * len(div), "x", color=colour, ms=9,
                                    transform=ax.get_xaxis_transform(), clip_on=False)
                    ax.set_ylabel(ylabel, fontsize=8)
                    ax.grid(True, alpha=0.3)
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color=f"C{ci}", label=rule) for ci, rule in enumerate(rules)]
        if others:
            handles += [Line2D([], [], color="0.3", ls=styles[k % len(styles)],
                               label=", ".join(f"{o}={v:g}" for o, v in zip(others, ov)))
                        for k, ov in enumerate(combos)]
        axes[0][c].legend(handles=handles, fontsize=7)
        for row in range(3):
            ax = axes[row][c]
            vals = sw.params[name]
            pos = [v for v in vals if v > 0]
            if pos and max(pos) > 20 * min(pos):   # 0 among them: linear near 0, log beyond
                ax.set_xscale("log") if len(pos) == len(vals) else ax.set_xscale(
                    "symlog", linthresh=min(pos), linscale=0.5)
            if row == 1 and not any(r.settling_5pct_D0 is not None for r in sw.rows):
                ax.text(0.5, 0.5, "no run settled within the horizon", ha="center",
                        va="center", transform=ax.transAxes, fontsize=9, color="0.4")
            if row != 1 and any(getattr(r, metrics[row][0]) for r in sw.rows):
                ys = [getattr(r, metrics[row][0]) for r in sw.rows if getattr(r, metrics[row][0])]
                if ys and min(ys) > 0 and max(ys) > 20 * min(ys):
                    ax.set_yscale("log")
        axes[2][c].set_xlabel(name)
    fig.suptitle(f"{sw.scenario}, T = {sw.horizon:g} s, seeds {','.join(map(str, sw.seeds))}: "
                 f"median over the seeds; x: a diverged run", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def figure_scatter(sw: Sweep, path: str | Path) -> Path:
    """Messages against final formation error D(T), one marker series per rule (and parameters)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    groups: dict[str, list[SweepRow]] = {}
    for r in sw.rows:
        label = r.rule + "".join(f", {k}={v:g}" for k, v in r.params.items())
        groups.setdefault(label, []).append(r)
    markers = "os^Dv<>P*X"
    for n, (label, rs) in enumerate(groups.items()):
        pts = [(r.messages, r.D_final) for r in rs if r.D_final is not None]
        if not pts:
            continue
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], label=label,
                   marker=markers[n % len(markers)], alpha=0.8)
    ax.set_xlabel("messages between agents (total)")
    ax.set_ylabel("final formation error D(T)")
    finals = [r.D_final for r in sw.rows if r.D_final is not None and r.D_final > 0]
    if finals and max(finals) > 20 * min(finals):
        ax.set_yscale("log")
    ax.set_title(f"{sw.scenario}: messages vs final error, T = {sw.horizon:g} s, "
                 f"seeds {','.join(map(str, sw.seeds))}", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
