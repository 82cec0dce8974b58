"""Sweeps on a Dask cluster (`orchestrator.sweep.cluster`): the same table and log content as the
local pool, who may join (TLS certificates of one CA), a worker killed mid-sweep, the scheduler lost.

The TLS tests stand in for hosts with network namespaces joined by a bridge (`Lan`: a namespace
holding the bridge, one veth from it to each host's namespace and one to the test's own, one
private 10.213.X.0/24; switched, so nothing is routed or forwarded). The scheduler runs in host 1,
a worker in each of hosts 2 and 3 (``dask scheduler`` / ``dask worker`` under ``ip netns exec``),
the client here. Everything is killed by pid and deleted at the end, even on failure. They need
root and iproute2, else they are skipped saying why.
"""

from __future__ import annotations

import os
import pickle
import random
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from orchestrator import sweep
from orchestrator.certs import identity, make_pki
from orchestrator.errors import ScenarioError
from orchestrator.scenario import load_scenario
from orchestrator.sweep import cluster
from orchestrator.sweep.cluster import ClusterError, DaskExecutor, executor_for
from orchestrator.sweep.execute import run_parallel
from orchestrator.sweep.plan import plan_cells

from procs import alive

ROOT = Path(__file__).resolve().parent.parent
#: The paper scenario's horizon of every run here (about 0.3-1 s of wall time each).
HORIZON = 0.02
RULES = ["st", "et"]
#: Where the scheduler listens in its own namespace (nothing else is there).
PORT = 8786


# --------------------------------------------------------------------------- helpers
def content(path) -> list[tuple[str, int, int, bytes]]:
    """A log's content: (topic, log time, publish time, payload) of every message."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def strip(row) -> dict:
    """A row without what may differ between two runs of the same cell (wall time, log path)."""
    return {k: v for k, v in row.to_json().items() if k not in ("wall_time_s", "log")}


def plan(out: Path, seeds=(0,)) -> list:
    return plan_cells(load_scenario("paper", horizon=HORIZON), RULES, list(seeds), {},
                      "inprocess", out)


def same_as(reference: dict, cells: list, rows: dict) -> None:
    """``rows`` (by cell index) are ``reference``'s (by file name), wall time aside, and each
    cell's log at its path has the reference's content; nothing else under the output."""
    assert sorted(rows) == list(range(len(cells)))
    for k, c in enumerate(cells):
        ref_row, ref_path = reference[c.path.name]
        assert rows[k].log == str(c.path)
        assert strip(rows[k]) == strip(ref_row)
        assert content(c.path) == content(ref_path)
    assert sorted(p.name for p in cells[0].path.parent.iterdir()) == sorted(c.path.name for c in cells)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The local pool of 2 on seeds 0-2: file name -> (row, log path)."""
    cells = plan(tmp_path_factory.mktemp("pool"), seeds=(0, 1, 2))
    cells[0].path.parent.mkdir(exist_ok=True)
    return {c.path.name: (row, c.path) for c, row in zip(cells, run_parallel(cells, 2))}


# --------------------------------------------------------------------------- no cluster
def test_job_pickles_and_its_rebuilt_scenario_gives_the_same_log(reference, tmp_path) -> None:
    """A worker's job is a picklable description; the scenario rebuilt from it is the planned one,
    and its run (here, not on a worker) gives the local pool's row and log content."""
    cell = plan(tmp_path)[0]
    job = pickle.loads(pickle.dumps(cluster.describe(0, cell)))
    again = cluster.rebuild(job, tmp_path / "w")
    assert again.scenario.to_dict() == cell.scenario.to_dict()
    assert (again.rule, again.seed, again.path.name) == (cell.rule, cell.seed, cell.path.name)
    row, data, where = cluster.run_job(job)
    assert where == "here" and not (tmp_path / "w").exists()
    cluster.write_atomic(cell.path, data)
    ref_row, ref_path = reference[cell.path.name]
    assert strip(row) == strip(ref_row)
    assert content(cell.path) == content(ref_path)
    assert os.listdir(tmp_path) == [cell.path.name]  # no temporary file beside it


def test_executor_for_reads_the_address_and_refuses_plain_tcp_off_the_loopback(tmp_path) -> None:
    assert executor_for(None) is None and executor_for("local", jobs=4) is None
    ex = executor_for("dask://127.0.0.1:8786")
    assert (ex.address, ex.identity) == ("tcp://127.0.0.1:8786", None)
    assert executor_for("dask://localhost:1").address == "tcp://localhost:1"
    with pytest.raises(ScenarioError, match="--insecure"):
        executor_for("dask://10.0.0.1:8786")
    assert executor_for("dask://10.0.0.1:8786", insecure=True).address == "tcp://10.0.0.1:8786"
    for bad in ("10.0.0.1:8786", "dask://10.0.0.1", "http://h:1", "tls://h:99999", "dask://:1"):
        with pytest.raises(ScenarioError, match="--executor"):
            executor_for(bad)
    with pytest.raises(ScenarioError, match="--certs"):
        executor_for("tls://10.0.0.1:8786")
    with pytest.raises(ScenarioError, match="--jobs"):
        executor_for("tls://10.0.0.1:8786", jobs=2, certs=tmp_path)
    make_pki(tmp_path, ["client", "me"])
    ex = executor_for("tls://10.0.0.1:8786", certs=tmp_path)
    assert ex.address == "tls://10.0.0.1:8786" and ex.identity.cert == tmp_path / "client.pem"
    assert executor_for("tls://h:1", certs=tmp_path, cert_name="me").identity.name == "me"
    with pytest.raises(ScenarioError, match="--certs"):
        executor_for("dask://127.0.0.1:8786", certs=tmp_path)


def test_cli_refuses_plain_tcp_off_the_loopback_in_one_line(tmp_path, capsys) -> None:
    from orchestrator.cli import main

    rc = main(["sweep", "--rules", "st", "--executor", "dask://10.0.0.1:8786", "--out",
               str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--insecure" in err and "--executor" in err
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- a LocalCluster
@pytest.fixture(scope="module")
def local_cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0",
                      silence_logs=40) as cl:
        yield cl


def test_local_cluster_gives_the_pool_s_table_and_logs(local_cluster, reference, tmp_path) -> None:
    """Two workers of one thread: every cell's row and log content those of the local pool; each
    run said when it started; the logs written here at the cells' paths, nothing else."""
    cells = plan(tmp_path / "out", seeds=(0, 1))
    (tmp_path / "out").mkdir()
    ex = DaskExecutor(local_cluster.scheduler_address)
    started: list[int] = []
    outcomes = list(ex.run(cells, started.append))
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    assert {o.where for o in outcomes} <= set(local_cluster.scheduler_info["workers"])
    same_as(reference, cells, {o.index: o.row for o in outcomes})
    assert sorted(started) == list(range(len(cells)))


def test_run_sweep_on_the_cluster_gives_the_pool_s_sweep(local_cluster, reference, tmp_path) -> None:
    """`run_sweep(executor=...)`: the rows in cell order, as the local pool gives them."""
    sw = sweep.run_sweep("paper", RULES, [0, 1, 2], horizon=HORIZON, out_dir=tmp_path,
                         progress=False, executor=DaskExecutor(local_cluster.scheduler_address))
    pool = [reference[Path(r.log).name][0] for r in sw.rows]
    assert [strip(r) for r in sw.rows] == [strip(r) for r in pool]
    assert [(r.rule, r.seed) for r in sw.rows] == [(r, s) for s in (0, 1, 2) for r in RULES]


def test_closing_the_iterator_stops_the_runs_in_flight(local_cluster, tmp_path) -> None:
    """A short cell, then two of the whole paper horizon (a minute or so each here): closed after
    the short one's outcome, the long runs are interrupted on their workers (a worker's thread is
    free again within seconds), their temporary logs removed there, none written here."""
    from distributed import Client

    short = plan(tmp_path)[:1]
    long = plan_cells(load_scenario("paper"), ["st"], [1, 2], {}, "inprocess", tmp_path)
    it = DaskExecutor(local_cluster.scheduler_address).run(short + long)
    first = next(it)
    assert first.index == 0 and first.ok
    it.close()
    t0 = time.monotonic()
    with Client(local_cluster.scheduler_address, set_as_default=False) as client:
        free = [client.submit(time.monotonic, workers=[w], pure=False, allow_other_workers=False)
                for w in local_cluster.scheduler_info["workers"]]
        took = max(f.result(timeout=60) for f in free) - t0
        left = client.run(lambda dask_worker: [p for p in os.listdir(dask_worker.local_directory)
                                               if p.startswith("fcs-cell-")])
    assert took < 20, f"the workers were busy {took:.1f} s after the sweep was closed"
    assert all(v == [] for v in left.values()), left
    assert os.listdir(tmp_path) == [short[0].path.name]
