"""Sweeps: several rules, seeds and parameter values on one scenario, one table of what each costs.

Every combination (parameter values x seed x rule) is one cell: an ordinary run
(`orchestrator.simulation.run`, in-process by default) writing its own MCAP log, and one result
row (`SweepRow`). The package, in the order a sweep uses it:

- `params`: what can be swept (`SWEEPABLE`, ``rule.<name>``), parsing ``--seeds`` and
  ``--param``, and a scenario with swept values set (`scenario_with`);
- `plan`: the cells of a study, each scenario validated and designed before any run starts;
- `executor`: the interface of what runs the cells (`Executor`, `Outcome`: one per cell as
  its run ends);
- `execute`: `LocalPool`, running the cells here, one by one or in a pool of forked workers
  (`fork_runs`, the pool's loop, which the boundary search's probes use too);
- `campaign`: a sweep kept in a directory, each finished cell recorded as it ends and not run
  again (``sweep --campaign DIR``), read back by `load_sweep`;
- `results`: one row per cell (`SweepRow`, `violations_13`), the `Sweep` and its JSON;
- `study`: `run_sweep`, from the options to the rows;
- `boundary`: instead of a grid, where each run stops settling along one network parameter
  (`find_boundary`, `find_boundaries`; ``sweep --find-boundary``); what a search finds is
  `boundary_result`, the scenarios of its probes `boundary_scenarios`, its table `boundary_report`.

The table is `orchestrator.report.sweep_table` (here `format_table`) and the figures are in
`orchestrator.plot.sweeps` (here `figure`, `figure_vs_params`, `figure_scatter`; matplotlib and
the run figures are imported only when one is drawn).
"""

from __future__ import annotations

from pathlib import Path

from ..report import sweep_table as format_table
from .params import SWEEPABLE, parse_param, parse_seeds, scenario_with
from .results import Sweep, SweepRow, to_json_text, violations_13
from .study import run_sweep


def load_sweep(root: str | Path, *, failed: bool = False):
    """A campaign as a pandas DataFrame (`orchestrator.sweep.campaign.load_sweep`)."""
    from .campaign import load_sweep as load

    return load(root, failed=failed)


__all__ = [
    "SWEEPABLE", "Sweep", "SweepRow", "figure", "figure_scatter", "figure_vs_params",
    "format_table", "load_sweep", "parse_param", "parse_seeds", "run_sweep", "scenario_with",
    "to_json_text", "violations_13",
]


def figure(sw: Sweep, path: str | Path) -> Path:
    """The sweep's figure as ``sweep -o`` writes it (`orchestrator.plot.sweep_figure`)."""
    from ..plot import sweep_figure

    return sweep_figure(sw, path)


def figure_vs_params(sw: Sweep, path: str | Path) -> Path:
    """Results against each swept value, one colour per rule (`orchestrator.plot.sweep_vs_params`)."""
    from ..plot import sweep_vs_params

    return sweep_vs_params(sw, path)


def figure_scatter(sw: Sweep, path: str | Path) -> Path:
    """Messages against final formation error per rule (`orchestrator.plot.sweep_scatter`)."""
    from ..plot import sweep_scatter

    return sweep_scatter(sw, path)
