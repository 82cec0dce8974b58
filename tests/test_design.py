"""The design of the paper scenario against the paper's numbers, and the report's verdicts."""

from __future__ import annotations

import json
import math
import time
import tomllib
from importlib import resources

import numpy as np
import pytest

from orchestrator.design import care, design, require_runnable
from orchestrator.design_report import format_report
from orchestrator.errors import ScenarioError
from orchestrator.scenario import load_scenario, scenario_from_dict

PAPER_P = [[0.2188, 0, -0.0095], [0, 0.1091, 0], [-0.0095, 0, 0.2180]]
PAPER_K = [[2.1879, 0, -0.0947], [0, 2.1818, 0], [-0.0947, 0, 2.1797]]


@pytest.fixture(scope="module")
def paper():
    return load_scenario()


@pytest.fixture(scope="module")
def d(paper):
    return design(paper)


def raw_paper() -> dict:
    return tomllib.loads((resources.files("orchestrator") / "scenarios" / "paper.toml").read_text())


def test_p_and_k_match_paper(d):
    np.testing.assert_allclose(d.P, PAPER_P, atol=3e-4)
    np.testing.assert_allclose(d.K, PAPER_K, atol=3e-4)
    np.testing.assert_allclose(d.P, d.P.T)
    assert not d.P.flags.writeable


def test_numbers(d):
    assert d.lambda_2 == pytest.approx(2 - math.sqrt(2), abs=1e-9)
    assert d.lambda_N == pytest.approx(3 + math.sqrt(3), abs=1e-9)
    assert d.norm_PGC == pytest.approx(582.5, abs=0.1)
    assert d.norm_AGC == pytest.approx(3249, rel=1e-3)
    assert d.peak_exp_AGC == pytest.approx(75, rel=0.02)
    assert d.a_max == pytest.approx(0.0017, abs=5e-5)
    assert d.M1 == pytest.approx(69.5, abs=0.1)
    assert d.M1 == pytest.approx(-1 + d.delta * 0.12 / 2 + 0.12 * d.norm_PGC)
    assert d.M2 == pytest.approx(d.delta / 0.24)
    assert d.M3 == pytest.approx(d.lambda_N * d.norm_Cplus * d.norm_Chat + d.norm_Cplus * d.norm_PGC / 0.12)
    assert d.norm_Cplus == pytest.approx(1 / math.sqrt(2))
    assert (d.mu_e, d.mu_E, d.mu_source) == (0.45, 0.06, "given")
    assert math.isnan(d.mu_e_derived) and math.isnan(d.mu_E_derived)
    assert d.runnable
    eig = sorted(z.real for z in d.eig_AGC)
    assert eig == pytest.approx([-10, -10, -9], abs=1e-3)


def test_zeno_bounds(d):
    nA, nAGC = d.norm_A, d.norm_AGC
    assert nA == pytest.approx(1 + math.sqrt(2))  # ||[[1,0,0],[0,2,0],[-2,0,1]]|| = 1 + sqrt 2
    tau = 0.01
    assert d.omega_1 == pytest.approx(math.log(1 + (1 - tau) * tau / (nA * (-tau**2 + tau + 2))) / nA)
    assert d.omega_2 == pytest.approx(1 / (nAGC * (1 - tau)))
    assert d.omega_4 == pytest.approx(1 / (nAGC * 1.45))
    phi2 = lambda deg: nA + deg * (d.norm_aBBP + d.norm_G * 0.06 / 0.55) * 4  # noqa: E731
    w = lambda deg: math.log(1 + 0.45 * nA / (1.45 * phi2(deg))) / nA  # noqa: E731
    assert d.omega_3_per_agent[1] == pytest.approx(w(3))  # agent 2: degree 3 (chord 2-6)
    assert d.omega_3_per_agent[0] == pytest.approx(w(2))
    assert d.omega_3 == pytest.approx(w(3))


def test_verdicts_for_paper(d):
    held = {c.name: c.held for c in d.checks}
    for name in ("Assumption 1: graph connected", "Assumption 2: (A, B) stabilisable",
                 "Assumption 2: (C, A) observable", "A - GC Hurwitz", "0 < beta < 2 lambda_2",
                 "gamma >= lambda_N", "(12) holds", "P > 0", "m1 + m2 = 1", "0 < tau < 0.5",
                 "0 < sigma < 0.5", "C full row rank"):
        assert held[name] is True, name
    for name in ("(30) range of a", "M1 < 0", "m1 range", "m2 range", "mu_e given vs derived",
                 "mu_E given vs derived"):
        assert held[name] is False, name
    assert "a < 0.0017 required, a = 0.12 given" in d.check("(30) range of a").detail
    assert "+69.5" in d.check("M1 < 0").detail
    assert "2 lambda_2 = 1.1716" in d.check("0 < beta < 2 lambda_2").detail


def test_report(d):
    text = format_report(d)
    assert "0.2188" in text and "-0.0095" in text and "2.1879" in text and "-0.0947" in text
    assert "0.5858" in text and "4.7321" in text and "582.5" in text
    assert "[VIOLATED] (30) range of a" in text
    assert "[ok]       0 < beta < 2 lambda_2" in text
    assert "omega_3" in text and "imaginary" in text
    assert sum(line.lstrip().startswith(("[ok]", "[VIOLATED]", "[n/a]")) for line in text.splitlines()) == len(d.checks)
    assert text.splitlines()[-1] == "18 conditions: 12 hold, 6 violated, 0 not applicable."
    data = d.to_dict()
    json.dumps(data, allow_nan=False)
    assert data["M1"] == pytest.approx(69.5, abs=0.1) and data["mu_e_derived"] is None


def test_fast(paper):
    # CPU time, not wall time: on a loaded machine the wall clock measures the other work
    # (0.65 s wall at load average 20 for about 0.1 s of CPU); 2 s of CPU is 20 times the cost.
    t0 = time.process_time()
    design(paper)
    assert time.process_time() - t0 < 2.0


def test_care_solves_riccati():
    A = np.array([[0, 1], [-2, 3.0]])
    B = np.array([[0], [1.0]])
    Q = np.eye(2)
    R = np.array([[2.0]])
    X = care(A, B, Q, R)
    res = A.T @ X + X @ A - X @ B @ np.linalg.solve(R, B.T) @ X + Q
    np.testing.assert_allclose(res, 0, atol=1e-10)
    assert np.all(np.linalg.eigvals(A - B @ np.linalg.solve(R, B.T) @ X).real < 0)
    with pytest.raises(ValueError, match="rows"):
        care(A, np.ones((3, 1)), Q, R)


def test_derived_thresholds_when_30_holds():
    data = raw_paper()
    del data["thresholds"]["mu_e"], data["thresholds"]["mu_E"]
    data["thresholds"]["a"] = 0.001
    s = scenario_from_dict(data)
    d = design(s)
    assert d.mu_source == "derived" and d.runnable
    M1 = -1 + d.delta * 0.001 / 2 + 0.001 * d.norm_PGC
    assert d.M1 == pytest.approx(M1) and M1 < 0
    assert d.mu_e == pytest.approx(math.sqrt(-0.5 * M1 / d.M2))
    assert d.mu_E == pytest.approx(math.sqrt(-0.5 * M1 / d.M3))
    assert d.check("(30) range of a").held and d.check("M1 < 0").held
    assert d.check("mu_e given vs derived").held is None
    assert d.omega_3 is not None and d.omega_4 == pytest.approx(1 / (d.norm_AGC * (1 + d.mu_e)))
    require_runnable(d)


def test_unresolvable_thresholds_refused_at_run():
    data = raw_paper()
    del data["thresholds"]["mu_e"], data["thresholds"]["mu_E"]  # a = 0.12: M1 > 0, imaginary
    d = design(scenario_from_dict(data))
    assert d.mu_source == "unresolved" and not d.runnable and d.omega_3 is None
    assert d.check("mu_e given vs derived").held is False
    assert "imaginary" in d.mu_note
    format_report(d)  # still reports
    with pytest.raises(ScenarioError) as info:
        require_runnable(d)
    assert info.value.problems[0][0] == "thresholds"


def test_violated_theorem_conditions_are_reported_not_raised():
    data = raw_paper()
    data["control"]["beta"] = 2.0   # > 2 lambda_2
    data["control"]["gamma"] = 1.0  # < lambda_N
    data["thresholds"]["tau"] = 0.7
    data["thresholds"]["m2"] = 0.4
    d = design(scenario_from_dict(data))
    for name in ("0 < beta < 2 lambda_2", "gamma >= lambda_N", "0 < tau < 0.5", "m1 + m2 = 1"):
        assert d.check(name).held is False, name
    assert d.check("(12) holds").held is True  # P still solves (32) for these beta, gamma


def test_missing_optional_parameters_are_n_a():
    data = raw_paper()
    data["thresholds"] = {"mu_e": 0.45, "mu_E": 0.06}
    d = design(scenario_from_dict(data))
    assert d.M1 is None and d.omega_1 is None and d.omega_2 is None
    assert d.omega_3 is not None and d.omega_4 is not None
    assert d.check("(30) range of a").held is None and d.check("m1 range").held is None
    text = format_report(d)
    assert "[n/a]" in text
    # nine conditions cannot be checked without a, m1, m2, tau, sigma: not "all hold"
    assert text.count("[n/a]") == 9
    assert text.splitlines()[-1] == "18 conditions: 9 hold, 0 violated, 9 not applicable."


# ---- the linear-system helpers (orchestrator.lti) against hand-derived values -------------

def test_pbh_finds_the_unobservable_eigenvalue():
    from orchestrator.lti import is_observable, obsv, rank, unobservable_modes

    # eig A = -1, -2; the eigenvector (1, -1) of -1 has C v = 0: [A + I; C] has rank 1
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    C = np.array([[1.0, 1.0]])
    np.testing.assert_array_equal(obsv(A, C), [[1, 1], [-2, -2]])  # [C; CA]
    assert rank(obsv(A, C)) == 1 and not is_observable(A, C)
    assert unobservable_modes(A, C) == pytest.approx([-1.0])
    assert unobservable_modes(A, C, unstable_only=True) == []
    C2 = np.array([[1.0, 0.0]])
    assert is_observable(A, C2) and unobservable_modes(A, C2) == []


def test_pbh_finds_the_uncontrollable_eigenvalue():
    from orchestrator.lti import is_stabilisable, uncontrollable_modes

    B = np.array([[0.0], [1.0]])
    unstable = np.diag([1.0, -1.0])   # the mode 1 has no input and is unstable
    assert uncontrollable_modes(unstable, B) == pytest.approx([1.0])
    assert not is_stabilisable(unstable, B)
    stable = np.diag([-1.0, 1.0])     # the mode -1 has no input and decays
    assert uncontrollable_modes(stable, B) == [] and is_stabilisable(stable, B)
    assert uncontrollable_modes(stable, B, unstable_only=False) == pytest.approx([-1.0])


def test_place_observer_by_hand():
    from orchestrator.lti import char_poly, place_observer, places_poles, sorted_eigvals

    # A - GC = [[-g1, 1], [-g2, 0]]: det(sI - (A - GC)) = s^2 + g1 s + g2 = (s + 2)(s + 3)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    C = np.array([[1.0, 0.0]])
    G = place_observer(A, C, [-2, -3])
    np.testing.assert_allclose(G, [[5.0], [6.0]], rtol=1e-12)
    np.testing.assert_allclose(char_poly(A - G @ C), [1.0, 5.0, 6.0], rtol=1e-12)
    assert sorted_eigvals(A - G @ C) == pytest.approx((-3.0, -2.0))
    assert places_poles(A - G @ C, [-3, -2]) and not places_poles(A - G @ C, [-2, -2])
    # the paper's G places (s + 9)(s + 10)^2, a repeated pole
    Ap = np.array([[1.0, 0, 0], [0, 2, 0], [-2, 0, 1]])
    Cp = np.array([[0.0, 1, 1]])
    Gp = place_observer(Ap, Cp, [-9, -10, -10])
    np.testing.assert_allclose(Gp, [[605], [1584], [-1551]], rtol=1e-9)
    assert places_poles(Ap - Gp @ Cp, [-9, -10, -10])
    # complex poles with two outputs: eig(A - GC) are the requested ones
    A3 = np.array([[0, 1, 0], [0, 0, 1], [-1, -2, -3.0]])
    C3 = np.array([[1, 0, 0], [0, 1, 0.0]])
    want = np.array([-4, -3 + 2j, -3 - 2j])
    G3 = place_observer(A3, C3, want)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A3 - G3 @ C3)),
                               np.sort_complex(want), atol=1e-8)
    with pytest.raises(ValueError, match="not observable"):
        place_observer(np.diag([1.0, 2.0]), np.array([[1.0, 0.0]]), [-1, -2])


def test_fmt_complex_and_rank():
    from orchestrator.lti import fmt_complex, rank

    assert fmt_complex(-9.0) == "-9" and fmt_complex(complex(-1, 2)) == "-1+2j"
    assert fmt_complex(complex(-1.5, -0.25)) == "-1.5-0.25j"
    assert fmt_complex(-9.99996) == "-9.99996"
    assert fmt_complex(complex(-9.99996, 1e-5), digits=4, real_tol=1e-4) == "-10"
    assert fmt_complex(complex(-9.99996, 1e-5)) == "-9.99996+1e-05j"
    assert rank(np.array([[0, 1, 1], [0, 2, 2.0]])) == 1 and rank(np.eye(3)) == 3
