"""Exact propagation of one agent's plant (1) and observer (3) between its events.

Between two events of agent i the input is u_i = alpha K p_i(t_k) + v_i(t) (4), with p_i(t_k)
held. Two changes of variables make the propagation exact for *any* feasible formation, without
integrating v_i(t) at all:

- x~ = x - h. Because v_i satisfies (15), B v_i = h_dot_i - A h_i, so
  x~' = A x~ + B u_c with the constant u_c = alpha K p_i(t_k).
- E = x - x_hat (6). By (10), E' = (A - GC) E, whatever the input.

Both are linear time-invariant over a segment, so one matrix exponential of the block matrix

    M = [[A, B, 0], [0, 0, 0], [0, 0, A - GC]]    (size 2n + m)

maps the stacked state s = [x~; u_c; E] over an elapsed time dt: s(t0 + dt) = e^{M dt} s(t0); it
holds e^{A dt}, int_0^dt e^{As} ds B and e^{(A-GC) dt} at once (Van Loan). No eigendecomposition
of A - GC is used: it has a defective double eigenvalue and is strongly non-normal, and scipy's
`expm` (Pade approximant with scaling and squaring) handles it to machine accuracy.

Elapsed times are integer nanoseconds, and e^{M(a+b)} = e^{Ma} e^{Mb} exactly. So the map of any
dt is the product of the maps of its base-64 digits, dt = sum_k d_k 64^k ns: one `expm` per
(digit, place) ever needed (at most 63 per place, computed on first use and kept), then 2-4
products of (2n+m)-square matrices per new dt instead of an `expm`, at the accuracy of one `expm`
(relative error <= 3e-12 against a 40-digit reference up to dt = 0.3 s, tests/test_dynamics.py).
The product of the two lowest digits (4096 values of dt mod 4096 ns) is kept too, shared by the
propagators of one M while any lives: the product of a dt's digits starts with it, in the same
order, so it saves one product per dt exactly.
Full maps are also cached by dt, so the periodic checks of the event-triggered baseline cost one
matrix-vector product after the first.

Products use `ndarray.dot`: the same BLAS calls as ``@`` (the same floats), at half its overhead
on these small operands.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

NS_PER_S = 1_000_000_000
#: Bits per digit of the elapsed time in ns: 64 maps per place, 5 places cover 1.07 s.
DIGIT_BITS = 6
_DIGIT_MASK = (1 << DIGIT_BITS) - 1
#: The two lowest digits, whose products are kept (`Propagator._low`).
_LOW_BITS = 2 * DIGIT_BITS
_LOW_MASK = (1 << _LOW_BITS) - 1


#: Per M: place k -> [e^{M d 64^k ns} for digit d] (None: not computed yet).
_DIGIT_TABLES: dict[tuple, list[list[np.ndarray | None]]] = {}


class _LowProducts(dict):
    """dt mod 4096 (not 0) -> the product of the maps of its two digits, for one M."""


_LOW_TABLES: weakref.WeakValueDictionary[tuple, _LowProducts] = weakref.WeakValueDictionary()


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
        key = (M.shape, M.tobytes())
        # dt -> e^{M dt}, bounded: it starts over when full (the maps of the current segments
        # are computed again, at a few products each)
        self._cache: dict[int, np.ndarray] = {}
        self._cache_size = cache_size
        # place k: digit d -> e^{M d 64^k ns}; shared by every propagator of the same M in this
        # process (the agents of an in-process run), as the maps depend on M alone
        self._digits = _DIGIT_TABLES.setdefault(key, [])
        lows = _LOW_TABLES.get(key)
        if lows is None:
            lows = _LOW_TABLES[key] = _LowProducts()
        self._lows = lows
        self._identity = np.eye(2 * n + m)
        self._identity.flags.writeable = False

    def _digit(self, place: int, d: int) -> np.ndarray:
        digits = self._digits
        while len(digits) <= place:
            digits.append([None] * (1 << DIGIT_BITS))
        table = digits[place]
        F = table[d]
        if F is None:
            F = _expm(self._M * ((d << (DIGIT_BITS * place)) / NS_PER_S))
            table[d] = F
        return F

    def _low(self, low: int) -> np.ndarray:
        """The product of the maps of the digits of ``low`` (1 <= low < 4096), lowest first."""
        F = self._lows.get(low)
        if F is None:
            d0, d1 = low & _DIGIT_MASK, low >> DIGIT_BITS
            if not d1:
                F = self._digit(0, d0)
            elif not d0:
                F = self._digit(1, d1)
            else:
                F = self._digit(0, d0).dot(self._digit(1, d1))
            self._lows[low] = F
        return F

    def transition(self, dt_ns: int) -> np.ndarray:
        """e^{M dt} for an elapsed time of ``dt_ns`` nanoseconds (>= 0): s(t0+dt) = F s(t0).
        The product of its digits' maps, lowest place first (the two lowest as one kept product)."""
        cache = self._cache
        F = cache.get(dt_ns)
        if F is not None:
            return F
        if dt_ns <= 0:
            if dt_ns == 0:
                return self._identity
            raise ValueError(f"elapsed time must be >= 0 ns; got {dt_ns}")
        low = dt_ns & _LOW_MASK
        if low:
            F = self._lows.get(low)
            if F is None:
                F = self._low(low)
        rest = dt_ns >> _LOW_BITS
        if rest:
            digits = self._digits
            place = 2
            while rest:
                d = rest & _DIGIT_MASK
                if d:
                    try:
                        D = digits[place][d]
                    except IndexError:
                        D = None
                    if D is None:
                        D = self._digit(place, d)
                    F = D if F is None else F.dot(D)
                rest >>= DIGIT_BITS
                place += 1
        if len(cache) >= self._cache_size:
            cache.clear()
        cache[dt_ns] = F
        return F

    def maps(self, dt_ns: int) -> SegmentMaps:
        """The segment maps (blocks of `transition`) for an elapsed time of ``dt_ns`` ns (>= 0)."""
        F = self.transition(dt_ns)
        n, m = self.n, self.m
        return SegmentMaps(F[:n, :n], F[:n, n:n + m], F[n + m:, n + m:])

    def stack(self, xt0: np.ndarray, E0: np.ndarray, u_c: np.ndarray) -> np.ndarray:
        """The stacked state [x~; u_c; E] that `transition` maps."""
        return np.concatenate((xt0, u_c, E0))

    def propagate_stacked(self, s0: np.ndarray, dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(x~, E) after ``dt_ns`` from the stacked state ``s0`` (see `stack`)."""
        n = self.n
        if dt_ns == 0:
            return s0[:n], s0[n + self.m:]
        F = self._cache.get(dt_ns)
        s = (self.transition(dt_ns) if F is None else F).dot(s0)
        return s[:n], s[n + self.m:]

    def propagate(self, xt0: np.ndarray, E0: np.ndarray, u_c: np.ndarray,
                  dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(x~, E) after ``dt_ns`` from (xt0, E0) under the constant input part ``u_c``."""
        if dt_ns == 0:
            return xt0, E0
        return self.propagate_stacked(self.stack(xt0, E0, u_c), dt_ns)
