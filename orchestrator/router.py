"""A standalone Zenoh router that everyone of a run joins: ``python -m orchestrator router``.

The zenoh Python package opens a router as any other session, from a configuration whose mode is
``router`` (the orchestrator's embedded router is one too): no ``zenohd`` needed. The default
configuration is ``broker_config/standalone_router.json5`` (listens on tcp/127.0.0.1:7447 only);
``listen`` replaces its endpoints, e.g. with an address the other hosts reach. With credentials
(``agent.credentials``: a file only its owner can read, or the environment), the router admits
only the clients that present a user and password of its dictionary; the others are refused at
connect. With certificates (``agent.tls``: ``--certs DIR --cert-name NAME``), it listens on ``tls/``
endpoints only and admits only clients presenting a certificate of its CA (mutual TLS): a plain
TCP client, or one with another CA's certificate or none, is refused at connect. Both may be on.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from agent import credentials, tls
from agent.zenoh_config import CONFIG_DIR

from .errors import RunError, ScenarioError

log = logging.getLogger(__name__)

DEFAULT_CONFIG = CONFIG_DIR / "standalone_router.json5"


def load_config(path: str | Path | None = None, listen: str | None = None):
    """The `zenoh.Config` of the router: ``path`` (default `DEFAULT_CONFIG`), its listen endpoints
    replaced by ``listen`` if given, with the credentials of the environment. Problems with the
    file are `ScenarioError` (bad input, exit 2)."""
    import zenoh

    p = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        conf = zenoh.Config.from_json5(p.read_text())
    except OSError as exc:
        raise ScenarioError([("-c", str(p), f"cannot read it ({exc.strerror}); expected a Zenoh "
                                            f"JSON5 configuration")], "command line") from None
    except zenoh.ZError as exc:
        raise ScenarioError([("-c", str(p), f"not a valid Zenoh configuration: "
                                            f"{_reason(exc)}")], "command line") from None
    mode = json.loads(conf.get_json("mode"))
    if mode != "router":
        raise ScenarioError([("-c", str(p), f"has mode {mode!r}; expected mode: \"router\"")],
                            "command line")
    if listen is not None:
        try:
            conf.insert_json5("listen/endpoints", json.dumps([listen]))
        except zenoh.ZError as exc:
            raise ScenarioError([("--listen", listen, f"expected a Zenoh endpoint such as "
                                                      f"tcp/192.168.1.10:7447 ({_reason(exc)})")],
                                "command line") from None
    return conf


def _reason(exc: BaseException) -> str:
    text = str(exc)
    return text.split("  at /", 1)[0].split(" at /root/", 1)[0].strip()


def _check_tls(conf, files) -> None:
    """Every listen endpoint ``tls/`` when the router has certificates, none without (Zenoh would
    fail to open, or listen in the clear beside TLS)."""
    endpoints = json.loads(conf.get_json("listen/endpoints"))
    has_cert = files is not None or json.loads(conf.get_json("transport/link/tls/listen_certificate"))
    plain = [e for e in endpoints if not e.startswith("tls/")]
    if files is not None and plain:
        raise ScenarioError([("--listen", ", ".join(plain), f"expected tls/ endpoints only with "
                              f"--certs (e.g. --listen tls/{plain[0].split('/', 1)[-1]}): a "
                              f"TLS router does not listen in the clear")], "command line")
    if not has_cert and any(e.startswith("tls/") for e in endpoints):
        raise ScenarioError([("--listen", ", ".join(endpoints), "a TLS endpoint needs the "
                              "router's certificate: --certs DIR (python -m orchestrator certs "
                              "DIR --names router,...)")], "command line")


class Router:
    """An open standalone router (a context manager). ``endpoints``: where it listens;
    ``auth``: where its user dictionary comes from, or None (no authentication); ``tls``: the
    certificate files (`agent.tls.Files`) of its TLS links, or None."""

    def __init__(self, config: str | Path | None = None, listen: str | None = None) -> None:
        import zenoh

        conf = load_config(config, listen)
        try:
            self.auth = credentials.apply(conf)
        except credentials.CredentialsError as exc:
            raise ScenarioError([("credentials", None, str(exc))], "command line") from None
        try:
            self.tls = tls.apply(conf)
        except tls.TLSError as exc:
            raise ScenarioError([("--certs", None, str(exc))], "command line") from None
        _check_tls(conf, self.tls)
        self.endpoints: list[str] = json.loads(conf.get_json("listen/endpoints"))
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise RunError(f"cannot open the Zenoh router on {', '.join(self.endpoints)}: "
                           f"{_reason(exc)} (port busy, or not an address of this host?)") from None

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "Router":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
