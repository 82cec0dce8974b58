"""`sweep`: several rules (and seeds, parameter values) on one scenario, one table of the costs."""

from __future__ import annotations

import argparse
import sys

EXAMPLES = """examples:
  python -m orchestrator sweep --rules st,st-local,et --seeds 0-4 --jobs 0
  python -m orchestrator sweep --rules st,st-local --seeds 0 --horizon 0.5 -o sweep.png
  python -m orchestrator sweep --rules st,st-local --param kappa=2,3 --param mu_e=0.3,0.45 --json
  python -m orchestrator sweep --rules st-local --param rule.scan_step=1e-6,2e-6,4e-6 --horizon 0.1
  python -m orchestrator sweep --rules st,et --seeds 0-4 --overwrite   # replace the logs of last time
  python -m orchestrator sweep --rules st,st-local,et --param network.delay=0,1e-4,1e-3,5e-3 \
      --param network.loss=0,0.05,0.2 --seeds 0-4 --jobs 0 -o network.png
  python -m orchestrator sweep --rules st,et --seeds 0-4 --jobs 0 --find-boundary network.delay
  python -m orchestrator sweep --rules st --find-boundary network.loss --param network.delay=1e-3,5e-3
  python -m orchestrator sweep --rules st,et --seeds 0-9 --jobs 0 --campaign campaigns/seeds
      # Ctrl-C, then the same command again: only the cells not finished yet run
  python -m orchestrator sweep --rules st,et --seeds 0-19 --jobs 0 --campaign campaigns/seeds
      # ten more seeds: the first ten are skipped
  python -c "from orchestrator import load_sweep; print(load_sweep('campaigns/seeds'))"
  python -m orchestrator sweep --rules st,et --seeds 0-99 --executor tls://10.0.0.1:8786 --certs pki
  python -m orchestrator sweep --rules st,et --seeds 0-9 --executor dask://127.0.0.1:8786

Each combination (parameter values x seed x rule) is one run with its own MCAP log in --out;
logs (and a figure) that exist already are refused unless --overwrite is given.
viol(13) counts the recording-grid samples of /agent_<i>/state with e_norm > mu_e p_norm.
--find-boundary NAME bisects, per rule and seed (and fixed --param values), the value of NAME
where the run stops settling (D within 5 % of D(0) to the horizon, not diverged), to +-5 %.
--campaign DIR keeps the logs (DIR/logs) and a table of the finished cells (DIR/cells.jsonl, a
line written to disk as each cell ends) and runs only the cells DIR lacks: a cell is keyed by a
hash of its resolved scenario, rule, values, seed, transport and the versions that change numbers
(this tool's, numpy's, scipy's, the BLAS kernel), so a changed scenario or version runs anew. A
failed cell does not stop a campaign: it is recorded, the others run, and the sweep exits 1 at
the end naming it (it runs again next time). Without --campaign the first failure stops the sweep.
--executor runs the cells on a Dask cluster started with `dask scheduler` and `dask worker`
(see the README, "Sweeps on a cluster"); the table and the logs' content are those of the local pool.
A rule defined outside `agent`: name its module in $FORMATION_COSIM_RULES (see the README).
"""


def _jobs(text: str) -> int:
    import os

    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text}: expected an integer >= 0 (0: one per CPU)")
    return n or (os.cpu_count() or 1)


def add_parser(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sweep", help="run several rules, seeds and parameter values; one table",
                       description="Run every combination of rules, seeds and parameter values on "
                                   "one scenario (in-process by default) and print messages, events, "
                                   "settling times, final formation error, sampled violations of "
                                   "(13) and wall time per run, with sums per rule.",
                       epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("scenario", nargs="?", default=None,
                   help="scenario TOML file or built-in name (default: paper)")
    s.add_argument("--rules", default="st,st-local,et",
                   help="comma-separated registered rules (default: st,st-local,et)")
    s.add_argument("--seeds", default="0", help="seeds, e.g. 0-4 or 0,3,7 (default: 0)")
    s.add_argument("--param", action="append", default=[], metavar="NAME=V1,V2",
                   help="sweep a scenario parameter (kappa, alpha, beta, gamma, mu_e, mu_E, "
                        "monitor_period, record_period), the network (network.delay, "
                        "network.loss, network.bandwidth (0: none), network.reply_timeout, "
                        "network.retries) or a rule parameter (rule.NAME, e.g. rule.scan_step "
                        "of st-local); repeat for a grid")
    s.add_argument("--horizon", type=float, default=None, help="virtual seconds per run")
    s.add_argument("--transport", choices=("inprocess", "zenoh"), default="inprocess",
                   help="in-process direct calls (default) or agent processes over Zenoh")
    s.add_argument("--out", default=None,
                   help="directory of the MCAP logs (default: logs/sweep; logs/boundary with "
                        "--find-boundary)")
    s.add_argument("-o", "--figure", default=None, metavar="FIG.png",
                   help="write a figure: with --param, final D, settling time and messages "
                        "against each swept value, one line per rule; else messages against "
                        "final formation error per rule")
    s.add_argument("--json", action="store_true", help="print the runs and sums as one JSON object")
    s.add_argument("--jobs", "-j", type=_jobs, default=1, metavar="N",
                   help="in-process runs at once, in forked worker processes (default 1; 0: one per "
                        "CPU); the table and the logs are the same for any N")
    s.add_argument("--overwrite", action="store_true",
                   help="replace logs (and the -o figure) of an earlier sweep (default: refuse, "
                        "exit 2, naming the file, before any run starts)")
    s.add_argument("--campaign", default=None, metavar="DIR",
                   help="keep the logs and a table of finished cells in DIR; run only the cells "
                        "DIR lacks (resume after Ctrl-C or a crash, add seeds or values later); "
                        "a failed cell does not stop the others (exit 1 at the end); read it "
                        "back with orchestrator.load_sweep(DIR)")
    s.add_argument("--no-progress", action="store_true",
                   help="no progress (default: a bar on a terminal, else a line per 10%% of the "
                        "runs, with the runs done, running, failed and skipped and the time left)")
    c = s.add_argument_group("on a cluster", "the runs on a Dask cluster instead of local processes")
    c.add_argument("--executor", default=None, metavar="ADDRESS",
                   help="where the runs go: local (default: the local pool of --jobs processes), "
                        "tls://HOST:PORT (a Dask scheduler over TLS, with --certs) or "
                        "dask://HOST:PORT (plain tcp: the loopback only, unless --insecure); the "
                        "logs come back to --out here")
    c.add_argument("--certs", default=None, metavar="DIR",
                   help="the certificate directory of the cluster (python -m orchestrator certs "
                        "DIR --names scheduler,worker1,worker2,client): this client presents "
                        "DIR/client.pem and accepts only peers signed by DIR/ca.pem")
    c.add_argument("--cert-name", default="client", metavar="NAME",
                   help="this client's certificate in --certs (default: client)")
    c.add_argument("--insecure", action="store_true",
                   help="accept a plain tcp dask:// cluster off the loopback (no encryption, and "
                        "anyone who reaches the scheduler may run code on its workers)")
    b = s.add_argument_group("boundary search", "instead of a grid: where each run stops settling")
    b.add_argument("--find-boundary", default=None, metavar="NAME",
                   help="bisect NAME per rule and seed (and fixed --param values) to where the run "
                        "stops settling or diverges: network.delay, network.loss, "
                        "network.bandwidth, network.burst (mean loss burst, messages; keeps "
                        "--param network.loss), network.outage_duty (of each 100 ms); one line per "
                        "probe on stderr, then the table")
    b.add_argument("--range", default=None, metavar="LO,HI",
                   help="the values searched (default per NAME, e.g. 1e-4,0.1 s for network.delay)")
    b.add_argument("--rel-tol", type=float, default=0.05, metavar="TOL",
                   help="relative precision of the boundary, +- (default 0.05)")
    b.add_argument("--scan", type=int, default=2, metavar="N",
                   help="values probed between LO and HI before bisecting; they reveal a "
                        "non-monotone outcome (default 2)")


def run(args: argparse.Namespace) -> int:
    from .. import sweep
    from ..errors import ScenarioError
    from ..outpaths import output_dir, output_file
    from ..certs import CertError
    from ..sweep.cluster import executor_for

    rules = [r.strip() for r in args.rules.split(",") if r.strip()]
    seeds = sweep.parse_seeds(args.seeds)
    params: dict[str, list] = {}
    for p in args.param:
        name, values = sweep.parse_param(p)
        params[name] = values
    if args.find_boundary is not None:
        if args.campaign is not None:
            raise ScenarioError([("--campaign", args.campaign,
                                  "expected no --campaign with --find-boundary")], "--campaign")
        if args.executor not in (None, "local"):
            raise ScenarioError([("--executor", args.executor, "expected local with "
                                  "--find-boundary (its probes run in the local pool)")], "--executor")
        return _boundary(args, rules, seeds, params)
    if args.campaign is not None and args.out is not None:
        raise ScenarioError([("--out", args.out, "expected no --out with --campaign (the logs go "
                              f"to {args.campaign}/logs)")], "--out")
    try:
        executor = executor_for(args.executor, args.jobs, args.certs, args.cert_name, args.insecure)
    except CertError as exc:  # a missing or foreign certificate is bad input, as a bad flag is
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out = args.out or "logs/sweep"
    output_dir(args.out, "--out", "the MCAP logs")
    if args.figure:  # checked now, not after the runs
        # a campaign's command is run again as it is: its figure is replaced
        output_file(args.figure, "-o", "the figure", overwrite=args.overwrite or args.campaign is not None,
                    example="sweep.png")
    try:
        sw = sweep.run_sweep(args.scenario, rules, seeds, params, horizon=args.horizon,
                             transport=args.transport, out_dir=args.out,
                             progress=False if args.no_progress else None, jobs=args.jobs,
                             overwrite=args.overwrite, campaign=args.campaign, executor=executor)
    except KeyboardInterrupt:
        if args.campaign is not None:
            print(f"campaign {args.campaign}: interrupted; the cells finished are kept, the same "
                  "command runs the others", file=sys.stderr, flush=True)
        raise
    except ScenarioError as exc:  # a bad --horizon is the option's problem
        if args.horizon is not None and any(f == "run.horizon" for f, _, _ in exc.problems):
            raise ScenarioError([("--horizon" if f == "run.horizon" else f, v, e)
                                 for f, v, e in exc.problems], exc.source) from None
        raise
    if args.json:
        print(sweep.to_json_text(sw))
    else:
        print(sweep.format_table(sw))
    sys.stdout.flush()
    if args.figure:
        path = sweep.figure(sw, args.figure)
        print(f"figure: {path}", file=sys.stderr)
    if args.campaign is not None:
        return _campaign_end(args.campaign, sw)
    return 0


def _campaign_end(where: str, sw) -> int:
    """The campaign's closing lines on stderr; 1 when a cell failed (each named), else 0."""
    ran = len(sw.rows) - sw.skipped + len(sw.failed)
    print(f"campaign {where}: {len(sw.rows) + len(sw.failed)} cells, {ran} run now, "
          f"{sw.skipped} skipped (finished before), {len(sw.failed)} failed", file=sys.stderr)
    for cell, error in sw.failed:
        print(f"  failed: {cell}: {error}", file=sys.stderr)
    if sw.failed:
        print(f"campaign {where}: the same command runs the failed cells again", file=sys.stderr)
    return 1 if sw.failed else 0


def _boundary(args: argparse.Namespace, rules: list[str], seeds: list[int], params: dict) -> int:
    """``sweep --find-boundary``: the searches (`orchestrator.sweep.boundary`), a line per probe
    on stderr, then the table (or JSON) on stdout."""
    import json
    import time

    from ..errors import ScenarioError
    from ..scenario import load_scenario
    from ..sweep import boundary as bd, boundary_report as bdr

    bd.check_parameter(args.find_boundary)
    if args.figure:
        raise ScenarioError([("-o", args.figure, "expected no figure with --find-boundary")], "-o")
    lo = hi = None
    if args.range is not None:
        try:
            lo, hi = (float(v) for v in args.range.split(","))
        except ValueError:
            raise ScenarioError([("--range", args.range, "expected LO,HI, two numbers")],
                                "--range") from None
    try:
        base = load_scenario(args.scenario, horizon=args.horizon)
    except ScenarioError as exc:  # a bad --horizon is the option's problem
        if args.horizon is not None and any(f == "run.horizon" for f, _, _ in exc.problems):
            raise ScenarioError([("--horizon" if f == "run.horizon" else f, v, e)
                                 for f, v, e in exc.problems], exc.source) from None
        raise

    def show(done, rule, seed, fixed, probe) -> None:
        if not args.no_progress:
            print(bdr.format_probe(rule, seed, fixed, probe, args.find_boundary), file=sys.stderr,
                  flush=True)
            if done is not None:
                print(bdr.format_done(done), file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    bs = bd.find_boundaries(base, rules, seeds, args.find_boundary, lo, hi, params=params,
                            rel_tol=args.rel_tol, scan=args.scan, jobs=args.jobs,
                            out_dir=args.out or "logs/boundary", transport=args.transport,
                            on_probe=show, overwrite=args.overwrite)
    if args.json:
        print(json.dumps(bdr.to_json(bs, base.name, time.perf_counter() - t0), indent=2))
    else:
        print(bdr.format_table(bs))
    return 0
