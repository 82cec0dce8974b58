"""`run`: run a scenario (default: the paper's, rules et and st) and write one MCAP per rule."""

from __future__ import annotations

import argparse
import json

from ..errors import ScenarioError
from . import tls_options

EXAMPLES = """examples:
  python -m orchestrator run                         # paper scenario, ST and ET, over Zenoh
  python -m orchestrator run --rule st --transport inprocess --horizon 0.5
  python -m orchestrator run my_scenario.toml --seed 3 --out logs/
  python -m orchestrator run --overwrite             # run again, replacing logs/paper_*_seed0.mcap
  python -m orchestrator run --monitor-period 5e-5 --rule et
  python -m orchestrator run --rule st-local --transport inprocess   # parameters: [rule] table
  python -m orchestrator run --rule st --transport inprocess --delay 1e-3 --loss 0.05
  python -m orchestrator run --rule et --transport inprocess --bandwidth 31250   # a 250 kbit/s radio
  python -m orchestrator run --rule st --launch none --listen tcp/0.0.0.0:7447 --run-id demo1
      # then on each host: python -m agent --connect tcp/<this host>:7447 --run demo1 --id I
      # or a host's agents at once: python -m orchestrator host --connect tcp/<this host>:7447 --run demo1 --agents 1-4
  python -m orchestrator run --rule st --launch none --listen tcp/192.168.1.10:7447 --run-id demo1 --credentials ~/.fcs-users
  python -m orchestrator run --rule st --launch none --connect tls/192.168.1.10:7447 --certs pki --run-id demo1
      # TLS with client certificates (python -m orchestrator certs pki --names router,host1,orchestrator
      # --hosts 192.168.1.10; this run presents pki/orchestrator.pem); hosts: host ... --certs pki --cert-name host1
  python -m orchestrator run --rule st --transport inprocess --live --live-wait 120 --pace 0.1
      # then in Foxglove or Lichtblick: Open connection, Foxglove WebSocket, ws://127.0.0.1:8765
"""


def add_parser(sub) -> None:
    r = sub.add_parser("run", help="run a scenario (default: the paper's, both strategies)",
                       description="Run a scenario and write one MCAP log per rule.",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("scenario", nargs="?", default=None,
                   help="scenario TOML file or built-in name (default: paper)")
    r.add_argument("--rule", "--strategy", default=None, dest="rule",
                   help="triggering rule: st, et, st-local, any registered rule, or both (et, then "
                        "st); default: the scenario's [run] rule (paper: both). --strategy is an alias")
    r.add_argument("--seed", type=int, default=None, help="seed of the initial states")
    r.add_argument("--horizon", type=float, default=None, help="virtual seconds to simulate")
    r.add_argument("--transport", choices=("zenoh", "inprocess"), default="zenoh",
                   help="agent processes over Zenoh (default) or in-process direct calls")
    r.add_argument("--out", default="logs", help="directory of the MCAP logs (default: logs)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace logs of an earlier run with the same scenario name, rule and "
                        "seed (default: refuse, exit 2, naming the file)")
    r.add_argument("--sequential", action="store_true",
                   help="grant self-triggered instants one at a time, in time order (default: "
                        "conservative parallel rounds of agents whose events cannot affect one "
                        "another; the same log, fewer hand-offs)")
    r.add_argument("--monitor-period", type=float, default=None, dest="monitor_period",
                   help="ET monitoring period in s (default 1e-4)")
    net = r.add_argument_group("network between the agents (the scenario's [network] table, "
                               "docs/network.md; these replace its keys)")
    net.add_argument("--delay", type=float, default=None,
                     help="constant delay of every message, s (e.g. 1e-3)")
    net.add_argument("--loss", type=float, default=None,
                     help="probability that a message is lost (e.g. 0.05)")
    net.add_argument("--bandwidth", type=float, default=None,
                     help="bytes/s of every link, one message at a time (e.g. 31250: 250 kbit/s)")
    r.add_argument("--connect", default=None,
                   help="Zenoh router endpoint to use instead of the embedded one, e.g. tcp/127.0.0.1:7447")
    r.add_argument("--listen", default=None,
                   help="endpoint of the embedded router (default: a free port of 127.0.0.1), e.g. "
                        "tcp/0.0.0.0:7447 for agents on other hosts")
    r.add_argument("--launch", choices=("fork", "exec", "none"), default="fork",
                   help="how agent processes start: forks of a preloaded launcher (default, fast), "
                        "fresh interpreters, or none: start them yourself with the printed command")
    r.add_argument("--credentials", default=None, metavar="FILE",
                   help="Zenoh user/password authentication: a file of user:password lines only you "
                        "can read (chmod 600). With --listen the embedded router admits only its "
                        "users; with --connect this run logs in with its one line. Agents it starts "
                        "get it too. Also FORMATION_COSIM_ZENOH_CREDENTIALS, or "
                        "FORMATION_COSIM_ZENOH_USER / _PASSWORD")
    tls_options.add_arguments(r, "orchestrator")
    r.add_argument("--run-id", default=None, dest="run_id",
                   help="run id (default: 8 random hex digits); agents started by hand need it. "
                        "It is in every payload: ids of another length change message sizes")
    r.add_argument("--start-timeout", type=float, default=None, dest="start_timeout",
                   help="seconds to wait for the agents to come up (default 60; 600 with --launch none)")
    r.add_argument("--timeout", type=float, default=10.0,
                   help="seconds an agent may take to answer a command (default 10)")
    r.add_argument("--ignore-memory", action="store_true", dest="ignore_memory",
                   help="run even when the estimate of the memory the agents need (N and the "
                        "transport, orchestrator/capacity.py) exceeds the available memory "
                        "(default: refuse, exit 2, with the estimate)")
    r.add_argument("--json", action="store_true", help="print the results as JSON")
    r.add_argument("--no-progress", action="store_true",
                   help="no progress (default: a bar on a terminal, else a line per 10%% of the "
                        "virtual time, on stderr)")
    lv = r.add_argument_group("live view (README, \"Live view\")")
    lv.add_argument("--live", nargs="?", const="8765", default=None, metavar="PORT",
                    help="serve the run live to Foxglove or Lichtblick over WebSocket (subprotocol "
                         "foxglove.sdk.v1) on 127.0.0.1:PORT, 0-65535 (default 8765; 0: a free port, "
                         "printed): Open connection, Foxglove WebSocket, ws://127.0.0.1:PORT. Give it "
                         "after the scenario. Needs the extra: pip install 'formation-cosim[live]'")
    lv.add_argument("--live-wait", nargs="?", const=str(LIVE_WAIT_S), default=None,
                    metavar="SECONDS", dest="live_wait",
                    help=f"start the run when a viewer subscribes, waiting at most SECONDS (default "
                         f"{LIVE_WAIT_S:g}); on timeout say so and run without one. Implies --live "
                         f"(port 8765 unless given). Give it after the scenario")
    lv.add_argument("--pace", default=None, metavar="X",
                    help="at most X virtual seconds per wall second (e.g. 0.1: the paper's 1.5 s "
                         "take 15 s or more), so that a viewer can follow; the log is the same at "
                         "any pace")


#: Wall seconds ``--live-wait`` waits for a viewer when given without a number.
LIVE_WAIT_S = 60.0


def live_options(args: argparse.Namespace) -> dict:
    """``live``, ``live_wait`` and ``pace`` of `RunOptions` from ``--live``, ``--live-wait`` and
    ``--pace``; a bad value is bad input (`ScenarioError`, exit 2) naming the option and its range."""
    import math

    from ..errors import LiveError
    from ..live import PORT_EXPECTED, check_port

    bad, out = [], {"live": None, "live_wait": None, "pace": None}
    live, wait, pace = (getattr(args, k, None) for k in ("live", "live_wait", "pace"))
    if live is None and wait is not None:
        live = "8765"
    if live is not None:
        try:
            out["live"] = check_port(live)
        except LiveError:
            bad.append(("--live", live, PORT_EXPECTED))
    for opt, key, text, what in (("--live-wait", "live_wait", wait, "wall seconds"),
                                 ("--pace", "pace", pace, "virtual seconds per wall second")):
        if text is None:
            continue
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        if not (math.isfinite(x) and x > 0):
            bad.append((opt, text, f"expected {what}, a number > 0"))
        out[key] = x
    if bad:
        raise ScenarioError(bad, "command line")
    return out


def _rules(arg: str | None, scenario) -> list[str]:
    r = arg or scenario.rule
    return ["et", "st"] if r == "both" else [r]


#: The scenario field each option replaces: a problem there is the option's.
OPTION_FIELDS = {"seed": ("initial.seed", "--seed"), "horizon": ("run.horizon", "--horizon"),
                 "monitor_period": ("run.monitor_period", "--monitor-period"),
                 "rule": ("run.rule", "--rule")}


def load_with_options(source: str | None, overrides: dict):
    """`load_scenario` with the options' values; a problem with a value given as an option is
    reported under the option's name (``--monitor-period = -0.0001: ...``)."""
    from ..scenario import load_scenario

    try:
        return load_scenario(source, **overrides)
    except ScenarioError as exc:
        named = {OPTION_FIELDS[k][0]: OPTION_FIELDS[k][1] for k in overrides}
        problems = [(named.get(f, f), v, e) for f, v, e in exc.problems]
        source_ = "command line" if all(f in named for f, _, _ in exc.problems) else exc.source
        raise ScenarioError(problems, source_) from None


NETWORK_OPTIONS = ("delay", "loss", "bandwidth")


def with_network_options(sc, args: argparse.Namespace):
    """The scenario with ``--delay``, ``--loss``, ``--bandwidth`` set in its [network] table; a
    bad value is reported under its option's name."""
    given = {k: getattr(args, k) for k in NETWORK_OPTIONS if getattr(args, k, None) is not None}
    if not given:
        return sc
    table = {**(sc.network.to_dict() if sc.network is not None else {}), **given}
    try:
        return sc.with_network(table)
    except ScenarioError as exc:
        named = {f"network.{k}": f"--{k}" for k in given}
        problems = [(named.get(f, f), v, e) for f, v, e in exc.problems]
        raise ScenarioError(problems, "command line") from None


def _use_credentials(path: str | None, client: bool) -> None:
    """``--credentials FILE`` for this process and the agents it starts (by the environment, never
    a command line); a problem with it, or with the environment's, is bad input (exit 2).
    ``client``: a session of this run logs in (``--connect``, or agents it starts), so the file
    must hold one user:password line; an embedded router alone takes any number."""
    import os

    from agent import credentials

    try:
        if path is not None:
            os.environ[credentials.ENV_FILE] = str(credentials.check_private(path))
        if client:
            credentials.from_env()
        elif os.environ.get(credentials.ENV_FILE):
            credentials.read_dictionary(os.environ[credentials.ENV_FILE])
        else:
            credentials.from_env()
    except credentials.CredentialsError as exc:
        opt = "--credentials" if path is not None else "credentials"
        raise ScenarioError([(opt, None, str(exc))], "command line") from None


def _use_certs(args: argparse.Namespace) -> None:
    """``--certs DIR --cert-name NAME`` (default orchestrator) for this process and the agents it
    starts (by the environment): checked, bad input (exit 2) otherwise; with them, the run's
    links are TLS: ``--listen`` or ``--connect`` a ``tls/`` endpoint."""
    ident = tls_options.use(args, default_name="orchestrator")
    where = [("--connect", getattr(args, "connect", None)), ("--listen", getattr(args, "listen", None))]
    tls_options.check_endpoints(ident, where)
    if ident is not None and all(ep is None for _, ep in where):
        raise ScenarioError([("--certs", None, "expected --listen tls/ADDR:PORT or --connect "
                              "tls/ADDR:PORT with it: a run on this host alone has no TLS link")],
                            "command line")


def run(args: argparse.Namespace) -> int:
    from agent.rules import RuleError, get_rule

    from .. import report, simulation
    from ..design import design, require_runnable
    from ..outpaths import output_dir, refuse_existing

    live = live_options(args)
    bad = [(opt, v, "expected a number of seconds > 0") for opt, v in
           (("--timeout", args.timeout), ("--start-timeout", args.start_timeout))
           if v is not None and not (v > 0 and v < float("inf"))]
    if bad:
        raise ScenarioError(bad, "command line")
    if args.transport == "zenoh":
        _use_credentials(getattr(args, "credentials", None),
                         client=args.connect is not None or args.launch != "none")
        _use_certs(args)
    out = output_dir(args.out, "--out", "the MCAP logs")
    overrides = {k: getattr(args, k) for k in ("seed", "horizon", "monitor_period", "rule")
                 if getattr(args, k) is not None}
    sc = with_network_options(load_with_options(args.scenario, overrides), args)
    rules = _rules(args.rule, sc)
    for r in rules:
        try:
            get_rule(r)  # checked by the scenario already; a plugin may have gone since
        except RuleError as exc:
            raise ScenarioError([("--rule", r, str(exc))], "--rule") from None
    if args.launch == "none" and len(rules) > 1:
        raise ScenarioError([("--rule", "both", "one rule with --launch none (the agents "
                              "you start serve one run)")], "command line")
    # every log of the run checked before the first rule runs (a scenario file of another
    # name = "paper" would otherwise replace the paper's logs)
    refuse_existing([simulation.log_path(out, sc, r) for r in rules], args.overwrite,
                    elsewhere="--out DIR for another directory")
    start_timeout = args.start_timeout or (600.0 if args.launch == "none" else 60.0)
    if args.transport == "zenoh" and args.launch == "none" and args.connect is None:
        from ..hosts import router_runtime

        router_runtime(sc.n_agents + 4)  # its embedded router serves other hosts
    dz = design(sc)
    require_runnable(dz)
    if not getattr(args, "ignore_memory", False):
        from ..capacity import check_memory

        check_memory(sc.n_agents, args.transport, args.launch)
    zopts = simulation.ZenohOptions(connect=args.connect, listen=args.listen, launcher=args.launch,
                                    timeout=args.timeout, start_timeout=start_timeout)
    opts = simulation.RunOptions(out_dir=args.out, progress=False if args.no_progress else None,
                                 sequential=args.sequential, **live)
    results = []
    for r in rules:
        swarm = simulation.make_swarm(args.transport, sc.n_agents, args.run_id, zopts)
        res = simulation.run(sc, dz, r, swarm, opts)
        results.append(res)
        if not args.json:
            print(report.run_summary(res), flush=True)
            print(flush=True)
        import sys

        from ..inter_event import warning

        w = warning(res.tallies, dz.to_dict())
        if w is not None:
            print(f"run {r}: {w}", file=sys.stderr)
        if res.diverged is not None:
            why = f"\n  why: {res.diverged['why']}" if res.diverged.get("why") else ""
            print(f"run {r}: the formation diverged at t = {res.diverged['t']:.6g} s; the run "
                  f"stopped there (log {res.path}){why}", file=sys.stderr)
        if res.zeno is not None:
            z = res.zeno
            print(f"run {r}: Zeno behaviour: agent {z['agent']} fired {z['events']} events within "
                  f"{z['span_s']:.3g} s up to t = {z['t']:.9g} s: {z['reason']}; the run stopped "
                  f"there (log {res.path}); [rule] min_interval regularises it", file=sys.stderr)
    by = {r.rule: r for r in results}
    if args.json:
        print(json.dumps({r.rule: {**r.tallies, "log": str(r.path), "wall_time_s": r.wall_time_s,
                                   "transport": r.transport,
                                   "network": report.network_of_log(r.path)} for r in results},
                         indent=2))
    elif "et" in by and "st" in by:
        from ..compare import compare_tallies

        c = compare_tallies(by["et"].tallies, by["st"].tallies,
                            logs=(str(by["et"].path), str(by["st"].path)))
        for entry, res in zip(c["runs"], (by["et"], by["st"])):
            entry["network"] = report.network_of_log(res.path)
        print(report.compare_table(c))
    return 1 if any(r.diverged is not None or r.zeno is not None for r in results) else 0
