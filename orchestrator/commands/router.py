"""`router`: a standalone Zenoh router for runs across hosts (the zenoh package's, no zenohd)."""

from __future__ import annotations

import argparse

from . import tls_options

EXAMPLES = """examples:
  python -m orchestrator router                                   # tcp/127.0.0.1:7447 (this host only)
  python -m orchestrator router --listen tcp/192.168.1.10:7447 --credentials ~/.fcs-users
      # then: python -m orchestrator run --connect tcp/192.168.1.10:7447 --launch none --run-id demo1
      # and on each host: python -m orchestrator host --connect tcp/192.168.1.10:7447 --run demo1 --agents 1-4
  python -m orchestrator certs pki --names router,host1,host2,orchestrator --hosts 192.168.1.10
  python -m orchestrator router --listen tls/192.168.1.10:7447 --certs pki      # TLS only (pki/router.pem)
      # then: python -m orchestrator run --connect tls/192.168.1.10:7447 --certs pki --launch none --run-id demo1
      # and: python -m orchestrator host --connect tls/192.168.1.10:7447 --certs pki --cert-name host1 --run demo1 --agents 1-4
"""


def add_parser(sub) -> None:
    r = sub.add_parser("router", help="run a standalone Zenoh router that a run's hosts join",
                       description="Open a Zenoh router (mode router, from a JSON5 configuration) "
                                   "and keep it until SIGINT or SIGTERM (exit 0). Orchestrator "
                                   "(run --connect) and hosts (host --connect) all join it. With "
                                   "--certs it listens on tls/ endpoints only and admits only "
                                   "clients with a certificate of the same CA (mutual TLS).",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--listen", default=None,
                   help="endpoint to listen on, replacing the configuration's (whose default is "
                        "tcp/127.0.0.1:7447), e.g. tcp/192.168.1.10:7447")
    r.add_argument("-c", "--config", default=None, metavar="FILE",
                   help="Zenoh router configuration (default broker_config/standalone_router.json5)")
    r.add_argument("--credentials", default=None, metavar="FILE",
                   help="admit only the users of this file (user:password lines, readable only by "
                        "you: chmod 600); also FORMATION_COSIM_ZENOH_CREDENTIALS, or one user from "
                        "FORMATION_COSIM_ZENOH_USER / _PASSWORD")
    tls_options.add_arguments(r, "router")


def run(args: argparse.Namespace) -> int:
    import logging
    import os
    import signal
    import threading

    from agent import credentials

    from ..errors import ScenarioError
    from ..hosts import router_runtime
    from ..router import Router

    router_runtime(32)  # the links of a host cut off expire together (orchestrator.hosts)

    log = logging.getLogger("orchestrator.router")
    if args.credentials is not None:
        try:
            os.environ[credentials.ENV_FILE] = str(credentials.check_private(args.credentials))
        except credentials.CredentialsError as exc:
            raise ScenarioError([("--credentials", None, str(exc))], "command line") from None
    tls_options.use(args, default_name="router")   # checked, then in os.environ for the Router
    stop = threading.Event()
    got: list[int] = []

    def on_signal(signum, frame) -> None:
        got.append(signum)
        stop.set()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        with Router(args.config, args.listen) as router:
            auth = (f"user/password authentication on (users of {router.auth})" if router.auth
                    else "no authentication")
            if router.tls is not None:
                auth += (f"; TLS with client certificates of the CA {router.tls.ca} (as "
                         f"{router.tls.name}: {router.tls.cert})")
            log.info(f"Zenoh router listening on {', '.join(router.endpoints)}; {auth}; "
                     f"SIGINT or SIGTERM stops it")
            while not stop.wait(0.5):
                pass
            log.info(f"router stopped ({'SIGINT' if got[0] == signal.SIGINT else 'SIGTERM'})")
        return 0
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
