"""Exact propagation of one agent's plant (1) and observer (3) between its events.

Between two events of agent i the input is u_i = alpha K p_i(t_k) + v_i(t) (4), with p_i(t_k)
held. Two changes of variables make the propagation exact for *any* feasible formation, without
integrating v_i(t) at all:

- x~ = x - h. Because v_i satisfies (15), B v_i = h_dot_i - A h_i, so
  x~' = A x~ + B u_c with the constant u_c = alpha K p_i(t_k).
- E = x - x_hat (6). By (10), E' = (A - GC) E, whatever the input.

Both are linear time-invariant over a segment, so one matrix exponential of the block matrix

    M = [[A, B, 0], [0, 0, 0], [0, 0, A - GC]]    (size 2n + m)

gives e^{A dt}, int_0^dt e^{As} ds B and e^{(A-GC) dt} at once (Van Loan). No eigendecomposition
of A - GC is used: it has a defective double eigenvalue and is strongly non-normal, and scipy's
`expm` (Pade approximant with scaling and squaring) handles it to machine accuracy.

The state at any time in a segment is a function of the segment's start state and the elapsed
time alone; exponentials are cached by the elapsed time in integer nanoseconds, so the periodic
checks of the event-triggered baseline cost one matrix product after the first.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

NS_PER_S = 1_000_000_000


def _expm(m: np.ndarray) -> np.ndarray:
    # Imported on first use: scipy.linalg costs ~0.2 s to import, and an agent process should be
    # ready to answer its first command before it needs it.
    from scipy.linalg import expm

    return expm(m)


@dataclass(frozen=True)
class SegmentMaps:
    """The three maps of one elapsed time dt: x~(t0+dt) = phi x~ + gamma u_c, E(t0+dt) = psi E."""

    phi: np.ndarray
    gamma: np.ndarray
    psi: np.ndarray


class Propagator:
    """Exact segment maps for one (A, B, C, G), cached by elapsed time in nanoseconds."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, G: np.ndarray,
                 cache_size: int = 4096) -> None:
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        C = np.asarray(C, dtype=float)
        G = np.asarray(G, dtype=float)
        n, m = B.shape
        self.n, self.m = n, m
        M = np.zeros((2 * n + m, 2 * n + m))
        M[:n, :n] = A
        M[:n, n:n + m] = B
        M[n + m:, n + m:] = A - G @ C
        self._M = M
        self._cache: OrderedDict[int, SegmentMaps] = OrderedDict()
        self._cache_size = cache_size
        eye = np.eye(n)
        self._identity = SegmentMaps(eye, np.zeros((n, m)), eye)

    def maps(self, dt_ns: int) -> SegmentMaps:
        """The segment maps for an elapsed time of ``dt_ns`` nanoseconds (>= 0)."""
        if dt_ns == 0:
            return self._identity
        if dt_ns < 0:
            raise ValueError(f"elapsed time must be >= 0 ns; got {dt_ns}")
        cached = self._cache.get(dt_ns)
        if cached is not None:
            self._cache.move_to_end(dt_ns)
            return cached
        n, m = self.n, self.m
        F = _expm(self._M * (dt_ns / NS_PER_S))
        maps = SegmentMaps(F[:n, :n].copy(), F[:n, n:n + m].copy(), F[n + m:, n + m:].copy())
        self._cache[dt_ns] = maps
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return maps

    def propagate(self, xt0: np.ndarray, E0: np.ndarray, u_c: np.ndarray,
                  dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(x~, E) after ``dt_ns`` from (xt0, E0) under the constant input part ``u_c``."""
        if dt_ns == 0:
            return xt0, E0
        mp = self.maps(dt_ns)
        return mp.phi @ xt0 + mp.gamma @ u_c, mp.psi @ E0
