"""`host`: start this host's agents of a run whose orchestrator (or router) is elsewhere."""

from __future__ import annotations

import argparse

from . import tls_options

EXAMPLES = """examples:
  python -m orchestrator host --connect tcp/192.168.1.10:7447 --run demo1 --agents 3,4,7
  python -m orchestrator host --connect tcp/192.168.1.10:7447 --run demo1 --agents 1-4 --credentials ~/.fcs-users
      # the orchestrator's side: python -m orchestrator run --launch none --listen tcp/192.168.1.10:7447 --run-id demo1
  python -m orchestrator host --connect tls/192.168.1.10:7447 --certs pki --cert-name host1 --run demo1 --agents 1-4
      # TLS with client certificates: pki/ca.pem, pki/host1.pem, pki/host1-key.pem (python -m orchestrator certs)
"""


def add_parser(sub) -> None:
    h = sub.add_parser("host", help="start this host's agents of a run (agents on several hosts)",
                       description="Connect to the run's Zenoh router, start the given agents of "
                                   "the run on this host, each its own process (forks of a "
                                   "preloaded launcher), and stay until they have all exited. "
                                   "SIGINT and SIGTERM stop them. Exit 0 when every agent left on "
                                   "the orchestrator's Stop, 1 when one did not, 2 bad input, "
                                   "130/143 interrupted.",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    h.add_argument("--connect", required=True,
                   help="Zenoh endpoint of the run's router (the orchestrator's --listen, or a "
                        "standalone router), e.g. tcp/192.168.1.10:7447")
    h.add_argument("--run", required=True, help="run id (the orchestrator's --run-id, or the one it prints)")
    h.add_argument("--agents", required=True, help="agent ids this host runs, e.g. 3,4,7 or 1-4,7")
    h.add_argument("--timeout", type=float, default=7.0,
                   help="seconds an agent waits for a neighbour before failing its event (default 7: "
                        "0.7 x the orchestrator's --timeout, as the agents it starts itself)")
    h.add_argument("--start-timeout", type=float, default=60.0, dest="start_timeout",
                   help="seconds to wait for the router to listen, and for the launcher (default 60)")
    h.add_argument("--credentials", default=None, metavar="FILE",
                   help="Zenoh user and password, one line user:password in a file only you can "
                        "read (chmod 600); or set FORMATION_COSIM_ZENOH_USER and "
                        "FORMATION_COSIM_ZENOH_PASSWORD. Never on the command line")
    tls_options.add_arguments(h, None)
    h.add_argument("--name", default=None, help="this host's name in messages (default: hostname-pid)")


def run(args: argparse.Namespace) -> int:
    import os
    import signal
    import threading

    from agent import credentials

    from .. import hosts
    from ..errors import ScenarioError

    agents = hosts.parse_agents(args.agents)
    hosts.check_run_id(args.run)
    hosts.check_endpoint(args.connect)
    bad = [(opt, v, "expected a number of seconds > 0") for opt, v in
           (("--timeout", args.timeout), ("--start-timeout", args.start_timeout))
           if not (v > 0 and v < float("inf"))]
    if bad:
        raise ScenarioError(bad, "command line")
    if args.name is not None and (not args.name or hosts._NAME_SAFE.search(args.name)):
        raise ScenarioError([("--name", args.name, "expected letters, digits, '.', '_', '-'")],
                            "command line")
    env = dict(os.environ)
    try:
        if args.credentials is not None:
            env[credentials.ENV_FILE] = str(credentials.check_private(args.credentials))
        credentials.from_env(env)   # one line user:password, or both variables
    except credentials.CredentialsError as exc:
        opt = "--credentials" if args.credentials is not None else (
            credentials.ENV_FILE if env.get(credentials.ENV_FILE) else credentials.ENV_USER)
        raise ScenarioError([(opt, None, str(exc))], "command line") from None
    # the certificates' paths reach this command's session and its agents by ``env``
    ident = tls_options.use(args, env)
    tls_options.check_endpoints(ident, [("--connect", args.connect)])
    host = hosts.Host(args.connect, args.run, agents, timeout=args.timeout,
                      start_timeout=args.start_timeout, name=args.name, env=env)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: host.request_stop(signum))
    try:
        return host.serve()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
