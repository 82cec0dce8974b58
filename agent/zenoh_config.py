"""Zenoh configurations from ``broker_config/*.json5``; the endpoint, the credentials
(`agent.credentials`) and the certificates (`agent.tls`) are filled in at run time."""

from __future__ import annotations

import json
from pathlib import Path

from . import credentials, tls
from .errors import AgentError

CONFIG_DIR = Path(__file__).resolve().parent.parent / "broker_config"


def load(name: str, *, listen: str | None = None, connect: str | None = None):
    """A `zenoh.Config` from ``broker_config/<name>.json5`` with the given endpoint inserted."""
    import zenoh

    path = CONFIG_DIR / f"{name}.json5"
    try:
        conf = zenoh.Config.from_json5(path.read_text())
    except OSError as exc:
        raise AgentError(f"cannot read Zenoh config {path}: {exc}") from None
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    credentials.apply(conf)  # user/password of $FORMATION_COSIM_ZENOH_* (agent/credentials.py)
    tls.apply(conf)          # certificates of $FORMATION_COSIM_ZENOH_CERTS / _CERT_NAME (agent/tls.py)
    return conf
