"""The first-crossing search of the rule ``predict``: the first integer ns at which a push or a
control event ((13), (14)) of `agent.rules.predict_math.Predictor` holds, rigorously (its
silence push is a closed form there).

Every signal is affine in the stacked state: the [x~_i; u_c,i] of agent i and the [z_pred; u_c]
of every neighbour heard from and of its own last push all evolve under the same
Mxu = [[A, B], [0, 0]], and E_i under F = A - GC. Only two combinations of the Mxu columns are
needed (for p~_i and for d_i), so the search carries Y (n+m, 2) and E (n): on a grid of step w,
both are powers of the exact e^{Mxu w} and e^{F w} (the blocks of `Propagator.transition`)
applied to the state at the start of a chunk of cells, one matrix product per chunk; each chunk
starts from the state at t by one exact map, so round-off does not accumulate. On a cell
[t, t + w], a watched vector a(t) is within R = w^2/8 sup ||a''|| of the linear interpolation of
its end values (the Peano kernel of linear interpolation), with sup ||a''|| <= ||[A^2, AB]||
e^{||Mxu|| w} ||Y v(t)|| + |beta| ||F^2|| e^{||F|| w} ||E(t)|| for a = [I 0] Y v + beta E (and
||C F^2|| e^{||F|| w} ||E(t)|| for eps). The norm of the interpolated segment is at most its
larger end norm and at least (||a_0|| + ||a_1|| - ||a_1 - a_0||) / 2, so each condition
||a|| - k ||p~|| >= delta gets an upper bound on the cell; a cell whose bound stays below
-slack (the round-off slack, SLACK times the size of the terms involved) cannot hold an
instant at which `fires` holds, and is skipped. Flagged cells are subdivided (32 sub-cells per
level, exact maps of the sub-step) down to cells of at most 64 ns, whose integer instants are
evaluated on the grid; `fires` itself decides at every instant that the grid does not exclude.
So the answer is that of a scan of `fires` over every integer ns (as long as the grid and
`fires` agree to within the slack: measured 1.2e-15 of the terms' size, the slack is 1e-12).
Chunks double from FIRST_CHUNK cells to CHUNK_CELLS; past that, the step doubles (FAR_TIERS
times, at most CAP / ||A - GC||), which makes the far part of a long search cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np

from .. import triggering as trg
from ..config import AgentConfig
from ..dynamics import Propagator
from .st_local import _powers

if TYPE_CHECKING:
    from .predict_math import Firing, Held, Neighbours, Own, Predictor

__all__ = ["SCAN_STEP", "CrossingSearch"]

#: Default coarse scan step in seconds (rounded to the nearest power of two ns, capped at
#: CAP / max(||A - GC||, ||Mxu||)).
SCAN_STEP = 2e-6
#: Cells of the largest precomputed chunk, and of the first chunk of a search (chunks double;
#: after a full chunk, the step doubles, up to FAR_TIERS times: the far part of a long search).
CHUNK_CELLS = 4096
FIRST_CHUNK = 512
FAR_TIERS = 3
#: Sub-cells per refinement level; cells of at most FINAL_NS ns are resolved instant by instant.
SUBDIVIDE = 32
FINAL_NS = 64
#: Relative round-off slack of the grid against `fires`, in units of the size of the terms a
#: watched vector is computed from (their disagreement was measured at <= 1.2e-15 of it).
SLACK = 1e-12
#: Every coarse step is at most CAP / max(||A - GC||, ||Mxu||) (the factors e^{||.|| w} of the
#: cell bound stay near 1).
CAP = 0.1


# ------------------------------------------------------------------ precomputed tables
@dataclass(frozen=True)
class _Grid:
    """``cells`` cells of ``step_ns`` from a start: the maps to its ``cells + 1`` points, laid
    out so that one product gives every point component-major: (Y^T @ QY)[c, i*(cells+1) + k] is
    component i of e^{Mxu k step} Y[:, c], and (E @ QE)[i*(cells+1) + k] of e^{F k step} E."""

    cells: int
    step_ns: int
    QY: np.ndarray         # (n+m, (n+m)(cells+1))
    QE: np.ndarray         # (n, n(cells+1))
    peak_Y: float          # max_k ||e^{Mxu k step}||_F: the growth of a state along the grid
    peak_E: float          # max_k ||e^{F k step}||_F


def _grid(PY: np.ndarray, PE: np.ndarray, step_ns: int) -> _Grid:
    """The `_Grid` of the powers PY[k] = e^{Mxu k step}, PE[k] = e^{F k step}, k = 0..cells."""
    r, n = PY.shape[1], PE.shape[1]
    return _Grid(PY.shape[0] - 1, step_ns,
                 np.ascontiguousarray(PY.transpose(2, 1, 0)).reshape(r, -1),
                 np.ascontiguousarray(PE.transpose(2, 1, 0)).reshape(n, -1),
                 float(np.sqrt(np.einsum("kij,kij->k", PY, PY).max())),
                 float(np.sqrt(np.einsum("kij,kij->k", PE, PE).max())))


@dataclass(frozen=True)
class _Level:
    """The sub-grid of one flagged cell of ``cell_ns``; ``final``: its points are every ns."""

    cell_ns: int
    grid: _Grid
    final: bool


def _norms(A: np.ndarray, B: np.ndarray, C: np.ndarray, G: np.ndarray) -> dict[str, float]:
    """The matrix norms of the cell bound: ||Mxu||, ||F||, ||[A^2, AB]||, ||F^2||, ||C F^2||, ||C||."""
    n, m = B.shape
    F = A - G @ C
    Mxu = np.zeros((n + m, n + m))
    Mxu[:n, :n] = A
    Mxu[:n, n:] = B
    return {"Mxu": float(np.linalg.norm(Mxu, 2)), "F": float(np.linalg.norm(F, 2)),
            "A2": float(np.linalg.norm((Mxu @ Mxu)[:n], 2)), "F2": float(np.linalg.norm(F @ F, 2)),
            "CF2": float(np.linalg.norm(C @ F @ F, 2)), "C": float(np.linalg.norm(C, 2))}


class _Tables:
    """The grid maps of one (A, B, C, G) and coarse step (ns, a power of two), shared by every
    Predictor of those matrices: chunk grids of up to CHUNK_CELLS cells, and the sub-grids of the
    refinement down to single ns."""

    def __init__(self, prop: Propagator, n: int, m: int, step_ns: int) -> None:
        r = n + m
        self.step_ns = step_ns
        self.chunk = CHUNK_CELLS

        def blocks(dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
            T = prop.transition(dt_ns)
            return T[:r, :r].copy(), T[r:, r:].copy()

        PY, PE = blocks(step_ns)
        PYs, PEs = _powers(PY, self.chunk), _powers(PE, self.chunk)    # e^{M k step}, k = 0..chunk
        #: main grids by number of cells (powers of two up to the chunk)
        self.grids: dict[int, _Grid] = {}
        k = 1
        while k <= self.chunk:
            self.grids[k] = _grid(PYs[:k + 1], PEs[:k + 1], step_ns)
            k *= 2
        self.levels: list[_Level] = []
        cell = step_ns
        while cell > 1:
            sub = 1 if cell <= FINAL_NS else max(1, cell // SUBDIVIDE)
            mats = [blocks(j * sub) for j in range(cell // sub + 1)]
            self.levels.append(_Level(cell, _grid(np.array([a for a, _ in mats]),
                                                  np.array([b for _, b in mats]), sub), sub == 1))
            cell = sub


def _frob(M: np.ndarray) -> float:
    """The Frobenius norm (an upper bound of the spectral norm)."""
    return math.sqrt(float(np.einsum("ij,ij->", M, M)))


_TABLES: dict[tuple, _Tables] = {}


def _tables_for(prop: Propagator, cfg: AgentConfig, step_ns: int) -> _Tables:
    key = tuple(np.asarray(x, dtype=float).tobytes() + bytes(str(np.shape(x)), "ascii")
                for x in (cfg.A, cfg.B, cfg.C, cfg.G)) + (step_ns,)
    t = _TABLES.get(key)
    if t is None:
        t = _TABLES[key] = _Tables(prop, cfg.n, cfg.B.shape[1], step_ns)
    return t


def _tiers(scan_step: float, fastest: float) -> list[int]:
    """The coarse steps of a search in ns: ``scan_step`` to the nearest power of two, then up to
    FAR_TIERS doublings for the far part of a long search; all at most CAP / fastest."""
    cap_ns = max(1, int(CAP / fastest * 1e9)) if fastest > 0 else 1 << 40
    step = 1 << max(0, round(math.log2(max(1.0, scan_step * 1e9))))
    while step > cap_ns and step > 1:
        step >>= 1
    steps = [step]
    while len(steps) <= FAR_TIERS and steps[-1] * 2 <= cap_ns:
        steps.append(steps[-1] * 2)
    return steps


# ------------------------------------------------------------------ one search's constants
@dataclass
class _Live:
    """The conditions of one search, as coefficients of the grid signals, and ``fires``, the
    exact test at one instant of the predictor searched (`Predictor.fires`).

    The live conditions are rows ||a|| - k ||p~|| >= delta with a one of (d, e = p_held - p~,
    w = C E - eps_w) (``rows`` indexes them in that order): push (d, c, delta_0), relative push
    (d, 0, c P + delta_0), (13) (e, mu_e, 0), (14) (w, mu_E, 0)."""

    W: float                      # sum of the weights of the neighbours heard from
    p_held: np.ndarray
    eps_w: np.ndarray             # eps_k (stale) or 0 (literal): w = C E - eps_w
    rows: np.ndarray              # per live condition: 0 (d), 1 (e) or 2 (w)
    k: np.ndarray                 # per live condition: the factor of ||p~||
    delta: np.ndarray             # per live condition: the constant threshold
    fires: Callable[[int], Firing]
    stats: dict[str, int]         # cells scanned, refinements, `fires` calls (counted here)
    thr: np.ndarray | None = None  # delta - slack, set per chunk


class CrossingSearch:
    """The rigorous first instant at which a `Predictor`'s push or control condition holds.

    Holds what depends on the matrices and the step alone: the matrix norms of the cell bound
    and the grid tables of every coarse step (``tiers``, shared by every search of the same
    (A, B, C, G) and step). ``scan_step``: the coarse step in seconds (a power of two ns at most
    this; it changes the cost, not the result).
    """

    def __init__(self, cfg: AgentConfig, prop: Propagator, scan_step: float = SCAN_STEP) -> None:
        self.prop = prop
        self.n, self.m = prop.n, prop.m
        self.C = np.asarray(cfg.C, dtype=float)
        self.q = self.C.shape[0]
        nm = _norms(np.asarray(cfg.A, float), np.asarray(cfg.B, float), self.C, np.asarray(cfg.G, float))
        self.norm_Mxu, self.norm_F, self.cA2 = nm["Mxu"], nm["F"], nm["A2"]
        self.nF2, self.nCF2, self.norm_C = nm["F2"], nm["CF2"], nm["C"]
        self.tiers = [_tables_for(prop, cfg, st) for st in _tiers(scan_step, max(nm["Mxu"], nm["F"]))]
        #: the coarse step of the search in ns (``scan_step`` to a power of two)
        self.step_ns = self.tiers[0].step_ns

    def first(self, pred: Predictor, t_ns: int, end: int, own: Own, pushed: Held,
              nbrs: Neighbours, stats: dict[str, int]) -> tuple[int, Firing] | None:
        """The first t' in (t, end] at which push or control of ``pred`` holds (silence is not
        searched), and what holds then; ``stats`` counts the work."""
        n, m = self.n, self.m
        r = n + m
        held = [(w, h) for w, h in nbrs if h is not None]
        # The Mxu columns at t: [x~_i; u_c,i], the neighbours heard from, the own last push.
        cols = [own.s0[:r]]
        for _, h in held:
            cols.append(np.concatenate((h.z, h.u_c)))
        cols.append(np.concatenate((pushed.z, pushed.u_c)))
        ages = [t_ns - own.t0_ns] + [t_ns - h.s_ns for _, h in held] + [t_ns - pushed.s_ns]
        if min(ages) < 0:
            raise ValueError(f"next_instant at {t_ns} ns before a segment start or a push")
        # The state at t, and the size of what its computation involved (round-off scale): a
        # column is T(age) col, E is T_E(age) E0.
        Y0 = np.empty((r, len(cols)))
        hist = np.empty(len(cols))
        for k, (col, age) in enumerate(zip(cols, ages)):
            if age == 0:
                Y0[:, k], hist[k] = col, trg.norm(col)
            else:
                Tm = self.prop.transition(age)[:r, :r]
                Y0[:, k], hist[k] = Tm @ col, _frob(Tm) * trg.norm(col)
        if ages[0] == 0:
            E0, hist_E = own.s0[r:], trg.norm(own.s0[r:])
        else:
            Tm = self.prop.transition(ages[0])[r:, r:]
            E0, hist_E = Tm @ own.s0[r:], _frob(Tm) * trg.norm(own.s0[r:])
        W = float(sum(w for w, _ in held))
        V = np.zeros((len(cols), 2))        # column 0: p~ (z part), column 1: d (z part)
        V[0, 0] = -W
        for k, (w, _) in enumerate(held, start=1):
            V[k, 0] = w
        V[0, 1], V[-1, 1] = 1.0, -1.0
        absV = np.abs(V)

        # Conditions that can never hold: a watched vector that is exactly zero for ever.
        zero_own = not own.s0.any()
        zero_p = not held or (zero_own and not any(c.any() for c in cols))
        zero_d = zero_own and not cols[-1].any()
        eps_w = own.eps_k if pred.reading_14 == "stale" else np.zeros_like(own.eps_k)
        zero_E = not own.s0[r:].any()
        P = pred.p_floor(nbrs)
        live = []                          # (row, k, delta, scale index)
        if held and not zero_d:   # the push test, once a neighbour is heard (see `fires`)
            live.append((0, pred.c, pred.delta_0, 0))
            if pred.relative and math.isfinite(P):
                live.append((0, 0.0, pred.c * P + pred.delta_0, 1))
        if held and not (zero_p and not own.p_held.any()):   # control: once a neighbour is heard
            live.append((1, pred.mu_e, 0.0, 2))
        if held and not (zero_E and not eps_w.any()):
            live.append((2, pred.mu_E, 0.0, 3))
        if not live:
            return None
        s = _Live(W=W, p_held=np.asarray(own.p_held, dtype=float), eps_w=eps_w,
                  rows=np.array([x[0] for x in live]), k=np.array([x[1] for x in live]),
                  delta=np.array([x[2] for x in live]),
                  fires=lambda t: pred.fires(t, own, pushed, nbrs), stats=stats)
        which = [x[3] for x in live]
        norm_pheld = trg.norm(s.p_held)
        norm_epsw = trg.norm(eps_w)
        c_rel = pred.c * P + pred.delta_0 if math.isfinite(P) else 0.0

        YV0 = Y0 @ V
        sc_p0, sc_d0 = float(hist @ absV[:, 0]), float(hist @ absV[:, 1])
        T = t_ns
        cells = FIRST_CHUNK
        tier = 0
        while T < end:
            tab = self.tiers[tier]
            w_ns = tab.step_ns
            need = -(-(end - T) // w_ns)
            k = min(cells, tab.chunk)
            while k > 1 and k // 2 >= need:           # the smallest power of two that covers it
                k //= 2
            if cells >= tab.chunk and tier + 1 < len(self.tiers):
                tier += 1                             # far from t: coarser steps
            else:
                cells *= 2
            grid = tab.grids[k]
            # Each chunk starts from the state at t by one exact map (no accumulation).
            if T == t_ns:
                YV, E, gY, gE = YV0, E0, 1.0, 1.0
            else:
                Tm = self.prop.transition(T - t_ns)
                TY, TE = Tm[:r, :r], Tm[r:, r:]
                YV, E, gY, gE = TY @ YV0, TE @ E0, _frob(TY), _frob(TE)
            out = (YV.T @ grid.QY).reshape(2, r, k + 1)
            Eg = (E @ grid.QE).reshape(n, k + 1)
            nE2 = np.einsum("ij,ij->j", Eg, Eg)
            # Round-off slack: the size of what the values of each watched vector involve.
            gY *= grid.peak_Y
            gE *= grid.peak_E * hist_E
            sc_p = sc_p0 * gY + W * gE
            sc_d = sc_d0 * gY + gE
            slack = SLACK * np.array([sc_d + pred.c * sc_p + pred.delta_0, sc_d + c_rel,
                                      sc_p + norm_pheld + pred.mu_e * sc_p,
                                      self.norm_C * gE + norm_epsw + pred.mu_E * sc_p])
            s.thr = (s.delta - slack[which])[:, None]
            stats["cells"] += k
            for i in self._cells(s, out, Eg, nE2, w_ns * 1e-9):
                Ti = T + int(i) * w_ns
                if Ti >= end:
                    break
                hit = self._refine(s, tab, Ti, out[:, :, i].T, Eg[:, i], 0, end)
                if hit is not None:
                    return hit
            T += k * w_ns
        return None

    def _refine(self, s: _Live, tab: _Tables, T: int, YV: np.ndarray, E: np.ndarray, level: int,
                end: int) -> tuple[int, Firing] | None:
        """The first instant in (T, T + cell] (and <= end) of a flagged cell starting at T, where
        the combinations are ``YV`` (n+m, 2) and the estimation error ``E``."""
        lv = tab.levels[level]
        g = lv.grid
        n = self.n
        r = n + self.m
        s.stats["refined"] += 1
        out = (YV.T @ g.QY).reshape(2, r, g.cells + 1)
        Eg = (E @ g.QE).reshape(n, g.cells + 1)
        if lv.final:
            for i in self._points(s, out, Eg):
                t = T + int(i)
                if t > end:
                    return None
                s.stats["fires"] += 1
                f = s.fires(t)
                if f.push or f.control is not None:
                    return t, f
            return None
        nE2 = np.einsum("ij,ij->j", Eg, Eg)
        for i in self._cells(s, out, Eg, nE2, g.step_ns * 1e-9):
            Ti = T + int(i) * g.step_ns
            if Ti >= end:
                return None
            hit = self._refine(s, tab, Ti, out[:, :, i].T, Eg[:, i], level + 1, end)
            if hit is not None:
                return hit
        return None

    def _vectors(self, s: _Live, out: np.ndarray, Eg: np.ndarray) -> np.ndarray:
        """The watched vectors on the grid, component-major: Z (4, max(n, q), points) holds
        p~, d, e = p_held - p~ and w = C E - eps_w (zero-padded)."""
        n, q = self.n, self.q
        Z = np.empty((4, max(n, q), Eg.shape[1]))
        Zp = Z[0, :n]
        np.multiply(Eg, s.W, out=Zp)
        Zp += out[0, :n]
        np.subtract(out[1, :n], Eg, out=Z[1, :n])
        np.subtract(s.p_held[:, None], Zp, out=Z[2, :n])
        Zw = Z[3, :q]
        np.matmul(self.C, Eg, out=Zw)
        Zw -= s.eps_w[:, None]
        if q != n:
            Z[:3, n:] = 0.0
            Z[3, q:] = 0.0
        return Z

    def _points(self, s: _Live, out: np.ndarray, Eg: np.ndarray) -> np.ndarray:
        """Sub-grid points 1.. at which some live condition is within the slack of holding."""
        Z = self._vectors(s, out[:, :, 1:], Eg[:, 1:])
        N = np.sqrt(np.einsum("kip,kip->kp", Z, Z))                       # (4, points)
        ok = (N[1:][s.rows] - s.k[:, None] * N[0] >= s.thr).any(0)
        return np.nonzero(ok)[0] + 1

    def _cells(self, s: _Live, out: np.ndarray, Eg: np.ndarray, nE2: np.ndarray,
               h: float) -> np.ndarray:
        """Cells (between consecutive grid points, width h s) whose upper bound of some
        condition is not below -slack: the only ones that may hold an instant that fires.

        On a cell, a watched vector is within R = h^2/8 sup||a''|| of the segment between its end
        values, whose norm is at most the larger end norm and at least
        (||a_0|| + ||a_1|| - ||a_1 - a_0||) / 2."""
        Z = self._vectors(s, out, Eg)
        N = np.sqrt(np.einsum("kip,kip->kp", Z, Z))                       # (4, points)
        D = Z[0, :, 1:] - Z[0, :, :-1]
        nD = np.sqrt(np.einsum("ip,ip->p", D, D))
        X = np.empty((3, nD.size))                                        # ||Y v_p||, ||Y v_d||, ||E||
        oc = out[:, :, :-1]
        np.einsum("kip,kip->kp", oc, oc, out=X[:2])
        X[2] = nE2[:-1]
        np.sqrt(X, out=X)
        h8 = h * h / 8.0
        aY = h8 * self.cA2 * math.exp(self.norm_Mxu * h)
        gE = h8 * math.exp(self.norm_F * h)
        aE = gE * self.nF2
        # remainders of p~ (and e), d, w: R = coef @ X
        coef = np.array([[aY, 0.0, s.W * aE], [0.0, aY, aE], [0.0, 0.0, gE * self.nCF2]])
        R = coef @ X
        lo_p = 0.5 * (N[0, :-1] + N[0, 1:] - nD) - R[0]
        np.maximum(lo_p, 0.0, out=lo_p)
        hi = np.maximum(N[1:, :-1], N[1:, 1:])                            # d, e, w
        hi[0] += R[1]
        hi[1] += R[0]
        hi[2] += R[2]
        flag = (hi[s.rows] - s.k[:, None] * lo_p >= s.thr).any(0)
        return np.nonzero(flag)[0]
