"""`certs`: one CA and a certificate per process, for TLS links (Zenoh hosts, a Dask cluster)."""

from __future__ import annotations

import argparse

EXAMPLES = """examples:
  python -m orchestrator certs pki --names router,host1,host2 --hosts 192.168.1.10
      # the router's host address in --hosts: a host checks it against the router's certificate
  python -m orchestrator certs pki --names scheduler,worker,client --hosts 192.168.1.10,node1.lab
      # a Dask cluster for sweeps; the same directory's CA, so one PKI serves both
  python -m orchestrator certs pki --names host3      # later: one more host, same CA
"""


def add_parser(sub) -> None:
    c = sub.add_parser("certs", help="make a CA and certificates for encrypted, authenticated links",
                       description="Make (or reuse) the CA of DIR and, for each name, a certificate "
                                   "and private key (NAME.pem, NAME-key.pem, mode 600) signed by it, "
                                   "valid as TLS server and client for --hosts and 127.0.0.1 / "
                                   "localhost. Give every process ca.pem and its own pair; keep "
                                   "ca-key.pem where certificates are made. Exit 0 done, 2 bad "
                                   "input (a name, a host, an existing certificate).",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("dir", metavar="DIR", help="directory of the CA and the certificates (made if missing)")
    c.add_argument("--names", required=True,
                   help="comma-separated names, one certificate each, e.g. router,host1,client")
    c.add_argument("--hosts", default="",
                   help="comma-separated IP addresses or DNS names the listening processes are "
                        "reached at, e.g. 192.168.1.10,node1.lab (127.0.0.1 and localhost always)")
    c.add_argument("--days", type=int, default=365, help="validity of the certificates (default 365)")
    c.add_argument("--force", action="store_true", help="replace certificates that exist already")


def run(args: argparse.Namespace) -> int:
    import sys

    from ..certs import CertError, make_pki

    names = [n.strip() for n in args.names.split(",") if n.strip()]
    hosts = [h.strip() for h in args.hosts.split(",") if h.strip()]
    try:
        made = make_pki(args.dir, names, hosts, days=args.days, force=args.force)
    except CertError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ca = made[0].ca
    print(f"CA: {ca} (its key {ca.parent / 'ca-key.pem'}: keep it where certificates are made)")
    for ident in made:
        print(f"{ident.name}: {ident.cert}, key {ident.key}")
    return 0
