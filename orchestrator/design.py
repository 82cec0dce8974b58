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

A violated condition is a :class:`Check` with ``held=False``, never an exception: the report says
what holds. Only :func:`require_runnable` refuses, when mu_e / mu_E cannot be resolved at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from orchestrator.errors import ScenarioError
from orchestrator.lti import fmt_complex, obsv, rank, uncontrollable_modes
from orchestrator.scenario import Scenario

__all__ = ["Check", "Design", "care", "design", "format_report", "require_runnable"]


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


@dataclass(frozen=True)
class Check:
    """One condition: ``held`` True (ok), False (violated) or None (not applicable)."""

    name: str
    equation: str
    held: bool | None
    detail: str

    @property
    def verdict(self) -> str:
        return {True: "ok", False: "VIOLATED", None: "n/a"}[self.held]

    def to_dict(self) -> dict:
        return {"name": self.name, "equation": self.equation, "held": self.held,
                "verdict": self.verdict, "detail": self.detail}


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


def _fmt_c(z: complex) -> str:
    # 4 significant digits: a defective eigenvalue (the paper's double -10) is only computed to
    # about sqrt(eps) relative accuracy, and printing -9.99996 would suggest a distinct pole
    return fmt_complex(z, digits=4, real_tol=1e-4)


def _exp_peak(M: np.ndarray) -> tuple[float, float]:
    """max over t >= 0 of ||e^{Mt}||_2 and where: a uniform grid stepped by one matrix
    exponential (no eigendecomposition: A - GC may be defective), refined around the maximum."""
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


def design(scenario: Scenario) -> Design:
    """Compute the design of ``scenario``. Never raises for a violated condition."""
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

    checks = _checks(s, P, AGC, eig_AGC, norm_AGC, peak, peak_t, lam2, lamN, a_max, M1, M2, M3,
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


def _checks(s, P, AGC, eig_AGC, norm_AGC, peak, peak_t, lam2, lamN, a_max, M1, M2, M3,
            mu_e_d, mu_E_d) -> list[Check]:
    A, B, C = s.A, s.B, s.C
    n = s.n
    out: list[Check] = []
    add = lambda *args: out.append(Check(*args))  # noqa: E731

    g = s.graph
    add("Assumption 1: graph connected", "Assumption 1", g.is_connected(),
        f"N = {g.n}, {len(g.edges)} edges, {len(g.components())} component(s), "
        f"lambda_2 = {lam2:.4f}")

    bad = uncontrollable_modes(A, B)
    add("Assumption 2: (A, B) stabilisable", "Assumption 2", not bad,
        "PBH rank test on the eigenvalues of A with Re >= 0: "
        + ("all controllable" if not bad else "uncontrollable " + ", ".join(map(_fmt_c, bad))))
    r = rank(obsv(A, C))
    add("Assumption 2: (C, A) observable", "Assumption 2", r == n,
        f"rank of the observability matrix = {r} (n = {n})")
    rc = rank(C)
    add("C full row rank", "(1)", rc == C.shape[0], f"rank C = {rc}, q = {C.shape[0]}")

    hurwitz = max(z.real for z in eig_AGC) < 0
    add("A - GC Hurwitz", "(11)", hurwitz,
        f"eig(A - GC) = {', '.join(map(_fmt_c, eig_AGC))}; ||A - GC|| = {norm_AGC:.4g}, "
        f"max_t ||exp((A - GC) t)|| = {peak:.4g} at t = {peak_t:.3g} s")

    add("0 < beta < 2 lambda_2", "(12)", 0 < s.beta < 2 * lam2,
        f"beta = {s.beta:g}, 2 lambda_2 = {2 * lam2:.4f}")
    add("gamma >= lambda_N", "(12)", s.gamma >= lamN - 1e-12,
        f"gamma = {s.gamma:g}, lambda_N = {lamN:.4f}")

    R12 = P @ A + A.T @ P - s.alpha * s.beta * P @ B @ B.T @ P + s.alpha * s.gamma * np.eye(n)
    top = float(np.max(np.linalg.eigvalsh((R12 + R12.T) / 2)))
    tol = 1e-8 * (1 + float(np.linalg.norm(P, 2)) * (1 + float(np.linalg.norm(A, 2))) + s.alpha * s.gamma)
    add("(12) holds", "(12)", top <= tol,
        f"max eig(PA + A^T P - alpha beta P B B^T P + alpha gamma I) = {top:.3g} (tolerance {tol:.1g})")
    pmin = float(np.min(np.linalg.eigvalsh(P)))
    add("P > 0", "(12)", pmin > 0, f"min eig(P) = {pmin:.4g}")

    if s.a is None:
        add("(30) range of a", "(30)", None, f"a not given; (30) requires a < {a_max:.4g}")
    else:
        add("(30) range of a", "(30)", 0 < s.a < a_max,
            f"0 < a < {a_max:.2g} required, a = {s.a:g} given (bound {a_max:.6g})")
    if M1 is None:
        add("M1 < 0", "(13)", None, "a not given")
    else:
        add("M1 < 0", "(13)", M1 < 0, f"M1 = {M1:+.4g}")

    def m_range(label, eq, mk, tk, Mk, tname):
        if mk is None or tk is None or M1 is None or Mk is None:
            add(label, eq, None, f"needs {label.split()[0]}, {tname} and a")
            return
        m = label.split()[0]
        mname = "M2" if m == "m1" else "M3"
        given = f"{m} = {mk:g} given"
        if M1 == 0:
            add(label, eq, False, f"no {m} can hold: M1 = 0 leaves -{mname}/M1 undefined "
                f"(M1 < 0 needed), {given}")
            return
        f = -Mk / M1
        lo, hi = f * tk * tk, f * (1 - tk) * (1 - tk)  # no ** : a huge tau must give inf, not raise
        if lo < hi:
            add(label, eq, lo < mk < hi, f"{lo:.4g} < {m} < {hi:.4g} required "
                f"(-{mname}/M1 = {f:.4g}, {tname} = {tk:g}), {given}")
            return
        # (-M/M1) tname^2 < m < (-M/M1) (1 - tname)^2 has no solution: say why
        if not f > 0:
            if M1 > 0:
                why = f"-{mname}/M1 = {f:.4g} < 0 as M1 = {M1:+.4g} > 0 (M1 < 0 needed)"
            else:
                why = f"-{mname}/M1 = {f:.4g} <= 0 as {mname} = {Mk:.4g} <= 0 ({mname} > 0 needed)"
        elif math.isinf(f) or math.isnan(lo) or math.isnan(hi):
            why = f"-{mname}/M1 = {f:.4g}: M1 = {M1:+.4g} is too close to 0"
        else:
            why = f"{tname} = {tk:g} >= 0.5"
        add(label, eq, False, f"empty interval, no {m} holds: (-{mname}/M1) {tname}^2 = {lo:.4g} "
            f"is not below (-{mname}/M1) (1 - {tname})^2 = {hi:.4g}, since {why}; {given}")

    m_range("m1 range", "(13)", s.m1, s.tau, M2, "tau")
    m_range("m2 range", "(14)", s.m2, s.sigma, M3, "sigma")
    if s.m1 is None or s.m2 is None:
        add("m1 + m2 = 1", "(13)", None, "m1 or m2 not given")
    else:
        add("m1 + m2 = 1", "(13)", abs(s.m1 + s.m2 - 1) <= 1e-12,
            f"m1 + m2 = {s.m1 + s.m2:g}")
    for nm, v in (("tau", s.tau), ("sigma", s.sigma)):
        if v is None:
            add(f"0 < {nm} < 0.5", "(13)" if nm == "tau" else "(14)", None, f"{nm} not given")
        else:
            add(f"0 < {nm} < 0.5", "(13)" if nm == "tau" else "(14)", 0 < v < 0.5, f"{nm} = {v:g}")

    for nm, eq, given, derived in (("mu_e", "(13)", s.mu_e, mu_e_d), ("mu_E", "(14)", s.mu_E, mu_E_d)):
        label = f"{nm} given vs derived"
        if given is None:
            if derived is None:
                add(label, eq, None, f"{nm} neither given nor derivable")
            elif math.isnan(derived):
                add(label, eq, False, f"{nm} derived from (a, m) is imaginary (M1 > 0)")
            else:
                add(label, eq, None, f"{nm} = {derived:.4g} derived")
        elif derived is None:
            add(label, eq, None, f"{nm} = {given:g} given; a, m not given, nothing to compare")
        elif math.isnan(derived):
            add(label, eq, False,
                f"{nm} = {given:g} given; the derived value sqrt(-m M1 / M) is imaginary "
                f"(M1 = {M1:+.4g}), so the given value is not covered by Theorem 1")
        else:
            add(label, eq, given <= derived * (1 + 1e-12),
                f"{nm} = {given:g} given, {derived:.4g} derived (given <= derived needed)")
    return out


def require_runnable(d: Design) -> None:
    """Raise ScenarioError at ``thresholds`` if mu_e / mu_E could not be resolved."""
    if not d.runnable:
        raise ScenarioError(
            [("thresholds", {k: v for k, v in (("mu_e", d.mu_e), ("mu_E", d.mu_E)) if v is not None},
              "mu_e and mu_E cannot be resolved: " + (d.mu_note or "not given")
              + "; give thresholds.mu_e and thresholds.mu_E explicitly")],
            d.scenario_name,
        )


def _mat(M: np.ndarray, indent: str = "    ") -> str:
    rows = []
    for row in np.atleast_2d(M):
        rows.append(indent + "[" + "  ".join(f"{x:10.4f}" for x in row) + " ]")
    return "\n".join(rows)


def _g(x, fmt=".4g") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float) and math.isnan(x):
        return "imaginary"
    return format(x, fmt)


def format_report(d: Design) -> str:
    """A readable text report of the design."""
    L = [f"Design of scenario {d.scenario_name!r}", ""]
    L.append("P (solution of (32), P = care(A, sqrt(alpha beta) B, alpha gamma I, I)):")
    L.append(_mat(d.P))
    L.append("K = B^T P:")
    L.append(_mat(d.K))
    L.append("")
    L.append(f"lambda_2 = {d.lambda_2:.4f}   lambda_N = {d.lambda_N:.4f}")
    L.append("norms (spectral):")
    L.append(f"    ||A|| = {d.norm_A:.4g}   ||A - GC|| = {d.norm_AGC:.4g}   ||G|| = {d.norm_G:.4g}")
    L.append(f"    ||alpha B B^T P|| = {d.norm_aBBP:.4g}   ||PGC|| = {d.norm_PGC:.4g}   "
             f"delta = 2||P B B^T P|| = {d.delta:.4g}")
    L.append(f"    ||C^+|| = {d.norm_Cplus:.4g}   ||Chat|| = {d.norm_Chat:.4g}")
    L.append(f"    eig(A - GC) = {', '.join(map(_fmt_c, d.eig_AGC))}; "
             f"max ||exp((A-GC)t)|| = {d.peak_exp_AGC:.4g} at t = {d.peak_exp_AGC_time:.3g} s")
    L.append("")
    L.append(f"(30): a < {d.a_max:.4g}")
    L.append(f"M1 = {_g(d.M1)}   M2 = {_g(d.M2)}   M3 = {_g(d.M3)}   (M3 in the (14)/(29) form)")
    L.append(f"mu_e = {_g(d.mu_e)}   mu_E = {_g(d.mu_E)}   ({d.mu_source})")
    L.append(f"derived from (13), (14): mu_e = {_g(d.mu_e_derived)}   mu_E = {_g(d.mu_E_derived)}")
    if d.mu_note:
        L.append(f"    note: {d.mu_note}")
    L.append("")
    L.append("Zeno bounds (lower bounds on inter-event times, s):")
    L.append(f"    omega_1 (44) = {_g(d.omega_1)}   omega_2 (48) = {_g(d.omega_2)}")
    L.append(f"    omega_3 (63) = {_g(d.omega_3)} (min over agents)   omega_4 (64) = {_g(d.omega_4)}")
    if d.omega_3_per_agent is not None:
        L.append("    omega_3 per agent: " + ", ".join(
            f"{i}: {w:.3g}" for i, w in enumerate(d.omega_3_per_agent, start=1)))
    L.append("")
    L.append("Conditions:")
    width = max(len(c.name) for c in d.checks) if d.checks else 0
    for c in d.checks:
        tag = f"[{c.verdict}]"
        L.append(f"  {tag:<10} {c.name:<{width}}  {c.equation:<14} {c.detail}")
    nviol = len(d.violated)
    L.append("")
    L.append(f"{nviol} condition(s) violated." if nviol else "All conditions hold.")
    return "\n".join(L) + "\n"
