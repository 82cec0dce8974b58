"""A study from its options to its rows: check them, plan the cells, refuse to overwrite (or, in a
campaign, skip the cells finished before), run them on an executor, record each as it ends."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Sequence

from ..errors import RunError, ScenarioError
from ..outpaths import output_dir, refuse_existing
from .execute import LocalPool, fork_available
from .executor import Executor
from .plan import Cell, plan_cells
from .results import Sweep, SweepRow


def check_rules(rules: Sequence[str]) -> None:
    """Every name in ``rules`` a registered rule (plugins loaded), else `ScenarioError` on
    ``--rules`` naming the rules there are."""
    from agent.rules import RuleError, get_rule, load_plugins

    try:
        load_plugins()
        for r in rules:
            get_rule(r)
    except RuleError as exc:
        raise ScenarioError([("--rules", ",".join(rules), str(exc))], "--rules") from None


def cell_name(c: Cell) -> str:
    """A cell as errors and reports name it: ``st, seed 0 kappa-3 (logs/...mcap)``."""
    return f"{c.rule}, seed {c.seed}{c.shown_params} ({c.path})"


def run_sweep(source: str | None, rules: Sequence[str], seeds: Sequence[int],
              params: dict[str, list[float]] | None = None, *, horizon: float | None = None,
              transport: str = "inprocess", out_dir: str | Path = "logs/sweep",
              progress: bool | None = None, on_row: Callable[[SweepRow], None] | None = None,
              jobs: int = 1, overwrite: bool = True, executor: Executor | None = None,
              campaign: str | Path | None = None) -> Sweep:
    """Run every (parameters, seed, rule) combination of a scenario; returns the `Sweep`.

    Logs go to ``out_dir`` as ``<scenario>_<rule>_seed<N>[_<param>-<value>...].mcap``; with
    ``overwrite = False`` (the command line's default) a log that exists already is refused
    before any run starts (`orchestrator.outpaths.OutputPathError`), as is an ``out_dir``
    that is a file. ``executor`` runs the cells (`orchestrator.sweep.executor.Executor`; None:
    `LocalPool` of ``jobs``: ``jobs`` > 1 runs that many in-process runs at once in forked
    worker processes, one per core being what a run can use); the rows, their order and the
    logs are the same whatever runs them. ``on_row`` is told of each row as its run ends
    (in the order they end). ``progress``: None shows it on stderr (`CellProgress`: a bar on a
    terminal, else a line per 10 % of the runs), False not at all.

    Without ``campaign`` the first failed run stops the sweep (the runs in flight are
    interrupted) with a `RunError` naming it. With ``campaign`` = DIR (`orchestrator.sweep.
    campaign`) the logs go to DIR/logs instead of ``out_dir``, the cells DIR holds finished
    are not run again (their rows come from DIR's table), each cell is recorded in DIR as it
    ends, and a failed cell does not stop the others: it is in ``Sweep.failed`` and runs again
    next time. ``Sweep.skipped`` counts the cells finished before; ``Sweep.rows`` are in cell
    order either way.
    """
    from agent.rules import param_problems

    from ..scenario import load_scenario

    params = dict(params or {})
    check_rules(rules)
    if jobs < 1:
        raise ScenarioError([("--jobs", jobs, "expected an integer >= 1")], "--jobs")
    if jobs > 1 and transport != "inprocess":
        raise ScenarioError([("--jobs", jobs, "expected 1 with --transport zenoh (runs over Zenoh "
                              "already use every core; parallel runs would only share them)")], "--jobs")
    base = load_scenario(source, horizon=horizon)
    problems = param_problems(rules, base.rule_params)
    if problems:
        raise ScenarioError(problems, "--rules")
    sw = Sweep(base.name, base.horizon, transport, list(rules), list(seeds), params)
    camp = None
    if campaign is not None:
        from .campaign import LOGS, Campaign

        out = Path(campaign) / LOGS
    else:
        out = output_dir(out_dir, "--out", "the MCAP logs")
    cells = plan_cells(base, rules, seeds, params, transport, out)
    jobs = min(jobs, len(cells)) if cells else 1
    if executor is None:
        if jobs > 1 and not fork_available():
            raise ScenarioError([("--jobs", jobs, "expected 1 on this platform (no fork)")], "--jobs")
        executor = LocalPool(jobs)
    rows: dict[int, SweepRow] = {}
    keys: list[str] = []
    if campaign is not None:
        names = [cell_name(c) for c in cells]
        twice = next((n for n in names if names.count(n) > 1), None)
        if twice is not None:  # one log, one line per cell: two runs of it would clash
            raise ScenarioError([("--rules", twice, "expected each cell once, not a rule, seed "
                                  "or value given twice")], "--campaign")
        camp = Campaign(campaign)
        try:
            keys = [camp.key(c) for c in cells]
            cells = [dataclasses.replace(c, path=camp.log_path(c, k)) for c, k in zip(cells, keys)]
            for i, k in enumerate(keys):
                row = camp.finished_row(k)
                if row is not None:
                    rows[i] = row
        except BaseException:
            camp.close()
            raise
    else:
        refuse_existing([c.path for c in cells], overwrite,
                        elsewhere="--out DIR for another directory")
        output_dir(out, "--out", "the MCAP logs", create=True)
    todo = [i for i in range(len(cells)) if i not in rows]
    sw.skipped = len(cells) - len(todo)
    bar = None
    if progress is not False:
        from ..progress import CellProgress

        # no tqdm monitor thread when the workers fork from this process
        forks = isinstance(executor, LocalPool) and executor.jobs > 1
        bar = CellProgress(len(todo), "sweep", skipped=sw.skipped, monitor=not forks)

    def started(_k: int) -> None:
        if bar is not None:
            bar.started()

    outcomes = None
    try:
        outcomes = executor.run([cells[i] for i in todo], started)
        for oc in outcomes:
            i = todo[oc.index]
            cell = cells[i]
            if oc.error is not None:
                error = oc.error if oc.where == "local" else f"{oc.error} (on {oc.where})"
                if bar is not None:
                    bar.finished(ok=False)
                if camp is None:
                    raise RunError(f"run {cell_name(cell)}: {error}")
                camp.record(keys[i], cell, base.horizon, base.name, error=error)
                sw.failed.append((cell_name(cell), error))
                continue
            if camp is not None:
                camp.record(keys[i], cell, base.horizon, base.name, row=oc.row)
            rows[i] = oc.row
            if bar is not None:
                bar.finished(ok=True)
            if on_row is not None:
                on_row(oc.row)
    finally:
        close = getattr(outcomes, "close", None)
        if close is not None:
            close()  # a sweep stopped early interrupts its runs in flight
        if bar is not None:
            bar.close()
        if camp is not None:
            camp.close()
    sw.rows = [rows[i] for i in sorted(rows)]
    return sw

