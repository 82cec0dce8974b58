"""Figures of a run computed from its telemetry and events: settling times, inter-event times."""

from __future__ import annotations

import numpy as np


def formation_spread(Z: np.ndarray) -> float:
    """D = max_ij ||z_i - z_j|| over the rows z_i of Z (N x n)."""
    diff = Z[:, None, :] - Z[None, :, :]
    return float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", diff, diff))))


def settling_time(t: np.ndarray, D: np.ndarray, level: float) -> float | None:
    """The first grid time after which D stays <= ``level`` to the end; None if it never does.

    t and D are on the recording grid, in increasing time.
    """
    above = np.nonzero(D > level)[0]
    if above.size == 0:
        return float(t[0])
    last = above[-1]
    if last + 1 >= t.size:
        return None
    return float(t[last + 1])


def settling_report(t: np.ndarray, D: np.ndarray) -> dict:
    """Settling times at 5 % and 2 % of D(0) and of the peak of D (docs/paper.md, "Settling time")."""
    if t.size == 0:
        return {}
    D0, peak = float(D[0]), float(np.max(D))
    return {
        "D0": D0, "D_peak": peak, "t_peak": float(t[int(np.argmax(D))]), "D_final": float(D[-1]),
        "settling_5pct_D0": settling_time(t, D, 0.05 * D0),
        "settling_2pct_D0": settling_time(t, D, 0.02 * D0),
        "settling_5pct_peak": settling_time(t, D, 0.05 * peak),
        "settling_2pct_peak": settling_time(t, D, 0.02 * peak),
    }
