"""What the self-triggered scheme's equations alone cost in Python and numpy: the engine's floor.

A bare loop of the paper's ST scheme on the ideal network, with nothing but the arithmetic an
event needs, made by the same numpy calls as the agents' (`agent.dynamics.Propagator`, the norms
and products of `agent.triggering`): no kernel, no commands or wire, no records, no log. It checks
that it finds the very event instants and conditions of the project's in-process run (the floats
are the same, so the instants are), then prints both rates side by side:

    python benchmarks/equations_floor.py                  # paper, seed 0, 0.3 s, medians of 3
    python benchmarks/equations_floor.py --horizon 1.5 --repeat 5

Its events per second bound any engine built on these numpy calls from above: the per-event
cost of the calls that fix the log's float bits (BLAS products with fused multiply-adds, in the
kernel's own summation order, which plain-Python arithmetic does not reproduce).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def floor_run(scenario, design) -> tuple[list[tuple[int, int, str]], float]:
    """The events (t_ns, agent, condition) of ST on ``scenario`` from the bare equations, and the
    CPU seconds of the loop."""
    from agent import triggering as trg
    from agent.dynamics import Propagator
    from agent.formation import Formation
    from orchestrator.simulation import build_configs

    cfgs = build_configs(scenario, design, "st", "floor")
    N = len(cfgs)
    c0 = cfgs[0]
    n, m = c0.n, c0.B.shape[1]
    prop = Propagator(c0.A, c0.B, c0.C, c0.G, cache_size=16384)
    form = Formation.shared(c0.formation, N)
    h = form.h
    C, K, alpha, kappa = c0.C, c0.K, c0.alpha, c0.kappa
    norms = trg.StNorms(c0.norm_A, c0.norm_AGC, c0.norm_aBBP, c0.norm_G)
    mu_e, mu_E, cap = c0.mu_e, c0.mu_E, c0.horizon_ns + 1
    nbrs = {c.agent_id: tuple(c.neighbours) for c in cfgs}
    norm = trg.norm
    # per agent: t0, s0 (stacked [x~; u_c; E] at t0), p_held
    t0 = {}
    s0 = {}
    p_held = {}
    for c in cfgs:
        xt = c.x0 - h(c.agent_id, 0)
        E = c.x0 - c.xhat0
        t0[c.agent_id] = 0
        s0[c.agent_id] = prop.stack(xt, E, np.zeros(m))
        p_held[c.agent_id] = np.zeros(n)
    nxt = {i: 0 for i in t0}
    cond = {i: "init" for i in t0}
    events: list[tuple[int, int, str]] = []
    c_start = time.process_time()
    while True:
        t = min(nxt.values())
        if t > c0.horizon_ns:
            break
        firing = sorted(i for i, v in nxt.items() if v == t)
        state = {}      # agent -> (x~, E) at t, from its segment before t: the firing and theirs
        for i in firing:
            for j in (i, *(j for j, _ in nbrs[i])):
                if j not in state:
                    s = prop.transition(t - t0[j]).dot(s0[j]) if t != t0[j] else s0[j]
                    state[j] = (s[:n], s[n + m:])
        fresh = {}
        for i in firing:
            xt, E = state[i]
            hi = h(i, t)
            z_i = ((xt + hi) - E) - hi
            p = np.zeros(n)
            for j, w in nbrs[i]:
                xtj, Ej = state[j]
                hj = h(j, t)
                z_j = np.array(((xtj + hj) - Ej).tolist()) - hj
                p += w * (z_j - z_i)
            fresh[i] = (p, C.dot(E))
        for i in firing:   # every firing agent resamples before any schedules (two phases)
            p, eps = fresh[i]
            xt, E = state[i]
            s0[i] = prop.stack(xt, E, alpha * K.dot(p))
            t0[i] = t
        for i in firing:
            p, eps = fresh[i]
            n_p, n_eps = norm(p), norm(eps)
            limit = kappa * n_p
            total = norms.norm_A * n_p
            for j, w in nbrs[i]:
                p_j = fresh[j][0] if j in fresh else p_held[j]
                eps_j = C.dot(state[j][1])
                pj = trg._clamp(p_j, limit, norm(p_j))
                total += w * (norms.norm_aBBP * norm(p - pj) + norms.norm_G * norm(eps - eps_j))
            T1 = trg.st_T1(n_p, total, mu_e, norms.norm_A)
            T2 = trg.st_T2(n_p, n_eps, mu_e, mu_E, norms.norm_AGC)
            sch = trg.st_schedule(T1, T2)
            events.append((t, i, cond[i]))
            nxt[i] = t + trg.seconds_to_step_ns(sch.dt, cap)
            cond[i] = sch.condition
        for i in firing:
            p_held[i] = fresh[i][0]
    return events, time.process_time() - c_start


def project_run(scenario, design) -> tuple[list[tuple[int, int, str]], float]:
    """The events (t_ns, agent, condition) of the project's in-process ST run, and its CPU
    seconds from the agents being ready to the end (as ``bench`` counts)."""
    from orchestrator import log as logread
    from orchestrator import simulation

    marks: dict[str, float] = {}

    def on_start(swarm) -> None:
        marks["cpu0"] = time.process_time()
        close = swarm.close

        def timed_close() -> None:
            marks.setdefault("cpu1", time.process_time())
            close()
        swarm.close = timed_close

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "st.mcap"
        simulation.run(scenario, design, "st", simulation.make_swarm("inprocess", scenario.n_agents),
                       simulation.RunOptions(path=path, progress=False, on_start=on_start))
        events = sorted((r["t_ns"], r["agent"], r["condition"])
                        for tp, _, r in logread.iter_records(path) if tp.endswith("/event"))
    return events, marks["cpu1"] - marks["cpu0"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizon", type=float, default=0.3, help="virtual seconds (default 0.3)")
    ap.add_argument("--seed", type=int, default=0, help="the paper scenario's seed (default 0)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, alternating (default 3)")
    a = ap.parse_args(argv)
    from orchestrator.design import design as make_design
    from orchestrator.scenario import load_scenario

    sc = load_scenario("paper", horizon=a.horizon, seed=a.seed)
    dz = make_design(sc)
    bare, full = [], []
    for k in range(a.repeat):
        ev_f, cpu_f = floor_run(sc, dz)
        ev_p, cpu_p = project_run(sc, dz)
        if sorted(ev_f) != ev_p:
            diff = next(((x, y) for x, y in zip(sorted(ev_f), ev_p) if x != y), None)
            print(f"the bare loop's events differ from the run's: {len(ev_f)} against {len(ev_p)};"
                  f" first difference {diff}", file=sys.stderr)
            return 1
        bare.append(len(ev_f) / cpu_f)
        full.append(len(ev_p) / cpu_p)
        print(f"  repeat {k + 1}: {len(ev_f)} events (identical instants and conditions); "
              f"bare {bare[-1]:,.0f}/CPU s, project {full[-1]:,.0f}/CPU s", file=sys.stderr)
    b, f = statistics.median(bare), statistics.median(full)
    print(f"paper ST seed {a.seed}, {a.horizon} s, {len(ev_p)} events, medians of {a.repeat}:")
    print(f"  bare equations (numpy, no engine): {b:8,.0f} events per CPU s, {1e6 / b:6.1f} us/event")
    print(f"  project in-process run:            {f:8,.0f} events per CPU s, {1e6 / f:6.1f} us/event")
    print(f"  engine overhead beyond the equations: {1e6 / f - 1e6 / b:.1f} us/event; "
          f"project/bare {f / b:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
