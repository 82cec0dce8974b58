"""``--certs DIR --cert-name NAME``: the TLS flags of ``router``, ``host`` and ``run`` (agent.tls).

The flags, or ``FORMATION_COSIM_ZENOH_CERTS`` / ``_CERT_NAME``, name a directory of
``python -m orchestrator certs`` and one identity in it; `use` checks it
(`orchestrator.certs.identity`: signed by the CA, key private, valid now) and puts the two
variables in the environment given, whence they reach the agents a command starts (their
launcher's environment), never a command line. A bad directory or identity is bad input: one
line naming the file and what was expected, exit 2.
"""

from __future__ import annotations

import argparse
import os
from typing import Iterable, MutableMapping

from ..errors import ScenarioError

CERTS_HELP = ("encrypt and authenticate the Zenoh links with TLS client certificates (mutual "
              "TLS): the directory of `python -m orchestrator certs DIR --names ...` (its ca.pem, "
              "NAME.pem, NAME-key.pem). Endpoints are then tls/ADDR:PORT. Also "
              "FORMATION_COSIM_ZENOH_CERTS=DIR")


def add_arguments(parser, default_name: str | None) -> None:
    """``--certs`` and ``--cert-name`` (default ``default_name``; required with --certs if None)."""
    parser.add_argument("--certs", default=None, metavar="DIR", help=CERTS_HELP)
    default = f" (default {default_name})" if default_name else " (required with --certs)"
    parser.add_argument("--cert-name", default=None, dest="cert_name", metavar="NAME",
                        help=f"this process's certificate in DIR: NAME.pem and NAME-key.pem"
                             f"{default}; also FORMATION_COSIM_ZENOH_CERT_NAME")


def use(args: argparse.Namespace, environ: MutableMapping[str, str] | None = None,
        default_name: str | None = None):
    """The checked `orchestrator.certs.Identity` the flags or ``environ`` (default ``os.environ``)
    name, its directory and name set in ``environ``; None when neither names certificates."""
    from agent import tls

    from ..certs import CertError, identity

    env = os.environ if environ is None else environ
    certs, name = getattr(args, "certs", None), getattr(args, "cert_name", None)
    if certs is None and name is not None:
        raise ScenarioError([("--cert-name", name, "expected --certs DIR with it (the directory "
                              "of the certificate)")], "command line")
    if certs is not None:
        opt_dir, opt_name = "--certs", "--cert-name"
        name = name or env.get(tls.ENV_CERT_NAME) or default_name
        if not name:
            raise ScenarioError([("--cert-name", None, f"expected the name of this host's "
                                  f"certificate in {certs} (NAME.pem, NAME-key.pem) with --certs")],
                                "command line")
    else:
        certs, name = env.get(tls.ENV_CERTS) or None, env.get(tls.ENV_CERT_NAME) or None
        if certs is None and name is None:
            return None
        opt_dir, opt_name = tls.ENV_CERTS, tls.ENV_CERT_NAME
        if certs is None or name is None:
            missing = opt_dir if certs is None else opt_name
            raise ScenarioError([(missing, None, f"expected both {tls.ENV_CERTS} and "
                                  f"{tls.ENV_CERT_NAME} set, or --certs DIR --cert-name NAME")],
                                "command line")
    try:
        ident = identity(os.path.expanduser(certs), name)
        _check_pair(ident)
    except CertError as exc:
        raise ScenarioError([(opt_dir, None, str(exc))], "command line") from None
    env[tls.ENV_CERTS] = str(ident.ca.parent.resolve())
    env[tls.ENV_CERT_NAME] = ident.name
    return ident


def _check_pair(ident) -> None:
    """The key is the certificate's (a key of another certificate is only noticed by the peer,
    as a failed handshake)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    from ..certs import CertError

    try:
        key = serialization.load_pem_private_key(ident.key.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise CertError(f"{ident.key}: not an unencrypted PEM private key ({exc}); expected the "
                        f"key written with {ident.cert.name}") from None
    cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
    raw = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(*raw) != cert.public_key().public_bytes(*raw):
        raise CertError(f"{ident.key}: not the key of {ident.cert}; expected the pair made together "
                        f"(make them again: python -m orchestrator certs {ident.ca.parent} --names "
                        f"{ident.name} --force)")


def check_endpoints(ident, endpoints: Iterable[tuple[str, str | None]]) -> None:
    """With certificates, each endpoint ``(option, endpoint)`` given must be ``tls/``; without,
    none may be (Zenoh cannot open a TLS link without them). Bad input otherwise."""
    bad = []
    for opt, ep in endpoints:
        if ep is None:
            continue
        is_tls = ep.startswith("tls/")
        if ident is not None and not is_tls:
            addr = ep.split("/", 1)[-1]
            bad.append((opt, ep, f"expected a tls/ endpoint with --certs (tls/{addr}): TLS links "
                                 f"only"))
        elif ident is None and is_tls:
            bad.append((opt, ep, "a TLS endpoint needs certificates: --certs DIR --cert-name NAME "
                                 "(python -m orchestrator certs DIR --names ... makes them)"))
    if bad:
        raise ScenarioError(bad, "command line")
