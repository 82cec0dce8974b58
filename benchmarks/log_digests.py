"""Content digests of run logs: the proof that a refactor left every record as it was.

A log's content digest is the SHA-256 of every message in file order: its topic, log time,
publish time and payload bytes (chunking, compression and metadata are left out). This script
runs a matrix of short runs (rules x seeds x transports x networks x release orders) and writes
``{name: digest}`` as JSON, so that two trees can be compared side by side:

    python benchmarks/log_digests.py --out /tmp/after.json
    python benchmarks/log_digests.py --compare /tmp/before.json /tmp/after.json

The stored references of the test suite (tests/golden_digests.json) are a small part of this
matrix, made by ``tests/test_golden.py``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path

from orchestrator.log.digest import content_digest  # the one definition, re-exported here

#: The rough network of the matrix: delays that reorder, losses, a re-send after the timeout.
ROUGH = {"delay": {"dist": "uniform", "low": 2e-4, "high": 2e-3}, "loss": 0.1, "retries": 1}

def small_scenario():
    """A scenario of our own: the paper's plant and gains on a path of 4 agents, seed 0."""
    from orchestrator.scenario import load_scenario, scenario_from_dict

    d = load_scenario(None).to_dict()
    d["name"] = "path4"
    d["graph"] = {"n": 4, "edges": [[1, 2], [2, 3], [3, 4]]}
    d["initial"] = {"seed": 0}
    return scenario_from_dict(d)


def scenario(name: str, seed: int, horizon: float, network: bool):
    from orchestrator.scenario import load_scenario

    sc = small_scenario() if name == "path4" else load_scenario(None)
    sc = sc.with_overrides(seed=seed, horizon=horizon)
    return sc.with_network(ROUGH) if network else sc


def digest_of_run(name: str, rule: str, seed: int, horizon: float, network: bool,
                  transport: str, sequential: bool, out_dir: Path) -> str:
    """Run one cell and return its log's content digest (the log is removed)."""
    from orchestrator.design import design
    from orchestrator.errors import RunError
    from orchestrator.simulation import RunOptions, make_swarm, run

    sc = scenario(name, seed, horizon, network)
    path = out_dir / f"{name}_{rule}_{seed}_{network}_{transport}_{sequential}.mcap"
    try:
        run(sc, design(sc), rule, make_swarm(transport, sc.n_agents, run_id="d1e57000"),
            RunOptions(path=path, progress=False, sequential=sequential))
    except RunError:
        pass  # a failed run's log is content too
    digest = content_digest(path)
    path.unlink()
    return digest


def cell_name(name, rule, seed, horizon, network, transport, sequential) -> str:
    return (f"{name}/{rule}/seed{seed}/{horizon:g}s/{'rough' if network else 'ideal'}/"
            f"{transport}/{'sequential' if sequential else 'parallel'}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="write the digests here (JSON)")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"),
                    help="compare two digest files; exit 1 if any cell differs")
    ap.add_argument("--seeds", default="0-4", help="seeds, e.g. 0-4 (default) or 0")
    ap.add_argument("--rules", default="st,et,st-local,predict")
    ap.add_argument("--transports", default="inprocess,zenoh")
    ap.add_argument("--horizon", type=float, default=0.2, help="virtual seconds in-process (default 0.2)")
    ap.add_argument("--zenoh-horizon", type=float, default=0.05, help="virtual seconds over Zenoh (default 0.05)")
    args = ap.parse_args(argv)
    if args.compare:
        a, b = (json.loads(Path(p).read_text()) for p in args.compare)
        same = [k for k in a if k in b and a[k] == b[k]]
        diff = [k for k in a if k in b and a[k] != b[k]]
        missing = sorted(set(a) ^ set(b))
        for k in diff:
            print(f"DIFFERS  {k}")
        for k in missing:
            print(f"MISSING  {k}")
        print(f"{len(same)} identical, {len(diff)} different, {len(missing)} in one file only")
        return 1 if diff or missing else 0
    lo, _, hi = args.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cells = list(itertools.product(args.transports.split(","), args.rules.split(","), seeds,
                                       (False, True), (False, True)))
        for k, (transport, rule, seed, network, sequential) in enumerate(cells, 1):
            horizon = args.zenoh_horizon if transport == "zenoh" else args.horizon
            key = cell_name("paper", rule, seed, horizon, network, transport, sequential)
            out[key] = digest_of_run("paper", rule, seed, horizon, network, transport, sequential, Path(tmp))
            print(f"[{k}/{len(cells)}] {key} {out[key][:16]}", file=sys.stderr, flush=True)
    text = json.dumps(out, indent=1, sort_keys=True)
    if args.out:
        Path(args.out).write_text(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
