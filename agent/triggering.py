"""The paper's trigger rules as pure functions over numpy vectors (equation numbers are the paper's).

- combined measurement p_i (2),
- the event-triggered conditions (13) and (14) in both readings of (14) (docs/paper.md),
- the self-triggered instants T1 (56) and T2 (59), with the clamp (50) applied to the vector p_j.

Nothing here knows about processes, time units or the wire; the agent core calls these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, NamedTuple

import numpy as np

#: Condition names are the paper's equation numbers; "init" (`agent.records.COND_INIT`) is the
#: sample every agent takes at t=0.
COND_13 = "13"
COND_14 = "14"
COND_55 = "55"
COND_58 = "58"


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector (spectral norm is used for matrices elsewhere).

    The square root of the BLAS dot product (`ndarray.dot`, as `np.dot` computes it at twice the
    overhead): not ``math.hypot``, nor a Python sum of squares, which round differently."""
    try:
        return math.sqrt(v.dot(v))
    except AttributeError:  # not an array
        v = np.asarray(v)
        return math.sqrt(v.dot(v))


def combined_measurement(z_i: np.ndarray, neighbours: Iterable[tuple[float, np.ndarray]]) -> np.ndarray:
    """p_i = sum_j w_ij ((x_hat_j - x_hat_i) - (h_j - h_i)) = sum_j w_ij (z_j - z_i)  (2).

    ``neighbours`` yields (w_ij, z_j) with z_j = x_hat_j - h_j; the sum runs in the order given,
    so callers pass neighbours sorted by id for a deterministic float result.
    """
    p = np.zeros(z_i.shape, z_i.dtype)   # as np.zeros_like, at a fifth of its overhead
    for w, z_j in neighbours:
        p += w * (z_j - z_i)
    return p


@dataclass(frozen=True)
class EtVerdict:
    """Outcome of one continuous-monitoring check of agent i."""

    fired_13: bool
    fired_14: bool
    norm_e: float
    norm_p: float
    norm_eps_watched: float

    @property
    def condition(self) -> str | None:
        """The condition an event is attributed to: (13) when both fire at once (docs/paper.md)."""
        if self.fired_13:
            return COND_13
        if self.fired_14:
            return COND_14
        return None


def et_check(p_now: np.ndarray, p_held: np.ndarray, eps_now: np.ndarray, eps_at_event: np.ndarray,
             mu_e: float, mu_E: float, reading_14: str = "stale") -> EtVerdict:
    """Evaluate (13) and (14) at one check.

    (13): ||e_i|| >= mu_e ||p_i(t)|| with e_i = p_i(t_k) - p_i(t) (5).
    (14), ``stale`` reading (default): ||eps_i(t) - eps_i(t_k)|| >= mu_E ||p_i(t)||, where
    eps_i(t_k) was sampled at agent i's last event; ``literal``: ||eps_i(t)|| >= mu_E ||p_i(t)||.
    A condition whose watched error is exactly zero does not fire: resampling then changes nothing
    (this only matters for p_i = 0, where ">= 0" would otherwise fire at every check).
    """
    e = p_held - p_now
    n_e = norm(e)
    n_p = norm(p_now)
    if reading_14 == "stale":
        n_w = norm(eps_now - eps_at_event)
    elif reading_14 == "literal":
        n_w = norm(eps_now)
    else:
        raise ValueError(f"reading_14 must be 'stale' or 'literal'; got {reading_14!r}")
    return EtVerdict(
        fired_13=n_e > 0.0 and n_e >= mu_e * n_p,
        fired_14=n_w > 0.0 and n_w >= mu_E * n_p,
        norm_e=n_e, norm_p=n_p, norm_eps_watched=n_w,
    )


def clamp_neighbour(p_i: np.ndarray, p_j: np.ndarray, kappa: float) -> np.ndarray:
    """Clamp (50) applied to the vector: if ||p_j|| >= kappa ||p_i||, scale p_j to length kappa ||p_i||."""
    return _clamp(p_j, kappa * norm(p_i))


def _clamp(p_j: np.ndarray, limit: float, n_j: float | None = None) -> np.ndarray:
    """p_j scaled to length ``limit`` if it is at least that long (and not zero); ``n_j``:
    ||p_j|| when the caller has it already."""
    if n_j is None:
        n_j = norm(p_j)
    if n_j >= limit and n_j > 0.0:
        return p_j * (limit / n_j)
    return p_j


@dataclass(frozen=True)
class StNorms:
    """The matrix norms the self-triggered rule needs (spectral norms, from the design)."""

    norm_A: float        # ||A||
    norm_AGC: float      # ||A - GC||
    norm_aBBP: float     # ||alpha B B^T P||
    norm_G: float        # ||G||


def phi_1(p_i: np.ndarray, eps_i: np.ndarray, neighbours: Iterable[tuple[float, np.ndarray, np.ndarray]],
          kappa: float, nm: StNorms, norm_p: float | None = None,
          norms_j: list[float] | None = None) -> float:
    """Phi_1 of (49)/(52): ||A|| ||p_i|| + sum_j w_ij (||aBB^TP|| ||p_i - p_j|| + ||G|| ||eps_i - eps_j||).

    ``neighbours`` yields (w_ij, p_j, eps_j): p_j as j holds it in its control, clamped by (50),
    and eps_j at its current value (docs/paper.md, "What a neighbour reports"). ``norm_p``:
    ||p_i|| when the caller has it already; ``norms_j``: likewise the ||p_j||, in order.
    """
    n_i = norm(p_i) if norm_p is None else norm_p
    total = nm.norm_A * n_i
    limit = kappa * n_i
    aBBP, G, sqrt = nm.norm_aBBP, nm.norm_G, math.sqrt
    for k, (w, p_j, eps_j) in enumerate(neighbours):
        n_j = norm(p_j) if norms_j is None else norms_j[k]
        pj = p_j * (limit / n_j) if n_j >= limit and n_j > 0.0 else p_j   # _clamp
        d, de = p_i - pj, eps_i - eps_j
        total += w * (aBBP * sqrt(d.dot(d)) + G * sqrt(de.dot(de)))      # norm, inlined
    return total


def st_T1(norm_p: float, phi1: float, mu_e: float, norm_A: float) -> float:
    """T1 of (56): (1/||A||) ln(1 + mu_e ||A|| ||p_i|| / ((1 + mu_e) Phi_1)); its limit for ||A|| = 0.

    Infinite when Phi_1 = 0 (then p_i = 0 and nothing bounds the next instant from (55)).
    """
    if phi1 <= 0.0:
        return math.inf
    r = mu_e * norm_p / ((1.0 + mu_e) * phi1)
    if norm_A == 0.0:
        return r
    return math.log1p(norm_A * r) / norm_A


def st_T2(norm_p: float, norm_eps: float, mu_e: float, mu_E: float, norm_AGC: float) -> float:
    """T2 of (59): mu_E ||p_i|| / ((1 + mu_e) ||A - GC|| ||eps_i||); infinite when eps_i = 0."""
    denom = (1.0 + mu_e) * norm_AGC * norm_eps
    if denom <= 0.0:
        return math.inf
    return mu_E * norm_p / denom


class StSchedule(NamedTuple):
    """The next instant of a self-triggered agent and the condition it will be attributed to
    (a named tuple: made at every event, at a third of a frozen dataclass's cost)."""

    T1: float
    T2: float
    dt: float
    condition: str


def st_schedule(T1: float, T2: float) -> StSchedule:
    """t_{k+1} = t_k + min(T1, T2); the event is attributed to (55) if T1 <= T2, else (58)."""
    if T1 <= T2:
        return StSchedule(T1, T2, T1, COND_55)
    return StSchedule(T1, T2, T2, COND_58)


def seconds_to_step_ns(dt: float, cap_ns: int) -> int:
    """A positive step in integer ns for a bound ``dt`` in seconds: floored (never later than the
    bound allows), at least 1 ns (virtual time always advances), at most ``cap_ns``."""
    if not math.isfinite(dt) or dt * 1e9 >= cap_ns:
        return cap_ns
    return max(1, int(math.floor(dt * 1e9)))
