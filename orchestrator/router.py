"""A standalone Zenoh router that everyone of a run joins: ``python -m orchestrator router``.

The zenoh Python package opens a router as any other session, from a configuration whose mode is
``router`` (the orchestrator's embedded router is one too): no ``zenohd`` needed. The default
configuration is ``broker_config/standalone_router.json5`` (listens on tcp/127.0.0.1:7447 only);
``listen`` replaces its endpoints, e.g. with an address the other hosts reach. With credentials
(``agent.credentials``: a file only its owner can read, or the environment), the router admits
only the clients that present a user and password of its dictionary; the others are refused at
connect.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from agent import credentials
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


class Router:
    """An open standalone router (a context manager). ``endpoints``: where it listens;
    ``auth``: where its user dictionary comes from, or None (no authentication)."""

    def __init__(self, config: str | Path | None = None, listen: str | None = None) -> None:
        import zenoh

        conf = load_config(config, listen)
        try:
            self.auth = credentials.apply(conf)
        except credentials.CredentialsError as exc:
            raise ScenarioError([("credentials", None, str(exc))], "command line") from None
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
