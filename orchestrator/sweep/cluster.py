"""Running a sweep's cells on a Dask distributed cluster the user started (``sweep --executor``).

A cell does not pickle (its scenario holds compiled expressions), so each is shipped as a `Job`:
the scenario as data (`Scenario.to_dict`, rebuilt on the worker with `scenario_from_dict`; the
same scenario, the same log content), its design, rule, seed, parameters, transport and the log's
file name. The worker runs it into a temporary directory of its own (`run_job`) and sends back the
row and the log's bytes; this process writes the log under ``--out`` atomically (a temporary file
renamed), so a log is either complete at its cell's path or absent, and no file system is shared.

Who may join: over ``tls://`` the scheduler, the workers and this client each present a
certificate signed by the one CA of a ``python -m orchestrator certs`` directory, and refuse any
other peer (`distributed.security.Security`, encryption required). A plain ``dask://`` (tcp)
cluster is accepted on the loopback only, unless ``--insecure`` says otherwise.

Faults: a worker lost mid-run has its runs started again on another (the scheduler reschedules
them, up to ``distributed.scheduler.allowed-failures`` times); the scheduler lost ends the sweep
with `ClusterError` (the cells finished by then have their logs at their paths). Closing the
iterator cancels the runs in flight: a run already started on a worker is interrupted there
(`_Watch`) and its temporary log removed.
"""

from __future__ import annotations

import ctypes
import dataclasses
import ipaddress
import os
import queue
import shutil
import tempfile
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from ..errors import OrchestratorError, ScenarioError
from .executor import Outcome
from .plan import Cell
from .results import SweepRow

__all__ = ["ClusterError", "DaskExecutor", "Job", "describe", "executor_for", "rebuild", "run_job"]

#: How long the client tries to reach the scheduler before giving up (s).
CONNECT_TIMEOUT_S = 10.0
#: How often the client looks for runs that started, and a worker for runs cancelled (s).
POLL_S = 0.2
#: Hosts a plain (unencrypted) ``dask://`` cluster may be on without ``--insecure``.
LOOPBACK = ("localhost",)


class ClusterError(OrchestratorError):
    """The Dask cluster cannot be reached, refused this client, or was lost (exit 1)."""


# --------------------------------------------------------------------------- the address
def _host_port(rest: str, flag: str, address: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ScenarioError([(flag, address, "expected dask://HOST:PORT or tls://HOST:PORT "
                              "(e.g. tls://10.0.0.1:8786), or local")], flag)
    return host, int(port)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine's loopback (127.0.0.0/8, ::1, localhost)."""
    if host in LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def executor_for(address: str | None, jobs: int = 1, certs: str | os.PathLike | None = None,
                 cert_name: str = "client", insecure: bool = False,
                 timeout: float = CONNECT_TIMEOUT_S) -> DaskExecutor | None:
    """The executor ``--executor ADDRESS`` names: None for ``None`` or ``local`` (the local pool of
    ``--jobs`` processes), else a `DaskExecutor` for ``dask://HOST:PORT`` (plain tcp: loopback
    only, unless ``insecure``) or ``tls://HOST:PORT`` (TLS with the certificate ``cert_name`` of
    the directory ``certs``, made by ``python -m orchestrator certs``).

    Raises `ScenarioError` naming the flag (``--executor``, ``--certs``, ``--jobs``) when the
    address, its certificates or ``jobs`` do not fit, and `orchestrator.certs.CertError` when the
    certificate is missing or not signed by the directory's CA.
    """
    if address is None or address == "local":
        return None
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in ("dask", "tls"):
        raise ScenarioError([("--executor", address, "expected local, dask://HOST:PORT (plain "
                              "tcp) or tls://HOST:PORT (TLS, with --certs DIR)")], "--executor")
    host, port = _host_port(rest, "--executor", address)
    if jobs != 1:
        raise ScenarioError([("--jobs", jobs, "expected 1 with --executor (the cluster's workers "
                              "and their threads set how many runs go at once)")], "--jobs")
    if scheme == "tls":
        if certs is None:
            raise ScenarioError([("--certs", None, f"expected the certificate directory of "
                                  f"{address} (python -m orchestrator certs DIR --names "
                                  f"scheduler,worker1,{cert_name})")], "--certs")
        from ..certs import identity

        return DaskExecutor(f"tls://{_join(host, port)}", identity(certs, cert_name), timeout)
    if certs is not None:
        raise ScenarioError([("--certs", str(certs), f"expected no certificates with a plain tcp "
                              f"cluster; for TLS use --executor tls://{_join(host, port)}")],
                            "--certs")
    if not is_loopback(host) and not insecure:
        raise ScenarioError([("--executor", address, "expected tls://HOST:PORT with --certs DIR "
                              "off the loopback (a plain tcp cluster runs the code any peer "
                              "sends; --insecure accepts it anyway)")], "--executor")
    return DaskExecutor(f"tcp://{_join(host, port)}", None, timeout)


def _join(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def security_of(ident: Any) -> Any:
    """The `distributed.security.Security` of an `orchestrator.certs.Identity`: its certificate
    and key presented, only peers signed by its CA accepted, encryption required."""
    from distributed.security import Security

    return Security(tls_ca_file=str(ident.ca), tls_client_cert=str(ident.cert),
                    tls_client_key=str(ident.key), require_encryption=True)


# --------------------------------------------------------------------------- what a worker gets
@dataclass(frozen=True)
class Job:
    """A cell as a worker gets it (picklable): the scenario as data and what else the run needs."""

    index: int
    rule: str
    seed: int | None
    params: dict
    scenario: dict
    source: str
    design: Any
    transport: str
    file_name: str
    tag: str
    topic: str | None = None      # where the worker says the run started (None: nowhere)


def describe(index: int, cell: Cell, topic: str | None = None) -> Job:
    """The `Job` of the planned cell ``index``."""
    return Job(index, cell.rule, cell.seed, dict(cell.params), cell.scenario.to_dict(),
               cell.scenario.source, cell.design, cell.transport, cell.path.name, cell.tag, topic)


def rebuild(job: Job, directory: Path) -> Cell:
    """The cell of ``job`` with its log in ``directory``: the scenario rebuilt from its data."""
    from ..scenario import scenario_from_dict

    sc = scenario_from_dict(job.scenario, source=job.source)
    return Cell(job.rule, job.seed, dict(job.params), sc, job.design, job.transport,
                directory / job.file_name, job.tag)


class Stopped(Exception):
    """A run interrupted on its worker because its sweep no longer wants it."""


class _Watch:
    """Interrupts the calling thread (KeyboardInterrupt, as Ctrl-C would: the run finishes its log
    as interrupted) once the worker no longer has task ``key`` to run: its client cancelled it or
    went away. Dask itself lets a cancelled task run to its end."""

    def __init__(self, worker: Any, key: Any) -> None:
        self.worker, self.key = worker, key
        self.thread = threading.get_ident()
        self.lock = threading.Lock()
        self.armed = True
        self.fired = False
        self.done = threading.Event()
        threading.Thread(target=self._watch, name=f"fcs-watch-{key}", daemon=True).start()

    def _wanted(self) -> bool:
        ts = self.worker.state.tasks.get(self.key)
        return ts is not None and ts.state == "executing"

    def _watch(self) -> None:
        while not self.done.wait(POLL_S):
            if self._wanted():
                continue
            with self.lock:
                if self.armed:
                    self.fired = True
                    ctypes.pythonapi.PyThreadState_SetAsyncExc(
                        ctypes.c_ulong(self.thread), ctypes.py_object(KeyboardInterrupt))
            return

    def disarm(self) -> None:
        with self.lock:
            self.armed = False
        self.done.set()


def run_job(job: Job) -> tuple[SweepRow, bytes, str]:
    """On a worker: run ``job`` into a temporary directory (in the worker's local directory),
    and return its row, the log's bytes and the worker's address; the directory is removed
    whatever happens. Raises `Stopped` when the sweep cancelled the run while it ran."""
    from .execute import run_cell

    try:
        from distributed import get_worker

        worker = get_worker()
    except ValueError:  # not on a worker (a test calling it directly)
        worker = None
    tmp = Path(tempfile.mkdtemp(prefix="fcs-cell-",
                                dir=getattr(worker, "local_directory", None)))
    watch = None
    try:
        try:
            cell = rebuild(job, tmp)
            if worker is not None:
                watch = _Watch(worker, worker.get_current_task())
                if job.topic is not None:
                    worker.log_event(job.topic, job.index)
            row = run_cell(cell)
            data = cell.path.read_bytes()
        finally:
            if watch is not None:
                watch.disarm()
    except KeyboardInterrupt:
        if watch is not None and watch.fired:
            raise Stopped(f"run {job.rule}, seed {job.seed}: stopped, its sweep cancelled it") from None
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return row, data, worker.address if worker is not None else "here"


def dask_setup(worker: Any) -> None:
    """What ``dask worker --preload orchestrator.sweep.cluster`` runs as the worker starts: the
    imports a run needs (numpy, scipy, the model, the rules) made once, not in its first run."""
    from agent.rules import load_plugins

    from .. import design, log, simulation  # noqa: F401
    from . import execute  # noqa: F401

    load_plugins()


# --------------------------------------------------------------------------- the client's side
def write_atomic(path: Path, data: bytes) -> None:
    """``data`` at ``path``, complete or not at all: written to a temporary file beside it, then
    renamed over it."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.part")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask's mode, as a run's
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class DaskExecutor:
    """Runs cells on the Dask cluster at ``address`` (``tcp://`` or ``tls://``), as the
    `orchestrator.sweep.executor.Executor` contract says; ``identity`` (an
    `orchestrator.certs.Identity`) for TLS. A client is opened per `run` and closed at its end."""

    def __init__(self, address: str, identity: Any = None,
                 timeout: float = CONNECT_TIMEOUT_S) -> None:
        self.address = address
        self.identity = identity
        self.timeout = timeout
        self.name = f"dask at {address}"

    def connect(self) -> Any:
        """A `distributed.Client` of the cluster, or `ClusterError` in one line saying why not."""
        from distributed import Client

        security = security_of(self.identity) if self.identity is not None else None
        try:
            return Client(self.address, security=security, timeout=self.timeout,
                          set_as_default=False)
        except (OSError, TimeoutError) as exc:
            from distributed.comm.core import FatalCommClosedError

            if isinstance(exc, FatalCommClosedError) and self.identity is not None:
                raise ClusterError(
                    f"the Dask scheduler at {self.address} and this client refused each other's "
                    f"certificate in the TLS handshake: this client presents {self.identity.cert} "
                    f"(CA {self.identity.ca}); expected --certs DIR to be the directory the "
                    f"cluster's certificates were made in") from None
            raise ClusterError(f"could not connect to the Dask scheduler at {self.address} within "
                               f"{self.timeout:g} s ({_one_line(exc)}); expected a scheduler "
                               f"listening there" + (" over TLS" if self.identity else " over "
                               "plain tcp (a TLS scheduler needs tls://HOST:PORT and --certs)")
                               ) from None

    def run(self, cells: Sequence[Cell],
            on_start: Callable[[int], None] | None = None) -> Iterator[Outcome]:
        """One `Outcome` per cell, as the runs finish; each finished log written at its cell's
        path before its outcome is yielded."""
        cells = list(cells)
        for c in cells:
            if c.transport != "inprocess":
                raise ScenarioError([("--transport", c.transport, "expected inprocess with "
                                      "--executor (a worker runs the agents in its process)")],
                                    "--transport")
        return self._run(cells, on_start)

    def _run(self, cells: list[Cell], on_start: Callable[[int], None] | None) -> Iterator[Outcome]:
        if not cells:
            return
        client = self.connect()
        token = uuid.uuid4().hex[:12]
        topic = f"fcs-sweep-{token}"
        started: queue.SimpleQueue = queue.SimpleQueue()
        finished: queue.SimpleQueue = queue.SimpleQueue()
        futures: dict[Any, int] = {}
        try:
            if on_start is not None:
                client.subscribe_topic(topic, lambda event: started.put(event[1]))
            for i, c in enumerate(cells):
                job = describe(i, c, topic if on_start is not None else None)
                f = client.submit(run_job, job, key=f"fcs-cell-{token}-{i}", pure=False)
                futures[f] = i
                f.add_done_callback(finished.put)
            left = len(futures)
            while left:
                try:
                    f = finished.get(timeout=POLL_S)
                except queue.Empty:
                    f = None
                while not started.empty():
                    on_start(started.get())
                if f is not None:
                    left -= 1
                    yield self._outcome(f, cells[futures[f]], futures[f])
                    f.release()
        finally:
            live = [f for f in futures if not f.done()]
            try:
                if live and client.status == "running":
                    client.cancel(live)
            finally:
                client.close()

    def _outcome(self, f: Any, cell: Cell, index: int) -> Outcome:
        """The outcome of the finished future ``f`` of ``cell``: its log written, its row's path
        that log; `ClusterError` when the scheduler was lost."""
        if f.status == "cancelled":
            raise ClusterError(f"lost the Dask scheduler at {self.address} during the sweep; "
                               f"the runs finished before are at their paths in {cell.path.parent}")
        if f.status == "error":
            exc = f.exception()
            return Outcome(index, error=_one_line(exc), where=self.address)
        try:
            row, data, where = f.result()
        except Exception as exc:  # noqa: BLE001 - the scheduler lost while gathering, say
            if f.status == "cancelled":
                return self._outcome(f, cell, index)
            return Outcome(index, error=_one_line(exc), where=self.address)
        write_atomic(cell.path, data)
        return Outcome(index, row=dataclasses.replace(row, log=str(cell.path)), where=where)
