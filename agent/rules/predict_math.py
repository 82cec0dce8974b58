"""The math of the rule ``predict``: neighbours predict x_hat_j between messages; pure functions.

In the coordinates z = x_hat - h (h the formation), agent j's estimate obeys

    z_j' = A z_j + B u_c,j + G eps_j,    u_c,j = alpha K p_j(t_k) (4), held between j's events,

with eps_j = C E_j and E_j' = (A - GC) E_j (10) (`agent.dynamics`: x~' = A x~ + B u_c and
z = x~ - E). A neighbour that last heard from j at s (z_j(s) and u_c,j, a `Held`) predicts

    z_pred(t) = Phi(t - s) z_j(s) + Gamma(t - s) u_c,j,    Phi = e^{A dt}, Gamma = int_0^dt e^{A tau} B,

the x~ blocks of `Propagator.transition`. The only part it cannot predict is the observer
innovation G eps_j, j's own signal, so j knows its neighbours' error about it exactly:

    d_j(t) = z_j(t) - z_j_pred(t),    d' = A d + G C E_j + B (u_c,j now - u_c,j pushed).

Agent i runs, on its predictions of its neighbours, p~_i(t) = sum_j w_ij (z_j_pred(t) - z_i(t))
(the measurement (2) with predictions), and fires

- a *push* (it sends z_i, u_c,i to its neighbours) when ||d_i(t)|| >= c ||p~_i(t)|| + delta_0
  (``relative``: c min(||p~_i||, min_j ||p_j(t_k)||) + delta_0), d_i != 0;
- a *control* event on (13), ||p_i(t_k) - p~_i(t)|| >= mu_e ||p~_i(t)||, or on (14),
  ||eps_i(t) - eps_i(t_k)|| >= mu_E ||p~_i(t)|| (stale reading; literal: ||eps_i(t)||), exactly as
  `agent.triggering.et_check` decides them (attributed to (13) when both; a watched error of exactly
  zero does not fire);
- a *silence* push when max_silence > 0 and t - s_i >= max_silence (s_i: its last push).

`Predictor.next_instant` finds the first integer ns at which any of these holds, rigorously.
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
times, at most CAP / ||A - GC||), which makes the far part of a long search cheap. The silence
instant is a closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .. import triggering as trg
from ..config import AgentConfig
from ..dynamics import Propagator
from .st_local import _powers as powers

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


# ------------------------------------------------------------------ the data
@dataclass(frozen=True)
class Held:
    """What a neighbour holds of a sender since its push at ``s_ns``: its z and u_c then."""

    s_ns: int
    z: np.ndarray          # z = x_hat - h of the sender at s
    u_c: np.ndarray        # the sender's alpha K p_sender(t_k), held at s
    p_norm: float          # ||p_sender(t_k)|| it held at s


@dataclass(frozen=True)
class Own:
    """Agent i's own segment: the stacked [x~; u_c; E] at ``t0_ns`` (`Propagator.stack`)."""

    t0_ns: int
    s0: np.ndarray
    p_held: np.ndarray     # p_i(t_k), the p of the control law (4)
    eps_k: np.ndarray      # eps_i(t_k), for the stale reading of (14)


@dataclass(frozen=True)
class Firing:
    """What holds at one instant: a push, a control event ("13" / "14" / None), a silence push."""

    push: bool = False
    control: str | None = None
    silence: bool = False
    details: dict = field(default_factory=dict)

    @property
    def fired(self) -> bool:
        """Whether anything holds."""
        return self.push or self.control is not None or self.silence

    def __bool__(self) -> bool:
        return self.fired


EMPTY = Firing()

Neighbours = Sequence[tuple[float, "Held | None"]]


# ------------------------------------------------------------------ precomputed tables
_powers = powers   # [I, P, ..., P^count], by doubling (shared with st-local's search)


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
class _Search:
    """The conditions of one `next_instant` call, as coefficients of the grid signals.

    The live conditions are rows ||a|| - k ||p~|| >= delta with a one of (d, e = p_held - p~,
    w = C E - eps_w) (``rows`` indexes them in that order): push (d, c, delta_0), relative push
    (d, 0, c P + delta_0), (13) (e, mu_e, 0), (14) (w, mu_E, 0)."""

    W: float                      # sum of the weights of the neighbours heard from
    p_held: np.ndarray
    eps_w: np.ndarray             # eps_k (stale) or 0 (literal): w = C E - eps_w
    rows: np.ndarray              # per live condition: 0 (d), 1 (e) or 2 (w)
    k: np.ndarray                 # per live condition: the factor of ||p~||
    delta: np.ndarray             # per live condition: the constant threshold
    thr: np.ndarray = None        # delta - slack, set per chunk


class Predictor:
    """Predictions, triggering conditions and the rigorous first firing instant of ``predict``.

    ``c``, ``delta_0``: the push threshold c ||p~_i(t)|| + delta_0 (``relative``: c min(||p~_i||,
    min_j p_norm_j) + delta_0); ``max_silence_ns``: a push at the latest that long after the last
    one (0: never); ``scan_step``: the coarse grid step in seconds of `next_instant` (a power of two
    ns at most this; it changes the cost, not the result). mu_e, mu_E and reading_14 come from
    ``cfg``. ``prop``: the Propagator to share (default: a new one of cfg's matrices).
    """

    def __init__(self, cfg: AgentConfig, c: float, delta_0: float, max_silence_ns: int,
                 relative: bool, scan_step: float = SCAN_STEP, *,
                 prop: Propagator | None = None) -> None:
        if not (math.isfinite(c) and c >= 0):
            raise ValueError(f"c = {c!r}: expected a finite number >= 0")
        if not (math.isfinite(delta_0) and delta_0 >= 0):
            raise ValueError(f"delta_0 = {delta_0!r}: expected a finite number >= 0")
        if isinstance(max_silence_ns, bool) or not isinstance(max_silence_ns, int) or max_silence_ns < 0:
            raise ValueError(f"max_silence_ns = {max_silence_ns!r}: expected an integer >= 0")
        if not (math.isfinite(scan_step) and scan_step > 0):
            raise ValueError(f"scan_step = {scan_step!r}: expected a number > 0")
        if cfg.reading_14 not in ("stale", "literal"):
            raise ValueError(f"reading_14 must be 'stale' or 'literal'; got {cfg.reading_14!r}")
        self.cfg = cfg
        self.c = float(c)
        self.delta_0 = float(delta_0)
        self.max_silence_ns = max_silence_ns
        self.relative = bool(relative)
        self.mu_e = float(cfg.mu_e)
        self.mu_E = float(cfg.mu_E)
        self.reading_14 = cfg.reading_14
        self.prop = prop if prop is not None else Propagator(cfg.A, cfg.B, cfg.C, cfg.G, cache_size=16384)
        self.n, self.m = self.prop.n, self.prop.m
        self.C = np.asarray(cfg.C, dtype=float)
        nm = _norms(np.asarray(cfg.A, float), np.asarray(cfg.B, float), self.C, np.asarray(cfg.G, float))
        self.norm_Mxu, self.norm_F, self.cA2 = nm["Mxu"], nm["F"], nm["A2"]
        self.nF2, self.nCF2, self.norm_C = nm["F2"], nm["CF2"], nm["C"]
        self.q = self.C.shape[0]
        self.tiers = [_tables_for(self.prop, cfg, st) for st in _tiers(scan_step, max(nm["Mxu"], nm["F"]))]
        #: the coarse step of the search in ns (``scan_step`` to a power of two)
        self.step_ns = self.tiers[0].step_ns
        #: counters of the last `next_instant` (cells scanned, refinements, `fires` calls)
        self.stats = {"cells": 0, "refined": 0, "fires": 0}

    # ------------------------------------------------------------------ signals
    def z_pred(self, held: Held, t_ns: int) -> np.ndarray:
        """z_pred(t) = Phi(t - s) z(s) + Gamma(t - s) u_c: the model without the innovation."""
        n, m = self.n, self.m
        F = self.prop.transition(t_ns - held.s_ns)
        return F[:n, :n] @ held.z + F[:n, n:n + m] @ held.u_c

    def own_state(self, own: Own, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(x~, E) of agent i at t."""
        if t_ns < own.t0_ns:
            raise ValueError(f"state at {t_ns} ns before its segment start {own.t0_ns} ns")
        return self.prop.propagate_stacked(own.s0, t_ns - own.t0_ns)

    def own_z(self, own: Own, t_ns: int) -> np.ndarray:
        """z_i(t) = x_hat_i - h_i = x~_i - E_i."""
        xt, E = self.own_state(own, t_ns)
        return xt - E

    def eps(self, own: Own, t_ns: int) -> np.ndarray:
        """eps_i(t) = C E_i(t), the output estimation error."""
        return self.C @ self.own_state(own, t_ns)[1]

    def p_tilde(self, own: Own, nbrs: Neighbours, t_ns: int, z_i: np.ndarray | None = None) -> np.ndarray:
        """p~_i(t) = sum_j w_ij (z_j_pred(t) - z_i(t)) over the neighbours heard from (None: no
        term), in the order given: (2) on predictions, as `triggering.combined_measurement`."""
        if z_i is None:
            z_i = self.own_z(own, t_ns)
        return trg.combined_measurement(z_i, [(w, self.z_pred(h, t_ns)) for w, h in nbrs if h is not None])

    def d(self, own: Own, pushed: Held, t_ns: int) -> np.ndarray:
        """d_i(t) = z_i(t) - z_pred(t) of its own last push: what its neighbours get wrong."""
        return self.own_z(own, t_ns) - self.z_pred(pushed, t_ns)

    def p_floor(self, nbrs: Neighbours) -> float:
        """min_j p_norm_j over the neighbours heard from (inf if none)."""
        return min((h.p_norm for _, h in nbrs if h is not None), default=math.inf)

    def threshold(self, norm_p_tilde: float, nbrs: Neighbours) -> float:
        """The push threshold c ||p~|| + delta_0 (relative: c min(||p~||, min_j p_norm_j) + delta_0)."""
        if self.relative:
            return self.c * min(norm_p_tilde, self.p_floor(nbrs)) + self.delta_0
        return self.c * norm_p_tilde + self.delta_0

    # ------------------------------------------------------------------ the conditions at t
    def fires(self, t_ns: int, own: Own, pushed: Held, nbrs: Neighbours) -> Firing:
        """The conditions at exactly t: push, control ((13) before (14), `et_check`), silence."""
        xt, E = self.own_state(own, t_ns)
        z_i = xt - E
        p_t = self.p_tilde(own, nbrs, t_ns, z_i)
        d = z_i - self.z_pred(pushed, t_ns)
        n_d = trg.norm(d)
        n_p = trg.norm(p_t)
        thr = self.threshold(n_p, nbrs)
        v = trg.et_check(p_t, own.p_held, self.C @ E, own.eps_k, self.mu_e, self.mu_E, self.reading_14)
        silence = self.max_silence_ns > 0 and t_ns - pushed.s_ns >= self.max_silence_ns
        # p~ is a measurement, and the scale of the push test, only once a neighbour has been
        # heard from: before that (under a network, at the start) neither a control event nor a
        # push on d, or (14) against ||p~|| = 0 would fire at every ns, and d against delta_0 alone
        heard = any(h is not None for _, h in nbrs)
        return Firing(push=heard and n_d > 0.0 and n_d >= thr, control=v.condition if heard else None,
                      silence=silence,
                      details={"norm_d": n_d, "threshold": thr, "norm_e": v.norm_e,
                               "norm_p_tilde": n_p, "norm_eps_watched": v.norm_eps_watched})

    # ------------------------------------------------------------------ the first instant
    def silence_instant(self, t_ns: int, pushed: Held) -> int | None:
        """The first t' > t at which the silence push holds (None: max_silence is 0)."""
        if self.max_silence_ns <= 0:
            return None
        return max(t_ns + 1, pushed.s_ns + self.max_silence_ns)

    def next_instant(self, t_ns: int, own: Own, pushed: Held, nbrs: Neighbours,
                     horizon_ns: int) -> tuple[int, Firing]:
        """The first integer t' in (t, horizon] at which `fires` holds, and what holds then;
        (horizon + 1, an empty Firing) if there is none. Equal to a scan of every integer ns."""
        self.stats = {"cells": 0, "refined": 0, "fires": 0}
        if t_ns >= horizon_ns:
            return horizon_ns + 1, EMPTY
        t_sil = self.silence_instant(t_ns, pushed)
        end = horizon_ns if t_sil is None or t_sil > horizon_ns else t_sil - 1
        if end > t_ns:
            hit = self._search(t_ns, end, own, pushed, nbrs)
            if hit is not None:
                return hit
        if t_sil is not None and t_sil <= horizon_ns:
            self.stats["fires"] += 1
            return t_sil, self.fires(t_sil, own, pushed, nbrs)
        return horizon_ns + 1, EMPTY

    def _search(self, t_ns: int, end: int, own: Own, pushed: Held,
                nbrs: Neighbours) -> tuple[int, Firing] | None:
        """The first t' in (t, end] at which push or control holds (silence is not searched)."""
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
        eps_w = own.eps_k if self.reading_14 == "stale" else np.zeros_like(own.eps_k)
        zero_E = not own.s0[r:].any()
        P = self.p_floor(nbrs)
        live = []                          # (row, k, delta, scale index)
        if held and not zero_d:   # the push test, once a neighbour is heard (see `fires`)
            live.append((0, self.c, self.delta_0, 0))
            if self.relative and math.isfinite(P):
                live.append((0, 0.0, self.c * P + self.delta_0, 1))
        if held and not (zero_p and not own.p_held.any()):   # control: once a neighbour is heard
            live.append((1, self.mu_e, 0.0, 2))
        if held and not (zero_E and not eps_w.any()):
            live.append((2, self.mu_E, 0.0, 3))
        if not live:
            return None
        s = _Search(W=W, p_held=np.asarray(own.p_held, dtype=float), eps_w=eps_w,
                    rows=np.array([x[0] for x in live]), k=np.array([x[1] for x in live]),
                    delta=np.array([x[2] for x in live]))
        which = [x[3] for x in live]
        norm_pheld = trg.norm(s.p_held)
        norm_epsw = trg.norm(eps_w)
        c_rel = self.c * P + self.delta_0 if math.isfinite(P) else 0.0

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
            slack = SLACK * np.array([sc_d + self.c * sc_p + self.delta_0, sc_d + c_rel,
                                      sc_p + norm_pheld + self.mu_e * sc_p,
                                      self.norm_C * gE + norm_epsw + self.mu_E * sc_p])
            s.thr = (s.delta - slack[which])[:, None]
            self.stats["cells"] += k
            for i in self._cells(s, out, Eg, nE2, w_ns * 1e-9):
                Ti = T + int(i) * w_ns
                if Ti >= end:
                    break
                hit = self._refine(s, tab, Ti, out[:, :, i].T, Eg[:, i], 0, end, own, pushed, nbrs)
                if hit is not None:
                    return hit
            T += k * w_ns
        return None

    def _refine(self, s: _Search, tab: _Tables, T: int, YV: np.ndarray, E: np.ndarray, level: int,
                end: int, own: Own, pushed: Held, nbrs: Neighbours) -> tuple[int, Firing] | None:
        """The first instant in (T, T + cell] (and <= end) of a flagged cell starting at T, where
        the combinations are ``YV`` (n+m, 2) and the estimation error ``E``."""
        lv = tab.levels[level]
        g = lv.grid
        n = self.n
        r = n + self.m
        self.stats["refined"] += 1
        out = (YV.T @ g.QY).reshape(2, r, g.cells + 1)
        Eg = (E @ g.QE).reshape(n, g.cells + 1)
        if lv.final:
            for i in self._points(s, out, Eg):
                t = T + int(i)
                if t > end:
                    return None
                self.stats["fires"] += 1
                f = self.fires(t, own, pushed, nbrs)
                if f.push or f.control is not None:
                    return t, f
            return None
        nE2 = np.einsum("ij,ij->j", Eg, Eg)
        for i in self._cells(s, out, Eg, nE2, g.step_ns * 1e-9):
            Ti = T + int(i) * g.step_ns
            if Ti >= end:
                return None
            hit = self._refine(s, tab, Ti, out[:, :, i].T, Eg[:, i], level + 1, end, own, pushed, nbrs)
            if hit is not None:
                return hit
        return None

    def _vectors(self, s: _Search, out: np.ndarray, Eg: np.ndarray) -> np.ndarray:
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

    def _points(self, s: _Search, out: np.ndarray, Eg: np.ndarray) -> np.ndarray:
        """Sub-grid points 1.. at which some live condition is within the slack of holding."""
        Z = self._vectors(s, out[:, :, 1:], Eg[:, 1:])
        N = np.sqrt(np.einsum("kip,kip->kp", Z, Z))                       # (4, points)
        ok = (N[1:][s.rows] - s.k[:, None] * N[0] >= s.thr).any(0)
        return np.nonzero(ok)[0] + 1

    def _cells(self, s: _Search, out: np.ndarray, Eg: np.ndarray, nE2: np.ndarray,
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
