"""The math of the rule ``predict`` (agent/rules/predict_math.py): the predictions, the error d a
neighbour makes about an agent, the conditions at one instant, and the first instant at which
one of them holds (agent/rules/predict_search.py), against independent computations and against
scans of every nanosecond."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent import triggering as trg
from agent.dynamics import Propagator
from agent.rules.predict_math import Firing, Held, Own, Predictor


# ------------------------------------------------------------------ fixtures and helpers
@pytest.fixture(scope="module")
def cfg(paper):
    """Agent 1 of the paper scenario, as `orchestrator.simulation.build_configs` makes it (built
    here from the scenario and its design alone)."""
    from agent.config import AgentConfig
    from agent.units import to_ns

    sc, d = paper
    return AgentConfig(
        run="run0", agent_id=1, n_agents=sc.n_agents, A=sc.A, B=sc.B, C=sc.C, G=sc.G, K=d.K,
        alpha=float(sc.alpha), kappa=float(sc.kappa), mu_e=float(d.mu_e), mu_E=float(d.mu_E),
        norm_A=float(d.norm_A), norm_AGC=float(d.norm_AGC), norm_aBBP=float(d.norm_aBBP),
        norm_G=float(d.norm_G), neighbours=tuple((int(j), float(w)) for j, w in sc.graph.neighbours(1)),
        formation=tuple(sc.formation.h), x0=sc.x0[0], xhat0=sc.xhat0[0], rule="st",
        reading_14=sc.reading_14, horizon_ns=to_ns(sc.horizon), monitor_ns=to_ns(sc.monitor_period),
        record_ns=to_ns(sc.record_period), rule_params={})


@pytest.fixture(scope="module")
def prop(cfg):
    return Propagator(cfg.A, cfg.B, cfg.C, cfg.G, cache_size=16384)


def _pred(cfg, prop, c=0.05, delta_0=1e-4, max_silence_ns=0, relative=False, **over) -> Predictor:
    return Predictor(dataclasses.replace(cfg, **over) if over else cfg, c=c, delta_0=delta_0,
                     max_silence_ns=max_silence_ns, relative=relative, prop=prop)


def _own_at_event(pred: Predictor, prop, t0: int, xt, E, nbrs) -> Own:
    """Agent i right after a control event at t0: p_i(t_k) = p~_i(t0), eps_k = eps_i(t0)."""
    tmp = Own(t0, prop.stack(xt, E, np.zeros(3)), np.zeros(3), np.zeros(1))
    p = pred.p_tilde(tmp, nbrs, t0)
    cfg = pred.cfg
    return Own(t0, prop.stack(xt, E, cfg.alpha * cfg.K @ p), p, cfg.C @ E)


def _random_case(rng, pred: Predictor, prop, n_nbrs: int = 3, t0: int = 10_000_000):
    """A snapshot of agent i right after a control event at t0 (p_i(t_k) = p~_i(t0)): neighbours
    near it (some never heard from), its last push at t0 (d = 0 then) or earlier, from the state
    it had then (under the u_c it held then, which the event at t0 changed)."""
    cfg = pred.cfg
    e_scale = 10 ** rng.uniform(-6, -1)
    spread = 10 ** rng.uniform(-3, 0.5)
    xt = rng.normal(0, 5, 3)
    E = rng.normal(0, e_scale, 3)
    if rng.random() < 0.5:
        s_p = t0
    else:                                            # pushed earlier: propagate from then
        s_p = t0 - int(rng.integers(1, 300_000))
        u_old = cfg.alpha * cfg.K @ rng.normal(0, spread, 3)
        pushed = Held(s_p, xt - E, u_old, trg.norm(rng.normal(0, spread, 3)))
        xt, E = prop.propagate(xt, E, u_old, t0 - s_p)
    z = xt - E
    nbrs = []
    for _ in range(n_nbrs):
        if rng.random() < 0.15:
            nbrs.append((float(rng.choice([0.5, 1.0])), None))
            continue
        pj = rng.normal(0, spread, 3)
        nbrs.append((float(rng.choice([0.5, 1.0, 2.0])),
                     Held(t0 - int(rng.integers(0, 2_000_000)), z + rng.normal(0, spread, 3),
                          cfg.alpha * cfg.K @ pj, float(np.linalg.norm(pj)))))
    own = _own_at_event(pred, prop, t0, xt, E, nbrs)
    if s_p == t0:
        pushed = Held(t0, z.copy(), own.s0[3:6].copy(), trg.norm(own.p_held))
    return own, pushed, nbrs


def _powers(P: np.ndarray, count: int) -> np.ndarray:
    out = np.empty((count,) + P.shape)
    out[0] = np.eye(P.shape[0])
    for k in range(1, count):
        out[k] = out[k - 1] @ P
    return out


def _reference_first(pred: Predictor, t: int, own: Own, pushed: Held, nbrs, end: int,
                     tol: float = 1e-9, block: int = 2000) -> tuple[int, Firing | None, int]:
    """The first t' in (t, end] at which `fires` holds, by evaluating every integer ns (powers
    of the exact 1-ns map, plain products, separate states per agent) and asking `fires` at every
    instant where some condition is within ``tol`` of holding, relative to the size of the terms
    it involves (1e3 times the slack of the search), or silence is due.
    Returns (t', what fires, the number of `fires` calls)."""
    n, r = pred.n, pred.n + pred.m
    P1 = pred.prop.transition(1)
    Pk = _powers(P1, block)                               # e^{M k ns}, k = 0..block-1
    Pb = pred.prop.transition(block)
    held = [(w, h) for w, h in nbrs if h is not None]

    def col(h: Held) -> np.ndarray:
        return pred.prop.transition(t + 1 - h.s_ns)[:r, :r] @ np.concatenate((h.z, h.u_c))

    s_own = pred.prop.transition(t + 1 - own.t0_ns) @ own.s0      # states at T + 1
    cols = [col(h) for _, h in held]
    c_push = col(pushed)
    floor = pred.p_floor(nbrs)
    eps_w = own.eps_k if pred.reading_14 == "stale" else 0.0
    T, calls = t, 0
    while T < end:
        S = Pk @ s_own                                    # T + 1 .. T + block
        z = S[:, :n] - S[:, r:]
        n_S, n_E = np.linalg.norm(S, axis=1), np.linalg.norm(S[:, r:], axis=1)
        p = np.zeros_like(z)
        sc_p = np.zeros(block)                            # the size of the terms of each vector
        for (w, _), c in zip(held, cols):
            Yj = Pk[:, :r, :r] @ c
            p += w * (Yj[:, :n] - z)
            sc_p += w * (np.linalg.norm(Yj, axis=1) + n_S)
        Yp = Pk[:, :r, :r] @ c_push
        sc_d = n_S + np.linalg.norm(Yp, axis=1)
        n_d = np.linalg.norm(z - Yp[:, :n], axis=1)
        n_p = np.linalg.norm(p, axis=1)
        if pred.relative:
            thr = pred.c * np.minimum(n_p, floor) + pred.delta_0
            sc_thr = pred.c * np.minimum(sc_p, floor if math.isfinite(floor) else np.inf)
        else:
            thr, sc_thr = pred.c * n_p + pred.delta_0, pred.c * sc_p
        n_e = np.linalg.norm(own.p_held - p, axis=1)
        n_w = np.linalg.norm(S[:, r:] @ pred.C.T - eps_w, axis=1)
        near = ((n_d - thr >= -tol * (sc_d + sc_thr + pred.delta_0))
                | (n_e - pred.mu_e * n_p >= -tol * (sc_p * (1 + pred.mu_e) + trg.norm(own.p_held)))
                | (n_w - pred.mu_E * n_p >= -tol * (n_E * np.linalg.norm(pred.C, 2) + trg.norm(own.eps_k)
                                                       + pred.mu_E * sc_p)))
        ts = T + 1 + np.arange(block)
        due = near | ((pred.max_silence_ns > 0) & (ts - pushed.s_ns >= pred.max_silence_ns))
        for k in np.nonzero(due)[0]:
            tt = T + 1 + int(k)
            if tt > end:
                break
            calls += 1
            f = pred.fires(tt, own, pushed, nbrs)
            if f:
                return tt, f, calls
        s_own = Pb @ s_own
        cols = [Pb[:r, :r] @ c for c in cols]
        c_push = Pb[:r, :r] @ c_push
        T += block
    return end + 1, None, calls


def _brute_first(pred: Predictor, t: int, own: Own, pushed: Held, nbrs, end: int):
    """`fires` at every integer ns of (t, end]."""
    for tt in range(t + 1, end + 1):
        f = pred.fires(tt, own, pushed, nbrs)
        if f:
            return tt, f
    return end + 1, None


def _check_first(pred: Predictor, t: int, own: Own, pushed: Held, nbrs, got) -> None:
    """`fires` holds at the returned instant and not at the one before (if it is after t)."""
    tt, f = got
    assert f and f == pred.fires(tt, own, pushed, nbrs)
    if tt - 1 > t:
        assert not pred.fires(tt - 1, own, pushed, nbrs)


# ------------------------------------------------------------------ predictions and d
def test_without_estimation_error_the_prediction_is_exact(cfg, prop) -> None:
    """E = 0 (x_hat = x) and u_c unchanged since the push: d = 0 and p~ = the true p, at all t."""
    pred = _pred(cfg, prop)
    rng = np.random.default_rng(7)
    zero = np.zeros(3)
    s_p = 3_000_000                                   # agent i's last push
    xt_s, u_i = rng.normal(0, 5, 3), cfg.alpha * cfg.K @ rng.normal(0, 1, 3)
    t0 = s_p + 1_234_567                              # a control event that kept u_c (p unchanged)
    xt0, _ = prop.propagate(xt_s, zero, u_i, t0 - s_p)
    own = Own(t0, prop.stack(xt0, zero, u_i), rng.normal(0, 1, 3), np.zeros(1))
    pushed = Held(s_p, xt_s.copy(), u_i.copy(), 1.0)
    # the neighbours' own states (E_j = 0, their u_c held) and what agent i holds of them
    truth, nbrs = [], []
    for k, w in enumerate((1.0, 0.5, 2.0)):
        s_j = 1_000_000 + 777_777 * k
        x_j, u_j = xt_s + rng.normal(0, 2, 3), cfg.alpha * cfg.K @ rng.normal(0, 1, 3)
        truth.append((w, s_j, x_j, u_j))
        nbrs.append((w, Held(s_j, x_j.copy(), u_j.copy(), 1.0)))
    nbrs.insert(1, (1.0, None))                        # never heard from: no term
    for t in (t0, t0 + 1, t0 + 999, t0 + 123_457, t0 + 4_000_001, t0 + 50_000_000):
        z_i = pred.own_z(own, t)
        d = pred.d(own, pushed, t)
        assert np.linalg.norm(d) <= 1e-12 * np.linalg.norm(z_i)
        assert not pred.eps(own, t).any()
        # the true z_j(t), propagated through an intermediate instant (other products of maps)
        p_true = np.zeros(3)
        for w, s_j, x_j, u_j in truth:
            mid = (s_j + t) // 2
            x_mid, _ = prop.propagate(x_j, zero, u_j, mid - s_j)
            z_j, _ = prop.propagate(x_mid, zero, u_j, t - mid)
            p_true += w * (z_j - z_i)
        p = pred.p_tilde(own, nbrs, t)
        assert np.linalg.norm(p - p_true) <= 1e-9 * np.linalg.norm(p_true)
        f = pred.fires(t, own, pushed, nbrs)
        assert f.details["norm_d"] == trg.norm(d) and f.details["norm_eps_watched"] == 0.0


def test_d_is_the_integral_of_the_innovation(cfg, prop) -> None:
    """Two agents, i pushed at t0 and j holds it: d_i(t) = int_0^t e^{A(t-tau)} G C e^{(A-GC)tau}
    E0 dtau (+ Gamma(t) (u_now - u_pushed) when u_c changed at the push), by Van Loan's block
    exponential with scipy, against `Predictor.d`."""
    from scipy.linalg import expm

    pred = _pred(cfg, prop)
    A, B, C, G = cfg.A, cfg.B, cfg.C, cfg.G
    F = A - G @ C
    VL = np.block([[A, G @ C], [np.zeros((3, 3)), F]])
    GB = np.block([[A, B], [np.zeros((3, 6))]])
    t0 = 2_000_000
    xt, E0 = np.array([1.0, -2.0, 3.0]), np.array([0.4, -0.1, 0.25])
    u_new, u_old = cfg.alpha * cfg.K @ np.array([0.3, 0.1, -0.2]), cfg.alpha * cfg.K @ np.array([0.1, 0, 0])
    own = Own(t0, prop.stack(xt, E0, u_new), np.zeros(3), C @ E0)
    j = (1.0, Held(t0 - 500_000, xt + 1.0, u_old, 0.5))
    for pushed_u, du in ((u_new, np.zeros(3)), (u_old, u_new - u_old)):
        pushed = Held(t0, xt - E0, pushed_u, 0.5)
        for dt_ns in (1, 1000, 37_123, 1_000_000, 20_000_000):
            dt = dt_ns * 1e-9
            want = expm(VL * dt)[:3, 3:] @ E0 + expm(GB * dt)[:3, 3:] @ du
            got = pred.d(own, pushed, t0 + dt_ns)
            assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want)
    # and p~ of the 2-agent case: w (z_pred_j - z_i)
    t = t0 + 3_000_000
    z_i = (expm(GB * 3e-3) @ np.concatenate((xt, u_new)))[:3] - expm(F * 3e-3) @ E0
    z_j = (expm(GB * 3.5e-3) @ np.concatenate((xt + 1.0, u_old)))[:3]
    assert np.allclose(pred.p_tilde(own, [j], t), z_j - z_i, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ the conditions at one instant
def test_fires_follows_et_check_and_the_threshold(cfg, prop) -> None:
    rng = np.random.default_rng(3)
    for relative in (False, True):
        pred = _pred(cfg, prop, c=0.3, delta_0=1e-3, max_silence_ns=5_000_000, relative=relative)
        own, pushed, nbrs = _random_case(rng, pred, prop)
        nbrs[0] = (1.0, Held(own.t0_ns - 10, own.s0[:3] + 0.01, np.zeros(3), 1e-3))
        t = own.t0_ns + 40_000
        p = pred.p_tilde(own, nbrs, t)
        d = pred.d(own, pushed, t)
        eps = pred.eps(own, t)
        f = pred.fires(t, own, pushed, nbrs)
        floor = min(h.p_norm for _, h in nbrs if h is not None)
        thr = 0.3 * (min(trg.norm(p), floor) if relative else trg.norm(p)) + 1e-3
        assert f.details["threshold"] == pytest.approx(thr, rel=1e-15)
        assert f.push == (trg.norm(d) >= thr)
        v = trg.et_check(p, own.p_held, eps, own.eps_k, cfg.mu_e, cfg.mu_E, cfg.reading_14)
        assert f.control == v.condition and f.details["norm_e"] == v.norm_e
        assert f.silence == (t - pushed.s_ns >= 5_000_000)
    # both (13) and (14): attributed to (13); watched errors of exactly zero never fire
    zero = np.zeros(3)
    pred = _pred(cfg, prop, c=0.0, delta_0=0.0)
    own = Own(0, prop.stack(zero, np.array([0.0, 1.0, 0.0]), zero), np.array([1e6, 0, 0]), np.zeros(1))
    heard = [(1.0, Held(0, np.array([0.0, -1.0, 0.0]), zero, 0.0))]
    f = pred.fires(1000, own, Held(0, zero, zero, 0.0), heard)
    assert f.control == "13" and f.details["norm_eps_watched"] >= cfg.mu_E * f.details["norm_p_tilde"]
    # a neighbour never heard from: p~ is no measurement yet, so no control and no push on d
    f = pred.fires(1000, own, Held(0, zero, zero, 0.0), [(1.0, None)])
    assert f.control is None and not f.push and f.details["norm_p_tilde"] == 0
    still = Own(0, prop.stack(zero, zero, zero), zero, np.zeros(1))
    f = pred.fires(1000, still, Held(0, zero, zero, 0.0), [(1.0, None)])
    assert not f and f.details["norm_d"] == 0.0 and f.details["norm_e"] == 0.0


# ------------------------------------------------------------------ the first instant
#: (seed, the condition tuned to hold about tau after the start, relative, max_silence, reading)
CASES = [(seed, target, rel, sil, reading)
         for seed, (target, rel, sil, reading) in enumerate([
             ("push", False, 0, "stale"), ("push", True, 0, "literal"), ("13", False, 0, "stale"),
             ("14", True, 0, "stale"), ("14", False, 0, "literal"), ("push", True, 120_000, "stale"),
             ("none", False, 0, "stale"), ("13", True, 0, "literal"),
         ] * 8)]


def _tuned(cfg, prop, rng, target: str, rel: bool, sil: int, reading: str, tau_max: int = 200_000,
           tau_min: int = 1_000):
    """A random case, and a Predictor whose ``target`` condition reaches its threshold at a
    random tau in (tau_min, tau_max) after the start (the others at the paper's values or out of
    reach)."""
    base = _pred(cfg, prop, c=0.0, delta_0=0.0, reading_14=reading)
    own, pushed, nbrs = _random_case(rng, base, prop, n_nbrs=int(rng.integers(1, 4)))
    t = own.t0_ns + int(rng.integers(0, 3)) * 1000
    tau = t + int(rng.integers(tau_min, tau_max))
    det = base.fires(tau, own, pushed, nbrs).details
    n_p = det["norm_p_tilde"]
    ref = min(n_p, base.p_floor(nbrs)) if rel else n_p
    c, d0, mu_e, mu_E = 0.05, 1e-4, cfg.mu_e, cfg.mu_E
    if target == "push":
        c = 0.5 * det["norm_d"] / ref if ref > 0 else 0.0
        d0 = 0.5 * det["norm_d"] if ref > 0 else det["norm_d"]
    if n_p > 0:
        if target == "13":
            mu_e = det["norm_e"] / n_p
        else:
            mu_e = max(mu_e, 10 * det["norm_e"] / n_p)
        if target == "14":
            mu_E = det["norm_eps_watched"] / n_p
        elif target != "none":
            mu_E = max(mu_E, 10 * det["norm_eps_watched"] / n_p)
    if target in ("13", "14"):
        c, d0 = 10.0 * det["norm_d"] / ref if ref > 0 else 0.0, 10.0 * det["norm_d"] + 1e-12
    pred = _pred(cfg, prop, c=c, delta_0=d0, max_silence_ns=sil, relative=rel, reading_14=reading,
                 mu_e=mu_e, mu_E=mu_E)
    return pred, t, own, pushed, nbrs


@pytest.mark.parametrize("seed,target,rel,sil,reading", CASES)
def test_first_instant_equals_a_scan_of_every_ns(cfg, prop, seed, target, rel, sil, reading) -> None:
    pred, t, own, pushed, nbrs = _tuned(cfg, prop, np.random.default_rng(1000 + seed), target, rel, sil, reading)
    end = t + 200_000
    got = pred.next_instant(t, own, pushed, nbrs, end)
    want = _reference_first(pred, t, own, pushed, nbrs, end)
    assert got[0] == want[0]
    if want[1] is None:
        assert got[1] == Firing() and not got[1]
    else:
        assert got[1] == want[1]
        _check_first(pred, t, own, pushed, nbrs, got)


def test_first_instant_equals_brute_force(cfg, prop) -> None:
    """`fires` at every single ns, on cases tuned to fire within 6 us, and on a window without
    any."""
    for seed, target, rel, reading in ((1, "push", True, "stale"), (2, "13", False, "literal"),
                                       (3, "14", True, "stale"), (4, "14", False, "literal")):
        pred, t, own, pushed, nbrs = _tuned(cfg, prop, np.random.default_rng(seed), target, rel, 0,
                                            reading, tau_max=6_000)
        got = pred.next_instant(t, own, pushed, nbrs, t + 8_000)
        assert got[0] - t > 100 and got[1]
        assert got == _brute_first(pred, t, own, pushed, nbrs, got[0])
    # nothing within 3 us
    pred = _pred(cfg, prop, c=0.05, delta_0=1e-3)
    own, pushed, nbrs = _random_case(np.random.default_rng(5), pred, prop)
    t = own.t0_ns
    got = pred.next_instant(t, own, pushed, nbrs, t + 3_000)
    assert got == (t + 3_001, Firing()) == (_brute_first(pred, t, own, pushed, nbrs, t + 3_000)[0], Firing())


def test_the_scan_step_changes_the_cost_not_the_instant(cfg, prop) -> None:
    """Far instants (tuned to 20-300 ms: found after the coarser far steps took over, beyond the
    first ~16 ms) are the same with any scan step; `fires` holds there and not in the 200 us
    before (every ns)."""
    far = []
    for seed in range(8):
        target = ("push", "13", "14")[seed % 3]
        pred, t, own, pushed, nbrs = _tuned(cfg, prop, np.random.default_rng(77 + seed), target,
                                            bool(seed % 2), 0, "stale", tau_min=20_000_000,
                                            tau_max=300_000_000)
        end = t + 400_000_000
        results = set()
        for step in (1e-6, 2e-6, 8e-6, 3e-5):
            p = Predictor(pred.cfg, c=pred.c, delta_0=pred.delta_0, max_silence_ns=0,
                          relative=pred.relative, scan_step=step, prop=prop)
            got = p.next_instant(t, own, pushed, nbrs, end)
            results.add((got[0], got[1].push, got[1].control))
        assert len(results) == 1
        (t_hit, _, _), = results
        if t_hit <= end:
            _check_first(pred, t, own, pushed, nbrs, pred.next_instant(t, own, pushed, nbrs, end))
            assert _reference_first(pred, max(t, t_hit - 200_000), own, pushed, nbrs, t_hit)[0] == t_hit
        far.append(t_hit - t)
    assert sum(16_000_000 < x <= 400_000_000 for x in far) >= 4, far


def _touch_case(cfg, prop):
    """Agent i pushed at its own event at t0 (d(t0) = 0) with an estimation error whose output
    crosses zero about 200 us later: ||d|| rises to a local maximum there, then falls."""
    F = cfg.A - cfg.G @ cfg.C
    rng = np.random.default_rng(0)
    eps0 = 4e-3
    E0 = np.linalg.solve(np.vstack([cfg.C, cfg.C @ F, rng.normal(0, 1, (1, 3))]),
                         [eps0, -eps0 / 200e-6, rng.normal(0, 1e-3)])
    xt = rng.normal(0, 5, 3)
    u = cfg.alpha * cfg.K @ rng.normal(0, 1, 3)
    t0 = 1_000_000
    pushed = Held(t0, xt - E0, u, 1.0)
    nbrs = [(1.0, Held(t0 - 5000, xt - E0 + rng.normal(0, 5, 3), cfg.alpha * cfg.K @ rng.normal(0, 1, 3), 1.0)),
            (1.0, None)]
    return t0, xt, E0, u, pushed, nbrs


def test_a_touch_of_one_ns_is_found(cfg, prop) -> None:
    """The push condition ||d|| >= delta_0 (c = 0) with delta_0 the largest ||d|| over the integer
    instants: it holds at exactly one ns (about 200 us after the start), and next_instant returns
    it; just above, it never holds, and the next instant is the horizon's."""
    t0, xt, E0, u, pushed, nbrs = _touch_case(cfg, prop)
    base = _pred(cfg, prop, c=0.0, delta_0=0.0, mu_e=2.0, mu_E=20.0)
    own0 = Own(t0, prop.stack(xt, E0, u), np.zeros(3), cfg.C @ E0)
    own = Own(t0, own0.s0, base.p_tilde(own0, nbrs, t0), cfg.C @ E0)
    nd = lambda t: base.fires(t, own, pushed, nbrs).details["norm_d"]   # noqa: E731
    coarse = [(nd(t), t) for t in range(t0 + 100_000, t0 + 300_001, 500)]
    _, tc = max(coarse)
    assert t0 + 100_000 < tc < t0 + 300_000                           # an interior maximum
    fine = {t: nd(t) for t in range(tc - 600, tc + 601)}
    t_max = max(fine, key=fine.get)
    top = fine[t_max]
    assert [t for t, v in fine.items() if v >= top] == [t_max]
    assert sorted(fine.values())[-2] < top * (1 - 1e-13)             # a touch, not a plateau
    pred = _pred(cfg, prop, c=0.0, delta_0=top, mu_e=2.0, mu_E=20.0)
    end = t0 + 400_000
    got = pred.next_instant(t0, own, pushed, nbrs, end)
    assert got[0] == t_max and got[1].push and got[1].control is None
    _check_first(pred, t0, own, pushed, nbrs, got)
    ref = _reference_first(pred, t0, own, pushed, nbrs, end)
    assert ref[:2] == got
    above = _pred(cfg, prop, c=0.0, delta_0=math.nextafter(top, math.inf) * (1 + 1e-12), mu_e=2.0, mu_E=20.0)
    assert above.next_instant(t0, own, pushed, nbrs, end) == (end + 1, Firing())


def test_a_low_first_peak_of_14_is_found(cfg, prop) -> None:
    """(14), stale reading: ||eps(t) - eps(t_k)|| >= mu_E ||p~(t)||. Here eps rises, peaks 146 us
    later 3.7e-6 above eps(t_k), comes back and then falls far below it: the watched error has a
    low first peak and a later, larger rise. With mu_E at the largest ratio over the integer
    instants of the first peak, the first instant is at that peak (within its round-off band),
    not on the later rise that a coarse bracketing would report."""
    F = cfg.A - cfg.G @ cfg.C
    rng = np.random.default_rng(11)
    # eps(0) = 1, eps'(0) = 0.05 / s and E_3(0) = 0.5: then eps''(0) = -343 / s^2 (the jets of
    # eps = C E are tied: eps'' = -31 eps' - E_3 - 341 eps here)
    E0 = np.linalg.solve(np.vstack([cfg.C, cfg.C @ F, [[0.0, 0.0, 1.0]]]), [1.0, 0.05, 0.5])
    xt, t0 = rng.normal(0, 5, 3), 1_000_000
    nbrs = [(1.0, Held(t0, xt - E0 + np.array([30.0, -20.0, 10.0]), np.zeros(3), 40.0))]

    def make(mu_E: float) -> Predictor:
        return _pred(cfg, prop, c=1.0, delta_0=10.0, mu_e=50.0, mu_E=mu_E, reading_14="stale")

    base = make(1.0)
    own0 = Own(t0, prop.stack(xt, E0, np.zeros(3)), np.zeros(3), cfg.C @ E0)
    p = base.p_tilde(own0, nbrs, t0)
    own = Own(t0, prop.stack(xt, E0, cfg.alpha * cfg.K @ p), p, cfg.C @ E0)
    pushed = Held(t0, xt - E0, own.s0[3:6], trg.norm(p))

    def ratio(t: int) -> float:
        det = base.fires(t, own, pushed, nbrs).details
        return det["norm_eps_watched"] / det["norm_p_tilde"]

    coarse = [(ratio(t), t) for t in range(t0 + 20_000, t0 + 280_001, 1000)]
    _, tc = max(coarse)
    assert t0 + 100_000 < tc < t0 + 200_000                         # the first, interior peak
    fine = {t: ratio(t) for t in range(tc - 1500, tc + 1501)}
    t_max = max(fine, key=fine.get)
    mu = fine[t_max]
    assert ratio(t0 + 450_000) > 1.5 * mu                            # the later, larger rise
    pred = make(mu)
    while not pred.fires(t_max, own, pushed, nbrs).control:     # mu_E ||p~|| may round above
        mu = math.nextafter(mu, 0.0)
        pred = make(mu)
    end = t0 + 500_000
    got = pred.next_instant(t0, own, pushed, nbrs, end)
    assert got[1].control == "14" and not got[1].push and got[0] <= t_max
    assert all(v < mu * (1 + 1e-9) for v in fine.values())          # a band of round-off width
    assert t_max - got[0] < 2000
    _check_first(pred, t0, own, pushed, nbrs, got)
    assert _reference_first(pred, t0, own, pushed, nbrs, end)[:2] == got
    assert got == _brute_first(pred, got[0] - 3000, own, pushed, nbrs, got[0])  # none just before


def test_silence_and_the_horizon(cfg, prop) -> None:
    """Silence is a closed form (t - s >= max_silence), at t + 1 when overdue; nothing past the
    horizon; a state that cannot fire (everything exactly zero) is not scanned at all."""
    zero = np.zeros(3)
    xt = np.array([1.0, 2.0, 3.0])
    nbrs = [(1.0, Held(0, xt + np.array([0.1, 0, 0]), zero, 0.1))]
    quiet = _pred(cfg, prop, c=0.05, delta_0=1e-3, max_silence_ns=700_000, mu_e=1e3)
    p = quiet.p_tilde(Own(0, prop.stack(xt, zero, zero), zero, np.zeros(1)), nbrs, 0)
    u = cfg.alpha * cfg.K @ p
    own = Own(0, prop.stack(xt, zero, u), p, np.zeros(1))
    pushed = Held(0, xt.copy(), u.copy(), trg.norm(p))
    t, f = quiet.next_instant(1000, own, pushed, nbrs, 10_000_000)
    assert t == 700_000 and f.silence and not f.push and f.control is None
    assert quiet.next_instant(800_000, own, pushed, nbrs, 10_000_000)[0] == 800_001
    assert quiet.next_instant(1000, own, pushed, nbrs, 699_999) == (700_000, Firing())
    assert quiet.next_instant(5000, own, pushed, nbrs, 5000) == (5001, Firing())
    still = Own(0, prop.stack(zero, zero, zero), zero, np.zeros(1))
    pred = _pred(cfg, prop, c=0.0, delta_0=0.0)
    for nb in ([(1.0, None)], [(1.0, Held(0, zero, zero, 0.0))]):
        assert pred.next_instant(0, still, Held(0, zero, zero, 0.0), nb, 10**9) == (10**9 + 1, Firing())
        assert pred.stats["cells"] == 0
