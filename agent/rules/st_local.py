"""The rule ``st-local``: self-triggered T1 (56) with clamp (50), and a local output-error watch.

The paper's self-triggered rule (49) bounds the growth of eps_i between events by
||A - GC|| ||eps_i(t_k)|| (58), (59): 3249 ||eps_i|| for the Section 4 example, far above its real
rate, so most of its events are (58) events. But eps_i = y_i - y_hat_i = C E_i is agent i's own
signal: between two events the estimation error evolves autonomously, E' = (A - GC) E (10), so

    eps_i(t) = C e^{(A-GC)(t - t_k)} E_i(t_k)

is known at t_k, without any communication. With ||p_i(t)|| >= ||p_i(t_k)|| / (1 + mu_e) (39)
(which holds as long as (13) does not, i.e. before T1), (14) is guaranteed until the first s > 0 with

    ||eps_i(t_k + s) - eps_i(t_k)|| = mu_E ||p_i(t_k)|| / (1 + mu_e)          (condition "14L")

and the next instant is t_k + min(T1, s). "14L" is the local counterpart of (14): it needs no
neighbour, and the agent can compute it once, at t_k.

The first crossing is found rigorously, not on a grid. g(s) = ||eps(s) - eps_k|| is not monotone
(A - GC is strongly non-normal: ||e^{(A-GC)t}|| peaks at 75), so the search must not miss a
crossing between two samples. With F = A - GC, on a cell [s_k, s_k + w] Taylor's theorem gives

    g(s_k + u) <= max(||d_k||, ||d_k + w v_k||) + w^2/2 ||C F^2|| e^{||F|| w} ||E(s_k)||,

d_k = eps(s_k) - eps_k, v_k = C F E(s_k) (the norm of an affine function is convex, so its max on
the cell is at an end). Cells whose bound stays below the threshold cannot contain a crossing and
are skipped; the others are subdivided with the same bound, down to sub-ns cells, where Brent's
method finds the root. E on the coarse grid comes from powers of one exact matrix exponential
(no eigendecomposition: A - GC is defective); inside a cell E(s_k + u) = e^{Fu} E(s_k) is its
Taylor polynomial of a degree that makes the truncation below 1e-17 relative.

Its parameter ``scan_step`` (the coarse grid step of that search, default `SCAN_STEP`) changes
the cost of the search, not its result: the crossing is the same to round-off (~1e-12 s).
"""

from __future__ import annotations

import math

import numpy as np

from .. import triggering as trg
from ..config import AgentConfig
from . import Decision, EventContext, Param, Rule, register
from .st import MIN_INTERVAL, phi1_T1_clamped, regularised, st_norms

#: The condition name of the local output-error watch (the local counterpart of (14)).
COND_14L = "14L"

#: Default coarse scan step in seconds (the parameter ``scan_step``; capped at 0.01 / ||A - GC||)
#: and cells of the precomputed grid.
SCAN_STEP = 2e-6
CHUNK_CELLS = 5000
#: Cells of the first chunk of a search (each next chunk doubles, up to CHUNK_CELLS).
FIRST_CHUNK = 128
#: Sub-cells per refinement level, and the width below which a flagged cell is solved by brentq.
SUBDIVIDE = 32
FINEST = 1e-10
#: Relative slack on the cell bound (round-off of the products that give E on the grid).
SLACK = 1e-9


def _expm(m: np.ndarray) -> np.ndarray:
    from scipy.linalg import expm  # lazy, as in agent.dynamics

    return expm(m)


def _powers(P: np.ndarray, count: int) -> np.ndarray:
    """[I, P, P^2, ..., P^count] as a (count + 1, n, n) array, by doubling."""
    n = P.shape[0]
    out = np.empty((count + 1, n, n))
    out[0] = np.eye(n)
    if count == 0:
        return out
    out[1] = P
    have = 2  # out[:have] are filled
    while have <= count:
        take = min(have, count + 1 - have)
        out[have:have + take] = out[:take] @ (out[have - 1] @ P)   # P^j P^have
        have += take
    return out


class LocalCrossing:
    """First s in (0, s_max] with ||C e^{Fs} E0 - eps_k|| = thr, F = A - GC; exact to round-off.

    One instance per (A, G, C) holds the precomputed grid; `first` is called at every event.
    """

    def __init__(self, A: np.ndarray, C: np.ndarray, G: np.ndarray,
                 step: float = SCAN_STEP, chunk: int = CHUNK_CELLS) -> None:
        A, C, G = (np.asarray(x, dtype=float) for x in (A, C, G))
        F = A - G @ C
        self.F, self.C = F, C
        self.norm_F = float(np.linalg.norm(F, 2))
        self.norm_C = float(np.linalg.norm(C, 2))
        if self.norm_F > 0:
            step = min(step, 0.01 / self.norm_F)
        self.step = step
        self.chunk = chunk
        Ps = _powers(_expm(F * step), chunk)                     # e^{F k step}, k = 0..chunk
        n, q = F.shape[0], C.shape[0]
        self.n, self.q = n, q
        self.Ps = Ps
        # Stacked as 2-D matrices, so that one chunk is three matrix-vector products.
        self.rows_E = Ps.reshape((chunk + 1) * n, n)
        self.rows_C = (C @ Ps).reshape((chunk + 1) * q, n)
        self.rows_CF = ((C @ F) @ Ps).reshape((chunk + 1) * q, n)
        self.norm_CF2 = float(np.linalg.norm(C @ F @ F, 2))
        # Taylor degree inside one cell: (||F|| step)^(J+1) / (J+1)! < 1e-17.
        x, J, term = self.norm_F * step, 1, self.norm_F * step
        while term > 1e-17 and J < 30:
            J += 1
            term = term * x / J
        self.degree = J
        self.peak = self._peak_bound()

    def _peak_bound(self) -> float:
        """A rigorous upper bound of sup_{t >= 0} ||e^{Ft}|| (inf if none is found cheaply).

        On [0, L] (L the chunk length): the max over the grid times e^{||F|| step}. Beyond:
        e^{F(mL + r)} = (e^{FL})^m e^{Fr}, so the sup is max_m ||e^{FmL}|| times that, over m up
        to the first with ||e^{FmL}|| < 1 (after it every later term is smaller).
        """
        # Frobenius norms bound spectral ones; a coarse sub-grid of step <= 0.1 / ||F|| is enough.
        stride = max(1, int(0.1 / (self.norm_F * self.step))) if self.norm_F > 0 else self.chunk
        coarse = self.Ps[::stride]
        widen = math.exp(self.norm_F * self.step * stride)
        PL = self.Ps[-1]
        Pm = np.eye(PL.shape[0])
        best = 0.0
        for _ in range(10000):
            best = max(best, float(np.max(np.sqrt(np.einsum("kij,kij->k", Pm @ coarse, Pm @ coarse)))))
            Pm = Pm @ PL
            if np.linalg.norm(Pm, 2) < 1.0:
                return best * widen
        return math.inf

    # ------------------------------------------------------------------ the search
    def first(self, E0: np.ndarray, eps_k: np.ndarray, thr: float, s_max: float) -> float | None:
        """The first crossing s in (0, s_max], or None if there is none up to s_max."""
        if thr <= 0.0:
            return 0.0       # any change of eps is a crossing; the caller takes the 1 ns minimum
        if not s_max > 0.0:
            return None
        step, n, q = self.step, self.n, self.q
        n_eps_k = trg.norm(eps_k)
        E_start = np.asarray(E0, dtype=float)
        eps_k = np.asarray(eps_k, dtype=float)
        S = 0.0
        cells = FIRST_CHUNK        # chunks grow: most crossings come early
        widen = 0.5 * step * step * self.norm_CF2 * math.exp(self.norm_F * step)
        while S < s_max:
            # Nothing later can cross: ||eps(s) - eps_k|| <= ||eps_k|| + ||C|| sup||e^{Ft}|| ||E(S)||.
            if n_eps_k + self.norm_C * self.peak * trg.norm(E_start) < thr:
                return None
            k_here = min(cells, self.chunk)
            if math.isfinite(s_max):
                k_here = max(1, min(k_here, math.ceil((s_max - S) / step)))
            cells *= 2
            D = (self.rows_C[:(k_here + 1) * q] @ E_start).reshape(k_here + 1, q) - eps_k
            V = (self.rows_CF[:k_here * q] @ E_start).reshape(k_here, q)
            nE = np.linalg.norm((self.rows_E[:k_here * n] @ E_start).reshape(k_here, n), axis=1)
            g = np.linalg.norm(D, axis=1)
            ub = np.maximum(g[:-1], np.linalg.norm(D[:-1] + step * V, axis=1))
            ub = ub * (1 + SLACK) + widen * nE
            for k in np.nonzero(ub >= thr)[0]:
                u = self._in_cell(self.Ps[k] @ E_start, eps_k, thr)
                if u is not None:
                    s = S + k * step + u
                    return s if s <= s_max else None
            S += k_here * step
            E_start = self.Ps[k_here] @ E_start
        return None

    def _in_cell(self, Ea: np.ndarray, eps_k: np.ndarray, thr: float) -> float | None:
        """First crossing in [0, step] of the cell that starts with E = Ea (its g(0) < thr)."""
        J = self.degree
        # Taylor coefficients of E(u) = e^{Fu} Ea and of eps(u) - eps_k.
        e = np.empty((J + 1, Ea.size))
        e[0] = Ea
        for j in range(1, J + 1):
            e[j] = (self.F @ e[j - 1]) / j
        c = e @ self.C.T                                      # (J+1, q)
        c[0] = c[0] - eps_k
        dc = c[1:] * np.arange(1, J + 1)[:, None]             # derivative coefficients

        def horner(coef: np.ndarray, u: np.ndarray) -> np.ndarray:
            out = np.zeros((u.size, coef.shape[1]))
            for row in coef[::-1]:
                out = out * u[:, None] + row
            return out

        def g(u: float) -> float:
            return trg.norm(horner(c, np.array([u]))[0]) - thr

        def refine(a: float, w: float) -> float | None:
            h = w / SUBDIVIDE
            u = a + h * np.arange(SUBDIVIDE + 1)
            D = horner(c, u)
            gu = np.linalg.norm(D, axis=1)
            if h <= FINEST:
                hit = np.nonzero(gu[1:] >= thr)[0]
                if hit.size == 0:
                    return None   # a touch shorter than FINEST s: below the clock's resolution
                i = int(hit[0])
                from scipy.optimize import brentq

                return float(brentq(g, u[i], u[i + 1], xtol=1e-22, rtol=4 * np.finfo(float).eps))
            V = horner(dc, u)
            nE = np.linalg.norm(horner(e, u), axis=1)
            ub = np.maximum(gu[:-1], np.linalg.norm(D[:-1] + h * V[:-1], axis=1)) * (1 + SLACK)
            ub = ub + 0.5 * h * h * self.norm_CF2 * math.exp(self.norm_F * h) * nE[:-1]
            for i in np.nonzero(ub >= thr)[0]:
                r = refine(float(u[i]), h)
                if r is not None:
                    return r
            return None

        return refine(0.0, self.step)


_CROSSINGS: dict[tuple, LocalCrossing] = {}


def crossing_for(cfg: AgentConfig, step: float = SCAN_STEP) -> LocalCrossing:
    """The (shared) `LocalCrossing` of an agent's (A, G, C) and scan step: in-process agents
    build it once."""
    key = (cfg.A.tobytes(), cfg.C.tobytes(), cfg.G.tobytes(), cfg.A.shape, cfg.C.shape, float(step))
    lc = _CROSSINGS.get(key)
    if lc is None:
        lc = _CROSSINGS[key] = LocalCrossing(cfg.A, cfg.C, cfg.G, step=step)
    return lc


def local_threshold(p: np.ndarray, mu_e: float, mu_E: float) -> float:
    """mu_E ||p_i(t_k)|| / (1 + mu_e): (14) with the lower bound (39) of ||p_i(t)||."""
    return mu_E * trg.norm(p) / (1.0 + mu_e)



@register
class SelfTriggeredLocal(Rule):
    """Self-triggered T1 (56) with clamp (50); instead of T2 (59), the first crossing of the local
    watch ||eps_i(t) - eps_i(t_k)|| >= mu_E ||p_i(t_k)|| / (1 + mu_e) ("14L"), computed exactly at
    t_k from E_i(t_k), since E' = (A - GC) E needs no neighbour (see this module's docstring).

    t_{k+1} = t_k + min(T1, T_local); attributed to (55) if T1 <= T_local, else "14L".
    """

    name = "st-local"
    mode = "scheduled"
    conditions = (trg.COND_55, COND_14L)
    params = (
        Param("scan_step", SCAN_STEP, float, lo=0.0, lo_open=True,
              doc="coarse scan step in seconds of the first-crossing search (capped at 0.01 / ||A - GC||)"),
        MIN_INTERVAL,
    )

    def __init__(self, cfg: AgentConfig) -> None:
        super().__init__(cfg)
        self.norms = st_norms(cfg)
        self.crossing = crossing_for(cfg, self.rule_params["scan_step"])

    def next_instant(self, ctx: EventContext) -> Decision:
        cfg = self.cfg
        phi1, n_p, T1, n_clamped = phi1_T1_clamped(cfg, self.norms, ctx)
        # Nothing beyond the horizon matters; T1 caps the scan (the event comes at T1 anyway).
        cap = min(T1, (cfg.horizon_ns - ctx.t_ns) / 1e9)
        s = self.crossing.first(ctx.E, ctx.eps, local_threshold(ctx.p, cfg.mu_e, cfg.mu_E), cap)
        T_local = math.inf if s is None else s
        mi = float(self.rule_params["min_interval"])
        details = {"T1": T1, "T_local": T_local, "phi1": phi1, "clamped": n_clamped}
        if T1 <= T_local:
            return regularised(Decision(T1, trg.COND_55, details), mi)
        return regularised(Decision(T_local, COND_14L, details), mi)
