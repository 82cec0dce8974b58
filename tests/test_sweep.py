"""The sweep: argument parsing, parameter overrides, the (13) violation count, table, JSON, figure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from orchestrator import sweep
from orchestrator.errors import ScenarioError


def test_parse_seeds() -> None:
    assert sweep.parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert sweep.parse_seeds("3,1,3") == [3, 1]
    assert sweep.parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("", "a", "4-2", "-1"):
        with pytest.raises(ScenarioError, match="--seeds"):
            sweep.parse_seeds(bad)


def test_parse_param() -> None:
    assert sweep.parse_param("kappa=2,3") == ("kappa", [2.0, 3.0])
    assert sweep.parse_param("mu_e=0.3") == ("mu_e", [0.3])
    for bad in ("kappa", "nope=1", "kappa=", "kappa=x"):
        with pytest.raises(ScenarioError, match="--param"):
            sweep.parse_param(bad)


def test_scenario_with_changes_only_the_named_fields(paper_scenario) -> None:
    sc = paper_scenario.with_overrides(seed=3, horizon=0.2)
    sc2 = sweep.scenario_with(sc, {"kappa": 2.0, "mu_e": 0.3})
    assert (sc2.kappa, sc2.mu_e) == (2.0, 0.3)
    assert (sc2.mu_E, sc2.alpha, sc2.seed, sc2.horizon) == (sc.mu_E, sc.alpha, 3, 0.2)
    assert np.array_equal(sc2.x0, sc.x0)
    assert sweep.scenario_with(sc, {}) is sc
    with pytest.raises(ScenarioError, match="thresholds.mu_e"):
        sweep.scenario_with(sc, {"mu_e": 1.5})


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return sweep.run_sweep("paper", ["st", "st-local"], [0, 1], {"kappa": [3.0]}, horizon=0.004,
                           out_dir=out, progress=False), out


def test_parallel_sweep_gives_the_same_rows_and_logs(small_sweep, tmp_path) -> None:
    """jobs = 2 (forked workers) against the sequential sweep: the same rows in the same order,
    wall time apart, and logs with the same messages."""
    from orchestrator import log as logread

    seq, seq_out = small_sweep
    par = sweep.run_sweep("paper", ["st", "st-local"], [0, 1], {"kappa": [3.0]}, horizon=0.004,
                          out_dir=tmp_path, progress=False, jobs=2)
    strip = lambda r: {k: v for k, v in r.to_json().items() if k not in ("wall_time_s", "log")}
    assert [strip(r) for r in par.rows] == [strip(r) for r in seq.rows]
    for a, b in zip(seq.rows, par.rows):
        recs = lambda p: [(t, r) for t, _, r in logread.iter_records(p) if not t.startswith("/run")]
        assert recs(a.log) == recs(b.log)
    with pytest.raises(ScenarioError, match="--jobs"):
        sweep.run_sweep("paper", ["st"], [0], horizon=0.001, out_dir=tmp_path, jobs=2, transport="zenoh")
    with pytest.raises(ScenarioError, match="--jobs"):
        sweep.run_sweep("paper", ["st"], [0], horizon=0.001, out_dir=tmp_path, jobs=0)


def test_sweep_runs_every_combination(small_sweep) -> None:
    sw, out = small_sweep
    assert [(r.rule, r.seed, r.params) for r in sw.rows] == [
        ("st", 0, {"kappa": 3.0}), ("st-local", 0, {"kappa": 3.0}),
        ("st", 1, {"kappa": 3.0}), ("st-local", 1, {"kappa": 3.0})]
    for r in sw.rows:
        assert r.messages > 0 and r.events == sum(r.by_condition.values())
        assert r.samples == 8 * 5           # grid 0, 1, ..., 4 ms for 8 agents
        assert (out / f"paper_{r.rule}_seed{r.seed}_kappa-3.mcap").exists()
        assert r.D_final is not None and r.D_final > 0
    summ = {g["rule"]: g for g in sw.summary()}
    assert summ["st"]["messages"] == sum(r.messages for r in sw.rows if r.rule == "st")
    assert summ["st-local"]["reference"] == "st"
    st, stl = summ["st"]["messages"], summ["st-local"]["messages"]
    assert summ["st-local"]["message_saving_vs_reference"] == pytest.approx(1 - stl / st)


def test_violations_13_counts_the_state_records(small_sweep) -> None:
    from orchestrator.log import iter_records

    sw, _ = small_sweep
    r = sw.rows[0]
    recs = [rec for _, _, rec in iter_records(r.log) if "e_norm" in rec and "x_hat" in rec]
    assert len(recs) == r.samples
    mu_e = 0.45
    assert sweep.violations_13(r.log, mu_e, 8) == (
        sum(rec["e_norm"] > mu_e * rec["p_norm"] for rec in recs), len(recs))
    # a threshold of 0 counts every sample where the held p differs from the current one
    bad0, n = sweep.violations_13(r.log, 0.0, 8)
    assert bad0 == sum(rec["e_norm"] > 0 for rec in recs) and bad0 > 0


def test_table_json_and_figure(small_sweep, tmp_path) -> None:
    sw, _ = small_sweep
    text = sweep.format_table(sw)
    assert "st-local" in text and "viol(13)" in text and "saving" in text
    data = json.loads(sweep.to_json_text(sw))
    assert len(data["runs"]) == 4 and data["params"] == {"kappa": [3.0]}
    fig = sweep.figure(sw, tmp_path / "f.png")
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sweep_json(tmp_path, capsys) -> None:
    from orchestrator.cli import main

    rc = main(["sweep", "--rules", "st-local", "--seeds", "2", "--horizon", "0.002", "--json",
               "--out", str(tmp_path), "--no-progress", "-o", str(tmp_path / "fig.png")])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert [(r["rule"], r["seed"]) for r in data["runs"]] == [("st-local", 2)]
    assert (tmp_path / "fig.png").exists()


def test_cli_sweep_refuses_unknown_rules_and_params(tmp_path, capsys) -> None:
    from orchestrator.cli import main

    assert main(["sweep", "--rules", "st,nope", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["sweep", "--param", "zeta=1", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "zeta" in capsys.readouterr().err


def test_parallel_sweep_stops_its_runs_on_sigint(tmp_path) -> None:
    """SIGINT to a --jobs 2 sweep (to it alone, not its group): the runs in flight finish their
    logs as interrupted, kept beside the cells' paths (``.interrupted.mcap``; nothing at a cell's
    path, no ``.partial`` left), no further run starts, everything is gone at once, exit 130."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from orchestrator import log as logread
    from procs import popen

    p = popen([sys.executable, "-m", "orchestrator", "sweep", "--rules", "st,et", "--seeds", "0-3",
                          "--horizon", "1.0", "--out", str(tmp_path), "--no-progress", "--jobs", "2"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(list(tmp_path.glob("*.partial"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)  # both workers have opened their logs
    time.sleep(0.5)
    os.kill(p.pid, signal.SIGINT)
    t0 = time.monotonic()
    _, err = p.communicate(timeout=120)   # a safety net: idle, it takes about a second
    assert p.returncode == 130, err
    assert time.monotonic() - t0 < 60
    left = sorted(x.name for x in tmp_path.iterdir())
    # nothing else started, and no log looks finished at a cell's path
    assert left == ["paper_et_seed0.interrupted.mcap", "paper_st_seed0.interrupted.mcap"]
    for name in left:  # finished files, each with its 'interrupted' record
        log = tmp_path / name
        assert logread.has_summary(log)
        errors = [r for t, _, r in logread.iter_records(log) if t == "/run/error"]
        assert [e["message"] for e in errors] == ["interrupted"], log


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_pool_outcomes_and_a_failed_run_s_log(tmp_path, monkeypatch, jobs) -> None:
    """`LocalPool` yields one outcome per cell (its index, its row or its error); a run that
    fails keeps its finished log as ``.failed.mcap`` and leaves nothing at the cell's path; a
    sweep without a campaign stops at it, naming the cell."""
    from orchestrator import simulation
    from orchestrator.errors import RunError
    from orchestrator.log import has_summary
    from orchestrator.scenario import load_scenario
    from orchestrator.sweep.execute import LocalPool
    from orchestrator.sweep.plan import plan_cells

    real = simulation.run

    def fails_for_seed_1(scenario, *a, **k):
        res = real(scenario, *a, **k)             # the log is finished first
        if scenario.seed == 1:
            raise RuntimeError("after the log")
        return res

    monkeypatch.setattr(simulation, "run", fails_for_seed_1)
    cells = plan_cells(load_scenario("paper", horizon=0.004), ["st"], [0, 1, 2], {}, "inprocess",
                       tmp_path)
    started: list[int] = []
    outs = sorted(LocalPool(jobs).run(cells, started.append), key=lambda o: o.index)
    assert sorted(started) == [0, 1, 2] and [o.index for o in outs] == [0, 1, 2]
    assert [o.ok for o in outs] == [True, False, True]
    assert outs[1].error == "RuntimeError: after the log" and outs[1].row is None
    assert [(o.row.seed, o.row.log) for o in outs if o.ok] == [(0, str(cells[0].path)),
                                                              (2, str(cells[2].path))]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "paper_st_seed0.mcap", "paper_st_seed1.failed.mcap", "paper_st_seed2.mcap"]
    assert has_summary(tmp_path / "paper_st_seed1.failed.mcap")
    with pytest.raises(RunError, match=r"run st, seed 1 \(.*paper_st_seed1.mcap\): RuntimeError: after the log"):
        sweep.run_sweep("paper", ["st"], [0, 1, 2], horizon=0.004, out_dir=tmp_path / "s",
                        progress=False, jobs=jobs)
    assert not (tmp_path / "s" / "paper_st_seed1.mcap").exists()
    assert not list(tmp_path.rglob("*.partial"))
