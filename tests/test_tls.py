"""Zenoh links over TLS with client certificates (agent.tls, ``--certs DIR --cert-name NAME``).

In network namespaces (tests/test_hosts.py's `Net`: skipped where they cannot be made), a
standalone router listening on ``tls/`` only: two hosts and the orchestrator with certificates
of its CA run the paper scenario with exactly the in-process run's log; a host with another CA's
certificate, a client without one and a plain TCP client are refused at connect, each command
with one line naming why, and the router goes on. On the loopback: what Zenoh does with the
configuration `agent.tls.apply` writes, with user/password beside it, and the one-line refusals
of unusable certificate directories (exit 2).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agent import credentials, tls
from orchestrator import log as logread
from orchestrator.certs import make_pki

from procs import popen, wait_listening
from test_hosts import (ROOT, finish, host_args, net, orchestrator_cmd, raw_messages,  # noqa: F401
                        reference, secret_file, typed)

PORT = 7451


def pki(tmp_path: Path, *hosts: str) -> tuple[Path, Path]:
    """The run's certificate directory (router, host1..3, orchestrator) and another CA's."""
    good, other = tmp_path / "pki", tmp_path / "other"
    make_pki(good, ["router", "host1", "host2", "host3", "orchestrator"], hosts=list(hosts))
    make_pki(other, ["host3"], hosts=list(hosts))
    return good, other


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> tuple[Path, Path]:
    """`pki` without hosts, made once for the module (keys take a while to generate)."""
    return pki(tmp_path_factory.mktemp("pristine"))


@pytest.fixture
def loopback_pki(pristine, tmp_path) -> tuple[Path, Path]:
    """A copy of `pristine` in the test's own directory (modes kept), for the test to spoil."""
    return tuple(Path(shutil.copytree(d, tmp_path / d.name)) for d in pristine)


def cli(capsys, argv: list[str]) -> tuple[int, str]:
    """``python -m orchestrator ARGV`` run in this process (`cli.main`, what ``__main__`` calls,
    without a second interpreter's start-up): its exit status and stderr. What the command puts
    in the environment for the processes it would start is taken back."""
    from orchestrator import cli as command_line

    saved = dict(os.environ)
    try:
        code = command_line.main(argv)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return code, capsys.readouterr().err


def router_cmd(endpoint: str, certs: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator", "router", "--listen", endpoint, "--certs",
            str(certs), *extra]


def errors(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error:")]


#: A Zenoh client of the router at argv[1] with the certificates argv[2] (directory) / argv[3]
#: (name), or none ("-"): prints "admitted" or "refused", then agent.tls.refusal's reason.
CLIENT = """
import os, sys, zenoh
from agent import tls, zenoh_config
for k in (tls.ENV_CERTS, tls.ENV_CERT_NAME):
    os.environ.pop(k, None)
if sys.argv[2] != "-":
    os.environ.update({tls.ENV_CERTS: sys.argv[2], tls.ENV_CERT_NAME: sys.argv[3]})
try:
    zenoh.open(zenoh_config.load("agent", connect=sys.argv[1])).close()
    print("admitted")
except zenoh.ZError:
    print("refused")
print(tls.refusal(sys.argv[1]))
"""


# --------------------------------------------------------------------------- namespaces
@pytest.mark.timeout(180)
def test_a_tls_router_refuses_another_ca_then_runs_the_in_process_log(net, reference, tmp_path) -> None:
    """The router (``router --listen tls/... --certs``) in the test's namespace. From host 3
    first: a host command with another CA's certificate exits 1 with one line saying the router's
    certificate is not of its CA; a Zenoh client whose own certificate is of another CA is refused
    (the router's TLS alert 'unknown ca'), one without a certificate too. The router goes on; then
    hosts 1 and 2 and the orchestrator (``run --connect tls/... --certs``) complete the run, whose
    log is exactly the in-process run's."""
    import secrets

    good, other = pki(tmp_path, net.router_ip)
    mixed = tmp_path / "mixed"          # the run's CA, but a certificate of the other CA
    mixed.mkdir()
    shutil.copy(good / "ca.pem", mixed / "ca.pem")
    for f in ("host3.pem", "host3-key.pem"):
        shutil.copy2(other / f, mixed / f)
    run_id = secrets.token_hex(4)
    endpoint = f"tls/{net.router_ip}:{PORT}"
    h1, h2, h3 = net.hosts
    procs: list[subprocess.Popen] = []
    try:
        router = popen(router_cmd(endpoint, good), cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        procs.append(router)
        wait_listening(PORT, router)
        # the three refusals at once (each its own process: their start-ups overlap)
        intruder = net.start(h3, host_args(endpoint, run_id, "3", "--certs", str(other),
                                           "--cert-name", "host3"), tmp_path / "h3.log")
        procs.append(intruder)
        clients = [net.start(h3, ["-c", CLIENT, endpoint, str(d), name], tmp_path / f"c{k}.log")
                   for k, (d, name) in enumerate(((mixed, "host3"), ("-", "-")))]
        procs += clients
        assert finish(intruder, 40) == 1, (tmp_path / "h3.log").read_text()
        for k, c in enumerate(clients):
            assert finish(c, 30) == 0, (tmp_path / f"c{k}.log").read_text()
        assert router.poll() is None                       # refusals leave the router running
        hosts_ = [net.start(h, host_args(endpoint, run_id, ids, "--certs", str(good), "--cert-name", name),
                            tmp_path / f"{name}.log")
                  for h, ids, name in ((h1, "1-4", "host1"), (h2, "5-8", "host2"))]
        procs += hosts_
        orch = subprocess.run(orchestrator_cmd(tmp_path, run_id, "--connect", endpoint, "--certs",
                                               str(good)), cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        codes = [finish(p, 20) for p in hosts_]
        router.send_signal(signal.SIGINT)
        rerr = router.communicate(timeout=10)[1]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    refused = (tmp_path / "h3.log").read_text()
    assert len(errors(refused)) == 1 and "Traceback" not in refused, refused
    assert f"the router at {endpoint} refused this host's Zenoh session" in refused
    assert f"not signed by the CA of {other.resolve() / 'ca.pem'}" in refused, refused
    mixed_out = (tmp_path / "c0.log").read_text().splitlines()
    assert mixed_out[0] == "refused" and "TLS alert 'unknown ca'" in mixed_out[1], mixed_out
    none_out = (tmp_path / "c1.log").read_text().splitlines()
    assert none_out[0] == "refused" and "requires TLS with a client certificate" in none_out[1], none_out
    assert orch.returncode == 0, orch.stderr
    assert codes == [0, 0], [(tmp_path / f"host{k}.log").read_text() for k in (1, 2)]
    assert router.returncode == 0 and "TLS with client certificates" in rerr, rerr
    log = tmp_path / "paper_st_seed0.mcap"
    assert typed(log) == typed(reference)
    assert raw_messages(log) == raw_messages(reference)
    assert logread.metadata(log)["run_info"]["completed"] is True
    assert net.pids(h1) == net.pids(h2) == net.pids(h3) == []


@pytest.mark.timeout(90)
def test_a_tls_only_router_refuses_plain_tcp_clients(net, tmp_path) -> None:
    """A router listening on tls/ADDR:PORT only: from host 3, a host command and a Zenoh client
    connecting to tcp/ADDR:PORT (the same port, in the clear) are refused; the host command
    exits 1 with one line saying the router speaks TLS only."""
    good, _ = pki(tmp_path, net.router_ip)
    tcp = f"tcp/{net.router_ip}:{PORT}"
    h3 = net.hosts[2]
    procs: list[subprocess.Popen] = []
    try:
        router = popen(router_cmd(f"tls/{net.router_ip}:{PORT}", good), cwd=ROOT,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(router)
        wait_listening(PORT, router)
        plain = net.start(h3, host_args(tcp, "plainrun", "1"), tmp_path / "plain.log")
        client = net.start(h3, ["-c", CLIENT, tcp, "-", "-"], tmp_path / "client.log")
        procs += [plain, client]                # both at once: their start-ups overlap
        assert finish(plain, 40) == 1
        assert finish(client, 30) == 0, (tmp_path / "client.log").read_text()
        assert router.poll() is None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    text = (tmp_path / "plain.log").read_text()
    assert len(errors(text)) == 1 and "Traceback" not in text, text
    assert (f"the router at {tcp} refused this host's Zenoh session (it listens for TLS only: "
            f"connect to tls/{net.router_ip}:{PORT}") in text, text
    out = (tmp_path / "client.log").read_text().splitlines()
    assert out[0] == "refused" and "listens for TLS only" in out[1], out
    assert net.pids(h3) == []


# --------------------------------------------------------------------------- this host only
def test_apply_writes_zenoh_1x_tls_keys(tmp_path) -> None:
    """The keys of Zenoh 1.x's transport.link.tls, the paths absolute; nothing without the
    variables; one variable without the other is refused."""
    from agent import zenoh_config

    make_pki(tmp_path / "pki", ["router", "host1"])
    d = (tmp_path / "pki").resolve()
    env = {tls.ENV_CERTS: str(tmp_path / "pki"), tls.ENV_CERT_NAME: "host1"}
    conf = zenoh_config.load("agent", connect="tls/127.0.0.1:7447")
    before = json.loads(conf.get_json("transport/link/tls"))
    assert tls.apply(conf, {}) is None and json.loads(conf.get_json("transport/link/tls")) == before
    tls.apply(conf, env)
    got = json.loads(conf.get_json("transport/link/tls"))
    assert {k: v for k, v in got.items() if v is not None} == {
        "root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
        "connect_certificate": str(d / "host1.pem"), "connect_private_key": str(d / "host1-key.pem"),
        "verify_name_on_connect": True}
    rconf = zenoh_config.load("router", listen="tls/127.0.0.1:7447")
    tls.apply(rconf, {**env, tls.ENV_CERT_NAME: "router"})
    got = json.loads(rconf.get_json("transport/link/tls"))
    assert {k: v for k, v in got.items() if v is not None} == {
        "root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
        "listen_certificate": str(d / "router.pem"), "listen_private_key": str(d / "router-key.pem")}
    with pytest.raises(tls.TLSError, match="expected both set"):
        tls.from_env({tls.ENV_CERTS: str(d)})
    with pytest.raises(tls.TLSError, match="no file .*nobody.pem"):
        tls.from_env({tls.ENV_CERTS: str(d), tls.ENV_CERT_NAME: "nobody"})


def test_tls_and_user_password_at_once(pristine, tmp_path, monkeypatch) -> None:
    """A router with both certificates and a user dictionary (loopback) admits a client only with
    a certificate of its CA and a valid user and password; each alone is refused, and with the
    certificate but no password the reason given is the credentials'."""
    import zenoh

    from agent import zenoh_config
    from orchestrator import hosts
    from orchestrator.launcher import free_port
    from orchestrator.router import Router

    good, other = pristine                   # read only
    users = secret_file(tmp_path / "users", "alice:right\n")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    for k in (credentials.ENV_USER, credentials.ENV_PASSWORD, tls.ENV_CERTS, tls.ENV_CERT_NAME):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv(credentials.ENV_FILE, str(users))
    monkeypatch.setenv(tls.ENV_CERTS, str(good))
    monkeypatch.setenv(tls.ENV_CERT_NAME, "router")
    with Router(listen=endpoint) as router:
        assert router.tls is not None and router.tls.name == "router" and router.auth
        monkeypatch.delenv(credentials.ENV_FILE)

        def opens(certs: Path | None, password: str | None) -> bool:
            env = {}
            if certs is not None:
                env.update({tls.ENV_CERTS: str(certs), tls.ENV_CERT_NAME: "host3"})
            if password is not None:
                env.update({credentials.ENV_USER: "alice", credentials.ENV_PASSWORD: password})
            for k in (credentials.ENV_USER, credentials.ENV_PASSWORD, tls.ENV_CERTS, tls.ENV_CERT_NAME):
                monkeypatch.delenv(k, raising=False)
            for k, v in env.items():
                monkeypatch.setenv(k, v)
            try:
                zenoh.open(zenoh_config.load("agent", connect=endpoint)).close()
                return True
            except zenoh.ZError:
                return False

        assert opens(good, "right")
        assert not opens(good, None) and not opens(good, "wrong")
        assert not opens(None, "right") and not opens(other, "right")
        env = {tls.ENV_CERTS: str(good), tls.ENV_CERT_NAME: "host3"}
        assert "requires user/password authentication" in hosts.refusal_hint(env, endpoint)
        env2 = {tls.ENV_CERTS: str(other), tls.ENV_CERT_NAME: "host3"}
        assert "another CA than the router's" in hosts.refusal_hint(env2, endpoint)


def _expired(d: Path, name: str) -> None:
    """Replace ``d/name.pem`` with a certificate of the same CA and key that expired yesterday."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((d / "ca-key.pem").read_bytes(), password=None)
    key = serialization.load_pem_private_key((d / f"{name}-key.pem").read_bytes(), password=None)
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(ca.subject).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(days=10)).not_valid_after(now - dt.timedelta(days=1))
            .sign(ca_key, hashes.SHA256()))
    (d / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


@pytest.mark.parametrize("case", ["missing", "expired", "other-ca", "readable-key", "other-key"])
@pytest.mark.parametrize("command", ["host", "run", "router"])
def test_an_unusable_certificate_directory_is_one_line_exit_2(loopback_pki, capsys, case, command) -> None:
    """``--certs DIR`` naming a directory whose certificate is missing, expired, of another CA,
    whose key others may read or is another certificate's: one line naming the file and what was expected, exit 2, before
    anything connects or listens. (In this process: tests/test_hosts.py runs the commands' exit 2
    as processes.)"""
    good, other = loopback_pki
    name = {"host": "host1", "run": "orchestrator", "router": "router"}[command]
    if case == "missing":
        (good / f"{name}.pem").unlink()
        want = f"{name}.pem: no such file"
    elif case == "expired":
        _expired(good, name)
        want = "not now; expected a current certificate"
    elif case == "other-ca":
        make_pki(other, [name], force=True)
        shutil.copy(other / f"{name}.pem", good / f"{name}.pem")
        want = "not signed by the CA of"
    elif case == "readable-key":
        (good / f"{name}-key.pem").chmod(0o644)
        want = "expected a private key readable only by you: chmod 600"
    else:
        shutil.copy2(good / "host3-key.pem", good / f"{name}-key.pem")
        want = f"{name}-key.pem: not the key of {good.resolve() / name}.pem"
    endpoint = "tls/127.0.0.1:9"
    argv = {"host": ["host", "--connect", endpoint, "--run", "x", "--agents", "1", "--cert-name", name],
            "run": ["run", "--rule", "st", "--launch", "none", "--listen", endpoint],
            "router": ["router", "--listen", endpoint]}[command]
    code, err = cli(capsys, [*argv, "--certs", str(good)])
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("error: --certs: ") and want in err, err


@pytest.mark.parametrize("argv, want", [
    (["host", "--connect", "tcp/127.0.0.1:9", "--run", "x", "--agents", "1", "--certs", "{pki}",
      "--cert-name", "host1"], "--connect = tcp/127.0.0.1:9: expected a tls/ endpoint with --certs"),
    (["host", "--connect", "tls/127.0.0.1:9", "--run", "x", "--agents", "1"],
     "--connect = tls/127.0.0.1:9: a TLS endpoint needs certificates"),
    (["host", "--connect", "tls/127.0.0.1:9", "--run", "x", "--agents", "1", "--certs", "{pki}"],
     "--cert-name: expected the name of this host's certificate"),
    (["run", "--rule", "st", "--certs", "{pki}"], "--certs: expected --listen tls/ADDR:PORT or --connect"),
    (["run", "--rule", "st", "--launch", "none", "--listen", "tcp/127.0.0.1:9", "--certs", "{pki}"],
     "--listen = tcp/127.0.0.1:9: expected a tls/ endpoint with --certs"),
    (["router", "--certs", "{pki}"], "--listen = tcp/127.0.0.1:7447: expected tls/ endpoints only"),
    (["router", "--listen", "tls/127.0.0.1:9"], "a TLS endpoint needs the router's certificate"),
])
def test_tls_flags_and_endpoints_must_agree(pristine, capsys, argv, want) -> None:
    good, _ = pristine                       # read only
    code, err = cli(capsys, [a.format(pki=good) for a in argv])
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and want in err, err


def test_run_connect_refused_names_the_certificate(loopback_pki, tmp_path) -> None:
    """``run --connect tls/...`` with another CA's certificates: exit 1, one line naming the
    router's certificate as not of that CA (the TLS router in this process, on the loopback)."""
    from orchestrator.launcher import free_port
    from orchestrator.router import Router

    good, other = loopback_pki
    make_pki(other, ["orchestrator"])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if k not in (tls.ENV_CERTS, tls.ENV_CERT_NAME)}
    os.environ.update({tls.ENV_CERTS: str(good), tls.ENV_CERT_NAME: "router"})
    try:
        with Router(listen=endpoint):
            r = subprocess.run([sys.executable, "-m", "orchestrator", "run", "--rule", "st",
                                "--launch", "none", "--connect", endpoint, "--certs", str(other),
                                "--out", str(tmp_path), "--start-timeout", "5"], cwd=ROOT, env=env,
                               capture_output=True, text=True, timeout=60)
    finally:
        for k in (tls.ENV_CERTS, tls.ENV_CERT_NAME):
            os.environ.pop(k, None)
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"cannot connect to the Zenoh router at {endpoint}" in r.stderr
    assert f"not signed by the CA of {other.resolve() / 'ca.pem'}" in r.stderr, r.stderr
    log = tmp_path / "paper_st_seed0.mcap"            # the run's log says it did not complete
    assert logread.metadata(log)["run_info"]["completed"] is False
