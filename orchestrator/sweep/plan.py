"""The cells of a study: every (parameter values, seed, rule), each a scenario, its design and log.

Cells are planned, and every scenario validated and designed, before any run starts: a value a
scenario cannot take, or a rule parameter a rule does not declare, is refused up front.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from ..errors import ScenarioError
from .params import scenario_with


def combos(params: dict[str, list[Any]]) -> list[dict[str, Any]]:
    """Every combination of the swept values, the first parameter varying slowest."""
    names = list(params)
    return [dict(zip(names, vals)) for vals in itertools.product(*(params[n] for n in names))]


def tag_of(combo: dict[str, Any]) -> str:
    """The file-name part of a combination: ``_kappa-3_mu_e-0.3`` (empty without parameters)."""
    return "".join(f"_{k}-{v.replace(':', '-') if isinstance(v, str) else format(v, 'g')}"
                   for k, v in combo.items())


@dataclass(frozen=True)
class Cell:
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

    @property
    def shown_params(self) -> str:
        """The parameters as progress and errors show them: `` kappa-3`` (empty without)."""
        return " " + self.tag[1:] if self.tag else ""


def plan_cells(base: Any, rules: Sequence[str], seeds: Sequence[int], params: dict[str, list[Any]],
               transport: str, out_dir: Path) -> list[Cell]:
    """The cells of a sweep of scenario ``base``, in run order (combination, then seed, then
    rule), with logs ``<out_dir>/<scenario>_<rule>_seed<N>[_<param>-<value>...].mcap``.

    Raises `ScenarioError` naming ``--param`` when a combination gives a rule parameter no rule
    declares, and the scenario's field when a value is out of its range.
    """
    from agent.rules import param_problems

    from ..design import design, require_runnable

    cells: list[Cell] = []
    for combo in combos(params):
        given = {**base.rule_params,
                 **{k[len("rule."):]: v for k, v in combo.items() if k.startswith("rule.")}}
        problems = param_problems(rules, given)
        if problems:
            raise ScenarioError(problems, "--param")
        tag = tag_of(combo)
        for seed in seeds:
            dz = None
            seeded = base.with_overrides(seed=seed)
            for rule in rules:
                sc = scenario_with(seeded, combo, rule)
                if dz is None:  # the design does not depend on the rule
                    dz = design(sc)
                    require_runnable(dz)
                cells.append(Cell(rule, seed, dict(combo), sc, dz, transport,
                                  out_dir / f"{sc.name}_{rule}_seed{seed}{tag}.mcap", tag))
    return cells
