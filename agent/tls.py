"""Zenoh links over TLS with client certificates (mutual TLS) for runs across hosts.

Every process of such a run presents a certificate signed by one CA and accepts a peer only if
its certificate is signed by that CA too (``python -m orchestrator certs DIR --names ...`` makes
them: ``DIR/ca.pem``, ``DIR/NAME.pem``, ``DIR/NAME-key.pem``). The files stay files: only their
paths reach a process, through

- ``FORMATION_COSIM_ZENOH_CERTS=DIR`` and ``FORMATION_COSIM_ZENOH_CERT_NAME=NAME`` (what
  ``--certs DIR --cert-name NAME`` sets for the process and the agents it starts), never a key's
  contents on a command line.

`apply` fills in Zenoh 1.x's ``transport/link/tls``: ``root_ca_certificate`` (the CA, which both
sides check the other against), ``enable_mtls: true``, and for a router ``listen_certificate`` /
``listen_private_key``, for a client ``connect_certificate`` / ``connect_private_key`` with
``verify_name_on_connect: true`` (the router's certificate must name the address connected to:
``certs --hosts ADDR``). Endpoints are ``tls/ADDR:PORT``; a router listening on ``tls/`` only
refuses plain TCP clients and clients without a certificate of its CA at connect (``zenoh.open``
raises). `refusal` tells which of these it was, from a TLS handshake of Python's own (`probe`),
since Zenoh only says "Unable to connect".

TLS and user/password authentication (`agent.credentials`) are independent: both may be on.
"""

from __future__ import annotations

import json
import os
import re
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from .errors import AgentError

ENV_CERTS = "FORMATION_COSIM_ZENOH_CERTS"
ENV_CERT_NAME = "FORMATION_COSIM_ZENOH_CERT_NAME"
#: The file names of a certificate directory (as `orchestrator.certs` writes them).
CA_FILE = "ca.pem"

_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9-]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^/:\[\]]+):(?P<port>\d+)$")


class TLSError(AgentError):
    """The TLS settings of the environment are unusable (a variable without the other, a file
    missing)."""


@dataclass(frozen=True)
class Files:
    """The three files one process uses: the CA's certificate, its own certificate and key."""

    directory: Path
    name: str
    ca: Path
    cert: Path
    key: Path


def files(directory: str | os.PathLike, name: str) -> Files:
    """The file paths of identity ``name`` of certificate directory ``directory`` (absolute; each
    must exist: the thorough check is `orchestrator.certs.identity`, which the commands run)."""
    d = Path(directory).expanduser().resolve()
    out = Files(d, name, d / CA_FILE, d / f"{name}.pem", d / f"{name}-key.pem")
    for p in (out.ca, out.cert, out.key):
        if not p.is_file():
            raise TLSError(f"{ENV_CERTS}={d}, {ENV_CERT_NAME}={name}: no file {p}; expected the "
                           f"directory of `python -m orchestrator certs {d} --names {name}`")
    return out


def from_env(environ: Mapping[str, str] | None = None) -> Files | None:
    """The files the environment names (see the module's docstring), or None when it names none."""
    env = os.environ if environ is None else environ
    d, name = env.get(ENV_CERTS), env.get(ENV_CERT_NAME)
    if not d and not name:
        return None
    if not d or not name:
        raise TLSError(f"{ENV_CERTS} and {ENV_CERT_NAME}: expected both set (a certificate "
                       f"directory and the name of this process's certificate); got only "
                       f"{ENV_CERTS if d else ENV_CERT_NAME}")
    return files(d, name)


def apply(conf, environ: Mapping[str, str] | None = None) -> Files | None:
    """Put the environment's certificates into the `zenoh.Config` ``conf`` (its mode says which
    side's keys). Returns the files, or None (``conf`` unchanged)."""
    f = from_env(environ)
    if f is None:
        return None
    mode = json.loads(conf.get_json("mode"))
    tls: dict[str, object] = {"root_ca_certificate": str(f.ca), "enable_mtls": True}
    if mode in ("router", "peer"):
        tls.update(listen_certificate=str(f.cert), listen_private_key=str(f.key))
    if mode in ("client", "peer"):
        tls.update(connect_certificate=str(f.cert), connect_private_key=str(f.key),
                   verify_name_on_connect=True)
    for k, v in tls.items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return f


def split(endpoint: str) -> tuple[str, str, int] | None:
    """``(protocol, host, port)`` of a ``proto/host:port`` endpoint, or None."""
    m = _ENDPOINT.match(endpoint or "")
    if m is None:
        return None
    return m["proto"], m["host"].strip("[]"), int(m["port"])


# --------------------------------------------------------------------------- why a router refused
def probe(endpoint: str, f: Files | None, timeout: float = 2.0) -> str:
    """What a TLS handshake with ``endpoint``'s host and port, as Zenoh's client makes it (the
    CA of ``f``, its certificate as client certificate, the name checked), says. One of:

    - ``"accepted"``: the handshake went through and the server did not close the link within a
      moment (it waits for Zenoh's first message);
    - ``"no-tls"``: the server does not speak TLS (a plain TCP listener);
    - ``"unreachable: ..."``: no TCP connection;
    - ``"server-cert: ..."``: the server's certificate is not one of the CA of ``f`` or does not
      name the address (or, without ``f``, ``"tls"``: it speaks TLS);
    - ``"client-cert: ..."``: the server refused this process's certificate (the TLS alert).
    """
    sp = split(endpoint)
    if sp is None:
        return "unreachable: not a proto/host:port endpoint"
    _, host, port = sp
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if f is None:
        ctx.check_hostname = False
        ctx.verify_mode = ssl.CERT_NONE
    else:
        ctx.load_verify_locations(cafile=str(f.ca))
        ctx.load_cert_chain(str(f.cert), str(f.key))
    try:
        raw = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        return f"unreachable: {exc.strerror or exc}"
    with raw:
        try:
            with ctx.wrap_socket(raw, server_hostname=host) as s:
                if f is None:
                    return "tls"
                s.settimeout(min(timeout, 1.0))
                try:
                    data = s.recv(1)
                except (socket.timeout, TimeoutError):
                    return "accepted"
                except ssl.SSLError as exc:
                    return f"client-cert: {_alert(exc)}"
                except OSError as exc:
                    return f"client-cert: the connection was reset ({exc.strerror or exc})"
                return "accepted" if data else "client-cert: the connection was closed"
        except ssl.SSLCertVerificationError as exc:
            return f"server-cert: {exc.verify_message or exc.reason}"
        except ssl.SSLError as exc:
            if exc.reason in ("WRONG_VERSION_NUMBER", "RECORD_LAYER_FAILURE", "UNEXPECTED_EOF_WHILE_READING",
                              "PACKET_LENGTH_TOO_LONG", "HTTP_REQUEST"):
                return "no-tls"
            return f"client-cert: {_alert(exc)}"
        except (OSError, EOFError):
            return "no-tls"


def _alert(exc: ssl.SSLError) -> str:
    """``unknown ca`` of ``TLSV1_ALERT_UNKNOWN_CA``, ``certificate required`` of
    ``TLSV13_ALERT_CERTIFICATE_REQUIRED``: the TLS alert in words."""
    reason = exc.reason or str(exc)
    m = re.match(r"^(SSLV3|TLSV1|TLSV13)_ALERT_(.+)$", reason)
    return f"TLS alert '{m[2].lower().replace('_', ' ')}'" if m else reason.lower().replace("_", " ")


def refusal(endpoint: str, environ: Mapping[str, str] | None = None) -> str | None:
    """Why the router at ``endpoint``, which accepts TCP connections, refused a Zenoh session, as
    far as TLS is concerned: a clause to follow "the router at ENDPOINT refused ...", or None when
    TLS is not the reason (the handshake goes through, or neither side uses TLS)."""
    sp = split(endpoint)
    if sp is None:
        return None
    proto, host, port = sp
    try:
        f = from_env(environ)
    except TLSError as exc:
        return f"the certificates are unusable: {exc}"
    given = (f"--certs {f.directory} --cert-name {f.name}" if f is not None else "")
    if proto != "tls":
        said = probe(endpoint, None)
        if said == "tls" or said.startswith("client-cert"):
            return (f"it listens for TLS only: connect to tls/{sp[1]}:{port} with --certs DIR "
                    f"--cert-name NAME" + (f" (as {given})" if f else ""))
        return None
    if f is None:
        return ("it requires TLS with a client certificate: give --certs DIR --cert-name NAME, or "
                f"set {ENV_CERTS} and {ENV_CERT_NAME}")
    said = probe(endpoint, f)
    kind, _, detail = said.partition(": ")
    if kind == "server-cert" and "mismatch" in detail.lower():
        return (f"its certificate is not made for {host} ({detail.rstrip('.')}); expected the "
                f"router's certificate made with certs --hosts {host}")
    if kind == "server-cert":
        return (f"its certificate is not signed by the CA of {f.ca} ({detail}): the "
                f"certificates of {f.directory} are of another CA than the router's; expected "
                f"those of the directory the router's were made in (check --certs)")
    if kind == "client-cert":
        return (f"it refused the certificate {f.cert} ({detail}); expected a certificate signed "
                f"by the router's CA (check --certs)")
    if kind == "no-tls":
        return f"it does not speak TLS at {host}:{port}: connect to tcp/{host}:{port} instead"
    if kind == "accepted":
        return None                     # TLS went through: the user and password, then
    return f"it refused the session or did not answer ({said}): check --certs"
