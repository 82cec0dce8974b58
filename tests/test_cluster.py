"""Sweeps on a Dask cluster (`orchestrator.sweep.cluster`): the same table and log content as the
local pool, who may join (TLS certificates of one CA), a worker killed mid-sweep, the scheduler lost.

The TLS tests stand in for hosts with network namespaces joined by a bridge (tests/lan.py: one
private 10.213.X.0/24, switched, so nothing is routed or forwarded). The scheduler runs in host 1,
a worker in each of hosts 2 and 3 (``dask scheduler`` / ``dask worker`` under ``ip netns exec``),
the client here. Everything is killed by pid and deleted at the end, even on failure. They need
root and iproute2, else they are skipped saying why.
"""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path

import pytest

from orchestrator import sweep
from orchestrator.certs import identity, make_pki
from orchestrator.errors import ScenarioError
from orchestrator.scenario import load_scenario
from orchestrator.sweep import cluster
from orchestrator.sweep.cluster import ClusterError, DaskExecutor, executor_for
from orchestrator.sweep.execute import LocalPool
from orchestrator.sweep.plan import plan_cells

from lan import Lan, LanUnavailable, TlsCluster, netns_unavailable, tls_args

ROOT = Path(__file__).resolve().parent.parent
#: The paper scenario's horizon of every run here (about 0.3-1 s of wall time each).
HORIZON = 0.02
RULES = ["st", "et"]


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


def pool_rows(cells) -> list:
    """The rows of the local pool of 2, in cell order."""
    outs = sorted(LocalPool(2).run(cells), key=lambda o: o.index)
    assert all(o.ok for o in outs), [o.error for o in outs]
    return [o.row for o in outs]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    """The local pool of 2 on seeds 0 and 1: file name -> (row, log path)."""
    cells = plan(tmp_path_factory.mktemp("pool"), seeds=(0, 1))
    cells[0].path.parent.mkdir(exist_ok=True)
    return {c.path.name: (row, c.path) for c, row in zip(cells, pool_rows(cells))}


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
def local_cluster(tmp_path_factory):
    import dask
    from distributed import LocalCluster

    import logging

    scratch = str(tmp_path_factory.mktemp("dask"))  # Dask's scratch space, not /tmp's
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # its INFO lines as clients come and go are not this test's
    with dask.config.set({"temporary-directory": scratch}):
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0",
                          local_directory=scratch, silence_logs=40) as cl:
            yield cl
    quiet.setLevel(level)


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
    sw = sweep.run_sweep("paper", RULES, [0, 1], horizon=HORIZON, out_dir=tmp_path,
                         progress=False, executor=DaskExecutor(local_cluster.scheduler_address))
    pool = [reference[Path(r.log).name][0] for r in sw.rows]
    assert [strip(r) for r in sw.rows] == [strip(r) for r in pool]
    assert [(r.rule, r.seed) for r in sw.rows] == [(r, s) for s in (0, 1) for r in RULES]


def test_cli_sweep_on_the_cluster(local_cluster, reference, tmp_path, capsys) -> None:
    """``sweep --executor dask://127.0.0.1:PORT --json``: the pool's rows, the logs at --out."""
    import json

    from orchestrator.cli import main

    port = local_cluster.scheduler_address.rsplit(":", 1)[1]
    rc = main(["sweep", "--rules", ",".join(RULES), "--seeds", "1", "--horizon", str(HORIZON),
               "--executor", f"dask://127.0.0.1:{port}", "--json", "--out", str(tmp_path),
               "--no-progress"])
    assert rc == 0
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert [Path(r["log"]).parent for r in runs] == [tmp_path] * 2
    for r in runs:
        ref_row, ref_path = reference[Path(r["log"]).name]
        assert {k: v for k, v in r.items() if k not in ("wall_time_s", "log")} == strip(ref_row)
        assert content(r["log"]) == content(ref_path)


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


# --------------------------------------------------------------------------- hosts over TLS
@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """One TLS cluster for the tests below; each works alone or after the ones before it (the
    worker-killed test leaves one worker, the scheduler-lost test comes last)."""
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(reason)
    try:
        lan = Lan(3)
    except LanUnavailable as exc:
        pytest.skip(str(exc))
    try:
        tc = TlsCluster(lan, tmp_path_factory.mktemp("tls"))
        with tc.client():  # both workers in
            pass
        yield tc
    finally:
        lan.close()


def test_tls_cluster_on_hosts_gives_the_pool_s_table_and_logs(tls_cluster, reference, tmp_path) -> None:
    """A scheduler and two workers in other namespaces, every link TLS with certificates of one CA:
    the rows and log content of the local pool, the runs shared by both workers."""
    cells = plan(tmp_path / "out", seeds=(0, 1))
    (tmp_path / "out").mkdir()
    outcomes = list(tls_cluster.executor().run(cells))
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    same_as(reference, cells, {o.index: o.row for o in outcomes})
    hosts = {o.where.split("://")[1].rsplit(":", 1)[0] for o in outcomes}
    assert hosts <= set(tls_cluster.workers) and len(hosts) == 2, (hosts, tls_cluster.logs())


def test_a_client_without_the_cluster_s_certificate_is_refused(tls_cluster, tmp_path) -> None:
    """A client with a certificate of another CA, or none at all (plain tcp), is refused in the
    handshake, with one line that says so; no run starts, nothing is written."""
    cells = plan(tmp_path, seeds=(0,))
    make_pki(tmp_path / "other", ["client"])
    foreign = DaskExecutor(tls_cluster.address, identity(tmp_path / "other", "client"), timeout=5)
    with pytest.raises(ClusterError, match="refused each other's certificate") as exc:
        next(foreign.run(cells))
    assert "\n" not in str(exc.value) and str(tmp_path / "other" / "client.pem") in str(exc.value)
    plain = DaskExecutor(tls_cluster.address.replace("tls://", "tcp://"), None, timeout=5)
    with pytest.raises(ClusterError, match="could not connect") as exc:
        next(plain.run(cells))
    assert "\n" not in str(exc.value)
    assert list(tmp_path.glob("*.mcap")) == []
    assert "unknown ca" in tls_cluster.logs().lower()   # the scheduler saw a foreign CA
    # a worker of the other CA does not join either: it gives up (exit 1) and the cluster is unchanged
    make_pki(tmp_path / "other", ["worker9"])
    intruder = tls_cluster.lan.start(3, [
        "-m", "dask", "worker", tls_cluster.address, "--host", tls_cluster.lan.ip(3),
        "--nthreads", "1", "--no-nanny", "--death-timeout", "5", "--no-dashboard",
        "--dashboard-address", "127.0.0.1:0", "--local-directory", str(tmp_path / "w9"),
        *tls_args(tmp_path / "other", "worker9")], tmp_path / "worker9.txt")
    assert intruder.wait(timeout=120) != 0
    with tls_cluster.client() as client:
        hosts = [a.split("://")[1].rsplit(":", 1)[0] for a in client.scheduler_info()["workers"]]
    assert sorted(hosts) == sorted(tls_cluster.workers)
    assert "tls" in (tmp_path / "worker9.txt").read_text().lower()


def test_a_worker_killed_mid_sweep_has_its_run_done_elsewhere(tls_cluster, reference, tmp_path) -> None:
    """The worker that gave the first row is killed while it runs its next cell: that run is
    started again on the other worker, and the table is complete and exact, no partial log."""
    cells = plan(tmp_path / "out", seeds=(0, 1))
    (tmp_path / "out").mkdir()
    started: list[int] = []
    it = tls_cluster.executor().run(cells, started.append)
    first = next(it)
    assert first.ok, first.error
    victim = first.where.split("://")[1].rsplit(":", 1)[0]
    with tls_cluster.client() as client:
        running = client.processing(workers=[first.where])[first.where]
    assert running, "the worker to kill runs nothing"
    tls_cluster.workers[victim].kill()
    tls_cluster.workers[victim].wait()
    rest = list(it)
    outcomes = [first, *rest]
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    same_as(reference, cells, {o.index: o.row for o in outcomes})
    assert rest and all(victim not in o.where for o in rest)
    del tls_cluster.workers[victim]


def test_the_scheduler_lost_ends_the_sweep_in_one_line(tls_cluster, reference, tmp_path) -> None:
    """The scheduler killed after the first row: the sweep stops with `ClusterError` in one line;
    the finished cell's log stays at its path, complete, and nothing else is there."""
    cells = plan(tmp_path / "out", seeds=(0, 1))
    (tmp_path / "out").mkdir()
    it = tls_cluster.executor().run(cells)
    first = next(it)
    assert first.ok, first.error
    tls_cluster.scheduler.kill()
    tls_cluster.scheduler.wait()
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match="lost the Dask scheduler") as exc:
        for o in it:
            assert o.ok
    assert "\n" not in str(exc.value) and time.monotonic() - t0 < 30
    path = cells[first.index].path
    assert content(path) == content(reference[path.name][1])
    assert [p.name for p in path.parent.iterdir()] == [path.name]
