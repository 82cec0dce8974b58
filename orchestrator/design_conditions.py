"""The conditions of the paper's Theorems 1-4 on a design: each a `Check` that holds, is
violated or does not apply (Assumptions 1-2, C full row rank (1), A - GC Hurwitz (11), (12), the
range (30) of a, M1 < 0 and the ranges of m1, m2, tau, sigma (13)-(14), and given mu_e / mu_E
against their derived values).

A violated condition is a `Check` with ``held=False``, never an exception: the report says what
holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orchestrator.lti import fmt_complex, obsv, rank, uncontrollable_modes
from orchestrator.scenario import Scenario

__all__ = ["Check", "conditions", "fmt_eig"]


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


def fmt_eig(z: complex) -> str:
    """An eigenvalue as the design report prints it."""
    # 4 significant digits: a defective eigenvalue (the paper's double -10) is only computed to
    # about sqrt(eps) relative accuracy, and printing -9.99996 would suggest a distinct pole
    return fmt_complex(z, digits=4, real_tol=1e-4)


def conditions(s: Scenario, P: np.ndarray, AGC: np.ndarray, eig_AGC: tuple[complex, ...],
               norm_AGC: float, peak: float, peak_t: float, lam2: float, lamN: float,
               a_max: float, M1: float | None, M2: float | None, M3: float | None,
               mu_e_d: float | None, mu_E_d: float | None) -> list[Check]:
    """Every condition of Assumptions 1-2, (1), (11)-(14) and (30) on the scenario ``s`` and
    the quantities `orchestrator.design.design` computed, in the order of the report."""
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
        + ("all controllable" if not bad else "uncontrollable " + ", ".join(map(fmt_eig, bad))))
    r = rank(obsv(A, C))
    add("Assumption 2: (C, A) observable", "Assumption 2", r == n,
        f"rank of the observability matrix = {r} (n = {n})")
    rc = rank(C)
    add("C full row rank", "(1)", rc == C.shape[0], f"rank C = {rc}, q = {C.shape[0]}")

    hurwitz = max(z.real for z in eig_AGC) < 0
    add("A - GC Hurwitz", "(11)", hurwitz,
        f"eig(A - GC) = {', '.join(map(fmt_eig, eig_AGC))}; ||A - GC|| = {norm_AGC:.4g}, "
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
