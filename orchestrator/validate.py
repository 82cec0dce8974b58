"""Small validators of scenario values, each adding what is wrong to a shared :class:`Problems`.

A validator returns the clean value, or None after adding ``(field, value, expected)`` to the
collector, so that a loader can go on and report every problem of a file at once (see
:func:`orchestrator.scenario.load_scenario`). Field names are dotted paths (``model.B``,
``observer.poles[1]``; list indices 0-based as in the file).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "Problem",
    "Problems",
    "cols",
    "is_finite",
    "is_number",
    "integer",
    "matrix",
    "poles",
    "readonly",
    "real",
    "rows",
]

#: One problem: the field (a dotted path), its value, and what was expected.
Problem = tuple[str, object, str]

_NOT_FINITE = "expected a finite number (not NaN or inf, |x| < 1.8e308)"


class Problems:
    """The problems found so far; true when there is at least one."""

    def __init__(self) -> None:
        self.items: list[Problem] = []

    def add(self, field_: str, value: object, expected: str) -> None:
        self.items.append((field_, value, expected))

    def extend(self, problems) -> None:
        for field_, value, expected in problems:
            self.add(field_, value, expected)

    def __bool__(self) -> bool:
        return bool(self.items)


def is_number(x: object) -> bool:
    """An int or float, not a bool."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def is_finite(x: object) -> bool:
    """math.isfinite that is False (not OverflowError) for an int beyond the float range."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def real(p: Problems, name: str, value: object, *, positive: bool = False) -> float | None:
    """A finite number (> 0 with ``positive``) as a float."""
    if not is_number(value):
        p.add(name, value, f"expected a number; got {type(value).__name__}")
        return None
    if not is_finite(value):
        p.add(name, value, _NOT_FINITE)
        return None
    if positive and value <= 0:
        p.add(name, value, "expected a number > 0")
        return None
    return float(value)


def integer(p: Problems, name: str, value: object, least: int = 0) -> int | None:
    """An int (not a bool) >= ``least``."""
    if isinstance(value, bool) or not isinstance(value, int):
        p.add(name, value, f"expected an integer; got {type(value).__name__}")
        return None
    if value < least:
        p.add(name, value, f"expected an integer >= {least}")
        return None
    return value


def matrix(p: Problems, name: str, value: object) -> np.ndarray | None:
    """A list of rows of finite numbers -> 2-D float array, or None (problems added)."""
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(r, list) for r in value)
    ):
        hint = ""
        if isinstance(value, list) and value and all(is_number(x) for x in value):
            hint = f" (for one row write [{value!r}]; for one column [[x], [y], ...])"
        p.add(name, value, "expected a non-empty list of rows, each a list of numbers" + hint)
        return None
    width = len(value[0])
    ok = True
    if width == 0:
        p.add(f"{name}[0]", value[0], "expected a non-empty row")
        return None
    for r, row in enumerate(value):
        if len(row) != width:
            p.add(
                f"{name}[{r}]", row,
                f"has {len(row)} entries; expected {width} (the length of {name}[0])",
            )
            ok = False
            continue
        for c, x in enumerate(row):
            if not is_number(x):
                p.add(f"{name}[{r}][{c}]", x, f"expected a number; got {type(x).__name__}")
                ok = False
            elif not is_finite(x):
                p.add(f"{name}[{r}][{c}]", x, _NOT_FINITE)
                ok = False
    if not ok:
        return None
    return np.array(value, dtype=float)


def poles(p: Problems, name: str, value: object, n: int | None) -> tuple | None:
    """A list of ``n`` poles with negative real part, each a real or an [re, im] pair, complex
    ones in conjugate pairs -> a tuple of floats and complex numbers."""
    if not isinstance(value, list) or not value:
        p.add(name, value, "expected a list of n reals or [re, im] pairs")
        return None
    out: list = []
    ok = True
    for k, v in enumerate(value):
        if is_number(v):
            if not is_finite(v):
                p.add(f"{name}[{k}]", v, "expected a finite number")
                ok = False
            else:
                out.append(float(v))
        elif (isinstance(v, list) and len(v) == 2 and all(is_number(x) for x in v)
              and all(is_finite(x) for x in v)):
            out.append(float(v[0]) if v[1] == 0 else complex(v[0], v[1]))
        else:
            p.add(f"{name}[{k}]", v, "expected a real number or an [re, im] pair")
            ok = False
    if not ok:
        return None
    if n is not None and len(out) != n:
        p.add(name, value, f"has {len(out)} poles; expected {n} (the order of A)")
        return None
    for k, z in enumerate(out):
        if complex(z).real >= 0:
            p.add(f"{name}[{k}]", value[k], "expected a pole with negative real part")
            ok = False
    cplx = sorted((z for z in out if isinstance(z, complex)), key=lambda z: (z.real, z.imag))
    conj = sorted((z.conjugate() for z in cplx), key=lambda z: (z.real, z.imag))
    if not np.allclose(np.array(cplx, dtype=complex), np.array(conj, dtype=complex)):
        p.add(name, value, "complex poles must come in conjugate pairs")
        ok = False
    return tuple(out) if ok else None


def readonly(a: np.ndarray) -> np.ndarray:
    """A float64 copy of ``a`` that cannot be written to."""
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def rows(k: int) -> str:
    """``1 row``, ``2 rows``."""
    return f"{k} row" + ("" if k == 1 else "s")


def cols(k: int) -> str:
    """``1 column``, ``2 columns``."""
    return f"{k} column" + ("" if k == 1 else "s")
