"""The formation check over arrays (orchestrator.formation.formation_grid_clear) against the
pointwise one: the same verdict and message on feasible, infeasible, wrong and failing
formations, and the array evaluation of every function of the language against the scalar one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.expressions import parse, parse_vector
from agent.expressions.language import FUNCTIONS
from orchestrator.formation import (
    _ARRAY_FUNCTIONS, Formation, _array_eval, check_formation, check_formation_pointwise,
    formation_grid_clear,
)

#: A double integrator x1' = x2, x2' = u: I - B B^+ = diag(1, 0).
DI_A = np.array([[0.0, 1.0], [0.0, 0.0]])
DI_B = np.array([[0.0], [1.0]])
#: The paper's model (Section 4): B is invertible, every formation is feasible.
P_A = np.array([[1.0, 0, 0], [0, 2, 0], [-2, 0, 1]])
P_B = np.diag([10.0, 20, 10])


def _f(h, h_dot, A=DI_A, B=DI_B, N=5, v=None):
    return Formation.build(parse_vector(h), parse_vector(h_dot),
                           None if v is None else parse_vector(v), N, A, B)


CIRCLE = ["5*cos(t + 2*pi*(i-1)/N)", "5*sin(t + 2*pi*(i-1)/N)", "-5*cos(t + 2*pi*(i-1)/N)"]
CIRCLE_DOT = ["-5*sin(t + 2*pi*(i-1)/N)", "5*cos(t + 2*pi*(i-1)/N)", "5*sin(t + 2*pi*(i-1)/N)"]

#: (formation, cleared by the array check)
CASES = {
    "circle, paper model": (_f(CIRCLE, CIRCLE_DOT, P_A, P_B, N=40), True),
    "double integrator, feasible": (_f(["cos(t + i)", "-sin(t + i)"], ["-sin(t + i)", "-cos(t + i)"]), True),
    "explicit v of (15)": (_f(["cos(t + i)", "-sin(t + i)"], ["-sin(t + i)", "-cos(t + i)"],
                              v=["-cos(t + i)"]), True),
    "fast and long": (_f(["sin(300*t)", "300*cos(300*t)"], ["300*cos(300*t)", "-90000*sin(300*t)"]), True),
    "infeasible": (_f(["sin(t)", "0"], ["cos(t)", "0"]), False),
    "wrong h_dot sign": (_f(["cos(t)", "-sin(t)"], ["-sin(t)", "cos(t)"]), False),
    "wrong explicit v": (_f(["cos(t + i)", "-sin(t + i)"], ["-sin(t + i)", "-cos(t + i)"],
                            v=["cos(t + i)"]), False),
    "sqrt of a negative": (_f(["sqrt(t - 0.5)", "0"], ["0.5/sqrt(t - 0.5)", "0"]), False),
    "log of zero at t = 0": (_f(["log(t)", "0"], ["1/t", "0"]), False),
    "division by zero at agent 3": (_f(["1/(i - 3)", "0"], ["0", "0"]), False),
    "overflow": (_f(["exp(1000*t)", "0"], ["1000*exp(1000*t)", "0"]), False),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_array_and_pointwise_checks_agree(name):
    formation, clear = CASES[name]
    assert formation_grid_clear(formation, 1.5) is clear
    pointwise = check_formation_pointwise(formation, 1.5, h_dot_given=True)
    assert (pointwise is None) is clear
    assert check_formation(formation, 1.5, h_dot_given=True) == pointwise


def test_problem_messages_are_the_pointwise_ones():
    field_, value, text = check_formation(CASES["infeasible"][0], 1.0, h_dot_given=False)
    assert (field_, value) == ("formation.h", ["sin(t)", "0"])
    assert "at agent 1, t = 0 is [1. 0.]" in text
    field_, _, text = check_formation(CASES["division by zero at agent 3"][0], 1.0, h_dot_given=True)
    assert field_ == "formation.h" and "cannot be evaluated" in text and "i=3" in text


def test_every_function_of_the_language_has_an_array_form():
    assert set(_ARRAY_FUNCTIONS) == set(FUNCTIONS)


@pytest.mark.parametrize("text", [
    "sin(t*i)", "cos(t - i)", "tan(t/4)", "asin(t/2)", "acos(t/2)", "atan(t*N)", "atan2(t, i)",
    "sinh(t)", "cosh(t)", "tanh(t)", "exp(t)", "log(1 + t)", "log(1 + t, 2 + i)", "sqrt(t + i)",
    "abs(t - 1)", "Abs(1 - t)", "sign(t - 1)", "min(t, 1, i/4)", "max(t, 1, i/4)",
    "(t + 1)**2.5", "-t**3 + 2", "+t / (i + N)",
])
def test_array_evaluation_matches_the_scalar_one(text):
    expr = parse(text)
    t = np.linspace(0.0, 1.9, 39)[None, :]
    i = np.arange(1.0, 5.0)[:, None]
    got = np.broadcast_to(_array_eval(expr.tree, t, i, 4.0), (4, 39))
    want = np.array([[expr.evaluate(float(tk), int(ik), 4) for tk in t[0]] for ik in i[:, 0]])
    np.testing.assert_allclose(got, want, rtol=4 * np.finfo(float).eps, atol=1e-300)
    assert math.isfinite(float(np.max(np.abs(got))))
