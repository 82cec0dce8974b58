"""Small validators of scenario values, each adding what is wrong to a shared :class:`Problems`.

A validator returns the clean value, or None after adding ``(field, value, expected)`` to the
collector, so that a loader can go on and report every problem of a file at once (see
:func:`orchestrator.scenario.load_scenario`). Field names are dotted paths (``model.B``,
``observer.poles[1]``; list indices 0-based as in the file).
"""

from __future__ import annotations

import datetime
import math
import re

import numpy as np

__all__ = [
    "Problem",
    "Problems",
    "cols",
    "format_problem",
    "format_problems",
    "is_finite",
    "is_number",
    "integer",
    "matrix",
    "poles",
    "readonly",
    "real",
    "rows",
    "toml_text",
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
            hint = f" (for one row write [{toml_text(value)}]; for one column [[x], [y], ...])"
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


# ---- values as the user wrote them ------------------------------------------------------------

#: Problem values are shown up to this many characters (then "...").
SHOWN_CHARS = 120

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n",
            "\f": "\\f", "\r": "\\r"}


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float.__repr__(float(x))


def _toml(v: object, budget: int) -> str:
    """The TOML text of ``v``; containers stop once ``budget`` characters are written (the
    caller cuts the text anyway), so that a huge value costs no more than a small one."""
    if v is None:  # not a TOML value: nothing was given there
        return "(nothing)"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        try:
            return str(int(v))
        except ValueError:  # more digits than Python converts
            return "(an integer of thousands of digits)"
    if isinstance(v, (float, np.floating)):
        return _toml_float(float(v))
    if isinstance(v, (complex, np.complexfloating)):
        z = complex(v)
        return f"[{_toml_float(z.real)}, {_toml_float(z.imag)}]"  # as a pole is written
    if isinstance(v, str):
        return _toml_string(v[: budget + 1])
    if isinstance(v, (datetime.datetime, datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, np.ndarray):
        return _toml(v.tolist(), budget)
    if isinstance(v, dict):
        items = (f"{k if isinstance(k, str) and _BARE_KEY.fullmatch(k) else _toml_string(str(k))}"
                 f" = {_toml(x, budget)}" for k, x in v.items())
        return "{" + _joined(items, budget) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + _joined((_toml(x, budget) for x in v), budget) + "]"
    if hasattr(v, "__fspath__"):
        return _toml_string(str(v))
    return str(v)


def _joined(parts, budget: int) -> str:
    out: list[str] = []
    size = 0
    for part in parts:
        out.append(part)
        size += len(part) + 2
        if size > budget:
            out.append("...")
            break
    return ", ".join(out)


def toml_text(value: object, limit: int | None = SHOWN_CHARS) -> str:
    """``value`` as it would be written in a TOML file: strings in double quotes, true and
    false, inline arrays ``[1, 2]`` and tables ``{h = ["t", "0"]}``, nan and inf; cut to
    ``limit`` characters (ending in "...")."""
    try:
        text = _toml(value, limit if limit is not None else 1 << 62)
    except RecursionError:  # a value nested beyond reason
        text = "[...]"
    if limit is not None and len(text) > limit:
        text = text[: max(0, limit - 3)] + "..."
    return text


def format_problem(field_: str, value: object, expected: str) -> str:
    """One problem as a line: ``field = value: expected``, the value as written in TOML
    (`toml_text`); a command-line option's text as typed (``--rule = fast: ...``); and no
    value at all for something missing (``control.kappa: missing; ...``)."""
    if value is None:
        return f"{field_}: {expected}"
    if field_.startswith("-") and isinstance(value, str):
        shown = value if len(value) <= SHOWN_CHARS else value[: SHOWN_CHARS - 3] + "..."
    else:
        shown = toml_text(value)
    return f"{field_} = {shown}: {expected}"


def format_problems(problems, source: str = "scenario") -> str:
    """The message of a `ScenarioError`: ``source: N problem(s):`` and one indented
    `format_problem` line each."""
    problems = list(problems)
    lines = [f"{source}: {len(problems)} problem(s):"]
    lines += [f"  {format_problem(f, v, e)}" for f, v, e in problems]
    return "\n".join(lines)
