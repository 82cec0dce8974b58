"""Certificates for TLS links (orchestrator.certs, ``python -m orchestrator certs``)."""

from __future__ import annotations

import ipaddress
import os
import subprocess
import sys

import pytest
from cryptography import x509

from orchestrator.certs import CertError, identity, make_pki


def test_every_certificate_is_signed_by_the_ca_and_names_its_hosts(tmp_path):
    made = make_pki(tmp_path, ["router", "host1"], hosts=["10.213.7.1", "node1.lab"], days=30)
    ca = x509.load_pem_x509_certificate((tmp_path / "ca.pem").read_bytes())
    for ident in made:
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        cert.verify_directly_issued_by(ca)
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("10.213.7.1"),
                                                           ipaddress.ip_address("127.0.0.1")]
        assert san.get_values_for_type(x509.DNSName) == ["node1.lab", "localhost"]
        cn = cert.subject.get_attributes_for_oid(x509.oid.NameOID.COMMON_NAME)[0].value
        assert cn == ident.name
        assert (cert.not_valid_after_utc - cert.not_valid_before_utc).days == 30
        assert ident.key.stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "ca-key.pem").stat().st_mode & 0o777 == 0o600
    assert identity(tmp_path, "host1") == made[1]


def test_a_second_call_reuses_the_ca_and_refuses_to_overwrite(tmp_path):
    make_pki(tmp_path, ["router"])
    ca_before = (tmp_path / "ca.pem").read_bytes()
    make_pki(tmp_path, ["host2"])
    assert (tmp_path / "ca.pem").read_bytes() == ca_before
    identity(tmp_path, "host2")  # signed by the same CA
    with pytest.raises(CertError, match=r"router\.pem: exists already.*--force"):
        make_pki(tmp_path, ["router"])
    make_pki(tmp_path, ["router"], force=True)


def test_a_certificate_of_another_ca_or_a_readable_key_is_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_pki(a, ["router"])
    make_pki(b, ["router"])
    (a / "router.pem").write_bytes((b / "router.pem").read_bytes())
    with pytest.raises(CertError, match="not signed by the CA"):
        identity(a, "router")
    os.chmod(b / "router-key.pem", 0o644)
    with pytest.raises(CertError, match="readable by others.*chmod 600"):
        identity(b, "router")
    with pytest.raises(CertError, match="no such file.*--names host9"):
        identity(b, "host9")


@pytest.mark.parametrize("names, hosts, days, match", [
    ([], [], 365, "at least one name"),
    (["a/b"], [], 365, "--names 'a/b'"),
    (["x", "x"], [], 365, "given twice"),
    (["ca"], [], 365, "the CA's own file"),
    (["x"], ["bad host!"], 365, "--hosts 'bad host!'"),
    (["x"], [], 0, "--days 0"),
])
def test_bad_input_names_the_flag(tmp_path, names, hosts, days, match):
    with pytest.raises(CertError, match=match):
        make_pki(tmp_path, names, hosts, days=days)


def test_command_line_exit_codes(tmp_path):
    cmd = [sys.executable, "-m", "orchestrator", "certs", str(tmp_path / "pki"), "--names", "r1"]
    ok = subprocess.run(cmd, capture_output=True, text=True)
    assert ok.returncode == 0 and "r1:" in ok.stdout
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 2 and "exists already" in again.stderr
