"""Agents on several hosts: the host command, and what the orchestrator knows of hosts.

- `Host` (``python -m orchestrator host --connect ENDPOINT --run RUN --agents 3,4,7``): on one
  host, wait for the run's router, start that host's agents, each its own process forked from a
  preloaded launcher (`orchestrator.launcher.Launcher`, as ``run`` starts its own), and stay until
  they have all exited. SIGINT and SIGTERM are passed on to them (as SIGTERM, on which an agent
  closes its session); an agent still there 2 s later is killed. If the router goes (the host cut
  off, the router stopped), the agents leave on their own and any left after `ROUTER_GRACE_S` are
  stopped the same way; if the launcher dies, the kernel stops its agents (``agent.launcher``).
  Nothing of the host outlives the command.
- `HostDirectory`: the orchestrator's record of which host started which agents, from the
  liveliness token each host command declares (``agent.keys.host``). When a host is cut off or
  its processes are killed, its agents' tokens disappear within a keep-alive period of one
  another; the run fails naming all of them (`lost_message`), not only the first one noticed.

Credentials (``agent.credentials``) reach the agents through the environment of the launcher,
never their command lines.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import subprocess
import threading
import time
from typing import Any, Iterable

from agent import blas, keys

from .errors import OrchestratorError, ScenarioError
from .launcher import Launcher

log = logging.getLogger(__name__)

#: After the first agent of a host is lost, how long the orchestrator waits for the others of that
#: host before it fails the run naming them: the Zenoh keep-alive period (lease 3 s / 4, see
#: broker_config/*.json5) with a margin. Their tokens go within one keep-alive of each other.
LOST_GRACE_S = 1.0
#: How long a host's agents have to leave on their own once the router is gone, before they are
#: stopped (they notice it themselves within `agent.process.ROUTER_CHECK_S` of Zenoh).
ROUTER_GRACE_S = 1.0
#: How long a stopped agent (SIGTERM) has to exit before it is killed.
STOP_S = 2.0
#: How often the host command looks at its router (wall clock).
ROUTER_CHECK_S = 0.25
#: How long closing a Zenoh session may take before it is left to finish in the background: Zenoh
#: closes the TCP socket of a link cut off with SO_LINGER (10 s, fixed in the zenoh wheel), so a
#: session with such a link takes that long to close.
CLOSE_S = 1.0
#: The Zenoh runtime that `agent` sets for every process (one receive thread, see agent/__init__).
AGENT_RUNTIME = "(rx: (worker_threads: 1))"


class HostError(OrchestratorError):
    """A host command cannot serve its agents: no router at the endpoint, or the router refused
    its session (credentials). Exit 1."""


_NAME_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
_RUN_ID = re.compile(r"^[A-Za-z0-9._-]+$")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9-]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^/:\[\]]+):(?P<port>\d+)$")


# --------------------------------------------------------------------------- input
def parse_agents(text: str, option: str = "--agents") -> tuple[int, ...]:
    """Agent ids from ``3,4,7`` or ``1-4,7`` (1-based, no repeats), in increasing order."""
    expected = "expected agent ids >= 1 such as 3,4,7 or 1-4,7, each once"
    ids: list[int] = []
    try:
        for part in text.split(","):
            a, sep, b = part.strip().partition("-")
            lo = int(a)
            hi = int(b) if sep else lo
            if lo < 1 or hi < lo:
                raise ValueError(part)
            ids.extend(range(lo, hi + 1))
    except ValueError:
        raise ScenarioError([(option, text, expected)], "command line") from None
    if len(set(ids)) != len(ids):
        raise ScenarioError([(option, text, expected)], "command line")
    return tuple(sorted(ids))


def check_run_id(run: str, option: str = "--run") -> str:
    if not _RUN_ID.match(run or ""):
        raise ScenarioError([(option, run, "expected the run id the orchestrator prints (letters, "
                                           "digits, '.', '_', '-')")], "command line")
    return run


def check_endpoint(endpoint: str, option: str = "--connect") -> str:
    """``endpoint`` if it reads as a Zenoh locator ``<protocol>/<address>:<port>``."""
    m = _ENDPOINT.match(endpoint or "")
    if m is None or not 0 < int(m["port"]) < 65536:
        raise ScenarioError([(option, endpoint, "expected a Zenoh endpoint such as "
                                                "tcp/192.168.1.10:7447")], "command line")
    return endpoint


def tcp_reachable(endpoint: str, timeout: float = 1.0) -> bool | None:
    """Whether a TCP connection to a ``tcp/ADDR:PORT`` or ``tls/ADDR:PORT`` endpoint is accepted
    now (None: neither). Tells a router that refuses a session (credentials) from no router at all."""
    m = _ENDPOINT.match(endpoint)
    if m is None or m["proto"] not in ("tcp", "tls"):   # TLS: over TCP (agent.tls)
        return None
    host = m["host"].strip("[]")
    try:
        with socket.create_connection((host, int(m["port"])), timeout=timeout):
            return True
    except OSError:
        return False


def _zenoh_reason(exc: BaseException) -> str:
    """Zenoh's error text without the Rust source location it appends."""
    text = str(exc)
    return text.split("  at /", 1)[0].split(" at /root/", 1)[0].strip()


def refusal_hint(environ: dict[str, str] | None = None, endpoint: str | None = None) -> str:
    """Why a router that accepts TCP connections may refuse a session: the TLS certificates
    (`agent.tls.refusal`, when ``endpoint`` is given), else the credentials."""
    from agent import credentials, tls

    if endpoint is not None:
        why = tls.refusal(endpoint, environ)
        if why is not None:
            return why
    try:
        source = credentials.configured(environ)
    except credentials.CredentialsError as exc:
        return f"the credentials are unusable: {exc}"
    if source is None:
        return ("it requires user/password authentication: give --credentials FILE, or set "
                f"{credentials.ENV_USER} and {credentials.ENV_PASSWORD}")
    return f"it does not accept the user and password of {source}"


def open_client(endpoint: str, start_timeout: float, environ: dict[str, str] | None = None,
                cancelled=lambda: False):
    """A Zenoh client session to the router at ``endpoint``, waiting up to ``start_timeout`` s for
    a router to listen there. A router that accepts the TCP connection but refuses the session
    (authentication) fails at once, with the reason. Returns None if ``cancelled()`` turns true."""
    import zenoh

    from agent import credentials, tls, zenoh_config

    deadline = time.monotonic() + start_timeout
    said = False
    refusals = 0
    while True:
        conf = zenoh_config.load("agent", connect=endpoint)   # this process's credentials
        if environ is not None:
            credentials.apply(conf, environ)                    # or those given for the host
            tls.apply(conf, environ)                            # and their certificates
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            reason = _zenoh_reason(exc)
        if tcp_reachable(endpoint):
            # listening, yet no session: refused (credentials), unless the router has only just
            # begun to listen since the attempt; so it takes a second refusal
            refusals += 1
            if refusals >= 2:
                raise HostError(f"the router at {endpoint} refused this host's Zenoh session "
                               f"({refusal_hint(environ, endpoint)})")
            time.sleep(0.2)
            continue
        if time.monotonic() > deadline:
            raise HostError(f"no Zenoh router at {endpoint} within {start_timeout:g} s ({reason})")
        if not said:
            log.info(f"waiting for a Zenoh router at {endpoint} ...")
            said = True
        for _ in range(5):
            if cancelled():
                return None
            time.sleep(0.1)


def router_runtime(sessions: int) -> None:
    """Before a process opens a router that remote hosts join: enough Zenoh receive threads that
    the links of a host cut off all expire together. Each expired link holds its thread while
    its socket lingers (10 s), so with the one thread of `AGENT_RUNTIME` the agents of a cut-off
    host were noticed lost one every 10 s. Kept if the user set ``ZENOH_RUNTIME``; no effect in a
    process whose Zenoh runtime has started already."""
    if os.environ.get("ZENOH_RUNTIME", AGENT_RUNTIME) == AGENT_RUNTIME:
        os.environ["ZENOH_RUNTIME"] = f"(rx: (worker_threads: {max(2, min(int(sessions), 64))}))"


def close_session(session, what: str, timeout: float = CLOSE_S) -> bool:
    """Close a Zenoh session, waiting at most ``timeout`` s; a close held up by a link that was
    cut off (see `CLOSE_S`) goes on in a daemon thread. Returns whether it finished."""
    errors: list[BaseException] = []

    def close() -> None:
        try:
            session.close()
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    t = threading.Thread(target=close, name="zenoh-close", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        log.warning(f"{what}: closing the Zenoh session takes more than {timeout:g} s (a link cut "
                    f"off); left to finish in the background")
        return False
    if errors:
        log.warning(f"{what}: closing the Zenoh session: {_zenoh_reason(errors[0])}")
    return True


def host_name() -> str:
    """This host command's name in its token: ``<hostname>-<pid>`` (key-safe)."""
    return _NAME_SAFE.sub("-", f"{socket.gethostname()}-{os.getpid()}")


def format_ids(ids: Iterable[int]) -> str:
    return ", ".join(str(i) for i in sorted(ids))


# --------------------------------------------------------------------------- the host command
class Host:
    """One host's agents of a run (see the module's docstring). `serve` returns the exit code:
    0 when every agent exited 0 (the orchestrator stopped them at the end of its run), 1 when one
    did not, 130 / 143 when the host command was interrupted (SIGINT / SIGTERM)."""

    def __init__(self, connect: str, run_id: str, agents: tuple[int, ...], *, timeout: float = 7.0,
                 start_timeout: float = 60.0, name: str | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.connect = connect
        self.run_id = run_id
        self.agents = tuple(agents)
        self.timeout = timeout
        self.start_timeout = start_timeout
        self.name = name or host_name()
        self.env = blas.one_thread_env(env)
        self.signum: int | None = None
        self._wake = threading.Event()
        self.procs: dict[int, Any] = {}

    def request_stop(self, signum: int) -> None:
        """Stop the agents (safe to call from a signal handler)."""
        if self.signum is None:
            self.signum = signum
        self._wake.set()

    def serve(self) -> int:
        # The launcher first: its imports (numpy, scipy, zenoh: ~0.5 s idle, 1.5 s loaded) go on
        # in its own process while this one connects, instead of after.
        launcher: Launcher | None = Launcher(self.env, self.start_timeout, on_gone=lambda _: self._wake.set())
        try:
            session = open_client(self.connect, self.start_timeout, self.env,
                                  cancelled=lambda: self.signum is not None)
        except BaseException:
            launcher.close()
            raise
        if session is None:
            launcher.close()
            return self._interrupted()
        token = None
        failure: str | None = None
        try:
            token = session.liveliness().declare_token(keys.host(self.run_id, self.name, self.agents))
            if self.signum is None:
                self.procs.update(launcher.spawn_many(list(self.agents), self.connect, self.run_id,
                                                      self.timeout))
            if self.procs:
                log.info(f"host {self.name}: agents {format_ids(self.procs)} of run {self.run_id} started "
                         f"(pids {', '.join(str(p.pid) for p in self.procs.values())}), connected "
                         f"to {self.connect}")
            failure = self._watch(session, launcher)
        finally:
            self._stop_all()
            if launcher is not None:
                launcher.close()
            try:
                if token is not None:
                    token.undeclare()
            except Exception:  # noqa: BLE001 - the router may be gone
                pass
            close_session(session, f"host {self.name}")
        if self.signum is not None:
            return self._interrupted()
        codes = {i: p.poll() for i, p in self.procs.items()}
        bad = {i: c for i, c in codes.items() if c != 0}
        if not bad:  # each left on the orchestrator's Stop (the router may have closed since)
            log.info(f"host {self.name}: agents {format_ids(codes)} done")
            return 0
        by: dict[int | None, list[int]] = {}
        for i, c in sorted(bad.items()):
            by.setdefault(c, []).append(i)
        what = "; ".join(f"agent {ids[0]} {_how(c)}" if len(ids) == 1 else
                         f"agents {format_ids(ids)} {_how(c, plural=True)}" for c, ids in by.items())
        log.error(f"host {self.name}: {failure + ': ' if failure else ''}{what or 'agents stopped'}")
        return 1

    def _interrupted(self) -> int:
        name = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}.get(self.signum, str(self.signum))
        log.error(f"host {self.name}: interrupted ({name}): agents "
                  f"{format_ids(self.procs) or 'none'} stopped")
        return 128 + int(self.signum or signal.SIGINT)

    def _watch(self, session, launcher: Launcher) -> str | None:
        """Until every agent has ended; returns what went wrong on the host's side, if anything."""
        forwarded = router_lost = None
        next_check = time.monotonic() + ROUTER_CHECK_S
        while any(p.poll() is None for p in self.procs.values()):
            now = time.monotonic()
            if launcher.gone is not None:
                return launcher.gone
            if self.signum is not None and forwarded is None:
                forwarded = now
                self._signal_all(signal.SIGTERM)
            if forwarded is not None and now - forwarded > STOP_S:
                self._signal_all(signal.SIGKILL)
            if now >= next_check and router_lost is None:
                next_check = now + ROUTER_CHECK_S
                if not session.info.routers_zid():
                    router_lost = now
                    log.warning(f"host {self.name}: the router at {self.connect} is gone")
            if router_lost is not None and now - router_lost > ROUTER_GRACE_S:
                return f"the router at {self.connect} is gone (this host cut off, or the router stopped)"
            self._wake.wait(0.05)
            self._wake.clear()
        return (f"the router at {self.connect} is gone (this host cut off, or the router stopped)"
                if router_lost is not None else None)

    def _signal_all(self, sig: int) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill() if sig == signal.SIGKILL else p.terminate()

    def _stop_all(self) -> None:
        """SIGTERM to every agent still running, SIGKILL after `STOP_S`; returns when all ended."""
        live = [p for p in self.procs.values() if p.poll() is None]
        for p in live:
            p.terminate()
        deadline = time.monotonic() + STOP_S
        for p in live:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _how(code: int | None, plural: bool = False) -> str:
    from .launcher import EXIT_UNKNOWN

    if code is None:
        return "are still running" if plural else "is still running"
    if code == EXIT_UNKNOWN:
        return f"ended ({'their' if plural else 'its'} exit status went with the launcher)"
    if code < 0:
        return f"{'were' if plural else 'was'} killed by signal {-code}"
    return f"exited with code {code}"


# --------------------------------------------------------------------------- the orchestrator's side
class HostDirectory:
    """Which host command started which agents of run ``run``, from the hosts' liveliness tokens
    (``cosim/<run>/host/<name>/<ids>``). A host's record is kept after its token goes: it is
    when a host is lost that its members matter."""

    def __init__(self, session, run: str) -> None:
        import zenoh

        self._lock = threading.Lock()
        self._host_of: dict[int, str] = {}
        self._members: dict[str, tuple[int, ...]] = {}
        self._present: set[str] = set()   # hosts whose token (their own session) is there
        self._sub = session.liveliness().declare_subscriber(
            keys.host(run, "*", "*"), zenoh.handlers.Callback(self._on_token, indirect=False),
            history=True)

    def _on_token(self, sample) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        try:
            name, ids = parts[-2], tuple(int(x) for x in parts[-1].split("_"))
        except (IndexError, ValueError):
            return
        with self._lock:
            if sample.kind != zenoh.SampleKind.PUT:
                self._present.discard(name)
                return
            twice = sorted(i for i in ids if self._host_of.get(i, name) != name
                           and self._host_of[i] in self._present)
            self._present.add(name)
            self._members[name] = ids
            for i in ids:
                self._host_of[i] = name
        if twice:
            log.warning(f"agents {format_ids(twice)} are started by host {name} and by another "
                        f"host still there; expected each agent on one host")

    def session_gone(self, agent: int) -> bool:
        """Whether the session of ``agent``'s host command is gone too (True if none is known):
        closing the router's session before a cut-off link has expired takes 10 s."""
        with self._lock:
            name = self._host_of.get(agent)
            return name is None or name not in self._present

    def host_of(self, agent: int) -> str | None:
        with self._lock:
            return self._host_of.get(agent)

    def members(self, agent: int) -> set[int]:
        """The agents started by the host of ``agent`` (empty if no host command announced it)."""
        with self._lock:
            name = self._host_of.get(agent)
            return set(self._members.get(name, ())) if name is not None else set()

    def present(self) -> int:
        """How many host commands' tokens are there now."""
        with self._lock:
            return len(self._present)

    def undeclare(self) -> None:
        self._sub.undeclare()


def lost_message(lost: list[int], what: str, directory: HostDirectory | None,
                 router: str | None = None) -> str:
    """The one line of a run failed by agents whose connections were lost, grouped by host."""
    if router is not None:
        return (f"the Zenoh router at {router} is gone during {what}: agents {format_ids(lost)} "
                f"lost with it")
    groups: dict[str | None, list[int]] = {}
    for i in sorted(lost):
        groups.setdefault(directory.host_of(i) if directory is not None else None, []).append(i)
    parts = []
    for name, ids in groups.items():
        who = f"agent {ids[0]}" if len(ids) == 1 else f"agents {format_ids(ids)}"
        parts.append(f"{who} of host {name}" if name else who)
    how = "its connection was lost" if len(lost) == 1 else "their connections were lost"
    return (f"{' and '.join(parts)} disappeared during {what} ({how}: a host cut off or down, or "
            f"its processes killed)")
