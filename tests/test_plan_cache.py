"""Sweep planning reads each costly table and designs each scenario once per content: the memos
key by content (never identity), give back equal results, and never keep a read with problems."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from orchestrator import design as design_mod
from orchestrator import scenario_memo
from orchestrator.content_memo import ContentMemo, Unkeyable, content_key, memo_reader
from orchestrator.data_copy import copy_data
from orchestrator.errors import ScenarioError
from orchestrator.scenario import load_scenario, scenario_from_dict
from orchestrator.sweep.plan import plan_cells
from orchestrator.validate import Problems


def test_content_key_tells_types_signs_and_order_apart():
    assert content_key(1) != content_key(1.0) != content_key(True)
    assert content_key(0.0) != content_key(-0.0)
    assert content_key([1, 2]) != content_key((1, 2))
    assert content_key({"a": 1, "b": 2}) != content_key({"b": 2, "a": 1})
    assert content_key({"a": [1.5, "x"]}) == content_key({"a": [1.5, "x"]})
    assert content_key(np.array([1.0, 2.0])) != content_key(np.array([1.0, 2.0], dtype=np.float32))
    with pytest.raises(Unkeyable):
        content_key({"a": object()})


def test_memo_is_bounded_and_least_recently_used_goes_first():
    memo = ContentMemo(size=2)
    memo.get("a", lambda: 1)
    memo.get("b", lambda: 2)
    assert memo.get("a", lambda: 99) == 1  # kept, and now the most recent
    memo.get("c", lambda: 3)
    assert len(memo) == 2
    assert memo.get("b", lambda: 20) == 20  # dropped, computed again
    assert (memo.hits, memo.misses) == (1, 4)


def test_memo_reader_keeps_clean_reads_only():
    memo = ContentMemo()
    calls = []

    def read(p: Problems, x: int) -> int:
        calls.append(x)
        if x < 0:
            p.add("x", x, "expected x >= 0")
        return x * 2

    for _ in range(3):
        p = Problems()
        assert memo_reader(memo, lambda: ("x", -1), read, p, -1) == -2
        assert p.items == [("x", -1, "expected x >= 0")]
    assert calls == [-1, -1, -1]
    assert memo_reader(memo, lambda: ("x", 2), read, Problems(), 2) == 4
    assert memo_reader(memo, lambda: ("x", 2), read, Problems(), 2) == 4
    assert calls == [-1, -1, -1, 2]


def test_copy_data_is_deepcopy_with_sharing_and_cycles():
    shared = [1, [2.5, "x"]]
    data = {"a": shared, "b": shared, "c": {"d": (1, [2])}, "e": None}
    data["self"] = data
    out = copy_data(data)
    assert out["a"] == shared and out["a"] is not shared and out["a"][1] is not shared[1]
    assert out["a"] is out["b"]  # shared in the copy as in the original
    assert out["self"] is out
    assert out["c"]["d"][1] is not data["c"]["d"][1]
    ref = copy.deepcopy(data)
    assert repr(ref) == repr(out)


def test_equal_tables_give_one_formation_and_graph_different_ones_not():
    scenario_memo.clear()
    a = load_scenario("paper", horizon=0.2)
    b = load_scenario("paper", horizon=0.2, seed=7)
    assert a.formation is b.formation and a.graph is b.graph
    c = load_scenario("paper", horizon=0.3)  # the check of (15) depends on the horizon
    assert c.formation is not a.formation and c.formation.h == a.formation.h
    data = a.to_dict()
    data["graph"]["edges"] = data["graph"]["edges"][:-1]
    d = scenario_from_dict(data)
    assert d.graph is not a.graph and d.graph.edges != a.graph.edges


def test_a_kept_design_is_the_design_computed_afresh():
    sc = load_scenario("paper", horizon=0.2)
    kept = design_mod.design(sc)
    assert design_mod.design(load_scenario("paper", horizon=0.2, seed=3)) is kept
    assert kept.to_dict() == design_mod._design(sc).to_dict()
    other = scenario_from_dict({**sc.to_dict(), "control": {**sc.to_dict()["control"], "kappa": 5.0}})
    d = design_mod.design(other)
    assert d is not kept and d.kappa == 5.0 and kept.kappa == sc.kappa


def test_a_refused_table_is_refused_every_time():
    data = load_scenario("paper", horizon=0.2).to_dict()
    data["formation"]["h_dot"] = ["0", "0", "0"]  # not the derivative of h
    for _ in range(2):
        with pytest.raises(ScenarioError) as err:
            scenario_from_dict(data)
        assert any(f.startswith("formation.h_dot") for f, _, _ in err.value.problems)


def test_plan_cells_share_one_design_and_formation(tmp_path: Path):
    base = load_scenario("paper", horizon=0.1)
    cells = plan_cells(base, ["st", "et"], [0, 1], {"network.delay": [0, 1e-3]}, "inprocess", tmp_path)
    assert len(cells) == 8
    assert len({id(c.design) for c in cells}) == 1
    assert len({id(c.scenario.formation) for c in cells}) == 1
    assert {c.scenario.seed for c in cells} == {0, 1}
    x0 = {c.seed: c.scenario.x0 for c in cells}
    assert not np.array_equal(x0[0], x0[1])
    assert np.array_equal(x0[1], np.random.default_rng(1).uniform(-10.0, 10.0, x0[1].shape))
