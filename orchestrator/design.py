"""The design of a scenario: gains, thresholds, Zeno bounds, and which conditions of the paper's
Theorems 1-4 hold.

* P solves (12) as the Riccati equation (32): ``P = care(A, sqrt(alpha*beta) B, alpha*gamma I, I)``,
  K = B^T P.
* M1, M2, M3 are those of (13)-(14) / (29):
  M1 = -alpha + alpha delta a / 2 + a ||PGC||, M2 = alpha delta / (2a),
  M3 = lambda_N ||C^+|| ||Chat|| + ||C^+|| ||PGC|| / a, with delta = 2 ||P B B^T P|| and
  Chat = (A - GC)^T P + P (A - GC). (The restatement after (31) prints
  M3 = lambda_N ||C^+|| + ||C^+|| ||PGC|| / a, dropping ||Chat||; the (14)/(29) form is the one
  the proof (24)-(29) derives, and is used here.)
* mu_e = sqrt(-m1 M1 / M2), mu_E = sqrt(-m2 M1 / M3) (13), (14) when derived; given values are
  used as given (the paper's are tuning values: its own a = 0.12 violates (30)).
* Zeno bounds omega_1 (44), omega_2 (48), omega_3 (63, per agent: it depends on the degree d_i),
  omega_4 (64).

The conditions themselves are `orchestrator.design_conditions`, the text report
`orchestrator.design_report`. A violated condition is a :class:`Check` with ``held=False``, never
an exception: the report says what holds. Only :func:`require_runnable` refuses, when mu_e /
mu_E cannot be resolved at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Hashable

import numpy as np
import scipy.linalg

from orchestrator.content_memo import ContentMemo, Unkeyable, array_key, content_key
from orchestrator.design_conditions import Check, conditions
from orchestrator.errors import ScenarioError
from orchestrator.scenario import Scenario

__all__ = ["Design", "care", "design", "require_runnable"]


def care(A, B, Q, R) -> np.ndarray:
    """The stabilising solution X of A^T X + X A - X B R^-1 B^T X + Q = 0.

    A thin wrapper of :func:`scipy.linalg.solve_continuous_are` that checks shapes
    (python-control's ``care`` also returns the eigenvalues and gain; only X is needed here) and
    returns X symmetrised.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A has shape {A.shape}; expected a square matrix")
    if B.shape[0] != n:
        raise ValueError(f"B has {B.shape[0]} rows; expected {n} (the rows of A)")
    if Q.shape != (n, n):
        raise ValueError(f"Q has shape {Q.shape}; expected ({n}, {n})")
    m = B.shape[1]
    if R.shape != (m, m):
        raise ValueError(f"R has shape {R.shape}; expected ({m}, {m}) (the columns of B)")
    X = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return (X + X.T) / 2


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Design:
    """The design of a scenario (see the module docstring for the formulas)."""

    scenario_name: str
    P: np.ndarray
    K: np.ndarray
    alpha: float
    kappa: float
    lambda_2: float
    lambda_N: float
    norm_A: float
    norm_AGC: float
    norm_G: float
    norm_aBBP: float
    norm_PGC: float
    delta: float
    norm_Cplus: float
    norm_Chat: float
    eig_AGC: tuple[complex, ...]
    peak_exp_AGC: float
    peak_exp_AGC_time: float
    a_max: float
    M1: float | None
    M2: float | None
    M3: float | None
    mu_e: float | None
    mu_E: float | None
    mu_e_derived: float | None
    mu_E_derived: float | None
    mu_source: str
    mu_note: str
    omega_1: float | None
    omega_2: float | None
    omega_3: float | None
    omega_3_per_agent: tuple[float, ...] | None
    omega_4: float | None
    checks: tuple[Check, ...] = field(default=())

    @property
    def runnable(self) -> bool:
        return self.mu_e is not None and self.mu_E is not None

    @property
    def violated(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if c.held is False)

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no check named {name!r}; have {[c.name for c in self.checks]}")

    def to_dict(self) -> dict:
        def num(x):
            if x is None:
                return None
            x = float(x)
            return x if math.isfinite(x) else None

        return {
            "scenario": self.scenario_name,
            "P": self.P.tolist(),
            "K": self.K.tolist(),
            "alpha": self.alpha,
            "kappa": self.kappa,
            "lambda_2": self.lambda_2,
            "lambda_N": self.lambda_N,
            "norms": {
                "A": self.norm_A, "A_GC": self.norm_AGC, "G": self.norm_G,
                "alpha_BBtP": self.norm_aBBP, "PGC": self.norm_PGC, "delta": self.delta,
                "C_plus": self.norm_Cplus, "C_hat": self.norm_Chat,
            },
            "eig_A_GC": [[z.real, z.imag] for z in self.eig_AGC],
            "peak_exp_A_GC": {"value": self.peak_exp_AGC, "t": self.peak_exp_AGC_time},
            "a_max": self.a_max,
            "M1": num(self.M1), "M2": num(self.M2), "M3": num(self.M3),
            "mu_e": num(self.mu_e), "mu_E": num(self.mu_E),
            "mu_e_derived": num(self.mu_e_derived), "mu_E_derived": num(self.mu_E_derived),
            "mu_source": self.mu_source,
            "mu_note": self.mu_note,
            "omega": {
                "1": num(self.omega_1), "2": num(self.omega_2), "3": num(self.omega_3),
                "3_per_agent": None if self.omega_3_per_agent is None
                else [num(w) for w in self.omega_3_per_agent],
                "4": num(self.omega_4),
            },
            "checks": [c.to_dict() for c in self.checks],
        }


def _n2(M) -> float:
    return float(np.linalg.norm(np.atleast_2d(M), 2))


#: `_exp_peak` of the matrices seen (by shape and bytes): a sweep designs the same A - GC once
#: per seed and rule, and the scan is nearly all of a design's cost.
_EXP_PEAKS: dict[tuple, tuple[float, float]] = {}


def _exp_peak(M: np.ndarray) -> tuple[float, float]:
    """max over t >= 0 of ||e^{Mt}||_2 and where: a uniform grid stepped by one matrix
    exponential (no eigendecomposition: A - GC may be defective), refined around the maximum."""
    M = np.ascontiguousarray(M, dtype=float)
    key = (M.shape, M.tobytes())
    got = _EXP_PEAKS.get(key)
    if got is None:
        got = _EXP_PEAKS[key] = _exp_peak_scan(M)
    return got


def _exp_peak_scan(M: np.ndarray) -> tuple[float, float]:
    """`_exp_peak`, computed."""
    slow = float(np.max(np.linalg.eigvals(M).real))
    if slow >= 0:
        return math.inf, math.inf

    def scan(t0: float, t1: float, steps: int) -> tuple[float, float]:
        dt = (t1 - t0) / steps
        step = scipy.linalg.expm(M * dt)
        E = scipy.linalg.expm(M * t0) if t0 > 0 else np.eye(M.shape[0])
        best, at = _n2(E), t0
        for k in range(1, steps + 1):
            E = E @ step
            v = _n2(E)
            if v > best:
                best, at = v, t0 + k * dt
        return best, at

    span = 20.0 / -slow
    best, at = scan(0.0, span, 2000)
    dt = span / 2000
    fine = scan(max(0.0, at - dt), at + dt, 200)
    return max((best, at), fine)


def _omega_ln(norm_A: float, x: float) -> float:
    """(1/||A||) ln(1 + x / ||A||) with x the numerator, continuous as ||A|| -> 0."""
    if norm_A == 0:
        return math.inf
    return math.log1p(x / norm_A) / norm_A


#: Designs kept by the content of what they are computed from (`design_key`).
_DESIGNS = ContentMemo()


def design_key(s: Scenario) -> Hashable:
    """What decides a scenario's design, as a key (`orchestrator.content_memo`): its name (the
    design names it), model, observer gain, gains, thresholds and graph; not its seed, initial
    state, run settings, rule or network, which the design does not read."""
    return ("design", s.name, array_key(s.A), array_key(s.B), array_key(s.C), array_key(s.G),
            content_key(tuple(getattr(s, k) for k in _DESIGN_NUMBERS)),
            content_key(s.graph.n), content_key(s.graph.edges), content_key(s.graph.family))


_DESIGN_NUMBERS = ("alpha", "beta", "gamma", "kappa", "mu_e", "mu_E", "a", "tau", "sigma", "m1",
                   "m2")


def design(scenario: Scenario) -> Design:
    """Compute the design of a scenario: the gains and thresholds its agents run with.

    A scenario whose design was computed before with the same content (`design_key`) gets the
    same `Design` back (it is immutable): a sweep designs each cell.

    P from the Riccati equation (32), K = B^T P, the norms and bounds of Theorems 1-4, the
    thresholds mu_e and mu_E (given, or derived), and every condition of the theorems with
    whether it holds. A violated condition is reported in ``checks``, never raised (the
    paper's own parameters violate (30)).

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (`orchestrator.scenario.load_scenario`).

    Returns
    -------
    Design
        ``P``, ``K``, ``mu_e``, ``mu_E``, ``lambda_2``, ``lambda_N``, the norms and bounds, and
        ``checks`` (one `Check` per condition). When mu_e and mu_E cannot be resolved they are
        None and ``runnable`` is False (`require_runnable` then raises). ``to_dict()`` is what a
        log stores.

    Raises
    ------
    ScenarioError
        The Riccati equation (32) has no finite stabilising solution for ``control.alpha``,
        ``beta`` and ``gamma``.

    Examples
    --------
    >>> from orchestrator.design import design
    >>> from orchestrator.scenario import load_scenario
    >>> d = design(load_scenario("paper"))
    >>> d.K.shape, d.mu_e, d.mu_E, d.runnable, round(d.lambda_2, 4)
    ((3, 3), 0.45, 0.06, True, 0.5858)
    """
    try:
        key = design_key(scenario)
    except (Unkeyable, RecursionError):
        return _design(scenario)
    return _DESIGNS.get(key, lambda: _design(scenario))


def _design(scenario: Scenario) -> Design:
    """`design`, computed."""
    s = scenario
    A, B, C, G = s.A, s.B, s.C, s.G
    n = s.n
    alpha, beta, gamma = s.alpha, s.beta, s.gamma
    I = np.eye(n)

    try:
        P = care(A, math.sqrt(alpha * beta) * B, alpha * gamma * I, np.eye(s.m))
        if not np.all(np.isfinite(P)):
            raise np.linalg.LinAlgError("the solution is not finite")
    except (np.linalg.LinAlgError, ValueError, OverflowError) as exc:
        # extreme but positive alpha, beta, gamma (1e-300, 1e300) pass the scenario's checks
        raise ScenarioError(
            [("control", {"alpha": alpha, "beta": beta, "gamma": gamma},
              f"the Riccati equation (32) with control.alpha = {alpha:g}, control.beta = "
              f"{beta:g}, control.gamma = {gamma:g} has no finite stabilising solution P "
              f"({exc}); expected values of moderate size")],
            s.name,
        ) from None
    K = B.T @ P
    lam2, lamN = s.graph.lambda_2, s.graph.lambda_N
    AGC = A - G @ C
    PBBP = P @ B @ B.T @ P
    Chat = AGC.T @ P + P @ AGC
    Cplus = np.linalg.pinv(C)

    norm_A = _n2(A)
    norm_AGC = _n2(AGC)
    norm_G = _n2(G)
    norm_aBBP = _n2(alpha * B @ B.T @ P)
    norm_PGC = _n2(P @ G @ C)
    delta = 2 * _n2(PBBP)
    norm_Cplus = _n2(Cplus)
    norm_Chat = _n2(Chat)
    eig_AGC = tuple(sorted((complex(z) for z in np.linalg.eigvals(AGC)),
                           key=lambda z: (z.real, z.imag)))
    peak, peak_t = _exp_peak(AGC)
    a_max = alpha / (delta * alpha / 2 + norm_PGC)

    a, tau, m1, m2 = s.a, s.tau, s.m1, s.m2
    M1 = M2 = M3 = None
    if a is not None:
        M1 = -alpha + alpha * delta * a / 2 + a * norm_PGC
        M2 = alpha * delta / (2 * a)
        M3 = lamN * norm_Cplus * norm_Chat + norm_Cplus * norm_PGC / a

    def derive(mk: float | None, Mk: float | None) -> float | None:
        if mk is None or M1 is None or Mk is None:
            return None
        r = -mk * M1 / Mk
        return math.sqrt(r) if r > 0 else math.nan

    mu_e_d = derive(m1, M2)
    mu_E_d = derive(m2, M3)
    notes = []
    if M1 is not None and M1 >= 0:
        notes.append(f"M1 = {M1:+.4g} >= 0 (a = {a:g} violates (30): a < {a_max:.4g} required), "
                     "so sqrt(-m M1 / M) is imaginary")
    elif m1 is not None and m1 <= 0 or m2 is not None and m2 <= 0:
        notes.append("m1 or m2 <= 0 makes sqrt(-m M1 / M) imaginary or zero")
    if s.mu_e is not None and s.mu_E is not None:
        mu_e, mu_E, source = s.mu_e, s.mu_E, "given"
        if notes:
            notes.append("the given mu_e, mu_E are tuning values not covered by Theorem 1")
    else:
        source = "derived"
        ok = lambda v: v is not None and math.isfinite(v) and v > 0  # noqa: E731
        mu_e = mu_e_d if ok(mu_e_d) else None
        mu_E = mu_E_d if ok(mu_E_d) else None
        if mu_e is None or mu_E is None:
            source = "unresolved"
            if not notes:
                notes.append("thresholds.a, m1, m2 are needed to derive mu_e, mu_E")
    mu_note = "; ".join(notes)

    omega_1 = omega_2 = omega_3 = omega_4 = None
    omega_3_per = None
    if tau is not None and 0 < tau < 1:
        omega_1 = _omega_ln(norm_A, (1 - tau) * tau / (-tau * tau + tau + 2))
        omega_2 = 1 / (norm_AGC * (1 - tau))
    if mu_e is not None and mu_E is not None:
        omega_4 = 1 / (norm_AGC * (1 + mu_e))
        per = []
        for i in range(1, s.n_agents + 1):
            d_i = s.graph.degree(i)
            phi2 = norm_A + d_i * (norm_aBBP + norm_G * mu_E / (1 - mu_e)) * (1 + s.kappa)
            if phi2 == 0:
                per.append(math.inf)
            elif norm_A == 0:
                per.append(mu_e / ((1 + mu_e) * phi2))
            else:
                per.append(math.log1p(mu_e * norm_A / ((1 + mu_e) * phi2)) / norm_A)
        omega_3_per = tuple(per)
        omega_3 = min(per)

    checks = conditions(s, P, AGC, eig_AGC, norm_AGC, peak, peak_t, lam2, lamN, a_max, M1, M2, M3,
                     mu_e_d, mu_E_d)
    return Design(
        scenario_name=s.name, P=_ro(P), K=_ro(K), alpha=alpha, kappa=s.kappa,
        lambda_2=lam2, lambda_N=lamN,
        norm_A=norm_A, norm_AGC=norm_AGC, norm_G=norm_G, norm_aBBP=norm_aBBP, norm_PGC=norm_PGC,
        delta=delta, norm_Cplus=norm_Cplus, norm_Chat=norm_Chat, eig_AGC=eig_AGC,
        peak_exp_AGC=peak, peak_exp_AGC_time=peak_t, a_max=a_max, M1=M1, M2=M2, M3=M3,
        mu_e=mu_e, mu_E=mu_E, mu_e_derived=mu_e_d, mu_E_derived=mu_E_d, mu_source=source,
        mu_note=mu_note, omega_1=omega_1, omega_2=omega_2, omega_3=omega_3,
        omega_3_per_agent=omega_3_per, omega_4=omega_4, checks=tuple(checks),
    )


def require_runnable(d: Design) -> None:
    """Raise ScenarioError at ``thresholds`` if mu_e / mu_E could not be resolved."""
    if not d.runnable:
        raise ScenarioError(
            [("thresholds", {k: v for k, v in (("mu_e", d.mu_e), ("mu_E", d.mu_E)) if v is not None},
              "mu_e and mu_E cannot be resolved: " + (d.mu_note or "not given")
              + "; give thresholds.mu_e and thresholds.mu_E explicitly")],
            d.scenario_name,
        )
