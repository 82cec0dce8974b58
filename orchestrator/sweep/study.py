"""A study from its options to its rows: check them, plan the cells, refuse to overwrite, run."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterator, Sequence

from ..errors import ScenarioError
from ..outpaths import output_dir, refuse_existing
from .execute import fork_available, run_cells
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


def run_sweep(source: str | None, rules: Sequence[str], seeds: Sequence[int],
              params: dict[str, list[float]] | None = None, *, horizon: float | None = None,
              transport: str = "inprocess", out_dir: str | Path = "logs/sweep",
              progress: bool | None = None, on_row: Callable[[SweepRow], None] | None = None,
              jobs: int = 1, overwrite: bool = True, executor: Executor | None = None) -> Sweep:
    """Run every (parameters, seed, rule) combination of a scenario; returns the `Sweep`.

    Logs go to ``out_dir`` as ``<scenario>_<rule>_seed<N>[_<param>-<value>...].mcap``; with
    ``overwrite = False`` (the command line's default) a log that exists already is refused
    before any run starts (`orchestrator.outpaths.OutputPathError`), as is an ``out_dir``
    that is a file. ``jobs`` > 1 runs that many in-process runs at once in forked worker
    processes (one per core is what a run can use); the rows, their order and the logs are the
    same as with ``jobs = 1``. ``progress``: None shows it on stderr (a bar on a terminal, else
    a line per 10 % of the runs, `orchestrator.progress.Progress`), False not at all.
    ``executor`` (an `orchestrator.sweep.executor.Executor`, e.g. a Dask cluster's,
    `orchestrator.sweep.cluster.executor_for`) runs the cells instead of the local pool; the rows
    come back in cell order all the same.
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
    out = output_dir(out_dir, "--out", "the MCAP logs")
    cells = plan_cells(base, rules, seeds, params, transport, out)
    jobs = min(jobs, len(cells)) if cells else 1
    if jobs > 1 and not fork_available():
        raise ScenarioError([("--jobs", jobs, "expected 1 on this platform (no fork)")], "--jobs")
    refuse_existing([c.path for c in cells], overwrite,
                    elsewhere="--out DIR for another directory")
    output_dir(out, "--out", "the MCAP logs", create=True)
    bar = None
    if progress is not False:
        from ..progress import Progress

        # no tqdm monitor thread when the workers fork from this process
        bar = Progress(len(cells), "sweep", unit="run", monitor=jobs == 1)

    def show(cell: Cell) -> None:
        if bar is not None:
            bar.set_postfix_str(f"{cell.rule} seed {cell.seed}{cell.shown_params}")

    rows = (run_cells(cells, jobs, show) if executor is None
            else _in_order(cells, executor.run(cells, lambda k: show(cells[k]))))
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


def _in_order(cells: Sequence[Cell], outcomes) -> Iterator[SweepRow]:
    """The rows of an executor's ``outcomes`` in cell order (each as soon as the ones before it
    are in); `RunError` naming the cell whose run failed. Closing it closes ``outcomes``."""
    from ..errors import RunError

    done: dict[int, SweepRow] = {}
    emitted = 0
    try:
        for o in outcomes:
            if not o.ok:
                c = cells[o.index]
                raise RunError(f"run {c.rule}, seed {c.seed}{c.shown_params} ({c.path}) on "
                               f"{o.where}: {o.error}")
            done[o.index] = o.row
            while emitted in done:
                yield done.pop(emitted)
                emitted += 1
    finally:
        outcomes.close()
