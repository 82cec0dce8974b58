"""Certificates for links that must be encrypted and mutually authenticated: one CA, one
certificate per process role, made with the ``cryptography`` package.

Both the Zenoh links between hosts (TLS with client certificates) and a Dask cluster running a
sweep (`distributed.Security`) accept a peer only when its certificate is signed by the same CA,
so one directory serves both::

    python -m orchestrator certs pki --names router,host1,host2,scheduler,worker,client \\
        --hosts 10.0.0.1,node1.lab

writes into ``pki/``:

- ``ca.pem`` (the CA's certificate, given to every process) and ``ca-key.pem`` (its private key,
  needed only to issue more certificates later: keep it off the hosts);
- for each name, ``NAME.pem`` and ``NAME-key.pem``: a certificate valid both as a server and as a
  client (a router or scheduler listens, a host or worker connects, and each must prove who it is),
  for the addresses ``--hosts`` and 127.0.0.1 / localhost, since a TLS client checks the name
  it connected to against the server's certificate.

Private keys are written readable only by their owner (0600). Running the command again on the
same directory reuses its CA, so certificates for a new host can be added later; an existing
certificate is not overwritten unless asked. Keys are ECDSA P-256 (every TLS stack Zenoh and
Python use accepts them).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from .errors import OrchestratorError

__all__ = ["CertError", "Identity", "identity", "make_pki", "NAME"]

#: What a certificate's name may be: it becomes a file name and the certificate's common name.
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
#: Names every certificate is valid for besides ``--hosts``: a TLS client on the same host checks
#: one of these against the server's certificate.
LOCAL_NAMES = ("127.0.0.1", "localhost")
CA_FILE = "ca.pem"
CA_KEY_FILE = "ca-key.pem"


class CertError(OrchestratorError):
    """A certificate directory or a name is not what was expected (exit 2)."""


@dataclass(frozen=True)
class Identity:
    """What one process presents and trusts: the CA's certificate, its own certificate and key."""

    name: str
    ca: Path
    cert: Path
    key: Path


def _key_file(d: Path, name: str) -> Path:
    return d / f"{name}-key.pem"


def identity(directory: str | os.PathLike, name: str) -> Identity:
    """The identity ``name`` of the certificate directory ``directory``, checked: its three files
    exist, the key is private to its owner, the certificate is signed by the directory's CA and
    valid now.

    Raises `CertError` naming the file and what was expected.
    """
    from cryptography import x509

    d = Path(directory)
    _check_name(name, "name")
    ca, cert, key = d / CA_FILE, d / f"{name}.pem", _key_file(d, name)
    for p, what in ((ca, "the CA's certificate"), (cert, f"the certificate of {name!r}"),
                    (key, f"the private key of {name!r}")):
        if not p.is_file():
            raise CertError(f"{p}: no such file; expected {what} (make it with: python -m "
                            f"orchestrator certs {d} --names {name})")
    if key.stat().st_mode & 0o077:
        raise CertError(f"{key}: readable by others (mode {key.stat().st_mode & 0o777:o}); "
                        f"expected a private key readable only by you: chmod 600 {key}")
    try:
        ca_cert = x509.load_pem_x509_certificate(ca.read_bytes())
        leaf = x509.load_pem_x509_certificate(cert.read_bytes())
    except ValueError as exc:
        raise CertError(f"{ca} or {cert}: not a PEM certificate ({exc})") from None
    try:
        leaf.verify_directly_issued_by(ca_cert)
    except (ValueError, TypeError, Exception) as exc:  # InvalidSignature has no common base
        raise CertError(f"{cert}: not signed by the CA of {ca} ({type(exc).__name__}); expected a "
                        f"certificate made in the same directory") from None
    now = dt.datetime.now(dt.timezone.utc)
    if not leaf.not_valid_before_utc <= now <= leaf.not_valid_after_utc:
        raise CertError(f"{cert}: valid from {leaf.not_valid_before_utc:%Y-%m-%d} to "
                        f"{leaf.not_valid_after_utc:%Y-%m-%d}, not now; expected a current "
                        f"certificate (make a new one with --force)")
    return Identity(name, ca, cert, key)


def _check_name(name: str, field: str) -> None:
    if not NAME.match(name):
        raise CertError(f"{field} {name!r}: expected letters, digits, '_', '.' or '-' "
                        f"(at most 63, starting with a letter or digit)")


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable only by its owner, from the first byte on."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _san(hosts: Iterable[str]) -> list:
    from cryptography import x509

    out: list = []
    for h in dict.fromkeys([*hosts, *LOCAL_NAMES]):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def _check_hosts(hosts: Sequence[str]) -> None:
    dns = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                     r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")
    for h in hosts:
        try:
            ipaddress.ip_address(h)
        except ValueError:
            if not dns.match(h):
                raise CertError(f"--hosts {h!r}: expected an IP address or a DNS name "
                                f"(e.g. 10.0.0.1 or node1.lab)") from None


def make_pki(directory: str | os.PathLike, names: Sequence[str], hosts: Sequence[str] = (),
             days: int = 365, force: bool = False) -> list[Identity]:
    """Make (or reuse) the CA of ``directory`` and a certificate and key for each of ``names``,
    valid for ``days`` days for the addresses ``hosts`` (IP addresses or DNS names) and
    127.0.0.1 / localhost, as a TLS server and as a client. Returns their identities.

    Raises `CertError` for a bad name, host or ``days``, a name given twice, or a certificate
    that exists already (unless ``force``).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not names:
        raise CertError("--names: expected at least one name (e.g. router,host1,client)")
    for n in names:
        _check_name(n, "--names")
    if len(set(names)) != len(names):
        raise CertError(f"--names {','.join(names)}: a name given twice; expected each once")
    if "ca" in names:
        raise CertError("--names ca: 'ca' is the CA's own file; expected another name")
    _check_hosts(hosts)
    if not isinstance(days, int) or days < 1:
        raise CertError(f"--days {days}: expected an integer >= 1")
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise CertError(f"{d}: a file; expected a directory for the certificates")
    if not force:
        there = [str(d / f"{n}.pem") for n in names if (d / f"{n}.pem").exists()]
        if there:
            raise CertError(f"{', '.join(there)}: exists already; expected new names, or --force "
                            f"to replace them")
    d.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)  # clocks a little apart
    pem = serialization.Encoding.PEM

    ca_path, ca_key_path = d / CA_FILE, d / CA_KEY_FILE
    if ca_path.exists() and ca_key_path.exists():
        ca_cert = x509.load_pem_x509_certificate(ca_path.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    elif ca_path.exists() or ca_key_path.exists():
        have = ca_path if ca_path.exists() else ca_key_path
        raise CertError(f"{have}: the CA's other file ({CA_FILE} and {CA_KEY_FILE} go together) "
                        f"is missing; expected both, or neither to make a new CA")
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "formation-cosim"),
                             x509.NameAttribute(NameOID.COMMON_NAME, f"formation-cosim CA ({d.name})")])
        ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
                   .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now).not_valid_after(now + dt.timedelta(days=max(days, 3650)))
                   .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                   .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                                crl_sign=True, content_commitment=False,
                                                key_encipherment=False, data_encipherment=False,
                                                key_agreement=False, encipher_only=False,
                                                decipher_only=False), critical=True)
                   .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                                  critical=False)
                   .sign(ca_key, hashes.SHA256()))
        _write_private(ca_key_path, ca_key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                         serialization.NoEncryption()))
        ca_path.write_bytes(ca_cert.public_bytes(pem))

    out = []
    for n in names:
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "formation-cosim"),
                             x509.NameAttribute(NameOID.COMMON_NAME, n)])
        cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(ca_cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False,
                                             crl_sign=False, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=True, encipher_only=False,
                                             decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(_san(hosts)), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_private(_key_file(d, n), key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                          serialization.NoEncryption()))
        (d / f"{n}.pem").write_bytes(cert.public_bytes(pem))
        out.append(Identity(n, ca_path, d / f"{n}.pem", _key_file(d, n)))
    return out
