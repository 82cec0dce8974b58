"""Trigger rules as pure functions (agent.triggering), on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent import triggering as trg


def test_combined_measurement_is_the_weighted_sum_of_formation_errors() -> None:
    z_i = np.array([1.0, 2.0, 3.0])
    p = trg.combined_measurement(z_i, [(1.0, np.array([2.0, 2.0, 2.0])), (0.5, np.array([1.0, 0.0, 5.0]))])
    # (2): sum_j w_ij (z_j - z_i) = [1, 0, -1] + 0.5 [0, -2, 2]
    np.testing.assert_allclose(p, [1.0, -1.0, 0.0])


def test_clamp_50_scales_the_vector_to_kappa_times_norm_p_i() -> None:
    p_i = np.array([0.6, 0.8, 0.0])            # ||p_i|| = 1
    big = np.array([6.0, 8.0, 0.0])            # ||p_j|| = 10 >= 3 * 1
    np.testing.assert_allclose(trg.clamp_neighbour(p_i, big, 3.0), [1.8, 2.4, 0.0])
    small = np.array([1.0, 1.0, 1.0])          # sqrt(3) < 3: unchanged
    assert trg.clamp_neighbour(p_i, small, 3.0) is small


def test_T1_T2_on_a_hand_computed_case() -> None:
    nm = trg.StNorms(norm_A=2.0, norm_AGC=3.0, norm_aBBP=10.0, norm_G=4.0)
    p_i = np.array([3.0, 4.0, 0.0])            # ||p_i|| = 5
    eps_i = np.array([1.0])
    nbrs = [(1.0, np.zeros(3), np.array([0.5]))]
    phi1 = trg.phi_1(p_i, eps_i, nbrs, kappa=3.0, nm=nm)
    # Phi_1 = ||A|| ||p_i|| + w (||aBB^TP|| ||p_i - p_j|| + ||G|| ||eps_i - eps_j||) = 10 + 50 + 2
    assert phi1 == pytest.approx(62.0)
    T1 = trg.st_T1(5.0, phi1, mu_e=0.5, norm_A=2.0)
    assert T1 == pytest.approx(0.5 * math.log(1 + 0.5 * 2 * 5 / (1.5 * 62)), rel=1e-15)  # (56)
    assert T1 == pytest.approx(0.0261838, rel=1e-5)
    T2 = trg.st_T2(5.0, 1.0, mu_e=0.5, mu_E=0.06, norm_AGC=3.0)
    assert T2 == pytest.approx(0.06 * 5 / (1.5 * 3 * 1), rel=1e-15)                   # (59)
    s = trg.st_schedule(T1, T2)
    assert (s.dt, s.condition) == (T1, "55")
    s = trg.st_schedule(0.2, T2)
    assert (s.dt, s.condition) == (T2, "58")


def test_T1_limits_and_degenerate_cases() -> None:
    # ||A|| = 0: T1 -> mu_e ||p|| / ((1 + mu_e) Phi_1), the limit of (56)
    assert trg.st_T1(2.0, 4.0, 0.5, 0.0) == pytest.approx(0.5 * 2 / (1.5 * 4))
    assert trg.st_T1(0.0, 0.0, 0.5, 1.0) == math.inf
    assert trg.st_T2(1.0, 0.0, 0.5, 0.06, 3.0) == math.inf   # eps_i = 0: (58) never binds


def test_et_conditions_both_readings_and_attribution() -> None:
    p_now = np.array([1.0, 0.0, 0.0])
    held = np.array([1.5, 0.0, 0.0])           # ||e|| = 0.5 >= 0.45 * 1
    eps_k = np.array([0.2])
    v = trg.et_check(p_now, held, np.array([0.3]), eps_k, 0.45, 0.06, "stale")
    assert v.fired_13 and v.fired_14 and v.condition == "13"   # both: attributed to (13)
    assert v.norm_eps_watched == pytest.approx(0.1)
    v = trg.et_check(p_now, np.array([1.4, 0, 0]), np.array([0.25]), eps_k, 0.45, 0.06, "stale")
    assert not v.fired_13 and not v.fired_14 and v.condition is None   # 0.4 < 0.45, 0.05 < 0.06
    v = trg.et_check(p_now, np.array([1.4, 0, 0]), np.array([0.25]), eps_k, 0.45, 0.06, "literal")
    assert v.condition == "14"                  # literal: ||eps|| = 0.25 >= 0.06
    v = trg.et_check(np.zeros(3), np.zeros(3), eps_k, eps_k, 0.45, 0.06, "stale")
    assert v.condition is None                  # nothing to correct: no event at p = e = 0
    with pytest.raises(ValueError, match="stale"):
        trg.et_check(p_now, held, eps_k, eps_k, 0.45, 0.06, "other")


def test_step_in_ns_is_floored_positive_and_capped() -> None:
    assert trg.seconds_to_step_ns(1.5e-6, 10**9) == 1500
    assert trg.seconds_to_step_ns(1.9999e-9, 10**9) == 1
    assert trg.seconds_to_step_ns(1e-12, 10**9) == 1
    assert trg.seconds_to_step_ns(math.inf, 10**9) == 10**9
    assert trg.seconds_to_step_ns(5.0, 10**9) == 10**9


def test_norm_is_the_square_root_of_the_blas_dot_product() -> None:
    """`norm` is the very float math.sqrt(np.dot(v, v)) gives (arrays and lists alike)."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        v = rng.standard_normal(3) * 10.0 ** rng.integers(-8, 8)
        assert trg.norm(v) == math.sqrt(float(np.dot(v, v)))
        assert trg.norm(v.tolist()) == trg.norm(v)


def test_phi_1_with_the_norm_given_is_the_same_float() -> None:
    rng = np.random.default_rng(4)
    nm = trg.StNorms(norm_A=2.0, norm_AGC=3.0, norm_aBBP=10.0, norm_G=4.0)
    for _ in range(200):
        p_i, eps_i = rng.standard_normal(3), rng.standard_normal(1)
        nbrs = [(1.0, rng.standard_normal(3) * 5, rng.standard_normal(1)) for _ in range(3)]
        want = nm.norm_A * trg.norm(p_i)   # (49) term by term, in order
        for w, p_j, e_j in nbrs:
            pj = trg.clamp_neighbour(p_i, p_j, 3.0)
            want += w * (nm.norm_aBBP * trg.norm(p_i - pj) + nm.norm_G * trg.norm(eps_i - e_j))
        assert trg.phi_1(p_i, eps_i, nbrs, 3.0, nm) == want
        assert trg.phi_1(p_i, eps_i, nbrs, 3.0, nm, norm_p=trg.norm(p_i)) == want
