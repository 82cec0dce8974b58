"""Linear-system helpers shared by the scenario loader and the design: ranks, the observability
matrix, the PBH tests of Assumption 2, observer placement for (11), and printing of eigenvalues.

Plain functions over numpy arrays; none of them knows about scenarios or problems.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = [
    "char_poly",
    "fmt_complex",
    "is_observable",
    "is_stabilisable",
    "obsv",
    "place_observer",
    "places_poles",
    "rank",
    "sorted_eigvals",
    "uncontrollable_modes",
    "unobservable_modes",
]

#: An eigenvalue with Re >= -UNSTABLE_TOL counts as not asymptotically stable in the PBH tests.
UNSTABLE_TOL = 1e-12


def rank(M: np.ndarray) -> int:
    """The numerical rank of ``M`` (numpy's SVD-based default tolerance)."""
    return int(np.linalg.matrix_rank(M))


def obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The observability matrix [C; CA; ...; CA^(n-1)] of (C, A) (Assumption 2), each block the
    previous one times A. Its entries are inf when they overflow the float range."""
    n = A.shape[0]
    blocks = [C]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def is_observable(A: np.ndarray, C: np.ndarray) -> bool:
    """(C, A) observable (Assumption 2): the observability matrix has rank n."""
    return rank(obsv(A, C)) == A.shape[0]


def uncontrollable_modes(
    A: np.ndarray, B: np.ndarray, *, unstable_only: bool = True,
) -> list[complex]:
    """PBH test of (A, B): the eigenvalues lambda of A with rank [A - lambda I, B] < n.

    With ``unstable_only`` only those with Re lambda >= -UNSTABLE_TOL: (A, B) is stabilisable
    (Assumption 2) exactly when there are none.
    """
    n = A.shape[0]
    return [lam for lam in np.linalg.eigvals(A)
            if (not unstable_only or lam.real >= -UNSTABLE_TOL)
            and rank(np.hstack([A - lam * np.eye(n), B])) < n]


def is_stabilisable(A: np.ndarray, B: np.ndarray) -> bool:
    """(A, B) stabilisable (Assumption 2): no uncontrollable eigenvalue with Re >= 0."""
    return not uncontrollable_modes(A, B)


def unobservable_modes(
    A: np.ndarray, C: np.ndarray, *, unstable_only: bool = False,
) -> list[complex]:
    """PBH test of (C, A): the eigenvalues lambda of A with rank [A - lambda I; C] < n (all of
    them by default; with ``unstable_only`` those with Re lambda >= -UNSTABLE_TOL)."""
    n = A.shape[0]
    return [lam for lam in np.linalg.eigvals(A)
            if (not unstable_only or lam.real >= -UNSTABLE_TOL)
            and rank(np.vstack([A - lam * np.eye(n), C])) < n]


def sorted_eigvals(M: np.ndarray) -> tuple[complex, ...]:
    """The eigenvalues of ``M`` as Python complex numbers, sorted by (real, imaginary) part."""
    return tuple(sorted((complex(z) for z in np.linalg.eigvals(M)),
                        key=lambda z: (z.real, z.imag)))


def char_poly(M: np.ndarray) -> np.ndarray:
    """The real coefficients of det(s I - M), highest power first."""
    return np.real(np.poly(M))


def _poly_close(got: np.ndarray, want: np.ndarray) -> bool:
    return bool(np.allclose(got, want, rtol=1e-6,
                            atol=1e-8 * max(1.0, float(np.max(np.abs(want))))))


def places_poles(M: np.ndarray, poles: Iterable[complex]) -> bool:
    """The characteristic polynomial of ``M`` (e.g. A - GC) is prod (s - p) over ``poles``, to a
    relative 1e-6 on its coefficients (repeated poles are compared through the polynomial)."""
    return _poly_close(char_poly(M), np.real(np.poly(np.asarray(list(poles), dtype=complex))))


def place_observer(A: np.ndarray, C: np.ndarray, poles: Iterable[complex]) -> np.ndarray:
    """G such that eig(A - G C) = poles, the observer gain of (11).

    With one output (q = 1) this is Ackermann's formula on the dual pair, which also places
    repeated poles (the paper's G places (s+9)(s+10)^2); otherwise
    ``scipy.signal.place_poles(A.T, C.T, poles).gain_matrix.T``. Raises ValueError when the poles
    cannot be placed (or (C, A) is not observable with q = 1).
    """
    A = np.asarray(A, float)
    C = np.asarray(C, float)
    n = A.shape[0]
    poles = np.asarray(list(poles), dtype=complex)
    if C.shape[0] == 1:
        O = obsv(A, C)
        if rank(O) < n:
            raise ValueError("(C, A) is not observable")
        coeffs = np.real(np.poly(poles))
        phi = np.zeros_like(A)
        for c in coeffs:  # Horner: phi(A) = A^n + c1 A^(n-1) + ... + cn I
            phi = phi @ A + c * np.eye(n)
        e_n = np.zeros(n)
        e_n[-1] = 1.0
        G = (phi @ np.linalg.solve(O, e_n)).reshape(n, 1)
    else:
        from scipy.signal import place_poles

        result = place_poles(A.T, C.T, poles)
        G = np.asarray(result.gain_matrix).T
    want = np.real(np.poly(poles))
    got = char_poly(A - G @ C)
    if not _poly_close(got, want):
        raise ValueError(
            "placement is inaccurate: char. polynomial of A - GC is "
            f"{np.round(got, 6).tolist()}; expected {np.round(want, 6).tolist()}"
        )
    return G


def fmt_complex(z: complex, digits: int = 6, real_tol: float = 1e-12) -> str:
    """``z`` with ``digits`` significant digits: ``-9`` when |Im z| < real_tol max(1, |Re z|),
    else ``-1+2j``."""
    z = complex(z)
    if abs(z.imag) < real_tol * max(1.0, abs(z.real)):
        return f"{z.real:.{digits}g}"
    return f"{z.real:.{digits}g}{z.imag:+.{digits}g}j"
