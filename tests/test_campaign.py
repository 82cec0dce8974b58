"""Campaigns: a sweep kept in a directory, interrupted and resumed (only the missing cells run,
the same table as an uninterrupted sweep), the cell key, `load_sweep`, failures that do not stop
a campaign, the table's crash safety, and the progress lines of a study."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from orchestrator import sweep
from orchestrator.errors import OrchestratorError, RunError, ScenarioError
from orchestrator.sweep import campaign as cp
from orchestrator.sweep.execute import LocalPool, run_cell
from orchestrator.sweep.executor import Outcome

#: Four short cells of the paper scenario (what a campaign keeps and resumes does not depend on
#: how long its runs are: 5 ms have hundreds of ST events and 5 ET checks of every agent).
RULES, SEEDS, H = ["st", "et"], [0, 1], 0.005


def strip(row) -> dict:
    """A row without what differs between two runs of the same cell: wall time and log path."""
    return {k: v for k, v in row.to_json().items() if k not in ("wall_time_s", "log")}


class Counting:
    """An executor that records the cells it is asked to run and runs them with `LocalPool`;
    ``reverse`` yields the outcomes last cell first (as a pool whose runs end out of order)."""

    def __init__(self, reverse: bool = False) -> None:
        self.name = "counting"
        self.asked: list[list[Path]] = []
        self.reverse = reverse

    def run(self, cells, on_start=None):
        self.asked.append([c.path for c in cells])
        if not self.reverse:
            return LocalPool(1).run(cells, on_start)
        outs = [Outcome(k, row=run_cell(c)) for k, c in enumerate(cells)]
        return iter(outs[::-1])


class Failing:
    """An executor whose run of the cells of seed ``seed`` fails (the others run)."""

    def __init__(self, seed: int) -> None:
        self.name, self.seed, self.asked = "failing", seed, []

    def run(self, cells, on_start=None):
        self.asked.append([c.path for c in cells])
        for k, c in enumerate(cells):
            if on_start is not None:
                on_start(k)
            if c.seed == self.seed:
                yield Outcome(k, error="RuntimeError: the worker fell over")
            else:
                yield Outcome(k, row=run_cell(c))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted sweep, without a campaign."""
    out = tmp_path_factory.mktemp("reference")
    return sweep.run_sweep("paper", RULES, SEEDS, horizon=H, out_dir=out, progress=False)


def test_interrupted_campaign_resumes_with_the_missing_cells_only(tmp_path, reference) -> None:
    """Ctrl-C (a KeyboardInterrupt from on_row) after 2 of 4 cells: the 2 are in the table and
    their logs kept; the same sweep again runs exactly the 2 others and gives the uninterrupted
    sweep's table; a third time runs nothing."""
    camp = tmp_path / "camp"
    seen = []

    def stop_after_two(row) -> None:
        seen.append(row)
        if len(seen) == 2:
            raise KeyboardInterrupt

    first = Counting()
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False,
                        on_row=stop_after_two, executor=first)
    table = cp.read_table(camp)
    assert [e["status"] for e in table.values()] == ["done", "done"]
    assert sorted(Path(r.log).name for r in seen) == sorted(Path(e["log"]).name for e in table.values())
    assert all((camp / e["log"]).is_file() for e in table.values())
    assert not list(camp.rglob("*.partial"))

    again = Counting()
    sw = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False,
                         executor=again)
    planned = first.asked[0]
    assert again.asked == [planned[2:]]          # the cells missing, and only them
    assert sw.skipped == 2 and sw.failed == []
    assert [strip(r) for r in sw.rows] == [strip(r) for r in reference.rows]
    assert [Path(r.log) for r in sw.rows] == planned   # the table in cell order
    assert len(cp.read_table(camp)) == 4

    third = Counting()
    sw3 = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False,
                          executor=third)
    assert third.asked == [[]] and sw3.skipped == 4
    assert [r.to_json() for r in sw3.rows] == [r.to_json() for r in sw.rows]


def test_outcomes_out_of_order_give_the_table_in_cell_order(tmp_path, reference) -> None:
    ex = Counting(reverse=True)
    sw = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=tmp_path / "c",
                         progress=False, executor=ex)
    assert [strip(r) for r in sw.rows] == [strip(r) for r in reference.rows]
    assert [Path(r.log) for r in sw.rows] == ex.asked[0]


def test_a_missing_or_damaged_log_runs_its_cell_again(tmp_path, reference) -> None:
    camp = tmp_path / "camp"
    sw = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False)
    gone, cut = Path(sw.rows[1].log), Path(sw.rows[2].log)
    gone.unlink()
    data = cut.read_bytes()
    cut.write_bytes(data[: len(data) // 2])      # a log cut short: no summary
    ex = Counting()
    sw2 = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False,
                          executor=ex)
    assert ex.asked == [[gone, cut]] and sw2.skipped == 2
    assert [strip(r) for r in sw2.rows] == [strip(r) for r in reference.rows]
    assert cp.log_intact(cut, None) and not cp.log_intact(cut, len(data) // 2)


def test_a_failed_cell_is_recorded_and_does_not_stop_the_campaign(tmp_path, reference) -> None:
    camp = tmp_path / "camp"
    ex = Failing(seed=0)
    sw = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False, executor=ex)
    assert len(ex.asked[0]) == 4
    assert [c.split(" (")[0] for c, _ in sw.failed] == ["st, seed 0", "et, seed 0"]
    assert all(e == "RuntimeError: the worker fell over" for _, e in sw.failed)
    assert [strip(r) for r in sw.rows] == [strip(r) for r in reference.rows[2:]]
    statuses = sorted(e["status"] for e in cp.read_table(camp).values())
    assert statuses == ["done", "done", "failed", "failed"]
    # the failed cells run again next time, and only they
    again = Counting()
    sw2 = sweep.run_sweep("paper", RULES, SEEDS, horizon=H, campaign=camp, progress=False,
                          executor=again)
    assert again.asked == [ex.asked[0][:2]] and sw2.failed == [] and sw2.skipped == 2
    # without a campaign the first failure stops the sweep, naming the cell
    with pytest.raises(RunError, match=r"run st, seed 0 .*the worker fell over"):
        sweep.run_sweep("paper", RULES, SEEDS, horizon=H, out_dir=tmp_path / "plain",
                        progress=False, executor=Failing(seed=0))


def test_cli_campaign_exits_1_naming_the_failed_cells(tmp_path, capsys, monkeypatch) -> None:
    from orchestrator.cli import main
    from orchestrator.sweep import execute

    real = execute.run_cell

    def fails_for_seed_1(cell):
        if cell.seed == 1:
            raise RuntimeError("no luck with seed 1")
        return real(cell)

    monkeypatch.setattr(execute, "run_cell", fails_for_seed_1)
    camp = tmp_path / "camp"
    args = ["sweep", "--rules", "et", "--seeds", "0,1", "--horizon", "0.01", "--campaign",
            str(camp), "--no-progress"]
    assert main(args) == 1
    out, err = capsys.readouterr()
    assert "campaign " + str(camp) + ": 2 cells, 2 run now, 0 skipped (finished before), 1 failed" in err
    assert "failed: et, seed 1 (" in err and "RuntimeError: no luck with seed 1" in err
    lines = [ln.split() for ln in out.splitlines() if ln.startswith("et ")]
    assert len(lines) == 2 and lines[0][1] == "0"   # the run of seed 0, then its sum
    monkeypatch.setattr(execute, "run_cell", real)
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2 cells, 1 run now, 1 skipped (finished before), 0 failed" in err
    assert main(args + ["--out", str(tmp_path / "x")]) == 2   # no --out with --campaign
    assert "--out" in capsys.readouterr().err


def test_the_key_changes_with_what_decides_the_numbers(paper_scenario, tmp_path) -> None:
    from orchestrator.scenario import load_scenario
    from orchestrator.sweep.plan import plan_cells

    base = paper_scenario.with_overrides(horizon=H)
    text = base.to_toml()

    def edited(old: str, new: str):
        assert old in text
        path = tmp_path / f"s{len(list(tmp_path.iterdir()))}.toml"
        path.write_text(text.replace(old, new, 1))
        return load_scenario(str(path))
    v = cp.number_versions()
    assert set(v) == {"formation-cosim", "numpy", "scipy", "blas"} and v["numpy"]

    def key(sc=base, rules=("st",), seeds=(0,), params=None, versions=v, out=Path("a")):
        (cell,) = plan_cells(sc, list(rules), list(seeds), params or {}, "inprocess", out)
        return cp.cell_key(cell, versions)

    k0 = key()
    assert len(k0) == 64 and k0 == key()                       # the same cell, the same key
    assert key(out=Path("elsewhere")) == k0                    # not where its log goes
    assert key(sc=edited("[model]", "[model]")) == k0         # the same scenario from its TOML
    assert key(sc=edited(f'description = "{base.description}"', 'description = "words"')) == k0
    changed = {
        "scenario (horizon)": key(sc=base.with_overrides(horizon=2 * H)),
        "scenario (kappa)": key(sc=edited("kappa = 3.0", "kappa = 2.0")),
        "rule": key(rules=("et",)),
        "seed": key(seeds=(1,)),
        "params": key(params={"network.delay": [1e-3]}),
        "rule params": key(rules=("st-local",), params={"rule.scan_step": [2e-6]}),
        "tool version": key(versions={**v, "formation-cosim": "0.0.0-other"}),
        "numpy": key(versions={**v, "numpy": "1.0"}),
        "blas kernel": key(versions={**v, "blas": {"numpy": "Other", "scipy": "Other"}}),
    }
    assert k0 not in changed.values()
    assert len(set(changed.values())) == len(changed)
    assert key(rules=("st-local",), params={"rule.scan_step": [2e-6]}) != key(rules=("st-local",))


def test_load_sweep_gives_the_rows_of_the_sweep(tmp_path) -> None:
    pytest.importorskip("pandas")
    from orchestrator import load_sweep

    camp = tmp_path / "camp"
    sw = sweep.run_sweep("paper", ["st", "et"], [0], {"network.delay": [0.0, 1e-4]}, horizon=H,
                         campaign=camp, progress=False)
    df = load_sweep(camp)
    assert len(df) == 4
    assert {"key", "status", "scenario", "horizon", "transport", "network.delay", "log",
            "messages", "events", "settling_5pct_D0", "settling_2pct_D0", "D_final", "D0",
            "violations_13", "samples", "wall_time_s", "lost", "age_mean_s"} <= set(df.columns)
    by_log = {r["log"]: r for r in df.to_dict("records")}
    for row in sw.rows:
        rec = by_log[str(Path(row.log).resolve())]
        assert (rec["rule"], rec["seed"], rec["network.delay"]) == (row.rule, row.seed,
                                                                    row.params["network.delay"])
        assert (rec["scenario"], rec["horizon"], rec["status"]) == ("paper", H, "done")
        for name, value in row.to_json().items():
            if name in ("rule", "seed", "params", "log", "by_condition"):
                continue
            got = rec[name]
            assert got == value or (value is None and got != got) or (value is None and got is None), name
        for c, k in row.by_condition.items():
            assert rec[f"events_{c}"] == k
    assert sweep.load_sweep(camp).equals(df)


def test_load_sweep_without_pandas_says_so(tmp_path, monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(OrchestratorError, match=r"pandas.*formation-cosim\[pandas\]"):
        cp.load_sweep(tmp_path)
    monkeypatch.undo()
    pytest.importorskip("pandas")
    with pytest.raises(OrchestratorError, match="not a campaign"):
        cp.load_sweep(tmp_path)


def test_the_table_survives_a_line_cut_short(tmp_path) -> None:
    """A crash while a line was written leaves it cut: it is skipped, and the next line starts
    on a line of its own."""
    cp.append_line(tmp_path / cp.TABLE, json.dumps({"key": "a", "status": "done"}))
    with open(tmp_path / cp.TABLE, "a") as f:
        f.write('{"key": "b", "sta')                # cut short
    assert list(cp.read_table(tmp_path)) == ["a"]
    cp.append_line(tmp_path / cp.TABLE, json.dumps({"key": "c", "status": "failed"}))
    assert list(cp.read_table(tmp_path)) == ["a", "c"]
    assert (tmp_path / cp.TABLE).read_text().splitlines()[-1] == '{"key": "c", "status": "failed"}'


def test_one_campaign_one_sweep_at_a_time(tmp_path) -> None:
    with cp.Campaign(tmp_path / "c"):
        with pytest.raises(ScenarioError, match="--campaign"):
            cp.Campaign(tmp_path / "c")
    cp.Campaign(tmp_path / "c").close()         # free again
    with pytest.raises(ScenarioError, match="expected each cell once"):   # before any run
        sweep.run_sweep("paper", ["st", "st"], [0], horizon=0.001, campaign=tmp_path / "d",
                        progress=False)
    assert not (tmp_path / "d").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(ScenarioError, match="expected a directory"):
        cp.Campaign(tmp_path / "file")


def test_progress_lines_of_a_study() -> None:
    """Not on a terminal: the skip line, then one line per 10 % of the cells run with the counts
    and the time left at the pace so far (a clock that moves 10 s per cell)."""
    from orchestrator.progress import CellProgress

    now = [100.0]
    out = io.StringIO()
    bar = CellProgress(4, "sweep", skipped=6, stream=out, tty=False, clock=lambda: now[0])
    bar.started()
    bar.started()
    for ok in (True, False, True):
        now[0] += 10.0
        bar.finished(ok)
        if ok:
            bar.started()
    now[0] += 10.0
    bar.finished(True)
    bar.close()
    assert out.getvalue().splitlines() == [
        "sweep: 6 of 10 cells finished before, skipped; 4 to run",
        "sweep: 25% (1/4 runs: 1 done, 0 failed, 1 running, 6 skipped; 10.0 s wall, about 30 s left)",
        "sweep: 50% (2/4 runs: 1 done, 1 failed, 1 running, 6 skipped; 20.0 s wall, about 20 s left)",
        "sweep: 75% (3/4 runs: 2 done, 1 failed, 0 running, 6 skipped; 30.0 s wall, about 10 s left)",
        "sweep: 100% (4/4 runs: 3 done, 1 failed, 0 running, 6 skipped; 40.0 s wall, about 0 s left)",
    ]
    quiet = io.StringIO()
    CellProgress(3, stream=quiet, tty=False).close()   # nothing skipped, nothing run: silent
    assert quiet.getvalue() == ""
    from orchestrator.progress import duration_text

    assert [duration_text(s) for s in (0.4, 59, 200, 3900)] == ["0 s", "59 s", "3 min 20 s", "1 h 05 min"]


def test_rows_read_back_list_their_conditions_as_the_run_did(tmp_path) -> None:
    """st-local's conditions (55, then its local 14L: not in sorted order) come back from the
    campaign's table in the run's order, so a re-run prints the table text of the first run."""
    camp = tmp_path / "camp"
    first = sweep.run_sweep("paper", ["st-local"], [0], horizon=H, campaign=camp, progress=False)
    again = sweep.run_sweep("paper", ["st-local"], [0], horizon=H, campaign=camp, progress=False)
    assert again.skipped == 1
    assert list(first.rows[0].by_condition) == ["55", "14L"]
    assert [list(r.by_condition) for r in again.rows] == [list(r.by_condition) for r in first.rows]
